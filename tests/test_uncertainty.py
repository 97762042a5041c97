"""Confidence intervals of calibrated values (doe_straw.uncertainty): coverage on problems with
a known truth, agreement with the delta method, the level-set band, agreement of the
vectorised solvers with the inversion itself, censored draws, target standard errors and
input errors.  No DEM engine: the responses are formulas plus seeded noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from doe_straw.errors import ConfigError, DataError
from doe_straw.factors import FactorSpace
from doe_straw.inversion import invert
from doe_straw.uncertainty import (InversionInterval, _draws_for, _OneDraw, inversion_interval, min_draws,
                                   target_standard_error)
from surrogates import GaussianProcessSurrogate, PolynomialSurrogate

SPACE_1 = FactorSpace(["e=0.30:0.45"])
SPACE_2 = FactorSpace(["A=0.35:0.45", "B=0.06:0.08"])


def _poly(degree, X, y, space):
    return PolynomialSurrogate(degree=degree, factor_names=space.names,
                               factor_ranges=space.bounds).fit(np.asarray(X, float).reshape(len(y), -1), y)


# --- coverage with a known truth ------------------------------------------------------------------
def test_coverage_of_a_one_factor_quadratic_calibration():
    """200 simulated calibrations: a 5-level sweep with 3 replicates of h = 70 e^2 (a rebound
    height in mm) plus noise (SD 0.25 mm), a measured target with known SE 0.15 mm at the true
    e = 0.36; quadratic fit, inversion, 95 % interval (300 draws).  The interval must hold the
    true e in 91-98.5 % of the calibrations (binomial 200 x 0.95: 95 % +- 2.3 SD)."""
    x = np.repeat(np.linspace(0.30, 0.45, 5), 3)
    e_true, se, sigma = 0.36, 0.15, 0.25
    rng = np.random.default_rng(20240)
    hits, n = 0, 200
    for rep in range(n):
        y = 70.0 * x ** 2 + rng.normal(0.0, sigma, x.size)
        target = 70.0 * e_true ** 2 + rng.normal(0.0, se)
        model = _poly(2, x, y, SPACE_1)
        ci = inversion_interval({"h": model}, SPACE_1, {"h": target}, {"h": se}, n_boot=300, seed=rep)
        lo, hi = ci.intervals["e"]
        hits += lo <= e_true <= hi
    assert 0.91 <= hits / n <= 0.985, hits / n


def test_coverage_of_a_level_set_point_and_its_band():
    """Two factors, one target: y = 33 + A + 0.8 B (coded) plus noise on a replicated 2^2 +
    centre design, linear fit.  The true picked point (closest to the centre in coded units)
    is (t - 33) g / |g|^2; the band at the listed point nearest A = 0.40 must hold the true B
    of the curve there, B = (t - 33 - u) / 0.8.  200 calibrations, 200 draws each."""
    pts = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, 0]], float)
    Zc = np.repeat(pts, 3, axis=0)
    X = np.column_stack([0.40 + 0.05 * Zc[:, 0], 0.07 + 0.01 * Zc[:, 1]])
    c0, g, t_true, se, sigma = 33.0, np.array([1.0, 0.8]), 33.4, 0.1, 0.2
    z_star = (t_true - c0) * g / (g @ g)
    x_star = np.array([0.40, 0.07]) + z_star * np.array([0.05, 0.01])
    rng = np.random.default_rng(5)
    hit_a = hit_b = hit_band = 0
    n = 200
    for rep in range(n):
        y = c0 + Zc @ g + rng.normal(0.0, sigma, len(Zc))
        target = t_true + rng.normal(0.0, se)
        model = _poly(1, X, y, SPACE_2)
        res = invert({"y": model}, SPACE_2, {"y": target}, n_level_set=5)
        ci = inversion_interval({"y": model}, SPACE_2, {"y": target}, {"y": se}, n_boot=200, seed=rep,
                                result=res, n_level_set=5)
        hit_a += ci.intervals["A"][0] <= x_star[0] <= ci.intervals["A"][1]
        hit_b += ci.intervals["B"][0] <= x_star[1] <= ci.intervals["B"][1]
        bp = min(ci.band["points"], key=lambda p: abs(p["factor"] - 0.40))
        u = (bp["factor"] - 0.40) / 0.05
        b_true = 0.07 + 0.01 * (t_true - c0 - g[0] * u) / g[1]
        hit_band += bp["low"] <= b_true <= bp["high"]
    for name, hits in (("A", hit_a), ("B", hit_b), ("band", hit_band)):
        assert 0.91 <= hits / n <= 0.985, (name, hits / n)


# --- the delta method -------------------------------------------------------------------------------
def _linear_fit(n_levels=6, reps=5, seed=1):
    rng = np.random.default_rng(seed)
    x = np.repeat(np.linspace(0.30, 0.45, n_levels), reps)
    y = 2.0 + 20.0 * x + rng.normal(0.0, 0.1, x.size)
    return _poly(1, x, y, SPACE_1)


def test_linear_width_is_the_delta_method_width():
    """x = (y* - b0) / b1; by the delta method var x = (SE^2 + var b0 + x^2 var b1 + 2 x cov) / b1^2
    (coefficient covariance of the fit, actual units).  The bootstrap interval's width must be
    within 20 % of 2 z_0.975 sd x."""
    model = _linear_fit()
    target, se = 9.3, 0.05
    ci = inversion_interval({"h": model}, SPACE_1, {"h": target}, {"h": se}, n_boot=2000, seed=3)
    b0, b1 = model.results_.coefficients("actual").to_numpy()
    C = model.results_.cov_params("actual").to_numpy()
    x_hat = (target - b0) / b1
    var = (se ** 2 + C[0, 0] + x_hat ** 2 * C[1, 1] + 2 * x_hat * C[0, 1]) / b1 ** 2
    width_delta = 2 * stats.norm.ppf(0.975) * math.sqrt(var)
    lo, hi = ci.intervals["e"]
    assert lo < x_hat < hi
    assert (hi - lo) == pytest.approx(width_delta, rel=0.2)
    assert ci.sd["e"] == pytest.approx(math.sqrt(var), rel=0.2)


def test_band_width_is_the_delta_method_width_on_a_plane():
    """Linear in two factors, y = b0 + b1 A + b2 B: at fixed A the curve's B = (t - b0 - b1 A) / b2,
    with delta-method variance g' C g + SE^2 / b2^2, g = -(1, A, B) / b2."""
    rng = np.random.default_rng(11)
    pts = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], float)
    Zc = np.repeat(pts, 4, axis=0)
    X = np.column_stack([0.40 + 0.05 * Zc[:, 0], 0.07 + 0.01 * Zc[:, 1]])
    y = 33.0 + Zc @ np.array([1.0, 0.8]) + rng.normal(0.0, 0.1, len(Zc))
    model = _poly(1, X, y, SPACE_2)
    target, se = 33.3, 0.05
    ci = inversion_interval({"y": model}, SPACE_2, {"y": target}, {"y": se}, n_boot=2000, seed=2, n_level_set=11)
    b = model.results_.coefficients("actual").to_numpy()
    C = model.results_.cov_params("actual").to_numpy()
    checked = 0
    for p in ci.band["points"]:
        if p["n_failed"]:
            continue
        a_val = p["factor"]
        b_val = (target - b[0] - b[1] * a_val) / b[2]
        assert p["other"] == pytest.approx(b_val, rel=1e-9)
        grad = -np.array([1.0, a_val, b_val]) / b[2]
        sd = math.sqrt(grad @ C @ grad + se ** 2 / b[2] ** 2)
        assert p["high"] - p["low"] == pytest.approx(2 * stats.norm.ppf(0.975) * sd, rel=0.2)
        checked += 1
    assert checked >= 5


