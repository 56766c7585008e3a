"""How many threads an uncapped step call runs on: numba's whole pool, or one while that is faster (a busy machine).

Contract. `ThreadChoice(pool)` for a simulation whose step calls would run on `pool` threads (sim.engine.
step_threads). `threads()` is the count for the next call: the one in use, or, once PROBE_SECONDS of stepping
(and PROBE_CALLS of its calls) have passed since the last probe, the other (a probe: one call).
`observe(threads, steps, seconds)` takes each call's (or piece's) wall time: the count in use keeps its seconds a
step over its last WINDOW calls; a probe of one thread that took less than MARGIN times their least, or a probe of
the pool that took less, becomes the count in use. With a pool of one there is nothing to choose (`threads()` is
1). Which count runs never changes a result: a call on fewer threads computes the same bits (sim.engine).

Why: a parallel loop waits at its end for every thread of the pool, so when another process holds a core, each
loop waits for a thread the kernel has not scheduled. On this 2-core machine, with one core kept busy by another
process, a step call of 10 steps took 3.99 ms at 1,024 particles on two threads and 1.73 on one, 34.2 and 14.7 ms
at 10k; with both cores busy, 306 ms on two threads at 400 particles against 2.9 on one. On a quiet machine the
pool is faster (1.04 against 1.57 ms at 1,024, 8.72 against 10.96 at 10k), so the choice is measured, not assumed
(`python benchmarks/wait_policy.py`: the pool, one thread and this choice in turn, quiet and busy).
"""

from __future__ import annotations

import collections

PROBE_SECONDS = 2.0  # of stepping between two probes of the other count
MARGIN = 0.67        # one thread is taken when a probe's seconds a step are below this times the pool's (the pool
# back as soon as a probe of it is faster): a clear gain, not a noisy call, as this VM's speed swings by tens of
# percent from one second to the next; a busy core makes one thread 2.3 times faster at 1k and 10k
WINDOW = 5           # the count in use's seconds a step: the least of its last this many calls (a first call,
# which builds the list and warms the caches, took tens of times longer a step: in a running mean it made the
# pool look slow for the next tens of calls, and `bench` at 10k ran a quarter slower on one thread)
SMOOTHING = 0.2      # the weight of a call in the running mean of the count in use's calls' wall time
PROBE_CALLS = 20     # ...and at least this many of its calls' mean length: a probe of one thread costs at most a
# few percent of the stepping where a call is long (a million particles: 0.1-0.3 s a call or piece)


class ThreadChoice:
    def __init__(self, pool: int):
        self.pool = int(pool)
        self.current = self.pool
        self.recent = collections.deque(maxlen=WINDOW)  # the count in use's last calls' seconds a step
        self.call_seconds = 0.0  # ...and of its calls' wall time
        self.since_probe = 0.0
        self.switches = 0

    @property
    def other(self) -> int:
        return 1 if self.current == self.pool else self.pool

    def threads(self) -> int:
        if self.pool <= 1:
            return 1
        due = bool(self.recent) and self.since_probe >= max(PROBE_SECONDS, PROBE_CALLS * self.call_seconds)
        return self.other if due else self.current

    def observe(self, threads: int, steps: int, seconds: float):
        if self.pool <= 1 or steps <= 0 or seconds <= 0.0:
            return
        per_step = seconds / steps
        if threads == self.current:
            first = not self.recent
            self.recent.append(per_step)
            self.call_seconds = seconds if first else (1.0 - SMOOTHING) * self.call_seconds + SMOOTHING * seconds
            self.since_probe += seconds
            return
        self.since_probe = 0.0  # a probe of the other count
        if per_step < (MARGIN if threads == 1 else 1.0) * min(self.recent):
            self.current = threads
            self.recent.clear()
            self.recent.append(per_step)
            self.switches += 1
