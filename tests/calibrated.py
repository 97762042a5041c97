"""Comparing a calibrated value with its exact answer: campaigns store calibrated values at
``CALIBRATED_DIGITS`` significant digits, so the stored value may lie up to half a unit of that
last digit from the solver's solution, which itself lies within ``rel`` of the exact answer."""

import math

import pytest

from doe_straw.campaign.steps import CALIBRATED_DIGITS


def half_digit(value: float) -> float:
    """Half a unit of the last stored digit of a calibrated value of this size."""
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(value))) - (CALIBRATED_DIGITS - 1))


def calibrated_approx(exact: float, rel: float = 1e-6):
    """``pytest.approx`` of an exact answer as a campaign stores it."""
    return pytest.approx(exact, abs=half_digit(exact) + rel * abs(exact))
