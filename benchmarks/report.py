"""``dvbench report DIR``: the paper-shaped tables, the figures and ``summary.md`` of a run.

Reads ``metrics.csv``, ``manifest.json`` and ``samples/`` of a results folder and
writes

- ``tables/table2.{md,tex,csv}``: trajectory RMSE, MAE and MAPE per axis and d at
  1 s, one block per method (the paper's Table II);
- ``tables/table3.{md,tex,csv}``: state accuracy (0.5, 1, 2 s), macro-F1 and Brier
  at 1 s per method (Table III), and current-frame recognition of the estimators;
- ``tables/per_horizon.csv``: every cell at every horizon;
- ``figures/``: see :mod:`benchmarks.figures`;
- ``summary.md``: what ran, the headline tables, the figures.

Every cell is the mean over folds with the std and a bootstrap 95 % CI over users;
the best non-oracle method of each column is bold and ``*`` marks a Wilcoxon
signed-rank p < 0.05 against it (:mod:`benchmarks.stats`). In a run with
``--seeds`` a method trained once per seed is labelled ``method (k seeds)``: its cell
is the mean over seeds of the fold-averaged value ± its std over seeds, and the CI
and the test use its per-fold means over seeds; the CSV tables gain ``n_seeds`` and
``std_seeds``.

When the run's protocol is the daVinciNet paper's (JIGSAWS Suturing, 10 Hz, T_obs =
20, the 1 s step; :func:`benchmarks.paper.protocol_mismatch`), Tables II and III also
carry the paper's rows as printed (:func:`benchmarks.paper.quoted_rows`) under a rule,
marked "quoted from Qin et al. 2020, not computed here" (in the CSV tables: a
``source`` column): never bold, in no test and no CI. The summary's headline table
gives every row's ratio to the run's ``hold`` (a quoted row's: a cross-copy ratio),
fig4 marks the paper's MAE at 1 s, and ``tables/paper_comparison.md``
(:func:`paper_comparison`) sets every cell of the paper's tables beside this run's.
``quoted=False`` (``--no-quoted``) leaves all of it out.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from . import paper
from .figures import write_figures
from .results import atomic_write_text, read_metrics
from .stats import AXIS_MEAN, better, summarize

TABLE2_METRICS = (("rmse", "RMSE (mm)"), ("mae", "MAE (mm)"), ("mape", "MAPE (%)"))
TABLE3_COLUMNS = ((0.5, "accuracy"), (1.0, "accuracy"), (2.0, "accuracy"), (1.0, "macro_f1"), (1.0, "brier"))
_LABELS = {"accuracy": "accuracy", "macro_f1": "macro-F1", "brier": "Brier"}
P_THRESHOLD = 0.05


class ReportError(ValueError):
    """A folder that holds no run results."""


# --------------------------------------------------------------------------- input
def load_run(out) -> tuple[list[dict], dict]:
    """``metrics.csv`` rows and ``manifest.json`` of a results folder."""
    out = Path(out)
    if not (out / "metrics.csv").is_file():
        raise ReportError(f"{out} has no metrics.csv; give the folder of a `dvbench run`")
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except FileNotFoundError:
        raise ReportError(f"{out} has no manifest.json; give the folder of a `dvbench run`") from None
    except ValueError as e:
        raise ReportError(f"{out}/manifest.json is not valid JSON: {e}") from None
    return read_metrics(out / "metrics.csv"), manifest


def method_order(manifest: dict, rows: list[dict]) -> list[str]:
    """The run's methods in registration order, any others after them, the oracles last.

    Parameters
    ----------
    manifest : dict
    rows : list of dict
        ``metrics.csv`` rows.
    """
    have = {r["method"] for r in rows}
    listed = [m for m in manifest.get("methods", []) if m in have]
    order = listed + sorted(have - set(listed))
    return [m for m in order if not is_oracle(manifest, m)] + [m for m in order if is_oracle(manifest, m)]


def is_oracle(manifest: dict, method: str) -> bool:
    """Whether the run's manifest marks ``method`` as an oracle.

    Parameters
    ----------
    manifest : dict
    method : str
    """
    return bool(manifest.get("method_info", {}).get(method, {}).get("oracle", False))


def closest_step(cells: list[dict], task: str, seconds: float) -> int | None:
    """The scored horizon step of ``task`` closest to ``seconds`` (ties: the shorter).

    Parameters
    ----------
    cells : list of dict
    task : str
    seconds : float
    """
    steps = {(c["horizon_step"], c["horizon_s"]) for c in cells if c["task"] == task}
    if not steps:
        return None
    return min(steps, key=lambda s: (abs(s[1] - seconds), s[0]))[0]


def trajectory_columns(manifest: dict, cells: list[dict]) -> list[str]:
    """Table II columns: per arm x, y, z, d, then the axis mean.

    Parameters
    ----------
    manifest : dict
    cells : list of dict
    """
    found = {c["variable"] for c in cells if c["task"] == TRAJECTORY and c["metric"] == "mae"}
    targets = list(manifest.get("dataset", {}).get("target_names", []))
    cols = []
    for name in targets:
        cols.append(name)
        m = re.fullmatch(r"z(\d+)", name)
        if m and f"d{m.group(1)}" in found:
            cols.append(f"d{m.group(1)}")
    cols = [c for c in cols if c in found]
    cols += sorted(v for v in found - set(cols) - {AXIS_MEAN} if re.fullmatch(r"d\d+", v))
    if AXIS_MEAN in found:
        cols.append(AXIS_MEAN)
    return cols


# --------------------------------------------------------------------------- cells
def _number(value: float, metric: str) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    if metric in ("accuracy", "macro_f1", "coverage95"):
        return f"{100 * value:.1f}"
    if metric in ("brier", "nll"):
        return f"{value:.3f}"
    return f"{value:.2f}"


def _mark(c: dict) -> str:
    p = c["p_vs_best"]
    return "*" if (not c["best"]) and math.isfinite(p) and p < P_THRESHOLD else ""


def _spread(c: dict) -> float:
    # the std over seeds for a method trained once per seed, else over folds
    return c["std_seeds"] if c.get("n_seeds", 0) >= 2 else c["std"]


def md_cell(c: dict | None) -> str:
    """A table cell in Markdown: ``mean* ± std [low, high]``, bold for the best ("–" for none).

    The std is over folds, or over seeds for a method run once per seed (``n_seeds``
    of 2 or more).
    """
    if c is None:
        return "–"
    m = c["metric"]
    mean = _number(c["mean"], m)
    mean = f"**{mean}**" if c["best"] else mean + _mark(c)
    std = _number(_spread(c), m)
    ci = f" [{_number(c['ci_low'], m)}, {_number(c['ci_high'], m)}]" if math.isfinite(c["ci_low"]) else ""
    return f"{mean} ± {std}{ci}"


def tex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters, ±, < and > escaped."""
    text = re.sub(r"([_%&#$])", r"\\\1", str(text))
    return text.replace("±", "$\\pm$").replace("<", "$<$").replace(">", "$>$")