# --- the draws are solved as the inversion solves them ------------------------------------------
@pytest.mark.parametrize("kind", ["polynomial", "gp"])
@pytest.mark.parametrize("rule, reference", [("closest_to_centre", None),
                                             ("closest_to_reference", {"A": 0.36, "B": 0.079})])
def test_level_set_draws_agree_with_the_inversion_of_each_draw(kind, rule, reference):
    rng = np.random.default_rng(0)
    a = np.repeat(np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [-1.414, 0], [1.414, 0], [0, -1.414],
                            [0, 1.414]] + [[0, 0]] * 5), 3, axis=0)
    X = np.column_stack([0.40 + 0.05 * a[:, 0], 0.07 + 0.01 * a[:, 1]])
    y = (33.5 + 1.2 * a[:, 0] + 0.8 * a[:, 1] - 0.3 * a[:, 0] * a[:, 1] - 0.5 * a[:, 0] ** 2
         - 0.4 * a[:, 1] ** 2 + rng.normal(0, 0.3, len(a)))
    if kind == "polynomial":
        model = _poly(2, X, y, SPACE_2)
        tol = 1e-6
    else:
        model = GaussianProcessSurrogate(factor_names=SPACE_2.names, factor_ranges=SPACE_2.bounds, random_state=0,
                                         n_restarts_optimizer=0).fit(X, y)
        tol = 2e-3                # bilinear interpolation of the drawn deviation between grid nodes
    n = 200
    ci = inversion_interval({"h": model}, SPACE_2, {"h": 33.6}, {"h": 0.3}, n_boot=n, seed=3, rule=rule,
                            reference=reference)
    # the same draws, in the same order, solved one by one by invert()
    gen = np.random.default_rng(3)
    draws = _draws_for("h", model, SPACE_2, n, gen, "t")
    T = 33.6 + 0.3 * gen.standard_normal((n, 1))
    n_hits = 0
    for b in range(0, n, 9):
        try:
            r = invert({"h": _OneDraw(draws, b, SPACE_2)}, SPACE_2, {"h": float(T[b, 0])}, rule=rule,
                       reference=reference)
        except Exception:          # no root: censored in the interval
            continue
        got = (ci.draws[b] - SPACE_2.centre) / SPACE_2.half_ranges
        want = np.array([r.solution_coded[k] for k in SPACE_2.names])
        assert np.max(np.abs(got - want)) < tol, (b, got, want)
        n_hits += 1
    assert n_hits >= 15


