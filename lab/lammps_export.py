"""A lab scene as a LAMMPS run (`particle-lab export-lammps`), and what LAMMPS cannot do the lab's way.

Contract. `export(sim, out_dir, steps, dump_every, approximate=False)` writes five files into `out_dir` for the
state of `sim` (a scene's start, or a loaded snapshot's state):
- `lab.data`: positions and velocities, in the lab's own numbers (`units lj` is unitless: mass 1, lengths in box
  widths, energies in lambda's units, time in seconds; nothing is converted, so the two runs compare as they are);
- `pair.table`: the lab's pair law as LAMMPS reads a table: U_L(r) and F_L(r) with the r^2 smoothing and the
  force limit (sim.forces.limited_energy / limited_force) at TABLE_POINTS distances evenly spaced in r^2 from
  TABLE_INNER r0 to the cutoff 2 r0, used with `pair_style table spline TABLE_POINTS`: LAMMPS' internal table
  then has the file's own points (its spline through them changes no value) and interpolates between them with
  cubic splines;
- `in.lab`: the input script: 2D, velocity Verlet (`fix nve`), gravity as `fix addforce` (the lab's is the same
  constant force), the walls the scene has, thermo (step, time, ke, pe) and a `custom` dump of id x y vx vy
  every `dump_every` steps, full precision, for `particle-lab import-lammps`;
- `README.txt`: the `mpiexec` command (`lmp` and `mpiexec` of the `bench` extra);
- `lab.json`: the params and the run's length, for `particle-lab import-lammps`.

What LAMMPS cannot reproduce exactly is listed by `unsupported(params, picked)`, one line per feature, with the
nearest LAMMPS feature it maps to (MAPPED): the lab's collision rule at the floor and, with the boundary, the
walls and ceiling (a particle past a face is projected onto it, its old normal velocity reversed and scaled by
the friction; `fix wall/reflect` mirrors it with its new velocity, elastic), friction below 1 (wall/reflect has
none), the box obstacles (`fix wall/region` with a stiff harmonic wall), the drag spring (`fix spring tether`,
without the spring's damping), the heat bath (`fix temp/csvr`: the same method, Bussi's, its own random draws),
an integrator other than velocity Verlet and the mixed precision (LAMMPS' table is in double precision). Without
`approximate`, `export` raises `Unsupported` with those lines and writes nothing; with it, every one is mapped and
listed in the script's header. The exact part is the pair law, gravity and the integration: a scene whose
particles touch no wall agrees to rounding (a test runs both on 1 and 2 MPI ranks).
"""

from __future__ import annotations

import json
import pathlib
import re
import shlex

import numpy as np

from sim import Rect, Simulation
from sim.forces import limited_energy, limited_force, pair_law

TABLE_POINTS = 20_000    # the table's distances, evenly spaced in r^2 as LAMMPS' internal table is (see pair_table)
TABLE_INNER = 0.02       # r0: the nearest distance tabulated (LAMMPS stops a run with a pair nearer than this)
TABLE_NAME = "LAB"
OBSTACLE_WALL_STIFFNESS = 1e4  # lambda / r0^2: the harmonic wall/region standing in for a box obstacle
SKIN = 0.3               # r0: the neighbour list's skin
MAX_RUN = 2**31 - 1      # steps: LAMMPS' run command takes no more


def _f(x) -> str:
    """A number as LAMMPS reads it, to the last bit (numpy's repr would say np.float64(...))."""
    return repr(float(x))


class Unsupported(ValueError):
    """Features of the scene LAMMPS cannot reproduce exactly (one line each, in `lines`)."""

    def __init__(self, lines):
        self.lines = list(lines)
        super().__init__("; ".join(self.lines))


def unsupported(params, picked=None) -> list[str]:
    """One line per feature LAMMPS cannot reproduce exactly, saying what --approximate maps it to."""
    lines = ["floor: the lab projects a particle that crossed it back onto it (its old normal velocity reversed); "
             "mapped to fix wall/reflect, which mirrors it (the same until a particle reaches the floor)"]
    if params.boundary_on:
        lines.append("walls and ceiling: the same rule as the floor; mapped to fix wall/reflect on x = 0, x = 1 "
                     "and y = 1")
    if params.friction < 1.0:
        lines.append(f"friction = {params.friction:g} < 1: the lab scales a bounce's normal velocity by it; "
                     "wall/reflect bounces elastically")
    if params.obstacles_on:
        lines.append("box obstacles: the lab's hard projection rule; mapped to fix wall/region on each box, a "
                     f"harmonic wall of stiffness {OBSTACLE_WALL_STIFFNESS:g} lambda / r0^2")
    if picked is not None:
        lines.append("drag spring: mapped to fix spring tether on the picked particle, without the spring's damping")
    if params.thermostat_on:
        lines.append("heat bath: mapped to fix temp/csvr (Bussi's method, as the lab's, with LAMMPS' own random "
                     "draws: the same temperature, another trajectory)")
    if params.integrator != "verlet":
        lines.append(f"integrator {params.integrator}: LAMMPS integrates with velocity Verlet (fix nve)")
    if params.precision != "float64":
        lines.append(f"precision {params.precision}: LAMMPS' pair style table computes in double precision (the "
                     "lab's float64 forces)")
    return lines


