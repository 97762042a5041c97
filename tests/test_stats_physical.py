"""Verification statistics against hand computations with scipy and against statsmodels, and
the BRIEF §3 bench-test formulas."""

import math

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.power import TTestPower, ttest_power
from statsmodels.stats.weightstats import CompareMeans, DescrStatsW, ttost_paired

from doe_straw.errors import ConfigError, DataError
from doe_straw.physical import (Estimate, friction_from_angle, load_measurements, pair_restitution,
                                restitution_from_heights, rolling_friction_from_slope)
from doe_straw.stats import (POWER_SEARCH_MAX_N, equivalence_test, one_sample_tost_power, paired_t_test,
                             relative_error_percent, tost_power, verify, welch_df, welch_tost_power)

# simulated vs measured angle of repose, lifting-cylinder verification: three seeded piles and
# the three measured set means of doe_straw/data/rice_straw_measurements.yaml
SIM = [33.76, 34.04, 32.43]
MEAS = [34.17, 33.35, 32.92]


def _welch_by_hand(s, m):
    """Welch (1947): difference of means, its standard error and the Satterthwaite df."""
    s, m = np.asarray(s, float), np.asarray(m, float)
    vs, vm = s.var(ddof=1) / s.size, m.var(ddof=1) / m.size
    se = math.sqrt(vs + vm)
    df = (vs + vm) ** 2 / (vs ** 2 / (s.size - 1) + vm ** 2 / (m.size - 1))
    return s.mean() - m.mean(), se, df


