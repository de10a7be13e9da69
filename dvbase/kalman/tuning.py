"""Noise tuning of the Kalman-filter and IMM predictors, on training users only.

Two objectives:

- ``"mae"`` (the predictors' default): the MAE of the ``step``-ahead forecasts of the
  tuning windows. It is the benchmark's own measure, and the motion models are
  wrong for surgical motion beyond a few hundred ms, so the one-step likelihood
  does not pick the noise that forecasts best at 1 s. Every search space contains
  the zero-velocity limit (for the Kalman filters exactly ``hold``), so a tuned
  filter does at least as well as ``hold`` on its tuning windows.
- ``"mle"``: the innovation log-likelihood, the classical fit. For a Kalman
  filter the common scale of all variances is profiled out in closed form.

Kalman filters in window mode are tuned by a full grid search that costs almost
nothing per configuration: a filter with fixed gains is a linear map of a window
(:func:`~dvbase.kalman.runners.kf_window_weights`), so the MAE of all
configurations is one matrix product, and the innovation likelihood is a quadratic
form in the windows' Gram matrix. The IMM and stream mode are tuned by coordinate
search over the same kind of grid, starting from the zero-velocity limit.

Grids are in the predictors' standardized units (each axis's RMS one-step change)
and scale with the step ``dt``, so they mean the same at any rate.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import engine
from .models import IMMModel, MotionModel, kf_start_cov, make_model
from .runners import imm_loglik, imm_stream, imm_windows, kf_stream, kf_window_weights

OBJECTIVES = ("mae", "mle")


def kf_grid(kind: str, dt: float) -> dict:
    """The search grid of a motion model, in standardized units, for step ``dt``.

    Each list starts with the zero-velocity limit's value (no motion noise, no
    velocity prior, no measurement noise) and the position noise that makes it
    ``hold``.

    Parameters
    ----------
    kind : {"cv", "ca", "singer", "hold"}
        Motion model.
    dt : float
        Step (s).

    Returns
    -------
    dict of str to list of float
        Parameter name to the values tried.
    """
    r = [0.0, 0.01, 0.1, 1.0]
    q_pos = [0.0, 0.01 / dt, 0.1 / dt, 1.0 / dt, 10.0 / dt]
    v0 = [0.0, 0.3 / dt, 1.0 / dt, 3.0 / dt]
    if kind == "cv":
        return {"q": [0.0] + [c / dt ** 3 for c in (1e-3, 1e-2, 0.1, 1.0, 10.0)],
                "r": r, "q_pos": q_pos, "v0_std": v0}
    if kind == "ca":
        return {"q": [0.0] + [c / dt ** 5 for c in (1e-4, 1e-3, 1e-2, 0.1, 1.0)],
                "r": r, "q_pos": q_pos, "v0_std": v0, "a0_std": [0.0, 1.0 / dt ** 2, 10.0 / dt ** 2]}
    if kind == "singer":
        return {"tau": [c * dt for c in (0.1, 0.3, 1, 2, 3, 5, 10, 20, 50)],
                "sigma": [0.0, 0.1 / dt, 0.3 / dt, 1.0 / dt, 3.0 / dt], "r": r, "q_pos": q_pos}
    if kind == "hold":
        return {"q_pos": [1.0 / dt, 0.01 / dt, 0.1 / dt, 10.0 / dt], "r": r}
    raise ValueError(f"no tuning grid for motion model {kind!r}")


def hold_limit(kind: str, dt: float) -> dict:
    """Parameters of a motion model whose forecast is exactly ``hold``.

    Parameters
    ----------
    kind : {"cv", "ca", "singer", "hold"}
        Motion model.
    dt : float
        Step (s).
    """
    p = {"r": 0.0, "q_pos": 1.0 / dt}
    if kind in ("cv", "ca"):
        p.update(q=0.0, v0_std=0.0)
    if kind == "ca":
        p["a0_std"] = 0.0
    if kind == "singer":
        p.update(sigma=0.0, tau=dt)
    return p


@dataclass
class TuningResult:
    """What a search found.

    Attributes
    ----------
    params : dict
        The best parameters (standardized units).
    score : float
        Their objective: MAE (standardized units) or minus the log-likelihood
        per observation; lower is better.
    hold_score : float or None
        ``hold``'s MAE on the same windows (MAE objective).
    n_evaluated : int
        Configurations scored.
    cov_scale : float
        Closed-form multiplier of the predictive covariance (see the predictors).
    history : list of (dict, float)
        Every configuration scored and its objective (coordinate search only).
    """

    params: dict
    score: float
    hold_score: float | None = None
    n_evaluated: int = 0
    cov_scale: float = 1.0
    history: list = field(default_factory=list, repr=False)


def _configs(kind: str, dt: float):
    """Every valid model of the grid, the hold limit first."""
    grid = kf_grid(kind, dt)
    seen, out = set(), []
    for vals in itertools.chain([tuple(hold_limit(kind, dt)[k] for k in grid)], itertools.product(*grid.values())):
        if vals in seen:
            continue
        seen.add(vals)
        p = dict(zip(grid, vals))
        try:
            out.append((p, make_model(kind, dt=dt, **p)))
        except ValueError:  # e.g. r = 0 with no noise at all
            continue
    return out


def hold_score(Z: np.ndarray, Y: np.ndarray, step: int) -> float:
    """``hold``'s MAE at horizon ``step`` on tuning windows: the score a tuned filter must not lose to.

    Parameters
    ----------
    Z : ndarray, shape (B, T)
        Observed standardized series; ``hold`` forecasts the last row.
    Y : ndarray, shape (B, H)
        Their futures, H >= ``step``.
    step : int
        Horizon step, 1-based.

    Returns
    -------
    float
        Mean absolute error over the windows with a finite last row and future at ``step``.
    """
    return float(np.nanmean(np.abs(Z[:, -1] - Y[:, step - 1])))


def _usable(Z, Y, step):
    ok = np.isfinite(Z).all(axis=1) & np.isfinite(Y[:, step - 1])
    return Z[ok], Y[ok]


# ---------------------------------------------------------------- KF, window mode
def tune_kf_window(kind: str, dt: float, Z: np.ndarray, Y: np.ndarray, *, objective: str = "mae",
                   step: int = 10, chunk: int = 64) -> TuningResult:
    """Full grid search of a motion model on tuning windows (window mode).

    Parameters
    ----------
    kind : str
        ``cv``, ``ca``, ``singer`` or ``hold``.
    dt : float
    Z : ndarray, shape (B, T)
        Observed standardized series of the tuning windows.
    Y : ndarray, shape (B, H)
        Their futures, H >= ``step``.
    objective : {"mae", "mle"}
    step : int
        Horizon step of the MAE objective.
    chunk : int
        Configurations scored per matrix product.

    Returns
    -------
    TuningResult
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if not 1 <= step <= Y.shape[1]:
        raise ValueError(f"tuning step {step} outside 1..{Y.shape[1]}")
    Z, Y = _usable(Z, Y, step)
    if len(Z) == 0:
        raise ValueError("no fully observed tuning window")
    B, T = Z.shape
    y = Y[:, step - 1]
    hold = hold_score(Z, Y, step)
    cands = []
    if objective == "mae":
        for p, model in _configs(kind, dt):
            try:
                W, _ = kf_window_weights(model, T, step)
            except engine.FilterError:
                continue
            cands.append((p, model, W[:, step - 1]))
        scores = np.empty(len(cands))
        for s in range(0, len(cands), chunk):
            Wc = np.stack([c[2] for c in cands[s:s + chunk]], axis=1)  # (T, C)
            scores[s:s + chunk] = np.abs(Z @ Wc - y[:, None]).mean(axis=0)
    else:
        G = Z.T @ Z  # (T, T): the innovations' sums of squares are quadratic forms in it
        scores = []
        for p, model in _configs(kind, dt):
            try:
                A, S = kf_innovation_weights(model, T)
            except engine.FilterError:
                continue
            if not (S > 0).all():
                continue
            cands.append((p, model, None))
            quad = (np.einsum("it,ij,jt->t", A, G, A) / S).sum()
            scores.append(_profile_nll(quad, B * np.log(S).sum(), B * len(S)))
        scores = np.array(scores)
    if not len(cands):
        raise ValueError(f"no valid {kind} configuration in the grid")
    best = int(np.argmin(scores))
    return TuningResult(dict(cands[best][0]), float(scores[best]), hold, len(cands),
                        history=[(c[0], float(s)) for c, s in zip(cands, scores)])


