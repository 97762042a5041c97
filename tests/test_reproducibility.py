"""Reproducibility of a run across machines (known issue, docs/validation.md 4.2).

The engine's loops are exact IEEE arithmetic (no fused multiply-add, no reassociation), so a
seed should give the same pile on every machine.  It does not yet: packing a scene into the
engine's arrays normalises the body quaternions with ``np.linalg.norm`` and places the spheres
with matrix products, which go through OpenBLAS, and OpenBLAS picks its kernels by CPU.  Forcing
another kernel on the same machine (``OPENBLAS_CORETYPE=Prescott``) changes the packed body
orientations and sphere positions in their last bits, and a heap amplifies that into another
pile (measured: the 250-straw pile at mu_s 0.2 gave 30.1 deg by slabs instead of 20.1 deg).

The test below is a strict expected failure: when packing no longer depends on the BLAS kernel
it passes, pytest reports that as an error, and the mark (and the slow marks on the
machine-dependent pile tests in test_virtual_numba.py) can go.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PACK_AND_HASH = """
import hashlib
import numpy as np
from backends.insertion import realize_bodies
from backends.numba_engine import engine as E
from doe_straw.virtual import get_test
scene = get_test("lifting-cylinder").scene(options={"n_straws": 40, "n_spheres": 3, "tube_inner_diameter_mm": 60.0,
                                                    "tube_height_mm": 35.0, "seed": 1})
st = E._pack(scene, realize_bodies(scene), E.NumbaBackend(threads=1), 1)
h = hashlib.sha1()
for a in (*st.B, *st.S):
    h.update(np.ascontiguousarray(a).tobytes())
print(h.hexdigest())
"""


def _packed_hash(coretype):
    env = dict(os.environ)
    env.pop("OPENBLAS_CORETYPE", None)
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    out = subprocess.run([sys.executable, "-c", PACK_AND_HASH], capture_output=True, text=True, cwd=ROOT, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]


@pytest.mark.xfail(strict=True, reason="known issue: NumbaBackend._pack goes through OpenBLAS (np.linalg.norm, "
                                       "matrix products), whose kernels round differently per CPU")
def test_packed_scene_does_not_depend_on_the_blas_kernel():
    assert _packed_hash(None) == _packed_hash("Prescott")
