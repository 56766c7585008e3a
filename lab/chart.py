"""`particle-lab chart`: speed against accuracy (work-precision), the stability map, and where `auto` dt lands.

Contract. `run_chart(scenes, integrators, dts, out, quick, scheduler)` runs every scene x integrator x dt to the
scene's horizon and records cost (wall seconds per simulated second, particle-steps/s) and accuracy (RMS position
error at the horizon against the closed form where there is one, else against the same scene with RK4 at a time
step 16 times smaller than the smallest swept; and the relative energy drift of the ledger-corrected total). It
also bisects the largest stable dt of every scene x integrator (`sim.scenes.stable`) and compares the `spring`
scene with theory. Every run is an independent task on dask.distributed: a LocalCluster of this machine's cores
by default (one numba thread per worker), an existing cluster with `scheduler`; results do not depend on where a
task ran (each task builds its own simulation, the physics is deterministic). Outputs in `out`: `sweep.csv`,
`stability.csv`, `stability.md`, `work_precision.png/.svg` (log-log error against cost, one line per integrator,
one panel per scene), `stability.png/.svg`, `reversibility.csv` and `reversibility.png/.svg` (how far the
`reversal_scenes` of sim.scenes.REVERSIBILITY come back after N steps forward and N reversed, against N, per
integrator), and `chart.rrd` (the same data in Rerun).
"""

from __future__ import annotations

import csv
import math
import os
import pathlib
import sys
import time

import numpy as np

from sim import INTEGRATORS

QUICK_DTS = {
    "spring": (2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4),
    "crystal": (4e-4, 2e-4, 1e-4, 5e-5),
    "drop": (4e-4, 2e-4, 1e-4, 5e-5),
}
FULL_DTS = {
    "spring": (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5, 3.125e-5),
    "crystal": (8e-4, 4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5),
    "drop": (8e-4, 4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5),
}
REFERENCE_REFINEMENT = 16
REVERSAL_DT = 1e-4
QUICK_REVERSAL_STEPS = (10, 30, 100, 300, 1000, 3000, 10000)
FULL_REVERSAL_STEPS = QUICK_REVERSAL_STEPS + (30000, 100000)
REVERSAL_FLOOR = 1e-17  # an exact return (distance 0) is drawn here, below any round-off


# ---------------------------------------------------------------------------------------------------- tasks
def reference_task(scene: str, dt_min: float):
    """Positions at the horizon of the fine RK4 reference (closed form for spring)."""
    from sim.scenes import SCENES, run_to, steps_for
    sc = SCENES[scene]
    if sc.exact is not None:
        return sc.exact(sc.horizon)
    dt = dt_min / REFERENCE_REFINEMENT
    sim = sc.make(dt, "rk4")
    run_to(sim, steps_for(sc.horizon, dt))
    return sim.pos.copy()


def sweep_task(scene: str, integrator: str, dt: float, reference, label: str = "fixed"):
    from sim import BlowUp
    from sim.scenes import SCENES, run_to, steps_for
    sc = SCENES[scene]
    steps = steps_for(sc.horizon, dt)
    sc.make(dt, integrator).step(1)  # compile / load the cache outside the timing
    # Short runs are repeated until 0.2 s of wall time have passed; the fastest repeat is the cost (the least
    # disturbed by the rest of the machine).
    wall = math.inf
    spent = 0.0
    while spent < 0.2:
        sim = sc.make(dt, integrator)
        start = sim.energy()
        e0 = start.total_plus_ledger
        # The drift's scale: the energy in play (for the spring scene total + ledger starts at exactly 0, the
        # spring's energy having been booked as put in from outside).
        scale = max(abs(e0), abs(start.total))
        t0 = time.perf_counter()
        blowup = ""
        try:
            run_to(sim, steps)
        except BlowUp as exc:
            blowup = str(exc)
        run_wall = time.perf_counter() - t0
        wall = min(wall, run_wall)
        spent += run_wall
        if blowup:
            break
    row = {"scene": scene, "integrator": integrator, "dt": dt, "mode": label, "steps": sim.steps,
           "sim_time": sim.time, "wall_s": wall, "wall_per_sim_s": wall / max(sim.time, 1e-300),
           "particle_steps_per_s": sim.n * sim.steps / max(wall, 1e-12), "particles": sim.n, "blowup": blowup}
    if blowup:
        row.update(error=math.inf, energy_drift=math.inf)
    else:
        diff = sim.pos - np.asarray(reference)
        row["error"] = float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))
        row["energy_drift"] = abs(sim.energy().total_plus_ledger - e0) / scale
    row["host"] = os.uname().nodename
    row["pid"] = os.getpid()
    return row


