"""Angle of repose from images and from particle positions (doe_straw.aor, ``doe-straw aor``).

Every input is generated here with a known answer: a pile image drawn from an exact
profile (straight flanks of set angles joined by a circular fillet at the top, a concave
foot at the toe, texture and noise), a "photo" with shading and a gradient background
written to PNG, and a pile of random spheres filling a cone of set angle.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
from scipy import ndimage

from doe_straw.aor import (
    ImageReposeResult,
    ReposeResult,
    angle_from_image,
    angle_from_positions,
    angle_from_positions_slope,
    angle_from_silhouettes,
    angle_from_slope_strips,
    angle_from_views,
    render_side_view,
    require_cone,
)
from doe_straw.cli import aor as cli_aor
from doe_straw.errors import ConfigError, DataError


# --------------------------------------------------------------------------------------------
# generators
# --------------------------------------------------------------------------------------------
def pile_profile(x, apex_x, apex_h, left_deg, right_deg, fillet):
    """Height of a pile with straight flanks and a circular fillet of radius ``fillet``.

    The outline is the Minkowski sum of a sharp triangle (apex ``(apex_x, apex_h)``) and a
    disc of radius ``fillet``: the flanks keep their exact angles outside the fillet.
    """
    tl, tr = math.radians(left_deg), math.radians(right_deg)
    dx = np.asarray(x, dtype=float) - apex_x
    h = np.where(dx < 0, apex_h + dx * math.tan(tl) + fillet / math.cos(tl),
                 apex_h - dx * math.tan(tr) + fillet / math.cos(tr))
    arc = (dx >= -fillet * math.sin(tl)) & (dx <= fillet * math.sin(tr))
    return np.where(arc, apex_h + np.sqrt(np.clip(fillet**2 - dx**2, 0.0, None)), h)


def pile_mask(shape, left_deg, right_deg, base_rows=40, foot=True, top_fraction=0.72):
    """Boolean (H, W) mask of a pile standing ``base_rows`` above the image bottom.

    The sharp apex lies at ``top_fraction`` of the image height; a fillet of 30 px rounds it.
    """
    n_rows, n_cols = shape
    x = np.arange(n_cols, dtype=float)
    h = pile_profile(x, n_cols / 2, top_fraction * n_rows - base_rows, left_deg, right_deg, 30.0)
    if foot:  # a concave foot, lower than the toe window (6 % of the image height)
        h = np.maximum(h, 0.06 * n_rows * np.exp(-np.abs(x - n_cols / 2) / 60.0))
    z = (n_rows - np.arange(n_rows) - 0.5)[:, None] - base_rows
    return (z >= 0) & (z < h[None, :])


def cone_image(left_deg, right_deg, *, dark=True, rgb=False, seed=0, shape=(400, 640)):
    """A textured, noisy pile image; gray (H, W) or RGB (H, W, 3) floats in [0, 1]."""
    rng = np.random.default_rng(seed)
    inside = pile_mask(shape, left_deg, right_deg)
    texture = 3.0 * ndimage.gaussian_filter(rng.normal(size=shape), 2.0)
    img = np.where(inside, 0.3 + 0.08 * texture, 0.8 + 0.03 * texture)
    img = np.clip(img + rng.normal(0.0, 0.05, shape), 0.0, 1.0)
    if not dark:
        img = 1.0 - img
    if rgb:
        img = np.stack([img, 0.9 * img, 0.6 * img], axis=-1)
    return img


def photo_like_image(left_deg, right_deg, seed=1, shape=(480, 800)):
    """uint8 RGB "photo": straw pieces with side lighting on a graded backdrop and a table.

    The pile is drawn as a dark fill covered by a few thousand short straw strokes of varied
    colour (which roughen its outline), lit from the left; the backdrop darkens towards the
    bottom and the corners; a dark table top, as dark as the pile, fills the bottom rows, so
    the pile and the table are one region and the toes stand on the table inside the frame.
    """
    from skimage import draw

    rng = np.random.default_rng(seed)
    n_rows, n_cols = shape
    table_rows = 60
    rows, cols = np.mgrid[0:n_rows, 0:n_cols]
    backdrop = 0.92 - 0.18 * rows / n_rows - 0.08 * ((cols - n_cols / 2) / n_cols) ** 2
    img = np.repeat(backdrop[..., None], 3, axis=2) * np.array([0.95, 0.97, 1.0])
    img[n_rows - table_rows:] = np.array([0.30, 0.27, 0.25])  # table top
    inside = pile_mask(shape, left_deg, right_deg, base_rows=table_rows, foot=False,
                       top_fraction=0.6)
    shade = 1.1 - 0.35 * cols / n_cols  # light from the left
    straw = np.array([0.62, 0.50, 0.25])
    img[inside] = (straw * 0.8)[None, :] * shade[inside][:, None]
    ys, xs = np.nonzero(inside)
    pick = rng.integers(0, ys.size, 5000)
    for y0, x0 in zip(ys[pick], xs[pick]):
        length, ang = rng.uniform(6, 16), rng.uniform(0, np.pi)
        y1 = int(np.clip(y0 + length * np.sin(ang), 0, n_rows - 1))
        x1 = int(np.clip(x0 + length * np.cos(ang), 0, n_cols - 1))
        rr, cc = draw.line(int(y0), int(x0), y1, x1)
        img[rr, cc] = straw * rng.uniform(0.6, 1.2) * shade[rr, cc][:, None]
    img += rng.normal(0.0, 0.02, img.shape)
    return (np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)


def sphere_cone(angle_deg, *, base_radius_m=0.05, mean_radius_m=1e-3, n=12000, seed=0):
    """Random spheres whose centres fill a cone of ``angle_deg`` standing on z = 0.

    Centres uniform in the cone (rejection sampling), radii uniform in +-20 % of the mean,
    each sphere lifted by its radius so it rests on the base.  The envelope of the sphere
    tops is the cone shifted up, so its flank angle is ``angle_deg``.
    """
    rng = np.random.default_rng(seed)
    t = math.tan(math.radians(angle_deg))
    height = base_radius_m * t
    parts, have = [], 0
    while have < n:
        p = rng.uniform([-base_radius_m, -base_radius_m, 0.0],
                        [base_radius_m, base_radius_m, height], size=(4 * n, 3))
        p = p[p[:, 2] <= height - np.hypot(p[:, 0], p[:, 1]) * t]
        parts.append(p)
        have += len(p)
    centres = np.concatenate(parts)[:n]
    radii = rng.uniform(0.8, 1.2, n) * mean_radius_m
    centres[:, 2] += radii
    return centres, radii


# --------------------------------------------------------------------------------------------
# the image method on synthetic images of known angle
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dark", [True, False], ids=["dark-pile", "light-pile"])
@pytest.mark.parametrize("rgb", [False, True], ids=["gray", "rgb"])
def test_image_recovers_cone_angle(dark, rgb):
    # reference: the exact outline drawn by pile_profile (35 deg flanks)
    res = angle_from_image(cone_image(35.0, 35.0, dark=dark, rgb=rgb))
    assert isinstance(res, ImageReposeResult)
    assert res.pile == ("dark" if dark else "light")
    assert res.left_deg == pytest.approx(35.0, abs=0.5)
    assert res.right_deg == pytest.approx(35.0, abs=0.5)
    assert res.angle_deg == pytest.approx(35.0, abs=0.5)
    assert res.size_px == (400, 640)
    # the rounded top and the concave foot are outside the fit windows
    assert res.left.window[1] < res.apex_x_px - 30 * math.sin(math.radians(35))
    assert res.left.r_squared > 0.999


@pytest.mark.parametrize("left_deg, right_deg", [(30.0, 40.0), (45.0, 25.0)])
def test_image_asymmetric_pile(left_deg, right_deg):
    res = angle_from_image(cone_image(left_deg, right_deg, seed=3))
    assert res.left_deg == pytest.approx(left_deg, abs=0.5)
    assert res.right_deg == pytest.approx(right_deg, abs=0.5)
    assert res.angle_deg == pytest.approx(0.5 * (left_deg + right_deg), abs=0.5)
    assert res.left.slope > 0 > res.right.slope  # heights rise to the apex, then fall


def test_image_explicit_polarity_and_pixel_aspect():
    img = cone_image(35.0, 35.0)
    assert angle_from_image(img, pile="dark").angle_deg == pytest.approx(35.0, abs=0.5)
    # pixels twice as tall as wide: the same picture shows a steeper pile
    res = angle_from_image(img, pixel_aspect=2.0)
    expected = math.degrees(math.atan(2.0 * math.tan(math.radians(35.0))))
    assert res.angle_deg == pytest.approx(expected, abs=0.5)


def test_image_plot_on_axes():
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    res = angle_from_image(cone_image(35.0, 35.0), plot=ax)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(f"{res.left_deg:.2f}" in t for t in labels)
    assert any(f"{res.right_deg:.2f}" in t for t in labels)


# --------------------------------------------------------------------------------------------
# positions, and the image method on a rendered view of the same pile
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sphere_pile():
    return sphere_cone(35.0, seed=0)


def test_positions_recover_cone_angle(sphere_pile):
    centres, radii = sphere_pile
    res = angle_from_positions(centres, radii)
    assert isinstance(res, ReposeResult)
    # reference: the cone the centres were drawn in (35 deg); tolerance covers the sampling
    # noise of a loose random pile (directional std about 1 deg at this density)
    assert res.angle_deg == pytest.approx(35.0, abs=1.5)
    assert set(res.directional_deg) == {0.0, 90.0, 180.0, 270.0}
    for d, a in res.directional_deg.items():
        assert a == pytest.approx(35.0, abs=3.0)
        prof = res.profiles[d]
        assert prof.distance_m.shape == prof.height_m.shape
        assert prof.fit.angle_deg == a and prof.fit.slope < 0
    assert res.base_centre_m == pytest.approx((0.0, 0.0), abs=2e-3)
    assert res.apex_height_m == pytest.approx(0.05 * math.tan(math.radians(35.0)), rel=0.1)


def test_positions_options(sphere_pile):
    centres, radii = sphere_pile
    shifted = centres + [0.2, -0.1, 0.5]
    res = angle_from_positions(shifted, radii, base_centre_m=(0.2, -0.1), base_z_m=0.5,
                               directions_deg=(45.0, 225.0), bin_width_m=3e-3)
    assert list(res.directional_deg) == [45.0, 225.0]
    assert res.angle_deg == pytest.approx(35.0, abs=1.5)
    assert res.bin_width_m == 3e-3
    # spheres that fell off the disc (centre below the base) are ignored ...
    t = np.linspace(0.06, 0.09, 50)
    fallen = np.column_stack([0.2 + t / math.sqrt(2), -0.1 + t / math.sqrt(2), np.full(50, 0.49)])
    kw = dict(base_z_m=0.5, directions_deg=(45.0, 225.0), bin_width_m=3e-3)
    res2 = angle_from_positions(np.vstack([shifted, fallen]),
                                np.concatenate([radii, np.full(50, 1e-3)]),
                                base_centre_m=(0.2, -0.1), **kw)
    assert res2.profiles[45.0].distance_m.max() < 0.052
    assert res2.angle_deg == pytest.approx(res.angle_deg, abs=1e-12)
    # ... and so are spheres beyond base_radius_m
    lying = fallen + [0.0, 0.0, 0.011]
    res3 = angle_from_positions(np.vstack([shifted, lying]),
                                np.concatenate([radii, np.full(50, 1e-3)]),
                                base_centre_m=(0.2, -0.1), base_radius_m=0.05, **kw)
    assert res3.profiles[45.0].distance_m.max() < 0.052


def _pile_30_towards_x():
    """A pile whose flank falls at 30 deg towards +x and at 40 deg in every other direction:
    centres below h - sqrt((k x)^2 + y^2) tan(40 deg), k = tan 30 / tan 40 for x > 0."""
    rng = np.random.default_rng(2)
    t40 = math.tan(math.radians(40.0))
    k = math.tan(math.radians(30.0)) / t40
    h = 0.04 * t40
    p = rng.uniform([-0.04, -0.04, 0.0], [0.04 / k, 0.04, h], size=(60000, 3))
    xs = np.where(p[:, 0] > 0, k * p[:, 0], p[:, 0])
    p = p[p[:, 2] <= h - np.hypot(xs, p[:, 1]) * t40][:12000]
    return p


def test_positions_direction_convention():
    p = _pile_30_towards_x()
    r = np.full(len(p), 0.8e-3)
    res = angle_from_positions(p, r, base_centre_m=(0.0, 0.0))
    assert res.directional_deg[0.0] == pytest.approx(30.0, abs=2.0)
    for d in (90.0, 180.0, 270.0):
        assert res.directional_deg[d] == pytest.approx(40.0, abs=2.0)
    assert res.std_deg > 3.0


def test_rendered_view_agrees_with_positions(sphere_pile):
    centres, radii = sphere_pile
    by_positions = angle_from_positions(centres, radii).angle_deg
    views = []
    for view_deg, pile in ((0.0, "dark"), (90.0, "light")):
        img, extent = render_side_view(centres, radii, view_direction_deg=view_deg,
                                       pixel_size_m=0.25e-3, pile=pile)
        left, right, bottom, top = extent
        assert img.shape == (round((top - bottom) / 0.25e-3), round((right - left) / 0.25e-3))
        assert right - left == pytest.approx(0.1 + 16 * 0.25e-3, abs=3e-3)  # base + margins
        res = angle_from_image(img)
        assert res.pile == pile
        views.append(res.angle_deg)
    # the two perpendicular views see the same four flanks as the four directions
    assert np.mean(views) == pytest.approx(by_positions, abs=1.5)
    assert np.mean(views) == pytest.approx(35.0, abs=1.5)


def test_silhouettes_recover_cone_angle_and_match_the_image(sphere_pile):
    centres, radii = sphere_pile
    res = angle_from_silhouettes(centres, radii)
    # reference: the 35 deg cone the centres were drawn in; same tolerance as the slabs
    assert res.angle_deg == pytest.approx(35.0, abs=1.5)
    assert set(res.directional_deg) == {0.0, 90.0, 180.0, 270.0}
    assert res.bin_width_m == pytest.approx(0.1 * radii.mean())  # the documented default step
    for prof in res.profiles.values():
        assert prof.fit.slope < 0 and prof.distance_m.min() >= 0.0
    # the image of the same view measures the same silhouette: flank by flank
    for view in (0.0, 90.0):
        img, _ = render_side_view(centres, radii, view_direction_deg=view, pixel_size_m=0.25e-3)
        im = angle_from_image(img)
        assert im.left_deg == pytest.approx(res.directional_deg[(view + 90.0) % 360.0], abs=1.0)
        assert im.right_deg == pytest.approx(res.directional_deg[(view - 90.0) % 360.0], abs=1.0)


def test_silhouettes_face_the_right_directions():
    p = _pile_30_towards_x()  # 30 deg towards +x, 40 deg elsewhere
    res = angle_from_silhouettes(p, np.full(len(p), 0.8e-3), view_directions_deg=(90.0,))
    assert set(res.directional_deg) == {0.0, 180.0}
    assert res.directional_deg[0.0] == pytest.approx(30.0, abs=2.0)
    assert res.directional_deg[180.0] == pytest.approx(40.0, abs=2.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"view_directions_deg": ()}, "view_directions_deg"),
    ({"bin_width_m": 0.0}, "bin_width_m"),
    ({"base_z_m": 1.0}, "spheres lie on the base"),
    ({"base_centre_m": "x", "base_radius_m": 0.05}, "base_centre_m"),
])
def test_silhouettes_bad_input(sphere_pile, kwargs, match):
    centres, radii = sphere_pile
    with pytest.raises((ConfigError, DataError), match=match):
        angle_from_silhouettes(centres, radii, **kwargs)


def test_render_side_view_geometry():
    # a 1 mm sphere at y = +10 mm and a 0.5 mm one at y = -10 mm, seen along +x: +y is on
    # the left of the picture; the image's bottom edge is the lowest sphere bottom
    px = 0.05e-3
    img, (left, right, bottom, top) = render_side_view(
        [[0.0, 0.01, 0.001], [0.0, -0.01, 0.0005]], [1e-3, 0.5e-3], pixel_size_m=px,
        margin_px=0, pile="light")
    assert (left, bottom, top) == pytest.approx((-0.011, 0.0, 0.002), abs=1e-9)
    assert right == pytest.approx(0.0105, abs=px)
    assert img.shape == (round(0.002 / px), round((right - left) / px))
    half = img.shape[1] // 2
    assert img[:, :half].sum() * px**2 == pytest.approx(math.pi * 1e-6, rel=0.02)
    assert img[:, half:].sum() * px**2 == pytest.approx(math.pi * 0.25e-6, rel=0.02)
    # seen along +y the same spheres overlap in one column band
    img_y, ext_y = render_side_view([[0.0, 0.01, 0.001], [0.0, -0.01, 0.0005]],
                                    [1e-3, 0.5e-3], view_direction_deg=90.0, pixel_size_m=px)
    assert ext_y[1] - ext_y[0] == pytest.approx(0.002 + 16 * px, abs=px)
    assert set(np.unique(img_y)) == {0.0, 1.0} and img_y[-1].min() == 0.0  # dark pile


def test_slope_from_positions():
    # reference: spheres filling a 30 deg slope that falls along -y from a flat top (50 mm)
    # at the back wall y = 0 to the floor at y = -0.15 m, plus spheres spread on the floor
    rng = np.random.default_rng(5)
    t = math.tan(math.radians(30.0))
    p = rng.uniform([0.0, -0.15, 0.0], [0.04, 0.0, 0.06], size=(40000, 3))
    p = p[p[:, 2] <= np.minimum(0.05, (p[:, 1] + 0.15) * t)]  # rises towards y = 0
    floor = np.column_stack([rng.uniform(0, 0.04, 300), rng.uniform(-0.25, -0.15, 300),
                             np.zeros(300)])
    c = np.vstack([p, floor])
    r = np.full(len(c), 1e-3)
    c[:, 2] += r
    res = angle_from_positions_slope(c, r, flow_direction=(0.0, -1.0))
    assert res.angle_deg == pytest.approx(30.0, abs=1.5)
    assert res.flow_direction == pytest.approx((0.0, -1.0, 0.0))
    assert res.profile.fit.slope < 0  # falls along the flow direction
    res2 = angle_from_positions_slope(c, r, flow_direction=(0.0, -1.0, 0.0),
                                      lateral_range_m=(0.01, 0.03))
    assert res2.angle_deg == pytest.approx(30.0, abs=2.0)


# --------------------------------------------------------------------------------------------
# many views round the pile: standard deviation, standard error, and the cone check
# --------------------------------------------------------------------------------------------
def elliptic_cone(ax_deg, ay_deg, *, half_x_m=0.05, n=15000, mean_radius_m=1e-3, seed=0):
    """Random spheres filling ``z <= H - sqrt((kx x)^2 + (ky y)^2)``, kx = tan(ax), ky = tan(ay).

    Its silhouette seen with the image's horizontal along e = (cos f, sin f) has straight
    flanks of slope ``1 / |M^-1 e|`` with M = diag(kx, ky) (the lowest point of the cone
    surface over the line e . p = u is at |M p| = |u| / |M^-1 e|), so the flank facing f has
    ``tan(angle) = 1 / sqrt(cos^2 f / kx^2 + sin^2 f / ky^2)``.  Each sphere is lifted by
    its radius, as in sphere_cone.
    """
    rng = np.random.default_rng(seed)
    kx, ky = math.tan(math.radians(ax_deg)), math.tan(math.radians(ay_deg))
    h = half_x_m * kx
    parts, have = [], 0
    while have < n:
        p = rng.uniform([-h / kx, -h / ky, 0.0], [h / kx, h / ky, h], size=(4 * n, 3))
        p = p[p[:, 2] <= h - np.hypot(kx * p[:, 0], ky * p[:, 1])]
        parts.append(p)
        have += len(p)
    centres = np.concatenate(parts)[:n]
    radii = rng.uniform(0.8, 1.2, n) * mean_radius_m
    centres[:, 2] += radii
    return centres, radii, kx, ky


def truncated_cone(angle_deg, top_radius_m, *, base_radius_m=0.05, n=12000, mean_radius_m=1e-3, seed=3):
    """Random spheres filling a cone of ``angle_deg`` cut flat at the height where its radius is
    ``top_radius_m`` (a "mesa"), each lifted by its radius."""
    rng = np.random.default_rng(seed)
    t = math.tan(math.radians(angle_deg))
    h = (base_radius_m - top_radius_m) * t
    parts, have = [], 0
    while have < n:
        p = rng.uniform([-base_radius_m, -base_radius_m, 0.0], [base_radius_m, base_radius_m, h],
                        size=(4 * n, 3))
        p = p[p[:, 2] <= (base_radius_m - np.hypot(p[:, 0], p[:, 1])) * t]
        parts.append(p)
        have += len(p)
    centres = np.concatenate(parts)[:n]
    radii = rng.uniform(0.8, 1.2, n) * mean_radius_m
    centres[:, 2] += radii
    return centres, radii


def test_views_give_two_flanks_per_view_and_a_standard_error(sphere_pile):
    centres, radii = sphere_pile
    res = angle_from_views(centres, radii, n_views=8)
    # 8 views at k x 22.5 deg: 16 flanks facing every multiple of 22.5 deg
    assert res.n_flanks == 16 == len(res.profiles)
    assert sorted(res.directional_deg) == pytest.approx([k * 22.5 for k in range(16)])
    # reference: the 35 deg cone the centres were drawn in, as for the two views
    assert res.angle_deg == pytest.approx(35.0, abs=1.5)
    assert res.std_deg == pytest.approx(np.std(list(res.directional_deg.values()), ddof=1))
    assert math.isfinite(res.se_deg) and res.se_deg > 0.0
    assert 1.0 <= res.n_effective <= 16.0
    assert res.se_deg == pytest.approx(res.std_deg / math.sqrt(res.n_effective))
    # correlated flanks never make the error smaller than for independent ones
    assert res.se_deg >= res.std_deg / math.sqrt(16) - 1e-12
    # an odd number of views: the flanks face 90 + j x 60 deg
    odd = angle_from_views(centres, radii, n_views=3)
    assert odd.n_flanks == 6
    assert sorted(odd.directional_deg) == pytest.approx(sorted((90.0 + j * 60.0) % 360.0 for j in range(6)))
    # two views are the two perpendicular views of angle_from_silhouettes
    two = angle_from_views(centres, radii, n_views=2)
    assert two.directional_deg == angle_from_silhouettes(centres, radii).directional_deg


def test_views_sd_and_correlation_on_an_elliptic_cone():
    centres, radii, kx, ky = elliptic_cone(30.0, 40.0)
    res = angle_from_views(centres, radii, n_views=8)
    # reference: the closed-form flank angle of the elliptic cone (see elliptic_cone)
    expected = {f: math.degrees(math.atan(1.0 / math.sqrt(math.cos(math.radians(f)) ** 2 / kx**2
                                                           + math.sin(math.radians(f)) ** 2 / ky**2)))
                for f in res.directional_deg}
    for f, a in res.directional_deg.items():
        assert a == pytest.approx(expected[f], abs=1.5)  # sampling noise of a loose random pile
    exp = np.array(list(expected.values()))
    # the flanks range from 30 to 40 deg: their SD is the closed-form 3.62 deg; the random
    # spheres add about 0.5 deg of noise per flank, which adds in quadrature (< 0.05 deg)
    assert exp.std(ddof=1) == pytest.approx(3.62, abs=0.01)
    assert res.std_deg == pytest.approx(exp.std(ddof=1), abs=0.3)
    assert res.angle_deg == pytest.approx(exp.mean(), abs=0.75)
    # the angle varies nearly as a0 + a2 cos(2 f): its circular autocorrelation at a lag of k
    # flanks (22.5 deg) is cos(45 k deg), positive at lag 1 (0.707) and zero at lag 2, so
    # n_eff = 16 / (1 + 2 cos 45 deg) = 6.63 and the standard error is SD / sqrt(6.63)
    assert res.n_effective == pytest.approx(16 / (1 + math.sqrt(2)), abs=0.6)
    assert res.se_deg > 1.4 * res.std_deg / math.sqrt(16)


@pytest.mark.parametrize("n_views", [0, 181, 2.5, True, "8"])
def test_views_bad_n_views(sphere_pile, n_views):
    centres, radii = sphere_pile
    with pytest.raises(ConfigError, match=r"'n_views' parameter of angle_from_views must be an int in \[1, 180\]"):
        angle_from_views(centres, radii, n_views=n_views)


def test_a_cone_passes_the_cone_check(sphere_pile):
    from doe_straw.virtual.repose import MIN_APEX_RATIO, LiftingCylinderTest

    centres, radii = sphere_pile
    for method in ("views", "silhouettes", "slabs"):
        res = LiftingCylinderTest.measure_pile(centres, radii, 0.05, {"profile_method": method})
        # reference: a sharp cone reaches the apex of its own flank lines (ratio 1); the few
        # spheres near the tip of a random fill leave it a little lower
        assert res.apex_ratio == pytest.approx(1.0, abs=0.05)
        assert res.apex_ratio > MIN_APEX_RATIO
        # the cone through the flanks: apex 50 mm x tan 35 deg = 35 mm, base 100 mm, both
        # raised by the sphere envelope (about 2 radii, 2 mm)
        assert res.cone_apex_height_m == pytest.approx(0.05 * math.tan(math.radians(35.0)) + 2e-3, abs=2e-3)
        assert res.cone_base_diameter_m == pytest.approx(0.1, abs=0.01)
    require_cone(res, 0.9, test_name="lifting-cylinder")  # no error


def test_a_mesa_is_refused_with_its_numbers():
    from doe_straw.virtual.repose import LiftingCylinderTest

    # a 35 deg cone on a 50 mm radius cut flat at 20 mm radius: a plateau 40 mm across on a
    # 100 mm base, flanks still straight at 35 deg
    centres, radii = truncated_cone(35.0, 0.02)
    res = LiftingCylinderTest.measure_pile(centres, radii, 0.05, {"min_apex_ratio": 0.0})
    assert res.angle_deg == pytest.approx(35.0, abs=1.5)
    # reference: a truncated cone's top over its cone's apex is 1 - r_top / R = 0.6; the
    # sphere envelope (about 2 mm) raises both heights, +0.03
    assert res.apex_ratio == pytest.approx(0.6 + 0.03, abs=0.03)
    height_mm = f"{res.apex_height_m * 1e3:.1f} mm"
    base_mm = f"base {res.cone_base_diameter_m * 1e3:.1f} mm"
    for method in ("views", "silhouettes", "slabs"):
        with pytest.raises(DataError) as err:
            LiftingCylinderTest.measure_pile(centres, radii, 0.05, {"profile_method": method})
        msg = str(err.value)
        assert "lifting-cylinder" in msg and "not a cone" in msg and "min_apex_ratio" in msg
        assert height_mm in msg and "base " in msg and " mm across" in msg
    with pytest.raises(DataError, match=base_mm):
        LiftingCylinderTest.measure_pile(centres, radii, 0.05, {})
    # the check is an option: lowered below the ratio, the mesa is measured
    assert LiftingCylinderTest.measure_pile(centres, radii, 0.05, {"min_apex_ratio": 0.5}).angle_deg \
        == pytest.approx(res.angle_deg)


@pytest.mark.parametrize("limit", [-0.1, 1.5, "high", None])
def test_require_cone_bad_limit(sphere_pile, limit):
    res = angle_from_views(*sphere_pile, n_views=2)
    with pytest.raises(ConfigError, match="'min_apex_ratio' parameter.*in \\[0, 1\\]"):
        require_cone(res, limit, test_name="lifting-cylinder")


def test_measure_pile_refuses_bad_options(sphere_pile):
    from doe_straw.virtual.repose import LiftingCylinderTest

    with pytest.raises(ConfigError, match="n_views.*lifting-cylinder.*>= 1"):
        LiftingCylinderTest.measure_pile(*sphere_pile, 0.05, {"n_views": 0})
    with pytest.raises(ConfigError, match="profile_method.*choose one of"):
        LiftingCylinderTest.measure_pile(*sphere_pile, 0.05, {"profile_method": "photo"})


def _strip_slope(angles_deg, *, width_m=0.04, length_m=0.1, n_per_strip=12000, seed=7):
    """Spheres filling a ramp ``z <= (length - x) tan(a_k)`` in strip k of equal width across y."""
    rng = np.random.default_rng(seed)
    k = len(angles_deg)
    parts = []
    for j, a in enumerate(angles_deg):
        t = math.tan(math.radians(a))
        y0 = -width_m / 2 + j * width_m / k
        p = rng.uniform([0.0, y0, 0.0], [length_m, y0 + width_m / k, length_m * t], size=(8 * n_per_strip, 3))
        parts.append(p[p[:, 2] <= (length_m - p[:, 0]) * t][:n_per_strip])
    c = np.concatenate(parts)
    r = np.full(len(c), 1e-3)
    c[:, 2] += r
    return c, r


def test_slope_strips_recover_each_strip_and_their_spread():
    angles = [26.0, 30.0, 34.0, 38.0]
    c, r = _strip_slope(angles)
    res = angle_from_slope_strips(c, r, lateral_range_m=(-0.02, 0.02), n_strips=4)
    assert res.n_strips == 4 and len(res.strip_deg) == 4
    assert res.lateral_edges_m == pytest.approx([-0.02, -0.01, 0.0, 0.01, 0.02])
    # reference: the ramp angles the strips were drawn with (closed-form geometry)
    for got, want in zip(res.strip_deg, angles):
        assert got == pytest.approx(want, abs=1.5)
    assert res.angle_deg == pytest.approx(np.mean(angles), abs=1.0)
    # SD of 26, 30, 34, 38 deg: 4 sqrt(5/3) = 5.16 deg
    assert res.std_deg == pytest.approx(4.0 * math.sqrt(5.0 / 3.0), abs=0.8)
    assert res.se_deg == pytest.approx(res.std_deg / 2.0)
    one = angle_from_slope_strips(c, r, lateral_range_m=(-0.02, 0.02), n_strips=1)
    assert one.n_strips == 1 and math.isnan(one.std_deg) and math.isnan(one.se_deg)
    # a strip beyond the material names itself: strips 55 mm wide from -20 mm, the second empty
    with pytest.raises(DataError, match=r"Strip 2 of 4 \(lateral coordinate 35 to 90 mm\)"):
        angle_from_slope_strips(c, r, lateral_range_m=(-0.02, 0.2), n_strips=4)
    with pytest.raises(ConfigError, match="'n_strips' parameter.*int >= 1. Got 0"):
        angle_from_slope_strips(c, r, lateral_range_m=(-0.02, 0.02), n_strips=0)
    with pytest.raises(ConfigError, match="'lateral_range_m' parameter"):
        angle_from_slope_strips(c, r, lateral_range_m=(0.02, -0.02))


# --------------------------------------------------------------------------------------------
# a photo-like image through the CLI
# --------------------------------------------------------------------------------------------
def _args(image, *extra):
    parser = argparse.ArgumentParser()
    cli_aor.register(parser.add_subparsers())
    return parser.parse_args(["aor", str(image), *extra])


@pytest.fixture(scope="module")
def photo_png(tmp_path_factory):
    from skimage import io

    path = tmp_path_factory.mktemp("aor") / "pile.png"
    io.imsave(path, photo_like_image(38.0, 33.0), check_contrast=False)
    return path


def test_cli_json_and_plot(photo_png, tmp_path, capsys):
    out_png = tmp_path / "fit.png"
    args = _args(photo_png, "--json", "--plot", str(out_png))
    assert args.func(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"angle_deg", "left_deg", "right_deg", "image", "size_px"} <= set(data)
    assert data["image"] == str(photo_png)
    assert data["size_px"] == [480, 800]
    # reference: the outline the strokes were drawn around; the strokes roughen it by a few px
    assert data["left_deg"] == pytest.approx(38.0, abs=1.0)
    assert data["right_deg"] == pytest.approx(33.0, abs=1.0)
    assert data["angle_deg"] == pytest.approx(35.5, abs=1.0)
    assert out_png.is_file() and out_png.stat().st_size > 10_000


def test_cli_text_line(photo_png, capsys):
    args = _args(photo_png, "--pile", "dark")
    assert args.func(args) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("angle of repose ") and "left" in line and "right" in line
    assert str(photo_png) in line


# --------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------
def test_cli_missing_and_unreadable_image(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(DataError, match="nope.png"):
        args = _args(missing, "--json")
        args.func(args)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"this is not a png")
    with pytest.raises(DataError, match="junk.png"):
        args = _args(junk)
        args.func(args)


@pytest.mark.parametrize("image, match", [
    (np.zeros((10, 10)), "16 x 16"),
    (np.zeros((40, 40, 2)), "shape"),
    (np.full((40, 40), 0.5), "uniform"),
    (np.full((40, 40), np.nan), "NaN"),
    ("not an array".split(), "numeric"),
])
def test_image_bad_arrays(image, match):
    with pytest.raises(DataError, match=match):
        angle_from_image(image)


def test_image_one_flank_only():
    img = cone_image(35.0, 35.0)[:, :330]  # cut just right of the apex
    with pytest.raises(DataError, match="right flank"):
        angle_from_image(img)


@pytest.mark.parametrize("kwargs, match", [
    ({"pile": "grey"}, "'pile'"),
    ({"exclude_top_fraction": 1.0}, "exclude_top_fraction"),
    ({"exclude_toe_fraction": -0.1}, "exclude_toe_fraction"),
    ({"exclude_top_fraction": 0.5, "exclude_toe_fraction": 0.5}, "at most 0.9"),
    ({"pixel_aspect": 0.0}, "pixel_aspect"),
    ({"plot": 3}, "'plot'"),
])
def test_image_bad_options(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        angle_from_image(cone_image(35.0, 35.0), **kwargs)


def test_image_plot_unwritable(tmp_path):
    with pytest.raises(ConfigError, match="cannot write"):
        angle_from_image(cone_image(35.0, 35.0), plot=tmp_path / "no" / "such" / "dir.png")


def test_positions_bad_input(sphere_pile):
    c, r = sphere_pile
    with pytest.raises(DataError, match=r"shape \(S, 3\)"):
        angle_from_positions(c[:, :2], r)
    with pytest.raises(DataError, match="radii_m"):
        angle_from_positions(c, r[:-1])
    with pytest.raises(DataError, match="positive"):
        angle_from_positions(c, -r)
    bad = c.copy()
    bad[7, 1] = np.nan
    with pytest.raises(DataError, match="Row 7"):
        angle_from_positions(bad, r)
    with pytest.raises(ConfigError, match="directions_deg"):
        angle_from_positions(c, r, directions_deg=())
    with pytest.raises(ConfigError, match="base_centre_m"):
        angle_from_positions(c, r, base_centre_m=(0.0,))
    with pytest.raises(ConfigError, match="bin_width_m"):
        angle_from_positions(c, r, bin_width_m=0.0)
    with pytest.raises(DataError, match="direction 0 deg"):
        angle_from_positions(c, r, base_centre_m=(1.0, 0.0))  # the slab misses the pile
    with pytest.raises(ConfigError, match="flow_direction"):
        angle_from_positions_slope(c, r, flow_direction=(1.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match="pixel_size_m"):
        render_side_view(c, r, pixel_size_m=5e-3)
    with pytest.raises(ConfigError, match="'pile'"):
        render_side_view(c, r, pile="auto")
