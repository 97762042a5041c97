"""Confidence intervals of calibrated factor values: a parametric bootstrap of target and fit.

:func:`doe_straw.inversion.invert` gives the factor values at which fitted surrogates hit
measured targets.  :func:`inversion_interval` says how well those values are known.  For
``b = 1 .. n_boot`` it draws

(a) every target from its measurement uncertainty, ``t_b ~ Normal(t, target_se)``;
(b) every surrogate from the uncertainty of its fit:

    * a polynomial surrogate (``linear``, ``quadratic``, ``cubic``): its coefficients (coded
      units) from their fitted covariance.  By default (``coefficients="t"``) they are drawn
      from the multivariate t distribution with the fit's residual degrees of freedom,
      location the OLS estimate and scale matrix ``s^2 (X'X)^-1`` (statsmodels'
      ``cov_params``): the posterior of the coefficients of a linear model under a flat prior
      (Gelman et al. 2013, *Bayesian Data Analysis*, 3rd ed., sec. 14.2), which carries the
      uncertainty of the residual variance ``s^2`` as well; with many residual degrees of
      freedom it is the multivariate normal ``N(beta, s^2 (X'X)^-1)`` of a parametric
      bootstrap of the runs (``coefficients="normal"``, Efron & Tibshirani 1993, sec. 6.5);
    * a Gaussian process: sample paths of its posterior latent function over the region
      (the posterior mean plus a draw of the deviation from it, jointly on a grid of nodes --
      201 for one factor, 25 x 25 for two -- and interpolated between the nodes by cubic
      convolution, Keys 1981).  The white noise of a single run is taken out and the
      standard deviation is scaled by the leave-one-out factor of the adaptive design, so
      this is the posterior that :mod:`doe_straw.adaptive` uses for its
      ``solution_half_width``.  Hyperparameters
      stay at their fitted values (their uncertainty is not propagated);

then solves the drawn problem with the same rule as the point estimate and takes the
percentile interval of the ``n_boot`` solutions at ``level`` (Efron & Tibshirani 1993,
*An Introduction to the Bootstrap*, ch. 13).  The draws are seeded: the same inputs and
seed give the same interval.

Where the replicate noise enters.  The DEM runs of a design, replicates included (repeats on
their seeds, the centre points of a CCD), are rows of the fit, so the scatter of a single run
(pure error, plus any lack of fit) is the fit's residual variance; it reaches the interval
through the coefficient covariance ``s^2 (X'X)^-1`` (and through the fitted white noise and
the posterior of a Gaussian process).  A noisy response, few runs or a flat response widen
the interval.

Draws without a root.  A draw whose drawn model does not reach its drawn target anywhere in
the region (the target lies beyond what the drawn curve reaches) has no solution inside the
region.  It is counted in ``n_failed`` and *censored*: its solution is put at the point of
the region where the drawn model comes closest to the target (for a monotone response, the
end of the range beyond which its root lies), and it stays among the draws whose
percentiles make the interval.  The interval is therefore the bootstrap interval clipped to
the region: when more than ``(1 - level) / 2`` of the draws fail on one side, that end of the
interval is the region's bound (reported in ``at_edge``), and it means "the data do not
exclude values beyond the design range", not that the parameter stops there.  For several
targets solved by least squares a draw fails when one of its targets is out of the reach of
its model; its least-squares point is kept.

Cases (as in :func:`~doe_straw.inversion.invert`):

* one factor, one target: every root of the drawn curve in the range; the rule picks one;
* one factor, several targets: the weighted least-squares point of the drawn curves;
* two factors, one target (a level-set curve): the point of the drawn curve closest to the
  centre (or the reference) in coded units, found by tracing the drawn curve and refining
  the closest traced point.  ``intervals`` are those of this picked point.  The curve itself
  gets a band (``band``): at each listed point ``(u, v)`` of the estimated curve, the
  interval of the second factor at which the drawn curve passes at the same value ``u`` of
  the first factor (the drawn root nearest ``v``; a draw without a root there is censored at
  the end of the line closest to the target).  Where the curve runs nearly parallel to the
  second factor's axis this vertical band is wide: order the factors so that the curve is
  the graph of a function ``second = g(first)``.
* anything else (several factors and as many targets or more, three or more factors): each
  draw is solved by :func:`~doe_straw.inversion.invert` itself (slower: about 10-40 ms per
  draw); a draw it cannot solve is censored at the solution for its targets clipped into
  their reachable ranges.  No band is given for level sets of three or more factors.

Responses are drawn independently of each other (the correlation of their residuals, when
they come from the same runs, is not estimated).  The interval of each factor is marginal:
the joint region of several factors is not a box.

Relation to the adaptive design's ``solution_half_width``.  An adaptive design stops when
the delta-method half-width of its solution, computed from the Gaussian process's standard
deviation of the mean alone, is within the tolerance: it is a stopping criterion for *where
to run*, linear in the response and blind to the uncertainty of the measured target.  The
interval here is the statement of *how well the value is known*: it adds the target's
standard error and follows the non-linearity of the fit.  With ``target_se = 0`` and a
response that is nearly linear over the interval the two agree (the bootstrap half-width is
then about ``solution_half_width``).

References
----------
Efron, B. & Tibshirani, R. J. (1993). *An Introduction to the Bootstrap*. Chapman & Hall.
Gelman, A., Carlin, J. B., Stern, H. S., Dunson, D. B., Vehtari, A. & Rubin, D. B. (2013).
*Bayesian Data Analysis*, 3rd ed. CRC Press.
Keys, R. G. (1981). Cubic convolution interpolation for digital image processing. *IEEE
Transactions on Acoustics, Speech, and Signal Processing* 29, 1153-1160.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from doe_straw.errors import ConfigError, DataError, DoeStrawError, InversionError
from doe_straw.factors import FactorSpace

__all__ = ["InversionInterval", "inversion_interval", "target_standard_error", "min_draws", "COEFFICIENT_DRAWS",
           "TARGET_SE_SOURCES"]

#: how polynomial coefficients are drawn: multivariate t (residual df) or normal
COEFFICIENT_DRAWS = ("t", "normal")
#: where a campaign target's standard error comes from (:func:`target_standard_error`)
TARGET_SE_SOURCES = ("sets", "spread", "none")

_FUNC = "inversion_interval"
#: nodes of the one-factor scan (coded [-1, 1])
_N_SCAN_1D = 801
#: level-set trace of a drawn curve: nodes of the fixed coordinate x nodes of the scanned one
_N_TRACE_FIXED, _N_TRACE_SCAN = 11, 41
#: nodes of the band's scan of the second factor
_N_BAND_SCAN = 101
#: Gaussian-process grid nodes per factor (one factor, two factors)
_GP_NODES = {1: 201, 2: 25}
#: at least this many draws beyond each end of the interval
_MIN_TAIL_DRAWS = 5


# --- the result ------------------------------------------------------------------------------
@dataclass
class InversionInterval:
    """Outcome of :func:`inversion_interval`.

    Attributes
    ----------
    level : float
        Confidence level of the intervals.
    n_boot, n_failed : int
        Draws made; draws without a solution inside the region (censored, see the module).
    intervals : dict factor -> (low, high)
        Percentile interval of each factor's solution, actual units.
    sd : dict factor -> float
        Standard deviation of the draws' solutions, actual units.
    at_edge : dict factor -> list of str
        ``"low"`` / ``"high"`` where that end of the interval is the region's bound.
    draws : ndarray of shape (n_boot, n_factors)
        The solutions of the draws (censored ones included), actual units; NaN for a draw
        that could not even be censored.
    target_se : dict response -> float
    coefficients : dict response -> str
        How each surrogate was drawn.
    seed : int or None
    band : dict or None
        Two factors, one target: ``factor``, ``other``, ``points`` (per listed point of the
        curve: ``factor`` value, ``other`` value, ``low``, ``high``, ``n_failed``).
    method : str
    """

    level: float
    n_boot: int
    n_failed: int
    intervals: dict[str, tuple[float, float]]
    sd: dict[str, float]
    at_edge: dict[str, list[str]]
    draws: np.ndarray = field(repr=False)
    target_se: dict[str, float] = field(default_factory=dict)
    coefficients: dict[str, str] = field(default_factory=dict)
    seed: int | None = None
    band: dict | None = None
    method: str = "parametric bootstrap, percentile interval"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN -> None): ``level``, ``method``, ``n_boot``, ``n_failed``,
        ``intervals`` (factor -> [low, high]), ``sd``, ``at_edge``, ``target_se``,
        ``coefficients``, ``seed``, ``failed_draws`` (how failed draws enter) and, for a
        level-set curve, ``band``."""
        out: dict[str, Any] = {
            "level": float(self.level),
            "method": self.method,
            "n_boot": int(self.n_boot),
            "n_failed": int(self.n_failed),
            "intervals": {k: [_num(lo), _num(hi)] for k, (lo, hi) in self.intervals.items()},
            "sd": {k: _num(v) for k, v in self.sd.items()},
            "at_edge": {k: list(v) for k, v in self.at_edge.items()},
            "target_se": {k: _num(v) for k, v in self.target_se.items()},
            "coefficients": dict(self.coefficients),
            "seed": self.seed,
            "failed_draws": "censored at the point of the region closest to the target",
        }
        if self.band is not None:
            out["band"] = {
                "factor": self.band["factor"], "other": self.band["other"],
                "points": [{k: (_num(v) if k != "n_failed" else int(v)) for k, v in p.items()}
                           for p in self.band["points"]],
            }
        return out


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


