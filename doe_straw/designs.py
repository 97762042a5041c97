"""Experimental designs as pandas DataFrames.

Every design function returns a DataFrame with

* ``run``: run number, 1-based.  Without ``randomize`` the rows are in *standard order*
  and ``run`` counts them; with ``randomize=True`` the rows are shuffled (seeded), ``run``
  is the new run order and a ``std_order`` column keeps each row's standard-order number;
* one column per factor, in actual units, named after the factor;
* one ``<name>_coded`` column per factor: ``low`` -> -1, ``high`` -> +1, centre -> 0.

Coded point sets come from pyDOE3 (``fullfact``, ``star``, ``bbdesign``, ``pbdesign``,
``lhs``); scaling to actual units is done by :class:`~doe_straw.factors.FactorSpace`.
Factorial parts are in Yates standard order (first factor changes fastest), as
Design-Expert lists them.

Example
-------
>>> from doe_straw.factors import FactorSpace
>>> space = FactorSpace(["mu2=0.35:0.45", "mur2=0.06:0.08"])
>>> central_composite(space, n_center=5).shape      # 4 factorial + 4 axial + 5 centre
(13, 5)
"""

from __future__ import annotations

import math
import numbers
from typing import Mapping, Sequence

import numpy as np
import pandas as pd
import pyDOE3
from pyDOE3.doe_star import star as _pydoe_star

from doe_straw.errors import ConfigError
from doe_straw.factors import Factor, FactorSpace

__all__ = [
    "level_sweep",
    "full_factorial",
    "central_composite",
    "ccd_alpha",
    "box_behnken",
    "plackett_burman",
    "latin_hypercube",
    "steepest_ascent_path",
]


# --- helpers -----------------------------------------------------------------------------
def _space(space) -> FactorSpace:
    if isinstance(space, FactorSpace):
        return space
    if isinstance(space, (Factor, str)):
        return FactorSpace([space])
    if isinstance(space, Sequence):
        return FactorSpace(space)
    raise ConfigError(
        f"The 'space' argument must be a FactorSpace, a Factor or a list of them. "
        f"Got {type(space).__name__} instead."
    )


