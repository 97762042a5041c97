"""Cell-grid Verlet neighbour lists of the Numba engine.

Sphere pairs are listed (i < j, different bodies) when their gap is below the skin; sphere
to mesh-triangle candidates likewise.  Lists are rebuilt when a sphere has moved more than
half the skin (or a sphere plus a moving mesh more than the skin) since the last build.

The pair list is sorted by body pair (key ``body_i * n_bodies + body_j``, then sphere
indices), so all sphere contacts of one body pair are contiguous ("segments"); the force loop
counts the contacts of a segment before computing its forces (the damping share of
:mod:`.forces`).  One thread builds it on a half stencil (each pair of spheres in neighbouring
cells tested once) and sorts it by counting; several build it body by body in ranges; both
give the same list.  Tangential histories are carried from the old list to the new one by a
merge join on the sorted keys, so they survive rebuilds.  Each pair's gap at the build is kept,
so that between builds the force loop visits only the pairs near enough to touch
(:func:`fill_near`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .kernels import closest_point_cylinder, closest_point_triangle

# A point whose distance from a triangle's plane, or from the plane through one of its edges
# perpendicular to the triangle, is at least d (1 + PLANE_REJECT_MARGIN) on the far side is
# farther than d from the triangle: the margin (1e-9 of a sphere's reach) is far above the
# rounding of either distance (about 1e-16 of the coordinates)
PLANE_REJECT_MARGIN = 1.0 + 1e-9
# The pair scan's first test takes the radii in either order, the exact one the lower body's
# first; the two sums differ by a few ulps (1e-15 relative), far inside this margin
PAIR_SUPERSET_MARGIN = 1.0 + 1e-9
# A centre whose squared distance from a cylinder's axis is below (R - reach)^2 (1 - 1e-9), or
# above (R + reach)^2 (1 + 1e-9), is farther than its reach from the surface; the margins cover
# the rounding of |x|^2 - (x.a)^2 against the closest-point computation
INSIDE_SAFE = 1.0 - 1e-9


@njit(cache=True)
def grid_setup(pos, cell_min, max_cells):
    """Grid covering the sphere positions: ``(lo (3,), cell, nx, ny, nz)``."""
    n = pos.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    for k in range(3):
        lo[k] = 1e300
        hi[k] = -1e300
    for i in range(n):
        for k in range(3):
            v = pos[i, k]
            if v < lo[k]:
                lo[k] = v
            if v > hi[k]:
                hi[k] = v
    if n == 0:
        for k in range(3):
            lo[k] = 0.0
            hi[k] = 0.0
    cell = cell_min
    while True:
        nx = int((hi[0] - lo[0]) / cell) + 1
        ny = int((hi[1] - lo[1]) / cell) + 1
        nz = int((hi[2] - lo[2]) / cell) + 1
        if nx * ny * nz <= max_cells:
            break
        cell *= 1.26
    return lo, cell, nx, ny, nz


@njit(cache=True)
def _cell_of(x, y, z, lo, cell, nx, ny, nz):
    ix = int((x - lo[0]) / cell)
    iy = int((y - lo[1]) / cell)
    iz = int((z - lo[2]) / cell)
    ix = min(max(ix, 0), nx - 1)
    iy = min(max(iy, 0), ny - 1)
    iz = min(max(iz, 0), nz - 1)
    return ix, iy, iz


@njit(cache=True)
def bin_spheres(pos, lo, cell, nx, ny, nz):
    """Counting sort of spheres into cells: ``(cell_start (ncell+1,), items (n,))``."""
    n = pos.shape[0]
    ncell = nx * ny * nz
    cid = np.empty(n, np.int64)
    counts = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        ix, iy, iz = _cell_of(pos[i, 0], pos[i, 1], pos[i, 2], lo, cell, nx, ny, nz)
        c = (ix * ny + iy) * nz + iz
        cid[i] = c
        counts[c + 1] += 1
    for c in range(ncell):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    items = np.empty(n, np.int64)
    for i in range(n):
        c = cid[i]
        items[fill[c]] = i
        fill[c] += 1
    return counts, items


@njit(cache=True)
def _body_pairs(bb, w, cap_end, out_i, out_j, b_first, pos, rad, sbody, skin, lo, cell, nx, ny, nz,
                cell_start, items, cpos):
    """Pairs (i of body bb, j of a later body) with gap < skin, written from ``w`` on and sorted
    by (body of j, i, j).  Returns the new end, or ``-needed`` when ``cap_end`` is too small
    (``out_i`` empty: count only).  ``cpos`` holds x, y, z, r, body of the spheres in cell
    order (contiguous reads in the inner loop)."""
    k = w
    i0 = b_first[bb]
    m_loc = b_first[bb + 1] - i0
    n_s = pos.shape[0]
    for i in range(i0, b_first[bb + 1]):
        xi = pos[i, 0]; yi = pos[i, 1]; zi = pos[i, 2]
        ri = rad[i] + skin
        ix, iy, iz = _cell_of(xi, yi, zi, lo, cell, nx, ny, nz)
        fb = float(bb)
        for ax in range(max(ix - 1, 0), min(ix + 2, nx)):
            for ay in range(max(iy - 1, 0), min(iy + 2, ny)):
                c0 = (ax * ny + ay) * nz
                for q in range(cell_start[c0 + max(iz - 1, 0)], cell_start[c0 + min(iz + 2, nz)]):
                    if cpos[q, 4] <= fb:
                        continue
                    dx = cpos[q, 0] - xi; dy = cpos[q, 1] - yi; dz = cpos[q, 2] - zi
                    lim = ri + cpos[q, 3]
                    if dx * dx + dy * dy + dz * dz < lim * lim:
                        if k < cap_end:
                            out_i[k] = i
                            out_j[k] = items[q]
                        k += 1
    if k > cap_end:
        return -(k - w)
    # sorted by (body of j, i, j), so that body pairs become contiguous segments: one integer
    # key per pair (body of j, then i's place in its body, then j; below n_b * m_loc * n_s),
    # insertion-sorted, then decoded
    n_new = k - w
    keys = np.empty(n_new, np.int64)
    for u in range(n_new):
        j = out_j[w + u]
        keys[u] = (np.int64(sbody[j]) * m_loc + (out_i[w + u] - i0)) * n_s + j
    for u in range(1, n_new):
        ku = keys[u]
        v = u - 1
        while v >= 0 and keys[v] > ku:
            keys[v + 1] = keys[v]
            v -= 1
        keys[v + 1] = ku
    for u in range(n_new):
        ku = keys[u]
        out_j[w + u] = ku % n_s
        out_i[w + u] = i0 + (ku // n_s) % m_loc
    return k


@njit(cache=True)
def _cell_sorted(pos, rad, sbody, items):
    n = items.shape[0]
    out = np.empty((n, 5))
    for q in range(n):
        i = items[q]
        out[q, 0] = pos[i, 0]; out[q, 1] = pos[i, 1]; out[q, 2] = pos[i, 2]
        out[q, 3] = rad[i]; out[q, 4] = sbody[i]
    return out


@njit(cache=True)
def _segments(pi, pj, sbody, n_bodies):
    m = pi.shape[0]
    key = np.empty(m, np.int64)
    nseg = 0
    for k in range(m):
        key[k] = sbody[pi[k]] * n_bodies + sbody[pj[k]]
        if k == 0 or key[k] != key[k - 1]:
            nseg += 1
    seg = np.empty(nseg + 1, np.int64)
    s = 0
    for k in range(m):
        if k == 0 or key[k] != key[k - 1]:
            seg[s] = k
            s += 1
    seg[nseg] = m
    return key, seg


_U1 = np.uint64(1)


@njit(cache=True, error_model="numpy", inline="always")
def _range_pairs(q, q1, xp, yp, zp, rp, bp, ip, skin, cpos, items, ai, aj, k):
    """Pairs of sphere ``ip`` (cell-order row p) with the rows q..q1-1 whose gap is below the skin,
    appended to ``ai`` (the sphere of the lower body) and ``aj`` from ``k`` on; returns the new end.

    The test is the body-by-body scan's, ``d^2 < ((r_lower + skin) + r_upper)^2``, operands in
    that order (the sum of three radii is not associative in the last bit).  The order-free sum
    ``(r_p + skin) + r_q`` differs from it by a few ulps at most, so ``d^2`` below it times
    (1 + 1e-9) is a superset test that saves the exact one for the few candidates that pass."""
    while q < q1:
        dx = cpos[q, 0] - xp; dy = cpos[q, 1] - yp; dz = cpos[q, 2] - zp
        rq = cpos[q, 3]
        d2 = dx * dx + dy * dy + dz * dz
        lf = (rp + skin) + rq
        if d2 < lf * lf * PAIR_SUPERSET_MARGIN:
            bq = cpos[q, 4]
            low = bp < bq
            ra = rp if low else rq
            rb = rq if low else rp
            lim = (ra + skin) + rb
            if d2 < lim * lim and bp != bq:
                iq = items[q]
                ai[k] = ip if low else iq
                aj[k] = iq if low else ip
                k += _U1
        q += _U1
    return k


@njit(cache=True, error_model="numpy")
def _column_pairs(ax, ay, cell_start, nx, ny, nz, cpos, items, skin, ai, aj, k):
    """Pairs of the spheres in the cells of column (ax, ay) with those of the forward half of
    their 27-cell stencil (the rest of their own cell and the cell above it; the column at
    ay + 1; the three columns at ax + 1), so that each pair of spheres in neighbouring cells is
    tested once.  Columns are contiguous in cell order, so each is one run of rows.  The caller
    makes room for every candidate (:func:`_column_room`)."""
    cbase = np.uint64((ax * ny + ay) * nz)
    for az in range(nz):
        c = cbase + np.uint64(az)
        p0 = np.uint64(cell_start[c]); p1 = np.uint64(cell_start[c + _U1])
        if p0 == p1:
            continue
        za = np.uint64(max(az - 1, 0)); zb = np.uint64(min(az + 2, nz))
        for p in range(p0, p1):
            p = np.uint64(p)
            xp = cpos[p, 0]; yp = cpos[p, 1]; zp = cpos[p, 2]; rp = cpos[p, 3]; bp = cpos[p, 4]
            ip = items[p]
            k = _range_pairs(p + _U1, np.uint64(cell_start[cbase + zb]), xp, yp, zp, rp, bp, ip, skin, cpos, items,
                             ai, aj, k)
            if ay + 1 < ny:
                c0 = cbase + np.uint64(nz)
                k = _range_pairs(np.uint64(cell_start[c0 + za]), np.uint64(cell_start[c0 + zb]), xp, yp, zp, rp, bp,
                                 ip, skin, cpos, items, ai, aj, k)
            if ax + 1 < nx:
                for by in range(max(ay - 1, 0), min(ay + 2, ny)):
                    c0 = np.uint64(((ax + 1) * ny + by) * nz)
                    k = _range_pairs(np.uint64(cell_start[c0 + za]), np.uint64(cell_start[c0 + zb]), xp, yp, zp,
                                     rp, bp, ip, skin, cpos, items, ai, aj, k)
    return k


@njit(cache=True)
def _column_room(ax, ay, cell_start, nx, ny, nz):
    """An upper bound of the pairs :func:`_column_pairs` can add for column (ax, ay)."""
    cbase = (ax * ny + ay) * nz
    n_col = cell_start[cbase + nz] - cell_start[cbase]
    if n_col == 0:
        return 0
    tot = 0
    for bx in range(ax, min(ax + 2, nx)):
        for by in range(max(ay - 1, 0), min(ay + 2, ny)):
            c0 = (bx * ny + by) * nz
            tot += cell_start[c0 + nz] - cell_start[c0]
    return n_col * tot


@njit(cache=True, error_model="numpy")
def _by_body(src_i, src_j, of, sbody, n_b, dst_i, dst_j):
    """Stable counting sort of the pairs by the body of ``src_i`` (``of == 0``) or ``src_j``."""
    m = src_i.shape[0]
    start = np.zeros(n_b + 1, np.int64)
    bod = np.empty(m, np.int32)
    src = src_i if of == 0 else src_j
    for u in range(m):
        b = sbody[np.uint64(src[u])]
        bod[u] = b
        start[b + 1] += 1
    for b in range(n_b):
        start[b + 1] += start[b]
    for u in range(m):
        b = bod[u]
        t = start[b]
        dst_i[t] = src_i[u]
        dst_j[t] = src_j[u]
        start[b] = t + 1


@njit(cache=True)
def build_pairs_ser(pos, rad, sbody, b_first, skin, lo, cell, nx, ny, nz, cell_start, items, cap_hint):
    """Sphere pairs of different bodies with gap < skin, sorted by body pair:
    ``(pi, pj, key, seg)``; ``key = body_i * n_bodies + body_j``, ``seg`` the segment starts.

    The same list as :func:`build_pairs_par`, built in another order: each pair of spheres in
    neighbouring cells is tested once, column by column (a half stencil; the body-by-body
    build tests it from both sides and keeps one), then the pairs are sorted by the body of j
    and, stably, by the body of i (two counting sorts), and each body pair's few pairs by
    (i, j)."""
    cpos = _cell_sorted(pos, rad, sbody, items)
    n_b = b_first.shape[0] - 1
    cap = max(cap_hint, 64)
    ai = np.empty(cap, np.int32)
    aj = np.empty(cap, np.int32)
    k = np.uint64(0)
    for ax in range(nx):
        for ay in range(ny):
            room = _column_room(ax, ay, cell_start, nx, ny, nz)
            if room == 0:
                continue
            if np.int64(k) + room > ai.shape[0]:
                cap = max(2 * ai.shape[0], np.int64(k) + room)
                ai2 = np.empty(cap, np.int32)
                aj2 = np.empty(cap, np.int32)
                ai2[:k] = ai[:k]
                aj2[:k] = aj[:k]
                ai = ai2
                aj = aj2
            k = _column_pairs(ax, ay, cell_start, nx, ny, nz, cpos, items, skin, ai, aj, k)
    m = np.int64(k)
    ti = np.empty(m, np.int32)
    tj = np.empty(m, np.int32)
    _by_body(ai[:m], aj[:m], 1, sbody, n_b, ti, tj)
    pi = np.empty(m, np.int32)
    pj = np.empty(m, np.int32)
    _by_body(ti, tj, 0, sbody, n_b, pi, pj)
    key, seg = _segments(pi, pj, sbody, n_b)
    for g in range(seg.shape[0] - 1):
        a = seg[g]
        for u in range(a + 1, seg[g + 1]):
            xi = pi[u]; xj = pj[u]
            v = u - 1
            while v >= a and (pi[v] > xi or (pi[v] == xi and pj[v] > xj)):
                pi[v + 1] = pi[v]; pj[v + 1] = pj[v]
                v -= 1
            pi[v + 1] = xi; pj[v + 1] = xj
    return pi, pj, key, seg


@njit(cache=True, parallel=True)
def build_pairs_par(pos, rad, sbody, b_first, skin, lo, cell, nx, ny, nz, cell_start, items, cap_hint, n_parts,
                    n_threads):
    """Parallel :func:`build_pairs_ser`: the bodies in ``n_parts`` consecutive ranges of about
    equal sphere count, each range built on its own (one pass, into its own row; thread t of
    ``n_threads`` takes ranges t, t + n_threads, ...) and the rows joined in body order, so the
    list is the serial one."""
    cpos = _cell_sorted(pos, rad, sbody, items)
    n_b = b_first.shape[0] - 1
    bounds = chunk_bounds(b_first, n_parts)
    cap = max(cap_hint // n_parts + cap_hint // 8, 64)
    ends = np.zeros(n_parts, np.int64)   # entries of each range (what it needs, when its row is full)
    full = np.zeros(n_parts, np.bool_)
    while True:
        out_i = np.empty((n_parts, cap), np.int32)
        out_j = np.empty((n_parts, cap), np.int32)
        nt = max(min(n_threads, n_parts), 1)
        for t in prange(nt):  # thread t takes ranges t, t + nt, ... (denser ranges cost more)
            for p in range(t, n_parts, nt):
                w = 0
                full[p] = False
                for bb in range(bounds[p], bounds[p + 1]):
                    if full[p]:  # count only
                        w -= _body_pairs(bb, 0, -1, out_i[p], out_j[p], b_first, pos, rad, sbody, skin, lo, cell,
                                         nx, ny, nz, cell_start, items, cpos)
                        continue
                    r = _body_pairs(bb, w, cap, out_i[p], out_j[p], b_first, pos, rad, sbody, skin, lo, cell, nx, ny,
                                    nz, cell_start, items, cpos)
                    if r >= 0:
                        w = r
                    else:
                        full[p] = True
                        w -= r
                ends[p] = w
        need = 0
        for p in range(n_parts):
            if full[p]:
                need = max(need, ends[p])
        if need == 0:
            break
        cap = need + need // 4 + 64
    total = 0
    for p in range(n_parts):
        total += ends[p]
    pi = np.empty(total, np.int32)
    pj = np.empty(total, np.int32)
    k = 0
    for p in range(n_parts):
        for u in range(ends[p]):
            pi[k] = out_i[p, u]
            pj[k] = out_j[p, u]
            k += 1
    key, seg = _segments(pi, pj, sbody, n_b)
    return pi, pj, key, seg


@njit(cache=True, error_model="numpy")
def transfer_history(old_key, old_i, old_j, old_h, new_key, new_i, new_j):
    """Contact histories of the new pair list (tangential, and epsd2's rolling torque in
    columns 3-5), copied from the old list where the pair existed (both lists sorted by
    (key, i, j): a merge join), and the flags of the force loop's first pass: 1 where a nonzero
    history was carried over."""
    m = new_key.shape[0]
    n_h = old_h.shape[1]
    h = np.zeros((m, n_h))
    flag = np.zeros(m, np.uint8)
    n_old = old_key.shape[0]
    a = 0
    for k in range(m):
        kk = new_key[k]; ki = new_i[k]; kj = new_j[k]
        while a < n_old and (old_key[a] < kk or (old_key[a] == kk and (old_i[a] < ki or
                                                                      (old_i[a] == ki and old_j[a] < kj)))):
            a += 1
        if a == n_old:
            break
        if old_key[a] == kk and old_i[a] == ki and old_j[a] == kj:
            nz = False
            for col in range(n_h):
                v = old_h[a, col]
                h[k, col] = v
                nz = nz or v != 0.0
            if nz:
                flag[k] = 1
    return h, flag


# Between rebuilds the force loop's first pass visits only the listed pairs that can touch.
# A pair whose gap was g at the last build has closed by at most twice the largest sphere
# displacement since, 2 ds, so it cannot touch while 2 ds < g.  The pairs with g below a
# threshold T (a multiple of skin / NEAR_LEVELS), and those with a history to clear, are
# listed in order; when 2 ds (with the margin below) reaches T the list is refreshed for the
# next multiple.  The pairs visited are a superset of the touching ones, in list order, so the
# touching pairs, their order and every force are those of a pass over the whole list.
NEAR_LEVELS = 8
# 1e-6 of the skin (nanometres), far above the rounding of gaps and displacements (1e-17 m)
NEAR_MARGIN = 1e-6


@njit(cache=True, error_model="numpy")
def pair_gaps(pi, pj, pos, rad):
    """Surface gap of each listed pair at the build (m)."""
    m = pi.shape[0]
    g = np.empty(m)
    for k in range(m):
        i = np.uint64(pi[k]); j = np.uint64(pj[k])
        dx = pos[i, 0] - pos[j, 0]; dy = pos[i, 1] - pos[j, 1]; dz = pos[i, 2] - pos[j, 2]
        g[k] = math.sqrt(dx * dx + dy * dy + dz * dz) - (rad[i] + rad[j])
    return g


@njit(cache=True)
def near_threshold(ds, skin):
    """The smallest multiple of skin / NEAR_LEVELS above 2 ds with its margin: the gap below
    which a pair can touch before the next refresh."""
    reach = 2.0 * ds * (1.0 + NEAR_MARGIN) + NEAR_MARGIN * skin
    step = skin / NEAR_LEVELS
    return (math.floor(reach / step) + 1.0) * step


@njit(cache=True, error_model="numpy")
def fill_near(gap, flag, thr, near):
    """``near[:n]`` = the list positions with a gap below ``thr`` or a history (``flag``), in
    order; the rest of ``near`` = the list length (so that a search for a chunk's range stops
    there).  Returns n."""
    m = gap.shape[0]
    n = np.uint64(0)
    for k in range(m):
        near[n] = k
        n += np.uint64((gap[k] < thr) | (flag[k] != 0))
    for u in range(n, m):
        near[u] = m
    return np.int64(n)


@njit(cache=True)
def segment_work(seg, pi, pj, pos, rad):
    """Cumulative work estimate of the pair segments (CSR-like, ``(nseg + 1,)``): a listed
    pair costs 1, a touching one 5 more (the contact law), so that parallel chunks of equal
    work stay balanced where contacts are dense (the bottom of a bed)."""
    nseg = seg.shape[0] - 1
    out = np.zeros(nseg + 1, np.int64)
    for g in range(nseg):
        wsum = 0
        for k in range(seg[g], seg[g + 1]):
            i = pi[k]; j = pj[k]
            dx = pos[i, 0] - pos[j, 0]; dy = pos[i, 1] - pos[j, 1]; dz = pos[i, 2] - pos[j, 2]
            rs = rad[i] + rad[j]
            wsum += 6 if dx * dx + dy * dy + dz * dz < rs * rs else 1
        out[g + 1] = out[g] + wsum
    return out


@njit(cache=True)
def chunk_bounds(weights_start, n_chunks):
    """Split ``len(weights_start) - 1`` consecutive items (CSR starts) into chunks of
    about equal total weight: returns item indices ``(n_chunks + 1,)``."""
    n = weights_start.shape[0] - 1
    total = weights_start[n] - weights_start[0]
    out = np.empty(n_chunks + 1, np.int64)
    out[0] = 0
    k = 0
    for c in range(1, n_chunks):
        target = weights_start[0] + (total * c) // n_chunks
        while k < n and weights_start[k] < target:
            k += 1
        out[c] = k
    out[n_chunks] = n
    return out


@njit(cache=True)
def build_wall_candidates(pos, rad, skin, w_kind, w_p, w_n, w_r, w_len, brute, verts, tris, tri_n,
                          lo, cell, nx, ny, nz, cell_start, items):
    """Sphere -> wall candidates with gap < skin, CSR ``(m_start (n+1,), m_tri)``.

    For each sphere the entries are first the fixed planes and cylinders, encoded ``-(w+1)``,
    in wall order, then the mesh triangles (index >= 0) in triangle order.  Planes and
    cylinders flagged ``brute`` (fast or rotating motions) are not listed: they are checked
    against every sphere at every step.  One pass collects the (sphere, entry) hits, wall by
    wall and then triangle by triangle, and a stable counting sort by sphere gives that order.
    """
    n = pos.shape[0]
    nt = tris.shape[0]
    n_w = w_kind.shape[0]
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, rad[i])
    cap = 4 * n + 64
    hit_s = np.empty(cap, np.int64)
    hit_e = np.empty(cap, np.int64)
    m = 0
    blo = np.empty(3)
    bhi = np.empty(3)
    # planes and cylinders, sphere by sphere
    for i in range(n):
        x = pos[i, 0]; y = pos[i, 1]; z = pos[i, 2]
        lim = rad[i] + skin
        for w in range(n_w):
            if brute[w] or w_kind[w] == 2:
                continue
            if w_kind[w] == 0:
                d = (x - w_p[w, 0]) * w_n[w, 0] + (y - w_p[w, 1]) * w_n[w, 1] + (z - w_p[w, 2]) * w_n[w, 2]
                near = d < lim
            else:
                # the surface is at least |rho - R| from a point at distance rho from the axis: a
                # sphere that far inside or outside needs no closest point
                ex = x - w_p[w, 0]; ey = y - w_p[w, 1]; ez = z - w_p[w, 2]
                sa = ex * w_n[w, 0] + ey * w_n[w, 1] + ez * w_n[w, 2]
                rho2 = ex * ex + ey * ey + ez * ez - sa * sa
                gin = w_r[w] - lim
                gout = w_r[w] + lim
                if (gin > 0.0 and rho2 < gin * gin * INSIDE_SAFE) or rho2 > gout * gout * PLANE_REJECT_MARGIN:
                    continue
                qx, qy, qz, ok = closest_point_cylinder(x, y, z, w_p[w, 0], w_p[w, 1], w_p[w, 2], w_n[w, 0],
                                                        w_n[w, 1], w_n[w, 2], w_r[w], w_len[w])
                near = ok and (x - qx) ** 2 + (y - qy) ** 2 + (z - qz) ** 2 < lim * lim
            if near:
                if m == cap:
                    hit_s, hit_e, cap = _grow_hits(hit_s, hit_e, m)
                hit_s[m] = i
                hit_e[m] = -(w + 1)
                m += 1
    # triangles, each against the spheres of the cells its box (grown by rmax + skin) covers
    ed = np.empty((3, 4))  # the triangle's edges: in-plane outward unit normal, offset
    for t in range(nt):
        a = tris[t, 0]; b = tris[t, 1]; c = tris[t, 2]
        for k in range(3):
            u = tris[t, k]; v = tris[t, (k + 1) % 3]
            ex = verts[v, 0] - verts[u, 0]; ey = verts[v, 1] - verts[u, 1]; ez = verts[v, 2] - verts[u, 2]
            # (edge) x (normal) points out of the triangle for counter-clockwise vertices
            ox = ey * tri_n[t, 2] - ez * tri_n[t, 1]
            oy = ez * tri_n[t, 0] - ex * tri_n[t, 2]
            oz = ex * tri_n[t, 1] - ey * tri_n[t, 0]
            on = math.sqrt(ox * ox + oy * oy + oz * oz)
            if on > 0.0:
                ox /= on; oy /= on; oz /= on
            ed[k, 0] = ox; ed[k, 1] = oy; ed[k, 2] = oz
            ed[k, 3] = ox * verts[u, 0] + oy * verts[u, 1] + oz * verts[u, 2]
        for k in range(3):
            blo[k] = min(verts[a, k], verts[b, k], verts[c, k]) - rmax - skin
            bhi[k] = max(verts[a, k], verts[b, k], verts[c, k]) + rmax + skin
        x0 = max(int(math.floor((blo[0] - lo[0]) / cell)), 0); x1 = min(int(math.floor((bhi[0] - lo[0]) / cell)), nx - 1)
        y0 = max(int(math.floor((blo[1] - lo[1]) / cell)), 0); y1 = min(int(math.floor((bhi[1] - lo[1]) / cell)), ny - 1)
        z0 = max(int(math.floor((blo[2] - lo[2]) / cell)), 0); z1 = min(int(math.floor((bhi[2] - lo[2]) / cell)), nz - 1)
        for ax in range(x0, x1 + 1):
            for ay in range(y0, y1 + 1):
                for az in range(z0, z1 + 1):
                    cc = (ax * ny + ay) * nz + az
                    for q in range(cell_start[cc], cell_start[cc + 1]):
                        i = items[q]
                        lim = rad[i] + skin
                        dpl = ((pos[i, 0] - verts[a, 0]) * tri_n[t, 0] + (pos[i, 1] - verts[a, 1]) * tri_n[t, 1]
                               + (pos[i, 2] - verts[a, 2]) * tri_n[t, 2])
                        reach = lim * PLANE_REJECT_MARGIN
                        if abs(dpl) >= reach:
                            continue
                        x = pos[i, 0]; y = pos[i, 1]; z = pos[i, 2]
                        if (x * ed[0, 0] + y * ed[0, 1] + z * ed[0, 2] - ed[0, 3] >= reach
                                or x * ed[1, 0] + y * ed[1, 1] + z * ed[1, 2] - ed[1, 3] >= reach
                                or x * ed[2, 0] + y * ed[2, 1] + z * ed[2, 2] - ed[2, 3] >= reach):
                            continue
                        qx, qy, qz, reg = closest_point_triangle(
                            pos[i, 0], pos[i, 1], pos[i, 2],
                            verts[a, 0], verts[a, 1], verts[a, 2],
                            verts[b, 0], verts[b, 1], verts[b, 2],
                            verts[c, 0], verts[c, 1], verts[c, 2])
                        dx = pos[i, 0] - qx; dy = pos[i, 1] - qy; dz = pos[i, 2] - qz
                        if dx * dx + dy * dy + dz * dz < lim * lim:
                            if m == cap:
                                hit_s, hit_e, cap = _grow_hits(hit_s, hit_e, m)
                            hit_s[m] = i
                            hit_e[m] = t
                            m += 1
    cnt = np.zeros(n + 1, np.int64)
    for k in range(m):
        cnt[hit_s[k] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    m_tri = np.empty(m, np.int64)
    fill = cnt[:-1].copy()
    for k in range(m):
        i = hit_s[k]
        m_tri[fill[i]] = hit_e[k]
        fill[i] += 1
    return cnt, m_tri


@njit(cache=True)
def _grow_hits(hit_s, hit_e, m):
    cap = 2 * hit_s.shape[0]
    s2 = np.empty(cap, np.int64)
    e2 = np.empty(cap, np.int64)
    s2[:m] = hit_s[:m]
    e2[:m] = hit_e[:m]
    return s2, e2, cap