@lru_cache(maxsize=8192)
def kf_innovation_weights(model: MotionModel, T: int):
    """Innovations of a fully observed window as a linear map.

    Returns
    -------
    A : ndarray, shape (T, T - 1)
        Innovation of step t (1..T-1) is ``z @ A[:, t - 1]``.
    S : ndarray, shape (T - 1,)
        Innovation variance of each step.
    """
    ss = model.state_space()
    P00 = kf_start_cov(model)
    gains = engine.riccati(ss, ss.F @ P00 @ ss.F.T + ss.Q, T - 1)
    imp = np.eye(T)
    x1 = np.outer(imp[:, 0], ss.F[:, 0])  # prior of step 1 (the start is [z0, 0, ...])
    fr = engine.filter_fixed(ss, gains, imp[:, 1:, None], x1, return_all=True, loglik_from=T)
    prior = np.concatenate([x1[:, None], fr.x[:, :-1] @ ss.F.T], axis=1)  # (T, T-1, n)
    A = imp[:, 1:] - prior @ ss.H[0]
    S = gains.S[:, 0, 0].copy()
    A.setflags(write=False)  # cached: shared by every caller
    S.setflags(write=False)
    return A, S


def _profile_nll(quad, logdet, n):
    """Minus the innovation log-likelihood per observation with the variance scale profiled out.

    ``quad`` sums ``e^2 / S`` and ``logdet`` the unit-scale ``log S`` over the ``n``
    scored observations (window mode: every window at every step; stream mode:
    every observed row of every series); ``inf`` where the innovations are all 0.
    """
    c = quad / n
    if not c > 0:
        return np.inf
    return 0.5 * (np.log(2 * np.pi * c) + 1.0 + logdet / n)


