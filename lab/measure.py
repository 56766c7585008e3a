"""`particle-lab measure`: run a scene, then measure its structure and its speeds.

Contract. `cmd_measure(args)` builds the scene of the flags (`--scene`, or the seed's demo with the parameter flags;
see lab.cli), runs it headless for `--frames` frames of `--steps-per-frame` steps (by default DEFAULT_FRAMES, or as
many as the scene's SETTLE_SECONDS of simulated time: the liquid's crystal melts in 5-10 s, and 200 frames, 0.2 s,
measured the crystal), and writes to `--out`:
- `g_of_r.csv` (r, r / r0, g): the radial distribution up to `--r-max` r0 (`Simulation.radial_distribution`:
  against an ideal gas in the free region, its edges allowed for; `--bins` shells), the mean over the states the
  last `--average` frames end in (all frames where the run has fewer; the starting state for no frames). One
  frame's g of the 400-particle gas is noise of +-0.25 a bin where g is 1 (beyond 2 r0) and showed four "peaks"
  in each of six seeds; the mean of 100 frames is 4.6-7.5 times smoother there and shows one or two, the first
  shell near r0 among them;
- `speeds.csv` (v_from, v_to, density, rayleigh): the histogram of the final state's thermal speeds and the 2D
  Maxwell-Boltzmann density at the measured temperature (lab.instrument_plots.speed_plot; one state: the
  Kolmogorov-Smirnov test below needs independent speeds, which a later frame's are not);
- `measure.png`: both as a figure (matplotlib, from the `chart` extra, imported only here; without it the CSVs are
  still written and a line says how to get the figure).
It prints the temperature, psi6, the speeds' Kolmogorov-Smirnov test against the 2D Maxwell-Boltzmann law at that
temperature (sim.instruments.ks_test: D and p) and the peaks of g(r) in units of r0 (a triangular crystal: 1,
sqrt(3) = 1.73, 2; a liquid: a first peak near 1 and a damped second; a gas: hardly any). A peak is a local maximum
of g above PEAK_MIN, at least PEAK_SEPARATION r0 from a higher one, its position refined by a parabola through the
three bins around it (so it is not quantised to the bin width). Bad flags exit 2 with one line, a blow-up exits 3.
"""

from __future__ import annotations

import csv
import math
import pathlib
import sys

import numpy as np

from sim import instruments

from .instrument_plots import speed_plot

PEAK_MIN = 1.2          # g above this (the ideal gas is 1) to count as a peak
PEAK_SEPARATION = 0.2   # r0 between peaks (a triangular crystal has them at sqrt(3) and 2)
MAX_PEAKS = 4
KS_ALPHA = 0.05  # the speeds' Kolmogorov-Smirnov test: p below this says they are not Maxwell-Boltzmann's
DEFAULT_FRAMES = 200
SETTLE_SECONDS = {"liquid": 10.0}  # melted (sim.matter): 10,000 frames of 10 steps, 7-20 s of wall time


def find_peaks(r: np.ndarray, g: np.ndarray, separation: float) -> list[tuple[float, float]]:
    """(r, g) of the peaks of g (see module), in increasing r."""
    candidates = [i for i in range(1, len(g) - 1) if g[i] > PEAK_MIN and g[i] >= g[i - 1] and g[i] > g[i + 1]]
    kept: list[int] = []
    for i in sorted(candidates, key=lambda i: -g[i]):  # the highest first; lower ones nearby are its noise
        if all(abs(r[i] - r[k]) >= separation for k in kept):
            kept.append(i)
    peaks = []
    for i in sorted(kept)[:MAX_PEAKS]:
        a, b, c = g[i - 1], g[i], g[i + 1]
        curvature = a - 2 * b + c
        shift = 0.5 * (a - c) / curvature if curvature < 0 else 0.0
        peaks.append((float(r[i] + shift * (r[1] - r[0])), float(b)))
    return peaks


