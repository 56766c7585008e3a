"""The Dear PyGui control panel: the live lab (seed sections F, G, H and I).

Contract. `Panel(params)` builds a window with the canvas (the box, floor, walls, obstacles and particles,
rasterised into one texture per frame by `lab.raster`) and the controls: an edit box per numeric attribute,
the four checkboxes, the integrator, steps per frame (auto or a number), Restart, Pause/Resume and Step, a
Record toggle (to `recordings/<timestamp>.rrd` or a spawned Rerun viewer), FPS, simulated time, particle
count, steps/s, the energy terms and a live energy plot. Edits go through `lab.controls.Controls`: time step,
gravity, show partition, friction and the spring apply at once; the rest is marked "pending" until Restart; a
bad value keeps the old one and shows the reason next to the field. A blow-up pauses the run and says what to
try. Left-press on a particle picks the nearest one within a few pixels (yellow), dragging pulls it on the
spring (drawn), release lets go.

`Panel.frame()` runs one frame (mouse, simulation steps, drawing, widgets, render); `run(frames, screenshot)`
loops until the window closes or `frames` frames have been shown, then optionally saves the frame buffer.
Item tags are stable (`input:<field>`, `msg:<field>`, `check:<field>`, `button:restart`, ...) for tests.
"""

from __future__ import annotations

import collections
import math
import os
import sys
import time

import numpy as np

from sim import INTEGRATORS, BlowUp, Params, Simulation

from .controls import BOOL_FIELDS, LABELS, NUMERIC_FIELDS, Controls
from .palette import particle_colors
from .raster import View, blank, draw_discs, draw_grid, draw_line, draw_rect_outline

CANVAS_PX = 600
WARMUP_FRAMES = 20  # frames before the steady frame rate is measured (start-up, first compiles)
PICK_PIXELS = 6           # "within a few pixels" of the particle's edge
FRAME_BUDGET_S = 0.0025   # auto steps per frame: at most this much stepping per frame (keeps 60 fps)...
REAL_TIME_FRAME_S = 1 / 60  # ...and no more simulated time than real time at 60 fps
AMBER = (240, 180, 40)
RED = (255, 90, 90)
GREY = (170, 170, 170)


