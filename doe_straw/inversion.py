"""Inversion: factor values inside the design region at which fitted surrogates hit targets.

Given fitted surrogates ``{response: model}`` (anything with ``predict(X)`` taking an array
of shape (n, k) in actual units, factor columns in the order of the :class:`FactorSpace`)
and measured targets ``{response: value}``, :func:`invert` finds where the models reproduce
the targets inside the design region ``low <= x <= high`` of every factor.  Three cases:

(a) **one factor, one target** -- every root in ``[low, high]`` is found (a dense scan for
    sign changes refined with :func:`scipy.optimize.brentq`; a root where the curve only
    touches the target is found by minimising ``|f - t|`` near the scan's local minima).
    One is picked by ``rule``; ``unique`` is True iff exactly one root exists;
(b) **as many targets as factors or more** -- one point minimising the weighted sum of squared
    misfits ``sum_r ((f_r(x) - t_r) / spread_r)^2`` (bounded least squares from several
    starts).  ``unique`` is True unless distinct points fit equally well (for example the
    two crossings of two curves), in which case they are listed in ``level_set``;
(c) **fewer targets than factors** -- the solution is a set (a curve for 2 factors and one
    target).  Points along it inside the region are returned in ``level_set`` and one is
    picked by ``rule``; ``unique`` is False.

Rules: ``"closest_to_centre"`` (default) takes the candidate with the smallest Euclidean
distance to the design centre in coded units; ``"closest_to_reference"`` takes the one
closest (coded units) to ``reference`` (factor -> actual value), for example the estimate
from the physical test.  In case (c) the picked point is refined by constrained
minimisation of that distance on the level set, so it is the exact closest point, not only
the closest of the traced ones.

A target that a response's model cannot reach anywhere in the region raises
:class:`~doe_straw.errors.InversionError`; its message states the reachable range (minimum
and maximum prediction over the region).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
from scipy import optimize

from doe_straw.errors import ConfigError, InversionError
from doe_straw.factors import FactorSpace

__all__ = ["InversionResult", "invert", "reachable_range", "RULES"]

RULES = ("closest_to_centre", "closest_to_reference")


@dataclass
class InversionResult:
    """Outcome of :func:`invert`.

    Attributes
    ----------
    solution : dict factor -> float
        The picked point, actual units.
    predicted : dict response -> float
        Model predictions at ``solution``.
    unique : bool
        True if the targets fix a single point in the region.
    rule : str
        Name of the rule that picked ``solution`` (``closest_to_centre``,
        ``closest_to_reference`` or ``least_squares``).
    explanation : str
        One sentence saying how ``solution`` was picked and among what.
    targets : dict response -> float
    misfit : float
        ``sum_r ((predicted_r - target_r) / spread_r)^2`` at ``solution`` (spread 1 if not given).
    roots : list of float or None
        Case (a): every root in the factor range, ascending, actual units.
    level_set : list of dict or None
        Points (factor -> value) that hit the targets, when the solution is not unique.
    reachable : dict response -> (min, max)
        Prediction range of each response over the region.
    solution_coded : dict factor -> float
    """

    solution: dict[str, float]
    predicted: dict[str, float]
    unique: bool
    rule: str
    explanation: str
    targets: dict[str, float]
    misfit: float
    roots: list[float] | None = None
    level_set: list[dict[str, float]] | None = None
    reachable: dict[str, tuple[float, float]] = field(default_factory=dict)
    solution_coded: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (floats, lists; NaN -> None). ``roots``/``level_set`` only when set."""
        out: dict[str, Any] = {
            "solution": {k: _num(v) for k, v in self.solution.items()},
            "solution_coded": {k: _num(v) for k, v in self.solution_coded.items()},
            "predicted": {k: _num(v) for k, v in self.predicted.items()},
            "targets": {k: _num(v) for k, v in self.targets.items()},
            "unique": bool(self.unique),
            "rule": self.rule,
            "explanation": self.explanation,
            "misfit": _num(self.misfit),
            "reachable": {k: [_num(lo), _num(hi)] for k, (lo, hi) in self.reachable.items()},
        }
        if self.roots is not None:
            out["roots"] = [_num(r) for r in self.roots]
        if self.level_set is not None:
            out["level_set"] = [{k: _num(v) for k, v in p.items()} for p in self.level_set]
        return out


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# --- the problem, in coded coordinates ------------------------------------------------------
class _Problem:
    """Residuals of all responses as functions of coded factor values z in [-1, 1]^k."""

    def __init__(self, surrogates: Mapping[str, Any], space: FactorSpace,
                 targets: Mapping[str, float], weights: Mapping[str, float]):
        self.space = space
        self.responses = list(targets)
        self.models = [surrogates[r] for r in self.responses]
        self.t = np.array([targets[r] for r in self.responses], dtype=float)
        self.w = np.array([weights[r] for r in self.responses], dtype=float)
        self.k = space.k
        self.m = len(self.responses)

    def actual(self, z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(np.asarray(z, dtype=float))
        return self.space.centre + z * self.space.half_ranges

    def predict(self, z: np.ndarray) -> np.ndarray:
        """Predictions, shape (n, m)."""
        x = self.actual(z)
        cols = []
        for r, model in zip(self.responses, self.models):
            y = np.asarray(model.predict(x), dtype=float).reshape(-1)
            if y.shape[0] != x.shape[0]:
                raise InversionError(
                    f"The model of {r!r} returned {y.shape[0]} predictions for {x.shape[0]} points."
                )
            cols.append(y)
        return np.column_stack(cols)

    def residuals(self, z: np.ndarray) -> np.ndarray:
        """Weighted residuals sqrt(w) (f - t), shape (n, m)."""
        return (self.predict(z) - self.t) * np.sqrt(self.w)

    def misfit(self, z: np.ndarray) -> np.ndarray:
        return np.sum(self.residuals(z) ** 2, axis=1)


def _cloud(k: int, n_target: int = 2500) -> np.ndarray:
    """Deterministic space-filling points in [-1, 1]^k (a grid for small k, else LHS + corners)."""
    per = int(math.floor(n_target ** (1.0 / k)))
    if per >= 5:
        axes = [np.linspace(-1.0, 1.0, per)] * k
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
    rng = np.random.default_rng(12345)
    pts = (rng.permuted(np.tile(np.arange(n_target), (k, 1)), axis=1).T + rng.random((n_target, k)))
    pts = 2.0 * pts / n_target - 1.0
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * k, indexing="ij")).reshape(k, -1).T
    return np.vstack([pts, corners[: 2 ** min(k, 10)], np.zeros((1, k))])


