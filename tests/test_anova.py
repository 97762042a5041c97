"""ANOVA and fit statistics of the polynomial surrogates against hand computations.

Reference values come from the textbook formulas (Montgomery, *Design and Analysis of
Experiments*, ch. 11; Myers & Montgomery, *Response Surface Methodology*), recomputed here
independently of the code under test with numpy least squares or by hand.
"""

from __future__ import annotations

import io
import json
import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from surrogates import PolynomialSurrogate, ResponseSurface

# --- a rotatable two-factor central composite design, built by hand ----------------------
ALPHA = 2.0**0.5  # 1.414: rotatable for 2 factors, alpha = (2^2)^(1/4)
CCD_CODED = np.array(
    [
        [-1, -1], [1, -1], [-1, 1], [1, 1],                      # 2^2 factorial
        [-ALPHA, 0], [ALPHA, 0], [0, -ALPHA], [0, ALPHA],        # axial
        [0, 0], [0, 0], [0, 0], [0, 0], [0, 0],                  # 5 centre points
    ],
    dtype=float,
)
# Factorial levels (coded -1/+1) of the straw-straw friction mu_2 and rolling friction mu'_2.
CCD_RANGES = [(0.35, 0.45), (0.06, 0.08)]
CCD_CENTRE = np.array([0.40, 0.07])
CCD_HALF = np.array([0.05, 0.01])
CCD_X = CCD_CENTRE + CCD_CODED * CCD_HALF
# Angle of repose, degrees (made-up but plausible values)
CCD_Y = np.array([33.1, 36.9, 35.2, 39.8, 33.6, 38.9, 34.0, 37.7, 36.2, 36.8, 35.9, 36.5, 36.4])
CENTRE_Y = CCD_Y[8:]


def _quadratic_columns(Z: np.ndarray) -> dict[str, np.ndarray]:
    """Full quadratic model matrix in coded units, built independently of the package."""
    a, b = Z[:, 0], Z[:, 1]
    return {
        "Intercept": np.ones_like(a),
        "mu2": a,
        "mur2": b,
        "mu2:mur2": a * b,
        "mu2^2": a**2,
        "mur2^2": b**2,
    }


def _sse(M: np.ndarray, y: np.ndarray) -> float:
    beta, *_ = np.linalg.lstsq(M, y, rcond=None)
    return float(np.sum((y - M @ beta) ** 2))


@pytest.fixture(scope="module")
def ccd_fit():
    return ResponseSurface(factor_names=["mu2", "mur2"], factor_ranges=CCD_RANGES).fit(CCD_X, CCD_Y)


def test_ccd_anova_layout(ccd_fit):
    table = ccd_fit.results_.anova()
    assert list(table.columns) == ["term", "sum_sq", "df", "mean_sq", "f", "p"]
    assert list(table["term"]) == [
        "Model", "mu2", "mur2", "mu2:mur2", "mu2^2", "mur2^2",
        "Residual", "Lack of fit", "Pure error", "Cor Total",
    ]
    df = table.set_index("term")["df"]
    assert df.to_dict() == {
        "Model": 5, "mu2": 1, "mur2": 1, "mu2:mur2": 1, "mu2^2": 1, "mur2^2": 1,
        "Residual": 7, "Lack of fit": 3, "Pure error": 4, "Cor Total": 12,
    }