def kf_profile_scale(model: MotionModel, Z: np.ndarray) -> float:
    """Closed-form ML multiplier of all variances from the innovations of windows.

    Parameters
    ----------
    model : MotionModel
    Z : ndarray, shape (B, T)
        Standardized tuning windows; those with a NaN are left out.
    """
    Z = Z[np.isfinite(Z).all(axis=1)]
    A, S = kf_innovation_weights(model, Z.shape[1])
    quad = np.einsum("it,ij,jt->t", A, Z.T @ Z, A) / S
    return float(quad.sum() / (len(Z) * len(S)))


# ---------------------------------------------------------------- calibration
def forecast_scale(err: np.ndarray, var: np.ndarray) -> float:
    """ML multiplier of predictive variances from forecast errors: ``mean(e^2 / var)``.

    Parameters
    ----------
    err, var : ndarray, shape (...)
        Forecast errors and predictive variances of any one matching shape; NaN
        errors are left out.
    """
    ok = np.isfinite(err) & (var > 0)
    if not ok.any():
        return 1.0
    c = float(np.mean(err[ok] ** 2 / var[ok]))
    return c if c > 0 else 1.0


# ---------------------------------------------------------------- coordinate search
def coordinate_search(evaluate, grid: dict, start: dict, max_passes: int = 2) -> TuningResult:
    """Minimize ``evaluate(params)`` one parameter at a time over a grid.

    Each pass tries every grid value of each parameter with the others held; it
    stops after a pass that improves nothing. The result is never worse than
    ``start``.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(params) -> float``, lower is better (``inf`` for an invalid
        configuration).
    grid : dict of str to list
        Values tried per parameter.
    start : dict
        Where the search starts (one value per grid parameter).
    max_passes : int, default 2
    """
    cache = {}

    def score(p):
        key = tuple(sorted(p.items()))
        if key not in cache:
            cache[key] = float(evaluate(dict(p)))
        return cache[key]

    best = dict(start)
    best_score = score(best)
    for _ in range(max_passes):
        improved = False
        for name, values in grid.items():
            for v in values:
                if v == best[name]:
                    continue
                cand = {**best, name: v}
                s = score(cand)
                if s < best_score - 1e-12 * abs(best_score):
                    best, best_score, improved = cand, s, True
        if not improved:
            break
    return TuningResult(best, best_score, None, len(cache), history=[(dict(k), v) for k, v in cache.items()])