def pair_table(params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r, U_L(r), F_L(r)) at the TABLE_POINTS distances evenly spaced in r^2 from TABLE_INNER r0 to the cutoff
    2 r0."""
    r0 = params.spacing
    law = pair_law(params.lambda_, r0, params.force_limit)
    r = np.sqrt(np.linspace((TABLE_INNER * r0) ** 2, (2.0 * r0) ** 2, TABLE_POINTS))
    u = np.array([limited_energy(float(x), law) for x in r])
    f = np.array([limited_force(float(x), law) for x in r])
    return r, u, f


def write_table(path, params):
    r, u, f = pair_table(params)
    with open(path, "w") as out:
        out.write(f"# particle-lab pair law: lambda {_f(params.lambda_)}, r0 {_f(params.spacing)}, force limit "
                  f"{_f(params.force_limit)}; U_L and F_L = -dU_L/dr (sim.forces)\n\n{TABLE_NAME}\n"
                  f"N {len(r)} RSQ {_f(r[0])} {_f(r[-1])}\n\n")
        np.savetxt(out, np.column_stack([np.arange(1, len(r) + 1), r, u, f]), fmt=["%d", "%.17g", "%.17g", "%.17g"])


def write_data(path, title: str, pos, vel, box):
    """A LAMMPS data file (atom_style atomic, one type of mass 1, 2D) of positions and velocities in the box
    ((xlo, xhi), (ylo, yhi)), every number to the last bit (also bench --vs-lammps', in its LJ units)."""
    n = len(pos)
    (xlo, xhi), (ylo, yhi) = box
    ids = np.arange(1, n + 1)
    with open(path, "w") as out:
        out.write(f"{title}\n\n{n} atoms\n1 atom types\n\n"
                  f"{_f(xlo)} {_f(xhi)} xlo xhi\n{_f(ylo)} {_f(yhi)} ylo yhi\n-0.5 0.5 zlo zhi\n\nMasses\n\n1 1.0\n\n"
                  "Atoms # atomic\n\n")
        np.savetxt(out, np.column_stack([ids, np.ones(n), pos, np.zeros(n)]),
                   fmt=["%d", "%d", "%.17g", "%.17g", "%.1f"])
        out.write("\nVelocities\n\n")
        np.savetxt(out, np.column_stack([ids, vel, np.zeros(n)]), fmt=["%d", "%.17g", "%.17g", "%.1f"])


def loop_time(stdout: str):
    """(seconds, ranks, steps, atoms) of LAMMPS' "Loop time of ..." line in a run's output, or None."""
    m = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", stdout)
    return None if m is None else (float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4)))


def _box(sim: Simulation):
    """The simulation box and LAMMPS' boundary: the unit box with walls; without them, x and the top
    shrink-wrapped (open), the floor at y = 0 fixed."""
    if sim.params.boundary_on:
        return ((0.0, 1.0), (0.0, 1.0)), "f f p"
    lo, hi = sim.pos.min(axis=0), sim.pos.max(axis=0)
    pad = sim.params.spacing
    return ((float(lo[0] - pad), float(hi[0] + pad)), (0.0, float(max(hi[1], 1.0) + pad))), "s fs p"


