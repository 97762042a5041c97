"""Virtual twins of the bench tests of BRIEF §3, runnable on any backend."""

from .base import Option, TestOutcome, VirtualTest, get_test, list_tests

__all__ = ["Option", "TestOutcome", "VirtualTest", "get_test", "list_tests"]
