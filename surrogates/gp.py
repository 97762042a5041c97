"""Gaussian-process surrogate: scikit-learn's GaussianProcessRegressor on coded factors.

For expensive DEM runs a GP interpolates the few runs there are and says how uncertain it is
between and beyond them. Inputs are coded (-1..+1 over ``factor_ranges``) so one set of
kernel bounds suits any factor units.
"""

from __future__ import annotations

import numbers
import warnings

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, WhiteKernel
from sklearn.model_selection import KFold

from straw_errors import SurrogateError

from .base import BaseSurrogate, check_bool, check_float, check_int, param_error

__all__ = ["GaussianProcessSurrogate", "default_kernel"]

#: Number of folds of the cross-validation done in ``fit``: min(n_samples, CV_FOLDS).
CV_FOLDS = 5


def default_kernel(n_factors: int) -> Kernel:
    """``ConstantKernel * RBF(ARD) + WhiteKernel`` for inputs coded to -1..+1.

    Parameters
    ----------
    n_factors : int
        One RBF length scale per factor (automatic relevance determination).

    Returns
    -------
    sklearn.gaussian_process.kernels.Kernel
        Length scales start at 1 coded unit with bounds (1e-2, 1e3); the signal variance
        starts at 1 (the response is normalised by default) with bounds (1e-3, 1e3); the
        white-noise level starts at 1e-2 with bounds (1e-10, 1e1).
    """
    return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(
        length_scale=np.ones(n_factors), length_scale_bounds=(1e-2, 1e3)
    ) + WhiteKernel(noise_level=1e-2, noise_level_bounds=(1e-10, 1e1))


def _random_state_for_sklearn(owner: str, value):
    """None, int >= 0, numpy Generator or RandomState -> what scikit-learn accepts."""
    constraint = "None, an int in [0, 4294967295], a numpy.random.Generator or a numpy.random.RandomState"
    if value is None or isinstance(value, np.random.RandomState):
        return value
    if isinstance(value, np.random.Generator):
        return int(value.integers(0, 2**32 - 1))
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)) and 0 <= value < 2**32:
        return int(value)
    raise param_error(owner, "random_state", constraint, value)


