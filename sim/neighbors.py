"""The fast force path: a Verlet neighbour list with a skin, Newton's third law, race-free thread blocks.

Contract.
- A `NeighborList` is built over particles counting-sorted into cells of side rl = rc + skin (so every pair
  within rl is in the same or a neighbouring cell), in compressed rows: slot k's neighbours are
  `flat[first[k] : first[k] + cnt[k]]`, the slots m > k within rl of slot k in ascending order (a half list:
  each pair once). Its `status` record says whether it is valid, how often it was rebuilt, the capacity the
  last build needed, the list grid's shape (for the cell-list fallback) and whether the slot-order arrays
  still hold the state the last fast-path call ended with. Thread t builds and later reads the rows of its
  block of slots [lo_t, hi_t) inside its own region t of `flat`, so the build needs one pass and no prefix sum.
  `ref_pos[k]` is where slot k was at the build, `spans[t]` = (lo_t, one past the highest slot block t reaches).
- It stays valid while no particle has moved more than skin / 2 since the build (two particles then cannot have
  closed the skin between them unseen): the drift returns the largest squared displacement and the caller
  rebuilds when it passes (skin / 2)^2.
- `half_list_forces` computes each pair once and applies +F to one particle and -F to the other. Thread t writes
  only the forces of its own block [lo_t, hi_t); a neighbour beyond hi_t (the next few rows of cells, since
  slots are in cell order) goes to the thread's side buffer, added in after the parallel loop. No atomics, no
  races, deterministic, and no (threads x N) buffers to clear and sum.
- A region too small for its rows makes `build_list` return the capacity it needs (> flat.size); the list is then
  incomplete, the caller uses the plain cell path for that step and grows `flat`.
- The state is in slot order while these kernels run (the fast path keeps it so for a whole call, see
  sim.fast_path), so every access but the neighbours' positions is sequential; `gather`, `scatter` and
  `permute_in_place` move arrays between particle order and slot order.
- The lifecycle over a `sim.workspace.Workspace`: `rebuild_list` (from particle order), `resort_and_rebuild`
  (in slot order, carrying the state and `order` along), `listed_pair_forces` (the list, or the cell list over
  the list's cells while it is incomplete).
Forces equal the brute-force reference to rounding (tests hold them to 1e-10 relative); in the mixed precision
(sim.forces.mixed_ff) to float32's (tests/test_precision.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .forces import (grid_pair_forces, limited, mixed_ff, mixed_law, pair_energy_and_virial, pair_energy_limited,
                     pair_ff, smoothing)
from .one_thread import one_thread
from .partition import (CellSort, Grid, axis_cell, build_cells, grid_geometry, neighbour_rows, row_span,
                        set_obstacle_grid)

# The list's indices are unsigned: numba then knows they are never negative and drops the wrap-around test
# from every neighbour access (measured: 18% off the force kernel at 1M particles).
LIST_INDEX = np.uint32

NL_STATUS = np.dtype([("valid", np.bool_), ("rebuilds", np.int64), ("need", np.int64), ("ncx", np.int64),
                      ("ncy", np.int64), ("slots_current", np.bool_)], align=True)


class NeighborList(NamedTuple):
    """The half list in compressed rows, per thread region (see module)."""
    flat: np.ndarray     # (capacity,) LIST_INDEX: the rows, thread t's inside region t
    first: np.ndarray    # (N,) LIST_INDEX: slot k's row starts at flat[first[k]]
    cnt: np.ndarray      # (N,) LIST_INDEX: and has cnt[k] entries
    ref_pos: np.ndarray  # (N, 2): where slot k was at the build
    side: np.ndarray     # (threads, N, 2): each thread's forces on slots past its block
    spans: np.ndarray    # (threads, 2) int64: (first slot, one past the highest slot reached) per block
    status: np.ndarray   # (1,) NL_STATUS


def new_neighbor_list(n: int, room: int, threads: int) -> NeighborList:
    """An empty (invalid) list for n particles with room for `room` neighbours each (n = 0: none)."""
    t = threads if n else 0
    return NeighborList(np.zeros(room * n, LIST_INDEX), np.zeros(n, LIST_INDEX), np.zeros(n, LIST_INDEX),
                        np.zeros((n, 2)), np.zeros((t, n, 2)), np.zeros((max(t, 1), 2), np.int64),
                        np.zeros(1, NL_STATUS))


def with_capacity(nl: NeighborList, capacity: int) -> NeighborList:
    """The same list with a new, larger `flat` (invalid until rebuilt)."""
    nl.status[0]["valid"] = False
    return nl._replace(flat=np.zeros(int(capacity), LIST_INDEX))


@njit(cache=True, parallel=True)
def build_list(spos, scell, cell_start, grid, rl2, nl):
    """Half neighbour list over the 3 x 3 cell block of `grid`, into thread regions of `nl.flat`. Returns the
    capacity of `flat` the rows need (<= flat.shape[0]: the list is complete)."""
    flat = nl.flat
    first = nl.first
    cnt = nl.cnt
    ref_pos = nl.ref_pos
    spans = nl.spans
    ncx = grid.ncx
    ncy = grid.ncy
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


@njit(cache=True, inline="always")
def _block_forces(spos, flat, first, cnt, force, sd, lo, hi, law, c, limit2, sums, mixed):
    """One thread block's rows of half_list_forces; returns (clamped pairs, pair energy, pair virial). Inlined
    into its two call sites with `sums` a constant, so the compiler removes the sums from the loop that does not
    take them (a branch tested per pair cost 10-20% of the whole step: `benchmarks/interleaved.py`). `mixed`
    (sim.codes.Precision.MIXED): the law in float32 (sim.forces.mixed_ff) on r^2 taken in float64 from the
    float64 positions, so a separation is exact to float32's precision whatever the box size (absolute float32
    coordinates in a box 1,000 r0 wide leave 14 bits); which pairs lie within the cutoff, the energy and the
    sums stay float64. `mixed` is tested per pair, not inlined as a constant too: four inlined copies made a
    first start's compile 164 s against 119 s without the dial, this 133 s, and the float64 force pass alone
    measured the same (best of 15, three runs each: 27.3-28.5 against 26.5-27.4 ns a particle at 10k,
    25.1-25.8 against 26.4-26.5 at 100k)."""
    lam = law.lam
    r0sq = c.r0sq
    rc2 = c.rc2
    g_c = c.g_c
    l12_32, r0sq_32, gc2_32, limit2_32 = mixed_law(lam, c, limit2)
    hits = 0
    e_block = 0.0
    w_block = 0.0
    for k in range(lo, hi):
        xi = spos[k, 0]
        yi = spos[k, 1]
        fx = 0.0
        fy = 0.0
        e = 0.0
        w = 0.0
        q0 = first[k]
        for q in range(q0, q0 + cnt[k]):
            m = flat[q]
            dx = xi - spos[m, 0]
            dy = yi - spos[m, 1]
            r2 = dx * dx + dy * dy
            if mixed:
                ff, hit = mixed_ff(r2, l12_32, r0sq_32, gc2_32, limit2_32, limit2, r0sq)
            else:
                ff, hit = limited(pair_ff(r2, lam, r0sq, g_c), r2, limit2)  # a rare, well-predicted branch
            hits += 1 if hit and r2 < rc2 else 0
            # Pairs between rc and rc + skin get zero, by a select rather than a branch: which side of rc a
            # listed pair is on is a coin toss, and a mispredicted branch costs more than the arithmetic.
            ff = ff if r2 < rc2 else 0.0
            if sums:  # a select, not a branch, on the cutoff (as for ff): the energy is computed either way
                u = pair_energy_limited(r2, law, c)
                e += u if r2 < rc2 else 0.0
                w += ff * r2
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
        e_block += e
        w_block += w
    return hits, e_block, w_block


# contract (fused multiply-add) and arcp (x / y as x * (1 / y)) only: no reassociation, so sums keep their order
# and the result stays deterministic. error_model="numpy" as for every pair kernel (sim.forces).
@njit(cache=True, parallel=True, fastmath={"contract", "arcp"}, error_model="numpy")
def half_list_forces(spos, nl, law, force, sums=False, mixed=False):
    """Pair forces from the half list into force (slot order). Returns (clamped pairs, pair energy, pair
    virial): with `sums` the pair energy U_L and the virial r . F of the same pairs are summed in the same pass
    (what the recorder and the panel read after a call: no pass of their own), else both are 0. `mixed`: the
    law in float32 (see _block_forces)."""
    flat = nl.flat
    first = nl.first
    cnt = nl.cnt
    side = nl.side
    spans = nl.spans
    c = smoothing(law.lam, law.r0)
    limit2 = law.limit * law.limit
    n = spos.shape[0]
    threads = spans.shape[0]
    clamps = 0
    energy = 0.0
    virial = 0.0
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
        if sums:
            hits, e_block, w_block = _block_forces(spos, flat, first, cnt, force, sd, lo, hi, law, c, limit2, True,
                                                   mixed)
        else:
            hits, e_block, w_block = _block_forces(spos, flat, first, cnt, force, sd, lo, hi, law, c, limit2, False,
                                                   mixed)
        clamps += hits
        energy += e_block
        virial += w_block
    fold_side_buffers(force, side, spans)
    return clamps, energy, virial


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
def displacement2(x, y, ref_pos, k):
    """Squared distance of (x, y) from where slot k was at the build; NaN counts as infinitely far (a rebuild,
    and the guard reports it)."""
    dx = x - ref_pos[k, 0]
    dy = y - ref_pos[k, 1]
    d2 = dx * dx + dy * dy
    return d2 if d2 == d2 else 1e300


@njit(cache=True, inline="always")
def _gather_row(pos, order, ref_pos, spos, k):
    i = order[k]
    x = pos[i, 0]
    y = pos[i, 1]
    spos[k, 0] = x
    spos[k, 1] = y
    return displacement2(x, y, ref_pos, k)


@njit(cache=True, parallel=True)
def gather_and_check(pos, order, ref_pos, spos):
    """spos[k] = pos[order[k]]; returns the largest squared displacement from ref_pos."""
    worst = 0.0
    if one_thread():
        for k in range(pos.shape[0]):
            worst = max(worst, _gather_row(pos, order, ref_pos, spos, k))
    else:
        for k in prange(pos.shape[0]):
            worst = max(worst, _gather_row(pos, order, ref_pos, spos, k))
    return worst


@njit(cache=True, inline="always")
def _gather_copy(src, order, dst, k):
    i = order[k]
    dst[k, 0] = src[i, 0]
    dst[k, 1] = src[i, 1]


@njit(cache=True, parallel=True)
def gather(src, order, dst):
    """dst[k] = src[order[k]] (particle order to slot order)."""
    if one_thread():
        for k in range(src.shape[0]):
            _gather_copy(src, order, dst, k)
    else:
        for k in prange(src.shape[0]):
            _gather_copy(src, order, dst, k)


@njit(cache=True, parallel=True)
def gather_cells(pos, sort, spos, scell):
    """Positions and cells into the sort's slot order: spos[k] = pos[order[k]], scell[k] = its cell."""
    order = sort.order
    cell_of = sort.cell_of
    for k in prange(pos.shape[0]):
        i = order[k]
        spos[k, 0] = pos[i, 0]
        spos[k, 1] = pos[i, 1]
        scell[k] = cell_of[i]


