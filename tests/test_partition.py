"""The uniform grid: geometry, the counting sort, and the cap on cells."""

import numpy as np

from sim import partition as P


def test_counting_sort_lists_every_particle_once_in_its_cell(rng):
    pos = rng.uniform(-0.5, 1.5, (5000, 2))
    h = 0.05
    grid = P.grid_geometry(pos, h, 10**6)
    assert grid.h == h and grid.ncx * grid.ncy <= 10**6
    sort = P.new_cell_sort(len(pos), grid.ncx * grid.ncy)
    P.build_cells(pos, grid, sort)
    order, start, cell_of = sort.order, sort.cell_start, sort.cell_of
    assert sorted(order) == list(range(len(pos)))
    for c in range(grid.ncx * grid.ncy):
        members = order[start[c]:start[c + 1]]
        assert np.all(np.diff(members) > 0)  # ascending: the sort is stable and deterministic
        assert np.all(cell_of[members] == c)
        x0, y0, x1, y1 = P.cell_box(grid, c)
        p = pos[members]
        assert np.all((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1))


def test_cells_grow_only_when_the_cap_needs_it(rng):
    pos = rng.uniform(0, 1, (100, 2))
    grid = P.grid_geometry(pos, 0.001, 5000)
    assert grid.h >= 0.001 and grid.ncx * grid.ncy <= 5000
    assert P.grid_geometry(pos, 0.1, 5000).h == 0.1


def test_far_and_nan_particles_go_to_edge_cells():
    pos = np.array([[0.5, 0.5], [1e9, -1e9], [np.nan, 0.2]])
    grid = P.grid_geometry(pos, 0.1, 10**6)
    assert grid.ncx * grid.ncy <= 31 * 31  # clipped to [-1, 2]^2
    sort = P.new_cell_sort(3, grid.ncx * grid.ncy)
    P.build_cells(pos, grid, sort)
    assert np.all((sort.cell_of >= 0) & (sort.cell_of < grid.ncx * grid.ncy))
