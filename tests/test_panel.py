"""The control panel in a real window under Xvfb, driven by real X input events (xdotool). What the panel does
without a window is tested in test_panel_model.py; this is the window: widgets, mouse, screenshots."""

import contextlib
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT
from lab.panel_model import ZOOM_STEP
from xvfb import image_stats, xvfb_display

pytestmark = [
    pytest.mark.ui,
    pytest.mark.skipif(shutil.which("xdotool") is None and not os.environ.get("CI"), reason="xdotool is not installed"),
]


@pytest.fixture(scope="module")
def display():
    with xvfb_display(1280, 800) as d:
        old = os.environ.get("DISPLAY")
        os.environ["DISPLAY"] = d
        try:
            yield d
        finally:
            if old is None:
                os.environ.pop("DISPLAY", None)
            else:
                os.environ["DISPLAY"] = old


def xdo(*args):
    r = subprocess.run(["xdotool", *map(str, args)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    return r.stdout


class Driver:
    """Runs the panel's frames in this process and sends it X events between frames."""

    def __init__(self, panel):
        self.panel = panel
        panel.build()
        self.frames(5)
        wid = xdo("search", "--sync", "--name", "particle-lab").split()[0]
        geo = dict(line.split("=") for line in xdo("getwindowgeometry", "--shell", wid).split())
        self.origin = (int(geo["X"]), int(geo["Y"]))

    def frames(self, n=3):
        for _ in range(n):
            self.panel.frame()
            time.sleep(0.01)

    def until(self, predicate, seconds: float = 10.0, at_least: int = 4) -> bool:
        """Render `at_least` frames, then more until `predicate()` holds or `seconds` have passed; whether it holds.
        For what an input does: the window reads input once a frame, and a click on a slider shows in the frame
        after."""
        self.frames(at_least)
        deadline = time.monotonic() + seconds
        while not predicate() and time.monotonic() < deadline:
            self.frames(1)
        return bool(predicate())

    def screen_of(self, tag):
        dpg = self.panel.dpg
        (x0, y0), (x1, y1) = dpg.get_item_rect_min(tag), dpg.get_item_rect_max(tag)
        return int(self.origin[0] + (x0 + x1) / 2), int(self.origin[1] + (y0 + y1) / 2)

    def click(self, tag):
        x, y = self.screen_of(tag)
        xdo("mousemove", x, y)
        self.frames(2)
        xdo("click", 1)
        self.frames(4)

    def type_into(self, tag, text):
        self.click(tag)
        xdo("key", "ctrl+a")
        self.frames(2)
        for ch in text:  # one key per frame: the window reads its input once per frame
            xdo("type", "--", ch)
            self.frames(2)
        xdo("key", "Return")
        self.frames(4)

    def world_to_screen(self, x, y):
        dpg = self.panel.dpg
        cx, cy = dpg.get_item_rect_min("canvas")
        col, row = self.panel.model.view.to_pixel(x, y)
        return int(self.origin[0] + cx + col), int(self.origin[1] + cy + row)


@pytest.fixture(scope="module")
def shared_driver(display):
    # One window for the whole module: Dear PyGui does not survive re-creating its context many times in one
    # process, and one long-lived window is also what a person uses.
    from lab.panel import Panel
    panel = Panel(vsync=False)
    d = Driver(panel)
    yield d
    panel.close()


def reset(d, **changes):
    """Test set-up: back to the demo (or the demo with `changes`), running, nothing picked."""
    from lab.scene_choice import SEED_DEMO
    from sim import Params
    panel = d.panel
    panel.model.release()
    panel.home_view()
    if panel.model.scene != SEED_DEMO:
        panel.choose_scene(SEED_DEMO)
    panel.restart(Params(**changes))
    d.frames(3)
    return panel


@pytest.fixture
def driver(shared_driver):
    reset(shared_driver)
    return shared_driver


def canvas_pixels(path, panel):
    from PIL import Image
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    x0, y0 = (int(v) for v in panel.dpg.get_item_rect_min("canvas"))
    view = panel.model.view
    return img[y0:y0 + view.height, x0:x0 + view.width]


def test_starts_with_the_demo_and_shows_particles_and_obstacles(driver, output_dir):
    panel = driver.panel
    assert panel.model.sim.n == 9 and panel.model.sim.params.obstacles_on
    driver.frames(30)
    assert panel.model.sim.frame >= 30 and panel.model.sim.time > 0  # it is running
    shot = panel.screenshot(output_dir / "panel-demo.png")
    w, h, distinct, std = image_stats(shot)
    assert w >= 1000 and distinct > 30 and std > 5
    canvas = canvas_pixels(shot, panel)
    obstacle_fill = np.all(np.abs(canvas - [56, 56, 66]) <= 3, axis=2)
    assert obstacle_fill.sum() > 2000  # the two obstacles are drawn (filled)
    # Nine particles of more than 50 pixels each, coloured by speed: the ramp's saturated colours, from blue at
    # rest to green and yellow (how fast the block falls by frame 30 depends on the frame rate)
    ramp = canvas.max(axis=2) - canvas.min(axis=2) > 80
    assert ramp.sum() > 9 * 50


def test_the_potential_diagram_has_room_at_the_first_window_size(driver, output_dir):
    """At the window's first size (1100 x 790) the control column leaves the pair-potential diagram the height of
    the plots under the canvas, inside the window and drawn (53 px of it showed, the rest ran past the bottom)."""
    panel, dpg = driver.panel, driver.panel.dpg
    driver.frames(3)
    assert (dpg.get_viewport_client_width(), dpg.get_viewport_client_height()) == (1100, 790)
    (x, y), (w, h) = dpg.get_item_rect_min("plot:potential"), dpg.get_item_rect_size("plot:potential")
    assert h >= 140 and w >= 400, (w, h)
    assert y + h <= 790
    shot = panel.screenshot(output_dir / "panel-potential.png")
    from PIL import Image
    diagram = np.asarray(Image.open(shot).convert("RGB"))[int(y):int(y + h), int(x):int(x + w)]
    assert len(np.unique(diagram.reshape(-1, 3), axis=0)) > 20  # axes, the curve and its lines, not an empty box


def test_grid_size_30_and_restart_gives_900_particles(driver, output_dir):
    driver.type_into("input:grid_size", "30")
    panel = driver.panel
    assert panel.model.sim.n == 9  # grid size waits for Restart...
    assert "pending" in panel.dpg.get_value("msg:grid_size")
    driver.click("button:restart")
    assert panel.model.sim.n == 900 and panel.model.sim.params.grid_size == 30
    assert panel.dpg.get_value("msg:grid_size") == ""
    driver.frames(20)
    panel.screenshot(output_dir / "panel-30x30.png")


def test_toggle_gravity_applies_at_once(driver):
    panel = driver.panel
    assert panel.model.sim.params.gravity_on
    driver.click("check:gravity_on")
    assert panel.model.sim.params.gravity_on is False
    driver.click("check:gravity_on")
    assert panel.model.sim.params.gravity_on is True


def test_the_precision_combo_applies_at_once(driver, output_dir):
    # A real click opens the combo and another picks "mixed", the second of its items, below it
    panel = driver.panel
    assert panel.model.sim.params.precision == "float64" and panel.dpg.get_value("input:precision") == "float64"
    float64 = panel.model.sim.forces()
    x, y = driver.screen_of("input:precision")
    height = panel.dpg.get_item_rect_size("input:precision")[1]  # (0 while its list is open)
    driver.click("input:precision")
    panel.screenshot(output_dir / "panel-precision-combo.png")
    xdo("mousemove", x, int(y + 2 * height + 4))  # below the combo's row: float64's, then mixed's
    driver.frames(2)
    xdo("click", 1)
    driver.frames(4)
    assert panel.model.sim.params.precision == "mixed" and panel.model.pending == {}  # live: no Restart
    assert panel.dpg.get_value("input:precision") == "mixed" and panel.dpg.get_value("msg:precision") == ""
    assert not np.array_equal(panel.model.sim.forces(), float64)


def test_invalid_time_step_keeps_the_old_value_and_says_why(driver, output_dir):
    panel = driver.panel
    old = panel.model.sim.params.dt
    for bad in ("-1", "abc", "nan"):
        driver.type_into("input:dt", bad)
        assert panel.model.sim.params.dt == old
        assert panel.dpg.get_value("input:dt") == f"{old:g}"
        msg = panel.dpg.get_value("msg:dt")
        assert msg.startswith("dt") and "must be" in msg
    driver.type_into("input:grid_size", "5000")
    assert "grid_size" in panel.dpg.get_value("msg:grid_size") and panel.model.pending == {}
    panel.screenshot(output_dir / "panel-invalid-input.png")
    driver.type_into("input:dt", "0.0002")  # a valid one applies at once (dt is live)
    assert panel.model.sim.params.dt == 0.0002 and panel.dpg.get_value("msg:dt") == ""


def test_press_on_a_particle_and_drag_it(driver, output_dir):
    panel = driver.panel
    panel.toggle_pause()  # set-up: hold the block still so we know where the particle is
    assert panel.model.paused
    i = 4  # the centre of the 3x3 block
    x, y = panel.model.sim.pos[i]
    sx, sy = driver.world_to_screen(x, y)
    xdo("mousemove", sx + 2, sy + 1)
    driver.frames(2)
    xdo("mousedown", 1)
    driver.frames(3)
    assert panel.model.sim.picked == i
    target = (0.25, 0.55)
    tx, ty = driver.world_to_screen(*target)
    for k in range(1, 6):
        xdo("mousemove", sx + (tx - sx) * k // 5, sy + (ty - sy) * k // 5)
        driver.frames(2)
    assert panel.model.sim.target == pytest.approx(target, abs=3 / panel.model.view.scale)
    panel.toggle_pause()  # resume (the mouse is busy holding the particle): the spring pulls it to the cursor
    start = np.linalg.norm(panel.model.sim.pos[i] - target)
    driver.frames(40)
    shot = panel.screenshot(output_dir / "panel-drag.png")
    assert np.linalg.norm(panel.model.sim.pos[i] - target) < 0.7 * start
    canvas = canvas_pixels(shot, panel)
    yellow = (canvas[..., 0] > 230) & (canvas[..., 1] > 200) & (canvas[..., 2] < 60)
    assert yellow.sum() > 30  # the picked particle (and the spring line) in yellow
    xdo("mouseup", 1)
    driver.frames(3)
    assert panel.model.sim.picked is None


def test_picking_works_at_100x100(shared_driver):
    d = shared_driver
    panel = reset(d, grid_size=100)
    try:
        d.click("button:pause")
        i = 5050
        sx, sy = d.world_to_screen(*panel.model.sim.pos[i])
        xdo("mousemove", sx, sy)
        d.frames(2)
        xdo("mousedown", 1)
        d.frames(2)
        picked = panel.model.sim.picked
        assert picked is not None
        # The nearest particle to the cursor, within a pixel of the one aimed at.
        assert np.linalg.norm(panel.model.sim.pos[picked] - panel.model.sim.pos[i]) <= 1.5 / panel.model.view.scale + 1e-12
        xdo("mouseup", 1)
        d.frames(2)
        assert panel.model.sim.picked is None
    finally:
        if panel.model.paused:
            panel.toggle_pause()


def test_blowup_pauses_and_says_what_to_try(shared_driver):
    d = shared_driver
    panel = reset(d, grid_size=6, lambda_=100.0, force_limit=1e12, dt=0.01, integrator="euler",
                  gravity_on=False, boundary_on=False, obstacles_on=False)
    d.frames(200)
    assert panel.model.paused
    status = panel.dpg.get_value("text:status")
    assert "blow-up" in status and "particle" in status and "time step" in status
    assert np.all(np.isfinite(panel.model.sim.pos))


def test_screenshot_cli_and_no_display_message(display, output_dir, tmp_path):
    shot = output_dir / "panel-cli.png"
    r = subprocess.run([sys.executable, "-m", "lab", "--frames", "30", "--screenshot", str(shot)], cwd=ROOT,
                       capture_output=True, text=True, timeout=180, env={**os.environ, "DISPLAY": display})
    assert r.returncode == 0, r.stderr
    assert image_stats(shot)[2] > 30
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "lab"], cwd=ROOT, capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no display" in lines[0] and "particle-lab run" in lines[0]


def test_show_partition_colours_by_cell_and_draws_the_grid(driver, output_dir):
    panel = reset(driver, grid_size=20)
    driver.frames(5)
    before = canvas_pixels(panel.screenshot(output_dir / "panel-speed-colours.png"), panel)
    driver.click("check:show_partition")
    assert panel.model.sim.params.show_partition is True  # applies at once
    driver.frames(5)
    after = canvas_pixels(panel.screenshot(output_dir / "panel-partition.png"), panel)
    # The cells' palette colours, each over a good many pixels, instead of the speed ramp (which may pass near one
    # of them, never over a particle's worth of pixels of several). The count of distinct colours this compared
    # before depended on how fast the particles went (17 against 18 once).
    from lab.palette import CELL_PALETTE
    palette_pixels = lambda img: (np.abs(img[:, :, None, :] - CELL_PALETTE.astype(int)).max(-1) <= 8).sum((0, 1))
    assert (palette_pixels(after) >= 100).sum() >= 6 and (palette_pixels(before) >= 100).sum() <= 1
    driver.click("check:show_partition")
    assert panel.model.sim.params.show_partition is False


def test_record_toggle_saves_a_verifiable_recording(driver):
    import pathlib
    panel = driver.panel
    driver.click("check:record")
    assert panel.model.recording and panel.dpg.get_value("check:record"), panel.dpg.get_value("text:record")
    assert panel.model.recording_path is not None
    path = pathlib.Path(panel.model.recording_path)
    assert str(path) in panel.dpg.get_value("text:record")
    driver.frames(30)
    driver.click("check:record")
    assert not panel.model.recording and "saved" in panel.dpg.get_value("text:record")
    rerun = str(pathlib.Path(sys.executable).with_name("rerun"))
    r = subprocess.run([rerun, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    path.unlink()


def shown_temperature(panel):
    """The temperature the read-out shows (the "T ..." line of the statistics)."""
    line = next(l for l in panel.dpg.get_value("text:stats").splitlines() if l.startswith("T "))
    return float(line.split()[1])


def test_heat_raises_the_shown_temperature_and_the_plots_are_drawn(driver, output_dir):
    panel = driver.panel
    panel.choose_scene("liquid")
    panel.restart(panel.model.sim.params.replace(grid_size=10))
    assert panel.dpg.get_value("input:scene") == "liquid" and panel.model.sim.n == 100
    driver.frames(40)
    before = np.mean([shown_temperature(panel) for _ in range(8) if driver.frames(4) is None])
    target = panel.model.sim.params.thermostat_target
    for _ in range(3):
        driver.click("button:heat")
    assert panel.model.sim.params.thermostat_target == pytest.approx(target * 1.25 ** 3, rel=1e-12)
    assert panel.dpg.get_value("input:thermostat_target") == f"{target * 1.25 ** 3:g}"
    driver.frames(60)
    after = np.mean([shown_temperature(panel) for _ in range(8) if driver.frames(4) is None])
    assert after > 1.4 * before
    for series in ("series:speed_density", "series:rayleigh", "series:pair_potential"):
        x, y = panel.dpg.get_value(series)[:2]
        assert len(x) == len(y) >= 30 and max(y) > 0, series
    assert panel.dpg.get_value("series:r0")[0] == [0.025]
    driver.click("button:cool")
    assert panel.model.sim.params.thermostat_target == pytest.approx(target * 1.25 ** 2, rel=1e-12)
    panel.screenshot(output_dir / "panel-liquid-heated.png")


def test_the_gas_scene_and_a_bad_time_constant(driver, output_dir):
    panel = driver.panel
    panel.choose_scene("gas")
    assert panel.model.sim.n == 400 and panel.dpg.get_value("check:thermostat_on") is True
    driver.frames(40)
    # The bath holds the kinetic temperature at 2 lambda with a spread of 4.6% at 400 particles (one read-out
    # came to 2.33, 3.5 of them, in a CI run): the mean of eight read-outs a few frames apart, 1.6%
    shown = []
    for _ in range(8):
        driver.frames(4)
        shown.append(shown_temperature(panel))
    assert np.mean(shown) / 0.1 == pytest.approx(2.0, rel=0.1) and len(set(shown)) > 1  # (read-outs, not one)
    driver.type_into("input:thermostat_tau", "-1")
    assert panel.model.sim.params.thermostat_tau == 0.05 and panel.dpg.get_value("input:thermostat_tau") == "0.05"
    assert panel.dpg.get_value("msg:thermostat_tau").startswith("thermostat_tau =")
    panel.screenshot(output_dir / "panel-gas.png")


def block_row(shot, panel):
    """The mean canvas row of the particles' pixels (whatever their speed's colour: what differs from the static
    scene): smaller is higher up."""
    canvas = canvas_pixels(shot, panel)
    scene = np.rint(panel.renderer._background * 255.0)
    rows, _ = np.nonzero(np.abs(canvas - scene).max(axis=2) > 60)
    assert rows.size > 0, "no particle in the picture"
    return rows.mean()


def test_rewind_reverse_save_and_load_from_real_clicks(driver, output_dir, tmp_path):
    panel = driver.panel
    model = panel.model
    driver.frames(90)  # the block falls for a while; the history keeps its states
    assert len(model.history) >= 20
    latest = model.sim.frame
    row_now = block_row(panel.screenshot(output_dir / "panel-before-rewind.png"), panel)
    (x0, y0), (_, y1) = panel.dpg.get_item_rect_min("slider:rewind"), panel.dpg.get_item_rect_max("slider:rewind")
    xdo("mousemove", int(driver.origin[0] + x0 + 4), int(driver.origin[1] + (y0 + y1) / 2))  # its left end
    driver.frames(2)
    xdo("click", 1)
    assert driver.until(lambda: model.scrub_index is not None)
    assert model.paused and model.sim.frame < latest - 20
    scrubbed = model.sim.frame
    row_then = block_row(panel.screenshot(output_dir / "panel-rewound.png"), panel)
    assert row_then < row_now - 5  # the picture moved back: the block is higher up, where it was
    assert "Rewound" in panel.dpg.get_value("text:status")
    driver.click("button:pause")  # Resume: on from the scrubbed state
    driver.frames(10)
    assert not model.paused and scrubbed < model.sim.frame < latest
    # Paused around the reversal: the frames a click renders step a running block, which could reach the floor
    # and bounce between the two readings (seen once in CI: the mean after the reversal was already falling)
    driver.click("button:pause")
    assert model.paused
    falling = model.sim.vel[:, 1].mean()
    driver.click("button:reverse")
    assert "velocity Verlet is time-symmetric" in panel.dpg.get_value("text:status")
    assert falling < 0 < model.sim.vel[:, 1].mean()  # it was falling; reversed, it rises
    driver.click("button:pause")  # on again
    assert not model.paused
    path = tmp_path / "panel.npz"
    driver.type_into("input:snapshot", str(path))
    driver.click("button:save")
    assert path.is_file() and "saved" in panel.dpg.get_value("text:snapshot")
    from sim import Simulation
    saved = Simulation.load(path)
    driver.frames(20)
    assert model.sim.frame > saved.frame
    driver.click("button:load")
    assert model.sim.frame == saved.frame and model.paused and np.array_equal(model.sim.pos, saved.pos)
    assert "loaded" in panel.dpg.get_value("text:snapshot")


def test_long_messages_wrap_in_their_box_and_never_move_the_controls(driver, output_dir):
    panel = driver.panel
    dpg = panel.dpg
    restart_y = dpg.get_item_rect_min("button:restart")[1]
    right = dpg.get_viewport_client_width()
    driver.type_into("input:gravity", "1e+99")
    driver.type_into("input:steps_per_frame", "abc")
    driver.type_into("input:grid_size", "5")
    msg = dpg.get_value("msg:gravity")
    assert msg.startswith("gravity = 1e+99") and msg.endswith("]")  # whole: field, value and allowed range
    assert dpg.get_value("msg:grid_size") == "grid size: pending: applies on Restart"
    assert dpg.get_value("mark:gravity") == "!" and dpg.get_value("mark:grid_size") == "*"
    assert dpg.get_item_rect_min("button:restart")[1] == restart_y   # nothing below the fields moved
    assert dpg.get_item_rect_max("msg:gravity")[0] <= right + 1       # wrapped inside the column
    panel.screenshot(output_dir / "panel-messages.png")
    driver.type_into("input:gravity", "1")
    assert dpg.get_value("msg:gravity") == "" and dpg.get_value("mark:gravity") == ""


def test_keys_pause_step_restart_and_save_but_not_while_typing(driver, tmp_path):
    panel = driver.panel
    model = panel.model
    x, y = driver.screen_of("text:stats")  # somewhere that takes no input
    xdo("mousemove", x, y)
    driver.frames(2)
    xdo("key", "space")
    driver.frames(3)
    assert model.paused
    steps = model.sim.steps
    xdo("key", "period")
    driver.frames(3)
    assert model.paused and model.sim.steps == steps + 1
    xdo("key", "space")
    driver.frames(3)
    assert not model.paused
    panel.dpg.set_value("input:snapshot", str(tmp_path / "by-key.npz"))
    xdo("key", "ctrl+s")
    driver.frames(3)
    assert (tmp_path / "by-key.npz").exists()
    driver.type_into("input:steps_per_frame", "r")  # an "r" typed into a field is text, not Restart
    assert model.messages["steps_per_frame"].error and model.sim.steps > 0
    xdo("mousemove", x, y)
    driver.frames(2)
    xdo("key", "r")
    driver.frames(2)
    assert model.sim.frame <= 2


def test_the_energy_plot_fits_its_lines_with_a_margin(driver):
    panel = driver.panel
    driver.frames(40)
    # Paused, so the lines stop growing: the plot fits its axes to what it drew a frame before (its last series
    # update could fall on the last frame, and a slow machine's did: 1.43 s against an axis to 1.35 s)
    panel.toggle_pause()
    driver.frames(3)
    lo, hi = panel.dpg.get_axis_limits("axis:y")
    values = [v for name in ("conserved", "kinetic", "potential") for v in panel.dpg.get_value(f"series:{name}")[1]]
    assert values and lo < min(values) and max(values) < hi          # every line inside, none on the frame
    t_lo, t_hi = panel.dpg.get_axis_limits("axis:x")
    times = panel.dpg.get_value("series:conserved")[0]
    assert t_lo <= min(times) and max(times) <= t_hi


def test_a_first_start_shows_its_progress_and_runs_nothing_until_the_kernels_are_compiled(driver, output_dir):
    # A cold numba cache: the kernels compile in the background (here a stand-in that takes 1.5 s) while the
    # window says so; no step, no drawing kernel runs until they are ready, then the scene starts.
    panel = driver.panel
    dpg = panel.dpg
    steps = panel.model.sim.steps
    panel.start_warm_up(warm_up=lambda: time.sleep(1.5))
    driver.frames(3)
    assert dpg.does_item_exist("window:starting") and "compiling the physics kernels" in dpg.get_value(
        "text:starting")
    assert panel.model.sim.steps == steps
    panel.screenshot(output_dir / "panel-first-start.png")
    deadline = time.time() + 30
    while dpg.does_item_exist("window:starting") and time.time() < deadline:
        driver.frames(1)
    assert not dpg.does_item_exist("window:starting") and panel.warm_up_seconds >= 1.5
    driver.frames(3)
    assert panel.model.sim.steps > steps


def test_the_kernel_cache_check_and_the_warm_up_itself():
    from lab.warmup import WarmUp, kernels_cached, warm_up
    assert kernels_cached() is True  # this process has run the kernels, so numba's cache holds them
    w = WarmUp(warm_up)
    deadline = time.time() + 300
    while not w.done and time.time() < deadline:
        time.sleep(0.05)
    assert w.done and w.error is None and w.seconds > 0
    failing = WarmUp(lambda: 1 / 0)
    while not failing.done:
        time.sleep(0.01)
    assert "ZeroDivisionError" in failing.error


@contextlib.contextmanager
def bigger_window(driver):
    """The window moved to the screen's corner and made 1260 x 800 (160 px wider, 10 px taller than it starts:
    all of it goes to the canvas, 760 x 610), and back to 1100 x 790 where it was after the block."""
    model = driver.panel.model
    wid = xdo("search", "--name", "particle-lab").split()[0]
    origin = driver.origin
    try:
        xdo("windowmove", wid, 0, 0)  # the whole of a bigger window on the 1280 x 800 screen
        driver.origin = (0, 0)
        xdo("windowsize", wid, 1260, 800)
        driver.frames(6)
        assert (model.view.width, model.view.height) == (760, 610)
        yield
    finally:
        if model.paused:
            driver.panel.toggle_pause()
        xdo("windowsize", wid, 1100, 790)
        xdo("windowmove", wid, *origin)
        driver.origin = origin
        driver.frames(6)
    assert (model.view.width, model.view.height) == (600, 600)


def test_a_resize_while_a_step_runs_in_the_background_keeps_the_picture_where_the_view_puts_it(driver, output_dir):
    """While a step runs in the background (1M particles: a second or more), nothing draws the canvas; a resize
    then gave a blank one until the step ended. The old picture now stands in, each particle where the new view
    shows it. The background step is a step that has not ended (a pending future), so nothing moves."""
    import concurrent.futures
    panel = driver.panel
    model = panel.model
    panel.toggle_pause()
    driver.frames(3)
    pos = model.sim.pos.copy()
    model._stepping = concurrent.futures.Future()  # a step that runs on (model.sim would wait for it)
    def particles_shown(name, size):
        canvas = canvas_pixels(panel.screenshot(output_dir / name), panel)
        assert canvas.shape[:2] == size
        shown = [canvas[int(row), int(col)].max() > 60 for col, row in (model.view.to_pixel(*p) for p in pos)]
        assert len(shown) >= 9
        return np.mean(shown)
    try:
        with bigger_window(driver):
            assert model.stepping
            assert particles_shown("panel-resized-mid-step.png", (610, 760)) > 0.9  # blank, each was background
        # ...and back to 600 x 600, the step still running: the picture as drawn, not the resized one cut again
        assert model.stepping and particles_shown("panel-resized-back-mid-step.png", (600, 600)) > 0.9
    finally:
        model._stepping = None


def test_the_canvas_grows_with_the_window_and_the_wheel_a_drag_and_fit_all_move_the_view(driver, output_dir):
    panel = driver.panel
    model, dpg = panel.model, panel.dpg
    with bigger_window(driver):
        assert tuple(dpg.get_item_rect_size("canvas")) == (760, 610)
        panel.toggle_pause()
        i = 4
        world = model.sim.pos[i].copy()
        sx, sy = driver.world_to_screen(*world)
        xdo("mousemove", sx, sy)
        driver.frames(2)
        scale = model.view.scale
        for _ in range(3):
            xdo("click", 4)  # the wheel, one click up: zoom in about the pointer
            driver.frames(2)
        assert model.view.scale == pytest.approx(scale * ZOOM_STEP ** 3)
        assert driver.world_to_screen(*world) == pytest.approx((sx, sy), abs=2)  # still under the pointer
        # A drag that starts on empty space (the top left of the canvas, above the box) pans the picture.
        cx, cy = (int(v) for v in dpg.get_item_rect_min("canvas"))
        px, py = driver.origin[0] + cx + 20, driver.origin[1] + cy + 20
        xdo("mousemove", px, py)
        driver.frames(2)
        xdo("mousedown", 1)
        driver.frames(2)
        assert model.sim.picked is None
        for k in range(1, 5):
            xdo("mousemove", px + 30 * k, py + 15 * k)
            driver.frames(2)
        xdo("mouseup", 1)
        driver.frames(2)
        assert driver.world_to_screen(*world) == pytest.approx((sx + 120, sy + 60), abs=2)
        # Fit all: a particle far outside the box comes into view with the others.
        pos = model.sim.pos.copy()
        pos[0] = (2.5, 0.5)
        model.sim.pos = pos
        assert not model.view.contains(*model.view.to_pixel(2.5, 0.5))
        driver.click("button:fit")
        assert all(model.view.contains(*model.view.to_pixel(*p)) for p in model.sim.pos)
        canvas = canvas_pixels(panel.screenshot(output_dir / "panel-fit-all.png"), panel)
        assert canvas.shape[:2] == (610, 760)
        col, row = (int(v) for v in model.view.to_pixel(2.5, 0.5))
        assert canvas[row - 1:row + 2, col - 1:col + 2].max() > 120  # the far particle is drawn where it is
        driver.click("button:home")
        assert model.view.world_rect()[1::2] == pytest.approx((-0.04, 1.04))
