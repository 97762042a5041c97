"""Factor spaces and designs: known point sets, shapes, bounds, seeds, validation."""

import numpy as np
import pandas as pd
import pytest
from pyDOE3 import ccdesign

from doe_straw.designs import (box_behnken, ccd_alpha, central_composite, full_factorial,
                               latin_hypercube, level_sweep, plackett_burman, steepest_ascent_path)
from doe_straw.errors import ConfigError, DataError
from doe_straw.factors import Factor, FactorSpace, parse_factor_spec


@pytest.fixture
def space2():
    # BRIEF §4 step 5: mu_2 in 0.35-0.45, mu'_2 in 0.06-0.08
    return FactorSpace(["A=0.35:0.45", "B=0.06:0.08"])


def _rows(df, cols):
    return sorted(tuple(np.round(r, 9)) for r in df[cols].to_numpy())


# --- factors ---------------------------------------------------------------------------------
def test_factor_and_spec():
    f = parse_factor_spec("alpha-1.x=10:30:deg")
    assert (f.name, f.low, f.high, f.units) == ("alpha-1.x", 10.0, 30.0, "deg")
    assert f.centre == 20.0 and f.half_range == 10.0
    assert parse_factor_spec(f.to_spec()) == f
    assert parse_factor_spec(" A = -1 : 2 ").low == -1.0


@pytest.mark.parametrize("spec", ["A", "A=1", "A=1:2:3:4", "A=a:2", "1A=0:1", "A B=0:1", "A:B=0:1",
                                  "A=2:1", "A=1:1", "A=0:inf", "run=0:1", "A_coded=0:1", "=0:1"])
def test_bad_factor_spec(spec):
    with pytest.raises(ConfigError) as exc:
        parse_factor_spec(spec)
    assert repr(spec) in str(exc.value)


def test_factor_validation_messages():
    with pytest.raises(ConfigError, match="low < high"):
        Factor("x", 1.0, 0.5)
    with pytest.raises(ConfigError, match="finite"):
        Factor("x", float("nan"), 1.0)
    with pytest.raises(ConfigError, match="distinct"):
        FactorSpace(["a=0:1", "a=0:2"])
    with pytest.raises(ConfigError, match="at least one"):
        FactorSpace([])


def test_coded_actual_roundtrip(space2):
    x = np.array([[0.35, 0.06], [0.45, 0.08], [0.40, 0.07], [0.42, 0.065]])
    z = space2.to_coded(x)
    np.testing.assert_allclose(z, [[-1, -1], [1, 1], [0, 0], [0.4, -0.5]], atol=1e-12)
    np.testing.assert_allclose(space2.to_actual(z), x, rtol=1e-12)
    assert space2.to_actual([-1, 1]).tolist() == [0.35, 0.08]        # range ends exactly
    df = pd.DataFrame({"B": [0.08], "A": [0.35], "other": [1]})
    assert space2.to_coded(df).to_dict("records") == [{"A": -1.0, "B": 1.0}]
    assert space2.to_coded({"A": 0.45, "B": 0.06}).tolist() == [1.0, -1.0]
    assert space2.names == ["A", "B"] and space2.bounds == [(0.35, 0.45), (0.06, 0.08)]
    np.testing.assert_allclose(space2.centre, [0.40, 0.07])
    assert space2.contains([[0.46, 0.07], [0.4, 0.07]]).tolist() == [False, True]
    with pytest.raises(DataError, match="lacks factor column"):
        space2.to_coded(pd.DataFrame({"A": [0.4]}))
    with pytest.raises(DataError, match="shape"):
        space2.to_coded(np.zeros((2, 3)))


# --- central composite ------------------------------------------------------------------------
def test_ccd_13_runs_brief(space2):
    df = central_composite(space2, alpha="rotatable", n_center=5)
    assert list(df.columns) == ["run", "A", "B", "A_coded", "B_coded"]
    assert df["run"].tolist() == list(range(1, 14))
    a = 2 ** 0.5  # (2^k)^(1/4) for k = 2
    expected = [(-1, -1), (1, -1), (-1, 1), (1, 1), (-a, 0), (a, 0), (0, -a), (0, a)] + [(0, 0)] * 5
    np.testing.assert_allclose(df[["A_coded", "B_coded"]].to_numpy(), expected, atol=1e-12)
    # same point set as pyDOE3's rotatable circumscribed CCD
    ref = ccdesign(2, center=(0, 5), alpha="r", face="ccc")
    assert _rows(df, ["A_coded", "B_coded"]) == sorted(tuple(np.round(r, 9)) for r in ref)
    # actual units: factorial points at the ranges, axial points outside by alpha
    assert df.loc[0, "A"] == 0.35 and df.loc[3, "B"] == 0.08
    assert df.loc[4, "A"] == pytest.approx(0.40 - 0.05 * a, rel=1e-12)
    assert df.loc[7, "B"] == pytest.approx(0.07 + 0.01 * a, rel=1e-12)


