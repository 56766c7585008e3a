"""Time integration: explicit Euler, symplectic Euler, velocity Verlet and RK4, run many steps per call.

Contract. `advance(state, ws, rk, hits, fp, ip, nsteps, stats, backup)` advances the state `nsteps` steps
inside compiled code (Python is paid once per call, i.e. once per frame). Every step is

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

The hot path (velocity Verlet on the neighbour list, `_advance_verlet_sorted`) computes the same steps with the
state held in slot (cell) order for the whole call, two passes a step; it is indistinguishable from outside
(tests/test_fast_path.py): particle indices, events and the guard's report are by particle, and a run split
into calls gives the same bits as one call.
"""

from __future__ import annotations

from numba import njit, prange

from .collision import collide_step
from .forces import brute_pair_forces, grid_pair_forces, spring_force
from .collision import collide_particle, is_sane
from .neighbors import (build_list, displacement2, drift, drift_particle, gather, gather_and_check, half_list_forces,
                        permute_in_place, scatter)
from .partition import axis_cell, build_cells, cell_obstacle_masks, grid_geometry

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
# Neighbour-list state (ws[13]): valid, rebuilds, capacity of `flat` the last build needed, the list grid's
# ncx, ncy (for the cell-list fallback), and whether the slot-order arrays (ws[3], ws[16], ws[5]) still hold the state the last
# hot-path call ended with (then the next call, if nothing changed in between, need not gather them again).
NL_VALID, NL_REBUILDS, NL_NEED, NL_NCX, NL_NCY, NL_SLOTS = range(6)
N_NL = 6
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
def _scatter_and_kick(sforce, order, g, force, vel, kick):
    """force[order[k]] = sforce[k] minus gravity (slot order back to particle order); vel += kick * force on the
    way (velocity Verlet's second half kick, fused; kick = 0: none)."""
    for k in prange(sforce.shape[0]):
        i = order[k]
        fx = sforce[k, 0]
        fy = sforce[k, 1] - g
        force[i, 0] = fx
        force[i, 1] = fy
        if kick != 0.0:
            vel[i, 0] += kick * fx
            vel[i, 1] += kick * fy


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
def _build(ws, fp, ncx, ncy):
    """Build the half list over the sorted positions (ws[3], cells ws[4]) and record its state."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, flat, cnt, ref_pos, side, nl, spans, \
        first, svel = ws
    rl = fp[FP_HMIN] + fp[FP_SKIN]
    need = build_list(spos, scell, cell_start, ncx, ncy, rl * rl, flat, first, cnt, ref_pos, spans)
    nl[NL_REBUILDS] += 1
    nl[NL_NEED] = need
    nl[NL_VALID] = 1.0 if need <= flat.shape[0] else 0.0
    nl[NL_NCX] = ncx
    nl[NL_NCY] = ncy


@njit(cache=True)
def _list_geometry(pos, ws, fp, ip):
    """Re-choose the collision partition for pos, and return the list's grid (cells of rc + skin)."""
    ix0, iy0, ncx, ncy, h = grid_geometry(pos, fp[FP_HMIN], ip[IP_MAXCELLS])
    _set_partition(ws, ix0, iy0, ncx, ncy, h)
    return grid_geometry(pos, fp[FP_HMIN] + fp[FP_SKIN], ip[IP_MAXCELLS])


