"""Force loops of the Numba engine: sphere-sphere and sphere-wall contacts.

Both loops work on *chunks* (contiguous ranges of body-pair segments or of bodies) and add
into per-chunk buffers ``buf_f[c]``, ``buf_t[c]``, ``buf_m[c]``, ``buf_w[c]``; the chunks run
in parallel (``prange``) without write conflicts and the buffers are summed afterwards, so
the result depends on the number of chunks but not on thread scheduling.

Damping share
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

from .clock import TM_PAIRS, TM_WALLS, cycles
from .kernels import closest_point_cylinder, closest_point_triangle, hertz_mindlin, hertz_mindlin_liggghts
from .neighbours import INSIDE_SAFE  # a sphere that far inside a cylinder cannot touch it
from .presets import ROLL_CDT, ROLL_EDEM, ROLL_EPSD2, ROLL_RVD

MAXC = 6  # wall contacts (and history slots) per sphere
MERGE_COS = 0.985  # normals closer than ~10 degrees are one contact
MATCH_COS = 0.5  # a slot follows its contact while the normal turns less than 60 degrees
COPLANAR_TOL = 1e-6  # relative to the sphere radius

# integer parameters ip[...] (the contact-model preset, :mod:`.presets`)
IP_ROLL_MODE = 0  # lever arm of the edem law: 0 com_distance, 1 perpendicular (2 reduced_radius: other laws)
IP_CLAMP = 1
IP_ROLL_LAW = 2   # presets.ROLL_EDEM, ROLL_RVD, ROLL_CDT, ROLL_EPSD2
IP_SHARE = 3      # 1: damping share m*/n of a body pair's n simultaneous contacts; 0: m* in each
IP_TANG = 4       # tangential law: 0 edem (kernels.hertz_mindlin), 1 liggghts (hertz_mindlin_liggghts)
N_IP = 5
# float parameters fp[...]
FP_DT = 0
FP_MAXOV = 1
FP_THREADS = 14  # the run's thread count: how the chunks are shared out, never what they compute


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


# --------------------------------------------------------------------------------------
# rolling torques of the other presets (presets.py: edem-rvd, liggghts-cdt, liggghts-epsd2)
# --------------------------------------------------------------------------------------
# They act per contact as a couple: ``-tau`` on body i (the sphere whose side the normal points
# to), ``+tau`` on its partner; tau is returned.  The edem law instead adds a magnitude per body
# (buf_m) that the kick turns into a limited torque against the body's own rotation; edem-rvd's
# couples go to their own buffer (buf_r), which the kick limits likewise (integrate.py).


@njit(cache=True, error_model="numpy", inline="always")
def _rolling_couple(law, wx, wy, wz, nx, ny, nz, r_arm, delta, e_star, g_star, fn, mur, dt, h0, h1, h2):
    """Rolling-friction couple of one contact for the non-edem laws.

    ``w`` is the relative angular velocity (w_i - w_j, or w_i against a wall, as the law wants
    it), ``n`` the unit normal, ``r_arm`` the law's arm (R*), ``fn`` the normal force of the
    tangential law's output (max(F_n, 0) for edem-rvd, the signed F_n for the LIGGGHTS laws),
    ``h0, h1, h2`` epsd2's stored torque (the caller stores the returned torque as
    the new one).
    """
    if law == ROLL_RVD:
        # EDEM RVD: mu_r F_n R* on the direction of the relative rotation in the contact plane
        # (limited in the kick, integrate.couple_impulse)
        d = wx * nx + wy * ny + wz * nz
        tx = wx - d * nx; ty = wy - d * ny; tz = wz - d * nz
        wt = math.sqrt(tx * tx + ty * ty + tz * tz)
        if wt > 0.0 and fn > 0.0:
            m = mur * fn * r_arm / wt
            return m * tx, m * ty, m * tz
        return 0.0, 0.0, 0.0
    if law == ROLL_CDT:
        # LIGGGHTS cdt: mu_r k_n delta R* w/|w| (elastic Hertz force only), then its normal part removed
        w2 = wx * wx + wy * wy + wz * wz
        if w2 > 0.0:
            m = mur * (4.0 / 3.0 * e_star * math.sqrt(r_arm * delta) * delta) * r_arm / math.sqrt(w2)
            tx = m * wx; ty = m * wy; tz = m * wz
            d = tx * nx + ty * ny + tz * nz
            return tx - d * nx, ty - d * ny, tz - d * nz
        return 0.0, 0.0, 0.0
    # LIGGGHTS epsd2: spring torque k_r dt w_t added to the stored one, k_r = k_t R*^2, capped at
    # mu_r |F_n| R*; the stored torque is not rotated with the contact
    d = wx * nx + wy * ny + wz * nz
    kr_dt = dt * 8.0 * g_star * math.sqrt(r_arm * delta) * r_arm * r_arm
    tx = h0 + kr_dt * (wx - d * nx)
    ty = h1 + kr_dt * (wy - d * ny)
    tz = h2 + kr_dt * (wz - d * nz)
    mag = math.sqrt(tx * tx + ty * ty + tz * tz)
    cap = abs(fn) * r_arm * mur
    if mag > cap:
        sc = cap / mag
        tx *= sc; ty *= sc; tz *= sc
    return tx, ty, tz


PAIR_BLOCK = 64  # touching contacts per work block of the pair loop


def _row(k):
    return np.uint64(k * PAIR_BLOCK)


# The work block is one flat array of rows of PAIR_BLOCK columns (one column per touching
# contact).  Rows at a constant distance let the compiler vectorise the loops over a block
# without run-time alias checks.  Gathered state of the two spheres and bodies:
_PIX, _PIY, _PIZ, _PJX, _PJY, _PJZ, _RI, _RJ = (_row(k) for k in range(0, 8))
_PAX, _PAY, _PAZ, _PBX, _PBY, _PBZ = (_row(k) for k in range(8, 14))
_VAX, _VAY, _VAZ, _VBX, _VBY, _VBZ = (_row(k) for k in range(14, 20))
_WAX, _WAY, _WAZ, _WBX, _WBY, _WBZ = (_row(k) for k in range(20, 26))
# contact geometry, history and parameters (the input of the contact law):
_DEL, _NX, _NY, _NZ, _VX, _VY, _VZ, _HX, _HY, _HZ, _RS, _MS = (_row(k) for k in range(26, 38))
_PE, _PG, _PBETA, _PMU, _PMUR, _PGT = (_row(k) for k in range(38, 44))  # pair_tab[mi, mj, 0..5]
# lever arms of the contact point, overlap check, zero-distance flag:
_AAX, _AAY, _AAZ, _BAX, _BAY, _BAZ, _OV, _SKIP = (_row(k) for k in range(44, 52))
# the law's force and max(F_n, 0) overwrite rows no longer needed (sphere i's position, j's x)
_FX, _FY, _FZ, _FN = _PIX, _PIY, _PIZ, _PJX
_W_SIZE = 52 * PAIR_BLOCK
_U1 = np.uint64(1)
_UBLOCK = np.uint64(PAIR_BLOCK)


@njit(cache=True, error_model="numpy")
def _touching_pairs(k_lo, k_hi, p_i, p_j, p_h, p_touch, p_flag, p_near, s_pos, s_rad):
    """Pass 1: the touching pairs of list positions k_lo..k_hi-1 (in list order) go to
    ``p_touch[k_lo:]``; the histories of the others are cleared.  Returns the end of the
    touching entries.  Only the positions in ``p_near`` are visited: the pairs near enough to
    touch since the last build and those with a history (:func:`.neighbours.fill_near`; its
    tail holds the list length, past any k_hi).  ``p_flag[k]`` is 0 only where the history is
    zero (set for the pairs touching at the last step, and at a rebuild for the histories
    carried over), so a pair that does not touch costs the read of one byte, not of its
    history."""
    n_t = k_lo
    a = np.uint64(np.searchsorted(p_near, np.int64(k_lo)))
    a_hi = np.uint64(np.searchsorted(p_near, np.int64(k_hi)))
    while a < a_hi:
        k = np.uint64(p_near[a])
        a += _U1
        i = np.uint64(p_i[k]); j = np.uint64(p_j[k])
        dx = s_pos[i, 0] - s_pos[j, 0]; dy = s_pos[i, 1] - s_pos[j, 1]; dz = s_pos[i, 2] - s_pos[j, 2]
        rs = s_rad[i] + s_rad[j]
        if dx * dx + dy * dy + dz * dz < rs * rs:
            p_touch[n_t] = k
            n_t += _U1
            p_flag[k] = 1
        elif p_flag[k] != 0:
            for col in range(p_h.shape[1]):
                p_h[k, col] = 0.0
            p_flag[k] = 0
    return n_t


@njit(cache=True, error_model="numpy")
def _geometry_block(n, wk, maxov):
    """Normal, overlap, contact point (middle of the overlap), lever arms and relative velocity
    at the contact point of the n gathered contacts of a work block (vectorised)."""
    for q in range(n):
        pjx = wk[_PJX + q]; pjy = wk[_PJY + q]; pjz = wk[_PJZ + q]
        dx = wk[_PIX + q] - pjx; dy = wk[_PIY + q] - pjy; dz = wk[_PIZ + q] - pjz
        ri = wk[_RI + q]; rj = wk[_RJ + q]
        d2 = dx * dx + dy * dy + dz * dz
        rs = ri + rj
        dist = math.sqrt(d2)
        delta = rs - dist
        wk[_OV + q] = delta - maxov * min(ri, rj)
        wk[_SKIP + q] = 1.0 if dist == 0.0 else 0.0
        inv = 1.0 / dist
        nx = dx * inv; ny = dy * inv; nz = dz * inv
        f = rj - 0.5 * delta
        cx = pjx + f * nx; cy = pjy + f * ny; cz = pjz + f * nz
        aax = cx - wk[_PAX + q]; aay = cy - wk[_PAY + q]; aaz = cz - wk[_PAZ + q]
        bax = cx - wk[_PBX + q]; bay = cy - wk[_PBY + q]; baz = cz - wk[_PBZ + q]
        wax = wk[_WAX + q]; way = wk[_WAY + q]; waz = wk[_WAZ + q]
        wbx = wk[_WBX + q]; wby = wk[_WBY + q]; wbz = wk[_WBZ + q]
        wk[_VX + q] = (wk[_VAX + q] + way * aaz - waz * aay) - (wk[_VBX + q] + wby * baz - wbz * bay)
        wk[_VY + q] = (wk[_VAY + q] + waz * aax - wax * aaz) - (wk[_VBY + q] + wbz * bax - wbx * baz)
        wk[_VZ + q] = (wk[_VAZ + q] + wax * aay - way * aax) - (wk[_VBZ + q] + wbx * bay - wby * bax)
        wk[_DEL + q] = delta
        wk[_NX + q] = nx; wk[_NY + q] = ny; wk[_NZ + q] = nz
        wk[_RS + q] = ri * rj / rs
        wk[_AAX + q] = aax; wk[_AAY + q] = aay; wk[_AAZ + q] = aaz
        wk[_BAX + q] = bax; wk[_BAY + q] = bay; wk[_BAZ + q] = baz


@njit(cache=True, error_model="numpy")
def _law_block(n, wk, dt, clamp, tang):
    """The contact law over the n contacts of a work block (vectorised); ``tang`` selects the
    tangential form (0 EDEM: ``_FN`` gets max(F_n, 0); 1 LIGGGHTS: ``_FN`` gets the signed F_n)."""
    if tang == 0:
        for q in range(n):
            fx, fy, fz, hx, hy, hz, fn = hertz_mindlin(
                wk[_DEL + q], wk[_NX + q], wk[_NY + q], wk[_NZ + q], wk[_VX + q], wk[_VY + q], wk[_VZ + q],
                wk[_HX + q], wk[_HY + q], wk[_HZ + q], wk[_RS + q], wk[_MS + q],
                wk[_PE + q], wk[_PG + q], wk[_PBETA + q], wk[_PMU + q], dt, clamp, wk[_PGT + q])
            wk[_FX + q] = fx; wk[_FY + q] = fy; wk[_FZ + q] = fz
            wk[_HX + q] = hx; wk[_HY + q] = hy; wk[_HZ + q] = hz
            wk[_FN + q] = fn
    else:
        for q in range(n):
            fx, fy, fz, hx, hy, hz, fn = hertz_mindlin_liggghts(
                wk[_DEL + q], wk[_NX + q], wk[_NY + q], wk[_NZ + q], wk[_VX + q], wk[_VY + q], wk[_VZ + q],
                wk[_HX + q], wk[_HY + q], wk[_HZ + q], wk[_RS + q], wk[_MS + q],
                wk[_PE + q], wk[_PG + q], wk[_PBETA + q], wk[_PMU + q], dt, clamp, wk[_PGT + q])
            wk[_FX + q] = fx; wk[_FY + q] = fy; wk[_FZ + q] = fz
            wk[_HX + q] = hx; wk[_HY + q] = hy; wk[_HZ + q] = hz
            wk[_FN + q] = fn


@njit(cache=True, error_model="numpy")
def _scatter_block(c, n, wk, wi, mode, law, dt, p_h, buf_f, buf_t, buf_m, buf_r, b_wq, err):
    """New histories, forces, torques and rolling-friction moments of a work block, added in
    contact order (the same sums as one contact at a time).  The edem law adds a moment per body
    (``buf_m``), edem-rvd its couple to ``buf_r`` (both limited in the kick; edem-rvd takes its
    direction from ``b_wq``, the angular velocities predicted without the rolling couples), the
    LIGGGHTS laws their couple to the torques (``buf_t``)."""
    for q in range(n):
        if wk[_OV + q] > 0.0:
            err[0] = 3
        if wk[_SKIP + q] != 0.0:
            continue
        k = wi[0, q]; a = wi[1, q]; b = wi[2, q]
        fx = wk[_FX + q]; fy = wk[_FY + q]; fz = wk[_FZ + q]
        p_h[k, 0] = wk[_HX + q]; p_h[k, 1] = wk[_HY + q]; p_h[k, 2] = wk[_HZ + q]
        aax = wk[_AAX + q]; aay = wk[_AAY + q]; aaz = wk[_AAZ + q]
        bax = wk[_BAX + q]; bay = wk[_BAY + q]; baz = wk[_BAZ + q]
        buf_f[c, a, 0] += fx; buf_f[c, a, 1] += fy; buf_f[c, a, 2] += fz
        buf_f[c, b, 0] -= fx; buf_f[c, b, 1] -= fy; buf_f[c, b, 2] -= fz
        buf_t[c, a, 0] += aay * fz - aaz * fy
        buf_t[c, a, 1] += aaz * fx - aax * fz
        buf_t[c, a, 2] += aax * fy - aay * fx
        buf_t[c, b, 0] -= bay * fz - baz * fy
        buf_t[c, b, 1] -= baz * fx - bax * fz
        buf_t[c, b, 2] -= bax * fy - bay * fx
        mur = wk[_PMUR + q]
        fn = wk[_FN + q]
        if law == ROLL_EDEM:
            if mur > 0.0 and fn > 0.0:
                buf_m[c, a] += mur * fn * _rolling_arm(aax, aay, aaz, wk[_WAX + q], wk[_WAY + q], wk[_WAZ + q], mode)
                buf_m[c, b] += mur * fn * _rolling_arm(bax, bay, baz, wk[_WBX + q], wk[_WBY + q], wk[_WBZ + q], mode)
        elif mur > 0.0:
            h0 = 0.0; h1 = 0.0; h2 = 0.0
            rwx = wk[_WAX + q] - wk[_WBX + q]; rwy = wk[_WAY + q] - wk[_WBY + q]; rwz = wk[_WAZ + q] - wk[_WBZ + q]
            if law == ROLL_EPSD2:
                h0 = p_h[k, 3]; h1 = p_h[k, 4]; h2 = p_h[k, 5]
            elif law == ROLL_RVD:
                rwx = b_wq[a, 0] - b_wq[b, 0]; rwy = b_wq[a, 1] - b_wq[b, 1]; rwz = b_wq[a, 2] - b_wq[b, 2]
            tx, ty, tz = _rolling_couple(law, rwx, rwy, rwz, wk[_NX + q], wk[_NY + q], wk[_NZ + q],
                                         wk[_RS + q], wk[_DEL + q], wk[_PE + q], wk[_PG + q], fn, mur, dt,
                                         h0, h1, h2)
            if law == ROLL_RVD:
                buf_r[c, a, 0] -= tx; buf_r[c, a, 1] -= ty; buf_r[c, a, 2] -= tz
                buf_r[c, b, 0] += tx; buf_r[c, b, 1] += ty; buf_r[c, b, 2] += tz
            else:
                if law == ROLL_EPSD2:
                    p_h[k, 3] = tx; p_h[k, 4] = ty; p_h[k, 5] = tz
                buf_t[c, a, 0] -= tx; buf_t[c, a, 1] -= ty; buf_t[c, a, 2] -= tz
                buf_t[c, b, 0] += tx; buf_t[c, b, 1] += ty; buf_t[c, b, 2] += tz


@njit(cache=True, error_model="numpy")
def _block(c, n, wk, wi, maxov, dt, clamp, mode, law, tang, p_h, buf_f, buf_t, buf_m, buf_r, b_wq, err):
    _geometry_block(n, wk, maxov)
    _law_block(n, wk, dt, clamp, tang)
    _scatter_block(c, n, wk, wi, mode, law, dt, p_h, buf_f, buf_t, buf_m, buf_r, b_wq, err)


@njit(cache=True, error_model="numpy")
def _pair_chunk(c, seg_lo, seg_hi, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near,
                s_pos, s_rad, s_mat, s_body, b_pos, b_vel, b_w, b_mass,
                pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, err):
    """Sphere-sphere contacts of the body-pair segments seg_lo..seg_hi-1 into buffer c.

    Pass 1 finds the touching pairs.  Pass 2 gathers them, ``PAIR_BLOCK`` at a time, into a
    work block (the state of both spheres and bodies, the history, the damping share and the
    pair's parameters), then runs the geometry and the contact law over the whole block
    (vectorised; every contact gets exactly the operations of a one-at-a-time loop) and adds
    the results in contact order.  Indices are unsigned so that the compiled array accesses
    carry no negative-index wraparound.
    """
    dt = fp[FP_DT]
    maxov = fp[FP_MAXOV]
    mode = ip[IP_ROLL_MODE]
    clamp = ip[IP_CLAMP] != 0
    law = ip[IP_ROLL_LAW]
    share = ip[IP_SHARE] != 0
    tang = ip[IP_TANG]
    k_lo = np.uint64(seg[seg_lo])
    n_t = _touching_pairs(k_lo, np.uint64(seg[seg_hi]), p_i, p_j, p_h, p_touch, p_flag, p_near, s_pos, s_rad)
    wk = np.empty(_W_SIZE)
    wi = np.empty((3, PAIR_BLOCK), np.uint64)
    q = np.uint64(0)
    # the touching pairs of one body pair are consecutive (the list is sorted by body pair);
    # their number is the damping share (presets with per-sphere-pair damping use m* in each)
    u = k_lo
    while u < n_t:
        key = p_key[np.uint64(p_touch[u])]
        v = u + _U1
        while v < n_t and p_key[np.uint64(p_touch[v])] == key:
            v += _U1
        k0 = np.uint64(p_touch[u])
        a = np.uint64(s_body[np.uint64(p_i[k0])])
        b = np.uint64(s_body[np.uint64(p_j[k0])])
        ma = b_mass[a]; mb = b_mass[b]
        m_star = ma * mb / (ma + mb)
        if share:
            m_star = m_star / (v - u)
        for t in range(u, v):
            k = np.uint64(p_touch[t])
            i = np.uint64(p_i[k]); j = np.uint64(p_j[k])
            wk[_PIX + q] = s_pos[i, 0]; wk[_PIY + q] = s_pos[i, 1]; wk[_PIZ + q] = s_pos[i, 2]
            wk[_PJX + q] = s_pos[j, 0]; wk[_PJY + q] = s_pos[j, 1]; wk[_PJZ + q] = s_pos[j, 2]
            wk[_RI + q] = s_rad[i]; wk[_RJ + q] = s_rad[j]
            wk[_PAX + q] = b_pos[a, 0]; wk[_PAY + q] = b_pos[a, 1]; wk[_PAZ + q] = b_pos[a, 2]
            wk[_PBX + q] = b_pos[b, 0]; wk[_PBY + q] = b_pos[b, 1]; wk[_PBZ + q] = b_pos[b, 2]
            wk[_VAX + q] = b_vel[a, 0]; wk[_VAY + q] = b_vel[a, 1]; wk[_VAZ + q] = b_vel[a, 2]
            wk[_VBX + q] = b_vel[b, 0]; wk[_VBY + q] = b_vel[b, 1]; wk[_VBZ + q] = b_vel[b, 2]
            wk[_WAX + q] = b_w[a, 0]; wk[_WAY + q] = b_w[a, 1]; wk[_WAZ + q] = b_w[a, 2]
            wk[_WBX + q] = b_w[b, 0]; wk[_WBY + q] = b_w[b, 1]; wk[_WBZ + q] = b_w[b, 2]
            wk[_HX + q] = p_h[k, 0]; wk[_HY + q] = p_h[k, 1]; wk[_HZ + q] = p_h[k, 2]
            wk[_MS + q] = m_star
            mi = np.uint64(s_mat[i]); mj = np.uint64(s_mat[j])
            wk[_PE + q] = pair_tab[mi, mj, 0]; wk[_PG + q] = pair_tab[mi, mj, 1]
            wk[_PBETA + q] = pair_tab[mi, mj, 2]; wk[_PMU + q] = pair_tab[mi, mj, 3]
            wk[_PMUR + q] = pair_tab[mi, mj, 4]; wk[_PGT + q] = pair_tab[mi, mj, 5]
            wi[0, q] = k; wi[1, q] = a; wi[2, q] = b
            q += _U1
            if q == _UBLOCK:
                _block(c, q, wk, wi, maxov, dt, clamp, mode, law, tang, p_h, buf_f, buf_t, buf_m, buf_r, b_wq, err)
                q = np.uint64(0)
        u = v
    if q > 0:
        _block(c, q, wk, wi, maxov, dt, clamp, mode, law, tang, p_h, buf_f, buf_t, buf_m, buf_r, b_wq, err)


# --------------------------------------------------------------------------------------
# sphere-wall contacts
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def triangle_normals(verts, tris, tri_n, only_wall, tri_wall):
    """Unit normals ``(b - a) x (c - a) / |...|`` of the triangles (of wall ``only_wall``, or all
    with -1) into ``tri_n``; a degenerate triangle gets a zero normal (it then rejects nothing)."""
    for t in range(tris.shape[0]):
        if only_wall >= 0 and tri_wall[t] != only_wall:
            continue
        a = tris[t, 0]; b = tris[t, 1]; c = tris[t, 2]
        ux = verts[b, 0] - verts[a, 0]; uy = verts[b, 1] - verts[a, 1]; uz = verts[b, 2] - verts[a, 2]
        vx = verts[c, 0] - verts[a, 0]; vy = verts[c, 1] - verts[a, 1]; vz = verts[c, 2] - verts[a, 2]
        nx = uy * vz - uz * vy; ny = uz * vx - ux * vz; nz = ux * vy - uy * vx
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn > 0.0:
            tri_n[t, 0] = nx / nn; tri_n[t, 1] = ny / nn; tri_n[t, 2] = nz / nn
        else:
            tri_n[t, 0] = 0.0; tri_n[t, 1] = 0.0; tri_n[t, 2] = 0.0


def triangle_planes(verts, tris, tri_wall):
    """``(tri_n, tri_plane)``: unit normals and plane ids of the triangles.  Triangles of one
    wall whose normals and offsets agree to 1e-10 (m) share an id; a rigid motion keeps them
    coplanar, so ids are computed once.  Two coplanar triangles with different ids (a rounding
    boundary between them) only lose the shortcut that the shared id allows."""
    tri_n = np.zeros((tris.shape[0], 3))
    triangle_normals(verts, tris, tri_n, -1, tri_wall)
    ids: dict = {}
    tri_plane = np.zeros(tris.shape[0], np.int64)
    for t in range(tris.shape[0]):
        n = tri_n[t]
        if not n.any():
            tri_plane[t] = -1 - t  # a degenerate triangle is a plane of its own
            continue
        a = verts[tris[t, 0]]
        off = float(a[0] * n[0] + a[1] * n[1] + a[2] * n[2])
        key = (int(tri_wall[t]),) + tuple(int(round(v * 1e10)) for v in (n[0], n[1], n[2], off))
        tri_plane[t] = ids.setdefault(key, len(ids))
    return tri_n, tri_plane


@njit(cache=True, error_model="numpy", inline="always")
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
def detect_wall_contacts(lo, hi, s_pos, s_rad, w_kind, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n,
                         tri_plane, m_start, m_tri, mv_list, c_wall, c_n, c_d, c_p, c_face, c_cnt, c_hint):
    """All wall contacts of spheres lo..hi-1 (deduplicated); their number goes to ``c_cnt[s]``.

    Contact points are the middle of the overlap, ``centre - n (r - delta / 2)``.

    ``c_hint[s]`` is the triangle of sphere s's first face contact at the last step (-1: none).
    A sphere resting on a mesh usually still touches that face, and then no other triangle of
    its plane can add a contact: a face contact there would be the same contact (the centre
    projects into one face only), an edge or vertex contact lies in the plane and is dropped.
    So when the hinted triangle is a candidate and still holds a face contact, the other
    triangles of its plane are skipped, as those coplanar with a face contact already found
    are; the contacts and their order are those of the full pass.
    """
    n_mv = mv_list.shape[0]
    n_tri = tris.shape[0]
    ev = np.empty((n_tri, 4))          # edge and vertex contacts of one sphere: point, squared distance
    ev_t = np.empty(n_tri, np.int64)   # ... and their triangles
    face_pl = np.empty(MAXC, np.int64)  # planes (tri_plane) of the sphere's face contacts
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
        # planes and cylinders: those checked at every step (mv_list), then the listed ones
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
                # the surface is at least |rho - R| away from a point at distance rho from the axis:
                # a sphere well inside the tube needs no closest point
                ex = x - w_p[w, 0]; ey = y - w_p[w, 1]; ez = z - w_p[w, 2]
                sa = ex * w_n[w, 0] + ey * w_n[w, 1] + ez * w_n[w, 2]
                rho2 = ex * ex + ey * ey + ez * ez - sa * sa
                gin = w_r[w] - r
                if gin > 0.0 and rho2 < gin * gin * INSIDE_SAFE:
                    continue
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
        # meshes: faces first, then edges and vertices.  One closest-point pass over the
        # candidate triangles: face contacts are added at once, edge and vertex contacts kept
        # (in candidate order) for the second round, which drops those lying in the plane of a
        # face contact
        n_face = n_c
        n_ev = 0
        n_pl = 0
        th = c_hint[s]
        hp = np.int64(-1)  # the hinted face's plane, when it still holds a face contact
        if th >= 0:
            listed = False
            for q in range(qt, q1):
                if m_tri[q] == th:
                    listed = True
                    break
            if listed:
                a = tris[th, 0]; b = tris[th, 1]; cc = tris[th, 2]
                qx, qy, qz, reg = closest_point_triangle(
                    x, y, z, verts[a, 0], verts[a, 1], verts[a, 2], verts[b, 0], verts[b, 1], verts[b, 2],
                    verts[cc, 0], verts[cc, 1], verts[cc, 2])
                dx = x - qx; dy = y - qy; dz = z - qz
                d2 = dx * dx + dy * dy + dz * dz
                if reg == 0 and 0.0 < d2 < r * r:
                    hp = tri_plane[th]
        first_face = -1
        for q in range(qt, q1):
            t = m_tri[q]
            if hp != -1 and tri_plane[t] == hp and t != th:
                continue
            a = tris[t, 0]; b = tris[t, 1]; cc = tris[t, 2]
            # no contact with a triangle whose plane is r or more away; and none to add from one
            # coplanar with a face contact already found (a face contact there merges with it, an
            # edge or vertex contact lies in its plane and is dropped below)
            dpl = (x - verts[a, 0]) * tri_n[t, 0] + (y - verts[a, 1]) * tri_n[t, 1] + (z - verts[a, 2]) * tri_n[t, 2]
            if abs(dpl) >= r:
                continue
            pid = tri_plane[t]
            seen = False
            for k in range(n_pl):
                if face_pl[k] == pid:
                    seen = True
                    break
            if seen:
                continue
            qx, qy, qz, reg = closest_point_triangle(
                x, y, z, verts[a, 0], verts[a, 1], verts[a, 2], verts[b, 0], verts[b, 1], verts[b, 2],
                verts[cc, 0], verts[cc, 1], verts[cc, 2])
            dx = x - qx; dy = y - qy; dz = z - qz
            d2 = dx * dx + dy * dy + dz * dz
            if not (0.0 < d2 < r * r):
                continue
            if reg != 0:
                ev[n_ev, 0] = qx; ev[n_ev, 1] = qy; ev[n_ev, 2] = qz; ev[n_ev, 3] = d2
                ev_t[n_ev] = t
                n_ev += 1
                continue
            d = math.sqrt(d2)
            nx = dx / d; ny = dy / d; nz = dz / d
            delta = r - d
            f = r - 0.5 * delta
            n_new = _add_contact(s, n_c, tri_wall[t], nx, ny, nz, delta, x - f * nx, y - f * ny, z - f * nz,
                                 c_wall, c_n, c_d, c_p)
            if n_new > n_c:
                c_face[s, n_c] = True
            n_c = n_new
            if first_face < 0:
                first_face = t
            if n_pl < MAXC:
                face_pl[n_pl] = pid
                n_pl += 1
        for e in range(n_ev):
            qx = ev[e, 0]; qy = ev[e, 1]; qz = ev[e, 2]
            w = tri_wall[ev_t[e]]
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
            d = math.sqrt(ev[e, 3])
            nx = (x - qx) / d; ny = (y - qy) / d; nz = (z - qz) / d
            delta = r - d
            f = r - 0.5 * delta
            n_new = _add_contact(s, n_c, w, nx, ny, nz, delta, x - f * nx, y - f * ny, z - f * nz,
                                 c_wall, c_n, c_d, c_p)
            if n_new > n_c:
                c_face[s, n_c] = False
            n_c = n_new
        c_cnt[s] = n_c
        c_hint[s] = first_face


@njit(cache=True, error_model="numpy")
def _wall_scatter_block(c, n, wk, wi, mode, law, dt, sl_h, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w):
    """New histories, forces, torques, wall reactions and rolling-friction moments of a block of
    gathered wall contacts, added in contact order (the same sums as one contact at a time)."""
    for q in range(n):
        s = wi[0, q]; j = wi[1, q]; bb = wi[2, q]; w = wi[3, q]
        fx = wk[_FX + q]; fy = wk[_FY + q]; fz = wk[_FZ + q]
        sl_h[s, j, 0] = wk[_HX + q]; sl_h[s, j, 1] = wk[_HY + q]; sl_h[s, j, 2] = wk[_HZ + q]
        ax = wk[_AAX + q]; ay = wk[_AAY + q]; az = wk[_AAZ + q]
        buf_f[c, bb, 0] += fx; buf_f[c, bb, 1] += fy; buf_f[c, bb, 2] += fz
        buf_t[c, bb, 0] += ay * fz - az * fy
        buf_t[c, bb, 1] += az * fx - ax * fz
        buf_t[c, bb, 2] += ax * fy - ay * fx
        buf_w[c, w, 0] -= fx; buf_w[c, w, 1] -= fy; buf_w[c, w, 2] -= fz
        mur = wk[_PMUR + q]
        fn = wk[_FN + q]
        wx = wk[_WAX + q]; wy = wk[_WAY + q]; wz = wk[_WAZ + q]
        if law == ROLL_EDEM:
            if mur > 0.0 and fn > 0.0:
                buf_m[c, bb] += mur * fn * _rolling_arm(ax, ay, az, wx, wy, wz, mode)
        elif mur > 0.0:
            # the wall's own rotation does not enter (EDEM RVD and LIGGGHTS both use w_i)
            r = wk[_RS + q]
            delta = wk[_DEL + q]
            rwx = wx; rwy = wy; rwz = wz
            h0 = 0.0; h1 = 0.0; h2 = 0.0
            if law == ROLL_RVD:
                rwx = b_wq[bb, 0]; rwy = b_wq[bb, 1]; rwz = b_wq[bb, 2]
            elif law == ROLL_EPSD2:
                h0 = sl_h[s, j, 3]; h1 = sl_h[s, j, 4]; h2 = sl_h[s, j, 5]
                # LIGGGHTS' wall contacts pass (R - delta/2) / (R - delta) w_i, the contact
                # radius over the centre's distance from the wall (surface_model_default.h)
                sc = (r - 0.5 * delta) / (r - delta)
                rwx = sc * wx; rwy = sc * wy; rwz = sc * wz
            tx, ty, tz = _rolling_couple(law, rwx, rwy, rwz, wk[_NX + q], wk[_NY + q], wk[_NZ + q], r, delta,
                                         wk[_PE + q], wk[_PG + q], fn, mur, dt, h0, h1, h2)
            if law == ROLL_RVD:
                buf_r[c, bb, 0] -= tx; buf_r[c, bb, 1] -= ty; buf_r[c, bb, 2] -= tz
            else:
                if law == ROLL_EPSD2:
                    sl_h[s, j, 3] = tx; sl_h[s, j, 4] = ty; sl_h[s, j, 5] = tz
                buf_t[c, bb, 0] -= tx; buf_t[c, bb, 1] -= ty; buf_t[c, bb, 2] -= tz


@njit(cache=True, error_model="numpy")
def _wall_chunk(c, b_lo, b_hi, b_first, s_pos, s_rad, s_mat, b_pos, b_vel, b_w, b_mass,
                w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                mv_vel, mv_omega, mv_apt, w_active,
                sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err):
    """Sphere-wall contacts of the bodies b_lo..b_hi-1 into buffer c.

    The contacts are found (:func:`detect_wall_contacts`) and matched to their history slots
    sphere by sphere; each is gathered, with its relative velocity, history, damping share and
    parameters, into a work block of ``PAIR_BLOCK`` contacts, over which the contact law runs
    as in the sphere-sphere loop (vectorised; every contact gets the operations of a
    one-at-a-time loop); the results are added in contact order.  ``b_whist[bb]`` is 1 while
    body bb holds wall histories, so that a body far from every wall costs a few reads.
    """
    dt = fp[FP_DT]
    maxov = fp[FP_MAXOV]
    mode = ip[IP_ROLL_MODE]
    clamp = ip[IP_CLAMP] != 0
    law = ip[IP_ROLL_LAW]
    share = ip[IP_SHARE] != 0
    tang = ip[IP_TANG]
    n_hist = sl_h.shape[2]
    detect_wall_contacts(b_first[b_lo], b_first[b_hi], s_pos, s_rad, w_kind, w_p, w_n, w_r, w_len, verts, tris,
                         tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list, c_wall, c_n, c_d, c_p, c_face, c_cnt,
                         c_hint)
    wk = np.empty(_W_SIZE)
    wi = np.empty((4, PAIR_BLOCK), np.uint64)
    q = np.uint64(0)
    for bb in range(b_lo, b_hi):
        s0 = b_first[bb]
        s1 = b_first[bb + 1]
        any_c = False
        for s in range(s0, s1):
            if c_cnt[s] != 0:
                any_c = True
        if not any_c:
            # a body touching no wall: forget its wall histories
            if b_whist[bb] != 0:
                for s in range(s0, s1):
                    for j in range(MAXC):
                        sl_wall[s, j] = -1
                b_whist[bb] = 0
            continue
        b_whist[bb] = 1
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
                            for col in range(n_hist):
                                sl_h[s, j, col] = 0.0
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
                wk[_DEL + q] = delta
                wk[_NX + q] = nx; wk[_NY + q] = ny; wk[_NZ + q] = nz
                wk[_VX + q] = vx; wk[_VY + q] = vy; wk[_VZ + q] = vz
                wk[_HX + q] = sl_h[s, j, 0]; wk[_HY + q] = sl_h[s, j, 1]; wk[_HZ + q] = sl_h[s, j, 2]
                wk[_RS + q] = r
                wk[_MS + q] = mb / wcount[c, w] if share else mb
                wk[_PE + q] = pair_tab[ms, mw, 0]; wk[_PG + q] = pair_tab[ms, mw, 1]
                wk[_PBETA + q] = pair_tab[ms, mw, 2]; wk[_PMU + q] = pair_tab[ms, mw, 3]
                wk[_PMUR + q] = pair_tab[ms, mw, 4]; wk[_PGT + q] = pair_tab[ms, mw, 5]
                wk[_AAX + q] = ax; wk[_AAY + q] = ay; wk[_AAZ + q] = az
                wk[_WAX + q] = wx; wk[_WAY + q] = wy; wk[_WAZ + q] = wz
                wi[0, q] = s; wi[1, q] = j; wi[2, q] = bb; wi[3, q] = w
                q += _U1
                if q == _UBLOCK:
                    _law_block(q, wk, dt, clamp, tang)
                    _wall_scatter_block(c, q, wk, wi, mode, law, dt, sl_h, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w)
                    q = np.uint64(0)
        for s in range(s0, s1):
            for k in range(c_cnt[s]):
                wcount[c, c_wall[s, k]] = 0
    if q > 0:
        _law_block(q, wk, dt, clamp, tang)
        _wall_scatter_block(c, q, wk, wi, mode, law, dt, sl_h, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w)


# --------------------------------------------------------------------------------------
# both loops, chunk by chunk
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _contact_chunk(c, p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                   b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                   w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                   mv_vel, mv_omega, mv_apt, w_active,
                   sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                   pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, tm):
    """Chunk c's sphere-sphere then sphere-wall contacts; their cycle counts go to
    ``tm[c, TM_PAIRS]`` and ``tm[c, TM_WALLS]`` (a row per chunk: no two threads share one)."""
    t0 = cycles()
    _pair_chunk(c, p_chunk[c], p_chunk[c + 1], seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                b_pos, b_vel, b_w, b_mass, pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, err)
    t1 = cycles()
    tm[c, TM_PAIRS] += t1 - t0
    if has_walls:
        _wall_chunk(c, b_chunk[c], b_chunk[c + 1], b_first, s_pos, s_rad, s_mat, b_pos, b_vel, b_w, b_mass,
                    w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                    mv_vel, mv_omega, mv_apt, w_active,
                    sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                    pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err)
        tm[c, TM_WALLS] += cycles() - t1


@njit(cache=True, parallel=True, error_model="numpy")
def contact_forces_par(p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, tm):
    """Sphere-sphere (pair chunk c) and sphere-wall (body chunk c) forces into buffer c, the
    chunks in parallel: one parallel launch per step for all contacts."""
    nc = p_chunk.shape[0] - 1
    nt = max(min(int(fp[FP_THREADS]), nc), 1)
    for t in prange(nt):  # thread t takes chunks t, t + nt, ... (neighbouring chunks differ in work)
        for c in range(t, nc, nt):
            _contact_chunk(c, p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                           b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                           w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                           mv_vel, mv_omega, mv_apt, w_active,
                           sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                           pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, tm)


@njit(cache=True, error_model="numpy")
def contact_forces_ser(p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, tm):
    """Serial :func:`contact_forces_par`."""
    nc = p_chunk.shape[0] - 1
    for c in range(nc):
        _contact_chunk(c, p_chunk, seg, p_i, p_j, p_key, p_h, p_touch, p_flag, p_near, s_pos, s_rad, s_mat, s_body,
                       b_pos, b_vel, b_w, b_mass, has_walls, b_chunk, b_first,
                       w_kind, w_mat, w_p, w_n, w_r, w_len, verts, tris, tri_wall, tri_n, tri_plane, m_start, m_tri, mv_list,
                       mv_vel, mv_omega, mv_apt, w_active,
                       sl_wall, sl_n, sl_h, c_wall, c_n, c_d, c_p, c_face, c_slot, c_cnt, c_hint, wcount, b_whist,
                       pair_tab, ip, fp, buf_f, buf_t, buf_m, buf_r, b_wq, buf_w, err, tm)
