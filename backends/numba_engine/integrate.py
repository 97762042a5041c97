"""Time integration of rigid multi-sphere bodies and kinematic walls.

Velocity Verlet (kick-drift-kick) for translation; for rotation the world angular momentum
``L`` is kicked by the torque and the orientation advanced at fixed ``L`` by the symplectic
free-rotor splitting of :func:`.kernels.free_rotation` (Euler's equations in the body frame,
gyroscopic term included, exactly conserving ``L`` of a free body).

Rolling friction (constant directional torque) is applied inside each kick as an
impulse ``-min(M, M_stop) h w_hat`` where ``M = sum mu_r F_n R_i`` over the body's contacts
and ``M_stop`` is the torque that would just stop the rotation about ``w_hat`` within the
kick: it never starts a body at rest turning, never reverses a rotation, and so does not
make a slowly rolling body oscillate.  The edem-rvd preset's summed couple is limited the
same way about its own axis (:func:`couple_impulse`); the LIGGGHTS presets' rolling torques
are ordinary torques, unlimited, as in LIGGGHTS (:mod:`.presets`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import detmath
from .forces import triangle_normals
from .kernels import (FREE_ROTOR_AXES, free_rotation_step, inverse_inertia_world, omega_world, quat_matrix,
                      quat_rotate_inv, spherical_rotation, sym_apply)

# fp indices used here (see engine.FP_*)
FP_DT = 0
FP_GX = 2
FP_DOM_LO = 5
FP_DOM_HI = 8
FP_PREDICT = 12
FP_COUPLES = 13
FP_THREADS = 14  # the run's thread count: how the chunks are shared out, never what they compute


@njit(cache=True, error_model="numpy", inline="always")
def rolling_impulse(ix, lx, ly, lz, m_roll, h):
    """Apply the rolling-friction impulse ``-min(M, M_stop) h w_hat`` to the angular momentum of
    a body with isotropic inertia ``ix``.

    ``M_stop = |w| / (h w_hat . I^-1 w_hat)`` just stops the rotation about ``w_hat``.  Returns
    the new ``(L, omega)`` (world).  Anisotropic bodies: :func:`rolling_impulse_w`.
    """
    wx = lx / ix; wy = ly / ix; wz = lz / ix
    if m_roll > 0.0 and h > 0.0:
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 0.0:
            ux = wx / wn; uy = wy / wn; uz = wz / wn
            m_stop = wn / (h * (1.0 / ix))
            if m_roll > m_stop:
                m_roll = m_stop
            lx -= m_roll * h * ux; ly -= m_roll * h * uy; lz -= m_roll * h * uz
            wx = lx / ix; wy = ly / ix; wz = lz / ix
    return lx, ly, lz, wx, wy, wz


@njit(cache=True, error_model="numpy", inline="always")
def rolling_impulse_w(i00, i01, i02, i11, i12, i22, lx, ly, lz, m_roll, h):
    """The rolling impulse of :func:`rolling_impulse` for a body with anisotropic inertia, given its world inverse
    inertia tensor (:func:`.kernels.inverse_inertia_world`, fixed while the orientation is):
    ``omega = I_w^-1 L`` and ``w_hat . I^-1 w_hat = w_hat . I_w^-1 w_hat`` are symmetric
    products, with no rotation between frames.  Returns the new ``(L, omega)`` (world)."""
    wx, wy, wz = sym_apply(i00, i01, i02, i11, i12, i22, lx, ly, lz)
    if m_roll > 0.0 and h > 0.0:
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 0.0:
            f = 1.0 / wn
            ux = wx * f; uy = wy * f; uz = wz * f
            jx, jy, jz = sym_apply(i00, i01, i02, i11, i12, i22, ux, uy, uz)
            m_stop = wn / (h * (ux * jx + uy * jy + uz * jz))
            if m_roll > m_stop:
                m_roll = m_stop
            k = m_roll * h
            lx -= k * ux; ly -= k * uy; lz -= k * uz
            wx, wy, wz = sym_apply(i00, i01, i02, i11, i12, i22, lx, ly, lz)
    return lx, ly, lz, wx, wy, wz


@njit(cache=True, error_model="numpy")  # not inlined: the edem body update stays as small as it was
def couple_impulse(qw, qx, qy, qz, ix, iy, iz, lx, ly, lz, wx, wy, wz, tx, ty, tz, h, iso):
    """Apply edem-rvd's summed rolling couple ``T`` of a body as the impulse ``h T``, but no
    further than stopping the body's rotation about the couple's axis.

    With ``u = -T/|T|`` the magnitude applied is ``min(|T|, max(w . u, 0) / (h u . I^-1 u))``
    (``w`` after the kick's other torques), so the couple brakes and never starts or reverses a
    rotation -- the rule BRIEF §2 sets for the standard model, taken over by the relative
    model.  A couple that would only drive the body (``w . u <= 0``, e.g. a body at rest touching
    a spinning one) is not applied.  Returns the new ``(L, omega)`` (world).
    """
    tm = math.sqrt(tx * tx + ty * ty + tz * tz)
    if tm > 0.0 and h > 0.0:
        ux = -tx / tm; uy = -ty / tm; uz = -tz / tm
        wu = wx * ux + wy * uy + wz * uz
        if wu > 0.0:
            if iso:
                a = 1.0 / ix
            else:
                bx, by, bz = quat_rotate_inv(qw, qx, qy, qz, ux, uy, uz)
                a = bx * bx / ix + by * by / iy + bz * bz / iz
            m = wu / (h * a)
            if m > tm:
                m = tm
            lx -= m * h * ux; ly -= m * h * uy; lz -= m * h * uz
            if iso:
                wx = lx / ix; wy = ly / ix; wz = lz / ix
            else:
                wx, wy, wz = omega_world(qw, qx, qy, qz, ix, iy, iz, lx, ly, lz)
    return lx, ly, lz, wx, wy, wz


@njit(cache=True, error_model="numpy")
def _bodies_range(lo, hi, n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q, b_L, b_w, b_mass, b_inertia, b_iso, b_first,
                  s_loc, s_pos, s_ref, b_f, b_t, b_m, b_vp, b_wp, b_r, b_wq, buf_f, buf_t, buf_m, buf_r, fp, err):
    """``n_kick`` kicks (``v += h F/m + h g``, ``L += h T``, rolling impulse; 2 = the closing
    half kick of a step and the opening one of the next) and/or a drift (positions,
    orientations, predicted velocities, sphere centres) of bodies lo..hi-1.  Two half kicks are
    done one after the other, never merged into one, so that the result does not depend on
    how the run is cut into blocks (the rolling limiter is not linear in h).

    With one force buffer (``buf_f.shape[0] == 1``) the buffer *is* ``b_f`` (serial runs):
    the drift clears the forces after using them for the prediction.  With several buffers
    a kick with ``reduce`` (the first after a force evaluation) sums them into ``b_f`` and
    clears them; a kick without uses ``b_f`` as stored.  ``b_r`` / ``buf_r`` hold edem-rvd's
    rolling couples the same way (``fp[FP_COUPLES]``), ``b_wq`` its angular velocities predicted
    without them.  Returns the largest sphere displacement since the last neighbour build (m).
    ``b_inertia`` rows hold the principal moments, their inverses and the free rotor's
    half-angle rates (``engine._pack``).

    The work is done in passes over the bodies, each a short loop with no dependence between
    bodies (reduce; world inverse inertia; each kick; positions and body-frame momenta; each of
    the five sub-rotations of the free rotor; rotation matrices; predictions; sphere centres), so
    that the processor overlaps the long dependent chains of neighbouring bodies (a square root
    and divisions per rolling impulse, five sub-rotations in sequence per free rotation) instead
    of waiting on one body's.  Every body sees the same operations in the same order as in one
    loop, so the bits are those of a single pass.
    """
    nb = hi - lo
    if nb <= 0:
        return 0.0
    n_c = buf_f.shape[0]
    alias = n_c == 1
    gkx = h * fp[FP_GX]; gky = h * fp[FP_GX + 1]; gkz = h * fp[FP_GX + 2]
    hd = 0.5 * dt
    gdx = hd * fp[FP_GX]; gdy = hd * fp[FP_GX + 1]; gdz = hd * fp[FP_GX + 2]
    predict = fp[FP_PREDICT] != 0.0
    couples = fp[FP_COUPLES] != 0.0
    # per body of the range: world inverse inertia (0-5), rotation matrix (6-14), body-frame
    # angular momentum of the free rotor (15-17)
    wk = np.empty((nb, 18))
    free = np.zeros(nb, np.bool_)
    if n_kick > 0:
        if reduce and not alias:
            for b in range(lo, hi):
                fx = 0.0; fy = 0.0; fz = 0.0; tx = 0.0; ty = 0.0; tz = 0.0; m = 0.0
                for c in range(n_c):
                    fx += buf_f[c, b, 0]; fy += buf_f[c, b, 1]; fz += buf_f[c, b, 2]
                    tx += buf_t[c, b, 0]; ty += buf_t[c, b, 1]; tz += buf_t[c, b, 2]
                    m += buf_m[c, b]
                    buf_f[c, b, 0] = 0.0; buf_f[c, b, 1] = 0.0; buf_f[c, b, 2] = 0.0
                    buf_t[c, b, 0] = 0.0; buf_t[c, b, 1] = 0.0; buf_t[c, b, 2] = 0.0
                    buf_m[c, b] = 0.0
                b_f[b, 0] = fx; b_f[b, 1] = fy; b_f[b, 2] = fz
                b_t[b, 0] = tx; b_t[b, 1] = ty; b_t[b, 2] = tz
                b_m[b] = m
                if couples:
                    rx = 0.0; ry = 0.0; rz = 0.0
                    for c in range(n_c):
                        rx += buf_r[c, b, 0]; ry += buf_r[c, b, 1]; rz += buf_r[c, b, 2]
                        buf_r[c, b, 0] = 0.0; buf_r[c, b, 1] = 0.0; buf_r[c, b, 2] = 0.0
                    b_r[b, 0] = rx; b_r[b, 1] = ry; b_r[b, 2] = rz
        for b in range(lo, hi):
            if b_iso[b] == 0:
                r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_matrix(b_q[b, 0], b_q[b, 1], b_q[b, 2], b_q[b, 3])
                i00, i01, i02, i11, i12, i22 = inverse_inertia_world(r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                                                     b_inertia[b, 3], b_inertia[b, 4], b_inertia[b, 5])
                j = b - lo
                wk[j, 0] = i00; wk[j, 1] = i01; wk[j, 2] = i02; wk[j, 3] = i11; wk[j, 4] = i12; wk[j, 5] = i22
        for kk in range(n_kick):
            for b in range(lo, hi):
                iso = b_iso[b] != 0
                tx = b_t[b, 0]; ty = b_t[b, 1]; tz = b_t[b, 2]
                im = h / b_mass[b]
                vx = b_vel[b, 0] + (im * b_f[b, 0] + gkx)
                vy = b_vel[b, 1] + (im * b_f[b, 1] + gky)
                vz = b_vel[b, 2] + (im * b_f[b, 2] + gkz)
                lx = b_L[b, 0]; ly = b_L[b, 1]; lz = b_L[b, 2]
                if iso:
                    lx, ly, lz, wx, wy, wz = rolling_impulse(b_inertia[b, 0], lx + h * tx, ly + h * ty,
                                                             lz + h * tz, b_m[b], h)
                else:
                    j = b - lo
                    lx, ly, lz, wx, wy, wz = rolling_impulse_w(wk[j, 0], wk[j, 1], wk[j, 2], wk[j, 3], wk[j, 4],
                                                               wk[j, 5], lx + h * tx, ly + h * ty, lz + h * tz,
                                                               b_m[b], h)
                if couples:
                    lx, ly, lz, wx, wy, wz = couple_impulse(b_q[b, 0], b_q[b, 1], b_q[b, 2], b_q[b, 3],
                                                            b_inertia[b, 0], b_inertia[b, 1], b_inertia[b, 2],
                                                            lx, ly, lz, wx, wy, wz, b_r[b, 0], b_r[b, 1],
                                                            b_r[b, 2], h, iso)
                b_vel[b, 0] = vx; b_vel[b, 1] = vy; b_vel[b, 2] = vz
                b_L[b, 0] = lx; b_L[b, 1] = ly; b_L[b, 2] = lz
                b_w[b, 0] = wx; b_w[b, 1] = wy; b_w[b, 2] = wz
                if kk == n_kick - 1 and not math.isfinite(vx + vy + vz + lx + ly + lz):
                    err[0] = 1
    if not do_drift:
        return 0.0
    # positions; isotropic rotations; the free rotor's body-frame momentum
    for b in range(lo, hi):
        b_pos[b, 0] = b_pos[b, 0] + dt * b_vel[b, 0]
        b_pos[b, 1] = b_pos[b, 1] + dt * b_vel[b, 1]
        b_pos[b, 2] = b_pos[b, 2] + dt * b_vel[b, 2]
        qw = b_q[b, 0]; qx = b_q[b, 1]; qy = b_q[b, 2]; qz = b_q[b, 3]
        if b_iso[b] != 0:
            wx = b_w[b, 0]; wy = b_w[b, 1]; wz = b_w[b, 2]
            if wx != 0.0 or wy != 0.0 or wz != 0.0:
                qw, qx, qy, qz = spherical_rotation(qw, qx, qy, qz, wx, wy, wz, dt)
                b_q[b, 0] = qw; b_q[b, 1] = qx; b_q[b, 2] = qy; b_q[b, 3] = qz
        else:
            lx = b_L[b, 0]; ly = b_L[b, 1]; lz = b_L[b, 2]
            if lx != 0.0 or ly != 0.0 or lz != 0.0:
                j = b - lo
                free[j] = True
                bx, by, bz = quat_rotate_inv(qw, qx, qy, qz, lx, ly, lz)
                wk[j, 15] = bx; wk[j, 16] = by; wk[j, 17] = bz
    # the free rotor (kernels.free_rotation), one sub-rotation a pass: x(dt/2) y(dt/2) z(dt) y(dt/2) x(dt/2)
    for axis in FREE_ROTOR_AXES:
        for b in range(lo, hi):
            j = b - lo
            if free[j]:
                qw = b_q[b, 0]; qx = b_q[b, 1]; qy = b_q[b, 2]; qz = b_q[b, 3]
                bx = wk[j, 15]; by = wk[j, 16]; bz = wk[j, 17]
                bx, by, bz, qw, qx, qy, qz = free_rotation_step(axis, qw, qx, qy, qz, b_inertia[b, 6],
                                                                b_inertia[b, 7], b_inertia[b, 8], bx, by, bz)
                wk[j, 15] = bx; wk[j, 16] = by; wk[j, 17] = bz
                b_q[b, 0] = qw; b_q[b, 1] = qx; b_q[b, 2] = qy; b_q[b, 3] = qz
    # normalised orientations, rotation matrices, angular velocities of anisotropic bodies
    for b in range(lo, hi):
        j = b - lo
        kind = b_iso[b]
        qw = b_q[b, 0]; qx = b_q[b, 1]; qy = b_q[b, 2]; qz = b_q[b, 3]
        if free[j]:
            f = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw = qw * f; qx = qx * f; qy = qy * f; qz = qz * f
            b_q[b, 0] = qw; b_q[b, 1] = qx; b_q[b, 2] = qy; b_q[b, 3] = qz
        if kind != 2:
            # one rotation matrix for the sphere centres, the angular velocity and its prediction
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_matrix(qw, qx, qy, qz)
            wk[j, 6] = r00; wk[j, 7] = r01; wk[j, 8] = r02
            wk[j, 9] = r10; wk[j, 10] = r11; wk[j, 11] = r12
            wk[j, 12] = r20; wk[j, 13] = r21; wk[j, 14] = r22
            if kind == 0:
                i00, i01, i02, i11, i12, i22 = inverse_inertia_world(r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                                                     b_inertia[b, 3], b_inertia[b, 4],
                                                                     b_inertia[b, 5])
                wk[j, 0] = i00; wk[j, 1] = i01; wk[j, 2] = i02; wk[j, 3] = i11; wk[j, 4] = i12; wk[j, 5] = i22
                wx, wy, wz = sym_apply(i00, i01, i02, i11, i12, i22, b_L[b, 0], b_L[b, 1], b_L[b, 2])
                b_w[b, 0] = wx; b_w[b, 1] = wy; b_w[b, 2] = wz
    # velocities the contacts will see
    for b in range(lo, hi):
        j = b - lo
        iso = b_iso[b] != 0
        wx = b_w[b, 0]; wy = b_w[b, 1]; wz = b_w[b, 2]
        if predict:
            # velocities predicted at the end of the step (second-order accurate damping and
            # friction): v(t+dt) ~ v(t+dt/2) + dt/2 a(t).  The rolling-friction limiter is part
            # of the prediction: a body held at rest by it is predicted at rest, not turning.
            im = hd / b_mass[b]
            b_vp[b, 0] = b_vel[b, 0] + im * b_f[b, 0] + gdx
            b_vp[b, 1] = b_vel[b, 1] + im * b_f[b, 1] + gdy
            b_vp[b, 2] = b_vel[b, 2] + im * b_f[b, 2] + gdz
            lx = b_L[b, 0]; ly = b_L[b, 1]; lz = b_L[b, 2]
            tx = b_t[b, 0]; ty = b_t[b, 1]; tz = b_t[b, 2]
            if tx != 0.0 or ty != 0.0 or tz != 0.0:
                if iso:
                    plx, ply, plz, wx, wy, wz = rolling_impulse(b_inertia[b, 0], lx + hd * tx, ly + hd * ty,
                                                                lz + hd * tz, b_m[b], hd)
                else:
                    plx, ply, plz, wx, wy, wz = rolling_impulse_w(wk[j, 0], wk[j, 1], wk[j, 2], wk[j, 3], wk[j, 4],
                                                                  wk[j, 5], lx + hd * tx, ly + hd * ty,
                                                                  lz + hd * tz, b_m[b], hd)
            else:
                plx = lx; ply = ly; plz = lz
            if couples:
                # edem-rvd: the couples' direction from the prediction without them (so that a
                # sustained torque on a body at rest meets its counter-couple), the contacts'
                # velocities from the prediction with them, limited (as the kick applies them)
                b_wq[b, 0] = wx; b_wq[b, 1] = wy; b_wq[b, 2] = wz
                _, _, _, wx, wy, wz = couple_impulse(b_q[b, 0], b_q[b, 1], b_q[b, 2], b_q[b, 3], b_inertia[b, 0],
                                                     b_inertia[b, 1], b_inertia[b, 2], plx, ply, plz, wx, wy, wz,
                                                     b_r[b, 0], b_r[b, 1], b_r[b, 2], hd, iso)
        else:
            # the mid-step velocities of velocity Verlet, as LAMMPS and LIGGGHTS compute
            # their contact forces (the LIGGGHTS presets)
            b_vp[b, 0] = b_vel[b, 0]; b_vp[b, 1] = b_vel[b, 1]; b_vp[b, 2] = b_vel[b, 2]
        b_wp[b, 0] = wx; b_wp[b, 1] = wy; b_wp[b, 2] = wz
        if alias:
            b_f[b, 0] = 0.0; b_f[b, 1] = 0.0; b_f[b, 2] = 0.0
            b_t[b, 0] = 0.0; b_t[b, 1] = 0.0; b_t[b, 2] = 0.0
            b_m[b] = 0.0
            if couples:
                b_r[b, 0] = 0.0; b_r[b, 1] = 0.0; b_r[b, 2] = 0.0
    # sphere centres, the largest displacement since the last neighbour build, checks
    dmax = 0.0
    for b in range(lo, hi):
        j = b - lo
        px = b_pos[b, 0]; py = b_pos[b, 1]; pz = b_pos[b, 2]
        s0 = b_first[b]
        if b_iso[b] == 2:  # one sphere at the centre of mass
            dx = px - s_ref[s0, 0]; dy = py - s_ref[s0, 1]; dz = pz - s_ref[s0, 2]
            s_pos[s0, 0] = px; s_pos[s0, 1] = py; s_pos[s0, 2] = pz
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > dmax:
                dmax = d2
        else:
            r00 = wk[j, 6]; r01 = wk[j, 7]; r02 = wk[j, 8]
            r10 = wk[j, 9]; r11 = wk[j, 10]; r12 = wk[j, 11]
            r20 = wk[j, 12]; r21 = wk[j, 13]; r22 = wk[j, 14]
            for s in range(s0, b_first[b + 1]):
                ux = s_loc[s, 0]; uy = s_loc[s, 1]; uz = s_loc[s, 2]
                x = px + (r00 * ux + r01 * uy + r02 * uz)
                y = py + (r10 * ux + r11 * uy + r12 * uz)
                z = pz + (r20 * ux + r21 * uy + r22 * uz)
                s_pos[s, 0] = x; s_pos[s, 1] = y; s_pos[s, 2] = z
                dx = x - s_ref[s, 0]; dy = y - s_ref[s, 1]; dz = z - s_ref[s, 2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 > dmax:
                    dmax = d2
        if not math.isfinite(px + py + pz):
            err[0] = 1
        elif (px < fp[FP_DOM_LO] or py < fp[FP_DOM_LO + 1] or pz < fp[FP_DOM_LO + 2]
              or px > fp[FP_DOM_HI] or py > fp[FP_DOM_HI + 1] or pz > fp[FP_DOM_HI + 2]):
            if err[0] == 0:
                err[0] = 2
                err[2] = b
    return math.sqrt(dmax)


@njit(cache=True, parallel=True, error_model="numpy")
def bodies_par(b_chunk, c_max, n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q, b_L, b_w, b_mass, b_inertia, b_iso,
               b_first, s_loc, s_pos, s_ref, b_f, b_t, b_m, b_vp, b_wp, b_r, b_wq, buf_f, buf_t, buf_m, buf_r, fp,
               err):
    """:func:`_bodies_range` over the body chunks in parallel; returns the largest displacement."""
    nc = b_chunk.shape[0] - 1
    nt = max(min(int(fp[FP_THREADS]), nc), 1)
    for t in prange(nt):  # thread t takes chunks t, t + nt, ...
        for c in range(t, nc, nt):
            c_max[c] = _bodies_range(b_chunk[c], b_chunk[c + 1], n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q,
                                     b_L, b_w, b_mass, b_inertia, b_iso, b_first, s_loc, s_pos, s_ref, b_f, b_t, b_m,
                                     b_vp, b_wp, b_r, b_wq, buf_f, buf_t, buf_m, buf_r, fp, err)
    d = 0.0
    for c in range(nc):
        d = max(d, c_max[c])
    return d


@njit(cache=True, error_model="numpy")
def bodies_ser(b_chunk, c_max, n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q, b_L, b_w, b_mass, b_inertia, b_iso,
               b_first, s_loc, s_pos, s_ref, b_f, b_t, b_m, b_vp, b_wp, b_r, b_wq, buf_f, buf_t, buf_m, buf_r, fp,
               err):
    """Serial :func:`bodies_par`."""
    return _bodies_range(0, b_pos.shape[0], n_kick, reduce, h, do_drift, dt, b_pos, b_vel, b_q, b_L, b_w, b_mass,
                         b_inertia, b_iso, b_first, s_loc, s_pos, s_ref, b_f, b_t, b_m, b_vp, b_wp, b_r, b_wq,
                         buf_f, buf_t, buf_m, buf_r, fp, err)


# --------------------------------------------------------------------------------------
# kinematic walls
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _rodrigues(ax, ay, az, th, out):
    c = detmath.cos(th)
    s = detmath.sin(th)
    t = 1.0 - c
    out[0, 0] = c + ax * ax * t; out[0, 1] = ax * ay * t - az * s; out[0, 2] = ax * az * t + ay * s
    out[1, 0] = ay * ax * t + az * s; out[1, 1] = c + ay * ay * t; out[1, 2] = ay * az * t - ax * s
    out[2, 0] = az * ax * t - ay * s; out[2, 1] = az * ay * t + ax * s; out[2, 2] = c + az * az * t


@njit(cache=True, error_model="numpy")
def wall_pose(w, tau, mv_kind, mv_vel, mv_apt, mv_axis, mv_rate, mv_t, w_r0, w_t0, w_rot, w_tr, tmp):
    """Pose ``x = R x0 + t`` of wall w at stage time ``tau``; writes ``w_rot[w], w_tr[w]``.

    Returns whether the motion is active at ``tau`` (``start <= tau < stop``)."""
    start = mv_t[w, 0]
    stop = mv_t[w, 1]
    ta = min(max(tau, start), stop) - start
    kind = mv_kind[w]
    for i in range(3):
        for j in range(3):
            w_rot[w, i, j] = w_r0[w, i, j]
        w_tr[w, i] = w_t0[w, i]
    if kind == 1:
        for i in range(3):
            w_tr[w, i] = w_t0[w, i] + mv_vel[w, i] * ta
    elif kind == 2:
        _rodrigues(mv_axis[w, 0], mv_axis[w, 1], mv_axis[w, 2], mv_rate[w] * ta, tmp)
        for i in range(3):
            for j in range(3):
                v = 0.0
                for k in range(3):
                    v += tmp[i, k] * w_r0[w, k, j]
                w_rot[w, i, j] = v
            v = mv_apt[w, i]
            for k in range(3):
                v += tmp[i, k] * (w_t0[w, k] - mv_apt[w, k])
            w_tr[w, i] = v
    return kind != 0 and start <= tau < stop


@njit(cache=True, error_model="numpy")
def update_walls(tau, moving, brute, tr_ref, w_kind, w_p0, w_n0, w_p, w_n, w_vfirst, verts0, verts, verts_ref, tris,
                 tri_wall, tri_n, mv_kind, mv_vel, mv_apt, mv_axis, mv_rate, mv_t, w_r0, w_t0, w_rot, w_tr, w_active, tmp):
    """Move the walls to stage time ``tau`` (a moving mesh's triangle normals with it); returns the
    largest displacement since the last neighbour build (m) of a mesh vertex or of a translating
    plane or cylinder that the neighbour lists carry (not ``brute``, checked at every step)."""
    dmax = 0.0
    for w in range(w_kind.shape[0]):
        if not moving[w]:
            w_active[w] = False
            continue
        w_active[w] = wall_pose(w, tau, mv_kind, mv_vel, mv_apt, mv_axis, mv_rate, mv_t, w_r0, w_t0,
                                w_rot, w_tr, tmp)
        if w_kind[w] == 2:
            for v in range(w_vfirst[w], w_vfirst[w + 1]):
                d2 = 0.0
                for i in range(3):
                    x = w_tr[w, i]
                    for k in range(3):
                        x += w_rot[w, i, k] * verts0[v, k]
                    verts[v, i] = x
                    d2 += (x - verts_ref[v, i]) ** 2
                if d2 > dmax:
                    dmax = d2
            triangle_normals(verts, tris, tri_n, w, tri_wall)
        else:
            for i in range(3):
                x = w_tr[w, i]
                y = 0.0
                for k in range(3):
                    x += w_rot[w, i, k] * w_p0[w, k]
                    y += w_rot[w, i, k] * w_n0[w, k]
                w_p[w, i] = x
                w_n[w, i] = y
            if not brute[w]:
                d2 = 0.0
                for i in range(3):
                    d2 += (w_tr[w, i] - tr_ref[w, i]) ** 2
                if d2 > dmax:
                    dmax = d2
    return math.sqrt(dmax)
