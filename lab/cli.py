"""The `particle-lab` command line (also `python -m lab`).

    particle-lab                     open the control panel (needs a display)
    particle-lab run --frames N ...  headless run; --json prints one JSON object
    particle-lab measure --scene solid --frames N --out DIR   g(r) and the speed distribution, as CSV and PNG
    particle-lab bench [--json]      particle-steps/s at 1k, 10k, 100k, 1M particles
    particle-lab replay FILE.rrd     open a recording in the Rerun viewer
    particle-lab export-lammps --out DIR ...    the scene as a LAMMPS run; import-lammps DUMP: its dump as a
                                     recording; run --engine lammps --ranks N: both, with LAMMPS in between

Contract: bad arguments or parameter values print ONE line naming the field and its allowed range to stderr and
exit with code 2. A blow-up in `run` prints what happened and exits with code 3 (the JSON, if asked for, is still
printed, with `nan: true`). The accuracy watchdog's warnings (sim.watchdog) are printed to stderr, one line each,
and are in the JSON; with `--strict` they make `run` exit with code 4. A recording that stops early (a full disk,
a write error, a viewer that is gone: lab.recorder) is said in one line, the run goes on and prints its summary,
and `run` exits with code 5. Ctrl-C, SIGTERM and SIGHUP stop a run at a complete step (a long frame is cut: see
sim.interrupt), close the recording, print the summary and exit with 128 + the signal's number (130, 143, 129).
`particle-lab repair FILE` rewrites a cut recording (a kill, a full disk) into a valid one.

Scenes and the heat bath (panel, `run` and `measure`): `--scene solid|liquid|gas` starts that state of matter
(`sim.matter`; default the seed's demo) and the other parameter flags then change its params (`--grid-size` its
particles per side, 20 by default); `--thermostat T[,TAU]` switches the heat bath on at temperature T (energy
units) with time constant TAU seconds; `--seed N` seeds the bath (and a scene's initial velocities).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys

from sim import INTEGRATORS, PRECISIONS, Params, matter

EXIT_USAGE = 2
EXIT_BLOWUP = 3
EXIT_INACCURATE = 4  # run --strict: the accuracy watchdog raised a warning
RECORD_EVERY_FRAME_UP_TO = 200_000  # run --record logs every frame up to this many particles (bench --recording,
                                    # 11-23% at 10k, 9-16% at 100k, Rerun's threads inside; README)
EXIT_RECORDING = 5   # run: the recording stopped early (disk full, write error, viewer gone); the run went on
MAX_STEPS_PER_FRAME = 10**12
STEPS_PER_FRAME = 10  # run's default; a run continued from a recording takes the recording's (lab.resume)
AVERAGE_FRAMES = 100  # measure's g(r): the mean over this many last frames (lab.measure)


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"particle-lab: error: {message}\n")
        sys.exit(EXIT_USAGE)


def _usage_error(message: str):
    sys.stderr.write(f"particle-lab: error: {message}\n")
    sys.exit(EXIT_USAGE)


# Command-line flag -> Params field, for the fields a headless run may set.
PARAM_FLAGS = {
    "lambda": "lambda_", "r0": "r0", "force_limit": "force_limit", "gravity": "gravity", "friction": "friction",
    "spring_k": "spring_k", "spring_damping": "spring_damping", "spring_rest_length": "spring_rest_length",
    "grid_size": "grid_size", "dt": "dt", "integrator": "integrator", "precision": "precision",
}


# A Params message names the field ("grid_size = 0: ..."); the CLI's says the flag that set it
FIELD_FLAGS = {field: "--" + flag.replace("_", "-") for flag, field in PARAM_FLAGS.items()} | {
    "thermostat_target": "--thermostat T", "thermostat_tau": "--thermostat TAU", "seed": "--seed"}


def as_flags(message: str) -> str:
    """`message` with a leading `field = ` spelled as the flag that sets it (`--grid-size = 0: ...`)."""
    field, sep, rest = message.partition(" = ")
    flag = FIELD_FLAGS.get(field) if sep else None
    return f"{flag} = {rest}" if flag else message


def _add_param_args(p):
    p.add_argument("--grid-size", type=int, help="n for the n x n block (default 3)")
    p.add_argument("--integrator", choices=INTEGRATORS, help="time integrator (default verlet)")
    p.add_argument("--precision", choices=PRECISIONS,
                   help="the pair forces' arithmetic: float64 (default) or mixed (the law in float32)")
    p.add_argument("--dt", type=_dt_arg, help="time step in seconds, or 'auto' (see sim.timestep)")
    p.add_argument("--lambda", type=float, help="pair potential depth")
    p.add_argument("--r0", type=_r0_arg, help="equilibrium distance, or 'auto' (default: fits the block)")
    p.add_argument("--force-limit", type=float, help="largest pair force magnitude")
    p.add_argument("--gravity", type=float, help="gravity constant")
    p.add_argument("--friction", type=float, help="collision response factor in [0, 1]")
    p.add_argument("--spring-k", type=float, help="stiffness of the drag spring (per unit mass, 1/s^2)")
    p.add_argument("--spring-damping", type=float, help="damping of the drag spring (1/s)")
    p.add_argument("--spring-rest-length", type=float, help="rest length of the drag spring")
    p.add_argument("--no-gravity", action="store_true", help="turn gravity off")
    p.add_argument("--no-boundary", action="store_true", help="no ceiling and side walls")
    p.add_argument("--no-obstacles", action="store_true", help="no square and floating rectangle")
    p.add_argument("--scene", choices=matter.SCENES, help="start a state of matter instead of the seed's demo")
    p.add_argument("--thermostat", type=_thermostat_arg, metavar="T[,TAU]",
                   help="heat bath on at temperature T (energy units), time constant TAU s (default 0.05)")
    p.add_argument("--seed", type=int, help="seed of the heat bath and of a scene's velocities (default 0)")


def _add_lammps_args(p):
    p.add_argument("--approximate", action="store_true",
                   help="map what LAMMPS cannot reproduce exactly (the collision rule at the floor and walls, "
                        "friction, obstacles, spring, heat bath) to its nearest feature, listed in the script")


def _thermostat_arg(text):
    """'T' or 'T,TAU' -> the heat-bath fields (validated later, by Params, so the message names the field)."""
    parts = text.split(",")
    if len(parts) > 2:
        raise argparse.ArgumentTypeError(f"thermostat = {text!r}: T or T,TAU")
    names = ("thermostat_target", "thermostat_tau")
    values = {}
    for name, part in zip(names, parts):
        try:
            values[name] = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {part!r}: not a number; "
                                             f"{Params.describe(name)['range']}") from None
    return values


def _r0_arg(text):
    """A number, or 'auto' / 'none' for the block's own spacing (Params.r0 = None)."""
    if text.strip().lower() in ("auto", "none"):
        return "auto"  # param_changes makes it r0 = None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid value: {text!r} (a number, or 'auto')") from None


