"""The net force at a state, by the force path the run uses: pair law, then gravity, then the drag spring.

Contract. `compute_forces(s, ws, p, kick)` sets `s.force` to the net force at `s.pos` (particle order) and
`s.damping[1]` to the spring's damping part (sim.forces), by `p.path` (`sim.codes.ForcePath`):
- BRUTE: all pairs (no sort; only the collision grid and its obstacle lists are refreshed);
- CELLS: the seed's cell list, sorted every evaluation (`sim.partition.sort_into_cells`);
- NEIGHBOR_LIST: the Verlet list, rebuilt when a particle has moved more than half the skin (sim.neighbors).
Returns (clamped pairs, kicked). On the grid paths velocity Verlet's second half kick (vel += kick * force) is
fused into the scatter back to particle order and `kicked` is True; on the brute-force path the caller kicks.
The spring is always evaluated at the velocity before the kick, as on every path. Every path gives the same
forces to rounding (tests hold them to 1e-10 relative).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .codes import ForcePath, Precision
from .forces import brute_pair_forces, grid_pair_forces, spring_force
from .neighbors import gather_and_check, gather_cells, listed_pair_forces, rebuild_list
from .one_thread import one_thread
from .partition import grid_geometry, set_obstacle_grid, sort_into_cells


@njit(cache=True, inline="always")
def _scatter_kick_row(sforce, order, g, force, vel, kick, k):
    i = order[k]
    fx = sforce[k, 0]
    fy = sforce[k, 1] - g
    force[i, 0] = fx
    force[i, 1] = fy
    if kick != 0.0:
        vel[i, 0] += kick * fx
        vel[i, 1] += kick * fy


@njit(cache=True, parallel=True)
def scatter_and_kick(sforce, order, g, force, vel, kick):
    """force[order[k]] = sforce[k] minus gravity (slot order back to particle order); vel += kick * force on the
    way (velocity Verlet's second half kick, fused; kick = 0: none)."""
    if one_thread():  # (sim.one_thread: no parallel launch for one thread)
        for k in range(sforce.shape[0]):
            _scatter_kick_row(sforce, order, g, force, vel, kick, k)
    else:
        for k in prange(sforce.shape[0]):
            _scatter_kick_row(sforce, order, g, force, vel, kick, k)


@njit(cache=True, parallel=True)
def add_gravity(force, g):
    if one_thread():
        for i in range(force.shape[0]):
            force[i, 1] -= g
    else:
        for i in prange(force.shape[0]):
            force[i, 1] -= g


@njit(cache=True)
def add_spring(s, spring, kick, kicked):
    """Add the drag spring's force on its particle (or slot: the arrays of `s` may be in slot order);
    s.damping[1] = its damping part. A velocity already kicked by kick * force is kicked again with the spring
    included, so the spring is evaluated at the velocity before the kick."""
    s.damping[1, 0] = 0.0
    s.damping[1, 1] = 0.0
    p = spring.particle
    if p < 0:
        return
    if kicked:
        s.vel[p, 0] -= kick * s.force[p, 0]
        s.vel[p, 1] -= kick * s.force[p, 1]
    ex, ey, dx, dy = spring_force(s.pos, s.vel, spring)
    s.force[p, 0] += ex + dx
    s.force[p, 1] += ey + dy
    s.damping[1, 0] = dx
    s.damping[1, 1] = dy
    if kicked:
        s.vel[p, 0] += kick * s.force[p, 0]
        s.vel[p, 1] += kick * s.force[p, 1]


@njit(cache=True)
def compute_forces(s, ws, p, kick=0.0):
    """See the module docstring."""
    ws.nlist.status[0].slots_current = False  # the slot-order arrays are used as scratch below
    kicked = False
    if p.path == ForcePath.BRUTE:
        set_obstacle_grid(ws.obstacles, grid_geometry(s.pos, p.cutoff, p.max_cells))
        clamps = brute_pair_forces(s.pos, p.law, s.force, p.precision == Precision.MIXED)
        add_gravity(s.force, p.gravity)
    elif p.path == ForcePath.NEIGHBOR_LIST:
        fresh = False
        if ws.nlist.status[0].valid:
            half = 0.5 * p.skin
            fresh = gather_and_check(s.pos, ws.sort.order, ws.nlist.ref_pos, ws.slots.pos) <= half * half
        if not fresh:
            rebuild_list(s.pos, ws, p)
        mixed = p.precision == Precision.MIXED
        # (a bool, not a literal: sim.integrators)
        clamps, _, _, _ = listed_pair_forces(ws, p.law, np.bool_(False), mixed)
        scatter_and_kick(ws.slots.force, ws.sort.order, p.gravity, s.force, s.vel, kick)
        kicked = True
    else:
        grid = sort_into_cells(s.pos, ws.sort, ws.obstacles, p.cutoff, p.max_cells)
        slots = ws.slots
        gather_cells(s.pos, ws.sort, slots.pos, slots.cell)
        clamps = grid_pair_forces(slots.pos, slots.cell, ws.sort.cell_start, grid, p.law, slots.force)
        scatter_and_kick(slots.force, ws.sort.order, p.gravity, s.force, s.vel, kick)
        kicked = True
    add_spring(s, p.spring, kick, kicked)
    return clamps, kicked
