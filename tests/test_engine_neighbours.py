"""The engine's neighbour lists against brute force.

Pair list: every pair of spheres of different bodies whose gap is below the skin, in the order
(body pair, i, j) that the force loop's segments rely on.  The reference is the double loop over
all sphere pairs with the same distance test; the serial build and the parallel one (bodies in
ranges, each range into its own row, with rows too short on purpose so that a retry is needed)
must give it exactly.

Wall candidates: every (sphere, triangle) whose closest point is nearer than radius + skin, in
the order (sphere; planes and cylinders, then triangles in triangle order).  The build rejects
spheres by the triangle's plane and edge planes before the closest point; the reference tests
every sphere against every triangle by the closest point alone, so a rejection that drops an
entry shows as a difference.  Spheres are placed around a disc fan (the lifting cylinder's
base), a tilted rectangle and a tube, many of them within a few micrometres of the reach.
"""

import numpy as np
import pytest

from backends.geometry import disc_mesh, rectangle_mesh, tube_mesh
from backends.numba_engine import kernels as K
from backends.numba_engine import neighbours as N
from backends.numba_engine.forces import triangle_planes


def _bodies(seed, n_b=150, per_body=5):
    rng = np.random.default_rng(seed)
    r0 = 2.75e-3
    centres = rng.uniform(-0.03, 0.03, (n_b, 3))
    axes = rng.normal(size=(n_b, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    loc = (np.arange(per_body) - (per_body - 1) / 2) * 1.6 * r0
    pos = (centres[:, None, :] + loc[None, :, None] * axes[:, None, :]).reshape(-1, 3)
    rad = rng.uniform(0.9, 1.1, pos.shape[0]) * r0
    body = np.repeat(np.arange(n_b), per_body).astype(np.int32)
    b_first = np.arange(0, n_b * per_body + 1, per_body).astype(np.int64)
    return pos, rad, body, b_first, 0.3 * 2 * rad.min()


def _grid(pos, rad, skin):
    cell_min = max(2.0 * rad.max() + skin, 2.5 * rad.min())
    lo, cell, nx, ny, nz = N.grid_setup(pos, cell_min, max(64, 4 * pos.shape[0]))
    cs, items = N.bin_spheres(pos, lo, cell, nx, ny, nz)
    return lo, cell, nx, ny, nz, cs, items


def _reference_pairs(pos, rad, body, skin):
    out = []
    n = pos.shape[0]
    for i in range(n):
        for j in range(n):
            if body[j] <= body[i]:
                continue
            d = pos[j] - pos[i]
            lim = (rad[i] + skin) + rad[j]
            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < lim * lim:
                out.append((int(body[i]) * (int(body.max()) + 1) + int(body[j]), i, j))
    out.sort()
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_pair_lists_are_the_brute_force_list(seed):
    pos, rad, body, b_first, skin = _bodies(seed)
    ref = _reference_pairs(pos, rad, body, skin)
    assert len(ref) > 500  # a dense cloud: many bodies with several neighbours
    g = _grid(pos, rad, skin)
    got = [N.build_pairs_ser(pos, rad, body, b_first, skin, *g, 16)]
    for n_parts, cap_hint, n_threads in ((1, 10 * len(ref), 1), (2, len(ref), 2), (3, 16, 2), (7, 16, 3)):
        # cap_hint 16: every range's row overflows and is rebuilt at the size it needs
        got.append(N.build_pairs_par(pos, rad, body, b_first, skin, *g, cap_hint, n_parts, n_threads))
    for pi, pj, key, seg in got:
        assert list(zip(key.tolist(), pi.tolist(), pj.tolist())) == ref
        starts = [0] + [k for k in range(1, len(ref)) if ref[k][0] != ref[k - 1][0]] + [len(ref)]
        assert seg.tolist() == starts


def _reference_candidates(pos, rad, skin, verts, tris):
    out = [[] for _ in range(pos.shape[0])]
    for t in range(tris.shape[0]):
        a, b, c = verts[tris[t]]
        for i in range(pos.shape[0]):
            qx, qy, qz, _ = K.closest_point_triangle(*pos[i], *a, *b, *c)
            d2 = (pos[i, 0] - qx) ** 2 + (pos[i, 1] - qy) ** 2 + (pos[i, 2] - qz) ** 2
            lim = rad[i] + skin
            if d2 < lim * lim:
                out[i].append(t)
    return out


def _near_mesh_spheres(rng, verts, tris, n, r0, reach_of):
    """Spheres at random points of random triangles, moved off along random directions to a
    distance from the triangle that is either random or within 1e-6 of their reach."""
    pos = np.empty((n, 3))
    rad = rng.uniform(0.9, 1.1, n) * r0
    for i in range(n):
        t = rng.integers(tris.shape[0])
        a, b, c = verts[tris[t]]
        u, v = rng.random(2)
        if u + v > 1.0:
            u, v = 1.0 - u, 1.0 - v
        p = a + u * (b - a) + v * (c - a)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        reach = reach_of(rad[i])
        dist = reach * (1.0 + rng.uniform(-1e-6, 1e-6)) if i % 2 else rng.uniform(0.0, 2.0 * reach)
        pos[i] = p + dist * d
    return pos, rad


@pytest.mark.parametrize("mesh", ["disc", "tilted_rectangle", "tube"])
def test_wall_candidates_are_the_brute_force_candidates(mesh):
    rng = np.random.default_rng(7)
    if mesh == "disc":
        m = disc_mesh("base", "steel", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.05, n_segments=96)
    elif mesh == "tilted_rectangle":
        m = rectangle_mesh("plate", "steel", (-0.02, -0.02, 0.0), (0.04, 0.0, 0.015), (0.0, 0.04, 0.0), 3, 2)
    else:
        m = tube_mesh("tube", "steel", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.02, 0.03, n_segments=24)
    verts = np.ascontiguousarray(m.vertices_m, float)
    tris = np.ascontiguousarray(m.triangles, np.int64)
    r0 = 2.75e-3
    skin = 1.65e-3
    pos, rad = _near_mesh_spheres(rng, verts, tris, 1500, r0, lambda r: r + skin)
    tri_wall = np.zeros(tris.shape[0], np.int64)
    tri_n, _ = triangle_planes(verts, tris, tri_wall)
    lo, cell, nx, ny, nz, cs, items = _grid(pos, rad, skin)
    w_kind = np.array([2], np.int64)
    z3 = np.zeros((1, 3))
    m_start, m_tri = N.build_wall_candidates(pos, rad, skin, w_kind, z3, z3, np.zeros(1), np.zeros(1),
                                             np.zeros(1, np.bool_), verts, tris, tri_n, lo, cell, nx, ny, nz,
                                             cs, items)
    ref = _reference_candidates(pos, rad, skin, verts, tris)
    got = [m_tri[m_start[i]:m_start[i + 1]].tolist() for i in range(pos.shape[0])]
    assert got == ref
    assert sum(len(r) for r in ref) > 300


def test_cylinder_candidates_are_the_brute_force_candidates():
    # a tube primitive (axis z, radius 20 mm, 30 mm long): spheres inside and outside it, half of
    # them within 1e-6 of their reach from the surface, where the build's test of the distance
    # from the axis must not drop one that the closest point keeps
    rng = np.random.default_rng(11)
    r0, skin = 2.75e-3, 1.65e-3
    base, axis, big_r, length = np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.02, 0.03
    n = 2000
    rad = rng.uniform(0.9, 1.1, n) * r0
    reach = rad + skin
    phi = rng.uniform(0.0, 2 * np.pi, n)
    z = rng.uniform(-0.005, 0.035, n)
    side = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    off = np.where(np.arange(n) % 2 == 1, reach * (1.0 + rng.uniform(-1e-6, 1e-6, n)), rng.uniform(0.0, 2.0, n) * reach)
    rho = np.maximum(big_r + side * off, 1e-4)
    pos = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    lo, cell, nx, ny, nz, cs, items = _grid(pos, rad, skin)
    w_kind = np.array([1], np.int64)
    w_p = base[None, :].copy()
    w_n = axis[None, :].copy()
    m_start, m_tri = N.build_wall_candidates(pos, rad, skin, w_kind, w_p, w_n, np.array([big_r]), np.array([length]),
                                             np.zeros(1, np.bool_), np.zeros((0, 3)), np.zeros((0, 3), np.int64),
                                             np.zeros((0, 3)), lo, cell, nx, ny, nz, cs, items)
    got = [m_tri[m_start[i]:m_start[i + 1]].tolist() for i in range(n)]
    ref = []
    for i in range(n):
        qx, qy, qz, ok = K.closest_point_cylinder(*pos[i], *base, *axis, big_r, length)
        d2 = (pos[i, 0] - qx) ** 2 + (pos[i, 1] - qy) ** 2 + (pos[i, 2] - qz) ** 2
        ref.append([-1] if ok and d2 < reach[i] * reach[i] else [])
    assert got == ref
    assert 300 < sum(len(r) for r in ref) < n - 300  # both kinds, many at the reach


@pytest.mark.parametrize("frac", [0.0, 0.05, 0.2, 0.49])
def test_near_pairs_hold_every_pair_that_can_touch(frac):
    # pairs listed at the build, spheres then moved by up to ds = frac * skin (the rebuild comes
    # at skin / 2): every pair touching after the move is among the near pairs, which the
    # force loop's first pass visits in place of the whole list
    pos, rad, body, b_first, skin = _bodies(3)
    g = _grid(pos, rad, skin)
    pi, pj, key, seg = N.build_pairs_ser(pos, rad, body, b_first, skin, *g, 16)
    gap = N.pair_gaps(pi, pj, pos, rad)
    assert gap.max() < skin
    rng = np.random.default_rng(5)
    ds = frac * skin
    step = rng.normal(size=pos.shape)
    step *= (ds * rng.random(pos.shape[0]) ** 0.25 / np.linalg.norm(step, axis=1))[:, None]
    moved = pos + step
    d = np.linalg.norm(moved[pi] - moved[pj], axis=1)
    touching = np.nonzero(d < rad[pi] + rad[pj])[0]
    assert touching.size > 20
    flag = np.zeros(pi.size, np.uint8)
    flag[::37] = 1  # pairs with a history to clear are visited whatever their gap
    thr = N.near_threshold(ds, skin)
    assert thr > 2 * ds
    near = np.empty(pi.size, np.int32)
    n = N.fill_near(gap, flag, thr, near)
    listed = set(near[:n].tolist())
    assert set(touching.tolist()) <= listed and set(np.nonzero(flag)[0].tolist()) <= listed
    assert np.all(np.diff(near[:n]) > 0) and np.all(near[n:] == pi.size)  # in list order, then the end
    assert n == int(np.count_nonzero((gap < thr) | (flag != 0)))
    if frac < 0.2:
        assert n < 0.7 * pi.size  # the point of it: most listed pairs are skipped early on
