"""A run's full state inside a recording: keyframes and step counts, read back with Rerun's own reader to continue.

Contract.
- `StateLog(rec, columns)` follows one recording. `log(sim)` logs, at the current frame, `state/steps` (AnyValues
  `steps`: the run's step count) and, at a keyframe, the whole state of `sim` (its `capture()`, sim.snapshot) in
  full precision: `state/particles` (AnyValues `pos`, `vel`, `force`: float64, flattened x0 y0 x1 y1 ...),
  `state/run` (AnyValues `meta`: the snapshot's JSON, with the small arrays in it), and `state/list` (the
  neighbour list's slot order and build positions) when the list was rebuilt since the last keyframe. A frame is
  a keyframe at the first logged frame, then every KEY_EVERY logged frames or more, so that KEY_SECONDS of the
  run (wall time) lie between two (at most KEY_MAX frames; at 1k particles keyframes every 50 frames cost 1.5%
  of the stepping), and whenever something other than stepping changed the run since the last logged frame: its
  params, the picked particle or the drag target, an edit through the API (`Simulation.edits`: a live edit, pick, drag, release, reverse, assigning pos or vel, restart,
  restore), a step call that began with a changed state (`Simulation.changes`: also a write into the arrays in
  place), or a change not yet stepped (`Simulation.changed_since_step`). Between two
  keyframes the run is therefore nothing but its steps: the frames in between are the keyframe's state stepped
  on, which the physics does bit for bit (a full state at every frame was 5.7 times the bytes of the rest of a
  10k-particle frame). `close(sim)` makes the last logged frame a keyframe when the run is still as it was
  logged. Given positions a run started from (what restart goes back to) are logged once,
  static, as `state/initial` (`log_initial`).
- `read_state(path, frame)` reads the keyframe at or before `frame` back through Rerun's catalog server and its
  DataFusion reader (latest-at, so the list in force comes with it), steps it on through the logged frames up to
  `frame` (one call per logged frame, as the run made them) and returns a `RunState` that continues the run bit
  for bit. A frame that was not logged (a budgeted recording skips frames) raises `MissingFrame` naming the
  nearest logged frames; a recording without state, or not a recording, raises `SnapshotError` (a ValueError)
  naming the file. (A budgeted recording that skipped frames is stepped on in one call per logged frame, not per
  frame: the positions come out the same, the wall-pressure window and the ledger's last bits may not.) The
  state's `extra` names the recording and frame (`resumed_from`) and the run's steps per frame there
  (`steps_per_frame(steps, frame)`, from the logged step counts), which `run --from` goes on with unless told.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import pathlib
import time

import numpy as np
import pyarrow as pa
import rerun as rr

from sim.snapshot import RunState, SnapshotError, from_parts, to_parts

LARGE = ("pos", "vel", "force")        # at keyframes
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


KEY_SECONDS = 1.0  # ...and at least this long of the run between two (a run continued from a frame steps on at
KEY_MAX = 1000     # most about this long from its keyframe), but never more than this many frames apart
KEY_EVERY = 50  # logged frames between keyframes (more often where the run changed otherwise than by stepping); a
# keyframe holds about 6 frames of particles (72 bytes a particle against 12), so they add about a tenth


COMMIT_KEYS = ("state/run",)  # sent last of a flush (lab.columns): a keyframe's marker follows its other parts


class StateLog:
    def __init__(self, rec, columns):
        self.rec = rec
        self.columns = columns
        self._since_key = None   # logged frames since the last keyframe (None: none yet)
        self._key_at = 0.0       # when the last keyframe was logged (perf_counter)
        self._last = None        # (params, picked, target, changes) at the last logged frame
        self._rebuilds = None    # the list's rebuild count at the last keyframe
        self._last_logged = None  # (frame, steps) of the last logged frame

    def log(self, sim) -> bool:
        """See the module docstring; returns whether the frame was a keyframe."""
        now = (sim.params, sim.picked, sim.target, sim.changes, sim.edits)
        # A write between the step and this log (not stepped on yet) is caught by changed_since_step.
        since = -1 if self._since_key is None else self._since_key
        key = (since < 0 or (since + 1 >= KEY_EVERY and (time.perf_counter() - self._key_at >= KEY_SECONDS
                                                         or since + 1 >= KEY_MAX))
               or now != self._last or sim.changed_since_step)
        self._last = now
        self._last_logged = (sim.frame, sim.steps)
        self.columns.add_list("state/steps", rr.AnyValues.columns, sim.frame, sim.time, "steps", [sim.steps])
        if not key:
            self._since_key += 1
            return False
        self._keyframe(sim)
        return True

    def close(self, sim):
        """At the end of the recording: the last logged frame becomes a keyframe too if `sim` is still as it was
        logged (nothing stepped or changed since), so a run continued from a recording's end needs no stepping."""
        unchanged = (self._last_logged == (sim.frame, sim.steps) and not sim.changed_since_step
                     and self._last == (sim.params, sim.picked, sim.target, sim.changes, sim.edits))
        if self._since_key and unchanged:
            self.rec.set_time("frame", sequence=sim.frame)
            self.rec.set_time("sim_time", duration=sim.time)
            self._keyframe(sim)

    def _keyframe(self, sim):
        self._since_key = 0
        self._key_at = time.perf_counter()
        arrays, meta = to_parts(sim.capture())
        meta["small"] = {name: arrays[name].tolist() for name in ("damping", "impulses")}
        self.columns.add("state/particles", rr.AnyValues.columns, sim.frame, sim.time,
                         **{name: np.ravel(arrays[name]) for name in LARGE})
        self.columns.add("state/run", rr.AnyValues.columns, sim.frame, sim.time, meta=np.array([json.dumps(meta)]))
        rebuilds = meta["list_status"][1] if meta["list_status"] else 0
        if "order" in arrays and rebuilds != self._rebuilds:
            # As columns with the rest of the keyframe (not `log`, whose batcher may hold it back past the
            # frames' own chunks), sent before the keyframe's marker (`state/run`, COMMIT_KEYS): a file cut by a
            # kill has a keyframe's marker only if its parts reached the disk.
            for name, dtype in (("order", np.int64), ("ref_pos", np.float64)):
                self.columns.add("state/list", rr.AnyValues.columns, sim.frame, sim.time, key=f"state/list:{name}",
                                 **{name: _flat(arrays[name], dtype)})
        self._rebuilds = rebuilds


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
        raise FileNotFoundError(errno.ENOENT, "no such recording", str(path))
    return path


