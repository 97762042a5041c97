"""Scalar kernels of the Numba engine: contact law, quaternion algebra, closest points.

Everything here is a module-level ``@njit(cache=True)`` function over scalars or flat
arrays, with no validation inside (inputs are validated once, in :mod:`.engine`).  The
contact law follows BRIEF §2 (Hertz-Mindlin, no slip, EDEM's damping):

* ``F_n = 4/3 E* sqrt(R*) delta^1.5 - gamma_n v_n``, ``gamma_n = -2 sqrt(5/6) beta sqrt(S_n m*)``,
  ``S_n = 2 E* sqrt(R* delta)``, ``beta = ln e / sqrt(ln^2 e + pi^2)``;
* ``F_t = -S_t delta_t - gamma_t v_t`` with ``S_t = 8 G* sqrt(R* delta)``,
  ``gamma_t = -2 sqrt(5/6) beta sqrt(S_t m*)``, ``|F_t| <= mu_s max(F_n, 0)``; on reaching the
  cap the history is rescaled so that the spring alone holds exactly ``mu_s F_n``.

:func:`hertz_mindlin_liggghts` is the same law with LIGGGHTS 3.8's tangential history (the
LIGGGHTS presets, :mod:`.presets`).

Sign conventions: ``n`` is the unit normal pointing from the partner (sphere j or wall) to
sphere i, ``v_rel = v_i(contact) - v_j(contact)``, ``v_n = v_rel . n`` (negative while
approaching); the returned force acts on i.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import detmath

SQRT_5_6 = math.sqrt(5.0 / 6.0)


# --------------------------------------------------------------------------------------
# material combinations
# --------------------------------------------------------------------------------------


def effective_moduli(nu_i: float, e_i: float, nu_j: float, e_j: float) -> tuple[float, float]:
    """Effective Young's and shear moduli ``(E*, G*)`` of a material pair, Pa (BRIEF §2).

    ``1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j`` and
    ``1/G* = 2(2-nu_i)(1+nu_i)/E_i + 2(2-nu_j)(1+nu_j)/E_j``.  ``e_j = inf`` is a rigid partner.
    """
    inv_e = (1.0 - nu_i * nu_i) / e_i + ((1.0 - nu_j * nu_j) / e_j if math.isfinite(e_j) else 0.0)
    inv_g = 2.0 * (2.0 - nu_i) * (1.0 + nu_i) / e_i + (
        2.0 * (2.0 - nu_j) * (1.0 + nu_j) / e_j if math.isfinite(e_j) else 0.0)
    return 1.0 / inv_e, 1.0 / inv_g


def beta_from_restitution(e: float) -> float:
    """``beta = ln e / sqrt(ln^2 e + pi^2)`` (0 for e = 1, negative for e < 1).

    The logarithm is :func:`backends.detmath.log`, so beta has the same bits on every machine."""
    e = float(e)
    if e >= 1.0:
        return 0.0
    le = detmath.log(e)
    return le / math.sqrt(le * le + math.pi * math.pi)


@njit(cache=True, error_model="numpy")
def hertz_normal_elastic(delta, r_star, e_star):
    """Elastic Hertz normal force ``4/3 E* sqrt(R*) delta^1.5``, N."""
    if delta <= 0.0:
        return 0.0
    return 4.0 / 3.0 * e_star * math.sqrt(r_star * delta) * delta


@njit(cache=True, error_model="numpy", inline="always")
def hertz_mindlin(delta, nx, ny, nz, vx, vy, vz, hx, hy, hz,
                  r_star, m_star, e_star, g_star, beta, mu_s, dt, clamp, gt_ratio=-1.0):
    """Hertz-Mindlin (no slip) force of one contact.

    Parameters
    ----------
    delta : float
        Normal overlap, m (> 0).
    nx, ny, nz : float
        Unit normal, from the partner to sphere i.
    vx, vy, vz : float
        Relative velocity of i with respect to the partner at the contact point, m/s.
    hx, hy, hz : float
        Accumulated tangential displacement from the previous step, m.
    r_star, m_star : float
        Effective radius (m) and effective mass (kg; already divided by the number of
        simultaneous contacts of the body pair).
    e_star, g_star, beta, mu_s : float
        Effective moduli (Pa), damping ratio ``beta(e)`` and static friction.
    dt : float
        Time step, s.
    clamp : bool
        Clamp the total normal force at >= 0 (no damping attraction at the end of a contact).
    gt_ratio : float, optional
        ``sqrt(4 G* / E*)`` precomputed (saves a square root per contact); computed when < 0.

    Returns
    -------
    fx, fy, fz : force on i, N
    hx, hy, hz : new tangential displacement, m
    fn_pos : ``max(F_n, 0)``, N, used by friction caps and rolling friction
    """
    sq = math.sqrt(r_star * delta)
    # normal: S_n = 2 E* sqrt(R* delta); gamma_n = -2 sqrt(5/6) beta sqrt(S_n m*)
    s_n = 2.0 * e_star * sq
    fn_el = 4.0 / 3.0 * e_star * sq * delta
    vn = vx * nx + vy * ny + vz * nz
    gam_n = -2.0 * SQRT_5_6 * beta * math.sqrt(s_n * m_star)
    fn = fn_el - gam_n * vn
    fn_pos = fn if fn > 0.0 else 0.0
    if clamp:
        fn = fn_pos
    # tangential: rotate the history into the current tangent plane, keeping its length
    vtx = vx - vn * nx
    vty = vy - vn * ny
    vtz = vz - vn * nz
    hn = hx * nx + hy * ny + hz * nz
    if hn != 0.0:
        h2 = hx * hx + hy * hy + hz * hz
        hx -= hn * nx
        hy -= hn * ny
        hz -= hn * nz
        h2b = h2 - hn * hn
        if h2b > 0.0:
            q = hn * hn / h2b
            # sqrt(h2 / h2b) = sqrt(1 + q), by its series while q is tiny
            sc = 1.0 + 0.5 * q if q < 1e-8 else math.sqrt(1.0 + q)
            hx *= sc
            hy *= sc
            hz *= sc
    hx += vtx * dt
    hy += vty * dt
    hz += vtz * dt
    # S_t = 8 G* sqrt(R* delta) = (4 G* / E*) S_n, so gamma_t = gamma_n sqrt(4 G* / E*)
    s_t = 8.0 * g_star * sq
    if gt_ratio < 0.0:
        gt_ratio = math.sqrt(4.0 * g_star / e_star)
    gam_t = gam_n * gt_ratio
    ftx = -s_t * hx - gam_t * vtx
    fty = -s_t * hy - gam_t * vty
    ftz = -s_t * hz - gam_t * vtz
    ft2 = ftx * ftx + fty * fty + ftz * ftz
    cap = mu_s * fn_pos
    if ft2 > cap * cap:
        ft = math.sqrt(ft2)
        sc = cap / ft
        ftx *= sc
        fty *= sc
        ftz *= sc
        # the spring alone holds the capped force
        hx = -ftx / s_t
        hy = -fty / s_t
        hz = -ftz / s_t
    return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, hx, hy, hz, fn_pos)


@njit(cache=True, error_model="numpy", inline="always")
def hertz_mindlin_liggghts(delta, nx, ny, nz, vx, vy, vz, hx, hy, hz,
                           r_star, m_star, e_star, g_star, beta, mu_s, dt, clamp, gt_ratio):
    """Hertz-Mindlin as LIGGGHTS 3.8 ``model hertz tangential history`` computes it.

    The normal force and both damping coefficients are those of :func:`hertz_mindlin` (the
    same formulas, BRIEF §2).  The tangential part differs in three ways (LIGGGHTS 3.8,
    ``tangential_model_history.h``): the history is first incremented by ``v_t dt`` and then
    projected onto the current tangent plane (no length preservation); the Coulomb test compares
    the *spring* force ``S_t |delta_t|`` with ``mu_s |F_n|`` (the absolute value of the total
    normal force, so a contact whose damping makes F_n attractive at its end still holds
    friction); when it slides the spring is rescaled to hold ``mu_s |F_n|`` and the tangential
    damping is dropped, otherwise the damping is added to the spring.

    Same arguments as :func:`hertz_mindlin`.  Returns ``fx, fy, fz``
    (force on i), the new history and the *signed* total normal force F_n (N).
    """
    sq = math.sqrt(r_star * delta)
    s_n = 2.0 * e_star * sq
    fn_el = 4.0 / 3.0 * e_star * sq * delta
    vn = vx * nx + vy * ny + vz * nz
    gam_n = -2.0 * SQRT_5_6 * beta * math.sqrt(s_n * m_star)
    fn = fn_el - gam_n * vn
    if clamp and fn < 0.0:
        fn = 0.0
    vtx = vx - vn * nx
    vty = vy - vn * ny
    vtz = vz - vn * nz
    hx += vtx * dt
    hy += vty * dt
    hz += vtz * dt
    hn = hx * nx + hy * ny + hz * nz
    hx -= hn * nx
    hy -= hn * ny
    hz -= hn * nz
    s_t = 8.0 * g_star * sq
    ftx = -s_t * hx
    fty = -s_t * hy
    ftz = -s_t * hz
    hmag = math.sqrt(hx * hx + hy * hy + hz * hz)
    ft_shear = s_t * hmag
    ft_fric = mu_s * abs(fn)
    if ft_shear > ft_fric:
        if hmag != 0.0:
            sc = ft_fric / ft_shear
            ftx *= sc
            fty *= sc
            ftz *= sc
            hx = -ftx / s_t
            hy = -fty / s_t
            hz = -ftz / s_t
        else:
            ftx = 0.0
            fty = 0.0
            ftz = 0.0
    else:
        if gt_ratio < 0.0:
            gt_ratio = math.sqrt(4.0 * g_star / e_star)
        gam_t = gam_n * gt_ratio
        ftx -= gam_t * vtx
        fty -= gam_t * vty
        ftz -= gam_t * vtz
    return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, hx, hy, hz, fn)


# --------------------------------------------------------------------------------------
# quaternions (w, x, y, z), body -> world
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy", inline="always")
def quat_rotate(qw, qx, qy, qz, vx, vy, vz):
    """Rotate a body-frame vector to the world frame."""
    # t = 2 u x v ; v' = v + w t + u x t
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty),
            vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx))


@njit(cache=True, error_model="numpy", inline="always")
def quat_rotate_inv(qw, qx, qy, qz, vx, vy, vz):
    """Rotate a world-frame vector to the body frame."""
    return quat_rotate(qw, -qx, -qy, -qz, vx, vy, vz)


@njit(cache=True, error_model="numpy", inline="always")
def quat_mul(aw, ax, ay, az, bw, bx, by, bz):
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit(cache=True, error_model="numpy", inline="always")
def omega_world(qw, qx, qy, qz, ix, iy, iz, lx, ly, lz):
    """Angular velocity (world) from the world angular momentum and principal inertia."""
    bx, by, bz = quat_rotate_inv(qw, qx, qy, qz, lx, ly, lz)
    return quat_rotate(qw, qx, qy, qz, bx / ix, by / iy, bz / iz)


# half rotation angles up to 2**-5 rad (a body turning at 2 400 rad/s over a step of 26 us)
# take the series below; the first neglected terms, x^9/9! of sin and x^10/10! of cos, are
# below 3e-18 of the value there, a fortieth of an ulp
SERIES_MAX_X2 = 2.0 ** -10
_S3 = -1.0 / 6.0
_S5 = 1.0 / 120.0
_S7 = -1.0 / 5040.0
_C2 = -0.5
_C4 = 1.0 / 24.0
_C6 = -1.0 / 720.0
_C8 = 1.0 / 40320.0


@njit(cache=True, error_model="numpy", inline="always")
def half_turn(x):
    """``(cos x, sin x, cos 2x, sin 2x)`` for the half angle ``x`` of a rotation.

    The quaternion of a rotation by ``2x`` is ``(cos x, sin x u)``, and the rotation of a
    vector by it needs ``cos 2x`` and ``sin 2x``: both come from the half angle by
    ``cos 2x = 1 - 2 sin^2 x`` and ``sin 2x = 2 sin x cos x``, so one sine-cosine pair serves
    both.  Small angles (every step of a straw but the fastest spins) take Taylor polynomials
    evaluated by Horner's rule in ``+``/``*`` only, the rest :mod:`detmath`; either way the
    same bits on every machine.
    """
    x2 = x * x
    if x2 <= SERIES_MAX_X2:
        s = x + x * x2 * (_S3 + x2 * (_S5 + x2 * _S7))
        c = 1.0 + x2 * (_C2 + x2 * (_C4 + x2 * (_C6 + x2 * _C8)))
    else:
        c = detmath.cos(x)
        s = detmath.sin(x)
    return c, s, 1.0 - 2.0 * (s * s), 2.0 * (s * c)


@njit(cache=True, error_model="numpy", inline="always")
def free_rotation_step(axis, qw, qx, qy, qz, fx, fy, fz, bx, by, bz):
    """One sub-rotation of :func:`free_rotation` about body axis ``axis`` (0, 1, 2 = x, y, z) at
    the body-frame angular momentum ``b``; ``f`` holds the half-angle rates of the three axes'
    sub-rotations, ``(dt/4) / I_x``, ``(dt/4) / I_y`` and ``(dt/2) / I_z`` (x and y turn for
    ``dt/2``, z for ``dt``).  Returns the turned ``(b, q)``.

    A rotation by ``phi`` about axis ``e_k`` turns the body-frame momentum by ``-phi`` and
    multiplies the orientation by the axis quaternion ``(cos phi/2, sin phi/2 e_k)``, written
    out with the axis's zero components left out.
    """
    if axis == 0:
        ch, sh, c, s = half_turn(fx * bx)
        by, bz = c * by + s * bz, c * bz - s * by
        qw, qx, qy, qz = qw * ch - qx * sh, qw * sh + qx * ch, qy * ch + qz * sh, qz * ch - qy * sh
    elif axis == 1:
        ch, sh, c, s = half_turn(fy * by)
        bz, bx = c * bz + s * bx, c * bx - s * bz
        qw, qx, qy, qz = qw * ch - qy * sh, qx * ch - qz * sh, qw * sh + qy * ch, qx * sh + qz * ch
    else:
        ch, sh, c, s = half_turn(fz * bz)
        bx, by = c * bx + s * by, c * by - s * bx
        qw, qx, qy, qz = qw * ch - qz * sh, qx * ch + qy * sh, qy * ch - qx * sh, qw * sh + qz * ch
    return bx, by, bz, qw, qx, qy, qz


FREE_ROTOR_AXES = (0, 1, 2, 1, 0)
"""The body axes of :func:`free_rotation`'s sub-rotations, in order."""


