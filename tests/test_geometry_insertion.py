"""STL input/output, mesh builders, wall distances, random fills and VTK output."""

from __future__ import annotations

import json
import math
import struct
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial import cKDTree

from backends.geometry import (
    arc_channel_end_wall,
    arc_channel_mesh,
    box_mesh,
    box_walls,
    disc_mesh,
    incline_point,
    incline_with_plate_mesh,
    mesh_area,
    mesh_rotated,
    mesh_translated,
    rectangle_mesh,
    triangle_normals,
    tube_mesh,
    wall_to_mesh,
)
from backends.insertion import (
    body_spheres,
    distance_to_wall,
    point_triangle_distance,
    random_quaternions,
    realize_bodies,
    realize_fill,
)
from backends.scene import (
    Body,
    BoxRegion,
    ContactParams,
    CylinderRegion,
    CylinderWall,
    Fill,
    Material,
    MeshWall,
    PlaneWall,
    RectangleWall,
    Scene,
    Stage,
    straw_cylinder,
)
from backends.stl import merge_vertices, read_stl, write_stl
from backends.vtk import VtkSeriesWriter, read_vtk_polydata
from straw_errors import SceneError

STRAW = Material("straw", 0.4, 196, 1e6)  # BRIEF §1
STEEL = Material("steel", 0.3, 7865, 7.9e10)


def _scene(walls=(), bodies=(), fills=(), templates=None):
    templates = templates or {"straw": straw_cylinder("straw", STRAW, 0.010, 0.0055)}
    return Scene(
        materials={"straw": STRAW, "steel": STEEL},
        contacts={("straw", "straw"): ContactParams(0.5), ("straw", "steel"): ContactParams(0.5)},
        templates=templates,
        walls=list(walls),
        stages=[Stage("settle", 1.0)],
        bodies=list(bodies),
        fills=list(fills),
    )


def _triangle_set(vertices, triangles):
    """Triangles as a set of corner-coordinate tuples, rotated to start at the smallest corner
    (keeps the winding, forgets the vertex numbering)."""
    out = set()
    for tri in np.round(np.asarray(vertices)[triangles], 12):
        corners = [tuple(c) for c in tri]
        k = min(range(3), key=lambda i: corners[i])
        out.add(tuple(corners[k:] + corners[:k]))
    return out


def _directed_edges(triangles):
    t = np.asarray(triangles)
    return np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])


def _signed_volume(mesh):
    p = mesh.vertices_m[mesh.triangles]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


# --------------------------------------------------------------------------------------
# STL
# --------------------------------------------------------------------------------------


def test_stl_ascii_round_trip_keeps_vertices_connectivity_and_winding(tmp_path):
    box = box_mesh("box", "steel", (0, 0, 0), (0.1, 0.2, 0.3), open_top=False)
    path = tmp_path / "box.stl"
    write_stl(path, box.vertices_m, box.triangles, solid_name="my box")
    text = path.read_text()
    assert text.startswith("solid my_box") and text.rstrip().endswith("endsolid my_box")
    assert text.count("facet normal") == 12
    v, t = read_stl(path)
    assert v.shape == (8, 3) and t.shape == (12, 3)
    assert _triangle_set(v, t) == _triangle_set(box.vertices_m, box.triangles)
    # the facet normals written are the unit normals of the winding
    normals = np.array([line.split()[2:] for line in text.splitlines() if "facet normal" in line], float)
    np.testing.assert_allclose(normals, triangle_normals(box.vertices_m, box.triangles), atol=1e-9)


def test_stl_binary_file_is_read_even_with_a_solid_header(tmp_path):
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]], np.float32)
    path = tmp_path / "square.stl"
    with open(path, "wb") as fh:
        fh.write(b"solid exported-by-some-cad".ljust(80, b" "))
        fh.write(struct.pack("<I", len(tri)))
        for corners in tri:
            fh.write(struct.pack("<3f", 0, 0, 1))
            fh.write(corners.astype("<f4").tobytes())
            fh.write(struct.pack("<H", 0))
    v, t = read_stl(path)
    assert v.shape == (4, 3) and t.shape == (2, 3)
    assert _triangle_set(v, t) == _triangle_set(tri.reshape(-1, 3), np.arange(6).reshape(2, 3))


