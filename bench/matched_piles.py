"""Matched pile agreement: the built-in engine under a LIGGGHTS preset against LIGGGHTS 3.8,
pile by pile on replicate seeds, until an equivalence test decides.

    python bench/matched_piles.py [--cases CASE[,CASE...]] [--presets cdt,epsd2]
                                  [--min-seeds 4] [--max-seeds 12] [--seed-step 2]
                                  [--workers 2] [--out matched_piles.jsonl] [--no-run] [--json]

For each case (a granular test at stated options) and each LIGGGHTS rolling model ``M`` in
``--presets``, the same pile is run on ``NumbaBackend(threads=1, contact_model="liggghts-M")``
and on ``LiggghtsBackend(rolling_model=M)`` (one process, one thread each), seeds 1, 2, ...,
at the rice-straw defaults (``default_parameters(rice_straw())``, the parameters of the
single-body matched table in docs/agreement.md).  The angle of repose is the test's default
estimator (lifting cylinder: silhouettes from 8 side views; side plate: 4 strips across the
box), with its cone and outflow checks: a pile the test refuses counts as a tried seed with no
value and is listed.

The comparison is Welch's two one-sided tests of the difference of the mean angles,
numba - LIGGGHTS, within +-1.5 deg at alpha 0.05 (``doe_straw.stats.difference_test``): the
90 % confidence interval of the difference inside +-1.5 deg.  Seeds are added ``--seed-step``
at a time to both engines from ``--min-seeds`` until that interval lies inside +-1.5 deg
("equivalent"), or wholly outside it ("different"), or ``--max-seeds`` is reached
("undecided": the interval straddles a bound).  Adding seeds until a test decides makes the
nominal 5 % error rates approximate; the table reports every seed run.

Every finished pile is appended to ``--out`` as one JSON line (case, engine and its version,
seed, options, angle, its within-pile SE, wall time, or the error), and piles already there at
the same options and engine versions are not run again,
so the study can be stopped and resumed, or extended with a larger ``--max-seeds``; ``--no-run``
prints the table of what is there.  The table is markdown (docs/agreement.md), ``--json`` the
same rows with every statistic.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "bench"):   # the package, and bench/agreement.py's backends
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

MARGIN_DEG = 1.5
ALPHA = 0.05
INDEX = "angle_of_repose_deg"


def _quick_pile_options() -> dict:
    """The lifting-cylinder options of the quick example's pile step (kept in step with it)."""
    import yaml

    cfg = yaml.safe_load((ROOT / "examples" / "rice_straw_quick.yaml").read_text())
    step = next(s for s in cfg["steps"] if s["test"] == "lifting-cylinder")
    return dict(step.get("options", {}))


# id -> (test, options, what the id means).  The full-size cylinder is the test's defaults (the
# study's 100 x 65 mm tube, 1 000 five-sphere straws) but lifted at 0.05 m/s instead of 0.01: a
# LIGGGHTS pile at 0.01 m/s takes about 15 min on this project's 2-core machine.  The 30 mm side
# plate runs at half the default time step on both engines (see its description).
CASES = {
    "lifting-cylinder-quick": ("lifting-cylinder", None, "the quick example's pile (600 three-sphere straws, "
                               "80 x 60 mm tube, lift 0.1 m/s)"),
    "side-plate-10mm": ("side-plate", {"straw_length_mm": 10.0}, "side plate, 10 mm straw, the test's defaults "
                        "(80 x 40 mm box, lift 0.05 m/s)"),
    "lifting-cylinder-full": ("lifting-cylinder", {"lift_speed_m_s": 0.05}, "full size (1 000 five-sphere "
                              "straws, 100 x 65 mm tube), lift 0.05 m/s"),
    "side-plate-30mm": ("side-plate", {"straw_length_mm": 30.0, "rayleigh_fraction": 0.1},
                        "side plate, 30 mm straw (19 spheres), the test's defaults (120 x 60 mm box, lift "
                        "0.05 m/s) but a time step of 10 % of the Rayleigh time: at the default 20 % LIGGGHTS "
                        "blows up on straws lying along a side wall (docs/agreement.md)"),
}


