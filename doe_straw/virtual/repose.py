"""Angle-of-repose tests: lifting cylinder ("split cylinder") and side-plate lifting.

BRIEF §3 tests 5 and 6.  Both fill a container with straw segments, let them settle, lift
one part of the container at a slow uniform speed and read the angle of the heap left
behind from the particle positions (:mod:`doe_straw.aor`).
"""

from __future__ import annotations

import math

import numpy as np

from backends.scene import (AtRest, CylinderRegion, CylinderWall, BoxRegion, Fill, Motion, PlaneWall,
                            Record, RectangleWall, Scene, Stage)
from ..errors import DataError
from .base import Option, VirtualTest, register

# kinetic energy per body below which a settling heap counts as at rest, J
# (a 10 mm rice-straw segment of 4.7e-5 kg moving at about 6 mm/s)
REST_KE_PER_BODY_J = 1e-9
# solid fraction of a settled bed of 10 x 5.5 mm straw segments (cylinder volume) on the
# Numba engine: 194 straws in the 80 x 40 mm box settle 25 mm high (0.58), 170 in a 60 x 30 mm
# box about 38 mm (0.59); at the 0.3 used before, the fill reached half its set height.  0.55
# fills to about 0.95 of the set height.
SETTLED_SOLID_FRACTION = 0.55
# longer straws pack looser: settled beds of the side-plate twin measured on the Numba engine
# (straw-straw mu_s 0.26, mu_r 0.036) had solid fractions of about 0.57 at L/D = 1.8 (10 mm
# straw), 0.45 at L/D = 5.5 (30 mm) and 0.37 at L/D = 9.1 (50 mm), i.e. about
# 0.55 (L/D / 2)^-0.27 above L/D = 2.  Filled at 0.55 regardless, a 50 mm bed stood 1.5 times
# its set height and the plate, lifted by 1.2 set heights, held it back.
SOLID_FRACTION_ASPECT_EXPONENT = 0.27


def settled_solid_fraction(aspect_ratio: float) -> float:
    """Solid fraction (cylinder volume) a settled bed of straw of this length/diameter reaches."""
    return SETTLED_SOLID_FRACTION * min(1.0, (max(aspect_ratio, 1e-9) / 2.0) ** -SOLID_FRACTION_ASPECT_EXPONENT)


def _fill_region_height(n: int, body_volume_m3: float, area_m2: float, solid_fraction: float = 0.12) -> float:
    """Height of an insertion region that holds ``n`` bodies at a loose solid fraction."""
    return n * body_volume_m3 / (solid_fraction * area_m2)


# smallest accepted ratio of the heap's top to the apex of the cone through its fitted flanks
# (doe_straw.aor, "Cone check").  Closed form: a cone rounded at the top down to the upper edge
# of the flank window (the top 20 % of the height, the most rounding the flank fit leaves out)
# has h / H = 1 / (0.8 + 0.2 (1 + cos a) / cos a): 0.81 at 30 deg, 0.79 at 40, 0.76 at 50, 0.71
# at 60 deg; a truncated cone with a flat top of radius r_top on a base of radius R has
# h / H = 1 - r_top / R, 0.7 for a plateau 0.3 of the base diameter across.  Measured on the
# Numba engine (8 views; docs/validation.md, section 4.5): heaps that slumped into cones
# 0.75-0.83 (250 straws, 60 x 35 mm tube; 400 straws, 80 x 40 mm at mu_s 0.2, mu_r 0.02; 600
# straws, 80 x 70 mm), heaps with a flat top 3-4 straw lengths across 0.55-0.67 (400
# straws in the 80 x 40 mm tube at mu_s 0.4 and 0.6: a fill of about 34 mm, lower than the
# 41 mm a 46 deg cone needs on the 40 mm radius)
MIN_APEX_RATIO = 0.7


