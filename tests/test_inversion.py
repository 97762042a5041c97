"""Inversion to measured targets: known roots, level sets, joint fits, unreachable targets."""

import json
import math

import numpy as np
import pytest

from doe_straw.errors import ConfigError, InversionError
from doe_straw.factors import FactorSpace
from doe_straw.inversion import RULES, InversionResult, invert, reachable_range
from surrogates import make_surrogate


class Model:
    """A known response function with the surrogate predict() interface (actual units)."""

    def __init__(self, fn):
        self.fn = fn

    def predict(self, X):
        return self.fn(np.asarray(X, dtype=float))


def _fit(model, space, fn, X):
    X = np.asarray(X, dtype=float)
    return make_surrogate(model, factor_names=space.names, factor_ranges=space.bounds).fit(X, fn(X))


# --- (a) one factor, one target -------------------------------------------------------------
def test_single_root_of_fitted_quadratic():
    # y = 5 + 10 x - 4 x^2 on the BRIEF mu_1 sweep range; 4x^2 - 10x + 2.9 = 0
    space = FactorSpace(["x=0.15:0.55"])
    fn = lambda X: 5 + 10 * X[:, 0] - 4 * X[:, 0] ** 2
    sur = _fit("quadratic", space, fn, np.linspace(0.15, 0.55, 5)[:, None])
    res = invert({"y": sur}, space, {"y": 7.9})
    root = (10 - math.sqrt(100 - 16 * 2.9)) / 8                      # quadratic formula
    assert res.unique and res.roots == pytest.approx([root], abs=1e-10)
    assert res.solution["x"] == pytest.approx(root, abs=1e-10)
    assert res.predicted["y"] == pytest.approx(7.9, abs=1e-10)
    assert res.rule == "closest_to_centre" and "only root" in res.explanation
    assert res.level_set is None


def test_two_roots_in_range_both_reported():
    space = FactorSpace(["x=0:0.9"])                                 # centre 0.45
    res = invert({"y": Model(lambda X: (X[:, 0] - 0.5) ** 2)}, space, {"y": 0.04})
    assert res.roots == pytest.approx([0.3, 0.7], abs=1e-10)
    assert not res.unique
    assert res.solution["x"] == pytest.approx(0.3, abs=1e-10)        # |0.3-0.45| < |0.7-0.45|
    assert "2 roots" in res.explanation and "closest" in res.explanation
    assert [p["x"] for p in res.level_set] == pytest.approx([0.3, 0.7])
    ref = invert({"y": Model(lambda X: (X[:, 0] - 0.5) ** 2)}, space, {"y": 0.04},
                 rule="closest_to_reference", reference={"x": 0.8})
    assert ref.solution["x"] == pytest.approx(0.7) and ref.rule == "closest_to_reference"


def test_touching_root_and_root_at_range_end():
    space = FactorSpace(["x=0:1"])
    res = invert({"y": Model(lambda X: (X[:, 0] - 0.5) ** 2)}, space, {"y": 0.0})
    assert res.unique and res.solution["x"] == pytest.approx(0.5, abs=1e-6)
    res = invert({"y": Model(lambda X: 2 * X[:, 0])}, space, {"y": 2.0})
    assert res.unique and res.solution["x"] == pytest.approx(1.0)


def test_unreachable_target_states_reachable_range():
    space = FactorSpace(["x=0.15:0.55"])
    fn = Model(lambda X: 5 + 10 * X[:, 0] - 4 * X[:, 0] ** 2)
    lo, hi = 5 + 1.5 - 4 * 0.0225, 5 + 5.5 - 4 * 0.3025             # monotone on the range
    with pytest.raises(InversionError) as exc:
        invert({"y": fn}, space, {"y": 70.0})
    msg = str(exc.value)
    assert "reachable range" in msg and f"[{lo:.6g}, {hi:.6g}]" in msg and "y=70" in msg
    assert reachable_range(fn, space) == pytest.approx((lo, hi), abs=1e-9)


