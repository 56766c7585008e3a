"""The seed's scene (sections C and G): the unit box, its obstacles, and the initial block of particles.

Contract: `scene_obstacles(params)` returns the active obstacles as (name, Shape2D) pairs in a fixed order (the
obstacle index used in collision events is the position in this list): the floor always; the ceiling and the two
walls when `boundary_on`; the square standing on the floor and the floating rectangle when `obstacles_on`.
`initial_block(params)` returns the (n*n, 2) positions of the n x n block spaced `params.spacing` apart, centred
in x with its top row at y = 0.9 (so every block allowed by `default_spacing` fits in the upper half of the box).
"""

from __future__ import annotations

import numpy as np

from .params import Params
from .shapes import Plane2D, Rect

BOX = (0.0, 0.0, 1.0, 1.0)
BLOCK_TOP = 0.9
SQUARE = Rect(0.12, 0.0, 0.30, 0.18)       # stands on the floor
FLOATING = Rect(0.50, 0.30, 0.85, 0.36)    # under the right half of the falling block

FLOOR = Plane2D((0.0, 0.0), (0.0, 1.0))
CEILING = Plane2D((0.0, 1.0), (0.0, -1.0))
LEFT_WALL = Plane2D((0.0, 0.0), (1.0, 0.0))
RIGHT_WALL = Plane2D((1.0, 0.0), (-1.0, 0.0))


def scene_obstacles(params: Params):
    shapes = [("floor", FLOOR)]
    if params.boundary_on:
        shapes += [("ceiling", CEILING), ("left_wall", LEFT_WALL), ("right_wall", RIGHT_WALL)]
    if params.obstacles_on:
        shapes += [("square", SQUARE), ("floating_rect", FLOATING)]
    return shapes


def initial_block(params: Params) -> np.ndarray:
    n = params.grid_size
    s = params.spacing
    offsets = (np.arange(n) - (n - 1) / 2.0) * s
    gx, gy = np.meshgrid(0.5 + offsets, BLOCK_TOP - np.arange(n) * s)
    return np.ascontiguousarray(np.stack([gx.ravel(), gy.ravel()], axis=1), dtype=np.float64)
