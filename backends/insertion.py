"""Initial poses of the bodies of a scene: explicit bodies, then seeded random fills.

Every backend calls :func:`realize_bodies` so that all of them start from the same poses.
A :class:`~backends.scene.Fill` is realised by random sequential addition:

1. candidates are drawn from ``numpy.random.default_rng(fill.seed)``: a uniformly random
   orientation (uniform unit quaternion, ``w >= 0``) and a uniformly random centre of mass
   in the region (shrunk by a margin no valid pose can use, see :func:`realize_fill`);
2. a candidate is accepted if all its spheres lie inside the region, none touches a wall
   (distance from each sphere centre to each wall surface greater than its radius; on the
   normal side of a plane) and none overlaps a sphere of an earlier body (centre distance at
   least the sum of the radii);
3. after ``fill.max_attempts`` rejected candidates (counted over the whole fill) a
   :class:`~straw_errors.SceneError` says how many bodies fitted.

Candidates are tested in vectorised batches (cKDTree pair searches) but accepted strictly in
draw order, so the result is that of one-by-one sequential addition, and the same scene always
gives the same bodies.  The wall test cannot tell the inside of a two-sided wall from its
outside: the region must lie where the particles belong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from straw_errors import SceneError

from . import detmath

from .scene import (
    Body,
    BoxRegion,
    CylinderRegion,
    CylinderWall,
    Fill,
    MeshWall,
    ParticleTemplate,
    PlaneWall,
    RectangleWall,
    Scene,
)

__all__ = [
    "realize_bodies",
    "realize_fill",
    "body_spheres",
    "distance_to_wall",
    "point_triangle_distance",
    "random_quaternions",
    "quaternions_to_matrices",
]


# --------------------------------------------------------------------------------------
# rotations
# --------------------------------------------------------------------------------------


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniformly distributed unit quaternions (w, x, y, z) with ``w >= 0``, array (n, 4)."""
    q = rng.standard_normal((n, 4))
    q /= detmath.row_norms(q)[:, None]
    q[q[:, 0] < 0] *= -1.0
    return q


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of unit quaternions (n, 4) given as (w, x, y, z)."""
    q = np.asarray(q, float).reshape(-1, 4)
    q = q / detmath.row_norms(q)[:, None]
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def body_spheres(template: ParticleTemplate, positions_m, quaternions) -> np.ndarray:
    """World sphere centres of bodies of one template.

    Parameters
    ----------
    template : ParticleTemplate
    positions_m : array (n_bodies, 3), m
    quaternions : array (n_bodies, 4), (w, x, y, z)

    Returns
    -------
    array (n_bodies, n_spheres, 3), m
    """
    rot = quaternions_to_matrices(quaternions)
    c = np.asarray(template.centres_m, float)
    # rot[n] @ c[s] written out in index order (einsum's summation order depends on the CPU)
    arm = ((rot[:, None, :, 0] * c[None, :, None, 0] + rot[:, None, :, 1] * c[None, :, None, 1])
           + rot[:, None, :, 2] * c[None, :, None, 2])
    return np.asarray(positions_m, float).reshape(-1, 1, 3) + arm


# --------------------------------------------------------------------------------------
# distances to walls
# --------------------------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return detmath.dot_rows(a, b)


def point_triangle_distance(p, a, b, c) -> np.ndarray:
    """Distance from points to triangles, broadcasting over leading axes.

    Closest-point regions after Ericson, *Real-Time Collision Detection* (2005), 5.1.5.

    Parameters
    ----------
    p, a, b, c : arrays (..., 3), m
        Points and triangle corners; leading axes broadcast against each other.

    Returns
    -------
    array (...), m
    """
    p, a, b, c = (np.asarray(v, float) for v in (p, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        # interior (face region)
        denom = va + vb + vc
        s = np.where(denom != 0, vb / denom, 0.0)  # weight of ab
        t = np.where(denom != 0, vc / denom, 0.0)  # weight of ac
        # edge BC
        e = (d4 - d3) >= 0
        f = (d5 - d6) >= 0
        m = (va <= 0) & e & f
        wbc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
        s = np.where(m, 1.0 - wbc, s)
        t = np.where(m, wbc, t)
        # edge AC
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        wac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        s = np.where(m, 0.0, s)
        t = np.where(m, wac, t)
        # vertex C
        m = (d6 >= 0) & (d5 <= d6)
        s = np.where(m, 0.0, s)
        t = np.where(m, 1.0, t)
        # edge AB
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        wab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        s = np.where(m, wab, s)
        t = np.where(m, 0.0, t)
        # vertex B
        m = (d3 >= 0) & (d4 <= d3)
        s = np.where(m, 1.0, s)
        t = np.where(m, 0.0, t)
        # vertex A
        m = (d1 <= 0) & (d2 <= 0)
        s = np.where(m, 0.0, s)
        t = np.where(m, 0.0, t)
    closest = a + s[..., None] * ab + t[..., None] * ac
    return detmath.row_norms(p - closest)


def _plane_signed(points: np.ndarray, wall: PlaneWall) -> np.ndarray:
    n = np.asarray(wall.normal, float)
    length = detmath.norm3(n)
    if not length > 0:
        raise SceneError(f"Plane wall {wall.name!r}: the 'normal' must be a non-zero vector. Got {wall.normal!r} instead.")
    return detmath.dot_rows(points - np.asarray(wall.point_m, float), n / length)


def _cylinder_distance(points: np.ndarray, wall: CylinderWall) -> np.ndarray:
    a = np.asarray(wall.axis, float)
    length = detmath.norm3(a)
    if not (length > 0 and wall.radius_m > 0 and wall.length_m > 0):
        raise SceneError(f"Cylinder wall {wall.name!r}: needs a non-zero 'axis' and positive 'radius_m' and "
                         f"'length_m'. Got axis={wall.axis!r}, radius_m={wall.radius_m!r}, length_m={wall.length_m!r}.")
    a = a / length
    d = points - np.asarray(wall.base_m, float)
    s = detmath.dot_rows(d, a)
    rho = detmath.row_norms(d - s[:, None] * a)
    ds = s - np.clip(s, 0.0, wall.length_m)
    return detmath.hypot(rho - wall.radius_m, ds)


def _mesh_distance(points: np.ndarray, mesh: MeshWall, chunk_elements: int = 400_000) -> np.ndarray:
    tri = mesh.vertices_m[mesh.triangles]  # (T, 3, 3)
    if len(tri) == 0:
        return np.full(len(points), np.inf)
    out = np.empty(len(points))
    step = max(1, chunk_elements // len(tri))
    for k in range(0, len(points), step):
        p = points[k:k + step, None, :]
        out[k:k + step] = point_triangle_distance(p, tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]).min(1)
    return out


def distance_to_wall(points, wall) -> np.ndarray:
    """Distance from points to a wall's surface.

    Parameters
    ----------
    points : array (P, 3), m
    wall : PlaneWall, RectangleWall, CylinderWall or MeshWall

    Returns
    -------
    array (P,), m
        PlaneWall: **signed** distance along the plane's unit normal (negative behind the
        plane, where contact pushes a sphere out: the plane is one-sided).  RectangleWall,
        CylinderWall (finite tube surface, rims included) and MeshWall (nearest triangle,
        face, edge or vertex): unsigned distance (two-sided).
    """
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SceneError(f"The 'points' parameter of distance_to_wall must have shape (P, 3). Got {p.shape} instead.")
    if isinstance(wall, PlaneWall):
        return _plane_signed(p, wall)
    if isinstance(wall, CylinderWall):
        return _cylinder_distance(p, wall)
    if isinstance(wall, (RectangleWall, MeshWall)):
        return _mesh_distance(p, wall.to_mesh())
    raise SceneError(f"The 'wall' parameter of distance_to_wall must be a PlaneWall, RectangleWall, CylinderWall "
                     f"or MeshWall. Got {type(wall).__name__} instead.")


class _WallChecker:
    """Clearance test of many spheres against one wall, prepared once per wall."""

    def __init__(self, wall):
        self.wall = wall
        self.tree = None
        if isinstance(wall, (RectangleWall, MeshWall)):
            mesh = wall.to_mesh()
            tri = mesh.vertices_m[mesh.triangles]
            self.tri = tri
            if len(tri):
                centroid = ((tri[:, 0] + tri[:, 1]) + tri[:, 2]) / 3.0
                self.bound = detmath.row_norms(tri - centroid[:, None, :]).max(1)
                self.tree = cKDTree(centroid)
        elif not isinstance(wall, (PlaneWall, CylinderWall)):
            raise SceneError(f"Wall {getattr(wall, 'name', wall)!r}: unknown wall type {type(wall).__name__}; "
                             "accepted: PlaneWall, RectangleWall, CylinderWall, MeshWall.")

    def clear(self, points: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Bool (P,): sphere ``i`` keeps a distance greater than its radius from the wall."""
        if isinstance(self.wall, (PlaneWall, CylinderWall)):
            return distance_to_wall(points, self.wall) > radii
        if self.tree is None:
            return np.ones(len(points), bool)
        # candidate (point, triangle) pairs: centroid within radius + triangle bound
        reach = float(radii.max() + self.bound.max())
        pairs = cKDTree(points).sparse_distance_matrix(self.tree, reach, output_type="ndarray")
        ok = np.ones(len(points), bool)
        if len(pairs) == 0:
            return ok
        i, j, dc = pairs["i"], pairs["j"], pairs["v"]
        near = dc <= radii[i] + self.bound[j]
        i, j = i[near], j[near]
        if len(i) == 0:
            return ok
        tri = self.tri[j]
        d = point_triangle_distance(points[i], tri[:, 0], tri[:, 1], tri[:, 2])
        ok[i[d <= radii[i]]] = False
        return ok


