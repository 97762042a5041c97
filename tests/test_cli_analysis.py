"""The doe-straw command line: design, fit, invert, verify, and one line per bad input."""

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from doe_straw.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str, code: int, expected_code: int = 1) -> str:
    assert code == expected_code, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def coded_quadratic(a, b):
    """Known response surface in coded units (the 'angle of repose' of the tests)."""
    return 33.5 + 1.2 * a + 0.8 * b - 0.3 * a * b - 0.5 * a ** 2 - 0.4 * b ** 2


@pytest.fixture
def ccd_results(tmp_path, capsys):
    code, out, _ = run(capsys, "design", "ccd", "--factor", "A=0.35:0.45", "--factor", "B=0.06:0.08",
                       "--center", "5", "--alpha", "rotatable")
    assert code == 0
    df = pd.read_csv(io.StringIO(out))
    df["Y"] = coded_quadratic(df["A_coded"], df["B_coded"])
    path = tmp_path / "ccd.csv"
    df.to_csv(path, index=False)
    return path


@pytest.fixture
def sweep_results(tmp_path):
    x = np.linspace(0.15, 0.55, 5)
    path = tmp_path / "sweep.csv"
    pd.DataFrame({"x": x, "y": 5 + 10 * x - 4 * x ** 2}).to_csv(path, index=False)
    return path


# --- design ------------------------------------------------------------------------------------
def test_design_ccd_stdout_and_out_file(capsys, tmp_path):
    code, out, err = run(capsys, "design", "ccd", "--factor", "A=0.35:0.45", "--factor", "B=0.06:0.08",
                         "--center", "5", "--alpha", "rotatable")
    assert code == 0 and err == ""
    df = pd.read_csv(io.StringIO(out))
    assert list(df.columns) == ["run", "A", "B", "A_coded", "B_coded"] and len(df) == 13
    assert df["A_coded"].abs().max() == pytest.approx(2 ** 0.5, abs=1e-10)
    f = tmp_path / "d.csv"
    code, out, _ = run(capsys, "design", "ccd", "--factor", "A=0.35:0.45", "--factor", "B=0.06:0.08",
                       "--out", str(f), "--randomize", "--seed", "4")
    assert code == 0 and out == ""
    d = pd.read_csv(f)
    assert "std_order" in d.columns and sorted(d["std_order"]) == list(range(1, 14))


def test_design_other_kinds(capsys):
    code, out, _ = run(capsys, "design", "sweep", "--factor", "x=0.15:0.55", "--levels", "5")
    assert code == 0 and pd.read_csv(io.StringIO(out))["x"].tolist() == pytest.approx([0.15, 0.25, 0.35, 0.45, 0.55])
    code, out, _ = run(capsys, "design", "sweep", "--factor", "x", "--values", "0.1,0.3,0.2")
    assert code == 0 and pd.read_csv(io.StringIO(out))["x_coded"].tolist() == pytest.approx([-1, 0, 1])
    f3 = ["--factor", "a=0:1", "--factor", "b=0:1", "--factor", "c=0:1"]
    code, out, _ = run(capsys, "design", "bbd", *f3)
    assert code == 0 and len(pd.read_csv(io.StringIO(out))) == 15
    code, out, _ = run(capsys, "design", "pb", *f3)
    assert code == 0 and len(pd.read_csv(io.StringIO(out))) == 4
    code, out1, _ = run(capsys, "design", "lhs", *f3, "--samples", "7", "--seed", "3")
    code, out2, _ = run(capsys, "design", "lhs", *f3, "--samples", "7", "--seed", "3")
    assert code == 0 and out1 == out2 and len(pd.read_csv(io.StringIO(out1))) == 7
    code, out, _ = run(capsys, "design", "factorial", *f3[:4], "--levels", "3")
    assert code == 0 and len(pd.read_csv(io.StringIO(out))) == 9


