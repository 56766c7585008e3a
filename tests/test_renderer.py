"""The panel's picture, rendered headless into a numpy image: particles where the particles are, the obstacles
filled where they are, the drag spring in yellow, and the static scene redrawn when it changes."""

import numpy as np
import pytest

from lab.palette import packed_colors
from lab.raster import View, blank, carry_over, draw_grid
from lab.renderer import OBSTACLE_FILL, SceneRenderer, disc_radius_px, speed_scale, surface_offset
from sim import Params, Rect, Simulation

SIZE = 600


def render(sim, renderer=None):
    renderer = renderer or SceneRenderer(View(SIZE))
    return renderer.draw(sim, blank(SIZE)), renderer


def recorded_colors(sim):
    packed = np.empty(sim.n, np.uint32)
    packed_colors(sim, False, speed_scale(sim.params), packed)
    return packed.astype(">u4").view(np.uint8).reshape(-1, 4)


def rects(sim):
    return [s for s in sim.obstacles if isinstance(s, Rect)]


def test_particles_are_drawn_in_their_colours_where_they_are():
    sim = Simulation(Params(grid_size=5))
    sim.step(300)  # moving, so the speed colours differ from the background and from each other
    img, renderer = render(sim)
    view = renderer.view
    colors = recorded_colors(sim)[:, :3] / 255.0  # the panel shows the colours the recorder logs
    radius = disc_radius_px(sim.params, view)
    assert radius > 2
    for i in range(sim.n):
        col, row = view.to_pixel(*sim.pos[i])
        np.testing.assert_allclose(img[int(row), int(col)], colors[i], atol=1e-6)
    # ...and nowhere else: against the scene without them, the particles change about n discs' worth of pixels.
    sim.pos = sim.pos + 10.0  # far out of view
    scenery, _ = render(sim, renderer)
    changed = np.any(img != scenery, axis=2).sum()
    assert changed == pytest.approx(sim.n * np.pi * radius ** 2, rel=0.25)


def test_a_picture_carried_over_to_a_resized_view_shows_each_particle_where_the_new_view_puts_it():
    """After a resize (wider and taller, so the scale and the window onto the world change), the old picture
    carried over shows every particle's colour at its pixel under the new view, and the strip the old view did
    not show keeps the new canvas's background."""
    sim = Simulation(Params(grid_size=5))
    sim.step(300)
    img, renderer = render(sim)
    view = renderer.view
    old_state = view.state()
    colors = recorded_colors(sim)[:, :3] / 255.0
    view.resize(900, 700)
    canvas = blank(900, 700)
    carry_over(canvas, view, img, old_state)
    for i in range(sim.n):
        col, row = view.to_pixel(*sim.pos[i])
        np.testing.assert_allclose(canvas[int(row), int(col)], colors[i], atol=1e-6)
    old_left = int(np.ceil(view.to_pixel(old_state[2], 0.0)[0]))  # where the old view's left edge falls
    assert old_left > 10 and np.all(canvas[:, :old_left - 1] == blank(1, 1)[0, 0])
    assert np.any(canvas[:, old_left + 1:] != blank(1, 1)[0, 0])


def test_obstacles_are_filled_and_go_when_obstacles_are_off():
    sim = Simulation(Params())
    img, renderer = render(sim)
    view = renderer.view
    fill = np.all(np.isclose(img, OBSTACLE_FILL, atol=1e-6), axis=2)
    area = 0.0
    a = surface_offset(sim.params)  # drawn grown by the disc radius (a disc in contact touches the drawing)
    for r in rects(sim):
        col, row = view.to_pixel(0.5 * (r.xmin + r.xmax), 0.5 * (r.ymin + r.ymax))
        assert fill[int(row), int(col)]
        area += (r.xmax - r.xmin + 2 * a) * (r.ymax - max(r.ymin - a, -a) + a) * view.scale ** 2
    assert len(rects(sim)) == 2 and fill.sum() == pytest.approx(area, rel=0.05)
    sim.restart(sim.params.replace(obstacles_on=False))
    img, _ = render(sim, renderer)  # the same renderer: its cached scene must follow the change
    assert not np.any(np.all(np.isclose(img, OBSTACLE_FILL, atol=1e-6), axis=2))


def test_the_dragged_particle_and_its_spring_are_yellow():
    sim = Simulation(Params(obstacles_on=False))
    view = View(SIZE)
    sim.pick(*sim.pos[4])
    sim.drag_to(0.2, 0.3)
    img, _ = render(sim, SceneRenderer(view))
    yellow = (img[..., 0] > 0.9) & (img[..., 1] > 0.8) & (img[..., 2] < 0.25)
    a = np.array(view.to_pixel(*sim.pos[4]))
    b = np.array(view.to_pixel(0.2, 0.3))
    for t in (0.25, 0.5, 0.75, 1.0):  # along the spring, up to the pointer
        col, row = (a + t * (b - a)).astype(int)
        assert yellow[row - 1:row + 2, col - 1:col + 2].any()
    col, row = a.astype(int)
    assert yellow[row, col]  # the picked particle itself