def _dt_arg(text):
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid time step {text!r}: a number or 'auto'") from None


def param_changes(args) -> dict:
    """The Params fields the flags set (only those given)."""
    changes = {field: getattr(args, flag) for flag, field in PARAM_FLAGS.items() if getattr(args, flag) is not None}
    if changes.get("r0") == "auto":
        changes["r0"] = None
    if args.no_gravity:
        changes["gravity_on"] = False
    if args.no_boundary:
        changes["boundary_on"] = False
    if args.no_obstacles:
        changes["obstacles_on"] = False
    if args.thermostat is not None:
        changes.update(args.thermostat, thermostat_on=True)
    if args.seed is not None:
        changes["seed"] = args.seed
    return changes


def scene_from_args(args) -> tuple[str, Params]:
    """(scene name, params): the scene's params (the seed's demo without --scene) with the flags' changes."""
    from .scene_choice import SEED_DEMO, scene_params
    changes = param_changes(args)
    scene = args.scene or SEED_DEMO
    try:
        params = scene_params(scene, n_side=changes.get("grid_size"), seed=changes.get("seed", 0))
        if changes.get("dt") == "auto":
            from sim.timestep import auto_dt
            changes.pop("dt")
            params = params.replace(**changes)
            return scene, params.replace(dt=auto_dt(params))
        return scene, params.replace(**changes)
    except ValueError as exc:
        _usage_error(as_flags(str(exc)))


