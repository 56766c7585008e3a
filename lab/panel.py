"""The Dear PyGui control panel: a window over `lab.panel_model.PanelModel` (seed sections F, G, H and I).

Contract. `Panel(params, steps_per_frame, vsync, scene)` builds a window with the canvas (drawn by
`lab.renderer.SceneRenderer` into a float32 buffer that a raw texture shows in place) and, under it, a live energy
plot and the speed histogram with the 2D Maxwell-Boltzmann curve at the measured temperature; on the right the
controls: an edit box per numeric attribute, the four checkboxes, the integrator, the precision, the scene (seed
demo, solid, liquid, gas), steps per frame (auto or a number), Restart, Pause/Resume, Step and Reverse, the rewind
slider (the last seconds of states: scrubbing pauses and shows one, Resume goes on from it), Save and Load (a snapshot
file, or a recording at a frame, named in the box beside them), the heat bath (on/off, Heat,
Cool, its temperature and time constant), a Record toggle (to a file or a spawned Rerun viewer), the statistics
(temperature, pressures and psi6 among them) and the pair-potential diagram (`lab.instrument_plots`: U(r) with r0,
the cutoff, the force limit's bands and the temperature line, redrawn as lambda, r0 and the force limit are
edited). What the controls do, and every text the window shows, is the model's (`panel.model`): the callbacks here
call a model method and copy the model's values and messages back into the widgets; the mouse is handed to the
model in canvas pixels.

`Panel.frame()` runs one frame (mouse, simulation steps, drawing, widgets, render; where one step takes longer
than a frame may, the steps run in the background and the canvas keeps its last picture until one ends, moved
to where a resized canvas's view shows it: lab.raster.carry_over); `run(frames, screenshot)`
loops until the window closes or `frames` frames have been shown, then optionally saves the frame buffer. On a
first start (numba's cache empty) `run` compiles the kernels in the background (`start_warm_up`, lab.warmup):
the window opens at once with a progress window (`window:starting`) and the scene runs when they are ready;
`warm_up_seconds` and `first_frame_seconds` (since the process started) say how long that took.
Every field's message is in one box of fixed height under the fields (`messages`: a long one wraps there and
moves nothing), with a mark beside the field (`mark:<field>`: `*` pending, `!` error); each field has a tooltip
from Params' metadata (lab.controls.tooltip); keys (`press_key`: Space, `.`, `r`, Ctrl+S, `f`, `h`) act unless a text box
has the keyboard; the energy and speed plots fit their axes to the data with a margin.
The canvas grows and shrinks with the window (`follow_window`: what is left beside CONTROLS_PX and above
BELOW_CANVAS_PX); the wheel over it zooms about the pointer, a drag that starts on empty space pans, "Fit all"
(key f) shows every particle and "Box" (key h) the box again (PanelModel's view).
Item tags are stable for tests: `input:<field>`, `msg:<field>`, `mark:<field>`, `check:<field>`, `input:integrator`,
`input:precision`, `input:steps_per_frame`, `input:speed`, `input:scene`, `msg:scene`, `button:restart`,
`button:defaults`,
`button:pause`, `button:step`, `button:fit`, `button:home`,
`button:heat`, `button:cool`, `button:reverse`, `slider:rewind`, `button:save`, `button:load`,
`input:snapshot`, `input:snapshot_frame`, `text:snapshot`, `check:record`, `radio:record_to`, `text:record`, `text:stats`, `text:status`,
`canvas`, `plot:energy`, `plot:speeds` (series `series:speed_density`, `series:rayleigh`), `plot:potential`
(series `series:pair_potential`, `series:r0`, `series:cutoff`, `series:clamp`, `series:temperature_level`).
"""

from __future__ import annotations

import pathlib
import time

from sim import INTEGRATORS, PRECISIONS, Params

from .controls import BOOL_FIELDS, CHOICE_FIELDS, HEAT_BATH_FIELDS, LABELS, NUMERIC_FIELDS, tooltip
from .panel_model import CANVAS_PX, EDIT_FIELDS, PanelModel
from .raster import blank, carry_over
from .renderer import SceneRenderer
from .scene_choice import SCENE_CHOICES, SEED_DEMO

