"""Verification statistics: simulated vs measured macro indices (BRIEF §4, last paragraph).

The simulated repeats of a verification case (one DEM run per seed) and the measured values
of the same case (the means of the bench's repeat sets) are two independent samples: seed
*k* of the simulation has nothing to do with set *k* of the bench, so they are not pairs.
:func:`verify` therefore compares them unpaired:

* both sides with two values or more: **Welch's t-test** and Welch's **two one-sided tests**
  (TOST) for equivalence within ``±tolerance`` (Welch 1947; Schuirmann 1987), the standard
  error ``sqrt(s_s²/n_s + s_m²/n_m)`` and the Welch–Satterthwaite degrees of freedom
  (Satterthwaite 1946);
* one side a single value (a deterministic DEM test, whose repeats are one run; or one
  measured value without a spread): a **one-sample** t-test and TOST of the other side's
  mean against that value, taken as a constant, with ``n - 1`` degrees of freedom;
* ``paired=True``, for values that are real pairs (the cases of a verification, where the
  simulated and the measured value share the case's conditions): the paired t-test and the
  paired TOST of the differences (``n - 1`` degrees of freedom).

A "not significant" t-test with n = 3 is no evidence that the model is right (little
power); the equivalence test against a stated tolerance is the test that can decide, and
:func:`verify` reports its power and the repeats that would give it 80 %.  The TOST at
level ``alpha`` rejects non-equivalence exactly when the ``1 - 2 alpha`` confidence interval
of the mean difference lies inside ``(-tolerance, +tolerance)`` (Schuirmann 1987), so that
interval is reported with the conventional 95 % one.

The tests come from statsmodels (:func:`statsmodels.stats.weightstats.ttost_ind`,
:class:`~statsmodels.stats.weightstats.CompareMeans`,
:meth:`~statsmodels.stats.weightstats.DescrStatsW.ttost_mean`,
:func:`~statsmodels.stats.weightstats.ttost_paired`) and scipy
(:func:`scipy.stats.ttest_rel`); the power from :func:`statsmodels.stats.power.ttest_power`.

References
----------
Welch, B. L. (1947). The generalization of "Student's" problem when several different
population variances are involved. Biometrika 34, 28-35.
Satterthwaite, F. E. (1946). An approximate distribution of estimates of variance
components. Biometrics Bulletin 2, 110-114.
Schuirmann, D. J. (1987). A comparison of the two one-sided tests procedure and the power
approach for assessing the equivalence of average bioavailability. J. Pharmacokinet.
Biopharm. 15, 657-680.
Phillips, K. F. (1990). Power of the two one-sided tests procedure in bioequivalence.
J. Pharmacokinet. Biopharm. 18, 137-144.

Example
-------
>>> r = verify([33.76, 34.04, 32.43], [34.17, 33.35, 32.92], tolerance=1.0)
>>> r["method"], r["n_simulated"], r["n_measured"]
('welch-tost', 3, 3)
>>> verify([35.1], [34.17, 33.35, 32.92], tolerance=1.0)["method"]
'one-sample-tost'
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats as _st
from statsmodels.stats.power import ttest_power
from statsmodels.stats.weightstats import CompareMeans, DescrStatsW, ttost_ind, ttost_paired

from doe_straw.errors import ConfigError, DataError

__all__ = [
    "PairedTTest",
    "EquivalenceTest",
    "DifferenceTest",
    "METHODS",
    "POWER_TARGET",
    "POWER_SEARCH_MAX_N",
    "paired_t_test",
    "relative_error_percent",
    "equivalence_test",
    "difference_test",
    "welch_df",
    "tost_power",
    "welch_tost_power",
    "one_sample_tost_power",
    "verify",
]

#: the tests :func:`verify` picks from (``method`` key)
METHODS = ("welch-tost", "one-sample-tost", "paired-tost")
#: power asked of the equivalence test (``*_for_80_power`` keys)
POWER_TARGET = 0.8
#: largest sample size searched for :data:`POWER_TARGET`; beyond it "not reachable" (None)
POWER_SEARCH_MAX_N = 1000


# --- input checks ----------------------------------------------------------------------------
def _sample(name: str, v, min_n: int = 1) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"The '{name}' values must be numbers. Got {v!r} instead.") from None
    if a.ndim != 1:
        raise DataError(f"The '{name}' values must be a 1-D sequence of numbers. Got shape {a.shape} instead.")
    if not np.all(np.isfinite(a)):
        raise DataError(f"The '{name}' values must be finite. Got {a.tolist()} instead.")
    if a.size < min_n:
        raise DataError(f"The '{name}' values must hold at least {min_n} number(s). Got {a.tolist()} instead.")
    return a


def _pair(simulated, measured) -> tuple[np.ndarray, np.ndarray]:
    s, m = _sample("simulated", simulated), _sample("measured", measured)
    if s.size != m.size:
        raise DataError(
            f"Simulated and measured values must be paired: got {s.size} simulated and "
            f"{m.size} measured values."
        )
    if s.size < 2:
        raise DataError(f"A paired test needs at least 2 pairs. Got {s.size}.")
    return s, m


def _alpha(alpha) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not 0.0 < alpha < 0.5:
        raise ConfigError(f"The 'alpha' argument must be a float in (0, 0.5) (the equivalence test's confidence "
                          f"interval has level 1 - 2 alpha). Got {alpha!r} instead.")
    return float(alpha)


def _tolerance(tolerance) -> float:
    if isinstance(tolerance, bool) or not isinstance(tolerance, numbers.Real) or not (
        math.isfinite(tolerance) and tolerance > 0
    ):
        raise ConfigError(f"The 'tolerance' argument must be a positive number (in the units of the data). "
                          f"Got {tolerance!r} instead.")
    return float(tolerance)


def _sd_arg(name: str, sd) -> float:
    if isinstance(sd, bool) or not isinstance(sd, numbers.Real) or not (math.isfinite(sd) and sd >= 0):
        raise ConfigError(f"The '{name}' argument must be a finite number >= 0. Got {sd!r} instead.")
    return float(sd)


# --- the paired test (kept for real pairs and as a reported extra) ------------------------------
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
    """Paired TOST of ``-tolerance < mean(simulated - measured) < +tolerance``.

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

    Only for values that are real pairs; verification repeats of a simulation and the
    measured repeat sets are not (use :func:`verify`).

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
    """Mean relative error of pairs ``mean(|s - m| / |m|) * 100``, percent.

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
    """Paired equivalence test (TOST, :func:`statsmodels.stats.weightstats.ttost_paired`)
    of the mean paired difference within ``±tolerance``; for real pairs only.

    Parameters
    ----------
    tolerance : float > 0
        Largest acceptable mean difference, in the units of the data (e.g. degrees).
    alpha : float in (0, 0.5)
    """
    s, m = _pair(simulated, measured)
    tolerance = _tolerance(tolerance)
    alpha = _alpha(alpha)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p, (_, p_low, _), (_, p_upp, _) = ttost_paired(s, m, -tolerance, tolerance)
    p = float(p)
    return EquivalenceTest(p=p, equivalent=bool(p < alpha), tolerance=tolerance, alpha=alpha,
                           p_lower=float(p_low), p_upper=float(p_upp),
                           mean_difference=float(np.mean(s - m)), n=int(s.size))


# --- the unpaired (and the paired) difference test ------------------------------------------------
@dataclass(frozen=True)
class DifferenceTest:
    """The mean difference ``simulated - measured``: its t-test, intervals and TOST.

    Attributes
    ----------
    method : str
        ``"welch-tost"``, ``"one-sample-tost"`` or ``"paired-tost"`` (:data:`METHODS`).
    reference : str or None
        One-sample test: the side that is a single value, taken as a constant
        (``"simulated"``: a deterministic simulation; ``"measured"``: one measured value
        without a spread). None otherwise.
    n_simulated, n_measured : int
    mean_simulated, mean_measured, sd_simulated, sd_measured : float
        Sample means and SDs (ddof 1; NaN for a single value), units of the data.
    mean_difference, se_difference, df : float
        Estimate, its standard error and the degrees of freedom of its t statistic.
    t, p : float
        Two-sided t-test of ``mean_difference = 0`` (NaN when the standard error is 0).
    ci_level, ci_low, ci_high : float
        ``1 - 2 alpha`` confidence interval (the TOST's interval).
    ci95_low, ci95_high : float
        95 % confidence interval.
    tolerance, tost_p, tost_p_lower, tost_p_upper, equivalent
        With a tolerance: the TOST p-value (the larger of the one-sided p-values of
        H0: difference <= -tolerance and H0: difference >= +tolerance) and ``tost_p < alpha``.
        None without a tolerance; NaN p-values and ``equivalent`` False when the
        standard error is 0.
    """

    method: str
    reference: str | None
    n_simulated: int
    n_measured: int
    mean_simulated: float
    mean_measured: float
    sd_simulated: float
    sd_measured: float
    mean_difference: float
    se_difference: float
    df: float
    t: float
    p: float
    alpha: float
    ci_level: float
    ci_low: float
    ci_high: float
    ci95_low: float
    ci95_high: float
    tolerance: float | None = None
    tost_p: float | None = None
    tost_p_lower: float | None = None
    tost_p_upper: float | None = None
    equivalent: bool | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _sd(a: np.ndarray) -> float:
    return float(np.std(a, ddof=1)) if a.size >= 2 else math.nan


def difference_test(simulated, measured, tolerance: float | None = None, alpha: float = 0.05,
                    paired: bool = False) -> DifferenceTest:
    """Test the mean difference ``simulated - measured``, unpaired unless ``paired``.

    Parameters
    ----------
    simulated : array_like of shape (n_simulated,), n_simulated >= 1
        Distinct simulated values (one per DEM run: a deterministic test gives one).
    measured : array_like of shape (n_measured,), n_measured >= 1
        Measured values (for example the means of the bench's repeat sets), same units.
    tolerance : float > 0, optional
        Equivalence margin in the units of the data; without it no TOST.
    alpha : float in (0, 0.5)
        Level of the t-test and of the TOST.
    paired : bool
        The values are real pairs (same length, element *i* of both under the same
        conditions): paired t-test and paired TOST.

    Returns
    -------
    DifferenceTest
        Welch's test when both sides hold 2 values or more, the one-sample test when one
        side is a single value, the paired test with ``paired=True``.

    Raises
    ------
    DataError
        Non-numeric, non-finite or empty values; both sides a single value; with
        ``paired``, different lengths or fewer than 2 pairs.
    ConfigError
        A bad ``tolerance`` or ``alpha``.
    """
    alpha = _alpha(alpha)
    tol = None if tolerance is None else _tolerance(tolerance)
    if not isinstance(paired, (bool, np.bool_)):
        raise ConfigError(f"The 'paired' argument must be True or False. Got {paired!r} instead.")
    if paired:
        s, m = _pair(simulated, measured)
    else:
        s, m = _sample("simulated", simulated), _sample("measured", measured)
        if s.size < 2 and m.size < 2:
            raise DataError(
                f"An unpaired test needs at least 2 values on one side (a sample to estimate the scatter "
                f"from). Got simulated {s.tolist()} and measured {m.tolist()}.")
    diff = float(s.mean() - m.mean())
    reference = None
    p_lo = p_up = tost_p = math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # zero variance: handled below
        if paired:
            method = "paired-tost"
            d = DescrStatsW(s - m)
            se, df = float(d.std_mean), float(s.size - 1)
            t, p = (float(x) for x in _st.ttest_rel(s, m))
            ci = d.tconfint_mean(alpha=2 * alpha)
            ci95 = d.tconfint_mean(alpha=0.05)
            if tol is not None:
                tost_p, (_, p_lo, _), (_, p_up, _) = ttost_paired(s, m, -tol, tol)
        elif s.size >= 2 and m.size >= 2:
            method = "welch-tost"
            cm = CompareMeans(DescrStatsW(s), DescrStatsW(m))
            se, df = float(cm.std_meandiff_separatevar), float(cm.dof_satt())
            t, p, _ = cm.ttest_ind(usevar="unequal")
            ci = cm.tconfint_diff(alpha=2 * alpha, usevar="unequal")
            ci95 = cm.tconfint_diff(alpha=0.05, usevar="unequal")
            if tol is not None:
                tost_p, (_, p_lo, _), (_, p_up, _) = ttost_ind(s, m, -tol, tol, usevar="unequal")
        else:
            method = "one-sample-tost"
            # the single value is a constant c, the other side a sample x; the difference is
            # s - m = sign * (mean(x) - c) with sign +1 for a simulated sample, -1 for a measured one
            if s.size == 1:
                reference, x, c, sign = "simulated", m, float(s[0]), -1.0
            else:
                reference, x, c, sign = "measured", s, float(m[0]), 1.0
            d = DescrStatsW(x)
            se, df = float(d.std_mean), float(x.size - 1)
            t, p, _ = d.ttest_mean(c)
            t = sign * float(t)
            lo, hi = d.tconfint_mean(alpha=2 * alpha)
            lo95, hi95 = d.tconfint_mean(alpha=0.05)
            ci = (lo - c, hi - c) if sign > 0 else (c - hi, c - lo)
            ci95 = (lo95 - c, hi95 - c) if sign > 0 else (c - hi95, c - lo95)
            if tol is not None:
                # DescrStatsW.ttost_mean(low, upp): H0 mean(x) <= low, then H0 mean(x) >= upp
                tost_p, (_, p1, _), (_, p2, _) = d.ttost_mean(c - tol, c + tol)
                # a measured sample: mean(m) > c - tol is difference < +tol (the upper test)
                p_lo, p_up = (p1, p2) if sign > 0 else (p2, p1)
    if not (se > 0 and math.isfinite(se)):
        # no scatter on either side: the t statistics are 0/0 or +-inf; report them as undefined
        t = p = p_lo = p_up = tost_p = math.nan
        ci = ci95 = (math.nan, math.nan)
    equivalent = None
    if tol is not None:
        equivalent = bool(float(tost_p) < alpha)    # NaN -> False
    return DifferenceTest(
        method=method, reference=reference, n_simulated=int(s.size), n_measured=int(m.size),
        mean_simulated=float(s.mean()), mean_measured=float(m.mean()), sd_simulated=_sd(s), sd_measured=_sd(m),
        mean_difference=diff, se_difference=float(se), df=float(df), t=float(t), p=float(p), alpha=alpha,
        ci_level=1.0 - 2.0 * alpha, ci_low=float(ci[0]), ci_high=float(ci[1]),
        ci95_low=float(ci95[0]), ci95_high=float(ci95[1]),
        tolerance=tol, tost_p=None if tol is None else float(tost_p),
        tost_p_lower=None if tol is None else float(p_lo), tost_p_upper=None if tol is None else float(p_up),
        equivalent=equivalent)


# --- power of the equivalence test ---------------------------------------------------------------
def welch_df(sd_simulated, n_simulated, sd_measured, n_measured):
    """Welch–Satterthwaite degrees of freedom of ``mean_s - mean_m`` (Satterthwaite 1946;
    Welch 1947): ``(v_s + v_m)² / (v_s²/(n_s - 1) + v_m²/(n_m - 1))`` with ``v = sd²/n``.

    The same number as :meth:`statsmodels.stats.weightstats.CompareMeans.dof_satt` on data;
    here from summary statistics, so that the power can be computed for sample sizes not
    run yet.  The sizes may be arrays (they broadcast).  NaN when both SDs are 0.
    """
    n_s = np.asarray(n_simulated, dtype=float)
    n_m = np.asarray(n_measured, dtype=float)
    v_s, v_m = float(sd_simulated) ** 2 / n_s, float(sd_measured) ** 2 / n_m
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (v_s + v_m) ** 2 / (v_s ** 2 / (n_s - 1.0) + v_m ** 2 / (n_m - 1.0))
    return float(out) if np.ndim(out) == 0 else out


def tost_power(tolerance, se, df, alpha: float = 0.05):
    """Power of the two one-sided tests within ``±tolerance`` at a true difference of 0.

    Each one-sided t-test (H0: difference <= -tolerance, and H0: difference >= +tolerance)
    has, at a true difference of 0, the noncentral-t power ``P`` of
    :func:`statsmodels.stats.power.ttest_power` with noncentrality ``tolerance / se`` and
    ``df`` degrees of freedom (``alternative="larger"``; the two are equal by symmetry).  The
    TOST rejects when both reject, so its power is at least ``P + P - 1`` (Bonferroni bound
    of the intersection), which is what is returned (floored at 0).  The exact power needs
    the joint distribution of the two statistics (Owen's Q function, Phillips 1990), which
    statsmodels does not provide.  For Welch's test ``df`` is the Welch–Satterthwaite value
    of the assumed SDs, while the test itself uses the estimated one, so the result is an
    approximation: within a few hundredths of the simulated power of the TOST once the power
    is useful (above about 0.6, checked by Monte Carlo in the tests) and conservative below
    (with three measured values it can be half the simulated power).  Why not
    :class:`statsmodels.stats.power.TTestIndPower`: it is the power of a difference test
    with a pooled variance (Student's df ``n1 + n2 - 2``), neither an equivalence test nor
    Welch's.

    Parameters
    ----------
    tolerance : float > 0
    se : float or array
        Standard error of the estimated difference (units of the data).
    df : float or array
    alpha : float in (0, 0.5)

    Returns
    -------
    float or ndarray in [0, 1] (NaN where ``se`` is not > 0 or ``df`` is not finite)
    """
    tol = _tolerance(tolerance)
    alpha = _alpha(alpha)
    se = np.asarray(se, dtype=float)
    df = np.asarray(df, dtype=float)
    ok = (se > 0) & np.isfinite(se) & (df > 0) & np.isfinite(df)
    with np.errstate(divide="ignore", invalid="ignore"):
        ncp = np.where(ok, tol / np.where(ok, se, 1.0), 1.0)
        one = ttest_power(ncp, nobs=1, alpha=alpha, df=np.where(ok, df, 1.0), alternative="larger")
    out = np.where(ok, np.clip(2.0 * np.asarray(one, dtype=float) - 1.0, 0.0, 1.0), np.nan)
    return float(out) if out.ndim == 0 else out


def _sizes(name: str, n, low: int) -> np.ndarray:
    a = np.asarray(n)
    if a.dtype == bool or not np.issubdtype(a.dtype, np.number) or np.any(a < low) or np.any(a != np.floor(a)):
        raise ConfigError(f"The '{name}' argument must be an integer >= {low} (or an array of them). "
                          f"Got {n!r} instead.")
    return a.astype(float)


def welch_tost_power(tolerance, sd_simulated, n_simulated, sd_measured, n_measured, alpha: float = 0.05):
    """Power of Welch's TOST (:func:`tost_power`) with standard error
    ``sqrt(sd_s²/n_s + sd_m²/n_m)`` and the Welch–Satterthwaite df (:func:`welch_df`),
    at a true difference of 0 and the given SDs.  The sizes (>= 2) may be arrays."""
    sd_s, sd_m = _sd_arg("sd_simulated", sd_simulated), _sd_arg("sd_measured", sd_measured)
    n_s, n_m = _sizes("n_simulated", n_simulated, 2), _sizes("n_measured", n_measured, 2)
    se = np.sqrt(sd_s ** 2 / n_s + sd_m ** 2 / n_m)
    return tost_power(tolerance, se, welch_df(sd_s, n_s, sd_m, n_m), alpha)


def one_sample_tost_power(tolerance, sd, n, alpha: float = 0.05):
    """Power of the one-sample (or paired) TOST (:func:`tost_power`) of a sample of size ``n``
    and SD ``sd`` against a constant: standard error ``sd / sqrt(n)``, ``n - 1`` df; each
    one-sided power is that of :class:`statsmodels.stats.power.TTestPower` with effect size
    ``tolerance / sd`` and ``alternative="larger"``.  ``n`` (>= 2) may be an array."""
    sd = _sd_arg("sd", sd)
    n = _sizes("n", n, 2)
    return tost_power(tolerance, sd / np.sqrt(n), n - 1.0, alpha)


def _first_n(power_of_n) -> int | None:
    """Smallest n in [2, POWER_SEARCH_MAX_N] with power >= POWER_TARGET, else None."""
    ns = np.arange(2, POWER_SEARCH_MAX_N + 1)
    pw = np.asarray(power_of_n(ns), dtype=float)
    hit = np.nonzero(pw >= POWER_TARGET)[0]
    return int(ns[hit[0]]) if hit.size else None


def _n_text(n: int | None) -> str:
    return str(n) if n is not None else f"more than {POWER_SEARCH_MAX_N}"


def _power_keys(dt: DifferenceTest) -> dict:
    """``power``, ``power_limit``, ``repeats_for_80_power``, ``measured_for_80_power``,
    ``pairs_for_80_power`` and ``power_note`` of a test with a tolerance."""
    tol, a = dt.tolerance, dt.alpha
    out = {"power": None, "power_limit": None, "repeats_for_80_power": None, "measured_for_80_power": None,
           "pairs_for_80_power": None, "power_note": ""}
    sd_s = 0.0 if math.isnan(dt.sd_simulated) else dt.sd_simulated
    sd_m = 0.0 if math.isnan(dt.sd_measured) else dt.sd_measured
    target = f"{POWER_TARGET:.0%} power"
    if not (dt.se_difference > 0 and math.isfinite(dt.se_difference)):
        out["power_note"] = "no scatter on either side (standard error 0): the power is undefined"
        return out
    if dt.method == "paired-tost":
        n = dt.n_simulated
        sd_d = dt.se_difference * math.sqrt(n)
        out["power"] = float(one_sample_tost_power(tol, sd_d, n, a))
        out["power_limit"] = 1.0
        out["pairs_for_80_power"] = _first_n(lambda k: one_sample_tost_power(tol, sd_d, k, a))
        out["power_note"] = (f"paired: the {n} pairs are the sample; "
                             f"{_n_text(out['pairs_for_80_power'])} pairs give {target}")
    elif dt.method == "welch-tost":
        n_s, n_m = dt.n_simulated, dt.n_measured
        out["power"] = float(welch_tost_power(tol, sd_s, n_s, sd_m, n_m, a))
        # unlimited simulated repeats: the simulated mean is exact, the measured mean's scatter is left
        out["power_limit"] = float(one_sample_tost_power(tol, sd_m, n_m, a)) if sd_m > 0 else 1.0
        out["repeats_for_80_power"] = _first_n(lambda k: welch_tost_power(tol, sd_s, k, sd_m, n_m, a))
        out["measured_for_80_power"] = _first_n(lambda k: welch_tost_power(tol, sd_s, n_s, sd_m, k, a))
        if out["repeats_for_80_power"] is None:
            out["power_note"] = (f"{target} is not reachable by simulated repeats: with {n_m} measured values "
                                 f"(df {n_m - 1}) the power tends to {out['power_limit']:.3g}; "
                                 + (f"{out['measured_for_80_power']} measured values would give it"
                                    if out["measured_for_80_power"] is not None else
                                    f"nor by measured values with {n_s} simulated repeats"))
        else:
            out["power_note"] = f"{out['repeats_for_80_power']} simulated repeats give {target}"
    elif dt.reference == "simulated":
        # a deterministic simulation: its repeats are one run, only the bench can add data
        n_m = dt.n_measured
        out["power"] = float(one_sample_tost_power(tol, sd_m, n_m, a))
        out["power_limit"] = out["power"]
        out["repeats_for_80_power"] = 1 if out["power"] >= POWER_TARGET else None
        out["measured_for_80_power"] = _first_n(lambda k: one_sample_tost_power(tol, sd_m, k, a))
        out["power_note"] = ("one simulated value (a deterministic test: its repeats are one run), so simulated "
                             f"repeats cannot change the power; {_n_text(out['measured_for_80_power'])} measured "
                             f"values give {target}")
    else:
        # one measured value without a spread, taken as exact: only the simulated scatter counts
        n_s = dt.n_simulated
        out["power"] = float(one_sample_tost_power(tol, sd_s, n_s, a))
        out["power_limit"] = 1.0
        out["repeats_for_80_power"] = _first_n(lambda k: one_sample_tost_power(tol, sd_s, k, a))
        out["power_note"] = ("one measured value, taken as exact (its own scatter is unknown and left out); "
                             f"{_n_text(out['repeats_for_80_power'])} simulated repeats give {target}")
    return out


# --- everything in one dict -----------------------------------------------------------------------
def verify(simulated, measured, tolerance: float | None = None, alpha: float = 0.05,
           paired: bool = False) -> dict:
    """All verification numbers in one dict (:func:`difference_test`, power, the paired extra).

    Parameters
    ----------
    simulated : array_like of shape (n_simulated,), n_simulated >= 1
        Distinct simulated values (a deterministic DEM test: one).
    measured : array_like of shape (n_measured,), n_measured >= 1
        Measured values, same units (for example the means of the repeat sets).
    tolerance : float > 0, optional
        Equivalence margin (units of the data).
    alpha : float in (0, 0.5)
    paired : bool
        The values are real pairs (see :func:`difference_test`).

    Returns
    -------
    dict with keys
        ``method`` (:data:`METHODS`), ``reference`` (one-sample: the constant side),
        ``n_simulated``, ``n_measured``, ``n`` (``n_simulated``; the number of pairs for a
        paired test), ``mean_simulated``, ``mean_measured``, ``sd_simulated``,
        ``sd_measured``, ``mean_difference`` (``mean_s - mean_m``), ``se_difference``,
        ``t``, ``p``, ``df`` (the two-sided t-test of the chosen method: Welch, one-sample or
        paired; ``df`` Welch–Satterthwaite for Welch), ``significant`` (``p < alpha``; False
        when p is NaN), ``alpha``, ``ci_level`` (``1 - 2 alpha``), ``ci_low``, ``ci_high``,
        ``ci95_low``, ``ci95_high``, ``relative_error_percent`` (``|mean_s - mean_m| /
        |mean_m| * 100``; for a paired test the mean of the pairs' relative errors; None when
        the measured mean is 0), ``sd_difference`` (paired test only), ``paired`` (None, or
        when the two sides have the same length >= 2 the paired t-test by position: ``t``,
        ``p``, ``df``, ``n``, ``mean_difference``, ``sd_difference`` and with a tolerance
        ``tost_p``, ``equivalent`` -- meaningful only if the positions are real pairs); and with
        a tolerance also ``tolerance``, ``equivalent``, ``tost_p``, ``tost_p_lower``,
        ``tost_p_upper``, ``power`` (TOST power at a true difference of 0 and the observed
        SDs, :func:`tost_power`), ``power_limit`` (the power with unlimited simulated
        repeats), ``repeats_for_80_power`` (smallest number of simulated values with 80 %
        power, at most :data:`POWER_SEARCH_MAX_N`; None when not reachable or, for a paired
        test, not the sample size), ``measured_for_80_power`` (the same for measured values,
        the simulated side as it is), ``pairs_for_80_power`` (paired tests) and
        ``power_note``.

    Raises
    ------
    DataError, ConfigError
        See :func:`difference_test`.
    """
    dt = difference_test(simulated, measured, tolerance=tolerance, alpha=alpha, paired=paired)
    s, m = np.asarray(simulated, dtype=float), np.asarray(measured, dtype=float)
    if paired:
        rel = None if np.any(m == 0.0) else relative_error_percent(s, m)
    else:
        rel = None if dt.mean_measured == 0.0 else abs(dt.mean_difference) / abs(dt.mean_measured) * 100.0
    out = {
        "method": dt.method,
        "reference": dt.reference,
        "n_simulated": dt.n_simulated,
        "n_measured": dt.n_measured,
        "n": dt.n_simulated,
        "mean_simulated": dt.mean_simulated,
        "mean_measured": dt.mean_measured,
        "sd_simulated": dt.sd_simulated,
        "sd_measured": dt.sd_measured,
        "mean_difference": dt.mean_difference,
        "se_difference": dt.se_difference,
        "t": dt.t,
        "p": dt.p,
        "df": int(dt.df) if float(dt.df).is_integer() else dt.df,
        "significant": bool(dt.p < dt.alpha),
        "alpha": dt.alpha,
        "ci_level": dt.ci_level,
        "ci_low": dt.ci_low,
        "ci_high": dt.ci_high,
        "ci95_low": dt.ci95_low,
        "ci95_high": dt.ci95_high,
        "relative_error_percent": rel,
        "paired": None,
    }
    if s.size == m.size >= 2:
        tt = paired_t_test(s, m)
        pd_ = tt.to_dict()
        if tolerance is not None:
            eq = equivalence_test(s, m, tolerance, alpha)
            pd_.update(tost_p=eq.p, equivalent=eq.equivalent)
        out["paired"] = pd_
        if paired:
            out["sd_difference"] = tt.sd_difference
    if tolerance is not None:
        out.update(tolerance=dt.tolerance, equivalent=dt.equivalent, tost_p=dt.tost_p,
                   tost_p_lower=dt.tost_p_lower, tost_p_upper=dt.tost_p_upper)
        out.update(_power_keys(dt))
    return out
