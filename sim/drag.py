"""Pick and drag (seed section F): which particle hangs on the drag spring, and where the spring's other end is.

Contract. `Drag` holds `picked` (a particle index or None) and `target` (x, y). `nearest(pos, x, y, radius)`
is the particle nearest (x, y) within `radius` (None if none). `spring(params)` is the per-call `Spring` of
sim.forces (particle -1 when nothing is picked) with the stiffness, damping and natural length of `params`;
`energy(pos, params)` its elastic energy. Changing what is picked or where the target is changes the energy:
the simulation books that in the ledger as an external change.
"""

from __future__ import annotations

import math

import numpy as np

from .forces import Spring, spring_energy
from .params import Params


class Drag:
    def __init__(self):
        self.picked: int | None = None
        self.target: tuple[float, float] = (0.0, 0.0)

    @staticmethod
    def nearest(pos: np.ndarray, x: float, y: float, radius: float = math.inf) -> int | None:
        d2 = (pos[:, 0] - x) ** 2 + (pos[:, 1] - y) ** 2
        i = int(np.argmin(d2))
        return i if d2[i] <= radius * radius else None

    def spring(self, params: Params) -> Spring:
        return Spring(-1 if self.picked is None else self.picked, float(self.target[0]), float(self.target[1]),
                      params.spring_k, params.spring_damping, params.spring_rest_length)

    def energy(self, pos: np.ndarray, params: Params) -> float:
        return 0.0 if self.picked is None else float(spring_energy(pos, self.spring(params)))
