"""The Rerun recorder: every frame of a simulation as Rerun data, to a file, a spawned viewer or a running one.

Contract.
- `Recorder(sim, path=..., spawn=..., connect=...)` opens a recording with application id `particle_lab` and
  logs, once and static, the box, the obstacles, the run's parameters and a default blueprint (a 2D view of
  `world`, time series of the energy terms, the counters and the instruments, bar charts of the distributions).
- `log_frame(sim, fps=..., particle_steps_per_s=...)` logs the current frame on the timelines `frame` (sequence:
  `sim.frame`) and `sim_time` (seconds), one batch per entity, and only what changed where that is cheaper:
  `world/particles` (Points2D: positions and colours by speed or by partition cell, the picked one yellow, every
  frame, the colours as class ids of its static AnnotationContext, lab.palette.CLASS_COLORS; radii when the
  picked particle changes), `world/forces` (Arrows2D of the net force, scaled by r0^2/lambda and thinned to at
  most `max_arrows`), `world/partition` (LineStrips2D of the partition's lattice,
  cells of 2 r0, over the box and wherever the run's grid reaches: logged when that grows), `world/collisions`
  (Points2D at the contacts of the frame with `particle` and `obstacle` ids, an empty batch once after the last
  contact) with
  `world/collisions/normals` (Arrows2D), `world/drag` (the spring while a particle is dragged, cleared after),
  and `metrics/...` Scalars. The particles, forces and contacts are packed into preallocated slabs by compiled
  passes (lab.frame_slabs) and go to Rerun as columns (`send_columns`, lab.columns, in calls of about
  lab.columns.SEND_BYTES) whenever SLAB_BYTES of particles and forces are buffered; they, the contacts, the
  scalars and the state's per-frame parts when FLUSH_FRAMES frames or FLUSH_BYTES of the rest are buffered,
  after FLUSH_SECONDS of the run's own time (the wall time, less what `not_simulating()` gave to others;
  STREAM_SECONDS of wall time when streaming to a viewer), and on close (a frame's particles may go out before
  its other parts, never after: the state's commit marker comes last);
  `drain()` sends them now and waits until Rerun has written them (`drain(send=False)`: waits only for what was
  sent); the styling of the column entities (radii, colours) is logged once, static. The scalars:
  `metrics/energy` (the terms of ENERGY_TERMS, in that order; the heat bath's share is inside `ledger` and
  `total_plus_ledger`, like the other losses),
  `metrics/counters` (collisions, clamp hits), `metrics/speed/fps`, `metrics/speed/particle_steps_per_s`,
  `metrics/temperature` (T, energy units), `metrics/pressure` (virial and wall, named by SeriesLines; the wall
  figure is NaN before the first step), from `sim.frame_scalars()` (measure()'s numbers, the pair sums of the
  step call's last force pass: sim.simulation.pair_sums). At the first logged frame, then every
  INSTRUMENTS_EVERY-th (or more where they would cost over INSTRUMENTS_SHARE of the stepping, as timed from the
  second on: the first also loads their compiled code) and at the last one, on close (the frames are
  `instrument_frames`):
  `metrics/psi6`, and as BarCharts over their abscissae `distributions/speed` (the density of the thermal
  speeds, lab.instrument_plots.speed_plot) and `distributions/g_of_r` (g at r / r0 up to G_OF_R_RANGE r0, from
  at most G_OF_R_PARTICLES particles: a fixed random subset above that).
- With `full_state` (the default) the recording carries the run's whole state in full precision at keyframes
  and its step count at every logged frame (lab.resume: `state/steps`, `state/particles`, `state/run`,
  `state/list`, `state/initial`), so `particle-lab run --from FILE --frame K` continues the run from any logged
  frame bit for bit.
- `budget` (a fraction, default None = log every frame): when set, a frame is logged only if the time spent
  logging, this frame included (estimated by the mean of the frames after the first), stays under `budget`
  times the time spent simulating, so recording a run costs at most that (plus the first frame, always logged
  and not counted with the recording's start, and the second, which times a frame); the time spent logging
  counts what the threads Rerun started for the recording cost (they encode and write on the cores the steps
  use): the bytes logged times their CPU time a byte (lab.thread_time, `threads_seconds()`, as
  `writer_busy_seconds` reads it), and how much longer a frame's steps take after a logged frame than after one
  left out (their means; until AFTER_FRAMES of each are timed, one frame in TIMING_EVERY is left out to time
  them); `not_simulating()` leaves the time since the last frame out of the simulating time.
- `writer_busy_seconds()`: how much longer those threads are estimated to be busy with what was sent (the bytes
  of each send times their CPU time a byte, as read from the first batch of RATE_BATCH_BYTES on,
  WRITER_SECONDS_PER_BYTE before; 0 after a drain), so a caller that steps on every core can leave them one
  meanwhile (lab.session).
- `close()` flushes and closes; the recorder is a context manager, and `close()` is also what the CLI's
  SIGINT/SIGTERM handling calls, so a recording always ends at a complete frame and passes `rerun rrd verify`.
- Faults (`RecordingError`, one line each). A file is written to `<path>.partial` (`partial_path`) under an
  exclusive lock (a second writer to the same path is refused) and renamed to `path` by a successful `close()`
  (which replaces a file there, and does not wait for the disk: `_take_truncation_mark`);
  a folder (existing, or a name ending in `/`) gets `<timestamp>.rrd` inside; a path that is not a regular file
  (/dev/full), a name that is not UTF-8, or one the system refuses raises at start. Every HEALTH_SECONDS
  (unless the file grew since the last check), and on close, the recorder waits up to `flush_timeout`
  (FLUSH_TIMEOUT) for Rerun to take what was logged: a full disk, a write error or a viewer that is gone (or
  never listened) then stops the recording (`failure`, one line; the simulation is not affected), and a file
  is left as `<path>.partial`, which `particle-lab repair` makes valid. A file cut by a kill is also left as
  `.partial`: its name says it is not complete.
"""

