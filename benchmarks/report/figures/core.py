"""The report's figures (matplotlib, Agg canvas: no display needed), as PNG and PDF.

- ``fig4_mae_vs_horizon``: trajectory MAE vs horizon per method: first the headline,
  the mean over x1..z2, then one panel per arm and variable (x, y, z, d), one y-scale
  per row; band = bootstrap 95 % CI over users (the paper's Fig. 4);
- ``fig5_accuracy_vs_horizon``: state accuracy and macro-F1 vs horizon, estimators'
  current-frame recognition at 0 s (Fig. 5);
- ``fig_per_user``: each held-out user's MAE (mean over x1..z2) and state accuracy
  at 1 s, per method: the spread across surgeons behind the means;
- ``fig6_state_strip``: predicted vs true state sequences of a sample test trial,
  1 s ahead (Fig. 6), the states named by the dataset's vocabulary
  (:func:`state_vocabulary`);
- ``fig_trajectory_sample``: the forecast paths of a sample window with the 95 %
  ellipses (x-y) and bands (z) of the methods that give a covariance (the Kalman
  filters);
- the calibration figures of :mod:`benchmarks.report.figures.calibration` (coverage against
  level and horizon, the state reliability diagram, a conformal band beside the
  method's own).

The samples come from ``samples/<method>/<fold>.npz``, written by each job for the
first trial of its held-out user; the figures use the run's first fold.

Which methods fig4, fig5 and ``fig_per_user`` draw (:func:`figure_selection`): by
default the best method of each family (:func:`method_family`: reference, Kalman,
Markov/HMM, daVinciNet, learned gru) at 1 s, never an oracle, plus ``hold`` (fig4) or
``prior`` and the oracles, when there are at most two of them, else the best one
(fig5). ``dvbench run`` / ``dvbench report --figure-methods NAME ...`` (or
:func:`figure_methods`) names them instead; the named ones are then also the rows of
fig6 and the paths of ``fig_trajectory_sample``. A family has one colour, marker and
(fig4) line style in every figure; oracles are dashed in fig5.
"""

from __future__ import annotations

import contextlib
import contextvars
import io
import re
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Patch

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from . import calibration as calib
from ..paper import features_of
from .plotting import colours as _colours
from .plotting import legend_below as _legend_below
from ...results import atomic_write_bytes, is_oracle, sample_path
from ..stats import AXIS_MEAN

_CHI2_2D_95 = 5.991464547107979  # chi-square quantile, 2 dof, 0.95
ELLIPSE_STEPS_S = (0.5, 1.0, 2.0)


def _save(fig: Figure, out: Path, stem: str) -> list[Path]:
    FigureCanvasAgg(fig)
    paths = []
    for ext, kw in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, **kw)
        path = out / "figures" / f"{stem}.{ext}"
        atomic_write_bytes(path, buf.getvalue())
        paths.append(path)
    return paths


def _curves(cells, task, metric, variable):
    """``{method: (seconds, mean, low, high)}`` sorted by horizon."""
    out = {}
    for c in cells:
        if c["task"] == task and c["metric"] == metric and c["variable"] == variable:
            out.setdefault(c["method"], []).append((c["horizon_s"], c["mean"], c["ci_low"], c["ci_high"]))
    return {m: tuple(np.array(v) for v in zip(*sorted(pts))) for m, pts in out.items()}


# ------------------------------------------------------------------ method families, styles, the selection
FAMILIES = {
    "reference": ("reference", "#4d4d4d", (0, (1, 1.3)), "s"),
    "kalman": ("Kalman", "#1f77b4", (0, (5, 1.8)), "o"),
    "markov": ("Markov/HMM", "#2ca02c", (0, (6, 1.8, 1.2, 1.8)), "^"),
    "davincinet": ("daVinciNet", "#d62728", "-", "D"),
    "gru": ("learned gru", "#9467bd", (0, (3, 1.2, 1, 1.2, 1, 1.2)), "v"),
}
"""``{family: (label, colour, fig4 line style, marker)}``, in the figures' legend order."""
_OTHER_COLOURS = ("#8c564b", "#e377c2", "#17becf", "#bcbd22", "#ff7f0e")
_OTHER_MARKERS = ("P", "X", "*", "h", "p")
_FACTORY_FAMILIES = (("dvbase.reference.", "reference"), ("dvbase.kalman.", "kalman"),
                     ("dvbase.markov.", "markov"), ("davincinet.gru.", "gru"), ("davincinet.recognizer.", "gru"),
                     ("davincinet.", "davincinet"))
_NAME_FAMILIES = {"hold": "reference", "prior": "reference", "persist": "reference", "kf": "kalman",
                  "markov": "markov", "semi": "markov", "hmm": "markov", "hsmm": "markov", "gru": "gru", "rnn": "gru",
                  "davincinet": "davincinet", "fusion": "davincinet"}
_WRAPPER = re.compile(r"[A-Za-z_][\w-]*\((.+)\)")  # conformal(kf-singer), temperature(hsmm)
MAX_DEFAULT_ORACLES = 2
"""fig5 draws every oracle by default when the run has at most this many, else the best one."""
SELECT_S = 1.0
"""The horizon (s) at which the default selection ranks the methods, and of ``fig_per_user``."""