@njit(cache=True, inline="always")
def _scatter_row(src, order, dst, also, k):
    i = order[k]
    x = src[k, 0]
    y = src[k, 1]
    dst[i, 0] = x
    dst[i, 1] = y
    if also is not None:
        also[i, 0] = x
        also[i, 1] = y


@njit(cache=True, parallel=True)
def scatter(src, order, dst, also=None):
    """dst[order[k]] = src[k] (slot order back to particle order), and into `also` as well if given."""
    if one_thread():
        for k in range(src.shape[0]):
            _scatter_row(src, order, dst, also, k)
    else:
        for k in prange(src.shape[0]):
            _scatter_row(src, order, dst, also, k)


@njit(cache=True, parallel=True)
def permute_in_place(a, perm, tmp):
    """a[k] = a[perm[k]] for every k, through tmp (same shape)."""
    gather(a, perm, tmp)
    for k in prange(a.shape[0]):
        a[k, 0] = tmp[k, 0]
        a[k, 1] = tmp[k, 1]


@njit(cache=True, parallel=True)
def _compose(order, perm, tmp):
    for k in prange(order.shape[0]):
        tmp[k] = order[perm[k]]
    for k in prange(order.shape[0]):
        order[k] = tmp[k]


@njit(cache=True, parallel=True)
def _slot_cells(spos, grid, scell):
    ncx = grid.ncx
    for k in prange(spos.shape[0]):
        scell[k] = axis_cell(spos[k, 1], grid.h, grid.iy0, grid.ncy) * ncx + axis_cell(spos[k, 0], grid.h,
                                                                                        grid.ix0, ncx)