@njit(cache=True, error_model="numpy", inline="always")
def free_rotation(qw, qx, qy, qz, ix, iy, iz, lx, ly, lz, dt):
    """Advance the orientation of a free rigid body by ``dt`` at fixed world angular momentum.

    Symplectic splitting of the free rotor (Dullweber, Leimkuhler & McLachlan 1997):
    exact rotations about the body axes x(dt/2) y(dt/2) z(dt) y(dt/2) x(dt/2)
    (:func:`free_rotation_step`).  The world angular momentum is conserved exactly; energy has
    bounded O(dt^2) error, no drift.
    """
    fx = 0.25 * dt / ix
    fy = 0.25 * dt / iy
    fz = 0.5 * dt / iz
    bx, by, bz = quat_rotate_inv(qw, qx, qy, qz, lx, ly, lz)
    for axis in FREE_ROTOR_AXES:
        bx, by, bz, qw, qx, qy, qz = free_rotation_step(axis, qw, qx, qy, qz, fx, fy, fz, bx, by, bz)
    f = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return qw * f, qx * f, qy * f, qz * f


@njit(cache=True, error_model="numpy", inline="always")
def quat_matrix(qw, qx, qy, qz):
    """Rotation matrix (body -> world, row-major) of a unit quaternion."""
    xx = qx * qx; yy = qy * qy; zz = qz * qz
    xy = qx * qy; xz = qx * qz; yz = qy * qz
    wx = qw * qx; wy = qw * qy; wz = qw * qz
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