def _int(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigError(
            f"The '{name}' argument must be an integer >= {minimum}. Got {value!r} instead."
        )
    return int(value)


def _rng(seed) -> np.random.Generator:
    if seed is None or isinstance(seed, np.random.Generator):
        return np.random.default_rng(seed)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ConfigError(
            f"The 'seed' argument must be a non-negative integer, a numpy Generator or None. "
            f"Got {seed!r} instead."
        )
    return np.random.default_rng(int(seed))


def _frame(space: FactorSpace, coded: np.ndarray, *, randomize: bool = False, seed=None,
           extra: Mapping[str, np.ndarray] | None = None) -> pd.DataFrame:
    """Assemble a design table from coded points in standard order."""
    coded = np.asarray(coded, dtype=float).reshape(-1, space.k)
    coded = np.where(np.abs(coded) < 1e-15, 0.0, coded)  # no -0.0 in the table
    actual = space.to_actual(coded)
    n = coded.shape[0]
    std_order = np.arange(1, n + 1)
    order = np.arange(n)
    if not isinstance(randomize, bool):
        raise ConfigError(f"The 'randomize' argument must be True or False. Got {randomize!r} instead.")
    if randomize:
        order = _rng(seed).permutation(n)
    elif seed is not None:
        _rng(seed)  # still validate it
    cols: dict[str, np.ndarray] = {"run": np.arange(1, n + 1)}
    if randomize:
        cols["std_order"] = std_order[order]
    for name, values in (extra or {}).items():
        cols[name] = np.asarray(values)[order]
    for j, name in enumerate(space.names):
        cols[name] = actual[order, j]
    for j, name in enumerate(space.coded_names):
        cols[name] = coded[order, j]
    return pd.DataFrame(cols)


# --- designs -----------------------------------------------------------------------------
def level_sweep(factor, levels: Sequence[float] | None = None, n_levels: int | None = None, *,
                randomize: bool = False, seed=None) -> pd.DataFrame:
    """Single-factor sweep (BRIEF §4 steps 1-4).

    Parameters
    ----------
    factor : Factor or FactorSpace of one factor
    levels : sequence of float, optional
        Explicit levels in actual units, inside ``[low, high]``, distinct; sorted ascending
        for the standard order.
    n_levels : int >= 2, optional
        Number of evenly spaced levels from ``low`` to ``high`` inclusive.
        Give exactly one of ``levels`` and ``n_levels``.
    """
    space = _space(factor)
    if space.k != 1:
        raise ConfigError(f"A level sweep takes one factor. Got {space.k}: {space.names}.")
    f = space[0]
    if (levels is None) == (n_levels is None):
        raise ConfigError("Give exactly one of 'levels' (explicit values) and 'n_levels' (a count).")
    if n_levels is not None:
        n = _int(n_levels, "n_levels", 2)
        coded = np.linspace(-1.0, 1.0, n)
    else:
        try:
            vals = np.asarray(list(levels), dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"The 'levels' argument must be numbers. Got {levels!r} instead.") from None
        if vals.ndim != 1 or vals.size < 2 or not np.all(np.isfinite(vals)):
            raise ConfigError(
                f"The 'levels' argument must hold at least 2 finite numbers. Got {levels!r} instead."
            )
        if np.unique(vals).size != vals.size:
            raise ConfigError(f"The 'levels' of {f.name!r} must be distinct. Got {vals.tolist()}.")
        outside = vals[(vals < f.low) | (vals > f.high)]
        if outside.size:
            raise ConfigError(
                f"Level(s) {outside.tolist()} of {f.name!r} lie outside its range "
                f"[{f.low!r}, {f.high!r}]; widen the factor range or drop them."
            )
        coded = f.to_coded(np.sort(vals))
    return _frame(space, coded.reshape(-1, 1), randomize=randomize, seed=seed)


def full_factorial(space, n_levels: int | Sequence[int] = 2, *, randomize: bool = False,
                   seed=None) -> pd.DataFrame:
    """Full factorial with ``n_levels`` evenly spaced levels per factor (pyDOE3 ``fullfact``).

    Parameters
    ----------
    n_levels : int >= 2 or sequence of them (one per factor)
    """
    space = _space(space)
    if isinstance(n_levels, numbers.Integral) and not isinstance(n_levels, bool):
        per = [_int(n_levels, "n_levels", 2)] * space.k
    else:
        try:
            per = list(n_levels)  # type: ignore[arg-type]
        except TypeError:
            raise ConfigError(
                f"The 'n_levels' argument must be an integer >= 2 or one per factor. "
                f"Got {n_levels!r} instead."
            ) from None
        if len(per) != space.k:
            raise ConfigError(
                f"The 'n_levels' argument needs one count per factor ({space.k}: {space.names}). "
                f"Got {len(per)}."
            )
        per = [_int(v, "n_levels", 2) for v in per]
    idx = pyDOE3.fullfact(per)
    coded = -1.0 + 2.0 * idx / (np.asarray(per, dtype=float) - 1.0)
    return _frame(space, coded, randomize=randomize, seed=seed)


def ccd_alpha(k: int, alpha="rotatable", n_center: int = 0) -> float:
    """Axial distance of a central composite design with ``k`` factors.

    ``"rotatable"``: (2^k)^(1/4) (1.414 for k = 2). ``"orthogonal"``: the value that makes the
    quadratic terms orthogonal, ``((sqrt(F N) - F)^2 / 4)^(1/4)`` with F = 2^k factorial points
    and N = F + 2k + n_center runs (Myers, Montgomery & Anderson-Cook, *Response Surface
    Methodology*). ``"face"``: 1. A positive number is taken as it is.
    """
    k = _int(k, "k", 1)
    f_pts = 2.0 ** k
    if isinstance(alpha, str):
        key = alpha.strip().lower()
        if key in ("rotatable", "r"):
            return f_pts ** 0.25
        if key in ("orthogonal", "o"):
            n_total = f_pts + 2 * k + _int(n_center, "n_center", 0)
            return ((math.sqrt(f_pts * n_total) - f_pts) ** 2 / 4.0) ** 0.25
        if key in ("face", "faced", "f"):
            return 1.0
        try:
            alpha = float(key)
        except ValueError:
            raise ConfigError(
                f"The 'alpha' argument must be 'rotatable', 'orthogonal', 'face' or a positive "
                f"number. Got {alpha!r} instead."
            ) from None
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not (
        math.isfinite(alpha) and alpha > 0
    ):
        raise ConfigError(
            f"The 'alpha' argument must be 'rotatable', 'orthogonal', 'face' or a positive "
            f"number. Got {alpha!r} instead."
        )
    return float(alpha)


_CCD_KINDS = {"circumscribed": "circumscribed", "ccc": "circumscribed",
              "inscribed": "inscribed", "cci": "inscribed",
              "faced": "faced", "ccf": "faced", "face": "faced"}


def central_composite(space, alpha=None, n_center: int = 5, kind: str = "circumscribed", *,
                      randomize: bool = False, seed=None) -> pd.DataFrame:
    """Central composite design: 2^k factorial + 2k axial + ``n_center`` centre points.

    Parameters
    ----------
    space : FactorSpace with k >= 2 factors
    alpha : {"rotatable", "orthogonal", "face"} or float, optional
        Axial distance in coded units (see :func:`ccd_alpha`).  Default (None):
        ``"rotatable"``, or 1 for ``kind="faced"``.
    n_center : int >= 0
        Centre points (all at the end of the standard order). BRIEF §4 step 5 uses 5.
    kind : {"circumscribed", "inscribed", "faced"}
        circumscribed: factorial points at the factor ranges (coded ±1), axial at ±alpha, i.e.
        outside the ranges. inscribed: axial points at the ranges (±1), factorial at
        ±1/alpha. faced: alpha = 1.

    Returns
    -------
    DataFrame of 2^k + 2k + n_center rows: factorial points (Yates order), then axial
    points (-A, +A, -B, +B, ...), then centre points.
    """
    space = _space(space)
    if space.k < 2:
        raise ConfigError(
            f"A central composite design needs at least 2 factors. Got {space.k}; use a level sweep."
        )
    n_center = _int(n_center, "n_center", 0)
    key = kind.strip().lower() if isinstance(kind, str) else kind
    if key not in _CCD_KINDS:
        raise ConfigError(
            f"The 'kind' argument must be 'circumscribed', 'inscribed' or 'faced'. Got {kind!r} instead."
        )
    kind = _CCD_KINDS[key]
    if kind == "faced":
        a = 1.0 if alpha is None else ccd_alpha(space.k, alpha, n_center)
        if not math.isclose(a, 1.0):
            raise ConfigError(
                f"A face-centred CCD (kind='faced') has alpha = 1. Got alpha={alpha!r} ({a:.4g})."
            )
    else:
        a = ccd_alpha(space.k, "rotatable" if alpha is None else alpha, n_center)
    if kind == "inscribed" and a < 1.0:
        raise ConfigError(
            f"An inscribed CCD needs alpha >= 1 so the factorial points stay inside the ranges. "
            f"Got alpha={a:.4g}."
        )
    factorial = 2.0 * pyDOE3.fullfact([2] * space.k) - 1.0   # Yates order
    axial, _ = _pydoe_star(space.k, alpha="faced")            # unit axial directions
    centre = np.zeros((n_center, space.k))
    if kind == "inscribed":
        coded = np.vstack([factorial / a, axial, centre])
    else:
        coded = np.vstack([factorial, axial * a, centre])
    return _frame(space, coded, randomize=randomize, seed=seed)


def box_behnken(space, n_center: int = 3, *, randomize: bool = False, seed=None) -> pd.DataFrame:
    """Box-Behnken design (pyDOE3 ``bbdesign``), k >= 3 factors, coded levels -1, 0, +1."""
    space = _space(space)
    if space.k < 3:
        raise ConfigError(f"A Box-Behnken design needs at least 3 factors. Got {space.k}: {space.names}.")
    n_center = _int(n_center, "n_center", 0)
    coded = pyDOE3.bbdesign(space.k, center=n_center)
    return _frame(space, coded, randomize=randomize, seed=seed)


def plackett_burman(space, *, randomize: bool = False, seed=None) -> pd.DataFrame:
    """Plackett-Burman screening design (pyDOE3 ``pbdesign``): runs = next multiple of 4 > k."""
    space = _space(space)
    if space.k < 2:
        raise ConfigError(f"A Plackett-Burman design needs at least 2 factors. Got {space.k}.")
    coded = pyDOE3.pbdesign(space.k)
    return _frame(space, coded, randomize=randomize, seed=seed)


_LHS_CRITERIA = {None: None, "center": "center", "c": "center", "maximin": "maximin",
                 "m": "maximin", "centermaximin": "centermaximin", "cm": "centermaximin",
                 "correlation": "correlation", "corr": "correlation"}


def latin_hypercube(space, n_samples: int, seed=None, criterion: str | None = None, *,
                    randomize: bool = False) -> pd.DataFrame:
    """Latin hypercube sample (pyDOE3 ``lhs``) inside the ranges (coded -1..1).

    Parameters
    ----------
    n_samples : int >= 2
    seed : int or numpy.random.Generator, optional
        Same seed, same design.
    criterion : {None, "center", "maximin", "centermaximin", "correlation"}
    """
    space = _space(space)
    n_samples = _int(n_samples, "n_samples", 2)
    if criterion not in _LHS_CRITERIA:
        raise ConfigError(
            f"The 'criterion' argument must be one of None, 'center', 'maximin', "
            f"'centermaximin', 'correlation'. Got {criterion!r} instead."
        )
    rng = _rng(seed)
    unit = pyDOE3.lhs(space.k, samples=n_samples, criterion=_LHS_CRITERIA[criterion], seed=rng)
    return _frame(space, 2.0 * unit - 1.0, randomize=randomize, seed=rng if randomize else None)


def steepest_ascent_path(space, coefficients_coded: Mapping[str, float], step_coded: float = 1.0,
                         n_steps: int = 5, maximize: bool = True) -> pd.DataFrame:
    """Path of steepest ascent (or descent) from a fitted first-order model.

    Starts at the design centre (step 0) and moves along the coded coefficient vector
    (Montgomery, *Design and Analysis of Experiments*, §11.2): the factor with the largest
    |coefficient| moves ``step_coded`` coded units per step, every other factor
    ``b_i / |b_max| * step_coded``.  Points may leave the factor ranges; that is the purpose.

    Parameters
    ----------
    coefficients_coded : mapping factor name -> coded first-order coefficient
        An ``Intercept`` entry is ignored; any other unknown term is an error.
    step_coded : float > 0
    n_steps : int >= 1
    maximize : bool
        False walks the path of steepest descent.

    Returns
    -------
    DataFrame with ``run``, ``step`` (0..n_steps), factor and ``<name>_coded`` columns.
    """
    space = _space(space)
    if not isinstance(coefficients_coded, Mapping):
        raise ConfigError(
            f"The 'coefficients_coded' argument must map factor names to coefficients. "
            f"Got {type(coefficients_coded).__name__} instead."
        )
    unknown = [t for t in coefficients_coded if t != "Intercept" and t not in space.names]
    if unknown:
        raise ConfigError(
            f"Steepest ascent needs first-order coefficients of the factors {space.names}; "
            f"got unknown term(s) {unknown}."
        )
    missing = [n for n in space.names if n not in coefficients_coded]
    if missing:
        raise ConfigError(f"The 'coefficients_coded' argument lacks factor(s) {missing}.")
    try:
        b = np.array([float(coefficients_coded[n]) for n in space.names])
    except (TypeError, ValueError):
        raise ConfigError(f"The coefficients must be numbers. Got {dict(coefficients_coded)!r}.") from None
    if not np.all(np.isfinite(b)) or np.max(np.abs(b)) == 0.0:
        raise ConfigError(f"The coefficients must be finite and not all zero. Got {b.tolist()}.")
    if isinstance(step_coded, bool) or not isinstance(step_coded, numbers.Real) or not (
        math.isfinite(step_coded) and step_coded > 0
    ):
        raise ConfigError(f"The 'step_coded' argument must be a positive number. Got {step_coded!r} instead.")
    n_steps = _int(n_steps, "n_steps", 1)
    direction = (1.0 if maximize else -1.0) * b / np.max(np.abs(b)) * float(step_coded)
    steps = np.arange(n_steps + 1)
    coded = steps[:, None] * direction[None, :]
    return _frame(space, coded, extra={"step": steps})
