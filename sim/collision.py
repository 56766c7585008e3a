"""Collision handling (seed sections D and E): `handle_collision` and the compiled kernels behind it.

Contract. `handle_collision(old_pos, old_vel, new_pos, new_vel, friction, obstacles)` takes (N, 2) float64 arrays
(the state before and after one integration step), a friction in [0, 1] and a list of Shape2D. It corrects
`new_pos` and `new_vel` in place by the seed's rule (see `sim.shapes`) and returns the collision events as a dict
of arrays: `particle`, `obstacle` (index into `obstacles`), `contact` (M, 2) and `normal` (M, 2).

A particle that is inside (or past) several shapes, or that a response moves into another shape, is resolved
again, up to `MAX_PASSES` passes over the shapes. Only the first response of a particle in a step uses the OLD
velocity's normal part (with the new velocity's tangential part: sim.shapes.response_velocity); later ones
reflect the velocity the previous response produced (old and new are then the same), so they never add kinetic
energy, and the first adds at most the old normal part's over the new one's (the ledger books it). For convex shapes that do not overlap (the seed's scene), two passes always
suffice, and no particle is left inside any shape.

`resolve_particle` is the one implementation of the rule in compiled code; `handle_collision` and the
simulation's per-step pass (`collide_particle`, one particle against the obstacle list of its cell, and
`collide_step` over all particles) both call it. `handle_collision_reference` runs the same rule through the
Python classes, for tests. The kernels read a particle's kinematic state as a `Motion`, the per-step context
(the step's saved state, the obstacles and their cells, where hits are recorded) as a `Collider`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .one_thread import one_thread
from .partition import clamp_axis
from .shapes import PLANE_KIND, pack_shapes, seated

MAX_PASSES = 4


class CollisionEvents(NamedTuple):
    """Collision events, one row each: which particle, which obstacle (index into the obstacle list), the
    contact point (the corrected position) and the face's outward normal."""
    particle: np.ndarray   # (M,) int64
    obstacle: np.ndarray   # (M,) int64
    contact: np.ndarray    # (M, 2) float64
    normal: np.ndarray     # (M, 2) float64


class Motion(NamedTuple):
    """One particle's position and velocity."""
    x: float
    y: float
    vx: float
    vy: float


class Resolution(NamedTuple):
    """What the rule did to one particle: its corrected motion, how many responses, the last obstacle and
    face normal (-1 and 0 when none), and the momentum its velocity gained along each responding face's normal,
    summed over the responses (what the obstacles received: the wall pressure's share)."""
    motion: Motion
    responses: int
    obstacle: int
    nx: float
    ny: float
    impulse: float


class Outcome(NamedTuple):
    """What the per-step pass did to one particle: its motion after the rule, the responses, the energy they
    removed and the penetration left (flat, not nested: numba's parfor analysis mis-reads a nested tuple
    returned inside a prange body)."""
    x: float
    y: float
    vx: float
    vy: float
    responses: int
    removed: float
    penetration: float
    obstacle: int      # the last obstacle responded to (-1: none), and its face normal
    nx: float
    ny: float
    impulse: float     # momentum (unit mass) pushed into the obstacles: sum over responses of dv . n


class PassResult(NamedTuple):
    """What one collision pass over all particles found."""
    collisions: int
    removed: float           # energy the collisions removed
    max_penetration: float
    bad: int                 # lowest index of a bad particle (the blow-up guard), or -1
    impulse: float           # momentum the obstacles received along their normals, summed
    worst: float             # the fast path's largest squared displacement since the list build (else 0)


class EventLog(NamedTuple):
    """Event rows (particle, obstacle, cx, cy, nx, ny) appended while there is room; zero rows: none kept."""
    rows: np.ndarray    # (capacity, 6) float64
    count: np.ndarray   # (1,) int64: rows written


class Hits(NamedTuple):
    """The last collision of each particle in a call (obstacle -1: none), by particle index."""
    obstacle: np.ndarray  # (N,) int64
    contact: np.ndarray   # (N, 2) float64
    normal: np.ndarray    # (N, 2) float64


