"""Command-line interface of doe-straw (``doe-straw`` console script, ``python -m doe_straw.cli``)."""

from doe_straw.cli.main import COMMAND_MODULES, build_parser, main

__all__ = ["main", "build_parser", "COMMAND_MODULES"]
