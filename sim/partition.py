"""Uniform grid partition (seed section H): particles counting-sorted by cell, and each cell's obstacle list.

Contract.
- `grid_geometry(pos, h_min, max_cells)` chooses the grid for the current positions: square cells of side
  h >= h_min (h_min = the cutoff 2 r0, so a pair within the cutoff is always in the same or a neighbouring cell),
  aligned to multiples of h, covering the particles' bounding box clipped to the region [-1, 2]^2 around the unit
  box. A particle outside the region is put in the nearest edge cell. That keeps every pair within the cutoff in
  neighbouring cells (clamping a cell index never separates two indices by more than before), so particles far
  outside the box are still handled correctly, only more slowly. h grows past h_min only when the region would
  need more than `max_cells` cells, which bounds memory whatever the positions.
- `build_cells` counting-sorts particles by cell: `order[cell_start[c]:cell_start[c+1]]` are the particles of
  cell c in ascending index order (deterministic), `cell_of[i]` is particle i's cell.
- `cell_obstacle_masks` gives each cell the set of obstacles overlapping it, as the bits of an int64.
All functions are numba-compiled and allocate nothing; callers own the arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

REGION_LO = -1.0
REGION_HI = 2.0


class Grid(NamedTuple):
    """A uniform grid of square cells: cell (cx, cy), 0-based, covers [(ix0 + cx) h, (ix0 + cx + 1) h) x
    [(iy0 + cy) h, (iy0 + cy + 1) h); cell index c = cy * ncx + cx."""
    ix0: int    # absolute index of the first cell column (a multiple of h)
    iy0: int    # absolute index of the first cell row
    ncx: int    # cell columns
    ncy: int    # cell rows
    h: float    # cell side


@njit(cache=True, parallel=True)
def bounding_box(pos):
    """(xmin, ymin, xmax, ymax) of the finite coordinates of pos (NaN compares false and is skipped)."""
    xmin = np.inf
    ymin = np.inf
    xmax = -np.inf
    ymax = -np.inf
    for i in prange(pos.shape[0]):
        x = pos[i, 0]
        y = pos[i, 1]
        xmin = min(xmin, x)
        xmax = max(xmax, x)
        ymin = min(ymin, y)
        ymax = max(ymax, y)
    return xmin, ymin, xmax, ymax


@njit(cache=True)
def _clip(v, lo, hi):
    if not (v >= lo):  # NaN goes low as well
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True)
def grid_geometry(pos, h_min, max_cells):
    """(ix0, iy0, ncx, ncy, h): absolute index of the first cell column and row, cell counts, cell size."""
    xmin, ymin, xmax, ymax = bounding_box(pos)
    if xmin > xmax:  # no finite particle at all
        xmin = xmax = ymin = ymax = 0.0
    xmin = _clip(xmin, REGION_LO, REGION_HI)
    xmax = _clip(xmax, REGION_LO, REGION_HI)
    ymin = _clip(ymin, REGION_LO, REGION_HI)
    ymax = _clip(ymax, REGION_LO, REGION_HI)
    h = h_min
    while True:
        ix0 = int(math.floor(xmin / h))
        iy0 = int(math.floor(ymin / h))
        ncx = int(math.floor(xmax / h)) - ix0 + 1
        ncy = int(math.floor(ymax / h)) - iy0 + 1
        if ncx * ncy <= max_cells:
            return ix0, iy0, ncx, ncy, h
        h *= 1.05 * math.sqrt(ncx * ncy / max_cells)


@njit(cache=True)
def axis_cell(x, h, i0, n):
    """The 0-based cell index along one axis of coordinate x, clamped to [0, n-1]."""
    return clamp_axis(math.floor(x / h) - i0, n)


@njit(cache=True, inline="always")
def clamp_axis(q, n):
    """A cell index q (float, from floor) clamped to [0, n-1]; NaN goes to 0."""
    if not (q >= 0.0):
        return 0
    if q > n - 1:
        return n - 1
    return int(q)


@njit(cache=True)
def build_cells(pos, ix0, iy0, ncx, ncy, h, cell_of, cell_start, order):
    n = pos.shape[0]
    ncell = ncx * ncy
    cell_start[: ncell + 1] = 0
    for i in range(n):
        c = axis_cell(pos[i, 1], h, iy0, ncy) * ncx + axis_cell(pos[i, 0], h, ix0, ncx)
        cell_of[i] = c
        cell_start[c] += 1
    for c in range(1, ncell):
        cell_start[c] += cell_start[c - 1]
    cell_start[ncell] = n
    for i in range(n - 1, -1, -1):
        c = cell_of[i]
        cell_start[c] -= 1
        order[cell_start[c]] = i


@njit(cache=True)
def shape_overlaps_box(table, m, xmin, ymin, xmax, ymax):
    """Does the interior of shape m of the packed table overlap the closed box (see sim.shapes)."""
    kind = table[m, 0]
    a = table[m, 1]
    b = table[m, 2]
    c = table[m, 3]
    d = table[m, 4]
    if kind == 0.0:
        for k in range(4):
            x = xmin if (k & 1) == 0 else xmax
            y = ymin if (k & 2) == 0 else ymax
            if (x - a) * c + (y - b) * d < 0.0:
                return True
        return False
    return a < xmax and c > xmin and b < ymax and d > ymin


@njit(cache=True)
def cell_obstacle_masks(table, ix0, iy0, ncx, ncy, h, masks):
    """masks[c] = bits of the obstacles whose interior overlaps cell c (a closed h x h box)."""
    for cy in range(ncy):
        y0 = (iy0 + cy) * h
        y1 = (iy0 + cy + 1) * h
        for cx in range(ncx):
            x0 = (ix0 + cx) * h
            x1 = (ix0 + cx + 1) * h
            bits = 0
            for m in range(table.shape[0]):
                if shape_overlaps_box(table, m, x0, y0, x1, y1):
                    bits |= 1 << m
            masks[cy * ncx + cx] = bits


@njit(cache=True, inline="always")
def neighbour_rows(c, ncx, ncy):
    """(cx, cy, first row, one past the last row) of the 3 x 3 block of cells around cell c."""
    cy = c // ncx
    cx = c - cy * ncx
    return cx, cy, max(cy - 1, 0), min(cy + 1, ncy - 1) + 1


@njit(cache=True, inline="always")
def row_span(cell_start, ncx, cx, ry):
    """The slots of cells cx-1 .. cx+1 of row ry: contiguous in the sorted order, so one range."""
    return cell_start[ry * ncx + max(cx - 1, 0)], cell_start[ry * ncx + min(cx + 1, ncx - 1) + 1]


def cell_box(ix0, iy0, ncx, h, c):
    """The closed box (xmin, ymin, xmax, ymax) of cell c, for tests and drawing."""
    cy, cx = divmod(int(c), int(ncx))
    return ((ix0 + cx) * h, (iy0 + cy) * h, (ix0 + cx + 1) * h, (iy0 + cy + 1) * h)
