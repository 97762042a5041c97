"""The campaign report: one HTML page, its figures as PNG files and every table as CSV.

:func:`write_report` reads a campaign's results from its run store and writes, into one
output directory:

``index.html``
    A single page with inline CSS and no scripts or external resources; figures are PNG
    files in the same directory, referenced by relative path (so the directory is the
    report: copy or zip it whole).  Every table on the page links its CSV.
``steps.csv``, ``parameters.csv``
    The step summary (state, DEM runs, calibrated values, verdicts) and the final
    calibrated-parameter table, each value with the confidence interval its step stored
    (``ci``; "n/a" for a result stored without one).
``<step>_*.csv``
    Per step: ``design`` (design points and responses), ``replicates_centre`` (a step with
    replicated design points: the replicate SD of every index at the design centre),
    ``fixed``, ``fit_<index>_statistics``,
    ``fit_<index>_coefficients``, ``fit_<index>_anova`` (response surfaces), ``solution``,
    ``targets``, ``roots``, ``level_set``, ``verification_<index>_stats``,
    ``verification_<index>_pairs``, ``failed_runs``, ``adaptive_history``.
``fig_<step>_calibration.png``, ``fig_<step>_replicates.png``, ``fig_<step>_verification.png``,
``fig_<step>_adaptive.png``, ``fig_pile.png``
    The figures (see :mod:`doe_straw.report.figures`); with replicates, a one-factor
    calibration figure shows the mean ± SD of the replicates at each design point, and for
    two factors or more ``fig_<step>_replicates.png`` shows them against the fitted model.
    A calibration figure shows the confidence interval of the solution: a shaded band (one
    factor, slices), error bars at the chosen point and along the level-set curve (two).
``pile_<run_key>.npz``, ``pile_angles.csv``
    The sphere positions of the re-run verification pile (a cache: a second report reuses
    them instead of running the pile again) and its directional angles.

Where the data come from
------------------------
Everything but the pile comes from the SQLite run store (:class:`doe_straw.campaign.Store`):
the ``steps`` table holds each step's result JSON (design rows with their responses, the
fit summaries ``surrogate.to_dict()``, the inversion ``InversionResult.to_dict()``, the
verification statistics of :func:`doe_straw.stats.verify`, failed runs and warnings), the
``step_runs`` and ``runs`` tables say which distinct DEM runs each step needed and how long
they took.  Fitted curves and surfaces are evaluated from the stored coefficients (coded
units) for polynomial surrogates; a Gaussian process, whose fitted state is not stored, is
re-fitted to the step's stored runs with the step's surrogate options.

Replicate scatter comes from the same design rows: the distinct complete runs at the same
factor values (the repeats of a point on their seeds, the points a design places more than
once) are one design point's replicates (:func:`replicate_groups`).  A step with any
replicated point gets a table of each index's sample standard deviation (ddof = 1) at the
design centre (the centre points of a CCD, else the design point nearest the centre in
coded units) beside the SD pooled over every replicated point, and error bars (mean ± SD)
on its design/fit figures.

The store keeps macro indices, not particle positions, so the angle-of-repose figure re-runs
one verification run of the lifting-cylinder step (the first repeat of the first case; a
design run if the step has no verification) with exactly the stored identity (test,
options, parameters, material, backend and its options) on the backend the campaign ran
on, measures the pile from its particle positions and from a rendered side view, and states
whether the re-run reproduces the stored angle.  ``pile=False`` (``--no-pile``) skips it;
positions are cached in the output directory.

Adaptive steps
--------------
A step whose result has ``design.type == "adaptive"`` and an ``adaptive`` entry (the
:meth:`doe_straw.adaptive.AdaptiveResult.to_dict` layout) is reported as adaptive: the
number of runs it needed against the fixed design it replaces, why it stopped, and the
history of the solution.
"""

from __future__ import annotations

import html
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from ..errors import ConfigError, DataError, DoeStrawError

__all__ = ["write_report", "load_report_data", "build_report", "ReportData", "StepData", "unit_of", "fmt",
           "replicate_groups", "parameter_table", "parameters_csv", "table_csv"]


# =================================================================================================
# units and number formatting
# =================================================================================================
_UNIT_SUFFIXES = (
    ("_m_s", "m/s"), ("_deg_s", "deg/s"), ("_kg_m3", "kg/m³"), ("_mm", "mm"), ("_deg", "deg"),
    ("_ms", "ms"), ("_percent", "%"), ("_pa", "Pa"), ("_kg", "kg"), ("_m", "m"), ("_s", "s"),
    ("_j", "J"), ("_n", "N"),
)


def unit_of(name: str) -> str:
    """Unit of a quantity from its name: the suffix (``_mm``, ``_deg``, ``_m_s``...) or "-".

    Contact parameters (``<pair>.<name>``), coefficients, fractions and counts are
    dimensionless ("-").
    """
    low = name.lower()
    for suffix, unit in _UNIT_SUFFIXES:
        if low.endswith(suffix):
            return unit
    return "-"


def label(name: str) -> str:
    """``name (unit)``."""
    return f"{name} ({unit_of(name)})"


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def fmt(v, kind: str = "g4") -> str:
    """Text of a table cell.

    ``kind``: ``g4``/``g6`` significant digits, ``p`` a p-value (``< 0.0001`` below 1e-4),
    ``pct`` two decimals, ``int``, ``bool`` (yes/no), ``text``.  None and NaN give "–".
    """
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if kind == "text" or isinstance(v, str):
        return str(v)
    if kind == "bool" or isinstance(v, (bool, np.bool_)):
        return "yes" if bool(v) else "no"
    if not _is_num(v):
        return str(v)
    v = float(v)
    if not math.isfinite(v):
        return "–"
    if kind == "int":
        return f"{int(round(v))}"
    if kind == "p":
        return "< 0.0001" if v < 1e-4 else f"{v:.4f}"
    if kind == "pct":
        return f"{v:.2f}"
    digits = 6 if kind == "g6" else 4
    if v != 0 and (abs(v) >= 10 ** (digits + 1) or abs(v) < 1e-4):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


def _ci_of(result: Mapping | None) -> dict:
    """A step result's ``ci`` entry ({} for a result stored without one)."""
    return ((result or {}).get("ci") or {}) if isinstance(result, Mapping) else {}


def _interval_cell(ci: Mapping, key: str) -> str:
    """``"[low, high] (95 %)"`` of one factor, or "n/a"."""
    iv = (ci.get("intervals") or {}).get(key) if ci else None
    if not iv or None in iv:
        return "n/a"
    return f"[{fmt(iv[0], 'g4')}, {fmt(iv[1], 'g4')}] ({100 * ci['level']:g} %)"


def _interval_label(ci: Mapping) -> str:
    return (f"{100 * ci['level']:g} % CI (parametric bootstrap, {ci.get('n_boot')} draws)" if ci.get("level")
            else "confidence interval")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(text)).strip("_") or "x"


def _e(text) -> str:
    return html.escape(str(text), quote=True)


# =================================================================================================
# data
# =================================================================================================
@dataclass
class StepData:
    """One step of the campaign as stored.

    ``result`` is the step's result JSON (None when it has not run), ``links`` the rows of
    ``step_runs`` (phase, point, repeat, run_key, state), ``runs`` run_key -> run dict of the
    linked runs.
    """

    step: Any
    state: str
    result: dict | None
    error: str | None
    config_changed: bool
    links: list = field(default_factory=list)
    runs: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.step.name

    def run_keys(self, phase: str) -> list[str]:
        return list(dict.fromkeys(ln["run_key"] for ln in self.links if ln["phase"] == phase))

    def n_runs(self, phase: str) -> int:
        """Distinct DEM runs of a phase (``design`` or ``verification``)."""
        return len(self.run_keys(phase))

    def all_run_keys(self) -> set[str]:
        """Distinct runs of every phase (design, refinement rounds, verification)."""
        return (set(self.run_keys("design")) | set(self.run_keys("refine")) | set(self.run_keys("verification"))
                | set(self.run_keys("other-verification")))

    def n_failed(self) -> int:
        keys = self.all_run_keys()
        return sum(1 for k in keys if self.runs.get(k, {}).get("state") == "failed")

    def wall_time_s(self) -> float:
        keys = set(self.run_keys("design")) | set(self.run_keys("verification"))
        total = 0.0
        for k in keys:
            d = (self.runs.get(k) or {}).get("diagnostics") or {}
            w = d.get("wall_time_s")
            if _is_num(w) and math.isfinite(float(w)):
                total += float(w)
        return total

    @property
    def adaptive(self) -> dict | None:
        r = self.result or {}
        if (r.get("design") or {}).get("type") == "adaptive" or r.get("adaptive"):
            return r.get("adaptive") or {}
        return None


@dataclass
class ReportData:
    """What the report shows: the validated campaign, the store's status and every step."""

    campaign: Any
    store_path: Path
    status: dict
    steps: list
    created: float = field(default_factory=time.time)


def _open_store(campaign, store):
    """(Store, owned) for ``store`` = None (the campaign's), a path or an open Store."""
    from ..campaign.store import Store

    if isinstance(store, Store):
        return store, False
    path = Path(store) if store is not None else Path(campaign.store_path)
    if not path.is_file():
        where = f"{campaign.path}" if campaign.path else "the campaign file"
        raise ConfigError(
            f"no run store {str(path)!r} for campaign {campaign.name!r}: run 'doe-straw run {where}' first, "
            f"or give the store with --store.")
    return Store(path), True


def _load_campaign(campaign):
    from ..campaign import Campaign, load_campaign

    if isinstance(campaign, Campaign):
        return campaign
    if isinstance(campaign, (str, Path)):
        return load_campaign(campaign)
    raise ConfigError(f"The 'campaign' argument of write_report must be a campaign file path or a "
                      f"doe_straw.campaign.Campaign. Got {type(campaign).__name__} instead.")