def test_one_factor_draws_agree_with_the_inversion_of_each_draw():
    """Two roots (a peak in the range) and a joint least-squares inversion of two responses."""
    rng = np.random.default_rng(0)
    x = np.repeat(np.linspace(0.30, 0.45, 5), 3)
    y = 5 - 400 * (x - 0.375) ** 2 + rng.normal(0, 0.05, x.size)
    y2 = 1 + 5 * x + rng.normal(0, 0.2, x.size)
    m, m2 = _poly(2, x, y, SPACE_1), _poly(2, x, y2, SPACE_1)
    for surr, tg in (({"y": m}, {"y": 4.5}), ({"y": m, "z": m2}, {"y": 4.5, "z": 2.9})):
        se = {k: 0.05 for k in tg}
        ci = inversion_interval(surr, SPACE_1, tg, se, n_boot=200, seed=3, rule="closest_to_reference",
                                reference={"e": 0.44})
        gen = np.random.default_rng(3)
        draws = [_draws_for(r, surr[r], SPACE_1, 200, gen, "t") for r in tg]
        T = np.array(list(tg.values())) + np.array(list(se.values())) * gen.standard_normal((200, len(tg)))
        for b in range(0, 200, 5):
            r = invert({k: _OneDraw(d, b, SPACE_1) for k, d in zip(tg, draws)}, SPACE_1,
                       {k: float(T[b, j]) for j, k in enumerate(tg)}, rule="closest_to_reference",
                       reference={"e": 0.44})
            assert ci.draws[b, 0] == pytest.approx(r.solution["e"], abs=1e-7)


# --- censored draws, reproducibility, exact data -------------------------------------------------
def test_draws_without_a_root_are_counted_and_censored_at_the_edge():
    model = _linear_fit()
    b0, b1 = model.results_.coefficients("actual").to_numpy()
    top = b0 + b1 * 0.45                      # the fit's value at the upper end of the range
    ci = inversion_interval({"h": model}, SPACE_1, {"h": top - 0.01}, {"h": 0.05}, n_boot=1000, seed=0)
    assert 0.2 * 1000 < ci.n_failed < 0.8 * 1000           # about half the targets lie beyond the reach
    assert ci.intervals["e"][1] == pytest.approx(0.45, abs=1e-12) and ci.at_edge["e"] == ["high"]
    assert np.all(np.isfinite(ci.draws)) and ci.draws.max() == pytest.approx(0.45)
    d = ci.to_dict()
    assert d["n_failed"] == ci.n_failed and d["at_edge"] == {"e": ["high"]}
    assert "censored" in d["failed_draws"]


