"""The panel's picture of a simulation, drawn into a float32 RGB canvas without any GUI (`lab.raster` primitives).

Contract. `SceneRenderer(view).draw(sim, canvas)` paints one frame into `canvas` ((height, width, 3) float32 in
[0, 1], e.g. `lab.raster.blank(width, height)`) through the `view` it was given (zoomed, panned and resized by
the panel, `lab.raster.View`): the static scene (the box outline, the floor, with the boundary on the
walls and ceiling, the rectangle obstacles filled: each surface drawn a disc radius out of its face, so a disc in
contact touches it, `surface_offset`), then, with show partition, the partition grid, the particles
(discs of `disc_radius_px` pixels, coloured as `lab.palette` says: by speed through its packed ramp, as the
recorder colours them, or by cell with show partition) and, while a particle is dragged, the spring as a yellow line with the picked particle on top. The
static scene is drawn once per change of boundary, obstacles or view and copied in every frame.
"""

from __future__ import annotations


import numpy as np

from sim import Rect, Simulation

from .palette import PICKED, SPEED_RGB, cell_colors, speed_scale
from .raster import View, blank, draw_discs, draw_grid, draw_line, draw_rect_outline, draw_speed_discs

BOX_COLOR = (0.35, 0.35, 0.4)
WALL_COLOR = (0.8, 0.8, 0.8)
OBSTACLE_EDGE = (0.75, 0.75, 0.8)
OBSTACLE_FILL = (0.22, 0.22, 0.26)
GRID_COLOR = (0.5, 0.5, 0.6, 0.25)  # RGB and alpha: faint, under the particles
SPRING_COLOR = (1.0, 0.9, 0.0)      # the seed's yellow, as the picked particle
PICKED_MIN_RADIUS_PX = 3.0          # the picked particle stays visible even when the discs are specks


def disc_radius_px(params, view: View) -> float:
    """The radius a particle is drawn with, in pixels (surface_offset: 0.4 of the block spacing, as the recorder
    uses, at most MAX_DISC_RADIUS)."""
    return surface_offset(params) * view.scale


class SceneRenderer:
    def __init__(self, view: View):
        self.view = view
        self._background = None
        self._background_key = None

    def draw(self, sim: Simulation, canvas: np.ndarray) -> np.ndarray:
        key = (_scene_key(sim), self.view.state())
        if key != self._background_key:
            self._background = self._draw_background(sim)
            self._background_key = key
        np.copyto(canvas, self._background)
        v = self.view
        p = sim.params
        radius = disc_radius_px(p, v)
        if p.show_partition:
            cells = sim.cell_of()  # first: it brings sim.grid up to date
            grid = sim.grid
            x_start, y_start = v.to_pixel(grid.ix0 * grid.h, grid.iy0 * grid.h)
            draw_grid(canvas, x_start, y_start, grid.h * v.scale, grid.ncx, grid.ncy, GRID_COLOR)
            draw_discs(canvas, sim.pos, cell_colors(cells, grid.ncx), radius, v.x0, v.y_top, v.scale)
        else:  # by speed, the colour looked up as each disc is drawn (1M particles: no colour array a frame)
            draw_speed_discs(canvas, sim.pos, sim.vel, 1.0 / speed_scale(p) ** 2, SPEED_RGB, radius,
                             v.x0, v.y_top, v.scale)
        if sim.picked is not None:
            i = sim.picked
            a = v.to_pixel(*sim.pos[i])
            b = v.to_pixel(*sim.target)
            draw_line(canvas, a[0], a[1], b[0], b[1], (*SPRING_COLOR, 1.0))
            draw_discs(canvas, sim.pos[i:i + 1], PICKED[None, :], max(radius, PICKED_MIN_RADIUS_PX),
                       v.x0, v.y_top, v.scale)
        return canvas

    def _draw_background(self, sim: Simulation) -> np.ndarray:
        # A particle is a point to the physics: it touches a face when its centre reaches it. Drawn as a disc of
        # radius a, it would sink a into every face it rests on; so every surface is drawn a farther out (the
        # floor at y = -a, the walls at x = -a and 1 + a, the ceiling at 1 + a, each obstacle grown by a), and a
        # disc in contact touches the drawn surface, as it does in the physics. The box outline (grey) is the
        # region the centres move in.
        v = self.view
        a = surface_offset(sim.params)
        img = blank(v.width, v.height)
        draw_rect_outline(img, v, 0.0, 0.0, 1.0, 1.0, BOX_COLOR)
        _, row = v.to_pixel(0.0, -a)
        draw_line(img, 0.0, row, v.width - 1.0, row, (*WALL_COLOR, 1.0))  # the floor, across the whole view
        if sim.params.boundary_on:
            for (xa, ya, xb, yb) in ((-a, -a, -a, 1 + a), (1 + a, -a, 1 + a, 1 + a), (-a, 1 + a, 1 + a, 1 + a)):
                pa, pb = v.to_pixel(xa, ya), v.to_pixel(xb, yb)
                draw_line(img, pa[0], pa[1], pb[0], pb[1], (*WALL_COLOR, 1.0))
        for shape in sim.obstacles:
            if isinstance(shape, Rect):
                draw_rect_outline(img, v, shape.xmin - a, max(shape.ymin - a, -a), shape.xmax + a, shape.ymax + a,
                                  OBSTACLE_EDGE, fill=OBSTACLE_FILL)
        return img


MAX_DISC_RADIUS = 0.03  # world units: within the view's margin, so the offset floor and walls stay in view


def surface_offset(params) -> float:
    """How far out of the physics' faces the surfaces are drawn (world units): the disc radius, 0.4 of the
    block spacing (at most MAX_DISC_RADIUS)."""
    return min(0.4 * params.spacing, MAX_DISC_RADIUS)


def _scene_key(sim: Simulation):
    """What the static scene depends on: the walls, the rectangles and the disc radius (a few numbers)."""
    rects = tuple((s.xmin, s.ymin, s.xmax, s.ymax) for s in sim.obstacles if isinstance(s, Rect))
    return sim.params.boundary_on, rects, surface_offset(sim.params)
