"""Invariants of collision handling over many random moves (hypothesis), and per-cell obstacle lists."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim import Params, Rect, Simulation, handle_collision, handle_collision_reference
from sim.partition import cell_box
from sim.shapes import seated
from sim.scene import scene_obstacles

SCENE = [shape for _, shape in scene_obstacles(Params())]  # floor, ceiling, walls, square, floating rect
PARTICLES_PER_CASE = 1000
CASES = 100  # 100 x 1000 = 100,000 particle moves per run


def outside_everything(points, shapes):
    inside = np.zeros(len(points), bool)
    for s in shapes:
        inside |= s.collision(points)
    return ~inside


def random_moves(seed, shapes, n=PARTICLES_PER_CASE):
    rng = np.random.default_rng(seed)
    old = rng.uniform(-0.02, 1.02, (4 * n, 2))
    old = old[outside_everything(old, shapes)][:n]
    step = rng.uniform(0.001, 0.06) * rng.normal(size=old.shape)
    new = old + step
    old_vel = rng.normal(0, 1, old.shape)
    # The new velocity: the old one plus a random "force" kick, sometimes leaving a face, sometimes not.
    new_vel = old_vel + rng.normal(0, 0.5, old.shape)
    return old, old_vel, new, new_vel, rng.uniform(0, 1)


def penetration(points, shapes):
    return max(float(s.penetration(points).max()) for s in shapes)


@settings(max_examples=CASES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_after_handle_collision_nothing_is_inside_and_no_energy_is_gained(seed):
    old, old_vel, new, new_vel, friction = random_moves(seed, SCENE)
    pos, vel = new.copy(), new_vel.copy()
    events = handle_collision(old, old_vel, pos, vel, friction, SCENE)
    assert len(old) >= PARTICLES_PER_CASE * 0.8
    # Nothing inside an obstacle or past a boundary.
    assert penetration(pos, SCENE) == 0.0
    # A response never gains kinetic energy over the new velocity's tangential part and the old one's normal part
    # (bounded by the sum of both kinetic energies) when friction <= 1.
    ke_after = 0.5 * (vel ** 2).sum(axis=1)
    ke_before = 0.5 * ((old_vel ** 2).sum(axis=1) + (new_vel ** 2).sum(axis=1))
    assert np.all(ke_after <= ke_before * (1 + 1e-12) + 1e-300)
    # Particles that did not collide are untouched.
    hit = np.zeros(len(pos), bool)
    hit[events.particle] = True
    assert np.array_equal(pos[~hit], new[~hit]) and np.array_equal(vel[~hit], new_vel[~hit])
    # The Python classes (the readable statement of the rule) give the same result as the compiled kernel.
    ref_pos, ref_vel = new.copy(), new_vel.copy()
    ref_events = handle_collision_reference(old, old_vel, ref_pos, ref_vel, friction, SCENE)
    np.testing.assert_allclose(pos, ref_pos, rtol=0, atol=1e-14)
    np.testing.assert_allclose(vel, ref_vel, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(events.particle, ref_events.particle)
    np.testing.assert_array_equal(events.obstacle, ref_events.obstacle)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), fric=st.sampled_from([0.0, 1.0]))
def test_friction_extremes_on_random_rects(seed, fric):
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(0.1, 0.6, 2)
    shapes = [Rect(x0, y0, x0 + rng.uniform(0.05, 0.3), y0 + rng.uniform(0.05, 0.3))]
    old, old_vel, new, new_vel, _ = random_moves(seed, shapes)
    vel = new_vel.copy()
    events = handle_collision(old, old_vel, new, vel, fric, shapes)
    assert penetration(new, shapes) == 0.0
    idx = events.particle
    n = events.normal
    responded = np.einsum("ij,ij->i", new_vel[idx], n) <= 0  # the new velocity did not leave the face
    vn_after = np.einsum("ij,ij->i", vel[idx], n)[responded]
    vn_before = np.einsum("ij,ij->i", old_vel[idx], n)[responded]
    np.testing.assert_allclose(vn_after, -fric * vn_before, atol=1e-12)


def test_cell_obstacle_lists_are_exactly_the_overlapping_obstacles():
    empty = listed = 0
    rng = np.random.default_rng(7)
    spread = rng.uniform(-0.1, 1.1, (3000, 2))  # particles all over the box (and a little outside)
    for params in (Params(), Params(r0=0.01), Params(r0=0.003, boundary_on=False)):
        sim = Simulation(params, positions=spread)
        sim.cell_of()
        grid = sim.grid
        masks = sim.cell_obstacles()
        assert len(masks) == grid.ncx * grid.ncy
        for c in range(grid.ncx * grid.ncy):
            box = cell_box(grid, c)
            # (the shapes as the rule meets them: the box on the floor reaches below it, sim.shapes.seated)
            expected = sum(1 << m for m, s in enumerate(seated(sim.obstacles)) if s.intersect(*box))
            assert masks[c] == expected, (c, box)
        empty += np.count_nonzero(masks == 0)
        listed += np.count_nonzero(masks)
    assert empty > 0 and listed > 0  # cells with nothing to test, and cells with obstacles