def tex_cell(c: dict | None) -> str:
    """A table cell in LaTeX, like :func:`md_cell` ("--" for none)."""
    if c is None:
        return "--"
    m = c["metric"]
    mean = _number(c["mean"], m)
    mean = f"\\textbf{{{mean}}}" if c["best"] else mean + ("$^{*}$" if _mark(c) else "")
    std = _number(_spread(c), m).replace("–", "--")
    if math.isfinite(c["ci_low"]):
        ci = f"{_number(c['ci_low'], m)}, {_number(c['ci_high'], m)}"
        return f"\\begin{{tabular}}[t]{{@{{}}r@{{}}}}{mean}$\\pm${std}\\\\{{\\scriptsize[{ci}]}}\\end{{tabular}}"
    return f"{mean}$\\pm${std}"


def _count(n: int, noun: str) -> str:
    """``"1 seed"``, ``"3 seeds"``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _label(manifest: dict, method: str) -> str:
    n = len(manifest.get("method_info", {}).get(method, {}).get("seeds") or ())
    return (method + (" (oracle)" if is_oracle(manifest, method) and "oracle" not in method else "")
            + (f" ({_count(n, 'seed')})" if n else ""))


def _var_tex(v: str) -> str:
    m = re.fullmatch(r"([a-z]+)(\d+)", v)
    if v == AXIS_MEAN:
        return "mean $xyz$"
    return f"${m.group(1)}_{{{m.group(2)}}}$" if m else tex_escape(v)


def _var_md(v: str) -> str:
    return "mean x,y,z" if v == AXIS_MEAN else v


def _csv(records: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in records:
        w.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in columns])
    return buf.getvalue()


CELL_COLUMNS = ["method", "oracle", "task", "horizon_step", "horizon_s", "variable", "metric", "mean", "std",
                "ci_low", "ci_high", "n_folds", "better", "best", "best_method", "p_vs_best"]
SEED_CELL_COLUMNS = CELL_COLUMNS + ["n_seeds", "std_seeds"]
"""The CSV tables' columns in a run with ``--seeds``."""


def _columns(manifest: dict) -> list[str]:
    return SEED_CELL_COLUMNS if manifest.get("seeds") is not None else CELL_COLUMNS


# --------------------------------------------------------------------------- quoted rows
SOURCE_COLUMN = "source"
"""The column the CSV tables gain when they quote the paper: ``computed`` or :data:`benchmarks.paper.QUOTED_NOTE`."""


