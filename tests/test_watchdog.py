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


@pytest.mark.parametrize("grid, friction, dt", [(10, 0.5, 1e-4), (10, 0.2, 5e-5), (12, 0.5, 1e-4)])
def test_a_block_dropped_onto_the_obstacles_gains_no_energy_from_collisions(grid, friction, dt):
    # With the old velocity's tangential part in the response (the reading this replaced), these piles gained
    # 11%, 50% and 26% of their energy in play by 1.2 s: sliding particles kept their speed against the forces.
    sim = Simulation(Params(grid_size=grid, friction=friction, dt=dt))
    start = sim.energy().total
    dog = watched(sim, 1.2)
    assert sim.collisions > 10_000                       # a pile in contact, not a few bounces
    assert dog.collision_gain <= 1e-3 * COLLISION_GAIN    # contacts took energy out, never put it in
    assert sim.ledger.loss_collision > 0
    assert dog.energy_error < 1e-3                       # and the ledger books it: total + ledger holds
    assert sim.energy().total < start and dog.warnings == []


def test_energy_put_in_by_collisions_is_flagged():
    sim = Simulation(Params())
    dog = Watchdog()
    terms = sim.energy()
    dog.check(sim, terms)
    scale = dog.scale
    # A contact rule that lifted particles against the forces would drive the ledger's collision entry below
    # its start: the watchdog names it once, with the figure and the threshold.
    injected = terms._replace(loss_collision=terms.loss_collision - 2 * COLLISION_GAIN * scale)
    new = dog.check(sim, injected)
    assert dog.collision_gain == pytest.approx(2 * COLLISION_GAIN)
    assert len(new) == 1 and "collisions put in 0.02 of the energy in play (threshold 0.01)" in new[0]
    assert dog.check(sim, injected) == [] and len(dog.warnings) == 1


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


def test_a_headless_run_says_a_warning_when_it_is_raised_not_only_at_the_end():
    from lab.headless import run_headless
    from lab.session import Session
    session = Session(Simulation(Params(grid_size=10, dt=0.01, lambda_=10.0)))
    told = []
    report = run_headless(session, 300, notify=lambda line: told.append((session.sim.frame, line)))
    assert told and told[0][1].startswith("warning: energy error")
    assert told[0][0] < 100 < report["frames"]  # said within the first hundred frames of the 300
    assert [line for _, line in told] == [f"warning: {w}" for w in report["warnings"]]  # each once, all of them
