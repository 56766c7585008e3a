"""CPU time of this process's threads: what a recording's own threads (Rerun's file writer, batcher, streams) cost.

Contract. `thread_seconds()` is {thread id: CPU seconds it has run} for every thread of the process (Linux:
/proc/self/task/*/schedstat, nanoseconds; {} where there is none). `started_threads(before)` is the ids of the
threads started since `before` (a set of ids) that carry a name of their own: Rerun names its threads, while
numba's workers, started on a first parallel call, keep the process's name. `ThreadClock(ids)`: `seconds()` is
the CPU time those threads ran since the clock was made (a thread that ended is left out, with what it ran).
Why: Rerun encodes, compresses and writes on its own threads, which on a machine whose cores the steps keep busy
take their time from the steps (at 1k particles the file writer ran 86-114 us a frame, 7-9% of the stepping), and
a wall clock on the logging thread does not see them.
"""

from __future__ import annotations

import os
import threading


def thread_seconds() -> dict[str, float]:
    out = {}
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                out[tid] = int(f.read().split()[0]) * 1e-9
        except (OSError, ValueError, IndexError):
            pass
    return out


def _name(tid: str) -> str | None:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return None


def started_threads(before: set) -> set:
    own = _name(str(threading.get_native_id()))
    return {tid for tid in set(thread_seconds()) - before if _name(tid) not in (None, own)}


class ThreadClock:
    def __init__(self, tids):
        self.tids = frozenset(tids)
        now = thread_seconds()
        self._start = {tid: now[tid] for tid in self.tids if tid in now}

    def seconds(self) -> float:
        if not self._start:
            return 0.0
        now = thread_seconds()
        return sum(now[tid] - t0 for tid, t0 in self._start.items() if tid in now)
