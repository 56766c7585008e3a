"""Compare `particle-lab bench` of two source trees, interleaved in one run (for changes to a hot path).

    git worktree add ../before HEAD~1
    python benchmarks/interleaved.py ../before . --rounds 3

Each round runs `python -m lab bench --json` once per size in each tree, alternating which tree goes first, so a
noisy moment of the shared machine hits both alike; the table gives each tree's median particle-steps/s per
size and the ratio new / old (with the per-round ratios beside it). Each tree imports its own `sim` and `lab`
(PYTHONPATH) and keeps its own numba cache; run each tree once beforehand so no round pays for compiling.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys


def bench_once(tree: pathlib.Path, size: int, seconds: float) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-m", "lab", "bench", "--json", "--sizes", str(size), "--seconds",
                          str(seconds)], cwd=tree, env=env, capture_output=True, text=True, check=True).stdout
    rows = [r for r in json.loads(out) if not r["obstacles"]]
    return rows[0]["particle_steps_per_s"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=pathlib.Path)
    ap.add_argument("new", type=pathlib.Path)
    ap.add_argument("--sizes", default="1000,10000,100000,1000000")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    rates = {(name, n): [] for name in trees for n in sizes}
    for r in range(args.rounds):
        order = ("old", "new") if r % 2 == 0 else ("new", "old")
        for n in sizes:
            for name in order:
                rates[name, n].append(bench_once(trees[name], n, args.seconds))
            print(f"round {r + 1}  {n:>9,d}  old {rates['old', n][-1]:.3e}  new {rates['new', n][-1]:.3e}  "
                  f"ratio {rates['new', n][-1] / rates['old', n][-1]:.3f}", flush=True)
    print("\nparticles   old p-steps/s   new p-steps/s   new/old (per round)")
    for n in sizes:
        old, new = statistics.median(rates["old", n]), statistics.median(rates["new", n])
        per_round = ", ".join(f"{b / a:.3f}" for a, b in zip(rates["old", n], rates["new", n]))
        print(f"{n:>9,d}   {old:>13.3e}   {new:>13.3e}   {new / old:.3f} ({per_round})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
