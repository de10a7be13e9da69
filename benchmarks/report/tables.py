"""The paper-shaped tables of a run: Table II (trajectory), IIb (probabilistic scores), III (states).

Each table comes in Markdown, LaTeX (opening with :func:`benchmarks.report.formatting.tex_header`)
and CSV; where the run's protocol is the paper's, the paper's rows go under a rule
(:mod:`benchmarks.report.quoted`).
"""

from __future__ import annotations

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from ..results import is_oracle
from .cells import RunCells, closest_step, trajectory_cells_at, trajectory_columns
from .formatting import csv_columns, csv_text, md_cell, md_text, method_label, tex_caption, tex_cell, tex_escape, \
    tex_header, tex_note, var_md, var_tex
from .notes import cell_legend, hold_limited, hold_note, marks_note
from .quoted import md_rule, quoted_legend, quoted_number, quoted_record, quoted_values, row_precision, table_csv, \
    tex_rule
from .stats import AXIS_MEAN, ARMS_MEAN, better, mark_cells


TABLE2_METRICS = (("rmse", "RMSE (mm)"), ("mae", "MAE (mm)"), ("mape", "MAPE (%)"))
"""Table II's ``(metric, label)`` rows in a run without ``mape_range`` rows (written before it existed)."""
MAPE_RANGE_LABEL = "MAPE (% of range)"
"""Table II's label of ``mape_range``."""
MAPE_PAPER_LABEL = "MAPE (|e/y|, paper)"
"""Table II's and the paper comparison's label of ``mape`` (the paper's definition) in a run with ``mape_range``."""
MAPE_RANGE_NOTE = ("MAPE (% of range): 100 × MAE / the range of that variable's true values (the span between their "
                   "1st and 99th percentiles, so a stray sample does not set it) over the held-out user's windows at "
                   "that horizon, a fixed scale that does not depend on where the camera frame's origin is.")
"""What Table II's legend says of ``mape_range``, in a run that has it."""
MAPE_PAPER_NOTE = ("MAPE (|e/y|, paper): the mean of |error / true value| in %, the paper's definition, given beside "
                   "its quoted rows; it depends on where the camera frame's origin is (a coordinate whose positions "
                   "pass near 0 blows up, one far from 0 shrinks).")
"""What Table II's legend says of ``mape`` when it quotes the paper, in a run with ``mape_range``."""
TABLE3_COLUMNS = ((0.5, "accuracy"), (1.0, "accuracy"), (2.0, "accuracy"), (1.0, "macro_f1"), (1.0, "brier"))
_LABELS = {"accuracy": "accuracy", "macro_f1": "macro-F1", "brier": "Brier"}


TABLE2B_COLUMNS = (("crps", AXIS_MEAN, "CRPS (mm)"), ("interval95", AXIS_MEAN, "IS95 (mm)"),
                   ("energy", ARMS_MEAN, "ES (mm)"), ("coverage95", ARMS_MEAN, "3-D coverage95 (%)"))
"""Table IIb's ``(metric, variable, label)`` columns; a column shows when a method of the run has its rows."""
NO_SPREAD = "no spread"
"""Table IIb's cell of a method with a point forecast only."""


def table2_rows(has_range: bool, quoting: bool) -> tuple[tuple, tuple]:
    """Table II's ``(metric, label)`` rows: of each computed method, and of each quoted one.

    In a run with ``mape_range`` rows, the computed methods' MAPE row is
    ``mape_range`` (:data:`MAPE_RANGE_LABEL`), followed, where the table quotes the
    paper, by ``mape`` in the paper's definition (:data:`MAPE_PAPER_LABEL`), the one
    its quoted rows are in and the paper comparison compares. A run without them (one
    written before ``mape_range`` existed) gets :data:`TABLE2_METRICS` for both.

    Parameters
    ----------
    has_range : bool
        The run has ``mape_range`` cells at the table's step.
    quoting : bool
        The table carries the paper's rows.

    Returns
    -------
    computed, quoted : tuple of (str, str)
    """
    if not has_range:
        return TABLE2_METRICS, TABLE2_METRICS
    paper_rows = TABLE2_METRICS[:2] + (("mape", MAPE_PAPER_LABEL),)
    computed = TABLE2_METRICS[:2] + (("mape_range", MAPE_RANGE_LABEL),) + (paper_rows[2:] if quoting else ())
    return computed, paper_rows