def quoted_values(quoted: list[dict], task: str, seconds: float) -> dict:
    """``{method: {(variable, metric): value}}`` of the quoted rows of ``task`` at ``seconds``, in file order.

    Parameters
    ----------
    quoted : list of dict
        Rows of :func:`benchmarks.paper.quoted_rows`.
    task : str
    seconds : float
        The table's horizon; rows at another horizon are left out.
    """
    out: dict = {}
    for r in quoted:
        if r["task"] == task and abs(r["horizon_s"] - seconds) < 1e-9:
            out.setdefault(r["method"], {})[(r["variable"], r["metric"])] = r["value"]
    return out


def quoted_number(value: float | None, metric: str) -> str:
    """A quoted cell as the paper printed it: two decimals, accuracy in % ("–" for none).

    Parameters
    ----------
    value : float or None
        The quoted row's value (accuracy as a fraction).
    metric : str
    """
    if value is None:
        return "–"
    return f"{100 * value:.2f}" if metric == "accuracy" else f"{value:.2f}"


def _quoted_legend(what: str) -> str:
    return (f"Rows under the rule are {paper.QUOTED_NOTE}: the daVinciNet paper's {what} as printed, on its "
            f"copy of JIGSAWS Suturing ({paper.PAPER_COPY}); never bold, in no test and no CI.")


def _md_rule(n_columns: int) -> str:
    """The Markdown row that stands for the rule above the quoted rows."""
    return f"| *{paper.QUOTED_NOTE}* |" + " |" * (n_columns - 1)


def _tex_rule(n_columns: int) -> list[str]:
    note = tex_escape(paper.QUOTED_NOTE[0].upper() + paper.QUOTED_NOTE[1:]).replace("al. ", "al.\\ ")
    return ["\\midrule[\\heavyrulewidth]", f"\\multicolumn{{{n_columns}}}{{l}}{{\\emph{{{note}}}}} \\\\",
            "\\midrule"]


def _quoted_record(method: str, task: str, step: int, seconds: float, variable: str, metric: str,
                   value: float) -> dict:
    """A quoted cell as a CSV table record: its value as the mean, no spread, no test."""
    nan = float("nan")
    return {"method": method, "oracle": False, "task": task, "horizon_step": step, "horizon_s": seconds,
            "variable": variable, "metric": metric, "mean": float(value), "std": nan, "ci_low": nan,
            "ci_high": nan, "n_folds": 0, "better": better(metric) or "", "best": False, "best_method": "",
            "p_vs_best": nan, "n_seeds": 0, "std_seeds": nan, SOURCE_COLUMN: paper.QUOTED_NOTE}


def _table_csv(records: list[dict], quoted: list[dict], manifest: dict) -> str:
    """The CSV table: computed cells, then the quoted ones with a ``source`` column (when there are any)."""
    if not quoted:
        return _csv(records, _columns(manifest))
    return _csv([{**c, SOURCE_COLUMN: "computed"} for c in records] + quoted,
                _columns(manifest) + [SOURCE_COLUMN])


# --------------------------------------------------------------------------- tables
def _legend(manifest: dict) -> str:
    n = len(manifest.get("folds", []))
    text = (f"Each cell: mean ± std over {n} LOUO folds [bootstrap 95 % CI over users]. Bold: the best "
            f"non-oracle method of the column; * : Wilcoxon signed-rank p < {P_THRESHOLD} against it, "
            "paired over folds.")
    n_seeds = {len(i["seeds"]) for i in manifest.get("method_info", {}).values() if i.get("seeds")}
    if n_seeds and max(n_seeds) >= 2:
        text += (" A method marked (k seeds) was trained once per seed: mean over the seeds of its "
                 "fold-averaged value ± its std over seeds; the CI and the test use its per-fold means "
                 "over seeds.")
    elif n_seeds:
        text += " A method marked (1 seed) was trained with the one seed of --seeds (± over folds)."
    return text


