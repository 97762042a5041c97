"""Angle of repose: from the particle positions of a simulated pile, or from a side image.

Two measurements, one definition (BRIEF §3, "Measuring the angle of repose"): the angle is
the inclination of a straight line fitted by least squares to the *flank* of the pile, the
part of its surface profile between the rounded top and the toe, ``angle = atan(|slope|)``.

* :func:`angle_from_positions` -- a cone on a base disc (the lifting-cylinder test): the
  surface profile of the pile in several horizontal directions from its centre (four
  perpendicular ones by default), one flank line each, the angle is their mean.
* :func:`angle_from_silhouettes` -- the same cone seen as a camera sees it: the exact
  silhouette of its spheres in side views, split at the apex, one line on each flank; what
  :func:`angle_from_image` measures on a photo, without the image.
* :func:`angle_from_views` -- the silhouettes an experimenter photographs walking round the
  pile: ``n_views`` side views at azimuths ``k * 180 / n_views`` deg, ``2 n_views`` flanks, the
  angle their mean with a standard deviation and a within-pile standard error (see
  "Flank statistics" below).
* :func:`angle_from_positions_slope` -- the one slope left in a box (the side-plate test).
* :func:`angle_from_slope_strips` -- that slope in ``n_strips`` strips across the box width,
  one line each, the angle their mean with its standard deviation and standard error.
* :func:`require_cone` -- refuse a heap that is not a cone (a flat-topped "mesa"), see
  "Cone check" below.
* :func:`angle_from_image` -- a photo of a physical pile, or a side view of a simulated one:
  grayscale, Otsu threshold, largest connected region, fill holes, upper boundary, one line
  on each flank (left and right of the apex).
* :func:`render_side_view` -- an orthographic silhouette of a simulated pile (its spheres
  drawn as discs) so that a simulated pile can be measured exactly as a photo is.

The module is backend-neutral: positions come in as plain arrays (every sphere of every
multi-sphere body one row), results go out as frozen dataclasses holding the profiles and
the fitted lines, so figures can be drawn from them.

Flank window (both methods)
---------------------------
With ``z_base`` the base level and ``z_apex`` the top of the profile, the flank is the part
of the profile between the heights::

    z_lo = z_base + exclude_toe_fraction * (z_apex - z_base)
    z_hi = z_base + (1 - exclude_top_fraction) * (z_apex - z_base)

A first line is fitted to the profile points whose height lies in ``[z_lo, z_hi]``; the
heights ``z_hi`` and ``z_lo`` on that line give a window in horizontal distance, and the
final line is fitted to every profile point inside that window (repeated until the window
no longer changes).  Choosing the points by their horizontal position rather than by their
height avoids the bias of selecting on the fitted variable, which would flatten the line.

Flank statistics
----------------
Every result built from several flanks (directions, views or strips) carries their mean
``angle_deg``, their sample standard deviation ``std_deg`` (``ddof=1``) and a standard error
``se_deg`` of the mean.  The flanks of one pile are not independent samples: two side views a
few tens of degrees apart see many of the same spheres on their outlines.  On a cone of
angle ``angle``, a bump one straw diameter ``d`` high at horizontal distance ``u`` from the
apex tops the silhouette of every view whose flank faces within about
``+-sqrt(2 d / (u tan(angle)))`` rad of the bump's azimuth (the cone surface falls below the
outline by ``u tan(angle) delta^2 / 2`` at an azimuth ``delta`` off it), some +-45 deg at
mid-flank (``u`` = 20 mm) for 5.5 mm straw at 40 deg.  When the flanks face directions
equally spaced round the full circle (the views of :func:`angle_from_views`, the two default
views, the four default slab directions), the ``n`` flank angles ``a_j``, ordered by the
direction they face, are treated as one period of a stationary circular series and::

    se = s / sqrt(n_eff),   n_eff = n / tau,
    tau = 1 + 2 * sum_{k=1}^{K} rho_k     (lag n / 2, when n is even, counted once)

with ``s`` the sample standard deviation and ``rho_k`` the circular sample autocorrelation at
a lag of ``k`` flanks, ``rho_k = sum_j (a_j - m)(a_{j+k} - m) / sum_j (a_j - m)^2``; the sum
stops before the first lag whose ``rho_k`` is not positive (the initial-positive-sequence
truncation of Geyer, Statistical Science 7, 1992, applied to single lags), since all ``n - 1``
sample autocorrelations of a circular series sum to -1 and the far lags are noise.  This is
the variance of the mean of a correlated stationary series (the effective sample size of
Bayley and Hammersley, JRSS Suppl. 8, 1946) with the correlation measured on the pile itself.
``n_eff`` lies in ``[1, n]``; with no positive lag-1 correlation it is ``n`` and ``se`` is
``s / sqrt(n)``.  When the flanks are not equally spaced, ``se = s / sqrt(n)`` and
``n_eff = n``: a lower bound, since nearby flanks are positively correlated.  The standard
error is the within-pile part of the uncertainty (how well the flanks of this pile fix its
mean angle); repeats with other fill seeds add the pile-to-pile part.

Cone check
----------
A heap that stopped as a truncated cone (material held up, a plateau left where the tube
stood) is not a cone of repose, but its flanks fit straight lines all the same.
:func:`require_cone` compares the heap's highest surface point above the base, ``h``, with
the apex height ``H`` of the cone through the fitted flanks (each flank line extrapolated to
the apex position, i.e. its intercept at distance 0 from the apex or the disc centre, mean
over the flanks): ``h / H < min_apex_ratio`` raises :class:`doe_straw.errors.DataError`.
For an ideal truncated cone of base radius ``R`` with a flat top of radius ``r_top``,
``h / H = 1 - r_top / R``: a limit ``L`` refuses a plateau wider than ``1 - L`` of the base
diameter (0.75: a quarter).  A cone whose top is rounded by a circular arc tangent to the
flanks at the upper edge of the flank window (``exclude_top_fraction`` ``f`` of the height,
the most rounding the flank fit is made to leave out) has
``h / H = 1 / ((1 - f) + f (1 + cos a) / cos a)`` at flank angle ``a``: for ``f = 0.2``, 0.81
at 30 deg, 0.79 at 40 deg, 0.76 at 50 deg, 0.71 at 60 deg.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> angle_deg = 35.0
>>> radius_m, height_m = 0.05, 0.05 * np.tan(np.radians(35.0))
>>> p = rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, height_m], size=(60000, 3))
>>> inside = p[:, 2] <= height_m - np.hypot(p[:, 0], p[:, 1]) * np.tan(np.radians(35.0))
>>> result = angle_from_positions(p[inside], np.full(inside.sum(), 1e-3))
>>> abs(result.angle_deg - 35.0) < 1.5
True
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy import ndimage

from backends import detmath
from doe_straw.errors import ConfigError, DataError

__all__ = [
    "FlankFit",
    "SurfaceProfile",
    "ReposeResult",
    "SlopeResult",
    "ImageReposeResult",
    "angle_from_positions",
    "angle_from_positions_slope",
    "angle_from_silhouettes",
    "angle_from_views",
    "angle_from_slope_strips",
    "StripsResult",
    "require_cone",
    "angle_from_image",
    "render_side_view",
    "read_image",
]

_PILE_CHOICES = ("auto", "dark", "light")


# =========================================================================================
# results
# =========================================================================================
@dataclass(frozen=True)
class FlankFit:
    """A least-squares line ``z = slope * x + intercept`` fitted to one flank.

    Attributes
    ----------
    slope : float
        dz/dx of the fitted line in the profile's own units (m/m for positions, px/px for
        images).  Its sign says which way the flank falls; the angle uses its magnitude.
    intercept : float
        z of the line at x = 0 (m for positions, px for images).
    angle_deg : float
        Inclination of the line, ``atan(|slope| * pixel_aspect)``, degrees.
    window : tuple of float
        ``(x_min, x_max)`` of the profile points used in the fit (m or px).
    z_window : tuple of float
        ``(z_lo, z_hi)``, the heights that bound the flank (m or px), see the module notes.
    n_points : int
        Profile points in the fit.
    slope_stderr : float
        Standard error of the slope from the regression (same units as ``slope``).  Profile
        points are not independent, so read it as a lower bound of the uncertainty.
    rmse : float
        Root-mean-square residual of the fit (m or px).
    r_squared : float
        Coefficient of determination of the fit.
    """

    slope: float
    intercept: float
    angle_deg: float
    window: tuple[float, float]
    z_window: tuple[float, float]
    n_points: int
    slope_stderr: float
    rmse: float
    r_squared: float

    def line(self, x) -> np.ndarray:
        """Height of the fitted line at ``x`` (array-like, same units as the profile)."""
        return self.slope * np.asarray(x, dtype=float) + self.intercept


@dataclass(frozen=True)
class SurfaceProfile:
    """The surface profile of a pile along one horizontal direction, and its flank line.

    Attributes
    ----------
    direction_deg : float
        Direction of the profile in the x-y plane, degrees counter-clockwise from +x.
    distance_m : numpy.ndarray, shape (B,)
        Horizontal distance of each profile bin's centre from the profile origin (the pile
        centre, or the origin of the flow axis for a slope), m.  Empty bins are left out.
    height_m : numpy.ndarray, shape (B,)
        Highest sphere top (``z + r``) in each bin, absolute z, m.
    n_particles : int
        Spheres inside the slab the profile was built from.
    fit : FlankFit
        Line fitted to the flank; ``fit.window`` is in m along ``distance_m``.
    """

    direction_deg: float
    distance_m: np.ndarray
    height_m: np.ndarray
    n_particles: int
    fit: FlankFit


@dataclass(frozen=True)
class ReposeResult:
    """Angle of repose of a conical pile measured from particle positions.

    Attributes
    ----------
    angle_deg : float
        Mean of the directional angles, degrees.
    directional_deg : dict of float to float
        Direction (degrees counter-clockwise from +x) -> angle of that flank, degrees.
    profiles : dict of float to SurfaceProfile
        Direction -> profile and fitted line, for figures.
    base_centre_m : tuple of float
        ``(x, y)`` of the pile centre the profiles start from, m.
    base_z_m : float
        Base level, m.
    apex_height_m : float
        Highest sphere top above ``base_z_m`` over all profiles, m.
    bin_width_m, slab_half_width_m : float
        Binning used, m.
    se_deg : float
        Within-pile standard error of ``angle_deg``, degrees: ``std_deg / sqrt(n_effective)``
        (module notes, "Flank statistics"); NaN for one flank.
    n_effective : float
        Effective number of independent flanks, in ``[1, n_flanks]`` (``n_flanks`` when the
        correlation between neighbouring flanks was not estimated or not positive).
    cone_apex_height_m : float
        Apex height above ``base_z_m`` of the cone through the fitted flanks (each flank line
        extrapolated to the apex position, mean over the flanks), m.
    cone_base_diameter_m : float
        Base diameter of that cone (twice the mean distance at which the flank lines reach
        ``base_z_m``), m.
    """

    angle_deg: float
    directional_deg: dict
    profiles: dict
    base_centre_m: tuple[float, float]
    base_z_m: float
    apex_height_m: float
    bin_width_m: float
    slab_half_width_m: float
    se_deg: float = math.nan
    n_effective: float = math.nan
    cone_apex_height_m: float = math.nan
    cone_base_diameter_m: float = math.nan

    @property
    def std_deg(self) -> float:
        """Sample standard deviation (``ddof=1``) of the flank angles, degrees (0 for one)."""
        values = list(self.directional_deg.values())
        return _sd(values) if len(values) > 1 else 0.0

    @property
    def n_flanks(self) -> int:
        """Number of flanks (profiles) the angle is the mean of."""
        return len(self.directional_deg)

    @property
    def apex_ratio(self) -> float:
        """``apex_height_m / cone_apex_height_m``: about 1 for a cone, lower for a flat top."""
        if not (math.isfinite(self.cone_apex_height_m) and self.cone_apex_height_m > 0):
            return math.nan
        return float(self.apex_height_m / self.cone_apex_height_m)

    def plot(self, ax=None):
        """Draw every profile and its flank line on ``ax`` (a new figure when None).

        Returns the matplotlib Axes.
        """
        ax = _new_axes(ax)
        for direction, prof in self.profiles.items():
            (h,) = ax.plot(prof.distance_m * 1e3, prof.height_m * 1e3, ".", ms=3)
            x = np.array(prof.fit.window)
            ax.plot(x * 1e3, prof.fit.line(x) * 1e3, "-", color=h.get_color(),
                    label=f"{direction:g} deg: {prof.fit.angle_deg:.2f} deg")
        ax.set_xlabel("distance from the pile centre (mm)")
        ax.set_ylabel("height (mm)")
        ax.set_title(f"angle of repose {self.angle_deg:.2f} deg")
        ax.legend(fontsize="small")
        return ax


@dataclass(frozen=True)
class SlopeResult:
    """Angle of the single slope left in a box (side-plate test), from particle positions.

    Attributes
    ----------
    angle_deg : float
        Inclination of the fitted flank line, degrees.
    profile : SurfaceProfile
        Profile along the flow direction (``distance_m`` is the coordinate along the flow
        direction, measured from the origin) and its fitted line.
    flow_direction : tuple of float
        Unit horizontal flow direction ``(x, y, z)`` used.
    base_z_m : float
        Base level (the box floor), m.
    top_height_m : float
        Highest sphere top above ``base_z_m``, m.
    bin_width_m : float
        Binning used, m.
    """

    angle_deg: float
    profile: SurfaceProfile
    flow_direction: tuple[float, float, float]
    base_z_m: float
    top_height_m: float
    bin_width_m: float

    def plot(self, ax=None):
        """Draw the profile and its flank line on ``ax`` (a new figure when None)."""
        ax = _new_axes(ax)
        prof = self.profile
        ax.plot(prof.distance_m * 1e3, prof.height_m * 1e3, ".", ms=3, label="profile")
        x = np.array(prof.fit.window)
        ax.plot(x * 1e3, prof.fit.line(x) * 1e3, "-", label=f"flank: {self.angle_deg:.2f} deg")
        ax.set_xlabel("distance along the flow direction (mm)")
        ax.set_ylabel("height (mm)")
        ax.legend(fontsize="small")
        return ax


@dataclass(frozen=True)
class StripsResult:
    """Angle of a slope measured in strips across its width (side-plate test).

    Attributes
    ----------
    angle_deg : float
        Mean of the strip angles, degrees.
    strip_deg : tuple of float, length K
        Angle of each strip, degrees, in order of the lateral coordinate.
    strips : tuple of SlopeResult, length K
        Profile and fitted line of each strip.
    lateral_edges_m : numpy.ndarray, shape (K + 1,)
        Edges of the strips in the lateral coordinate (see
        :func:`angle_from_positions_slope`), m.
    std_deg : float
        Sample standard deviation (``ddof=1``) of the strip angles, degrees; NaN for one.
    se_deg : float
        ``std_deg / sqrt(K)``, degrees; NaN for one strip.  The strips hold disjoint sets of
        sphere centres, but one straw can lie across two strips and the outflow moves the
        strips together, so read it as a lower bound.
    """

    angle_deg: float
    strip_deg: tuple
    strips: tuple
    lateral_edges_m: np.ndarray
    std_deg: float
    se_deg: float

    @property
    def n_strips(self) -> int:
        """Number of strips."""
        return len(self.strips)


@dataclass(frozen=True)
class ImageReposeResult:
    """Angle of repose measured from a side image of a pile.

    Image coordinates: ``x_px`` is the column index (pixel centres), ``z_px`` the height in
    pixels above the image's bottom edge (``z_px = n_rows - row`` of the top edge of the
    topmost pile pixel in a column).  The flank lines are fitted in these coordinates.

    Attributes
    ----------
    angle_deg : float
        Mean of the left and right flank angles, degrees.
    left_deg, right_deg : float
        Angle of the flank left and right of the apex in the image, degrees.
    left, right : FlankFit
        The fitted lines, ``z_px = slope * x_px + intercept``.
    boundary_x_px, boundary_z_px : numpy.ndarray, shape (N,)
        The upper boundary of the pile, one point per image column the pile occupies.
    apex_x_px : float
        Column that separates the two flanks.
    base_z_px : tuple of float
        Base level of the left and right flank (the lowest boundary point on each side).
    pile : str
        Polarity used, ``"dark"`` (pile darker than the background) or ``"light"``.
    threshold : float
        Otsu threshold on the (smoothed) grayscale image, in its units (0 to 1 for integer
        images, which are scaled by ``img_as_float``).
    size_px : tuple of int
        ``(n_rows, n_cols)`` of the image.
    pixel_aspect : float
        Pixel height / pixel width used for the angles.
    mask : numpy.ndarray of bool, shape (n_rows, n_cols)
        The pile region (largest connected region, holes filled).
    """

    angle_deg: float
    left_deg: float
    right_deg: float
    left: FlankFit
    right: FlankFit
    boundary_x_px: np.ndarray
    boundary_z_px: np.ndarray
    apex_x_px: float
    base_z_px: tuple[float, float]
    pile: str
    threshold: float
    size_px: tuple[int, int]
    pixel_aspect: float
    mask: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        """The angles and image facts as plain JSON-ready values."""
        return {
            "angle_deg": float(self.angle_deg),
            "left_deg": float(self.left_deg),
            "right_deg": float(self.right_deg),
            "pile": self.pile,
            "size_px": [int(self.size_px[0]), int(self.size_px[1])],
            "threshold": float(self.threshold),
        }

    def plot(self, ax=None, image=None):
        """Draw ``image`` (if given), the boundary and the two flank lines on ``ax``.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Axes to draw on; a new figure when None.
        image : array of shape (H, W) or (H, W, 3|4), optional
            The measured image; the pile mask is shown when None.

        Returns
        -------
        matplotlib Axes
        """
        ax = _new_axes(ax)
        n_rows = self.size_px[0]
        shown = self.mask if image is None else image
        if np.ndim(shown) == 2:
            ax.imshow(shown, cmap="gray", interpolation="nearest")
        else:
            ax.imshow(shown, interpolation="nearest")

        def row(z):  # height above the bottom edge -> imshow row coordinate
            return n_rows - 0.5 - np.asarray(z, dtype=float)

        ax.plot(self.boundary_x_px, row(self.boundary_z_px), "-", color="tab:cyan", lw=1,
                label="boundary")
        for name, fit, colour in (("left", self.left, "tab:red"),
                                  ("right", self.right, "tab:orange")):
            x = np.array(fit.window)
            ax.plot(x, row(fit.line(x)), "-", color=colour, lw=2,
                    label=f"{name} flank {fit.angle_deg:.2f} deg")
        ax.set_title(f"angle of repose {self.angle_deg:.2f} deg")
        ax.set_xlim(-0.5, self.size_px[1] - 0.5)
        ax.set_ylim(n_rows - 0.5, -0.5)
        ax.legend(fontsize="small", loc="upper right")
        return ax


# =========================================================================================
# validation helpers
# =========================================================================================
def _float_param(value: Any, name: str, func: str, *, low: float | None = None,
                 low_open: bool = False, high: float | None = None, high_open: bool = True,
                 accepted: str = "") -> float:
    if isinstance(value, (bool, np.bool_)):
        out = math.nan
    else:
        try:
            out = float(value)
        except (TypeError, ValueError):
            out = math.nan
    ok = math.isfinite(out)
    if ok and low is not None:
        ok = out > low if low_open else out >= low
    if ok and high is not None:
        ok = out < high if high_open else out <= high
    if not ok:
        what = accepted or "a finite float"
        raise ConfigError(
            f"The {name!r} parameter of {func} must be {what}. Got {value!r} instead."
        )
    return out


def _angles_param(value: Any, name: str, func: str, example: str, distinct: bool) -> list[float]:
    """A non-empty sequence of finite angles in degrees (pairwise distinct if asked)."""
    try:
        out = [float(d) for d in np.atleast_1d(np.asarray(value, dtype=float))]
    except (TypeError, ValueError):
        out = []
    if not out or not all(math.isfinite(d) for d in out) or (distinct and len(set(out)) != len(out)):
        raise ConfigError(
            f"The {name!r} parameter of {func} must be a non-empty sequence of "
            f"{'distinct ' if distinct else ''}finite angles in degrees, for example {example}. "
            f"Got {value!r} instead."
        )
    return out


def _xy_param(value: Any, name: str, func: str) -> tuple[float, float]:
    """A pair (x, y) of finite floats, m."""
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        x = y = math.nan
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(
            f"The {name!r} parameter of {func} must be a pair (x, y) of finite "
            f"floats, m. Got {value!r} instead."
        )
    return x, y


def _apex(x: np.ndarray, z: np.ndarray, min_tol: float) -> tuple[float, float]:
    """Top height of a side profile and the position of its apex: the median ``x`` of the
    points within 2 % of the profile's height (at least ``min_tol``) below the top."""
    z_top = float(z.max())
    tol = max(min_tol, 0.02 * (z_top - float(z.min())))
    return z_top, float(np.median(x[z >= z_top - tol]))


