"""The virtual tests on the Numba engine against closed-form answers.

Each reference value names its closed-form source.  Materials and the default contact
parameters come from the rice-straw material file; runs use one thread (``threads=1``: on a
shared 2-core machine the parallel kernels wait at their barriers whenever another process
holds a core, and run 20-30 times slower than the serial ones).  The measured numbers
behind the choices here are in ``docs/validation.md``.

Time step of the collision tests: ``rayleigh_fraction=0.02`` (a straw-steel contact of
about 90 steps), where every case measured is within 1 %.  What coarser steps give
(docs/validation.md, section 1): at the engine-wide default 0.2 the rebound heights miss
by 2-24 % (pipe, e = 0.357: -22 to -24 %; pair: H_b +5 to +12 %); at 0.05, the collision
tests' own default, they are within 3.1 % but the error jumps about with the step (-3.1 %
pipe at e = 0.357, +1.0 % straw drop and +1.8 % sphere drop at H = 100 mm).

Run time of the file without the slow test: about 2 min on 2 cores (the two angle-of-repose
trend tests take 30 and 56 s of it).
"""

import math
from functools import lru_cache

import numpy as np
import pytest

from backends.numba_engine import NumbaBackend
from doe_straw.aor import angle_from_image, angle_from_silhouettes, render_side_view
from doe_straw.materials import rice_straw
from doe_straw.virtual import get_test

G = 9.81
RF_COLLISION = 0.02  # time step of the collision tests, fraction of the Rayleigh time (see above)
SERIAL = NumbaBackend(threads=1)


# --------------------------------------------------------------------------------------
# collisions: h = e^2 H and the two-body relations
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("e,H", [(0.362, 70.0), (0.6, 40.0)])
def test_drop_rebound_is_e_squared_H(e, H):
    out = get_test("drop").run(SERIAL, params={"straw-steel.restitution": e},
                               options={"release_height_mm": H, "rayleigh_fraction": RF_COLLISION})
    h = out.indices["rebound_height_mm"]
    print(f"\ndrop e={e} H={H}: h = {h:.4f} mm, e^2 H = {e * e * H:.4f} mm ({h / (e * e * H) - 1:+.2%})")
    # free rebound with restitution e: v_out = e v_in, so h = e^2 H (BRIEF §2: the damping
    # rebounds with exactly the input e at any speed)
    assert h == pytest.approx(e * e * H, rel=0.03)


@pytest.mark.parametrize("e,H", [(0.362, 70.0), (0.6, 100.0)])
def test_pipe_collision_rebound_is_e_squared_H(e, H):
    out = get_test("pipe-collision").run(SERIAL, params={"straw-steel.restitution": e},
                                         options={"release_height_mm": H, "rayleigh_fraction": RF_COLLISION})
    h = out.indices["rebound_height_mm"]
    w = np.linalg.norm(out.result.angular_velocities_rad_s, axis=2).max()
    print(f"\npipe e={e} H={H}: h = {h:.4f} mm, e^2 H = {e * e * H:.4f} mm ({h / (e * e * H) - 1:+.2%}), "
          f"max |omega| {w:.2g} rad/s")
    # frictionless slide down and back up a circular path, one impact with restitution e on
    # the end wall: energy conservation on the path and v_out = e v_in give h = e^2 H
    assert h == pytest.approx(e * e * H, rel=0.03)
    # the 0.25-degree facets (option pipe_facet_deg) do not excite the rocking of the straw
    # that 1-degree facets drive up to ~5 rad/s before the impact (collisions.py notes)
    assert w < 1e-3