def _extreme(fn: Callable[[np.ndarray], np.ndarray], z0: np.ndarray, sign: float) -> float:
    """Refine min (sign=+1) or max (sign=-1) of a scalar field from z0 inside the box."""
    k = z0.size
    if k == 1:
        # bracket of one scan step around z0 is refined by the caller; here a bounded search
        res = optimize.minimize_scalar(lambda s: sign * float(fn(np.array([[s]]))[0]),
                                       bounds=(max(-1.0, z0[0] - 0.01), min(1.0, z0[0] + 0.01)),
                                       method="bounded", options={"xatol": 1e-12})
        return sign * float(res.fun)
    res = optimize.minimize(lambda z: sign * float(fn(z[None, :])[0]), z0, method="L-BFGS-B",
                            bounds=[(-1.0, 1.0)] * k)
    return sign * float(res.fun)


def _reachable(problem: _Problem, cloud: np.ndarray, pred_cloud: np.ndarray) -> list[tuple[float, float]]:
    out = []
    for j in range(problem.m):
        def f(z, j=j):
            return problem.predict(z)[:, j]
        col = pred_cloud[:, j]
        lo = min(float(col.min()), _extreme(f, cloud[int(np.argmin(col))], +1.0))
        hi = max(float(col.max()), _extreme(f, cloud[int(np.argmax(col))], -1.0))
        out.append((lo, hi))
    return out