def reversibility_task(scene: str, integrator: str, steps):
    """How far `scene` comes back after N steps forward and N reversed, for each N (sim.scenes)."""
    from sim.scenes import REVERSIBILITY, reversal_distances
    distances = reversal_distances(lambda: REVERSIBILITY[scene](REVERSAL_DT, integrator), steps)
    return {"scene": scene, "integrator": integrator, "reversal": list(zip(steps, distances))}


def stability_task(scene: str, integrator: str):
    from sim.scenes import SCENES, THEORY_LIMIT, largest_stable_dt
    dt, capped = largest_stable_dt(scene, integrator)
    sc = SCENES[scene]
    row = {"scene": scene, "integrator": integrator, "largest_stable_dt": dt, "at_upper_bound": capped}
    if sc.omega is not None:
        theory = THEORY_LIMIT[integrator]
        row["omega_dt"] = sc.omega * dt
        row["theory_omega_dt"] = theory
        row["measured_over_theory"] = (sc.omega * dt / theory) if theory > 0 else None
    return row


def auto_task(scene: str, reference):
    """Where the auto time step lands: the verlet run at `auto_dt` of the scene's params."""
    from sim.scenes import SCENES
    from sim.timestep import auto_dt
    sim = SCENES[scene].make(1e-4, "verlet")
    dt = auto_dt(sim.params, spring_on=sim.picked is not None, n_particles=sim.n)
    return sweep_task(scene, "verlet", dt, reference, label="auto")


# ---------------------------------------------------------------------------------------------------- driver
def _client(scheduler):
    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler), None
    os.environ["NUMBA_NUM_THREADS"] = "1"  # workers inherit it: one numba thread each, one worker per core
    cluster = LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None, silence_logs=40)
    return Client(cluster), cluster


def run_chart(scenes=("spring", "crystal", "drop"), integrators=INTEGRATORS, dts=None, out="chart", quick=False,
              scheduler=None, progress=print, reversal_scenes=("crystal", "liquid")):
    from distributed import as_completed
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = QUICK_DTS if quick else FULL_DTS
    dts_of = {s: tuple(dts) if dts else table[s] for s in scenes}
    client, cluster = _client(scheduler)
    t0 = time.perf_counter()
    try:
        refs = {s: client.submit(reference_task, s, min(dts_of[s]), pure=False) for s in scenes}
        futures = [client.submit(sweep_task, s, i, dt, refs[s], pure=False)
                   for s in scenes for i in integrators for dt in dts_of[s]]
        futures += [client.submit(auto_task, s, refs[s], pure=False) for s in scenes]
        stab = [client.submit(stability_task, s, i, pure=False) for s in scenes for i in integrators]
        steps = QUICK_REVERSAL_STEPS if quick else FULL_REVERSAL_STEPS
        rev = [client.submit(reversibility_task, s, i, steps, pure=False)
               for s in (reversal_scenes or ()) for i in integrators]
        total = len(futures) + len(stab) + len(rev)
        rows, stability, reversal = [], [], []
        for k, fut in enumerate(as_completed(futures + stab + rev), 1):
            result = fut.result()
            if "largest_stable_dt" in result:
                stability.append(result)
            elif "reversal" in result:
                reversal.append(result)
            else:
                rows.append(result)
            if progress:
                what = (f" dt={result['dt']:.3g}" if "dt" in result else
                        " reversibility" if "reversal" in result else " stability")
                progress(f"[{k}/{total}] {result['scene']} {result['integrator']}{what}"
                         f"  ({time.perf_counter() - t0:.0f} s)")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    key = lambda r: (r["scene"], r["integrator"], r.get("mode", ""), r.get("dt", 0))
    rows.sort(key=key)
    stability.sort(key=lambda r: (r["scene"], INTEGRATORS.index(r["integrator"])))
    _write_csv(out / "sweep.csv", rows)
    _write_csv(out / "stability.csv", stability)
    (out / "stability.md").write_text(stability_markdown(stability))
    plot_work_precision(rows, scenes, integrators, out)
    plot_stability(stability, scenes, integrators, out)
    if reversal:
        reversal.sort(key=lambda r: (r["scene"], INTEGRATORS.index(r["integrator"])))
        _write_csv(out / "reversibility.csv", [{"scene": r["scene"], "integrator": r["integrator"], "steps": n,
                                                 "distance_over_r0": d} for r in reversal for n, d in r["reversal"]])
        plot_reversibility(reversal, out)
    log_to_rerun(rows, stability, out / "chart.rrd")
    return rows, stability


