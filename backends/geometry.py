"""Triangle-mesh builders for the steel geometry of the virtual tests.

Every builder returns a :class:`backends.scene.MeshWall` in SI metres.  Walls are two-sided
for contact, but every builder still winds its triangles consistently so that the normal
``(v1 - v0) x (v2 - v0)`` points to the **particle side** (into a box, into a channel, up
from an incline, towards the axis of a tube unless ``inward=False``).  Renderers and
backends that need a one-sided mesh can rely on that.

Conventions of the test geometries
----------------------------------
Arc channel (:func:`arc_channel_mesh`)
    The channel lies in the x-z plane around the y axis through the origin.  A point at
    *position angle* ``theta`` and distance ``rho`` from the y axis is
    ``(rho sin theta, y, -rho cos theta)``: ``theta = 0`` is the lowest point, positive
    angles go towards +x.  ``radius`` is the radius of the **floor**, the outer curved
    surface the particle slides on, so the lowest floor point is ``(0, 0, -radius)``; the
    inner cover is at ``radius - height`` and the side walls at ``y = +-width/2``.  The
    quarter pipe of the straw-steel twin is ``angle_start_deg=0, angle_end_deg=90,
    end_wall="start"``; the semicircle of the straw-straw twin is ``-90 .. 90``.
Incline with plate (:func:`incline_with_plate_mesh`)
    The incline comes down from ``x < 0`` in the +x direction and meets the horizontal
    plate ``z = 0`` at the *virtual corner* ``x = 0``; the incline's top edge is at
    ``(-L cos beta, L sin beta)``, the plate ends at ``x = plate_length``; both span
    ``y = +-width/2``.  A fillet of radius ``rho`` replaces the corner by a circular arc
    tangent to both surfaces at distance ``rho tan(beta/2)`` from the virtual corner
    (centre ``(rho tan(beta/2), 0, rho)``), so the outer edges and the distances measured
    from the virtual corner are the same with and without fillet.

Curved surfaces are polygons whose vertices lie on the true surface (inscribed facets).
"""

from __future__ import annotations

import math
from typing import Iterable, Literal

import numpy as np

from straw_errors import SceneError

from . import detmath
from .scene import CylinderWall, MeshWall, PlaneWall, RectangleWall

__all__ = [
    "BOX_SIDES",
    "rectangle_mesh",
    "box_mesh",
    "box_walls",
    "disc_mesh",
    "tube_mesh",
    "arc_channel_mesh",
    "arc_channel_end_wall",
    "incline_with_plate_mesh",
    "incline_point",
    "wall_to_mesh",
    "mesh_rotated",
    "mesh_translated",
    "merge_meshes",
    "triangle_normals",
    "mesh_area",
    "rotation_matrix",
]

BOX_SIDES = ("bottom", "top", "xmin", "xmax", "ymin", "ymax")


# --------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------


def _vec3(value, arg: str, func: str) -> np.ndarray:
    try:
        v = np.asarray(value, float).reshape(-1)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise SceneError(f"The '{arg}' parameter of {func} must be 3 finite numbers (x, y, z), m. Got {value!r} instead.")
    return v


def _unit(value, arg: str, func: str) -> np.ndarray:
    v = _vec3(value, arg, func)
    n = detmath.norm3(v)
    if n == 0:
        raise SceneError(f"The '{arg}' parameter of {func} must be a non-zero vector. Got {value!r} instead.")
    return v / n


def _positive(value, arg: str, func: str, unit: str = "m") -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and x > 0):
        raise SceneError(f"The '{arg}' parameter of {func} must be a positive number, {unit}. Got {value!r} instead.")
    return x


