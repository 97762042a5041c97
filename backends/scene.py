"""Backend-neutral description of a DEM run: the *scene*.

A virtual test builds a :class:`Scene` (materials, contact parameters per material pair,
particle templates, walls and their motion, bodies to insert, stages, what to record) and a
backend turns it into a :class:`~backends.result.RunResult`.  Nothing here knows about
calibration; nothing here depends on a particular DEM code.

Conventions
-----------
* SI units everywhere, units in names (``radius_m``, ``rate_rad_s``).
* Quaternions are ``(w, x, y, z)``, unit norm, rotating body-frame vectors to the world frame.
* A particle template is described in its *principal* body frame: sphere centres relative
  to the centre of mass, principal moments of inertia on the diagonal.
* Times of wall motions are relative to the start of the stage they belong to.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

import numpy as np

from straw_errors import SceneError

from . import detmath

# --------------------------------------------------------------------------------------
# materials and contact parameters
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Material:
    """Intrinsic (fixed) properties of a material.

    Parameters
    ----------
    name : str
        Material name, used to look up contact parameters (``"straw"``, ``"steel"``).
    poisson : float
        Poisson's ratio, in [0, 0.5).
    density_kg_m3 : float
        Solid density, kg/m^3.
    shear_modulus_pa : float
        Shear modulus G, Pa.  Young's modulus is ``E = 2 G (1 + nu)``.
    """

    name: str
    poisson: float
    density_kg_m3: float
    shear_modulus_pa: float

    def __post_init__(self) -> None:
        if not (0.0 <= self.poisson < 0.5):
            raise SceneError(
                f"The 'poisson' of material {self.name!r} must be in [0, 0.5). Got {self.poisson!r} instead."
            )
        for key in ("density_kg_m3", "shear_modulus_pa"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise SceneError(
                    f"The '{key}' of material {self.name!r} must be a positive number. Got {v!r} instead."
                )

    @property
    def youngs_modulus_pa(self) -> float:
        """Young's modulus E = 2 G (1 + nu), Pa."""
        return 2.0 * self.shear_modulus_pa * (1.0 + self.poisson)


@dataclass(frozen=True)
class ContactParams:
    """Calibrated contact parameters of one material pair.

    Parameters
    ----------
    restitution : float
        Coefficient of restitution e, in (0, 1].
    static_friction : float
        Static (sliding) friction coefficient mu_s, >= 0.
    rolling_friction : float
        Rolling friction coefficient mu_r (EDEM's constant directional torque), >= 0.
    """

    restitution: float
    static_friction: float = 0.0
    rolling_friction: float = 0.0

    def __post_init__(self) -> None:
        if not (0.0 < self.restitution <= 1.0):
            raise SceneError(f"The 'restitution' must be in (0, 1]. Got {self.restitution!r} instead.")
        for key in ("static_friction", "rolling_friction"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                raise SceneError(f"The '{key}' must be a number >= 0. Got {v!r} instead.")


def pair_key(a: str, b: str) -> tuple[str, str]:
    """Order-independent key of a material pair."""
    return (a, b) if a <= b else (b, a)


# --------------------------------------------------------------------------------------
# particle templates
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ParticleTemplate:
    """A rigid body made of one or more spheres (a multi-sphere clump).

    Parameters
    ----------
    name : str
        Template name.
    material : str
        Material name.
    centres_m : array of shape (n_spheres, 3), m
        Sphere centres in the principal body frame, relative to the centre of mass.
    radii_m : array of shape (n_spheres,), m
        Sphere radii.
    mass_kg : float
        Mass of the real body (not the sum of the spheres).
    inertia_kg_m2 : array of shape (3,), kg m^2
        Principal moments of inertia of the real body about its centre of mass.
    volume_m3 : float
        Volume of the real body.
    shape : dict
        Free description of the real shape (``{"kind": "cylinder", "length_m": ..}``), used
        by backends that rebuild the template in their own format.
    """

    name: str
    material: str
    centres_m: np.ndarray
    radii_m: np.ndarray
    mass_kg: float
    inertia_kg_m2: np.ndarray
    volume_m3: float
    shape: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = np.asarray(self.centres_m, dtype=float).reshape(-1, 3)
        r = np.asarray(self.radii_m, dtype=float).reshape(-1)
        inertia = np.asarray(self.inertia_kg_m2, dtype=float).reshape(3)
        if len(c) != len(r) or len(r) == 0:
            raise SceneError(f"Template {self.name!r}: need as many radii as centres (got {len(r)} and {len(c)}).")
        if np.any(r <= 0):
            raise SceneError(f"Template {self.name!r}: sphere radii must be positive.")
        if not (self.mass_kg > 0 and np.all(inertia > 0)):
            raise SceneError(f"Template {self.name!r}: mass and principal inertia must be positive.")
        object.__setattr__(self, "centres_m", c)
        object.__setattr__(self, "radii_m", r)
        object.__setattr__(self, "inertia_kg_m2", inertia)

    @property
    def n_spheres(self) -> int:
        return len(self.radii_m)

    @property
    def bounding_radius_m(self) -> float:
        """Radius of the smallest origin-centred sphere enclosing all spheres."""
        return float(np.max(detmath.row_norms(self.centres_m) + self.radii_m))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "material": self.material,
            "centres_m": self.centres_m.tolist(),
            "radii_m": self.radii_m.tolist(),
            "mass_kg": self.mass_kg,
            "inertia_kg_m2": self.inertia_kg_m2.tolist(),
            "volume_m3": self.volume_m3,
            "shape": dict(self.shape),
        }