def _write_csv(path, rows):
    fields = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def stability_markdown(stability) -> str:
    lines = ["| scene | integrator | largest stable dt | omega dt | theory | measured/theory |",
             "|---|---|---|---|---|---|"]
    for r in stability:
        cap = " (upper bound of the search)" if r["at_upper_bound"] else ""
        od = f"{r['omega_dt']:.4f}" if "omega_dt" in r else ""
        th = f"{r['theory_omega_dt']:.4f}" if "theory_omega_dt" in r else ""
        ratio = r.get("measured_over_theory")
        ratio = f"{ratio:.4f}" if ratio is not None else ("unstable for every dt" if th == "0.0000" else "")
        lines.append(f"| {r['scene']} | {r['integrator']} | {r['largest_stable_dt']:.4g}{cap} | {od} | {th} | "
                     f"{ratio} |")
    return "\n".join(lines) + "\n"


COLORS = {"euler": "#d62728", "symplectic_euler": "#ff7f0e", "verlet": "#2ca02c", "rk4": "#1f77b4"}


def _grid_and_legend(ax):
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def _save_figure(fig, out, name, title):
    """`out/name.png` and `.svg` under `title`."""
    import matplotlib.pyplot as plt
    fig.suptitle(title, fontsize=11 if len(fig.axes) == 1 else 12)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(out / f"{name}.{ext}", dpi=110)
    plt.close(fig)


def plot_work_precision(rows, scenes, integrators, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 4.4), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        for integ in integrators:
            pts = [(r["wall_per_sim_s"], r["error"]) for r in rows
                   if r["scene"] == scene and r["integrator"] == integ and r["mode"] == "fixed"
                   and math.isfinite(r["error"]) and r["error"] > 0]
            if pts:
                x, y = zip(*sorted(pts))
                ax.loglog(x, y, "o-", color=COLORS[integ], label=integ)
        for r in rows:
            if r["scene"] == scene and r["mode"] == "auto" and math.isfinite(r["error"]) and r["error"] > 0:
                ax.loglog([r["wall_per_sim_s"]], [r["error"]], "*", ms=16, color="black",
                          label=f"auto dt = {r['dt']:.2g} (verlet)")
        from matplotlib.ticker import NullFormatter
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(scene)
        ax.set_xlabel("cost: wall s per simulated s")
        ax.set_ylabel("RMS position error at the horizon")
        _grid_and_legend(ax)
    _save_figure(fig, out, "work_precision", "Work-precision: error against cost (lower left is better)")


