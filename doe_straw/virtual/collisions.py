"""Collision tests: straw-steel (plate drop, quarter pipe) and straw-straw (semicircular pipe).

BRIEF §3 tests 1 and 2.  Friction is zero in all three (the test isolates restitution).
Heights are heights of the centre of mass above its lowest possible position (resting on
the plate, or at the bottom of the pipe), so that the rebound of a frictionless body
follows ``h = e^2 H`` and the two-body relations ``H_b = H_0 ((1 - e)/2)^2``,
``H_c = H_0 ((1 + e)/2)^2``.
"""

from __future__ import annotations

import math

import numpy as np

from backends import detmath
from backends.result import axis_angle_quaternion
from backends.scene import Body, PlaneWall, Record, Scene, Stage, sphere_template
from .base import Option, VirtualTest, refined_peak, register

G = 9.81
# straw axis along world y: rotate the body x axis (the straw axis) by 90 deg about z
AXIS_Y = axis_angle_quaternion((0.0, 0.0, 1.0), math.pi / 2)

_FRICTIONLESS_WALL = {"<wall>.static_friction": 0.0, "<wall>.rolling_friction": 0.0}


def _particle(material, kind: str, n_spheres: int):
    if kind == "sphere":
        return sphere_template("straw", material.particle, 0.5 * material.diameter_mm * 1e-3)
    return material.particle_template("straw", n_spheres=n_spheres or None)


def first_rebound_peak(t: np.ndarray, h: np.ndarray, v: np.ndarray, after_s: float = 0.0) -> tuple[float, float]:
    """Height and time of the first maximum after the first impact.

    ``h`` is the height (m) of the centre of mass above its resting height and ``v`` its
    vertical (or along-path) velocity; the impact is the first frame after ``after_s``
    where the velocity changes from falling to rising.
    """
    idx = np.nonzero(t >= after_s)[0]
    if len(idx) < 3:
        return math.nan, math.nan
    start = idx[0]
    falling = np.nonzero(v[start:] < 0)[0]
    if len(falling) == 0:
        return math.nan, math.nan
    i = start + falling[0]
    rising = np.nonzero(v[i:] > 0)[0]
    if len(rising) == 0:
        return math.nan, math.nan
    j = i + rising[0]
    after = np.nonzero(v[j:] <= 0)[0]
    if len(after) == 0:
        return math.nan, math.nan
    k = j + after[0]
    k = k if h[k] >= h[k - 1] else k - 1
    tp, hp = refined_peak(t, h, k)
    return hp, tp


@register
class DropTest(VirtualTest):
    """A straw (axis horizontal) or a sphere dropped on a horizontal steel plate."""

    name = "drop"
    summary = "straw-steel restitution: drop on a horizontal plate, rebound height"
    indices = ("rebound_height_mm", "restitution")
    options = (
        Option("release_height_mm", 70.0, "fall height of the lowest point above the plate, mm", 1.0, 1000.0),
        Option("particle", "straw", "particle dropped: the straw clump or a sphere of the straw diameter",
               choices=("straw", "sphere")),
        Option("n_spheres", 0, "spheres per straw (0: the material default)", 0, 200),
        Option("record_interval_ms", 0.2, "trajectory frame interval, ms", 0.01, 10.0),
    )
    fixed = _FRICTIONLESS_WALL
    jitter_axis = "horizontal"
    default_rayleigh_fraction = 0.05

    def build(self, material, params, opts):
        tpl = _particle(material, opts["particle"], opts["n_spheres"])
        r = float(tpl.radii_m.max())
        H = opts["release_height_mm"] * 1e-3
        v_impact = math.sqrt(2 * G * H)
        e = params.get(f"{material.wall_pair}.restitution")
        duration = v_impact / G * (1.0 + 1.3 * e) + 0.01
        return Scene(
            materials=material.materials,
            contacts=params.contacts(),
            templates={"straw": tpl},
            walls=[PlaneWall("plate", material.wall.name, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))],
            bodies=[Body("straw", (0.0, 0.0, r + H), AXIS_Y)],
            stages=[Stage("drop", duration)],
            domain_lo_m=(-0.5, -0.5, -0.05), domain_hi_m=(0.5, 0.5, H + 0.5),
            record=Record(interval_s=opts["record_interval_ms"] * 1e-3),
            meta={"rest_height_m": r, "release_height_m": H},
        )

    def analyse(self, scene, result, opts):
        r = scene.meta["rest_height_m"]
        H = scene.meta["release_height_m"]
        h = result.positions_m[:, 0, 2] - r
        v = result.velocities_m_s[:, 0, 2]
        hp, _ = first_rebound_peak(result.times_s, h, v)
        return {"rebound_height_mm": hp * 1e3, "restitution": math.sqrt(max(hp, 0.0) / H) if np.isfinite(hp) else math.nan}


