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
``std_seeds``. No published numbers are quoted: the daVinciNet paper's Table II/III
cells could not be found in the stored copies of the paper, and numbers are not
typed in from memory.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from .figures import write_figures
from .results import atomic_write_text, read_metrics
from .stats import AXIS_MEAN, summarize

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


def table2(cells: list[dict], manifest: dict, methods: list[str]) -> dict | None:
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
    """
    step = closest_step(cells, TRAJECTORY, 1.0)
    if step is None:
        return None
    at = {(c["method"], c["variable"], c["metric"]): c for c in cells
          if c["task"] == TRAJECTORY and c["horizon_step"] == step}
    secs = next(c["horizon_s"] for c in cells if c["task"] == TRAJECTORY and c["horizon_step"] == step)
    cols = trajectory_columns(manifest, cells)
    traj = [m for m in methods if any(k[0] == m for k in at)]
    title = f"Table II: trajectory prediction at {secs:g} s ({manifest.get('dataset', {}).get('name', '')})"
    md = [f"## {title}", "", _legend(manifest), "",
          "| method | metric | " + " | ".join(_var_md(v) for v in cols) + " |",
          "|---|---|" + "---|" * len(cols)]
    tex = ["\\begin{table*}[t]", "\\centering",
           f"\\caption{{{tex_escape(title.split(': ', 1)[1])}. {tex_escape(_legend(manifest))}}}",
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
    tex += ["\\bottomrule", "\\end{tabular}", "\\end{table*}", ""]
    return {"md": "\n".join(md) + "\n", "tex": "\n".join(tex), "csv": _csv(records, _columns(manifest)),
            "step": step, "seconds": secs, "columns": cols, "methods": traj, "cells": at}


def table3(cells: list[dict], manifest: dict, methods: list[str]) -> dict | None:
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
    """
    state = [c for c in cells if c["task"] == STATE]
    est = [c for c in cells if c["task"] == ESTIMATE]
    if not state and not est:
        return None
    title = f"Table III: surgical state prediction ({manifest.get('dataset', {}).get('name', '')})"
    md = []
    tex = ["\\begin{table}[t]", "\\centering",
           f"\\caption{{{tex_escape(title.split(': ', 1)[1])}. {tex_escape(_legend(manifest))} "
           "Accuracy and macro-F1 in \\%.}",
           "\\label{tab:state}", "\\small"]
    records = []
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
    head = [f"## {title}", "", _legend(manifest) + " Accuracy and macro-F1 in %.", ""]
    return {"md": "\n".join(head + md), "body": "\n".join(md), "tex": "\n".join(tex),
            "csv": _csv(records, _columns(manifest))}


# --------------------------------------------------------------------------- summary
def _headline_mae(t2: dict, manifest: dict) -> list[str]:
    cols = t2["columns"]
    lines = [f"### Trajectory MAE (mm) at {t2['seconds']:g} s", "",
             "| method | " + " | ".join(_var_md(v) for v in cols) + " |", "|---|" + "---|" * len(cols)]
    for m in t2["methods"]:
        lines.append(f"| {_label(manifest, m)} | "
                     + " | ".join(md_cell(t2["cells"].get((m, v, "mae"))) for v in cols) + " |")
    return lines + [""]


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


def write_report(out, seed: int | None = None) -> list[Path]:
    """Write the tables, the figures and ``summary.md`` of a results folder.

    Parameters
    ----------
    out : str or Path
        A folder written by ``dvbench run``.
    seed : int, optional
        Bootstrap seed (the run's seed by default).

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
    rows, manifest = load_run(out)
    seed = int(manifest.get("seed", 0) if seed is None else seed)
    methods = method_order(manifest, rows)
    oracles = [m for m in methods if is_oracle(manifest, m)]
    cells = summarize(rows, oracles=oracles, seed=seed) if rows else []
    for c in cells:
        c["oracle"] = c["method"] in oracles
    tables = out / "tables"
    written = []

    def put(name, text):
        atomic_write_text(tables / name, text)
        written.append(tables / name)

    put("per_horizon.csv", _csv(cells, _columns(manifest)))
    t2 = table2(cells, manifest, methods)
    t3 = table3(cells, manifest, methods)
    for name, t in (("table2", t2), ("table3", t3)):
        if t:
            for ext in ("md", "tex", "csv"):
                put(f"{name}.{ext}", t[ext])
    figures = write_figures(out, cells, manifest, methods)
    written += figures
    atomic_write_text(out / "summary.md", summary_markdown(manifest, t2, t3, figures, out))
    written.append(out / "summary.md")
    return written
