"""Leakage diagnostics of a submission: heuristics that turn "this looks too good" into numbers.

All three are heuristics. A flag is a reason to ask how the forecasts were made, not a
proof that anything leaked; and no flag does not prove that nothing did.

1. **State agreement with the last observed true state.** The share of windows whose
   predicted state at step h is the true label of the last observed row, beside
   ``persist-oracle``'s (which copies that label: 100 % by construction) and beside
   ``persist-oracle``'s accuracy (how often the true state at step h still is that
   label). A causal model does not see the label, it can only recognise it; a model fed
   the observed labels agrees with them as the oracle does. Flag: at the step nearest
   1 s, agreement >= :data:`AGREEMENT_FLAG` and at least :data:`AGREEMENT_MARGIN` above
   ``persist-oracle``'s accuracy (the forecasts hold on to the observed label more than
   the future does).
2. **Closer to the true future than to any causal extrapolation.** For each window
   whose true future departs from every causal extrapolation of the observed positions
   (hold, constant velocity, a line through the last 5 rows, a parabola through the
   last 10) by at least :data:`CLOSENESS_FLOOR_MM` (mean distance over the steps and
   arms), the forecast is implausibly close when its distance to the truth is under
   :data:`CLOSENESS_RATIO` times its distance to the nearest extrapolation. A forecast
   made from the past can anticipate some of the departure, rarely nearly all of it.
   Flag: more than :data:`CLOSENESS_FLAG_SHARE` of those windows.
3. **Errors at trial boundaries.** The mean error of the windows within one horizon
   (H rows) of a trial's start, and of its end, over that of the other windows,
   divided by the same ratio of a causal reference (``hold`` for positions,
   ``persist-oracle`` for states): about 1 when the submission's errors vary along a
   trial as the reference's do. Flag: under :data:`BOUNDARY_FLAG` (errors drop at the
   boundaries where the reference's do not), as they would for a model that knows
   where a trial ends (its length, padding, the next trial's rows), or whose windows
   ran across trials.
"""

from __future__ import annotations

import warnings

import numpy as np

from dvbase.data.trial import UNLABELED
from dvbase.forecast import STATE, TRAJECTORY
from dvbase.metrics import arm_groups
from dvbase.reference import PersistOraclePredictor

AGREEMENT_FLAG = 0.90
AGREEMENT_MARGIN = 0.05
CLOSENESS_RATIO = 0.25
CLOSENESS_FLOOR_MM = 1.0
CLOSENESS_FLAG_SHARE = 0.05
BOUNDARY_FLAG = 0.5
MIN_ZONE = 20
"""Fewest windows a boundary zone (and the interior) needs for the boundary check."""
NOTE = ("Heuristics, not proofs: a flag says where to look at how the forecasts were made, and no flag "
        "does not show that nothing leaked (docs/external.md, \"Leakage checks\").")


def extrapolations(targets: np.ndarray, horizon: int) -> dict:
    """Causal extrapolations of the observed positions.

    Parameters
    ----------
    targets : ndarray, shape (N, T_obs, r)
        Observed positions.
    horizon : int
        Steps H to extrapolate.

    Returns
    -------
    dict of str to ndarray
        ``hold``, ``cv`` (the last step's velocity), ``line5`` and ``parabola10``
        (least-squares fits through the last 5 and 10 rows), each shape (N, H, r);
        the fits only where the window has the rows.
    """
    x = np.asarray(targets, dtype=np.float64)
    N, T, r = x.shape
    h = np.arange(1, horizon + 1, dtype=np.float64)
    last = x[:, -1]
    out = {"hold": np.repeat(last[:, None], horizon, axis=1)}
    if T >= 2:
        out["cv"] = last[:, None] + h[None, :, None] * (x[:, -1] - x[:, -2])[:, None]
    for name, rows, deg in (("line5", 5, 1), ("parabola10", 10, 2)):
        if T < rows:
            continue
        s = np.arange(-rows + 1, 1, dtype=np.float64)
        coef = np.einsum("pl,nlr->npr", np.linalg.pinv(np.vander(s, deg + 1)), x[:, -rows:])
        out[name] = np.einsum("hp,npr->nhr", np.vander(h, deg + 1), coef)
    return out


