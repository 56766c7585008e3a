"""Step statistics and the energy ledger, in one place: what a `step` call did, and where energy went.

Contract.
- `new_call_stats()` is the one-row record (`STEP_STATS`) the kernels fill during one call: steps done, clamp
  hits, collisions, the energy collisions and the spring's damping removed, the largest penetration left, and
  how the call ended (`status`, a `StepStatus`; with `BLOWUP`, `bad_particle` and `bad_step`, the step counted
  from 0 within the call). Kernels write its fields by name (`stats[0].collisions += k`).
- `StepStats` is what `Simulation.step` returns: the same figures of one call, read-only.
- `Ledger` keeps the run's totals: counters (clamp hits, collisions, the largest penetration, the momentum the
  walls received) and the energy removed by collisions, by the spring's damping, by the heat bath, and by
  external changes (moving the spring's target, picking,
  releasing, switching gravity or the spring live). `book(call)` adds one call; `book_external(before, after)`
  one external change.
- `EnergyTerms` is what `Simulation.energy` returns. `total + ledger` (`total_plus_ledger`) is the quantity the
  physics conserves: for velocity Verlet it stays constant up to the integration error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .codes import StepStatus
from .instruments import square_sum_about

STEP_STATS = np.dtype([
    ("steps", np.int64), ("clamps", np.int64), ("collisions", np.int64), ("loss_collision", np.float64),
    ("loss_damping", np.float64), ("max_penetration", np.float64), ("status", np.int64),
    ("bad_particle", np.int64), ("bad_step", np.int64), ("loss_thermostat", np.float64),
    ("wall_impulse", np.float64),
    # The pair energy and virial of the state the call ended in, summed in its last force pass when asked
    # (sums_valid 1: asked, on the neighbour-list path; the pairs of particles a collision moved after that pass
    # corrected to where it put them, sim.neighbors.moved_pair_change).
    ("pair_energy", np.float64), ("pair_virial", np.float64), ("sums_valid", np.int64)], align=True)


# The fields StepStats takes, by position in the record's tuple (`item()`: one conversion, where reading eight
# fields of a structured scalar one by one took 10 us a call, this 2.6)
_STEP_STATS_AT = tuple(STEP_STATS.names.index(name) for name in (
    "steps", "clamps", "collisions", "max_penetration", "loss_collision", "loss_damping", "loss_thermostat",
    "wall_impulse"))


def new_call_stats() -> np.ndarray:
    """A zeroed one-row STEP_STATS record for one call of the kernels."""
    return np.zeros(1, STEP_STATS)


class StepStats(NamedTuple):
    """What one `step` call did."""
    steps: int = 0
    clamp_hits: int = 0            # pair forces clamped to the force limit (summed over the steps)
    collisions: int = 0            # collision responses (a particle can respond to several shapes in a step)
    max_penetration: float = 0.0   # deepest any particle was left inside an obstacle after a step
    loss_collision: float = 0.0    # energy the collisions removed
    loss_damping: float = 0.0      # energy the drag spring's damping removed
    loss_thermostat: float = 0.0   # energy the heat bath removed (negative: heat put in)
    wall_impulse: float = 0.0      # momentum the walls, floor and obstacles received along their normals

    def merged(self, later: "StepStats") -> "StepStats":
        """This call's figures followed by `later`'s, as one call's (a long call run in pieces)."""
        return StepStats(self.steps + later.steps, self.clamp_hits + later.clamp_hits,
                         self.collisions + later.collisions, max(self.max_penetration, later.max_penetration),
                         self.loss_collision + later.loss_collision, self.loss_damping + later.loss_damping,
                         self.loss_thermostat + later.loss_thermostat, self.wall_impulse + later.wall_impulse)

    @staticmethod
    def from_record(stats: np.ndarray) -> "StepStats":
        s = stats[0].item()  # Python ints and floats
        return StepStats(*(s[k] for k in _STEP_STATS_AT))


@njit(cache=True)
def state_sums(pos, vel):
    """(sum of v^2, sum of y, whether every coordinate is finite, sum of |v - mean v|^2): the particles' share of
    the energy terms and of the temperature (the sum sim.instruments.kinetic_temperature divides), read after
    every frame in one call (numpy's passes and their temporaries cost 20 us at 1k; a second call costs a frame
    at 1k particles most of a percent). Two passes: `add_particle` over the particles, then
    `finish_state_sums`; a caller that reads the particles anyway (the recorder's packing, lab.frame_slabs) runs
    the first in its own loop and gets the same sums, bit for bit."""
    sums = NO_SUMS
    for i in range(pos.shape[0]):
        sums, _ = add_particle(pos, vel, i, sums)
    return finish_state_sums(vel, sums)


