"""Snapshots: the whole state of a run, to continue it later bit for bit, in memory or in a small versioned file.

Contract.
- `RunState` is what `Simulation.capture()` returns and `Simulation.restore()` / `Simulation.from_state()` take:
  the engine's part (`sim.engine.EngineState`: positions, velocities, the force and spring damping carried into
  the next step, the neighbour list's slot order and build positions) and the run's: params, the requested force
  path, time, frame, steps, the picked particle and the drag target, the ledger, the heat bath's generator state,
  the wall-pressure window (its calls and their running sums, as summed), the last call's statistics and, for a
  run started from given positions, those positions (what `restart` goes back to); and whether the force is
  current (`EngineState.force_current`: after a live edit, a pick or a write into the state the next call
  recomputes it, and the restored run's does too). Restoring one and stepping M gives the same bits as stepping
  M from where it was captured (on a machine with the same numba thread count).
- `to_parts(state)` splits it into named numpy arrays and a JSON-able dict, `from_parts(arrays, meta, source)`
  joins them again and checks them; the file and the recording (lab.recorder) both store these parts.
- `write(path, state)` writes an `.npz` archive (uncompressed: a million particles save in well under a second)
  of the arrays plus `meta.json`, to a temporary sibling renamed into place, so a file is complete or absent;
  a folder or a recording's name (`unfit_path`) is refused with a ValueError before anything is written.
  `read(path)` raises `SnapshotError` (a ValueError) naming the file and what is wrong: not an archive or cut
  short, not a particle-lab snapshot, written by a newer version, a missing or misshapen array.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import zipfile
from dataclasses import dataclass, field

import numpy as np

from .engine import EngineState

FORMAT = "particle-lab-snapshot"
VERSION = 1


class SnapshotError(ValueError):
    """A snapshot that cannot be read: the message names the file and the reason."""


@dataclass(frozen=True)
class RunState:
    engine: EngineState
    params: dict                      # Params.to_dict()
    force_path: str                   # as requested ("auto", "brute", ...)
    time: float
    frame: int
    steps: int
    picked: int | None
    target: tuple[float, float]
    ledger: dict                      # Ledger's fields
    rng: dict                         # numpy bit generator state of the heat bath
    impulses: np.ndarray              # (k, 2): (simulated seconds, wall impulse) of the calls in the wall window
    last_step: dict                   # StepStats of the last call, by field
    window: tuple[float, float] = (0.0, 0.0)  # the running sums over `impulses` (kept as summed: same bits)
    initial: tuple[np.ndarray, np.ndarray] | None = None  # given initial positions and velocities
    extra: dict = field(default_factory=dict)              # what a writer adds (e.g. the recording it came from)

    @property
    def n(self) -> int:
        return self.engine.pos.shape[0]

    @property
    def nbytes(self) -> int:
        """Memory its own arrays hold (what a ring buffer of states counts; the initial positions are the run's,
        shared by every capture of it)."""
        owned = [getattr(self.engine, name) for name in _ENGINE_ARRAYS] + [self.impulses]
        return sum(a.nbytes for a in owned if a is not None)


_ENGINE_ARRAYS = ("pos", "vel", "force", "damping", "order", "ref_pos")


def to_parts(state: RunState) -> tuple[dict, dict]:
    """The arrays and the JSON-able rest of `state` (see module)."""
    arrays = {name: getattr(state.engine, name) for name in _ENGINE_ARRAYS if getattr(state.engine, name) is not None}
    arrays["impulses"] = np.asarray(state.impulses, np.float64).reshape(-1, 2)
    if state.initial is not None:
        arrays["initial_pos"], arrays["initial_vel"] = state.initial
    meta = dict(format=FORMAT, version=VERSION, n=state.n, params=state.params, force_path=state.force_path,
                time=state.time, frame=state.frame, steps=state.steps, picked=state.picked,
                target=list(state.target), ledger=state.ledger, rng=state.rng, last_step=state.last_step,
                list_status=list(state.engine.list_status), force_current=bool(state.engine.force_current),
                window=list(state.window), extra=state.extra)
    return arrays, meta


def from_parts(arrays: dict, meta: dict, source: str = "snapshot") -> RunState:
    """The RunState of `to_parts`' output; raises SnapshotError naming `source` if the parts do not fit."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise SnapshotError(f"{source}: not a particle-lab snapshot")
    version = meta.get("version")
    if not isinstance(version, int) or version < 1:
        raise SnapshotError(f"{source}: snapshot version {version!r} is not a version")
    if version > VERSION:
        raise SnapshotError(f"{source}: written by a newer particle-lab (snapshot version {version}; this one "
                            f"reads up to {VERSION})")
    missing = [k for k in ("n", "params", "force_path", "time", "frame", "steps", "picked", "target", "ledger",
                           "rng", "last_step", "list_status") if k not in meta]
    missing += [k for k in ("pos", "vel", "force", "damping", "impulses") if k not in arrays]
    if missing:
        raise SnapshotError(f"{source}: incomplete snapshot (missing {', '.join(missing)})")
    n = meta["n"]
    shapes = dict(pos=(n, 2), vel=(n, 2), force=(n, 2), damping=(2, 2), order=(n,), ref_pos=(n, 2),
                  initial_pos=None, initial_vel=None)
    for name, shape in shapes.items():
        if name in arrays and shape is not None and np.shape(arrays[name]) != shape:
            raise SnapshotError(f"{source}: {name} has shape {np.shape(arrays[name])}, expected {shape}")
    if ("order" in arrays) != ("ref_pos" in arrays) or ("initial_pos" in arrays) != ("initial_vel" in arrays):
        raise SnapshotError(f"{source}: incomplete snapshot (arrays missing their pair)")
    if "order" in arrays and sorted(np.asarray(arrays["order"]).tolist()) != list(range(n)):
        raise SnapshotError(f"{source}: order is not a permutation of the {n} particles")
    f64 = lambda name: np.array(arrays[name], np.float64)
    impulses = f64("impulses")
    if impulses.size % 2:
        raise SnapshotError(f"{source}: impulses has {impulses.size} values, expected pairs")
    impulses = impulses.reshape(-1, 2)
    window = meta.get("window", (float(impulses[:, 0].sum()), float(impulses[:, 1].sum())))
    if len(window) != 2:
        raise SnapshotError(f"{source}: window must be two numbers, got {window!r}")
    window = (float(window[0]), float(window[1]))
    engine = EngineState(f64("pos"), f64("vel"), f64("force"), f64("damping"),
                         np.array(arrays["order"], np.int64) if "order" in arrays else None,
                         f64("ref_pos") if "ref_pos" in arrays else None, tuple(int(v) for v in meta["list_status"]),
                         bool(meta.get("force_current", False)))
    initial = (f64("initial_pos"), f64("initial_vel")) if "initial_pos" in arrays else None
    return RunState(engine, dict(meta["params"]), str(meta["force_path"]), float(meta["time"]), int(meta["frame"]),
                    int(meta["steps"]), None if meta["picked"] is None else int(meta["picked"]),
                    (float(meta["target"][0]), float(meta["target"][1])), dict(meta["ledger"]), meta["rng"],
                    impulses, dict(meta["last_step"]), window, initial, dict(meta.get("extra", {})))