# ---------------------------------------------------------------- objectives by evaluation
def kf_stream_objective(kind, dt, z, series, t, Y, objective, step):
    """Objective of a motion model in stream mode, as a function of its parameters.

    Parameters
    ----------
    kind : {"cv", "ca", "singer", "hold"}
        Motion model.
    dt : float
        Step (s).
    z : ndarray, shape (S, L)
        Whole standardized series.
    series, t : ndarray of int, shape (B,)
        Series and last observed step of each tuning window.
    Y : ndarray, shape (B, H)
        The windows' standardized futures.
    objective : {"mae", "mle"}
    step : int
        Horizon step the MAE is taken at.

    Returns
    -------
    callable
        ``evaluate(params) -> float``.
    """
    y = Y[:, step - 1]

    def evaluate(p):
        try:
            model = make_model(kind, dt=dt, **p)
            if objective == "mae":
                mean, _ = kf_stream(model, z, series, t, step)
                return np.nanmean(np.abs(mean[:, step - 1] - y))
            return kf_stream_nll(model, z)
        except (ValueError, engine.FilterError):
            return np.inf
    return evaluate


def _stream_innovations(model: MotionModel, z: np.ndarray):
    """Innovation sums of whole series ``z`` (S, L) from step 1 on: quad, logdet, count.

    Series start exactly at their first row (those whose first row is missing are
    left out); later missing rows skip their update on the general path.
    """
    z = z[np.isfinite(z[:, 0])]
    if not len(z) or z.shape[1] < 2:
        raise ValueError("the stream likelihood needs series of two or more rows with a first value")
    ss = model.state_space()
    P00 = kf_start_cov(model)
    x1 = np.zeros((len(z), ss.n))
    x1[:, 0] = z[:, 0]
    x1, P1 = x1 @ ss.F.T, ss.F @ P00 @ ss.F.T + ss.Q
    if np.isfinite(z).all():
        fr = engine.filter_fixed(ss, engine.riccati(ss, P1, z.shape[1] - 1), z[:, 1:, None], x1, loglik_from=0)
    else:
        fr = engine.filter_general(ss, z[:, 1:, None], x1, P1, loglik_from=0)
    return fr.quad.sum(), fr.logdet.sum(), fr.count.sum()


def kf_stream_nll(model: MotionModel, z: np.ndarray) -> float:
    """Profiled innovation NLL per observation of whole series.

    Parameters
    ----------
    model : MotionModel
    z : ndarray, shape (S, L)
    """
    return _profile_nll(*_stream_innovations(model, z))


def kf_stream_scale(model: MotionModel, z: np.ndarray) -> float:
    """Closed-form ML multiplier of all variances from whole-series innovations.

    Parameters
    ----------
    model : MotionModel
    z : ndarray, shape (S, L)
    """
    quad, _, n = _stream_innovations(model, z)
    return float(quad / n)


# ---------------------------------------------------------------- IMM
MODE_PARAMS = {"hold": ("q_pos",), "cv": ("q",), "ca": ("q",), "singer": ("tau", "sigma")}
"""The parameters each IMM mode tunes (its position noise is ``hold``'s alone)."""


def imm_grid(kinds, dt: float) -> dict:
    """The IMM's search grid: each mode's motion noise, the shared ``r``, ``p_stay``
    and the derivative priors; the first value of each list is the zero-velocity limit.

    Coarser than the Kalman filters' grids (every IMM evaluation filters all tuning
    windows), but reaching further: mixing modes favours stronger motion noise.

    Parameters
    ----------
    kinds : sequence of str
        The IMM's modes (``"hold"``, ``"cv"``, ``"ca"``, ``"singer"``).
    dt : float
        Step (s).
    """
    grid = {}
    for kind in kinds:
        if kind == "hold":
            grid["hold.q_pos"] = [1.0 / dt, 0.1 / dt, 10.0 / dt]
        elif kind == "cv":
            grid["cv.q"] = [c / dt ** 3 for c in (1e-3, 0.01, 0.1, 1.0, 10.0, 100.0)]
        elif kind == "ca":
            grid["ca.q"] = [c / dt ** 5 for c in (1e-4, 1e-3, 0.01, 0.1, 1.0)]
        elif kind == "singer":
            grid["singer.tau"] = [c * dt for c in (0.1, 1, 3, 10, 30)]
            grid["singer.sigma"] = [c / dt for c in (0.1, 0.3, 1.0, 3.0)]
    grid["r"] = [0.0, 0.01, 0.1]
    grid["p_stay"] = [0.9, 0.35, 0.5, 0.8, 0.95]
    order = max(make_model(k, dt=dt).order for k in kinds)
    if order >= 1:
        grid["v0_std"] = [0.0, 0.3 / dt, 1.0 / dt, 3.0 / dt]
    if order >= 2:
        grid["a0_std"] = [0.0, 10.0 / dt ** 2, 100.0 / dt ** 2, 1000.0 / dt ** 2]
    return grid