def case_options(case: str) -> dict:
    test, opts, _ = CASES[case]
    out = _quick_pile_options() if opts is None else dict(opts)
    if test == "lifting-cylinder":
        out["min_apex_ratio"] = 0.0      # the cone check is applied afterwards (worker)
    return out


def engines(model: str) -> tuple[str, str]:
    return f"numba-liggghts-{model}", f"liggghts-{model}"


def make_backend(engine: str):
    """``numba-liggghts-M``: the built-in engine under the preset; ``liggghts-M``: LIGGGHTS 3.8
    with rolling model M (bench/agreement.py's backends, one thread)."""
    from agreement import make_backend as agreement_backend

    return agreement_backend(engine if engine.startswith("numba-") else engine[len("liggghts-"):])


def worker(case: str, engine: str, seed: int) -> dict:
    """One pile in this process.  The lifting cylinder runs with its cone check off and the
    heap's apex ratio is read afterwards, so that a domed heap is counted, not lost."""
    from doe_straw.errors import DoeStrawError
    from doe_straw.virtual.base import get_test
    from doe_straw.virtual.repose import MIN_APEX_RATIO

    test, _, _ = CASES[case]
    opts = dict(case_options(case), seed=seed)
    backend = make_backend(engine)
    row = {"case": case, "engine": engine, "seed": seed, "options": opts, "version": backend.version()}
    t0 = time.perf_counter()
    try:
        out = get_test(test).run(backend, options=opts)   # parameters: the material's defaults
        row.update(angle_deg=float(out.indices[INDEX]),
                   se_deg=float(out.indices.get("angle_of_repose_se_deg", math.nan)))
        if "retained_fraction" in out.indices:   # the share of straws left in the box or on the disc
            row["retained_fraction"] = float(out.indices["retained_fraction"])
        if test == "lifting-cylinder":
            # the heap read again for its apex ratio (the indices do not carry it)
            c, r, _ = out.result.sphere_positions_m(out.scene.templates)
            R = out.scene.meta["base_radius_m"]
            cyl = get_test(test)
            res = cyl.measure_pile(*cyl.on_disc(c, r, R), R, out.options)
            row.update(apex_ratio=float(res.apex_ratio), cone=bool(res.apex_ratio >= MIN_APEX_RATIO))
    except DoeStrawError as exc:     # a pile the test cannot read, a body lost by LIGGGHTS: a result here
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t0
    return row


def decide(numba: list[float], liggghts: list[float]) -> dict:
    """Welch's TOST of numba - LIGGGHTS within +-MARGIN_DEG on the finite angles."""
    from doe_straw.stats import difference_test

    a = [v for v in numba if math.isfinite(v)]
    b = [v for v in liggghts if math.isfinite(v)]
    out = {"n_numba": len(a), "n_liggghts": len(b)}
    if len(a) < 2 or len(b) < 2:
        return dict(out, verdict="undecided")
    dt = difference_test(a, b, tolerance=MARGIN_DEG, alpha=ALPHA)
    lo, hi = dt.ci_low, dt.ci_high
    verdict = ("equivalent" if -MARGIN_DEG < lo and hi < MARGIN_DEG
               else "different" if lo > MARGIN_DEG or hi < -MARGIN_DEG else "undecided")
    return dict(out, verdict=verdict, mean_numba=dt.mean_simulated, sd_numba=dt.sd_simulated,
                mean_liggghts=dt.mean_measured, sd_liggghts=dt.sd_measured, difference=dt.mean_difference,
                ci_level=dt.ci_level, ci_low=lo, ci_high=hi, tost_p=dt.tost_p, p=dt.p,
                seeds_for_80_power=seeds_for_power(dt.sd_simulated, dt.sd_measured))


def seeds_for_power(sd_numba: float, sd_liggghts: float, most: int = 200) -> int | None:
    """Seeds per engine that give Welch's TOST within +-MARGIN_DEG 80 % power at a true difference
    of 0 and these SDs (``doe_straw.stats.welch_tost_power``); None above ``most``."""
    import numpy as np

    from doe_straw.stats import welch_tost_power

    if not (sd_numba > 0 and sd_liggghts > 0):
        return None
    n = np.arange(2, most + 1)
    hit = np.nonzero(welch_tost_power(MARGIN_DEG, sd_numba, n, sd_liggghts, n, ALPHA) >= 0.8)[0]
    return int(n[hit[0]]) if hit.size else None