def build_parser():
    parser = _OneLineParser(prog="particle-lab", description="Interactive 2D particle simulation lab.")
    parser.add_argument("--frames", type=int, help="panel: render this many frames, then exit")
    parser.add_argument("--screenshot", help="panel: save the window to this PNG after --frames frames")
    parser.add_argument("--panel-steps-per-frame", type=int, default=None, metavar="N",
                        help="panel: fixed steps per frame (default: automatic)")
    parser.add_argument("--report-fps", action="store_true", help="panel: print the frames/s reached on exit")
    _add_param_args(parser)
    sub = parser.add_subparsers(dest="command")

    run = sub.add_parser("run", help="run headless")
    run.error = parser.error
    run.add_argument("--frames", type=int, required=True, help="number of frames")
    run.add_argument("--steps-per-frame", type=int, default=None,
                     help="time steps per frame (default 10; a run continued --from a recording: the recording's)")
    run.add_argument("--verify", type=int, default=0, metavar="K",
                     help="cross-check grid forces against brute force every K-th step")
    run.add_argument("--json", action="store_true", help="print one JSON object")
    run.add_argument("--strict", action="store_true",
                     help=f"exit with code {EXIT_INACCURATE} if the accuracy watchdog warns (energy error or "
                          f"energy put in by collisions past its threshold: sim.watchdog)")
    run.add_argument("--record", nargs="?", const="", metavar="FILE.rrd",
                     help="write a Rerun recording (default path: recordings/<timestamp>.rrd)")
    run.add_argument("--spawn", action="store_true", help="stream to a newly spawned Rerun viewer")
    run.add_argument("--connect", nargs="?", const="", metavar="URL",
                     help="stream to a running Rerun viewer (default rerun+http://127.0.0.1:9876/proxy)")
    run.add_argument("--record-budget", type=float, default=None, metavar="FRACTION",
                     help="log only as many frames as keep logging under this fraction of the run time "
                          "(default: every frame up to 200,000 particles, 0.15 above)")
    run.add_argument("--max-arrows", type=int, default=2000, help="force arrows logged per frame (thinned)")
    run.add_argument("--flush-timeout", type=float, default=None, metavar="S",
                     help="seconds to wait for the viewer or the disk to take the recording's data before the "
                          "recording is stopped (default 5)")
    run.add_argument("--save", metavar="FILE", help="after the run, save its whole state to FILE (a snapshot)")
    run.add_argument("--load", metavar="FILE", help="continue the run saved in FILE (parameter flags: live "
                                                    "fields only, applied on load)")
    run.add_argument("--from", dest="from_recording", metavar="FILE.rrd",
                     help="continue a recorded run from its frame --frame K (live parameter flags applied)")
    run.add_argument("--frame", type=int, metavar="K", help="with --from: the recorded frame to continue from")
    run.add_argument("--engine", choices=("lab", "lammps"), default="lab",
                     help="lammps: export the scene, run it with LAMMPS under MPI (the [bench] extra), import it "
                          "(default lab)")
    run.add_argument("--ranks", type=int, default=2, help="--engine lammps: MPI ranks (default 2)")
    _add_lammps_args(run)
    run.add_argument("--lammps-dir", metavar="DIR", help="--engine lammps: keep LAMMPS' files in DIR")
    _add_param_args(run)

    export = sub.add_parser("export-lammps", help="write the scene as a LAMMPS run (script, data, pair table)")
    export.error = parser.error
    export.add_argument("--out", required=True, metavar="DIR", help="the folder to write into")
    export.add_argument("--steps", type=int, default=1000, help="time steps LAMMPS runs (default 1000)")
    export.add_argument("--dump-every", type=int, default=10, metavar="K",
                        help="a frame in the dump every K steps (default 10)")
    export.add_argument("--load", metavar="FILE", help="export the state saved in FILE (a snapshot) instead")
    _add_lammps_args(export)
    _add_param_args(export)
    export.set_defaults(from_recording=None, frame=None)  # the state, as `run` finds it (_run_simulation)

    imp = sub.add_parser("import-lammps", help="write a LAMMPS dump (id x y vx vy) as a lab recording")
    imp.error = parser.error
    imp.add_argument("dump", help="a text dump of dump custom with id x y vx vy")
    imp.add_argument("--out", default=None, metavar="FILE.rrd",
                     help="the recording (default recordings/<timestamp>.rrd)")
    _add_param_args(imp)

    measure = sub.add_parser("measure", help="run a scene, then write g(r) and the speed distribution (CSV, PNG)")
    measure.error = parser.error
    measure.add_argument("--frames", type=int, default=None,
                         help="frames to run (default 200; the liquid scene as many as 10 s of its time take, for its "
                              "crystal to melt); g(r) is the mean over the last --average of them")
    measure.add_argument("--steps-per-frame", type=int, default=STEPS_PER_FRAME,
                         help=f"time steps per frame (default {STEPS_PER_FRAME})")
    measure.add_argument("--out", default="measure", help="output folder (default ./measure)")
    measure.add_argument("--r-max", type=float, default=3.0, help="g(r) up to this many r0 (default 3)")
    measure.add_argument("--bins", type=int, default=150, help="g(r) bins (default 150)")
    measure.add_argument("--average", type=int, default=AVERAGE_FRAMES, metavar="K",
                         help=f"g(r) is the mean over the last K frames' states (default {AVERAGE_FRAMES}; 1: the "
                              "final state alone)")
    _add_param_args(measure)

    chart = sub.add_parser("chart", help="work-precision chart and stability map (dask)")
    chart.error = parser.error
    chart.add_argument("--scene", action="append", choices=("spring", "crystal", "drop"),
                       help="scene to sweep (repeatable; default all)")
    chart.add_argument("--integrators", nargs="+", choices=INTEGRATORS, help="default: all four")
    chart.add_argument("--dts", nargs="+", type=float, help="time steps (default: per scene)")
    chart.add_argument("--out", default="chart", help="output folder (default ./chart)")
    chart.add_argument("--quick", action="store_true", help="a smaller sweep (under 2 minutes on 2 cores)")
    chart.add_argument("--scheduler", default=None,
                       help="address of a running dask scheduler (e.g. tcp://127.0.0.1:8786; default: a local "
                            "cluster of this machine's cores)")
    chart.add_argument("--no-reversibility", action="store_true", help="leave out the reversibility runs")

    replay = sub.add_parser("replay", help="open a recording in the Rerun viewer")
    replay.error = parser.error
    replay.add_argument("file", help="a .rrd file")

    repair = sub.add_parser("repair", help="rewrite a cut recording (killed run, full disk) into a valid one")
    repair.error = parser.error
    repair.add_argument("file", help="the cut .rrd (or .rrd.partial) file")
    repair.add_argument("--out", default=None,
                        help="where to write it (default: FILE without .partial, or FILE.repaired.rrd)")

    bench = sub.add_parser("bench", help="benchmark particle-steps/s")
    bench.error = parser.error
    bench.add_argument("--json", action="store_true", help="print a JSON list of rows")
    bench.add_argument("--sizes", type=str, default=None, help="comma-separated particle counts")
    bench.add_argument("--seconds", type=float, default=2.0, help="timed seconds per case (default 2)")
    bench.add_argument("--recording", action="store_true",
                       help="instead: the cost of recording to Rerun (on vs off, same run) at 1k, 10k, 100k")
    bench.add_argument("--frames", type=int, help="frames per recording case (default: about 6 s of stepping, "
                                                   "at least 100)")
    bench.add_argument("--vs-lammps", action="store_true",
                       help="instead: the same 2D LJ box in particle-lab and LAMMPS (needs the [bench] extra)")
    bench.add_argument("--repeats", type=int, default=3, help="repeats per size for --vs-lammps (default 3)")
    bench.add_argument("--paths", action="store_true",
                       help="instead: brute force vs cell list vs neighbour list at small N (the crossover)")
    return parser