@pytest.mark.parametrize("argv, expected_code, fragment", [
    (["design", "ccd", "--factor", "A=0.45:0.35", "--factor", "B=0:1"], 1, "low < high"),
    (["design", "ccd", "--factor", "A=0.35-0.45", "--factor", "B=0:1"], 1, "Bad factor spec"),
    (["design", "ccd", "--factor", "A=0:1", "--factor", "B=0:1", "--alpha", "wide"], 1, "alpha"),
    (["design", "ccd", "--factor", "A=0:1", "--factor", "B=0:1", "--colour", "red"], 2, "unrecognized arguments: --colour"),
    (["design", "sweep", "--factor", "x=0:1", "--levels", "1"], 1, "--levels must be an integer >= 2"),
    (["design", "sweep", "--factor", "x=0:1", "--values", "0.2,abc"], 1, "--values"),
    (["design", "sweep", "--factor", "x=0:1"], 2, "one of the arguments --levels --values is required"),
    (["design", "bbd", "--factor", "a=0:1", "--factor", "b=0:1"], 1, "at least 3 factors"),
    (["design", "lhs", "--factor", "a=0:1"], 2, "--samples"),
    (["design", "factorial", "--factor", "a=0:1", "--levels", "two"], 1, "--levels"),
    (["design", "ccd", "--factor", "A=0:1", "--factor", "B=0:1", "--out", "/nonexistent/dir/x.csv"], 1, "--out"),
    (["frobnicate"], 2, "invalid choice"),
])
def test_design_bad_input(capsys, argv, expected_code, fragment):
    code, out, err = run(capsys, *argv)
    line = one_error_line(err, code, expected_code)
    assert fragment in line and line.startswith("doe-straw")


# --- fit -----------------------------------------------------------------------------------------
def test_fit_json_recovers_coefficients(capsys, ccd_results):
    code, out, err = run(capsys, "fit", str(ccd_results), "--factors", "A,B", "--response", "Y",
                         "--model", "quadratic", "--json")
    assert code == 0, err
    d = json.loads(out)
    for key in ["coefficients", "r2", "r2_adj", "r2_pred", "cv_percent", "model_f", "model_p", "anova"]:
        assert key in d
    # the coded mapping came from the A_coded/B_coded columns, so coded coefficients are exact
    assert d["range_source"] == {"A": "A_coded column", "B": "B_coded column"}
    assert d["factor_ranges"] == [[0.35, 0.45], [0.06, 0.08]]
    cc = d["coefficients_coded"]
    expected = {"Intercept": 33.5, "A": 1.2, "B": 0.8, "A:B": -0.3, "A^2": -0.5, "B^2": -0.4}
    for term, value in expected.items():
        assert cc[term] == pytest.approx(value, abs=1e-8)
    # actual-unit coefficient of A^2: -0.5 / 0.05^2
    assert d["coefficients"]["A^2"] == pytest.approx(-0.5 / 0.05 ** 2, rel=1e-8)
    terms = [row["term"] for row in d["anova"]]
    assert {"Residual", "Lack of fit", "Pure error"} <= set(terms)
    assert set(d["anova"][0]) >= {"term", "sum_sq", "df", "mean_sq", "f", "p"}
    # noise-free data: pure-error mean square is 0 -> F is not finite -> null in JSON
    assert "NaN" not in out and "Infinity" not in out


