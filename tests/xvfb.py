"""A real X server for tests: start Xvfb on a free display, or skip (locally) / fail (CI) without it."""

import contextlib
import os
import shutil
import subprocess
import time

import pytest


@contextlib.contextmanager
def xvfb_display(width=1280, height=800):
    if shutil.which("Xvfb") is None:
        if os.environ.get("CI"):
            pytest.fail("Xvfb is not installed (CI must install xvfb)")
        pytest.skip("Xvfb is not installed")
    for number in range(90, 140):
        if not os.path.exists(f"/tmp/.X11-unix/X{number}") and not os.path.exists(f"/tmp/.X{number}-lock"):
            break
    proc = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", f"{width}x{height}x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            if os.path.exists(f"/tmp/.X11-unix/X{number}"):
                break
            time.sleep(0.05)
        else:
            pytest.fail("Xvfb did not start")
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def image_stats(path):
    """(width, height, number of distinct colours, standard deviation of the pixels) of a PNG."""
    import numpy as np
    from PIL import Image
    img = np.asarray(Image.open(path).convert("RGB"))
    flat = img.reshape(-1, 3)
    distinct = len(np.unique(flat[:: max(1, len(flat) // 200_000)], axis=0))
    return img.shape[1], img.shape[0], distinct, float(img.std())
