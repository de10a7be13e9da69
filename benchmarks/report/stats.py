"""Statistics over LOUO folds: mean, std, bootstrap CI over users, Wilcoxon vs the best.

In leave-one-user-out each fold's score is one held-out user's score, so a cell of a
table (method, task, horizon step, variable, metric) is summarised from its fold
values by

- the mean and the sample standard deviation (ddof = 1) over folds;
- a percentile bootstrap 95 % confidence interval of the mean over users
  (:func:`scipy.stats.bootstrap`, seeded, 4999 resamples; the percentile method
  because BCa is undefined when all fold values agree);
- a two-sided Wilcoxon signed-rank test (:func:`scipy.stats.wilcoxon`) of the
  method's fold values against those of the best non-oracle method of the same
  column, paired by fold. With n folds the smallest attainable p is 2 / 2^n (0.031
  for 6 users), so p < 0.05 needs every user to agree.

A derived variable ``xyz`` (the mean over the axis variables x1..z2 of a fold) is
added for RMSE and MAE, as a single figure per method (not for MAPE, which an axis
whose positions pass near zero would dominate).

Rows of a run with ``--seeds`` carry a ``seed``. A method trained once per seed has,
per fold, the mean of its values over the seeds: the mean, the fold std, the CI and
the test use these per-fold means, so the mean is also the mean over seeds of each
seed's fold-averaged value (when every (fold, seed) job finished). Its spread over
seeds is ``std_seeds``, the sample std over seeds of the per-seed fold-averaged
values, with ``n_seeds`` (0 for a method run once).
"""

from __future__ import annotations

import math
import re
import warnings
from collections import defaultdict

import numpy as np
from scipy.stats import bootstrap, rankdata, wilcoxon

from dvbase.forecast import TRAJECTORY

LOWER_IS_BETTER = frozenset({"rmse", "mae", "mape", "mape_range", "brier", "nll", "ade", "fde",
                             "crps", "interval95", "energy", "ece", "log_loss"})
HIGHER_IS_BETTER = frozenset({"accuracy", "macro_f1", "edit", "f1_10", "f1_25", "f1_50"})
AXIS_MEAN = "xyz"
"""The derived variable of a per-coordinate score: the mean over the coordinates x1..z2."""
COORDINATE = re.compile(r"[xyz](\d+)")
"""A camera-frame coordinate of an arm's end-effector (``x1`` .. ``z2``); its group is the arm.

The coordinates are what :data:`AXIS_MEAN` averages; ``d1``, ``d2`` (the distance
from the camera) and the per-arm variables (``arm1``) are not coordinates.
"""
ARM = re.compile(r"arm\d+")
"""A per-arm variable (``arm1``, ``arm2``), what :data:`ARMS_MEAN` averages."""


def better(metric: str) -> str | None:
    """``"lower"``, ``"higher"`` or None (no best, e.g. coverage)."""
    if metric in LOWER_IS_BETTER:
        return "lower"
    if metric in HIGHER_IS_BETTER:
        return "higher"
    return None


def seed_values(rows: list[dict]) -> dict:
    """``{(method, task, step, variable, metric): {(fold, seed): value}}`` with the ``xyz`` mean added.

    ``seed`` is the row's ``seed`` (None for a row without one: a run without
    ``--seeds``, or a method run once). A (fold, seed) enters the ``xyz`` mean only
    when it has every axis variable.
    """
    cells: dict = defaultdict(dict)
    axes: dict = defaultdict(lambda: defaultdict(list))
    for r in rows:
        key = (r["method"], r["task"], r["horizon_step"], r["variable"], r["metric"])
        at = (r["fold"], r.get("seed"))
        cells[key][at] = float(r["value"])
        # not MAPE: an axis whose positions pass near 0 would swamp the mean
        if r["metric"] in ("rmse", "mae") and COORDINATE.fullmatch(r["variable"]):
            axes[(r["method"], r["task"], r["horizon_step"], AXIS_MEAN, r["metric"])][at].append(
                float(r["value"]))
    for key, per_job in axes.items():
        n_axes = max(len(v) for v in per_job.values())
        cells[key] = {at: float(np.mean(v)) for at, v in per_job.items() if len(v) == n_axes}
    return dict(cells)