def sphere_template(name: str, material: Material, radius_m: float) -> ParticleTemplate:
    """A single solid sphere."""
    vol = 4.0 / 3.0 * math.pi * (radius_m * radius_m * radius_m)
    m = material.density_kg_m3 * vol
    i = 0.4 * m * (radius_m * radius_m)
    return ParticleTemplate(
        name, material.name, np.zeros((1, 3)), np.array([radius_m]), m, np.full(3, i), vol,
        {"kind": "sphere", "radius_m": radius_m},
    )


def _default_n_spheres(length_m: float, diameter_m: float) -> int:
    # centres spaced by at most a quarter of the diameter: 5 spheres for a 10 x 5.5 mm straw
    span = max(length_m - diameter_m, 0.0)
    return max(1, int(math.ceil(span / (0.25 * diameter_m) - 1e-9)) + 1)


def straw_cylinder(
    name: str,
    material: Material,
    length_m: float,
    diameter_m: float,
    n_spheres: int | None = None,
) -> ParticleTemplate:
    """A straw segment: a solid cylinder modelled by overlapping spheres along its axis.

    The spheres have the cylinder's radius and their centres run from ``-(L/2 - r)`` to
    ``+(L/2 - r)`` along the body x axis, so the clump spans exactly the cylinder length.
    Mass and inertia are those of the real cylinder: ``m = rho pi r^2 L``,
    ``I_x = m r^2 / 2``, ``I_y = I_z = m (3 r^2 + L^2) / 12``.

    Parameters
    ----------
    length_m, diameter_m : float
        Cylinder length and diameter, m.  ``length_m >= diameter_m`` is not required.
    n_spheres : int, optional
        Sphere count; default spaces centres by at most a quarter diameter (5 for the
        BRIEF's 10 mm x 5.5 mm segment).
    """
    if not (length_m > 0 and diameter_m > 0):
        raise SceneError(f"straw_cylinder: length_m and diameter_m must be positive. Got {length_m!r}, {diameter_m!r}.")
    if n_spheres is None:
        n_spheres = _default_n_spheres(length_m, diameter_m)
    if int(n_spheres) != n_spheres or n_spheres < 1:
        raise SceneError(f"The 'n_spheres' parameter of straw_cylinder must be an int >= 1. Got {n_spheres!r} instead.")
    r = 0.5 * diameter_m
    half = max(0.5 * length_m - r, 0.0)
    xs = np.linspace(-half, half, int(n_spheres)) if n_spheres > 1 else np.zeros(1)
    centres = np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs)])
    vol = math.pi * r * r * length_m
    m = material.density_kg_m3 * vol
    ix = 0.5 * m * r * r
    iyz = m * (3 * r * r + length_m * length_m) / 12.0
    return ParticleTemplate(
        name, material.name, centres, np.full(int(n_spheres), r), m, np.array([ix, iyz, iyz]), vol,
        {"kind": "cylinder", "length_m": length_m, "diameter_m": diameter_m, "n_spheres": int(n_spheres)},
    )


