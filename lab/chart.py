"""`particle-lab chart`: speed against accuracy (work-precision), the stability map, orders, reversibility.

Contract. `run_chart(scenes, integrators, dts, out, quick, scheduler)` runs every scene x integrator x dt to the
scene's horizon, exactly (dt is rounded to divide the horizon, and the row reports the dt used: sim.scenes
.horizon_steps), and records accuracy (sim.scenes.accuracy_run: the error at the horizon against the closed form
for the spring, in phase space, else the RMS position error against the same scene with RK4 at a time step 16
times smaller than the finest run; the energy error at the horizon and the largest over the run, and the energy
the collisions put in, all over the energy in play) and cost (`cost_task`: seconds per step from interleaved,
repeated, equally chunked timings, so doubling dt halves the cost per simulated second; also particle-steps/s).
The `auto` time step's verlet row is one more row per scene (`mode` "auto"), and the verlet sweep runs again in the
mixed precision (Params.precision; `mode` "mixed", dashed on the chart; every row has its `precision`). It
measures the order of
convergence of every integrator on the smooth scenes over sim.scenes.ORDER_DTS, bisects the largest stable dt of
every scene x integrator (`sim.scenes.stable`) and compares the `spring` scene with theory, and runs the
reversibility test (sim.scenes.reversal_distances). Every run is an independent task on dask.distributed: a
LocalCluster of this machine's cores by default (one numba thread per worker), an existing cluster with
`scheduler`; results do not depend on where a task ran (each task builds its own simulation, the physics is
deterministic), the costs do. Outputs in `out`: `sweep.csv`, `stability.csv`, `orders.csv`, `stability.md` (the
stability table, the orders table and the cost(dt) / cost(2 dt) range), `work_precision.png/.svg` (per scene:
error against cost, and the largest energy error against cost; one line per integrator, a star for auto),
`stability.png/.svg`, `reversibility.csv` and `reversibility.png/.svg` (how far the `reversal_scenes` of
sim.scenes.REVERSIBILITY come back after N steps forward and N reversed, against N, per integrator), and
`chart.rrd` (the sweep in Rerun).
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
COST_STEPS = 4000   # steps per timing (see step_cost)...
COST_CALL = 500     # ...in calls of this many...
COST_BLOCK_S = 0.03  # ...and at least this long
COST_REPEATS = 5
COST_SECONDS = 0.3
REVERSAL_DT = 1e-4
QUICK_REVERSAL_STEPS = (10, 30, 100, 300, 1000, 3000, 10000)
FULL_REVERSAL_STEPS = QUICK_REVERSAL_STEPS + (30000, 100000)
REVERSAL_FLOOR = 1e-17  # an exact return (distance 0) is drawn here, below any round-off


# ---------------------------------------------------------------------------------------------------- tasks
def reference_task(scene: str, dt_min: float):
    """Positions at the horizon of the fine RK4 reference (closed form for spring)."""
    from sim.scenes import SCENES, horizon_steps, run_to
    sc = SCENES[scene]
    if sc.exact is not None:
        return sc.exact(sc.horizon)
    steps, dt = horizon_steps(sc.horizon, dt_min / REFERENCE_REFINEMENT)
    sim = sc.make(dt, "rk4")
    run_to(sim, steps)
    return sim.pos.copy()


def _time_steps(scene: str, integrator: str, dt: float, runs: dict, precision: str = "float64") -> tuple[float, int]:
    """(wall seconds, steps) of calls of COST_CALL steps, at least COST_STEPS of them and COST_BLOCK_S of wall time
    (a tiny scene's steps take nanoseconds: a block that short would time the machine's jitter), from the run
    kept in `runs` for this dt (a
    fresh one from the scene's start when there is none, or after a blow-up; a blown-up call is not counted: its
    guard replays the good steps, which would time the guard, not the steps)."""
    from sim import BlowUp
    from sim.scenes import make_run
    done, wall = 0, 0.0
    while done < COST_STEPS or wall < COST_BLOCK_S:
        fresh = dt not in runs
        if fresh:
            runs[dt] = make_run(scene, dt, integrator, precision)
            runs[dt].step(1)  # the first call (cache load, first force evaluation) outside the timing
        sim = runs[dt]
        t0 = time.perf_counter()
        try:
            sim.step(COST_CALL)
        except BlowUp:
            del runs[dt]
            if fresh:
                return math.inf, 1  # it blows up within its first call: no cost to speak of
            continue
        wall += time.perf_counter() - t0
        done += COST_CALL
    return wall, done


def cost_task(scene: str, integrator: str, dts, precision: str = "float64"):
    """Wall seconds per step for each dt of one scene x integrator: the least of interleaved timings (a round
    times every dt once, so a busy spell of a shared machine hits them alike), until COST_REPEATS rounds and
    COST_SECONDS per dt have been spent. Every dt is timed over the same calls of COST_CALL steps, so the
    per-call overhead is shared alike and the cost per simulated second measures the steps, not the calls: where
    a step costs the same at dt and 2 dt, doubling dt halves it (measured: README). The runs go on from round to
    round, past the horizon where needed (a step's cost, not the trajectory's accuracy, is what is timed)."""
    best = {dt: math.inf for dt in dts}
    spent = {dt: 0.0 for dt in dts}
    runs = {}
    rounds = 0
    while rounds < COST_REPEATS or min(spent.values()) < COST_SECONDS:
        for dt in dts:
            if math.isinf(best[dt]) and rounds > 0:
                continue  # blew up at once last round too
            wall, steps = _time_steps(scene, integrator, dt, runs, precision)
            best[dt] = min(best[dt], wall / steps)
            spent[dt] += wall if math.isfinite(wall) else COST_SECONDS
        rounds += 1
    return {"scene": scene, "integrator": integrator, "precision": precision, "cost": best}


def sweep_task(scene: str, integrator: str, dt: float, reference, label: str = "fixed"):
    """One accuracy row (the cost is added from `cost_task`); `label` "mixed": in the mixed precision."""
    from sim.scenes import SCENES, accuracy_run
    precision = "mixed" if label == "mixed" else "float64"
    acc = accuracy_run(scene, integrator, dt, reference, precision)
    row = {"scene": scene, "integrator": integrator, "dt": acc.dt, "dt_requested": dt, "mode": label,
           "precision": precision,
           "steps": acc.steps, "sim_time": acc.sim_time, "particles": SCENES[scene].make(acc.dt, integrator).n,
           "error": acc.error, "energy_drift": acc.energy_drift, "energy_error_max": acc.energy_error_max,
           "collision_gain": acc.collision_gain, "blowup": acc.blowup}
    row["host"] = os.uname().nodename
    row["pid"] = os.getpid()
    return row


def add_costs(rows, costs):
    """Into each row: cost per step, per simulated second, and particle-steps/s, from `cost_task` results."""
    by_key = {(c["scene"], c["integrator"], c["precision"]): c["cost"] for c in costs}
    for r in rows:
        per_step = by_key[(r["scene"], r["integrator"], r["precision"])][r["dt"]]
        r.update(cost_per_step_s=per_step, wall_per_sim_s=per_step / r["dt"],
                 particle_steps_per_s=r["particles"] / per_step)


def order_task(scene: str, integrator: str, reference):
    """The measured order of convergence over sim.scenes.ORDER_DTS (no cost: accuracy only)."""
    from sim.scenes import ORDER_DTS, THEORY_ORDER, accuracy_run, convergence_order
    dts = ORDER_DTS[scene][integrator]
    runs = [accuracy_run(scene, integrator, dt, reference) for dt in dts]
    return {"scene": scene, "integrator": integrator, "order": convergence_order([r.dt for r in runs],
                                                                               [r.error for r in runs]),
            "theory_order": THEORY_ORDER[integrator], "order_dts": " ".join(f"{r.dt:.3g}" for r in runs),
            "order_errors": " ".join(f"{r.error:.3g}" for r in runs)}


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


def auto_dt_of(scene: str) -> float:
    """The auto time step of the scene's params, rounded to end at the horizon (sim.scenes.horizon_steps)."""
    from sim.scenes import SCENES, horizon_steps
    from sim.timestep import auto_dt
    sim = SCENES[scene].make(1e-4, "verlet")
    return horizon_steps(SCENES[scene].horizon, auto_dt(sim.params, spring_on=sim.picked is not None,
                                                        n_particles=sim.n))[1]