def fold_values(rows: list[dict]) -> dict:
    """``{(method, task, step, variable, metric): {fold: value}}`` with the ``xyz`` mean added.

    A fold's value is the mean over its seeds of :func:`seed_values` (its one value
    when it has no seeds).
    """
    return {key: _mean_over_seeds(per_job) for key, per_job in seed_values(rows).items()}


def _mean_over_seeds(per_job: dict) -> dict:
    by_fold: dict = defaultdict(list)
    for (fold, _), v in per_job.items():
        by_fold[fold].append(v)
    return {f: v[0] if len(v) == 1 else float(np.mean(v)) for f, v in by_fold.items()}


def seed_spread(per_job: dict) -> tuple[int, float]:
    """``(n_seeds, std_seeds)`` of one cell: the sample std over seeds of each seed's fold mean.

    Parameters
    ----------
    per_job : dict
        ``{(fold, seed): value}``, one cell of :func:`seed_values`.

    Returns
    -------
    n_seeds : int
        0 when the values have no seed.
    std_seeds : float
        NaN with fewer than 2 seeds.
    """
    by_seed: dict = defaultdict(list)
    for (_, seed), v in per_job.items():
        if seed is not None:
            by_seed[seed].append(v)
    if len(by_seed) < 2:
        return len(by_seed), float("nan")
    return len(by_seed), float(np.std([np.mean(v) for v in by_seed.values()], ddof=1))


def step_seconds(rows: list[dict]) -> dict:
    """``{horizon_step: horizon_s}``."""
    return {r["horizon_step"]: float(r["horizon_s"]) for r in rows}


