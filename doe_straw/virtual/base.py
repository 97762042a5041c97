"""Backend-neutral virtual tests: a scene builder plus an analysis of what was recorded.

A virtual test is the DEM twin of one physical bench test (BRIEF §3).  It builds a
:class:`backends.scene.Scene` from a material definition, a contact-parameter set and its
options, runs it on any backend and reads the macro indices the physical test measures.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from backends import detmath
from backends.result import RunResult
from backends.scene import Scene
from ..errors import ConfigError
from ..materials import MaterialDef, ParameterSet, default_parameters, rice_straw


@dataclass(frozen=True)
class Option:
    """One option of a virtual test (units in the name)."""

    name: str
    default: Any
    doc: str
    low: float | None = None
    high: float | None = None
    choices: tuple | None = None

    def parse(self, value, test: str):
        if self.choices is not None:
            if value not in self.choices:
                raise ConfigError(
                    f"option '{self.name}' of test '{test}': {value!r} is not accepted; choose one of {list(self.choices)}.")
            return value
        kind = type(self.default)
        try:
            if kind is bool:
                if isinstance(value, str):
                    if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                        raise ValueError
                    v = value.lower() in ("true", "1", "yes")
                else:
                    v = bool(value)
            elif kind is int:
                v = int(value)
                if float(value) != v:
                    raise ValueError
            else:
                v = float(value)
        except (TypeError, ValueError):
            raise ConfigError(
                f"option '{self.name}' of test '{test}': {value!r} is not a valid {kind.__name__}.") from None
        if kind in (int, float):
            if not np.isfinite(v):
                raise ConfigError(f"option '{self.name}' of test '{test}': must be finite. Got {value!r}.")
            if self.low is not None and v < self.low:
                raise ConfigError(f"option '{self.name}' of test '{test}': must be >= {self.low}. Got {value!r}.")
            if self.high is not None and v > self.high:
                raise ConfigError(f"option '{self.name}' of test '{test}': must be <= {self.high}. Got {value!r}.")
        return v


@dataclass
class TestOutcome:
    """Macro indices of one virtual-test run and how the run went."""

    test: str
    backend: str
    indices: dict
    diagnostics: dict
    parameters: dict
    options: dict
    scene: Scene | None = field(default=None, repr=False)
    result: RunResult | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        return {
            "test": self.test,
            "backend": self.backend,
            "indices": {k: _num(v) for k, v in self.indices.items()},
            "diagnostics": self.diagnostics,
            "parameters": self.parameters,
            "options": self.options,
        }


def _num(v):
    if isinstance(v, dict):
        return {k: _num(x) for k, x in v.items()}
    v = float(v)
    return None if not np.isfinite(v) else v


class VirtualTest:
    """Base class of the virtual tests.

    Subclasses set ``name``, ``summary``, ``indices``, ``options`` and ``fixed`` (parameter
    values the test imposes, e.g. zero friction in the collision tests, as
    ``{"<wall>.static_friction": 0.0}`` with ``<wall>``/``<particle>`` standing for the
    material's pair keys), and implement :meth:`build` and :meth:`analyse`.
    """

    name: ClassVar[str] = ""
    #: bumped whenever the test's scene or analysis changes, so stored runs are not reused
    version: ClassVar[str] = "1"
    summary: ClassVar[str] = ""
    indices: ClassVar[tuple[str, ...]] = ()
    options: ClassVar[tuple[Option, ...]] = ()
    fixed: ClassVar[dict] = {}
    #: axis of the repeat jitter: "vertical" for bodies resting on or sliding along a
    #: surface (a tilt would push them into it), "horizontal" for bodies released in the air,
    #: None for a test whose body is squared to the rig on the bench (no pose jitter)
    jitter_axis: ClassVar[str | None] = "vertical"
    #: options every test has: repeats of a deterministic DEM run differ only through these
    common_options: ClassVar[tuple[Option, ...]] = (
        Option("seed", 0, "repeat seed: 0 runs the nominal poses; n > 0 turns each explicitly placed body "
               "by a random small rotation (and seeds random fills)", 0, 2**31 - 1),
        Option("pose_jitter_deg", 1.0, "largest rotation applied to placed bodies when seed > 0, deg", 0.0, 45.0),
        Option("rayleigh_fraction", 0.2, "time step as a fraction of the Rayleigh time", 0.001, 1.0),
    )

    #: default time step as a fraction of the Rayleigh time; the collision tests resolve the
    #: impact finer (at 0.2 a straw-steel contact lasts about 7 steps and rebounds 4-6 % low)
    default_rayleigh_fraction: ClassVar[float] = 0.2

    def all_options(self) -> tuple[Option, ...]:
        import dataclasses

        own = {o.name for o in self.options}
        common = [dataclasses.replace(o, default=self.default_rayleigh_fraction) if o.name == "rayleigh_fraction" else o
                  for o in self.common_options if o.name not in own]
        return tuple(self.options) + tuple(common)

    # -- options and parameters ----------------------------------------------------------
    def resolve_options(self, options: dict | None) -> dict:
        options = dict(options or {})
        known = {o.name: o for o in self.all_options()}
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ConfigError(
                f"unknown option(s) {unknown} for test '{self.name}'; accepted: {sorted(known)}.")
        return {n: (o.parse(options[n], self.name) if n in options else o.default) for n, o in known.items()}

    def resolve_parameters(self, material: MaterialDef, params: ParameterSet | dict | None) -> ParameterSet:
        base = default_parameters(material)
        if isinstance(params, ParameterSet):
            out = base.updated(params.values)
        else:
            out = base.updated(params or {})
        for key, value in self.fixed.items():
            key = key.replace("<wall>", material.wall_pair).replace("<particle>", material.particle_pair)
            out.set(key, value)
        return out

    # -- to implement ----------------------------------------------------------------------
    def build(self, material: MaterialDef, params: ParameterSet, opts: dict) -> Scene:
        raise NotImplementedError

    def analyse(self, scene: Scene, result: RunResult, opts: dict) -> dict:
        raise NotImplementedError

    # -- running -------------------------------------------------------------------------
    def scene(self, material: MaterialDef | None = None, params=None, options: dict | None = None) -> Scene:
        """Build the scene for the given material, parameters and options."""
        material = material or rice_straw()
        opts = self.resolve_options(options)
        ps = self.resolve_parameters(material, params)
        sc = self.build(material, ps, opts)
        sc.rayleigh_fraction = float(opts["rayleigh_fraction"])
        if opts.get("seed", 0) and opts.get("pose_jitter_deg", 0.0) > 0 and sc.bodies and self.jitter_axis:
            sc.bodies = jitter_bodies(sc.bodies, int(opts["seed"]), float(opts["pose_jitter_deg"]),
                                      self.jitter_axis)
        sc.meta.update({"test": self.name, "options": dict(opts), "parameters": ps.to_dict(),
                        "wall_pair": material.wall_pair, "particle_pair": material.particle_pair})
        return sc

    def run(self, backend, material: MaterialDef | None = None, params=None, options: dict | None = None,
            progress: bool | None = None) -> TestOutcome:
        """Run the test on a backend and return its macro indices."""
        material = material or rice_straw()
        opts = self.resolve_options(options)
        sc = self.scene(material, params, opts)
        t0 = time.perf_counter()
        result = backend.run(sc, progress=progress)
        wall = time.perf_counter() - t0
        indices = self.analyse(sc, result, opts)
        diag = result.diagnostics.to_dict()
        diag["wall_time_s"] = float(max(diag.get("wall_time_s", 0.0), 0.0) or wall)
        return TestOutcome(self.name, getattr(backend, "name", type(backend).__name__), indices, diag,
                           sc.meta["parameters"], opts, sc, result)


# -- registry -------------------------------------------------------------------------------
REGISTRY: dict[str, type[VirtualTest]] = {}


def register(cls: type[VirtualTest]) -> type[VirtualTest]:
    REGISTRY[cls.name] = cls
    return cls


def get_test(name: str) -> VirtualTest:
    """The virtual test called ``name`` (``drop``, ``pipe-collision``, ...)."""
    from . import collisions, friction, repose  # noqa: F401  (fill the registry)

    if name not in REGISTRY:
        raise ConfigError(f"unknown test {name!r}; accepted: {', '.join(sorted(REGISTRY))}.")
    return REGISTRY[name]()


def list_tests() -> list[VirtualTest]:
    from . import collisions, friction, repose  # noqa: F401

    return [REGISTRY[n]() for n in sorted(REGISTRY)]


def jitter_bodies(bodies, seed: int, max_angle_deg: float, axis: str = "vertical"):
    """Turn each body by a random rotation of at most ``max_angle_deg`` about the vertical
    axis or a random horizontal axis through its centre (repeats of a physical test never
    start alike)."""
    import dataclasses

    rng = np.random.default_rng(seed)
    out = []
    for b in bodies:
        # detmath's sine and cosine: the same jitter on every CPU (NumPy's and the C library's
        # transcendental functions round differently by instruction set)
        phi = float(rng.uniform(0, 2 * np.pi))
        ang = math.radians(max_angle_deg) * float(rng.uniform(-1, 1))
        ax = np.array([detmath.cos(phi), detmath.sin(phi), 0.0]) if axis == "horizontal" else np.array([0.0, 0.0, 1.0])
        dq = np.concatenate([[detmath.cos(ang / 2)], detmath.sin(ang / 2) * ax])
        w1, x1, y1, z1 = dq
        w2, x2, y2, z2 = b.quaternion
        q = (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
             w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)
        out.append(dataclasses.replace(b, quaternion=tuple(float(v) for v in q)))
    return out


# -- shared analysis helpers -------------------------------------------------------------------
def refined_peak(t: np.ndarray, y: np.ndarray, i: int) -> tuple[float, float]:
    """Vertex of the parabola through samples i-1, i, i+1 (time, value)."""
    if i <= 0 or i >= len(y) - 1:
        return float(t[i]), float(y[i])
    c = np.polyfit(t[i - 1:i + 2] - t[i], y[i - 1:i + 2], 2)
    if c[0] >= 0:
        return float(t[i]), float(y[i])
    tv = -c[1] / (2 * c[0])
    return float(t[i] + tv), float(np.polyval(c, tv))
