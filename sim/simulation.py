"""The simulation (seed sections A, F, G, I): state, stepping, pick and drag, the energy ledger, diagnostics.

Contract.
- `Simulation(params)` starts the scene of `params` (default: the seed's demo). `.pos` and `.vel` are writable
  (N, 2) float64 arrays (assigning copies into them); `.params` is the Params in force; `.time` (simulated
  seconds), `.frame` (calls to `step`) and `.steps` count what has been done.
- `.step(n)` advances n time steps in one compiled call (seed A's animate()). Positions or velocities written
  between calls (and live parameter changes) are honoured: the forces are then recomputed first.
- `.forces()` is the net force (pair + gravity + spring) by the grid path, `.forces_reference()` the same by brute
  force over all pairs (seed A's animate2()).
- `.energy()` returns kinetic, potential (pair, with the force limit's potential: see sim.forces), gravity,
  spring, total, and the ledger: the energy removed by collisions, the spring's damping and external changes (moving the spring's target, picking,
  releasing, switching gravity or changing the spring live). `total + ledger` is what the physics conserves; for
  velocity Verlet it stays constant up to the integration error.
- Blow-up guard: if a step leaves a particle non-finite, flung farther than `FAR` from the origin or moving
  faster than a box width per step, `step`
  raises `BlowUp` naming the particle, the step (counted from the start of the run) and what happened; the state
  is rolled back to the last step where every particle was finite, so nothing non-finite is ever passed on.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from . import forces as F
from .integrators import (FP_C, FP_DT, FP_FAR, FP_VFAR, FP_FLIMIT, FP_FRICTION, FP_G, FP_HMIN, FP_K, FP_LAM, FP_R0,
                          FP_REST, FP_SKIN, FP_TX, FP_TY, INTEGRATOR_CODES, IP_ALLBITS, IP_INTEGRATOR, IP_MAXCELLS,
                          IP_PATH, IP_PICKED, N_FP, N_IP, N_NL, NL_NEED, NL_REBUILDS, NL_VALID, PATH_CODES, N_STATS,
                          S_CLAMPS, S_COLLISIONS, S_LOSS_COLLISION, S_LOSS_DAMPING, S_MAX_PEN, S_STATUS,
                          S_BAD_PARTICLE, S_BAD_STEP, _gather, advance, compute_forces, same_state, update_partition)
from .collision import CollisionEvents
from .forces import clamped_law
from .ledger import EnergyTerms, Ledger, StepStats
from .params import LIVE_FIELDS, RESTART_FIELDS, Params
from .partition import Grid
from .scene import initial_block, scene_obstacles
from .shapes import pack_shapes

FAR = 100.0  # a particle this far from the box (100 box widths) has been flung out by an instability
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
# The list's indices are unsigned: numba then knows they are never negative and drops the wrap-around test
# from every neighbour access (measured: 18% off the force kernel at 1M particles).
LIST_INDEX = np.uint32
FORCE_PATHS = ("auto", "brute", "cells", "neighbor_list")


class BlowUp(RuntimeError):
    """A step produced a non-finite or flung-out particle. The simulation holds the last good state."""

    def __init__(self, particle: int, step: int, reason: str, time: float):
        self.particle = particle
        self.step = step
        self.reason = reason
        self.time = time
        super().__init__(f"blow-up at step {step} (t = {time:.6g} s): particle {particle} {reason}; "
                         f"try a smaller time step, a lower lambda or a lower force limit")


class Simulation:
    def __init__(self, params: Params | None = None, positions=None, velocities=None, force_path: str = "auto"):
        """`positions` (and `velocities`), (N, 2), replace the initial block: any N, for tests and scenes.
        `force_path`: "brute" (all pairs), "cells" (the seed's cell list, sorted every evaluation),
        "neighbor_list" (Verlet list with skin and Newton's third law), or "auto" (brute below BRUTE_BELOW
        particles, else the neighbour list). Every path gives the same forces to rounding."""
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
        params = params if params is not None else self.params
        self.params = params
        if self._initial is None:
            self._pos = initial_block(params)
            self._vel = np.zeros_like(self._pos)
        else:
            self._pos = self._initial[0].copy()
            self._vel = self._initial[1].copy()
        n = self._pos.shape[0]
        self.force_ = np.zeros((n, 2))
        self._old_pos = np.zeros((n, 2))
        self._old_vel = np.zeros((n, 2))
        self._damp = np.zeros(4)
        self._backup = (np.zeros((n, 2)), np.zeros((n, 2)))
        self.max_cells = 2 * n + 4096
        named = scene_obstacles(params)
        self.obstacle_names = [name for name, _ in named]
        self.obstacles = [shape for _, shape in named]
        self.obstacle_table = pack_shapes(self.obstacles)
        if self.requested_force_path == "auto":
            self.force_path = "brute" if n < BRUTE_BELOW else "neighbor_list"
        else:
            self.force_path = self.requested_force_path
        self._ws = self._workspace(n, listed=self.force_path == "neighbor_list")
        self._diag_ws = None
        rk_n = n if params.integrator == "rk4" else 0
        self._rk = (np.zeros((rk_n, 2)), np.zeros((rk_n, 2)))
        self._hits = (np.full(n, -1, np.int64), np.zeros((n, 2)), np.zeros((n, 2)), np.empty((0, 6)),
                      np.zeros(1, np.int64))
        self._fp = np.zeros(N_FP)
        self._ip = np.zeros(N_IP, np.int64)
        self._fp_end = np.zeros(N_FP)
        self._ip_end = np.zeros(N_IP, np.int64)
        self._end_state_saved = False
        self.picked: int | None = None
        self.target = (0.0, 0.0)
        self.time = 0.0
        self.frame = 0
        self.steps = 0
        self.ledger = Ledger()
        self._law = clamped_law(params.lambda_, params.spacing, params.force_limit)
        self.last_step_stats = StepStats()
        self._load_params()

    def _workspace(self, n, listed):
        """The compiled code's arrays (see sim.integrators for their roles); the neighbour list's only if listed."""
        threads = numba.config.NUMBA_NUM_THREADS if listed else 0
        m = n if listed else 0
        return (np.zeros(n, np.int64), np.zeros(self.max_cells + 1, np.int64), np.zeros(n, np.int64),
                np.zeros((n, 2)), np.zeros(n, np.int64), np.zeros((n, 2)), np.zeros(self.max_cells, np.int64),
                np.zeros(6), self.obstacle_table, np.zeros(LIST_ROOM * m, LIST_INDEX), np.zeros(m, LIST_INDEX),
                np.zeros((m, 2)), np.zeros((threads, m, 2)), np.zeros(N_NL), np.zeros((max(threads, 1), 2), np.int64),
                np.zeros(m, LIST_INDEX), np.zeros((m, 2)))

    @property
    def _diag(self):
        """The diagnostics' own workspace (energy, cells for display): they sort into their own arrays, so they
        never disturb the neighbour list's order between steps. Made on first use."""
        if self._diag_ws is None:
            self._diag_ws = self._workspace(self.n, listed=False)
        return self._diag_ws

    def _grow_list_if_needed(self):
        nl = self._ws[13]
        if self.force_path == "neighbor_list" and nl[NL_NEED] > self._ws[9].shape[0]:
            ws = list(self._ws)
            ws[9] = np.zeros(int(nl[NL_NEED] * LIST_GROWTH), LIST_INDEX)
            nl[NL_VALID] = 0.0
            self._ws = tuple(ws)

    def _load_params(self):
        p = self.params
        fp = self._fp
        fp[FP_LAM] = p.lambda_
        fp[FP_R0] = p.spacing
        fp[FP_FLIMIT] = p.force_limit
        fp[FP_G] = p.gravity if p.gravity_on else 0.0
        fp[FP_FRICTION] = p.friction
        fp[FP_DT] = p.dt
        fp[FP_K] = p.spring_k
        fp[FP_C] = p.spring_damping
        fp[FP_REST] = p.spring_rest_length
        fp[FP_TX], fp[FP_TY] = self.target
        fp[FP_HMIN] = p.cutoff
        fp[FP_FAR] = FAR
        fp[FP_VFAR] = 1.0 / p.dt  # one box width per step
        fp[FP_SKIN] = SKIN * p.spacing
        ip = self._ip
        ip[IP_PATH] = PATH_CODES[self.force_path]
        ip[IP_PICKED] = -1 if self.picked is None else self.picked
        ip[IP_INTEGRATOR] = INTEGRATOR_CODES[p.integrator]
        ip[IP_MAXCELLS] = self.max_cells
        ip[IP_ALLBITS] = (1 << len(self.obstacles)) - 1

    def apply_live(self, params: Params):
        """Take the live fields of `params` (time step, gravity, show partition, friction, spring) at once; the
        other fields wait for `restart`. Energy that switching gravity or the spring adds is booked."""
        for f in RESTART_FIELDS:
            if getattr(params, f) != getattr(self.params, f):
                raise ValueError(f"{f} = {getattr(params, f)!r}: applies on restart only (in force: "
                                 f"{getattr(self.params, f)!r}); pass it to restart()")
        changes = {f: getattr(params, f) for f in LIVE_FIELDS if getattr(params, f) != getattr(self.params, f)}
        if changes:
            self._book_external(lambda: setattr(self, "params", self.params.replace(**changes)))

    def _book_external(self, change):
        before = self._external_energy()
        change()
        self._load_params()
        self.ledger.book_external(before, self._external_energy())

    def _external_energy(self):
        p = self.params
        g = p.gravity if p.gravity_on else 0.0
        return g * float(self._pos[:, 1].sum()) + self._spring_energy()

    # ----------------------------------------------------------------------------------------------- state
    @property
    def pos(self) -> np.ndarray:
        return self._pos

    @pos.setter
    def pos(self, value):
        self._pos[...] = _as_state(value, self._pos.shape, "pos")

    @property
    def vel(self) -> np.ndarray:
        return self._vel

    @vel.setter
    def vel(self, value):
        self._vel[...] = _as_state(value, self._vel.shape, "vel")

    @property
    def n(self) -> int:
        return self._pos.shape[0]

    @property
    def grid(self) -> Grid:
        """The seed's partition (cells of 2 r0) last built by `cell_of`."""
        g = self._diag[7]
        return Grid(int(g[0]), int(g[1]), int(g[2]), int(g[3]), float(g[4]))

    @property
    def force(self) -> np.ndarray:
        """The net force on each particle at the current state, as the last step left it (read, don't write)."""
        return self.force_

    @property
    def clamp_hits(self) -> int:
        return self.ledger.clamp_hits

    @property
    def collisions(self) -> int:
        return self.ledger.collisions

    @property
    def max_penetration(self) -> float:
        return self.ledger.max_penetration

    def cell_of(self) -> np.ndarray:
        """Each particle's partition cell (index into the grid of `grid`), for the current positions."""
        update_partition(self._pos, self._diag, self._fp, self._ip)
        return self._diag[0].copy()

    def cell_obstacles(self) -> np.ndarray:
        """Bits of the obstacles overlapping each cell of `grid` (after `cell_of`)."""
        ncx, ncy = self.grid[2], self.grid[3]
        return self._diag[6][: ncx * ncy].copy()

    @property
    def list_rebuilds(self) -> int:
        """How often the neighbour list was rebuilt (0 on the other force paths)."""
        return int(self._ws[13][NL_REBUILDS])

    # ----------------------------------------------------------------------------------------------- forces
    def _refresh_forces(self):
        clamps, _ = compute_forces(self._pos, self._vel, self._ws, self._fp, self._ip, self.force_, self._damp)
        self._damp[0:2] = self._damp[2:4]
        return clamps

    def forces(self) -> np.ndarray:
        """The net force on each particle at the current state, by the grid path."""
        self._refresh_forces()
        return self.force_.copy()

    def forces_reference(self) -> np.ndarray:
        """The same by brute force over all pairs (seed A's animate2())."""
        out = np.zeros_like(self._pos)
        F.brute_pair_forces(self._pos, self.params.lambda_, self.params.spacing, self.params.force_limit, out)
        out[:, 1] -= self._fp[FP_G]
        if self.picked is not None:
            ex, ey, dx, dy = F.spring_force(self._pos, self._vel, self.picked, *self.target, self.params.spring_k,
                                            self.params.spring_damping, self.params.spring_rest_length)
            out[self.picked] += (ex + dx, ey + dy)
        return out

    # ----------------------------------------------------------------------------------------------- stepping
    def step(self, n: int = 1, count_frame: bool = True) -> StepStats:
        """Advance n steps in one compiled call; returns this call's statistics. Raises BlowUp (see module).
        `count_frame=False` leaves the frame counter alone (a frame split into parts, e.g. for verification)."""
        n = int(n)
        if n < 0:
            raise ValueError(f"n = {n}: must be an integer >= 0")
        self._load_params()
        threads = numba.get_num_threads()
        numba.set_num_threads(1 if self.n < SERIAL_BELOW else numba.config.NUMBA_NUM_THREADS)
        try:
            return self._step(n, count_frame)
        finally:
            numba.set_num_threads(threads)  # the choice is this call's: the process keeps its own

    def _step(self, n, count_frame):
        bpos, bvel = self._backup
        # The forces held are those the last call ended with. They are recomputed only if the state or the
        # parameters changed since (a write into pos or vel, a live edit, picking or dragging): comparing is a
        # cheap pass, recomputing a full force evaluation (and it keeps step(10) equal to step(5) + step(5)).
        # The recomputation also tells the fast path that its cell-ordered copy of the state is stale.
        unchanged = (self._end_state_saved and np.array_equal(self._fp_end, self._fp)
                     and np.array_equal(self._ip_end, self._ip) and same_state(bpos, self._pos, bvel, self._vel))
        if not unchanged:
            self._refresh_forces()
            bpos[...] = self._pos
            bvel[...] = self._vel
        self._hits[0][:] = -1
        stats = np.zeros(N_STATS)
        state = (self._pos, self._vel, self.force_, self._old_pos, self._old_vel, self._damp)
        advance(state, self._ws, self._rk, self._hits, self._fp, self._ip, n, stats, self._backup)
        self._grow_list_if_needed()
        if stats[S_STATUS] != 0:
            particle = int(stats[S_BAD_PARTICLE])
            bad_step = int(stats[S_BAD_STEP])
            x, y = self._pos[particle]
            vx, vy = self._vel[particle]
            if not all(math.isfinite(v) for v in (x, y, vx, vy)):
                reason = "became non-finite (NaN or inf)"
            elif max(abs(vx), abs(vy)) * self.params.dt >= 1.0:
                reason = f"moved faster than a box width per step (|v| = {math.hypot(vx, vy):.3g})"
            else:
                reason = f"was flung out of the box (to ({x:.3g}, {y:.3g}))"
            # Replay the good steps from the backup. The brute-force and cell paths are deterministic, so the
            # replay lands exactly on the last state where every particle was finite. The neighbour list may be
            # rebuilt at other steps in the replay (other rounding): should the replay fail earlier, go back
            # again, so the state kept is always finite.
            while True:
                self._pos[...] = bpos
                self._vel[...] = bvel
                self._ws[13][NL_VALID] = 0.0
                good = self._advance_quietly(bad_step)
                if good[S_STATUS] == 0:
                    break
                bad_step = int(good[S_BAD_STEP])
            self._account(good, bad_step, count_frame)
            self._end_state_saved = False
            raise BlowUp(particle, self.steps + 1, reason, self.time + self.params.dt)
        self._account(stats, n, count_frame)
        # advance left the final state in the backup: the rollback point of the next call, and its "unchanged" test
        self._fp_end[...] = self._fp
        self._ip_end[...] = self._ip
        self._end_state_saved = True
        return self.last_step_stats

    def _advance_quietly(self, n):
        self._refresh_forces()
        stats = np.zeros(N_STATS)
        state = (self._pos, self._vel, self.force_, self._old_pos, self._old_vel, self._damp)
        if n > 0:
            advance(state, self._ws, self._rk, self._hits, self._fp, self._ip, n, stats, self._backup)
        return stats

    def _account(self, stats, n, count_frame):
        self.time += n * self.params.dt
        self.steps += n
        self.frame += 1 if count_frame else 0
        self.last_step_stats = StepStats(n, int(stats[S_CLAMPS]), int(stats[S_COLLISIONS]), float(stats[S_MAX_PEN]),
                                         float(stats[S_LOSS_COLLISION]), float(stats[S_LOSS_DAMPING]))
        self.ledger.book(self.last_step_stats)

    def frame_events(self) -> CollisionEvents:
        """The collisions of the last `step` call: for each particle that collided, its last contact."""
        obstacle, contact, normal = self._hits[:3]
        idx = np.flatnonzero(obstacle >= 0)
        return CollisionEvents(idx, obstacle[idx].copy(), contact[idx].copy(), normal[idx].copy())

    def escaped(self) -> int:
        """Particles outside the unit box."""
        p = self._pos
        return int(np.count_nonzero((p[:, 0] < 0) | (p[:, 0] > 1) | (p[:, 1] < 0) | (p[:, 1] > 1)))

    # ----------------------------------------------------------------------------------------------- pick & drag
    def pick(self, x: float, y: float, radius: float = math.inf) -> int | None:
        """Attach the drag spring to the particle nearest (x, y), if one is within `radius`; return its index."""
        d2 = (self._pos[:, 0] - x) ** 2 + (self._pos[:, 1] - y) ** 2
        i = int(np.argmin(d2))
        if not d2[i] <= radius * radius:
            return None

        def attach():
            self.picked = i
            self.target = (float(x), float(y))
        self._book_external(attach)
        return i

    def drag_to(self, x: float, y: float):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"drag target ({x}, {y}) must be finite")
        self._book_external(lambda: setattr(self, "target", (float(x), float(y))))

    def release(self):
        self._book_external(lambda: setattr(self, "picked", None))

    def _spring_energy(self):
        if self.picked is None:
            return 0.0
        return F.spring_energy(self._pos, self.picked, self.target[0], self.target[1], self.params.spring_k,
                               self.params.spring_rest_length)

    # ----------------------------------------------------------------------------------------------- diagnostics
    def pair_energy(self) -> float:
        update_partition(self._pos, self._diag, self._fp, self._ip)
        ws = self._diag
        _gather(self._pos, ws[2], ws[0], ws[3], ws[4])
        g = ws[7]
        return F.grid_pair_energy(ws[3], ws[4], ws[1], int(g[2]), int(g[3]), self.params.lambda_,
                                  self.params.spacing, self._law)

    def pair_energy_reference(self) -> float:
        return F.brute_pair_energy(self._pos, self.params.lambda_, self.params.spacing, self._law)

    def energy(self) -> EnergyTerms:
        kinetic = 0.5 * float(np.sum(self._vel * self._vel))
        gravity = self._fp[FP_G] * float(self._pos[:, 1].sum())
        return self.ledger.terms(kinetic, self.pair_energy(), gravity, self._spring_energy())

    def momentum(self) -> np.ndarray:
        return self._vel.sum(axis=0)


def _as_state(value, shape, name):
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a