@register
class LiftingCylinderTest(VirtualTest):
    """Steel tube on a base disc, filled with straw, lifted at a slow uniform speed.

    Stages: ``fill`` (straw dropped from a loose random fill inside the tube and a guide
    tube above it, until at rest), ``strike`` (the guide above the rim is moved away, as the
    excess is struck off), ``lift`` (the tube rises by its height plus 10 mm at
    ``lift_speed_m_s``), ``settle`` (until at rest).  The angle of repose is measured from the
    positions of the spheres left on the disc; what falls off the disc lands on a floor 50 mm
    below and is lost.  The tube is modelled as its inner surface (the 2 mm wall thickness does
    not touch the straw).

    ``profile_method`` chooses how the heap is measured (:mod:`doe_straw.aor`):

    * ``views`` (default): silhouettes from ``n_views`` side views at azimuths
      ``k * 180 / n_views`` deg, as an experimenter walking round the pile with a camera
      photographs it (:func:`doe_straw.aor.angle_from_views`): ``2 n_views`` flanks facing
      directions ``180 / n_views`` deg apart, the angle their mean.
    * ``silhouettes``: the two perpendicular side views (views along 0 and 90 deg, four
      flanks).
    * ``slabs``: sections through the disc centre in the four perpendicular directions of the
      BRIEF.

    Indices: ``angle_of_repose_deg`` (mean over the flanks), ``angle_of_repose_sd_deg``
    (their sample standard deviation), ``angle_of_repose_se_deg`` (the within-pile standard
    error of the mean, ``sd / sqrt(n_eff)`` with the effective number of independent flanks
    from their circular autocorrelation; module notes of :mod:`doe_straw.aor`),
    ``angle_of_repose_n_flanks``, and ``angle_of_repose_{0,90,180,270}_deg``: the flank that
    faces that direction (degrees counter-clockwise from +x) when it is among the measured
    flanks, NaN otherwise.  All four are present for ``slabs``, ``silhouettes`` and ``views``
    with an even ``n_views``; with an odd ``n_views`` the flanks face ``90 + j * 180 / n_views``
    deg and only 90 and 270 are among them.  ``retained_fraction`` is the fraction of the
    bodies left on the disc.

    A heap that is not a cone is not measured as one: when its highest point is below
    ``min_apex_ratio`` of the apex of the cone through its fitted flanks
    (:func:`doe_straw.aor.require_cone`; the default 0.7 refuses a flat top wider than 0.3 of
    the base diameter and accepts a cone rounded down to the flank window at up to 60 deg,
    see :data:`MIN_APEX_RATIO`) the analysis raises :class:`doe_straw.errors.DataError`.
    """

    name = "lifting-cylinder"
    # many-view silhouettes by default, standard deviation and standard error, cone check
    version = "2"
    summary = "straw-straw friction and rolling friction: angle of repose after lifting a filled tube"
    indices = ("angle_of_repose_deg", "angle_of_repose_0_deg", "angle_of_repose_90_deg",
               "angle_of_repose_180_deg", "angle_of_repose_270_deg", "angle_of_repose_sd_deg",
               "angle_of_repose_se_deg", "angle_of_repose_n_flanks", "retained_fraction")
    options = (
        Option("tube_inner_diameter_mm", 100.0, "inner diameter of the tube (= base disc diameter), mm", 10.0, 2000.0),
        Option("tube_height_mm", 65.0, "height of the tube, mm", 5.0, 2000.0),
        Option("n_straws", 1000, "straw segments filled into the tube", 10, 200000),
        Option("lift_speed_m_s", 0.01, "lifting speed of the tube, m/s", 1e-4, 1.0),
        Option("fill_max_s", 1.5, "longest settling time after filling, s", 0.05, 60.0),
        Option("settle_max_s", 1.5, "longest settling time after lifting, s", 0.05, 60.0),
        Option("n_spheres", 0, "spheres per straw (0: the material default)", 0, 200),
        Option("seed", 0, "seed of the random fill", 0, 2**31 - 1),
        Option("profile_bin_mm", 0.0, "bin width of the surface profiles, mm (0: the mean sphere diameter; "
               "views and silhouettes: a tenth of the mean sphere radius); a finer bin for a pile only a few "
               "straws across", 0.0, 100.0),
        Option("profile_method", "views", "surface profiles: 'views' (n_views side views all round the pile, "
               "as a camera carried round it sees it), 'silhouettes' (two perpendicular side views) or "
               "'slabs' (sections through the centre in four directions)",
               choices=("views", "silhouettes", "slabs")),
        # 8 views: 16 flanks 22.5 deg apart, the four perpendicular ones among them; on seven
        # small Numba piles the effective number of independent flanks was 4-8 at 4 views,
        # 4-10 at 8 and 4-13 at 16 (nearby views share the spheres on their outlines)
        Option("n_views", 8, "side views of profile_method 'views', at azimuths k x 180 / n_views deg", 1, 180),
        Option("min_apex_ratio", MIN_APEX_RATIO, "smallest accepted ratio of the heap's top to the apex of the "
               "cone through its fitted flanks; below it the heap is not a cone and no angle is given "
               "(0: no check)", 0.0, 1.0),
    )

    def build(self, material, params, opts):
        tpl = material.particle_template("straw", n_spheres=opts["n_spheres"] or None)
        R = 0.5 * opts["tube_inner_diameter_mm"] * 1e-3
        Ht = opts["tube_height_mm"] * 1e-3
        n = int(opts["n_straws"])
        r_in = R - 0.5e-3
        h_fill = _fill_region_height(n, tpl.volume_m3, math.pi * r_in**2)
        top = max(h_fill, Ht) + 2 * tpl.bounding_radius_m
        from backends.geometry import disc_mesh

        walls = [
            disc_mesh("base", material.wall.name, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), R, n_segments=96),
            CylinderWall("tube", material.wall.name, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), R, Ht),
            CylinderWall("guide", material.wall.name, (0.0, 0.0, Ht), (0.0, 0.0, 1.0), R, top - Ht + 0.01),
            PlaneWall("floor", material.wall.name, (0.0, 0.0, -0.05), (0.0, 0.0, 1.0)),
        ]
        rest = AtRest(REST_KE_PER_BODY_J * n, min_time_s=0.2)
        lift_h = Ht + 0.01
        stages = [
            Stage("fill", opts["fill_max_s"], stop=rest),
            Stage("strike", 0.2, motions={"guide": Motion.translate((0.0, 0.0, 2.0))}),
            Stage("lift", lift_h / opts["lift_speed_m_s"],
                  motions={"tube": Motion.translate((0.0, 0.0, opts["lift_speed_m_s"]))}),
            Stage("settle", opts["settle_max_s"], stop=AtRest(REST_KE_PER_BODY_J * n, min_time_s=0.05)),
        ]
        span = max(4 * R, 0.3)
        return Scene(
            materials=material.materials, contacts=params.contacts(), templates={"straw": tpl}, walls=walls,
            fills=[Fill("straw", n, CylinderRegion((0.0, 0.0), r_in, 0.0, top), seed=int(opts["seed"]))],
            stages=stages, domain_lo_m=(-span, -span, -0.1), domain_hi_m=(span, span, top + 1.0),
            record=Record(interval_s=None),
            meta={"base_centre_xy_m": (0.0, 0.0), "base_z_m": 0.0, "base_radius_m": R},
        )

    @staticmethod
    def on_disc(centres_m, radii_m, base_radius_m: float):
        """The spheres the analysis reads as the heap: centres above z = -5 mm (not fallen off
        the disc) and within 5 mm of the disc's rim in plan.  Returns ``(centres, radii)``."""
        c = np.asarray(centres_m, dtype=float)
        keep = (c[:, 2] > -0.005) & (np.hypot(c[:, 0], c[:, 1]) <= base_radius_m + 0.005)
        return c[keep], np.asarray(radii_m, dtype=float)[keep]

    @classmethod
    def measure_pile(cls, centres_m, radii_m, base_radius_m: float, opts):
        """The angle of repose of the spheres on the disc, by the test's profile options
        (``profile_method``, ``n_views``, ``profile_bin_mm``), after the cone check
        (``min_apex_ratio``); a :class:`doe_straw.aor.ReposeResult`.

        Options missing from ``opts`` take the test's defaults.  Raises
        :class:`doe_straw.errors.DataError` for a heap that is not a cone.
        """
        from ..aor import angle_from_positions, angle_from_silhouettes, angle_from_views, require_cone

        known = {o.name: o for o in cls.options}
        opt = {n: (o.parse(opts[n], cls.name) if n in opts else o.default) for n, o in known.items()}
        bin_m = float(opt["profile_bin_mm"] or 0.0) * 1e-3 or None
        method = opt["profile_method"]
        if method == "views":
            res = angle_from_views(centres_m, radii_m, n_views=int(opt["n_views"]), base_z_m=0.0,
                                   bin_width_m=bin_m)
        elif method == "silhouettes":
            res = angle_from_silhouettes(centres_m, radii_m, base_z_m=0.0, bin_width_m=bin_m)
        else:
            res = angle_from_positions(centres_m, radii_m, base_centre_m=(0.0, 0.0), base_z_m=0.0,
                                       base_radius_m=base_radius_m, bin_width_m=bin_m)
        require_cone(res, float(opt["min_apex_ratio"]), test_name=cls.name, option_name="min_apex_ratio")
        return res

    def analyse(self, scene, result, opts):
        c, r, _ = result.sphere_positions_m(scene.templates)
        R = scene.meta["base_radius_m"]
        n_bodies = result.n_bodies
        body_z = result.final_positions_m[:, 2]
        res = self.measure_pile(*self.on_disc(c, r, R), R, opts)
        out = {"angle_of_repose_deg": res.angle_deg}
        # the flanks facing the four perpendicular directions, where they were measured
        for d in (0, 90, 180, 270):
            hit = [a for f, a in res.directional_deg.items() if abs((float(f) - d + 180.0) % 360.0 - 180.0) < 1e-6]
            out[f"angle_of_repose_{d}_deg"] = hit[0] if hit else math.nan
        out["angle_of_repose_sd_deg"] = res.std_deg if res.n_flanks > 1 else math.nan
        out["angle_of_repose_se_deg"] = res.se_deg
        out["angle_of_repose_n_flanks"] = float(res.n_flanks)
        out["retained_fraction"] = float(np.mean(body_z > -0.005)) if n_bodies else math.nan
        return out