# --- target standard errors -----------------------------------------------------------------
def target_standard_error(values: Sequence[float] | float, spread: float | None = None,
                          spread_is_sd_of_values: bool = False) -> tuple[float, str]:
    """Standard error of a measured target and where it comes from.

    A target is the mean of ``n`` measured values (``n`` set means of repeat sets, or one
    value).  ``spread`` is read as the standard deviation of *one* measured value (one set
    mean, or the single value), as ``spread: sd`` computes it from a list.

    Parameters
    ----------
    values : float or sequence of float
        The measured value(s) whose mean is the target.
    spread : float or None
        Stated standard deviation of one measured value.
    spread_is_sd_of_values : bool
        True when ``spread`` was computed from ``values`` (``spread: sd``).

    Returns
    -------
    (se, source)
        ``spread / sqrt(n)`` with source ``"spread"`` when a spread is stated (``"sets"`` if it
        is the SD of the values themselves); else, for two values or more, ``SD(values, ddof=1)
        / sqrt(n)`` with source ``"sets"``; else ``0.0`` with source ``"none"`` (only a mean is
        known: the interval then carries the fit's uncertainty alone).
    """
    vals = [float(values)] if isinstance(values, numbers.Real) else [float(v) for v in values]
    n = len(vals)
    if n == 0 or not all(math.isfinite(v) for v in vals):
        raise DataError(f"A target's measured values must be one or more finite numbers. Got {values!r} instead.")
    if spread is not None:
        if isinstance(spread, bool) or not isinstance(spread, numbers.Real) or not math.isfinite(spread) \
                or spread <= 0:
            raise ConfigError(f"The spread of a target must be a number > 0. Got {spread!r} instead.")
        return float(spread) / math.sqrt(n), ("sets" if spread_is_sd_of_values else "spread")
    if n >= 2:
        return float(np.std(vals, ddof=1)) / math.sqrt(n), "sets"
    return 0.0, "none"


