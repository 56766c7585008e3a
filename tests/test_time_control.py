"""Time in the user's hands: reverse, snapshots (in memory and in files), resume from a recording, rewind.

Every "bit for bit" here is `np.array_equal` on float64 arrays: a snapshot or a recorded frame continues the run
exactly as it would have gone on."""

import dataclasses
import json
import pathlib
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import rerun as rr

from conftest import FakeClock, run_cli
from lab.history import MAX_BYTES, History
from lab.panel_model import PanelModel, REVERSE_NOTES
from lab.recorder import Recorder
from lab.resume import MissingFrame, read_state, steps_per_frame
from sim import Params, Simulation, matter, snapshot
from sim.scenes import SCENES, reversal_distances
from sim.snapshot import SnapshotError

RERUN = str(pathlib.Path(sys.executable).with_name("rerun"))


@pytest.fixture(scope="module", autouse=True)
def no_analytics():
    subprocess.run([RERUN, "analytics", "disable"], capture_output=True)


def crystal(integrator="verlet"):
    return SCENES["crystal"].make(1e-4, integrator)


def dragged():
    sim = Simulation(Params(grid_size=20))
    sim.pick(0.5, 0.7)
    sim.drag_to(0.3, 0.9)
    return sim


# Scenes that reach every part of the state: the neighbour list and its rebuilds with collisions (demo 20x20),
# the heat bath's random numbers and the wall window (liquid), the brute-force path (3x3 demo), RK4, the spring.
MAKERS = {
    "crystal": crystal,
    "demo_20x20": lambda: Simulation(Params(grid_size=20)),
    "demo_3x3_brute": lambda: Simulation(Params()),
    "liquid_with_bath": lambda: matter.make("liquid"),
    "rk4": lambda: Simulation(Params(grid_size=12, integrator="rk4")),
    "dragged": dragged,
}


# ---------------------------------------------------------------------------------------------------- reverse
def test_reversed_verlet_comes_back_to_the_start_and_euler_does_not():
    distance = {}
    for integrator in ("verlet", "euler"):
        sim = crystal(integrator)
        start = sim.pos.copy()
        sim.step(1000)
        moved = np.sqrt(np.mean(np.sum((sim.pos - start) ** 2, axis=1))) / sim.params.spacing
        sim.reverse()
        sim.step(1000)
        distance[integrator] = np.sqrt(np.mean(np.sum((sim.pos - start) ** 2, axis=1))) / sim.params.spacing
        assert moved > 1e-3  # the crystal did move: coming back means something
    assert distance["verlet"] < 1e-9  # measured: 2.2e-16 r0
    assert distance["euler"] > 1e-6 and distance["euler"] > 1e4 * distance["verlet"]  # measured: 3.1e-4 r0


def test_reverse_negates_the_velocities_and_keeps_the_conserved_energy():
    sim = matter.make("gas", n_side=10)
    sim.apply_live(sim.params.replace(thermostat_on=False))
    sim.step(100)
    vel = sim.vel.copy()
    e = sim.energy()
    sim.reverse()
    assert np.array_equal(sim.vel, -vel)
    assert sim.energy().total_plus_ledger == pytest.approx(e.total_plus_ledger, rel=1e-14)


def test_reversal_distances_grow_with_chaos():
    d = reversal_distances(lambda: SCENES["crystal"].make(1e-4, "verlet"), [10, 1000, 10000])
    assert d[0] < 1e-14 and d[1] < 1e-13
    assert d[2] > 100 * d[1]  # past a few thousand steps the round-off has grown by orders of magnitude


# ---------------------------------------------------------------------------------------------------- snapshots
def picked_unstepped():
    sim = Simulation(Params(grid_size=20))
    sim.step(300)
    sim.pick(0.5, 0.7)  # captured before the next call: the force must be recomputed with the spring
    return sim