def method_family(manifest: dict, method: str) -> str:
    """The family of ``method``: ``reference``, ``kalman``, ``markov``, ``davincinet``, ``gru``, else its own name.

    From the module of its factory (``method_info[method]["factory"]`` of the
    manifest, e.g. ``dvbase.kalman.predictors.KalmanPredictor``), else from its name
    (``kf-*``, ``hmm``, ``gru-kf``, ...); a wrapper (``conformal(kf-singer)``) is of its
    inner method's family. A method of none of them (an external submission, a new
    family) is a family of its own.

    Parameters
    ----------
    manifest : dict
    method : str
    """
    inner = _WRAPPER.fullmatch(method)
    if inner:
        return method_family(manifest, inner.group(1))
    factory = str(manifest.get("method_info", {}).get(method, {}).get("factory") or "")
    for prefix, family in _FACTORY_FAMILIES:
        if factory.startswith(prefix):
            return family
    return _NAME_FAMILIES.get(method.split("-")[0].lower(), method)


def _mix(colour, towards: str, amount: float):
    from matplotlib.colors import to_rgb

    a, b = np.array(to_rgb(colour)), np.array(to_rgb(towards))
    return tuple((1 - amount) * a + amount * b)


_SHADES = ((None, 0.0), ("white", 0.45), ("black", 0.35), ("white", 0.7), ("black", 0.6))


def family_styles(manifest: dict, methods) -> dict:
    """``{method: style}``: the family's colour (a shade of it for a second member), marker and line style.

    A style has ``color``, ``marker``, ``mfc`` (marker face: hollow for every second
    member of a family), ``linestyle`` (the family's, for fig4), ``family`` (its
    label, None for a method of no known family) and ``oracle``.

    Parameters
    ----------
    manifest : dict
    methods : list of str
        The methods drawn, in legend order.
    """
    out, members, others = {}, {}, {}
    for m in methods:
        fam = method_family(manifest, m)
        k = members[fam] = members.get(fam, -1) + 1
        if fam in FAMILIES:
            label, colour, ls, marker = FAMILIES[fam]
        else:
            j = others.setdefault(fam, len(others))
            label, colour, ls, marker = None, _OTHER_COLOURS[j % len(_OTHER_COLOURS)], (0, (8, 2.5)), \
                _OTHER_MARKERS[j % len(_OTHER_MARKERS)]
        towards, amount = _SHADES[k % len(_SHADES)]
        c = colour if towards is None else _mix(colour, towards, amount)
        out[m] = {"color": c, "marker": marker, "mfc": c if k % 2 == 0 else "white", "linestyle": ls,
                  "family": label, "oracle": is_oracle(manifest, m)}
    return out


def _label(method: str, style: dict) -> str:
    tags = [t for t in (style["family"], "oracle" if style["oracle"] else None) if t]
    return f"{method} ({', '.join(tags)})" if tags else method


def _at_seconds(cells, task, metric, variable, seconds: float = SELECT_S) -> dict:
    """``{method: cell}`` of each method's scored horizon closest to ``seconds`` (ties: the shorter)."""
    out = {}
    for c in cells:
        if c["task"] == task and c["metric"] == metric and c["variable"] == variable:
            key = (abs(float(c["horizon_s"]) - seconds), float(c["horizon_s"]))
            if c["method"] not in out or key < out[c["method"]][0]:
                out[c["method"]] = (key, c)
    return {m: c for m, (_, c) in out.items()}


def headline_mae(cells, seconds: float = SELECT_S) -> dict:
    """``{method: cell}``: the MAE cell of the mean over x1..z2 (``xyz``) at the horizon closest to ``seconds``.

    A method without the ``xyz`` mean (targets not named x1..z2) gets a cell
    averaged over its MAE variables at that horizon: mean, band edges and per-fold
    values each the mean over the variables.

    Parameters
    ----------
    cells : list of dict
    seconds : float, default 1.0
    """
    out = _at_seconds(cells, TRAJECTORY, "mae", AXIS_MEAN, seconds)
    rest: dict = {}
    for c in cells:
        if c["task"] == TRAJECTORY and c["metric"] == "mae" and c["method"] not in out:
            rest.setdefault(c["method"], {}).setdefault(float(c["horizon_s"]), []).append(c)
    for m, by_s in rest.items():
        s = min(by_s, key=lambda v: (abs(v - seconds), v))
        group = by_s[s]
        folds = set.intersection(*(set(c.get("folds") or {}) for c in group))
        out[m] = {"method": m, "task": TRAJECTORY, "metric": "mae", "variable": AXIS_MEAN, "horizon_s": s,
                  **{k: float(np.mean([c[k] for c in group])) for k in ("mean", "ci_low", "ci_high")},
                  "folds": {f: float(np.mean([c["folds"][f] for c in group])) for f in sorted(folds)}}
    return out


def _best_per_family(values: dict, manifest, methods, lower: bool) -> set:
    """The method of each family with the best value; oracles never; ties: a plain method, then table order."""
    best: dict = {}
    for rank, m in enumerate(methods):
        v = values.get(m)
        if v is None or not np.isfinite(v) or is_oracle(manifest, m):
            continue
        key = ((1.0 if lower else -1.0) * v, _WRAPPER.fullmatch(m) is not None, rank)
        fam = method_family(manifest, m)
        if fam not in best or key < best[fam][0]:
            best[fam] = (key, m)
    return {m for _, m in best.values()}


