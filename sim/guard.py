"""The blow-up guard: a bad step is reported with the particle and the step, and the state rolled back.

Contract. When a call of the engine stops at a bad particle (non-finite, flung farther than `FAR` from the
origin, or faster than a box width per step), `roll_back(engine, p, stats, bath_for)` replays the good steps from the
call's starting point and returns their statistics record and how many steps they were; `BlowUp` is what
`Simulation.step` then raises, naming the particle, the step (counted from the start of the run), what
happened (`reason`) and what to try. Nothing non-finite is ever passed on: the state kept is the last one
where every particle was finite.
"""

from __future__ import annotations

import math

import numpy as np

from .ledger import blew_up

FAR = 100.0  # a particle this far from the box (100 box widths) has been flung out by an instability


class BlowUp(RuntimeError):
    """A step produced a non-finite or flung-out particle. The simulation holds the last good state."""

    def __init__(self, particle: int, step: int, reason: str, time: float):
        self.particle = particle
        self.step = step
        self.reason = reason
        self.time = time
        super().__init__(f"blow-up at step {step} (t = {time:.6g} s): particle {particle} {reason}; "
                         f"try a smaller time step, a lower lambda or a lower force limit")


def reason(pos: np.ndarray, vel: np.ndarray, particle: int, dt: float) -> str:
    """What happened to `particle`, from its state at the bad step."""
    x, y = pos[particle]
    vx, vy = vel[particle]
    if not all(math.isfinite(v) for v in (x, y, vx, vy)):
        return "became non-finite (NaN or inf)"
    if max(abs(vx), abs(vy)) * dt >= 1.0:
        return f"moved faster than a box width per step (|v| = {math.hypot(vx, vy):.3g})"
    return f"was flung out of the box (to ({x:.3g}, {y:.3g}))"


def roll_back(engine, p, stats, bath_for):
    """Replay the good steps of a call that stopped at a bad one (see module); returns (stats, steps).
    `bath_for(steps)` is the heat bath of a replay of that many steps (the same draws as the call's).

    The brute-force and cell paths are deterministic, so the replay lands exactly on the last state where every
    particle was finite. The neighbour list may be rebuilt at other steps in the replay (other rounding):
    should the replay fail earlier, go back again, so the state kept is always finite."""
    good_steps = int(stats[0]["bad_step"])
    while True:
        engine.restore_backup()
        replay = engine.run(p, good_steps, bath_for(good_steps))
        if not blew_up(replay):
            return replay, good_steps
        good_steps = int(replay[0]["bad_step"])