def _count(value, arg: str, func: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise SceneError(f"The '{arg}' parameter of {func} must be an int >= {minimum}. Got {value!r} instead.")
    return int(value)


def _basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic unit vectors ``e1, e2`` with ``e1 x e2 = normal`` (normal a unit vector)."""
    helper = np.zeros(3)
    helper[int(np.argmin(np.abs(normal)))] = 1.0
    e1 = np.cross(helper, normal)
    e1 /= detmath.norm3(e1)
    e2 = np.cross(normal, e1)
    return e1, e2


def _grid_triangles(n_a: int, n_b: int, closed_a: bool = False) -> np.ndarray:
    """Triangles of a structured (n_a+1) x (n_b+1) vertex grid, vertex id ``i * (n_b+1) + j``.

    Each cell (i, j) -> (i+1, j) -> (i+1, j+1) -> (i, j+1) gives two triangles wound in
    that order.  With ``closed_a`` the grid has ``n_a`` rows and row ``n_a`` is row 0.
    """
    rows = n_a if closed_a else n_a + 1
    i, j = np.meshgrid(np.arange(n_a), np.arange(n_b), indexing="ij")
    i, j = i.ravel(), j.ravel()
    i1 = (i + 1) % rows
    a = i * (n_b + 1) + j
    b = i1 * (n_b + 1) + j
    c = i1 * (n_b + 1) + j + 1
    d = i * (n_b + 1) + j + 1
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


def triangle_normals(vertices, triangles) -> np.ndarray:
    """Unit normals ``(v1 - v0) x (v2 - v0)`` of the triangles, array of shape (n_triangles, 3)."""
    p = np.asarray(vertices, float)[np.asarray(triangles, np.int64)]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = detmath.row_norms(n)[:, None]
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def mesh_area(mesh: MeshWall) -> float:
    """Total area of a mesh, m^2."""
    p = mesh.vertices_m[mesh.triangles]
    return float(0.5 * math.fsum(detmath.row_norms(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])).tolist()))


def rotation_matrix(axis, angle_rad: float) -> np.ndarray:
    """Matrix (3, 3) of the right-handed rotation by ``angle_rad`` about ``axis`` (Rodrigues)."""
    k = _unit(axis, "axis", "rotation_matrix")
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = float(angle_rad)
    return np.eye(3) + detmath.sin(a) * kx + (1 - detmath.cos(a)) * detmath.matmul3(kx, kx)


def merge_meshes(name: str, material: str, meshes: Iterable[MeshWall]) -> MeshWall:
    """One mesh holding the triangles of several (vertices are not merged)."""
    verts, tris, offset = [], [], 0
    for m in meshes:
        verts.append(m.vertices_m)
        tris.append(m.triangles + offset)
        offset += len(m.vertices_m)
    if not verts:
        raise SceneError("merge_meshes: the 'meshes' parameter must hold at least one MeshWall. Got none.")
    return MeshWall(name, material, np.vstack(verts), np.vstack(tris))


def _weld(vertices: np.ndarray, triangles: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    from .stl import merge_vertices

    v, index = merge_vertices(vertices, tol)
    return v, index[triangles]


# --------------------------------------------------------------------------------------
# flat pieces
# --------------------------------------------------------------------------------------


def rectangle_mesh(name: str, material: str, origin, edge_u, edge_v, n_u: int = 1, n_v: int = 1) -> MeshWall:
    """A flat parallelogram ``origin + a edge_u + b edge_v`` (a, b in [0, 1]).

    Parameters
    ----------
    name, material : str
    origin : (3,) array-like, m
        One corner.
    edge_u, edge_v : (3,) array-like, m
        The two edges from that corner; must not be parallel.  The normal of every
        triangle is along ``edge_u x edge_v``.
    n_u, n_v : int
        Cells along each edge (``2 n_u n_v`` triangles, ``(n_u+1)(n_v+1)`` vertices).

    Returns
    -------
    MeshWall
        Area ``|edge_u x edge_v|``.
    """
    f = "rectangle_mesh"
    o = _vec3(origin, "origin", f)
    u = _vec3(edge_u, "edge_u", f)
    v = _vec3(edge_v, "edge_v", f)
    n_u = _count(n_u, "n_u", f)
    n_v = _count(n_v, "n_v", f)
    cross = detmath.norm3(np.cross(u, v))
    if not cross > 1e-12 * max(detmath.norm3(u) ** 2, detmath.norm3(v) ** 2, 1e-300):
        raise SceneError(f"The 'edge_u' and 'edge_v' parameters of {f} must be non-zero and not parallel. "
                         f"Got {tuple(u)} and {tuple(v)} instead.")
    a, b = np.meshgrid(np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1), indexing="ij")
    verts = o + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    return MeshWall(name, material, verts, _grid_triangles(n_u, n_v))


def _box_bounds(lo, hi, func: str) -> tuple[np.ndarray, np.ndarray]:
    lo = _vec3(lo, "lo", func)
    hi = _vec3(hi, "hi", func)
    if not np.all(hi > lo):
        raise SceneError(f"The 'hi' parameter of {func} must exceed 'lo' on every axis. Got lo={tuple(lo)}, "
                         f"hi={tuple(hi)} instead.")
    return lo, hi


def _box_side(side: str, name: str, material: str, lo: np.ndarray, hi: np.ndarray) -> MeshWall:
    dx, dy, dz = hi - lo
    ex, ey, ez = np.array([dx, 0, 0]), np.array([0, dy, 0]), np.array([0, 0, dz])
    # (origin, edge_u, edge_v) with edge_u x edge_v pointing into the box
    spec = {
        "bottom": (lo, ex, ey),
        "top": (lo + ez, ey, ex),
        "xmin": (lo, ey, ez),
        "xmax": (lo + ex, ez, ey),
        "ymin": (lo, ez, ex),
        "ymax": (lo + ey, ex, ez),
    }[side]
    return rectangle_mesh(name, material, *spec)


def _box_sides(lo, hi, open_top: bool, omit, func: str) -> list[str]:
    omit = (omit,) if isinstance(omit, str) else tuple(omit)
    bad = [s for s in omit if s not in BOX_SIDES]
    if bad:
        raise SceneError(f"The 'omit' parameter of {func} must name sides among {BOX_SIDES}. Got {bad!r} instead.")
    sides = [s for s in BOX_SIDES if s not in omit and not (open_top and s == "top")]
    if not sides:
        raise SceneError(f"{func}: 'open_top' and 'omit' leave no side of the box (omit={omit!r}).")
    return sides


def box_mesh(name: str, material: str, lo, hi, open_top: bool = True, omit: Iterable[str] = ()) -> MeshWall:
    """An axis-aligned box as one mesh, normals pointing into the box.

    Parameters
    ----------
    name, material : str
    lo, hi : (3,) array-like, m
        Opposite corners, ``hi > lo`` on every axis.
    open_top : bool
        Leave out the ``"top"`` side (z = hi[2]).
    omit : iterable of str
        Further sides to leave out, among ``BOX_SIDES``: ``"bottom"`` (z = lo),
        ``"top"`` (z = hi), ``"xmin"``, ``"xmax"``, ``"ymin"``, ``"ymax"``.

    Returns
    -------
    MeshWall
        Two triangles per side, corner vertices shared between sides (a closed box,
        ``open_top=False`` and nothing omitted, is a closed, consistently wound surface).
    """
    f = "box_mesh"
    lo, hi = _box_bounds(lo, hi, f)
    sides = _box_sides(lo, hi, open_top, omit, f)
    parts = [_box_side(s, s, material, lo, hi) for s in sides]
    m = merge_meshes(name, material, parts)
    v, t = _weld(m.vertices_m, m.triangles, 1e-12 * float(np.max(hi - lo)))
    return MeshWall(name, material, v, t)


def box_walls(prefix: str, material: str, lo, hi, open_top: bool = True,
              omit: Iterable[str] = ()) -> dict[str, MeshWall]:
    """An axis-aligned box as one wall per side, so that a side can move on its own.

    Same geometry as :func:`box_mesh`; the wall of side ``s`` is named ``f"{prefix}_{s}"``.

    Returns
    -------
    dict of side name -> MeshWall
        In the order of ``BOX_SIDES``.
    """
    f = "box_walls"
    lo, hi = _box_bounds(lo, hi, f)
    sides = _box_sides(lo, hi, open_top, omit, f)
    return {s: _box_side(s, f"{prefix}_{s}", material, lo, hi) for s in sides}


# --------------------------------------------------------------------------------------
# round pieces
# --------------------------------------------------------------------------------------


def disc_mesh(name: str, material: str, centre, normal, radius: float, n_segments: int = 64) -> MeshWall:
    """A flat disc as a fan of triangles around its centre.

    Parameters
    ----------
    centre : (3,) array-like, m
    normal : (3,) array-like
        Normal of every triangle (need not be unit).
    radius : float, m
        Rim vertices lie on this radius (inscribed polygon: area
        ``n/2 R^2 sin(2 pi/n)``, 0.16 % short of ``pi R^2`` for n = 64).
    n_segments : int, >= 3

    Returns
    -------
    MeshWall
        ``n_segments + 1`` vertices (the centre first), ``n_segments`` triangles.
    """
    f = "disc_mesh"
    c = _vec3(centre, "centre", f)
    n = _unit(normal, "normal", f)
    r = _positive(radius, "radius", f)
    ns = _count(n_segments, "n_segments", f, 3)
    e1, e2 = _basis(n)
    phi = 2 * np.pi * np.arange(ns) / ns
    rim = c + r * (detmath.cos_array(phi)[:, None] * e1 + detmath.sin_array(phi)[:, None] * e2)
    k = np.arange(ns)
    tris = np.stack([np.zeros(ns, np.int64), 1 + k, 1 + (k + 1) % ns], 1)
    return MeshWall(name, material, np.vstack([c, rim]), tris)


def tube_mesh(name: str, material: str, base, axis, radius: float, length: float, n_segments: int = 64,
              n_axial: int = 1, inward: bool = True) -> MeshWall:
    """The curved surface of a finite cylinder (open at both ends).

    Parameters
    ----------
    base : (3,) array-like, m
        Centre of the first rim.
    axis : (3,) array-like
        Direction of the axis (need not be unit).
    radius, length : float, m
    n_segments : int, >= 3
        Facets around the circumference; vertices lie on ``radius`` (inscribed polygon,
        facet centres ``radius (1 - cos(pi/n))`` inside it: 0.06 mm for R = 50 mm, n = 64).
    n_axial : int
        Facets along the axis.
    inward : bool
        Normals towards the axis (particles inside the tube, the default) or away from it.

    Returns
    -------
    MeshWall
        ``n_segments (n_axial + 1)`` vertices, ``2 n_segments n_axial`` triangles.
    """
    f = "tube_mesh"
    b = _vec3(base, "base", f)
    a = _unit(axis, "axis", f)
    r = _positive(radius, "radius", f)
    length = _positive(length, "length", f)
    ns = _count(n_segments, "n_segments", f, 3)
    na = _count(n_axial, "n_axial", f)
    e1, e2 = _basis(a)
    phi = 2 * np.pi * np.arange(ns) / ns
    s = np.linspace(0, length, na + 1)
    # vertex (k, j): around index k (rows), axial index j (columns)
    ring = r * (detmath.cos_array(phi)[:, None] * e1 + detmath.sin_array(phi)[:, None] * e2)  # (ns, 3)
    verts = (b + ring[:, None, :] + s[None, :, None] * a).reshape(-1, 3)
    tris = _grid_triangles(ns, na, closed_a=True)  # normal = tangent x axis = outward
    if inward:
        tris = tris[:, ::-1].copy()
    return MeshWall(name, material, verts, tris)


def _arc_point(rho, theta, y) -> np.ndarray:
    rho, theta, y = np.broadcast_arrays(np.asarray(rho, float), np.asarray(theta, float), np.asarray(y, float))
    return np.stack([rho * detmath.sin_array(theta), y, -rho * detmath.cos_array(theta)], -1)


def _check_arc(radius, width, height, func):
    r = _positive(radius, "radius", func)
    w = _positive(width, "width", func)
    h = _positive(height, "height", func)
    if not h < r:
        raise SceneError(f"The 'height' parameter of {func} must be smaller than 'radius' ({r} m). Got {height!r} instead.")
    return r, w, h


def arc_channel_end_wall(name: str, material: str, radius: float, angle_deg: float, width: float,
                         height: float, toward: Literal["increasing", "decreasing"] = "increasing") -> MeshWall:
    """The flat end wall closing an arc channel at position angle ``angle_deg``.

    A rectangle in the radial plane at ``angle_deg`` (see the module conventions) spanning
    ``rho`` in ``[radius - height, radius]`` and ``y`` in ``+-width/2``.  Its normal points
    along the channel towards increasing angles (``toward="increasing"``, an end wall at
    the start of the channel) or decreasing ones.  At ``angle_deg = 0`` it is the vertical
    plate ``x = 0`` of the straw-steel collision twin.
    """
    f = "arc_channel_end_wall"
    r, w, h = _check_arc(radius, width, height, f)
    if toward not in ("increasing", "decreasing"):
        raise SceneError(f"The 'toward' parameter of {f} must be 'increasing' or 'decreasing'. Got {toward!r} instead.")
    th = math.radians(float(angle_deg))
    o = _arc_point(r - h, th, -0.5 * w)
    radial = np.array([detmath.sin(th), 0.0, -detmath.cos(th)]) * h
    across = np.array([0.0, w, 0.0])
    # radial x across = h w (sin, 0, -cos) x (0, 1, 0) = h w (cos, 0, sin): the +theta direction
    if toward == "increasing":
        return rectangle_mesh(name, material, o, radial, across)
    return rectangle_mesh(name, material, o, across, radial)


def arc_channel_mesh(name: str, material: str, radius: float, angle_start_deg: float, angle_end_deg: float,
                     width: float, height: float, n_segments: int | None = None,
                     end_wall: Literal["start", "end", "both"] | None = None,
                     cover: bool = True) -> MeshWall:
    """A closed channel of rectangular section whose floor is a circular arc (a bent pipe).

    See the module docstring for the frame: position angle ``theta`` from the lowest point
    towards +x, point ``(rho sin theta, y, -rho cos theta)``.

    Parameters
    ----------
    radius : float, m
        Radius of the floor, the outer curved surface the particle slides on (lowest
        floor point ``(0, 0, -radius)``).  200 mm in the BRIEF's twins.
    angle_start_deg, angle_end_deg : float, deg
        Extent of the channel, ``angle_start_deg < angle_end_deg <= angle_start_deg + 360``.
        Quarter pipe: ``0, 90``; semicircle: ``-90, 90``.
    width : float, m
        Inner width along y (side walls at ``y = +-width/2``); 14 mm in the BRIEF.
    height : float, m
        Radial inner height (cover at ``radius - height``); 8 mm in the BRIEF.
    n_segments : int, optional
        Facets along the arc; default one per degree (at least 4).  Floor vertices lie
        on ``radius``; facet centres are ``radius (1 - cos(dtheta/2))`` inside it
        (0.008 mm for 200 mm and 1 deg).
    end_wall : {"start", "end", "both"} or None
        Close the channel with a flat radial wall at its start angle, end angle or both
        (see :func:`arc_channel_end_wall`, which builds one as a separate wall, e.g. to
        record its force).
    cover : bool
        Include the inner cover (``rho = radius - height``).

    Returns
    -------
    MeshWall
        Floor, two side walls, cover and end walls; vertices shared along the edges where
        faces meet; every normal points into the channel.
    """
    f = "arc_channel_mesh"
    r, w, h = _check_arc(radius, width, height, f)
    a0, a1 = float(angle_start_deg), float(angle_end_deg)
    if not (math.isfinite(a0) and math.isfinite(a1) and a0 < a1 <= a0 + 360.0):
        raise SceneError(f"The 'angle_start_deg' and 'angle_end_deg' parameters of {f} must satisfy "
                         f"start < end <= start + 360. Got {angle_start_deg!r} and {angle_end_deg!r} instead.")
    if n_segments is None:
        n_segments = max(4, int(math.ceil(a1 - a0 - 1e-9)))
    ns = _count(n_segments, "n_segments", f)
    if end_wall not in (None, "start", "end", "both"):
        raise SceneError(f"The 'end_wall' parameter of {f} must be None, 'start', 'end' or 'both'. "
                         f"Got {end_wall!r} instead.")
    theta = np.radians(np.linspace(a0, a1, ns + 1))
    # section corners, walked so that consecutive corners bound one face:
    # 0 floor -y, 1 floor +y, 2 cover +y, 3 cover -y
    corners = [(r, -0.5 * w), (r, 0.5 * w), (r - h, 0.5 * w), (r - h, -0.5 * w)]
    faces = [(0, 1), (1, 2)] + ([(2, 3)] if cover else []) + [(3, 0)]
    verts = np.stack([_arc_point(rho, theta, y) for rho, y in corners], 1)  # (ns+1, 4, 3)
    vid = lambda i, c: i * 4 + c  # noqa: E731
    i = np.arange(ns)
    tris = []
    for c0, c1 in faces:
        a, b, c, d = vid(i, c0), vid(i + 1, c0), vid(i + 1, c1), vid(i, c1)
        tris += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    verts = verts.reshape(-1, 3)
    tris = np.vstack(tris).astype(np.int64)
    # orient every face triangle towards the centreline (rho = r - h/2, y = 0) of its station
    _orient_towards_centreline(verts, tris, r - 0.5 * h)
    # end walls: (0 -> 1 -> 2) turns as y_hat x (-rho_hat) = +theta_hat, into the channel at the start
    ends = []
    if end_wall in ("start", "both"):
        ends.append([[vid(0, 0), vid(0, 1), vid(0, 2)], [vid(0, 0), vid(0, 2), vid(0, 3)]])
    if end_wall in ("end", "both"):
        ends.append([[vid(ns, 0), vid(ns, 3), vid(ns, 2)], [vid(ns, 0), vid(ns, 2), vid(ns, 1)]])
    if ends:
        tris = np.vstack([tris, np.array(ends, np.int64).reshape(-1, 3)])
    return MeshWall(name, material, verts, tris)


def _orient_towards_centreline(verts: np.ndarray, tris: np.ndarray, rho_c: float) -> None:
    """Flip (in place) triangles whose normal points away from the channel centreline."""
    p = verts[tris]
    centroid = ((p[:, 0] + p[:, 1]) + p[:, 2]) / 3.0
    th = np.array([detmath.atan2(x, -z) for x, z in zip(centroid[:, 0].tolist(), centroid[:, 2].tolist())])
    target = _arc_point(rho_c, th, 0.0)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    to_c = target - centroid
    flip = detmath.dot_rows(n, to_c) < 0
    tris[flip] = tris[flip][:, ::-1]
    return None


def incline_point(incline_deg: float, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit normal of the incline of :func:`incline_with_plate_mesh`.

    Parameters
    ----------
    incline_deg : float, deg
    distance_m : float, m
        Distance up the slope from the virtual corner (x = 0, z = 0).

    Returns
    -------
    point : array (3,), m
        ``(-s cos beta, 0, s sin beta)``.
    normal : array (3,)
        ``(sin beta, 0, cos beta)``, pointing up from the incline.
    """
    b = math.radians(float(incline_deg))
    s = float(distance_m)
    return (np.array([-s * detmath.cos(b), 0.0, s * detmath.sin(b)]),
            np.array([detmath.sin(b), 0.0, detmath.cos(b)]))


def incline_with_plate_mesh(name: str, material: str, incline_deg: float, incline_length: float,
                            plate_length: float, width: float, fillet_radius: float = 0.0,
                            n_fillet: int = 16) -> MeshWall:
    """An incline descending in +x onto a horizontal plate at z = 0 (the slope test).

    See the module docstring for the frame.  The profile in the x-z plane runs from the
    top of the incline ``(-L cos beta, L sin beta)`` down to the virtual corner at the
    origin, then along the plate to ``(plate_length, 0)``; it is extruded over
    ``y = +-width/2``.

    Parameters
    ----------
    incline_deg : float, deg
        Slope angle beta, in (0, 90).
    incline_length, plate_length : float, m
        Lengths of the incline and of the plate measured from the virtual corner.
    width : float, m
        Extent along y.
    fillet_radius : float, m
        0 for a sharp corner (as on the bench); otherwise the corner is replaced by a
        circular arc of this radius tangent to the incline and the plate at distance
        ``fillet_radius tan(beta/2)`` from the virtual corner, which must be shorter
        than both lengths.
    n_fillet : int
        Facets on the fillet; consecutive facets turn by ``beta / n_fillet`` (the first
        and last by half that against the incline and the plate).

    Returns
    -------
    MeshWall
        Every normal has a positive z component (points up, to the particle side).
    """
    f = "incline_with_plate_mesh"
    beta_deg = float(incline_deg)
    if not (0.0 < beta_deg < 90.0):
        raise SceneError(f"The 'incline_deg' parameter of {f} must be in (0, 90) deg. Got {incline_deg!r} instead.")
    li = _positive(incline_length, "incline_length", f)
    lp = _positive(plate_length, "plate_length", f)
    w = _positive(width, "width", f)
    rho = float(fillet_radius)
    if not (math.isfinite(rho) and rho >= 0):
        raise SceneError(f"The 'fillet_radius' parameter of {f} must be a number >= 0, m. Got {fillet_radius!r} instead.")
    nf = _count(n_fillet, "n_fillet", f)
    b = math.radians(beta_deg)
    top = (-li * detmath.cos(b), li * detmath.sin(b))
    if rho == 0:
        profile = [top, (0.0, 0.0), (lp, 0.0)]
    else:
        d = rho * detmath.tan(0.5 * b)
        if not (d < li and d < lp):
            raise SceneError(f"The 'fillet_radius' parameter of {f} ({rho} m) needs tangent points "
                             f"{d:.6g} m from the corner, which must be shorter than incline_length ({li}) "
                             f"and plate_length ({lp}). Use a smaller fillet_radius.")
        cx, cz = d, rho
        # from the incline tangent point (angle pi + ... ) to the plate tangent point (straight below)
        phi = -0.5 * np.pi - b + b * np.arange(nf + 1) / nf
        arc = [(cx + rho * detmath.cos(float(p)), cz + rho * detmath.sin(float(p))) for p in phi]
        profile = [top] + arc + [(lp, 0.0)]
    prof = np.array(profile)
    n = len(prof)
    ys = np.array([-0.5 * w, 0.5 * w])
    verts = np.zeros((n, 2, 3))
    verts[:, :, 0] = prof[:, None, 0]
    verts[:, :, 1] = ys[None, :]
    verts[:, :, 2] = prof[:, None, 1]
    # cell (i -> i+1 along the profile, j -> j+1 across): normal (-dz w, 0, dx w): up for dx > 0
    tris = _grid_triangles(n - 1, 1)
    return MeshWall(name, material, verts.reshape(-1, 3), tris)


# --------------------------------------------------------------------------------------
# conversion and transforms
# --------------------------------------------------------------------------------------


def wall_to_mesh(wall, size_m: float = 1.0, n_segments: int = 64) -> MeshWall:
    """Any scene wall as a triangle mesh (for VTK output and mesh-only backends).

    Parameters
    ----------
    wall : PlaneWall, RectangleWall, CylinderWall or MeshWall
    size_m : float, m
        Side of the square patch that stands for an infinite :class:`PlaneWall`,
        centred at its point, normal as the plane's.
    n_segments : int
        Facets around a :class:`CylinderWall` (normals towards its axis).

    Returns
    -------
    MeshWall
        Same name and material; a MeshWall is returned as it is.
    """
    if isinstance(wall, MeshWall):
        return wall
    if isinstance(wall, RectangleWall):
        return rectangle_mesh(wall.name, wall.material, wall.origin_m, wall.edge_u_m, wall.edge_v_m)
    if isinstance(wall, CylinderWall):
        return tube_mesh(wall.name, wall.material, wall.base_m, wall.axis, wall.radius_m, wall.length_m,
                         n_segments=n_segments)
    if isinstance(wall, PlaneWall):
        s = _positive(size_m, "size_m", "wall_to_mesh")
        n = _unit(wall.normal, "normal", f"wall_to_mesh (plane {wall.name!r})")
        e1, e2 = _basis(n)
        c = _vec3(wall.point_m, "point_m", f"wall_to_mesh (plane {wall.name!r})")
        return rectangle_mesh(wall.name, wall.material, c - 0.5 * s * (e1 + e2), s * e1, s * e2)
    raise SceneError(f"The 'wall' parameter of wall_to_mesh must be a PlaneWall, RectangleWall, CylinderWall "
                     f"or MeshWall. Got {type(wall).__name__} instead.")


def mesh_rotated(mesh: MeshWall, axis_point, axis, angle_rad: float) -> MeshWall:
    """The mesh rotated right-handedly by ``angle_rad`` about the line through ``axis_point``
    (m) along ``axis`` (same name, material and triangles)."""
    p = _vec3(axis_point, "axis_point", "mesh_rotated")
    _unit(axis, "axis", "mesh_rotated")
    rot = rotation_matrix(axis, angle_rad)
    return MeshWall(mesh.name, mesh.material, detmath.rotate_rows(mesh.vertices_m - p, rot) + p, mesh.triangles.copy())


def mesh_translated(mesh: MeshWall, offset) -> MeshWall:
    """The mesh moved by ``offset`` (3,), m (same name, material and triangles)."""
    o = _vec3(offset, "offset", "mesh_translated")
    return MeshWall(mesh.name, mesh.material, mesh.vertices_m + o, mesh.triangles.copy())
