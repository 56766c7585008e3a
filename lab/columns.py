"""Frames buffered as columns: many frames of an entity sent to Rerun in one `send_columns` call.

Contract. `FrameColumns(rec)` buffers for a RecordingStream. `add(entity, columns_of, frame, time, key=None,
**fields)` appends one frame's batch of `entity`: `fields` are arrays with one row per instance (the same number
of rows each), `columns_of` the archetype's `columns` (rr.Points2D.columns, rr.Scalars.columns, ...) that turns
the fields, concatenated over the frames, into component columns; `key` (default the entity) tells apart two
archetypes logged to one entity. `flush()` sends each buffer as one call on the timelines `frame` (sequence) and
`sim_time` (seconds) and empties them, the keys named in `last` after all others (so a file cut between two
sends has a frame's marker only if its other parts are there); `nbytes` is what the buffers hold, `frames` how many frames the fullest
holds. Why: one `log` call costs tens of microseconds of Python whatever it carries, which at 1,000 particles is
more than a whole frame's steps; a column of ten frames costs about what one frame did.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import rerun as rr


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

    def flush(self):
        order = sorted(self._buffers, key=lambda key: key in self._last)  # stable: the rest keep their order
        for entity, columns_of, frames, times, store, rows in (self._buffers[key] for key in order):
            if not frames:
                continue
            joined = {name: np.concatenate(parts) for name, parts in store.items()}
            if columns_of == rr.AnyValues.columns:  # AnyValues converts numpy element by element: 700x slower
                joined = {name: pa.array(values) for name, values in joined.items()}
            columns = columns_of(**joined).partition(rows)
            self.rec.send_columns(entity, indexes=[rr.TimeColumn("frame", sequence=frames),
                                                   rr.TimeColumn("sim_time", duration=times)], columns=columns)
            frames.clear()
            times.clear()
            rows.clear()
            for parts in store.values():
                parts.clear()
        self.nbytes = 0
