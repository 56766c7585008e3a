"""The fast path (velocity Verlet on the neighbour list), which keeps the state in slot (cell) order for a whole
`step` call: it must be invisible from outside. Particle indices, picking, collision events and the blow-up
report are by particle; splitting a run into calls changes nothing; and it follows the brute-force path."""

import json

import numpy as np
import pytest

from sim import BlowUp, Params, Simulation

FREE = dict(gravity_on=False, boundary_on=False, obstacles_on=False)


def hot_block(n=30, seed=4, **kw):
    # A warm block: particles move enough for the list to be rebuilt (and the state re-sorted) within a call.
    sim = Simulation(Params(grid_size=n, **kw), force_path="neighbor_list")
    sim.vel = np.random.default_rng(seed).normal(0, 0.3, sim.vel.shape)
    return sim


def test_step_zero_changes_nothing():
    sim = hot_block()
    sim.step(20)
    pos, vel = sim.pos.copy(), sim.vel.copy()
    sim.step(0)
    np.testing.assert_array_equal(sim.pos, pos)
    np.testing.assert_array_equal(sim.vel, vel)


def test_one_call_equals_the_same_steps_split_into_calls():
    whole, split = hot_block(), hot_block()
    whole.step(60)
    for n in (1, 7, 22, 30):
        split.step(n)
    assert whole.list_rebuilds > 2  # the state was re-sorted inside the calls
    np.testing.assert_array_equal(whole.pos, split.pos)
    np.testing.assert_array_equal(whole.vel, split.vel)


@pytest.mark.parametrize("kw", [FREE, dict(gravity_on=True, boundary_on=True, obstacles_on=True)])
def test_fast_path_follows_brute_force_with_a_picked_particle(kw):
    # Dragging particle 123 on the spring while the list is rebuilt: the spring must stay on particle 123
    # whatever slot it has moved to, and obstacles (when on) must act on the right particles.
    runs = {}
    for path in ("neighbor_list", "brute"):
        sim = Simulation(Params(grid_size=20, **kw), force_path=path)
        sim.vel = np.random.default_rng(8).normal(0, 0.3, sim.vel.shape)
        sim.step(5)
        assert sim.pick(*sim.pos[123], radius=1e-9) == 123
        sim.drag_to(0.9, 0.9)
        for _ in range(4):
            sim.step(25)
        runs[path] = sim
    fast, ref = runs["neighbor_list"], runs["brute"]
    assert fast.list_rebuilds > 2
    assert np.linalg.norm(fast.pos[123] - (0.9, 0.9)) < np.linalg.norm(Simulation(Params(grid_size=20)).pos[123]
                                                                     - (0.9, 0.9))  # pulled toward the target
    np.testing.assert_allclose(fast.pos, ref.pos, rtol=0, atol=1e-9)
    assert fast.collisions == ref.collisions
    assert fast.energy().total_plus_ledger == pytest.approx(ref.energy().total_plus_ledger, rel=1e-9)


def test_collision_events_name_the_particle_that_hit():
    sim = Simulation(Params(grid_size=20, obstacles_on=True), force_path="neighbor_list")
    sim.vel = np.random.default_rng(2).normal(0, 8.0, sim.vel.shape)  # fast enough to reach floor and walls
    seen = 0
    for _ in range(300):
        sim.step(1)
        ev = sim.frame_events()
        # A particle's contact point is where the rule left it, its final position this step.
        np.testing.assert_array_equal(sim.pos[ev.particle], ev.contact)
        seen += len(ev.particle)
    assert seen > 0


@pytest.mark.parametrize("particle", [0, 123, 899])
def test_blowup_names_the_particle_not_its_slot(particle):
    sim = hot_block(**FREE)
    sim.step(10)  # sorted by cell: slots and particle indices differ now
    sim.vel[particle, 1] = np.inf
    with pytest.raises(BlowUp) as exc:
        sim.step(5)
    assert exc.value.particle == particle and exc.value.step == 11
    assert np.all(np.isfinite(sim.pos)) and sim.steps == 10


