"""The recorder's per-particle frames, buffered in preallocated slabs and sent to Rerun as columns.

Contract. `ParticleSlabs(n, max_arrows, capacity)` holds up to `capacity` frames of `world/particles` (positions
float32 and colours as uint16 class ids of lab.palette.CLASS_COLORS, which the recorder logs as the entity's
AnnotationContext) and `world/forces` (Arrows2D: origins and vectors, every `stride`-th particle, at most
`max_arrows`; with an arrow for every particle the origins sent are the positions' own slab) for a run of `n`
particles. `add(sim, frame, time, cells)` fills the next frame in
place from `sim` and its params: the positions and the colours (lab.palette.particle_classes: by cell with show
partition, `cells` the particles' cells if the caller has them) and the arrows, in one compiled pass for the usual
frame (coloured by speed): the force scaled by r0^2 / lambda and clipped at 2 r0, so one clamped pair does not
hide the rest. It returns sim.ledger.state_sums of the state it packed, taken in the same call (what
sim.Simulation.frame_scalars takes besides the pair sums). `full` says the slabs hold `capacity` frames; `flush(rec)`
sends what they hold (`world/particles`, then `world/forces`, each in calls of about SEND_BYTES: lab.columns.
frame_sends, on the timelines `frame` and `sim_time`) and empties them (`sends()`: those calls built, not sent);
`nbytes` is a frame's size.
A flush hands its arrays to Rerun, which reads them on its own threads, then packs into a set Rerun has let
go of (no view of it left) or into new ones.
`frame_scales(params)` gives the arrows' scale and clip and the colours' lookup scale that packing uses.
`capacity_for(n, max_arrows, nbytes)` is the number of frames of `frame_bytes(n, max_arrows)` that fit in
`nbytes` (at least 1).
`ContactSlabs()` does the same for `world/collisions`: `add(hits, frame, time, r0)` packs, in one compiled pass
over a step call's per-particle hits (sim.Simulation.hits), the frame's contacts (float32 points), their particle
and obstacle ids and their normals (scaled to r0) after the frames already held, growing its arrays when a frame
needs more room, and returns how many there were; a frame with none keeps nothing. `sends()` builds the calls
that send them and empties it (three sends: points, ids under the key `world/collisions:ids`,
`world/collisions/normals`), for the recorder's flush.
Why: at 1,000 particles a frame's steps take well under a millisecond, and each numpy operation or Rerun call per
frame costs microseconds of Python; here a frame costs one compiled call (two with contacts), and Rerun a
call per MiB of a batch.
"""

from __future__ import annotations

import sys

import numpy as np
import rerun as rr
from numba import njit

from sim.kernel_cache import use_source_keyed_cache
from sim.ledger import NO_SUMS, add_particle, finish_state_sums, state_sums

from .columns import frame_sends, send_all
from .palette import PICKED_CLASS, SPEED_CLASS, lookup_scale, particle_classes, speed_color, speed_scale

use_source_keyed_cache()  # before the kernels below are defined (sim.kernel_cache)

ARROW_CLIP = 2.0  # arrows longer than this many r0 are drawn this long


@njit(cache=True)
def _pack_arrows(pos, force, stride, scale, clip, origins, vectors):
    """The arrows of every `stride`-th particle into `vectors` and, unless it is empty (every particle has an
    arrow: its origins are the frame's positions), `origins`."""
    clip2 = clip * clip
    own_origins = origins.shape[0] > 0
    for a in range(vectors.shape[0]):
        k = a * stride
        vx = force[k, 0] * scale
        vy = force[k, 1] * scale
        length2 = vx * vx + vy * vy
        if length2 > clip2:
            shrink = clip / np.sqrt(length2)
            vx *= shrink
            vy *= shrink
        if own_origins:
            origins[a, 0] = pos[k, 0]
            origins[a, 1] = pos[k, 1]
        vectors[a, 0] = vx
        vectors[a, 1] = vy


@njit(cache=True)
def _pack_contacts(obstacle, contact, normal, scale, start, points, normals, particles, obstacles):
    """The hits of particles with obstacle >= 0, in particle order, into rows start.. of the outputs; returns
    the number of rows written, or minus the number needed (nothing written) when they do not fit."""
    count = 0
    for i in range(obstacle.shape[0]):
        count += 1 if obstacle[i] >= 0 else 0
    if start + count > points.shape[0]:
        return -count
    w = start
    for i in range(obstacle.shape[0]):
        if obstacle[i] >= 0:
            points[w, 0] = contact[i, 0]
            points[w, 1] = contact[i, 1]
            normals[w, 0] = normal[i, 0] * scale
            normals[w, 1] = normal[i, 1] * scale
            particles[w] = i
            obstacles[w] = obstacle[i]
            w += 1
    return w - start


