"""The project's bench and example scripts, which are files rather than modules of a package,
loaded as modules so that their tests can call their functions."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_script(relative_path: str):
    """Import ``ROOT / relative_path`` (e.g. ``"bench/lift_speed.py"``) as a fresh module."""
    path = ROOT / relative_path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