SCHEDULER_TIMEOUT = 10  # s to reach a given dask scheduler before the chart says it cannot


class ChartError(Exception):
    """A chart that cannot run where it was asked to (a scheduler out of reach, an output it cannot write)."""


def _client(scheduler):
    from distributed import Client, LocalCluster
    if scheduler:
        import logging
        quiet = logging.getLogger("distributed")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)  # a failed connect logs dozens of lines; ours is one
        try:
            return Client(scheduler, timeout=SCHEDULER_TIMEOUT), None
        except Exception as e:  # OSError, TimeoutError, ValueError for a malformed address
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ChartError(f"--scheduler {scheduler}: cannot reach a dask scheduler there within "
                             f"{SCHEDULER_TIMEOUT} s ({first})") from None
        finally:
            quiet.setLevel(level)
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
        from sim.scenes import ORDER_DTS
        finest = {s: min(dts_of[s] + tuple(d for i in integrators for d in ORDER_DTS.get(s, {}).get(i, ())))
                  for s in scenes}
        from sim.scenes import horizon_steps, SCENES
        dts_of = {s: tuple(horizon_steps(SCENES[s].horizon, dt)[1] for dt in dts_of[s]) for s in scenes}
        autos = {s: auto_dt_of(s) for s in scenes}
        refs = {s: client.submit(reference_task, s, finest[s], pure=False) for s in scenes}
        futures = [client.submit(sweep_task, s, i, dt, refs[s], pure=False)
                   for s in scenes for i in integrators for dt in dts_of[s]]
        futures += [client.submit(sweep_task, s, "verlet", autos[s], refs[s], "auto", pure=False) for s in scenes]
        futures += [client.submit(cost_task, s, i, dts_of[s] + ((autos[s],) if i == "verlet" else ()), pure=False)
                    for s in scenes for i in integrators]
        if "verlet" in integrators:  # the verlet sweep again in the mixed precision, costs and all
            futures += [client.submit(sweep_task, s, "verlet", dt, refs[s], "mixed", pure=False)
                        for s in scenes for dt in dts_of[s]]
            futures += [client.submit(cost_task, s, "verlet", dts_of[s], "mixed", pure=False) for s in scenes]
        futures += [client.submit(order_task, s, i, refs[s], pure=False)
                    for s in scenes if s in ORDER_DTS for i in integrators]
        stab = [client.submit(stability_task, s, i, pure=False) for s in scenes for i in integrators]
        steps = QUICK_REVERSAL_STEPS if quick else FULL_REVERSAL_STEPS
        rev = [client.submit(reversibility_task, s, i, steps, pure=False)
               for s in (reversal_scenes or ()) for i in integrators]
        total = len(futures) + len(stab) + len(rev)
        rows, stability, reversal, orders, costs = [], [], [], [], []
        for k, fut in enumerate(as_completed(futures + stab + rev), 1):
            result = fut.result()
            if "largest_stable_dt" in result:
                stability.append(result)
            elif "order" in result:
                orders.append(result)
            elif "cost" in result:
                costs.append(result)
            elif "reversal" in result:
                reversal.append(result)
            else:
                rows.append(result)
            if progress:
                what = (f" dt={result['dt']:.3g}" if "dt" in result else " reversibility" if "reversal" in result
                        else " order" if "order" in result else " cost" if "cost" in result else " stability")
                progress(f"[{k}/{total}] {result['scene']} {result['integrator']}{what}"
                         f"  ({time.perf_counter() - t0:.0f} s)")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    add_costs(rows, costs)
    key = lambda r: (r["scene"], r["integrator"], r.get("mode", ""), r.get("dt", 0))
    rows.sort(key=key)
    stability.sort(key=lambda r: (r["scene"], INTEGRATORS.index(r["integrator"])))
    _write_csv(out / "sweep.csv", rows)
    orders.sort(key=lambda r: (r["scene"], INTEGRATORS.index(r["integrator"])))
    _write_csv(out / "stability.csv", stability)
    if orders:
        _write_csv(out / "orders.csv", orders)
    (out / "stability.md").write_text(stability_markdown(stability) + "\n" + orders_markdown(orders)
                                      + "\n" + cost_markdown(rows))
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


