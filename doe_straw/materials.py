"""Material definitions and contact-parameter sets.

A :class:`MaterialDef` is what a user brings for a new bulk material: the intrinsic
properties of the particle and wall materials and the particle's real shape.  A
:class:`ParameterSet` holds the contact parameters per material pair under keys such as
``straw-steel.restitution``; it starts from defaults and is overridden by the user.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import yaml

from backends.scene import ContactParams, Material, straw_cylinder, straw_row
from .errors import ConfigError

PARAMETER_NAMES = ("restitution", "static_friction", "rolling_friction")
DEFAULT_MEASUREMENTS = Path(__file__).parent / "data" / "rice_straw_measurements.yaml"


@dataclass(frozen=True)
class MaterialDef:
    """Particle and wall materials plus the particle's shape.

    Parameters
    ----------
    particle, wall : backends.scene.Material
        Intrinsic properties (nu, rho, G) of the particle material (straw) and of the
        machine material (steel).
    length_mm, diameter_mm : float
        Real shape of one particle: a cylinder (straw segment).
    n_spheres : int, optional
        Spheres per particle in the multi-sphere model (default: see
        :func:`backends.scene.straw_cylinder`).
    """

    particle: Material
    wall: Material
    length_mm: float = 10.0
    diameter_mm: float = 5.5
    n_spheres: int | None = None

    @property
    def particle_pair(self) -> str:
        """Key of the particle-particle pair, e.g. ``straw-straw``."""
        return f"{self.particle.name}-{self.particle.name}"

    @property
    def wall_pair(self) -> str:
        """Key of the particle-wall pair, e.g. ``straw-steel``."""
        return f"{self.particle.name}-{self.wall.name}"

    @property
    def materials(self) -> dict[str, Material]:
        return {self.particle.name: self.particle, self.wall.name: self.wall}

    def particle_template(self, name: str = "straw", length_mm: float | None = None,
                          n_spheres: int | None = None):
        """Multi-sphere template of one particle (optionally of another length)."""
        length = self.length_mm if length_mm is None else length_mm
        n = n_spheres if n_spheres is not None else (self.n_spheres if length_mm is None else None)
        return straw_cylinder(name, self.particle, length * 1e-3, self.diameter_mm * 1e-3, n)

    def row_template(self, n_particles: int, name: str = "row"):
        """``n_particles`` particles glued side by side (inclined-plate test)."""
        return straw_row(name, self.particle, n_particles, self.length_mm * 1e-3,
                         self.diameter_mm * 1e-3, self.n_spheres)

    @classmethod
    def from_mapping(cls, data: Mapping, source: str = "material definition") -> "MaterialDef":
        """Build from the ``materials`` and ``particle`` sections of a measurement file."""
        try:
            mats = data["materials"]
            names = list(mats)
        except (KeyError, TypeError):
            raise ConfigError(f"{source}: a 'materials' section with two materials is required.") from None
        if len(names) != 2:
            raise ConfigError(f"{source}: 'materials' must name exactly two materials (particle, then wall). Got {names}.")
        parsed = []
        for n in names:
            m = mats[n] or {}
            allowed = {"poisson", "density_kg_m3", "shear_modulus_pa"}
            unknown = set(m) - allowed
            if unknown:
                raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)} in materials.{n}; accepted: {sorted(allowed)}.")
            missing = allowed - set(m)
            if missing:
                raise ConfigError(f"{source}: materials.{n} is missing {sorted(missing)}.")
            parsed.append(Material(n, float(m["poisson"]), float(m["density_kg_m3"]), float(m["shear_modulus_pa"])))
        particle = data.get("particle", {}) or {}
        allowed_p = {"shape", "length_mm", "diameter_mm", "n_spheres"}
        unknown = set(particle) - allowed_p
        if unknown:
            raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)} in particle; accepted: {sorted(allowed_p)}.")
        if particle.get("shape", "cylinder") != "cylinder":
            raise ConfigError(f"{source}: particle.shape must be 'cylinder'. Got {particle.get('shape')!r}.")
        return cls(parsed[0], parsed[1], float(particle.get("length_mm", 10.0)),
                   float(particle.get("diameter_mm", 5.5)), particle.get("n_spheres"))

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> "MaterialDef":
        """Read a measurement/material YAML file (default: the packaged rice-straw file)."""
        p = Path(path) if path is not None else DEFAULT_MEASUREMENTS
        try:
            data = yaml.safe_load(p.read_text())
        except OSError as exc:
            raise ConfigError(f"cannot read material file {str(p)!r}: {exc.strerror}.") from None
        return cls.from_mapping(data, source=str(p))


def rice_straw() -> MaterialDef:
    """The BRIEF's rice straw on Q235 steel."""
    return MaterialDef.from_file(DEFAULT_MEASUREMENTS)


