"""The precision dial (Params.precision): the mixed pair kernel against float64, where float32 arithmetic is enough
and where absolute float32 coordinates would not be."""

import numpy as np
import pytest

from lab.bench import force_errors
from sim import Params, Simulation

R0 = 0.02
FREE = dict(gravity_on=False, boundary_on=False, obstacles_on=False)
# float32's unit roundoff is 6e-8; a pair force near r0 is a difference of two terms of about 12 lambda / r0
# each, so its error in float32 is some 1e-6 of the force scale lambda / r0: far below 1e-4, far above float64's
FLOAT32_BOUND = 1e-4


def clustered(rng, n, centre):
    """A disordered block around `centre`: a jittered lattice at r0 (pairs near the well, some compressed)."""
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), axis=-1).reshape(-1, 2)[:n] * R0
    return np.asarray(centre) + grid - grid.mean(axis=0) + rng.normal(0, 0.08 * R0, (n, 2))


def forces_of(pos, precision, path="neighbor_list"):
    sim = Simulation(Params(r0=R0, lambda_=0.7, force_limit=50.0, precision=precision, **FREE), positions=pos,
                     force_path=path)
    return sim.forces(), sim


@pytest.mark.parametrize("path", ["neighbor_list", "brute"])  # the list from 16 particles, all pairs below
def test_mixed_forces_agree_with_float64_to_float32_precision(rng, path):
    # (measured on the list: 6.5e-7 of the rms force at most, 1.6e-7 rms; 7,820 of the pairs clamped)
    pos = clustered(rng, 4000, (0.5, 0.5))
    reference, sim = forces_of(pos, "float64", path)
    mixed, _ = forces_of(pos, "mixed", path)
    worst, rms = force_errors(mixed, reference)
    assert worst <= FLOAT32_BOUND and rms <= FLOAT32_BOUND / 5
    assert worst > 1e-9  # float32 arithmetic did run: float64 agrees with itself to 1e-10 (test_forces)
    np.testing.assert_allclose(reference, sim.forces_reference(), rtol=0, atol=1e-10 * np.abs(reference).max())


def test_mixed_forces_keep_their_precision_far_from_the_origin(rng):
    # The same block 1,000 r0 from the origin: absolute float32 coordinates there would keep 14 bits of a
    # separation (an error of 1e-3 of r0); separations narrowed from float64 keep float32's relative precision
    # (measured: 4.9e-7 of the rms force at both places; the positions rounded to float32 give 1.1e-4 and 4.0e-3)
    near = clustered(rng, 2000, (0.5, 0.5))
    far = near + (20.0, -20.0)
    errors = []
    for pos in (near, far):
        reference, _ = forces_of(pos, "float64")
        mixed, _ = forces_of(pos, "mixed")
        errors.append(force_errors(mixed, reference)[0])
    assert errors[1] <= FLOAT32_BOUND
    assert errors[1] <= 3 * errors[0]
    reference, _ = forces_of(far, "float64")
    absolute32, _ = forces_of(far.astype(np.float32).astype(np.float64), "float64")
    assert force_errors(absolute32, reference)[0] > 10 * FLOAT32_BOUND  # what the narrowing is for


def test_mixed_clamps_at_the_force_limit_and_counts(rng):
    pos = np.array([[0.5, 0.5], [0.5 + 0.5 * R0, 0.5]])
    sim = Simulation(Params(r0=R0, lambda_=1.0, force_limit=10.0, precision="mixed", **FREE), positions=pos,
                     force_path="neighbor_list")
    f = sim.forces()
    np.testing.assert_allclose(f, [[-10.0, 0.0], [10.0, 0.0]], rtol=1e-12)  # the clamp itself is float64
    assert sim.step(1).clamp_hits == 1


def test_a_mixed_run_follows_the_float64_run_and_keeps_its_energy():
    # A warm 24 x 24 crystal for 2,000 steps: the mixed trajectory stays within float32's precision of the
    # float64 one for a while (chaos amplifies any difference in the end), and its energy error is of the same
    # size as float64's (velocity Verlet's own, not round-off's)
    runs = {}
    for precision in ("float64", "mixed"):
        sim = Simulation(Params(grid_size=24, precision=precision, **FREE))
        sim.vel = np.random.default_rng(3).normal(0.0, 0.02, sim.vel.shape)
        e0 = sim.energy().total
        sim.step(200)
        early = sim.pos.copy()
        sim.step(1800)
        runs[precision] = (early, abs(sim.energy().total - e0) / abs(e0), sim)
    spread = np.abs(runs["mixed"][0] - runs["float64"][0]).max()
    r0 = runs["float64"][2].params.spacing
    assert 0.0 < spread <= 1e-4 * r0
    drift64, drift_mixed = runs["float64"][1], runs["mixed"][1]
    assert drift_mixed <= 3 * drift64 + 1e-7


def test_precision_applies_live_and_back(rng):
    pos = clustered(rng, 900, (0.5, 0.5))
    sim = Simulation(Params(r0=R0, **FREE), positions=pos)
    sim.step(5)
    before = sim.pos.copy(), sim.vel.copy()
    float64 = sim.forces()
    sim.apply_live(sim.params.replace(precision="mixed"))
    mixed = sim.forces()
    assert not np.array_equal(mixed, float64)
    assert force_errors(mixed, float64)[0] <= FLOAT32_BOUND
    sim.apply_live(sim.params.replace(precision="float64"))
    assert np.array_equal(sim.forces(), float64)
    assert np.array_equal(sim.pos, before[0]) and np.array_equal(sim.vel, before[1])


def test_an_unknown_precision_names_the_field_and_the_choices():
    with pytest.raises(ValueError, match=r"^precision = 'half': must be one of float64, mixed$"):
        Params(precision="half")


def test_the_charts_crystal_runs_in_the_mixed_precision():
    # The chart's verlet sweep in both precisions (lab.chart: mode "mixed"): at the quick sweep's coarsest dt the
    # crystal's error against its RK4 reference is the step's, the same to 1% in both, and so is the largest
    # energy error over the run, to 5%; the mixed run did run float32 arithmetic (its final energy differs)
    from lab.chart import QUICK_DTS, reference_task
    from sim.scenes import accuracy_run, make_run
    assert make_run("crystal", 1e-4, "verlet", "mixed").params.precision == "mixed"
    ref = reference_task("crystal", min(QUICK_DTS["crystal"]))
    dt = max(QUICK_DTS["crystal"])
    float64, mixed = (accuracy_run("crystal", "verlet", dt, ref, precision) for precision in ("float64", "mixed"))
    assert mixed.error == pytest.approx(float64.error, rel=0.01)
    assert mixed.energy_drift != float64.energy_drift
    assert mixed.energy_error_max == pytest.approx(float64.energy_error_max, rel=0.05)