def plot_stability(stability, scenes, integrators, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    width = 0.8 / len(integrators)
    for k, integ in enumerate(integrators):
        vals = [next((r["largest_stable_dt"] for r in stability if r["scene"] == s and r["integrator"] == integ),
                     np.nan) for s in scenes]
        ax.bar(np.arange(len(scenes)) + k * width, vals, width, color=COLORS[integ], label=integ)
    for s_i, s in enumerate(scenes):
        for r in stability:
            if r["scene"] == s and r.get("theory_omega_dt"):
                from sim.scenes import SCENES
                theory_dt = r["theory_omega_dt"] / SCENES[s].omega
                k = integrators.index(r["integrator"])
                ax.plot([s_i + k * width - width / 2, s_i + k * width + width / 2], [theory_dt] * 2, "k-", lw=2)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(scenes)) + width * (len(integrators) - 1) / 2)
    ax.set_xticklabels(scenes)
    ax.set_ylabel("largest stable dt (s)")
    ax.legend(fontsize=8)
    _save_figure(fig, out, "stability", "Stability map (black bars: theory for the spring)")


def plot_reversibility(reversal, out):
    """Distance back from the start after N forward and N reversed, against N: one panel per scene."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = sorted({r["scene"] for r in reversal}, key=lambda s: [r["scene"] for r in reversal].index(s))
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.4 * len(scenes), 4.4), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        for r in reversal:
            if r["scene"] == scene:
                n, d = zip(*r["reversal"])
                ax.loglog(n, [max(x, REVERSAL_FLOOR) for x in d], "o-", color=COLORS[r["integrator"]],
                          label=r["integrator"])
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_title(f"{scene} (dt = {REVERSAL_DT:g} s)")
        ax.set_xlabel("N: steps forward, then as many reversed")
        ax.set_ylabel("RMS distance from the start / r0")
        _grid_and_legend(ax)
    _save_figure(fig, out, "reversibility",
                 "Reversibility: velocity Verlet retraces its steps until round-off, amplified by chaos, wins")


def log_to_rerun(rows, stability, path):
    """The sweep as one static 2D point series per scene x integrator (log10 cost, log10 error)."""
    import rerun as rr
    rec = rr.RecordingStream("particle_lab", recording_id="chart")
    rec.save(str(path))
    groups = {}
    for r in rows:
        if math.isfinite(r["error"]) and r["error"] > 0:
            groups.setdefault((r["scene"], r["integrator"], r["mode"]), []).append(r)
    for (scene, integ, mode), rs in groups.items():
        rs.sort(key=lambda r: r["wall_per_sim_s"])
        pts = [[math.log10(r["wall_per_sim_s"]), math.log10(r["error"])] for r in rs]
        color = COLORS[integ] if mode == "fixed" else "#000000"
        rgb = [int(color[k:k + 2], 16) for k in (1, 3, 5)]
        rec.log(f"chart/{scene}/{integ}/{mode}", rr.Points2D(pts, labels=[f"dt={r['dt']:.3g}" for r in rs],
                                                              colors=[rgb], radii=0.03), static=True)
        if len(pts) > 1:
            rec.log(f"chart/{scene}/{integ}/{mode}/line", rr.LineStrips2D([pts], colors=[rgb]), static=True)
    rec.log("chart/stability", rr.TextDocument(stability_markdown(stability), media_type="text/markdown"),
            static=True)
    rec.flush()
    rec.disconnect()


def main_chart(args) -> int:
    scenes = tuple(args.scene) if args.scene else ("spring", "crystal", "drop")
    integrators = tuple(args.integrators) if args.integrators else INTEGRATORS
    rows, stability = run_chart(scenes, integrators, args.dts, args.out, args.quick, args.scheduler,
                                progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(stability_markdown(stability))
    print(f"wrote {args.out}/sweep.csv, stability.csv, stability.md, work_precision.png/.svg, stability.png/.svg, "
          f"reversibility.csv, reversibility.png/.svg, chart.rrd")
    return 0
