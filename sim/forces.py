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
U_L (`clamped_law`, `pair_energy_limited`) follows U where |F| <= L and is linear with slope L where the clamp
acts (r < r_rep on the repulsive side, and the band ra < r < rb around the steepest attraction when L is below the
largest attraction), shifted so that it is continuous. The energy reported is U_L, so the limit puts no energy
in or out and the ledger has nothing to book for it.

Gravity adds (0, -g) to every particle (unit mass). The drag spring joins the picked particle p to a target t:
F = -k (|d| - L) d/|d| - c ((v . d) / |d|^2) d, d = x_p - t; its damping part is returned apart so the energy
ledger can book the work it does.

Two paths compute the same forces: `grid_pair_forces` over the cell list of `sim.partition` (near-linear time),
and `brute_pair_forces` over all pairs (seed A's animate2(), O(N^2)), used to double-check the grid.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .partition import neighbour_rows, row_span


@njit(cache=True, inline="always")
def lj_constants(lam, r0):
    """(r0^2, rc^2, U_LJ(rc), G_c) of the smoothed law."""
    r0sq = r0 * r0
    rc2 = 4.0 * r0sq
    xc = r0sq / rc2
    xc3 = xc * xc * xc
    xc6 = xc3 * xc3
    uc = lam * (xc6 - 2.0 * xc3)
    gc = -6.0 * lam * (xc6 - xc3) / rc2
    return r0sq, rc2, uc, gc


@njit(cache=True, inline="always")
def pair_ff(r2, lam, r0sq, gc):
    """ff such that the force on i from j is ff * (x_i - x_j), before the limit."""
    inv = 1.0 / r2
    x = r0sq * inv
    x3 = x * x * x
    return 12.0 * lam * (x3 * x3 - x3) * inv + 2.0 * gc


@njit(cache=True, inline="always")
def pair_energy(r2, lam, r0sq, rc2, uc, gc):
    x = r0sq / r2
    x3 = x * x * x
    return lam * (x3 * x3 - 2.0 * x3) - uc - (r2 - rc2) * gc


def _smoothed_force(r, lam, r0):
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    return pair_ff(r * r, lam, r0sq, gc) * r


def _smoothed_energy(r, lam, r0):
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    return pair_energy(r * r, lam, r0sq, rc2, uc, gc)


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


def clamped_law(lam: float, r0: float, flimit: float) -> np.ndarray:
    """Constants of the clamped pair potential U_L: [r_rep, ra, rb, U(r_rep), U(rb), delta, L] (see module).
    Without an attractive band, ra = rb = the radius of the steepest attraction and delta = 0."""
    if lam == 0.0:
        return np.array([0.0, r0, r0, 0.0, 0.0, 0.0, flimit])
    dF = lambda r: (_smoothed_force(r * (1 + 1e-7), lam, r0) - _smoothed_force(r * (1 - 1e-7), lam, r0))
    r_m = _bisect(dF, r0, 2.0 * r0)  # steepest attraction: F has its minimum there
    r_rep = _bisect(lambda r: _smoothed_force(r, lam, r0) - flimit, 1e-6 * r0, r_m)
    if -_smoothed_force(r_m, lam, r0) > flimit:
        ra = _bisect(lambda r: _smoothed_force(r, lam, r0) + flimit, r_rep, r_m)
        rb = _bisect(lambda r: _smoothed_force(r, lam, r0) + flimit, r_m, 2.0 * r0)
    else:
        ra = rb = r_m
    u_rb = _smoothed_energy(rb, lam, r0)
    delta = u_rb - flimit * (rb - ra) - _smoothed_energy(ra, lam, r0)
    return np.array([r_rep, ra, rb, _smoothed_energy(r_rep, lam, r0), u_rb, delta, flimit])


@njit(cache=True, inline="always")
def pair_energy_limited(r2, lam, r0sq, rc2, uc, gc, law):
    """U_L(r): the potential whose force is the clamped pair force."""
    r_rep = law[0]
    ra = law[1]
    rb = law[2]
    if r2 >= rb * rb:
        return pair_energy(r2, lam, r0sq, rc2, uc, gc)
    if r2 >= ra * ra:
        return law[4] - law[6] * (rb - np.sqrt(r2))
    if r2 >= r_rep * r_rep:
        return pair_energy(r2, lam, r0sq, rc2, uc, gc) + law[5]
    return law[3] + law[5] + law[6] * (r_rep - np.sqrt(r2))


@njit(cache=True, inline="always")
def limited(ff, r2, flimit2):
    """(ff after the force limit, whether it was clamped). |F| = |ff| r, compared squared to avoid a sqrt."""
    if ff * ff * r2 > flimit2:
        lim = np.sqrt(flimit2 / r2)
        return (lim if ff > 0.0 else -lim), True
    return ff, False


# error_model="numpy" on the pair kernels: IEEE results (a coincident pair gives inf or NaN, which the blow-up
# guard then reports with the particle) instead of a Python-style division-by-zero test on every pair.
@njit(cache=True, parallel=True, error_model="numpy")
def grid_pair_forces(spos, scell, cell_start, ncx, ncy, lam, r0, flimit, sforce):
    """Pair forces on particles in cell order (spos[k] is the k-th particle of the sorted order, scell[k] its
    cell). Each particle sums its own neighbours over the 3 x 3 block of cells (full shell: no two iterations
    write the same element). Returns the number of clamped pair visits / 2 (= clamped pairs)."""
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    flimit2 = flimit * flimit
    n = spos.shape[0]
    clamps = 0
    for k in prange(n):
        cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
        xi = spos[k, 0]
        yi = spos[k, 1]
        fx = 0.0
        fy = 0.0
        for ry in range(row0, row1):
            start, stop = row_span(cell_start, ncx, cx, ry)
            for m in range(start, stop):
                dx = xi - spos[m, 0]
                dy = yi - spos[m, 1]
                r2 = dx * dx + dy * dy
                if r2 < rc2 and m != k:
                    ff = pair_ff(r2, lam, r0sq, gc)
                    ff, hit = limited(ff, r2, flimit2)
                    fx += ff * dx
                    fy += ff * dy
                    if hit:
                        clamps += 1
        sforce[k, 0] = fx
        sforce[k, 1] = fy
    return clamps // 2


@njit(cache=True, parallel=True, error_model="numpy")
def brute_pair_forces(pos, lam, r0, flimit, force):
    """The same pair forces by looking at all N^2 pairs (the reference path)."""
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    flimit2 = flimit * flimit
    n = pos.shape[0]
    clamps = 0
    for i in prange(n):
        xi = pos[i, 0]
        yi = pos[i, 1]
        fx = 0.0
        fy = 0.0
        for j in range(n):
            dx = xi - pos[j, 0]
            dy = yi - pos[j, 1]
            r2 = dx * dx + dy * dy
            if r2 < rc2 and j != i:
                ff = pair_ff(r2, lam, r0sq, gc)
                ff, hit = limited(ff, r2, flimit2)
                fx += ff * dx
                fy += ff * dy
                if hit:
                    clamps += 1
        force[i, 0] = fx
        force[i, 1] = fy
    return clamps // 2


@njit(cache=True, parallel=True, error_model="numpy")
def grid_pair_energy(spos, scell, cell_start, ncx, ncy, lam, r0, law):
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    n = spos.shape[0]
    total = 0.0
    for k in prange(n):
        cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
        e = 0.0
        for ry in range(row0, row1):
            start, stop = row_span(cell_start, ncx, cx, ry)
            for m in range(start, stop):
                dx = spos[k, 0] - spos[m, 0]
                dy = spos[k, 1] - spos[m, 1]
                r2 = dx * dx + dy * dy
                if r2 < rc2 and m != k:
                    e += pair_energy_limited(r2, lam, r0sq, rc2, uc, gc, law)
        total += 0.5 * e
    return total


@njit(cache=True, parallel=True, error_model="numpy")
def brute_pair_energy(pos, lam, r0, law):
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    n = pos.shape[0]
    total = 0.0
    for i in prange(n):
        e = 0.0
        for j in range(i + 1, n):
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            r2 = dx * dx + dy * dy
            if r2 < rc2:
                e += pair_energy_limited(r2, lam, r0sq, rc2, uc, gc, law)
        total += e
    return total


@njit(cache=True)
def spring_force(pos, vel, p, tx, ty, k, c, rest):
    """Force of the drag spring on particle p: (elastic fx, fy, damping fx, fy)."""
    dx = pos[p, 0] - tx
    dy = pos[p, 1] - ty
    d2 = dx * dx + dy * dy
    if d2 == 0.0:
        return 0.0, 0.0, -c * vel[p, 0], -c * vel[p, 1]
    d = np.sqrt(d2)
    s = -k * (d - rest) / d
    damp = -c * (vel[p, 0] * dx + vel[p, 1] * dy) / d2
    return s * dx, s * dy, damp * dx, damp * dy


@njit(cache=True)
def spring_energy(pos, p, tx, ty, k, rest):
    if p < 0:
        return 0.0
    dx = pos[p, 0] - tx
    dy = pos[p, 1] - ty
    ext = np.sqrt(dx * dx + dy * dy) - rest
    return 0.5 * k * ext * ext
