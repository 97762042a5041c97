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
    render_side_view,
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
