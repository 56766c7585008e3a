"""The panel's instruments without a display: the heat bath's Heat and Cool, its live fields, the scene chooser,
the temperature and pressures in the read-out, the speed histogram and the pair-potential diagram."""

import numpy as np
import pytest

from lab.instrument_plots import potential_plot
from lab.panel_model import HEAT_FACTOR, HEAT_FLOOR_OVER_LAMBDA, PanelModel
from lab.scene_choice import SEED_DEMO
from sim import Params, forces, matter


def small_scene(name, n_side=10, steps_per_frame=100):
    """A state of matter of n_side^2 particles with fixed steps per frame (so a frame is a known time)."""
    model = PanelModel(steps_per_frame=steps_per_frame)
    assert model.choose_scene(name) == (True, "")
    model.restart(model.sim.params.replace(grid_size=n_side))
    return model


def mean_temperature(model, frames):
    """The read-out's temperature averaged over `frames` frames (one instantaneous T of 100 particles
    fluctuates by sqrt(2 / N_f) = 10%)."""
    values = []
    for _ in range(frames):
        model.advance()
        model.frames_shown = 0  # every frame a read-out frame
        assert model.refresh_readouts()
        values.append(model.measurements.temperature)
    return float(np.mean(values))


# ---------------------------------------------------------------------------------------------------- heat and cool
def test_heat_multiplies_the_target_by_1_25_and_the_temperature_follows():
    model = small_scene("liquid")
    target = model.sim.params.thermostat_target
    assert target == pytest.approx(matter.TEMPERATURE["liquid"] * matter.LAMBDA)
    before = mean_temperature(model, 20)  # 2000 steps, 0.2 s = 4 tau of the bath
    for _ in range(3):
        assert model.heat() == (True, "")
    assert model.sim.params.thermostat_target == pytest.approx(target * HEAT_FACTOR ** 3, rel=1e-15)  # one x1.25 a press
    assert model.shown_value("thermostat_target") == f"{target * HEAT_FACTOR ** 3:g}"
    mean_temperature(model, 30)  # 6 tau to settle
    after = mean_temperature(model, 20)
    assert after > 1.4 * before  # the target went up by 1.95x
    assert "T/lambda" in model.stats_lines[4] and f"bath at {model.sim.params.thermostat_target:.4g}" in \
        model.stats_lines[4]


def test_cool_divides_the_target_by_1_25_and_the_temperature_follows():
    model = small_scene("gas")
    target = model.sim.params.thermostat_target
    before = mean_temperature(model, 10)
    for _ in range(4):
        model.cool()
    assert model.sim.params.thermostat_target == pytest.approx(target / HEAT_FACTOR ** 4, rel=1e-15)
    mean_temperature(model, 30)
    assert mean_temperature(model, 20) < 0.6 * before  # the target went down to 0.41x


def test_with_the_bath_off_heat_switches_it_on_at_1_25_times_the_current_temperature():
    model = small_scene("gas")
    assert model.edit("thermostat_on", False) == (True, "") and model.sim.params.thermostat_on is False
    for _ in range(5):
        model.advance()
    t = model.sim.temperature()
    assert t > 0.1  # a gas at about 2 lambda
    model.heat()
    assert model.sim.params.thermostat_on is True and model.sim.params.thermostat_target == t * HEAT_FACTOR
    model.edit("thermostat_on", False)
    t = model.sim.temperature()
    model.cool()
    assert model.sim.params.thermostat_on is True and model.sim.params.thermostat_target == t / HEAT_FACTOR


def test_heat_from_rest_starts_from_the_floor():
    model = PanelModel()  # the seed's demo starts at rest: T = 0
    assert model.sim.temperature() == 0.0
    model.heat()
    assert model.sim.params.thermostat_target == pytest.approx(HEAT_FLOOR_OVER_LAMBDA * 0.1 * HEAT_FACTOR)
    model.edit("thermostat_target", "1e4")  # the top of the range: one more Heat is refused, with the range
    ok, msg = model.heat()
    assert not ok and msg.startswith("thermostat_target =") and "[0, 10000]" in msg
    assert model.sim.params.thermostat_target == 1e4 and model.messages["thermostat_target"].error


