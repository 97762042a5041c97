"""Physics tests of the Numba engine against closed-form answers.

Materials from BRIEF §1: straw nu 0.4, rho 196 kg/m^3, G 1e6 Pa; Q235 steel nu 0.3,
rho 7865 kg/m^3, G 7.9e10 Pa.  Scenes are small (1-20 spheres) so the whole file runs in
well under a minute once the kernels are compiled (numba ``cache=True``).
"""

import math

import numpy as np
import pytest

from backends.numba_engine import NumbaBackend
from backends.numba_engine.kernels import effective_moduli
from backends.result import axis_angle_quaternion, quaternion_to_matrix
from backends.scene import (AtRest, Body, ContactParams, CylinderWall, Material, MeshWall, Motion, PlaneWall,
                            Record, RectangleWall, Scene, Stage, clump_template, sphere_template, straw_cylinder,
                            straw_row)
from straw_errors import SimulationDiverged

STRAW = Material("straw", 0.4, 196.0, 1.0e6)
STEEL = Material("steel", 0.3, 7865.0, 7.9e10)
R = 2.75e-3  # straw radius, m (5.5 mm diameter)
E_STAR = effective_moduli(STRAW.poisson, STRAW.youngs_modulus_pa, STEEL.poisson, STEEL.youngs_modulus_pa)[0]
G = 9.81


def _scene(templates, bodies, walls, stages, e=0.357, mu_s=0.0, mu_r=0.0, gravity=(0.0, 0.0, -G), **kw):
    return Scene(materials={"straw": STRAW, "steel": STEEL},
                 contacts={("straw", "steel"): ContactParams(e, mu_s, mu_r),
                           ("straw", "straw"): ContactParams(e, mu_s, mu_r)},
                 templates={t.name: t for t in templates}, walls=walls, stages=stages, bodies=bodies,
                 gravity_m_s2=gravity, **kw)


def _rest_overlap(force_n, radius_m):
    """Hertz overlap carrying ``force_n`` on a rigid flat: (3 F / (4 E* sqrt(R)))^(2/3)."""
    return (3 * force_n / (4 * E_STAR * math.sqrt(radius_m))) ** (2 / 3)


FLOOR = PlaneWall("floor", "steel", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))


# --------------------------------------------------------------------------------------
# restitution and contact duration
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("e", [0.357, 0.8])
@pytest.mark.parametrize("speed", [0.3, 1.0, 3.0])
def test_sphere_restitution_on_plate(e, speed):
    ball = sphere_template("ball", STRAW, R)
    sc = _scene([ball], [Body("ball", (0, 0, R + 1e-5), velocity_m_s=(0, 0, -speed))], [FLOOR],
                [Stage("drop", 1e-5 / speed + 1.5e-3)], e=e, gravity=(0, 0, 0), rayleigh_fraction=0.02)
    res = NumbaBackend().run(sc)
    rebound = res.velocities_m_s[-1, 0, 2] / speed
    print(f"\nrestitution e={e} v={speed}: {rebound:.5f}")
    # BRIEF §2: with EDEM's damping a sphere rebounds with exactly the input e at any speed
    assert rebound == pytest.approx(e, rel=0.01)


def test_restitution_at_default_timestep_is_within_eight_percent():
    # finding, not a closed-form check: at the default 20 % Rayleigh step a soft straw contact
    # is resolved by only ~7 steps and the rebound is 4-6 % low (0.337 for e = 0.357 at 1 m/s,
    # depending on where in a step the contact starts); 2 % of the Rayleigh time gives 0.1 %
    ball = sphere_template("ball", STRAW, R)
    sc = _scene([ball], [Body("ball", (0, 0, R + 1e-5), velocity_m_s=(0, 0, -1.0))], [FLOOR],
                [Stage("drop", 2e-3)], gravity=(0, 0, 0))
    res = NumbaBackend().run(sc)
    print(f"\nrestitution at the default step: {res.velocities_m_s[-1, 0, 2]:.5f} (input 0.357)")
    assert res.velocities_m_s[-1, 0, 2] == pytest.approx(0.357, rel=0.08)


