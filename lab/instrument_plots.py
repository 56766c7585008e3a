"""What the instrument plots show, as plain data: the speed histogram and the pair-potential diagram.

Contract (no GUI here; `lab.panel` copies these into plots, `lab.cli measure` draws them with matplotlib).
- `speed_plot(vel, bins)` -> SpeedPlot: the histogram of the thermal speeds |v - v_cm| as a density (bar centres,
  heights, bar width) and the 2D Maxwell-Boltzmann (Rayleigh) density at the measured temperature at the same
  centres (`sim.instruments.speed_histogram`): the bars settle on the curve once the gas is in equilibrium.
- `potential_plot(params, temperature)` -> PotentialPlot, PhET's interaction-potential diagram for the law of
  `params` (lambda, r0 in force, force limit): U_L(r) (`sim.forces.limited_energy`, the force limit's potential
  included) on [R_FROM, R_TO] r0; r0 and the cutoff 2 r0 as vertical lines; the ranges of r where the force
  limit acts (r < r_rep, and ra < r < rb when the limit is below the strongest attraction) as bands; and the
  temperature line. Convention: the line is drawn at U = U_min + T, U_min the bottom of the well: a pair at rest
  at the bottom of the well that is given the mean kinetic energy of its relative motion (T: two degrees of
  freedom of T/2 each, in 2D) can climb to where the line meets the curve. Where the line lies above U = 0 the
  pair can leave the well altogether (a gas); far below it, it rattles near r_min (a solid).
  `y_range` frames the well and the line (the repulsive wall runs off the top).
The curve is built by bisection (`sim.forces.pair_law`) and sampling, so `_curve` keeps the last few (lru_cache).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from sim import Params, forces, instruments

R_FROM, R_TO = 0.75, 2.2   # the diagram's r range, in r0 (the default force limit binds near 0.78 r0)
CURVE_POINTS = 300
SPEED_BINS = 30


class SpeedPlot(NamedTuple):
    centres: np.ndarray
    density: np.ndarray
    rayleigh: np.ndarray   # the 2D Maxwell-Boltzmann density at the measured T, at the centres
    width: float           # bar width


class PotentialPlot(NamedTuple):
    r: np.ndarray
    u: np.ndarray                      # U_L(r)
    r0: float
    cutoff: float                      # 2 r0: U and F are zero beyond
    clamp_bands: tuple                 # ((r_from, r_to), ...) where the force limit acts, within [r[0], r[-1]]
    u_min: float                       # the bottom of the well
    temperature_level: float           # U_min + T (see module)
    y_range: tuple                     # (lo, hi) that frames the well and the line


def speed_plot(vel: np.ndarray, bins: int = SPEED_BINS) -> SpeedPlot:
    edges, density, rayleigh = instruments.speed_histogram(vel, bins)
    return SpeedPlot(0.5 * (edges[1:] + edges[:-1]), density, rayleigh, float(edges[1] - edges[0]))


@functools.lru_cache(maxsize=8)
def _curve(lam: float, r0: float, limit: float):
    law = forces.pair_law(lam, r0, limit)
    r = np.linspace(R_FROM * r0, R_TO * r0, CURVE_POINTS)
    u = np.array([forces.limited_energy(float(x), law) for x in r])
    u_min = min(float(u.min()), float(forces.limited_energy(float(law.r0), law)))
    bands = []
    if law.r_rep > r[0]:
        bands.append((float(r[0]), float(min(law.r_rep, r[-1]))))
    if law.ra < law.rb and law.rb > r[0] and law.ra < r[-1]:
        bands.append((float(max(law.ra, r[0])), float(min(law.rb, r[-1]))))
    return r, u, u_min, tuple(bands)


def potential_plot(params: Params, temperature: float) -> PotentialPlot:
    r0 = params.spacing
    r, u, u_min, bands = _curve(float(params.lambda_), float(r0), float(params.force_limit))
    level = u_min + max(float(temperature), 0.0)
    depth = max(-u_min, 1e-12)
    lo = u_min - 0.25 * depth
    hi = max(0.6 * depth, level + 0.25 * depth)
    return PotentialPlot(r, u, r0, 2.0 * r0, bands, u_min, level, (lo, hi))
