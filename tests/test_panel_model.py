"""The panel's model without a display: edits, restart, pause and step, steps per frame, picking in canvas
pixels, zoom, pan and fit, blow-ups, the read-outs and the record toggle, all through PanelModel's public members."""

import pathlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from lab.panel_model import (FIT_MARGIN, FPS_WINDOW, PICK_PIXELS, READOUT_EVERY, REAL_TIME_FRAME_S, WARMUP_FRAMES,
                             ZOOM_STEP, PanelModel)
from lab import panel_model
from lab.raster import View
from lab.renderer import disc_radius_px
from sim import Params

RERUN = str(pathlib.Path(sys.executable).with_name("rerun"))
BLOWUP = dict(grid_size=6, lambda_=100.0, force_limit=1e12, dt=0.01, integrator="euler", gravity_on=False,
              boundary_on=False, obstacles_on=False)


@pytest.fixture
def model():
    m = PanelModel()
    yield m
    m.close()


def pixel_of(model, i):
    return model.view.to_pixel(*model.sim.pos[i])


# ---------------------------------------------------------------------------------------------------- edits
def test_a_live_edit_applies_at_once(model):
    ok, msg = model.edit("gravity", "4.5")
    assert ok and msg == "" and model.sim.params.gravity == 4.5
    assert model.messages["gravity"].text == "" and not model.messages["gravity"].error
    assert model.shown_value("gravity") == "4.5"
    ok, _ = model.edit("gravity_on", False)
    assert ok and model.sim.params.gravity_on is False and model.shown_value("gravity_on") is False


def test_a_restart_only_edit_is_pending_until_restart(model):
    ok, msg = model.edit("grid_size", "5")
    assert ok and msg == "pending: applies on Restart"
    assert model.messages["grid_size"].text == msg and not model.messages["grid_size"].error
    assert model.sim.n == 9 and model.sim.params.grid_size == 3  # still the old block
    assert model.pending == {"grid_size": 5} and model.shown_value("grid_size") == "5"
    model.edit("dt", "0.0002")  # a live edit meanwhile applies and leaves the pending one pending
    assert model.sim.params.dt == 0.0002 and model.pending == {"grid_size": 5}
    model.restart()
    assert model.sim.n == 25 and model.sim.params.grid_size == 5 and model.sim.params.dt == 0.0002
    assert model.pending == {} and model.messages["grid_size"].text == ""


def test_editing_back_to_the_value_in_force_clears_the_pending_mark(model):
    model.edit("integrator", "rk4")
    assert model.pending == {"integrator": "rk4"}
    ok, msg = model.edit("integrator", "verlet")
    assert ok and msg == "" and model.pending == {}


def test_the_precision_applies_at_once_and_a_bad_one_names_the_choices(model):
    ok, msg = model.edit("precision", "mixed")
    assert ok and msg == "" and model.sim.params.precision == "mixed" and model.pending == {}
    assert model.shown_value("precision") == "mixed"
    ok, msg = model.edit("precision", "float16")
    assert not ok and msg == "precision = 'float16': must be one of float64, mixed"
    assert model.sim.params.precision == "mixed" and model.messages["precision"].error


@pytest.mark.parametrize("field,text,shown,range_", [
    ("dt", "-1", "0.0001", "(0, 0.01]"), ("dt", "abc", "0.0001", "(0, 0.01]"), ("dt", "nan", "0.0001", "(0, 0.01]"),
    ("grid_size", "5000", "3", "[1, 2000]"), ("lambda_", "-3", None, "[0, 10000]"), ("friction", "2", None, "[0, 1]"),
])
def test_a_bad_value_keeps_the_old_one_and_names_the_field_and_range(model, field, text, shown, range_):
    before = model.sim.params
    old_text = model.shown_value(field)
    ok, msg = model.edit(field, text)
    assert not ok and model.sim.params == before and model.pending == {}
    assert model.shown_value(field) == old_text and (shown is None or old_text == shown)
    name = "lambda" if field == "lambda_" else field
    assert msg.startswith(f"{name} =") and range_ in msg
    assert model.messages[field].text == msg and model.messages[field].error


def test_restart_with_params_takes_exactly_those(model):
    model.edit("grid_size", "7")
    model.restart(Params(grid_size=4, obstacles_on=False))
    assert model.sim.n == 16 and model.sim.params.obstacles_on is False and model.pending == {}