def straw_row(
    name: str,
    material: Material,
    n_straws: int,
    length_m: float,
    diameter_m: float,
    n_spheres: int | None = None,
) -> ParticleTemplate:
    """``n_straws`` straw cylinders glued side by side (axes along body x, row along body y).

    Used by the inclined-plate test: the flat row cannot roll.  Mass and inertia are the sum
    of the real cylinders' (parallel-axis theorem).
    """
    if int(n_straws) != n_straws or n_straws < 1:
        raise SceneError(f"The 'n_straws' parameter of straw_row must be an int >= 1. Got {n_straws!r} instead.")
    one = straw_cylinder(name, material, length_m, diameter_m, n_spheres)
    ys = (np.arange(n_straws) - 0.5 * (n_straws - 1)) * diameter_m
    centres = np.vstack([one.centres_m + np.array([0.0, y, 0.0]) for y in ys])
    radii = np.tile(one.radii_m, n_straws)
    m1 = one.mass_kg
    sum_y2 = math.fsum(float(y) * float(y) for y in ys)   # exactly rounded: the same on every machine
    ix = n_straws * one.inertia_kg_m2[0] + m1 * sum_y2
    iy = n_straws * one.inertia_kg_m2[1]
    iz = n_straws * one.inertia_kg_m2[2] + m1 * sum_y2
    return ParticleTemplate(
        name, material.name, centres, radii, n_straws * m1, np.array([ix, iy, iz]), n_straws * one.volume_m3,
        {"kind": "straw_row", "n_straws": int(n_straws), "length_m": length_m, "diameter_m": diameter_m,
         "n_spheres": one.n_spheres},
    )


