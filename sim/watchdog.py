"""The accuracy watchdog: says when the lab's numbers stop meaning anything, instead of passing them on silently.

Contract.
- `energy_in_play(terms)` = kinetic + |pair potential| + |gravity| + spring of an `EnergyTerms`: the scale errors
  are measured against (never zero while anything moves or is held; the conserved total alone can be zero, as
  for the spring scene, whose spring energy is booked as put in from outside).
- `Watchdog()` follows one run. `check(sim, terms=None)` (terms: `sim.energy()` of the current state, if the caller
  has it) updates `energy_error`, the largest |(total + ledger) - its value at the first check| / the energy in
  play at the first check (inf once it is not finite), and `collision_gain`, the largest energy the collisions
  put in since the first check (the ledger's
  collision entry going negative: a projection that lifts a particle against the forces pressing it into a face
  does work nobody did), over the same scale; it returns the warnings that are new, and `warnings` holds all of
  them, one line each, naming the figure, the threshold and what to try.
- Thresholds. ENERGY_ERROR = 0.05: the auto time step aims at velocity Verlet's energy error of
  (omega dt)^2 / 8 = 0.5% for the stiffest mode (sim.timestep), so ten times that means the step is too large
  for the scene (at the seed's dt = 1e-4 the demo and the states of matter stay below 0.1%). COLLISION_GAIN =
  0.01: more than 1% of the energy in play coming from the collision rule means its trajectories are no longer
  the physics'. The rule in force takes energy out (sim.shapes.response_velocity): 10 x 10 and 12 x 12 blocks
  dropped onto the obstacles with friction 0.2 or 0.5 lose energy to collisions at every dt from 2e-4 to 2.5e-5
  (tests/test_watchdog.py); the reading it replaced gained 10-230% there over 1.2 s at every dt, which is what
  this threshold was set for. It stays as the check that says so should a rule, a scene or a dt bring it back.
"""

from __future__ import annotations

import math

ENERGY_ERROR = 0.05
COLLISION_GAIN = 0.01


def energy_in_play(terms) -> float:
    return terms.kinetic + abs(terms.potential) + abs(terms.gravity) + terms.spring


class Watchdog:
    def __init__(self):
        self.start = None           # (total + ledger, collision entry) at the first check
        self.scale = 0.0
        self.energy_error = 0.0     # the largest seen
        self.collision_gain = 0.0   # the largest seen
        self.warnings: list[str] = []
        self._raised: set[str] = set()

    def check(self, sim, terms=None) -> list[str]:
        terms = sim.energy() if terms is None else terms
        if self.start is None:
            self.start = (terms.total_plus_ledger, terms.loss_collision)
            self.scale = max(energy_in_play(terms), 1e-300)
            return []
        error = abs(terms.total_plus_ledger - self.start[0]) / self.scale
        gain = -(terms.loss_collision - self.start[1]) / self.scale
        # max() would pass a NaN by: a non-finite energy is the largest error there is.
        self.energy_error = math.inf if not math.isfinite(error) else max(self.energy_error, error)
        self.collision_gain = max(self.collision_gain, gain) if math.isfinite(gain) else math.inf
        new = []
        if self.energy_error > ENERGY_ERROR and "energy" not in self._raised:
            new.append(("energy", f"energy error {self.energy_error:.3g} of the energy in play (threshold "
                                  f"{ENERGY_ERROR:g}) by step {sim.steps}: the time step is too large for this "
                                  f"scene; try a smaller dt"))
        if self.collision_gain > COLLISION_GAIN and "collisions" not in self._raised:
            new.append(("collisions", f"collisions put in {self.collision_gain:.3g} of the energy in play "
                                      f"(threshold {COLLISION_GAIN:g}) by step {sim.steps}: the contact rule is "
                                      f"not energy-consistent here; try a smaller dt or friction 1"))
        for kind, line in new:
            self._raised.add(kind)
            self.warnings.append(line)
        return [line for _, line in new]