@njit(cache=True)
def _pack_speed_frame(pos, vel, force, inv_scale2, table, stride, scale, clip, k, positions, classes, origins,
                      vectors, picked):
    """Frame `k` of the slabs, coloured by speed, in one call: the positions as float32, the colours' class ids
    (lab.palette.SPEED_CLASS as `table`, the picked particle yellow: picked -1 for none) and the arrows (slab
    views made here: four numpy slices of Python cost more than the copy at 1k particles). Returns
    sim.ledger.state_sums of the frame's state: the energy terms' and the temperature's sums, from the arrays this
    call just read."""
    frame_positions = positions[k]
    frame_classes = classes[k]
    sums = NO_SUMS
    # One pass for the copy, the colours and the state's sums, where there were four (the thermal sum's pass about
    # the mean follows): the call took 156-175 us at 10k particles while recording, against 192-196 (four runs
    # each, alternated)
    for i in range(pos.shape[0]):
        frame_positions[i, 0] = pos[i, 0]
        frame_positions[i, 1] = pos[i, 1]
        sums, speed2 = add_particle(pos, vel, i, sums)
        frame_classes[i] = speed_color(speed2, inv_scale2, table)
    if picked >= 0:
        frame_classes[picked] = PICKED_CLASS
    _pack_arrows(pos, force, stride, scale, clip, origins[k], vectors[k])
    return finish_state_sums(vel, sums)


SPARE_SETS = 3  # sent slabs kept to be used again once Rerun lets go of them


def _ref_counts(arrays) -> list[int]:
    """Each array's reference count, as seen from here (compared only with counts taken the same way)."""
    return [sys.getrefcount(a) for a in arrays]


