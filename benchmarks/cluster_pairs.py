"""Does a SIMD-friendly cluster-pair layout pay in numba? The measurement issue #18 asks for before any shipping.

Usage: python benchmarks/cluster_pairs.py [--sizes 10000,1000000] [--steps 300] [--rounds 5]

The production kernel (`sim.neighbors.half_list_forces`) visits each listed pair once, gathering the neighbour's
coordinates by index: a scalar loop, 19-25 cycles a listed pair on this machine (benchmarks/float32_forces.py),
5-10x off what the pair law's 20 flops would take in SIMD lanes. GROMACS' nbnxm layout is the known way out:
group the (cell-sorted) particles into clusters of C, list cluster pairs instead of particle pairs, and compute
every C x C block of pairs with the j-cluster's coordinates contiguous, so the inner loop over the j lanes is
straight-line arithmetic with a mask (r^2 < rc^2) instead of a gather and a branch. It computes more pairs than
needed (those of a block beyond the cutoff) and wins only if the compiler vectorises the lanes.

This experiment builds the cluster-pair list from the production neighbour list (the cluster pairs that hold a
listed pair, each once: I <= J; so the same pairs within the cutoff are summed, none twice), and times, on the
LAMMPS comparison's scene stepped `--steps` steps (`lab.vs_lammps.scene`):
- `float64`: the production kernel;
- `clusters64`: the cluster-pair kernel in float64;
- `clusters32`: the same in float32, on coordinates relative to each cluster's first particle (the offset between
  two clusters taken in float64 and narrowed, so a separation keeps float32's relative precision in any box: the
  absolute coordinates of a 1,000 r0 box leave 14 bits), each particle's sum added into float64.
Each kernel's forces are compared with the production kernel's (max and rms error over particles, of the rms
force; a cluster of four consecutive slots that spans the end of a row of cells is not compact, and its relative
coordinates are then as coarse as absolute ones: the float32 error at 1M). Also timed: `full64` and `full32`,
the cluster pairs both ways, each pair computed twice with no j-side stores (those stop numba's vectoriser: it
cannot rule out that they alias the loads). The pair law is the smoothed one without the force limit (the
scene's limit is out of reach). Printed:
ns per particle, the speed against float64, ns and cycles (one core, nominal clock) per listed pair and per
computed block pair, and the fraction of computed pairs within the cutoff. An experiment: the lab does not ship
these kernels, and the figures depend on the machine and its load.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from lab.vs_lammps import scene
from sim.forces import smoothing
from sim.neighbors import half_list_forces

C = 4  # particles a cluster (the SIMD lanes of the inner loop)

try:
    from float32_forces import best_times, experiment_parser, nominal_ghz
except ImportError:  # run from elsewhere than benchmarks/
    from benchmarks.float32_forces import best_times, experiment_parser, nominal_ghz


@njit(cache=True)
def cluster_list(nl, n, c):
    """(first, flat) of the cluster pairs: for each cluster I (slots c I .. c I + c - 1), itself (its own pairs,
    i < j) and the clusters J > I holding a slot that one of I's slots lists (the half list's pairs are
    (k, m > k), so J = m // c >= I), each once."""
    clusters = (n + c - 1) // c
    seen = np.full(clusters, -1, np.int64)
    first = np.zeros(clusters + 1, np.int64)
    flat = np.empty(16 * clusters + 16, np.int64)
    count = 0
    for i in range(clusters):
        first[i] = count
        seen[i] = i
        flat, count = _append(flat, count, i)
        for k in range(i * c, min(i * c + c, n)):
            for q in range(nl.first[k], nl.first[k] + nl.cnt[k]):
                j = nl.flat[q] // c
                if seen[j] != i:
                    seen[j] = i
                    flat, count = _append(flat, count, j)
    first[clusters] = count
    return first, flat[:count]


@njit(cache=True, inline="always")
def _append(flat, count, j):
    if count == flat.shape[0]:
        grown = np.empty(2 * flat.shape[0], np.int64)
        grown[:count] = flat[:count]
        flat = grown
    flat[count] = j
    return flat, count + 1


