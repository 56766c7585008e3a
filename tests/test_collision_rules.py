"""The seed's collision rule (section D), case by case, through both the compiled kernel and the classes."""

import numpy as np
import pytest

from sim import Plane2D, Rect, handle_collision, handle_collision_reference

BOX = Rect(0.4, 0.4, 0.6, 0.6)
FLOOR = Plane2D((0.0, 0.0), (0.0, 1.0))


def collide(old_pos, old_vel, new_pos, new_vel, friction, shapes):
    """Run one particle through both paths; check they agree; return (pos, vel, events)."""
    args = [np.array([v], dtype=np.float64) for v in (old_pos, old_vel, new_pos, new_vel)]
    ref = [a.copy() for a in args]
    events = handle_collision(*args, friction, shapes)
    ref_events = handle_collision_reference(*ref, friction, shapes)
    np.testing.assert_allclose(args[2], ref[2], rtol=0, atol=1e-15)
    np.testing.assert_allclose(args[3], ref[3], rtol=0, atol=1e-15)
    assert list(events.obstacle) == list(ref_events.obstacle)
    return args[2][0], args[3][0], events


# (old position, new position, the face that must respond: its normal and the projected position)
REGIONS = {
    "left":   ((0.35, 0.50), (0.42, 0.52), (-1, 0), (0.40, 0.52)),
    "right":  ((0.65, 0.50), (0.58, 0.47), (1, 0), (0.60, 0.47)),
    "bottom": ((0.50, 0.35), (0.47, 0.43), (0, -1), (0.47, 0.40)),
    "top":    ((0.50, 0.65), (0.53, 0.57), (0, 1), (0.53, 0.60)),
}


@pytest.mark.parametrize("region", list(REGIONS))
@pytest.mark.parametrize("friction", [0.0, 0.5, 1.0])
def test_side_regions_use_their_face(region, friction):
    old, new, normal, projected = REGIONS[region]
    n = np.array(normal, float)
    old_vel = -0.8 * n + np.array([n[1], -n[0]]) * 0.3   # into the face, with a tangential part
    new_vel = old_vel * 1.1                              # still into the face
    pos, vel, ev = collide(old, old_vel, new, new_vel, friction, [BOX])
    assert pos == pytest.approx(projected, abs=1e-15)
    vn = old_vel @ n
    expected = new_vel - (new_vel @ n) * n - friction * vn * n  # the new tangential part, the old normal reversed
    assert vel == pytest.approx(expected, abs=1e-15)
    assert list(ev.normal[0]) == pytest.approx(normal)
    assert list(ev.contact[0]) == pytest.approx(projected)


# Corner regions: (old position, new position nearer the x-face, new position nearer the y-face)
CORNERS = {
    "bottom_left":  ((0.35, 0.35), (0.402, 0.41), (0.41, 0.402), (-1, 0), (0, -1)),
    "bottom_right": ((0.65, 0.35), (0.598, 0.41), (0.59, 0.402), (1, 0), (0, -1)),
    "top_left":     ((0.35, 0.65), (0.402, 0.59), (0.41, 0.598), (-1, 0), (0, 1)),
    "top_right":    ((0.65, 0.65), (0.598, 0.59), (0.59, 0.598), (1, 0), (0, 1)),
}


@pytest.mark.parametrize("corner", list(CORNERS))
def test_corner_regions_pick_the_nearer_face_of_the_new_position(corner):
    old, near_x, near_y, x_normal, y_normal = CORNERS[corner]
    v = np.array([0.0, 0.0]) - (np.array(x_normal) + np.array(y_normal))  # heading into the corner
    pos, vel, ev = collide(old, v, near_x, v, 0.5, [BOX])
    assert list(ev.normal[0]) == pytest.approx(x_normal)
    assert pos[0] == pytest.approx(0.4 if x_normal[0] < 0 else 0.6) and pos[1] == near_x[1]
    pos, vel, ev = collide(old, v, near_y, v, 0.5, [BOX])
    assert list(ev.normal[0]) == pytest.approx(y_normal)
    assert pos[1] == pytest.approx(0.4 if y_normal[1] < 0 else 0.6) and pos[0] == near_y[0]


def test_corner_tie_goes_to_the_top_or_bottom_face():
    box = Rect(0.25, 0.25, 0.75, 0.75)  # binary-exact numbers, so the two distances really tie (0.125)
    pos, vel, ev = collide((0.125, 0.875), (1.0, -1.0), (0.375, 0.625), (1.0, -1.0), 1.0, [box])
    assert list(ev.normal[0]) == pytest.approx((0, 1))


def test_new_velocity_leaving_the_face_is_kept():
    old, new, normal, projected = REGIONS["left"]
    new_vel = np.array([-0.2, 0.7])  # v . n > 0 for n = (-1, 0): already leaving
    pos, vel, ev = collide(old, (1.0, 0.0), new, new_vel, 0.5, [BOX])
    assert pos == pytest.approx(projected)
    assert vel == pytest.approx(new_vel)
    assert len(ev.particle) == 1


