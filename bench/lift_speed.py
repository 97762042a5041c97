"""Does the lift speed of the lifting-cylinder test change its angle of repose?  Full-size piles
at several lift speeds on replicate seeds, and an equivalence test of each faster speed against
the slowest.

    python bench/lift_speed.py [--speeds 0.01,0.02,0.05] [--seeds 1-5] [--workers 2]
                               [--out lift_speed.jsonl] [--json]

Each pile is the test at its defaults (the study's 100 x 65 mm tube, 1 000 five-sphere straws,
rice-straw parameters, the default estimator: silhouettes from ``n_views`` side views, with the
cone check) but for ``lift_speed_m_s`` and ``seed``; one engine thread per pile, ``--workers``
piles at a time, each in its own process.  Every finished pile is appended to ``--out`` as one
JSON line (angle, its within-pile SE, steps, wall time), and piles already there are not run
again, so the study can be stopped and extended with more seeds.

The decision rule: a faster speed may replace the slowest (the reference) only if its mean angle
is within 1.0 deg of the reference's, shown by ``|d| + t SE_d < 1.0 deg`` with ``d`` the
difference of the mean angles, ``SE_d = sqrt(s1^2/n1 + s2^2/n2)`` and ``t`` the one-sided 95 %
quantile of Student's t at the Welch-Satterthwaite degrees of freedom (the two one-sided tests
at alpha 0.05, i.e. the 90 % confidence interval of ``d`` inside +-1.0 deg).  ``not equivalent``
is decided when that interval lies wholly outside +-1.0 deg; otherwise the study is undecided
and needs more seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MARGIN_DEG = 1.0


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def worker(speed: float, seed: int) -> dict:
    """One pile in this process: its angle, SE, steps and wall time."""
    from backends.numba_engine import NumbaBackend
    from doe_straw.errors import DataError
    from doe_straw.virtual.base import get_test

    t0 = time.perf_counter()
    test = get_test("lifting-cylinder")
    row = {"lift_speed_m_s": speed, "seed": seed}
    try:
        out = test.run(NumbaBackend(threads=1), options={"lift_speed_m_s": speed, "seed": seed}, progress=False)
    except DataError as exc:
        row.update(error=str(exc), wall_s=time.perf_counter() - t0)
        return row
    d = out.diagnostics
    row.update(angle_deg=out.indices["angle_of_repose_deg"], se_deg=out.indices["angle_of_repose_se_deg"],
               sd_flanks_deg=out.indices["angle_of_repose_sd_deg"],
               retained_fraction=out.indices["retained_fraction"], steps=d["steps"],
               simulated_s=d["simulated_time_s"], at_rest=d["at_rest"], wall_s=time.perf_counter() - t0)
    return row


def decide(ref: list[float], other: list[float]) -> dict:
    """The equivalence rule of the module docstring for two lists of pile angles."""
    from scipy import stats

    n1, n2 = len(ref), len(other)
    out = {"n_ref": n1, "n": n2}
    if n1 < 2 or n2 < 2:
        return dict(out, verdict="undecided (fewer than 2 piles)")
    m1, m2 = statistics.fmean(ref), statistics.fmean(other)
    v1, v2 = statistics.variance(ref) / n1, statistics.variance(other) / n2
    se = math.sqrt(v1 + v2)
    df = (v1 + v2) ** 2 / (v1 ** 2 / (n1 - 1) + v2 ** 2 / (n2 - 1)) if v1 + v2 > 0 else float(n1 + n2 - 2)
    t = float(stats.t.ppf(0.95, df))
    d = m2 - m1
    lo, hi = d - t * se, d + t * se
    if abs(d) + t * se < MARGIN_DEG:
        verdict = "equivalent"
    elif lo >= MARGIN_DEG or hi <= -MARGIN_DEG:
        verdict = "not equivalent"
    else:
        verdict = "undecided"
    return dict(out, mean_ref_deg=m1, mean_deg=m2, difference_deg=d, se_difference_deg=se, df=df, t=t,
                ci90_low_deg=lo, ci90_high_deg=hi, bound_deg=abs(d) + t * se, verdict=verdict)


def summary(rows: list[dict], speeds: list[float]) -> dict:
    by = {s: [r for r in rows if r["lift_speed_m_s"] == s] for s in speeds}
    table = []
    for s in speeds:
        ok = [r["angle_deg"] for r in by[s] if "angle_deg" in r]
        table.append({"lift_speed_m_s": s, "piles": len(by[s]), "cones": len(ok),
                      "mean_deg": statistics.fmean(ok) if ok else None,
                      "sd_deg": statistics.stdev(ok) if len(ok) > 1 else None,
                      "mean_se_within_deg": statistics.fmean([r["se_deg"] for r in by[s] if "se_deg" in r]) if ok else None,
                      "median_wall_s": statistics.median([r["wall_s"] for r in by[s] if "angle_deg" in r]) if ok else None,
                      "median_steps": statistics.median([r["steps"] for r in by[s] if "steps" in r]) if ok else None})
    ref = min(speeds)
    ref_angles = [r["angle_deg"] for r in by[ref] if "angle_deg" in r]
    tests = {str(s): decide(ref_angles, [r["angle_deg"] for r in by[s] if "angle_deg" in r]) for s in speeds if s != ref}
    return {"reference_m_s": ref, "margin_deg": MARGIN_DEG, "speeds": table, "tests": tests}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", default="0.01,0.02,0.05")
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="lift_speed.jsonl")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(float(a.worker[0]), int(a.worker[1]))))
        return 0
    speeds = [float(s) for s in a.speeds.split(",")]
    seeds = _seeds(a.seeds)
    out = Path(a.out)
    rows = [json.loads(line) for line in out.read_text().splitlines() if line.strip()] if out.exists() else []
    done = {(r["lift_speed_m_s"], r["seed"]) for r in rows}
    # slowest piles first, so that the pool ends on short ones
    todo = [(s, k) for k in seeds for s in sorted(speeds) if (s, k) not in done]
    env = dict(os.environ, NUMBA_NUM_THREADS="1")

    def one(job):
        s, k = job
        p = subprocess.run([sys.executable, __file__, "--worker", str(s), str(k)], capture_output=True, text=True,
                           env=env, check=False)
        if p.returncode != 0:
            raise RuntimeError(f"pile at {s} m/s, seed {k} failed:\n{p.stderr[-2000:]}")
        row = json.loads(p.stdout.strip().splitlines()[-1])
        with out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"lift {s:g} m/s seed {k}: " + (f"{row['angle_deg']:.2f} deg (SE {row['se_deg']:.2f}), "
              f"{row['steps']} steps, {row['wall_s']:.0f} s" if "angle_deg" in row else row["error"][:120]),
              file=sys.stderr, flush=True)
        return row

    with ThreadPoolExecutor(max(1, a.workers)) as ex:
        rows.extend(ex.map(one, todo))
    res = summary(rows, speeds)
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"{'lift m/s':>9} {'piles':>6} {'cones':>6} {'mean deg':>9} {'SD deg':>7} {'SE in pile':>10} {'wall s':>7}")
    for r in res["speeds"]:
        f = lambda v, p=2: "-" if v is None else f"{v:.{p}f}"
        print(f"{r['lift_speed_m_s']:>9g} {r['piles']:>6} {r['cones']:>6} {f(r['mean_deg']):>9} {f(r['sd_deg']):>7} "
              f"{f(r['mean_se_within_deg']):>10} {f(r['median_wall_s'], 0):>7}")
    for s, t in res["tests"].items():
        if "difference_deg" in t:
            print(f"{s} m/s vs {res['reference_m_s']:g}: d = {t['difference_deg']:+.2f} deg, 90 % CI "
                  f"{t['ci90_low_deg']:+.2f} to {t['ci90_high_deg']:+.2f}, |d| + t SE = {t['bound_deg']:.2f} "
                  f"(< {MARGIN_DEG} needed): {t['verdict']}")
        else:
            print(f"{s} m/s: {t['verdict']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