@pytest.mark.parametrize("e,H", [(0.238, 70.0), (0.5, 40.0)])
def test_pair_collision_two_body_relations(e, H):
    out = get_test("pair-collision").run(SERIAL, params={"straw-straw.restitution": e},
                                         options={"release_height_mm": H, "rayleigh_fraction": RF_COLLISION})
    hb, hc = out.indices["striker_height_mm"], out.indices["struck_height_mm"]
    hb_ref, hc_ref = H * ((1 - e) / 2) ** 2, H * ((1 + e) / 2) ** 2
    print(f"\npair e={e} H={H}: H_b = {hb:.4f} mm (ref {hb_ref:.4f}, {hb / hb_ref - 1:+.2%}), "
          f"H_c = {hc:.4f} mm (ref {hc_ref:.4f}, {hc / hc_ref - 1:+.2%}), e = {out.indices['restitution']:.4f}")
    # two equal bodies, one at rest: momentum v_b + v_c = v_0 and restitution v_c - v_b = e v_0
    # give v_b = v_0 (1 - e)/2, v_c = v_0 (1 + e)/2, so H_b = H_0 ((1 - e)/2)^2, H_c = H_0 ((1 + e)/2)^2
    assert hb == pytest.approx(hb_ref, rel=0.03)
    assert hc == pytest.approx(hc_ref, rel=0.03)


# --------------------------------------------------------------------------------------
# inclined plate: tan(alpha) = mu_s
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("mu", [0.2, 0.55])
def test_inclined_plate_slides_at_atan_mu(mu):
    ref = math.degrees(math.atan(mu))
    out = get_test("inclined-plate").run(SERIAL, params={"straw-steel.static_friction": mu},
                                         options={"max_angle_deg": ref + 3.0, "settle_s": 0.05})
    a = out.indices["sliding_angle_deg"]
    print(f"\ninclined plate mu_s={mu}: {a:.4f} deg, atan(mu_s) = {ref:.4f} deg")
    # a block on a plane starts to slide when tan(alpha) = mu_s (Coulomb, BRIEF §2)
    assert a == pytest.approx(ref, abs=1.0)


# --------------------------------------------------------------------------------------
# slope: energy balance of the constant rolling torque
# --------------------------------------------------------------------------------------

S0_M, BETA = 0.1, math.radians(30.0)  # the BRIEF's release distance and incline
FILLET_MM = 25.0  # fillet radius, 9 straw radii
R_STRAW = 0.5 * rice_straw().diameter_mm * 1e-3
# I/(m r^2) about the straw axis of the material's template (solid cylinder: 0.5)
_TPL = rice_straw().particle_template("straw")
K_INERTIA = float(_TPL.inertia_kg_m2[0] / (_TPL.mass_kg * R_STRAW**2))
# EDEM's lever arm (contact point to centre of mass) of the 5-sphere straw: sqrt(r^2 + x_i^2)
# for spheres at x_i along the axis; with equal loads the rolling torque is kappa mu_r F_n r
KAPPA = float(np.mean(np.hypot(R_STRAW, _TPL.centres_m[:, 0])) / R_STRAW)


def s_energy_balance(mu_r, s0=S0_M, beta=BETA):
    """BRIEF §2: s = s0 (sin b - mu_r cos b) / mu_r (incline joined to the plate without loss), m."""
    return s0 * (math.sin(beta) - mu_r * math.cos(beta)) / mu_r


def s_energy_balance_fillet(mu_r, rho, r=R_STRAW, k=K_INERTIA, s0=S0_M, beta=BETA):
    """Energy balance of the constant rolling torque along incline, circular fillet and plate, m.

    Rolling without slip dissipates mu_r F_n per unit length of the centre's path.  On the
    fillet (radius rho, centre path rho_c = rho - r, slope angle theta) F_n = m g cos(theta)
    + m v^2 / rho_c, and with u = v^2 and kinetic energy K m u (K = (1 + k)/2):
    K du/dtheta = -rho_c g (sin(theta) - mu_r cos(theta)) + mu_r u, integrated in closed form
    from theta = beta to 0.  The centripetal term multiplies the kinetic energy by
    exp(-mu_r beta / K) whatever the radius: a fillet does not recover the plain formula.
    Distances from the virtual corner; the tangent points lie rho tan(beta/2) from it.
    """
    K = 0.5 * (1.0 + k)
    d = rho * math.tan(0.5 * beta)
    rc = rho - r
    u1 = G * (s0 - d) * (math.sin(beta) - mu_r * math.cos(beta)) / K  # at the incline's tangent point
    a = mu_r / K

    def primitive(t):  # of exp(-a t) (sin t - mu_r cos t)
        ex = math.exp(-a * t) / (a * a + 1.0)
        return ex * (-a * math.sin(t) - math.cos(t)) - mu_r * ex * (math.sin(t) - a * math.cos(t))

    u0 = u1 * math.exp(-a * beta) + rc * G / K * (primitive(beta) - primitive(0.0))
    return d + K * u0 / (G * mu_r)


