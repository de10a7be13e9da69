"""``dvbench report DIR``: the paper-shaped tables, the figures and ``summary.md`` of a run.

Reads ``metrics.csv``, ``manifest.json`` and ``samples/`` of a results folder and
writes

- ``tables/table2.{md,tex,csv}``: trajectory RMSE, MAE and MAPE per axis and d at
  1 s, one block per method (the paper's Table II). Its MAPE row is ``mape_range``,
  "MAPE (% of range)" (100 × MAE over the range of the true values, see
  :mod:`dvbase.metrics`); the paper's ``mape`` (mean ``|e / y|``), "MAPE (|e/y|,
  paper)", only beside the quoted rows (:func:`table2_rows`). A run written before
  ``mape_range`` existed has its ``mape`` as "MAPE (%)", as then;
- ``tables/table2b.{md,tex,csv}``: where a method has a spread, its proper scores at
  that horizon (:func:`table2b`: CRPS, interval score IS95, energy score ES and the
  arms' 3-D 95 % coverage); only in a run whose metrics hold them;
- ``tables/table3.{md,tex,csv}``: state accuracy (0.5, 1, 2 s), macro-F1 and Brier
  at 1 s per method (Table III), and current-frame recognition of the estimators;
- ``tables/per_horizon.csv``: every cell at every horizon, every metric of the run
  (with the derived means of :func:`derived_rows`);
- ``figures/``: see :mod:`benchmarks.report.figures.core`;
- ``summary.md``: what ran, the headline tables (MAE, RMSE, probabilistic scores,
  states), the figures and a glossary of every column.

Every cell is the mean over folds with the std and a bootstrap 95 % CI over users;
the best non-oracle method of each column is bold, and ``▲`` / ``▼`` mark a cell
significantly better / worse than it: a two-sided Wilcoxon signed-rank p < 0.05,
paired over folds (:mod:`benchmarks.report.stats`), in the direction the users' paired
differences lean (:func:`mark_cells`). Oracles read the true labels: never bold, never marked. A
trajectory method whose per-fold MAE is ``hold``'s at every step (its tuning chose
the hold limit, :func:`hold_limited`) gets a note under Table II. Every ``.tex``
table opens with a comment giving the preamble that compiles it. In a run with
``--seeds`` a method trained once per seed is labelled ``method (k seeds)``: its cell
is the mean over seeds of the fold-averaged value ± its std over seeds, and the CI
and the test use its per-fold means over seeds; the CSV tables gain ``n_seeds`` and
``std_seeds``.

When the run's protocol is the daVinciNet paper's (JIGSAWS Suturing, 10 Hz, T_obs =
20, the 1 s step; :func:`benchmarks.report.paper.protocol_mismatch`), Tables II and III also
carry the paper's rows as printed (:func:`benchmarks.report.paper.quoted_rows`) under a rule,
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
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import rankdata

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from . import paper
from .figures.core import write_figures
from ..results import atomic_write_text, is_oracle, read_metrics
from .stats import AXIS_MEAN, better, fold_values, summarize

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
P_THRESHOLD = 0.05
BETTER_MARK, WORSE_MARK = "▲", "▼"
"""``▲`` / ``▼``: significantly better / worse than the best non-oracle method of the column."""
ARMS_MEAN = "arms"
"""The derived variable of a per-arm score: the mean over arm1, arm2 (:func:`derived_rows`)."""
AXIS_SCORES = ("crps", "interval95")
"""Per-coordinate proper scores, averaged over x1..z2 into ``xyz`` by :func:`derived_rows`."""
ARM_SCORES = ("energy", "coverage95")
"""Per-arm scores (variables arm1, arm2), averaged into ``arms`` by :func:`derived_rows`."""
TABLE2B_COLUMNS = (("crps", AXIS_MEAN, "CRPS (mm)"), ("interval95", AXIS_MEAN, "IS95 (mm)"),
                   ("energy", ARMS_MEAN, "ES (mm)"), ("coverage95", ARMS_MEAN, "3-D coverage95 (%)"))
"""Table IIb's ``(metric, variable, label)`` columns; a column shows when a method of the run has its rows."""
NO_SPREAD = "no spread"
"""Table IIb's cell of a method with a point forecast only."""
HOLD_TOLERANCE = 1e-9
"""How close (mm) a method's per-fold MAE must be to ``hold``'s to count as tuned to hold."""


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
    if metric in ("accuracy", "macro_f1") or metric.startswith("coverage"):
        return f"{100 * value:.1f}"
    if metric in ("brier", "nll", "ece", "log_loss"):
        return f"{value:.3f}"
    return f"{value:.2f}"


def mark_cells(cells: list[dict]) -> list[dict]:
    """Set each cell's ``mark``: ``▲`` / ``▼`` when significantly better / worse than its column's best.

    A cell is marked when its Wilcoxon p against the best non-oracle method of
    its column (``p_vs_best`` of :func:`benchmarks.report.stats.summarize`) is below
    :data:`P_THRESHOLD`. The direction is the test's, in the metric's sense
    (:func:`benchmarks.report.stats.better`): the sign of the signed-rank sum of its
    per-fold differences from the best (``folds``, as :func:`summarize_run`
    gives them), or of the difference of the means for cells without per-fold
    values. The two agree unless a few users' large differences outweigh the
    others' in the mean: then the mark follows the users. The best cell, an
    oracle's cell (it reads the true labels: not a competitor) and a cell of a
    column without a direction (coverage) get ``""``.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries; changed in place.

    Returns
    -------
    list of dict
        ``cells``.
    """
    best = {(c["task"], c["horizon_step"], c["variable"], c["metric"]): c for c in cells if c["best"]}
    for c in cells:
        c["mark"] = ""
        p, ref = c["p_vs_best"], best.get((c["task"], c["horizon_step"], c["variable"], c["metric"]))
        if c["best"] or c.get("oracle") or ref is None or not (math.isfinite(p) and p < P_THRESHOLD):
            continue
        sign = {"lower": 1.0, "higher": -1.0}.get(c.get("better") or better(c["metric"]) or "", 0.0)
        if c.get("folds") and ref.get("folds"):
            diff = sign * signed_rank_sum(c["folds"], ref["folds"])
        else:
            diff = sign * (c["mean"] - ref["mean"])
        c["mark"] = WORSE_MARK if diff > 0 else BETTER_MARK if diff < 0 else ""
    return cells