def test_meshwall_from_and_to_stl_with_scale(tmp_path):
    plate = rectangle_mesh("plate", "steel", (0, 0, 0), (0.2, 0, 0), (0, 0.1, 0), n_u=2, n_v=2)
    path = tmp_path / "plate_mm.stl"
    plate.to_stl(path, scale=1000.0)  # write in mm
    back = MeshWall.from_stl(path, "plate", "steel", scale=1e-3)
    assert len(back.vertices_m) == 9 and len(back.triangles) == 8
    assert mesh_area(back) == pytest.approx(0.02, rel=1e-12)


def test_merge_vertices_tolerance_and_collapsed_triangles(tmp_path):
    pts = np.array([[0, 0, 0], [1e-7, 0, 0], [1, 0, 0], [1, 1e-7, 0]])
    v, idx = merge_vertices(pts, tol=1e-6)
    assert len(v) == 2 and list(idx) == [0, 0, 1, 1]
    # a sliver triangle whose corners merge is dropped on reading
    path = tmp_path / "sliver.stl"
    write_stl(path, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e-12, 0, 0]]), np.array([[0, 1, 2], [0, 3, 1]]))
    v, t = read_stl(path)
    assert len(v) == 3 and len(t) == 1


def test_bad_stl_input_raises_scene_error(tmp_path):
    path = tmp_path / "broken.stl"
    path.write_bytes(b"\x00" * 90)
    with pytest.raises(SceneError, match="broken.stl"):
        read_stl(path)
    with pytest.raises(SceneError, match="'triangles'"):
        write_stl(tmp_path / "x.stl", np.zeros((3, 3)), np.array([[0, 1, 5]]))


# --------------------------------------------------------------------------------------
# mesh builders
# --------------------------------------------------------------------------------------


def test_rectangle_mesh_area_counts_and_normal():
    m = rectangle_mesh("r", "steel", (1, 2, 3), (0.3, 0, 0), (0, 0, 0.2), n_u=3, n_v=2)
    assert m.vertices_m.shape == (12, 3) and m.triangles.shape == (12, 3)
    assert mesh_area(m) == pytest.approx(0.06, rel=1e-12)
    np.testing.assert_allclose(triangle_normals(m.vertices_m, m.triangles), [[0, -1, 0]] * 12, atol=1e-12)
    with pytest.raises(SceneError, match="'edge_u' and 'edge_v'"):
        rectangle_mesh("r", "steel", (0, 0, 0), (1, 0, 0), (2, 0, 0))


def test_closed_box_is_closed_consistently_wound_and_faces_inward():
    lo, hi = np.array([-0.1, 0.0, 0.05]), np.array([0.2, 0.1, 0.3])
    box = box_mesh("box", "steel", lo, hi, open_top=False)
    assert len(box.vertices_m) == 8 and len(box.triangles) == 12
    edges = {tuple(e) for e in _directed_edges(box.triangles)}
    assert len(edges) == 36 and all((b, a) in edges for a, b in edges)  # each edge once each way
    # normals point into the box: the divergence-theorem volume comes out negative
    assert _signed_volume(box) == pytest.approx(-np.prod(hi - lo), rel=1e-12)
    open_box = box_mesh("box", "steel", lo, hi, omit=("xmax",))
    assert len(open_box.triangles) == 8
    assert mesh_area(open_box) == pytest.approx(mesh_area(box) - 0.3 * 0.1 - 0.1 * 0.25, rel=1e-12)  # no top, no xmax
    with pytest.raises(SceneError, match="'omit'"):
        box_mesh("box", "steel", lo, hi, omit=("front",))


def test_box_walls_one_wall_per_side_facing_inward():
    lo, hi = np.zeros(3), np.array([0.3, 0.1, 0.2])
    walls = box_walls("bin", "steel", lo, hi)
    assert list(walls) == ["bottom", "xmin", "xmax", "ymin", "ymax"]
    centre = 0.5 * (lo + hi)
    for side, w in walls.items():
        assert w.name == f"bin_{side}"
        n = triangle_normals(w.vertices_m, w.triangles)
        to_centre = centre - w.vertices_m[w.triangles].mean(1)
        assert np.all(np.einsum("ij,ij->i", n, to_centre) > 0), side


