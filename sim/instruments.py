"""The lab's instruments: temperature, pressure, the speed distribution, g(r) and the hexatic order psi6.

Contract. Every instrument reads a state (positions, velocities; unit mass, k_B = 1, 2D) and is meant to run
once per frame, not per step. Formulas:
- Kinetic temperature T = sum |v_i - v_cm|^2 / N_f with N_f = 2 N - 2 degrees of freedom: the centre-of-mass
  motion (a block falling under gravity) is flow, not heat, so its two degrees of freedom are not counted. In
  energy units (lambda's); T / lambda is the reduced temperature.
- Virial pressure P = (N_f T + sum_pairs r_ij . F_ij) / (2 A), the 2D virial theorem (Allen and Tildesley eq.
  2.60 with d = 2), over the box area A (the unit box, less the obstacles inside it). `wall_pressure` is the
  second, independent measurement: the momentum the walls, floor and obstacles receive per unit time and unit
  length of their faces, from the collision pass's impulses over a window of simulated time.
- Speeds: the distribution of |v_i - v_cm| against the 2D Maxwell-Boltzmann (Rayleigh) law
  p(v) = (v / T) exp(-v^2 / (2 T)), with a Kolmogorov-Smirnov test (`ks_test`) against its CDF.
- g(r): pair counts in shells of r (each pair counted from both ends), normalised by the count an ideal gas
  (points uniform in the free region D, area A) puts in the shell: N (N - 1) / A^2 times the integral over the
  shell of 2 pi r gamma(r) dr, gamma(r) the region's isotropised set covariance (the mean over directions u of
  the area of D and D shifted by r u in common; Stoyan and Stoyan, "Fractals, random shapes and point fields",
  1994). gamma = A for the unbounded plane, so the count is the familiar N (N - 1) 2 pi r dr / A; in a box it
  falls as A - L r / pi (L the boundary's length), since a centre near a wall has part of its shell outside.
  Without it a uniform gas in the unit box read 1 - 4 r / pi + r^2 / pi: 0.906 at 3 r0 of the scenes, 0.713 at 3 r0
  of the seed's r0. `region_covariance` computes gamma for a box less rectangles exactly (the shifted areas by
  inclusion and exclusion of rectangles' overlaps, the mean over 720 directions). A crystal that fills part of
  the box peaks far above 1. Centres are all particles up to `G_OF_R_CENTRES`, else an even subset of them (the
  cost stays bounded).
- psi6: the local bond-orientational order min(|sum_k exp(6 i theta_jk)| / 6, 1) over the neighbours k within
  `PSI6_SHELL` r0 (between the triangular lattice's first shell at r0 and its second at sqrt(3) r0), averaged
  over the particles. Divided by the lattice's coordination 6 rather than by the neighbour count, so that a
  lone pair in a gas scores 1/6, not 1: 1 inside a triangular crystal (2/3 on its straight edges), lower in a
  liquid, near 0 in a dilute gas.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, prange

from .partition import neighbour_rows, row_span

PSI6_SHELL = 1.5
G_OF_R_CENTRES = 2000


@njit(cache=True)
def degrees_of_freedom(n):
    """N_f = 2 N - 2: two per particle, less the centre of mass's two (0 for fewer than two particles)."""
    return max(2 * n - 2, 0)


def kinetic_temperature(vel: np.ndarray) -> float:
    """T of the thermal velocities (see module); 0 for fewer than two particles."""
    if vel.shape[0] < 2:
        return 0.0
    return temperature_of_sum(thermal_square_sum(np.ascontiguousarray(vel, np.float64)), vel.shape[0])


def temperature_of_sum(thermal_sum: float, n: int) -> float:
    """T from the thermal square sum of n particles (`thermal_square_sum`): the sum over N_f, 0 when N_f is 0."""
    n_dof = degrees_of_freedom(n)
    return thermal_sum / n_dof if n_dof else 0.0


# Compiled, two passes (the mean, then the squares about it: no cancellation when a falling block's flow dwarfs
# its heat): numpy's temporaries cost 0.5 ms at 10k particles, measured on every recorded frame.
@njit(cache=True)
def thermal_square_sum(vel):
    n = vel.shape[0]
    mx = 0.0
    my = 0.0
    for i in range(n):
        mx += vel[i, 0]
        my += vel[i, 1]
    return square_sum_about(vel, mx / n, my / n)