# ---------------------------------------------------------------------------------------------------- run control
def test_pause_holds_the_simulation_and_step_advances_one_step(model):
    assert model.advance() > 0
    model.toggle_pause()
    steps, pos = model.sim.steps, model.sim.pos.copy()
    assert model.advance() == 0 and model.sim.steps == steps
    np.testing.assert_array_equal(model.sim.pos, pos)
    model.request_step()
    assert model.advance() == 1 and model.sim.steps == steps + 1
    assert model.advance() == 0 and model.sim.steps == steps + 1  # one step per request
    model.toggle_pause()
    assert not model.paused and model.advance() > 0


def test_steps_per_frame_fixed_auto_and_bad_values(model):
    ok, msg = model.set_steps_per_frame("50")
    assert ok and msg == "" and model.steps_per_frame == 50
    steps = model.sim.steps
    assert model.advance() == 50 and model.sim.steps == steps + 50
    for bad in ("0", "100001", "-3", "abc", "2.5"):
        ok, msg = model.set_steps_per_frame(bad)
        assert not ok and "steps per frame" in msg and "[1, 100000]" in msg
        assert model.steps_per_frame == 50 and model.steps_per_frame_text == "50"  # the old value stays
        assert model.messages["steps_per_frame"].error
    ok, _ = model.set_steps_per_frame("auto")
    assert ok and model.steps_per_frame is None and model.steps_per_frame_text == "auto"
    assert model.messages["steps_per_frame"].text == ""
    # Auto: never more simulated time per frame than real time at 60 fps.
    for _ in range(5):
        assert 1 <= model.advance() <= REAL_TIME_FRAME_S / model.sim.params.dt
    with pytest.raises(ValueError, match="steps per frame"):
        PanelModel(steps_per_frame=0)


# ---------------------------------------------------------------------------------------------------- picking
def test_press_on_a_particle_picks_it_drag_moves_the_target_release_drops_it(model):
    model.toggle_pause()  # hold the block still
    col, row = pixel_of(model, 4)  # the centre of the 3x3 block
    assert model.press(col + 2, row + 1) == 4
    assert model.sim.picked == 4
    model.move(150.0, 250.0)
    assert model.sim.target == pytest.approx(model.view.to_world(150.0, 250.0))
    model.toggle_pause()
    start = np.linalg.norm(model.sim.pos[4] - model.sim.target)
    for _ in range(40):
        model.advance()
    assert np.linalg.norm(model.sim.pos[4] - model.sim.target) < 0.7 * start  # the spring pulls it there
    model.release()
    assert model.sim.picked is None


def test_the_pick_radius_is_the_disc_plus_a_few_pixels():
    model = PanelModel(Params(grid_size=1))
    model.toggle_pause()
    col, row = pixel_of(model, 0)
    reach = PICK_PIXELS + disc_radius_px(model.sim.params, model.view)
    assert model.press(col + reach + 1, row) is None and model.sim.picked is None
    assert model.press(col, row - (reach + 1)) is None
    assert model.press(col + reach - 1, row) == 0
    model.release()
    assert model.press(-1, row) is None  # outside the canvas: nothing, however near


def test_picking_in_a_100x100_block_gets_the_particle_under_the_pointer():
    model = PanelModel(Params(grid_size=100))
    model.toggle_pause()
    i = 5050
    picked = model.press(*pixel_of(model, i))
    assert picked is not None
    # The nearest particle to the pointer: within a pixel of the one aimed at.
    assert np.linalg.norm(model.sim.pos[picked] - model.sim.pos[i]) <= 1.5 / model.view.scale


def test_the_wheel_zooms_about_the_pointer_and_a_drag_on_empty_space_pans(model):
    model.toggle_pause()
    col, row = pixel_of(model, 4)
    world = model.sim.pos[4].copy()
    before = model.view.scale
    model.zoom(col, row, 3)  # three clicks in: the particle under the pointer stays under it
    assert model.view.scale == pytest.approx(before * ZOOM_STEP ** 3)
    assert model.view.to_pixel(*world) == pytest.approx((col, row), abs=1e-9)
    assert disc_radius_px(model.sim.params, model.view) == pytest.approx(
        ZOOM_STEP ** 3 * disc_radius_px(model.sim.params, View(model.view.width)))  # discs are world-sized
    model.zoom(-5, row, 1)  # outside the canvas: the wheel scrolls the controls, the view stays
    assert model.view.scale == pytest.approx(before * ZOOM_STEP ** 3)
    model.zoom(col, row, -3)
    assert model.view.scale == pytest.approx(before)
    # A press on empty space picks nothing and drags the picture along with the pointer.
    assert model.press(20, 20) is None and model.sim.picked is None
    model.move(60, 50)
    model.move(120, 80)
    model.release()
    assert model.view.to_pixel(*world) == pytest.approx((col + 100, row + 60), abs=1e-9)
    model.move(300, 300)  # released: moving no longer pans
    assert model.view.to_pixel(*world) == pytest.approx((col + 100, row + 60), abs=1e-9)
    # A press on a particle still picks it, and its drag moves the spring, not the view.
    col, row = pixel_of(model, 4)
    assert model.press(col, row) == 4
    model.move(col + 50, row)
    assert model.view.to_pixel(*world) == pytest.approx((col, row), abs=1e-9)
    model.release()
    assert model.key("h") == "home"
    assert model.view.state() == View(model.view.width).state()