def signed_rank_sum(a: dict, b: dict) -> float:
    """The Wilcoxon signed-rank sum of ``a - b`` paired by fold: positive when ``a`` is mostly the larger.

    Zero differences are left out (as :func:`benchmarks.report.stats.wilcoxon_p`'s test
    does), ties get their mean rank.

    Parameters
    ----------
    a, b : dict of str to float
        Fold -> value.
    """
    d = np.array([a[f] - b[f] for f in sorted(set(a) & set(b))], dtype=np.float64)
    d = d[d != 0]
    return float(np.sum(np.sign(d) * rankdata(np.abs(d)))) if d.size else 0.0


def _mark(c: dict) -> str:
    if "mark" not in c:
        raise ValueError("a cell without its mark: call mark_cells on the cells first")
    return c["mark"]


def _spread(c: dict) -> float:
    # the std over seeds for a method trained once per seed, else over folds
    return c["std_seeds"] if c.get("n_seeds", 0) >= 2 else c["std"]


def md_cell(c: dict | None) -> str:
    """A table cell in Markdown: ``mean▼ ± std [low, high]``, bold for the best ("–" for none).

    The mark is the cell's ``mark`` (:func:`mark_cells`). The std is over folds, or
    over seeds for a method run once per seed (``n_seeds`` of 2 or more).
    """
    if c is None:
        return "–"
    m = c["metric"]
    mean = _number(c["mean"], m)
    mean = f"**{mean}**" if c["best"] else mean + _mark(c)
    std = _number(_spread(c), m)
    ci = f" [{_number(c['ci_low'], m)}, {_number(c['ci_high'], m)}]" if math.isfinite(c["ci_low"]) else ""
    return f"{mean} ± {std}{ci}"


_TEX_MARKS = {BETTER_MARK: "$^{\\blacktriangle}$", WORSE_MARK: "$^{\\blacktriangledown}$", "": ""}


def tex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters, ±, ×, <, >, |, ▲ and ▼ escaped (the marks need amssymb)."""
    text = re.sub(r"([_%&#$])", r"\\\1", str(text))
    text = text.replace("±", "$\\pm$").replace("<", "$<$").replace(">", "$>$").replace("×", "$\\times$")
    text = text.replace("|", "\\textbar{}")
    return text.replace(BETTER_MARK, "$\\blacktriangle$").replace(WORSE_MARK, "$\\blacktriangledown$")


def tex_cell(c: dict | None) -> str:
    """A table cell in LaTeX, like :func:`md_cell` ("--" for none; the marks need amssymb)."""
    if c is None:
        return "--"
    m = c["metric"]
    mean = _number(c["mean"], m)
    mean = f"\\textbf{{{mean}}}" if c["best"] else mean + _TEX_MARKS[_mark(c)]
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
"""The column the CSV tables gain when they quote the paper: ``computed`` or :data:`benchmarks.report.paper.QUOTED_NOTE`."""


def quoted_values(quoted: list[dict], task: str, seconds: float) -> dict:
    """``{method: {(variable, metric): value}}`` of the quoted rows of ``task`` at ``seconds``, in file order.

    Parameters
    ----------
    quoted : list of dict
        Rows of :func:`benchmarks.report.paper.quoted_rows`.
    task : str
    seconds : float
        The table's horizon; rows at another horizon are left out.
    """
    out: dict = {}
    for r in quoted:
        if r["task"] == task and abs(r["horizon_s"] - seconds) < 1e-9:
            out.setdefault(r["method"], {})[(r["variable"], r["metric"])] = r["value"]
    return out


def printed_decimals(value: float, metric: str) -> int:
    """The decimals of a quoted value as the paper's reference file holds it (accuracy in %).

    The file keeps the printed digits less any trailing zeros (84.3, 3.8): the
    shortest text of the value, rounded to 8 decimals against float noise.

    Parameters
    ----------
    value : float
        The quoted row's value (accuracy as a fraction).
    metric : str
    """
    x = round(100 * value if metric == "accuracy" else value, 8)
    text = repr(float(x))
    return 2 if "e" in text else len(text.partition(".")[2].rstrip("0"))


def row_decimals(values, metric: str) -> int:
    """The precision of a quoted row: the most decimals of any of its values (:func:`printed_decimals`).

    The paper prints a row of its Table II at one precision (two decimals; the
    reference file drops the trailing zero of 3.80) and its Table III's
    accuracies each as it comes (84.3, 64.11).

    Parameters
    ----------
    values : iterable of float or None
    metric : str
    """
    got = [printed_decimals(v, metric) for v in values if v is not None]
    return max(got) if got else 2


def quoted_number(value: float | None, metric: str, decimals: int | None = None) -> str:
    """A quoted cell as the paper printed it, accuracy in % ("–" for none).

    Parameters
    ----------
    value : float or None
        The quoted row's value (accuracy as a fraction).
    metric : str
    decimals : int, optional
        The row's precision (:func:`row_decimals`); by default the value's own
        (:func:`printed_decimals`): 84.3 prints as 84.3, 64.11 as 64.11.
    """
    if value is None:
        return "–"
    d = printed_decimals(value, metric) if decimals is None else decimals
    return f"{100 * value:.{d}f}" if metric == "accuracy" else f"{value:.{d}f}"


def _row_precision(values: dict, metric: str) -> int:
    """:func:`row_decimals` of one quoted method's ``metric`` (``values``: ``{(variable, metric): value}``)."""
    return row_decimals([x for (_, mm), x in values.items() if mm == metric], metric)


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
    text = (f"Each cell: mean ± std over {_count(n, 'LOUO fold')} [bootstrap 95 % CI over users]. Bold: the "
            "best non-oracle method of the column.")
    n_seeds = {len(i["seeds"]) for i in manifest.get("method_info", {}).values() if i.get("seeds")}
    if n_seeds and max(n_seeds) >= 2:
        text += (" A method marked (k seeds) was trained once per seed: mean over the seeds of its "
                 "fold-averaged value ± its std over seeds; the CI and the test use its per-fold means "
                 "over seeds.")
    elif n_seeds:
        text += " A method marked (1 seed) was trained with the one seed of --seeds (± over folds)."
    return text