@njit(cache=True, inline="always")
def square_sum_about(vel, mx, my):
    """sum |v - (mx, my)|^2: thermal_square_sum's second pass, given the mean velocity (sim.ledger.state_sums
    sums the velocities in its first pass, with its other sums)."""
    s = 0.0
    for i in range(vel.shape[0]):
        dx = vel[i, 0] - mx
        dy = vel[i, 1] - my
        s += dx * dx + dy * dy
    return s


def virial_pressure(temperature: float, n: int, pair_virial: float, area: float) -> float:
    """P = (N_f T + sum r . F) / (2 A) (see module)."""
    return (degrees_of_freedom(n) * temperature + pair_virial) / (2.0 * area)


def thermal_speeds(vel: np.ndarray) -> np.ndarray:
    return np.hypot(*(vel - vel.mean(axis=0)).T)


def rayleigh_pdf(v, temperature: float):
    """The 2D Maxwell-Boltzmann speed density at T (unit mass)."""
    v = np.asarray(v, dtype=np.float64)
    return v / temperature * np.exp(-v * v / (2.0 * temperature))


def rayleigh_cdf(v, temperature: float):
    v = np.asarray(v, dtype=np.float64)
    return 1.0 - np.exp(-v * v / (2.0 * temperature))


def speed_histogram(vel: np.ndarray, bins: int = 40, v_max: float | None = None):
    """(bin edges, density of the thermal speeds, the Rayleigh density at the bin centres at the measured T).
    The range is [0, v_max], by default [0, max(4 sqrt(T), the top speed)]; binned as numpy.histogram bins."""
    vel = np.ascontiguousarray(vel, np.float64)
    n = vel.shape[0]
    t = kinetic_temperature(vel)
    mx, my = _mean_velocity(vel)
    top = v_max if v_max is not None else max(4.0 * math.sqrt(max(t, 1e-300)), _top_thermal_speed(vel, mx, my))
    edges = np.linspace(0.0, max(top, 1e-12), bins + 1)
    counts = _thermal_speed_counts(vel, edges, mx, my)
    inside = counts.sum()
    density = counts / (max(inside, 1) * np.diff(edges)) if n else np.full(bins, np.nan)
    centres = 0.5 * (edges[1:] + edges[:-1])
    return edges, density, (rayleigh_pdf(centres, t) if t > 0 else np.zeros_like(centres))


# Compiled, without the speeds' array: numpy's thermal_speeds and histogram took 82 ms a read-out at 1M
# particles, more than a panel frame's own drawing.
@njit(cache=True)
def _mean_velocity(vel):
    n = max(vel.shape[0], 1)
    mx = 0.0
    my = 0.0
    for i in range(vel.shape[0]):
        mx += vel[i, 0]
        my += vel[i, 1]
    return mx / n, my / n


@njit(cache=True)
def _top_thermal_speed(vel, mx, my):
    top2 = 0.0
    for i in range(vel.shape[0]):
        dx = vel[i, 0] - mx
        dy = vel[i, 1] - my
        top2 = max(top2, dx * dx + dy * dy)
    return math.sqrt(top2)


@njit(cache=True)
def _thermal_speed_counts(vel, edges, mx, my):
    """Counts of |v_i - (mx, my)| (v_cm) in the bins of the evenly spaced `edges`, as numpy.histogram counts them
    (the last bin holds its right edge; a speed outside the edges is not counted)."""
    bins = edges.shape[0] - 1
    counts = np.zeros(bins, np.int64)
    lo = edges[0]
    hi = edges[bins]
    norm = bins / (hi - lo)
    for i in range(vel.shape[0]):
        dx = vel[i, 0] - mx
        dy = vel[i, 1] - my
        v = math.sqrt(dx * dx + dy * dy)
        if not (lo <= v <= hi):  # (NaN too: numpy.histogram drops it)
            continue
        k = min(int((v - lo) * norm), bins - 1)
        if v < edges[k]:  # rounding put it one bin high or low: the edges decide, as in numpy
            k -= 1
        elif k + 1 < bins and v >= edges[k + 1]:
            k += 1
        counts[k] += 1
    return counts


def ks_test(samples: np.ndarray, cdf) -> tuple[float, float]:
    """(D, p): the Kolmogorov-Smirnov statistic of `samples` against `cdf` and its asymptotic p-value
    (Stephens' small-sample correction of the Kolmogorov distribution)."""
    x = np.sort(np.asarray(samples, dtype=np.float64))
    n = len(x)
    f = cdf(x)
    d = max(float(np.max(np.arange(1, n + 1) / n - f)), float(np.max(f - np.arange(n) / n)))
    lam = (math.sqrt(n) + 0.12 + 0.11 / math.sqrt(n)) * d
    k = np.arange(1, 101)
    p = float(2.0 * np.sum((-1.0) ** (k - 1) * np.exp(-2.0 * k * k * lam * lam)))
    return d, min(max(p, 0.0), 1.0)