def _fractions(top: Any, toe: Any, func: str) -> tuple[float, float]:
    top = _float_param(top, "exclude_top_fraction", func, low=0.0, high=1.0,
                       accepted="a float in [0, 1)")
    toe = _float_param(toe, "exclude_toe_fraction", func, low=0.0, high=1.0,
                       accepted="a float in [0, 1)")
    if top + toe > 0.9:
        raise ConfigError(
            f"The 'exclude_top_fraction' and 'exclude_toe_fraction' parameters of {func} must "
            f"leave at least 10 % of the pile height to fit (their sum must be at most 0.9). "
            f"Got {top!r} + {toe!r} = {top + toe!r} instead."
        )
    return top, toe


def _spheres(centres_m: Any, radii_m: Any, func: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        c = np.asarray(centres_m, dtype=float)
    except (TypeError, ValueError):
        raise DataError(
            f"The 'centres_m' argument of {func} must be an array of shape (S, 3), m. "
            f"Got an object of type {type(centres_m).__name__} that is not numeric."
        ) from None
    if c.ndim != 2 or c.shape[1] != 3:
        raise DataError(
            f"The 'centres_m' argument of {func} must be an array of shape (S, 3), m. "
            f"Got shape {c.shape} instead."
        )
    try:
        r = np.asarray(radii_m, dtype=float)
    except (TypeError, ValueError):
        raise DataError(
            f"The 'radii_m' argument of {func} must be an array of shape (S,), m, or one "
            f"number. Got an object of type {type(radii_m).__name__} that is not numeric."
        ) from None
    if r.ndim == 0:
        r = np.full(c.shape[0], float(r))
    if r.shape != (c.shape[0],):
        raise DataError(
            f"The 'radii_m' argument of {func} must have shape ({c.shape[0]},) to match "
            f"'centres_m' of shape {c.shape}. Got shape {r.shape} instead."
        )
    if c.shape[0] == 0:
        raise DataError(f"The 'centres_m' argument of {func} holds no spheres.")
    if not np.all(np.isfinite(c)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(c), axis=1))[0])
        raise DataError(
            f"The 'centres_m' argument of {func} must be finite. Row {bad} is {c[bad].tolist()}."
        )
    if not np.all(np.isfinite(r) & (r > 0)):
        bad = int(np.flatnonzero(~(np.isfinite(r) & (r > 0)))[0])
        raise DataError(
            f"The 'radii_m' argument of {func} must hold finite positive radii, m. "
            f"Entry {bad} is {r[bad]!r}."
        )
    return c, r