def test_disc_area_and_normal():
    normal = np.array([1.0, 2.0, 2.0]) / 3.0
    d = disc_mesh("base", "steel", (0.1, 0.2, 0.3), normal * 3, 0.05, n_segments=64)
    assert mesh_area(d) == pytest.approx(math.pi * 0.05**2, rel=5e-3)
    np.testing.assert_allclose(triangle_normals(d.vertices_m, d.triangles), np.tile(normal, (64, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d.vertices_m[1:] - (0.1, 0.2, 0.3), axis=1), 0.05, rtol=1e-12)


def test_tube_vertices_on_radius_normals_inward():
    t = tube_mesh("tube", "steel", (0, 0, 0), (0, 0, 2), 0.05, 0.065, n_segments=64, n_axial=2)
    rho = np.hypot(t.vertices_m[:, 0], t.vertices_m[:, 1])
    np.testing.assert_allclose(rho, 0.05, rtol=1e-12)
    assert t.vertices_m[:, 2].min() == 0 and t.vertices_m[:, 2].max() == pytest.approx(0.065)
    assert mesh_area(t) == pytest.approx(2 * math.pi * 0.05 * 0.065, rel=5e-3)
    c = t.vertices_m[t.triangles].mean(1)
    n = triangle_normals(t.vertices_m, t.triangles)
    assert np.all(np.einsum("ij,ij->i", n[:, :2], c[:, :2]) < 0)
    out = tube_mesh("tube", "steel", (0, 0, 0), (0, 0, 1), 0.05, 0.065, inward=False)
    n = triangle_normals(out.vertices_m, out.triangles)
    c = out.vertices_m[out.triangles].mean(1)
    assert np.all(np.einsum("ij,ij->i", n[:, :2], c[:, :2]) > 0)


def test_arc_channel_quarter_pipe_geometry_convention():
    R, W, H = 0.200, 0.014, 0.008  # BRIEF §3.1
    m = arc_channel_mesh("pipe", "steel", R, 0, 90, W, H, end_wall="start")
    v = m.vertices_m
    rho = np.hypot(v[:, 0], v[:, 2])
    floor = np.isclose(rho, R)
    cover = np.isclose(rho, R - H)
    assert np.all(floor | cover) and floor.sum() == cover.sum() == 2 * 91  # 1 deg facets by default
    np.testing.assert_allclose(np.abs(v[:, 1]), W / 2)
    assert np.all(v[:, 0] >= -1e-15) and np.all(v[:, 2] <= 1e-15)  # theta in [0, 90] deg
    assert np.any(np.all(np.isclose(v, [0, -W / 2, -R]), axis=1))  # lowest floor point
    n = triangle_normals(v, m.triangles)
    c = v[m.triangles].mean(1)
    rho_c = np.hypot(c[:, 0], c[:, 2])
    # floor triangles: normal points to the centre of the arc (inward), up at the bottom
    on_floor = np.isclose(rho_c, R, atol=1e-5)
    radial = np.column_stack([c[:, 0], np.zeros(len(c)), c[:, 2]]) / rho_c[:, None]
    assert np.all(np.einsum("ij,ij->i", n[on_floor], radial[on_floor]) < -0.999)
    # every normal points into the channel: a step along it from the centroid stays inside
    inside = c + 1e-4 * n
    rho_i = np.hypot(inside[:, 0], inside[:, 2])
    ok = (rho_i < R) & (rho_i > R - H) & (np.abs(inside[:, 1]) < W / 2) & (inside[:, 0] > 0)
    assert np.all(ok)
    # end wall: the vertical plate x = 0 across the section, normal +x
    end = np.all(np.isclose(v[m.triangles][:, :, 0], 0.0), axis=1)
    assert end.sum() == 2 and np.allclose(n[end], [1, 0, 0])
    # the same plate as a separate wall
    e = arc_channel_end_wall("plate", "steel", R, 0.0, W, H)
    assert mesh_area(e) == pytest.approx(W * H)
    assert np.allclose(triangle_normals(e.vertices_m, e.triangles), [1, 0, 0])
    assert np.allclose(e.vertices_m[:, 0], 0) and e.vertices_m[:, 2].min() == pytest.approx(-R)


def test_arc_channel_semicircle_is_symmetric_and_closed_at_both_ends():
    m = arc_channel_mesh("pipe", "steel", 0.2, -90, 90, 0.014, 0.008, end_wall="both", n_segments=36)
    v = m.vertices_m
    assert np.allclose(np.sort(v[:, 0]), np.sort(-v[:, 0]), atol=1e-12)
    edges = {tuple(e) for e in _directed_edges(m.triangles)}
    assert all((b, a) in edges for a, b in edges)  # closed, consistently wound
    assert _signed_volume(m) < 0  # normals inward
    vol = math.pi * (0.2**2 - 0.192**2) / 2 * 0.014  # half an annulus times the width
    assert -_signed_volume(m) == pytest.approx(vol, rel=2e-3)


@pytest.mark.parametrize("beta_deg", [20.0, 30.0, 45.0])
def test_incline_with_sharp_corner(beta_deg):
    m = incline_with_plate_mesh("slope", "steel", beta_deg, 0.15, 0.3, 0.05)
    b = math.radians(beta_deg)
    assert mesh_area(m) == pytest.approx((0.15 + 0.3) * 0.05, rel=1e-12)
    n = triangle_normals(m.vertices_m, m.triangles)
    assert np.all(n[:, 2] > 0)
    incline = m.vertices_m[m.triangles].mean(1)[:, 0] < 0
    np.testing.assert_allclose(n[incline], [[math.sin(b), 0, math.cos(b)]] * incline.sum(), atol=1e-12)
    np.testing.assert_allclose(n[~incline], [[0, 0, 1]] * (~incline).sum(), atol=1e-12)
    p, nn = incline_point(beta_deg, 0.15)
    assert np.any(np.all(np.isclose(m.vertices_m, p + [0, 0.025, 0]), axis=1))  # top edge
    assert np.any(np.all(np.isclose(m.vertices_m, [0, -0.025, 0]), axis=1))  # virtual corner


def test_incline_fillet_is_tangent_to_both_surfaces():
    beta, rho, nf = math.radians(30.0), 0.05, 24
    m = incline_with_plate_mesh("slope", "steel", 30.0, 0.15, 0.3, 0.05, fillet_radius=rho, n_fillet=nf)
    prof = m.vertices_m[m.vertices_m[:, 1] < 0][:, [0, 2]]  # profile points in x-z, in order
    d = rho * math.tan(beta / 2)
    # arc points on the circle of centre (d, rho), from the incline to the plate tangent point
    arc = prof[1:-1]
    assert len(arc) == nf + 1
    np.testing.assert_allclose(np.hypot(arc[:, 0] - d, arc[:, 1] - rho), rho, rtol=1e-12)
    np.testing.assert_allclose(arc[0], [-d * math.cos(beta), d * math.sin(beta)], atol=1e-12)
    np.testing.assert_allclose(arc[-1], [d, 0.0], atol=1e-12)
    # tangent continuity: the slope turns by beta / nf between fillet facets and by half of
    # that from the incline onto the first facet and from the last facet onto the plate
    seg = np.diff(prof, axis=0)
    angle = np.arctan2(seg[:, 1], seg[:, 0])
    turns = np.diff(angle)
    np.testing.assert_allclose(turns[0], beta / (2 * nf), rtol=1e-9)
    np.testing.assert_allclose(turns[-1], beta / (2 * nf), rtol=1e-9)
    np.testing.assert_allclose(turns[1:-1], beta / nf, rtol=1e-9)
    assert angle[0] == pytest.approx(-beta) and angle[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(triangle_normals(m.vertices_m, m.triangles)[:, 2] > 0)
    with pytest.raises(SceneError, match="fillet_radius"):
        incline_with_plate_mesh("slope", "steel", 30.0, 0.01, 0.3, 0.05, fillet_radius=0.1)


def test_wall_to_mesh_and_transforms():
    plane = PlaneWall("floor", "steel", (0, 0, 0.1), (0, 0, 2))
    pm = wall_to_mesh(plane, size_m=0.4)
    assert pm.name == "floor" and mesh_area(pm) == pytest.approx(0.16)
    assert np.allclose(triangle_normals(pm.vertices_m, pm.triangles), [0, 0, 1])
    assert np.allclose(pm.vertices_m.mean(0), [0, 0, 0.1])
    rect = RectangleWall("r", "steel", (0, 0, 0), (0.2, 0, 0), (0, 0.1, 0))
    assert mesh_area(wall_to_mesh(rect)) == pytest.approx(0.02)
    cyl = CylinderWall("tube", "steel", (0, 0, 0), (0, 0, 1), 0.05, 0.065)
    assert len(wall_to_mesh(cyl, n_segments=32).triangles) == 64
    mesh = rectangle_mesh("m", "steel", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    assert wall_to_mesh(mesh) is mesh
    rot = mesh_rotated(mesh, (1, 0, 0), (0, 0, 1), math.pi / 2)
    np.testing.assert_allclose(rot.vertices_m, [[1, -1, 0], [0, -1, 0], [1, 0, 0], [0, 0, 0]], atol=1e-12)
    assert rot.name == "m" and np.array_equal(rot.triangles, mesh.triangles)
    tr = mesh_translated(mesh, (0, 0, 0.5))
    np.testing.assert_allclose(tr.vertices_m[:, 2], 0.5)


# --------------------------------------------------------------------------------------
# distances to walls
# --------------------------------------------------------------------------------------


def test_distance_to_plane_is_signed():
    plane = PlaneWall("p", "steel", (0, 0, 1), (0, 0, 5))
    d = distance_to_wall(np.array([[3, 4, 1.5], [0, 0, 0.2], [9, 9, 1.0]]), plane)
    np.testing.assert_allclose(d, [0.5, -0.8, 0.0])


def test_distance_to_rectangle_and_mesh_by_region():
    rect = RectangleWall("r", "steel", (0, 0, 0), (2, 0, 0), (0, 1, 0))
    pts = np.array([
        [1.0, 0.5, 0.3],    # above the face
        [1.0, 0.5, -0.3],   # below the face (two-sided)
        [3.0, 0.5, 0.0],    # beyond the +x edge
        [3.0, 2.0, 1.0],    # beyond the corner (2, 1, 0)
        [-1.0, -1.0, 0.0],  # beyond the corner (0, 0, 0)
    ])
    np.testing.assert_allclose(distance_to_wall(pts, rect), [0.3, 0.3, 1.0, math.sqrt(3.0), math.sqrt(2.0)])
    tri = MeshWall("t", "steel", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    pts = np.array([[0.2, 0.2, 1.0], [1.0, 1.0, 0.0], [-1.0, 0.5, 0.0], [2.0, -1.0, 0.0], [0.5, -2.0, 2.0]])
    expected = [1.0, math.sqrt(0.5), 1.0, math.sqrt(2.0), math.sqrt(8.0)]
    np.testing.assert_allclose(distance_to_wall(pts, tri), expected)


def test_point_triangle_distance_matches_dense_sampling():
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=(3, 3))
    u, v = np.meshgrid(np.linspace(0, 1, 401), np.linspace(0, 1, 401))
    keep = u + v <= 1
    samples = a + u[keep, None] * (b - a) + v[keep, None] * (c - a)
    pts = rng.normal(scale=2.0, size=(40, 3))
    exact = point_triangle_distance(pts[:, None, :], a, b, c)[:, 0]
    brute = np.min(np.linalg.norm(pts[:, None, :] - samples[None], axis=2), axis=1)
    spacing = max(np.linalg.norm(b - a), np.linalg.norm(c - a)) / 400
    assert np.all(exact <= brute + 1e-12) and np.all(brute - exact <= spacing)


def test_distance_to_cylinder_surface():
    cyl = CylinderWall("tube", "steel", (0, 0, 0), (0, 0, 2), 0.05, 0.1)
    pts = np.array([[0, 0, 0.05], [0.08, 0, 0.05], [0.05, 0, 0.13], [0.01, 0, -0.03], [0.0, 0.05, 0.1]])
    np.testing.assert_allclose(distance_to_wall(pts, cyl), [0.05, 0.03, 0.03, 0.05, 0.0], atol=1e-15)


# --------------------------------------------------------------------------------------
# random fills
# --------------------------------------------------------------------------------------

TALL = CylinderRegion((0.0, 0.0), 0.048, 0.0, 0.25)
LIFT_WALLS = [CylinderWall("tube", "steel", (0, 0, 0), (0, 0, 1), 0.050, 0.30),
              disc_mesh("base", "steel", (0, 0, 0), (0, 0, 1), 0.050)]


def _spheres(scene, bodies):
    t = scene.templates["straw"]
    pos = np.array([b.position_m for b in bodies])
    quat = np.array([b.quaternion for b in bodies])
    s = body_spheres(t, pos, quat)
    return s.reshape(-1, 3), np.tile(t.radii_m, len(bodies)), np.repeat(np.arange(len(bodies)), t.n_spheres)


def test_fill_of_1000_straws_is_valid_reproducible_and_fast():
    scene = _scene(walls=LIFT_WALLS, fills=[Fill("straw", 1000, TALL, seed=7)])
    t0 = time.perf_counter()
    bodies = realize_bodies(scene)
    elapsed = time.perf_counter() - t0
    assert len(bodies) == 1000 and elapsed < 2.0, elapsed
    c, r, owner = _spheres(scene, bodies)
    assert len(c) == 5000
    # no two spheres of different bodies overlap (pairs closer than 2 diameters checked)
    pairs = cKDTree(c).query_pairs(4 * r.max(), output_type="ndarray")
    pairs = pairs[owner[pairs[:, 0]] != owner[pairs[:, 1]]]
    gap = np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1) - r[pairs[:, 0]] - r[pairs[:, 1]]
    assert len(pairs) > 0 and gap.min() >= 0.0
    # every sphere fully inside the region and clear of the walls
    assert np.all(np.hypot(c[:, 0], c[:, 1]) + r <= 0.048 + 1e-15)
    assert np.all(c[:, 2] - r >= 0.0) and np.all(c[:, 2] + r <= 0.25)
    for w in LIFT_WALLS:
        assert np.all(distance_to_wall(c, w) > r)
    # orientations are unit quaternions, body axes spread over all directions
    q = np.array([b.quaternion for b in bodies])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-12)
    axis = body_spheres(scene.templates["straw"], np.zeros((1000, 3)), q)[:, -1]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    assert np.abs(axis.mean(0)).max() < 0.1 and np.mean(axis[:, 2] ** 2) == pytest.approx(1 / 3, abs=0.05)
    # the same scene gives the same bodies; another seed gives others
    assert realize_bodies(scene) == bodies
    other = realize_bodies(_scene(walls=LIFT_WALLS, fills=[Fill("straw", 1000, TALL, seed=8)]))
    assert other != bodies and other[0].position_m != bodies[0].position_m


def test_fill_avoids_explicit_bodies_and_keeps_them_first():
    explicit = [Body("straw", (0.0, 0.0, 0.01 * k + 0.005)) for k in range(5)]
    region = BoxRegion((-0.02, -0.02, 0.0), (0.02, 0.02, 0.06))
    scene = _scene(bodies=explicit, fills=[Fill("straw", 60, region, seed=1), Fill("straw", 30, region, seed=2)])
    bodies = realize_bodies(scene)
    assert bodies[:5] == explicit and len(bodies) == 95
    c, r, owner = _spheres(scene, bodies)
    pairs = cKDTree(c).query_pairs(4 * r.max(), output_type="ndarray")
    pairs = pairs[owner[pairs[:, 0]] != owner[pairs[:, 1]]]
    gap = np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1) - r[pairs[:, 0]] - r[pairs[:, 1]]
    assert len(pairs) > 0 and gap.min() >= 0.0
    assert np.all(c[5 * 5:] - r[5 * 5:, None] >= region.lo_m) and np.all(c[25:] + r[25:, None] <= region.hi_m)


