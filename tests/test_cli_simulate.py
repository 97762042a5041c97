"""`doe-straw simulate` and `doe-straw tests` on the mock backend."""

import json
import math

from doe_straw.cli import main


def test_simulate_json_keys_and_values(capsys):
    code = main(["simulate", "drop", "--backend", "mock", "--param", "straw-steel.restitution=0.357",
                 "--option", "release_height_mm=70", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"test", "backend", "indices", "diagnostics"}
    assert out["test"] == "drop" and out["backend"] == "mock"
    # closed form of the mock: h = e^2 H
    assert math.isclose(out["indices"]["rebound_height_mm"], 0.357**2 * 70, rel_tol=1e-3)
    assert {"simulated_time_s", "steps", "wall_time_s", "at_rest"} <= set(out["diagnostics"])


def test_simulate_every_test_on_mock(capsys):
    for name in ["drop", "pipe-collision", "pair-collision", "inclined-plate", "slope", "lifting-cylinder",
                 "side-plate"]:
        assert main(["simulate", name, "--backend", "mock", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["test"] == name and out["indices"]


def test_simulate_text_output(capsys):
    assert main(["simulate", "slope", "--backend", "mock"]) == 0
    assert "rolling_distance_mm" in capsys.readouterr().out


def test_simulate_bad_input_is_one_line(capsys):
    assert main(["simulate", "drop", "--backend", "mock", "--option", "release_heigth_mm=70"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("doe-straw: error:") and "release_heigth_mm" in err and "\n" not in err
    assert main(["simulate", "drop", "--backend", "mock", "--param", "straw-steel.restitution"]) == 1
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["simulate", "nope", "--backend", "mock"]) == 1
    assert "unknown test" in capsys.readouterr().err


def test_tests_lists_options_and_defaults(capsys):
    assert main(["tests", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    byname = {t["name"]: t for t in listing}
    assert len(byname) == 7
    opts = {o["name"]: o["default"] for o in byname["lifting-cylinder"]["options"]}
    assert opts["tube_inner_diameter_mm"] == 100.0 and opts["tube_height_mm"] == 65.0
    assert "lift_speed_m_s" in opts