def main(argv=None) -> int:
    # Rerun's Rust side logs its warnings and errors to stderr (a file it cannot read or write, a viewer that is
    # gone), several lines each; the lab detects those and says each in its own one line, so Rerun's are off
    # (RUST_LOG set by the user wins).
    os.environ.setdefault("RUST_LOG", "off")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "run":
        return cmd_run(args)
    if args.command == "measure":
        from .measure import cmd_measure
        return cmd_measure(args)
    if args.command == "bench":
        return cmd_bench(args)
    if args.command in ("export-lammps", "import-lammps"):
        from .lammps_cli import cmd_export_lammps, cmd_import_lammps
        return (cmd_export_lammps if args.command == "export-lammps" else cmd_import_lammps)(args)
    if args.command == "replay":
        return cmd_replay(args)
    if args.command == "repair":
        from .repair import cmd_repair
        return cmd_repair(args)
    if args.command == "chart":
        if args.dts and any(not (0 < d <= 0.01) for d in args.dts):
            _usage_error(f"--dts = {args.dts}: each must be a finite number in (0, 0.01]")
        from .chart import main_chart
        return main_chart(args)
    return cmd_panel(args)


def _note_if_compiling():
    """On the first run after an install numba compiles the physics kernels (72 s headless on two cores, README):
    say so, so the wait is not taken for a hang. Silent when the cache is there, or when it cannot be inspected
    (the cache locator is numba's private API, hence the guard)."""
    from .warmup import kernels_cached
    if kernels_cached() is False:
        sys.stderr.write("particle-lab: first run: numba is compiling the physics kernels (one to two minutes on two "
                         "cores; later runs load them from its cache in under a second)\n")
        sys.stderr.flush()


def cmd_run(args) -> int:
    if args.frames < 0:
        _usage_error(f"--frames = {args.frames}: must be an integer >= 0")
    if args.steps_per_frame is not None and not 1 <= args.steps_per_frame <= MAX_STEPS_PER_FRAME:
        _usage_error(f"--steps-per-frame = {args.steps_per_frame}: must be an integer in [1, {MAX_STEPS_PER_FRAME:.0e}]")
    if args.steps_per_frame is None and not args.from_recording:
        args.steps_per_frame = STEPS_PER_FRAME
    if args.max_arrows < 1:
        _usage_error(f"--max-arrows = {args.max_arrows}: must be an integer >= 1")
    if args.flush_timeout is not None and not 0 < args.flush_timeout < 1e6:
        _usage_error(f"--flush-timeout = {args.flush_timeout}: must be a number of seconds in (0, 1e6)")
    if args.verify < 0:
        _usage_error(f"--verify = {args.verify}: must be an integer >= 0 (0 = off)")
    if args.record_budget is not None and not (0 < args.record_budget <= 1):
        _usage_error(f"--record-budget = {args.record_budget}: must be in (0, 1]")
    if args.save:
        _check_save_path(args.save)
    if args.engine == "lammps":
        from .lammps_cli import cmd_run_lammps
        return cmd_run_lammps(args)
    from .headless import run_headless
    from .session import Session
    # Ctrl-C, SIGTERM and SIGHUP only ask the run to stop, from here until the recording is closed; run_headless
    # looks between frames (and a long frame is cut at a complete step: sim.interrupt). (An exception raised
    # from the handler could land inside numba's dispatcher while it types a call's arguments, and crash the
    # process: seen as a segfault.)
    stop = StopRequest()
    try:
        return _run_and_report(args, Session(_run_simulation(args)), stop, run_headless)
    finally:
        stop.restore()


