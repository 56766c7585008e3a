"""The engine: one run's compiled core (state, workspaces, force path) and `advance`, many steps per call.

Contract.
- `advance(s, ws, p, bath, nsteps, stats, sums)` (compiled) advances `nsteps` steps inside compiled code (Python is
  paid once per call, i.e. once per frame). Velocity Verlet on the neighbour list takes the hot path
  (sim.fast_path); everything else takes a reference step (sim.integrators) followed by the collision pass
  (sim.collision.collide_step: seed D, whose "new velocity" is the one computed from the new force), so
  `s.force` always holds the force at the current positions (as computed before the collision projection,
  which moves a particle by at most its penetration). The loop stops early at the first step that leaves a
  particle non-finite, farther than `p.far` from the origin or faster than `p.vfar`; `stats` (sim.ledger) then
  says which particle and step. The heat bath (sim.thermostat) acts after the steps its schedule names. After
  a call with no bad step `ws.backup` holds the final state.
- `Engine(pos, vel, table, path, rk4)` owns the arrays for one run. `run(p, nsteps)` is one call: it chooses
  the thread count for this call only (`step_threads`, or fewer if the caller caps it: the same bits; restoring
  the process's own), recomputes the forces first when the state or the parameters changed since the last call
  (`state_changed`; `changes` counts such calls), and grows the neighbour list after a call that found it too
  small; its last force pass also sums the pair energy and virial of the final state, the pairs of particles a
  collision then moved corrected to where it put them (`listed_pair_sums` returns them while the state is
  unchanged). `refresh_forces(p)` evaluates the forces at the current state (the run's next step starts from
  them); `forces_aside(p)` the same in copies, for a read-out that leaves the run alone. The diagnostics
  (energy, cells for display) use a workspace of their own (`diagnostics`), so they never disturb the neighbour
  list's order between steps.
- `capture()` is the engine's part of a snapshot (`EngineState`): the state, the force and the spring's damping
  term it carries into the next step, and on the neighbour-list path the slot order and where the slots were at
  the list's build. `restore(saved, p)` puts it back into an engine of the same size and path so that the next
  call computes the same bits as the captured engine's next call would (the list rebuilt entry for entry from
  its build positions, the force not recomputed). Same bits also need the same numba pool (NUMBA_NUM_THREADS)
  when the list is made: its thread blocks and side buffers set the order of the force sums (a call capped to
  fewer threads runs the same blocks, so the same bits).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from .codes import ForcePath, Integrator
from .collision import collide_step, collider
from .fast_path import advance_verlet_sorted
from .force_paths import compute_forces
from .integrators import copy_pair, reference_step
from .ledger import blew_up, book_damping, book_step, new_call_stats
from .thermostat import Bath, apply_bath, bath_applies
from .neighbors import gather, half_list_sums, restore_list, with_capacity
from .workspace import StepParams, copied, new_state, new_workspace

# The neighbour list's status fields a snapshot keeps (sim.neighbors.NL_STATUS).
LIST_FIELDS = ("valid", "rebuilds", "need", "slots_current")

# Below this many particles one thread is faster: waking a second thread costs more than it saves (measured on
# the LAMMPS comparison's scene, 2 cores: 1 thread 1.18x faster at 144 particles, 2 threads 1.03x at 196 and
# 1.14x at 256).
SERIAL_BELOW = 196
# Below this many particles all pairs cost no more than any grid (`particle-lab bench --paths`, 2 cores: brute
# force, cell list and neighbour list within 10% of each other up to 16 particles; from 36 the neighbour list
# wins by 20% and more, the cell list from 64), so the simplest path is used.
BRUTE_BELOW = 16
SKIN = 0.3  # neighbour-list skin, in units of r0: the list holds pairs within (2 + SKIN) r0
# Room in the neighbour list per particle to start with: a lattice at spacing r0 has 10 half-list neighbours
# within (2 + SKIN) r0; a denser state makes the first build ask for more and the list grows (by LIST_GROWTH).
LIST_ROOM = 14
LIST_GROWTH = 1.25
NO_BATH = Bath(False, 0.0, 1.0, 0, np.empty((0, 2)))


class EngineState(NamedTuple):
    """The engine's part of a snapshot (see module): copies, in particle order but `order` and `ref_pos`."""
    pos: np.ndarray
    vel: np.ndarray
    force: np.ndarray
    damping: np.ndarray               # (2, 2)
    order: np.ndarray | None = None   # (N,) slot -> particle (neighbour-list path only)
    ref_pos: np.ndarray | None = None  # (N, 2) slot k at the list's build
    list_status: tuple = ()           # LIST_FIELDS' values, and the list's capacity
    force_current: bool = False       # the force is the one the next call would start from (see `capture`)


