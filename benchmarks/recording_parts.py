"""Where a recording's cost goes, part by part: the same run with more of the recorder's frame switched on at each
row, interleaved in one process. A lead for issue #19 at 1k particles.

    python benchmarks/recording_parts.py [--sizes 1024] [--frames 300] [--blocks 14]

One simulation (the bench scene of `bench --recording`: the seed's block, obstacles off) is driven by one
`lab.session.Session` per row, as `bench --recording` drives its three, 10 steps a frame, the rows taking turns
in `--blocks` blocks of `--frames` frames (the order rotating every block); each row's recording (full state on,
no budget) drains at the end of its block. The rows, each what the one before it does and more:

- off: no recording;
- plumbing: a recorder whose frame is only the budget's bookkeeping (Recorder.should_log) and the session's;
- reading: and the frame's `sim.reading()` block (the state compared with the call's end once);
- packing: and the particles' and forces' packing into the slabs (lab.frame_slabs; the state's sums with it);
- no_scalars: the whole frame, nothing handed to Rerun, and the scalars' row not computed (Simulation.
  frame_scalars, the energy terms, T and the pressures, gives one row of constants), so the step calls take no
  pair sums either (nobody asks for them);
- unsent: the whole frame, nothing handed to Rerun (send_columns does nothing: no encoding, no writing);
- on: the recording as the lab makes it.

Printed: each row's mean time a frame, its overhead on `off` over all blocks and the median of its blocks', and
what it adds to the row before. The rows between `off` and `on` replace the recorder's log_frame or its Rerun
stream (recorder.rec), and no_scalars the simulation's frame_scalars while its blocks run, so their files are not
recordings to keep; the figures are of this machine at its load of the moment: compare rows of one run.

What it found on this 2-core machine (2026-12-22, 21 blocks a size): at 1,024 particles (588 us a frame without
a recording) 19.6% in all: the plumbing -0.1 points, the reading block 1.3, the packing 2.5, the rest of the
frame's Python but the scalars (the state log, the contacts, the partition's check, the column buffers, the flush
checks) 6.1, the scalars' row with the pair sums it asks of the force pass 5.0, Rerun's encoding and writing 4.8;
at 10k (3.6 ms a frame) 14.3%: -1.4, -0.3, 2.4, 5.5, 4.6 and 3.6 (the negative ones the machine's noise).
Earlier runs of the same rows by hand, at 425 and 605 us a frame: 24.3 and 16.3% without Rerun's sending, Rerun's
7.0; without the scalars' row 9.5% less, without the state log 5.4, the contacts 3.5, the partition's check 2.9.
The summed force pass alone costs 11-26 us a frame more than a plain one (35-41%; one pass in ten steps), and
taking the energy from the force's own x^3 (one division a pair, not two) did not change that. The pieces cost
4-5 times as much in the run as in a loop of their own (frame_scalars 2.6 us there, 11-35 here; the packing 9
against 25-54): the steps between two frames leave the caches to their own data, and the state in the cores'
caches that wrote it.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import statistics
import tempfile
import time

from lab.bench import timed_block
from lab.session import Session
from sim import Params, Simulation

STEPS_PER_FRAME = 10
ROWS = ("off", "plumbing", "reading", "packing", "no_scalars", "unsent", "on")


class Unsent:
    """A recording stream that takes the columns and sends nothing (everything else passes through)."""

    def __init__(self, rec):
        self._rec = rec

    def send_columns(self, *args, **kwargs):
        pass

    def __getattr__(self, name):
        return getattr(self._rec, name)


def _partial_frame(recorder, row: str):
    """`recorder`'s log_frame for the rows that do part of a frame: the budget's bookkeeping (plumbing), and the
    reading block (reading), and the slabs' packing (packing)."""
    def log_frame(sim, fps=None, particle_steps_per_s=None, force=False):
        recorder.should_log()
        if row != "plumbing":
            with sim.reading():
                if row == "packing":
                    slabs = recorder._slabs
                    slabs.add(sim, sim.frame, sim.time)
                    slabs.frames.clear()  # packed, never sent: the same slab row every frame
                    slabs.times.clear()
        recorder._last_wall = time.perf_counter()
        return row != "plumbing"
    return log_frame


class Rows:
    def __init__(self, grid_size: int, folder: pathlib.Path):
        self.sim = sim = Simulation(Params(grid_size=grid_size, obstacles_on=False))
        sim.step(1)
        self.sessions = {}
        for row in ROWS:
            session = self.sessions[row] = Session(sim)
            if row == "off":
                continue
            recorder = session.start_recording(path=folder / f"{row}.rrd", budget=None, full_state=True)
            recorder.drain()
            if row in ("plumbing", "reading", "packing"):
                recorder.log_frame = _partial_frame(recorder, row)
            elif row in ("no_scalars", "unsent"):
                recorder.rec = Unsent(recorder.rec)
        self.constant_scalars = sim.frame_scalars()

    def _scalars_for(self, row):
        # An instance attribute shadows the method for the no_scalars row only (frame_scalars is the simulation's)
        if row == "no_scalars":
            self.sim.frame_scalars = lambda sums=None: self.constant_scalars
        else:
            self.sim.__dict__.pop("frame_scalars", None)

    def run(self, row, frames: int) -> float:
        self._scalars_for(row)
        return timed_block(self.sessions[row], frames, STEPS_PER_FRAME)

    def close(self):
        self._scalars_for("on")
        for session in self.sessions.values():
            session.close()


def measure(n: int, frames: int, blocks: int, folder: pathlib.Path) -> dict:
    rows = Rows(max(1, round(math.sqrt(n))), folder)
    for row in ROWS:  # each row's own first frames (its caches, the recorder's first flushes) before the clock
        rows.run(row, 50)
    times = {row: [] for row in ROWS}
    for block in range(blocks):
        k = block % len(ROWS)
        for row in ROWS[k:] + ROWS[:k]:
            times[row].append(rows.run(row, frames) / frames)
    rows.close()
    return {"particles": rows.sim.n, "times": times}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1024")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--blocks", type=int, default=2 * len(ROWS))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            result = measure(n, args.frames, args.blocks, pathlib.Path(tmp))
            times = result["times"]
            off = times["off"]
            print(f"{result['particles']:,} particles, {args.blocks} blocks of {args.frames} frames "
                  f"({STEPS_PER_FRAME} steps a frame):")
            before = None
            for row in ROWS:
                mean = sum(times[row]) / len(times[row])
                overhead = sum(times[row]) / sum(off) - 1.0
                median = statistics.median(t / o - 1.0 for t, o in zip(times[row], off))
                added = "" if before is None else f"  adds {100 * (overhead - before):5.1f}%"
                print(f"  {row:11s} {mean * 1e6:8.1f} us a frame  overhead {100 * overhead:5.1f}% "
                      f"(blocks' median {100 * median:5.1f}%){added}")
                before = overhead


if __name__ == "__main__":
    main()
