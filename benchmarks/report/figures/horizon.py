"""The figures against the horizon and per user (matplotlib, Agg canvas).

- ``fig4_mae_vs_horizon`` (:func:`fig_mae`): trajectory MAE vs horizon per method:
  first the headline, the mean over x1..z2, then one panel per arm and variable (x,
  y, z, d), one y-scale per row; band = bootstrap 95 % CI over users (the paper's
  Fig. 4);
- ``fig5_accuracy_vs_horizon`` (:func:`fig_accuracy`): state accuracy and macro-F1
  vs horizon, estimators' current-frame recognition at 0 s (Fig. 5);
- ``fig_per_user`` (:func:`fig_per_user`): each held-out user's MAE (mean over
  x1..z2) and state accuracy at 1 s, per method: the spread across surgeons behind
  the means.

The methods each draws are :mod:`benchmarks.report.figures.selection`'s, the numbers
:mod:`benchmarks.report.figures.values`'.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from ...results import is_oracle
from ..paper import features_of
from ..stats import AXIS_MEAN
from .plotting import legend_below
from .selection import SELECT_S, family_styles, figure_selection, legend_label, tasks_of
from .values import curves, per_user_panels, quoted_mae

if TYPE_CHECKING:
    from ..cells import RunCells


def _markevery(seconds, every: float = 0.5):
    """Indices of the horizons closest to 0.5, 1, 1.5, ... s (the line's markers)."""
    s = np.asarray(seconds, dtype=float)
    if s.size == 0:
        return []
    targets = np.arange(every, s.max() + 1e-9, every)
    return sorted({int(np.argmin(np.abs(s - t))) for t in targets}) or [s.size - 1]


def _plot_curves(ax, curves, methods, styles, scale=1.0, dashed_oracles=False, lw=1.6, band=0.15):
    for m in methods:
        if m not in curves:
            continue
        st = styles[m]
        s, mean, lo, hi = curves[m]
        ls = "--" if dashed_oracles and st["oracle"] else ("-" if dashed_oracles else st["linestyle"])
        ax.plot(s, scale * mean, color=st["color"], label=legend_label(m, st), lw=lw, linestyle=ls,
                marker=st["marker"], ms=4.5, markerfacecolor=st["mfc"], markeredgecolor=st["color"],
                markevery=_markevery(s))
        ok = np.isfinite(lo) & np.isfinite(hi)
        if ok.any():
            ax.fill_between(s[ok], scale * lo[ok], scale * hi[ok], color=st["color"], alpha=band, lw=0)
            for edge in (lo, hi):  # thin edges: a band stays traceable where the bands overlap
                ax.plot(s[ok], scale * edge[ok], color=st["color"], lw=0.6, alpha=0.55, linestyle=ls)


_QUOTED_MARKERS = ("o", "s", "^", "D", "v")  # one hollow marker per quoted row


def _plot_quoted(ax, quoted, variable):
    """The quoted MAE of ``variable`` as hollow markers, one shape per quoted method."""
    for k, (m, values) in enumerate(quoted_mae(quoted).items()):
        if variable in values:
            s, v = values[variable]
            label = f"paper (quoted), {features_of(m) or m}"
            ax.plot([s], [v], linestyle="none", marker=_QUOTED_MARKERS[k % len(_QUOTED_MARKERS)], ms=6,
                    markerfacecolor="none", markeredgecolor="k", markeredgewidth=1.1, label=label, zorder=5)


def _handles(axes):
    """The legend entries of ``axes``, each label once, in order."""
    seen = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    return list(seen.values()), list(seen)


def _selection_note(names_given: bool, shown, also) -> str:
    """What the title says of the methods drawn: named, or the default and which of ``also`` it added."""
    if names_given:
        return "methods: as --figure-methods names them"
    extra = [a for a in also if a in shown]
    return f"methods: the best of each family at {SELECT_S:g} s" + (f", plus {', '.join(extra)}" if extra else "")


def fig_mae(run: RunCells, quoted=(), shown=None) -> Figure | None:
    """MAE vs horizon: first the mean over x1..z2, then rows = arms, columns = x, y, z, d.

    One y-scale per row of panels; a line style, colour and marker per family
    (:func:`~benchmarks.report.figures.selection.family_styles`); band: the bootstrap 95 % CI over users.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`): their MAE at 1 s
        as hollow black markers labelled "paper (quoted)", one shape per row
        (in the first panel the mean of their x1..z2).
    shown : list of str, optional
        The methods to draw (default: :func:`~benchmarks.report.figures.selection.figure_selection`'s trajectory ones).
    """
    cells, manifest, methods = run
    found = {c["variable"] for c in cells if c["task"] == TRAJECTORY and c["metric"] == "mae"}
    arms = sorted({int(m.group(1)) for v in found if (m := re.fullmatch(r"[xyzd](\d+)", v))})
    grid = [[f"{a}{k}" for a in "xyzd" if f"{a}{k}" in found] for k in arms]
    if not grid:
        names = sorted(found - {AXIS_MEAN})
        grid = [names] if names else []
    if not grid:
        return None
    given = shown is not None
    if shown is None:
        shown = figure_selection(run)[TRAJECTORY]
    has = tasks_of(cells)[TRAJECTORY]
    shown = [m for m in shown if m in has]
    if not shown:
        return None
    styles = family_styles(manifest, shown)
    ncol = max(len(r) for r in grid)
    head = AXIS_MEAN in found and ncol >= 2
    fig = Figure(figsize=(3.1 * ncol, 2.6 * len(grid) + (2.9 if head else 0.0) + 0.9))
    gs = fig.add_gridspec(len(grid) + head, ncol, height_ratios=[1.1] * head + [1.0] * len(grid))
    axes = []
    for i, row in enumerate(grid):
        axes.append([])
        for j in range(ncol):
            ax = fig.add_subplot(gs[i + head, j], sharex=axes[0][0] if axes[0] else None,
                                 sharey=axes[i][0] if j else None)  # one y-scale per row
            axes[i].append(ax)
            if j >= len(row):
                ax.set_visible(False)
                continue
            _plot_curves(ax, curves(cells, TRAJECTORY, "mae", row[j]), shown, styles)
            _plot_quoted(ax, quoted, row[j])
            ax.set_title(row[j], fontsize=10)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("MAE (mm)")
            else:
                ax.tick_params(labelleft=False)
            if i == len(grid) - 1:
                ax.set_xlabel("horizon (s)")
            else:
                ax.tick_params(labelbottom=False)
    for row in axes:
        row[0].set_ylim(bottom=0)  # once the row's panels hold all their curves (the scale is shared)
    flat = [ax for row in axes for ax in row if ax.get_visible()]
    title = (f"Trajectory MAE vs horizon ({manifest.get('dataset', {}).get('name', '')}, mean over LOUO folds, "
             f"band: 95 % CI over users; {_selection_note(given, shown, ['hold'])})")
    if head:
        wide = -(-ncol // 2)
        ax = fig.add_subplot(gs[0, :wide], sharex=axes[0][0])
        _plot_curves(ax, curves(cells, TRAJECTORY, "mae", AXIS_MEAN), shown, styles, lw=2.0, band=0.18)
        _plot_quoted(ax, quoted, AXIS_MEAN)
        ax.set_title("headline: mean over x1..z2 (both arms)", fontsize=10, fontweight="bold")
        ax.set_ylabel("MAE (mm)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.tick_params(labelbottom=True)
        ax.set_xlabel("horizon (s)")
        leg = fig.add_subplot(gs[0, wide:])
        leg.axis("off")
        handles, labels = _handles([ax] + flat)
        leg.legend(handles, labels, loc="center left", fontsize=8.5, frameon=False, ncol=1 if len(labels) <= 9 else 2)
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
    else:
        fig.suptitle(title, fontsize=10)
        legend_below(fig, *_handles(flat), ncol=4)
    return fig


def fig_accuracy(run: RunCells, shown=None) -> Figure | None:
    """State accuracy and macro-F1 vs horizon; estimators at 0 s.

    A colour and marker per family (:func:`~benchmarks.report.figures.selection.family_styles`), oracles dashed.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    shown : list of str, optional
        The methods to draw (default: :func:`~benchmarks.report.figures.selection.figure_selection`'s state and
        estimate ones).
    """
    cells, manifest, methods = run
    given = shown is not None
    if shown is None:
        sel = figure_selection(run)
        shown = sel[STATE] + sel[ESTIMATE]
    shown = list(dict.fromkeys(shown))  # a forecaster that also recognises (rnn-filter) is selected twice
    has = tasks_of(cells)
    state = [m for m in shown if m in has[STATE]]
    est = [m for m in shown if m in has[ESTIMATE]]
    if not state and not est:
        return None
    styles = family_styles(manifest, state + [m for m in est if m not in state])
    fig = Figure(figsize=(10, 4.2))
    axes = fig.subplots(1, 2)
    for ax, metric, label in ((axes[0], "accuracy", "accuracy (%)"), (axes[1], "macro_f1", "macro-F1 (%)")):
        _plot_curves(ax, curves(cells, STATE, metric, "state"), state, styles, scale=100.0, dashed_oracles=True)
        for k, m in enumerate(est):
            pts = [c for c in cells if c["method"] == m and c["task"] == ESTIMATE and c["metric"] == metric]
            if pts:
                c, st = pts[0], styles[m]
                err = [[100 * (c["mean"] - c["ci_low"])], [100 * (c["ci_high"] - c["mean"])]] \
                    if np.isfinite(c["ci_low"]) else None
                x = 0.03 * (k - (len(est) - 1) / 2)  # side by side at 0 s
                ax.errorbar([x], [100 * c["mean"]], yerr=err, fmt=st["marker"], color=st["color"], ms=7,
                            markerfacecolor=st["mfc"], capsize=3, label=f"{legend_label(m, st)}, recognition at 0 s")
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(label)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    dashed = "; dashed: oracle" if any(styles[m]["oracle"] for m in state) else ""
    fig.suptitle(f"State prediction vs horizon ({manifest.get('dataset', {}).get('name', '')}, mean over "
                 f"LOUO folds, band: 95 % CI over users{dashed})\n"
                 f"{_selection_note(given, state, ['prior'] + [m for m in state if is_oracle(manifest, m)])}",
                 fontsize=10)
    legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=3)
    return fig


def fig_per_user(run: RunCells, shown=None) -> Figure | None:
    """Each held-out user's MAE (mean over x1..z2) and state accuracy at 1 s, per method.

    One x position per LOUO fold (held-out user), a dot per user and method and a
    line per method joining its users: how far the surgeons spread around the
    means of the tables. From the cells' per-fold values (``folds``, the mean over
    seeds of :func:`benchmarks.report.cells.summarize_run`; the panels of
    :func:`benchmarks.report.figures.values.per_user_panels`).

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    shown : list of str, optional
        The methods to draw, each in the panels of its tasks (default: fig4's in
        the MAE panel, fig5's in the accuracy one, :func:`~benchmarks.report.figures.selection.figure_selection`).

    Returns
    -------
    Figure or None
        None when no cell has per-fold values.
    """
    cells, manifest, methods = run
    panels = per_user_panels(run, shown)
    if not panels:
        return None
    seen = {f for _, vals, *_ in panels for v in vals.values() for f in v}
    folds = [f for f in manifest.get("folds", []) if f in seen] + sorted(seen - set(manifest.get("folds", [])))
    x = {f: i for i, f in enumerate(folds)}
    fig = Figure(figsize=(max(5.0, 0.7 * len(folds) + 2.6) * len(panels), 4.6))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (ms, vals, scale, ylabel, task, dashed_oracles) in zip(axes, panels):
        styles = family_styles(manifest, ms)
        for k, m in enumerate(ms):
            st = styles[m]
            dx = 0.07 * (k - (len(ms) - 1) / 2)  # side by side within a user
            xs = np.array([x[f] + dx for f in folds])
            ys = np.array([scale * vals[m][f] if f in vals[m] else np.nan for f in folds])
            ls = ("--" if st["oracle"] else "-") if dashed_oracles else st["linestyle"]
            ax.plot(xs, ys, color=st["color"], lw=1.1, linestyle=ls, alpha=0.9, marker=st["marker"], ms=6,
                    markerfacecolor=st["mfc"], markeredgecolor=st["color"], label=legend_label(m, st))
        ax.set_xticks(range(len(folds)), folds)
        ax.set_xlim(-0.5, len(folds) - 0.5)
        ax.set_xlabel("held-out user (LOUO fold)")
        ax.set_ylabel(ylabel)
        if task == "state":
            ax.set_ylim(0, 100)
        else:
            ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7.5, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.suptitle(f"Per held-out user ({manifest.get('dataset', {}).get('name', '')}): one dot per user and "
                 "method, the mean over the user's trials (seeds averaged)", fontsize=10)
    fig.tight_layout()
    return fig
