"""``doe-straw fit``, ``doe-straw invert`` and ``doe-straw verify``.

``fit`` and ``invert`` read a results table (CSV with a header row): one column per factor
(actual units) and one per response; other columns are ignored.  The factor ranges that
define the coded units (and, for ``invert``, the design region searched) are taken, per
factor, from

1. ``--range NAME=LOW:HIGH`` if given;
2. else a ``<NAME>_coded`` column, as ``doe-straw design`` writes it: LOW and HIGH are the
   actual values at coded -1 and +1, recovered by a straight-line fit of the factor column
   against its coded column (so a CCD's axial points at ±alpha do not widen the range);
3. else the minimum and maximum of the factor column.

``invert`` also gives the confidence interval of its solution (key ``ci``: a seeded
parametric bootstrap of the targets' standard errors and of the fit,
:func:`doe_straw.uncertainty.inversion_interval`; ``--target-se``, ``--ci-level``,
``--n-boot``, ``--seed``).

``--json`` prints one JSON object (NaN and infinity as null); without it a text report.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from doe_straw.errors import ConfigError, DataError
from doe_straw.factors import Factor, FactorSpace, parse_factor_spec

MODELS = ("linear", "quadratic", "cubic", "gp")
#: the rules of doe_straw.inversion.RULES (repeated so that building the parser does not
#: import scipy.optimize; a test checks that they agree)
RULES = ("closest_to_centre", "closest_to_reference")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fit", help="fit a surrogate to a results table",
        description="Fit a response against factors (polynomial with ANOVA, or a Gaussian process).",
    )
    _table_args(p)
    p.add_argument("--response", required=True, metavar="COLUMN", help="response column")
    p.set_defaults(func=_run_fit)

    p = subparsers.add_parser(
        "invert", help="solve fitted surrogates for measured targets",
        description="Fit each response, then find factor values inside the design region at "
        "which the fits hit the targets.",
    )
    _table_args(p)
    p.add_argument("--response", required=True, metavar="COL[,COL...]",
                   help="response column(s); several make a joint inversion")
    p.add_argument("--target", action="append", required=True, metavar="RESPONSE=VALUE",
                   help="measured value of a response (one per response)")
    p.add_argument("--spread", action="append", default=[], metavar="RESPONSE=SD",
                   help="measurement standard deviation; weights the misfit by 1/SD^2")
    p.add_argument("--rule", default="closest_to_centre", choices=list(RULES),
                   help="how one point is picked among several (default closest_to_centre)")
    p.add_argument("--reference", action="append", default=[], metavar="FACTOR=VALUE",
                   help="reference point for --rule closest_to_reference (one per factor)")
    p.add_argument("--n-level-set", type=int, default=50, metavar="N",
                   help="resolution of the traced level set (default 50)")
    p.add_argument("--target-se", action="append", default=[], metavar="RESPONSE=SE",
                   help="standard error of a target for its confidence interval (default: its --spread, else 0)")
    p.add_argument("--ci-level", type=float, default=0.95, metavar="L",
                   help="level of the confidence intervals of the solution, in (0, 1) (default 0.95)")
    p.add_argument("--n-boot", type=int, default=1000, metavar="N",
                   help="draws of the parametric bootstrap behind the intervals (default 1000; 0: no intervals)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the bootstrap draws, an integer >= 0 (default 0)")
    p.set_defaults(func=_run_invert)

    p = subparsers.add_parser(
        "verify", help="Welch / one-sample t-test, equivalence test (TOST) and its power",
        description="Compare simulated with measured values of verification runs as independent samples: "
        "Welch's t-test and TOST when both lists hold 2 values or more, a one-sample test when one is a "
        "single value (a deterministic simulation); --paired for values that are real pairs.",
    )
    p.add_argument("--simulated", required=True, metavar="V1[,V2,...]",
                   help="simulated values (one per distinct run; one value for a deterministic test)")
    p.add_argument("--measured", required=True, metavar="V1[,V2,...]",
                   help="measured values (e.g. the means of the repeat sets)")
    p.add_argument("--tolerance", type=float, default=None, metavar="T",
                   help="equivalence margin (data units) for the TOST and its power")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level in (0, 0.5) (default 0.05)")
    p.add_argument("--paired", action="store_true",
                   help="the lists are real pairs in the same order (e.g. one value per case): paired tests")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_run_verify)


def _table_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", metavar="RESULTS.csv", help="results table")
    p.add_argument("--factors", required=True, metavar="COL[,COL...]", help="factor columns")
    p.add_argument("--model", default="quadratic", choices=list(MODELS),
                   help="surrogate (default quadratic)")
    p.add_argument("--range", action="append", default=[], dest="ranges", metavar="NAME=LOW:HIGH",
                   help="factor range defining coded ±1 (default: from <name>_coded columns or the data)")
    p.add_argument("--json", action="store_true", help="print JSON")


# --- input -----------------------------------------------------------------------------------
def _names(text: str, option: str) -> list[str]:
    names = [t.strip() for t in text.split(",")]
    if not names or any(not n for n in names):
        raise ConfigError(f"{option} takes comma-separated column names, e.g. A,B. Got {text!r} instead.")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ConfigError(f"{option} names {dupes} more than once.")
    return names


def _floats(text: str, option: str) -> list[float]:
    items = [t.strip() for t in text.split(",")]
    try:
        values = [float(t) for t in items]
    except ValueError:
        raise ConfigError(
            f"{option} takes comma-separated numbers, for example 33.76,34.04,32.43. Got {text!r} instead."
        ) from None
    bad = [v for v in values if not math.isfinite(v)]
    if bad:
        raise ConfigError(f"{option} values must be finite. Got {text!r}.")
    return values


def _pairs(items: list[str], option: str, keys: list[str], what: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{option} takes NAME=VALUE, e.g. {keys[0]}=1.0. Got {item!r} instead.")
        if key not in keys:
            raise ConfigError(f"{option} {item!r}: {key!r} is not one of the {what} {keys}.")
        if key in out:
            raise ConfigError(f"{option} gives {key!r} more than once.")
        try:
            v = float(value)
        except ValueError:
            raise ConfigError(f"{option} {item!r}: the value must be a number. Got {value!r}.") from None
        if not math.isfinite(v):
            raise ConfigError(f"{option} {item!r}: the value must be finite.")
        out[key] = v
    return out


def read_results(path: str | Path, columns: list[str]) -> pd.DataFrame:
    """Read a results CSV and return the given columns as floats.

    Raises
    ------
    DataError
        The file cannot be read, a column is missing, or a cell is empty or not a number
        (the message names the column and the line of the file).
    """
    p = Path(path)
    try:
        # only an empty cell is missing; "NA", "n/a", "nan" are reported as non-numeric text
        df = pd.read_csv(p, skipinitialspace=True, keep_default_na=False, na_values=[""])
    except FileNotFoundError:
        raise DataError(f"Results file {str(p)!r} does not exist.") from None
    except pd.errors.EmptyDataError:
        raise DataError(f"Results file {str(p)!r} is empty.") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise DataError(f"Results file {str(p)!r} is not a readable CSV: {exc}") from None
    except OSError as exc:
        raise DataError(f"Cannot read results file {str(p)!r}: {exc.strerror or exc}.") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise DataError(
            f"Results file {str(p)!r} has no column(s) {missing}; its columns are {list(df.columns)}."
        )
    if len(df) == 0:
        raise DataError(f"Results file {str(p)!r} has a header but no rows.")
    out = {}
    for c in columns:
        raw = df[c]
        num = pd.to_numeric(raw, errors="coerce")
        bad = num.isna() | ~np.isfinite(num.astype(float))
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            cell = raw.iloc[i]
            what = "an empty cell" if pd.isna(cell) or str(cell).strip() == "" else f"non-numeric cell {str(cell)!r}"
            raise DataError(
                f"Results file {str(p)!r} has {what} in column {c!r} at line {i + 2} "
                f"(every factor and response cell must be a finite number)."
            )
        out[c] = num.astype(float).to_numpy()
    return pd.DataFrame(out)


def _coded_columns(path: str | Path, factors: list[str]) -> pd.DataFrame | None:
    """The ``<name>_coded`` columns that exist (read leniently), else None."""
    try:
        head = pd.read_csv(path, nrows=0, skipinitialspace=True)
    except (OSError, ValueError, pd.errors.ParserError):  # already validated by read_results
        return None
    cols = [f"{f}_coded" for f in factors if f"{f}_coded" in [str(c).strip() for c in head.columns]]
    return read_results(path, cols) if cols else None


def factor_space(path: str | Path, data: pd.DataFrame, factors: list[str],
                 range_specs: list[str]) -> tuple[FactorSpace, dict[str, str]]:
    """The factor ranges of a results table and where each came from (see module docstring)."""
    given: dict[str, Factor] = {}
    for spec in range_specs:
        f = parse_factor_spec(spec)
        if f.name not in factors:
            raise ConfigError(f"--range {spec!r}: {f.name!r} is not one of --factors {factors}.")
        if f.name in given:
            raise ConfigError(f"--range gives {f.name!r} more than once.")
        given[f.name] = f
    coded = _coded_columns(path, [f for f in factors if f not in given])
    out, source = [], {}
    for name in factors:
        if name in given:
            out.append(given[name])
            source[name] = "--range"
            continue
        x = data[name].to_numpy()
        if coded is not None and f"{name}_coded" in coded.columns:
            z = coded[f"{name}_coded"].to_numpy()
            if np.ptp(z) == 0:
                raise DataError(f"Column {name}_coded is constant; cannot recover the range of {name!r}. Give --range.")
            slope, icept = np.polyfit(z, x, 1)
            resid = np.max(np.abs(x - (icept + slope * z)))
            if not slope > 0 or resid > 1e-3 * abs(slope):
                raise DataError(
                    f"Columns {name!r} and {name}_coded do not follow one linear coding "
                    f"(actual = centre + half_range * coded); fix the table or give --range {name}=LOW:HIGH."
                )
            # the actual values at coded -1/+1 where the table has them (exact), else the fit
            lo = float(np.mean(x[z == -1.0])) if np.any(z == -1.0) else float(f"{icept - slope:.10g}")
            hi = float(np.mean(x[z == 1.0])) if np.any(z == 1.0) else float(f"{icept + slope:.10g}")
            out.append(Factor(name, lo, hi))
            source[name] = f"{name}_coded column"
            continue
        lo, hi = float(np.min(x)), float(np.max(x))
        if not lo < hi:
            raise DataError(
                f"Factor column {name!r} holds one value only ({lo:g}); it cannot be fitted. "
                f"Vary it or leave it out of --factors."
            )
        out.append(Factor(name, lo, hi))
        source[name] = "data min/max"
    return FactorSpace(out), source


def _fit(model: str, space: FactorSpace, data: pd.DataFrame, response: str):
    from surrogates import make_surrogate  # imported here so `design` works without it

    sur = make_surrogate(model, factor_names=space.names, factor_ranges=space.bounds)
    return sur.fit(data[space.names].to_numpy(), data[response].to_numpy())


# --- output ----------------------------------------------------------------------------------
def _clean(obj: Any) -> Any:
    """JSON-ready copy: numpy scalars/arrays to Python, NaN/inf to None, tuples to lists."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def dump_json(obj: Any) -> str:
    """``obj`` as indented JSON with NaN and infinity written as null."""
    return json.dumps(_clean(obj), indent=2, allow_nan=False)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


