"""Frames buffered as columns: many frames of an entity sent to Rerun in one `send_columns` call.

Contract. `FrameColumns(rec)` buffers for a RecordingStream. `add(entity, columns_of, frame, time, key=None,
**fields)` appends one frame's batch of `entity`: `fields` are arrays with one row per instance (the same number
of rows each), `columns_of` the archetype's `columns` (rr.Points2D.columns, rr.Scalars.columns, ...) that turns
the fields, concatenated over the frames, into component columns; `key` (default the entity) tells apart two
archetypes logged to one entity. `flush()` sends each buffer as one call on the timelines `frame` (sequence) and
`sim_time` (seconds) and empties them, the keys named in `last` after all others (so a file cut between two
sends has a frame's marker only if its other parts are there); `nbytes` is what the buffers hold, `frames` how
many frames the fullest holds; `add_list` is the quick form for a few numbers. `component_columns` builds the
columns as arrow arrays of the components' own types where it can (Rerun's archetypes' `columns` check element by
element), sharing the numpy arrays' memory. `frame_sends(entity, frames, times, columns_of, fields, lengths)`
builds a batch of frames as `send_columns` calls of about SEND_BYTES each (a frame larger than that alone) and
`send_all(rec, sends)` makes them; every sender here goes through them, so a flush of several senders (whose
`sends()` build what their `flush()` would send, and empty them) builds every call before the first goes to
Rerun. Why: one `log` call costs tens of microseconds of Python
whatever it carries, which at 1,000 particles is more than a whole frame's steps; a column of many frames costs
about what one frame did. And Rerun's file writer encodes a large call at several times the cost per byte of a
small one (10k particles' positions and colours, 250 frames in one call: 437-457 us a frame of its CPU time; in
calls of 16 frames, 2 MB: 102-104; of 8 frames, 1 MB: 96-106; 100k particles, 26 frames in one call: 4.8 ms a
frame, one frame a call: 1.1 ms), on the cores the steps use.
"""

from __future__ import annotations

import itertools

import numpy as np
import pyarrow as pa
import rerun as rr


# The archetypes' fields whose columns are built here from their arrow arrays: `Points2D.columns` and the like
# validate element by element (3 ms for 27 frames of 7 scalars, 4 ms for 27 frames of 10k points), and even their
# component batches check and convert (at 1k particles the slabs' sends took 4-7 us a frame more of CPU time
# through them, in one process beside this path); the same descriptors, the same arrow types, the numpy arrays
# shared, not copied.
_DIRECT = {
    rr.Scalars.columns: {"scalars": (rr.Scalars.descriptor_scalars(), rr.components.ScalarBatch._ARROW_DATATYPE)},
    rr.Points2D.columns: {
        "positions": (rr.Points2D.descriptor_positions(), rr.components.Position2DBatch._ARROW_DATATYPE),
        "class_ids": (rr.Points2D.descriptor_class_ids(), rr.components.ClassIdBatch._ARROW_DATATYPE)},
    rr.Arrows2D.columns: {
        "origins": (rr.Arrows2D.descriptor_origins(), rr.components.Position2DBatch._ARROW_DATATYPE),
        "vectors": (rr.Arrows2D.descriptor_vectors(), rr.components.Vector2DBatch._ARROW_DATATYPE)},
}


class _Arrays:
    """A column Rerun's `send_columns` takes (its ComponentColumn and TimeColumnLike protocols: a name or a
    descriptor, and the arrow array) built here from numpy arrays without Rerun's checks."""

    __slots__ = ("name", "array")

    def __init__(self, name, array):
        self.name = name
        self.array = array

    def component_descriptor(self):
        return self.name

    def timeline_name(self):
        return self.name

    def as_arrow_array(self):
        return self.array


def _primitive(arrow_type, values: np.ndarray) -> pa.Array:
    """A flat numpy array as an arrow array of a primitive type, on the same memory where the dtype matches (a
    wrapped buffer: pa.array took 8 us for 40 durations, this 1.6); durations are given as int64 nanoseconds."""
    dtype = np.int64 if pa.types.is_duration(arrow_type) else arrow_type.to_pandas_dtype()
    values = np.ascontiguousarray(values, dtype=dtype)
    return pa.Array.from_buffers(arrow_type, len(values), [None, pa.py_buffer(values)])