def clump_template(
    name: str,
    material: Material,
    centres_m: Sequence[Sequence[float]],
    radii_m: Sequence[float],
    resolution: int = 64,
) -> ParticleTemplate:
    """A general clump; mass and inertia from the volume of the union of its spheres.

    The union is sampled on a regular grid of ``resolution`` cells along its longest side;
    the template is then moved to its centre of mass and rotated to its principal axes.
    """
    c = np.asarray(centres_m, float).reshape(-1, 3)
    r = np.asarray(radii_m, float).reshape(-1)
    if len(c) != len(r) or len(r) == 0 or np.any(r <= 0):
        raise SceneError(f"clump_template {name!r}: need matching centres and positive radii.")
    lo = (c - r[:, None]).min(0)
    hi = (c + r[:, None]).max(0)
    h = float((hi - lo).max()) / resolution
    axes = [lo[k] + h * (np.arange(int(np.ceil((hi[k] - lo[k]) / h))) + 0.5) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    inside = np.zeros(len(g), bool)
    for ci, ri in zip(c, r):
        inside |= np.sum((g - ci) ** 2, 1) <= ri * ri
    pts = g[inside]
    dv = h**3
    vol = len(pts) * dv
    m = material.density_kg_m3 * vol
    # exactly rounded sums and a scalar Jacobi eigensolver: the template has the same bits on
    # every machine (BLAS products and LAPACK depend on the CPU's kernel)
    com = detmath.fsum_rows(pts) / len(pts)
    d = pts - com
    second = np.array([[math.fsum((d[:, i] * d[:, j]).tolist()) for j in range(3)] for i in range(3)])
    inertia = material.density_kg_m3 * dv * (np.eye(3) * (second[0, 0] + second[1, 1] + second[2, 2]) - second)
    w, v = detmath.eigh3(inertia)
    det = (v[0, 0] * (v[1, 1] * v[2, 2] - v[1, 2] * v[2, 1]) - v[0, 1] * (v[1, 0] * v[2, 2] - v[1, 2] * v[2, 0])
           + v[0, 2] * (v[1, 0] * v[2, 1] - v[1, 1] * v[2, 0]))
    if det < 0:
        v[:, 0] *= -1
    centres_body = detmath.rotate_rows(c - com, v.T)
    return ParticleTemplate(name, material.name, centres_body, r, m, w, vol,
                            {"kind": "clump", "n_spheres": len(r)})


# --------------------------------------------------------------------------------------
# walls and their motion
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Motion:
    """Kinematic motion of a wall during one stage.

    ``kind`` is ``"fixed"``, ``"translate"`` (constant ``velocity_m_s``) or ``"rotate"``
    (about the line through ``axis_point_m`` along ``axis_direction`` at ``rate_rad_s``,
    right-handed).  The motion is active for stage time ``start_s <= t < stop_s``; outside
    that window the wall stands still where the motion left it.
    """

    kind: Literal["fixed", "translate", "rotate"] = "fixed"
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis_point_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    rate_rad_s: float = 0.0
    start_s: float = 0.0
    stop_s: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in ("fixed", "translate", "rotate"):
            raise SceneError(f"The 'kind' of a Motion must be one of fixed, translate, rotate. Got {self.kind!r} instead.")
        if self.stop_s < self.start_s:
            raise SceneError(f"Motion: stop_s ({self.stop_s}) is before start_s ({self.start_s}).")
        if self.kind == "rotate" and detmath.norm3(self.axis_direction) == 0:
            raise SceneError("Motion: a rotation needs a non-zero axis_direction.")

    @staticmethod
    def translate(velocity_m_s, start_s: float = 0.0, stop_s: float = math.inf) -> "Motion":
        return Motion("translate", tuple(float(v) for v in velocity_m_s), start_s=start_s, stop_s=stop_s)

    @staticmethod
    def rotate(axis_point_m, axis_direction, rate_rad_s: float, start_s: float = 0.0,
               stop_s: float = math.inf) -> "Motion":
        a = np.asarray(axis_direction, float)
        a = a / detmath.norm3(a)
        return Motion("rotate", axis_point_m=tuple(float(v) for v in axis_point_m),
                      axis_direction=tuple(float(v) for v in a), rate_rad_s=float(rate_rad_s),
                      start_s=start_s, stop_s=stop_s)

    def active_time(self, t_stage_s: float) -> float:
        """Time (s) during which the motion has acted by stage time ``t_stage_s``."""
        return float(np.clip(t_stage_s, self.start_s, self.stop_s) - self.start_s)


FIXED = Motion()


@dataclass(frozen=True, eq=False)
class PlaneWall:
    """Infinite plane through ``point_m`` with unit ``normal`` pointing into the particle side.

    Contact happens only on the normal side (a sphere whose centre is behind the plane is
    pushed out along the normal)."""

    name: str
    material: str
    point_m: tuple[float, float, float]
    normal: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class RectangleWall:
    """Finite rectangle with corner ``origin_m`` and edges ``edge_u_m``, ``edge_v_m`` (two-sided)."""

    name: str
    material: str
    origin_m: tuple[float, float, float]
    edge_u_m: tuple[float, float, float]
    edge_v_m: tuple[float, float, float]

    def to_mesh(self) -> "MeshWall":
        o = np.asarray(self.origin_m, float)
        u = np.asarray(self.edge_u_m, float)
        v = np.asarray(self.edge_v_m, float)
        verts = np.array([o, o + u, o + u + v, o + v])
        return MeshWall(self.name, self.material, verts, np.array([[0, 1, 2], [0, 2, 3]]))


@dataclass(frozen=True, eq=False)
class CylinderWall:
    """Finite cylindrical surface (a thin tube), two-sided.

    Axis from ``base_m`` along unit ``axis`` for ``length_m``; radius ``radius_m``.  A sphere
    touches the nearest point of the surface, so the tube's rims act as edges."""

    name: str
    material: str
    base_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius_m: float
    length_m: float


@dataclass(frozen=True, eq=False)
class MeshWall:
    """Triangle mesh wall (two-sided), e.g. read from STL.

    Parameters
    ----------
    vertices_m : array of shape (n_vertices, 3), m
    triangles : int array of shape (n_triangles, 3)
    """

    name: str
    material: str
    vertices_m: np.ndarray
    triangles: np.ndarray

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices_m, float).reshape(-1, 3)
        t = np.asarray(self.triangles, np.int64).reshape(-1, 3)
        if len(t) and (t.min() < 0 or t.max() >= len(v)):
            raise SceneError(f"Mesh {self.name!r}: triangle indices out of range of {len(v)} vertices.")
        object.__setattr__(self, "vertices_m", v)
        object.__setattr__(self, "triangles", t)

    def to_mesh(self) -> "MeshWall":
        return self

    @classmethod
    def from_stl(cls, path, name: str, material: str, scale: float = 1.0) -> "MeshWall":
        """Read an ASCII or binary STL file; ``scale`` converts its units to metres."""
        from .stl import read_stl

        verts, tris = read_stl(path)
        return cls(name, material, verts * scale, tris)

    def to_stl(self, path, scale: float = 1.0) -> None:
        """Write the mesh as ASCII STL (coordinates multiplied by ``scale``)."""
        from .stl import write_stl

        write_stl(path, self.vertices_m * scale, self.triangles, solid_name=self.name)


