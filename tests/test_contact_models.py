"""Contact-model presets of the built-in engine (``NumbaBackend(contact_model=...)``).

* each preset sets its choices (lever arm, clamp, integer codes of the kernels, history size,
  contact velocities) and refuses a conflicting explicit value with a ConfigError;
* the default preset leaves run keys and the version string as they were, and its runs are
  bit for bit those of the engine before the presets (state hashes measured on the commit
  before them);
* edem-rvd against closed forms: a sphere rolling on a plate stops where the energy balance of
  a constant torque says (as the standard model), two spheres spinning together feel no rolling
  torque, counter-rotating ones the torque of R* = R/2, and a sphere on a gentle slope is held.

Materials from BRIEF §1 (straw on Q235 steel).  Agreement of the LIGGGHTS presets with
LIGGGHTS itself is in tests/test_agreement.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numba
import numpy as np
import pytest

from backends import IDENTITY_NEUTRAL_DEFAULTS
from backends.insertion import realize_bodies
from backends.numba_engine import KERNEL_VERSION, NumbaBackend
from backends.numba_engine import engine as E
from backends.numba_engine import forces as F
from backends.numba_engine import presets as P
from backends.numba_engine.kernels import effective_moduli
from backends.scene import Body, ContactParams, Material, PlaneWall, Record, Scene, Stage, sphere_template
from straw_errors import ConfigError

STRAW = Material("straw", 0.4, 196.0, 1.0e6)
STEEL = Material("steel", 0.3, 7865.0, 7.9e10)
R = 2.75e-3
G = 9.81
E_STAR = effective_moduli(STRAW.poisson, STRAW.youngs_modulus_pa, STEEL.poisson, STEEL.youngs_modulus_pa)[0]
FLOOR = PlaneWall("floor", "steel", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))


def _scene(bodies, walls, stages, e=0.5, mu_s=0.0, mu_r=0.0, gravity=(0.0, 0.0, -G), **kw):
    ball = sphere_template("ball", STRAW, R)
    return Scene(materials={"straw": STRAW, "steel": STEEL},
                 contacts={("straw", "steel"): ContactParams(e, mu_s, mu_r),
                           ("straw", "straw"): ContactParams(e, mu_s, mu_r)},
                 templates={"ball": ball}, walls=walls, stages=stages, bodies=bodies, gravity_m_s2=gravity, **kw)


# --------------------------------------------------------------------------------------
# the presets and their options
# --------------------------------------------------------------------------------------

# preset -> (lever arm, clamp, ip codes [arm, clamp, law, share, tangential], fp predict, history columns)
EXPECTED = {
    "edem": ("com_distance", False, [0, 0, P.ROLL_EDEM, 1, 0], 1.0, 3),
    "edem-rvd": ("reduced_radius", False, [2, 0, P.ROLL_RVD, 1, 0], 1.0, 3),
    "liggghts-cdt": ("reduced_radius", False, [2, 0, P.ROLL_CDT, 0, 1], 0.0, 3),
    "liggghts-epsd2": ("reduced_radius", False, [2, 0, P.ROLL_EPSD2, 0, 1], 0.0, 6),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_preset_sets_its_choices(name):
    arm, clamp, ip, predict, n_hist = EXPECTED[name]
    b = NumbaBackend(contact_model=name)
    assert (b.contact_model, b.rolling_arm, b.clamp_normal_force) == (name, arm, clamp)
    assert b.preset is P.PRESETS[name]
    sc = _scene([Body("ball", (0.0, 0.0, R))], [FLOOR], [Stage("s", 1e-3)])
    st = E._pack(sc, realize_bodies(sc), b, 1)
    assert st.P[1].tolist() == ip
    assert st.P[2][E.FP_PREDICT] == predict
    assert st.NL[3].shape[1] == n_hist and st.C[2].shape[2] == n_hist   # pair and wall histories
    cm = P.PRESETS[name]
    assert (cm.damping == "body") == bool(ip[3]) and (cm.tangential == "liggghts") == bool(ip[4])
    assert cm.twist_resisted == (name == "edem")


def test_edem_accepts_its_variants_and_the_default_is_edem():
    assert NumbaBackend().contact_model == P.DEFAULT_CONTACT_MODEL == "edem"
    assert IDENTITY_NEUTRAL_DEFAULTS["numba"]["contact_model"] == P.DEFAULT_CONTACT_MODEL
    b = NumbaBackend(rolling_arm="perpendicular", clamp_normal_force=True)
    assert (b.contact_model, b.rolling_arm, b.clamp_normal_force) == ("edem", "perpendicular", True)
    # naming the preset's own values is no conflict
    NumbaBackend(contact_model="liggghts-cdt", rolling_arm="reduced_radius", clamp_normal_force=False)


@pytest.mark.parametrize("kwargs,words", [
    ({"contact_model": "liggghts-cdt", "rolling_arm": "com_distance"},
     ["'rolling_arm'", "liggghts-cdt", "'com_distance'", "'reduced_radius'"]),
    ({"contact_model": "edem-rvd", "rolling_arm": "perpendicular"}, ["'rolling_arm'", "edem-rvd", "'perpendicular'"]),
    ({"contact_model": "edem", "rolling_arm": "reduced_radius"}, ["'rolling_arm'", "'com_distance'"]),
    ({"contact_model": "liggghts-epsd2", "clamp_normal_force": True}, ["'clamp_normal_force'", "True", "False"]),
    ({"contact_model": "liggghts"}, ["'contact_model'", "'liggghts'", "'edem-rvd'", "'liggghts-epsd2'"]),
    ({"rolling_arm": "centre"}, ["'rolling_arm'", "'centre'", "'perpendicular'"]),
    ({"clamp_normal_force": "yes"}, ["'clamp_normal_force'", "'yes'"]),
])
def test_conflicting_or_unknown_options_raise(kwargs, words):
    with pytest.raises(ConfigError) as exc:
        NumbaBackend(**kwargs)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_version_and_extra_name_the_preset():
    base = f"numba-engine {KERNEL_VERSION} (numba {numba.__version__})"
    # the version the pinned states below were measured with: a change of results that keeps it
    # fails them
    assert KERNEL_VERSION == "3"
    assert NumbaBackend().version() == base == NumbaBackend(contact_model="edem").version()
    assert NumbaBackend(rolling_arm="perpendicular").version() == base
    versions = {NumbaBackend(contact_model=n).version() for n in P.PRESETS}
    assert len(versions) == len(P.PRESETS)
    assert NumbaBackend(contact_model="liggghts-cdt").version() == \
        base[:-1] + f"; contact model liggghts-cdt r{P.PRESETS['liggghts-cdt'].revision})"
    sc = _scene([Body("ball", (0.0, 0.0, 2 * R))], [FLOOR], [Stage("s", 1e-3)])
    extra = NumbaBackend(contact_model="edem-rvd").run(sc, progress=False).diagnostics.extra
    assert extra["contact_model"] == "edem-rvd" and extra["rolling_arm"] == "reduced_radius"
    assert extra["contact_model_choices"]["rolling_law"] == "edem-rvd"


def test_run_key_unchanged_for_default_options():
    from doe_straw.campaign.config import material_to_dict
    from doe_straw.campaign.runner import RunSpec
    from doe_straw.materials import rice_straw

    def spec(options):
        return RunSpec(test="drop", options={"release_height_mm": 70.0}, parameters={},
                       material=material_to_dict(rice_straw()), backend="numba",
                       backend_version=NumbaBackend().version(), backend_options=options)

    plain = spec({})
    assert plain.identity()["backend_options"] == {}
    assert spec({"contact_model": "edem"}).key() == plain.key()
    assert spec({"contact_model": "edem", "threads": 2}).key() == plain.key()
    assert spec({"contact_model": "liggghts-cdt"}).key() != plain.key()
    # an option that was always part of run keys stays in them as it was, even at its default
    assert spec({"rolling_arm": "com_distance"}).identity()["backend_options"] == {"rolling_arm": "com_distance"}
    # the normalisation is the numba backend's: another backend's option of that name stays
    other = dataclasses.replace(plain, backend="mock", backend_options={"contact_model": "edem"})
    assert other.identity()["backend_options"] == {"contact_model": "edem"}


# --------------------------------------------------------------------------------------
# edem (the default): bit for bit the pinned kernel
# --------------------------------------------------------------------------------------


def _digest(arrays):
    h = hashlib.sha1()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# State hashes of every recorded frame (positions, quaternions, velocities, angular velocities)
# of the first 0.15 s (120 straws, 360 spheres: serial kernels) and 0.1 s (250 straws, 750
# spheres: 8 parallel chunks) of filling the lifting cylinder below, and the slope's and the
# pipe collision's indices, measured with engine kernel 3 on this project's machine (Intel Xeon,
# 2.6 GHz; the same with 1 and 2 threads).  The engine gives the same bits on any machine (README
# "Physics"), so these fail only when the engine's results change, which must bump
# KERNEL_VERSION (checked above) and these pins together.  Kernel 3 changed only rounding
# against kernel 2 (slope 79.15216390849643 mm then, pipe 0.3582071659200372).
PINNED = {120: "7b4b836ad24a525072ade2d27c4053a8bd836ff6", 250: "1018975892eb633c25038f1ebd549f15a4795028"}
SLOPE_PINNED = 79.15216390814032           # rolling_distance_mm, max_time_s 0.6
PIPE_PINNED = 0.35820716592003343          # restitution, default options


@pytest.mark.parametrize("n_straws,duration_s", [(120, 0.15), (250, 0.1)])
def test_edem_runs_bit_for_bit_as_pinned(n_straws, duration_s):
    from doe_straw.virtual import get_test

    opts = {"n_straws": n_straws, "n_spheres": 3, "tube_inner_diameter_mm": 50.0, "tube_height_mm": 30.0,
            "seed": 1, "lift_speed_m_s": 0.1, "fill_max_s": 0.3, "settle_max_s": 0.3}
    scene = get_test("lifting-cylinder").scene(options=opts)
    short = dataclasses.replace(scene, stages=[dataclasses.replace(scene.stages[0], duration_s=duration_s,
                                                                   stop=None)])
    for backend in (NumbaBackend(threads=1), NumbaBackend(threads=1, contact_model="edem")):
        r = backend.run(short, progress=False)
        assert _digest((r.positions_m, r.quaternions, r.velocities_m_s, r.angular_velocities_rad_s)) == \
            PINNED[n_straws]


def test_edem_indices_bit_for_bit_as_pinned():
    from doe_straw.virtual import get_test

    slope = get_test("slope").run(NumbaBackend(threads=1), options={"max_time_s": 0.6}, progress=False)
    pipe = get_test("pipe-collision").run(NumbaBackend(threads=1, contact_model="edem"), progress=False)
    assert slope.indices["rolling_distance_mm"] == SLOPE_PINNED
    assert pipe.indices["restitution"] == PIPE_PINNED


# --------------------------------------------------------------------------------------
# edem-rvd against closed forms
# --------------------------------------------------------------------------------------


def _rest_overlap(force_n):
    return (3 * force_n / (4 * E_STAR * math.sqrt(R))) ** (2 / 3)


def _roll_on_plate(model, mu_r=0.1, v0=0.5):
    """A sphere rolling without slip at v0 on the plate (mu_s large enough to keep it rolling)."""
    ball = sphere_template("ball", STRAW, R)
    d0 = _rest_overlap(ball.mass_kg * G)
    k = 0.4
    t_stop = v0 * (1 + k) / (mu_r * G)
    sc = _scene([Body("ball", (0.0, 0.0, R - d0), velocity_m_s=(v0, 0.0, 0.0),
                      angular_velocity_rad_s=(0.0, v0 / R, 0.0))], [FLOOR], [Stage("roll", 1.3 * t_stop)],
                mu_s=0.6, mu_r=mu_r, record=Record(interval_s=0.01))
    return NumbaBackend(contact_model=model).run(sc, progress=False)


def test_rvd_sphere_rolling_on_a_plate_stops_as_the_standard_model():
    # a constant rolling torque mu_r F_n R against the rotation: (1/2) m v0^2 (1 + 2/5) = mu_r m g s
    # (BRIEF §2 energy balance; on a wall EDEM RVD's R* is the sphere radius and the relative
    # rotation is the sphere's own, so both models give this distance)
    mu_r, v0 = 0.1, 0.5
    s_ref = v0 ** 2 * 1.4 / (2 * mu_r * G)
    out = {}
    for model in ("edem", "edem-rvd"):
        r = _roll_on_plate(model, mu_r, v0)
        out[model] = float(r.positions_m[-1, 0, 0])
        assert np.linalg.norm(r.velocities_m_s[-1, 0]) < 1e-6                 # stopped ...
        assert np.abs(r.angular_velocities_rad_s[-1, 0]).max() < 1e-6         # ... and not creeping
    print(f"\nrolling on the plate: edem {out['edem']:.5f} m, edem-rvd {out['edem-rvd']:.5f} m, "
          f"energy balance {s_ref:.5f} m")
    assert out["edem-rvd"] == pytest.approx(s_ref, rel=0.03)
    assert out["edem-rvd"] == pytest.approx(out["edem"], rel=0.005)


def _spinning_pair(model, w_j_sign, mu_r=0.2, v=0.5, w=200.0):
    """Two spheres meeting head on along x at +-v, spinning about y (sphere 0 at +w, sphere 1 at
    w_j_sign * w), no gravity and no sliding friction (mu_s = 0): only the rolling torque can
    change their spins.  Returns the spins about y after the impact."""
    gap = 1e-5
    bodies = [Body("ball", (-R - gap, 0.0, 0.0), velocity_m_s=(v, 0.0, 0.0), angular_velocity_rad_s=(0.0, w, 0.0)),
              Body("ball", (R + gap, 0.0, 0.0), velocity_m_s=(-v, 0.0, 0.0),
                   angular_velocity_rad_s=(0.0, w_j_sign * w, 0.0))]
    sc = _scene(bodies, [], [Stage("impact", 2e-3)], mu_r=mu_r, gravity=(0.0, 0.0, 0.0), rayleigh_fraction=0.05)
    r = NumbaBackend(contact_model=model).run(sc, progress=False)
    assert r.velocities_m_s[-1, 0, 0] < 0.0 < r.velocities_m_s[-1, 1, 0]     # they have rebounded
    return r.angular_velocities_rad_s[-1, :, 1]


def test_rvd_spheres_spinning_together_feel_no_rolling_torque():
    w = 200.0
    # the same angular velocity: no relative rotation, no torque at all (EDEM RVD) -- while the
    # standard model brakes each sphere's own spin
    same_rvd = _spinning_pair("edem-rvd", +1, w=w)
    same_std = _spinning_pair("edem", +1, w=w)
    assert np.all(same_rvd == w)
    assert np.all(same_std < 0.99 * w)
    # counter-rotating (relative rotation 2w): both models brake both spins; RVD's arm is
    # R* = R/2 of two equal spheres, the standard model's the contact's distance from the centre,
    # R - delta/2, so RVD removes half the spin, times 1/(1 - delta/2R) (measured 0.506: a mean
    # overlap of 2.5 % of R over the impact)
    opp_rvd = _spinning_pair("edem-rvd", -1, w=w)
    opp_std = _spinning_pair("edem", -1, w=w)
    loss_rvd = w - opp_rvd[0], -w - opp_rvd[1]
    loss_std = w - opp_std[0], -w - opp_std[1]
    print(f"\nspin lost, same spin: rvd {w - same_rvd[0]:.4g}, edem {w - same_std[0]:.4g} rad/s; "
          f"opposite: rvd {loss_rvd[0]:.4g}, edem {loss_std[0]:.4g} rad/s")
    assert loss_rvd[0] == pytest.approx(-loss_rvd[1], rel=1e-9)               # equal and opposite
    assert loss_rvd[0] / loss_std[0] == pytest.approx(0.5, rel=0.02)


def test_rvd_holds_a_sphere_on_a_gentle_slope():
    # mu_r = 0.15 > tan 5 deg: held (no creep), as the standard model holds it (the RVD limiter
    # never lets the torque reverse the relative rotation within a step)
    b = math.radians(5.0)
    n = (math.sin(b), 0.0, math.cos(b))
    ball = sphere_template("ball", STRAW, R)
    d0 = _rest_overlap(ball.mass_kg * G * math.cos(b))
    sc = _scene([Body("ball", tuple(np.multiply(n, R - d0)))], [PlaneWall("slope", "steel", (0, 0, 0), n)],
                [Stage("rest", 1.0)], mu_s=0.5, mu_r=0.15, record=Record(interval_s=0.01))
    res = NumbaBackend(contact_model="edem-rvd").run(sc, progress=False)
    drift = np.linalg.norm(res.positions_m[-1, 0] - res.positions_m[10, 0])
    print(f"\nrvd sphere on 5 deg slope: drift {drift:.2e} m")
    assert drift < 1e-7
    assert np.abs(res.angular_velocities_rad_s[-1, 0]).max() < 1e-5


def test_rolling_couple_kernels_on_hand_values():
    """The per-contact couples of the non-edem laws (forces._rolling_couple), by hand."""
    e_star, g_star, mu_r, dt, delta, rs = 1.2e6, 4.4e5, 0.2, 1e-5, 2e-5, 1.375e-3
    n = (0.0, 0.0, 1.0)
    w = (3.0, 0.0, 4.0)                                   # |w| = 5, tangential part (3, 0, 0)
    fn = 0.05
    # cdt: mu_r k_n delta R* w/|w| with the normal part removed: x component 3/5 of the full magnitude
    f_el = 4.0 / 3.0 * e_star * math.sqrt(rs * delta) * delta
    t = F._rolling_couple(P.ROLL_CDT, *w, *n, rs, delta, e_star, g_star, fn, mu_r, dt, 0.0, 0.0, 0.0)
    assert t == pytest.approx((mu_r * f_el * rs * 0.6, 0.0, 0.0), rel=1e-14)
    # rvd: mu_r F_n R* along the tangential part (the kick limits it, test below)
    t = F._rolling_couple(P.ROLL_RVD, *w, *n, rs, delta, e_star, g_star, fn, mu_r, dt, 0.0, 0.0, 0.0)
    assert t == pytest.approx((mu_r * fn * rs, 0.0, 0.0), rel=1e-14)
    # epsd2: stored torque + k_t R*^2 dt w_t, capped at mu_r |F_n| R*
    kr = 8.0 * g_star * math.sqrt(rs * delta) * rs * rs
    t = F._rolling_couple(P.ROLL_EPSD2, *w, *n, rs, delta, e_star, g_star, fn, mu_r, dt, 1e-9, 0.0, 0.0)
    assert t == pytest.approx((1e-9 + kr * dt * 3.0, 0.0, 0.0), rel=1e-12)
    t = F._rolling_couple(P.ROLL_EPSD2, *w, *n, rs, delta, e_star, g_star, -fn, mu_r, dt, 0.0, 1.0, 0.0)
    assert t == pytest.approx((0.0, mu_r * fn * rs, 0.0), rel=1e-14)    # |F_n|: the signed force's size


def test_rvd_couple_limit_in_the_kick():
    """integrate.couple_impulse: a braking couple stops a rotation at most, never drives one."""
    from backends.numba_engine.integrate import couple_impulse

    i0, h = 2.0e-10, 1e-5
    q = (1.0, 0.0, 0.0, 0.0)
    w = 3.0
    # large spin: the full impulse h T
    out = couple_impulse(*q, i0, i0, i0, i0 * w, 0.0, 0.0, w, 0.0, 0.0, -1e-6, 0.0, 0.0, h, True)
    assert out[3] == pytest.approx(w - h * 1e-6 / i0, rel=1e-12)
    # small spin: stopped exactly, not reversed
    out = couple_impulse(*q, i0, i0, i0, i0 * 1e-3, 0.0, 0.0, 1e-3, 0.0, 0.0, -1e-6, 0.0, 0.0, h, True)
    assert out[3] == pytest.approx(0.0, abs=1e-15) and out[3] >= 0.0
    # a couple that would spin the body up (body at rest, or turning the other way): not applied
    out = couple_impulse(*q, i0, i0, i0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1e-6, 0.0, 0.0, h, True)
    assert out == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_simulate_prints_the_contact_model(capsys):
    from doe_straw.cli import main

    assert main(["simulate", "drop", "--option", "particle=sphere", "--backend-option",
                 "contact_model=liggghts-epsd2", "--threads", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["contact_model"] == "liggghts-epsd2"
    assert out["backend_options"] == {"contact_model": "liggghts-epsd2", "threads": 1}
    assert "contact model liggghts-epsd2" in out["backend_version"]
    assert main(["simulate", "drop", "--option", "particle=sphere", "--threads", "1"]) == 0
    assert "contact model edem" in capsys.readouterr().out
    assert main(["simulate", "drop", "--backend-option", "contact_model=liggghts-cdt", "--backend-option",
                 "rolling_arm=com_distance"]) == 1
    err = capsys.readouterr().err
    assert "rolling_arm" in err and "reduced_radius" in err


def test_run_backend_option_plumbing(tmp_path, capsys):
    """`doe-straw run --backend-option`: merged into the file's backend options, or alone with a
    --backend other than the file's; a preset the engine does not know stops the run at once."""
    from pathlib import Path

    from doe_straw.campaign import load_campaign
    from doe_straw.cli import main
    from doe_straw.cli.campaign import _with_backend_options

    path = Path(__file__).resolve().parents[1] / "examples" / "rice_straw_mock.yaml"
    campaign = load_campaign(path)
    assert campaign.backend == "mock"
    same, backend = _with_backend_options(campaign, None, None)
    assert same is campaign and backend is None
    c2, backend = _with_backend_options(campaign, "numba", ["contact_model=liggghts-cdt", "threads=1"])
    assert (c2.backend, c2.backend_options, backend) == ("numba", {"contact_model": "liggghts-cdt", "threads": 1},
                                                          None)
    c3, _ = _with_backend_options(dataclasses.replace(campaign, backend="numba", backend_options={"threads": 2}),
                                  None, ["contact_model=edem-rvd"])
    assert c3.backend_options == {"threads": 2, "contact_model": "edem-rvd"}
    store = tmp_path / "s.sqlite"
    assert main(["run", str(path), "--backend", "numba", "--backend-option", "contact_model=nope",
                 "--store", str(store), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "contact_model" in err and "'nope'" in err and "liggghts-cdt" in err
    assert main(["run", str(path), "--backend-option", "threads"]) == 1
    assert "NAME=VALUE" in capsys.readouterr().err