def test_hertz_contact_duration():
    ball = sphere_template("ball", STRAW, R)
    v = 1.0
    dt = 1e-6
    sc = _scene([ball], [Body("ball", (0, 0, R + 2e-6), velocity_m_s=(0, 0, -v))], [FLOOR],
                [Stage("drop", 4e-4)], e=1.0, gravity=(0, 0, 0), timestep_s=dt, record=Record(interval_s=dt))
    res = NumbaBackend().run(sc)
    gap = res.positions_m[:, 0, 2] - R
    t = res.times_s
    k_in = np.flatnonzero((gap[:-1] > 0) & (gap[1:] <= 0))[0]
    k_out = np.flatnonzero((gap[:-1] <= 0) & (gap[1:] > 0))[0]
    t_in = t[k_in] + gap[k_in] / (gap[k_in] - gap[k_in + 1]) * dt
    t_out = t[k_out] + gap[k_out] / (gap[k_out] - gap[k_out + 1]) * dt
    m = ball.mass_kg
    # Hertz (e = 1): t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5), m* = m, R* = R (rigid flat)
    t_c = 2.87 * (m**2 / (R * E_STAR**2 * v)) ** 0.2
    print(f"\ncontact duration {t_out - t_in:.6e} s, closed form {t_c:.6e} s")
    assert t_out - t_in == pytest.approx(t_c, rel=0.02)


def test_sphere_restitution_on_cylinder_wall():
    ball = sphere_template("ball", STRAW, R)
    tube = CylinderWall("tube", "steel", (0, 0, -0.01), (0, 0, 1), 0.01, 0.02)
    sc = _scene([ball], [Body("ball", (0.01 - R - 1e-5, 0, 0), velocity_m_s=(1.0, 0, 0))], [tube],
                [Stage("hit", 2e-3)], gravity=(0, 0, 0), rayleigh_fraction=0.02)
    res = NumbaBackend().run(sc)
    # concave contact R* = R_s R_c / (R_c - R_s) differs from a plate, but e is the input e
    print(f"\ncylinder rebound {-res.velocities_m_s[-1, 0, 0]:.5f}")
    assert -res.velocities_m_s[-1, 0, 0] == pytest.approx(0.357, rel=0.01)
    assert res.wall_forces_n["tube"].shape == (2, 3)


def test_straw_landing_flat_rebounds_with_input_restitution():
    straw = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    assert straw.n_spheres == 5
    v = 1.0
    sc = _scene([straw], [Body("straw", (0, 0, R + 1e-5), velocity_m_s=(0, 0, -v))], [FLOOR],
                [Stage("drop", 2e-3)], gravity=(0, 0, 0), rayleigh_fraction=0.02)
    res = NumbaBackend().run(sc)
    # the body (all 5 spheres touching at once) rebounds with the input e
    print(f"\nstraw flat rebound {res.velocities_m_s[-1, 0, 2] / v:.5f}")
    assert res.velocities_m_s[-1, 0, 2] / v == pytest.approx(0.357, rel=0.05)
    assert np.abs(res.angular_velocities_rad_s[-1, 0]).max() < 1e-6


# --------------------------------------------------------------------------------------
# energy and angular momentum conservation
# --------------------------------------------------------------------------------------


def test_energy_conserved_over_bounce_sequence():
    ball = sphere_template("ball", STRAW, R)
    h0 = 0.02
    # (at the default 20 % Rayleigh step the energy error is a random walk of about
    # +-0.03 % per bounce, 0.66 % after 20 bounces; 5 % of the Rayleigh time keeps it < 1e-4)
    sc = _scene([ball], [Body("ball", (0, 0, R + h0))], [FLOOR], [Stage("bounce", 2.6)], e=1.0,
                record=Record(interval_s=1e-3), rayleigh_fraction=0.05)
    res = NumbaBackend().run(sc)
    z = res.positions_m[:, 0, 2]
    v = res.velocities_m_s[:, 0]
    m = ball.mass_kg
    energy = 0.5 * m * np.sum(v * v, 1) + m * G * (z - R)
    free = z > R  # out of contact: no elastic energy stored
    n_bounces = np.count_nonzero(np.diff(np.sign(v[:, 2])) > 0)
    assert n_bounces >= 19
    print(f"\nenergy: {n_bounces} bounces, max |E/E0 - 1| = {np.abs(energy[free] / (m * G * h0) - 1).max():.2e}")
    # closed form: E = m g h0 is conserved with e = 1, mu = 0
    assert np.abs(energy[free] / (m * G * h0) - 1).max() < 5e-4


def _tumbling_clump():
    return clump_template("clump", STRAW, [(0, 0, 0), (3e-3, 0, 0), (0, 2e-3, 1e-3)], [2e-3, 1.5e-3, 1e-3],
                          resolution=40)