# nogil: the panel steps a scene whose step outlasts a frame (1M particles) on a thread of its own, and its window
# draws meanwhile only if the step lets go of the GIL.
@njit(cache=True, nogil=True)
def advance(s, ws, p, bath, nsteps, stats, sums=False):
    """See the module docstring."""
    if p.integrator == Integrator.VERLET and p.path == ForcePath.NEIGHBOR_LIST:
        if nsteps > 0:
            advance_verlet_sorted(s, ws, p, bath, nsteps, stats, sums)
        else:
            copy_pair(s.pos, s.vel, ws.backup.pos, ws.backup.vel)
        return
    applications = 0
    for step in range(nsteps):
        clamps, kick = reference_step(s, ws, p)
        book_damping(s, p.spring.particle, stats)
        c = collider(s.old_pos, s.old_vel, s.force, p.friction, ws)
        if book_step(stats, clamps, collide_step(s.pos, s.vel, kick, c, ws.hits, p.far, p.vfar), step):
            return
        if bath_applies(bath, step):
            apply_bath(s.vel, bath, applications, stats)
            applications += 1
    copy_pair(s.pos, s.vel, ws.backup.pos, ws.backup.vel)


# Below this many particles the comparison runs on one thread: it is called between calls, where the second
# thread may be asleep or busy with the recorder's encoding (a parallel compare cost 70 us at 1k particles
# while recording, a serial one 3 us).
SAME_STATE_PARALLEL_FROM = 50_000


@njit(cache=True, inline="always")
def _differs(a, b, c, d, i):
    return (a[i, 0] != b[i, 0]) | (a[i, 1] != b[i, 1]) | (c[i, 0] != d[i, 0]) | (c[i, 1] != d[i, 1])


@njit(cache=True, parallel=True)
def _same_state_parallel(a, b, c, d):
    differ = 0
    for i in prange(a.shape[0]):
        differ += _differs(a, b, c, d, i)
    return differ == 0


@njit(cache=True)
def _same_state_serial(a, b, c, d):
    for i in range(a.shape[0]):
        if _differs(a, b, c, d, i):
            return False
    return True


def same_state(a, b, c, d) -> bool:
    """a == b and c == d elementwise, in one pass (NaN is never equal: a NaN state counts as changed)."""
    if a.shape[0] < SAME_STATE_PARALLEL_FROM:
        return _same_state_serial(a, b, c, d)
    return _same_state_parallel(a, b, c, d)


def step_threads(n_particles: int) -> int:
    """The threads a step call of n particles runs on: one below SERIAL_BELOW, else numba's whole pool."""
    return 1 if n_particles < SERIAL_BELOW else numba.config.NUMBA_NUM_THREADS


class threads_for:  # noqa: N801 (used as a function: `with threads_for(n):`)
    """Run the block with the thread count that suits n particles (`step_threads`), at most `cap` if given; the
    process keeps its own. A class, and no setting when the count is already right: as a generator context that
    always set it, it cost 11 us a step call."""
    __slots__ = ("_want", "_before")

    def __init__(self, n_particles: int, cap: int | None = None):
        self._want = step_threads(n_particles) if cap is None else max(1, min(step_threads(n_particles), cap))

    def __enter__(self):
        self._before = numba.get_num_threads()
        if self._before != self._want:
            numba.set_num_threads(self._want)
        return self

    def __exit__(self, *exc):
        if self._before != self._want:
            numba.set_num_threads(self._before)
        return False


def choose_path(requested: str, n: int) -> ForcePath:
    """The force path for a run: "auto" is brute force below BRUTE_BELOW particles, else the neighbour list."""
    if requested == "auto":
        return ForcePath.BRUTE if n < BRUTE_BELOW else ForcePath.NEIGHBOR_LIST
    return ForcePath[requested.upper()]


class _Reading:
    """Engine.reading's context (a class: a generator-based context manager costs several microseconds a frame,
    which at 1k particles is most of a percent of the stepping)."""
    __slots__ = ("engine",)

    def __init__(self, engine):
        self.engine = engine

    def __enter__(self):
        self.engine._reading += 1

    def __exit__(self, *exc):
        e = self.engine
        e._reading -= 1
        if not e._reading:
            e._unchanged_for = None
        return False