def path_distance(a: np.ndarray, b: np.ndarray, target_names) -> np.ndarray:
    """Mean Euclidean distance per arm over the steps, averaged over the arms.

    Parameters
    ----------
    a, b : ndarray, shape (N, H, r)
    target_names : sequence of str
        The r names; arms are their ``x{k}, y{k}, z{k}`` (all r as one point when
        there are none).

    Returns
    -------
    ndarray, shape (N,)
        NaN where the truth is missing at every step.
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    groups = list(arm_groups(target_names).values()) or [list(range(d.shape[-1]))]
    per_arm = [np.linalg.norm(d[:, :, cols], axis=2) for cols in groups]  # (N, H) each
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a window without truth: NaN
        return np.nanmean(np.mean(per_arm, axis=0), axis=1)


def _zones(windows) -> tuple[np.ndarray, np.ndarray]:
    """Windows within H rows of their trial's start and of its end, shape (N,) each."""
    H = windows.horizon
    first_window_t = windows.t_obs - 1
    last_window_t = np.array([len(tr) - 1 - H for tr in windows.trials])[windows.trial_index]
    return windows.t - first_window_t < H, last_window_t - windows.t < H


def window_measures(windows, forecasts: dict, train) -> dict:
    """Per-window quantities the checks pool over the folds.

    Parameters
    ----------
    windows : Windows
        The scored windows, with their futures (H steps).
    forecasts : dict
        ``{"trajectory": TrajectoryForecast, "state": StateForecast}`` (either or
        both) for these windows.
    train : TrialSet
        The fold's training users (``persist-oracle``'s fallback prior).

    Returns
    -------
    dict of str to ndarray
        ``start``, ``end`` (N,) bool; with trajectories ``d_true``, ``d_extrap``,
        ``e_extrap``, ``err``, ``err_ref`` (N,); with states ``last`` (N,),
        ``agree``, ``oracle_agree``, ``correct``, ``oracle_correct`` (N, H) bool,
        ``future_labeled`` (N, H) bool, ``err_state``, ``err_state_ref`` (N,).
    """
    H = windows.horizon
    start, end = _zones(windows)
    out = {"start": start, "end": end}
    if TRAJECTORY in forecasts:
        mean = forecasts[TRAJECTORY].mean[:, :H]
        truth = np.asarray(windows.future_targets, dtype=np.float64)
        names = windows.target_names
        ext = extrapolations(windows.targets, H)
        out["d_true"] = path_distance(mean, truth, names)
        out["d_extrap"] = np.min([path_distance(mean, e, names) for e in ext.values()], axis=0)
        out["e_extrap"] = np.min([path_distance(e, truth, names) for e in ext.values()], axis=0)
        out["err"] = out["d_true"]
        out["err_ref"] = path_distance(ext["hold"], truth, names)
    if STATE in forecasts:
        pred = forecasts[STATE].probs[:, :H].argmax(axis=2)
        oracle = PersistOraclePredictor().fit(train).predict_states(windows, H).probs.argmax(axis=2)
        last = np.asarray(windows.states[:, -1])
        fut = np.asarray(windows.future_states)
        lab = fut != UNLABELED
        out.update(last=last, agree=pred == last[:, None], oracle_agree=oracle == last[:, None],
                   correct=pred == fut, oracle_correct=oracle == fut, future_labeled=lab)
        with np.errstate(invalid="ignore", divide="ignore"):
            n = lab.sum(axis=1)
            out["err_state"] = np.where(n > 0, ((pred != fut) & lab).sum(axis=1) / np.maximum(n, 1), np.nan)
            out["err_state_ref"] = np.where(n > 0, ((oracle != fut) & lab).sum(axis=1) / np.maximum(n, 1), np.nan)
    return out


def _pool(parts: list, key: str):
    arrays = [p[key] for p in parts if key in p]
    return np.concatenate(arrays) if arrays else None


def _rate(hits: np.ndarray, mask: np.ndarray) -> float:
    n = int(mask.sum())
    return float((hits & mask).sum() / n) if n else float("nan")