def arrow_stride(n: int, max_arrows: int) -> int:
    return max(1, -(-n // max_arrows))


def frame_bytes(n: int, max_arrows: int) -> int:
    """A frame's bytes in the slabs: float32 positions and uint16 class ids a particle, float32 vectors an arrow,
    and float32 origins an arrow where not every particle has one (else the positions are the origins)."""
    stride = arrow_stride(n, max_arrows)
    arrows = -(-n // stride)
    return 10 * n + 8 * arrows + (8 * arrows if stride > 1 else 0)


def frame_scales(params) -> tuple[float, float, float]:
    """(the arrows' scale r0^2 / lambda, their clip ARROW_CLIP r0, the speed colours' lookup_scale) under
    `params`: what a frame's packing pass takes besides the arrays."""
    r0 = params.spacing
    return r0 * r0 / max(params.lambda_, 1e-12), ARROW_CLIP * r0, lookup_scale(speed_scale(params))


def capacity_for(n: int, max_arrows: int, nbytes: int) -> int:
    return max(1, int(nbytes) // frame_bytes(n, max_arrows))


class ParticleSlabs:
    def __init__(self, n: int, max_arrows: int, capacity: int):
        self.n = int(n)
        self.stride = arrow_stride(self.n, max_arrows)
        self.arrows = len(range(0, self.n, self.stride))
        # Every particle with an arrow: the forces' origins are the positions, sent from the same slab (at 1k
        # particles a third less to write a frame)
        self.own_origins = self.stride > 1
        self.capacity = int(capacity)
        self.nbytes = frame_bytes(self.n, max_arrows)
        self._sent = []  # (arrays, their reference counts when free) of the last flushes, to use again
        self._scales_for = None  # (params, speed scale) the arrow and colour scales were computed for
        self._allocate()

    def _allocate(self):
        # Rerun reads the sent columns on its own threads from these very buffers (zero-copy, through views that
        # keep them alive): a set is used again only once no view of it is left, else a fresh one is made. Fresh
        # memory costs its first touch: writing a frame into it took 2-4 times as long (68-181 us against 44 at
        # 10k particles), a few percent of the stepping.
        self.positions = self.classes = self.origins = self.vectors = None
        for i, (arrays, alone) in enumerate(self._sent):
            if _ref_counts(arrays) == alone:
                del self._sent[i]
                self._alone = alone
                break
        else:
            arrays = (np.empty((self.capacity, self.n, 2), np.float32), np.empty((self.capacity, self.n), np.uint16),
                      np.empty((self.capacity, self.arrows if self.own_origins else 0, 2), np.float32),
                      np.empty((self.capacity, self.arrows, 2), np.float32))
            self._alone = _ref_counts(arrays)  # held by the tuple alone
        self._arrays = arrays
        self.positions, self.classes, self.origins, self.vectors = arrays
        self.frames: list[int] = []
        self.times: list[float] = []

    @property
    def full(self) -> bool:
        return len(self.frames) >= self.capacity

    def add(self, sim, frame: int, time: float, cells=None):
        k = len(self.frames)
        params = sim.params
        if self._scales_for is not params:  # the arrows' and colours' scales: new with the params
            self._scales = (*frame_scales(params), params.show_partition)
            self._scales_for = params
        arrow_scale, clip, v2_scale, show_partition = self._scales
        if show_partition:
            self.positions[k] = sim.pos
            particle_classes(sim, True, 1.0, self.classes[k], cells)
            _pack_arrows(sim.pos, sim.force, self.stride, arrow_scale, clip, self.origins[k], self.vectors[k])
            sums = state_sums(sim.pos, sim.vel)
        else:  # the usual frame: one compiled call
            picked = sim.picked
            sums = _pack_speed_frame(sim.pos, sim.vel, sim.force, v2_scale, SPEED_CLASS, self.stride, arrow_scale,
                                     clip, k, self.positions, self.classes, self.origins, self.vectors,
                                     -1 if picked is None else picked)
        self.frames.append(frame)
        self.times.append(time)
        return sums

    def flush(self, rec):
        send_all(rec, self.sends())

    def sends(self) -> list:
        """What `flush` sends (lab.columns.send_all), built; the slabs then pack into another set."""
        k = len(self.frames)
        if k == 0:
            return []
        out = frame_sends("world/particles", self.frames, self.times, rr.Points2D.columns, {
            "positions": self.positions[:k].reshape(-1, 2), "class_ids": self.classes[:k].reshape(-1)}, [self.n] * k)
        origins = self.origins if self.own_origins else self.positions
        out += frame_sends("world/forces", self.frames, self.times, rr.Arrows2D.columns, {
            "origins": origins[:k].reshape(-1, 2), "vectors": self.vectors[:k].reshape(-1, 2)},
            [self.arrows] * k)
        self._sent = self._sent[-(SPARE_SETS - 1):] + [(self._arrays, self._alone)]
        self._arrays = None
        self._allocate()
        return out


class ContactSlabs:
    def __init__(self, room: int = 1024):
        self._allocate(room)

    def _allocate(self, room: int):
        # Fresh arrays after every flush, as for the particles: Rerun may still be reading the sent ones.
        self.points = np.empty((room, 2), np.float32)
        self.normals = np.empty((room, 2), np.float32)
        self.particles = np.empty(room, np.int64)
        self.obstacles = np.empty(room, np.int64)
        self.rows = 0
        self.lengths: list[int] = []
        self.frames: list[int] = []
        self.times: list[float] = []

    @property
    def nbytes(self) -> int:
        return 32 * self.rows

    def add(self, hits, frame: int, time: float, r0: float) -> int:
        count = _pack_contacts(hits.obstacle, hits.contact, hits.normal, r0, self.rows, self.points, self.normals,
                               self.particles, self.obstacles)
        if count < 0:  # no room: -count rows needed
            self._grow(max(self.rows - count, 2 * self.points.shape[0]))
            count = _pack_contacts(hits.obstacle, hits.contact, hits.normal, r0, self.rows, self.points,
                                   self.normals, self.particles, self.obstacles)
        if count:
            self.rows += count
            self.lengths.append(count)
            self.frames.append(frame)
            self.times.append(time)
        return count

    def _grow(self, room: int):
        for name in ("points", "normals", "particles", "obstacles"):
            old = getattr(self, name)
            new = np.empty((room,) + old.shape[1:], old.dtype)
            new[:self.rows] = old[:self.rows]
            setattr(self, name, new)

    def sends(self) -> list:
        """The calls that send the contacts (lab.columns.send_all), built, the contacts emptied."""
        if not self.frames:
            return []
        k = self.rows
        points = self.points[:k]
        out = frame_sends("world/collisions", self.frames, self.times, rr.Points2D.columns, {"positions": points},
                          self.lengths)
        out += frame_sends("world/collisions", self.frames, self.times, rr.AnyValues.columns,
                           {"particle": self.particles[:k], "obstacle": self.obstacles[:k]}, self.lengths)
        out += frame_sends("world/collisions/normals", self.frames, self.times, rr.Arrows2D.columns,
                           {"origins": points, "vectors": self.normals[:k]}, self.lengths)
        self._allocate(self.points.shape[0])
        return out
