"""The path to LAMMPS: a scene exported and run by LAMMPS on 1 and 2 MPI ranks agrees with the lab's own run to
rounding; its dump imported is a recording with every frame and every particle; what LAMMPS cannot reproduce is
refused one line each with exit code 2, or mapped and listed with --approximate."""

import json
import os
import re
import subprocess

import numpy as np
import pytest

from conftest import run_cli
from lab.lammps_export import command, export, unsupported
from lab.lammps_import import read_frames
from lab.recorder import ENERGY_TERMS
from lab.vs_lammps import find_lammps
from sim import Params, Simulation

STEPS = 1000
needs_lammps = pytest.mark.skipif(find_lammps() is None and not os.environ.get("CI"),
                                  reason="LAMMPS (the [bench] extra) is not installed")


def scene():
    """400 particles with gravity, walls on with friction 1, no obstacles; a little heat so that they move."""
    sim = Simulation(Params(grid_size=20, obstacles_on=False, friction=1.0))
    sim.vel = np.random.default_rng(5).normal(0.0, 0.02, sim.vel.shape)
    return sim


def thermo(stdout):
    rows = re.findall(r"^\s*(\d+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s*$", stdout, re.M)
    return {int(r[0]): tuple(map(float, r[1:])) for r in rows}


@pytest.fixture(scope="module")
def lab_run():
    sim = scene()
    start = sim.capture()
    sim.step(STEPS)
    return start, sim


