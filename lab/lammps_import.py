"""A LAMMPS dump as a lab recording (`particle-lab import-lammps DUMP --out FILE.rrd`).

Contract. `read_frames(path)` yields `DumpFrame(step, pos, vel)` one frame at a time from a text dump of
`dump custom` with the columns id, x, y, vx and vy (in any order; other columns are ignored), rows put in id
order, so memory holds one frame whatever the dump's length. `import_dump(dump, out, params, start_time,
start_steps)` writes a recording through `lab.recorder.Recorder`, so it has the lab's own entities, timelines and
blueprint: each frame's state is put into a Simulation of `params`, its forces and energies are the lab's law at
that state (nothing is integrated: `step(0)`), on the timelines `frame` (the dump's frames counted from 0) and
`sim_time` (start_time + the dump's step times dt). Where the folder holds LAMMPS' `log.lammps`
(`read_thermo`), LAMMPS' own kinetic and pair energies at each dumped step go to `metrics/lammps` as well. The
recording carries no resumable state (`full_state` off: the lab cannot continue a LAMMPS run bit for bit), and
like every recording it is `<out>.partial` until the whole dump has been read. `exported_run(folder)` reads what
`export-lammps` left in `lab.json` beside its script (params, start time and steps). A dump that is not what is
described raises DumpError with its line number.
"""

from __future__ import annotations

import itertools
import json
import pathlib
from typing import Iterator, NamedTuple

import numpy as np

from sim import Params, Simulation

from .recorder import Recorder

COLUMNS = ("id", "x", "y", "vx", "vy")
THERMO_ENTITY = "metrics/lammps"  # LAMMPS' thermo (kinetic, pair potential) at the dumped frames
PARAMS_FILE = "lab.json"


class DumpError(ValueError):
    pass


class DumpFrame(NamedTuple):
    step: int
    pos: np.ndarray  # (N, 2), in id order
    vel: np.ndarray


def read_frames(path) -> Iterator[DumpFrame]:
    path = pathlib.Path(path)
    with open(path) as f:
        line_no = 0

        def expect(item):
            nonlocal line_no
            line = f.readline()
            line_no += 1
            if not line.startswith(item):
                raise DumpError(f"{path}:{line_no}: expected {item!r}, found {line.strip()[:60]!r}")
            return line

        def number(item):
            nonlocal line_no
            line = f.readline()
            line_no += 1
            try:
                return int(line)
            except ValueError:
                raise DumpError(f"{path}:{line_no}: expected the {item} (a whole number), found "
                                f"{line.strip()[:60]!r}") from None

        while True:
            first = f.readline()
            line_no += 1
            if not first.strip():
                return  # the end of the dump
            if not first.startswith("ITEM: TIMESTEP"):
                raise DumpError(f"{path}:{line_no}: expected 'ITEM: TIMESTEP', found {first.strip()[:60]!r}")
            step = number("time step")
            expect("ITEM: NUMBER OF ATOMS")
            n = number("number of atoms")
            expect("ITEM: BOX BOUNDS")
            for _ in range(3):
                f.readline()
            line_no += 3
            header = expect("ITEM: ATOMS").split()[2:]
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                raise DumpError(f"{path}:{line_no}: the dump has no column {', '.join(missing)} (dump custom with "
                                f"{' '.join(COLUMNS)})")
            cols = [header.index(c) for c in COLUMNS]
            try:
                rows = np.loadtxt(itertools.islice(f, n), ndmin=2, usecols=cols)
            except ValueError as exc:
                raise DumpError(f"{path}: the atoms after line {line_no}: {exc}") from None
            line_no += n
            if rows.shape[0] != n:
                raise DumpError(f"{path}:{line_no}: the frame at step {step} has {rows.shape[0]} of its {n} atoms")
            order = np.argsort(rows[:, 0], kind="stable")
            rows = rows[order]
            yield DumpFrame(step, np.ascontiguousarray(rows[:, 1:3]), np.ascontiguousarray(rows[:, 3:5]))


def read_thermo(path) -> dict[int, tuple[float, float]]:
    """{step: (kinetic, potential)} from a LAMMPS log's thermo blocks with the columns Step, KinEng and PotEng
    (the export's `thermo_style custom step time ke pe`); {} if there is no such log."""
    path = pathlib.Path(path)
    if not path.exists():
        return {}
    rows, columns = {}, None
    for line in path.read_text(errors="replace").splitlines():
        words = line.split()
        if words[:1] == ["Step"]:
            columns = words if {"KinEng", "PotEng"} <= set(words) else None
        elif columns is not None and len(words) == len(columns):
            try:
                values = dict(zip(columns, map(float, words)))
            except ValueError:
                columns = None  # the block ended ("Loop time of ...")
                continue
            rows[int(values["Step"])] = (values["KinEng"], values["PotEng"])
        else:
            columns = None
    return rows


def exported_run(folder) -> tuple[Params, float, int] | None:
    """(params, start time, start steps) from the `lab.json` export-lammps wrote in `folder`, or None."""
    path = pathlib.Path(folder) / PARAMS_FILE
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    return Params(**data["params"]), float(data.get("start_time", 0.0)), int(data.get("start_steps", 0))


def import_dump(dump, out, params: Params, start_time: float = 0.0, start_steps: int = 0) -> int:
    """Write `dump` as a recording at `out` (see module); returns the frames written."""
    frames = read_frames(dump)
    first = next(frames, None)
    if first is None:
        raise DumpError(f"{dump}: no frame in it")
    sim = Simulation(params, positions=first.pos, velocities=first.vel)
    thermo = read_thermo(pathlib.Path(dump).parent / "log.lammps")
    written = 0
    with Recorder(sim, path=out, full_state=False) as recorder:
        for k, frame in enumerate(itertools.chain([first], frames)):
            if frame.pos.shape[0] != sim.n:
                raise DumpError(f"{dump}: the frame at step {frame.step} has {frame.pos.shape[0]} atoms, the first "
                                f"had {sim.n}")
            sim.pos, sim.vel = frame.pos, frame.vel
            sim.step(0, count_frame=False)  # the lab's forces at this state (nothing moves)
            sim.time, sim.frame, sim.steps = start_time + frame.step * params.dt, k, start_steps + frame.step
            recorder.log_frame(sim, force=True)
            if frame.step in thermo:  # LAMMPS' own energies beside the lab's reading of the same state
                recorder.log_scalars(sim, THERMO_ENTITY, thermo[frame.step])
            written += 1
        if recorder.failure:
            raise DumpError(recorder.failure)
    return written