def _region_text(space: FactorSpace) -> str:
    return ", ".join(f"{f.name} in [{f.low:g}, {f.high:g}]" for f in space)


def reachable_range(surrogate, space: FactorSpace, response: str = "y") -> tuple[float, float]:
    """(min, max) of one surrogate's prediction over the region of ``space``."""
    space = _check_space(space)
    problem = _Problem({response: surrogate}, space, {response: 0.0}, {response: 1.0})
    cloud = _cloud(space.k, 2001 if space.k == 1 else 2500)
    return _reachable(problem, cloud, problem.predict(cloud))[0]


# --- argument checks -------------------------------------------------------------------------
def _check_space(space) -> FactorSpace:
    if isinstance(space, FactorSpace):
        return space
    try:
        return FactorSpace(space)
    except (ConfigError, TypeError):
        raise ConfigError(
            f"The 'space' argument must be a FactorSpace (or a list of factors). Got {space!r} instead."
        ) from None


def _finite(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"The {what} must be a finite number. Got {value!r} instead.")
    return float(value)


def _check_args(surrogates, space, targets, spread, rule, n_level_set, reference):
    if not isinstance(surrogates, Mapping) or not surrogates:
        raise ConfigError(
            "The 'surrogates' argument must be a non-empty dict response -> fitted surrogate."
        )
    for r, s in surrogates.items():
        if not callable(getattr(s, "predict", None)):
            raise ConfigError(f"The surrogate for {r!r} has no predict() method. Got {s!r}.")
        names = getattr(s, "factor_names", None)
        if names is not None and list(names) != space.names:
            raise ConfigError(
                f"The surrogate for {r!r} was fitted on factors {list(names)}, "
                f"but the factor space has {space.names}."
            )
    if not isinstance(targets, Mapping) or not targets:
        raise ConfigError("The 'targets' argument must be a non-empty dict response -> value.")
    unknown = [r for r in targets if r not in surrogates]
    if unknown:
        raise ConfigError(
            f"Target(s) for {unknown} have no surrogate; the surrogates are for {list(surrogates)}."
        )
    no_target = [r for r in surrogates if r not in targets]
    if no_target:
        raise ConfigError(
            f"Surrogate(s) for {no_target} have no target; give a target for each response "
            f"or leave the surrogate out."
        )
    t = {r: _finite(v, f"target for {r!r}") for r, v in targets.items()}
    spread = {} if spread is None else spread
    if not isinstance(spread, Mapping):
        raise ConfigError(f"The 'spread' argument must be a dict response -> sd. Got {spread!r} instead.")
    bad = [r for r in spread if r not in targets]
    if bad:
        raise ConfigError(f"Spread given for {bad}, which have no target; targets: {list(targets)}.")
    w = {}
    for r in t:
        sd = _finite(spread.get(r, 1.0), f"spread of {r!r}")
        if sd <= 0:
            raise ConfigError(f"The spread of {r!r} must be > 0. Got {sd!r} instead.")
        w[r] = 1.0 / sd ** 2
    if rule not in RULES:
        raise ConfigError(f"The 'rule' argument must be one of {list(RULES)}. Got {rule!r} instead.")
    ref = np.zeros(space.k)
    if rule == "closest_to_reference":
        if not isinstance(reference, Mapping) or set(reference) != set(space.names):
            raise ConfigError(
                f"rule='closest_to_reference' needs 'reference' as a dict with a value for each "
                f"factor {space.names}. Got {reference!r} instead."
            )
        ref = np.array([
            space[n].to_coded(_finite(reference[n], f"reference value of {n!r}")) for n in space.names
        ], dtype=float)
    elif reference is not None:
        raise ConfigError("The 'reference' argument is used only with rule='closest_to_reference'.")
    if isinstance(n_level_set, bool) or not isinstance(n_level_set, numbers.Integral) or n_level_set < 5:
        raise ConfigError(f"The 'n_level_set' argument must be an integer >= 5. Got {n_level_set!r} instead.")
    return t, w, ref


