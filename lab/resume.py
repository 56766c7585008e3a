"""A run's full state inside a recording: logged with the frames, read back with Rerun's own reader to continue.

Contract.
- `log_state(rec, sim, previous_rebuilds)` logs, at the current frame, the whole state of `sim` (its
  `capture()`, sim.snapshot) in full precision: `state/particles` (AnyValues `pos`, `vel`, `force`: float64,
  flattened x0 y0 x1 y1 ...), `state/run` (AnyValues `meta`: the snapshot's JSON, with the small arrays in it),
  and `state/list` (the neighbour list's slot order and build positions) only when the list was rebuilt since
  the last logged state (`previous_rebuilds`, None for the first), since it changes far less often than the
  frames. Given positions a run started from (what restart goes back to) are logged once, static, as
  `state/initial`. Returns the list's rebuild count, for the next call.
- `read_state(path, frame)` reads that state back through Rerun's catalog server and its DataFusion reader
  (latest-at, so the list in force at `frame` comes with it) and returns a `RunState` that continues the run bit
  for bit (`Simulation.from_state`). A frame that was not logged (a budgeted recording skips frames) raises
  `MissingFrame` naming the nearest logged frames; a recording without state, or not a recording, raises
  `SnapshotError` (a ValueError) naming the file.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pyarrow as pa
import rerun as rr

from sim.snapshot import RunState, SnapshotError, from_parts, to_parts

LARGE = ("pos", "vel", "force")        # every logged frame
LIST = ("order", "ref_pos")            # when the list was rebuilt
INITIAL = ("initial_pos", "initial_vel")


class MissingFrame(SnapshotError):
    """The recording holds no state at the frame asked for."""


def _flat(a, dtype=np.float64):
    return pa.array(np.ascontiguousarray(a, dtype).ravel())


def log_initial(rec, sim):
    """The given initial positions of a run that has them, once and static."""
    state = sim.capture()
    if state.initial is not None:
        rec.log("state/initial", rr.AnyValues(initial_pos=_flat(state.initial[0]),
                                              initial_vel=_flat(state.initial[1])), static=True)


def log_state(rec, sim, previous_rebuilds: int | None) -> int:
    """See the module docstring."""
    arrays, meta = to_parts(sim.capture())
    meta["small"] = {name: arrays[name].tolist() for name in ("damping", "impulses")}
    rec.log("state/particles", rr.AnyValues(**{name: _flat(arrays[name]) for name in LARGE}))
    rec.log("state/run", rr.AnyValues(meta=pa.array([json.dumps(meta)], pa.string())))
    rebuilds = meta["list_status"][1] if meta["list_status"] else 0
    if "order" in arrays and rebuilds != previous_rebuilds:
        rec.log("state/list", rr.AnyValues(order=_flat(arrays["order"], np.int64), ref_pos=_flat(arrays["ref_pos"])))
    return rebuilds


def _column(entity, component):
    return f"/state/{entity}:{component}"


def _values(table, column, dtype):
    """The list in `column` of the table's first row, as a numpy array (no Python floats in between)."""
    cell = table.column(column)[0]
    if not cell.is_valid:
        raise KeyError(column)
    return cell.values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)


def _checked(path) -> pathlib.Path:
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    return path


def _serve(path):
    """Rerun's catalog server over the one recording (a file it cannot read is our message: the CLI sets
    RUST_LOG=error so the server's own warning does not add a line)."""
    return rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]})


def _logged(dataset) -> list[int]:
    selection = dataset.filter_contents(["/state/run"])
    table = selection.reader(index="frame").to_arrow_table()
    meta = _column("run", "meta")
    if meta not in table.column_names:
        return []
    return sorted(f for f, m in zip(table.column("frame").to_pylist(), table.column(meta).to_pylist()) if m)


def _opened(path, action):
    """`action(dataset)` with the recording served; a file Rerun cannot read is a SnapshotError naming it."""
    try:
        with _serve(path) as server:
            client = server.client()  # client and dataset must stay alive while the query runs
            return action(client.get_dataset("run"))
    except SnapshotError:
        raise
    except Exception as exc:  # the catalog's errors are of its own kinds (DataFusion, FFI, runtime)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SnapshotError(f"{path}: not a readable recording ({first})") from None


def logged_frames(path) -> list[int]:
    """The frames of the recording at `path` that carry a full state."""
    path = _checked(path)
    return _opened(path, _logged)


def read_state(path, frame: int) -> RunState:
    """See the module docstring."""
    path = _checked(path)

    def query(dataset):
        frames = _logged(dataset)
        if not frames:
            raise SnapshotError(f"{path}: the recording holds no run state (recorded before particle-lab logged "
                                f"it, or without it)")
        if frame not in frames:
            before = [f for f in frames if f < frame]
            after = [f for f in frames if f > frame]
            near = ", ".join(str(f) for f in ([before[-1]] if before else []) + ([after[0]] if after else []))
            raise MissingFrame(f"{path}: frame {frame} was not logged (the recording skipped it, or the run "
                               f"ended before it); nearest logged: {near}")
        row = dataset.filter_contents(["/state/**"]).reader(
            index="frame", fill_latest_at=True, using_index_values=np.array([frame], np.int64)).to_arrow_table()
        static = dataset.filter_contents(["/state/initial"]).reader(index=None).to_arrow_table()
        return row, static

    row, static = _opened(path, query)
    try:
        meta = json.loads(row.column(_column("run", "meta"))[0].values[0].as_py())
        arrays = {name: _values(row, _column("particles", name), np.float64).reshape(-1, 2) for name in LARGE}
        for name, value in meta.pop("small").items():
            arrays[name] = np.array(value, np.float64).reshape(-1, 2)
        if meta["list_status"]:
            arrays["order"] = _values(row, _column("list", "order"), np.int64)
            arrays["ref_pos"] = _values(row, _column("list", "ref_pos"), np.float64).reshape(-1, 2)
        if static.num_rows:
            for name in INITIAL:
                arrays[name] = _values(static, _column("initial", name), np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise SnapshotError(f"{path}: frame {frame}: incomplete state in the recording ({exc})") from None
    meta.setdefault("extra", {})["resumed_from"] = f"{path}#frame={frame}"
    return from_parts(arrays, meta, f"{path} (frame {frame})")
