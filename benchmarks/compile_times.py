"""Where a first start's compile goes: the panel's warm-up (lab.warmup) on an empty numba cache, in a fresh
process, with numba's compile events recorded; prints the total and the kernels that take longest.

Each row is one compiled specialisation and its own seconds (the time inside it less the kernels it compiled
on the way: numba compiles a callee inside its caller's compile). Run: python benchmarks/compile_times.py [TOP]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

CHILD = r"""
import collections, sys, time
from numba.core import event
started = time.perf_counter()
with event.install_recorder("numba:compile") as rec:
    from lab.warmup import warm_up
    warm_up()
total = time.perf_counter() - started
stack, own, count = [], collections.defaultdict(float), collections.Counter()
for t, e in rec.buffer:
    name = e.data["dispatcher"].py_func.__module__ + "." + e.data["dispatcher"].py_func.__qualname__
    if e.is_start:
        stack.append([name, t, 0.0])
    else:
        name, t0, inner = stack.pop()
        own[name] += (t - t0) - inner
        count[name] += 1
        if stack:
            stack[-1][2] += t - t0
print(f"warm-up {total:.1f} s in all, {sum(own.values()):.1f} s of it compiling {sum(count.values())} "
      f"specialisations of {len(own)} functions")
top = int(sys.argv[1])
for name, seconds in sorted(own.items(), key=lambda kv: -kv[1])[:top]:
    print(f"{seconds:7.2f} s  {count[name]:3d}x  {name}")
by_module = collections.defaultdict(float)
for name, seconds in own.items():
    by_module[name.rsplit(".", 1)[0].split(".<locals>")[0].rsplit(".", 1)[0] if "." in name else name] += seconds
print("by module:", ", ".join(f"{m} {s:.1f} s" for m, s in sorted(by_module.items(), key=lambda kv: -kv[1])))
"""


def main(top: int = 20) -> int:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, XDG_CACHE_HOME=cache, NUMBA_CACHE_DIR=os.path.join(cache, "numba"))
        return subprocess.run([sys.executable, "-c", CHILD, str(top)], env=env).returncode


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 20))
