"""The simulation (seed sections A, F, G, I): a facade over the engine, the ledger, the guard and the drag.

Contract.
- `Simulation(params)` starts the scene of `params` (default: the seed's demo). `.pos` and `.vel` are writable
  (N, 2) float64 arrays (assigning copies into them); `.params` is the Params in force; `.time` (simulated
  seconds), `.frame` (completed calls to `step`; a call that blew up is not one) and `.steps` count what has been
  done.
- `.step(n)` advances n time steps (seed A's animate()), in one compiled call or, past about 0.1 s, several
  (sim.interrupt: a signal then stops it early, at a complete step), and returns a `StepStats`;
  `.step(n, threads=k)` runs on at most k threads (uncapped: `.step_threads`, or one while one is measured to
  be faster, on a busy machine: sim.thread_choice), the same bits.
  Positions or velocities written between calls (and live parameter changes) are honoured: the forces are then
  recomputed first.
- `.apply_live(params)` takes the live fields (time step, gravity, show partition, friction, spring) at once;
  a restart-only field that differs from the one in force raises ValueError naming it (`restart` takes those).
- `.forces()` is the net force (pair + gravity + spring) by the run's force path, computed aside (asking leaves
  the run as it would have been), `.forces_reference()` the same by brute force over all pairs (seed A's
  animate2()).
- `.energy()` returns `EnergyTerms`: kinetic, potential (pair, with the force limit's potential: see
  sim.forces), gravity, spring, total, and the ledger (sim.ledger). `total + ledger` is what the physics
  conserves; for velocity Verlet it stays constant up to the integration error.
- `.frame_events()` are the last call's collisions (`CollisionEvents`; `.hits` the same by particle, uncopied),
  `.grid` and `.cell_of()` the seed's partition (cells of 2 r0) for display.
- `.capture()` / `.restore(state)` / `Simulation.from_state(state)` take the whole state of the run
  (sim.snapshot.RunState) and put it back so the run continues bit for bit; `.save(path)` / `Simulation.load(path)`
  do the same through a small versioned file. `.reverse()` negates every velocity (time runs backwards).
- Blow-up guard (sim.guard): if a step leaves a particle non-finite, flung out or moving faster than a box width
  per step, `step` raises `BlowUp` naming the particle and the step; the state is rolled back to the last step
  where every particle was finite.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import math
import numbers
import pathlib
import time
from typing import NamedTuple

import numpy as np

from . import forces as F
from .codes import ForcePath, Integrator, Precision, code, names
from .collision import CollisionEvents
from .drag import Drag
from .engine import SKIN, Engine, choose_path, step_threads
from .guard import FAR, BlowUp, reason, roll_back
from .interrupt import DeferredSignals, StepClock, ctrl_c_raises
from . import instruments as I
from .ledger import EnergyTerms, Ledger, StepStats, blew_up, new_call_stats, state_sums
from .neighbors import gather_cells
from .params import LIVE_FIELDS, RESTART_FIELDS, Params
from .partition import Grid, obstacle_grid, sort_into_cells
from .scene import initial_block, scene_obstacles
from .shapes import Plane2D, Rect, pack_shapes
from . import snapshot
from .snapshot import RunState, SnapshotError
from .thread_choice import ThreadChoice
from .thermostat import Thermostat
from .workspace import StepParams

FORCE_PATHS = ("auto",) + names(ForcePath)
WALL_WINDOW = 0.05  # s of simulated time the wall pressure averages over (a few hundred wall hits in a gas)


class Pressure(NamedTuple):
    """The two pressure measurements (sim.instruments), in energy per unit area."""
    virial: float      # (N_f T + sum r . F) / (2 A)
    kinetic: float     # its kinetic part N_f T / (2 A)
    wall: float        # momentum to the walls per unit time and length over `window` (nan before any)
    window: float      # the simulated time the wall figure averages over


# Simulation.frame_scalars' numbers, in order: the energy terms of sim.ledger.EnergyTerms' first seven fields,
# the temperature and the virial and wall pressures of Pressure.
FRAME_SCALARS = ("kinetic", "potential", "gravity", "spring", "ledger", "total", "total_plus_ledger", "temperature",
                 "pressure_virial", "pressure_wall")


class Measurements(NamedTuple):
    """The instruments' reading of one frame."""
    temperature: float
    temperature_over_lambda: float
    pressure: Pressure
    psi6: float
    energy: EnergyTerms   # the energy terms of the same state (sim.energy()), from the same pass

