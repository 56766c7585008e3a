"""Where a production step's time goes, per pass, and the force pass's cycles per pair against the machine's peak.

    python benchmarks/passes.py --sizes 10000,1000000

For each size: the bench scene of `particle-lab bench` (lab.bench.bench_scene: the seed's block, gravity and the
boundary on, obstacles off, the LJ time step) on the neighbour-list path, stepped in calls of bench's length.
It prints
- the whole step (wall time a step over calls of bench's length: list rebuilds, the per-call gather and
  scatter and everything else included);
- the force pass alone (`sim.neighbors.listed_pair_forces`, the half list, no sums), repeated on one state;
- a list rebuild from scratch (`sim.neighbors.rebuild_list`: sort into cells, gather, build; an upper bound of
  the in-step re-sort) times the rebuilds a step (the run's count over its steps);
- the rest: the step less those two (the fused kick, collision test and drift, the spring, the bookkeeping);
- the listed pairs and the share within the cutoff, and the force pass's cycles per listed pair and per pair
  within the cutoff, on all the cores it ran on, at the clock /proc/cpuinfo states (a VM may turbo: a floor);
- the peak: the pair law's arithmetic (PAIR_OPS operations and one division a pair) on the machine's vector
  width, two arithmetic ports a core; the division's throughput (DIV_CYCLES, per vector) is the tighter bound
  in double precision.
Wall-clock figures on a shared machine: compare rows of one run.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import numba  # noqa: E402
import numpy as np  # noqa: E402

from lab.bench import bench_scene  # noqa: E402
from sim.engine import threads_for  # noqa: E402
from sim.neighbors import listed_pair_forces, rebuild_list  # noqa: E402

# The force law's arithmetic a listed pair (sim.neighbors._block_forces, sim.forces.pair_ff and limited), besides
# the division 1 / r^2: dx, dy and r^2 (4, one a fused multiply-add), x = r0^2 / r^2 (1), x^3 (2),
# 12 lam (x^6 - x^3) / r^2 + 2 g_c (3, the first fused), the limit's test (3), the cutoff's select (2), the pair
# force's components (2), i's sums (2), j's updates (2).
PAIR_OPS = 21
# Cycles per vector division on Skylake-class cores (Agner Fog's tables: vdivpd ymm 8, zmm 16; vdivps ymm 5, zmm 10).
DIV_CYCLES = {("float64", 256): 8.0, ("float64", 512): 16.0, ("float32", 256): 5.0, ("float32", 512): 10.0}


def cpu_ghz() -> float:
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) / 1000.0
    return float("nan")


def vector_bits() -> int:
    with open("/proc/cpuinfo") as f:
        flags = next((line for line in f if line.startswith("flags")), "")
    return 512 if " avx512f" in flags else 256 if " avx2" in flags else 128


def peak_cycles_per_pair(dtype: str, bits: int) -> tuple[float, float]:
    """(by the arithmetic on two ports, by the division) cycles a pair on one core."""
    lanes = bits // (64 if dtype == "float64" else 32)
    return PAIR_OPS / (2 * lanes), DIV_CYCLES[(dtype, bits)] / lanes


def per_call(fn, seconds: float = 1.0) -> float:
    fn()
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        calls += 1
    return (time.perf_counter() - t0) / calls


def within_cutoff(sim, nl, spos, rows: int = 20_000) -> float:
    """The share of listed pairs closer than the cutoff (over at most `rows` slots, a fixed random sample)."""
    first, cnt, flat = nl.first, nl.cnt, nl.flat
    slots = np.arange(len(cnt))
    if len(cnt) > rows:
        slots = np.random.default_rng(0).choice(len(cnt), rows, replace=False)
    i = np.repeat(slots, cnt[slots])
    j = np.concatenate([flat[first[k]:first[k] + cnt[k]] for k in slots])
    d = spos[i] - spos[j]
    return float(np.mean((d * d).sum(axis=1) < sim.params.cutoff ** 2))


def measure(n: int, seconds: float) -> dict:
    sim = bench_scene(n, obstacles=False)
    per = max(1, min(200, int(2e6 / sim.n)))  # bench's call length
    sim.step(per)
    rebuilds0, t0, steps = sim.list_rebuilds, time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        sim.step(per)
        steps += per
    step_s = (time.perf_counter() - t0) / steps
    rebuilds_per_step = (sim.list_rebuilds - rebuilds0) / steps
    engine = sim._engine
    ws, p = engine.ws, sim.step_params()
    with threads_for(sim.n):
        threads = numba.get_num_threads()
        force_s = per_call(lambda: listed_pair_forces(ws, p.law, False), seconds)
        listed = int(ws.nlist.cnt.sum())
        share = within_cutoff(sim, ws.nlist, ws.slots.pos)
        rebuild_s = per_call(lambda: rebuild_list(sim.pos, ws, p), seconds / 2)  # the sim is not stepped again
    ghz = cpu_ghz()
    cycles = force_s * ghz * 1e9 * threads
    return {"particles": sim.n, "threads": threads, "step_ms": 1e3 * step_s, "force_ms": 1e3 * force_s,
            "rebuild_ms": 1e3 * rebuild_s, "rebuilds_per_step": rebuilds_per_step,
            "rest_ms": 1e3 * (step_s - force_s - rebuild_s * rebuilds_per_step),
            "listed_pairs": listed, "within_cutoff": share, "cycles_per_listed_pair": cycles / listed,
            "cycles_per_pair_within": cycles / (listed * share), "ghz": ghz}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,1000000")
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()
    bits = vector_bits()
    print(f"{os.cpu_count()} cores at {cpu_ghz():.2f} GHz (stated), {bits}-bit vectors")
    for dtype in ("float64", "float32"):
        arith, div = peak_cycles_per_pair(dtype, bits)
        arith2, div2 = peak_cycles_per_pair(dtype, 256)
        print(f"peak a pair, one core, {dtype}: {max(arith, div):.2f} cycles at {bits} bits (arithmetic {arith:.2f}, "
              f"division {div:.2f}); {max(arith2, div2):.2f} at 256 bits")
    print("particles  threads  step ms  force ms (share)  rebuild ms x per step  rest ms (share)  listed pairs  "
          "within rc  cycles/listed pair  cycles/pair within rc")
    for n in (int(s) for s in args.sizes.split(",")):
        r = measure(n, args.seconds)
        print(f"{r['particles']:>9,d}  {r['threads']:>7d}  {r['step_ms']:7.3f}  {r['force_ms']:7.3f} "
              f"({r['force_ms'] / r['step_ms']:4.0%})  {r['rebuild_ms']:8.3f} x {r['rebuilds_per_step']:.3f}     "
              f"{r['rest_ms']:7.3f} ({r['rest_ms'] / r['step_ms']:4.0%})  {r['listed_pairs']:>12,d}  "
              f"{r['within_cutoff']:8.0%}  {r['cycles_per_listed_pair']:18.1f}  {r['cycles_per_pair_within']:21.1f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