# --- the solver ------------------------------------------------------------------------------
def invert(surrogates: Mapping[str, Any], space: FactorSpace, targets: Mapping[str, float],
           spread: Mapping[str, float] | None = None, rule: str = "closest_to_centre",
           n_level_set: int = 50, reference: Mapping[str, float] | None = None) -> InversionResult:
    """Factor values inside ``space`` at which the surrogates reproduce ``targets``.

    Parameters
    ----------
    surrogates : dict response -> fitted surrogate
        Each has ``predict(X)``, X of shape (n, k) in actual units, columns in the order of
        ``space.names``; returns shape (n,).
    space : FactorSpace
        The design region; solutions are searched in ``[low, high]`` of every factor.
    targets : dict response -> float
        Measured values, one per surrogate.
    spread : dict response -> float, optional
        Measurement standard deviation; the misfit of a response is weighted by
        ``1 / spread**2`` (default weight 1, i.e. plain squared misfit in response units).
    rule : {"closest_to_centre", "closest_to_reference"}
        How one point is picked among several roots or along a level set (coded distance).
    n_level_set : int >= 5
        Resolution of the level set: for 2 factors and one target, the number of grid
        values of each factor at which the other is solved (so up to about 2 * n_level_set
        points); otherwise the number of starts.
    reference : dict factor -> float, optional
        Reference point (actual units) for ``rule="closest_to_reference"``.

    Returns
    -------
    InversionResult

    Raises
    ------
    InversionError
        A target lies outside the range its model reaches inside the region; the message
        gives that range.
    ConfigError
        Bad arguments.
    """
    space = _check_space(space)
    t, w, ref = _check_args(surrogates, space, targets, spread, rule, n_level_set, reference)
    problem = _Problem(surrogates, space, t, w)

    cloud = _cloud(space.k, max(2001, 40 * n_level_set) if space.k == 1 else 2500)
    pred_cloud = problem.predict(cloud)
    if not np.all(np.isfinite(pred_cloud)):
        raise InversionError("A surrogate predicts non-finite values inside the region.")
    reach = _reachable(problem, cloud, pred_cloud)
    reach_d = dict(zip(problem.responses, reach))
    _check_reach(problem, reach, space)
    scales = np.array([max(hi - lo, 1e-12 * max(1.0, abs(tv))) for (lo, hi), tv in zip(reach, problem.t)])

    if space.k == 1 and problem.m == 1:
        z, roots_z, rule_name, expl = _case_one_root(problem, cloud[:, 0], pred_cloud[:, 0],
                                                    scales[0], rule, ref)
        roots = [float(space[0].to_actual(r)) for r in roots_z]
        unique = len(roots) == 1
        level = None if unique else [{space.names[0]: r} for r in roots]
        return _result(problem, z, unique, rule_name, expl, roots, level, reach_d)
    if problem.m >= space.k:
        z, alternatives, rule_name, expl = _case_least_squares(problem, cloud, pred_cloud, scales, rule, ref)
        unique = len(alternatives) <= 1
        level = None if unique else [_point(space, a) for a in alternatives]
        return _result(problem, z, unique, rule_name, expl, None, level, reach_d)
    z, pts, rule_name, expl, hit = _case_level_set(problem, cloud, pred_cloud, scales, rule, ref, n_level_set)
    if not hit:  # several targets that no single point hits together: least-squares compromise
        z, alternatives, rule_name, expl = _case_least_squares(problem, cloud, pred_cloud, scales, rule, ref)
        expl = "no point in the region hits all targets at once; " + expl
        return _result(problem, z, False, rule_name, expl, None,
                       [_point(space, a) for a in alternatives] or None, reach_d)
    return _result(problem, z, False, rule_name, expl, None, [_point(space, p) for p in pts], reach_d)


