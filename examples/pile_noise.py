"""Seed-to-seed scatter of the angle of repose of the lifting-cylinder pile, by estimator.

Runs the lifting-cylinder test on the built-in engine for several seeds at one parameter set,
keeps each pile's final sphere positions (``--out`` directory, one ``.npz`` per seed, reused
on a second call), and reads every pile with three estimators on the same positions:
``slabs`` (four centre sections), ``silhouettes`` (two perpendicular side views) and ``views``
(``n_views`` side views round the pile).  Prints a table of the angles and their mean and SD
over the seeds (``--json`` for a machine-readable copy).

    python examples/pile_noise.py --size quick --seeds 10 --workers 2
    python examples/pile_noise.py --size full --seeds 5 --lift-speed 0.05 --workers 2
    python examples/pile_noise.py --size quick --seeds 10 --param straw-steel.rolling_friction=0.14672
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

def quick_options() -> dict:
    """The pile options of examples/rice_straw_quick.yaml's mu_2 step."""
    import yaml

    cfg = yaml.safe_load((Path(__file__).with_name("rice_straw_quick.yaml")).read_text())
    step = next(s for s in cfg["steps"] if s.get("test") == "lifting-cylinder")
    return dict(step.get("options", {}))


def run_tag(size: str, mu_s: float, mu_r: float, opts: dict, extra: dict) -> str:
    """The folder name of a parameter set's piles: the settings spelt out, or, where that would
    pass 120 characters (a file name has at most 255 bytes), the size and straw-straw values
    followed by a digest of the whole."""
    tag = "_".join([size, f"mus{mu_s:g}", f"mur{mu_r:g}"] + [f"{k}{v}" for k, v in sorted(opts.items())]
                   + [f"{k}{v:g}" for k, v in sorted(extra.items())])
    if len(tag) > 120:
        tag = f"{size}_mus{mu_s:g}_mur{mu_r:g}_{hashlib.sha256(tag.encode()).hexdigest()[:16]}"
    return tag


def run_one(job: dict) -> dict:
    from backends.numba_engine import NumbaBackend
    from doe_straw.virtual import get_test

    path = Path(job["path"])
    if path.exists():
        with np.load(path) as z:
            return {"seed": job["seed"], "path": str(path), "wall_s": float(z["wall_s"])}
    t0 = time.perf_counter()
    # the cone check is made here, on the saved positions, so that a mesa is counted, not lost
    out = get_test("lifting-cylinder").run(NumbaBackend(threads=job["threads"]), params=job["params"],
                                           options={**job["options"], "min_apex_ratio": 0.0}, progress=False)
    wall = time.perf_counter() - t0
    c, r, _ = out.result.sphere_positions_m(out.scene.templates)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, centres_m=c, radii_m=r, base_radius_m=out.scene.meta["base_radius_m"], wall_s=wall,
             steps=out.diagnostics.get("steps", 0), n_spheres=out.diagnostics.get("n_spheres", 0))
    return {"seed": job["seed"], "path": str(path), "wall_s": wall}


