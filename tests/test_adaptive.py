"""Adaptive sequential Gaussian-process design (doe_straw.adaptive) on analytic responses.

The references are closed-form: the rebound height of a drop from H = 70 mm is e^2 H (the
restitution definition, BRIEF §3 test 1), so the target h = 9.17 mm is hit at e = sqrt(9.17/70);
the two-factor angle of repose is a smooth made-up function whose target contour is found by
root-finding on the function itself.  The fixed designs they are compared with are those of
BRIEF §4: a 5-level sweep (plus at least one verification run at the solution) and the
13-run rotatable CCD.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import optimize

from doe_straw.adaptive import AdaptiveResult, adaptive_design
from doe_straw.errors import ConfigError, DataError
from doe_straw.factors import FactorSpace

E = "straw-steel.restitution"
MU, MUR = "straw-straw.static_friction", "straw-straw.rolling_friction"
H_RELEASE_MM, H_TARGET_MM = 70.0, 9.17
E_TRUE = math.sqrt(H_TARGET_MM / H_RELEASE_MM)          # 0.36194
E_SPACE = FactorSpace([f"{E}=0.3:0.45"])
E_TOL = 0.002                                            # 1.3 % of the range


def rebound(points: pd.DataFrame) -> pd.DataFrame:
    """Drop test: rebound height h = e^2 H, mm."""
    return pd.DataFrame({"rebound_height_mm": H_RELEASE_MM * points[E].to_numpy() ** 2})


def angle_deg(mu, mur):
    """A smooth angle of repose with curvature and interaction, deg."""
    return np.degrees(np.arctan(0.3 + 0.8 * mu + 4.0 * mur + 6.0 * mu * mur - 1.5 * mu**2 + 20.0 * mur**2))


AOR_SPACE = FactorSpace([f"{MU}=0.2:0.6", f"{MUR}=0.02:0.12"])
AOR_TARGET_DEG = 36.0
AOR_TOL = {MU: 0.01, MUR: 0.0025}                        # 2.5 % of each range


def repose(points: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({"angle_of_repose_deg": angle_deg(points[MU].to_numpy(), points[MUR].to_numpy())})


@pytest.fixture(scope="module")
def e_result() -> AdaptiveResult:
    return adaptive_design(rebound, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, tolerance=E_TOL,
                           max_runs=12, seed=0)


def test_one_factor_quadratic_located_in_fewer_runs_than_a_sweep(e_result):
    res = e_result
    assert res.converged, res.stop_reason
    assert abs(res.solution[E] - E_TRUE) <= E_TOL
    assert res.roots is not None and len(res.roots) == 1 and res.unique
    # the claimed half-width is within the tolerance and honest about the actual error
    assert res.solution_half_width[E] <= E_TOL
    assert abs(res.solution[E] - E_TRUE) <= max(res.solution_half_width[E], 1e-6)
    # a 5-level sweep plus one verification run at the solution: 6 runs
    assert res.n_runs < 5 + 1
    assert len(res.runs) == res.n_runs and list(res.runs["run"]) == list(range(1, res.n_runs + 1))
    assert (res.runs["source"] == "initial").sum() == 3 and res.n_adaptive >= 1
    np.testing.assert_allclose(res.runs["rebound_height_mm"], H_RELEASE_MM * res.runs[E] ** 2)
    # the history has one fit per batch, the last one converged
    assert [h["n_runs"] for h in res.history][-1] == res.n_runs and res.history[-1]["converged"]
    d = res.to_dict()
    assert d["n_runs"] == res.n_runs and d["converged"] and d["inversion"]["roots"]
    import json
    json.dumps(d, allow_nan=False)


def test_deterministic_with_the_seed(e_result):
    again = adaptive_design(rebound, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, tolerance=E_TOL,
                            max_runs=12, seed=0)
    pd.testing.assert_frame_equal(again.runs, e_result.runs)
    assert again.solution == e_result.solution


def _true_mur(mu: float) -> float:
    return optimize.brentq(lambda b: angle_deg(mu, b) - AOR_TARGET_DEG, 0.0, 0.2, xtol=1e-14)


def test_two_factor_level_set_in_fewer_runs_than_a_ccd():
    res = adaptive_design(repose, AOR_SPACE, {"angle_of_repose_deg": AOR_TARGET_DEG}, tolerance=AOR_TOL,
                          max_runs=20, seed=0)
    assert res.converged, res.stop_reason
    assert res.n_runs < 13                                   # the rotatable CCD of BRIEF §4 step 5
    assert res.locate == "level_set" and res.unique is False
    pts = pd.DataFrame(res.level_set)
    assert len(pts) >= 20
    # the level set spans the region's mu range and every point lies within the tolerance
    # of the true target contour (distance measured along mu'_2 at fixed mu_2)
    assert pts[MU].min() <= 0.21 and pts[MU].max() >= 0.59
    err = np.array([abs(b - _true_mur(a)) for a, b in zip(pts[MU], pts[MUR])])
    assert err.max() <= AOR_TOL[MUR]
    # the chosen point: on the contour, closest to the design centre, within tolerance
    assert res.rule == "closest_to_centre"
    assert abs(res.solution[MUR] - _true_mur(res.solution[MU])) <= AOR_TOL[MUR]
    assert abs(angle_deg(res.solution[MU], res.solution[MUR]) - AOR_TARGET_DEG) < 0.1
    assert all(AOR_SPACE.contains(res.runs[[MU, MUR]]))


def test_stops_at_max_runs_when_the_tolerance_cannot_be_met():
    res = adaptive_design(rebound, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, tolerance=1e-12,
                          max_runs=4, seed=1, gp_options={"n_restarts_optimizer": 0})
    assert res.n_runs == 4 and not res.converged
    assert "max_runs = 4" in res.stop_reason
    assert res.solution is not None                           # the best estimate is still given


def test_given_runs_are_not_run_again_and_batches_fill_up():
    calls: list[int] = []

    def counted(points):
        calls.append(len(points))
        return rebound(points)

    given = pd.DataFrame({E: [0.3, 0.375, 0.45]})
    given["rebound_height_mm"] = H_RELEASE_MM * given[E] ** 2
    res = adaptive_design(counted, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, initial_design=given,
                          tolerance=E_TOL, max_runs=7, seed=0, batch_size=2,
                          gp_options={"n_restarts_optimizer": 0})
    assert list(res.runs["source"][:3]) == ["given"] * 3
    assert calls and all(n == 2 for n in calls[:-1]) and calls[0] == 2
    added = res.runs[res.runs["source"] == "adaptive"]
    assert added[E].nunique() == len(added)                  # the kriging believer spreads a batch


def test_bad_arguments_and_bad_responses_are_named():
    targets = {"rebound_height_mm": H_TARGET_MM}
    with pytest.raises(ConfigError, match="'tolerance' parameter of adaptive_design"):
        adaptive_design(rebound, E_SPACE, targets, tolerance=-1.0)
    with pytest.raises(ConfigError, match="'tolerance'.*for each factor"):
        adaptive_design(rebound, E_SPACE, targets, tolerance={"nope": 0.1})
    with pytest.raises(ConfigError, match="'acquisition'"):
        adaptive_design(rebound, E_SPACE, targets, tolerance=0.01, acquisition="ei")
    with pytest.raises(ConfigError, match="'max_runs'.*initial design"):
        adaptive_design(rebound, E_SPACE, targets, tolerance=0.01, max_runs=2)
    with pytest.raises(DataError, match=r"returned no column\(s\) \['rebound_height_mm'\]"):
        adaptive_design(lambda p: pd.DataFrame({"h": p[E]}), E_SPACE, targets, tolerance=0.01)
    with pytest.raises(DataError, match="outside the factor region"):
        adaptive_design(rebound, E_SPACE, targets, tolerance=0.01, initial_design=pd.DataFrame({E: [0.1, 0.4]}))


def test_failed_runs_are_kept_and_left_out_of_the_fit():
    def flaky(points):
        out = rebound(points)
        out.loc[points[E].to_numpy() > 0.44, "rebound_height_mm"] = np.nan   # the run at e = 0.45 fails
        return out

    res = adaptive_design(flaky, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, tolerance=E_TOL, max_runs=10,
                          seed=0, gp_options={"n_restarts_optimizer": 0})
    assert res.converged and abs(res.solution[E] - E_TRUE) <= E_TOL
    assert res.runs["rebound_height_mm"].isna().sum() == 1 and res.runs[E].max() == 0.45


# --- replicates ------------------------------------------------------------------------------------------
NOISE_SD_MM = 0.3          # scatter of one run of the noisy rebound below, mm
N_REPLICATES = 5
N_POINTS = 12


def _noisy_rebound(seed: int):
    """The drop test with a run-to-run scatter of NOISE_SD_MM (as a random fill would give):
    ``replicates(points)`` returns N_REPLICATES runs per point (a ``point`` column), and
    ``means(points)`` the mean of those same runs per point (one row per point)."""
    rng = np.random.default_rng(seed)
    drawn: dict[float, np.ndarray] = {}

    def replicates(points):
        e = points[E].to_numpy()
        y = H_RELEASE_MM * e[:, None] ** 2 + NOISE_SD_MM * rng.standard_normal((len(e), N_REPLICATES))
        drawn.update({float(x): row for x, row in zip(e, y)})
        return pd.DataFrame({"point": np.repeat(np.arange(len(e)), N_REPLICATES), "rebound_height_mm": y.ravel()})

    def means(points):
        return pd.DataFrame({"rebound_height_mm": [drawn[float(x)].mean() for x in points[E]]})

    return replicates, means, drawn


def test_replicates_are_fitted_as_runs_and_the_noise_is_their_scatter():
    replicates, means, drawn = _noisy_rebound(seed=0)
    kw = dict(initial_design=N_POINTS, tolerance=E_TOL, max_runs=N_POINTS, seed=0)   # one fit on 12 points
    res = adaptive_design(replicates, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, **kw)
    assert res.n_runs == N_POINTS and res.n_replicate_runs == N_POINTS * N_REPLICATES
    assert res.models["rebound_height_mm"].n_samples_ == N_POINTS * N_REPLICATES   # every run, not the means
    assert list(res.runs["n_replicates"]) == [N_REPLICATES] * N_POINTS
    assert list(res.replicates["run"]) == list(np.repeat(np.arange(1, N_POINTS + 1), N_REPLICATES))
    for _, row in res.runs.iterrows():                           # a point's response: the mean of its runs
        assert row["rebound_height_mm"] == pytest.approx(drawn[row[E]].mean(), rel=1e-12)
    # the fitted white noise is the variance of one run: within a factor 2 of the true one
    # (NOISE_SD_MM^2) and of the pooled replicate variance (48 degrees of freedom here)
    pooled = float(np.mean([np.var(v, ddof=1) for v in drawn.values()]))
    noise_var = res.history[-1]["noise_sd"]["rebound_height_mm"] ** 2
    assert 0.5 < noise_var / NOISE_SD_MM**2 < 2.0 and 0.5 < noise_var / pooled < 2.0
    # fitted to the means of the same runs instead, the noise is about 1/5 of it: not the scatter
    on_means = adaptive_design(means, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, **kw)
    assert on_means.n_replicate_runs == N_POINTS and list(on_means.runs["n_replicates"]) == [1] * N_POINTS
    noise_var_means = on_means.history[-1]["noise_sd"]["rebound_height_mm"] ** 2
    assert noise_var_means / NOISE_SD_MM**2 < 0.5
    d = res.to_dict()
    assert d["n_replicate_runs"] == len(d["replicates"]) == N_POINTS * N_REPLICATES


def test_replicated_design_locates_the_noisy_target():
    replicates, _, _ = _noisy_rebound(seed=1)
    res = adaptive_design(replicates, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, tolerance=0.005, max_runs=12,
                          seed=0)
    assert res.solution is not None and abs(res.solution[E] - E_TRUE) <= 0.005
    assert res.n_replicate_runs == res.n_runs * N_REPLICATES


@pytest.mark.parametrize("point", [[0, 0, 2], [0, 1, 3], [0.5, 1, 2], ["a", 1, 2]])
def test_a_bad_point_column_is_named(point):
    def bad(points):
        return pd.DataFrame({"point": point, "rebound_height_mm": [9.0, 9.1, 9.2]})

    with pytest.raises(DataError, match=r"returned a 'point' column .* the row \(0 to 2\) of its point"):
        adaptive_design(bad, E_SPACE, {"rebound_height_mm": H_TARGET_MM}, tolerance=E_TOL, max_runs=5, seed=0)