def _check_save_path(text: str):
    """Before the run: a --save name that could only fail after it, or write over a recording, is said now."""
    from sim.snapshot import unfit_path
    problem = unfit_path(text)
    if problem:
        _usage_error(f"--save {text}: {problem}")


def _run_and_report(args, session, stop, run_headless) -> int:
    if args.record is not None or args.spawn or args.connect is not None:
        budget = args.record_budget
        if budget is None and session.sim.n > RECORD_EVERY_FRAME_UP_TO:
            budget = 0.15  # a safety valve for scenes far beyond the seed's 100 x 100 (README: measured costs)
        from .recorder import RecordingError
        try:
            session.start_recording(**_recording_destination(args), max_arrows=args.max_arrows, budget=budget,
                                    flush_timeout=args.flush_timeout)  # None: the recorder's default
        except RecordingError as e:
            _usage_error(str(e))
    recorder = session.recorder
    told = set()

    def notify(line):  # each warning and a recording's failure, said when it happens (a run can last hours)
        told.add(line)
        sys.stderr.write(f"particle-lab: {line}\n")
        sys.stderr.flush()
    try:
        report = run_headless(session, args.frames, args.steps_per_frame, args.verify, stop=stop, notify=notify)
    finally:
        session.close()  # the recording ends at a complete frame
    if recorder is not None:
        report["recording"] = None if recorder.failure or not recorder.path else str(recorder.path)
        report["recorded_frames"] = len(recorder.logged_frames)
        report["recording_error"] = session.recording_failure
        if session.recording_failure:
            report["recording_partial"] = str(recorder.writing_to) if recorder.path else None
    if args.save:
        try:
            report["saved"] = str(session.sim.save(args.save))
        except OSError as e:
            sys.stderr.write(f"particle-lab: error: --save {args.save}: {e.strerror or e}\n")
            return EXIT_USAGE
        if not args.json:
            sys.stderr.write(f"particle-lab: saved the run's state at frame {session.sim.frame} to {args.save}\n")
    if args.json:
        print(json.dumps(report))
    else:
        first = report["first_frame"]
        first_step, steps = report["first_step"], report["steps"]
        frames = f"{report['frames']} frames" if not first else \
            f"{report['frames'] - first} frames (the run's {first}-{report['frames']})"
        steps = f"{steps} steps" if not first_step else f"{steps - first_step} steps (the run's {first_step}-{steps})"
        print(f"{report['particles']} particles, {frames}, {steps}, "
              f"t = {report['sim_time']:.4g} s in {report['wall_s']:.3g} s wall "
              f"({report['particle_steps_per_s']:.3g} particle-steps/s)")
        print(f"energy {report['energy_initial']:.6g} -> {report['energy_final']:.6g} "
              f"(+ ledger {report['energy_final_plus_ledger']:.6g}); clamp hits {report['clamp_hits']}, "
              f"collisions {report['collisions']}, max penetration {report['max_penetration']:.3g}, "
              f"escaped {report['escaped']}")
        print(f"T {_or_nan(report['temperature']):.4g} (T/lambda {_or_nan(report['temperature_over_lambda']):.4g}), "
              f"pressure virial {_or_nan(report['pressure_virial']):.4g}, wall {_or_nan(report['pressure_wall']):.4g}, "
              f"psi6 {_or_nan(report['psi6']):.3f}")
        if report["max_verify_error"] is not None:
            print(f"grid vs brute force: largest relative deviation {report['max_verify_error']:.3g}")
        print(f"accuracy: energy error {_or_nan(report['energy_error']):.3g}, energy put in by collisions "
              f"{_or_nan(report['collision_gain']):.3g} (of the energy in play)")
    if recorder is not None and session.recording_failure:
        if session.recording_failure not in told:  # (it failed on close, after the run had said the rest)
            notify(session.recording_failure)
    elif recorder is not None and not args.json and recorder.path:
        sys.stderr.write(f"particle-lab: recorded {len(recorder.logged_frames)} frames to {recorder.path}\n")
    if report["blowup"]:
        sys.stderr.write(f"particle-lab: {report['blowup']['message']}\n")
        return EXIT_BLOWUP
    if args.strict and report["warnings"]:
        return EXIT_INACCURATE
    if report["interrupted"]:
        ends = "; the recording ends at the last complete frame" if recorder is not None and recorder.logged_frames \
            and not session.recording_failure else ""
        sys.stderr.write(f"particle-lab: interrupted by {stop.signal_name or 'a signal'} at step {report['steps']}"
                         f"{ends}\n")
        return 128 + (stop.signum or signal.SIGINT)
    if recorder is not None and session.recording_failure:
        return EXIT_RECORDING
    return 0