def load_report_data(campaign, store=None) -> ReportData:
    """Read everything the report needs from the run store.

    Parameters
    ----------
    campaign : str, Path or doe_straw.campaign.Campaign
        The campaign file (validated) or an already loaded campaign.
    store : None, str, Path or doe_straw.campaign.Store
        The run store; default the campaign's (``execution.store``, else
        ``<campaign>.sqlite`` beside the file).

    Raises
    ------
    ConfigError
        The store file does not exist (it is never created here), or the campaign file does
        not validate (:class:`~doe_straw.campaign.CampaignConfigError`).
    """
    from ..campaign import campaign_status

    campaign = _load_campaign(campaign)
    st, owned = _open_store(campaign, store)
    try:
        status = campaign_status(campaign, store=st)
        stored = st.get_steps(campaign.name)
        steps = []
        for step in campaign.steps:
            s = stored.get(step.name)
            links = st.step_links(campaign.name, step.name)
            runs = st.get_runs([ln["run_key"] for ln in links]) if links else {}
            steps.append(StepData(
                step=step, state=s["state"] if s else "waiting", result=s["result"] if s else None,
                error=(s or {}).get("error") or ((s or {}).get("result") or {}).get("error"),
                config_changed=bool(s) and s["config_hash"] != step.config_hash, links=links, runs=runs))
        return ReportData(campaign=campaign, store_path=Path(st.path), status=status, steps=steps)
    finally:
        if owned:
            st.close()


# =================================================================================================
# tables
# =================================================================================================
@dataclass
class Col:
    """A table column: ``key`` in the row dicts, ``header`` (with unit), cell ``kind``."""

    key: str
    header: str
    kind: str = "g4"
    html: bool = True


def table_csv(rows: Sequence[Mapping], cols: Sequence[Col], path: str | Path | None = None) -> str | None:
    """A table as the report writes its CSV files: one column per ``Col`` (its header, with the
    unit), numbers to 10 significant digits, ``\\n`` line ends.  Returns the text when ``path``
    is None, else writes ``path`` and returns None."""
    df = pd.DataFrame([{c.header: r.get(c.key) for c in cols} for r in rows], columns=[c.header for c in cols])
    return df.to_csv(path, index=False, float_format="%.10g", lineterminator="\n")


class _Writer:
    """Collects the files written and renders tables (HTML + CSV) and figures."""

    def __init__(self, out_dir: Path):
        self.out = out_dir
        self.files: list[str] = []

    def csv(self, name: str, rows: Sequence[Mapping], cols: Sequence[Col]) -> str:
        fname = _slug(name) + ".csv"
        table_csv(rows, cols, self.out / fname)
        self.files.append(fname)
        return fname

    def table(self, name: str, rows: Sequence[Mapping], cols: Sequence[Col], caption: str = "",
              show_rows: Sequence[Mapping] | None = None, note: str = "") -> str:
        """HTML table of ``rows`` (or of ``show_rows``, a subset) with a link to the CSV of ``rows``."""
        fname = self.csv(name, rows, cols)
        shown = rows if show_rows is None else show_rows
        hcols = [c for c in cols if c.html]
        out = ['<div class="table">']
        cap = _e(caption) if caption else ""
        link = f'<a class="csv" href="{_e(fname)}">{_e(fname)}</a>'
        out.append(f"<p class=\"caption\">{cap}{' &middot; ' if cap else ''}{link}"
                   + (f" &middot; {_e(note)}" if note else "") + "</p>")
        out.append("<table><thead><tr>" + "".join(f"<th>{_e(c.header)}</th>" for c in hcols) + "</tr></thead><tbody>")
        for r in shown:
            cells = []
            for c in hcols:
                v = r.get(c.key)
                cls = ' class="num"' if _is_num(v) and c.kind not in ("text",) else ""
                cells.append(f"<td{cls}>{_e(fmt(v, c.kind))}</td>")
            out.append("<tr>" + "".join(cells) + "</tr>")
        out.append("</tbody></table></div>")
        return "\n".join(out)

    def figure(self, name: str, fig, alt: str) -> str:
        from .figures import save

        fname = _slug(name) + ".png"
        save(fig, self.out / fname)
        self.files.append(fname)
        return f'<figure><img src="{_e(fname)}" alt="{_e(alt)}"><figcaption>{_e(alt)}</figcaption></figure>'


# =================================================================================================
# models for the figures
# =================================================================================================
def _poly_predictor(fit: Mapping) -> Callable[[np.ndarray], tuple[np.ndarray, None]]:
    """Prediction from a stored polynomial fit (coded coefficients and factor coding)."""
    from surrogates.base import FactorCoding

    names = list(fit["factor_names"])
    ranges = np.asarray(fit["factor_ranges"], float)
    transforms = fit.get("factor_transforms")
    coding = FactorCoding(tuple(names), ranges[:, 0], ranges[:, 1],
                          tuple(transforms) if transforms and any(t != "none" for t in transforms) else None)
    terms = []
    for term, coef in fit["coefficients_coded"].items():
        powers = np.zeros(len(names), int)
        if term != "Intercept":
            for part in term.split(":"):
                nm, _, e = part.partition("^")
                powers[names.index(nm)] += int(e) if e else 1
        terms.append((powers, float(coef if coef is not None else 0.0)))

    def predict(X):
        Z = coding.code(np.atleast_2d(np.asarray(X, float)))
        y = np.zeros(Z.shape[0])
        for powers, c in terms:
            y += c * np.prod(Z ** powers, axis=1)
        return y, None

    return predict


def _design_xy(result: Mapping, names: list[str], index: str) -> tuple[np.ndarray, np.ndarray]:
    """Factor values and response of the distinct complete design runs with a finite value."""
    X, y, seen = [], [], set()
    for row in (result.get("design") or {}).get("rows") or []:
        key = row.get("run_key")
        if key in seen:
            continue
        seen.add(key)
        v = (row.get("indices") or {}).get(index)
        if row.get("state") == "complete" and _is_num(v) and math.isfinite(float(v)):
            X.append([float(row[n]) for n in names])
            y.append(float(v))
    return np.array(X, float).reshape(-1, len(names)), np.array(y, float)


def _location(row: Mapping, names: list[str]) -> tuple:
    """A design point's place in the factor space: its factor values, 10 significant digits."""
    return tuple(float(f"{float(row[n]):.10g}") for n in names)


def replicate_groups(result: Mapping, names: list[str], index: str) -> list[dict]:
    """The distinct complete design runs with a finite ``index``, grouped by design point.

    Runs at the same factor values are replicates: the repeats of a point (its seeds) and
    the points a design places more than once (the centre points of a CCD).

    Parameters
    ----------
    result : mapping
        A step result (``design.rows`` as stored).
    names : list of str
        The step's factor keys.
    index : str
        A response index of the test.

    Returns
    -------
    list of dict, one per design point (in the order of the design rows)
        ``values`` (factor -> value, actual units), ``coded`` (factor -> coded value),
        ``y`` (list of float, the runs' values, index units), ``n``, ``mean`` and ``sd``
        (sample standard deviation, ddof = 1; None for fewer than 2 runs).
    """
    groups: dict[tuple, dict] = {}
    seen = set()
    for row in (result.get("design") or {}).get("rows") or []:
        loc = _location(row, names)
        g = groups.setdefault(loc, {"values": dict(zip(names, loc)),
                                    "coded": {n: row.get(f"{n}_coded") for n in names}, "y": []})
        key = row.get("run_key")
        if key in seen:          # identical runs of a deterministic test count once
            continue
        seen.add(key)
        v = (row.get("indices") or {}).get(index)
        if row.get("state") == "complete" and _is_num(v) and math.isfinite(float(v)):
            g["y"].append(float(v))
    out = []
    for g in groups.values():
        y = g["y"]
        g.update(n=len(y), mean=float(np.mean(y)) if y else None,
                 sd=float(np.std(y, ddof=1)) if len(y) >= 2 else None)
        out.append(g)
    return out


def _has_replicates(result: Mapping, names: list[str], indices: Sequence[str]) -> bool:
    """Whether some design point of the step has two or more runs with a value of some index."""
    return any(g["n"] >= 2 for idx in indices for g in replicate_groups(result, names, idx))


def _centre_group(groups: list[dict]) -> dict | None:
    """The design point at the centre (coded 0: the centre points of a CCD), else the one nearest it."""
    best, dist = None, math.inf
    for g in groups:
        c = [g["coded"][n] for n in g["coded"]]
        if not all(_is_num(x) for x in c):
            continue
        d = float(np.sqrt(np.sum(np.square(np.asarray(c, float)))))
        if d < dist - 1e-12:
            best, dist = g, d
    if best is not None:
        best = {**best, "distance_coded": dist}
    return best


def _predictor(result: Mapping, index: str, names: list[str]):
    """(predict(X) -> (mean, std or None), note) for one target response of a step."""
    fit = (result.get("fit") or {}).get(index) or {}
    if fit.get("model") == "polynomial" and fit.get("coefficients_coded"):
        return _poly_predictor(fit), ""
    from surrogates import make_surrogate

    X, y = _design_xy(result, names, index)
    sur = result.get("surrogate") or {}
    name = sur.get("name") or "gp"
    ranges = fit.get("factor_ranges") or [result["factors"][n] for n in names]
    model = make_surrogate(name, factor_names=names, factor_ranges=[tuple(r) for r in ranges], **(sur.get("options") or {}))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X, y)

    def predict(Xq):
        Xq = np.atleast_2d(np.asarray(Xq, float))
        try:
            m, s = model.predict(Xq, return_std=True)
            return np.asarray(m, float), np.asarray(s, float)
        except TypeError:
            return np.asarray(model.predict(Xq), float), None

    return predict, f"the {name} model drawn here was re-fitted to the {len(y)} stored runs"


# =================================================================================================
# the sections
# =================================================================================================
_STATE_CLASS = {"complete": "ok", "failed": "bad", "running": "warn", "waiting": "warn"}


def _badge(state: str) -> str:
    return f'<span class="badge {_STATE_CLASS.get(state, "warn")}">{_e(state)}</span>'


def _case_text(options: Mapping | None) -> str:
    if not options:
        return "the step's options"
    return ", ".join(f"{k} = {fmt(v)}" for k, v in options.items())


def _design_text(sd: StepData) -> str:
    r = sd.result or {}
    d = r.get("design") or {}
    args = {k: v for k, v in (d.get("arguments") or sd.step.design or {}).items() if k != "type"}
    kind = d.get("type") or (sd.step.design or {}).get("type") or "?"
    extra = ", ".join(f"{k} {v}" for k, v in args.items())
    return f"{kind}" + (f" ({extra})" if extra else "")


