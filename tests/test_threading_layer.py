"""The engine's choice of numba threading layer (backends/numba_engine/__init__.py).

A step makes two parallel launches, so their cost decides whether two threads pay: the engine
asks for OpenMP with a bounded spin before a waiting thread sleeps (passive waits after
``GOMP_SPINCOUNT`` spins), and leaves a user's own choice alone.  Each case runs in a
fresh interpreter, since numba fixes its layer at the process's first parallel launch.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, os
import numpy as np
import numba
from numba import njit, prange
import backends.numba_engine

@njit(parallel=True)
def f(a):
    for i in prange(a.shape[0]):
        a[i] += 1.0

f(np.zeros(8))
print(json.dumps({"layer": numba.threading_layer(), "wait": os.environ.get("OMP_WAIT_POLICY"),
                  "spin": os.environ.get("GOMP_SPINCOUNT")}))
"""


def _probe(**env_changes) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY", "OMP_WAIT_POLICY",
                        "GOMP_SPINCOUNT")}
    env.update(env_changes)
    p = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _omp_available() -> bool:
    code = ("import numpy as np, numba\nfrom numba import njit, prange\n@njit(parallel=True)\ndef f(a):\n"
            "    for i in prange(a.shape[0]):\n        a[i] += 1.0\nf(np.zeros(4))\n")
    env = dict(os.environ, NUMBA_THREADING_LAYER="omp")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=300).returncode == 0


def test_the_engine_asks_for_openmp_with_a_bounded_spin():
    if not _omp_available():
        pytest.skip("numba's OpenMP threading layer cannot load here (no libgomp)")
    from backends.numba_engine import OMP_SPIN_COUNT

    assert _probe() == {"layer": "omp", "wait": "PASSIVE", "spin": str(OMP_SPIN_COUNT)}


def test_a_users_choice_of_layer_and_wait_policy_is_kept():
    assert _probe(NUMBA_THREADING_LAYER="workqueue") == {"layer": "workqueue", "wait": None, "spin": None}
    if _omp_available():
        assert _probe(OMP_WAIT_POLICY="ACTIVE") == {"layer": "omp", "wait": "ACTIVE", "spin": None}
        assert _probe(OMP_WAIT_POLICY="PASSIVE") == {"layer": "omp", "wait": "PASSIVE", "spin": None}
        assert _probe(GOMP_SPINCOUNT="500") == {"layer": "omp", "wait": None, "spin": "500"}
