"""What the control panel does, apart from Dear PyGui: the lab's state, the actions a person takes, what it shows.

Contract. `PanelModel(params, steps_per_frame=None, scene=SEED_DEMO)` owns a `lab.session.Session` (the simulation and, while
recording, its Recorder) and everything the panel's widgets show; `lab.panel` only forwards input to it and copies
its values into widgets, so all of it runs and is tested without a display.

- Edits (`edit(field, value)`, through `lab.controls.Controls`): time step, gravity, show partition, friction,
  the spring and the heat bath (`thermostat_on`, `thermostat_target`, `thermostat_tau`) apply at once; the other fields wait for Restart and their message says "pending: applies on
  Restart"; a bad value changes nothing and its message names the field and the allowed range.
  `shown_value(field)` is what the field's widget shows (a value pending Restart included), `messages[field]` the
  `Message` next to it (`error` tells an error from a pending mark).
- Run control: `toggle_pause()`, `request_step()` (one step while paused), `key(name)` (the keyboard: Space,
  `.`, `r`, Ctrl+S), `defaults()` (the scene with its default params), `set_steps_per_frame(text)` ("auto"
  or an integer in [1, 100000]), `set_speed(text)` (simulated seconds per real second, or "max"; `speed`,
  `achieved_speed`). Auto: the steps that run `speed` at the frame rate shown, no more than keep the frame
  within FRAME_TARGET_S (1/30 s) after its drawing (at least FRAME_BUDGET_S of stepping, and STEP_SHARE of the
  frame's own time where drawing alone nearly fills 1/30 s). `advance()` runs one displayed frame's steps: a
  frame that would take more than SLICE_S (0.05 s) is stepped over several displayed frames, so the panel stays
  responsive (`sliced`); a step longer than FRAME_TARGET_S runs in the background (`stepping`, see advance); a
  BlowUp pauses the run and `status` says what happened and what to try.
- `restart(params=None)`: the scene starts again with the pending edits (or exactly `params`); messages, the
  energy history and the instruments are cleared; a recording goes on, into a new file.
- Scenes (`lab.scene_choice`): `choose_scene(name)` starts `name` ("seed demo", "solid", "liquid", "gas") with
  its own params (the pending edits are dropped); `scene` is the one running, and Restart keeps it (a state of
  matter is rebuilt from `sim.matter.scene` with the grid size and seed in force, so it returns to the same
  start). An unknown name changes nothing and `messages["scene"]` says why.
- Heat bath: `heat()` multiplies the bath's target by HEAT_FACTOR (1.25), `cool()` divides it by that; with the
  bath off, a press switches it on with the target at the current temperature times (or divided by)
  HEAT_FACTOR. Heat starts from no less than HEAT_FLOOR_OVER_LAMBDA * lambda (a state at rest, T = 0, would
  otherwise stay at rest: 1.25 x 0 = 0). Both go through `edit`, so a target out of range is refused with the
  field's message.
- Picking and the view, in canvas pixels (col, row) (`view`, lab.raster.View, maps them to the world; it starts
  on the box as a `canvas_px` square): `press(col, row)` picks the particle nearest the pointer if one is within
  PICK_PIXELS of its drawn disc, `move(col, row)` drags the picked one's spring target there, `release()` lets
  go; a press on empty space pans the view as the pointer moves instead. `zoom(col, row, clicks)` (the wheel)
  zooms by ZOOM_STEP a click about the pointer, `fit_particles()` shows every particle (key f), `home_view()`
  the box again (key h), `resize_canvas(width, height)` follows the window.
- Recording: `set_recording(on)`, to `recordings/<timestamp>.rrd` (`record_to = "file"`) or to a spawned Rerun
  viewer (`record_to = "viewer"`); a recorder that cannot start leaves recording off and `record_text` says why.
- Time control. `reverse()` negates every velocity (`Simulation.reverse`) and `status` says in one line what to
  expect with the integrator in force (REVERSE_NOTES: velocity Verlet retraces its steps, Euler does not).
  Rewind: while running, `advance()` offers each frame to `history` (lab.history: the last seconds of states,
  at most 200 MB); `scrub(i)` pauses and shows state i (0 the oldest), `resume()` goes on from the state shown
  and drops the later ones (Pause/Resume does the same while scrubbed); a recording ends at a scrub (its frames
  only go forward) and Resume starts a new one from the state shown; pending edits are dropped. Snapshots:
  `save(path=None)` writes the run's state (sim.snapshot; default `snapshots/<timestamp>.npz`) with the scene's
  name, `load(path, frame=None)` continues a saved run, or a recording's frame `frame` (lab.resume) for a `.rrd`; a file that
  cannot be read changes nothing and `snapshot_text` says why. A loaded run restarts from its own start.
- Accuracy: every read-out feeds `watchdog` (sim.watchdog); a warning it raises becomes the `status` line (and
  pauses the run with `pause_on_warning`); the read-out shows its energy error and the collisions' energy gain.
- Read-outs: `frame_shown()` counts a displayed frame (for `fps` and the steady frame rate `steady_report()`);
  `refresh_readouts()`, every READOUT_EVERY-th frame (one dearer than READOUT_FREE_S waits until its cost is
  at most READOUT_SHARE of the wall time since the last: 1M particles; the model's first read-out, which loads
  the compiled code, is not timed), samples the energy into `energy_history` (for the plot,
  the time to the precision of dt: `time_decimals`, and the particles outside the box when there are any),
  `energy_series()`), reads the instruments once (`measurements`: `sim.measure()`, the temperature, T/lambda, the
  virial and wall pressures, psi6; `speeds`: the speed histogram with the Rayleigh curve,
  `lab.instrument_plots.speed_plot`) and rebuilds `stats_lines`. `potential()` is the pair-potential diagram
  (`lab.instrument_plots.potential_plot`) of the desired params (pending lambda, r0 and force limit included, so
  it redraws as they are edited) at the temperature last measured.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import datetime
import math
import pathlib
import time
from typing import NamedTuple

from sim import BlowUp, Params, Simulation
from sim import snapshot
from sim.watchdog import Watchdog

from .controls import BOOL_FIELDS, CHOICE_FIELDS, NUMERIC_FIELDS, Controls
from .history import History
from .instrument_plots import PotentialPlot, SpeedPlot, potential_plot, speed_plot
from .raster import View
from .renderer import disc_radius_px, surface_offset
from .scene_choice import SCENE_CHOICES, SEED_DEMO, build_simulation, scene_params
from .session import Session

CANVAS_PX = 600
WARMUP_FRAMES = 20          # frames before the steady frame rate is measured (start-up, first compiles)
PICK_PIXELS = 6             # "within a few pixels" of the particle's edge
ZOOM_STEP = 1.2             # the view's magnification per wheel click
FIT_MARGIN = 0.05           # "fit all" leaves this share of the particles' extent around them
SLICE_S = 0.05              # at most this much stepping per displayed frame, whatever the steps per frame
SLICED_NOTE = "stepped in 0.05 s slices"  # short: the message column is narrow
FRAME_BUDGET_S = 0.0025     # auto steps per frame: at least this much stepping per frame may be spent...
FRAME_TARGET_S = 1 / 30     # ...and up to what keeps the frame within this (the panel stays above 30 fps)...
STEP_SHARE = 0.5            # ...or half the frame's own time, where drawing alone nearly fills 1/30 s (Xvfb's
                            # software rendering: 27 ms, which left 2.5 ms and 362 steps/s at 900 particles)...
REAL_TIME_FRAME_S = 1 / 60  # ...and at most `speed` simulated seconds per real second (a frame at 60 fps)
DEFAULT_SPEED = 1.0         # simulated seconds per real second (None: as fast as the frame budget allows)
MAX_SPEED = 1e4
SPEED_TEXT_MAX = "max"
MAX_STEPS_PER_FRAME = 100_000
# Text and plot are read by a person, not a camera: refreshing them every 4th frame (15 Hz at 60 fps) is plenty
# and saves the energy pass over all pairs in the other frames.
READOUT_EVERY = 4
READOUT_FREE_S = 0.02       # a read-out dearer than this (psi6 and the pair sums at large N)...
READOUT_SHARE = 0.1         # ...waits until it is at most this share of the wall time since the last one
ENERGY_HISTORY = 600        # samples kept for the plot (40 s at 15 Hz)
FPS_WINDOW = 60             # frames the fps is averaged over
EDIT_FIELDS = NUMERIC_FIELDS + BOOL_FIELDS + CHOICE_FIELDS
ENERGY_SERIES = ("conserved", "kinetic", "potential")  # total + ledger, kinetic, potential + gravity
RECORD_TO = ("file", "viewer")
HEAT_FACTOR = 1.25             # one press of Heat (Cool): the bath's target times (divided by) this
HEAT_FLOOR_OVER_LAMBDA = 0.01  # Heat starts from at least this T / lambda (half the solid scene's temperature)
LOADED_RUN = "loaded run"      # the scene of a run loaded from a file that does not name one
SNAPSHOTS = pathlib.Path("snapshots")
REVERSE_NOTES = {
    "verlet": "Reversed: velocity Verlet is time-symmetric, so without friction, bath or damping it retraces its "
              "steps (until round-off, amplified by chaos, wins).",
    "euler": "Reversed: Euler is not time-symmetric (each step uses the slope at its start, not the end), so it "
             "does not retrace its steps.",
    "symplectic_euler": "Reversed: symplectic Euler is not time-symmetric (its reverse is the other variant of "
                        "the method), so it retraces its steps only roughly.",
    "rk4": "Reversed: RK4 is not time-symmetric, but its error per step is so small that it retraces its steps "
           "closely for a while.",
}


def time_decimals(dt: float) -> int:
    """Decimals that show one time step's change of the simulated time (3 at least): 4 for dt = 1e-4."""
    return max(3, min(12, math.ceil(-math.log10(dt) - 1e-9))) if dt > 0 else 3