def test_unreachable_quadratic_maximum_inside_range():
    space = FactorSpace(["x=0:1"])
    with pytest.raises(InversionError, match=r"reachable range of 'y' is \[0.75, 1\]"):
        invert({"y": Model(lambda X: 1 - (X[:, 0] - 0.5) ** 2)}, space, {"y": 1.2})


# --- (b) joint inversion ----------------------------------------------------------------------
def test_joint_one_factor_two_responses_recovers_generating_value():
    # BRIEF §4 step 4: e_r from striker and struck heights, fitted separately
    space = FactorSpace(["e_r=0.18:1.0"])
    fb = lambda X: 12 - 8 * X[:, 0] + 2 * X[:, 0] ** 2
    fc = lambda X: 10 + 30 * X[:, 0] - 5 * X[:, 0] ** 2
    X = np.linspace(0.18, 1.0, 10)[:, None]
    models = {"H_b": _fit("quadratic", space, fb, X), "H_c": _fit("quadratic", space, fc, X)}
    x0 = np.array([[0.42]])
    targets = {"H_b": float(fb(x0)[0]), "H_c": float(fc(x0)[0])}
    res = invert(models, space, targets)
    assert res.unique and res.rule == "least_squares"
    assert res.solution["e_r"] == pytest.approx(0.42, abs=1e-7)
    assert res.misfit == pytest.approx(0.0, abs=1e-12)
    assert res.roots is None and res.level_set is None
    # inconsistent targets: the spread decides which response is trusted
    t2 = {"H_b": targets["H_b"] + 0.3, "H_c": targets["H_c"]}
    tight_c = invert(models, space, t2, spread={"H_b": 10.0, "H_c": 0.01})
    tight_b = invert(models, space, t2, spread={"H_b": 0.01, "H_c": 10.0})
    assert tight_c.solution["e_r"] == pytest.approx(0.42, abs=1e-4)
    assert tight_b.predicted["H_b"] == pytest.approx(t2["H_b"], abs=1e-3)
    assert "1/spread^2" in tight_b.explanation


def test_two_factors_two_targets_point():
    space = FactorSpace(["a=-1:1", "b=-1:1"])
    models = {"u": Model(lambda X: X[:, 0] + X[:, 1]), "v": Model(lambda X: X[:, 0] - 2 * X[:, 1])}
    res = invert(models, space, {"u": 0.5, "v": -0.4})
    assert res.unique
    assert [res.solution["a"], res.solution["b"]] == pytest.approx([0.2, 0.3], abs=1e-8)


# --- (c) level sets ----------------------------------------------------------------------------
def test_plane_level_set_and_closest_to_centre():
    space = FactorSpace(["A=0.35:0.45", "B=0.06:0.08"])
    # in coded units y = 30 + 2 a + 1 b; target 31 -> 2a + b = 1, closest point (0.4, 0.2)
    fn = Model(lambda X: 30 + 2 * (X[:, 0] - 0.4) / 0.05 + (X[:, 1] - 0.07) / 0.01)
    res = invert({"y": fn}, space, {"y": 31.0}, n_level_set=30)
    assert not res.unique and res.rule == "closest_to_centre"
    assert "curve" in res.explanation and "closest to the design centre" in res.explanation
    pts = np.array([[p["A"], p["B"]] for p in res.level_set])
    assert len(pts) >= 30
    np.testing.assert_allclose(fn.predict(pts), 31.0, atol=1e-9)      # every point hits the target
    assert np.all(space.contains(pts))
    z = space.to_coded(pts)
    zs = np.array([res.solution_coded["A"], res.solution_coded["B"]])
    np.testing.assert_allclose(zs, [0.4, 0.2], atol=1e-6)             # analytic projection
    assert np.linalg.norm(zs) <= np.linalg.norm(z, axis=1).min() + 1e-9
    json.dumps(res.to_dict(), allow_nan=False)


