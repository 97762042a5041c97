"""Unit tests of the Numba engine's kernels on hand-computed values."""

import math

import numpy as np
import pytest

from backends.numba_engine import kernels as K
from backends.numba_engine.forces import MAXC, detect_wall_contacts, triangle_planes

E_STRAW = 2 * 1.0e6 * (1 + 0.4)  # E = 2 G (1 + nu), BRIEF §1
E_STEEL = 2 * 7.9e10 * (1 + 0.3)


def test_effective_moduli_straw_steel():
    e_star, g_star = K.effective_moduli(0.4, E_STRAW, 0.3, E_STEEL)
    # BRIEF §2: 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j ; 1/G* = 2(2-nu_i)(1+nu_i)/E_i + ...
    assert e_star == pytest.approx(1 / (0.84 / 2.8e6 + 0.91 / 2.054e11), rel=1e-12)
    assert g_star == pytest.approx(1 / (2 * 1.6 * 1.4 / 2.8e6 + 2 * 1.7 * 1.3 / 2.054e11), rel=1e-12)
    # rigid partner (wall of infinite modulus): E* = E / (1 - nu^2) = 3.3333e6 Pa
    assert K.effective_moduli(0.4, E_STRAW, 0.3, math.inf)[0] == pytest.approx(2.8e6 / 0.84, rel=1e-12)


def test_beta_of_restitution():
    # beta = ln e / sqrt(ln^2 e + pi^2): e = 0.5 -> -0.693147 / 3.217150 = -0.215454
    assert K.beta_from_restitution(0.5) == pytest.approx(-0.215454, rel=1e-5)
    assert K.beta_from_restitution(1.0) == 0.0
    assert K.beta_from_restitution(0.1) == pytest.approx(math.log(0.1) / math.hypot(math.log(0.1), math.pi), rel=1e-12)


def test_hertz_normal_force_at_given_overlap():
    # 4/3 E* sqrt(R*) delta^1.5 with E* = 3.3333e6 Pa, R* = 2.75e-3 m, delta = 1e-5 m:
    # 4/3 * 3.3333e6 * 0.0524404 * 3.16228e-8 = 7.3705e-3 N
    f = K.hertz_normal_elastic(1e-5, 2.75e-3, 2.8e6 / 0.84)
    assert f == pytest.approx(7.3705e-3, rel=1e-4)
    assert K.hertz_normal_elastic(-1e-6, 2.75e-3, 1e6) == 0.0


def _hm(delta, v, h, r=2.75e-3, m=1.7e-5, e_star=3.3e6, g_star=6.2e5, e=0.5, mu=0.3, dt=1e-6, clamp=False):
    return K.hertz_mindlin(delta, 0.0, 0.0, 1.0, v[0], v[1], v[2], h[0], h[1], h[2],
                           r, m, e_star, g_star, K.beta_from_restitution(e), mu, dt, clamp)


def test_hertz_mindlin_normal_and_damping():
    delta, r, m, es = 2e-5, 2.75e-3, 1.7e-5, 3.3e6
    fx, fy, fz, hx, hy, hz, fn = _hm(delta, (0, 0, -0.5), (0, 0, 0))
    sn = 2 * es * math.sqrt(r * delta)  # S_n = 2 E* sqrt(R* delta)
    el = 4 / 3 * es * math.sqrt(r) * delta**1.5
    damp = -2 * math.sqrt(5 / 6) * K.beta_from_restitution(0.5) * math.sqrt(sn * m) * 0.5  # approaching: adds
    assert fz == pytest.approx(el + damp, rel=1e-12)
    assert fn == pytest.approx(el + damp, rel=1e-12)
    assert fx == fy == 0.0
    # separating fast: damping larger than the elastic force -> small attraction unless clamped
    fz2 = _hm(1e-9, (0, 0, 2.0), (0, 0, 0))[2]
    assert fz2 < 0
    out = _hm(1e-9, (0, 0, 2.0), (0, 0, 0), clamp=True)
    assert out[2] == 0.0 and out[6] == 0.0


def test_tangential_spring_damping_and_cap():
    delta, r, m, gs, dt = 2e-5, 2.75e-3, 1.7e-5, 6.2e5, 1e-6
    st = 8 * gs * math.sqrt(r * delta)  # S_t = 8 G* sqrt(R* delta)
    gam = -2 * math.sqrt(5 / 6) * K.beta_from_restitution(0.5) * math.sqrt(st * m)
    fx, fy, fz, hx, hy, hz, fn = _hm(delta, (1e-3, 0, 0), (1e-8, 0, 0), dt=dt)
    assert hx == pytest.approx(1e-8 + 1e-3 * dt, rel=1e-12)  # history += v_t dt
    assert fx == pytest.approx(-st * hx - gam * 1e-3, rel=1e-12)
    # large history: capped at mu_s F_n, spring rescaled to hold exactly mu_s F_n
    fx, fy, fz, hx, hy, hz, fn = _hm(delta, (0, 0, 0), (1e-3, 0, 0), dt=dt)
    assert abs(fx) == pytest.approx(0.3 * fn, rel=1e-12)
    assert st * abs(hx) == pytest.approx(0.3 * fn, rel=1e-12)
    assert fx < 0


