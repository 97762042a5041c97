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


CALIBRATED_DIGITS = 5
"""Significant digits of a calibrated value as it is stored, reported and enters later runs.

The inversion's last digits are solver noise: on the quick example's pile step, changing the
design's angles by at most one unit in the last place (what another CPU's BLAS kernels do to a
fit) moved the level-set solution over a range of 4e-8 (mu_s) and 1.1e-7 (mu_r) of its value
in 20 trials (the final SLSQP polish stops at its tolerance, and finite-difference Jacobians
turn last-bit differences into such changes).  A pile is chaotic in its parameters, so a
verification run at a value differing in the ninth digit is another pile.  At 5 digits (a
hundred-thousandth of the value, more than two orders below the confidence intervals of the
calibrated values) two machines agree unless the exact solution lies within that noise of a
rounding boundary: a chance of about 1 in 1 000 (mu_s) to 1 in 250 (mu_r) per value there."""


def _round_calibrated(v: float) -> float:
    return float(f"{float(v):.{CALIBRATED_DIGITS}g}")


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
    seed0 = int(step.resolved_options.get("seed", 0)) if step.seeded else None
    return _plan_table(campaign, step, base, backend, step.design_table, seed0)


def _plan_table(campaign: Campaign, step: Step, base: dict, backend: dict, table, seed0: int | None
                ) -> list[PlannedRun]:
    """One run per row of a design ``table`` and repeat; replicate *j* of a point, repeat *r*
    on seed ``seed0 + j * repeats + r`` (no seed when ``seed0`` is None)."""
    out = []
    seen: dict[tuple, int] = {}
    names = step.factor_names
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


def plan_verification(campaign: Campaign, step: Step, params: dict, backend: dict,
                      repeats: dict | None = None) -> list[PlannedRun]:
    """``verification.repeats`` runs per case, repeat *r* on ``seed + r``; a deterministic case
    (:meth:`~doe_straw.campaign.config.Step.deterministic`: no seeded random fill, no pose
    jitter) is one run (repeat 0, the case's own seed), since its repeats would be the same
    run under different seeds.  ``repeats`` (case number -> runs) raises the runs of noisy
    cases (the power calculation of :func:`_verify`)."""
    out = []
    ver = step.verification
    for c, opts0 in enumerate(ver.options):
        n = step.verification_runs_per_case(opts0)
        if repeats and not step.deterministic(opts0):
            n = max(n, int(repeats.get(c + 1, n)))
        for r in range(n):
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


def _alpha(step: Step) -> float:
    return step.verification.alpha if step.verification is not None else 0.05


def mean_half_width(model, x: dict, names: list[str], level: float = 0.95) -> float | None:
    """Half-width of the ``level`` confidence interval of a polynomial surrogate's mean
    response at the point ``x`` (the fit's own uncertainty, t with the residual degrees of
    freedom); None for a model without a coefficient covariance (a Gaussian process)."""
    from scipy import stats as sps
    from surrogates.polynomial import design_matrix

    res = getattr(model, "results_", None)
    if res is None or res.df_residual < 1:
        return None
    X = np.array([[float(x[n]) for n in names]])
    D = design_matrix(model.coding_.code(X), model.exponents_)
    cov = np.asarray(res.cov_params("coded"), float)
    var = float(D[0] @ cov @ D[0])
    if not math.isfinite(var) or var < 0:
        return None
    return float(sps.t.ppf(0.5 + level / 2.0, res.df_residual) * math.sqrt(var))


