"""Recordings: read back with Rerun's own reader and checked against the simulation; `rerun rrd verify`
accepts every one, interrupted or not; the real viewer opens one and shows it."""

import os
import pathlib
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest
import rerun as rr

from conftest import ROOT, FakeClock, run_cli
import lab.recorder as recorder_module
from lab.palette import PACKED_RAMP, cell_colors, lookup_scale, speed_scale
from lab.recorder import ENERGY_TERMS, G_OF_R_RANGE, INSTRUMENTS_EVERY, Recorder, partial_path
from sim import Params, Simulation, matter
from xvfb import image_stats, xvfb_display

RERUN = str(pathlib.Path(sys.executable).with_name("rerun"))


@pytest.fixture(scope="module", autouse=True)
def no_analytics():
    subprocess.run([RERUN, "analytics", "disable"], capture_output=True)


def verify(path):
    r = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def read_frames(path):
    """Rows of the recording indexed by frame, through Rerun's catalog server and its DataFusion reader."""
    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()  # client and dataset must stay alive while the query runs
        dataset = client.get_dataset("run")
        reader = dataset.reader(index="frame")
        table = reader.to_arrow_table()
    rows = table.to_pylist()
    return {row["frame"]: row for row in rows}


def recorded_colors(row) -> np.ndarray:
    """The particles' packed 0xRRGGBBAA colours a viewer shows for a row: its class ids through the entity's
    recorded AnnotationContext."""
    context = {entry["class_id"]: entry["class_description"]["info"]["color"]
               for entry in row["/world/particles:AnnotationContext:context"][0]}
    return np.array([context[c] for c in row["/world/particles:Points2D:class_ids"]], np.uint32)


def test_recording_reads_back_as_the_simulation(tmp_path):
    sim = Simulation(Params())
    path = tmp_path / "run.rrd"
    truth = {}
    with Recorder(sim, path=path) as rec:
        rec.log_frame(sim, force=True)
        truth[sim.frame] = (sim.pos.copy(), sim.energy(), 0)
        for _ in range(120):
            sim.step(150)
            rec.log_frame(sim)
            truth[sim.frame] = (sim.pos.copy(), sim.energy(), sim.last_step_stats.collisions)
    verify(path)
    frames = read_frames(path)
    assert sorted(frames) == list(range(121))  # frame 0 (the initial state) and 120 stepped frames
    for f in (0, 1, 60, 120):
        pos = np.array(frames[f]["/world/particles:Points2D:positions"])
        np.testing.assert_allclose(pos, truth[f][0], rtol=1e-6, atol=1e-7)  # stored as float32
    collided = [f for f in truth if truth[f][2] > 0]
    assert len(collided) >= 10 and len(collided) < len(truth) - 10  # frames with and without collisions
    for f, (_, energy, ncoll) in truth.items():
        logged = frames[f]["/world/collisions:Points2D:positions"] or []
        assert (len(logged) > 0) == (ncoll > 0), f
        if ncoll:
            ids = frames[f]["/world/collisions:particle"]
            assert set(ids) <= set(range(sim.n)) and len(ids) == len(logged)
            assert set(frames[f]["/world/collisions:obstacle"]) <= set(range(len(sim.obstacles)))
        logged = frames[f]["/metrics/energy:Scalars:scalars"]
        assert len(logged) == len(ENERGY_TERMS)
        for term, value in zip(ENERGY_TERMS, logged):
            assert value == pytest.approx(getattr(energy, term), rel=1e-12, abs=1e-12)


def record_every_frame(sim, path, frames: int, **recorder_options) -> dict:
    """Record `frames` frames of 5 steps, every one logged, and check the file with `rerun rrd verify`; returns
    each frame's (positions, forces) as the simulation had them."""
    truth = {}
    with Recorder(sim, path=path, **recorder_options) as rec:
        for _ in range(frames):
            sim.step(5)
            rec.log_frame(sim, force=True)
            truth[sim.frame] = (sim.pos.copy(), sim.force.copy())
    verify(path)
    return truth