def orders_markdown(orders) -> str:
    lines = ["| scene | integrator | measured order | theory | time steps |", "|---|---|---|---|---|"]
    for r in orders:
        lines.append(f"| {r['scene']} | {r['integrator']} | {r['order']:.3f} | {r['theory_order']} | "
                     f"{r['order_dts']} |")
    return "\n".join(lines) + "\n"


def cost_ratios(rows) -> list[dict]:
    """For each scene x fixed integrator, cost(dt) / cost(2 dt) of neighbouring rows (2 when doubling dt halves
    the cost), for the rows that reached the horizon."""
    out = []
    groups = {}
    for r in rows:
        if r["mode"] == "fixed" and not r["blowup"] and math.isfinite(r["wall_per_sim_s"]):
            groups.setdefault((r["scene"], r["integrator"]), {})[r["dt"]] = r["wall_per_sim_s"]
    for (scene, integ), by_dt in sorted(groups.items()):
        for dt in sorted(by_dt):
            twice = next((d for d in by_dt if math.isclose(d, 2 * dt, rel_tol=1e-9)), None)
            if twice is not None:
                out.append({"scene": scene, "integrator": integ, "dt": dt, "ratio": by_dt[dt] / by_dt[twice]})
    return out


def cost_markdown(rows) -> str:
    ratios = cost_ratios(rows)
    if not ratios:
        return ""
    worst = max(ratios, key=lambda r: abs(r["ratio"] - 2.0))
    lines = [f"cost(dt) / cost(2 dt) over {len(ratios)} pairs of fixed rows: {min(r['ratio'] for r in ratios):.3f} to "
             f"{max(r['ratio'] for r in ratios):.3f} (2 = halving; furthest from it: {worst['scene']} "
             f"{worst['integrator']} at dt = {worst['dt']:.3g})"]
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


