"""A calibrated value is stored at CALIBRATED_DIGITS significant digits, so that the solver noise
of the inversion (last-bit differences of a fit, as another CPU's BLAS kernels make them) does
not reach the verification runs made at it: a pile is chaotic in its parameters."""

import warnings

import numpy as np
import pytest
from pyDOE3 import ccdesign

from doe_straw.campaign.steps import CALIBRATED_DIGITS, _round_calibrated
from doe_straw.factors import Factor, FactorSpace
from doe_straw.inversion import invert
from surrogates import make_surrogate

NAMES = ["straw-straw.static_friction", "straw-straw.rolling_friction"]
RANGES = [(0.20, 0.45), (0.02, 0.08)]


def _level_set_solution(y):
    """The quick example's pile step in miniature: a rotatable CCD (13 points) in its factor
    region, a quadratic fit, the point of the 33.5 deg level set closest to the centre."""
    coded = ccdesign(2, center=(0, 5), alpha="rotatable", face="circumscribed")
    coded = coded / np.max(np.abs(coded))
    lo = np.array([r[0] for r in RANGES]); hi = np.array([r[1] for r in RANGES])
    X = lo + (coded + 1.0) / 2.0 * (hi - lo)
    model = make_surrogate("quadratic", factor_names=NAMES, factor_ranges=RANGES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model.fit(X, y)
    space = FactorSpace([Factor(n, a, b) for n, (a, b) in zip(NAMES, RANGES)])
    return invert({"angle_of_repose_deg": model}, space, {"angle_of_repose_deg": 33.5},
                  rule="closest_to_centre").solution


def _angles(n):
    # plausible heaps: 26-41 deg over the region with replicate-like scatter (fixed seed)
    rng = np.random.default_rng(7)
    return 33.0 + 4.0 * rng.standard_normal(n).clip(-2, 2)


def test_calibrated_value_does_not_carry_the_solver_noise():
    y = _angles(13)
    base = _level_set_solution(y)
    # one unit in the last place up or down on some of the design's angles
    rng = np.random.default_rng(3)
    moved = []
    for _ in range(6):
        y2 = np.where(rng.integers(0, 2, y.size) == 1, np.nextafter(y, y * (1 + rng.choice([-1, 1], y.size))), y)
        moved.append(_level_set_solution(y2))
    # control: the raw solution does move with last-bit changes of the data (else this test
    # would not show anything)
    raw_differs = any(m[k] != base[k] for m in moved for k in NAMES)
    assert raw_differs, "the inversion gave bit-identical solutions: the control shows nothing"
    spread = max(abs(m[k] - base[k]) / abs(base[k]) for m in moved for k in NAMES)
    assert spread < 1e-6  # noise, far below what the calibrated digits resolve
    for m in moved:
        for k in NAMES:
            assert _round_calibrated(m[k]) == _round_calibrated(base[k])


@pytest.mark.parametrize("value, expected", [(0.2377452036, 0.23775), (0.0385410821, 0.038541),
                                             (0.36476483, 0.36476), (12345.678, 12346.0)])
def test_round_calibrated_keeps_the_stated_digits(value, expected):
    assert CALIBRATED_DIGITS == 5
    assert _round_calibrated(value) == expected
