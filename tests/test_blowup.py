"""The blow-up guard: a non-finite or flung-out particle stops the run with the particle and the step."""

import numpy as np
import pytest

from sim import BlowUp, Params, Simulation
from lab.headless import run_headless
from lab.session import Session


def unstable_params():
    # A huge time step for a stiff pair law with no force limit to speak of: explicit Euler explodes.
    return Params(grid_size=6, lambda_=100.0, force_limit=1e12, dt=0.01, integrator="euler", gravity_on=False,
                  boundary_on=False, obstacles_on=False)


def test_blowup_names_particle_and_step_and_keeps_last_finite_state():
    sim = Simulation(unstable_params())
    sim.vel = np.random.default_rng(3).normal(0, 0.5, sim.vel.shape)
    with pytest.raises(BlowUp) as exc:
        for _ in range(1000):
            sim.step(10)
    err = exc.value
    assert 0 <= err.particle < sim.n
    assert err.step >= 1
    assert f"particle {err.particle}" in str(err) and f"step {err.step}" in str(err)
    assert "time step" in str(err)  # says what to try
    # The state held is the last good one: finite everywhere, and exactly one step before the bad one.
    assert np.all(np.isfinite(sim.pos)) and np.all(np.isfinite(sim.vel))
    assert sim.steps == err.step - 1
    # Stepping once more from it reproduces the blow-up at the same step (the replay is deterministic).
    with pytest.raises(BlowUp) as again:
        sim.step(1)
    assert again.value.step == err.step and again.value.particle == err.particle


def test_nan_written_into_the_state_is_refused():
    sim = Simulation()
    p = sim.pos.copy()
    p[4, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        sim.pos = p


def test_nan_in_place_is_caught_at_the_next_step():
    sim = Simulation(Params(obstacles_on=False))
    sim.vel[7, 1] = np.inf  # written straight into the array, bypassing the setter
    with pytest.raises(BlowUp) as exc:
        sim.step(5)
    assert exc.value.particle == 7 and exc.value.step == 1
    assert "non-finite" in exc.value.reason


def test_flung_out_particle_is_caught():
    sim = Simulation(Params(grid_size=2, boundary_on=False, obstacles_on=False, gravity_on=False))
    sim.vel[2] = (5e3, 0.0)  # half a box width per step: past 100 box widths within 200 steps
    with pytest.raises(BlowUp) as exc:
        sim.step(1000)
    assert exc.value.particle == 2
    assert "flung out" in exc.value.reason
    assert np.all(np.abs(sim.pos) < 100)


def test_runaway_speed_inside_walls_is_caught():
    # With the boundary on, walls keep even an exploded particle inside the box; its speed gives it away.
    sim = Simulation(Params(grid_size=2, obstacles_on=False, gravity_on=False))
    sim.vel[1] = (0.0, 3e4)  # three box widths per step
    with pytest.raises(BlowUp) as exc:
        sim.step(10)
    assert exc.value.particle == 1 and exc.value.step == 1
    assert "faster than a box width per step" in exc.value.reason


@pytest.mark.parametrize("path", ["brute", "cells", "neighbor_list"])
def test_coincident_particles_are_reported_not_raised_as_an_arithmetic_error(path):
    # Two particles on the same spot: the pair's direction is undefined and its force infinite. Every path
    # reports it through the guard (particle and step), not as a ZeroDivisionError from the pair kernel.
    pos = np.array([[0.5, 0.5], [0.5, 0.5]] + [[0.1 + 0.03 * i, 0.8] for i in range(20)])
    sim = Simulation(Params(gravity_on=False), positions=pos, force_path=path)
    with pytest.raises(BlowUp) as exc:
        sim.step(3)
    assert exc.value.particle in (0, 1) and exc.value.step == 1
    assert np.all(np.isfinite(sim.pos))


def test_particles_on_one_point_are_found_named_and_warned_of_at_the_end_of_a_run():
    # A collision can project several particles onto one box corner (a new user's run at dt = 0.01 ended with
    # 24 on 6 points): the state is finite, so no blow-up, but their pair has no direction and the virial is NaN.
    # The report said "pressure virial nan" and nothing else; psi6 was NaN too.
    spread = [[0.2 + 0.05 * i, 0.5] for i in range(10)]
    pos = np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0], [0.6, 0.9], [0.0, 0.0], [1.0, 1.0]] + spread)
    sim = Simulation(Params(gravity_on=False, obstacles_on=False), positions=pos)
    assert [g.tolist() for g in sim.coincident()] == [[0, 2, 4], [1, 5]]  # by point: (0, 0) before (1, 1)
    assert np.isfinite(sim.psi6())  # a bond with no direction is left out
    told = []
    report = run_headless(Session(sim), 0, notify=told.append)
    assert report["coincident"] == [[0, 2, 4], [1, 5]] and report["pressure_virial"] is None
    assert not report["nan"] and report["blowup"] is None
    line = "5 particles sit on 2 shared point(s) (particles 0, 2, 4 at (0, 0))"
    assert line in told[-1] and line in report["warnings"][-1]
    apart = Simulation(Params(gravity_on=False, obstacles_on=False), positions=np.array(spread))
    assert apart.coincident() == [] and run_headless(Session(apart), 0)["coincident"] == []
    signed = Simulation(Params(gravity_on=False, obstacles_on=False),
                        positions=np.array([[0.0, 0.5], [-0.0, 0.5]] + spread))
    assert [g.tolist() for g in signed.coincident()] == [[0, 1]]  # -0.0 and 0.0 are one point
