"""A seed gives the same run on every machine (docs/validation.md 4.2).

A heap is chaotic: a last-bit difference in one packed position becomes another pile within
a fraction of a second (measured before the packing was made exact: the 250-straw pile at
mu_s 0.2 gave 30.1 deg by slabs under ``OPENBLAS_CORETYPE=Prescott`` and 20.1 deg under the
default kernel).  Each test below runs the same computation in two subprocesses that differ
in one thing a CPU decides, and compares hashes of the packed scene, of a short run's final
state and of a small pile's indices:

* the BLAS kernel (``OPENBLAS_CORETYPE``);
* NumPy's SIMD dispatch (``NPY_DISABLE_CPU_FEATURES`` dropping every dispatched feature set
  above the build's baseline, AVX2 and up on x86-64);
* the code Numba generates (``NUMBA_CPU_NAME=generic``, its own cache directory);
* the C library's FMA or plain builds of ``sin``, ``cos``, ``exp``, ``log`` (``GLIBC_TUNABLES``).

Each first runs a control computation that does change between its two settings (a BLAS dot
product, a float32 NumPy sine, a fast-math Numba multiply-add, ``math.sin``), and skips, with that
reason, where it does not (no OpenBLAS, a CPU without those features or without FMA, another
C library).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCENE = """
from doe_straw.virtual import get_test
OPTIONS = {"n_straws": 120, "n_spheres": 3, "tube_inner_diameter_mm": 50.0, "tube_height_mm": 30.0, "seed": 1,
           "lift_speed_m_s": 0.1, "fill_max_s": 0.3, "settle_max_s": 0.3}
"""

# the packed arrays, the state after 0.05 s of filling, and a whole small pile's indices
RUN_AND_HASH = SCENE + """
import dataclasses, hashlib, json
import numpy as np
from backends.insertion import realize_bodies
from backends.numba_engine import NumbaBackend, engine as E

def digest(arrays):
    h = hashlib.sha1()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()

test = get_test("lifting-cylinder")
scene = test.scene(options=OPTIONS)
st = E._pack(scene, realize_bodies(scene), NumbaBackend(threads=1), 1)
print("packed", digest((*st.B, *st.S, *st.W)))
short = dataclasses.replace(scene, stages=[dataclasses.replace(scene.stages[0], duration_s=0.05, stop=None)])
r = NumbaBackend(threads=1).run(short, progress=False)
print("state", digest((r.positions_m[-1], r.quaternions[-1], r.velocities_m_s[-1], r.angular_velocities_rad_s[-1])))
out = test.run(NumbaBackend(threads=1), options=OPTIONS, progress=False)
print("indices", json.dumps(out.indices, sort_keys=True))
"""

BLAS_CONTROL = """
import numpy as np
x = np.random.default_rng(0).uniform(size=100_000)
print(repr(float(x @ x)))
"""

NUMPY_CONTROL = """
import hashlib
import numpy as np
x = np.random.default_rng(0).uniform(-10, 10, 100_000).astype(np.float32)
print(hashlib.sha1(np.sin(x).tobytes()).hexdigest(), hashlib.sha1(np.exp(x / 4).tobytes()).hexdigest())
"""

NUMBA_CONTROL = """
import hashlib
import numpy as np
from numba import njit

@njit(fastmath=True)
def axpy(a, b, c, out):
    for i in range(a.shape[0]):
        out[i] = a[i] * b[i] + c[i]   # fused into one FMA where the target CPU has it

rng = np.random.default_rng(0)
a, b, c = rng.uniform(size=(3, 100_000))
out = np.empty_like(a)
axpy(a, b, c, out)
print(hashlib.sha1(out.tobytes()).hexdigest())
"""

LIBM_CONTROL = """
import hashlib, math, struct
h = hashlib.sha1()
for k in range(1, 200_000):
    x = k * 3.0e-5 * (1 if k % 2 else -7)
    h.update(struct.pack("ddd", math.sin(x), math.exp(x / 9), math.log(abs(x))))