Wall = PlaneWall | RectangleWall | CylinderWall | MeshWall


# --------------------------------------------------------------------------------------
# bodies, insertion
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Body:
    """One body placed explicitly."""

    template: str
    position_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BoxRegion:
    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]


@dataclass(frozen=True)
class CylinderRegion:
    """Vertical (z) cylinder region."""

    centre_xy_m: tuple[float, float]
    radius_m: float
    z_lo_m: float
    z_hi_m: float


@dataclass(frozen=True)
class Fill:
    """Seeded random, non-overlapping fill of a region with ``count`` bodies of one template,
    each with a uniformly random orientation; realised by :func:`backends.insertion.realize_bodies`
    so that every backend starts from the same poses."""

    template: str
    count: int
    region: BoxRegion | CylinderRegion
    seed: int = 0
    max_attempts: int = 200_000


# --------------------------------------------------------------------------------------
# stages, stopping, recording
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AtRest:
    """Stop a stage early once the bodies are at rest.

    At rest means: total translational + rotational kinetic energy below
    ``kinetic_energy_j`` (checked every ``check_interval_s``), after at least
    ``min_time_s`` of stage time."""

    kinetic_energy_j: float
    min_time_s: float = 0.0
    check_interval_s: float = 0.005


@dataclass(frozen=True)
class Stage:
    """A period of the run with its own wall motions.

    Parameters
    ----------
    name : str
    duration_s : float
        Longest stage time, s.
    motions : dict of wall name -> Motion
        Walls not listed stand still.
    stop : AtRest, optional
        End the stage early when the bodies are at rest.
    """

    name: str
    duration_s: float
    motions: dict = field(default_factory=dict)
    stop: AtRest | None = None


@dataclass(frozen=True)
class Record:
    """What a backend must record.

    ``interval_s`` : trajectory frame interval (body positions, quaternions, velocities,
    angular velocities, wall forces); ``None`` records only the initial and final state.
    ``vtk_dir`` / ``vtk_interval_s`` : write ParaView-readable VTK files there.
    """

    interval_s: float | None = None
    wall_forces: bool = True
    kinetic_energy: bool = True
    vtk_dir: str | None = None
    vtk_interval_s: float | None = None


