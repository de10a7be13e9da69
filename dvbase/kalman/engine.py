"""Batched Kalman filtering and forecasting of many observation windows, in numpy.

Pure functions over a :class:`~dvbase.kalman.models.StateSpace`; the predictor
objects wrap them. Shapes: ``B`` windows, ``T`` observed steps, ``n`` states, ``m``
observations, ``H`` forecast steps. Step 0 of a window is an update of the prior
``(x0, P0)``; every later step is a predict then an update, as with filterpy's
``KalmanFilter`` (``update(z0)``, then ``predict(); update(z_t)``). Updates use the
Joseph form, like filterpy.

Two paths give the same numbers:

- **fixed** (:func:`riccati`, :func:`window_operator`): for a time-invariant model
  and windows without missing observations the gains and covariances do not
  depend on the data. They are computed once per window length, and filtering plus
  forecasting every window is one matrix product (the forecast means are linear
  in the observations and the prior mean).
- **general** (:func:`filter_general`): per-window covariances and gains; a NaN
  observation (or NaN component) skips its update; ``Q`` and ``R`` may vary per
  step and per window.

:func:`filter_forecast` picks the path.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from threadpoolctl import ThreadpoolController

from .models import StateSpace

LOG_2PI = float(np.log(2 * np.pi))
_blas = None  # the thread-pool controller, made on first use


def single_blas_thread(func):
    """Run ``func`` with one BLAS thread.

    The engine's products are skinny (inner sizes of a few states) over many
    windows; on a busy machine BLAS threads spin-wait and make them 10-100 times
    slower, and one thread is never slower for them. The thread-pool controller
    is made once (finding the BLAS libraries reads /proc) and reused.
    """
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        global _blas
        if _blas is None:
            _blas = ThreadpoolController()
        with _blas.limit(limits=1, user_api="blas"):
            return func(*args, **kwargs)
    return wrapper


class FilterError(ArithmeticError):
    """A covariance that stopped being positive definite; the message names the model."""


@dataclass(frozen=True)
class Gains:
    """Data-independent quantities of a time-invariant filter over ``T`` steps.

    Attributes
    ----------
    K : ndarray, shape (T, n, m)
        Kalman gain of each step.
    P_prior, P_post : ndarray, shape (T, n, n)
        State covariance before and after each step's update.
    S : ndarray, shape (T, m, m)
        Innovation covariance of each step.
    """

    K: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    S: np.ndarray

    @property
    def T(self) -> int:
        """Steps the gains cover."""
        return self.K.shape[0]


@dataclass(frozen=True)
class FilterResult:
    """Filtered states and innovation statistics.

    Attributes
    ----------
    x : ndarray, shape (B, n) or (B, T, n)
        Filtered mean after the last step (or after every step).
    P : ndarray, shape (n, n), (B, n, n), (T, n, n) or (B, T, n, n)
        Filtered covariance (shared by all windows on the fixed path).
    quad : ndarray, shape (B,), or None
        Sum of ``e' S^-1 e`` over the scored steps' innovations ``e`` (None where
        the fixed path's window operator skipped them).
    logdet : ndarray, shape (B,), or None
        Sum of ``log |S|`` over the scored steps.
    count : ndarray, shape (B,), or None
        Number of scored scalar observations.
    """

    x: np.ndarray
    P: np.ndarray
    quad: np.ndarray
    logdet: np.ndarray
    count: np.ndarray

    @property
    def loglik(self) -> np.ndarray | None:
        """Innovation log-likelihood of each window, shape (B,) (None where not computed)."""
        if self.quad is None:
            return None
        return -0.5 * (self.quad + self.logdet + self.count * LOG_2PI)


@dataclass(frozen=True)
class Forecast:
    """Forecasts of the observations.

    Attributes
    ----------
    mean : ndarray, shape (B, H, m)
    cov : ndarray, shape (B, H, m, m)
        Predictive covariance of the observation (state part plus ``R``); a
        read-only broadcast view on the fixed path, where all windows share it.
    filtered : FilterResult
        The filter's state after the last observed step.
    """

    mean: np.ndarray
    cov: np.ndarray
    filtered: FilterResult


# ---------------------------------------------------------------- helpers
def _not_pd(ss: StateSpace, what: str, where: str) -> FilterError:
    return FilterError(f"{ss.name}: {what} is not positive definite {where}; the model's noise "
                       "parameters give a singular or negative covariance (raise r, q or q_pos)")


def _chol(S: np.ndarray, ss: StateSpace, what: str, step: int):
    """Cholesky factors of a stack of covariances, or a FilterError naming the first bad one."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        flat = S.reshape((-1,) + S.shape[-2:])
        bad = next(i for i in range(len(flat)) if not np.all(np.linalg.eigvalsh(flat[i]) > 0))
        where = f"at step {step}" + (f", window {bad}" if S.ndim > 2 else "")
        raise _not_pd(ss, what, where) from None


def _check_pd(S: np.ndarray, ss: StateSpace, what: str, step: int) -> None:
    if S.shape[-1] == 1:
        bad = ~(S[..., 0, 0] > 0)
        if bad.any():
            idx = np.argwhere(bad)[0]
            where = f"at step {step}" + (f", window {idx[0]}" if S.ndim > 2 else "")
            raise _not_pd(ss, what, where + f" (variance {S[..., 0, 0][tuple(idx)]:.3g})")
    else:
        _chol(S, ss, what, step)


def _solve_sym(S: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``S^-1 X`` for symmetric positive definite ``S`` (..., m, m), ``X`` (..., m, k)."""
    if S.shape[-1] == 1:
        return X / S
    return np.linalg.solve(S, X)


def _logdet(S: np.ndarray) -> np.ndarray:
    if S.shape[-1] == 1:
        return np.log(S[..., 0, 0])
    return np.linalg.slogdet(S)[1]


def _at(a: np.ndarray, t: int):
    """Step ``t`` of a per-step array (..., T, k, k), or the (k, k) array itself."""
    return a if a.ndim == 2 else a[..., t, :, :]


def _condition_on(x, P, H, R, z, *, ss: StateSpace, step: int, mean_form: str = "gain"):
    """One Kalman update (Joseph form) of ``B`` states by observations with holes.

    A missing (NaN) component of ``z`` is skipped: its row of ``H`` is zeroed and its
    noise set to 1, so it neither moves the state nor counts in the innovation. The
    update of the general path (:func:`filter_general`) and of every IMM mode with
    vector observations (:func:`~dvbase.kalman.imm.imm_filter`).

    Parameters
    ----------
    x : ndarray, shape (B, n)
        Prior means.
    P : ndarray, shape (B, n, n)
        Prior covariances.
    H : ndarray, shape (m, n)
        Observation matrix.
    R : ndarray, shape (m, m) or (B, m, m)
        Measurement noise.
    z : ndarray, shape (B, m)
        Observations; NaN marks a missing component.
    ss : StateSpace
        Named in the error.
    step : int
        Named in the error.
    mean_form : {"gain", "solve"}, default "gain"
        The mean's correction as ``K e`` (the Kalman filter's) or as ``P H' (S^-1 e)``
        (the IMM's). The two agree up to round-off; each caller keeps its own, so
        every number stays what it was.

    Returns
    -------
    x : ndarray, shape (B, n)
        Posterior means.
    P : ndarray, shape (B, n, n)
        Posterior covariances.
    e : ndarray, shape (B, m)
        Innovations, 0 where missing.
    S : ndarray, shape (B, m, m)
        Innovation covariances (1 on the diagonal of a missing component).
    Se : ndarray, shape (B, m)
        ``S^-1 e``, for the likelihood (``e' S^-1 e``).

    Raises
    ------
    FilterError
        An innovation covariance that is not positive definite, naming the model,
        the step and the window.
    """
    B, m = z.shape
    obs = np.isfinite(z)  # (B, m)
    Rt = np.broadcast_to(R, (B, m, m))
    if obs.all():
        Hb, Rb = H, Rt
        e = z - x @ H.T
    else:
        # a missing component: zero its row of H and make its noise 1, so it
        # neither moves the state nor counts in the likelihood
        Hb = np.where(obs[:, :, None], H, 0.0)
        keep = obs[:, :, None] & obs[:, None, :]
        Rb = np.where(keep, Rt, 0.0) + np.where(~obs, 1.0, 0.0)[:, :, None] * np.eye(m)
        e = np.where(obs, z - x @ H.T, 0.0)
    PHt = P @ np.swapaxes(Hb, -1, -2)  # (B, n, m)
    S = Hb @ PHt + Rb
    _check_pd(S, ss, "the innovation covariance", step)
    K = np.swapaxes(_solve_sym(S, np.swapaxes(PHt, -1, -2)), -1, -2)  # (B, n, m)
    Se = _solve_sym(S, e[:, :, None])[:, :, 0]
    if mean_form == "gain":
        x = x + np.einsum("bnm,bm->bn", K, e)
    else:
        x = x + (PHt @ Se[:, :, None])[:, :, 0]
    IKH = np.eye(P.shape[-1]) - K @ Hb
    P = IKH @ P @ np.swapaxes(IKH, -1, -2) + K @ Rb @ np.swapaxes(K, -1, -2)
    return x, P, e, S, Se


def _check_inputs(ss: StateSpace, z, x0, P0):
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 3 or z.shape[2] != ss.m:
        raise ValueError(f"{ss.name}: observations must be (B, T, {ss.m}), got shape {z.shape}")
    if z.shape[1] < 1:
        raise ValueError(f"{ss.name}: windows need at least one observed step")
    if np.isinf(z).any():
        raise ValueError(f"{ss.name}: observations have inf values (NaN marks a missing one)")
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.shape != (z.shape[0], ss.n):
        raise ValueError(f"{ss.name}: x0 must be (B, n) = {(z.shape[0], ss.n)}, got {x0.shape}")
    if not np.isfinite(x0).all():
        raise ValueError(f"{ss.name}: x0 has NaN or inf values")
    P0 = np.asarray(P0, dtype=np.float64)
    if P0.shape not in ((ss.n, ss.n), (z.shape[0], ss.n, ss.n)):
        raise ValueError(f"{ss.name}: P0 must be (n, n) or (B, n, n), got {P0.shape}")
    if not np.isfinite(P0).all():
        raise ValueError(f"{ss.name}: P0 has NaN or inf values")
    return z, x0, P0


# ---------------------------------------------------------------- fixed path
@single_blas_thread
def riccati(ss: StateSpace, P0: np.ndarray, T: int) -> Gains:
    """Gains and covariances of a time-invariant filter over ``T`` fully observed steps.

    Parameters
    ----------
    ss : StateSpace
    P0 : ndarray, shape (n, n)
        Prior covariance of the state at step 0.
    T : int
        Observed steps.

    Returns
    -------
    Gains

    Raises
    ------
    FilterError
        An innovation covariance that is not positive definite.
    """
    F, Q, H, R = ss.F, ss.Q, ss.H, ss.R
    n, m = ss.n, ss.m
    K = np.empty((T, n, m))
    Pp, Pf, S = np.empty((T, n, n)), np.empty((T, n, n)), np.empty((T, m, m))
    I = np.eye(n)
    P = np.asarray(P0, dtype=np.float64)
    for t in range(T):
        if t:
            P = F @ P @ F.T + Q
        Pp[t] = P
        St = H @ P @ H.T + R
        _check_pd(St, ss, "the innovation covariance", t)
        Kt = _solve_sym(St, H @ P).T  # P H' S^-1 (S symmetric)
        IKH = I - Kt @ H
        P = IKH @ P @ IKH.T + Kt @ R @ Kt.T
        K[t], Pf[t], S[t] = Kt, P, St
    return Gains(K, Pp, Pf, S)


@single_blas_thread
def filter_fixed(ss: StateSpace, gains: Gains, z: np.ndarray, x0: np.ndarray, *,
                 return_all: bool = False, loglik_from: int = 1) -> FilterResult:
    """Filter fully observed windows with precomputed gains.

    Parameters
    ----------
    ss : StateSpace
    gains : Gains
        From :func:`riccati` with at least ``T`` steps.
    z : ndarray, shape (B, T, m)
        Observations, all finite.
    x0 : ndarray, shape (B, n)
        Prior mean of the state at step 0.
    return_all : bool, default False
        Return the filtered mean after every step, (B, T, n), and ``P`` (T, n, n).
    loglik_from : int, default 1
        First step scored in the innovation statistics (step 0 only places the
        diffuse prior).

    Returns
    -------
    FilterResult
    """
    B, T, _ = z.shape
    if gains.T < T:
        raise ValueError(f"{ss.name}: gains cover {gains.T} steps, the windows have {T}")
    x = np.array(x0, dtype=np.float64)
    Ft, Ht = ss.F.T, ss.H.T
    Sinv = np.linalg.inv(gains.S[:T])
    quad = np.zeros(B)
    out = np.empty((B, T, ss.n)) if return_all else None
    for t in range(T):
        if t:
            x = x @ Ft
        e = z[:, t] - x @ Ht
        x = x + e @ gains.K[t].T
        if t >= loglik_from:
            quad += np.einsum("bi,ij,bj->b", e, Sinv[t], e)
        if return_all:
            out[:, t] = x
    n_scored = max(0, T - loglik_from)
    logdet = np.full(B, float(np.sum(_logdet(gains.S[loglik_from:T])))) if n_scored else np.zeros(B)
    count = np.full(B, float(n_scored * ss.m))
    if return_all:
        return FilterResult(out, gains.P_post[:T], quad, logdet, count)
    return FilterResult(x, gains.P_post[T - 1], quad, logdet, count)


@single_blas_thread
def forecast(ss: StateSpace, x: np.ndarray, P: np.ndarray, horizon: int):
    """Roll filtered states forward ``horizon`` steps.

    Parameters
    ----------
    ss : StateSpace
    x : ndarray, shape (B, n)
    P : ndarray, shape (n, n) or (B, n, n)
    horizon : int

    Returns
    -------
    mean : ndarray, shape (B, H, m)
    cov : ndarray, shape (H, m, m) when ``P`` is (n, n), else (B, H, m, m)
        Predictive covariance of the observation: ``H P_h H' + R``.

    Raises
    ------
    FilterError
        A predictive covariance that is not positive definite.
    """
    F, Q, H, R = ss.F, ss.Q, ss.H, ss.R
    x = np.asarray(x, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    B = x.shape[0]
    mean = np.empty((B, horizon, ss.m))
    cov = np.empty(P.shape[:-2] + (horizon, ss.m, ss.m))
    for h in range(horizon):
        x = x @ F.T
        P = F @ P @ F.T + Q
        mean[:, h] = x @ H.T
        C = H @ P @ H.T + R
        cov[..., h, :, :] = C
    _check_pd(cov, ss, "the predictive covariance", horizon)
    return mean, cov


@single_blas_thread
def window_operator(ss: StateSpace, gains: Gains, horizon: int):
    """The linear maps from a window's observations and prior mean to its filtered
    state and forecast means.

    Built by filtering unit impulses (the filter is linear in ``z`` and ``x0`` when
    its gains are fixed), so it is the same computation as :func:`filter_fixed`.

    Parameters
    ----------
    ss : StateSpace
    gains : Gains
        For the window length ``T``.
    horizon : int

    Returns
    -------
    Wz : ndarray, shape (T m, n + H m)
        ``[x_T, mean.reshape(B, H m)] = z.reshape(B, T m) @ Wz + x0 @ Wx``.
    Wx : ndarray, shape (n, n + H m)
    """
    T, m, n = gains.T, ss.m, ss.n
    z = np.concatenate([np.eye(T * m).reshape(T * m, T, m), np.zeros((n, T, m))])
    x0 = np.concatenate([np.zeros((T * m, n)), np.eye(n)])
    fr = filter_fixed(ss, gains, z, x0, loglik_from=T)
    mean, _ = forecast(ss, fr.x, gains.P_post[T - 1], horizon)
    W = np.concatenate([fr.x, mean.reshape(T * m + n, horizon * m)], axis=1)
    return W[:T * m], W[T * m:]


# ---------------------------------------------------------------- general path
@single_blas_thread
def filter_general(ss: StateSpace, z: np.ndarray, x0: np.ndarray, P0: np.ndarray, *,
                   Q: np.ndarray | None = None, R: np.ndarray | None = None,
                   return_all: bool = False, loglik_from: int = 1) -> FilterResult:
    """Filter windows with per-window covariances; NaN observations skip their update.

    Parameters
    ----------
    ss : StateSpace
    z : ndarray, shape (B, T, m)
        Observations; a NaN component is missing (its update is skipped).
    x0 : ndarray, shape (B, n)
    P0 : ndarray, shape (n, n) or (B, n, n)
    Q : ndarray, optional
        Process noise per step, broadcastable to (B, T, n, n) ((T, n, n) or
        (B, T, n, n)); ``ss.Q`` by default.
    R : ndarray, optional
        Measurement noise per step, broadcastable to (B, T, m, m); ``ss.R`` by default.
    return_all : bool, default False
        Return means (B, T, n) and covariances (B, T, n, n) after every step.
    loglik_from : int, default 1

    Returns
    -------
    FilterResult

    Raises
    ------
    FilterError
        An innovation covariance that is not positive definite (the message
        names the step and window).
    """
    z, x0, P0 = _check_inputs(ss, z, x0, P0)
    B, T, m = z.shape
    n = ss.n
    F, H = ss.F, ss.H
    Qa = ss.Q if Q is None else np.asarray(Q, dtype=np.float64)
    Ra = ss.R if R is None else np.asarray(R, dtype=np.float64)
    x = x0.copy()
    P = np.array(np.broadcast_to(P0, (B, n, n)))
    quad, logdet, count = np.zeros(B), np.zeros(B), np.zeros(B)
    xs = np.empty((B, T, n)) if return_all else None
    Ps = np.empty((B, T, n, n)) if return_all else None
    for t in range(T):
        if t:
            x = x @ F.T
            P = F @ P @ F.T + _at(Qa, t)
        obs = np.isfinite(z[:, t])  # (B, m)
        if obs.any():
            x, P, e, S, Se = _condition_on(x, P, H, _at(Ra, t), z[:, t], ss=ss, step=t)
            if t >= loglik_from:
                quad += np.einsum("bm,bm->b", e, Se)
                logdet += _logdet(S)
                count += obs.sum(axis=1)
        if return_all:
            xs[:, t], Ps[:, t] = x, P
    if return_all:
        return FilterResult(xs, Ps, quad, logdet, count)
    return FilterResult(x, P, quad, logdet, count)


# ---------------------------------------------------------------- front door
@single_blas_thread
def filter_forecast(ss: StateSpace, z: np.ndarray, x0: np.ndarray, P0: np.ndarray, horizon: int, *,
                    Q: np.ndarray | None = None, R: np.ndarray | None = None,
                    path: str = "auto") -> Forecast:
    """Filter ``B`` observation windows and forecast each ``horizon`` steps ahead.

    Parameters
    ----------
    ss : StateSpace
    z : ndarray, shape (B, T, m)
        Observations; NaN marks a missing one.
    x0 : ndarray, shape (B, n)
        Prior mean of the state at step 0 of each window.
    P0 : ndarray, shape (n, n) or (B, n, n)
        Prior covariance at step 0.
    horizon : int
    Q, R : ndarray, optional
        Time-varying noise, broadcastable to shape (B, T, n, n) and (B, T, m, m)
        (see :func:`filter_general`).
    path : {"auto", "fixed", "general"}
        ``auto`` takes the fixed path when it applies (one ``P0``, no ``Q``/``R``
        override, no NaN).

    Returns
    -------
    Forecast
        ``mean`` (B, H, m), ``cov`` (B, H, m, m).
    """
    z, x0, P0 = _check_inputs(ss, z, x0, P0)
    if path not in ("auto", "fixed", "general"):
        raise ValueError(f"path must be 'auto', 'fixed' or 'general', got {path!r}")
    fixed_ok = Q is None and R is None and P0.ndim == 2 and bool(np.isfinite(z).all())
    if path == "fixed" and not fixed_ok:
        raise ValueError(f"{ss.name}: the fixed path needs one P0, no Q/R override and no missing observation")
    B, T, m = z.shape
    if path == "general" or not fixed_ok:
        fr = filter_general(ss, z, x0, P0, Q=Q, R=R)
        mean, cov = forecast(ss, fr.x, fr.P, horizon)
        return Forecast(mean, cov, fr)
    gains = riccati(ss, P0, T)
    Wz, Wx = window_operator(ss, gains, horizon)
    out = z.reshape(B, T * m) @ Wz + x0 @ Wx
    _, cov = forecast(ss, np.zeros((1, ss.n)), gains.P_post[T - 1], horizon)
    cov = np.broadcast_to(cov, (B,) + cov.shape)
    fr = FilterResult(out[:, :ss.n], gains.P_post[T - 1], None, None, None)
    return Forecast(out[:, ss.n:].reshape(B, horizon, m), cov, fr)