def test_what_happens_between_calls_is_honoured():
    # The fast path skips re-gathering its cell-ordered copy when nothing changed since the last call; a write
    # into the arrays in place, or a diagnostic that uses the same scratch arrays, must not go unnoticed.
    ref, sim = hot_block(), hot_block()
    ref.step(15)
    sim.step(15)
    sim.forces()  # reuses the fast path's scratch arrays
    sim.energy()
    sim.step(10)
    ref.step(10)
    np.testing.assert_array_equal(sim.pos, ref.pos)
    sim.vel[77] = (0.4, -0.2)  # in place, bypassing the setter
    sim.step(10)
    restarted = Simulation(Params(grid_size=30), positions=ref.pos, velocities=ref.vel, force_path="neighbor_list")
    restarted.vel[77] = (0.4, -0.2)
    restarted.step(10)
    ref.step(10)
    np.testing.assert_allclose(sim.pos, restarted.pos, rtol=0, atol=1e-12)
    assert np.abs(sim.pos[77] - ref.pos[77]).max() > 1e-4  # the write took effect


def test_fast_path_follows_brute_force_far_outside_the_partition_region(rng):
    # Clusters far outside [-1, 2]^2 sit clamped in edge cells of the list's grid; re-sorting and stepping them
    # in cell order must still find every pair.
    cluster = 0.5 + rng.normal(0, 0.004, (150, 2))
    pos = np.concatenate([cluster + (40.0, -25.0), cluster + (-15.0, 6.0), cluster])
    vel = rng.normal(0, 0.3, pos.shape)
    params = Params(r0=0.002, lambda_=0.05, force_limit=200.0, **FREE)
    fast = Simulation(params, positions=pos, velocities=vel, force_path="neighbor_list")
    ref = Simulation(params, positions=pos, velocities=vel, force_path="brute")
    for _ in range(5):
        fast.step(20)
        ref.step(20)
    assert fast.list_rebuilds > 1
    np.testing.assert_allclose(fast.pos, ref.pos, rtol=0, atol=1e-9)
    assert np.abs(fast.pos - pos).max() > 1e-3  # they did move


def test_the_last_force_pass_sums_the_pair_energy_and_virial_of_the_final_state():
    # The recorder and the panel read the energy after every call: it comes from the call's own last force pass,
    # and must be the final state's to rounding, never a stale or a pre-collision one: where a collision moved
    # particles after that pass, their pairs are corrected to where it put them.
    sim = Simulation(Params(grid_size=20, gravity_on=True, boundary_on=True, obstacles_on=False),
                     force_path="neighbor_list")
    sim.pos = sim.pos - [0.0, sim.pos[:, 1].min() - 0.5 * sim.params.spacing]  # falls onto the floor soon
    clear = contact = 0
    sim.pair_sums()  # asked for: from the next call on, each call's last force pass takes them
    for _ in range(300):
        if clear > 5 and contact > 5:
            break
        sim.step(7)
        from_pass = sim._engine._sums
        touched = sim.frame_events().particle.size > 0  # a contact in the call (its last step: most of them)
        energy, virial = sim.pair_sums()
        ref_energy, ref_virial = sim.pair_sums_reference()
        assert from_pass is not None  # no pass of its own, contacts or not
        assert (energy, virial) == from_pass
        assert energy == pytest.approx(ref_energy, rel=1e-11, abs=1e-9)
        assert virial == pytest.approx(ref_virial, rel=1e-11, abs=1e-9)
        contact += touched
        clear += not touched
        assert not sim._engine.ws.slots.moved.any()  # the marks are cleared for the next call
    assert clear > 0 and contact > 5
    # A write into the state after the call: the pass's sums are not the state's any more.
    sim.pos = sim.pos + 0.01 * sim.params.spacing
    assert sim.pair_sums()[0] == pytest.approx(sim.pair_sums_reference()[0], rel=1e-11, abs=1e-9)


def test_the_collision_correction_of_the_pair_sums_is_what_a_pass_after_the_collisions_gives():
    # Many contacts at once, two moved particles in one pair among them: a dense block pressed into the floor
    # and against a wall, in a call of one step (so the step with the contacts is the summed one). The pass's
    # sums with the correction equal all pairs over the final positions to rounding.
    sim = Simulation(Params(grid_size=12, gravity_on=True, boundary_on=True, obstacles_on=False),
                     force_path="neighbor_list")
    sim.pos = 0.9 * (sim.pos - sim.pos.min(axis=0)) + [0.0, 0.001]
    sim.vel = np.tile([-3.0, -3.0], (sim.n, 1))
    sim.pair_sums()
    sim.step(1)
    moved = int((sim._engine.ws.hits.obstacle >= 0).sum())
    assert moved >= 10
    from_pass = sim._engine._sums
    assert from_pass is not None
    energy, virial = sim.pair_sums_reference()
    assert from_pass[0] == pytest.approx(energy, rel=1e-12, abs=1e-10)
    assert from_pass[1] == pytest.approx(virial, rel=1e-12, abs=1e-10)


