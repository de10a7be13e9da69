"""The paper's quoted rows in this run's tables: their values at a horizon, as printed, under a rule.

The rows themselves (Qin et al. 2020, Tables II and III) are :mod:`benchmarks.report.paper`'s;
this module sets them in the report's tables: their printed precision, the rule above
them, their CSV records (a ``source`` column) and the mean x,y,z of a quoted row.
"""

from __future__ import annotations

from . import paper
from .formatting import csv_columns, csv_text, tex_escape
from .stats import COORDINATE, better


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


def row_precision(values: dict, metric: str) -> int:
    """:func:`row_decimals` of one quoted method's ``metric``.

    Parameters
    ----------
    values : dict
        ``{(variable, metric): value}`` of the method (:func:`quoted_values`).
    metric : str
    """
    return row_decimals([x for (_, mm), x in values.items() if mm == metric], metric)


def quoted_legend(what: str) -> str:
    """The legend's sentence on the quoted rows of ``what`` (``"Table II"``)."""
    return (f"Rows under the rule are {paper.QUOTED_NOTE}: the daVinciNet paper's {what} as printed, on its "
            f"copy of JIGSAWS Suturing ({paper.PAPER_COPY}); never bold, in no test and no CI.")


def md_rule(n_columns: int) -> str:
    """The Markdown row that stands for the rule above the quoted rows."""
    return f"| *{paper.QUOTED_NOTE}* |" + " |" * (n_columns - 1)


def tex_rule(n_columns: int) -> list[str]:
    """The LaTeX lines of the rule above the quoted rows, spanning ``n_columns``."""
    note = tex_escape(paper.QUOTED_NOTE[0].upper() + paper.QUOTED_NOTE[1:]).replace("al. ", "al.\\ ")
    return ["\\midrule[\\heavyrulewidth]", f"\\multicolumn{{{n_columns}}}{{l}}{{\\emph{{{note}}}}} \\\\",
            "\\midrule"]


def quoted_record(method: str, task: str, step: int, seconds: float, variable: str, metric: str,
                   value: float) -> dict:
    """A quoted cell as a CSV table record: its value as the mean, no spread, no test.

    Parameters
    ----------
    method : str
        The paper's row name.
    task : str
    step : int
        The table's horizon step.
    seconds : float
    variable, metric : str
    value : float
    """
    nan = float("nan")
    return {"method": method, "oracle": False, "task": task, "horizon_step": step, "horizon_s": seconds,
            "variable": variable, "metric": metric, "mean": float(value), "std": nan, "ci_low": nan,
            "ci_high": nan, "n_folds": 0, "better": better(metric) or "", "best": False, "best_method": "",
            "p_vs_best": nan, "n_seeds": 0, "std_seeds": nan, SOURCE_COLUMN: paper.QUOTED_NOTE}


def table_csv(records: list[dict], quoted: list[dict], manifest: dict) -> str:
    """The CSV table: computed cells, then the quoted ones with a ``source`` column (when there are any).

    Parameters
    ----------
    records : list of dict
        The computed cells.
    quoted : list of dict
        :func:`quoted_record` of each quoted cell.
    manifest : dict
        The run's ``manifest.json`` (its columns, :func:`benchmarks.report.formatting.csv_columns`).
    """
    if not quoted:
        return csv_text(records, csv_columns(manifest))
    return csv_text([{**c, SOURCE_COLUMN: "computed"} for c in records] + quoted,
                csv_columns(manifest) + [SOURCE_COLUMN])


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
    axes = [v for v in columns if COORDINATE.fullmatch(v)]
    got = [values.get((v, metric)) for v in axes]
    return float(sum(got) / len(got)) if axes and None not in got else None