def _tasks_of(cells) -> dict:
    out: dict = {TRAJECTORY: set(), STATE: set(), ESTIMATE: set()}
    for c in cells:
        out.setdefault(c["task"], set()).add(c["method"])
    return out


def default_selection(cells, manifest: dict, methods) -> dict:
    """``{task: [method, ...]}``: the methods fig4 (trajectory) and fig5 (state, estimate) draw by default.

    Trajectory: the best method of each family (:func:`method_family`) by its mean
    MAE over x1..z2 at 1 s (:func:`headline_mae`), plus ``hold``. State: the best of
    each family by accuracy at 1 s, plus ``prior`` and the oracles (every one when
    the run has at most :data:`MAX_DEFAULT_ORACLES`, else the most accurate). Estimate
    (recognition at 0 s): the best of each family by accuracy. An oracle is never a
    family's best. In table order.

    Parameters
    ----------
    cells : list of dict
    manifest : dict
    methods : list of str
        Methods in table order.
    """
    has = _tasks_of(cells)
    mae = {m: c["mean"] for m, c in headline_mae(cells).items()}
    traj = _best_per_family(mae, manifest, methods, lower=True) | ({"hold"} & has[TRAJECTORY])
    acc = {m: c["mean"] for m, c in _at_seconds(cells, STATE, "accuracy", "state").items()}
    state = _best_per_family(acc, manifest, methods, lower=False) | ({"prior"} & has[STATE])
    oracles = [m for m in methods if m in has[STATE] and is_oracle(manifest, m)]
    if len(oracles) > MAX_DEFAULT_ORACLES:
        oracles = [max(oracles, key=lambda m: (acc.get(m, -np.inf), -oracles.index(m)))]
    state |= set(oracles)
    est_acc = {}
    for c in cells:
        if c["task"] == ESTIMATE and c["metric"] == "accuracy":
            est_acc.setdefault(c["method"], c["mean"])
    est = _best_per_family(est_acc, manifest, methods, lower=False)
    return {TRAJECTORY: [m for m in methods if m in traj], STATE: [m for m in methods if m in state],
            ESTIMATE: [m for m in methods if m in est]}


_FIGURE_METHODS: contextvars.ContextVar = contextvars.ContextVar("figure_methods", default=None)


@contextlib.contextmanager
def figure_methods(names):
    """Within the block, :func:`write_figures` draws ``names`` (``--figure-methods``) unless given its own.

    It reaches the figures that ``dvbench run`` and ``dvbench report`` write through
    :func:`benchmarks.report.core.write_report`. None: the default selection.

    Parameters
    ----------
    names : list of str or None
    """
    token = _FIGURE_METHODS.set(None if names is None else tuple(names))
    try:
        yield
    finally:
        _FIGURE_METHODS.reset(token)


def figure_selection(cells, manifest: dict, methods, names=None) -> dict:
    """``{task: [method, ...]}`` drawn by fig4, fig5 and ``fig_per_user``.

    Parameters
    ----------
    cells : list of dict
    manifest : dict
    methods : list of str
        Methods in table order.
    names : list of str, optional
        The methods to draw (``--figure-methods``), in legend order; each figure
        draws those of them it has data for. None: those of :func:`figure_methods`,
        else :func:`default_selection`.
    """
    names = _FIGURE_METHODS.get() if names is None else names
    if names is None:
        return default_selection(cells, manifest, methods)
    has = _tasks_of(cells)
    return {task: [m for m in dict.fromkeys(names) if m in has[task]] for task in (TRAJECTORY, STATE, ESTIMATE)}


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
        ax.plot(s, scale * mean, color=st["color"], label=_label(m, st), lw=lw, linestyle=ls,
                marker=st["marker"], ms=4.5, markerfacecolor=st["mfc"], markeredgecolor=st["color"],
                markevery=_markevery(s))
        ok = np.isfinite(lo) & np.isfinite(hi)
        if ok.any():
            ax.fill_between(s[ok], scale * lo[ok], scale * hi[ok], color=st["color"], alpha=band, lw=0)
            for edge in (lo, hi):  # thin edges: a band stays traceable where the bands overlap
                ax.plot(s[ok], scale * edge[ok], color=st["color"], lw=0.6, alpha=0.55, linestyle=ls)


_QUOTED_MARKERS = ("o", "s", "^", "D", "v")  # one hollow marker per quoted row


def _quoted_mae(quoted) -> dict:
    """``{paper method: {variable: (seconds, value)}}`` of the quoted MAE, with ``xyz``: the mean of x1..z2."""
    by_method: dict = {}
    for r in quoted:
        if r["task"] == TRAJECTORY and r["metric"] == "mae":
            by_method.setdefault(r["method"], {})[r["variable"]] = (r["horizon_s"], r["value"])
    for values in by_method.values():
        axes = [v for k, v in values.items() if re.fullmatch(r"[xyz]\d+", k)]
        if len(axes) == 6 and len({s for s, _ in axes}) == 1:  # both arms' x, y, z at one horizon
            values[AXIS_MEAN] = (axes[0][0], float(np.mean([v for _, v in axes])))
    return by_method


