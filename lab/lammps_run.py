"""`particle-lab run --engine lammps --ranks N`: the lab's scene run by LAMMPS under MPI, reported as a lab run.

Contract. `run_with_lammps(sim, frames, steps_per_frame, ranks, approximate=False, record=None, workdir=None)`
exports `sim`'s state (lab.lammps_export: Unsupported is raised for what LAMMPS cannot reproduce, unless
`approximate`), runs `frames * steps_per_frame` steps with the `bench` extra's `mpiexec -n ranks lmp`, dumping a
frame every `steps_per_frame` steps, optionally imports the dump as a recording at `record`
(lab.lammps_import), and returns the JSON summary a lab run prints (lab.headless.run_headless's keys): the
energies, temperature, pressures and psi6 are the lab's instruments on LAMMPS' first and last states; `wall_s`
is LAMMPS' own loop time (its set-up left out, as the lab leaves out its compile); the lab's counters that
LAMMPS does not keep (collisions, clamp hits, penetration, the ledger) are null. Also: `engine`, `ranks`,
`approximations` and `lammps_dir` (kept when `workdir` is given, else a temporary folder, removed). LAMMPS
failing raises LammpsError with its first ERROR line.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile

from sim import Simulation
from sim.watchdog import Watchdog

from .headless import _finite_or_none, shared_points
from .lammps_export import command, export, loop_time
from .lammps_import import import_dump, read_frames


class LammpsError(RuntimeError):
    pass


def run_with_lammps(sim: Simulation, frames: int, steps_per_frame: int, ranks: int, approximate: bool = False,
                    record=None, workdir=None) -> dict:
    from .vs_lammps import find_lammps
    if find_lammps() is None:
        raise LammpsError("LAMMPS is not installed: pip install -e '.[bench]' (PyPI packages lammps and mpich)")
    steps = frames * steps_per_frame
    folder = workdir or tempfile.mkdtemp(prefix="particle-lab-lammps-")
    try:
        info = export(sim, folder, steps, steps_per_frame, approximate=approximate)
        e0 = sim.energy()
        start_time, start_steps = sim.time, sim.steps
        watchdog = Watchdog()
        watchdog.check(sim, e0)
        r = subprocess.run(command(ranks), cwd=folder, capture_output=True, text=True)
        if r.returncode != 0:
            errors = [line for line in (r.stdout + r.stderr).splitlines() if line.startswith("ERROR")]
            raise LammpsError(f"LAMMPS failed (exit {r.returncode}): {errors[0] if errors else r.stderr[-300:]}")
        loop = loop_time(r.stdout)
        wall = loop[0] if loop else None
        dump = f"{folder}/dump.lammpstrj"
        last = None
        for last in read_frames(dump):
            pass
        sim.pos, sim.vel = last.pos, last.vel
        sim.step(0, count_frame=False)  # the lab's forces at LAMMPS' last state
        sim.time, sim.steps, sim.frame = sim.time + steps * sim.params.dt, sim.steps + steps, sim.frame + frames
        e1 = sim.energy()
        watchdog.check(sim, e1)
        m = sim.measure()
        coincident, shared = shared_points(sim, m)
        recorded = import_dump(dump, record, sim.params, start_time, start_steps) if record else None
    finally:
        if workdir is None:
            shutil.rmtree(folder, ignore_errors=True)
    return {
        "engine": "lammps", "ranks": ranks, "approximations": info["approximations"],
        "lammps_dir": str(workdir) if workdir else None,
        "particles": sim.n, "frames": sim.frame, "first_frame": sim.frame - frames, "steps": sim.steps,
        "first_step": sim.steps - steps,
        "sim_time": sim.time, "wall_s": wall, "compile_s": None,
        "particle_steps_per_s": sim.n * steps / wall if wall else None,
        "energy_initial": e0.total, "energy_final": e1.total,
        "energy_final_plus_ledger": e1.total, "energy_terms_final": e1._asdict(),
        "max_verify_error": None, "clamp_hits": None, "collisions": None, "max_penetration": None,
        "escaped": sim.escaped(), "coincident": coincident,
        "temperature": _finite_or_none(m.temperature),
        "temperature_over_lambda": _finite_or_none(m.temperature_over_lambda),
        "pressure_virial": _finite_or_none(m.pressure.virial), "pressure_wall": None,
        "psi6": _finite_or_none(m.psi6),
        "energy_error": _finite_or_none(watchdog.energy_error), "collision_gain": None,
        "warnings": watchdog.warnings + shared, "nan": False, "blowup": None, "interrupted": False,
        "params": sim.params.to_dict() | {"r0_in_force": sim.params.spacing},
        "recording": str(record) if record else None, "recorded_frames": recorded,
    }
