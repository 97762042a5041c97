"""Running campaigns: the whole mock chain end to end, resume after a SIGKILL of a real
subprocess run, failed runs, and Dask LocalCluster execution against the local pool.

This module is also a doe-straw plugin (``DOE_STRAW_PLUGINS=tests.test_campaign_run``): on
import it registers two test-only backends in :data:`doe_straw.campaign.runner.EXTRA_BACKENDS`:

* ``mock-slow``: the mock backend, slowed by ``delay_s`` and logging each run's start and end
  to ``log_dir`` (to count how often each run was executed);
* ``mock-failing``: the mock backend raising :class:`SimulationDiverged` whenever the
  straw-steel restitution is above ``fail_above``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from backends.mock import MockBackend, mock_angle_of_repose_deg
from doe_straw.campaign import load_campaign, parse_campaign, run_campaign
from doe_straw.campaign.runner import EXTRA_BACKENDS
from doe_straw.campaign.store import Store
from doe_straw.errors import SimulationDiverged
from tests.calibrated import calibrated_approx, half_digit

ROOT = Path(__file__).resolve().parents[1]
MOCK_EXAMPLE = ROOT / "examples" / "rice_straw_mock.yaml"


# --- test-only backends (plugin) ---------------------------------------------------------------
def scene_tag(test: str, options: dict, parameters: dict) -> str:
    """Identity of a run as a backend sees it (same for the store's options/parameters)."""
    text = json.dumps({"test": test, "options": options, "parameters": parameters}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _append(path: Path, line: str) -> None:
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, (line + "\n").encode())
    finally:
        os.close(fd)


class SlowMockBackend:
    """The mock backend, ``delay_s`` slower per run, logging starts and ends to ``log_dir``."""

    name = "mock-slow"

    def __init__(self, delay_s: float = 0.2, log_dir: str = ""):
        self.delay_s = float(delay_s)
        self.log_dir = log_dir
        self._mock = MockBackend()

    def version(self) -> str:
        return "mock-1+slow"

    def available(self) -> bool:
        return True

    def run(self, scene, *, progress=None):
        m = scene.meta
        tag = scene_tag(m["test"], m["options"], m["parameters"])
        if self.log_dir:
            _append(Path(self.log_dir) / "starts.log", tag)
        time.sleep(self.delay_s)
        result = self._mock.run(scene)
        if self.log_dir:
            _append(Path(self.log_dir) / "ends.log", tag)
        return result


class FailingMockBackend:
    """The mock backend, diverging (on purpose) when straw-steel restitution > ``fail_above``."""

    name = "mock-failing"

    def __init__(self, fail_above: float = 0.37):
        self.fail_above = float(fail_above)
        self._mock = MockBackend()

    def version(self) -> str:
        return "mock-1+failing"

    def available(self) -> bool:
        return True

    def run(self, scene, *, progress=None):
        e = scene.meta["parameters"][f"{scene.meta['wall_pair']}.restitution"]
        if e > self.fail_above:
            raise SimulationDiverged(f"made-up divergence at restitution {e:.4g}", cause="test")
        return self._mock.run(scene)


EXTRA_BACKENDS["mock-slow"] = SlowMockBackend
EXTRA_BACKENDS["mock-failing"] = FailingMockBackend

# the CLI with the campaign commands, whether or not cli/main.py lists them yet
_CLI = ("import importlib, sys; m = importlib.import_module('doe_straw.cli.main'); "
        "from doe_straw.cli import campaign; "
        "campaign in m.COMMAND_MODULES or m.COMMAND_MODULES.append(campaign); sys.exit(m.main(sys.argv[1:]))")


def cli(argv: list[str]) -> int:
    """Run ``doe-straw <argv>`` in this process through a parser built with the campaign module."""
    from doe_straw.cli import campaign as campaign_cli

    parser = argparse.ArgumentParser(prog="doe-straw")
    sub = parser.add_subparsers(dest="command", required=True)
    campaign_cli.register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def _runs(path: Path) -> dict:
    with Store(path) as st:
        return st.get_runs()


# --- the whole mock campaign -------------------------------------------------------------------------
def test_mock_campaign_end_to_end(tmp_path, capsys):
    campaign = load_campaign(MOCK_EXAMPLE)
    store = tmp_path / "mock.sqlite"
    # each step as its own design leaves it (refinement rounds: tests/test_campaign_refine.py)
    status = run_campaign(campaign, store_path=store, progress=False, refine=False)
    p = status["parameters"]

    # references: the mock's closed forms solved for the measured targets
    # drop: h = e^2 H  ->  e_s = sqrt(9.17 / 70) (a quadratic fits e^2 exactly)
    assert p["straw-steel.restitution"] == calibrated_approx(math.sqrt(9.17 / 70.0))
    # inclined plate: alpha = atan(mu_s); mean measured angle 20.13 deg (quadratic fit of atan)
    assert p["straw-steel.static_friction"] == pytest.approx(math.tan(math.radians(20.13)), rel=2e-3)
    # slope: mu_r = s0 sin b / (s0 cos b + s), s = mean 150.363 mm (quadratic fit of a hyperbola)
    s = (149.21 + 151.46 + 150.42) / 3
    assert p["straw-steel.rolling_friction"] == pytest.approx(
        100 * math.sin(math.radians(30)) / (100 * math.cos(math.radians(30)) + s), rel=2e-2)
    # pair: H_b = H0 ((1-e)/2)^2, H_c = H0 ((1+e)/2)^2 at H0 = 70, least squares on both
    from scipy import optimize

    ls = optimize.minimize_scalar(lambda e: (70 * ((1 - e) / 2) ** 2 - 10.36) ** 2
                                  + (70 * ((1 + e) / 2) ** 2 - 27.14) ** 2, bounds=(0.18, 1.0), method="bounded")
    assert p["straw-straw.restitution"] == pytest.approx(ls.x, abs=1e-4)
    # lifting cylinder: the mock's made-up angle atan(0.25 + 0.5 mu_s + 3 mu_r) hits the mean
    # measured 33.48 deg on a curve; the analysed heap angle differs from it by < 0.5 deg
    angle = mock_angle_of_repose_deg(p["straw-straw.static_friction"], p["straw-straw.rolling_friction"])
    assert angle == pytest.approx((34.17 + 33.35 + 32.92) / 3, abs=0.5)
    assert status["parameter_steps"]["straw-straw.rolling_friction"] == "mu_2"

    steps = status["steps"]
    assert list(steps) == ["e_s", "mu_1", "mu_r1", "e_r", "mu_2", "side_plate"]
    for name, st in steps.items():
        assert st["state"] == "complete", name
        assert st["runs_done"] == st["runs_total"] > 0
    # e_s: 5 levels + 3 heights (3 repeats of a deterministic test are one stored run each)
    assert steps["e_s"]["runs_total"] == 5 + 9   # 3 heights x 3 seeded repeats
    # CCD of a pile (random fill): 13 points on 3 seeds each by default (the 5 centre points
    # are 15 real replicates) + 3 seeded verification repeats
    assert steps["mu_2"]["runs_total"] == 13 * 3 + 3
    mu2 = steps["mu_2"]["result"]
    assert mu2["repeats"] == 3 and mu2["design"]["n_distinct_runs"] == 39 and steps["e_s"]["result"]["repeats"] == 1
    assert mu2["fit_runs"]["angle_of_repose_deg"] == 39
    inv = mu2["inversion"]
    assert inv["unique"] is False and inv["rule"] == "closest_to_centre"
    assert "curve" in inv["explanation"] and len(inv["level_set"]) > 10
    fit = mu2["fit"]["angle_of_repose_deg"]
    assert len(fit["terms"]) == 6 and fit["anova"] and fit["lack_of_fit_p"] is not None
    assert mu2["verification"]["compare"]["angle_of_repose_deg"]["stats"]["n"] == 3
    e_s = steps["e_s"]["result"]
    assert e_s["inversion"]["rule"] == "closest_to_centre" and e_s["inversion"]["unique"] is True
    ver = e_s["verification"]["compare"]["rebound_height_mm"]
    assert [pr["measured"] for pr in ver["pairs"]] == [5.33, 9.17, 12.96]
    assert {"t", "p", "relative_error_percent", "equivalent", "tost_p"} <= set(ver["stats"])
    # three heights: one row per case (its distinct runs against its measured value), and the
    # paired test of the three case differences
    assert ver["scope"] == "cases" and ver["stats"]["method"] == "paired-tost" and ver["stats"]["n"] == 3
    assert all(pr["n_simulated"] == 3 and pr["n_measured"] == 1 for pr in ver["pairs"])
    assert {"ci_low", "ci_high", "ci_level", "power", "repeats_for_80_power", "paired"} <= set(ver["stats"])
    # one case, three jittered runs against the three measured set means: Welch
    mu1 = steps["mu_1"]["result"]["verification"]["compare"]["sliding_angle_deg"]
    assert mu1["scope"] == "case" and mu1["stats"]["method"] == "welch-tost"
    assert (mu1["stats"]["n_simulated"], mu1["stats"]["n_measured"]) == (3, 3)
    # the slope twin is deterministic: its 3 verification repeats are one run
    mur1 = steps["mu_r1"]["result"]["verification"]
    assert mur1["cases"][0]["deterministic"] is True and mur1["cases"][0]["n_runs"] == 1
    assert mur1["compare"]["rolling_distance_mm"]["stats"]["method"] == "one-sample-tost"
    assert steps["mu_r1"]["runs_total"] == 8 + 1
    # later steps ran with the calibrated values of earlier ones
    assert steps["mu_2"]["result"]["fixed"]["straw-steel.rolling_friction"] == {
        "value": p["straw-steel.rolling_friction"], "from": "mu_r1"}
    side = steps["side_plate"]["result"]["verification"]["compare"]["angle_of_repose_deg"]
    assert [pr["measured"] for pr in side["pairs"]] == [33.43, 34.31, 36.06, 37.42, 40.17]

    runs = _runs(store)
    assert {r["state"] for r in runs.values()} == {"complete"}
    assert all(r["attempts"] == 1 for r in runs.values())
    # running again reruns nothing and gives the same results
    again = run_campaign(campaign, store_path=store, progress=False, refine=False)
    assert again["parameters"] == p
    assert all(r["attempts"] == 1 for r in _runs(store).values())

    # status on the command line
    assert cli(["status", str(MOCK_EXAMPLE), "--store", str(store), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"steps", "parameters"} and out["parameters"] == p
    assert set(out["steps"]["e_s"]) >= {"state", "runs_done", "runs_total", "result"}

    # every calibrated value has its confidence interval, the same on every read of the store
    ci = out["parameters_ci"]
    assert set(ci) == set(p) and out["parameters_ci_level"] == 0.95
    for k, (lo, hi) in ci.items():
        # the interval is the solver's; the stored value may lie half its last digit from it
        assert lo - half_digit(p[k]) <= p[k] <= hi + half_digit(p[k]), k
    assert again["parameters_ci"] == status["parameters_ci"] == ci
    mu2_ci = steps["mu_2"]["result"]["ci"]
    assert {"level", "method", "n_boot", "n_failed", "intervals"} <= set(mu2_ci)
    assert mu2_ci["n_boot"] == 1000 and mu2_ci["seed"] == 0
    # the pile's angle is a list of three set means: SE = SD / sqrt(3); the collisions have a
    # single mean (taken as exact, flagged)
    assert mu2_ci["target_se_source"] == {"angle_of_repose_deg": "sets"}
    assert mu2_ci["target_se"]["angle_of_repose_deg"] == pytest.approx(
        float(np.std([34.17, 33.35, 32.92], ddof=1)) / math.sqrt(3), rel=1e-12)
    assert steps["e_s"]["result"]["ci"]["target_se_source"] == {"rebound_height_mm": "none"}
    assert mu2_ci["conditional_on"] == ["e_r", "e_s", "mu_1", "mu_r1"]
    # a level-set curve: the interval of the picked point and a band of the curve
    band = mu2_ci["band"]
    assert band["factor"] == "straw-straw.static_friction" and len(band["points"]) == len(inv["level_set"])
    lo, hi = ci["straw-straw.static_friction"]
    assert hi - lo > 0.005                  # the pile's seeds scatter and the target has an SE: not a point
    # the text of status: the interval beside each value
    assert cli(["status", str(MOCK_EXAMPLE), "--store", str(store)]) == 0
    text = capsys.readouterr().out
    assert "calibrated parameters (with 95 % confidence intervals):" in text
    assert f"CI [{lo:.4g}, {hi:.4g}]" in text
    assert "*: a target of that step is a single measured mean" in text


def test_a_store_written_before_intervals_still_loads(tmp_path, capsys):
    """A step result without ``ci`` (written by an earlier version) gives null intervals and
    "n/a" in the text; the rest of the status is unchanged."""
    (tmp_path / "c.yaml").write_text(DETERMINISTIC_CAMPAIGN)
    campaign = load_campaign(tmp_path / "c.yaml")
    status = run_campaign(campaign, progress=False)
    assert status["parameters_ci"]["straw-steel.rolling_friction"] is not None
    with Store(campaign.store_path) as store:
        s = store.get_steps(campaign.name)["mu_r1"]
        old = {k: v for k, v in s["result"].items() if k != "ci"}
        store.set_step(campaign.name, "mu_r1", 0, s["state"], s["config_hash"], old)
    from doe_straw.campaign import campaign_status

    st = campaign_status(campaign)
    assert st["parameters"] == status["parameters"]
    assert st["parameters_ci"] == {"straw-steel.rolling_friction": None} and st["parameters_ci_level"] is None
    assert cli(["status", str(tmp_path / "c.yaml")]) == 0
    out = capsys.readouterr().out
    assert "straw-steel.rolling_friction" in out and "CI n/a" in out


DETERMINISTIC_CAMPAIGN = """
name: slope-verification
backend: mock
steps:
  - name: mu_r1
    test: slope
    options: {start_distance_mm: 100, incline_deg: 30}
    factors: {straw-steel.rolling_friction: [0.15, 0.325]}
    design: {type: sweep, levels: 8}
    targets:
      - {index: rolling_distance_mm, measurement: slope.rolling_distance_mm}
    verification:
      repeats: 3
      compare:
        - {index: rolling_distance_mm, measurement: slope.rolling_distance_mm, tolerance: 10.0}
"""


def test_a_deterministic_step_is_verified_by_the_one_sample_test(tmp_path, capsys):
    from doe_straw.stats import verify

    (tmp_path / "c.yaml").write_text(DETERMINISTIC_CAMPAIGN)
    campaign = load_campaign(tmp_path / "c.yaml")
    step = campaign.step("mu_r1")
    assert step.deterministic() and step.planned_verification_runs == 1
    status = run_campaign(campaign, progress=False)
    s = status["steps"]["mu_r1"]
    assert s["state"] == "complete" and s["runs_total"] == s["runs_done"] == 8 + 1
    ver = s["result"]["verification"]
    assert ver["repeats"] == 3 and len(ver["cases"]) == 1
    case = ver["cases"][0]
    assert case["deterministic"] is True and case["n_runs"] == 1 and len(case["runs"]) == 1
    assert case["runs"][0]["seed"] == 0
    with Store(campaign.store_path) as store:
        links = [ln for ln in store.step_links(campaign.name, "mu_r1") if ln["phase"] == "verification"]
    assert [(ln["point"], ln["repeat"]) for ln in links] == [(1, 0)]       # stored links = planned runs
    entry = ver["compare"]["rolling_distance_mm"]
    st = entry["stats"]
    measured = [149.21, 151.46, 150.42]
    assert entry["scope"] == "case"
    assert st["method"] == "one-sample-tost" and st["reference"] == "simulated"
    assert (st["n_simulated"], st["n_measured"], st["df"]) == (1, 3, 2)
    sim = case["runs"][0]["indices"]["rolling_distance_mm"]
    # the same numbers as the statistics called directly on one run and the three set means
    direct = verify([sim], measured, tolerance=10.0, alpha=0.05)
    for k in ("t", "p", "tost_p", "ci_low", "ci_high", "power", "equivalent", "repeats_for_80_power"):
        assert st[k] == pytest.approx(direct[k], rel=1e-12), k
    assert st["paired"] is None and st["repeats_for_80_power"] in (1, None)
    # the pairs are honest: one row, one simulated value (no copies of it), the three set means
    (row,) = entry["pairs"]
    assert row["simulated_values"] == [sim] and row["measured_values"] == measured
    assert row["n_simulated"] == 1 and row["stats"]["method"] == "one-sample-tost"
    # status shows the method, the interval and the power
    assert cli(["status", str(tmp_path / "c.yaml")]) == 0
    out = capsys.readouterr().out
    assert "verification rolling_distance_mm: one-sample-tost, 1 simulated vs 3 measured" in out
    assert "90 % CI" in out and "power" in out


def test_status_before_any_run(tmp_path):
    campaign = load_campaign(MOCK_EXAMPLE)
    from doe_straw.campaign import campaign_status

    st = campaign_status(campaign, store_path=tmp_path / "none.sqlite")
    assert st["parameters"] == {}
    assert st["steps"]["e_s"] == {"state": "waiting", "runs_done": 0, "runs_total": 14,
                                  "runs_by_state": {"waiting": 14, "running": 0, "complete": 0, "failed": 0},
                                  "config_changed": False, "result": None, "runs_by_phase": {},
                                  "refine_rounds": 0, "verified": None, "verified_other": None}
    assert st["steps"]["mu_2"]["runs_total"] == 13 * 3 + 3     # 13 CCD points on 3 seeds + 3 verification


# --- resume after SIGKILL ---------------------------------------------------------------------------
KILL_CAMPAIGN = """
name: kill-test
backend: {{name: mock-slow, options: {{delay_s: 0.15, log_dir: '{log}'}}}}
execution: {{workers: 2, store: runs.sqlite}}
steps:
  - name: e_s
    test: drop
    factors: {{straw-steel.restitution: [0.3, 0.42]}}
    design: {{type: sweep, levels: 6}}
    targets:
      - {{index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
         at: {{release_height_mm: 70}}}}
    verification:
      cases: [{{release_height_mm: 40}}, {{release_height_mm: 100}}]
      compare:
        - {{index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
           match: release_height_mm}}
  - name: e_r
    test: pair-collision
    factors: {{straw-straw.restitution: [0.18, 0.9]}}
    design: {{type: sweep, levels: 4}}
    targets:
      - {{index: struck_height_mm, measurement: straw_straw_collision.struck_height_mm,
         at: {{release_height_mm: 70}}}}
    fixed: {{straw-steel.restitution: {{from: e_s}}}}
"""


def _count(path: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    if path.exists():
        for line in path.read_text().split():
            out[line] = out.get(line, 0) + 1
    return out


def _snapshot(db: Path) -> dict[str, tuple[str, str]]:
    """run_key -> (state, tag) read straight from the SQLite file."""
    con = sqlite3.connect(str(db), timeout=30)
    try:
        rows = con.execute("SELECT run_key, state, test, options_json, parameters_json FROM runs").fetchall()
    except sqlite3.OperationalError:   # tables not created yet
        rows = []
    finally:
        con.close()
    return {k: (s, scene_tag(t, json.loads(o), json.loads(p))) for k, s, t, o, p in rows}


def kill_when(cmd: list[str], env: dict, ready, timeout_s: float, message: str) -> None:
    """Start ``cmd`` in its own process group, SIGKILL the group (the campaign process and its
    pool workers) as soon as ``ready()`` is true, fail the test with ``message`` after
    ``timeout_s``."""
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            if ready():
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.02)
        else:
            pytest.fail(message)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    time.sleep(0.2)


def test_resume_after_sigkill(tmp_path):
    log = tmp_path / "log"
    log.mkdir()
    cfg = tmp_path / "kill.yaml"
    cfg.write_text(KILL_CAMPAIGN.format(log=log))
    db = tmp_path / "runs.sqlite"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               DOE_STRAW_PLUGINS="tests.test_campaign_run")
    cmd = [sys.executable, "-c", _CLI, "run", str(cfg), "--no-progress"]
    kill_when(cmd, env, lambda: db.exists() and sum(s == "complete" for s, _ in _snapshot(db).values()) >= 4,
              60.0, "the campaign did not get going within 60 s")
    at_kill = _snapshot(db)
    from doe_straw.campaign import campaign_status

    mid = campaign_status(load_campaign(cfg))
    assert mid["steps"]["e_s"]["state"] == "running"
    assert sum(s["runs_done"] for s in mid["steps"].values()) == sum(s == "complete" for s, _ in at_kill.values())
    assert sum(s["runs_total"] for s in mid["steps"].values()) == 6 + 2 + 4
    starts_at_kill = _count(log / "starts.log")
    states = [s for s, _ in at_kill.values()]
    assert "complete" in states and set(states) != {"complete"}, states

    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    final = _snapshot(db)
    assert len(final) == 6 + 2 + 4
    assert {s for s, _ in final.values()} == {"complete"}
    starts, ends = _count(log / "starts.log"), _count(log / "ends.log")
    for key, (state, tag) in final.items():
        before = at_kill.get(key, ("absent", tag))[0]
        if before == "complete":        # nothing run twice: done before the kill, not run again
            assert starts[tag] == 1 and ends[tag] == 1, (key, before)
        elif before in ("waiting", "absent"):   # nothing lost: never started before, ran once now
            assert starts_at_kill.get(tag, 0) == 0 and starts[tag] == 1 and ends[tag] == 1, (key, before)
        else:                           # in flight at the kill: its result was lost, so it ran again
            assert before == "running"
            assert starts[tag] == starts_at_kill.get(tag, 0) + 1 and 1 <= ends[tag] <= 2, (key, before)
    with Store(db) as st:
        steps = st.get_steps("kill-test")
    assert steps["e_s"]["state"] == steps["e_r"]["state"] == "complete"
    assert steps["e_s"]["result"]["calibrated"]["straw-steel.restitution"] == calibrated_approx(
        math.sqrt(9.17 / 70))


# --- failed runs ----------------------------------------------------------------------------------------
FAIL_CAMPAIGN = """
name: fail-test
backend: {{name: mock-failing, options: {{fail_above: {fail_above}}}}}
steps:
  - name: e_s
    test: drop
    factors: {{straw-steel.restitution: [0.335, 0.392]}}
    design: {{type: sweep, levels: 5}}
    targets:
      - {{index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
         at: {{release_height_mm: 70}}}}
  - name: after
    test: drop
    factors: {{straw-steel.restitution: [0.3, 0.36]}}
    design: {{type: sweep, levels: 4}}
    targets: [{{index: rebound_height_mm, value: 8.0}}]
"""


def test_failed_runs_recorded_and_step_fails(tmp_path, capsys):
    cfg = tmp_path / "fail.yaml"
    cfg.write_text(FAIL_CAMPAIGN.format(fail_above=0.37))   # levels 0.37775 and 0.392 diverge
    campaign = load_campaign(cfg)
    lines: list[str] = []
    status = run_campaign(campaign, progress=False, log=lines.append)
    st = status["steps"]["e_s"]
    assert st["state"] == "failed"
    assert st["runs_by_state"] == {"waiting": 0, "running": 0, "complete": 3, "failed": 2}
    res = st["result"]
    assert "only 3 of 5 design runs" in res["error"] and "min_runs" in res["error"]
    assert [f["error_type"] for f in res["failed_runs"]] == ["SimulationDiverged"] * 2
    assert "made-up divergence at restitution 0.377" in res["failed_runs"][0]["message"]
    assert status["steps"]["after"]["state"] == "waiting"          # the campaign stopped
    assert any("e_s FAILED" in line for line in lines)
    runs = _runs(tmp_path / "fail.sqlite")
    failed = [r for r in runs.values() if r["state"] == "failed"]
    assert len(failed) == 2 and all(r["error_type"] == "SimulationDiverged" for r in failed)
    assert all("SimulationDiverged" in r["error_traceback"] for r in failed)
    # the command line reports it and exits 1; the failed runs are not retried ...
    assert cli(["run", str(cfg), "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert "step(s) e_s failed" in captured.err and "SimulationDiverged" in captured.out
    assert all(r["attempts"] == 1 for r in _runs(tmp_path / "fail.sqlite").values())
    # ... unless asked to
    assert cli(["run", str(cfg), "--no-progress", "--retry-failed"]) == 1
    assert sorted(r["attempts"] for r in _runs(tmp_path / "fail.sqlite").values()) == [1, 1, 1, 2, 2]


def test_step_continues_when_enough_runs_remain(tmp_path):
    cfg = tmp_path / "fail.yaml"
    cfg.write_text(FAIL_CAMPAIGN.format(fail_above=0.385))   # only the level 0.392 diverges
    status = run_campaign(load_campaign(cfg), progress=False)
    st = status["steps"]["e_s"]
    assert st["state"] == "complete"
    assert st["runs_by_state"]["failed"] == 1 and st["runs_done"] == 4
    res = st["result"]
    assert res["fit_runs"] == {"rebound_height_mm": 4} and res["min_runs"] == 4
    assert len(res["failed_runs"]) == 1 and res["failed_runs"][0]["values"] == {"straw-steel.restitution": 0.392}
    assert res["warnings"] == ["1 design run(s) failed"]
    assert res["calibrated"]["straw-steel.restitution"] == calibrated_approx(math.sqrt(9.17 / 70))
    assert status["steps"]["after"]["state"] == "complete"
    # the parameter table holds the latest step's value of a key calibrated twice
    assert status["parameters"]["straw-steel.restitution"] == calibrated_approx(math.sqrt(8.0 / 70))
    assert status["parameter_steps"]["straw-steel.restitution"] == "after"


# --- surrogates, shared store --------------------------------------------------------------------------
SHARED = """
name: {name}
backend: mock
steps:
  - name: e_s
    test: drop
    factors: {{straw-steel.restitution: [0.335, 0.392]}}
    design: {{type: sweep, levels: 6}}
    surrogate: {surrogate}
    targets:
      - {{index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
         at: {{release_height_mm: 70}}}}
"""


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("surrogate", ["linear", "cubic", "{name: gp, options: {n_restarts_optimizer: 0}}"])
def test_other_surrogates(tmp_path, surrogate):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(SHARED.format(name="surrogates", surrogate=surrogate))
    status = run_campaign(load_campaign(cfg), progress=False)
    e = status["parameters"]["straw-steel.restitution"]
    # h = 70 e^2 is nearly linear over the narrow range: every surrogate lands close to sqrt(9.17/70)
    assert e == pytest.approx(math.sqrt(9.17 / 70), abs=2e-3)
    model = status["steps"]["e_s"]["result"]["fit"]["rebound_height_mm"]["model"]
    assert model == ("gp" if "gp" in surrogate else "polynomial")


def test_runs_are_shared_across_campaigns(tmp_path):
    db = tmp_path / "shared.sqlite"
    for name in ("first", "second"):
        cfg = tmp_path / f"{name}.yaml"
        cfg.write_text(SHARED.format(name=name, surrogate="quadratic"))
        status = run_campaign(load_campaign(cfg), store_path=db, progress=False)
        assert status["steps"]["e_s"]["runs_done"] == 6
    runs = _runs(db)
    assert len(runs) == 6 and all(r["attempts"] == 1 for r in runs.values())


# --- Dask ----------------------------------------------------------------------------------------------
DASK_CAMPAIGN = """
name: dask-test
backend: mock
steps:
  - name: e_s
    test: drop
    factors: {straw-steel.restitution: [0.335, 0.392]}
    design: {type: sweep, levels: 5}
    targets:
      - {index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
         at: {release_height_mm: 70}}
    verification:
      cases: [{release_height_mm: 40}, {release_height_mm: 70}, {release_height_mm: 100}]
      compare:
        - {index: rebound_height_mm, measurement: straw_steel_collision.rebound_height_mm,
           match: release_height_mm, tolerance: 1.0}
  - name: mu_2
    test: lifting-cylinder
    options: {n_straws: 200}
    factors:
      straw-straw.static_friction: [0.35, 0.45]
      straw-straw.rolling_friction: [0.06, 0.08]
    design: {type: ccd, alpha: 1.414, center: 5}
    targets:
      - {index: angle_of_repose_deg, measurement: lifting_cylinder.angle_of_repose_deg}
    fixed: {straw-steel.restitution: {from: e_s}}
    verification:
      repeats: 3
      compare:
        - {index: angle_of_repose_deg, measurement: lifting_cylinder.angle_of_repose_deg, tolerance: 1.5}
"""


def _comparable(path: Path, campaign: str) -> tuple[dict, dict]:
    with Store(path) as st:
        runs = {k: {"state": r["state"], "indices": r["indices"], "test": r["test"], "options": r["options"],
                    "parameters": r["parameters"], "seed": r["seed"], "attempts": r["attempts"],
                    "diagnostics": {d: x for d, x in r["diagnostics"].items() if d != "wall_time_s"}}
                for k, r in st.get_runs().items()}
        steps = {n: (s["state"], s["result"]) for n, s in st.get_steps(campaign).items()}
    return runs, steps


def test_dask_local_cluster_gives_the_same_store_as_the_pool(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    cfg = tmp_path / "dask.yaml"
    cfg.write_text(DASK_CAMPAIGN)
    pool_db, dask_db = tmp_path / "pool.sqlite", tmp_path / "dask.sqlite"
    status = run_campaign(load_campaign(cfg), store_path=pool_db, workers=2, progress=False)
    assert all(s["state"] == "complete" for s in status["steps"].values())
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        assert cli(["run", str(cfg), "--store", str(dask_db), "--scheduler", cluster.scheduler_address,
                    "--no-progress"]) == 0
    pool_runs, pool_steps = _comparable(pool_db, "dask-test")
    dask_runs, dask_steps = _comparable(dask_db, "dask-test")
    # 5 levels + 3 heights; 13 CCD points on 3 seeds (a pile's default repeats) + 3 seeded verification repeats
    # (+ the refinement rounds the pile step needed: the same on both, see pool_steps == dask_steps)
    assert status["steps"]["mu_2"]["runs_by_phase"]["design"] == 13 * 3
    assert sorted(pool_runs) == sorted(dask_runs) and len(pool_runs) == sum(s["runs_total"]
                                                                             for s in status["steps"].values())
    assert len(pool_runs) >= 5 + 3 + 13 * 3 + 3
    assert pool_runs == dask_runs
    assert pool_steps == dask_steps and pool_steps["mu_2"][0] == "complete"