def bootstrap_ci(values: np.ndarray, seed: int = 0, n_resamples: int = 4999,
                 confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap CI of the mean along the last axis.

    Parameters
    ----------
    values : ndarray, shape (..., n)
        Fold values; the leading axes are independent cells resampled together.
    seed : int
    n_resamples : int, default 4999
    confidence : float, default 0.95

    Returns
    -------
    low, high : ndarray, shape (...)
        NaN where n < 2.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape[-1] < 2:
        nan = np.full(values.shape[:-1], np.nan)
        return nan, nan.copy()
    res = bootstrap((values,), np.mean, axis=-1, vectorized=True, n_resamples=n_resamples, batch=500,
                    confidence_level=confidence, method="percentile", rng=np.random.default_rng(seed))
    return np.asarray(res.confidence_interval.low), np.asarray(res.confidence_interval.high)


def wilcoxon_p(a: dict, b: dict) -> float:
    """Two-sided Wilcoxon signed-rank p of fold values ``a`` vs ``b``, paired by fold.

    1.0 when every paired difference is zero; NaN with fewer than 2 common folds.

    Parameters
    ----------
    a, b : dict of str to float
        Fold -> value.
    """
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return float("nan")
    x = np.array([a[f] for f in common])
    y = np.array([b[f] for f in common])
    if np.all(x == y):
        return 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # small-sample notes; the exact test is used
        return float(wilcoxon(x, y).pvalue)


def summarize(rows: list[dict], *, oracles=(), seed: int = 0, n_resamples: int = 4999,
              confidence: float = 0.95) -> list[dict]:
    """One record per cell: mean, std, bootstrap CI, best of its column, Wilcoxon p vs the best.

    Parameters
    ----------
    rows : list of dict
        ``metrics.csv`` rows.
    oracles : iterable of str
        Methods that read true labels: shown, tested, never chosen as the best.
    seed, n_resamples, confidence
        Of the bootstrap.

    Returns
    -------
    list of dict
        Keys ``method, task, horizon_step, horizon_s, variable, metric, mean, std,
        ci_low, ci_high, n_folds, n_seeds, std_seeds, oracle, better, best,
        best_method, p_vs_best``; sorted like ``metrics.csv``. With seeds the fold
        values are the means over seeds (see the module's notes).
    """
    oracles = set(oracles)
    per_job = seed_values(rows)
    cells = {key: _mean_over_seeds(v) for key, v in per_job.items()}
    secs = step_seconds(rows)
    keys = sorted(cells, key=lambda k: (k[0], k[1], k[2], k[3], k[4]))
    out = {}
    by_folds: dict = defaultdict(list)
    for k in keys:
        by_folds[tuple(sorted(cells[k]))].append(k)
    for folds, group in by_folds.items():
        vals = np.array([[cells[k][f] for f in folds] for k in group])
        low, high = bootstrap_ci(vals, seed=seed, n_resamples=n_resamples, confidence=confidence)
        for i, k in enumerate(group):
            v = vals[i]
            n_seeds, std_seeds = seed_spread(per_job[k])
            out[k] = {"method": k[0], "task": k[1], "horizon_step": k[2], "horizon_s": secs.get(k[2], 0.0),
                      "variable": k[3], "metric": k[4], "mean": float(v.mean()),
                      "std": float(v.std(ddof=1)) if len(v) > 1 else float("nan"),
                      "ci_low": float(low[i]), "ci_high": float(high[i]), "n_folds": len(v),
                      "n_seeds": n_seeds, "std_seeds": std_seeds, "oracle": k[0] in oracles,
                      "better": better(k[4]) or "", "best": False,
                      "best_method": "", "p_vs_best": float("nan")}
    columns: dict = defaultdict(list)
    for k in keys:
        columns[k[1:]].append(k)
    for col, members in columns.items():
        direction = better(col[3])
        candidates = [k for k in members if k[0] not in oracles]
        if direction is None or not candidates:
            continue
        sign = 1.0 if direction == "lower" else -1.0
        best = min(candidates, key=lambda k: (sign * out[k]["mean"], k[0]))
        out[best]["best"] = True
        for k in members:
            out[k]["best_method"] = best[0]
            if k != best:
                out[k]["p_vs_best"] = wilcoxon_p(cells[k], cells[best])
    return [out[k] for k in keys]


# --------------------------------------------------------------------------- derived means, marks
P_THRESHOLD = 0.05
"""The Wilcoxon p below which :func:`mark_cells` marks a cell."""
BETTER_MARK, WORSE_MARK = "▲", "▼"
"""``▲`` / ``▼``: significantly better / worse than the best non-oracle method of the column."""
ARMS_MEAN = "arms"
"""The derived variable of a per-arm score: the mean over arm1, arm2 (:func:`derived_rows`)."""
AXIS_SCORES = ("crps", "interval95")
"""Per-coordinate proper scores, averaged over x1..z2 into ``xyz`` by :func:`derived_rows`."""
ARM_SCORES = ("energy", "coverage95")
"""Per-arm scores (variables arm1, arm2), averaged into ``arms`` by :func:`derived_rows`."""


def mark_cells(cells: list[dict]) -> list[dict]:
    """Set each cell's ``mark``: ``▲`` / ``▼`` when significantly better / worse than its column's best.

    A cell is marked when its Wilcoxon p against the best non-oracle method of
    its column (``p_vs_best`` of :func:`benchmarks.report.stats.summarize`) is below
    :data:`P_THRESHOLD`. The direction is the test's, in the metric's sense
    (:func:`benchmarks.report.stats.better`): the sign of the signed-rank sum of its
    per-fold differences from the best (``folds``, as
    :func:`benchmarks.report.cells.summarize_run` gives them), or of the difference of the means for cells without per-fold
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
        elif (COORDINATE if kind == AXIS_MEAN else ARM).fullmatch(var):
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


def variable_mean(cells: list[dict]) -> dict:
    """The mean over variables of a group of cells: mean, band edges and per-fold values each averaged.

    What a method without the ``xyz`` cell (targets not named x1..z2) gets as its
    headline (:func:`benchmarks.report.figures.selection.headline_mae`). A fold
    enters the per-fold mean only when every cell of the group has it.

    Parameters
    ----------
    cells : list of dict
        Cells of one method, task, metric and horizon, one per variable.

    Returns
    -------
    dict
        ``mean``, ``ci_low``, ``ci_high`` and ``folds`` (``{fold: value}``, in
        fold order).
    """
    folds = set.intersection(*(set(c.get("folds") or {}) for c in cells))
    return {**{k: float(np.mean([c[k] for c in cells])) for k in ("mean", "ci_low", "ci_high")},
            "folds": {f: float(np.mean([c["folds"][f] for c in cells])) for f in sorted(folds)}}