def test_history_rotated_into_tangent_plane_keeps_length():
    # history with a normal component (old tangent plane) is projected and rescaled
    out = K.hertz_mindlin(1e-5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 3e-7, 0.0, 4e-7,
                          2.75e-3, 1e-5, 3e6, 6e5, 0.0, 1e9, 1e-6, False)
    h = np.array(out[3:6])
    assert h[2] == pytest.approx(0.0, abs=1e-20)
    assert np.linalg.norm(h) == pytest.approx(5e-7, rel=1e-12)


def test_closest_point_triangle_regions():
    a, b, c = (0, 0, 0), (1, 0, 0), (0, 1, 0)
    q = K.closest_point_triangle(0.2, 0.2, 1.0, *a, *b, *c)
    assert q == pytest.approx((0.2, 0.2, 0.0, 0))
    q = K.closest_point_triangle(0.5, -1.0, 0.3, *a, *b, *c)
    assert q == pytest.approx((0.5, 0.0, 0.0, 1))
    q = K.closest_point_triangle(-1.0, -1.0, 0.0, *a, *b, *c)
    assert q == pytest.approx((0.0, 0.0, 0.0, 2))
    q = K.closest_point_triangle(1.0, 1.0, 0.0, *a, *b, *c)  # nearest the hypotenuse
    assert q == pytest.approx((0.5, 0.5, 0.0, 1))


def test_closest_point_cylinder_rims():
    # radius 1, axis z from 0 to 2: a point beyond the top rim touches the rim circle
    q = K.closest_point_cylinder(0.5, 0.0, 3.0, 0, 0, 0, 0, 0, 1, 1.0, 2.0)
    assert q == pytest.approx((1.0, 0.0, 2.0, True))
    q = K.closest_point_cylinder(0.0, 2.0, 1.0, 0, 0, 0, 0, 0, 1, 1.0, 2.0)
    assert q == pytest.approx((0.0, 1.0, 1.0, True))


def test_quaternion_rotation_and_inverse():
    s = math.sqrt(0.5)
    q = (s, 0.0, 0.0, s)  # 90 deg about z
    assert K.quat_rotate(*q, 1.0, 0.0, 0.0) == pytest.approx((0.0, 1.0, 0.0))
    assert K.quat_rotate_inv(*q, 0.0, 1.0, 0.0) == pytest.approx((1.0, 0.0, 0.0))


def test_free_rotation_about_principal_axis_is_exact():
    # spin about body z (principal): angle = L_z / I_z * dt exactly
    q = K.free_rotation(1.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 3.0 * 0.7, 0.5)
    ang = 0.7 * 0.5
    assert q == pytest.approx((math.cos(ang / 2), 0.0, 0.0, math.sin(ang / 2)), abs=1e-14)


@pytest.mark.parametrize("x", [0.0, 1e-9, -3e-6, 2.5e-4, -0.01, 0.03125, -0.03126, 0.2, 1.3, -2.9])
def test_half_turn_gives_the_half_and_the_full_angle(x):
    # closed forms: cos, sin of x and 2x against math's libm values (each within about an ulp of
    # the true value, so the two within 2 ulp, a relative 4.4e-16); |x| <= 2**-5 takes the
    # series, beyond it detmath; the double angles add the rounding of 1 - 2 s^2 and 2 s c
    c, s, c2, s2 = K.half_turn(x)
    assert c == pytest.approx(math.cos(x), rel=4.5e-16, abs=0)
    assert s == pytest.approx(math.sin(x), rel=4.5e-16, abs=1e-300)
    assert c2 == pytest.approx(math.cos(2 * x), rel=1e-15, abs=1e-16)
    assert s2 == pytest.approx(math.sin(2 * x), rel=1e-15, abs=1e-300)


def test_world_inverse_inertia_gives_the_angular_velocity_of_the_frame_rotations():
    # omega = R diag(1/I) R^T L two ways: the symmetric tensor of the body update, and the two
    # quaternion rotations of omega_world
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= math.sqrt(float(q @ q))
        inertia = rng.uniform(1e-10, 1e-8, 3)
        lw = rng.normal(size=3) * 1e-8
        r = K.quat_matrix(*q)
        iw = K.inverse_inertia_world(*r, *(1.0 / inertia))
        w1 = np.array(K.sym_apply(*iw, *lw))
        w2 = np.array(K.omega_world(*q, *inertia, *lw))
        assert np.abs(w1 - w2).max() <= 1e-13 * np.abs(w2).max()
        v = rng.normal(size=3)
        assert np.array(r).reshape(3, 3) @ v == pytest.approx(K.quat_rotate(*q, *v), rel=1e-14, abs=1e-15)