def test_the_same_seed_gives_the_same_interval():
    model = _linear_fit()
    one = inversion_interval({"h": model}, SPACE_1, {"h": 9.3}, {"h": 0.05}, n_boot=300, seed=7).to_dict()
    two = inversion_interval({"h": model}, SPACE_1, {"h": 9.3}, {"h": 0.05}, n_boot=300, seed=7).to_dict()
    other = inversion_interval({"h": model}, SPACE_1, {"h": 9.3}, {"h": 0.05}, n_boot=300, seed=8).to_dict()
    assert one == two and one["intervals"] != other["intervals"]
    assert set(one) >= {"level", "method", "n_boot", "n_failed", "intervals"}
    assert one["level"] == 0.95 and one["n_boot"] == 300 and one["seed"] == 7


def test_exact_data_and_an_exact_target_give_a_point():
    x = np.linspace(0.30, 0.45, 5)
    model = _poly(2, x, 70 * x ** 2, SPACE_1)
    ci = inversion_interval({"h": model}, SPACE_1, {"h": 9.17}, None, n_boot=200, seed=0)
    lo, hi = ci.intervals["e"]
    assert lo == pytest.approx(math.sqrt(9.17 / 70), rel=1e-9) and hi == pytest.approx(lo, rel=1e-9)
    assert ci.target_se == {"h": 0.0}


def test_normal_coefficient_draws_are_narrower_with_few_residual_df():
    """With 2 residual df the multivariate t (default) carries the uncertainty of s^2; the
    plug-in normal does not."""
    rng = np.random.default_rng(3)
    x = np.linspace(0.30, 0.45, 5)
    model = _poly(2, x, 70 * x ** 2 + rng.normal(0, 0.2, 5), SPACE_1)
    t_ci = inversion_interval({"h": model}, SPACE_1, {"h": 9.17}, n_boot=2000, seed=0)
    n_ci = inversion_interval({"h": model}, SPACE_1, {"h": 9.17}, n_boot=2000, seed=0, coefficients="normal")
    assert "2 residual df" in t_ci.coefficients["h"] and "normal" in n_ci.coefficients["h"]
    assert np.diff(n_ci.intervals["e"])[0] < np.diff(t_ci.intervals["e"])[0]


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_gp_interval_agrees_with_the_adaptive_half_width_for_an_exact_target():
    """The adaptive design's solution_half_width (delta method on the GP's standard deviation of
    the mean) and the bootstrap of the same posterior agree when the target is exact and the
    response nearly linear over the interval."""
    from doe_straw.adaptive import _Posterior, _solution_half_width, adaptive_kernel

    rng = np.random.default_rng(4)
    x = np.repeat(np.linspace(0.30, 0.45, 6), 3)
    y = 70 * x ** 2 + rng.normal(0, 0.3, x.size)
    gp = GaussianProcessSurrogate(kernel=adaptive_kernel(1), factor_names=["e"], factor_ranges=[(0.30, 0.45)],
                                  random_state=0).fit(x[:, None], y)
    res = invert({"h": gp}, SPACE_1, {"h": 9.17})
    ci = inversion_interval({"h": gp}, SPACE_1, {"h": 9.17}, None, n_boot=2000, seed=0, result=res)
    post = _Posterior(gp.estimator_, gp.estimator_.X_train_, gp.estimator_.y_train_)
    hw, _, _ = _solution_half_width([post], np.array([res.solution_coded["e"]]), np.ones(1),
                                    stats.norm.ppf(0.975), np.ones(1))
    half = (ci.intervals["e"][1] - ci.intervals["e"][0]) / 2
    assert half == pytest.approx(hw[0] * SPACE_1[0].half_range, rel=0.2)
    assert "Gaussian-process posterior" in ci.coefficients["h"]


def test_several_targets_and_factors_are_solved_draw_by_draw():
    rng = np.random.default_rng(2)
    a = np.repeat(np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [0, 0]], float), 3, axis=0)
    X = np.column_stack([0.40 + 0.05 * a[:, 0], 0.07 + 0.01 * a[:, 1]])
    m1 = _poly(1, X, 30 + a @ [1.0, 0.5] + rng.normal(0, 0.1, len(a)), SPACE_2)
    m2 = _poly(1, X, 10 + a @ [0.3, -1.0] + rng.normal(0, 0.1, len(a)), SPACE_2)
    ci = inversion_interval({"p": m1, "q": m2}, SPACE_2, {"p": 30.2, "q": 10.1}, {"p": 0.05, "q": 0.05},
                            n_boot=200, seed=0)
    sol = invert({"p": m1, "q": m2}, SPACE_2, {"p": 30.2, "q": 10.1}).solution
    for k in SPACE_2.names:
        assert ci.intervals[k][0] < sol[k] < ci.intervals[k][1]
    assert ci.band is None and "band" not in ci.to_dict()


