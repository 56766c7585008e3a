"""Rewind: the last seconds of a run as a ring buffer of whole states, with a stated bound on its memory.

Contract. `History(seconds=SECONDS, max_bytes=MAX_BYTES)` keeps states (`sim.snapshot.RunState`, from
`Simulation.capture()`) spread over the last `seconds` of running time (wall time between offers, a gap longer
than MAX_GAP, such as a pause, counted as MAX_GAP: the states before a pause are still there after it): `offer(sim)` captures one when the previous
is at least `seconds / capacity` old, and drops the oldest when full or older than `seconds`. The capacity is as many states as fit in
`max_bytes` (at most MAX_STATES): a state costs about 72 bytes a particle on the neighbour-list path (positions,
velocities, forces, the slot order and build positions), so 100 particles keep MAX_STATES states (2 MB) and a
million keep two (150 MB); a state larger than the bound is not kept at all (`capacity` 0, `why_off` says so).
`nbytes` is the memory the states hold, never more than `max_bytes`. `at(i)` is state i (0 the oldest),
`truncate_after(i)` drops the states newer than i (Resume from a scrubbed state: what came after it is gone, as
with an editor's undo), `clear()` empties it (restart, a new scene, a load).
"""

from __future__ import annotations

import collections
import time

SECONDS = 5.0
MAX_BYTES = 200_000_000
MAX_STATES = 300  # 60 a second over SECONDS: a state per frame at 60 fps for small scenes
MAX_GAP = 0.25    # s: the most that one gap between offers adds to the running time


class History:
    def __init__(self, seconds: float = SECONDS, max_bytes: int = MAX_BYTES, clock=time.perf_counter):
        self.seconds = seconds
        self.max_bytes = int(max_bytes)
        self._clock = clock
        self._states: collections.deque = collections.deque()
        self._times: collections.deque = collections.deque()
        self.state_bytes = 0
        self._running = 0.0     # running time: what states' ages are measured in
        self._last_wall = None  # the wall time of the last offer
        self.capacity = MAX_STATES
        self.why_off = ""

    def __len__(self) -> int:
        return len(self._states)

    @property
    def nbytes(self) -> int:
        return sum(s.nbytes for s in self._states)

    def _fit(self, state_bytes: int):
        self.state_bytes = state_bytes
        self.capacity = max(0, min(MAX_STATES, self.max_bytes // max(state_bytes, 1)))
        self.why_off = "" if self.capacity else (
            f"rewind off: one state ({state_bytes / 1e6:.0f} MB) is more than its {self.max_bytes / 1e6:.0f} MB")

    def offer(self, sim, now: float | None = None) -> bool:
        """Capture `sim` if a state is due (see module); returns whether it did."""
        wall = self._clock() if now is None else now
        interval = self.seconds / max(self.capacity, 1)
        resumed = self._last_wall is None and bool(self._times)  # the first offer after a resume: taken
        if self._last_wall is not None:
            self._running += min(max(wall - self._last_wall, 0.0), MAX_GAP)
        elif resumed:
            self._running += interval  # one interval after the state resumed from
        self._last_wall = wall
        now = self._running
        if self.capacity == 0:
            return False
        if self._times and not resumed and now - self._times[-1] < interval:
            return False
        state = sim.capture()
        if state.nbytes != self.state_bytes:
            self._fit(state.nbytes)
            if self.capacity == 0:
                self.clear()
                return False
        self._states.append(state)
        self._times.append(now)
        while (len(self._states) > self.capacity or self.nbytes > self.max_bytes
               or now - self._times[0] > self.seconds):
            self._states.popleft()
            self._times.popleft()
        return True

    def at(self, index: int):
        return self._states[index]

    def age(self, index: int) -> float:
        """Running seconds from state `index` to the newest."""
        return self._times[-1] - self._times[index]

    def truncate_after(self, index: int):
        """Drop the states after `index`; running time goes on from state `index`'s."""
        while len(self._states) > index + 1:
            self._states.pop()
            self._times.pop()
        if self._times:
            self._running = self._times[-1]
        self._last_wall = None

    def clear(self):
        self._states.clear()
        self._times.clear()
        self._last_wall = None