__all__ = ["Simulation", "BlowUp", "FORCE_PATHS"]


class Simulation:
    def __init__(self, params: Params | None = None, positions=None, velocities=None, force_path: str = "auto"):
        """`positions` (and `velocities`), (N, 2), replace the initial block: any N, for tests and scenes.
        `force_path`: "brute" (all pairs), "cells" (the seed's cell list, sorted every evaluation),
        "neighbor_list" (Verlet list with skin and Newton's third law), or "auto" (brute below
        sim.engine.BRUTE_BELOW particles, else the neighbour list). Every path gives the same forces to
        rounding."""
        if force_path not in FORCE_PATHS:
            raise ValueError(f"force_path = {force_path!r}: must be one of {', '.join(FORCE_PATHS)}")
        self.requested_force_path = force_path
        self._initial = None
        if positions is not None:
            pos = _as_state(positions, np.shape(positions), "positions")
            if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
                raise ValueError(f"positions must have shape (N, 2) with N >= 1, got {pos.shape}")
            vel = np.zeros_like(pos) if velocities is None else _as_state(velocities, pos.shape, "velocities")
            self._initial = (pos.copy(), vel.copy())
        self.restart(params if params is not None else Params())

    # ----------------------------------------------------------------------------------------------- set-up
    def restart(self, params: Params | None = None):
        """Start again from the initial block (or the given initial positions) with `params` (or those in
        force)."""
        if params is not None and not isinstance(params, Params):
            raise TypeError("restart() takes a Params")
        self.params = params if params is not None else self.params
        if self._initial is None:
            pos = initial_block(self.params)
            vel = np.zeros_like(pos)
        else:
            pos, vel = (a.copy() for a in self._initial)
        self._start(pos, vel)

    def _start(self, pos, vel):
        """A fresh engine, drag, bath and ledger at (pos, vel) with the params in force: time, frame, steps 0."""
        named = scene_obstacles(self.params)
        self.obstacle_names = [name for name, _ in named]
        self.obstacles = [shape for _, shape in named]
        self._collision_grid = None  # (the grid record's bytes, its Grid), see collision_grid
        for cached in ("area", "wall_length"):  # of the obstacles: a restart may bring others
            self.__dict__.pop(cached, None)
        path = choose_path(self.requested_force_path, pos.shape[0])
        self.force_path = path.name.lower()
        self._engine = Engine(pos, vel, pack_shapes(self.obstacles), path,
                              rk4=self.params.integrator == "rk4")
        self._law = F.pair_law(self.params.lambda_, self.params.spacing, self.params.force_limit)
        self._drag = Drag()
        self._thermostat = Thermostat(self.params.seed)
        self._impulses = collections.deque()  # (simulated seconds, wall impulse) of each call, for WALL_WINDOW
        self._window = (0.0, 0.0)             # their sums
        self.ledger = Ledger()
        self.last_step_stats = StepStats()
        self._clock = StepClock()  # wall time per step, to cut long calls into interruptible pieces
        self._thread_choice = ThreadChoice(1)  # the pool or one thread, by their measured speed (made per pool)
        self._sums_wanted = False  # the pair sums were asked for since the last call: the next one takes them
        self._step_params = None   # (params, engine, (picked, target), StepParams) last made
        self.time = 0.0
        self.frame = 0
        self.steps = 0
        self.edits = getattr(self, "edits", 0) + 1  # see `edits`

    # ----------------------------------------------------------------------------------------------- snapshots
    def capture(self) -> RunState:
        """The whole state of the run (sim.snapshot): restoring it and stepping gives the same bits as stepping
        on from here."""
        return RunState(self._engine.capture(self.step_params()), self.params.to_dict(), self.requested_force_path,
                        self.time, self.frame, self.steps, self._drag.picked, tuple(self._drag.target),
                        vars(self.ledger).copy(), self._thermostat.rng.bit_generator.state,
                        np.array(self._impulses, np.float64).reshape(-1, 2), self.last_step_stats._asdict(),
                        self._window, self._initial)

    def restore(self, state: RunState):
        """Continue from `state` (a `capture()` of this or another run, or a snapshot file's). Nothing changes
        unless all of it fits: bad params raise ValueError naming the field, other parts that do not fit
        SnapshotError."""
        fresh = Simulation.__new__(Simulation)
        try:
            fresh._restore(state)
        except SnapshotError:
            raise
        except (TypeError, KeyError, ValueError) as exc:
            if isinstance(exc, ValueError) and str(exc).split(" ")[0] in Params.__dataclass_fields__:
                raise  # a Params field's own message: "name = value: must be ..."
            raise SnapshotError(f"snapshot: {exc}") from None
        edits = getattr(self, "edits", 0)
        self.__dict__.update(fresh.__dict__)
        self.edits = edits + 1

    def _restore(self, state: RunState):
        params = Params(**state.params)
        if state.force_path not in FORCE_PATHS:
            raise SnapshotError(f"snapshot: force_path = {state.force_path!r}: must be one of "
                                f"{', '.join(FORCE_PATHS)}")
        self.requested_force_path = state.force_path
        self.params = params
        self._initial = None if state.initial is None else tuple(a.copy() for a in state.initial)
        e = state.engine
        self._start(e.pos.copy(), e.vel.copy())
        if (e.order is not None) != (self._engine.path == ForcePath.NEIGHBOR_LIST):
            raise SnapshotError(f"snapshot: its force path does not match {self.force_path} for {self.n} particles")
        if state.picked is not None and not 0 <= state.picked < self.n:
            raise SnapshotError(f"snapshot: picked = {state.picked}: must be a particle index in [0, {self.n})")
        self._drag.picked = state.picked
        self._drag.target = tuple(state.target)
        for name, value in state.ledger.items():
            if not hasattr(self.ledger, name):
                raise SnapshotError(f"snapshot: unknown ledger field {name!r}")
            setattr(self.ledger, name, type(getattr(self.ledger, name))(value))
        self._thermostat.rng.bit_generator.state = state.rng
        self._impulses = collections.deque((float(d), float(i)) for d, i in state.impulses)
        self._window = tuple(state.window)
        self.last_step_stats = StepStats(**state.last_step)
        self.time, self.frame, self.steps = state.time, state.frame, state.steps
        self._engine.restore(e, self.step_params())

    @classmethod
    def from_state(cls, state: RunState) -> "Simulation":
        sim = cls.__new__(cls)
        sim.restore(state)
        return sim

    def save(self, path) -> "pathlib.Path":
        """Write the run's state to `path` (sim.snapshot: a versioned .npz; complete or not there at all)."""
        return snapshot.write(path, self.capture())

    @classmethod
    def load(cls, path) -> "Simulation":
        """The run saved in `path`, ready to continue; SnapshotError (or ValueError for a bad parameter) names the
        file and what is wrong with it."""
        state = snapshot.read(path)
        try:
            return cls.from_state(state)
        except ValueError as exc:
            raise type(exc)(f"{path}: {str(exc).removeprefix('snapshot: ')}") from None

    def reverse(self):
        """Run time backwards from here: every velocity negated. Velocity Verlet is time-symmetric, so without
        dissipation (friction 1 or no contacts, no heat bath, no spring damping) the run then retraces its
        steps back to where it came from, up to round-off that chaos amplifies; Euler's steps are not symmetric
        (each takes the slope at its start), so reversed it wanders off. The drag target has no motion of its
        own (it is where the user holds it), so there is nothing of it to negate."""
        self.vel = -self.vel

    def reading(self):
        """A context in which the caller only reads (a frame's read-outs and recording): whether the state changed
        since the last step is compared once in it (sim.engine.Engine.reading). A write inside it goes unseen."""
        return self._engine.reading()

    @property
    def changed_since_step(self) -> bool:
        """Whether the state or the physics changed since the last step call (the next one recomputes the force)."""
        return self._engine.state_changed(self.step_params())

    def step_params(self) -> StepParams:
        """The physics of the next call, from the params in force and the drag (made again only when the params,
        the engine or the spring changed: it is asked for several times a frame)."""
        p = self.params
        drag = self._drag
        made = self._step_params
        # The spring is a function of the params, the picked particle and the target: compared, not made again
        if made is not None and made[0] is p and made[1] is self._engine and made[2] == (drag.picked, drag.target):
            return made[3]
        sp = self._make_step_params(p, drag.spring(p))
        self._step_params = (p, self._engine, (drag.picked, drag.target), sp)
        return sp

    def _make_step_params(self, p, spring) -> StepParams:
        return StepParams(
            dt=p.dt, gravity=p.gravity if p.gravity_on else 0.0, friction=p.friction, cutoff=p.cutoff,
            skin=SKIN * p.spacing, far=FAR, vfar=1.0 / p.dt,  # vfar: one box width per step
            max_cells=self._engine.max_cells, integrator=int(code(Integrator, p.integrator)),
            path=int(self._engine.path), precision=int(code(Precision, p.precision)), law=self._law, spring=spring)

    def apply_live(self, params: Params):
        """Take the live fields of `params` at once (see module); energy that switching gravity or the spring
        adds is booked."""
        for f in RESTART_FIELDS:
            if getattr(params, f) != getattr(self.params, f):
                raise ValueError(f"{f} = {getattr(params, f)!r}: applies on restart only (in force: "
                                 f"{getattr(self.params, f)!r}); pass it to restart()")
        changes = {f: getattr(params, f) for f in LIVE_FIELDS if getattr(params, f) != getattr(self.params, f)}
        if changes:
            self._book_external(lambda: setattr(self, "params", self.params.replace(**changes)))

    def _book_external(self, change):
        self.edits += 1
        before = self._external_energy()
        change()
        self.ledger.book_external(before, self._external_energy())

    def _external_energy(self):
        return self._gravity() * float(self.pos[:, 1].sum()) + self._drag.energy(self.pos, self.params)

    def _gravity(self):
        return self.params.gravity if self.params.gravity_on else 0.0

    # ----------------------------------------------------------------------------------------------- state
    @property
    def pos(self) -> np.ndarray:
        return self._engine.state.pos

    @pos.setter
    def pos(self, value):
        self.pos[...] = _as_state(value, self.pos.shape, "pos")
        self.edits += 1

    @property
    def vel(self) -> np.ndarray:
        return self._engine.state.vel

    @vel.setter
    def vel(self, value):
        self.vel[...] = _as_state(value, self.vel.shape, "vel")
        self.edits += 1

    @property
    def force(self) -> np.ndarray:
        """The net force on each particle at the current state, as the last step left it (read, don't write)."""
        return self._engine.state.force

    @property
    def n(self) -> int:
        return self._engine.n

    @property
    def step_threads(self) -> int:
        """The threads a step call runs on unless capped (sim.engine.step_threads: one for small scenes)."""
        return step_threads(self.n)

    @property
    def clamp_hits(self) -> int:
        return self.ledger.clamp_hits

    @property
    def collisions(self) -> int:
        return self.ledger.collisions

    @property
    def max_penetration(self) -> float:
        return self.ledger.max_penetration

    # `edits` counts the changes made through the API other than stepping (restart, restore, a live edit, pick,
    # drag, release, reverse, assigning pos or vel); `changes` the step calls that found the state changed (which
    # also catches writes into the arrays in place). A recording keys its full state on both (lab.resume).

    @property
    def changes(self) -> int:
        """How many step calls began with a state or physics changed since the call before (a write into pos or
        vel, a live edit, a pick, a drag, a reverse): a run without them continues as its last call left it."""
        return self._engine.changes

    @property
    def list_rebuilds(self) -> int:
        """How often the neighbour list was rebuilt (0 on the other force paths)."""
        return self._engine.list_rebuilds

    # ----------------------------------------------------------------------------------------------- partition
    def _partition(self) -> Grid:
        ws = self._engine.diagnostics
        return sort_into_cells(self.pos, ws.sort, ws.obstacles, self.params.cutoff, self._engine.max_cells)

    @property
    def collision_grid(self) -> Grid:
        """The partition (cells of 2 r0) the run's collision pass uses, as its last list build or force evaluation
        chose it (it changes only then: what the recorder logs when it changes)."""
        raw = self._engine.ws.obstacles.grid.tobytes()  # a record's fields cost a microsecond each: read when new
        if self._collision_grid is None or self._collision_grid[0] != raw:
            self._collision_grid = (raw, obstacle_grid(self._engine.ws.obstacles))
        return self._collision_grid[1]

    @property
    def grid(self) -> Grid:
        """The seed's partition (cells of 2 r0) last built by `cell_of`."""
        return obstacle_grid(self._engine.diagnostics.obstacles)

    def cell_of(self) -> np.ndarray:
        """Each particle's partition cell (index into `grid`), for the current positions."""
        self._partition()
        return self._engine.diagnostics.sort.cell_of.copy()

    def cell_obstacles(self) -> np.ndarray:
        """Bits of the obstacles overlapping each cell of `grid` (after `cell_of`)."""
        g = self.grid
        return self._engine.diagnostics.obstacles.masks[: g.ncx * g.ncy].copy()

    # ----------------------------------------------------------------------------------------------- forces
    def forces(self) -> np.ndarray:
        """The net force on each particle at the current state, by the run's force path, computed aside: the run
        goes on as if it had not been asked (`force` is what the next step starts from, taken before the last
        step's collisions moved particles)."""
        if not self.finite():  # the passes would skip a NaN particle and give its neighbours finite forces
            return np.full_like(self.pos, np.nan)
        return self._engine.forces_aside(self.step_params())

    def forces_reference(self) -> np.ndarray:
        """The same by brute force over all pairs (seed A's animate2())."""
        out = np.zeros_like(self.pos)
        F.brute_pair_forces(self.pos, self._law, out)
        out[:, 1] -= self._gravity()
        spring = self._drag.spring(self.params)
        if spring.particle >= 0:
            ex, ey, dx, dy = F.spring_force(self.pos, self.vel, spring)
            out[spring.particle] += (ex + dx, ey + dy)
        return out

    # ----------------------------------------------------------------------------------------------- stepping
    def step(self, n: int = 1, count_frame: bool = True, threads: int | None = None) -> StepStats:
        """Advance n steps; returns this call's statistics. Raises BlowUp (see module).
        `count_frame=False` leaves the frame counter alone (a frame split into parts, e.g. for verification).
        `threads`: this call runs on at most that many threads (`step_threads` is what it runs on uncapped), with
        the same bits: a caller that knows of other work for the cores (a recording's writer) leaves them one.
        A call longer than about CHUNK_SECONDS runs as several compiled calls (sim.interrupt), so Ctrl-C or SIGTERM
        stops it within about that, at a complete step (the steps done are in `steps` and the returned stats).
        The pieces share one statistics record and are accounted once, so every number (the trajectory, time,
        ledger) is the same bit for bit as one call's; `frame_events()` then holds the last piece's contacts."""
        n = steps_count(n)
        stats = new_call_stats()
        done = 0
        piece = self._clock.piece()
        # Deferred for a call in pieces, and for any call while Ctrl-C would raise KeyboardInterrupt (Python's
        # default handler): raised right after the compiled call, it would land before the steps are accounted.
        defer = n > piece or ctrl_c_raises()
        with DeferredSignals() if defer else contextlib.nullcontext() as signals:
            while True:
                k = min(n - done, piece)
                self._run_piece(k, done, stats, threads)
                done += k
                if done >= n or (signals is not None and signals.pending):
                    break
                piece = self._clock.piece()
            # Inside the block: a deferred signal is raised on its exit, after the steps done are accounted.
            self._engine.grow_list_if_needed()  # once per call, as one compiled call would (see Engine.run)
            self._account(StepStats.from_record(stats), done)
            self.frame += 1 if count_frame else 0
            self._sums_wanted = False
        return self.last_step_stats

    def _run_piece(self, k: int, done: int, stats, threads=None):
        """k more steps of a call that has done `done`, accumulated into the call's `stats` record; a blow-up is
        rolled back to the last good step, accounted, and raised."""
        p = self.step_params()
        bath, drawn_from = self._thermostat.bath(self.params, self.n, self.steps + done, k)
        before = StepStats.from_record(stats)  # the pieces before this one (a record's copy costs twice as much)
        choice = None
        if threads is None:  # uncapped: the pool, or one thread while that is faster (sim.thread_choice)
            choice = self._thread_choice
            if choice.pool != self.step_threads:
                choice = self._thread_choice = ThreadChoice(self.step_threads)
            threads = choice.threads()
        t0 = time.perf_counter()
        self._engine.run(p, k, bath, stats, grow=False, sums=self._sums_wanted, threads=threads)
        elapsed = time.perf_counter() - t0
        self._clock.observe(k, elapsed)
        if choice is not None:
            choice.observe(threads, k, elapsed)
        if blew_up(stats):
            particle = int(stats[0]["bad_particle"])
            why = reason(self.pos, self.vel, particle, self.params.dt)
            good, good_steps = roll_back(self._engine, p, stats, lambda m: self._thermostat.rewind(
                drawn_from, self.params, self.n, self.steps + done, m))
            self._account(before.merged(StepStats.from_record(good)), done + good_steps)
            raise BlowUp(particle, self.steps + 1, why, self.time + self.params.dt)

    def _account(self, call: StepStats, n: int):
        self.time += n * self.params.dt
        self.steps += n
        self.last_step_stats = call
        self.ledger.book(call)
        if n > 0:
            entry = (n * self.params.dt, call.wall_impulse)
            self._impulses.append(entry)
            duration, impulse = self._window[0] + entry[0], self._window[1] + entry[1]
            while len(self._impulses) > 1 and duration - self._impulses[0][0] >= WALL_WINDOW:
                old = self._impulses.popleft()
                duration, impulse = duration - old[0], impulse - old[1]
            self._window = (duration, impulse)

    @property
    def hits(self):
        """The last `step` call's collisions by particle, as the kernels keep them (sim.collision.Hits: obstacle
        -1 for a particle without one), not copied: read them before the next call. `frame_events` is the same
        as rows."""
        return self._engine.ws.hits

    def frame_events(self) -> CollisionEvents:
        """The collisions of the last `step` call: for each particle that collided, its last contact."""
        hits = self.hits
        idx = np.flatnonzero(hits.obstacle >= 0)
        return CollisionEvents(idx, hits.obstacle[idx].copy(), hits.contact[idx].copy(), hits.normal[idx].copy())

    def coincident(self) -> list[np.ndarray]:
        """The groups of particles that sit on exactly the same point (each an array of their indices, smallest
        first), in the order of their points. A collision can project several particles onto one box corner:
        the pair force between them has no direction (the next force evaluation there is a blow-up), and the
        virial and their forces are NaN. A sort: for a report, not for every frame."""
        rows = (self.pos + 0.0).view(np.dtype((np.void, 16))).ravel()  # (+ 0.0: -0.0 and 0.0 are one point)
        _, inverse, counts = np.unique(rows, return_inverse=True, return_counts=True)
        shared = np.flatnonzero(counts > 1)
        return [np.flatnonzero(inverse == point) for point in shared]

    def escaped(self) -> int:
        """Particles outside the unit box (a non-finite position is nowhere in it)."""
        p = self.pos
        inside = (p[:, 0] >= 0) & (p[:, 0] <= 1) & (p[:, 1] >= 0) & (p[:, 1] <= 1)
        return int(np.count_nonzero(~inside))

    # ----------------------------------------------------------------------------------------------- pick & drag
    @property
    def picked(self) -> int | None:
        return self._drag.picked

    @property
    def target(self) -> tuple[float, float]:
        return self._drag.target

    def pick(self, x: float, y: float, radius: float = math.inf) -> int | None:
        """Attach the drag spring to the particle nearest (x, y), if one is within `radius` (> 0, inf: any);
        return its index."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"pick point ({x}, {y}) must be finite")
        if not radius > 0:
            raise ValueError(f"radius = {radius}: must be > 0 (inf: the nearest particle anywhere)")
        i = self._drag.nearest(self.pos, x, y, radius)
        if i is None:
            return None

        def attach():
            self._drag.picked = i
            self._drag.target = (float(x), float(y))
        self._book_external(attach)
        return i

    def drag_to(self, x: float, y: float):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"drag target ({x}, {y}) must be finite")
        self._book_external(lambda: setattr(self._drag, "target", (float(x), float(y))))

    def release(self):
        self._book_external(lambda: setattr(self._drag, "picked", None))

    # ----------------------------------------------------------------------------------------------- diagnostics
    def _cell_order(self):
        """The current positions sorted into the seed's partition, in the diagnostics' own workspace: (grid,
        slot-order positions, their cells, cell starts), for the diagnostics' cell-list passes."""
        grid = self._partition()
        ws = self._engine.diagnostics
        gather_cells(self.pos, ws.sort, ws.slots.pos, ws.slots.cell)
        return grid, ws.slots.pos, ws.slots.cell, ws.sort.cell_start

    def pair_sums(self) -> tuple[float, float]:
        """(pair energy, pair virial sum r . F) of the current state: the last step call's own sums where it took
        them (asked for since the call before: a recorder or a panel reading every frame gets them from the
        call's last force pass, a run that never asks pays nothing), else over the neighbour list where it
        holds the state as the last step left it (one pass, no sort), else by the cell list (the same sums to
        rounding)."""
        self._sums_wanted = True
        listed = self._engine.listed_pair_sums(self.step_params())
        if listed is not None:
            return listed
        grid, spos, scell, cell_start = self._cell_order()
        return F.grid_pair_sums(spos, scell, cell_start, grid, self._law)

    def pair_sums_reference(self) -> tuple[float, float]:
        """The same by all pairs."""
        return F.brute_pair_sums(self.pos, self._law)

    def pair_energy(self) -> float:
        return self.pair_sums()[0]

    def pair_energy_reference(self) -> float:
        return self.pair_sums_reference()[0]

    def finite(self) -> bool:
        """Whether every position and velocity is a finite number (an array written in place can hold NaN)."""
        return bool(np.isfinite(self.pos).all() and np.isfinite(self.vel).all())

    def energy(self, pair_energy: float | None = None) -> EnergyTerms:
        """The energy terms (pair_energy: the pair term if the caller already has it for this state). A state
        that is not finite has a NaN pair term (the cell passes would skip such a particle and report a number)."""
        return self._energy_terms(state_sums(self.pos, self.vel), pair_energy)

    def _energy_terms(self, sums, pair_energy):
        v2, height, finite, _ = sums
        if not finite:
            pair = math.nan
        else:
            pair = self.pair_energy() if pair_energy is None else pair_energy
        return self.ledger.terms(0.5 * v2, pair, self._gravity() * height, self._drag.energy(self.pos, self.params))

    def momentum(self) -> np.ndarray:
        return self.vel.sum(axis=0)

    # ----------------------------------------------------------------------------------------------- instruments
    @functools.cached_property  # of the obstacles, which change only with a restart (_start); read every frame
    def area(self) -> float:
        """The area the particles move in: the unit box less the obstacles inside it."""
        return 1.0 - sum((r.xmax - r.xmin) * (r.ymax - r.ymin) for r in self.obstacles if isinstance(r, Rect))

    @functools.cached_property
    def wall_length(self) -> float:
        """The length of obstacle face the particles can reach: each box side in use, each rectangle's perimeter,
        less a rectangle's bottom face and the floor under it where it stands on the floor."""
        length = 0.0
        for shape in self.obstacles:
            if isinstance(shape, Plane2D):
                length += 1.0
            else:
                w, h = shape.xmax - shape.xmin, shape.ymax - shape.ymin
                length += 2.0 * (w + h) - (2.0 * w if shape.ymin <= 0.0 else 0.0)
        return length

    def temperature(self) -> float:
        """The kinetic temperature (sim.instruments), energy units."""
        return I.kinetic_temperature(self.vel)

    def wall_pressure(self) -> tuple[float, float]:
        """(momentum the walls received per unit time and unit length, the simulated time it averages over):
        over the last step calls that cover WALL_WINDOW s (fewer if less has run; one call may cover more).
        nan before any step, and without the boundary (an open box has no walls to measure with)."""
        duration, impulse = self._window
        if duration <= 0.0 or not self.params.boundary_on:
            return math.nan, duration
        return impulse / (duration * self.wall_length), duration

    def _pressure(self, t: float, pair_virial: float) -> Pressure:
        wall, window = self.wall_pressure()
        return Pressure(I.virial_pressure(t, self.n, pair_virial, self.area),
                        I.virial_pressure(t, self.n, 0.0, self.area), wall, window)

    def pressure(self) -> Pressure:
        return self._pressure(self.temperature(), self.pair_sums()[1])

    def radial_distribution(self, r_max: float, bins: int, pos: np.ndarray | None = None):
        """g(r) of the positions (`pos`: a subset of them; None: all) against an ideal gas in the free region:
        the unit box less the obstacles, edges allowed for, where the boundary is on (sim.instruments). Without
        it the region is open at the sides and the top: the unbounded plane at the density of the free area (as
        no wall pressure is measured there)."""
        region = None
        if self.params.boundary_on:
            region = ((0.0, 0.0, 1.0, 1.0),
                      tuple((r.xmin, r.ymin, r.xmax, r.ymax) for r in self.obstacles if isinstance(r, Rect)))
        return I.radial_distribution(self.pos if pos is None else pos, r_max, bins, area=self.area, region=region)

    def psi6(self) -> float:
        """The mean local hexatic order (sim.instruments)."""
        grid, spos, scell, cell_start = self._cell_order()
        return I.psi6_cells(spos, scell, cell_start, grid, I.PSI6_SHELL * self.params.spacing)

    def measure(self, psi6: bool = True) -> Measurements:
        """Every instrument's reading of the current state, and its energy terms. The pair sums come from
        `pair_sums` (the last step call's own where it took them); psi6 needs a sort into cells (psi6=False: left
        out, nan)."""
        e, t, pair_virial = self._readout()
        order = self.psi6() if psi6 else math.nan
        lam = self.params.lambda_
        return Measurements(t, t / lam if lam > 0 else math.inf, self._pressure(t, pair_virial), order, e)

    def frame_scalars(self, sums: tuple | None = None) -> tuple:
        """What a recorder logs of `measure(psi6=False)` every frame, as one flat tuple (FRAME_SCALARS), by the
        same read-out, without the records (at 1k particles measure's records and their unpacking cost most of
        what a frame's numbers cost the recorder). `sums`: sim.ledger.state_sums of the current state where the
        caller has them (the recorder's packing pass takes them in the same call)."""
        e, t, pair_virial = self._readout(sums)
        return (e.kinetic, e.potential, e.gravity, e.spring, e.ledger, e.total, e.total_plus_ledger, t,
                I.virial_pressure(t, self.n, pair_virial, self.area), self.wall_pressure()[0])

    def _readout(self, sums=None):
        """(energy terms, temperature, pair virial) of the current state: the pair sums of `pair_sums`, the
        state's of `sums` (state_sums; None: one pass here, for the energy terms and the temperature both)."""
        pair_energy, pair_virial = self.pair_sums()
        if sums is None:
            sums = state_sums(self.pos, self.vel)
        t = I.temperature_of_sum(sums[3], self.n)  # as kinetic_temperature, from the same sum
        return self._energy_terms(sums, pair_energy), t, pair_virial


MAX_STEPS = 10**15  # steps in one call: far beyond any run (10^15 steps of 1e-4 s is 3,000 years of wall time)


def steps_count(n) -> int:
    """`n` as a number of steps: a whole number in [0, MAX_STEPS] (2.7 is refused, not truncated)."""
    if type(n) is int and 0 <= n <= MAX_STEPS:  # the usual call, without the ABC checks (7 us)
        return n
    if isinstance(n, bool) or not isinstance(n, numbers.Real) or (
            not isinstance(n, numbers.Integral) and not (math.isfinite(n) and int(n) == n)):
        raise ValueError(f"n = {n!r}: must be a whole number of steps in [0, {MAX_STEPS:.0e}]")
    if not 0 <= int(n) <= MAX_STEPS:
        raise ValueError(f"n = {int(n)}: must be a whole number of steps in [0, {MAX_STEPS:.0e}]")
    return int(n)


def _as_state(value, shape, name):
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a