def test_free_tumbling_clump_conserves_angular_momentum_and_energy():
    clump = _tumbling_clump()
    w0 = (30.0, 200.0, -50.0)
    sc = _scene([clump], [Body("clump", (0, 0, 0), angular_velocity_rad_s=w0)], [], [Stage("tumble", 0.3)],
                gravity=(0, 0, 0), record=Record(interval_s=1e-3))
    res = NumbaBackend().run(sc)
    inertia = clump.inertia_kg_m2
    big_l, e_rot = [], []
    for q, w in zip(res.quaternions[:, 0], res.angular_velocities_rad_s[:, 0]):
        rot = quaternion_to_matrix(q)
        lw = rot @ (inertia * (rot.T @ w))
        big_l.append(lw)
        e_rot.append(0.5 * w @ lw)
    big_l = np.array(big_l)
    e_rot = np.array(e_rot)
    # free rigid body: L (world) and rotational energy are constants of motion
    print(f"\ntumbling: |dL|/L = {np.abs(big_l - big_l[0]).max() / np.linalg.norm(big_l[0]):.2e}, "
          f"|dE/E| = {np.abs(e_rot / e_rot[0] - 1).max():.2e}")
    assert np.abs(big_l - big_l[0]).max() / np.linalg.norm(big_l[0]) < 1e-10
    assert np.abs(e_rot / e_rot[0] - 1).max() < 1e-4
    # and the motion is Euler's (reference: scipy RK45 at rtol 1e-10 on Euler's equations)
    from scipy.integrate import solve_ivp

    def rhs(t, y):
        wb, q = y[:3], y[3:]
        i1, i2, i3 = inertia
        dw = [(i2 - i3) / i1 * wb[1] * wb[2], (i3 - i1) / i2 * wb[2] * wb[0], (i1 - i2) / i3 * wb[0] * wb[1]]
        qw, qx, qy, qz = q
        ox, oy, oz = wb
        dq = 0.5 * np.array([-qx * ox - qy * oy - qz * oz, qw * ox + qy * oz - qz * oy,
                             qw * oy + qz * ox - qx * oz, qw * oz + qx * oy - qy * ox])
        return np.concatenate([dw, dq])

    t_end = 0.05
    k = int(np.argmin(np.abs(res.times_s - t_end)))
    sol = solve_ivp(rhs, (0, res.times_s[k]), np.concatenate([w0, [1, 0, 0, 0]]), rtol=1e-10, atol=1e-12)
    q_ref = sol.y[3:, -1] / np.linalg.norm(sol.y[3:, -1])
    w_ref = quaternion_to_matrix(q_ref) @ sol.y[:3, -1]
    err_w = np.linalg.norm(res.angular_velocities_rad_s[k, 0] - w_ref) / np.linalg.norm(w_ref)
    print(f"tumbling: omega vs scipy reference at {res.times_s[k]:.3f} s: {err_w:.2e}")
    assert err_w < 2e-3


# --------------------------------------------------------------------------------------
# friction: sliding onset, rolling distance, no creep
# --------------------------------------------------------------------------------------


def test_sliding_onset_of_straw_row_on_tilting_plate():
    mu_s = 0.3
    row = straw_row("row", STRAW, 4, 0.010, 0.0055)
    plate = RectangleWall("plate", "steel", (-0.05, -0.05, 0.0), (0.1, 0, 0), (0, 0.1, 0))
    rate = math.radians(10.0)  # BRIEF §3 test 3: 10 deg/s
    alpha_ref = math.degrees(math.atan(mu_s))  # tan(alpha) = mu_s
    d0 = _rest_overlap(row.mass_kg * G / row.n_spheres, R)
    tilt_time = math.radians(alpha_ref + 1.5) / rate
    sc = _scene([row], [Body("row", (0, 0, R - d0))], [plate],
                [Stage("settle", 0.02),
                 Stage("tilt", tilt_time, motions={"plate": Motion.rotate((0, 0, 0), (1, 0, 0), rate)})],
                mu_s=mu_s, record=Record(interval_s=1e-3))
    res = NumbaBackend().run(sc)
    t0 = res.diagnostics.stage_end_s[0]
    sel = res.times_s >= t0
    t = res.times_s[sel]
    theta = rate * (t - t0)
    pos = res.positions_m[sel, 0]
    # centre of the row in the plate's frame (rotate back about the x axis)
    y_plate = np.cos(theta) * pos[:, 1] + np.sin(theta) * pos[:, 2]
    slip = np.abs(y_plate - y_plate[0])
    k = np.flatnonzero(slip > 2e-6)[0]
    alpha_onset = math.degrees(theta[k])
    print(f"\nsliding onset {alpha_onset:.3f} deg, atan(mu_s) = {alpha_ref:.3f} deg")
    assert alpha_onset == pytest.approx(alpha_ref, abs=0.5)