@pytest.mark.parametrize("friction", [0.0, 1.0])
def test_floor_alone(friction):
    pos, vel, ev = collide((0.5, 0.01), (1.0, -2.0), (0.52, -0.02), (1.0, -2.1), friction, [FLOOR])
    assert pos[0] == 0.52 and pos[1] == 0.0  # projected exactly onto y = 0
    assert vel == pytest.approx([1.0, 2.0 * friction])  # OLD velocity's normal part reversed, times friction
    assert ev.obstacle[0] == 0


def test_on_the_surface_is_outside():
    pos, vel, ev = collide((0.5, 0.1), (0.0, -1.0), (0.5, 0.0), (0.0, -1.0), 0.5, [FLOOR, BOX])
    assert len(ev.particle) == 0 and vel[1] == -1.0
    pos, vel, ev = collide((0.3, 0.5), (1.0, 0.0), (0.4, 0.5), (1.0, 0.0), 0.5, [BOX])
    assert len(ev.particle) == 0  # exactly on the left face: not strictly inside


def test_tilted_plane_projects_to_the_closest_point():
    plane = Plane2D((0.0, 0.5), (1.0, 1.0))  # normal normalised to (1, 1)/sqrt(2)
    pos, vel, ev = collide((0.4, 0.4), (-1.0, -1.0), (0.2, 0.2), (-1.0, -1.0), 1.0, [plane])
    assert (pos - (0.0, 0.5)) @ plane.normal == pytest.approx(0.0, abs=1e-15)
    assert pos == pytest.approx([0.25, 0.25])
    assert vel == pytest.approx([1.0, 1.0])  # elastic reflection of a head-on approach


def test_corner_of_floor_and_wall_resolves_both():
    wall = Plane2D((0.0, 0.0), (1.0, 0.0))
    pos, vel, ev = collide((0.01, 0.01), (-1.0, -1.0), (-0.01, -0.02), (-1.0, -1.0), 1.0, [FLOOR, wall])
    assert pos[0] == 0.0 and pos[1] == 0.0
    assert vel == pytest.approx([1.0, 1.0])
    assert list(ev.obstacle) == [0, 1]


def test_started_inside_leaves_by_the_nearest_face():
    pos, vel, ev = collide((0.45, 0.5), (0.0, 0.0), (0.43, 0.5), (0.0, 0.0), 0.5, [BOX])
    assert pos == pytest.approx([0.4, 0.5])
    assert list(ev.normal[0]) == pytest.approx((-1, 0))


def test_bad_arguments():
    a = np.zeros((3, 2))
    with pytest.raises(ValueError, match="friction"):
        handle_collision(a, a, a.copy(), a.copy(), 1.5, [FLOOR])
    with pytest.raises(ValueError, match="new_vel"):
        handle_collision(a, a, a.copy(), np.zeros((2, 2)), 0.5, [FLOOR])
    with pytest.raises(TypeError):
        handle_collision(a, a, a.copy(), a.copy(), 0.5, ["floor"])


@pytest.mark.parametrize("side, old, new, face_x", [("left", (0.10, 0.0), (0.13, 0.0), 0.12),
                                                     ("right", (0.32, 0.0), (0.29, 0.0), 0.30)])
def test_a_particle_sliding_along_the_floor_meets_the_side_of_a_box_standing_on_it(side, old, new, face_x):
    # The floor holds a particle exactly at y = 0, the box's bottom face: on a face is outside the open
    # rectangle, so it slid through the box (the seed's scene from t = 2.53 s). The box is seated on the floor.
    from sim.scene import SQUARE
    vx = 0.6 if side == "left" else -0.6
    pos, vel, ev = collide(old, (vx, 0.0), new, (vx, 0.0), 0.5, [FLOOR, SQUARE])
    assert pos == pytest.approx((face_x, 0.0), abs=1e-15)
    assert vel[0] == pytest.approx(-0.5 * vx) and vel[1] == 0.0  # the normal part reversed, times friction
    assert list(ev.obstacle) == [1]


def test_a_particle_found_inside_a_box_on_the_floor_leaves_by_its_nearest_free_face():
    # Left there by a run before the fix (or by a drag): at y = 0, 0.05 from the right face, it leaves by that
    # face, not by the bottom into the floor (the seated box reaches far below it).
    from sim.scene import SQUARE
    pos, _, ev = collide((0.25, 0.0), (0.1, 0.0), (0.25, 0.0), (0.1, 0.0), 0.5, [FLOOR, SQUARE])
    assert pos == pytest.approx((0.30, 0.0), abs=1e-15) and list(ev.obstacle) == [1]


def test_no_particle_of_the_seed_scene_gets_inside_the_box_standing_on_the_floor():
    from sim import Params, Simulation
    from sim.scene import SQUARE
    sim = Simulation(Params())
    inside_at = []
    for _ in range(700):  # 3.5 s: a particle sliding along the floor entered at 2.53 s and crossed it
        sim.step(50)
        x, y = sim.pos[:, 0], sim.pos[:, 1]
        if np.any((x > SQUARE.xmin) & (x < SQUARE.xmax) & (y >= SQUARE.ymin) & (y < SQUARE.ymax)):
            inside_at.append(sim.time)
    assert sim.collisions > 0 and inside_at == []