def _new_axes(ax):
    if ax is not None:
        return ax
    from matplotlib.figure import Figure

    return Figure(figsize=(7, 4.5), layout="constrained").add_subplot()


# =========================================================================================
# the flank fit shared by both methods
# =========================================================================================
class _Line(tuple):
    """Least-squares line ``z = slope x + intercept`` with the slope's standard error."""

    slope = property(lambda self: self[0])
    intercept = property(lambda self: self[1])
    stderr = property(lambda self: self[2])
    rvalue = property(lambda self: self[3])


def _line_fit(x: np.ndarray, z: np.ndarray) -> _Line:
    """Ordinary least squares of ``z`` on ``x`` (as ``scipy.stats.linregress``) with exactly
    rounded sums (``math.fsum``), so that a pile gives the same angle on every CPU: NumPy's
    reductions and BLAS products change their summation order with the instruction set."""
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    n = x.size
    if n < 2:
        return _Line((math.nan, math.nan, math.nan, math.nan))
    mx = math.fsum(x.tolist()) / n
    mz = math.fsum(z.tolist()) / n
    dx = x - mx
    dz = z - mz
    sxx = math.fsum((dx * dx).tolist())
    szz = math.fsum((dz * dz).tolist())
    sxz = math.fsum((dx * dz).tolist())
    if not sxx > 0:
        return _Line((math.nan, math.nan, math.nan, math.nan))
    slope = sxz / sxx
    intercept = mz - slope * mx
    r = sxz / math.sqrt(sxx * szz) if szz > 0 else 0.0
    r = max(-1.0, min(1.0, r))
    stderr = math.sqrt(max(0.0, (1.0 - r * r) * szz / sxx / (n - 2))) if n > 2 else 0.0
    return _Line((slope, intercept, stderr, r))


def _mean(values) -> float:
    """Exactly rounded mean (the same bits on every CPU)."""
    v = [float(a) for a in values]
    return math.fsum(v) / len(v) if v else math.nan


def _sd(values) -> float:
    """Sample standard deviation (ddof 1) with exactly rounded sums."""
    v = np.asarray([float(a) for a in values])
    if v.size < 2:
        return math.nan
    d = v - _mean(v)
    return math.sqrt(math.fsum((d * d).tolist()) / (v.size - 1))


def _fit_flank(x: np.ndarray, z: np.ndarray, z_base: float, z_apex: float, top: float,
               toe: float, *, what: str, min_points: int, aspect: float = 1.0) -> FlankFit:
    """Fit ``z = a x + b`` to the flank of the profile ``(x, z)``; see the module notes.

    ``x`` and ``z`` hold one side of the profile only (the heights fall monotonically on
    average from the apex towards the toe).  Raises DataError naming ``what`` when the flank
    has fewer than ``min_points`` points or no slope.
    """
    span = z_apex - z_base
    if not span > 0:
        raise DataError(f"The {what} has no height: its top is not above its base.")
    z_lo = z_base + toe * span
    z_hi = z_base + (1.0 - top) * span
    mask = (z >= z_lo) & (z <= z_hi)
    if mask.sum() < min_points:
        raise DataError(
            f"The {what} has {int(mask.sum())} profile points between heights {z_lo:.6g} and "
            f"{z_hi:.6g}; at least {min_points} are needed. The pile is too small for the "
            f"resolution (bin width or image size) or the exclusion fractions are too large."
        )
    fit = _line_fit(x[mask], z[mask])
    for _ in range(10):
        if not (math.isfinite(fit.slope) and fit.slope != 0.0):
            break
        x_a = (z_hi - fit.intercept) / fit.slope
        x_b = (z_lo - fit.intercept) / fit.slope
        new = (x >= min(x_a, x_b)) & (x <= max(x_a, x_b))
        if new.sum() < min_points or np.array_equal(new, mask):
            break
        mask = new
        fit = _line_fit(x[mask], z[mask])
    if not (math.isfinite(fit.slope) and fit.slope != 0.0):
        raise DataError(f"The {what} is flat: the fitted line has no slope.")
    resid = z[mask] - (fit.slope * x[mask] + fit.intercept)
    return FlankFit(
        slope=float(fit.slope),
        intercept=float(fit.intercept),
        angle_deg=math.degrees(detmath.atan2(abs(fit.slope) * aspect, 1.0)),
        window=(float(x[mask].min()), float(x[mask].max())),
        z_window=(float(z_lo), float(z_hi)),
        n_points=int(mask.sum()),
        slope_stderr=float(fit.stderr),
        rmse=float(np.sqrt(np.mean(resid**2))),
        r_squared=float(fit.rvalue**2),
    )


