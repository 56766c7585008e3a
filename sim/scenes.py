"""Named scenes for speed-against-accuracy studies, each with an accuracy measure that means something.

Contract. `SCENES[name]` is a `Scene`: `make(dt, integrator)` returns a ready Simulation, `horizon` is the
simulated time every run goes to, and `exact(t)` / `exact_vel(t)` (where there is one) the closed-form positions
and velocities. `horizon_steps(horizon, dt)` is (steps, the time step that makes them end exactly at the horizon):
every run of the chart ends at its horizon, or the error would measure a time offset, not the integrator.
`accuracy_run(scene, integrator, dt, reference, precision)` runs one scene (`make_run`: its pair forces in
`precision`, Params.precision) to its horizon and returns an `Accuracy`: the
error (for the spring the phase-space distance |(x, v / omega) - exact| in length units, which, unlike the
position alone, does not pass through zero where the error's phase and amplitude parts cancel; else the RMS
position error against `reference`), and the energy error, final and largest over the run, with the energy the
collisions put in (sim.watchdog: normalised by the energy in play, never zero). `convergence_order(dts,
errors)` is the least-squares slope of log(error) against log(dt); `ORDER_DTS` are, per scene and integrator,
time steps in the method's asymptotic range (explicit Euler's growing amplitude on the oscillator needs them
100 times smaller) where the error is still far above rounding. Scenes:

- `spring`: one particle on the drag spring (stiffness k, no damping, rest length 0), no gravity, no walls. A
  harmonic oscillator of angular frequency omega = sqrt(k): x(t) = x0 cos(omega t). Stability theory for a step
  z = omega dt: explicit Euler is unstable for every dt, symplectic Euler and velocity Verlet are stable for
  z < 2, RK4 for z < 2 sqrt(2).
- `crystal`: a free 10 x 10 Lennard-Jones block with small thermal noise: error against a fine reference and the
  energy drift.
- `drop`: the seed's demo (gravity, boundary, obstacles), to a fixed time that includes collisions.

`reversal_distances(make, steps)` is the reversibility test (`Simulation.reverse`): for each N in `steps`, run N
steps forward from the scene's start, negate the velocities, run N steps more, and measure how far the state
came back from the start (RMS over the particles, in units of r0). `REVERSIBILITY` names its scenes: the
`crystal` above, and `liquid`, sim.matter's 400-particle drop with the heat bath off (elastic walls), whose
chaos amplifies round-off much faster.

`stable(scene, integrator, dt)` is the blow-up criterion of the stability map: over `STABILITY_STEPS` steps (or
to the horizon, whichever is longer) the run must stay finite and in reach (the simulation's blow-up guard: no
NaN, no particle flung out), no particle may escape the box where the boundary is on, and the energy must not
run away. For `spring`, the largest oscillator energy of the second half of the run must stay below
`ENERGY_GROWTH` times that of the first half: a stable method's orbit is bounded (however distorted near its
limit), an unstable one grows geometrically. For the others the ledger-corrected total must stay within
`ENERGY_DRIFT` * |E0| of its start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from .params import Params
from .simulation import BlowUp, Simulation
from .watchdog import Watchdog

STABILITY_STEPS = 4000
ENERGY_GROWTH = 2.0
ENERGY_DRIFT = 0.5
SPRING_K = 1e5            # omega = 316 rad/s: every stability limit lies inside Params' dt range (<= 0.01 s)
SPRING_X0 = 0.1
SPRING_CENTRE = (0.5, 0.5)


@dataclass(frozen=True)
class Scene:
    name: str
    make: Callable[[float, str], Simulation]
    horizon: float
    exact: Callable[[float], np.ndarray] | None = None
    omega: float | None = None
    exact_vel: Callable[[float], np.ndarray] | None = None
    description: str = ""


def _spring(dt: float, integrator: str) -> Simulation:
    p = Params(grid_size=1, gravity_on=False, boundary_on=False, obstacles_on=False, spring_k=SPRING_K,
               spring_damping=0.0, spring_rest_length=0.0, dt=dt, integrator=integrator)
    sim = Simulation(p, positions=np.array([[SPRING_CENTRE[0] + SPRING_X0, SPRING_CENTRE[1]]]))
    sim.pick(*sim.pos[0])
    sim.drag_to(*SPRING_CENTRE)
    return sim


def _spring_exact(t: float) -> np.ndarray:
    w = math.sqrt(SPRING_K)
    return np.array([[SPRING_CENTRE[0] + SPRING_X0 * math.cos(w * t), SPRING_CENTRE[1]]])


def _spring_exact_vel(t: float) -> np.ndarray:
    w = math.sqrt(SPRING_K)
    return np.array([[-SPRING_X0 * w * math.sin(w * t), 0.0]])


def _crystal(dt: float, integrator: str) -> Simulation:
    p = Params(grid_size=10, gravity_on=False, boundary_on=False, obstacles_on=False, dt=min(dt, 0.01),
               integrator=integrator)
    sim = Simulation(p)
    sim.vel = np.random.default_rng(2024).normal(0.0, 0.02, sim.vel.shape)
    return sim


def _drop(dt: float, integrator: str) -> Simulation:
    return Simulation(Params(dt=dt, integrator=integrator))


SCENES = {
    "spring": Scene("spring", _spring, horizon=0.1, exact=_spring_exact, omega=math.sqrt(SPRING_K),
                    exact_vel=_spring_exact_vel, description="one particle on the drag spring: a harmonic oscillator"),
    "crystal": Scene("crystal", _crystal, horizon=0.1, description="free 10x10 LJ crystal with thermal noise"),
    "drop": Scene("drop", _drop, horizon=1.2, description="the seed demo: gravity, boundary, obstacles"),
}

def _liquid_without_bath(dt: float, integrator: str) -> Simulation:
    from .matter import scene
    params, pos, vel = scene("liquid")
    return Simulation(params.replace(thermostat_on=False, dt=dt, integrator=integrator), positions=pos,
                      velocities=vel)


REVERSIBILITY = {"crystal": _crystal, "liquid": _liquid_without_bath}


def reversal_distances(make: Callable[[], Simulation], steps) -> list[float]:
    """See the module docstring: the RMS distance / r0 back from the start after N forward and N reversed, for
    each N of `steps` (ascending); one forward run, captured at each N, serves them all."""
    sim = make()
    start = sim.pos.copy()
    r0 = sim.params.spacing
    out = []
    done = 0
    for n in steps:
        run_to(sim, n - done)
        done = n
        back = Simulation.from_state(sim.capture())
        back.reverse()
        run_to(back, n)
        out.append(float(np.sqrt(np.mean(np.sum((back.pos - start) ** 2, axis=1)))) / r0)
    return out


THEORY_LIMIT = {  # largest stable omega * dt for the undamped oscillator
    "euler": 0.0, "symplectic_euler": 2.0, "verlet": 2.0, "rk4": 2.0 * math.sqrt(2.0),
}


def steps_for(horizon: float, dt: float) -> int:
    return max(1, int(round(horizon / dt)))


def horizon_steps(horizon: float, dt: float) -> tuple[int, float]:
    """(steps, dt') with steps * dt' = horizon: dt rounded to the nearest step that divides the horizon."""
    steps = steps_for(horizon, dt)
    return steps, horizon / steps


ORDER_DTS = {
    "spring": {"euler": (1e-5, 5e-6, 2.5e-6, 1.25e-6), "symplectic_euler": (1e-4, 5e-5, 2.5e-5, 1.25e-5),
               "verlet": (4e-4, 2e-4, 1e-4, 5e-5), "rk4": (1e-3, 5e-4, 2.5e-4, 1.25e-4)},
    "crystal": {"euler": (1e-4, 5e-5, 2.5e-5, 1.25e-5), "symplectic_euler": (1e-4, 5e-5, 2.5e-5, 1.25e-5),
                "verlet": (4e-4, 2e-4, 1e-4, 5e-5), "rk4": (8e-4, 4e-4, 2e-4, 1e-4)},
}
THEORY_ORDER = {"euler": 1, "symplectic_euler": 1, "verlet": 2, "rk4": 4}
SAMPLES = 50  # energy checks over a run, for the largest energy error


class Accuracy(NamedTuple):
    steps: int
    dt: float               # the time step used: the horizon divided by `steps`
    sim_time: float
    error: float            # inf after a blow-up
    energy_drift: float     # |(total + ledger) at the horizon - at the start| / energy in play
    energy_error_max: float  # the largest such over the run
    collision_gain: float   # the largest energy the collisions put in, over the energy in play
    blowup: str


def make_run(scene: str, dt: float, integrator: str, precision: str = "float64") -> Simulation:
    """The scene's Simulation with its pair forces in `precision` (Params.precision)."""
    sim = SCENES[scene].make(dt, integrator)
    if precision != sim.params.precision:
        sim.apply_live(sim.params.replace(precision=precision))
    return sim


def accuracy_run(scene: str, integrator: str, dt: float, reference=None, precision: str = "float64") -> Accuracy:
    """See the module docstring."""
    sc = SCENES[scene]
    steps, dt = horizon_steps(sc.horizon, dt)
    sim = make_run(scene, dt, integrator, precision)
    dog = Watchdog()
    dog.check(sim)
    chunk = max(1, steps // SAMPLES)
    blowup = ""
    try:
        while sim.steps < steps:
            sim.step(min(chunk, steps - sim.steps))
            dog.check(sim)
    except BlowUp as exc:
        blowup = str(exc)
    if blowup:
        return Accuracy(sim.steps, dt, sim.time, math.inf, math.inf, math.inf, dog.collision_gain, blowup)
    if sc.exact is not None:
        dx = sim.pos - sc.exact(sim.time)
        dv = (sim.vel - sc.exact_vel(sim.time)) / sc.omega
        error = float(np.sqrt(np.mean(np.sum(dx * dx + dv * dv, axis=1))))
    else:
        diff = sim.pos - np.asarray(reference)
        error = float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))
    drift = abs(sim.energy().total_plus_ledger - dog.start[0]) / dog.scale
    return Accuracy(sim.steps, dt, sim.time, error, drift, dog.energy_error, dog.collision_gain, "")


