"""The command line: the headless run's JSON, --verify, one-line errors with exit code 2, bench output, the heat
bath and the scenes, `measure`."""

import csv
import json

import numpy as np
import pytest

from conftest import run_cli

REQUIRED = ["particles", "frames", "steps", "sim_time", "wall_s", "particle_steps_per_s", "energy_initial",
            "energy_final", "max_verify_error", "clamp_hits", "nan", "collisions", "max_penetration", "escaped"]


def test_run_json_has_the_fields():
    r = run_cli("run", "--frames", 20, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    for key in REQUIRED:
        assert key in report
    assert report["particles"] == 9 and report["frames"] == 20 and report["steps"] == 200
    assert report["sim_time"] == pytest.approx(200 * 1e-4)
    assert report["nan"] is False and report["max_penetration"] == 0.0


def test_run_verify_reports_the_largest_deviation():
    r = run_cli("run", "--frames", 5, "--grid-size", 20, "--verify", 7, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["particles"] == 400 and report["steps"] == 50
    assert report["max_verify_error"] is not None and report["max_verify_error"] < 1e-10


@pytest.mark.parametrize("args,field", [
    (["--dt", "-1"], "--dt = -1"), (["--dt", "nan"], "--dt = nan"), (["--grid-size", "0"], "--grid-size = 0:"),
    (["--grid-size", "100000"], "--grid-size = 100000:"), (["--friction", "2"], "--friction = 2"),
    (["--lambda", "-3"], "--lambda = -3"), (["--integrator", "leapfrog"], "integrator"),
    (["--grid-size", "abc"], "grid-size"), (["--verify", "-2"], "--verify = -2"), (["--frames", "-1"], "--frames = -1"),
    (["--thermostat", "-1"], "--thermostat T = -1"), (["--thermostat", "0.1,0"], "--thermostat TAU = 0"),
    (["--thermostat", "warm"], "thermostat_target"), (["--scene", "plasma"], "scene"),
    (["--seed", "-1"], "--seed = -1"),
])
def test_bad_arguments_give_one_line_and_exit_2(args, field):
    frames = [] if "--frames" in args else ["--frames", "3"]
    r = run_cli("run", *frames, *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0]
    assert r.stdout == ""


def test_blowup_exits_3_and_reports_it():
    r = run_cli("run", "--frames", 200, "--integrator", "euler", "--dt", "0.01", "--lambda", "100",
                "--force-limit", "1e12", "--grid-size", "6", "--no-gravity", "--json")
    assert r.returncode == 3
    report = json.loads(r.stdout)
    assert report["nan"] is True and report["blowup"]["particle"] >= 0 and report["blowup"]["step"] >= 1
    assert "particle" in r.stderr and "step" in r.stderr


@pytest.mark.parametrize("args,field", [(["--grid-size", "0"], "--grid-size = 0"),
                                        (["--lambda", "-3"], "--lambda = -3"),
                                        (["--load", "SNAPSHOT", "--friction", "2"], "--friction = 2")])
def test_a_bad_argument_is_one_line_when_numba_would_compile_first(tmp_path, monkeypatch, capsys, args, field):
    """With an empty numba cache the run says it is compiling, but only once every flag and file passed its
    checks: a bad one is still one line (the cache is faked empty here; the suite's is warm)."""
    import lab.warmup
    from lab.cli import main
    from sim import Params, Simulation
    snapshot = Simulation(Params(grid_size=3)).save(tmp_path / "run.npz")
    monkeypatch.setattr(lab.warmup, "kernels_cached", lambda: False)
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--frames", "1"] + [str(snapshot) if a == "SNAPSHOT" else a for a in args])
    lines = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and len(lines) == 1 and field in lines[0], lines


def test_the_compile_notice_is_said_when_the_cache_is_empty(monkeypatch, capsys):
    import lab.warmup
    from lab.cli import main
    monkeypatch.setattr(lab.warmup, "kernels_cached", lambda: False)
    assert main(["run", "--frames", "1", "--grid-size", "2", "--json"]) == 0
    assert "numba is compiling" in capsys.readouterr().err


def test_bench_json_rows():
    r = run_cli("bench", "--sizes", "100,400", "--seconds", "0.2", "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert [row["particles"] for row in rows] == [100, 400]
    assert all(row["particle_steps_per_s"] > 0 and row["compile_s"] >= 0 for row in rows)
    # Both precisions at every size, interleaved: the mixed forces within float32's precision of float64's
    for row in rows:
        assert row["precision_rate_mixed"] > 0 and row["precision_ratio_mixed_float64"] > 0
        assert 1e-9 < row["precision_force_error_max"] <= 1e-4 and row["precision_force_error_rms"] <= 1e-4


def test_bench_recording_times_the_same_run_with_and_without_a_recording():
    r = run_cli("bench", "--recording", "--sizes", "100", "--frames", 3, "--json")
    assert r.returncode == 0, r.stderr
    every, budgeted = json.loads(r.stdout)
    assert every["particles"] == budgeted["particles"] == 100 and every["budget"] is None
    assert every["logged_frames"] == 3 and every["rrd_bytes"] > 0  # every timed frame, the initial one apart
    assert budgeted["budget"] == 0.15 and 0 <= budgeted["logged_frames"] <= 3
    assert every["wall_on_s"] > 0 and every["wall_off_s"] > 0 and every["wall_no_state_s"] > 0
    # The full state (float64 positions, velocities, forces at keyframes, a step count each frame) adds bytes.
    assert every["rrd_bytes_per_logged_frame"] > every["rrd_bytes_per_logged_frame_no_state"]
    # Three frames in three blocks (fewer than RECORDING_BLOCKS), each giving an overhead; the overall one is
    # over the runs' whole time
    assert len(every["overheads"]) == every["rounds"] == 3 and every["threads_s"] >= 0
    assert every["overhead"] == pytest.approx(every["wall_on_s"] / every["wall_off_s"] - 1.0)
    assert 0 < every["close_s"] < every["wall_on_s"]  # closing the recording is part of its run's time


def test_bench_recording_drives_one_simulation_in_every_mode(monkeypatch, tmp_path):
    # Separate simulations favoured the one made first (the run without a recording): the three modes step the
    # same one, each recording logging the frames of its own blocks.
    import lab.bench as bench
    made = []

    class Counted(bench.Simulation):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)
    monkeypatch.setattr(bench, "Simulation", Counted)
    row = bench.bench_recording(100, frames=6, rounds=3, tmpdir=tmp_path)
    assert len(made) == 2  # the warm-up's, and the one the three modes share
    assert made[1].frame == 1 + 3 * 6 and row["logged_frames"] == 6  # all blocks stepped it; each recording its own


def test_bench_finds_the_threads_a_recording_starts_and_their_cpu_time():
    """What bench --recording charges a recording, and its budget counts: the CPU time of the named threads
    started with it (a busy one here), not of the interpreter's own."""
    import ctypes
    import threading
    import time

    from lab.thread_time import ThreadClock, started_threads, thread_seconds
    before = set(thread_seconds())
    stop, named = threading.Event(), threading.Event()

    def spin():
        ctypes.CDLL(None).prctl(15, b"busy-writer", 0, 0, 0)  # PR_SET_NAME: named as Rerun names its threads
        named.set()
        while not stop.is_set():
            sum(range(1000))
    worker = threading.Thread(target=spin, name="busy-writer")
    worker.start()
    try:
        named.wait(5)
        found = started_threads(before)
        assert found == {str(worker.native_id)}
        wall0, clock = time.perf_counter(), ThreadClock(found)
        time.sleep(0.3)
        while clock.seconds() <= 0.05 and time.perf_counter() - wall0 < 10:  # (a loaded machine: a while longer)
            time.sleep(0.05)
        ran = clock.seconds()
        wall = time.perf_counter() - wall0
    finally:
        stop.set()
        worker.join()
    assert 0.05 < ran <= wall + 0.01  # it ran (the main thread sleeps), one thread: never more than the wall time


def test_replay_of_a_missing_file_is_a_one_line_error(tmp_path):
    r = run_cli("replay", tmp_path / "nothing.rrd")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "no such file" in r.stderr


def test_bench_bad_sizes():
    r = run_cli("bench", "--sizes", "ten")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow  # LAMMPS and our code, side by side: about 40 s on two cores
def test_bench_vs_lammps_runs_both_codes_or_says_what_is_missing():
    from lab.vs_lammps import find_lammps
    r = run_cli("bench", "--vs-lammps", "--sizes", "400", "--repeats", "1", "--json", timeout=600)
    if find_lammps() is None:
        assert r.returncode == 2 and "LAMMPS is not installed" in r.stderr and "[bench]" in r.stderr
        return
    assert r.returncode == 0, r.stderr[-2000:]
    row = json.loads(r.stdout)[0]
    assert row["particles"] == 400 and row["atoms_match"]
    assert row["particle_lab_steps_per_s"] > 0 and row["lammps_steps_per_s"] > 0
    # The same physics: after the run both codes hold the same kind of state (a cold, bound crystal).
    assert row["particle_lab_ke"] == pytest.approx(row["lammps_ke"], rel=0.5)
    assert row["particle_lab_pe"] < 0 and row["lammps_pe"] < 0
    assert row["particle_lab_pe"] == pytest.approx(row["lammps_pe"], rel=0.3)
    # particle-lab in the mixed precision too: the same crystal (its trajectory parts from float64's: chaos)
    assert row["particle_lab_mixed_steps_per_s"] > 0 and row["ratio_mixed"] > 0
    assert row["particle_lab_mixed_pe"] == pytest.approx(row["particle_lab_pe"], rel=0.05)  # (measured: 0.2%)


# ---------------------------------------------------------------------------------------------------- instruments
def test_thermostat_brings_the_run_to_its_temperature():
    # 1000 frames of 10 steps: 1 s = 20 time constants of the bath (the block melts on the way, which takes
    # latent heat, so it needs more than a few). One instantaneous T of 100 particles fluctuates by
    # sqrt(2 / N_f) = 10% in the canonical ensemble: 40% is 4 of those (the run differs from machine to machine).
    r = run_cli("run", "--thermostat", "0.05", "--grid-size", 10, "--no-gravity", "--frames", 1000, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["params"]["thermostat_on"] is True and report["params"]["thermostat_target"] == 0.05
    assert report["temperature"] == pytest.approx(0.05, rel=0.4)
    assert report["temperature_over_lambda"] == pytest.approx(report["temperature"] / 0.1)
    assert report["energy_terms_final"]["loss_thermostat"] < 0  # heat went in
    assert report["psi6"] < 0.8  # no longer the square block's... nor a perfect crystal
    for key in ("pressure_virial", "pressure_wall"):
        assert isinstance(report[key], float)


def test_thermostat_tau_and_seed_reach_the_params_and_the_summary_line():
    r = run_cli("run", "--thermostat", "0.02,0.1", "--seed", 7, "--frames", 5, "--grid-size", 4)
    assert r.returncode == 0, r.stderr
    line = next(l for l in r.stdout.splitlines() if l.startswith("T "))
    assert "T/lambda" in line and "pressure virial" in line and "wall" in line and "psi6" in line
    r = run_cli("run", "--thermostat", "0.02,0.1", "--seed", 7, "--frames", 0, "--grid-size", 4, "--json")
    report = json.loads(r.stdout)
    p = report["params"]
    assert (p["thermostat_target"], p["thermostat_tau"], p["seed"]) == (0.02, 0.1, 7)
    assert report["pressure_wall"] is None  # no step yet: no wall figure (null, not NaN: valid JSON)


def test_scene_gas_with_other_flags():
    r = run_cli("run", "--scene", "gas", "--grid-size", 10, "--frames", 20, "--friction", "0.9", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["particles"] == 100 and report["params"]["friction"] == 0.9
    assert report["params"]["gravity_on"] is False and report["params"]["r0"] == 0.025
    assert report["temperature_over_lambda"] == pytest.approx(2.0, rel=0.3)
    assert report["psi6"] < 0.3


def test_measure_writes_g_of_r_and_speeds_and_finds_the_crystal_peaks(tmp_path):
    out = tmp_path / "m"
    r = run_cli("measure", "--scene", "solid", "--frames", 50, "--out", out)
    assert r.returncode == 0, r.stderr
    peaks_line = next(l for l in r.stdout.splitlines() if l.startswith("g(r) peaks at"))
    peaks = [float(part.split(" r0")[0]) for part in peaks_line[len("g(r) peaks at "):].split(", ")]
    assert peaks[0] == pytest.approx(1.0, rel=0.02)  # the nearest neighbours at r0 (r_min is within 0.3%)
    assert peaks[1] == pytest.approx(3 ** 0.5, rel=0.02)  # the triangular lattice's second shell
    with open(out / "g_of_r.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 150 and float(rows[-1]["r_over_r0"]) == pytest.approx(3.0, abs=0.02)
    with open(out / "speeds.csv") as f:
        rows = list(csv.DictReader(f))
    width = float(rows[0]["v_to"]) - float(rows[0]["v_from"])
    assert sum(float(row["density"]) for row in rows) * width == pytest.approx(1.0)
    assert (out / "measure.png").stat().st_size > 10_000
    assert "psi6 0.9" in r.stdout  # a crystal
    ks = next(l for l in r.stdout.splitlines() if "Kolmogorov-Smirnov" in l)
    d, p = float(ks.split(" D ")[1].split(",")[0]), float(ks.split(" p ")[1].split(" ")[0])
    assert 0 < d < 0.1 and p > 0.05 and "(consistent at the 5% level)" in ks  # the bath's Maxwellian start


def _g_of_r(folder):
    with open(folder / "g_of_r.csv") as f:
        rows = list(csv.DictReader(f))
    return np.array([float(row["r_over_r0"]) for row in rows]), np.array([float(row["g"]) for row in rows])


def test_measure_averages_g_of_r_over_the_last_frames(tmp_path):
    # One frame's g of the 400-particle gas is noise (+-0.25 a bin beyond 2 r0, where g is 1; four "peaks" in each
    # of six seeds); the mean over 100 frames is 4.6-7.5 times smoother (six seeds, frames 10 steps apart, so
    # not independent) and keeps the first shell near r0.
    one, mean = tmp_path / "one", tmp_path / "mean"
    r1 = run_cli("measure", "--scene", "gas", "--average", 1, "--out", one)
    r100 = run_cli("measure", "--scene", "gas", "--out", mean)
    assert r1.returncode == 0 and r100.returncode == 0, r1.stderr + r100.stderr
    assert "(the final state)" in r1.stdout and "(the mean of the last 100 frames)" in r100.stdout
    assert "after 200 frames" in r1.stdout and "after 200 frames" in r100.stdout  # the same run's length
    r, g_one = _g_of_r(one)
    _, g_mean = _g_of_r(mean)
    far = r >= 2.0
    assert np.std(g_one[far]) > 2.5 * np.std(g_mean[far])
    assert np.mean(g_mean[far]) == pytest.approx(1.0, abs=0.05)  # the ideal gas's, away from the first shells
    peaks_line = next(l for l in r100.stdout.splitlines() if l.startswith("g(r) peaks at"))
    peaks = [float(part.split(" r0")[0]) for part in peaks_line[len("g(r) peaks at "):].split(", ")]
    assert 1 <= len(peaks) <= 2 and 0.85 < peaks[0] < 1.2


def test_measure_bad_arguments_exit_2():
    r = run_cli("measure", "--r-max", "0")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "r-max" in r.stderr
    r = run_cli("measure", "--average", "0")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--average = 0" in r.stderr


def test_r0_auto_is_the_blocks_own_spacing_and_every_flag_has_help():
    r = run_cli("run", "--frames", "2", "--scene", "solid", "--r0", "auto", "--json")
    report = json.loads(r.stdout)
    assert r.returncode == 0 and report["params"]["r0"] is None and report["params"]["r0_in_force"] > 0
    bad = run_cli("run", "--frames", "2", "--r0", "abc")
    assert bad.returncode == 2 and "'abc' (a number, or 'auto')" in bad.stderr
    text = run_cli("run", "--help").stdout
    for flag in ("--spring-k", "--spring-damping", "--spring-rest-length", "--flush-timeout"):
        after = text.split(flag, 2)[-1].split("\n  -")[0]   # the flag's entry in the options list
        assert len(after.split()) > 2, flag              # more than the metavar: a help text


def test_a_continued_run_says_which_of_its_frames_this_run_stepped(tmp_path):
    saved = tmp_path / "mid.npz"
    r = run_cli("run", "--frames", 30, "--save", saved)
    assert r.returncode == 0 and f"saved the run's state at frame 30 to {saved}" in r.stderr
    r = run_cli("run", "--load", saved, "--frames", 20)
    said = "9 particles, 20 frames (the run's 30-50), 200 steps (the run's 300-500)"
    assert r.returncode == 0 and said in r.stdout, r.stdout
    r = run_cli("run", "--load", saved, "--frames", 20, "--json")
    report = json.loads(r.stdout)
    assert (report["first_frame"], report["frames"], report["first_step"], report["steps"]) == (30, 50, 300, 500)


def test_without_lammps_the_lammps_engine_and_bench_are_one_line_and_exit_2(monkeypatch, capsys):
    import lab.vs_lammps
    from lab.cli import main
    monkeypatch.setattr(lab.vs_lammps, "find_lammps", lambda: None)
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--engine", "lammps", "--frames", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and len(err) == 1 and "--engine lammps: LAMMPS is not installed" in err[0]
    assert main(["bench", "--vs-lammps", "--sizes", "400"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--vs-lammps: LAMMPS is not installed" in err[0]