def new_hits(n: int) -> Hits:
    return Hits(np.full(n, -1, np.int64), np.zeros((n, 2)), np.zeros((n, 2)))


def no_event_log() -> EventLog:
    return EventLog(np.empty((0, 6)), np.zeros(1, np.int64))


class Collider(NamedTuple):
    """What the per-step collision pass reads besides the particle: the step's saved state (old position and
    velocity: the seed's rule responds with the OLD velocity), the force (for the energy a projection moves),
    the friction, the obstacles and their cells on the collision grid, and the event log. Flat (arrays and
    scalars only): numba's parfor lowering cannot pass a tuple that nests arrays into a prange body. Inside a
    prange body kernels only read it (a write there into an array held by a tuple is lost: numba 0.61); the
    event log is written by `resolve_particle`, which is not inlined, and so is safe."""
    old_pos: np.ndarray
    old_vel: np.ndarray
    force: np.ndarray
    friction: float
    table: np.ndarray          # the packed obstacles (sim.partition.ObstacleCells.table)
    all_bits: int
    masks: np.ndarray          # each cell's obstacle bits, on the grid below
    ix0: int
    iy0: int
    ncx: int
    ncy: int
    h: float
    inv_h: float               # 1 / h
    log_rows: np.ndarray       # EventLog
    log_count: np.ndarray


@njit(cache=True)
def collider(old_pos, old_vel, force, friction, ws):
    """The Collider of a step over the workspace `ws` (sim.workspace.Workspace), whose obstacle cells are on the
    collision grid in force."""
    ob = ws.obstacles
    g = ob.grid[0]
    return Collider(old_pos, old_vel, force, friction, ob.table, ob.all_bits, ob.masks, g.ix0, g.iy0, g.ncx, g.ncy,
                    g.h, 1.0 / g.h, ws.log.rows, ws.log.count)


@njit(cache=True, inline="always")
def _inside(table, m, x, y):
    if table[m, 0] == PLANE_KIND:
        return (x - table[m, 1]) * table[m, 3] + (y - table[m, 2]) * table[m, 4] < 0.0
    return table[m, 1] < x < table[m, 3] and table[m, 2] < y < table[m, 4]


@njit(cache=True)
def penetration_depth(table, m, x, y):
    """How deep (x, y) is inside shape m (0 outside or on its surface)."""
    if table[m, 0] == PLANE_KIND:
        d = (x - table[m, 1]) * table[m, 3] + (y - table[m, 2]) * table[m, 4]
        return -d if d < 0.0 else 0.0
    if not _inside(table, m, x, y):
        return 0.0
    return min(x - table[m, 1], table[m, 3] - x, y - table[m, 2], table[m, 4] - y)


@njit(cache=True)
def _face(table, m, ox, oy, x, y):
    """(px, py, nx, ny): a point on the responding face and its outward unit normal (see sim.shapes.Rect)."""
    if table[m, 0] == PLANE_KIND:
        return table[m, 1], table[m, 2], table[m, 3], table[m, 4]
    xmin = table[m, 1]
    ymin = table[m, 2]
    xmax = table[m, 3]
    ymax = table[m, 4]
    col = -1 if ox <= xmin else (1 if ox >= xmax else 0)
    row = -1 if oy <= ymin else (1 if oy >= ymax else 0)
    if col == 0 and row == 0:
        # Old position inside too: the nearest face, ties in the order left, right, bottom, top.
        best = x - xmin
        face = 0
        if xmax - x < best:
            best = xmax - x
            face = 1
        if y - ymin < best:
            best = y - ymin
            face = 2
        if ymax - y < best:
            face = 3
        col = -1 if face == 0 else (1 if face == 1 else 0)
        row = -1 if face == 2 else (1 if face == 3 else 0)
    elif col != 0 and row != 0:
        fx = xmin if col < 0 else xmax
        fy = ymin if row < 0 else ymax
        if abs(x - fx) < abs(y - fy):
            row = 0
        else:
            col = 0
    if col < 0:
        return xmin, 0.0, -1.0, 0.0
    if col > 0:
        return xmax, 0.0, 1.0, 0.0
    if row < 0:
        return 0.0, ymin, 0.0, -1.0
    return 0.0, ymax, 0.0, 1.0