def table2(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict] = ()) -> dict | None:
    """Table II in Markdown, LaTeX and CSV (None when no method forecasts trajectories).

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.paper.quoted_for`): those at the
        table's horizon go under a rule, as printed.
    """
    step = closest_step(cells, TRAJECTORY, 1.0)
    if step is None:
        return None
    at = {(c["method"], c["variable"], c["metric"]): c for c in cells
          if c["task"] == TRAJECTORY and c["horizon_step"] == step}
    secs = next(c["horizon_s"] for c in cells if c["task"] == TRAJECTORY and c["horizon_step"] == step)
    cols = trajectory_columns(manifest, cells)
    traj = [m for m in methods if any(k[0] == m for k in at)]
    from_paper = quoted_values(quoted, TRAJECTORY, secs)
    title = f"Table II: trajectory prediction at {secs:g} s ({manifest.get('dataset', {}).get('name', '')})"
    legend = _legend(manifest) + (" " + _quoted_legend("Table II") if from_paper else "")
    md = [f"## {title}", "", legend, "",
          "| method | metric | " + " | ".join(_var_md(v) for v in cols) + " |",
          "|---|---|" + "---|" * len(cols)]
    tex = ["\\begin{table*}[t]", "\\centering",
           f"\\caption{{{tex_escape(title.split(': ', 1)[1])}. {tex_escape(legend)}}}",
           "\\label{tab:trajectory}", "\\small", "\\begin{tabular}{ll" + "r" * len(cols) + "}", "\\toprule",
           "Method & Metric & " + " & ".join(_var_tex(v) for v in cols) + " \\\\", "\\midrule"]
    records = []
    for i, m in enumerate(traj):
        for j, (metric, label) in enumerate(TABLE2_METRICS):
            row = [at.get((m, v, metric)) for v in cols]
            if all(c is None for c in row):
                continue
            name = _label(manifest, m) if j == 0 else ""
            md.append(f"| {name} | {label} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(name)} & {tex_escape(label)} & " + " & ".join(tex_cell(c) for c in row)
                       + " \\\\")
            records += [c for c in row if c is not None]
        if i < len(traj) - 1:
            tex.append("\\midrule")
    quoted_records = _quoted_table2(from_paper, cols, step, secs, md, tex)
    tex += ["\\bottomrule", "\\end{tabular}", "\\end{table*}", ""]
    return {"md": "\n".join(md) + "\n", "tex": "\n".join(tex), "csv": _table_csv(records, quoted_records, manifest),
            "step": step, "seconds": secs, "columns": cols, "methods": traj, "cells": at, "quoted": from_paper}


def _quoted_table2(from_paper: dict, cols: list[str], step: int, secs: float, md: list, tex: list) -> list[dict]:
    """Append the paper's Table II rows under a rule to ``md`` and ``tex``; their CSV records."""
    if not from_paper:
        return []
    md.append(_md_rule(len(cols) + 2))
    tex += _tex_rule(len(cols) + 2)
    records = []
    for i, (m, values) in enumerate(from_paper.items()):
        for j, (metric, label) in enumerate(TABLE2_METRICS):
            row = [values.get((v, metric)) for v in cols]
            if all(x is None for x in row):
                continue
            name = m if j == 0 else ""
            cells = [quoted_number(x, metric) for x in row]
            md.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
            tex.append(f"{tex_escape(name)} & {tex_escape(label)} & "
                       + " & ".join(x.replace("–", "--") for x in cells) + " \\\\")
            records += [_quoted_record(m, TRAJECTORY, step, secs, v, metric, x)
                        for v, x in zip(cols, row) if x is not None]
        if i < len(from_paper) - 1:
            tex.append("\\midrule")
    return records


