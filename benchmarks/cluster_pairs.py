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
- `clusters64`, `clusters32`: the cluster-pair kernel (C x C blocks; each cluster's j slots packed one after
  another and padded to a multiple of LANES, one lane loop a slot of the cluster) in float64 and float32; the
  coordinates relative to each cluster's first slot (the offset taken in float64 and narrowed, so a separation
  keeps float32's relative precision in any box: the absolute coordinates of a 1,000 r0 box leave 14 bits),
  each particle's sum added into float64;
- `full64`, `full32`: the cluster pairs both ways, each pair computed twice, with no j-side stores and no
  buffers a thread;
- `... pairs only`: the same without the packing, which these kernels need every force call (the positions
  move): what the pairs alone cost;
- `4x8_64`, `4x8_32`: packing-free 4 x 8 blocks in the style of nbnxm (j clusters of JW slots read in place: each
  slot's coordinates relative to its clusters' first slots once a call, a block's offset in the kernel);
- `blocks64`, `blocks32`: packing-free 4 x 4 blocks of the full list laid out flat, BW = 16 lanes a block (the
  i side and the j side of each cluster written once a call in lane order, so one loop of 16 reads both
  contiguously; per-lane accumulators, so no two lanes write one place).
Each kernel's forces are compared with the production kernel's (max and rms error over particles, of the rms
force; a cluster of four consecutive slots that spans the end of a row of cells is not compact, and its relative
coordinates are then as coarse as absolute ones: the float32 error at 1M; the float32 law keeps the x^6 - x^3
cancellation, which benchmarks/float32_forces.py's deviation form removes). The pair law is the smoothed one
without the force limit (the scene's limit is out of reach). Printed: ns per particle, the speed against
float64, cycles (one core, nominal clock) per listed pair and per lane pair (a lane iteration, masked or not),
and the fraction of block pairs within the cutoff.
What numba needs to vectorise a lane loop (found here; the first version of this experiment had none of it and
its lane loops ran scalar): no view of an array made inside the parallel loop (numba then marks the outlined
body's arrays noalias), unsigned lane indices (numba's wraparound of a negative index is a branch the vectoriser
cannot pass), constants of the lanes' type (a float64 constant promotes every float32 lane to float64), a loop
whose trip count is not a small constant (LLVM unrolls a loop of 8 into scalar code: 13-18 cycles a lane pair in
the 4 x 8 kernel; with the count an argument, 8-10 in either type, still more than the packed kernels' 4-9:
one block row of 8 lanes is too short a loop to pay for the vector loop's setup and remainder); the flat 4 x 4
blocks make one loop of 16 lanes a block. An experiment: the lab does not ship these kernels, and the figures
depend on the machine and its load.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from lab.vs_lammps import scene
from sim.forces import smoothing
from sim.neighbors import half_list_forces

C = 4  # particles a cluster: the i side of a block (the j slots of all of a cluster's pairs are one lane loop)

try:
    from float32_forces import best_times, experiment_parser, nominal_ghz
except ImportError:  # run from elsewhere than benchmarks/
    from benchmarks.float32_forces import best_times, experiment_parser, nominal_ghz


@njit(cache=True)
def cluster_list(nl, n, ci, cj):
    """(first, flat) of the cluster pairs: for each i cluster I (slots ci I .. ci I + ci - 1), the j clusters J
    (slots cj J .. cj J + cj - 1) holding one of I's own slots (their pairs among themselves) or a slot that one
    of I's slots lists, each once; with ci = cj, I itself first and then J > I (the half list's pairs are
    (k, m > k))."""
    clusters = (n + ci - 1) // ci
    seen = np.full((n + cj - 1) // cj, -1, np.int64)
    first = np.zeros(clusters + 1, np.int64)
    flat = np.empty(16 * clusters + 16, np.int64)
    count = 0
    for i in range(clusters):
        first[i] = count
        for k in range(i * ci, min(i * ci + ci, n)):
            j = k // cj
            if seen[j] != i:
                seen[j] = i
                flat, count = _append(flat, count, j)
            for q in range(nl.first[k], nl.first[k] + nl.cnt[k]):
                j = nl.flat[q] // cj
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


LANES = 8  # the packed j slots of each cluster are padded to a multiple of this (numba vectorises over 8 float32
           # lanes, ymm, on this machine): no scalar remainder runs after the vector loop


def law_constants(lam, r0, dtype) -> np.ndarray:
    """(r0^2, rc^2, 2 G_c, 12 lambda, 0, 1) of the smoothed law (sim.forces) as an array of `dtype`: the kernels
    read their constants from it, so a float32 kernel computes in float32 (a float64 constant in the loop
    promotes every lane to float64: the float32 kernel of the first version of this experiment did that)."""
    sm = smoothing(lam, r0)
    return np.array([sm.r0sq, sm.rc2, 2.0 * sm.g_c, 12.0 * lam, 0.0, 1.0], dtype)


@njit(cache=True, inline="always")
def constants(consts):
    """law_constants' array as (r0^2, rc^2, 2 G_c, 12 lambda, 0, 1), each of the array's type."""
    return consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]


@njit(cache=True, inline="always")
def pair_ff(r2, one, r0sq, l12, gc2):
    """sim.forces.pair_ff in the type of the constants (law_constants)."""
    inv = one / r2
    x = r0sq * inv
    x3 = x * x * x
    return l12 * (x3 * x3 - x3) * inv + gc2


@njit(cache=True)
def pack_offsets(first, c, lanes):
    """Where each cluster's packed j slots start: c slots for each of its cluster pairs, padded to a multiple of
    `lanes`."""
    clusters = first.shape[0] - 1
    start = np.zeros(clusters + 1, np.int64)
    for i in range(clusters):
        count = c * (first[i + 1] - first[i])
        start[i + 1] = start[i] + (count + lanes - 1) // lanes * lanes
    return start


@njit(cache=True, parallel=True)
def pack_slots(n, first, flat, start, c, pidx):
    """For each cluster I, the slot numbers of its J clusters' slots one after another (padding and slots past
    the last: -1). Once per list build: the list's pairs and the slot order change only then."""
    clusters = first.shape[0] - 1
    for i in prange(clusters):
        at = start[i]
        for q in range(first[i], first[i + 1]):
            j0 = flat[q] * c
            for jj in range(c):
                pidx[at] = j0 + jj if j0 + jj < n else -1
                at += 1
        for a in range(at, start[i + 1]):
            pidx[a] = -1


@njit(cache=True, parallel=True)
def pack(spos, start, pidx, c, px, py, ox, oy):
    """Every force call (the positions move): for each cluster I, its packed j slots' coordinates (px, py) and its
    own slots' (ox, oy), relative to I's first slot, taken in float64 and narrowed to the outputs' type, so a
    separation keeps the type's relative precision in any box (the absolute coordinates of a 1,000 r0 box leave
    float32 14 bits); an empty slot is far away. A gather of c slots a cluster pair, where the production kernel
    gathers one a listed pair."""
    n = spos.shape[0]
    clusters = start.shape[0] - 1
    for i in prange(clusters):
        rx = spos[i * c, 0]
        ry = spos[i * c, 1]
        for ii in range(c):
            k = i * c + ii
            if k < n:
                ox[k] = spos[k, 0] - rx
                oy[k] = spos[k, 1] - ry
        for a in range(start[i], start[i + 1]):
            m = pidx[a]
            if m >= 0:
                px[a] = spos[m, 0] - rx
                py[a] = spos[m, 1] - ry
            else:
                px[a] = 1e6
                py[a] = 1e6


# The lane loops below are what numba vectorises only when (a) the parfor body makes no view of an array (numba
# then marks the gufunc's arrays noalias: `b = buf[t]` took that away in the first version), (b) the lane index is
# unsigned (numba's wraparound of a negative index is a branch the vectoriser cannot pass) and (c) every constant
# has the lanes' type. With all three the float32 lane loop runs on packed ymm arithmetic; without, it was scalar.
@njit(cache=True, parallel=True, fastmath={"reassoc", "contract", "arcp", "nsz"}, error_model="numpy")
def cluster_forces(n, start, px, py, ox, oy, pidx, pidx32, c, consts, threads, buf, fjx, fjy):
    """Forces of the cluster pairs into buf[t] (a float64 buffer a thread, slot order): for each slot of a
    cluster I, one loop over I's packed j slots (contiguous: what the vectoriser needs), the pairs masked by the
    cutoff and by j's slot > i's (each pair once); the j sides summed in fjx, fjy (packed, the kernel's type)
    and scattered once per cluster."""
    clusters = start.shape[0] - 1
    r0sq, rc2, gc2, l12, zero, one = constants(consts)
    for t in prange(threads):
        for k in range(n):
            buf[t, k, 0] = 0.0
            buf[t, k, 1] = 0.0
        lo = (t * clusters) // threads
        hi = ((t + 1) * clusters) // threads
        for i in range(lo, hi):
            a0 = np.uint64(start[i])
            a1 = np.uint64(start[i + 1])
            for a in range(a0, a1):
                fjx[a] = zero
                fjy[a] = zero
            for ii in range(c):
                k = i * c + ii
                if k >= n:
                    break
                xi = ox[k]
                yi = oy[k]
                k32 = np.int32(k)
                fx = zero
                fy = zero
                for a in range(a0, a1):  # the SIMD loop: contiguous loads and stores, a mask, no branch
                    dx = xi - px[a]
                    dy = yi - py[a]
                    r2 = dx * dx + dy * dy
                    ff = pair_ff(r2, one, r0sq, l12, gc2)
                    ff = ff if (r2 < rc2) & (pidx32[a] > k32) else zero
                    gx = ff * dx
                    gy = ff * dy
                    fx += gx
                    fy += gy
                    fjx[a] -= gx
                    fjy[a] -= gy
                buf[t, k, 0] += fx
                buf[t, k, 1] += fy
            for a in range(a0, a1):
                m = pidx[a]
                if m >= 0:
                    buf[t, m, 0] += fjx[a]
                    buf[t, m, 1] += fjy[a]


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
def full_cluster_forces(n, start, px, py, ox, oy, c, consts, force):
    """The forces from the full cluster-pair list: each pair twice, once from each side, so the lane loop only
    sums (no j-side stores) and no two iterations write the same particle (no buffers a thread). The pair of a
    slot with itself is masked by r^2 > 0 (no two particles coincide in a valid state)."""
    clusters = start.shape[0] - 1
    r0sq, rc2, gc2, l12, zero, one = constants(consts)
    for i in prange(clusters):
        a0 = np.uint64(start[i])
        a1 = np.uint64(start[i + 1])
        for ii in range(c):
            k = i * c + ii
            if k >= n:
                break
            xi = ox[k]
            yi = oy[k]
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


JW = 8  # slots of a j cluster in the packing-free layout (4 x 8 blocks: one 8-lane vector a block row)


@njit(cache=True, parallel=True)
def relative_4x8(spos, jx, jy, ox, oy):
    """Every force call, one pass over the slots: each slot's coordinates relative to the first slot of its j
    cluster (jx, jy; padding to a multiple of JW far away) and of its i cluster (ox, oy), in the outputs' type.
    What a block needs besides is the offset of its two clusters' first slots, taken in float64 in the kernel:
    no coordinate is gathered a pair."""
    n = spos.shape[0]
    for m in prange(jx.shape[0]):
        if m < n:
            j0 = (m // JW) * JW
            i0 = (m // C) * C
            jx[m] = spos[m, 0] - spos[j0, 0]
            jy[m] = spos[m, 1] - spos[j0, 1]
            ox[m] = spos[m, 0] - spos[i0, 0]
            oy[m] = spos[m, 1] - spos[i0, 1]
        else:
            jx[m] = 1e6
            jy[m] = 1e6


@njit(cache=True, parallel=True, fastmath={"reassoc", "contract", "arcp", "nsz"}, error_model="numpy")
def forces_4x8(spos, first, flat, jx, jy, ox, oy, consts, threads, bufx, bufy, fjx, fjy, scratch, width):
    """Half-list forces over the 4 x 8 blocks, each pair once (j's slot > i's), into per-thread buffers: bufx/y
    (float64) the i sides, fjx/fjy (the kernel's type) the j sides. A block: the clusters' offset (float64,
    narrowed through `scratch`), then for each of the 4 i slots one 8-lane loop over the j cluster's contiguous
    relative coordinates."""
    n = spos.shape[0]
    clusters = first.shape[0] - 1
    r0sq, rc2, gc2, l12, zero, one = constants(consts)
    padded = fjx.shape[0] // threads
    jw = np.uint64(width)  # JW, as an argument: a loop of a constant 8 is unrolled into scalar code
    for t in prange(threads):
        base = np.uint64(t * padded)  # this thread's part of fjx, fjy (flat, unsigned: see above)
        for m in range(padded):
            fjx[base + np.uint64(m)] = zero
            fjy[base + np.uint64(m)] = zero
        for k in range(n):
            bufx[t, k] = 0.0
            bufy[t, k] = 0.0
        lo = (t * clusters) // threads
        hi = ((t + 1) * clusters) // threads
        for i in range(lo, hi):
            i0 = i * C
            for q in range(first[i], first[i + 1]):
                j0 = np.uint64(flat[q] * JW)
                scratch[t, 0] = spos[j0, 0] - spos[i0, 0]
                scratch[t, 1] = spos[j0, 1] - spos[i0, 1]
                for ii in range(C):
                    k = i0 + ii
                    if k >= n:
                        break
                    ax = ox[k] - scratch[t, 0]
                    ay = oy[k] - scratch[t, 1]
                    ku = np.uint64(k)
                    fx = zero
                    fy = zero
                    for m in range(j0, j0 + jw):  # the SIMD loop: 8 contiguous lanes, a mask
                        dx = ax - jx[m]
                        dy = ay - jy[m]
                        r2 = dx * dx + dy * dy
                        ff = pair_ff(r2, one, r0sq, l12, gc2)
                        ff = ff if (r2 < rc2) & (m > ku) else zero
                        gx = ff * dx
                        gy = ff * dy
                        fx += gx
                        fy += gy
                        fjx[base + m] -= gx
                        fjy[base + m] -= gy
                    bufx[t, k] += fx
                    bufy[t, k] += fy


@njit(cache=True, parallel=True)
def fold_4x8(bufx, bufy, fjx, fjy, force):
    threads = bufx.shape[0]
    padded = fjx.shape[0] // threads
    for k in prange(force.shape[0]):
        sx = 0.0
        sy = 0.0
        for t in range(threads):
            sx += bufx[t, k] + fjx[t * padded + k]
            sy += bufy[t, k] + fjy[t * padded + k]
        force[k, 0] = sx
        force[k, 1] = sy


@njit(cache=True)
def pairs_4x8(spos, first, flat, rc2):
    """(pairs within the cutoff, lane pairs computed) of the 4 x 8 blocks, j's slot > i's."""
    n = spos.shape[0]
    inside = 0
    lanes = 0
    for i in range(first.shape[0] - 1):
        for q in range(first[i], first[i + 1]):
            for k in range(i * C, min(i * C + C, n)):
                lanes += JW
                for m in range(flat[q] * JW, min(flat[q] * JW + JW, n)):
                    if m > k:
                        dx = spos[k, 0] - spos[m, 0]
                        dy = spos[k, 1] - spos[m, 1]
                        if dx * dx + dy * dy < rc2:
                            inside += 1
    return inside, lanes


BW = C * C  # lanes of a 4 x 4 block laid out flat: lane L pairs i slot L // C with j slot L % C


@njit(cache=True, parallel=True)
def block_lanes(spos, xi, yi, xj, yj):
    """Every force call, one pass over the clusters: each cluster's slots relative to its first slot, laid out
    as the BW lanes of a block, once as the i side (slot L // C at lane L) and once as the j side (slot L % C),
    so a block's lane loop reads both contiguously; slots past the last are far away."""
    n = spos.shape[0]
    for i in prange(xi.shape[0] // BW):
        i0 = i * C
        for lane in range(BW):
            ki = i0 + lane // C
            kj = i0 + lane % C
            if ki < n:
                xi[i * BW + lane] = spos[ki, 0] - spos[i0, 0]
                yi[i * BW + lane] = spos[ki, 1] - spos[i0, 1]
            else:
                xi[i * BW + lane] = 2e6
                yi[i * BW + lane] = 2e6
            if kj < n:
                xj[i * BW + lane] = spos[kj, 0] - spos[i0, 0]
                yj[i * BW + lane] = spos[kj, 1] - spos[i0, 1]
            else:
                xj[i * BW + lane] = -2e6
                yj[i * BW + lane] = -2e6


@njit(cache=True, parallel=True, fastmath={"reassoc", "contract", "arcp", "nsz"}, error_model="numpy")
def block_forces(spos, first, flat, xi, yi, xj, yj, consts, accx, accy, scratch, width, force):
    """Full-list forces over flat 4 x 4 blocks, packing-free: for each i cluster, for each cluster J of its full
    list, one loop of `width` (BW) lanes over contiguous i-side and j-side lanes (block_lanes), minus the two
    clusters' offset (float64, narrowed through `scratch`), summed per lane into the cluster's accumulators
    (accx, accy: no two lanes write one place), which give each slot its force at the end. Each pair twice (once
    from each side), a slot with itself masked by r^2 > 0."""
    n = spos.shape[0]
    r0sq, rc2, gc2, l12, zero, one = constants(consts)
    w = np.uint64(width)
    for i in prange(first.shape[0] - 1):
        i0 = i * C
        base = np.uint64(i) * w
        for lane in range(base, base + w):
            accx[lane] = zero
            accy[lane] = zero
        for q in range(first[i], first[i + 1]):
            j = flat[q]
            scratch[i, 0] = spos[j * C, 0] - spos[i0, 0]
            scratch[i, 1] = spos[j * C, 1] - spos[i0, 1]
            offx = scratch[i, 0]
            offy = scratch[i, 1]
            jbase = np.uint64(j) * w
            for lane in range(np.uint64(0), w):  # the SIMD loop: contiguous lanes on both sides, a mask
                dx = xi[base + lane] - xj[jbase + lane] - offx
                dy = yi[base + lane] - yj[jbase + lane] - offy
                r2 = dx * dx + dy * dy
                ff = pair_ff(r2, one, r0sq, l12, gc2)
                ff = ff if (r2 < rc2) & (r2 > zero) else zero
                accx[base + lane] += ff * dx
                accy[base + lane] += ff * dy
        for ii in range(C):
            k = i0 + ii
            if k < n:
                fx = 0.0
                fy = 0.0
                for jj in range(C):
                    fx += accx[base + np.uint64(ii * C + jj)]
                    fy += accy[base + np.uint64(ii * C + jj)]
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
def pairs_within(spos, first, start, pidx, c, rc2):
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
    first, flat = cluster_list(nl, n, c, c)
    start = pack_offsets(first, c, LANES)
    pidx = np.empty(int(start[-1]), np.int64)
    pack_slots(n, first, flat, start, c, pidx)
    pidx32 = pidx.astype(np.int32)
    buf = np.zeros((threads, n, 2))
    out = {name: np.zeros_like(spos) for name in ("float64", "clusters64", "clusters32", "full64", "full32")}

    def arrays(slots, dtype):
        return (np.empty(slots, dtype), np.empty(slots, dtype), np.empty(n, dtype), np.empty(n, dtype),
                law_constants(law.lam, law.r0, dtype))

    def cluster_kernel(name, dtype, with_pack=True):
        px, py, ox, oy, consts = arrays(len(pidx), dtype)
        fjx, fjy = np.empty(len(pidx), dtype), np.empty(len(pidx), dtype)
        pack(spos, start, pidx, c, px, py, ox, oy)

        def run():  # a force call: the packing (as often as the forces: the positions move) and the pairs
            if with_pack:
                pack(spos, start, pidx, c, px, py, ox, oy)
            cluster_forces(n, start, px, py, ox, oy, pidx, pidx32, c, consts, threads, buf, fjx, fjy)
            fold_buffers(buf, n, out[name])
        return run

    ffirst, fflat = full_cluster_list(first, flat, len(first) - 1)
    fstart = pack_offsets(ffirst, c, LANES)
    fpidx = np.empty(int(fstart[-1]), np.int64)
    pack_slots(n, ffirst, fflat, fstart, c, fpidx)

    def full_kernel(name, dtype, with_pack=True):
        px, py, ox, oy, consts = arrays(len(fpidx), dtype)
        pack(spos, fstart, fpidx, c, px, py, ox, oy)

        def run():
            if with_pack:
                pack(spos, fstart, fpidx, c, px, py, ox, oy)
            full_cluster_forces(n, fstart, px, py, ox, oy, c, consts, out[name])
        return run

    first8, flat8 = cluster_list(nl, n, C, JW)
    padded = (n + JW - 1) // JW * JW

    def kernel_4x8(name, dtype, with_relative=True):
        jx, jy, ox, oy = (np.empty(padded, dtype) for _ in range(4))
        consts = law_constants(law.lam, law.r0, dtype)
        bufx, bufy = np.zeros((threads, n)), np.zeros((threads, n))
        fjx, fjy = np.zeros(threads * padded, dtype), np.zeros(threads * padded, dtype)
        scratch = np.empty((threads, 2), dtype)
        relative_4x8(spos, jx, jy, ox, oy)

        def run():
            if with_relative:
                relative_4x8(spos, jx, jy, ox, oy)
            forces_4x8(spos, first8, flat8, jx, jy, ox, oy, consts, threads, bufx, bufy, fjx, fjy, scratch, JW)
            fold_4x8(bufx, bufy, fjx, fjy, out[name])
        return run

    def kernel_blocks(name, dtype, with_lanes=True):
        clusters = len(ffirst) - 1
        xi, yi, xj, yj = (np.empty(clusters * BW, dtype) for _ in range(4))
        accx, accy = np.empty(clusters * BW, dtype), np.empty(clusters * BW, dtype)
        scratch = np.empty((clusters, 2), dtype)
        consts = law_constants(law.lam, law.r0, dtype)
        block_lanes(spos, xi, yi, xj, yj)

        def run():
            if with_lanes:
                block_lanes(spos, xi, yi, xj, yj)
            block_forces(spos, ffirst, fflat, xi, yi, xj, yj, consts, accx, accy, scratch, BW, out[name])
        return run

    out["blocks64"] = np.zeros_like(spos)
    out["blocks32"] = np.zeros_like(spos)
    out["4x8_64"] = np.zeros_like(spos)
    out["4x8_32"] = np.zeros_like(spos)
    kernels = {"float64": lambda: half_list_forces(spos, nl, law, out["float64"]),
               "blocks64": kernel_blocks("blocks64", np.float64), "blocks32": kernel_blocks("blocks32", np.float32),
               "4x8_64": kernel_4x8("4x8_64", np.float64), "4x8_32": kernel_4x8("4x8_32", np.float32),
               "clusters64": cluster_kernel("clusters64", np.float64),
               "clusters32": cluster_kernel("clusters32", np.float32),
               "full64": full_kernel("full64", np.float64), "full32": full_kernel("full32", np.float32),
               "clusters32 pairs only": cluster_kernel("clusters32", np.float32, with_pack=False),
               "full32 pairs only": full_kernel("full32", np.float32, with_pack=False)}
    best = best_times(kernels, rounds, n)
    rms = np.sqrt(np.mean(np.sum(out["float64"] ** 2, axis=1)))
    listed = float(nl.cnt.astype(np.int64).sum())
    inside, computed = pairs_within(spos, first, start, pidx, c,
                                    smoothing(law.lam, law.r0).rc2)
    inside_4x8, lanes_4x8 = pairs_4x8(spos, first8, flat8, smoothing(law.lam, law.r0).rc2)
    ghz = nominal_ghz()
    rows = {}
    for name, ns in best.items():
        err = np.linalg.norm(out[name.split()[0]] - out["float64"], axis=1) / rms
        lanes = len(fpidx) if name.startswith("full") else len(pidx)  # the lane iterations, padding included
        pairs = listed if name == "float64" else (lanes_4x8 if name.startswith("4x8") else
                                                  (BW * len(fflat) if name.startswith("blocks") else c * lanes))
        rows[name] = {"ns_per_particle": ns, "speedup": best["float64"] / ns,
                      "cycles_per_listed_pair": ns * n / listed * threads * ghz,
                      "cycles_per_lane_pair": ns * n / pairs * threads * ghz,
                      "max_error": float(err.max()), "rms_error": float(np.sqrt(np.mean(err ** 2)))}
    return {"particles": n, "cluster": c, "listed_per_particle": listed / n, "block_pairs_per_particle": computed / n,
            "lane_pairs_per_particle": c * len(pidx) / n, "within_cutoff_fraction": inside / computed,
            "lane_pairs_4x8_per_particle": lanes_4x8 / n, "within_cutoff_4x8": inside_4x8 / lanes_4x8, "rows": rows}


def main():
    args = experiment_parser(__doc__).parse_args()
    for n in (int(s) for s in args.sizes.split(",")):
        r = measure(n, args.steps, args.rounds, C)
        print(f"{r['particles']:,d} particles, clusters of {r['cluster']}: {r['listed_per_particle']:.1f} listed "
              f"pairs, {r['block_pairs_per_particle']:.1f} block pairs ({r['within_cutoff_fraction']:.0%} of them "
              f"within the cutoff) and {r['lane_pairs_per_particle']:.1f} lane iterations (padding included) a particle",
              flush=True)
        print(f"  4 x 8 blocks (packing-free): {r['lane_pairs_4x8_per_particle']:.1f} lane pairs a particle, "
              f"{r['within_cutoff_4x8']:.0%} of them within the cutoff", flush=True)
        for name, row in r["rows"].items():
            print(f"  {name:21s} {row['ns_per_particle']:7.1f} ns/particle  x{row['speedup']:4.2f}  "
                  f"{row['cycles_per_listed_pair']:5.1f} cycles/listed pair  {row['cycles_per_lane_pair']:5.1f} "
                  f"cycles/lane pair  error {row['max_error']:.1e} max, {row['rms_error']:.1e} rms", flush=True)


if __name__ == "__main__":
    main()