def test_fill_in_a_box_mesh_keeps_clear_of_its_walls():
    walls = list(box_walls("bin", "steel", (0, 0, 0), (0.06, 0.04, 0.05)).values())
    scene = _scene(walls=walls, fills=[Fill("straw", 60, BoxRegion((0, 0, 0), (0.06, 0.04, 0.05)), seed=3)])
    bodies = realize_bodies(scene)
    c, r, _ = _spheres(scene, bodies)
    for w in walls:
        assert np.all(distance_to_wall(c, w) > r)


def test_overfull_fill_reports_how_many_fitted():
    region = BoxRegion((0, 0, 0), (0.02, 0.02, 0.02))
    t = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    with pytest.raises(SceneError, match=r"only \d+ of 500 bodies fitted.*larger"):
        realize_fill(Fill("straw", 500, region, seed=0, max_attempts=2000), t)
    with pytest.raises(SceneError, match="narrower than the body"):
        realize_fill(Fill("straw", 1, BoxRegion((0, 0, 0), (0.004, 0.1, 0.1))), t)
    with pytest.raises(SceneError, match="'count'"):
        realize_fill(Fill("straw", -1, region), t)


def test_random_quaternions_are_uniform():
    q = random_quaternions(np.random.default_rng(0), 20000)
    assert np.all(q[:, 0] >= 0)
    # for a uniform rotation the squared components of q each average 1/4
    np.testing.assert_allclose(np.mean(q**2, axis=0), 0.25, atol=0.01)