def test_a_run_that_never_asks_for_the_pair_sums_does_not_take_them():
    sim = hot_block()
    sim.step(5)
    assert sim._engine._sums is None  # nobody asked: the force passes stay as they were
    sim.pair_sums()
    sim.step(5)
    assert sim._engine._sums is not None
    sim.step(5)  # not asked since the last call
    assert sim._engine._sums is None


def test_moved_pair_change_is_the_difference_of_two_passes_over_the_list():
    # The correction alone: move a few slots (two of them neighbours) by less than half the skin and compare with
    # the sums over the whole list before and after.
    from sim.neighbors import half_list_sums, moved_pair_change
    sim = hot_block()
    sim.pair_sums()
    sim.step(3)
    ws, p = sim._engine.ws, sim.step_params()
    st = ws.nlist.status[0]
    assert st["valid"] and st["slots_current"]
    half2 = (0.5 * p.skin) ** 2
    before = half_list_sums(ws.slots.pos, ws.nlist, p.law, half2)
    row = int(np.argmax(ws.nlist.cnt))
    chosen = [row, int(ws.nlist.flat[ws.nlist.first[row]]), 5, sim.n // 2]
    rng = np.random.default_rng(1)
    for k in chosen:
        ws.slots.moved[k] = 1
        ws.slots.moved_from[k] = ws.slots.pos[k]
        ws.slots.pos[k] += rng.uniform(-0.05, 0.05, 2) * p.skin
    after = half_list_sums(ws.slots.pos, ws.nlist, p.law, half2)
    d_energy, d_virial, ok = moved_pair_change(ws.slots, ws.sort.cell_start, st["ncx"], st["ncy"], p.law,
                                               ws.nlist.ref_pos, half2)
    assert ok and before[2] and after[2]
    assert abs(after[0] - before[0]) > 1e-6 * abs(before[0])  # the moves changed the sums: the test can tell
    assert d_energy == pytest.approx(after[0] - before[0], rel=1e-9, abs=1e-12)
    assert d_virial == pytest.approx(after[1] - before[1], rel=1e-9, abs=1e-12)
    assert not ws.slots.moved.any()


def test_inside_reading_the_state_is_compared_once_and_again_after_a_step(monkeypatch):
    import sim.engine as engine_module
    sim = hot_block()
    sim.step(3)
    compares = []
    same_state = engine_module.same_state
    monkeypatch.setattr(engine_module, "same_state", lambda *a: compares.append(1) or same_state(*a))
    with sim.reading():
        assert not sim.changed_since_step and not sim.changed_since_step
        sim.pair_sums()
        sim.capture()
        assert len(compares) == 1       # the frame's read-outs share one pass over the state
        sim.step(2)                     # a step inside: what was found before holds no more
        assert not sim.changed_since_step
        assert len(compares) == 3       # the step's own check, then one more
    sim.vel[0, 0] += 1.0                # outside a reading block every ask compares: a write is seen
    assert sim.changed_since_step and len(compares) == 4


def test_one_thread_follows_numbas_thread_count_in_compiled_code():
    # sim.one_thread: the kernels run their loops plain when numba runs one thread (small scenes, dask workers).
    import numba
    from numba import njit

    from sim.one_thread import one_thread

    @njit
    def ask():
        return one_thread()

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert ask()
        if numba.config.NUMBA_NUM_THREADS > 1:
            numba.set_num_threads(2)
            assert not ask()
    finally:
        numba.set_num_threads(before)


def test_the_step_kernels_load_from_numbas_cache_in_a_new_process():
    # numba.get_num_threads() compiled into a kernel made it uncachable (a ctypes pointer): every process compiled
    # the step afresh (minutes). A second process must load the step of a small scene (brute force, every
    # integrator's per-step loops) and of the neighbour list's fast path from the cache, compiling nothing.
    import subprocess
    import sys
    code = ("import json; from sim import Params, Simulation; from sim.engine import advance\n"
            "for kw in (dict(), dict(grid_size=12, integrator='rk4'), dict(grid_size=12)):\n"
            "    Simulation(Params(**kw)).step(3)\n"
            "print(json.dumps([sum(advance.stats.cache_hits.values()), sum(advance.stats.cache_misses.values())]))")
    for _ in range(2):  # the first may compile what no test before it did
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900, check=True)
    hits, misses = json.loads(out.stdout.strip().splitlines()[-1])
    assert hits >= 1 and misses == 0, out.stderr[-2000:]