def _angles(rows, case, engine, seeds, cones_only=False) -> list[float]:
    by_seed = {r["seed"]: (r.get("angle_deg", math.nan) if r.get("cone", True) or not cones_only else math.nan)
               for r in rows if r["case"] == case and r["engine"] == engine}
    return [by_seed[s] for s in seeds if s in by_seed]


def summarise(rows: list[dict], cases, models) -> list[dict]:
    out = []
    for case in cases:
        for m in models:
            ours, theirs = engines(m)
            # only seeds both engines have run enter the test (a study stopped mid-round)
            ran = {e: {r["seed"] for r in rows if r["case"] == case and r["engine"] == e} for e in (ours, theirs)}
            both = sorted(ran[ours] & ran[theirs])
            res = {"case": case, "model": m, "seeds": both,
                   "numba": _angles(rows, case, ours, both), "liggghts": _angles(rows, case, theirs, both)}
            res.update(decide(res["numba"], res["liggghts"]))
            if CASES[case][0] == "lifting-cylinder":
                # the same comparison on the heaps the test's cone check would accept
                res["domed"] = {side: sum(1 for r in rows if r["case"] == case and r["engine"] == eng
                                          and r["seed"] in both and r.get("cone") is False)
                                for side, eng in (("numba", ours), ("liggghts", theirs))}
                res["cones_only"] = decide(_angles(rows, case, ours, both, True),
                                           _angles(rows, case, theirs, both, True))
            res["errors"] = [f"{r['engine']} seed {r['seed']}: {r['error'][:200]}" for r in rows
                             if r["case"] == case and r["engine"] in (ours, theirs) and r["seed"] in both
                             and "error" in r]
            for side, eng in (("numba", ours), ("liggghts", theirs)):
                w = [r["wall_s"] for r in rows if r["case"] == case and r["engine"] == eng and r["seed"] in both]
                res[f"wall_s_{side}"] = statistics.median(w) if w else math.nan
            out.append(res)
    return out


def _f(v, nd=2) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _md_row(r: dict, label: str, d: dict, domed: str) -> str:
    ci = f"{_f(d.get('ci_low'))} to {_f(d.get('ci_high'))}" if "ci_low" in d else "–"
    return (f"| {r['case']}{label} | {r['model']} | {len(r['seeds'])} ({d['n_numba']} / {d['n_liggghts']}) | "
            f"{_f(d.get('mean_numba'))} ± {_f(d.get('sd_numba'))} | {_f(d.get('mean_liggghts'))} ± "
            f"{_f(d.get('sd_liggghts'))} | {_f(d.get('difference'))} | {ci} | {_f(d.get('tost_p'), 3)} | "
            f"{d['verdict']} | {d.get('seeds_for_80_power') or '–'} | {domed} | {_f(r['wall_s_numba'], 0)} / {_f(r['wall_s_liggghts'], 0)} |")