def marks_note(manifest: dict, short: bool = False) -> str:
    """What the marks of a table say, for the line under it.

    ``▲`` / ``▼``: significantly better / worse than the column's bold cell by a
    two-sided Wilcoxon signed-rank test paired over folds; says when the run's
    folds are too few for any mark.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json`` (its ``folds``).
    short : bool, default False
        The one-line key under a table of the summary, whose legend has the rest.
    """
    n = len(manifest.get("folds", []))
    if short:
        return (f"{BETTER_MARK} / {WORSE_MARK}: significantly better / worse than the bold cell of the column "
                "(Wilcoxon signed-rank, see above); oracles are not marked.")
    text = (f"{BETTER_MARK} / {WORSE_MARK}: significantly better / worse than the bold cell of the column "
            f"(two-sided Wilcoxon signed-rank test paired over the held-out users, p < {P_THRESHOLD:g}; the "
            "direction is the way the users' paired differences lean); no mark: no significant difference. "
            "Oracles read the true labels: never bold, never marked.")
    if n < 2:
        return text + f" With {_count(n, 'LOUO fold')} there is no test, so no mark."
    p_min = 2.0 / 2 ** n
    if p_min >= P_THRESHOLD:
        text += (f" With {_count(n, 'LOUO fold')} the smallest attainable p is 2 / {2 ** n} = {p_min:.3g}, so no "
                 "cell can be marked.")
    return text


def hold_limited(cells: list[dict], methods: list[str] = ()) -> list[str]:
    """Trajectory methods whose tuning collapsed to ``hold``: the same per-fold MAE at every step.

    A method is listed when it has MAE cells at the same (step, variable) as
    ``hold``, over the same folds, each fold's value within
    :data:`HOLD_TOLERANCE` of ``hold``'s: e.g. a Kalman filter whose fitted
    noise chose the hold limit. Cells need their per-fold
    values (``folds``, as :func:`load_cells` gives them); without them no method
    is listed.

    Parameters
    ----------
    cells : list of dict
    methods : list of str, optional
        The table order of the result (else sorted).
    """
    mae: dict = defaultdict(dict)
    for c in cells:
        if c["task"] == TRAJECTORY and c["metric"] == "mae" and c.get("folds") and not c.get("oracle"):
            mae[c["method"]][(c["horizon_step"], c["variable"])] = c["folds"]
    hold = mae.get("hold")
    if not hold:
        return []

    def same(a: dict, b: dict) -> bool:
        return set(a) == set(b) and all(abs(a[f] - b[f]) <= HOLD_TOLERANCE for f in a)

    found = {m for m, got in mae.items()
             if m != "hold" and set(got) == set(hold) and all(same(got[k], hold[k]) for k in hold)}
    order = [m for m in methods if m in found]
    return order + sorted(found - set(order))


def _hold_note(method: str) -> str:
    why = ("is tuned to hold (its fitted noise chose the hold limit)" if method.startswith("kf-")
           else "reduces to hold")
    tolerance = f"{HOLD_TOLERANCE:.0e}".replace("e-0", "e-")
    return f"`{method}` {why}: its MAE equals `hold`'s in every fold at every step (within {tolerance} mm)."


def _tex_note(text: str) -> list[str]:
    """A note under a LaTeX table: Markdown code spans as typewriter text."""
    parts = re.split(r"`([^`]*)`", text)
    body = "".join(f"\\texttt{{{tex_escape(x)}}}" if i % 2 else tex_escape(x) for i, x in enumerate(parts))
    return ["\\par\\smallskip", f"{{\\footnotesize {body}}}"]


def _caption(title: str, legend: str) -> str:
    """``\\caption{...}`` of a table: its title after the colon, the first letter capitalised, and the legend."""
    head = title.split(": ", 1)[-1]
    return f"\\caption{{{tex_escape(head[:1].upper() + head[1:])}. {tex_escape(legend)}}}"


def tex_header(body: str, name: str, wide: bool = False) -> str:
    """The comment that opens a ``.tex`` table: the smallest document that compiles it.

    Lines ``%   \\documentclass...`` through ``%   \\end{document}``: booktabs always
    (the rules), amssymb where the table has a mark (``\\blacktriangle``).

    Parameters
    ----------
    body : str
        The table's LaTeX.
    name : str
        Its file name, for the ``\\input`` line.
    wide : bool, default False
        Add the (optional) landscape geometry that gives a wide table room.
    """
    packages = ["booktabs"] + (["amssymb"] if "\\blacktriangle" in body else [])
    lines = [f"% {name}: a booktabs table written by `dvbench report`. The smallest document that compiles it:",
             "%   \\documentclass{article}", f"%   \\usepackage{{{','.join(packages)}}}"]
    if wide:
        lines.append("%   \\usepackage[margin=1cm,landscape]{geometry}  % optional: room for its width")
    lines += ["%   \\begin{document}", f"%   \\input{{{name}}}", "%   \\end{document}"]
    return "\n".join(lines) + "\n"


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


def _md_text(text: str) -> str:
    """Text for a Markdown table cell: its ``|`` escaped."""
    return text.replace("|", "\\|")


def trajectory_cells_at(cells: list[dict], seconds: float) -> tuple[int | None, dict]:
    """The trajectory step closest to ``seconds`` and its cells, marked (:func:`mark_cells`).

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries (:func:`summarize_run`).
    seconds : float

    Returns
    -------
    int or None, dict
        The step (None when there is no trajectory cell) and ``{(method, variable,
        metric): cell}`` at it.
    """
    step = closest_step(cells, TRAJECTORY, seconds)
    if step is None:
        return None, {}
    mark_cells(cells)
    return step, {(c["method"], c["variable"], c["metric"]): c for c in cells
                  if c["task"] == TRAJECTORY and c["horizon_step"] == step}