from __future__ import annotations

import datetime
import fcntl
import functools
import math
import os
import pathlib
import threading
import time
import uuid

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from sim import Plane2D, Rect

from . import resume
from .columns import FrameColumns, ScalarRows, send_all
from .frame_slabs import ContactSlabs, ParticleSlabs, capacity_for
from .instrument_plots import speed_plot
from .palette import CLASS_COLORS
from .thread_time import ThreadClock, started_threads, thread_seconds
from .viewer import ViewerError, spawn_viewer, viewer_url

APP_ID = "particle_lab"
RECORDINGS = pathlib.Path("recordings")
BUDGET_RESERVE = 0.4         # of a budget, kept for what the recorder cannot time: Rerun's threads beside the steps
                             # beyond their CPU time, steps slowed for longer than the next frame, and the last batch
                             # written on close (bench --recording, a 15% budget, its blocks waiting only for what
                             # was sent, two runs each: with 0.3 14.2-20.2% at 1k and 10k; with 0.5 3.6-10.0%, 5-32%
                             # of the frames logged; with 0.4 6.6-14.8%, 17-55%, and 0.7% in one 1.3 s run at 1k,
                             # whose recording's start was counted then: see should_log. Counting the steps slowed
                             # after a logged frame too, two runs taking turns with the code before: 9.4% and 9.2%
                             # at 1k, 14.0% and 7.4% at 10k (28-30% and 39-54% of the frames logged), where 11.1%
                             # and 14.9%, 19.2% and 7.1% before (29-32% and 72-85%))
AFTER_FRAMES = 10            # frames after a logged frame, and after one left out, before a budget compares them;
TIMING_EVERY = 20            # until it has them, one frame in this many is left out to time the steps after it
BACKGROUND_READ_SECONDS = 0.25  # Rerun's threads' CPU time is read this often at most (a read costs tens of
                                # microseconds)
WRITER_SECONDS_PER_BYTE = 4e-9  # their CPU time a byte sent, until it is read, for how long they are busy after a
                                # send and what a budget counts for them (bench --recording: 65-79 us a frame of 18.9
                                # KB sent at 1k particles, 3.4-4.2 ns a byte; 271-338 us of 132 KB at 10k, 2.1-2.6;
                                # read in runs at 1k: 2.5-6.3): a guess that errs towards logging fewer frames
RATE_BATCH_BYTES = 1 << 20  # their rate is read from the first send this large on (what they ran before it, the
                            # recording's start, is left out: counted over the first frame's 19 KB at 1k
                            # particles it made 355 ns a byte, and the steps ran on one thread fewer for 3 s)
ENERGY_TERMS = ("kinetic", "potential", "gravity", "spring", "ledger", "total", "total_plus_ledger")
PRESSURES = ("virial", "wall")
# The scalars of every frame, in the order _buffer_scalars gives them: sim.simulation.FRAME_SCALARS, then the
# counters.
EVERY_FRAME_SCALARS = (("metrics/energy", len(ENERGY_TERMS)), ("metrics/temperature", 1),
                       ("metrics/pressure", len(PRESSURES)), ("metrics/counters", 2))
SPEEDS = (("metrics/speed/fps", 1), ("metrics/speed/particle_steps_per_s", 1))
INSTRUMENTS_EVERY = 30     # logged frames between psi6, speed distribution and g(r) logs at least (each costs a
                           # sort into cells and an N x 2,000 pair count: 8 ms at 10k particles)...
INSTRUMENTS_SHARE = 0.01   # ...and more where that keeps them under this share of the stepping's time (and the
                           # last logged frame has them too, on close: a short run gets its start and its end); at
                           # 10k particles 1% is every 60th frame, twice a second at 8 ms a frame: they are derived
                           # data, which the positions of every frame, recorded, give again
SLAB_BYTES = 8 << 20       # the particles and forces go out alone whenever this much of them is buffered: their
                           # slabs are then written again once Rerun lets go of them (lab.frame_slabs), where one
                           # set held a whole flush (up to FLUSH_FRAMES, FLUSH_BYTES) and was fresh memory for the
                           # first two flushes, and writing a frame into fresh memory took about twice as long
                           # (packing a frame, over runs of 3,000 frames at 1k particles: 58-65 us against 32-41;
                           # of 500 at 10k: 298-334 against 136-142).
                           # Not smaller: a flush's first Rerun call after the steps costs several times the next
                           # (a frame's logging at 10k: 415-423 us with 8 MiB, 478-483 with 4 MiB, 502-572 with
                           # 32). Four sets at most: 32 MiB, not 128 (a recording at 10k: 42 MB less memory)
FLUSH_FRAMES = 1000        # logged frames that go out together (send_columns) at most...
FLUSH_BYTES = 32 << 20     # ...fewer when the rest (the contacts, the state's keyframes) fill this...
                           # (what a full disk can cut: the batch being written)
FLUSH_SECONDS = 2.0        # ...and whatever is buffered after this long (what a kill can lose), and on close
                           # (a flush's Rerun calls cost 4-13 ms, growing slowly with the frames: at 1k, 8 MiB was
                           # a flush every 300 frames, 1.5% of the stepping; 32 MiB is 1.7 s of frames there, so
                           # a 1 s cap flushed 1.7 times as often)
STREAM_SECONDS = 0.05      # a viewer watching live gets the buffered frames at least this often
G_OF_R_PARTICLES = 2000    # g(r) from at most this many particles
G_OF_R_RANGE = 3.0         # in r0
G_OF_R_BINS = 90
FLUSH_TIMEOUT = 5.0        # s the recorder waits for Rerun to take the logged data (a viewer, a disk)...
HEALTH_SECONDS = 5.0       # ...checked this often while recording (a file that grew since is not waited for), and
                           # on close
PARTIAL_SUFFIX = ".partial"


class RecordingError(Exception):
    """A recording that cannot start or cannot go on: one line, naming the destination and why."""