def _arrow_values(arrow_type, values: np.ndarray) -> pa.Array:
    """`values` (numpy, one row per instance) as an arrow array of the component's own type, sharing the memory
    where the dtype is the type's (a fixed-size list of two float32 from an (n, 2) float32 array)."""
    if pa.types.is_fixed_size_list(arrow_type):
        width = arrow_type.list_size
        flat = np.reshape(values, -1)
        if flat.size != width * len(values):
            raise ValueError(f"{arrow_type}: rows of {width} values expected, got shape {np.shape(values)}")
        return pa.FixedSizeListArray.from_arrays(_primitive(arrow_type.value_type, flat), type=arrow_type)
    return _primitive(arrow_type, np.reshape(values, -1))


def component_columns(columns_of, fields: dict, lengths) -> list:
    """The columns of `fields` (arrays, one row per instance, concatenated over the frames) cut into frames of
    `lengths` rows, as `columns_of(**fields).partition(lengths)` makes them."""
    direct = _DIRECT.get(columns_of)
    if direct is None or not set(fields) <= set(direct):
        if columns_of == rr.AnyValues.columns:  # AnyValues converts numpy element by element: 700x slower
            fields = {name: pa.array(values) for name, values in fields.items()}
        return columns_of(**fields).partition(lengths)
    offsets = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(lengths, out=offsets[1:])
    offsets = _primitive(pa.int32(), offsets)
    return [_Arrays(direct[name][0], pa.ListArray.from_arrays(offsets, _arrow_values(direct[name][1], values)))
            for name, values in fields.items()]


SEND_BYTES = 1 << 20  # what one send_columns call carries, about: Rerun's writer is cheapest per byte from here down


def send_all(rec, sends):
    """Make the calls of `sends` (frame_sends'), in order. Why built first and sent after: a call's columns built right
    after the previous call into Rerun cost more than built together beforehand (16 calls like a 1k flush's: 2.5
    ms of the sending thread's CPU, 1.5 ms built first; the recorder's flushes, two recorders on one simulation,
    three runs at 1k: 15.7-16.8 us a frame against 20.7-22.9, one at 10k: 77 against 100)."""
    for entity, indexes, columns in sends:
        rec.send_columns(entity, indexes=indexes, columns=columns)


