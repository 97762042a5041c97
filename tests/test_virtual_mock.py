"""Every virtual test on the mock backend returns its closed-form answer.

References: h = e^2 H (free rebound), H_b = H0 ((1-e)/2)^2 and H_c = H0 ((1+e)/2)^2 (two
equal bodies, restitution e), alpha = atan(mu_s) (onset of sliding), s = s0 (sin b - mu_r
cos b) / mu_r (energy balance of the constant rolling torque), and the mock's own made-up
angle of repose (backends.mock.mock_angle_of_repose_deg).
"""

import math

import pytest

from backends.mock import MockBackend, mock_angle_of_repose_deg
from doe_straw.errors import ConfigError
from doe_straw.virtual import get_test, list_tests

MOCK = MockBackend()


@pytest.mark.parametrize("e", [0.2, 0.362, 0.6])
def test_drop_rebound_is_e_squared_H(e):
    out = get_test("drop").run(MOCK, params={"straw-steel.restitution": e})
    assert out.indices["rebound_height_mm"] == pytest.approx(e * e * 70.0, rel=1e-3)
    assert out.indices["restitution"] == pytest.approx(e, rel=1e-3)


@pytest.mark.parametrize("H", [40.0, 100.0])
def test_pipe_collision_rebound(H):
    e = 0.36
    out = get_test("pipe-collision").run(MOCK, params={"straw-steel.restitution": e},
                                         options={"release_height_mm": H})
    # the mock's impact is at the lowest point; the test measures from the straw resting
    # against the end wall, 0.02 mm higher: 1 % covers that offset
    assert out.indices["rebound_height_mm"] == pytest.approx(e * e * H, rel=1e-2)


@pytest.mark.parametrize("e", [0.24, 0.5])
def test_pair_collision_two_body_relations(e):
    out = get_test("pair-collision").run(MOCK, params={"straw-straw.restitution": e})
    assert out.indices["striker_height_mm"] == pytest.approx(70 * ((1 - e) / 2) ** 2, rel=1e-2)
    assert out.indices["struck_height_mm"] == pytest.approx(70 * ((1 + e) / 2) ** 2, rel=1e-2)
    assert out.indices["restitution"] == pytest.approx(e, abs=5e-3)


@pytest.mark.parametrize("mu", [0.2, 0.366, 0.55])
def test_inclined_plate_tan_alpha_is_mu(mu):
    out = get_test("inclined-plate").run(MOCK, params={"straw-steel.static_friction": mu})
    assert out.indices["sliding_angle_deg"] == pytest.approx(math.degrees(math.atan(mu)), abs=0.05)


@pytest.mark.parametrize("mu_r", [0.15, 0.211, 0.3])
def test_slope_energy_balance(mu_r):
    out = get_test("slope").run(MOCK, params={"straw-steel.rolling_friction": mu_r})
    s = 100 * (math.sin(math.radians(30)) - mu_r * math.cos(math.radians(30))) / mu_r
    assert out.indices["rolling_distance_mm"] == pytest.approx(s, rel=1e-6)
    assert out.indices["rolling_friction"] == pytest.approx(mu_r, rel=1e-6)


@pytest.mark.parametrize("mu_s,mu_r", [(0.35, 0.06), (0.45, 0.08)])
def test_lifting_cylinder_mock_angle(mu_s, mu_r):
    out = get_test("lifting-cylinder").run(MOCK, params={"straw-straw.static_friction": mu_s,
                                                         "straw-straw.rolling_friction": mu_r})
    # the mock tiles the cone surface with straws in rings 5.5 mm apart; the profile fit
    # of that discrete surface recovers the made-up angle within 1 deg
    assert out.indices["angle_of_repose_deg"] == pytest.approx(mock_angle_of_repose_deg(mu_s, mu_r), abs=1.0)
    for d in (0, 90, 180, 270):
        assert f"angle_of_repose_{d}_deg" in out.indices


def test_angle_of_repose_rises_with_friction_on_mock():
    a = [get_test("lifting-cylinder").run(MOCK, params={"straw-straw.static_friction": m}).indices["angle_of_repose_deg"]
         for m in (0.3, 0.4, 0.5)]
    assert a[0] < a[1] < a[2]


def test_side_plate_mock_angle_and_length_effect():
    out10 = get_test("side-plate").run(MOCK, options={"straw_length_mm": 10})
    out50 = get_test("side-plate").run(MOCK, options={"straw_length_mm": 50})
    assert out10.indices["angle_of_repose_deg"] == pytest.approx(mock_angle_of_repose_deg(0.4, 0.07, 10, True), abs=1.0)
    assert out50.indices["angle_of_repose_deg"] > out10.indices["angle_of_repose_deg"]


def test_registry_has_the_seven_tests():
    assert sorted(t.name for t in list_tests()) == sorted(
        ["drop", "pipe-collision", "pair-collision", "inclined-plate", "slope", "lifting-cylinder", "side-plate"])


def test_unknown_option_names_the_key_and_the_accepted():
    with pytest.raises(ConfigError, match="release_heigth_mm.*accepted"):
        get_test("drop").run(MOCK, options={"release_heigth_mm": 70})


def test_bad_option_value_and_parameter():
    with pytest.raises(ConfigError, match="release_height_mm"):
        get_test("drop").run(MOCK, options={"release_height_mm": -5})
    with pytest.raises(ConfigError, match="restitution must be in"):
        get_test("drop").run(MOCK, params={"straw-steel.restitution": 1.5})
    with pytest.raises(ConfigError, match="unknown pair"):
        get_test("drop").run(MOCK, params={"straw-iron.restitution": 0.5})
    with pytest.raises(ConfigError, match="unknown test"):
        get_test("dorp")


def test_collision_tests_impose_zero_friction():
    sc = get_test("pair-collision").scene(params={"straw-straw.static_friction": 0.5})
    assert sc.contact("straw", "straw").static_friction == 0.0
    assert sc.contact("straw", "steel").static_friction == 0.0
