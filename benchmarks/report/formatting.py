"""How a cell reads in a table: Markdown and LaTeX cells, numbers, method and variable labels, CSV.

Shared by the tables (:mod:`benchmarks.report.tables`), the summary and the paper
comparison; no module here reads a run.
"""

from __future__ import annotations

import csv
import io
import math
import re

from ..results import is_oracle
from .stats import AXIS_MEAN, BETTER_MARK, WORSE_MARK


def number_text(value: float, metric: str) -> str:
    """A cell's number as the tables print it ("–" for none or NaN).

    Parameters
    ----------
    value : float or None
    metric : str
        Accuracy, macro-F1 and coverage in % with one decimal; Brier, NLL, ECE and
        log loss with three decimals; the rest (mm, %) with two.
    """
    if value is None or not math.isfinite(value):
        return "–"
    if metric in ("accuracy", "macro_f1") or metric.startswith("coverage"):
        return f"{100 * value:.1f}"
    if metric in ("brier", "nll", "ece", "log_loss"):
        return f"{value:.3f}"
    return f"{value:.2f}"


def _mark(c: dict) -> str:
    if "mark" not in c:
        raise ValueError("a cell without its mark: call mark_cells on the cells first")
    return c["mark"]


def _spread(c: dict) -> float:
    # the std over seeds for a method trained once per seed, else over folds
    return c["std_seeds"] if c.get("n_seeds", 0) >= 2 else c["std"]


def md_cell(c: dict | None) -> str:
    """A table cell in Markdown: ``mean▼ ± std [low, high]``, bold for the best ("–" for none).

    The mark is the cell's ``mark`` (:func:`~benchmarks.report.stats.mark_cells`). The std is over folds, or
    over seeds for a method run once per seed (``n_seeds`` of 2 or more).
    """
    if c is None:
        return "–"
    m = c["metric"]
    mean = number_text(c["mean"], m)
    mean = f"**{mean}**" if c["best"] else mean + _mark(c)
    std = number_text(_spread(c), m)
    ci = f" [{number_text(c['ci_low'], m)}, {number_text(c['ci_high'], m)}]" if math.isfinite(c["ci_low"]) else ""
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
    mean = number_text(c["mean"], m)
    mean = f"\\textbf{{{mean}}}" if c["best"] else mean + _TEX_MARKS[_mark(c)]
    std = number_text(_spread(c), m).replace("–", "--")
    if math.isfinite(c["ci_low"]):
        ci = f"{number_text(c['ci_low'], m)}, {number_text(c['ci_high'], m)}"
        return f"\\begin{{tabular}}[t]{{@{{}}r@{{}}}}{mean}$\\pm${std}\\\\{{\\scriptsize[{ci}]}}\\end{{tabular}}"
    return f"{mean}$\\pm${std}"


def count_text(n: int, noun: str) -> str:
    """``"1 seed"``, ``"3 seeds"``: ``n`` and ``noun``, plural unless ``n`` is 1.

    Parameters
    ----------
    n : int
    noun : str
    """
    return f"{n} {noun}{'' if n == 1 else 's'}"


def method_label(manifest: dict, method: str) -> str:
    """A method's row label: its name, ``(oracle)`` for an oracle, ``(k seeds)`` for one trained per seed.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json`` (``method_info``).
    method : str
    """
    n = len(manifest.get("method_info", {}).get(method, {}).get("seeds") or ())
    return (method + (" (oracle)" if is_oracle(manifest, method) and "oracle" not in method else "")
            + (f" ({count_text(n, 'seed')})" if n else ""))


def var_tex(v: str) -> str:
    """A variable's column head in LaTeX: ``$x_{1}$``, ``mean $xyz$`` for the axis mean."""
    m = re.fullmatch(r"([a-z]+)(\d+)", v)
    if v == AXIS_MEAN:
        return "mean $xyz$"
    return f"${m.group(1)}_{{{m.group(2)}}}$" if m else tex_escape(v)


def var_md(v: str) -> str:
    """A variable's column head in Markdown: itself, ``mean x,y,z`` for the axis mean."""
    return "mean x,y,z" if v == AXIS_MEAN else v


def csv_text(records: list[dict], columns: list[str]) -> str:
    """``records`` as CSV text with a header row; floats with 6 significant digits.

    Parameters
    ----------
    records : list of dict
        Each with every one of ``columns``.
    columns : list of str
    """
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


def csv_columns(manifest: dict) -> list[str]:
    """The CSV tables' columns: :data:`SEED_CELL_COLUMNS` in a run with ``--seeds``, else :data:`CELL_COLUMNS`."""
    return SEED_CELL_COLUMNS if manifest.get("seeds") is not None else CELL_COLUMNS


def tex_note(text: str) -> list[str]:
    """A note under a LaTeX table: Markdown code spans as typewriter text."""
    parts = re.split(r"`([^`]*)`", text)
    body = "".join(f"\\texttt{{{tex_escape(x)}}}" if i % 2 else tex_escape(x) for i, x in enumerate(parts))
    return ["\\par\\smallskip", f"{{\\footnotesize {body}}}"]


def tex_caption(title: str, legend: str) -> str:
    """``\\caption{...}`` of a table: its title after the colon, the first letter capitalised, and the legend.

    Parameters
    ----------
    title : str
        The table's title (``Table II: ...``).
    legend : str
        The text under the table.
    """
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


def md_text(text: str) -> str:
    """Text for a Markdown table cell: its ``|`` escaped."""
    return text.replace("|", "\\|")


def count_or_unknown(n, noun: str) -> str:
    """:func:`count_text` of a number that may be missing from the manifest (``"? trials"``).

    Parameters
    ----------
    n : int or str
        The number, or what the manifest gave in its place (``"?"``).
    noun : str
    """
    return count_text(n, noun) if isinstance(n, int) else f"{n} {noun}s"