def check_state_agreement(parts: list, steps: list, rate_hz: float) -> dict | None:
    """Check 1: agreement of the predicted states with the last observed true state.

    Parameters
    ----------
    parts : list of dict
        :func:`window_measures` of each fold.
    steps : list of int
        Horizon steps to report; the flag is decided at the one nearest 1 s.
    rate_hz : float
    """
    last = _pool(parts, "last")
    if last is None:
        return None
    agree, oracle_agree = _pool(parts, "agree"), _pool(parts, "oracle_agree")
    correct, oracle_correct = _pool(parts, "correct"), _pool(parts, "oracle_correct")
    lab = _pool(parts, "future_labeled")
    known = last != UNLABELED
    rows = []
    for s in steps:
        h = s - 1
        both = known & lab[:, h]
        rows.append({"step": s, "seconds": s / rate_hz, "agree": _rate(agree[:, h], known),
                     "oracle_agree": _rate(oracle_agree[:, h], known), "accuracy": _rate(correct[:, h], lab[:, h]),
                     "oracle_accuracy": _rate(oracle_correct[:, h], both), "n": int(known.sum())})
    at = min(rows, key=lambda r: (abs(r["seconds"] - 1.0), r["step"]))
    flag = bool(at["agree"] >= AGREEMENT_FLAG and at["agree"] >= at["oracle_accuracy"] + AGREEMENT_MARGIN)
    return {"steps": rows, "flag_step": at["step"], "flag": flag,
            "rule": f"agreement >= {100 * AGREEMENT_FLAG:g} % and >= persist-oracle's accuracy + "
                    f"{100 * AGREEMENT_MARGIN:g} points at the step nearest 1 s"}


def check_future_closeness(parts: list) -> dict | None:
    """Check 2: windows closer to the true future than to every causal extrapolation.

    Parameters
    ----------
    parts : list of dict
        :func:`window_measures` of each fold.
    """
    d_true = _pool(parts, "d_true")
    if d_true is None:
        return None
    d_ext, e_ext = _pool(parts, "d_extrap"), _pool(parts, "e_extrap")
    eligible = np.isfinite(d_true) & np.isfinite(e_ext) & (e_ext >= CLOSENESS_FLOOR_MM)
    close = eligible & (d_true < CLOSENESS_RATIO * d_ext)
    n = int(eligible.sum())
    share = float(close.sum() / n) if n else float("nan")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = d_true[eligible] / d_ext[eligible]
    return {"n_windows": int(len(d_true)), "n_eligible": n, "n_close": int(close.sum()), "share": share,
            "median_ratio": float(np.median(ratio)) if n else float("nan"),
            "flag": bool(n and share > CLOSENESS_FLAG_SHARE),
            "rule": f"distance to the truth < {CLOSENESS_RATIO:g} x the distance to the nearest extrapolation, "
                    f"in more than {100 * CLOSENESS_FLAG_SHARE:g} % of the windows whose truth departs from every "
                    f"extrapolation by >= {CLOSENESS_FLOOR_MM:g} mm"}


def _zone_ratio(err: np.ndarray, zone: np.ndarray, interior: np.ndarray) -> float:
    ok = np.isfinite(err)
    a, b = err[zone & ok], err[interior & ok]
    if len(a) < MIN_ZONE or len(b) < MIN_ZONE or b.mean() <= 0:
        return float("nan")
    return float(a.mean() / b.mean())


def check_boundaries(parts: list) -> dict:
    """Check 3: do the errors drop at trial boundaries, where the reference's do not?

    Parameters
    ----------
    parts : list of dict
        :func:`window_measures` of each fold.

    Returns
    -------
    dict
        Per task (``trajectory`` vs hold, ``state`` vs persist-oracle) and zone
        (``start``, ``end``): ``ratio`` (zone error over interior error), ``ref_ratio``,
        ``relative`` (their quotient), ``n``; and ``flag``.
    """
    start, end = _pool(parts, "start"), _pool(parts, "end")
    interior = ~(start | end)
    out = {"flag": False, "rule": f"(zone / interior error) over the reference's < {BOUNDARY_FLAG:g}, "
                                  f"zones of >= {MIN_ZONE} windows"}
    for task, (key, ref) in {"trajectory": ("err", "err_ref"), "state": ("err_state", "err_state_ref")}.items():
        err, err_ref = _pool(parts, key), _pool(parts, ref)
        if err is None:
            continue
        out[task] = {}
        for zone_name, zone in (("start", start), ("end", end)):
            r, r_ref = _zone_ratio(err, zone, interior), _zone_ratio(err_ref, zone, interior)
            rel = r / r_ref if np.isfinite(r) and np.isfinite(r_ref) and r_ref > 0 else float("nan")
            flag = bool(np.isfinite(rel) and rel < BOUNDARY_FLAG)
            out[task][zone_name] = {"ratio": r, "ref_ratio": r_ref, "relative": rel, "n": int(zone.sum()),
                                    "flag": flag}
            out["flag"] = out["flag"] or flag
    return out