RECORDING_SUFFIXES = (".rrd", ".rrd.partial")


def unfit_path(path) -> str | None:
    """Why a snapshot cannot go to `path`, said before anything is written, or None: a folder, or a recording's
    name (a Save after loading a recording's frame would write the snapshot over the recording)."""
    text = os.fspath(path)
    name = pathlib.Path(text).name
    if text.endswith(("/", os.sep)) or os.path.isdir(text) or not name or name in (".", ".."):
        return "a folder; give the snapshot's file name (e.g. run.npz)"
    if name.endswith(RECORDING_SUFFIXES):
        return "a recording's name; a snapshot is an .npz file (e.g. run.npz)"
    return None


def write(path, state: RunState) -> pathlib.Path:
    """Write `state` to `path` (see module); returns the path. A path `unfit_path` refuses raises ValueError."""
    problem = unfit_path(path)
    if problem:
        raise ValueError(f"{os.fspath(path)}: {problem}")
    path = pathlib.Path(path)
    arrays, meta = to_parts(state)
    buffer = io.BytesIO()
    np.savez(buffer, meta_json=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(buffer.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read(path) -> RunState:
    """The RunState in `path`; SnapshotError (see module) if it cannot be one. A missing file raises
    FileNotFoundError."""
    path = pathlib.Path(path)
    data = path.read_bytes()
    if not data.startswith(b"PK"):
        raise SnapshotError(f"{path}: not a particle-lab snapshot (not an .npz archive)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            if "meta_json" not in npz.files:
                raise SnapshotError(f"{path}: not a particle-lab snapshot (no meta.json)")
            meta = json.loads(npz["meta_json"].tobytes().decode())
            arrays = {name: npz[name] for name in npz.files if name != "meta_json"}
    except SnapshotError:
        raise
    except (zipfile.BadZipFile, EOFError, ValueError, KeyError, OSError, UnicodeDecodeError) as e:
        raise SnapshotError(f"{path}: damaged or cut short (the archive does not read: {e})") from None
    return from_parts(arrays, meta, str(path))