@njit(cache=True)
def _rebuild_list(pos, ws, fp, ip):
    """From particle order: sort into cells of rc + skin, gather the positions into slot order, build the list."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, flat, cnt, ref_pos, side, nl, spans, \
        first, svel = ws
    ix0, iy0, ncx, ncy, h = _list_geometry(pos, ws, fp, ip)
    build_cells(pos, ix0, iy0, ncx, ncy, h, cell_of, cell_start, order)
    _gather(pos, order, cell_of, spos, scell)
    _build(ws, fp, ncx, ncy)


@njit(cache=True, parallel=True)
def _compose(order, perm, tmp):
    for k in prange(order.shape[0]):
        tmp[k] = order[perm[k]]
    for k in prange(order.shape[0]):
        order[k] = tmp[k]


@njit(cache=True, parallel=True)
def _slot_cells(spos, ix0, iy0, ncx, ncy, h, scell):
    for k in prange(spos.shape[0]):
        scell[k] = axis_cell(spos[k, 1], h, iy0, ncy) * ncx + axis_cell(spos[k, 0], h, ix0, ncx)


@njit(cache=True)
def _resort_and_rebuild(ws, sold_pos, sold_vel, fp, ip):
    """In slot order: re-sort the state held in slot order (positions, velocities, and the step's saved old
    state) into the cells of the current positions, carry `order` along, and build the list. Particles move
    little between rebuilds, so the permutation is nearly local and cheap on the cache."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, flat, cnt, ref_pos, side, nl, spans, \
        first, svel = ws
    ix0, iy0, ncx, ncy, h = _list_geometry(spos, ws, fp, ip)
    perm = scell  # scratch until the cells are written below
    build_cells(spos, ix0, iy0, ncx, ncy, h, cell_of, cell_start, perm)
    # The force in slot order is about to be recomputed, so its array serves as the scratch of the permutations.
    for a in (spos, svel, sold_pos, sold_vel):
        permute_in_place(a, perm, sforce)
    _compose(order, perm, cell_of)
    _slot_cells(spos, ix0, iy0, ncx, ncy, h, scell)
    _build(ws, fp, ncx, ncy)


@njit(cache=True)
def _slot_of(order, p):
    if p < 0:
        return -1
    for k in range(order.shape[0]):
        if order[k] == p:
            return k
    return -1


@njit(cache=True, parallel=True)
def _add_gravity(force, g):
    for i in prange(force.shape[0]):
        force[i, 1] -= g


@njit(cache=True)
def _listed_pair_forces(ws, fp):
    """Pair forces over the neighbour list into ws[5] (slot order, sorted positions in ws[3]). With an incomplete
    list (overflow) the cell list over the list's (larger) cells is used, still exact. Returns clamped pairs."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, flat, cnt, ref_pos, side, nl, spans, \
        first, svel = ws
    if nl[NL_VALID] == 1.0:
        return half_list_forces(spos, flat, first, cnt, fp[FP_LAM], fp[FP_R0], fp[FP_FLIMIT], sforce, side, spans)
    return grid_pair_forces(spos, scell, cell_start, int(nl[NL_NCX]), int(nl[NL_NCY]), fp[FP_LAM], fp[FP_R0],
                            fp[FP_FLIMIT], sforce)


@njit(cache=True)
def _add_spring(pos, vel, p, fp, force, damp, kick, kicked):
    """Add the drag spring's force on particle (or slot) p; damp[2:4] = its damping part. A velocity already
    kicked by kick * force is kicked again with the spring included, so the spring is evaluated at the velocity
    before the kick, as on every path."""
    damp[2] = 0.0
    damp[3] = 0.0
    if p < 0:
        return
    if kicked:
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


@njit(cache=True)
def compute_forces(pos, vel, ws, fp, ip, force, damp, kick=0.0):
    """force = pair + gravity + spring at (pos, vel), all in particle order; damp[2:4] = the spring's damping
    force. Returns (clamped pairs, kicked). On the grid paths the velocity kick (vel += kick * force) is fused
    into the scatter back to particle order and `kicked` is True; on the brute-force path the caller kicks."""
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, flat, cnt, ref_pos, side, nl, spans, \
        first, svel = ws
    nl[NL_SLOTS] = 0.0  # the slot-order arrays are used as scratch below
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
            fresh = gather_and_check(pos, order, ref_pos, spos) <= half * half
        if not fresh:
            _rebuild_list(pos, ws, fp, ip)
        clamps = _listed_pair_forces(ws, fp)
        _scatter_and_kick(sforce, order, fp[FP_G], force, vel, kick)
        kicked = True
    else:
        ncx, ncy = update_partition(pos, ws, fp, ip)
        _gather(pos, order, cell_of, spos, scell)
        clamps = grid_pair_forces(spos, scell, cell_start, ncx, ncy, fp[FP_LAM], fp[FP_R0], fp[FP_FLIMIT],
                                  sforce)
        _scatter_and_kick(sforce, order, fp[FP_G], force, vel, kick)
        kicked = True
    _add_spring(pos, vel, ip[IP_PICKED], fp, force, damp, kick, kicked)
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
def _book(stats, clamps, ncoll, removed, max_pen, bad, s):
    """Add one step to the call's statistics; a bad particle stops the call (returns True)."""
    stats[S_CLAMPS] += clamps
    stats[S_COLLISIONS] += ncoll
    stats[S_LOSS_COLLISION] += removed
    stats[S_MAX_PEN] = max(stats[S_MAX_PEN], max_pen)
    stats[S_STEPS] += 1
    if bad >= 0:
        stats[S_STATUS] = 1
        stats[S_BAD_PARTICLE] = bad
        stats[S_BAD_STEP] = s
        return True
    return False