def _pipe_scene(material, params, tpl, bodies, walls, duration_s, record_ms, meta):
    R = meta["pipe_radius_m"]
    return Scene(
        materials=material.materials, contacts=params.contacts(), templates={"straw": tpl}, walls=walls,
        bodies=bodies, stages=[Stage("swing", duration_s)],
        domain_lo_m=(-R - 0.1, -0.1, -R - 0.1), domain_hi_m=(R + 0.1, 0.1, R + 0.1),
        record=Record(interval_s=record_ms * 1e-3), meta=meta,
    )


def _n_facets(arc_deg: float, opts) -> int:
    """Facets of a pipe floor of ``arc_deg`` degrees at ``pipe_facet_deg`` each (at least 4)."""
    return max(4, int(math.ceil(arc_deg / opts["pipe_facet_deg"] - 1e-9)))


def _pendulum_quarter_period(path_radius_m: float, release_height_m: float) -> float:
    """Time for a frictionless bead on a circle to slide from height H to the bottom, s.

    Exact for the circular pendulum: T/4 = K(k) sqrt(R/g), k = sin(theta0/2)."""
    from scipy.special import ellipk

    th0 = math.acos(max(-1.0, 1.0 - release_height_m / path_radius_m))
    return float(ellipk(math.sin(0.5 * th0) ** 2) * math.sqrt(path_radius_m / G))


