"""The fast force path: a Verlet neighbour list with a skin, Newton's third law, and per-thread force buffers.

Contract.
- The list is built from particles counting-sorted into cells of side rl = rc + skin (so every pair within rl is
  in the same or a neighbouring cell). `nbr[k, :cnt[k]]` are the sorted slots m > k within rl of slot k (a half
  list: each pair once). `ref_pos[k]` is where slot k was at the build.
- It stays valid while no particle has moved more than skin / 2 since the build (two particles then cannot have
  closed the skin between them unseen): `gather_and_check` gathers the current positions into sorted order and
  returns the largest displacement, and the caller rebuilds when it passes skin / 2.
- `half_list_forces` computes each pair once and applies +F to one particle and -F to the other. Threads never
  write the same element: thread t owns the contiguous block t of slots and accumulates into its own buffer
  `buf[t]` (only over the span of slots its block reaches, `spans[t]`); the buffers are summed afterwards
  (`sum_buffers`). No atomics, no races, deterministic.
- A particle with more than `nbr.shape[1]` neighbours makes `build_list` report overflow; the caller then uses
  the plain cell path for that step and grows the list.
Forces equal the brute-force reference to rounding (tests hold them to 1e-10 relative).
"""

from __future__ import annotations

from numba import njit, prange

from .forces import limited, lj_constants, pair_ff
from .partition import neighbour_rows, row_span


@njit(cache=True, parallel=True)
def build_list(spos, scell, cell_start, ncx, ncy, rl2, nbr, cnt, ref_pos):
    """Half neighbour list over the 3 x 3 cell block; returns the largest neighbour count seen (> nbr.shape[1]
    means overflow: the list is incomplete)."""
    n = spos.shape[0]
    cap = nbr.shape[1]
    worst = 0
    for k in prange(n):
        cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
        xi = spos[k, 0]
        yi = spos[k, 1]
        count = 0
        for ry in range(row0, row1):
            start, stop = row_span(cell_start, ncx, cx, ry)
            for m in range(max(start, k + 1), stop):
                dx = xi - spos[m, 0]
                dy = yi - spos[m, 1]
                if dx * dx + dy * dy < rl2:
                    if count < cap:
                        nbr[k, count] = m
                    count += 1
        cnt[k] = min(count, cap)
        worst = max(worst, count)
        ref_pos[k, 0] = xi
        ref_pos[k, 1] = yi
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
        dx = x - ref_pos[k, 0]
        dy = y - ref_pos[k, 1]
        d2 = dx * dx + dy * dy
        worst = max(worst, d2 if d2 == d2 else 1e300)  # NaN forces a rebuild (and the guard reports it)
    return worst


# contract (fused multiply-add) and arcp (x / y as x * (1 / y)) only: no reassociation, so sums keep their order
# and the result stays deterministic.
@njit(cache=True, parallel=True, fastmath={"contract", "arcp"})
def half_list_forces(spos, nbr, cnt, lam, r0, flimit, buf, spans):
    """Pair forces from the half list into the per-thread buffers. Thread t owns slots [lo_t, hi_t) and writes
    only buf[t, lo_t:top_t] (top_t: one past the highest neighbour slot of its block, recorded in spans[t]), so
    it zeroes and the sum reads only that span instead of every slot."""
    r0sq, rc2, uc, gc = lj_constants(lam, r0)
    flimit2 = flimit * flimit
    n = spos.shape[0]
    threads = buf.shape[0]
    clamps = 0
    for t in prange(threads):
        b = buf[t]
        lo = t * n // threads
        hi = (t + 1) * n // threads
        top = hi
        for k in range(lo, hi):
            c = cnt[k]
            if c > 0:
                top = max(top, nbr[k, c - 1] + 1)  # neighbours are stored in ascending slot order
        for k in range(lo, top):
            b[k, 0] = 0.0
            b[k, 1] = 0.0
        spans[t, 0] = lo
        spans[t, 1] = top
        for k in range(lo, hi):
            xi = spos[k, 0]
            yi = spos[k, 1]
            fx = 0.0
            fy = 0.0
            for q in range(cnt[k]):
                m = nbr[k, q]
                dx = xi - spos[m, 0]
                dy = yi - spos[m, 1]
                r2 = dx * dx + dy * dy
                if r2 < rc2:
                    ff, hit = limited(pair_ff(r2, lam, r0sq, gc), r2, flimit2)
                    if hit:
                        clamps += 1
                    gx = ff * dx
                    gy = ff * dy
                    fx += gx
                    fy += gy
                    b[m, 0] -= gx
                    b[m, 1] -= gy
            b[k, 0] += fx
            b[k, 1] += fy
    return clamps


@njit(cache=True, parallel=True)
def drift_and_gather(pos, vel, force, old_pos, old_vel, dt, order, ref_pos, spos):
    """Velocity Verlet's first half (save the old state, v += F dt/2, x += v dt) done in sorted order and fused
    with the gather of the new positions; returns the largest squared displacement from ref_pos (as
    gather_and_check). One pass over the particles instead of two."""
    worst = 0.0
    for k in prange(pos.shape[0]):
        i = order[k]
        x = pos[i, 0]
        y = pos[i, 1]
        vx = vel[i, 0]
        vy = vel[i, 1]
        old_pos[i, 0] = x
        old_pos[i, 1] = y
        old_vel[i, 0] = vx
        old_vel[i, 1] = vy
        vx += 0.5 * dt * force[i, 0]
        vy += 0.5 * dt * force[i, 1]
        x += dt * vx
        y += dt * vy
        vel[i, 0] = vx
        vel[i, 1] = vy
        pos[i, 0] = x
        pos[i, 1] = y
        spos[k, 0] = x
        spos[k, 1] = y
        dx = x - ref_pos[k, 0]
        dy = y - ref_pos[k, 1]
        d2 = dx * dx + dy * dy
        worst = max(worst, d2 if d2 == d2 else 1e300)
    return worst


@njit(cache=True, parallel=True)
def sum_buffers(buf, spans, order, g, force, vel, kick):
    """force[order[k]] = sum of buf[t, k] over the threads whose span holds k, minus gravity (the scatter back
    to particle order); then vel += kick * force (velocity Verlet's second half kick, fused; kick = 0: none)."""
    threads = buf.shape[0]
    for k in prange(buf.shape[1]):
        fx = 0.0
        fy = 0.0
        for t in range(threads):
            if spans[t, 0] <= k < spans[t, 1]:
                fx += buf[t, k, 0]
                fy += buf[t, k, 1]
        i = order[k]
        fy -= g
        force[i, 0] = fx
        force[i, 1] = fy
        vel[i, 0] += kick * fx
        vel[i, 1] += kick * fy