def _plot_quoted(ax, quoted, variable):
    """The quoted MAE of ``variable`` as hollow markers, one shape per quoted method."""
    for k, (m, values) in enumerate(_quoted_mae(quoted).items()):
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


def fig_mae(cells, manifest, methods, quoted=(), shown=None) -> Figure | None:
    """MAE vs horizon: first the mean over x1..z2, then rows = arms, columns = x, y, z, d.

    One y-scale per row of panels; a line style, colour and marker per family
    (:func:`family_styles`); band: the bootstrap 95 % CI over users.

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
        The paper's rows (:func:`benchmarks.report.paper.quoted_for`): their MAE at 1 s
        as hollow black markers labelled "paper (quoted)", one shape per row
        (in the first panel the mean of their x1..z2).
    shown : list of str, optional
        The methods to draw (default: :func:`figure_selection`'s trajectory ones).
    """
    found = {c["variable"] for c in cells if c["task"] == TRAJECTORY and c["metric"] == "mae"}
    arms = sorted({int(m.group(1)) for v in found if (m := re.fullmatch(r"[xyzd](\d+)", v))})
    grid = [[f"{a}{k}" for a in "xyzd" if f"{a}{k}" in found] for k in arms]
    if not grid:
        names = sorted(found - {AXIS_MEAN})
        grid = [names] if names else []
    if not grid:
        return None
    given = shown is not None or _FIGURE_METHODS.get() is not None
    if shown is None:
        shown = figure_selection(cells, manifest, methods)[TRAJECTORY]
    has = _tasks_of(cells)[TRAJECTORY]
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
            _plot_curves(ax, _curves(cells, TRAJECTORY, "mae", row[j]), shown, styles)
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
        _plot_curves(ax, _curves(cells, TRAJECTORY, "mae", AXIS_MEAN), shown, styles, lw=2.0, band=0.18)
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
        _legend_below(fig, *_handles(flat), ncol=4)
    return fig


def fig_accuracy(cells, manifest, methods, shown=None) -> Figure | None:
    """State accuracy and macro-F1 vs horizon; estimators at 0 s.

    A colour and marker per family (:func:`family_styles`), oracles dashed.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.report.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    shown : list of str, optional
        The methods to draw (default: :func:`figure_selection`'s state and
        estimate ones).
    """
    given = shown is not None or _FIGURE_METHODS.get() is not None
    if shown is None:
        sel = figure_selection(cells, manifest, methods)
        shown = sel[STATE] + sel[ESTIMATE]
    shown = list(dict.fromkeys(shown))  # a forecaster that also recognises (rnn-filter) is selected twice
    has = _tasks_of(cells)
    state = [m for m in shown if m in has[STATE]]
    est = [m for m in shown if m in has[ESTIMATE]]
    if not state and not est:
        return None
    styles = family_styles(manifest, state + [m for m in est if m not in state])
    fig = Figure(figsize=(10, 4.2))
    axes = fig.subplots(1, 2)
    for ax, metric, label in ((axes[0], "accuracy", "accuracy (%)"), (axes[1], "macro_f1", "macro-F1 (%)")):
        _plot_curves(ax, _curves(cells, STATE, metric, "state"), state, styles, scale=100.0, dashed_oracles=True)
        for k, m in enumerate(est):
            pts = [c for c in cells if c["method"] == m and c["task"] == ESTIMATE and c["metric"] == metric]
            if pts:
                c, st = pts[0], styles[m]
                err = [[100 * (c["mean"] - c["ci_low"])], [100 * (c["ci_high"] - c["mean"])]] \
                    if np.isfinite(c["ci_low"]) else None
                x = 0.03 * (k - (len(est) - 1) / 2)  # side by side at 0 s
                ax.errorbar([x], [100 * c["mean"]], yerr=err, fmt=st["marker"], color=st["color"], ms=7,
                            markerfacecolor=st["mfc"], capsize=3, label=f"{_label(m, st)}, recognition at 0 s")
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(label)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    dashed = "; dashed: oracle" if any(styles[m]["oracle"] for m in state) else ""
    fig.suptitle(f"State prediction vs horizon ({manifest.get('dataset', {}).get('name', '')}, mean over "
                 f"LOUO folds, band: 95 % CI over users{dashed})\n"
                 f"{_selection_note(given, state, ['prior'] + [m for m in state if is_oracle(manifest, m)])}",
                 fontsize=10)
    _legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=3)
    return fig


