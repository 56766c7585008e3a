"""Colours shared by the panel and the recorder: particles by speed, by partition cell, and the picked one.

Contract: every function is vectorised or compiled over particles (no Python loop per particle) and returns uint8
RGBA arrays of shape (N, 4).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.kernel_cache import use_source_keyed_cache

use_source_keyed_cache()  # before the kernels below are defined (sim.kernel_cache)

PICKED = np.array([255, 230, 0, 255], np.uint8)  # the seed's yellow
# A small qualitative palette; neighbouring cells get different entries (see cell_colors).
_CELL_PALETTE = np.array([
    [230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
    [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40],
], np.uint8)
# Slow to fast: deep blue, cyan, green, orange, red.
SPEED_STOPS = np.array([[40, 70, 200], [40, 190, 230], [70, 200, 90], [250, 160, 40], [220, 40, 40]], np.float64)


def speed_colors(vel: np.ndarray, scale: float) -> np.ndarray:
    """Colour by speed |v| / scale on a blue-to-red ramp (clipped at 1)."""
    out = np.empty((len(vel), 4), np.uint8)
    _speed_ramp(np.ascontiguousarray(vel, np.float64), max(scale, 1e-300), SPEED_STOPS, out)
    return out


# Compiled: the numpy version's temporaries cost 0.6 ms a frame at 10k particles, a tenth of the panel's own
# share of a 60 fps frame.
@njit(cache=True)
def _speed_ramp(vel, scale, stops, out):
    last = stops.shape[0] - 1
    for k in range(vel.shape[0]):
        t = min(max(math.sqrt(vel[k, 0] * vel[k, 0] + vel[k, 1] * vel[k, 1]) / scale, 0.0), 1.0) * last
        i = min(int(t), last - 1)
        f = t - i
        for c in range(3):
            out[k, c] = np.uint8(stops[i, c] * (1.0 - f) + stops[i + 1, c] * f)
        out[k, 3] = 255


def cell_colors(cells: np.ndarray, ncx: int) -> np.ndarray:
    """Colour by partition cell. The colour index (cx mod 3) + 3 (cy mod 3) differs between any two cells of
    a 3x3 block, so neighbouring cells never share a colour."""
    cells = np.asarray(cells, np.int64)
    cy, cx = np.divmod(cells, max(int(ncx), 1))
    idx = cx % 3 + 3 * (cy % 3)
    out = np.empty((len(cells), 4), np.uint8)
    out[:, :3] = _CELL_PALETTE[idx]
    out[:, 3] = 255
    return out


def particle_colors(sim, show_partition: bool, speed_scale: float, cells=None) -> np.ndarray:
    """The colours a person sees: by cell with show partition, else by speed; the picked particle yellow."""
    if show_partition:
        colors = cell_colors(sim.cell_of() if cells is None else cells, sim.grid[2])
    else:
        colors = speed_colors(sim.vel, speed_scale)
    if sim.picked is not None:
        colors[sim.picked] = PICKED
    return colors
