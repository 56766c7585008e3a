"""Speed against accuracy: stability limits against theory, orders of convergence, the blow-up guard beyond the
limits, the auto time step, and the chart command."""

import math
import csv
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from sim import BlowUp, Params, Simulation
from sim.collision import Collider, collide_step, new_hits
from sim.scenes import SCENES, THEORY_LIMIT, largest_stable_dt, run_to, steps_for
from sim.timestep import auto_dt

SPRING = SCENES["spring"]


@pytest.mark.parametrize("integrator", ["symplectic_euler", "verlet", "rk4"])
def test_spring_stability_limit_agrees_with_theory(integrator):
    dt, capped = largest_stable_dt("spring", integrator)
    assert not capped
    measured = SPRING.omega * dt
    assert measured == pytest.approx(THEORY_LIMIT[integrator], rel=0.05)


def test_explicit_euler_is_unstable_for_every_dt():
    # On the oscillator, explicit Euler multiplies the energy by exactly (1 + (omega dt)^2) every step.
    for z, steps in ((0.01, 2000), (0.1, 200), (0.5, 20)):
        dt = z / SPRING.omega
        sim = SPRING.make(dt, "euler")
        e0 = sim.energy().kinetic + sim.energy().spring
        sim.step(steps)
        e = sim.energy().kinetic + sim.energy().spring
        assert e / e0 == pytest.approx((1 + z * z) ** steps, rel=1e-6)
        assert e / e0 > 1.2  # it grew: no dt is small enough to stop it
    # ... so the "largest stable dt" found only reflects how long the run is watched: tiny.
    dt, _ = largest_stable_dt("spring", "euler")
    assert SPRING.omega * dt < 0.05


@pytest.mark.parametrize("limit", [3e-4, 2e-6, 5e-7, 0.02])
def test_the_bisection_runs_the_smallest_dt_only_when_nothing_larger_passed(monkeypatch, limit):
    # A criterion that passes up to `limit`: the answer brackets it to the bisection's 0.1%, and the longest run
    # (the smallest dt, 1.2 million steps of `drop`) is asked for only when every dt tried above it failed.
    import sim.scenes as scenes
    asked = []
    monkeypatch.setattr(scenes, "stable", lambda scene, integrator, dt: asked.append(dt) or dt <= limit)
    dt, capped = largest_stable_dt("drop", "verlet")
    if limit >= 0.01:
        assert (dt, capped) == (0.01, True) and asked == [0.01]
    elif limit < 1e-6:
        assert (dt, capped) == (0.0, False) and 1e-6 in asked
    else:
        assert not capped and limit / 1.001 <= dt <= limit
        assert (1e-6 in asked) == (limit < 1e-4)  # 1e-4, the first mid-point, passes for the larger limit


def spring_error(integrator, dt):
    sim = SPRING.make(dt, integrator)
    run_to(sim, steps_for(SPRING.horizon, dt))
    return float(np.abs(sim.pos - SPRING.exact(sim.time)).max())


@pytest.mark.parametrize("integrator,order", [("euler", 1), ("symplectic_euler", 1), ("verlet", 2), ("rk4", 4)])
def test_each_integrator_converges_at_its_order(integrator, order):
    # Halving dt divides the error by 2^p; measured on omega dt from 0.04 to 0.01 (800 to 3200 steps that end
    # exactly at the horizon), where the methods are in their asymptotic range and the RK4 error is still far
    # above rounding; explicit Euler's growing amplitude needs 4x smaller steps to get there. Tolerance: the
    # ratio within 15% of 2^p.
    first = 3200 if integrator == "euler" else 800
    dts = [SPRING.horizon / (first * 2 ** k) for k in range(3)]
    errors = [spring_error(integrator, dt) for dt in dts]
    ratios = [errors[k] / errors[k + 1] for k in range(2)]
    for r in ratios:
        assert r == pytest.approx(2 ** order, rel=0.15)


@pytest.mark.parametrize("integrator", ["euler", "symplectic_euler", "verlet", "rk4"])
def test_beyond_the_limit_the_guard_catches_it(integrator):
    limit = max(THEORY_LIMIT[integrator], 0.5) / SPRING.omega
    dt = min(1.1 * limit, 0.01)
    sim = SPRING.make(dt, integrator)
    with pytest.raises(BlowUp) as exc:
        run_to(sim, 100_000)
    msg = str(exc.value)
    assert "particle 0" in msg and "step" in msg and "time step" in msg
    assert np.all(np.isfinite(sim.pos)) and np.all(np.isfinite(sim.vel))  # never a silent NaN


