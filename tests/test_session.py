"""The run object shared by `run`, the panel and `bench --recording`: frames, their wall-time rates, and the
recording that follows them (never a failed frame)."""

import pytest

import lab.session
from lab.recorder import RecordingError

from conftest import FakeClock

from lab.session import Session
from sim import BlowUp, Params, Simulation


def test_frames_are_timed_from_the_previous_one():
    clock = FakeClock()
    session = Session(Simulation(Params()), clock=clock)
    clock.now += 0.5
    session.advance_frame(10)
    assert session.fps == pytest.approx(2.0) and session.particle_steps_per_s == pytest.approx(9 * 10 / 0.5)
    session.sim.step(30)  # stepped by the caller in pieces (as run --verify does), then ended as one frame
    session.sim.step(20, count_frame=False)
    clock.now += 0.25
    session.end_frame()
    assert session.fps == pytest.approx(4.0) and session.particle_steps_per_s == pytest.approx(9 * 50 / 0.25)
    session.sim.restart()  # the step counter starts again: the rate counts the steps since the restart
    session.sim.step(5)
    clock.now += 1.0
    session.end_frame()
    assert session.particle_steps_per_s == pytest.approx(9 * 5)


def test_a_recording_logs_the_start_and_every_complete_frame_but_not_a_failed_one(tmp_path):
    params = Params(grid_size=6, lambda_=100.0, force_limit=1e12, dt=0.01, integrator="euler", gravity_on=False,
                    boundary_on=False, obstacles_on=False)
    path = tmp_path / "run.rrd"
    with Session(Simulation(params)) as session:
        recorder = session.start_recording(path=path)
        assert session.recording and recorder.logged_frames == [0]
        with pytest.raises(RuntimeError, match="already recording"):
            session.start_recording(path=tmp_path / "other.rrd")
        with pytest.raises(BlowUp):
            for _ in range(200):
                session.advance_frame(1)
        # sim.frame counts completed calls to step (the failed one is not): every one was logged, the start
        # (frame 0) too, and the failed one not.
        done = session.sim.frame
        assert done >= 1 and recorder.logged_frames == list(range(done + 1))
    assert not session.recording and recorder.closed and path.stat().st_size > 0


def test_a_recorder_that_cannot_open_leaves_the_session_without_one(tmp_path):
    (tmp_path / "taken").write_text("")
    session = Session(Simulation(Params()))
    with pytest.raises(RecordingError, match="cannot write there"):
        session.start_recording(path=tmp_path / "taken" / "run.rrd")
    assert not session.recording and session.stop_recording() is None
    session.advance_frame(3)
    assert session.sim.steps == 3


class _Writer:
    """A recorder whose writer is busy for `busy` seconds more: all Session.step asks of it."""

    def __init__(self, busy):
        self.busy = busy

    def writer_busy_seconds(self):
        return self.busy


def test_a_step_leaves_a_core_to_the_recordings_writer_while_it_has_more_to_write_than_the_step_takes(
        monkeypatch):
    session = Session(Simulation(Params(grid_size=32)))  # 1,024 particles
    sim = session.sim
    every = sim.step_threads
    if every < 2:
        pytest.skip("needs two threads")
    asked = []
    step = sim.step
    monkeypatch.setattr(sim, "step", lambda n, count_frame=True, threads=None: (asked.append(threads),
                                                                                 step(n, count_frame, threads))[1])
    monkeypatch.setattr(lab.session, "CORES", every)  # the steps use every core
    session.step(10)  # not recording: every thread, and the call's time a step is kept
    session.recorder = _Writer(busy=60.0)
    session.step(10)  # the writer has a minute left: one thread fewer
    session.recorder.busy = 0.0
    session.step(10)
    session.recorder.busy = 1e-9  # less than the call takes
    session.step(10)
    monkeypatch.setattr(lab.session, "CORES", every + 1)  # a core the steps leave free: nothing to give up
    session.recorder.busy = 60.0
    session.step(10)
    monkeypatch.setattr(lab.session, "CORES", every)
    session.step(10, count_frame=False)
    session.recorder = None  # (advance_frame steps through step: the same choice, then it logs the frame)
    session.advance_frame(10)
    assert asked == [None, every - 1, None, None, None, every - 1, None]
    assert sim.steps == 70 and sim.frame == 6
