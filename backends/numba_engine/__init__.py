"""Built-in Numba DEM engine (Hertz-Mindlin no slip, EDEM rolling friction, multi-sphere straw).

Use :class:`NumbaBackend`; see :mod:`.engine` for the run loop, :mod:`.forces` for the
damping-share and mesh-deduplication rules and :mod:`.presets` for the contact-model presets
(``NumbaBackend(contact_model="edem" | "edem-rvd" | "liggghts-cdt" | "liggghts-epsd2")``).

Numba's on-disk cache (``cache=True``) notices a change of a function's own source file but
not of the kernels it calls from sibling modules, so a stale compiled ``advance`` could
survive an edit of :mod:`.forces`.  On import, the package therefore hashes its sources and
drops its own cache files (``__pycache__/*.nbi``, ``*.nbc``) when the hash changed.

The first run after an installation (or with an empty numba cache) compiles the kernels for
minutes; wrap runs in :func:`compile_guard` (:mod:`.compile_cache`) to announce that on
stderr and to let concurrent processes compile once between them.

Threads: the package asks numba for its OpenMP threading layer first (``omp``, then ``tbb``,
then ``workqueue``) with a bounded spin before a waiting thread sleeps
(``OMP_WAIT_POLICY=PASSIVE`` and ``GOMP_SPINCOUNT=10000``, about 0.1 ms by libgomp's own
estimate of 100 000 spins a millisecond), unless ``NUMBA_THREADING_LAYER``,
``NUMBA_THREADING_LAYER_PRIORITY``, ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` is set in the
environment.  A step launches two parallel loops (contacts, body update), and how they reach
the threads decides whether two threads pay.  On the project's 2-core machine (numba 0.68.1,
Debian's TBB) a quick-size pile on two threads took 64-66 s under TBB, 15.8 s under passive
OpenMP and 21.5 s on one thread (``bench/threading_layers.py`` times the launches
themselves).  The full-size pile (``bench/pile.py --threads 2 --no-liggghts``, AMD EPYC, five
interleaved rounds, 2026-12-24) took 60.9 s (median) on one thread and on two: 39.5 s with
passive waits (1.54x), 35.6 s with 10 000 spins (1.71x), 36.1 s with 30 000 (3 rounds), 38.9 s
with 3 000; unbounded spinning (``OMP_WAIT_POLICY=ACTIVE``, 2 rounds) 46.5 s and 100 000 spins
46.8 s, slower than passive (likely the spinning thread taking from the working one).  Three
later rounds the same day gave 1.51x with the spin and the guard and 1.57x passive: the host
varies by the hour more than the settings do (README "Two threads on one pile").  Any spinning
collapses when another busy process shares the cores: two quick piles side by side, each on
two threads, took 95 s each with 10 000 spins against 24 s passive, which is why a run on
several threads also has a guard that drops it to one thread while two do not pay
(``engine._ThreadGuard``).  The layer, the policy and the guard choose how the work is
scheduled, never what is computed: the results are the same bits.  Set these before the
process's first parallel launch; :meth:`NumbaBackend.run` reports the layer in use and what the
guard did (``diagnostics.extra["threading_layer"]``, ``["thread_guard"]``).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def _drop_stale_numba_cache() -> None:
    here = Path(__file__).resolve().parent
    sources = sorted(here.glob("*.py")) + [here.parent / "detmath.py"]   # detmath's kernels are inlined too
    digest = hashlib.sha1()
    for p in sources:
        digest.update(p.name.encode())
        digest.update(p.read_bytes())
    new = digest.hexdigest()
    caches = [(here / "__pycache__", "*"), (here.parent / "__pycache__", "detmath*")]
    user_dir = os.environ.get("NUMBA_CACHE_DIR")
    if user_dir:   # numba mirrors the source tree below NUMBA_CACHE_DIR
        root = Path(user_dir)
        caches += [(d, "*") for d in root.glob("**/numba_engine") if d.is_dir()]
        caches += [(d, "detmath*") for d in root.glob("**/backends") if d.is_dir()]
    for cache, pattern in caches:
        stamp = cache / "numba_sources.sha1"
        try:
            if stamp.read_text() == new:
                continue
        except OSError:
            pass
        try:
            cache.mkdir(exist_ok=True)
            for f in list(cache.glob(pattern + ".nbi")) + list(cache.glob(pattern + ".nbc")):
                f.unlink(missing_ok=True)
            stamp.write_text(new)
        except OSError:  # read-only checkout: numba then compiles in memory or uses its own fallback
            pass


_drop_stale_numba_cache()


#: libgomp spins of a thread waiting at a barrier before it sleeps (package docstring)
OMP_SPIN_COUNT = 10_000


def _prefer_openmp() -> None:
    """Ask numba for its OpenMP threading layer with a bounded spin before a waiting thread
    sleeps (module docstring)."""
    if "NUMBA_THREADING_LAYER" in os.environ or "NUMBA_THREADING_LAYER_PRIORITY" in os.environ:
        return
    import numba

    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        # read by libgomp when numba loads it: spin about 0.1 ms at a barrier, then sleep
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        os.environ["GOMP_SPINCOUNT"] = str(OMP_SPIN_COUNT)
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


_prefer_openmp()



from .compile_cache import cache_state, compile_guard  # noqa: E402
from .engine import KERNEL_VERSION, NumbaBackend  # noqa: E402

__all__ = ["NumbaBackend", "KERNEL_VERSION", "cache_state", "compile_guard"]