def estimators(path: str, n_views: int) -> dict:
    from doe_straw.virtual import get_test

    with np.load(path) as z:
        c, r, R = z["centres_m"], z["radii_m"], float(z["base_radius_m"])
    test = get_test("lifting-cylinder")
    c, r = test.on_disc(c, r, R)   # the spheres the test's analysis reads
    out = {}
    for name in ("slabs", "silhouettes", "views"):
        try:
            # the test's own reading of a pile, each estimator at its defaults, the cone check off
            res = test.measure_pile(c, r, R, {"profile_method": name, "n_views": n_views, "min_apex_ratio": 0.0})
            out[name] = float(res.angle_deg)
            out[name + "_flank_sd"] = float(np.std(list(res.directional_deg.values()), ddof=1))
            out["apex_mm"] = float(res.apex_height_m * 1e3)
            if name == "views":
                out["views_se"] = float(res.se_deg)
                out["apex_ratio"] = float(res.apex_ratio)
        except Exception as exc:  # a pile an estimator cannot read counts as missing
            out[name] = math.nan
            out[name + "_error"] = f"{type(exc).__name__}: {exc}"
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=("quick", "full"), default="quick")
    ap.add_argument("--seeds", type=int, default=10, help="seeds 1..N")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--mu-s", type=float, default=None, help="straw-straw static friction (default: the "
                    "centre of the quick example's factor region, or the study's 0.4 at full size)")
    ap.add_argument("--mu-r", type=float, default=None, help="straw-straw rolling friction")
    ap.add_argument("--lift-speed", type=float, default=None, help="lift speed, m/s (default: the size's)")
    ap.add_argument("--option", action="append", default=[], help="extra test option NAME=VALUE")
    ap.add_argument("--param", action="append", default=[],
                    help="another contact parameter PAIR.NAME=VALUE, e.g. straw-steel.rolling_friction=0.14672 "
                         "(repeatable; default: the rice-straw values)")
    ap.add_argument("--n-views", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="pile_noise_runs")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    import yaml

    opts = quick_options() if a.size == "quick" else {}
    opts = {k: v for k, v in opts.items() if k not in ("profile_method", "profile_bin_mm")}
    if a.lift_speed:
        opts["lift_speed_m_s"] = a.lift_speed
    for kv in a.option:
        k, _, v = kv.partition("=")
        opts[k] = yaml.safe_load(v)
    mu_s = a.mu_s if a.mu_s is not None else (0.325 if a.size == "quick" else 0.4)
    mu_r = a.mu_r if a.mu_r is not None else (0.05 if a.size == "quick" else 0.07)
    params = {"straw-straw.static_friction": mu_s, "straw-straw.rolling_friction": mu_r}
    extra = {}
    for kv in a.param:
        k, sep, v = kv.partition("=")
        if not sep or "." not in k:
            ap.error(f"--param {kv!r}: expected PAIR.NAME=VALUE, e.g. straw-steel.restitution=0.36476")
        try:
            extra[k] = float(v)
        except ValueError:
            ap.error(f"--param {kv!r}: the value {v!r} is not a number")
    params.update(extra)
    tag = run_tag(a.size, mu_s, mu_r, opts, extra)
    jobs = [{"seed": s, "threads": a.threads, "params": params, "options": {**opts, "seed": s},
             "path": str(Path(a.out) / tag / f"seed{s}.npz")}
            for s in range(a.first_seed, a.first_seed + a.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.workers) as ex:
        runs = list(ex.map(run_one, jobs))
    rows = []
    for run in runs:
        rows.append({"seed": run["seed"], "wall_s": run["wall_s"], **estimators(run["path"], a.n_views)})
    summary = {}
    for name in ("slabs", "silhouettes", "views"):
        v = np.array([r[name] for r in rows], float)
        v = v[np.isfinite(v)]
        summary[name] = {"n": int(v.size), "mean_deg": float(v.mean()) if v.size else math.nan,
                         "sd_deg": float(v.std(ddof=1)) if v.size > 1 else math.nan}
    se = np.array([r.get("views_se", math.nan) for r in rows], float)
    summary["views"]["mean_within_pile_se_deg"] = float(np.nanmean(se)) if np.isfinite(se).any() else math.nan
    doc = {"size": a.size, "options": opts, "parameters": params, "n_views": a.n_views, "rows": rows,
           "summary": summary, "elapsed_s": time.perf_counter() - t0}
    if a.json:
        json.dump(doc, sys.stdout, indent=1)
        print()
        return 0
    print(f"{a.size} pile, mu_s {mu_s:g}, mu_r {mu_r:g}, options {opts}")
    print(f"{'seed':>4} {'slabs':>7} {'2 views':>7} {f'{a.n_views} views':>8} {'SE':>5} {'apex mm':>7} "
          f"{'apex/cone':>9} {'wall s':>7}")
    for r in rows:
        print(f"{r['seed']:>4} {r['slabs']:7.2f} {r['silhouettes']:7.2f} {r['views']:8.2f} "
              f"{r.get('views_se', math.nan):5.2f} {r.get('apex_mm', math.nan):7.1f} "
              f"{r.get('apex_ratio', math.nan):9.2f} {r['wall_s']:7.1f}")
    for name, s in summary.items():
        print(f"{name:>12}: mean {s['mean_deg']:.2f} deg, SD {s['sd_deg']:.2f} deg over {s['n']} seeds")
    print(f"mean within-pile SE of the {a.n_views}-view angle: {summary['views']['mean_within_pile_se_deg']:.2f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
