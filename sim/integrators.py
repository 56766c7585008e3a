"""Time integration: explicit Euler, symplectic Euler, velocity Verlet and RK4, run many steps per call.

Contract. `advance(state, ws, rk, hits, table, fp, ip, nsteps, stats)` advances the state `nsteps` steps inside
compiled code (Python is paid once per call, i.e. once per frame). Every step is

    integrate (positions and velocities from the force at the current state)
    -> forces at the new positions (partition + pair law + gravity + spring, sim.forces)
    -> collide_step (seed D: the "new velocity" it tests is the one computed from the new force)

and `state.force` always holds the force at the current positions (as computed before the collision projection,
which moves a particle by at most its penetration). Integrators (unit mass, a = F):

    euler             x' = x + v dt,          v' = v + a(x) dt                       order 1, not symplectic
    symplectic_euler  v' = v + a(x) dt,       x' = x + v' dt                         order 1, symplectic
    verlet            v* = v + a(x) dt/2,     x' = x + v* dt,  v' = v* + a(x') dt/2  order 2, symplectic
    rk4               classical Runge-Kutta on (x, v)                                 order 4, not symplectic

The loop stops early at the first step that leaves a particle non-finite, farther than `far` from the origin or
faster than `vfar` (a box width per step);
`stats[S_STATUS]` is then 1 and `stats[S_BAD_PARTICLE]`, `stats[S_BAD_STEP]` say which (the step counts from 0
within this call). `stats` accumulates over the call: steps done, clamp hits, collisions, the energy removed by
collisions and by the spring's damping, the largest penetration left after any step.
"""

from __future__ import annotations

from numba import njit, prange

from .collision import collide_step
from .forces import brute_pair_forces, grid_pair_forces, spring_force
from .neighbors import build_list, drift_and_gather, gather_and_check, half_list_forces, sum_buffers
from .partition import build_cells, cell_obstacle_masks, grid_geometry

INTEGRATOR_CODES = {"euler": 0, "symplectic_euler": 1, "verlet": 2, "rk4": 3}

# Float parameters (fp) and integer parameters (ip) of one call.
(FP_LAM, FP_R0, FP_FLIMIT, FP_G, FP_FRICTION, FP_DT, FP_K, FP_C, FP_REST, FP_TX, FP_TY, FP_HMIN, FP_FAR,
 FP_SKIN, FP_VFAR) = range(15)
N_FP = 15
IP_PICKED, IP_INTEGRATOR, IP_MAXCELLS, IP_ALLBITS, IP_PATH = range(5)
N_IP = 5
# Force paths: all pairs (small N), the seed's cell list sorted every evaluation, the Verlet neighbour list.
PATH_BRUTE, PATH_CELLS, PATH_NEIGHBOR_LIST = 0, 1, 2
PATH_CODES = {"brute": PATH_BRUTE, "cells": PATH_CELLS, "neighbor_list": PATH_NEIGHBOR_LIST}
# Neighbour-list state (ws[13]): valid, rebuilds, largest neighbour count at the last build, list grid ncx, ncy.
NL_VALID, NL_REBUILDS, NL_WORST = 0, 1, 2
N_NL = 5
# Accumulated statistics of one call.
(S_STEPS, S_CLAMPS, S_COLLISIONS, S_LOSS_COLLISION, S_LOSS_DAMPING, S_MAX_PEN, S_STATUS, S_BAD_PARTICLE,
 S_BAD_STEP) = range(9)
N_STATS = 9


@njit(cache=True, parallel=True)
def _gather(pos, order, cell_of, spos, scell):
    for k in prange(pos.shape[0]):
        i = order[k]
        spos[k, 0] = pos[i, 0]
        spos[k, 1] = pos[i, 1]
        scell[k] = cell_of[i]


@njit(cache=True, parallel=True)
def _scatter(sforce, order, g, force):
    for k in prange(sforce.shape[0]):
        i = order[k]
        force[i, 0] = sforce[k, 0]
        force[i, 1] = sforce[k, 1] - g


