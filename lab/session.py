"""One run of the lab: a simulation, the recording that follows it (if any), and the hook that ends each frame.

Contract. `Session(sim)` owns `sim` and at most one `Recorder` at a time. `start_recording(path=..., spawn=...,
connect=..., max_arrows=..., budget=..., full_state=...)` opens a Recorder on this simulation (the arguments are Recorder's) and
logs the current state as the recording's first frame; if the recorder cannot start, the exception propagates
and the session stays without one. `advance_frame(steps)` steps the simulation and ends the frame;
`end_frame()` ends a frame that the caller stepped itself (in pieces, as `run --verify` does, through `step`).
`step(steps, count_frame=True)` is `sim.step`, but while recording on a machine whose every core the steps use,
a call runs on one thread fewer when Rerun's threads have more left to write of what the recorder sent
(Recorder.writer_busy_seconds) than the call is expected to take (the last uncapped call's time a step): the
same bits. Why: a step on every core waits at each parallel loop for the core the writer holds. At 1k particles
on two cores the 20 frames after a flush stepped 11.3 ms slower than 20 frames away from one on two threads, 4.7
on one; over whole runs, a frame took 1.5-8.7% less time with the cap (four runs, the cap on or off by turns
from one send to the next), about the same at 10k (+0.7%).
Ending a frame measures `fps` and `particle_steps_per_s` from the wall time since the previous frame ended (or
since recording started) and, while recording, logs the frame with them (the Recorder's budget decides whether
it is written).
A BlowUp from the step propagates before the frame is ended, so a failed frame is never logged.
`stop_recording()` closes the recorder (a complete file) and returns it; `close()` (also the context manager's
exit) does the same, which is what `particle-lab run` relies on after Ctrl-C or SIGTERM. A recorder whose sink
fails (lab.recorder: a full disk, a viewer gone) is stopped at the end of that frame, and `recording_failure`
keeps its one line; the simulation goes on.

`particle-lab run`, the panel and `bench --recording` all drive their simulation through a Session, so a recording
made by any of them holds the same data.
"""

from __future__ import annotations

import os
import time

from sim import Simulation

try:
    CORES = len(os.sched_getaffinity(0))  # the cores this process may run on
except (AttributeError, OSError):
    CORES = os.cpu_count() or 1


class Session:
    def __init__(self, sim: Simulation, clock=time.perf_counter):
        self.sim = sim
        self.recorder = None
        self.recording_failure = None   # why the last recording stopped early (one line), if it did
        self.fps = 0.0                  # of the last frame, from wall time
        self.particle_steps_per_s = 0.0  # of the last frame, from wall time
        self._clock = clock
        self._seconds_per_step = None  # of the last step call that ran on every thread (None: none yet)
        self._restart_clock()

    @property
    def recording(self) -> bool:
        return self.recorder is not None

    def start_recording(self, path=None, spawn: bool = False, connect: str | None = None, max_arrows: int = 2000,
                        budget: float | None = None, full_state: bool = True, flush_timeout: float | None = None):
        """Open a Recorder (see lab.recorder) and log the current state as its first frame; return it."""
        if self.recorder is not None:
            raise RuntimeError("already recording; stop_recording() first")
        from .recorder import FLUSH_TIMEOUT, Recorder  # Rerun loads only when a recording is asked for
        recorder = Recorder(self.sim, path=path, spawn=spawn, connect=connect, max_arrows=max_arrows, budget=budget,
                            full_state=full_state, flush_timeout=flush_timeout or FLUSH_TIMEOUT)
        self.recording_failure = None
        try:
            recorder.log_frame(self.sim, force=True)
        except BaseException:
            recorder.abandon()  # no first frame: no file left under any name
            raise
        self.recorder = recorder
        self._restart_clock()
        return recorder

    def stop_recording(self):
        """Close the recording, if there is one, and return its Recorder (for its path and logged frames);
        a sink that failed on close leaves its line in `recording_failure`."""
        recorder, self.recorder = self.recorder, None
        if recorder is not None:
            recorder.close()
            self.recording_failure = recorder.failure or self.recording_failure
        return recorder

    def advance_frame(self, steps: int):
        """Step `steps` time steps as one frame and end it; returns the step's StepStats."""
        stats = self.step(steps)
        self.end_frame()
        return stats

    def step(self, steps: int, count_frame: bool = True):
        """`sim.step(steps, count_frame)`, on one thread fewer while the recording's writer is busy (see module)."""
        threads = None
        uncapped = self.sim.step_threads
        if (self.recorder is not None and self._seconds_per_step is not None and 1 < uncapped
                and CORES <= uncapped and self.recorder.writer_busy_seconds() >= self._seconds_per_step * steps):
            threads = uncapped - 1
        t0 = time.perf_counter()
        stats = self.sim.step(steps, count_frame=count_frame, threads=threads)
        if threads is None and stats.steps > 0:
            self._seconds_per_step = (time.perf_counter() - t0) / stats.steps
        return stats

    def end_frame(self):
        now = self._clock()
        elapsed = max(now - self._last_wall, 1e-9)
        self.fps = 1.0 / elapsed
        steps = self.sim.steps - self._last_steps
        if steps < 0:  # the simulation was restarted since the last frame: its step counter began again at 0
            steps = self.sim.steps
        self.particle_steps_per_s = self.sim.n * steps / elapsed
        self._last_wall, self._last_steps = now, self.sim.steps
        if self.recorder is not None:
            self.recorder.log_frame(self.sim, fps=self.fps, particle_steps_per_s=self.particle_steps_per_s)
            if self.recorder.failure:  # the sink failed (disk, viewer): the run goes on without it
                self.recording_failure = self.recorder.failure
                self.stop_recording()

    def _restart_clock(self):
        self._last_wall = self._clock()
        self._last_steps = self.sim.steps

    def close(self):
        self.stop_recording()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