# ------------------------------------------------------------------------------------------------ lifecycle
# ws: a sim.workspace.Workspace; p: a sim.workspace.StepParams.

@njit(cache=True)
def _build(ws, grid, p):
    """Build the half list over the slot-order positions and cells of `grid` and record its status."""
    rl = p.cutoff + p.skin
    nl = ws.nlist
    need = build_list(ws.slots.pos, ws.slots.cell, ws.sort.cell_start, grid, rl * rl, nl)
    st = nl.status[0]
    st.rebuilds += 1
    st.need = need
    st.valid = need <= nl.flat.shape[0]
    st.ncx = grid.ncx
    st.ncy = grid.ncy


@njit(cache=True)
def _list_grid(pos, ws, p):
    """Re-choose the collision grid (cells of rc) for pos, and return the list's grid (cells of rc + skin)."""
    set_obstacle_grid(ws.obstacles, grid_geometry(pos, p.cutoff, p.max_cells))
    return grid_geometry(pos, p.cutoff + p.skin, p.max_cells)


@njit(cache=True)
def rebuild_list(pos, ws, p):
    """From particle order: sort into cells of rc + skin, gather the positions into slot order, build."""
    grid = _list_grid(pos, ws, p)
    build_cells(pos, grid, ws.sort)
    gather_cells(pos, ws.sort, ws.slots.pos, ws.slots.cell)
    _build(ws, grid, p)