def _slope_run(template, mu_r, rolling_arm, beta_deg=30.0, s0=0.1, quat=(1, 0, 0, 0), arm_spheres=1):
    """Roll ``template`` from rest down a slope for s0, then on a flat plate from the speed reached;
    returns the distance rolled on the flat."""
    b = math.radians(beta_deg)
    n = np.array([math.sin(b), 0.0, math.cos(b)])
    down = np.array([math.cos(b), 0.0, -math.sin(b)])
    slope = PlaneWall("slope", "steel", (0, 0, 0), tuple(n))
    d0 = _rest_overlap(template.mass_kg * G * math.cos(b) / arm_spheres, R)
    k = template.inertia_kg_m2[0 if arm_spheres > 1 else 1] / (template.mass_kg * R**2)
    t_slope = math.sqrt(2 * s0 * (1 + k) / (G * (math.sin(b) - mu_r * math.cos(b))))
    backend = NumbaBackend(rolling_arm=rolling_arm)
    sc = _scene([template], [Body(template.name, tuple(n * (R - d0)), quaternion=quat)], [slope],
                [Stage("slope", 1.15 * t_slope)], mu_s=0.6, mu_r=mu_r, record=Record(interval_s=2e-4))
    res = backend.run(sc)
    s = res.positions_m[:, 0] @ down
    j = int(np.flatnonzero(s >= s0)[0])
    f = (s0 - s[j - 1]) / (s[j] - s[j - 1])
    v = (1 - f) * res.velocities_m_s[j - 1, 0] + f * res.velocities_m_s[j, 0]
    w = (1 - f) * res.angular_velocities_rad_s[j - 1, 0] + f * res.angular_velocities_rad_s[j, 0]
    # same kinetic state on the flat plate: speed along +x, spin about +y
    d1 = _rest_overlap(template.mass_kg * G / arm_spheres, R)
    speed = float(np.linalg.norm(v))
    t_flat = speed * (1 + k) / (mu_r * G)
    sc2 = _scene([template], [Body(template.name, (0, 0, R - d1), quaternion=quat, velocity_m_s=(speed, 0, 0),
                                   angular_velocity_rad_s=(0, float(np.linalg.norm(w)), 0))], [FLOOR],
                 [Stage("flat", 1.3 * t_flat)], mu_s=0.6, mu_r=mu_r)
    res2 = backend.run(sc2)
    assert np.linalg.norm(res2.velocities_m_s[-1, 0]) < 1e-3  # it stopped
    return float(res2.positions_m[-1, 0, 0])


def test_rolling_distance_energy_balance_sphere():
    mu_r, b, s0 = 0.1, math.radians(30), 0.1
    s = _slope_run(sphere_template("ball", STRAW, R), mu_r, "com_distance")
    print(f"\nsphere rolling distance {s:.5f} m, formula {s0 * (math.sin(b) - mu_r * math.cos(b)) / mu_r:.5f} m")
    # BRIEF §2 energy balance of the constant rolling torque: s = s0 (sin b - mu_r cos b) / mu_r
    assert s == pytest.approx(s0 * (math.sin(b) - mu_r * math.cos(b)) / mu_r, rel=0.03)


STRAW_ACROSS = axis_angle_quaternion((0, 0, 1), math.pi / 2)  # straw axis along world y


def test_rolling_distance_energy_balance_straw_perpendicular_arm():
    mu_r, b, s0 = 0.1, math.radians(30), 0.1
    straw = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    s = _slope_run(straw, mu_r, "perpendicular", quat=STRAW_ACROSS, arm_spheres=5)
    print(f"\nstraw (perpendicular arm) rolling distance {s:.5f} m, "
          f"formula {s0 * (math.sin(b) - mu_r * math.cos(b)) / mu_r:.5f} m")
    # s = s0 (sin b - mu_r cos b) / mu_r (arm = cylinder radius)
    assert s == pytest.approx(s0 * (math.sin(b) - mu_r * math.cos(b)) / mu_r, rel=0.03)