def test_frames_sent_in_many_batches_keep_their_own_positions(tmp_path, monkeypatch):
    # The slabs of a sent batch are written again once Rerun has let go of them: every frame must still read
    # back as it was, whatever batch it went out in and whichever slab it was packed into. And a batch goes to
    # Rerun in calls of about SEND_BYTES: here three frames' particles, so a batch of 7 is three calls (3, 3, 1).
    import lab.columns as columns
    from lab.frame_slabs import frame_bytes
    monkeypatch.setattr(recorder_module, "SLAB_BYTES", 7 * frame_bytes(144, 2000))
    monkeypatch.setattr(columns, "SEND_BYTES", 3 * 10 * 144)  # positions (8 bytes) and class ids (2)
    particle_calls = []  # frames in each call that carried the particles
    component_columns = columns.component_columns
    monkeypatch.setattr(columns, "component_columns", lambda of, fields, lengths: (
        particle_calls.append(len(lengths)) if "class_ids" in fields else None, component_columns(of, fields, lengths))[1])
    from lab.frame_slabs import ParticleSlabs
    sent_from = []  # the positions slab of each batch, by id (a reference would keep it from being free)
    flush = ParticleSlabs.flush
    monkeypatch.setattr(ParticleSlabs, "flush", lambda self, rec: (sent_from.append(id(self.positions)),
                                                                   flush(self, rec)))
    sim = Simulation(Params(grid_size=12, obstacles_on=False))
    sim.vel = np.random.default_rng(3).normal(0.0, 0.5, sim.vel.shape)
    path = tmp_path / "batches.rrd"
    truth = record_every_frame(sim, path, 60)
    frames = read_frames(path)
    assert sorted(frames) == sorted(truth)
    for f, (pos, force) in truth.items():
        np.testing.assert_allclose(np.array(frames[f]["/world/particles:Points2D:positions"]), pos, rtol=1e-6,
                                   atol=1e-7)
        assert len(frames[f]["/world/forces:Arrows2D:vectors"]) == sim.n
    assert len(sent_from) >= 8 and len(set(sent_from)) < len(sent_from)  # sets Rerun let go of were taken again
    assert sum(particle_calls) == len(truth) and max(particle_calls) == 3 and len(particle_calls) > len(sent_from)