def _runs_sentence(sd: StepData) -> str:
    nd, nv = sd.n_runs("design"), sd.n_runs("verification")
    parts = []
    if sd.step.calibrates:
        d = (sd.result or {}).get("design") or {}
        pts = d.get("n_points")
        reps = int((sd.result or {}).get("repeats") or sd.step.repeats)
        parts.append(f"{nd} design run(s)" + (f" for {pts} design point(s) x {reps} repeat(s)"
                                              if pts is not None else ""))
    nr = sd.n_runs("refine")
    if nr:
        n_rounds = ((sd.result or {}).get("refinement") or {}).get("n_rounds")
        parts.append(f"{nr} run(s) in {n_rounds} refinement round(s)")
    if sd.step.verification is not None:
        parts.append(f"{nv} verification run(s)")
    total = len(sd.all_run_keys())
    text = f"This step needed <b>{total} DEM run(s)</b>: " + " + ".join(parts) if parts else "No DEM runs."
    failed = sd.n_failed()
    if failed:
        text += f"; <b>{failed} failed</b>"
    w = sd.wall_time_s()
    if w > 0:
        text += f"; DEM wall time {w:.3g} s"
    return text + "."


def _adaptive_block(w: _Writer, sd: StepData, slug: str) -> str:
    a = sd.adaptive or {}
    out = ["<h3>Adaptive design</h3>"]
    n = a.get("n_runs")
    n0, na = a.get("n_initial"), a.get("n_adaptive")
    verdict = "converged" if a.get("converged") else "did not converge"
    out.append(f"<p>This step used a <b>sequential Gaussian-process design</b> (acquisition "
               f"{_e(a.get('acquisition', '?'))}, locating the {_e(a.get('locate', 'solution'))} "
               f"at {fmt(100 * float(a.get('confidence', 0.95)), 'g4')} % confidence): "
               f"<b>{_e(fmt(n, 'int'))} run(s)</b> ({_e(fmt(n0, 'int'))} initial + {_e(fmt(na, 'int'))} added); "
               f"it {verdict}: {_e(a.get('stop_reason', ''))}.</p>")
    tol = a.get("tolerance") or {}
    if tol:
        out.append("<p>Tolerance: " + ", ".join(f"{_e(k)} ± {_e(fmt(v))}" for k, v in tol.items()) + ".</p>")
    hist = a.get("history") or []
    if hist:
        rows = []
        names = list(tol)
        for h in hist:
            row = {"fit": h.get("fit"), "n_runs": h.get("n_runs"), "located_solution": h.get("located_solution"),
                   "located_level_set": h.get("located_level_set"), "converged": h.get("converged")}
            for nm in names:
                row[nm] = (h.get("solution") or {}).get(nm)
                row[nm + "_hw"] = (h.get("solution_half_width") or {}).get(nm)
            rows.append(row)
        cols = [Col("fit", "fit", "int"), Col("n_runs", "runs made", "int")]
        for nm in names:
            cols += [Col(nm, label(nm), "g6"), Col(nm + "_hw", f"{nm} half-width ({unit_of(nm)})")]
        cols += [Col("located_solution", "solution half-width (tolerances)"),
                 Col("located_level_set", "level-set half-width (tolerances)"), Col("converged", "converged", "bool")]
        out.append(w.table(f"{slug}_adaptive_history", rows, cols, "Solution after each Gaussian-process fit"))
        from .figures import adaptive_history_figure

        fig = adaptive_history_figure(hist, tol, {k: label(k) for k in tol}, title=f"{sd.name}: adaptive design")
        out.append(w.figure(f"fig_{slug}_adaptive", fig, f"{sd.name}: solution and half-width after each fit"))
    return "\n".join(out)


def _design_block(w: _Writer, sd: StepData, slug: str) -> str:
    r = sd.result or {}
    rows_in = (r.get("design") or {}).get("rows") or []
    if not rows_in:
        return ""
    names = sd.step.factor_names
    targets = [t["index"] for t in r.get("targets") or []]
    indices = list(targets)
    for row in rows_in:
        for k in (row.get("indices") or {}):
            if k not in indices:
                indices.append(k)
    rows = []
    for row in rows_in:
        d = {k: row.get(k) for k in ("point", "repeat", "seed", "state", "error", "run_key")}
        for n in names:
            d[n] = row.get(n)
            d[n + "_coded"] = row.get(f"{n}_coded")
        for k in indices:
            d["i:" + k] = (row.get("indices") or {}).get(k)
        rows.append(d)
    cols = [Col("point", "point", "int"), Col("repeat", "repeat", "int")]
    if any(row.get("seed") is not None for row in rows_in):
        cols.append(Col("seed", "seed", "int"))
    cols += [Col(n, label(n), "g6") for n in names]
    cols += [Col(n + "_coded", f"{n} (coded)", "g4") for n in names]
    cols += [Col("i:" + k, label(k), "g6") for k in indices]
    cols.append(Col("state", "state", "text"))
    if any(row.get("error") for row in rows_in):
        cols.append(Col("error", "error", "text"))
    cols.append(Col("run_key", "run key", "text", html=False))
    fitted = r.get("fit_runs") or {}
    note = "; ".join(f"{k}: {v} run(s) used in the fit" for k, v in fitted.items())
    return "<h3>Design and responses</h3>\n" + w.table(
        f"{slug}_design", rows, cols, f"{_design_text(sd)}: design points (actual and coded units) and the "
        f"measured responses", note=note)


def _step_indices(r: Mapping) -> list[str]:
    """The target indices, then every other numeric index the step's design runs recorded."""
    indices = [t["index"] for t in r.get("targets") or []]
    for row in (r.get("design") or {}).get("rows") or []:
        for k, v in (row.get("indices") or {}).items():
            if k not in indices and _is_num(v):
                indices.append(k)
    return indices


def _replicate_block(w: _Writer, sd: StepData, slug: str) -> str:
    """Replicate scatter of a step with replicated design points: the SD of every index at the
    design centre (table), and for two factors or more the means ± SD against the model."""
    r = sd.result or {}
    names = sd.step.factor_names
    indices = _step_indices(r)
    if not names or not indices or not _has_replicates(r, names, indices):
        return ""
    targets = {t["index"] for t in r.get("targets") or []}
    rows, steady = [], []
    for idx in indices:
        groups = replicate_groups(r, names, idx)
        c = _centre_group(groups)
        if c is None:
            continue
        rep_groups = [g for g in groups if g["n"] >= 2]
        df = sum(g["n"] - 1 for g in rep_groups)
        pooled = (math.sqrt(sum((g["n"] - 1) * g["sd"] ** 2 for g in rep_groups) / df) if df else None)
        scale = max([1.0] + [abs(g["mean"]) for g in rep_groups])
        if idx not in targets and (pooled is None or pooled <= 1e-9 * scale):
            steady.append(idx)   # its replicates agree (to rounding): not a noisy index
            continue
        rows.append({"index": idx, "unit": unit_of(idx), "point": ", ".join(f"{n} = {fmt(v, 'g6')}"
                                                                             for n, v in c["values"].items()),
                     "distance": c["distance_coded"], "n": c["n"], "mean": c["mean"], "sd": c["sd"],
                     "cv": (100.0 * c["sd"] / abs(c["mean"]) if c["sd"] is not None and c["mean"] else None),
                     "pooled": pooled, "df": df, "n_points": len(rep_groups)})
    if not rows:
        return ""
    repeats = int(r.get("repeats") or sd.step.repeats)      # as the step ran
    why = (f"{repeats} repeat(s) per design point, each on its own seed"
           + (" (the default for a test with a random fill)" if sd.step.random_fill and not sd.step.repeats_given
              else "")
           if repeats > 1 else "replicated design points")
    out = ["<h3>Replicate scatter</h3>",
           f"<p>{_e(why[:1].upper() + why[1:])}: runs at the same factor values differ only by their seed, and "
           f"their spread is the scatter of one DEM run (pure error). The design centre is the centre point(s) of "
           f"the design, or the design point nearest the centre in coded units.</p>",
           w.table(f"{slug}_replicates_centre", rows, [
               Col("index", "index", "text"), Col("unit", "unit", "text"), Col("point", "design centre (-)", "text"),
               Col("distance", "distance from the centre (coded)"), Col("n", "runs at the centre", "int"),
               Col("mean", "mean at the centre", "g6"), Col("sd", "replicate SD at the centre"),
               Col("cv", "CV at the centre (%)", "pct"),
               Col("pooled", "pooled replicate SD, all replicated points"), Col("df", "df of the pooled SD", "int"),
               Col("n_points", "replicated points", "int")],
               "Replicate scatter of each noisy index at the design centre (sample SD, index units), from the "
               "stored runs",
               note=(f"replicates agree to rounding, not shown: {', '.join(steady)}" if steady else ""))]
    if len(names) >= 2:
        fig = _replicate_figure(r, sd, names)
        if fig is not None:
            out.append(w.figure(f"fig_{slug}_replicates", fig,
                                f"{sd.name}: measured mean ± SD of the replicate runs at each design point against "
                                f"the fitted model"))
    return "\n".join(out)


def _replicate_figure(r: Mapping, sd: StepData, names: list[str]):
    """:func:`~doe_straw.report.figures.replicates_figure` of the step's target indices (None
    when no design run gave a value)."""
    from . import figures

    panels = []
    for t in r.get("targets") or []:
        idx = t["index"]
        groups = [g for g in replicate_groups(r, names, idx) if g["n"]]
        if not groups:
            continue
        try:
            pred, _ = _predictor(r, idx, names)
            model = pred(np.array([[g["values"][n] for n in names] for g in groups], float))[0]
        except (DoeStrawError, ValueError, KeyError):
            model = None
        panels.append({"label": label(idx), "groups": groups,
                       "model": None if model is None else [float(x) for x in model], "target": t.get("value")})
    if not panels:
        return None
    return figures.replicates_figure(panels, f"{sd.name}: replicate scatter at the design points")