# --- commands --------------------------------------------------------------------------------
def _run_fit(args) -> int:
    factors = _names(args.factors, "--factors")
    response = args.response.strip()
    if "," in response:
        raise ConfigError(f"fit takes one --response. Got {args.response!r}; run fit once per response.")
    if response in factors:
        raise ConfigError(f"--response {response!r} is also one of --factors.")
    data = read_results(args.results, factors + [response])
    space, source = factor_space(args.results, data, factors, args.ranges)
    sur = _fit(args.model, space, data, response)
    if args.json:
        out = dict(sur.to_dict())
        out.setdefault("response", response)
        out.setdefault("range_source", source)
        sys.stdout.write(dump_json(out) + "\n")
        return 0
    summary = getattr(sur, "summary", None)
    if callable(summary):
        sys.stdout.write(str(summary()).rstrip("\n") + "\n")
    else:
        lines = [f"{k}: {_fmt(v)}" for k, v in sur.to_dict().items()]
        sys.stdout.write(f"{args.model} fit of {response} on {', '.join(factors)}\n" + "\n".join(lines) + "\n")
    return 0


def _run_invert(args) -> int:
    factors = _names(args.factors, "--factors")
    responses = _names(args.response, "--response")
    clash = [r for r in responses if r in factors]
    if clash:
        raise ConfigError(f"--response {clash} also in --factors.")
    targets = _pairs(args.target, "--target", responses, "responses")
    missing = [r for r in responses if r not in targets]
    if missing:
        raise ConfigError(f"No --target for response(s) {missing}; give --target {missing[0]}=VALUE.")
    spread = _pairs(args.spread, "--spread", responses, "responses")
    reference = _pairs(args.reference, "--reference", factors, "factors") or None
    se, se_source = _target_se(args, responses, spread)
    data = read_results(args.results, factors + responses)
    space, source = factor_space(args.results, data, factors, args.ranges)
    models = {r: _fit(args.model, space, data, r) for r in responses}
    from doe_straw.inversion import invert

    res = invert(models, space, targets, spread=spread or None, rule=args.rule,
                 n_level_set=args.n_level_set, reference=reference)
    ci = None
    if args.n_boot:
        from doe_straw.uncertainty import inversion_interval

        ci = inversion_interval(models, space, targets, se, spread=spread or None, rule=args.rule,
                                reference=reference, n_level_set=args.n_level_set, level=args.ci_level,
                                n_boot=args.n_boot, seed=args.seed, result=res).to_dict()
        ci["target_se_source"] = se_source
    if args.json:
        out = res.to_dict()
        out["model"] = args.model
        out["factor_ranges"] = {f.name: [f.low, f.high] for f in space}
        out["range_source"] = source
        out["ci"] = ci
        sys.stdout.write(dump_json(out) + "\n")
        return 0
    lines = ["solution: " + ", ".join(f"{k} = {_fmt(v)}" for k, v in res.solution.items()),
             "predicted: " + ", ".join(f"{k} = {_fmt(v)} (target {_fmt(res.targets[k])})"
                                       for k, v in res.predicted.items()),
             f"unique: {'yes' if res.unique else 'no'}",
             f"rule: {res.rule} - {res.explanation}"]
    if res.roots is not None:
        lines.append("roots: " + ", ".join(_fmt(r) for r in res.roots))
    if res.level_set is not None:
        lines.append(f"level set: {len(res.level_set)} points (use --json to list them)")
    if ci is not None:
        shown = ", ".join(f"{k} in [{_fmt(lo)}, {_fmt(hi)}]" for k, (lo, hi) in ci["intervals"].items())
        lines.append(f"{ci['level'] * 100:g} % CI ({ci['method']}, {ci['n_boot']} draws, {ci['n_failed']} without "
                     f"a root in the region): {shown}")
        none = [r for r, src in se_source.items() if src == "none"]
        if none:
            lines.append(f"  target(s) {', '.join(none)} taken as exact (no --target-se or --spread): the interval "
                         f"carries the fit's uncertainty only")
    lines.append("region: " + ", ".join(f"{f.name} in [{f.low:.6g}, {f.high:.6g}]" for f in space))
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def _target_se(args, responses: list[str], spread: dict[str, float]) -> tuple[dict, dict]:
    """Standard error of each target and its source, from --target-se, else --spread, else 0;
    checks --ci-level, --n-boot and --seed."""
    if not (math.isfinite(args.ci_level) and 0.0 < args.ci_level < 1.0):
        raise ConfigError(f"--ci-level must be a number in (0, 1), e.g. 0.95. Got {args.ci_level!r} instead.")
    if args.n_boot != 0:
        from doe_straw.uncertainty import min_draws

        need = min_draws(args.ci_level)
        if args.n_boot < need:
            raise ConfigError(f"--n-boot must be 0 (no intervals) or an integer >= {need} at --ci-level "
                              f"{args.ci_level:g} (at least 5 draws beyond each end). Got {args.n_boot!r} instead.")
    if args.seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0. Got {args.seed!r} instead.")
    given = _pairs(args.target_se, "--target-se", responses, "responses")
    bad = {k: v for k, v in given.items() if v < 0}
    if bad:
        k, v = next(iter(bad.items()))
        raise ConfigError(f"--target-se {k}={v:g}: a standard error must be >= 0.")
    se, source = {}, {}
    for r in responses:
        if r in given:
            se[r], source[r] = given[r], "--target-se"
        elif r in spread:
            se[r], source[r] = spread[r], "spread"
        else:
            se[r], source[r] = 0.0, "none"
    return se, source


