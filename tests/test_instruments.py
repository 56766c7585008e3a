"""The instruments and the heat bath as physics: each assertion carries the figure it holds the lab to."""

import math

import numpy as np
import pytest

from sim import BlowUp, Params, Rect, Simulation, matter
from sim import instruments as I
from sim.thermostat import EVERY

LAMBDA = matter.LAMBDA


def averaged(sim, frames, steps, *readings):
    """Step `frames` frames of `steps` and return each reading's values, one per frame."""
    out = [[] for _ in readings]
    for _ in range(frames):
        sim.step(steps)
        for values, read in zip(out, readings):
            values.append(read(sim))
    return [np.array(v) for v in out]


def kinetic_xy(sim):
    thermal = sim.vel - sim.vel.mean(axis=0)
    return 0.5 * np.sum(thermal ** 2, axis=0)


def test_temperature_counts_thermal_motion_only():
    vel = np.random.default_rng(3).normal(0.0, 0.2, (500, 2))
    t = I.kinetic_temperature(vel)
    assert t == pytest.approx(np.var(vel, axis=0, ddof=1).mean(), rel=1e-12)  # N_f = 2N - 2 in 2D
    assert I.kinetic_temperature(vel + (3.0, -1.0)) == pytest.approx(t, rel=1e-12)  # a flow is not heat
    assert I.kinetic_temperature(vel[:1]) == 0.0


@pytest.mark.parametrize("name", ["gas", "liquid"])
def test_the_bath_holds_its_target_and_samples_maxwell_boltzmann(name):
    sim = matter.make(name)
    target = sim.params.thermostat_target
    e0 = sim.energy().total_plus_ledger
    # 10 s (200 tau): with 400 particles T fluctuates by sqrt(2 / N_f) = 5% from frame to frame, so the mean of
    # the second half's 100 frames has a spread of about 0.5%.
    (temps,) = averaged(sim, 200, 500, lambda s: s.temperature())
    assert abs(temps[100:].mean() / target - 1) < 0.02
    # Speeds of one frame against the 2D Maxwell-Boltzmann (Rayleigh) law at the measured temperature.
    # Under the law p is uniform: a bound of 0.01 would fail one machine's run in a hundred.
    d, p = I.ks_test(I.thermal_speeds(sim.vel), lambda v: I.rayleigh_cdf(v, sim.temperature()))
    assert p > 1e-3, (d, p)
    # The heat the bath exchanged is booked: total + ledger stays the conserved quantity.
    assert abs(sim.energy().total_plus_ledger - e0) < 1e-3 * abs(e0)


@pytest.mark.slow  # 10 s of a 900-particle gas
def test_equipartition_between_x_and_y():
    # 900 particles of gas over 10 s: the x and y kinetic energies agree (their ratio fluctuates by a few % over
    # a second with 400 particles, since the bath rescales both alike and only collisions exchange them).
    sim = matter.make("gas", n_side=30)
    sim.step(5000)
    (kxy,) = averaged(sim, 100, 1000, kinetic_xy)
    kx, ky = kxy.mean(axis=0)
    # Seeds 1-6 (on one thread): -1.5% to +1.7%, a spread of 1.1%. A machine whose pool has another size runs
    # another trajectory (sim.engine), so the bound is 4.5 of those, not the 2% that this seed's run passed.
    assert abs(kx / ky - 1) < 0.05


def test_the_bath_is_reproducible_and_split_calls_give_the_same_bits():
    runs = []
    for calls in ((1000,), (3, 17, 480, 500)):
        sim = matter.make("gas", seed=5)
        for n in calls:
            sim.step(n)
        runs.append(sim)
    np.testing.assert_array_equal(runs[0].pos, runs[1].pos)
    assert runs[0].ledger.loss_thermostat == pytest.approx(runs[1].ledger.loss_thermostat, rel=1e-12)  # summed per call
    other = matter.make("gas", seed=6)
    other.step(1000)
    assert not np.array_equal(other.pos, runs[0].pos)  # the seed matters


def test_the_bath_acts_every_EVERY_steps_and_not_when_off():
    sim = matter.make("gas")
    sim.step(EVERY - 1)
    assert sim.ledger.loss_thermostat == 0.0
    sim.step(1)
    assert sim.ledger.loss_thermostat != 0.0
    off = matter.make("gas")
    off.apply_live(off.params.replace(thermostat_on=False))
    e0 = off.energy().total
    off.step(500)
    assert off.ledger.loss_thermostat == 0.0 and abs(off.energy().total - e0) < 1e-3 * abs(e0)