def test_ccd_pure_error_and_lack_of_fit_by_hand(ccd_fit):
    # Checked by hand: the centre replicates 36.2, 36.8, 35.9, 36.5, 36.4 have mean 36.36;
    # deviations -0.16, 0.44, -0.46, 0.14, 0.04; squares 0.0256 + 0.1936 + 0.2116 + 0.0196
    # + 0.0016 = 0.452 on 5 - 1 = 4 df. Lack of fit = residual - pure error on 7 - 4 = 3 df.
    ss_pe_hand = 0.452
    assert np.sum((CENTRE_Y - CENTRE_Y.mean()) ** 2) == pytest.approx(ss_pe_hand, rel=1e-12)

    table = ccd_fit.results_.anova().set_index("term")
    ss_res = _sse(np.column_stack(list(_quadratic_columns(CCD_CODED).values())), CCD_Y)
    assert table.loc["Residual", "sum_sq"] == pytest.approx(ss_res, rel=1e-10)
    assert table.loc["Pure error", "sum_sq"] == pytest.approx(ss_pe_hand, rel=1e-10)
    assert table.loc["Pure error", "mean_sq"] == pytest.approx(ss_pe_hand / 4, rel=1e-10)
    ss_lof = ss_res - ss_pe_hand
    assert table.loc["Lack of fit", "sum_sq"] == pytest.approx(ss_lof, rel=1e-9)
    f_lof = (ss_lof / 3) / (ss_pe_hand / 4)
    assert table.loc["Lack of fit", "f"] == pytest.approx(f_lof, rel=1e-9)
    assert table.loc["Lack of fit", "p"] == pytest.approx(stats.f.sf(f_lof, 3, 4), rel=1e-9)
    assert ccd_fit.results_.lack_of_fit_p == pytest.approx(stats.f.sf(f_lof, 3, 4), rel=1e-9)
    # pure-error and residual rows carry no F test
    assert np.isnan(table.loc["Pure error", "f"]) and np.isnan(table.loc["Residual", "p"])


def test_ccd_type3_sums_of_squares_match_reduced_refits(ccd_fit):
    cols = _quadratic_columns(CCD_CODED)
    full = np.column_stack(list(cols.values()))
    sse_full = _sse(full, CCD_Y)
    mse = sse_full / (13 - 6)
    table = ccd_fit.results_.anova().set_index("term")
    for term in ["mu2", "mur2", "mu2:mur2", "mu2^2", "mur2^2"]:
        reduced = np.column_stack([v for k, v in cols.items() if k != term])
        ss = _sse(reduced, CCD_Y) - sse_full
        assert table.loc[term, "sum_sq"] == pytest.approx(ss, rel=1e-9, abs=1e-12), term
        assert table.loc[term, "f"] == pytest.approx(ss / mse, rel=1e-9, abs=1e-12), term
        assert table.loc[term, "p"] == pytest.approx(stats.f.sf(ss / mse, 1, 7), rel=1e-8), term
    sst = np.sum((CCD_Y - CCD_Y.mean()) ** 2)
    assert table.loc["Cor Total", "sum_sq"] == pytest.approx(sst, rel=1e-12)
    assert table.loc["Model", "sum_sq"] == pytest.approx(sst - sse_full, rel=1e-10)
    f_model = ((sst - sse_full) / 5) / mse
    assert table.loc["Model", "f"] == pytest.approx(f_model, rel=1e-10)
    assert ccd_fit.results_.model_p == pytest.approx(stats.f.sf(f_model, 5, 7), rel=1e-8)


def test_ccd_coded_coefficients_match_lstsq(ccd_fit):
    full = np.column_stack(list(_quadratic_columns(CCD_CODED).values()))
    beta, *_ = np.linalg.lstsq(full, CCD_Y, rcond=None)
    coded = ccd_fit.results_.coefficients("coded")
    np.testing.assert_allclose(coded.to_numpy(), beta, rtol=1e-10, atol=1e-12)
    # Rotatable CCD: the linear terms are orthogonal to everything, b_A = sum(a*y)/sum(a^2)
    a = CCD_CODED[:, 0]
    assert coded["mu2"] == pytest.approx(np.sum(a * CCD_Y) / np.sum(a**2), rel=1e-10)