# --------------------------------------------------------------------------------------
# VTK output
# --------------------------------------------------------------------------------------


def _frame(k):
    rng = np.random.default_rng(k)
    centres = rng.random((10, 3))
    return centres, np.full(10, 0.00275), np.repeat(np.arange(2), 5), rng.normal(size=(2, 3))


def test_vtk_xml_series_with_pvd_collections(tmp_path):
    scene = _scene(walls=[PlaneWall("floor", "steel", (0, 0, 0), (0, 0, 1))] + LIFT_WALLS)
    w = VtkSeriesWriter(tmp_path / "vtk", scene)
    times = [0.0, 0.01, 0.02]
    moved = mesh_translated(LIFT_WALLS[1], (0, 0, 0.01))
    for k, t in enumerate(times):
        c, r, b, v = _frame(k)
        meshes = None if k == 0 else [("base", moved.vertices_m, moved.triangles)]
        w.write(k, t, c, r, b, v, meshes)
    w.close()
    d = tmp_path / "vtk"
    p = read_vtk_polydata(d / "particles_00001.vtp")
    c, r, b, v = _frame(1)
    assert p["n_points"] == 10 and len(p["cells"]) == 10
    np.testing.assert_allclose(p["points"], c, rtol=1e-8)
    np.testing.assert_allclose(p["point_data"]["radius"], r)
    np.testing.assert_array_equal(p["point_data"]["body_id"], b)
    np.testing.assert_allclose(p["point_data"]["velocity"], v[b], rtol=1e-8)
    walls0 = read_vtk_polydata(d / "walls_00000.vtp")
    assert set(walls0["cell_data"]["wall_id"]) == {0, 1, 2}  # floor patch, tube, base disc
    walls1 = read_vtk_polydata(d / "walls_00001.vtp")
    assert set(walls1["cell_data"]["wall_id"]) == {2} and len(walls1["cells"]) == 64
    assert (d / "wall_ids.csv").read_text().splitlines() == ["wall_id,name", "0,floor", "1,tube", "2,base"]
    for name in ("particles.pvd", "walls.pvd"):
        root = ET.parse(d / name).getroot()
        assert root.get("type") == "Collection"
        sets = root.findall("Collection/DataSet")
        assert [float(s.get("timestep")) for s in sets] == times
        assert all((d / s.get("file")).exists() for s in sets)


