"""The real workload on both engines: one lifting-cylinder pile, built-in engine against LIGGGHTS.

    python bench/pile.py [--rounds 3] [--size full|quick] [--lift-speed 0.05] [--threads 1[,2]] [--json]

The settled-bed benchmark (``bench/engine.py``) times a bed at rest; a calibration's time goes
into piles, which flow: the fill falls, the tube rises, the heap slumps and settles.  This
script runs the same lifting-cylinder test through the project's own backends, on the
built-in engine (``NumbaBackend(threads=N)``) and on LIGGGHTS (``LiggghtsBackend()``, one
process), each run in its own subprocess, the two engines one after the other, for
``--rounds`` interleaved rounds (so that a change of the machine's load hits both alike).
Per engine it reports the median over the rounds of the wall time and of the sphere-steps per
second (spheres x time steps / wall time of the run, set-up included), the ratio of the
medians (built-in over LIGGGHTS), each run's angle of repose and steps, and the one-minute
load average before each run.  ``--threads 1,2`` runs the built-in engine at each thread count
in every round (interleaved with the other engine) and reports each count's medians and the
speed-up of the medians against the first count; each built-in run also records what its
thread guard did (blocks per thread count, switches; ``backends.numba_engine.engine``).

Sizes: ``full`` is the study's tube and fill (100 x 65 mm, 1 000 five-sphere straws, the
test's defaults); ``quick`` the pile of ``examples/rice_straw_quick.yaml``'s mu_2 step.  The
lift speed defaults to 0.05 m/s at full size (the full example's) and to the quick
example's 0.1 m/s at quick size.  Parameters: the rice-straw defaults (straw-straw
mu_s 0.4, mu_r 0.07), seed 1, the angle read by the test's default estimator with the cone
check off (a benchmark measures time, not heaps).

The time per phase: the built-in engine times its phases inside the compiled step loop on every
run (``RunDiagnostics.extra["phase_seconds"]``, :mod:`backends.numba_engine.clock`):
sphere-sphere contacts (the body-pair segments of multi-sphere straws), sphere-wall and mesh
contacts (tube, disc), neighbour rebuilds (their count too), near-pair refreshes, chunk
rebalancing, wall motion, the body update, and outside the loop the recording, at-rest checks and stage set-up;
LIGGGHTS reports its own breakdown in its log (pair, neighbour, communication, output, other).
Both are printed as median seconds per phase with their share of the run.

``--json`` prints ``{"size", "options", "rounds": [...], "numba": {...}, "liggghts": {...},
"ratio_sphere_steps_per_s"}`` (each engine's ``median_phase_seconds`` and
``neighbour_rebuilds`` among its keys; ``numba`` and the ratio are those of the first thread
count); without LIGGGHTS on PATH its entries are null.  With several thread counts it adds
``"numba_by_threads": {"N": {...}}`` and ``"thread_speedup": {"N": median wall of the first
count / median wall of N}``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pile_options(size: str, lift_speed: float | None) -> dict:
    """Options of the lifting-cylinder test for a benchmark size."""
    if size == "quick":
        import yaml

        cfg = yaml.safe_load((ROOT / "examples" / "rice_straw_quick.yaml").read_text())
        step = next(s for s in cfg["steps"] if s.get("test") == "lifting-cylinder")
        opts = dict(step.get("options", {}))
    else:
        opts = {"lift_speed_m_s": 0.05}
    if lift_speed is not None:
        opts["lift_speed_m_s"] = float(lift_speed)
    opts.update(seed=1, min_apex_ratio=0.0)
    return opts


def _worker(engine: str, threads: int, options_json: str) -> None:
    """Run one pile in this process and print its measurements as one JSON line."""
    from doe_straw.virtual import get_test

    if engine == "numba":
        from backends.numba_engine import NumbaBackend

        backend = NumbaBackend(threads=threads)
    else:
        from backends.liggghts import LiggghtsBackend

        backend = LiggghtsBackend()
    t0 = time.perf_counter()
    out = get_test("lifting-cylinder").run(backend, options=json.loads(options_json), progress=False)
    wall = time.perf_counter() - t0
    d = out.result.diagnostics
    extra = d.extra or {}
    print(json.dumps({"engine": engine, "wall_s": wall, "steps": int(d.steps), "n_spheres": int(d.n_spheres),
                      "sphere_steps_per_s": d.n_spheres * d.steps / wall,
                      "simulated_s": float(d.simulated_time_s), "timestep_s": float(d.timestep_s),
                      "angle_deg": float(out.indices["angle_of_repose_deg"]),
                      "phase_seconds": extra.get("phase_seconds"),
                      "neighbour_rebuilds": extra.get("neighbour_rebuilds"),
                      "threads": threads, "thread_guard": extra.get("thread_guard"),
                      "backend_version": d.backend_version}))


def _run(engine: str, threads: int, opts: dict) -> dict:
    load = os.getloadavg()[0]
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", engine, str(threads), json.dumps(opts)]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise SystemExit(f"bench/pile.py: the {engine} run failed:\n{p.stderr[-2000:]}")
    row = json.loads(p.stdout.strip().splitlines()[-1])
    row["load_before"] = load
    return row


def _summary(rows: list[dict]) -> dict | None:
    if not rows:
        return None
    phases: dict[str, float] = {}
    for name in (rows[0].get("phase_seconds") or {}):
        vals = [(r.get("phase_seconds") or {}).get(name) for r in rows]
        vals = [v for v in vals if v is not None]
        if vals:
            phases[name] = statistics.median(vals)
    rebuilds = [r["neighbour_rebuilds"] for r in rows if r.get("neighbour_rebuilds") is not None]
    return {"runs": len(rows), "median_wall_s": statistics.median(r["wall_s"] for r in rows),
            "median_sphere_steps_per_s": statistics.median(r["sphere_steps_per_s"] for r in rows),
            "steps": [r["steps"] for r in rows], "n_spheres": rows[0]["n_spheres"],
            "angle_deg": [r["angle_deg"] for r in rows], "backend_version": rows[0]["backend_version"],
            "median_phase_seconds": phases,
            "neighbour_rebuilds": statistics.median(rebuilds) if rebuilds else None}


def phase_table(summary: dict | None, title: str) -> list[str]:
    """Lines of a phase table: median seconds per phase and their share of the median wall time."""
    if not summary or not summary.get("median_phase_seconds"):
        return []
    wall = summary["median_wall_s"]
    lines = [title, f"  {'phase':28s} {'s':>8s} {'% of run':>9s}"]
    for name, v in sorted(summary["median_phase_seconds"].items(), key=lambda kv: -kv[1]):
        lines.append(f"  {name:28s} {v:8.2f} {100 * v / wall:8.1f}%")
    if summary.get("neighbour_rebuilds") is not None:
        lines.append(f"  neighbour rebuilds: {summary['neighbour_rebuilds']:.0f}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=("full", "quick"), default="full")
    ap.add_argument("--lift-speed", type=float, default=None, help="m/s (default: the size's)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", default="1", help="threads of the built-in engine; a comma-separated list "
                    "(e.g. 1,2) runs each count in every round")
    ap.add_argument("--no-liggghts", action="store_true", help="built-in engine only")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        _worker(a.worker[0], int(a.worker[1]), a.worker[2])
        return 0
    if a.rounds < 1:
        ap.error(f"--rounds must be at least 1; got {a.rounds}")
    try:
        counts = [int(t) for t in str(a.threads).split(",") if t.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1:
        ap.error(f"--threads must be positive integers separated by commas (e.g. 1 or 1,2); got {a.threads!r}")
    opts = pile_options(a.size, a.lift_speed)
    runs = [("numba", t) for t in counts]
    if not (a.no_liggghts or shutil.which("liggghts") is None):
        runs.append(("liggghts", 1))
    rows = []
    for k in range(a.rounds):
        for e, t in runs:
            row = _run(e, t, opts)
            row["round"] = k + 1
            rows.append(row)
            if not a.json:
                label = f"{e} {t}t" if e == "numba" else e
                print(f"round {k + 1}: {label:10s} {row['wall_s']:7.1f} s, {row['sphere_steps_per_s'] / 1e6:5.2f} M "
                      f"sphere-steps/s, {row['steps']} steps, angle {row['angle_deg']:.2f} deg "
                      f"(load before {row['load_before']:.2f})", flush=True)
    by_t = {t: _summary([r for r in rows if r["engine"] == "numba" and r.get("threads", t) == t]) for t in counts}
    nb = by_t[counts[0]]
    lg = _summary([r for r in rows if r["engine"] == "liggghts"])
    ratio = nb["median_sphere_steps_per_s"] / lg["median_sphere_steps_per_s"] if lg else None
    doc = {"size": a.size, "options": opts, "threads": counts[0] if len(counts) == 1 else counts, "rounds": rows,
           "numba": nb, "liggghts": lg, "ratio_sphere_steps_per_s": ratio}
    if len(counts) > 1:
        doc["numba_by_threads"] = {str(t): by_t[t] for t in counts}
        doc["thread_speedup"] = {str(t): nb["median_wall_s"] / by_t[t]["median_wall_s"] for t in counts}
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    print(f"\n{a.size} pile, options {opts}, built-in engine on {a.threads} thread(s), medians of {a.rounds} round(s)")
    print(f"{'engine':14s} {'wall s':>8s} {'M sphere-steps/s':>17s} {'steps':>8s} {'spheres':>8s}")
    for name, s in [(f"built-in {t}t", by_t[t]) for t in counts] + [("LIGGGHTS", lg)]:
        if s:
            print(f"{name:14s} {s['median_wall_s']:8.1f} {s['median_sphere_steps_per_s'] / 1e6:17.2f} "
                  f"{int(statistics.median(s['steps'])):8d} {s['n_spheres']:8d}")
    if ratio is not None:
        print(f"ratio (built-in {counts[0]}t / LIGGGHTS, sphere-steps per second): {ratio:.2f}")
    for t in counts[1:]:
        print(f"speed-up of {t} threads over {counts[0]} (median wall times): {doc['thread_speedup'][str(t)]:.2f}")
    for line in (phase_table(nb, "\nbuilt-in engine, median time per phase (compiled loop timed by the cycle "
                                 "counter; sphere_sphere and sphere_wall in CPU seconds over the work chunks)")
                 + phase_table(lg, "\nLIGGGHTS, its own breakdown (log: Pair, Neigh, Comm, Outpt, Other)")):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
