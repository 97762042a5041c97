"""The first compilation of the engine: a notice on stderr and an inter-process lock.

The kernels are ``@njit(cache=True)``: the first run after an installation, an edit of the
engine or with an empty numba cache compiles them (about three minutes on two cores), every
later run loads them from numba's on-disk cache in a few seconds.  :func:`compile_guard`
wraps a run so that this wait is announced instead of silent, and so that processes started
together (campaign workers) compile once between them instead of once each.

Detection asks numba itself: each entry point's dispatcher holds the cache numba will use
(``dispatcher._cache``, whose locator picked ``NUMBA_CACHE_DIR``, the ``__pycache__`` next
to the modules or the user-wide fallback), and its index file (``*.nbi``) is read the way
numba reads it: an entry counts only if the index belongs to this numba version and to the
current source file (numba's source stamp), and was compiled for this CPU (the codegen's
magic tuple) from the current bytecode.  Only :data:`ENTRY_POINTS` are checked: every run
calls them, and their cached code contains the kernels they call.  If numba's internals do
not have the expected shape (another numba version), the check falls back to the presence
of the index files in the cache directory, and never prints a notice it cannot justify.

The lock is ``fcntl.flock`` on :data:`LOCK_NAME` in the cache directory, held by the process
that compiles for the whole guarded run.  A second process waits, polling the cache, and
goes on as soon as the entry points are cached, their data files written completely (or when
the lock is released, e.g. because the first run failed: it then compiles itself).  Where no
lock can be taken (read-only cache directory, no ``fcntl``, a file system without locks) the
guard goes on without one and still prints the notice; numba writes its cache files
atomically, so the worst case is two processes compiling the same code.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["ENTRY_POINTS", "EXPECTED_COMPILE_TIME", "LOCK_NAME", "CacheState", "cache_state", "compile_guard"]

ENTRY_POINTS = ("prime", "advance")
"""Names of the :mod:`.engine` dispatchers whose cache entries mean "compiled".

