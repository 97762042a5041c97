"""Refinement rounds, model choice with factor transforms, verification repeats by power, and
the store's schema migration, on the mock backend (closed forms, seconds).

The slope is the worked case: the mock's rolling distance is the closed form of a body that
rolls without sliding and stops when rolling resistance has taken its potential energy,
s = s0 (sin b - mu_r cos b) / mu_r (s0 = 100 mm start distance, b = 30 deg), exactly linear in
1/mu_r.  A quadratic in mu_r over a wide range misses it; the refinement round must find the
reciprocal model and land on the closed-form root mu_r = s0 sin b / (s0 cos b + s).
"""

from __future__ import annotations

import math
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from doe_straw.campaign import campaign_status, load_campaign, parse_campaign, run_campaign
from doe_straw.campaign.config import CampaignConfigError
from doe_straw.campaign.store import SCHEMA_VERSION, Store
from tests.calibrated import calibrated_approx
from tests.test_campaign_run import _CLI, _count, _snapshot, cli, kill_when

ROOT = Path(__file__).resolve().parents[1]

# the measured rolling distances (packaged rice-straw measurements, slope: three sets)
MEASURED_S_MM = (149.21 + 151.46 + 150.42) / 3

SLOPE = """
name: refine-slope
backend: {backend}
execution: {{workers: {workers}, store: runs.sqlite}}
steps:
  - name: mu_r1
    test: slope
    factors: {{straw-steel.rolling_friction: [0.05, 0.6]}}
    design: {{type: sweep, levels: 5}}
    surrogate: quadratic
    targets:
      - {{index: rolling_distance_mm, measurement: slope.rolling_distance_mm}}
    verification:
      compare:
        - {{index: rolling_distance_mm, measurement: slope.rolling_distance_mm, tolerance: 3.0}}
"""


def _write(tmp_path: Path, backend: str = "mock", workers: int = 1, name: str = "slope.yaml") -> Path:
    cfg = tmp_path / name
    cfg.write_text(SLOPE.format(backend=backend, workers=workers))
    return cfg


def _closed_form_mu_r(s_mm: float, s0_mm: float = 100.0, incline_deg: float = 30.0) -> float:
    b = math.radians(incline_deg)
    return s0_mm * math.sin(b) / (s0_mm * math.cos(b) + s_mm)


def test_a_misfitting_quadratic_is_refined_to_the_reciprocal_model(tmp_path):
    cfg = _write(tmp_path)
    lines: list[str] = []
    status = run_campaign(load_campaign(cfg), progress=False, log=lines.append)
    st = status["steps"]["mu_r1"]
    res = st["result"]
    ref = res["refinement"]
    r0, r1 = ref["rounds"]
    # round 0: the quadratic's root misses by more than the tolerance, a bias the one-sample test detects
    assert r0["verified"] is False and any("differs from the measurement" in x for x in r0["reasons"])
    # round 1: every candidate fitted to the runs in the box; the reciprocal model wins and verifies
    assert r1["surrogates"]["rolling_distance_mm"] == "linear in 1/straw-steel.rolling_friction"
    choice = r1["model_choice"]["rolling_distance_mm"]
    assert choice["chosen"]["transforms"] == ["reciprocal"] and len(choice["candidates"]) == 9
    assert r1["verified"] is True and r1["reasons"] == [] and ref["verified"] is True
    assert ref["n_rounds"] == 1 and ref["stop_reason"] is None
    # the box: the round-0 solution +- 0.25 x the range, clipped to it
    lo, hi = r1["box"]["straw-steel.rolling_friction"]
    c = r0["calibrated"]["straw-steel.rolling_friction"]
    assert lo == pytest.approx(max(0.05, c - 0.25 * 0.55), abs=1e-9) and hi == pytest.approx(c + 0.25 * 0.55, abs=1e-9)
    # the closed-form root for the measured mean distance (the fit is exact in 1/mu_r)
    assert status["parameters"]["straw-steel.rolling_friction"] == calibrated_approx(
        _closed_form_mu_r(MEASURED_S_MM))
    sim = res["verification"]["compare"]["rolling_distance_mm"]["pairs"][0]["simulated"]
    assert abs(sim - MEASURED_S_MM) / MEASURED_S_MM < 0.02
    # runs: 5 design + 5 in the round's box + one deterministic verification run per round
    assert st["runs_by_phase"] == {"design": 5, "refine": 5, "verification": 2}
    assert st["refine_rounds"] == 1 and st["verified"] is True and st["runs_done"] == st["runs_total"] == 12
    assert ref["runs_added"] == 6 <= ref["settings"]["max_runs"]
    assert any("refinement round 1" in x for x in lines)
    # the interval is the final round's (inside its box)
    iv = status["parameters_ci"]["straw-steel.rolling_friction"]
    assert lo <= iv[0] < status["parameters"]["straw-steel.rolling_friction"] < iv[1] <= hi


