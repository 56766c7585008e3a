"""`particle-lab bench`: throughput of the physics core in particle-steps per second.

Contract: `bench(sizes, seconds, obstacles_compare)` returns one row per case: `particles`, `grid_size`,
`obstacles`, `steps`, `wall_s`, `particle_steps_per_s`, `ns_per_particle_step`, `compile_s` (the first call,
timed apart: `bench` loads numba's compiled code on a small scene first, so this is the first list build and
force evaluation, and whatever compiling is left), `peak_rss_mb` (of the whole process, after the case),
`bytes_per_particle` (how far the case raised the process's peak memory above what it used before, per particle).

The scene is the seed's n x n block with gravity on and the boundary on, obstacles off (on as well, at the
sizes in `obstacles_compare`, to show what collision handling costs), the default parameters otherwise, and a
small random thermal velocity (1% of the velocity scale sqrt(lambda)) so that the lattice is not a perfectly
symmetric, unrepresentative case. The time step is the one molecular dynamics uses in Lennard-Jones units,
0.005 tau with tau = sigma sqrt(m / lambda) and sigma = r0 / 2^(1/6) (`lj_time_step`): the same physics at every
size (a fixed dt would be 14 times too coarse for the 1M block, whose r0 is 10 times smaller). After the
compile call, a warm-up of a few steps, then steps in calls of `steps_per_call` until `seconds` have passed.
`bench_precision(n)` runs the scene in both precisions (Params.precision) in alternating rounds and gives their
rates, the ratio and the mixed forces' error against float64 at one state (of the rms force: `force_errors`).
`bench_recording(n)` (`bench --recording`) times a run without a recording against two with one, in turn in one
process (see there); `timed_block(session, frames, steps)` is the block timer it and
`benchmarks/recording_parts.py` share.
Figures are wall-clock on a shared machine: compare rows of one run with each other, as ratios.
"""

from __future__ import annotations

import math
import resource
import time

import numpy as np

from sim import PRECISIONS, Params, Simulation

DEFAULT_SIZES = (1_000, 10_000, 100_000, 1_000_000)


def lj_time_step(params: Params, fraction: float = 0.005) -> float:
    sigma = params.spacing / 2 ** (1 / 6)
    return fraction * sigma / math.sqrt(params.lambda_)


def bench_scene(n_particles: int, obstacles: bool, seed: int = 0, force_path: str = "auto") -> Simulation:
    """The benchmark scene of the module docstring, ready to step."""
    grid_size = max(1, int(round(math.sqrt(n_particles))))
    params = Params(grid_size=grid_size, obstacles_on=obstacles)
    params = params.replace(dt=min(lj_time_step(params), params.dt))
    sim = Simulation(params, force_path=force_path)
    sim.vel = np.random.default_rng(seed).normal(0.0, 0.01 * math.sqrt(params.lambda_), sim.vel.shape)
    return sim