def test_auto_time_step_is_stable_and_no_smaller_than_needed():
    for n in (3, 30, 100):
        p = Params(grid_size=n)
        dt = auto_dt(p)
        sim = Simulation(p.replace(dt=dt))
        sim.step(2000)  # no blow-up
        assert 0 < dt <= 0.01
    # One particle alone, no gravity: only the spring sets the step; no pairs, no contacts.
    assert auto_dt(Params(grid_size=1, spring_k=1e4, gravity_on=False)) == pytest.approx(0.2 / 100.0)
    # With gravity a face can be hit: a particle falling the box's height moves 1e-3 r0 into it in one step.
    p = Params(grid_size=1, spring_k=1e4, gravity=4.0)
    assert auto_dt(p) == pytest.approx(1e-3 * p.spacing / math.sqrt(8.0)) and auto_dt(p) < 0.2 / 100.0


def test_collision_tests_only_the_obstacles_listed_for_the_cell():
    # A particle under the floor is resolved when its cell lists the floor, and left alone when the (wrong on
    # purpose) list is empty: the kernel really looks only at the cell's obstacles.
    from sim.scene import FLOOR
    from sim.shapes import pack_shapes
    table = pack_shapes([FLOOR])
    for mask, expect_moved in ((1, True), (0, False)):
        old = np.array([[0.5, 0.01]])
        pos = np.array([[0.5, -0.01]])
        vel = np.array([[0.0, -1.0]])
        # One cell of side 10 at (0, -10): the particle's cell, with the obstacle list `mask`.
        c = Collider(old_pos=old, old_vel=vel.copy(), force=np.zeros((1, 2)), friction=0.5, table=table,
                     all_bits=1, masks=np.array([mask], np.int64), ix0=0, iy0=-1, ncx=1, ncy=1, h=10.0,
                     inv_h=0.1, log_rows=np.empty((0, 6)), log_count=np.zeros(1, np.int64))
        result = collide_step(pos, vel, 0.0, c, new_hits(1), 100.0, 1e9)
        assert (pos[0, 1] == 0.0) == expect_moved and (result.collisions == 1) == expect_moved
        # The floor took the particle's momentum change along its normal: from -1 to +friction.
        assert result.impulse == (pytest.approx(1.5) if expect_moved else 0.0)