def cmd_measure(args) -> int:
    from .cli import EXIT_BLOWUP, _note_if_compiling, _usage_error, scene_from_args
    if args.frames is not None and args.frames < 0:
        _usage_error(f"--frames = {args.frames}: must be an integer >= 0")
    if args.steps_per_frame < 1:
        _usage_error(f"--steps-per-frame = {args.steps_per_frame}: must be an integer >= 1")
    if not (args.r_max > 0):
        _usage_error(f"--r-max = {args.r_max}: must be a number > 0 (in units of r0)")
    if args.bins < 3:
        _usage_error(f"--bins = {args.bins}: must be an integer >= 3")
    if args.average < 1:
        _usage_error(f"--average = {args.average}: must be an integer >= 1 (frames)")
    scene, params = scene_from_args(args)
    _note_if_compiling()
    from .headless import run_headless
    from .scene_choice import build_simulation
    from .session import Session
    settle = SETTLE_SECONDS.get(scene)
    frames = args.frames if args.frames is not None else (
        DEFAULT_FRAMES if settle is None else math.ceil(settle / (params.dt * args.steps_per_frame) - 1e-9))
    average = max(1, min(args.average, frames))
    with Session(build_simulation(scene, params)) as session:
        sim = session.sim
        r0 = sim.params.spacing
        taken = []  # (r, g) of each of the last `average` frames

        def take_g(frame):
            if frame >= frames - average:
                taken.append(sim.radial_distribution(args.r_max * r0, args.bins))

        report = run_headless(session, frames, args.steps_per_frame, after_frame=take_g)
    if report["blowup"]:
        sys.stderr.write(f"particle-lab: {report['blowup']['message']}\n")
        return EXIT_BLOWUP
    if report["interrupted"]:
        sys.stderr.write(f"particle-lab: interrupted at frame {sim.frame}: measured as it stands\n")
    if not taken:  # no frames ran, or Ctrl-C came before the averaged ones: the state as it stands
        take_g(frames)
    averaged = len(taken)
    r, g = taken[0][0], np.mean([g for _, g in taken], axis=0)
    speeds = speed_plot(sim.vel)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "g_of_r.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["r", "r_over_r0", "g"])
        w.writerows(zip(r.tolist(), (r / r0).tolist(), g.tolist()))
    with open(out / "speeds.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["v_from", "v_to", "density", "rayleigh"])
        half = 0.5 * speeds.width
        w.writerows(zip((speeds.centres - half).tolist(), (speeds.centres + half).tolist(),
                        speeds.density.tolist(), speeds.rayleigh.tolist()))
    peaks = find_peaks(r / r0, g, PEAK_SEPARATION)
    m = sim.measure()
    over = "the final state" if averaged == 1 else f"the mean of the last {averaged} frames"
    figure = _figure(out / "measure.png", r / r0, g, peaks, speeds, scene, m.temperature_over_lambda, over)
    print(f"{scene}: {sim.n} particles after {sim.frame} frames (t = {sim.time:.4g} s); "
          f"T {m.temperature:.4g} (T/lambda {m.temperature_over_lambda:.4g}), psi6 {m.psi6:.3f}")
    d, p_value = instruments.ks_test(instruments.thermal_speeds(sim.vel),
                                     lambda v: instruments.rayleigh_cdf(v, m.temperature))
    print(f"speeds against the 2D Maxwell-Boltzmann law at T: Kolmogorov-Smirnov D {d:.4f}, p {p_value:.3g}"
          f" ({'consistent' if p_value >= KS_ALPHA else 'not consistent'} at the {KS_ALPHA:.0%} level)")
    if peaks:
        print("g(r) peaks at " + ", ".join(f"{x:.3f} r0 (g = {h:.2f})" for x, h in peaks) + f" ({over})")
    else:
        print(f"g(r) has no peak above {PEAK_MIN} ({over})")
    print(f"wrote {out / 'g_of_r.csv'}, {out / 'speeds.csv'}" + (f", {figure}" if figure else ""))
    return 0


def _figure(path, r_over_r0, g, peaks, speeds, scene, t_over_lambda, over):
    """The PNG, or None (with a line on stderr) when matplotlib is missing."""
    try:
        import matplotlib
    except ImportError:
        sys.stderr.write("particle-lab: matplotlib is not installed, so no measure.png (pip install -e '.[chart]'); "
                         "the CSVs are written\n")
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(r_over_r0, g, lw=1.2)
    a.axhline(1.0, color="grey", lw=0.8, ls=":")
    for x, h in peaks:
        a.annotate(f"{x:.2f}", (x, h), textcoords="offset points", xytext=(0, 4), ha="center", fontsize=8)
    a.set(xlabel="r / r0", ylabel="g(r)", title=f"{scene}: radial distribution, {over}")
    b.bar(speeds.centres, speeds.density, width=speeds.width, alpha=0.6, label="measured")
    b.plot(speeds.centres, speeds.rayleigh, color="C1", label="2D Maxwell-Boltzmann at T")
    b.set(xlabel="thermal speed |v - v_cm|", ylabel="density", title=f"speeds (T / lambda = {t_over_lambda:.3g})")
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