def analyse_design(step: Step, plan: list[PlannedRun], runs: dict, *, region: list | None = None,
                   choose: bool | None = None) -> dict:
    """Fit a surrogate per target index and invert to the targets.

    ``region`` (key, low, high per factor; default the step's factors) is where the fit and
    the inversion are made: only runs inside it are fitted (a refinement round's box), and
    the factors are coded by it.  ``choose``: True fits the step's alternatives and
    transforms too and keeps the one with the best predicted R^2
    (:func:`doe_straw.model_choice.choose_surrogate`); None does so only when the step's own
    surrogate shows a significant lack of fit (p < alpha); False never.

    Returns ``{"fit": {index: surrogate.to_dict()}, "fit_runs": {index: n}, "inversion":
    InversionResult.to_dict(), "calibrated": {key: value}, "ci": {...} or None,
    "model_choice": {index: {...}}, "mean_half_width": {index: float or None}}`` (``ci``:
    :func:`step_interval`; when it cannot be computed, ``ci`` is None and ``ci_warning`` says
    why; ``model_choice`` only for the indices where a choice was made;
    ``mean_half_width``: :func:`mean_half_width` at the solution).

    Raises
    ------
    StepFailed
        Fewer than ``step.min_runs`` usable runs for a target index, or an inversion error.
    """
    from surrogates import make_surrogate

    from ..factors import Factor, FactorSpace
    from ..inversion import invert
    from ..model_choice import choose_surrogate

    names = step.factor_names
    box = list(region) if region is not None else list(step.factors)
    bounds = {k: (lo, hi) for k, lo, hi in box}

    def inside(values: dict) -> bool:
        if region is None:
            return True
        return all(bounds[n][0] - 1e-12 * (1 + abs(bounds[n][0])) <= values[n]
                   <= bounds[n][1] + 1e-12 * (1 + abs(bounds[n][1])) for n in names)

    # one row per distinct run (identical runs of a deterministic test count once)
    distinct: dict[str, PlannedRun] = {}
    for p in plan:
        if inside(p.values):
            distinct.setdefault(p.key, p)
    failed = _failed_list(plan, runs, "design")
    models, fits, n_used, choices, half = {}, {}, {}, {}, {}
    ranges = [(lo, hi) for _, lo, hi in box]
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
        Xa, ya = np.array(X, dtype=float), np.array(y, dtype=float)
        model = make_surrogate(step.surrogate, factor_names=names, factor_ranges=ranges, **step.surrogate_options)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            model.fit(Xa, ya)
        lof = getattr(getattr(model, "results_", None), "lack_of_fit_p", math.nan)
        why = None
        if choose:
            why = "refinement round"
        elif choose is None and _finite(lof) and lof < _alpha(step):
            why = f"lack of fit of the {step.surrogate} fit is significant (p = {lof:.3g} < alpha {_alpha(step):g})"
        if why and (step.alternatives or any(t != "none" for t in step.transforms)):
            try:
                mc = choose_surrogate(Xa, ya, factor_names=names, factor_ranges=ranges,
                                      surrogates=[step.surrogate, *step.alternatives], transforms=step.transforms,
                                      options=step.surrogate_options, why=why)
                model = mc.model
                choices[tg.index] = mc.to_dict()
            except DoeStrawError as exc:
                choices[tg.index] = {"chosen": None, "candidates": [], "reason": f"{why}: {exc}"}
        models[tg.index] = model
        fits[tg.index] = model.to_dict()
    space = FactorSpace([Factor(k, lo, hi) for k, lo, hi in box])
    spread = {t.index: t.spread for t in step.targets if t.spread is not None} or None
    try:
        inv = invert(models, space, {t.index: t.value for t in step.targets}, spread=spread, rule=step.rule,
                     reference=step.reference)
    except DoeStrawError as exc:
        raise StepFailed(f"step {step.name!r}: the inversion failed: {exc}") from None
    calibrated = {k: _round_calibrated(v) for k, v in inv.solution.items()}
    for idx, m in models.items():
        half[idx] = mean_half_width(m, calibrated, names)
    ci, ci_warning = step_interval(step, models, space, inv)
    out = {"fit": fits, "fit_runs": n_used, "inversion": inv.to_dict(), "calibrated": calibrated, "ci": ci,
           "model_choice": choices, "mean_half_width": half}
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
    solution = {k: _round_calibrated(v) for k, v in ad.solution.items()}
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
        else:
            pairs = st.get("pairs_for_80_power")
            text += f", cases for 80 %: {pairs if pairs is not None else 'not reachable'}"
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
    return backend_info(name, options)


def backend_info(name: str, options: dict) -> dict:
    """Name, options, version and plugins of a backend (instantiated once to read its version)."""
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
                 progress: bool | None = None, log: Callable[[str], None] | None = None,
                 refine: bool = True) -> dict:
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
    refine : bool
        Refine calibration steps that do not verify (their ``refine`` settings); False runs
        no refinement round and reports each step as its own design left it.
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
            ok = _run_step(campaign, step, store, executor, owner, info, calibrated, retry_failed, progress, log,
                           refine)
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