@njit(cache=True, inline="always")
def law_constants(lam, r0, one):
    """(r0^2, rc^2, 2 G_c, 12 lambda, 0) of the smoothed law (sim.forces) in the type of `one`."""
    sm = smoothing(lam, r0)
    return one * sm.r0sq, one * sm.rc2, one * (2.0 * sm.g_c), one * (12.0 * lam), one - one


@njit(cache=True, inline="always")
def pair_ff(r2, one, r0sq, l12, gc2):
    """sim.forces.pair_ff in the type of `one`, with the constants of law_constants."""
    inv = one / r2
    x = r0sq * inv
    x3 = x * x * x
    return l12 * (x3 * x3 - x3) * inv + gc2


@njit(cache=True, inline="always")
def own_coordinates(spos, k, ref, own):
    """Slot k's coordinates relative to slot `ref`, narrowed as `pack` narrows them: through `own`, a scratch
    array of the kernel's type (one * x would stay float64, and a slot's pair with itself would not cancel)."""
    own[0] = spos[k, 0] - spos[ref, 0]
    own[1] = spos[k, 1] - spos[ref, 1]
    return own[0], own[1]


@njit(cache=True)
def pack_offsets(first, c):
    """Where each cluster's packed j slots start: c slots for each of its cluster pairs."""
    clusters = first.shape[0] - 1
    start = np.zeros(clusters + 1, np.int64)
    for i in range(clusters):
        start[i + 1] = start[i] + c * (first[i + 1] - first[i])
    return start


@njit(cache=True, parallel=True)
def pack(spos, first, flat, start, c, one, px, py, pidx):
    """For each cluster I, the coordinates of the slots of its J clusters one after another (px, py: relative to
    I's first slot, taken in float64 and narrowed to the type of `one`, so a separation keeps the type's relative
    precision in any box) and their slot numbers (pidx; padding past the last slot: -1). Once per force call,
    a gather of c slots a cluster pair, where the production kernel gathers one a listed pair."""
    n = spos.shape[0]
    clusters = first.shape[0] - 1
    for i in prange(clusters):
        rx = spos[i * c, 0]
        ry = spos[i * c, 1]
        at = start[i]
        for q in range(first[i], first[i + 1]):
            j0 = flat[q] * c
            for jj in range(c):
                k = j0 + jj
                if k < n:
                    px[at] = one * (spos[k, 0] - rx)
                    py[at] = one * (spos[k, 1] - ry)
                    pidx[at] = k
                else:
                    px[at] = one * 1e6
                    py[at] = one * 1e6
                    pidx[at] = -1
                at += 1


# fastmath with reassociation: the sum over the j lanes is a reduction, which the vectoriser may reorder only so
# (the order is still fixed by the compiled code: deterministic, if not the production kernel's).
@njit(cache=True, parallel=True, fastmath={"reassoc", "contract", "arcp", "nsz"}, error_model="numpy")
def cluster_forces(spos, first, start, px, py, pidx, c, one, lam, r0, threads, buf, fjx, fjy):
    """Forces of the cluster pairs into buf[t] (a float64 buffer a thread, slot order): for each slot of a
    cluster I, one loop over I's packed j slots (contiguous: what the vectoriser needs), the pairs masked by the
    cutoff and by j's slot > i's (each pair once); the j sides summed in fjx, fjy (packed, the kernel's type)
    and scattered once per cluster."""
    n = spos.shape[0]
    clusters = first.shape[0] - 1
    r0sq, rc2, gc2, l12, zero = law_constants(lam, r0, one)
    for t in prange(threads):
        b = buf[t]
        for k in range(n):
            b[k, 0] = 0.0
            b[k, 1] = 0.0
        lo = (t * clusters) // threads
        hi = ((t + 1) * clusters) // threads
        own = np.empty(2, px.dtype)  # (own_coordinates)
        for i in range(lo, hi):
            a0 = start[i]
            a1 = start[i + 1]
            for a in range(a0, a1):
                fjx[a] = zero
                fjy[a] = zero
            for ii in range(c):
                k = i * c + ii
                if k >= n:
                    break
                xi, yi = own_coordinates(spos, k, i * c, own)
                fx = zero
                fy = zero
                for a in range(a0, a1):  # the SIMD loop: contiguous loads and stores, a mask, no branch
                    dx = xi - px[a]
                    dy = yi - py[a]
                    r2 = dx * dx + dy * dy
                    ff = pair_ff(r2, one, r0sq, l12, gc2)
                    ff = ff if (r2 < rc2) & (pidx[a] > k) else zero
                    gx = ff * dx
                    gy = ff * dy
                    fx += gx
                    fy += gy
                    fjx[a] -= gx
                    fjy[a] -= gy
                b[k, 0] += fx
                b[k, 1] += fy
            for a in range(a0, a1):
                m = pidx[a]
                if m >= 0:
                    b[m, 0] += fjx[a]
                    b[m, 1] += fjy[a]


