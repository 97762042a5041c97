"""``doe-straw design KIND``: a design table as CSV (stdout or ``--out FILE``).

Kinds: ``ccd``, ``sweep``, ``bbd``, ``pb``, ``lhs``, ``factorial``. Every kind takes
``--factor name=low:high[:units]`` (repeatable), ``--out FILE``, ``--randomize`` and
``--seed``. Columns: ``run``, (``std_order`` with ``--randomize``), one column per factor
in actual units, one ``<name>_coded`` column per factor.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from doe_straw import designs
from doe_straw.errors import ConfigError
from doe_straw.factors import Factor, FactorSpace, parse_factor_spec

FLOAT_FORMAT = "%.12g"


def _common(p: argparse.ArgumentParser, *, one_factor: bool = False) -> None:
    p.add_argument("--factor", action="append", required=True, metavar="NAME=LOW:HIGH[:UNITS]",
                   help="a factor and its range" + ("" if one_factor else " (repeat for each factor)"))
    p.add_argument("--out", metavar="FILE", help="write the CSV to FILE instead of stdout")
    p.add_argument("--randomize", action="store_true", help="shuffle the run order (keeps std_order)")
    p.add_argument("--seed", type=int, default=None, help="seed of the random run order (and of lhs)")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design", help="generate a design table (CSV)",
        description="Generate a design table: run, factor columns in actual units, <name>_coded columns.",
    )
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)

    q = kinds.add_parser("ccd", help="central composite design")
    _common(q)
    q.add_argument("--center", type=int, default=5, metavar="N", help="centre points (default 5)")
    q.add_argument("--alpha", default=None, metavar="ALPHA",
                   help="rotatable (default), orthogonal, face or a number")
    q.add_argument("--kind", dest="ccd_kind", default="circumscribed",
                   choices=["circumscribed", "inscribed", "faced"], help="default circumscribed")
    q.set_defaults(func=_run_ccd)

    q = kinds.add_parser("sweep", help="single-factor level sweep")
    _common(q, one_factor=True)
    g = q.add_mutually_exclusive_group(required=True)
    g.add_argument("--levels", type=int, metavar="N", help="N evenly spaced levels, ends included")
    g.add_argument("--values", metavar="V1,V2,...",
                   help="explicit levels (with --values the factor may be given as a bare name; "
                        "its range is then the values' min..max)")
    q.set_defaults(func=_run_sweep)

    q = kinds.add_parser("bbd", help="Box-Behnken design (3 or more factors)")
    _common(q)
    q.add_argument("--center", type=int, default=3, metavar="N", help="centre points (default 3)")
    q.set_defaults(func=_run_bbd)

    q = kinds.add_parser("pb", help="Plackett-Burman screening design")
    _common(q)
    q.set_defaults(func=_run_pb)

    q = kinds.add_parser("lhs", help="Latin hypercube sample")
    _common(q)
    q.add_argument("--samples", type=int, required=True, metavar="N", help="number of runs")
    q.add_argument("--criterion", default=None,
                   choices=["center", "maximin", "centermaximin", "correlation"])
    q.set_defaults(func=_run_lhs)

    q = kinds.add_parser("factorial", help="full factorial design")
    _common(q)
    q.add_argument("--levels", default="2", metavar="N|N1,N2,...",
                   help="levels per factor: one count for all, or one per factor (default 2)")
    q.set_defaults(func=_run_factorial)


# --- helpers ---------------------------------------------------------------------------------
def _space(args) -> FactorSpace:
    return FactorSpace([parse_factor_spec(s) for s in args.factor])


def _emit(df: pd.DataFrame, args) -> int:
    text = df.to_csv(index=False, float_format=FLOAT_FORMAT)
    if args.out:
        path = Path(args.out)
        try:
            path.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"Cannot write --out {str(path)!r}: {exc.strerror or exc}.") from None
    else:
        sys.stdout.write(text)
    return 0


def _at_least(value: int | None, option: str, minimum: int) -> None:
    if value is not None and value < minimum:
        raise ConfigError(f"{option} must be an integer >= {minimum}. Got {value} instead.")


def _floats(text: str, option: str) -> list[float]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        return [float(t) for t in items]
    except ValueError:
        raise ConfigError(
            f"{option} takes comma-separated numbers, for example 0.1,0.2,0.3. Got {text!r} instead."
        ) from None


# --- commands --------------------------------------------------------------------------------
def _run_ccd(args) -> int:
    _at_least(args.center, "--center", 0)
    df = designs.central_composite(_space(args), alpha=args.alpha, n_center=args.center,
                                   kind=args.ccd_kind, randomize=args.randomize, seed=args.seed)
    return _emit(df, args)


def _run_sweep(args) -> int:
    if len(args.factor) != 1:
        raise ConfigError(f"design sweep takes exactly one --factor. Got {len(args.factor)}: {args.factor}.")
    spec = args.factor[0]
    _at_least(args.levels, "--levels", 2)
    if args.values is not None:
        values = _floats(args.values, "--values")
        if "=" in spec:
            factor = parse_factor_spec(spec)
        else:
            if len(values) < 2:
                raise ConfigError(f"--values needs at least 2 numbers. Got {args.values!r}.")
            factor = Factor(spec.strip(), min(values), max(values))
        df = designs.level_sweep(factor, levels=values, randomize=args.randomize, seed=args.seed)
    else:
        if "=" not in spec:
            raise ConfigError(
                f"design sweep --levels needs a range: --factor {spec}=LOW:HIGH. Got {spec!r}."
            )
        df = designs.level_sweep(parse_factor_spec(spec), n_levels=args.levels,
                                 randomize=args.randomize, seed=args.seed)
    return _emit(df, args)


def _run_bbd(args) -> int:
    _at_least(args.center, "--center", 0)
    df = designs.box_behnken(_space(args), n_center=args.center, randomize=args.randomize, seed=args.seed)
    return _emit(df, args)


def _run_pb(args) -> int:
    df = designs.plackett_burman(_space(args), randomize=args.randomize, seed=args.seed)
    return _emit(df, args)


def _run_lhs(args) -> int:
    _at_least(args.samples, "--samples", 2)
    df = designs.latin_hypercube(_space(args), n_samples=args.samples, seed=args.seed,
                                 criterion=args.criterion, randomize=args.randomize)
    return _emit(df, args)


def _run_factorial(args) -> int:
    space = _space(args)
    counts = [t.strip() for t in str(args.levels).split(",") if t.strip()]
    try:
        per = [int(c) for c in counts]
        if not per:
            raise ValueError
    except ValueError:
        raise ConfigError(
            f"--levels takes an integer or one integer per factor (comma-separated). "
            f"Got {args.levels!r} instead."
        ) from None
    for v in per:
        _at_least(v, "--levels", 2)
    n_levels: int | list[int] = per[0] if len(per) == 1 else per
    df = designs.full_factorial(space, n_levels=n_levels, randomize=args.randomize, seed=args.seed)
    return _emit(df, args)