def repeats_by_power(ver: dict, alpha: float, max_repeats: int) -> dict[int, int]:
    """Case number -> simulated repeats for the noisy cases of an analysed verification
    (:func:`analyse_verification`) that are not equivalent, show no significant difference
    (p >= alpha) and would reach 80 % power with more repeats, at most ``max_repeats``
    (the largest number any compared index of the case asks for)."""
    more: dict[int, int] = {}
    for entry in ver["compare"].values():
        for row in entry["pairs"]:
            st = row.get("stats") or {}
            n_need = st.get("repeats_for_80_power")
            if (row.get("deterministic") or st.get("equivalent") is not False or n_need is None
                    or not _finite(st.get("p")) or st["p"] < alpha):
                continue
            if row["n_simulated"] < n_need <= max_repeats:
                more[row["case"]] = max(more.get(row["case"], 0), int(n_need))
    return more


def _verify(campaign, step: Step, store: Store, executor, owner, info, params: dict, round_no: int,
            retry_failed, progress) -> dict:
    """The verification runs at ``params`` (linked as round ``round_no``) and their analysis.

    Repeats by power: where a noisy case is not equivalent, shows no significant difference
    (t-test p >= alpha: too few runs to decide, not a detected bias) and the power calculation
    of :func:`doe_straw.stats.verify` finds that ``n`` simulated repeats would give 80 %
    power with ``n`` at most ``verification.max_repeats``, the case is run ``n`` times and
    analysed again (once; the added runs are ordinary runs of the store).  Where the cap
    cannot reach 80 % power the analysis keeps the power it has and the repeats that would
    be needed (``repeats_for_80_power``, None when no number of simulated repeats is enough).
    """
    ver_cfg = step.verification
    what = "verification" if round_no == 0 else f"refinement {round_no} verification"

    def run(repeats):
        vplan = plan_verification(campaign, step, params, info, repeats)
        store.add_runs((p.key, p.spec.identity()) for p in vplan)
        store.link_runs(campaign.name, step.name, "verification", [(p.point, p.repeat, p.key) for p in vplan],
                        round_no=round_no)
        vruns = run_batch(store, [p.spec for p in vplan], executor, owner=owner, retry_failed=retry_failed,
                          desc=f"[{step.position + 1}/{len(campaign.steps)}] {step.name} {what}", progress=progress)
        return analyse_verification(step, vplan, vruns)

    ver = run(None)
    more = repeats_by_power(ver, ver_cfg.alpha, ver_cfg.max_repeats)
    if more:
        ver = run(more)
        ver["repeats_by_power"] = {str(c): n for c, n in sorted(more.items())}
    return ver


def _verify_elsewhere(campaign, step: Step, store: Store, executor, owner, params: dict, retry_failed, progress,
                      log) -> dict:
    """The verification cases on ``verification.backend`` (calibrate here, check there): the
    same cases, repeats and statistics at the final calibrated values, runs linked as phase
    ``other-verification``.  Reported beside the calibration backend's verdict, which alone
    decides refinement."""
    name, options = step.verification.backend
    info = backend_info(name, dict(options))
    vplan = plan_verification(campaign, step, params, info)
    store.add_runs((p.key, p.spec.identity()) for p in vplan)
    store.link_runs(campaign.name, step.name, "other-verification", [(p.point, p.repeat, p.key) for p in vplan])
    vruns = run_batch(store, [p.spec for p in vplan], executor, owner=owner, retry_failed=retry_failed,
                      desc=f"[{step.position + 1}/{len(campaign.steps)}] {step.name} verification on {name}",
                      progress=progress)
    out = analyse_verification(step, vplan, vruns)
    out["backend"] = {"name": info["name"], "version": info["version"], "options": info["options"]}
    for idx, entry in out["compare"].items():
        if entry.get("stats"):
            _say(log, f"step {step.name}: verification of {idx} on {name}: {verification_summary(entry)}")
    return out


def refine_reasons(step: Step, analysis: dict, ver: dict | None) -> list[str]:
    """Why a calibration step is not done: each compared index whose verification differs
    significantly from the measurement (t-test p < alpha) and is not equivalent within its
    tolerance, each target whose fit shows a significant lack of fit
    (p < alpha), and each target whose fit's 95 % interval of the mean response at the
    solution is wider than that index's verification tolerance.  Empty: the step verifies."""
    alpha = _alpha(step)
    out = []
    tolerance = {}
    if ver is not None:
        for idx, e in ver["compare"].items():
            tolerance[idx] = e.get("tolerance")
            st = e.get("stats") or {}
            # a bias the runs detect (t-test p < alpha) is what moving the solution can mend; a
            # verification that only lacks the runs to decide gets repeats instead (_verify)
            if (e.get("tolerance") is not None and st.get("equivalent") is False and _finite(st.get("p"))
                    and st["p"] < alpha):
                out.append(f"the verification of {idx} differs from the measurement (mean difference "
                           f"{_g(st.get('mean_difference'))}, t-test p = {_g(st.get('p'), '.3g')}) and is not "
                           f"equivalent within ±{e['tolerance']:g} (TOST p = {_g(st.get('tost_p'), '.3g')})")
    for idx, f in (analysis.get("fit") or {}).items():
        p = f.get("lack_of_fit_p")
        if _finite(p) and p < alpha:
            out.append(f"the fit of {idx} shows a significant lack of fit (p = {p:.3g} < {alpha:g})")
    for idx, h in (analysis.get("mean_half_width") or {}).items():
        tol = tolerance.get(idx)
        if h is not None and tol is not None and h > tol:
            out.append(f"the fit's 95 % interval of the mean {idx} at the solution is ±{h:.3g}, wider than the "
                       f"tolerance ±{tol:g}")
    return out


