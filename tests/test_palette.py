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


def test_packed_colours_are_the_ramp_as_rerun_packs_it():
    from types import SimpleNamespace

    from lab.palette import PICKED, packed_colors
    scale = 2.0
    rng = np.random.default_rng(1)
    vel = rng.normal(0.0, 0.6, (5000, 2))
    vel[:3] = [[0.0, 0.0], [2.0, 0.0], [50.0, 0.0]]  # at rest, at the top, far past it
    sim = SimpleNamespace(vel=vel, picked=7)
    out = np.empty(len(vel), np.uint32)
    packed_colors(sim, False, scale, out)
    rgba = out.astype(">u4").view(np.uint8).reshape(-1, 4)  # 0xRRGGBBAA, big-endian bytes: R, G, B, A
    want = speed_colors(vel, scale)
    want[7] = PICKED
    diff = np.abs(rgba.astype(int) - want.astype(int))
    fast = np.linalg.norm(vel, axis=1) > 0.1 * scale
    assert diff[fast].max() <= 1 and diff.max() <= 4
    np.testing.assert_array_equal(rgba[[0, 1, 2], :3], SPEED_STOPS[[0, 4, 4]].astype(np.uint8))
    assert np.all(rgba[:, 3] == 255) and tuple(rgba[7]) == tuple(PICKED)
