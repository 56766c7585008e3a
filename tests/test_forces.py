"""The pair law, the grid path against brute force, and Newton's third law."""


import numpy as np
import pytest

from sim import Params, Simulation
from sim import forces as F

R0 = 0.02
FREE = dict(gravity_on=False, boundary_on=False, obstacles_on=False)


def smoothed_U(r, lam=1.0, r0=R0):
    return F.smoothed_energy(r, lam, r0)


def smoothed_F(r, lam=1.0, r0=R0):
    return F.smoothed_force(r, lam, r0)


def test_law_is_smooth_at_the_cutoff():
    rc = 2 * R0
    force_scale = 1.0 / R0  # lambda / r0
    assert abs(smoothed_U(rc)) < 1e-12
    assert abs(smoothed_F(rc)) < 1e-12 * force_scale
    # Just inside the cutoff both are small and go to zero continuously (linearly in the distance to rc).
    for eps in (1e-4, 1e-6):
        assert abs(smoothed_U(rc * (1 - eps))) < 10 * eps ** 2
        assert abs(smoothed_F(rc * (1 - eps))) < 10 * eps * force_scale


def test_law_is_lennard_jones_near_r0():
    # The minimum is within 0.3% of r0; the smoothing makes the well 10% shallower (0.90 lambda, see sim.forces).
    rs = np.linspace(0.9 * R0, 1.1 * R0, 20001)
    us = np.array([smoothed_U(r) for r in rs])
    r_min = rs[np.argmin(us)]
    assert abs(r_min / R0 - 1) < 3e-3
    assert -us.min() == pytest.approx(0.90, abs=0.005)
    # Repulsive inside, attractive outside the minimum.
    assert smoothed_F(0.9 * R0) > 0 > smoothed_F(1.2 * R0)


@pytest.mark.parametrize("r_over_r0", [0.8, 0.95, 1.0, 1.1, 1.3, 1.7, 1.99])
def test_force_is_minus_dU_dr(r_over_r0):
    r = r_over_r0 * R0
    h = 1e-6 * R0
    fd = -(smoothed_U(r + h) - smoothed_U(r - h)) / (2 * h)
    assert smoothed_F(r) == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_system_force_is_minus_gradient_of_energy(rng):
    # A jittered 4x4 block: the net force on each particle equals -dE/dx by central differences (HOOMD: 1e-5).
    block = np.stack(np.meshgrid(np.arange(4), np.arange(4)), -1).reshape(-1, 2) * R0 + 0.3
    pos = block + rng.normal(0, 0.05 * R0, block.shape)
    params = Params(r0=R0, lambda_=1.0, force_limit=1e9, gravity=2.0, **{**FREE, "gravity_on": True})
    sim = Simulation(params, positions=pos)
    forces = sim.forces()
    h = 1e-7
    for i in (0, 5, 10, 15):
        for a in (0, 1):
            p = pos.copy()
            p[i, a] += h
            sim.pos = p
            e_plus = sim.energy().total
            p[i, a] -= 2 * h
            sim.pos = p
            e_minus = sim.energy().total
            fd = -(e_plus - e_minus) / (2 * h)
            assert forces[i, a] == pytest.approx(fd, rel=1e-5, abs=1e-6 * np.abs(forces).max())


def test_clamped_force_is_minus_gradient_of_the_clamped_potential():
    # With a limit far below the largest attraction both the repulsive clamp and the attractive band are active.
    lam, lim = 1.0, 20.0
    law = F.pair_law(lam, R0, lim)
    assert law.r_rep < R0 < law.ra < law.rb < 2 * R0  # r_rep < r0 < ra < rb < rc
    U = lambda r: F.limited_energy(r, law)
    for r in np.linspace(0.5 * R0, 1.99 * R0, 157):
        f = F.limited_force(r, law)
        h = 1e-7 * R0
        fd = -(U(r + h) - U(r - h)) / (2 * h)
        assert f == pytest.approx(fd, rel=1e-4, abs=1e-6 * lim)
        assert abs(f) <= lim * (1 + 1e-12)


def random_config(rng, n, spread):
    """Clustered and uniform particles, some far outside the unit box."""
    pos = rng.uniform(-spread, 1 + spread, (n, 2))
    k = n // 3
    pos[:k] = 0.5 + rng.normal(0, 0.05, (k, 2))
    return pos


@pytest.mark.parametrize("path", ["cells", "neighbor_list"])
@pytest.mark.parametrize("n", [1, 2, 3, 17, 200, 1500, 6000, 20000])
def test_grid_matches_brute_force(rng, n, path):
    pos = random_config(rng, n, spread=3.0 if n < 5000 else 0.5)
    params = Params(r0=R0, lambda_=0.7, force_limit=50.0, **FREE)
    sim = Simulation(params, positions=pos, force_path=path)
    grid = sim.forces()
    ref = sim.forces_reference()
    scale = max(np.abs(ref).max(), 1e-300)
    assert np.abs(grid - ref).max() <= 1e-10 * scale
    if n >= 200:
        assert np.count_nonzero(ref) > 0  # the configuration has interacting pairs