def verification_verdict(ver: dict | None) -> bool | None:
    """True when every compared index with a tolerance is equivalent, False when one is not,
    None when none could be tested (or there is no verification)."""
    if ver is None:
        return None
    verdicts = [(e.get("stats") or {}).get("equivalent") for e in ver["compare"].values()
                if e.get("tolerance") is not None]
    verdicts = [v for v in verdicts if v is not None]
    if not verdicts:
        return None
    return all(bool(v) for v in verdicts)


#: seeds of refinement round k start at the step's seed + k * REFINE_SEED_OFFSET (a seeded test's
#: runs in a round are new replicates, never a design run's seed again)
REFINE_SEED_OFFSET = 1000


def refine_box(step: Step, solution: dict, shrink: float) -> list[tuple[str, float, float]]:
    """The box of a refinement round: the solution +- ``shrink`` times each factor's range,
    clipped to the range (key, low, high per factor, rounded as design values)."""
    from .config import _round

    out = []
    for k, lo, hi in step.factors:
        h = shrink * (hi - lo)
        c = min(max(float(solution[k]), lo), hi)
        a, b = _round(max(lo, c - h)), _round(min(hi, c + h))
        if not b > a:  # a solution on a range end: the box keeps its half-width inside the range
            a, b = (_round(lo), _round(lo + h)) if c - lo < hi - c else (_round(hi - h), _round(hi))
        out.append((k, a, b))
    return out


def plan_refine(campaign: Campaign, step: Step, base: dict, backend: dict, box, round_no: int) -> list[PlannedRun]:
    """One run per row and repeat of the step's design type over ``box``
    (:func:`~doe_straw.campaign.config.design_table_in`); seeds as :func:`plan_design`'s,
    offset by ``round_no * REFINE_SEED_OFFSET``."""
    from .config import design_table_in

    table = design_table_in(step, box)
    seed0 = (int(step.resolved_options.get("seed", 0)) + round_no * REFINE_SEED_OFFSET) if step.seeded else None
    return _plan_table(campaign, step, base, backend, table, seed0)


def _box_rows(step: Step, plan: list[PlannedRun], runs: dict, box) -> list[dict]:
    """Design rows of a refinement round (as :func:`_design_rows`, coded by the round's box)."""
    rows = []
    for p in plan:
        r = runs[p.key]
        coded = {f"{n}_coded": (p.values[n] - (lo + hi) / 2.0) / ((hi - lo) / 2.0) for n, lo, hi in box}
        rows.append({"point": p.point, "repeat": p.repeat, "seed": p.spec.seed, **p.values, **coded,
                     "run_key": p.key, "state": r["state"], "indices": r["indices"],
                     "error": None if r["state"] != "failed" else f"{r['error_type']}: {r['error_message']}"})
    return rows


def _choice_labels(analysis: dict) -> dict:
    from ..model_choice import candidate_label

    out = {}
    for idx, f in (analysis.get("fit") or {}).items():
        name = {"gp": "gp"}.get(f.get("model"), None)
        if name is None:
            name = {1: "linear", 2: "quadratic", 3: "cubic"}.get(f.get("degree"), "polynomial")
        out[idx] = candidate_label(name, f.get("factor_transforms") or (), f.get("factor_names") or ())
    return out


