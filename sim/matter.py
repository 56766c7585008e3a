"""States of matter: the scenes `solid`, `liquid` and `gas`, each in the closed box with the heat bath on.

Contract. `make(name, n_side=20, seed=0)` returns a ready `Simulation` of n_side^2 particles (400 by default) with
gravity and obstacles off, the boundary on with elastic walls (friction 1: the container of thermodynamics, which
takes no heat; the seed's lossy walls would cool the gas the bath heats), the pair law of `Params` with `R0` and
lambda = `LAMBDA`, and the heat bath holding the scene's temperature; `scene(name, ...)` the (Params, positions, velocities) it starts from.
Temperatures are in units of lambda (T / lambda), as the panel shows them:
- `solid`: a triangular crystal at the law's minimum r_min (`well_minimum`, within 0.3% of r0), at T = 0.02;
- `liquid`: the same crystal at T = 0.36, which melts into a drop and its vapour (as in PhET's "States of
  Matter"): by 10 s the largest cluster (neighbours within 1.5 r0) holds 86-91% of the particles and psi6 is
  0.46-0.51, at 40 s 75-88% and 0.43-0.46 (seeds 0 and 1). This cut, short-ranged law condenses only a little
  above: at T = 0.40 the drop held 40-71% at 10 s, and at 0.45 (the scene's first temperature) it evaporated,
  16-19% at 10 s;
- `gas`: the particles spread evenly over the box (spacing 1 / n_side: 2 r0 for the default 20 x 20) at T = 2.
Velocities start from the 2D Maxwell-Boltzmann distribution at the scene's temperature, seeded.
"""

from __future__ import annotations

import math

import numpy as np

from .forces import smoothed_force
from .params import Params
from .simulation import Simulation

SCENES = ("solid", "liquid", "gas")
R0 = 0.025
LAMBDA = 0.1
TEMPERATURE = {"solid": 0.02, "liquid": 0.36, "gas": 2.0}  # T / lambda
DT = 1e-4
TAU = 0.05


def well_minimum(lam: float, r0: float) -> float:
    """r_min, where the smoothed pair force changes sign (bisection)."""
    lo, hi = 0.9 * r0, 1.1 * r0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if smoothed_force(mid, lam, r0) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def triangular_block(n_side: int, spacing: float, centre=(0.5, 0.5)) -> np.ndarray:
    """n_side rows of n_side particles on a triangular lattice: rows spacing * sqrt(3) / 2 apart, every other row
    shifted by half a spacing."""
    rows = np.arange(n_side)
    cols = np.arange(n_side)
    x = cols[None, :] * spacing + 0.5 * spacing * (rows[:, None] % 2)
    y = np.repeat(rows[:, None] * spacing * math.sqrt(3.0) / 2.0, n_side, axis=1)
    pos = np.stack([x.ravel(), y.ravel()], axis=1)
    return pos - pos.mean(axis=0) + np.asarray(centre)


def scene(name: str, n_side: int = 20, seed: int = 0):
    """(Params, positions, velocities) of a scene (see module)."""
    if name not in SCENES:
        raise ValueError(f"scene = {name!r}: must be one of {', '.join(SCENES)}")
    t = TEMPERATURE[name] * LAMBDA
    params = Params(grid_size=n_side, r0=R0, lambda_=LAMBDA, gravity_on=False, boundary_on=True,
                    obstacles_on=False, friction=1.0, dt=DT, thermostat_on=True, thermostat_target=t,
                    thermostat_tau=TAU, seed=seed)
    if name == "gas":
        spacing = 1.0 / n_side
        g = (np.arange(n_side) + 0.5) * spacing
        gx, gy = np.meshgrid(g, g)
        pos = np.stack([gx.ravel(), gy.ravel()], axis=1)
    else:
        pos = triangular_block(n_side, well_minimum(LAMBDA, R0))
    vel = np.random.default_rng(seed).normal(0.0, math.sqrt(t), pos.shape)
    vel -= vel.mean(axis=0)  # no flow: all of it is heat
    return params, pos, vel


def make(name: str, n_side: int = 20, seed: int = 0) -> Simulation:
    params, pos, vel = scene(name, n_side, seed)
    return Simulation(params, positions=pos, velocities=vel)
