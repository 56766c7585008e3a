"""Collision handling (seed sections D and E): `handle_collision` and the compiled kernels behind it.

Contract. `handle_collision(old_pos, old_vel, new_pos, new_vel, friction, obstacles)` takes (N, 2) float64 arrays
(the state before and after one integration step), a friction in [0, 1] and a list of Shape2D. It corrects
`new_pos` and `new_vel` in place by the seed's rule (see `sim.shapes`) and returns the collision events as a dict
of arrays: `particle`, `obstacle` (index into `obstacles`), `contact` (M, 2) and `normal` (M, 2).

A particle that is inside (or past) several shapes, or that a response moves into another shape, is resolved
again, up to `MAX_PASSES` passes over the shapes. Only the first response of a particle in a step uses the OLD
velocity; later ones reflect the velocity the previous response produced (old and new are then the same), so a
response never adds kinetic energy. For convex shapes that do not overlap (the seed's scene), two passes always
suffice, and no particle is left inside any shape.

`resolve_particle` is the one implementation of the rule in compiled code; `handle_collision` and the
simulation's per-step `collide_step` both call it, the latter with the obstacle list of the particle's cell.
`handle_collision_reference` runs the same rule through the Python classes, for tests.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .partition import clamp_axis
from .shapes import pack_shapes

MAX_PASSES = 4


class CollisionEvents(NamedTuple):
    """Collision events, one row each: which particle, which obstacle (index into the obstacle list), the
    contact point (the corrected position) and the face's outward normal."""
    particle: np.ndarray   # (M,) int64
    obstacle: np.ndarray   # (M,) int64
    contact: np.ndarray    # (M, 2) float64
    normal: np.ndarray     # (M, 2) float64


@njit(cache=True, inline="always")
def _inside(table, m, x, y):
    if table[m, 0] == 0.0:
        return (x - table[m, 1]) * table[m, 3] + (y - table[m, 2]) * table[m, 4] < 0.0
    return table[m, 1] < x < table[m, 3] and table[m, 2] < y < table[m, 4]


@njit(cache=True)
def penetration_depth(table, m, x, y):
    """How deep (x, y) is inside shape m (0 outside or on its surface)."""
    if table[m, 0] == 0.0:
        d = (x - table[m, 1]) * table[m, 3] + (y - table[m, 2]) * table[m, 4]
        return -d if d < 0.0 else 0.0
    if not _inside(table, m, x, y):
        return 0.0
    return min(x - table[m, 1], table[m, 3] - x, y - table[m, 2], table[m, 4] - y)


@njit(cache=True)
def _face(table, m, ox, oy, x, y):
    """(px, py, nx, ny): a point on the responding face and its outward unit normal (see sim.shapes.Rect)."""
    if table[m, 0] == 0.0:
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
    if vx * nx + vy * ny > 0.0:
        return vx, vy
    vn = ovx * nx + ovy * ny
    return ovx - (1.0 + friction) * vn * nx, ovy - (1.0 + friction) * vn * ny


@njit(cache=True)
def resolve_particle(i, table, bits, all_bits, ox, oy, ovx, ovy, x, y, vx, vy, friction, ev, ev_count):
    """Apply the rule to one particle against the shapes whose bits are set. Appends events to `ev` (rows of
    particle, obstacle, cx, cy, nx, ny) while it has room (a zero-row `ev` records none). Returns
    (x, y, vx, vy, responses, last obstacle, nx, ny)."""
    responses = 0
    last = -1
    lnx = 0.0
    lny = 0.0
    for _ in range(MAX_PASSES):
        moved = False
        for m in range(table.shape[0]):
            if (bits >> m) & 1 == 0 or not _inside(table, m, x, y):
                continue
            px, py, nx, ny = _face(table, m, ox, oy, x, y)
            x, y = _project(x, y, px, py, nx, ny)
            if responses == 0:
                vx, vy = _response(ovx, ovy, vx, vy, nx, ny, friction)
            else:
                vx, vy = _response(vx, vy, vx, vy, nx, ny, friction)
            responses += 1
            last = m
            lnx = nx
            lny = ny
            moved = True
            k = ev_count[0]
            if k < ev.shape[0]:
                ev[k, 0] = i
                ev[k, 1] = m
                ev[k, 2] = x
                ev[k, 3] = y
                ev[k, 4] = nx
                ev[k, 5] = ny
                ev_count[0] = k + 1
        if not moved:
            break
        # A projection may land the particle in a shape listed only in a neighbouring cell.
        bits = all_bits
    return x, y, vx, vy, responses, last, lnx, lny


@njit(cache=True)
def _handle_all(old_pos, old_vel, new_pos, new_vel, friction, table, ev, ev_count):
    all_bits = (1 << table.shape[0]) - 1
    for i in range(new_pos.shape[0]):
        x, y, vx, vy, nresp, last, nx, ny = resolve_particle(
            i, table, all_bits, all_bits, old_pos[i, 0], old_pos[i, 1], old_vel[i, 0], old_vel[i, 1],
            new_pos[i, 0], new_pos[i, 1], new_vel[i, 0], new_vel[i, 1], friction, ev, ev_count)
        new_pos[i, 0] = x
        new_pos[i, 1] = y
        new_vel[i, 0] = vx
        new_vel[i, 1] = vy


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
    ev = np.empty((max(n * MAX_PASSES * max(len(table), 1), 1), 6))
    ev_count = np.zeros(1, dtype=np.int64)
    if len(table):
        _handle_all(old_pos, old_vel, new_pos, new_vel, float(friction), table, ev, ev_count)
    return events_from_rows(ev[: ev_count[0]])


