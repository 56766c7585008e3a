"""Colours shared by the panel and the recorder: particles by speed, by partition cell, and the picked one.

Contract: every function is vectorised or compiled over particles (no Python loop per particle) and returns uint8
RGBA arrays of shape (N, 4), but `particle_classes`, which writes the colours a person sees (by speed, by cell,
the picked one) as uint16 class ids of the table CLASS_COLORS (packed 0xRRGGBBAA, one row a class: the speed
ramp's distinct colours slow to fast, looked up by squared speed through SPEED_CLASS; the cell palette's from
CELL_CLASS0; the picked yellow, PICKED_CLASS), and `packed_colors`, which writes those classes' colours as
packed uint32. The recorder logs the class ids with CLASS_COLORS as Rerun's AnnotationContext (lab.frame_slabs),
and the panel's canvas reads the ramp (PACKED_RAMP, as float RGB: SPEED_RGB) and the palette, so both show the
same colours.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.kernel_cache import use_source_keyed_cache

use_source_keyed_cache()  # before the kernels below are defined (sim.kernel_cache)

PICKED = np.array([255, 230, 0, 255], np.uint8)  # the seed's yellow
PICKED_PACKED = PICKED.view(">u4")[0]               # the same as 0xRRGGBBAA
# A small qualitative palette; neighbouring cells get different entries (see cell_colors).
CELL_PALETTE = np.array([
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


def speed_scale(params) -> float:
    """The speed shown as the top of the colour ramp: what a fall through the box reaches (at least 1)."""
    return max(1.0, math.sqrt(2 * params.gravity))


@njit(cache=True, inline="always")
def _ramp_at(vx, vy, scale, last):
    """(stop i, fraction f towards stop i + 1) of the ramp at speed |(vx, vy)| / scale."""
    t = min(max(math.sqrt(vx * vx + vy * vy) / scale, 0.0), 1.0) * last
    i = min(int(t), last - 1)
    return i, t - i


@njit(cache=True, inline="always")
def _channel(stops, i, f, c):
    return np.uint8(stops[i, c] * (1.0 - f) + stops[i + 1, c] * f)


# Compiled: the numpy version's temporaries cost 0.6 ms a frame at 10k particles, a tenth of the panel's own
# share of a 60 fps frame.
@njit(cache=True)
def _speed_ramp(vel, scale, stops, out):
    last = stops.shape[0] - 1
    for k in range(vel.shape[0]):
        i, f = _ramp_at(vel[k, 0], vel[k, 1], scale, last)
        for c in range(3):
            out[k, c] = _channel(stops, i, f, c)
        out[k, 3] = 255


def _packed_ramp_table(size: int) -> np.ndarray:
    """The ramp's packed colours at the squared speed fractions j / (size - 1): a lookup by |v|^2, no sqrt."""
    speeds = np.sqrt(np.linspace(0.0, 1.0, size))
    rgba = np.empty((size, 4), np.uint8)
    _speed_ramp(np.column_stack([speeds, np.zeros(size)]), 1.0, SPEED_STOPS, rgba)
    return rgba.view(">u4").reshape(-1).astype(np.uint32)


# 16,384 entries: within 4 levels of the exact ramp below 1% of the top speed, within 1 above 10% (a test), and
# 30 us at 10k particles against the exact ramp's 180 (the recorder colours every frame).
PACKED_RAMP = _packed_ramp_table(1 << 14)
# The same table as float RGB rows in [0, 1], for the panel's canvas (lab.raster.draw_speed_discs): the panel
# shows the colours the recorder logs.
SPEED_RGB = np.ascontiguousarray(PACKED_RAMP.astype(">u4").view(np.uint8).reshape(-1, 4)[:, :3] / 255.0,
                                 dtype=np.float32)


# Class ids, not packed colours, are what the recorder logs: Rerun's file writer compresses what it writes (LZ4),
# and is at its slowest on data that compresses a little: on the packed colours of 10k particles it ran 230 us a
# frame, on the same colours as class ids 53 (1k: 20-27 and 8).
_new_colour = np.r_[True, PACKED_RAMP[1:] != PACKED_RAMP[:-1]]  # where the ramp's runs of one colour start
SPEED_CLASS = (np.cumsum(_new_colour) - 1).astype(np.uint16)  # the speed classes come first, from 0
CELL_CLASS0 = int(np.count_nonzero(_new_colour))
PICKED_CLASS = CELL_CLASS0 + len(CELL_PALETTE)
CLASS_COLORS = np.concatenate([PACKED_RAMP[_new_colour],
                               np.column_stack([CELL_PALETTE, np.full(len(CELL_PALETTE), 255, np.uint8)])
                               .view(">u4").reshape(-1).astype(np.uint32), [PICKED_PACKED]]).astype(np.uint32)


@njit(cache=True)
def _speed_lookup(vel, inv_scale2, table, out):
    for k in range(vel.shape[0]):
        out[k] = speed_color(vel[k, 0] * vel[k, 0] + vel[k, 1] * vel[k, 1], inv_scale2, table)


@njit(cache=True, inline="always")
def speed_color(speed2, inv_scale2, table):
    """The entry of `table` (PACKED_RAMP, SPEED_CLASS) for a particle of squared speed `speed2` (inv_scale2:
    lookup_scale)."""
    top = table.shape[0] - 1
    return table[min(int(speed2 * inv_scale2 * top + 0.5), top)]


def _cell_palette_index(cells, ncx: int) -> np.ndarray:
    """The palette entry of each cell: (cx mod 3) + 3 (cy mod 3) differs between any two cells of a 3x3 block,
    so neighbouring cells never share a colour."""
    cy, cx = np.divmod(np.asarray(cells, np.int64), max(int(ncx), 1))
    return cx % 3 + 3 * (cy % 3)


def cell_colors(cells: np.ndarray, ncx: int) -> np.ndarray:
    """Colour by partition cell (_cell_palette_index)."""
    idx = _cell_palette_index(cells, ncx)
    out = np.empty((len(idx), 4), np.uint8)
    out[:, :3] = CELL_PALETTE[idx]
    out[:, 3] = 255
    return out


def particle_classes(sim, show_partition: bool, speed_scale: float, out: np.ndarray, cells=None):
    """The colours a person sees, as class ids of CLASS_COLORS into `out` (uint16, (N,)): by cell with show
    partition, else by speed (through SPEED_CLASS), the picked particle yellow."""
    if show_partition:
        out[:] = CELL_CLASS0 + _cell_palette_index(sim.cell_of() if cells is None else cells, sim.grid[2])
    else:
        _speed_lookup(sim.vel, lookup_scale(speed_scale), SPEED_CLASS, out)
    if sim.picked is not None:
        out[sim.picked] = PICKED_CLASS


def packed_colors(sim, show_partition: bool, speed_scale: float, out: np.ndarray, cells=None):
    """particle_classes' colours, packed 0xRRGGBBAA into `out` (uint32, (N,)): what a recording shows."""
    classes = np.empty(len(out), np.uint16)
    particle_classes(sim, show_partition, speed_scale, classes, cells)
    out[:] = CLASS_COLORS[classes]


def lookup_scale(speed_scale: float) -> float:
    """What `_speed_lookup` multiplies v^2 by: 1 / speed_scale^2."""
    return 1.0 / max(speed_scale, 1e-150) ** 2