def test_neighbor_list_stays_exact_while_particles_move(rng):
    # A hot crystal: particles move, the list is reused between rebuilds and rebuilt when the skin is used up.
    params = Params(grid_size=30, **FREE)
    sim = Simulation(params, force_path="neighbor_list")
    sim.vel = rng.normal(0, 0.05, sim.vel.shape)
    worst = 0.0
    for _ in range(30):
        sim.step(7)
        ref = sim.forces_reference()
        worst = max(worst, np.abs(sim.forces() - ref).max() / np.abs(ref).max())
    assert worst <= 1e-10
    assert 1 <= sim.list_rebuilds < sim.steps  # it was reused, and it was rebuilt


def test_neighbor_list_overflow_falls_back_and_grows():
    # 400 particles in a tiny clump: far more neighbours than the list has room for.
    pos = 0.5 + np.random.default_rng(5).normal(0, 0.3 * R0, (400, 2))
    sim = Simulation(Params(r0=R0, lambda_=0.01, force_limit=5.0, **FREE), positions=pos,
                     force_path="neighbor_list")
    f = sim.forces()
    assert np.abs(f - sim.forces_reference()).max() <= 1e-10 * np.abs(f).max()
    sim.step(1)  # overflows: the list grows after this call
    before = sim.list_rebuilds
    sim.step(10)
    # An incomplete list is invalid and rebuilt at every step; the grown one is complete and reused (the clump
    # barely moves in 10 steps: one rebuild, for the list made invalid by growing).
    assert sim.list_rebuilds - before <= 2
    sim.step(1)
    assert np.abs(sim.forces() - sim.forces_reference()).max() <= 1e-10 * np.abs(sim.forces()).max()


@pytest.mark.parametrize("path", ["brute", "cells", "neighbor_list"])
def test_every_force_path_steps_the_same(path):
    # Ten steps of the demo block: every path gives the same trajectory to rounding.
    ref = Simulation(Params(grid_size=12), force_path="brute")
    sim = Simulation(Params(grid_size=12), force_path=path)
    ref.step(10)
    sim.step(10)
    np.testing.assert_allclose(sim.pos, ref.pos, rtol=0, atol=1e-12)


def test_grid_matches_brute_force_far_outside_the_partition_region(rng):
    # Pairs far outside [-1, 2]^2 are clamped into edge cells and must still all be found.
    cluster = rng.normal(0, 0.01, (300, 2))
    pos = np.concatenate([cluster + (50.0, -30.0), cluster + (-20.0, 7.0), cluster + 0.5])
    sim = Simulation(Params(r0=R0, lambda_=1.0, force_limit=1e6, **FREE), positions=pos)
    grid, ref = sim.forces(), sim.forces_reference()
    assert np.abs(ref[:300]).max() > 0
    assert np.abs(grid - ref).max() <= 1e-10 * np.abs(ref).max()


def test_pair_energy_grid_matches_brute_force(rng):
    pos = random_config(rng, 3000, spread=0.5)
    sim = Simulation(Params(r0=R0, lambda_=0.7, force_limit=50.0, **FREE), positions=pos)
    assert sim.pair_energy() == pytest.approx(sim.pair_energy_reference(), rel=1e-10)


def test_force_limit_clamps_and_counts():
    pos = np.array([[0.5, 0.5], [0.5 + 0.5 * R0, 0.5]])
    sim = Simulation(Params(r0=R0, lambda_=1.0, force_limit=10.0, **FREE), positions=pos)
    f = sim.forces()
    assert f[0] == pytest.approx([-10.0, 0.0])  # repelled to the left with exactly the limit
    assert f[1] == pytest.approx([10.0, 0.0])
    stats = sim.step(1)
    assert stats.clamp_hits == 1
    # Far apart: no force, no clamp.
    sim2 = Simulation(Params(r0=R0, force_limit=10.0, **FREE), positions=np.array([[0.2, 0.5], [0.8, 0.5]]))
    assert np.all(sim2.forces() == 0) and sim2.step(1).clamp_hits == 0


