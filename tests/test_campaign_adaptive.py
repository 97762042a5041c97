"""Adaptive campaign steps (``design: {type: adaptive, ...}``) on the mock backend.

The two-factor lifting-cylinder step mu_2 (mu_2 and mu'_2 from one angle of repose) of
``examples/rice_straw_adaptive_mock.yaml`` runs a 5-point Latin hypercube and then the points a
Gaussian process asks for until the target contour is located within the tolerance, each
point on 3 seeds (the default repeats of a pile's random fill) and the process fitted to
every one of those runs; it needs fewer points and DEM runs than the 13-point CCD of
``examples/rice_straw_mock.yaml`` (on 3 seeds too) and lands on the true level set (found
here by root-finding on the mock's own response).  Resume: an
interrupted adaptive step replays its design from the store and goes on, no run is made
twice, and the result is that of an uninterrupted run.  And the validation of the new keys.

This module registers a test-only backend in :data:`doe_straw.campaign.runner.EXTRA_BACKENDS`:
``mock-interrupting``, the mock backend that records every run it executes and raises
:class:`Interrupted` (a BaseException, like Ctrl-C) instead of running once
``INTERRUPT["after"]`` runs have been made in this process.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import optimize

from backends.mock import MockBackend
from doe_straw.campaign import CampaignConfigError, campaign_status, load_campaign, parse_campaign, run_campaign
from doe_straw.campaign.config import RANDOM_FILL_REPEATS
from doe_straw.campaign.runner import EXTRA_BACKENDS
from doe_straw.campaign.store import Store

ROOT = Path(__file__).resolve().parents[1]
ADAPTIVE_EXAMPLE = ROOT / "examples" / "rice_straw_adaptive_mock.yaml"
CCD_EXAMPLE = ROOT / "examples" / "rice_straw_mock.yaml"
MU, MUR = "straw-straw.static_friction", "straw-straw.rolling_friction"
TOL = {MU: 0.005, MUR: 0.001}                 # the example's tolerance: 5 % of each range
TARGET_DEG = float(np.mean([34.17, 33.35, 32.92]))   # lifting_cylinder.angle_of_repose_deg


# --- test-only backend ----------------------------------------------------------------------------------
class Interrupted(BaseException):
    """Stands for Ctrl-C / a kill in the middle of a campaign (not an Exception: not recorded as a failure)."""


INTERRUPT: dict = {"after": None, "made": []}


class InterruptingMockBackend:
    """The mock backend; records each run in INTERRUPT["made"] and stops the campaign after INTERRUPT["after"]."""

    name = "mock-interrupting"

    def __init__(self):
        self._mock = MockBackend()

    def version(self) -> str:
        return "mock-1+interrupting"

    def available(self) -> bool:
        return True

    def run(self, scene, *, progress=None):
        after = INTERRUPT["after"]
        if after is not None and len(INTERRUPT["made"]) >= after:
            raise Interrupted(f"interrupted after {after} runs")
        m = scene.meta
        INTERRUPT["made"].append(json.dumps({"test": m["test"], "options": m["options"],
                                             "parameters": m["parameters"]}, sort_keys=True))
        return self._mock.run(scene)


EXTRA_BACKENDS["mock-interrupting"] = InterruptingMockBackend


# --- helpers -------------------------------------------------------------------------------------------
def aor_deg(mu: float, mur: float, base: dict) -> float:
    """The angle of repose the mock lifting-cylinder test measures (seed 0, 200 straws), deg."""
    from doe_straw.materials import MaterialDef
    from doe_straw.virtual import get_test

    params = {**base, MU: mu, MUR: mur}
    out = get_test("lifting-cylinder").run(MockBackend(), material=MaterialDef.from_file(None), params=params,
                                           options={"n_straws": 200}, progress=False)
    return float(out.to_dict()["indices"]["angle_of_repose_deg"])


def true_mur(mu: float, base: dict) -> float:
    """mu'_2 on the true target contour at mu_2 = mu (root of the mock's measured angle)."""
    return optimize.brentq(lambda b: aor_deg(mu, b, base) - TARGET_DEG, 0.05, 0.09, xtol=1e-9)


def cli(argv: list[str]) -> int:
    from doe_straw.cli import campaign as campaign_cli

    parser = argparse.ArgumentParser(prog="doe-straw")
    sub = parser.add_subparsers(dest="command", required=True)
    campaign_cli.register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


# --- the example: adaptive mu_2 in the whole chain ---------------------------------------------------------
@pytest.fixture(scope="module")
def example(tmp_path_factory):
    store = tmp_path_factory.mktemp("adaptive") / "example.sqlite"
    campaign = load_campaign(ADAPTIVE_EXAMPLE)
    lines: list[str] = []
    status = run_campaign(campaign, store_path=store, progress=False, log=lines.append)
    return campaign, store, status, lines


def test_adaptive_mu_2_needs_fewer_runs_than_the_ccd_and_lands_on_the_level_set(example):
    campaign, store, status, lines = example
    assert all(s["state"] == "complete" for s in status["steps"].values()), status
    ccd = load_campaign(CCD_EXAMPLE).step("mu_2")
    reps = campaign.step("mu_2").repeats
    assert reps == ccd.repeats == RANDOM_FILL_REPEATS == 3     # both piles: each point on 3 seeds by default
    assert ccd.design["type"] == "ccd" and len(ccd.design_table) == 13 and ccd.planned_design_runs == 13 * reps

    s = status["steps"]["mu_2"]
    r = s["result"]
    d, a = r["design"], r["adaptive"]
    assert d["type"] == "adaptive" and d["initial"]["type"] == "lhs" and d["n_initial"] == 5
    assert a["converged"] and a["stop_reason"].startswith("the target is located within the tolerance")
    assert a["n_initial"] == 5 and a["n_runs"] == a["n_initial"] + a["n_adaptive"] == d["n_points"]
    n_points, n_design = a["n_runs"], d["n_distinct_runs"]
    assert n_design == n_points * reps == a["n_replicate_runs"] == len(a["replicates"])
    assert n_points < 13 and n_design < ccd.planned_design_runs   # fewer points and DEM runs than the CCD
    assert a["tolerance"] == TOL
    # every proposed point is reps normal runs in the store, linked to the step, counted by status
    keys = [row["run_key"] for row in d["rows"]]
    assert len(set(keys)) == n_design
    assert [(row["point"], row["repeat"]) for row in d["rows"]] == [
        (pt, rp) for pt in range(1, n_points + 1) for rp in range(reps)]
    assert [row["source"] for row in d["rows"]] == ["initial"] * 5 * reps + ["adaptive"] * (n_design - 5 * reps)
    with Store(store) as st:
        runs = st.get_runs(keys)
        links = st.step_links(campaign.name, "mu_2")
    assert all(runs[k]["state"] == "complete" for k in keys)
    assert {ln["run_key"] for ln in links if ln["phase"] == "design"} == set(keys)
    n_ver = 3
    assert s["runs_done"] == s["runs_total"] == n_design + n_ver
    assert s["runs_by_state"] == {"waiting": 0, "running": 0, "complete": n_design + n_ver, "failed": 0}
    for row in d["rows"]:                                       # inside the ranges, coded columns agree
        for n, (lo, hi) in r["factors"].items():
            assert lo <= row[n] <= hi
            assert row[f"{n}_coded"] == pytest.approx((row[n] - (lo + hi) / 2) / ((hi - lo) / 2))

    # the reported point and the level set lie on the true contour within the tolerance
    base = r["parameters"]
    sol = r["calibrated"]
    assert status["parameters"][MU] == sol[MU] and status["parameters"][MUR] == sol[MUR]
    assert abs(sol[MUR] - true_mur(sol[MU], base)) <= TOL[MUR]
    inv = r["inversion"]
    assert inv["unique"] is False and inv["rule"] == "closest_to_centre"
    pts = pd.DataFrame(inv["level_set"])
    assert pts[MU].min() <= 0.36 and pts[MU].max() >= 0.44   # spans the mu_2 range
    for _, p in pts.iloc[:: max(1, len(pts) // 6)].iterrows():
        assert abs(p[MUR] - true_mur(p[MU], base)) <= TOL[MUR], p.to_dict()
    # the fit is the final GP, fitted to every replicate run (not to the means of the points);
    # verification ran with the calibrated values as for any step
    assert r["fit"]["angle_of_repose_deg"]["model"] == "gp" and r["fit_runs"]["angle_of_repose_deg"] == n_design
    idx = "angle_of_repose_deg"
    assert [(x["run"], x[idx]) for x in a["replicates"]] == [
        (row["point"], runs[row["run_key"]]["indices"][idx]) for row in d["rows"]]
    for pt in a["runs"]:                                        # a point's response: the mean of its runs
        vals = [runs[row["run_key"]]["indices"][idx] for row in d["rows"] if row["point"] == pt["run"]]
        assert pt["n_replicates"] == reps and pt[idx] == pytest.approx(np.mean(vals), rel=1e-12)
    assert r["surrogate"]["name"] == "gp"
    st_ = r["verification"]["compare"]["angle_of_repose_deg"]["stats"]
    assert st_["n"] == 3 and st_["equivalent"] is True
    assert r["parameters"][MU] == sol[MU]
    assert r["warnings"] == [] and r["failed_runs"] == []
    assert any("step mu_2: adaptive design:" in ln and f"{n_design} DEM run(s)" in ln for ln in lines)
    # the later step takes mu_2's calibrated values
    assert status["steps"]["side_plate"]["result"]["fixed"][MU]["value"] == sol[MU]


def test_running_a_completed_adaptive_campaign_again_adds_no_run(example, capsys):
    campaign, store, status, _ = example
    with Store(store) as st:
        before = st.get_runs()
    again = run_campaign(campaign, store_path=store, progress=False)
    with Store(store) as st:
        after = st.get_runs()
    assert set(after) == set(before)
    assert again["steps"]["mu_2"]["result"]["design"]["rows"] == status["steps"]["mu_2"]["result"]["design"]["rows"]
    assert again["parameters"] == status["parameters"]
    # doe-straw status counts the adaptive runs
    assert cli(["status", str(ADAPTIVE_EXAMPLE), "--store", str(store), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    n = status["steps"]["mu_2"]["result"]["design"]["n_distinct_runs"]
    assert out["steps"]["mu_2"]["runs_done"] == out["steps"]["mu_2"]["runs_total"] == n + 3


def test_status_before_the_run_counts_the_initial_design(tmp_path):
    campaign = load_campaign(ADAPTIVE_EXAMPLE)
    st = campaign_status(campaign, store_path=tmp_path / "none.sqlite")
    # the initial design's 5 points on 3 seeds + verification; more to come
    assert campaign.step("mu_2").repeats == 3 and st["steps"]["mu_2"]["runs_total"] == 5 * 3 + 3


# --- resume -----------------------------------------------------------------------------------------------
ONE_STEP = """
name: adaptive-resume
backend: {backend}
execution: {{store: runs.sqlite}}
parameters: {{straw-steel.restitution: 0.362, straw-steel.static_friction: 0.367,
              straw-steel.rolling_friction: 0.213, straw-straw.restitution: 0.241}}
