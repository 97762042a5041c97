"""The one error hierarchy of doe-straw.

Every error the toolkit raises on purpose derives from :class:`DoeStrawError` and from the
builtin exception it refines, so callers can catch either.  This module imports nothing, so
the leaf packages ``backends`` and ``surrogates`` use it without depending on ``doe_straw``.
"""

from __future__ import annotations


class DoeStrawError(Exception):
    """Base of every error raised on purpose by doe-straw, backends and surrogates."""


# --- configuration and user input -------------------------------------------------------
class ConfigError(DoeStrawError, ValueError):
    """A value given by the user (argument, CLI option, campaign key) is not accepted."""


class DataError(DoeStrawError, ValueError):
    """Input data (a results table, measurements) is missing columns or holds bad cells."""


# --- surrogates and analysis -------------------------------------------------------------
class SurrogateError(DoeStrawError, ValueError):
    """A surrogate cannot be fitted or used with the data or parameters given."""


class NotFittedError(SurrogateError):
    """A surrogate was used before ``fit``."""


class InversionError(DoeStrawError, ValueError):
    """No factor values inside the design region reproduce the target."""


# --- backends ----------------------------------------------------------------------------
class BackendError(DoeStrawError, RuntimeError):
    """A DEM backend could not run a scene."""


class BackendNotFoundError(BackendError, FileNotFoundError):
    """The program behind a backend (for example ``liggghts``) is not installed or not found."""


class SceneError(BackendError, ValueError):
    """A scene is inconsistent (unknown material, missing contact pair, bad geometry)."""


class SimulationDiverged(BackendError):
    """A DEM run became unphysical (NaN, a body left the domain, excessive overlap)."""

    def __init__(self, message: str, *, cause: str = "", step: int = -1, time_s: float = float("nan")):
        super().__init__(message)
        self.cause = cause
        self.step = step
        self.time_s = time_s


class ExternalProgramError(BackendError):
    """An external DEM program failed; carries the offending line and the log path."""

    def __init__(self, message: str, *, line: str = "", log_path: str = ""):
        super().__init__(message)
        self.line = line
        self.log_path = log_path


__all__ = [
    "DoeStrawError",
    "ConfigError",
    "DataError",
    "SurrogateError",
    "NotFittedError",
    "InversionError",
    "BackendError",
    "BackendNotFoundError",
    "SceneError",
    "SimulationDiverged",
    "ExternalProgramError",
]