def test_show_partition_draws_the_grid_and_colours_by_cell():
    sim = Simulation(Params(grid_size=20, obstacles_on=False))
    plain, _ = render(sim)
    sim.apply_live(sim.params.replace(show_partition=True))
    parted, _ = render(sim)
    distinct = lambda img: len(np.unique((img.reshape(-1, 3) * 255).astype(int) // 16, axis=0))
    assert distinct(parted) > distinct(plain)  # nine cell colours instead of one slow speed
    # Just above the block, inside the grid: the vertical grid lines, and nothing between them.
    grid, view = sim.grid, View(SIZE)
    _, row = view.to_pixel(0.0, (grid.iy0 + grid.ncy) * grid.h - 0.25 * grid.h)
    assert sim.pos[:, 1].max() + 0.4 * sim.params.spacing < view.to_world(0, row + 1)[1]
    for k in range(grid.ncx + 1):
        col, _ = view.to_pixel((grid.ix0 + k) * grid.h, 0.0)
        assert np.any(parted[int(row), int(col)] != plain[int(row), int(col)])
        if k < grid.ncx:
            between = int(col + 0.5 * grid.h * view.scale)
            np.testing.assert_array_equal(parted[int(row), between], plain[int(row), between])


def test_the_partition_grid_draws_only_what_is_on_the_canvas():
    line = (1.0, 1.0, 1.0, 0.5)
    # A 5 x 5 grid of 20 px cells wholly beside the canvas, on each side: nothing on it
    for corner in ((10.0, -10.0), (-500.0, 50.0), (900.0, 50.0), (10.0, 2000.0)):
        img = blank(100)
        draw_grid(img, *corner, 20.0, 5, 5, line)
        assert np.array_equal(img, blank(100)), corner
    # A deep zoom into a 1,000 x 1,000 grid of 400 px cells: the same pixels as the 3 x 3 cells around the canvas
    whole, block = blank(800), blank(800)
    draw_grid(whole, -200_000.0, 200_000.0, 400.0, 1000, 1000, line)
    draw_grid(block, -200_000.0 + 499 * 400.0, 200_000.0 - 498 * 400.0, 400.0, 3, 3, line)
    assert np.array_equal(whole, block) and not np.array_equal(whole, blank(800))


def test_a_disc_resting_on_the_floor_touches_the_drawn_floor_and_does_not_sink_into_it():
    # The physics' contact is at the centre: a particle at rest on the floor has y = 0. Its disc must sit on
    # the drawn floor line, not half below it.
    from lab.palette import SPEED_STOPS
    from lab.renderer import WALL_COLOR
    sim = Simulation(Params(grid_size=1, obstacles_on=False, gravity_on=False, boundary_on=False),
                     positions=[[0.5, 0.0]])
    img, renderer = render(sim)
    view = renderer.view
    col, centre_row = (int(round(v)) for v in view.to_pixel(0.5, 0.0))
    radius = disc_radius_px(sim.params, view)
    floor = [row for row in range(SIZE) if np.allclose(img[row, 100], WALL_COLOR, atol=0.02)]
    at_rest = SPEED_STOPS[0] / 255.0
    disc = [row for row in range(SIZE) if np.allclose(img[row, col], at_rest, atol=0.02)]
    assert len(floor) >= 1 and len(disc) > radius
    assert abs(max(disc) - min(floor)) <= 1                  # the disc ends on the floor line (old: 17 px below it)
    assert min(floor) == pytest.approx(centre_row + radius, abs=1.5)


def test_a_million_sub_pixel_discs_are_one_pixel_each_in_their_recorded_colours():
    # 1M particles on a 600 px canvas: a disc of 0.2 px is the pixel that holds its centre (no 3 x 3 blots that
    # paint the neighbours' pixels), coloured as the recorder colours it.
    from lab.raster import draw_discs
    sim = Simulation(Params(grid_size=1000, gravity_on=False, obstacles_on=False))
    rng = np.random.default_rng(3)
    sim.vel = rng.normal(0.0, 0.5, (sim.n, 2))
    view = View(SIZE, lo=0.1, hi=0.9)  # zoomed in a little: the discs cover a fraction of the pixels
    renderer = SceneRenderer(view)
    img = renderer.draw(sim, blank(SIZE))
    radius = disc_radius_px(sim.params, view)
    assert radius < 0.5
    want = renderer.draw(sim.__class__(sim.params.replace(grid_size=1)), blank(SIZE))  # the scene without them
    draw_discs(want, sim.pos, recorded_colors(sim), radius, view.x0, view.y_top, view.scale)
    np.testing.assert_array_equal(img, want)  # the one-pass lookup draws what the colour array does
    cols, rows = view.to_pixel(sim.pos[:, 0], sim.pos[:, 1])
    shown = (cols >= 0) & (cols < SIZE) & (rows >= 0) & (rows < SIZE)
    covered = np.zeros((SIZE, SIZE), bool)
    covered[np.floor(rows[shown]).astype(int), np.floor(cols[shown]).astype(int)] = True
    empty = renderer.draw(sim.__class__(sim.params.replace(grid_size=1)), blank(SIZE))
    changed = np.any(img != empty, axis=2)
    assert not np.any(changed & ~covered)  # nothing outside the centres' pixels
    assert changed.sum() >= 0.95 * covered.sum()  # (a colour equal to the background's changes nothing)
