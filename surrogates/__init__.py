"""Surrogates: fitted models of one response against factors in actual units.

* :class:`PolynomialSurrogate` - polynomial of degree 1-3, OLS in coded units, ANOVA.
* :class:`ResponseSurface` - the full quadratic (intercept, linear, two-factor
  interactions, squares).
* :class:`GaussianProcessSurrogate` - scikit-learn GP regression on coded factors.

Estimators follow scikit-learn: ``__init__`` stores keyword arguments, ``fit(X, y)``
validates and returns ``self``, fitted attributes end in ``_``. ``X`` has shape
(n_samples, n_factors) in actual units (a DataFrame is accepted), ``y`` shape (n_samples,).
This package imports nothing from ``doe_straw`` or ``backends``.
"""

from __future__ import annotations

import inspect

from straw_errors import NotFittedError, SurrogateError

from .base import BaseSurrogate, FactorCoding
from .gp import GaussianProcessSurrogate
from .polynomial import PolynomialSurrogate, ResponseSurface, ResponseSurfaceResults, Summary

__all__ = [
    "BaseSurrogate",
    "FactorCoding",
    "PolynomialSurrogate",
    "ResponseSurface",
    "ResponseSurfaceResults",
    "Summary",
    "GaussianProcessSurrogate",
    "make_surrogate",
    "SURROGATE_NAMES",
    "SurrogateError",
    "NotFittedError",
]

_FACTORIES = {
    "linear": (PolynomialSurrogate, {"degree": 1}),
    "quadratic": (ResponseSurface, {}),
    "cubic": (PolynomialSurrogate, {"degree": 3}),
    "gp": (GaussianProcessSurrogate, {}),
}

#: Names accepted by :func:`make_surrogate`.
SURROGATE_NAMES = tuple(_FACTORIES)


def make_surrogate(name: str, **kw) -> BaseSurrogate:
    """Build an unfitted surrogate by name.

    Parameters
    ----------
    name : {"linear", "quadratic", "cubic", "gp"}
        ``linear``: PolynomialSurrogate(degree=1); ``quadratic``: ResponseSurface;
        ``cubic``: PolynomialSurrogate(degree=3); ``gp``: GaussianProcessSurrogate.
    **kw
        Constructor arguments of that class (``factor_names``, ``factor_ranges``, ...).
        ``degree`` is fixed by the name and may not be given.

    Returns
    -------
    BaseSurrogate
        Unfitted estimator.

    Raises
    ------
    SurrogateError
        Unknown name (the message lists the accepted names) or an argument the class does
        not take (the message lists the accepted arguments).
    """
    if not isinstance(name, str) or name not in _FACTORIES:
        raise SurrogateError(
            f"Unknown surrogate {name!r}; accepted names are {', '.join(repr(n) for n in SURROGATE_NAMES)}."
        )
    cls, fixed = _FACTORIES[name]
    accepted = [p for p in inspect.signature(cls.__init__).parameters if p != "self" and p not in fixed]
    unknown = sorted(set(kw) - set(accepted))
    if unknown:
        raise SurrogateError(
            f"Surrogate {name!r} ({cls.__name__}) does not take argument(s) {unknown}; "
            f"accepted arguments are {accepted}."
        )
    return cls(**fixed, **kw)