def test_rolling_distance_straw_com_distance_arm_finding():
    # finding (reported, not hidden): with EDEM's arm (contact point to centre of mass) the
    # 5-sphere straw's outer spheres have longer arms, sqrt(r^2 + x_i^2); with equal loads the
    # effective mu_r is kappa * mu_r, kappa = mean(sqrt(r^2 + x_i^2)) / r = 1.151 for 10 x 5.5 mm
    mu_r, b, s0 = 0.1, math.radians(30), 0.1
    straw = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    s = _slope_run(straw, mu_r, "com_distance", quat=STRAW_ACROSS, arm_spheres=5)
    x = straw.centres_m[:, 0]
    kappa = float(np.mean(np.sqrt(R**2 + x**2)) / R)
    s_formula = s0 * (math.sin(b) - mu_r * math.cos(b)) / mu_r
    s_kappa = s0 * (math.sin(b) - kappa * mu_r * math.cos(b)) / (kappa * mu_r)
    print(f"\ncom_distance straw: s = {s:.4f} m, formula {s_formula:.4f} m ({s / s_formula - 1:+.1%}), "
          f"kappa {kappa:.3f} -> {s_kappa:.4f} m")
    assert s == pytest.approx(s_kappa, rel=0.03)


def test_straw_at_rest_on_plate_does_not_creep():
    straw = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    d0 = _rest_overlap(straw.mass_kg * G / 5, R)
    q = axis_angle_quaternion((0, 0, 1), 0.3)
    sc = _scene([straw], [Body("straw", (0, 0, R - d0), quaternion=q)], [FLOOR], [Stage("rest", 1.0)],
                mu_s=0.5, mu_r=0.2, record=Record(interval_s=0.01))
    res = NumbaBackend().run(sc)
    drift = np.abs(res.positions_m[:, 0, :2] - res.positions_m[0, 0, :2]).max()
    print(f"\nstraw at rest: drift {drift:.2e} m, |w| {np.abs(res.angular_velocities_rad_s[-1, 0]).max():.2e} rad/s")
    assert drift < 1e-8
    assert np.abs(res.angular_velocities_rad_s[-1, 0]).max() < 1e-6
    assert np.abs(res.quaternions[-1, 0] - res.quaternions[0, 0]).max() < 1e-7
    assert res.diagnostics.at_rest


def test_sphere_held_on_slope_by_rolling_friction():
    # a sphere on a 5 deg slope with mu_r = 0.15 > tan 5 deg (0.087) must not roll (nor creep)
    b = math.radians(5.0)
    n = (math.sin(b), 0.0, math.cos(b))
    ball = sphere_template("ball", STRAW, R)
    d0 = _rest_overlap(ball.mass_kg * G * math.cos(b), R)
    sc = _scene([ball], [Body("ball", tuple(np.multiply(n, R - d0)))], [PlaneWall("slope", "steel", (0, 0, 0), n)],
                [Stage("rest", 1.0)], mu_s=0.5, mu_r=0.15, record=Record(interval_s=0.01))
    res = NumbaBackend().run(sc)
    drift = np.linalg.norm(res.positions_m[-1, 0] - res.positions_m[10, 0])
    print(f"\nsphere on 5 deg slope: drift {drift:.2e} m")
    assert drift < 1e-7
    assert np.abs(res.angular_velocities_rad_s[-1, 0]).max() < 1e-5


# --------------------------------------------------------------------------------------
# moving walls
# --------------------------------------------------------------------------------------


def _pushed_sphere(pusher, v_wall):
    """A sphere at rest on the floor, 0.6 s of the wall ``pusher`` translating at ``v_wall``
    along +x; returns the run, its times and the sphere's x."""
    ball = sphere_template("ball", STRAW, R)
    d0 = _rest_overlap(ball.mass_kg * G, R)
    sc = _scene([ball], [Body("ball", (0, 0, R - d0))], [FLOOR, pusher],
                [Stage("push", 0.6, motions={pusher.name: Motion.translate((v_wall, 0, 0))})],
                mu_s=0.5, mu_r=0.3, record=Record(interval_s=0.01))
    res = NumbaBackend().run(sc)
    return res, res.times_s, res.positions_m[:, 0, 0]


