"""The first start after an install: the kernels compiled on small scenes, in the background, while the panel says so.

Contract. `kernels_cached()` says whether numba's cache holds the physics kernels already (None when that cannot
be told: the cache locator is numba's private API). `warm_up()` runs, on two small scenes (one on the brute-force
path, one on the neighbour list, with gravity, walls and obstacles), what a panel frame runs: steps, the pair sums,
the instruments, the partition, the colours and the drawing; numba compiles each kernel once and caches it, so
the real scene then starts at once. `WarmUp()` does that on a thread of its own: `done`, `seconds` (so far or in
all) and `error` (what went wrong, if anything). `seconds_since_process_start()` is the wall time since the
process began (Linux), what a person waits for the first frame. A kernel called while another thread compiles waits for it
(numba's compiler lock), so nothing else may run kernels until `done`.
"""

from __future__ import annotations

import os
import threading
import time


def kernels_cached() -> bool | None:
    try:
        from sim.engine import advance
        return os.path.exists(advance._cache._cache_file._index_path)
    except Exception:
        return None


def warm_up():
    from sim import Params, Simulation

    from .instrument_plots import speed_plot
    from .palette import packed_colors, speed_scale
    from .raster import View, blank
    from .renderer import SceneRenderer
    import numpy as np
    for n in (3, 5):  # 9 particles take the brute-force path, 25 the neighbour list
        sim = Simulation(Params(grid_size=n))
        sim.step(2)
        sim.pair_sums()
        sim.step(2)
        sim.measure()
        renderer = SceneRenderer(View(64))
        for partition in (False, True):
            sim.apply_live(sim.params.replace(show_partition=partition))
            renderer.draw(sim, blank(64))
        speed_plot(sim.vel)
        packed_colors(sim, False, speed_scale(sim.params), np.empty(sim.n, np.uint32))


def seconds_since_process_start() -> float | None:
    """Wall seconds since this process started (Linux: /proc), for the time to the first drawn frame."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class WarmUp:
    def __init__(self, work=warm_up):
        self.done = False
        self.error = None
        self._started = time.perf_counter()
        self._ended = None
        self._thread = threading.Thread(target=self._run, args=(work,), name="particle-lab warm-up", daemon=True)
        self._thread.start()

    def _run(self, work):
        try:
            work()
        except Exception as e:  # the real scene will meet it again and say so; the panel must not hang
            self.error = f"{type(e).__name__}: {e}"
        finally:
            self._ended = time.perf_counter()
            self.done = True

    @property
    def seconds(self) -> float:
        return (self._ended or time.perf_counter()) - self._started