# ---- mesh contacts: no double counting ---------------------------------------------------


def _mesh_contacts(verts, tris, centre, r):
    """The contacts of one sphere with a mesh, with no face hint; the same call with each
    triangle as the hint (and with the hint the first call left) must give the same contacts
    bit for bit, ties over shared edges and vertices included."""
    verts = np.asarray(verts, float)
    tris = np.asarray(tris, np.int64)
    s_pos = np.array([centre], float)
    s_rad = np.array([r])
    w_kind = np.array([2], np.int64)
    z3 = np.zeros((1, 3))
    m_start = np.array([0, len(tris)], np.int64)
    m_tri = np.arange(len(tris), dtype=np.int64)
    tri_wall = np.zeros(len(tris), np.int64)
    tri_n, tri_plane = triangle_planes(verts, tris, tri_wall)

    def run(hint):
        c = (np.zeros((1, MAXC), np.int64), np.zeros((1, MAXC, 3)), np.zeros((1, MAXC)), np.zeros((1, MAXC, 3)),
             np.zeros((1, MAXC), np.bool_), np.zeros(1, np.int64), np.array([hint], np.int64))
        detect_wall_contacts(0, 1, s_pos, s_rad, w_kind, z3, z3, np.zeros(1), np.zeros(1), verts, tris,
                             tri_wall, tri_n, tri_plane, m_start, m_tri, np.zeros(0, np.int64), *c)
        n = int(c[5][0])
        return n, [a[0, :n] for a in c[:5]], int(c[6][0])

    n, got, left = run(-1)
    assert (left >= 0) == bool(got[4].any())  # the hint left: the first face contact's triangle
    for hint in [left] + list(range(len(tris))):
        n2, got2, _ = run(hint)
        assert n2 == n and all(np.array_equal(a, b) for a, b in zip(got, got2)), hint
    return n, got[1], got[2]


# a flat square of 8 triangles around a centre vertex (0, 0, 0)
_FLAT_V = [(-1, -1, 0), (0, -1, 0), (1, -1, 0), (-1, 0, 0), (0, 0, 0), (1, 0, 0), (-1, 1, 0), (0, 1, 0), (1, 1, 0)]
_FLAT_T = [(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (3, 4, 7), (3, 7, 6), (4, 5, 8), (4, 8, 7)]


@pytest.mark.parametrize("xy", [(0.0, 0.0), (0.5, 0.0), (0.02, 0.03), (0.3, 0.3), (-0.01, 0.5), (0.51, 0.49)])
def test_flat_mesh_gives_one_contact_like_a_plane(xy):
    # over a shared vertex, a shared edge or near them: exactly one contact, normal +z,
    # overlap as for a plane (0.2 - 0.15 = 0.05)
    n, normals, depth = _mesh_contacts(_FLAT_V, _FLAT_T, (xy[0], xy[1], 0.15), 0.2)
    assert n == 1
    assert normals[0] == pytest.approx((0, 0, 1), abs=1e-12)
    assert depth[0] == pytest.approx(0.05, rel=1e-12)


def test_convex_ridge_edge_gives_one_contact():
    # two faces meeting at a ridge along y (roof), sphere above the ridge
    v = [(-1, -1, -1), (0, -1, 0), (1, -1, -1), (-1, 1, -1), (0, 1, 0), (1, 1, -1)]
    t = [(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4)]
    n, normals, depth = _mesh_contacts(v, t, (0.0, 0.0, 0.15), 0.2)
    assert n == 1
    assert normals[0] == pytest.approx((0, 0, 1), abs=1e-12)
    assert depth[0] == pytest.approx(0.05, rel=1e-12)


def test_concave_corner_gives_two_contacts():
    # floor z = 0 and wall x = 0 (concave edge along y): the sphere touches both faces
    v = [(0, -1, 0), (1, -1, 0), (1, 1, 0), (0, 1, 0), (0, -1, 1), (0, 1, 1)]
    t = [(0, 1, 2), (0, 2, 3), (0, 3, 5), (0, 5, 4)]
    n, normals, depth = _mesh_contacts(v, t, (0.15, 0.0, 0.15), 0.2)
    assert n == 2
    got = sorted(tuple(np.round(x, 12)) for x in normals)
    assert got == [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0)]
    assert depth == pytest.approx([0.05, 0.05])