@lru_cache(maxsize=None)
def _slope(mu_r, arm="perpendicular", fillet_mm=0.0, mu_s=None, plate_mm=800.0):
    params = {"straw-steel.rolling_friction": mu_r}
    if mu_s is not None:
        params["straw-steel.static_friction"] = mu_s
    out = get_test("slope").run(NumbaBackend(threads=1, rolling_arm=arm), params=params,
                                options={"transition_radius_mm": fillet_mm, "plate_length_mm": plate_mm})
    assert out.diagnostics["at_rest"]
    return out.indices["rolling_distance_mm"] * 1e-3


def test_fillet_reference_closed_form_matches_its_ode():
    # the closed form of s_energy_balance_fillet against a numerical integration of its ODE
    from scipy.integrate import solve_ivp

    mu_r, rho = 0.211, FILLET_MM * 1e-3
    K, d, rc = 0.5 * (1 + K_INERTIA), rho * math.tan(0.5 * BETA), rho - R_STRAW
    u1 = G * (S0_M - d) * (math.sin(BETA) - mu_r * math.cos(BETA)) / K
    sol = solve_ivp(lambda th, u: [(-rc * G * (math.sin(th) - mu_r * math.cos(th)) + mu_r * u[0]) / K],
                    (BETA, 0.0), [u1], rtol=1e-10, atol=1e-12)
    assert s_energy_balance_fillet(mu_r, rho) == pytest.approx(d + K * sol.y[0, -1] / (G * mu_r), rel=1e-6)
    assert K_INERTIA == pytest.approx(0.5)
    assert KAPPA == pytest.approx(1.149, abs=2e-3)


# mu_s 0.6: the straw rolls without slipping (with the calibrated 0.366 it slides at mu_r = 0.3,
# where rolling without slip needs a friction coefficient of 0.39)
@pytest.mark.parametrize("mu_r", [0.15, 0.211, 0.3])
def test_slope_fillet_energy_balance_perpendicular_arm(mu_r):
    s = _slope(mu_r, "perpendicular", FILLET_MM, mu_s=0.6)
    ref = s_energy_balance_fillet(mu_r, FILLET_MM * 1e-3)
    plain = s_energy_balance(mu_r)
    print(f"\nslope fillet {FILLET_MM} mm, perpendicular arm, mu_r={mu_r}: s = {s * 1e3:.2f} mm, "
          f"energy balance with the fillet {ref * 1e3:.2f} mm ({s / ref - 1:+.2%}), "
          f"plain formula {plain * 1e3:.2f} mm (ratio {s / plain:.4f})")
    # energy balance of the constant rolling torque on the filleted path (s_energy_balance_fillet)
    assert s == pytest.approx(ref, rel=0.05)


def test_slope_fillet_energy_balance_plain_formula_at_small_mu_r():
    # where mu_r beta / K is small the fillet's centripetal loss (factor exp(-mu_r beta/K) =
    # 0.966 at mu_r = 0.05) stays inside the tolerance of the BRIEF's plain formula
    mu_r = 0.05
    s = _slope(mu_r, "perpendicular", FILLET_MM, mu_s=0.6, plate_mm=1200.0)
    print(f"\nslope fillet, mu_r={mu_r}: s = {s * 1e3:.2f} mm, plain {s_energy_balance(mu_r) * 1e3:.2f} mm")
    # BRIEF §2: s = s0 (sin b - mu_r cos b) / mu_r
    assert s == pytest.approx(s_energy_balance(mu_r), rel=0.05)


