"""Cell-grid Verlet neighbour lists of the Numba engine.

Sphere pairs are listed (i < j, different bodies) when their gap is below the skin; sphere
to mesh-triangle candidates likewise.  Lists are rebuilt when a sphere has moved more than
half the skin (or a sphere plus a moving mesh more than the skin) since the last build.

The pair list is built body by body and sorted by body pair (key
``body_i * n_bodies + body_j``, then sphere indices), so all sphere contacts of one body pair
are contiguous ("segments"); the force loop counts the contacts of a segment before computing
its forces (the damping share of :mod:`.forces`).  Tangential histories are carried from the
old list to the new one by a merge join on the sorted keys, so they survive rebuilds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .kernels import closest_point_cylinder, closest_point_triangle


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
    for i in range(b_first[bb], b_first[bb + 1]):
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
    # insertion sort by (body of j, i, j): body pairs become contiguous segments
    for u in range(w + 1, k):
        ci = out_i[u]; cj = out_j[u]; cb = sbody[cj]
        v = u - 1
        while v >= w and (sbody[out_j[v]] > cb or (sbody[out_j[v]] == cb and
                                                    (out_i[v] > ci or (out_i[v] == ci and out_j[v] > cj)))):
            out_i[v + 1] = out_i[v]
            out_j[v + 1] = out_j[v]
            v -= 1
        out_i[v + 1] = ci
        out_j[v + 1] = cj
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


@njit(cache=True)
def build_pairs_ser(pos, rad, sbody, b_first, skin, lo, cell, nx, ny, nz, cell_start, items, cap_hint):
    cpos = _cell_sorted(pos, rad, sbody, items)
    """Sphere pairs of different bodies with gap < skin, sorted by body pair:
    ``(pi, pj, key, seg)``; ``key = body_i * n_bodies + body_j``, ``seg`` the segment starts.
    One pass into arrays of ``cap_hint`` entries, grown when needed."""
    n_b = b_first.shape[0] - 1
    cap = max(cap_hint, 16)
    pi = np.empty(cap, np.int32)
    pj = np.empty(cap, np.int32)
    w = 0
    for bb in range(n_b):
        while True:
            r = _body_pairs(bb, w, cap, pi, pj, b_first, pos, rad, sbody, skin, lo, cell, nx, ny, nz,
                            cell_start, items, cpos)
            if r >= 0:
                w = r
                break
            cap = max(2 * cap, w - r + 16)
            pi2 = np.empty(cap, np.int32)
            pj2 = np.empty(cap, np.int32)
            pi2[:w] = pi[:w]
            pj2[:w] = pj[:w]
            pi = pi2
            pj = pj2
    pi = pi[:w].copy()
    pj = pj[:w].copy()
    key, seg = _segments(pi, pj, sbody, n_b)
    return pi, pj, key, seg


@njit(cache=True, parallel=True)
def build_pairs_par(pos, rad, sbody, b_first, skin, lo, cell, nx, ny, nz, cell_start, items, cap_hint):
    cpos = _cell_sorted(pos, rad, sbody, items)
    """Parallel :func:`build_pairs_ser` (a count pass, then a fill pass, over the bodies)."""
    n_b = b_first.shape[0] - 1
    cnt = np.zeros(n_b + 1, np.int64)
    dummy = np.empty(0, np.int32)
    for bb in prange(n_b):
        cnt[bb + 1] = -_body_pairs(bb, 0, -1, dummy, dummy, b_first, pos, rad, sbody, skin, lo, cell, nx, ny, nz,
                                   cell_start, items, cpos)
    for bb in range(n_b):
        cnt[bb + 1] += cnt[bb]
    pi = np.empty(cnt[n_b], np.int32)
    pj = np.empty(cnt[n_b], np.int32)
    for bb in prange(n_b):
        _body_pairs(bb, cnt[bb], cnt[bb + 1], pi, pj, b_first, pos, rad, sbody, skin, lo, cell, nx, ny, nz,
                    cell_start, items, cpos)
    key, seg = _segments(pi, pj, sbody, n_b)
    return pi, pj, key, seg


@njit(cache=True)
def transfer_history(old_key, old_i, old_j, old_h, new_key, new_i, new_j):
    """Contact histories of the new pair list (tangential, and epsd2's rolling torque in
    columns 3-5), copied from the old list where the pair existed (both lists sorted by
    (key, i, j): a merge join)."""
    m = new_key.shape[0]
    h = np.zeros((m, old_h.shape[1]))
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
            for col in range(old_h.shape[1]):
                h[k, col] = old_h[a, col]
    return h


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
def build_wall_candidates(pos, rad, skin, w_kind, w_p, w_n, w_r, w_len, brute, verts, tris,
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
    for t in range(nt):
        a = tris[t, 0]; b = tris[t, 1]; c = tris[t, 2]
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
                        qx, qy, qz, reg = closest_point_triangle(
                            pos[i, 0], pos[i, 1], pos[i, 2],
                            verts[a, 0], verts[a, 1], verts[a, 2],
                            verts[b, 0], verts[b, 1], verts[b, 2],
                            verts[c, 0], verts[c, 1], verts[c, 2])
                        dx = pos[i, 0] - qx; dy = pos[i, 1] - qy; dz = pos[i, 2] - qz
                        lim = rad[i] + skin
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