@njit(cache=True)
def resort_and_rebuild(ws, old_pos, old_vel, p):
    """In slot order: re-sort the state held in slot order (positions, velocities, and the step's saved old
    state) into the cells of the current positions, carry `order` along, and build the list. Particles move
    little between rebuilds, so the permutation is nearly local and cheap on the cache."""
    slots = ws.slots
    sort = ws.sort
    grid = _list_grid(slots.pos, ws, p)
    perm = slots.cell  # scratch until the cells are written below
    build_cells(slots.pos, grid, CellSort(sort.cell_of, sort.cell_start, perm))
    # The force in slot order is about to be recomputed, so its array serves as the scratch of the permutations.
    for a in (slots.pos, slots.vel, old_pos, old_vel):
        permute_in_place(a, perm, slots.force)
    _compose(sort.order, perm, sort.cell_of)
    _slot_cells(slots.pos, grid, slots.cell)
    _build(ws, grid, p)


@njit(cache=True)
def listed_pair_forces(ws, law, sums=False, mixed=False):
    """Pair forces over the neighbour list into ws.slots.force (slot order). With an incomplete list (overflow)
    the cell list over the list's (larger) cells is used, still exact (and float64). Returns (clamped pairs,
    pair energy, pair virial, whether the two sums were taken): with `sums` and a valid list they come from the
    same pass (half_list_forces, `mixed` its precision); the fallback does not take them (NaN, False)."""
    st = ws.nlist.status[0]
    slots = ws.slots
    if st.valid:
        clamps, energy, virial = half_list_forces(slots.pos, ws.nlist, law, slots.force, sums, mixed)
        return clamps, energy, virial, sums
    grid = Grid(0, 0, st.ncx, st.ncy, 0.0)  # the fallback reads only the list grid's shape
    return grid_pair_forces(slots.pos, slots.cell, ws.sort.cell_start, grid, law, slots.force), np.nan, np.nan, False


@njit(cache=True)
def restore_list(ws, p):
    """Rebuild the list exactly as it was, from `ws.sort.order` and `ws.nlist.ref_pos` (slot order) as a valid
    list left them: the slots are then in cell order, so the stable sort keeps them where they are and the rows
    come out the same, entry for entry (what a snapshot needs to continue bit for bit). Returns False (list
    left invalid) if the slots are not in cell order, i.e. what was given was not a valid list's."""
    slots = ws.slots
    sort = ws.sort
    n = slots.pos.shape[0]
    for k in range(n):
        slots.pos[k, 0] = ws.nlist.ref_pos[k, 0]
        slots.pos[k, 1] = ws.nlist.ref_pos[k, 1]
    grid = _list_grid(slots.pos, ws, p)
    perm = slots.cell
    build_cells(slots.pos, grid, CellSort(sort.cell_of, sort.cell_start, perm))
    for k in range(n):
        if perm[k] != k:
            ws.nlist.status[0].valid = False
            return False
    _slot_cells(slots.pos, grid, slots.cell)
    _build(ws, grid, p)
    return ws.nlist.status[0].valid