@njit(cache=True)
def _book_damping(pos, old_pos, p, damp, stats):
    """The spring damping's work over the step (trapezoid), booked before the velocities change."""
    if p >= 0:
        stats[S_LOSS_DAMPING] -= 0.5 * ((damp[0] + damp[2]) * (pos[p, 0] - old_pos[p, 0])
                                        + (damp[1] + damp[3]) * (pos[p, 1] - old_pos[p, 1]))
    damp[0] = damp[2]
    damp[1] = damp[3]


@njit(cache=True, parallel=True)
def _kick_collide_drift(spos, svel, sforce, old_pos, old_vel, order, ref_pos, g, sp, dt, drift_next, friction,
                        table, all_bits, masks, geom, far, vfar, hit_obstacle, hit_contact, hit_normal, no_events,
                        no_count):
    """The rest of a velocity Verlet step and the start of the next, in one pass over the slots: gravity into
    the force (but for slot sp, the picked particle, whose force is already complete), the second half kick, the collisions, the guard, and (if drift_next) the next step's saved state
    and first half. Returns (collisions, energy removed, max penetration, lowest bad particle or -1, largest
    squared displacement from ref_pos)."""
    n = spos.shape[0]
    ix0 = int(geom[0])
    iy0 = int(geom[1])
    ncx = int(geom[2])
    ncy = int(geom[3])
    h = geom[4]
    inv_h = 1.0 / h
    collisions = 0
    removed = 0.0
    max_pen = 0.0
    bad = n
    worst = 0.0
    for k in prange(n):
        j = order[k]
        fx = sforce[k, 0]
        fy = sforce[k, 1]
        if k != sp:
            fy -= g
            sforce[k, 1] = fy
        vx = svel[k, 0] + 0.5 * dt * fx
        vy = svel[k, 1] + 0.5 * dt * fy
        x, y, vx, vy, nresp, rem, pen = collide_particle(
            k, j, spos[k, 0], spos[k, 1], vx, vy, old_pos, old_vel, sforce, friction, table, all_bits, masks, ix0,
            iy0, ncx, ncy, h, inv_h, hit_obstacle, hit_contact, hit_normal, no_events, no_count)
        collisions += nresp
        removed += rem
        max_pen = max(max_pen, pen)
        if not is_sane(x, y, vx, vy, far, vfar):
            bad = min(bad, j)
        elif drift_next:
            old_pos[k, 0] = x
            old_pos[k, 1] = y
            old_vel[k, 0] = vx
            old_vel[k, 1] = vy
            x, y, vx, vy = drift_particle(x, y, vx, vy, fx, fy, dt)
            worst = max(worst, displacement2(x, y, ref_pos, k))
        spos[k, 0] = x
        spos[k, 1] = y
        svel[k, 0] = vx
        svel[k, 1] = vy
    return collisions, removed, max_pen, (bad if bad < n else -1), worst