@dataclass(eq=False)
class Scene:
    """Everything a backend needs for one DEM run.

    Parameters
    ----------
    materials : dict of name -> Material
    contacts : dict of (material, material) -> ContactParams
        Keys are unordered pairs; every pair that can touch must be given.
    templates : dict of name -> ParticleTemplate
    walls : list of walls (PlaneWall, RectangleWall, CylinderWall, MeshWall)
    bodies : list of Body
        Bodies placed explicitly.
    fills : list of Fill
        Random fills, realised after the explicit bodies (avoiding them).
    stages : list of Stage
        Run one after another; the run's time is continuous across stages.
    gravity_m_s2 : (3,) tuple
    timestep_s : float, optional
        Explicit time step; default ``rayleigh_fraction`` times the Rayleigh time.
    rayleigh_fraction : float
        Fraction of the Rayleigh time used as time step (default 0.2).
    domain_lo_m, domain_hi_m : (3,) tuples
        A body whose centre leaves this box stops the run (SimulationDiverged).
    max_overlap_fraction : float
        An overlap above this fraction of the smaller radius stops the run.
    record : Record
    meta : dict
        Free information about what the scene represents (test name, options).  Backends
        other than the mock ignore it.
    """

    materials: dict
    contacts: dict
    templates: dict
    walls: list
    stages: list
    bodies: list = field(default_factory=list)
    fills: list = field(default_factory=list)
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    timestep_s: float | None = None
    rayleigh_fraction: float = 0.2
    domain_lo_m: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    domain_hi_m: tuple[float, float, float] = (1.0, 1.0, 1.0)
    max_overlap_fraction: float = 0.3
    record: Record = field(default_factory=Record)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.contacts = {pair_key(*k): v for k, v in self.contacts.items()}
        self.validate()

    # -- checks -----------------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`SceneError` when the scene is inconsistent."""
        for name, t in self.templates.items():
            if t.material not in self.materials:
                raise SceneError(f"Template {name!r} uses unknown material {t.material!r}; known: {sorted(self.materials)}.")
        names = set()
        for w in self.walls:
            if w.material not in self.materials:
                raise SceneError(f"Wall {w.name!r} uses unknown material {w.material!r}; known: {sorted(self.materials)}.")
            if w.name in names:
                raise SceneError(f"Two walls are named {w.name!r}; wall names must be unique.")
            names.add(w.name)
        mats_used = {t.material for t in self.templates.values()}
        for a in mats_used:
            for b in mats_used | {w.material for w in self.walls}:
                if pair_key(a, b) not in self.contacts:
                    raise SceneError(f"No contact parameters for the pair {a}-{b}.")
        for b in self.bodies:
            if b.template not in self.templates:
                raise SceneError(f"Body uses unknown template {b.template!r}; known: {sorted(self.templates)}.")
        for f in self.fills:
            if f.template not in self.templates:
                raise SceneError(f"Fill uses unknown template {f.template!r}; known: {sorted(self.templates)}.")
        if not self.stages:
            raise SceneError("A scene needs at least one stage.")
        for s in self.stages:
            if not (s.duration_s > 0):
                raise SceneError(f"Stage {s.name!r}: duration_s must be positive. Got {s.duration_s!r}.")
            for wname in s.motions:
                if wname not in names:
                    raise SceneError(f"Stage {s.name!r} moves unknown wall {wname!r}; walls: {sorted(names)}.")
        if self.timestep_s is not None and not (self.timestep_s > 0):
            raise SceneError(f"The 'timestep_s' must be positive. Got {self.timestep_s!r} instead.")
        if not (0 < self.rayleigh_fraction <= 1):
            raise SceneError(f"The 'rayleigh_fraction' must be in (0, 1]. Got {self.rayleigh_fraction!r} instead.")

    # -- derived quantities --------------------------------------------------------------
    def contact(self, a: str, b: str) -> ContactParams:
        return self.contacts[pair_key(a, b)]

    def rayleigh_time_s(self) -> float:
        """Rayleigh time ``pi R sqrt(rho/G) / (0.1631 nu + 0.8766)`` of the smallest sphere."""
        best = math.inf
        for t in self.templates.values():
            m = self.materials[t.material]
            r = float(t.radii_m.min())
            tr = math.pi * r * math.sqrt(m.density_kg_m3 / m.shear_modulus_pa) / (0.1631 * m.poisson + 0.8766)
            best = min(best, tr)
        return best

    def resolved_timestep_s(self) -> float:
        return self.timestep_s if self.timestep_s is not None else self.rayleigh_fraction * self.rayleigh_time_s()

    @property
    def duration_s(self) -> float:
        """Longest total duration (sum of stage durations), s."""
        return float(sum(s.duration_s for s in self.stages))

    def wall(self, name: str):
        for w in self.walls:
            if w.name == name:
                return w
        raise SceneError(f"No wall named {name!r}; walls: {[w.name for w in self.walls]}.")

    def to_dict(self) -> dict:
        """A JSON-ready, deterministic description (used for hashing runs)."""
        return _jsonable(self)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, ParticleTemplate):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        d = {"__type__": type(obj).__name__}
        for f in dataclasses.fields(obj):
            d[f.name] = _jsonable(getattr(obj, f.name))
        return d
    if isinstance(obj, dict):
        return {("-".join(k) if isinstance(k, tuple) else str(k)): _jsonable(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, float) and math.isinf(obj):
        return "inf" if obj > 0 else "-inf"
    return obj