@njit(cache=True)
def _set_partition(ws, ix0, iy0, ncx, ncy, h):
    """Make (ix0, iy0, ncx, ncy, h) the partition of the collision step; refresh the cells' obstacle lists only
    when it changed."""
    masks = ws[6]
    geom = ws[7]
    table = ws[8]
    if not (geom[5] == 1.0 and geom[0] == ix0 and geom[1] == iy0 and geom[2] == ncx and geom[3] == ncy
            and geom[4] == h):
        cell_obstacle_masks(table, ix0, iy0, ncx, ncy, h, masks)
        geom[0] = ix0
        geom[1] = iy0
        geom[2] = ncx
        geom[3] = ncy
        geom[4] = h
        geom[5] = 1.0


@njit(cache=True)
def update_partition(pos, ws, fp, ip):
    """The seed's partition: cells of the cutoff 2 r0 for pos, particles counting-sorted into them, obstacle
    lists refreshed when the grid changed. Returns (ncx, ncy)."""
    cell_of = ws[0]
    cell_start = ws[1]
    order = ws[2]
    ix0, iy0, ncx, ncy, h = grid_geometry(pos, fp[FP_HMIN], ip[IP_MAXCELLS])
    build_cells(pos, ix0, iy0, ncx, ncy, h, cell_of, cell_start, order)
    _set_partition(ws, ix0, iy0, ncx, ncy, h)
    return ncx, ncy


@njit(cache=True)
def _rebuild_list(pos, ws, fp, ip):
    """Sort into cells of rc + skin, gather, and build the half list; also re-choose the collision partition.
    Returns (ncx, ncy) of the list's grid."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, nbr, cnt, ref_pos, buf, nl, spans = ws
    pix0, piy0, pncx, pncy, ph = grid_geometry(pos, fp[FP_HMIN], ip[IP_MAXCELLS])
    _set_partition(ws, pix0, piy0, pncx, pncy, ph)
    rl = fp[FP_HMIN] + fp[FP_SKIN]
    ix0, iy0, ncx, ncy, h = grid_geometry(pos, rl, ip[IP_MAXCELLS])
    build_cells(pos, ix0, iy0, ncx, ncy, h, cell_of, cell_start, order)
    _gather(pos, order, cell_of, spos, scell)
    worst = build_list(spos, scell, cell_start, ncx, ncy, rl * rl, nbr, cnt, ref_pos)
    nl[NL_REBUILDS] += 1
    nl[NL_WORST] = worst
    nl[NL_VALID] = 1.0 if worst <= nbr.shape[1] else 0.0
    nl[3] = ncx
    nl[4] = ncy
    return ncx, ncy


@njit(cache=True, parallel=True)
def _add_gravity(force, g):
    for i in prange(force.shape[0]):
        force[i, 1] -= g


@njit(cache=True)
def compute_forces(pos, vel, ws, fp, ip, force, damp, kick=0.0, gathered_d2=-1.0):
    """force = pair + gravity + spring at (pos, vel); damp[2:4] = the spring's damping force. Returns (clamped
    pairs, kicked). On the neighbour-list path the velocity kick (vel += kick * force) is fused into the scatter
    and `kicked` is True; elsewhere the caller kicks. `gathered_d2` >= 0: the caller already gathered the
    positions into sorted order (drift_and_gather) and measured this displacement."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, nbr, cnt, ref_pos, buf, nl, spans = ws
    path = ip[IP_PATH]
    kicked = False
    if path == PATH_BRUTE:
        # No sort needed: only the collision step's cells and their obstacle lists.
        ix0, iy0, ncx, ncy, h = grid_geometry(pos, fp[FP_HMIN], ip[IP_MAXCELLS])
        _set_partition(ws, ix0, iy0, ncx, ncy, h)
        clamps = brute_pair_forces(pos, fp[FP_LAM], fp[FP_R0], fp[FP_FLIMIT], force)
        _add_gravity(force, fp[FP_G])
    elif path == PATH_NEIGHBOR_LIST:
        fresh = False
        if nl[NL_VALID] == 1.0:
            half = 0.5 * fp[FP_SKIN]
            d2 = gathered_d2 if gathered_d2 >= 0.0 else gather_and_check(pos, order, ref_pos, spos)
            fresh = d2 <= half * half
        if not fresh:
            _rebuild_list(pos, ws, fp, ip)
        if nl[NL_VALID] == 1.0:
            clamps = half_list_forces(spos, nbr, cnt, fp[FP_LAM], fp[FP_R0], fp[FP_FLIMIT], buf, spans)
            sum_buffers(buf, spans, order, fp[FP_G], force, vel, kick)
            kicked = True
        else:
            # Too many neighbours for the list: the cell list over the same (larger) cells is still exact.
            clamps = grid_pair_forces(spos, scell, cell_start, int(nl[3]), int(nl[4]), fp[FP_LAM], fp[FP_R0],
                                      fp[FP_FLIMIT], sforce)
            _scatter(sforce, order, fp[FP_G], force)
    else:
        ncx, ncy = update_partition(pos, ws, fp, ip)
        _gather(pos, order, cell_of, spos, scell)
        clamps = grid_pair_forces(spos, scell, cell_start, ncx, ncy, fp[FP_LAM], fp[FP_R0], fp[FP_FLIMIT],
                                  sforce)
        _scatter(sforce, order, fp[FP_G], force)
    p = ip[IP_PICKED]
    damp[2] = 0.0
    damp[3] = 0.0
    if p >= 0:
        if kicked:  # the spring below is evaluated at the velocity before this kick, as on the other paths
            vel[p, 0] -= kick * force[p, 0]
            vel[p, 1] -= kick * force[p, 1]
        ex, ey, dx, dy = spring_force(pos, vel, p, fp[FP_TX], fp[FP_TY], fp[FP_K], fp[FP_C], fp[FP_REST])
        force[p, 0] += ex + dx
        force[p, 1] += ey + dy
        damp[2] = dx
        damp[3] = dy
        if kicked:
            vel[p, 0] += kick * force[p, 0]
            vel[p, 1] += kick * force[p, 1]
    return clamps, kicked