def partial_path(path) -> pathlib.Path:
    path = pathlib.Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def file_destination(path) -> pathlib.Path:
    """The file a recording to `path` ends as: `path` itself, or `<timestamp>.rrd` inside it when it is a folder
    (an existing one, or a name ending in a separator). Raises RecordingError for a name Rerun cannot take, a
    path that is not a regular file, or a file name that does not end in .rrd."""
    text = os.fspath(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise RecordingError(f"{text.encode('utf-8', 'backslashreplace').decode()}: the file name is not valid "
                             f"UTF-8; give another name") from None
    target = pathlib.Path(text)
    try:
        if text.endswith(("/", os.sep)) or target.is_dir():
            return default_recording_path(target)
        if target.exists() and not target.is_file():
            raise RecordingError(f"{text}: not a regular file; give the path of a .rrd file")
        if target.suffix != ".rrd":  # a snapshot or notes given by mistake would be written over
            raise RecordingError(f"{text}: a recording's name ends in .rrd; give a .rrd path or a folder")
        os.stat(target.parent)  # a name too long, or a parent that is a file, is said here
    except FileNotFoundError:
        pass  # folders that do not exist yet are made
    except OSError as e:
        raise RecordingError(f"{text}: cannot write there: {e.strerror or e}") from None
    return target


def _claim(path: pathlib.Path) -> int:
    """Create (or open) `path` and hold an exclusive lock on it; returns the descriptor. Refused: a path another
    run holds, and a non-empty one nobody holds (a cut recording left by a kill or a full disk: it is repaired or
    removed by the user, never overwritten)."""
    for _ in range(3):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o644)
        except OSError as e:
            raise RecordingError(f"{path}: cannot write there: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise RecordingError(f"{path}: another run is recording to this file; give another path") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the file was renamed into place by the run that held it: take the new one
            os.close(fd)
            continue
        if os.fstat(fd).st_size > 0:
            os.close(fd)
            raise RecordingError(f"{path}: a cut recording from an earlier run is there; `particle-lab repair "
                                 f"{path}` makes it valid (or remove it)")
        return fd
    raise RecordingError(f"{path}: another run keeps recording to this file; give another path")


def _take_truncation_mark(path: pathlib.Path):
    """Open and close `path` once, right after Rerun opened it for writing. Why: Rerun opens the file `_claim`
    made with a truncation, and ext4 (auto_da_alloc) marks a file truncated to nothing so that the next close of
    any descriptor on it writes back everything written since; that close was Rerun's, at the end, where its
    `disconnect` then waited for the whole recording to go to disk (87-106 ms for 81 MB, 3,000 frames at 1k
    particles; a 1 GB recording would wait seconds). Closed here, the mark goes with an empty file, and the
    recording goes to disk as any written file does, in the background. Other file systems have no such mark."""
    try:
        os.close(os.open(path, os.O_RDONLY))
    except OSError:
        pass  # not readable: the mark stays, which costs time on close, nothing else


def default_recording_path(folder=RECORDINGS) -> pathlib.Path:
    """`<folder>/<timestamp>.rrd` (folder: `recordings/`); `<timestamp>-2.rrd` and so on when that file or its
    partial exists (a second recording started within the same second, as a Restart while recording does, must
    not overwrite the first)."""
    folder = pathlib.Path(folder)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = folder / f"{stamp}.rrd"
    copy = 2
    while path.exists() or partial_path(path).exists():
        path = folder / f"{stamp}-{copy}.rrd"
        copy += 1
    return path


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            # Origin "/" so the y-up transform logged on "world" applies (an origin's own transform does not).
            rrb.Spatial2DView(origin="/", contents="/world/**", name="world",
                              visual_bounds=rrb.VisualBounds2D(x_range=[-0.05, 1.05], y_range=[-0.05, 1.05])),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics/energy", name="energy"),
                rrb.TimeSeriesView(origin="metrics/counters", name="collisions and clamp hits"),
                rrb.TimeSeriesView(origin="metrics/speed/fps", name="fps"),
                rrb.TimeSeriesView(origin="metrics/speed/particle_steps_per_s", name="particle-steps/s"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics/temperature", name="temperature"),
                rrb.TimeSeriesView(origin="metrics/pressure", name="pressure (virial, wall)"),
                rrb.TimeSeriesView(origin="metrics/psi6", name="psi6"),
                rrb.BarChartView(origin="distributions/speed", name="speed distribution"),
                rrb.BarChartView(origin="distributions/g_of_r", name="g(r), r in r0"),
            ),
            column_shares=[3, 2, 2],
        ),
        collapse_panels=True,
    )


def _snake(a0, h, cells, b0, b1) -> np.ndarray:
    """The points of one strip through the lines a = a0 + k h (k = 0..cells) from b0 to b1, up one line and
    down the next, joined along b0 and b1 (themselves grid lines): (x, y) = (a, b)."""
    a = a0 + h * np.arange(cells + 1)
    ends = np.array([[b0, b1], [b1, b0]])[np.arange(cells + 1) % 2]  # up, down, up, ...
    return np.column_stack([np.repeat(a, 2), ends.ravel()])


@functools.cache
def class_context() -> rr.AnnotationContext:
    """The particles' colours by class id (lab.palette.CLASS_COLORS), logged once: made once a process (20 ms)."""
    return rr.AnnotationContext([(class_id, None, int(color)) for class_id, color in enumerate(CLASS_COLORS)])


def _first_line(error) -> str:
    text = str(error).strip() or type(error).__name__
    return text.splitlines()[0]


