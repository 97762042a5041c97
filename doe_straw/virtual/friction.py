"""Friction tests on steel: inclined plate (static friction) and slope (rolling friction).

BRIEF §3 tests 3 and 4.
"""

from __future__ import annotations

import math

import numpy as np

from backends.result import axis_angle_quaternion
from backends.scene import Body, Motion, PlaneWall, Record, RectangleWall, Scene, Stage
from .base import Option, VirtualTest, register
from .collisions import AXIS_Y, G


@register
class InclinedPlateTest(VirtualTest):
    """A flat row of straws on a steel plate tilted at a constant rate about a horizontal axis.

    The plate turns about the world y axis through its centre; the row lies at the centre
    with the straw axes along y (parallel to the tilt axis), so it slides toward +x.  The
    sliding angle is the plate angle at the onset of sliding, detected when the row's
    velocity relative to the plate along the slope first exceeds ``onset_speed_mm_s``.
    The detection lags the true onset: just after onset the relative acceleration grows as
    ``g omega t / cos(alpha)`` (from ``a = g (sin a - mu cos a)`` with ``mu = tan alpha0``),
    so the speed threshold is reached ``t_lag = sqrt(2 v_thr cos(alpha) / (g omega))`` later;
    the reported angle is corrected by ``omega t_lag``.
    """

    name = "inclined-plate"
    summary = "straw-steel static friction: tilt angle at the onset of sliding of a straw row"
    indices = ("sliding_angle_deg", "static_friction")
    options = (
        Option("tilt_rate_deg_s", 10.0, "tilt rate of the plate, deg/s", 0.1, 90.0),
        Option("max_angle_deg", 40.0, "plate angle at which the test gives up, deg", 1.0, 85.0),
        Option("n_straws", 4, "straws glued side by side in the row", 1, 20),
        Option("settle_s", 0.1, "time the row rests on the level plate before tilting, s", 0.0, 5.0),
        Option("onset_speed_mm_s", 2.0, "relative speed that marks sliding, mm/s", 0.01, 100.0),
        Option("plate_length_mm", 120.0, "plate side along the slope, mm", 20.0, 2000.0),
        Option("record_interval_ms", 1.0, "trajectory frame interval, ms", 0.05, 20.0),
    )
    fixed = {"<wall>.rolling_friction": 0.0}

    def build(self, material, params, opts):
        tpl = material.row_template(opts["n_straws"], name="row")
        r = float(tpl.radii_m.max())
        L = opts["plate_length_mm"] * 1e-3
        W = max(2.0 * material.length_mm * 1e-3, 0.05)
        rate = math.radians(opts["tilt_rate_deg_s"])
        tilt_s = math.radians(opts["max_angle_deg"]) / rate
        plate = RectangleWall("plate", material.wall.name, (-L / 2, -W / 2, 0.0), (L, 0.0, 0.0), (0.0, W, 0.0))
        # once it slides the row leaves the plate: a floor well below catches it
        floor = PlaneWall("floor", material.wall.name, (0.0, 0.0, -L), (0.0, 0.0, 1.0))
        stages = []
        if opts["settle_s"] > 0:
            stages.append(Stage("settle", opts["settle_s"]))
        stages.append(Stage("tilt", tilt_s, motions={"plate": Motion.rotate((0, 0, 0), (0, 1, 0), rate)}))
        return Scene(
            materials=material.materials, contacts=params.contacts(), templates={"row": tpl},
            walls=[plate, floor], bodies=[Body("row", (0.0, 0.0, r * 0.999), AXIS_Y)], stages=stages,
            domain_lo_m=(-2.0, -2.0, -2 * L), domain_hi_m=(2.0, 2.0, L),
            record=Record(interval_s=opts["record_interval_ms"] * 1e-3),
            meta={"tilt_start_s": opts["settle_s"], "tilt_rate_rad_s": rate},
        )

    def analyse(self, scene, result, opts):
        t0 = scene.meta["tilt_start_s"]
        rate = scene.meta["tilt_rate_rad_s"]
        t = result.times_s
        alpha = rate * np.clip(t - t0, 0.0, None)
        # slope direction (plate x axis after rotation about +y by alpha)
        d = np.stack([np.cos(alpha), np.zeros_like(alpha), -np.sin(alpha)], axis=1)
        p = result.positions_m[:, 0, :]
        v = result.velocities_m_s[:, 0, :]
        plate_v = np.cross(np.array([0.0, rate, 0.0]), p) * (t >= t0)[:, None]
        v_rel = np.sum((v - plate_v) * d, axis=1)
        thr = opts["onset_speed_mm_s"] * 1e-3
        hit = np.nonzero((t > t0) & (v_rel > thr))[0]
        if len(hit) == 0:
            return {"sliding_angle_deg": math.nan, "static_friction": math.nan}
        i = hit[0]
        # interpolate the crossing between frames i-1 and i
        if i > 0 and v_rel[i] != v_rel[i - 1]:
            f = (thr - v_rel[i - 1]) / (v_rel[i] - v_rel[i - 1])
            a_cross = alpha[i - 1] + np.clip(f, 0, 1) * (alpha[i] - alpha[i - 1])
        else:
            a_cross = alpha[i]
        t_lag = math.sqrt(2.0 * thr * math.cos(a_cross) / (G * rate))
        a = max(a_cross - rate * t_lag, 0.0)
        return {"sliding_angle_deg": math.degrees(a), "static_friction": math.tan(a)}


