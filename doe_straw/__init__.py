"""doe-straw: calibrate DEM contact parameters by design of experiments and surrogate models."""

__version__ = "0.1.0"