@njit(cache=True, inline="always")
def _project(x, y, px, py, nx, ny):
    if ny == 0.0:
        return px, y
    if nx == 0.0:
        return x, py
    d = (x - px) * nx + (y - py) * ny
    return x - d * nx, y - d * ny


@njit(cache=True, inline="always")
def _response(ovx, ovy, vx, vy, nx, ny, friction):
    vn_new = vx * nx + vy * ny
    if vn_new > 0.0:
        return vx, vy
    # The tangential part is the new velocity's (sim.shapes.response_velocity says why), the normal part the old
    # one's, reversed and scaled.
    vn = ovx * nx + ovy * ny
    return vx - (vn_new + friction * vn) * nx, vy - (vn_new + friction * vn) * ny


@njit(cache=True, inline="always")
def _log_event(log, i, m, x, y, nx, ny):
    k = log.count[0]
    if k < log.rows.shape[0]:
        row = log.rows[k]
        row[0] = i
        row[1] = m
        row[2] = x
        row[3] = y
        row[4] = nx
        row[5] = ny
        log.count[0] = k + 1


@njit(cache=True)
def resolve_particle(i, old, new, table, bits, all_bits, friction, log):
    """Apply the rule to particle i, which moved from `old` to `new` (Motions), against the shapes whose bits
    are set; events go to `log`. Returns a Resolution."""
    x = new.x
    y = new.y
    vx = new.vx
    vy = new.vy
    responses = 0
    last = -1
    lnx = 0.0
    lny = 0.0
    impulse = 0.0
    for _ in range(MAX_PASSES):
        moved = False
        for m in range(table.shape[0]):
            if (bits >> m) & 1 == 0 or not _inside(table, m, x, y):
                continue
            px, py, nx, ny = _face(table, m, old.x, old.y, x, y)
            x, y = _project(x, y, px, py, nx, ny)
            vn_before = vx * nx + vy * ny
            if responses == 0:
                vx, vy = _response(old.vx, old.vy, vx, vy, nx, ny, friction)
            else:  # later responses reflect the velocity the previous one produced
                vx, vy = _response(vx, vy, vx, vy, nx, ny, friction)
            impulse += vx * nx + vy * ny - vn_before
            responses += 1
            last = m
            lnx = nx
            lny = ny
            moved = True
            _log_event(log, i, m, x, y, nx, ny)
        if not moved:
            break
        # A projection may land the particle in a shape listed only in a neighbouring cell.
        bits = all_bits
    return Resolution(Motion(x, y, vx, vy), responses, last, lnx, lny, impulse)


@njit(cache=True)
def _handle_all(old_pos, old_vel, new_pos, new_vel, friction, table, log):
    all_bits = (1 << table.shape[0]) - 1
    for i in range(new_pos.shape[0]):
        old = Motion(old_pos[i, 0], old_pos[i, 1], old_vel[i, 0], old_vel[i, 1])
        new = Motion(new_pos[i, 0], new_pos[i, 1], new_vel[i, 0], new_vel[i, 1])
        m = resolve_particle(i, old, new, table, all_bits, all_bits, friction, log).motion
        new_pos[i, 0] = m.x
        new_pos[i, 1] = m.y
        new_vel[i, 0] = m.vx
        new_vel[i, 1] = m.vy


def _check_pair(name, a, n=None):
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 2 and a.shape[1] == 2):
        raise ValueError(f"{name} must be an (N, 2) float64 array")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} rows, expected {n}")