def fig_per_user(cells, manifest, methods, shown=None) -> Figure | None:
    """Each held-out user's MAE (mean over x1..z2) and state accuracy at 1 s, per method.

    One x position per LOUO fold (held-out user), a dot per user and method and a
    line per method joining its users: how far the surgeons spread around the
    means of the tables. From the cells' per-fold values (``folds``, the mean over
    seeds of :func:`benchmarks.report.core.summarize_run`).

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries with their ``folds``.
    manifest : dict
    methods : list of str
        Methods in table order.
    shown : list of str, optional
        The methods to draw, each in the panels of its tasks (default: fig4's in
        the MAE panel, fig5's in the accuracy one, :func:`figure_selection`).

    Returns
    -------
    Figure or None
        None when no cell has per-fold values.
    """
    sel = figure_selection(cells, manifest, methods) if shown is None else {TRAJECTORY: shown, STATE: shown}
    has = _tasks_of(cells)
    panels = []
    mae = headline_mae(cells)
    traj = [m for m in sel[TRAJECTORY] if m in has[TRAJECTORY] and (mae.get(m) or {}).get("folds")]
    if traj:
        s = float(mae[traj[0]]["horizon_s"])
        panels.append((traj, {m: mae[m]["folds"] for m in traj}, 1.0, f"MAE at {s:g} s, mean over x1..z2 (mm)",
                       "trajectory", False))
    acc = _at_seconds(cells, STATE, "accuracy", "state")
    state = [m for m in sel[STATE] if m in has[STATE] and (acc.get(m) or {}).get("folds")]
    if state:
        s = float(acc[state[0]]["horizon_s"])
        panels.append((state, {m: acc[m]["folds"] for m in state}, 100.0, f"state accuracy at {s:g} s (%)",
                       "state", True))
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
                    markerfacecolor=st["mfc"], markeredgecolor=st["color"], label=_label(m, st))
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


def load_samples(out: Path, manifest: dict, methods) -> tuple[str | None, dict]:
    """``(fold, {method: arrays})`` of the run's first fold that has samples.

    A method trained once per seed (``--seeds``) shows its first seed's sample.

    Parameters
    ----------
    out : Path
        The results folder.
    manifest : dict
    methods : list of str
    """
    for fold in manifest.get("folds", []):
        found = {}
        for m in methods:
            path = sample_path(out, manifest, m, fold)
            if path.exists():
                with np.load(path, allow_pickle=False) as z:
                    found[m] = {k: z[k] for k in z.files}
        if found:
            return fold, found
    return None, {}


JIGSAWS_GESTURES = {
    "G1": "reaching for needle with right hand",
    "G2": "positioning needle",
    "G3": "pushing needle through tissue",
    "G4": "transferring needle from left to right",
    "G5": "moving to center with needle in grip",
    "G6": "pulling suture with left hand",
    "G7": "pulling suture with right hand",
    "G8": "orienting needle",
    "G9": "using right hand to help tighten suture",
    "G10": "loosening more suture",
    "G11": "dropping suture at end and moving to end points",
    "G12": "reaching for needle with left hand",
    "G13": "making C loop around right hand",
    "G14": "reaching for suture with right hand",
    "G15": "pulling suture with both hands",
}
"""The JIGSAWS gesture vocabulary (Gao et al. 2014, Table 1 and the release's readme)."""
_VOCABULARY_LINE = re.compile(r"\s*(G\d+)\s*[:=.\-\u2013\t ]\s*([A-Za-z].*?)\s*")
_README_NAMES = ("readme.txt", "README.txt", "README.md", "readme.md", "gestures.txt", "vocabulary.txt")


def _read_vocabulary(folder: Path) -> dict:
    """``{Gk: description}`` from the first readme of ``folder`` (or its parent) that lists gestures."""
    for where in (folder, folder.parent):
        for name in _README_NAMES:
            path = where / name
            if not path.is_file():
                continue
            found = {}
            for line in path.read_text(errors="replace").splitlines():
                m = _VOCABULARY_LINE.fullmatch(line)
                if m and not re.match(r"G\d+\b", m.group(2)):
                    found.setdefault(m.group(1), m.group(2))
            if found:
                return found
    return {}


def state_vocabulary(manifest: dict) -> dict:
    """``{state name: description}`` of the run's dataset, as far as it is known.

    The synthetic dataset's :data:`dvbase.data.synthetic.STATE_DESCRIPTIONS`; for a
    JIGSAWS copy (``jigsaws:PATH``) the gesture lines (``G1 reaching for ...`` or
    ``G1: ...``) of a readme in its folder or the folder above (``dvbench data synth``
    writes them; the full JIGSAWS release has them), else the JIGSAWS vocabulary
    :data:`JIGSAWS_GESTURES`; otherwise none.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json`` (its ``dataset``: ``spec``, ``state_names``).
    """
    ds = manifest.get("dataset", {})
    names = [str(n) for n in ds.get("state_names", [])]
    spec = str(ds.get("spec") or "")
    vocabulary: dict = {}
    if spec == "synthetic":
        from dvbase.data.synthetic import STATE_DESCRIPTIONS

        vocabulary = dict(STATE_DESCRIPTIONS)
    elif spec.startswith("jigsaws:") or ds.get("name", "").startswith("jigsaws"):
        kind, _, path = spec.partition(":")
        if kind == "jigsaws" and path:
            try:
                vocabulary = _read_vocabulary(Path(path).expanduser())
            except OSError:
                vocabulary = {}
        if not vocabulary and all(re.fullmatch(r"G\d+", n) for n in names):
            vocabulary = dict(JIGSAWS_GESTURES)
    return {n: vocabulary[n] for n in names if n in vocabulary}


