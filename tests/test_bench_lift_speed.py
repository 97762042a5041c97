"""The decision rule of bench/lift_speed.py: a faster lift speed may become the default only if
|d| + t SE_d < 1.0 deg (Welch's two one-sided tests at alpha 0.05)."""

import math

import pytest
from scipy import stats

from tests.scripts import load_script


def _bench():
    return load_script("bench/lift_speed.py")


def test_rule_on_hand_values():
    decide = _bench().decide
    ref, other = [40.0, 41.0, 42.0], [40.5, 41.5, 42.5]
    r = decide(ref, other)
    # by hand: d = 0.5, SE = sqrt(1/3 + 1/3), df = 4 (equal variances and sizes), t = t_0.95(4)
    se = math.sqrt(2.0 / 3.0)
    t = stats.t.ppf(0.95, 4)
    assert r["difference_deg"] == pytest.approx(0.5) and r["se_difference_deg"] == pytest.approx(se)
    assert r["df"] == pytest.approx(4.0) and r["bound_deg"] == pytest.approx(0.5 + t * se)
    assert r["verdict"] == "undecided"   # 0.5 + 2.13 x 0.82 = 2.24 > 1.0, yet the CI reaches inside +-1


def test_rule_decides_both_ways():
    decide = _bench().decide
    tight = [40.0, 40.1, 39.9, 40.05, 39.95]
    assert decide(tight, [x + 0.2 for x in tight])["verdict"] == "equivalent"
    assert decide(tight, [x + 3.0 for x in tight])["verdict"] == "not equivalent"
    assert decide(tight, [41.0])["verdict"].startswith("undecided")