@register
class PipeCollisionTest(VirtualTest):
    """Straw-steel collision twin: a straw slides down a frictionless quarter-circle pipe,
    hits the vertical steel end wall at the lowest point and climbs back.

    The pipe (floor radius ``pipe_radius_mm``, rectangular section ``pipe_width_mm`` x
    ``pipe_height_mm``) lies in the x-z plane with its lowest point at x = 0, where the end
    wall closes it; the straw axis runs across the pipe (along y).  Heights are those of
    the straw's centre of mass above its position resting against the end wall.

    The floor is a triangle mesh of ``pipe_facet_deg`` facets.  Coarse facets are not
    harmless: every concave kink between two facets is a small impact (normal speed
    ``v sin(facet)``) that costs ``(1 - e^2) sin^2(facet)`` of the kinetic energy, and the
    periodic kinks excite the straw's rocking mode (rotation about the path tangent).  On
    the Numba engine, with 1-degree facets, a straw released from 100 mm arrives with 1 %
    less energy and, at e = 0.6, rocking at up to 5 rad/s (grown from round-off), which then
    scatters the rebound height by -2 % to -6 %; with the default 0.25-degree facets the
    loss is 0.2 % and no rocking develops (|omega| < 1e-9 rad/s).
    """

    name = "pipe-collision"
    version = "2"   # impact found from the along-pipe velocity
    summary = "straw-steel restitution: quarter-pipe twin of the pendulum test, rebound height"
    indices = ("rebound_height_mm", "restitution")
    options = (
        Option("release_height_mm", 70.0, "release height of the centre of mass, mm", 1.0, 180.0),
        Option("pipe_radius_mm", 200.0, "radius of the pipe floor, mm", 50.0, 2000.0),
        Option("pipe_width_mm", 14.0, "inner width of the pipe (along the straw axis), mm", 1.0, 500.0),
        Option("pipe_height_mm", 8.0, "inner radial height of the pipe section, mm", 1.0, 500.0),
        Option("pipe_facet_deg", 0.25, "angular size of one facet of the pipe floor mesh, deg (see the class notes)",
               0.01, 5.0),
        Option("n_spheres", 0, "spheres per straw (0: the material default)", 0, 200),
        Option("record_interval_ms", 0.5, "trajectory frame interval, ms", 0.01, 10.0),
    )
    fixed = _FRICTIONLESS_WALL
    default_rayleigh_fraction = 0.05
    # the pendulum straw hangs square to the plate; turned by 1 deg about the vertical the
    # twin's straw strikes with one end first and rebounds up to a third lower (measured on
    # the built-in engine), a sensitivity of the rig, not of the material: no pose jitter
    jitter_axis = None

    def build(self, material, params, opts):
        from backends.geometry import arc_channel_end_wall, arc_channel_mesh

        tpl = _particle(material, "straw", opts["n_spheres"])
        r = float(tpl.radii_m.max())
        R = opts["pipe_radius_mm"] * 1e-3
        H = opts["release_height_mm"] * 1e-3
        if opts["pipe_height_mm"] * 1e-3 <= 2 * r or opts["pipe_width_mm"] * 1e-3 <= material.length_mm * 1e-3:
            from ..errors import ConfigError

            raise ConfigError(f"test 'pipe-collision': the pipe section {opts['pipe_width_mm']} x "
                              f"{opts['pipe_height_mm']} mm does not hold a straw of {material.length_mm} x "
                              f"{material.diameter_mm} mm.")
        Rc = R - r
        th_c = detmath.asin(r / Rc)               # resting against the end wall at x = 0
        z_rest = -Rc * detmath.cos(th_c)
        cos0 = detmath.cos(th_c) - H / Rc
        if cos0 <= 0:
            from ..errors import ConfigError

            raise ConfigError(f"option 'release_height_mm' of test 'pipe-collision': {opts['release_height_mm']} "
                              f"mm is above the top of the quarter pipe ({(Rc * math.cos(th_c)) * 1e3:.1f} mm).")
        th0 = detmath.acos(cos0)
        pos = (Rc * detmath.sin(th0), 0.0, -Rc * cos0)
        pipe = arc_channel_mesh("pipe", material.wall.name, R, 0.0, 90.0, opts["pipe_width_mm"] * 1e-3,
                                opts["pipe_height_mm"] * 1e-3, n_segments=_n_facets(90.0, opts))
        # the end wall is a wall of its own: its force is recorded separately, and its
        # impact is not mixed with the sliding contacts on the pipe floor
        end = arc_channel_end_wall("end_wall", material.wall.name, R, 0.0, opts["pipe_width_mm"] * 1e-3,
                                   opts["pipe_height_mm"] * 1e-3)
        e = params.get(f"{material.wall_pair}.restitution")
        t_fall = _pendulum_quarter_period(Rc, H)
        duration = t_fall + _pendulum_quarter_period(Rc, max(e * e * H, 1e-4)) * 1.3 + 0.02
        meta = {"pipe_radius_m": R, "path_radius_m": Rc, "path_centre_m": (0.0, 0.0, 0.0),
                "start_angles_rad": [th0], "rest_z_m": z_rest, "release_height_m": H, "end_wall_at_zero": True}
        return _pipe_scene(material, params, tpl, [Body("straw", pos, AXIS_Y)], [pipe, end], duration,
                           opts["record_interval_ms"], meta)

    def analyse(self, scene, result, opts):
        t = result.times_s
        h = result.positions_m[:, 0, 2] - scene.meta["rest_z_m"]
        vx = result.velocities_m_s[:, 0, 0]
        H = scene.meta["release_height_m"]
        nan = {"rebound_height_mm": math.nan, "restitution": math.nan}
        # the impact on the end wall reverses the along-pipe velocity (x component near the
        # bottom: negative towards the wall, positive after); the vertical velocity is no
        # guide there, it crosses zero at the bottom of the path and flickers as the straw
        # slides over the facets of the pipe floor
        moving = np.nonzero(vx < -1e-3)[0]
        if len(moving) == 0:
            return nan
        back = np.nonzero((np.arange(len(t)) > moving[0]) & (vx > 0))[0]
        if len(back) == 0:
            return nan
        i = back[0]
        turn = np.nonzero((np.arange(len(t)) > i) & (vx <= 0))[0]
        if len(turn) == 0:
            return nan
        k = turn[0]
        k = k if h[k] >= h[k - 1] else k - 1
        hp = refined_peak(t, h, k)[1]
        return {"rebound_height_mm": hp * 1e3, "restitution": math.sqrt(max(hp, 0.0) / H)}