def _binned_max(s: np.ndarray, top: np.ndarray, bin_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Highest ``top`` in bins of ``s`` of width ``bin_width``; bin centres and maxima."""
    idx = np.floor(s / bin_width).astype(np.int64)
    offset = idx.min()
    idx -= offset
    height = np.full(idx.max() + 1, -np.inf)
    np.maximum.at(height, idx, top)
    keep = np.isfinite(height)
    centres = (np.arange(height.size) + offset + 0.5) * bin_width
    return centres[keep], height[keep]


def _flank_statistics(angles: dict) -> tuple[float, float]:
    """``(se_deg, n_effective)`` of the mean of the flank angles ``{facing_deg: angle_deg}``.

    See the module notes, "Flank statistics": an effective-sample-size correction from the
    circular autocorrelation when the facings are equally spaced round the circle, else
    ``n_effective = n`` (the standard error is then a lower bound).
    """
    facing = np.array([float(d) % 360.0 for d in angles], dtype=float)
    order = np.argsort(facing)
    a = np.array(list(angles.values()), dtype=float)[order]
    n = a.size
    if n < 2:
        return math.nan, float(n)
    sd = _sd(a)
    gaps = np.diff(np.append(facing[order], facing[order][0] + 360.0))
    n_eff = float(n)
    dev = a - _mean(a)
    c0 = math.fsum((dev * dev).tolist())
    if n >= 3 and c0 > 0.0 and np.allclose(gaps, 360.0 / n, rtol=0.0, atol=1e-6):
        tau = 1.0
        for k in range(1, n // 2 + 1):
            rho = math.fsum((dev * np.roll(dev, -k)).tolist()) / c0
            if rho <= 0.0:
                break
            tau += rho if 2 * k == n else 2.0 * rho
        n_eff = float(min(n, max(1.0, n / tau)))
    return sd / math.sqrt(n_eff), n_eff


def _cone_through_flanks(profiles: dict, base_z: float) -> tuple[float, float]:
    """``(apex height above base_z, base diameter)`` of the cone through the flank lines, m.

    Every profile's ``distance_m`` is measured from the apex position (silhouettes) or the
    pile centre (slabs), so a flank line's intercept is its height at the apex.
    """
    heights = np.array([p.fit.intercept - base_z for p in profiles.values()], dtype=float)
    slopes = np.array([abs(p.fit.slope) for p in profiles.values()], dtype=float)
    apex = float(heights.mean())
    base = float(2.0 * np.mean(heights / slopes)) if np.all(slopes > 0) else math.nan
    return apex, base


def _repose_result(angles: dict, profiles: dict, *, centre: tuple[float, float], base_z: float,
                   apex_z: float, bin_width: float, half_width: float) -> ReposeResult:
    se, n_eff = _flank_statistics(angles)
    cone_h, cone_d = _cone_through_flanks(profiles, base_z)
    return ReposeResult(
        angle_deg=_mean(angles.values()),
        directional_deg=angles,
        profiles=profiles,
        base_centre_m=centre,
        base_z_m=base_z,
        apex_height_m=apex_z - base_z,
        bin_width_m=bin_width,
        slab_half_width_m=half_width,
        se_deg=se,
        n_effective=n_eff,
        cone_apex_height_m=cone_h,
        cone_base_diameter_m=cone_d,
    )


# =========================================================================================
# (a) from particle positions
# =========================================================================================
def angle_from_positions(
    centres_m,
    radii_m,
    base_centre_m: Sequence[float] | None = None,
    base_z_m: float = 0.0,
    directions_deg: Sequence[float] = (0.0, 90.0, 180.0, 270.0),
    bin_width_m: float | None = None,
    exclude_top_fraction: float = 0.2,
    exclude_toe_fraction: float = 0.2,
    base_radius_m: float | None = None,
    slab_half_width_m: float | None = None,
) -> ReposeResult:
    """Angle of repose of a conical pile from the positions of its spheres.

    For each direction the spheres in a vertical slab through the pile centre along that
    direction (``|offset across the slab| <= slab_half_width_m``, distance along it >= 0)
    give a surface profile: the highest sphere top ``z + r`` in bins of horizontal distance
    from the centre.  A least-squares line is fitted to the flank of each profile (the
    heights between ``exclude_toe_fraction`` and ``1 - exclude_top_fraction`` of the pile
    height above ``base_z_m``, see the module notes) and the angle is ``atan(|slope|)``.

    Parameters
    ----------
    centres_m : array of shape (S, 3)
        Sphere centres, m (every sphere of every multi-sphere body one row; z up).
    radii_m : array of shape (S,) or float
        Sphere radii, m.
    base_centre_m : pair of float, optional
        ``(x, y)`` of the pile centre (the centre of the base disc), m.  Default: the mean
        ``(x, y)`` of the spheres on or above the base.
    base_z_m : float, optional
        Height of the base the pile stands on, m.  Spheres whose centre is below it (fallen
        off the base disc) are ignored.
    directions_deg : sequence of float, optional
        Horizontal directions of the profiles, degrees counter-clockwise from +x.  The
        default, four perpendicular directions, is the lifting-cylinder convention.
    bin_width_m : float, optional
        Width of the profile bins, m.  Default: the mean sphere diameter.
    exclude_top_fraction : float, optional
        Fraction of the pile height left out at the rounded top, in [0, 1).
    exclude_toe_fraction : float, optional
        Fraction of the pile height left out at the toe, in [0, 1).
    base_radius_m : float, optional
        Radius of the base disc, m; spheres farther from the centre are ignored.
    slab_half_width_m : float, optional
        Half-width of the slab across each direction, m.  Default: two mean sphere diameters.

    Returns
    -------
    ReposeResult
        ``angle_deg`` (mean over directions), ``directional_deg``, the profiles and fits,
        ``std_deg``, ``se_deg`` and ``n_effective`` (module notes, "Flank statistics"), and the
        cone through the flanks (``cone_apex_height_m``, ``apex_ratio``).

    Raises
    ------
    DataError
        Bad positions or radii, or a profile with too few points on its flank.
    ConfigError
        A bad option value.
    """
    func = "angle_from_positions"
    c, r = _spheres(centres_m, radii_m, func)
    top, toe = _fractions(exclude_top_fraction, exclude_toe_fraction, func)
    base_z = _float_param(base_z_m, "base_z_m", func)
    mean_d = 2.0 * float(r.mean())
    bin_w = mean_d if bin_width_m is None else _float_param(
        bin_width_m, "bin_width_m", func, low=0.0, low_open=True, accepted="a float > 0, m")
    half_w = 2.0 * mean_d if slab_half_width_m is None else _float_param(
        slab_half_width_m, "slab_half_width_m", func, low=0.0, low_open=True,
        accepted="a float > 0, m")
    dirs = _angles_param(directions_deg, "directions_deg", func, "(0, 90, 180, 270)", distinct=True)

    on_base = c[:, 2] >= base_z
    if base_centre_m is None:
        if not on_base.any():
            raise DataError(f"No sphere of {func} has its centre at or above base_z_m={base_z}.")
        cx, cy = (float(v) for v in c[on_base, :2].mean(axis=0))
    else:
        cx, cy = _xy_param(base_centre_m, "base_centre_m", func)
    dx, dy = c[:, 0] - cx, c[:, 1] - cy
    keep = on_base
    if base_radius_m is not None:
        base_r = _float_param(base_radius_m, "base_radius_m", func, low=0.0, low_open=True,
                              accepted="a float > 0, m")
        keep = keep & (np.hypot(dx, dy) <= base_r)
    tops = c[:, 2] + r

    raw = {}
    for d in dirs:
        th = math.radians(d)
        along = dx * math.cos(th) + dy * math.sin(th)
        across = -dx * math.sin(th) + dy * math.cos(th)
        sel = keep & (along >= 0.0) & (np.abs(across) <= half_w)
        if sel.sum() < 3:
            raise DataError(
                f"The slab of {func} in direction {d:g} deg holds {int(sel.sum())} spheres "
                f"(half-width {half_w:.4g} m from centre ({cx:.4g}, {cy:.4g}) m); "
                f"at least 3 are needed. Check base_centre_m and slab_half_width_m."
            )
        s, h = _binned_max(along[sel], tops[sel], bin_w)
        raw[d] = (s, h, int(sel.sum()))
    apex = max(float(h.max()) for _, h, _ in raw.values())

    profiles, angles = {}, {}
    for d, (s, h, n) in raw.items():
        fit = _fit_flank(s, h, base_z, float(h.max()), top, toe,
                         what=f"profile in direction {d:g} deg", min_points=3)
        profiles[d] = SurfaceProfile(direction_deg=d, distance_m=s, height_m=h,
                                     n_particles=n, fit=fit)
        angles[d] = fit.angle_deg
    return _repose_result(angles, profiles, centre=(cx, cy), base_z=base_z, apex_z=apex,
                          bin_width=bin_w, half_width=half_w)


def angle_from_silhouettes(
    centres_m,
    radii_m,
    view_directions_deg: Sequence[float] = (0.0, 90.0),
    base_z_m: float = 0.0,
    bin_width_m: float | None = None,
    exclude_top_fraction: float = 0.2,
    exclude_toe_fraction: float = 0.15,
    base_centre_m: Sequence[float] | None = None,
    base_radius_m: float | None = None,
) -> ReposeResult:
    """Angle of repose of a pile from its silhouettes in horizontal side views.

    What a camera sees, computed from the positions: for a view along ``t`` (degrees from
    +x; the image's right is ``(sin t, -cos t)``, as in :func:`render_side_view`) the
    silhouette's top at image coordinate ``u`` is the highest point of any sphere over the
    whole depth, ``max_i z_i + sqrt(r_i^2 - (u - u_i)^2)``, sampled every ``bin_width_m``.
    As :func:`angle_from_image` does with a photo, the silhouette is split at the apex
    (the median ``u`` of the samples within 2 % of the height below the top), each side is
    fitted between ``exclude_toe_fraction`` and ``1 - exclude_top_fraction`` of the height
    above that side's lowest sample, and the angle is the mean over the flanks.  The two
    default views give four flanks, keyed by the direction they face (view 0: right flank
    270 deg, left 90 deg; view 90: right 0 deg, left 180 deg).

    The slab profiles of :func:`angle_from_positions` are sections through the centre; a
    silhouette is the envelope over the whole depth.  On an irregular pile they differ
    (docs/validation.md, section 4.3); this function is the reference a side photo of the
    pile is compared with.

    Parameters
    ----------
    centres_m, radii_m
        Sphere centres (S, 3) and radii (S,) or one radius, m.
    view_directions_deg : sequence of float, optional
        Horizontal viewing directions, degrees counter-clockwise from +x.
    base_z_m : float, optional
        Base level, m: spheres whose centre lies below it are left out.
    bin_width_m : float, optional
        Sampling step of the silhouette, m.  Default: a tenth of the mean sphere radius,
        about the pixel size of a photo of a pile (a coarser step can miss the lowest point
        of a flank, which moves the flank window; docs/validation.md, section 4.4).
    exclude_top_fraction, exclude_toe_fraction : float, optional
        The flank window, as in :func:`angle_from_image` (defaults the same).
    base_centre_m, base_radius_m : optional
        Keep only spheres within ``base_radius_m`` of ``base_centre_m`` (x, y), m.

    Returns
    -------
    ReposeResult
        ``angle_deg``, ``directional_deg`` (flank direction -> angle), ``profiles`` (one per
        flank; ``distance_m`` is the distance from the apex along the image's horizontal),
        ``std_deg``, ``se_deg`` and ``n_effective`` (module notes, "Flank statistics"), and the
        cone through the flanks (``cone_apex_height_m``, ``apex_ratio``).

    Raises
    ------
    DataError
        Bad positions or radii, no sphere above the base, or a flank with fewer than 5
        samples.
    ConfigError
        A bad option value.
    """
    func = "angle_from_silhouettes"
    c, r = _spheres(centres_m, radii_m, func)
    top, toe = _fractions(exclude_top_fraction, exclude_toe_fraction, func)
    base_z = _float_param(base_z_m, "base_z_m", func)
    step = 0.1 * float(r.mean()) if bin_width_m is None else _float_param(
        bin_width_m, "bin_width_m", func, low=0.0, low_open=True, accepted="a float > 0, m")
    views = _angles_param(view_directions_deg, "view_directions_deg", func, "(0, 90)", distinct=False)
    cx, cy = (0.0, 0.0) if base_centre_m is None else _xy_param(base_centre_m, "base_centre_m", func)
    keep = c[:, 2] >= base_z
    if base_radius_m is not None:
        base_r = _float_param(base_radius_m, "base_radius_m", func, low=0.0, low_open=True,
                              accepted="a float > 0, m")
        keep &= np.hypot(c[:, 0] - cx, c[:, 1] - cy) <= base_r
    if keep.sum() < 3:
        raise DataError(f"{func}: {int(keep.sum())} spheres lie on the base; at least 3 are needed.")
    c, r = c[keep], r[keep]

    profiles, angles = {}, {}
    apex_z = -np.inf
    for t in views:
        th = math.radians(t)
        u = c[:, 0] * math.sin(th) - c[:, 1] * math.cos(th)
        # exact silhouette top on a grid of step `step`: every sphere raises the samples it covers
        lo = math.floor(float((u - r).min()) / step)
        n = math.ceil(float((u + r).max()) / step) - lo + 1
        grid = (lo + np.arange(n)) * step
        height = np.full(n, -np.inf)
        first = np.ceil((u - r) / step).astype(np.int64) - lo
        count = np.floor((u + r) / step).astype(np.int64) - lo - first + 1
        idx = np.repeat(first, count) + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
        sph = np.repeat(np.arange(u.size), count)
        dz = np.sqrt(np.maximum(r[sph] ** 2 - (grid[idx] - u[sph]) ** 2, 0.0))
        np.maximum.at(height, idx, c[sph, 2] + dz)
        ok = np.isfinite(height)
        x, z = grid[ok], height[ok]
        z_top, x_apex = _apex(x, z, step)
        apex_z = max(apex_z, z_top)
        for side, sel, facing in (("left", x < x_apex, t + 90.0), ("right", x > x_apex, t - 90.0)):
            facing = facing % 360.0
            what = f"{side} flank of the silhouette seen along {t:g} deg"
            if sel.sum() < 5:
                raise DataError(f"The {what} has {int(sel.sum())} samples; at least 5 are needed.")
            dist = np.abs(x[sel] - x_apex)
            fit = _fit_flank(dist, z[sel], float(z[sel].min()), z_top, top, toe, what=what, min_points=5)
            profiles[facing] = SurfaceProfile(direction_deg=facing, distance_m=dist, height_m=z[sel],
                                              n_particles=int(u.size), fit=fit)
            angles[facing] = fit.angle_deg
    return _repose_result(angles, profiles, centre=(cx, cy), base_z=base_z, apex_z=apex_z,
                          bin_width=step, half_width=math.inf)


def angle_from_views(
    centres_m,
    radii_m,
    n_views: int = 8,
    base_z_m: float = 0.0,
    bin_width_m: float | None = None,
    exclude_top_fraction: float = 0.2,
    exclude_toe_fraction: float = 0.15,
    base_centre_m: Sequence[float] | None = None,
    base_radius_m: float | None = None,
) -> ReposeResult:
    """Angle of repose from side views all round the pile, as an experimenter walking round
    it with a camera would photograph it.

    ``n_views`` silhouettes (:func:`angle_from_silhouettes`) seen along the azimuths
    ``k * 180 / n_views`` deg, ``k = 0 .. n_views - 1``; each view shows two flanks, facing
    ``view + 90`` and ``view - 90`` deg, so the ``2 n_views`` flanks face directions
    ``180 / n_views`` deg apart all round the pile, each fitted as a photo's flank is.  The
    angle is the mean of the flank angles; ``std_deg`` is their sample standard deviation
    and ``se_deg`` the within-pile standard error of the mean,

        se_deg = std_deg / sqrt(n_eff),  n_eff = 2 n_views / (1 + 2 sum_k rho_k),

    with ``rho_k`` the circular autocorrelation of the flank angles at a lag of ``k`` flanks,
    summed over the initial run of positive lags (module notes, "Flank statistics").  Views
    close together share the spheres on their outlines, so their flanks are positively
    correlated and ``n_eff`` is below the flank count; ``SD / sqrt(2 n_views)`` would
    understate the error.

    With an even ``n_views`` the four flanks facing 0, 90, 180 and 270 deg are among them
    (the BRIEF's four perpendicular directions); ``n_views=2`` is the two perpendicular
    views of :func:`angle_from_silhouettes`' default.

    Parameters
    ----------
    centres_m, radii_m
        Sphere centres (S, 3) and radii (S,) or one radius, m.
    n_views : int, optional
        Number of side views, in [1, 180] (azimuths at least 1 deg apart).
    base_z_m, bin_width_m, exclude_top_fraction, exclude_toe_fraction, base_centre_m, base_radius_m
        As in :func:`angle_from_silhouettes`.

    Returns
    -------
    ReposeResult
        ``angle_deg``, ``std_deg``, ``se_deg``, ``n_effective``, ``n_flanks`` (``2 n_views``),
        ``directional_deg`` (flank direction, deg -> angle, deg) and the profiles.

    Raises
    ------
    DataError
        As :func:`angle_from_silhouettes`.
    ConfigError
        A bad option value.
    """
    func = "angle_from_views"
    if isinstance(n_views, (bool, np.bool_)) or not isinstance(n_views, (int, np.integer)) \
            or not 1 <= int(n_views) <= 180:
        raise ConfigError(
            f"The 'n_views' parameter of {func} must be an int in [1, 180] (views at least "
            f"1 deg apart). Got {n_views!r} instead."
        )
    n = int(n_views)
    views = [k * 180.0 / n for k in range(n)]
    return angle_from_silhouettes(centres_m, radii_m, view_directions_deg=views, base_z_m=base_z_m,
                                  bin_width_m=bin_width_m, exclude_top_fraction=exclude_top_fraction,
                                  exclude_toe_fraction=exclude_toe_fraction,
                                  base_centre_m=base_centre_m, base_radius_m=base_radius_m)


def require_cone(result: ReposeResult, min_apex_ratio: float, *, test_name: str,
                 option_name: str = "min_apex_ratio") -> None:
    """Raise DataError when the measured heap is not a cone (module notes, "Cone check").

    Parameters
    ----------
    result : ReposeResult
        A measured pile (its ``apex_height_m`` and ``cone_apex_height_m``).
    min_apex_ratio : float
        Smallest accepted ``apex_height_m / cone_apex_height_m``, in [0, 1]; 0 turns the
        check off.  A limit ``L`` refuses a truncated cone whose flat top is wider than
        ``1 - L`` of its base diameter (module notes, "Cone check").
    test_name : str
        Named in the message (the virtual test, e.g. ``"lifting-cylinder"``).
    option_name : str, optional
        The option the message tells the user to change.

    Raises
    ------
    DataError
        The heap's top is below ``min_apex_ratio`` of the apex of the cone through its
        flanks; the message names the test, the heap's height and base (mm) and the option.
    ConfigError
        ``min_apex_ratio`` outside [0, 1].
    """
    limit = _float_param(min_apex_ratio, option_name, "require_cone", low=0.0, high=1.0,
                         high_open=False, accepted="a float in [0, 1] (0: no check)")
    if limit <= 0.0:
        return
    ratio = result.apex_ratio
    if not math.isfinite(ratio):
        raise DataError(
            f"The heap of the {test_name} test cannot be checked for a cone: the flank lines "
            f"through it meet {result.cone_apex_height_m * 1e3:.1f} mm above the base. Set the "
            f"option {option_name}=0 to measure it without the check."
        )
    if ratio < limit:
        raise DataError(
            f"The heap of the {test_name} test is not a cone and is not measured as one: its "
            f"top stands {result.apex_height_m * 1e3:.1f} mm above the base, "
            f"{ratio:.2f} of the {result.cone_apex_height_m * 1e3:.1f} mm apex of the cone "
            f"through its {result.n_flanks} fitted flanks (flank angle "
            f"{result.angle_deg:.1f} deg, base {result.cone_base_diameter_m * 1e3:.1f} mm "
            f"across); at least {limit:g} is required ({option_name}), which refuses a flat "
            f"top wider than {1.0 - limit:.2g} of the base. Such a heap did not slump into a "
            f"cone of repose (a fill lower than the cone its angle needs on this base leaves a "
            f"plateau): fill the tube higher, or lower the option {option_name} (0 turns the "
            f"check off)."
        )


def angle_from_positions_slope(
    centres_m,
    radii_m,
    flow_direction: Sequence[float] = (1.0, 0.0, 0.0),
    base_z_m: float = 0.0,
    bin_width_m: float | None = None,
    exclude_top_fraction: float = 0.2,
    exclude_toe_fraction: float = 0.2,
    lateral_range_m: Sequence[float] | None = None,
) -> SlopeResult:
    """Angle of the one slope left in a box after a side plate was lifted (side-plate test).

    The profile is the highest sphere top ``z + r`` in bins of the horizontal coordinate
    ``s = (x, y, z) . flow_direction`` (the silhouette seen across the flow), optionally
    only of the spheres whose lateral coordinate lies in ``lateral_range_m`` (to leave out
    the spheres against the side walls).  The line is fitted on the middle part of the
    slope, between ``exclude_toe_fraction`` and ``1 - exclude_top_fraction`` of its height
    above ``base_z_m`` (see the module notes); spheres that flowed out and lie spread on the
    floor fall below the toe window.  The sign of the slope is not checked: a slope that
    rises along ``flow_direction`` gives the same angle (``profile.fit.slope`` shows it).

    Parameters
    ----------
    centres_m : array of shape (S, 3)
        Sphere centres, m (z up).
    radii_m : array of shape (S,) or float
        Sphere radii, m.
    flow_direction : sequence of 2 or 3 floats, optional
        Horizontal direction in which the material flowed out (towards the lifted plate);
        normalised here.  A non-zero z component is refused.
    base_z_m : float, optional
        Height of the box floor, m; spheres whose centre is below it are ignored.
    bin_width_m : float, optional
        Width of the profile bins, m.  Default: the mean sphere diameter.
    exclude_top_fraction, exclude_toe_fraction : float, optional
        Fractions of the slope height left out at the top and at the toe, in [0, 1).
    lateral_range_m : pair of float, optional
        ``(low, high)`` of the lateral coordinate ``s_lat = (x, y) . (-u_y, u_x)``, m, with
        ``u`` the flow direction.  Default: every sphere.

    Returns
    -------
    SlopeResult

    Raises
    ------
    DataError
        Bad positions, or a slope with too few profile points.
    ConfigError
        A bad option value.
    """
    func = "angle_from_positions_slope"
    c, r = _spheres(centres_m, radii_m, func)
    top, toe = _fractions(exclude_top_fraction, exclude_toe_fraction, func)
    base_z = _float_param(base_z_m, "base_z_m", func)
    try:
        u = np.asarray(flow_direction, dtype=float).ravel()
    except (TypeError, ValueError):
        u = np.array([math.nan])
    if u.size == 2:
        u = np.append(u, 0.0)
    norm = float(np.hypot(u[0], u[1])) if u.size == 3 and np.all(np.isfinite(u)) else 0.0
    if u.size != 3 or norm == 0.0 or abs(u[2]) > 1e-9 * max(norm, 1.0):
        raise ConfigError(
            f"The 'flow_direction' parameter of {func} must be a horizontal direction "
            f"(x, y) or (x, y, 0) of finite floats, not zero. Got {flow_direction!r} instead."
        )
    ux, uy = u[0] / norm, u[1] / norm
    bin_w = 2.0 * float(r.mean()) if bin_width_m is None else _float_param(
        bin_width_m, "bin_width_m", func, low=0.0, low_open=True, accepted="a float > 0, m")

    keep = c[:, 2] >= base_z
    s = c[:, 0] * ux + c[:, 1] * uy
    if lateral_range_m is not None:
        try:
            lo, hi = (float(v) for v in lateral_range_m)
        except (TypeError, ValueError):
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ConfigError(
                f"The 'lateral_range_m' parameter of {func} must be a pair (low, high) of "
                f"finite floats with low < high, m. Got {lateral_range_m!r} instead."
            )
        lat = -c[:, 0] * uy + c[:, 1] * ux
        keep = keep & (lat >= lo) & (lat <= hi)
    if keep.sum() < 3:
        raise DataError(
            f"{func} found {int(keep.sum())} spheres above base_z_m={base_z} (and inside "
            f"lateral_range_m); at least 3 are needed."
        )
    dist, h = _binned_max(s[keep], (c[:, 2] + r)[keep], bin_w)
    fit = _fit_flank(dist, h, base_z, float(h.max()), top, toe, what="slope profile",
                     min_points=3)
    direction = math.degrees(math.atan2(uy, ux))
    profile = SurfaceProfile(direction_deg=direction, distance_m=dist, height_m=h,
                             n_particles=int(keep.sum()), fit=fit)
    return SlopeResult(
        angle_deg=fit.angle_deg,
        profile=profile,
        flow_direction=(float(ux), float(uy), 0.0),
        base_z_m=base_z,
        top_height_m=float(h.max()) - base_z,
        bin_width_m=bin_w,
    )


def angle_from_slope_strips(
    centres_m,
    radii_m,
    lateral_range_m: Sequence[float],
    n_strips: int = 4,
    flow_direction: Sequence[float] = (1.0, 0.0, 0.0),
    base_z_m: float = 0.0,
    bin_width_m: float | None = None,
    exclude_top_fraction: float = 0.2,
    exclude_toe_fraction: float = 0.2,
) -> StripsResult:
    """Angle of the slope left in a box, in ``n_strips`` strips across its width.

    ``lateral_range_m`` (the box width) is cut into ``n_strips`` equal strips of the lateral
    coordinate; each is measured by :func:`angle_from_positions_slope` with that strip as its
    ``lateral_range_m``.  The angle is the mean of the strip angles, with their sample
    standard deviation and ``se_deg = std_deg / sqrt(n_strips)`` (a lower bound, see
    :class:`StripsResult`).

    Parameters
    ----------
    centres_m, radii_m
        Sphere centres (S, 3) and radii (S,) or one radius, m.
    lateral_range_m : pair of float
        ``(low, high)`` of the lateral coordinate covered by the strips, m.
    n_strips : int, optional
        Number of strips, >= 1.
    flow_direction, base_z_m, bin_width_m, exclude_top_fraction, exclude_toe_fraction
        As in :func:`angle_from_positions_slope`.

    Returns
    -------
    StripsResult

    Raises
    ------
    DataError
        A strip with too few spheres or profile points (the message names the strip).
    ConfigError
        A bad option value.
    """
    func = "angle_from_slope_strips"
    if isinstance(n_strips, (bool, np.bool_)) or not isinstance(n_strips, (int, np.integer)) \
            or n_strips < 1:
        raise ConfigError(
            f"The 'n_strips' parameter of {func} must be an int >= 1. Got {n_strips!r} instead."
        )
    try:
        lo, hi = (float(v) for v in lateral_range_m)
    except (TypeError, ValueError):
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ConfigError(
            f"The 'lateral_range_m' parameter of {func} must be a pair (low, high) of finite "
            f"floats with low < high, m. Got {lateral_range_m!r} instead."
        )
    edges = np.linspace(lo, hi, int(n_strips) + 1)
    strips = []
    for k in range(int(n_strips)):
        try:
            strips.append(angle_from_positions_slope(
                centres_m, radii_m, flow_direction=flow_direction, base_z_m=base_z_m,
                bin_width_m=bin_width_m, exclude_top_fraction=exclude_top_fraction,
                exclude_toe_fraction=exclude_toe_fraction,
                lateral_range_m=(float(edges[k]), float(edges[k + 1]))))
        except DataError as exc:
            raise DataError(
                f"Strip {k + 1} of {int(n_strips)} (lateral coordinate {edges[k] * 1e3:.4g} to "
                f"{edges[k + 1] * 1e3:.4g} mm) of {func}: {exc}"
            ) from None
    a = np.array([st.angle_deg for st in strips], dtype=float)
    sd = _sd(a)
    return StripsResult(
        angle_deg=_mean(a),
        strip_deg=tuple(float(v) for v in a),
        strips=tuple(strips),
        lateral_edges_m=edges,
        std_deg=sd,
        se_deg=sd / math.sqrt(a.size) if a.size > 1 else math.nan,
    )


# =========================================================================================
# (b) from an image
# =========================================================================================
def read_image(path) -> np.ndarray:
    """Read an image file with scikit-image; DataError naming the path if that fails.

    Parameters
    ----------
    path : str or os.PathLike
        Image file (PNG, JPEG, TIFF, ... anything ``skimage.io.imread`` reads).

    Returns
    -------
    numpy.ndarray of shape (H, W) or (H, W, 3|4)
    """
    from skimage import io

    p = os.fspath(path)
    if not os.path.isfile(p):
        raise DataError(f"The image file {p!r} does not exist (or is not a file).")
    try:
        with warnings.catch_warnings():  # imageio's plugin probing warns about its own plugins
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", ResourceWarning)
            img = io.imread(p)
    except Exception as exc:  # noqa: BLE001 - imageio/PIL raise many types
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DataError(
            f"Cannot read the image file {p!r} as an image (PNG, JPEG, TIFF, BMP, ...): {first}"
        ) from None
    img = np.asarray(img)
    if img.ndim not in (2, 3):
        raise DataError(
            f"The image file {p!r} holds an array of shape {img.shape}; expected a single "
            f"gray (H, W) or colour (H, W, 3|4) image."
        )
    return img


def _to_gray(image, func: str) -> tuple[np.ndarray, np.ndarray]:
    """(displayable image, grayscale float image in [0, 1] of shape (H, W))."""
    from skimage import color, util

    if isinstance(image, (str, os.PathLike)):
        image = read_image(image)
    if not isinstance(image, np.ndarray):
        try:
            image = np.asarray(image)
        except Exception:  # noqa: BLE001
            image = np.array(None, dtype=object)
    if image.dtype == object or not (np.issubdtype(image.dtype, np.number)
                                     or image.dtype == bool):
        raise DataError(
            f"The 'image' argument of {func} must be a numeric array of shape (H, W) or "
            f"(H, W, 3|4), or the path of an image file. Got {type(image).__name__} "
            f"with dtype {getattr(image, 'dtype', None)} instead."
        )
    shape_ok = image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4))
    if not shape_ok:
        raise DataError(
            f"The 'image' argument of {func} must have shape (H, W) (gray) or (H, W, 3) / "
            f"(H, W, 4) (RGB / RGBA). Got shape {image.shape} instead."
        )
    if min(image.shape[:2]) < 16:
        raise DataError(
            f"The 'image' argument of {func} is {image.shape[0]} x {image.shape[1]} px; "
            f"at least 16 x 16 px are needed."
        )
    if np.issubdtype(image.dtype, np.floating) and not np.all(np.isfinite(image)):
        raise DataError(f"The 'image' argument of {func} holds NaN or infinite values.")
    if image.dtype == bool:
        image = image.astype(float)
    if np.issubdtype(image.dtype, np.integer):
        f = util.img_as_float(image)
    else:
        f = image.astype(float, copy=False)
    if image.ndim == 3:
        if image.shape[2] == 4:
            f = color.rgba2rgb(f)
        gray = color.rgb2gray(f)
    else:
        gray = f
    return image, np.asarray(gray, dtype=float)


def _largest_component(mask: np.ndarray) -> np.ndarray:
    from skimage import measure

    labels = measure.label(mask, connectivity=2)
    if labels.max() == 0:
        return np.zeros_like(mask, dtype=bool)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    return labels == int(np.argmax(counts))


def _choose_polarity(dark: np.ndarray) -> str:
    """``"dark"`` or ``"light"``: which class of the thresholded image is the pile.

    The pile stands on the bottom of the picture and the background fills its top: the pile
    class is the one more frequent in the bottom band (2 % of the rows, at least one) than in
    the top band.  When the two bands do not tell (a pile touching neither), the pile is the
    class less frequent on the image border.
    """
    n = max(1, int(round(0.02 * dark.shape[0])))
    diff = float(dark[-n:].mean() - dark[:n].mean())
    if abs(diff) >= 0.05:
        return "dark" if diff > 0 else "light"
    border = np.concatenate([dark[0], dark[-1], dark[:, 0], dark[:, -1]])
    return "dark" if border.mean() < 0.5 else "light"


def angle_from_image(
    image,
    pile: str = "auto",
    exclude_top_fraction: float = 0.2,
    exclude_toe_fraction: float = 0.15,
    plot=None,
    pixel_aspect: float = 1.0,
    blur_sigma_px: float = 1.0,
) -> ImageReposeResult:
    """Angle of repose from a side image of a pile (a photo, or :func:`render_side_view`).

    Steps: grayscale (``skimage.color.rgb2gray``), a light Gaussian blur against pixel noise
    (``skimage.filters.gaussian``), Otsu threshold (``skimage.filters.threshold_otsu``), the
    pile class (see ``pile``), the largest connected region (``skimage.measure.label``),
    holes filled (``scipy.ndimage.binary_fill_holes``), the upper boundary (the topmost pile
    pixel of each column), the apex, and a least-squares line on each flank (left and right
    of the apex) between ``exclude_toe_fraction`` and ``1 - exclude_top_fraction`` of the
    flank's height (see the module notes), ``angle = atan(|slope| * pixel_aspect)``.

    The base of each flank is the lowest boundary point on its side: the toe of a pile that
    stands free in the picture, or the surface it stands on when that surface falls in the
    same class as the pile.  A flank cut by the image edge is measured over its visible part.

    Parameters
    ----------
    image : array of shape (H, W) or (H, W, 3|4), or str or os.PathLike
        Gray or RGB(A) image (integer types scaled to [0, 1] by ``img_as_float``, floats
        used as they are), or the path of an image file.  Row 0 is the top of the picture.
    pile : {"auto", "dark", "light"}, optional
        ``"dark"``: the pile is darker than the background; ``"light"``: lighter.
        ``"auto"``: the class that is more frequent along the bottom of the image than along
        its top (the pile stands on the bottom, the background fills the top); when that does
        not tell, the class less frequent on the image border.
    exclude_top_fraction : float, optional
        Fraction of the flank height left out at the rounded top, in [0, 1).
    exclude_toe_fraction : float, optional
        Fraction of the flank height left out at the toe, in [0, 1).
    plot : str, os.PathLike or matplotlib Axes, optional
        Draw the image, the boundary and the fitted lines (angles in the legend) into this
        file (PNG, PDF, ...) or onto these Axes.
    pixel_aspect : float, optional
        Pixel height / pixel width (1 for square pixels).
    blur_sigma_px : float, optional
        Standard deviation of the Gaussian blur before thresholding, px (0: none).

    Returns
    -------
    ImageReposeResult
        ``angle_deg`` (mean of the flanks), ``left_deg``, ``right_deg``, the boundary and
        the line fits.

    Raises
    ------
    DataError
        Unreadable or unusable image (with its path), no pile found, or a flank with too few
        boundary points.
    ConfigError
        A bad option value, or a figure that cannot be written.
    """
    from skimage import filters

    func = "angle_from_image"
    if pile not in _PILE_CHOICES:
        raise ConfigError(
            f"The 'pile' parameter of {func} must be one of {list(_PILE_CHOICES)}. "
            f"Got {pile!r} instead."
        )
    top, toe = _fractions(exclude_top_fraction, exclude_toe_fraction, func)
    aspect = _float_param(pixel_aspect, "pixel_aspect", func, low=0.0, low_open=True,
                          high=None, accepted="a float > 0 (pixel height / pixel width)")
    sigma = _float_param(blur_sigma_px, "blur_sigma_px", func, low=0.0, high=None,
                         accepted="a float >= 0, px")
    if plot is not None and not (isinstance(plot, (str, os.PathLike)) or hasattr(plot, "imshow")):
        raise ConfigError(
            f"The 'plot' parameter of {func} must be None, a file path or a matplotlib Axes. "
            f"Got {type(plot).__name__} instead."
        )
    source = os.fspath(image) if isinstance(image, (str, os.PathLike)) else "image array"
    shown, gray = _to_gray(image, func)
    if sigma > 0:
        gray = filters.gaussian(gray, sigma=sigma, preserve_range=True)
    if float(gray.max() - gray.min()) <= 1e-12:
        raise DataError(f"The {source} is uniform (no contrast); there is no pile to find.")
    thresh = float(filters.threshold_otsu(gray))
    dark = gray <= thresh
    polarity = _choose_polarity(dark) if pile == "auto" else pile
    mask = _largest_component(dark if polarity == "dark" else ~dark)
    mask = ndimage.binary_fill_holes(mask)
    n_rows, n_cols = mask.shape
    if mask.sum() < 16:
        raise DataError(f"No {polarity} pile was found in the {source}.")

    cols = np.flatnonzero(mask.any(axis=0))
    first_row = np.argmax(mask[:, cols], axis=0)
    x = cols.astype(float)
    z = (n_rows - first_row).astype(float)
    z_apex, apex_x = _apex(x, z, 1.0)

    fits = {}
    for side, sel in (("left", x < apex_x), ("right", x > apex_x)):
        if sel.sum() < 5:
            raise DataError(
                f"The {side} flank of the pile in the {source} spans {int(sel.sum())} "
                f"columns; the pile must show both flanks (at least 5 columns each). "
                f"The apex is at column {apex_x:g} of {n_cols}."
            )
        base = float(z[sel].min())
        fits[side] = _fit_flank(x[sel], z[sel], base, z_apex, top, toe,
                                what=f"{side} flank of the pile in the {source}",
                                min_points=5, aspect=aspect)
    result = ImageReposeResult(
        angle_deg=0.5 * (fits["left"].angle_deg + fits["right"].angle_deg),
        left_deg=fits["left"].angle_deg,
        right_deg=fits["right"].angle_deg,
        left=fits["left"],
        right=fits["right"],
        boundary_x_px=x,
        boundary_z_px=z,
        apex_x_px=apex_x,
        base_z_px=(float(z[x < apex_x].min()), float(z[x > apex_x].min())),
        pile=polarity,
        threshold=thresh,
        size_px=(int(n_rows), int(n_cols)),
        pixel_aspect=aspect,
        mask=mask,
    )
    if plot is not None:
        display = shown
        if display.ndim == 3 and display.shape[2] == 4:
            display = display[..., :3]
        if hasattr(plot, "imshow"):
            result.plot(plot, image=display)
        else:
            ax = result.plot(None, image=display)
            out = os.fspath(plot)
            try:
                ax.figure.savefig(out, dpi=120)
            except (OSError, ValueError) as exc:
                raise ConfigError(
                    f"The 'plot' parameter of {func}: cannot write the figure {out!r}: {exc}"
                ) from None
    return result


# =========================================================================================
# (c) side view of a simulated pile
# =========================================================================================
def _disc_pixels(rows: np.ndarray, cols: np.ndarray, radii: np.ndarray,
                 shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the pixels whose centre lies inside any of the discs.

    Same rule as ``skimage.draw.disk`` (pixel centres at integer coordinates, strictly
    inside the circle), vectorised over the discs: discs are grouped by their bounding-box
    size and processed in chunks of a few million candidate pixels.
    """
    k_all = np.ceil(radii).astype(np.int64)
    out_r, out_c = [], []
    for k in np.unique(k_all):
        idx = np.flatnonzero(k_all == k)
        off = np.arange(-k, k + 2)
        n_chunks = max(1, (idx.size * off.size**2) // 4_000_000 + 1)
        for chunk in np.array_split(idx, n_chunks):
            rr, cc, ra = rows[chunk, None], cols[chunk, None], radii[chunk, None, None]
            i = np.floor(rr).astype(np.int64) + off  # (n, B)
            j = np.floor(cc).astype(np.int64) + off
            inside = ((i[:, :, None] - rr[:, :, None]) ** 2
                      + (j[:, None, :] - cc[:, :, None]) ** 2) < ra**2
            inside &= ((i >= 0) & (i < shape[0]))[:, :, None]
            inside &= ((j >= 0) & (j < shape[1]))[:, None, :]
            n, a, b = np.nonzero(inside)
            out_r.append(i[n, a])
            out_c.append(j[n, b])
    if not out_r:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(out_r), np.concatenate(out_c)


def render_side_view(
    centres_m,
    radii_m,
    view_direction_deg: float = 0.0,
    pixel_size_m: float = 0.5e-3,
    pile: str = "dark",
    base_z_m: float | None = None,
    margin_px: int = 8,
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Orthographic side view of a pile of spheres: its silhouette as an image.

    The camera looks horizontally along ``view_direction_deg``; each sphere projects onto
    the vertical image plane as a disc of its radius (the pixels whose centre lies inside it,
the rule of ``skimage.draw.disk``, vectorised over the spheres).  Image columns
    run along the camera's right, ``(sin t, -cos t, 0)`` with ``t = view_direction_deg``
    (looking along +x, +y is to the left), rows run downwards in z.  The image's bottom edge
    is the base, so the pile stands on the bottom row.  Measure it with
    :func:`angle_from_image`.

    Parameters
    ----------
    centres_m : array of shape (S, 3)
        Sphere centres, m (z up).
    radii_m : array of shape (S,) or float
        Sphere radii, m.
    view_direction_deg : float, optional
        Horizontal viewing direction, degrees counter-clockwise from +x.
    pixel_size_m : float, optional
        Size of one (square) pixel, m.  At most the median sphere radius; a quarter of it or
        less gives a faithful silhouette.
    pile : {"dark", "light"}, optional
        Pile drawn as 0 on a background of 1 (``"dark"``) or as 1 on 0 (``"light"``).
    base_z_m : float, optional
        Base level, m: spheres whose centre lies below it are left out and the image is cut
        there.  Default: the lowest sphere bottom.
    margin_px : int, optional
        Empty pixels added left, right and above the pile.

    Returns
    -------
    image : numpy.ndarray of float, shape (H, W)
        The silhouette, values 0 and 1.
    extent : tuple of float
        ``(left, right, bottom, top)`` of the image in m (image-plane horizontal coordinate
        and z), as ``matplotlib.pyplot.imshow(image, extent=extent)`` takes it.

    Raises
    ------
    DataError
        Bad positions or radii, or no sphere above ``base_z_m``.
    ConfigError
        A bad option value.
    """
    func = "render_side_view"
    c, r = _spheres(centres_m, radii_m, func)
    theta = math.radians(_float_param(view_direction_deg, "view_direction_deg", func))
    px = _float_param(pixel_size_m, "pixel_size_m", func, low=0.0, low_open=True,
                      accepted="a float > 0, m")
    if pile not in ("dark", "light"):
        raise ConfigError(
            f"The 'pile' parameter of {func} must be 'dark' or 'light'. Got {pile!r} instead."
        )
    if isinstance(margin_px, (bool, np.bool_)) or not isinstance(margin_px, (int, np.integer)) \
            or margin_px < 0:
        raise ConfigError(
            f"The 'margin_px' parameter of {func} must be an int >= 0. Got {margin_px!r} instead."
        )
    if base_z_m is not None:
        base = _float_param(base_z_m, "base_z_m", func)
        keep = c[:, 2] >= base
        if not keep.any():
            raise DataError(f"No sphere of {func} has its centre at or above base_z_m={base}.")
        c, r = c[keep], r[keep]
    else:
        base = float((c[:, 2] - r).min())
    median_r = float(np.median(r))
    if px > median_r:
        raise ConfigError(
            f"The 'pixel_size_m' parameter of {func} must be at most the median sphere radius "
            f"({median_r:.4g} m) so that the spheres show as discs. Got {px!r} instead."
        )
    u = c[:, 0] * math.sin(theta) - c[:, 1] * math.cos(theta)
    left = float((u - r).min()) - margin_px * px
    top = float((c[:, 2] + r).max()) + margin_px * px
    n_cols = int(math.ceil((float((u + r).max()) + margin_px * px - left) / px))
    n_rows = int(math.ceil((top - base) / px))
    pile_value, background = (0.0, 1.0) if pile == "dark" else (1.0, 0.0)
    image = np.full((n_rows, n_cols), background)
    rows = (top - c[:, 2]) / px - 0.5
    cols = (u - left) / px - 0.5
    ir, ic = _disc_pixels(rows, cols, r / px, image.shape)
    image[ir, ic] = pile_value
    extent = (left, left + n_cols * px, top - n_rows * px, top)
    return image, extent