PANELS = (("error", "error at the horizon (spring: phase space; else RMS position)"),
          ("energy_error_max", "largest energy error over the run / energy in play"))


def plot_work_precision(rows, scenes, integrators, out):
    """Two panels per scene, both against cost: the error at the horizon, and the largest ledger-corrected energy
    error over the run (bounded for the symplectic methods, growing for Euler)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter
    fig, axes = plt.subplots(len(PANELS), len(scenes), figsize=(5.2 * len(scenes), 4.0 * len(PANELS)),
                             squeeze=False)
    for row_axes, (key, label) in zip(axes, PANELS):
        for ax, scene in zip(row_axes, scenes):
            for integ in integrators:
                pts = [(r["wall_per_sim_s"], r[key]) for r in rows
                       if r["scene"] == scene and r["integrator"] == integ and r["mode"] == "fixed"
                       and math.isfinite(r[key]) and r[key] > 0 and math.isfinite(r["wall_per_sim_s"])]
                if pts:
                    x, y = zip(*sorted(pts))
                    ax.loglog(x, y, "o-", color=COLORS[integ], label=integ)
            pts = [(r["wall_per_sim_s"], r[key]) for r in rows
                   if r["scene"] == scene and r["mode"] == "mixed" and math.isfinite(r[key]) and r[key] > 0
                   and math.isfinite(r["wall_per_sim_s"])]
            if pts:
                x, y = zip(*sorted(pts))
                ax.loglog(x, y, "s--", color=COLORS["verlet"], mfc="none", label="verlet, mixed precision")
            for r in rows:
                if r["scene"] == scene and r["mode"] == "auto" and math.isfinite(r[key]) and r[key] > 0:
                    ax.loglog([r["wall_per_sim_s"]], [r[key]], "*", ms=16, color="black",
                              label=f"auto dt = {r['dt']:.2g} (verlet)")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_title(scene)
            ax.set_xlabel(f"cost: wall s per simulated s (least of {COST_REPEATS}+ timings of {COST_STEPS} steps)")
            ax.set_ylabel(label, fontsize=8)
            _grid_and_legend(ax)
    _save_figure(fig, out, "work_precision", "Work-precision: error against cost (lower left is better); the cost "
                 "is per step from interleaved, repeated, equally chunked timings, divided by dt")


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
        color = "#000000" if mode == "auto" else COLORS[integ]
        rgb = [int(color[k:k + 2], 16) for k in (1, 3, 5)]
        rec.log(f"chart/{scene}/{integ}/{mode}", rr.Points2D(pts, labels=[f"dt={r['dt']:.3g}" for r in rs],
                                                              colors=[rgb], radii=0.03), static=True)
        if len(pts) > 1:
            rec.log(f"chart/{scene}/{integ}/{mode}/line", rr.LineStrips2D([pts], colors=[rgb]), static=True)
    rec.log("chart/stability", rr.TextDocument(stability_markdown(stability), media_type="text/markdown"),
            static=True)
    rec.flush()
    rec.disconnect()


def _writable_folder(out) -> pathlib.Path:
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise ChartError(f"--out {out}: not a folder; give a folder for the chart's files")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".particle-lab-write-test"
        probe.write_bytes(b"x")
        probe.unlink()
    except OSError as e:
        raise ChartError(f"--out {out}: cannot write there ({e.strerror or e})") from None
    return out


def main_chart(args) -> int:
    scenes = tuple(args.scene) if args.scene else ("spring", "crystal", "drop")
    integrators = tuple(args.integrators) if args.integrators else INTEGRATORS
    try:
        _writable_folder(args.out)
        rows, stability = run_chart(scenes, integrators, args.dts, args.out, args.quick, args.scheduler,
                                    progress=lambda m: print(m, file=sys.stderr, flush=True),
                                    reversal_scenes=() if args.no_reversibility else ("crystal", "liquid"))
    except ChartError as e:
        print(f"particle-lab: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the disk filled or failed while the chart wrote its files
        print(f"particle-lab: error: writing the chart to {args.out} failed ({e.strerror or e})", file=sys.stderr)
        return 2
    print((pathlib.Path(args.out) / "stability.md").read_text())
    print(f"wrote {args.out}/sweep.csv, stability.csv, stability.md, work_precision.png/.svg, stability.png/.svg, "
          f"reversibility.csv, reversibility.png/.svg, chart.rrd")
    return 0