def test_vtk_legacy_series_header_and_point_count(tmp_path):
    scene = _scene(walls=LIFT_WALLS)
    with VtkSeriesWriter(tmp_path, scene, file_format="vtk") as w:
        for k in range(2):
            w.write(k, 0.005 * k, *_frame(k))
        w.write(2, 0.01, np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), np.zeros((0, 3)))
    lines = (tmp_path / "particles_00000.vtk").read_text().splitlines()
    assert lines[0] == "# vtk DataFile Version 3.0" and lines[2] == "ASCII" and lines[3] == "DATASET POLYDATA"
    assert lines[4] == "POINTS 10 double"
    p = read_vtk_polydata(tmp_path / "particles_00001.vtk")
    assert p["n_points"] == 10 and p["title"].startswith("doe-straw particles t=0.005")
    np.testing.assert_array_equal(p["point_data"]["body_id"], _frame(1)[2])
    assert read_vtk_polydata(tmp_path / "particles_00002.vtk")["n_points"] == 0
    wl = read_vtk_polydata(tmp_path / "walls_00000.vtk")
    assert len(wl["cells"]) == 128 + 64 and set(wl["cell_data"]["wall_id"]) == {0, 1}
    series = json.loads((tmp_path / "particles.vtk.series").read_text())
    assert [f["time"] for f in series["files"]] == [0.0, 0.005, 0.01]
    assert not (tmp_path / "particles.pvd").exists()
