"""The accuracy watchdog: a wrong time step or an energy-injecting contact rule is said, not passed on silently."""

import json

import pytest

from conftest import run_cli
from lab.panel_model import PanelModel
from sim import Params, Simulation, matter
from sim.watchdog import COLLISION_GAIN, ENERGY_ERROR, Watchdog


def watched(sim, seconds, checks=60):
    dog = Watchdog()
    dog.check(sim)
    steps = int(round(seconds / sim.params.dt))
    for _ in range(checks):
        sim.step(steps // checks)
        dog.check(sim)
    return dog


def test_a_block_dropped_with_friction_half_gains_energy_from_collisions_at_the_default_step():
    dog = watched(Simulation(Params(grid_size=10, dt=1e-4)), 0.6)
    assert dog.collision_gain > COLLISION_GAIN and any("collisions put in" in w for w in dog.warnings)
    assert dog.energy_error < ENERGY_ERROR  # the ledger books it: total + ledger still holds
    small = watched(Simulation(Params(grid_size=10, dt=2.5e-5)), 0.6)
    assert small.collision_gain < COLLISION_GAIN and small.warnings == []


def test_the_default_scenes_raise_no_warning():
    for sim in (Simulation(Params()), matter.make("solid"), matter.make("liquid"), matter.make("gas")):
        dog = watched(sim, 0.3)
        assert dog.warnings == [] and dog.energy_error < 0.01, sim.params


def test_a_time_step_far_too_large_is_flagged_and_strict_exits_with_its_code():
    args = ("run", "--frames", 300, "--dt", "0.01", "--grid-size", 30, "--lambda", 10)
    r = run_cli(*args, "--json")
    assert r.returncode == 0
    report = json.loads(r.stdout)
    assert report["energy_error"] > ENERGY_ERROR and any("energy error" in w for w in report["warnings"])
    assert "particle-lab: warning: energy error" in r.stderr
    r = run_cli(*args, "--strict")
    assert r.returncode == 4 and "warning: energy error" in r.stderr
    quiet = run_cli("run", "--frames", 100, "--strict", "--json")
    assert quiet.returncode == 0 and json.loads(quiet.stdout)["warnings"] == []


@pytest.mark.parametrize("pause", [False, True])
def test_the_panel_shows_the_warning_and_can_pause(pause):
    model = PanelModel(Params(grid_size=10, dt=0.01, lambda_=10.0), steps_per_frame=10)
    model.pause_on_warning = pause
    for _ in range(40):
        model.advance()
        model.frame_shown()
        model.refresh_readouts()
    assert model.status.text.startswith("Warning: energy error")
    assert model.paused == pause
    assert any(line.startswith("energy error") for line in model.stats_lines)