@njit(cache=True, parallel=True)
def _first_half(pos, vel, force, old_pos, old_vel, dt, mode):
    """Save the old state and move to the new positions (and, but for Verlet, velocities)."""
    for i in prange(pos.shape[0]):
        for a in range(2):
            x = pos[i, a]
            v = vel[i, a]
            f = force[i, a]
            old_pos[i, a] = x
            old_vel[i, a] = v
            if mode == 0:
                pos[i, a] = x + dt * v
                vel[i, a] = v + dt * f
            elif mode == 1:
                v = v + dt * f
                vel[i, a] = v
                pos[i, a] = x + dt * v
            else:
                v = v + 0.5 * dt * f
                vel[i, a] = v
                pos[i, a] = x + dt * v


@njit(cache=True, parallel=True)
def _rk_stage(pos, vel, force, old_pos, old_vel, accx, accv, weight, advance_by, first):
    """Add weight * k (k = (vel, force) at the current stage) to the accumulators and move the stage state to
    old + advance_by * k. With advance_by < 0 the accumulated step is applied instead."""
    for i in prange(pos.shape[0]):
        for a in range(2):
            kx = vel[i, a]
            kv = force[i, a]
            if first:
                accx[i, a] = weight * kx
                accv[i, a] = weight * kv
            else:
                accx[i, a] += weight * kx
                accv[i, a] += weight * kv
            if advance_by >= 0.0:
                pos[i, a] = old_pos[i, a] + advance_by * kx
                vel[i, a] = old_vel[i, a] + advance_by * kv
            else:
                pos[i, a] = old_pos[i, a] + accx[i, a]
                vel[i, a] = old_vel[i, a] + accv[i, a]