def markdown(summary: list[dict]) -> str:
    lines = ["| pile | LIGGGHTS model | seeds (angles numba / LIGGGHTS) | numba preset mean ± SD ° | "
             "LIGGGHTS mean ± SD ° | difference ° | 90 % CI ° | TOST p | within ±1.5° | seeds for 80 % power | "
             "domed heaps (numba / LIGGGHTS) | s per pile (numba / LIGGGHTS) |",
             "|" + "---|" * 12]
    for r in summary:
        domed = f"{r['domed']['numba']} / {r['domed']['liggghts']}" if "domed" in r else "–"
        lines.append(_md_row(r, "", r, domed))
        if "cones_only" in r and (r["domed"]["numba"] or r["domed"]["liggghts"]):
            lines.append(_md_row(r, ", cones only", r["cones_only"], "–"))
    return "\n".join(lines)


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated, of: " + ", ".join(CASES))
    ap.add_argument("--presets", default="cdt,epsd2", help="LIGGGHTS rolling models: cdt, epsd2")
    ap.add_argument("--min-seeds", type=int, default=4)
    ap.add_argument("--max-seeds", type=int, default=12)
    ap.add_argument("--seed-step", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="matched_piles.jsonl")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-run", action="store_true", help="only summarise the piles already in --out")
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.worker[0], a.worker[1], int(a.worker[2]))))
        return 0
    cases = [c for c in a.cases.split(",") if c]
    models = [m for m in a.presets.split(",") if m]
    bad = [c for c in cases if c not in CASES] + [m for m in models if m not in ("cdt", "epsd2")]
    if bad or not cases or not models:
        print(f"error: unknown case or preset {bad}; cases: {', '.join(CASES)}; presets: cdt, epsd2",
              file=sys.stderr)
        return 2
    if not 2 <= a.min_seeds <= a.max_seeds or a.seed_step < 1:
        print(f"error: need 2 <= --min-seeds ({a.min_seeds}) <= --max-seeds ({a.max_seeds}) and --seed-step "
              f">= 1 ({a.seed_step})", file=sys.stderr)
        return 2
    out = Path(a.out)
    rows = [json.loads(line) for line in out.read_text().splitlines() if line.strip()] if out.exists() else []
    # a pile is reused only at the options and the engine version it was run with (an example's
    # options or an engine's results may have changed since)
    versions = {e: make_backend(e).version() for m in models for e in engines(m)}
    rows = [r for r in rows if r.get("case") in CASES and r.get("engine") in versions
            and r.get("version") == versions[r["engine"]]
            and r.get("options") == dict(case_options(r["case"]), seed=r["seed"])]
    commit = _commit()
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    t_start = time.perf_counter()

    def one(job):
        case, eng, seed = job
        p = subprocess.run([sys.executable, __file__, "--worker", case, eng, str(seed)], capture_output=True,
                           text=True, env=env, check=False)
        if p.returncode != 0:
            raise RuntimeError(f"{case} {eng} seed {seed} failed:\n{p.stderr[-2000:]}")
        row = json.loads(p.stdout.strip().splitlines()[-1])
        row["commit"] = commit
        with out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        val = f"{row['angle_deg']:.2f} deg" if "angle_deg" in row else row["error"][:100]
        print(f"{case} {eng} seed {seed}: {val}, {row['wall_s']:.0f} s "
              f"({time.perf_counter() - t_start:.0f} s in)", file=sys.stderr, flush=True)
        return row

    for case in [] if a.no_run else cases:
        n = {m: a.min_seeds for m in models}
        reported: set[str] = set()
        while True:
            done = {(r["engine"], r["seed"]) for r in rows if r["case"] == case}
            todo = [(case, eng, s) for m in models for s in range(1, n[m] + 1) for eng in engines(m)
                    if (eng, s) not in done]
            # LIGGGHTS piles first: they are the longer ones, so the pool ends on short ones
            todo.sort(key=lambda j: (j[2], not j[1].startswith("liggghts")))
            if todo:
                with ThreadPoolExecutor(max(1, a.workers)) as ex:
                    rows.extend(ex.map(one, todo))
            grow = False
            for res in summarise(rows, [case], models):
                m = res["model"]
                if m in reported:
                    continue
                if res["verdict"] == "undecided" and n[m] < a.max_seeds:
                    n[m] = min(n[m] + a.seed_step, a.max_seeds)
                    grow = True
                else:
                    reported.add(m)
                    print(f"{case} {m}: {res['verdict']} after {len(res['seeds'])} seeds", file=sys.stderr,
                          flush=True)
            if not grow:
                break
    summary = summarise(rows, cases, models)
    meta = {"commit": commit, "machine": f"{platform.machine()} {os.cpu_count()} cores",
            "date": time.strftime("%Y-%m-%d"), "margin_deg": MARGIN_DEG, "alpha": ALPHA,
            "cases": {c: {"test": CASES[c][0], "options": case_options(c), "about": CASES[c][2]} for c in cases},
            "wall_s": time.perf_counter() - t_start}
    if a.json:
        print(json.dumps({"meta": meta, "rows": summary}, indent=1))
    else:
        print(markdown(summary))
        for r in summary:
            for e in r["errors"]:
                print(f"- {r['case']}: {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