def test_dilute_gas_virial_pressure_is_the_ideal_gas_law():
    sim = matter.make("gas", n_side=8)  # 64 particles, 5 r0 apart on average, at T = 2 lambda
    sim.step(2000)
    virial, kinetic, ideal = averaged(sim, 60, 250, lambda s: s.pressure().virial, lambda s: s.pressure().kinetic,
                                      lambda s: s.n * s.temperature() / s.area)
    assert abs(virial.mean() / ideal.mean() - 1) < 0.03
    # Apart from N_f = 2N - 2 (the kinetic part is (N - 1) T / A exactly), the pairs add a small repulsive share.
    assert kinetic.mean() == pytest.approx((sim.n - 1) / sim.n * ideal.mean(), rel=1e-12)
    assert 0.0 < virial.mean() / kinetic.mean() - 1 < 0.03


def test_wall_pressure_agrees_with_the_virial_pressure_in_a_closed_box():
    # NVE in the closed box without gravity, elastic walls (the scene's): the walls' momentum per unit time and
    # length and the virial theorem's pressure are two measurements of one quantity.
    params, pos, vel = matter.scene("gas")
    sim = Simulation(params.replace(thermostat_on=False), positions=pos, velocities=vel)
    sim.step(2000)
    j0, t0 = sim.ledger.wall_impulse, sim.time
    (virial,) = averaged(sim, 80, 250, lambda s: s.pressure().virial)
    wall = (sim.ledger.wall_impulse - j0) / ((sim.time - t0) * sim.wall_length)
    assert abs(wall / virial.mean() - 1) < 0.05
    shown = sim.pressure()
    assert shown.window == pytest.approx(0.05) and shown.wall > 0  # the panel's running figure


def test_solid_g_of_r_peaks_at_the_triangular_lattice_shells():
    sim = matter.make("solid")
    sim.step(2000)
    r0 = sim.params.spacing
    r, g = sim.radial_distribution(2.3 * r0, bins=230)
    for shell in (1.0, math.sqrt(3.0), 2.0):
        window = (r > (shell - 0.15) * r0) & (r < (shell + 0.15) * r0)
        peak = r[window][np.argmax(g[window])]
        assert abs(peak / (shell * r0) - 1) < 0.02, (shell, peak / r0)


def test_psi6_tells_solid_from_melting_crystal_from_gas():
    readings = {}
    for name in matter.SCENES:
        sim = matter.make(name)
        sim.step(10000)  # 1 s: the liquid's crystal is melting (psi6 0.64 at seeds 0 and 1), the gas is a gas
        readings[name] = sim.psi6()
    assert readings["solid"] > 0.9 > readings["liquid"] > 0.5 > readings["gas"]


def largest_cluster(pos: np.ndarray, reach: float) -> int:
    """The particles of the largest cluster, two particles within `reach` of each other being in one."""
    near = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2) < reach
    label = np.arange(len(pos))
    while True:  # every particle takes the smallest label among its neighbours until none changes
        smallest = np.where(near, label[None, :], len(pos)).min(axis=1)
        if np.array_equal(smallest, label):
            return int(np.bincount(label).max())
        label = smallest


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_the_liquid_scene_melts_into_a_drop_and_its_vapour(seed):
    # At T = 0.45 lambda, where the scene first was, the drop evaporated: its largest cluster held 16-19% of the
    # particles at 10 s. At 0.36 it holds 84-92% (seeds 0-7), and it is not a crystal. The trajectory differs in its
    # last bits from machine to machine (a pool of another size sums its threads' parts in another order), and in
    # 10 s the difference has grown to the whole state: these bounds hold for any run, not for one.
    sim = matter.make("liquid", seed=seed)
    sim.step(80_000)
    (order,) = averaged(sim, 20, 1000, lambda s: s.psi6())  # 8-10 s
    drop = largest_cluster(sim.pos, 1.5 * matter.R0)
    assert 0.75 * sim.n <= drop < sim.n  # a drop, and a vapour beside it (seeds 0-7: 338-368 of 400)
    # A solid block stays above 0.9 (the solid scene), the melting crystal reads 0.61-0.68 at 1 s. Seeds 0-7:
    # means 0.46-0.52, one frame 0.43-0.54 (and 0.555 on the CI's machine).
    assert order.mean() < 0.6
    assert largest_cluster(matter.make("gas", seed=seed).pos, 1.5 * matter.R0) == 1  # the measure's own check


