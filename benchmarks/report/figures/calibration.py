"""The report's calibration figures (matplotlib, Agg canvas), written beside the others.

- ``fig_coverage_levels``: the share of held-out truths inside each arm's 3-D region
  against the region's nominal level (0.5-0.99), at 0.5, 1 and 2 s, per method with
  a covariance; on the diagonal a region holds what it says;
- ``fig_coverage_horizon``: the 95 % region's coverage against the horizon, per arm;
- ``fig_state_reliability``: the state forecasts' reliability diagram at 1 s (the
  share of correct top-label forecasts per confidence bin, pooled over every fold);
- ``fig_conformal_sample``: a method's own 95 % regions beside those of its
  ``conformal(...)`` wrapper (:func:`conformal_pairs`), on the sample window of
  :func:`benchmarks.report.figures.trajectory.fig_trajectory`.

The coverage curves come from the ``coverage{LL}`` rows of ``per_horizon.csv``
(variables ``arm1``, ``arm2``), the reliability bins from every job's sample
(``rel_count``, ``rel_conf``, ``rel_correct`` of :func:`benchmarks.run.jobs.prediction_sample`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from dvbase.forecast import STATE, TRAJECTORY
from dvbase.metrics import ReliabilityBins

from .plotting import colours, legend_below
from .trajectory import fig_trajectory

if TYPE_CHECKING:
    from ..cells import RunCells
from ...results import is_oracle, sample_path

LEVELS = (50, 80, 90, 95, 99)
"""Nominal levels (%) of the ``coverage{LL}`` rows."""
STEPS_S = (0.5, 1.0, 2.0)
ARMS = ("arm1", "arm2")


def _colours(methods):
    return dict(zip(methods, colours(len(methods))))


def _coverage(cells, level: int) -> dict:
    """``{method: {arm: {seconds: mean}}}`` of ``coverage{level}`` on the arms' 3-D regions."""
    out: dict = {}
    for c in cells:
        if c["task"] == TRAJECTORY and c["metric"] == f"coverage{level}" and c["variable"] in ARMS:
            out.setdefault(c["method"], {}).setdefault(c["variable"], {})[round(float(c["horizon_s"]), 6)] = c["mean"]
    return out


def _at(values: dict, seconds: float):
    """The value at the horizon closest to ``seconds`` (None when there is none within 0.05 s)."""
    if not values:
        return None
    s = min(values, key=lambda k: abs(k - seconds))
    return values[s] if abs(s - seconds) <= 0.05 else None


def fig_coverage_levels(run: RunCells) -> Figure | None:
    """Empirical against nominal coverage of the arms' 3-D regions at 0.5, 1 and 2 s.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).

    Returns
    -------
    Figure or None
        None when no method has coverage rows at several levels.
    """
    cells, manifest, methods = run
    by_level = {lv: _coverage(cells, lv) for lv in LEVELS}
    shown = [m for m in methods if sum(m in by_level[lv] for lv in LEVELS) >= 2]
    if not shown:
        return None
    colours = _colours(shown)
    fig = Figure(figsize=(12, 4.0))
    axes = fig.subplots(1, len(STEPS_S), squeeze=False)[0]
    nominal = np.array(LEVELS) / 100.0
    for ax, secs in zip(axes, STEPS_S):
        ax.plot([0.45, 1.0], [0.45, 1.0], color="0.6", lw=1, linestyle=":", label="nominal")
        for m in shown:
            got = []
            for lv in LEVELS:
                arms = [_at(by_level[lv].get(m, {}).get(a, {}), secs) for a in ARMS]
                arms = [v for v in arms if v is not None and np.isfinite(v)]
                got.append(np.mean(arms) if arms else np.nan)
            oracle = is_oracle(manifest, m)
            ax.plot(nominal, got, marker="o", ms=4, lw=1.4, color=colours[m], label=m,
                    linestyle="--" if oracle else "-")
        ax.set_title(f"{secs:g} s ahead", fontsize=10)
        ax.set_xlabel("nominal level of the region")
        ax.set_xlim(0.45, 1.0)
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of held-out truths inside\n(3-D region per arm, mean of the arms)")
    fig.suptitle("Coverage against nominal level (on the dotted line a region holds what it says)", fontsize=10)
    legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=5, top=0.93)
    return fig


