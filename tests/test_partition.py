"""The uniform grid: geometry, the counting sort, and the cap on cells."""

import numpy as np

from sim import partition as P


def test_counting_sort_lists_every_particle_once_in_its_cell(rng):
    pos = rng.uniform(-0.5, 1.5, (5000, 2))
    h = 0.05
    ix0, iy0, ncx, ncy, hh = P.grid_geometry(pos, h, 10**6)
    assert hh == h and ncx * ncy <= 10**6
    cell_of = np.zeros(len(pos), np.int64)
    start = np.zeros(ncx * ncy + 1, np.int64)
    order = np.zeros(len(pos), np.int64)
    P.build_cells(pos, ix0, iy0, ncx, ncy, h, cell_of, start, order)
    assert sorted(order) == list(range(len(pos)))
    for c in range(ncx * ncy):
        members = order[start[c]:start[c + 1]]
        assert np.all(np.diff(members) > 0)  # ascending: the sort is stable and deterministic
        assert np.all(cell_of[members] == c)
        x0, y0, x1, y1 = P.cell_box(ix0, iy0, ncx, h, c)
        p = pos[members]
        assert np.all((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1))


def test_cells_grow_only_when_the_cap_needs_it(rng):
    pos = rng.uniform(0, 1, (100, 2))
    ix0, iy0, ncx, ncy, h = P.grid_geometry(pos, 0.001, 5000)
    assert h >= 0.001 and ncx * ncy <= 5000
    ix0, iy0, ncx, ncy, h = P.grid_geometry(pos, 0.1, 5000)
    assert h == 0.1


def test_far_and_nan_particles_go_to_edge_cells():
    pos = np.array([[0.5, 0.5], [1e9, -1e9], [np.nan, 0.2]])
    ix0, iy0, ncx, ncy, h = P.grid_geometry(pos, 0.1, 10**6)
    assert ncx * ncy <= 31 * 31  # clipped to [-1, 2]^2
    cell_of = np.zeros(3, np.int64)
    start = np.zeros(ncx * ncy + 1, np.int64)
    order = np.zeros(3, np.int64)
    P.build_cells(pos, ix0, iy0, ncx, ncy, h, cell_of, start, order)
    assert np.all((cell_of >= 0) & (cell_of < ncx * ncy))