def events_from_rows(rows) -> CollisionEvents:
    return CollisionEvents(rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64), rows[:, 2:4].copy(),
                           rows[:, 4:6].copy())


def handle_collision_reference(old_pos, old_vel, new_pos, new_vel, friction, obstacles):
    """The same rule through the Python Shape2D classes, one particle at a time (slow; for tests)."""
    rows = []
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
def collide_particle(i, j, x, y, vx, vy, old_pos, old_vel, force, friction, table, all_bits, masks, ix0, iy0, ncx,
                     ncy, h, inv_h, hit_obstacle, hit_contact, hit_normal, no_events, no_count):
    """The collision rule for row i (particle j) at (x, y) with velocity (vx, vy), against the obstacles of its
    cell of the partition (ix0, iy0, ncx, ncy, h; inv_h = 1 / h); records a hit of particle j. Returns (x, y, vx,
    vy, responses, energy removed, penetration left)."""
    # x * (1/h) instead of x / h (two divisions a particle were a quarter of this pass): it may round a particle
    # on a cell's edge into the next cell, and then the box test below gives it every obstacle, so none is missed.
    cx = clamp_axis(math.floor(x * inv_h) - ix0, ncx)
    cy = clamp_axis(math.floor(y * inv_h) - iy0, ncy)
    bits = masks[cy * ncx + cx]
    x0 = (ix0 + cx) * h
    y0 = (iy0 + cy) * h
    if not (x0 <= x <= x0 + h and y0 <= y <= y0 + h):
        bits = all_bits  # outside the partition (clamped into an edge cell): test every obstacle
    removed = 0.0
    pen = 0.0
    nresp = 0
    if bits != 0:
        nx_, ny_, nvx, nvy, nresp, last, nnx, nny = resolve_particle(
            j, table, bits, all_bits, old_pos[i, 0], old_pos[i, 1], old_vel[i, 0], old_vel[i, 1], x, y, vx, vy,
            friction, no_events, no_count)
        if nresp > 0:
            # Energy before minus after: kinetic, plus the potential change of the projection to first order
            # (-F . dx; exact for gravity, which is linear).
            removed = (0.5 * (vx * vx + vy * vy - nvx * nvx - nvy * nvy)
                       + force[i, 0] * (nx_ - x) + force[i, 1] * (ny_ - y))
            x = nx_
            y = ny_
            vx = nvx
            vy = nvy
            hit_obstacle[j] = last
            hit_contact[j, 0] = x
            hit_contact[j, 1] = y
            hit_normal[j, 0] = nnx
            hit_normal[j, 1] = nny
            bits = all_bits
        for m in range(table.shape[0]):
            if (bits >> m) & 1:
                pen = max(pen, penetration_depth(table, m, x, y))
    return x, y, vx, vy, nresp, removed, pen


@njit(cache=True, inline="always")
def is_sane(x, y, vx, vy, far, vfar):
    """Finite, nearer than `far` to the origin and slower than `vfar` (the blow-up guard's test). A NaN or an
    infinity fails the comparisons by itself, so no separate finiteness test is needed."""
    return abs(x) < far and abs(y) < far and abs(vx) < vfar and abs(vy) < vfar


@njit(cache=True, parallel=True)
def collide_step(old_pos, old_vel, pos, vel, force, kick, friction, table, all_bits, masks, ix0, iy0, ncx, ncy,
                 h, far, vfar, hit_obstacle, hit_contact, hit_normal, no_events, no_count):
    """The per-step pass of the simulation, fused: finish the step's velocity (vel += kick * force, velocity
    Verlet's second half kick; kick = 0 for the other integrators), resolve collisions against the obstacles
    of each particle's cell (of the partition ix0, iy0, ncx, ncy, h), and check the particle is finite and not
    flung out: farther than `far` from the origin, or faster than `vfar` (a box width per step: walls would
    hide such a particle inside the box, but it is no longer physics).

    Returns (collisions, energy removed by collisions, max penetration left, the lowest index of a bad particle
    or -1). `no_events` (0 rows) and `no_count` are the caller's, so the step allocates nothing."""
    n = pos.shape[0]
    collisions = 0
    removed = 0.0
    max_pen = 0.0
    bad = n
    inv_h = 1.0 / h
    for i in prange(n):
        vx = vel[i, 0]
        vy = vel[i, 1]
        if kick != 0.0:
            vx += kick * force[i, 0]
            vy += kick * force[i, 1]
        x, y, vx, vy, nresp, rem, pen = collide_particle(
            i, i, pos[i, 0], pos[i, 1], vx, vy, old_pos, old_vel, force, friction, table, all_bits, masks, ix0, iy0,
            ncx, ncy, h, inv_h, hit_obstacle, hit_contact, hit_normal, no_events, no_count)
        collisions += nresp
        removed += rem
        max_pen = max(max_pen, pen)
        if nresp > 0:
            pos[i, 0] = x
            pos[i, 1] = y
        if nresp > 0 or kick != 0.0:  # untouched particles are not written back (less traffic)
            vel[i, 0] = vx
            vel[i, 1] = vy
        if not is_sane(x, y, vx, vy, far, vfar):
            bad = min(bad, i)
    return collisions, removed, max_pen, (bad if bad < n else -1)