def _run_simulation(args):
    """The run's simulation: a new one from the scene and flags, or one continued from a snapshot (--load) or a
    recording (--from ... --frame K) with the live flags applied (a restart-only flag is refused: a continued
    run keeps the particles, the pair law and the integrator it had)."""
    if args.load and args.from_recording:
        _usage_error("--load and --from: give one of them")
    if (args.frame is not None) != bool(args.from_recording):
        _usage_error("--from FILE.rrd and --frame K go together")
    # The compile notice comes after every check of the flags and the file: a bad one is one line, cache or not
    if not (args.load or args.from_recording):
        from .scene_choice import build_simulation
        scene = scene_from_args(args)
        _note_if_compiling()
        return build_simulation(*scene)
    from sim import RESTART_FIELDS, Params, Simulation
    from sim.snapshot import SnapshotError, read
    if args.scene:
        _usage_error("--scene: a continued run keeps its own scene; drop --scene")
    changes = param_changes(args)
    if changes.get("dt") == "auto":
        _usage_error("--dt auto: give a number when continuing a run")
    restart_only = [f for f in changes if f in RESTART_FIELDS]
    if restart_only:
        flags = {field: flag for flag, field in PARAM_FLAGS.items()} | {
            "boundary_on": "no_boundary", "obstacles_on": "no_obstacles"}
        flag = flags.get(restart_only[0], restart_only[0])
        _usage_error(f"--{flag.replace('_', '-')}: applies on restart only; a continued run keeps its own")
    try:
        if args.load:
            state = read(args.load)
        else:
            if args.frame < 0:
                _usage_error(f"--frame = {args.frame}: must be an integer >= 0")
            from .resume import read_state
            state = read_state(args.from_recording, args.frame)
            if getattr(args, "steps_per_frame", 0) is None:  # (run's flag, not given): the recording's own cadence
                args.steps_per_frame = state.extra.get("steps_per_frame") or STEPS_PER_FRAME
        if changes:
            Params(**state.params).replace(**changes)  # the live flags checked before anything compiles
        _note_if_compiling()
        sim = Simulation.from_state(state)
        if changes:
            sim.apply_live(sim.params.replace(**changes))
    except (SnapshotError, ValueError) as e:
        _usage_error(as_flags(str(e)))
    except OSError as e:
        _usage_error(f"{args.load or args.from_recording}: {e.strerror or e}")
    return sim


def _or_nan(value):
    """The JSON report writes a missing figure (no wall hits yet, T/lambda at lambda = 0) as null."""
    return float("nan") if value is None else value


class StopRequest:
    """While it lives, SIGINT, SIGTERM and SIGHUP set `requested` (and the first one's `signum`) instead of
    raising; `restore()` puts the old handlers back. Calling it says whether a stop was asked for."""

    def __init__(self, signals=(signal.SIGINT, signal.SIGTERM, signal.SIGHUP)):
        self.requested = False
        self.signum = None
        # A signal set to be ignored (nohup's SIGHUP, a background job's SIGINT) stays ignored.
        self._previous = {s: signal.signal(s, self._ask) for s in signals if signal.getsignal(s) != signal.SIG_IGN}

    def _ask(self, signum, frame):
        self.requested = True
        self.signum = self.signum or signum

    @property
    def signal_name(self):
        return signal.Signals(self.signum).name if self.signum else None

    def __call__(self) -> bool:
        return self.requested

    def restore(self):
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def _recording_destination(args) -> dict:
    """Where `run` records, as Recorder arguments: a file (--record, with or without a path) wins over a spawned
    viewer (--spawn), which wins over a running one (--connect)."""
    from .recorder import default_recording_path
    if args.record is not None:
        return {"path": args.record or default_recording_path()}
    if args.spawn:
        return {"spawn": True}
    return {"connect": args.connect or "rerun+http://127.0.0.1:9876/proxy"}


