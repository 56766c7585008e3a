"""The Rerun viewer as the lab starts it: this environment's own, on a display, listening on this machine only.

Contract. `viewer_executable()` is the `rerun` binary of this environment (the one `pip install rerun-sdk` put
beside the interpreter), found without PATH. `display_available()` is (True, "") where a window can open, else
(False, why). `spawn_viewer(port=VIEWER_PORT, timeout=...)` starts a viewer whose gRPC server listens on
127.0.0.1:port only, unless something listens there already (a viewer the user started), and returns its process
(or None) once it listens; its URL for `RecordingStream.connect_grpc` is `viewer_url(port)`. No display, a
viewer that exits before it listens, or one that does not listen within `timeout` seconds raises ViewerError
with one line (the viewer's own first error line where it gave one). `replay_command(path)` is the command that
opens a recording in a viewer bound the same way.
Why not Rerun's own `spawn`: its viewer listens on every interface (0.0.0.0:9876), so anyone on the network
could stream into it or read from it; the lab binds every server it starts to 127.0.0.1.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
import time

VIEWER_PORT = 9876  # Rerun's default: a viewer the user started by hand is found there
BIND = "127.0.0.1"


class ViewerError(Exception):
    """The viewer could not be started (one line)."""


def viewer_executable() -> str:
    beside = pathlib.Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


def display_available() -> tuple[bool, str]:
    """(True, "") if a window can open here, else (False, why)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False, "DISPLAY is not set"
    return True, ""


def viewer_url(port: int = VIEWER_PORT) -> str:
    return f"rerun+http://{BIND}:{port}/proxy"


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex((BIND, port)) == 0


def spawn_viewer(port: int = VIEWER_PORT, timeout: float = 30.0) -> subprocess.Popen | None:
    """Start a viewer listening on 127.0.0.1:`port` (see the module), unless one listens there already; returns
    its process (None: the one there was used). It runs on after this process ends, as Rerun's own spawn's does."""
    if _listening(port):
        return None
    ok, why = display_available()
    if not ok:
        raise ViewerError(f"no display to open a viewer on ({why}); record to a file with --record and replay it "
                          f"where there is one")
    with tempfile.TemporaryFile() as errors:
        viewer = subprocess.Popen([viewer_executable(), "--port", str(port), "--bind", BIND],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=errors,
                                  env={**os.environ, "RERUN_APP_ONLY": "true"}, start_new_session=True)
        end = time.monotonic() + timeout
        while not _listening(port):
            if viewer.poll() is not None:
                errors.seek(0)
                lines = [ln for ln in errors.read().decode(errors="replace").splitlines() if ln.strip()]
                raise ViewerError(f"the Rerun viewer exited with code {viewer.returncode} before it listened"
                                  + (f" ({lines[0].strip()})" if lines else ""))
            if time.monotonic() > end:
                viewer.kill()
                raise ViewerError(f"the Rerun viewer did not listen on {BIND}:{port} within {timeout:g} s")
            time.sleep(0.05)
    return viewer


def replay_command(path) -> list[str]:
    """The command that opens recording `path` in a viewer (its server, too, on 127.0.0.1 only)."""
    # An absolute path never reads as an option of the viewer (a file named -h.rrd is a file).
    return [viewer_executable(), "--bind", BIND, str(pathlib.Path(path).resolve())]
