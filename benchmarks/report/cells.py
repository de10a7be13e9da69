"""Reading a run: its metric rows, its methods in table order and the per-cell summaries the report uses.

A *cell* is one (method, task, horizon step, variable, metric) of the run, summarised
over its folds by :func:`benchmarks.report.stats.summarize`; :func:`summarize_run` adds
the derived means, each cell's oracle flag, its per-fold values and its mark. The
cells travel with the manifest and the methods that reading them needs, as one
:class:`RunCells` (:func:`load_cells`), which every table and figure takes.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from dvbase.forecast import TRAJECTORY

from ..results import is_oracle, read_metrics
from .stats import AXIS_MEAN, derived_rows, fold_values, mark_cells, summarize


class ReportError(ValueError):
    """A folder that holds no run results."""


@dataclass
class RunCells:
    """A run's per-cell summaries with its manifest and its methods in table order.

    What :func:`load_cells` returns and each table and figure takes. It unpacks as
    the triple ``cells, manifest, methods = run``.

    Attributes
    ----------
    cells : list of dict
        :func:`summarize_run` of the run's ``metrics.csv``: one dict per (method,
        task, horizon step, variable, metric) with the keys of
        :func:`benchmarks.report.stats.summarize`, plus ``oracle``, ``folds``
        (``{fold: value}``, the mean over seeds) and ``mark``. A table sets the
        marks again in place (:func:`benchmarks.report.stats.mark_cells`).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        The run's methods in table order (:func:`method_order`).
    """

    cells: list
    manifest: dict
    methods: list

    def __iter__(self):
        return iter((self.cells, self.manifest, self.methods))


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


def trajectory_cells_at(cells: list[dict], seconds: float) -> tuple[int | None, dict]:
    """The trajectory step closest to ``seconds`` and its cells, marked (:func:`~benchmarks.report.stats.mark_cells`).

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


def load_cells(out, seed: int | None = None) -> RunCells:
    """The per-cell summaries of a results folder, its manifest and its methods in table order.

    Parameters
    ----------
    out : str or Path
        A folder written by ``dvbench run``.
    seed : int, optional
        Bootstrap seed (the run's seed by default).

    Returns
    -------
    RunCells
        Its ``cells`` (:func:`summarize_run` of its ``metrics.csv``: oracles
        flagged, per-fold values, marks), ``manifest`` and ``methods``
        (:func:`method_order`).

    Raises
    ------
    ReportError
        The folder holds no run.
    """
    rows, manifest = load_run(out)
    seed = int(manifest.get("seed", 0) if seed is None else seed)
    methods = method_order(manifest, rows)
    return RunCells(summarize_run(rows, manifest, methods, seed), manifest, methods)


def summarize_run(rows: list[dict], manifest: dict, methods: list[str], seed: int = 0) -> list[dict]:
    """The per-cell summaries of a run's metric rows, as the report uses them.

    :func:`benchmarks.report.stats.summarize` of the rows and their :func:`~benchmarks.report.stats.derived_rows`,
    with each cell's ``oracle`` flag and per-fold values (``folds``: ``{fold:
    value}``, the mean over seeds), the proper scores ranked
    and the marks set (:func:`~benchmarks.report.stats.mark_cells`).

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