def cmd_replay(args) -> int:
    """Open a recording in the viewer, after Rerun's own reader accepted it (`rerun rrd verify`): a file that is
    not a recording is refused in one line, before any viewer starts."""
    import pathlib
    import subprocess
    from .repair import verify
    from .viewer import display_available, replay_command
    path = pathlib.Path(args.file)
    if not path.is_file():
        _usage_error(f"replay: {args.file}: no such file")
    problem = verify(path)
    if problem:
        _usage_error(f"replay: {args.file}: not a readable recording ({problem}); a cut one can be mended with "
                     f"`particle-lab repair`")
    ok, why = display_available()
    if not ok:
        _usage_error(f"replay: no display to open the viewer on ({why}); {args.file} is a valid recording")
    return subprocess.call(replay_command(path))


def cmd_bench(args) -> int:
    from .bench import DEFAULT_SIZES, HEADER, bench, format_row
    sizes = DEFAULT_SIZES
    if args.sizes:
        try:
            sizes = tuple(int(s) for s in args.sizes.split(","))
        except ValueError:
            _usage_error(f"--sizes = {args.sizes!r}: must be comma-separated integers")
        if any(s < 1 or s > 4_000_000 for s in sizes):
            _usage_error(f"--sizes = {args.sizes!r}: each must be in [1, 4000000]")
    if not (0 < args.seconds <= 3600):
        _usage_error(f"--seconds = {args.seconds}: must be in (0, 3600]")
    if args.frames is not None and args.frames < 1:
        _usage_error(f"--frames = {args.frames}: must be an integer >= 1")
    if args.repeats < 1:
        _usage_error(f"--repeats = {args.repeats}: must be an integer >= 1")
    _note_if_compiling()
    if args.recording:
        return _bench_recording(args, sizes if args.sizes else (1_000, 10_000, 100_000))
    if args.vs_lammps:
        return _bench_vs_lammps(args, sizes if args.sizes else (10_000, 1_000_000))
    if args.paths:
        from .bench import PATH_SIZES, bench_paths, crossover
        if not args.json:
            print(HEADER)
        rows = bench_paths(sizes if args.sizes else PATH_SIZES, seconds=min(args.seconds, 0.5),
                           progress=None if args.json else (lambda r: print(format_row(r), flush=True)))
        cross = crossover(rows)
        if args.json:
            print(json.dumps({"rows": rows, "crossover": cross}))
        else:
            print(f"grid beats brute force from N = {cross['cells']} (cells), {cross['neighbor_list']} "
                  f"(neighbour list)")
        return 0
    if not args.json:
        print(HEADER)
    rows = bench(sizes, args.seconds, progress=None if args.json else (lambda r: print(format_row(r), flush=True)))
    from .bench import bench_interrupt, bench_obstacles, bench_precision, bench_thermostat
    precisions = {}
    for n in sizes:  # both precisions at every size, interleaved (the rows above are float64)
        precisions[n] = bench_precision(n, seconds=max(1.0, 2 * args.seconds))
        if not args.json:
            _print_precision(precisions[n])
    pair = bench_obstacles(10_000) if 10_000 in sizes else None
    bath = bench_thermostat(10_000) if 10_000 in sizes else None
    cut = bench_interrupt(10_000) if 10_000 in sizes else None
    if args.json:
        for r in rows:
            mixed = precisions[r["particles"]] if r["particles"] in precisions else None
            if mixed is not None and not r["obstacles"]:
                r.update({f"precision_{k}": v for k, v in mixed.items() if k != "particles"})
        if pair is not None:  # the interleaved comparisons go with the 10k rows they compare
            for r in rows:
                if r["particles"] == pair["particles"]:
                    r["interleaved_ratio_obstacles_on_off"] = pair["ratio_on_off"]
                    r["interleaved_ratio_thermostat_on_off"] = bath["ratio_on_off"]
                    r["interleaved_ratio_interruptible_pieces_one"] = cut["ratio_pieces_one"]
        print(json.dumps(rows))
    elif pair is not None:
        print(f"obstacles on/off at {pair['particles']:,d}, interleaved rounds: on {pair['rate_obstacles_on']:.3e}, "
              f"off {pair['rate_obstacles_off']:.3e} particle-steps/s, ratio {pair['ratio_on_off']:.3f} "
              f"(collision handling costs {100 * (1 - pair['ratio_on_off']):.1f}%)")
        print(f"heat bath on/off at {bath['particles']:,d}, interleaved rounds: on {bath['rate_thermostat_on']:.3e}, "
              f"off {bath['rate_thermostat_off']:.3e} particle-steps/s, ratio {bath['ratio_on_off']:.3f} "
              f"(the bath costs {100 * (1 - bath['ratio_on_off']):.1f}%)")
        print(f"interruptible calls at {cut['particles']:,d}: {cut['steps_per_call']} steps a call in "
              f"{cut['pieces_per_call']} pieces {cut['rate_pieces']:.3e} vs one piece {cut['rate_one_piece']:.3e} "
              f"particle-steps/s, ratio {cut['ratio_pieces_one']:.3f}")
    return 0


