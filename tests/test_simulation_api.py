"""The Simulation facade: typed results, live edits that refuse restart-only fields, threads chosen per call."""

import numba
import numpy as np
import pytest

from sim import FORCE_PATHS, INTEGRATORS, BlowUp, ForcePath, Integrator, Params, Simulation


def test_step_returns_this_calls_statistics_and_the_ledger_sums_them():
    sim = Simulation(Params(grid_size=10))
    calls = [sim.step(2000) for _ in range(5)]  # 1 s: the block falls onto the obstacles
    assert all(c.steps == 2000 for c in calls)
    assert sum(c.collisions for c in calls) == sim.collisions > 0
    assert sum(c.loss_collision for c in calls) == pytest.approx(sim.ledger.loss_collision)
    e = sim.energy()
    assert e.total == pytest.approx(e.kinetic + e.potential + e.gravity + e.spring)
    assert e.total_plus_ledger == pytest.approx(e.total + e.ledger)
    events = sim.frame_events()
    assert len(events.particle) == len(events.obstacle) == len(events.contact) == len(events.normal)


def test_apply_live_takes_live_fields_and_refuses_a_restart_only_one_by_name():
    sim = Simulation()
    sim.step(10)
    pos = sim.pos.copy()
    with pytest.raises(ValueError, match=r"grid_size = 5: applies on restart only"):
        sim.apply_live(sim.params.replace(grid_size=5, dt=2e-4))
    assert sim.params.grid_size == 3 and sim.params.dt == 1e-4  # nothing applied, not even the live part
    np.testing.assert_array_equal(sim.pos, pos)
    sim.apply_live(sim.params.replace(dt=2e-4, friction=0.9))
    assert sim.params.dt == 2e-4 and sim.params.friction == 0.9
    sim.restart(sim.params.replace(grid_size=5))
    assert sim.n == 25


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads to tell the choice apart")
def test_the_thread_count_is_chosen_per_call_and_the_process_keeps_its_own():
    big = Simulation(Params(grid_size=32))       # 1,024 particles: stepped on every thread
    small = Simulation(Params(grid_size=3))      # 9: stepped on one
    numba.set_num_threads(1)
    try:
        big.step(5)
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    small.step(5)
    assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS
    small.vel[0] = (np.nan, 0.0)
    with pytest.raises(BlowUp):
        small.step(5)
    assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS  # also when a step raises


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads to tell the cap apart")
def test_a_step_capped_to_fewer_threads_runs_on_them_and_computes_the_same_bits():
    params = Params(grid_size=32, obstacles_on=True)  # 1,024 particles: stepped on every thread uncapped
    free, capped = Simulation(params), Simulation(params)
    assert capped.step_threads == numba.config.NUMBA_NUM_THREADS
    seen = []
    set_threads = numba.set_num_threads
    try:
        numba.set_num_threads = lambda k: (seen.append(k), set_threads(k))
        capped.step(10, threads=1)
    finally:
        numba.set_num_threads = set_threads
    assert seen == [1, numba.config.NUMBA_NUM_THREADS]  # the call on one thread, then the process's own back
    free.step(10)
    for call in range(300):  # 3,000 steps more: list rebuilds, collisions with the floor and the boxes
        free.step(10)
        capped.step(10, threads=1 if call % 3 == 0 else None)
        free.pair_sums(), capped.pair_sums()  # the last force pass's sums taken on both
    assert free.list_rebuilds > 10 and free.collisions > 0
    np.testing.assert_array_equal(capped.pos, free.pos)
    np.testing.assert_array_equal(capped.vel, free.vel)
    assert capped.energy() == free.energy() and capped.ledger.removed == free.ledger.removed


def test_the_named_choices_have_one_source():
    assert INTEGRATORS == tuple(m.name.lower() for m in Integrator) == ("euler", "symplectic_euler", "verlet", "rk4")
    assert FORCE_PATHS == ("auto", "brute", "cells", "neighbor_list")
    assert [ForcePath[p.upper()] for p in FORCE_PATHS[1:]] == list(ForcePath)
    for path in FORCE_PATHS[1:]:
        assert Simulation(Params(grid_size=5), force_path=path).force_path == path