AMBER = (240, 180, 40)
RED = (255, 90, 90)
GREY = (170, 170, 170)
RECORD_TO_LABELS = {"file": "to file", "viewer": "to viewer"}
SERIES_LABELS = {"conserved": "total+ledger", "kinetic": "kinetic", "potential": "U+gravity"}  # (fits the width)
# Checkboxes two to a row, the live one first (a restart-only one's "pending" mark then has the end of the row).
CHECKBOX_ROWS = (("gravity_on", "boundary_on"), ("show_partition", "obstacles_on"))
PLOT_HEIGHT = 168
MESSAGE_FIELDS = EDIT_FIELDS + ("steps_per_frame", "speed", "scene")
MESSAGE_LABELS = {**LABELS, "steps_per_frame": "steps per frame", "speed": "speed", "scene": "scene"}
SPEED_TIP = ("Simulated seconds per real second that auto steps per frame aims at, or 'max': as many steps as "
             "keep the panel above 30 fps. The read-out shows what was achieved.\nApplies at once.")
STEPS_TIP = ("'auto' (set by the speed) or a fixed number of steps per shown frame, up to 100,000; a frame that "
             "takes more than 0.05 s is stepped in slices over several shown frames.\nApplies at once.")
MESSAGE_BOX_HEIGHT = 58   # three wrapped lines (more scroll inside the box)
MESSAGE_WRAP = 470        # px: the control column's width
BUTTON_TIPS = {"button:restart": "Start the scene again with the pending edits (key r).",
               "button:pause": "Pause or resume the run (key Space).",
               "button:step": "One time step while paused (key . pauses and steps).",
               "button:reverse": "Negate every velocity: velocity Verlet retraces its steps.",
               "button:defaults": "Start the scene again with every field at its default.",
               "button:fit": "Zoom and pan so that every particle is in view, those outside the box too (key f).\n"
                             "The wheel over the picture zooms about the pointer; a drag that starts on empty "
                             "space pans.",
               "button:home": "Show the box as at the start (key h). The wheel over the picture zooms about the "
                              "pointer; a drag that starts on empty space pans."}
CONTROLS_PX = 500         # the control column's share of the window's width...
BELOW_CANVAS_PX = 190     # ...and the plots' share of its height: the canvas has the rest
MIN_CANVAS_PX = 200
COMPACT_SPACING_PX = 2     # between the control column's rows...
COMPACT_PADDING_PX = 2     # ...and inside its fields, vertically (theme:compact)
BACKGROUND_FRAME_S = 1 / 12  # a frame's length while a step outlasts frames (model.stepping): 12 fps


