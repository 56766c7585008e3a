"""The hot path: velocity Verlet on the neighbour list, with the state held in slot (cell) order for a whole call.

Contract. `advance_verlet_sorted(s, ws, p, nsteps, stats)` computes the same steps as `sim.integrators.verlet`
followed by the collision pass (sim.engine), and is indistinguishable from outside (tests/test_fast_path.py):
particle indices, collision hits and the guard's report are by particle, and a run split into calls gives the
same bits as one call. How: the state is gathered from particle order into `ws.slots` once on entry, scattered
back once on exit, and re-sorted (carrying `order` along) only when the list is rebuilt, so every pass of a
step is sequential in memory. A step is two passes: the pair forces (sim.neighbors), then
`kick_collide_drift`, which finishes the step and starts the next. While the slot-order arrays still hold the
state the last call ended with (the list status' `slots_current`: nothing has run `compute_forces` since,
which the engine does whenever the state or the parameters changed) the gathers on entry are skipped.
"""

from __future__ import annotations

from numba import njit, prange

from .codes import Precision, StepStatus
from .collision import Motion, PassResult, collide_particle, collider, is_sane, record_hit
from .force_paths import add_spring
from .forces import Spring
from .ledger import book_damping, book_step
from .thermostat import apply_bath, bath_applies
from .one_thread import one_thread
from .neighbors import (displacement2, gather, listed_pair_forces, moved_pair_change, rebuild_list,
                        resort_and_rebuild, scatter)
from .workspace import State


@njit(cache=True, inline="always")
def drift_particle(m, fx, fy, dt):
    """Velocity Verlet's first half for one particle: v += F dt/2, x += v dt."""
    vx = m.vx + 0.5 * dt * fx
    vy = m.vy + 0.5 * dt * fy
    return Motion(m.x + dt * vx, m.y + dt * vy, vx, vy)


@njit(cache=True, inline="always")
def _drift_slot(pos, vel, force, old_pos, old_vel, dt, ref_pos, k):
    m = Motion(pos[k, 0], pos[k, 1], vel[k, 0], vel[k, 1])
    old_pos[k, 0] = m.x
    old_pos[k, 1] = m.y
    old_vel[k, 0] = m.vx
    old_vel[k, 1] = m.vy
    m = drift_particle(m, force[k, 0], force[k, 1], dt)
    vel[k, 0] = m.vx
    vel[k, 1] = m.vy
    pos[k, 0] = m.x
    pos[k, 1] = m.y
    return displacement2(m.x, m.y, ref_pos, k)


@njit(cache=True, parallel=True)
def drift(s, dt, ref_pos):
    """Save the old state and do velocity Verlet's first half, in slot order; returns the largest squared
    displacement from ref_pos."""
    pos = s.pos  # every array out of the tuple before the prange loop: writes through it there are lost
    vel = s.vel
    force = s.force
    old_pos = s.old_pos
    old_vel = s.old_vel
    worst = 0.0
    if one_thread():  # (sim.one_thread: no parallel launch for one thread)
        for k in range(pos.shape[0]):
            worst = max(worst, _drift_slot(pos, vel, force, old_pos, old_vel, dt, ref_pos, k))
    else:
        for k in prange(pos.shape[0]):
            worst = max(worst, _drift_slot(pos, vel, force, old_pos, old_vel, dt, ref_pos, k))
    return worst


@njit(cache=True, parallel=True)
def kick_collide_drift(s, order, ref_pos, c, hits, p, sp, drift_next, moved_from, moved, track):
    """The rest of a velocity Verlet step and the start of the next, in one pass over the slots of `s` (slot
    order; c: its Collider, hits by particle into `hits`): gravity into the force (but for slot sp, the picked
    particle, whose force is already complete), the second half kick, the collisions, the guard, and (if
    drift_next) the next step's saved state and first half. With `track`, a slot a collision moves is marked in
    `moved` with the position it had in `moved_from` (for sim.neighbors.moved_pair_change). Returns a
    PassResult (worst: the largest squared displacement from ref_pos)."""
    pos = s.pos  # every array out of the tuple before the prange loop: writes through it there are lost
    vel = s.vel
    force = s.force
    old_pos = s.old_pos
    old_vel = s.old_vel
    g = p.gravity
    dt = p.dt
    far = p.far
    vfar = p.vfar
    n = pos.shape[0]
    collisions = 0
    removed = 0.0
    max_pen = 0.0
    impulse = 0.0
    bad = n
    worst = 0.0
    for k in prange(n):
        j = order[k]
        fx = force[k, 0]
        fy = force[k, 1]
        if k != sp:
            fy -= g
            force[k, 1] = fy
        kicked = Motion(pos[k, 0], pos[k, 1], vel[k, 0] + 0.5 * dt * fx, vel[k, 1] + 0.5 * dt * fy)
        r = collide_particle(k, j, kicked, c)
        collisions += r.responses
        removed += r.removed
        max_pen = max(max_pen, r.penetration)
        impulse += r.impulse
        if r.responses > 0:
            record_hit(hits, j, r)
            if track:
                moved[k] = 1
                moved_from[k, 0] = kicked.x
                moved_from[k, 1] = kicked.y
        m = Motion(r.x, r.y, r.vx, r.vy)
        if not is_sane(m, far, vfar):
            bad = min(bad, j)
        elif drift_next:
            old_pos[k, 0] = m.x
            old_pos[k, 1] = m.y
            old_vel[k, 0] = m.vx
            old_vel[k, 1] = m.vy
            m = drift_particle(m, fx, fy, dt)
            worst = max(worst, displacement2(m.x, m.y, ref_pos, k))
        pos[k, 0] = m.x
        pos[k, 1] = m.y
        vel[k, 0] = m.vx
        vel[k, 1] = m.vy
    return PassResult(collisions, removed, max_pen, (bad if bad < n else -1), impulse, worst)