def _serve(path):
    """Rerun's catalog server over the one recording (a file it cannot read is our message: the CLI sets
    RUST_LOG=off so the server's own warning does not add a line)."""
    return rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]})


def _logged(dataset) -> dict[int, int]:
    """Logged frame -> the run's step count there (from `state/steps`)."""
    table = dataset.filter_contents(["/state/steps"]).reader(index="frame").to_arrow_table()
    steps = _column("steps", "steps")
    if steps not in table.column_names:
        return {}
    return {f: s[0] for f, s in zip(table.column("frame").to_pylist(), table.column(steps).to_pylist()) if s}


def _keyframes(dataset) -> list[int]:
    table = dataset.filter_contents(["/state/run"]).reader(index="frame").to_arrow_table()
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
        # Its first line speaks of its own tables ("Index 'frame' does not exist in the dataset" for a file
        # that is no recording at all): Rerun's verifier says what is wrong with the file, where it finds it
        from .repair import verify
        first = verify(path) or (str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
        raise SnapshotError(f"{path}: not a readable recording ({first})") from None


def logged_frames(path) -> list[int]:
    """The frames of the recording at `path` a run can continue from."""
    path = _checked(path)
    return sorted(_opened(path, _logged))


def steps_per_frame(steps: dict[int, int], frame: int) -> int | None:
    """The run's steps per frame at logged `frame`, from the step counts of the logged frames beside it (the one
    before, else the one after; a budget may have left frames out between them): None where they do not divide
    evenly or there is no other frame (a panel's run may change its cadence, or step back)."""
    frames = sorted(steps)
    i = frames.index(frame)
    if len(frames) < 2:
        return None
    a, b = (frames[i - 1], frame) if i > 0 else (frame, frames[i + 1])
    gained = steps[b] - steps[a]
    return gained // (b - a) if gained > 0 and gained % (b - a) == 0 else None


def read_state(path, frame: int) -> RunState:
    """See the module docstring."""
    path = _checked(path)

    def query(dataset):
        steps = _logged(dataset)
        frames = sorted(steps)
        keys = [k for k in _keyframes(dataset) if k <= frame]
        if not frames or not keys:
            raise SnapshotError(f"{path}: the recording holds no run state (recorded before particle-lab logged "
                                f"it, or without it)")
        if frame not in frames:
            before = [f for f in frames if f < frame]
            after = [f for f in frames if f > frame]
            near = ", ".join(str(f) for f in ([before[-1]] if before else []) + ([after[0]] if after else []))
            raise MissingFrame(f"{path}: frame {frame} was not logged (the recording skipped it, or the run "
                               f"ended before it); nearest logged: {near}")
        row = dataset.filter_contents(["/state/**"]).reader(
            index="frame", fill_latest_at=True, using_index_values=np.array([keys[-1]], np.int64)).to_arrow_table()
        static = dataset.filter_contents(["/state/initial"]).reader(index=None).to_arrow_table()
        return (row, static, keys[-1], [(f, steps[f]) for f in frames if keys[-1] <= f <= frame],
                steps_per_frame(steps, frame))

    row, static, key, path_to, cadence = _opened(path, query)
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
    if cadence is not None:
        meta["extra"]["steps_per_frame"] = cadence
    state = from_parts(arrays, meta, f"{path} (frame {key})")
    if key == frame:
        return state
    from sim import Simulation  # on from the keyframe, one call per logged frame, as the run made them
    sim = Simulation.from_state(state)
    for (_, before), (_, after) in zip(path_to, path_to[1:]):
        sim.step(after - before)
    sim.frame = frame
    return dataclasses.replace(sim.capture(), extra=state.extra)