NO_SUMS = (0.0, 0.0, 0.0, 0.0, 0.0)  # add_particle's sums before the first particle


@njit(cache=True, inline="always")
def add_particle(pos, vel, i, sums):
    """`sums` (of v^2, x, y, vx, vy) with particle i added, and its v^2."""
    vx = vel[i, 0]
    vy = vel[i, 1]
    speed2 = vx * vx + vy * vy
    v2, x, y, sx, sy = sums
    return (v2 + speed2, x + pos[i, 0], y + pos[i, 1], sx + vx, sy + vy), speed2


@njit(cache=True, inline="always")
def finish_state_sums(vel, sums):
    """state_sums from add_particle's sums over all particles (and a second pass over `vel`, about its mean)."""
    v2, x, y, sx, sy = sums
    n = vel.shape[0]
    thermal = square_sum_about(vel, sx / n, sy / n)
    # A NaN or an infinity anywhere makes its sum NaN or infinite (opposite infinities: NaN), so the sums tell
    # whether every coordinate is finite without a test on each (four tests a particle took most of the pass).
    # Only finite coordinates near 1e308 could overflow a sum and count as not finite.
    return v2, y, np.isfinite(v2 + x + y + thermal), thermal


_BLOWUP = int(StepStatus.BLOWUP)  # an int: comparing with the enum member costs a microsecond a call


def blew_up(stats: np.ndarray) -> bool:
    return stats["status"].item(0) == _BLOWUP


@njit(cache=True)
def book_step(stats, clamps, pass_result, step):
    """Add one step to the call's statistics (pass_result: the collision pass's PassResult); a bad particle
    stops the call: returns True."""
    st = stats[0]
    collisions = pass_result.collisions
    removed = pass_result.removed
    max_pen = pass_result.max_penetration
    bad = pass_result.bad
    st.wall_impulse += pass_result.impulse
    st.clamps += clamps
    st.collisions += collisions
    st.loss_collision += removed
    st.max_penetration = max(st.max_penetration, max_pen)
    st.steps += 1
    if bad >= 0:
        st.status = StepStatus.BLOWUP
        st.bad_particle = bad
        st.bad_step = step
        return True
    return False


@njit(cache=True)
def book_damping(s, particle, stats):
    """The drag spring damping's work over the step (trapezoid of its force at the step's start and end, times
    the particle's displacement), booked before the velocities change; the end becomes the next start."""
    d = s.damping
    if particle >= 0:
        stats[0].loss_damping -= 0.5 * ((d[0, 0] + d[1, 0]) * (s.pos[particle, 0] - s.old_pos[particle, 0])
                                        + (d[0, 1] + d[1, 1]) * (s.pos[particle, 1] - s.old_pos[particle, 1]))
    d[0, 0] = d[1, 0]
    d[0, 1] = d[1, 1]


class EnergyTerms(NamedTuple):
    """The energy of the current state, term by term, and the ledger (see module)."""
    kinetic: float
    potential: float          # pair energy, with the force limit's potential (sim.forces)
    gravity: float
    spring: float
    total: float
    ledger: float             # energy removed so far: the four losses below
    total_plus_ledger: float  # the conserved quantity
    loss_collision: float
    loss_damping: float
    loss_external: float
    loss_thermostat: float    # negative: heat the bath put in


class Ledger:
    """The run's counters and energy ledger (see module)."""

    def __init__(self):
        self.clamp_hits = 0
        self.collisions = 0
        self.max_penetration = 0.0
        self.loss_collision = 0.0
        self.loss_damping = 0.0
        self.loss_external = 0.0
        self.loss_thermostat = 0.0
        self.wall_impulse = 0.0

    def book(self, call: StepStats):
        self.clamp_hits += call.clamp_hits
        self.collisions += call.collisions
        self.max_penetration = max(self.max_penetration, call.max_penetration)
        self.loss_collision += call.loss_collision
        self.loss_damping += call.loss_damping
        self.loss_thermostat += call.loss_thermostat
        self.wall_impulse += call.wall_impulse

    def book_external(self, energy_before: float, energy_after: float):
        """An external change moved the energy from `energy_before` to `energy_after`: the ledger books the
        difference as removed, so total + ledger does not jump."""
        self.loss_external -= energy_after - energy_before

    @property
    def removed(self) -> float:
        return self.loss_collision + self.loss_damping + self.loss_external + self.loss_thermostat

    def terms(self, kinetic, potential, gravity, spring) -> EnergyTerms:
        total = kinetic + potential + gravity + spring
        removed = self.removed
        return EnergyTerms(kinetic, potential, gravity, spring, total, removed, total + removed,
                           self.loss_collision, self.loss_damping, self.loss_external, self.loss_thermostat)