@pytest.mark.slow
def test_cooling_a_gas_freezes_it():
    # The panel's Cool button, pressed every simulated second from 2 lambda down to 0.1 lambda (x / 1.25 each).
    sim = matter.make("gas")
    assert sim.psi6() < 0.2
    target = sim.params.thermostat_target
    while target > 0.1 * LAMBDA:
        target = max(target / 1.25, 0.1 * LAMBDA)
        sim.apply_live(sim.params.replace(thermostat_target=target))
        sim.step(10000)
    sim.step(30000)
    # One frame's T fluctuates by 5% (400 particles: sqrt(2 / N_f)); 40 frames one tau apart average to 1%.
    # Seeds 0-5: means 0.0996-0.1025, one frame 0.097-0.110 (and 0.0898 on the CI's machine).
    (temps,) = averaged(sim, 40, 500, lambda s: s.temperature() / LAMBDA)
    assert temps.mean() == pytest.approx(0.1, rel=0.05)
    assert sim.psi6() > 0.6  # a polycrystal (seeds 0-5: 0.71-0.76), where the liquid is near 0.5 and the gas 0.16


def test_a_rolled_back_call_replays_the_same_bath_draws():
    # A blow-up with the bath on: the state kept is the one a run of just the good steps reaches, bit for bit,
    # so the replay drew the same random numbers in the same order.
    params, pos, vel = matter.scene("gas", n_side=10)
    # A deep well at a step too large for it, no force limit: it blows up after about a hundred steps.
    params = params.replace(dt=4e-4, lambda_=3.0, force_limit=1e12, thermostat_target=6.0)
    vel = vel * math.sqrt(3.0 / LAMBDA)
    blown = Simulation(params, positions=pos, velocities=vel)
    with pytest.raises(BlowUp) as exc:
        blown.step(2000)
    good = blown.steps
    assert good == exc.value.step - 1 and good >= EVERY  # the bath acted before the blow-up
    clean = Simulation(params, positions=pos, velocities=vel)
    clean.step(good)
    np.testing.assert_array_equal(blown.pos, clean.pos)
    np.testing.assert_array_equal(blown.vel, clean.vel)
    # And the generator stands where the clean run's does: the next calls draw the same numbers too.
    blown.apply_live(params.replace(dt=1e-5))
    clean.apply_live(params.replace(dt=1e-5))
    blown.step(3 * EVERY)
    clean.step(3 * EVERY)
    np.testing.assert_array_equal(blown.vel, clean.vel)


def test_g_of_r_counts_every_pair_within_range_as_all_against_all_does():
    # The pair count goes by cells: it must find exactly the pairs a check of all against all finds, for a
    # clustered, a spread and a lopsided set (one particle far away, one not finite).
    rng = np.random.default_rng(3)
    pos = np.concatenate([rng.normal(0.5, 0.05, (400, 2)), rng.uniform(0, 1, (300, 2)), [[40.0, -7.0]]])
    pos[5] = np.nan
    centres = np.arange(0, len(pos), 3, dtype=np.int64)
    r_max, bins = 0.07, 35
    got = I._pair_counts(pos, centres, r_max, bins)
    finite = np.isfinite(pos).all(axis=1)
    want = np.zeros(bins, np.int64)
    for i in centres:
        if not finite[i]:
            continue
        d = np.linalg.norm(pos[finite] - pos[i], axis=1)
        d = d[(d < r_max) & (d > 0)]
        np.add.at(want, np.minimum((d / (r_max / bins)).astype(int), bins - 1), 1)
    np.testing.assert_array_equal(got, want)
    assert want.sum() > 1000


def test_the_region_covariance_of_a_box_is_the_closed_form_and_of_a_hole_the_decomposition():
    # A rectangle a x b: gamma(r) = a b - 2 (a + b) r / pi + r^2 / pi for r <= min(a, b) (Stoyan and Stoyan).
    r = np.linspace(0.0, 0.5, 11)
    a, b = 1.0, 0.7
    np.testing.assert_allclose(I.region_covariance(r, (0.2, 0.1, 0.2 + a, 0.1 + b)),
                               a * b - 2 * (a + b) * r / np.pi + r ** 2 / np.pi, rtol=0, atol=1e-6)
    # A hole H well inside (farther than r from the walls): gamma_B - 2 |H| + gamma_H
    hole = (0.4, 0.4, 0.6, 0.5)
    r = np.linspace(0.0, 0.1, 6)
    np.testing.assert_allclose(I.region_covariance(r, (0, 0, 1, 1), [hole]),
                               I.region_covariance(r, (0, 0, 1, 1)) - 2 * 0.02 + I.region_covariance(r, hole),
                               rtol=0, atol=1e-12)
    assert I.region_covariance([0.0], (0, 0, 1, 1), [hole, (0.9, -1, 2, 0.2)])[0] == pytest.approx(1 - 0.02 - 0.02)
    # A region given as lists is the same region (the normalisation is cached by value)
    pos = np.random.default_rng(1).uniform(0.0, 1.0, (500, 2))
    as_lists = I.radial_distribution(pos, 0.1, 10, region=([0, 0, 1, 1], [list(hole)]))[1]
    np.testing.assert_array_equal(as_lists, I.radial_distribution(pos, 0.1, 10, region=((0, 0, 1, 1), (hole,)))[1])