@njit(cache=True, parallel=True, error_model="numpy")
def half_list_sums(spos, nl, law, half_skin2):
    """(pair energy, pair virial, ok) of the slot-order positions `spos` over the half list: each pair once, no
    sort, no writes. ok is False (and the sums not to be used) if a slot has moved more than half the skin since
    the build: the list might then miss a pair within the cutoff."""
    flat = nl.flat
    first = nl.first
    cnt = nl.cnt
    ref_pos = nl.ref_pos
    c = smoothing(law.lam, law.r0)
    rc2 = c.rc2
    limit2 = law.limit * law.limit
    energy = 0.0
    virial = 0.0
    worst = 0.0
    for k in prange(spos.shape[0]):
        xi = spos[k, 0]
        yi = spos[k, 1]
        worst = max(worst, displacement2(xi, yi, ref_pos, k))
        e = 0.0
        w = 0.0
        q0 = first[k]
        for q in range(q0, q0 + cnt[k]):
            m = flat[q]
            dx = xi - spos[m, 0]
            dy = yi - spos[m, 1]
            r2 = dx * dx + dy * dy
            if r2 < rc2:
                u, v = pair_energy_and_virial(r2, law, c, limit2)
                e += u
                w += v
        energy += e
        virial += w
    return energy, virial, worst <= half_skin2


@njit(cache=True, inline="always")
def _pair_terms(dx, dy, law, c, limit2):
    """(U_L, r . F) of one pair at separation (dx, dy): zero at and beyond the cutoff."""
    r2 = dx * dx + dy * dy
    if r2 < c.rc2:
        return pair_energy_and_virial(r2, law, c, limit2)
    return 0.0, 0.0


@njit(cache=True, error_model="numpy")
def moved_pair_change(slots, cell_start, ncx, ncy, law, ref_pos, half_skin2):
    """(change of the pair energy, change of the pair virial, ok) from the slots marked in `slots.moved` having
    gone from `slots.moved_from` to `slots.pos` (a collision's projection after the force pass summed the pairs
    at the old positions), over the list's cells (`slots.cell`, `cell_start` of the list grid ncx x ncy): each
    pair with a moved end once, U_L and r . F at the new separation minus at the old. Clears the marks. ok is
    False if a moved slot now lies farther than half the skin from its build position (a pair within the
    cutoff could then lie outside the cells' 3 x 3 block). O(N) to find the marks, then only the moved slots'
    cells: at 1k particles on the floor, a few microseconds where a pass over the list cost 0.3 ms."""
    spos = slots.pos
    moved = slots.moved
    old = slots.moved_from
    scell = slots.cell
    c = smoothing(law.lam, law.r0)
    limit2 = law.limit * law.limit
    d_energy = 0.0
    d_virial = 0.0
    worst = 0.0
    n = spos.shape[0]
    for k in range(n):
        if moved[k] == 0:
            continue
        xk = spos[k, 0]
        yk = spos[k, 1]
        worst = max(worst, displacement2(xk, yk, ref_pos, k))
        cx, cy, row0, row1 = neighbour_rows(scell[k], ncx, ncy)
        for ry in range(row0, row1):
            start, stop = row_span(cell_start, ncx, cx, ry)
            for m in range(start, stop):
                if m == k or (moved[m] != 0 and m < k):  # a pair of two moved slots: counted from the lower
                    continue
                xm = spos[m, 0]
                ym = spos[m, 1]
                oxm = old[m, 0] if moved[m] != 0 else xm
                oym = old[m, 1] if moved[m] != 0 else ym
                u_new, w_new = _pair_terms(xk - xm, yk - ym, law, c, limit2)
                u_old, w_old = _pair_terms(old[k, 0] - oxm, old[k, 1] - oym, law, c, limit2)
                d_energy += u_new - u_old
                d_virial += w_new - w_old
    for k in range(n):
        moved[k] = 0
    return d_energy, d_virial, worst <= half_skin2