@njit(cache=True)
def _advance_verlet_sorted(state, ws, hits, fp, ip, nsteps, stats, backup):
    """Velocity Verlet on the neighbour-list path, the hot loop. For the whole call the state lives in slot
    order (ws[3] positions, ws[16] velocities, ws[5] forces, and old_pos/old_vel as the step's saved state): it
    is gathered from particle order once on entry and scattered back once on exit, and re-sorted (carrying
    `order` along) only when the list is rebuilt, so every pass of a step is sequential in memory. A step is
    two passes: the pair forces, then `_kick_collide_drift`, which also starts the next step. While the
    slot-order arrays still hold the state the last call ended with (NL_SLOTS: nothing has run compute_forces
    since, which the simulation does whenever the state or the parameters changed) the gathers on entry are
    skipped."""
    pos, vel, force, old_pos, old_vel, damp = state
    bpos, bvel = backup
    cell_of, cell_start, order, spos, scell, sforce, masks, geom, table, flat, cnt, ref_pos, side, nl, spans, \
        first, svel = ws
    hit_obstacle, hit_contact, hit_normal, no_events, no_count = hits
    dt = fp[FP_DT]
    half = 0.5 * fp[FP_SKIN]
    p = ip[IP_PICKED]
    if nl[NL_SLOTS] != 1.0:
        if nl[NL_VALID] == 1.0:
            gather(pos, order, spos)
        else:
            _rebuild_list(pos, ws, fp, ip)
        gather(vel, order, svel)
        gather(force, order, sforce)
    nl[NL_SLOTS] = 0.0
    sp = _slot_of(order, p)
    d2 = drift(spos, svel, sforce, old_pos, old_vel, dt, ref_pos)
    for s in range(nsteps):
        if not (nl[NL_VALID] == 1.0 and d2 <= half * half):
            _resort_and_rebuild(ws, old_pos, old_vel, fp, ip)
            sp = _slot_of(order, p)
        clamps = _listed_pair_forces(ws, fp)
        if sp >= 0:
            sforce[sp, 1] -= fp[FP_G]  # as on every path: pair, then gravity, then the spring
        _add_spring(spos, svel, sp, fp, sforce, damp, 0.0, False)
        _book_damping(spos, old_pos, sp, damp, stats)
        ncoll, removed, max_pen, bad, d2 = _kick_collide_drift(
            spos, svel, sforce, old_pos, old_vel, order, ref_pos, fp[FP_G], sp, dt, s + 1 < nsteps, fp[FP_FRICTION],
            table, ip[IP_ALLBITS], masks, geom, fp[FP_FAR], fp[FP_VFAR], hit_obstacle, hit_contact, hit_normal,
            no_events, no_count)
        if _book(stats, clamps, ncoll, removed, max_pen, bad, s):
            break
    if stats[S_STATUS] == 0:
        scatter(spos, order, pos, bpos)  # the state, and its backup for the next call, in one pass
        scatter(svel, order, vel, bvel)
        nl[NL_SLOTS] = 1.0
    else:
        scatter(spos, order, pos)
        scatter(svel, order, vel)
    scatter(sforce, order, force)


@njit(cache=True, parallel=True)
def same_state(a, b, c, d):
    """a == b and c == d elementwise, in one pass (NaN is never equal: a NaN state counts as changed)."""
    differ = 0
    for i in prange(a.shape[0]):
        differ += (a[i, 0] != b[i, 0]) | (a[i, 1] != b[i, 1]) | (c[i, 0] != d[i, 0]) | (c[i, 1] != d[i, 1])
    return differ == 0


@njit(cache=True)
def advance(state, ws, rk, hits, fp, ip, nsteps, stats, backup):
    """See the module docstring. `backup` = (bpos, bvel): after a call with no bad step they hold the final
    positions and velocities (the caller's rollback point for the next call); after a bad step they are left
    alone."""
    pos, vel, force, old_pos, old_vel, damp = state
    accx, accv = rk
    dt = fp[FP_DT]
    mode = ip[IP_INTEGRATOR]
    p = ip[IP_PICKED]
    if mode == 2 and ip[IP_PATH] == PATH_NEIGHBOR_LIST:
        if nsteps > 0:
            _advance_verlet_sorted(state, ws, hits, fp, ip, nsteps, stats, backup)
        else:
            _save(pos, vel, backup[0], backup[1])
        return
    for s in range(nsteps):
        if mode <= 2:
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
        _book_damping(pos, old_pos, p, damp, stats)
        geom = ws[7]
        ncoll, removed, max_pen, bad = collide_step(
            old_pos, old_vel, pos, vel, force, kick, fp[FP_FRICTION], ws[8], ip[IP_ALLBITS], ws[6], int(geom[0]),
            int(geom[1]), int(geom[2]), int(geom[3]), geom[4], fp[FP_FAR], fp[FP_VFAR], *hits)
        if _book(stats, clamps, ncoll, removed, max_pen, bad, s):
            return
    _save(pos, vel, backup[0], backup[1])