def test_gravity_and_spring():
    sim = Simulation(Params(r0=R0, gravity=3.0, spring_k=50.0, spring_damping=0.0, spring_rest_length=0.1,
                            **{**FREE, "gravity_on": True}), positions=np.array([[0.5, 0.5]]))
    assert sim.forces()[0] == pytest.approx([0.0, -3.0])
    assert sim.pick(0.51, 0.49) == 0
    sim.drag_to(0.8, 0.9)  # the spring is 0.5 long: 0.4 past its rest length, pulling toward the target
    d = np.array([0.8, 0.9]) - sim.pos[0]
    expected = 50.0 * (np.linalg.norm(d) - 0.1) * d / np.linalg.norm(d) + [0.0, -3.0]
    assert sim.forces()[0] == pytest.approx(expected)
    assert sim.forces_reference()[0] == pytest.approx(expected)
    sim.release()
    assert sim.forces()[0] == pytest.approx([0.0, -3.0])


def test_newtons_third_law_conserves_momentum(rng):
    # 10x10 jittered block, no gravity, walls or obstacles: total momentum stays put over 1,000 steps.
    params = Params(grid_size=10, **FREE)
    sim = Simulation(params)
    sim.vel = rng.normal(0, 0.05, sim.vel.shape)
    sim.vel = sim.vel - sim.vel.mean(axis=0) + [0.01, -0.02]
    p0 = sim.momentum().copy()
    for _ in range(10):
        sim.step(100)
        assert np.abs(sim.momentum() - p0).max() < 1e-10
    assert sim.steps == 1000
    assert np.abs(sim.pos - Simulation(params).pos).max() > 1e-3  # it really moved


# The pair law at fixed distances, from the closed form of sim.forces with lambda = 1, r0 = 1 (rc = 2):
#   U(r) = x^6 - 2 x^3 - U_LJ(rc) - (r^2 - rc^2) G_c,   F(r) = 12 (x^6 - x^3) / r + 2 r G_c,   x = 1 / r^2,
#   U_LJ(rc) = 1/4096 - 2/64,   G_c = 378/16384,
# evaluated in exact rational arithmetic (Python's fractions) and rounded to float64 once. Columns: r / r0,
# U / lambda, F r0 / lambda. Reference values as data (HOOMD's forces_and_energies.json), not from the code.
PAIR_LAW_TABLE = [
    (0.9, -0.11804341336131673, 22.161924831155552),
    (1.0, -0.8997802734375, 0.046142578125),
    (1.1, -0.7149422865378231, -2.631168025990725),
    (1.2, -0.4675709392011531, -2.1720421252076902),
    (1.5, -0.09649502853417127, -0.5714593213696494),
    (1.9, -0.0020562188402718567, -0.04372300670502556),
]


@pytest.mark.parametrize("r_over_r0,u,f", PAIR_LAW_TABLE)
def test_pair_law_matches_the_reference_table(r_over_r0, u, f):
    lam, r0 = 0.3, 0.05  # U scales with lambda, F with lambda / r0
    r = r_over_r0 * r0
    assert F.smoothed_energy(r, lam, r0) == pytest.approx(lam * u, rel=1e-12)
    assert F.smoothed_force(r, lam, r0) == pytest.approx(lam / r0 * f, rel=1e-12)
    # Two particles at distance r through the public API (no limit in reach): the force on each, the energy.
    sim = Simulation(Params(r0=r0, lambda_=lam, force_limit=1e6, **FREE),
                     positions=np.array([[0.5, 0.5], [0.5 + r, 0.5]]))
    assert sim.forces()[0] == pytest.approx([-lam / r0 * f, 0.0], rel=1e-12, abs=1e-12)
    assert sim.pair_energy() == pytest.approx(lam * u, rel=1e-12)


@pytest.mark.parametrize("path", ["cells", "neighbor_list"])
def test_asking_for_the_forces_between_steps_leaves_the_run_as_it_would_have_been(path):
    # The block falls onto the floor and the obstacles: at the end of many calls a collision has just moved
    # particles, and the force a run carries into its next step is the one taken before it did. forces() (what
    # run --verify asks every K-th step) gives the forces where the particles are now, without that force, the
    # neighbour list or the run's change count seeing it: the run with the checks ends bit for bit as the one
    # without (it had ended 7.5e-10 away after one check, and 0.1 r0 away after 6,000 steps of checks).
    params = Params(grid_size=20)
    plain, checked = Simulation(params, force_path=path), Simulation(params, force_path=path)
    differed = 0
    for _ in range(60):
        plain.step(50)
        checked.step(50)
        carried = checked.force.copy()
        now = checked.forces()
        differed += not np.array_equal(now, carried)
        np.testing.assert_array_equal(checked.force, carried)
        assert np.abs(now - checked.forces_reference()).max() <= 1e-10 * np.abs(now).max()
    assert checked.collisions > 0 and differed > 0  # the checks came where a collision had moved particles
    np.testing.assert_array_equal(checked.pos, plain.pos)
    np.testing.assert_array_equal(checked.vel, plain.vel)
    assert checked.changes == plain.changes and checked.list_rebuilds == plain.list_rebuilds