@pytest.mark.parametrize("text", ["abc", "0", "-1", "nan"])
def test_a_bad_time_constant_keeps_the_old_value_and_names_the_field(text):
    model = PanelModel()
    ok, msg = model.edit("thermostat_tau", text)
    assert not ok and msg.startswith("thermostat_tau =") and "(0, 1000]" in msg
    assert model.sim.params.thermostat_tau == 0.05 and model.shown_value("thermostat_tau") == "0.05"
    assert model.messages["thermostat_tau"] == (msg, True)
    ok, msg = model.edit("thermostat_tau", "0.2")  # live: applies at once
    assert ok and msg == "" and model.sim.params.thermostat_tau == 0.2 and model.pending == {}


# ---------------------------------------------------------------------------------------------------- scenes
def test_choosing_gas_gives_400_particles_near_two_lambda_and_restart_keeps_it():
    model = PanelModel(steps_per_frame=50)
    assert model.scene == SEED_DEMO and model.sim.n == 9
    model.choose_scene("gas")
    assert model.scene == "gas" and model.sim.n == 400 and model.sim.params.gravity_on is False
    start = model.sim.pos.copy()
    t = mean_temperature(model, 10)
    assert t / model.sim.params.lambda_ == pytest.approx(matter.TEMPERATURE["gas"], rel=0.1)
    assert "particles 400" in model.stats_lines[1]
    model.restart()
    assert model.scene == "gas" and model.sim.n == 400 and model.sim.steps == 0
    np.testing.assert_array_equal(model.sim.pos, start)  # the scene's start again
    model.choose_scene(SEED_DEMO)
    assert model.sim.n == 9 and model.sim.params == Params()


def test_an_unknown_scene_changes_nothing():
    model = PanelModel()
    sim = model.sim
    ok, msg = model.choose_scene("plasma")
    assert not ok and msg.startswith("scene = 'plasma'") and "gas" in msg
    assert model.sim is sim and model.messages["scene"].error


# ---------------------------------------------------------------------------------------------------- read-outs
def test_the_read_out_shows_the_instruments_of_sim_measure():
    model = small_scene("solid")
    mean_temperature(model, 3)
    m = model.measurements
    assert m.psi6 > 0.8  # a crystal
    assert f"T {m.temperature:.4g}" in model.stats_lines[4] and f"psi6 {m.psi6:.3f}" in model.stats_lines[4]
    assert f"virial {m.pressure.virial:.4g}" in model.stats_lines[5] and "wall" in model.stats_lines[5]
    sp = model.speeds
    assert np.sum(sp.density) * sp.width == pytest.approx(1.0)  # a density
    t = model.sim.temperature()
    np.testing.assert_allclose(sp.rayleigh, sp.centres / t * np.exp(-sp.centres ** 2 / (2 * t)))


def test_the_potential_diagram_follows_the_desired_params_and_the_temperature():
    model = small_scene("gas")
    mean_temperature(model, 2)
    pot = model.potential()
    lam, r0 = model.sim.params.lambda_, model.sim.params.spacing
    assert pot.r0 == r0 and pot.cutoff == 2 * r0
    assert pot.u_min == pytest.approx(-0.9 * lam, rel=0.01)  # the smoothed well is 10% shallower than LJ
    assert pot.temperature_level == pytest.approx(pot.u_min + model.measurements.temperature)
    assert pot.temperature_level > 0  # a gas: pairs leave the well
    lo, hi = pot.y_range
    assert lo < pot.u_min and hi > pot.temperature_level
    law = forces.pair_law(lam, r0, model.sim.params.force_limit)
    i = len(pot.r) // 2
    assert pot.u[i] == forces.limited_energy(pot.r[i], law)
    model.edit("r0", "0.03")  # pending, and the diagram already shows it
    assert model.pending == {"r0": 0.03} and model.potential().r0 == 0.03
    model.edit("force_limit", "1")  # below the strongest attraction: the clamp acts in a band past r0 too
    bands = model.potential().clamp_bands
    assert len(bands) == 2 and bands[1][0] > 0.03 and bands[1][0] < bands[1][1]


def test_a_cold_state_sits_at_the_bottom_of_the_well():
    pot = potential_plot(Params(r0=0.025), temperature=0.0)
    assert pot.temperature_level == pot.u_min
    assert pot.clamp_bands == ((pot.r[0], forces.pair_law(0.1, 0.025, 1000.0).r_rep),)
