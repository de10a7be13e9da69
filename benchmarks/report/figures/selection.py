"""Which methods a figure draws, and how: method families, their styles, the default selection.

Pure data: no matplotlib (a colour is an RGB tuple or a hex string that matplotlib
reads), so the selection is computed and tested without a canvas.

By default fig4, fig5 and ``fig_per_user`` draw the best method of each family
(:func:`method_family`: reference, Kalman, Markov/HMM, daVinciNet, learned gru) at
1 s, never an oracle, plus ``hold`` (fig4) or ``prior`` and the oracles, when there
are at most two of them, else the best one (fig5) (:func:`default_selection`).
``--figure-methods NAME ...`` names them instead (:func:`figure_selection`). A family
has one colour, marker and (fig4) line style in every figure (:func:`family_styles`).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from ...results import is_oracle
from ..stats import AXIS_MEAN, variable_mean

if TYPE_CHECKING:
    from ..cells import RunCells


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


_NAMED = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}


def _rgb(colour: str) -> tuple:
    """``#rrggbb``, ``white`` or ``black`` as RGB in [0, 1], as :func:`matplotlib.colors.to_rgb` reads them."""
    if colour in _NAMED:
        return _NAMED[colour]
    return tuple(int(colour[i:i + 2], 16) / 255 for i in (1, 3, 5))


def _mix(colour: str, towards: str, amount: float) -> tuple:
    a, b = np.array(_rgb(colour)), np.array(_rgb(towards))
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


def legend_label(method: str, style: dict) -> str:
    """``method (family, oracle)``: a method's name in a legend, with its family's label and whether it is an oracle.

    Parameters
    ----------
    method : str
    style : dict
        Its :func:`family_styles` entry.
    """
    tags = [t for t in (style["family"], "oracle" if style["oracle"] else None) if t]
    return f"{method} ({', '.join(tags)})" if tags else method


def at_seconds(cells, task: str, metric: str, variable: str, seconds: float = SELECT_S) -> dict:
    """``{method: cell}`` of each method's scored horizon closest to ``seconds`` (ties: the shorter).

    Parameters
    ----------
    cells : list of dict
    task, metric, variable : str
        The cells looked at.
    seconds : float, default 1.0
    """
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
    values each the mean over the variables (:func:`benchmarks.report.stats.variable_mean`).

    Parameters
    ----------
    cells : list of dict
    seconds : float, default 1.0
    """
    out = at_seconds(cells, TRAJECTORY, "mae", AXIS_MEAN, seconds)
    rest: dict = {}
    for c in cells:
        if c["task"] == TRAJECTORY and c["metric"] == "mae" and c["method"] not in out:
            rest.setdefault(c["method"], {}).setdefault(float(c["horizon_s"]), []).append(c)
    for m, by_s in rest.items():
        s = min(by_s, key=lambda v: (abs(v - seconds), v))
        out[m] = {"method": m, "task": TRAJECTORY, "metric": "mae", "variable": AXIS_MEAN, "horizon_s": s,
                  **variable_mean(by_s[s])}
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


def tasks_of(cells) -> dict:
    """``{task: {method, ...}}``: the methods with cells of each task (trajectory, state, estimate at least)."""
    out: dict = {TRAJECTORY: set(), STATE: set(), ESTIMATE: set()}
    for c in cells:
        out.setdefault(c["task"], set()).add(c["method"])
    return out


def default_selection(run: RunCells) -> dict:
    """``{task: [method, ...]}``: the methods fig4 (trajectory) and fig5 (state, estimate) draw by default.

    Trajectory: the best method of each family (:func:`method_family`) by its mean
    MAE over x1..z2 at 1 s (:func:`headline_mae`), plus ``hold``. State: the best of
    each family by accuracy at 1 s, plus ``prior`` and the oracles (every one when
    the run has at most :data:`MAX_DEFAULT_ORACLES`, else the most accurate). Estimate
    (recognition at 0 s): the best of each family by accuracy. An oracle is never a
    family's best. In table order.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    """
    cells, manifest, methods = run
    has = tasks_of(cells)
    mae = {m: c["mean"] for m, c in headline_mae(cells).items()}
    traj = _best_per_family(mae, manifest, methods, lower=True) | ({"hold"} & has[TRAJECTORY])
    acc = {m: c["mean"] for m, c in at_seconds(cells, STATE, "accuracy", "state").items()}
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


def figure_selection(run: RunCells, names=None) -> dict:
    """``{task: [method, ...]}`` drawn by fig4, fig5 and ``fig_per_user``.

    Parameters
    ----------
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    names : list of str, optional
        The methods to draw (``--figure-methods``), in legend order; each figure
        draws those of them it has data for. None: :func:`default_selection`.
    """
    cells, manifest, methods = run
    if names is None:
        return default_selection(run)
    has = tasks_of(cells)
    return {task: [m for m in dict.fromkeys(names) if m in has[task]] for task in (TRAJECTORY, STATE, ESTIMATE)}
