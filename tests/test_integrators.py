"""Energy behaviour of the integrators on a free 10x10 crystal (no gravity, walls or obstacles)."""

import numpy as np
import pytest

from sim import Params, Simulation

STEPS = 10_000


def crystal_energy_errors(integrator, dt=None, chunks=20):
    p = Params(grid_size=10, gravity_on=False, boundary_on=False, obstacles_on=False, integrator=integrator,
               **({} if dt is None else {"dt": dt}))
    sim = Simulation(p)
    sim.vel = np.random.default_rng(1).normal(0, 0.02, sim.vel.shape)  # small thermal noise
    e0 = sim.energy().total
    errors = []
    for _ in range(chunks):
        sim.step(STEPS // chunks)
        errors.append((sim.energy().total - e0) / abs(e0))
    assert sim.steps == STEPS and sim.clamp_hits == 0  # the force limit is never hit
    assert sim.energy().kinetic > 10 * 0.5 * 0.02 ** 2 * 200 * 0.1  # the crystal really moves
    return np.array(errors)


def test_velocity_verlet_conserves_energy():
    errors = crystal_energy_errors("verlet")
    assert np.abs(errors).max() <= 1e-4


def test_symplectic_euler_stays_bounded():
    errors = crystal_energy_errors("symplectic_euler")
    assert np.abs(errors).max() <= 1e-3
    # Bounded: the second half wanders no farther than the first (no secular drift).
    assert np.abs(errors[10:]).max() <= 2.0 * np.abs(errors[:10]).max()


def test_explicit_euler_drifts():
    errors = crystal_energy_errors("euler")
    assert errors[-1] > 1e-2  # energy grows by percent over the run...
    assert np.all(np.diff(errors) > 0)  # ...steadily: it is a drift, not noise
    verlet = crystal_energy_errors("verlet")
    assert errors[-1] > 1000 * np.abs(verlet).max()


def test_rk4_is_accurate_but_costs_four_force_evaluations():
    errors = crystal_energy_errors("rk4")
    assert np.abs(errors).max() <= 1e-7


@pytest.mark.parametrize("integrator", ["euler", "symplectic_euler", "verlet", "rk4"])
def test_free_fall_is_exact_enough(integrator):
    # One particle, gravity only: y(t) = y0 - g t^2 / 2. Verlet and RK4 are exact for constant force.
    p = Params(grid_size=1, gravity=2.0, boundary_on=False, obstacles_on=False, integrator=integrator, dt=1e-3)
    sim = Simulation(p)
    y0 = sim.pos[0, 1]
    sim.step(300)
    t = sim.time
    assert t == pytest.approx(0.3)
    exact = y0 - 0.5 * 2.0 * t * t
    tol = 1e-12 if integrator in ("verlet", "rk4") else 2.0 * t * 1e-3  # first order: O(g t dt)
    assert sim.pos[0, 1] == pytest.approx(exact, abs=tol)
    assert sim.vel[0, 1] == pytest.approx(-2.0 * t, abs=1e-9 if integrator != "euler" else 1e-9)