def live_edited():
    sim = Simulation(Params(grid_size=20))
    sim.step(300)
    sim.apply_live(sim.params.replace(gravity=3.0))
    return sim


def reversed_on_the_spring():
    sim = dragged()
    sim.step(300)
    sim.reverse()
    return sim


# Captured where the next call would recompute the force first (a new run, a live edit, a pick, a reverse).
UNSTEPPED = {
    "new_20x20": lambda: Simulation(Params(grid_size=20)),
    "new_3x3_brute": lambda: Simulation(Params()),
    "picked": picked_unstepped,
    "live_edit": live_edited,
    "reversed_spring": reversed_on_the_spring,
}


@pytest.mark.parametrize("name", list(MAKERS))
def test_a_snapshot_continues_bit_for_bit(name, tmp_path):
    a = MAKERS[name]()
    for _ in range(5):
        a.step(147)  # several calls (the wall window keeps them), between bath applications and list builds
    path = a.save(tmp_path / "run.npz")
    b = Simulation.load(path)
    c = Simulation.from_state(a.capture())
    for _ in range(6):
        for sim in (a, b, c):
            sim.step(250)
    for sim in (b, c):
        assert np.array_equal(sim.pos, a.pos) and np.array_equal(sim.vel, a.vel)
        assert sim.energy() == a.energy()
        assert (sim.time, sim.frame, sim.steps) == (a.time, a.frame, a.steps)
        assert sim.wall_pressure() == a.wall_pressure() or not a.params.boundary_on


@pytest.mark.parametrize("name", list(UNSTEPPED))
def test_a_snapshot_taken_before_the_next_force_evaluation_continues_bit_for_bit(name, tmp_path):
    a = UNSTEPPED[name]()
    b = Simulation.load(a.save(tmp_path / "run.npz"))
    for sim in (a, b):
        sim.step(50)
        sim.step(50)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)


def test_a_snapshot_that_does_not_fit_leaves_the_run_alone(tmp_path):
    sim = Simulation(Params(grid_size=10))
    sim.step(20)
    before = sim.capture()
    bad = dataclasses.replace(Simulation(Params(grid_size=12)).capture(), picked=10_000)
    with pytest.raises(SnapshotError, match="picked"):
        sim.restore(bad)
    assert sim.n == 100 and sim.frame == before.frame and np.array_equal(sim.pos, before.engine.pos)
    sim.step(1)  # and it still runs


def test_every_field_survives_the_file(tmp_path):
    sim = matter.make("liquid", n_side=10)
    sim.step(333)
    sim.pick(0.5, 0.5)
    sim.drag_to(0.4, 0.6)
    sim.step(7)
    before = sim.capture()
    after = Simulation.load(sim.save(tmp_path / "s.npz"))
    a_arrays, a_meta = snapshot.to_parts(before)
    b_arrays, b_meta = snapshot.to_parts(after.capture())
    assert a_arrays.keys() == b_arrays.keys() and {"order", "ref_pos", "initial_pos"} <= a_arrays.keys()
    for k in a_arrays:
        assert np.array_equal(a_arrays[k], b_arrays[k]), k
    assert a_meta == b_meta
    assert after.picked == sim.picked and after.target == sim.target and after.params == sim.params
    assert vars(after.ledger) == vars(sim.ledger) and after.last_step_stats == sim.last_step_stats
    after.restart()  # back to the given start, not to a grid block
    assert np.array_equal(after.pos, matter.scene("liquid", n_side=10)[1])