def table2(run: RunCells, quoted: list[dict] = ()) -> dict | None:
    """Table II in Markdown, LaTeX and CSV (None when no method forecasts trajectories).

    The rows of each method are :func:`table2_rows`' (RMSE, MAE, MAPE); in a run with
    ``mape_range`` the legend (the LaTeX caption) says what its MAPE is divided by.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`): those at the
        table's horizon go under a rule, as printed.

    Returns
    -------
    dict or None
        ``md``, ``tex`` (opening with :func:`~benchmarks.report.formatting.tex_header`), ``csv``; ``step``,
        ``seconds``, ``columns``, ``methods``, ``cells`` (``{(method, variable,
        metric): cell}`` at the step), ``quoted``, ``notes`` (the Markdown
        notes under the table: a method tuned to hold, :func:`~benchmarks.report.notes.hold_limited`),
        ``rows`` and ``paper_rows`` (:func:`table2_rows`).
    """
    cells, manifest, methods = run
    step, at = trajectory_cells_at(cells, 1.0)
    if step is None:
        return None
    secs = next(c["horizon_s"] for c in cells if c["task"] == TRAJECTORY and c["horizon_step"] == step)
    cols = trajectory_columns(manifest, cells)
    from_paper = quoted_values(quoted, TRAJECTORY, secs)
    has_range = any(k[2] == "mape_range" for k in at)
    rows_of, paper_rows = table2_rows(has_range, bool(from_paper))
    traj = [m for m in methods if any(k[0] == m and k[2] in dict(rows_of) for k in at)]
    title = f"Table II: trajectory prediction at {secs:g} s ({manifest.get('dataset', {}).get('name', '')})"
    mape_notes = ([MAPE_RANGE_NOTE] + ([MAPE_PAPER_NOTE] if from_paper else [])) if has_range else []
    legend = " ".join([cell_legend(manifest)] + mape_notes + ([quoted_legend("Table II")] if from_paper else []))
    notes = [hold_note(m) for m in hold_limited(cells, traj)]
    md = [f"## {title}", "", legend, "",
          "| method | metric | " + " | ".join(var_md(v) for v in cols) + " |",
          "|---|---|" + "---|" * len(cols)]
    tex = ["\\begin{table*}[t]", "\\centering", tex_caption(title, legend + " " + marks_note(manifest)),
           "\\label{tab:trajectory}", "\\small", "\\begin{tabular}{ll" + "r" * len(cols) + "}", "\\toprule",
           "Method & Metric & " + " & ".join(var_tex(v) for v in cols) + " \\\\", "\\midrule"]
    records = []
    for i, m in enumerate(traj):
        for j, (metric, label) in enumerate(rows_of):
            row = [at.get((m, v, metric)) for v in cols]
            if all(c is None for c in row):
                continue
            name = method_label(manifest, m) if j == 0 else ""
            md.append(f"| {name} | {md_text(label)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(name)} & {tex_escape(label)} & " + " & ".join(tex_cell(c) for c in row)
                       + " \\\\")
            records += [c for c in row if c is not None]
        if i < len(traj) - 1:
            tex.append("\\midrule")
    quoted_records = _quoted_table2(from_paper, cols, step, secs, md, tex, paper_rows)
    tex += ["\\bottomrule", "\\end{tabular}"]
    for note in notes:
        tex += tex_note(note)
    tex += ["\\end{table*}", ""]
    md += ["", marks_note(manifest)] + [x for note in notes for x in ("", note)]
    body = "\n".join(tex)
    return {"md": "\n".join(md) + "\n", "tex": tex_header(body, "table2.tex", wide=True) + body,
            "csv": table_csv(records, quoted_records, manifest), "step": step, "seconds": secs, "columns": cols,
            "methods": traj, "cells": at, "quoted": from_paper, "notes": notes, "rows": rows_of,
            "paper_rows": paper_rows}


def _quoted_table2(from_paper: dict, cols: list[str], step: int, secs: float, md: list, tex: list,
                   rows_of: tuple = TABLE2_METRICS) -> list[dict]:
    """Append the paper's Table II rows (``rows_of``: their ``(metric, label)``) under a rule; their CSV records."""
    if not from_paper:
        return []
    md.append(md_rule(len(cols) + 2))
    tex += tex_rule(len(cols) + 2)
    records = []
    for i, (m, values) in enumerate(from_paper.items()):
        for j, (metric, label) in enumerate(rows_of):
            row = [values.get((v, metric)) for v in cols]
            if all(x is None for x in row):
                continue
            name = m if j == 0 else ""
            cells = [quoted_number(x, metric, row_precision(values, metric)) for x in row]
            md.append(f"| {name} | {md_text(label)} | " + " | ".join(cells) + " |")
            tex.append(f"{tex_escape(name)} & {tex_escape(label)} & "
                       + " & ".join(x.replace("–", "--") for x in cells) + " \\\\")
            records += [quoted_record(m, TRAJECTORY, step, secs, v, metric, x)
                        for v, x in zip(cols, row) if x is not None]
        if i < len(from_paper) - 1:
            tex.append("\\midrule")
    return records