def test_slope_fillet_energy_balance_com_distance_arm():
    # the engine's default, EDEM's arm: contact point to centre of mass.  For the 5-sphere
    # straw the outer spheres' arms are longer than r (up to 1.29 r), so the straw rolls as
    # if mu_r were kappa mu_r, kappa = 1.149
    mu_r = 0.211
    s = _slope(mu_r, "com_distance", FILLET_MM, mu_s=0.6)
    ref = s_energy_balance_fillet(KAPPA * mu_r, FILLET_MM * 1e-3)
    print(f"\nslope fillet, com_distance arm, mu_r={mu_r}: s = {s * 1e3:.2f} mm, energy balance with "
          f"kappa mu_r {ref * 1e3:.2f} mm ({s / ref - 1:+.2%}), with mu_r "
          f"{s_energy_balance_fillet(mu_r, FILLET_MM * 1e-3) * 1e3:.2f} mm")
    # energy balance on the filleted path with the effective coefficient kappa mu_r
    assert s == pytest.approx(ref, rel=0.05)


@pytest.mark.parametrize("mu_r", [0.15, 0.211, 0.3])
def test_slope_sharp_corner_loses_energy(mu_r):
    # the bench's sharp corner (the default) with the calibrated mu_s: the straw leaves the
    # incline's edge and lands on the plate, an impact that the filleted path does not have
    s_sharp = _slope(mu_r, "perpendicular", 0.0)
    s_fillet = _slope(mu_r, "perpendicular", FILLET_MM)
    print(f"\nslope mu_r={mu_r}: sharp {s_sharp * 1e3:.2f} mm, filleted {s_fillet * 1e3:.2f} mm, "
          f"s_sharp / s_energy_balance = {s_sharp / s_energy_balance(mu_r):.3f}")
    assert s_sharp < s_fillet
    # recorded in docs/validation.md: 0.728, 0.691, 0.518 (LIGGGHTS 3.8: about 0.7)
    assert 0.4 < s_sharp / s_energy_balance(mu_r) < 0.85


# --------------------------------------------------------------------------------------
# angle of repose: rises with mu_s and with mu_r (straw-straw), reduced sizes
# --------------------------------------------------------------------------------------

# side-plate: the default 80 x 40 mm box with 194 straws of 3 spheres (a fill about 25 mm
# high), the plate lifted at 0.1 m/s, 3 mm profile bins
SIDE = {"n_straws": 194, "n_spheres": 3, "lift_speed_m_s": 0.1, "profile_bin_mm": 3.0, "seed": 1}
# lifting cylinder, fast set: 250 straws of 3 spheres in a 60 x 35 mm tube, lifted at 0.1 m/s
# (heaps of 250 straws on a 60 mm disc are often domed rather than cones, apex ratio 0.57-0.92
# over seeds 1-5 at mu_s 0.2: the cone check is off here and tested on its own in test_aor.py)
CYL_SMALL = {"n_straws": 250, "n_spheres": 3, "tube_inner_diameter_mm": 60.0, "tube_height_mm": 35.0,
             "lift_speed_m_s": 0.1, "fill_max_s": 0.4, "settle_max_s": 0.4, "seed": 1, "min_apex_ratio": 0.0}


@lru_cache(maxsize=None)
def _repose(test, mu_s, mu_r, opts):
    out = get_test(test).run(SERIAL, params={"straw-straw.static_friction": mu_s,
                                             "straw-straw.rolling_friction": mu_r}, options=dict(opts))
    a = out.indices["angle_of_repose_deg"]
    print(f"\n{test} mu_s={mu_s} mu_r={mu_r}: {a:.2f} deg (retained {out.indices['retained_fraction']:.2f}, "
          f"{out.diagnostics['wall_time_s']:.1f} s)")
    return out