print(h.hexdigest())
"""


def _run(code: str, env_set: dict[str, str], timeout: float = 900) -> list[str]:
    env = dict(os.environ)
    for k in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NUMBA_CPU_NAME", "GLIBC_TUNABLES"):
        env.pop(k, None)
    env.update(env_set)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                         timeout=timeout)
    if out.returncode != 0:
        raise AssertionError(f"subprocess failed under {env_set}:\n{out.stderr[-3000:]}")
    return [ln for ln in out.stdout.strip().splitlines() if ln]


def _compare(control: str, setting: dict[str, str], reason: str, base: dict[str, str] | None = None) -> None:
    base = base or {}
    if _run(control, base) == _run(control, setting):
        pytest.skip(f"the control computation is the same under {setting}: {reason}")
    a = _run(RUN_AND_HASH, base)
    b = _run(RUN_AND_HASH, setting)
    assert [ln.split(" ", 1)[0] for ln in a] == ["packed", "state", "indices"]
    assert a == b, f"default: {a}\n{setting}: {b}"


def _numpy_dispatched_features() -> list[str]:
    import numpy as np

    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # NumPy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    del np
    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def test_run_does_not_depend_on_the_blas_kernel():
    _compare(BLAS_CONTROL, {"OPENBLAS_CORETYPE": "Prescott"},
             "this NumPy's BLAS is not OpenBLAS, or the CPU's kernel is Prescott already")


def test_run_does_not_depend_on_numpy_simd_dispatch():
    feats = _numpy_dispatched_features()
    if not feats:
        pytest.skip("this CPU has none of NumPy's dispatched SIMD feature sets")
    _compare(NUMPY_CONTROL, {"NPY_DISABLE_CPU_FEATURES": " ".join(feats)},
             f"NumPy's dispatched kernels ({feats}) round like the baseline ones here")


def test_run_does_not_depend_on_numba_code_generation(tmp_path):
    # its own cache: the engine is compiled for a generic x86-64 (SSE2) here, a few minutes
    _compare(NUMBA_CONTROL, {"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(tmp_path / "numba-generic")},
             "the host CPU has no FMA either, so Numba's code for it rounds as generic x86-64 code")


def test_run_does_not_depend_on_the_c_math_library_build():
    if not sys.platform.startswith("linux"):
        pytest.skip("GLIBC_TUNABLES is glibc's")
    _compare(LIBM_CONTROL, {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F"},
             "the C library has no FMA builds of sin, exp and log, or this CPU has no FMA")


def test_run_does_not_depend_on_the_thread_count():
    """A scene above the parallel threshold always runs the same chunks, on 1 or 2 threads."""
    import dataclasses
    import hashlib

    import numpy as np

    from backends.numba_engine import NumbaBackend
    from backends.numba_engine.engine import PARALLEL_MIN_SPHERES
    from doe_straw.virtual import get_test

    scene = get_test("lifting-cylinder").scene(options={"n_straws": 250, "n_spheres": 3, "seed": 3,
                                                        "tube_inner_diameter_mm": 60.0, "tube_height_mm": 35.0})
    assert sum(scene.templates["straw"].n_spheres * f.count for f in scene.fills) >= PARALLEL_MIN_SPHERES
    scene = dataclasses.replace(scene, stages=[dataclasses.replace(scene.stages[0], duration_s=0.04, stop=None)])
    hashes = []
    for threads in (1, 2):
        r = NumbaBackend(threads=threads).run(scene, progress=False)
        assert r.diagnostics.extra["parallel_kernels"]
        assert r.diagnostics.extra["threading_layer"] in ("omp", "tbb", "workqueue")
        hashes.append(hashlib.sha1(np.ascontiguousarray(r.positions_m[-1]).tobytes()
                                   + np.ascontiguousarray(r.quaternions[-1]).tobytes()).hexdigest())
    assert hashes[0] == hashes[1]