TABLE2B_LEGEND = (
    "CRPS: continuous ranked probability score of each coordinate's forecast distribution, mean over x1..z2; "
    "IS95: interval score of each coordinate's central 95 % interval (its width plus 40 × the distance by "
    "which the truth falls outside), mean over x1..z2; ES: energy score of each arm's 3-D forecast, mean over "
    "arm1, arm2; all three in mm, lower is better. 3-D coverage95: the share of frames whose true arm position "
    "lies inside the forecast's 95 % ellipsoid, mean over arm1, arm2, in % (95 is calibrated, below "
    "overconfident; no best). A method with a point forecast only has no spread.")
"""Under Table IIb: what each column is."""


def table2b(run: RunCells) -> dict | None:
    """Table IIb: the proper scores of the methods with a spread, at Table II's horizon.

    Columns (:data:`TABLE2B_COLUMNS`): CRPS and the interval score IS95 (means
    over x1..z2), the energy score ES and the arms' 3-D 95 % coverage (means over
    arm1, arm2; the ``xyz`` and ``arms`` rows of :func:`~benchmarks.report.stats.derived_rows`), each
    where a method of the run has its rows: a run made before these metrics
    existed has no Table IIb. Every trajectory method of Table II has a row; one
    without a spread (no covariance: none of these scores, nor an NLL) shows
    :data:`NO_SPREAD` in every cell.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).

    Returns
    -------
    dict or None
        ``md``, ``body`` (the table and its notes, for the summary), ``tex``,
        ``csv`` (a ``note`` column: ``no spread`` on the rows of a method without
        one), ``seconds``, ``columns`` and ``cells``; None when no column has a
        value.
    """
    cells, manifest, methods = run
    step, at = trajectory_cells_at(cells, 1.0)
    if step is None:
        return None
    cols = [(metric, v, label) for metric, v, label in TABLE2B_COLUMNS if any(k[1:] == (v, metric) for k in at)]
    if not cols:
        return None
    secs = next(c["horizon_s"] for c in cells if c["task"] == TRAJECTORY and c["horizon_step"] == step)
    traj = [m for m in methods if any(k[0] == m and k[2] in dict(TABLE2_METRICS) for k in at)]
    spread_metrics = {metric for metric, _, _ in TABLE2B_COLUMNS} | {"nll"}
    spread = {m for (m, _, metric) in at if metric in spread_metrics}
    title = f"Table IIb: probabilistic scores at {secs:g} s ({manifest.get('dataset', {}).get('name', '')})"
    legend = cell_legend(manifest)
    under = [marks_note(manifest), TABLE2B_LEGEND]
    heads = [label for _, _, label in cols]
    body = ["| method | " + " | ".join(heads) + " |", "|---|" + "---|" * len(cols)]
    tex = ["\\begin{table}[t]", "\\centering", tex_caption(title, " ".join([legend] + under)),
           "\\label{tab:probabilistic}", "\\small", "\\begin{tabular}{l" + "r" * len(cols) + "}", "\\toprule",
           "Method & " + " & ".join(tex_escape(h) for h in heads) + " \\\\", "\\midrule"]
    records, missing = [], []
    nan = float("nan")
    for m in traj:
        row = [at.get((m, v, metric)) for metric, v, _ in cols]
        if m in spread:
            md_row, tex_row = [md_cell(c) for c in row], [tex_cell(c) for c in row]
            records += [{**c, "note": ""} for c in row if c is not None]
        else:
            md_row = tex_row = [NO_SPREAD] * len(cols)
            missing += [{"method": m, "oracle": False, "task": TRAJECTORY, "horizon_step": step, "horizon_s": secs,
                         "variable": v, "metric": metric, "mean": nan, "std": nan, "ci_low": nan, "ci_high": nan,
                         "n_folds": 0, "better": better(metric) or "", "best": False, "best_method": "",
                         "p_vs_best": nan, "n_seeds": 0, "std_seeds": nan, "note": NO_SPREAD}
                        for metric, v, _ in cols]
        body.append(f"| {method_label(manifest, m)} | " + " | ".join(md_row) + " |")
        tex.append(f"{tex_escape(method_label(manifest, m))} & " + " & ".join(tex_row) + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    tex_text = "\n".join(tex)
    md = [f"## {title}", "", legend, ""] + body + [x for note in under for x in ("", note)]
    body += ["", TABLE2B_LEGEND]
    return {"md": "\n".join(md) + "\n", "body": "\n".join(body),
            "tex": tex_header(tex_text, "table2b.tex") + tex_text,
            "csv": csv_text(records + missing, csv_columns(manifest) + ["note"]), "seconds": secs, "columns": cols,
            "cells": at}


def table3(run: RunCells, quoted: list[dict] = ()) -> dict | None:
    """Table III (state prediction) and the recognition block, in Markdown, LaTeX and CSV.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`): its state
        accuracies go under a rule in the 1 s accuracy column, as printed.

    Notes
    -----
    The recognition block (estimators at 0 s) has accuracy, macro-F1 and Brier,
    and, where the run's metrics hold them, the segment-level scores of
    :func:`dvbase.metrics.sequence_scores`: Edit, F1@10, F1@25, F1@50 (higher is
    better).
    """
    cells, manifest, methods = run
    state = [c for c in cells if c["task"] == STATE]
    est = [c for c in cells if c["task"] == ESTIMATE]
    if not state and not est:
        return None
    mark_cells(cells)
    from dvbase.metrics import SEQUENCE_METRICS

    # the recognition block's sequence metrics (edit score, segmental F1) where the run has them (an older run has none)
    sequence = [m for m in SEQUENCE_METRICS if any(c["metric"] == m for c in est)]
    units = ("Accuracy, macro-F1, Edit, F1@10, F1@25 and F1@50 in % (Edit and F1 per test trial, mean over the "
             "held-out user's trials)." if sequence else "Accuracy and macro-F1 in %.")
    title = f"Table III: surgical state prediction ({manifest.get('dataset', {}).get('name', '')})"
    s1 = next(c["horizon_s"] for c in state if c["horizon_step"] == closest_step(state, STATE, 1.0)) if state else 0.0
    from_paper = quoted_values(quoted, STATE, s1)
    legend = cell_legend(manifest) + (" " + quoted_legend("Table III") if from_paper else "")
    md = []
    tex = ["\\begin{table}[t]", "\\centering",
           tex_caption(title, f"{legend} {units} {marks_note(manifest)}"),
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
            md.append(f"| {method_label(manifest, m)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(method_label(manifest, m))} & " + " & ".join(tex_cell(c) for c in row) + " \\\\")
            records += [c for c in row if c is not None]
        quoted_records = _quoted_table3(from_paper, cols, s1, md, tex)
        tex += ["\\bottomrule", "\\end{tabular}"]
        md.append("")
    if est:
        at = {(c["method"], c["metric"]): c for c in est}
        rows = [m for m in methods if any(k[0] == m for k in at)]
        metrics = ("accuracy", "macro_f1", "brier") + tuple(sequence)
        labels = {**_LABELS, "edit": "Edit", **{m: f"F1@{m[3:]}" for m in SEQUENCE_METRICS[1:]}}
        md += ["Current-frame recognition (causal state estimators, 0 s):", "",
               "| method | " + " | ".join(labels[m] for m in metrics) + " |", "|---|" + "---|" * len(metrics)]
        tex += ["\\par\\medskip", "\\begin{tabular}{l" + "r" * len(metrics) + "}", "\\toprule",
                "Recognition (0 s) & " + " & ".join(labels[m] for m in metrics) + " \\\\", "\\midrule"]
        for m in rows:
            row = [at.get((m, metric)) for metric in metrics]
            md.append(f"| {method_label(manifest, m)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(method_label(manifest, m))} & " + " & ".join(tex_cell(c) for c in row) + " \\\\")
            records += [c for c in row if c is not None]
        tex += ["\\bottomrule", "\\end{tabular}"]
        md.append("")
    tex += ["\\end{table}", ""]
    head = [f"## {title}", "", f"{legend} {units}", ""]
    body = "\n".join(tex)
    return {"md": "\n".join(head + md + [marks_note(manifest), ""]), "body": "\n".join(md),
            "tex": tex_header(body, "table3.tex") + body, "csv": table_csv(records, quoted_records, manifest),
            "quoted": from_paper}


def _quoted_table3(from_paper: dict, cols: list[tuple], seconds: float, md: list, tex: list) -> list[dict]:
    """Append the paper's Table III rows under a rule to ``md`` and ``tex``; their CSV records.

    Parameters
    ----------
    from_paper : dict
        :func:`~benchmarks.report.quoted.quoted_values` of the state rows.
    cols : list of tuple
        The table's ``(step, seconds, metric)`` columns; a quoted accuracy goes in
        the accuracy column at ``seconds``.
    seconds : float
    md, tex : list of str
        The table's lines so far.
    """
    if not from_paper:
        return []
    md.append(md_rule(len(cols) + 1))
    tex += tex_rule(len(cols) + 1)
    records = []
    for m, values in from_paper.items():
        row = [values.get(("state", metric)) if abs(s - seconds) < 1e-9 else None for _, s, metric in cols]
        cells = [quoted_number(x, metric) for x, (_, _, metric) in zip(row, cols)]
        md.append(f"| {m} | " + " | ".join(cells) + " |")
        tex.append(f"{tex_escape(m)} & " + " & ".join(x.replace("–", "--") for x in cells) + " \\\\")
        records += [quoted_record(m, STATE, step, s, "state", metric, x)
                    for x, (step, s, metric) in zip(row, cols) if x is not None]
    return records
