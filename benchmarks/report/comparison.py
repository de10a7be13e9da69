"""The daVinciNet paper beside this run: every cell of its Tables II and III next to this run's rows.

``dvbench report`` writes :func:`paper_comparison` to ``tables/paper_comparison.md``
when the run's protocol is the paper's; the quoted values are those of
:mod:`benchmarks.report.paper`.
"""

from __future__ import annotations

import math
import re

from dvbase.forecast import STATE

from . import paper
from ..results import is_oracle
from .cells import RunCells, closest_step
from .formatting import count_or_unknown, count_text, md_text, method_label, number_text, var_md
from .quoted import axis_mean, quoted_number, quoted_values
from .stats import AXIS_MEAN
from .tables import TABLE2_METRICS, table2


def comparison_methods(at: dict, manifest: dict, methods: list[str]) -> list[tuple[str, str]]:
    """``(method, label)`` of this run's rows in :func:`paper_comparison`.

    ``hold``, the best Kalman filter (the ``kf-*`` method of the lowest mean
    x,y,z MAE), then every other non-oracle trajectory method in table order.

    Parameters
    ----------
    at : dict
        ``{(method, variable, metric): cell}`` at 1 s (``table2(...)["cells"]``).
    manifest : dict
    methods : list of str
        Methods in table order (:func:`~benchmarks.report.cells.method_order`).
    """
    have = [m for m in methods if any(k[0] == m for k in at) and not is_oracle(manifest, m)]
    kfs = [m for m in have if m.startswith("kf-") and (m, AXIS_MEAN, "mae") in at]
    best = min(kfs, key=lambda m: (at[(m, AXIS_MEAN, "mae")]["mean"], m)) if kfs else None
    rows = [("hold", method_label(manifest, "hold"))] if "hold" in have else []
    if best:
        rows.append((best, method_label(manifest, best) + " (best Kalman filter)"))
    return rows + [(m, method_label(manifest, m)) for m in have if m != "hold" and not m.startswith("kf-")]


def _comparison_intro(manifest: dict) -> str:
    ds = manifest.get("dataset", {})
    return (f"The daVinciNet paper's Tables II and III ({paper.CITATION}), {paper.QUOTED_NOTE}: as printed, on "
            f"its copy of JIGSAWS Suturing ({paper.PAPER_COPY}). This run: `{ds.get('name', '')}`, "
            f"{count_or_unknown(ds.get('n_trials', '?'), 'trial')} of {count_text(len(ds.get('users', {})), 'user')}, "
            f"{count_text(len(manifest.get('folds', [])), 'LOUO fold')}, preset "
            f"`{manifest.get('config', {}).get('preset')}`; "
            "each of its cells is the mean over the folds (for a method marked (k seeds), of its means over "
            "seeds). The paper reports no `hold`, so the ratio of a quoted cell to this run's `hold` compares "
            "two copies of the data (cross-copy).")


def _trajectory_lines(t2: dict, here: list[tuple[str, str]], hold: dict | None) -> list[str]:
    """The Table II comparison, or with ``hold`` (``{(variable, metric): mean}``) its ratios to hold."""
    cols = t2["columns"]
    lines = ["| method | metric | " + " | ".join(var_md(v) for v in cols) + " |", "|---|---|" + "---|" * len(cols)]

    def cell(x, v, metric):
        if x is None or not math.isfinite(x):
            return "–"
        if hold is None:
            return number_text(x, metric)
        h = hold.get((v, metric))
        return f"{x / h:.2f}" if h else "–"

    rows_of = t2.get("paper_rows", TABLE2_METRICS)  # in the paper's definitions: MAPE is ``mape``, |e / y|
    for m, values in t2["quoted"].items():
        for j, (metric, label) in enumerate(rows_of):
            row = [axis_mean(values, metric, cols) if v == AXIS_MEAN and metric != "mape" else values.get((v, metric))
                   for v in cols]
            lines.append(f"| {m if j == 0 else ''} | {md_text(label)} | "
                         + " | ".join(cell(x, v, metric) for x, v in zip(row, cols)) + " |")
    for m, name in here:
        if hold is not None and m == "hold":
            continue
        for j, (metric, label) in enumerate(rows_of):
            row = [t2["cells"].get((m, v, metric)) for v in cols]
            if all(c is None for c in row):
                continue
            lines.append(f"| {name if j == 0 else ''} | {md_text(label)} | "
                         + " | ".join(cell(c["mean"] if c else None, v, metric) for c, v in zip(row, cols)) + " |")
    return lines + [""]


def _state_lines(run: RunCells, quoted: list[dict]) -> list[str]:
    cells, manifest, methods = run
    state = [c for c in cells if c["task"] == STATE and c["metric"] == "accuracy"]
    if not state:
        return []
    step = closest_step(state, STATE, 1.0)
    secs = next(c["horizon_s"] for c in state if c["horizon_step"] == step)
    at = {c["method"]: c for c in state if c["horizon_step"] == step}
    from_paper = quoted_values(quoted, STATE, secs)
    if not from_paper:
        return []
    by_method = {m: k for k, m in paper.COUNTERPARTS.items() if paper.method_name(k) in from_paper}
    lines = [f"**Table III, {secs:g} s ahead**: state accuracy in %.", "",
             "| method | accuracy | counterpart |", "|---|---|---|"]
    for m, values in from_paper.items():
        mine = paper.COUNTERPARTS.get(paper.features_of(m), "")
        where = f"`{mine}`" + ("" if mine in at else " (not in this run)") if mine else ""
        lines.append(f"| {m} | {quoted_number(values.get(('state', 'accuracy')), 'accuracy')} | {where} |")
    for m in methods:
        if m in at:
            twin = paper.method_name(by_method[m]) if m in by_method else ""
            lines.append(f"| {method_label(manifest, m)} | {number_text(at[m]['mean'], 'accuracy')} | {twin} |")
    return lines + [""]


