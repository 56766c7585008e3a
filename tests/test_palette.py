"""Particle colours: the speed ramp's stops land where they should, and neighbouring cells never share a colour."""

import numpy as np

from lab.palette import SPEED_STOPS, cell_colors, speed_colors


def test_speed_ramp_hits_its_stops_and_clips():
    scale = 2.0
    speeds = np.array([0.0, 0.5, 1.0, 3.0, 1e9]) * scale  # stops 0, 2, 4, then past the top twice
    vel = np.stack([speeds * 0.6, speeds * 0.8], axis=1)  # |v| = speed, in a direction that is not an axis
    c = speed_colors(vel, scale)
    np.testing.assert_array_equal(c[:, :3], SPEED_STOPS[[0, 2, 4, 4, 4]].astype(np.uint8))
    assert np.all(c[:, 3] == 255)
    mid = speed_colors(np.array([[0.125 * scale, 0.0]]), scale)[0, :3].astype(float)  # halfway between stops 0, 1
    np.testing.assert_allclose(mid, 0.5 * (SPEED_STOPS[0] + SPEED_STOPS[1]), atol=1.0)


def test_cells_of_a_3x3_block_all_differ():
    ncx = 7
    block = [(cy * ncx + cx) for cy in (2, 3, 4) for cx in (3, 4, 5)]
    colors = cell_colors(np.array(block), ncx)[:, :3]
    assert len({tuple(c) for c in colors}) == 9