@register
class PairCollisionTest(VirtualTest):
    """Straw-straw collision twin: in a frictionless semicircular pipe one straw rests at the
    lowest point, the other is released from ``release_height_mm`` and strikes it.

    In the physical double pendulum both straws hang at their lowest points and meet
    there.  In one pipe they cannot: the striker touches the resting straw at the angle
    ``theta_c = -2 asin(r / R_c)``, ``h_c = R_c (1 - cos theta_c) ~ 2 r^2 / R_c`` (0.077 mm for
    a 5.5 mm straw in a 200 mm pipe) above the lowest point.  So, as in the pendulum,
    heights are measured from where each straw is at the impact: ``release_height_mm`` is
    the striker's release height above its impact position, ``striker_height_mm`` the
    height it then reaches above that position, ``struck_height_mm`` the height the struck
    straw reaches above its rest position.  Measured from the lowest point instead, the
    striker height would be ``h_c`` too high (4.8 % of H_b for e = 0.6 and H_0 = 40 mm).
    The impact position is read from the recording (the striker's height when the struck
    straw starts to move), so the analysis does not depend on the backend's geometry.
    ``restitution`` is ``(sqrt(H_c) - sqrt(H_b)) / sqrt(H_0)`` (BRIEF §3, test 2).
    The pipe floor is meshed as in ``pipe-collision`` (``pipe_facet_deg``).
    """

    name = "pair-collision"
    version = "2"   # heights measured from the impact position
    summary = "straw-straw restitution: semicircular-pipe twin of the double pendulum, striker and struck heights"
    indices = ("striker_height_mm", "struck_height_mm", "restitution")
    options = (
        Option("release_height_mm", 70.0, "release height of the striker's centre of mass, mm", 1.0, 180.0),
        Option("pipe_radius_mm", 200.0, "radius of the pipe floor, mm", 50.0, 2000.0),
        Option("pipe_width_mm", 14.0, "inner width of the pipe (along the straw axes), mm", 1.0, 500.0),
        Option("pipe_height_mm", 8.0, "inner radial height of the pipe section, mm", 1.0, 500.0),
        Option("pipe_facet_deg", 0.25, "angular size of one facet of the pipe floor mesh, deg (see the class notes)",
               0.01, 5.0),
        Option("n_spheres", 0, "spheres per straw (0: the material default)", 0, 200),
        Option("record_interval_ms", 0.5, "trajectory frame interval, ms", 0.01, 10.0),
    )
    fixed = {"<wall>.static_friction": 0.0, "<wall>.rolling_friction": 0.0,
             "<particle>.static_friction": 0.0, "<particle>.rolling_friction": 0.0}
    default_rayleigh_fraction = 0.05

    def build(self, material, params, opts):
        from backends.geometry import arc_channel_mesh

        tpl = _particle(material, "straw", opts["n_spheres"])
        r = float(tpl.radii_m.max())
        R = opts["pipe_radius_mm"] * 1e-3
        H = opts["release_height_mm"] * 1e-3
        Rc = R - r
        # the striker meets the resting straw (centres 2 r apart) at theta_c < 0, h_c above
        # the lowest point; release it H above that position
        th_c = 2.0 * detmath.asin(min(1.0, r / Rc))
        h_c = Rc * (1.0 - detmath.cos(th_c))
        cos0 = 1.0 - (H + h_c) / Rc
        th0 = -detmath.acos(cos0)
        striker = Body("straw", (Rc * detmath.sin(th0), 0.0, -Rc * cos0), AXIS_Y)
        struck = Body("straw", (0.0, 0.0, -Rc), AXIS_Y)
        pipe = arc_channel_mesh("pipe", material.wall.name, R, -90.0, 90.0, opts["pipe_width_mm"] * 1e-3,
                                opts["pipe_height_mm"] * 1e-3, n_segments=_n_facets(180.0, opts))
        duration = _pendulum_quarter_period(Rc, H) + 1.3 * _pendulum_quarter_period(Rc, H) + 0.02
        meta = {"pipe_radius_m": R, "path_radius_m": Rc, "path_centre_m": (0.0, 0.0, 0.0),
                "start_angles_rad": [th0, 0.0], "lowest_z_m": -Rc, "release_height_m": H,
                "impact_height_m": h_c}
        return _pipe_scene(material, params, tpl, [striker, struck], [pipe], duration,
                           opts["record_interval_ms"], meta)

    def analyse(self, scene, result, opts):
        t = result.times_s
        h = result.positions_m[:, :, 2] - scene.meta["lowest_z_m"]
        x = result.positions_m[:, :, 0]
        vx = result.velocities_m_s[:, :, 0]
        H = scene.meta["release_height_m"]
        # impact: the struck straw starts to move
        moving = np.nonzero(vx[:, 1] > 1e-3)[0]
        nan = {"striker_height_mm": math.nan, "struck_height_mm": math.nan, "restitution": math.nan}
        if len(moving) == 0:
            return nan
        i0 = moving[0]
        if i0 < 1:
            return nan
        # impact time: back-extrapolate the struck straw's path length from the frame
        # after the impact (when the short contact is over) at its speed there
        k1 = min(i0 + 1, len(t) - 1)
        s1 = math.hypot(x[k1, 1] - x[0, 1], h[k1, 1] - h[0, 1])
        sp1 = float(np.hypot(vx[k1, 1], result.velocities_m_s[k1, 1, 2]))
        t_imp = t[k1] - (s1 / sp1 if sp1 > 0 else 0.0)
        t_imp = min(max(t_imp, t[i0 - 1]), t[i0])
        # heights at the impact: the striker's from its last frame before it (its path is
        # smooth there), the struck straw's from its rest position
        vz0 = result.velocities_m_s[i0 - 1, 0, 2]
        h_imp = (h[i0 - 1, 0] + vz0 * (t_imp - t[i0 - 1]), h[i0 - 1, 1])
        peaks = []
        for b in (0, 1):
            # first turning point on the +x side after the impact: along-path velocity
            # (here its x component, positive while climbing on the +x side) turns negative
            after = np.nonzero((np.arange(len(t)) > i0) & (vx[:, b] <= 0) & (x[:, b] > 0))[0]
            if len(after) == 0:
                return nan
            k = after[0]
            k = k if h[k, b] >= h[k - 1, b] else k - 1
            peaks.append(refined_peak(t, h[:, b], k)[1] - h_imp[b])
        hb, hc = peaks
        e = (math.sqrt(max(hc, 0.0)) - math.sqrt(max(hb, 0.0))) / math.sqrt(H)
        return {"striker_height_mm": hb * 1e3, "struck_height_mm": hc * 1e3, "restitution": e}