def test_ccd_variants(space2):
    ins = central_composite(space2, n_center=1, kind="inscribed")
    z = ins[["A_coded", "B_coded"]].to_numpy()
    np.testing.assert_allclose(np.abs(z[:4]), 1 / 2 ** 0.5)         # factorial at ±1/alpha
    np.testing.assert_allclose(np.abs(z[4:8]).max(axis=1), 1.0)      # axial at the ranges
    assert ins["A"].between(0.35, 0.45).all()
    faced = central_composite(space2, n_center=2, kind="faced")
    assert set(np.round(faced["A_coded"], 12)) == {-1.0, 0.0, 1.0} and len(faced) == 10
    same = central_composite(space2, alpha="face", n_center=2)
    pd.testing.assert_frame_equal(faced, same)
    assert central_composite(space2, alpha=1.7, n_center=0)["A_coded"].max() == pytest.approx(1.7)
    three = central_composite(FactorSpace(["a=0:1", "b=0:1", "c=0:1"]), n_center=6)
    assert len(three) == 8 + 6 + 6
    assert three["a_coded"].abs().max() == pytest.approx(8 ** 0.25)


def test_orthogonal_alpha_makes_quadratic_columns_orthogonal(space2):
    # Myers & Montgomery: k = 2 with one centre point gives alpha = 1 exactly
    assert ccd_alpha(2, "orthogonal", n_center=1) == pytest.approx(1.0)
    df = central_composite(space2, alpha="orthogonal", n_center=5)
    a2, b2 = df["A_coded"] ** 2, df["B_coded"] ** 2
    assert float(((a2 - a2.mean()) * (b2 - b2.mean())).sum()) == pytest.approx(0.0, abs=1e-12)
    assert ccd_alpha(2, "orthogonal", 5) == pytest.approx(1.2671, abs=1e-4)


@pytest.mark.parametrize("kw, match", [
    (dict(alpha="sideways"), "alpha"), (dict(alpha=-1.0), "alpha"), (dict(n_center=-1), "n_center"),
    (dict(kind="round"), "kind"), (dict(kind="faced", alpha="rotatable"), "alpha = 1"),
    (dict(kind="inscribed", alpha=0.5), "alpha >= 1"), (dict(n_center=2.5), "n_center"),
])
def test_ccd_bad_arguments(space2, kw, match):
    with pytest.raises(ConfigError, match=match):
        central_composite(space2, **kw)


def test_ccd_needs_two_factors():
    with pytest.raises(ConfigError, match="at least 2 factors"):
        central_composite(FactorSpace(["x=0:1"]))


# --- other designs ------------------------------------------------------------------------------
def test_box_behnken_shape_and_levels():
    space = FactorSpace(["a=0:1", "b=10:20", "c=-1:1"])
    df = box_behnken(space, n_center=3)
    assert len(df) == 12 + 3
    z = df[space.coded_names].to_numpy()
    assert set(np.unique(z)) == {-1.0, 0.0, 1.0}
    assert ((z == 0).sum(axis=1)[:12] == 1).all() and (z[12:] == 0).all()
    assert df["b"].between(10, 20).all() and df["b"].min() == 10 and df["b"].max() == 20
    with pytest.raises(ConfigError, match="at least 3 factors"):
        box_behnken(FactorSpace(["a=0:1", "b=0:1"]))


def test_plackett_burman_orthogonal():
    space = FactorSpace([f"f{i}=0:{i + 1}" for i in range(5)])
    df = plackett_burman(space)
    z = df[space.coded_names].to_numpy()
    assert z.shape == (8, 5) and set(np.unique(z)) == {-1.0, 1.0}
    np.testing.assert_array_equal(z.T @ z, 8 * np.eye(5))
    assert df["f4"].min() == 0 and df["f4"].max() == 5
    assert len(plackett_burman(FactorSpace([f"g{i}=0:1" for i in range(11)]))) == 12