def diagnose(parts: list, rate_hz: float, horizon: int) -> dict:
    """The three checks of a submission, pooled over its folds.

    Parameters
    ----------
    parts : list of dict
        :func:`window_measures` of each fold.
    rate_hz : float
    horizon : int
        H, the steps forecast.

    Returns
    -------
    dict
        ``note`` (they are heuristics), ``state_agreement``, ``future_closeness``,
        ``boundaries`` (None where the submission lacks the task) and ``flags``,
        the names of the checks that flagged.
    """
    steps = sorted({min(max(1, int(round(s * rate_hz))), horizon) for s in (0.5, 1.0, 2.0)})
    out = {"note": NOTE, "state_agreement": check_state_agreement(parts, steps, rate_hz),
           "future_closeness": check_future_closeness(parts), "boundaries": check_boundaries(parts)}
    out["flags"] = [k for k in ("state_agreement", "future_closeness", "boundaries") if (out[k] or {}).get("flag")]
    return out


def _pct(v: float) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{100 * v:.1f} %"


def _num(v: float) -> str:
    if v is None or np.isnan(v):
        return "–"
    return f"{v:.2f}" if np.isfinite(v) else "inf"


def _mark(flag: bool) -> str:
    return "**FLAG**" if flag else "ok"


def diagnostics_markdown(diag: dict, horizon_s: float) -> str:
    """The checks as a Markdown section (for ``summary.md`` and ``leakage.md``).

    Parameters
    ----------
    diag : dict
        :func:`diagnose`.
    horizon_s : float
        One horizon in seconds (the width of a boundary zone).
    """
    lines = ["## Leakage checks (heuristics)", "", diag["note"], "",
             "| check | submission | reference | |", "|---|---|---|---|"]
    sa = diag.get("state_agreement")
    if sa:
        at = next(r for r in sa["steps"] if r["step"] == sa["flag_step"])
        lines.append(f"| predicted state = last observed true state, {at['seconds']:g} s | {_pct(at['agree'])} | "
                     f"persist-oracle {_pct(at['oracle_agree'])}; the true state is still it in "
                     f"{_pct(at['oracle_accuracy'])} | {_mark(sa['flag'])} |")
    fc = diag.get("future_closeness")
    if fc:
        lines.append(f"| closer to the true future than to any causal extrapolation ({1 / CLOSENESS_RATIO:g}x), "
                     f"of {fc['n_eligible']} windows whose truth departs from them by >= {CLOSENESS_FLOOR_MM:g} mm "
                     f"| {_pct(fc['share'])} (median distance ratio {_num(fc['median_ratio'])}) | flag above "
                     f"{100 * CLOSENESS_FLAG_SHARE:g} % | {_mark(fc['flag'])} |")
    b = diag.get("boundaries") or {}
    for task, ref in (("trajectory", "hold"), ("state", "persist-oracle")):
        for zone, words in (("start", "first"), ("end", "last")):
            z = (b.get(task) or {}).get(zone)
            if z:
                lines.append(f"| {task} error in the {words} {horizon_s:g} s of a trial / elsewhere | "
                             f"{_num(z['ratio'])} | {ref} {_num(z['ref_ratio'])} (relative {_num(z['relative'])}) "
                             f"| {_mark(z['flag'])} |")
    if sa:
        lines += ["", "Predicted state against the last observed true state, by horizon:", "",
                  "| horizon | agreement | persist-oracle's | accuracy | persist-oracle's accuracy |",
                  "|---|---|---|---|---|"]
        lines += [f"| {r['seconds']:g} s | {_pct(r['agree'])} | {_pct(r['oracle_agree'])} | {_pct(r['accuracy'])} | "
                  f"{_pct(r['oracle_accuracy'])} |" for r in sa["steps"]]
    lines += ["", "Rules: " + "; ".join(f"{k.replace('_', ' ')}: {(diag.get(k) or {}).get('rule')}"
                                        for k in ("state_agreement", "future_closeness", "boundaries")
                                        if diag.get(k)) + ".", ""]
    flags = diag.get("flags") or []
    lines.insert(4, f"Flagged: {', '.join(f.replace('_', ' ') for f in flags)}." if flags
                 else "Nothing flagged.")
    lines.insert(5, "")
    return "\n".join(lines)