def imm_start(kinds, dt: float) -> dict:
    """The near-zero-velocity corner of :func:`imm_grid`: the least motion noise, no
    measurement noise and no derivative prior (``hold`` up to the smallest noise).

    Parameters
    ----------
    kinds : sequence of str
        The IMM's modes (``"hold"``, ``"cv"``, ``"ca"``, ``"singer"``).
    dt : float
        Step (s).
    """
    return {k: v[0] for k, v in imm_grid(kinds, dt).items()}


def make_imm(kinds, dt: float, params: dict) -> IMMModel:
    """An IMM over the named modes from flat parameters.

    Parameters
    ----------
    kinds : sequence of str
        The IMM's modes (``"hold"``, ``"cv"``, ``"ca"``, ``"singer"``).
    dt : float
        Step (s).
    params : dict
        Flat parameters: ``"cv.q"``, ``"hold.q_pos"``, ``"r"``, ``"p_stay"``, ...
    """
    kinds = tuple(kinds)
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"IMM modes must be distinct kinds, got {kinds}")
    known = {f"{k}.{n}" for k in kinds for n in MODE_PARAMS.get(k, ())} | {"r", "p_stay", "v0_std", "a0_std"}
    extra = set(params) - known
    if extra:
        raise ValueError(f"unknown IMM parameter(s) {sorted(extra)}; allowed: {sorted(known)}")
    r = params.get("r", 0.0)
    modes = []
    for kind in kinds:
        if kind not in MODE_PARAMS:
            raise ValueError(f"unknown IMM mode {kind!r}; allowed: {', '.join(MODE_PARAMS)}")
        own = {n: params[f"{kind}.{n}"] for n in MODE_PARAMS[kind] if f"{kind}.{n}" in params}
        if kind != "hold":
            own["q_pos"] = 0.0
        modes.append(make_model(kind, dt=dt, r=r, **own))
    return IMMModel(tuple(modes), p_stay=params.get("p_stay", 0.9), v0_std=params.get("v0_std", 0.0),
                    a0_std=params.get("a0_std", 0.0))


def imm_objective(kinds, dt, objective, step, *, Z=None, Y=None, z=None, series=None, t=None):
    """Objective of an IMM as a function of its flat parameters.

    Parameters
    ----------
    kinds : sequence of str
        The IMM's modes (``"hold"``, ``"cv"``, ``"ca"``, ``"singer"``).
    dt : float
        Step (s).
    objective : {"mae", "mle"}
    step : int
        Horizon step the MAE is taken at.
    Z : ndarray, shape (B, T), optional
        Window mode: the standardized tuning windows.
    Y : ndarray, shape (B, H)
        The windows' standardized futures.
    z : ndarray, shape (S, L), optional
        Stream mode: whole series, with ``series`` and ``t`` (B,) locating each window.
    series, t : ndarray of int, shape (B,), optional

    Returns
    -------
    callable
        ``evaluate(params) -> float``.
    """
    stream = z is not None
    y = Y[:, step - 1]

    def evaluate(p):
        try:
            imm = make_imm(kinds, dt, p)
            if objective == "mae":
                mean = (imm_stream(imm, z, series, t, step) if stream else imm_windows(imm, Z, step))[0]
                return float(np.nanmean(np.abs(mean[:, step - 1] - y)))
            ll, n = imm_loglik(imm, z if stream else Z)
            return -ll / n
        except (ValueError, engine.FilterError):
            return np.inf
    return evaluate
