"""What a parallel launch costs under each of numba's threading layers.

    python bench/threading_layers.py [--launches 2000] [--json]

A step of the built-in engine launches two parallel loops (contacts, body update), so the
cost of a launch adds to every step of a multi-threaded run.  For each layer (``omp`` with
OpenMP's default, passive and active wait policies, ``tbb``, ``workqueue``) and for 1 and 2
threads, a fresh interpreter times an empty ``prange`` loop over 8 items launched from compiled
code, ``--launches`` times, best of 3 blocks; a layer that cannot load here is reported as
unavailable.  ``--json`` prints ``{"rows": [{"layer", "wait_policy", "threads", "us_per_launch"}]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

PROBE = """
import json, sys, time
import numpy as np
import numba
from numba import njit, prange

@njit(parallel=True)
def body(a):
    for i in prange(a.shape[0]):
        a[i] += 1.0

@njit
def launches(a, n):
    for _ in range(n):
        body(a)

threads, n = int(sys.argv[1]), int(sys.argv[2])
numba.set_num_threads(threads)
a = np.zeros(8)
launches(a, 1)
ts = []
for _ in range(3):
    t0 = time.perf_counter()
    launches(a, n)
    ts.append(time.perf_counter() - t0)
print(json.dumps({"layer": numba.threading_layer(), "us_per_launch": min(ts) / n * 1e6}))
"""

CASES = [("omp", None), ("omp", "PASSIVE"), ("omp", "ACTIVE"), ("tbb", None), ("workqueue", None)]


def measure(layer: str, wait: str | None, threads: int, launches: int) -> float | None:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_THREADING_LAYER_PRIORITY", "OMP_WAIT_POLICY")}
    env["NUMBA_THREADING_LAYER"] = layer
    if wait:
        env["OMP_WAIT_POLICY"] = wait
    p = subprocess.run([sys.executable, "-c", PROBE, str(threads), str(launches)], env=env,
                       capture_output=True, text=True, timeout=600)
    if p.returncode != 0:
        return None
    return float(json.loads(p.stdout.strip().splitlines()[-1])["us_per_launch"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--launches", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for layer, wait in CASES:
        for threads in (1, 2):
            rows.append({"layer": layer, "wait_policy": wait or "default", "threads": threads,
                         "us_per_launch": measure(layer, wait, threads, args.launches)})
    if args.json:
        print(json.dumps({"launches": args.launches, "load_average": os.getloadavg()[0], "rows": rows}))
        return 0
    print(f"an empty prange launch from compiled code, best of 3 blocks of {args.launches}")
    print(f"{'layer':10s} {'wait policy':12s} {'threads':>7s} {'us per launch':>14s}")
    for r in rows:
        v = "unavailable" if r["us_per_launch"] is None else f"{r['us_per_launch']:.1f}"
        print(f"{r['layer']:10s} {r['wait_policy']:12s} {r['threads']:7d} {v:>14s}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
