"""Long compiled calls that Ctrl-C and SIGTERM can stop: a call is cut into pieces of bounded wall time.

Contract.
- `StepClock` estimates the wall seconds one step takes from the calls measured so far (`observe(steps,
  seconds)`) and says how many steps fit in CHUNK_SECONDS (`piece()`); before any measurement, PROBE_STEPS.
- `DeferredSignals()` (a context manager): while it is open, SIGINT, SIGTERM and SIGHUP are recorded instead of
  acted on (`pending`; a signal set to be ignored, as under nohup, stays ignored); on exit the previous handlers are put back and each recorded signal is raised again, so
  it then does what it would have done (KeyboardInterrupt for Ctrl-C's default, a CLI's stop flag, the default
  termination), with the state at a complete step. Off the main thread (where handlers cannot be set) it records
  nothing and the signals keep their handlers. `ctrl_c_raises()`: whether SIGINT has Python's default handler.

Why pieces and not a flag the kernel polls: a signal reaches Python only between bytecodes, so a compiled call
of 10^9 steps used to hold Ctrl-C until it returned. Cutting the call costs one dispatch (~25 us) per piece of
CHUNK_SECONDS (0.1 s): 0.03% (`particle-lab bench` shows it); the kernels stay free of shared flags, and a call
cut at a piece boundary continues bit for bit (tests/test_faults.py).
"""

from __future__ import annotations

import math
import signal
import threading

try:  # the C module under `signal`: its functions without the enum wrappers (below)
    import _signal as _handlers
except ImportError:  # not CPython
    _handlers = signal

CHUNK_SECONDS = 0.1
PROBE_STEPS = 16
# As plain numbers: what `_signal` takes and gives back
SIGNALS = tuple(int(s) for s in (getattr(signal, name, None) for name in ("SIGINT", "SIGTERM", "SIGHUP")) if s)


class StepClock:
    def __init__(self, chunk_seconds: float = CHUNK_SECONDS):
        self.chunk_seconds = chunk_seconds  # inf: never cut (the bench's comparison)
        self.seconds_per_step = None

    def observe(self, steps: int, seconds: float):
        if steps > 0 and seconds > 0:
            self.seconds_per_step = seconds / steps

    def piece(self) -> int:
        if not math.isfinite(self.chunk_seconds):
            return 2**62
        if self.seconds_per_step is None:
            return PROBE_STEPS
        return max(1, int(self.chunk_seconds / self.seconds_per_step))


def ctrl_c_raises() -> bool:
    """Whether Ctrl-C would raise KeyboardInterrupt now (Python's default SIGINT handler is installed)."""
    return _handlers.getsignal(int(signal.SIGINT)) is signal.default_int_handler


class DeferredSignals:
    # Set and put back through `_signal`: `signal.getsignal` and `signal.signal` look a Python handler up among
    # the Handlers enum's values and catch the miss, which made a step call's deferral 85 us of its 1.25 ms at
    # 1k particles (10 steps); the same calls without the wrappers take about 5 us.
    def __init__(self):
        self.pending: list[int] = []
        self._previous = {}

    def _record(self, signum, frame):
        self.pending.append(signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                previous = _handlers.getsignal(s)
                if previous is None or previous == signal.SIG_IGN:  # not set from Python, or ignored (nohup):
                    continue                                         # left alone
                _handlers.signal(s, self._record)
                self._previous[s] = previous
        return self

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            try:
                _handlers.signal(s, handler)
            except (TypeError, ValueError, OSError):
                _handlers.signal(s, signal.SIG_DFL)
        # Each once; SIGINT last, since its default handler raises (and a SIGTERM after it would be lost).
        for s in sorted(dict.fromkeys(self.pending), key=lambda s: s == signal.SIGINT):
            signal.raise_signal(s)
        return False