class GaussianProcessSurrogate(BaseSurrogate):
    """Gaussian-process regression of a response on coded factors.

    Parameters
    ----------
    kernel : sklearn Kernel or None
        Prior covariance on CODED inputs; None uses :func:`default_kernel` (constant * RBF
        with one length scale per factor + white noise). It is cloned, never modified.
    normalize_y : bool, default True
        Centre and scale y before fitting (recommended: the default kernel assumes it).
    n_restarts_optimizer : int >= 0, default 5
        Extra starts of the hyperparameter optimiser from random points.
    alpha : float >= 0, default 1e-10
        Value added to the kernel diagonal (jitter), in normalised y units squared when
        ``normalize_y`` is True.
    random_state : None, int, numpy.random.Generator or RandomState
        Seeds the optimiser restarts and the cross-validation folds. A Generator is drawn
        from once to obtain an integer seed.
    factor_names, factor_ranges
        As for :class:`~surrogates.polynomial.PolynomialSurrogate`; ranges define the coding.

    Attributes
    ----------
    estimator_ : sklearn.gaussian_process.GaussianProcessRegressor
        The fitted regressor (on coded inputs).
    kernel_ : str
        The fitted kernel, as text (``estimator_.kernel_`` is the object).
    log_marginal_likelihood_ : float
        Log marginal likelihood of the fitted hyperparameters.
    cv_rmse_ : float, response units
        Cross-validated root mean squared error, computed in ``fit``: K-fold with
        K = min(n_samples, 5) (leave-one-out when n_samples <= 5), shuffled folds seeded by
        ``random_state``. Each fold refits the hyperparameters, starting from the fitted
        kernel without restarts. The errors of all held-out runs are pooled:
        sqrt(mean((y_i - yhat_-i)^2)). NaN for fewer than 3 runs.
    factor_names_, factor_ranges_, coding_, n_features_in_, n_samples_
        As for the polynomial surrogates.
    """

    def __init__(
        self,
        kernel=None,
        normalize_y=True,
        n_restarts_optimizer=5,
        alpha=1e-10,
        random_state=None,
        factor_names=None,
        factor_ranges=None,
    ):
        self.kernel = kernel
        self.normalize_y = normalize_y
        self.n_restarts_optimizer = n_restarts_optimizer
        self.alpha = alpha
        self.random_state = random_state
        self.factor_names = factor_names
        self.factor_ranges = factor_ranges

    def _validate_params(self) -> dict:
        owner = type(self).__name__
        if self.kernel is not None and not isinstance(self.kernel, Kernel):
            raise param_error(owner, "kernel", "None or an instance of sklearn.gaussian_process.kernels.Kernel", self.kernel)
        return {
            "normalize_y": check_bool(owner, "normalize_y", self.normalize_y),
            "n_restarts_optimizer": check_int(owner, "n_restarts_optimizer", self.n_restarts_optimizer, 0),
            "alpha": check_float(owner, "alpha", self.alpha, 0.0),
            "random_state": _random_state_for_sklearn(owner, self.random_state),
        }

    def fit(self, X, y) -> "GaussianProcessSurrogate":
        """Fit the hyperparameters by maximum marginal likelihood, then cross-validate.

        Parameters
        ----------
        X : array-like or DataFrame of shape (n_samples, n_factors), actual units
            A 1-D array is read as one factor.
        y : array-like of shape (n_samples,), response units

        Returns
        -------
        self
        """
        params = self._validate_params()
        X_arr, y_arr, coding = self._validate_fit_data(X, y)
        if X_arr.shape[0] < 2:
            raise SurrogateError(f"{type(self).__name__} needs at least 2 runs; got {X_arr.shape[0]}.")
        Z = coding.code(X_arr)
        kernel = default_kernel(Z.shape[1]) if self.kernel is None else clone(self.kernel)
        gpr = GaussianProcessRegressor(
            kernel=kernel,
            alpha=params["alpha"],
            normalize_y=params["normalize_y"],
            n_restarts_optimizer=params["n_restarts_optimizer"],
            random_state=params["random_state"],
        )
        gpr.fit(Z, y_arr)
        cv_rmse = self._cross_validate(Z, y_arr, gpr, params)
        self.estimator_ = gpr
        self.kernel_ = str(gpr.kernel_)
        self.log_marginal_likelihood_ = float(gpr.log_marginal_likelihood_value_)
        self.cv_rmse_ = cv_rmse
        self._set_fitted_coding(coding, X_arr.shape[0])
        return self

    @staticmethod
    def _cross_validate(Z: np.ndarray, y: np.ndarray, gpr: GaussianProcessRegressor, params: dict) -> float:
        n = Z.shape[0]
        if n < 3:
            return float("nan")
        seed = params["random_state"]
        if isinstance(seed, np.random.RandomState):
            seed = int(seed.randint(0, 2**31 - 1))
        folds = KFold(n_splits=min(n, CV_FOLDS), shuffle=True, random_state=seed)
        pred = np.empty(n)
        for train, test in folds.split(Z):
            fold = GaussianProcessRegressor(
                kernel=gpr.kernel_,
                alpha=params["alpha"],
                normalize_y=params["normalize_y"],
                n_restarts_optimizer=0,
                random_state=seed,
            )
            with warnings.catch_warnings():
                # the refits only measure prediction error; their optimiser warnings repeat
                # (or contradict) those of the main fit, which are left visible
                warnings.simplefilter("ignore", ConvergenceWarning)
                fold.fit(Z[train], y[train])
            pred[test] = fold.predict(Z[test])
        return float(np.sqrt(np.mean((y - pred) ** 2)))

    def predict(self, X, return_std: bool = False):
        """Posterior mean (and standard deviation) of the response.

        Parameters
        ----------
        X : array-like or DataFrame of shape (n_samples, n_factors), actual units
        return_std : bool, default False

        Returns
        -------
        mean : ndarray of shape (n_samples,), response units
        std : ndarray of shape (n_samples,), response units
            Only if ``return_std``. Includes the fitted white-noise level when the kernel
            has a WhiteKernel (it is the spread of a new run, not only of the mean).
        """
        X_arr = self._validate_predict_X(X)
        Z = self.coding_.code(X_arr)
        if return_std:
            mean, std = self.estimator_.predict(Z, return_std=True)
            return np.asarray(mean, float).ravel(), np.asarray(std, float).ravel()
        return np.asarray(self.estimator_.predict(Z), float).ravel()

    def to_dict(self) -> dict:
        """JSON-ready description.

        Keys: ``model`` ("gp"), ``kernel`` (str), ``cv_rmse`` (None if NaN), ``n_samples``,
        ``log_marginal_likelihood``, ``factor_names``, ``factor_ranges``.
        """
        self._check_fitted()
        cv = self.cv_rmse_
        lml = self.log_marginal_likelihood_
        return {
            "model": "gp",
            "kernel": self.kernel_,
            "cv_rmse": float(cv) if np.isfinite(cv) else None,
            "n_samples": int(self.n_samples_),
            "log_marginal_likelihood": float(lml) if np.isfinite(lml) else None,
            "factor_names": list(self.factor_names_),
            "factor_ranges": [[lo, hi] for lo, hi in self.factor_ranges_],
        }
