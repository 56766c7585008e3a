"""The reference steppers: one step of explicit Euler, symplectic Euler, velocity Verlet or RK4 (unit mass, a = F).

Contract. `reference_step(s, ws, p)` advances `s` (a `sim.workspace.State`, particle order) by one step of
`p.integrator` and leaves in `s.force` the force at the new positions (sim.force_paths, any force path), with
`s.old_pos`, `s.old_vel` the state the step started from. It returns (clamped pairs, kick): the velocity kick
still owed (vel += kick * force), which the collision pass applies (velocity Verlet's second half kick on the
brute-force path; 0 otherwise). The steps read like their equations:

    euler             x' = x + v dt,          v' = v + a(x) dt                       order 1, not symplectic
    symplectic_euler  v' = v + a(x) dt,       x' = x + v' dt                         order 1, symplectic
    verlet            v* = v + a(x) dt/2,     x' = x + v* dt,  v' = v* + a(x') dt/2  order 2, symplectic
    rk4               classical Runge-Kutta on (x, v)                                 order 4, not symplectic

The hot path (velocity Verlet on the neighbour list) is `sim.fast_path`, which computes the same steps with the
state held in cell order; the engine (sim.engine) picks one or the other and runs the collision pass.
"""

from __future__ import annotations

from numba import njit, prange

from .codes import Integrator
from .force_paths import compute_forces
from .one_thread import one_thread


@njit(cache=True, inline="always")
def _move_row(a, rate, dt, i):
    a[i, 0] += dt * rate[i, 0]
    a[i, 1] += dt * rate[i, 1]


@njit(cache=True, parallel=True)
def move(a, rate, dt):
    """a += rate * dt (a position by a velocity, or a velocity by a force)."""
    if one_thread():  # (sim.one_thread: no parallel launch for one thread)
        for i in range(a.shape[0]):
            _move_row(a, rate, dt, i)
    else:
        for i in prange(a.shape[0]):
            _move_row(a, rate, dt, i)


@njit(cache=True, inline="always")
def _copy_rows(a, b, into_a, into_b, i):
    into_a[i, 0] = a[i, 0]
    into_a[i, 1] = a[i, 1]
    into_b[i, 0] = b[i, 0]
    into_b[i, 1] = b[i, 1]


@njit(cache=True, parallel=True)
def copy_pair(a, b, into_a, into_b):
    """into_a, into_b = a, b (two (N, 2) arrays at once, one pass)."""
    if one_thread():
        for i in range(a.shape[0]):
            _copy_rows(a, b, into_a, into_b, i)
    else:
        for i in prange(a.shape[0]):
            _copy_rows(a, b, into_a, into_b, i)


@njit(cache=True)
def save(s):
    """The step's starting point: old_pos, old_vel = pos, vel."""
    copy_pair(s.pos, s.vel, s.old_pos, s.old_vel)


# Every call of compute_forces passes its kick (0.0: none), and sim.force_paths passes listed_pair_forces its sums
# as np.bool_(False): an omitted argument, or a literal False, is a type of its own to numba and compiled a second
# copy of the callee (half_list_forces twice: 21.4 s against 12.4 s once, in a first start's warm-up of 133 s
# against 121 s, the two measured back to back by benchmarks/compile_times.py).
@njit(cache=True)
def euler(s, ws, p):
    save(s)
    move(s.pos, s.old_vel, p.dt)
    move(s.vel, s.force, p.dt)
    clamps, _ = compute_forces(s, ws, p, 0.0)
    return clamps, 0.0


@njit(cache=True)
def symplectic_euler(s, ws, p):
    save(s)
    move(s.vel, s.force, p.dt)
    move(s.pos, s.vel, p.dt)
    clamps, _ = compute_forces(s, ws, p, 0.0)
    return clamps, 0.0


@njit(cache=True)
def verlet(s, ws, p):
    save(s)
    move(s.vel, s.force, 0.5 * p.dt)
    move(s.pos, s.vel, p.dt)
    clamps, kicked = compute_forces(s, ws, p, 0.5 * p.dt)  # the grid paths fuse the second half kick
    return clamps, (0.0 if kicked else 0.5 * p.dt)


@njit(cache=True, inline="always")
def _rk_row(pos, vel, force, old_pos, old_vel, dx, dv, weight, advance_by, first, i):
    for a in range(2):
        kx = vel[i, a]
        kv = force[i, a]
        if first:
            dx[i, a] = weight * kx
            dv[i, a] = weight * kv
        else:
            dx[i, a] += weight * kx
            dv[i, a] += weight * kv
        if advance_by >= 0.0:
            pos[i, a] = old_pos[i, a] + advance_by * kx
            vel[i, a] = old_vel[i, a] + advance_by * kv
        else:
            pos[i, a] = old_pos[i, a] + dx[i, a]
            vel[i, a] = old_vel[i, a] + dv[i, a]


@njit(cache=True, parallel=True)
def _rk_stage(s, acc, weight, advance_by, first):
    """Add weight * k (k = (vel, force) at the current stage) to the accumulators and move the stage state to
    old + advance_by * k. With advance_by < 0 the accumulated step is applied instead."""
    pos = s.pos  # every array out of the tuples before the prange loop: writes through them there are lost
    vel = s.vel
    force = s.force
    old_pos = s.old_pos
    old_vel = s.old_vel
    dx = acc.dx
    dv = acc.dv
    if one_thread():
        for i in range(pos.shape[0]):
            _rk_row(pos, vel, force, old_pos, old_vel, dx, dv, weight, advance_by, first, i)
    else:
        for i in prange(pos.shape[0]):
            _rk_row(pos, vel, force, old_pos, old_vel, dx, dv, weight, advance_by, first, i)


@njit(cache=True)
def rk4(s, ws, p):
    """Classical RK4; k1 is the force already held for the current state."""
    dt = p.dt
    save(s)
    _rk_stage(s, ws.rk, dt / 6.0, 0.5 * dt, True)
    compute_forces(s, ws, p, 0.0)
    _rk_stage(s, ws.rk, dt / 3.0, 0.5 * dt, False)
    compute_forces(s, ws, p, 0.0)
    _rk_stage(s, ws.rk, dt / 3.0, dt, False)
    compute_forces(s, ws, p, 0.0)
    _rk_stage(s, ws.rk, dt / 6.0, -1.0, False)
    clamps, _ = compute_forces(s, ws, p, 0.0)
    return clamps, 0.0


@njit(cache=True)
def reference_step(s, ws, p):
    """One step of p.integrator (see module)."""
    if p.integrator == Integrator.EULER:
        return euler(s, ws, p)
    if p.integrator == Integrator.SYMPLECTIC_EULER:
        return symplectic_euler(s, ws, p)
    if p.integrator == Integrator.VERLET:
        return verlet(s, ws, p)
    return rk4(s, ws, p)