def _run_verify(args) -> int:
    sim = _floats(args.simulated, "--simulated")
    meas = _floats(args.measured, "--measured")
    if args.tolerance is not None and not (math.isfinite(args.tolerance) and args.tolerance > 0):
        raise ConfigError(f"--tolerance must be a positive number. Got {args.tolerance!r} instead.")
    if not (math.isfinite(args.alpha) and 0.0 < args.alpha < 0.5):
        raise ConfigError(f"--alpha must be a number in (0, 0.5) (the equivalence test's interval has level "
                          f"1 - 2 alpha). Got {args.alpha!r} instead.")
    if not args.paired and len(sim) < 2 and len(meas) < 2:
        raise ConfigError(f"--simulated and --measured hold one value each ({sim[0]:g} and {meas[0]:g}); a test "
                          f"needs 2 values or more on one side.")
    from doe_straw.stats import verify

    out = verify(sim, meas, tolerance=args.tolerance, alpha=args.alpha, paired=args.paired)
    if args.json:
        sys.stdout.write(dump_json(out) + "\n")
        return 0
    names = {"welch-tost": "Welch's t-test (unpaired, unequal variances)",
             "one-sample-tost": f"one-sample t-test (the {out['reference']} value as a constant)",
             "paired-tost": "paired t-test"}
    lines = [
        f"method: {out['method']} - {names[out['method']]}",
        f"n = {out['n_simulated']} simulated, {out['n_measured']} measured; mean difference (simulated - measured) "
        f"= {_fmt(out['mean_difference'])}, standard error {_fmt(out['se_difference'])}",
        f"{out['ci_level'] * 100:.0f} % CI {_fmt(out['ci_low'])} to {_fmt(out['ci_high'])}; "
        f"95 % CI {_fmt(out['ci95_low'])} to {_fmt(out['ci95_high'])}",
        f"t-test: t = {_fmt(out['t'])}, df = {_fmt(out['df'])}, p = {_fmt(out['p'])} -> "
        + ("significant" if out["significant"] else "not significant") + f" at alpha = {out['alpha']:g}",
        f"relative error = {_fmt(out['relative_error_percent'])} %",
    ]
    if "equivalent" in out:
        lines.append(f"equivalence (TOST, margin ±{out['tolerance']:g}): p = {_fmt(out['tost_p'])} -> "
                     + ("equivalent" if out["equivalent"] else "not shown equivalent"))
        lines.append(f"power at a true difference of 0: {_fmt(out['power'])} ({out['power_note']})")
    if out["paired"] is not None and out["method"] != "paired-tost":
        pr = out["paired"]
        lines.append(f"paired t-test by position (only if the positions are real pairs): t = {_fmt(pr['t'])}, "
                     f"p = {_fmt(pr['p'])}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
