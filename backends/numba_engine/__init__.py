"""Built-in Numba DEM engine (Hertz-Mindlin no slip, EDEM rolling friction, multi-sphere straw).

Use :class:`NumbaBackend`; see :mod:`.engine` for the run loop and :mod:`.forces` for the
damping-share and mesh-deduplication rules.

Numba's on-disk cache (``cache=True``) notices a change of a function's own source file but
not of the kernels it calls from sibling modules, so a stale compiled ``advance`` could
survive an edit of :mod:`.forces`.  On import, the package therefore hashes its sources and
drops its own cache files (``__pycache__/*.nbi``, ``*.nbc``) when the hash changed.

Importing the package also sets numba's threading-layer priority to OpenMP first (unless the
environment chooses a layer), see :func:`_prefer_openmp`.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def _drop_stale_numba_cache() -> None:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha1()
    for p in sorted(here.glob("*.py")):
        digest.update(p.name.encode())
        digest.update(p.read_bytes())
    cache = here / "__pycache__"
    stamp = cache / "numba_sources.sha1"
    new = digest.hexdigest()
    try:
        if stamp.read_text() == new:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(new)
    except OSError:  # read-only checkout: numba then compiles in memory or uses its own fallback
        pass


_drop_stale_numba_cache()


def _prefer_openmp() -> None:
    """Prefer numba's OpenMP threading layer (a parallel launch costs ~3 us there against
    ~20 us with TBB on the CI machine, and the engine launches three per step), unless the user
    chose a layer through NUMBA_THREADING_LAYER(_PRIORITY).  Falls back to TBB, then workqueue."""
    import os

    import numba

    if "NUMBA_THREADING_LAYER" in os.environ or "NUMBA_THREADING_LAYER_PRIORITY" in os.environ:
        return
    if getattr(numba.config, "THREADING_LAYER", "default") == "default":
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


_prefer_openmp()

from .engine import KERNEL_VERSION, NumbaBackend  # noqa: E402

__all__ = ["NumbaBackend", "KERNEL_VERSION"]