def _round_entry(round_no: int, box, n_runs: int, analysis: dict, ver: dict | None, reasons: list[str]) -> dict:
    return {"round": round_no, "box": {k: [lo, hi] for k, lo, hi in box}, "n_runs": n_runs,
            "fit_runs": analysis.get("fit_runs"), "surrogates": _choice_labels(analysis),
            "model_choice": analysis.get("model_choice") or {}, "calibrated": analysis.get("calibrated"),
            "ci": analysis.get("ci"), "mean_half_width": analysis.get("mean_half_width"),
            "verification": ({idx: {"equivalent": (e.get("stats") or {}).get("equivalent"),
                                    "summary": verification_summary(e)} for idx, e in ver["compare"].items()}
                             if ver is not None else None),
            "verified": verification_verdict(ver), "settled": not reasons, "reasons": reasons}


def _refine_step(campaign, step: Step, store: Store, executor, owner, info, base, plan, runs, analysis, ver,
                 result, retry_failed, progress, log) -> tuple[dict, dict | None]:
    """Refinement rounds of a calibration step until it verifies or its budget is spent.

    Round k: a design of the step's own type in :func:`refine_box` around the current
    solution (runs linked as phase ``refine``, round k), a fit of every run inside the box
    (earlier rounds' and the design's included) with the step's alternatives and transforms
    (:func:`doe_straw.model_choice.choose_surrogate`), the inversion inside the box, and the
    verification at the new solution (phase ``verification``, round k).  A round is run only
    when its planned runs fit in what is left of ``max_runs``.  Every round is a deterministic
    function of the stored runs, so a resumed campaign replays the rounds done and runs only
    what is missing.  Fills ``result["refinement"]``; returns the final analysis and
    verification.
    """
    settings = step.refine
    reasons = refine_reasons(step, analysis, ver)
    rounds = [_round_entry(0, step.factors, len({p.key for p in plan}), analysis, ver, reasons)]
    spent, k, stop = 0, 0, None
    all_plan = list(plan)
    rows = []
    while reasons:
        if k >= settings["max_rounds"]:
            stop = f"the {settings['max_rounds']} refinement round(s) allowed are spent"
            break
        box = refine_box(step, analysis["calibrated"], settings["shrink"])
        rplan = plan_refine(campaign, step, base, info, box, k + 1)
        n_ver = step.planned_verification_runs
        cost = len({p.key for p in rplan}) + n_ver
        if spent + cost > settings["max_runs"]:
            stop = (f"round {k + 1} needs {cost} run(s) and {settings['max_runs'] - spent} of max_runs "
                    f"{settings['max_runs']} are left")
            break
        k += 1
        _say(log, f"step {step.name}: refinement round {k}: " + "; ".join(reasons))
        store.add_runs((p.key, p.spec.identity()) for p in rplan)
        store.link_runs(campaign.name, step.name, "refine", [(p.point, p.repeat, p.key) for p in rplan], round_no=k)
        rruns = run_batch(store, [p.spec for p in rplan], executor, owner=owner, retry_failed=retry_failed,
                          desc=f"[{step.position + 1}/{len(campaign.steps)}] {step.name} refinement {k}",
                          progress=progress)
        spent += cost
        runs = {**runs, **rruns}
        all_plan += rplan
        failed = _failed_list(rplan, rruns, "refine")
        result["failed_runs"] += failed
        rows += [{**r, "round": k} for r in _box_rows(step, rplan, rruns, box)]
        try:
            new = analyse_design(step, all_plan, runs, region=box, choose=True)
        except StepFailed as exc:
            stop = f"round {k} could not be analysed ({exc}); the step keeps round {k - 1}'s solution"
            rounds.append({"round": k, "box": {n: [lo, hi] for n, lo, hi in box}, "n_runs": len({p.key for p in rplan}),
                           "error": str(exc), "verified": False, "reasons": reasons})
            break
        new_ver = None
        if step.verification is not None:
            new_ver = _verify(campaign, step, store, executor, owner, info, {**base, **new["calibrated"]}, k,
                              retry_failed, progress)
            result["failed_runs"] += new_ver["failed_runs"]
        analysis, ver = new, new_ver
        reasons = refine_reasons(step, analysis, ver)
        rounds.append(_round_entry(k, box, len({p.key for p in rplan}), analysis, ver, reasons))
        shown = ", ".join(f"{n} = {v:.6g}" for n, v in analysis["calibrated"].items())
        _say(log, f"step {step.name}: refinement round {k}: {shown} ({', '.join(_choice_labels(analysis).values())}); "
                  + ("settled" if not reasons else "not yet: " + "; ".join(reasons)))
    store.unlink_rounds_after(campaign.name, step.name, k)
    result["refinement"] = {"settings": dict(settings), "rounds": rounds, "n_rounds": k, "runs_added": spent,
                            "verified": verification_verdict(ver), "settled": not reasons,
                            "stop_reason": stop if reasons else None, "rows": rows}
    if reasons:
        result["warnings"].append(f"the step does not verify after {k} refinement round(s) ({stop}): "
                                  + "; ".join(reasons) + ". Its values are the last round's; widen max_runs or "
                                  "max_rounds, or check the model and the measurement.")
    return analysis, ver