def table3(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict] = ()) -> dict | None:
    """Table III (state prediction) and the recognition block, in Markdown, LaTeX and CSV.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.paper.quoted_for`): its state
        accuracies go under a rule in the 1 s accuracy column, as printed.
    """
    state = [c for c in cells if c["task"] == STATE]
    est = [c for c in cells if c["task"] == ESTIMATE]
    if not state and not est:
        return None
    title = f"Table III: surgical state prediction ({manifest.get('dataset', {}).get('name', '')})"
    s1 = next(c["horizon_s"] for c in state if c["horizon_step"] == closest_step(state, STATE, 1.0)) if state else 0.0
    from_paper = quoted_values(quoted, STATE, s1)
    legend = _legend(manifest) + (" " + _quoted_legend("Table III") if from_paper else "")
    md = []
    tex = ["\\begin{table}[t]", "\\centering",
           f"\\caption{{{tex_escape(title.split(': ', 1)[1])}. {tex_escape(legend)} "
           "Accuracy and macro-F1 in \\%.}",
           "\\label{tab:state}", "\\small"]
    records, quoted_records = [], []
    if state:
        cols = []
        for secs, metric in TABLE3_COLUMNS:
            step = closest_step(state, STATE, secs)
            s = next(c["horizon_s"] for c in state if c["horizon_step"] == step)
            if (step, metric) not in [(c[0], c[2]) for c in cols]:
                cols.append((step, s, metric))
        at = {(c["method"], c["horizon_step"], c["metric"]): c for c in state}
        rows = [m for m in methods if any(k[0] == m for k in at)]
        heads = [f"{_LABELS[m]} {s:g} s" for _, s, m in cols]
        md += ["| method | " + " | ".join(heads) + " |", "|---|" + "---|" * len(cols)]
        tex += ["\\begin{tabular}{l" + "r" * len(cols) + "}", "\\toprule",
                "Method & " + " & ".join(tex_escape(h) for h in heads) + " \\\\", "\\midrule"]
        for i, m in enumerate(rows):
            if i and is_oracle(manifest, m) and not is_oracle(manifest, rows[i - 1]):
                tex.append("\\midrule")  # the oracles below: they read the true labels
            row = [at.get((m, step, metric)) for step, _, metric in cols]
            md.append(f"| {_label(manifest, m)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(_label(manifest, m))} & " + " & ".join(tex_cell(c) for c in row) + " \\\\")
            records += [c for c in row if c is not None]
        quoted_records = _quoted_table3(from_paper, cols, s1, md, tex)
        tex += ["\\bottomrule", "\\end{tabular}"]
        md.append("")
    if est:
        at = {(c["method"], c["metric"]): c for c in est}
        rows = [m for m in methods if any(k[0] == m for k in at)]
        metrics = ("accuracy", "macro_f1", "brier")
        md += ["Current-frame recognition (causal state estimators, 0 s):", "",
               "| method | " + " | ".join(_LABELS[m] for m in metrics) + " |", "|---|---|---|---|"]
        tex += ["\\par\\medskip", "\\begin{tabular}{lrrr}", "\\toprule",
                "Recognition (0 s) & " + " & ".join(_LABELS[m] for m in metrics) + " \\\\", "\\midrule"]
        for m in rows:
            row = [at.get((m, metric)) for metric in metrics]
            md.append(f"| {_label(manifest, m)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(_label(manifest, m))} & " + " & ".join(tex_cell(c) for c in row) + " \\\\")
            records += [c for c in row if c is not None]
        tex += ["\\bottomrule", "\\end{tabular}"]
        md.append("")
    tex += ["\\end{table}", ""]
    head = [f"## {title}", "", legend + " Accuracy and macro-F1 in %.", ""]
    return {"md": "\n".join(head + md), "body": "\n".join(md), "tex": "\n".join(tex),
            "csv": _table_csv(records, quoted_records, manifest), "quoted": from_paper}


def _quoted_table3(from_paper: dict, cols: list[tuple], seconds: float, md: list, tex: list) -> list[dict]:
    """Append the paper's Table III rows under a rule to ``md`` and ``tex``; their CSV records.

    Parameters
    ----------
    from_paper : dict
        :func:`quoted_values` of the state rows.
    cols : list of tuple
        The table's ``(step, seconds, metric)`` columns; a quoted accuracy goes in
        the accuracy column at ``seconds``.
    seconds : float
    md, tex : list of str
        The table's lines so far.
    """
    if not from_paper:
        return []
    md.append(_md_rule(len(cols) + 1))
    tex += _tex_rule(len(cols) + 1)
    records = []
    for m, values in from_paper.items():
        row = [values.get(("state", metric)) if abs(s - seconds) < 1e-9 else None for _, s, metric in cols]
        cells = [quoted_number(x, metric) for x, (_, _, metric) in zip(row, cols)]
        md.append(f"| {m} | " + " | ".join(cells) + " |")
        tex.append(f"{tex_escape(m)} & " + " & ".join(x.replace("–", "--") for x in cells) + " \\\\")
        records += [_quoted_record(m, STATE, step, s, "state", metric, x)
                    for x, (step, s, metric) in zip(row, cols) if x is not None]
    return records


# --------------------------------------------------------------------------- summary
def axis_mean(values: dict, metric: str, columns: list[str]) -> float | None:
    """The mean over the axis columns (x1..z2) of a quoted row, like the ``xyz`` cell of a computed one.

    Parameters
    ----------
    values : dict
        ``{(variable, metric): value}`` of one quoted method (:func:`quoted_values`).
    metric : str
    columns : list of str
        The table's columns; None when one of its axis columns has no value.
    """
    axes = [v for v in columns if re.fullmatch(r"[xyz]\d+", v)]
    got = [values.get((v, metric)) for v in axes]
    return float(sum(got) / len(got)) if axes and None not in got else None


def _hold_mean(t2: dict, metric: str = "mae") -> float | None:
    c = t2["cells"].get(("hold", AXIS_MEAN, metric))
    return c["mean"] if c and math.isfinite(c["mean"]) and c["mean"] > 0 else None


HOLD_NOTE = "× hold: the row's mean x,y,z MAE over this run's `hold`."
CROSS_COPY_NOTE = (f"(cross-copy): a quoted row's mean x,y,z is the mean of its six printed cells, on the paper's "
                   f"copy ({paper.PAPER_COPY}), over this run's `hold` on this copy; the paper reports no hold.")