def test_ccd_fit_statistics_by_formula(ccd_fit):
    res = ccd_fit.results_
    full = np.column_stack(list(_quadratic_columns(CCD_CODED).values()))
    sse = _sse(full, CCD_Y)
    sst = np.sum((CCD_Y - CCD_Y.mean()) ** 2)
    mse = sse / 7
    assert res.r2 == pytest.approx(1 - sse / sst, rel=1e-12)
    assert res.r2_adj == pytest.approx(1 - mse / (sst / 12), rel=1e-12)
    assert res.std_dev == pytest.approx(np.sqrt(mse), rel=1e-12)
    assert res.cv_percent == pytest.approx(100 * np.sqrt(mse) / CCD_Y.mean(), rel=1e-12)


def test_r2_and_r2_adj_by_hand_on_orthogonal_design():
    # Replicated 2^2 factorial (8 runs) with a first-order model. Coded columns are
    # orthogonal with sum(x^2) = 8, so b_j = sum(x_j y) / 8 and SS_model = 8 (b_A^2 + b_B^2).
    coded = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]] * 2, dtype=float)
    y = np.array([10.0, 14.0, 11.0, 16.0, 10.5, 13.0, 12.0, 15.5])
    X = np.array([0.40, 0.07]) + coded * np.array([0.05, 0.01])
    model = PolynomialSurrogate(degree=1, factor_ranges=CCD_RANGES).fit(X, y)
    res = model.results_
    # By hand: sum(a*y) = -10+14-11+16-10.5+13-12+15.5 = 15  -> b_A = 1.875
    #          sum(b*y) = -10-14+11+16-10.5-13+12+15.5 = 7   -> b_B = 0.875
    b_a, b_b = 15 / 8, 7 / 8
    assert res.coefficients("coded")["x1"] == pytest.approx(b_a, rel=1e-12)
    assert res.coefficients("coded")["x2"] == pytest.approx(b_b, rel=1e-12)
    ss_model = 8 * (b_a**2 + b_b**2)  # = 34.25
    sst = np.sum((y - y.mean()) ** 2)  # mean 12.75 -> SST = 36.0
    assert ss_model == pytest.approx(34.25) and sst == pytest.approx(36.0)
    sse = sst - ss_model  # = 1.75 on 8 - 3 = 5 df
    assert res.r2 == pytest.approx(ss_model / sst, rel=1e-12)  # 34.25 / 36 = 0.951389
    assert res.r2_adj == pytest.approx(1 - (sse / 5) / (sst / 7), rel=1e-12)  # 1 - 0.35 / (36 / 7) = 0.931944
    # Orthogonal design: the partial SS of each term is its sequential SS, 8 b_j^2.
    table = res.anova().set_index("term")
    assert table.loc["x1", "sum_sq"] == pytest.approx(8 * b_a**2, rel=1e-10)
    assert table.loc["x2", "sum_sq"] == pytest.approx(8 * b_b**2, rel=1e-10)
    # 4 distinct points each run twice: pure error df 4, lack of fit df 5 - 4 = 1
    assert table.loc["Pure error", "df"] == 4 and table.loc["Lack of fit", "df"] == 1
    pairs = y.reshape(2, 4)
    assert table.loc["Pure error", "sum_sq"] == pytest.approx(np.sum((pairs - pairs.mean(0)) ** 2), rel=1e-12)


def test_r2_pred_matches_explicit_leave_one_out_refits():
    rng = np.random.default_rng(7)
    X = rng.uniform([0.35, 0.06], [0.45, 0.08], size=(15, 2))
    y = 30 + 40 * X[:, 0] - 300 * X[:, 1] + 2000 * X[:, 1] ** 2 + rng.normal(0, 0.3, 15)
    res = ResponseSurface().fit(X, y).results_
    press = 0.0
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        # ranges fixed so each refit uses the same coding (predictions do not depend on it)
        refit = ResponseSurface(factor_ranges=[(0.35, 0.45), (0.06, 0.08)]).fit(X[keep], y[keep])
        press += (y[i] - refit.predict(X[i : i + 1])[0]) ** 2
    assert res.press == pytest.approx(press, rel=1e-8)
    assert res.r2_pred == pytest.approx(1 - press / np.sum((y - y.mean()) ** 2), rel=1e-8)