def script(sim: Simulation, steps: int, dump_every: int, approximations: list[str]) -> str:
    p = sim.params
    r0 = p.spacing
    _, boundary = _box(sim)
    header = [f"# particle-lab export: {sim.n} particles, dt {_f(p.dt)} s, {steps} steps (lab units: mass 1, "
              "lengths in box widths, energies in lambda's units, time in seconds)"]
    header.append("# Exact: the pair law (tabulated), gravity and velocity Verlet are the lab's. Approximations "
                  "(--approximate): what LAMMPS does differently from the lab")
    header += [f"#  - {line}" for line in approximations]
    header.append("# LAMMPS warns that some of the table's forces are inconsistent with -dE/dr: they lie where U_L is "
                  "linear (the force limit's band), where its secant check meets rounding")
    lines = header + [
        "units lj", "dimension 2", "atom_style atomic", "atom_modify map array", f"boundary {boundary}",
        "read_data lab.data",
        f"pair_style table spline {TABLE_POINTS}",
        f"pair_coeff 1 1 pair.table {TABLE_NAME} {_f(2.0 * r0)}",
        f"neighbor {_f(SKIN * r0)} bin", "neigh_modify delay 0 every 1 check yes",
        "fix integrate all nve", "fix plane all enforce2d",
    ]
    if p.gravity_on:
        lines.append(f"fix gravity all addforce 0.0 {_f(-p.gravity)} 0.0")
    walls = "xlo EDGE xhi EDGE ylo EDGE yhi EDGE" if p.boundary_on else "ylo EDGE"
    lines.append(f"fix walls all wall/reflect {walls}")
    if p.obstacles_on:
        for k, shape in enumerate(s for s in sim.obstacles if isinstance(s, Rect)):
            lines += [f"region box{k} block {_f(shape.xmin)} {_f(shape.xmax)} {_f(shape.ymin)} {_f(shape.ymax)} -0.5 0.5 "
                      "side out",
                      f"fix obstacle{k} all wall/region box{k} harmonic {_f(OBSTACLE_WALL_STIFFNESS * p.lambda_ / r0**2)} "
                      f"1.0 {_f(0.5 * r0)}"]
    if sim.picked is not None:
        tx, ty = sim.target
        lines += [f"group picked id {sim.picked + 1}",
                  f"fix spring picked spring tether {_f(p.spring_k)} {_f(tx)} {_f(ty)} NULL {_f(p.spring_rest_length)}"]
    if p.thermostat_on:
        seed = max(int(p.seed) % 900_000_000, 1)
        lines.append(f"fix bath all temp/csvr {_f(p.thermostat_target)} {_f(p.thermostat_target)} "
                     f"{_f(p.thermostat_tau)} {seed}")
    lines += [
        f"timestep {_f(p.dt)}",
        "thermo_style custom step time ke pe", "thermo_modify norm no format float %.17g",
        f"thermo {dump_every}",
        f"dump frames all custom {dump_every} dump.lammpstrj id x y vx vy",
        "dump_modify frames sort id format float %.17g",
        f"run {steps}",
    ]
    return "\n".join(lines) + "\n"


def command(ranks: int = 2) -> list[str]:
    """The command that runs the exported script in its folder (the `bench` extra's mpiexec and lmp)."""
    from .vs_lammps import find_lammps
    found = find_lammps()
    mpiexec, lmp = found if found is not None else ("mpiexec", "lmp")
    return [mpiexec, "-n", str(ranks), lmp, "-in", "in.lab", "-log", "log.lammps"]


def export(sim: Simulation, out_dir, steps: int, dump_every: int, approximate: bool = False) -> dict:
    """Write the run (see module); returns {"dir", "files", "approximations", "command"}. Raises Unsupported
    (nothing written) for a feature LAMMPS cannot reproduce, unless `approximate`."""
    if not 1 <= steps <= MAX_RUN:
        raise ValueError(f"steps = {steps}: must be an integer in [1, {MAX_RUN}] (LAMMPS' run takes a 32-bit count)")
    if not 1 <= dump_every <= steps:
        raise ValueError(f"dump every = {dump_every}: must be an integer in [1, steps = {steps}]")
    approximations = unsupported(sim.params, sim.picked)
    if approximations and not approximate:
        raise Unsupported(approximations)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    box, _ = _box(sim)
    write_data(out / "lab.data", f"particle-lab state at t = {_f(sim.time)} s, step {sim.steps}", sim.pos, sim.vel,
               box)
    write_table(out / "pair.table", sim.params)
    (out / "in.lab").write_text(script(sim, steps, dump_every, approximations))
    # What import-lammps needs to make the dump a lab recording: the params (the law, the scene) and dt.
    (out / "lab.json").write_text(json.dumps({"params": sim.params.to_dict(), "steps": steps,
                                              "dump_every": dump_every, "start_time": sim.time,
                                              "start_steps": sim.steps}, indent=1))
    run = command(2)
    (out / "README.txt").write_text(
        f"The lab's scene ({sim.n} particles, {steps} steps) as a LAMMPS run; from this folder, on 2 ranks:\n"
        f"{shlex.join(run)}\n")
    return {"dir": str(out), "files": sorted(p.name for p in out.iterdir()), "approximations": approximations,
            "command": run}
