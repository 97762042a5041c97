"""Force loops of the Numba engine: sphere-sphere and sphere-wall contacts.

Both loops work on *chunks* (contiguous ranges of body-pair segments or of bodies) and add
into per-chunk buffers ``buf_f[c]``, ``buf_t[c]``, ``buf_m[c]``, ``buf_w[c]``; the chunks run
in parallel (``prange``) without write conflicts and the buffers are summed afterwards, so
the result depends on the number of chunks but not on thread scheduling.

Damping share (issue 3 item 3)
------------------------------
The effective mass in the damping of a contact is ``m* / n`` where ``n`` is the number of
sphere contacts (overlap > 0) that the same two bodies -- or the same body and the same wall
-- have in this step.  A straw landing flat on a plate with its 5 spheres at once thus acts
as 5 oscillators of a fifth of its mass each, and rebounds with the input restitution
instead of being over-damped as with the full mass in every contact.

Mesh contacts (no double counting)
----------------------------------
For one sphere and one mesh wall, all candidate triangles give a closest point (face, edge
or vertex).  Face contacts are taken first; an edge or vertex contact is dropped when its
point lies in the plane of a face contact of the same sphere and wall (it is then part of
that flat patch, e.g. the shared edge of two coplanar triangles); finally contacts whose
normals differ by less than ~10 degrees are merged, keeping the deepest (e.g. the same
edge or vertex reached from several triangles, or two facets of a finely tessellated
concave surface).  Wall-contact histories live in slots per sphere, matched step to step by
wall and normal direction, so a sphere sliding across triangle boundaries keeps its
tangential history.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .kernels import closest_point_cylinder, closest_point_triangle, hertz_mindlin

MAXC = 6  # wall contacts (and history slots) per sphere
MERGE_COS = 0.985  # normals closer than ~10 degrees are one contact
MATCH_COS = 0.5  # a slot follows its contact while the normal turns less than 60 degrees
COPLANAR_TOL = 1e-6  # relative to the sphere radius

# integer parameters ip[...]
IP_ROLL_MODE = 0  # 0 com_distance, 1 perpendicular
IP_CLAMP = 1
# float parameters fp[...]
FP_DT = 0
FP_MAXOV = 1


@njit(cache=True, error_model="numpy", inline="always")
def _rolling_arm(ax, ay, az, wx, wy, wz, mode):
    r2 = ax * ax + ay * ay + az * az
    if mode == 1:
        w2 = wx * wx + wy * wy + wz * wz
        if w2 > 0.0:
            d = (ax * wx + ay * wy + az * wz)
            p2 = r2 - d * d / w2
            return math.sqrt(p2) if p2 > 0.0 else 0.0
    return math.sqrt(r2)


@njit(cache=True, error_model="numpy")
def _pair_chunk(c, seg_lo, seg_hi, seg, p_i, p_j, p_key, p_h, p_touch, p_flag,
                s_pos, s_rad, s_mat, s_body, b_pos, b_vel, b_w, b_mass,
                pair_tab, ip, fp, buf_f, buf_t, buf_m, err):
    dt = fp[FP_DT]
    maxov = fp[FP_MAXOV]
    mode = ip[IP_ROLL_MODE]
    clamp = ip[IP_CLAMP] != 0
    k_lo = seg[seg_lo]
    k_hi = seg[seg_hi]
    # pass 1: the touching pairs of the chunk (in list order) go to p_touch[k_lo:]; the
    # histories of the others are cleared.  Most listed pairs do not touch: this scan is all
    # they cost.  ``p_flag[k]`` is 0 only where the history is zero (set for the pairs touching
    # at the last step, and at a rebuild for the histories carried over), so the scan reads
    # one byte of a pair that does not touch instead of its history.
    n_t = k_lo
    for k in range(k_lo, k_hi):
        i = p_i[k]; j = p_j[k]
        dx = s_pos[i, 0] - s_pos[j, 0]; dy = s_pos[i, 1] - s_pos[j, 1]; dz = s_pos[i, 2] - s_pos[j, 2]
        rs = s_rad[i] + s_rad[j]
        if dx * dx + dy * dy + dz * dz < rs * rs:
            p_touch[n_t] = k
            n_t += 1
            p_flag[k] = 1
        elif p_flag[k] != 0:
            p_h[k, 0] = 0.0; p_h[k, 1] = 0.0; p_h[k, 2] = 0.0
            p_flag[k] = 0
    # pass 2: the touching pairs of one body pair are consecutive (the list is sorted by body
    # pair); their number is the damping share
    u = k_lo
    while u < n_t:
        key = p_key[p_touch[u]]
        v = u + 1
        while v < n_t and p_key[p_touch[v]] == key:
            v += 1
        n_touch = v - u
        k0 = p_touch[u]
        a = s_body[p_i[k0]]
        b = s_body[p_j[k0]]
        ma = b_mass[a]; mb = b_mass[b]
        m_star = ma * mb / (ma + mb) / n_touch
        for t in range(u, v):
            k = p_touch[t]
            i = p_i[k]; j = p_j[k]
            dx = s_pos[i, 0] - s_pos[j, 0]; dy = s_pos[i, 1] - s_pos[j, 1]; dz = s_pos[i, 2] - s_pos[j, 2]
            ri = s_rad[i]; rj = s_rad[j]
            d2 = dx * dx + dy * dy + dz * dz
            rs = ri + rj
            dist = math.sqrt(d2)
            delta = rs - dist
            if delta > maxov * min(ri, rj):
                err[0] = 3
            if dist == 0.0:
                continue
            inv = 1.0 / dist
            nx = dx * inv; ny = dy * inv; nz = dz * inv
            # contact point: middle of the overlap
            f = rj - 0.5 * delta
            cx = s_pos[j, 0] + f * nx; cy = s_pos[j, 1] + f * ny; cz = s_pos[j, 2] + f * nz
            aax = cx - b_pos[a, 0]; aay = cy - b_pos[a, 1]; aaz = cz - b_pos[a, 2]
            bax = cx - b_pos[b, 0]; bay = cy - b_pos[b, 1]; baz = cz - b_pos[b, 2]
            wax = b_w[a, 0]; way = b_w[a, 1]; waz = b_w[a, 2]
            wbx = b_w[b, 0]; wby = b_w[b, 1]; wbz = b_w[b, 2]
            vx = (b_vel[a, 0] + way * aaz - waz * aay) - (b_vel[b, 0] + wby * baz - wbz * bay)
            vy = (b_vel[a, 1] + waz * aax - wax * aaz) - (b_vel[b, 1] + wbz * bax - wbx * baz)
            vz = (b_vel[a, 2] + wax * aay - way * aax) - (b_vel[b, 2] + wbx * bay - wby * bax)
            mi = s_mat[i]; mj = s_mat[j]
            fx, fy, fz, hx, hy, hz, fn = hertz_mindlin(
                delta, nx, ny, nz, vx, vy, vz, p_h[k, 0], p_h[k, 1], p_h[k, 2],
                ri * rj / rs, m_star, pair_tab[mi, mj, 0], pair_tab[mi, mj, 1],
                pair_tab[mi, mj, 2], pair_tab[mi, mj, 3], dt, clamp, pair_tab[mi, mj, 5])
            p_h[k, 0] = hx; p_h[k, 1] = hy; p_h[k, 2] = hz
            buf_f[c, a, 0] += fx; buf_f[c, a, 1] += fy; buf_f[c, a, 2] += fz
            buf_f[c, b, 0] -= fx; buf_f[c, b, 1] -= fy; buf_f[c, b, 2] -= fz
            buf_t[c, a, 0] += aay * fz - aaz * fy
            buf_t[c, a, 1] += aaz * fx - aax * fz
            buf_t[c, a, 2] += aax * fy - aay * fx
            buf_t[c, b, 0] -= bay * fz - baz * fy
            buf_t[c, b, 1] -= baz * fx - bax * fz
            buf_t[c, b, 2] -= bax * fy - bay * fx
            mur = pair_tab[mi, mj, 4]
            if mur > 0.0 and fn > 0.0:
                buf_m[c, a] += mur * fn * _rolling_arm(aax, aay, aaz, wax, way, waz, mode)
                buf_m[c, b] += mur * fn * _rolling_arm(bax, bay, baz, wbx, wby, wbz, mode)
        u = v


# --------------------------------------------------------------------------------------
# sphere-wall contacts
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _add_contact(s, n_c, w, nx, ny, nz, delta, px, py, pz, c_wall, c_n, c_d, c_p):
    """Append a wall contact to sphere s's list, merging with one of the same wall whose normal
    is within MERGE_COS (the deeper one is kept).  Returns the new count."""
    for k in range(n_c):
        if c_wall[s, k] == w and (c_n[s, k, 0] * nx + c_n[s, k, 1] * ny + c_n[s, k, 2] * nz) > MERGE_COS:
            if delta > c_d[s, k]:
                c_n[s, k, 0] = nx; c_n[s, k, 1] = ny; c_n[s, k, 2] = nz
                c_d[s, k] = delta
                c_p[s, k, 0] = px; c_p[s, k, 1] = py; c_p[s, k, 2] = pz
            return n_c
    if n_c >= MAXC:
        return n_c
    c_wall[s, n_c] = w
    c_n[s, n_c, 0] = nx; c_n[s, n_c, 1] = ny; c_n[s, n_c, 2] = nz
    c_d[s, n_c] = delta
    c_p[s, n_c, 0] = px; c_p[s, n_c, 1] = py; c_p[s, n_c, 2] = pz
    return n_c + 1


@njit(cache=True, error_model="numpy")
def detect_wall_contacts(lo, hi, s_pos, s_rad, w_kind, w_p, w_n, w_r, w_len, verts, tris, tri_wall,
                         m_start, m_tri, mv_list, c_wall, c_n, c_d, c_p, c_face, c_cnt):
    """All wall contacts of spheres lo..hi-1 (deduplicated); their number goes to ``c_cnt[s]``.

    Contact points are the middle of the overlap, ``centre - n (r - delta / 2)``.
    """
    n_mv = mv_list.shape[0]
    for s in range(lo, hi):
        q0 = m_start[s]
        q1 = m_start[s + 1]
        if q0 == q1 and n_mv == 0:  # no wall near (most spheres)
            c_cnt[s] = 0
            continue
        x = s_pos[s, 0]; y = s_pos[s, 1]; z = s_pos[s, 2]
        r = s_rad[s]
        n_c = 0
        qt = q0
        while qt < q1 and m_tri[qt] < 0:
            qt += 1
        # planes and cylinders: the moving ones, then the listed fixed ones
        for u in range(n_mv + qt - q0):
            w = mv_list[u] if u < n_mv else -m_tri[q0 + u - n_mv] - 1
            kind = w_kind[w]
            if kind == 0:  # one-sided plane
                nx = w_n[w, 0]; ny = w_n[w, 1]; nz = w_n[w, 2]
                d = (x - w_p[w, 0]) * nx + (y - w_p[w, 1]) * ny + (z - w_p[w, 2]) * nz
                if d < r:
                    delta = r - d
                    f = r - 0.5 * delta
                    n_c = _add_contact(s, n_c, w, nx, ny, nz, delta, x - f * nx, y - f * ny, z - f * nz,
                                       c_wall, c_n, c_d, c_p)
            else:  # cylindrical surface
                qx, qy, qz, ok = closest_point_cylinder(x, y, z, w_p[w, 0], w_p[w, 1], w_p[w, 2],
                                                        w_n[w, 0], w_n[w, 1], w_n[w, 2], w_r[w], w_len[w])
                if ok:
                    dx = x - qx; dy = y - qy; dz = z - qz
                    d2 = dx * dx + dy * dy + dz * dz
                    if 0.0 < d2 < r * r:
                        d = math.sqrt(d2)
                        delta = r - d
                        nx = dx / d; ny = dy / d; nz = dz / d
                        f = r - 0.5 * delta
                        n_c = _add_contact(s, n_c, w, nx, ny, nz, delta, x - f * nx, y - f * ny, z - f * nz,
                                           c_wall, c_n, c_d, c_p)
        # meshes: faces first, then edges and vertices
        n_face = n_c
        for phase in range(2):
            for q in range(qt, q1):
                t = m_tri[q]
                a = tris[t, 0]; b = tris[t, 1]; cc = tris[t, 2]
                qx, qy, qz, reg = closest_point_triangle(
                    x, y, z, verts[a, 0], verts[a, 1], verts[a, 2], verts[b, 0], verts[b, 1], verts[b, 2],
                    verts[cc, 0], verts[cc, 1], verts[cc, 2])
                if (reg == 0) != (phase == 0):
                    continue
                dx = x - qx; dy = y - qy; dz = z - qz
                d2 = dx * dx + dy * dy + dz * dz
                if not (0.0 < d2 < r * r):
                    continue
                d = math.sqrt(d2)
                nx = dx / d; ny = dy / d; nz = dz / d
                w = tri_wall[t]
                if phase == 1:
                    drop = False
                    for k in range(n_face, n_c):
                        if c_wall[s, k] == w and c_face[s, k]:
                            off = (qx - c_p[s, k, 0]) * c_n[s, k, 0] + (qy - c_p[s, k, 1]) * c_n[s, k, 1] \
                                + (qz - c_p[s, k, 2]) * c_n[s, k, 2]
                            # c_p is the mid-overlap point: the face plane lies 0.5*delta above it
                            off -= 0.5 * c_d[s, k]
                            if abs(off) < COPLANAR_TOL * r:
                                drop = True
                                break
                    if drop:
                        continue
                delta = r - d
                f = r - 0.5 * delta
                n_new = _add_contact(s, n_c, w, nx, ny, nz, delta, x - f * nx, y - f * ny, z - f * nz,
                                     c_wall, c_n, c_d, c_p)
                if n_new > n_c:
                    c_face[s, n_c] = phase == 0
                n_c = n_new
        c_cnt[s] = n_c


@njit(cache=True, error_model="numpy")
def _wall_chunk(c, b_lo, b_hi, b_first, s_pos, s_rad, s_mat, b_pos, b_vel, b_w, b_mass,
                w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                mv_vel, mv_omega, mv_apt, w_active,
                sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err):
    dt = fp[FP_DT]
    maxov = fp[FP_MAXOV]
    mode = ip[IP_ROLL_MODE]
    clamp = ip[IP_CLAMP] != 0
    detect_wall_contacts(b_first[b_lo], b_first[b_hi], s_pos, s_rad, w_kind, w_p, w_n, w_r, w_len, verts, tris,
                         tri_wall, m_start, m_tri, mv_list, c_wall, c_n, c_d, c_p, c_face, c_cnt)
    for bb in range(b_lo, b_hi):
        s0 = b_first[bb]
        s1 = b_first[bb + 1]
        any_c = False
        for s in range(s0, s1):
            if c_cnt[s] != 0:
                any_c = True
        if not any_c:
            # a body touching no wall: just forget its wall histories
            for s in range(s0, s1):
                for j in range(MAXC):
                    if sl_wall[s, j] != -1:
                        sl_wall[s, j] = -1
            continue
        for s in range(s0, s1):
            n_c = c_cnt[s]
            for k in range(n_c):
                wcount[c, c_wall[s, k]] += 1
        mb = b_mass[bb]
        wx = b_w[bb, 0]; wy = b_w[bb, 1]; wz = b_w[bb, 2]
        for s in range(s0, s1):
            n_c = c_cnt[s]
            # match contacts to history slots (same wall, normal within 60 degrees)
            used = 0
            for k in range(n_c):
                best = -1
                bestdot = MATCH_COS
                for j in range(MAXC):
                    if (used >> j) & 1 == 0 and sl_wall[s, j] == c_wall[s, k]:
                        dd = sl_n[s, j, 0] * c_n[s, k, 0] + sl_n[s, j, 1] * c_n[s, k, 1] + sl_n[s, j, 2] * c_n[s, k, 2]
                        if dd > bestdot:
                            bestdot = dd
                            best = j
                c_slot[s, k] = best
                if best >= 0:
                    used |= 1 << best
            for k in range(n_c):
                if c_slot[s, k] < 0:
                    for j in range(MAXC):
                        if (used >> j) & 1 == 0:
                            c_slot[s, k] = j
                            used |= 1 << j
                            sl_h[s, j, 0] = 0.0; sl_h[s, j, 1] = 0.0; sl_h[s, j, 2] = 0.0
                            break
            for j in range(MAXC):
                if (used >> j) & 1 == 0:
                    sl_wall[s, j] = -1
            r = s_rad[s]
            ms = s_mat[s]
            for k in range(n_c):
                j = c_slot[s, k]
                w = c_wall[s, k]
                nx = c_n[s, k, 0]; ny = c_n[s, k, 1]; nz = c_n[s, k, 2]
                delta = c_d[s, k]
                if delta > maxov * r:
                    err[0] = 3
                sl_wall[s, j] = w
                sl_n[s, j, 0] = nx; sl_n[s, j, 1] = ny; sl_n[s, j, 2] = nz
                px = c_p[s, k, 0]; py = c_p[s, k, 1]; pz = c_p[s, k, 2]
                ax = px - b_pos[bb, 0]; ay = py - b_pos[bb, 1]; az = pz - b_pos[bb, 2]
                vx = b_vel[bb, 0] + wy * az - wz * ay
                vy = b_vel[bb, 1] + wz * ax - wx * az
                vz = b_vel[bb, 2] + wx * ay - wy * ax
                if w_active[w]:
                    ox = mv_omega[w, 0]; oy = mv_omega[w, 1]; oz = mv_omega[w, 2]
                    rx = px - mv_apt[w, 0]; ry = py - mv_apt[w, 1]; rz = pz - mv_apt[w, 2]
                    vx -= mv_vel[w, 0] + oy * rz - oz * ry
                    vy -= mv_vel[w, 1] + oz * rx - ox * rz
                    vz -= mv_vel[w, 2] + ox * ry - oy * rx
                mw = w_mat[w]
                fx, fy, fz, hx, hy, hz, fn = hertz_mindlin(
                    delta, nx, ny, nz, vx, vy, vz, sl_h[s, j, 0], sl_h[s, j, 1], sl_h[s, j, 2],
                    r, mb / wcount[c, w], pair_tab[ms, mw, 0], pair_tab[ms, mw, 1],
                    pair_tab[ms, mw, 2], pair_tab[ms, mw, 3], dt, clamp, pair_tab[ms, mw, 5])
                sl_h[s, j, 0] = hx; sl_h[s, j, 1] = hy; sl_h[s, j, 2] = hz
                buf_f[c, bb, 0] += fx; buf_f[c, bb, 1] += fy; buf_f[c, bb, 2] += fz
                buf_t[c, bb, 0] += ay * fz - az * fy
                buf_t[c, bb, 1] += az * fx - ax * fz
                buf_t[c, bb, 2] += ax * fy - ay * fx
                buf_w[c, w, 0] -= fx; buf_w[c, w, 1] -= fy; buf_w[c, w, 2] -= fz
                mur = pair_tab[ms, mw, 4]
                if mur > 0.0 and fn > 0.0:
                    buf_m[c, bb] += mur * fn * _rolling_arm(ax, ay, az, wx, wy, wz, mode)
        if any_c:
            for s in range(s0, s1):
                for k in range(c_cnt[s]):
                    wcount[c, c_wall[s, k]] = 0


# --------------------------------------------------------------------------------------
# both loops, chunk by chunk
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _contact_chunk(c, p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, s_pos, s_rad, s_mat, s_body,
                   b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                   w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                   mv_vel, mv_omega, mv_apt, w_active,
                   sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                   pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err):
    _pair_chunk(c, p_chunk[c], p_chunk[c + 1], seg, p_i, p_j, p_key, p_h, p_touch, p_flag, s_pos, s_rad, s_mat, s_body,
                b_pos, b_vel, b_w, b_mass, pair_tab, ip, fp, buf_f, buf_t, buf_m, err)
    if has_walls:
        _wall_chunk(c, b_chunk[c], b_chunk[c + 1], b_first, s_pos, s_rad, s_mat, b_pos, b_vel, b_w, b_mass,
                    w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                    mv_vel, mv_omega, mv_apt, w_active,
                    sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                    pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err)


@njit(cache=True, parallel=True, error_model="numpy")
def contact_forces_par(p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err):
    """Sphere-sphere (pair chunk c) and sphere-wall (body chunk c) forces into buffer c, the
    chunks in parallel: one parallel launch per step for all contacts."""
    nc = p_chunk.shape[0] - 1
    for c in prange(nc):
        _contact_chunk(c, p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err)


@njit(cache=True, error_model="numpy")
def contact_forces_ser(p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err):
    """Serial :func:`contact_forces_par`."""
    nc = p_chunk.shape[0] - 1
    for c in range(nc):
        _contact_chunk(c, p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, wcount,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_w, err)
