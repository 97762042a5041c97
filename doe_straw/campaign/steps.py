"""Per-step analysis and the chain of steps: design -> runs -> fit -> inversion -> verification.

:func:`run_campaign` runs the steps of a validated :class:`~doe_straw.campaign.config.Campaign`
in order.  For each step:

1. the parameter table: the campaign's ``parameters`` (default: the physical estimates of
   :func:`doe_straw.materials.default_parameters`), then the step's ``fixed`` values, literal
   or taken from an earlier step's calibrated value (``{from: STEP}``);
2. calibration steps: one run per design point and repeat (the step's ``repeats``, by
   default :data:`~doe_straw.campaign.config.RANDOM_FILL_REPEATS` for a test with a seeded
   random fill and 1 otherwise, :func:`~doe_straw.campaign.config.default_repeats`; for a
   test that takes a ``seed`` option, replicated points and repeats get distinct seeds, so
   the centre points of a CCD are real replicates); a surrogate per target index fitted to
   the completed runs, every replicate a run of its own;
   :func:`doe_straw.inversion.invert` for the factor values that hit the targets (a level
   set when there are fewer targets than factors, with the rule that picked the reported
   point), and their confidence interval (:func:`step_interval`: a seeded parametric
   bootstrap of the targets' standard errors and the fit, conditional on the values of the
   earlier steps);
3. verification: the cases, each ``repeats`` times (a deterministic case once), with the
   calibrated parameters; per compared index and case :func:`doe_straw.stats.verify` of
   the simulated runs against the measured values as independent samples (Welch's or the
   one-sample t-test and equivalence test, with power), and across several cases the
   paired test of the case differences (:func:`analyse_verification`);
4. the step result (a JSON dict, layout in ``docs/campaigns.md``) goes to the store.

An adaptive step (``design: {type: adaptive, ...}``) replaces 2. by
:func:`doe_straw.adaptive.adaptive_design`: its initial design, then the points a Gaussian
process asks for, batch by batch, each point ``repeats`` normal runs (run key, store,
executor; the process is fitted to every run) until the target is located within the
tolerance or ``max_runs`` points are spent; the design is a deterministic function of the
stored responses, so a resumed (or repeated) ``run`` replays it from the store and goes on
where it stopped (:func:`_run_adaptive`).

Failure policy: a failed run is recorded with its error and never retried automatically
(``retry_failed=True`` retries).  A calibration step goes on when at least ``min_runs``
design runs gave a finite value of every target index; otherwise it fails, and so does a
step whose inversion finds the target out of reach; the campaign stops at a failed step.
Failed verification runs are left out of the comparison (a warning in the step result).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import BackendError, ConfigError, DoeStrawError
from .config import Campaign, FromStep, Step, material_to_dict
from .runner import RunSpec, load_plugins, make_backend, make_executor, new_owner, run_batch
from .store import STATES, Store

__all__ = ["run_campaign", "campaign_status", "StepFailed", "plan_design", "plan_verification",
           "verification_summary"]


class StepFailed(DoeStrawError, RuntimeError):
    """A step could not produce its result (too many failed runs, target out of reach)."""


#: confidence interval of a calibration step's values (:func:`doe_straw.uncertainty.inversion_interval`):
#: level, number of bootstrap draws and their fixed seed (the same store gives the same interval)
CI_LEVEL = 0.95
CI_N_BOOT = 1000
CI_SEED = 0


def step_interval(step: Step, models: dict, space, inversion) -> tuple[dict | None, str | None]:
    """The ``ci`` entry of a calibration step: the parametric-bootstrap interval of its
    calibrated values (:func:`doe_straw.uncertainty.inversion_interval`, seed :data:`CI_SEED`),
    with each target's standard error and its source (``sets``, ``spread``, ``none``).

    The interval is conditional on the values earlier steps calibrated (they enter this
    step's runs as fixed parameters; their own uncertainty is not propagated).  Returns
    (ci, None), or (None, warning) when no interval can be computed.
    """
    from ..uncertainty import inversion_interval

    targets = {t.index: t.value for t in step.targets}
    se = {t.index: t.se for t in step.targets}
    spread = {t.index: t.spread for t in step.targets if t.spread is not None} or None
    try:
        ci = inversion_interval(models, space, targets, se, spread=spread, rule=step.rule, reference=step.reference,
                                level=CI_LEVEL, n_boot=CI_N_BOOT, seed=CI_SEED, result=inversion).to_dict()
    except DoeStrawError as exc:
        return None, f"no confidence interval of the calibrated value(s): {exc}"
    ci["target_se_source"] = {t.index: t.se_source for t in step.targets}
    ci["conditional_on"] = sorted({x.step for x in step.fixed.values() if isinstance(x, FromStep)})
    return ci, None


def _round10(v: float) -> float:
    return float(f"{float(v):.10g}")


@dataclass
class PlannedRun:
    point: int           # design: the design table's run number; verification: the case number (1-based)
    repeat: int
    spec: RunSpec
    key: str
    values: dict         # factor values (design) or case options (verification)


# --- planning ---------------------------------------------------------------------------------------
def _spec(campaign: Campaign, step: Step, options: dict, params: dict, backend: dict) -> RunSpec:
    return RunSpec(test=step.test, options=options, parameters=params, material=material_to_dict(campaign.material),
                   backend=backend["name"], backend_version=backend["version"], backend_options=backend["options"],
                   plugins=tuple(backend.get("plugins", ())))


def plan_design(campaign: Campaign, step: Step, base: dict, backend: dict) -> list[PlannedRun]:
    """One run per design row and repeat; seeds per replicate for tests that take a seed."""
    out = []
    seen: dict[tuple, int] = {}
    table = step.design_table
    names = step.factor_names
    seed0 = int(step.resolved_options.get("seed", 0)) if step.seeded else None
    for row in table.to_dict(orient="records"):
        values = {n: float(row[n]) for n in names}
        tup = tuple(values[n] for n in names)
        occurrence = seen.get(tup, 0)
        seen[tup] = occurrence + 1
        for r in range(step.repeats):
            opts = dict(step.resolved_options)
            if seed0 is not None:
                opts["seed"] = seed0 + occurrence * step.repeats + r
            spec = _spec(campaign, step, opts, {**base, **values}, backend)
            out.append(PlannedRun(int(row["run"]), r, spec, spec.key(), values))
    return out


def plan_verification(campaign: Campaign, step: Step, params: dict, backend: dict) -> list[PlannedRun]:
    """``verification.repeats`` runs per case, repeat *r* on ``seed + r``; a deterministic case
    (:meth:`~doe_straw.campaign.config.Step.deterministic`: no seeded random fill, no pose
    jitter) is one run (repeat 0, the case's own seed), since its repeats would be the same
    run under different seeds."""
    out = []
    ver = step.verification
    for c, opts0 in enumerate(ver.options):
        for r in range(step.verification_runs_per_case(opts0)):
            opts = dict(opts0)
            if step.seeded:
                opts["seed"] = int(opts0.get("seed", 0)) + r
            spec = _spec(campaign, step, opts, dict(params), backend)
            out.append(PlannedRun(c + 1, r, spec, spec.key(), dict(ver.cases[c])))
    return out


# --- analysis -----------------------------------------------------------------------------------------
def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(float(x))


def _failed_list(plan: list[PlannedRun], runs: dict, phase: str) -> list[dict]:
    out, seen = [], set()
    for p in plan:
        r = runs[p.key]
        if r["state"] == "failed" and p.key not in seen:
            seen.add(p.key)
            out.append({"phase": phase, "point": p.point, "repeat": p.repeat, "run_key": p.key,
                        "values": p.values, "error_type": r["error_type"], "message": r["error_message"]})
    return out


def _design_rows(step: Step, plan: list[PlannedRun], runs: dict) -> list[dict]:
    table = step.design_table.set_index("run")
    rows = []
    for p in plan:
        r = runs[p.key]
        coded = {f"{n}_coded": float(table.loc[p.point, f"{n}_coded"]) for n in step.factor_names}
        rows.append({"point": p.point, "repeat": p.repeat, "seed": p.spec.seed, **p.values, **coded,
                     "run_key": p.key, "state": r["state"], "indices": r["indices"],
                     "error": None if r["state"] != "failed" else f"{r['error_type']}: {r['error_message']}"})
    return rows


def analyse_design(step: Step, plan: list[PlannedRun], runs: dict) -> dict:
    """Fit a surrogate per target index and invert to the targets.

    Returns ``{"fit": {index: surrogate.to_dict()}, "fit_runs": {index: n}, "inversion":
    InversionResult.to_dict(), "calibrated": {key: value}, "ci": {...} or None}`` (``ci``:
    :func:`step_interval`; when it cannot be computed, ``ci`` is None and ``ci_warning`` says why).

    Raises
    ------
    StepFailed
        Fewer than ``step.min_runs`` usable runs for a target index, or an inversion error.
    """
    from surrogates import make_surrogate

    from ..factors import Factor, FactorSpace
    from ..inversion import invert

    names = step.factor_names
    # one row per distinct run (identical runs of a deterministic test count once)
    distinct: dict[str, PlannedRun] = {}
    for p in plan:
        distinct.setdefault(p.key, p)
    failed = _failed_list(plan, runs, "design")
    models, fits, n_used = {}, {}, {}
    for tg in step.targets:
        X, y = [], []
        for k, p in distinct.items():
            r = runs[k]
            if r["state"] == "complete" and _finite((r["indices"] or {}).get(tg.index)):
                X.append([p.values[n] for n in names])
                y.append(float(r["indices"][tg.index]))
        n_used[tg.index] = len(y)
        if len(y) < step.min_runs:
            lost = len(distinct) - len(y)
            detail = "; ".join(f"point {f['point']}: {f['error_type']}: {f['message']}" for f in failed[:5])
            raise StepFailed(
                f"step {step.name!r}: only {len(y)} of {len(distinct)} design runs gave a finite {tg.index} "
                f"({lost} failed or gave no value); the {step.surrogate} fit needs at least {step.min_runs} "
                f"(min_runs)." + (f" Failed runs: {detail}." if detail else "")
                + " Fix the cause and run again with --retry-failed.")
        model = make_surrogate(step.surrogate, factor_names=names,
                               factor_ranges=[(lo, hi) for _, lo, hi in step.factors], **step.surrogate_options)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            model.fit(np.array(X, dtype=float), np.array(y, dtype=float))
        models[tg.index] = model
        fits[tg.index] = model.to_dict()
    space = FactorSpace([Factor(k, lo, hi) for k, lo, hi in step.factors])
    spread = {t.index: t.spread for t in step.targets if t.spread is not None} or None
    try:
        inv = invert(models, space, {t.index: t.value for t in step.targets}, spread=spread, rule=step.rule,
                     reference=step.reference)
    except DoeStrawError as exc:
        raise StepFailed(f"step {step.name!r}: the inversion failed: {exc}") from None
    calibrated = {k: _round10(v) for k, v in inv.solution.items()}
    ci, ci_warning = step_interval(step, models, space, inv)
    out = {"fit": fits, "fit_runs": n_used, "inversion": inv.to_dict(), "calibrated": calibrated, "ci": ci}
    if ci_warning:
        out["ci_warning"] = ci_warning
    return out


def _measured_list(measured) -> list[float]:
    return [float(x) for x in measured] if isinstance(measured, list) else [float(measured)]


def analyse_verification(step: Step, plan: list[PlannedRun], runs: dict) -> dict:
    """Per compared index and case the simulated and the measured values and their tests.

    Per case, the simulated sample is the case's distinct completed runs (one value per run
    key: a deterministic case is one run) and the measured sample its measured values (the
    repeat-set values of a list, or one number).  They are independent samples, not pairs
    (seed *k* has nothing to do with set *k*), so :func:`doe_straw.stats.verify` tests them
    unpaired: Welch's t-test and TOST with two values or more on both sides, the one-sample
    test when one side is a single value (a deterministic simulation, or one measured
    number taken as exact); a case with one value on each side has no test of its own.

    Several cases (drop heights, straw lengths) are combined by the paired test of the case
    differences (mean simulated minus mean measured, one per case) against 0: the cases are
    the replicates of the model's error and the pairing is real (both sides of a case share
    its options); each case counts once, however many runs it has.  That test is the
    entry's ``stats``; with one case ``stats`` is the case's own test.  ``all_cases_equivalent``
    is the intersection-union verdict of the per-case equivalence tests (every case
    equivalent at level alpha, which needs no multiplicity correction: Berger 1982), None
    when a case has no test (or its test is undefined: no scatter on either side).

    References: Berger, R. L. (1982). Multiparameter hypothesis testing and acceptance
    sampling. Technometrics 24, 295-300.
    """
    from ..stats import verify

    ver = step.verification
    by_case: dict[int, list[PlannedRun]] = {}
    for p in plan:
        by_case.setdefault(p.point, []).append(p)
    cases = []
    for c in sorted(by_case):
        ps = sorted(by_case[c], key=lambda p: p.repeat)
        opts = ver.options[c - 1]
        cases.append({"case": c, "options": ver.cases[c - 1], "deterministic": step.deterministic(opts),
                      "n_runs": len({p.key for p in ps}),
                      "runs": [{"repeat": p.repeat, "seed": p.spec.seed, "run_key": p.key,
                                "state": runs[p.key]["state"], "indices": runs[p.key]["indices"]} for p in ps]})
    compare = {}
    warnings_out = []
    for cmp in ver.compare:
        rows = []
        for case in cases:
            seen, sims = set(), []
            for r in case["runs"]:
                v = (r["indices"] or {}).get(cmp.index) if r["state"] == "complete" else None
                if r["run_key"] not in seen and _finite(v):
                    seen.add(r["run_key"])
                    sims.append(float(v))
            meas = _measured_list(cmp.measured[case["case"] - 1])
            row: dict[str, Any] = {
                "case": case["case"], "deterministic": case["deterministic"],
                "n_simulated": len(sims), "n_measured": len(meas),
                "simulated": float(np.mean(sims)) if sims else None, "measured": float(np.mean(meas)),
                "simulated_values": sims, "measured_values": meas,
                "difference": float(np.mean(sims) - np.mean(meas)) if sims else None,
                "relative_error_percent": (abs(float(np.mean(sims)) - float(np.mean(meas))) / abs(float(np.mean(meas)))
                                           * 100.0 if sims and np.mean(meas) else None),
                "stats": None,
            }
            if not sims:
                row["error"] = "no completed run"
            elif len(sims) < 2 and len(meas) < 2:
                row["error"] = "one simulated and one measured value: no test of its own"
            else:
                try:
                    row["stats"] = verify(sims, meas, tolerance=cmp.tolerance, alpha=ver.alpha)
                except DoeStrawError as exc:
                    row["error"] = str(exc)
            rows.append(row)
        entry: dict[str, Any] = {"source": cmp.source, "tolerance": cmp.tolerance, "pairs": rows, "stats": None,
                                 "scope": None, "all_cases_equivalent": None}
        usable = [r for r in rows if r["simulated"] is not None]
        try:
            if len(rows) >= 2 and len(usable) >= 2:
                entry["stats"] = verify([r["simulated"] for r in usable], [r["measured"] for r in usable],
                                        tolerance=cmp.tolerance, alpha=ver.alpha, paired=True)
                entry["scope"] = "cases"
            elif len(usable) == 1 and usable[0]["stats"] is not None:
                # one case (or one case left with completed runs): its own test
                entry["stats"] = usable[0]["stats"]
                entry["scope"] = "case"
            else:
                entry["error"] = (rows[0].get("error") if len(rows) == 1 else
                                  f"only {len(usable)} case(s) with a completed run; the test across cases needs 2")
        except DoeStrawError as exc:
            entry["error"] = str(exc)
        if cmp.tolerance is not None and rows and all(r["stats"] is not None and _finite(r["stats"]["tost_p"])
                                                      for r in rows):
            entry["all_cases_equivalent"] = all(bool(r["stats"]["equivalent"]) for r in rows)
        if entry["stats"] is None:
            warnings_out.append(f"verification of {cmp.index}: {entry.get('error')}")
        compare[cmp.index] = entry
    failed = _failed_list(plan, runs, "verification")
    if failed:
        warnings_out.append(f"{len(failed)} verification run(s) failed and were left out of the comparison")
    return {"repeats": ver.repeats, "alpha": ver.alpha, "cases": cases, "compare": compare,
            "failed_runs": failed, "warnings": warnings_out}


# --- adaptive designs -----------------------------------------------------------------------------------
class _AdaptiveEvaluator:
    """``evaluate(points)`` for :func:`doe_straw.adaptive.adaptive_design`: every point a normal run.

    Each call plans one run per point and repeat (seeds as in :func:`plan_design`: replicate
    *j* of a point, repeat *r* -> ``seed + j * repeats + r``), links the whole design so far to
    the step in the store, brings the new runs to ``complete`` or ``failed`` through
    :func:`run_batch` (a completed run is never repeated: on a resumed campaign the design is
    replayed from the stored results) and returns one row per distinct run with its point
    (``point``, :data:`doe_straw.adaptive.REPLICATE_COLUMN`) and the value of each target index
    (NaN for a failed run), so that the Gaussian process sees the scatter of the repeats.
    """

    def __init__(self, campaign, step: Step, store: Store, executor, owner, info, base, retry_failed, progress):
        self.campaign, self.step, self.store, self.executor = campaign, step, store, executor
        self.owner, self.info, self.base = owner, info, base
        self.retry_failed, self.progress = retry_failed, progress
        self.plan: list[PlannedRun] = []
        self.runs: dict[str, dict] = {}
        self.n_points = 0
        self.calls = 0
        self._seen: dict[tuple, int] = {}
        self._seed0 = int(step.resolved_options.get("seed", 0)) if step.seeded else None

    def __call__(self, points):
        import pandas as pd

        from ..adaptive import REPLICATE_COLUMN
        from .config import _round

        step, names = self.step, self.step.factor_names
        new: list[PlannedRun] = []
        for row in points.to_dict(orient="records"):
            values = {n: _round(row[n]) for n in names}
            tup = tuple(values[n] for n in names)
            occurrence = self._seen.get(tup, 0)
            self._seen[tup] = occurrence + 1
            self.n_points += 1
            for r in range(step.repeats):
                opts = dict(step.resolved_options)
                if self._seed0 is not None:
                    opts["seed"] = self._seed0 + occurrence * step.repeats + r
                spec = _spec(self.campaign, step, opts, {**self.base, **values}, self.info)
                new.append(PlannedRun(self.n_points, r, spec, spec.key(), values))
        self.plan += new
        self.store.add_runs((p.key, p.spec.identity()) for p in new)
        self.store.link_runs(self.campaign.name, step.name, "design",
                             [(p.point, p.repeat, p.key) for p in self.plan])
        what = "initial design" if self.calls == 0 else f"adaptive batch {self.calls}"
        self.calls += 1
        runs = run_batch(self.store, [p.spec for p in new], self.executor, owner=self.owner,
                         retry_failed=self.retry_failed, progress=self.progress,
                         desc=f"[{step.position + 1}/{len(self.campaign.steps)}] {step.name} {what}")
        self.runs.update(runs)
        # one row per distinct run of each point (its replicates), NaN for a failed run or a
        # missing value: the Gaussian process is fitted to the runs, not to their mean
        first = new[0].point if new else 0
        rows = []
        for point in range(first, self.n_points + 1):
            keys = list(dict.fromkeys(p.key for p in new if p.point == point))
            for key in keys:
                r = runs[key]
                row = {REPLICATE_COLUMN: point - first}
                for t in step.targets:
                    v = (r["indices"] or {}).get(t.index) if r["state"] == "complete" else None
                    row[t.index] = float(v) if _finite(v) else math.nan
                rows.append(row)
        return pd.DataFrame(rows, columns=[REPLICATE_COLUMN] + [t.index for t in step.targets])


def _adaptive_rows(step: Step, plan: list[PlannedRun], runs: dict, points: list[dict]) -> list[dict]:
    """Design rows of an adaptive step: as :func:`_design_rows`, with the point's ``source``,
    ``batch`` and ``acquisition`` score."""
    rows = []
    for p in plan:
        r = runs[p.key]
        coded = {}
        for n, lo, hi in step.factors:
            coded[f"{n}_coded"] = (p.values[n] - (lo + hi) / 2.0) / ((hi - lo) / 2.0)
        info = points[p.point - 1] if p.point - 1 < len(points) else {}
        rows.append({"point": p.point, "repeat": p.repeat, "seed": p.spec.seed, **p.values, **coded,
                     "source": info.get("source"), "batch": info.get("batch"),
                     "acquisition": info.get("acquisition"),
                     "run_key": p.key, "state": r["state"], "indices": r["indices"],
                     "error": None if r["state"] != "failed" else f"{r['error_type']}: {r['error_message']}"})
    return rows


def _run_adaptive(campaign, step: Step, store: Store, executor, owner, info, base, retry_failed, progress, log,
                  result: dict) -> dict:
    """Run the design of an adaptive step (:func:`doe_straw.adaptive.adaptive_design`); fill ``result``.

    The design is a deterministic function of the responses (same seed, same runs, same
    choices), so it is simply run again from its initial design on every ``run``: the runs
    already in the store are not repeated but read back, the design retraces its steps up to
    where it was interrupted and goes on from there, and a completed step adds no run.

    Returns the calibrated values; raises :class:`StepFailed` (with ``result`` filled as far as
    it got) when too few runs gave a value, no point of the fitted model reaches the targets,
    or a target is out of reach with confidence.
    """
    from ..adaptive import adaptive_design
    from ..factors import Factor, FactorSpace
    from .store import _clean

    a = step.adaptive
    space = FactorSpace([Factor(k, lo, hi) for k, lo, hi in step.factors])
    evaluate = _AdaptiveEvaluator(campaign, step, store, executor, owner, info, base, retry_failed, progress)
    if step.verification is None:
        store.unlink_phase(campaign.name, step.name, "verification")
    spread = {t.index: t.spread for t in step.targets if t.spread is not None} or None
    gp_options = {k: v for k, v in step.surrogate_options.items() if k != "random_state"}

    def design_entry(ad=None) -> dict:
        points = [] if ad is None else ad.runs.to_dict(orient="records")
        return {"type": "adaptive", "arguments": step.design, "initial": a["initial"], "n_initial": a["n_initial"],
                "tolerance": a["tolerance"], "max_runs": a["max_runs"], "batch_size": a["batch_size"],
                "seed": a["seed"], "n_points": evaluate.n_points,
                "n_distinct_runs": len({p.key for p in evaluate.plan}),
                "rows": _adaptive_rows(step, evaluate.plan, evaluate.runs, points)}

    result.update(surrogate={"name": "gp", "options": step.surrogate_options},
                  targets=[t.to_dict() for t in step.targets], min_runs=step.min_runs)
    try:
        ad = adaptive_design(
            evaluate, space, {t.index: t.value for t in step.targets},
            initial_design=step.design_table[step.factor_names].copy(), tolerance=a["tolerance"],
            max_runs=a["max_runs"], seed=a["seed"], acquisition=a["acquisition"], batch_size=a["batch_size"],
            locate=a["locate"], confidence=a["confidence"], spread=spread, rule=step.rule,
            reference=step.reference, gp_options=gp_options,
            log=lambda line: _say(log, f"step {step.name}: adaptive design {line}"))
    except DoeStrawError as exc:
        result["design"] = design_entry()
        result["failed_runs"] += _failed_list(evaluate.plan, evaluate.runs, "design")
        raise StepFailed(f"step {step.name!r}: the adaptive design failed after {evaluate.n_points} point(s): "
                         f"{exc}" + (" Fix the cause and run again with --retry-failed."
                                     if result["failed_runs"] else "")) from None
    plan, runs = evaluate.plan, evaluate.runs
    result["design"] = design_entry(ad)
    result["adaptive"] = _clean(ad.to_dict())
    result["failed_runs"] += _failed_list(plan, runs, "design")
    if result["failed_runs"]:
        result["warnings"].append(f"{len(result['failed_runs'])} design run(s) failed")
    n_distinct = result["design"]["n_distinct_runs"]
    _say(log, f"step {step.name}: adaptive design: {ad.n_runs} point(s) ({ad.n_initial} initial + {ad.n_adaptive} "
              f"added), {n_distinct} DEM run(s); {'converged' if ad.converged else 'not converged'}: "
              f"{ad.stop_reason}")
    # runs that gave a value of every target: as many as the fit needs?
    usable = {p.key for p in plan if runs[p.key]["state"] == "complete"
              and all(_finite((runs[p.key]["indices"] or {}).get(t.index)) for t in step.targets)}
    if ad.models:
        result["fit"] = {idx: m.to_dict() for idx, m in ad.models.items()}
        result["fit_runs"] = {idx: int(m.n_samples_) for idx, m in ad.models.items()}
    if len(usable) < step.min_runs:
        raise StepFailed(f"step {step.name!r}: only {len(usable)} of {n_distinct} design runs gave a finite value "
                         f"of every target; the fit needs at least {step.min_runs} (min_runs). "
                         "Fix the cause and run again with --retry-failed.")
    if ad.inversion is not None:
        result["inversion"] = ad.inversion.to_dict()
    if not ad.converged and ad.stop_reason.startswith("a target is out of reach"):
        raise StepFailed(f"step {step.name!r}: the adaptive design stopped after {ad.n_runs} point(s): "
                         f"{ad.stop_reason}. Widen the factor ranges or check the target.")
    if ad.solution is None or ad.inversion is None:
        raise StepFailed(f"step {step.name!r}: the adaptive design ended with no point of the fitted Gaussian "
                         f"process reaching the targets inside the factor ranges ({ad.stop_reason}). Widen the "
                         f"factor ranges, check the target, or raise max_runs.")
    if not ad.converged:
        result["warnings"].append(f"the adaptive design stopped before the target was located within the "
                                  f"tolerance ({ad.stop_reason}); the calibrated value is its best estimate")
    solution = {k: _round10(v) for k, v in ad.solution.items()}
    result["calibrated"] = solution
    result["ci"], ci_warning = step_interval(step, ad.models, space, ad.inversion)
    if ci_warning:
        result["warnings"].append(ci_warning)
    shown = ", ".join(f"{k} = {v:.6g}" for k, v in solution.items())
    _say(log, f"step {step.name}: {shown} ({ad.inversion.explanation})")
    return solution


# --- the campaign ------------------------------------------------------------------------------------
def _g(x, spec: str = ".4g") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def interval_text(ci: dict | None) -> str:
    """The intervals of a step's ``ci`` entry as one line, e.g. ``"95 % CI: a in [0.358, 0.366]
    (1000 draws, 0 without a root in the region)"``; ``"n/a"`` for a result without an interval
    (a store written before intervals existed)."""
    if not ci or not ci.get("intervals"):
        return "n/a"
    level = _g(100.0 * ci["level"], "g")
    parts = ", ".join(f"{k} in [{_g(lo, '.4g')}, {_g(hi, '.4g')}]" for k, (lo, hi) in ci["intervals"].items())
    return f"{level} % CI: {parts} ({ci.get('n_boot')} draws, {ci.get('n_failed')} without a root in the region)"


def verification_summary(entry: dict) -> str:
    """One line for a compared index of a step result (``verification.compare[index]``):
    the method and sample sizes, the mean difference with its ``1 - 2 alpha`` interval, the
    equivalence verdict and the power (the log of ``run`` and the text of ``status``)."""
    st = entry.get("stats")
    if not st:
        return f"no statistics ({entry.get('error') or 'not run'})"
    if entry.get("scope") == "cases":
        what = f"{st['method']} across {st['n']} cases (case mean differences)"
    else:
        what = f"{st['method']}, {st['n_simulated']} simulated vs {st['n_measured']} measured"
    text = (f"{what}: mean difference {_g(st['mean_difference'])} ({_g(st['ci_level'] * 100, '.0f')} % CI "
            f"{_g(st['ci_low'])} to {_g(st['ci_high'])}), relative error {_g(st['relative_error_percent'], '.3g')} %, "
            f"t-test p = {_g(st['p'], '.3g')}")
    if "equivalent" in st:
        text += (f"; equivalent within ±{st['tolerance']:g}: {'yes' if st['equivalent'] else 'no'} "
                 f"(TOST p = {_g(st['tost_p'], '.3g')}, power {_g(st.get('power'), '.2f')}")
        reps = st.get("repeats_for_80_power")
        if st["method"] != "paired-tost":
            text += f", repeats for 80 %: {reps if reps is not None else 'not reachable'}"
        text += ")"
        if entry.get("all_cases_equivalent") is not None and entry.get("scope") == "cases":
            text += f"; every case equivalent: {'yes' if entry['all_cases_equivalent'] else 'no'}"
    return text


def _say(log, text: str) -> None:
    if log is not None:
        log(text)


def _backend_info(campaign: Campaign, backend: str | None) -> dict:
    name = backend or campaign.backend
    options = dict(campaign.backend_options) if name == campaign.backend else {}
    plugins = load_plugins()
    b = make_backend(name, options)
    if hasattr(b, "available") and not b.available():
        raise BackendError(f"backend {name!r} is not available here.")
    return {"name": name, "options": options, "version": str(b.version()), "plugins": plugins}


def _step_parameters(campaign: Campaign, step: Step, calibrated: dict[str, dict]) -> tuple[dict, dict]:
    base = dict(campaign.base_parameters)
    fixed_out = {}
    for k, x in step.fixed.items():
        if isinstance(x, FromStep):
            val = calibrated[x.step][k]
            fixed_out[k] = {"value": val, "from": x.step}
        else:
            val = x
            fixed_out[k] = {"value": val, "from": None}
        base[k] = val
    return base, fixed_out


def run_campaign(campaign: Campaign, *, store_path: str | Path | None = None, backend: str | None = None,
                 workers: int | None = None, scheduler: str | None = None, retry_failed: bool = False,
                 progress: bool | None = None, log: Callable[[str], None] | None = None) -> dict:
    """Run (or resume) every step of ``campaign``; returns the status dict.

    Parameters
    ----------
    store_path, backend, workers, scheduler
        Override the campaign file's ``execution.store``, ``backend.name``,
        ``execution.workers`` and ``execution.scheduler``.  A backend given here that differs
        from the file's takes no options.
    retry_failed : bool
        Run failed runs again instead of reporting them.
    progress : bool or None
        Progress bars on stderr (None: only when stderr is a terminal).
    log : callable, optional
        Receives one line of text per event (``print`` in the CLI).
    """
    info = _backend_info(campaign, backend)
    workers = campaign.workers if workers is None else int(workers)
    if workers < 1:
        raise ConfigError(f"--workers must be an integer >= 1; got {workers}.")
    scheduler = scheduler if scheduler is not None else campaign.scheduler
    path = Path(store_path) if store_path is not None else campaign.store_path
    store = Store(path)
    executor = None
    try:
        store.register_campaign(campaign.name, str(campaign.path) if campaign.path else None, campaign.raw)
        executor = make_executor(workers, scheduler)
        owner = new_owner()
        _say(log, f"campaign {campaign.name}: {len(campaign.steps)} steps on backend {info['name']} "
                  f"({info['version']}), {executor.describe()}; store {path}")
        calibrated: dict[str, dict] = {}
        for step in campaign.steps:
            ok = _run_step(campaign, step, store, executor, owner, info, calibrated, retry_failed, progress, log)
            if not ok:
                later = [s.name for s in campaign.steps if s.position > step.position]
                if later:
                    _say(log, f"campaign stopped at step {step.name}; not run: {', '.join(later)}")
                break
        return campaign_status(campaign, store=store)
    finally:
        if executor is not None:
            executor.close()
        store.close()


def _run_step(campaign, step: Step, store: Store, executor, owner, info, calibrated, retry_failed, progress,
              log) -> bool:
    base, fixed_out = _step_parameters(campaign, step, calibrated)
    result: dict[str, Any] = {
        "step": step.name, "test": step.test, "kind": "calibration" if step.calibrates else "verification",
        "options": step.resolved_options, "fixed": fixed_out, "repeats": step.repeats,
        "factors": {k: [lo, hi] for k, lo, hi in step.factors}, "warnings": [], "failed_runs": [],
        "backend": {"name": info["name"], "version": info["version"]},
    }
    store.set_step(campaign.name, step.name, step.position, "running", step.config_hash, None)
    solution: dict = {}
    try:
        if step.calibrates and step.adaptive is not None:
            solution = _run_adaptive(campaign, step, store, executor, owner, info, base, retry_failed, progress,
                                     log, result)
            calibrated[step.name] = solution
        elif step.calibrates:
            plan = plan_design(campaign, step, base, info)
            store.add_runs((p.key, p.spec.identity()) for p in plan)
            store.link_runs(campaign.name, step.name, "design", [(p.point, p.repeat, p.key) for p in plan])
            if step.verification is None:
                store.unlink_phase(campaign.name, step.name, "verification")
            runs = run_batch(store, [p.spec for p in plan], executor, owner=owner, retry_failed=retry_failed,
                             desc=f"[{step.position + 1}/{len(campaign.steps)}] {step.name} design",
                             progress=progress)
            result.update(design={"type": step.design.get("type"), "arguments": step.design,
                                  "n_points": len(step.design_table), "n_distinct_runs": len({p.key for p in plan}),
                                  "rows": _design_rows(step, plan, runs)},
                          surrogate={"name": step.surrogate, "options": step.surrogate_options},
                          targets=[t.to_dict() for t in step.targets], min_runs=step.min_runs)
            result["failed_runs"] += _failed_list(plan, runs, "design")
            if result["failed_runs"]:
                result["warnings"].append(f"{len(result['failed_runs'])} design run(s) failed")
            analysis = analyse_design(step, plan, runs)
            ci_warning = analysis.pop("ci_warning", None)
            if ci_warning:
                result["warnings"].append(ci_warning)
            result.update(analysis)
            solution = analysis["calibrated"]
            calibrated[step.name] = solution
            inv = analysis["inversion"]
            shown = ", ".join(f"{k} = {v:.6g}" for k, v in solution.items())
            _say(log, f"step {step.name}: {shown} ({inv['explanation']})")
        if result.get("ci"):
            _say(log, f"step {step.name}: {interval_text(result['ci'])}")
        params = {**base, **solution}
        result["parameters"] = params
        result["calibrated"] = solution
        if step.verification is not None:
            vplan = plan_verification(campaign, step, params, info)
            store.add_runs((p.key, p.spec.identity()) for p in vplan)
            store.link_runs(campaign.name, step.name, "verification", [(p.point, p.repeat, p.key) for p in vplan])
            vruns = run_batch(store, [p.spec for p in vplan], executor, owner=owner, retry_failed=retry_failed,
                              desc=f"[{step.position + 1}/{len(campaign.steps)}] {step.name} verification",
                              progress=progress)
            ver = analyse_verification(step, vplan, vruns)
            result["verification"] = ver
            result["failed_runs"] += ver["failed_runs"]
            result["warnings"] += ver["warnings"]
            for idx, entry in ver["compare"].items():
                if entry.get("stats"):
                    _say(log, f"step {step.name}: verification of {idx}: {verification_summary(entry)}")
        for f in result["failed_runs"]:
            _say(log, f"step {step.name}: {f['phase']} point {f['point']} failed: {f['error_type']}: {f['message']}")
    except StepFailed as exc:
        result["error"] = str(exc)
        store.set_step(campaign.name, step.name, step.position, "failed", step.config_hash, result, str(exc))
        _say(log, f"step {step.name} FAILED: {exc}")
        return False
    store.set_step(campaign.name, step.name, step.position, "complete", step.config_hash, result)
    return True


# --- status -------------------------------------------------------------------------------------------
def campaign_status(campaign: Campaign, *, store_path: str | Path | None = None, store: Store | None = None) -> dict:
    """Steps and runs by state, and the calibrated parameters, from the store.

    Returns
    -------
    dict with keys ``campaign``, ``store``, ``steps`` (name -> {``state``, ``runs_done``,
    ``runs_total``, ``runs_by_state``, ``config_changed``, ``result``}), ``parameters``
    (calibrated values, ``<pair>.<name>`` -> float), ``parameter_steps`` (key -> step),
    ``parameters_ci`` (key -> [low, high], the step's confidence interval of that value, None
    for a stored result without one) and ``parameters_ci_level`` (the level of those
    intervals; None when there is none; a dict key -> level if steps differ).
    """
    path = Path(store_path) if store_path is not None else (store.path if store is not None else campaign.store_path)
    own = store is None
    if store is None:
        if not path.exists():
            store = None
        else:
            store = Store(path)
    try:
        stored = store.get_steps(campaign.name) if store is not None else {}
        steps_out: dict[str, dict] = {}
        params: dict[str, float] = {}
        sources: dict[str, str] = {}
        params_ci: dict[str, list | None] = {}
        ci_levels: dict[str, float] = {}
        for step in campaign.steps:
            s = stored.get(step.name)
            links = store.step_links(campaign.name, step.name) if store is not None else []
            by_state = {k: 0 for k in STATES}
            seen = {}
            phases = set()
            for ln in links:
                seen[ln["run_key"]] = ln["state"]
                phases.add(ln["phase"])
            for st in seen.values():
                by_state[st] += 1
            total = len(seen)
            if "design" not in phases and step.calibrates:
                total += step.planned_design_runs
                by_state["waiting"] += step.planned_design_runs
            if "verification" not in phases and step.verification is not None:
                total += step.planned_verification_runs
                by_state["waiting"] += step.planned_verification_runs
            state = s["state"] if s else "waiting"
            result = s["result"] if s else None
            steps_out[step.name] = {
                "state": state, "runs_done": by_state["complete"], "runs_total": total, "runs_by_state": by_state,
                "config_changed": bool(s) and s["config_hash"] != step.config_hash, "result": result,
            }
            if state == "complete" and result:
                ci = result.get("ci") or {}
                for k, v in (result.get("calibrated") or {}).items():
                    params[k] = v
                    sources[k] = step.name
                    iv = (ci.get("intervals") or {}).get(k)
                    params_ci[k] = list(iv) if iv else None
                    if iv:
                        ci_levels[k] = ci.get("level")
                    else:
                        ci_levels.pop(k, None)
        levels = set(ci_levels.values())
        level = (None if not levels else next(iter(levels)) if len(levels) == 1 else dict(ci_levels))
        return {"campaign": campaign.name, "store": str(path), "steps": steps_out, "parameters": params,
                "parameter_steps": sources, "parameters_ci": params_ci, "parameters_ci_level": level}
    finally:
        if own and store is not None:
            store.close()
