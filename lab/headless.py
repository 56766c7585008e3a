"""The headless run: advance a session's simulation for a number of frames and report what happened.

Contract: `run_headless(session, frames, steps_per_frame, verify_every)` steps `frames` frames of
`steps_per_frame` steps each through `session` (a `lab.session.Session`, recording or not) and returns a JSON-ready
dict (see `particle-lab run --help`). With `verify_every` K > 0, the grid forces are compared with the
brute-force reference after every K-th step and the largest relative deviation (max |F_grid - F_ref| /
max |F_ref|) is reported. The instruments' reading of the final state (`sim.measure()`) is reported as
`temperature`, `temperature_over_lambda`, `pressure_virial`, `pressure_wall` and `psi6` (a figure that is not
finite, such as the wall pressure before any step, as null, so the report stays valid JSON). The accuracy watchdog
(sim.watchdog) checks the energy every CHECK_EVERY frames and at the end: `energy_error`, `collision_gain` and
`warnings` (one line each) are in the report. A final state with particles on one point (a collision can put
several onto a box corner: their pair has no direction, the virial pressure is NaN) is found when the virial is
not finite, warned of, and listed as `coincident` (groups of particle indices, the first COINCIDENT_LISTED). A
blow-up stops the run; the report then has `nan: true` and a `blowup` entry naming the particle and the step.
Every complete frame is ended with `session.end_frame()` (where the recording hooks in), never a failed one.
`stop()` (if given: the CLI's Ctrl-C and SIGTERM) is asked before each frame, and a KeyboardInterrupt is caught:
either stops the run between frames, and the report then has `interrupted: true`. `notify(line)` (if given: the CLI
writes it to stderr) is told each watchdog warning (`warning: ...`) and a recording's failure (the session's
`recording_failure`) when they happen, not only in the report at the end: a long run streaming to a viewer that went
away says so while it goes on. `after_frame(k)` (if given: `particle-lab measure` takes g(r) there) is called after
each complete frame, k counted from 0 in this run. Closing the session is the caller's part.
"""

from __future__ import annotations

import math
import time

import numpy as np

from sim import BlowUp, Simulation
from sim.watchdog import Watchdog

from .session import Session


CHECK_EVERY = 10  # frames between the watchdog's checks (each costs an energy evaluation: a pass over the pairs)


def force_deviation(sim: Simulation) -> float:
    grid = sim.forces()
    ref = sim.forces_reference()
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    return float(np.max(np.abs(grid - ref))) / scale if scale > 0 else float(np.max(np.abs(grid - ref), initial=0.0))


