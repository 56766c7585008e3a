"""The `auto` time step: no smaller than stability and a stated accuracy target need.

Contract. `auto_dt(params, spring_on, n_particles)` returns dt = ACCURACY / omega_max, capped to Params' range, where
omega_max is the fastest angular frequency the scene can have:

- pairs: the stiffest point of the clamped pair force is where the clamp starts (r_rep), k = |dF/dr| there; a
  particle squeezed by COORDINATION such neighbours has omega = sqrt(COORDINATION * k) (unit mass);
- the drag spring (when a particle is, or may be, picked): omega = sqrt(spring_k).

and, where particles can hit something (gravity on: a floor is always there), it is also no larger than
`contact_dt(params)` = CONTACT_ACCURACY * r0 / sqrt(2 g): a particle that has fallen the box's height arrives at
sqrt(2 g) and moves at most CONTACT_ACCURACY * r0 into a face in one step, the distance the projection then
moves it (the position error a contact makes, first order in dt). CONTACT_ACCURACY = 1e-3, measured on the
chart's drop scene (sim.scenes, verlet, error against the fine reference): at 1e-3 (dt 5.7e-5) the error is
5.0e-5, below the fixed 1e-4 row's 1.7e-4; at 2e-3 (dt 1.1e-4) it was 5.0e-4, above it. The energy the
contacts put in does not bound dt: with the collision rule's tangential part taken from the new velocity
(sim.shapes.response_velocity) the drop scenes gain none at any dt (sim.watchdog).

ACCURACY = omega dt = 0.2 keeps velocity Verlet's energy error for that mode near (omega dt)^2 / 8 = 0.5%, ten
times inside its stability limit omega dt < 2 (see sim.scenes.THEORY_LIMIT).
"""

from __future__ import annotations

import math

from .forces import pair_law, smoothed_force
from .params import MAX_DT, Params

ACCURACY = 0.2
COORDINATION = 4
CONTACT_ACCURACY = 1e-3


def pair_omega(params: Params, n_particles: int | None = None) -> float:
    if params.lambda_ == 0.0 or (n_particles if n_particles is not None else params.n_particles) < 2:
        return 0.0
    r0 = params.spacing
    r = pair_law(params.lambda_, r0, params.force_limit).r_rep
    h = 1e-6 * r
    k = abs(smoothed_force(r + h, params.lambda_, r0) - smoothed_force(r - h, params.lambda_, r0)) / (2 * h)
    return math.sqrt(COORDINATION * k)


def contact_dt(params: Params) -> float:
    if not params.gravity_on or params.gravity <= 0.0:
        return math.inf
    return CONTACT_ACCURACY * params.spacing / math.sqrt(2.0 * params.gravity)


def auto_dt(params: Params, spring_on: bool = True, n_particles: int | None = None) -> float:
    omega = max(pair_omega(params, n_particles), math.sqrt(params.spring_k) if spring_on else 0.0, 1e-12)
    return min(MAX_DT, ACCURACY / omega, contact_dt(params))
