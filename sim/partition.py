"""Uniform grid partition (seed section H): particles counting-sorted by cell, and each cell's obstacle list.

Contract.
- `grid_geometry(pos, h_min, max_cells)` chooses the `Grid` for the current positions: square cells of side
  h >= h_min (h_min = the cutoff 2 r0, so a pair within the cutoff is always in the same or a neighbouring cell),
  aligned to multiples of h, covering the particles' bounding box clipped to the region [-1, 2]^2 around the unit
  box. A particle outside the region is put in the nearest edge cell. That keeps every pair within the cutoff in
  neighbouring cells (clamping a cell index never separates two indices by more than before), so particles far
  outside the box are still handled correctly, only more slowly. h grows past h_min only when the region would
  need more than `max_cells` cells, which bounds memory whatever the positions.
- `build_cells(pos, grid, sort)` counting-sorts particles by cell into a `CellSort`:
  `sort.order[sort.cell_start[c]:sort.cell_start[c+1]]` are the particles of cell c in ascending index order
  (deterministic), `sort.cell_of[i]` is particle i's cell.
- `ObstacleCells` gives each cell of the collision grid the set of obstacles overlapping it, as the bits of an
  int64 (`masks`); `set_obstacle_grid` makes a grid the collision grid and refreshes the masks only when it
  changed; `obstacle_grid` reads it back. `sort_into_cells` is the seed's partition: both at once.
All kernels are numba-compiled and allocate nothing; callers own the arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .one_thread import one_thread
from .shapes import PLANE_KIND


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


@njit(cache=True, inline="always")
def _grow_box(xmin, ymin, xmax, ymax, x, y):
    return min(xmin, x), min(ymin, y), max(xmax, x), max(ymax, y)


@njit(cache=True, parallel=True)
def bounding_box(pos):
    """(xmin, ymin, xmax, ymax) of the finite coordinates of pos (NaN compares false and is skipped)."""
    xmin = np.inf
    ymin = np.inf
    xmax = -np.inf
    ymax = -np.inf
    if one_thread():  # (sim.one_thread: no parallel launch for one thread)
        for i in range(pos.shape[0]):
            xmin, ymin, xmax, ymax = _grow_box(xmin, ymin, xmax, ymax, pos[i, 0], pos[i, 1])
    else:
        for i in prange(pos.shape[0]):
            x = pos[i, 0]  # (the reductions as min/max statements: what numba's parallel loop recognises)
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
    """The Grid for pos (see module): cells of at least h_min, at most max_cells of them."""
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
            return Grid(ix0, iy0, ncx, ncy, h)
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


class CellSort(NamedTuple):
    """Particles counting-sorted by cell (see module); all int64."""
    cell_of: np.ndarray     # (N,): particle i's cell
    cell_start: np.ndarray  # (max_cells + 1,): cell c's particles are order[cell_start[c]:cell_start[c + 1]]
    order: np.ndarray       # (N,): particle indices in cell order


def new_cell_sort(n: int, max_cells: int) -> CellSort:
    return CellSort(np.zeros(n, np.int64), np.zeros(max_cells + 1, np.int64), np.zeros(n, np.int64))


@njit(cache=True)
def build_cells(pos, grid, sort):
    cell_of = sort.cell_of
    cell_start = sort.cell_start
    order = sort.order
    ncx = grid.ncx
    ncell = ncx * grid.ncy
    n = pos.shape[0]
    cell_start[: ncell + 1] = 0
    for i in range(n):
        c = (axis_cell(pos[i, 1], grid.h, grid.iy0, grid.ncy) * ncx
             + axis_cell(pos[i, 0], grid.h, grid.ix0, ncx))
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
    a = table[m, 1]
    b = table[m, 2]
    c = table[m, 3]
    d = table[m, 4]
    if table[m, 0] == PLANE_KIND:
        for k in range(4):
            x = xmin if (k & 1) == 0 else xmax
            y = ymin if (k & 2) == 0 else ymax
            if (x - a) * c + (y - b) * d < 0.0:
                return True
        return False
    return a < xmax and c > xmin and b < ymax and d > ymin


@njit(cache=True)
def cell_obstacle_masks(table, grid, masks):
    """masks[c] = bits of the obstacles whose interior overlaps cell c (a closed h x h box)."""
    h = grid.h
    for cy in range(grid.ncy):
        y0 = (grid.iy0 + cy) * h
        y1 = (grid.iy0 + cy + 1) * h
        for cx in range(grid.ncx):
            x0 = (grid.ix0 + cx) * h
            x1 = (grid.ix0 + cx + 1) * h
            bits = 0
            for m in range(table.shape[0]):
                if shape_overlaps_box(table, m, x0, y0, x1, y1):
                    bits |= 1 << m
            masks[cy * grid.ncx + cx] = bits


# The collision grid in force, as one record the kernels update in place (valid: masks match it).
GRID_RECORD = np.dtype([("ix0", np.int64), ("iy0", np.int64), ("ncx", np.int64), ("ncy", np.int64),
                        ("h", np.float64), ("valid", np.bool_)], align=True)


class ObstacleCells(NamedTuple):
    """The obstacles and, for each cell of the collision grid, which of them overlap it."""
    table: np.ndarray   # (M, 5) float64: the packed shapes (sim.shapes.pack_shapes)
    all_bits: int       # (1 << M) - 1: every obstacle
    masks: np.ndarray   # (max_cells,) int64: masks[c] = bits of the obstacles overlapping cell c
    grid: np.ndarray    # (1,) GRID_RECORD: the grid the masks are for


def new_obstacle_cells(table: np.ndarray, max_cells: int) -> ObstacleCells:
    return ObstacleCells(table, (1 << len(table)) - 1, np.zeros(max_cells, np.int64), np.zeros(1, GRID_RECORD))


@njit(cache=True)
def set_obstacle_grid(cells, grid):
    """Make `grid` the collision grid; refresh the cells' obstacle lists only when it changed."""
    g = cells.grid[0]
    if not (g.valid and g.ix0 == grid.ix0 and g.iy0 == grid.iy0 and g.ncx == grid.ncx and g.ncy == grid.ncy
            and g.h == grid.h):
        cell_obstacle_masks(cells.table, grid, cells.masks)
        g.ix0 = grid.ix0
        g.iy0 = grid.iy0
        g.ncx = grid.ncx
        g.ncy = grid.ncy
        g.h = grid.h
        g.valid = True


@njit(cache=True)
def obstacle_grid(cells):
    """The collision grid in force (see set_obstacle_grid)."""
    g = cells.grid[0]
    return Grid(g.ix0, g.iy0, g.ncx, g.ncy, g.h)


@njit(cache=True)
def sort_into_cells(pos, sort, cells, h_min, max_cells):
    """The seed's partition: cells of h_min (the cutoff 2 r0) for pos, particles counting-sorted into them, the
    obstacle lists refreshed when the grid changed. Returns the Grid."""
    grid = grid_geometry(pos, h_min, max_cells)
    build_cells(pos, grid, sort)
    set_obstacle_grid(cells, grid)
    return grid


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


def cell_box(grid: Grid, c):
    """The closed box (xmin, ymin, xmax, ymax) of cell c, for tests and drawing."""
    cy, cx = divmod(int(c), int(grid.ncx))
    h = grid.h
    return ((grid.ix0 + cx) * h, (grid.iy0 + cy) * h, (grid.ix0 + cx + 1) * h, (grid.iy0 + cy + 1) * h)
