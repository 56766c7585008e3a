"""Does a full neighbour list pay, and what makes it pay? A lead for issue #18's "SIMD where it pays".

Usage: python benchmarks/full_list.py [--sizes 10000,100000,1000000] [--steps 300] [--rounds 5]

The production kernel (`sim.neighbors.half_list_forces`) visits each listed pair once and writes -F into the
neighbour's force (or a thread's side buffer): a read-modify-write through a gathered index in every iteration.
A full list holds every pair twice (slot k's row: all slots within the list's reach, both sides), so a row's
loop only reads the neighbours and sums into two scalars, a loop LLVM may unroll and partly vectorise. The
rows here are made from the production half list (`full_from_half`), on the LAMMPS comparison's scene
(`lab.vs_lammps.scene`) stepped `--steps` steps, and timed against the production kernel (no sums, the force
limit as in production: out of this scene's reach):
- `strict`: the full list under the project's floating-point flags (contract and arcp only: every sum in its
  order) and the production law with its branch on the limit (`sim.forces.limited`);
- `reassoc`: the limit as a select (a clamp of ff between -L / r and L / r: a square root a pair, no branch) and
  reassociation allowed, so the two sums may be split across lanes (the results then depend on how the
  compiler split them, deterministically for one build);
- `fast`: the same with numba's fastmath=True (reassociation and also no NaN or infinity assumed: a coincident
  pair's inf would go unseen, which the blow-up guard relies on; measured, not proposed);
- `fast mixed`: `fast` with the law in float32 on the separations narrowed (the error of the law's cancellation,
  not the production mixed kernel's form).
Printed: ns per particle, the speed against the production kernel and the force error against it (max over
particles, of the rms force). An experiment: the lab does not ship these kernels, and the figures depend on the
machine and its load.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from lab.vs_lammps import scene
from sim.forces import limited, pair_ff, smoothing
from sim.neighbors import half_list_forces

try:
    from float32_forces import best_times, experiment_parser
except ImportError:  # run from elsewhere than benchmarks/
    from benchmarks.float32_forces import best_times, experiment_parser


@njit(cache=True)
def full_from_half(flat, first, cnt, n):
    """(rows, starts) of the full list: slot k's neighbours are rows[starts[k]:starts[k + 1]], both sides of
    every half-list pair."""
    degree = np.zeros(n, np.int64)
    for k in range(n):
        for q in range(first[k], first[k] + cnt[k]):
            degree[k] += 1
            degree[flat[q]] += 1
    starts = np.zeros(n + 1, np.int64)
    for k in range(n):
        starts[k + 1] = starts[k] + degree[k]
    rows = np.empty(starts[n], np.uint32)
    fill = starts[:n].copy()
    for k in range(n):
        for q in range(first[k], first[k] + cnt[k]):
            m = flat[q]
            rows[fill[k]] = m
            fill[k] += 1
            rows[fill[m]] = k
            fill[m] += 1
    return rows, starts


def _strict(spos, rows, starts, lam, r0sq, rc2, g_c, limit2, force):
    for k in prange(spos.shape[0]):
        xi = spos[k, 0]
        yi = spos[k, 1]
        fx = 0.0
        fy = 0.0
        for q in range(starts[k], starts[k + 1]):
            m = rows[q]
            dx = xi - spos[m, 0]
            dy = yi - spos[m, 1]
            r2 = dx * dx + dy * dy
            ff, _ = limited(pair_ff(r2, lam, r0sq, g_c), r2, limit2)
            ff = ff if r2 < rc2 else 0.0
            fx += ff * dx
            fy += ff * dy
        force[k, 0] = fx
        force[k, 1] = fy


def _select(spos, rows, starts, lam, r0sq, rc2, g_c, limit2, force):
    l12 = 12.0 * lam
    gc2 = 2.0 * g_c
    for k in prange(spos.shape[0]):
        xi = spos[k, 0]
        yi = spos[k, 1]
        fx = 0.0
        fy = 0.0
        for q in range(starts[k], starts[k + 1]):
            m = rows[q]
            dx = xi - spos[m, 0]
            dy = yi - spos[m, 1]
            r2 = dx * dx + dy * dy
            inv = 1.0 / r2
            x = r0sq * inv
            x3 = x * x * x
            lim = np.sqrt(limit2 * inv)
            ff = min(max(l12 * (x3 * x3 - x3) * inv + gc2, -lim), lim)
            ff = ff if r2 < rc2 else 0.0
            fx += ff * dx
            fy += ff * dy
        force[k, 0] = fx
        force[k, 1] = fy


def _select_mixed(spos, rows, starts, lam, r0sq, rc2, g_c, limit2, force):
    l12 = np.float32(12.0 * lam)
    gc2 = np.float32(2.0 * g_c)
    r0sq32 = np.float32(r0sq)
    rc232 = np.float32(rc2)
    limit232 = np.float32(limit2)
    zero = np.float32(0.0)
    for k in prange(spos.shape[0]):
        xi = spos[k, 0]
        yi = spos[k, 1]
        fx = np.float32(0.0)
        fy = np.float32(0.0)
        for q in range(starts[k], starts[k + 1]):
            m = rows[q]
            dx = np.float32(xi - spos[m, 0])
            dy = np.float32(yi - spos[m, 1])
            r2 = dx * dx + dy * dy
            inv = np.float32(1.0) / r2
            x = r0sq32 * inv
            x3 = x * x * x
            lim = np.sqrt(limit232 * inv)
            ff = min(max(l12 * (x3 * x3 - x3) * inv + gc2, -lim), lim)
            ff = ff if r2 < rc232 else zero
            fx += ff * dx
            fy += ff * dy
        force[k, 0] = fx
        force[k, 1] = fy


# Compiled here, not cached: one Python function under several sets of flags
STRICT = {"contract", "arcp"}
KERNELS = {
    "strict": njit(parallel=True, fastmath=STRICT, error_model="numpy")(_strict),
    "reassoc": njit(parallel=True, fastmath=STRICT | {"reassoc"}, error_model="numpy")(_select),
    "fast": njit(parallel=True, fastmath=True, error_model="numpy")(_select),
    "fast mixed": njit(parallel=True, fastmath=True, error_model="numpy")(_select_mixed),
}


def measure(n_particles: int, steps: int, rounds: int) -> dict:
    sim = scene(int(round(n_particles ** 0.5)))
    sim.step(steps)
    sim.forces()  # the list and the sorted positions for the current state
    ws = sim._engine.ws  # the engine's own workspace: the production list
    nl, spos = ws.nlist, ws.slots.pos
    law = sim.step_params().law
    c = smoothing(law.lam, law.r0)
    rows, starts = full_from_half(nl.flat, nl.first, nl.cnt, sim.n)
    out = {name: np.zeros_like(spos) for name in ["production"] + list(KERNELS)}
    kernels = {"production": lambda: half_list_forces(spos, nl, law, out["production"])}
    for name, kernel in KERNELS.items():
        kernels[name] = (lambda kernel, f: lambda: kernel(spos, rows, starts, law.lam, c.r0sq, c.rc2, c.g_c,
                                                           law.limit ** 2, f))(kernel, out[name])
    best = best_times(kernels, rounds, sim.n)
    rms = np.sqrt(np.mean(np.sum(out["production"] ** 2, axis=1)))
    return {"particles": sim.n, "rows": {name: {
        "ns_per_particle": ns, "speedup": best["production"] / ns,
        "max_error": float(np.linalg.norm(out[name] - out["production"], axis=1).max() / rms)}
        for name, ns in best.items()}}


def main():
    args = experiment_parser(__doc__).parse_args()
    for n in (int(s) for s in args.sizes.split(",")):
        r = measure(n, args.steps, args.rounds)
        print(f"{r['particles']:,d} particles", flush=True)
        for name, row in r["rows"].items():
            print(f"  {name:11s} {row['ns_per_particle']:7.1f} ns/particle  x{row['speedup']:4.2f}  "
                  f"error {row['max_error']:.1e} (of the rms force)", flush=True)


if __name__ == "__main__":
    main()