def _headline_mae(t2: dict, manifest: dict) -> list[str]:
    cols = t2["columns"]
    hold = _hold_mean(t2) if AXIS_MEAN in cols else None
    ratio = ["× hold"] if hold else []
    lines = [f"### Trajectory MAE (mm) at {t2['seconds']:g} s", "",
             "| method | " + " | ".join([_var_md(v) for v in cols] + ratio) + " |",
             "|---|" + "---|" * (len(cols) + len(ratio))]
    for m in t2["methods"]:
        mean = t2["cells"].get((m, AXIS_MEAN, "mae"))
        extra = [f"{mean['mean'] / hold:.3f}" if mean else "–"] if hold else []
        lines.append(f"| {_label(manifest, m)} | "
                     + " | ".join([md_cell(t2["cells"].get((m, v, "mae"))) for v in cols] + extra) + " |")
    if t2.get("quoted"):
        lines.append(_md_rule(len(cols) + len(ratio) + 1))
        for m, values in t2["quoted"].items():
            mean = axis_mean(values, "mae", cols)
            row = [quoted_number(mean if v == AXIS_MEAN else values.get((v, "mae")), "mae") for v in cols]
            extra = [f"{mean / hold:.3f} (cross-copy)" if mean is not None else "–"] if hold else []
            lines.append(f"| {m} | " + " | ".join(row + extra) + " |")
    lines.append("")
    if hold:
        lines += [HOLD_NOTE + (" " + CROSS_COPY_NOTE if t2.get("quoted") else ""), ""]
    return lines


def _seeds_lines(manifest: dict) -> list[str]:
    seeds = manifest.get("seeds")
    if seeds is None:
        return []
    info = manifest.get("method_info", {})
    seeded = [m for m in manifest.get("methods", []) if info.get(m, {}).get("seeds")]
    once = [m for m in manifest.get("methods", []) if m not in seeded]
    text = (f"- {_count(len(seeds), 'seed')} ({', '.join(str(s) for s in seeds)}): "
            + (", ".join(f"`{m}`" for m in seeded) + " trained once per seed (its random_state)"
               if seeded else "no method here is trained per seed"))
    if once:
        text += f"; {', '.join(f'`{m}`' for m in once)} once, with seed {manifest.get('seed')}"
    return [text]


