"""The scenes the lab starts from: the seed's demo and the states of matter of `sim.matter`.

Contract. `SCENE_CHOICES` are the names a person picks from: `SEED_DEMO` (the seed's block under gravity with the
obstacles, `Simulation(Params())`) and `sim.matter.SCENES` ("solid", "liquid", "gas"). `scene_params(name,
n_side=None, seed=0)` are the params a scene starts with (for the demo: `Params()`, with `grid_size = n_side` if
given; for a state of matter `sim.matter.scene`'s, n_side 20 by default). `build_simulation(name, params)` starts
the scene with exactly `params`: the demo's block comes from the params; a state of matter's positions and
velocities come from `sim.matter.scene(name, n_side=params.grid_size, seed=params.seed)`, so its grid size and
seed stay meaningful (and the same params give the same start, which is what Restart relies on). Unknown names
raise ValueError naming `scene` and the choices.
"""

from __future__ import annotations

from sim import Params, Simulation, matter

SEED_DEMO = "seed demo"
SCENE_CHOICES = (SEED_DEMO,) + tuple(matter.SCENES)


def _check(name: str):
    if name not in SCENE_CHOICES:
        raise ValueError(f"scene = {name!r}: must be one of {', '.join(SCENE_CHOICES)}")


def scene_params(name: str, n_side: int | None = None, seed: int = 0) -> Params:
    _check(name)
    if name == SEED_DEMO:
        params = Params(seed=seed)
        return params if n_side is None else params.replace(grid_size=n_side)
    return matter.scene(name, n_side=20 if n_side is None else n_side, seed=seed)[0]


def build_simulation(name: str, params: Params) -> Simulation:
    _check(name)
    if name == SEED_DEMO:
        return Simulation(params)
    _, pos, vel = matter.scene(name, n_side=params.grid_size, seed=params.seed)
    return Simulation(params, positions=pos, velocities=vel)
