"""Faults lose nothing: each fault injected for real (a file-size limit for a full disk, a port with nothing
listening, a second process, signals to a real child, SIGKILL), each answered by one line and a meaningful exit
code, and no recording is left corrupt under its own name."""

import math
import os
import re
import resource
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import ROOT, run_cli
from lab.recorder import PARTIAL_SUFFIX
from lab.repair import frames_with_particles, verify
from sim import Params, Simulation

PYTHON = [sys.executable, "-m", "lab"]


def one_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip() and "first run: numba is compiling" not in line]
    assert len(lines) == 1, stderr
    return lines[0]


STARTED = []


@pytest.fixture(autouse=True)
def no_child_left_behind():
    """A failed test must not leave its run going (a leftover child ran at full CPU for the rest of the suite)."""
    yield
    while STARTED:
        proc = STARTED.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def start(*args, preexec=None, stderr=subprocess.PIPE):
    """The CLI in a child process, with the signal dispositions a run started from a terminal has (`stderr`: a
    file to read while it runs, instead of a pipe read when it ends)."""
    def child():
        # A suite started in the background (`cmd &` without job control ignores SIGINT; nohup, SIGHUP) passes
        # the ignored signals on, and the tests that stop a run with them would wait for nothing.
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(s, signal.SIG_DFL)
        if preexec is not None:
            preexec()
    proc = subprocess.Popen([*PYTHON, *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE, stderr=stderr,
                            text=True, preexec_fn=child)
    STARTED.append(proc)
    return proc


def wait_for(condition, timeout=240.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def grown(path, size=200_000):
    return lambda: path.exists() and path.stat().st_size > size


# ------------------------------------------------------------------------------------------------- viewers
def test_no_viewer_listening_is_one_line_and_exit_2_within_the_deadline():
    t0 = time.monotonic()
    r = run_cli("run", "--frames", "50", "--connect", "rerun+http://127.0.0.1:9/proxy", "--flush-timeout", "1")
    took = time.monotonic() - t0
    assert r.returncode == 2, r.stderr
    assert "no Rerun viewer took the recording within 1 s" in one_line(r.stderr)
    assert took < 60  # Rerun's own connect and shutdown take 5 s each; the run used to hang here for ever


def test_a_malformed_viewer_address_is_one_line():
    r = run_cli("run", "--frames", "5", "--connect", "notaurl")
    assert r.returncode == 2 and "--connect notaurl: not a Rerun viewer's address" in one_line(r.stderr)
    assert "within" not in r.stderr  # refused at once: not "no viewer took the recording within 5 s"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port):
    def check():
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0
    return check


def test_a_viewer_that_goes_away_stops_the_recording_and_the_run_goes_on(tmp_path):
    # A real gRPC server (Rerun's viewer, headless) that is killed while the run streams to it.
    port = free_port()
    log_path = tmp_path / "stderr.txt"
    log = open(log_path, "w")
    viewer = subprocess.Popen([os.path.join(os.path.dirname(sys.executable), "rerun"), "--serve-grpc",
                               "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)  # the `rerun` script runs the viewer as its child
    try:
        wait_for(listening(port), 60, "the viewer to listen")
        run = start("run", "--frames", "10000000", "--grid-size", "10", "--connect",
                    f"rerun+http://127.0.0.1:{port}/proxy", "--flush-timeout", "3", stderr=log)
        # 3 s, not 1: the first flush (the viewer taking the recording) ran past 1 s once on a loaded CI machine
        wait_for(lambda: cpu_seconds(run) > 3.0, 240, "the run to stream")
    finally:
        os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait()
    # The recorder's next check (within HEALTH_SECONDS + 3 s on an idle machine) finds the viewer gone; the run
    # goes on. (A fixed 15 s wait here was too short under a loaded machine's I/O.)
    wait_for(lambda: "the run goes on without it" in log_path.read_text(), 180, "the recording to stop")
    time.sleep(1.0)
    alive = run.poll() is None
    run.send_signal(signal.SIGINT)
    out, _ = run.communicate(timeout=240)
    log.close()
    err = log_path.read_text()
    assert alive and run.returncode == 130, err
    assert "recording stopped: the viewer at" in err and "the run goes on without it" in err
    assert "particles," in out and "frames" in out  # the summary of the whole run


def cpu_seconds(proc) -> float:
    """User + system CPU time of a child so far (from /proc): how far it really got, whatever the machine's load."""
    try:
        fields = open(f"/proc/{proc.pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ------------------------------------------------------------------------------------------------- the disk
def small_disk():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails (EFBIG), as on a full disk
    resource.setrlimit(resource.RLIMIT_FSIZE, (24_000_000, 24_000_000))  # about 1,000 frames at 30 x 30: full mid-run


def test_a_full_disk_stops_the_recording_keeps_the_summary_and_leaves_a_repairable_partial(tmp_path):
    target = tmp_path / "full.rrd"
    # The same run once without the limit, so numba's cache is written (under the limit its writes would fail).
    assert run_cli("run", "--frames", "3", "--grid-size", "30", "--record", tmp_path / "warm.rrd").returncode == 0
    run = start("run", "--frames", "1500", "--grid-size", "30", "--record", target, "--json", preexec=small_disk)
    out, err = run.communicate(timeout=300)
    assert run.returncode == 5, err
    line = one_line(err)
    assert "recording stopped at frame" in line and "the disk is full" in line and "particle-lab repair" in line
    import json
    report = json.loads(out)
    assert report["frames"] == 1500 and report["recording"] is None and "recording stopped" in report["recording_error"]
    partial = tmp_path / ("full.rrd" + PARTIAL_SUFFIX)
    assert not target.exists() and partial.exists()   # never a broken file under the name asked for
    assert verify(partial) is not None                 # cut: Rerun refuses it as it is...
    r = run_cli("repair", partial)
    assert r.returncode == 0, r.stderr
    assert verify(target) is None                      # ...and accepts it repaired
    frames = frames_with_particles(target)
    assert frames[0] == 0 and frames == list(range(len(frames))) and len(frames) >= 2
    assert f"{len(frames)} frames" in r.stdout


# ------------------------------------------------------------------------------------------------- writers
def test_a_second_writer_to_the_same_file_is_refused(tmp_path):
    target = tmp_path / "shared.rrd"
    first = start("run", "--frames", "1000000", "--grid-size", "20", "--record", target)
    try:
        wait_for(grown(tmp_path / ("shared.rrd" + PARTIAL_SUFFIX), 1000), what="the first writer")
        second = run_cli("run", "--frames", "20", "--record", target)
        assert first.poll() is None   # refused while the first was writing...
        assert second.returncode == 2
        assert "another run is recording to this file" in one_line(second.stderr)
    finally:
        first.send_signal(signal.SIGINT)
        out, err = first.communicate(timeout=300)
    assert first.returncode == 130, err
    frames = frames_with_particles(target)    # ...whose recording is whole, and only its own
    assert verify(target) is None and frames == list(range(len(frames))) and len(frames) > 21
    # Its summary counts the frames recorded; a SIGINT between two pieces of the last frame's call (a loaded
    # machine's step clock cuts a frame into pieces) ends that frame short, at a complete step (seen in CI:
    # 909 frames, 9088 steps)
    summary = re.search(r"(\d+) frames, (\d+) steps", out)
    frames_run, steps_run = int(summary[1]), int(summary[2])
    assert frames_run == len(frames) - 1 and 10 * (frames_run - 1) < steps_run <= 10 * frames_run


def test_a_cut_recording_left_behind_is_never_overwritten(tmp_path):
    target = tmp_path / "again.rrd"
    partial = tmp_path / ("again.rrd" + PARTIAL_SUFFIX)
    partial.write_bytes(b"RRF2" + b"\0" * 100)   # what a killed run left
    r = run_cli("run", "--frames", "3", "--record", target)
    assert r.returncode == 2 and "a cut recording from an earlier run is there" in one_line(r.stderr)
    assert partial.read_bytes()[:4] == b"RRF2" and partial.stat().st_size == 104 and not target.exists()


# ------------------------------------------------------------------------------------------------- signals
def test_sigkill_leaves_a_partial_that_repair_recovers_with_every_frame_on_disk_before_the_kill(tmp_path):
    target = tmp_path / "killed.rrd"
    partial = tmp_path / ("killed.rrd" + PARTIAL_SUFFIX)
    run = start("run", "--frames", "100000", "--grid-size", "30", "--record", target)
    wait_for(grown(partial, 3_000_000), what="a few MB recorded")
    from lab.recorder import FLUSH_SECONDS
    time.sleep(3 * FLUSH_SECONDS)  # a flush at least every FLUSH_SECONDS: two or more, with their state, on disk
    before = tmp_path / "before-kill.rrd.partial"
    before.write_bytes(partial.read_bytes())   # what was on disk just before the kill
    run.kill()
    run.wait()
    assert not target.exists() and partial.exists()
    assert run_cli("repair", before, "--out", tmp_path / "before.rrd").returncode == 0
    r = run_cli("repair", partial)
    assert r.returncode == 0, r.stderr
    assert verify(target) is None
    on_disk = frames_with_particles(tmp_path / "before.rrd")
    recovered = frames_with_particles(target)
    assert len(on_disk) >= 5 and set(on_disk) <= set(recovered)
    assert recovered == list(range(len(recovered)))
    # The repaired recording continues like any other, from its last frame whose state reached the disk.
    from lab.resume import logged_frames
    resumable = logged_frames(target)
    from lab.recorder import FLUSH_FRAMES
    # All but the last flush's (its state may not be there): a flush of everything sends FLUSH_FRAMES frames at
    # most, and the particles may go out ahead of it (lab.recorder.SLAB_BYTES), never after
    assert len(resumable) >= len(recovered) - FLUSH_FRAMES
    r = run_cli("run", "--from", target, "--frame", resumable[-1], "--frames", "2")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129)])
def test_a_signal_stops_a_long_compiled_call_at_a_complete_step_and_the_file_verifies(tmp_path, sig, code):
    import json
    target = tmp_path / "long.rrd"
    run = start("run", "--frames", "1", "--steps-per-frame", "200000000", "--grid-size", "30", "--record", target,
                "--json")
    wait_for(lambda: (tmp_path / ("long.rrd" + PARTIAL_SUFFIX)).exists(), what="the recording")
    started = cpu_seconds(run)
    wait_for(lambda: cpu_seconds(run) > started + 2.0, what="the long call")   # well into it
    t0 = time.monotonic()
    run.send_signal(sig)
    out, err = run.communicate(timeout=120)
    took = time.monotonic() - t0
    assert run.returncode == code, err
    assert f"interrupted by {signal.Signals(sig).name}" in err
    report = json.loads(out)
    assert report["frames"] == 1 and 0 < report["steps"] < 200_000_000   # cut short, at a complete step
    assert report["sim_time"] == pytest.approx(report["steps"] * 1e-4, rel=1e-9)
    assert took < 10   # measured 0.3-0.6 s (the call stops within a piece, 0.1 s; the rest is the summary and close)
    assert verify(target) is None and frames_with_particles(target) == [0, 1]


def test_an_ignored_signal_stays_ignored():
    sim = Simulation(Params(grid_size=10))
    sim._clock.chunk_seconds = 1e-4   # many pieces
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)   # as under nohup
    try:
        timer = threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGHUP))
        timer.start()
        sim.step(20_000)
        timer.join()
    finally:
        signal.signal(signal.SIGHUP, previous)
    assert sim.steps == 20_000   # not cut short by a signal nobody acts on