class Panel:
    def __init__(self, params: Params | None = None, steps_per_frame: int | None = None, vsync: bool = True,
                 scene: str = SEED_DEMO):
        self.model = PanelModel(params, steps_per_frame=steps_per_frame, canvas_px=CANVAS_PX, scene=scene)
        self.renderer = SceneRenderer(self.model.view)
        self.vsync = vsync
        self.dpg = None
        self._canvas = None
        self._mouse_was_down = False
        self._retired = None  # (texture, buffer) replaced by a resize, deleted after the next frame
        self._drawn = None    # (buffer, View.state()) of the picture last drawn: what a resize carries over
        self._shown_run_state = None  # (paused, status) as last copied into the widgets
        self._shown_potential_range = None  # the potential plot's y range as last set
        self._warm_up = None  # lab.warmup.WarmUp while the kernels compile on a first start
        self.warm_up_seconds = None   # how long that took (None: the kernels were in the cache)
        self.first_frame_seconds = None  # from the process's start (else run()'s) to the first frame drawn
        self._run_started = None
        self._text_inputs = [f"input:{field}" for field in NUMERIC_FIELDS] + [
            "input:steps_per_frame", "input:speed", "input:snapshot", "input:snapshot_frame"]

    # ----------------------------------------------------------------------------------------------- layout
    def build(self):
        import dearpygui.dearpygui as dpg
        self.dpg = dpg
        self._shown_run_state = None
        self._shown_potential_range = None
        dpg.create_context()
        # Callbacks run on this thread, between frames (Dear PyGui would otherwise run them on a thread of its
        # own, racing the simulation step).
        dpg.configure_app(manual_callback_management=True)
        dpg.add_texture_registry(tag="textures")
        self._new_canvas_texture()
        with dpg.theme(tag="theme:pending"):
            with dpg.theme_component(dpg.mvAll):
                dpg.add_theme_color(dpg.mvThemeCol_Text, AMBER)
        with dpg.theme(tag="theme:fit_margin"):  # auto-fit leaves a margin: a flat line is never on the frame
            with dpg.theme_component(dpg.mvPlot):
                dpg.add_theme_style(dpg.mvPlotStyleVar_FitPadding, 0.08, 0.15, category=dpg.mvThemeCat_Plots)
        with dpg.theme(tag="theme:error"):
            with dpg.theme_component(dpg.mvAll):
                dpg.add_theme_color(dpg.mvThemeCol_Text, RED)
        # The control column's rows closer together (2 px between rows, 2 px inside a field, against ImGui's 4
        # and 3): at the window's first size, 1100 x 790, the pair-potential diagram below them showed 53 px
        # of its 150 (the rest ran past the window); this leaves it all of them, level with the plots under the
        # canvas.
        with dpg.theme(tag="theme:compact"):
            with dpg.theme_component(dpg.mvAll):
                dpg.add_theme_style(dpg.mvStyleVar_ItemSpacing, 8, COMPACT_SPACING_PX)
                dpg.add_theme_style(dpg.mvStyleVar_FramePadding, 4, COMPACT_PADDING_PX)
        with dpg.window(tag="main", label="particle-lab"):
            with dpg.group(horizontal=True):
                with dpg.group():
                    dpg.add_image(self._texture, tag="canvas")
                    with dpg.group(horizontal=True):
                        self._build_energy_plot()
                        self._build_speed_plot()
                with dpg.child_window(tag="controls", width=-1, height=-1, border=False):
                    self._build_controls()
                dpg.bind_item_theme("controls", "theme:compact")
        with dpg.handler_registry():
            for key, name in ((dpg.mvKey_Spacebar, "space"), (dpg.mvKey_Period, "."), (dpg.mvKey_R, "r"),
                              (dpg.mvKey_S, "s"), (dpg.mvKey_F, "f"), (dpg.mvKey_H, "h")):
                dpg.add_key_press_handler(key, callback=lambda s, a, name: self.press_key(name), user_data=name)
            dpg.add_mouse_wheel_handler(callback=lambda s, clicks: self.wheel(clicks))
        dpg.create_viewport(title="particle-lab", width=CANVAS_PX + CONTROLS_PX, height=CANVAS_PX + BELOW_CANVAS_PX,
                            vsync=self.vsync)
        dpg.setup_dearpygui()
        dpg.show_viewport()
        dpg.set_primary_window("main", True)
        self._show_potential()

    def _build_controls(self):
        dpg, model = self.dpg, self.model
        dpg.add_text("Attributes (press Enter to apply)", color=GREY)
        for field in NUMERIC_FIELDS:
            if field not in HEAT_BATH_FIELDS:
                self._add_numeric_row(field)
        for row in CHECKBOX_ROWS:
            with dpg.group(horizontal=True):
                for field in row:
                    self._add_checkbox(field, width=150)
        with dpg.group(horizontal=True):  # one row for both: the column's height is spoken for
            dpg.add_text(f"{'integrator, precision':<22}")
            for field, choices, width in (("integrator", INTEGRATORS, 130), ("precision", PRECISIONS, 80)):
                dpg.add_combo(list(choices), tag=f"input:{field}", default_value=model.shown_value(field),
                              width=width, callback=self._on_edit, user_data=field)
                self._add_mark(field)
        for field in CHOICE_FIELDS:
            self._add_tooltip(f"input:{field}", field)
        with dpg.group(horizontal=True):
            dpg.add_text(f"{'scene':<22}")
            dpg.add_combo(list(SCENE_CHOICES), tag="input:scene", default_value=model.scene, width=160,
                          callback=lambda s, name: self.choose_scene(name))
            self._add_mark("scene")
        with dpg.group(horizontal=True):
            dpg.add_text(f"{'steps per frame':<22}")
            dpg.add_input_text(tag="input:steps_per_frame", width=110, on_enter=True, callback=self._on_steps,
                               default_value=model.steps_per_frame_text)
            self._add_mark("steps_per_frame")
        with dpg.group(horizontal=True):
            dpg.add_text(f"{'speed (sim s per s)':<22}")
            dpg.add_input_text(tag="input:speed", width=110, on_enter=True, callback=self._on_speed,
                               default_value=model.speed_text)
            self._add_mark("speed")
        with dpg.tooltip("input:speed"):
            dpg.add_text(SPEED_TIP, wrap=360)
        with dpg.tooltip("input:steps_per_frame"):
            dpg.add_text(STEPS_TIP, wrap=360)
        # Every field's message in one box of fixed height: a long message wraps inside it and never moves the
        # controls below (the mark beside the field says which one it is about).
        with dpg.child_window(tag="messages", height=MESSAGE_BOX_HEIGHT, width=-1, border=False):
            for field in MESSAGE_FIELDS:
                dpg.add_text("", tag=f"msg:{field}", wrap=MESSAGE_WRAP, show=False)
        with dpg.group(horizontal=True):
            # One row for the run and the view (the column has no height to spare: the diagram takes the rest).
            dpg.add_button(label="Restart", tag="button:restart", width=60, callback=lambda: self.restart())
            dpg.add_button(label="Pause", tag="button:pause", width=56, callback=lambda: self.toggle_pause())
            dpg.add_button(label="Step", tag="button:step", width=44, callback=lambda: self.model.request_step())
            dpg.add_button(label="Reverse", tag="button:reverse", width=60, callback=lambda: self.reverse())
            dpg.add_button(label="Defaults", tag="button:defaults", width=66, callback=lambda: self.defaults())
            dpg.add_spacer(width=6)
            dpg.add_button(label="Fit all", tag="button:fit", width=60, callback=lambda: self.fit_particles())
            dpg.add_button(label="Box", tag="button:home", width=36, callback=lambda: self.home_view())
        for tag, tip in BUTTON_TIPS.items():
            with dpg.tooltip(tag):
                dpg.add_text(tip)
        with dpg.group(horizontal=True):
            dpg.add_text(f"{'rewind':<22}")
            dpg.add_slider_int(tag="slider:rewind", width=240, min_value=0, max_value=0, default_value=0,
                               format="state %d", callback=lambda s, index: self.scrub(index))
        with dpg.group(horizontal=True):
            dpg.add_button(label="Save", tag="button:save", width=60, callback=lambda: self.save())
            dpg.add_button(label="Load", tag="button:load", width=60, callback=lambda: self.load())
            dpg.add_input_text(tag="input:snapshot", width=220, hint="file.npz, or .rrd + frame:")
            dpg.add_input_int(tag="input:snapshot_frame", width=90, default_value=0, step=0)
        dpg.add_text("", tag="text:snapshot", wrap=480, show=False)
        with dpg.group(horizontal=True):
            self._add_checkbox("thermostat_on", width=110)
            dpg.add_button(label="Heat", tag="button:heat", width=70, callback=lambda: self.heat())
            dpg.add_button(label="Cool", tag="button:cool", width=70, callback=lambda: self.cool())
        for field in HEAT_BATH_FIELDS:
            self._add_numeric_row(field)
        with dpg.group(horizontal=True):
            dpg.add_checkbox(label="Record", tag="check:record", callback=lambda s, on: self.set_recording(on))
            dpg.add_radio_button(list(RECORD_TO_LABELS.values()), tag="radio:record_to", horizontal=True,
                                 callback=self._on_record_to)
        dpg.add_text("", tag="text:record", wrap=480, show=False)
        dpg.add_separator()
        dpg.add_text("", tag="text:stats")
        dpg.add_text("", tag="text:status", wrap=480, show=False)
        self._build_potential_plot()

    def _add_numeric_row(self, field):
        dpg, model = self.dpg, self.model
        with dpg.group(horizontal=True):
            dpg.add_text(f"{LABELS[field]:<22}")
            dpg.add_input_text(tag=f"input:{field}", default_value=model.shown_value(field), width=110,
                               on_enter=True, callback=self._on_edit, user_data=field)
            self._add_mark(field)
        self._add_tooltip(f"input:{field}", field)
        with dpg.item_handler_registry(tag=f"handlers:{field}"):
            dpg.add_item_deactivated_after_edit_handler(callback=self._on_deactivated, user_data=field)
        dpg.bind_item_handler_registry(f"input:{field}", f"handlers:{field}")

    def _add_checkbox(self, field, width):
        dpg = self.dpg
        with dpg.group(horizontal=True, width=width):
            dpg.add_checkbox(label=LABELS[field], tag=f"check:{field}", default_value=self.model.shown_value(field),
                             callback=self._on_edit, user_data=field)
            self._add_mark(field)
        self._add_tooltip(f"check:{field}", field)

    def _add_mark(self, field):
        """Beside a field: "*" (amber) while its message is a note such as pending, "!" (red) for an error."""
        self.dpg.add_text("", tag=f"mark:{field}")

    def _add_tooltip(self, tag, field):
        with self.dpg.tooltip(tag):
            self.dpg.add_text(tooltip(field), wrap=360)

    def _build_energy_plot(self):
        dpg = self.dpg
        with dpg.plot(tag="plot:energy", height=PLOT_HEIGHT, width=self.model.view.width // 2 - 4, no_menus=True):
            # Outside, above the axes: inside, the legend hid the conserved line where it runs along the top.
            dpg.add_plot_legend(outside=True, location=dpg.mvPlot_Location_North, horizontal=True)
            # auto_fit: the axes follow the data every frame; the data change only at read-outs, so no jitter.
            dpg.add_plot_axis(dpg.mvXAxis, label="t (s)", tag="axis:x", auto_fit=True)
            with dpg.plot_axis(dpg.mvYAxis, label="energy", tag="axis:y", auto_fit=True):
                for name, label in SERIES_LABELS.items():
                    dpg.add_line_series([], [], label=label, tag=f"series:{name}")
        dpg.bind_item_theme("plot:energy", "theme:fit_margin")

    def _build_speed_plot(self):
        dpg = self.dpg
        with dpg.plot(tag="plot:speeds", height=PLOT_HEIGHT, width=self.model.view.width // 2 - 4, no_menus=True):
            dpg.add_plot_legend(location=dpg.mvPlot_Location_NorthEast)  # the tail of the histogram is low
            dpg.add_plot_axis(dpg.mvXAxis, label="speed |v - v_cm|", tag="axis:speed_x", auto_fit=True)
            with dpg.plot_axis(dpg.mvYAxis, label="density", tag="axis:speed_y", auto_fit=True):
                dpg.add_bar_series([], [], label="measured", tag="series:speed_density")
                dpg.add_line_series([], [], label="Maxwell-Boltzmann at T", tag="series:rayleigh")
        dpg.bind_item_theme("plot:speeds", "theme:fit_margin")

    def _build_potential_plot(self):
        dpg = self.dpg
        with dpg.plot(tag="plot:potential", height=-1, width=-1, no_menus=True):
            dpg.add_plot_legend(location=dpg.mvPlot_Location_NorthEast)  # above the flat tail of U, past r0
            dpg.add_plot_axis(dpg.mvXAxis, label="r", tag="axis:potential_x")
            with dpg.plot_axis(dpg.mvYAxis, label="U(r)", tag="axis:potential_y"):
                dpg.add_shade_series([], [], y2=[], label="force limit", tag="series:clamp")
                dpg.add_line_series([], [], label="U", tag="series:pair_potential")
                dpg.add_inf_line_series([], label="r0", tag="series:r0")
                dpg.add_inf_line_series([], label="cutoff 2 r0", tag="series:cutoff")
                dpg.add_inf_line_series([], horizontal=True, label="U_min + T", tag="series:temperature_level")

    # ----------------------------------------------------------------------------------------------- actions
    # Each calls the model, then copies back what it changed.
    def apply_edit(self, field, value):
        """Apply one edit as typing it and pressing Enter does; returns the model's (ok, message)."""
        result = self.model.edit(field, value)
        self._show_field(field)
        return result

    def restart(self, params: Params | None = None):
        """Restart button (with the pending edits), or with exactly `params`."""
        self.model.restart(params)
        self._show_all()

    def typing(self) -> bool:
        """Whether a text box has the keyboard (keys then type, they do not act)."""
        dpg = self.dpg
        return any(dpg.is_item_active(tag) for tag in self._text_inputs)

    def press_key(self, name: str):
        """A key press (see PanelModel.key): Space, ".", "r", and "s" with Ctrl held; ignored while typing."""
        dpg = self.dpg
        if self.typing():
            return
        ctrl = any(dpg.is_key_down(k) for k in (dpg.mvKey_LControl, dpg.mvKey_RControl, dpg.mvKey_ModCtrl))
        if ctrl != (name == "s"):  # Ctrl+S saves; the others go without Ctrl
            return
        if ctrl:
            self.save()  # as the Save button: to the path in the snapshot box
            return
        if self.model.key(name) == "restart":
            self._show_all()
        self._show_run_state()

    def wheel(self, clicks):
        """The mouse wheel: zooms about the pointer when it is over the picture (PanelModel.zoom)."""
        col, row = self.canvas_pixel()
        self.model.zoom(col, row, clicks)

    def fit_particles(self):
        self.model.fit_particles()

    def home_view(self):
        self.model.home_view()

    def _new_canvas_texture(self):
        """A canvas buffer and a raw texture of the view's size: the texture reads the buffer in place, so drawing
        into self._canvas is all a frame needs, no copy through set_value (which cost ~4.5 ms a frame at 600 x 600)."""
        dpg, v = self.dpg, self.model.view
        self._texture_count = getattr(self, "_texture_count", 0) + 1
        self._texture = f"canvas_texture:{self._texture_count}"
        self._canvas = blank(v.width, v.height)
        dpg.add_raw_texture(v.width, v.height, self._canvas.reshape(-1), format=dpg.mvFormat_Float_rgb,
                            tag=self._texture, parent="textures")

    def follow_window(self):
        """The canvas takes what the window has beside the controls and above the plots: after a resize, a new
        buffer and texture of that size (the old texture is deleted once the image shows the new one)."""
        dpg, v = self.dpg, self.model.view
        width = max(MIN_CANVAS_PX, dpg.get_viewport_client_width() - CONTROLS_PX)
        height = max(MIN_CANVAS_PX, dpg.get_viewport_client_height() - BELOW_CANVAS_PX)
        if (width, height) == (v.width, v.height):
            return False
        old_texture, old_canvas = self._texture, self._canvas
        self.model.resize_canvas(width, height)
        self._new_canvas_texture()
        if self.model.stepping and self._drawn is not None:  # nothing draws it until the step ends: the picture
            carry_over(self._canvas, v, *self._drawn)  # last drawn stands in (as drawn, whatever zoom or resize
            # came since: a second resize does not lose what the first cut off)
        dpg.configure_item("canvas", texture_tag=self._texture, width=width, height=height)
        for plot in ("plot:energy", "plot:speeds"):
            dpg.configure_item(plot, width=width // 2 - 4)
        self._retired = (old_texture, old_canvas)  # the buffer lives as long as its texture
        return True

    def defaults(self):
        """Defaults button: the scene with its default params."""
        self.model.defaults()
        self._show_all()

    def choose_scene(self, name: str):
        """The scene combo: start `name` (see PanelModel.choose_scene)."""
        self.model.choose_scene(name)
        self._show_all()

    def heat(self):
        self.model.heat()
        self._show_bath()

    def cool(self):
        self.model.cool()
        self._show_bath()

    def toggle_pause(self):
        self.model.toggle_pause()
        self._show_run_state()

    def reverse(self):
        self.model.reverse()
        self._show_run_state()

    def scrub(self, index: int):
        """The rewind slider: show history state `index` (paused until Resume)."""
        self.model.scrub(index)
        self._show_all()

    def save(self):
        """Save button: to the path in the snapshot box (a timestamped file under snapshots/ if empty)."""
        ok, _ = self.model.save(self.dpg.get_value("input:snapshot") or None)
        if ok:
            self.dpg.set_value("input:snapshot", str(self.model.snapshot_path))
        self._show_text("text:snapshot", self.model.snapshot_text)

    def load(self):
        """Load button: the snapshot (or the recording at the frame) named in the snapshot box."""
        self.model.load(self.dpg.get_value("input:snapshot"), self.dpg.get_value("input:snapshot_frame"))
        self._show_all()
        self._show_text("text:snapshot", self.model.snapshot_text)

    def set_recording(self, on: bool):
        self.model.set_recording(on)
        self._show_recording()

    def _on_edit(self, sender, value, field):
        self.apply_edit(field, value)

    def _on_deactivated(self, sender, app_data, field):
        # Leaving an edit box without Enter applies it too, unless Enter already did (or put the old value back).
        text = self.dpg.get_value(f"input:{field}")
        if text != self.model.shown_value(field):
            self.apply_edit(field, text)

    def _on_steps(self, sender, text):
        self.model.set_steps_per_frame(text)
        self.dpg.set_value("input:steps_per_frame", self.model.steps_per_frame_text)
        self._show_message("steps_per_frame")

    def _on_speed(self, sender, text):
        self.model.set_speed(text)
        self.dpg.set_value("input:speed", self.model.speed_text)
        self._show_message("speed")

    def _on_record_to(self, sender, label):
        self.model.record_to = next(where for where, text in RECORD_TO_LABELS.items() if text == label)

    # ----------------------------------------------------------------------------------------------- copying back
    def _show_all(self):
        """After a restart or a new scene: every field, the scene, the recording, the run state, the diagram."""
        for field in EDIT_FIELDS:
            self._show_field(field)
        self.dpg.set_value("input:scene", self.model.scene)
        self._show_message("scene")
        self._show_recording()
        self._show_run_state()
        self._show_potential()

    def _show_bath(self):
        for field in ("thermostat_on",) + HEAT_BATH_FIELDS:
            self._show_field(field)

    def _show_field(self, field):
        if field in BOOL_FIELDS:
            tag = f"check:{field}"
        else:
            tag = f"input:{field}"  # the edit boxes and the combos (integrator, precision)
        self.dpg.set_value(tag, self.model.shown_value(field))
        self._show_message(field)
        if field in ("lambda_", "r0", "force_limit"):
            self._show_potential()

    def _show_message(self, field):
        message = self.model.messages[field]
        dpg = self.dpg
        theme = "theme:error" if message.error else "theme:pending"
        # An error names its field itself; a note says whose it is.
        text = message.text if message.error or not message.text else f"{MESSAGE_LABELS[field]}: {message.text}"
        self._show_text(f"msg:{field}", text)
        dpg.bind_item_theme(f"msg:{field}", theme)
        dpg.set_value(f"mark:{field}", ("!" if message.error else "*") if message.text else "")
        dpg.bind_item_theme(f"mark:{field}", theme)

    def _show_recording(self):
        self.dpg.set_value("check:record", self.model.recording)
        self._show_text("text:record", self.model.record_text)

    def _show_text(self, tag, text):
        """A line that is empty most of the time takes no room while it is (the column is full)."""
        self.dpg.set_value(tag, text)
        self.dpg.configure_item(tag, show=bool(text))

    def _show_run_state(self):
        """Pause label and status line: a blow-up changes them in the middle of a frame, so every frame looks."""
        dpg, model = self.dpg, self.model
        state = (model.paused, model.status)
        if state == self._shown_run_state:
            return
        self._show_rewind()
        self._show_recording()  # a recording that failed in the frame (disk, viewer) is unticked with its line
        dpg.configure_item("button:pause", label="Resume" if model.paused else "Pause")
        self._show_text("text:status", model.status.text)
        dpg.bind_item_theme("text:status", "theme:error" if model.status.error else "theme:pending")
        self._shown_run_state = state

    def _show_rewind(self):
        """The slider's range is the states kept; while running it sits at the newest."""
        dpg, model = self.dpg, self.model
        last = max(len(model.history) - 1, 0)
        dpg.configure_item("slider:rewind", max_value=last)
        dpg.set_value("slider:rewind", last if model.scrub_index is None else model.scrub_index)

    def _show_readouts(self):
        dpg, model = self.dpg, self.model
        dpg.set_value("text:stats", "\n".join(model.stats_lines))
        if model.energy_history:
            for name, (times, values) in model.energy_series().items():
                dpg.set_value(f"series:{name}", [times, values])
        if model.speeds is not None:
            sp = model.speeds
            dpg.set_value("series:speed_density", [sp.centres.tolist(), sp.density.tolist()])
            dpg.configure_item("series:speed_density", weight=0.9 * sp.width)
            dpg.set_value("series:rayleigh", [sp.centres.tolist(), sp.rayleigh.tolist()])
        self._show_potential()
        self._show_rewind()

    def _show_potential(self):
        dpg = self.dpg
        pot = self.model.potential()
        dpg.set_value("series:pair_potential", [pot.r.tolist(), pot.u.tolist()])
        dpg.set_value("series:r0", [[pot.r0]])
        dpg.set_value("series:cutoff", [[pot.cutoff]])
        dpg.set_value("series:temperature_level", [[pot.temperature_level]])
        lo, hi = pot.y_range
        # One shade series for all bands: zero height between them (x must increase).
        xs, top = [], []
        for a, b in pot.clamp_bands:
            xs += [a, a, b, b]
            top += [lo, hi, hi, lo]
        dpg.set_value("series:clamp", [xs, [lo] * len(xs), top])
        if self._shown_potential_range != (pot.r[0], pot.r[-1], lo, hi):
            dpg.set_axis_limits("axis:potential_x", float(pot.r[0]), float(pot.r[-1]))
            dpg.set_axis_limits("axis:potential_y", lo, hi)
            self._shown_potential_range = (pot.r[0], pot.r[-1], lo, hi)

    # ----------------------------------------------------------------------------------------------- frame loop
    def canvas_pixel(self):
        """The mouse in canvas pixels (col, row); outside the canvas unless `model.view.contains` it."""
        dpg = self.dpg
        mx, my = dpg.get_mouse_pos(local=False)
        x0, y0 = dpg.get_item_rect_min("canvas")
        return mx - x0, my - y0

    def _handle_mouse(self):
        dpg = self.dpg
        down = dpg.is_mouse_button_down(dpg.mvMouseButton_Left)
        col, row = self.canvas_pixel()
        if down and not self._mouse_was_down:
            self.model.press(col, row)
        elif down:
            self.model.move(col, row)
        else:
            self.model.release()
        self._mouse_was_down = down

    def start_warm_up(self, warm_up=None):
        """On a first start (no kernels in numba's cache) compile them in the background (lab.warmup) while the
        window shows how long it has been; the scene runs when they are ready."""
        from .warmup import WarmUp, kernels_cached
        if warm_up is None and kernels_cached() is not False:
            return
        self._warm_up = WarmUp() if warm_up is None else WarmUp(warm_up)
        dpg = self.dpg
        with dpg.window(tag="window:starting", label="particle-lab is starting", no_close=True, no_collapse=True,
                        no_move=True, modal=False, width=430, height=90, pos=(CANVAS_PX // 2 - 215, CANVAS_PX // 2)):
            dpg.add_text("", tag="text:starting", wrap=410)
        self._show_warm_up()

    def _show_warm_up(self):
        w = self._warm_up
        self.dpg.set_value("text:starting", f"First start after an install: numba is compiling the physics kernels "
                                            f"(once; later starts take under a second). {w.seconds:.0f} s so far.")

    def _warming(self) -> bool:
        """While the kernels compile: show the progress, render, and nothing else (no kernel may run)."""
        w = self._warm_up
        if w is None:
            return False
        if not w.done:
            self._show_warm_up()
            self.dpg.render_dearpygui_frame()
            self.dpg.run_callbacks(self.dpg.get_callback_queue())
            time.sleep(0.1)  # ten frames a second are enough for a progress line; the compiler needs the GIL
            return True
        self.dpg.delete_item("window:starting")
        self.warm_up_seconds = w.seconds
        if w.error:
            self.model.status = self.model.status._replace(text=f"Warm-up failed ({w.error}); starting anyway.")
        self._warm_up = None
        return False

    def frame(self):
        if self.dpg is None:
            self.build()
        if self._warming():
            return
        started = time.perf_counter()
        if self._retired is not None:  # the image showed the new texture in the last frame
            self.dpg.delete_item(self._retired[0])
            self._retired = None
        self.follow_window()
        self._handle_mouse()
        note = self.model.messages["steps_per_frame"]
        self.model.advance()
        if self.model.messages["steps_per_frame"] is not note:  # slicing began or ended: said by the field
            self._show_message("steps_per_frame")
        if not self.model.stepping:  # else the last picture stays: a step is running in the background (1M)
            self.renderer.draw(self.model.sim, self._canvas)
            self._drawn = (self._canvas, self.model.view.state())
        if self.first_frame_seconds is None and self._run_started is not None:
            from .warmup import seconds_since_process_start
            since_start = seconds_since_process_start()
            self.first_frame_seconds = (since_start if since_start is not None
                                        else time.perf_counter() - self._run_started)
        if self.model.refresh_readouts():
            self._show_readouts()
        self.model.step_in_background()  # (if a step outlasts a frame) it runs while the window renders
        self._show_run_state()
        self.dpg.render_dearpygui_frame()
        self.dpg.run_callbacks(self.dpg.get_callback_queue())
        # While a step runs in the background, a frame takes BACKGROUND_FRAME_S: the window stays responsive
        # and the step has the cores (a free-running loop on 2 cores cut 1M particles from 6 to 4 steps/s).
        self.model.wait_for_step(BACKGROUND_FRAME_S - (time.perf_counter() - started))
        self.model.frame_shown()

    def running(self) -> bool:
        return self.dpg is not None and self.dpg.is_dearpygui_running()

    def screenshot(self, path):
        """Save the window (Dear PyGui's frame buffer) to a PNG; renders frames until it is written."""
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
        self.model.close()
        if self.dpg is not None:
            self.dpg.destroy_context()
            self.dpg = None

    def run(self, frames: int | None = None, screenshot=None) -> int:
        self._run_started = time.perf_counter()
        self.build()
        self.start_warm_up()
        try:
            while self.running() and (frames is None or self.model.frames_shown < frames):
                self.frame()
            if screenshot:
                self.screenshot(screenshot)
        finally:
            self.close()
        return 0


def run_panel(frames=None, screenshot=None, params: Params | None = None, steps_per_frame=None,
              report=False, scene: str = SEED_DEMO) -> int:
    panel = Panel(params, steps_per_frame=steps_per_frame, vsync=frames is None, scene=scene)
    code = panel.run(frames=frames, screenshot=screenshot)
    if report and panel.model.steady_report() is not None:
        print(panel.model.steady_report())
    if report and panel.first_frame_seconds is not None:
        compiled = ("with the kernels in numba's cache" if panel.warm_up_seconds is None else
                    f"after compiling the kernels ({panel.warm_up_seconds:.1f} s, first start)")
        print(f"first frame drawn {panel.first_frame_seconds:.1f} s after the process started, {compiled}")
    return code
