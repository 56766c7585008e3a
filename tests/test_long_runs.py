"""Long validation runs of the seed's scene: 100,000 steps with no NaN, no penetration, no escape, and the
ledger-corrected energy within a measured bound.

The bound. With velocity Verlet at the default dt (1e-4 s) we measured the largest |(E + ledger) - E0| / |E0| over
100,000 steps as 1.6e-3 for the 3x3 demo and 4.6e-3 for the 100x100 block (a violent scene: ~1e7 clamp hits and
~3e6 collisions). What remains is the O(dt^2) error of Verlet at impacts plus the first-order booking of the
potential change when a collision projects a particle. We assert 1%, about twice the worst measured case.
"""

import numpy as np
import pytest

from sim import Params, Simulation

BOUND = 0.01


def long_run(params, steps=100_000, chunk=2_000):
    sim = Simulation(params)
    e0 = sim.energy().total_plus_ledger
    worst = 0.0
    for _ in range(steps // chunk):
        sim.step(chunk)  # raises BlowUp on NaN or a flung particle
        worst = max(worst, abs(sim.energy().total_plus_ledger - e0) / abs(e0))
        assert sim.max_penetration == 0.0
        assert sim.escaped() == 0
    assert np.all(np.isfinite(sim.pos)) and np.all(np.isfinite(sim.vel))
    return sim, worst


def test_seed_demo_100k_steps():
    sim, worst = long_run(Params())
    assert sim.steps == 100_000 and sim.collisions > 1000  # it bounced around the obstacles
    assert worst <= BOUND


@pytest.mark.slow
def test_100x100_block_100k_steps():
    sim, worst = long_run(Params(grid_size=100), chunk=5_000)
    assert sim.steps == 100_000 and sim.collisions > 10_000
    assert sim.ledger.loss_collision > 0  # collisions took energy out, and the ledger booked it
    assert worst <= BOUND