def table2(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict] = ()) -> dict | None:
    """Table II in Markdown, LaTeX and CSV (None when no method forecasts trajectories).

    The rows of each method are :func:`table2_rows`' (RMSE, MAE, MAPE); in a run with
    ``mape_range`` the legend (the LaTeX caption) says what its MAPE is divided by.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.report.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`): those at the
        table's horizon go under a rule, as printed.

    Returns
    -------
    dict or None
        ``md``, ``tex`` (opening with :func:`tex_header`), ``csv``; ``step``,
        ``seconds``, ``columns``, ``methods``, ``cells`` (``{(method, variable,
        metric): cell}`` at the step), ``quoted``, ``notes`` (the Markdown
        notes under the table: a method tuned to hold, :func:`hold_limited`),
        ``rows`` and ``paper_rows`` (:func:`table2_rows`).
    """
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
    legend = " ".join([_legend(manifest)] + mape_notes + ([_quoted_legend("Table II")] if from_paper else []))
    notes = [_hold_note(m) for m in hold_limited(cells, traj)]
    md = [f"## {title}", "", legend, "",
          "| method | metric | " + " | ".join(_var_md(v) for v in cols) + " |",
          "|---|---|" + "---|" * len(cols)]
    tex = ["\\begin{table*}[t]", "\\centering", _caption(title, legend + " " + marks_note(manifest)),
           "\\label{tab:trajectory}", "\\small", "\\begin{tabular}{ll" + "r" * len(cols) + "}", "\\toprule",
           "Method & Metric & " + " & ".join(_var_tex(v) for v in cols) + " \\\\", "\\midrule"]
    records = []
    for i, m in enumerate(traj):
        for j, (metric, label) in enumerate(rows_of):
            row = [at.get((m, v, metric)) for v in cols]
            if all(c is None for c in row):
                continue
            name = _label(manifest, m) if j == 0 else ""
            md.append(f"| {name} | {_md_text(label)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(name)} & {tex_escape(label)} & " + " & ".join(tex_cell(c) for c in row)
                       + " \\\\")
            records += [c for c in row if c is not None]
        if i < len(traj) - 1:
            tex.append("\\midrule")
    quoted_records = _quoted_table2(from_paper, cols, step, secs, md, tex, paper_rows)
    tex += ["\\bottomrule", "\\end{tabular}"]
    for note in notes:
        tex += _tex_note(note)
    tex += ["\\end{table*}", ""]
    md += ["", marks_note(manifest)] + [x for note in notes for x in ("", note)]
    body = "\n".join(tex)
    return {"md": "\n".join(md) + "\n", "tex": tex_header(body, "table2.tex", wide=True) + body,
            "csv": _table_csv(records, quoted_records, manifest), "step": step, "seconds": secs, "columns": cols,
            "methods": traj, "cells": at, "quoted": from_paper, "notes": notes, "rows": rows_of,
            "paper_rows": paper_rows}