Every run calls both from Python; together they pull in all the force, neighbour and
integration kernels, so their compile is (nearly) the whole compile time.
"""

EXPECTED_COMPILE_TIME = "about 3 minutes on 2 cores, longer on a busy machine"
"""Shown in the notice.  Measured with ``doe-straw simulate drop`` and an empty
``NUMBA_CACHE_DIR`` on two shared cores: 175-190 s, 263 s with other jobs on the cores
(load 5-6); a later run takes a few seconds."""

LOCK_NAME = "numba_engine.compile.lock"
"""Lock file, created in the cache directory of the entry points."""

_local = threading.local()  # depth of nested guards in this thread
_process = {"noticed": False}  # the notice is printed once per process


@dataclass(frozen=True)
class CacheState:
    """What numba's cache holds for the engine's entry points.

    Attributes
    ----------
    cache_dir : pathlib.Path or None
        Directory numba reads and writes the entry points' cache files in (None when the
        functions are not cached, e.g. ``NUMBA_DISABLE_JIT=1``).
    missing : tuple of str
        Entry points without a usable cache entry: they will be compiled by the next run.
    """

    cache_dir: Path | None
    missing: tuple[str, ...]

    @property
    def needs_compile(self) -> bool:
        """True when the next run compiles (some entry point is not cached)."""
        return bool(self.missing)


def _entry_dispatchers() -> list:
    from . import engine

    out = []
    for name in ENTRY_POINTS:
        d = getattr(engine, name, None)
        if d is not None and hasattr(d, "py_func"):
            out.append(d)
    return out


def _cache_dir(dispatcher) -> Path | None:
    cache = getattr(dispatcher, "_cache", None)
    path = getattr(cache, "cache_path", None) or getattr(cache, "_cache_path", None)
    return Path(path) if path else None


def _index_files_exist(dispatcher) -> bool:
    """Fallback check: an index file of the function exists in its cache directory."""
    directory = _cache_dir(dispatcher)
    if directory is None:
        return True
    py_func = dispatcher.py_func
    module = Path(py_func.__code__.co_filename).stem
    qualname = getattr(py_func, "__qualname__", py_func.__name__)
    try:
        return any(directory.glob(f"{module}.{qualname}-*.nbi"))
    except OSError:
        return True


def _written_after_index(cache_file, data_name) -> bool:
    """Whether the data file exists and was written after the index file.

    numba saves a new entry's index before its data: an index entry whose data file is missing
    or older (a stale file of the same number) is still being written by another process.
    """
    try:
        data = os.stat(cache_file._data_path(data_name)).st_mtime_ns
        return data >= os.stat(cache_file._index_path).st_mtime_ns
    except (OSError, AttributeError, TypeError):
        return False


def _is_cached(dispatcher, settled: bool = False) -> bool:
    """Whether the next call of ``dispatcher`` loads (or already has) compiled code.

    ``settled`` also requires the entry's data file to be complete (:func:`_written_after_index`):
    used while another process is writing the cache.
    """
    if getattr(dispatcher, "overloads", None):
        return True  # compiled or loaded in this process already
    cache = getattr(dispatcher, "_cache", None)
    if cache is None or not hasattr(cache, "_cache_file"):  # NullCache: caching is off
        return True
    try:
        _, magic, code = cache._index_key(None, dispatcher.targetctx.codegen())
    except Exception:  # numba internals of another shape
        return not settled and _index_files_exist(dispatcher)
    try:
        index = cache._cache_file._load_index()
    except Exception:  # unreadable index (truncated, foreign pickle): numba recompiles
        return False
    return any(isinstance(key, tuple) and len(key) == 3 and key[1] == magic and key[2] == code
               and (not settled or _written_after_index(cache._cache_file, name))
               for key, name in index.items())


def cache_state(dispatchers: Sequence | None = None, *, settled: bool = False) -> CacheState:
    """Check numba's on-disk cache of the engine without compiling anything.

    Parameters
    ----------
    dispatchers : sequence of numba dispatchers, optional
        Functions to check instead of :data:`ENTRY_POINTS` (used by the tests).
    settled : bool
        Count an entry only when its data file is written completely, too (stricter; for a
        cache another process is writing).

    Returns
    -------
    CacheState
        The cache directory and the functions the next run would compile.
    """
    ds = _entry_dispatchers() if dispatchers is None else list(dispatchers)
    cache_dir = next((p for p in map(_cache_dir, ds) if p is not None), None)
    missing = tuple(d.py_func.__name__ for d in ds if not _is_cached(d, settled))
    return CacheState(cache_dir, missing)


def _open_lock(directory: Path | None) -> int | None:
    """File descriptor of the lock file, or None where it cannot be opened."""
    if fcntl is None or directory is None:
        return None
    path = directory / LOCK_NAME
    try:
        directory.mkdir(parents=True, exist_ok=True)
        return os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        pass
    try:  # read-only directory or another user's file: flock works on a read-only descriptor
        return os.open(path, os.O_RDONLY)
    except OSError:
        return None


def _say(stream, text: str) -> None:
    stream = sys.stderr if stream is None else stream
    try:
        print(text, file=stream, flush=True)
    except (OSError, ValueError):  # closed or broken stderr: the run matters more
        pass


def _acquire(fd: int, dispatchers, stream, poll_s: float) -> tuple[bool, CacheState]:
    """Take the lock, or wait until another process has filled the cache.

    Returns ``(locked, state)`` with the cache state after the wait.
    """
    announced = False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True, cache_state(dispatchers)
        except BlockingIOError:
            pass
        except OSError:  # no locks on this file system
            return False, cache_state(dispatchers)
        state = cache_state(dispatchers, settled=True)
        if not state.needs_compile:
            return False, state
        if not announced:
            _say(stream, f"doe-straw: another process is compiling the numba DEM engine into "
                         f"{state.cache_dir}; waiting for it ({EXPECTED_COMPILE_TIME}, once).")
            announced = True
        time.sleep(poll_s)


@contextlib.contextmanager
def compile_guard(*, stream=None, dispatchers: Sequence | None = None, poll_s: float = 0.5) -> Iterator[bool]:
    """Announce the engine's compile on stderr and let one process at a time do it.

    Wrap the code that runs the engine::

        with compile_guard():
            backend.run(scene)

    When the cache is complete this costs a few small file reads (none once the entry points
    are compiled or loaded in this process).  Otherwise the guard takes the lock in the
    cache directory (or waits for the process holding it, see the module docstring), prints
    the notice once per process, and holds the lock until the block ends.

    Parameters
    ----------
    stream : file-like, optional
        Where the notice goes (default ``sys.stderr``; never stdout, which may carry JSON).
    dispatchers : sequence of numba dispatchers, optional
        Functions whose cache decides, instead of :data:`ENTRY_POINTS` (used by the tests).
    poll_s : float
        Interval of the cache check while another process holds the lock, s.

    Yields
    ------
    bool
        True when the block is expected to compile.
    """
    if getattr(_local, "depth", 0):  # nested in a guard of this thread, which holds the lock
        yield False
        return
    state = cache_state(dispatchers)
    if not state.needs_compile:
        yield False
        return
    fd = _open_lock(state.cache_dir)
    locked = False
    _local.depth = getattr(_local, "depth", 0) + 1
    try:
        if fd is not None:
            locked, state = _acquire(fd, dispatchers, stream, poll_s)
        if state.needs_compile and not _process["noticed"]:
            _process["noticed"] = True
            where = f"; it is cached in {state.cache_dir}" if state.cache_dir else ""
            _say(stream, f"doe-straw: compiling the numba DEM engine (first run after installation, after an "
                         f"engine update or with an empty numba cache): {EXPECTED_COMPILE_TIME}, once{where}, "
                         f"and later runs start in seconds.")
        yield state.needs_compile
    finally:
        _local.depth -= 1
        if fd is not None:
            if locked:
                with contextlib.suppress(OSError):
                    fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
