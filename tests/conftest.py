"""Shared fixtures: small known systems (HOOMD style) and an output folder a person can look at."""

import os
import pathlib
import signal
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUTPUT = pathlib.Path(os.environ.get("PARTICLE_LAB_TEST_OUTPUT", ROOT / "test-output"))


@pytest.fixture(autouse=True, scope="session")
def sigint_raises():
    """Ctrl-C raises KeyboardInterrupt in the suite however it was started: a suite started in the background by a
    shell without job control inherits SIGINT ignored, and a test that stops a billion-step call with SIGINT
    (test_faults) then waited forever."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield


@pytest.fixture(scope="session")
def output_dir():
    OUTPUT.mkdir(parents=True, exist_ok=True)
    return OUTPUT


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


class FakeClock:
    """A clock that moves only when a test says so (`now`, seconds)."""

    def __init__(self, now=100.0):
        self.now = now

    def __call__(self):
        return self.now


def run_cli(*args, timeout=300, env=None):
    """Run `python -m lab ARGS` and return the CompletedProcess (text mode)."""
    return subprocess.run([sys.executable, "-m", "lab", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)
