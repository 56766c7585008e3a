"""The typed state the kernels share: the particle state, the per-call parameters, and the workspace.

Contract. Every type is a `NamedTuple` (numba compiles it to a struct, so kernels read fields by name at no
cost); the arrays inside are the kernels' to write, the tuples themselves never change (a grown array means a
new tuple, made in Python by `_replace`).
- `State`: the particles in particle order (positions, velocities, the force at the current positions, and the
  state at the start of the step, which the collision rule and the fast path's re-sort need), plus the drag
  spring's damping force at the step's start and end (the ledger books its work by the trapezoid rule). The
  fast path reads the same type with its arrays in slot order.
- `StepParams`: the physics of one call: time step, effective gravity, friction, cutoff and skin, the blow-up
  guard's limits, the partition's cell budget, the integrator and force path (`sim.codes`), the pair law and the
  drag spring.
- `Workspace`: the partition's sort (`sim.partition.CellSort`), the obstacles and their cells, the state in
  slot order (`Slots`), the neighbour list, the call's hits and event log, RK4's accumulators, and the
  rollback snapshot (after a call with no bad step it holds the final positions and velocities).
`new_state`, `new_workspace` allocate them for n particles; `copied(x)` is a deep copy of either (the same types,
every array copied), for work beside a run that must not touch the run's own arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .collision import EventLog, Hits, new_hits, no_event_log
from .forces import PairLaw, Spring
from .neighbors import NeighborList, new_neighbor_list
from .partition import CellSort, ObstacleCells, new_cell_sort, new_obstacle_cells


class State(NamedTuple):
    """The particles (unit mass), all (N, 2) float64 but `damping`."""
    pos: np.ndarray
    vel: np.ndarray
    force: np.ndarray     # the net force at pos
    old_pos: np.ndarray   # the state at the start of the step
    old_vel: np.ndarray
    damping: np.ndarray   # (2, 2): the drag spring's damping force at the step's start (row 0) and end (row 1)


class Slots(NamedTuple):
    """Positions, velocities and forces in slot (cell) order, each slot's cell, and where a collision of the
    step whose pair sums are taken moved a slot from (`moved` 1: `moved_from` holds the position the sums were
    taken at; sim.neighbors.moved_pair_change corrects the sums and clears the marks)."""
    pos: np.ndarray
    vel: np.ndarray
    force: np.ndarray
    cell: np.ndarray        # (N,) int64
    moved_from: np.ndarray  # (N, 2)
    moved: np.ndarray       # (N,) uint8, all 0 between calls


class RK4Scratch(NamedTuple):
    """RK4's accumulated position and velocity increments ((0, 2) unless the integrator is RK4)."""
    dx: np.ndarray
    dv: np.ndarray


class Snapshot(NamedTuple):
    """Positions and velocities at one moment: the rollback point of a step call."""
    pos: np.ndarray
    vel: np.ndarray


class StepParams(NamedTuple):
    """The physics of one call (see module). Equal StepParams mean the same forces for the same state."""
    dt: float
    gravity: float        # g, or 0 with gravity off
    friction: float
    cutoff: float         # rc = 2 r0: the collision grid's cell size and the pair cutoff
    skin: float           # the neighbour list holds pairs within cutoff + skin
    far: float            # the guard: farther than this from the origin is flung out...
    vfar: float           # ...and faster than this (a box width per step) no longer physics
    max_cells: int
    integrator: int       # sim.codes.Integrator
    path: int             # sim.codes.ForcePath
    precision: int        # sim.codes.Precision: the neighbour list's pair kernel (sim.neighbors)
    law: PairLaw
    spring: Spring        # particle -1: nothing picked


class Workspace(NamedTuple):
    sort: CellSort
    obstacles: ObstacleCells
    slots: Slots
    nlist: NeighborList
    hits: Hits
    log: EventLog         # zero rows in a step: the per-particle hits are what a step records
    rk: RK4Scratch
    backup: Snapshot


def new_state(pos: np.ndarray, vel: np.ndarray) -> State:
    n = pos.shape[0]
    return State(pos, vel, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((2, 2)))


def new_workspace(n: int, table: np.ndarray, max_cells: int, list_room: int = 0, threads: int = 1,
                  rk4: bool = False) -> Workspace:
    """Arrays for n particles; a neighbour list only with list_room > 0 (room per particle), RK4's only if
    asked for."""
    listed = n if list_room > 0 else 0
    rk_n = n if rk4 else 0
    return Workspace(
        sort=new_cell_sort(n, max_cells),
        obstacles=new_obstacle_cells(table, max_cells),
        slots=Slots(np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n, np.int64), np.zeros((n, 2)),
                    np.zeros(n, np.uint8)),
        nlist=new_neighbor_list(listed, list_room, threads),
        hits=new_hits(n),
        log=no_event_log(),
        rk=RK4Scratch(np.zeros((rk_n, 2)), np.zeros((rk_n, 2))),
        backup=Snapshot(np.zeros((n, 2)), np.zeros((n, 2))),
    )


def copied(x):
    """`x` (a State, a Workspace or any NamedTuple of them and arrays) with every array copied."""
    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return type(x)(*(copied(field) for field in x))
    return x