@pytest.mark.slow  # two minutes: the whole quick sweep on a dask cluster
def test_chart_quick_writes_every_row(tmp_path):
    out = tmp_path / "chart"
    r = subprocess.run([sys.executable, "-m", "lab", "chart", "--quick", "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("sweep.csv", "stability.csv", "stability.md", "work_precision.png", "work_precision.svg",
                 "stability.png", "stability.svg", "reversibility.csv", "reversibility.png", "reversibility.svg",
                 "chart.rrd"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    from lab.chart import QUICK_DTS
    # The dt used divides the horizon: 1.2 / 6000 is 0.00019999999999999998, the 2e-4 asked for.
    expected = {(s, i, float(f"{dt:.12g}")) for s, dts in QUICK_DTS.items() for i in
                ("euler", "symplectic_euler", "verlet", "rk4") for dt in dts}
    got = {(r["scene"], r["integrator"], float(f"{float(r['dt']):.12g}")) for r in rows if r["mode"] == "fixed"}
    assert got == expected
    assert sum(r["mode"] == "auto" for r in rows) == 3
    # The verlet sweep again in the mixed precision, at the same dts. On the crystal (the list's float32 law) the
    # coarsest dt's error is the step's, the same to 1%; at the finest float32 shows (measured: 1.47e-9 against
    # 1.40e-9). On the spring (no pairs) the same bits
    fixed = {(r["scene"], float(r["dt"])): r for r in rows if r["mode"] == "fixed" and r["integrator"] == "verlet"}
    mixed = {(r["scene"], float(r["dt"])): r for r in rows if r["mode"] == "mixed"}
    assert set(mixed) == set(fixed) and all(r["precision"] == "mixed" for r in mixed.values())
    crystal_dts = sorted(dt for scene, dt in mixed if scene == "crystal")
    error = lambda table, dt: float(table[("crystal", dt)]["error"])
    assert error(mixed, crystal_dts[-1]) == pytest.approx(error(fixed, crystal_dts[-1]), rel=0.01)
    assert error(mixed, crystal_dts[0]) > error(fixed, crystal_dts[0])
    for (scene, dt), row in mixed.items():
        if scene == "spring":
            assert row["error"] == fixed[(scene, dt)]["error"]
        assert math.isfinite(float(row["wall_per_sim_s"]))
    stab = list(csv.DictReader(open(out / "stability.csv")))
    assert len(stab) == 12
    # Doubling dt halves the cost: every pair within 20% of 2 on this machine in one quick run (the README's
    # figure); a shared CI machine is noisier, so only the median is held here, to 15%.
    from lab.chart import cost_ratios
    timed = [dict(row, dt=float(row["dt"]), wall_per_sim_s=float(row["wall_per_sim_s"])) for row in rows]
    ratios = [c["ratio"] for c in cost_ratios(timed)]
    assert len(ratios) >= 30 and abs(float(np.median(ratios)) - 2.0) < 0.3, ratios
    reversal = list(csv.DictReader(open(out / "reversibility.csv")))
    from lab.chart import QUICK_REVERSAL_STEPS
    assert len(reversal) == 2 * 4 * len(QUICK_REVERSAL_STEPS)  # crystal and liquid, four integrators
    at_1000 = {(r["scene"], r["integrator"]): float(r["distance_over_r0"]) for r in reversal if r["steps"] == "1000"}
    for scene in ("crystal", "liquid"):
        assert at_1000[(scene, "verlet")] < 1e-12 < at_1000[(scene, "euler")]
    assert "[" in r.stderr or "/" in r.stderr  # progress was shown


# ---------------------------------------------------------------------------------------------- numbers to trust
from sim.scenes import ORDER_DTS, THEORY_ORDER, accuracy_run, convergence_order, horizon_steps  # noqa: E402


@pytest.mark.parametrize("scene", list(SCENES))
def test_every_run_ends_exactly_at_the_horizon(scene):
    sc = SCENES[scene]
    acc = accuracy_run(scene, "verlet", 1.7003e-4, reference=np.zeros((sc.make(1e-4, "verlet").n, 2)))
    assert acc.sim_time == pytest.approx(sc.horizon, rel=1e-12) and acc.steps * acc.dt == pytest.approx(sc.horizon)
    assert acc.dt != 1.7003e-4 and acc.dt == pytest.approx(1.7003e-4, rel=0.01)  # the dt used is reported
    assert horizon_steps(0.1, 2e-4) == (500, 0.1 / 500)


@pytest.mark.parametrize("integrator", list(THEORY_ORDER))
def test_the_springs_measured_order_is_within_0_15_of_theory(integrator):
    dts = ORDER_DTS["spring"][integrator]
    errors = [accuracy_run("spring", integrator, dt).error for dt in dts]
    assert convergence_order(dts, errors) == pytest.approx(THEORY_ORDER[integrator], abs=0.15)


def test_the_auto_step_lands_on_the_verlet_curve():
    # Its error is no larger than that of the fixed verlet row with the next larger dt of the quick sweep.
    from lab.chart import QUICK_DTS, auto_dt_of, reference_task
    for scene in SCENES:
        dt = auto_dt_of(scene)
        larger = min(d for d in QUICK_DTS[scene] if d > dt)
        ref = reference_task(scene, min(QUICK_DTS[scene]))
        auto = accuracy_run(scene, "verlet", dt, ref).error
        assert auto <= accuracy_run(scene, "verlet", larger, ref).error, scene


def test_symplectic_energy_error_stays_bounded_and_eulers_grows():
    # The largest energy error over one horizon and over ten: bounded for verlet, growing for explicit Euler.
    # Checked every 1 ms, 20 times a period: a coarser look (say every half period) aliases the oscillating error.
    from sim.watchdog import Watchdog
    growth = {}
    for integrator in ("verlet", "euler"):
        sim = SPRING.make(2e-5, integrator)
        dog = Watchdog()
        dog.check(sim)
        worst = []
        for horizons in range(10):
            for _ in range(100):
                sim.step(50)
                dog.check(sim)
            worst.append(dog.energy_error)
        growth[integrator] = worst[-1] / worst[0]
    assert growth["verlet"] < 1.5 and growth["euler"] > 5


@pytest.mark.slow  # two charts of the spring scene: about a minute on two cores
def test_the_chart_on_a_real_cluster_gives_the_local_clusters_rows(tmp_path):
    import os
    import socket
    import time
    dask = str(pathlib.Path(sys.executable).with_name("dask"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(2)
        procs += [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                                    "--no-dashboard"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL) for _ in range(2)]
        common = ("chart", "--quick", "--scene", "spring", "--no-reversibility")
        cluster = subprocess.run([sys.executable, "-m", "lab", *common, "--scheduler", address, "--out",
                                  str(tmp_path / "cluster")], cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert cluster.returncode == 0, cluster.stderr[-3000:]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    local = subprocess.run([sys.executable, "-m", "lab", *common, "--out", str(tmp_path / "local")], cwd=ROOT,
                           capture_output=True, text=True, timeout=600)
    assert local.returncode == 0, local.stderr[-3000:]
    physics = ("scene", "integrator", "mode", "dt", "steps", "error", "energy_drift", "energy_error_max")

    def rows(name):
        return sorted(tuple(r[k] for k in physics) for r in csv.DictReader(open(tmp_path / name / "sweep.csv")))

    # four integrators at five dts, the auto row, and verlet's five again in mixed precision
    assert rows("cluster") == rows("local") and len(rows("local")) == 4 * 5 + 1 + 5
    assert open(tmp_path / "cluster" / "orders.csv").read() == open(tmp_path / "local" / "orders.csv").read()