def test_fit_all_shows_every_particle_those_flung_out_of_the_box_too():
    model = PanelModel(Params(grid_size=10, boundary_on=False, obstacles_on=False))
    try:
        pos = model.sim.pos.copy()
        pos[[0, 7]] = [[3.5, 0.2], [-1.0, 2.0]]
        model.sim.pos = pos
        assert not all(model.view.contains(*pixel_of(model, i)) for i in (0, 7))
        assert model.key("f") == "fit"
        assert all(model.view.contains(*pixel_of(model, i)) for i in range(model.sim.n))
        xmin, ymin, xmax, ymax = model.view.world_rect()
        assert xmax - xmin == pytest.approx((3.5 + 1.0) * (1 + 2 * FIT_MARGIN), rel=1e-9)  # fitted, not loose
        model.key("h")
        model.resize_canvas(900, 600)  # a wider window: the same centre, the shorter side shows the same
        assert model.view.world_rect()[1::2] == pytest.approx(View(600).world_rect()[1::2])
        assert model.view.world_rect()[2] - model.view.world_rect()[0] == pytest.approx(1.08 * 1.5)
    finally:
        model.close()


# ---------------------------------------------------------------------------------------------------- blow-up
def test_blowup_pauses_and_says_what_to_try():
    model = PanelModel(Params(**BLOWUP))
    for _ in range(200):
        model.advance()
        if model.paused:
            break
    assert model.paused and model.status.error
    assert "blow-up" in model.status.text and "particle" in model.status.text and "time step" in model.status.text
    assert np.all(np.isfinite(model.sim.pos))  # the last good state
    model.restart(Params())
    assert not model.paused and model.status.text == ""


# ---------------------------------------------------------------------------------------------------- read-outs
def test_fps_and_the_steady_report_come_from_frame_times(model):
    assert model.fps == 0.0 and model.steady_report() is None
    for k in range(WARMUP_FRAMES + 10):
        model.frame_shown(now=0.1 * k)
    assert model.fps == pytest.approx(10.0)
    report = model.steady_report()
    assert report.startswith(f"10 frames after {WARMUP_FRAMES} of warm-up") and "10.0 frames/s" in report
    for k in range(FPS_WINDOW):  # the window forgets the old rate
        model.frame_shown(now=3.0 + 0.05 * (k + 1))
    assert model.fps == pytest.approx(20.0)


def test_energy_history_and_stats_refresh_every_few_frames(model, monkeypatch):
    # A read-out of 9 particles is never dear, even where a loaded machine stalls one for 20 ms (READOUT_FREE_S)
    monkeypatch.setattr(panel_model, "READOUT_FREE_S", 0.25)
    refreshed = 0
    for _ in range(4 * READOUT_EVERY):
        model.advance()
        refreshed += model.refresh_readouts()
        model.frame_shown()
    # Frames 0 and 1, then every READOUT_EVERY-th.
    assert refreshed == len(model.energy_history) == 2 + (4 * READOUT_EVERY - 1) // READOUT_EVERY
    series = model.energy_series()
    times, conserved = series["conserved"]
    assert len(times) == len(conserved) == len(model.energy_history)
    assert times == sorted(times) and times[-1] > 0
    assert conserved[-1] == pytest.approx(model.sim.energy().total_plus_ledger, rel=1e-3)
    assert model.stats_lines[0].startswith("FPS") and "particles 9" in model.stats_lines[1]
    model.restart()
    assert len(model.energy_history) == 0