def _fit_block(w: _Writer, sd: StepData, slug: str) -> str:
    r = sd.result or {}
    fits = r.get("fit") or {}
    if not fits:
        return ""
    out = ["<h3>Fit</h3>"]
    sur = (r.get("surrogate") or {}).get("name", "?")
    for index, fit in fits.items():
        u = unit_of(index)
        out.append(f"<h4>{_e(index)} ({_e(u)}): {_e(sur)} model</h4>")
        isl = _slug(index)
        if fit.get("model") == "polynomial":
            stats = [
                ("runs in the fit", fit.get("n_samples"), "int"), ("terms", len(fit.get("terms") or []), "int"),
                ("R²", fit.get("r2"), "g4"), ("adjusted R²", fit.get("r2_adj"), "g4"),
                ("predicted R²", fit.get("r2_pred"), "g4"), ("CV (%)", fit.get("cv_percent"), "g4"),
                (f"std. dev. ({u})", fit.get("std_dev"), "g4"), (f"mean ({u})", fit.get("mean"), "g4"),
                (f"PRESS ({u}²)", fit.get("press"), "g4"), ("adequate precision", fit.get("adeq_precision"), "g4"),
                ("model F", fit.get("model_f"), "g4"), ("model p", fit.get("model_p"), "p"),
                ("lack-of-fit F", fit.get("lack_of_fit_f"), "g4"), ("lack-of-fit p", fit.get("lack_of_fit_p"), "p"),
                ("residual df", fit.get("df_residual"), "int"),
            ]
            srows = [{"statistic": s, "value": v, "kind": k} for s, v, k in stats]
            fname = w.csv(f"{slug}_fit_{isl}_statistics", srows, [Col("statistic", "statistic", "text"),
                                                                 Col("value", "value")])
            cells = "".join(f"<tr><th>{_e(s)}</th><td class=\"num\">{_e(fmt(v, k))}</td></tr>" for s, v, k in stats)
            out.append(f'<div class="table"><p class="caption">Fit statistics &middot; <a class="csv" '
                       f'href="{_e(fname)}">{_e(fname)}</a></p><table class="kv"><tbody>{cells}</tbody></table></div>')
            dfr = fit.get("df_residual")
            crows = []
            for term, c in (fit.get("coefficients_coded") or {}).items():
                se = (fit.get("std_errors_coded") or {}).get(term)
                t = c / se if _is_num(c) and _is_num(se) and se else None
                p = None
                if t is not None and _is_num(dfr) and dfr > 0:
                    from scipy import stats as sstats

                    p = float(2 * sstats.t.sf(abs(t), dfr))
                crows.append({"term": term, "coded": c, "se": se, "t": t, "p": p,
                              "actual": (fit.get("coefficients") or {}).get(term)})
            out.append(w.table(f"{slug}_fit_{isl}_coefficients", crows, [
                Col("term", "term", "text"), Col("coded", f"coefficient, coded factors ({u})", "g6"),
                Col("se", f"std. error, coded ({u})"), Col("t", "t"), Col("p", "p", "p"),
                Col("actual", "coefficient, actual factors", "g6")], "Coefficients"))
            if fit.get("coefficients"):
                out.append(f"<p class=\"equation\">{_e(_equation(index, fit['coefficients']))}</p>")
            anova = fit.get("anova") or []
            if anova:
                has_lof = any(a.get("term") == "Lack of fit" for a in anova)
                cap = ("ANOVA (partial sums of squares, Type III): terms and model against the residual"
                       + ("; lack of fit against pure error from the replicated points" if has_lof else
                          "; no replicated points, so no lack-of-fit test"))
                out.append(w.table(f"{slug}_fit_{isl}_anova", anova, [
                    Col("term", "source", "text"), Col("sum_sq", f"sum of squares ({u}²)"), Col("df", "df", "int"),
                    Col("mean_sq", f"mean square ({u}²)"), Col("f", "F"), Col("p", "p", "p")], cap))
        else:
            stats = [("model", fit.get("model"), "text"), ("kernel", fit.get("kernel"), "text"),
                     ("runs in the fit", fit.get("n_samples"), "int"),
                     (f"cross-validated RMSE ({u})", fit.get("cv_rmse"), "g4"),
                     ("log marginal likelihood", fit.get("log_marginal_likelihood"), "g4")]
            srows = [{"statistic": s, "value": v} for s, v, _ in stats]
            fname = w.csv(f"{slug}_fit_{isl}_statistics", srows, [Col("statistic", "statistic", "text"),
                                                                 Col("value", "value", "text")])
            cells = "".join(f"<tr><th>{_e(s)}</th><td>{_e(fmt(v, k))}</td></tr>" for s, v, k in stats)
            out.append(f'<div class="table"><p class="caption">Fit statistics &middot; <a class="csv" '
                       f'href="{_e(fname)}">{_e(fname)}</a></p><table class="kv"><tbody>{cells}</tbody></table></div>')
    return "\n".join(out)


def _equation(index: str, coefs: Mapping[str, float]) -> str:
    parts = []
    for term, c in coefs.items():
        if c is None:
            continue
        body = f"{abs(c):.6g}" if term == "Intercept" else f"{abs(c):.6g}·{term.replace(':', '·')}"
        parts.append(("−" if c < 0 else "+", body))
    if not parts:
        return ""
    text = ("−" if parts[0][0] == "−" else "") + parts[0][1]
    for sign, body in parts[1:]:
        text += f" {sign} {body}"
    return f"{index} = {text}   (actual factor units)"