def test_the_thread_choice_probes_one_thread_and_takes_it_only_while_it_is_faster():
    from sim.thread_choice import MARGIN, PROBE_CALLS, PROBE_SECONDS, ThreadChoice
    choice = ThreadChoice(2)
    seen = []

    def run(seconds_per_step_on, calls, steps=10):
        for _ in range(calls):
            k = choice.threads()
            seen.append(k)
            choice.observe(k, steps, steps * seconds_per_step_on[k])

    # A quiet machine: the pool is faster; one thread is probed once every PROBE_SECONDS of stepping, not taken
    run({2: 1e-3, 1: 1.5e-3}, 1000)  # 10 s
    assert choice.current == 2 and seen.count(1) == pytest.approx(10.0 / PROBE_SECONDS, abs=1)
    # Another process holds a core: one thread is faster, taken at the next probe, kept while it stays faster
    seen.clear()
    run({2: 5e-3, 1: 2e-3}, 200)
    assert choice.current == 1 and choice.switches == 1 and seen.index(1) < len(seen) // 2
    assert seen[seen.index(1):].count(2) >= 1  # the pool is probed in turn
    # Quiet again: back to the pool at its next probe
    run({2: 1e-3, 1: 1.5e-3}, 400)
    assert choice.current == 2 and choice.switches == 2
    # Within the margin, no switch: one thread must be clearly faster, not a noisy call; the pool comes back as
    # soon as it is faster at all
    run({2: 1e-3, 1: 1e-3 * MARGIN * 1.05}, 1000)
    assert choice.current == 2 and choice.switches == 2
    run({2: 1e-3, 1: 1e-3 * MARGIN * 0.95}, 400)
    assert choice.current == 1 and choice.switches == 3
    run({2: 0.95e-3 * MARGIN, 1: 1e-3 * MARGIN}, 400)
    assert choice.current == 2 and choice.switches == 4
    assert ThreadChoice(1).threads() == 1  # a pool of one: nothing to choose
    # A first call that built the list and warmed the caches (50 times slower a step) does not make one thread
    # look faster at the next probe
    choice, seen = ThreadChoice(2), []
    choice.observe(2, 1, 0.05)
    run({2: 1e-3, 1: 1.5e-3}, 300)
    assert choice.switches == 0 and seen.count(1) >= 1
    # Long calls (a million particles): a probe only every PROBE_CALLS calls, so it costs a few percent at most
    choice, seen = ThreadChoice(2), []
    run({2: 0.05, 1: 0.08}, 100)  # calls of 0.5 s
    assert seen.count(1) == pytest.approx(100 / (PROBE_CALLS + 1), abs=1)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads to tell the choice apart")
def test_a_run_whose_step_calls_moved_to_one_thread_computes_the_same_bits(monkeypatch):
    import sim.thread_choice as TC
    monkeypatch.setattr(TC, "PROBE_SECONDS", 0.0)  # a probe every other call
    monkeypatch.setattr(TC, "MARGIN", 1e9)         # and every probe taken: the count flips call by call
    flipping, plain = Simulation(Params(grid_size=20)), Simulation(Params(grid_size=20))
    plain._thread_choice = TC.ThreadChoice(1)  # (its pool is rebuilt as 2 at the first call: kept on it below)
    counts = []
    for _ in range(40):
        flipping.step(250)  # 1 s in all: the block reaches the obstacles
        counts.append(flipping._thread_choice.current)
        plain.step(250, threads=plain.step_threads)
    assert set(counts) == {1, 2}
    np.testing.assert_array_equal(flipping.pos, plain.pos)
    np.testing.assert_array_equal(flipping.vel, plain.vel)
    assert flipping.collisions == plain.collisions > 0