def _rss_mb() -> tuple[float, float]:
    """(resident set size now, peak resident set size so far) of this process, in MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    try:
        with open("/proc/self/statm") as f:
            now = int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20
    except OSError:
        now = float("nan")
    return now, peak


def bench_case(n_particles: int, obstacles: bool, seconds: float = 2.0, seed: int = 0,
               force_path: str = "auto") -> dict:
    rss_before, peak_before = _rss_mb()
    sim = bench_scene(n_particles, obstacles, seed, force_path)
    grid_size = sim.params.grid_size
    params = sim.params
    t0 = time.perf_counter()
    sim.step(1)
    compile_s = time.perf_counter() - t0
    sim.step(2)
    steps_per_call = max(1, min(200, int(2e6 / sim.n)))
    steps = 0
    t0 = time.perf_counter()
    while True:
        sim.step(steps_per_call)
        steps += steps_per_call
        wall = time.perf_counter() - t0
        if wall >= seconds:
            break
    rate = sim.n * steps / wall
    _, peak = _rss_mb()
    # What the case added to the process's peak memory, per particle (None when an earlier, larger case set the
    # peak): the simulation's arrays, the neighbour list and whatever numba allocated for it.
    grown = peak - rss_before if peak > peak_before else None
    return {"particles": sim.n, "grid_size": grid_size, "obstacles": obstacles, "force_path": sim.force_path,
            "dt": params.dt,
            "list_rebuilds": sim.list_rebuilds, "steps": steps, "wall_s": wall,
            "particle_steps_per_s": rate, "ns_per_particle_step": 1e9 / rate, "compile_s": compile_s,
            "peak_rss_mb": peak,
            "bytes_per_particle": None if grown is None else grown * 2 ** 20 / sim.n}


def interleaved_rates(sims: dict, seconds: float = 4.0, rounds: int = 8, steps_per_call: int | None = None) -> dict:
    """Particle-steps/s of each simulation in `sims` (name -> Simulation), advanced in alternating short rounds
    so a noisy moment of the machine hits all alike; the median over the rounds, by name."""
    for sim in sims.values():
        sim.step(3)
    steps_per_call = steps_per_call or max(1, min(200, int(2e6 / next(iter(sims.values())).n)))
    rates = {name: [] for name in sims}
    per_round = seconds / (len(sims) * rounds)
    for _ in range(rounds):
        for name, sim in sims.items():
            t0 = time.perf_counter()
            steps = 0
            while time.perf_counter() - t0 < per_round:
                sim.step(steps_per_call)
                steps += steps_per_call
            rates[name].append(sim.n * steps / (time.perf_counter() - t0))
    return {name: float(np.median(r)) for name, r in rates.items()}


def bench_obstacles(n_particles: int, seconds: float = 4.0, rounds: int = 8, seed: int = 0) -> dict:
    """Obstacles on against off at one size, interleaved (`interleaved_rates`). Returns the two rates and their
    ratio."""
    sims = {obstacles: bench_scene(n_particles, obstacles, seed) for obstacles in (False, True)}
    rates = interleaved_rates(sims, seconds, rounds)
    return {"particles": sims[False].n, "rate_obstacles_off": rates[False], "rate_obstacles_on": rates[True],
            "ratio_on_off": rates[True] / rates[False], "collisions": sims[True].collisions}


def bench_thermostat(n_particles: int, seconds: float = 4.0, rounds: int = 8, seed: int = 0) -> dict:
    """The heat bath on against off on the bench scene, interleaved: what measuring-free heat exchange costs.
    The bath holds the scene's own temperature (its thermal velocities' T), so both runs do the same physics."""
    sims = {}
    for on in (False, True):
        sim = bench_scene(n_particles, False, seed)
        sim.apply_live(sim.params.replace(thermostat_on=on, thermostat_target=sim.temperature()))
        sims[on] = sim
    rates = interleaved_rates(sims, seconds, rounds)
    return {"particles": sims[False].n, "rate_thermostat_off": rates[False], "rate_thermostat_on": rates[True],
            "ratio_on_off": rates[True] / rates[False], "heat_exchanged": -sims[True].ledger.loss_thermostat}


def bench_interrupt(n_particles: int, seconds: float = 6.0, rounds: int = 6, seed: int = 0) -> dict:
    """What interruptible long calls cost (sim.interrupt): calls of about a second cut into pieces of
    CHUNK_SECONDS against the same calls in one piece, interleaved."""
    sims = {}
    for cut in (False, True):
        sim = bench_scene(n_particles, False, seed)
        if not cut:
            sim._clock.chunk_seconds = math.inf
        sims[cut] = sim
    sims[True].step(200)  # measure the step time the pieces are sized by
    per_call = max(1, int(1.0 / max(sims[True]._clock.seconds_per_step, 1e-9)))
    rates = interleaved_rates(sims, seconds, rounds, steps_per_call=per_call)
    return {"particles": sims[False].n, "steps_per_call": per_call, "pieces_per_call": -(-per_call //
            sims[True]._clock.piece()), "rate_one_piece": rates[False], "rate_pieces": rates[True],
            "ratio_pieces_one": rates[True] / rates[False]}


def force_errors(forces, reference) -> tuple[float, float]:
    """(max, rms) over the particles of |F - F_ref|, as fractions of the reference's rms force."""
    rms = np.sqrt(np.mean(np.sum(reference ** 2, axis=1)))
    err = np.linalg.norm(forces - reference, axis=1)
    return float(err.max() / rms), float(np.sqrt(np.mean(err ** 2)) / rms)


def bench_precision(n_particles: int, seconds: float = 4.0, rounds: int = 8, seed: int = 0) -> dict:
    """The mixed precision against float64 on the bench scene (Params.precision), interleaved, and the mixed
    forces' error at the float64 run's final state (`force_errors`)."""
    sims = {}
    for precision in PRECISIONS:
        sim = bench_scene(n_particles, False, seed)
        sim.apply_live(sim.params.replace(precision=precision))
        sims[precision] = sim
    rates = interleaved_rates(sims, seconds, rounds)
    state = sims["float64"]
    forces = {}
    for precision in PRECISIONS:
        state.apply_live(state.params.replace(precision=precision))
        forces[precision] = state.forces()
    worst, rms = force_errors(forces["mixed"], forces["float64"])
    return {"particles": state.n, "rate_float64": rates["float64"], "rate_mixed": rates["mixed"],
            "ratio_mixed_float64": rates["mixed"] / rates["float64"], "force_error_max": worst,
            "force_error_rms": rms}


