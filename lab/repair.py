"""`particle-lab repair FILE`: a cut recording (a killed run, a full disk) rewritten into a valid one.

Contract. `repair(path, out=None)` reads every message of `path` that can be decoded, up to where it was cut, and
writes them with Rerun's own tool (`rerun rrd merge --continue-on-error`: the chunks as logged, a footer and its
manifest written anew) to `out` (default: `path` without `.partial` when it ends so, else `<stem>.repaired.rrd`),
through a temporary sibling renamed into place, then checks the result with `rerun rrd verify` and counts its
frames with Rerun's catalog reader. Returns a `Repaired` (the output, the frames that have particles, and the
frames a run can continue from). Raises RepairError (one line) for a missing input, an existing output, a file
with nothing readable, or a result Rerun does not accept. It runs Rerun's tools through
lab.viewer.viewer_executable (this environment's `rerun`, found without PATH).

What can be recovered: whatever reached the file. The recorder sends its frames at least every
FLUSH_SECONDS (lab.recorder: 2 s), and Rerun writes them soon after, so a SIGKILL loses at most the frames of the
last two seconds or so; a run continued from the repaired file starts from its last keyframe at or before the frame
asked for (lab.resume).
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
from typing import NamedTuple

from .recorder import PARTIAL_SUFFIX
from .viewer import viewer_executable


class RepairError(Exception):
    """A recording that cannot be repaired: one line."""


class Repaired(NamedTuple):
    path: pathlib.Path
    frames: list[int]       # frames with particles
    resumable: list[int]    # frames a run can continue from (lab.resume)


def default_output(path: pathlib.Path) -> pathlib.Path:
    if path.name.endswith(PARTIAL_SUFFIX):
        return path.with_name(path.name[: -len(PARTIAL_SUFFIX)])
    return path.with_name(path.stem + ".repaired.rrd")


RRD_MAGIC = b"RRF2"  # the first bytes of every .rrd Rerun 0.41 writes (its decoder's "FourCC header")


def header_problem(path) -> str | None:
    """None if `path` starts as a recording does (RRD_MAGIC), else why not, in a few words."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(RRD_MAGIC))
    except OSError as e:
        return e.strerror or str(e)
    if head != RRD_MAGIC:
        return f"not an RRD file: it does not start with Rerun's header {RRD_MAGIC.decode()!r}"
    return None


def verify(path) -> str | None:
    """None if Rerun reads `path` as a valid recording, else its first error line. (`rerun rrd verify` accepts
    a file too short to hold a message as an empty stream: such a file is refused here by its header.)"""
    problem = header_problem(path)
    if problem:
        return problem
    r = subprocess.run([viewer_executable(), "rrd", "verify", os.path.abspath(path)], capture_output=True,
                       text=True, env=dict(os.environ, RUST_LOG="error"))
    if r.returncode == 0:
        return None
    lines = [line.strip() for line in (r.stderr + r.stdout).splitlines() if line.strip()]
    return lines[0] if lines else f"rerun rrd verify exited with {r.returncode}"


def frames_with_particles(path) -> list[int]:
    from .resume import _opened

    def query(dataset):
        table = dataset.filter_contents(["/world/particles"]).reader(index="frame").to_arrow_table()
        return sorted(set(table.column("frame").to_pylist()))
    return _opened(pathlib.Path(path), query)


def repair(path, out=None) -> Repaired:
    path = pathlib.Path(path)
    if not path.is_file():
        raise RepairError(f"{path}: no such file")
    problem = header_problem(path)  # (Rerun's merge makes an empty recording of any file at all)
    if problem:
        raise RepairError(f"{path}: nothing to repair ({problem})")
    out = pathlib.Path(out) if out else default_output(path)
    if out.exists():
        raise RepairError(f"{out}: exists; give another --out (repair never overwrites)")
    tmp = out.with_name(f".{out.name}.repairing")
    r = subprocess.run([viewer_executable(), "rrd", "merge", "--continue-on-error", "-o", os.path.abspath(tmp),
                        os.path.abspath(path)], capture_output=True, text=True, env=dict(os.environ, RUST_LOG="error"))
    try:
        if r.returncode != 0 or not tmp.exists():
            first = next((line for line in r.stderr.splitlines() if line.strip()), f"exit code {r.returncode}")
            raise RepairError(f"{path}: nothing readable to repair ({first.strip()})")
        problem = verify(tmp)
        if problem:
            raise RepairError(f"{path}: the rewritten recording does not verify ({problem})")
        from sim.snapshot import SnapshotError
        try:
            frames = frames_with_particles(tmp)
            from .resume import logged_frames
            resumable = logged_frames(tmp)
        except SnapshotError as e:
            raise RepairError(str(e).replace(str(tmp), str(path))) from None
        if not frames:
            raise RepairError(f"{path}: no complete frame could be read (is it a particle-lab recording?)")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return Repaired(out, frames, resumable)


def cmd_repair(args) -> int:
    from .cli import EXIT_USAGE
    try:
        done = repair(args.file, args.out)
    except (RepairError, OSError) as e:
        sys.stderr.write(f"particle-lab: error: {e.strerror if isinstance(e, OSError) and e.strerror else e}\n")
        return EXIT_USAGE
    span = f"frames {done.frames[0]}-{done.frames[-1]}"
    print(f"repaired {args.file} -> {done.path}: {len(done.frames)} frames ({span}); a run can continue from "
          f"{len(done.resumable)} of them")
    return 0