class Message(NamedTuple):
    """A line shown next to a field (or as the status): an error, or a note such as a pending mark."""
    text: str = ""
    error: bool = False


class PanelModel:
    def __init__(self, params: Params | None = None, steps_per_frame: int | None = None,
                 canvas_px: int = CANVAS_PX, scene: str = SEED_DEMO):
        self.scene = scene
        self.session = Session(build_simulation(scene, params if params is not None else scene_params(scene)))
        self._controls = Controls(self.session.sim)
        self.view = View(canvas_px)
        self._pan_from = None  # the pointer's last canvas pixel while a press on empty space pans the view
        self._holding = False  # a press picked a particle (release lets it go)
        self._stepper = None   # the stepping thread (concurrent.futures), made on the first background step...
        self._stepping = None  # ...the step it runs (a Future of (steps done, seconds)) and its (steps, last)
        self._stepping_plan = (0, False, False)
        self.messages: dict[str, Message] = {field: Message()
                                             for field in EDIT_FIELDS + ("steps_per_frame", "speed", "scene")}
        self._steps_per_frame: int | None = None  # None: automatic
        if steps_per_frame is not None:
            ok, msg = self.set_steps_per_frame(steps_per_frame)
            if not ok:
                raise ValueError(msg)
        self.paused = False
        self.status = Message()
        self._step_requested = False
        self._record_to = "file"
        self.record_text = ""
        self.energy_history = collections.deque(maxlen=ENERGY_HISTORY)  # (t, total + ledger, kinetic, pot + grav)
        self.stats_lines: list[str] = []
        self.measurements = None         # sim.measure() of the last read-out (None before the first)
        self.speeds: SpeedPlot | None = None
        self.frames_shown = 0
        self._frame_times = collections.deque(maxlen=FPS_WINDOW)
        self._steady_start = None  # (time, frames shown, steps) once the warm-up is over
        self._step_cost = 1e-6 * max(self.sim.n, 1) / 5.0  # seconds per step, refined as it runs
        self._speed: float | None = DEFAULT_SPEED  # simulated seconds per real second (None: max)
        self._other_cost = 0.0       # a displayed frame's time outside stepping (drawing, widgets), smoothed
        self._frame_interval = REAL_TIME_FRAME_S  # real time between displayed frames, smoothed
        self._stepped_s = 0.0        # stepping time since the last displayed frame
        self._sim_times = collections.deque(maxlen=FPS_WINDOW)  # (wall, sim.time) of the frames shown
        self._left = 0              # steps of the current frame still to do (a frame stepped in slices)
        self._slicing = None        # (simulation, its steps) after the last slice: a change drops the rest
        self.sliced = False         # whether the last displayed frame was a slice of a longer frame
        self.steps_per_s = 0.0  # stepping rate of the last frame, stepping time only
        self.history = History()
        self.watchdog = Watchdog()
        self.pause_on_warning = False  # a warning is always shown; with this it also pauses the run
        self.scrub_index: int | None = None  # the history state shown while scrubbing
        self._record_on_resume = False       # recording was on when the scrub began
        self.snapshot_text = ""
        self._readout_started = 0.0  # perf_counter at the last read-out, and what it cost
        self._readout_seconds = 0.0
        # The first read-out loads the instruments' compiled code (90 ms here, seconds on a loaded machine, in
        # a process's first model): timed as a read-out's cost, it held back the next ones for ten times that.
        self._readouts_timed = False

    @property
    def sim(self) -> Simulation:
        """The running simulation; while a step runs in the background, reading it waits for that step."""
        if self._stepping is not None:
            self.settle()
        return self.session.sim

    @property
    def stepping(self) -> bool:
        """Whether a step is running in the background now (the panel then shows the last picture again)."""
        return self._stepping is not None and not self._stepping.done()

    # ------------------------------------------------------------------------------------------- edits
    def edit(self, field: str, value) -> tuple[bool, str]:
        """One edit as a person makes it: text for the numeric fields, a bool for the checkboxes, a name for the
        integrator and the precision (CHOICE_FIELDS). Returns (ok, message) and keeps the message in
        `messages[field]`."""
        self.settle()  # a live edit changes the simulation: never under a background step
        ok, msg = self._controls.edit(field, value)
        self.messages[field] = Message(msg, error=not ok)
        return ok, msg

    def shown_value(self, field: str):
        """What the field's widget shows: the value Restart will use (text for the numeric fields)."""
        if field in BOOL_FIELDS or field in CHOICE_FIELDS:
            return getattr(self._controls.desired, field)
        return self._controls.text_of(field)

    @property
    def pending(self) -> dict:
        """The edits waiting for Restart, field -> value."""
        return dict(self._controls.pending)

    @property
    def desired(self) -> Params:
        """The params in force with the pending edits applied: what Restart will use."""
        return self._controls.desired

    def restart(self, params: Params | None = None):
        """Start the scene again with the pending edits (or exactly `params`); a recording goes on, into a new
        file."""
        self._start(self.scene, self.desired if params is None else params)

    def defaults(self):
        """Defaults button: the scene again with its own params (every field back to its default, nothing
        pending)."""
        self._start(self.scene, scene_params(self.scene) if self.scene in SCENE_CHOICES else Params())

    def key(self, name: str) -> str | None:
        """A key pressed over the window (not while typing into a field): "space" pauses or resumes, "." steps
        once (pausing first), "r" restarts, "ctrl+s" saves a snapshot, "f" fits all particles into the view, "h"
        shows the box again. Returns the action's name, or None."""
        if name == "space":
            self.toggle_pause()
            return "pause" if self.paused else "resume"
        if name == ".":
            self.paused = True
            self.request_step()
            return "step"
        if name == "r":
            self.restart()
            return "restart"
        if name == "ctrl+s":
            self.save()
            return "save"
        if name == "f":
            self.fit_particles()
            return "fit"
        if name == "h":
            self.home_view()
            return "home"
        return None

    def choose_scene(self, name: str) -> tuple[bool, str]:
        """Start scene `name` (SCENE_CHOICES) with its own params; returns (ok, message)."""
        if name not in SCENE_CHOICES:
            msg = f"scene = {name!r}: must be one of {', '.join(SCENE_CHOICES)}"
            self.messages["scene"] = Message(msg, error=True)
            return False, msg
        self._start(name, scene_params(name))
        return True, ""

    def _start(self, scene: str, params: Params):
        self.settle()  # (a new simulation's first forces are parallel kernels: never beside a background step)
        if scene == LOADED_RUN:
            sim = self.sim
            sim.restart(params)
        else:
            # A new simulation every time: a state of matter starts from positions of its own (see scene_choice).
            sim = build_simulation(scene, params)
        self._adopt(sim, scene)

    def _adopt(self, sim: Simulation, scene: str):
        """Make `sim` the running simulation (a new session: a recording goes on, into a new file)."""
        self.settle()
        # A step's cost grows with the particles: from 900 to 1M, the old cost would plan minutes of steps inline.
        self._step_cost *= sim.n / max(self.session.sim.n, 1)
        self._readout_seconds = 0.0
        recording = self.recording or self._record_on_resume  # a scrub had paused it
        self._record_on_resume = False
        if recording:
            self.set_recording(False)
        self.session = Session(sim)
        self._controls = Controls(self.session.sim)  # a fresh start: nothing pending
        self.history.clear()
        self.watchdog = Watchdog()
        self.scrub_index = None
        self.scene = scene
        self.paused = False
        self.status = Message()
        self.energy_history.clear()
        self._sim_times.clear()  # a new run's clock starts again
        self.measurements = None
        self.speeds = None
        for field in EDIT_FIELDS + ("scene",):
            self.messages[field] = Message()  # pending marks are done; old errors are stale
        if recording:
            self.set_recording(True)

    # ------------------------------------------------------------------------------------------- heat bath
    def heat(self) -> tuple[bool, str]:
        """Heat button: the bath's target times HEAT_FACTOR (see module)."""
        return self._nudge_bath(HEAT_FACTOR)

    def cool(self) -> tuple[bool, str]:
        """Cool button: the bath's target divided by HEAT_FACTOR (see module)."""
        return self._nudge_bath(1.0 / HEAT_FACTOR)

    def _nudge_bath(self, factor: float) -> tuple[bool, str]:
        p = self.sim.params
        base = p.thermostat_target if p.thermostat_on else self.sim.temperature()
        if factor > 1.0:
            base = max(base, HEAT_FLOOR_OVER_LAMBDA * p.lambda_)
        # The target first, then the switch: the bath never acts at a stale target.
        ok, msg = self.edit("thermostat_target", repr(base * factor))
        if ok and not p.thermostat_on:
            ok, msg = self.edit("thermostat_on", True)
        return ok, msg

    # ------------------------------------------------------------------------------------------- time control
    def reverse(self):
        """Negate every velocity; `status` says what to expect (REVERSE_NOTES)."""
        self.resume_if_scrubbing()
        self.sim.reverse()
        self.status = Message(REVERSE_NOTES[self.sim.params.integrator])

    def scrub(self, index: int) -> bool:
        """Pause and show history state `index` (0 the oldest; clipped to the states kept)."""
        self.settle()  # a background step's end adds a state: the index counts the states kept after it
        if len(self.history) == 0:
            return False
        index = max(0, min(int(index), len(self.history) - 1))
        if self.recording:
            # A recording's frames only go forward: it ends here, and Resume starts a new one from the state shown.
            self.set_recording(False)
            self._record_on_resume = True
        self.sim.restore(self.history.at(index))
        self._controls = Controls(self.sim)  # the params of that moment: pending edits are dropped
        for field in EDIT_FIELDS:
            self.messages[field] = Message()
        self.watchdog = Watchdog()  # its numbers were the later states'; it starts again from here
        self.scrub_index = index
        kept = [sample for sample in self.energy_history if sample[0] <= self.sim.time]  # the plot goes back too
        self.energy_history = collections.deque(kept, maxlen=ENERGY_HISTORY)
        self.paused = True
        self.status = Message(f"Rewound {self.history.age(index):.1f} s: Resume goes on from here (the "
                              f"{len(self.history) - 1 - index} later states are dropped)")
        return True

    def resume_if_scrubbing(self):
        if self.scrub_index is not None:
            self.history.truncate_after(self.scrub_index)
            self.scrub_index = None
            self.status = Message()
            if self._record_on_resume:
                self._record_on_resume = False
                self.set_recording(True)

    def resume(self):
        """Go on from the state shown (after a scrub, the later states are dropped)."""
        self.resume_if_scrubbing()
        self.paused = False

    def save(self, path=None) -> tuple[bool, str]:
        """Write the run's state to `path` (default snapshots/<timestamp>.npz); returns (ok, message)."""
        path = pathlib.Path(str(path).strip()) if path else \
            SNAPSHOTS / datetime.datetime.now().strftime("%Y%m%d-%H%M%S.npz")
        try:
            if snapshot.unfit_path(path) is None:  # (no folder is made for a name refused below)
                path.parent.mkdir(parents=True, exist_ok=True)
            state = dataclasses.replace(self.sim.capture(), extra={"scene": self.scene})
            snapshot.write(path, state)
        except OSError as exc:
            self.snapshot_text = f"cannot save {path}: {exc.strerror or exc}"
            return False, self.snapshot_text
        except ValueError as exc:  # a folder, or the recording just loaded (sim.snapshot.unfit_path)
            self.snapshot_text = f"cannot save {exc}"
            return False, self.snapshot_text
        self.snapshot_path = path
        self.snapshot_text = f"saved {path} (frame {self.sim.frame})"
        return True, self.snapshot_text

    def load(self, path, frame: int | None = None) -> tuple[bool, str]:
        """Continue the run saved in `path`, or a recording's frame `frame`; returns (ok, message)."""
        self.settle()
        path = pathlib.Path(str(path).strip())
        try:
            if path.suffix == ".rrd":
                from .resume import read_state
                if frame is None:
                    raise ValueError("a recording needs the frame to continue from")
                state = read_state(path, int(frame))
            else:
                state = snapshot.read(path)
            sim = Simulation.from_state(state)
        except (ValueError, OSError) as exc:
            self.snapshot_text = f"cannot load: {exc}"
            return False, self.snapshot_text
        scene = state.extra.get("scene")
        self._adopt(sim, scene if scene in SCENE_CHOICES else LOADED_RUN)
        self.paused = True
        self.status = Message(f"Loaded frame {sim.frame} (t = {sim.time:.6g} s) of {path}: Resume to go on")
        self.snapshot_text = f"loaded {path}"
        return True, self.snapshot_text

    # ------------------------------------------------------------------------------------------- run control
    def toggle_pause(self):
        if self.scrub_index is not None:
            self.resume()
            return
        self.paused = not self.paused

    def request_step(self):
        """While paused, the next frame advances one time step."""
        self._step_requested = True

    def set_steps_per_frame(self, text) -> tuple[bool, str]:
        """'auto' (or empty) or an integer in [1, MAX_STEPS_PER_FRAME]; a bad value keeps the old setting."""
        raw = str(text).strip().lower()
        msg = ""
        if raw in ("", "auto"):
            self._steps_per_frame = None
        else:
            try:
                value = int(raw)
            except ValueError:
                value = 0
            if 1 <= value <= MAX_STEPS_PER_FRAME:
                self._steps_per_frame = value
            else:
                msg = f"steps per frame = {text!r}: must be 'auto' or an integer in [1, {MAX_STEPS_PER_FRAME}]"
        self.messages["steps_per_frame"] = Message(msg, error=bool(msg))
        return not msg, msg

    def _note_slicing(self, sliced: bool):
        """Say next to the steps-per-frame field that a frame is stepped in slices (and clear it after)."""
        self.sliced = sliced
        note = self.messages["steps_per_frame"]
        if sliced and not note.text:
            self.messages["steps_per_frame"] = Message(SLICED_NOTE)
        elif not sliced and note.text == SLICED_NOTE:
            self.messages["steps_per_frame"] = Message()

    @property
    def steps_per_frame(self) -> int | None:
        """The fixed steps per frame, or None for automatic."""
        return self._steps_per_frame

    @property
    def steps_per_frame_text(self) -> str:
        return "auto" if self.steps_per_frame is None else str(self.steps_per_frame)

    def set_speed(self, text) -> tuple[bool, str]:
        """Simulated seconds per real second: a number in (0, MAX_SPEED], or "max" (as fast as the frame budget
        allows); a bad value keeps the old one. It sets the auto steps per frame."""
        raw = str(text).strip().lower()
        msg = ""
        if raw in ("", SPEED_TEXT_MAX):
            self._speed = None
        else:
            try:
                value = float(raw)
            except ValueError:
                value = math.nan
            if 0 < value <= MAX_SPEED:
                self._speed = value
            else:
                msg = f"speed = {text!r}: must be a number in (0, {MAX_SPEED:g}] (simulated s per real s) or 'max'"
        self.messages["speed"] = Message(msg, error=bool(msg))
        return not msg, msg

    @property
    def speed(self) -> float | None:
        return self._speed

    @property
    def speed_text(self) -> str:
        return SPEED_TEXT_MAX if self._speed is None else f"{self._speed:g}"

    @property
    def achieved_speed(self) -> float:
        """Simulated seconds per real second over the last FPS_WINDOW frames shown (0 before two)."""
        if len(self._sim_times) < 2:
            return 0.0
        (w0, t0), (w1, t1) = self._sim_times[0], self._sim_times[-1]
        return max(t1 - t0, 0.0) / max(w1 - w0, 1e-9)

    def steps_this_frame(self) -> int:
        """Fixed steps per frame, or auto: the steps that run `speed` simulated seconds per real second at the
        frame rate shown (at most 2 x 1/60 s of simulated time a frame), no more than fit in the frame budget
        (what keeps a frame within FRAME_TARGET_S after its drawing, and at least FRAME_BUDGET_S of stepping, and
        at least STEP_SHARE of the frame's own time where the window alone takes most of 1/30 s)."""
        if self.steps_per_frame is not None:
            return self.steps_per_frame
        budget = max(FRAME_BUDGET_S, FRAME_TARGET_S - self._other_cost, STEP_SHARE * self._other_cost)
        steps = budget / max(self._step_cost, 1e-9)
        if self._speed is not None:
            interval = min(max(self._frame_interval, REAL_TIME_FRAME_S), 2 * REAL_TIME_FRAME_S)
            steps = min(steps, self._speed * interval / self.sim.params.dt)
        return max(1, int(steps))

    def advance(self) -> int:
        """One displayed frame's stepping (none while paused, one after `request_step`); returns the steps taken.
        A frame of more steps than take SLICE_S is stepped in slices, one per displayed frame, so the panel
        answers input whatever the steps per frame; the frame ends (is counted, recorded, kept for rewind) with
        its last slice. A restart, a load or a rewind drops the slices left. When one step costs more than
        FRAME_TARGET_S (1M particles), the slices run in the background instead (`step_in_background` starts one,
        a later `advance` collects it: `stepping` says whether it runs), so that frames do not wait for steps."""
        if self._stepping is not None:
            return self.settle() if self._stepping.done() else 0
        if self.paused and not self._step_requested:
            return 0
        plan = self._plan()
        t0 = time.perf_counter()
        try:
            done = self.session.step(plan[0], count_frame=plan[1]).steps
        except BlowUp as exc:
            return self._blown_up(exc)
        # Timed apart from the recording (logged in end_frame), so recording does not shrink the auto steps.
        elapsed = time.perf_counter() - t0
        self._stepped_s += elapsed
        return self._finish(plan, done, elapsed)

    def settle(self) -> int:
        """Wait for the step running in the background, if any, and end it as `advance` ends its own; returns
        its steps (0: none ran)."""
        future, self._stepping = self._stepping, None
        if future is None:
            return 0
        try:
            done, elapsed = future.result()
        except BlowUp as exc:
            return self._blown_up(exc)
        return self._finish(self._stepping_plan, done, elapsed)

    def wait_for_step(self, seconds: float):
        """Wait up to `seconds` for the background step, if one runs (the window's loop then leaves the cores to
        it instead of drawing the same picture again and again)."""
        if self._stepping is not None:
            concurrent.futures.wait([self._stepping], timeout=max(seconds, 0.0))

    def _plan(self) -> tuple[int, bool, bool]:
        """This call's steps, whether they end the displayed frame (see advance) and whether they are the frame's
        (False: the one step asked for while paused)."""
        self.resume_if_scrubbing()
        sim = self.session.sim
        if self._slicing != (id(sim), sim.steps):
            self._left = 0  # the run changed under a sliced frame: begin a new one
        self._step_requested = False
        if self.paused:
            return 1, True, False
        if self._left == 0:
            self._left = self.steps_this_frame()
        steps = min(self._left, max(1, int(SLICE_S / max(self._step_cost, 1e-9))))
        return steps, steps == self._left, True

    def _blown_up(self, exc: BlowUp) -> int:
        self.paused = True
        self._left = 0
        self.status = Message(f"Paused: {exc}. Press Restart after changing them.", error=True)
        return 0

    def _finish(self, plan: tuple[int, bool, bool], done: int, elapsed: float) -> int:
        steps, last, counted = plan
        sim = self.session.sim
        self._step_cost = 0.8 * self._step_cost + 0.2 * elapsed / max(done, 1)
        self.steps_per_s = done / max(elapsed, 1e-9)
        if counted:  # (a pause while a background slice ran does not undo the slice)
            self._left -= done
        self._slicing = (id(sim), sim.steps)
        self._note_slicing(not last)
        if not last:
            return done  # the frame goes on in the next displayed frame
        self._left = 0
        self.session.end_frame()
        if self.session.recording_failure:  # the disk or the viewer failed: said once, the run goes on
            self.record_text = self.session.recording_failure
            self.status = Message(self.session.recording_failure, error=True)
            self.session.recording_failure = None
        self.history.offer(sim)
        return steps

    def step_in_background(self):
        """After a frame's drawing and read-outs (or in `frame_shown`): if a step costs more than a frame may (FRAME_TARGET_S) and the run goes on, the
        next slice runs on the stepping thread while the window draws its next frames."""
        if (self._stepping is not None or self.paused or self.scrub_index is not None
                or self._step_cost <= FRAME_TARGET_S):
            return
        self._stepping_plan = steps, last, _ = self._plan()
        sim = self.session.sim

        def run():
            t0 = time.perf_counter()
            done = sim.step(steps, count_frame=last).steps
            return done, time.perf_counter() - t0

        if self._stepper is None:
            self._stepper = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="particle-lab step")
        self._stepping = self._stepper.submit(run)

    # ------------------------------------------------------------------------------------------- picking, view
    def press(self, col: float, row: float) -> int | None:
        """Pointer pressed at canvas pixel (col, row): pick the nearest particle within PICK_PIXELS of its disc;
        on empty space, start panning the view instead. Returns the particle picked (None: none)."""
        v = self.view
        if not v.contains(col, row):
            return None
        x, y = v.to_world(col, row)
        radius_px = PICK_PIXELS + disc_radius_px(self.sim.params, v)
        picked = self.sim.pick(x, y, radius=radius_px / v.scale)
        self._pan_from = None if picked is not None else (col, row)
        self._holding = picked is not None
        return picked

    def move(self, col: float, row: float):
        """Pointer held at canvas pixel (col, row): the picked particle's spring pulls towards it, or, when the
        press was on empty space, the picture follows the pointer."""
        if self._holding:  # (only then: a held button elsewhere must not wait for a background step)
            self.sim.drag_to(*self.view.to_world(col, row))
        elif self._pan_from is not None:
            self.view.pan(col - self._pan_from[0], row - self._pan_from[1])
            self._pan_from = (col, row)

    def release(self):
        self._pan_from = None
        self._holding = False
        # Read unwaited (the panel calls this every frame the button is up); a pick that came back with a
        # rewound or loaded state is let go too.
        if self.session.sim.picked is not None:
            self.sim.release()

    def zoom(self, col: float, row: float, clicks: float):
        """Mouse wheel at canvas pixel (col, row): ZOOM_STEP per click in (positive) or out, about that point; a
        wheel outside the canvas does nothing (it scrolls the controls)."""
        if self.view.contains(col, row):
            self.view.zoom_at(col, row, ZOOM_STEP ** clicks)

    def fit_particles(self):
        """"Fit all": the view shows every particle (those flung outside the box too), with a margin."""
        pos = self.sim.pos  # finite: a blow-up leaves the last good state (sim.guard)
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        margin = max(FIT_MARGIN * float((hi - lo).max()), 3 * surface_offset(self.sim.params))
        self.view.fit(lo[0] - margin, lo[1] - margin, hi[0] + margin, hi[1] + margin)

    def home_view(self):
        """The box, as at the start."""
        self.view.home()

    def resize_canvas(self, width: int, height: int):
        """The canvas has grown or shrunk to width x height pixels: the view keeps its centre and what its
        shorter side shows."""
        self.view.resize(width, height)

    # ------------------------------------------------------------------------------------------- recording
    @property
    def recording(self) -> bool:
        return self.session.recording

    @property
    def recording_path(self):
        """The file the recording will be when it stops (None when streaming to a viewer or not recording); it is
        written as `<path>.partial` until then (lab.recorder)."""
        return self.session.recorder.path if self.session.recorder is not None else None

    @property
    def record_to(self) -> str:
        return self._record_to

    @record_to.setter
    def record_to(self, where: str):
        if where not in RECORD_TO:
            raise ValueError(f"record_to = {where!r}: must be one of {RECORD_TO}")
        self._record_to = where

    def set_recording(self, on: bool) -> bool:
        """Start or stop recording; returns whether it is recording now (`record_text` says where, or why not)."""
        self.settle()
        if not on:
            self._record_on_resume = False
        if on and not self.recording:
            try:
                from .recorder import default_recording_path
                if self.record_to == "file":
                    recorder = self.session.start_recording(path=default_recording_path())
                    self.record_text = f"recording to {recorder.path}"
                else:
                    self.session.start_recording(spawn=True)
                    self.record_text = "streaming to a Rerun viewer"
            except Exception as exc:  # a viewer or file that cannot be opened must not take the panel down
                self.record_text = f"cannot record: {exc}"
        elif not on and self.recording:
            recorder = self.session.stop_recording()
            if recorder.failure:
                self.record_text = recorder.failure
                self.session.recording_failure = None
            else:
                self.record_text = f"saved {recorder.path}" if recorder.path else "stopped"
        return self.recording

    # ------------------------------------------------------------------------------------------- read-outs
    def frame_shown(self, now: float | None = None):
        """Count a displayed frame, shown at `now` (perf_counter seconds; default: now)."""
        now = time.perf_counter() if now is None else now
        if self._frame_times:
            interval = now - self._frame_times[-1]
            self._frame_interval = 0.8 * self._frame_interval + 0.2 * interval
            self._other_cost = 0.8 * self._other_cost + 0.2 * max(interval - self._stepped_s, 0.0)
        self._stepped_s = 0.0
        self.frames_shown += 1
        self._frame_times.append(now)
        sim = self.session.sim  # not self.sim: a background step's time and count are read as they are, unwaited
        self._sim_times.append((now, sim.time))
        if self.frames_shown == WARMUP_FRAMES:
            self._steady_start = (now, self.frames_shown, sim.steps)
        self.step_in_background()

    @property
    def fps(self) -> float:
        """Frames per second over the last FPS_WINDOW frames shown."""
        if len(self._frame_times) < 2:
            return 0.0
        return (len(self._frame_times) - 1) / max(self._frame_times[-1] - self._frame_times[0], 1e-9)

    def steady_report(self) -> str | None:
        """The frame rate after the warm-up, as one line (None before WARMUP_FRAMES frames were shown)."""
        if self._steady_start is None:
            return None
        t0, f0, s0 = self._steady_start
        wall = max(self._frame_times[-1] - t0, 1e-9)
        shown = self.frames_shown - f0
        steps = max(self.sim.steps - s0, 0)  # a restart since begins the count again
        return (f"{shown} frames after {f0} of warm-up in {wall:.2f} s: {shown / wall:.1f} frames/s with "
                f"{self.sim.n:,d} particles, {steps / wall:,.0f} steps/s ({self.sim.n * steps / wall:,.3g} "
                f"particle-steps/s) at speed {self.speed_text}, {self.sim.steps} steps in all")

    def refresh_readouts(self) -> bool:
        """Every READOUT_EVERY-th frame (and the first two): sample the energy and rebuild `stats_lines`.
        Returns whether it did (the panel then copies them into its widgets)."""
        if self.stepping or (self.frames_shown % READOUT_EVERY != 0 and self.frames_shown > 1):
            return False  # (a read-out waits for a background step to end: it would read a state half stepped)
        started = time.perf_counter()
        if (self.frames_shown > 1 and self._readout_seconds > READOUT_FREE_S
                and started - self._readout_started < self._readout_seconds / READOUT_SHARE):
            return False  # a dear read-out (1M particles: 0.3 s) waits, so that the frames stay quick
        self._readout_started = started
        sim = self.sim
        m = self.measurements = sim.measure()
        e = m.energy
        for line in self.watchdog.check(sim, e):
            self.status = Message(f"Warning: {line}" + (" (paused)" if self.pause_on_warning else ""))
            self.paused = self.paused or self.pause_on_warning
        self.energy_history.append((sim.time, e.total_plus_ledger, e.kinetic, e.potential + e.gravity))
        self.speeds = speed_plot(sim.vel)
        bath = f"bath at {sim.params.thermostat_target:.4g}" if sim.params.thermostat_on else "bath off"
        steps = self.steps_this_frame() if not self.paused else 0
        p = m.pressure
        # Eight short lines: they share the right column with the controls and the potential diagram.
        outside = sim.escaped()
        self.stats_lines = [
            f"FPS {self.fps:6.1f}    t = {sim.time:.{time_decimals(sim.params.dt)}f} s    frame {sim.frame}"
            + (f"    {outside:,d} outside the box" if outside else ""),
            f"particles {sim.n:,d}   steps/frame {steps}   particle-steps/s {self.steps_per_s * sim.n:,.3g}",
            f"kinetic {e.kinetic:.4g}  potential {e.potential:.4g}  gravity {e.gravity:.4g}  spring {e.spring:.4g}",
            f"total {e.total:.5g}  + ledger {e.total_plus_ledger:.5g}  clamp hits {sim.clamp_hits:,d}  "
            f"collisions {sim.collisions:,d}",
            f"T {m.temperature:.4g}  T/lambda {m.temperature_over_lambda:.4g}  ({bath})  psi6 {m.psi6:.3f}",
            f"pressure: virial {p.virial:.4g}   wall {p.wall:.4g} (over the last {p.window:.3g} s)",
            f"energy error {self.watchdog.energy_error:.2g}   collision gain {self.watchdog.collision_gain:.2g}   "
            f"picked {sim.picked if sim.picked is not None else '-'}" + ("   PAUSED" if self.paused else ""),
            f"speed {self.speed_text} sim s per s (achieved {self.achieved_speed:.3g})   "
            f"steps/s {self.achieved_speed / sim.params.dt:,.0f}",
        ]
        if self._readouts_timed:
            self._readout_seconds = time.perf_counter() - started
        self._readouts_timed = True
        return True

    def energy_series(self) -> dict[str, tuple[list, list]]:
        """For the plot: series name (ENERGY_SERIES) -> (times, values)."""
        times = [s[0] for s in self.energy_history]
        return {name: (times, [s[k] for s in self.energy_history]) for k, name in enumerate(ENERGY_SERIES, 1)}

    def potential(self) -> PotentialPlot:
        """The pair-potential diagram of the desired params at the last measured temperature (see module)."""
        t = self.measurements.temperature if self.measurements is not None else self.sim.temperature()
        return potential_plot(self.desired, t)

    def close(self):
        """Stop recording (the file is complete), after the step running in the background if any."""
        self.settle()
        if self._stepper is not None:
            self._stepper.shutdown()
            self._stepper = None
        self.session.close()