def bench(sizes=DEFAULT_SIZES, seconds: float = 2.0, obstacles_compare=(10_000,), progress=None) -> list[dict]:
    for obstacles in (False, True):  # load the compiled code first, so no case's memory figure counts it
        bench_scene(1024, obstacles).step(2)
    rows = []
    for n in sizes:
        for obstacles in ((False, True) if n in obstacles_compare else (False,)):
            row = bench_case(n, obstacles, seconds)
            rows.append(row)
            if progress:
                progress(row)
    return rows


PATH_SIZES = (4, 16, 36, 64, 100, 196, 400, 1024, 4096)


def bench_paths(sizes=PATH_SIZES, seconds: float = 0.5, progress=None) -> list[dict]:
    """Each force path at each size, to find where the grid starts paying for itself."""
    rows = []
    for n in sizes:
        for path in ("brute", "cells", "neighbor_list"):
            row = bench_case(n, obstacles=True, seconds=seconds, force_path=path)
            rows.append(row)
            if progress:
                progress(row)
    return rows


def crossover(rows) -> dict:
    """The smallest N at which each grid path beats brute force (None if it never does)."""
    by_n = {}
    for r in rows:
        by_n.setdefault(r["particles"], {})[r["force_path"]] = r["particle_steps_per_s"]
    out = {}
    for path in ("cells", "neighbor_list"):
        wins = [n for n, rates in sorted(by_n.items()) if rates.get(path, 0) > rates.get("brute", float("inf"))]
        out[path] = wins[0] if wins else None
    return out


def format_row(row: dict) -> str:
    return (f"{row['particles']:>9,d}  {'on ' if row['obstacles'] else 'off'}  {row['particle_steps_per_s']:>12.3e}"
            f"  {row['ns_per_particle_step']:>8.1f}  {row['steps']:>7d}  {row['compile_s']:>8.2f}"
            f"  {row['peak_rss_mb']:>6.0f}  {_per_particle(row):>5}  {row['force_path']}")


def _per_particle(row):
    b = row.get("bytes_per_particle")
    return "-" if b is None else f"{b:.0f}"


HEADER = ("particles  obst  p-steps/s     ns/p-step    steps  compile_s  rss_MB  B/pcl  path")


RECORDING_SECONDS = 6.0  # of stepping per recording case when the frames are not given (at least 100 frames)
RECORDING_BLOCKS = 8     # the frames are cut into this many blocks a run, each giving an overhead (their spread)


def timed_block(session, frames: int, steps_per_frame: int) -> float:
    """Wall seconds of `frames` frames of `session` (lab.session.Session), its recording's drain included (what
    Rerun's threads still had to write of them: Recorder.drain(send=False)); the time since its last block is
    told to its recorder as another's (Recorder.not_simulating: its budget and its flushes' clock leave it out)."""
    recorder = session.recorder
    if recorder is not None:
        recorder.not_simulating()
    t0 = time.perf_counter()
    for _ in range(frames):
        session.advance_frame(steps_per_frame)
    if recorder is not None:
        recorder.drain(send=False)
    return time.perf_counter() - t0


