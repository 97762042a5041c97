"""``doe-straw aor IMAGE``: the angle of repose measured on a side image of a pile.

Prints one line with the angles, or with ``--json`` an object with the keys ``image`` (the
path), ``size_px`` (``[rows, columns]``), ``pile`` (the polarity used), ``angle_deg`` (mean
of the two flanks), ``left_deg`` and ``right_deg``.  ``--plot OUT.png`` writes a figure of
the image, the pile boundary and the fitted flank lines.  The method is
:func:`doe_straw.aor.angle_from_image`.
"""

from __future__ import annotations

import argparse
import json

from doe_straw.errors import ConfigError


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def register(subparsers) -> None:
    """Add the ``aor`` subcommand to ``subparsers`` (an argparse subparsers action)."""
    p = subparsers.add_parser(
        "aor",
        help="measure the angle of repose on a side image of a pile",
        description="Measure the angle of repose on a side image (photo or render) of a pile: "
        "grayscale, Otsu threshold, largest region, fill holes, upper boundary, a "
        "least-squares line on each flank leaving out the rounded top and the toe.",
    )
    p.add_argument("image", metavar="IMAGE", help="image file (PNG, JPEG, TIFF, ...)")
    p.add_argument("--json", action="store_true",
                   help="print JSON: image, size_px [rows, columns], pile, angle_deg, "
                        "left_deg, right_deg")
    p.add_argument("--plot", metavar="OUT.png", default=None,
                   help="write a figure of the image, the boundary and the fitted lines")
    p.add_argument("--pile", choices=["auto", "dark", "light"], default="auto",
                   help="pile darker or lighter than the background (default auto)")
    p.add_argument("--exclude-top", type=_fraction, default=0.2, metavar="F",
                   help="fraction of the pile height left out at the rounded top (default 0.2)")
    p.add_argument("--exclude-toe", type=_fraction, default=0.15, metavar="F",
                   help="fraction of the pile height left out at the toe (default 0.15)")
    p.add_argument("--pixel-aspect", type=_positive, default=1.0, metavar="A",
                   help="pixel height / pixel width (default 1, square pixels)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Measure the image named by ``args.image``; print the result; return 0.

    Raises DataError for a missing or unreadable image (naming the path) or an image in which
    no pile with two measurable flanks is found, ConfigError for a figure that cannot be
    written.
    """
    from doe_straw.aor import angle_from_image  # imported here: keeps `doe-straw --help` fast

    if args.plot is not None and args.plot == args.image:
        raise ConfigError(
            f"The --plot file must differ from the IMAGE; both are {args.image!r}."
        )
    res = angle_from_image(
        args.image,
        pile=args.pile,
        exclude_top_fraction=args.exclude_top,
        exclude_toe_fraction=args.exclude_toe,
        pixel_aspect=args.pixel_aspect,
        plot=args.plot,
    )
    if args.json:
        out = {"image": args.image, **res.to_dict()}
        out.pop("threshold", None)
        if args.plot is not None:
            out["plot"] = args.plot
        print(json.dumps(out))
    else:
        print(f"angle of repose {res.angle_deg:.2f} deg (left {res.left_deg:.2f} deg, "
              f"right {res.right_deg:.2f} deg; {res.pile} pile, "
              f"{res.size_px[1]} x {res.size_px[0]} px) {args.image}")
    return 0