def _quoted_table2(from_paper: dict, cols: list[str], step: int, secs: float, md: list, tex: list,
                   rows_of: tuple = TABLE2_METRICS) -> list[dict]:
    """Append the paper's Table II rows (``rows_of``: their ``(metric, label)``) under a rule; their CSV records."""
    if not from_paper:
        return []
    md.append(_md_rule(len(cols) + 2))
    tex += _tex_rule(len(cols) + 2)
    records = []
    for i, (m, values) in enumerate(from_paper.items()):
        for j, (metric, label) in enumerate(rows_of):
            row = [values.get((v, metric)) for v in cols]
            if all(x is None for x in row):
                continue
            name = m if j == 0 else ""
            cells = [quoted_number(x, metric, _row_precision(values, metric)) for x in row]
            md.append(f"| {name} | {_md_text(label)} | " + " | ".join(cells) + " |")
            tex.append(f"{tex_escape(name)} & {tex_escape(label)} & "
                       + " & ".join(x.replace("–", "--") for x in cells) + " \\\\")
            records += [_quoted_record(m, TRAJECTORY, step, secs, v, metric, x)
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


def table2b(cells: list[dict], manifest: dict, methods: list[str]) -> dict | None:
    """Table IIb: the proper scores of the methods with a spread, at Table II's horizon.

    Columns (:data:`TABLE2B_COLUMNS`): CRPS and the interval score IS95 (means
    over x1..z2), the energy score ES and the arms' 3-D 95 % coverage (means over
    arm1, arm2; the ``xyz`` and ``arms`` rows of :func:`derived_rows`), each
    where a method of the run has its rows: a run made before these metrics
    existed has no Table IIb. Every trajectory method of Table II has a row; one
    without a spread (no covariance: none of these scores, nor an NLL) shows
    :data:`NO_SPREAD` in every cell.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries (the rows of ``per_horizon.csv``, :func:`load_cells`).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).

    Returns
    -------
    dict or None
        ``md``, ``body`` (the table and its notes, for the summary), ``tex``,
        ``csv`` (a ``note`` column: ``no spread`` on the rows of a method without
        one), ``seconds``, ``columns`` and ``cells``; None when no column has a
        value.
    """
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
    legend = _legend(manifest)
    under = [marks_note(manifest), TABLE2B_LEGEND]
    heads = [label for _, _, label in cols]
    body = ["| method | " + " | ".join(heads) + " |", "|---|" + "---|" * len(cols)]
    tex = ["\\begin{table}[t]", "\\centering", _caption(title, " ".join([legend] + under)),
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
        body.append(f"| {_label(manifest, m)} | " + " | ".join(md_row) + " |")
        tex.append(f"{tex_escape(_label(manifest, m))} & " + " & ".join(tex_row) + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    tex_text = "\n".join(tex)
    md = [f"## {title}", "", legend, ""] + body + [x for note in under for x in ("", note)]
    body += ["", TABLE2B_LEGEND]
    return {"md": "\n".join(md) + "\n", "body": "\n".join(body),
            "tex": tex_header(tex_text, "table2b.tex") + tex_text,
            "csv": _csv(records + missing, _columns(manifest) + ["note"]), "seconds": secs, "columns": cols,
            "cells": at}


def table3(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict] = ()) -> dict | None:
    """Table III (state prediction) and the recognition block, in Markdown, LaTeX and CSV.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.report.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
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
    legend = _legend(manifest) + (" " + _quoted_legend("Table III") if from_paper else "")
    md = []
    tex = ["\\begin{table}[t]", "\\centering",
           _caption(title, f"{legend} {units} {marks_note(manifest)}"),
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
        metrics = ("accuracy", "macro_f1", "brier") + tuple(sequence)
        labels = {**_LABELS, "edit": "Edit", **{m: f"F1@{m[3:]}" for m in SEQUENCE_METRICS[1:]}}
        md += ["Current-frame recognition (causal state estimators, 0 s):", "",
               "| method | " + " | ".join(labels[m] for m in metrics) + " |", "|---|" + "---|" * len(metrics)]
        tex += ["\\par\\medskip", "\\begin{tabular}{l" + "r" * len(metrics) + "}", "\\toprule",
                "Recognition (0 s) & " + " & ".join(labels[m] for m in metrics) + " \\\\", "\\midrule"]
        for m in rows:
            row = [at.get((m, metric)) for metric in metrics]
            md.append(f"| {_label(manifest, m)} | " + " | ".join(md_cell(c) for c in row) + " |")
            tex.append(f"{tex_escape(_label(manifest, m))} & " + " & ".join(tex_cell(c) for c in row) + " \\\\")
            records += [c for c in row if c is not None]
        tex += ["\\bottomrule", "\\end{tabular}"]
        md.append("")
    tex += ["\\end{table}", ""]
    head = [f"## {title}", "", f"{legend} {units}", ""]
    body = "\n".join(tex)
    return {"md": "\n".join(head + md + [marks_note(manifest), ""]), "body": "\n".join(md),
            "tex": tex_header(body, "table3.tex") + body, "csv": _table_csv(records, quoted_records, manifest),
            "quoted": from_paper}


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


HOLD_NOTE = "× hold: the row's mean x,y,z {metric} over this run's `hold`."
CROSS_COPY_NOTE = (f"(cross-copy): a quoted row's mean x,y,z is the mean of its six printed cells, on the paper's "
                   f"copy ({paper.PAPER_COPY}), over this run's `hold` on this copy; the paper reports no hold.")
_HEADLINE_LABELS = {"mae": "MAE", "rmse": "RMSE"}


def _headline(t2: dict, manifest: dict, metric: str = "mae") -> list[str]:
    """A headline table of the summary: ``metric`` (MAE or RMSE) per column at 1 s, its ratio to hold, notes."""
    cols = t2["columns"]
    hold = _hold_mean(t2, metric) if AXIS_MEAN in cols else None
    ratio = ["× hold"] if hold else []
    name = _HEADLINE_LABELS[metric]
    lines = [f"### Trajectory {name} (mm) at {t2['seconds']:g} s", "",
             "| method | " + " | ".join([_var_md(v) for v in cols] + ratio) + " |",
             "|---|" + "---|" * (len(cols) + len(ratio))]
    for m in t2["methods"]:
        mean = t2["cells"].get((m, AXIS_MEAN, metric))
        extra = [f"{mean['mean'] / hold:.3f}" if mean else "–"] if hold else []
        lines.append(f"| {_label(manifest, m)} | "
                     + " | ".join([md_cell(t2["cells"].get((m, v, metric))) for v in cols] + extra) + " |")
    if t2.get("quoted"):
        lines.append(_md_rule(len(cols) + len(ratio) + 1))
        for m, values in t2["quoted"].items():
            mean = axis_mean(values, metric, cols)
            digits = _row_precision(values, metric)
            row = [quoted_number(mean if v == AXIS_MEAN else values.get((v, metric)), metric, digits) for v in cols]
            extra = [f"{mean / hold:.3f} (cross-copy)" if mean is not None else "–"] if hold else []
            lines.append(f"| {m} | " + " | ".join(row + extra) + " |")
    lines += ["", marks_note(manifest, short=True)]
    if hold:
        lines += ["", HOLD_NOTE.format(metric=name) + (" " + CROSS_COPY_NOTE if t2.get("quoted") else "")]
    lines += [x for note in t2.get("notes", ()) for x in ("", note)]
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


GLOSSARY = (
    (r"\| x1 \|", "x1, y1, z1, x2, y2, z2",
     "the camera-frame coordinates of arm 1's and arm 2's end-effector (the tool tip), in mm; a cell is the "
     "error in that coordinate."),
    (r"\| d1 \|", "d1, d2",
     "the distance of arm k's end-effector from the camera (the norm of its camera-frame position); a cell is "
     "the error in that distance, predicted minus true, not the 3-D position error."),
    (r"mean x,y,z", "mean x,y,z",
     "per fold, the mean of the six coordinate cells x1..z2 (d1, d2 left out), then over folds like any cell; "
     "for MAE and RMSE only (the MAPE of a coordinate that passes near 0 would swamp it)."),
    (r"Trajectory MAE", "MAE, RMSE",
     "mean absolute error and root mean squared error over the held-out user's frames at that horizon, in mm; "
     "RMSE weighs large misses more."),
    (r"Trajectory MAE", "MAPE (Table II)",
     "MAPE (% of range): 100 × MAE / the range of the variable's true values over the held-out user's windows "
     "at that horizon (the span between their 1st and 99th percentiles, so a stray sample does not set it), in "
     "%: a fixed scale that does not depend on where the camera frame's origin is."),
    (re.escape(paper.QUOTED_NOTE), "MAPE (|e/y|, paper)",
     "Table II's MAPE in the paper's definition, beside its quoted rows only: the mean of |error / true value|, "
     "in %, frames with a true value of 0 left out. It depends on where the camera frame's origin is (a "
     "coordinate whose positions pass near 0 gets a huge one, one far from 0 a small one)."),
    (r"× hold", "× hold",
     "the row's mean x,y,z over that of `hold` (the last observed position, held still): below 1 beats "
     "standing still."),
    (r"cross-copy", "(cross-copy)",
     "a ratio of a quoted row (on the paper's copy of the data) to this run's `hold` (on this copy)."),
    (r"Table IIb", "CRPS",
     "continuous ranked probability score of each coordinate's Gaussian forecast (for a point forecast it "
     "would be the MAE), mean over x1..z2, in mm; lower is better."),
    (r"Table IIb", "IS95",
     "interval score of each coordinate's central 95 % interval: its width plus 40 × the distance by which the "
     "truth falls outside it, mean over x1..z2, in mm; lower is better."),
    (r"Table IIb", "ES",
     "energy score of each arm's 3-D forecast (the CRPS of a vector), mean over arm1, arm2, in mm; lower is "
     "better."),
    (r"Table IIb", "3-D coverage95",
     "the share of frames whose true arm position lies inside the forecast's 95 % ellipsoid, mean over arm1, "
     "arm2, in %: 95 is calibrated, below is overconfident, above underconfident (no best)."),
    (r"Table IIb", NO_SPREAD, "the method forecasts a point (no covariance), so it has no probabilistic score."),
    (r"\| accuracy \d", "accuracy 0.5 s, 1 s, 2 s",
     "the share of labeled frames whose state predicted that far ahead is the true one, in % (unlabeled frames "
     "left out)."),
    (r"macro-F1", "macro-F1",
     "the F1 score of each state that occurs at that step, averaged with equal weight, in %: rare gestures count "
     "as much as common ones."),
    (r"Brier", "Brier",
     "the squared error of the predicted state probabilities, summed over states and averaged over frames: 0 is "
     "perfect, lower is better."),
    (r"Current-frame recognition", "current-frame recognition (0 s)",
     "a causal state estimator's reading of the current state, no look-ahead, scored like a prediction 0 s "
     "ahead."),
    (r"\| Edit \|", "Edit",
     "the edit score of the recognised gesture sequence (Lea et al. 2016): each test trial's frames, in time order "
     "and unlabeled ones removed, are cut into segments (runs of one state); 100 × (1 − the Levenshtein distance "
     "between the predicted and the true sequences of segment labels / the longer one's number of segments), in %, "
     "per trial, then the mean over the held-out user's trials. 100: the right gestures in the right order; a "
     "brief flicker to another state and back costs two edits; where the boundaries fall does not count."),
    (r"\| F1@\d+", "F1@10, F1@25, F1@50",
     "the segmental F1 score at an overlap of 10, 25, 50 % (Lea et al. 2017), in %, per trial, then the mean over "
     "the held-out user's trials: a predicted segment is a hit when its best-overlapping true segment of the same "
     "state, not yet hit, overlaps it by at least that share of their union (IoU), else a false positive; missed "
     "true segments are false negatives; F1 = 2PR / (P + R). Unlike frame accuracy it punishes over-segmentation, "
     "and the higher overlap asks for the boundaries too."),
    (r"\*\*\d", "bold, ▲, ▼",
     "bold: the best non-oracle method of a column; ▲ / ▼: a cell significantly better / worse than it "
     "(two-sided Wilcoxon signed-rank test paired over the held-out users, p < 0.05). Coverage has no best."),
    (r"oracle", "(oracle)",
     "a method that reads the true state labels: an upper reference, not a competitor, so never bold and never "
     "marked."),
    (r"\(\d+ seeds?\)", "(k seeds)",
     "a learned method trained once per seed: its cell is the mean over seeds of its fold-averaged value ± its "
     "std over seeds."),
    (re.escape(paper.QUOTED_NOTE), "quoted rows",
     f"the rows under the rule are the daVinciNet paper's ({paper.SHORT_CITATION}) as printed, on its copy of "
     "the data: never bold, in no test and no CI."),
    (r"H_kin", "H_kin",
     "daVinciNet's encoding of the kinematics window: an LSTM with input attention over the kinematic series."),
    (r"H_scene", "H_scene",
     "daVinciNet's encoding of the endoscope video: per-frame features of the whole frame, then an LSTM."),
    (r"H_RoI", "H_RoI",
     "daVinciNet's encoding of the tool scene: a small CNN over a crop around each instrument's end-effector "
     "(found by the instrument tracker), then an LSTM per instrument."),
    (r"\bQ\b", "Q = {H_scene, H_RoI, H_kin}",
     "the three encodings concatenated over features: what the full model's decoders attend over "
     "(H_scene+H_kin: without the RoI encoding)."),
    (r"Fusion-K", "Fusion-KVE",
     "the causal state estimator from Kinematics, Vision and system Events that supplies the historic state "
     "sequence (Fusion-K: kinematics only; KV: without events)."),
)
"""``(pattern, term, meaning)``: the summary's glossary has an entry where its text matches the pattern."""
GLOSSARY_WITHOUT_MAPE_RANGE = {
    "MAPE (Table II)": "the mean of |error / true value|, in %, frames with a true value of 0 left out; a coordinate "
                       "whose positions pass near 0 gets a huge MAPE, so read it down a column, not across.",
    "MAPE (|e/y|, paper)": None}
"""The meanings of :data:`GLOSSARY` in a run without ``mape_range`` rows (written before it existed); None: no entry."""
GLOSSARY_METRICS = (
    (("mape_range",), "mape, mape_range",
     "mape: the mean of |error / true value|, in %; mape_range: Table II's MAPE (% of range), 100 × MAE / the "
     "1st-99th percentile span of the true values."),
    (("ade", "fde"), "ade, fde",
     "average and final displacement error: an arm's 3-D Euclidean error averaged over steps 1..h and at step "
     "h, in mm (variables arm1, arm2, and arms, their mean)."),
    (("nll",), "nll",
     "Gaussian negative log-likelihood of the truth under the forecast, in nats: per coordinate from its "
     "marginal, `all` from the full covariance; lower is better."),
    (("coverage95",), "coverage95",
     "the share of truths inside the forecast's 95 % region: per coordinate |error| within 1.96 sigma, `all` "
     "the ellipsoid of all coordinates, arm1 / arm2 each arm's 3-D ellipsoid; 95 % is calibrated."),
    (("coverage50", "coverage80", "coverage90", "coverage99"), "coverage50 ... coverage99",
     "the same at the 50-99 % levels."),
    (("crps", "interval95", "energy"), "crps, interval95, energy",
     "CRPS, IS95 and ES per coordinate or arm (Table IIb shows their means)."),
    (("ece",), "ece", "expected calibration error of the state forecasts: the gap between the top state's "
     "predicted probability and how often it is the true one, averaged over confidence bins (0 is calibrated)."),
    (("log_loss",), "log_loss", "the mean negative log probability given to the true state, in nats; lower is "
     "better."),
    (("edit", "f1_10", "f1_25", "f1_50"), "edit, f1_10, f1_25, f1_50",
     "the recognition block's Edit and F1@10/25/50; also for the state forecasters, on each trial's sequence of "
     "predictions 1 s ahead against the truth 1 s later (n: the number of trials)."),
)
"""``(metrics, term, meaning)``: the glossary's entries for the other metrics of ``per_horizon.csv``."""


def glossary(text: str, metrics=(), manifest: dict | None = None) -> list[str]:
    """The summary's closing glossary: every column and mark that ``text`` uses, and the run's other metrics.

    Parameters
    ----------
    text : str
        The summary so far (:data:`GLOSSARY`'s patterns are searched in it).
    metrics : iterable of str
        The metrics of the run's cells: those of :data:`GLOSSARY_METRICS` get an
        entry under ``per_horizon.csv``; without ``mape_range`` the MAPE entry is
        the one of :data:`GLOSSARY_WITHOUT_MAPE_RANGE` (a run written before it).
    manifest : dict, optional
        The run's ``manifest.json``: an oracle among its methods adds the oracle entry.

    Returns
    -------
    list of str
        Markdown lines (none when nothing matched).
    """
    metrics = set(metrics)
    oracles = any(is_oracle(manifest or {}, m) for m in (manifest or {}).get("methods", []))
    old = {} if "mape_range" in metrics else GLOSSARY_WITHOUT_MAPE_RANGE
    entries = [f"- **{term}**: {old.get(term, meaning)}" for pattern, term, meaning in GLOSSARY
               if (oracles if term == "(oracle)" else re.search(pattern, text)) and old.get(term, meaning)]
    extra = [f"  - **{term}**: {meaning}" for names, term, meaning in GLOSSARY_METRICS
             if metrics & set(names)]
    if extra:
        entries += ["- Also in `tables/per_horizon.csv` (every step and variable, with the same statistics):"] + extra
    return ["## Glossary", ""] + entries + [""] if entries else []


def _some(n, noun: str) -> str:
    """:func:`_count` of a number that may be missing from the manifest (``"? trials"``)."""
    return _count(n, noun) if isinstance(n, int) else f"{n} {noun}s"


def _horizons(hs: list[int], rate: float) -> str:
    if not hs:
        return "horizons ?"
    if min(hs) == max(hs):
        return f"horizon {_count(min(hs), 'step')} ({min(hs) / rate:g} s)"
    return f"horizons {min(hs)}-{max(hs)} steps ({min(hs) / rate:g}-{max(hs) / rate:g} s)"


def summary_markdown(manifest: dict, t2: dict | None, t3: dict | None, figures: list[Path],
                     out: Path, t2b: dict | None = None, cells: list[dict] = ()) -> str:
    """The page a person reads first: what ran, the headline tables, the figures, a glossary.

    Parameters
    ----------
    manifest : dict
    t2, t3 : dict or None
        :func:`table2` and :func:`table3`.
    figures : list of Path
        The figure files written.
    out : Path
        The results folder (links are relative to it).
    t2b : dict, optional
        :func:`table2b`, shown after the trajectory tables.
    cells : list of dict, optional
        The run's cells: the glossary also names the metrics of ``per_horizon.csv``
        that they hold.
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
             f"{_some(manifest.get('jobs_total', '?'), 'job')} done, {len(failed)} failed in the last execution "
             f"({timing.get('this_execution', 0):.1f} s, executor {manifest.get('executor', 'local')})",
             f"- dataset `{cfg.get('dataset')}` (fingerprint `{str(ds.get('fingerprint', ''))[:12]}`): "
             f"{_some(ds.get('n_trials', '?'), 'trial')} of {_count(len(users), 'user')}, "
             f"{_some(ds.get('frames', '?'), 'row')} at {rate:g} Hz",
             f"- preset `{cfg.get('preset')}`, seed {cfg.get('seed')}, T_obs {cfg.get('t_obs')}, "
             + _horizons(hs, rate),
             *_seeds_lines(manifest),
             f"- LOUO folds (held-out users): {', '.join(manifest.get('folds', []))}"
             + ("; a validation user is drawn from each fold's training users" if cfg.get("validation") else ""),
             f"- git commit `{str(manifest.get('git_commit') or '?')[:10]}`"
             + (" (with uncommitted changes)" if manifest.get("git_dirty") else ""), ""]
    lines += ["## Methods", ""]
    for m in manifest.get("methods", []):
        info = manifest.get("method_info", {}).get(m, {})
        lines.append(f"- `{m}` ({'+'.join(info.get('tasks', []))}): {info.get('description', '')}")
    lines += ["", "## Headline results", "", _legend(manifest) + " " + marks_note(manifest), ""]
    if t2:
        lines += _headline(t2, manifest, "mae") + _headline(t2, manifest, "rmse")
    if t2b:
        lines += [f"### Probabilistic scores at {t2b['seconds']:g} s (Table IIb)", "", t2b["body"].strip(), ""]
    if t3:
        lines += ["### State prediction (accuracy and macro-F1 in %)", "", t3["body"].strip(), "",
                  marks_note(manifest, short=True), ""]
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
    lines += glossary("\n".join(lines), {c["metric"] for c in cells}, manifest)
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
            f"{_some(ds.get('n_trials', '?'), 'trial')} of {_count(len(ds.get('users', {})), 'user')}, "
            f"{_count(len(manifest.get('folds', [])), 'LOUO fold')}, preset "
            f"`{manifest.get('config', {}).get('preset')}`; "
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

    rows_of = t2.get("paper_rows", TABLE2_METRICS)  # in the paper's definitions: MAPE is ``mape``, |e / y|
    for m, values in t2["quoted"].items():
        for j, (metric, label) in enumerate(rows_of):
            row = [axis_mean(values, metric, cols) if v == AXIS_MEAN and metric != "mape" else values.get((v, metric))
                   for v in cols]
            lines.append(f"| {m if j == 0 else ''} | {_md_text(label)} | "
                         + " | ".join(cell(x, v, metric) for x, v in zip(row, cols)) + " |")
    for m, name in here:
        if hold is not None and m == "hold":
            continue
        for j, (metric, label) in enumerate(rows_of):
            row = [t2["cells"].get((m, v, metric)) for v in cols]
            if all(c is None for c in row):
                continue
            lines.append(f"| {name if j == 0 else ''} | {_md_text(label)} | "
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
        text = (f"- **{d}**: the paper's MAE is {lo:.2f}-{hi:.2f} mm over its {_count(len(got), 'row')}; this run's "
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


def paper_comparison(cells: list[dict], manifest: dict, methods: list[str], quoted: list[dict]) -> str | None:
    """Every cell of the paper's Tables II and III beside this run's rows, as Markdown.

    The trajectory block gives RMSE, MAE and MAPE per coordinate and ``d`` at 1 s,
    MAPE in the paper's definition (``mape``, mean ``|e / y|``; labelled
    :data:`MAPE_PAPER_LABEL` in a run that also has ``mape_range``):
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
        Per-cell summaries of :func:`benchmarks.report.stats.summarize`.
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`).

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
        :func:`summarize_run` of its ``metrics.csv``: oracles flagged, per-fold
        values, marks.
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
    return summarize_run(rows, manifest, methods, seed), manifest, methods


_ARM = re.compile(r"arm\d+")
_COORD = re.compile(r"[xyz]\d+")


def derived_rows(rows: list[dict]) -> list[dict]:
    """Metric rows of the derived means that Table IIb shows, per (method, fold, seed, step).

    ``xyz``: the mean over the coordinates x1..z2 of :data:`AXIS_SCORES` (CRPS,
    interval score), like :mod:`benchmarks.report.stats`' mean x,y,z of RMSE and MAE;
    ``arms``: the mean over arm1, arm2 of :data:`ARM_SCORES` (energy score, 3-D
    coverage95). A (fold, seed, step) enters only with every coordinate (arm)
    the method has anywhere; a mean the rows already hold is not made again.

    Parameters
    ----------
    rows : list of dict
        ``metrics.csv`` rows.

    Returns
    -------
    list of dict
        New rows with the same keys, variable ``xyz`` or ``arms``, ``n`` the
        smallest of their parts'.
    """
    groups: dict = defaultdict(list)
    have = set()
    for r in rows:
        metric, var = r["metric"], r["variable"]
        if r["task"] != TRAJECTORY or metric not in AXIS_SCORES + ARM_SCORES:
            continue
        kind = AXIS_MEAN if metric in AXIS_SCORES else ARMS_MEAN
        if var == kind:
            have.add((r["method"], metric))
        elif (_COORD if kind == AXIS_MEAN else _ARM).fullmatch(var):
            groups[(r["method"], r["fold"], r.get("seed"), r["horizon_step"], metric)].append(r)
    parts: dict = defaultdict(int)
    for (method, *_, metric), group in groups.items():
        parts[(method, metric)] = max(parts[(method, metric)], len({r["variable"] for r in group}))
    out = []
    for (method, *_, metric), group in groups.items():
        if (method, metric) in have or len({r["variable"] for r in group}) < parts[(method, metric)]:
            continue
        out.append({**group[0], "variable": AXIS_MEAN if metric in AXIS_SCORES else ARMS_MEAN,
                    "value": float(np.mean([r["value"] for r in group])), "n": min(int(r["n"]) for r in group)})
    return out


def summarize_run(rows: list[dict], manifest: dict, methods: list[str], seed: int = 0) -> list[dict]:
    """The per-cell summaries of a run's metric rows, as the report uses them.

    :func:`benchmarks.report.stats.summarize` of the rows and their :func:`derived_rows`,
    with each cell's ``oracle`` flag and per-fold values (``folds``: ``{fold:
    value}``, the mean over seeds), the proper scores ranked
    and the marks set (:func:`mark_cells`).

    Parameters
    ----------
    rows : list of dict
        ``metrics.csv`` rows.
    manifest : dict
        The run's ``manifest.json`` (which methods are oracles).
    methods : list of str
        The run's methods (:func:`method_order`).
    seed : int, default 0
        Bootstrap seed.
    """
    if not rows:
        return []
    rows = list(rows) + derived_rows(rows)
    oracles = [m for m in methods if is_oracle(manifest, m)]
    cells = summarize(rows, oracles=oracles, seed=seed)
    folds = fold_values(rows)
    for c in cells:
        c["oracle"] = c["method"] in oracles
        c["folds"] = folds.get((c["method"], c["task"], c["horizon_step"], c["variable"], c["metric"]), {})
    return mark_cells(cells)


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
        (:func:`benchmarks.report.paper.quoted_for`): in Tables II and III, the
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
    t2b = table2b(cells, manifest, methods)
    t3 = table3(cells, manifest, methods, from_paper)
    for name, t in (("table2", t2), ("table2b", t2b), ("table3", t3)):
        if t:
            for ext in ("md", "tex", "csv"):
                put(f"{name}.{ext}", t[ext])
        elif name == "table2b":  # an earlier report's, of metrics this run does not hold
            for ext in ("md", "tex", "csv"):
                (tables / f"{name}.{ext}").unlink(missing_ok=True)
    comparison = paper_comparison(cells, manifest, methods, from_paper)
    if comparison:
        put("paper_comparison.md", f"# The daVinciNet paper beside this run\n\n{comparison}\n{PAPER_COMPARISON_CAVEATS}\n")
    else:
        (tables / "paper_comparison.md").unlink(missing_ok=True)
    figures = write_figures(out, cells, manifest, methods, quoted=from_paper)
    written += figures
    summary = summary_markdown(manifest, t2, t3, figures, out, t2b=t2b, cells=cells)
    atomic_write_text(out / "summary.md", summary.rstrip("\n") + "\n" + _submission_section(out, manifest))
    written.append(out / "summary.md")
    return written


def _submission_section(out: Path, manifest: dict) -> str:
    """The submission's section of a ``dvbench score`` folder (leakage.md after its title), else ''.

    Read back from the folder so that ``dvbench report`` on it keeps the section; it
    opens with the blank line that parts it from the summary.
    """
    path = out / "leakage.md"
    if "submission" not in manifest or not path.is_file():
        return ""
    return "\n" + path.read_text().split("\n\n", 1)[-1].rstrip("\n") + "\n"