def display_available():
    """(True, "") if a window can open here, else (False, why)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False, "DISPLAY is not set"
    return True, ""


class Panel:
    def __init__(self, params: Params | None = None, steps_per_frame: int | None = None, vsync: bool = True):
        self.sim = Simulation(params if params is not None else Params())
        self.controls = Controls(self.sim)
        self.view = View(CANVAS_PX)
        self.steps_per_frame = steps_per_frame  # None: automatic
        self.vsync = vsync
        self.paused = False
        self._step_once = False
        self.recorder = None
        self.record_to = "file"
        self.frames_shown = 0
        self._frame_times = collections.deque(maxlen=60)
        self._step_cost = 1e-6 * max(self.sim.n, 1) / 5.0  # seconds per step, refined as it runs
        self._steps_per_s = 0.0
        self._mouse_was_down = False
        self._energy = collections.deque(maxlen=600)
        self._background = None
        self._built = False
        self._steady_start = None

    # ----------------------------------------------------------------------------------------------- layout
    def build(self):
        import dearpygui.dearpygui as dpg
        self.dpg = dpg
        dpg.create_context()
        # Callbacks run on this thread, between frames (Dear PyGui would otherwise run them on a thread of its
        # own, racing the simulation step).
        dpg.configure_app(manual_callback_management=True)
        self._canvas = blank(CANVAS_PX)
        with dpg.texture_registry():
            # A raw texture reads our float32 buffer in place: drawing into self._canvas is all a frame needs, no
            # copy through set_value (which cost ~4.5 ms a frame at 600 x 600).
            dpg.add_raw_texture(CANVAS_PX, CANVAS_PX, self._canvas.reshape(-1), format=dpg.mvFormat_Float_rgb,
                                tag="canvas_texture")
        with dpg.theme(tag="theme:pending"):
            with dpg.theme_component(dpg.mvAll):
                dpg.add_theme_color(dpg.mvThemeCol_Text, AMBER)
        with dpg.theme(tag="theme:error"):
            with dpg.theme_component(dpg.mvAll):
                dpg.add_theme_color(dpg.mvThemeCol_Text, RED)
        with dpg.window(tag="main", label="particle-lab"):
            with dpg.group(horizontal=True):
                with dpg.group():
                    dpg.add_image("canvas_texture", tag="canvas")
                    self._build_plot()
                with dpg.child_window(tag="controls", width=-1, height=-1, border=False):
                    self._build_controls()
        dpg.create_viewport(title="particle-lab", width=CANVAS_PX + 500, height=CANVAS_PX + 190, vsync=self.vsync)
        dpg.setup_dearpygui()
        dpg.show_viewport()
        dpg.set_primary_window("main", True)
        self._built = True
        self._render_background()

    def _build_controls(self):
        dpg = self.dpg
        dpg.add_text("Attributes (press Enter to apply)", color=GREY)
        for field in NUMERIC_FIELDS:
            with dpg.group(horizontal=True):
                dpg.add_text(f"{LABELS[field]:<22}")
                dpg.add_input_text(tag=f"input:{field}", default_value=self.controls.text_of(field), width=110,
                                   on_enter=True, callback=self._on_text, user_data=field)
                dpg.add_text("", tag=f"msg:{field}", wrap=300)
            with dpg.item_handler_registry(tag=f"handlers:{field}"):
                dpg.add_item_deactivated_after_edit_handler(callback=self._on_deactivated, user_data=field)
            dpg.bind_item_handler_registry(f"input:{field}", f"handlers:{field}")
        for field in BOOL_FIELDS:
            with dpg.group(horizontal=True):
                dpg.add_checkbox(label=LABELS[field], tag=f"check:{field}", default_value=getattr(self.sim.params, field),
                                 callback=self._on_check, user_data=field)
                dpg.add_text("", tag=f"msg:{field}")
        with dpg.group(horizontal=True):
            dpg.add_text(f"{'integrator':<22}")
            dpg.add_combo(list(INTEGRATORS), tag="input:integrator", default_value=self.sim.params.integrator,
                          width=160, callback=self._on_combo, user_data="integrator")
            dpg.add_text("", tag="msg:integrator")
        with dpg.group(horizontal=True):
            dpg.add_text(f"{'steps per frame':<22}")
            dpg.add_input_text(tag="input:steps_per_frame", width=110, on_enter=True, callback=self._on_steps,
                               default_value="auto" if self.steps_per_frame is None else str(self.steps_per_frame))
            dpg.add_text("", tag="msg:steps_per_frame")
        dpg.add_spacer(height=4)
        with dpg.group(horizontal=True):
            dpg.add_button(label="Restart", tag="button:restart", width=90, callback=lambda: self.restart())
            dpg.add_button(label="Pause", tag="button:pause", width=90, callback=lambda: self.toggle_pause())
            dpg.add_button(label="Step", tag="button:step", width=90, callback=lambda: self.request_step())
        with dpg.group(horizontal=True):
            dpg.add_checkbox(label="Record", tag="check:record", callback=lambda s, a: self.set_recording(a))
            dpg.add_radio_button(["to file", "to viewer"], tag="radio:record_to", horizontal=True,
                                 callback=lambda s, a: setattr(self, "record_to", "file" if a == "to file" else "viewer"))
        dpg.add_text("", tag="text:record", wrap=480)
        dpg.add_separator()
        dpg.add_text("", tag="text:stats")
        dpg.add_text("", tag="text:status", wrap=480)

    def _build_plot(self):
        dpg = self.dpg
        with dpg.plot(tag="plot:energy", height=140, width=CANVAS_PX, no_menus=True):
            dpg.add_plot_legend()
            dpg.add_plot_axis(dpg.mvXAxis, label="t (s)", tag="axis:x")
            with dpg.plot_axis(dpg.mvYAxis, label="energy", tag="axis:y"):
                dpg.add_line_series([], [], label="total + ledger", tag="series:conserved")
                dpg.add_line_series([], [], label="kinetic", tag="series:kinetic")
                dpg.add_line_series([], [], label="potential + gravity", tag="series:potential")

    # ----------------------------------------------------------------------------------------------- callbacks
    def _on_text(self, sender, app_data, field):
        self.apply_edit(field, app_data)

    def _on_deactivated(self, sender, app_data, field):
        text = self.dpg.get_value(f"input:{field}")
        if text != self.controls.text_of(field):  # Enter already applied it (or put the old value back)
            self.apply_edit(field, text)

    def _on_check(self, sender, value, field):
        self.apply_edit(field, bool(value))

    def _on_combo(self, sender, value, field):
        self.apply_edit(field, value)

    def _on_steps(self, sender, text):
        raw = str(text).strip().lower()
        msg = ""
        if raw in ("", "auto"):
            self.steps_per_frame = None
        else:
            try:
                value = int(raw)
                if not 1 <= value <= 100_000:
                    raise ValueError
                self.steps_per_frame = value
            except ValueError:
                msg = f"steps per frame = {text!r}: must be 'auto' or an integer in [1, 100000]"
                self.dpg.set_value("input:steps_per_frame",
                                   "auto" if self.steps_per_frame is None else str(self.steps_per_frame))
        self._show_message("steps_per_frame", msg, error=bool(msg))

    def apply_edit(self, field, value):
        """Apply one edit as the panel does: valid values take effect (live) or wait (pending)."""
        ok, msg = self.controls.edit(field, value)
        dpg = self.dpg
        if field in BOOL_FIELDS:
            dpg.set_value(f"check:{field}", getattr(self.controls.desired, field))
        elif field == "integrator":
            dpg.set_value("input:integrator", self.controls.desired.integrator)
        else:
            dpg.set_value(f"input:{field}", self.controls.text_of(field))
        self._show_message(field, msg, error=not ok)
        if ok and field in ("gravity_on", "boundary_on", "obstacles_on"):
            self._render_background()
        return ok, msg

    def _show_message(self, field, msg, error):
        dpg = self.dpg
        dpg.set_value(f"msg:{field}", msg)
        dpg.bind_item_theme(f"msg:{field}", "theme:error" if error else "theme:pending")

    def restart(self):
        recording = self.recorder is not None
        if recording:
            self.set_recording(False)
        self.controls.restart()
        self.paused = False
        self._energy.clear()
        for field in NUMERIC_FIELDS + BOOL_FIELDS + ("integrator",):
            self._show_message(field, "", error=False)  # pending marks are done; old errors are stale
        self.dpg.set_value("text:status", "")
        self.dpg.configure_item("button:pause", label="Pause")
        self._render_background()
        if recording:
            self.set_recording(True)

    def toggle_pause(self):
        self.paused = not self.paused
        self.dpg.configure_item("button:pause", label="Resume" if self.paused else "Pause")

    def request_step(self):
        self._step_once = True

    def set_recording(self, on: bool):
        from .recorder import Recorder, default_recording_path
        if on and self.recorder is None:
            try:
                if self.record_to == "file":
                    self.recorder = Recorder(self.sim, path=default_recording_path())
                    where = f"recording to {self.recorder.path}"
                else:
                    self.recorder = Recorder(self.sim, spawn=True)
                    where = "streaming to a Rerun viewer"
                self.recorder.log_frame(self.sim, force=True)
            except Exception as exc:  # a viewer that cannot start must not take the panel down
                self.recorder = None
                where = f"cannot record: {exc}"
                self.dpg.set_value("check:record", False)
            self.dpg.set_value("text:record", where)
        elif not on and self.recorder is not None:
            self.recorder.close()
            self.dpg.set_value("text:record", f"saved {self.recorder.path}" if self.recorder.path else "stopped")
            self.recorder = None

    # ----------------------------------------------------------------------------------------------- mouse
    def canvas_mouse(self):
        """The mouse in world coordinates and whether it is over the canvas."""
        dpg = self.dpg
        mx, my = dpg.get_mouse_pos(local=False)
        x0, y0 = dpg.get_item_rect_min("canvas")
        col, row = mx - x0, my - y0
        inside = 0 <= col < CANVAS_PX and 0 <= row < CANVAS_PX
        return self.view.to_world(col, row), inside

    def _handle_mouse(self):
        dpg = self.dpg
        down = dpg.is_mouse_button_down(dpg.mvMouseButton_Left)
        (x, y), inside = self.canvas_mouse()
        if down and not self._mouse_was_down and inside:
            radius = (PICK_PIXELS + self._radius_px()) / self.view.scale
            self.sim.pick(x, y, radius=radius)
        elif down and self.sim.picked is not None:
            self.sim.drag_to(x, y)
        elif not down and self.sim.picked is not None:
            self.sim.release()
        self._mouse_was_down = down

    # ----------------------------------------------------------------------------------------------- drawing
    def _radius_px(self):
        return 0.4 * self.sim.params.spacing * self.view.scale

    def _render_background(self):
        """The static scene (box, boundary, obstacles), drawn once per change instead of every frame."""
        img = blank(CANVAS_PX)
        v = self.view
        draw_rect_outline(img, v, 0.0, 0.0, 1.0, 1.0, (0.35, 0.35, 0.4))
        c0, r = v.to_pixel(-0.04, 0.0)
        c1, _ = v.to_pixel(1.04, 0.0)
        draw_line(img, c0, r, c1, r, 0.8, 0.8, 0.8, 1.0)  # the floor
        if self.sim.params.boundary_on:
            for (xa, ya, xb, yb) in ((0, 0, 0, 1), (1, 0, 1, 1), (0, 1, 1, 1)):
                pa, pb = v.to_pixel(xa, ya), v.to_pixel(xb, yb)
                draw_line(img, pa[0], pa[1], pb[0], pb[1], 0.8, 0.8, 0.8, 1.0)
        from sim import Rect
        for shape in self.sim.obstacles:
            if isinstance(shape, Rect):
                draw_rect_outline(img, v, shape.xmin, shape.ymin, shape.xmax, shape.ymax, (0.75, 0.75, 0.8),
                                  fill=(0.22, 0.22, 0.26))
        self._background = img

    def draw(self):
        img = self._canvas
        np.copyto(img, self._background)
        sim = self.sim
        v = self.view
        p = sim.params
        cells = None
        if p.show_partition:
            cells = sim.cell_of()
            ix0, iy0, ncx, ncy, h = sim.grid
            x_start, y_start = v.to_pixel(ix0 * h, iy0 * h)
            draw_grid(img, x_start, y_start, h * v.scale, ncx, ncy, 0.5, 0.5, 0.6, 0.25)
        colors = particle_colors(sim, p.show_partition, speed_scale=max(1.0, math.sqrt(2 * p.gravity)), cells=cells)
        draw_discs(img, sim.pos, colors, self._radius_px(), v.lo, v.hi, v.scale)
        if sim.picked is not None:
            a = v.to_pixel(*sim.pos[sim.picked])
            b = v.to_pixel(*sim.target)
            draw_line(img, a[0], a[1], b[0], b[1], 1.0, 0.9, 0.0, 1.0)
            draw_discs(img, sim.pos[sim.picked:sim.picked + 1], colors[sim.picked:sim.picked + 1],
                       max(self._radius_px(), 3.0), v.lo, v.hi, v.scale)

    # ----------------------------------------------------------------------------------------------- frame loop
    def steps_this_frame(self) -> int:
        if self.steps_per_frame is not None:
            return self.steps_per_frame
        by_budget = FRAME_BUDGET_S / max(self._step_cost, 1e-9)
        by_real_time = REAL_TIME_FRAME_S / self.sim.params.dt
        return max(1, int(min(by_budget, by_real_time)))

    def _advance(self):
        if self.paused and not self._step_once:
            return
        steps = 1 if (self.paused and self._step_once) else self.steps_this_frame()
        self._step_once = False
        t0 = time.perf_counter()
        try:
            self.sim.step(steps)
        except BlowUp as exc:
            self.paused = True
            self.dpg.configure_item("button:pause", label="Resume")
            self.dpg.set_value("text:status", f"Paused: {exc}. Press Restart after changing them.")
            self.dpg.bind_item_theme("text:status", "theme:error")
            return
        elapsed = time.perf_counter() - t0
        self._step_cost = 0.8 * self._step_cost + 0.2 * elapsed / steps
        self._steps_per_s = steps / max(elapsed, 1e-9)
        if self.recorder is not None:
            self.recorder.log_frame(self.sim, fps=self.fps, particle_steps_per_s=self._steps_per_s * self.sim.n)

    @property
    def fps(self) -> float:
        if len(self._frame_times) < 2:
            return 0.0
        return (len(self._frame_times) - 1) / max(self._frame_times[-1] - self._frame_times[0], 1e-9)

    def _update_widgets(self):
        sim = self.sim
        dpg = self.dpg
        # Text and plot are read by a person, not a camera: refreshing them every 4th frame (15 Hz at 60 fps) is
        # plenty and saves the energy pass over all pairs and the widget updates in the other frames.
        if self.frames_shown % 4 != 0 and self.frames_shown > 1:
            return
        e = sim.energy()
        self._energy.append((sim.time, e.total_plus_ledger, e.kinetic, e.potential + e.gravity))
        dpg.set_value("text:stats", "\n".join([
            f"FPS {self.fps:6.1f}    t = {sim.time:8.3f} s    frame {sim.frame}",
            f"particles {sim.n:,d}    steps/frame {self.steps_this_frame() if not self.paused else 0}",
            f"steps/s {self._steps_per_s:,.0f}    particle-steps/s {self._steps_per_s * sim.n:,.3g}",
            f"kinetic {e.kinetic:.4g}   potential {e.potential:.4g}   gravity {e.gravity:.4g}",
            f"spring {e.spring:.4g}   total {e.total:.5g}   + ledger {e.total_plus_ledger:.5g}",
            f"clamp hits {sim.clamp_hits:,d}   collisions {sim.collisions:,d}",
            f"picked {sim.picked if sim.picked is not None else '-'}" + ("   PAUSED" if self.paused else ""),
        ]))
        if self._energy:
            data = np.array(self._energy)
            for k, tag in ((1, "series:conserved"), (2, "series:kinetic"), (3, "series:potential")):
                dpg.set_value(tag, [data[:, 0].tolist(), data[:, k].tolist()])
            dpg.fit_axis_data("axis:x")
            dpg.fit_axis_data("axis:y")

    def frame(self):
        if not self._built:
            self.build()
        self._handle_mouse()
        self._advance()
        self.draw()
        self._update_widgets()
        self.dpg.render_dearpygui_frame()
        self.dpg.run_callbacks(self.dpg.get_callback_queue())
        self.frames_shown += 1
        self._frame_times.append(time.perf_counter())

    def running(self) -> bool:
        return self._built and self.dpg.is_dearpygui_running()

    def screenshot(self, path):
        """Save the window (Dear PyGui's frame buffer) to a PNG; renders frames until it is written."""
        import pathlib
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.unlink(missing_ok=True)
        self.dpg.output_frame_buffer(file=str(path))
        for _ in range(20):
            self.frame()
            if path.exists() and path.stat().st_size > 0:
                break
        return path

    def close(self):
        if self.recorder is not None:
            self.set_recording(False)
        if self._built:
            self.dpg.destroy_context()
            self._built = False

    def run(self, frames: int | None = None, screenshot=None) -> int:
        self.build()
        try:
            while self.running() and (frames is None or self.frames_shown < frames):
                self.frame()
                if self.frames_shown == WARMUP_FRAMES:
                    self._steady_start = (time.perf_counter(), self.frames_shown)
            if screenshot:
                self.screenshot(screenshot)
        finally:
            self.close()
        return 0


def run_panel(frames=None, screenshot=None, params: Params | None = None, steps_per_frame=None,
              report=False) -> int:
    panel = Panel(params, steps_per_frame=steps_per_frame, vsync=frames is None)
    code = panel.run(frames=frames, screenshot=screenshot)
    if report and panel._steady_start is not None:
        t0, f0 = panel._steady_start
        wall = panel._frame_times[-1] - t0
        shown = panel.frames_shown - f0
        print(f"{shown} frames after {f0} of warm-up in {wall:.2f} s: {shown / wall:.1f} frames/s with "
              f"{panel.sim.n:,d} particles, {panel.sim.steps} steps in all")
    return code
