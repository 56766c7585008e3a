"""particle-lab against LAMMPS on the same 2D Lennard-Jones box (`particle-lab bench --vs-lammps`).

Contract. For each size, the same scene runs in both codes, one after the other, `repeats` times; the report
gives medians of particle-steps/s, their ratio, and the physics after the run from both (kinetic and potential
energy per particle in LJ units) so a reader can check it is the same physics. particle-lab runs each repeat in
both precisions (Params.precision: `particle_lab_mixed_steps_per_s`, `ratio_mixed`, and its energies).

The scene: an n x n square-lattice block at spacing r0 in the closed unit box (reflecting walls, no gravity, no
obstacles), the pair law of this project with cutoff 2 r0, velocity Verlet, time step 0.005 tau, a small random
velocity (T* = 0.01). LAMMPS gets the very same particles: positions and velocities are written to a data file
in LJ units (sigma = r0 / 2^(1/6), epsilon = lambda, mass 1), and runs `units lj`, `dimension 2`,
`pair_style lj/cut` at 2^(7/6) sigma (= 2 r0), `fix nve`, `fix enforce2d`, `fix wall/reflect` on the box edges,
`neighbor 0.3 bin`, on as many MPI ranks as particle-lab has numba threads. Differences that remain: LAMMPS'
lj/cut is truncated where ours is smoothed to zero at the cutoff (our well is 10% shallower), so energies agree
in kind, not to the digit. particle-lab's force limit is set out of reach so neither code clamps.
"""

from __future__ import annotations

import math
import pathlib
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from sim import Params, Simulation

from .bench import lj_time_step
from .lammps_export import loop_time, write_data as lammps_data

TEMPERATURE = 0.01
SIGMA_PER_R0 = 2 ** (-1 / 6)


def find_lammps():
    """(mpiexec, lmp) paths, or None when the optional extra is not installed."""
    bindir = pathlib.Path(sys.executable).parent
    lmp = shutil.which("lmp") or (str(bindir / "lmp") if (bindir / "lmp").exists() else None)
    mpiexec = shutil.which("mpiexec") or (str(bindir / "mpiexec") if (bindir / "mpiexec").exists() else None)
    if lmp is None or mpiexec is None:
        return None
    return mpiexec, lmp


def scene(n: int, seed: int = 7, precision: str = "float64"):
    params = Params(grid_size=n, gravity_on=False, obstacles_on=False, boundary_on=True, friction=1.0,
                    force_limit=1e12, precision=precision)
    params = params.replace(dt=lj_time_step(params))
    sim = Simulation(params)
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, math.sqrt(TEMPERATURE * params.lambda_), sim.vel.shape)
    sim.vel = v - v.mean(axis=0)
    return sim


def write_data(path, sim):
    """The scene in LJ units (sigma, epsilon = lambda, mass 1), through lab.lammps_export's writer."""
    sigma = sim.params.spacing * SIGMA_PER_R0
    vel_unit = math.sqrt(sim.params.lambda_)  # sigma / tau
    box = 1.0 / sigma
    lammps_data(path, "particle-lab scene", sim.pos / sigma, sim.vel / vel_unit, ((0.0, box), (0.0, box)))


INPUT = """units lj
dimension 2
atom_style atomic
boundary f f p
read_data {data}
pair_style lj/cut {rc:.12g}
pair_coeff 1 1 1.0 1.0
neighbor 0.3 bin
neigh_modify delay 0 every 1 check yes
fix 1 all nve
fix 2 all enforce2d
fix 3 all wall/reflect xlo EDGE xhi EDGE ylo EDGE yhi EDGE
timestep 0.005
thermo_style custom step temp pe ke etotal
thermo {steps}
run {steps}
"""


def run_lammps(sim, steps, ranks, workdir):
    mpiexec, lmp = find_lammps()
    data = pathlib.Path(workdir) / "scene.data"
    write_data(data, sim)
    script = pathlib.Path(workdir) / "in.scene"
    script.write_text(INPUT.format(data=data, rc=2.0 * 2 ** (1 / 6), steps=steps))
    r = subprocess.run([mpiexec, "-n", str(ranks), lmp, "-in", str(script), "-log", "none"], capture_output=True,
                       text=True, timeout=3600)
    if r.returncode != 0:
        raise RuntimeError(f"LAMMPS failed: {r.stderr[-2000:] or r.stdout[-2000:]}")
    loop = loop_time(r.stdout)
    if not loop:
        raise RuntimeError("could not find LAMMPS' loop time in its output")
    wall, _, _, atoms = loop
    thermo = re.findall(r"^\s*(\d+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s*$",
                        r.stdout, re.M)
    last = thermo[-1]
    return {"wall_s": wall, "particle_steps_per_s": atoms * steps / wall, "atoms": atoms,
            "temp": float(last[1]), "pe_per_particle": float(last[2]), "ke_per_particle": float(last[3])}


