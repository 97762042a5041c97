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
    # the default: 8 side views all round the pile, two flanks each
    assert out.indices["angle_of_repose_n_flanks"] == 16
    assert math.isfinite(out.indices["angle_of_repose_se_deg"]) and out.indices["angle_of_repose_se_deg"] > 0
    assert set(out.indices) == set(get_test("lifting-cylinder").indices)


def test_lifting_cylinder_views_sd_se_and_directional_indices_on_mock():
    test = get_test("lifting-cylinder")
    assert test.version == "2"
    params = {"straw-straw.static_friction": 0.4, "straw-straw.rolling_friction": 0.07}
    angle = mock_angle_of_repose_deg(0.4, 0.07)
    for n_views in (1, 3, 8):
        out = test.run(MOCK, params=params, options={"n_views": n_views})
        ix = out.indices
        assert ix["angle_of_repose_n_flanks"] == 2 * n_views
        # the mock's cone is the same in every direction: the flanks agree to a fraction of a
        # degree, and the mean is the made-up angle
        assert ix["angle_of_repose_deg"] == pytest.approx(angle, abs=1.0)
        assert 0 < ix["angle_of_repose_sd_deg"] < 1.0
        assert 0 < ix["angle_of_repose_se_deg"] <= ix["angle_of_repose_sd_deg"]
        # views at k 180 / n deg: flanks face k 180 / n +- 90 deg; 0 and 180 only for even n
        for d in (90, 270):
            assert ix[f"angle_of_repose_{d}_deg"] == pytest.approx(angle, abs=1.5)
        for d in (0, 180):
            assert math.isnan(ix[f"angle_of_repose_{d}_deg"]) == (n_views % 2 == 1)
    for method, n_flanks in (("silhouettes", 4), ("slabs", 4)):
        ix = test.run(MOCK, params=params, options={"profile_method": method}).indices
        assert ix["angle_of_repose_n_flanks"] == n_flanks
        assert all(math.isfinite(ix[f"angle_of_repose_{d}_deg"]) for d in (0, 90, 180, 270))


def test_lifting_cylinder_bad_view_options():
    with pytest.raises(ConfigError, match="n_views.*lifting-cylinder.*must be >= 1. Got 0"):
        get_test("lifting-cylinder").run(MOCK, options={"n_views": 0})
    with pytest.raises(ConfigError, match="profile_method.*'photo' is not accepted.*views"):
        get_test("lifting-cylinder").run(MOCK, options={"profile_method": "photo"})
    with pytest.raises(ConfigError, match="min_apex_ratio.*must be <= 1.0"):
        get_test("lifting-cylinder").run(MOCK, options={"min_apex_ratio": 1.2})


def test_angle_of_repose_rises_with_friction_on_mock():
    a = [get_test("lifting-cylinder").run(MOCK, params={"straw-straw.static_friction": m}).indices["angle_of_repose_deg"]
         for m in (0.3, 0.4, 0.5)]
    assert a[0] < a[1] < a[2]


def test_side_plate_mock_angle_and_length_effect():
    out10 = get_test("side-plate").run(MOCK, options={"straw_length_mm": 10})
    out50 = get_test("side-plate").run(MOCK, options={"straw_length_mm": 50})
    assert out10.indices["angle_of_repose_deg"] == pytest.approx(mock_angle_of_repose_deg(0.4, 0.07, 10, True), abs=1.0)
    assert out50.indices["angle_of_repose_deg"] > out10.indices["angle_of_repose_deg"]


def test_side_plate_strips_on_mock():
    test = get_test("side-plate")
    assert test.version == "3"
    for n_strips in (1, 2, 4):
        ix = test.run(MOCK, options={"straw_length_mm": 10, "n_strips": n_strips}).indices
        assert set(ix) == set(test.indices)
        assert ix["angle_of_repose_n_strips"] == n_strips
        # the mock's ramp is the same across the box: every strip measures the made-up angle
        assert ix["angle_of_repose_deg"] == pytest.approx(mock_angle_of_repose_deg(0.4, 0.07, 10, True), abs=1.0)
        if n_strips == 1:
            assert math.isnan(ix["angle_of_repose_sd_deg"]) and math.isnan(ix["angle_of_repose_se_deg"])
        else:
            assert ix["angle_of_repose_se_deg"] == pytest.approx(ix["angle_of_repose_sd_deg"] / math.sqrt(n_strips))
    with pytest.raises(ConfigError, match="n_strips.*side-plate.*must be >= 1"):
        test.run(MOCK, options={"n_strips": 0})
    # 50 strips of 0.8 mm in the 40 mm box: the mock's straws lie across the box side by side,
    # the sphere centres of each spanning 4.5 mm of its 10 mm, so strips between two straws'
    # centres hold none; the error names the strips and the option
    from doe_straw.errors import DataError

    with pytest.raises(DataError, match="side-plate: the slope in 50 strips of 0.8 mm.*Strip .* of 50.*n_strips"):
        test.run(MOCK, options={"n_strips": 50})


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


# --- side-plate set-up rules (no simulation) ----------------------------------------------------
def test_side_plate_straw_count_follows_the_aspect_dependent_solid_fraction():
    from doe_straw.virtual.repose import SETTLED_SOLID_FRACTION, settled_solid_fraction

    # short straw packs at the measured 0.55; longer straw looser (0.45 at L/D 5.5, 0.37 at 9.1
    # measured on the engine, see the constant's comment)
    assert settled_solid_fraction(1.8) == SETTLED_SOLID_FRACTION
    assert settled_solid_fraction(5.45) == pytest.approx(0.42, abs=0.03)
    assert settled_solid_fraction(9.1) == pytest.approx(0.37, abs=0.03)
    test = get_test("side-plate")
    opts = {"box_length_mm": 150, "box_width_mm": 100, "fill_height_mm": 40}
    n10 = test.scene(options={"straw_length_mm": 10, **opts}).fills[0].count
    n50 = test.scene(options={"straw_length_mm": 50, **opts}).fills[0].count
    # solid volume 0.55 x box (10 mm) against 0.365 x box (50 mm), in straws of 5x the volume
    assert n10 / n50 == pytest.approx(5 * 0.55 / settled_solid_fraction(50 / 5.5), rel=0.02)


def test_side_plate_without_outflow_is_an_error_not_an_angle():
    import numpy as np

    from doe_straw.errors import DataError

    test = get_test("side-plate")
    opts = test.resolve_options({"straw_length_mm": 10})
    scene = test.scene(options=opts)
    Lb = scene.meta["box_length_m"]

    class HeldBed:  # every sphere still inside the box: a flat bed 20 mm high
        n_bodies = 50
        final_positions_m = np.column_stack([np.linspace(0.005, Lb - 0.005, 50), np.zeros(50), np.full(50, 0.01)])

        def sphere_positions_m(self, templates):
            return self.final_positions_m, np.full(50, 2.75e-3), None

    with pytest.raises(DataError, match="No straw flowed out.*lift_height_mm"):
        test.analyse(scene, HeldBed(), opts)