def fig_state_strip(samples: dict, fold: str, manifest, methods) -> Figure | None:
    """Rows: the true states, then each method's states predicted 1 s ahead (or recognised).

    The legend names the states by the dataset's vocabulary (:func:`state_vocabulary`,
    e.g. "G1 reaching for needle with right hand") and says what white is: the
    rows with no forecast yet (the first ``t_obs`` rows and the steps ahead; the
    time axis starts at the trial's start) and unlabeled frames.

    Parameters
    ----------
    samples : dict of str to dict
        Per method, the arrays of :func:`benchmarks.run.jobs.prediction_sample`.
    fold : str
        The held-out user the samples come from.
    manifest : dict
    methods : list of str
    """
    rows = []
    truth = {}
    for m in methods:
        s = samples.get(m, {})
        if "state_pred" in s:
            rows.append((f"{m} ({float(s['state_step']) / float(s['rate_hz']):g} s ahead)", s["state_t"],
                         s["state_pred"]))
            truth.update(zip(s["state_t"].tolist(), s["state_true"].tolist()))
        if "estimate_pred" in s:
            rows.append((f"{m} (recognition)", s["estimate_t"], s["estimate_pred"]))
            truth.update(zip(s["estimate_t"].tolist(), s["estimate_true"].tolist()))
    if not rows:
        return None
    names = [str(n) for n in manifest.get("dataset", {}).get("state_names", [])]
    K = max(len(names), 1 + max(int(np.max(r[2])) for r in rows), 1 + max(truth.values(), default=0))
    names += [str(k) for k in range(len(names), K)]
    vocabulary = state_vocabulary(manifest)
    t_all = np.array(sorted(truth))
    t1 = int(t_all.max())
    rate = float(next(iter(samples.values()))["rate_hz"])
    strips = [("truth", t_all, np.array([truth[t] for t in t_all]))] + rows
    img = np.full((len(strips), t1 + 1), np.nan)  # from the trial's first row: before any forecast, white
    for i, (_, t, lab) in enumerate(strips):
        lab = np.asarray(lab, dtype=float)
        lab[lab < 0] = np.nan  # unlabeled
        img[i, np.asarray(t)] = lab
    from matplotlib import colormaps

    colours = list(colormaps["tab10" if K <= 10 else "tab20"].colors)[:K]  # one hue per state
    cmap = ListedColormap(colours).with_extremes(bad="white")
    fig = Figure(figsize=(11, 0.45 * len(strips) + 1.8))
    ax = fig.subplots()
    ax.imshow(np.ma.masked_invalid(img), aspect="auto", interpolation="nearest", cmap=cmap,
              norm=BoundaryNorm(np.arange(K + 1) - 0.5, K),
              extent=(0.0, (t1 + 1) / rate, len(strips) - 0.5, -0.5))
    ax.set_yticks(range(len(strips)), [s[0] for s in strips], fontsize=8)
    ax.set_xlabel("time in trial (s)")
    trial = str(next(iter(samples.values()))["trial_id"])
    ax.set_title(f"Predicted vs true states, trial {trial} (held-out user {fold})", fontsize=10)
    present = sorted({int(v) for v in np.unique(img[np.isfinite(img)])})
    labels = [f"{names[k]} {vocabulary[names[k]]}" if names[k] in vocabulary else names[k] for k in present]
    handles = [Patch(color=colours[k]) for k in present]
    first = min(int(np.min(t)) for _, t, _ in rows)
    ends_early = any(int(np.max(t)) < t1 for _, t, _ in rows)  # a recognition row: no window past the last
    gaps = []
    if first > 0 or any(np.isnan(img[i]).any() for i in range(1, len(strips))):
        parts = [f"the first {first / rate:g} s"] * (first > 0) + ["after the last window"] * ends_early
        gaps.append(("no forecast" if ends_early else "no forecast yet") + (f" ({'; '.join(parts)})" if parts else ""))
    truth_row = img[0, int(t_all.min()):]
    if np.isnan(truth_row).any():
        gaps.append("unlabeled frame")
    if gaps:
        handles.append(Patch(facecolor="white", edgecolor="0.4", lw=0.8))
        labels.append("white: " + " / ".join(gaps))
    ax.set_xlim(0.0, (t1 + 1) / rate)
    _legend_below(fig, handles, labels, ncol=3 if vocabulary else 11)
    return fig


_STEP_STYLES = ("-", "--", ":")  # ellipses at 0.5, 1 and 2 s


def _ellipse(ax, mean, cov, colour, linestyle="-"):
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
    w, h = 2 * np.sqrt(_CHI2_2D_95 * vals[-1]), 2 * np.sqrt(_CHI2_2D_95 * vals[0])
    ax.add_patch(Ellipse(mean, w, h, angle=angle, fill=False, color=colour, lw=1.0, alpha=0.85,
                         linestyle=linestyle))


