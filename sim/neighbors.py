"""The fast force path: a Verlet neighbour list with a skin, Newton's third law, race-free thread blocks.

Contract.
- The list is built over particles counting-sorted into cells of side rl = rc + skin (so every pair within rl is
  in the same or a neighbouring cell), in compressed rows: slot k's neighbours are
  `flat[first[k] : first[k] + cnt[k]]`, the slots m > k within rl of slot k in ascending order (a half list:
  each pair once). Thread t builds and later reads the rows of its block of slots [lo_t, hi_t) inside its own
  region t of `flat`, so the build needs one pass and no prefix sum. `ref_pos[k]` is where slot k was at the
  build, `spans[t]` = (lo_t, one past the highest slot block t reaches).
- It stays valid while no particle has moved more than skin / 2 since the build (two particles then cannot have
  closed the skin between them unseen): the drift returns the largest squared displacement and the caller
  rebuilds when it passes (skin / 2)^2.
- `half_list_forces` computes each pair once and applies +F to one particle and -F to the other. Thread t writes
  only the forces of its own block [lo_t, hi_t); a neighbour beyond hi_t (the next few rows of cells, since
  slots are in cell order) goes to the thread's side buffer, added in after the parallel loop. No atomics, no
  races, deterministic, and no (threads x N) buffers to clear and sum.
- A region too small for its rows makes `build_list` return the capacity it needs (> flat.size); the list is then
  incomplete, the caller uses the plain cell path for that step and grows `flat`.
- The state is in slot order while these kernels run (the simulation keeps it so for a whole call, see
  sim.integrators), so every access but the neighbours' positions is sequential; `gather`, `scatter` and
  `permute_in_place` move arrays between particle order and slot order.
Forces equal the brute-force reference to rounding (tests hold them to 1e-10 relative).
"""

from __future__ import annotations

from numba import njit, prange

from .forces import limited, lj_constants, pair_ff
from .partition import neighbour_rows, row_span


@njit(cache=True, parallel=True)
def build_list(spos, scell, cell_start, ncx, ncy, rl2, flat, first, cnt, ref_pos, spans):
    """Half neighbour list over the 3 x 3 cell block, into thread regions of `flat`. Returns the capacity of
    `flat` the rows need (<= flat.shape[0]: the list is complete)."""
    n = spos.shape[0]
    threads = spans.shape[0]
    cap = flat.shape[0]
    need = 0
    for t in prange(threads):
        lo = t * n // threads
        hi = (t + 1) * n // threads
        base = t * cap // threads
        end = (t + 1) * cap // threads
        w = base
        top = hi
        for k in range(lo, hi):
            cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
            xi = spos[k, 0]
            yi = spos[k, 1]
            first[k] = min(w, end)
            for ry in range(row0, row1):
                start, stop = row_span(cell_start, ncx, cx, ry)
                for m in range(max(start, k + 1), stop):
                    dx = xi - spos[m, 0]
                    dy = yi - spos[m, 1]
                    near = dx * dx + dy * dy < rl2
                    # Written unconditionally and kept only if near: no unpredictable branch in the loop.
                    if w < end:
                        flat[w] = m
                    w += 1 if near else 0
                    top = max(top, m + 1 if near else 0)
            cnt[k] = min(w, end) - first[k]
            ref_pos[k, 0] = xi
            ref_pos[k, 1] = yi
        spans[t, 0] = lo
        spans[t, 1] = top
        need = max(need, (w - base) * threads + threads)
    return need


# contract (fused multiply-add) and arcp (x / y as x * (1 / y)) only: no reassociation, so sums keep their order
# and the result stays deterministic. error_model="numpy" as for every pair kernel (sim.forces).
@njit(cache=True, parallel=True, fastmath={"contract", "arcp"}, error_model="numpy")
def half_list_forces(spos, flat, first, cnt, lam, r0, flimit, force, side, spans):
    """Pair forces from the half list into force (slot order). Returns the number of clamped pairs."""
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    flimit2 = flimit * flimit
    n = spos.shape[0]
    threads = spans.shape[0]
    clamps = 0
    for t in prange(threads):
        lo = (t * n) // threads
        hi = ((t + 1) * n) // threads
        sd = side[t]
        for k in range(lo, hi):
            force[k, 0] = 0.0
            force[k, 1] = 0.0
        for m in range(spans[t, 1] - hi):
            sd[m, 0] = 0.0
            sd[m, 1] = 0.0
        hits = 0
        for k in range(lo, hi):
            xi = spos[k, 0]
            yi = spos[k, 1]
            fx = 0.0
            fy = 0.0
            q0 = first[k]
            for q in range(q0, q0 + cnt[k]):
                m = flat[q]
                dx = xi - spos[m, 0]
                dy = yi - spos[m, 1]
                r2 = dx * dx + dy * dy
                ff, hit = limited(pair_ff(r2, lam, r0sq, gc), r2, flimit2)  # a rare, well-predicted branch
                hits += 1 if hit and r2 < rc2 else 0
                # Pairs between rc and rc + skin get zero, by a select rather than a branch: which side of rc a
                # listed pair is on is a coin toss, and a mispredicted branch costs more than the arithmetic.
                ff = ff if r2 < rc2 else 0.0
                gx = ff * dx
                gy = ff * dy
                fx += gx
                fy += gy
                if m < hi:  # the block's own slot (nearly always: well predicted)
                    force[m, 0] -= gx
                    force[m, 1] -= gy
                else:  # a slot of the next blocks: into this thread's side buffer
                    sd[m - hi, 0] -= gx
                    sd[m - hi, 1] -= gy
            force[k, 0] += fx
            force[k, 1] += fy
        clamps += hits
    fold_side_buffers(force, side, spans)
    return clamps