# --------------------------------------------------------------------------------------
# regions
# --------------------------------------------------------------------------------------


@dataclass
class _Region:
    region: BoxRegion | CylinderRegion

    def check(self, margin: float, what: str) -> None:
        r = self.region
        if isinstance(r, BoxRegion):
            lo, hi = np.asarray(r.lo_m, float), np.asarray(r.hi_m, float)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
                raise SceneError(f"{what}: the BoxRegion needs hi_m > lo_m on every axis. Got lo_m={r.lo_m!r}, "
                                 f"hi_m={r.hi_m!r}.")
            if np.any(hi - lo < 2 * margin):
                raise SceneError(f"{what}: the BoxRegion {tuple(lo)}..{tuple(hi)} m is narrower than the body "
                                 f"(at least {2 * margin:.4g} m across in any orientation). Use a larger region.")
        elif isinstance(r, CylinderRegion):
            if not (r.radius_m > 0 and r.z_hi_m > r.z_lo_m):
                raise SceneError(f"{what}: the CylinderRegion needs radius_m > 0 and z_hi_m > z_lo_m. Got "
                                 f"radius_m={r.radius_m!r}, z_lo_m={r.z_lo_m!r}, z_hi_m={r.z_hi_m!r}.")
            if r.radius_m < margin or r.z_hi_m - r.z_lo_m < 2 * margin:
                raise SceneError(f"{what}: the CylinderRegion (radius {r.radius_m} m, height "
                                 f"{r.z_hi_m - r.z_lo_m} m) is smaller than the body (at least {2 * margin:.4g} m "
                                 "across in any orientation). Use a larger region.")
        else:
            raise SceneError(f"{what}: the 'region' must be a BoxRegion or a CylinderRegion. Got "
                             f"{type(r).__name__} instead.")

    def volume(self) -> float:
        r = self.region
        if isinstance(r, BoxRegion):
            return float(np.prod(np.subtract(r.hi_m, r.lo_m)))
        return float(math.pi * r.radius_m**2 * (r.z_hi_m - r.z_lo_m))

    def sample(self, rng: np.random.Generator, n: int, margin: float) -> np.ndarray:
        r = self.region
        if isinstance(r, BoxRegion):
            lo = np.asarray(r.lo_m, float) + margin
            hi = np.asarray(r.hi_m, float) - margin
            return lo + rng.random((n, 3)) * (hi - lo)
        u = rng.random((n, 3))
        rad = (r.radius_m - margin) * np.sqrt(u[:, 0])
        phi = 2 * np.pi * u[:, 1]
        z = (r.z_lo_m + margin) + u[:, 2] * (r.z_hi_m - r.z_lo_m - 2 * margin)
        cx, cy = r.centre_xy_m
        return np.column_stack([cx + rad * detmath.cos_array(phi), cy + rad * detmath.sin_array(phi), z])

    def inside(self, spheres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Bool (n,) for sphere centres (n, s, 3) with radii (s,): every sphere fully inside."""
        r = self.region
        if isinstance(r, BoxRegion):
            lo, hi = np.asarray(r.lo_m, float), np.asarray(r.hi_m, float)
            ok = (spheres - radii[None, :, None] >= lo) & (spheres + radii[None, :, None] <= hi)
            return ok.all(axis=(1, 2))
        cx, cy = r.centre_xy_m
        rho = detmath.hypot(spheres[..., 0] - cx, spheres[..., 1] - cy)
        z = spheres[..., 2]
        ok = (rho + radii <= r.radius_m) & (z - radii >= r.z_lo_m) & (z + radii <= r.z_hi_m)
        return ok.all(axis=1)


# --------------------------------------------------------------------------------------
# realisation
# --------------------------------------------------------------------------------------


def _check_fill(fill: Fill, what: str) -> None:
    if isinstance(fill.count, bool) or not isinstance(fill.count, (int, np.integer)) or fill.count < 0:
        raise SceneError(f"{what}: the 'count' must be an int >= 0. Got {fill.count!r} instead.")
    if isinstance(fill.max_attempts, bool) or not isinstance(fill.max_attempts, (int, np.integer)) \
            or fill.max_attempts < 1:
        raise SceneError(f"{what}: the 'max_attempts' must be an int >= 1. Got {fill.max_attempts!r} instead.")
    if isinstance(fill.seed, bool) or not isinstance(fill.seed, (int, np.integer)) or fill.seed < 0:
        raise SceneError(f"{what}: the 'seed' must be an int >= 0. Got {fill.seed!r} instead.")


def realize_fill(fill: Fill, template: ParticleTemplate, walls=(), existing_centres_m=None,
                 existing_radii_m=None, *, label: str = "Fill") -> list[Body]:
    """Realise one fill: ``fill.count`` non-overlapping random poses of ``template``.

    Parameters
    ----------
    fill : Fill
    template : ParticleTemplate
        The template named by ``fill.template``.
    walls : sequence of walls
        Spheres must keep a distance greater than their radius from every wall surface.
    existing_centres_m : array (n, 3), m, optional
    existing_radii_m : array (n,), m, optional
        Spheres of bodies placed before (they are not moved; new bodies avoid them).
    label : str
        How the fill is named in error messages.

    Returns
    -------
    list of Body
        In acceptance order, at rest.

    Notes
    -----
    Centres of mass are drawn in the region shrunk by ``max_i(r_i - |c_i|)`` (c_i, r_i the
    template's sphere centres and radii): in every orientation the body reaches at least
    that far from its centre of mass, so no valid pose is excluded and the accepted centres
    stay uniformly distributed over the valid ones.
    """
    what = f"{label} of template {template.name!r}"
    _check_fill(fill, what)
    region = _Region(fill.region)
    margin = float(max(0.0, np.max(template.radii_m - detmath.row_norms(template.centres_m))))
    region.check(margin, what)
    if fill.count == 0:
        return []
    checkers = [_WallChecker(w) for w in walls]

    ns = template.n_spheres
    radii = template.radii_m
    r_max = float(radii.max())
    if existing_centres_m is None or len(existing_centres_m) == 0:
        ex_c = np.zeros((0, 3))
        ex_r = np.zeros(0)
    else:
        ex_c = np.asarray(existing_centres_m, float).reshape(-1, 3)
        ex_r = np.asarray(existing_radii_m, float).reshape(-1)
    new_c: list[np.ndarray] = []  # accepted spheres since the last tree build, (ns, 3) each

    # batch size cap: about 4 region volumes per body exclusion volume survive a batch, so
    # the pair search among the candidates of one batch stays small in a small region
    reach_b = 2.0 * template.bounding_radius_m
    room = 4.0 * region.volume() / (4.0 / 3.0 * math.pi * reach_b**3)

    rng = np.random.default_rng(int(fill.seed))
    bodies: list[Body] = []
    failures = 0
    tried = 0
    while len(bodies) < fill.count:
        needed = fill.count - len(bodies)
        rate = (len(bodies) + 1.0) / (tried + 2.0)
        batch = int(min(4096, max(16, math.ceil(1.2 * needed / rate)), max(16, math.ceil(room / rate))))
        quat = random_quaternions(rng, batch)
        pos = region.sample(rng, batch, margin)
        sph = body_spheres(template, pos, quat)  # (B, ns, 3)
        flat = sph.reshape(-1, 3)
        flat_r = np.tile(radii, batch)
        owner = np.repeat(np.arange(batch), ns)

        ok = region.inside(sph, radii)
        for chk in checkers:
            idx = np.flatnonzero(np.repeat(ok, ns))
            if len(idx) == 0:
                break
            clear = chk.clear(flat[idx], flat_r[idx])
            ok[owner[idx[~clear]]] = False

        # spheres of bodies accepted before this batch
        if new_c:
            ex_c = np.vstack([ex_c] + new_c)
            ex_r = np.concatenate([ex_r] + [radii] * len(new_c))
            new_c = []
        idx = np.flatnonzero(np.repeat(ok, ns))
        if len(ex_c) and len(idx):
            reach = r_max + float(ex_r.max())
            pairs = cKDTree(flat[idx]).sparse_distance_matrix(cKDTree(ex_c), reach, output_type="ndarray")
            if len(pairs):
                i, j, d = pairs["i"], pairs["j"], pairs["v"]
                hit = d < flat_r[idx[i]] + ex_r[j]
                ok[owner[idx[i[hit]]]] = False

        # conflicts among candidates of this batch: lower index wins if it is accepted
        idx = np.flatnonzero(np.repeat(ok, ns))
        lower_of: dict[int, np.ndarray] = {}
        if len(idx) > ns:
            pairs = cKDTree(flat[idx]).query_pairs(2 * r_max, output_type="ndarray")
            if len(pairs):
                gi, gj = idx[pairs[:, 0]], idx[pairs[:, 1]]
                bi, bj = owner[gi], owner[gj]
                d = detmath.row_norms(flat[gi] - flat[gj])
                hit = (bi != bj) & (d < flat_r[gi] + flat_r[gj])
                lo_b = np.minimum(bi[hit], bj[hit])
                hi_b = np.maximum(bi[hit], bj[hit])
                order = np.argsort(hi_b, kind="stable")
                lo_b, hi_b = lo_b[order], hi_b[order]
                keys, starts = np.unique(hi_b, return_index=True)
                ends = np.append(starts[1:], len(hi_b))
                lower_of = {int(k): lo_b[s:e] for k, s, e in zip(keys, starts, ends)}

        accepted = np.zeros(batch, bool)
        for k in range(batch):
            tried += 1
            if ok[k]:
                low = lower_of.get(k)
                if low is None or not accepted[low].any():
                    accepted[k] = True
                    q = quat[k]
                    bodies.append(Body(template.name, tuple(float(v) for v in pos[k]),
                                       tuple(float(v) for v in q)))
                    new_c.append(sph[k])
                    if len(bodies) == fill.count:
                        break
                    continue
            failures += 1
            if failures >= fill.max_attempts:
                raise SceneError(
                    f"{what}: only {len(bodies)} of {fill.count} bodies fitted in {_describe(fill.region)} "
                    f"after {failures} rejected random poses (Fill.max_attempts={fill.max_attempts}). "
                    "Use a larger (for example taller) region, fewer bodies, or a larger max_attempts.")
    return bodies


def _describe(region) -> str:
    if isinstance(region, BoxRegion):
        return f"the BoxRegion {tuple(region.lo_m)}..{tuple(region.hi_m)} m"
    return (f"the CylinderRegion of radius {region.radius_m} m at {tuple(region.centre_xy_m)}, "
            f"z {region.z_lo_m}..{region.z_hi_m} m")


def realize_bodies(scene: Scene) -> list[Body]:
    """All initial bodies of a scene: ``scene.bodies`` in order, then each fill realised.

    Explicit bodies are taken as given (they may touch walls or each other); every fill
    avoids the explicit bodies, the bodies of earlier fills and the walls.  Deterministic:
    the same scene gives the same bodies.

    Returns
    -------
    list of Body
        The body order of :class:`~backends.result.RunResult`.
    """
    bodies = list(scene.bodies)
    centres, radii = [], []
    for b in bodies:
        t = scene.templates[b.template]
        centres.append(body_spheres(t, np.asarray(b.position_m, float), np.asarray(b.quaternion, float))[0])
        radii.append(t.radii_m)
    for n, fill in enumerate(scene.fills):
        if fill.template not in scene.templates:
            raise SceneError(f"Fill {n} uses unknown template {fill.template!r}; known: {sorted(scene.templates)}.")
        t = scene.templates[fill.template]
        new = realize_fill(
            fill, t, scene.walls,
            np.vstack(centres) if centres else None,
            np.concatenate(radii) if radii else None,
            label=f"Fill {n}",
        )
        if new:
            pos = np.array([b.position_m for b in new])
            quat = np.array([b.quaternion for b in new])
            centres.append(body_spheres(t, pos, quat).reshape(-1, 3))
            radii.append(np.tile(t.radii_m, len(new)))
        bodies.extend(new)
    return bodies