class Engine:
    def __init__(self, pos: np.ndarray, vel: np.ndarray, table: np.ndarray, path: ForcePath, rk4: bool):
        n = pos.shape[0]
        self.n = n
        self.path = path
        self.max_cells = 2 * n + 4096
        self.table = table
        self.state = new_state(pos, vel)
        listed = path == ForcePath.NEIGHBOR_LIST
        self.ws = new_workspace(n, table, self.max_cells, list_room=LIST_ROOM if listed else 0,
                                threads=numba.config.NUMBA_NUM_THREADS, rk4=rk4)
        self._diagnostics = None
        self._ended_with = None  # the StepParams the last complete call ended with (None: state unknown)
        self._sums = None  # (pair energy, pair virial) of the state the last call ended in, from its force pass
        self.changes = 0  # calls that began with a changed state or physics (a write, an edit, a pick, a drag)
        self._reading = 0  # open `reading()` blocks
        self._unchanged_for = None  # inside them: the StepParams state_changed last found the state unchanged for

    @property
    def diagnostics(self):
        """The diagnostics' own workspace (energy, cells for display). Made on first use."""
        if self._diagnostics is None:
            self._diagnostics = new_workspace(self.n, self.table, self.max_cells)
        return self._diagnostics

    @property
    def list_rebuilds(self) -> int:
        return int(self.ws.nlist.status[0]["rebuilds"])

    def refresh_forces(self, p: StepParams, threads: int | None = None) -> int:
        """The forces at the current state (their damping part becomes the next step's start), on at most
        `threads` threads."""
        with threads_for(self.n, threads):
            clamps, _ = compute_forces(self.state, self.ws, p, 0.0)  # (explicit: see sim.integrators)
        self.state.damping[0] = self.state.damping[1]
        self._ended_with = None
        self._unchanged_for = None
        return clamps

    def forces_aside(self, p: StepParams) -> np.ndarray:
        """The forces at the current state by the run's path, computed in copies of the state and the workspace:
        the force the run carries into its next step (taken before the last step's collisions moved particles),
        its neighbour list and its change detection stay as they were, so a check between two calls (run --verify)
        leaves the run as it would have been."""
        state, ws = copied(self.state), copied(self.ws)
        with threads_for(self.n):
            compute_forces(state, ws, p, 0.0)
        return state.force

    def state_changed(self, p: StepParams) -> bool:
        """Whether the state or the parameters changed since the last complete call: a write into pos or vel, a
        live edit, picking or dragging. Comparing is a cheap pass; recomputing a full force evaluation (and
        skipping it keeps step(10) equal to step(5) + step(5)). Inside `reading()` a state found unchanged is
        not compared again for the same `p`."""
        if self._reading and self._unchanged_for is p:
            return False
        s, b = self.state, self.ws.backup
        changed = not (self._ended_with == p and same_state(b.pos, s.pos, b.vel, s.vel))
        if self._reading and not changed:
            self._unchanged_for = p
        return changed

    def reading(self):
        """A block in which nothing writes the state (a frame's read-outs and logging): `state_changed` compares
        once in it, where the recorder's read-outs asked several times a frame (a pass over the state each)."""
        return _Reading(self)

    def run(self, p: StepParams, nsteps: int, bath: Bath | None = None, stats: np.ndarray | None = None,
            grow: bool = True, sums: bool = True, threads: int | None = None) -> np.ndarray:
        """One call of `advance` (with the heat bath `bath`, default none); returns its statistics record (`stats`
        if given: a call run in pieces adds each piece to one record, in the order one call would). The state
        before the call is the backup (`ws.backup`) until the call ends without a bad step. The neighbour list
        grows after the call if it overflowed (`grow`; a call in pieces grows once, at its end, so its pieces
        run on what one call would have: an overflowed list falls back to the cells until the call ends).
        `sums`: the last step's force pass also sums the pair energy and virial (what `listed_pair_sums` then
        returns without a pass of its own; about a tenth of one step's cost, paid once per call). `threads`: at
        most that many threads for this call (the same bits: the list's thread blocks are fixed at its making)."""
        bath = bath if bath is not None else NO_BATH
        self._sums = None
        self._unchanged_for = None  # a step inside a reading() block compares afresh, before and after
        with threads_for(self.n, threads):
            if self.state_changed(p):
                self.changes += 1
                self.refresh_forces(p, threads)
                copy_pair(self.state.pos, self.state.vel, self.ws.backup.pos, self.ws.backup.vel)
            self.ws.hits.obstacle[:] = -1
            stats = new_call_stats() if stats is None else stats
            stats[0]["sums_valid"] = 0  # a shared record (a call in pieces) must not keep an earlier piece's sums
            advance(self.state, self.ws, p, bath, nsteps, stats, sums)
        if grow:
            self.grow_list_if_needed()
        self._ended_with = None if blew_up(stats) else p
        self._unchanged_for = None  # found before the step: compare afresh
        if self._ended_with is not None and stats[0]["sums_valid"]:
            self._sums = (float(stats[0]["pair_energy"]), float(stats[0]["pair_virial"]))
        return stats

    def listed_pair_sums(self, p: StepParams):
        """(pair energy, pair virial) of the current state: those the last call's force pass summed (`run`'s
        `sums`), or one pass over the neighbour list when the slot-order arrays hold the state (the last call
        ended without a change since) and no particle has moved past half the skin; else None (the caller
        sorts into cells instead). No sort: what makes the energy terms cheap enough to record every frame."""
        if self._sums is not None:  # the call's own (the state it ended in): as long as nothing changed since
            return None if self.state_changed(p) else self._sums
        st = self.ws.nlist.status[0]
        if not (self.path == ForcePath.NEIGHBOR_LIST and st["valid"] and st["slots_current"]
                and not self.state_changed(p)):
            return None
        half = 0.5 * p.skin
        with threads_for(self.n):
            energy, virial, ok = half_list_sums(self.ws.slots.pos, self.ws.nlist, p.law, half * half)
        return (energy, virial) if ok else None

    def capture(self, p: StepParams) -> EngineState:
        """The engine's part of a snapshot; `p`: the physics of the next call. When the state or the physics
        changed since the last call (a new run, a live edit, picking, a write into pos or vel) the next call
        recomputes the force first, and so will the restored engine's (`force_current` False)."""
        s = self.state
        saved = EngineState(s.pos.copy(), s.vel.copy(), s.force.copy(), s.damping.copy(),
                            force_current=not self.state_changed(p))
        if self.path != ForcePath.NEIGHBOR_LIST:
            return saved
        nl = self.ws.nlist
        st = nl.status[0]
        status = tuple(int(st[f]) for f in LIST_FIELDS) + (int(nl.flat.shape[0]),)
        # A list that is neither valid nor held in slots is rebuilt from particle order by the next call, which
        # ignores the slot order (never built: all zeros): any permutation stands for it.
        order = self.ws.sort.order.copy() if (st["valid"] or st["slots_current"]) else np.arange(self.n)
        return saved._replace(order=order, ref_pos=nl.ref_pos.copy(), list_status=status)

    def restore(self, saved: EngineState, p: StepParams):
        """Back to `saved` (see module); `p`: the physics the captured engine's next call would have run."""
        s = self.state
        for mine, theirs in ((s.pos, saved.pos), (s.vel, saved.vel), (s.force, saved.force),
                             (s.damping, saved.damping)):
            if mine.shape != np.shape(theirs):
                raise ValueError(f"saved state has shape {np.shape(theirs)}, the engine {mine.shape}")
            mine[...] = theirs
        if self.path == ForcePath.NEIGHBOR_LIST and saved.order is not None:
            *flags, capacity = saved.list_status
            if capacity != self.ws.nlist.flat.shape[0]:
                self.ws = self.ws._replace(nlist=with_capacity(self.ws.nlist, capacity))
            self.ws.sort.order[...] = saved.order
            self.ws.nlist.ref_pos[...] = saved.ref_pos
            status = dict(zip(LIST_FIELDS, flags))
            with threads_for(self.n):
                # A list that was invalid is rebuilt by the next call from the slot order: nothing to rebuild now.
                exact = restore_list(self.ws, p) if status["valid"] else True
                st = self.ws.nlist.status[0]
                st["rebuilds"] = status["rebuilds"]
                st["need"] = status["need"]
                st["slots_current"] = bool(status["slots_current"]) and exact
                if st["slots_current"]:
                    slots = self.ws.slots
                    gather(s.pos, self.ws.sort.order, slots.pos)
                    gather(s.vel, self.ws.sort.order, slots.vel)
                    gather(s.force, self.ws.sort.order, slots.force)
        copy_pair(s.pos, s.vel, self.ws.backup.pos, self.ws.backup.vel)
        self._ended_with = p if saved.force_current else None
        self._sums = None
        self._unchanged_for = None

    def restore_backup(self):
        """Back to the state the current call started from (after a bad step), with the list invalidated: the
        replay must not reuse the order the bad call left."""
        self.state.pos[...] = self.ws.backup.pos
        self.state.vel[...] = self.ws.backup.vel
        self.ws.nlist.status[0]["valid"] = False
        self._ended_with = None
        self._unchanged_for = None

    def grow_list_if_needed(self):
        nl = self.ws.nlist
        need = int(nl.status[0]["need"])
        if self.path == ForcePath.NEIGHBOR_LIST and need > nl.flat.shape[0]:
            self.ws = self.ws._replace(nlist=with_capacity(nl, need * LIST_GROWTH))