# ---------------------------------------------------------------------------------------------------- recording
def verify(path):
    r = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_record_toggle_writes_a_recording_that_survives_a_restart(model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert model.set_recording(True) and model.recording
    first = tmp_path / model.recording_path
    assert first.parent == tmp_path / "recordings" and first.suffix == ".rrd"
    assert str(model.recording_path) in model.record_text
    for _ in range(5):
        model.advance()
    assert model.session.recorder.logged_frames == list(range(6))  # the initial state and every frame stepped
    model.restart()  # recording goes on, into a new file
    assert model.recording and tmp_path / model.recording_path != first
    second = tmp_path / model.recording_path
    for _ in range(5):
        model.advance()
    assert not model.set_recording(False) and not model.recording and model.recording_path is None
    assert model.record_text == f"saved {second.relative_to(tmp_path)}"
    for path in (first, second):
        assert path.stat().st_size > 0
        verify(path)


def test_a_recorder_that_cannot_start_leaves_recording_off(model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recordings").write_text("a file where the folder should be")
    assert not model.set_recording(True) and not model.recording
    assert model.record_text.startswith("cannot record:")
    assert model.advance() > 0  # the panel goes on
    with pytest.raises(ValueError, match="record_to"):
        model.record_to = "printer"


def test_a_huge_steps_per_frame_is_stepped_in_slices_and_the_panel_stays_responsive():
    from lab.panel_model import SLICE_S, SLICED_NOTE
    model = PanelModel(Params(grid_size=30), steps_per_frame=100_000)
    sim = model.sim
    start_steps, start_frame = sim.steps, sim.frame
    model.advance()  # the frame's first slice (and the kernels' load)
    took = []
    while sim.frame == start_frame:
        t0 = time.perf_counter()
        model.advance()
        took.append(time.perf_counter() - t0)
        if sim.frame == start_frame:
            assert model.sliced and model.messages["steps_per_frame"].text == SLICED_NOTE
    assert sim.frame == start_frame + 1 and sim.steps - start_steps == 100_000  # the whole frame, counted once
    # Each shown frame did a slice (0.05 s of stepping, sized from the steps before it), not all. The median, not
    # the longest: a slice the machine stalled in took 0.67 s in a CI dry run, of 411 slices (longest < 0.5 s
    # before), and one slice of the frame's 20 s is a slice all the same.
    assert len(took) > 10 and np.median(took) < 2 * SLICE_S and max(took) < 0.1 * sum(took)
    # A restart drops the slices left; the note goes once frames fit in a slice again.
    model.advance()
    model.restart()
    assert model.set_steps_per_frame("10")[0]
    model.advance()
    assert model.sim.steps == 10 and not model.sliced and model.messages["steps_per_frame"].text == ""


# ---------------------------------------------------------------------------------------------------- first use
def test_keys_pause_step_and_restart(model):
    model.advance()
    assert model.key("space") == "pause" and model.paused
    steps = model.sim.steps
    assert model.advance() == 0 and model.sim.steps == steps
    assert model.key(".") == "step" and model.advance() == 1 and model.sim.steps == steps + 1 and model.paused
    assert model.key("space") == "resume" and not model.paused
    model.edit("grid_size", "4")
    assert model.key("r") == "restart" and model.sim.n == 16 and model.sim.steps == 0
    assert model.key("x") is None


def test_defaults_start_the_scene_again_with_every_field_at_its_default(model):
    model.edit("gravity", "3")   # live
    model.edit("grid_size", "6")  # pending
    model.defaults()
    assert model.sim.params == Params() and model.pending == {} and model.shown_value("gravity") == "1"
    assert model.messages["grid_size"].text == ""


def test_a_dear_read_out_waits_until_it_is_a_small_share_of_the_time(model, monkeypatch):
    # As psi6 and the pair sums are at 1M particles (0.3 s): here a read-out made to take 60 ms.
    from lab.panel_model import READOUT_SHARE
    measure = model.sim.measure

    def dear_measure(*args, **kwargs):
        time.sleep(0.06)
        return measure(*args, **kwargs)

    monkeypatch.setattr(model.sim, "measure", dear_measure)
    refreshed = []
    started = time.perf_counter()
    # Until the fourth read-out (about 1.3 s), not for a fixed time: a stalled read-out pushes the next ones later
    while len(refreshed) < 4 and time.perf_counter() - started < 15.0:
        model.advance()
        if model.refresh_readouts():
            refreshed.append(time.perf_counter())
        model.frame_shown()
    wall = time.perf_counter() - started
    assert model.frames_shown > 40  # the frames went on between the read-outs
    # Frames 0 and 1, then one each 0.06 s / READOUT_SHARE (0.6 s) at most: 4 or 5, not one every 4th frame.
    assert 3 <= len(refreshed) <= 2 + wall * READOUT_SHARE / 0.06 + 1
    assert min(np.diff(refreshed[1:])) >= 0.06 / READOUT_SHARE - 0.01


def test_the_first_read_out_loading_the_compiled_code_does_not_hold_back_the_next(model, monkeypatch):
    # A process's first read-out loads the instruments' compiled code: 90 ms here, a second or more on a loaded
    # machine (made 0.5 s here). Timed as a read-out's cost, it held the next ones back for 5 s (CI's watchdog
    # test saw no read-out in its 40 frames).
    from lab.panel_model import READOUT_EVERY
    measure = model.sim.measure
    calls = []

    def first_dear(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            time.sleep(0.5)
        return measure(*args, **kwargs)

    monkeypatch.setattr(model.sim, "measure", first_dear)
    # Timed, the first would count as dear (0.5 s): a read-out of 9 particles is not, even where a loaded machine
    # stalls one for 20 ms (READOUT_FREE_S, which held back all but 2 of the 9 in a CI dry run)
    monkeypatch.setattr(panel_model, "READOUT_FREE_S", 0.25)
    model.set_steps_per_frame("1")
    refreshed = 0
    for _ in range(8 * READOUT_EVERY):
        model.advance()
        model.frame_shown()
        refreshed += model.refresh_readouts()
    assert refreshed == 1 + 8  # the first frame's and every READOUT_EVERY-th after it


def test_a_step_that_outlasts_a_frame_runs_in_the_background_and_nothing_reads_it_half_done(model, monkeypatch):
    # As a step of 1M particles does (80 ms here): a step made to take 0.12 s, four frames' worth at 1/30 s.
    model.set_steps_per_frame("1")
    model.advance()  # (compiled before the clock starts: the step and the read-outs)
    model.refresh_readouts()
    sim = model.sim
    step = sim.step
    inside = threading.Event()
    events = []

    spans = []

    def slow_step(n, **kwargs):
        inside.set()
        begun = time.perf_counter()
        time.sleep(0.12 * n)  # lets go of the GIL, as the compiled step does (nogil)
        events.append("step")
        spans.append((begun, time.perf_counter()))
        inside.clear()
        return step(n, **kwargs)

    monkeypatch.setattr(sim, "step", slow_step)
    original_measure = sim.measure

    def measure(*args, **kwargs):
        assert not inside.is_set(), "a read-out ran during a step"
        return original_measure(*args, **kwargs)

    monkeypatch.setattr(sim, "measure", measure)
    frames, drawn, started = 0, 0, time.perf_counter()
    took = []
    while time.perf_counter() - started < 2.0:
        t0 = time.perf_counter()
        model.advance()
        if not model.stepping:
            assert not inside.is_set()
            drawn += 1  # the panel draws only now
        model.refresh_readouts()
        time.sleep(0.01)  # the window's own frame
        model.frame_shown()
        frames += 1
        took.append(time.perf_counter() - t0)
    # Medians, not totals: a machine that stalls for a few tenths of a second must not fail what is measured
    assert np.median(took) < 1 / 30  # the frames did not wait for the steps (a step is 0.12 s)
    gaps = [b[0] - a[1] for a, b in zip(spans, spans[1:])]
    assert len(spans) >= 5 and np.median(gaps) < 0.06  # and the steps ran back to back meanwhile (a frame apart)
    assert drawn < frames / 2  # most frames showed the last picture again
    # An edit waits for the step under way and applies after it, never during it.
    model.advance()
    model.frame_shown()  # starts the next background step
    assert model.stepping
    assert model.edit("gravity", "2.5")[0]
    assert not inside.is_set() and model.sim.params.gravity == 2.5 and not model.stepping
    model.close()  # waits for any step and ends the stepping thread
    assert not inside.is_set()


def test_a_pause_during_a_background_slice_keeps_the_slice_and_a_restored_pick_is_let_go(model, monkeypatch):
    model.set_steps_per_frame("3")
    model.advance()
    model.frame_shown()
    monkeypatch.setattr(model, "_step_cost", 0.2)  # a step dearer than a frame: the next slice (1 step) runs beside
    steps = model.sim.steps
    model.step_in_background()
    assert model.stepping or model._stepping is not None
    model.toggle_pause()  # paused while the slice runs
    model.settle()
    model.toggle_pause()
    assert model.sim.steps == steps + 1
    while model.sim.frame == 1:  # the frame ends after its three steps, not four: the paused slice counted
        model.advance()
        model.step_in_background()
    assert model.sim.steps == steps + 3
    # A state captured while a particle was dragged comes back with its pick: the button is up, so it is let go.
    model.settle()
    sim = model.sim
    sim.pick(*sim.pos[4], radius=0.01)
    model.history.offer(sim, now=1e6)
    sim.release()
    model.scrub(len(model.history) - 1)
    assert model.sim.picked == 4
    model.release()  # the panel's frame with the button up
    assert model.sim.picked is None


def test_when_drawing_nearly_fills_a_frame_the_steps_keep_half_its_time(model):
    from lab.panel_model import STEP_SHARE
    model.set_speed("max")
    model._step_cost = 1e-3
    model._other_cost = 0.030  # Xvfb's software rendering: 27-29 ms a frame of its own
    assert model.steps_this_frame() == int(STEP_SHARE * 0.030 / 1e-3)  # 15, not the 2.5 ms floor's 2


def test_time_shows_one_step_and_particles_outside_the_box_are_counted():
    from lab.panel_model import time_decimals
    assert [time_decimals(dt) for dt in (1e-4, 2e-4, 5.7e-5, 1e-3, 0.01)] == [4, 4, 5, 3, 3]
    model = PanelModel(Params(boundary_on=False, obstacles_on=False, gravity_on=False, dt=1e-4))
    try:
        model.request_step()
        model.paused = True
        model.advance()
        model.refresh_readouts()
        assert "t = 0.0001 s" in model.stats_lines[0] and "outside" not in model.stats_lines[0]
        pos = model.sim.pos.copy()
        pos[[0, 4]] = [[1.3, 0.5], [-0.2, 0.4]]  # two particles flew out of the open box
        model.sim.pos = pos
        model.refresh_readouts()
        assert "2 outside the box" in model.stats_lines[0]
    finally:
        model.close()


@pytest.mark.parametrize("field", ["dt", "grid_size", "gravity_on", "integrator", "precision", "thermostat_tau", "r0"])
def test_every_field_has_a_tooltip_with_its_meaning_unit_range_and_when_it_applies(field):
    from lab.controls import tooltip
    from sim import LIVE_FIELDS
    text = tooltip(field)
    described = Params.describe(field)
    assert text.startswith(described["doc"])
    assert ("Applies at once." if field in LIVE_FIELDS else "Applies on Restart.") in text
    if described.get("unit"):
        assert f"unit: {described['unit']}" in text
    if described["kind"] != "bool":
        assert described["range"][1:] in text


def test_speed_sets_the_auto_steps_within_the_frame_budget(model):
    from lab.panel_model import FRAME_TARGET_S
    dt = model.sim.params.dt
    model._step_cost = 1e-6           # cheap steps: the speed decides
    assert model.speed == 1.0 and model.steps_this_frame() == int(REAL_TIME_FRAME_S / dt)
    assert model.set_speed("0.25") == (True, "") and model.steps_this_frame() == int(0.25 * REAL_TIME_FRAME_S / dt)
    for bad in ("0", "-1", "fast", "1e9"):
        ok, msg = model.set_speed(bad)
        assert not ok and msg.startswith("speed =") and "'max'" in msg and model.speed == 0.25
    model._step_cost = 1e-3           # 1 ms a step, 10 ms a frame of drawing: 23 steps keep the frame in 1/30 s
    model._other_cost = 0.010
    assert model.set_speed("max")[0] and model.speed is None and model.speed_text == "max"
    assert model.steps_this_frame() == int((FRAME_TARGET_S - 0.010) / 1e-3)
    model.set_speed("1")
    assert model.steps_this_frame() == int((FRAME_TARGET_S - 0.010) / 1e-3)  # the budget binds before the speed
    # The achieved speed: simulated seconds per real second over the frames shown.
    model.set_speed("max")
    for k in range(10):
        model.sim.step(10)
        model.frame_shown(now=100.0 + 0.1 * k)
    assert model.achieved_speed == pytest.approx(10 * dt / 0.1, rel=1e-9)
    k = 10
    while not model.refresh_readouts():  # the read-outs come every few frames
        model.sim.step(10)
        model.frame_shown(now=100.0 + 0.1 * k)
        k += 1
    assert any(line.startswith("speed max sim s per s (achieved 0.01)") for line in model.stats_lines)