@njit(cache=True)
def slot_of(order, particle):
    """The slot holding `particle` (-1 for none)."""
    if particle < 0:
        return -1
    for k in range(order.shape[0]):
        if order[k] == particle:
            return k
    return -1


@njit(cache=True)
def advance_verlet_sorted(s, ws, p, bath, nsteps, stats, sums=False):
    """See the module docstring. `s` is in particle order; `ws.backup` receives the final state after a call
    with no bad step. A step after which the heat bath acts (sim.thermostat) ends without the fused drift: the
    bath rescales the step's final velocities, then the next step's drift runs on its own. With `sums` the last
    step's force pass also sums the pair energy and virial into `stats` (sim.ledger), of the positions the forces
    were taken at, and the pairs of the particles a collision then moved are corrected to where it put them
    (sim.neighbors.moved_pair_change: exact to rounding, a few microseconds where another pass over the list
    cost a tenth of a step)."""
    slots = ws.slots
    order = ws.sort.order
    nl = ws.nlist
    st = nl.status[0]
    half = 0.5 * p.skin
    mixed = p.precision == Precision.MIXED
    if not st.slots_current:
        if st.valid:
            gather(s.pos, order, slots.pos)
        else:
            rebuild_list(s.pos, ws, p)
        gather(s.vel, order, slots.vel)
        gather(s.force, order, slots.force)
    st.slots_current = False
    in_slots = State(slots.pos, slots.vel, slots.force, s.old_pos, s.old_vel, s.damping)
    spring = p.spring
    sp = slot_of(order, spring.particle)
    d2 = drift(in_slots, p.dt, nl.ref_pos)
    applications = 0
    for step in range(nsteps):
        if not (st.valid and d2 <= half * half):
            resort_and_rebuild(ws, s.old_pos, s.old_vel, p)
            sp = slot_of(order, spring.particle)
        more = step + 1 < nsteps
        clamps, pair_energy, pair_virial, summed = listed_pair_forces(ws, p.law, sums and not more, mixed)
        if sp >= 0:
            slots.force[sp, 1] -= p.gravity  # as on every path: pair, then gravity, then the spring
        add_spring(in_slots, Spring(sp, spring.tx, spring.ty, spring.k, spring.damping, spring.rest), 0.0, False)
        book_damping(in_slots, sp, stats)
        c = collider(s.old_pos, s.old_vel, slots.force, p.friction, ws)  # a rebuild may re-choose the grid
        bathed = bath_applies(bath, step)
        result = kick_collide_drift(in_slots, order, nl.ref_pos, c, ws.hits, p, sp, more and not bathed,
                                    slots.moved_from, slots.moved, summed)
        d2 = result.worst
        if summed:
            exact = True
            if result.collisions > 0:  # a collision projected particles off the positions the sums were taken at
                d_energy, d_virial, exact = moved_pair_change(slots, ws.sort.cell_start, st.ncx, st.ncy, p.law,
                                                              nl.ref_pos, half * half)
                pair_energy += d_energy
                pair_virial += d_virial
            stats[0].pair_energy = pair_energy
            stats[0].pair_virial = pair_virial
            stats[0].sums_valid = 1 if exact else 0
        if book_step(stats, clamps, result, step):
            break
        if bathed:
            apply_bath(slots.vel, bath, applications, stats)
            applications += 1
            if more:
                d2 = drift(in_slots, p.dt, nl.ref_pos)
    if stats[0].status == StepStatus.OK:
        scatter(slots.pos, order, s.pos, ws.backup.pos)  # the state, and its backup for the next call, in one pass
        scatter(slots.vel, order, s.vel, ws.backup.vel)
        st.slots_current = True
    else:
        scatter(slots.pos, order, s.pos)
        scatter(slots.vel, order, s.vel)
    scatter(slots.force, order, s.force)