def _check_reach(problem: _Problem, reach, space: FactorSpace) -> None:
    msgs = []
    for r, tv, (lo, hi) in zip(problem.responses, problem.t, reach):
        slack = 1e-9 * max(hi - lo, abs(tv), 1e-300)
        if tv < lo - slack or tv > hi + slack:
            msgs.append(
                f"target {r}={tv:g} is out of reach inside the region ({_region_text(space)}): "
                f"the reachable range of {r!r} is [{lo:.6g}, {hi:.6g}]"
            )
    if msgs:
        raise InversionError("; ".join(msgs))


def _point(space: FactorSpace, z: np.ndarray) -> dict[str, float]:
    x = space.centre + np.asarray(z, dtype=float) * space.half_ranges
    return {n: float(v) for n, v in zip(space.names, x)}


def _result(problem, z, unique, rule_name, expl, roots, level, reach) -> InversionResult:
    z = np.clip(np.asarray(z, dtype=float), -1.0, 1.0)
    pred = problem.predict(z[None, :])[0]
    misfit = float(np.sum(problem.w * (pred - problem.t) ** 2))
    return InversionResult(
        solution=_point(problem.space, z),
        predicted={r: float(v) for r, v in zip(problem.responses, pred)},
        unique=bool(unique), rule=rule_name, explanation=expl,
        targets={r: float(v) for r, v in zip(problem.responses, problem.t)},
        misfit=misfit, roots=roots, level_set=level, reachable=reach,
        solution_coded={n: float(v) for n, v in zip(problem.space.names, z)},
    )


def _rule_words(rule: str) -> str:
    return "the design centre" if rule == "closest_to_centre" else "the reference point"


def _pick(cands: np.ndarray, ref: np.ndarray) -> int:
    d = np.linalg.norm(np.atleast_2d(cands) - ref, axis=1)
    return int(np.argmin(d))


# (a) one factor, one target ----------------------------------------------------------------
def _case_one_root(problem: _Problem, zs: np.ndarray, ys: np.ndarray, scale: float, rule: str,
                   ref: np.ndarray):
    t = problem.t[0]
    g = ys - t
    tol = 1e-10 * scale

    def gfun(s: float) -> float:
        return float(problem.predict(np.array([[s]]))[0, 0] - t)

    roots: list[float] = []
    n = zs.size
    for i in range(n):
        if abs(g[i]) <= tol:
            roots.append(float(zs[i]))
    for i in range(n - 1):
        if g[i] * g[i + 1] < 0 and abs(g[i]) > tol and abs(g[i + 1]) > tol:
            roots.append(optimize.brentq(gfun, zs[i], zs[i + 1], xtol=1e-14, rtol=4 * np.finfo(float).eps))
    # touching roots: a local minimum of |g| without a sign change around it
    a = np.abs(g)
    for i in range(1, n - 1):
        if a[i] <= a[i - 1] and a[i] <= a[i + 1] and a[i] > tol and g[i - 1] * g[i] > 0 and g[i] * g[i + 1] > 0:
            res = optimize.minimize_scalar(lambda s: abs(gfun(s)), bounds=(zs[i - 1], zs[i + 1]),
                                           method="bounded", options={"xatol": 1e-12})
            if abs(res.fun) <= 1e-8 * scale:
                roots.append(float(res.x))
    if not roots:  # continuity says a root exists; fall back to the closest approach
        i = int(np.argmin(a))
        lo, hi = zs[max(i - 1, 0)], zs[min(i + 1, n - 1)]
        res = optimize.minimize_scalar(lambda s: abs(gfun(s)), bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-12})
        if abs(res.fun) > 1e-6 * scale:
            raise InversionError(
                f"No root of {problem.responses[0]}={t:g} was found inside the region "
                f"({_region_text(problem.space)})."
            )
        roots.append(float(res.x))
    roots = sorted(roots)
    merged: list[float] = []
    for r in roots:
        if not merged or r - merged[-1] > 1e-7:
            merged.append(r)
    arr = np.array(merged)
    i = _pick(arr[:, None], ref)
    if len(merged) == 1:
        expl = f"the only root of {problem.responses[0]}={t:g} inside the factor range"
    else:
        expl = (f"{len(merged)} roots of {problem.responses[0]}={t:g} inside the factor range; took the "
                f"one closest to {_rule_words(rule)} in coded units")
    return np.array([arr[i]]), merged, rule, expl


