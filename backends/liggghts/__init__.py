"""LIGGGHTS 3.8 backend: a scene becomes a LIGGGHTS input deck (script, STL meshes,
multi-sphere templates, body poses), the ``liggghts`` binary runs it, and the dumps are read
back into a :class:`backends.result.RunResult`.

See ``docs/liggghts.md`` for how each scene element maps to LIGGGHTS and for the known
differences from the EDEM-style contact model of the built-in engine.
"""

from .adapter import (ADAPTER_VERSION, ENV_VAR, INSTALL_HINT, LiggghtsBackend, RestitutionCalibration,
                      RestitutionMapping, calibrate_restitution_mapping, find_liggghts, flat_drop_restitution)
from .script import LIGGGHTS_LIMITS, ROLLING_MODELS, InputDeck, ScriptOptions, build_deck

__all__ = [
    "LiggghtsBackend",
    "ADAPTER_VERSION",
    "find_liggghts",
    "ENV_VAR",
    "INSTALL_HINT",
    "LIGGGHTS_LIMITS",
    "ROLLING_MODELS",
    "InputDeck",
    "ScriptOptions",
    "build_deck",
    "RestitutionCalibration",
    "RestitutionMapping",
    "calibrate_restitution_mapping",
    "flat_drop_restitution",
]