def test_the_api_stops_a_billion_step_call_within_half_a_second_at_a_complete_step():
    sim = Simulation(Params(grid_size=20))
    sim.step(10)
    sent = []

    def interrupt():
        sent.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGINT)
    timer = threading.Timer(1.0, interrupt)
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            sim.step(10**9)
    finally:
        timer.cancel()
    # From the signal, not from the call: the timer itself may fire late on a loaded machine
    assert time.monotonic() - sent[0] < 1.0  # typically 0.1 s; margin for a loaded machine
    assert 10 < sim.steps < 10**9 and sim.time == pytest.approx(sim.steps * sim.params.dt, rel=1e-12)
    assert np.all(np.isfinite(sim.pos))
    # Cut into pieces, a call is the same trajectory bit for bit.
    a, b = Simulation(Params(grid_size=20)), Simulation(Params(grid_size=20))
    a._clock.chunk_seconds = 1e-4   # pieces of a few steps
    b._clock.chunk_seconds = math.inf   # never cut
    a.step(300)
    for _ in range(3):
        b.step(100)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel) and a.steps == b.steps == 300
    assert a.frame == 1 and a.last_step_stats.steps == 300


# ------------------------------------------------------------------------------------------------- one line
@pytest.mark.parametrize("record, expected", [
    ("/sys/particle-lab-test.rrd", "cannot write there"),
    ("/dev/full", "not a regular file"),
    ("/tmp/" + "x" * 300 + ".rrd", "cannot write there"),
])
def test_a_recording_path_that_cannot_be_written_is_one_line(record, expected):
    if record.startswith("/sys") and os.access("/sys", os.W_OK) and not os.path.ismount("/sys"):
        pytest.skip("/sys is writable here")
    r = run_cli("run", "--frames", "3", "--record", record)
    assert r.returncode == 2 and expected in one_line(r.stderr)
    assert os.path.exists("/dev/full") and not os.path.isfile("/dev/full")  # never replaced