def test_moving_mesh_wall_pushes_sphere():
    # a vertical square pusher (2 triangles) whose diagonal passes through the contact point
    x0 = -R - 1e-3
    verts = np.array([(x0, -5e-3, -2.25e-3), (x0, 5e-3, -2.25e-3), (x0, 5e-3, 7.75e-3), (x0, -5e-3, 7.75e-3)])
    pusher = MeshWall("pusher", "steel", verts, np.array([[0, 1, 2], [0, 2, 3]]))
    v_wall = 0.05
    res, t, x = _pushed_sphere(pusher, v_wall)
    wall_x = x0 + v_wall * t
    gap = x - R - wall_x
    assert gap.min() > -0.2 * R  # never pushed through the wall
    late = t >= 0.3
    mean_speed = (x[late][-1] - x[late][0]) / (t[late][-1] - t[late][0])
    print(f"\npushed sphere mean speed {mean_speed:.5f} m/s (wall {v_wall}), min gap {gap.min():.2e} m, "
          f"y drift {res.positions_m[-1, 0, 1]:.1e} m")
    # the sphere ends up moving with the wall
    assert mean_speed == pytest.approx(v_wall, rel=0.05)
    assert abs(res.positions_m[-1, 0, 1]) < 1e-6  # pushed straight: no sideways force from the diagonal
    assert (res.wall_forces_n["pusher"][late, 0] <= 0).all()


@pytest.mark.parametrize("kind", ["plane", "cylinder"])
def test_slowly_translating_wall_beyond_the_skin_reaches_and_pushes_sphere(kind):
    # A slowly translating plane or cylinder is carried by the neighbour lists like a mesh (at
    # 0.05 m/s it moves ~1e-6 m per step, far below 1/400 of the 1.65 mm skin).  It starts 5 mm
    # (three skins) from a sphere at rest and nothing else moves, so only the wall's own
    # displacement can make the lists take it up: if it did not count, the wall would pass
    # through the sphere.  Once it arrives, the sphere moves with it.
    v_wall = 0.05
    gap0 = 5e-3
    if kind == "plane":
        wall = PlaneWall("pusher", "steel", (-R - gap0, 0.0, 0.0), (1.0, 0.0, 0.0))
    else:  # a vertical tube around the sphere, its wall gap0 from it on the -x side
        wall = CylinderWall("pusher", "steel", (0.0, 0.0, -5e-3), (0.0, 0.0, 1.0), R + gap0, 20e-3)
    res, t, x = _pushed_sphere(wall, v_wall)
    # the wall's pushing side (the plane, or the tube's -x side) is at -R - gap0 + v t: it
    # reaches the sphere at gap0 / v_wall = 0.1 s
    gap = (x - R) - (-R - gap0 + v_wall * t)
    assert gap.min() > -0.2 * R  # never passed through
    late = t >= 0.3
    mean_speed = (x[late][-1] - x[late][0]) / (t[late][-1] - t[late][0])
    print(f"\n{kind}: pushed sphere mean speed {mean_speed:.5f} m/s (wall {v_wall}), min gap {gap.min():.2e} m, "
          f"{res.diagnostics.extra.get('neighbour_rebuilds')} rebuilds")
    assert mean_speed == pytest.approx(v_wall, rel=0.05)


# --------------------------------------------------------------------------------------
# divergence, stop conditions
# --------------------------------------------------------------------------------------


def test_divergence_raises_with_cause_overlap():
    ball = sphere_template("ball", STRAW, R)
    sc = _scene([ball], [Body("ball", (0, 0, R + 1e-4), velocity_m_s=(0, 0, -3.0))], [FLOOR], [Stage("drop", 0.01)],
                timestep_s=1e-3)
    with pytest.raises(SimulationDiverged) as info:
        NumbaBackend().run(sc)
    assert info.value.cause == "overlap"
    assert info.value.step == 1
    assert "smaller time step" in str(info.value)


def test_divergence_raises_with_cause_left_domain():
    ball = sphere_template("ball", STRAW, R)
    sc = _scene([ball], [Body("ball", (0, 0, 0.05), velocity_m_s=(2.0, 0, 0))], [], [Stage("fly", 1.0)],
                domain_lo_m=(-0.1, -0.1, -0.1), domain_hi_m=(0.1, 0.1, 0.1))
    with pytest.raises(SimulationDiverged) as info:
        NumbaBackend().run(sc)
    assert info.value.cause == "left_domain"
    assert info.value.time_s == pytest.approx((0.1 - 0.0) / 2.0, rel=0.01)  # x = v t reaches 0.1 m