# --- target standard errors ------------------------------------------------------------------------
def test_target_standard_error_of_set_means_a_spread_and_a_single_mean():
    sets = [20.03, 21.11, 19.25]
    se, src = target_standard_error(sets)
    assert src == "sets" and se == pytest.approx(np.std(sets, ddof=1) / math.sqrt(3), rel=1e-12)
    se, src = target_standard_error(sets, float(np.std(sets, ddof=1)), spread_is_sd_of_values=True)
    assert src == "sets" and se == pytest.approx(np.std(sets, ddof=1) / math.sqrt(3), rel=1e-12)
    assert target_standard_error(9.17, 0.4) == (0.4, "spread")         # one value: its SD is the SE
    assert target_standard_error(sets, 0.6) == pytest.approx((0.6 / math.sqrt(3), "spread"))
    assert target_standard_error(9.17) == (0.0, "none")
    with pytest.raises(ConfigError, match=r"spread of a target must be a number > 0. Got -1"):
        target_standard_error(9.17, -1)
    with pytest.raises(DataError, match="finite numbers"):
        target_standard_error([1.0, float("nan")])


def test_campaign_targets_carry_their_standard_errors():
    from pathlib import Path

    from doe_straw.campaign import load_campaign

    c = load_campaign(Path(__file__).resolve().parents[1] / "examples" / "rice_straw_mock.yaml")
    t = {s.name: s.targets for s in c.steps}
    assert (t["e_s"][0].se, t["e_s"][0].se_source) == (0.0, "none")         # one measured mean at 70 mm
    slope = [149.21, 151.46, 150.42]
    assert t["mu_r1"][0].se_source == "sets"
    assert t["mu_r1"][0].se == pytest.approx(np.std(slope, ddof=1) / math.sqrt(3), rel=1e-12)
    assert t["mu_1"][0].se_source == "sets"                                 # spread: sd
    assert t["mu_1"][0].se == pytest.approx(t["mu_1"][0].spread / math.sqrt(3), rel=1e-12)
    assert {x.se_source for x in t["e_r"]} == {"none"}
    assert t["mu_2"][0].to_dict()["se_source"] == "sets"


# --- input errors --------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, message", [
    ({"level": 1.5}, r"The 'level' argument of inversion_interval must be a number in \(0, 1\).*Got 1.5"),
    ({"n_boot": 50}, r"The 'n_boot' argument of inversion_interval must be an integer >= 200 at level 0.95.*"
                     r"Got 50"),
    ({"n_boot": 500, "level": 0.99}, r"integer >= 1000 at level 0.99.*Got 500"),
    ({"seed": -1}, r"The 'seed' argument .* None, an integer >= 0 or a numpy.random.Generator. Got -1"),
    ({"coefficients": "bayes"}, r"The 'coefficients' argument .* one of \['t', 'normal'\]. Got 'bayes'"),
    ({"target_se": {"z": 1.0}}, r"'target_se' argument of inversion_interval names \['z'\], which have no "
                                r"target; accepted: \['h'\]"),
    ({"target_se": {"h": -0.1}}, r"standard error of target 'h' \('target_se'\) must be a finite number >= 0. "
                                 r"Got -0.1"),
    ({"target_se": [0.1]}, r"The 'target_se' argument .* dict response -> standard error"),
])
def test_bad_arguments_are_config_errors(kwargs, message):
    model = _linear_fit()
    kw = {"target_se": None, "n_boot": 200, **kwargs}
    with pytest.raises(ConfigError, match=message):
        inversion_interval({"h": model}, SPACE_1, {"h": 9.3}, **kw)


def test_a_surrogate_without_a_covariance_is_refused():
    class Flat:
        factor_names = ["e"]

        def predict(self, X):
            return np.full(len(X), 1.0) + np.asarray(X, float)[:, 0]

    with pytest.raises(ConfigError, match=r"The surrogate for 'h' \(Flat\) exposes neither polynomial "
                                          r"coefficients .* accepts fitted PolynomialSurrogate"):
        inversion_interval({"h": Flat()}, SPACE_1, {"h": 1.4}, n_boot=200)


def test_min_draws():
    assert min_draws(0.95) == 200 and min_draws(0.9) == 100 and min_draws(0.99) == 1000
    assert isinstance(inversion_interval({"h": _linear_fit()}, SPACE_1, {"h": 9.3}, n_boot=200), InversionInterval)