@register
class SlopeTest(VirtualTest):
    """A straw released at rest up a steel incline rolls onto a horizontal plate and stops.

    The incline (angle ``incline_deg``) comes down in +x to a horizontal plate at z = 0;
    they meet at the corner x = 0 (sharp, as on the bench, or joined by a circular fillet of
    ``transition_radius_mm`` tangent to both).  The straw's axis is horizontal (along y);
    it starts with its contact line ``start_distance_mm`` up the incline from the corner.
    The rolling distance is the distance of its final contact line from the corner.
    ``rolling_friction`` is the BRIEF's ``s0 sin b / (s0 cos b + s)``.
    """

    name = "slope"
    # the straw is laid square to the incline on the bench; a turned straw rolls in a curve
    # off the plate, so repeats of this test are identical runs
    jitter_axis = None
    summary = "straw-steel rolling friction: rolling distance on a plate after an incline"
    indices = ("rolling_distance_mm", "rolling_friction")
    options = (
        Option("start_distance_mm", 100.0, "release distance up the incline from the corner, mm", 5.0, 5000.0),
        Option("incline_deg", 30.0, "incline angle, deg", 1.0, 80.0),
        Option("transition_radius_mm", 0.0, "fillet radius joining incline and plate, mm (0: sharp corner)", 0.0, 1000.0),
        Option("transition_facet_deg", 0.25, "angle one facet of the fillet mesh turns by, deg", 0.01, 45.0),
        Option("plate_length_mm", 800.0, "length of the horizontal plate, mm", 10.0, 20000.0),
        Option("max_time_s", 4.0, "longest simulated time, s", 0.1, 100.0),
        Option("n_spheres", 0, "spheres per straw (0: the material default)", 0, 200),
        Option("particle", "straw", "particle released: the straw clump or a sphere of the straw diameter",
               choices=("straw", "sphere")),
        Option("record_interval_ms", 5.0, "trajectory frame interval, ms", 0.05, 100.0),
    )

    def build(self, material, params, opts):
        from backends.geometry import incline_point, incline_with_plate_mesh
        from backends.scene import AtRest
        from .collisions import _particle

        tpl = _particle(material, opts["particle"], opts["n_spheres"])
        r = float(tpl.radii_m.max())
        s0 = opts["start_distance_mm"] * 1e-3
        beta = math.radians(opts["incline_deg"])
        W = max(3 * material.length_mm * 1e-3, 0.03)
        Lp = opts["plate_length_mm"] * 1e-3
        incline_len = s0 + 4 * r + 0.01
        mesh = incline_with_plate_mesh("slope", material.wall.name, opts["incline_deg"], incline_len, Lp, W,
                                       fillet_radius=opts["transition_radius_mm"] * 1e-3,
                                       n_fillet=max(1, math.ceil(opts["incline_deg"] / opts["transition_facet_deg"] - 1e-9)))
        p, n = incline_point(opts["incline_deg"], s0)
        centre = tuple(float(v) for v in (p + n * r * 0.999))
        stop = AtRest(1e-11, min_time_s=0.1, check_interval_s=0.01)
        return Scene(
            materials=material.materials, contacts=params.contacts(), templates={"straw": tpl}, walls=[mesh],
            bodies=[Body("straw", centre, AXIS_Y)], stages=[Stage("roll", opts["max_time_s"], stop=stop)],
            domain_lo_m=(-incline_len - 0.1, -W - 0.1, -0.1), domain_hi_m=(Lp + 0.1, W + 0.1, incline_len + 0.1),
            record=Record(interval_s=opts["record_interval_ms"] * 1e-3),
            meta={"start_distance_m": s0, "incline_rad": beta, "rest_height_m": r, "plate_length_m": Lp},
        )

    def analyse(self, scene, result, opts):
        s = float(result.final_positions_m[0, 0])
        s0, beta = scene.meta["start_distance_m"], scene.meta["incline_rad"]
        off_plate = s >= scene.meta["plate_length_m"] - 1e-3
        mu = s0 * math.sin(beta) / (s0 * math.cos(beta) + s) if s > 0 else math.nan
        return {"rolling_distance_mm": math.nan if off_plate else s * 1e3,
                "rolling_friction": math.nan if off_plate else mu}