def test_at_rest_stop_condition_and_records():
    ball = sphere_template("ball", STRAW, R)
    sc = _scene([ball], [Body("ball", (0, 0, R + 5e-3))], [FLOOR],
                [Stage("settle", 2.0, stop=AtRest(1e-12, min_time_s=0.05, check_interval_s=0.01))],
                e=0.3, mu_s=0.3, record=Record(interval_s=0.02))
    res = NumbaBackend().run(sc)
    d = res.diagnostics
    assert d.at_rest
    assert d.simulated_time_s < 1.0
    assert d.stage_end_s == [pytest.approx(d.simulated_time_s)]
    assert res.times_s[0] == 0.0 and res.times_s[-1] == pytest.approx(d.simulated_time_s)
    assert np.allclose(np.diff(res.times_s[:-1]), 0.02, atol=d.timestep_s)
    assert res.positions_m.shape == (len(res.times_s), 1, 3)
    assert res.kinetic_energy_j[-1] < 1e-12
    # the floor carries the weight at the end
    assert res.wall_forces_n["floor"][-1, 2] == pytest.approx(-ball.mass_kg * G, rel=1e-3)


# --------------------------------------------------------------------------------------
# parallel kernels, output
# --------------------------------------------------------------------------------------


def _small_pile(n_side=9, layers=9):
    ball = sphere_template("ball", STRAW, R)
    straw = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    d = 2.02 * R
    bodies = [Body("ball", (i * d, j * d, R + k * d)) for k in range(layers) for j in range(n_side)
              for i in range(n_side)]
    bodies += [Body("straw", (0.5 * n_side * d, 0.5 * n_side * d, R + layers * d + 2 * R + 0.012 * m),
                    axis_angle_quaternion((1, 1, 0), 0.4 * m)) for m in range(4)]
    walls = [FLOOR, PlaneWall("x0", "steel", (-R, 0, 0), (1, 0, 0)),
             PlaneWall("x1", "steel", (n_side * d, 0, 0), (-1, 0, 0)),
             CylinderWall("tube", "steel", (0.5 * n_side * d, 0.5 * n_side * d, 0), (0, 0, 1), 0.8 * n_side * d, 0.1)]
    return _scene([ball, straw], bodies, walls, [Stage("settle", 0.01)], mu_s=0.4, mu_r=0.05,
                  record=Record(interval_s=0.001))


def test_parallel_kernels_match_serial(monkeypatch):
    from backends.numba_engine import engine as E

    sc = _small_pile()
    one = NumbaBackend(threads=1).run(sc)
    two = NumbaBackend(threads=2).run(sc)
    assert one.diagnostics.n_spheres >= E.PARALLEL_MIN_SPHERES
    assert one.diagnostics.extra["parallel_kernels"] and two.diagnostics.extra["parallel_kernels"]
    # the chunks are the scene's, not the machine's: the same bits on 1 and 2 threads
    assert np.array_equal(one.positions_m, two.positions_m)
    assert np.array_equal(one.quaternions, two.quaternions)
    # the serial kernels (one chunk) give the same physics; only the summation order of the
    # contact forces differs (a packed bed is chaotic, so rounding differences grow: compare
    # early and loosely)
    monkeypatch.setattr(E, "PARALLEL_MIN_SPHERES", 10**9)
    serial = NumbaBackend(threads=2).run(sc)
    assert not serial.diagnostics.extra["parallel_kernels"]
    k = int(np.argmin(np.abs(serial.times_s - 0.002)))
    assert np.abs(one.positions_m[k] - serial.positions_m[k]).max() < 1e-9
    assert one.kinetic_energy_j[-1] == pytest.approx(serial.kinetic_energy_j[-1], rel=1e-3)


def test_thread_guard_switches_mid_run_without_changing_the_bits(monkeypatch):
    # the guard chooses each block's thread count by the machine's load; whatever it chooses,
    # the run must be the one-thread run bit for bit.  A guard that alternates 2, 1, 2, ...
    # block by block shows it (the record frames cut the run into many blocks).
    from backends.numba_engine import engine as E

    class Alternating(E._ThreadGuard):
        def threads(self, steps):
            return self.full if self.n_blocks % 2 == 0 else 1

    sc = _small_pile()
    one = NumbaBackend(threads=1).run(sc)
    monkeypatch.setattr(E, "_ThreadGuard", Alternating)
    mixed = NumbaBackend(threads=2).run(sc)
    guard = mixed.diagnostics.extra["thread_guard"]
    assert guard["blocks"]["1"] > 0 and guard["blocks"]["2"] > 0
    assert np.array_equal(one.positions_m, mixed.positions_m)
    assert np.array_equal(one.quaternions, mixed.quaternions)
    assert one.diagnostics.extra["thread_guard"] is None      # one thread: no guard