def frame_sends(entity: str, frames, times, columns_of, fields: dict, lengths) -> list:
    """The `send_columns` calls (entity, time columns, component columns) that send `fields` (arrays, one row per
    instance, concatenated over the frames of `lengths` rows each) of `entity` at `frames` and `times` (one frame
    at least), in consecutive runs of frames of about SEND_BYTES (a frame over that alone): built, not sent."""
    lengths = np.asarray(lengths, np.int64)
    offsets = np.zeros(len(lengths) + 1, np.int64)
    np.cumsum(lengths, out=offsets[1:])
    row_bytes = sum(a.nbytes // max(a.shape[0], 1) for a in fields.values())
    # A run ends where the bytes so far cross a multiple of SEND_BYTES
    runs = (offsets[1:] * row_bytes - 1) // SEND_BYTES
    cuts = [0, *(np.flatnonzero(np.diff(runs)) + 1).tolist(), len(lengths)]
    frames, nanos = _time_arrays(frames, times)
    sends = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        lo, hi = offsets[a], offsets[b]
        sends.append((entity, _time_columns(frames[a:b], nanos[a:b]), component_columns(
            columns_of, {name: values[lo:hi] for name, values in fields.items()}, lengths[a:b])))
    return sends


def _time_arrays(frames, times):
    """The frames (int64) and the times in nanoseconds (int64), rounded to the nanosecond as `set_time` does."""
    return np.asarray(frames, np.int64), np.round(np.asarray(times, np.float64) * 1e9).astype(np.int64)


def _time_columns(frames: np.ndarray, nanos: np.ndarray) -> list:
    return [_Arrays("frame", _primitive(pa.int64(), frames)), _Arrays("sim_time", _primitive(_NANOS, nanos))]


_NANOS = pa.duration("ns")


class FrameColumns:
    def __init__(self, rec, last=()):
        self.rec = rec
        self._buffers: dict[str, tuple] = {}  # key -> (entity, columns_of, frames, times, {field: [arrays]}, rows)
        self._last = tuple(last)  # keys sent after all others (a commit marker: lab.resume's state/run)
        self.nbytes = 0

    @property
    def frames(self) -> int:
        return max((len(b[2]) for b in self._buffers.values()), default=0)

    def add(self, entity: str, columns_of, frame: int, time: float, key: str | None = None, **fields):
        key = key or entity
        arrays = {name: np.asarray(values) for name, values in fields.items()}
        lengths = {len(a) for a in arrays.values()}
        if len(lengths) != 1:  # checked before anything is kept: a refused frame leaves the buffers as they were
            raise ValueError(f"{entity}: fields of one frame must have the same number of rows, got {lengths}")
        buffer = self._buffers.get(key)
        if buffer is None:
            buffer = self._buffers[key] = (entity, columns_of, [], [], {name: [] for name in fields}, [])
        _, _, frames, times, store, rows = buffer
        frames.append(frame)
        times.append(time)
        for name, a in arrays.items():
            store[name].append(a)
            self.nbytes += a.nbytes
        rows.append(lengths.pop())

    def add_list(self, entity: str, columns_of, frame: int, time: float, field: str, values, key: str | None = None):
        """`add` of one field given as a short list of numbers (a frame's scalars, its step count), without the
        checks and conversions: a microsecond, where `add` costs ten."""
        key = key or entity
        buffer = self._buffers.get(key)
        if buffer is None:
            buffer = self._buffers[key] = (entity, columns_of, [], [], {field: []}, [])
        buffer[2].append(frame)
        buffer[3].append(time)
        buffer[4][field].append(values)
        buffer[5].append(len(values))
        self.nbytes += 8 * len(values)

    def flush(self):
        send_all(self.rec, self.sends())

    def sends(self) -> list:
        """What `flush` sends (lab.columns.send_all), built, the buffers emptied."""
        out = []
        order = sorted(self._buffers, key=lambda key: key in self._last)  # stable: the rest keep their order
        for entity, columns_of, frames, times, store, rows in (self._buffers[key] for key in order):
            if not frames:
                continue
            joined = {name: _joined(parts) for name, parts in store.items()}
            out += frame_sends(entity, frames, times, columns_of, joined, rows)
            frames.clear()
            times.clear()
            rows.clear()
            for parts in store.values():
                parts.clear()
        self.nbytes = 0
        return out


def _joined(parts) -> np.ndarray:
    """A field's parts, one a frame, as one array: those of `add_list` (lists of numbers) as one list first
    (numpy converted each list alone: 4 ms for a thousand frames' step counts, against 0.1)."""
    if all(type(part) is list for part in parts):
        return np.array(list(itertools.chain.from_iterable(parts)))
    return np.concatenate(parts)


class ScalarRows:
    """Frames of Scalars entities that come together every frame, one row each of a table kept between flushes.

    `ScalarRows(rec, layout)`: `layout` the entities and their widths, in order. `add(frame, time, values)` takes
    one frame's values, all entities' in layout order, flat (a tuple of numbers, kept as it is until the flush);
    `flush()` sends one `send_columns` call per entity and empties the rows. Why: six `add_list` calls a frame
    cost 30-60 us of Python at 1k particles, more than a tenth of the frame's stepping; one row costs a few (and
    a row kept as the caller's tuple less than one written into a numpy table: 9 us a frame at 1k particles while
    recording, for the conversion of 14 numbers)."""

    def __init__(self, rec, layout):
        self.rec = rec
        self.layout = tuple((entity, int(width)) for entity, width in layout)
        self.width = sum(width for _, width in self.layout)
        self.rows: list[tuple] = []
        self.frames: list[int] = []
        self.times: list[float] = []

    @property
    def nbytes(self) -> int:
        return self.width * 8 * len(self.frames)

    def add(self, frame: int, time: float, values):
        if len(values) != self.width:  # refused before anything is kept: a flush would fail on the whole table
            raise ValueError(f"a row of {len(values)} values, the layout needs {self.width}")
        self.rows.append(values)
        self.frames.append(frame)
        self.times.append(time)

    def flush(self):
        send_all(self.rec, self.sends())

    def sends(self) -> list:
        """What `flush` sends (lab.columns.send_all), built, the rows emptied."""
        k = len(self.frames)
        if k == 0:
            return []
        table = np.array(self.rows, np.float64)
        frames, times = np.array(self.frames, np.int64), np.array(self.times, np.float64)  # once, for all entities
        out, at = [], 0
        for entity, width in self.layout:
            values = np.ascontiguousarray(table[:, at:at + width]).reshape(-1)
            out += frame_sends(entity, frames, times, rr.Scalars.columns, {"scalars": values}, np.full(k, width))
            at += width
        self.rows, self.frames, self.times = [], [], []
        return out