def test_latin_hypercube_strata_bounds_and_seed(space2):
    df = latin_hypercube(space2, n_samples=10, seed=7)
    assert len(df) == 10 and df["run"].tolist() == list(range(1, 11))
    for name in space2.names:
        z = df[f"{name}_coded"].to_numpy()
        assert np.all((z >= -1) & (z <= 1))
        strata = np.floor((z + 1) / 2 * 10).astype(int)
        assert sorted(strata) == list(range(10))                      # one point per stratum
    assert df["A"].between(0.35, 0.45).all()
    pd.testing.assert_frame_equal(df, latin_hypercube(space2, 10, seed=7))
    assert not df.equals(latin_hypercube(space2, 10, seed=8))
    g1 = latin_hypercube(space2, 10, seed=np.random.default_rng(3))
    pd.testing.assert_frame_equal(g1, latin_hypercube(space2, 10, seed=np.random.default_rng(3)))
    latin_hypercube(space2, 6, seed=1, criterion="maximin")
    with pytest.raises(ConfigError, match="n_samples"):
        latin_hypercube(space2, 1)
    with pytest.raises(ConfigError, match="criterion"):
        latin_hypercube(space2, 5, criterion="best")
    with pytest.raises(ConfigError, match="seed"):
        latin_hypercube(space2, 5, seed="abc")


def test_full_factorial_yates_order():
    space = FactorSpace(["a=0:1", "b=10:20"])
    df = full_factorial(space, n_levels=[3, 2])
    assert df[["a", "b"]].to_numpy().tolist() == [[0, 10], [0.5, 10], [1, 10], [0, 20], [0.5, 20], [1, 20]]
    assert len(full_factorial(space)) == 4
    assert full_factorial(space)["a_coded"].tolist() == [-1, 1, -1, 1]
    with pytest.raises(ConfigError, match="n_levels"):
        full_factorial(space, n_levels=1)
    with pytest.raises(ConfigError, match="one count per factor"):
        full_factorial(space, n_levels=[2, 2, 2])


def test_level_sweep():
    f = Factor("mu1", 0.15, 0.55)
    df = level_sweep(f, n_levels=5)          # BRIEF §4 step 2
    np.testing.assert_allclose(df["mu1"], [0.15, 0.25, 0.35, 0.45, 0.55])
    np.testing.assert_allclose(df["mu1_coded"], [-1, -0.5, 0, 0.5, 1])
    df = level_sweep(f, levels=[0.5, 0.2, 0.3])
    assert df["mu1"].tolist() == [0.2, 0.3, 0.5]
    with pytest.raises(ConfigError, match="outside its range"):
        level_sweep(f, levels=[0.1, 0.2])
    with pytest.raises(ConfigError, match="exactly one"):
        level_sweep(f)
    with pytest.raises(ConfigError, match="exactly one"):
        level_sweep(f, levels=[0.2, 0.3], n_levels=3)
    with pytest.raises(ConfigError, match="distinct"):
        level_sweep(f, levels=[0.2, 0.2])
    with pytest.raises(ConfigError, match="one factor"):
        level_sweep(FactorSpace(["a=0:1", "b=0:1"]), n_levels=3)


def test_randomized_run_order(space2):
    std = central_composite(space2)
    a = central_composite(space2, randomize=True, seed=11)
    b = central_composite(space2, randomize=True, seed=11)
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns[:2]) == ["run", "std_order"]
    assert a["run"].tolist() == list(range(1, 14))
    assert sorted(a["std_order"]) == list(range(1, 14)) and a["std_order"].tolist() != list(range(1, 14))
    back = a.sort_values("std_order").drop(columns="std_order").reset_index(drop=True)
    back["run"] = range(1, 14)
    pd.testing.assert_frame_equal(back, std)


# --- steepest ascent -----------------------------------------------------------------------------
def test_steepest_ascent_direction():
    space = FactorSpace(["a=0:10", "b=0:1", "c=5:6"])
    coef = {"Intercept": 40.0, "a": 0.775, "b": 0.325, "c": -0.1}
    path = steepest_ascent_path(space, coef, step_coded=1.0, n_steps=4)
    z = path[space.coded_names].to_numpy()
    assert path["step"].tolist() == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(z[0], 0.0)
    b = np.array([0.775, 0.325, -0.1])
    for i in range(1, 5):   # proportional to the coefficients, largest factor moves one step each
        np.testing.assert_allclose(z[i], i * b / 0.775, rtol=1e-12)
    down = steepest_ascent_path(space, coef, step_coded=0.5, n_steps=2, maximize=False)
    np.testing.assert_allclose(down[space.coded_names].to_numpy()[2], -b / 0.775)
    np.testing.assert_allclose(path["a"].to_numpy(), 5 + 5 * z[:, 0])
    with pytest.raises(ConfigError, match="unknown term"):
        steepest_ascent_path(space, {**coef, "a:b": 1.0})
    with pytest.raises(ConfigError, match="lacks"):
        steepest_ascent_path(space, {"a": 1.0})
    with pytest.raises(ConfigError, match="not all zero"):
        steepest_ascent_path(space, {"a": 0, "b": 0, "c": 0})
    with pytest.raises(ConfigError, match="step_coded"):
        steepest_ascent_path(space, coef, step_coded=0)