def test_fitted_response_surface_level_set():
    space = FactorSpace(["A=0.35:0.45", "B=0.06:0.08"])
    from doe_straw.designs import central_composite
    design = central_composite(space, n_center=5)
    fn = lambda X: (33.5 + 1.2 * space.to_coded(X)[:, 0] + 0.8 * space.to_coded(X)[:, 1]
                    - 0.5 * space.to_coded(X)[:, 0] ** 2)
    sur = _fit("quadratic", space, fn, design[["A", "B"]].to_numpy())
    res = invert({"angle": sur}, space, {"angle": 33.6})
    pts = np.array([[p["A"], p["B"]] for p in res.level_set])
    np.testing.assert_allclose(sur.predict(pts), 33.6, atol=1e-8)
    d = np.linalg.norm(space.to_coded(pts), axis=1)
    zs = np.array(list(res.solution_coded.values()))
    assert np.linalg.norm(zs) == pytest.approx(d.min(), abs=1e-9)
    assert res.predicted["angle"] == pytest.approx(33.6, abs=1e-8)


def test_ellipse_closest_point():
    space = FactorSpace(["a=-1:1", "b=-1:1"])
    fn = Model(lambda X: 30 + 2 * X[:, 0] ** 2 + 3 * X[:, 1] ** 2)
    res = invert({"y": fn}, space, {"y": 31.0})
    # min a^2 + b^2 subject to 2a^2 + 3b^2 = 1: a = 0, |b| = 1/sqrt(3)
    assert res.solution["a"] == pytest.approx(0.0, abs=1e-6)
    assert abs(res.solution["b"]) == pytest.approx(1 / math.sqrt(3), abs=1e-7)


def test_three_factor_level_set():
    space = FactorSpace(["a=-1:1", "b=-1:1", "c=-1:1"])
    fn = Model(lambda X: X[:, 0] + X[:, 1] ** 2 + X[:, 2])
    res = invert({"y": fn}, space, {"y": 0.5}, n_level_set=20)
    pts = np.array([[p[n] for n in space.names] for p in res.level_set])
    assert len(pts) >= 10 and not res.unique and "2-dimensional set" in res.explanation
    np.testing.assert_allclose(fn.predict(pts), 0.5, atol=1e-7)
    # min a^2+b^2+c^2 on a + b^2 + c = 0.5: a = c = 0.25, b = 0
    np.testing.assert_allclose([res.solution[n] for n in "abc"], [0.25, 0.0, 0.25], atol=1e-5)


# --- arguments -------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    (dict(targets={"z": 1.0}), "no surrogate"),
    (dict(targets={"y": float("nan")}), "finite"),
    (dict(spread={"y": 0.0}), "> 0"),
    (dict(spread={"q": 1.0}), "no target"),
    (dict(rule="nearest"), "rule"),
    (dict(rule="closest_to_reference"), "reference"),
    (dict(reference={"x": 0.5}), "only with rule"),
    (dict(n_level_set=2), "n_level_set"),
])
def test_bad_arguments(kw, match):
    space = FactorSpace(["x=0:1"])
    args = dict(surrogates={"y": Model(lambda X: X[:, 0])}, space=space, targets={"y": 0.5})
    args.update(kw)
    with pytest.raises(ConfigError, match=match):
        invert(**args)


def test_surrogate_factor_names_must_match_space():
    space = FactorSpace(["x=0:1"])
    sur = make_surrogate("linear", factor_names=["w"]).fit(np.array([[0.0], [0.5], [1.0]]), [0, 1, 2.0])
    with pytest.raises(ConfigError, match="fitted on factors"):
        invert({"y": sur}, space, {"y": 1.0})
    with pytest.raises(ConfigError, match="no target"):
        invert({"y": Model(lambda X: X[:, 0]), "z": Model(lambda X: X[:, 0])}, space, {"y": 0.5})


def test_result_to_dict_and_cli_rules_agree():
    from doe_straw.cli.analysis import RULES as CLI_RULES
    assert tuple(CLI_RULES) == tuple(RULES)
    r = InversionResult(solution={"x": 1.0}, predicted={"y": float("nan")}, unique=True, rule="r",
                        explanation="e", targets={"y": 1.0}, misfit=float("inf"))
    d = r.to_dict()
    assert d["predicted"]["y"] is None and d["misfit"] is None and "roots" not in d
    json.dumps(d, allow_nan=False)