@njit(cache=True, error_model="numpy", inline="always")
def inverse_inertia_world(r00, r01, r02, r10, r11, r12, r20, r21, r22, ax, ay, az):
    """World inverse inertia tensor ``R diag(a) R^T`` (its six independent entries
    ``00 01 02 11 12 22``) from the inverse principal moments ``a = (1/I_x, 1/I_y, 1/I_z)``, so
    that ``omega = I_w^-1 L`` is one symmetric product."""
    c00 = r00 * ax; c01 = r01 * ay; c02 = r02 * az
    c10 = r10 * ax; c11 = r11 * ay; c12 = r12 * az
    c20 = r20 * ax; c21 = r21 * ay; c22 = r22 * az
    return (c00 * r00 + c01 * r01 + c02 * r02, c00 * r10 + c01 * r11 + c02 * r12, c00 * r20 + c01 * r21 + c02 * r22,
            c10 * r10 + c11 * r11 + c12 * r12, c10 * r20 + c11 * r21 + c12 * r22,
            c20 * r20 + c21 * r21 + c22 * r22)


@njit(cache=True, error_model="numpy", inline="always")
def sym_apply(a00, a01, a02, a11, a12, a22, vx, vy, vz):
    """``A v`` for a symmetric 3x3 ``A`` given by its six entries."""
    return (a00 * vx + a01 * vy + a02 * vz, a01 * vx + a11 * vy + a12 * vz, a02 * vx + a12 * vy + a22 * vz)