def handle_collision(old_pos, old_vel, new_pos, new_vel, friction, obstacles):
    """Correct new_pos/new_vel in place against `obstacles`; return the events (see module docstring)."""
    n = new_pos.shape[0] if isinstance(new_pos, np.ndarray) else None
    for name, a in (("old_pos", old_pos), ("old_vel", old_vel), ("new_pos", new_pos), ("new_vel", new_vel)):
        _check_pair(name, a, n)
    if not (0.0 <= float(friction) <= 1.0):
        raise ValueError(f"friction = {friction!r}: must be a finite number in [0, 1]")
    table = pack_shapes(obstacles)
    log = EventLog(np.empty((max(n * MAX_PASSES * max(len(table), 1), 1), 6)), np.zeros(1, dtype=np.int64))
    if len(table):
        _handle_all(old_pos, old_vel, new_pos, new_vel, float(friction), table, log)
    return events_from_rows(log.rows[: log.count[0]])


def events_from_rows(rows) -> CollisionEvents:
    return CollisionEvents(rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64), rows[:, 2:4].copy(),
                           rows[:, 4:6].copy())


def handle_collision_reference(old_pos, old_vel, new_pos, new_vel, friction, obstacles):
    """The same rule through the Python Shape2D classes, one particle at a time (slow; for tests)."""
    rows = []
    obstacles = seated(obstacles)
    for i in range(new_pos.shape[0]):
        pos = new_pos[i].copy()
        vel = new_vel[i].copy()
        responses = 0
        for _ in range(MAX_PASSES):
            moved = False
            for m, shape in enumerate(obstacles):
                if not shape.collision(pos)[0]:
                    continue
                if responses == 0:
                    pos, vel, normal = shape.response(old_pos[i], old_vel[i], pos, vel, friction)
                else:
                    pos, vel, normal = shape.response(old_pos[i], vel, pos, vel, friction)
                responses += 1
                moved = True
                rows.append([i, m, pos[0], pos[1], normal[0], normal[1]])
            if not moved:
                break
        new_pos[i] = pos
        new_vel[i] = vel
    return events_from_rows(np.array(rows, dtype=np.float64).reshape(-1, 6))


@njit(cache=True, inline="always")
def collide_particle(k, j, new, c):
    """The collision rule for row k (particle j) of the Collider's arrays, which moved to `new` (a Motion),
    against the obstacles of its cell of the collision grid (events name particle j). Returns an Outcome;
    the caller records a hit (`record_hit`)."""
    h = c.h
    # Fields read one by one, not unpacked: numba's parfor analysis mistakes an unpacked tuple inside a prange
    # body for an array shape.
    x = new.x
    y = new.y
    vx = new.vx
    vy = new.vy
    # x * (1/h) instead of x / h (two divisions a particle were a quarter of this pass): it may round a particle
    # on a cell's edge into the next cell, and then the box test below gives it every obstacle, so none is missed.
    cx = clamp_axis(math.floor(x * c.inv_h) - c.ix0, c.ncx)
    cy = clamp_axis(math.floor(y * c.inv_h) - c.iy0, c.ncy)
    bits = c.masks[cy * c.ncx + cx]
    x0 = (c.ix0 + cx) * h
    y0 = (c.iy0 + cy) * h
    if not (x0 <= x <= x0 + h and y0 <= y <= y0 + h):
        bits = c.all_bits  # outside the partition (clamped into an edge cell): test every obstacle
    removed = 0.0
    pen = 0.0
    nresp = 0
    last = -1
    nx = 0.0
    ny = 0.0
    impulse = 0.0
    if bits != 0:
        old = Motion(c.old_pos[k, 0], c.old_pos[k, 1], c.old_vel[k, 0], c.old_vel[k, 1])
        r = resolve_particle(j, old, new, c.table, bits, c.all_bits, c.friction, EventLog(c.log_rows, c.log_count))
        nresp = r.responses
        if nresp > 0:
            m = r.motion
            # Energy before minus after: kinetic, plus the potential change of the projection to first order
            # (-F . dx; exact for gravity, which is linear).
            removed = (0.5 * (vx * vx + vy * vy - m.vx * m.vx - m.vy * m.vy)
                       + c.force[k, 0] * (m.x - x) + c.force[k, 1] * (m.y - y))
            last = r.obstacle
            nx = r.nx
            ny = r.ny
            impulse = r.impulse
            x = m.x
            y = m.y
            vx = m.vx
            vy = m.vy
            bits = c.all_bits
        for m in range(c.table.shape[0]):
            if (bits >> m) & 1:
                pen = max(pen, penetration_depth(c.table, m, x, y))
    return Outcome(x, y, vx, vy, nresp, removed, pen, last, nx, ny, impulse)