def fig_trajectory(samples: dict, fold: str, manifest, methods) -> Figure | None:
    """Per arm: the x-y path with 95 % ellipses, and z over time with 95 % bands.

    Parameters
    ----------
    samples : dict of str to dict
        Per method, the arrays of :func:`benchmarks.run.jobs.prediction_sample`.
    fold : str
        The held-out user the samples come from.
    manifest : dict
    methods : list of str
    """
    traj = [m for m in methods if "traj_mean" in samples.get(m, {})]
    if not traj:
        return None
    ref = samples[traj[0]]
    traj = [m for m in traj if int(samples[m]["traj_t"]) == int(ref["traj_t"])]
    names = [str(n) for n in ref["target_names"]]
    arms = sorted({int(m.group(1)) for n in names if (m := re.fullmatch(r"[xyz](\d+)", n))})
    cols = [[names.index(f"{a}{k}") for a in "xyz"] for k in arms
            if all(f"{a}{k}" in names for a in "xyz")]
    if not cols:
        return None
    rate = float(ref["rate_hz"])
    obs, true = ref["traj_observed"], ref["traj_true"]
    H = true.shape[0]
    t_obs = np.arange(-obs.shape[0] + 1, 1) / rate
    t_fut = np.arange(1, H + 1) / rate
    colours = dict(zip(traj, _colours(len(traj))))
    steps = sorted({min(H, max(1, int(round(s * rate)))) for s in ELLIPSE_STEPS_S})
    near = [h for h in range(1, H + 1) if h / rate <= 1.0] or [1]  # steps the view keeps whole
    fig = Figure(figsize=(11, 4.2 * len(cols) + 0.6))
    axes = fig.subplots(len(cols), 2, squeeze=False)
    for i, (ix, iy, iz) in enumerate(cols):
        ax, az = axes[i]
        # the view holds every path and the 95 % regions up to 1 s; longer ones may run off it
        pts = [obs[:, [ix, iy, iz]], true[:, [ix, iy, iz]]]
        for m in traj:
            mu = samples[m]["traj_mean"]
            pts.append(mu[:, [ix, iy, iz]])
            if "traj_cov" in samples[m]:
                hn = np.array(near) - 1
                half = np.sqrt(_CHI2_2D_95 * np.clip(samples[m]["traj_cov"][hn][:, [ix, iy], [ix, iy]], 0, None))
                hz = 1.96 * np.sqrt(np.clip(samples[m]["traj_cov"][hn, iz, iz], 0, None))
                pts += [mu[hn][:, [ix, iy, iz]] + np.c_[half, hz], mu[hn][:, [ix, iy, iz]] - np.c_[half, hz]]
        pts = np.concatenate(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.08 * np.maximum(hi - lo, 1.0)
        half = 0.5 * max(hi[0] - lo[0] + 2 * pad[0], hi[1] - lo[1] + 2 * pad[1])  # a square x-y window
        cx, cy = 0.5 * (lo[:2] + hi[:2])
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        az.set_ylim(lo[2] - pad[2], hi[2] + pad[2])
        ax.plot(obs[:, ix], obs[:, iy], color="0.6", lw=2, label="observed")
        ax.plot(np.r_[obs[-1, ix], true[:, ix]], np.r_[obs[-1, iy], true[:, iy]], color="k", lw=2,
                label="true future")
        az.plot(t_obs, obs[:, iz], color="0.6", lw=2)
        az.plot(np.r_[0, t_fut], np.r_[obs[-1, iz], true[:, iz]], color="k", lw=2)
        for m in traj:
            s, c = samples[m], colours[m]
            mu = s["traj_mean"]
            ax.plot(np.r_[obs[-1, ix], mu[:, ix]], np.r_[obs[-1, iy], mu[:, iy]], color=c, lw=1.4, label=m,
                    marker="o", ms=3.5, markevery=[h for h in steps])  # markers at the ellipse steps
            az.plot(np.r_[0, t_fut], np.r_[obs[-1, iz], mu[:, iz]], color=c, lw=1.4)
            if "traj_cov" in s:
                cov = s["traj_cov"]
                for h, ls in zip(steps, _STEP_STYLES):
                    _ellipse(ax, mu[h - 1, [ix, iy]], cov[h - 1][np.ix_([ix, iy], [ix, iy])], c, ls)
                sd = np.sqrt(np.clip(cov[:, iz, iz], 0, None))
                for sign in (-1, 1):  # band edges as lines: several methods' bands stay readable
                    az.plot(t_fut, mu[:, iz] + sign * 1.96 * sd, color=c, lw=0.9, linestyle="--", alpha=0.8)
        ax.set_xlabel(f"{names[ix]} (mm)")
        ax.set_ylabel(f"{names[iy]} (mm)")
        ax.set_aspect("equal", adjustable="box")
        styles = {"-": "solid", "--": "dashed", ":": "dotted"}
        ax.set_title(f"arm {arms[i]}: x-y path; 95 % ellipses at "
                     + ", ".join(f"{h / rate:g} s ({styles[ls]})" for h, ls in zip(steps, _STEP_STYLES)), fontsize=9)
        az.axvline(0, color="0.8", lw=0.8)
        az.set_xlabel("time from the last observation (s)")
        az.set_ylabel(f"{names[iz]} (mm)")
        az.set_title(f"arm {arms[i]}: {names[iz]} over time, 95 % band (dashed)", fontsize=9)
        for a in (ax, az):
            a.grid(alpha=0.3)
    fig.suptitle(f"Forecast paths, trial {str(ref['trial_id'])} (held-out user {fold}), window ending at "
                 f"{int(ref['traj_t']) / rate:.1f} s", fontsize=10)
    _legend_below(fig, *axes[0][0].get_legend_handles_labels(), ncol=6)
    return fig


def fig_training(manifest, methods) -> Figure | None:
    """Validation score against epoch of every learned job (the manifest's ``training`` records).

    One panel per learned method, one line per fold and seed (per ensemble member),
    epoch 0 being the untrained model where the method scored it (a net that starts
    as its base forecast); a dot marks the epoch kept. Each line is divided by its
    first value, since the validation users' scores differ in scale. It shows whether training
    generalises to the validation user (a best epoch after the first) or memorises
    the training users (lowest at the start, then rising).

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order.

    Returns
    -------
    Figure or None
        None when no job trained a net.
    """
    by_method: dict = {}
    for name, info in sorted(manifest.get("jobs", {}).items()):
        for k, h in enumerate((info or {}).get("training") or []):
            if h.get("valid_loss"):
                by_method.setdefault(name.split("/")[0], []).append((name, k, h))
    shown = [m for m in methods if m in by_method]
    if not shown:
        return None
    ncol = min(3, len(shown))
    nrow = -(-len(shown) // ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.0 * nrow + 0.4))
    for i, m in enumerate(shown):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        runs = by_method[m]
        folds = sorted({name.split("/")[1] for name, _, _ in runs})
        colours = dict(zip(folds, _colours(len(folds))))
        for name, k, h in runs:
            v = list(h["valid_loss"])
            epochs = list(range(1, len(v) + 1))
            if h.get("valid_loss0") is not None:
                v, epochs = [h["valid_loss0"]] + v, [0] + epochs
            v = [x / v[0] for x in v] if v[0] else v  # relative: validation users differ in scale
            c = colours[name.split("/")[1]]
            ax.plot(epochs, v, color=c, lw=1.0, alpha=0.8)
            best = int(h.get("best_epoch", 0))
            if best in epochs:
                ax.plot([best], [v[epochs.index(best)]], "o", color=c, ms=4)
        for f in folds:
            ax.plot([], [], color=colours[f], label=f"held out {f}")
        ax.set_title(f"{m} ({len(runs)} curves)", fontsize=9)
        ax.set_xlabel("epoch (0: untrained)")
        ax.set_ylabel("validation score / its first")
        ax.legend(fontsize=7, frameon=False)
        ax.grid(alpha=0.3)
    fig.suptitle("validation score per epoch (dot: the epoch kept)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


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
    for pair in calib.conformal_pairs(methods):
        if all("traj_mean" in samples.get(m, {}) for m in pair):
            fig = fig_trajectory(samples, fold, manifest, list(pair))
            if fig is not None:
                fig.suptitle(f"{pair[0]}: its own 95 % regions and those calibrated by {pair[1]} "
                             f"(held-out user {fold})", fontsize=10)
                return fig
    return None


_SELECTED_STEMS = ("fig4_mae_vs_horizon", "fig5_accuracy_vs_horizon", "fig_per_user", "fig6_state_strip",
                   "fig_trajectory_sample")
"""The figures whose methods ``--figure-methods`` chooses (an earlier report's copy goes when one draws none)."""


def write_figures(out, cells: list[dict], manifest: dict, methods: list[str], quoted=(),
                  figure_methods=None) -> list[Path]:
    """Write every figure the run has data for; returns the paths (PNG and PDF).

    Parameters
    ----------
    out : str or Path
        The results folder (figures go to ``out/figures``).
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.report.core.summarize_run` (the rows of
        ``per_horizon.csv``, with their per-fold values for ``fig_per_user``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict, optional
        The paper's rows, for :func:`fig_mae`.
    figure_methods : list of str, optional
        The methods fig4, fig5, ``fig_per_user``, fig6 and ``fig_trajectory_sample``
        draw (``--figure-methods``); default: those of :func:`figure_methods`, else
        :func:`default_selection` (fig6 and the sample paths: every method).
    """
    out = Path(out)
    if figure_methods is None:
        figure_methods = _FIGURE_METHODS.get()
    given = figure_methods is not None
    sel = figure_selection(cells, manifest, methods, figure_methods) if given else {}
    drawn = list(figure_methods) if given else methods
    fold, samples = load_samples(out, manifest, methods)
    # shown=None: the figure's default selection, which its title says
    made = [("fig4_mae_vs_horizon", fig_mae(cells, manifest, methods, quoted, shown=sel.get(TRAJECTORY))),
            ("fig5_accuracy_vs_horizon",
             fig_accuracy(cells, manifest, methods, shown=sel[STATE] + sel[ESTIMATE] if given else None)),
            ("fig_per_user", fig_per_user(cells, manifest, methods, shown=drawn if given else None)),
            ("fig_training_curves", fig_training(manifest, methods))]
    if samples:
        made += [("fig6_state_strip", fig_state_strip(samples, fold, manifest, drawn)),
                 ("fig_trajectory_sample", fig_trajectory(samples, fold, manifest, drawn))]
    made += [("fig_coverage_levels", calib.fig_coverage_levels(cells, manifest, methods)),
             ("fig_coverage_horizon", calib.fig_coverage_horizon(cells, manifest, methods)),
             ("fig_state_reliability", calib.fig_state_reliability(calib.reliability_counts(out, manifest, methods),
                                                                   manifest, methods))]
    if samples:
        made.append(("fig_conformal_sample", fig_conformal_sample(samples, fold, manifest, methods)))
    paths = []
    for stem, fig in made:
        if fig is not None:
            paths += _save(fig, out, stem)
        elif stem in _SELECTED_STEMS and figure_methods is not None:  # none of the named methods: no stale copy
            for ext in ("png", "pdf"):
                (out / "figures" / f"{stem}.{ext}").unlink(missing_ok=True)
    return paths