def test_no_replicates_no_lack_of_fit_rows():
    rng = np.random.default_rng(1)
    X = rng.uniform(size=(12, 2))
    table = ResponseSurface().fit(X, rng.normal(size=12)).results_.anova()
    assert "Lack of fit" not in set(table["term"]) and "Pure error" not in set(table["term"])
    assert list(table["term"])[-2:] == ["Residual", "Cor Total"]


def test_identical_replicates_give_infinite_lof_f_and_json_none():
    # Deterministic simulations repeat the same value at the centre: pure error is exactly 0.
    y = CCD_Y.copy()
    y[8:] = 36.36
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division warnings
        model = ResponseSurface(factor_ranges=CCD_RANGES).fit(CCD_X, y)
        table = model.results_.anova().set_index("term")
        d = model.to_dict()
    assert table.loc["Pure error", "sum_sq"] == pytest.approx(0.0, abs=1e-20)
    assert np.isinf(table.loc["Lack of fit", "f"]) and table.loc["Lack of fit", "p"] == 0.0
    lof = next(r for r in d["anova"] if r["term"] == "Lack of fit")
    assert lof["f"] is None and lof["p"] == 0.0
    json.dumps(d, allow_nan=False)


def test_to_dict_is_json_ready(ccd_fit):
    d = ccd_fit.to_dict()
    for key in ["coefficients", "coefficients_coded", "r2", "r2_adj", "r2_pred", "cv_percent",
                "model_f", "model_p", "anova"]:
        assert key in d
    text = json.dumps(d, allow_nan=False)  # NaN -> None, so strict JSON works
    assert json.loads(text)["anova"][-1] == {
        "term": "Cor Total", "sum_sq": pytest.approx(np.sum((CCD_Y - CCD_Y.mean()) ** 2)),
        "df": 12, "mean_sq": None, "f": None, "p": None,
    }
    assert list(d["coefficients"]) == ccd_fit.terms_
    assert d["coefficients"]["mu2"] == pytest.approx(ccd_fit.coefficients_actual_["mu2"])
    assert d["coefficients_coded"]["mu2"] == pytest.approx(ccd_fit.coefficients_coded_["mu2"])


def test_summary_renders_text_csv_html(ccd_fit):
    summary = ccd_fit.results_.summary()
    text, csv, page = summary.as_text(), summary.as_csv(), summary.as_html()
    for out in (text, csv, page):
        for word in ["Lack of fit", "Pure error", "Cor Total", "mu2:mur2", "mur2^2", "r2_adj"]:
            assert word in out
    assert "Coefficients in actual factors" in text and "<table" in page
    # the ANOVA block of the CSV reads back as a table
    block = csv.split("ANOVA (partial sums of squares, Type III)\n", 1)[1].split("\n\n", 1)[0]
    anova_back = pd.read_csv(io.StringIO(block))
    assert list(anova_back.columns) == ["term", "sum_sq", "df", "mean_sq", "f", "p"]
    assert len(anova_back) == 10


def test_std_error_coded_and_actual_consistent(ccd_fit):
    res = ccd_fit.results_
    se_coded = res.std_error
    # a linear term's actual coefficient in a pure-linear model is b_coded / half_range;
    # for the quadratic the intercept/linear mix, but the highest-order terms scale exactly:
    se_actual = res.std_errors("actual")
    assert se_actual["mu2:mur2"] == pytest.approx(se_coded["mu2:mur2"] / (0.05 * 0.01), rel=1e-10)
    assert se_actual["mu2^2"] == pytest.approx(se_coded["mu2^2"] / 0.05**2, rel=1e-10)
    np.testing.assert_allclose(se_coded.to_numpy(), np.asarray(res.ols.bse), rtol=1e-12)