# (b) least squares -----------------------------------------------------------------------------
def _starts(cloud: np.ndarray, values: np.ndarray, n: int, min_dist: float = 0.25) -> list[np.ndarray]:
    order = np.argsort(values)
    chosen: list[np.ndarray] = []
    for i in order:
        if all(np.linalg.norm(cloud[i] - c) > min_dist for c in chosen):
            chosen.append(cloud[i])
            if len(chosen) >= n:
                break
    return chosen


def _case_least_squares(problem: _Problem, cloud, pred_cloud, scales, rule, ref):
    k = problem.k
    f_cloud = np.sum(problem.w * (pred_cloud - problem.t) ** 2, axis=1)
    starts = _starts(cloud, f_cloud, 6) + [np.zeros(k)]
    found: list[tuple[float, np.ndarray]] = []
    for z0 in starts:
        res = optimize.least_squares(lambda z: problem.residuals(z[None, :])[0], z0,
                                     bounds=(-np.ones(k), np.ones(k)), xtol=1e-14, ftol=1e-14,
                                     gtol=1e-14, max_nfev=400 * k)
        found.append((float(2.0 * res.cost), np.clip(res.x, -1.0, 1.0)))
    f_scale = float(np.sum(problem.w * scales ** 2))
    best_f = min(f for f, _ in found)
    good = [z for f, z in found if f <= best_f + 1e-8 * f_scale]
    distinct: list[np.ndarray] = []
    for z in good:
        if all(np.linalg.norm(z - d) > 1e-4 for d in distinct):
            distinct.append(z)
    weighted = "weighted by 1/spread^2 " if np.any(problem.w != 1.0) else ""
    if len(distinct) == 1:
        expl = f"the point minimising the sum of squared misfits {weighted}over the region"
        return distinct[0], distinct, "least_squares", expl
    i = _pick(np.array(distinct), ref)
    expl = (f"{len(distinct)} distinct points fit equally well (sum of squared misfits {weighted}); "
            f"took the one closest to {_rule_words(rule)} in coded units")
    return distinct[i], distinct, rule, expl


# (c) level set -------------------------------------------------------------------------------
def _bisect_rows(fn: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                 glo: np.ndarray, n_iter: int = 60) -> np.ndarray:
    """Vectorised bisection of many brackets: fn maps (n,) bracket positions to (n,) values."""
    lo, hi, glo = lo.copy(), hi.copy(), glo.copy()
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        gm = fn(mid)
        left = np.sign(gm) == np.sign(glo)
        lo = np.where(left, mid, lo)
        glo = np.where(left, gm, glo)
        hi = np.where(left, hi, mid)
        if np.all(hi - lo < 1e-15):
            break
    return 0.5 * (lo + hi)


def _trace_2d(problem: _Problem, n: int) -> np.ndarray:
    """Points of the curve f(z) = t in [-1,1]^2: solve one coordinate on a grid of the other."""
    t = problem.t[0]
    grid = np.linspace(-1.0, 1.0, n)
    scan = np.linspace(-1.0, 1.0, 201)
    pts = []
    for axis in (0, 1):
        other = 1 - axis
        uu, vv = np.meshgrid(grid, scan, indexing="ij")
        z = np.empty((uu.size, 2))
        z[:, axis], z[:, other] = uu.ravel(), vv.ravel()
        g = (problem.predict(z)[:, 0] - t).reshape(uu.shape)
        exact = np.argwhere(g == 0.0)
        for i, j in exact:
            p = np.empty(2)
            p[axis], p[other] = grid[i], scan[j]
            pts.append(p)
        ii, jj = np.nonzero(g[:, :-1] * g[:, 1:] < 0)
        if ii.size:
            fixed = grid[ii]

            def fn(v, fixed=fixed, axis=axis, other=other):
                zz = np.empty((v.size, 2))
                zz[:, axis], zz[:, other] = fixed, v
                return problem.predict(zz)[:, 0] - t

            roots = _bisect_rows(fn, scan[jj], scan[jj + 1], g[ii, jj])
            for u, v in zip(fixed, roots):
                p = np.empty(2)
                p[axis], p[other] = u, v
                pts.append(p)
    return np.array(pts).reshape(-1, 2)