@njit(cache=True, error_model="numpy", inline="always")
def spherical_rotation(qw, qx, qy, qz, wx, wy, wz, dt):
    """Orientation update of a body with isotropic inertia: exact rotation by ``omega dt``."""
    x2 = 0.25 * dt * dt * (wx * wx + wy * wy + wz * wz)  # (|w| dt / 2)^2
    if x2 < 1e-4:  # series of cos(x) and sin(x)/x, error < x^6 / 720
        c = 1.0 - x2 * (0.5 - x2 / 24.0)
        s = 0.5 * dt * (1.0 - x2 * (1.0 / 6.0 - x2 / 120.0))
    else:
        x = math.sqrt(x2)
        c = detmath.cos(x)
        s = 0.5 * dt * detmath.sin(x) / x
    rw, rx, ry, rz = quat_mul(c, wx * s, wy * s, wz * s, qw, qx, qy, qz)
    n2 = rw * rw + rx * rx + ry * ry + rz * rz
    f = 1.5 - 0.5 * n2 if abs(n2 - 1.0) < 1e-6 else 1.0 / math.sqrt(n2)
    return rw * f, rx * f, ry * f, rz * f


# --------------------------------------------------------------------------------------
# closest points
# --------------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy", inline="always")
def closest_point_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point of triangle abc to p (Ericson, Real-Time Collision Detection 5.1.5).

    Returns ``(qx, qy, qz, region)``, region 0 = face interior, 1 = edge, 2 = vertex.
    """
    abx = bx - ax; aby = by - ay; abz = bz - az
    acx = cx - ax; acy = cy - ay; acz = cz - az
    apx = px - ax; apy = py - ay; apz = pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 2
    bpx = px - bx; bpy = py - by; bpz = pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz, 2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz, 1
    cpx = px - cx; cpy = py - cy; cpz = pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz, 2
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz, 1
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz), 1
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w, 0


@njit(cache=True, error_model="numpy", inline="always")
def closest_point_cylinder(px, py, pz, bx, by, bz, ax, ay, az, radius, length):
    """Closest point of a finite cylindrical surface (no caps) to p.

    Returns ``(qx, qy, qz, ok)``; ``ok`` is False when p lies on the axis (no unique point).
    """
    dx = px - bx; dy = py - by; dz = pz - bz
    s = dx * ax + dy * ay + dz * az
    rx = dx - s * ax; ry = dy - s * ay; rz = dz - s * az
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    if r == 0.0:
        return px, py, pz, False
    if s < 0.0:
        s = 0.0
    elif s > length:
        s = length
    f = radius / r
    return bx + s * ax + f * rx, by + s * ay + f * ry, bz + s * az + f * rz, True


def rotation_matrix(axis, angle_rad: float) -> np.ndarray:
    """Right-handed rotation matrix about a unit axis (Rodrigues)."""
    a = np.asarray(axis, float)
    a = a / detmath.norm3(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + detmath.sin(float(angle_rad)) * k + (1 - detmath.cos(float(angle_rad))) * detmath.matmul3(k, k)
