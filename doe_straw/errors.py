"""Errors of doe-straw (re-exported from the dependency-free module :mod:`straw_errors`)."""

from straw_errors import *  # noqa: F401,F403
from straw_errors import __all__  # noqa: F401