def _project(problem: _Problem, Z: np.ndarray, n_iter: int = 50) -> np.ndarray:
    """Batched minimum-norm Gauss-Newton steps onto {f(z) = t}, kept inside the box."""
    Z = np.clip(np.array(Z, dtype=float), -1.0, 1.0)
    n, k = Z.shape
    h = 1e-6
    for _ in range(n_iter):
        r = problem.residuals(Z)                                  # (n, m)
        stack = np.repeat(Z[:, None, :], k, axis=1) + h * np.eye(k)[None, :, :]
        rp = problem.residuals(stack.reshape(-1, k)).reshape(n, k, -1)
        J = np.transpose((rp - r[:, None, :]) / h, (0, 2, 1))    # (n, m, k)
        JJt = J @ np.transpose(J, (0, 2, 1)) + 1e-12 * np.eye(problem.m)[None]
        step = -np.einsum("nmk,nm->nk", J, np.linalg.solve(JJt, r[:, :, None])[:, :, 0])
        Z = np.clip(Z + step, -1.0, 1.0)
        if np.max(np.abs(step)) < 1e-13:
            break
    return Z


def _case_level_set(problem: _Problem, cloud, pred_cloud, scales, rule, ref, n):
    k, m = problem.k, problem.m
    res_tol = 1e-8 * scales * np.sqrt(problem.w)          # per-response hit tolerance (weighted)
    if k == 2 and m == 1:
        pts = _trace_2d(problem, n)
    else:
        f_cloud = np.sum(problem.w * (pred_cloud - problem.t) ** 2, axis=1)
        rng = np.random.default_rng(2024)
        starts = np.vstack([np.array(_starts(cloud, f_cloud, n, min_dist=0.05)),
                            rng.uniform(-1.0, 1.0, size=(n, k))])
        pts = _project(problem, starts)
    if pts.size:
        hit = np.all(np.abs(problem.residuals(pts)) <= res_tol, axis=1)
        pts = pts[hit]
    if pts.shape[0] == 0:
        return None, [], rule, "", False
    # distinct points, sorted by coordinates
    pts = pts[np.lexsort(pts.T[::-1])]
    keep = [pts[0]]
    for p in pts[1:]:
        if np.min(np.linalg.norm(np.array(keep) - p, axis=1)) > 1e-9:
            keep.append(p)
    pts = np.array(keep)
    i = _pick(pts, ref)
    z_best = pts[i]
    d_best = float(np.linalg.norm(z_best - ref))
    # refine: the exact closest point of the level set (constrained minimisation)
    cons = {"type": "eq", "fun": lambda z: problem.residuals(z[None, :])[0] / (scales * np.sqrt(problem.w))}
    try:
        res = optimize.minimize(lambda z: float(np.sum((z - ref) ** 2)), z_best, method="SLSQP",
                                bounds=[(-1.0, 1.0)] * k, constraints=[cons],
                                options={"ftol": 1e-14, "maxiter": 200})
        cand = _project(problem, np.clip(res.x, -1.0, 1.0)[None, :], n_iter=5)[0]
        if (np.all(np.abs(problem.residuals(cand[None, :])[0]) <= res_tol)
                and np.linalg.norm(cand - ref) <= d_best + 1e-12):
            z_best = cand
            pts = np.vstack([pts, cand])
            pts = pts[np.lexsort(pts.T[::-1])]
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - keep the traced point
        pass
    what = "curve" if k - m == 1 else f"{k - m}-dimensional set"
    expl = (f"fewer targets ({m}) than factors ({k}): the solution is a {what}, not a point; "
            f"{len(pts)} points of it inside the region are listed; took the point of it closest to "
            f"{_rule_words(rule)} in coded units")
    return z_best, pts, rule, expl, True