def _run_step(campaign, step: Step, store: Store, executor, owner, info, calibrated, retry_failed, progress,
              log, refine: bool = True) -> bool:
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
        plan = runs = analysis = None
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
                          surrogate={"name": step.surrogate, "options": step.surrogate_options,
                                     "alternatives": step.alternatives, "transforms": step.transforms},
                          targets=[t.to_dict() for t in step.targets], min_runs=step.min_runs)
            result["failed_runs"] += _failed_list(plan, runs, "design")
            if result["failed_runs"]:
                result["warnings"].append(f"{len(result['failed_runs'])} design run(s) failed")
            analysis = analyse_design(step, plan, runs)
            solution = analysis["calibrated"]
            inv = analysis["inversion"]
            shown = ", ".join(f"{k} = {v:.6g}" for k, v in solution.items())
            _say(log, f"step {step.name}: {shown} ({inv['explanation']})")
            for idx, mc in analysis["model_choice"].items():
                _say(log, f"step {step.name}: model of {idx}: {mc['reason']}")
        ver = None
        if step.verification is not None:
            ver = _verify(campaign, step, store, executor, owner, info, {**base, **solution}, 0, retry_failed,
                          progress)
            result["failed_runs"] += ver["failed_runs"]
            for idx, entry in ver["compare"].items():
                if entry.get("stats"):
                    _say(log, f"step {step.name}: verification of {idx}: {verification_summary(entry)}")
        if analysis is not None:
            if refine and step.refine is not None:
                analysis, ver = _refine_step(campaign, step, store, executor, owner, info, base, plan, runs, analysis,
                                             ver, result, retry_failed, progress, log)
            else:
                store.unlink_rounds_after(campaign.name, step.name, 0)
                reasons = refine_reasons(step, analysis, ver)
                if reasons:
                    result["warnings"].append("the step does not verify (refinement "
                                              + ("is off for this run" if step.refine is not None else "is off")
                                              + "): " + "; ".join(reasons))
            if verification_verdict(ver) is False and not refine_reasons(step, analysis, ver):
                result["warnings"].append("the verification shows no significant difference from the measurement "
                                          "but is not equivalent within its tolerance: too few runs or measured "
                                          "sets to decide (see each index's power and repeats for 80 %)")
            ci_warning = analysis.pop("ci_warning", None)
            if ci_warning:
                result["warnings"].append(ci_warning)
            result.update(analysis)
            solution = analysis["calibrated"]
            calibrated[step.name] = solution
        if result.get("ci"):
            _say(log, f"step {step.name}: {interval_text(result['ci'])}")
        params = {**base, **solution}
        result["parameters"] = params
        result["calibrated"] = solution
        if ver is not None:
            result["verification"] = ver
            result["warnings"] += ver["warnings"]
        if step.verification is not None and step.verification.backend is not None:
            result["verification_other"] = _verify_elsewhere(campaign, step, store, executor, owner, params,
                                                             retry_failed, progress, log)
            result["failed_runs"] += result["verification_other"]["failed_runs"]
        else:
            store.unlink_phase(campaign.name, step.name, "other-verification")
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
    ``runs_total``, ``runs_by_state``, ``runs_by_phase`` (distinct runs linked as ``design``,
    ``refine``, ``verification``), ``refine_rounds`` (refinement rounds run), ``verified``
    (:func:`verification_verdict` of the step's final verification), ``verified_other`` (the
    same for its verification on ``verification.backend``), ``config_changed``, ``result``}), ``parameters``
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
            by_phase: dict[str, set] = {}
            rounds = 0
            for ln in links:
                seen[ln["run_key"]] = ln["state"]
                phases.add(ln["phase"])
                by_phase.setdefault(ln["phase"], set()).add(ln["run_key"])
                rounds = max(rounds, int(ln.get("round") or 0))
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
                "runs_by_phase": {ph: len(keys) for ph, keys in sorted(by_phase.items())},
                "refine_rounds": rounds,
                "verified": verification_verdict((result or {}).get("verification")),
                "verified_other": verification_verdict((result or {}).get("verification_other")),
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