@njit(cache=True)
def full_cluster_list(first, flat, clusters):
    """The cluster pairs both ways (I, J) and (J, I), from the half list's (first, flat): each cluster's list
    holds every cluster it shares a listed pair with, itself included."""
    count = np.zeros(clusters, np.int64)
    for i in range(clusters):
        for q in range(first[i], first[i + 1]):
            j = flat[q]
            count[i] += 1
            if j != i:
                count[j] += 1
    ffirst = np.zeros(clusters + 1, np.int64)
    for i in range(clusters):
        ffirst[i + 1] = ffirst[i] + count[i]
    fflat = np.empty(ffirst[clusters], np.int64)
    fill = ffirst[:-1].copy()
    for i in range(clusters):
        for q in range(first[i], first[i + 1]):
            j = flat[q]
            fflat[fill[i]] = j
            fill[i] += 1
            if j != i:
                fflat[fill[j]] = i
                fill[j] += 1
    return ffirst, fflat


@njit(cache=True, parallel=True, fastmath={"reassoc", "contract", "arcp", "nsz"}, error_model="numpy")
def full_cluster_forces(spos, first, start, px, py, c, one, lam, r0, force):
    """The forces from the full cluster-pair list: each pair twice, once from each side, so the lane loop only
    sums (no j-side stores: with them numba's vectoriser gives up, the stores might alias the loads) and no two
    iterations write the same particle (no buffers a thread). The pair of a slot with itself is masked by
    r^2 > 0 (no two particles coincide in a valid state)."""
    n = spos.shape[0]
    clusters = first.shape[0] - 1
    r0sq, rc2, gc2, l12, zero = law_constants(lam, r0, one)
    for i in prange(clusters):
        a0 = start[i]
        a1 = start[i + 1]
        own = np.empty(2, px.dtype)  # (own_coordinates)
        for ii in range(c):
            k = i * c + ii
            if k >= n:
                break
            xi, yi = own_coordinates(spos, k, i * c, own)
            fx = zero
            fy = zero
            for a in range(a0, a1):  # the SIMD loop: contiguous loads, a mask, a sum
                dx = xi - px[a]
                dy = yi - py[a]
                r2 = dx * dx + dy * dy
                ff = pair_ff(r2, one, r0sq, l12, gc2)
                ff = ff if (r2 < rc2) & (r2 > zero) else zero
                fx += ff * dx
                fy += ff * dy
            force[k, 0] = fx
            force[k, 1] = fy


@njit(cache=True, parallel=True)
def fold_buffers(buf, n, force):
    for k in prange(n):
        sx = 0.0
        sy = 0.0
        for t in range(buf.shape[0]):
            sx += buf[t, k, 0]
            sy += buf[t, k, 1]
        force[k, 0] = sx
        force[k, 1] = sy


@njit(cache=True)
def pairs_within(spos, first, start, px, py, pidx, c, rc2):
    """How many of the computed pairs (those with j's slot > i's) lie within the cutoff: the rest are the
    layout's waste."""
    n = spos.shape[0]
    clusters = first.shape[0] - 1
    inside = 0
    computed = 0
    for i in range(clusters):
        for ii in range(c):
            k = i * c + ii
            if k >= n:
                break
            for a in range(start[i], start[i + 1]):
                m = pidx[a]
                if m > k:
                    computed += 1
                    dx = spos[k, 0] - spos[m, 0]
                    dy = spos[k, 1] - spos[m, 1]
                    if dx * dx + dy * dy < rc2:
                        inside += 1
    return inside, computed