def test_thread_guard_drops_to_one_thread_only_while_two_do_not_pay():
    from backends.numba_engine.engine import _ThreadGuard

    def drive(guard, per_step, n_blocks=80, steps=400):
        """per_step(threads, block) -> seconds a step; returns the thread count of each block."""
        used = []
        for k in range(n_blocks):
            t = guard.threads(steps)
            guard.observe(t, per_step(t, k) * steps, steps)
            used.append(t)
        return used

    # two threads pay (1.7x): only the probes run on one thread, ever rarer
    g = _ThreadGuard(2)
    used = drive(g, lambda t, k: 1e-3 if t == 1 else 1e-3 / 1.7)
    assert g.current == 2 and g.switches == 0
    assert 1 <= used.count(1) <= 5 and used[-30:].count(1) <= 1
    # one slow block on two threads (a hiccup of the machine) does not make the run drop
    g = _ThreadGuard(2)
    drive(g, lambda t, k: 1e-3 if t == 1 else (5e-3 if k == 2 else 1e-3 / 1.7))
    assert g.current == 2 and g.switches == 0
    # another process takes the cores (two threads 4x slower than one): two probes in a row
    # drop the run to one thread, and probes of two threads do not take it back
    g = _ThreadGuard(2)
    used = drive(g, lambda t, k: 1e-3 if t == 1 else 4e-3)
    assert g.current == 1 and g.switches == 1
    assert used[:3] == [2, 2, 2] and 1 in used[3:5] and used.index(1) < 8
    assert used[10:].count(2) <= 4
    # the other process ends at block 30: later probes take two threads back
    g = _ThreadGuard(2)
    drive(g, lambda t, k: 1e-3 if t == 1 else (4e-3 if k < 30 else 1e-3 / 1.7))
    assert g.current == 2 and g.switches == 2
    # two threads barely faster than one (within the margin): no flapping back
    g = _ThreadGuard(2)
    drive(g, lambda t, k: 1e-3 if t == 1 else (4e-3 if k < 10 else 1e-3 / 1.05))
    assert g.current == 1 and g.switches == 1
    # blocks too short to time decide nothing
    g = _ThreadGuard(2)
    for _ in range(20):
        t = g.threads(8)
        g.observe(t, 8 * (1e-3 if t == 1 else 4e-3), 8)
    assert g.current == 2 and g.switches == 0 and g.blocks == {2: 20, 1: 0}


def test_result_does_not_depend_on_record_blocks():
    # frames cut the run into njit blocks at other steps: the trajectory must not change
    straw = straw_cylinder("straw", STRAW, 0.010, 0.0055)
    body = Body("straw", (0, 0, 0.004), quaternion=axis_angle_quaternion((1, 2, 0), 0.3), velocity_m_s=(0.2, 0, 0),
                angular_velocity_rad_s=(0, 20, 5))
    runs = [NumbaBackend().run(_scene([straw], [body], [FLOOR], [Stage("s", 0.03)], mu_s=0.4, mu_r=0.1,
                                      record=Record(interval_s=iv))) for iv in (None, 0.0011)]
    assert np.array_equal(runs[0].positions_m[-1], runs[1].positions_m[-1])
    assert np.array_equal(runs[0].angular_velocities_rad_s[-1], runs[1].angular_velocities_rad_s[-1])


def test_vtk_output_written(tmp_path):
    ball = sphere_template("ball", STRAW, R)
    plate = RectangleWall("plate", "steel", (-0.01, -0.01, 0.0), (0.02, 0, 0), (0, 0.02, 0))
    sc = _scene([ball], [Body("ball", (0, 0, R + 1e-3))], [FLOOR, plate], [Stage("drop", 0.02)],
                record=Record(interval_s=0.01, vtk_dir=str(tmp_path / "vtk"), vtk_interval_s=0.005))
    NumbaBackend().run(sc)
    files = sorted(p.name for p in (tmp_path / "vtk").iterdir())
    assert any(f.endswith(".pvd") or f.endswith(".series") for f in files)
    assert sum("particles" in f for f in files) >= 5