def _print_precision(r):
    print(f"precision at {r['particles']:,d}, interleaved rounds: mixed {r['rate_mixed']:.3e}, float64 "
          f"{r['rate_float64']:.3e} particle-steps/s, ratio {r['ratio_mixed_float64']:.3f}; mixed forces' error "
          f"{r['force_error_max']:.1e} max, {r['force_error_rms']:.1e} rms (of the rms force)", flush=True)


def _bench_vs_lammps(args, sizes) -> int:
    from .vs_lammps import find_lammps, vs_lammps
    if find_lammps() is None:
        sys.stderr.write("particle-lab: error: --vs-lammps: LAMMPS is not installed; pip install -e '.[bench]' adds "
                         "it (PyPI packages lammps and mpich)\n")
        return EXIT_USAGE
    rows = vs_lammps(sizes, repeats=max(1, args.repeats),
                     progress=None if args.json else (lambda m: print(m, flush=True)))
    if args.json:
        print(json.dumps(rows))
        return 0
    print("particles   particle-lab p-steps/s   LAMMPS p-steps/s   ratio (repeats)   KE/N ours|LAMMPS   "
          "PE/N ours|LAMMPS")
    for r in rows:
        spread = f"{min(r['ratio_per_repeat']):.2f}-{max(r['ratio_per_repeat']):.2f}"
        print(f"{r['particles']:>9,d}   {r['particle_lab_steps_per_s']:>12.3e}        {r['lammps_steps_per_s']:>12.3e}"
              f"    {r['ratio']:5.2f} ({spread})   {r['particle_lab_ke']:.4f}|{r['lammps_ke']:.4f}"
              f"     {r['particle_lab_pe']:.3f}|{r['lammps_pe']:.3f}")
        print(f"{'(mixed)':>9}   {r['particle_lab_mixed_steps_per_s']:>12.3e}        {'':>12}    "
              f"{r['ratio_mixed']:5.2f}          {r['particle_lab_mixed_ke']:.4f}"
              f"        {r['particle_lab_mixed_pe']:.3f}")
    if len(rows) >= 2:
        print(f"cost per particle-step at {rows[-1]['particles']:,d} / at {rows[0]['particles']:,d}: "
              f"{rows[-1]['particle_lab_ns_per_step'] / rows[0]['particle_lab_ns_per_step']:.2f}")
    return 0


def _bench_recording(args, sizes) -> int:
    from .bench import bench_recording
    rows = []
    for n in sizes:
        for budget in (None, 0.15):
            try:
                row = bench_recording(n, args.frames, budget=budget)
            except RuntimeError as e:  # the recording failed (a full temporary folder)
                sys.stderr.write(f"particle-lab: error: bench --recording at {n:,d} particles: {e}\n")
                return 1
            rows.append(row)
            if not args.json:
                mode = "every frame" if budget is None else f"budget {budget:.0%}"
                rounds = ", ".join(f"{100 * o:.1f}" for o in row["overheads"])
                print(f"{row['particles']:>9,d}  {mode:<12}  off {row['wall_off_s']:7.2f} s  on {row['wall_on_s']:7.2f} s"
                      f"  overhead {100 * row['overhead']:6.1f}% (blocks: {rounds})"
                      f"  logged {row['logged_frames']:4d}/{row['frames']}"
                      f"  {row['rrd_bytes_per_logged_frame'] / 1024:8.1f} KiB/frame"
                      f"  (Rerun's threads {1e6 * row['threads_s'] / row['frames']:6.0f} us/frame, closing"
                      f" {1e3 * row['close_s']:4.0f} ms, inside)"
                      f"   without the full state: {100 * row['overhead_no_state']:6.1f}%, "
                      f"{row['logged_frames_no_state']:4d} frames, "
                      f"{row['rrd_bytes_per_logged_frame_no_state'] / 1024:8.1f} KiB/frame", flush=True)
    if args.json:
        print(json.dumps(rows))
    return 0


def cmd_panel(args) -> int:
    from .viewer import display_available
    ok, why = display_available()
    if not ok:
        sys.stderr.write(f"particle-lab: no display ({why}); the panel needs one. "
                         f"Run headless instead: particle-lab run --frames 100\n")
        return EXIT_USAGE
    if args.frames is not None and args.frames < 1:
        _usage_error(f"--frames = {args.frames}: must be an integer >= 1")
    if args.panel_steps_per_frame is not None and args.panel_steps_per_frame < 1:
        _usage_error(f"--panel-steps-per-frame = {args.panel_steps_per_frame}: must be an integer >= 1")
    scene, params = scene_from_args(args)
    _note_if_compiling()
    from .panel import run_panel
    return run_panel(frames=args.frames, screenshot=args.screenshot, params=params,
                     steps_per_frame=args.panel_steps_per_frame, report=args.report_fps, scene=scene)
