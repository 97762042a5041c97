"""Physical bench-test formulas (BRIEF §3) with mean and spread over repeats.

Each formula takes scalars or arrays of repeats (arrays broadcast against each other, so a
single release height can go with many rebound heights) and returns an :class:`Estimate`:
the per-repeat values, their mean, sample standard deviation (ddof = 1; NaN for a single
value) and count.

=================================  ==============================================
test                               formula
=================================  ==============================================
straw-steel collision (plate)      e_s = sqrt(h_a / H_a)
straw-straw collision (pendulums)  e_r = (sqrt(H_c) - sqrt(H_b)) / sqrt(H_0)
inclined plate                     mu_1 = tan(alpha_1)
slope                              mu'_1 = s0 sin(beta) / (s0 cos(beta) + s)
=================================  ==============================================

Example
-------
>>> round(restitution_from_heights(70.0, 9.17).mean, 3)     # BRIEF: h_a = 9.17 mm at 70 mm
0.362
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from doe_straw.errors import DataError

__all__ = [
    "Estimate",
    "restitution_from_heights",
    "pair_restitution",
    "friction_from_angle",
    "rolling_friction_from_slope",
    "load_measurements",
]


@dataclass(frozen=True)
class Estimate:
    """Mean and spread of a parameter estimated from repeats.

    Attributes
    ----------
    mean : float
    sd : float
        Sample standard deviation (ddof = 1); NaN if ``n == 1``.
    n : int
    values : tuple of float
        One value per repeat.
    """

    mean: float
    sd: float
    n: int
    values: tuple[float, ...]

    @classmethod
    def from_values(cls, values) -> "Estimate":
        v = np.asarray(values, dtype=float).ravel()
        sd = float(np.std(v, ddof=1)) if v.size > 1 else float("nan")
        return cls(mean=float(np.mean(v)), sd=sd, n=int(v.size), values=tuple(float(x) for x in v))

    def to_dict(self) -> dict:
        return {"mean": self.mean, "sd": None if math.isnan(self.sd) else self.sd,
                "n": self.n, "values": list(self.values)}


def _arrays(**named) -> list[np.ndarray]:
    arrays = []
    for name, v in named.items():
        try:
            a = np.atleast_1d(np.asarray(v, dtype=float))
        except (TypeError, ValueError):
            raise DataError(f"The {name!r} values must be numbers. Got {v!r} instead.") from None
        if a.ndim != 1 or a.size == 0:
            raise DataError(f"The {name!r} values must be a number or a 1-D sequence. Got {v!r}.")
        if not np.all(np.isfinite(a)):
            raise DataError(f"The {name!r} values must be finite. Got {a.tolist()}.")
        arrays.append(a)
    try:
        return list(np.broadcast_arrays(*arrays))
    except ValueError:
        shapes = {n: np.size(a) for n, a in zip(named, arrays)}
        raise DataError(
            f"The repeats do not pair up: lengths {shapes}; give equal lengths or single values."
        ) from None


def _require(mask: np.ndarray, name: str, values: np.ndarray, accepted: str) -> None:
    if not np.all(mask):
        raise DataError(f"The {name!r} values must be {accepted}. Got {values[~mask].tolist()}.")


def restitution_from_heights(release_height_mm, rebound_height_mm) -> Estimate:
    """Straw-steel restitution from release height H and rebound height h: e = sqrt(h / H).

    Parameters
    ----------
    release_height_mm : float or array of shape (n,), mm, > 0
    rebound_height_mm : float or array of shape (n,), mm, 0 <= h <= H
    """
    H, h = _arrays(release_height_mm=release_height_mm, rebound_height_mm=rebound_height_mm)
    _require(H > 0, "release_height_mm", H, "> 0")
    _require(h >= 0, "rebound_height_mm", h, ">= 0")
    _require(h <= H, "rebound_height_mm", h, "<= the release height (e <= 1)")
    return Estimate.from_values(np.sqrt(h / H))


def pair_restitution(release_height_mm, striker_height_mm, struck_height_mm) -> Estimate:
    """Straw-straw restitution from the double pendulum: e = (sqrt(Hc) - sqrt(Hb)) / sqrt(H0).

    Parameters
    ----------
    release_height_mm : H0, mm, > 0 (striker released from it)
    striker_height_mm : Hb, mm, >= 0 (height the striker reaches after the impact)
    struck_height_mm : Hc, mm, >= 0 (height the struck straw reaches)
    """
    H0, Hb, Hc = _arrays(release_height_mm=release_height_mm, striker_height_mm=striker_height_mm,
                         struck_height_mm=struck_height_mm)
    _require(H0 > 0, "release_height_mm", H0, "> 0")
    _require(Hb >= 0, "striker_height_mm", Hb, ">= 0")
    _require(Hc >= 0, "struck_height_mm", Hc, ">= 0")
    e = (np.sqrt(Hc) - np.sqrt(Hb)) / np.sqrt(H0)
    if np.any((e < 0) | (e > 1)):
        raise DataError(
            f"The double-pendulum heights give restitution {e.tolist()}, outside [0, 1]; "
            f"check that the struck height is at least the striker height and the heights are "
            f"in the right order (release, striker, struck)."
        )
    return Estimate.from_values(e)


def friction_from_angle(angle_deg) -> Estimate:
    """Static friction from the sliding angle on the inclined plate: mu = tan(alpha).

    Parameters
    ----------
    angle_deg : float or array of shape (n,), degrees, 0 <= alpha < 90
    """
    (a,) = _arrays(angle_deg=angle_deg)
    _require((a >= 0) & (a < 90), "angle_deg", a, "in [0, 90) degrees")
    return Estimate.from_values(np.tan(np.radians(a)))


def rolling_friction_from_slope(start_distance_mm, incline_deg, rolling_distance_mm) -> Estimate:
    """Rolling friction from the slope test: mu_r = s0 sin(beta) / (s0 cos(beta) + s).

    From the energy balance of a constant rolling torque: a body released ``s0`` up an
    incline of angle ``beta`` stops ``s = s0 (sin beta - mu_r cos beta) / mu_r`` along the
    flat plate.

    Parameters
    ----------
    start_distance_mm : s0, mm, > 0
    incline_deg : beta, degrees, in (0, 90)
    rolling_distance_mm : s, mm, >= 0
    """
    s0, b, s = _arrays(start_distance_mm=start_distance_mm, incline_deg=incline_deg,
                       rolling_distance_mm=rolling_distance_mm)
    _require(s0 > 0, "start_distance_mm", s0, "> 0")
    _require((b > 0) & (b < 90), "incline_deg", b, "in (0, 90) degrees")
    _require(s >= 0, "rolling_distance_mm", s, ">= 0")
    br = np.radians(b)
    return Estimate.from_values(s0 * np.sin(br) / (s0 * np.cos(br) + s))


def load_measurements(path: str | Path | None = None) -> dict:
    """Read the physical measurements YAML (default: the packaged rice-straw data set).

    Parameters
    ----------
    path : str or Path, optional
        A YAML file of the same layout as ``doe_straw/data/rice_straw_measurements.yaml``.

    Raises
    ------
    DataError
        The file is missing, not valid YAML, or not a mapping at its top level.
    """
    if path is None:
        text = resources.files("doe_straw").joinpath("data/rice_straw_measurements.yaml").read_text("utf-8")
        where = "packaged rice_straw_measurements.yaml"
    else:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise DataError(f"Cannot read measurements file {str(p)!r}: {exc.strerror or exc}.") from None
        where = str(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise DataError(f"The measurements file {where} is not valid YAML: {exc}".replace("\n", " ")) from None
    if not isinstance(data, dict):
        raise DataError(f"The measurements file {where} must hold a mapping at its top level.")
    return data
