"""The numbers the horizon figures draw, computed from the cells without matplotlib.

:func:`curves` (a metric against the horizon, with its band), :func:`quoted_mae`
(the paper's MAE markers) and :func:`per_user_panels` (each held-out user's value);
the drawing is :mod:`benchmarks.report.figures.horizon`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dvbase.forecast import STATE, TRAJECTORY

from ..stats import AXIS_MEAN, COORDINATE
from .selection import at_seconds, figure_selection, headline_mae, tasks_of

if TYPE_CHECKING:
    from ..cells import RunCells


def curves(cells, task: str, metric: str, variable: str) -> dict:
    """Each method's ``metric`` of ``variable`` against the horizon, with its band, sorted by horizon.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries (:func:`benchmarks.report.cells.summarize_run`).
    task, metric, variable : str
        The cells drawn.

    Returns
    -------
    dict of str to tuple of ndarray
        ``{method: (seconds, mean, low, high)}``, each array of shape (H,) over the
        method's H horizons; ``low``, ``high``: the bootstrap 95 % CI (NaN without one).
    """
    out = {}
    for c in cells:
        if c["task"] == task and c["metric"] == metric and c["variable"] == variable:
            out.setdefault(c["method"], []).append((c["horizon_s"], c["mean"], c["ci_low"], c["ci_high"]))
    return {m: tuple(np.array(v) for v in zip(*sorted(pts))) for m, pts in out.items()}


def quoted_mae(quoted) -> dict:
    """``{paper method: {variable: (seconds, value)}}`` of the quoted MAE, with ``xyz``: the mean of x1..z2.

    ``quoted``: the paper's rows (:func:`benchmarks.report.paper.quoted_for`); a row
    gets the ``xyz`` mean only with both arms' x, y, z at one horizon.
    """
    by_method: dict = {}
    for r in quoted:
        if r["task"] == TRAJECTORY and r["metric"] == "mae":
            by_method.setdefault(r["method"], {})[r["variable"]] = (r["horizon_s"], r["value"])
    for values in by_method.values():
        axes = [v for k, v in values.items() if COORDINATE.fullmatch(k)]
        if len(axes) == 6 and len({s for s, _ in axes}) == 1:  # both arms' x, y, z at one horizon
            values[AXIS_MEAN] = (axes[0][0], float(np.mean([v for _, v in axes])))
    return by_method


def per_user_panels(run: RunCells, shown=None) -> list[tuple]:
    """The panels of ``fig_per_user``: each shown method's per-fold MAE (mean over x1..z2) and state accuracy at 1 s.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    shown : list of str, optional
        The methods to draw, each in the panels of its tasks (default: fig4's in
        the MAE panel, fig5's in the accuracy one, :func:`benchmarks.report.figures.selection.figure_selection`).

    Returns
    -------
    list of tuple
        Per panel ``(methods, {method: {fold: value}}, scale, y label, task, dashed
        oracles)``: the trajectory panel (``"trajectory"``, MAE in mm, the
        :func:`benchmarks.report.figures.selection.headline_mae` cells), then the
        state one (``"state"``, accuracy × 100); a panel only where a shown method
        has per-fold values.
    """
    cells, manifest, methods = run
    sel = figure_selection(run) if shown is None else {TRAJECTORY: shown, STATE: shown}
    has = tasks_of(cells)
    panels = []
    mae = headline_mae(cells)
    traj = [m for m in sel[TRAJECTORY] if m in has[TRAJECTORY] and (mae.get(m) or {}).get("folds")]
    if traj:
        s = float(mae[traj[0]]["horizon_s"])
        panels.append((traj, {m: mae[m]["folds"] for m in traj}, 1.0, f"MAE at {s:g} s, mean over x1..z2 (mm)",
                       "trajectory", False))
    acc = at_seconds(cells, STATE, "accuracy", "state")
    state = [m for m in sel[STATE] if m in has[STATE] and (acc.get(m) or {}).get("folds")]
    if state:
        s = float(acc[state[0]]["horizon_s"])
        panels.append((state, {m: acc[m]["folds"] for m in state}, 100.0, f"state accuracy at {s:g} s (%)",
                       "state", True))
    return panels
