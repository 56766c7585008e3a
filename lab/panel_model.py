"""What the control panel does, apart from Dear PyGui: the lab's state, the actions a person takes, what it shows.

Contract. `PanelModel(params, steps_per_frame=None)` owns a `lab.session.Session` (the simulation and, while
recording, its Recorder) and everything the panel's widgets show; `lab.panel` only forwards input to it and copies
its values into widgets, so all of it runs and is tested without a display.

- Edits (`edit(field, value)`, through `lab.controls.Controls`): time step, gravity, show partition, friction and
  the spring apply at once; the other fields wait for Restart and their message says "pending: applies on
  Restart"; a bad value changes nothing and its message names the field and the allowed range.
  `shown_value(field)` is what the field's widget shows (a value pending Restart included), `messages[field]` the
  `Message` next to it (`error` tells an error from a pending mark).
- Run control: `toggle_pause()`, `request_step()` (one step while paused), `set_steps_per_frame(text)` ("auto"
  or an integer in [1, 100000]). Auto: as many steps as take FRAME_BUDGET_S of stepping, and no more simulated
  time than real time at 60 fps. `advance()` runs one frame's steps; a BlowUp pauses the run and `status` says
  what happened and what to try.
- `restart(params=None)`: the pending edits (or exactly `params`) take effect; messages and the energy history
  are cleared; a recording goes on, into a new file.
- Picking, in canvas pixels (col, row) of a `canvas_px` square canvas (`view` maps them to the world):
  `press(col, row)` picks the particle nearest the pointer if one is within PICK_PIXELS of its drawn disc,
  `move(col, row)` drags the picked one's spring target there, `release()` lets go.
- Recording: `set_recording(on)`, to `recordings/<timestamp>.rrd` (`record_to = "file"`) or to a spawned Rerun
  viewer (`record_to = "viewer"`); a recorder that cannot start leaves recording off and `record_text` says why.
- Read-outs: `frame_shown()` counts a displayed frame (for `fps` and the steady frame rate `steady_report()`);
  `refresh_readouts()`, every READOUT_EVERY-th frame, samples the energy into `energy_history` (for the plot,
  `energy_series()`) and rebuilds `stats_lines`.
"""

from __future__ import annotations

import collections
import time
from typing import NamedTuple

from sim import BlowUp, Params, Simulation

from .controls import BOOL_FIELDS, NUMERIC_FIELDS, Controls
from .raster import View
from .renderer import disc_radius_px
from .session import Session

CANVAS_PX = 600
WARMUP_FRAMES = 20          # frames before the steady frame rate is measured (start-up, first compiles)
PICK_PIXELS = 6             # "within a few pixels" of the particle's edge
FRAME_BUDGET_S = 0.0025     # auto steps per frame: at most this much stepping per frame (keeps 60 fps)...
REAL_TIME_FRAME_S = 1 / 60  # ...and no more simulated time than real time at 60 fps
MAX_STEPS_PER_FRAME = 100_000
# Text and plot are read by a person, not a camera: refreshing them every 4th frame (15 Hz at 60 fps) is plenty
# and saves the energy pass over all pairs in the other frames.
READOUT_EVERY = 4
ENERGY_HISTORY = 600        # samples kept for the plot (40 s at 15 Hz)
FPS_WINDOW = 60             # frames the fps is averaged over
EDIT_FIELDS = NUMERIC_FIELDS + BOOL_FIELDS + ("integrator",)
ENERGY_SERIES = ("conserved", "kinetic", "potential")  # total + ledger, kinetic, potential + gravity
RECORD_TO = ("file", "viewer")


class Message(NamedTuple):
    """A line shown next to a field (or as the status): an error, or a note such as a pending mark."""
    text: str = ""
    error: bool = False


