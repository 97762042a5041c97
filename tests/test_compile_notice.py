"""The notice of the engine's first compile and the inter-process compile lock.

* ``test_simulate_notice_with_empty_cache`` (slow): ``doe-straw simulate drop --json`` with an
  empty ``NUMBA_CACHE_DIR`` compiles the engine and says so on stderr, stdout stays JSON; the
  same command again loads the cache and says nothing.  The first run compiles the engine:
  about 3 minutes on two shared cores.
* The lock, on a one-line kernel in a temporary module (no engine compile): two processes
  entering the guard together compile once, the second waits and loads the first one's
  cache; a process whose guarded block fails hands the compile to the waiting one.
* The guard without a lock file (read-only cache directory), the notice once per process,
  and the engine's entry points as the check expects them.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from backends.numba_engine import compile_cache
from backends.numba_engine.compile_cache import ENTRY_POINTS, CacheState, cache_state, compile_guard

ROOT = Path(__file__).resolve().parents[1]
NOTICE = "doe-straw: compiling the numba DEM engine"
WAITING = "doe-straw: another process is compiling"


def _env(cache_dir: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("NUMBA_DISABLE_JIT", None)
    return env


def _engine_sources() -> dict:
    """Modification times of the engine's sources (numba's cache is keyed by them)."""
    return {p: p.stat().st_mtime_ns for p in sorted((ROOT / "backends").rglob("*.py"))}


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("doe-straw")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "doe_straw.cli"]


# --- the real engine -------------------------------------------------------------------------------
@pytest.mark.slow
def test_simulate_notice_with_empty_cache(tmp_path):
    cache = tmp_path / "numba-cache"
    cmd = _cli() + ["simulate", "drop", "--json"]
    sources = _engine_sources()
    t0 = time.perf_counter()
    first = subprocess.run(cmd, cwd=ROOT, env=_env(cache), capture_output=True, text=True, timeout=3600)
    t_first = time.perf_counter() - t0
    assert first.returncode == 0, first.stderr
    assert first.stderr.count(NOTICE) == 1, first.stderr
    out = json.loads(first.stdout)
    assert out["test"] == "drop" and out["backend"] == "numba" and out["indices"]

    t0 = time.perf_counter()
    second = subprocess.run(cmd, cwd=ROOT, env=_env(cache), capture_output=True, text=True, timeout=3600)
    t_second = time.perf_counter() - t0
    print(f"first run (compile) {t_first:.1f} s, second run (cached) {t_second:.1f} s")
    assert second.returncode == 0, second.stderr
    if _engine_sources() != sources:  # an edit in between: the second run compiles again, rightly
        pytest.skip("the engine's sources changed while the test ran")
    assert NOTICE not in second.stderr and WAITING not in second.stderr, second.stderr
    assert json.loads(second.stdout)["indices"] == out["indices"]


def test_entry_points_are_cached_dispatchers():
    from backends.numba_engine import engine

    for name in ENTRY_POINTS:
        d = getattr(engine, name)
        assert hasattr(d, "py_func") and d._cache.cache_path, name
    state = cache_state()
    assert state.cache_dir is not None
    assert set(state.missing) <= set(ENTRY_POINTS)


# --- the lock, on a one-line kernel -----------------------------------------------------------------
KERNEL = """
from numba import njit


@njit(cache=True)
def twice(x):
    return 2.0 * x
"""

WORKER = """
import json, os, sys, time
from pathlib import Path

sys.path.insert(0, sys.argv[1])
import tinykernel
from backends.numba_engine.compile_cache import cache_state, compile_guard

mode, entered, release = sys.argv[2], Path(sys.argv[3]), Path(sys.argv[4])
if mode == "check":
    print(json.dumps({"missing": list(cache_state([tinykernel.twice]).missing)}))
    sys.exit(0)
compiling = None
try:
    with compile_guard(dispatchers=[tinykernel.twice], poll_s=0.05) as compiling:
        entered.write_text("in")
        deadline = time.time() + 120
        while mode != "run-now" and not release.exists() and time.time() < deadline:
            time.sleep(0.02)
        if mode == "fail":
            raise RuntimeError("the run failed before it compiled")
        assert tinykernel.twice(1.5) == 3.0
except RuntimeError:
    pass
s = tinykernel.twice.stats
print(json.dumps({"compiling": compiling, "hits": sum(s.cache_hits.values()),
                  "misses": sum(s.cache_misses.values())}))