@register
class SidePlateTest(VirtualTest):
    """A box filled with straw of one length; its front plate is lifted and straw flows out.

    The box (back wall at x = 0, side walls at y = +-W/2, front plate at x = L_box, on an
    infinite steel floor) is scaled to the straw length by default: ``L_box = max(80 mm,
    4 L)``, ``W = max(40 mm, 2 L)``, fill height ``0.6 L_box``; the default number of straws
    fills it at the settled solid fraction of the straw's aspect ratio
    (:func:`settled_solid_fraction`).  After settling, the front plate rises by
    ``lift_height_mm`` (default 2 fill heights, since a bed of long straw stands higher than set) at ``lift_speed_m_s``; the angle of repose is the angle
    of the slope left behind, from the sphere positions: the profile of the free surface
    from the back wall to the toe of what flowed out onto the floor (one slope; see
    :meth:`analyse`).

    The slope is measured in ``n_strips`` strips of equal width across the box
    (:func:`doe_straw.aor.angle_from_slope_strips`), as photos taken at several places along
    the box would show it: one profile and one flank line per strip, ``angle_of_repose_deg``
    their mean, ``angle_of_repose_sd_deg`` their sample standard deviation,
    ``angle_of_repose_se_deg = sd / sqrt(n_strips)`` (a lower bound: a straw can lie across two
    strips) and ``angle_of_repose_n_strips``.  The default 4 strips are 10 mm wide in the
    default 40 mm box of 10 mm straw: one straw length and nearly two straw diameters, so every
    profile bin of a strip still holds straw at the surface; in the boxes scaled to long straw
    (``W = 2 L``) they are half a straw length wide.  The strips next to the side walls are
    included: the walls are part of the box the slope stands in, and a photo through them
    shows those strips.
    """

    name = "side-plate"
    # version 2: straw count from the aspect-dependent solid fraction; no-outflow check.
    # version 3: the slope measured in strips across the box width
    version = "3"
    summary = "validation for other straw lengths: slope left in a box after lifting its side plate"
    indices = ("angle_of_repose_deg", "angle_of_repose_sd_deg", "angle_of_repose_se_deg",
               "angle_of_repose_n_strips", "retained_fraction")
    options = (
        Option("straw_length_mm", 10.0, "length of the straw segments, mm", 2.0, 500.0),
        Option("box_length_mm", 0.0, "box length in the flow direction, mm (0: max(80, 4 x length))", 0.0, 5000.0),
        Option("box_width_mm", 0.0, "box width, mm (0: max(40, 2 x length))", 0.0, 5000.0),
        Option("fill_height_mm", 0.0, "height of the settled fill, mm (0: 0.6 x box length)", 0.0, 5000.0),
        Option("n_straws", 0, "straw segments (0: enough for the fill height at the settled solid fraction, "
               "0.55 for short straws, less for long ones)", 0, 500000),
        Option("lift_speed_m_s", 0.05, "lifting speed of the side plate, m/s", 1e-4, 2.0),
        Option("lift_height_mm", 0.0, "how far the side plate is lifted, mm (0: 2 x fill height)", 0.0, 5000.0),
        Option("fill_max_s", 1.5, "longest settling time after filling, s", 0.05, 60.0),
        Option("settle_max_s", 2.0, "longest settling time after lifting, s", 0.05, 60.0),
        Option("n_spheres", 0, "spheres per straw (0: default for the length)", 0, 500),
        Option("seed", 0, "seed of the random fill", 0, 2**31 - 1),
        Option("profile_bin_mm", 0.0, "bin width of the slope profile, mm (0: the mean sphere diameter)", 0.0, 100.0),
        Option("n_strips", 4, "strips across the box width, each measured as one slope profile; the angle is "
               "their mean", 1, 50),
    )

    @staticmethod
    def geometry(opts) -> tuple[float, float, float]:
        L = opts["straw_length_mm"] * 1e-3
        Lb = opts["box_length_mm"] * 1e-3 or max(0.08, 4 * L)
        W = opts["box_width_mm"] * 1e-3 or max(0.04, 2 * L)
        Hf = opts["fill_height_mm"] * 1e-3 or 0.6 * Lb
        return Lb, W, Hf

    def build(self, material, params, opts):
        tpl = material.particle_template("straw", length_mm=opts["straw_length_mm"],
                                         n_spheres=opts["n_spheres"] or None)
        Lb, W, Hf = self.geometry(opts)
        phi = settled_solid_fraction(opts["straw_length_mm"] / material.diameter_mm)
        n = int(opts["n_straws"]) or max(10, int(phi * Lb * W * Hf / tpl.volume_m3))
        h_region = _fill_region_height(n, tpl.volume_m3, Lb * W)
        Hw = max(h_region, Hf) + 2 * tpl.bounding_radius_m + 0.01
        m = material.wall.name
        walls = [
            PlaneWall("floor", m, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
            RectangleWall("back", m, (0.0, -W / 2, 0.0), (0.0, W, 0.0), (0.0, 0.0, Hw)),
            RectangleWall("left", m, (0.0, -W / 2, 0.0), (Lb, 0.0, 0.0), (0.0, 0.0, Hw)),
            RectangleWall("right", m, (0.0, W / 2, 0.0), (Lb, 0.0, 0.0), (0.0, 0.0, Hw)),
            RectangleWall("plate", m, (Lb, -W / 2, 0.0), (0.0, W, 0.0), (0.0, 0.0, Hw)),
        ]
        lift = opts["lift_height_mm"] * 1e-3 or 2.0 * Hf
        stages = [
            Stage("fill", opts["fill_max_s"], stop=AtRest(REST_KE_PER_BODY_J * n, min_time_s=0.2)),
            Stage("lift", lift / opts["lift_speed_m_s"],
                  motions={"plate": Motion.translate((0.0, 0.0, opts["lift_speed_m_s"]))}),
            Stage("settle", opts["settle_max_s"], stop=AtRest(REST_KE_PER_BODY_J * n, min_time_s=0.05)),
        ]
        region = BoxRegion((0.0005, -W / 2 + 0.0005, 0.0), (Lb - 0.0005, W / 2 - 0.0005, Hw - 0.005))
        return Scene(
            materials=material.materials, contacts=params.contacts(), templates={"straw": tpl}, walls=walls,
            fills=[Fill("straw", n, region, seed=int(opts["seed"]))], stages=stages,
            domain_lo_m=(-0.5, -W - 0.5, -0.05), domain_hi_m=(Lb + 3.0, W + 0.5, Hw + 1.0),
            record=Record(interval_s=None),
            meta={"box_length_m": Lb, "box_width_m": W, "box_back_x_m": 0.0,
                  "straw_length_mm": opts["straw_length_mm"]},
        )

    def analyse(self, scene, result, opts):
        from ..aor import angle_from_slope_strips

        c, r, _ = result.sphere_positions_m(scene.templates)
        Lb = scene.meta["box_length_m"]
        W = scene.meta["box_width_m"]
        # the free surface runs on past the lifted plate onto the floor outside: the profile
        # takes all of it, so that the toe and top windows of the fit are fractions of the
        # whole slope.  Cut at the plate (as before), the fit window lay in the upper, curved
        # part of a slope whose lower half had flowed out, and the angle could fall as mu_s
        # rose (33.5 deg at mu_s 0.6 against 35.4 at 0.2; with the runout 34.1 and 27.9)
        keep = (c[:, 0] >= 0.0) & (c[:, 2] > -0.005)
        if not np.any(c[keep, 0] - r[keep] > Lb):
            raise DataError(
                f"No straw flowed out of the side-plate box (no sphere beyond the plate at "
                f"x = {Lb * 1e3:.4g} mm): the slope left is the fill's own surface. The bed held "
                f"above the lifted plate; lift the plate higher (option lift_height_mm) or fill "
                f"less (fill_height_mm, n_straws).")
        n_strips = int(opts.get("n_strips", 4))
        try:
            # the lateral coordinate of flow direction +x is y; the strips span the box width
            res = angle_from_slope_strips(c[keep], r[keep], lateral_range_m=(-W / 2, W / 2), n_strips=n_strips,
                                          flow_direction=(1.0, 0.0, 0.0),
                                          bin_width_m=opts.get("profile_bin_mm", 0.0) * 1e-3 or None)
        except DataError as exc:
            raise DataError(
                f"side-plate: the slope in {n_strips} strips of {W / n_strips * 1e3:.3g} mm across the "
                f"{W * 1e3:.4g} mm box could not be measured: {exc} Use fewer, wider strips (option "
                f"n_strips) or a finer profile (profile_bin_mm).") from None
        body_x = result.final_positions_m[:, 0]
        return {"angle_of_repose_deg": res.angle_deg,
                "angle_of_repose_sd_deg": res.std_deg,
                "angle_of_repose_se_deg": res.se_deg,
                "angle_of_repose_n_strips": float(res.n_strips),
                "retained_fraction": float(np.mean(body_x <= Lb)) if result.n_bodies else math.nan}