# --- drawn surrogates ------------------------------------------------------------------------
class _PolynomialDraws:
    """Coefficient draws of a polynomial surrogate; row ``n_boot`` is the fitted model."""

    def __init__(self, model, space: FactorSpace, n_boot: int, rng: np.random.Generator, how: str):
        self.space = space
        self.model = model
        self.exponents = model.exponents_
        res = model.results_
        beta = np.asarray(res.coefficients("coded"), float)
        cov = np.asarray(res.cov_params("coded"), float)
        cov = 0.5 * (cov + cov.T)
        df = int(res.df_residual)
        if how == "t":
            dist = stats.multivariate_t(loc=beta, shape=cov, df=df, allow_singular=True)
            self.description = f"multivariate t ({df} residual df) from the fit's coefficient covariance"
        else:
            dist = stats.multivariate_normal(mean=beta, cov=cov, allow_singular=True)
            self.description = "multivariate normal from the fit's coefficient covariance"
        draws = np.asarray(dist.rvs(size=n_boot, random_state=rng), float).reshape(n_boot, beta.size)
        self.beta = np.vstack([draws, beta[None, :]])           # (n_boot + 1, p)

    def _D(self, Z: np.ndarray) -> np.ndarray:
        """Model matrix (n, p) at space-coded points: the columns of ``design_matrix`` built from
        integer powers (a table of Z^0 .. Z^degree per factor) instead of float powers."""
        X = self.space.centre + np.asarray(Z, float) * self.space.half_ranges
        Zm = self.model.coding_.code(X)
        deg = int(self.exponents.max()) if self.exponents.size else 0
        P = np.ones((Zm.shape[0], Zm.shape[1], deg + 1))
        for e in range(1, deg + 1):
            P[:, :, e] = P[:, :, e - 1] * Zm
        D = np.ones((Zm.shape[0], self.exponents.shape[0]))
        for j in range(Zm.shape[1]):
            D *= P[:, j, self.exponents[:, j]]
        return D

    def rows(self, Z: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Values at points Z (n, k, space-coded) of draws idx (n,)."""
        return np.einsum("np,np->n", self._D(Z), self.beta[idx])

    def all(self, Z: np.ndarray) -> np.ndarray:
        """Values of every draw and the fit at points Z: (n_boot + 1, n)."""
        return self.beta @ self._D(Z).T


class _GPDraws:
    """Posterior sample paths of a Gaussian-process surrogate; row ``n_boot`` is the posterior mean.

    A path is the posterior mean (on a fine grid: 2001 nodes for one factor, 201 x 201 for
    two) plus a draw of the latent deviation from it (jointly on a coarser grid,
    :data:`_GP_NODES`), both interpolated between their nodes by cubic convolution (Keys
    1981): exact at the nodes and once continuously differentiable, so that the drawn level
    set is smooth and its closest point well defined.
    """

    def __init__(self, model, space: FactorSpace, n_boot: int, rng: np.random.Generator):
        from doe_straw.adaptive import _Posterior

        k = space.k
        if k not in _GP_NODES:
            raise ConfigError(
                f"The 'surrogates' argument of {_FUNC}: a Gaussian process is drawn on a grid over the region, "
                f"which is done for 1 or 2 factors; this one has {k} factors. Use a polynomial surrogate.")
        self.space = space
        self.model = model
        gpr = model.estimator_
        post = _Posterior(gpr, gpr.X_train_, gpr.y_train_)
        n_mean = 2001 if k == 1 else 201
        self.mean_nodes = np.linspace(-1.0, 1.0, n_mean)
        mean = np.asarray(model.predict(self._actual(self._grid(self.mean_nodes, k))), float)
        self.mean = self._pad(mean.reshape((1,) + (n_mean,) * k), k)
        n = _GP_NODES[k]
        self.dev_nodes = np.linspace(-1.0, 1.0, n)
        grid = self._grid(self.dev_nodes, k)
        _, cov = gpr.predict(model.coding_.code(self._actual(grid)), return_cov=True)
        cov = np.asarray(cov, float)
        if cov.ndim == 3:
            cov = cov[:, :, 0]
        cov = cov - post.noise_var * np.eye(cov.shape[0])
        cov = 0.5 * (cov + cov.T) * post.inflation ** 2
        dev = _mvn_draws(rng, cov, n_boot)
        self.dev = self._pad(np.vstack([dev, np.zeros((1, cov.shape[0]))]).reshape((n_boot + 1,) + (n,) * k), k)
        self.description = ("Gaussian-process posterior sample paths of the latent function (deviation drawn on "
                            f"{' x '.join([str(n)] * k)} nodes, fitted hyperparameters, white noise taken out, "
                            f"leave-one-out scale {post.inflation:.3g})")

    @staticmethod
    def _grid(nodes: np.ndarray, k: int) -> np.ndarray:
        return np.stack(np.meshgrid(*[nodes] * k, indexing="ij"), axis=-1).reshape(-1, k)

    def _actual(self, Z: np.ndarray) -> np.ndarray:
        return self.space.centre + np.asarray(Z, float) * self.space.half_ranges

    @staticmethod
    def _pad(vals: np.ndarray, k: int) -> np.ndarray:
        """One ghost node on each side of every grid axis (the last k axes), by linear
        extrapolation, for the four-node interpolation kernel."""
        for ax in range(vals.ndim - k, vals.ndim):
            lo = 2.0 * np.take(vals, [0], axis=ax) - np.take(vals, [1], axis=ax)
            hi = 2.0 * np.take(vals, [-1], axis=ax) - np.take(vals, [-2], axis=ax)
            vals = np.concatenate([lo, vals, hi], axis=ax)
        return vals

    @staticmethod
    def _weights(t: np.ndarray) -> list[np.ndarray]:
        """Catmull-Rom (cubic convolution, Keys 1981) weights of the four nodes around t in [0, 1)."""
        t2, t3 = t * t, t * t * t
        return [0.5 * (-t3 + 2 * t2 - t), 0.5 * (3 * t3 - 5 * t2 + 2), 0.5 * (-3 * t3 + 4 * t2 + t), 0.5 * (t3 - t2)]

    @classmethod
    def _interp(cls, vals: np.ndarray, nodes: np.ndarray, Z: np.ndarray, idx) -> np.ndarray:
        """Cubic-convolution interpolation on a regular grid (once continuously differentiable,
        exact at the nodes); ``vals`` padded by :meth:`_pad`, with a leading draw axis; ``idx``
        (n,) picks one draw per point, or None (every draw: shape (n_draws, n))."""
        h = nodes[1] - nodes[0]
        Z = np.clip(np.asarray(Z, float), -1.0 - h, 1.0 + h)    # a little beyond: finite differences at the edge
        i = np.clip(np.floor((Z + 1.0) / h).astype(int), 0, nodes.size - 2)
        w = [cls._weights((Z[:, j] - nodes[i[:, j]]) / h) for j in range(Z.shape[1])]
        sel = (slice(None),) if idx is None else (np.asarray(idx, int),)
        out = 0.0
        if Z.shape[1] == 1:
            for a in range(4):
                out = out + w[0][a] * vals[sel + (i[:, 0] + a,)]
            return out
        for a in range(4):
            for b in range(4):
                out = out + (w[0][a] * w[1][b]) * vals[sel + (i[:, 0] + a, i[:, 1] + b)]
        return out

    def _mean_at(self, Z: np.ndarray) -> np.ndarray:
        return self._interp(self.mean, self.mean_nodes, Z, np.zeros(np.asarray(Z).shape[0], int))

    def rows(self, Z: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return self._mean_at(Z) + self._interp(self.dev, self.dev_nodes, Z, idx)

    def all(self, Z: np.ndarray) -> np.ndarray:
        return self._mean_at(Z)[None, :] + self._interp(self.dev, self.dev_nodes, Z, None)


def _mvn_draws(rng: np.random.Generator, cov: np.ndarray, n: int) -> np.ndarray:
    """``n`` draws of N(0, cov) for a positive semi-definite ``cov``: by Cholesky factor with a
    jitter of 1e-10 (then 1e-8) of the largest variance on the diagonal, the eigendecomposition
    if that fails."""
    p = cov.shape[0]
    top = max(float(np.max(np.diag(cov))), 1e-300)
    for jitter in (1e-10, 1e-8):
        try:
            return rng.multivariate_normal(np.zeros(p), cov + jitter * top * np.eye(p), size=n, method="cholesky")
        except np.linalg.LinAlgError:
            continue
    return rng.multivariate_normal(np.zeros(p), cov, size=n, method="eigh", check_valid="ignore")


class _OneDraw:
    """Draw ``b`` of a drawn surrogate as a surrogate with ``predict(X)`` (actual units)."""

    def __init__(self, draws, b: int, space: FactorSpace):
        self.draws, self.b, self.space = draws, int(b), space
        self.factor_names = list(space.names)

    def predict(self, X) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, float))
        Z = (X - self.space.centre) / self.space.half_ranges
        return self.draws.rows(Z, np.full(Z.shape[0], self.b))


def _draws_for(name: str, model, space: FactorSpace, n_boot: int, rng, how: str):
    if hasattr(model, "results_") and hasattr(model, "exponents_") and hasattr(model, "coding_"):
        return _PolynomialDraws(model, space, n_boot, rng, how)
    if hasattr(model, "estimator_") and hasattr(getattr(model, "estimator_"), "kernel_") \
            and hasattr(model, "coding_"):
        return _GPDraws(model, space, n_boot, rng)
    raise ConfigError(
        f"The surrogate for {name!r} ({type(model).__name__}) exposes neither polynomial coefficients with "
        f"their covariance nor a Gaussian-process posterior; {_FUNC} accepts fitted PolynomialSurrogate, "
        f"ResponseSurface and GaussianProcessSurrogate models.")


# --- vectorised solvers ------------------------------------------------------------------------
def _bracket_roots(G: np.ndarray, nodes: np.ndarray, h, n_iter: int = 42) -> tuple[np.ndarray, np.ndarray]:
    """Roots of many rows of a scanned function.

    ``G`` (n_rows, n_nodes): values at ``nodes``; ``h(z, rows)`` evaluates row ``rows[i]`` at
    ``z[i]``.  Returns (row, root) of every sign change (refined by bisection) and exact zero.
    """
    from doe_straw.inversion import _bisect_rows

    r0, i0 = np.nonzero(G == 0.0)
    rr, ii = np.nonzero(G[:, :-1] * G[:, 1:] < 0.0)
    if rr.size:
        roots = _bisect_rows(lambda z: h(z, rr), nodes[ii], nodes[ii + 1], G[rr, ii], n_iter=n_iter)
    else:
        roots = np.zeros(0)
    return np.concatenate([r0, rr]), np.concatenate([nodes[i0], roots])


def _pick_per_row(rows: np.ndarray, dist: np.ndarray, n_rows: int) -> np.ndarray:
    """Index (into ``rows``) of the smallest ``dist`` of each row; -1 for rows without any."""
    out = np.full(n_rows, -1, dtype=int)
    if rows.size:
        order = np.lexsort((dist, rows))
        first = np.unique(rows[order], return_index=True)[1]
        out[rows[order][first]] = order[first]
    return out


def _golden(fn, a: np.ndarray, b: np.ndarray, n_iter: int = 60) -> np.ndarray:
    """Vectorised golden-section minimisation of fn (maps (n,) -> (n,)) on the brackets [a, b]."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = np.array(a, float), np.array(b, float)
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = fn(c), fn(d)
    for _ in range(n_iter):
        left = fc < fd                     # minimum in [a, d]: d <- c, c new
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c_new = np.where(left, b - g * (b - a), d)
        d_new = np.where(left, c, a + g * (b - a))
        probe = np.where(left, c_new, d_new)
        fp = fn(probe)
        fc, fd = np.where(left, fp, fd), np.where(left, fc, fp)
        c, d = c_new, d_new
    return 0.5 * (a + b)


def _solve_1d(draws, t: np.ndarray, w: np.ndarray, ref: float, n_boot: int):
    """One factor: roots (one target, rule) or weighted least squares (several). -> z (n_boot,), failed."""
    zs = np.linspace(-1.0, 1.0, _N_SCAN_1D)
    Zs = zs[:, None]
    V = [d.all(Zs)[:n_boot] for d in draws]                       # each (n_boot, n)
    idx_all = np.arange(n_boot)
    if len(draws) == 1:
        G = V[0] - t[:, 0:1]

        def h(z, rows):
            return draws[0].rows(z[:, None], rows) - t[rows, 0]

        rows, roots = _bracket_roots(G, zs, h)
        pick = _pick_per_row(rows, np.abs(roots - ref), n_boot)
        z = np.where(pick >= 0, roots[np.maximum(pick, 0)] if roots.size else 0.0, np.nan)
        failed = pick < 0
        if failed.any():                      # censored: closest approach on the scan
            z[failed] = zs[np.argmin(np.abs(G[failed]), axis=1)]
        return z[:, None], failed
    F = sum(wr * (Vr - t[:, j:j + 1]) ** 2 for j, (wr, Vr) in enumerate(zip(w, V)))
    i = np.argmin(F, axis=1)
    a, b = zs[np.maximum(i - 1, 0)], zs[np.minimum(i + 1, zs.size - 1)]

    def f(z):
        return sum(wr * (d.rows(z[:, None], idx_all) - t[:, j]) ** 2 for j, (wr, d) in enumerate(zip(w, draws)))

    z = _golden(f, a, b)
    failed = np.zeros(n_boot, bool)
    for j, Vr in enumerate(V):
        failed |= (t[:, j] < Vr.min(axis=1)) | (t[:, j] > Vr.max(axis=1))
    return z[:, None], failed


def _trace_2d(d, t: np.ndarray, rows_draw: np.ndarray):
    """Points of the drawn curves f_b(z) = t_b in [-1, 1]^2. -> (draw, points (n, 2)), and the
    grid (values minus target of axis 0, nodes) for censoring."""
    fixed = np.linspace(-1.0, 1.0, _N_TRACE_FIXED)
    scan = np.linspace(-1.0, 1.0, _N_TRACE_SCAN)
    draws_out, pts_out = [], []
    grid_g = grid_z = None
    nb = rows_draw.size
    for axis in (0, 1):
        other = 1 - axis
        uu, vv = np.meshgrid(fixed, scan, indexing="ij")
        Z = np.empty((uu.size, 2))
        Z[:, axis], Z[:, other] = uu.ravel(), vv.ravel()
        G = d.all(Z)[rows_draw] - t[:, None]                        # (nb, nf * ns)
        if axis == 0:
            grid_g, grid_z = G, Z
        G = G.reshape(nb * _N_TRACE_FIXED, _N_TRACE_SCAN)
        row_draw = np.repeat(np.arange(nb), _N_TRACE_FIXED)
        row_u = np.tile(fixed, nb)

        def h(v, rows, axis=axis, other=other):
            zz = np.empty((v.size, 2))
            zz[:, axis], zz[:, other] = row_u[rows], v
            return d.rows(zz, rows_draw[row_draw[rows]]) - t[row_draw[rows]]

        rows, roots = _bracket_roots(G, scan, h, n_iter=20)     # start points: refined later
        p = np.empty((rows.size, 2))
        p[:, axis], p[:, other] = row_u[rows], roots
        draws_out.append(row_draw[rows])
        pts_out.append(p)
    return np.concatenate(draws_out), np.vstack(pts_out), grid_g, grid_z


def _refine_closest(d, t: np.ndarray, rows_draw: np.ndarray, z0: np.ndarray, ref: np.ndarray,
                    tol: float) -> np.ndarray:
    """Closest point of f_b(z) = t_b to ``ref`` from the traced point z0 (kept if no better one).

    First steps along the tangent toward ``ref``, each followed by a minimum-norm Newton step
    back onto the curve; then Newton's method on the conditions of a closest point, ``f(z) = t``
    and ``(z - ref) x grad f(z) = 0`` (the offset is normal to the curve), with finite-difference
    derivatives; all steps clipped to the box.
    """
    z = z0.copy()
    h1, h2 = 1e-6, 1e-5

    def f(zz):
        return d.rows(zz, rows_draw) - t

    def grad(zz):
        g = np.empty_like(zz)
        for j in range(2):
            e = np.zeros(2)
            e[j] = h1
            g[:, j] = (f(zz + e) - f(zz - e)) / (2 * h1)
        return g

    def onto_curve(zz):
        g = grad(zz)
        return np.clip(zz - (f(zz) / np.maximum(np.sum(g * g, axis=1), 1e-300))[:, None] * g, -1.0, 1.0)

    for _ in range(20):
        g = grad(z)
        T = np.column_stack([-g[:, 1], g[:, 0]]) / np.sqrt(np.maximum(np.sum(g * g, axis=1), 1e-300))[:, None]
        s = np.clip(0.5 * np.sum((ref - z) * T, axis=1), -0.2, 0.2)     # half steps: no overshoot cycles
        z_new = onto_curve(np.clip(z + s[:, None] * T, -1.0, 1.0))
        step = float(np.max(np.abs(z_new - z))) if z.size else 0.0
        z = z_new
        if step < 1e-10:
            break

    def F(zz):
        g = grad(zz)
        return np.column_stack([f(zz), (zz[:, 0] - ref[0]) * g[:, 1] - (zz[:, 1] - ref[1]) * g[:, 0]])

    for _ in range(20):
        Fz = F(z)
        J = np.empty((z.shape[0], 2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h2
            J[:, :, j] = (F(z + e) - F(z - e)) / (2 * h2)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        good = np.abs(det) > 1e-300
        det = np.where(good, det, 1.0)
        step = -np.column_stack([J[:, 1, 1] * Fz[:, 0] - J[:, 0, 1] * Fz[:, 1],
                                 -J[:, 1, 0] * Fz[:, 0] + J[:, 0, 0] * Fz[:, 1]]) / det[:, None]
        step = np.where(good[:, None], step, 0.0)
        norm = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, 0.2 / np.maximum(norm, 1e-300))[:, None]
        z = np.clip(z + step, -1.0, 1.0)
        if float(np.max(norm)) < 1e-12:
            break
    for _ in range(3):
        z = onto_curve(z)
    ok = np.abs(f(z)) <= tol
    d0 = np.linalg.norm(z0 - ref, axis=1)
    better = ok & (np.linalg.norm(z - ref, axis=1) <= d0 + 1e-12)
    return np.where(better[:, None], z, z0)


def _solve_level_set_2d(d, t: np.ndarray, ref: np.ndarray, n_boot: int, tol: float):
    rows_draw = np.arange(n_boot)
    tt = t[:, 0]
    dr, pts, grid_g, grid_z = _trace_2d(d, tt, rows_draw)
    pick = _pick_per_row(dr, np.linalg.norm(pts - ref, axis=1), n_boot)
    failed = pick < 0
    z = np.full((n_boot, 2), np.nan)
    ok = ~failed
    if ok.any():
        z0 = pts[pick[ok]]
        z[ok] = _refine_closest(d, tt[ok], rows_draw[ok], z0, ref, tol)
    if failed.any():                          # censored: the closest approach to the target
        z[failed] = _closest_approach(d, tt, np.flatnonzero(failed),
                                      grid_z[np.argmin(np.abs(grid_g[failed]), axis=1)])
    return z, failed


def _closest_approach(d, t: np.ndarray, rows: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Point of the box minimising (f_b(z) - t_b)^2 for the draws ``rows``, refined from the
    best grid point by bounded L-BFGS (:func:`scipy.optimize.minimize`)."""
    from scipy import optimize

    out = starts.copy()
    for i, b in enumerate(rows):
        bb = np.array([b])

        def fun(z, bb=bb, tb=t[b]):
            return float((d.rows(z[None, :], bb)[0] - tb) ** 2)

        res = optimize.minimize(fun, starts[i], method="L-BFGS-B", bounds=[(-1.0, 1.0)] * starts.shape[1])
        if np.isfinite(res.fun) and res.fun <= fun(starts[i]):
            out[i] = np.clip(res.x, -1.0, 1.0)
    return out


def _band_2d(d, t: np.ndarray, n_boot: int, level_set: list[dict], space: FactorSpace, level: float) -> dict:
    """Interval of the second factor at each listed point's first-factor value."""
    names = space.names
    P = np.array([[space[0].to_coded(p[names[0]]), space[1].to_coded(p[names[1]])] for p in level_set], float)
    scan = np.linspace(-1.0, 1.0, _N_BAND_SCAN)
    nl = P.shape[0]
    Z = np.empty((nl * scan.size, 2))
    Z[:, 0] = np.repeat(P[:, 0], scan.size)
    Z[:, 1] = np.tile(scan, nl)
    G = (d.all(Z)[:n_boot] - t[:, None]).reshape(n_boot * nl, scan.size)    # row = (draw, point)
    row_draw = np.repeat(np.arange(n_boot), nl)
    row_pt = np.tile(np.arange(nl), n_boot)

    def h(v, rows):
        zz = np.column_stack([P[row_pt[rows], 0], v])
        return d.rows(zz, row_draw[rows]) - t[row_draw[rows]]

    rows, roots = _bracket_roots(G, scan, h, n_iter=32)
    pick = _pick_per_row(rows, np.abs(roots - P[row_pt[rows], 1]) if rows.size else np.zeros(0), n_boot * nl)
    v = np.where(pick >= 0, roots[np.maximum(pick, 0)] if roots.size else 0.0, np.nan)
    failed = pick < 0
    if failed.any():
        v[failed] = scan[np.argmin(np.abs(G[failed]), axis=1)]
    V = space[1].to_actual(v.reshape(n_boot, nl))
    F = failed.reshape(n_boot, nl)
    q = [(1.0 - level) / 2.0, (1.0 + level) / 2.0]
    lo, hi = np.nanquantile(V, q, axis=0)
    pts = []
    for j, p in enumerate(level_set):
        pts.append({"factor": float(p[names[0]]), "other": float(p[names[1]]), "low": float(lo[j]),
                    "high": float(hi[j]), "n_failed": int(F[:, j].sum())})
    return {"factor": names[0], "other": names[1], "points": pts}


# --- argument checks ---------------------------------------------------------------------------
def _bad(name: str, constraint: str, value) -> ConfigError:
    return ConfigError(f"The {name!r} argument of {_FUNC} must be {constraint}. Got {value!r} instead.")


def _check_level(level) -> float:
    if isinstance(level, bool) or not isinstance(level, numbers.Real) or not math.isfinite(level) \
            or not 0.0 < level < 1.0:
        raise _bad("level", "a number in (0, 1), e.g. 0.95", level)
    return float(level)


def min_draws(level: float) -> int:
    """Smallest ``n_boot`` accepted at ``level``: at least 5 draws beyond each end of the interval."""
    return int(math.ceil(_MIN_TAIL_DRAWS / ((1.0 - level) / 2.0) - 1e-9))


def _check_n_boot(n_boot, level: float) -> int:
    need = min_draws(level)
    if isinstance(n_boot, bool) or not isinstance(n_boot, numbers.Integral) or n_boot < need:
        raise _bad("n_boot", f"an integer >= {need} at level {level:g} (at least {_MIN_TAIL_DRAWS} draws beyond "
                             f"each end of the interval)", n_boot)
    return int(n_boot)


def _check_seed(seed) -> tuple[np.random.Generator, int | None]:
    if isinstance(seed, np.random.Generator):
        return seed, None
    if seed is None:
        return np.random.default_rng(), None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise _bad("seed", "None, an integer >= 0 or a numpy.random.Generator", seed)
    return np.random.default_rng(int(seed)), int(seed)


def _check_target_se(target_se, targets: Mapping[str, float]) -> dict[str, float]:
    if target_se is None:
        return {r: 0.0 for r in targets}
    if not isinstance(target_se, Mapping):
        raise _bad("target_se", "a dict response -> standard error (a number >= 0)", target_se)
    unknown = [r for r in target_se if r not in targets]
    if unknown:
        raise ConfigError(f"The 'target_se' argument of {_FUNC} names {unknown}, which have no target; "
                          f"accepted: {list(targets)}.")
    out = {}
    for r in targets:
        v = target_se.get(r, 0.0)
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"The standard error of target {r!r} ('target_se') must be a finite number >= 0. "
                              f"Got {v!r} instead.")
        out[r] = float(v)
    return out


# --- the interval ------------------------------------------------------------------------------
def inversion_interval(surrogates: Mapping[str, Any], space: FactorSpace, targets: Mapping[str, float],
                       target_se: Mapping[str, float] | None = None, *,
                       spread: Mapping[str, float] | None = None, rule: str = "closest_to_centre",
                       reference: Mapping[str, float] | None = None, n_level_set: int = 50,
                       level: float = 0.95, n_boot: int = 1000, seed=0, coefficients: str = "t",
                       result=None) -> InversionInterval:
    """Percentile confidence interval of each factor of an inversion, by a parametric bootstrap.

    Parameters
    ----------
    surrogates, space, targets, spread, rule, reference, n_level_set
        As for :func:`doe_straw.inversion.invert` (the same rule solves every draw).
    target_se : dict response -> float, optional
        Standard error of each target (response units); missing responses get 0 (the target
        taken as exact).
    level : float in (0, 1), default 0.95
        Confidence level.
    n_boot : int, default 1000
        Number of draws; at least ``5 / ((1 - level) / 2)`` (200 at 0.95).
    seed : None, int >= 0 or numpy.random.Generator, default 0
        Seeds the draws (an int gives a reproducible interval).
    coefficients : {"t", "normal"}, default "t"
        Distribution of the drawn polynomial coefficients (see the module).
    result : InversionResult, optional
        The point estimate, if already computed (else :func:`invert` is called).

    Returns
    -------
    InversionInterval

    Raises
    ------
    ConfigError
        A bad argument (the message names it, the value given and what is accepted), or a
        surrogate that cannot be drawn.
    InversionError
        The point estimate itself has no solution (as :func:`invert`).
    """
    from doe_straw.inversion import _check_args, _check_space, invert

    space = _check_space(space)
    level = _check_level(level)
    n_boot = _check_n_boot(n_boot, level)
    if coefficients not in COEFFICIENT_DRAWS:
        raise _bad("coefficients", f"one of {list(COEFFICIENT_DRAWS)}", coefficients)
    t, w, ref = _check_args(surrogates, space, targets, spread, rule, n_level_set, reference)
    se = _check_target_se(target_se, t)
    rng, seed_int = _check_seed(seed)
    if result is None:
        result = invert(surrogates, space, targets, spread=spread, rule=rule, n_level_set=n_level_set,
                        reference=reference)
    responses = list(t)
    k, m = space.k, len(responses)

    # the draws: per response (in target order) the surrogate, then all targets
    draws = [_draws_for(r, surrogates[r], space, n_boot, rng, coefficients) for r in responses]
    t0 = np.array([t[r] for r in responses])
    s0 = np.array([se[r] for r in responses])
    T = t0[None, :] + s0[None, :] * rng.standard_normal((n_boot, m))      # (n_boot, m)
    wv = np.array([w[r] for r in responses])

    band = None
    if k == 1:
        Z, failed = _solve_1d(draws, T, wv, float(ref[0]), n_boot)
    elif k == 2 and m == 1:
        lo_r, hi_r = result.reachable.get(responses[0], (0.0, 0.0))
        scale = max(float(hi_r - lo_r), 1e-12 * max(1.0, abs(t0[0])))
        Z, failed = _solve_level_set_2d(draws[0], T, ref, n_boot, 1e-8 * scale)
        if result.level_set:
            band = _band_2d(draws[0], T[:, 0], n_boot, result.level_set, space, level)
    else:
        Z, failed = _solve_generic(draws, space, responses, T, spread, rule, reference, n_level_set, n_boot)

    X = space.centre + Z * space.half_ranges
    q = [(1.0 - level) / 2.0, (1.0 + level) / 2.0]
    intervals, sd, at_edge = {}, {}, {}
    for j, f in enumerate(space):
        col = X[:, j]
        fin = col[np.isfinite(col)]
        if fin.size == 0:
            lo = hi = sdv = float("nan")
        else:
            lo, hi = (float(v) for v in np.quantile(fin, q))
            sdv = float(np.std(fin, ddof=1)) if fin.size > 1 else 0.0
        intervals[f.name] = (lo, hi)
        sd[f.name] = sdv
        eps = 1e-9 * f.half_range
        at_edge[f.name] = [s for s, v, b in (("low", lo, f.low), ("high", hi, f.high)) if abs(v - b) <= eps]
    return InversionInterval(
        level=level, n_boot=n_boot, n_failed=int(np.sum(failed)), intervals=intervals, sd=sd, at_edge=at_edge,
        draws=X, target_se={r: se[r] for r in responses},
        coefficients={r: d.description for r, d in zip(responses, draws)}, seed=seed_int, band=band)


def _solve_generic(draws, space: FactorSpace, responses, T, spread, rule, reference, n_level_set, n_boot):
    """Each draw solved by :func:`invert` (several factors and targets, three or more factors)."""
    from doe_straw.inversion import invert, reachable_range

    Z = np.full((n_boot, space.k), np.nan)
    failed = np.zeros(n_boot, bool)
    for b in range(n_boot):
        models = {r: _OneDraw(d, b, space) for r, d in zip(responses, draws)}
        tb = {r: float(T[b, j]) for j, r in enumerate(responses)}
        try:
            res = invert(models, space, tb, spread=spread, rule=rule, n_level_set=n_level_set, reference=reference)
        except InversionError:
            failed[b] = True
            try:
                clipped = {}
                for r in responses:
                    lo, hi = reachable_range(models[r], space, r)
                    clipped[r] = float(np.clip(tb[r], lo, hi))
                res = invert(models, space, clipped, spread=spread, rule=rule, n_level_set=n_level_set,
                             reference=reference)
            except DoeStrawError:
                continue
        Z[b] = [res.solution_coded[n] for n in space.names]
    return Z, failed