def _calibration_figure(w: _Writer, sd: StepData, slug: str) -> tuple[str, list[str]]:
    """The calibration figure and the notes it produced (models re-fitted, mismatches)."""
    from . import figures

    r = sd.result or {}
    inv = r.get("inversion") or {}
    names = sd.step.factor_names
    rng = [tuple(r["factors"][n]) for n in names]
    targets = {t["index"]: t for t in r.get("targets") or []}
    sol = inv.get("solution") or {}
    notes = []
    preds = {}
    for index in targets:
        try:
            preds[index], note = _predictor(r, index, names)
        except (DoeStrawError, ValueError, KeyError) as exc:
            notes.append(f"no curve for {index}: {exc}")
            continue
        if note:
            notes.append(note)
        if sol and inv.get("predicted", {}).get(index) is not None:
            y, _ = preds[index](np.array([[sol[n] for n in names]]))
            want = float(inv["predicted"][index])
            if abs(float(y[0]) - want) > 1e-6 * max(1.0, abs(want)):
                notes.append(f"the drawn {index} model gives {float(y[0]):.6g} at the solution, the stored "
                             f"inversion {want:.6g}")
    if not preds:
        return "", notes
    Xd = {idx: _design_xy(r, names, idx) for idx in preds}
    alld = np.vstack([x for x, _ in Xd.values()]) if Xd else np.zeros((0, len(names)))
    lo = np.minimum([a for a, _ in rng], alld.min(axis=0) if alld.size else np.inf)
    hi = np.maximum([b for _, b in rng], alld.max(axis=0) if alld.size else -np.inf)
    pad = 0.03 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    title = f"{sd.name}: {sd.step.test}"
    if len(names) == 1:
        x = np.linspace(lo[0], hi[0], 400)
        curves = []
        for idx, pred in preds.items():
            m, s = pred(x[:, None])
            t = targets[idx]
            reps = [g for g in replicate_groups(r, names, idx) if g["n"] >= 2]
            curves.append({"label": label(idx), "x": x, "mean": m, "std": s, "points_x": Xd[idx][0][:, 0],
                           "points_y": Xd[idx][1], "target": t["value"],
                           "replicates": ({"x": [g["values"][names[0]] for g in reps],
                                           "mean": [g["mean"] for g in reps], "sd": [g["sd"] for g in reps],
                                           "n": [g["n"] for g in reps]} if reps else None),
                           "target_label": f"target {fmt(t['value'], 'g6')} {unit_of(idx)}",
                           "roots": inv.get("roots") if len(preds) == 1 else None,
                           "predicted": (inv.get("predicted") or {}).get(idx)})
        ci = _ci_of(r)
        iv = (ci.get("intervals") or {}).get(names[0])
        fig = figures.fit_curve_figure(label(names[0]), curves, sol.get(names[0]), rng[0], title,
                                       solution_interval=tuple(iv) if iv else None,
                                       interval_label=_interval_label(ci))
        alt = f"{sd.name}: fitted curve(s) with the design runs, the target and the solution"
    elif len(names) == 2:
        gx, gy = np.linspace(lo[0], hi[0], 90), np.linspace(lo[1], hi[1], 90)
        XX, YY = np.meshgrid(gx, gy)
        surfaces = []
        for idx, pred in preds.items():
            m, _ = pred(np.column_stack([XX.ravel(), YY.ravel()]))
            t = targets[idx]
            surfaces.append({"label": label(idx), "x": gx, "y": gy, "z": m.reshape(XX.shape), "target": t["value"],
                             "target_label": f"target {fmt(t['value'], 'g6')} {unit_of(idx)}"})
        ls = inv.get("level_set")
        ls_arr = np.array([[p[names[0]], p[names[1]]] for p in ls], float) if ls else None
        ci = _ci_of(r)
        ivs = [(ci.get("intervals") or {}).get(n) for n in names]
        band = (ci.get("band") or {}).get("points")
        if band:
            band = band[::max(1, len(band) // 20)]          # about 20 bars: readable
        band_arr = (np.array([[p["factor"], p["other"], p["low"], p["high"]] for p in band], dtype=float)
                    if band else None)
        fig = figures.contour_figure((label(names[0]), label(names[1])), surfaces, rng, alld,
                                     (sol[names[0]], sol[names[1]]) if sol else None, ls_arr, title,
                                     solution_interval=[tuple(iv) for iv in ivs] if all(ivs) else None,
                                     band=band_arr, interval_label=_interval_label(ci))
        alt = (f"{sd.name}: response surface with the target level set, the design runs and the chosen point")
    else:
        panels = []
        for idx, pred in preds.items():
            for j, n in enumerate(names):
                x = np.linspace(lo[j], hi[j], 200)
                base = np.array([[sol.get(m, (a + b) / 2) for m, (a, b) in zip(names, rng)]] * len(x))
                base[:, j] = x
                m, _ = pred(base)
                iv = (_ci_of(r).get("intervals") or {}).get(n)
                panels.append({"xlabel": label(n), "ylabel": label(idx), "x": x, "mean": m,
                               "target": targets[idx]["value"], "solution": sol.get(n),
                               "interval": tuple(iv) if iv else None})
        fig = figures.slices_figure(panels, title)
        alt = f"{sd.name}: one-factor slices of the fitted model through the solution"
    return w.figure(f"fig_{slug}_calibration", fig, alt), notes


def _calibration_block(w: _Writer, sd: StepData, slug: str) -> str:
    r = sd.result or {}
    inv = r.get("inversion")
    if not inv:
        return ""
    names = sd.step.factor_names
    out = ["<h3>Calibrated value(s)</h3>"]
    expl = inv.get("explanation", "")
    if inv.get("unique") is False and inv.get("level_set") and len(inv.get("targets") or {}) < len(names):
        out.append(f"<p class=\"note\"><b>The solution is not a point.</b> With {len(inv['targets'])} target(s) and "
                   f"{len(names)} factors every point of the level set hits the target(s); the reported point is "
                   f"the one picked by the rule <code>{_e(inv.get('rule'))}</code>: {_e(expl)}.</p>")
    else:
        out.append(f"<p>{_e(expl[:1].upper() + expl[1:])} (rule <code>{_e(inv.get('rule'))}</code>; "
                   f"{'unique' if inv.get('unique') else 'not unique'}).</p>")
    sol, coded = inv.get("solution") or {}, inv.get("solution_coded") or {}
    ci = _ci_of(r)
    ivs = ci.get("intervals") or {}
    srows = [{"factor": n, "value": sol.get(n), "coded": coded.get(n), "ci": _interval_cell(ci, n),
              "ci_low": (ivs.get(n) or [None, None])[0], "ci_high": (ivs.get(n) or [None, None])[1],
              "low": r["factors"][n][0], "high": r["factors"][n][1]} for n in names]
    out.append(w.table(f"{slug}_solution", srows, [Col("factor", "factor", "text"), Col("value", "value (-)", "g6"),
                                                   Col("coded", "coded value"),
                                                   Col("ci", "confidence interval (-)", "text"),
                                                   Col("ci_low", "CI low (-)", "g6", html=False),
                                                   Col("ci_high", "CI high (-)", "g6", html=False),
                                                   Col("low", "range low (-)", "g6"),
                                                   Col("high", "range high (-)", "g6")], "Calibrated factor values"))
    out.append(_interval_note(ci))
    trows = []
    for t in r.get("targets") or []:
        idx = t["index"]
        reach = (inv.get("reachable") or {}).get(idx) or [None, None]
        pred = (inv.get("predicted") or {}).get(idx)
        trows.append({"index": idx, "unit": unit_of(idx), "target": t["value"], "spread": t.get("spread"),
                      "se": t.get("se"), "se_source": t.get("se_source") or "n/a",
                      "source": t.get("source"), "predicted": pred,
                      "miss": None if pred is None else pred - t["value"], "lo": reach[0], "hi": reach[1]})
    out.append(w.table(f"{slug}_targets", trows, [
        Col("index", "response", "text"), Col("unit", "unit", "text"), Col("target", "target", "g6"),
        Col("spread", "spread (sd)"), Col("se", "standard error"), Col("se_source", "SE from", "text"),
        Col("source", "measured as", "text"), Col("predicted", "model at solution", "g6"),
        Col("miss", "model − target"), Col("lo", "reachable min"), Col("hi", "reachable max")],
        "Targets and the fitted model at the solution (response units)"))
    roots = inv.get("roots")
    if roots and len(roots) > 1:
        out.append(w.table(f"{slug}_roots", [{"root": x} for x in roots], [Col("root", label(names[0]), "g6")],
                           f"All {len(roots)} roots inside the factor range"))
    ls = inv.get("level_set")
    if ls:
        step = max(1, len(ls) // 10)
        shown = ls[::step]
        out.append(w.table(f"{slug}_level_set", ls, [Col(n, label(n), "g6") for n in names],
                           f"Level-set points ({len(ls)} in the CSV; one in {step} shown)"
                           if step > 1 else f"Level-set points ({len(ls)})", show_rows=shown))
    fig_html, notes = _calibration_figure(w, sd, slug)
    out.append(fig_html)
    for n in notes:
        out.append(f"<p class=\"small\">Note: {_e(n)}.</p>")
    return "\n".join(out)


def _interval_note(ci: Mapping) -> str:
    """One paragraph: how the interval was made and what it leaves out."""
    if not ci or not ci.get("intervals"):
        return "<p class=\"small\">No confidence interval is stored for this step (n/a).</p>"
    parts = [f"The {100 * ci['level']:g} % intervals are percentile intervals of a parametric bootstrap "
             f"({ci.get('n_boot')} draws, seed {ci.get('seed')}): each draw takes the targets from their standard "
             f"errors and the fitted model from its coefficient covariance (or posterior), and is solved with "
             f"the same rule; the scatter of the replicate runs enters through the fit's residual variance."]
    if ci.get("n_failed"):
        parts.append(f"{ci['n_failed']} draw(s) had no solution inside the region and were placed where their "
                     f"model comes closest to the target")
    edges = [f"{k} ({', '.join(v)})" for k, v in (ci.get("at_edge") or {}).items() if v]
    if edges:
        parts.append("an end of the interval is the bound of the factor range for " + ", ".join(edges)
                     + ": the data do not exclude values beyond it")
    none = [k for k, v in (ci.get("target_se_source") or {}).items() if v == "none"]
    if none:
        parts.append(f"target(s) {', '.join(none)} are single measured means without a spread, taken as exact: "
                     f"the interval carries the fit's uncertainty only")
    if ci.get("conditional_on"):
        parts.append("the interval is conditional on the values calibrated in step(s) "
                     + ", ".join(ci["conditional_on"]))
    rest = "; ".join(parts[1:])
    text = parts[0] + (" " + rest[:1].upper() + rest[1:] + "." if rest else "")
    return f"<p class=\"small\">{_e(text)}</p>"


def _verification_case_values(ver: Mapping, index: str) -> dict[int, list[float]]:
    out: dict[int, list[float]] = {}
    for case in ver.get("cases") or []:
        vals = []
        for run in case.get("runs") or []:
            v = (run.get("indices") or {}).get(index)
            if run.get("state") == "complete" and _is_num(v) and math.isfinite(float(v)):
                vals.append(float(v))
        out[case["case"]] = vals
    return out


def _sd(vals: Sequence[float]) -> float:
    return float(np.std(vals, ddof=1)) if len(vals) >= 2 else 0.0


_METHOD_TEXT = {"welch-tost": "Welch's t-test and TOST (unpaired, unequal variances)",
                "one-sample-tost": "one-sample t-test and TOST",
                "paired-tost": "paired t-test and TOST"}


def _method_text(st: Mapping, entry: Mapping | None = None) -> str:
    m = st.get("method")
    if m is None:   # a result stored before the unpaired tests
        return "paired t-test and TOST (by repeat)"
    text = _METHOD_TEXT.get(m, str(m))
    if entry is not None and entry.get("scope") == "cases":
        return f"{text} of the {st.get('n')} case differences"
    if m == "one-sample-tost":
        text += (" against the single simulated value (a deterministic test)" if st.get("reference") == "simulated"
                 else " against the single measured value, taken as exact")
    return text


def _verdict(st: Mapping | None, entry: Mapping) -> str:
    if not st:
        return entry.get("error") or "no statistics"
    parts = [f"{_method_text(st, entry)}: {'significant' if st.get('significant') else 'no significant'} "
             f"difference (t = {fmt(st.get('t'))}, p = {fmt(st.get('p'), 'p')})",
             f"relative error {fmt(st.get('relative_error_percent'), 'pct')} %"]
    if st.get("ci_low") is not None:
        level = fmt((st.get("ci_level") or 0) * 100, "g4")
        parts.append(f"mean difference {fmt(st.get('mean_difference'))}, {level} % "
                     f"CI {fmt(st.get('ci_low'))} to {fmt(st.get('ci_high'))}")
    if "equivalent" in st:
        parts.append(f"equivalent within ±{fmt(st.get('tolerance'))}: {'yes' if st.get('equivalent') else 'no'} "
                     f"(TOST p = {fmt(st.get('tost_p'), 'p')})")
        if "power" in st:
            parts.append(f"power {fmt(st.get('power'), 'g4')}")
    if entry.get("all_cases_equivalent") is not None and entry.get("scope") == "cases":
        parts.append(f"every case equivalent: {'yes' if entry['all_cases_equivalent'] else 'no'}")
    return "; ".join(parts)


def _stat_rows(st: Mapping, u: str) -> list[tuple[str, Any, str]]:
    sizes = ([("pairs", st.get("n"), "int")] if st.get("method") == "paired-tost" else
             [("simulated values", st.get("n_simulated"), "int"), ("measured values", st.get("n_measured"), "int")])
    rows = [("method", _method_text(st), "text"), *sizes,
            (f"mean simulated ({u})", st.get("mean_simulated"), "g4"),
            (f"sd simulated ({u})", st.get("sd_simulated"), "g4"),
            (f"mean measured ({u})", st.get("mean_measured"), "g4"),
            (f"sd measured ({u})", st.get("sd_measured"), "g4"),
            (f"mean difference, simulated − measured ({u})", st.get("mean_difference"), "g4"),
            (f"standard error of the difference ({u})", st.get("se_difference"), "g4"),
            (f"{fmt((st.get('ci_level') or 0) * 100, 'g4')} % CI, low ({u})", st.get("ci_low"), "g4"),
            (f"{fmt((st.get('ci_level') or 0) * 100, 'g4')} % CI, high ({u})", st.get("ci_high"), "g4"),
            (f"95 % CI, low ({u})", st.get("ci95_low"), "g4"), (f"95 % CI, high ({u})", st.get("ci95_high"), "g4"),
            ("t", st.get("t"), "g4"), ("df", st.get("df"), "g4"), ("p (t-test)", st.get("p"), "p"),
            (f"significant at α = {fmt(st.get('alpha'))}", st.get("significant"), "bool"),
            ("relative error (%)", st.get("relative_error_percent"), "pct"),
            (f"equivalence tolerance ± ({u})", st.get("tolerance"), "g4"),
            ("p (TOST)", st.get("tost_p"), "p"), ("equivalent", st.get("equivalent"), "bool")]
    if "power" in st:
        reps = st.get("repeats_for_80_power")
        rows += [("power of the TOST (true difference 0)", st.get("power"), "g4"),
                 ("power with unlimited simulated repeats", st.get("power_limit"), "g4"),
                 ("simulated repeats for 80 % power", reps if reps is not None else
                  ("not reachable" if st.get("method") != "paired-tost" else None), "int"),
                 ("measured values for 80 % power", st.get("measured_for_80_power"), "int"),
                 ("pairs for 80 % power", st.get("pairs_for_80_power"), "int"),
                 ("power note", st.get("power_note"), "text")]
    pr = st.get("paired")
    if pr and st.get("method") != "paired-tost":
        rows += [("paired t-test by position (not a model of these data): t", pr.get("t"), "g4"),
                 ("paired t-test by position: p", pr.get("p"), "p")]
    return rows


def _verification_block(w: _Writer, sd: StepData, slug: str) -> str:
    from . import figures

    ver = (sd.result or {}).get("verification")
    if not ver:
        return ""
    n_cases = len(ver.get("cases") or [])
    n_ver = sd.n_runs("verification")
    reps = int(ver.get("repeats") or 1)
    n_det = sum(1 for c in ver.get("cases") or [] if c.get("deterministic"))
    same = (f" ({n_det} deterministic case(s) ran once: without a random fill or pose jitter its repeats "
            f"would be the same run)" if n_det and reps > 1 else
            (f" (identical repeats are one run: {n_cases * reps} planned, {n_ver} distinct)"
             if n_ver < n_cases * reps else ""))
    out = ["<h3>Verification</h3>",
           f"<p>{n_ver} run(s) with the calibrated parameters, {n_cases} case(s) x {ver.get('repeats')} "
           f"repeat(s){_e(same)}, compared with the measurements; significance level α = "
           f"{fmt(ver.get('alpha'))}. The simulated runs of a case and its measured values are independent "
           f"samples (seed k of the simulation has nothing to do with set k of the bench), so they are compared "
           f"unpaired: Welch's t-test and two one-sided tests (TOST) against the stated tolerance, or a one-sample "
           f"test when one side is a single value; several cases are combined by the paired test of the case "
           f"differences. A non-significant difference alone does not show agreement: the equivalence test, its "
           f"confidence interval and its power are the informative numbers.</p>"]
    cases_opts = {c["case"]: c.get("options") for c in ver.get("cases") or []}
    panels = []
    for index, entry in (ver.get("compare") or {}).items():
        u = unit_of(index)
        isl = _slug(index)
        st = entry.get("stats")
        verdict = _verdict(st, entry)
        klass = "ok" if st and st.get("equivalent") else ("bad" if st and st.get("equivalent") is False else "warn")
        out.append(f"<h4>{_e(index)} ({_e(u)})</h4><p class=\"verdict {klass}\">{_e(verdict)}.</p>")
        if st:
            rows = _stat_rows(st, u)
            srows = [{"statistic": s_, "value": v} for s_, v, _ in rows]
            fname = w.csv(f"{slug}_verification_{isl}_stats", srows, [Col("statistic", "statistic", "text"),
                                                                       Col("value", "value", "text")])
            cells = "".join(f"<tr><th>{_e(s_)}</th><td class=\"num\">{_e(fmt(v, k))}</td></tr>" for s_, v, k in rows)
            out.append(f'<div class="table"><p class="caption">Verification statistics &middot; <a class="csv" '
                       f'href="{_e(fname)}">{_e(fname)}</a> &middot; source {_e(entry.get("source", ""))}</p>'
                       f'<table class="kv"><tbody>{cells}</tbody></table></div>')
        pairs = []
        for p in entry.get("pairs") or []:
            cst = p.get("stats") or {}
            pairs.append({**p, "options": _case_text(cases_opts.get(p["case"])),
                          "method": cst.get("method") or p.get("error") or "", "ci_low": cst.get("ci_low"),
                          "ci_high": cst.get("ci_high"), "tost_p": cst.get("tost_p"),
                          "equivalent": cst.get("equivalent"), "power": cst.get("power")})
        out.append(w.table(f"{slug}_verification_{isl}_pairs", pairs, [
            Col("case", "case", "int"), Col("options", "case options", "text"),
            Col("n_simulated", "simulated runs", "int"), Col("simulated", f"simulated mean ({u})", "g6"),
            Col("n_measured", "measured values", "int"), Col("measured", f"measured mean ({u})", "g6"),
            Col("difference", f"difference ({u})", "g4"),
            Col("relative_error_percent", "relative error (%)", "pct"), Col("method", "test of the case", "text"),
            Col("ci_low", f"CI low ({u})", "g4"), Col("ci_high", f"CI high ({u})", "g4"),
            Col("tost_p", "p (TOST)", "p"), Col("equivalent", "equivalent", "bool"), Col("power", "power", "g4")],
            "Simulated and measured values per case"))
        sims = _verification_case_values(ver, index)
        cases = []
        for p in entry.get("pairs") or []:
            c = p["case"]
            meas = [float(x) for x in p.get("measured_values") or [p["measured"]]]
            sim = (p.get("simulated_values") or sims.get(c)
                   or ([float(p["simulated"])] if _is_num(p.get("simulated")) else []))
            if not sim:
                continue
            cases.append({"name": _case_text(cases_opts.get(c)) if cases_opts.get(c) else f"case {c}",
                          "measured_mean": float(np.mean(meas)), "measured_sd": _sd(meas),
                          "simulated_mean": float(np.mean(sim)), "simulated_sd": _sd(sim)})
        if cases:
            tol = (st or {}).get("tolerance") if st else entry.get("tolerance")
            eq = "" if not st or "equivalent" not in st else (
                "equivalent" if st["equivalent"] else "not equivalent")
            panels.append({"label": f"{index} ({u})", "cases": cases, "tolerance": tol,
                           "verdict": f"{index}: {eq} (rel. error {fmt((st or {}).get('relative_error_percent'), 'pct')} %)"
                           if st else index})
    if panels:
        fig = figures.verification_figure(panels, f"{sd.name}: verification, simulated vs measured (mean ± sd)")
        out.append(w.figure(f"fig_{slug}_verification", fig,
                            f"{sd.name}: simulated against measured per case, mean ± sd of the simulated runs "
                            f"and of the measured values"))
    return "\n".join(out)


def _fixed_block(w: _Writer, sd: StepData, slug: str) -> str:
    fixed = (sd.result or {}).get("fixed") or {}
    if not fixed:
        return ""
    rows = [{"key": k, "value": v.get("value"), "from": v.get("from") or "given in the campaign file"}
            for k, v in fixed.items()]
    return w.table(f"{slug}_fixed", rows, [Col("key", "parameter", "text"), Col("value", "value (-)", "g6"),
                                           Col("from", "taken from", "text")], "Parameters fixed in this step")


def _failed_block(w: _Writer, sd: StepData, slug: str) -> str:
    failed = (sd.result or {}).get("failed_runs") or []
    if not failed:
        return ""
    rows = [{**f, "values": _case_text(f.get("values"))} for f in failed]
    return "<h3>Failed runs</h3>\n" + w.table(f"{slug}_failed_runs", rows, [
        Col("phase", "phase", "text"), Col("point", "point/case", "int"), Col("repeat", "repeat", "int"),
        Col("values", "factor values / case", "text"), Col("error_type", "error", "text"),
        Col("message", "message", "text"), Col("run_key", "run key", "text")], "Runs that failed (never retried "
                                                                            "automatically: --retry-failed)")


def _step_section(w: _Writer, sd: StepData) -> str:
    slug = _slug(sd.name)
    s = sd.step
    kind = "calibration" if s.calibrates else "verification only"
    out = [f'<section id="step-{_e(slug)}">',
           f"<h2>Step {s.position + 1}: {_e(sd.name)} {_badge(sd.state)}</h2>"]
    what = f"test <code>{_e(s.test)}</code>, {kind}"
    if s.calibrates:
        what += (f"; factor(s) {', '.join(f'<code>{_e(n)}</code>' for n in s.factor_names)}; "
                 f"design {_e(_design_text(sd))}; surrogate {_e(s.surrogate)}")
    backend = (sd.result or {}).get("backend") or {}
    if backend:
        what += f"; backend {_e(backend.get('name'))} ({_e(backend.get('version'))})"
    out.append(f"<p>{what}.</p>")
    out.append(f"<p>{_runs_sentence(sd)}" + (" <b>Adaptive design.</b>" if sd.adaptive is not None else "") + "</p>")
    if sd.config_changed:
        out.append("<p class=\"note\">The campaign file changed for this step since it ran; the results below "
                   "are those of the stored run. Run the campaign again to update them.</p>")
    if sd.state == "failed":
        out.append(f"<div class=\"error\"><b>This step failed:</b> {_e(sd.error or 'no error recorded')}</div>")
    if sd.result is None:
        msg = ("Started but not finished (still running, or the run was interrupted: run the campaign "
               "again to resume); no result in the store yet." if sd.state == "running"
               else "Not run yet (no result in the store).")
        out.append(f"<p class=\"note\">{msg}</p></section>")
        return "\n".join(out)
    out.append(_fixed_block(w, sd, slug))
    if sd.adaptive is not None:
        out.append(_adaptive_block(w, sd, slug))
    out.append(_design_block(w, sd, slug))
    out.append(_replicate_block(w, sd, slug))
    out.append(_fit_block(w, sd, slug))
    out.append(_calibration_block(w, sd, slug))
    out.append(_refinement_block(w, sd, slug))
    out.append(_verification_block(w, sd, slug))
    out.append(_other_verification_block(w, sd, slug))
    out.append(_failed_block(w, sd, slug))
    warns = (sd.result or {}).get("warnings") or []
    if warns:
        out.append("<h3>Warnings</h3><ul>" + "".join(f"<li>{_e(x)}</li>" for x in warns) + "</ul>")
    out.append("</section>")
    return "\n".join(x for x in out if x)


def _other_verification_block(w: _Writer, sd: StepData, slug: str) -> str:
    """The same verification cases on the second backend, beside the calibration backend's."""
    other = (sd.result or {}).get("verification_other")
    if not other:
        return ""
    main = ((sd.result or {}).get("verification") or {}).get("compare") or {}
    b = other.get("backend") or {}
    rows = []
    for idx, entry in (other.get("compare") or {}).items():
        for which, e in (("calibration backend", main.get(idx) or {}), (b.get("name"), entry)):
            st = e.get("stats") or {}
            rows.append({"index": idx, "backend": which, "method": st.get("method"),
                         "diff": st.get("mean_difference"), "lo": st.get("ci_low"), "hi": st.get("ci_high"),
                         "rel": st.get("relative_error_percent"), "tol": e.get("tolerance"),
                         "eq": {True: "yes", False: "no"}.get(st.get("equivalent"), "no test"),
                         "tost": st.get("tost_p")})
    cols = [Col("index", "response", "text"), Col("backend", "backend", "text"), Col("method", "test", "text"),
            Col("diff", "mean difference"), Col("lo", "CI low"), Col("hi", "CI high"), Col("rel", "relative error (%)"),
            Col("tol", "tolerance"), Col("eq", "equivalent", "text"), Col("tost", "TOST p")]
    return (f"<h3>Verification on {_e(b.get('name'))}</h3><p>The verification cases again at the calibrated "
            f"values on {_e(b.get('name'))} ({_e(b.get('version'))}), beside the calibration backend's: calibrate "
            f"here, check there. Only the calibration backend's verdict decides refinement.</p>"
            + w.table(f"{slug}_verification_other", rows, cols, "Verification on both backends"))


def _refinement_block(w: _Writer, sd: StepData, slug: str) -> str:
    """The step's refinement rounds: box, runs, surrogate kept, solution, verdict, reasons."""
    ref = (sd.result or {}).get("refinement")
    if not ref:
        return ""
    rows = []
    for r in ref.get("rounds") or []:
        ver = r.get("verification") or {}
        rows.append({
            "round": r.get("round"),
            "box": "; ".join(f"{k} {fmt(lo, 'g4')} to {fmt(hi, 'g4')}" for k, (lo, hi) in (r.get("box") or {}).items()),
            "runs": r.get("n_runs"),
            "surrogates": "; ".join(f"{k}: {v}" for k, v in (r.get("surrogates") or {}).items()),
            "solution": ", ".join(f"{k} = {fmt(v, 'g6')}" for k, v in (r.get("calibrated") or {}).items())
                        or (r.get("error") or "–"),
            "verdict": "; ".join(f"{k}: {'equivalent' if e.get('equivalent') else 'not equivalent' if e.get('equivalent') is False else 'no test'}"
                                 for k, e in ver.items()) or "–",
            "reasons": "; ".join(r.get("reasons") or []) or "none: settled",
        })
    cols = [Col("round", "round", "int"), Col("box", "box (fit and inversion region)", "text"),
            Col("runs", "DEM runs of the round", "int"), Col("surrogates", "surrogate kept", "text"),
            Col("solution", "solution", "text"), Col("verdict", "verification", "text"),
            Col("reasons", "what asked for another round", "text")]
    st = ref.get("settings") or {}
    head = (f"<h3>Refinement</h3><p>{ref.get('n_rounds')} refinement round(s), {ref.get('runs_added')} run(s) added "
            f"(max_rounds {st.get('max_rounds')}, max_runs {st.get('max_runs')}, shrink {st.get('shrink')}); "
            + ("the step verifies." if ref.get("verified") else
               "the step does not verify" + (f": {_e(ref.get('stop_reason'))}." if ref.get("stop_reason") else "."))
            + " Round 0 is the step's own design; each later round ran a design of the same type in a box "
            "around the previous solution, refitted every run inside it (trying the step's alternative "
            "surrogates and factor transforms, kept by predicted R²) and verified the new solution.</p>")
    return head + w.table(f"refinement_{slug}", rows, cols, "Refinement rounds") + _refinement_figure(w, sd, slug)


def _refinement_figure(w: _Writer, sd: StepData, slug: str) -> str:
    """One-factor steps: each round's runs, box and solution against the first target."""
    from . import figures

    r = sd.result or {}
    ref = r.get("refinement") or {}
    names = sd.step.factor_names
    targets = r.get("targets") or []
    if len(names) != 1 or not targets or not ref.get("rounds"):
        return ""
    n, idx = names[0], targets[0]["index"]
    x0, y0 = _design_xy(r, names, idx)
    rows = ref.get("rows") or []
    rounds = []
    for rd in ref["rounds"]:
        k = rd["round"]
        if k == 0:
            x, y = x0[:, 0], y0
        else:
            pts = [(float(row[n]), float(row["indices"][idx])) for row in rows
                   if row.get("round") == k and row.get("state") == "complete"
                   and _is_num((row.get("indices") or {}).get(idx))]
            x = np.array([p[0] for p in pts])
            y = np.array([p[1] for p in pts])
        rounds.append({"round": k, "x": x, "y": y, "box": tuple((rd.get("box") or {}).get(n) or r["factors"][n]),
                       "solution": (rd.get("calibrated") or {}).get(n)})
    fig = figures.refinement_figure(label(n), f"{idx} ({unit_of(idx)})", rounds, targets[0]["value"],
                                    title=f"{sd.name}: runs and solution of each round")
    return w.figure(f"fig_{slug}_refinement", fig,
                    f"{sd.name}: the runs of each refinement round (shaded: its box), its solution (dashed) and the "
                    f"measured target")


def _verdicts(sd: StepData) -> str:
    ver = (sd.result or {}).get("verification") or {}
    parts = []
    for idx, entry in (ver.get("compare") or {}).items():
        st = entry.get("stats")
        if not st:
            parts.append(f"{idx}: no statistics")
        elif "equivalent" in st:
            parts.append(f"{idx}: {'equivalent' if st['equivalent'] else 'not equivalent'} "
                         f"(rel. error {fmt(st.get('relative_error_percent'), 'pct')} %)")
        else:
            parts.append(f"{idx}: rel. error {fmt(st.get('relative_error_percent'), 'pct')} %")
    return "; ".join(parts)


def _summary_block(w: _Writer, data: ReportData) -> str:
    rows = []
    for sd in data.steps:
        cal = (sd.result or {}).get("calibrated") or {}
        rows.append({
            "step": sd.name, "test": sd.step.test, "kind": "calibration" if sd.step.calibrates else "verification",
            "state": sd.state,
            "design": (("adaptive" if sd.adaptive is not None else _design_text(sd)) if sd.step.calibrates else "–"),
            "design_runs": sd.n_runs("design") if sd.step.calibrates else None,
            "verification_runs": sd.n_runs("verification") if sd.step.verification is not None else None,
            "refine_runs": sd.n_runs("refine") if sd.step.calibrates else None,
            "total": len(sd.all_run_keys()),
            "failed": sd.n_failed(),
            "calibrated": ", ".join(f"{k} = {fmt(v, 'g6')}" for k, v in cal.items()) or "–",
            "verification": _verdicts(sd) or "–",
            "error": sd.error if sd.state == "failed" else "",
        })
    cols = [Col("step", "step", "text"), Col("test", "test", "text"), Col("kind", "kind", "text"),
            Col("state", "state", "text"), Col("design", "design", "text"), Col("design_runs", "design DEM runs", "int"),
            Col("refine_runs", "refinement DEM runs", "int"),
            Col("verification_runs", "verification DEM runs", "int"), Col("total", "DEM runs", "int"),
            Col("failed", "failed runs", "int"), Col("calibrated", "calibrated (-)", "text"),
            Col("verification", "verification", "text"), Col("error", "error", "text")]
    total = sum(r["total"] for r in rows)
    return ("<section id=\"summary\"><h2>Steps</h2>\n"
            + w.table("steps", rows, cols, f"The steps in order; {total} DEM run(s) in all (a run shared by two "
                                           f"steps counts for each)") + "</section>")


def parameter_table(data: ReportData) -> tuple[list[dict], list[Col]]:
    """Rows and columns of the final calibrated-parameter table (``parameters.csv``): every
    parameter of the campaign with its value (calibrated, else the campaign's start value), its
    confidence interval, the step that calibrated it, that step's design range and verdict."""
    c = data.campaign
    params = data.status.get("parameters") or {}
    src = data.status.get("parameter_steps") or {}
    by_name = {sd.name: sd for sd in data.steps}
    keys = list(c.base_parameters)
    keys += [k for k in params if k not in keys]
    rows = []
    for k in keys:
        pair, _, pname = k.rpartition(".")
        step = src.get(k)
        sd = by_name.get(step) if step else None
        rng = (sd.result or {}).get("factors", {}).get(k) if sd else None
        ci = _ci_of(sd.result) if sd else {}
        iv = (ci.get("intervals") or {}).get(k) if ci else None
        rows.append({
            "key": k, "pair": pair, "name": pname,
            "value": params.get(k, c.base_parameters.get(k)),
            "ci": _interval_cell(ci, k) if step else "–",
            "ci_low": iv[0] if iv else None, "ci_high": iv[1] if iv else None,
            "source": f"calibrated in step {step}" if step else "not calibrated: start value of the campaign",
            "low": rng[0] if rng else None, "high": rng[1] if rng else None,
            "verification": (_verdicts(sd) or "–") if sd else "–",
        })
    cols = [Col("key", "parameter", "text"), Col("pair", "material pair", "text"), Col("name", "name", "text"),
            Col("value", "value (-)", "g6"), Col("ci", "confidence interval (-)", "text"),
            Col("ci_low", "CI low (-)", "g6", html=False), Col("ci_high", "CI high (-)", "g6", html=False),
            Col("source", "source", "text"), Col("low", "design range low (-)", "g6"),
            Col("high", "design range high (-)", "g6"), Col("verification", "verification of that step", "text")]
    return rows, cols


def parameters_csv(data: ReportData) -> str:
    """The text of the report's ``parameters.csv`` (:func:`parameter_table`, :func:`table_csv`)."""
    rows, cols = parameter_table(data)
    return table_csv(rows, cols)


def _parameter_block(w: _Writer, data: ReportData) -> str:
    rows, cols = parameter_table(data)
    return ("<section id=\"parameters\"><h2>Calibrated parameters</h2>\n"
            + w.table("parameters", rows, cols, "The final contact-parameter table (dimensionless coefficients)")
            + "</section>")


# -- the verification pile ------------------------------------------------------------------------
def _pile_run(data: ReportData) -> tuple[StepData, dict, str] | None:
    """(step, run dict, which) of the pile to show: a lifting-cylinder verification run, else a design run."""
    for phase in ("verification", "design"):
        for sd in data.steps:
            if sd.step.test != "lifting-cylinder":
                continue
            for ln in sorted((x for x in sd.links if x["phase"] == phase), key=lambda x: (x["point"], x["repeat"])):
                run = sd.runs.get(ln["run_key"])
                if run and run["state"] == "complete":
                    return sd, run, f"{phase} run (case/point {ln['point']}, repeat {ln['repeat']})"
    return None


def _pile_positions(run: Mapping, out: Path, log, execution_options: Mapping | None = None
                    ) -> tuple[np.ndarray, np.ndarray, dict, str]:
    """Sphere centres and radii (m) of the final pile, from the cache or by re-running the run.

    ``execution_options`` are the campaign's backend options that do not change results
    (``threads``, ...; not part of the stored run): the re-run uses them as the campaign's
    workers did (the engine's default of all cores oversubscribes a machine that is busy)."""
    cache = out / f"pile_{run['run_key']}.npz"
    if cache.is_file():
        with np.load(cache) as z:
            meta = json.loads(str(z["meta"]))
            return z["centres_m"], z["radii_m"], meta, f"positions read from the cache {cache.name}"
    from ..campaign.config import material_from_dict
    from ..campaign.runner import make_backend
    from ..virtual import get_test

    backend = make_backend(run["backend"], {**(run.get("backend_options") or {}), **dict(execution_options or {})})
    version = str(backend.version())
    if version != run["backend_version"]:
        raise DataError(f"backend {run['backend']} here is version {version!r}, the stored run used "
                        f"{run['backend_version']!r}; the re-run would not be the stored run.")
    if log is not None:
        log(f"re-running the verification pile on backend {run['backend']} ...")
    t0 = time.perf_counter()
    outcome = get_test(run["test"]).run(backend, material=material_from_dict(run["material"]),
                                        params=run["parameters"], options=run["options"], progress=False)
    c, r, _ = outcome.result.sphere_positions_m(outcome.scene.templates)
    meta = {"base_radius_m": float(outcome.scene.meta["base_radius_m"]), "angle_deg": outcome.indices.get("angle_of_repose_deg"),
            "n_bodies": int(outcome.result.n_bodies), "wall_time_s": time.perf_counter() - t0}
    np.savez_compressed(cache, centres_m=c, radii_m=r, meta=json.dumps(meta))
    return c, r, meta, f"re-run on backend {run['backend']} ({version}) in {meta['wall_time_s']:.3g} s"


def _pile_block(w: _Writer, data: ReportData, pile: bool, log) -> str:
    out = ["<section id=\"pile\"><h2>Angle of repose of a verification pile</h2>"]
    if not pile:
        out.append("<p class=\"note\">Skipped (--no-pile).</p></section>")
        return "\n".join(out)
    found = _pile_run(data)
    if found is None:
        out.append("<p class=\"note\">No completed lifting-cylinder run in this campaign.</p></section>")
        return "\n".join(out)
    sd, run, which = found
    try:
        from ..campaign.runner import EXECUTION_ONLY_BACKEND_OPTIONS

        execution = {k: v for k, v in (data.campaign.backend_options or {}).items()
                     if k in EXECUTION_ONLY_BACKEND_OPTIONS} if data.campaign.backend == run["backend"] else {}
        c, r, meta, how = _pile_positions(run, w.out, log, execution)
        from ..aor import angle_from_image, render_side_view
        from ..virtual.repose import LiftingCylinderTest

        R = meta["base_radius_m"]
        c, r = LiftingCylinderTest.on_disc(c, r, R)
        # measured as the test measured it (its profile options): reproduces the stored angle
        res = LiftingCylinderTest.measure_pile(c, r, R, run.get("options") or {})
        image, img_res, img_note = None, None, ""
        try:
            image, _ = render_side_view(c, r, base_z_m=0.0,
                                        pixel_size_m=max(float(np.median(r)) / 4.0, 1e-5))
            img_res = angle_from_image(image, pile="dark")
        except DoeStrawError as exc:
            image, img_res, img_note = None, None, f" The side view could not be measured: {exc}"
    except (DoeStrawError, ImportError, OSError, KeyError) as exc:
        out.append(f"<p class=\"note\">The pile of step {_e(sd.name)} could not be re-run here: {_e(exc)}</p></section>")
        return "\n".join(out)
    from .figures import pile_figure

    stored = (run.get("indices") or {}).get("angle_of_repose_deg")
    same = ""
    if _is_num(stored):
        diff = res.angle_deg - float(stored)
        same = (f" The stored run gave {fmt(float(stored), 'g6')} deg; the re-measured pile "
                f"{'reproduces it' if abs(diff) < 1e-6 else f'differs by {diff:+.3g} deg'}.")
    params = run.get("parameters") or {}
    pp = ", ".join(f"{k} = {fmt(v, 'g6')}" for k, v in params.items() if k.startswith(data.campaign.material.particle_pair))
    out.append(f"<p>Step <b>{_e(sd.name)}</b>, {_e(which)}, {_e(how)}; {len(r)} spheres on the base disc; "
               f"parameters {_e(pp)}. Angle from the particle positions "
               f"(profiles in {len(res.directional_deg)} directions): <b>{fmt(res.angle_deg, 'g4')} deg</b>"
               + (f"; from the rendered side view measured as a photo: {fmt(img_res.angle_deg, 'g4')} deg"
                  if img_res is not None else "") + f".{_e(same)}{_e(img_note)}</p>")
    rows = [{"direction": d, "angle": a} for d, a in res.directional_deg.items()]
    if img_res is not None:
        rows += [{"direction": "side view, left flank", "angle": img_res.left_deg},
                 {"direction": "side view, right flank", "angle": img_res.right_deg}]
    out.append(w.table("pile_angles", rows, [Col("direction", "direction (deg from +x) / view", "g4"),
                                             Col("angle", "angle of repose (deg)", "g4")], "Flank angles of the pile"))
    fig = pile_figure(res, image, img_res, title=f"{sd.name}: verification pile")
    out.append(w.figure("fig_pile", fig, f"{sd.name}: surface profiles and flank lines of the pile, and its side view"))
    out.append("</section>")
    return "\n".join(out)


# =================================================================================================
# the page
# =================================================================================================
_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0 auto;max-width:1200px;padding:0 1.5em 3em;
color:#222;line-height:1.45}
h1{margin-top:1em}h2{border-bottom:2px solid #ccc;padding-bottom:.2em;margin-top:2em}h3{margin-top:1.5em}
table{border-collapse:collapse;font-size:.85em;margin:.2em 0 1em}th,td{border:1px solid #ddd;padding:.2em .5em;
text-align:left;vertical-align:top}th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
table.kv th{font-weight:normal}div.table{overflow-x:auto}p.caption{margin:.6em 0 .2em;font-size:.9em;color:#444}
a.csv{font-family:monospace;font-size:.9em}figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}.badge{font-size:.6em;padding:.15em .5em;border-radius:.6em;vertical-align:middle;
color:#fff}.badge.ok{background:#2a7d2a}.badge.bad{background:#b22}.badge.warn{background:#b80}
.error{background:#fde8e8;border-left:4px solid #b22;padding:.5em 1em}.note{background:#fff6e0;border-left:4px solid
#b80;padding:.4em 1em}.verdict.ok{color:#2a7d2a}.verdict.bad{color:#b22}.small{font-size:.85em;color:#555}
p.equation{font-family:monospace;font-size:.85em}nav ul{columns:2}code{font-size:.9em}
"""


def build_report(data: ReportData, out_dir: str | Path, *, pile: bool = True,
                 log: Callable[[str], None] | None = None) -> Path:
    """Write the report of already loaded :class:`ReportData` into ``out_dir``; returns index.html."""
    import doe_straw

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"the report directory {str(out)!r} is a file; give a directory with --out.")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the report directory {str(out)!r}: {exc.strerror or exc}.") from None
    w = _Writer(out)
    c = data.campaign
    states = [sd.state for sd in data.steps]
    n_done = states.count("complete")
    backends = sorted({(sd.result or {}).get("backend", {}).get("name") for sd in data.steps if sd.result} - {None})
    head = [
        "<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
        f"<title>{_e(c.name)}: calibration report</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
        f"<h1>Calibration report: {_e(c.name)}</h1>",
        f"<p>{_e(c.description)}</p>" if c.description else "",
        f"<p class=\"small\">Campaign file {_e(c.path or '(in memory)')}; run store {_e(data.store_path)}; "
        f"backend {_e(', '.join(backends) or c.backend)}; {n_done} of {len(states)} step(s) complete; "
        f"written {_e(time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(data.created)))} by doe-straw "
        f"{_e(doe_straw.__version__)}. Tables link their CSV files; figures are the PNG files beside this page.</p>",
    ]
    failed = [sd for sd in data.steps if sd.state == "failed"]
    if failed:
        head.append("<div class=\"error\"><b>Failed step(s):</b> " + "; ".join(
            f"{_e(sd.name)}: {_e(sd.error or 'no error recorded')}" for sd in failed) + "</div>")
    if not any(sd.result for sd in data.steps):
        head.append("<p class=\"note\">No step of this campaign has a result in the store yet.</p>")
    toc = ["<nav><ul>", '<li><a href="#summary">Steps</a></li>', '<li><a href="#parameters">Calibrated parameters</a></li>']
    toc += [f'<li><a href="#step-{_e(_slug(sd.name))}">Step {sd.step.position + 1}: {_e(sd.name)}</a> ({_e(sd.state)})</li>'
            for sd in data.steps]
    toc += ['<li><a href="#pile">Angle of repose of a verification pile</a></li>', "</ul></nav>"]
    body = [_summary_block(w, data), _parameter_block(w, data)]
    body += [_step_section(w, sd) for sd in data.steps]
    body.append(_pile_block(w, data, pile, log))
    page = "\n".join([x for x in head if x] + toc + body + ["</body>", "</html>", ""])
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def write_report(campaign, out_dir: str | Path, store=None, *, pile: bool = True,
                 log: Callable[[str], None] | None = None) -> Path:
    """Write the HTML report of a campaign and its tables as CSV.

    Parameters
    ----------
    campaign : str, Path or doe_straw.campaign.Campaign
        The campaign file or a loaded campaign.
    out_dir : str or Path
        Output directory (created if needed); files of an earlier report there are
        overwritten, other files are left alone.
    store : None, str, Path or doe_straw.campaign.Store
        The run store (default: the campaign's).
    pile : bool, default True
        Re-run one lifting-cylinder verification run for the angle-of-repose figure (its
        positions are cached in ``out_dir``).
    log : callable, optional
        Receives progress lines.

    Returns
    -------
    Path
        ``out_dir / "index.html"``.

    Raises
    ------
    ConfigError
        The campaign file does not validate, the store does not exist, ``out_dir`` cannot
        be created.
    """
    data = load_report_data(campaign, store)
    return build_report(data, out_dir, pile=pile, log=log)