steps:
  - name: mu_2
    test: lifting-cylinder
    options: {{n_straws: 200}}
    factors:
      straw-straw.static_friction: [0.35, 0.45]
      straw-straw.rolling_friction: [0.06, 0.08]
    design:
      type: adaptive
      initial: {{type: lhs, samples: 5, criterion: maximin}}
      tolerance: {{straw-straw.static_friction: 0.005, straw-straw.rolling_friction: 0.001}}
      max_runs: 12
    targets:
      - {{index: angle_of_repose_deg, measurement: lifting_cylinder.angle_of_repose_deg}}
    verification:
      repeats: 3
      compare:
        - {{index: angle_of_repose_deg, measurement: lifting_cylinder.angle_of_repose_deg, tolerance: 1.5}}
"""


def _one_step(tmp_path: Path, name: str, backend: str = "mock-interrupting") -> Path:
    d = tmp_path / name
    d.mkdir()
    cfg = d / "c.yaml"
    cfg.write_text(ONE_STEP.format(backend=backend))
    return cfg


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    cfg = _one_step(tmp_path_factory.mktemp("resume"), "straight")
    INTERRUPT.update(after=None, made=[])
    status = run_campaign(load_campaign(cfg), progress=False)
    return status, list(INTERRUPT["made"])


@pytest.mark.parametrize("after", [3, 16])     # in the initial design (5 x 3 runs); in the adaptive runs
def test_resume_after_interruption_continues_without_repeating_runs(tmp_path, uninterrupted, after):
    full, made_full = uninterrupted
    r_full = full["steps"]["mu_2"]["result"]
    n_full = r_full["design"]["n_distinct_runs"]
    cfg = _one_step(tmp_path, "interrupted")
    campaign = load_campaign(cfg)
    reps = campaign.step("mu_2").repeats
    assert reps == 3 and 5 * reps < n_full and after < n_full and len(made_full) == n_full + 3
    INTERRUPT.update(after=after, made=[])
    with pytest.raises(Interrupted):
        run_campaign(campaign, progress=False)
    first = list(INTERRUPT["made"])
    assert len(first) == after
    mid = campaign_status(campaign)["steps"]["mu_2"]
    assert mid["state"] == "running" and mid["runs_done"] == after
    assert mid["runs_by_state"]["complete"] == after and mid["runs_by_state"]["running"] == 0
    # the design runs planned so far (the initial design; then up to the point of the interrupted
    # run, all its repeats) + verification
    assert mid["runs_total"] == reps * max(5, after // reps + 1) + 3

    INTERRUPT.update(after=None, made=[])
    status = run_campaign(campaign, progress=False)
    second = list(INTERRUPT["made"])
    # nothing run twice, nothing lost: together exactly the runs of the uninterrupted campaign
    assert not set(first) & set(second)
    assert len(set(first + second)) == len(first) + len(second)
    assert sorted(first + second) == sorted(made_full)
    s = status["steps"]["mu_2"]
    r = s["result"]
    assert s["state"] == "complete" and s["runs_done"] == s["runs_total"] == n_full + 3
    # and the same design and result as without the interruption (deterministic)
    assert [row["run_key"] for row in r["design"]["rows"]] == [row["run_key"] for row in r_full["design"]["rows"]]
    assert r["calibrated"] == r_full["calibrated"]
    assert r["adaptive"]["stop_reason"] == r_full["adaptive"]["stop_reason"]


def test_resume_after_sigkill_of_a_real_run(tmp_path):
    """Kill -9 a `doe-straw run` subprocess in the middle of the adaptive runs; run it again."""
    log = tmp_path / "log"
    log.mkdir()
    cfg = _one_step(tmp_path, "kill", backend=f"{{name: mock-slow, options: {{delay_s: 0.1, log_dir: '{log}'}}}}")
    db = cfg.parent / "runs.sqlite"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               DOE_STRAW_PLUGINS="tests.test_campaign_run")
    code = ("import sys; from tests.test_campaign_adaptive import cli; "
            "sys.exit(cli(sys.argv[1:]))")
    cmd = [sys.executable, "-c", code, "run", str(cfg), "--no-progress"]

    def complete() -> int:
        if not db.exists():
            return 0
        con = sqlite3.connect(str(db), timeout=30)
        try:
            return con.execute("SELECT COUNT(*) FROM runs WHERE state = 'complete'").fetchone()[0]
        except sqlite3.OperationalError:
            return 0
        finally:
            con.close()

    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.time() + 60
        while complete() < 6:
            assert proc.poll() is None, proc.communicate()
            assert time.time() < deadline, "the campaign did not get going within 60 s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    at_kill = complete()
    assert 6 <= at_kill < 7 + 3
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    starts = (log / "starts.log").read_text().split()
    ends = (log / "ends.log").read_text().split()
    # a run completed before the kill is never started again; the one in flight at most once more
    assert len(ends) == len(set(ends)) or len(ends) == len(set(ends)) + 1
    assert len(starts) <= len(set(starts)) + 1
    with Store(db) as st:
        runs = st.get_runs()
        steps = st.get_steps("adaptive-resume")
    r = steps["mu_2"]["result"]
    assert steps["mu_2"]["state"] == "complete" and r["adaptive"]["converged"]
    assert len(runs) == r["design"]["n_distinct_runs"] + 3 == len(set(starts))
    assert {x["state"] for x in runs.values()} == {"complete"}


# --- validation of the new keys ----------------------------------------------------------------------------
GOOD = ONE_STEP.format(backend="mock")


def problems(text: str) -> list:
    with pytest.raises(CampaignConfigError) as info:
        parse_campaign(text, "c.yaml")
    return info.value.problems


def design(text: str) -> str:
    start = GOOD.index("    design:")
    end = GOOD.index("    targets:")
    return GOOD[:start] + text + GOOD[end:]


def test_the_good_file_and_the_example_validate():
    step = parse_campaign(GOOD, "c.yaml").step("mu_2")
    assert step.adaptive == {"initial": {"type": "lhs", "samples": 5, "criterion": "maximin"}, "n_initial": 5,
                             "tolerance": TOL, "max_runs": 12, "batch_size": 1, "seed": 0,
                             "acquisition": "auto", "locate": "auto", "confidence": 0.95}
    assert step.surrogate == "gp" and "random_state" not in step.surrogate_options
    assert step.planned_design_runs == 5 * 3 and len(step.design_table) == 5     # 5 points on 3 seeds each
    ex = load_campaign(ADAPTIVE_EXAMPLE).step("mu_2")
    assert ex.adaptive["tolerance"] == TOL and ex.adaptive["max_runs"] == 12
    # defaults: one tolerance for every factor; the corners and the centre as initial design
    step = parse_campaign(design("    design: {type: adaptive, tolerance: 0.004}\n"), "c.yaml").step("mu_2")
    assert step.adaptive["tolerance"] == {MU: 0.004, MUR: 0.004} and step.adaptive["initial"] == {"type": "default"}
    assert step.design_table[[f"{MU}_coded", f"{MUR}_coded"]].to_numpy().tolist() == [
        [-1, -1], [-1, 1], [1, -1], [1, 1], [0, 0]]


@pytest.mark.parametrize("text, path, message", [
    ("    design: {type: adaptive, tolerance: 0.001, batch: 2}\n", "steps[0].design.batch",
     "unknown key 'batch'; accepted keys here: acquisition, batch_size, confidence, initial, locate, max_runs, "
     "seed, tolerance, type"),
    ("    design: {type: adaptive}\n", "steps[0].design", "missing required key 'tolerance'"),
    ("    design: {type: adaptive, tolerance: -0.1}\n", "steps[0].design.tolerance",
     "must be a number > 0 (factor units, for every factor) or a mapping with a number > 0 for each factor "
     "(straw-straw.static_friction, straw-straw.rolling_friction); got -0.1"),
    ("    design: {type: adaptive, tolerance: fine}\n", "steps[0].design.tolerance", "got a string 'fine'"),
    ("    design: {type: adaptive, tolerance: {straw-straw.static_friction: 0.01}}\n", "steps[0].design.tolerance",
     "missing a tolerance for straw-straw.rolling_friction"),
    ("    design: {type: adaptive, tolerance: {straw-straw.static_friction: 0.01, straw-straw.rolling_friction: 0}}\n",
     "steps[0].design.tolerance['straw-straw.rolling_friction']", "must be a number > 0 (factor units); got 0"),
    ("    design: {type: adaptive, tolerance: {straw-straw.static_friction: 0.01, straw-straw.rolling_friction: 0.001,"
     " straw-steel.restitution: 0.01}}\n", "steps[0].design.tolerance['straw-steel.restitution']",
     "straw-steel.restitution is not a factor of this step; accepted: straw-straw.static_friction, "
     "straw-straw.rolling_friction"),
    ("    design: {type: adaptive, tolerance: 0.05}\n", "steps[0].design.tolerance",
     "a tolerance of 0.05 for straw-straw.rolling_friction is not smaller than its range [0.06, 0.08]"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: {type: factorial, levels: 3}, max_runs: 8}\n",
     "steps[0].design.max_runs", "must be >= the 9 point(s) of the initial design (the budget includes them); got 8"),
    ("    design: {type: adaptive, tolerance: 0.001, max_runs: 1}\n", "steps[0].design.max_runs",
     "must be an integer >= 2; got an integer 1"),
    ("    design: {type: adaptive, tolerance: 0.001, batch_size: 0}\n", "steps[0].design.batch_size",
     "must be an integer >= 1; got an integer 0"),
    ("    design: {type: adaptive, tolerance: 0.001, seed: -1}\n", "steps[0].design.seed",
     "must be an integer >= 0; got an integer -1"),
    ("    design: {type: adaptive, tolerance: 0.001, acquisition: ei}\n", "steps[0].design.acquisition",
     "'ei' is not accepted; accepted: auto, straddle, solution"),
    ("    design: {type: adaptive, tolerance: 0.001, locate: everything}\n", "steps[0].design.locate",
     "'everything' is not accepted; accepted: auto, solution, level_set"),
    ("    design: {type: adaptive, tolerance: 0.001, confidence: 95}\n", "steps[0].design.confidence",
     "must be a number in (0, 1), such as 0.95; got 95"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: {type: ccd}}\n", "steps[0].design.initial",
     "the initial design puts 4 point(s) outside the factor ranges (up to 1.414 in coded units: the axial points "
     "of a circumscribed CCD); an adaptive design runs inside the ranges only"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: {type: adaptive, tolerance: 1}}\n",
     "steps[0].design.initial.type", "an adaptive design starts from a fixed design; accepted: sweep, ccd, bbd, "
     "factorial, lhs, pb"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: {type: lhs, samples: 5, seeed: 1}}\n",
     "steps[0].design.initial.seeed", "unknown key 'seeed' (did you mean 'seed'?); accepted keys here: criterion, "
     "samples, seed, type"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: {type: sweep, levels: 3}}\n",
     "steps[0].design.initial.type", "a sweep varies one factor; this step has 2"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: {samples: 5}}\n", "steps[0].design.initial",
     "missing required key 'type'; accepted types: sweep, ccd, bbd, factorial, lhs, pb"),
    ("    design: {type: adaptive, tolerance: 0.001, initial: lhs}\n", "steps[0].design.initial",
     "must be a design mapping with 'type'"),
    ("    design: {type: adaptiv, tolerance: 0.001}\n", "steps[0].design.type",
     "'adaptiv' is not accepted (did you mean 'adaptive'?); accepted: sweep, ccd, bbd, factorial, lhs, pb, adaptive"),
    ("    design: {type: adaptive, tolerance: 0.001}\n    surrogate: quadratic\n", "steps[0].surrogate",
     "an adaptive design places its runs with a Gaussian process and fits one: the surrogate must be 'gp' "
     "(or left out); got 'quadratic'"),
    ("    design: {type: adaptive, tolerance: 0.001}\n    surrogate: {name: gp, options: {random_state: 1}}\n",
     "steps[0].surrogate.options.random_state", "seeded by design.seed; remove random_state"),
    ("    design: {type: adaptive, tolerance: 0.001}\n    min_runs: 70\n", "steps[0].min_runs",
     "70 is not accepted: the gp fit needs at least 2 runs and the design has up to 60; accepted: 2 to 60"),
    ("    design: {type: adaptive, tolerance: 0.001}\n    repeats: 1\n    min_runs: 30\n", "steps[0].min_runs",
     "30 is not accepted: the gp fit needs at least 2 runs and the design has up to 20; accepted: 2 to 20"),
])
def test_config_errors_of_adaptive_designs(text, path, message):
    ps = problems(design(text))
    hits = [p for p in ps if p.path == path and message in p.message]
    assert hits, [p.render() for p in ps]
    assert hits[0].file == "c.yaml" and hits[0].line is not None


def test_every_problem_is_reported_at_once_and_nothing_runs(tmp_path):
    text = design("    design: {type: adaptive, tolerance: 0, batch_size: 0, initial: {type: ccd}, max_runs: 3}\n")
    ps = problems(text)
    assert {p.path for p in ps} >= {"steps[0].design.tolerance", "steps[0].design.batch_size",
                                    "steps[0].design.initial", "steps[0].design.max_runs"}
    assert not (tmp_path / "runs.sqlite").exists()
