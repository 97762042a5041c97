"""Named factors, factor spaces and coded <-> actual conversion.

A :class:`Factor` is one contact parameter (or any design variable) with a range
``[low, high]`` in actual units.  A :class:`FactorSpace` is an ordered set of factors; it
converts between actual units and *coded* units, where ``low`` maps to -1, ``high`` to +1
and the centre of the range to 0::

    coded = (actual - (low + high) / 2) / ((high - low) / 2)

Example
-------
>>> space = FactorSpace([parse_factor_spec("A=0.35:0.45"), parse_factor_spec("B=0.06:0.08")])
>>> space.to_coded([[0.45, 0.07]])
array([[1., 0.]])
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Iterator, Sequence

import numpy as np
import pandas as pd

from doe_straw.errors import ConfigError, DataError

__all__ = ["Factor", "FactorSpace", "parse_factor_spec", "RESERVED_NAMES"]

#: a factor name: starts with a letter or underscore, then letters, digits, ``_``, ``-``, ``.``
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")

#: column names a design table uses for itself, so no factor may take them
RESERVED_NAMES = frozenset({"run", "std_order", "step"})


def _check_name(name: object, what: str = "factor name") -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ConfigError(
            f"The {what} must start with a letter or '_' and hold only letters, digits, "
            f"'_', '-' or '.'. Got {name!r} instead."
        )
    if name in RESERVED_NAMES:
        raise ConfigError(
            f"The {what} {name!r} is reserved for a design column; "
            f"choose a name other than {sorted(RESERVED_NAMES)}."
        )
    if name.endswith("_coded"):
        raise ConfigError(
            f"The {what} {name!r} must not end in '_coded' (that suffix names coded columns)."
        )
    return name


def _as_float(value: object, what: str) -> float:
    if isinstance(value, bool):
        raise ConfigError(f"The {what} must be a finite number. Got {value!r} instead.")
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"The {what} must be a finite number. Got {value!r} instead.") from None
    if not math.isfinite(out):
        raise ConfigError(f"The {what} must be a finite number. Got {value!r} instead.")
    return out


@dataclass(frozen=True)
class Factor:
    """One design factor.

    Parameters
    ----------
    name : str
        Identifier-like name (letters, digits, ``_``, ``-``, ``.``; not starting with a digit).
        It names the factor's column in a design table.
    low, high : float
        Range in actual units, ``low < high``; they map to coded -1 and +1.
    units : str, optional
        Free text, for example ``"deg"`` or ``"-"``.
    """

    name: str
    low: float
    high: float
    units: str = ""

    def __post_init__(self) -> None:
        _check_name(self.name)
        low = _as_float(self.low, f"low value of factor {self.name!r}")
        high = _as_float(self.high, f"high value of factor {self.name!r}")
        if not low < high:
            raise ConfigError(
                f"Factor {self.name!r} needs low < high. Got low={low!r}, high={high!r} instead."
            )
        if not isinstance(self.units, str):
            raise ConfigError(
                f"The units of factor {self.name!r} must be a string. Got {self.units!r} instead."
            )
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def centre(self) -> float:
        """Midpoint of the range, actual units (coded 0)."""
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        """Half the range, actual units per coded unit."""
        return 0.5 * (self.high - self.low)

    def to_coded(self, actual):
        """Actual -> coded value(s) (scalar or array)."""
        return (np.asarray(actual, dtype=float) - self.centre) / self.half_range

    def to_actual(self, coded):
        """Coded -> actual value(s) (scalar or array)."""
        return self.centre + np.asarray(coded, dtype=float) * self.half_range

    def to_spec(self) -> str:
        """The factor as a ``name=low:high[:units]`` string (inverse of :func:`parse_factor_spec`)."""
        spec = f"{self.name}={self.low!r}:{self.high!r}"
        return f"{spec}:{self.units}" if self.units else spec


def parse_factor_spec(spec: str) -> Factor:
    """Parse ``"name=low:high"`` or ``"name=low:high:units"`` into a :class:`Factor`.

    Examples
    --------
    >>> parse_factor_spec("mu_s=0.35:0.45")
    Factor(name='mu_s', low=0.35, high=0.45, units='')
    >>> parse_factor_spec("alpha=10:30:deg").units
    'deg'
    """
    accepted = "name=low:high or name=low:high:units, for example A=0.35:0.45"
    if not isinstance(spec, str) or "=" not in spec:
        raise ConfigError(f"Bad factor spec {spec!r}: expected {accepted}.")
    name, _, rest = spec.partition("=")
    name = name.strip()
    parts = [p.strip() for p in rest.split(":")]
    if len(parts) not in (2, 3):
        raise ConfigError(f"Bad factor spec {spec!r}: expected {accepted}.")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(
            f"Bad factor spec {spec!r}: low and high must be numbers; expected {accepted}."
        ) from None
    units = parts[2] if len(parts) == 3 else ""
    try:
        return Factor(name, low, high, units)
    except ConfigError as exc:
        raise ConfigError(f"Bad factor spec {spec!r}: {exc}") from None


class FactorSpace:
    """An ordered set of factors: the design region and its coded coordinates.

    Parameters
    ----------
    factors : sequence of Factor or str
        Factors (or ``name=low:high[:units]`` specs); names must be distinct.
    """

    def __init__(self, factors: Iterable[Factor | str]):
        items = []
        for f in factors:
            if isinstance(f, str):
                f = parse_factor_spec(f)
            if not isinstance(f, Factor):
                raise ConfigError(
                    f"A FactorSpace takes Factor objects or 'name=low:high' strings. "
                    f"Got {f!r} instead."
                )
            items.append(f)
        if not items:
            raise ConfigError("A FactorSpace needs at least one factor. Got none.")
        names = [f.name for f in items]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ConfigError(f"Factor names must be distinct. Got {dupes} more than once.")
        self.factors: tuple[Factor, ...] = tuple(items)

    # --- container protocol -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.factors)

    def __iter__(self) -> Iterator[Factor]:
        return iter(self.factors)

    def __getitem__(self, key: int | str) -> Factor:
        if isinstance(key, str):
            for f in self.factors:
                if f.name == key:
                    return f
            raise ConfigError(f"Unknown factor {key!r}; the factors are {self.names}.")
        return self.factors[key]

    def __repr__(self) -> str:
        return f"FactorSpace([{', '.join(repr(f.to_spec()) for f in self.factors)}])"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FactorSpace) and self.factors == other.factors

    # --- properties ---------------------------------------------------------------------
    @property
    def k(self) -> int:
        """Number of factors."""
        return len(self.factors)

    @property
    def names(self) -> list[str]:
        """Factor names in order."""
        return [f.name for f in self.factors]

    @property
    def coded_names(self) -> list[str]:
        """Names of the coded columns, ``<name>_coded``."""
        return [f"{f.name}_coded" for f in self.factors]

    @property
    def bounds(self) -> list[tuple[float, float]]:
        """``[(low, high), ...]`` in actual units."""
        return [(f.low, f.high) for f in self.factors]

    @property
    def lows(self) -> np.ndarray:
        return np.array([f.low for f in self.factors])

    @property
    def highs(self) -> np.ndarray:
        return np.array([f.high for f in self.factors])

    @property
    def centre(self) -> np.ndarray:
        """Centre of the region, actual units, shape (k,)."""
        return np.array([f.centre for f in self.factors])

    @property
    def half_ranges(self) -> np.ndarray:
        return np.array([f.half_range for f in self.factors])

    # --- conversion ---------------------------------------------------------------------
    def _matrix(self, values, what: str) -> tuple[np.ndarray, bool]:
        """Values as an (n, k) float array; second item tells if the input was one point."""
        if isinstance(values, pd.DataFrame):
            missing = [n for n in self.names if n not in values.columns]
            if missing:
                raise DataError(
                    f"The {what} table lacks factor column(s) {missing}; "
                    f"it has {list(map(str, values.columns))}."
                )
            values = values[self.names]
            try:
                arr = values.to_numpy(dtype=float)
            except (TypeError, ValueError):
                raise DataError(f"The {what} table holds non-numeric factor values.") from None
            return arr, False
        if isinstance(values, dict):
            missing = [n for n in self.names if n not in values]
            if missing:
                raise ConfigError(f"The {what} point lacks factor(s) {missing}.")
            return np.array([[float(values[n]) for n in self.names]]), True
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"The {what} values must be numeric. Got {values!r} instead.") from None
        single = arr.ndim == 1 or arr.ndim == 0
        arr = np.atleast_2d(arr)
        if arr.ndim != 2 or arr.shape[1] != self.k:
            raise DataError(
                f"The {what} values must have shape (n, {self.k}) for factors {self.names}. "
                f"Got shape {np.shape(values)} instead."
            )
        return arr, single

    def to_coded(self, actual):
        """Actual -> coded units.

        Parameters
        ----------
        actual : DataFrame, dict, array of shape (n, k) or (k,)
            A DataFrame must hold one column per factor (other columns are ignored).

        Returns
        -------
        DataFrame with one column per factor (same index) for a DataFrame input, an array of
        shape (k,) for a dict or 1-D input, else an array of shape (n, k).
        """
        arr, single = self._matrix(actual, "actual")
        coded = (arr - self.centre) / self.half_ranges
        coded = np.where(arr == self.lows, -1.0, np.where(arr == self.highs, 1.0, coded))
        if isinstance(actual, pd.DataFrame):
            return pd.DataFrame(coded, columns=self.names, index=actual.index)
        return coded[0] if single else coded

    def to_actual(self, coded):
        """Coded -> actual units (same input and output forms as :meth:`to_coded`)."""
        if isinstance(coded, pd.DataFrame) and not all(n in coded.columns for n in self.names):
            # accept a table of <name>_coded columns too
            if all(c in coded.columns for c in self.coded_names):
                coded = coded[self.coded_names].set_axis(self.names, axis=1)
        arr, single = self._matrix(coded, "coded")
        actual = self.centre + arr * self.half_ranges
        # the range ends exactly, not to within rounding (0.35, not 0.35000000000000003)
        actual = np.where(arr == -1.0, self.lows, np.where(arr == 1.0, self.highs, actual))
        if isinstance(coded, pd.DataFrame):
            return pd.DataFrame(actual, columns=self.names, index=coded.index)
        return actual[0] if single else actual

    def contains(self, actual, *, tol: float = 1e-9) -> np.ndarray:
        """Boolean array: which points (actual units) lie inside the region (coded tolerance)."""
        arr, _ = self._matrix(actual, "actual")
        coded = (arr - self.centre) / self.half_ranges
        return np.all(np.abs(coded) <= 1.0 + tol, axis=1)

    @classmethod
    def from_specs(cls, specs: Sequence[str]) -> "FactorSpace":
        """Build from ``["A=0.35:0.45", "B=0.06:0.08:-"]``."""
        return cls([parse_factor_spec(s) for s in specs])
