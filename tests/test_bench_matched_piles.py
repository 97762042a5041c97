"""The comparison of bench/matched_piles.py: Welch's two one-sided tests of the difference of the
mean angles, built-in preset - LIGGGHTS, within +-1.5 deg at alpha 0.05, on the seeds both
engines have run."""

import math

import pytest
from scipy import stats

from tests.scripts import load_script


def _bench():
    return load_script("bench/matched_piles.py")


def test_interval_on_hand_values():
    r = _bench().decide([40.0, 41.0, 42.0], [40.5, 41.5, 42.5])
    # by hand: d = -0.5, SE = sqrt(1/3 + 1/3), df = 4 (equal SDs and sizes), 90 % interval d +- t_0.95(4) SE
    half = stats.t.ppf(0.95, 4) * math.sqrt(2.0 / 3.0)
    assert r["difference"] == pytest.approx(-0.5)
    assert (r["ci_low"], r["ci_high"]) == pytest.approx((-0.5 - half, -0.5 + half))
    assert r["verdict"] == "undecided"          # -2.24 .. +1.24 straddles -1.5


def test_verdicts():
    decide = _bench().decide
    tight = [40.0, 40.1, 39.9, 40.05, 39.95]
    assert decide(tight, [x + 0.2 for x in tight])["verdict"] == "equivalent"
    assert decide(tight, [x + 3.0 for x in tight])["verdict"] == "different"
    assert decide(tight, [x - 3.0 for x in tight])["verdict"] == "different"
    assert decide(tight, [x + 1.5 for x in tight])["verdict"] == "undecided"   # the interval holds +1.5
    # a failed pile (NaN) is a tried seed without a value; fewer than 2 values on a side decide nothing
    r = decide([40.0, math.nan, 41.0], [40.0, math.nan, math.nan])
    assert (r["n_numba"], r["n_liggghts"], r["verdict"]) == (2, 1, "undecided")


def test_seeds_for_power_falls_with_the_scatter():
    n = _bench().seeds_for_power
    assert n(2.0, 2.0) > n(1.0, 1.0) >= 2
    assert n(0.0, 1.0) is None


def test_summary_uses_the_seeds_both_engines_ran_and_counts_domed_heaps():
    m = _bench()
    ours, theirs = m.engines("cdt")
    rows = [{"case": "lifting-cylinder-quick", "engine": e, "seed": s, "angle_deg": a, "cone": c, "wall_s": 1.0}
            for e, s, a, c in [(ours, 1, 35.0, True), (theirs, 1, 36.0, True), (ours, 2, 37.0, False),
                               (theirs, 2, 38.0, True), (ours, 3, 50.0, True)]]   # seed 3: numba only
    (res,) = m.summarise(rows, ["lifting-cylinder-quick"], ["cdt"])
    assert res["seeds"] == [1, 2] and res["numba"] == [35.0, 37.0] and res["liggghts"] == [36.0, 38.0]
    assert res["difference"] == pytest.approx(-1.0)
    assert res["domed"] == {"numba": 1, "liggghts": 0}
    assert res["cones_only"]["n_numba"] == 1      # seed 2's domed numba heap left out there


def test_a_stored_pile_of_another_engine_version_or_options_is_not_reused(tmp_path, capsys):
    import json
    import shutil

    if shutil.which("liggghts") is None:
        pytest.skip("the LIGGGHTS adapter's version needs the liggghts binary (apt-get install liggghts)")
    m = _bench()
    ours, theirs = m.engines("cdt")
    opts = m.case_options("lifting-cylinder-quick")
    good = {e: m.make_backend(e).version() for e in (ours, theirs)}
    rows = []
    for seed in (1, 2):
        for e, a in ((ours, 35.0 + seed), (theirs, 36.0 + seed)):
            rows.append({"case": "lifting-cylinder-quick", "engine": e, "seed": seed, "options": dict(opts, seed=seed),
                         "version": good[e], "angle_deg": a, "cone": True, "wall_s": 1.0})
    stale = dict(rows[0], seed=3, options=dict(opts, seed=3), version="numba-engine 2", angle_deg=90.0)
    moved = dict(rows[1], seed=3, options=dict(opts, seed=3, n_straws=1), angle_deg=90.0)
    store = tmp_path / "piles.jsonl"
    store.write_text("".join(json.dumps(r) + "\n" for r in rows + [stale, moved]))
    assert m.main(["--no-run", "--json", "--out", str(store), "--cases", "lifting-cylinder-quick",
                   "--presets", "cdt"]) == 0
    (res,) = json.loads(capsys.readouterr().out)["rows"]
    assert res["seeds"] == [1, 2] and res["numba"] == [36.0, 37.0] and res["liggghts"] == [37.0, 38.0]