def convergence_order(dts, errors) -> float:
    """Least-squares slope of log(error) against log(dt)."""
    return float(np.polyfit(np.log(np.asarray(dts, float)), np.log(np.asarray(errors, float)), 1)[0])


def run_to(sim: Simulation, steps: int, chunk: int = 2000):
    """Advance `steps` steps in calls of `chunk`; raises BlowUp like `Simulation.step`."""
    left = steps
    while left > 0:
        k = min(chunk, left)
        sim.step(k)
        left -= k


def stable(scene: str, integrator: str, dt: float) -> bool:
    """The blow-up criterion of the stability map (see module docstring)."""
    sc = SCENES[scene]
    sim = sc.make(dt, integrator)
    e0 = _watched_energy(scene, sim)
    steps = max(STABILITY_STEPS, steps_for(sc.horizon, dt))
    chunk = max(1, steps // 40)
    peaks = []
    try:
        for _ in range(40):
            sim.step(chunk)
            e = _watched_energy(scene, sim)
            if not math.isfinite(e):
                return False
            if scene != "spring" and abs(e - e0) > ENERGY_DRIFT * abs(e0):
                return False
            if sim.params.boundary_on and sim.escaped() > 0:
                return False
            peaks.append(e)
    except BlowUp:
        return False
    if scene == "spring":
        return max(peaks[20:]) <= ENERGY_GROWTH * max(max(peaks[:20]), e0)
    return True


def _watched_energy(scene: str, sim: Simulation) -> float:
    e = sim.energy()
    return e.kinetic + e.spring if scene == "spring" else e.total_plus_ledger


def largest_stable_dt(scene: str, integrator: str, lo: float = 1e-6, hi: float = 0.01, iterations: int = 30):
    """Bisection (in log dt) on `stable`: the largest dt that passes. Returns (dt, hit_upper_bound); (0, False)
    where `lo` fails too. `lo` is tried only once a mid-point has failed before any passed: the run to the
    horizon at the smallest dt is the search's longest (1.2 million steps for `drop`), and a stable mid-point
    above it makes it moot."""
    if stable(scene, integrator, hi):
        return hi, True
    lo_passes = False
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        if stable(scene, integrator, mid):
            lo, lo_passes = mid, True
        else:
            hi = mid
            if not lo_passes:
                if not stable(scene, integrator, lo):
                    return 0.0, False
                lo_passes = True
        if hi / lo < 1.001:
            break
    return lo, False