def _counterpart_line(t2: dict) -> str:
    parts = []
    for m in t2["quoted"]:
        features = paper.features_of(m)
        mine = paper.COUNTERPARTS.get(features)
        if mine:
            there = any(k[0] == mine for k in t2["cells"])
            parts.append(f"{features}: `{mine}`" + ("" if there else " (not in this run)"))
    return "Reproduced here by " + "; ".join(parts) + "." if parts else ""


def _d_lines(t2: dict, best_kf: str | None) -> list[str]:
    """What the paper's ``d`` errors are next to this run's ``hold``, per arm."""
    at, cols, lines = t2["cells"], t2["columns"], []
    for d in [v for v in cols if re.fullmatch(r"d\d+", v)]:
        k = d[1:]
        got = [values[(d, "mae")] for values in t2["quoted"].values() if (d, "mae") in values]
        hold = at.get(("hold", d, "mae"))
        if not got or hold is None:
            continue
        h, lo, hi = hold["mean"], min(got), max(got)
        where = ("every row of the paper is above holding the last position on this copy" if lo > h else
                 "every row of the paper is below it" if hi < h else "the paper's rows lie on both sides of it")
        kf = at.get((best_kf, d, "mae")) if best_kf else None
        rows = count_text(len(got), "row")
        text = (f"- **{d}**: the paper's MAE is {lo:.2f}-{hi:.2f} mm over its {rows}; this run's "
                f"`hold` scores {h:.2f} mm ({lo / h:.2f}-{hi / h:.2f} × hold, cross-copy): {where}"
                + (f"; `{best_kf}` scores {kf['mean']:.2f} mm." if kf else "."))
        axes = [f"{a}{k}" for a in "xyz"]
        ratios = [values[(d, "mae")] / axis_mean(values, "mae", axes) for values in t2["quoted"].values()
                  if (d, "mae") in values and axis_mean(values, "mae", axes)]
        mine = [at.get(("hold", a, "mae")) for a in axes]
        if ratios and None not in mine:
            text += (f" {d} MAE over the mean of {', '.join(axes)} MAE in the same row: "
                     f"{min(ratios):.2f}-{max(ratios):.2f} in the paper's rows, "
                     f"{h / (sum(c['mean'] for c in mine) / 3):.2f} for `hold` here.")
        lines.append(text)
    head = [f"**d, the distance from the camera tip, {t2['seconds']:g} s ahead (MAE):**", ""]
    return head + lines + [""] if lines else []


def paper_comparison(run: RunCells, quoted: list[dict]) -> str | None:
    """Every cell of the paper's Tables II and III beside this run's rows, as Markdown.

    The trajectory block gives RMSE, MAE and MAPE per coordinate and ``d`` at 1 s,
    MAPE in the paper's definition (``mape``, mean ``|e / y|``; labelled
    :data:`~benchmarks.report.tables.MAPE_PAPER_LABEL` in a run that also has ``mape_range``):
    the paper's rows as printed (their mean x,y,z: the mean of the six printed
    coordinates), then this run's ``hold``, best Kalman filter and other
    trajectory methods (:func:`comparison_methods`), each cell the mean over
    folds; then the same cells over this run's ``hold``. The state block gives
    the accuracy at 1 s of the paper's rows and of every state method of the run,
    with each paper row's counterpart. Last, the paper's ``d`` errors next to
    this run's ``hold``. ``dvbench report`` writes it to
    ``tables/paper_comparison.md``; docs/reproduce.md shows it for its JIGSAWS
    runs.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    quoted : list of dict
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`).

    Returns
    -------
    str or None
        None when no quoted trajectory row is at the run's 1 s step.
    """
    cells, manifest, methods = run
    t2 = table2(run, quoted)
    if t2 is None or not t2["quoted"]:
        return None
    here = comparison_methods(t2["cells"], manifest, methods)
    best_kf = next((m for m, name in here if name.endswith("(best Kalman filter)")), None)
    mape = (" MAPE is the paper's definition, the mean of |error / true value|, the one its rows are printed in; "
            "this run's Table II also gives MAPE (% of range)." if "mape_range" in dict(t2.get("rows", ())) else "")
    lines = [_comparison_intro(manifest), "",
             f"**Table II, {t2['seconds']:g} s ahead**: RMSE and MAE in mm, MAPE in % (a quoted row's mean x,y,z: "
             f"the mean of its six printed coordinates).{mape}", ""]
    lines += _trajectory_lines(t2, here, None)
    if any(m == "hold" for m, _ in here):
        hold = {(v, metric): c["mean"] for (m, v, metric), c in t2["cells"].items() if m == "hold"}
        lines += ["**The same cells over this run's `hold`** (× hold; a quoted row's: cross-copy):", ""]
        lines += _trajectory_lines(t2, here, hold)
    lines += [_counterpart_line(t2), ""]
    lines += _state_lines(run, quoted)
    lines += _d_lines(t2, best_kf)
    return "\n".join(lines)


PAPER_COMPARISON_CAVEATS = (
    "What differs from the paper's protocol besides the copy: the users available (fewer users, fewer and "
    "smaller folds), MAPE (the paper prints it without its 1/N and does not say which origin its positions "
    "are measured from), the video (frames resized for this project's feature extractor; the paper's "
    "resolution and VGG-16 features are not reproduced) and the training recipe, which the paper does not "
    "give. docs/reproduce.md has the details.")
"""The footnote of ``tables/paper_comparison.md``."""