def test_welch_matches_hand_formulas_and_scipy():
    out = verify(SIM, MEAS)
    d, se, df = _welch_by_hand(SIM, MEAS)
    assert out["method"] == "welch-tost" and out["reference"] is None
    assert (out["n_simulated"], out["n_measured"], out["n"]) == (3, 3, 3)
    assert out["mean_difference"] == pytest.approx(-0.07, abs=1e-12)
    assert out["se_difference"] == pytest.approx(se, rel=1e-12)
    assert out["df"] == pytest.approx(df, rel=1e-12)                        # 3.68, not 2 or 4
    t = d / se
    assert out["t"] == pytest.approx(t, rel=1e-12)
    assert out["p"] == pytest.approx(2 * stats.t.sf(abs(t), df), rel=1e-12)
    ref = stats.ttest_ind(SIM, MEAS, equal_var=False)
    assert out["t"] == pytest.approx(ref.statistic, rel=1e-12) and out["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    # intervals: 1 - 2 alpha = 90 % (the TOST's) and 95 %
    assert out["ci_level"] == pytest.approx(0.90)
    assert (out["ci_low"], out["ci_high"]) == pytest.approx((d - stats.t.ppf(0.95, df) * se,
                                                             d + stats.t.ppf(0.95, df) * se), rel=1e-12)
    assert (out["ci95_low"], out["ci95_high"]) == pytest.approx((d - stats.t.ppf(0.975, df) * se,
                                                                 d + stats.t.ppf(0.975, df) * se), rel=1e-12)
    # relative error of the means, not of arbitrary "pairs"
    assert out["relative_error_percent"] == pytest.approx(0.07 / np.mean(MEAS) * 100, rel=1e-9)
    assert out["significant"] is False
    assert "equivalent" not in out and "tost_p" not in out and "power" not in out
    # the paired t-test by position stays as an extra
    pr = out["paired"]
    rel = stats.ttest_rel(SIM, MEAS)
    assert pr["t"] == pytest.approx(rel.statistic, rel=1e-12) and pr["p"] == pytest.approx(rel.pvalue, rel=1e-12)
    assert pr["df"] == 2 and pr["n"] == 3


def test_welch_tost_by_hand():
    tol = 1.0
    out = verify(SIM, MEAS, tolerance=tol)
    d, se, df = _welch_by_hand(SIM, MEAS)
    # Schuirmann (1987): H0 d <= -tol rejected for large (d + tol)/se, H0 d >= tol for small (d - tol)/se
    p_lower = stats.t.sf((d + tol) / se, df)
    p_upper = stats.t.cdf((d - tol) / se, df)
    assert out["tost_p_lower"] == pytest.approx(p_lower, rel=1e-10)
    assert out["tost_p_upper"] == pytest.approx(p_upper, rel=1e-10)
    assert out["tost_p"] == pytest.approx(max(p_lower, p_upper), rel=1e-10)
    # equivalent exactly when the 90 % interval lies inside the margin
    assert out["equivalent"] is bool(out["tost_p"] < 0.05) is (-tol < out["ci_low"] and out["ci_high"] < tol)
    assert out["equivalent"] is False and out["tolerance"] == 1.0
    wide = verify(SIM, MEAS, tolerance=3.0)
    assert wide["equivalent"] is True and -3 < wide["ci_low"] < wide["ci_high"] < 3


def test_one_sample_against_a_deterministic_simulation():
    # a deterministic test: its repeats are one run, compared with the three measured set means
    v, tol = 35.1, 1.0
    out = verify([v], MEAS, tolerance=tol)
    m = np.asarray(MEAS)
    se = m.std(ddof=1) / math.sqrt(3)
    d = v - m.mean()
    assert out["method"] == "one-sample-tost" and out["reference"] == "simulated"
    assert (out["n_simulated"], out["n_measured"], out["n"], out["df"]) == (1, 3, 1, 2)
    assert out["se_difference"] == pytest.approx(se, rel=1e-12) and out["mean_difference"] == pytest.approx(d)
    ref = stats.ttest_1samp(MEAS, v)                                      # t of mean(m) - v
    assert out["t"] == pytest.approx(-ref.statistic, rel=1e-12) and out["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    q = stats.t.ppf(0.95, 2)
    assert (out["ci_low"], out["ci_high"]) == pytest.approx((d - q * se, d + q * se), rel=1e-12)
    assert out["tost_p_lower"] == pytest.approx(stats.t.sf((d + tol) / se, 2), rel=1e-10)
    assert out["tost_p_upper"] == pytest.approx(stats.t.cdf((d - tol) / se, 2), rel=1e-10)
    # the same numbers as statsmodels' one-sample TOST of the measured values in (v - tol, v + tol)
    p_sm, _, _ = DescrStatsW(m).ttost_mean(v - tol, v + tol)
    assert out["tost_p"] == pytest.approx(p_sm, rel=1e-12)
    assert out["equivalent"] is False and out["paired"] is None
    # 35.1 is 1.62 above the measured mean; 33.6 is within 1 of it and shown equivalent within 1.5
    assert verify([33.6], MEAS, tolerance=1.5)["equivalent"] is True


def test_one_sample_against_a_single_measured_value():
    sims, mval, tol = [33.2, 33.5, 33.9], 33.48, 1.0
    out = verify(sims, [mval], tolerance=tol)
    assert out["method"] == "one-sample-tost" and out["reference"] == "measured" and out["df"] == 2
    ref = stats.ttest_1samp(sims, mval)
    assert out["t"] == pytest.approx(ref.statistic, rel=1e-12) and out["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    p_sm, _, _ = DescrStatsW(np.asarray(sims)).ttost_mean(mval - tol, mval + tol)
    assert out["tost_p"] == pytest.approx(p_sm, rel=1e-12) and out["equivalent"] is True
    se = np.std(sims, ddof=1) / math.sqrt(3)
    q = stats.t.ppf(0.975, 2)
    d = np.mean(sims) - mval
    assert (out["ci95_low"], out["ci95_high"]) == pytest.approx((d - q * se, d + q * se), rel=1e-12)


def test_paired_mode_is_the_old_paired_test():
    out = verify(SIM, MEAS, tolerance=1.0, paired=True)
    ref = stats.ttest_rel(SIM, MEAS)
    assert out["method"] == "paired-tost" and out["df"] == 2 and out["n"] == 3
    assert out["t"] == pytest.approx(ref.statistic, rel=1e-12) and out["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    d = np.subtract(SIM, MEAS)
    assert out["sd_difference"] == pytest.approx(d.std(ddof=1), rel=1e-12)
    assert out["relative_error_percent"] == pytest.approx(np.mean(np.abs(d) / np.abs(MEAS)) * 100, rel=1e-12)
    p, _, _ = ttost_paired(np.array(SIM), np.array(MEAS), -1.0, 1.0)
    assert out["tost_p"] == pytest.approx(p, rel=1e-12) and out["equivalent"] is bool(p < 0.05)
    assert out["repeats_for_80_power"] is None and out["pairs_for_80_power"] is not None


def test_paired_equivalence_matches_statsmodels():
    p, _, _ = ttost_paired(np.array(SIM), np.array(MEAS), -1.0, 1.0)
    eq = equivalence_test(SIM, MEAS, tolerance=1.0)
    assert eq.p == pytest.approx(p, rel=1e-12) and eq.equivalent is bool(p < 0.05)
    wide = equivalence_test(SIM, MEAS, tolerance=3.0)
    assert wide.equivalent and wide.p < 0.05 and wide.p == max(wide.p_lower, wide.p_upper)
    assert not equivalence_test(SIM, MEAS, tolerance=0.1).equivalent
    assert verify(SIM, MEAS, tolerance=1.0)["paired"]["tost_p"] == pytest.approx(p, rel=1e-12)


def test_zero_variance_is_nan_not_error():
    r = paired_t_test([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert math.isnan(r.t) and math.isnan(r.p)
    assert verify([1.0, 2.0], [1.0, 2.0])["significant"] is False
    # identical simulated repeats against one measured value: no scatter, no test
    out = verify([2.0, 2.0, 2.0], [2.5], tolerance=1.0)
    assert math.isnan(out["t"]) and math.isnan(out["p"]) and math.isnan(out["tost_p"])
    assert out["equivalent"] is False and out["significant"] is False and out["power"] is None
    # identical simulated repeats against a measured sample: Welch reduces to the measured scatter
    out = verify([2.0, 2.0, 2.0], MEAS, tolerance=1.0)
    assert out["df"] == pytest.approx(2.0) and out["se_difference"] == pytest.approx(np.std(MEAS, ddof=1) / math.sqrt(3))


@pytest.mark.parametrize("sim, meas, kw, match", [
    ([1.0], [1.0], {}, "at least 2 values on one side"),
    ([], [1.0, 2.0], {}, "'simulated' values must hold at least 1"),
    ([1.0, float("nan")], [1.0, 2.0], {}, "'simulated' values must be finite"),
    (["a", "b"], [1.0, 2.0], {}, "'simulated' values must be numbers"),
    ([1.0, 2.0], [[1.0, 2.0]], {}, "'measured' values must be a 1-D sequence"),
    ([1.0, 2.0], [1.0, 2.0, 3.0], {"paired": True}, "2 simulated and 3 measured"),
    ([1.0], [1.0], {"paired": True}, "at least 2 pairs"),
])
def test_verify_bad_data(sim, meas, kw, match):
    with pytest.raises(DataError, match=match):
        verify(sim, meas, **kw)


def test_bad_tolerance_alpha_and_zero_measured():
    with pytest.raises(ConfigError, match=r"'tolerance' argument must be a positive number.*Got 0.0"):
        verify(SIM, MEAS, tolerance=0.0)
    with pytest.raises(ConfigError, match=r"'alpha' argument must be a float in \(0, 0.5\).*Got 1.5"):
        verify(SIM, MEAS, alpha=1.5)
    with pytest.raises(ConfigError, match="alpha"):
        verify(SIM, MEAS, alpha=0.5)          # the 1 - 2 alpha interval would be empty
    with pytest.raises(DataError, match="measured value is 0"):
        relative_error_percent([1.0, 2.0], [0.0, 2.0])
    assert verify([1.0, 2.0], [0.0, 0.0])["relative_error_percent"] is None


# --- power of the equivalence test ------------------------------------------------------------
def test_welch_df_matches_statsmodels():
    s, m = np.array(SIM), np.array(MEAS)
    cm = CompareMeans(DescrStatsW(s), DescrStatsW(m))
    assert welch_df(s.std(ddof=1), 3, m.std(ddof=1), 3) == pytest.approx(cm.dof_satt(), rel=1e-12)
    assert welch_df(0.0, 5, 2.0, 3) == pytest.approx(2.0)          # no simulated scatter: the measured df


def test_one_sample_power_matches_statsmodels_and_grows_with_n():
    tol, sd, alpha = 1.0, 0.635, 0.05
    for n in (2, 3, 5, 10, 40):
        one = TTestPower().power(effect_size=tol / sd, nobs=n, alpha=alpha, alternative="larger")
        assert one_sample_tost_power(tol, sd, n, alpha) == pytest.approx(max(0.0, 2 * one - 1), rel=1e-12)
    pw = one_sample_tost_power(tol, sd, np.arange(2, 200), alpha)
    assert np.all(np.diff(pw) >= 0) and pw[-1] > 0.999


def test_welch_power_matches_statsmodels_and_grows_with_n():
    tol, sd_s, sd_m, alpha = 1.5, 0.9, 0.635, 0.05
    for n_s, n_m in ((3, 3), (5, 3), (10, 10)):
        se = math.sqrt(sd_s ** 2 / n_s + sd_m ** 2 / n_m)
        df = (sd_s ** 2 / n_s + sd_m ** 2 / n_m) ** 2 / ((sd_s ** 2 / n_s) ** 2 / (n_s - 1)
                                                         + (sd_m ** 2 / n_m) ** 2 / (n_m - 1))
        one = ttest_power(tol / se, nobs=1, alpha=alpha, df=df, alternative="larger")
        assert welch_tost_power(tol, sd_s, n_s, sd_m, n_m, alpha) == pytest.approx(max(0.0, 2 * one - 1), rel=1e-12)
        assert tost_power(tol, se, df, alpha) == pytest.approx(max(0.0, 2 * one - 1), rel=1e-12)
    n = np.arange(2, 300)
    pw = welch_tost_power(tol, sd_s, n, sd_m, n, alpha)                  # both sides growing
    assert np.all(np.diff(pw) >= 0) and pw[-1] > 0.999
    # more simulated repeats against 10 measured values: the power rises to its limit
    pw = welch_tost_power(tol, sd_s, n, sd_m, 10, alpha)
    assert np.all(np.diff(pw) >= -1e-12) and pw[-1] == pytest.approx(one_sample_tost_power(tol, sd_m, 10), abs=0.01)


def _monte_carlo_welch_tost_power(tol, sd_s, sd_m, n_s, n_m, reps=40000, seed=1):
    """The Welch TOST decision simulated at a true difference of 0: reject non-equivalence iff
    the 90 % Welch interval (estimated SE and df) lies inside (-tol, tol) (Schuirmann 1987)."""
    rng = np.random.default_rng(seed)
    s = rng.normal(0.0, sd_s, (reps, n_s))
    m = rng.normal(0.0, sd_m, (reps, n_m))
    vs, vm = s.var(axis=1, ddof=1) / n_s, m.var(axis=1, ddof=1) / n_m
    se = np.sqrt(vs + vm)
    df = (vs + vm) ** 2 / (vs ** 2 / (n_s - 1) + vm ** 2 / (n_m - 1))
    d = s.mean(axis=1) - m.mean(axis=1)
    return float(np.mean(np.abs(d) + stats.t.ppf(0.95, df) * se < tol))


@pytest.mark.parametrize("tol, sd_s, sd_m, n_s, n_m, useful", [
    (2.0, 1.0, 1.0, 5, 5, True),       # simulated about 0.77
    (1.0, 0.5, 0.5, 10, 10, True),     # about 0.99
    (1.0, 0.8, 0.6, 6, 5, False),      # about 0.41
    (1.0, 0.3, 0.6, 10, 3, False),     # about 0.44: three measured values, df near 2
])
def test_power_is_close_to_the_monte_carlo_power_when_useful_and_conservative_below(tol, sd_s, sd_m, n_s, n_m,
                                                                                      useful):
    mc = _monte_carlo_welch_tost_power(tol, sd_s, sd_m, n_s, n_m)
    approx = welch_tost_power(tol, sd_s, n_s, sd_m, n_m)
    if useful:
        assert approx == pytest.approx(mc, abs=0.03)
    else:
        assert approx <= mc + 3 * math.sqrt(mc * (1 - mc) / 40000)


def test_verify_power_keys():
    # Welch with three measured set means: 80 % needs more than simulated repeats can give
    out = verify(SIM, MEAS, tolerance=1.0)
    sd_s, sd_m = np.std(SIM, ddof=1), np.std(MEAS, ddof=1)
    assert out["power"] == pytest.approx(welch_tost_power(1.0, sd_s, 3, sd_m, 3), rel=1e-12)
    assert out["power_limit"] == pytest.approx(one_sample_tost_power(1.0, sd_m, 3), rel=1e-12)
    assert out["power_limit"] < 0.8
    assert out["repeats_for_80_power"] is None and "not reachable" in out["power_note"]
    # a wider margin: reachable, and the reported number is the first n that reaches 80 %
    out = verify(SIM, MEAS, tolerance=2.5)
    n = out["repeats_for_80_power"]
    assert n is not None and 2 <= n <= POWER_SEARCH_MAX_N
    assert welch_tost_power(2.5, sd_s, n, sd_m, 3) >= 0.8
    assert n == 2 or welch_tost_power(2.5, sd_s, n - 1, sd_m, 3) < 0.8
    # a deterministic simulation: repeats cannot help; the bench would need more sets
    out = verify([35.1], MEAS, tolerance=1.0)
    assert out["power"] == pytest.approx(one_sample_tost_power(1.0, sd_m, 3), rel=1e-12)
    assert out["repeats_for_80_power"] is None and out["power_limit"] == out["power"]
    k = out["measured_for_80_power"]
    assert one_sample_tost_power(1.0, sd_m, k) >= 0.8 > one_sample_tost_power(1.0, sd_m, k - 1)
    assert verify([35.1], MEAS, tolerance=10.0)["repeats_for_80_power"] == 1   # already powerful with one run


@pytest.mark.parametrize("call, match", [
    (lambda: one_sample_tost_power(1.0, 0.5, 1), "'n' argument must be an integer >= 2"),
    (lambda: one_sample_tost_power(1.0, -0.5, 3), "'sd' argument must be a finite number >= 0"),
    (lambda: welch_tost_power(1.0, 0.5, 3, 0.5, 1), "'n_measured' argument must be an integer >= 2"),
    (lambda: welch_tost_power(1.0, 0.5, 2.5, 0.5, 3), "'n_simulated' argument must be an integer >= 2"),
    (lambda: tost_power(0.0, 0.5, 3), "'tolerance' argument must be a positive number"),
    (lambda: tost_power(1.0, 0.5, 3, alpha=0.7), "'alpha' argument"),
])
def test_power_bad_input(call, match):
    with pytest.raises(ConfigError, match=match):
        call()


# --- physical formulas (BRIEF §3) on the packaged rice-straw measurements -----------------------
@pytest.fixture(scope="module")
def meas():
    return load_measurements()


def test_straw_steel_restitution(meas):
    # BRIEF §4 step 1: h_a = 9.17 mm from H_a = 70 mm -> e_s = sqrt(9.17/70) = 0.362
    assert restitution_from_heights(70, 9.17).mean == pytest.approx(0.362, abs=5e-4)
    c = meas["straw_steel_collision"]
    est = restitution_from_heights(c["release_height_mm"], c["rebound_height_mm"])
    np.testing.assert_allclose(est.values, np.sqrt(np.divide(c["rebound_height_mm"], c["release_height_mm"])))
    assert est.n == 3 and est.sd == pytest.approx(np.std(est.values, ddof=1))
    lo, hi = c["restitution_range_seen"]
    assert lo <= est.mean <= hi


def test_straw_straw_restitution(meas):
    c = meas["straw_straw_collision"]
    est = pair_restitution(c["release_height_mm"], c["striker_height_mm"], c["struck_height_mm"])
    # at H0 = 70 mm: (sqrt(27.14) - sqrt(10.36)) / sqrt(70) = 0.238
    assert est.values[1] == pytest.approx((math.sqrt(27.14) - math.sqrt(10.36)) / math.sqrt(70), rel=1e-12)
    assert est.values[1] == pytest.approx(0.238, abs=5e-4)
    lo, hi = c["restitution_range_seen"]
    assert lo <= est.mean <= hi


def test_static_and_rolling_friction(meas):
    mu = friction_from_angle(meas["inclined_plate"]["sliding_angle_deg"])
    assert mu.values[0] == pytest.approx(math.tan(math.radians(20.03)), rel=1e-12)   # 0.3646
    assert mu.mean == pytest.approx(0.3666, abs=1e-4)
    s = meas["slope"]
    mur = rolling_friction_from_slope(s["start_distance_mm"], s["incline_deg"], s["rolling_distance_mm"])
    b = math.radians(30)
    assert mur.values[0] == pytest.approx(100 * math.sin(b) / (100 * math.cos(b) + 149.21), rel=1e-12)
    assert mur.mean == pytest.approx(0.211, abs=5e-4)
    lo, hi = s["rolling_friction_range_seen"]
    assert lo <= mur.mean <= hi
    # inverse of BRIEF's energy balance s = s0 (sin b - mu_r cos b) / mu_r
    m = 0.25
    s_stop = 100 * (math.sin(b) - m * math.cos(b)) / m
    assert rolling_friction_from_slope(100, 30, s_stop).mean == pytest.approx(m, rel=1e-12)


def test_estimate_single_value_and_broadcast():
    e = friction_from_angle(45.0)
    assert e.n == 1 and math.isnan(e.sd) and e.mean == pytest.approx(1.0)
    assert e.to_dict()["sd"] is None
    e = restitution_from_heights(100.0, [12.0, 13.0, 14.0])
    assert e.n == 3 and isinstance(e, Estimate)


@pytest.mark.parametrize("call, match", [
    (lambda: restitution_from_heights(70, 80), "release height"),
    (lambda: restitution_from_heights(0, 1), "> 0"),
    (lambda: restitution_from_heights([70, 40], [9, 5, 3]), "pair up"),
    (lambda: restitution_from_heights("x", 1), "numbers"),
    (lambda: pair_restitution(70, 27.14, 10.36), r"outside \[0, 1\]"),
    (lambda: friction_from_angle(95), r"\[0, 90\)"),
    (lambda: rolling_friction_from_slope(100, 30, -1), ">= 0"),
    (lambda: rolling_friction_from_slope(100, 0, 10), r"\(0, 90\)"),
])
def test_physical_bad_input(call, match):
    with pytest.raises(DataError, match=match):
        call()


def test_load_measurements_paths(tmp_path):
    m = load_measurements()
    assert m["straw_steel_collision"]["rebound_height_mm"] == [5.33, 9.17, 12.96]
    p = tmp_path / "m.yaml"
    p.write_text("slope: {start_distance_mm: 100}\n")
    assert load_measurements(p) == {"slope": {"start_distance_mm": 100}}
    with pytest.raises(DataError, match="Cannot read"):
        load_measurements(tmp_path / "missing.yaml")
    p.write_text("a: [1, 2\n")
    with pytest.raises(DataError, match="not valid YAML"):
        load_measurements(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(DataError, match="mapping"):
        load_measurements(p)