def test_fit_text_range_option_and_gp(capsys, ccd_results, sweep_results):
    code, out, _ = run(capsys, "fit", str(ccd_results), "--factors", "A,B", "--response", "Y")
    assert code == 0 and "ANOVA" in out and "Lack of fit" in out
    code, out, _ = run(capsys, "fit", str(ccd_results), "--factors", "A,B", "--response", "Y",
                       "--range", "A=0.3:0.5", "--json")
    d = json.loads(out)
    assert d["range_source"]["A"] == "--range" and d["factor_ranges"][0] == [0.3, 0.5]
    code, out, _ = run(capsys, "fit", str(sweep_results), "--factors", "x", "--response", "y",
                       "--model", "linear", "--json")
    d = json.loads(out)
    assert code == 0 and d["range_source"] == {"x": "data min/max"} and d["degree"] == 1
    code, out, err = run(capsys, "fit", str(ccd_results), "--factors", "A,B", "--response", "Y",
                         "--model", "gp", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["model"] == "gp" and "kernel" in d and "cv_rmse" in d


def test_fit_bad_input(capsys, ccd_results, tmp_path):
    df = pd.read_csv(ccd_results)
    bad = df.copy().astype({"Y": object})
    bad.loc[2, "Y"] = "n/a"
    bad_path = tmp_path / "bad.csv"
    bad.to_csv(bad_path, index=False)
    few_path = tmp_path / "few.csv"
    df.head(5).to_csv(few_path, index=False)
    cases = [
        (["fit", str(ccd_results), "--factors", "A,C", "--response", "Y"], "no column(s) ['C']"),
        (["fit", str(bad_path), "--factors", "A,B", "--response", "Y"], "non-numeric cell 'n/a' in column 'Y' at line 4"),
        (["fit", str(few_path), "--factors", "A,B", "--response", "Y"], "6 terms but only 5 runs"),
        (["fit", str(tmp_path / "none.csv"), "--factors", "A,B", "--response", "Y"], "does not exist"),
        (["fit", str(ccd_results), "--factors", "A,B", "--response", "Y", "--range", "Q=0:1"], "not one of --factors"),
        (["fit", str(ccd_results), "--factors", "A,B", "--response", "Y", "--range", "A=1"], "Bad factor spec"),
    ]
    for argv, fragment in cases:
        code, out, err = run(capsys, *argv)
        assert fragment in one_error_line(err, code), argv
    code, out, err = run(capsys, "fit", str(ccd_results), "--factors", "A,B", "--response", "Y", "--model", "spline")
    assert "invalid choice: 'spline'" in one_error_line(err, code, 2)


# --- invert --------------------------------------------------------------------------------------
def test_invert_one_factor(capsys, sweep_results):
    code, out, err = run(capsys, "invert", str(sweep_results), "--factors", "x", "--response", "y",
                         "--model", "quadratic", "--target", "y=7.9", "--json")
    assert code == 0, err
    d = json.loads(out)
    root = (10 - math.sqrt(100 - 16 * 2.9)) / 8
    assert d["solution"]["x"] == pytest.approx(root, abs=1e-9)
    assert d["predicted"]["y"] == pytest.approx(7.9, abs=1e-9)
    assert d["unique"] is True and d["rule"] == "closest_to_centre"
    assert d["roots"] == pytest.approx([root], abs=1e-9) and "level_set" not in d
    code, out, _ = run(capsys, "invert", str(sweep_results), "--factors", "x", "--response", "y",
                       "--target", "y=7.9")
    assert code == 0 and "solution: x = 0.33485" in out and "unique: yes" in out


def test_invert_two_factors_level_set(capsys, ccd_results):
    code, out, err = run(capsys, "invert", str(ccd_results), "--factors", "A,B", "--response", "Y",
                         "--target", "Y=33.6", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["unique"] is False and len(d["level_set"]) > 10 and "curve" in d["explanation"]
    a = np.array([(p["A"] - 0.4) / 0.05 for p in d["level_set"]])
    b = np.array([(p["B"] - 0.07) / 0.01 for p in d["level_set"]])
    np.testing.assert_allclose(coded_quadratic(a, b), 33.6, atol=1e-7)
    assert d["factor_ranges"] == {"A": [0.35, 0.45], "B": [0.06, 0.08]}


def test_invert_joint_and_spread(capsys, tmp_path):
    x = np.linspace(0.18, 1.0, 10)
    fb = lambda v: 12 - 8 * v + 2 * v ** 2
    fc = lambda v: 10 + 30 * v - 5 * v ** 2
    path = tmp_path / "er.csv"
    pd.DataFrame({"e_r": x, "yb": fb(x), "yc": fc(x)}).to_csv(path, index=False)
    code, out, err = run(capsys, "invert", str(path), "--factors", "e_r", "--response", "yb,yc",
                         "--target", f"yb={fb(0.5)}", "--target", f"yc={fc(0.5)}", "--spread", "yb=0.5", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["solution"]["e_r"] == pytest.approx(0.5, abs=1e-7) and d["unique"] is True
    assert set(d["predicted"]) == {"yb", "yc"} and d["rule"] == "least_squares"


def test_invert_bad_input(capsys, sweep_results):
    base = ["invert", str(sweep_results), "--factors", "x", "--response", "y"]
    code, _, err = run(capsys, *base, "--target", "y=70")
    line = one_error_line(err, code)
    assert "out of reach" in line and "reachable range of 'y' is [6.41, 9.29]" in line
    for extra, fragment in [
        (["--target", "z=3"], "'z' is not one of the responses"),
        (["--target", "y=abc"], "must be a number"),
        (["--target", "y=7.9", "--spread", "y=-1"], "> 0"),
        (["--target", "y=7.9", "--rule", "closest_to_reference"], "reference"),
    ]:
        code, _, err = run(capsys, *base, *extra)
        assert fragment in one_error_line(err, code), extra
    code, _, err = run(capsys, "invert", str(sweep_results), "--factors", "x", "--response", "y")
    assert "--target" in one_error_line(err, code, 2)


@pytest.fixture
def noisy_sweep(tmp_path):
    """A 5-level sweep with 3 replicates of y = 5 + 10 x - 4 x^2 plus noise (SD 0.05)."""
    x = np.repeat(np.linspace(0.15, 0.55, 5), 3)
    rng = np.random.default_rng(1)
    path = tmp_path / "noisy.csv"
    pd.DataFrame({"x": x, "y": 5 + 10 * x - 4 * x ** 2 + rng.normal(0, 0.05, x.size)}).to_csv(path, index=False)
    return path


def test_invert_confidence_interval(capsys, noisy_sweep, ccd_results):
    base = ["invert", str(noisy_sweep), "--factors", "x", "--response", "y", "--target", "y=8"]
    code, out, err = run(capsys, *base, "--target-se", "y=0.05", "--n-boot", "400", "--seed", "3", "--json")
    assert code == 0, err
    d = json.loads(out)
    ci = d["ci"]
    assert set(ci) >= {"level", "method", "n_boot", "n_failed", "intervals", "target_se", "target_se_source"}
    assert ci["level"] == 0.95 and ci["n_boot"] == 400 and ci["n_failed"] == 0 and ci["seed"] == 3
    assert "bootstrap" in ci["method"] and ci["target_se"] == {"y": 0.05}
    assert ci["target_se_source"] == {"y": "--target-se"}
    lo, hi = ci["intervals"]["x"]
    assert lo < d["solution"]["x"] < hi and hi - lo < 0.1
    # same seed, same interval; a wider level, a wider interval
    code, out2, _ = run(capsys, *base, "--target-se", "y=0.05", "--n-boot", "400", "--seed", "3", "--json")
    assert json.loads(out2)["ci"] == ci
    code, out3, err = run(capsys, *base, "--target-se", "y=0.05", "--n-boot", "1000", "--seed", "3",
                          "--ci-level", "0.99", "--json")
    assert code == 0, err
    lo99, hi99 = json.loads(out3)["ci"]["intervals"]["x"]
    assert lo99 < lo and hi99 > hi
    # without --target-se: the spread is the SE of a one-value target, else the target is exact
    code, out, _ = run(capsys, *base, "--spread", "y=0.05", "--json")
    assert json.loads(out)["ci"]["target_se_source"] == {"y": "spread"}
    code, out, _ = run(capsys, *base, "--json")
    assert json.loads(out)["ci"]["target_se_source"] == {"y": "none"}
    code, out, _ = run(capsys, *base, "--n-boot", "0", "--json")
    assert json.loads(out)["ci"] is None
    # text
    code, out, _ = run(capsys, *base)
    assert code == 0 and "95 % CI (parametric bootstrap" in out and "x in [" in out
    assert "taken as exact" in out
    # a level set: the interval of the picked point and the band of the curve
    code, out, err = run(capsys, "invert", str(ccd_results), "--factors", "A,B", "--response", "Y",
                         "--target", "Y=33.6", "--target-se", "Y=0.1", "--n-level-set", "10", "--json")
    assert code == 0, err
    ci = json.loads(out)["ci"]
    assert set(ci["intervals"]) == {"A", "B"} and ci["band"]["factor"] == "A" and ci["band"]["other"] == "B"
    assert all(set(p) == {"factor", "other", "low", "high", "n_failed"} for p in ci["band"]["points"])


@pytest.mark.parametrize("extra, fragment", [
    (["--ci-level", "1.5"], "--ci-level must be a number in (0, 1), e.g. 0.95. Got 1.5 instead."),
    (["--n-boot", "50"], "--n-boot must be 0 (no intervals) or an integer >= 200 at --ci-level 0.95"),
    (["--n-boot", "-5"], "Got -5 instead"),
    (["--seed", "-1"], "--seed must be an integer >= 0. Got -1 instead."),
    (["--target-se", "y=-0.1"], "--target-se y=-0.1: a standard error must be >= 0."),
    (["--target-se", "z=1"], "--target-se 'z=1': 'z' is not one of the responses ['y']"),
    (["--target-se", "y=abc"], "the value must be a number"),
])
def test_invert_confidence_interval_bad_input(capsys, noisy_sweep, extra, fragment):
    code, _, err = run(capsys, "invert", str(noisy_sweep), "--factors", "x", "--response", "y", "--target", "y=8",
                       *extra)
    assert fragment in one_error_line(err, code), err


# --- verify --------------------------------------------------------------------------------------
def test_verify_json_two_lists_is_welch(capsys):
    sim, meas = [33.76, 34.04, 32.43], [34.17, 33.35, 32.92]
    code, out, err = run(capsys, "verify", "--simulated", "33.76,34.04,32.43",
                         "--measured", "34.17,33.35,32.92", "--tolerance", "1.0", "--json")
    assert code == 0, err
    d = json.loads(out)
    # seeded simulated repeats and measured set means are independent samples: Welch's test
    ref = stats.ttest_ind(sim, meas, equal_var=False)
    assert d["method"] == "welch-tost" and d["n_simulated"] == d["n_measured"] == 3
    assert d["t"] == pytest.approx(ref.statistic) and d["p"] == pytest.approx(ref.pvalue)
    assert d["df"] == pytest.approx(ref.df)
    assert d["mean_difference"] == pytest.approx(-0.07)
    assert d["significant"] is False and d["equivalent"] is False and "tost_p" in d
    assert d["relative_error_percent"] == pytest.approx(0.07 / np.mean(meas) * 100)
    assert d["ci_level"] == pytest.approx(0.9) and d["ci_low"] < -0.07 < d["ci_high"]
    assert {"ci95_low", "ci95_high", "power", "power_limit", "repeats_for_80_power", "measured_for_80_power",
            "power_note", "tost_p_lower", "tost_p_upper"} <= set(d)
    assert d["repeats_for_80_power"] is None                    # 3 measured values: 80 % not reachable
    # the paired t-test by position is still reported, under "paired"
    rel = stats.ttest_rel(sim, meas)
    assert d["paired"]["t"] == pytest.approx(rel.statistic) and d["paired"]["p"] == pytest.approx(rel.pvalue)
    code, out, _ = run(capsys, "verify", "--simulated", "33.76,34.04,32.43", "--measured", "34.17,33.35,32.92")
    assert code == 0 and "welch-tost" in out and "not significant" in out and "90 % CI" in out


def test_verify_json_one_simulated_value_is_one_sample(capsys):
    code, out, err = run(capsys, "verify", "--simulated", "35.1", "--measured", "34.17,33.35,32.92",
                         "--tolerance", "1.0", "--json")
    assert code == 0, err
    d = json.loads(out)
    ref = stats.ttest_1samp([34.17, 33.35, 32.92], 35.1)
    assert d["method"] == "one-sample-tost" and d["reference"] == "simulated"
    assert (d["n_simulated"], d["n_measured"], d["df"]) == (1, 3, 2)
    assert d["t"] == pytest.approx(-ref.statistic) and d["p"] == pytest.approx(ref.pvalue)
    assert d["equivalent"] is False and d["paired"] is None and d["repeats_for_80_power"] is None
    assert d["measured_for_80_power"] >= 4
    code, out, _ = run(capsys, "verify", "--simulated", "35.1", "--measured", "34.17,33.35,32.92",
                       "--tolerance", "1.0")
    assert code == 0 and "one-sample t-test (the simulated value as a constant)" in out and "power" in out


def test_verify_paired_flag_and_nan_as_null(capsys):
    code, out, _ = run(capsys, "verify", "--simulated", "33.76,34.04,32.43", "--measured", "34.17,33.35,32.92",
                       "--paired", "--json")
    d = json.loads(out)
    ref = stats.ttest_rel([33.76, 34.04, 32.43], [34.17, 33.35, 32.92])
    assert code == 0 and d["method"] == "paired-tost" and d["t"] == pytest.approx(ref.statistic)
    code, out, _ = run(capsys, "verify", "--simulated", "1,2,3", "--measured", "1,2,3", "--paired", "--json")
    d = json.loads(out)
    assert d["t"] is None and d["p"] is None and "equivalent" not in d          # NaN -> null
    code, out, _ = run(capsys, "verify", "--simulated", "2,2,2", "--measured", "2.5", "--tolerance", "1", "--json")
    d = json.loads(out)
    assert d["t"] is None and d["tost_p"] is None and d["equivalent"] is False and d["power"] is None


@pytest.mark.parametrize("argv, expected_code, fragment", [
    (["verify", "--simulated", "1,2", "--measured", "1,2,3", "--paired"], 1, "2 simulated and 3 measured"),
    (["verify", "--simulated", "1,x", "--measured", "1,2"], 1, "--simulated takes comma-separated numbers"),
    (["verify", "--simulated", "1", "--measured", "1"], 1, "needs 2 values or more on one side"),
    (["verify", "--simulated", "1", "--measured", "1", "--paired"], 1, "at least 2 pairs"),
    (["verify", "--simulated", "1,2", "--measured", "1,3", "--tolerance", "0"], 1, "--tolerance"),
    (["verify", "--simulated", "1,2", "--measured", "1,3", "--alpha", "0.6"], 1, "--alpha must be a number in (0, 0.5)"),
    (["verify", "--simulated", "1,2"], 2, "--measured"),
])
def test_verify_bad_input(capsys, argv, expected_code, fragment):
    code, _, err = run(capsys, *argv)
    assert fragment in one_error_line(err, code, expected_code)


def test_python_dash_m_subprocess():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-m", "doe_straw.cli", "verify", "--simulated", "33.76,34.04,32.43",
         "--measured", "34.17,33.35,32.92", "--json"],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["n"] == 3
    proc = subprocess.run([sys.executable, "-m", "doe_straw.cli", "verify", "--bogus"],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