@njit(cache=True, parallel=True)
def _save(pos, vel, old_pos, old_vel):
    for i in prange(pos.shape[0]):
        old_pos[i, 0] = pos[i, 0]
        old_pos[i, 1] = pos[i, 1]
        old_vel[i, 0] = vel[i, 0]
        old_vel[i, 1] = vel[i, 1]


@njit(cache=True)
def advance(state, ws, rk, hits, fp, ip, nsteps, stats):
    pos, vel, force, old_pos, old_vel, damp = state
    masks = ws[6]
    geom = ws[7]
    table = ws[8]
    accx, accv = rk
    hit_obstacle, hit_contact, hit_normal, no_events, no_count = hits
    dt = fp[FP_DT]
    mode = ip[IP_INTEGRATOR]
    p = ip[IP_PICKED]
    nl = ws[13]
    for s in range(nsteps):
        if mode == 2 and ip[IP_PATH] == PATH_NEIGHBOR_LIST and nl[NL_VALID] == 1.0:
            # The hot path, fused: drift + gather in one pass, kick in the scatter.
            d2 = drift_and_gather(pos, vel, force, old_pos, old_vel, dt, ws[2], ws[11], ws[3])
            clamps, kicked = compute_forces(pos, vel, ws, fp, ip, force, damp, 0.5 * dt, d2)
            kick = 0.0 if kicked else 0.5 * dt
        elif mode <= 2:
            _first_half(pos, vel, force, old_pos, old_vel, dt, mode)
            kick = 0.5 * dt if mode == 2 else 0.0
            clamps, kicked = compute_forces(pos, vel, ws, fp, ip, force, damp, kick)
            if kicked:
                kick = 0.0
        else:
            # Classical RK4; k1 is the force already held for the current state.
            _save(pos, vel, old_pos, old_vel)
            _rk_stage(pos, vel, force, old_pos, old_vel, accx, accv, dt / 6.0, 0.5 * dt, True)
            compute_forces(pos, vel, ws, fp, ip, force, damp)
            _rk_stage(pos, vel, force, old_pos, old_vel, accx, accv, dt / 3.0, 0.5 * dt, False)
            compute_forces(pos, vel, ws, fp, ip, force, damp)
            _rk_stage(pos, vel, force, old_pos, old_vel, accx, accv, dt / 3.0, dt, False)
            compute_forces(pos, vel, ws, fp, ip, force, damp)
            _rk_stage(pos, vel, force, old_pos, old_vel, accx, accv, dt / 6.0, -1.0, False)
            clamps, kicked = compute_forces(pos, vel, ws, fp, ip, force, damp)
            kick = 0.0
        # The spring damping's work over the step (trapezoid), booked before the velocities change.
        if p >= 0:
            stats[S_LOSS_DAMPING] -= 0.5 * ((damp[0] + damp[2]) * (pos[p, 0] - old_pos[p, 0])
                                            + (damp[1] + damp[3]) * (pos[p, 1] - old_pos[p, 1]))
        damp[0] = damp[2]
        damp[1] = damp[3]
        ncoll, removed, max_pen, bad = collide_step(
            old_pos, old_vel, pos, vel, force, kick, fp[FP_FRICTION], table, ip[IP_ALLBITS], masks,
            int(geom[0]), int(geom[1]), int(geom[2]), int(geom[3]), geom[4], fp[FP_FAR], fp[FP_VFAR], hit_obstacle,
            hit_contact, hit_normal, no_events, no_count)
        stats[S_CLAMPS] += clamps
        stats[S_COLLISIONS] += ncoll
        stats[S_LOSS_COLLISION] += removed
        stats[S_MAX_PEN] = max(stats[S_MAX_PEN], max_pen)
        stats[S_STEPS] += 1
        if bad >= 0:
            stats[S_STATUS] = 1
            stats[S_BAD_PARTICLE] = bad
            stats[S_BAD_STEP] = s
            return