def test_a_name_that_is_not_utf8_is_one_line(tmp_path):
    name = os.fsencode(str(tmp_path)) + b"/bad-\xff.rrd"
    r = subprocess.run([*map(os.fsencode, PYTHON), b"run", b"--frames", b"3", b"--record", name], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "not valid UTF-8" in one_line(r.stderr)


def test_a_folder_records_a_timestamped_file_inside(tmp_path):
    for given in (str(tmp_path), str(tmp_path / "new") + "/"):
        r = run_cli("run", "--frames", "3", "--record", given)
        assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in tmp_path.rglob("*.rrd"))
    assert len(files) == 2 and all(f[:8].isdigit() for f in files)
    assert f"recorded 4 frames to {tmp_path}" in r.stderr.replace("new/", "")  # says where it went


@pytest.mark.parametrize("args, field", [
    (["run", "--frames", "3", "--max-arrows", "0", "--record", "/tmp/x.rrd"], "--max-arrows = 0"),
    (["run", "--frames", "3", "--max-arrows", "-1"], "--max-arrows = -1"),
    (["run", "--frames", "1", "--steps-per-frame", "99999999999999999999"], "--steps-per-frame"),
    (["run", "--frames", "1", "--flush-timeout", "0"], "--flush-timeout"),
    (["bench", "--seconds", "inf"], "--seconds = inf"),
    (["bench", "--recording", "--frames", "-1"], "--frames = -1"),
    (["chart", "--quick", "--out", "/dev/full"], "--out /dev/full: not a folder"),
    (["chart", "--quick", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach a dask scheduler"),
    (["chart", "--quick", "--scheduler", "notanaddress"], "cannot reach a dask scheduler"),
    # Said before the run, not after it (a traceback for "."), and never written over a recording or a snapshot
    (["run", "--frames", "1", "--save", "."], "--save .: a folder"),
    (["run", "--frames", "1", "--save", "/tmp/kept.rrd"], "--save /tmp/kept.rrd: a recording's name"),
    (["run", "--frames", "1", "--record", "/tmp/mid.npz"], "/tmp/mid.npz: a recording's name ends in .rrd"),
])
def test_user_errors_are_one_line_and_exit_2(args, field):
    r = run_cli(*args, timeout=120)
    assert r.returncode == 2, r.stderr
    assert field in one_line(r.stderr)


def test_repair_of_a_file_that_is_no_recording_says_so_in_one_line(tmp_path):
    # Rerun's merge makes an empty recording of any file; the catalog then spoke of its own tables ("Index
    # 'frame' does not exist in the dataset").
    notes = tmp_path / "notes.rrd"
    notes.write_text("some notes\n")
    r = run_cli("repair", notes)
    assert r.returncode == 2 and "nothing to repair (not an RRD file" in one_line(r.stderr)
    assert not (tmp_path / "notes.repaired.rrd").exists()


def test_replay_checks_its_argument_with_rerun_before_starting_a_viewer(tmp_path, monkeypatch):
    for text in ("not a recording, some notes\n", "x\n"):   # the second is too short for `rrd verify` to mind
        notes = tmp_path / "notes.rrd"
        notes.write_text(text)
        r = run_cli("replay", notes)
        assert r.returncode == 2 and "not a readable recording" in one_line(r.stderr)
    # A recording whose name looks like an option is opened as a file (an absolute path for the viewer).
    odd = tmp_path / "-h.rrd"
    assert run_cli("run", "--frames", "2", "--record", odd).returncode == 0
    import lab.cli
    monkeypatch.setenv("RUST_LOG", "off")   # what main() would set, undone after the test
    monkeypatch.setenv("DISPLAY", ":99")    # (the viewer is not started: a display is only asked for)
    calls = []
    monkeypatch.setattr(subprocess, "call", lambda argv: calls.append(argv) or 0)
    assert lab.cli.main(["replay", "--", str(odd)]) == 0
    assert calls and calls[0][-1] == str(odd.resolve()) and calls[0][-1].startswith("/")


# ------------------------------------------------------------------------------------------------- the API
def test_the_api_refuses_non_finite_input_where_it_enters():
    sim = Simulation(Params())
    for bad in ((np.inf, np.inf), (0.5, np.nan)):
        with pytest.raises(ValueError, match="must be finite"):
            sim.pick(*bad)
    with pytest.raises(ValueError, match="radius"):
        sim.pick(0.5, 0.5, radius=-1)
    for n in (2.7, -1, np.inf, "3", True):
        with pytest.raises(ValueError, match="whole number of steps"):
            sim.step(n)
    assert sim.ledger.removed == 0.0 and sim.picked is None and sim.steps == 0
    with pytest.raises(ValueError, match="finite"):
        sim.pos = np.full_like(sim.pos, np.nan)


def test_a_non_finite_state_never_reports_finite_numbers():
    sim = Simulation(Params(grid_size=10))
    sim.step(5)
    sim.pos[3] = np.nan   # written in place, past the setter
    assert not sim.finite()
    assert np.isnan(sim.energy().total) and np.isnan(sim.energy().potential)
    assert np.all(np.isnan(sim.forces()))
    assert sim.escaped() == 1


def test_a_blowup_at_the_first_step_reports_no_frame_and_compile_time_apart():
    import json
    r = run_cli("run", "--frames", "5", "--dt", "0.01", "--grid-size", "10", "--lambda", "100", "--force-limit",
                "1e6", "--json")
    report = json.loads(r.stdout)
    assert r.returncode == 3 and report["blowup"]["step"] == 1
    assert report["steps"] == 0 and report["frames"] == 0   # the failed frame is not counted
    r = run_cli("run", "--frames", "5", "--json")
    report = json.loads(r.stdout)
    assert report["compile_s"] >= 0 and report["wall_s"] < 5 and "interrupted" not in r.stderr