def measure(n_particles: int, steps: int, rounds: int, c: int) -> dict:
    sim = scene(int(round(n_particles ** 0.5)))
    sim.step(steps)
    sim.forces()
    ws = sim._engine.ws  # the production list and the cell-ordered slots
    nl, spos = ws.nlist, ws.slots.pos
    law = sim.step_params().law
    n = spos.shape[0]
    threads = nl.spans.shape[0]
    first, flat = cluster_list(nl, n, c)
    start = pack_offsets(first, c)
    packed = int(start[-1])
    pidx = np.empty(packed, np.int64)
    buf = np.zeros((threads, n, 2))
    out = {name: np.zeros_like(spos) for name in ("float64", "clusters64", "clusters32")}

    def cluster_kernel(name, dtype):
        one = dtype(1.0)
        px, py = np.empty(packed, dtype), np.empty(packed, dtype)
        fjx, fjy = np.empty(packed, dtype), np.empty(packed, dtype)

        def run():  # a force call: the packing (as often as the forces: the positions move) and the pairs
            pack(spos, first, flat, start, c, one, px, py, pidx)
            cluster_forces(spos, first, start, px, py, pidx, c, one, law.lam, law.r0, threads, buf, fjx, fjy)
            fold_buffers(buf, n, out[name])
        return run

    ffirst, fflat = full_cluster_list(first, flat, len(first) - 1)
    fstart = pack_offsets(ffirst, c)
    fpidx = np.empty(int(fstart[-1]), np.int64)

    def full_kernel(name, dtype):
        one = dtype(1.0)
        px, py = np.empty(len(fpidx), dtype), np.empty(len(fpidx), dtype)

        def run():
            pack(spos, ffirst, fflat, fstart, c, one, px, py, fpidx)
            full_cluster_forces(spos, ffirst, fstart, px, py, c, one, law.lam, law.r0, out[name])
        return run

    out["full64"] = np.zeros_like(spos)
    out["full32"] = np.zeros_like(spos)
    kernels = {"float64": lambda: half_list_forces(spos, nl, law, out["float64"]),
               "clusters64": cluster_kernel("clusters64", np.float64),
               "clusters32": cluster_kernel("clusters32", np.float32),
               "full64": full_kernel("full64", np.float64), "full32": full_kernel("full32", np.float32)}
    best = best_times(kernels, rounds, n)
    rms = np.sqrt(np.mean(np.sum(out["float64"] ** 2, axis=1)))
    listed = float(nl.cnt.astype(np.int64).sum())
    inside, computed = pairs_within(spos, first, start, np.empty(0), np.empty(0), pidx, c,
                                    smoothing(law.lam, law.r0).rc2)
    ghz = nominal_ghz()
    rows = {}
    for name, ns in best.items():
        err = np.linalg.norm(out[name] - out["float64"], axis=1) / rms
        pairs = listed if name == "float64" else (2 * computed + n if name.startswith("full") else computed)
        rows[name] = {"ns_per_particle": ns, "speedup": best["float64"] / ns,
                      "cycles_per_listed_pair": ns * n / listed * threads * ghz,
                      "cycles_per_computed_pair": ns * n / pairs * threads * ghz,
                      "max_error": float(err.max()), "rms_error": float(np.sqrt(np.mean(err ** 2)))}
    return {"particles": n, "cluster": c, "listed_per_particle": listed / n, "block_pairs_per_particle": computed / n,
            "within_cutoff_fraction": inside / computed, "rows": rows}


def main():
    args = experiment_parser(__doc__).parse_args()
    for n in (int(s) for s in args.sizes.split(",")):
        r = measure(n, args.steps, args.rounds, C)
        print(f"{r['particles']:,d} particles, clusters of {r['cluster']}: {r['listed_per_particle']:.1f} listed pairs "
              f"and {r['block_pairs_per_particle']:.1f} block pairs a particle, {r['within_cutoff_fraction']:.0%} of "
              f"the block pairs within the cutoff", flush=True)
        for name, row in r["rows"].items():
            print(f"  {name:10s} {row['ns_per_particle']:7.1f} ns/particle  x{row['speedup']:4.2f}  "
                  f"{row['cycles_per_listed_pair']:5.1f} cycles/listed pair  {row['cycles_per_computed_pair']:5.1f} "
                  f"cycles/computed pair  error {row['max_error']:.1e} max, {row['rms_error']:.1e} rms", flush=True)


if __name__ == "__main__":
    main()