def summary_markdown(manifest: dict, t2: dict | None, t3: dict | None, figures: list[Path],
                     out: Path) -> str:
    """The page a person reads first: what ran, the headline tables, the figures.

    Parameters
    ----------
    manifest : dict
    t2, t3 : dict or None
        :func:`table2` and :func:`table3`.
    figures : list of Path
        The figure files written.
    out : Path
        The results folder (links are relative to it).
    """
    cfg = manifest.get("config", {})
    ds = manifest.get("dataset", {})
    hs = cfg.get("horizons", [])
    rate = ds.get("rate_hz") or cfg.get("rate_hz") or 10.0
    users = ds.get("users", {})
    timing = manifest.get("timings_s", {})
    failed = manifest.get("failed", {})
    lines = [f"# dvbench run: {ds.get('name', '')}", "",
             f"- status **{manifest.get('status', '?')}**: {manifest.get('jobs_done', '?')} of "
             f"{manifest.get('jobs_total', '?')} jobs done, {len(failed)} failed in the last execution "
             f"({timing.get('this_execution', 0):.1f} s, executor {manifest.get('executor', 'local')})",
             f"- dataset `{cfg.get('dataset')}` (fingerprint `{str(ds.get('fingerprint', ''))[:12]}`): "
             f"{ds.get('n_trials', '?')} trials of {len(users)} users, {ds.get('frames', '?')} rows at {rate:g} Hz",
             f"- preset `{cfg.get('preset')}`, seed {cfg.get('seed')}, T_obs {cfg.get('t_obs')}, horizons "
             + (f"{min(hs)}-{max(hs)} steps ({min(hs) / rate:g}-{max(hs) / rate:g} s)" if hs else "?"),
             *_seeds_lines(manifest),
             f"- LOUO folds (held-out users): {', '.join(manifest.get('folds', []))}"
             + ("; a validation user is drawn from each fold's training users" if cfg.get("validation") else ""),
             f"- git commit `{str(manifest.get('git_commit') or '?')[:10]}`"
             + (" (with uncommitted changes)" if manifest.get("git_dirty") else ""), ""]
    lines += ["## Methods", ""]
    for m in manifest.get("methods", []):
        info = manifest.get("method_info", {}).get(m, {})
        lines.append(f"- `{m}` ({'+'.join(info.get('tasks', []))}): {info.get('description', '')}")
    lines += ["", "## Headline results", "", _legend(manifest), ""]
    if t2:
        lines += _headline_mae(t2, manifest)
    if t3:
        lines += ["### State prediction (accuracy and macro-F1 in %)", "", t3["body"].strip(), ""]
    lines += ["Full tables: " + ", ".join(f"[{p.name}](tables/{p.name})" for p in
                                         sorted((out / "tables").glob("*")) if p.suffix in (".md", ".tex", ".csv")),
              ""]
    if figures:
        lines += ["## Figures", ""]
        for p in figures:
            if p.suffix == ".png":
                rel = p.relative_to(out).as_posix()
                lines += [f"![{p.stem}]({rel})", f"[{p.stem} (PDF)]({rel[:-4]}.pdf)", ""]
    if failed:
        lines += ["## Failed jobs", "", "Tracebacks are in `manifest.json` (`failed`) and `run.log`.", ""]
        lines += [f"- `{k}`: {v.strip().splitlines()[-1] if v else ''}" for k, v in failed.items()] + [""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- the paper beside the run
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
        Methods in table order (:func:`method_order`).
    """
    have = [m for m in methods if any(k[0] == m for k in at) and not is_oracle(manifest, m)]
    kfs = [m for m in have if m.startswith("kf-") and (m, AXIS_MEAN, "mae") in at]
    best = min(kfs, key=lambda m: (at[(m, AXIS_MEAN, "mae")]["mean"], m)) if kfs else None
    rows = [("hold", _label(manifest, "hold"))] if "hold" in have else []
    if best:
        rows.append((best, _label(manifest, best) + " (best Kalman filter)"))
    return rows + [(m, _label(manifest, m)) for m in have if m != "hold" and not m.startswith("kf-")]


def _comparison_intro(manifest: dict) -> str:
    ds = manifest.get("dataset", {})
    return (f"The daVinciNet paper's Tables II and III ({paper.CITATION}), {paper.QUOTED_NOTE}: as printed, on "
            f"its copy of JIGSAWS Suturing ({paper.PAPER_COPY}). This run: `{ds.get('name', '')}`, "
            f"{ds.get('n_trials', '?')} trials of {len(ds.get('users', {}))} users, "
            f"{len(manifest.get('folds', []))} LOUO folds, preset `{manifest.get('config', {}).get('preset')}`; "
            "each of its cells is the mean over the folds (for a method marked (k seeds), of its means over "
            "seeds). The paper reports no `hold`, so the ratio of a quoted cell to this run's `hold` compares "
            "two copies of the data (cross-copy).")


def _trajectory_lines(t2: dict, here: list[tuple[str, str]], hold: dict | None) -> list[str]:
    """The Table II comparison, or with ``hold`` (``{(variable, metric): mean}``) its ratios to hold."""
    cols = t2["columns"]
    lines = ["| method | metric | " + " | ".join(_var_md(v) for v in cols) + " |", "|---|---|" + "---|" * len(cols)]

    def cell(x, v, metric):
        if x is None or not math.isfinite(x):
            return "–"
        if hold is None:
            return _number(x, metric)
        h = hold.get((v, metric))
        return f"{x / h:.2f}" if h else "–"

    for m, values in t2["quoted"].items():
        for j, (metric, label) in enumerate(TABLE2_METRICS):
            row = [axis_mean(values, metric, cols) if v == AXIS_MEAN and metric != "mape" else values.get((v, metric))
                   for v in cols]
            lines.append(f"| {m if j == 0 else ''} | {label} | "
                         + " | ".join(cell(x, v, metric) for x, v in zip(row, cols)) + " |")
    for m, name in here:
        if hold is not None and m == "hold":
            continue
        for j, (metric, label) in enumerate(TABLE2_METRICS):
            row = [t2["cells"].get((m, v, metric)) for v in cols]
            if all(c is None for c in row):
                continue
            lines.append(f"| {name if j == 0 else ''} | {label} | "
                         + " | ".join(cell(c["mean"] if c else None, v, metric) for c, v in zip(row, cols)) + " |")
    return lines + [""]


def _state_lines(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict]) -> list[str]:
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
            lines.append(f"| {_label(manifest, m)} | {_number(at[m]['mean'], 'accuracy')} | {twin} |")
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
        text = (f"- **{d}**: the paper's MAE is {lo:.2f}-{hi:.2f} mm over its {len(got)} rows; this run's `hold` "
                f"scores {h:.2f} mm ({lo / h:.2f}-{hi / h:.2f} × hold, cross-copy): {where}"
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


def paper_comparison(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict]) -> str | None:
    """Every cell of the paper's Tables II and III beside this run's rows, as Markdown.

    The trajectory block gives RMSE, MAE and MAPE per coordinate and ``d`` at 1 s:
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
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.stats.summarize`.
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict
        The paper's rows (:func:`benchmarks.paper.quoted_for`).

    Returns
    -------
    str or None
        None when no quoted trajectory row is at the run's 1 s step.
    """
    t2 = table2(cells, manifest, methods, quoted)
    if t2 is None or not t2["quoted"]:
        return None
    here = comparison_methods(t2["cells"], manifest, methods)
    best_kf = next((m for m, name in here if name.endswith("(best Kalman filter)")), None)
    lines = [_comparison_intro(manifest), "",
             f"**Table II, {t2['seconds']:g} s ahead**: RMSE and MAE in mm, MAPE in % (a quoted row's mean x,y,z: "
             "the mean of its six printed coordinates).", ""]
    lines += _trajectory_lines(t2, here, None)
    if any(m == "hold" for m, _ in here):
        hold = {(v, metric): c["mean"] for (m, v, metric), c in t2["cells"].items() if m == "hold"}
        lines += ["**The same cells over this run's `hold`** (× hold; a quoted row's: cross-copy):", ""]
        lines += _trajectory_lines(t2, here, hold)
    lines += [_counterpart_line(t2), ""]
    lines += _state_lines(cells, manifest, methods, quoted)
    lines += _d_lines(t2, best_kf)
    return "\n".join(lines)


PAPER_COMPARISON_CAVEATS = (
    "What differs from the paper's protocol besides the copy: the users available (fewer users, fewer and "
    "smaller folds), MAPE (the paper prints it without its 1/N and does not say which origin its positions "
    "are measured from), the video (frames resized for this project's feature extractor; the paper's "
    "resolution and VGG-16 features are not reproduced) and the training recipe, which the paper does not "
    "give. docs/reproduce.md has the details.")
"""The footnote of ``tables/paper_comparison.md``."""


def load_cells(out, seed: int | None = None) -> tuple[list[dict], dict, list[str]]:
    """The per-cell summaries of a results folder, its manifest and its methods in table order.

    Parameters
    ----------
    out : str or Path
        A folder written by ``dvbench run``.
    seed : int, optional
        Bootstrap seed (the run's seed by default).

    Returns
    -------
    cells : list of dict
        :func:`benchmarks.stats.summarize` of its ``metrics.csv``, oracles marked.
    manifest : dict
    methods : list of str
        :func:`method_order`.

    Raises
    ------
    ReportError
        The folder holds no run.
    """
    rows, manifest = load_run(out)
    seed = int(manifest.get("seed", 0) if seed is None else seed)
    methods = method_order(manifest, rows)
    oracles = [m for m in methods if is_oracle(manifest, m)]
    cells = summarize(rows, oracles=oracles, seed=seed) if rows else []
    for c in cells:
        c["oracle"] = c["method"] in oracles
    return cells, manifest, methods


def write_report(out, seed: int | None = None, quoted: bool = True) -> list[Path]:
    """Write the tables, the figures and ``summary.md`` of a results folder.

    Parameters
    ----------
    out : str or Path
        A folder written by ``dvbench run``.
    seed : int, optional
        Bootstrap seed (the run's seed by default).
    quoted : bool, default True
        Quote the paper's rows when the run's protocol is the paper's
        (:func:`benchmarks.paper.quoted_for`): in Tables II and III, the
        summary's headline table, fig4 and ``tables/paper_comparison.md``.
        False (``--no-quoted``) leaves them out, and removes a
        ``paper_comparison.md`` an earlier report wrote.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ReportError
        The folder holds no run.
    """
    out = Path(out)
    cells, manifest, methods = load_cells(out, seed)
    from_paper = paper.quoted_for(manifest) if quoted else []
    tables = out / "tables"
    written = []

    def put(name, text):
        atomic_write_text(tables / name, text)
        written.append(tables / name)

    put("per_horizon.csv", _csv(cells, _columns(manifest)))
    t2 = table2(cells, manifest, methods, from_paper)
    t3 = table3(cells, manifest, methods, from_paper)
    for name, t in (("table2", t2), ("table3", t3)):
        if t:
            for ext in ("md", "tex", "csv"):
                put(f"{name}.{ext}", t[ext])
    comparison = paper_comparison(cells, manifest, methods, from_paper)
    if comparison:
        put("paper_comparison.md", f"# The daVinciNet paper beside this run\n\n{comparison}\n{PAPER_COMPARISON_CAVEATS}\n")
    else:
        (tables / "paper_comparison.md").unlink(missing_ok=True)
    figures = write_figures(out, cells, manifest, methods, quoted=from_paper)
    written += figures
    atomic_write_text(out / "summary.md", summary_markdown(manifest, t2, t3, figures, out))
    written.append(out / "summary.md")
    return written