@njit(cache=True)
def fold_side_buffers(force, side, spans):
    """Add each thread's side buffer into the slots it stands for, after the parallel loop of a pair kernel
    (a few rows of cells per block, so serial)."""
    n = force.shape[0]
    threads = spans.shape[0]
    for t in range(threads - 1):
        hi = ((t + 1) * n) // threads
        sd = side[t]
        for m in range(hi, spans[t, 1]):
            force[m, 0] += sd[m - hi, 0]
            force[m, 1] += sd[m - hi, 1]


@njit(cache=True, inline="always")
def drift_particle(x, y, vx, vy, fx, fy, dt):
    """Velocity Verlet's first half for one particle: v += F dt/2, x += v dt."""
    vx += 0.5 * dt * fx
    vy += 0.5 * dt * fy
    return x + dt * vx, y + dt * vy, vx, vy


@njit(cache=True, inline="always")
def displacement2(x, y, ref_pos, k):
    """Squared distance of (x, y) from where slot k was at the build; NaN counts as infinitely far (a rebuild,
    and the guard reports it)."""
    dx = x - ref_pos[k, 0]
    dy = y - ref_pos[k, 1]
    d2 = dx * dx + dy * dy
    return d2 if d2 == d2 else 1e300


@njit(cache=True, parallel=True)
def drift(pos, vel, force, old_pos, old_vel, dt, ref_pos):
    """Save the old state and do velocity Verlet's first half, in slot order; returns the largest squared
    displacement from ref_pos."""
    worst = 0.0
    for k in prange(pos.shape[0]):
        x = pos[k, 0]
        y = pos[k, 1]
        vx = vel[k, 0]
        vy = vel[k, 1]
        old_pos[k, 0] = x
        old_pos[k, 1] = y
        old_vel[k, 0] = vx
        old_vel[k, 1] = vy
        x, y, vx, vy = drift_particle(x, y, vx, vy, force[k, 0], force[k, 1], dt)
        vel[k, 0] = vx
        vel[k, 1] = vy
        pos[k, 0] = x
        pos[k, 1] = y
        worst = max(worst, displacement2(x, y, ref_pos, k))
    return worst


@njit(cache=True, parallel=True)
def gather_and_check(pos, order, ref_pos, spos):
    """spos[k] = pos[order[k]]; returns the largest squared displacement from ref_pos."""
    worst = 0.0
    for k in prange(pos.shape[0]):
        i = order[k]
        x = pos[i, 0]
        y = pos[i, 1]
        spos[k, 0] = x
        spos[k, 1] = y
        worst = max(worst, displacement2(x, y, ref_pos, k))
    return worst


@njit(cache=True, parallel=True)
def gather(src, order, dst):
    """dst[k] = src[order[k]] (particle order to slot order)."""
    for k in prange(src.shape[0]):
        i = order[k]
        dst[k, 0] = src[i, 0]
        dst[k, 1] = src[i, 1]


@njit(cache=True, parallel=True)
def scatter(src, order, dst, also=None):
    """dst[order[k]] = src[k] (slot order back to particle order), and into `also` as well if given."""
    for k in prange(src.shape[0]):
        i = order[k]
        x = src[k, 0]
        y = src[k, 1]
        dst[i, 0] = x
        dst[i, 1] = y
        if also is not None:
            also[i, 0] = x
            also[i, 1] = y


@njit(cache=True, parallel=True)
def permute_in_place(a, perm, tmp):
    """a[k] = a[perm[k]] for every k, through tmp (same shape)."""
    gather(a, perm, tmp)
    for k in prange(a.shape[0]):
        a[k, 0] = tmp[k, 0]
        a[k, 1] = tmp[k, 1]