@dataclass
class ParameterSet:
    """Contact parameters per material pair, keyed ``<pair>.<parameter>``.

    ``values`` maps e.g. ``"straw-steel.restitution"`` to a float.  Pairs are written
    ``a-b`` with the material names; ``b-a`` is accepted as the same pair.
    """

    material: MaterialDef
    values: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for k, v in list(self.values.items()):
            self.values.pop(k)
            self.set(k, v)

    @property
    def pairs(self) -> tuple[str, str]:
        return (self.material.wall_pair, self.material.particle_pair)

    def _normalise(self, key: str) -> str:
        if not isinstance(key, str) or "." not in key:
            raise ConfigError(
                f"parameter {key!r}: expected '<pair>.<name>' such as '{self.material.wall_pair}.restitution'.")
        pair, name = key.rsplit(".", 1)
        parts = pair.split("-")
        if len(parts) == 2 and f"{parts[1]}-{parts[0]}" in self.pairs:
            pair = f"{parts[1]}-{parts[0]}"
        if pair not in self.pairs:
            raise ConfigError(f"parameter {key!r}: unknown pair {pair!r}; accepted: {', '.join(self.pairs)}.")
        if name not in PARAMETER_NAMES:
            raise ConfigError(f"parameter {key!r}: unknown name {name!r}; accepted: {', '.join(PARAMETER_NAMES)}.")
        return f"{pair}.{name}"

    def set(self, key: str, value) -> None:
        k = self._normalise(key)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"parameter {key!r}: value {value!r} is not a number.") from None
        name = k.rsplit(".", 1)[1]
        if name == "restitution" and not (0.0 < v <= 1.0):
            raise ConfigError(f"parameter {key!r}: restitution must be in (0, 1]. Got {v}.")
        if name != "restitution" and not (math.isfinite(v) and v >= 0.0):
            raise ConfigError(f"parameter {key!r}: {name} must be a number >= 0. Got {v}.")
        self.values[k] = v

    def get(self, key: str) -> float:
        return self.values[self._normalise(key)]

    def updated(self, overrides: Mapping[str, float] | None = None) -> "ParameterSet":
        out = ParameterSet(self.material, dict(self.values))
        for k, v in (overrides or {}).items():
            out.set(k, v)
        return out

    def contact(self, pair: str) -> ContactParams:
        return ContactParams(*(self.values[f"{pair}.{n}"] for n in PARAMETER_NAMES))

    def contacts(self) -> dict:
        """Scene contact table ``{(mat_a, mat_b): ContactParams}``."""
        p, w = self.material.particle.name, self.material.wall.name
        return {(p, w): self.contact(self.material.wall_pair), (p, p): self.contact(self.material.particle_pair)}

    def to_dict(self) -> dict:
        return dict(sorted(self.values.items()))


def default_parameters(material: MaterialDef | None = None) -> ParameterSet:
    """Starting contact parameters: the physical tests' first estimates for rice straw.

    straw-steel: e = sqrt(9.17/70) = 0.362 (pendulum at 70 mm), mu_s = tan(20.13 deg) = 0.366
    (mean inclined-plate angle), mu_r = 0.211 (slope, s0 = 100 mm, 30 deg, s = 150.4 mm);
    straw-straw: e = 0.238 (double pendulum at 70 mm), mu_s = 0.40 and mu_r = 0.07 (centres
    of the pre-simulation ranges 0.35-0.45 and 0.06-0.08).  Values from
    data/rice_straw_measurements.yaml through the BRIEF §3 formulas.
    """
    material = material or rice_straw()
    w, p = material.wall_pair, material.particle_pair
    return ParameterSet(material, {
        f"{w}.restitution": 0.362, f"{w}.static_friction": 0.366, f"{w}.rolling_friction": 0.211,
        f"{p}.restitution": 0.238, f"{p}.static_friction": 0.40, f"{p}.rolling_friction": 0.07,
    })
