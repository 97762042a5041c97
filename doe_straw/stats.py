"""Verification statistics: simulated vs measured macro indices (BRIEF §4, last paragraph).

A paired t-test with n = 3 has little power: "not significant" is not evidence that the
calibrated model is right.  So :func:`verify` also reports the mean relative error and,
given a tolerance, an equivalence test (two one-sided t-tests, TOST) that the mean paired
difference lies within ``(-tolerance, +tolerance)``.

The tests come from scipy (:func:`scipy.stats.ttest_rel`) and statsmodels
(:func:`statsmodels.stats.weightstats.ttost_paired`).

Example
-------
>>> r = verify([33.76, 34.04, 32.43], [34.17, 33.35, 32.92], tolerance=1.0)
>>> sorted(r)[:4]
['df', 'equivalent', 'mean_difference', 'n']
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats as _st
from statsmodels.stats.weightstats import ttost_paired

from doe_straw.errors import ConfigError, DataError

__all__ = [
    "PairedTTest",
    "EquivalenceTest",
    "paired_t_test",
    "relative_error_percent",
    "equivalence_test",
    "verify",
]


def _pair(simulated, measured) -> tuple[np.ndarray, np.ndarray]:
    out = []
    for name, v in (("simulated", simulated), ("measured", measured)):
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"The {name} values must be numbers. Got {v!r} instead.") from None
        if a.ndim != 1:
            raise DataError(f"The {name} values must be a 1-D sequence. Got shape {a.shape} instead.")
        if not np.all(np.isfinite(a)):
            raise DataError(f"The {name} values must be finite. Got {a.tolist()} instead.")
        out.append(a)
    s, m = out
    if s.size != m.size:
        raise DataError(
            f"Simulated and measured values must be paired: got {s.size} simulated and "
            f"{m.size} measured values."
        )
    if s.size < 2:
        raise DataError(f"A paired test needs at least 2 pairs. Got {s.size}.")
    return s, m


def _alpha(alpha) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not 0.0 < alpha < 1.0:
        raise ConfigError(f"The 'alpha' argument must be a float in (0, 1). Got {alpha!r} instead.")
    return float(alpha)


@dataclass(frozen=True)
class PairedTTest:
    """Paired t-test of ``simulated - measured`` against 0 (two-sided).

    ``t`` and ``p`` are NaN when every difference is the same (zero variance).
    """

    t: float
    p: float
    df: int
    mean_difference: float
    sd_difference: float
    n: int

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class EquivalenceTest:
    """TOST of ``-tolerance < mean(simulated - measured) < +tolerance``.

    ``p`` is the larger of the two one-sided p-values; ``equivalent`` is ``p < alpha``.
    """

    p: float
    equivalent: bool
    tolerance: float
    alpha: float
    p_lower: float
    p_upper: float
    mean_difference: float
    n: int

    def to_dict(self) -> dict:
        return asdict(self)


def paired_t_test(simulated, measured) -> PairedTTest:
    """Two-sided paired t-test (:func:`scipy.stats.ttest_rel`).

    Parameters
    ----------
    simulated, measured : array_like of shape (n,), n >= 2, same units

    Raises
    ------
    DataError
        Different lengths, fewer than 2 pairs, non-numeric or non-finite values.
    """
    s, m = _pair(simulated, measured)
    d = s - m
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # zero variance -> NaN, reported as such
        res = _st.ttest_rel(s, m)
    return PairedTTest(t=float(res.statistic), p=float(res.pvalue), df=int(s.size - 1),
                       mean_difference=float(d.mean()), sd_difference=float(d.std(ddof=1)),
                       n=int(s.size))


def relative_error_percent(simulated, measured) -> float:
    """Mean relative error ``mean(|s - m| / |m|) * 100``, percent.

    Raises
    ------
    DataError
        A measured value is 0 (relative error undefined), or the inputs do not pair up.
    """
    s, m = _pair(simulated, measured)
    if np.any(m == 0.0):
        raise DataError("The relative error is undefined: a measured value is 0.")
    return float(np.mean(np.abs(s - m) / np.abs(m)) * 100.0)


def equivalence_test(simulated, measured, tolerance: float, alpha: float = 0.05) -> EquivalenceTest:
    """Equivalence (TOST) of the paired means within ``±tolerance``.

    Parameters
    ----------
    tolerance : float > 0
        Largest acceptable mean difference, in the units of the data (e.g. degrees).
    alpha : float in (0, 1)
    """
    s, m = _pair(simulated, measured)
    if isinstance(tolerance, bool) or not isinstance(tolerance, numbers.Real) or not (
        math.isfinite(tolerance) and tolerance > 0
    ):
        raise ConfigError(f"The 'tolerance' argument must be a positive number. Got {tolerance!r} instead.")
    alpha = _alpha(alpha)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p, (_, p_low, _), (_, p_upp, _) = ttost_paired(s, m, -float(tolerance), float(tolerance))
    p = float(p)
    return EquivalenceTest(p=p, equivalent=bool(p < alpha), tolerance=float(tolerance), alpha=alpha,
                           p_lower=float(p_low), p_upper=float(p_upp),
                           mean_difference=float(np.mean(s - m)), n=int(s.size))


def verify(simulated, measured, tolerance: float | None = None, alpha: float = 0.05) -> dict:
    """All verification numbers in one dict.

    Returns
    -------
    dict with keys
        ``t``, ``p``, ``df`` (paired t-test), ``n``, ``mean_difference`` (mean of
        simulated - measured), ``sd_difference``, ``relative_error_percent``, ``significant``
        (``p < alpha``; False when p is NaN), ``alpha``; and with a tolerance also
        ``tolerance``, ``equivalent`` and ``tost_p``.
    """
    alpha = _alpha(alpha)
    tt = paired_t_test(simulated, measured)
    out = {
        "t": tt.t,
        "p": tt.p,
        "df": tt.df,
        "n": tt.n,
        "mean_difference": tt.mean_difference,
        "sd_difference": tt.sd_difference,
        "relative_error_percent": relative_error_percent(simulated, measured),
        "significant": bool(tt.p < alpha),
        "alpha": alpha,
    }
    if tolerance is not None:
        eq = equivalence_test(simulated, measured, tolerance, alpha)
        out.update(tolerance=eq.tolerance, equivalent=eq.equivalent, tost_p=eq.p)
    return out