class Recorder:
    def __init__(self, sim, path=None, spawn: bool = False, connect: str | None = None, max_arrows: int = 2000,
                 budget: float | None = None, recording_id: str | None = None, full_state: bool = True,
                 flush_timeout: float = FLUSH_TIMEOUT):
        if int(max_arrows) < 1:
            raise ValueError(f"max_arrows = {max_arrows}: must be an integer >= 1")
        if not flush_timeout > 0:
            raise ValueError(f"flush_timeout = {flush_timeout}: must be > 0 seconds")
        threads_before = set(thread_seconds())
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id or str(uuid.uuid4()))
        self.path = None          # the file the recording ends as (None: streamed)
        self.writing_to = None    # the file being written: <path>.partial until close() renames it
        self.failure = None       # why the recording stopped early (one line), if it did
        self.flush_timeout = float(flush_timeout)
        self._lock = None
        if path is not None:
            self.path = file_destination(path)
            self.writing_to = partial_path(self.path)
            self._lock = _claim(self.writing_to)
            try:
                self.rec.save(str(self.writing_to), default_blueprint=blueprint())
            except Exception as e:
                self._release()
                self.writing_to.unlink(missing_ok=True)
                raise RecordingError(f"{self.path}: cannot record there: {_first_line(e)}") from None
            _take_truncation_mark(self.writing_to)
            self.destination = str(self.path)
        elif spawn or connect is not None:
            self.destination = "a spawned viewer" if spawn else f"the viewer at {connect or 'the default address'}"
            what = "spawning a Rerun viewer" if spawn else f"--connect {connect}"
            if spawn:
                try:
                    spawn_viewer()  # (not rec.spawn: its viewer listens on every interface, lab.viewer)
                except ViewerError as e:  # before any connection: nothing to disconnect
                    raise RecordingError(f"{what}: {e}") from None
            try:
                self.rec.connect_grpc(viewer_url() if spawn else connect or None, default_blueprint=blueprint())
            except Exception as e:  # refused at once, before any connection: the address itself
                self._disconnect()
                raise RecordingError(f"{what}: not a Rerun viewer's address ({_first_line(e)})") from None
            try:
                self.rec.flush(timeout_sec=self.flush_timeout)  # a viewer that is not there is said now
            except Exception as e:
                self._disconnect()
                raise RecordingError(f"{what}: no Rerun viewer took the recording within {self.flush_timeout:g} s "
                                     f"({_first_line(e)})") from None
        else:
            raise ValueError("Recorder needs a path, spawn=True or connect=URL")
        self._threads = ThreadClock(started_threads(threads_before))  # Rerun's, for this recording
        self._checked_at = time.perf_counter()
        self._size_checked = 0  # the file's size at the last health check that found it growing
        self.max_arrows = int(max_arrows)
        self.budget = budget
        self.logged_frames: list[int] = []
        self._log_seconds = 0.0
        self._sim_seconds = 0.0
        self._frames_sent = 0              # logged frames whose particles were handed to Rerun
        self._first_frame = None           # (logging seconds, bytes logged) before the second frame
        self._after = {True: [0.0, 0], False: [0.0, 0]}  # a budget's (simulating seconds, frames) after a frame
        self._last_logged = True                          # ...logged (True) or left out; the last frame's
        self._logged_in_a_row = 0                         # frames a budget logged since it last left one out
        self._bytes_sent = 0                            # handed to Rerun, of the frames' batches
        self._writer_rate = WRITER_SECONDS_PER_BYTE     # Rerun's threads' CPU seconds a byte sent, as last read
        self._writer_rate_read_at = -math.inf
        self._writer_rate_from = None                   # (their CPU seconds, bytes sent) where the rate is read from
        self._writer_busy_until = -math.inf             # when they are estimated to have written what was sent
        self._last_wall = time.perf_counter()
        self._dragging = False
        self._g_of_r_subset = None
        if sim.n > G_OF_R_PARTICLES:  # fixed, random: an even stride would pick a sublattice of a crystal
            self._g_of_r_subset = np.sort(np.random.default_rng(0).choice(sim.n, G_OF_R_PARTICLES, replace=False))
        self.full_state = full_state
        self._radii_for = None       # (picked, params) the radii were last logged for
        self._had_collisions = True  # so the first frame logs its (possibly empty) contacts
        self._partition_grid = None  # (ix0, iy0, ncx, ncy, h) of the partition lines last logged
        self._grid_seen = None       # the collision grid at the last frame
        self._columns = FrameColumns(self.rec, last=resume.COMMIT_KEYS)  # the frames' batches (lab.columns)
        self._scalars = ScalarRows(self.rec, EVERY_FRAME_SCALARS)       # ...and their scalars, one row a frame
        # ...with the frame's speeds in the same row where the caller gives them (a session does, every frame)
        self._scalars_and_speeds = ScalarRows(self.rec, EVERY_FRAME_SCALARS + SPEEDS)
        self._slabs = None  # the particles' and forces' frames (lab.frame_slabs), made at the first frame
        self._contacts = ContactSlabs()  # the frames' contacts (lab.frame_slabs)
        self._time_set = False
        self.instrument_frames: list[int] = []  # the frames psi6 and the distributions were logged at
        self._instruments_seconds = 0.0  # what the instruments frames cost, all but the first...
        self._instruments_timed = 0      # ...which are these many
        self._instruments_at = 0  # logged frames before the last instruments frame
        self._instruments_due = INSTRUMENTS_EVERY  # logged frames after it that the next is due, as last estimated
        self._state_log = resume.StateLog(self.rec, self._columns)  # keyframes of the full state (lab.resume)
        self._sim = None  # the simulation last logged (on close its last frame gets the instruments, a keyframe)
        self._flushed_at = time.perf_counter()
        self._others_since_flush = 0.0  # of the wall time since then, what not_simulating() left out

        self.closed = False
        try:
            self.log_static(sim)
        except BaseException:
            self.abandon()
            raise

    def abandon(self):
        """Stop without keeping anything: a recording that failed before its first frame leaves no file."""
        self.closed = True
        self._disconnect()
        if self.writing_to is not None and self.writing_to != self.path:
            self.writing_to.unlink(missing_ok=True)
        self._release()

    # ------------------------------------------------------------------------------------------- static
    def log_static(self, sim):
        rec = self.rec
        rec.log("world", rr.Transform3D(translation=[0, 1, 0], scale=[1, -1, 1]), static=True)  # y up
        rec.log("world/box", rr.LineStrips2D([[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]], colors=[[90, 90, 90]],
                                             radii=0.002), static=True)
        mins, sizes, lines = [], [], []
        for shape in sim.obstacles:
            if isinstance(shape, Rect):
                mins.append([shape.xmin, shape.ymin])
                sizes.append([shape.xmax - shape.xmin, shape.ymax - shape.ymin])
            elif isinstance(shape, Plane2D):
                t = np.array([-shape.normal[1], shape.normal[0]])
                lines.append([shape.point - 2 * t, shape.point + 2 * t])
        if mins:
            rec.log("world/obstacles", rr.Boxes2D(mins=mins, sizes=sizes, colors=[[150, 150, 160]],
                                                  radii=0.003, draw_order=1.0), static=True)
        if lines:
            rec.log("world/boundaries", rr.LineStrips2D(lines, colors=[[120, 120, 120]], radii=0.003), static=True)
        rec.log("metrics/energy", rr.SeriesLines(names=list(ENERGY_TERMS)), static=True)
        rec.log("metrics/counters", rr.SeriesLines(names=["collisions", "clamp_hits"]), static=True)
        rec.log("metrics/pressure", rr.SeriesLines(names=list(PRESSURES)), static=True)
        text = "\n".join(f"{k} = {v}" for k, v in sim.params.to_dict().items())
        # The styling of the entities whose frames go out as columns (positions and vectors only), once.
        r0 = sim.params.spacing
        rec.log("world/particles", class_context(), static=True)
        rec.log("world/forces", rr.Arrows2D.from_fields(radii=0.05 * r0, colors=[[200, 200, 255, 160]]), static=True)
        rec.log("world/collisions", rr.Points2D.from_fields(radii=0.3 * r0, colors=[[255, 80, 80]]), static=True)
        rec.log("world/collisions/normals", rr.Arrows2D.from_fields(colors=[[255, 120, 120]]), static=True)
        if self.full_state:
            resume.log_initial(rec, sim)
        rec.log("params", rr.TextDocument(f"{text}\nr0 in force = {sim.params.spacing}\nparticles = {sim.n}"),
                static=True)

    # ------------------------------------------------------------------------------------------- frames
    def not_simulating(self):
        """The time since the last frame was not this simulation's stepping (another ran meanwhile, or the run
        was paused): the budget does not count it, nor the flushes' clock."""
        now = time.perf_counter()
        self._others_since_flush += now - max(self._last_wall, self._flushed_at)
        self._last_wall = now

    def should_log(self) -> bool:
        """With a budget: log a frame only if, counting what it will cost (the mean cost of the frames logged
        after the first), logging stays within `budget` of the simulation's time so far. The first frame and
        what came with it (the recording's start, loading the packing's compiled code, a drain before the
        second) is left out: at 1k particles it cost 54 ms in a process's first recording and 4.1 ms in its
        second, against tens of microseconds a frame after, and counted in the mean it held a 300-frame run's
        recording to that one frame. The second frame is logged to time one. Until AFTER_FRAMES frames after a
        left-out one are timed, every TIMING_EVERY-th frame that fits is left out all the same (a budget that
        never leaves one out would never see how much its logging slows the steps: _steps_slowed)."""
        now = time.perf_counter()
        stepped = now - self._last_wall
        self._sim_seconds += stepped
        self._last_wall = now
        if self.budget is None:
            return True
        after = self._after[self._last_logged]
        after[0] += stepped
        after[1] += 1
        if len(self.logged_frames) < 2:
            return True
        # A frame's cost: the mean of those after the first (the frames that send the buffered columns cost more
        # than the others), Rerun's threads' and the steps' slowing included
        log_seconds, nbytes = self._first_frame
        frames = len(self.logged_frames) - 1
        spent = (self._log_seconds - log_seconds + self._writer_rate * (self._bytes_logged() - nbytes)
                 + self._steps_slowed() * frames)
        fits = spent + spent / frames <= (1.0 - BUDGET_RESERVE) * self.budget * self._sim_seconds
        if fits and self._after[False][1] < AFTER_FRAMES and self._logged_in_a_row + 1 >= TIMING_EVERY:
            fits = False  # left out to time the steps after it
        self._logged_in_a_row = self._logged_in_a_row + 1 if fits else 0
        self._last_logged = fits
        return fits

    def _steps_slowed(self) -> float:
        """How much longer a frame's steps take after a logged frame than after one left out, by their means
        (0 until each has AFTER_FRAMES): the pair sums the next step call takes, the caches the logging used,
        the steps on one thread fewer while Rerun's threads write (lab.session). In 15% budget runs the steps
        after a logged frame took 42 us longer at 1k particles (6.4%) and 552 us (14%) at 10k, with the session
        on every thread, 920 us (27%) as it runs."""
        (logged, after_logged), (left_out, after_left_out) = self._after[True], self._after[False]
        if after_logged < AFTER_FRAMES or after_left_out < AFTER_FRAMES:
            return 0.0
        return max(0.0, logged / after_logged - left_out / after_left_out)

    def threads_seconds(self) -> float:
        """CPU seconds the threads Rerun started for this recording have run so far (lab.thread_time; 0 where
        they cannot be read)."""
        return self._threads.seconds()

    def _bytes_logged(self) -> int:
        """Bytes of the logged frames, sent to Rerun or buffered."""
        return self._bytes_sent + self._buffered_bytes()

    def _buffered_bytes(self) -> int:
        return (self._slabs_bytes() + self._contacts.nbytes + self._scalars.nbytes + self._scalars_and_speeds.nbytes
                + self._columns.nbytes)

    def log_frame(self, sim, fps: float | None = None, particle_steps_per_s: float | None = None,
                  force: bool = False):
        if self.closed or not (force or self.should_log()):
            return False
        with sim.reading():  # nothing writes the state while a frame is logged: its read-outs compare it once
            self._log(sim, fps, particle_steps_per_s)
        return True

    def _log(self, sim, fps, particle_steps_per_s):
        t0 = time.perf_counter()
        self._last_logged = True
        if len(self.logged_frames) == 1:  # what a budget leaves out: the start, the first frame, a drain after
            self._first_frame = (self._log_seconds, self._bytes_logged())
        p = sim.params
        frame, now = sim.frame, sim.time
        self._time_set = False  # Rerun's clock is set only if this frame logs something itself (self._at)
        cells = sim.cell_of() if p.show_partition else None  # a sort into cells: only when the colours need it
        if self._slabs is None or self._slabs.n != sim.n:
            if self._slabs is not None:  # another simulation's frames: sent before they are replaced
                self._sent(self._slabs_bytes())
                self._slabs.flush(self.rec)
                self._after = {True: [0.0, 0], False: [0.0, 0]}  # (its steps are timed afresh)
            self._slabs = ParticleSlabs(sim.n, self.max_arrows, min(FLUSH_FRAMES, capacity_for(
                sim.n, self.max_arrows, SLAB_BYTES)))
        sums = self._slabs.add(sim, frame, now, cells)  # ...and the state's sums, taken in the same pass
        picked = sim.picked
        if (picked, p) != self._radii_for:  # radii change only with the picked particle (and r0): logged then
            r0 = p.spacing
            radii = np.full(sim.n, 0.4 * r0, np.float32)
            if picked is not None:
                radii[picked] = 0.7 * r0
            self._at(sim).log("world/particles", rr.Points2D.from_fields(radii=radii))
            self._radii_for = (picked, p)
        self._log_partition(sim)
        self._log_collisions(sim, p.spacing)
        if picked is not None or self._dragging:  # (a method call a frame is a microsecond at 1k particles)
            self._log_drag(sim)
        full = not self.instrument_frames
        if not full and len(self.logged_frames) - self._instruments_at >= self._instruments_due:
            # due by the last estimate: asked again with this frame's timing (once, not every frame)
            self._instruments_due = self._instruments_every()
            full = len(self.logged_frames) - self._instruments_at >= self._instruments_due
        # The energy terms, the temperature and the pressures: the pair sums of the last force pass, the state's
        # from the packing pass
        self._buffer_scalars(sim, sim.frame_scalars(sums), fps, particle_steps_per_s)
        if full:
            t_instruments = time.perf_counter()  # psi6's sort into cells and g(r) are the instruments' cost
            self._columns.add_list("metrics/psi6", rr.Scalars.columns, frame, now, "scalars", [sim.psi6()])
            self._log_distributions(sim)
            # Not the recording's first: it also loads their compiled code (89 ms at 1k particles, 4.7 after),
            # which, timed, set the next ones 1,000 frames away
            if self.instrument_frames:
                self._instruments_seconds += time.perf_counter() - t_instruments
                self._instruments_timed += 1
            self.instrument_frames.append(frame)
            self._instruments_at = len(self.logged_frames)
        if self.full_state:
            self._state_log.log(sim)
        self._sim = sim
        self.logged_frames.append(frame)
        if self._slabs.full:  # the particles and forces go out alone, ahead of the rest (SLAB_BYTES)
            self._sent(self._slabs_bytes())
            self._slabs.flush(self.rec)
            self._frames_sent = len(self.logged_frames)
        # The run's own time since the last flush: the wall time, less what not_simulating() said was another's
        # (bench --recording's three runs then flush as a run alone does: Rerun's writer costs more per byte in
        # larger calls, lab.columns.SEND_BYTES)
        waited = time.perf_counter() - self._flushed_at
        if (len(self._scalars.frames) + len(self._scalars_and_speeds.frames) >= FLUSH_FRAMES  # a row a frame
                or self._columns.nbytes + self._contacts.nbytes >= FLUSH_BYTES
                or waited - self._others_since_flush >= FLUSH_SECONDS
                or (self.path is None and waited >= STREAM_SECONDS)):
            self._flush()
        if self._flushed_at - self._checked_at >= HEALTH_SECONDS:
            self._check_sink()
        self._log_seconds += time.perf_counter() - t0
        self._last_wall = time.perf_counter()

    def _at(self, sim):
        """The recording stream, its clock set to `sim`'s frame (once a frame: most frames log only columns)."""
        if not self._time_set:
            self.rec.set_time("frame", sequence=sim.frame)
            self.rec.set_time("sim_time", duration=sim.time)
            self._time_set = True
        return self.rec

    def _flush(self):
        """Send the buffered frames: the particles and forces, then the other columns (lab.columns: the state's
        commit marker last)."""
        self._sent(self._buffered_bytes())
        # All built before the first is sent (lab.columns.send_all), the state's commit marker last (lab.resume)
        send_all(self.rec, (self._slabs.sends() if self._slabs is not None else []) + self._contacts.sends()
                 + self._scalars.sends() + self._scalars_and_speeds.sends() + self._columns.sends())
        self._frames_sent = len(self.logged_frames)
        self._flushed_at = time.perf_counter()
        self._others_since_flush = 0.0

    def _slabs_bytes(self) -> int:
        return 0 if self._slabs is None else len(self._slabs.frames) * self._slabs.nbytes

    def _sent(self, nbytes: int):
        """`nbytes` of frames are being handed to Rerun: its threads will be busy with them for about nbytes
        times their CPU time a byte (what they ran over what was sent since the first send of RATE_BATCH_BYTES,
        read at most every BACKGROUND_READ_SECONDS; WRITER_SECONDS_PER_BYTE before), after what they have left of
        the last sends."""
        now = time.perf_counter()
        start = self._writer_rate_from
        if start is None and nbytes >= RATE_BATCH_BYTES and self._threads.tids:
            self._writer_rate_from = (self.threads_seconds(), self._bytes_sent)
            self._writer_rate_read_at = now
        elif start is not None and now - self._writer_rate_read_at >= BACKGROUND_READ_SECONDS \
                and self._bytes_sent > start[1]:
            self._writer_rate = (self.threads_seconds() - start[0]) / (self._bytes_sent - start[1])
            self._writer_rate_read_at = now
        self._bytes_sent += nbytes
        self._writer_busy_until = max(self._writer_busy_until, now) + nbytes * self._writer_rate

    def writer_busy_seconds(self) -> float:
        """How much longer Rerun's threads are estimated to be busy writing what was sent (0: done). What a
        caller stepping on every core can leave them one for (lab.session): on two cores, at 1k particles, the 20
        frames after a flush stepped in 4.7 ms more than 20 frames away from one on one thread, 11.3 on two."""
        return max(0.0, self._writer_busy_until - time.perf_counter())

    def _instruments_every(self) -> int:
        """Logged frames from one psi6 and distributions to the next: INSTRUMENTS_EVERY, or more where they would
        cost more than INSTRUMENTS_SHARE of the stepping (their mean cost against the mean frame's so far: asked
        again when the last answer's frame comes; the first instruments frame is not timed, so the second comes
        INSTRUMENTS_EVERY frames after it)."""
        per_frame = self._sim_seconds / max(len(self.logged_frames), 1)
        if per_frame <= 0.0 or not self._instruments_timed:  # no stepping, or no instruments, timed yet
            return INSTRUMENTS_EVERY
        cost = self._instruments_seconds / self._instruments_timed
        return min(max(math.ceil(cost / (INSTRUMENTS_SHARE * per_frame)), INSTRUMENTS_EVERY), 1000)

    def _log_partition(self, sim):
        """The partition's grid lines: the lattice of cells of side h (2 r0) over the unit box and wherever the
        run's grid reaches beyond it. The run re-chooses its grid at list rebuilds, but always on this lattice
        (cell edges at multiples of h), so only a new h or a grid beyond the logged extent logs again. Two
        strips that snake along the vertical and the horizontal lines (a strip per line cost 5 ms at 10k)."""
        grid = sim.collision_grid
        if grid == self._grid_seen:  # the grid is re-chosen only at list rebuilds: nearly always the same
            return
        self._grid_seen = grid
        ix0, iy0, ncx, ncy, h = grid
        if ncx <= 0:
            return
        logged = self._partition_grid
        if logged is not None and logged[4] == h and logged[0] <= ix0 and logged[1] <= iy0 \
                and ix0 + ncx <= logged[0] + logged[2] and iy0 + ncy <= logged[1] + logged[3]:
            return
        box = int(np.ceil(1.0 / h - 1e-9))  # the unit box's cells per side
        lo_x, lo_y = min(ix0, 0), min(iy0, 0)
        hi_x, hi_y = max(ix0 + ncx, box), max(iy0 + ncy, box)
        if logged is not None and logged[4] == h:  # grow what was logged: the lines never move back
            lo_x, lo_y = min(lo_x, logged[0]), min(lo_y, logged[1])
            hi_x, hi_y = max(hi_x, logged[0] + logged[2]), max(hi_y, logged[1] + logged[3])
        x0, y0, x1, y1 = lo_x * h, lo_y * h, hi_x * h, hi_y * h
        self._at(sim).log("world/partition", rr.LineStrips2D([_snake(x0, h, hi_x - lo_x, y0, y1),
                                                               _snake(y0, h, hi_y - lo_y, x0, x1)[:, ::-1]],
                                                              colors=[[110, 110, 140, 90]], radii=0.0005,
                                                              draw_order=0.5))
        self._partition_grid = (lo_x, lo_y, hi_x - lo_x, hi_y - lo_y, h)

    def _log_collisions(self, sim, r0):
        if sim.last_step_stats.collisions == 0 and not self._had_collisions:
            return  # nothing new, and the view already shows none (latest-at keeps the empty batch)
        self._had_collisions = self._contacts.add(sim.hits, sim.frame, sim.time, r0) > 0
        if not self._had_collisions:  # the empty batch that ends the last contacts' display (a column of none
            self._at(sim).log("world/collisions", rr.Points2D(np.empty((0, 2))),  # is not a batch)
                              rr.AnyValues(particle=pa.array([], pa.int64()), obstacle=pa.array([], pa.int64())))
            self._at(sim).log("world/collisions/normals", rr.Arrows2D(origins=np.empty((0, 2)),
                                                                      vectors=np.empty((0, 2))))

    def _log_drag(self, sim):
        if sim.picked is not None:
            self._at(sim).log("world/drag", rr.LineStrips2D([[sim.pos[sim.picked], sim.target]], colors=[[255, 230, 0]],
                                                       radii=0.002))
            self._dragging = True
        elif self._dragging:
            self._at(sim).log("world/drag", rr.Clear(recursive=False))
            self._dragging = False

    def log_scalars(self, sim, entity: str, values):
        """Scalars of the caller's own at `sim`'s frame and time (e.g. LAMMPS' thermo, lab.lammps_import)."""
        self._columns.add_list(entity, rr.Scalars.columns, sim.frame, sim.time, "scalars", [float(v) for v in values])

    def _buffer_scalars(self, sim, scalars, fps, rate):
        """This frame's scalars (sim.Simulation.frame_scalars) into the column buffers (lab.columns): those of
        every frame as one row."""
        stats = sim.last_step_stats
        row = scalars + (stats.collisions, stats.clamp_hits)
        if fps is not None and rate is not None:
            self._scalars_and_speeds.add(sim.frame, sim.time, row + (fps, rate))
        else:
            self._scalars.add(sim.frame, sim.time, row)
            for (entity, _), v in zip(SPEEDS, (fps, rate)):
                if v is not None:
                    self._columns.add_list(entity, rr.Scalars.columns, sim.frame, sim.time, "scalars", [v])

    def _instruments_at_end(self, sim):
        """On close: psi6 and the distributions at the last logged frame too, if it had none and `sim` is still
        as it was logged (the cost share may space them hundreds of frames apart: a short run would show only
        its start)."""
        frame = self.logged_frames[-1] if self.logged_frames else None
        if (frame is None or frame != sim.frame or (self.instrument_frames and self.instrument_frames[-1] == frame)
                or sim.changed_since_step):
            return
        self._time_set = False
        self._columns.add_list("metrics/psi6", rr.Scalars.columns, sim.frame, sim.time, "scalars", [sim.psi6()])
        self._log_distributions(sim)
        self.instrument_frames.append(frame)

    def _log_distributions(self, sim):
        """The speed distribution and g(r) (every INSTRUMENTS_EVERY-th logged frame, the first included)."""
        rec = self._at(sim)
        speeds = speed_plot(sim.vel)
        rec.log("distributions/speed", rr.BarChart(speeds.density, abscissa=speeds.centres,
                                                   widths=np.full(len(speeds.centres), speeds.width)))
        pos = sim.pos if self._g_of_r_subset is None else sim.pos[self._g_of_r_subset]
        r0 = sim.params.spacing
        r, g = sim.radial_distribution(G_OF_R_RANGE * r0, G_OF_R_BINS, pos)
        rec.log("distributions/g_of_r", rr.BarChart(g, abscissa=r / r0,
                                                    widths=np.full(len(r), G_OF_R_RANGE / G_OF_R_BINS)))

    # ------------------------------------------------------------------------------------------- teardown
    def _check_sink(self, closing: bool = False) -> bool:
        """Wait (at most flush_timeout) for Rerun to take what was logged; on failure stop recording, keep why.
        A file that grew since the last check is alive and is not waited for (the wait cost 10-30 ms every few
        seconds at 10k particles); one that did not is. Rerun says only "timed out" whether a file sink died (disk
        full) or is slow: a file that grew during the wait is slow and is waited for again (on close, until it
        stops growing)."""
        self._checked_at = time.perf_counter()
        if not closing:
            size = self._written()
            if size is not None and size > self._size_checked:  # a file that grew since the last check is
                self._size_checked = size                        # being written: no need to wait for it
                return True
        while True:
            size = self._written()
            try:
                self.rec.flush(timeout_sec=self.flush_timeout)
                return True
            except Exception as e:
                error = e
            if size is None or self._written() <= size:
                break  # a viewer, or a file that did not move: the sink is gone
            if not closing:
                return True  # slow, not dead: the next check (or close) waits again
        if self.path is not None:
            why = "the disk is full, the file hit a size limit, or a write failed"
            self.failure = (f"recording stopped at frame {self.logged_frames[-1] if self.logged_frames else 0}: "
                            f"{why}; the frames written so far are in {self.writing_to} "
                            f"(`particle-lab repair {self.writing_to}` makes it a valid recording)")
        else:
            self.failure = (f"recording stopped: {self.destination} did not take the frames within "
                            f"{self.flush_timeout:g} s ({_first_line(error)}); the run goes on without it")
        self.closed = True
        self._disconnect()
        self._release()
        return False

    def drain(self, send: bool = True):
        """Send what is buffered (send=False: leave it buffered, to go out when the recorder would send it anyway)
        and wait (flush_timeout at most, as on close) until Rerun has written what was sent: what a caller that
        times a recording's cost counts before it times anything else (bench --recording: send=False, so its runs
        flush as a run alone does). Its time is logging time, which a budget counts. A sink that fails stops the
        recording, as a health check does."""
        if self.closed:
            return
        t0 = time.perf_counter()
        if send:
            self._flush()
        self._check_sink(closing=True)
        self._writer_busy_until = -math.inf  # all written
        self._log_seconds += time.perf_counter() - t0
        self._last_wall = time.perf_counter()

    def close(self):
        """End the recording: flush (within flush_timeout), close, and rename `<path>.partial` to `path`. Never
        raises for a failed sink: `failure` says what happened."""
        if self.closed:
            self._disconnect()
            self._release()
            return
        try:
            try:
                if self._sim is not None:
                    self._instruments_at_end(self._sim)
                    if self.full_state:
                        self._state_log.close(self._sim)
                self._flush()
            finally:
                self.closed = True
            if self._check_sink(closing=True):
                self._disconnect()
                if self.path is not None and self.failure is None:  # renamed while still locked: no second
                    # writer can slip in (and not if Rerun never closed the file: it may lack its end)
                    try:
                        # A file already there is removed first: ext4 writes a file renamed over another back
                        # to disk at once (auto_da_alloc: 32 ms for 80 MB, 0.6 ms renamed onto no file)
                        if os.path.lexists(self.path):
                            os.unlink(self.path)
                        os.replace(self.writing_to, self.path)
                        self.writing_to = self.path
                    except OSError as e:
                        self.failure = (f"recording complete in {self.writing_to}, but renaming it to {self.path} "
                                        f"failed ({e.strerror or e})")
        finally:
            self._release()

    def _written(self):
        """Bytes in the file being written (None when streaming)."""
        if self.writing_to is None:
            return None
        try:
            return os.stat(self.writing_to).st_size
        except OSError:
            return None

    def _disconnect(self):
        """Close the stream's sink, waiting at most flush_timeout. After a file sink failed (a full disk), Rerun's
        `disconnect` was seen to wait for its writer forever (in a test under load, not every time); it runs in a
        thread of its own, and one that does not return is left behind, with Rerun's exit handler, which would
        wait for the same writer at the interpreter's exit."""
        if self.rec is None:
            return
        rec, self.rec = self.rec, None

        def disconnect():
            try:
                rec.disconnect()
            except Exception:
                pass  # the sink already failed: `failure` says so
        closer = threading.Thread(target=disconnect, name="rerun-disconnect", daemon=True)
        closer.start()
        closer.join(self.flush_timeout)
        if closer.is_alive():
            rr.unregister_shutdown()
            if self.failure is None:
                self.failure = (f"recording stopped: Rerun did not close {self.writing_to or self.destination} "
                                f"within {self.flush_timeout:g} s"
                                + (f" (`particle-lab repair {self.writing_to}` makes what reached the disk a valid "
                                   "recording)" if self.writing_to is not None else ""))

    def _release(self):
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