@njit(cache=True)
def _pair_counts(pos, centres, r_max, bins):
    """Histogram of the distances below r_max from each centre to every other particle, over cells of side
    r_max (counted by cell: the same pairs as all against all, 100 times fewer distance checks at 10k)."""
    counts = np.zeros(bins, np.int64)
    n = pos.shape[0]
    if n == 0 or centres.shape[0] == 0:
        return counts
    dr = r_max / bins
    r_max2 = r_max * r_max
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for j in range(n):
        if np.isfinite(pos[j, 0]) and np.isfinite(pos[j, 1]):  # a non-finite particle is in no cell
            x0 = min(x0, pos[j, 0])
            y0 = min(y0, pos[j, 1])
            x1 = max(x1, pos[j, 0])
            y1 = max(y1, pos[j, 1])
    if x0 > x1:
        return counts
    # Cells of side r_max, at most about 4 n of them (a sparse spread of particles gets larger cells).
    side = max(r_max, math.sqrt((x1 - x0) * (y1 - y0) / (4.0 * n + 1.0)), (x1 - x0) / 4096.0, (y1 - y0) / 4096.0)
    ncx = int((x1 - x0) / side) + 1
    ncy = int((y1 - y0) / side) + 1
    cell = np.empty(n, np.int64)
    start = np.zeros(ncx * ncy + 1, np.int64)
    for j in range(n):
        if not (np.isfinite(pos[j, 0]) and np.isfinite(pos[j, 1])):
            cell[j] = -1
            continue
        c = min(int((pos[j, 1] - y0) / side), ncy - 1) * ncx + min(int((pos[j, 0] - x0) / side), ncx - 1)
        cell[j] = c
        start[c + 1] += 1
    for c in range(ncx * ncy):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for j in range(n):
        if cell[j] >= 0:
            order[fill[cell[j]]] = j
            fill[cell[j]] += 1
    for a in range(centres.shape[0]):
        i = centres[a]
        if cell[i] < 0:
            continue
        cx = cell[i] % ncx
        cy = cell[i] // ncx
        for ry in range(max(cy - 1, 0), min(cy + 2, ncy)):
            for rx in range(max(cx - 1, 0), min(cx + 2, ncx)):
                c = ry * ncx + rx
                for q in range(start[c], start[c + 1]):
                    j = order[q]
                    if j == i:
                        continue
                    dx = pos[i, 0] - pos[j, 0]
                    dy = pos[i, 1] - pos[j, 1]
                    r2 = dx * dx + dy * dy
                    if r2 < r_max2:
                        # min: sqrt(r2) / dr can round up to `bins` just below r_max (numba checks no bounds)
                        counts[min(int(math.sqrt(r2) / dr), bins - 1)] += 1
    return counts


