"""Forces (seed section B and F): the pair law, gravity, the drag spring; a grid path and a brute-force path.

The pair law. Lennard-Jones written with well depth lambda and equilibrium distance r0,

    U_LJ(r) = lambda * ((r0/r)^12 - 2 (r0/r)^6),

cut at rc = 2 r0 and smoothed by a shift that is linear in r^2 (a "shifted-force" form in r^2):

    U(r) = U_LJ(r) - U_LJ(rc) - (r^2 - rc^2) * G_c,   G_c = dU_LJ/d(r^2) at rc,

so U(rc) = 0 and F(rc) = -dU/dr(rc) = 0: energy and force are both continuous at the cutoff, which is what keeps
velocity Verlet's energy bounded when pairs cross rc. We chose the r^2 shift over the classic shift linear in r
because it needs no square root in the hot loop (the force on i from j is ff(r^2) * (x_i - x_j) with ff a
polynomial in 1/r^2); it moves the minimum by under 0.3% of r0 and makes the well 10% shallower (depth 0.90
lambda at r0), the price of a force that vanishes smoothly at a cutoff as short as 2 r0.

The force limit (seed B): the magnitude of each pair force is clamped to `force_limit` L, and a clamped pair is
counted ("clamp hits"). The clamped force is still a function of r alone, so it is conservative: its potential
U_L (`PairLaw`, `limited_energy`) follows U where |F| <= L and is linear with slope L where the clamp
acts (r < r_rep on the repulsive side, and the band ra < r < rb around the steepest attraction when L is below the
largest attraction), shifted so that it is continuous. The energy reported is U_L, so the limit puts no energy
in or out and the ledger has nothing to book for it.

`PairLaw` carries lambda, r0, L and the constants of U_L; `pair_law(lambda, r0, L)` makes one (by bisection,
once per restart). `smoothed_energy`/`smoothed_force` (U and F without the limit) and `limited_energy`/
`limited_force` (with it) evaluate the law at one distance, for tests, tables and plots. `mixed_ff` is the law
and the limit in float32 (Params.precision "mixed"; `mixed_law` its constants), for the pair kernels here and in
sim.neighbors.

Gravity adds (0, -g) to every particle (unit mass). The drag spring (`Spring`: particle, target, k, damping c,
natural length L) joins the picked particle p to a target t:
F = -k (|d| - L) d/|d| - c ((v . d) / |d|^2) d, d = x_p - t; its damping part is returned apart so the energy
ledger can book the work it does.

Two paths compute the same forces: `grid_pair_forces` over the cell list of `sim.partition` (near-linear time),
and `brute_pair_forces` over all pairs (seed A's animate2(), O(N^2)), used to double-check the grid.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .one_thread import one_thread
from .partition import neighbour_rows, row_span


class PairLaw(NamedTuple):
    """The clamped pair law of one run (see module): its parameters and the constants of U_L."""
    lam: float     # well depth lambda
    r0: float      # equilibrium distance
    limit: float   # force limit L
    r_rep: float   # below r_rep the repulsion is clamped to L
    ra: float      # the attraction is clamped to L on (ra, rb) (ra = rb: it never reaches L)
    rb: float
    u_rep: float   # U(r_rep)
    u_rb: float    # U(rb)
    delta: float   # the shift that keeps U_L continuous across the attractive band


class Smoothing(NamedTuple):
    """Constants of the smoothed law: r0^2, rc^2 = (2 r0)^2, U_LJ(rc) and G_c = dU_LJ/d(r^2) at rc."""
    r0sq: float
    rc2: float
    u_c: float
    g_c: float


class Spring(NamedTuple):
    """The drag spring of one call: particle (or slot; -1: none) joined to the target (tx, ty)."""
    particle: int
    tx: float
    ty: float
    k: float
    damping: float
    rest: float


@njit(cache=True, inline="always")
def smoothing(lam, r0):
    r0sq = r0 * r0
    rc2 = 4.0 * r0sq
    xc = r0sq / rc2
    xc3 = xc * xc * xc
    xc6 = xc3 * xc3
    return Smoothing(r0sq, rc2, lam * (xc6 - 2.0 * xc3), -6.0 * lam * (xc6 - xc3) / rc2)


@njit(cache=True, inline="always")
def pair_ff(r2, lam, r0sq, g_c):
    """ff such that the force on i from j is ff * (x_i - x_j), before the limit."""
    inv = 1.0 / r2
    x = r0sq * inv
    x3 = x * x * x
    return 12.0 * lam * (x3 * x3 - x3) * inv + 2.0 * g_c


@njit(cache=True, inline="always")
def pair_energy(r2, lam, c):
    """U(r) of the smoothed law (c: its Smoothing), before the limit."""
    x = c.r0sq / r2
    x3 = x * x * x
    return lam * (x3 * x3 - 2.0 * x3) - c.u_c - (r2 - c.rc2) * c.g_c


@njit(cache=True)
def smoothed_force(r, lam, r0):
    """The radial pair force F(r) = -dU/dr of the smoothed law, before the limit (positive: repulsive)."""
    c = smoothing(lam, r0)
    return pair_ff(r * r, lam, c.r0sq, c.g_c) * r


@njit(cache=True)
def smoothed_energy(r, lam, r0):
    """U(r) of the smoothed law, before the limit (0 at and beyond rc = 2 r0 is the caller's cut)."""
    return pair_energy(r * r, lam, smoothing(lam, r0))


def _bisect(f, lo, hi):
    flo = f(lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def pair_law(lam: float, r0: float, limit: float) -> PairLaw:
    """The PairLaw of lambda, r0 and the force limit (see module). Without an attractive band, ra = rb = the
    radius of the steepest attraction and delta = 0."""
    lam, r0, limit = float(lam), float(r0), float(limit)
    if lam == 0.0:
        return PairLaw(lam, r0, limit, 0.0, r0, r0, 0.0, 0.0, 0.0)
    force = lambda r: smoothed_force(r, lam, r0)
    energy = lambda r: smoothed_energy(r, lam, r0)
    r_m = _bisect(lambda r: force(r * (1 + 1e-7)) - force(r * (1 - 1e-7)), r0, 2.0 * r0)  # steepest attraction
    r_rep = _bisect(lambda r: force(r) - limit, 1e-6 * r0, r_m)
    if -force(r_m) > limit:
        ra = _bisect(lambda r: force(r) + limit, r_rep, r_m)
        rb = _bisect(lambda r: force(r) + limit, r_m, 2.0 * r0)
    else:
        ra = rb = r_m
    u_rb = energy(rb)
    delta = u_rb - limit * (rb - ra) - energy(ra)
    return PairLaw(lam, r0, limit, r_rep, ra, rb, energy(r_rep), u_rb, delta)


@njit(cache=True, inline="always")
def pair_energy_limited(r2, law, c):
    """U_L(r): the potential whose force is the clamped pair force (c: the law's Smoothing)."""
    if r2 >= law.rb * law.rb:
        return pair_energy(r2, law.lam, c)
    if r2 >= law.ra * law.ra:
        return law.u_rb - law.limit * (law.rb - np.sqrt(r2))
    if r2 >= law.r_rep * law.r_rep:
        return pair_energy(r2, law.lam, c) + law.delta
    return law.u_rep + law.delta + law.limit * (law.r_rep - np.sqrt(r2))


@njit(cache=True, inline="always")
def limited(ff, r2, limit2):
    """(ff after the force limit, whether it was clamped). |F| = |ff| r, compared squared to avoid a sqrt."""
    if ff * ff * r2 > limit2:
        lim = np.sqrt(limit2 / r2)
        return (lim if ff > 0.0 else -lim), True
    return ff, False


@njit(cache=True, inline="always")
def mixed_law(lam, c, limit2):
    """The float32 constants of mixed_ff: 12 lambda, r0^2, 2 G_c and limit^2 (capped at float32's largest)."""
    return np.float32(12.0 * lam), np.float32(c.r0sq), np.float32(2.0 * c.g_c), np.float32(min(limit2, 3.0e38))


@njit(cache=True, inline="always")
def mixed_ff(r2, l12, r0sq, gc2, limit2_32, limit2, r0sq64):
    """pair_ff and the force limit (`limited`) in float32, of r2 (float64) narrowed; the float32 constants are
    mixed_law's, r0sq64 the law's r0^2. Returns (ff as float64, clamped). The law is written without its
    cancellation, x^6 - x^3 = x^3 (x - 1)(x^2 + x + 1) with x = r0^2 / r^2 and x - 1 from r0^2 - r^2 taken in
    float64 and narrowed: near r0 both powers are about 1, and their float32 difference kept only 6e-8 of
    absolute precision whatever the force (benchmarks/float32_forces.py; in the bench scene the mixed forces'
    error fell from 2.6e-5 to 4.8e-6 of the rms force at 1M, rms, and from 6.0e-7 to 2.4e-7 at 10k). The
    clamp's rare branch is in float64 (limit^2 / r^2 of a close pair overflows float32), so a clamped pair's
    force is the limit to float64's precision."""
    r2_32 = np.float32(r2)
    inv = np.float32(1.0) / r2_32
    x = r0sq * inv
    x3 = x * x * x
    xm1 = np.float32(r0sq64 - r2) * inv
    ff = l12 * x3 * xm1 * (x * x + x + np.float32(1.0)) * inv + gc2
    if ff * ff * r2_32 > limit2_32:
        lim = np.sqrt(limit2 / r2)
        return (lim if ff > np.float32(0.0) else -lim), True
    return np.float64(ff), False


@njit(cache=True)
def limited_energy(r, law):
    """U_L(r) of the clamped law, 0 at and beyond the cutoff 2 r0."""
    c = smoothing(law.lam, law.r0)
    r2 = r * r
    return pair_energy_limited(r2, law, c) if r2 < c.rc2 else 0.0


@njit(cache=True)
def limited_force(r, law):
    """The radial pair force of the clamped law (positive: repulsive), 0 at and beyond the cutoff."""
    c = smoothing(law.lam, law.r0)
    r2 = r * r
    if r2 >= c.rc2:
        return 0.0
    ff, hit = limited(pair_ff(r2, law.lam, c.r0sq, c.g_c), r2, law.limit * law.limit)
    return ff * r


# error_model="numpy" on the pair kernels: IEEE results (a coincident pair gives inf or NaN, which the blow-up
# guard then reports with the particle) instead of a Python-style division-by-zero test on every pair.
@njit(cache=True, inline="always", error_model="numpy")
def _grid_row(spos, scell, cell_start, ncx, ncy, lam, r0sq, rc2, g_c, limit2, sforce, k):
    """Slot k's pair force over its 3 x 3 block of cells, into sforce[k]; returns its clamped pair visits."""
    cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
    xi = spos[k, 0]
    yi = spos[k, 1]
    fx = 0.0
    fy = 0.0
    hits = 0
    for ry in range(row0, row1):
        start, stop = row_span(cell_start, ncx, cx, ry)
        for m in range(start, stop):
            dx = xi - spos[m, 0]
            dy = yi - spos[m, 1]
            r2 = dx * dx + dy * dy
            if r2 < rc2 and m != k:
                ff, hit = limited(pair_ff(r2, lam, r0sq, g_c), r2, limit2)
                fx += ff * dx
                fy += ff * dy
                if hit:
                    hits += 1
    sforce[k, 0] = fx
    sforce[k, 1] = fy
    return hits


@njit(cache=True, parallel=True, error_model="numpy")
def grid_pair_forces(spos, scell, cell_start, grid, law, sforce):
    """Pair forces on particles in cell order (spos[k] is the k-th particle of the sorted order, scell[k] its
    cell of `grid`). Each particle sums its own neighbours over the 3 x 3 block of cells (full shell: no two
    iterations write the same element). Returns the number of clamped pair visits / 2 (= clamped pairs)."""
    lam = law.lam
    c = smoothing(lam, law.r0)
    r0sq = c.r0sq
    rc2 = c.rc2
    g_c = c.g_c
    limit2 = law.limit * law.limit
    ncx = grid.ncx
    ncy = grid.ncy
    clamps = 0
    if one_thread():  # (sim.one_thread: no parallel launch for one thread)
        for k in range(spos.shape[0]):
            clamps += _grid_row(spos, scell, cell_start, ncx, ncy, lam, r0sq, rc2, g_c, limit2, sforce, k)
    else:
        for k in prange(spos.shape[0]):
            clamps += _grid_row(spos, scell, cell_start, ncx, ncy, lam, r0sq, rc2, g_c, limit2, sforce, k)
    return clamps // 2


@njit(cache=True, inline="always", error_model="numpy")
def _brute_row(pos, lam, r0sq, rc2, g_c, limit2, l12_32, r0sq_32, gc2_32, limit2_32, mixed, force, i):
    """Particle i's pair force over all others, into force[i]; returns its clamped pair visits."""
    n = pos.shape[0]
    xi = pos[i, 0]
    yi = pos[i, 1]
    fx = 0.0
    fy = 0.0
    hits = 0
    for j in range(n):
        dx = xi - pos[j, 0]
        dy = yi - pos[j, 1]
        r2 = dx * dx + dy * dy
        if r2 < rc2 and j != i:
            if mixed:
                ff, hit = mixed_ff(r2, l12_32, r0sq_32, gc2_32, limit2_32, limit2, r0sq)
            else:
                ff, hit = limited(pair_ff(r2, lam, r0sq, g_c), r2, limit2)
            fx += ff * dx
            fy += ff * dy
            if hit:
                hits += 1
    force[i, 0] = fx
    force[i, 1] = fy
    return hits


@njit(cache=True, parallel=True, error_model="numpy")
def brute_pair_forces(pos, law, force, mixed=False):
    """The same pair forces by looking at all N^2 pairs (the reference path; `mixed`: the law in float32,
    mixed_ff, as sim.neighbors' kernel does, for the brute-force path of a small run)."""
    lam = law.lam
    c = smoothing(lam, law.r0)
    r0sq = c.r0sq
    rc2 = c.rc2
    g_c = c.g_c
    limit2 = law.limit * law.limit
    l12_32, r0sq_32, gc2_32, limit2_32 = mixed_law(lam, c, limit2)
    n = pos.shape[0]
    clamps = 0
    if one_thread():
        for i in range(n):
            clamps += _brute_row(pos, lam, r0sq, rc2, g_c, limit2, l12_32, r0sq_32, gc2_32, limit2_32, mixed,
                                 force, i)
    else:
        for i in prange(n):
            clamps += _brute_row(pos, lam, r0sq, rc2, g_c, limit2, l12_32, r0sq_32, gc2_32, limit2_32, mixed,
                                 force, i)
    return clamps // 2


@njit(cache=True, inline="always")
def pair_energy_and_virial(r2, law, c, limit2):
    """U_L(r) and the pair's virial r . F = ff r^2 (with the limit) of one pair within the cutoff."""
    ff, hit = limited(pair_ff(r2, law.lam, c.r0sq, c.g_c), r2, limit2)
    return pair_energy_limited(r2, law, c), ff * r2


@njit(cache=True, parallel=True, error_model="numpy")
def grid_pair_sums(spos, scell, cell_start, grid, law):
    """(pair energy, pair virial): U_L and r . F summed over pairs, over the cell list (particles in cell order
    as for the forces). The virial gives the pressure (sim.instruments)."""
    c = smoothing(law.lam, law.r0)
    rc2 = c.rc2
    limit2 = law.limit * law.limit
    ncx = grid.ncx
    ncy = grid.ncy
    energy = 0.0
    virial = 0.0
    for k in prange(spos.shape[0]):
        cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
        e = 0.0
        w = 0.0
        for ry in range(row0, row1):
            start, stop = row_span(cell_start, ncx, cx, ry)
            for m in range(start, stop):
                dx = spos[k, 0] - spos[m, 0]
                dy = spos[k, 1] - spos[m, 1]
                r2 = dx * dx + dy * dy
                if r2 < rc2 and m != k:
                    u, v = pair_energy_and_virial(r2, law, c, limit2)
                    e += u
                    w += v
        energy += 0.5 * e
        virial += 0.5 * w
    return energy, virial


@njit(cache=True, parallel=True, error_model="numpy")
def brute_pair_sums(pos, law):
    """The same by all pairs."""
    c = smoothing(law.lam, law.r0)
    rc2 = c.rc2
    limit2 = law.limit * law.limit
    n = pos.shape[0]
    energy = 0.0
    virial = 0.0
    for i in prange(n):
        e = 0.0
        w = 0.0
        for j in range(i + 1, n):
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            r2 = dx * dx + dy * dy
            if r2 < rc2:
                u, v = pair_energy_and_virial(r2, law, c, limit2)
                e += u
                w += v
        energy += e
        virial += w
    return energy, virial


@njit(cache=True)
def spring_force(pos, vel, spring):
    """Force of the drag spring on its particle: (elastic fx, fy, damping fx, fy)."""
    p = spring.particle
    dx = pos[p, 0] - spring.tx
    dy = pos[p, 1] - spring.ty
    d2 = dx * dx + dy * dy
    if d2 == 0.0:
        return 0.0, 0.0, -spring.damping * vel[p, 0], -spring.damping * vel[p, 1]
    d = np.sqrt(d2)
    s = -spring.k * (d - spring.rest) / d
    damp = -spring.damping * (vel[p, 0] * dx + vel[p, 1] * dy) / d2
    return s * dx, s * dy, damp * dx, damp * dy


@njit(cache=True)
def spring_energy(pos, spring):
    if spring.particle < 0:
        return 0.0
    dx = pos[spring.particle, 0] - spring.tx
    dy = pos[spring.particle, 1] - spring.ty
    ext = np.sqrt(dx * dx + dy * dy) - spring.rest
    return 0.5 * spring.k * ext * ext