def fig_coverage_horizon(run: RunCells, level: int = 95) -> Figure | None:
    """Coverage of the arms' 95 % 3-D regions against the horizon, one panel per arm.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    level : int, default 95

    Returns
    -------
    Figure or None
    """
    cells, manifest, methods = run
    cov = _coverage(cells, level)
    shown = [m for m in methods if m in cov]
    if not shown:
        return None
    colours = _colours(shown)
    fig = Figure(figsize=(11, 4.0))
    axes = fig.subplots(1, len(ARMS), squeeze=False)[0]
    for ax, arm in zip(axes, ARMS):
        ax.axhline(level / 100.0, color="0.6", lw=1, linestyle=":", label=f"nominal {level} %")
        for m in shown:
            pts = sorted(cov[m].get(arm, {}).items())
            if pts:
                s, v = zip(*pts)
                oracle = is_oracle(manifest, m)
                ax.plot(s, v, lw=1.4, color=colours[m], label=m, linestyle="--" if oracle else "-")
        ax.set_title(f"{arm[:-1]} {arm[-1]}: {level} % region (3-D)", fontsize=10)
        ax.set_xlabel("horizon (s)")
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of held-out truths inside")
    fig.suptitle(f"Coverage of the {level} % regions against the horizon (mean over held-out users)", fontsize=10)
    legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=5, top=0.93)
    return fig


def reliability_counts(out: Path, manifest: dict, methods) -> dict:
    """``{method: (count, conf_sum, correct)}`` summed over every fold's sample (first seed).

    Parameters
    ----------
    out : Path
        The results folder.
    manifest : dict
    methods : list of str

    Returns
    -------
    dict of str to tuple of ndarray, each shape (n_bins,)
    """
    info = manifest.get("method_info", {})
    found: dict = {}
    for m in methods:
        if STATE not in info.get(m, {}).get("tasks", [STATE]):
            continue
        for fold in manifest.get("folds", []):
            path = sample_path(out, manifest, m, fold)
            if not path.exists():
                continue
            with np.load(path, allow_pickle=False) as z:
                if "rel_count" not in z.files:
                    continue
                got = tuple(np.asarray(z[k], dtype=np.float64) for k in ("rel_count", "rel_conf", "rel_correct"))
            prev = found.get(m)
            found[m] = got if prev is None else tuple(a + b for a, b in zip(prev, got))
    return found


def fig_state_reliability(counts: dict, manifest, methods, max_methods: int = 8) -> Figure | None:
    """Reliability diagram of the state forecasts 1 s ahead, pooled over the held-out users.

    Parameters
    ----------
    counts : dict
        :func:`reliability_counts`.
    manifest : dict
    methods : list of str
    max_methods : int, default 8
        Panels drawn at most (methods in table order).

    Returns
    -------
    Figure or None
    """
    shown = [m for m in methods if m in counts and counts[m][0].sum() > 0][:max_methods]
    if not shown:
        return None
    ncol = min(4, len(shown))
    nrow = -(-len(shown) // ncol)
    fig = Figure(figsize=(3.2 * ncol, 3.2 * nrow + 0.5))
    for i, m in enumerate(shown):
        n, conf, correct = counts[m]
        nb = len(n)
        edges = np.linspace(0.0, 1.0, nb + 1)
        ax = fig.add_subplot(nrow, ncol, i + 1)
        ok = n > 0
        acc = np.divide(correct, n, out=np.full(nb, np.nan), where=ok)
        mean_conf = np.divide(conf, n, out=np.full(nb, np.nan), where=ok)
        ax.bar(edges[:-1], np.nan_to_num(acc), width=1.0 / nb, align="edge", color="tab:blue", alpha=0.6,
               edgecolor="tab:blue", label="accuracy in bin")
        ax.plot(mean_conf[ok], acc[ok], "o", color="tab:red", ms=3, label="(mean confidence, accuracy)")
        ax.plot([0, 1], [0, 1], color="0.5", lw=1, linestyle=":")
        ax.set_title(f"{m}\nECE {ReliabilityBins(n, conf, correct).ece:.3f}, {int(n.sum())} frames", fontsize=8)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("confidence of the top state", fontsize=8)
        if i % ncol == 0:
            ax.set_ylabel("share correct", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("State reliability 1 s ahead, pooled over the held-out users (dotted: calibrated)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return fig


def conformal_pairs(methods) -> list[tuple[str, str]]:
    """``(method, "conformal(method)")`` for each wrapped method whose own row is also in the run."""
    pairs = []
    for m in methods:
        hit = re.fullmatch(r"conformal\((.+)\)", m)
        if hit and hit.group(1) in methods:
            pairs.append((hit.group(1), m))
    return pairs


def fig_conformal_sample(samples: dict, fold: str, manifest, methods) -> Figure | None:
    """The first conformal pair's forecast path: the method's own 95 % regions beside the calibrated ones.

    Parameters
    ----------
    samples : dict of str to dict
        Per method, the arrays of :func:`benchmarks.run.jobs.prediction_sample`.
    fold : str
    manifest : dict
    methods : list of str

    Returns
    -------
    Figure or None
        None when the run has no method next to its ``conformal(...)`` wrapper.
    """
    for pair in conformal_pairs(methods):
        if all("traj_mean" in samples.get(m, {}) for m in pair):
            fig = fig_trajectory(samples, fold, manifest, list(pair))
            if fig is not None:
                fig.suptitle(f"{pair[0]}: its own 95 % regions and those calibrated by {pair[1]} "
                             f"(held-out user {fold})", fontsize=10)
                return fig
    return None
