"""The angle of repose read from rendered photos against the same pile read from its sphere
positions (docs/validation.md sections 4.3 and 4.4).

Runs the lifting-cylinder piles of those sections on the built-in engine (one thread, seed 1,
cone check off: the small piles are domed and are read as they are), renders two perpendicular
side views of each at 0.25 mm pixels (``render_side_view``) and reads them as photos
(``angle_from_image``, the mean of the four flanks); reads the same final positions by the
two-view silhouettes at their default step (a tenth of the sphere radius) and at a quarter
of the radius (the earlier default), by slab sections, and by the default 8 views.

    python examples/image_check.py [--full] [--json]

``--full`` adds the study's full-size pile (1 000 five-sphere straws, 100 x 65 mm tube, lift
0.05 m/s; about 1.5 min more).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SMALL = {"n_straws": 250, "n_spheres": 3, "tube_inner_diameter_mm": 60.0, "tube_height_mm": 35.0,
         "lift_speed_m_s": 0.1, "fill_max_s": 0.4, "settle_max_s": 0.4}
MEDIUM = {"n_straws": 400, "n_spheres": 3, "tube_inner_diameter_mm": 80.0, "tube_height_mm": 40.0,
          "lift_speed_m_s": 0.1, "fill_max_s": 0.4, "settle_max_s": 0.4}
FULL = {"lift_speed_m_s": 0.05}

# label, options, straw-straw mu_s, mu_r, slab bin (mm; 0 = one sphere diameter)
PILES = [
    ("400 x 3-sphere straws, 80 mm disc", MEDIUM, 0.2, 0.02, 2.5),
    ("400 x 3-sphere straws, 80 mm disc", MEDIUM, 0.45, 0.08, 2.5),
    ("250 x 3-sphere straws, 60 mm disc", SMALL, 0.2, 0.07, 3.0),
    ("250 x 3-sphere straws, 60 mm disc", SMALL, 0.6, 0.07, 3.0),
    ("250 x 3-sphere straws, 60 mm disc", SMALL, 0.4, 0.02, 3.0),
    ("250 x 3-sphere straws, 60 mm disc", SMALL, 0.4, 0.15, 3.0),
]
FULL_PILE = ("1000 x 5-sphere straws, 100 mm disc, lift 0.05 m/s", FULL, 0.4, 0.07, 0.0)


def _read(fn, *args, **kw):
    from doe_straw.errors import DoeStrawError

    try:
        return float(fn(*args, **kw).angle_deg)
    except DoeStrawError:   # an estimator that cannot read a pile leaves a gap in the table
        return float("nan")


def one(label, opts, mu_s, mu_r, slab_bin_mm) -> dict:
    from backends.numba_engine import NumbaBackend
    from doe_straw.aor import (angle_from_image, angle_from_positions, angle_from_silhouettes, angle_from_views,
                               render_side_view)
    from doe_straw.virtual import get_test

    params = {"straw-straw.static_friction": mu_s, "straw-straw.rolling_friction": mu_r}
    t0 = time.perf_counter()
    out = get_test("lifting-cylinder").run(NumbaBackend(threads=1), params=params,
                                           options={**opts, "seed": 1, "min_apex_ratio": 0.0}, progress=False)
    wall = time.perf_counter() - t0
    c, r, _ = out.result.sphere_positions_m(out.scene.templates)
    R = out.scene.meta["base_radius_m"]
    c, r = get_test("lifting-cylinder").on_disc(c, r, R)   # the spheres the test's analysis reads
    flanks = []
    for view in (0.0, 90.0):   # two perpendicular photos
        image, _ = render_side_view(c, r, view_direction_deg=view, pixel_size_m=0.25e-3, base_z_m=0.0)
        res = angle_from_image(image)
        flanks += [res.left_deg, res.right_deg]
    r_mean = float(np.mean(r))
    row = {"pile": label, "mu_s": mu_s, "mu_r": mu_r, "wall_s": wall,
           "image_deg": float(np.mean(flanks)),
           "silhouettes_deg": _read(angle_from_silhouettes, c, r, base_z_m=0.0),
           "silhouettes_coarse_deg": _read(angle_from_silhouettes, c, r, base_z_m=0.0, bin_width_m=0.25 * r_mean),
           "slabs_deg": _read(angle_from_positions, c, r, base_centre_m=(0.0, 0.0), base_z_m=0.0, base_radius_m=R,
                              bin_width_m=slab_bin_mm * 1e-3 or None),
           "slab_bin_mm": slab_bin_mm or 2e3 * r_mean,
           "views_deg": _read(angle_from_views, c, r, n_views=8, base_z_m=0.0)}
    row["difference_deg"] = row["silhouettes_deg"] - row["image_deg"]
    row["coarse_difference_deg"] = row["silhouettes_coarse_deg"] - row["image_deg"]
    print(f"{label}, mu_s {mu_s}, mu_r {mu_r}: image {row['image_deg']:.2f}, silhouettes "
          f"{row['silhouettes_deg']:.2f} deg ({wall:.0f} s)", file=sys.stderr, flush=True)
    return row


def markdown(rows) -> str:
    lines = ["| pile | mu_s | mu_r | silhouettes (0.275 mm) | image | difference | silhouettes at 0.69 mm "
             "(difference) | slabs (bins) | 8 views |", "|" + "---|" * 9]
    for w in rows:
        lines.append(f"| {w['pile']} | {w['mu_s']} | {w['mu_r']} | {w['silhouettes_deg']:.2f} deg | "
                     f"{w['image_deg']:.2f} deg | {w['difference_deg']:+.2f} deg | {w['silhouettes_coarse_deg']:.2f} "
                     f"deg ({w['coarse_difference_deg']:+.2f}) | {w['slabs_deg']:.2f} ({w['slab_bin_mm']:g} mm) | "
                     f"{w['views_deg']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="add the full-size pile")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = [one(*p) for p in PILES + ([FULL_PILE] if a.full else [])]
    print(json.dumps(rows, indent=1) if a.json else markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
