"""Unit and contract tests of the surrogates package on synthetic data with known answers."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

import straw_errors
from surrogates import (
    SURROGATE_NAMES,
    GaussianProcessSurrogate,
    PolynomialSurrogate,
    ResponseSurface,
    make_surrogate,
)
from surrogates.polynomial import polynomial_exponents, term_names

RANGES = [(0.35, 0.45), (0.06, 0.08)]

# Generating quadratic in ACTUAL units: y = sum_t TRUE[t] * monomial_t(mu2, mur2)
TRUE = {
    "Intercept": 20.0,
    "mu2": 30.0,
    "mur2": 150.0,
    "mu2:mur2": 200.0,
    "mu2^2": -40.0,
    "mur2^2": -900.0,
}


def _quadratic_actual(coef, X):
    a, b = X[:, 0], X[:, 1]
    return (coef["Intercept"] + coef["mu2"] * a + coef["mur2"] * b + coef["mu2:mur2"] * a * b
            + coef["mu2^2"] * a**2 + coef["mur2^2"] * b**2)


def _grid3(reps=1):
    lv = [np.array([0.35, 0.40, 0.45]), np.array([0.06, 0.07, 0.08])]
    g = np.array([[a, b] for a in lv[0] for b in lv[1]])
    return np.tile(g, (reps, 1))


# --- polynomial: recovery of known coefficients -------------------------------------------
def test_quadratic_recovers_generating_coefficients_within_noise():
    rng = np.random.default_rng(20240501)
    X = _grid3(reps=3)
    y = _quadratic_actual(TRUE, X) + rng.normal(0.0, 0.05, len(X))
    model = ResponseSurface(factor_names=["mu2", "mur2"], factor_ranges=RANGES).fit(X, y)
    est = model.coefficients_actual_
    se = model.results_.std_errors("actual")
    assert list(est.index) == list(TRUE)
    for term, value in TRUE.items():
        # tolerance from the fit itself: within 4 standard errors of the generating value
        assert abs(est[term] - value) < 4 * se[term], (term, est[term], value, se[term])


def test_noise_free_quadratic_is_exact_in_both_units():
    X = _grid3()
    y = _quadratic_actual(TRUE, X)
    model = ResponseSurface(factor_names=["mu2", "mur2"], factor_ranges=RANGES).fit(X, y)
    np.testing.assert_allclose(model.coefficients_actual_[list(TRUE)], list(TRUE.values()), rtol=1e-7)
    # coded coefficients by substituting x = c + h z: b_mu2:mur2 = 200 * h_a * h_b etc.
    coded = model.coefficients_coded_
    assert coded["mu2:mur2"] == pytest.approx(200 * 0.05 * 0.01, rel=1e-8)
    assert coded["mu2^2"] == pytest.approx(-40 * 0.05**2, rel=1e-8)
    assert coded["mu2"] == pytest.approx((30 + 200 * 0.07 - 80 * 0.40) * 0.05, rel=1e-8)


def test_actual_and_coded_coefficients_predict_the_same():
    rng = np.random.default_rng(3)
    X = rng.uniform([0.33, 0.055], [0.47, 0.085], size=(20, 2))
    y = _quadratic_actual(TRUE, X) + rng.normal(0, 0.1, 20)
    model = ResponseSurface(factor_names=["mu2", "mur2"], factor_ranges=RANGES).fit(X, y)
    Xn = rng.uniform([0.30, 0.05], [0.50, 0.09], size=(25, 2))
    from_actual = _quadratic_actual(model.coefficients_actual_, Xn)
    Z = (Xn - np.array([0.40, 0.07])) / np.array([0.05, 0.01])
    from_coded = _quadratic_actual(model.coefficients_coded_, Z)
    np.testing.assert_allclose(from_actual, from_coded, rtol=1e-10)
    np.testing.assert_allclose(model.predict(Xn), from_coded, rtol=1e-12)


def test_coding_from_data_when_no_ranges_given():
    X = _grid3()
    model = ResponseSurface().fit(X, _quadratic_actual(TRUE, X))
    assert model.factor_names_ == ["x1", "x2"]
    assert model.factor_ranges_ == [pytest.approx((0.35, 0.45)), pytest.approx((0.06, 0.08))]
    np.testing.assert_allclose(model.coefficients_actual_.to_numpy(), list(TRUE.values()), rtol=1e-7)


def test_gradient_is_analytic_derivative_in_actual_units():
    X = _grid3()
    model = ResponseSurface(factor_ranges=RANGES).fit(X, _quadratic_actual(TRUE, X))
    P = np.array([[0.38, 0.065], [0.44, 0.079]])
    a, b = P[:, 0], P[:, 1]
    dyda = TRUE["mu2"] + TRUE["mu2:mur2"] * b + 2 * TRUE["mu2^2"] * a
    dydb = TRUE["mur2"] + TRUE["mu2:mur2"] * a + 2 * TRUE["mur2^2"] * b
    np.testing.assert_allclose(model.gradient(P), np.column_stack([dyda, dydb]), rtol=1e-6)
    assert model.gradient(P).shape == (2, 2)


def test_linear_degree_1_fit():
    rng = np.random.default_rng(4)
    X = rng.uniform([0, 10], [1, 20], size=(10, 2))
    y = 2.0 + 3.0 * X[:, 0] - 0.5 * X[:, 1]
    model = PolynomialSurrogate(degree=1, factor_names=["A", "B"]).fit(X, y)
    assert model.terms_ == ["Intercept", "A", "B"]
    np.testing.assert_allclose(model.coefficients_actual_.to_numpy(), [2.0, 3.0, -0.5], atol=1e-9)
    np.testing.assert_allclose(model.gradient(X[:3]), [[3.0, -0.5]] * 3, atol=1e-9)


def test_cubic_one_factor_fit_and_polynomial_1d():
    x = np.linspace(0.18, 1.0, 10)  # e_r sweep of the workflow, 10 levels
    y = 5.0 - 2.0 * x + 4.0 * x**2 - 1.5 * x**3
    model = PolynomialSurrogate(degree=3, factor_names=["e_r"]).fit(x, y)  # 1-D X = one factor
    assert model.terms_ == ["Intercept", "e_r", "e_r^2", "e_r^3"]
    np.testing.assert_allclose(model.coefficients_actual_.to_numpy(), [5.0, -2.0, 4.0, -1.5], rtol=1e-7)
    poly = model.polynomial_1d()
    np.testing.assert_allclose(poly(x), y, rtol=1e-9)
    np.testing.assert_allclose(model.predict(x), y, rtol=1e-9)
    with pytest.raises(straw_errors.SurrogateError, match="one-factor"):
        ResponseSurface().fit(_grid3(), np.arange(9.0)).polynomial_1d()


def test_term_names_and_order():
    names = ["A", "B", "C"]
    assert term_names(polynomial_exponents(2, 3), names[:2]) == [
        "Intercept", "A", "B", "A:B", "A^2", "B^2", "A^2:B", "A:B^2", "A^3", "B^3",
    ]
    cubic3 = term_names(polynomial_exponents(3, 3), names)
    assert cubic3[:10] == ["Intercept", "A", "B", "C", "A:B", "A:C", "B:C", "A^2", "B^2", "C^2"]
    assert cubic3[10] == "A:B:C" and cubic3[11] == "A^2:B" and cubic3[-3:] == ["A^3", "B^3", "C^3"]
    assert len(cubic3) == 20  # C(3 + 3, 3)
    assert term_names(polynomial_exponents(2, 3, interactions=False), names[:2]) == [
        "Intercept", "A", "B", "A^2", "B^2", "A^3", "B^3",
    ]


def test_cubic_two_factor_fit_recovers_terms():
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 2, size=(30, 2))
    a, b = X.T
    y = 1 + a - b + 0.5 * a * b + a**2 - 2 * b**2 + 0.3 * a**2 * b - 0.2 * a * b**2 + 0.1 * a**3 + 0.4 * b**3
    model = PolynomialSurrogate(degree=3, factor_names=["A", "B"]).fit(X, y)
    expected = [1, 1, -1, 0.5, 1, -2, 0.3, -0.2, 0.1, 0.4]
    np.testing.assert_allclose(model.coefficients_actual_.to_numpy(), expected, atol=1e-8)


def test_no_interactions_model():
    X = _grid3()
    y = 1 + X[:, 0] + X[:, 1] ** 2
    model = PolynomialSurrogate(degree=2, interactions=False, factor_names=["A", "B"]).fit(X, y)
    assert model.terms_ == ["Intercept", "A", "B", "A^2", "B^2"]


def test_dataframe_input_names_and_column_order():
    X = _grid3()
    y = _quadratic_actual(TRUE, X)
    df = pd.DataFrame(X, columns=["mu2", "mur2"])
    model = ResponseSurface().fit(df, y)
    assert model.factor_names_ == ["mu2", "mur2"] and "mu2:mur2" in model.terms_
    swapped = df[["mur2", "mu2"]]
    np.testing.assert_allclose(model.predict(swapped), model.predict(X), rtol=1e-12)
    with pytest.raises(straw_errors.SurrogateError, match="mur2"):
        model.predict(df[["mu2"]])


# --- polynomial: errors -----------------------------------------------------------------------
def test_too_few_runs_names_runs_and_terms():
    X = _grid3()[:5]
    with pytest.raises(straw_errors.SurrogateError, match=r"6 terms but only 5 runs"):
        ResponseSurface().fit(X, np.arange(5.0))
    with pytest.raises(straw_errors.SurrogateError, match=r"6 terms but only 6 runs"):
        ResponseSurface().fit(_grid3()[:6], np.arange(6.0))  # saturated: no residual df


def test_rank_deficient_design_is_an_error():
    X = np.array([[0, 0], [1, 0], [0, 1], [1, 1]] * 2, dtype=float)  # two levels only
    with pytest.raises(straw_errors.SurrogateError, match="distinct levels"):
        ResponseSurface().fit(X, np.arange(8.0))


@pytest.mark.parametrize(
    "bad_y",
    [np.array([1, 2, np.nan, 4, 5, 6, 7, 8, 9.0]), np.array([1, 2, 3, np.inf, 5, 6, 7, 8, 9.0])],
)
def test_non_finite_y_is_an_error(bad_y):
    with pytest.raises(straw_errors.SurrogateError, match="non-finite"):
        ResponseSurface().fit(_grid3(), bad_y)


def test_bad_data_shapes():
    with pytest.raises(straw_errors.SurrogateError, match="9 rows but y has 8"):
        ResponseSurface().fit(_grid3(), np.arange(8.0))
    X = _grid3()
    X[2, 1] = np.nan
    with pytest.raises(straw_errors.SurrogateError, match=r"X holds 1 non-finite value\(s\).*row\(s\) 2"):
        ResponseSurface().fit(X, np.arange(9.0))
    with pytest.raises(straw_errors.SurrogateError, match="single value"):
        ResponseSurface().fit(np.column_stack([_grid3()[:, 0], np.ones(9)]), np.arange(9.0))
    model = ResponseSurface().fit(_grid3(), np.arange(9.0) ** 1.5)
    with pytest.raises(straw_errors.SurrogateError, match=r"shape \(n_samples, 2\)"):
        model.predict(np.ones((3, 3)))


@pytest.mark.parametrize(
    ("estimator", "message"),
    [
        (PolynomialSurrogate(degree=5),
         "The 'degree' parameter of PolynomialSurrogate must be an int in [1, 3]. Got 5 instead."),
        (PolynomialSurrogate(degree=2.0),
         "The 'degree' parameter of PolynomialSurrogate must be an int in [1, 3]. Got 2.0 instead."),
        (PolynomialSurrogate(degree=True),
         "The 'degree' parameter of PolynomialSurrogate must be an int in [1, 3]. Got True instead."),
        (PolynomialSurrogate(interactions="yes"),
         "The 'interactions' parameter of PolynomialSurrogate must be an instance of 'bool'. Got 'yes' instead."),
        (ResponseSurface(factor_ranges=[(0.45, 0.35), (0.06, 0.08)]),
         "The 'factor_ranges' parameter of ResponseSurface must be None or a sequence of (low, high) "
         "pairs of finite floats with low < high. Got [(0.45, 0.35), (0.06, 0.08)] instead."),
        (GaussianProcessSurrogate(n_restarts_optimizer=-1),
         "The 'n_restarts_optimizer' parameter of GaussianProcessSurrogate must be an int in [0, inf). "
         "Got -1 instead."),
        (GaussianProcessSurrogate(alpha=-1),
         "The 'alpha' parameter of GaussianProcessSurrogate must be a float in [0, inf). Got -1 instead."),
        (GaussianProcessSurrogate(kernel="rbf"),
         "The 'kernel' parameter of GaussianProcessSurrogate must be None or an instance of "
         "sklearn.gaussian_process.kernels.Kernel. Got 'rbf' instead."),
    ],
)
def test_bad_parameter_messages(estimator, message):
    with pytest.raises(straw_errors.SurrogateError) as info:
        estimator.fit(_grid3(), np.arange(9.0))
    assert str(info.value) == message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "names",
    [["A", "A"], ["A:B", "C"], ["A^2", "C"], ["Intercept", "B"], "AB", ["A", 3]],
)
def test_bad_factor_names(names):
    with pytest.raises(straw_errors.SurrogateError, match="The 'factor_names' parameter of ResponseSurface"):
        ResponseSurface(factor_names=names).fit(_grid3(), np.arange(9.0))


def test_factor_names_length_must_match():
    with pytest.raises(straw_errors.SurrogateError, match="3 name"):
        ResponseSurface(factor_names=["a", "b", "c"]).fit(_grid3(), np.arange(9.0))


# --- make_surrogate ---------------------------------------------------------------------------
def test_make_surrogate_names():
    assert SURROGATE_NAMES == ("linear", "quadratic", "cubic", "gp")
    lin = make_surrogate("linear", factor_names=["a", "b"])
    assert type(lin) is PolynomialSurrogate and lin.degree == 1 and lin.factor_names == ["a", "b"]
    assert type(make_surrogate("quadratic")) is ResponseSurface
    assert make_surrogate("cubic").degree == 3
    assert isinstance(make_surrogate("gp", random_state=0), GaussianProcessSurrogate)


def test_make_surrogate_unknown_name_and_argument():
    with pytest.raises(straw_errors.SurrogateError, match="'linear', 'quadratic', 'cubic', 'gp'"):
        make_surrogate("kriging")
    with pytest.raises(straw_errors.SurrogateError, match="accepted arguments"):
        make_surrogate("quadratic", degree=3)
    with pytest.raises(straw_errors.SurrogateError, match="factor_nmes"):
        make_surrogate("gp", factor_nmes=["a"])


# --- Gaussian process -------------------------------------------------------------------------
def _smooth(x):
    return np.sin(3.0 * x) + 0.5 * x


@pytest.fixture(scope="module")
def gp_1d():
    x = np.linspace(0.0, 2.0, 12)
    with warnings.catch_warnings():
        # noise-free data drive the white-noise level to its lower bound, which sklearn reports
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = GaussianProcessSurrogate(random_state=0, n_restarts_optimizer=2, factor_names=["x"]).fit(x[:, None], _smooth(x))
    return x, model


def test_gp_recovers_smooth_function(gp_1d):
    x, model = gp_1d
    xm = (x[:-1] + x[1:]) / 2  # midpoints, never seen in training
    # tolerance: 1 % of the function's range (about 2.4)
    np.testing.assert_allclose(model.predict(xm[:, None]), _smooth(xm), atol=0.025)
    np.testing.assert_allclose(model.predict(x), _smooth(x), atol=1e-3)  # 1-D X, one factor


def test_gp_std_small_at_data_large_far_away(gp_1d):
    x, model = gp_1d
    mean, std = model.predict(x[:, None], return_std=True)
    assert mean.shape == std.shape == (12,)
    _, std_far = model.predict(np.array([[5.0]]), return_std=True)
    assert np.max(std) < 0.02
    assert std_far[0] > 20 * np.max(std)


def test_gp_to_dict_and_fitted_attributes(gp_1d):
    x, model = gp_1d
    d = model.to_dict()
    assert {"model", "kernel", "cv_rmse", "n_samples", "log_marginal_likelihood"} <= set(d)
    assert d["model"] == "gp" and d["n_samples"] == 12 and isinstance(d["kernel"], str)
    assert d["kernel"] == model.kernel_ and "RBF" in d["kernel"]
    assert 0 < model.cv_rmse_ < 0.2  # 5-fold CV on a well-sampled smooth function
    json.dumps(d, allow_nan=False)


def test_gp_random_state_reproducible_and_generator_accepted():
    rng = np.random.default_rng(11)
    X = rng.uniform(RANGES[0][0], RANGES[0][1], size=(8, 1))
    y = 30 + 50 * X[:, 0] + rng.normal(0, 0.2, 8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        a = GaussianProcessSurrogate(random_state=3, n_restarts_optimizer=1).fit(X, y)
        b = GaussianProcessSurrogate(random_state=3, n_restarts_optimizer=1).fit(X, y)
        c = GaussianProcessSurrogate(random_state=np.random.default_rng(0), n_restarts_optimizer=0).fit(X, y)
    assert a.kernel_ == b.kernel_ and a.cv_rmse_ == b.cv_rmse_
    assert np.isfinite(c.cv_rmse_)


# --- contract: every surrogate ----------------------------------------------------------------
ALL = [
    pytest.param(lambda: make_surrogate("linear"), id="linear"),
    pytest.param(lambda: make_surrogate("quadratic"), id="quadratic"),
    pytest.param(lambda: make_surrogate("cubic"), id="cubic"),
    pytest.param(lambda: make_surrogate("gp", random_state=0, n_restarts_optimizer=1), id="gp"),
]


@pytest.mark.parametrize("factory", ALL)
def test_contract(factory):
    rng = np.random.default_rng(0)
    X = rng.uniform([0.35, 0.06], [0.45, 0.08], size=(24, 2))
    y = 30 + 40 * X[:, 0] + 100 * X[:, 1] + rng.normal(0, 0.05, 24)
    est = factory()
    with pytest.raises(straw_errors.NotFittedError, match="not fitted yet"):
        est.predict(X)
    with pytest.raises(straw_errors.NotFittedError):
        est.to_dict()
    assert isinstance(straw_errors.NotFittedError("x"), straw_errors.SurrogateError)
    twin = clone(est)
    assert twin.get_params() == est.get_params()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        assert est.fit(X, y) is est
    pred = est.predict(X)
    assert pred.shape == (24,) and np.all(np.isfinite(pred))
    assert est.score(X, y) > 0.9
    assert est.factor_names_ == ["x1", "x2"] and est.n_features_in_ == 2
    json.dumps(est.to_dict(), allow_nan=False)
    assert not hasattr(twin, "coding_")  # clone is unfitted


def test_gradient_not_fitted():
    with pytest.raises(straw_errors.NotFittedError):
        PolynomialSurrogate().gradient(np.ones((1, 2)))


def test_package_imports_nothing_from_doe_straw_or_backends():
    # static check of every import statement (a fresh interpreter would cost seconds)
    import ast

    import surrogates

    pkg = Path(surrogates.__file__).resolve().parent
    for path in sorted(pkg.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                roots = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                roots = [(node.module or "").split(".")[0]]
            else:
                continue
            assert not set(roots) & {"doe_straw", "backends"}, f"{path.name}:{node.lineno}"


def test_failed_fit_leaves_estimator_unfitted_or_previous_fit_intact():
    model = ResponseSurface()
    with pytest.raises(straw_errors.SurrogateError):
        model.fit(_grid3()[:5], np.arange(5.0))
    with pytest.raises(straw_errors.NotFittedError):
        model.predict(_grid3())
    y = _quadratic_actual(TRUE, _grid3())
    model.fit(_grid3(), y)
    with pytest.raises(straw_errors.SurrogateError):
        model.fit(_grid3()[:5] * 2, np.arange(5.0))
    np.testing.assert_allclose(model.predict(_grid3()), y, rtol=1e-9)
