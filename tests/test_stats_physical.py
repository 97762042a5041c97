"""Verification statistics against scipy/statsmodels, and the BRIEF §3 bench-test formulas."""

import math

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.weightstats import ttost_paired

from doe_straw.errors import ConfigError, DataError
from doe_straw.physical import (Estimate, friction_from_angle, load_measurements, pair_restitution,
                                restitution_from_heights, rolling_friction_from_slope)
from doe_straw.stats import equivalence_test, paired_t_test, relative_error_percent, verify

# simulated vs measured angle of repose, lifting-cylinder verification (the example)
SIM = [33.76, 34.04, 32.43]
MEAS = [34.17, 33.35, 32.92]


def test_verify_matches_scipy_and_hand_values():
    out = verify(SIM, MEAS)
    ref = stats.ttest_rel(SIM, MEAS)
    assert out["t"] == pytest.approx(ref.statistic, rel=1e-12)
    assert out["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert out["df"] == 2 and out["n"] == 3
    d = np.subtract(SIM, MEAS)
    assert out["mean_difference"] == pytest.approx(d.mean(), abs=1e-12)       # -0.07
    rel = np.mean(np.abs(d) / np.abs(MEAS)) * 100
    assert out["relative_error_percent"] == pytest.approx(rel, rel=1e-12)    # about 1.59 %
    assert out["significant"] is False
    assert "equivalent" not in out and "tost_p" not in out


def test_equivalence_matches_statsmodels():
    out = verify(SIM, MEAS, tolerance=1.0)
    p, _, _ = ttost_paired(np.array(SIM), np.array(MEAS), -1.0, 1.0)
    assert out["tost_p"] == pytest.approx(p, rel=1e-12)
    assert out["equivalent"] is bool(p < 0.05) and out["tolerance"] == 1.0
    wide = equivalence_test(SIM, MEAS, tolerance=3.0)
    assert wide.equivalent and wide.p < 0.05 and wide.p == max(wide.p_lower, wide.p_upper)
    assert not equivalence_test(SIM, MEAS, tolerance=0.1).equivalent


def test_paired_t_zero_variance_is_nan_not_error():
    r = paired_t_test([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert math.isnan(r.t) and math.isnan(r.p)
    assert verify([1.0, 2.0], [1.0, 2.0])["significant"] is False


@pytest.mark.parametrize("sim, meas, match", [
    ([1.0, 2.0], [1.0, 2.0, 3.0], "paired"), ([1.0], [1.0], "at least 2"),
    ([1.0, float("nan")], [1.0, 2.0], "finite"), (["a", "b"], [1.0, 2.0], "numbers"),
])
def test_verify_bad_data(sim, meas, match):
    with pytest.raises(DataError, match=match):
        verify(sim, meas)


def test_bad_tolerance_alpha_and_zero_measured():
    with pytest.raises(ConfigError, match="tolerance"):
        verify(SIM, MEAS, tolerance=0.0)
    with pytest.raises(ConfigError, match="alpha"):
        verify(SIM, MEAS, alpha=1.5)
    with pytest.raises(DataError, match="measured value is 0"):
        relative_error_percent([1.0, 2.0], [0.0, 2.0])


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