def radial_distribution(pos: np.ndarray, r_max: float, bins: int = 100, area: float = 1.0, region=None):
    """(bin centres, g(r)) of the positions (see module): `region` = (box, holes) as `region_covariance` takes
    them, the free region whose edges the ideal gas's count allows for (its area then replaces `area`); None: the
    unbounded plane at the density N / `area`."""
    n = pos.shape[0]
    step = max(1, -(-n // G_OF_R_CENTRES))
    centres = np.arange(0, n, step, dtype=np.int64)
    counts = _pair_counts(np.ascontiguousarray(pos, dtype=np.float64), centres, float(r_max), int(bins))
    edges = np.linspace(0.0, r_max, bins + 1)
    if region is None:
        shell = math.pi * np.diff(edges ** 2) / area  # the integral of 2 pi r A dr / A^2 over each shell
    else:
        shell = _shell_fractions(tuple(float(v) for v in region[0]),
                                 tuple(tuple(float(v) for v in h) for h in region[1]), float(r_max), int(bins))
    ideal = len(centres) * (n - 1) * shell  # pairs an ideal gas of the same density puts in each shell
    return 0.5 * (edges[1:] + edges[:-1]), counts / np.maximum(ideal, 1e-300)


COVARIANCE_DIRECTIONS = 720  # the integrand is smooth between a few kinks: the mean is exact to about 1e-6
SHELL_NODES = 4  # Gauss-Legendre nodes a shell: exact for gamma of a polynomial of degree 6 or less in r


def _overlap(a, b, dx, dy):
    """|a and b shifted by (dx, dy)|, a and b as (xmin, ymin, xmax, ymax), dx and dy arrays."""
    w = np.minimum(a[2], b[2] + dx) - np.maximum(a[0], b[0] + dx)
    h = np.minimum(a[3], b[3] + dy) - np.maximum(a[1], b[1] + dy)
    return np.maximum(w, 0.0) * np.maximum(h, 0.0)


def region_covariance(r, box, holes=()) -> np.ndarray:
    """gamma(r) (see module) of the rectangle `box` less the rectangles `holes`, each (xmin, ymin, xmax, ymax), at
    the distances `r`. The holes are clipped to the box and must not overlap one another (the scene's obstacles do
    not): D and D + x then share |B & B+x| - sum |H_i & B+x| - sum |B & H_i+x| + sum |H_i & H_j+x|."""
    box = tuple(float(v) for v in box)
    holes = [h for h in ((max(h[0], box[0]), max(h[1], box[1]), min(h[2], box[2]), min(h[3], box[3]))
                         for h in holes) if h[0] < h[2] and h[1] < h[3]]
    theta = (np.arange(COVARIANCE_DIRECTIONS) + 0.5) * (2.0 * math.pi / COVARIANCE_DIRECTIONS)
    r = np.asarray(r, dtype=np.float64)
    dx = r[..., None] * np.cos(theta)
    dy = r[..., None] * np.sin(theta)
    shared = _overlap(box, box, dx, dy)
    for h in holes:
        shared -= _overlap(h, box, dx, dy) + _overlap(box, h, dx, dy)
        for g in holes:
            shared += _overlap(h, g, dx, dy)
    return shared.mean(axis=-1)


@functools.lru_cache(maxsize=16)
def _shell_fractions(box, holes, r_max, bins) -> np.ndarray:
    """For each of `bins` shells up to r_max: the chance that a point uniform in the region lies in the shell
    around another (the integral of 2 pi r gamma(r) / A^2 over it), by Gauss-Legendre in each shell."""
    area = float(region_covariance(np.zeros(1), box, holes)[0])
    edges = np.linspace(0.0, r_max, bins + 1)
    x, w = np.polynomial.legendre.leggauss(SHELL_NODES)
    half = 0.5 * np.diff(edges)
    r = (0.5 * (edges[1:] + edges[:-1]))[:, None] + half[:, None] * x[None, :]
    integrand = 2.0 * math.pi * r * region_covariance(r, box, holes)
    fractions = (integrand * w[None, :]).sum(axis=1) * half / (area * area)
    fractions.setflags(write=False)  # (cached: every caller gets this array)
    return fractions


@njit(cache=True, parallel=True)
def psi6_cells(spos, scell, cell_start, grid, r_cut):
    """The mean local |psi6| (see module) over particles in cell order on `grid` (cells >= r_cut)."""
    ncx = grid.ncx
    ncy = grid.ncy
    r_cut2 = r_cut * r_cut
    total = 0.0
    for k in prange(spos.shape[0]):
        cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
        re = 0.0
        im = 0.0
        for ry in range(row0, row1):
            start, stop = row_span(cell_start, ncx, cx, ry)
            for m in range(start, stop):
                dx = spos[m, 0] - spos[k, 0]
                dy = spos[m, 1] - spos[k, 1]
                r2 = dx * dx + dy * dy
                if r2 < r_cut2 and r2 > 0.0:  # not itself, nor one on the same point (a bond with no direction)
                    # exp(6 i theta) = ((dx + i dy)^2)^3 / r^6: no trigonometry (atan2, cos and sin per bond
                    # were most of this pass)
                    a = dx * dx - dy * dy
                    b = 2.0 * dx * dy
                    a2 = a * a - b * b
                    b2 = 2.0 * a * b
                    inv = 1.0 / (r2 * r2 * r2)
                    re += (a2 * a - b2 * b) * inv
                    im += (a2 * b + b2 * a) * inv
        # Divided by 6 (the triangular lattice's coordination), not by the count: a particle with one or two
        # neighbours (a gas) would otherwise score 1.
        total += min(math.sqrt(re * re + im * im) / 6.0, 1.0)
    return total / max(spos.shape[0], 1)
