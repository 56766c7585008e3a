"""What would stepping several frames in one compiled call make of a recording's cost? A lead for issue #19 at 1k.

Usage: python benchmarks/frames_per_call.py [--sizes 1024,10000] [--per-call 1,50] [--blocks 12] [--seconds 0.4]

Today a frame is one compiled call (`Simulation.step`: about 220 us of Python around the kernel at 1k particles),
and the recorder packs the frame after the call has returned (lab.frame_slabs), when what the steps touched has
gone cold. Here `--per-call` frames of 10 steps run in one compiled call: `sim.fast_path.advance_verlet_sorted`
once a frame, straight from a kernel (none of `Simulation.step`'s Python), and, in the run that records, the last
force pass of each frame takes the pair sums and the recorder's packing pass (`lab.frame_slabs.
_pack_speed_frame`) runs inside the call after each frame, into the slabs that go to a file recording as the
recorder sends them (ParticleSlabs.flush, Rerun's threads writing). The run without a recording and the one with
it take turns in blocks of about `--seconds` of stepping, in one process (the order alternating), each block of
the recording ending when Rerun has written what it was sent; printed: each run's time a frame and the overhead
(with - without) / without, over all blocks, with its blocks' quartiles.

Left out, so the figure is a floor of the design, not its cost: each frame's own statistics and ledger, the
contacts, blow-up and signal handling, the thermostat, the frame's scalars (the sums are taken; no rows are sent)
and the state's keyframes. An experiment: the lab does not step this way, and the figures depend on the machine
and its load.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import statistics
import tempfile
import time

import numba
import numpy as np
from numba import njit

from lab.frame_slabs import ParticleSlabs, _pack_speed_frame, capacity_for, frame_scales
from lab.palette import SPEED_CLASS
from lab.recorder import SLAB_BYTES, Recorder
from sim import Params, Simulation
from sim.engine import NO_BATH
from sim.fast_path import advance_verlet_sorted
from sim.ledger import new_call_stats

STEPS_PER_FRAME = 10


@njit
def run_frames(s, ws, p, bath, frames, steps, stats, record, k0, inv_scale2, table, stride, scale, clip, positions,
               classes, origins, vectors, sums_out):
    """`frames` frames of `steps` steps; with `record`, each frame's pair sums and its packing into slab rows
    k0.. (the state's sums into sums_out)."""
    for f in range(frames):
        advance_verlet_sorted(s, ws, p, bath, steps, stats, record)
        if record:
            sums = _pack_speed_frame(s.pos, s.vel, s.force, inv_scale2, table, stride, scale, clip, k0 + f,
                                     positions, classes, origins, vectors, -1)
            sums_out[f, 0] = sums[0]
            sums_out[f, 1] = sums[1]
            sums_out[f, 2] = stats[0]["pair_energy"]
            sums_out[f, 3] = stats[0]["pair_virial"]


class Run:
    def __init__(self, grid_size: int, record: bool, folder: pathlib.Path):
        self.sim = Simulation(Params(grid_size=grid_size, obstacles_on=False))
        self.sim.step(2)  # the list built, the forces current
        self.record = record
        self.recorder = Recorder(self.sim, path=folder / f"run-{record}.rrd") if record else None
        n = self.sim.n
        self.slabs = ParticleSlabs(n, 2000, capacity_for(n, 2000, SLAB_BYTES))
        self.scales = frame_scales(self.sim.params)
        self.frame = 0

    def frames(self, count: int, per_call: int):
        e = self.sim._engine
        stats = new_call_stats()
        arrow_scale, clip, v2_scale = self.scales
        sl = self.slabs
        done = 0
        while done < count:
            k = len(sl.frames)
            calls = min(per_call, count - done, sl.capacity - k)
            sums = np.empty((calls, 4))
            run_frames(e.state, e.ws, self.sim.step_params(), NO_BATH, calls, STEPS_PER_FRAME, stats, self.record, k,
                       v2_scale, SPEED_CLASS, sl.stride, arrow_scale, clip, sl.positions, sl.classes, sl.origins,
                       sl.vectors, sums)
            if self.record:
                sl.frames.extend(range(self.frame, self.frame + calls))
                sl.times.extend([0.001 * f for f in range(self.frame, self.frame + calls)])
                if sl.full:
                    sl.flush(self.recorder.rec)
            self.frame += calls
            done += calls

    def wait(self):
        if self.record:
            self.recorder.rec.flush(timeout_sec=60.0)

    def close(self):
        if self.record:
            self.slabs.flush(self.recorder.rec)
            self.recorder.close()


def measure(n: int, per_call: int, blocks: int, seconds: float, folder: pathlib.Path) -> dict:
    grid = max(1, int(round(math.sqrt(n))))
    runs = {"off": Run(grid, False, folder), "on": Run(grid, True, folder)}
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for run in runs.values():  # compiled, and the first flushes' fresh memory touched, before the clock starts
        run.frames(2 * per_call, per_call)
        run.wait()
    t0 = time.perf_counter()
    runs["off"].frames(per_call, per_call)
    per_frame = (time.perf_counter() - t0) / per_call
    block_frames = max(per_call, int(seconds / per_frame) // per_call * per_call)
    times = {name: [] for name in runs}
    for b in range(blocks):
        for name in (("off", "on") if b % 2 == 0 else ("on", "off")):
            run = runs[name]
            t0 = time.perf_counter()
            run.frames(block_frames, per_call)
            run.wait()
            times[name].append(time.perf_counter() - t0)
    for run in runs.values():
        run.close()
    off, on = sum(times["off"]), sum(times["on"])
    blocks_overhead = [a / b - 1.0 for a, b in zip(times["on"], times["off"])]
    frames = blocks * block_frames
    return {"particles": runs["off"].sim.n, "per_call": per_call, "frames": frames,
            "off_us_per_frame": off / frames * 1e6, "on_us_per_frame": on / frames * 1e6,
            "overhead": on / off - 1.0, "block_quartiles": statistics.quantiles(blocks_overhead)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1024,10000")
    parser.add_argument("--per-call", default="1,50")
    parser.add_argument("--blocks", type=int, default=12)
    parser.add_argument("--seconds", type=float, default=0.4)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            for k in (int(s) for s in args.per_call.split(",")):
                r = measure(n, k, args.blocks, args.seconds, pathlib.Path(tmp))
                q = ", ".join(f"{100 * x:.1f}" for x in r["block_quartiles"])
                print(f"{r['particles']:>7,} particles, {k:>3} frames a call: without {r['off_us_per_frame']:8.1f} us a "
                      f"frame, recording {r['on_us_per_frame']:8.1f}: overhead {100 * r['overhead']:5.1f}% "
                      f"(blocks' quartiles {q}; {r['frames']} frames)", flush=True)


if __name__ == "__main__":
    main()