"""


class _Worker:
    """A process running WORKER; stdout and stderr go to files (read while it runs)."""

    def __init__(self, tmp_path: Path, cache: Path, mode: str, name: str):
        self.entered = tmp_path / f"{name}.entered"
        self.release = tmp_path / f"{name}.release"
        self.out, self.err = tmp_path / f"{name}.out", tmp_path / f"{name}.err"
        cmd = [sys.executable, str(tmp_path / "worker.py"), str(tmp_path / "mod"), mode, str(self.entered),
               str(self.release)]
        with open(self.out, "w") as out, open(self.err, "w") as err:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, env=_env(cache), stdout=out, stderr=err)

    def wait_for(self, what, timeout: float = 120.0) -> None:
        """Until ``what()`` is true; fails if the process ends first."""
        deadline = time.time() + timeout
        while not what():
            if self.proc.poll() is not None:
                pytest.fail(f"worker ended early: {self.err.read_text()}")
            if time.time() > deadline:
                self.proc.kill()
                pytest.fail(f"worker timed out: {self.err.read_text()}")
            time.sleep(0.02)

    def stderr(self) -> str:
        return self.err.read_text()

    def finish(self) -> tuple[dict, str]:
        self.release.write_text("go")
        assert self.proc.wait(timeout=300) == 0, self.stderr()
        return json.loads(self.out.read_text().strip().splitlines()[-1]), self.stderr()


@pytest.fixture
def kernel_dirs(tmp_path):
    (tmp_path / "mod").mkdir()
    (tmp_path / "mod" / "tinykernel.py").write_text(KERNEL)
    (tmp_path / "worker.py").write_text(WORKER)
    return tmp_path, tmp_path / "cache"


def test_two_processes_compile_once(kernel_dirs):
    tmp_path, cache = kernel_dirs
    first = _Worker(tmp_path, cache, "run", "first")
    first.wait_for(first.entered.exists)              # the first one holds the lock
    second = _Worker(tmp_path, cache, "run", "second")
    second.wait_for(lambda: WAITING in second.stderr())
    r1, err1 = first.finish()
    r2, err2 = second.finish()

    assert r1 == {"compiling": True, "hits": 0, "misses": 1}
    assert err1.count(NOTICE) == 1 and WAITING not in err1
    # the second waited for the first one's cache and loaded it
    assert r2 == {"compiling": False, "hits": 1, "misses": 0}
    assert err2.count(WAITING) == 1 and NOTICE not in err2
    assert list(cache.rglob(compile_cache.LOCK_NAME))

    # the cache is valid afterwards: a third process loads it, silently
    r3, err3 = _Worker(tmp_path, cache, "run-now", "third").finish()
    assert r3 == {"compiling": False, "hits": 1, "misses": 0}
    assert err3 == ""

    # numba's source stamp: an edited module is not cached any more
    (tmp_path / "mod" / "tinykernel.py").write_text(KERNEL + "\n# edited\n")
    assert _Worker(tmp_path, cache, "check", "check").finish()[0] == {"missing": ["twice"]}


def test_waiting_process_compiles_when_the_first_fails(kernel_dirs):
    tmp_path, cache = kernel_dirs
    first = _Worker(tmp_path, cache, "fail", "first")
    first.wait_for(first.entered.exists)
    second = _Worker(tmp_path, cache, "run", "second")
    second.wait_for(lambda: WAITING in second.stderr())
    r1, err1 = first.finish()
    r2, err2 = second.finish()      # took the lock when the first one let it go
    assert r1 == {"compiling": True, "hits": 0, "misses": 0} and err1.count(NOTICE) == 1
    assert r2 == {"compiling": True, "hits": 0, "misses": 1}
    assert err2.count(WAITING) == 1 and err2.count(NOTICE) == 1


# --- no lock file, once per process -----------------------------------------------------------------
def test_guard_without_lock_still_notices(tmp_path, monkeypatch):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")  # the lock file cannot be created below it
    assert compile_cache._open_lock(not_a_dir) is None
    monkeypatch.setattr(compile_cache, "cache_state", lambda dispatchers=None: CacheState(not_a_dir, ("advance",)))
    monkeypatch.setitem(compile_cache._process, "noticed", False)
    err = io.StringIO()
    with compile_guard(stream=err) as compiling:
        assert compiling is True
        with compile_guard(stream=err) as nested:  # nested in the same thread: no second lock
            assert nested is False
    with compile_guard(stream=err) as again:
        assert again is True
    assert err.getvalue().count(NOTICE) == 1
    assert str(not_a_dir) in err.getvalue()


def test_guard_is_silent_when_cached(monkeypatch):
    monkeypatch.setattr(compile_cache, "cache_state", lambda dispatchers=None: CacheState(Path("/nonexistent"), ()))
    monkeypatch.setitem(compile_cache._process, "noticed", False)
    err = io.StringIO()
    with compile_guard(stream=err) as compiling:
        assert compiling is False
    assert err.getvalue() == ""


def test_lock_file_in_read_only_place_falls_back(tmp_path, monkeypatch):
    """A lock file that can only be opened read-only still locks (flock needs no write access)."""
    fcntl = pytest.importorskip("fcntl")
    (tmp_path / compile_cache.LOCK_NAME).write_text("")
    real_open = os.open

    def no_write(path, flags, *args):
        if flags & (os.O_RDWR | os.O_WRONLY | os.O_CREAT):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(compile_cache.os, "open", no_write)
    fd = compile_cache._open_lock(tmp_path)
    assert fd is not None
    monkeypatch.undo()
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