def run_ours(n, steps, precision="float64"):
    sim = scene(n, precision=precision)
    sim.step(1)  # compile / load numba's cache outside the timing
    sim = scene(n, precision=precision)
    sim.step(0, count_frame=False)  # the set-up (first list, first forces): LAMMPS' loop time leaves it out too
    t0 = time.perf_counter()
    left = steps
    while left > 0:
        k = min(left, 500)
        sim.step(k)
        left -= k
    wall = time.perf_counter() - t0
    e = sim.energy()
    lam = sim.params.lambda_
    return {"wall_s": wall, "particle_steps_per_s": sim.n * steps / wall, "atoms": sim.n,
            "temp": e.kinetic / lam / (sim.n - 1), "pe_per_particle": e.potential / lam / sim.n,
            "ke_per_particle": e.kinetic / lam / sim.n}


def steps_for_size(n_particles: int) -> int:
    # At least 200 steps: a run of a few seconds even at 1M particles, so one noisy moment weighs less.
    return int(min(5000, max(200, 3e7 / n_particles)))


def vs_lammps(sizes=(10_000, 1_000_000), repeats: int = 3, progress=print) -> list[dict]:
    if find_lammps() is None:
        raise RuntimeError("LAMMPS is not installed: pip install -e '.[bench]' (PyPI packages lammps and mpich)")
    ranks = numba.config.NUMBA_NUM_THREADS
    rows = []
    for n_particles in sizes:
        n = int(round(math.sqrt(n_particles)))
        steps = steps_for_size(n * n)
        ours, mixed, theirs = [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(repeats):
                ours.append(run_ours(n, steps))
                mixed.append(run_ours(n, steps, "mixed"))
                theirs.append(run_lammps(scene(n), steps, ranks, tmp))
                if progress:
                    progress(f"{n * n:>9,d} particles, repeat {k + 1}/{repeats}: particle-lab "
                             f"{ours[-1]['particle_steps_per_s']:.3e} (mixed precision "
                             f"{mixed[-1]['particle_steps_per_s']:.3e}), LAMMPS "
                             f"{theirs[-1]['particle_steps_per_s']:.3e}")
        med = lambda rs, key: statistics.median(r[key] for r in rs)
        rows.append({
            "particles": n * n, "steps": steps, "repeats": repeats, "cores": ranks,
            "particle_lab_steps_per_s": med(ours, "particle_steps_per_s"),
            "lammps_steps_per_s": med(theirs, "particle_steps_per_s"),
            "ratio": med(ours, "particle_steps_per_s") / med(theirs, "particle_steps_per_s"),
            # Each repeat's own ratio (its two runs ran back to back): how much one noisy moment can move it.
            "ratio_per_repeat": [a["particle_steps_per_s"] / b["particle_steps_per_s"] for a, b in zip(ours, theirs)],
            "particle_lab_ns_per_step": 1e9 / med(ours, "particle_steps_per_s"),
            "particle_lab_mixed_steps_per_s": med(mixed, "particle_steps_per_s"),
            "ratio_mixed": med(mixed, "particle_steps_per_s") / med(theirs, "particle_steps_per_s"),
            "particle_lab_mixed_ke": mixed[-1]["ke_per_particle"],
            "particle_lab_mixed_pe": mixed[-1]["pe_per_particle"],
            "particle_lab_ke": ours[-1]["ke_per_particle"], "lammps_ke": theirs[-1]["ke_per_particle"],
            "particle_lab_pe": ours[-1]["pe_per_particle"], "lammps_pe": theirs[-1]["pe_per_particle"],
            "particle_lab_temp": ours[-1]["temp"], "lammps_temp": theirs[-1]["temp"],
            "atoms_match": ours[-1]["atoms"] == theirs[-1]["atoms"],
        })
    return rows