def _snapshot_file(tmp_path, **meta_changes):
    arrays, meta = snapshot.to_parts(Simulation(Params()).capture())
    meta.update(meta_changes)
    path = tmp_path / "edited.npz"
    np.savez(path, meta_json=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    return path


def test_a_wrong_cut_or_newer_snapshot_is_refused_with_its_reason(tmp_path):
    good = Simulation(Params(grid_size=10)).save(tmp_path / "good.npz")
    text = tmp_path / "notes.npz"
    text.write_text("not a snapshot")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    other = tmp_path / "other.npz"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("a.npy", "x")
    cases = {
        text: "not a particle-lab snapshot",
        cut: "damaged or cut short",
        other: "no meta.json",
        _snapshot_file(tmp_path, version=snapshot.VERSION + 1): "newer particle-lab",
    }
    for path, why in cases.items():
        with pytest.raises(SnapshotError, match=why) as err:
            Simulation.load(path)
        assert str(path) in str(err.value)
    with pytest.raises(FileNotFoundError):
        Simulation.load(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="grid_size"):
        Simulation.load(_snapshot_file(tmp_path, params=dict(Params().to_dict(), grid_size=-3)))


def test_cli_save_and_load_continue_one_run(tmp_path):
    whole, part = tmp_path / "whole.npz", tmp_path / "part.npz"
    assert run_cli("run", "--frames", 40, "--grid-size", 20, "--save", whole).returncode == 0
    assert run_cli("run", "--frames", 15, "--grid-size", 20, "--save", part).returncode == 0
    r = run_cli("run", "--load", part, "--frames", 25, "--save", part, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["frames"] == 40
    a, b = Simulation.load(whole), Simulation.load(part)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)
    for args, why in [(("--load", tmp_path / "none.npz"), "No such file"),
                      (("--load", part, "--lambda", "3"), "--lambda: applies on restart only"),
                      (("--load", part, "--from", "x.rrd", "--frame", "1"), "give one of them"),
                      (("--from", "x.rrd",), "go together")]:
        r = run_cli("run", "--frames", 1, *args)
        assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


# ---------------------------------------------------------------------------------------------------- recordings
def read_positions(path, frame):
    """The float64 positions logged at `frame` (a keyframe: every recording ends on one), through Rerun's catalog
    server (not our own reader)."""
    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()  # client and dataset must stay alive while the query runs
        dataset = client.get_dataset("run")
        table = dataset.reader(index="frame").to_arrow_table()
    rows = {row["frame"]: row for row in table.select(["frame", "/state/particles:pos"]).to_pylist()}
    return np.array(rows[frame]["/state/particles:pos"], np.float64).reshape(-1, 2)


@pytest.mark.parametrize("k", [0, 12])  # frame 0: the state before the first step (its force not computed yet)
def test_a_run_resumed_from_a_recorded_frame_ends_where_the_recording_does(tmp_path, k):
    first, second = tmp_path / "first.rrd", tmp_path / "second.rrd"
    m = 30 - k
    r = run_cli("run", "--frames", k + m, "--grid-size", 20, "--record", first)
    assert r.returncode == 0, r.stderr
    r = run_cli("run", "--from", first, "--frame", k, "--frames", m, "--record", second, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["frames"] == k + m
    recorded = read_positions(first, k + m)
    resumed = read_positions(second, k + m)
    assert recorded.shape == (400, 2) and np.array_equal(resumed, recorded)
    assert not np.array_equal(read_state(first, k).engine.pos, recorded)  # it moved in between


def test_a_run_continued_from_a_recording_keeps_its_steps_per_frame_unless_told(tmp_path):
    # Recorded at 7 steps a frame; continued without the flag it went on at the default 10 (t 0.12 where the
    # recording's run reached 0.105), unasked
    first, second = tmp_path / "first.rrd", tmp_path / "second.rrd"
    assert run_cli("run", "--frames", 15, "--grid-size", 12, "--steps-per-frame", 7, "--record", first).returncode == 0
    r = run_cli("run", "--from", first, "--frame", 5, "--frames", 10, "--record", second, "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["steps"] == 15 * 7 and np.array_equal(read_positions(second, 15), read_positions(first, 15))
    r = run_cli("run", "--from", first, "--frame", 5, "--frames", 10, "--steps-per-frame", 3, "--json")
    assert json.loads(r.stdout)["steps"] == 5 * 7 + 10 * 3  # a given flag wins


def test_the_steps_per_frame_are_read_from_the_logged_step_counts_beside_the_frame():
    assert steps_per_frame({0: 0, 1: 7, 2: 14}, 0) == 7 and steps_per_frame({0: 0, 1: 7, 2: 14}, 2) == 7
    assert steps_per_frame({0: 0, 3: 30, 7: 70}, 7) == 10  # frames a budget left out between them
    assert steps_per_frame({0: 0, 3: 31, 7: 70}, 3) is None  # not a steady cadence
    assert steps_per_frame({4: 40}, 4) is None and steps_per_frame({0: 0, 1: 0}, 1) is None


def test_a_recording_without_state_or_not_a_recording_is_one_line(tmp_path):
    sim = Simulation(Params())
    plain = tmp_path / "plain.rrd"
    with Recorder(sim, path=plain, full_state=False) as rec:
        rec.log_frame(sim, force=True)
        sim.step(10)
        rec.log_frame(sim)
    junk = tmp_path / "junk.rrd"
    junk.write_text("not a recording")
    whole = tmp_path / "whole.rrd"
    assert run_cli("run", "--frames", 20, "--grid-size", 10, "--record", whole).returncode == 0
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(whole.read_bytes()[:2000])
    for path, why in ((plain, "holds no run state"), (junk, "not a readable recording"),
                      (cut, "not a readable recording")):
        with pytest.raises(SnapshotError, match=why):
            read_state(path, 1)
        r = run_cli("run", "--from", path, "--frame", 1, "--frames", 1)
        assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "Index 'frame'" not in r.stderr  # the catalog's own words for "no recording here"
    r = run_cli("run", "--from", tmp_path / "missing.rrd", "--frame", 1, "--frames", 1)
    assert r.returncode == 2 and r.stderr.count("missing.rrd") == 1 and "no such recording" in r.stderr, r.stderr


def test_keyframes_come_every_few_frames_and_where_the_run_changed(tmp_path):
    from lab.resume import KEY_EVERY
    sim = Simulation(Params(grid_size=10))
    path = tmp_path / "keys.rrd"
    truth = {}
    with Recorder(sim, path=path) as rec:
        rec.log_frame(sim, force=True)
        for f in range(1, 31):
            if f == 17:
                sim.pick(0.5, 0.8)  # a change between frames: frame 17 must be a keyframe
            sim.step(10)
            rec.log_frame(sim)
            truth[sim.frame] = sim.capture()
    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()
        table = client.get_dataset("run").reader(index="frame").to_arrow_table()
    keys = [row["frame"] for row in table.select(["frame", "/state/run:meta"]).to_pylist() if row["/state/run:meta"]]
    assert {0, 17, 30} <= set(keys) and len(keys) < 30 // KEY_EVERY + 5  # far fewer than the frames
    for f in (5, 16, 18, 29):  # frames between keyframes, stepped on from the keyframe before them
        state = read_state(path, f)
        got, want = snapshot.to_parts(state), snapshot.to_parts(truth[f])
        for name in want[0]:
            assert np.array_equal(got[0][name], want[0][name]), (f, name)
        for name in ("time", "frame", "steps", "picked", "target", "ledger", "rng", "window", "last_step"):
            assert got[1][name] == want[1][name], (f, name)


def test_a_change_after_the_last_logged_frame_is_not_saved_as_that_frame(tmp_path):
    sim = Simulation(Params(grid_size=10))
    path = tmp_path / "late.rrd"
    with Recorder(sim, path=path) as rec:
        rec.log_frame(sim, force=True)
        for _ in range(3):
            sim.step(10)
            rec.log_frame(sim)
        logged = sim.capture()
        sim.reverse()  # after the last logged frame, before the recording ends
        sim.apply_live(sim.params.replace(gravity=5.0))
    state = read_state(path, 3)
    assert np.array_equal(state.engine.vel, logged.engine.vel) and state.params["gravity"] == 1.0


def test_resume_carries_the_bath_and_the_given_start(tmp_path):
    sim = matter.make("liquid", n_side=10)
    path = tmp_path / "liquid.rrd"
    truth = {}
    with Recorder(sim, path=path) as rec:
        rec.log_frame(sim, force=True)
        for _ in range(20):
            sim.step(37)
            rec.log_frame(sim)
            truth[sim.frame] = sim.capture()
    resumed = Simulation.from_state(read_state(path, 8))
    for _ in range(12):
        resumed.step(37)
    assert np.array_equal(resumed.pos, truth[20].engine.pos) and np.array_equal(resumed.vel, truth[20].engine.vel)
    resumed.restart()
    assert np.array_equal(resumed.pos, matter.scene("liquid", n_side=10)[1])


def test_a_frame_a_budgeted_recording_skipped_is_named_missing(tmp_path):
    sim = Simulation(Params(grid_size=10))
    path = tmp_path / "budget.rrd"
    with Recorder(sim, path=path, budget=1e-6) as rec:
        rec.log_frame(sim, force=True)
        for _ in range(10):
            sim.step(10)
            rec.log_frame(sim)
        logged = list(rec.logged_frames)
    assert logged == [0, 1]  # the budget let only the first frame through, and the second, which times one
    with pytest.raises(MissingFrame, match=r"frame 5 was not logged.*nearest logged: 1"):
        read_state(path, 5)
    r = run_cli("run", "--from", path, "--frame", 5, "--frames", 1)
    assert r.returncode == 2 and "nearest logged: 1" in r.stderr and len(r.stderr.strip().splitlines()) == 1


# ---------------------------------------------------------------------------------------------------- rewind
def test_history_keeps_the_last_seconds_and_drops_what_came_after_a_resume():
    clock = FakeClock(0.0)
    h = History(seconds=1.0, clock=clock)
    sim = Simulation(Params(grid_size=10))
    for _ in range(1000):
        sim.step(5)
        clock.now += 0.005  # 200 frames a second
        h.offer(sim)
    assert h.capacity == 300  # 100 particles: the state count bounds it, not the bytes
    assert len(h) == 201 and h.age(0) <= 1.0 + 1e-9 and h.nbytes <= MAX_BYTES  # 1 s of frames at 200 a second
    frame = h.at(100).frame
    h.truncate_after(100)
    assert len(h) == 101 and h.at(-1).frame == frame
    clock.now += 60.0  # a long pause, then running again: the states before it are still there
    sim.step(5)
    h.offer(sim)
    assert len(h) == 102 and h.at(100).frame == frame


@pytest.mark.parametrize("n_side", [10, 1000])
def test_the_ring_buffer_stays_under_its_bound(n_side):
    clock = FakeClock(0.0)
    big = n_side > 100
    h = History(seconds=0.5 if big else 10.0, clock=clock)
    sim = Simulation(Params(grid_size=n_side, gravity_on=False))
    for _ in range(8 if big else 400):
        sim.step(1)
        clock.now += 0.25 if big else 0.05  # seconds / capacity (2 or 300 states): every offer is taken
        h.offer(sim)
        assert h.nbytes <= MAX_BYTES
    print(f"{sim.n} particles: {len(h)} states, {h.nbytes / 1e6:.1f} MB ({h.state_bytes} bytes a state)")
    # Measured: 100 particles keep 200 states (10 s at 20 a second) in 2.4 MB, 13.6 kB a state (the wall-pressure
    # window's 500 calls of one step are half of it); a million keep 2 in 144 MB (72 MB a state).
    assert h.capacity == (2 if n_side > 100 else 300) and len(h) == (2 if n_side > 100 else 200)
    if n_side > 100:
        assert h.nbytes > MAX_BYTES / 2  # the bound is what holds it back here


def test_scrub_shows_an_earlier_state_and_resume_goes_on_from_it():
    model = PanelModel(Params(grid_size=6), steps_per_frame=20)
    clock = FakeClock(0.0)
    model.history = History(clock=clock)  # frames 1/60 s apart, whatever this machine's speed
    for _ in range(60):
        clock.now += 1 / 60
        model.advance()
    assert len(model.history) >= 10
    target = model.history.at(3)
    assert model.scrub(3)
    assert model.paused and model.sim.frame == target.frame
    assert np.array_equal(model.sim.pos, target.engine.pos)
    expected = Simulation.from_state(target)
    expected.step(20)
    model.resume()
    clock.now += 1 / 60
    model.advance()
    assert len(model.history) == 5 and np.array_equal(model.sim.pos, expected.pos)  # 4 kept, 1 new


def test_a_scrub_ends_the_recording_and_resume_starts_a_new_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # recordings/<timestamp>.rrd lands here
    model = PanelModel(Params(grid_size=4), steps_per_frame=10)
    clock = FakeClock(0.0)
    model.history = History(clock=clock)
    assert model.set_recording(True)
    first = model.recording_path
    for _ in range(20):
        clock.now += 1 / 60
        model.advance()
    model.scrub(5)
    assert not model.recording
    model.resume()
    second = model.recording_path
    assert model.recording and second != first
    model.scrub(2)
    model.restart()  # a restart while scrubbed: the recording goes on, into a new file
    assert model.recording and model.recording_path not in (first, second)
    for _ in range(5):
        clock.now += 1 / 60
        model.advance()
    model.scrub(1)  # recording ends at the scrub...
    model.set_recording(False)  # ...and the person says no more recording
    model.resume()
    assert not model.recording  # so Resume starts none
    model.close()
    assert first.stat().st_size > 0


def test_panel_reverse_save_and_load(tmp_path):
    model = PanelModel(Params(grid_size=5), steps_per_frame=10)
    for _ in range(10):
        model.advance()
    vel = model.sim.vel.copy()
    model.reverse()
    assert np.array_equal(model.sim.vel, -vel) and model.status.text == REVERSE_NOTES["verlet"]
    ok, msg = model.save(tmp_path / "p.npz")
    assert ok and "p.npz" in msg
    saved = model.sim.capture()
    for _ in range(5):
        model.advance()
    ok, msg = model.load(tmp_path / "p.npz")
    assert ok and model.paused and model.sim.frame == saved.frame
    assert np.array_equal(model.sim.pos, saved.engine.pos)
    alone = Simulation.load(tmp_path / "p.npz")
    model.resume()
    model.advance()
    alone.step(10)
    assert np.array_equal(model.sim.pos, alone.pos)  # the loaded run goes on as the file's own
    frame = model.sim.frame
    ok, msg = model.load(tmp_path / "missing.npz")
    assert not ok and "cannot load" in msg and model.sim.frame == frame  # nothing changed


def test_the_panel_never_saves_a_snapshot_over_the_recording_it_loaded(tmp_path):
    # Save and Load share the panel's path box: after loading a recording's frame, Save wrote a zip over it.
    record = tmp_path / "run.rrd"
    assert run_cli("run", "--frames", 20, "--grid-size", 5, "--record", record).returncode == 0
    before = record.read_bytes()
    model = PanelModel(Params(grid_size=5), steps_per_frame=10)
    ok, _ = model.load(record, frame=10)
    assert ok
    for target in (record, tmp_path, tmp_path / "cut.rrd.partial"):
        ok, msg = model.save(target)
        assert not ok and msg.startswith(f"cannot save {target}: a "), msg
    assert record.read_bytes() == before and not (tmp_path / "cut.rrd.partial").exists()
    ok, msg = model.save(tmp_path / "run.npz")
    assert ok and Simulation.load(tmp_path / "run.npz").frame == model.sim.frame