def _angle(test, mu_s, mu_r, opts):
    return _repose(test, mu_s, mu_r, tuple(sorted(opts.items()))).indices["angle_of_repose_deg"]


def _mean_angle(test, mu_s, mu_r, opts, seeds=(1, 2, 3)):
    return float(np.mean([_angle(test, mu_s, mu_r, {**opts, "seed": s}) for s in seeds]))


# Piles this small are chaotic: one seed is one draw from a wide distribution (measured on the
# 194-straw side-plate box at mu_s 0.6, mu_r 0.07, seeds 1-3: 21.5, 28.5 and 43.7 deg; on the
# 250-straw lifting cylinder at mu_s 0.2: 42.2, 39.1 and 32.0 deg, at 0.6: 51.2, 35.4 and
# 51.7 deg).  A trend is therefore tested on the mean of three seeds; the side-plate box and the
# rolling-friction trend need more seeds than CI can afford, so they are slow tests.
@pytest.mark.slow
def test_side_plate_angle_rises_with_mu_s_and_mu_r():
    # the angle of repose of a cohesionless granular slope grows with inter-particle sliding
    # and rolling resistance (no closed form; the trend only)
    assert _mean_angle("side-plate", 0.6, 0.07, SIDE) > _mean_angle("side-plate", 0.2, 0.07, SIDE)
    assert _mean_angle("side-plate", 0.4, 0.15, SIDE) > _mean_angle("side-plate", 0.4, 0.02, SIDE)


def test_lifting_cylinder_angle_rises_with_mu_s():
    # as above, the trend only (means of three seeds: 37.8 and 46.1 deg when measured)
    assert _mean_angle("lifting-cylinder", 0.6, 0.07, CYL_SMALL) > _mean_angle("lifting-cylinder", 0.2, 0.07, CYL_SMALL)


@pytest.mark.slow
def test_lifting_cylinder_angle_rises_with_mu_r():
    assert _mean_angle("lifting-cylinder", 0.4, 0.15, CYL_SMALL) > _mean_angle("lifting-cylinder", 0.4, 0.02, CYL_SMALL)


# --------------------------------------------------------------------------------------
# image method against positions on a simulated pile
# --------------------------------------------------------------------------------------

# the full-size tube and fill (100 x 65 mm, 1000 straws), lifted at 0.05 m/s
CYL_FULL = {"lift_speed_m_s": 0.05, "seed": 1}


def _image_and_positions(out):
    """The rendered-image angle (two side views, four flanks) and the silhouettes computed from
    the sphere positions."""
    c, r, _ = out.result.sphere_positions_m(out.scene.templates)
    R = out.scene.meta["base_radius_m"]
    c, r = get_test("lifting-cylinder").on_disc(c, r, R)
    flanks = []
    for view in (0.0, 90.0):  # two perpendicular side views, as photographed
        image, _ = render_side_view(c, r, view_direction_deg=view, pixel_size_m=0.25e-3, base_z_m=0.0)
        res = angle_from_image(image)
        flanks += [res.left_deg, res.right_deg]
    sil = angle_from_silhouettes(c, r, base_z_m=0.0)
    img = float(np.mean(flanks))
    print(f"\nsimulated pile: image {img:.2f} deg (flanks {np.round(flanks, 2)}), silhouettes from "
          f"positions {sil.angle_deg:.2f} deg ({np.round(list(sil.directional_deg.values()), 2)})")
    return img, sil.angle_deg


@pytest.mark.parametrize("mu_s, mu_r", [(0.2, 0.07), (0.6, 0.07), (0.4, 0.02),
                                        pytest.param(0.4, 0.15, marks=pytest.mark.slow)])
