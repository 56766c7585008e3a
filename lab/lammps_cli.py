"""The LAMMPS commands of the CLI: `export-lammps`, `import-lammps` and `run --engine lammps` (lab.cli's contract:
a bad argument is one line and exit code 2; a feature LAMMPS cannot reproduce is one line each, then exit 2).

`export-lammps [run options] --out DIR [--steps N] [--dump-every K] [--load FILE] [--approximate]` writes the
scene (or a snapshot's state) with lab.lammps_export and prints the files and the command; `import-lammps DUMP
[--out FILE.rrd]` writes the dump as a recording (lab.lammps_import), with the params export-lammps left in
`lab.json` beside it (else those of the run options); `run --engine lammps --ranks N` does both around a LAMMPS
run (lab.lammps_run) and prints the lab run's summary (one line, or `--json`).
"""

from __future__ import annotations

import json
import pathlib
import sys

from .cli import EXIT_USAGE, _run_simulation, _usage_error, scene_from_args


def _refuse(exc) -> int:
    for line in exc.lines:
        sys.stderr.write(f"particle-lab: error: not reproducible in LAMMPS without --approximate: {line}\n")
    return EXIT_USAGE


def cmd_export_lammps(args) -> int:
    from .lammps_export import Unsupported, export
    if args.steps < 1:
        _usage_error(f"--steps = {args.steps}: must be an integer >= 1")
    if not 1 <= args.dump_every <= args.steps:
        _usage_error(f"--dump-every = {args.dump_every}: must be an integer in [1, --steps = {args.steps}]")
    sim = _run_simulation(args)
    try:
        info = export(sim, args.out, args.steps, args.dump_every, approximate=args.approximate)
    except Unsupported as exc:
        return _refuse(exc)
    except ValueError as exc:
        _usage_error(str(exc))
    except OSError as exc:
        _usage_error(f"--out {args.out}: {exc.strerror or exc}")
    print(f"wrote {', '.join(info['files'])} to {info['dir']}")
    for line in info["approximations"]:
        print(f"approximated: {line}")
    print(f"run it there with: {' '.join(info['command'])}")
    return 0


def cmd_import_lammps(args) -> int:
    from .lammps_import import DumpError, exported_run, import_dump
    from .recorder import RecordingError, default_recording_path
    dump = pathlib.Path(args.dump)
    if not dump.is_file():
        _usage_error(f"{dump}: no such dump file")
    out = args.out or default_recording_path()
    try:
        found = exported_run(dump.parent)
        run = found if found is not None else (scene_from_args(args)[1], 0.0, 0)
        frames = import_dump(dump, out, *run)
    except (DumpError, RecordingError, ValueError, KeyError, TypeError) as exc:
        _usage_error(f"{dump.parent / 'lab.json'}: {exc!r}" if isinstance(exc, (KeyError, TypeError)) else str(exc))
    except OSError as exc:
        _usage_error(f"{out}: {exc.strerror or exc}")
    print(f"recorded {frames} frames of {dump} to {out}")
    return 0


def cmd_run_lammps(args) -> int:
    from .lammps_export import Unsupported
    from .lammps_run import LammpsError, run_with_lammps
    bad = [flag for flag, given in (("--verify", args.verify), ("--spawn", args.spawn), ("--connect", args.connect),
                                    ("--from", args.from_recording), ("--save", args.save)) if given]
    if bad:
        _usage_error(f"{bad[0]}: not with --engine lammps (it records to a file: --record)")
    if args.frames < 1:
        _usage_error(f"--frames = {args.frames}: must be an integer >= 1 with --engine lammps")
    if not 1 <= args.ranks <= 4096:
        _usage_error(f"--ranks = {args.ranks}: must be an integer in [1, 4096]")
    from .vs_lammps import find_lammps
    if find_lammps() is None:  # a missing tool, as a viewer or a scheduler out of reach: exit 2, before the run
        _usage_error("--engine lammps: LAMMPS is not installed: pip install -e '.[bench]' (PyPI packages lammps "
                     "and mpich)")
    sim = _run_simulation(args)
    record = None
    if args.record is not None:
        from .recorder import default_recording_path
        record = args.record or default_recording_path()
    try:
        report = run_with_lammps(sim, args.frames, args.steps_per_frame, args.ranks, approximate=args.approximate,
                                 record=record, workdir=args.lammps_dir)
    except Unsupported as exc:
        return _refuse(exc)
    except LammpsError as exc:
        sys.stderr.write(f"particle-lab: error: {exc}\n")
        return 1
    except (ValueError, OSError) as exc:  # a bad --lammps-dir, a run too long for LAMMPS, a cut dump
        _usage_error(getattr(exc, "strerror", None) or str(exc))
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['particles']} particles, {report['frames']} frames, {report['steps']} steps, "
              f"t = {report['sim_time']:.4g} s in {report['wall_s']:.3g} s of LAMMPS on {report['ranks']} ranks "
              f"({report['particle_steps_per_s']:.3g} particle-steps/s); energy {report['energy_initial']:.6g} -> "
              f"{report['energy_final']:.6g}" + (f"; recorded to {record}" if record else ""))
    return 0