@pytest.mark.parametrize("max_arrows", [2000, 50])
def test_forces_read_back_from_their_particles(tmp_path, monkeypatch, max_arrows):
    # Every particle with an arrow (144 <= 2000): the arrows' origins go out from the positions' own slab; every
    # third (50 arrows at most): from their own. Either way, through batches whose slabs are written again, each
    # frame's arrows start at their particles and point along the force (scaled by r0^2 / lambda, at most 2 r0).
    from lab.frame_slabs import ARROW_CLIP, ParticleSlabs, frame_bytes
    monkeypatch.setattr(recorder_module, "SLAB_BYTES", 5 * frame_bytes(144, max_arrows))
    sim = Simulation(Params(grid_size=12, obstacles_on=False))
    sim.vel = np.random.default_rng(4).normal(0.0, 0.5, sim.vel.shape)
    stride = -(-sim.n // max_arrows)
    assert ParticleSlabs(sim.n, max_arrows, 1).own_origins == (stride > 1)
    path = tmp_path / "forces.rrd"
    truth = record_every_frame(sim, path, 23, max_arrows=max_arrows)
    frames = read_frames(path)
    r0, lam = sim.params.spacing, sim.params.lambda_
    for f, (pos, force) in truth.items():
        origins = np.array(frames[f]["/world/forces:Arrows2D:origins"])
        vectors = np.array(frames[f]["/world/forces:Arrows2D:vectors"])
        np.testing.assert_allclose(origins, pos[::stride], rtol=1e-6, atol=1e-7)
        expected = force[::stride] * r0 * r0 / lam
        length = np.hypot(*expected.T)
        expected *= np.minimum(1.0, ARROW_CLIP * r0 / np.maximum(length, 1e-300))[:, None]
        np.testing.assert_allclose(vectors, expected, rtol=1e-5, atol=1e-7)
        assert np.any(length > 0)


def test_a_slab_still_held_is_not_written_again():
    from lab.frame_slabs import ParticleSlabs
    sim = Simulation(Params(grid_size=4))
    slabs = ParticleSlabs(sim.n, 100, 2)

    class Keeper:  # stands for Rerun: keeps views of what it was sent
        def send_columns(self, entity, indexes, columns):
            self.kept = columns

    first = id(slabs.positions)  # an id, not a reference: a reference of ours would hold the set too
    slabs.add(sim, 0, 0.0)
    keeper = Keeper()
    slabs.flush(keeper)
    assert id(slabs.positions) != first  # held: a fresh set
    second = id(slabs.positions)
    slabs.add(sim, 1, 0.0)
    del keeper.kept                      # let go
    slabs.flush(Keeper())
    assert id(slabs.positions) == first  # the first set is free again: taken
    assert second != first


def test_scalar_rows_send_each_entity_its_own_columns_and_refuse_a_short_row():
    from lab.columns import ScalarRows

    class Keeper:  # stands for Rerun: keeps what each call carried
        def __init__(self):
            self.calls = []

        def send_columns(self, entity, indexes, columns):
            frames = indexes[0].as_arrow_array().to_pylist()
            values = [np.asarray(c.as_arrow_array().to_pylist()) for c in columns]
            self.calls.append((entity, frames, values))

    keeper = Keeper()
    rows = ScalarRows(keeper, [("metrics/a", 2), ("metrics/b", 1)])
    rows.add(3, 0.1, (1.5, 2.5, 7))
    rows.add(4, 0.2, (np.float64(-1.0), 0.25, np.int64(9)))
    with pytest.raises(ValueError, match="layout needs 3"):
        rows.add(5, 0.3, (1.0, 2.0))
    assert rows.frames == [3, 4] and rows.nbytes == 2 * 3 * 8  # the short row left nothing behind
    rows.flush()
    (a, a_frames, a_values), (b, b_frames, b_values) = keeper.calls
    assert (a, a_frames, b, b_frames) == ("metrics/a", [3, 4], "metrics/b", [3, 4])
    np.testing.assert_array_equal(np.concatenate(a_values[0]), [1.5, 2.5, -1.0, 0.25])
    np.testing.assert_array_equal(np.concatenate(b_values[0]), [7.0, 9.0])
    rows.flush()  # empty: nothing more sent
    assert len(keeper.calls) == 2 and rows.frames == [] and rows.nbytes == 0

def test_the_instruments_are_recorded(tmp_path, monkeypatch):
    monkeypatch.setattr(recorder_module, "INSTRUMENTS_SHARE", 1e9)  # every INSTRUMENTS_EVERY-th frame, however slow
    sim = matter.make("liquid", n_side=10)
    path = tmp_path / "liquid.rrd"
    truth = {}
    with Recorder(sim, path=path) as rec:
        rec.log_frame(sim, force=True)
        truth[sim.frame] = sim.measure()
        for _ in range(2 * INSTRUMENTS_EVERY):
            sim.step(50)
            rec.log_frame(sim)
            truth[sim.frame] = sim.measure()
    verify(path)
    frames = read_frames(path)
    for f, m in truth.items():
        row = frames[f]
        assert row["/metrics/temperature:Scalars:scalars"] == [pytest.approx(m.temperature, rel=1e-12)]
        virial, wall = row["/metrics/pressure:Scalars:scalars"]
        assert virial == pytest.approx(m.pressure.virial, rel=1e-12)
        assert np.isnan(wall) if f == 0 else wall == pytest.approx(m.pressure.wall, rel=1e-12)
        g_of_r = row["/distributions/g_of_r:BarChart:values"]
        every = f % INSTRUMENTS_EVERY == 0  # every 30th logged frame, the first included: psi6 and the distributions
        assert every == (f in rec.instrument_frames)
        assert (g_of_r is not None) == every, f
        assert (row["/metrics/psi6:Scalars:scalars"] == [pytest.approx(m.psi6, rel=1e-12)] if every
                else row["/metrics/psi6:Scalars:scalars"] is None), f
        if every:
            speeds = row["/distributions/speed:BarChart:values"][0]
            density = np.array(speeds["buffer"])
            widths = np.array(row["/distributions/speed:BarChart:widths"])
            assert speeds["shape"] == [len(density)] and np.sum(density * widths) == pytest.approx(1.0)
            r = np.array(row["/distributions/g_of_r:BarChart:abscissa"][0]["buffer"])
            g = np.array(g_of_r[0]["buffer"])
            # The first shell near r0 (within three bins: a liquid's first peak sits a little beyond the minimum).
            assert r[-1] < G_OF_R_RANGE and abs(r[np.argmax(g)] - 1.0) < 0.1
    assert frames[0]["/metrics/pressure:SeriesLines:names"] == ["virial", "wall"]


def test_speed_colours_recorded_are_the_ramp_the_panel_draws(tmp_path):
    sim = Simulation(Params(grid_size=10))
    path = tmp_path / "speeds.rrd"
    with Recorder(sim, path=path) as rec:
        sim.step(400)  # falling and spreading: many speeds
        rec.log_frame(sim)
        vel = sim.vel.copy()
    colors = recorded_colors(read_frames(path)[1])
    # The panel's lookup (lab.palette.SPEED_RGB is PACKED_RAMP as float RGB), by |v|^2 against the top speed
    top = len(PACKED_RAMP) - 1
    index = np.minimum((np.sum(vel ** 2, axis=1) * lookup_scale(speed_scale(sim.params)) * top + 0.5).astype(int), top)
    np.testing.assert_array_equal(colors, PACKED_RAMP[index])
    assert len(set(colors)) >= 10  # many speeds, not one colour


def test_partition_colours_and_picked_particle_are_recorded(tmp_path):
    sim = Simulation(Params(grid_size=10, show_partition=True))
    sim.pick(*sim.pos[42])
    sim.drag_to(0.2, 0.2)
    path = tmp_path / "pick.rrd"
    with Recorder(sim, path=path) as rec:
        sim.step(20)
        rec.log_frame(sim)
    verify(path)
    row = read_frames(path)[1]
    colors = recorded_colors(row)
    assert colors[42] == 0xFFE600FF  # yellow, RGBA packed
    cells = sim.cell_of()
    others = np.delete(np.arange(sim.n), 42)
    # Same cell, same colour; the partition's grid lines are logged too (one per row and column boundary).
    same = others[cells[others] == cells[others[0]]]
    assert len(set(colors[same])) == 1
    panel = cell_colors(cells, sim.grid[2]).view(">u4").reshape(-1).astype(np.uint32)  # what the canvas draws
    np.testing.assert_array_equal(colors[others], panel[others])
    # The partition's lattice: every line of the run's grid is on it (two strips: the vertical lines, the
    # horizontal ones), and it covers the unit box.
    ix0, iy0, ncx, ncy, h = sim.collision_grid
    vertical, horizontal = (np.array(strip) for strip in row["/world/partition:LineStrips2D:strips"])
    xs, ys = set(np.round(vertical[:, 0] / h).astype(int)), set(np.round(horizontal[:, 1] / h).astype(int))
    assert set(range(ix0, ix0 + ncx + 1)) <= xs and set(range(iy0, iy0 + ncy + 1)) <= ys
    assert {0, int(np.ceil(1 / h))} <= xs & ys
    np.testing.assert_allclose(vertical[:, 0] / h, np.round(vertical[:, 0] / h), atol=1e-9)  # on the lattice
    assert row["/world/drag:LineStrips2D:strips"]


def test_partition_lines_follow_a_grid_that_leaves_the_box(tmp_path):
    # An open box: the block flies up and out, the run's grid with it, and the partition's lines are logged again
    # whenever the grid reaches past what was logged, so every logged frame's grid lies on lines already shown.
    sim = Simulation(Params(grid_size=6, boundary_on=False, gravity_on=False, obstacles_on=False))
    sim.vel = np.tile([0.0, 3.0], (sim.n, 1))
    path = tmp_path / "open.rrd"
    grids = {}
    with Recorder(sim, path=path) as rec:
        rec.log_frame(sim, force=True)
        grids[sim.frame] = sim.collision_grid
        while sim.pos[:, 1].min() < 1.5:
            sim.step(200)
            rec.log_frame(sim, force=True)
            grids[sim.frame] = sim.collision_grid
    verify(path)
    frames = read_frames(path)
    logged = [f for f in sorted(frames) if frames[f]["/world/partition:LineStrips2D:strips"]]
    assert len(logged) >= 3  # the first grid's, then its growth
    shown = None
    for f in sorted(f for f in grids if grids[f].ncx > 0):  # frame 0 has no grid yet (nothing stepped)
        if f in logged:
            vertical, horizontal = (np.array(s) for s in frames[f]["/world/partition:LineStrips2D:strips"])
            shown = (set(np.round(vertical[:, 0] / grids[f].h).astype(int)),
                     set(np.round(horizontal[:, 1] / grids[f].h).astype(int)))
        ix0, iy0, ncx, ncy, _ = grids[f]
        assert set(range(ix0, ix0 + ncx + 1)) <= shown[0] and set(range(iy0, iy0 + ncy + 1)) <= shown[1], f
    assert grids[max(grids)].iy0 * grids[max(grids)].h > 1.0  # the grid did leave the box


def test_costly_instruments_are_logged_less_often(tmp_path):
    # psi6, the speed distribution and g(r) cost a sort and N x 2,000 pair checks: where that is more than
    # INSTRUMENTS_SHARE of the stepping they come every few more frames, never every frame.
    sim = Simulation(Params(grid_size=10))
    with Recorder(sim, path=tmp_path / "cadence.rrd") as rec:
        rec.log_frame(sim, force=True)
        rec.logged_frames.extend(range(1, 100))
        rec._sim_seconds = 100 * 1e-3                             # 1 ms of stepping a frame...
        rec._instruments_timed = 2
        rec._instruments_seconds = 0.3e-3 * 2                     # ...0.3 ms per instruments frame: 10%
        assert rec._instruments_every() == INSTRUMENTS_EVERY     # cheap enough at every 30th frame
        rec._instruments_seconds = 3e-3 * 2                       # 3 ms: three frames' stepping
        assert rec._instruments_every() == round(3e-3 / (recorder_module.INSTRUMENTS_SHARE * 1e-3))  # 300 at 1%


def test_the_first_instruments_frame_does_not_set_their_cadence(tmp_path, monkeypatch):
    # A recording's first psi6 and distributions also load their compiled code (89 ms at 1k particles, against
    # 4.7 ms after): timed, they put the next ones 1,000 frames away (the cap). The second comes INSTRUMENTS_EVERY
    # frames after the first, and is timed.
    sim = Simulation(Params(grid_size=10))
    loading = [0.5]
    psi6 = Simulation.psi6

    def first_slow(self):
        if loading:
            time.sleep(loading.pop())
        return psi6(self)
    monkeypatch.setattr(Simulation, "psi6", first_slow)
    with Recorder(sim, path=tmp_path / "cadence.rrd") as rec:
        rec.log_frame(sim, force=True)
        for _ in range(INSTRUMENTS_EVERY + 1):
            sim.step(5)
            rec.log_frame(sim)
    assert rec.instrument_frames[:2] == [0, INSTRUMENTS_EVERY] and rec._instruments_timed == 1


def test_a_budget_counts_the_time_of_rerun_s_threads(tmp_path):
    """A budget counts what Rerun's threads cost (they encode and write on the cores the steps use): the bytes
    logged times their CPU time a byte (as the writer-rate test reads it). The same logging that fits the budget
    on its own is refused once their rate is costly."""
    sim = Simulation(Params(grid_size=10))
    with Recorder(sim, path=tmp_path / "budget.rrd", budget=0.15) as rec:
        assert rec._threads.tids  # Rerun's file writer and batcher, at least
        rec.log_frame(sim, force=True)
        for _ in range(9):
            sim.step(1)
            rec.log_frame(sim, force=True)
        first_seconds, first_bytes = rec._first_frame
        logged = rec._bytes_logged() - first_bytes
        assert logged >= 9 * rec._slabs.nbytes  # the nine frames after the first, their particles at least
        rec._sim_seconds = 1.0
        rec._log_seconds = first_seconds + 0.01  # 1% of the stepping in the logging thread...
        rec._last_wall = time.perf_counter()
        rec._writer_rate = 0.0
        assert rec.should_log()
        rec._writer_rate = 0.2 / logged  # ...and 20% more in Rerun's threads: over 15%
        assert not rec.should_log()


def steered_clock(monkeypatch) -> FakeClock:
    """The recorder's `time`, moved on by the test alone: a budget's decisions then follow the frames' given
    costs, where a loaded machine's stalls (one of 90 ms among frames of 5 ms) could change them."""
    clock = FakeClock()
    # (the recorder reads only time.perf_counter)
    monkeypatch.setattr(recorder_module, "time", types.SimpleNamespace(perf_counter=clock))
    return clock


def test_a_budget_leaves_out_the_recordings_start_and_its_first_frame(tmp_path, monkeypatch):
    """A budget's mean frame cost is that of the frames after the first: a first frame that cost 0.3 s (as a
    process's first recording's start and its compiled code's loading can) does not keep a run whose frames
    cost well under the budget from logging them. Counted in the mean, it held a 300-frame run at 1k particles
    to its first frame."""
    sim = Simulation(Params(grid_size=10, obstacles_on=False))
    slabs_add = recorder_module.ParticleSlabs.add
    first = [0.3]
    clock = steered_clock(monkeypatch)

    def first_slow(self, *args):
        if first:
            clock.now += first.pop()
        return slabs_add(self, *args)
    monkeypatch.setattr(recorder_module.ParticleSlabs, "add", first_slow)
    with Recorder(sim, path=tmp_path / "budget.rrd", budget=0.15) as rec:
        rec.log_frame(sim, force=True)
        assert rec._log_seconds == pytest.approx(0.3)  # (the first frame, as the clock had it)
        for _ in range(40):
            sim.step(1)
            clock.now += 0.02  # the steps of a frame: 20 ms, where logging one takes well under 1 ms
            rec.log_frame(sim)
    assert len(rec.logged_frames) >= 25, rec.logged_frames  # (one in TIMING_EVERY is left out to time the steps)


def test_a_budget_counts_how_much_slower_the_steps_are_after_a_logged_frame(tmp_path, monkeypatch):
    """The steps after a logged frame take longer (the pair sums the next call takes, the caches, a thread
    fewer while Rerun writes): a budget counts the difference of the means after a logged frame and after one
    left out, and leaves out one frame in TIMING_EVERY to time them until it has AFTER_FRAMES. Here a frame's
    steps take 5 ms, 15 ms after a logged frame, and logging one well under 1 ms: logging alone fits a 15%
    budget, so without the timing frames nothing would be left out and the slowing never seen; once it is seen
    (after about TIMING_EVERY * AFTER_FRAMES frames), the budget logs no more (10 ms a logged frame is far over
    it)."""
    sim = Simulation(Params(grid_size=6, obstacles_on=False))
    sim.step(1)  # (this simulation's first step, which may load compiled code, before the recording's clock)
    clock = steered_clock(monkeypatch)
    with Recorder(sim, path=tmp_path / "budget.rrd", budget=0.15) as rec:
        rec.log_frame(sim, force=True)
        logged, decisions = True, []
        for _ in range(recorder_module.TIMING_EVERY * recorder_module.AFTER_FRAMES + 40):
            clock.now += 0.015 if logged else 0.005  # the frame's steps
            sim.step(1)
            logged = rec.log_frame(sim)
            decisions.append(logged)
        slowed = rec._steps_slowed()
    assert 0.005 < slowed < 0.02
    assert decisions.count(False) >= recorder_module.AFTER_FRAMES
    assert sum(decisions[-30:]) <= 3, decisions  # held back once the slowing is known


def test_rerun_s_threads_are_reckoned_busy_after_a_send_for_its_bytes_at_their_rate(tmp_path, monkeypatch):
    """Once the particles go out, Rerun's threads are reckoned busy for the bytes sent times their CPU time a
    byte (the prior until they are read, then what they ran over what was sent since the first large send: not
    the recording's start), after what they had left of earlier sends; a drain waits until they have written
    everything."""
    from lab.frame_slabs import frame_bytes
    batch = 5 * frame_bytes(144, 2000)
    monkeypatch.setattr(recorder_module, "SLAB_BYTES", batch)  # the particles go out every fifth frame
    monkeypatch.setattr(recorder_module, "RATE_BATCH_BYTES", 2 * batch)  # (so not read from these)
    sim = Simulation(Params(grid_size=12, obstacles_on=False))
    with Recorder(sim, path=tmp_path / "busy.rrd") as rec:
        rec._writer_rate = 1e-4  # a slow writer: 0.1 ms a byte
        for _ in range(4):
            sim.step(1)
            rec.log_frame(sim)
        assert rec.writer_busy_seconds() == 0.0  # nothing sent yet
        sim.step(1)
        rec.log_frame(sim)
        busy = rec.writer_busy_seconds()
        assert batch * 1e-4 - 1.0 < busy <= batch * 1e-4  # (a second at most gone since)
        for _ in range(5):
            sim.step(1)
            rec.log_frame(sim)
        assert busy + batch * 1e-4 - 1.0 < rec.writer_busy_seconds() <= busy + batch * 1e-4  # after the first
        assert rec._writer_rate == 1e-4  # not read: no send was large enough
        monkeypatch.setattr(recorder_module, "RATE_BATCH_BYTES", batch)
        threads = [7.0, 7.5]  # the threads' CPU seconds, at the two reads (and after): 0.5 s over one batch
        monkeypatch.setattr(rec._threads, "seconds", lambda: threads.pop(0) if len(threads) > 1 else threads[0])
        for _ in range(5):  # a large send: what the threads ran before it is left out
            sim.step(1)
            rec.log_frame(sim)
        assert rec._writer_rate == 1e-4
        rec._writer_rate_read_at = -np.inf  # (read at most every BACKGROUND_READ_SECONDS)
        for _ in range(5):
            sim.step(1)
            rec.log_frame(sim)
        assert rec._writer_rate == 0.5 / batch
        rec.drain(send=False)
        assert rec.writer_busy_seconds() == 0.0


def test_drain_puts_the_buffered_frames_on_disk_and_the_flush_clock_leaves_out_other_runs(tmp_path):
    """drain() sends what is buffered and waits for Rerun's writer: a copy of the file being written then holds
    every frame logged (before it, and after drain(send=False), none of those buffered). And the time that not_simulating() says was another
    run's does not count towards FLUSH_SECONDS (bench --recording's runs flush as a run alone does)."""
    from lab.repair import frames_with_particles, repair
    sim = Simulation(Params(grid_size=8, obstacles_on=False))
    with Recorder(sim, path=tmp_path / "drained.rrd") as rec:
        rec.log_frame(sim, force=True)
        rec.drain()
        for _ in range(5):
            sim.step(5)
            rec.log_frame(sim)
        time.sleep(0.2)
        rec.drain(send=False)  # waits for what was sent: the frames buffered stay buffered
        assert rec._frames_sent == 1
        (tmp_path / "before.rrd.partial").write_bytes(rec.writing_to.read_bytes())
        rec.drain()
        (tmp_path / "after.rrd.partial").write_bytes(rec.writing_to.read_bytes())
        # 0.9 s of the run's own, 1.5 s of another's: under FLUSH_SECONDS (2 s) of its own, no flush
        sent = rec._frames_sent
        rec._flushed_at -= 2.4
        rec._last_wall = rec._flushed_at + 0.9
        rec.not_simulating()
        sim.step(5)
        rec.log_frame(sim)
        assert rec._frames_sent == sent
        rec._flushed_at -= 1.2  # 2.1 s of its own now
        sim.step(5)
        rec.log_frame(sim)
        assert rec._frames_sent == sent + 2
    for name in ("before", "after"):
        repair(tmp_path / f"{name}.rrd.partial", tmp_path / f"{name}.rrd")
    assert frames_with_particles(tmp_path / "before.rrd") == [0]
    assert frames_with_particles(tmp_path / "after.rrd") == list(range(6))


def test_the_last_frame_has_the_instruments(tmp_path, monkeypatch):
    # However far apart the cost share spaces psi6 and the distributions, a recording has them at its first
    # logged frame and, on close, at its last (and INSTRUMENTS_EVERY frames after the first, which is not timed).
    monkeypatch.setattr(recorder_module, "INSTRUMENTS_SHARE", 1e-9)  # as costly as can be: every 1,000th frame
    sim = Simulation(Params(grid_size=10))
    path = tmp_path / "short.rrd"
    with Recorder(sim, path=path) as rec:
        for _ in range(40):
            sim.step(5)
            rec.log_frame(sim)
        psi6 = sim.psi6()
    assert rec.instrument_frames == [1, 1 + INSTRUMENTS_EVERY, 40]
    verify(path)
    frames = read_frames(path)
    assert frames[40]["/metrics/psi6:Scalars:scalars"] == [pytest.approx(psi6, rel=1e-12)]
    assert frames[40]["/distributions/g_of_r:BarChart:values"] is not None
    assert all(frames[f]["/metrics/psi6:Scalars:scalars"] is None for f in range(2, 40) if f != 1 + INSTRUMENTS_EVERY)


def wait_for_growth(path, min_bytes, timeout=120):
    end = time.time() + timeout
    while time.time() < end:
        if path.exists() and path.stat().st_size >= min_bytes:
            return
        time.sleep(0.1)
    pytest.fail(f"{path} never reached {min_bytes} bytes")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_recording_still_verifies(tmp_path, sig):
    path = tmp_path / "interrupted.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "lab", "run", "--frames", "1000000", "--grid-size", "20",
                             "--record", str(path)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_for_growth(partial_path(path), 300_000)   # written under .partial until complete
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:  # a failed wait must not leave the run going for the rest of the suite
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + sig, err
    assert "interrupted" in err
    verify(path)
    frames = read_frames(path)
    assert len(frames) > 5 and sorted(frames) == list(range(len(frames)))  # complete frames, no gaps


def test_blowup_mid_run_leaves_a_good_recording(tmp_path):
    path = tmp_path / "blowup.rrd"
    r = run_cli("run", "--frames", 500, "--integrator", "euler", "--dt", "0.01", "--lambda", "100",
                "--force-limit", "1e12", "--grid-size", "6", "--no-gravity", "--record", path)
    assert r.returncode == 3
    verify(path)
    frames = read_frames(path)
    assert all(np.all(np.isfinite(np.array(row["/world/particles:Points2D:positions"]))) for row in frames.values())


def test_record_without_path_writes_into_recordings(tmp_path):
    env = dict(os.environ)
    work = tmp_path / "cwd"
    (work / "recordings").mkdir(parents=True)
    r = subprocess.run([sys.executable, "-m", "lab", "run", "--frames", "3", "--record", "--json"], cwd=work,
                       capture_output=True, text=True, env={**env, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert r.returncode == 0, r.stderr
    made = list((work / "recordings").glob("*.rrd"))
    assert len(made) == 1
    verify(made[0])


@pytest.mark.ui  # the real Rerun viewer, in its own Xvfb
def test_viewer_opens_the_recording_and_shows_it(tmp_path, output_dir):
    path = tmp_path / "view.rrd"
    r = run_cli("run", "--frames", 400, "--steps-per-frame", 25, "--record", path)
    assert r.returncode == 0, r.stderr
    shot = output_dir / "rerun-viewer.png"
    shot.unlink(missing_ok=True)
    with xvfb_display() as display:
        env = {**os.environ, "DISPLAY": display}
        v = subprocess.run([RERUN, str(path), "--window-size", "1280x800", "--screenshot-to", str(shot)], env=env,
                           capture_output=True, text=True, timeout=180)
    assert v.returncode == 0, v.stderr[-2000:]
    w, h, distinct, std = image_stats(shot)
    assert w >= 1280 and h >= 800
    assert distinct > 50 and std > 5  # a real picture (panels, plots, particles), not a blank frame


def test_the_viewer_is_this_environments_own_when_path_lacks_it(monkeypatch):
    # A venv that is not activated: its bin/ is not on PATH. The lab runs the viewer (spawn, replay) and Rerun's
    # tools (verify, repair) from beside this interpreter, not by name from PATH.
    from lab.viewer import replay_command, viewer_executable
    venv_bin = str(pathlib.Path(sys.executable).parent)
    monkeypatch.setenv("PATH", os.pathsep.join(p for p in os.environ.get("PATH", "").split(os.pathsep)
                                                if p != venv_bin))
    assert viewer_executable() == os.path.join(venv_bin, "rerun")
    assert replay_command("x.rrd")[:3] == [os.path.join(venv_bin, "rerun"), "--bind", "127.0.0.1"]


def listening_sockets(port: int) -> set[str]:
    """The local addresses listening on `port` (from /proc/net/tcp and tcp6, as hex)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


@pytest.mark.ui  # the real Rerun viewer, in its own Xvfb
def test_a_spawned_viewer_listens_on_this_machine_only(monkeypatch):
    # Rerun's own spawn starts a viewer listening on 0.0.0.0:9876: anyone on the network could stream into it.
    import socket
    from lab.viewer import spawn_viewer
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with xvfb_display() as display:
        monkeypatch.setenv("DISPLAY", display)
        viewer = spawn_viewer(port=port, timeout=120)
        try:
            assert viewer is not None and viewer.poll() is None
            assert listening_sockets(port) == {"0100007F"}  # 127.0.0.1, and no other address
            assert spawn_viewer(port=port) is None  # one listens there: used, not started again
        finally:
            os.killpg(viewer.pid, signal.SIGKILL)
            viewer.wait()


def test_spawn_and_replay_without_a_display_are_one_line_and_exit_2(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    started = time.monotonic()
    r = run_cli("run", "--frames", 5, "--spawn", env=env)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "spawning a Rerun viewer: no display to open a viewer on" in r.stderr
    assert time.monotonic() - started < 60  # said before any viewer or connection is tried
    path = tmp_path / "ok.rrd"
    assert run_cli("run", "--frames", 5, "--record", path).returncode == 0
    r = run_cli("replay", path, env=env)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "no display" in r.stderr, r.stderr


def test_a_disconnect_that_never_returns_does_not_hang_the_close(tmp_path, monkeypatch):
    # After a full disk Rerun's disconnect was seen to wait for its dead writer forever: close waits at most
    # flush_timeout, says so, leaves the file as .partial (it may lack its end) and keeps Rerun's exit handler
    # from waiting for the same writer.
    import threading
    sim = Simulation(Params(grid_size=6))
    path = tmp_path / "stuck.rrd"
    rec = Recorder(sim, path=path, flush_timeout=0.5)
    rec.log_frame(sim, force=True)
    never = threading.Event()
    stream = rec.rec
    monkeypatch.setattr(stream, "disconnect", lambda: never.wait())
    unregistered = []
    monkeypatch.setattr(rr, "unregister_shutdown", lambda: unregistered.append(True))
    t0 = time.monotonic()
    rec.close()
    assert time.monotonic() - t0 < 5.0
    assert unregistered == [True]
    assert "did not close" in rec.failure and "particle-lab repair" in rec.failure
    assert not path.exists() and partial_path(path).exists()
    never.set()  # let the thread go


FS_IOC_FIEMAP = 0xC020660B   # linux/fs.h: _IOWR('f', 11, struct fiemap)
FIEMAP_EXTENT_DELALLOC = 0x4  # an extent written but not yet given its place on disk
FIEMAP_EXTENTS = 512


def delayed_bytes(path) -> int | None:
    """Bytes of `path` whose place on disk is not chosen yet (delayed allocation: nothing asked for them to be
    written back), from the FIEMAP ioctl; None where the file system does not answer it."""
    import fcntl
    import struct
    header = struct.Struct("=QQIIII")   # struct fiemap: start, length, flags, mapped, count, reserved
    extent = struct.Struct("=QQQ2QI3I")  # struct fiemap_extent: logical, physical, length, 2 reserved, flags, 3
    buffer = bytearray(header.pack(0, 2**64 - 1, 0, 0, FIEMAP_EXTENTS, 0) + bytes(extent.size * FIEMAP_EXTENTS))
    try:
        with open(path, "rb") as f:
            fcntl.ioctl(f.fileno(), FS_IOC_FIEMAP, buffer)
    except OSError:
        return None
    mapped = header.unpack_from(buffer)[3]
    extents = (extent.unpack_from(buffer, header.size + k * extent.size) for k in range(mapped))
    return sum(e[2] for e in extents if e[5] & FIEMAP_EXTENT_DELALLOC)  # (length, flags)


@pytest.mark.parametrize("over_another", [False, True])
def test_closing_a_recording_leaves_its_write_back_to_the_system(tmp_path, over_another):
    # The recorder makes its file first (to lock it), and Rerun opens it with a truncation, which on ext4 marks it
    # to be written back, whole, at the next close: Rerun's close then waited for the recording to reach the disk
    # (87-106 ms for 81 MB). The recorder takes that mark while the file is empty (lab.recorder
    # ._take_truncation_mark), so a closed recording is still waiting for the system's write-back, as a file
    # written anew is. Renamed over an earlier recording it would be written back at once too (32 ms for 80 MB):
    # the earlier one is removed first.
    fresh = tmp_path / "fresh.bin"
    fresh.write_bytes(os.urandom(4 << 20))
    if not delayed_bytes(fresh):
        pytest.skip("this file system shows no delayed allocation (FIEMAP), so a write-back on close is not seen")
    sim = Simulation(Params(grid_size=20))
    path = tmp_path / "run.rrd"
    if over_another:
        path.write_bytes(b"an earlier recording")
    record_every_frame(sim, path, 200)
    size = path.stat().st_size
    assert size > 1 << 20
    delayed = delayed_bytes(path)
    assert delayed is not None and delayed > size // 2, f"{delayed} of {size} bytes still to be placed"