def test_no_refine_then_refine_then_no_refine(tmp_path, capsys):
    cfg = _write(tmp_path)
    camp = load_campaign(cfg)
    first = run_campaign(camp, progress=False, refine=False)
    st = first["steps"]["mu_r1"]
    assert st["runs_by_phase"] == {"design": 5, "verification": 1} and st["verified"] is False
    assert "refinement" not in st["result"]
    assert any("does not verify (refinement is off for this run)" in w for w in st["result"]["warnings"])
    # a completed campaign gains its refinement on the next run, reusing every stored run
    with Store(tmp_path / "runs.sqlite") as s:
        before = set(s.get_runs())
    second = run_campaign(camp, progress=False)
    with Store(tmp_path / "runs.sqlite") as s:
        after = s.get_runs()
    assert before < set(after) and len(after) - len(before) == 6
    assert all(r["attempts"] == 1 for r in after.values())          # nothing ran twice
    assert second["steps"]["mu_r1"]["refine_rounds"] == 1 and second["steps"]["mu_r1"]["verified"] is True
    # status in text shows the rounds
    assert cli(["status", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "refinement: 1 round(s), 6 run(s) added" in out and "round 1:" in out
    # --no-refine again: round 0's result, the round's links dropped, no new run
    assert cli(["run", str(cfg), "--no-refine", "--no-progress"]) == 0
    third = campaign_status(camp)
    assert third["steps"]["mu_r1"]["runs_by_phase"] == {"design": 5, "verification": 1}
    assert third["parameters"] == first["parameters"]
    with Store(tmp_path / "runs.sqlite") as s:
        assert set(s.get_runs()) == set(after)


def test_the_refinement_budget_stops_rounds(tmp_path):
    text = SLOPE.format(backend="mock", workers=1).replace(
        "    surrogate: quadratic\n", "    surrogate: quadratic\n    refine: {max_rounds: 3, max_runs: 4}\n")
    cfg = tmp_path / "budget.yaml"
    cfg.write_text(text)
    status = run_campaign(load_campaign(cfg), progress=False)
    res = status["steps"]["mu_r1"]["result"]
    ref = res["refinement"]
    # a round needs 5 design runs + 1 verification run: more than the 4 allowed, so none runs
    assert ref["n_rounds"] == 0 and ref["runs_added"] == 0 and ref["verified"] is False
    assert "round 1 needs 6 run(s) and 4 of max_runs 4 are left" in ref["stop_reason"]
    assert any("does not verify after 0 refinement round(s)" in w for w in res["warnings"])
    assert status["steps"]["mu_r1"]["state"] == "complete"


def test_refinement_config_errors(tmp_path):
    base = SLOPE.format(backend="mock", workers=1)
    cases = {
        "    refine: {shrink: 0.7}\n": ("steps[0].refine.shrink", "in (0, 0.5]"),
        "    refine: {max_round: 2}\n": ("steps[0].refine.max_round", "did you mean 'max_rounds'"),
        "    refine: {max_runs: 0}\n": ("steps[0].refine.max_runs", ">= 1"),
    }
    for line, (path, words) in cases.items():
        with pytest.raises(CampaignConfigError) as exc:
            parse_campaign(base.replace("    surrogate: quadratic\n", "    surrogate: quadratic\n" + line))
        probs = [p for p in exc.value.problems if p.path == path]
        assert probs and words in probs[0].message, (line, [p.render() for p in exc.value.problems])
    with pytest.raises(CampaignConfigError) as exc:
        parse_campaign(base.replace("    surrogate: quadratic\n",
                                    "    surrogate: {name: quadratic, alternatives: [quartic]}\n"))
    p = exc.value.problems[0]
    assert p.path == "steps[0].surrogate.alternatives[0]" and "quartic" in p.message and "cubic" in p.message
    with pytest.raises(CampaignConfigError) as exc:
        parse_campaign(base.replace("    surrogate: quadratic\n",
                                    "    surrogate: {name: quadratic, transforms: [sqrt]}\n"))
    assert exc.value.problems[0].path == "steps[0].surrogate.transforms[0]"
    with pytest.raises(CampaignConfigError) as exc:
        parse_campaign(base.replace("      compare:\n", "      repeats: 3\n      max_repeats: 2\n      compare:\n"))
    assert exc.value.problems[0].path == "steps[0].verification.max_repeats"
    # defaults: on, 2 rounds, shrink 0.25, the step's own runs as budget, the polynomial alternatives
    c = parse_campaign(base)
    s = c.steps[0]
    assert s.refine == {"max_rounds": 2, "max_runs": 5 + 1, "shrink": 0.25}
    assert s.alternatives == ["linear", "cubic"] and s.transforms == ["none", "reciprocal", "log"]
    assert parse_campaign(base.replace("    surrogate: quadratic\n", "    surrogate: quadratic\n    refine: false\n")
                          ).steps[0].refine is None


def test_the_report_shows_each_round(tmp_path):
    from doe_straw.report import write_report

    cfg = _write(tmp_path)
    run_campaign(load_campaign(cfg), progress=False)
    index = write_report(cfg, tmp_path / "report")
    html = index.read_text()
    text = " ".join(html.split())
    assert "<h3>Refinement</h3>" in html and "1 refinement round(s), 6 run(s) added" in text
    assert "linear in 1/straw-steel.rolling_friction" in text
    import pandas as pd

    rows = pd.read_csv(tmp_path / "report" / "refinement_mu_r1.csv")
    assert list(rows["round"]) == [0, 1] and rows.loc[1, "verification"] == "rolling_distance_mm: equivalent"
    assert "fig_mu_r1_refinement.png" in html and (tmp_path / "report" / "fig_mu_r1_refinement.png").is_file()
    assert "This step needed <b>12 DEM run(s)</b>: 5 design run(s) for 5 design point(s) x 1 repeat(s) + 5 run(s) in 1 refinement round(s) + 2 verification run(s)" in text


# --- killed mid-refinement ------------------------------------------------------------------------------
def _refine_progress(db: Path) -> tuple[int, int]:
    """(refinement links, of which complete) read straight from the SQLite file."""
    con = sqlite3.connect(str(db), timeout=30)
    try:
        rows = con.execute("SELECT r.state FROM step_runs s JOIN runs r USING (run_key) WHERE s.phase = 'refine'"
                           ).fetchall()
    except sqlite3.OperationalError:
        rows = []
    finally:
        con.close()
    return len(rows), sum(1 for (s,) in rows if s == "complete")


def test_a_campaign_killed_mid_refinement_resumes_to_the_uninterrupted_result(tmp_path):
    log = tmp_path / "log"
    log.mkdir()
    backend = f"{{name: mock-slow, options: {{delay_s: 0.3, log_dir: '{log}'}}}}"
    cfg = _write(tmp_path, backend=backend, workers=2)
    db = tmp_path / "runs.sqlite"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               DOE_STRAW_PLUGINS="tests.test_campaign_run")
    cmd = [sys.executable, "-c", _CLI, "run", str(cfg), "--no-progress"]

    def mid_refinement() -> bool:
        n, done = _refine_progress(db) if db.exists() else (0, 0)
        return bool(n) and 1 <= done < n

    kill_when(cmd, env, mid_refinement, 90.0, "the campaign did not reach its refinement round within 90 s")
    at_kill = _snapshot(db)
    starts_at_kill = _count(log / "starts.log")
    assert "complete" in {s for s, _ in at_kill.values()} and {s for s, _ in at_kill.values()} != {"complete"}

    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    final = _snapshot(db)
    starts, ends = _count(log / "starts.log"), _count(log / "ends.log")
    for key, (state, tag) in final.items():
        assert state == "complete"
        before = at_kill.get(key, ("absent", tag))[0]
        if before == "complete":      # done before the kill: not run again
            assert starts[tag] == 1 and ends[tag] == 1, (key, before)
        elif before in ("waiting", "absent"):
            assert starts_at_kill.get(tag, 0) == 0 and starts[tag] == 1, (key, before)
        else:                         # in flight at the kill: lost, so run once more
            assert starts[tag] == starts_at_kill.get(tag, 0) + 1, (key, before)

    # the same campaign uninterrupted, in this process, on the plain mock (same results, same runs)
    ref_dir = tmp_path / "uninterrupted"
    ref_dir.mkdir()
    ref = run_campaign(load_campaign(_write(ref_dir)), progress=False)
    with Store(db) as s:
        resumed = s.get_steps("refine-slope")["mu_r1"]["result"]
    plain = ref["steps"]["mu_r1"]["result"]
    assert resumed["calibrated"] == plain["calibrated"] and resumed["ci"] == plain["ci"]
    strip = lambda rounds: [{k: v for k, v in r.items()} for r in rounds]  # noqa: E731
    assert strip(resumed["refinement"]["rounds"]) == strip(plain["refinement"]["rounds"])
    assert len(final) == ref["steps"]["mu_r1"]["runs_total"] == 12


# --- verification repeats chosen by power -------------------------------------------------------------
def test_verification_repeats_chosen_by_power():
    """The decision of the repeats by power on real statistics (doe_straw.stats.verify): a noisy
    simulated side (SD 1.2 deg, 3 repeats) against 12 measured sets (SD 0.4 deg) cannot decide
    within +-1.5 deg; more simulated repeats can, so the case gets the repeats 80 % power needs.
    A detected difference, an equivalent case, a deterministic case or a need beyond the cap
    gets none."""
    from doe_straw.campaign.steps import repeats_by_power
    from doe_straw.stats import verify

    rng = np.random.default_rng(3)
    meas = list(33.5 + 0.4 * rng.standard_normal(12))

    def ver(sims, deterministic=False):
        st = verify(sims, meas, tolerance=1.5, alpha=0.05)
        return {"compare": {"a": {"pairs": [{"case": 1, "deterministic": deterministic, "n_simulated": len(sims),
                                             "stats": st}]}}}, st

    v, st = ver([33.0, 35.2, 32.9])
    assert st["equivalent"] is False and st["p"] >= 0.05 and st["repeats_for_80_power"] is not None
    n = st["repeats_for_80_power"]
    assert 3 < n <= 30
    assert repeats_by_power(v, 0.05, 30) == {1: n}
    assert repeats_by_power(v, 0.05, n - 1) == {}                       # beyond the cap: reported, not run
    assert repeats_by_power(ver([33.0, 35.2, 32.9], deterministic=True)[0], 0.05, 30) == {}
    v2, st2 = ver([36.0, 36.4, 35.8])                                   # a clear bias: refinement's business
    assert st2["p"] < 0.05 and repeats_by_power(v2, 0.05, 30) == {}
    v3, st3 = ver([33.4, 33.6, 33.5])                                   # already equivalent
    assert st3["equivalent"] is True and repeats_by_power(v3, 0.05, 30) == {}


# --- schema migration -----------------------------------------------------------------------------------
_V1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE runs (
    run_key TEXT PRIMARY KEY, test TEXT NOT NULL, options_json TEXT NOT NULL, parameters_json TEXT NOT NULL,
    material_json TEXT NOT NULL, backend TEXT NOT NULL, backend_version TEXT NOT NULL,
    backend_options_json TEXT NOT NULL, seed INTEGER,
    state TEXT NOT NULL CHECK (state IN ('waiting', 'running', 'complete', 'failed')), owner TEXT,
    attempts INTEGER NOT NULL DEFAULT 0, indices_json TEXT, diagnostics_json TEXT, error_type TEXT,
    error_message TEXT, error_traceback TEXT, created_at REAL NOT NULL, started_at REAL, finished_at REAL);
CREATE TABLE step_runs (
    campaign TEXT NOT NULL, step TEXT NOT NULL,
    phase TEXT NOT NULL CHECK (phase IN ('design', 'verification')),
    point INTEGER NOT NULL, repeat INTEGER NOT NULL, run_key TEXT NOT NULL REFERENCES runs (run_key),
    PRIMARY KEY (campaign, step, phase, point, repeat));
INSERT INTO meta VALUES ('schema_version', '1');
INSERT INTO runs (run_key, test, options_json, parameters_json, material_json, backend, backend_version,
                  backend_options_json, state, created_at)
    VALUES ('k1', 'drop', '{}', '{}', '{}', 'mock', 'mock-2', '{}', 'complete', 0);
INSERT INTO step_runs VALUES ('c', 's', 'design', 1, 0, 'k1');
"""


def test_a_version_1_store_is_migrated_in_place(tmp_path):
    db = tmp_path / "old.sqlite"
    con = sqlite3.connect(str(db))
    con.executescript(_V1)
    con.commit()
    con.close()
    with Store(db) as st:
        assert st.step_links("c", "s") == [{"phase": "design", "round": 0, "point": 1, "repeat": 0,
                                            "run_key": "k1", "state": "complete"}]
        st.link_runs("c", "s", "refine", [(1, 0, "k1")], round_no=1)   # the new phase is accepted
        assert [ln["phase"] for ln in st.step_links("c", "s")] == ["design", "refine"]
    con = sqlite3.connect(str(db))
    assert con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0] == SCHEMA_VERSION == "2"
    con.close()


# --- factor transforms and the model choice -------------------------------------------------------------
def test_factor_transforms_fit_predict_and_gradient():
    from surrogates import make_surrogate
    from straw_errors import SurrogateError

    mu = np.linspace(0.08, 0.325, 8)
    b = math.radians(30)
    s = 100 * (math.sin(b) - mu * math.cos(b)) / mu              # exactly linear in 1/mu
    m = make_surrogate("linear", factor_names=["mu"], factor_ranges=[(0.08, 0.325)],
                       factor_transforms=["reciprocal"]).fit(mu[:, None], s)
    assert m.results_.r2 == pytest.approx(1.0, abs=1e-12)
    x = 0.156
    assert m.predict([[x]])[0] == pytest.approx(100 * (math.sin(b) - x * math.cos(b)) / x, rel=1e-10)
    assert m.gradient([[x]])[0, 0] == pytest.approx(-100 * math.sin(b) / x ** 2, rel=1e-8)   # d/dmu of s
    # coded -1 and +1 stay at the range ends
    assert m.coding_.code(np.array([[0.08], [0.325]]))[:, 0] == pytest.approx([-1.0, 1.0])
    assert m.to_dict()["factor_transforms"] == ["reciprocal"]
    lg = make_surrogate("linear", factor_names=["e"], factor_transforms=["log"]).fit(mu[:, None], np.log(mu))
    assert lg.predict([[0.2]])[0] == pytest.approx(math.log(0.2), rel=1e-10)
    with pytest.raises(SurrogateError, match="needs factor 'mu' > 0"):
        make_surrogate("linear", factor_names=["mu"], factor_transforms=["log"]).fit(mu[:, None] - 0.1, s)
    with pytest.raises(SurrogateError, match="factor_transforms"):
        make_surrogate("linear", factor_names=["mu"], factor_transforms=["sqrt"]).fit(mu[:, None], s)
    # the report's predictor from the stored fit agrees with the model
    from doe_straw.report.html import _poly_predictor

    assert _poly_predictor(m.to_dict())(np.array([[x]]))[0][0] == pytest.approx(m.predict([[x]])[0], rel=1e-12)


def test_model_choice_keeps_the_reciprocal_for_a_hyperbola_and_the_quadratic_for_a_parabola():
    from doe_straw.model_choice import choose_surrogate

    rng = np.random.default_rng(0)
    mu = np.repeat(np.linspace(0.08, 0.325, 6), 2)
    b = math.radians(30)
    s = 100 * (math.sin(b) - mu * math.cos(b)) / mu + rng.normal(0, 0.5, mu.size)
    c = choose_surrogate(mu[:, None], s, factor_names=["mu"], factor_ranges=[(0.08, 0.325)],
                         surrogates=["quadratic", "linear", "cubic"], transforms=["none", "reciprocal", "log"])
    # the reciprocal wins (with this noise a quadratic in 1/mu may edge out the straight line by PRESS)
    assert c.chosen.transforms == ("reciprocal",) and c.chosen.surrogate in ("linear", "quadratic")
    assert f"kept {c.chosen.surrogate} in 1/mu" in c.reason
    plain = [x for x in c.candidates if x.transforms == ("none",)]
    assert all(x.r2_pred < c.chosen.r2_pred for x in plain)
    y = 3 + 2 * mu - 9 * mu ** 2 + rng.normal(0, 0.001, mu.size)
    c2 = choose_surrogate(mu[:, None], y, factor_names=["mu"], factor_ranges=[(0.08, 0.325)],
                          surrogates=["quadratic", "linear", "cubic"], transforms=["none"])
    assert c2.chosen.surrogate == "quadratic" and c2.chosen.transforms == ("none",)


# --- verification on a second backend -----------------------------------------------------------------
def test_verification_on_a_second_backend_is_reported_beside(tmp_path):
    """Calibrate on the mock, verify on the slowed mock too (another backend name, so other
    runs): the second verdict is reported, the first decides."""
    log = tmp_path / "log"
    log.mkdir()
    text = SLOPE.format(backend="mock", workers=1).replace(
        "      compare:\n", f"      backend: {{name: mock-slow, options: {{delay_s: 0.0, log_dir: '{log}'}}}}\n"
                             "      compare:\n")
    cfg = tmp_path / "other.yaml"
    cfg.write_text(text)
    status = run_campaign(load_campaign(cfg), progress=False)
    st = status["steps"]["mu_r1"]
    other = st["result"]["verification_other"]
    assert other["backend"]["name"] == "mock-slow" and other["backend"]["version"] == "mock-1+slow"
    assert st["runs_by_phase"]["other-verification"] == 1 and _count(log / "starts.log")
    # the same closed form on both: the same simulated distance, the same verdict
    a = st["result"]["verification"]["compare"]["rolling_distance_mm"]["pairs"][0]["simulated"]
    b = other["compare"]["rolling_distance_mm"]["pairs"][0]["simulated"]
    assert a == pytest.approx(b, rel=1e-12) and st["verified_other"] is st["verified"] is True
    from doe_straw.report import write_report

    html = write_report(cfg, tmp_path / "report").read_text()
    assert "Verification on mock-slow" in html


def test_verification_between_engines_needs_matching_contact_laws():
    base = SLOPE.format(backend="{name: numba, options: {contact_model: %s}}", workers=1).replace(
        "      compare:\n", "      backend: {name: liggghts, options: {rolling_model: %s}}\n      compare:\n")
    with pytest.raises(CampaignConfigError) as exc:
        parse_campaign(base % ("edem", "cdt"))
    p = exc.value.problems[0]
    assert p.path == "steps[0].verification.backend" and "no LIGGGHTS counterpart" in p.message
    with pytest.raises(CampaignConfigError) as exc:
        parse_campaign(base % ("liggghts-cdt", "epsd2"))
    assert "the rolling model follows the preset" in exc.value.problems[0].message
    c = parse_campaign(base % ("liggghts-epsd2", "epsd2"))
    assert c.steps[0].verification.backend == ("liggghts", {"rolling_model": "epsd2"})


def test_an_unknown_contact_model_is_a_validation_error():
    text = SLOPE.format(backend="{name: numba, options: {contact_model: edem-xyz}}", workers=1)
    with pytest.raises(CampaignConfigError) as exc:
        parse_campaign(text)
    p = exc.value.problems[0]
    assert p.path == "backend.options" and "'edem-xyz'" in p.message and "liggghts-epsd2" in p.message
    text = SLOPE.format(backend="{name: numba, options: {contact_model: liggghts-cdt, clamp_normal_force: true}}",
                        workers=1)
    with pytest.raises(CampaignConfigError, match="clamp_normal_force"):
        parse_campaign(text)