@needs_lammps
@pytest.mark.parametrize("ranks", [1, 2])
def test_lammps_runs_the_exported_scene_as_the_lab_does(lab_run, tmp_path, ranks):
    start, lab = lab_run
    sim = Simulation.from_state(start)
    info = export(sim, tmp_path, STEPS, 100, approximate=True)  # the walls are mapped: no particle reaches one
    r = subprocess.run(command(ranks), cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert re.search(rf"Loop time of \S+ on {ranks} procs for {STEPS} steps with 400 atoms", r.stdout)
    frames = list(read_frames(tmp_path / "dump.lammpstrj"))
    assert [f.step for f in frames] == list(range(0, STEPS + 1, 100))
    last = frames[-1]
    r0 = lab.params.spacing
    moved = np.abs(lab.pos - start.engine.pos).max() / r0
    assert moved > 0.3  # a run that goes somewhere (gravity, heat): the agreement is not that of a still block
    assert np.abs(last.pos - lab.pos).max() <= 1e-8 * r0
    assert np.abs(last.vel - lab.vel).max() <= 1e-8 * np.abs(lab.vel).max()
    t, ke, pe = thermo(r.stdout)[STEPS]
    e = lab.energy()
    assert t == pytest.approx(lab.time, rel=1e-12)
    assert ke == pytest.approx(e.kinetic, rel=1e-8) and pe == pytest.approx(e.potential, rel=1e-8)
    assert any("wall/reflect" in line for line in info["approximations"])


@needs_lammps
def test_a_dump_imported_is_a_recording_with_every_frame_and_every_particle(tmp_path):
    from test_recorder import read_frames as recorded_frames, verify
    out = tmp_path / "lammps"
    r = run_cli("run", "--engine", "lammps", "--ranks", "2", "--frames", "20", "--steps-per-frame", "10",
                "--grid-size", "20", "--no-obstacles", "--friction", "1", "--approximate", "--json",
                "--record", tmp_path / "cluster.rrd", "--lammps-dir", out, timeout=600)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    ours = json.loads(run_cli("run", "--frames", "20", "--steps-per-frame", "10", "--grid-size", "20",
                              "--no-obstacles", "--friction", "1", "--json").stdout)
    assert set(ours) - {"recording", "recorded_frames"} <= set(report)  # the lab run's summary, every key
    assert report["engine"] == "lammps" and report["steps"] == 200 and report["recorded_frames"] == 21
    assert report["energy_final"] == pytest.approx(ours["energy_final"], rel=1e-8)
    verify(tmp_path / "cluster.rrd")
    frames = recorded_frames(tmp_path / "cluster.rrd")
    assert sorted(frames) == list(range(21))
    dumped = list(read_frames(out / "dump.lammpstrj"))
    for k in (0, 10, 20):
        pos = np.array(frames[k]["/world/particles:Points2D:positions"])
        assert pos.shape == (400, 2)
        np.testing.assert_allclose(pos, dumped[k].pos, rtol=1e-6, atol=1e-7)  # stored as float32
        lammps_ke, lammps_pe = frames[k]["/metrics/lammps:Scalars:scalars"]  # LAMMPS' thermo, from its log
        lab_terms = dict(zip(ENERGY_TERMS, frames[k]["/metrics/energy:Scalars:scalars"]))  # the lab's reading
        assert lammps_ke == pytest.approx(lab_terms["kinetic"], rel=1e-9, abs=1e-12)
        assert lammps_pe == pytest.approx(lab_terms["potential"], rel=1e-9)
    # The importer on its own, with the params export-lammps left beside the dump: the same recording.
    r = run_cli("import-lammps", out / "dump.lammpstrj", "--out", tmp_path / "again.rrd")
    assert r.returncode == 0, r.stderr
    assert sorted(recorded_frames(tmp_path / "again.rrd")) == list(range(21))


def test_the_dump_reader_streams_frames_in_id_order_and_names_a_bad_line(tmp_path):
    dump = tmp_path / "d.lammpstrj"
    frame = ("ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n3\nITEM: BOX BOUNDS ff ff pp\n0 1\n0 1\n-0.5 0.5\n"
             "ITEM: ATOMS vy id x y vx\n0.3 3 0.7 0.8 0.03\n0.1 1 0.1 0.2 0.01\n0.2 2 0.4 0.5 0.02\n")
    dump.write_text(frame.format(step=0) + frame.format(step=10))
    frames = list(read_frames(dump))
    assert [f.step for f in frames] == [0, 10]
    np.testing.assert_array_equal(frames[1].pos, [[0.1, 0.2], [0.4, 0.5], [0.7, 0.8]])
    np.testing.assert_array_equal(frames[1].vel, [[0.01, 0.1], [0.02, 0.2], [0.03, 0.3]])
    dump.write_text(frame.format(step=0).replace("vy id x y vx", "id x y"))
    r = run_cli("import-lammps", dump, "--out", tmp_path / "x.rrd")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "no column vx, vy" in r.stderr and ":9:" in r.stderr


def test_what_lammps_cannot_reproduce_is_refused_one_line_each(tmp_path):
    r = run_cli("export-lammps", "--out", tmp_path / "demo")  # the seed's demo: floor, walls, friction, obstacles
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 4 and all(line.startswith("particle-lab: error: not reproducible in LAMMPS") for line in lines)
    features = [line.split("without --approximate: ", 1)[1] for line in lines]
    for feature in ("floor", "walls and ceiling", "friction = 0.5", "box obstacles"):
        assert sum(f.startswith(feature) for f in features) == 1, feature
    assert not (tmp_path / "demo").exists()  # nothing written
    r = run_cli("export-lammps", "--out", tmp_path / "b", "--no-boundary", "--no-obstacles", "--friction", "1",
                "--integrator", "euler", "--thermostat", "0.01")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 3
    assert any("heat bath" in line for line in lines) and any("integrator euler" in line for line in lines)
    assert any("drag spring" in line for line in unsupported(Params(), picked=3))
    r = run_cli("export-lammps", "--out", tmp_path / "c", "--steps", "0")
    assert r.returncode == 2 and "--steps = 0" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_approximate_maps_each_feature_and_lists_it_in_the_script(tmp_path):
    r = run_cli("export-lammps", "--out", tmp_path, "--approximate", "--steps", "50", "--dump-every", "5")
    assert r.returncode == 0, r.stderr
    script = (tmp_path / "in.lab").read_text()
    header = [line for line in script.splitlines() if line.startswith("#  - ")]
    assert len(header) == 4
    assert "fix walls all wall/reflect xlo EDGE xhi EDGE ylo EDGE yhi EDGE" in script
    assert script.count("all wall/region") == 2 and "fix gravity all addforce 0.0 -1.0 0.0" in script
    assert "run 50" in script and "dump frames all custom 5" in script
    assert json.loads((tmp_path / "lab.json").read_text())["params"]["grid_size"] == 3
    assert "mpiexec" in (tmp_path / "README.txt").read_text()
    table = (tmp_path / "pair.table").read_text().splitlines()
    assert table[2] == "LAB" and table[3].startswith("N 20000 RSQ ")


@needs_lammps
def test_every_approximation_runs_in_lammps_a_snapshot_with_a_dragged_particle_too(tmp_path):
    # The demo (floor, walls, friction, obstacles) with the heat bath, saved while particle 4 is dragged.
    sim = Simulation(Params(thermostat_on=True, thermostat_target=0.01))
    sim.step(200)
    sim.pick(*sim.pos[4], radius=0.01)
    sim.drag_to(0.3, 0.7)
    sim.step(10)
    snapshot = sim.save(tmp_path / "dragged.npz")
    r = run_cli("export-lammps", "--load", snapshot, "--out", tmp_path / "refused")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 6  # floor, walls, friction, boxes, spring, bath
    r = run_cli("export-lammps", "--load", snapshot, "--out", tmp_path / "run", "--approximate", "--steps", "200",
                "--dump-every", "50")
    assert r.returncode == 0, r.stderr
    script = (tmp_path / "run" / "in.lab").read_text()
    assert "group picked id 5" in script and "spring tether" in script and "temp/csvr" in script
    run = subprocess.run(command(2), cwd=tmp_path / "run", capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    frames = list(read_frames(tmp_path / "run" / "dump.lammpstrj"))
    assert len(frames) == 5 and np.isfinite(frames[-1].pos).all()
    assert json.loads((tmp_path / "run" / "lab.json").read_text())["start_steps"] == 210
