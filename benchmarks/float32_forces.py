"""What float32 would buy the pair-force kernel, and what it would cost in accuracy (why the lab stays float64).

Usage: python benchmarks/float32_forces.py [--sizes 10000,1000000] [--steps 300] [--rounds 5]

For each size: the LAMMPS comparison's scene (`lab.vs_lammps.scene`) is run `--steps` steps so the lattice has
started to disorder, then three kernels compute the forces over the same neighbour list, in alternating rounds:
the production kernel (`sim.neighbors.half_list_forces`, float64); the same in float32 (positions relative to
the box centre, pair law and accumulation in float32); and "mixed" (the separations taken in float64 from the
float64 positions and narrowed, so they are exact to float32's relative precision whatever the box size; the
pair law in float32; each particle's sum in float32, added into float64 forces); and "deviation" (mixed, with
the law written without its cancellation: x^6 - x^3 = x^3 (x - 1)(x^2 + x + 1), x = r0^2 / r^2, and x - 1 from
r^2 - r0^2 taken in float64 and narrowed; each particle's sum in float64). Near the lattice spacing x^6 and x^3
are both about 1, so their float32 difference kept only 6e-8 of absolute precision whatever the force: the
error of the plain mixed kernel. All three are one kernel defined here (the lab does not ship it), compiled
for float32 and for float64 arrays. Printed: the best time of each (ns per particle), the ratios,
the float32 and mixed force errors as a fraction of the rms force (max over particles and rms), and the cost
per listed pair in ns and in cycles of one core at the nominal clock (/proc/cpuinfo, both cores busy), the
figure to hold against the core's peak. An experiment, not a test: the figures depend on the machine and its
load.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit, prange

from lab.vs_lammps import scene
from sim.forces import smoothing
from sim.neighbors import fold_side_buffers, half_list_forces


@njit(cache=True, parallel=True, fastmath={"contract", "arcp"}, error_model="numpy")
def half_list_forces32(spos, nl, lam, r0, force, side, deviation=False, acc_zero=np.float32(0.0)):
    """half_list_forces with the pair law in float32 on separations narrowed to float32, without the force limit
    (the scene's limit is out of reach). Given float32 positions, force and side (a float32 twin of nl.side) it
    is the all-float32 kernel; given float64 ones (nl.side itself) the "mixed" one: separations taken in float64
    and narrowed, each pair's force added into float64."""
    flat = nl.flat
    first = nl.first
    cnt = nl.cnt
    spans = nl.spans
    c = smoothing(lam, r0)
    r0sq = np.float32(c.r0sq)
    r0sq_64 = c.r0sq
    rc2 = np.float32(c.rc2)
    gc2 = np.float32(2.0 * c.g_c)
    l12 = np.float32(12.0 * lam)
    zero = np.float32(0.0)
    n = spos.shape[0]
    threads = spans.shape[0]
    for t in prange(threads):
        lo = (t * n) // threads
        hi = ((t + 1) * n) // threads
        sd = side[t]
        for k in range(lo, hi):
            force[k, 0] = zero
            force[k, 1] = zero
        for m in range(spans[t, 1] - hi):
            sd[m, 0] = zero
            sd[m, 1] = zero
        for k in range(lo, hi):
            xi = spos[k, 0]
            yi = spos[k, 1]
            fx = acc_zero  # the particle's own sum: float32, or float64 for the deviation kernel
            fy = acc_zero
            q0 = first[k]
            for q in range(q0, q0 + cnt[k]):
                m = flat[q]
                ddx = xi - spos[m, 0]
                ddy = yi - spos[m, 1]
                dx = np.float32(ddx)
                dy = np.float32(ddy)
                if deviation:  # loop-invariant: unswitched by the compiler
                    # The law without its cancellation: x^6 - x^3 = x^3 (x - 1) (x^2 + x + 1), x = r0^2 / r^2,
                    # with x - 1 = (r0^2 - r^2) / r^2 from r^2 - r0^2 taken in float64 and narrowed. Near the
                    # lattice spacing x^6 and x^3 are both about 1 and their difference small: in float32 that
                    # difference kept only the absolute precision of 1, 6e-8, whatever the force.
                    r2_64 = ddx * ddx + ddy * ddy
                    r2 = np.float32(r2_64)
                    inv = np.float32(1.0) / r2
                    x = r0sq * inv
                    x3 = x * x * x
                    xm1 = np.float32(r0sq_64 - r2_64) * inv
                    ff = l12 * x3 * xm1 * (x * x + x + np.float32(1.0)) * inv + gc2
                else:
                    r2 = dx * dx + dy * dy
                    inv = np.float32(1.0) / r2
                    x = r0sq * inv
                    x3 = x * x * x
                    ff = l12 * (x3 * x3 - x3) * inv + gc2
                ff = ff if r2 < rc2 else zero
                gx = ff * dx
                gy = ff * dy
                fx += gx
                fy += gy
                if m < hi:
                    force[m, 0] -= gx
                    force[m, 1] -= gy
                else:
                    sd[m - hi, 0] -= gx
                    sd[m - hi, 1] -= gy
            force[k, 0] += fx
            force[k, 1] += fy
    fold_side_buffers(force, side, spans)


def nominal_ghz() -> float:
    try:
        with open("/proc/cpuinfo") as f:
            return float(next(line for line in f if line.startswith("cpu MHz")).split(":")[1]) / 1000.0
    except (OSError, StopIteration, ValueError):
        return float("nan")


def best_times(kernels: dict, rounds: int, n: int) -> dict:
    """Each kernel's best time over `rounds` rounds (the kernels alternating within a round), in ns a particle;
    a round calls each kernel once untimed, then enough times for about 2e6 particle-evaluations."""
    reps = max(1, int(2e6 / n))
    best = {}
    for _ in range(rounds):
        for name, kernel in kernels.items():
            kernel()
            t0 = time.perf_counter()
            for _ in range(reps):
                kernel()
            best[name] = min(best.get(name, np.inf), (time.perf_counter() - t0) / reps / n * 1e9)
    return best


def measure(n_particles: int, steps: int, rounds: int) -> dict:
    sim = scene(int(round(n_particles ** 0.5)))
    sim.step(steps)
    sim.forces()  # the list and the sorted positions for the current state
    ws = sim._engine.ws  # the engine's own workspace: this experiment runs its kernel on the production list
    nl, spos = ws.nlist, ws.slots.pos
    law = sim.step_params().law
    pos32 = (spos - 0.5).astype(np.float32)
    force64 = np.zeros_like(spos)
    force32 = np.zeros_like(pos32)
    side32 = np.zeros(nl.side.shape, np.float32)
    force_mixed = np.zeros_like(spos)
    force_dev = np.zeros_like(spos)
    kernels = {
        "float64": lambda: half_list_forces(spos, nl, law, force64),
        "float32": lambda: half_list_forces32(pos32, nl, law.lam, law.r0, force32, side32),
        "mixed": lambda: half_list_forces32(spos, nl, law.lam, law.r0, force_mixed, nl.side),
        "deviation": lambda: half_list_forces32(spos, nl, law.lam, law.r0, force_dev, nl.side, True, 0.0),
    }
    best = best_times(kernels, rounds, sim.n)
    rms = np.sqrt(np.mean(np.sum(force64 ** 2, axis=1)))
    err = np.linalg.norm(force32 - force64, axis=1)
    err_mixed = np.linalg.norm(force_mixed - force64, axis=1)
    err_dev = np.linalg.norm(force_dev - force64, axis=1)
    pairs = float(nl.cnt.astype(np.int64).sum())
    threads = nl.spans.shape[0]
    per_pair = {name: ns * sim.n / pairs for name, ns in best.items()}  # ns per listed pair, all threads
    return {"particles": sim.n, "ns_float64": best["float64"], "ns_float32": best["float32"],
            "ns_mixed": best["mixed"], "speedup": best["float64"] / best["float32"],
            "speedup_mixed": best["float64"] / best["mixed"], "max_error": float(err.max() / rms),
            "rms_error": float(np.sqrt(np.mean(err ** 2)) / rms), "max_error_mixed": float(err_mixed.max() / rms),
            "rms_error_mixed": float(np.sqrt(np.mean(err_mixed ** 2)) / rms), "ns_deviation": best["deviation"],
            "speedup_deviation": best["float64"] / best["deviation"], "max_error_deviation": float(err_dev.max() / rms),
            "rms_error_deviation": float(np.sqrt(np.mean(err_dev ** 2)) / rms), "pairs_per_particle": pairs / sim.n,
            "ns_per_pair": per_pair,
            "cycles_per_pair": {name: ns * threads * nominal_ghz() for name, ns in per_pair.items()}}


def experiment_parser(doc: str) -> argparse.ArgumentParser:
    """The options of these experiments: --sizes, --steps (to disorder the lattice first), --rounds."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--sizes", default="10000,1000000")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    return ap


def main():
    args = experiment_parser(__doc__).parse_args()
    for n in (int(s) for s in args.sizes.split(",")):
        r = measure(n, args.steps, args.rounds)
        print(f"{r['particles']:,d} particles, {r['pairs_per_particle']:.1f} listed pairs each", flush=True)
        for name, ns, speedup, errors in (
                ("float64", r["ns_float64"], 1.0, None),
                ("float32", r["ns_float32"], r["speedup"], (r["max_error"], r["rms_error"])),
                ("mixed", r["ns_mixed"], r["speedup_mixed"], (r["max_error_mixed"], r["rms_error_mixed"])),
                ("deviation", r["ns_deviation"], r["speedup_deviation"],
                 (r["max_error_deviation"], r["rms_error_deviation"]))):
            error = "" if errors is None else f"  force error {errors[0]:.2e} max, {errors[1]:.2e} rms (of rms force)"
            print(f"  {name:9s} {ns:7.1f} ns/particle  x{speedup:4.2f}  {r['ns_per_pair'][name]:5.2f} ns/pair"
                  f"  {r['cycles_per_pair'][name]:5.1f} cycles/pair/core{error}", flush=True)


if __name__ == "__main__":
    main()