def bench_recording(n_particles: int, frames: int | None = None, steps_per_frame: int = 10,
                    budget: float | None = None, tmpdir=None, rounds: int = RECORDING_BLOCKS) -> dict:
    """Wall time of the same headless run without a recording, with one without the run's full state (lab.resume) and
    with one carrying it (the default): one simulation in one process, driven in turn by three
    `lab.session.Session`s (as `particle-lab run` drives its own), one per mode, taking turns in `rounds` blocks of
    frames (the order rotating every block), so a machine whose speed drifts slows all three alike. One simulation,
    not three: the same arrays in the same memory for every mode. Of three identical simulations made in one process
    at 1k particles, the third stepped 1.4-6.3% slower than the first (three runs; the second within 4% either way),
    and with the same recorder code the third's recording took 29 and 45 us a frame more to log than the second's
    (two runs; which got its recorder first made no difference): separate simulations put the run made first, the
    one without a recording, ahead. A recording's block ends with `Recorder.drain(send=False)`: Rerun's threads have
    written what the recorder sent before the next block starts, and the wait is the block's; what it still buffers
    is sent when a run alone would send it (a drain that sent it too flushed every block: 8 flushes a run besides
    the first frame's and the close, where these runs make 2-3 at 1k and 10k particles). So a run's time is what it
    costs a run alone, its recording's threads included (they encode and write on the cores the steps use), with no
    estimate: its frames' steps and logging, the drains, and closing its recording. The overhead is (with - without)
    / without over all frames; `overheads` gives it for each block (closing counted in the last). A recording sees
    only its own blocks' frames (each recorder logs the frames its session ends). Its first frame (the state before
    the timed frames) is logged before the clock starts and is not counted in `logged_frames`. `frames` None: about
    RECORDING_SECONDS of stepping per run (at least 100). `budget` as in Recorder (None: every frame is logged; a
    budget counts only its own run's frames as simulating: Recorder.not_simulating). `threads_s`: the CPU time, over
    the timed frames and the drains, of the threads each recording started (Recorder.threads_seconds: its file
    writer, batcher and stream threads; the first recording also gets the process-wide ones Rerun starts with it):
    already inside the wall time, given to show Rerun's share; `close_s`: the wall time of closing the full-state
    recording, inside too. Why blocks and not frame by frame: frame by frame, each recording's threads wrote while
    the other runs stepped, and its flushes came three times as often as a run alone's."""
    import pathlib
    import tempfile

    from .session import Session
    grid_size = max(1, int(round(math.sqrt(n_particles))))
    params = Params(grid_size=grid_size, obstacles_on=False)
    warm = Simulation(params)
    warm.step(2)
    if frames is None:
        t0 = time.perf_counter()
        warm.step(5 * steps_per_frame)
        per_frame = (time.perf_counter() - t0) / 5
        frames = max(100, int(RECORDING_SECONDS / max(per_frame, 1e-9)))
    modes = ("off", "no_state", "on")
    blocks = max(1, min(int(rounds), frames))
    timings = {mode: [0.0] * blocks for mode in modes}
    sizes, logged = {}, {}
    with tempfile.TemporaryDirectory(dir=tmpdir) as tmp:
        sim = Simulation(params)
        sim.step(1)
        sessions = {}
        for mode in modes:
            sessions[mode] = Session(sim)
            if mode != "off":
                sessions[mode].start_recording(path=pathlib.Path(tmp) / f"bench-{mode}.rrd", budget=budget,
                                               full_state=mode == "on")
                sessions[mode].recorder.drain()  # the first frame and the static data: before the clock starts
        threads_at = {mode: sessions[mode].recorder.threads_seconds() for mode in modes[1:]}
        for block in range(blocks):
            block_frames = (block + 1) * frames // blocks - block * frames // blocks
            for mode in modes[block % 3:] + modes[:block % 3]:
                timings[mode][block] += timed_block(sessions[mode], block_frames, steps_per_frame)
        threads_s = {mode: sessions[mode].recorder.threads_seconds() - threads_at[mode] for mode in modes[1:]}
        closing = {}
        for mode in modes[1:]:
            t0 = time.perf_counter()
            recorder = sessions[mode].stop_recording()
            closing[mode] = time.perf_counter() - t0
            timings[mode][-1] += closing[mode]
            if recorder.failure:  # the disk filled (the temporary folder): no figure to give
                raise RuntimeError(recorder.failure)
            sizes[mode] = recorder.path.stat().st_size
            logged[mode] = len(recorder.logged_frames) - 1
            recorder.path.unlink()
    total = {mode: sum(t) for mode, t in timings.items()}
    return {"particles": sim.n, "frames": frames, "steps_per_frame": steps_per_frame,
            "budget": budget, "rounds": blocks, "wall_off_s": total["off"], "wall_on_s": total["on"],
            "wall_no_state_s": total["no_state"], "overhead": total["on"] / total["off"] - 1.0,
            "overhead_no_state": total["no_state"] / total["off"] - 1.0,
            "overheads": [on / off - 1.0 for on, off in zip(timings["on"], timings["off"])],
            "threads_s": threads_s["on"], "threads_no_state_s": threads_s["no_state"], "close_s": closing["on"],
            "logged_frames": logged["on"], "logged_frames_no_state": logged["no_state"],
            "rrd_bytes": sizes["on"], "rrd_bytes_per_logged_frame": sizes["on"] / max(logged["on"], 1),
            "rrd_bytes_per_logged_frame_no_state": sizes["no_state"] / max(logged["no_state"], 1)}
