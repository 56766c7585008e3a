"""The recorder's per-particle frames, buffered in preallocated slabs and sent to Rerun as columns.

Contract. `ParticleSlabs(n, max_arrows, capacity)` holds up to `capacity` frames of `world/particles` (positions
float32 and packed 0xRRGGBBAA colours) and `world/forces` (Arrows2D: origins and vectors, every `stride`-th
particle, at most `max_arrows`) for a run of `n` particles. `add(sim, frame, time, show_partition, speed_scale,
cells)` fills the next frame in place: the positions and the colours (lab.palette.packed_colors) and the arrows,
each in one compiled pass: the force scaled by r0^2 / lambda and clipped at 2 r0, so one clamped pair does not
hide the rest. `full` says the slabs hold `capacity` frames; `flush(rec)` sends what they hold (two
`send_columns` calls, on the timelines `frame` and `sim_time`) and empties them; `nbytes` is a frame's size.
A flush hands its arrays to Rerun, which reads them later on its own threads, and allocates new ones.
`capacity_for(n, max_arrows, nbytes)` is the number of frames that fit in `nbytes` (at least 1).
Why: at 1,000 particles a frame's steps take well under a millisecond, and each numpy operation or Rerun call per
frame costs microseconds of Python; here a frame costs two compiled calls, and Rerun one call per batch.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numba import njit

from sim.kernel_cache import use_source_keyed_cache

from .columns import component_columns, time_indexes
from .palette import packed_colors

use_source_keyed_cache()  # before the kernels below are defined (sim.kernel_cache)

ARROW_CLIP = 2.0  # arrows longer than this many r0 are drawn this long


@njit(cache=True)
def _pack_arrows(pos, force, stride, scale, clip, origins, vectors):
    clip2 = clip * clip
    for a in range(origins.shape[0]):
        k = a * stride
        vx = force[k, 0] * scale
        vy = force[k, 1] * scale
        length2 = vx * vx + vy * vy
        if length2 > clip2:
            shrink = clip / np.sqrt(length2)
            vx *= shrink
            vy *= shrink
        origins[a, 0] = pos[k, 0]
        origins[a, 1] = pos[k, 1]
        vectors[a, 0] = vx
        vectors[a, 1] = vy


def arrow_stride(n: int, max_arrows: int) -> int:
    return max(1, -(-n // max_arrows))


def capacity_for(n: int, max_arrows: int, nbytes: int) -> int:
    arrows = -(-n // arrow_stride(n, max_arrows))
    return max(1, int(nbytes) // (12 * n + 16 * arrows))


class ParticleSlabs:
    def __init__(self, n: int, max_arrows: int, capacity: int):
        self.n = int(n)
        self.stride = arrow_stride(self.n, max_arrows)
        self.arrows = len(range(0, self.n, self.stride))
        self.capacity = int(capacity)
        self.nbytes = 12 * self.n + 16 * self.arrows
        self._allocate()

    def _allocate(self):
        # Fresh arrays after every flush: Rerun may still be reading the sent ones on its own threads.
        self.positions = np.empty((self.capacity, self.n, 2), np.float32)
        self.colors = np.empty((self.capacity, self.n), np.uint32)
        self.origins = np.empty((self.capacity, self.arrows, 2), np.float32)
        self.vectors = np.empty((self.capacity, self.arrows, 2), np.float32)
        self.frames: list[int] = []
        self.times: list[float] = []

    @property
    def full(self) -> bool:
        return len(self.frames) >= self.capacity

    def add(self, sim, frame: int, time: float, show_partition: bool, speed_scale: float, cells=None):
        k = len(self.frames)
        self.positions[k] = sim.pos
        packed_colors(sim, show_partition, speed_scale, self.colors[k], cells)
        r0 = sim.params.spacing
        _pack_arrows(sim.pos, sim.force, self.stride, r0 * r0 / max(sim.params.lambda_, 1e-12), ARROW_CLIP * r0,
                     self.origins[k], self.vectors[k])
        self.frames.append(frame)
        self.times.append(time)

    def flush(self, rec):
        k = len(self.frames)
        if k == 0:
            return
        indexes = time_indexes(self.frames, self.times)
        rec.send_columns("world/particles", indexes=indexes, columns=component_columns(rr.Points2D.columns, {
            "positions": self.positions[:k].reshape(-1, 2), "colors": self.colors[:k].reshape(-1)}, [self.n] * k))
        rec.send_columns("world/forces", indexes=indexes, columns=component_columns(rr.Arrows2D.columns, {
            "origins": self.origins[:k].reshape(-1, 2), "vectors": self.vectors[:k].reshape(-1, 2)},
            [self.arrows] * k))
        self._allocate()