class PanelModel:
    def __init__(self, params: Params | None = None, steps_per_frame: int | None = None,
                 canvas_px: int = CANVAS_PX):
        self.session = Session(Simulation(params if params is not None else Params()))
        self._controls = Controls(self.session.sim)
        self.view = View(canvas_px)
        self.messages: dict[str, Message] = {field: Message() for field in EDIT_FIELDS + ("steps_per_frame",)}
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
        self.frames_shown = 0
        self._frame_times = collections.deque(maxlen=FPS_WINDOW)
        self._steady_start = None  # (time, frames shown) once the warm-up is over
        self._step_cost = 1e-6 * max(self.sim.n, 1) / 5.0  # seconds per step, refined as it runs
        self.steps_per_s = 0.0  # stepping rate of the last frame, stepping time only

    @property
    def sim(self) -> Simulation:
        return self.session.sim

    # ------------------------------------------------------------------------------------------- edits
    def edit(self, field: str, value) -> tuple[bool, str]:
        """One edit as a person makes it: text for the numeric fields, a bool for the checkboxes, a name for the
        integrator. Returns (ok, message) and keeps the message in `messages[field]`."""
        ok, msg = self._controls.edit(field, value)
        self.messages[field] = Message(msg, error=not ok)
        return ok, msg

    def shown_value(self, field: str):
        """What the field's widget shows: the value Restart will use (text for the numeric fields)."""
        if field in BOOL_FIELDS or field == "integrator":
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
        """Start again with the pending edits (or exactly `params`); a recording goes on, into a new file."""
        recording = self.recording
        if recording:
            self.set_recording(False)
        self._controls.restart(params)
        self.paused = False
        self.status = Message()
        self.energy_history.clear()
        for field in EDIT_FIELDS:
            self.messages[field] = Message()  # pending marks are done; old errors are stale
        if recording:
            self.set_recording(True)

    # ------------------------------------------------------------------------------------------- run control
    def toggle_pause(self):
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

    @property
    def steps_per_frame(self) -> int | None:
        """The fixed steps per frame, or None for automatic."""
        return self._steps_per_frame

    @property
    def steps_per_frame_text(self) -> str:
        return "auto" if self.steps_per_frame is None else str(self.steps_per_frame)

    def steps_this_frame(self) -> int:
        if self.steps_per_frame is not None:
            return self.steps_per_frame
        by_budget = FRAME_BUDGET_S / max(self._step_cost, 1e-9)
        by_real_time = REAL_TIME_FRAME_S / self.sim.params.dt
        return max(1, int(min(by_budget, by_real_time)))

    def advance(self) -> int:
        """One frame's stepping (none while paused, one after `request_step`); returns the steps taken."""
        if self.paused and not self._step_requested:
            return 0
        steps = 1 if self.paused else self.steps_this_frame()
        self._step_requested = False
        t0 = time.perf_counter()
        try:
            self.sim.step(steps)
        except BlowUp as exc:
            self.paused = True
            self.status = Message(f"Paused: {exc}. Press Restart after changing them.", error=True)
            return 0
        # Timed apart from the recording (logged in end_frame), so recording does not shrink the auto steps.
        elapsed = time.perf_counter() - t0
        self._step_cost = 0.8 * self._step_cost + 0.2 * elapsed / steps
        self.steps_per_s = steps / max(elapsed, 1e-9)
        self.session.end_frame()
        return steps

    # ------------------------------------------------------------------------------------------- picking
    def press(self, col: float, row: float) -> int | None:
        """Pointer pressed at canvas pixel (col, row): pick the nearest particle within PICK_PIXELS of its disc."""
        v = self.view
        if not (0 <= col < v.size and 0 <= row < v.size):
            return None
        x, y = v.to_world(col, row)
        radius_px = PICK_PIXELS + disc_radius_px(self.sim.params, v)
        return self.sim.pick(x, y, radius=radius_px / v.scale)

    def move(self, col: float, row: float):
        """Pointer held at canvas pixel (col, row): the picked particle's spring pulls towards it."""
        if self.sim.picked is not None:
            self.sim.drag_to(*self.view.to_world(col, row))

    def release(self):
        if self.sim.picked is not None:
            self.sim.release()

    # ------------------------------------------------------------------------------------------- recording
    @property
    def recording(self) -> bool:
        return self.session.recording

    @property
    def recording_path(self):
        """The file being recorded to (None when streaming to a viewer or not recording)."""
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
            self.record_text = f"saved {recorder.path}" if recorder.path else "stopped"
        return self.recording

    # ------------------------------------------------------------------------------------------- read-outs
    def frame_shown(self, now: float | None = None):
        """Count a displayed frame, shown at `now` (perf_counter seconds; default: now)."""
        now = time.perf_counter() if now is None else now
        self.frames_shown += 1
        self._frame_times.append(now)
        if self.frames_shown == WARMUP_FRAMES:
            self._steady_start = (now, self.frames_shown)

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
        t0, f0 = self._steady_start
        wall = max(self._frame_times[-1] - t0, 1e-9)
        shown = self.frames_shown - f0
        return (f"{shown} frames after {f0} of warm-up in {wall:.2f} s: {shown / wall:.1f} frames/s with "
                f"{self.sim.n:,d} particles, {self.sim.steps} steps in all")

    def refresh_readouts(self) -> bool:
        """Every READOUT_EVERY-th frame (and the first two): sample the energy and rebuild `stats_lines`.
        Returns whether it did (the panel then copies them into its widgets)."""
        if self.frames_shown % READOUT_EVERY != 0 and self.frames_shown > 1:
            return False
        sim = self.sim
        e = sim.energy()
        self.energy_history.append((sim.time, e.total_plus_ledger, e.kinetic, e.potential + e.gravity))
        self.stats_lines = [
            f"FPS {self.fps:6.1f}    t = {sim.time:8.3f} s    frame {sim.frame}",
            f"particles {sim.n:,d}    steps/frame {self.steps_this_frame() if not self.paused else 0}",
            f"steps/s {self.steps_per_s:,.0f}    particle-steps/s {self.steps_per_s * sim.n:,.3g}",
            f"kinetic {e.kinetic:.4g}   potential {e.potential:.4g}   gravity {e.gravity:.4g}",
            f"spring {e.spring:.4g}   total {e.total:.5g}   + ledger {e.total_plus_ledger:.5g}",
            f"clamp hits {sim.clamp_hits:,d}   collisions {sim.collisions:,d}",
            f"picked {sim.picked if sim.picked is not None else '-'}" + ("   PAUSED" if self.paused else ""),
        ]
        return True

    def energy_series(self) -> dict[str, tuple[list, list]]:
        """For the plot: series name (ENERGY_SERIES) -> (times, values)."""
        times = [s[0] for s in self.energy_history]
        return {name: (times, [s[k] for s in self.energy_history]) for k, name in enumerate(ENERGY_SERIES, 1)}

    def close(self):
        """Stop recording (the file is complete)."""
        self.session.close()