@njit(cache=True)
def record_hit(hits, j, r):
    """Particle j's last collision of the call is Outcome r. Not inlined on purpose: it runs only on a
    collision, and a write through the Hits tuple inside a prange body would be lost if it were."""
    hits.obstacle[j] = r.obstacle
    hits.contact[j, 0] = r.x
    hits.contact[j, 1] = r.y
    hits.normal[j, 0] = r.nx
    hits.normal[j, 1] = r.ny


@njit(cache=True, inline="always")
def is_sane(m, far, vfar):
    """m (a Motion or an Outcome) is finite, nearer than `far` to the origin and slower than `vfar` (the blow-up
    guard's test). A NaN or an infinity fails the comparisons by itself, so no separate finiteness test is
    needed."""
    return abs(m.x) < far and abs(m.y) < far and abs(m.vx) < vfar and abs(m.vy) < vfar


@njit(cache=True, inline="always")
def _collide_row(pos, vel, kick, c, hits, far, vfar, force, i):
    """collide_step for particle i: (responses, energy removed, penetration, impulse, whether it is sane)."""
    vx = vel[i, 0]
    vy = vel[i, 1]
    if kick != 0.0:
        vx += kick * force[i, 0]
        vy += kick * force[i, 1]
    m = collide_particle(i, i, Motion(pos[i, 0], pos[i, 1], vx, vy), c)
    if m.responses > 0:
        pos[i, 0] = m.x
        pos[i, 1] = m.y
        record_hit(hits, i, m)
    if m.responses > 0 or kick != 0.0:  # untouched particles are not written back (less traffic)
        vel[i, 0] = m.vx
        vel[i, 1] = m.vy
    return m.responses, m.removed, m.penetration, m.impulse, is_sane(m, far, vfar)


@njit(cache=True, parallel=True)
def collide_step(pos, vel, kick, c, hits, far, vfar):
    """The per-step pass of the reference steppers, fused: finish the step's velocity (vel += kick * force,
    velocity Verlet's second half kick; kick = 0 for the other integrators), resolve collisions against the
    obstacles of each particle's cell (Collider c; hits recorded in `hits`), and check the particle is finite
    and not flung out: farther than `far` from the origin, or faster than `vfar` (a box width per step: walls
    would hide such a particle inside the box, but it is no longer physics).

    Returns a PassResult. Allocates nothing."""
    force = c.force
    n = pos.shape[0]
    collisions = 0
    removed = 0.0
    max_pen = 0.0
    impulse = 0.0
    bad = n
    if one_thread():  # (sim.one_thread: no parallel launch for one thread)
        for i in range(n):
            responses, de, pen, imp, sane = _collide_row(pos, vel, kick, c, hits, far, vfar, force, i)
            collisions += responses
            removed += de
            max_pen = max(max_pen, pen)
            impulse += imp
            if not sane:
                bad = min(bad, i)
    else:
        for i in prange(n):
            responses, de, pen, imp, sane = _collide_row(pos, vel, kick, c, hits, far, vfar, force, i)
            collisions += responses
            removed += de
            max_pen = max(max_pen, pen)
            impulse += imp
            if not sane:
                bad = min(bad, i)
    return PassResult(collisions, removed, max_pen, (bad if bad < n else -1), impulse, 0.0)