def run_headless(session: Session, frames: int, steps_per_frame: int = 10, verify_every: int = 0,
                 stop=None, notify=None, after_frame=None) -> dict:
    sim = session.sim
    notify = notify or (lambda line: None)
    told = session.recording_failure  # (a failure from before this run was told by whoever ran that)

    def tell(warnings):
        # the watchdog's new warnings, and the recording's failure if it is new
        nonlocal told
        for line in warnings:
            notify(f"warning: {line}")
        if session.recording_failure is not None and session.recording_failure is not told:
            told = session.recording_failure
            notify(told)

    params = sim.params
    e0 = sim.energy()
    watchdog = Watchdog()
    watchdog.check(sim, e0)
    steps0, frame0 = sim.steps, sim.frame  # (a continued run's count from its own start: --load, --from)
    max_err = None
    blowup = None
    interrupted = False
    # The kernels compile (or load from numba's cache) on the first call: a call of no steps, timed apart, so
    # the run's wall time and rate are the physics'.
    t0 = time.perf_counter()
    sim.step(0, count_frame=False)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    done_since_verify = 0
    try:
        for frame in range(frames):
            tell(watchdog.check(sim) if frame % CHECK_EVERY == CHECK_EVERY - 1 else ())
            if stop is not None and stop():
                interrupted = True
                break
            if verify_every > 0:
                # Break the frame where a verification falls due, so every K-th step is checked.
                left = steps_per_frame
                while left > 0 and not (stop is not None and stop()):
                    chunk = min(left, verify_every - done_since_verify)
                    done = session.step(chunk, count_frame=chunk == left).steps  # fewer if a signal cut it
                    left -= done
                    done_since_verify += done
                    if done_since_verify == verify_every:
                        err = force_deviation(sim)
                        max_err = err if max_err is None else max(max_err, err)
                        done_since_verify = 0
                session.end_frame()
            else:
                session.advance_frame(steps_per_frame)
            if after_frame is not None:
                after_frame(frame)
    except BlowUp as exc:
        blowup = {"particle": exc.particle, "step": exc.step, "time": exc.time, "reason": exc.reason,
                  "message": str(exc)}
    except KeyboardInterrupt:
        interrupted = True
    interrupted = interrupted or (stop is not None and stop())  # a signal that cut the last frame short
    wall = time.perf_counter() - t0
    e1 = sim.energy()
    tell(watchdog.check(sim, e1))
    m = sim.measure()
    coincident, shared = shared_points(sim, m)
    tell(shared)
    return {
        "particles": sim.n,
        "frames": sim.frame,
        "first_frame": frame0,
        "steps": sim.steps,
        "first_step": steps0,
        "sim_time": sim.time,
        "wall_s": wall,
        "compile_s": compile_s,
        "particle_steps_per_s": sim.n * (sim.steps - steps0) / wall if wall > 0 else 0.0,
        "energy_initial": e0.total,
        "energy_final": e1.total,
        "energy_final_plus_ledger": e1.total_plus_ledger,
        "energy_terms_final": e1._asdict(),
        "max_verify_error": max_err,
        "clamp_hits": sim.clamp_hits,
        "collisions": sim.collisions,
        "max_penetration": sim.max_penetration,
        "escaped": sim.escaped(),
        "coincident": coincident,
        "temperature": _finite_or_none(m.temperature),
        "temperature_over_lambda": _finite_or_none(m.temperature_over_lambda),
        "pressure_virial": _finite_or_none(m.pressure.virial),
        "pressure_wall": _finite_or_none(m.pressure.wall),
        "psi6": _finite_or_none(m.psi6),
        "energy_error": _finite_or_none(watchdog.energy_error),
        "collision_gain": _finite_or_none(watchdog.collision_gain),
        "warnings": watchdog.warnings + shared,
        "nan": blowup is not None,
        "blowup": blowup,
        "interrupted": interrupted,
        "params": {k: v for k, v in params.to_dict().items()} | {"r0_in_force": params.spacing},
    }



COINCIDENT_LISTED = 20  # groups of coincident particles the report lists (the warning counts them all)


def shared_points(sim: Simulation, m) -> tuple[list, list]:
    """(the report's `coincident`: groups of particles on one point, the first COINCIDENT_LISTED; the warning, as a
    list of none or one line), looked for only where the final reading `m`'s virial is not finite in a finite
    state (the one way that happens)."""
    if math.isfinite(m.pressure.virial) or not sim.finite():
        return [], []
    groups = sim.coincident()
    if not groups:
        return [], []
    return [group.tolist() for group in groups[:COINCIDENT_LISTED]], [coincident_warning(sim, groups)]


def coincident_warning(sim: Simulation, groups) -> str:
    """One line: how many particles share how many points, the first group named with its point."""
    first = groups[0]
    x, y = sim.pos[first[0]]
    names = ", ".join(str(i) for i in first[:4]) + (f" and {len(first) - 4} more" if len(first) > 4 else "")
    return (f"{sum(len(g) for g in groups)} particles sit on {len(groups)} shared point(s) (particles {names} at "
            f"({x:.6g}, {y:.6g})): the pair force between them has no direction, so the virial pressure and their "
            f"forces are undefined (a collision put them onto one box corner or face point: the time step is "
            f"likely too large for this scene; try a smaller dt)")


def _finite_or_none(x: float):
    return float(x) if math.isfinite(x) else None