def test_image_method_agrees_with_positions_on_reduced_simulated_piles(mu_s, mu_r):
    # four piles of the fast set (250 straws, 60 mm disc, 4-5 spheres high), rendered in two
    # side views and measured as photos, against the silhouettes computed exactly from the
    # sphere positions (the bound the image method is held to: within 1.5 deg).  Sampled at 0.69 mm
    # (the silhouettes' earlier default step) against 0.25 mm pixels, two of them differed
    # by 4.0 and 4.7 deg (docs/validation.md section 4.4)
    img, sil = _image_and_positions(_repose("lifting-cylinder", mu_s, mu_r, tuple(sorted(CYL_SMALL.items()))))
    assert img == pytest.approx(sil, abs=1.5)


@pytest.mark.slow
def test_image_method_agrees_with_positions_on_simulated_pile():
    # full-size pile (1000 straws); measured before the silhouettes existed: image 39.75 deg,
    # slabs 41.59 deg (docs/validation.md section 4.3).  The slab sections and the whole-depth
    # silhouette sample an irregular pile differently, so the image is compared with the
    # silhouettes computed from the positions (within 1.5 deg)
    img, sil = _image_and_positions(_repose("lifting-cylinder", 0.4, 0.07, tuple(sorted(CYL_FULL.items()))))
    assert img == pytest.approx(sil, abs=1.5)


def test_simulate_prints_the_pile_noise(capsys):
    # `doe-straw simulate lifting-cylinder --json` on the fast set with 6 views: the angle comes
    # with its flank SD, a within-pile standard error and 2 x 6 flanks.  The cone check is off
    # (heaps this small are often domed, see CYL_SMALL); the SE formula is tested on closed-form
    # cones in test_aor.py, here only that a real pile gets a finite, positive one
    import json

    from doe_straw.cli import main

    opts = [f"{k}={v}" for k, v in CYL_SMALL.items()] + ["n_views=6"]
    args = ["simulate", "lifting-cylinder", "--backend", "numba", "--threads", "1", "--json"]
    for o in opts:
        args += ["--option", o]
    assert main(args) == 0
    ix = json.loads(capsys.readouterr().out)["indices"]
    assert ix["angle_of_repose_n_flanks"] == 12
    assert math.isfinite(ix["angle_of_repose_se_deg"]) and ix["angle_of_repose_se_deg"] > 0
    assert 0 < ix["angle_of_repose_se_deg"] <= ix["angle_of_repose_sd_deg"]
    assert 15.0 < ix["angle_of_repose_deg"] < 70.0


def test_pile_noise_script_refuses_a_malformed_param(capsys):
    # examples/pile_noise.py --param PAIR.NAME=VALUE: a bad one stops before any pile is run,
    # naming the argument and what is accepted
    from tests.scripts import load_script

    mod = load_script("examples/pile_noise.py")
    for bad, words in (("straw-steel", "expected PAIR.NAME=VALUE"), ("straw-steel.restitution=high", "not a number")):
        with pytest.raises(SystemExit) as exc:
            mod.main(["--param", bad])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert bad in err and words in err


def test_pile_noise_folder_names_stay_short_and_distinct():
    # four contact parameters spelt out made a folder name longer than a file system takes
    # (255 bytes): long ones become the size, the straw-straw values and a digest of the whole
    from tests.scripts import load_script

    mod = load_script("examples/pile_noise.py")
    opts = {"tube_inner_diameter_mm": 80, "tube_height_mm": 60, "n_straws": 600, "n_spheres": 3}
    extra = {"straw-steel.restitution": 0.36476, "straw-steel.static_friction": 0.36669,
             "straw-steel.rolling_friction": 0.14672, "straw-straw.restitution": 0.24404}
    a = mod.run_tag("quick", 0.325, 0.05, opts, extra)
    b = mod.run_tag("quick", 0.325, 0.05, opts, dict(extra, **{"straw-straw.restitution": 0.24405}))
    assert len(a) <= 120 and a.startswith("quick_mus0.325_mur0.05_") and a != b
    assert mod.run_tag("quick", 0.325, 0.05, {"n_straws": 600}, {}) == "quick_mus0.325_mur0.05_n_straws600"
