"""Adaptive (sequential Gaussian-process) design for expensive calibration steps.

A fixed design (a 5-level sweep, a 13-run CCD) spends its runs evenly over the factor
region, although only the neighbourhood of the factor values that reproduce the measured
target matters for the calibration.  :func:`adaptive_design` spends them where the target
is: it runs a small initial design, fits one
:class:`surrogates.GaussianProcessSurrogate` per target response, adds the run(s) where the
target is least well located, refits, and stops as soon as the target is located within a
tolerance stated in factor units (or when ``max_runs`` is reached).

Notation
--------
``z`` are coded factor values (``low`` -> -1, ``high`` -> +1), ``tau_j = tolerance_j /
half_range_j`` the tolerance in coded units, and ``u_j = z_j / tau_j`` *tolerance units*: one
unit of ``u`` along factor ``j`` is that factor's tolerance.  For a response ``r`` with target
``t_r`` the GP gives the posterior mean ``m_r(z)`` and the standard deviation ``sigma_r(z)``
of the mean (the latent function: the fitted white noise, the scatter of a single run, is
taken out; it does not shrink with more runs, the uncertainty of the mean does).  With
``g_r = |grad_u m_r|``, the gradient in tolerance units, linearising ``m_r`` around ``z``::

    d_r(z) = (m_r(z) - t_r) / g_r      signed distance from z to the estimated target contour,
    s_r(z) = sigma_r(z) / g_r          standard deviation of where the true contour lies,

both in tolerance units (a GP error ``delta`` in the response moves the contour by
``delta / g_r`` along its normal).  ``zq`` is the two-sided normal quantile of ``confidence``
(1.96 for 0.95).

Acquisition (where to run next)
-------------------------------
``"straddle"`` maximises ``a(z) = max_r [zq s_r(z) - |d_r(z)|]``, the straddle heuristic of
Bryan et al. (2005, "Active learning for identifying function threshold boundaries", NIPS)
for locating a level set, with both terms expressed as distances in tolerance units.  ``a
>= 0`` exactly where the true contour may pass at the stated confidence (``|m - t| <= zq
sigma``); it is largest on the estimated contour where the contour's position is least
certain, and it stays large wherever the GP has not seen the region and cannot exclude
another branch of the contour (a second root, a second piece of a level-set curve).  For one
factor it is the GP-mean crossing of the target weighted by its standard deviation; for two
factors and one target it walks along the estimated level-set curve to its worst-located
part.  Dividing by the gradient turns response uncertainty into *factor* uncertainty, which
is what the tolerance is stated in: a flat response needs a smaller response error than a
steep one for the same factor accuracy.

``"solution"`` runs the current solution itself (the point :func:`doe_straw.inversion.invert`
picks on the GP means); further points of a batch, or when the solution coincides with a
run already made, come from the straddle score.  It is the fastest way to pin down one
point when there are as many targets as factors (a Newton/secant-like iteration that also
checks the model where it matters); it does not explore.

``"auto"`` (default): ``"straddle"`` for one target, ``"solution"`` for several.

Batches (``batch_size > 1``, one point per parallel worker) are filled by the "kriging
believer" rule: after each pick the GP is updated, hyperparameters fixed, as if the run had
returned the predicted mean, which shrinks the uncertainty there so that the next pick goes
elsewhere.

Stopping
--------
After each fit, with ``x*`` the solution on the GP means (roots for one factor, the point of
the level set picked by ``rule``, or the least-squares point for several targets):

1. *solution located*: the delta-method half-width of ``x*`` is within the tolerance for
   every factor: with ``J`` the (targets x factors) Jacobian of the means at ``x*`` in
   tolerance units and ``S = diag(sigma_r^2)``, ``Cov_u = A S A^T`` with ``A = (J^T W J)^-1
   J^T W`` (weighted least squares, ``W = diag(1/spread^2)``) for as many targets as factors
   or more, and ``A = J^T (J J^T)^-1`` (displacement normal to the level set) for fewer;
   ``zq sqrt(Cov_u[j, j]) <= 1`` for every ``j``;
2. *stable*: ``x*`` moved by at most the tolerance (every factor) since the previous fit; a
   GP fitted to a few runs can be confidently wrong, and this guards against stopping on it;
3. with ``locate="level_set"`` (default for one target), also the whole contour: wherever the
   contour may pass (``a >= 0`` on a dense candidate set plus the traced level-set points),
   ``zq s_r <= 1``.  For one factor this means every root is located and no other root is
   plausible; for two factors every point of the level-set curve inside the region.

The design also stops, unconverged, when a target is out of reach with confidence (``a < 0``
everywhere in three fits in a row, each followed by a run where the target came closest: the
GP is sure the response does not reach it inside the region), or at ``max_runs``.  The result
says which.

Failed runs, replicates and noise
---------------------------------
A run whose response is NaN (the simulation failed) stays in ``runs`` and out of the fits,
and no new run is placed within 0.1 coded units of a point none of whose runs gave a value
(failures come in regions).

``evaluate`` may run each point several times (replicates: the seeds of a random fill) and
return one row per run with a ``point`` column (:data:`REPLICATE_COLUMN`, the row of the
run's point in ``points``).  The GPs are then fitted to every replicate run, not to the
means of the points: the white noise (``WhiteKernel``, or ``alpha``) is then the variance of
a single run, estimated from the scatter of the replicates (pure error) and not confounded
with the curvature of the response, and the standard deviation of the mean ``sigma_r``
shrinks where more runs were made.  Fitted to the means instead, the white noise would be
about the variance of a mean of ``n`` runs (``1/n`` of the scatter), or fall to its lower
bound when a few means are interpolated exactly.  ``runs`` keeps one row per point (the
mean of its replicates, and ``n_replicates``); :attr:`AdaptiveResult.replicates` holds the
runs themselves.

With a handful of single runs of a scattering response the fitted white noise can come out
too small, and the half-widths with it.  For such responses run replicates, or give the
known scatter (``gp_options={"kernel": ... + WhiteKernel(noise_level=sd**2 / var_y,
"fixed")}``); a standard deviation that the leave-one-out residuals show to be too small is
scaled up (:func:`_loo_inflation`).

Example
-------
>>> import pandas as pd
>>> from doe_straw.factors import FactorSpace
>>> space = FactorSpace(["straw-steel.restitution=0.3:0.45"])
>>> def evaluate(points):               # a DEM run: rebound height from 70 mm, mm
...     return pd.DataFrame({"rebound_height_mm": 70.0 * points["straw-steel.restitution"] ** 2})
>>> res = adaptive_design(evaluate, space, {"rebound_height_mm": 9.17}, tolerance=0.002,
...                       max_runs=10, seed=0)           # doctest: +SKIP
>>> res.n_runs, round(res.solution["straw-steel.restitution"], 4)   # doctest: +SKIP
(5, 0.3619)
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd
from scipy import stats

from doe_straw.errors import ConfigError, DataError, InversionError
from doe_straw.factors import FactorSpace

__all__ = ["adaptive_design", "adaptive_kernel", "AdaptiveResult", "ACQUISITIONS", "LOCATE_MODES", "REPLICATE_COLUMN"]

ACQUISITIONS = ("auto", "straddle", "solution")
LOCATE_MODES = ("auto", "solution", "level_set")
#: column of an ``evaluate`` result with one row per run: the row of the run's point in ``points``
REPLICATE_COLUMN = "point"

_FUNC = "adaptive_design"
#: candidates closer than this (coded units, every factor) to a run already made are not run again
_MIN_DISTANCE_CODED = 1e-3
#: ... and closer than this to a run that failed (no finite response): failures come in regions
_FAILED_DISTANCE_CODED = 0.1
#: finite-difference step of the GP-mean gradient, coded units
_FD_STEP = 1e-5
#: consecutive fits sure that a target is out of reach before the design gives up on it
_UNREACHABLE_FITS = 3


# --- result ------------------------------------------------------------------------------------
@dataclass
class AdaptiveResult:
    """Outcome of :func:`adaptive_design`.

    Attributes
    ----------
    runs : pandas.DataFrame
        One row per point run (or given), in order: ``run`` (1-based), ``batch`` (0 for the
        initial design), ``source`` (``"given"``, ``"initial"`` or ``"adaptive"``), one column
        per factor (actual units), the target responses (the mean of the point's finite
        replicate values; NaN when none is finite), ``n_replicates`` (runs made at the point)
        and ``acquisition`` (the score of an adaptive point, tolerance units; NaN otherwise).
    replicates : pandas.DataFrame
        One row per replicate run, in order: ``run`` (the point's number in ``runs``), one
        column per factor and the target responses as ``evaluate`` returned them (NaN for a
        failed run).  These, not the means, are what the Gaussian processes are fitted to.
    history : list of dict
        One entry per GP fit (after the initial design and after every batch): ``fit``,
        ``n_runs`` (points), ``n_replicate_runs`` (runs fitted, replicates included),
        ``solution``, ``solution_half_width`` (factor units), ``solution_change`` (factor
        units, None for the first), ``located_solution`` and ``located_level_set`` (worst
        half-width in tolerance units; <= 1 means within tolerance; None where it does not
        apply), ``predicted``, ``predicted_std``, ``noise_sd`` (the fitted white noise as a
        standard deviation of one run, response units), ``kernel``, ``converged``, ``next``
        (the points chosen after this fit, factor -> value).
    solution : dict factor -> float, or None
        The final solution on the GP means, actual units (None if no point reaches the
        targets).
    solution_half_width : dict factor -> float, or None
        Its half-width at ``confidence`` (factor units).
    predicted, predicted_std : dict response -> float, or None
        GP mean and standard deviation of the mean at ``solution``.
    inversion : InversionResult or None
        :func:`doe_straw.inversion.invert` on the final GP means: ``roots`` (one factor),
        ``level_set`` (fewer targets than factors), ``unique``, ``rule``, ``explanation``.
    converged : bool
        True when the target was located within the tolerance.
    stop_reason : str
        One sentence: why the design stopped.
    tolerance : dict factor -> float
        Tolerance per factor, factor units.
    targets : dict response -> float
    models : dict response -> GaussianProcessSurrogate
        The final fits.
    acquisition, locate : str
        The acquisition and locate mode used (``"auto"`` resolved).
    confidence : float
    n_initial : int
        Runs of the initial design (given ones included).
    """

    runs: pd.DataFrame
    history: list
    solution: dict | None
    solution_half_width: dict | None
    predicted: dict | None
    predicted_std: dict | None
    inversion: Any
    converged: bool
    stop_reason: str
    tolerance: dict
    targets: dict
    models: dict = field(repr=False)
    acquisition: str = "straddle"
    locate: str = "level_set"
    confidence: float = 0.95
    n_initial: int = 0
    replicates: pd.DataFrame | None = field(default=None, repr=False)

    @property
    def n_runs(self) -> int:
        """Number of points run (given ones included); each may have several replicate runs."""
        return int(len(self.runs))

    @property
    def n_replicate_runs(self) -> int:
        """Number of runs made in all, replicates included (as many as ``n_runs`` without replicates)."""
        return int(len(self.replicates)) if self.replicates is not None else self.n_runs

    @property
    def n_adaptive(self) -> int:
        """Points added by the acquisition."""
        return int((self.runs["source"] == "adaptive").sum())

    @property
    def level_set(self) -> list | None:
        """Points (factor -> value) hitting the targets on the GP means, when not unique."""
        return None if self.inversion is None else self.inversion.level_set

    @property
    def roots(self) -> list | None:
        return None if self.inversion is None else self.inversion.roots

    @property
    def unique(self) -> bool | None:
        return None if self.inversion is None else self.inversion.unique

    @property
    def rule(self) -> str | None:
        return None if self.inversion is None else self.inversion.rule

    def history_frame(self) -> pd.DataFrame:
        """The history as a table: one row per fit, solution and half-width per factor."""
        rows = []
        for h in self.history:
            row = {"fit": h["fit"], "n_runs": h["n_runs"], "converged": h["converged"],
                   "located_solution": h["located_solution"], "located_level_set": h["located_level_set"]}
            for name in self.tolerance:
                row[name] = (h["solution"] or {}).get(name, math.nan)
                row[f"{name}_half_width"] = (h["solution_half_width"] or {}).get(name, math.nan)
            rows.append(row)
        return pd.DataFrame(rows)

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN -> None): the layout a campaign step stores under ``adaptive``."""
        runs = [{k: _json(v) for k, v in r.items()} for r in self.runs.to_dict(orient="records")]
        return {
            "method": "sequential Gaussian-process design",
            "acquisition": self.acquisition,
            "locate": self.locate,
            "confidence": self.confidence,
            "converged": bool(self.converged),
            "stop_reason": self.stop_reason,
            "n_runs": self.n_runs,
            "n_initial": int(self.n_initial),
            "n_adaptive": self.n_adaptive,
            "tolerance": {k: _json(v) for k, v in self.tolerance.items()},
            "targets": {k: _json(v) for k, v in self.targets.items()},
            "solution": None if self.solution is None else {k: _json(v) for k, v in self.solution.items()},
            "solution_half_width": (None if self.solution_half_width is None
                                    else {k: _json(v) for k, v in self.solution_half_width.items()}),
            "predicted": None if self.predicted is None else {k: _json(v) for k, v in self.predicted.items()},
            "predicted_std": (None if self.predicted_std is None
                              else {k: _json(v) for k, v in self.predicted_std.items()}),
            "inversion": None if self.inversion is None else self.inversion.to_dict(),
            "runs": runs,
            "n_replicate_runs": self.n_replicate_runs,
            "replicates": ([] if self.replicates is None else
                           [{k: _json(v) for k, v in r.items()} for r in self.replicates.to_dict(orient="records")]),
            "history": [_json(h) for h in self.history],
        }


def _json(v):
    if isinstance(v, Mapping):
        return {str(k): _json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


# --- the GP posterior in coded units ------------------------------------------------------------
#: longest correlation length of the default kernel, coded units (the region is 2 wide)
MAX_LENGTH_SCALE_CODED = 3.0
#: optimiser restarts of each GP fit unless gp_options says otherwise
DEFAULT_RESTARTS = 2


def adaptive_kernel(n_factors: int):
    """Default prior of :func:`adaptive_design`: ``C * Matern(nu=5/2, ARD) + White`` on coded inputs.

    Two deliberate differences from :func:`surrogates.gp.default_kernel` (``C * RBF + White``,
    length scales up to 1e3), both because the stopping rule trusts the GP's standard
    deviation:

    * Matern 5/2 instead of the squared exponential: twice-differentiable but not infinitely
      smooth sample paths, the usual choice for sequential design (Snoek, Larochelle & Adams
      2012, "Practical Bayesian optimization of machine learning algorithms"); the squared
      exponential interpolates a few runs with an unrealistically small uncertainty;
    * length scales at most :data:`MAX_LENGTH_SCALE_CODED` (1.5 region widths): with a
      length scale much longer than the region, a GP fitted to a handful of runs degenerates
      into a low-order polynomial and is confidently wrong between the runs (on a curved
      angle-of-repose surface it claimed its level set within half a tolerance when it was
      three tolerances off).

    Signal variance in (1e-3, 1e3) (y is normalised), white noise in (1e-10, 10).
    """
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    return ConstantKernel(1.0, (1e-3, 1e3)) * Matern(
        length_scale=np.ones(n_factors), length_scale_bounds=(1e-2, MAX_LENGTH_SCALE_CODED), nu=2.5
    ) + WhiteKernel(noise_level=1e-2, noise_level_bounds=(1e-10, 1e1))


def _white_noise_level(kernel) -> float:
    """Sum of the WhiteKernel noise levels in a (sum of) kernel(s); 0 if none."""
    from sklearn.gaussian_process.kernels import Sum, WhiteKernel

    if isinstance(kernel, WhiteKernel):
        return float(kernel.noise_level)
    if isinstance(kernel, Sum):
        return _white_noise_level(kernel.k1) + _white_noise_level(kernel.k2)
    return 0.0


def _loo_inflation(gpr) -> float:
    """Factor >= 1 on the GP standard deviation from its leave-one-out residuals.

    The closed-form leave-one-out predictions of a GP (Rasmussen & Williams 2006, sec. 5.4.2)
    give residuals ``e_i = [K^-1 y]_i / [K^-1]_ii`` with variances ``1 / [K^-1]_ii``; if the
    standardised residuals are larger than 1 on average the GP is overconfident, and its
    standard deviation is scaled up by their root mean square.
    """
    Z = gpr.X_train_
    if Z.shape[0] < 3:
        return 1.0
    K = gpr.kernel_(Z) + np.eye(Z.shape[0]) * gpr.alpha
    try:
        Kinv = np.linalg.inv(K)
    except np.linalg.LinAlgError:
        return 1.0
    d = np.diag(Kinv)
    if np.any(d <= 0):
        return 1.0
    r = (Kinv @ np.asarray(gpr.y_train_, float).ravel()) / d
    return float(max(1.0, np.sqrt(np.mean(r ** 2 * d))))


class _Posterior:
    """Mean, latent standard deviation and mean gradient of a fitted GP on coded inputs."""

    def __init__(self, gpr, Z: np.ndarray, y: np.ndarray):
        self.gpr = gpr
        self.Z = np.asarray(Z, float)
        self.y = np.asarray(y, float)
        scale = float(np.atleast_1d(getattr(gpr, "_y_train_std", 1.0))[0]) if gpr.normalize_y else 1.0
        self.noise_var = _white_noise_level(gpr.kernel_) * scale ** 2
        self.inflation = _loo_inflation(gpr)

    @property
    def noise_sd(self) -> float:
        return math.sqrt(max(self.noise_var, 0.0))

    def mean_std(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, s = self.gpr.predict(np.atleast_2d(Z), return_std=True)
        var = np.maximum(np.asarray(s, float).ravel() ** 2 - self.noise_var, 0.0)
        return np.asarray(m, float).ravel(), self.inflation * np.sqrt(var)

    def mean(self, Z: np.ndarray) -> np.ndarray:
        return np.asarray(self.gpr.predict(np.atleast_2d(Z)), float).ravel()

    def gradient(self, Z: np.ndarray) -> np.ndarray:
        """d mean / d z, shape (n, k), response units per coded unit (central differences)."""
        Z = np.atleast_2d(Z)
        n, k = Z.shape
        stack = np.concatenate([Z + _FD_STEP * e for e in np.eye(k)] + [Z - _FD_STEP * e for e in np.eye(k)])
        v = self.mean(stack).reshape(2 * k, n)
        return ((v[:k] - v[k:]) / (2 * _FD_STEP)).T

    def believer(self, z_new: np.ndarray) -> "_Posterior":
        """The GP with one more run at ``z_new`` returning its predicted mean (hyperparameters fixed)."""
        from sklearn.gaussian_process import GaussianProcessRegressor

        Z = np.vstack([self.Z, np.atleast_2d(z_new)])
        y = np.concatenate([self.y, self.mean(z_new)])
        gpr = GaussianProcessRegressor(kernel=self.gpr.kernel_, alpha=self.gpr.alpha, optimizer=None,
                                       normalize_y=self.gpr.normalize_y)
        gpr.fit(Z, y)
        return _Posterior(gpr, Z, y)


# --- argument checks ----------------------------------------------------------------------------
def _bad(name: str, constraint: str, value) -> ConfigError:
    return ConfigError(f"The {name!r} parameter of {_FUNC} must be {constraint}. Got {value!r} instead.")


def _check_space(space) -> FactorSpace:
    if isinstance(space, FactorSpace):
        return space
    try:
        return FactorSpace(space)
    except (ConfigError, TypeError):
        raise _bad("space", "a FactorSpace (or a list of factors)", space) from None


def _real(value) -> bool:
    return (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
            and math.isfinite(float(value)))


def _check_targets(targets) -> dict[str, float]:
    if not isinstance(targets, Mapping) or not targets:
        raise _bad("targets", "a non-empty dict response -> target value", targets)
    out = {}
    for r, v in targets.items():
        if not isinstance(r, str) or not _real(v):
            raise _bad("targets", "a non-empty dict of response name (str) -> finite number", targets)
        out[r] = float(v)
    return out


def _check_tolerance(tolerance, space: FactorSpace) -> dict[str, float]:
    constraint = (f"a number > 0 (factor units, used for every factor) or a dict with a number > 0 "
                  f"for each factor {space.names}")
    if isinstance(tolerance, Mapping):
        if set(tolerance) != set(space.names) or not all(_real(v) and v > 0 for v in tolerance.values()):
            raise _bad("tolerance", constraint, tolerance)
        return {n: float(tolerance[n]) for n in space.names}
    if not _real(tolerance) or tolerance <= 0:
        raise _bad("tolerance", constraint, tolerance)
    return {n: float(tolerance) for n in space.names}


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < low:
        raise _bad(name, f"an int >= {low}", value)
    return int(value)


def _check_seed(seed) -> np.random.Generator:
    if seed is None or isinstance(seed, np.random.Generator):
        return np.random.default_rng(seed)
    if isinstance(seed, numbers.Integral) and not isinstance(seed, (bool, np.bool_)) and seed >= 0:
        return np.random.default_rng(int(seed))
    raise _bad("seed", "None, an int >= 0 or a numpy.random.Generator", seed)


def _default_initial(space: FactorSpace, rng: np.random.Generator) -> np.ndarray:
    """Coded initial design: 3 levels for one factor, the 2^k corners and the centre for
    k <= 3, else a Latin hypercube of 2k + 2 points."""
    k = space.k
    if k == 1:
        return np.array([[-1.0], [0.0], [1.0]])
    if k <= 3:
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * k, indexing="ij")).reshape(k, -1).T
        return np.vstack([corners, np.zeros((1, k))])
    from doe_straw.designs import latin_hypercube

    table = latin_hypercube(space, 2 * k + 2, seed=rng, criterion="maximin")
    return table[space.coded_names].to_numpy(float)


def _initial(initial_design, space: FactorSpace, responses: list[str], rng) -> tuple[np.ndarray, pd.DataFrame | None]:
    """(coded points to run, table of given runs with responses or None)."""
    if initial_design is None:
        return _default_initial(space, rng), None
    if isinstance(initial_design, numbers.Integral) and not isinstance(initial_design, (bool, np.bool_)):
        n = int(initial_design)
        if n < 2:
            raise _bad("initial_design", "None, an int >= 2 or a DataFrame of factor values", initial_design)
        if space.k == 1:
            return np.linspace(-1.0, 1.0, n)[:, None], None
        from doe_straw.designs import latin_hypercube

        table = latin_hypercube(space, n, seed=rng, criterion="maximin")
        return table[space.coded_names].to_numpy(float), None
    if isinstance(initial_design, pd.DataFrame):
        missing = [n for n in space.names if n not in initial_design.columns]
        if missing:
            raise DataError(f"The initial_design table of {_FUNC} lacks factor column(s) {missing}; "
                            f"it has {list(map(str, initial_design.columns))}.")
        if len(initial_design) == 0:
            raise DataError(f"The initial_design table of {_FUNC} has no rows.")
        coded = space.to_coded(initial_design[space.names]).to_numpy(float)
        if not np.all(np.isfinite(coded)):
            raise DataError(f"The initial_design table of {_FUNC} holds non-finite factor values.")
        outside = ~space.contains(initial_design[space.names])
        if outside.any():
            rows = [int(i) for i in np.nonzero(outside)[0][:5]]
            raise DataError(f"The initial_design table of {_FUNC} has point(s) outside the factor region "
                            f"({', '.join(f'{f.name} in [{f.low:g}, {f.high:g}]' for f in space)}) in row(s) {rows}.")
        have = [r for r in responses if r in initial_design.columns]
        if have and len(have) < len(responses):
            raise DataError(f"The initial_design table of {_FUNC} holds responses {have} but not "
                            f"{[r for r in responses if r not in have]}; give all target responses "
                            f"(runs already made) or none (points to run).")
        if have:
            return np.empty((0, space.k)), initial_design.reset_index(drop=True)
        return coded, None
    raise _bad("initial_design", "None, an int >= 2 or a DataFrame of factor values", initial_design)


def _run(evaluate: Callable, space: FactorSpace, Z: np.ndarray, responses: list[str]
         ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Call ``evaluate`` on coded points.

    Returns
    -------
    per_point : DataFrame
        One row per point: the factor columns (actual units), each response as the mean of
        its finite replicate values (NaN when none is finite) and ``n_replicates``.
    replicates : DataFrame
        One row per run: ``point`` (row of the point in this call, 0-based), the factor
        columns and the responses as returned.
    """
    points = space.to_actual(pd.DataFrame(np.atleast_2d(Z), columns=space.names))
    n = len(points)
    out = evaluate(points.copy())
    if not isinstance(out, pd.DataFrame):
        raise DataError(f"evaluate(points) must return a pandas DataFrame of responses; "
                        f"got {type(out).__name__}.")
    missing = [r for r in responses if r not in out.columns]
    if missing:
        raise DataError(f"evaluate(points) returned no column(s) {missing}; it returned "
                        f"{list(map(str, out.columns))}.")
    out = out.reset_index(drop=True).drop(columns=[c for c in space.names if c in out.columns])
    if REPLICATE_COLUMN in out.columns:
        col = pd.to_numeric(out[REPLICATE_COLUMN], errors="coerce").to_numpy(float)
        ok = np.isfinite(col) & (col == np.round(col)) & (col >= 0) & (col < n)
        if not ok.all() or set(col.astype(int)) != set(range(n)):
            shown = list(out[REPLICATE_COLUMN])[:10]
            raise DataError(f"evaluate(points) returned a {REPLICATE_COLUMN!r} column {shown}"
                            f"{' ...' if len(out) > 10 else ''}; it must hold, for each run, the row (0 to {n - 1}) "
                            f"of its point in `points`, every point at least once (several rows of one point are "
                            f"its replicate runs).")
        point = col.astype(int)
    else:
        if len(out) != n:
            raise DataError(f"evaluate(points) returned {len(out)} row(s) for {n} point(s); it must return "
                            f"one row per point, in order, or one row per run with a {REPLICATE_COLUMN!r} column "
                            f"(the row of its point in `points`) for replicate runs.")
        point = np.arange(n)
    for r in responses:
        try:
            out[r] = pd.to_numeric(out[r], errors="raise").astype(float)
        except (TypeError, ValueError):
            raise DataError(f"evaluate(points) returned non-numeric values of {r!r}.") from None
    reps = pd.concat([pd.DataFrame({REPLICATE_COLUMN: point}),
                      points.iloc[point].reset_index(drop=True),
                      out[responses].reset_index(drop=True)], axis=1)
    means = reps.groupby(REPLICATE_COLUMN)[responses].mean().reindex(range(n))   # mean() skips NaN
    per_point = pd.concat([points.reset_index(drop=True), means.reset_index(drop=True)], axis=1)
    per_point["n_replicates"] = np.bincount(point, minlength=n).astype(int)
    return per_point, reps


# --- the algorithm --------------------------------------------------------------------------------
class _State:
    """Everything computed from one set of fits."""

    def __init__(self):
        self.solution = None          # dict factor -> value
        self.z_solution = None        # coded (k,)
        self.inversion = None
        self.half_width_u = None      # (k,) tolerance units
        self.predicted = None
        self.predicted_std = None
        self.located_level_set = None
        self.reachable_somewhere = True


def _candidates(space: FactorSpace, rng: np.random.Generator) -> np.ndarray:
    k = space.k
    if k == 1:
        return np.linspace(-1.0, 1.0, 401)[:, None]
    if k == 2:
        g = np.linspace(-1.0, 1.0, 41)
        return np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    from scipy.stats import qmc

    pts = 2.0 * qmc.Sobol(k, scramble=True, seed=rng).random(2048) - 1.0
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * min(k, 10), indexing="ij")).reshape(min(k, 10), -1).T
    if k > 10:
        corners = np.hstack([corners, np.zeros((corners.shape[0], k - 10))])
    return np.vstack([pts, corners, np.zeros((1, k))])


def _scores(posts: list[_Posterior], t: np.ndarray, tau: np.ndarray, zq: float, Z: np.ndarray):
    """Straddle scores per response ``a_r = zq s_r - |d_r|`` and ``zq s_r``, both of shape (n, m),
    tolerance units."""
    a = np.empty((Z.shape[0], len(posts)))
    zs = np.empty((Z.shape[0], len(posts)))
    for j, (post, tr) in enumerate(zip(posts, t)):
        m, s = post.mean_std(Z)
        g = np.linalg.norm(post.gradient(Z) * tau, axis=1)
        # floor: 1e-3 of the typical gradient (the response range over the region's diagonal),
        # so that a flat stretch of the mean far from the runs gives a large, not an infinite, score
        typical = float(np.ptp(post.y)) / float(np.linalg.norm(2.0 / tau)) if post.y.size > 1 else 0.0
        g = np.maximum(g, max(1e-3 * typical, 1e-300))
        zs[:, j] = zq * s / g
        a[:, j] = zs[:, j] - np.abs(m - tr) / g
    return a, zs


def _solution_half_width(posts, z_star, tau, zq, weights) -> tuple[np.ndarray, dict, dict]:
    """Delta-method half-width of the solution per factor (tolerance units); predicted mean and sd."""
    k = z_star.size
    J = np.empty((len(posts), k))
    sig = np.empty(len(posts))
    mean = np.empty(len(posts))
    for j, post in enumerate(posts):
        m, s = post.mean_std(z_star[None, :])
        mean[j], sig[j] = m[0], s[0]
        J[j] = post.gradient(z_star[None, :])[0] * tau     # d m / d u
    S = np.diag(sig ** 2)
    try:
        if len(posts) >= k:
            W = np.diag(weights)
            A = np.linalg.solve(J.T @ W @ J, J.T @ W)
        else:
            A = J.T @ np.linalg.inv(J @ J.T)
        cov = A @ S @ A.T
        hw = zq * np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        hw = np.full(k, np.inf)
    if not np.all(np.isfinite(hw)):
        hw = np.full(k, np.inf)
    return hw, mean, sig


def adaptive_design(evaluate: Callable[[pd.DataFrame], pd.DataFrame], space, targets: Mapping[str, float],
                    initial_design=None, tolerance=None, max_runs: int = 20, seed=None, acquisition: str = "auto",
                    *, batch_size: int = 1, locate: str = "auto", confidence: float = 0.95,
                    spread: Mapping[str, float] | None = None, rule: str = "closest_to_centre",
                    reference: Mapping[str, float] | None = None, gp_options: Mapping | None = None,
                    log: Callable[[str], None] | None = None) -> AdaptiveResult:
    """Sequential Gaussian-process design: add runs where they best locate the targets.

    See the module docstring for the acquisition and the stopping rule.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(points)`` runs the simulations: ``points`` is a DataFrame with one column
        per factor (actual units), one row per point; it returns a DataFrame holding at least
        a column per target response (NaN for a run that failed: it is kept in ``runs`` and
        left out of the fits), either with one row per point, in order, or with one row per
        run and a ``point`` column (the row, 0-based, of the run's point in ``points``; every
        point at least once) when it runs replicates: each replicate is then a run of its own
        in the fits (module docstring, *Failed runs, replicates and noise*).
    space : FactorSpace
        The factors and their ranges; every run lies inside.
    targets : dict response -> float
        Measured values the responses must reproduce.
    initial_design : None, int or DataFrame, optional
        None: 3 levels (low, centre, high) for one factor; the 2^k corners and the centre for
        2-3 factors; a maximin Latin hypercube of 2k + 2 points beyond.  An int n: n evenly
        spaced levels for one factor, a Latin hypercube of n points otherwise.  A DataFrame of
        factor values (actual units): those points; if it also holds every target response,
        they are runs already made and are not run again (resuming).
    tolerance : float or dict factor -> float
        How precisely the target must be located, factor units (one number for every factor,
        or one per factor).  Required.
    max_runs : int, default 20
        Largest number of points in all (initial and given ones included); with replicates
        each point is several runs.
    seed : None, int or numpy.random.Generator
        Seeds the GP optimiser restarts, Latin hypercubes and (for 3+ factors) the candidate
        set; the same seed and the same responses give the same runs.
    acquisition : {"auto", "straddle", "solution"}
        Where to add runs (module docstring).
    batch_size : int, default 1
        Runs added per fit (for parallel workers), filled by the kriging-believer rule.
    locate : {"auto", "solution", "level_set"}
        What must be located within the tolerance: the solution only, or also the whole
        target contour inside the region (every root, the whole level-set curve).  ``auto``:
        ``level_set`` for one target, ``solution`` for several.
    confidence : float in (0, 1), default 0.95
        Confidence of the half-widths compared with the tolerance.
    spread, rule, reference
        As for :func:`doe_straw.inversion.invert` (weights of several targets; how one point
        is picked among several roots or on a level set).
    gp_options : dict, optional
        Arguments of :class:`surrogates.GaussianProcessSurrogate` (``kernel``,
        ``n_restarts_optimizer``, ``alpha``, ``normalize_y``).  Defaults: ``kernel`` =
        :func:`adaptive_kernel`, ``n_restarts_optimizer`` = :data:`DEFAULT_RESTARTS`;
        ``random_state`` comes from ``seed``.
    log : callable, optional
        Receives one line of text per fit.

    Returns
    -------
    AdaptiveResult

    Raises
    ------
    ConfigError
        A bad argument (the message names it and what is accepted).
    DataError
        ``evaluate`` returned something unusable (also a ``point`` column that does not name
        every point's row), or fewer than 2 points gave a finite value of a target response
        when the budget is spent.
    """
    from surrogates import GaussianProcessSurrogate

    from doe_straw.inversion import RULES, invert

    space = _check_space(space)
    if not callable(evaluate):
        raise _bad("evaluate", "a callable evaluate(points_df) -> DataFrame of responses", evaluate)
    targets = _check_targets(targets)
    if tolerance is None:
        raise _bad("tolerance", f"a number > 0 or a dict factor -> number > 0 for {space.names}", tolerance)
    tol = _check_tolerance(tolerance, space)
    max_runs = _check_int("max_runs", max_runs, 2)
    batch_size = _check_int("batch_size", batch_size, 1)
    rng = _check_seed(seed)
    if acquisition not in ACQUISITIONS:
        raise _bad("acquisition", f"one of {list(ACQUISITIONS)}", acquisition)
    if locate not in LOCATE_MODES:
        raise _bad("locate", f"one of {list(LOCATE_MODES)}", locate)
    if not _real(confidence) or not 0.0 < confidence < 1.0:
        raise _bad("confidence", "a float in (0, 1)", confidence)
    if rule not in RULES:
        raise _bad("rule", f"one of {list(RULES)}", rule)
    gp_options = dict(gp_options or {})
    if "random_state" in gp_options or "factor_names" in gp_options or "factor_ranges" in gp_options:
        raise _bad("gp_options", "a dict of GaussianProcessSurrogate arguments other than random_state, "
                   "factor_names and factor_ranges (set by adaptive_design)", gp_options)
    gp_kw = {"kernel": adaptive_kernel(space.k), "n_restarts_optimizer": DEFAULT_RESTARTS, **gp_options}
    responses = list(targets)
    if spread is not None:
        if not isinstance(spread, Mapping) or set(spread) - set(responses) or not all(
                _real(v) and v > 0 for v in spread.values()):
            raise _bad("spread", f"None or a dict response -> sd > 0 for responses among {responses}", spread)
    weights = np.array([1.0 / float((spread or {}).get(r, 1.0)) ** 2 for r in responses])
    acq = acquisition if acquisition != "auto" else ("straddle" if len(responses) == 1 else "solution")
    loc = locate if locate != "auto" else ("level_set" if len(responses) == 1 else "solution")
    zq = float(stats.norm.ppf(0.5 + confidence / 2.0))
    tau = np.array([tol[n] / f.half_range for n, f in zip(space.names, space)])
    t = np.array([targets[r] for r in responses])

    Z0, given = _initial(initial_design, space, responses, rng)
    n_first = Z0.shape[0] + (0 if given is None else len(given))
    if n_first > max_runs:
        raise _bad("max_runs", f"an int >= the {n_first} runs of the initial design", max_runs)
    gp_seed = int(rng.integers(0, 2**31 - 1))
    cand = _candidates(space, rng)

    frames: list[pd.DataFrame] = []
    rep_frames: list[pd.DataFrame] = []
    if given is not None:
        g = given.copy().reset_index(drop=True)
        g.insert(0, "source", "given")
        g.insert(0, "batch", 0)
        g["n_replicates"] = 1
        frames.append(g)
        rep_frames.append(_numbered(given.reset_index(drop=True).assign(
            **{REPLICATE_COLUMN: np.arange(len(given))})[[REPLICATE_COLUMN] + space.names + responses], 1))
    if Z0.shape[0]:
        f0, r0 = _run(evaluate, space, Z0, responses)
        f0.insert(0, "source", "initial")
        f0.insert(0, "batch", 0)
        frames.append(f0)
        rep_frames.append(_numbered(r0, sum(len(f) for f in frames[:-1]) + 1))
    runs = pd.concat(frames, ignore_index=True)
    runs["acquisition"] = np.nan
    reps = pd.concat(rep_frames, ignore_index=True)
    n_initial = len(runs)

    history: list[dict] = []
    unreachable_fits = 0
    prev_solution: dict | None = None
    batch = 0
    state = _State()
    models: dict = {}
    while True:
        # -- fit ---------------------------------------------------------------------------
        Zall = space.to_coded(runs[space.names]).to_numpy(float)
        # the GP is fitted to every replicate run, not to the means of the points: its white
        # noise then is the scatter of one run (pure error where a point has replicates), and
        # the standard deviation of its mean shrinks where more runs were made
        Zrep = space.to_coded(reps[space.names]).to_numpy(float)
        posts = []
        models = {}
        for r in responses:
            n_points_ok = int(np.isfinite(runs[r].to_numpy(float)).sum())
            if n_points_ok < 2:
                if len(runs) >= max_runs:
                    raise DataError(f"{_FUNC}: only {n_points_ok} of {len(runs)} points gave a finite {r!r}; "
                                    f"a Gaussian process needs at least 2. Fix the failing runs.")
                posts = None
                break
            y_rep = reps[r].to_numpy(float)
            ok = np.isfinite(y_rep)
            model = GaussianProcessSurrogate(random_state=gp_seed, factor_names=space.names,
                                             factor_ranges=space.bounds, **gp_kw)
            with warnings.catch_warnings():
                # few runs: the hyperparameter optimiser often ends on a bound; that is expected
                warnings.simplefilter("ignore")
                model.fit(reps.loc[ok, space.names], y_rep[ok])
            models[r] = model
            posts.append(_Posterior(model.estimator_, Zrep[ok], y_rep[ok]))
        if posts is None:  # too many failed runs so far: more points, spread at random
            Znew = rng.uniform(-1.0, 1.0, size=(max(1, min(batch_size, max_runs - len(runs))), space.k))
            batch += 1
            runs, reps = _append(runs, reps, _run(evaluate, space, Znew, responses), batch, [np.nan] * len(Znew))
            continue

        # -- analyse -----------------------------------------------------------------------
        state = _State()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                inv = invert(models, space, targets, spread=spread, rule=rule, reference=reference)
        except InversionError:
            inv = None
        extra = []
        if inv is not None:
            state.inversion = inv
            state.solution = dict(inv.solution)
            state.z_solution = space.to_coded(np.array([[inv.solution[n] for n in space.names]]))[0]
            hw, mean, sig = _solution_half_width(posts, state.z_solution, tau, zq, weights)
            state.half_width_u = hw
            state.predicted = dict(zip(responses, map(float, mean)))
            state.predicted_std = dict(zip(responses, map(float, sig)))
            extra.append(state.z_solution[None, :])
            pts = inv.level_set or ([{space.names[0]: r} for r in inv.roots] if inv.roots else [])
            if pts:
                extra.append(space.to_coded(pd.DataFrame(pts)[space.names]).to_numpy(float))
        Zc = np.vstack([cand] + extra)
        a_r, zs = _scores(posts, t, tau, zq, Zc)
        plausible = a_r >= 0.0                      # (n, m): where the contour of each target may pass
        # every target must be reachable somewhere; the contours are located where they may pass
        state.reachable_somewhere = bool(plausible.any(axis=0).all())
        if plausible.any():
            state.located_level_set = float(np.max(np.where(plausible, zs, -np.inf)))
        a = a_r.max(axis=1)

        change = None
        if state.solution is not None and prev_solution is not None:
            change = {n: abs(state.solution[n] - prev_solution[n]) for n in space.names}
        located_solution = None if state.half_width_u is None else float(np.max(state.half_width_u))
        ok_solution = located_solution is not None and located_solution <= 1.0
        ok_change = change is not None and all(change[n] <= tol[n] for n in space.names)
        ok_level = loc != "level_set" or (state.located_level_set is not None and state.located_level_set <= 1.0)
        converged = ok_solution and ok_change and ok_level
        entry = {
            "fit": len(history) + 1, "n_runs": len(runs), "n_replicate_runs": len(reps),
            "solution": state.solution,
            "solution_half_width": (None if state.half_width_u is None else
                                    {n: float(h * tol[n]) for n, h in zip(space.names, state.half_width_u)}),
            "solution_change": change,
            "located_solution": located_solution,
            "located_level_set": state.located_level_set,
            "predicted": state.predicted, "predicted_std": state.predicted_std,
            "noise_sd": {r: p.noise_sd for r, p in zip(responses, posts)},
            "kernel": {r: m.kernel_ for r, m in models.items()},
            "converged": bool(converged), "next": [],
        }
        history.append(entry)
        if log is not None:
            shown = ("no point reaches the targets" if state.solution is None else
                     ", ".join(f"{n} = {v:.6g} ± {entry['solution_half_width'][n]:.3g}"
                               for n, v in state.solution.items()))
            log(f"fit {entry['fit']}: {len(runs)} runs: {shown}")

        # -- stop? -------------------------------------------------------------------------
        if converged:
            reason = (f"the target is located within the tolerance after {len(runs)} runs: solution half-width "
                      f"{located_solution:.2f} tolerance(s) at {confidence:.0%} confidence, moved "
                      f"{max(change[n] / tol[n] for n in space.names):.2f} tolerance(s) since the previous fit")
            if loc == "level_set":
                reason += (f", the whole target contour inside the region located within "
                           f"{state.located_level_set:.2f} tolerance(s)")
            break
        unreachable_fits = 0 if state.reachable_somewhere else unreachable_fits + 1
        if unreachable_fits >= _UNREACHABLE_FITS:
            reason = (f"a target is out of reach inside the region at {confidence:.0%} confidence: "
                      f"{_UNREACHABLE_FITS} fits in a row, the last after {len(runs)} runs, were sure the "
                      f"response does not reach it anywhere (each followed by a run where it came closest)")
            break
        if len(runs) >= max_runs:
            why = []
            if state.solution is None:
                why.append("no point of the GP means reaches the targets")
            else:
                if not ok_solution:
                    why.append(f"solution half-width {located_solution:.2f} tolerance(s)")
                if not ok_change:
                    why.append("the solution still moves" if change is not None else "only one fit")
                if not ok_level:
                    why.append(f"target contour located within {state.located_level_set:.2f} tolerance(s)")
            reason = f"max_runs = {max_runs} reached before the target was located ({'; '.join(why)})"
            break
        prev_solution = state.solution

        # -- next batch ----------------------------------------------------------------------
        q = min(batch_size, max_runs - len(runs))
        picks, scores = [], []
        cur = list(posts)
        taken = Zall.copy()
        failed = ~np.all(np.isfinite(runs[responses].to_numpy(float)), axis=1)
        allowed = np.ones(Zc.shape[0], bool)
        if failed.any():
            d_failed = np.max(np.abs(Zc[:, None, :] - Zall[failed][None, :, :]), axis=2)
            allowed = np.min(d_failed, axis=1) > _FAILED_DISTANCE_CODED
        for i in range(q):
            a_i = _scores(cur, t, tau, zq, Zc)[0].max(axis=1) if i else a
            far = allowed & (np.min(np.max(np.abs(Zc[:, None, :] - taken[None, :, :]), axis=2), axis=1)
                             > _MIN_DISTANCE_CODED)
            z_pick = None
            if acq == "solution" and i == 0 and state.z_solution is not None:
                d = np.max(np.abs(taken - state.z_solution[None, :]), axis=1)
                d_f = (np.max(np.abs(Zall[failed] - state.z_solution[None, :]), axis=1) if failed.any()
                       else np.array([np.inf]))
                if np.min(d) > _MIN_DISTANCE_CODED and np.min(d_f) > _FAILED_DISTANCE_CODED:
                    z_pick, s_pick = state.z_solution, float(np.max(state.half_width_u))
            if z_pick is None:
                if not far.any():
                    break
                j = int(np.argmax(np.where(far, a_i, -np.inf)))
                z_pick, s_pick = Zc[j], float(a_i[j])
            picks.append(np.array(z_pick, float))
            scores.append(s_pick)
            taken = np.vstack([taken, z_pick[None, :]])
            if i + 1 < q:
                cur = [p.believer(z_pick) for p in cur]
        if not picks:
            reason = (f"no new point is left to run: every candidate lies within {_MIN_DISTANCE_CODED:g} coded "
                      f"units of a run already made ({len(runs)} runs)")
            break
        Znew = np.array(picks)
        entry["next"] = [dict(zip(space.names, map(float, row)))
                         for row in space.to_actual(Znew)]
        batch += 1
        runs, reps = _append(runs, reps, _run(evaluate, space, Znew, responses), batch, scores)

    if state.solution is None or not converged:
        converged = False
    return AdaptiveResult(
        runs=runs.reset_index(drop=True).assign(run=lambda d: np.arange(1, len(d) + 1))[
            ["run"] + [c for c in runs.columns if c != "run"]],
        history=history,
        solution=state.solution,
        solution_half_width=(None if state.half_width_u is None else
                             {n: float(h * tol[n]) for n, h in zip(space.names, state.half_width_u)}),
        predicted=state.predicted, predicted_std=state.predicted_std, inversion=state.inversion,
        converged=bool(converged), stop_reason=reason, tolerance=tol, targets=targets, models=models,
        acquisition=acq, locate=loc, confidence=float(confidence), n_initial=n_initial,
        replicates=reps.reset_index(drop=True),
    )


def _numbered(reps: pd.DataFrame, first_run: int) -> pd.DataFrame:
    """Replicate rows of one ``evaluate`` call with ``run`` (the point's 1-based number in
    the design) in place of ``point`` (its row in that call)."""
    out = reps.copy()
    out.insert(0, "run", out.pop(REPLICATE_COLUMN).to_numpy(int) + int(first_run))
    return out


def _append(runs: pd.DataFrame, reps: pd.DataFrame, new: tuple[pd.DataFrame, pd.DataFrame], batch: int,
            scores) -> tuple[pd.DataFrame, pd.DataFrame]:
    per_point, new_reps = new
    per_point = per_point.copy()
    per_point.insert(0, "source", "adaptive")
    per_point.insert(0, "batch", batch)
    per_point["acquisition"] = np.asarray(scores, float)
    return (pd.concat([runs, per_point], ignore_index=True),
            pd.concat([reps, _numbered(new_reps, len(runs) + 1)], ignore_index=True))