@pytest.mark.parametrize("obstacles_on", [False, True])
def test_g_of_r_of_a_uniform_gas_is_1_up_to_the_walls(obstacles_on):
    # An ideal gas (points uniform in the free region) has g = 1 at every r: the edge correction is what gets it
    # there. Without it the unit box read 1 - 4 r / pi + r^2 / pi, 0.71 at the seed's 3 r0 (0.24).
    sim = Simulation(Params(boundary_on=True, obstacles_on=obstacles_on))
    r_max = 3 * sim.params.spacing
    thirds, plain = [], []
    for seed in range(8):
        pos = np.random.default_rng(seed).uniform(0.0, 1.0, (40_000, 2))
        for rect in (r for r in sim.obstacles if isinstance(r, Rect)):
            pos = pos[~rect.collision(pos)]
        pos = pos[:4000]
        _, g = sim.radial_distribution(r_max, 30, pos)
        thirds.append(g.reshape(3, 10).mean(axis=1))
        plain.append(I.radial_distribution(pos, r_max, 30, area=sim.area)[1][20:].mean())
    # One sample's thirds scatter by 0.7-1.7% (12 seeds; their means 0.998-1.003, without obstacles and with)
    thirds = np.array(thirds)
    assert np.all(abs(thirds.mean(axis=0) - 1) < 0.01) and np.all(abs(thirds - 1) < 0.05), thirds
    assert max(plain) < 0.85  # the correction is the difference


def test_the_compiled_speed_histogram_bins_as_numpy_does():
    rng = np.random.default_rng(11)
    vel = rng.normal(0.3, 1.7, (50_001, 2))
    edges, density, _ = I.speed_histogram(vel, bins=37)
    speeds = I.thermal_speeds(vel)
    want, want_edges = np.histogram(speeds, bins=37, range=(0.0, edges[-1]), density=True)
    np.testing.assert_allclose(edges, want_edges, rtol=0, atol=0)
    np.testing.assert_allclose(density, want, rtol=1e-12)
    assert edges[-1] == max(4 * np.sqrt(I.kinetic_temperature(vel)), speeds.max())
    # Speeds on the edges themselves, and beyond a given top: counted where numpy counts them.
    on_edges = np.column_stack([np.r_[edges, edges[-1] * 1.5], np.zeros(39)])
    on_edges[:, 0] -= on_edges[:, 0].mean()  # thermal speed = |v - v_cm|: shift so that v_cm = 0
    top = float(np.abs(on_edges[:, 0]).max()) * 0.9
    e, d, _ = I.speed_histogram(on_edges, bins=10, v_max=top)
    w, _ = np.histogram(I.thermal_speeds(on_edges), bins=10, range=(0.0, top), density=True)
    np.testing.assert_allclose(d, w, rtol=1e-12)


def test_frame_scalars_are_the_numbers_of_measure():
    """The recorder's per-frame numbers (Simulation.frame_scalars) are measure()'s, bit for bit, with every term
    at work: gravity, a particle on the drag spring (its work booked in the ledger), the walls (wall pressure)."""
    from sim import Params
    from sim.simulation import FRAME_SCALARS
    sim = Simulation(Params(grid_size=12, boundary_on=True))
    sim.step(200)
    sim.pick(0.5, 0.3)
    sim.drag_to(0.6, 0.5)
    sim.step(100)
    m = sim.measure(psi6=False)
    e, p = m.energy, m.pressure
    expected = (e.kinetic, e.potential, e.gravity, e.spring, e.ledger, e.total, e.total_plus_ledger, m.temperature,
                p.virial, p.wall)
    got = sim.frame_scalars()
    assert len(got) == len(FRAME_SCALARS)
    assert got == expected
    assert e.spring > 0 and e.gravity > 0 and e.ledger != 0 and np.isfinite(p.wall)  # (NaN: not measured)
