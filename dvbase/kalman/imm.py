"""Batched interacting multiple model (IMM) filtering and forecasting, in numpy.

Pure functions; :class:`~dvbase.kalman.predictors.IMMPredictor` wraps them. ``K``
modes share one state of dimension ``n`` (a mode with fewer derivatives is padded,
see :meth:`MotionModel.state_space`). Shapes: ``B`` windows, ``T`` observed steps,
``m`` observations, ``H`` forecast steps.

The cycle is Bar-Shalom's, in the order of filterpy's ``IMMEstimator``: step 0
updates every mode from its prior ``(x0, P0)`` with mode prior ``mu0 @ M``; each
later step mixes the modes, predicts each, updates each and reweighs the modes by
their likelihoods. Mode probabilities are normalised in log space, so a mode whose
likelihood underflows stays exact.

A forecast step is the same cycle without an observation: mix, predict, and the
mode probabilities move by the transition matrix (``mu <- mu @ M``). The combined
forecast is the moment-matched mixture over modes. (filterpy's
``IMMEstimator.predict`` weighs the predicted modes by the previous posterior
``mu`` instead; the reference tests add the missing ``mu @ M`` step to it.)

The sums over modes are stacked matrix products over the windows and each mode's
prediction one BLAS product; scalar observations (``m = 1``, what the predictors
use) are updated elementwise after the first step, which uses the Joseph form
(exact for a diffuse prior) like every vector update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from .engine import LOG_2PI, FilterError, _check_pd, _condition_on, _logdet, _not_pd, single_blas_thread
from .models import StateSpace


@dataclass(frozen=True)
class IMMState:
    """Mode-conditioned filter state of ``B`` windows.

    Attributes
    ----------
    x : ndarray, shape (B, K, n)
    P : ndarray, shape (B, K, n, n)
    mu : ndarray, shape (B, K)
        Mode probabilities.
    loglik : ndarray, shape (B,)
        Innovation log-likelihood of the scored steps (``log sum_j c_j L_j``).
    """

    x: np.ndarray
    P: np.ndarray
    mu: np.ndarray
    loglik: np.ndarray

    def combined(self):
        """The moment-matched state: mean (B, n) and covariance (B, n, n)."""
        x, P = _mixture(self.x, self.P, self.mu[:, :, None])
        return x[:, 0], P[:, 0]

    def at(self, idx) -> "IMMState":
        """The state of the windows ``idx`` selects (index array, slice or mask over B)."""
        return IMMState(self.x[idx], self.P[idx], self.mu[idx],
                        None if self.loglik is None else self.loglik[idx])


@dataclass(frozen=True)
class _Modes:
    """The modes' matrices, stacked, with what the fast products need."""

    models: list
    F: np.ndarray  # (K, n, n)
    FF: np.ndarray  # (K, n*n, n*n): kron(F, F)', so vec(F P F') = vec(P) @ FF
    Q: np.ndarray  # (K, n, n)
    H: np.ndarray  # (K, m, n)
    R: np.ndarray  # (K, m, m)
    observed: int | None = None  # every mode observes this one state (H = e_j): index, no products

    @property
    def K(self):
        return len(self.models)


def _modes(models) -> _Modes:
    models = list(models)
    if len(models) < 2:
        raise ValueError("an IMM needs at least two modes")
    n, m = models[0].n, models[0].m
    for ss in models:
        if not isinstance(ss, StateSpace):
            raise TypeError(f"IMM modes must be StateSpace objects, got {type(ss).__name__}")
        if (ss.n, ss.m) != (n, m):
            raise ValueError(f"IMM modes must share state and observation sizes; {ss.name} has "
                             f"n = {ss.n}, m = {ss.m}, {models[0].name} has n = {n}, m = {m}")
    F = np.stack([s.F for s in models])
    FF = np.stack([np.kron(f, f).T for f in F])
    H = np.stack([s.H for s in models])
    observed = None
    if m == 1 and (H == H[0]).all() and np.count_nonzero(H[0]) == 1 and H[0].max() == 1.0:
        observed = int(np.argmax(H[0, 0]))
    return _Modes(models, F, FF, np.stack([s.Q for s in models]), H, np.stack([s.R for s in models]), observed)


def check_transition(M, K: int) -> np.ndarray:
    """A (K, K) row-stochastic mode transition matrix, or a ValueError saying what is wrong.

    Parameters
    ----------
    M : array_like, shape (K, K)
    K : int
        Number of modes.

    Returns
    -------
    ndarray, shape (K, K)
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (K, K):
        raise ValueError(f"IMM transition matrix must be ({K}, {K}), got {M.shape}")
    if not np.isfinite(M).all() or (M < 0).any() or not np.allclose(M.sum(axis=1), 1.0, atol=1e-9):
        raise ValueError("IMM transition matrix must be non-negative with rows summing to one")
    return M


def _outer(a, b):
    return a[..., :, None] * b[..., None, :]


def _mixture(x, P, w):
    """Moment-matched mixtures of the modes, one per column of weights.

    Parameters
    ----------
    x : ndarray, shape (B, K, n)
    P : ndarray, shape (B, K, n, n)
    w : ndarray, shape (B, K, J)
        Weights of the modes in each of J mixtures (columns sum to one).

    Returns
    -------
    xm : ndarray, shape (B, J, n)
    Pm : ndarray, shape (B, J, n, n)

    The spread of the means uses ``sum_i w_i (x_i - xm)(x_i - xm)' = sum_{i<k}
    w_i w_k (x_i - x_k)(x_i - x_k)'``: differences of the modes, no cancellation.
    Every sum over modes is one stacked matrix product over the windows.
    """
    B, K, n = x.shape
    wT = np.ascontiguousarray(np.swapaxes(w, 1, 2))  # (B, J, K)
    xm = wT @ x
    Pm = wT @ P.reshape(B, K, n * n)
    i, k = np.triu_indices(K, 1)
    # x_i - x_k for the pairs in triu order, by slicing (cheaper than fancy indexing)
    dx = np.concatenate([x[:, j:j + 1] - x[:, j + 1:] for j in range(K - 1)], axis=1)  # (B, pairs, n)
    D = (dx[:, :, :, None] * dx[:, :, None, :]).reshape(B, len(i), n * n)
    Pm += (wT[:, :, i] * wT[:, :, k]) @ D
    return xm, Pm.reshape(B, -1, n, n)


def _mix(x, P, mu, M):
    """IMM interaction: mixed priors of each mode, and the predicted mode probabilities."""
    cbar = mu @ M  # (B, K)
    # omega[b, i, j] = P(mode i before | mode j now) = M[i, j] mu_i / cbar_j; a mode no
    # other can reach (cbar_j = 0) has a zero numerator too
    omega = (mu[:, :, None] * M) / np.maximum(cbar, np.finfo(float).tiny)[:, None, :]
    x0, P0 = _mixture(x, P, omega)
    return x0, P0, cbar


def _predict(x, P, modes: _Modes):
    B, K, n = x.shape
    xo, Po = np.empty_like(x), np.empty((B, K, n * n))
    Pf = P.reshape(B, K, n * n)
    for k in range(K):
        xo[:, k] = x[:, k] @ modes.F[k].T
        Po[:, k] = Pf[:, k] @ modes.FF[k]
        Po[:, k] += modes.Q[k].ravel()
    return xo, Po.reshape(B, K, n, n)


def _update_scalar(x, P, z, modes: _Modes, step):
    """Update every mode with a scalar observation ``z`` (B,); NaN skips it.

    ``x`` and ``P`` are fresh arrays of this step, updated in place.
    """
    obs = np.isfinite(z)
    if modes.observed is not None:  # H = e_j: P h' and h x are slices
        j = modes.observed
        a = P[:, :, :, j]  # (B, K, n)
        S = P[:, :, j, j] + modes.R[:, 0, 0]
        hx = x[:, :, j]
    else:
        h = modes.H[:, 0]  # (K, n)
        a = (P @ h[:, :, None])[..., 0]  # P h', (B, K, n)
        S = (a * h).sum(axis=-1) + modes.R[:, 0, 0]  # (B, K)
        hx = (x * h).sum(axis=-1)
    bad = obs[:, None] & ~(S > 0)
    if bad.any():
        b, k = np.argwhere(bad)[0]
        raise _not_pd(modes.models[k], "the innovation covariance",
                      f"at step {step}, window {b} (variance {S[b, k]:.3g})")
    S = np.where(obs[:, None], S, 1.0)
    e = np.where(obs[:, None], np.where(obs, z, 0.0)[:, None] - hx, 0.0)  # (B, K)
    g = np.where(obs[:, None], 1.0 / S, 0.0)
    a = a.copy()  # a slice of P, which changes next
    x += a * (e * g)[:, :, None]
    P -= _outer(a, a) * g[:, :, None, None]
    logL = np.where(obs[:, None], -0.5 * (e * e / S + np.log(S) + LOG_2PI), 0.0)
    return x, P, logL, obs


def _update_vector(x, P, z, modes: _Modes, step):
    """Update every mode with ``z`` (B, m); NaN components are skipped (Joseph form,
    :func:`~dvbase.kalman.engine._condition_on`)."""
    obs = np.isfinite(z)
    xo, Po, logL = np.empty_like(x), np.empty_like(P), np.zeros(x.shape[:2])
    for k in range(modes.K):
        xo[:, k], Po[:, k], e, S, Se = _condition_on(x[:, k], P[:, k], modes.H[k], modes.R[k], z,
                                                     ss=modes.models[k], step=step, mean_form="solve")
        logL[:, k] = -0.5 * ((e * Se).sum(axis=1) + _logdet(S) + obs.sum(axis=1) * LOG_2PI)
    return xo, Po, logL, obs.any(axis=1)


def _initial(x0, P0, K, B, n):
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.shape == (B, n):
        x0 = np.broadcast_to(x0[:, None], (B, K, n))
    elif x0.shape != (B, K, n):
        raise ValueError(f"IMM x0 must be (B, n) = {(B, n)} or (B, K, n) = {(B, K, n)}, got {x0.shape}")
    P0 = np.asarray(P0, dtype=np.float64)
    if P0.shape not in ((n, n), (K, n, n), (B, K, n, n)):
        raise ValueError(f"IMM P0 must be (n, n), (K, n, n) or (B, K, n, n), got {P0.shape}")
    if not (np.isfinite(x0).all() and np.isfinite(P0).all()):
        raise ValueError("IMM prior (x0, P0) has NaN or inf values")
    return np.array(x0), np.array(np.broadcast_to(P0, (B, K, n, n)))


@single_blas_thread
def imm_filter(models, M, z, x0, P0, mu0=None, *, return_all: bool = False,
               loglik_from: int = 1) -> IMMState:
    """Filter ``B`` windows with an IMM.

    Parameters
    ----------
    models : sequence of StateSpace
        The ``K`` modes, sharing ``n`` and ``m``.
    M : ndarray, shape (K, K)
        Mode transition matrix, ``M[i, j] = P(mode j next | mode i now)``.
    z : ndarray, shape (B, T, m)
        Observations; NaN marks a missing one.
    x0 : ndarray, shape (B, n) or (B, K, n)
        Prior mean of the state at step 0 (common, or per mode).
    P0 : ndarray, shape (n, n), (K, n, n) or (B, K, n, n)
        Prior covariance at step 0.
    mu0 : ndarray, shape (K,), optional
        Mode probabilities one step before the window (uniform by default); step 0
        weighs the modes by ``mu0 @ M``, as filterpy's ``IMMEstimator`` does.
    return_all : bool, default False
        Return the state after every step: x (B, T, K, n), P (B, T, K, n, n),
        mu (B, T, K).
    loglik_from : int, default 1
        First step scored in ``loglik``.

    Returns
    -------
    IMMState

    Raises
    ------
    FilterError
        An innovation covariance that is not positive definite, naming the mode.
    """
    modes = _modes(models)
    K, n, m = modes.K, modes.models[0].n, modes.models[0].m
    M = check_transition(M, K)
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 3 or z.shape[2] != m:
        raise ValueError(f"IMM observations must be (B, T, {m}), got shape {z.shape}")
    if np.isinf(z).any():
        raise ValueError("IMM observations have inf values (NaN marks a missing one)")
    B, T, _ = z.shape
    x, P = _initial(x0, P0, K, B, n)
    mu0 = np.full(K, 1.0 / K) if mu0 is None else np.asarray(mu0, dtype=np.float64)
    if mu0.shape != (K,) or (mu0 < 0).any() or not np.isclose(mu0.sum(), 1.0):
        raise ValueError(f"IMM mu0 must be {K} probabilities summing to one, got {mu0}")
    mu = np.broadcast_to(mu0, (B, K))
    loglik = np.zeros(B)
    if return_all:
        xs, Ps, mus = np.empty((B, T, K, n)), np.empty((B, T, K, n, n)), np.empty((B, T, K))
    with np.errstate(divide="ignore"):
        for t in range(T):
            if t:
                x, P, cbar = _mix(x, P, mu, M)
                x, P = _predict(x, P, modes)
            else:
                cbar = mu @ M
            if m == 1 and t:
                x, P, logL, seen = _update_scalar(x, P, z[:, t, 0], modes, t)
            else:  # Joseph form: exact also for the first update of a diffuse prior
                x, P, logL, seen = _update_vector(x, P, z[:, t], modes, t)
            a = np.log(cbar) + logL
            lse = logsumexp(a, axis=1)
            mu = np.exp(a - lse[:, None])
            if t >= loglik_from:
                loglik += np.where(seen, lse, 0.0)
            if return_all:
                xs[:, t], Ps[:, t], mus[:, t] = x, P, mu
    if return_all:
        return IMMState(xs, Ps, mus, loglik)
    return IMMState(x, P, mu, loglik)


@single_blas_thread
def imm_forecast(models, M, state: IMMState, horizon: int):
    """Roll IMM states forward ``horizon`` steps without observations.

    Parameters
    ----------
    models : sequence of StateSpace
    M : ndarray, shape (K, K)
    state : IMMState
        Filtered state of ``B`` windows (x (B, K, n), P (B, K, n, n), mu (B, K)).
    horizon : int

    Returns
    -------
    mean : ndarray, shape (B, H, m)
    cov : ndarray, shape (B, H, m, m)
        Moment-matched predictive covariance of the observation.
    mu : ndarray, shape (B, H, K)
        Predicted mode probabilities.

    Raises
    ------
    FilterError
        A predictive covariance that is not positive definite.
    """
    modes = _modes(models)
    K = modes.K
    M = check_transition(M, K)
    x, P, mu = state.x, state.P, state.mu
    B, _, n = x.shape
    m = modes.H.shape[1]
    mean = np.empty((B, horizon, m))
    cov = np.empty((B, horizon, m, m))
    mus = np.empty((B, horizon, K))
    HT = np.ascontiguousarray(np.swapaxes(modes.H, 1, 2))  # (K, n, m)
    for h in range(horizon):
        x, P, mu = _mix(x, P, mu, M)
        x, P = _predict(x, P, modes)
        if modes.observed is not None:
            j = modes.observed
            y, C = x[:, :, j:j + 1], P[:, :, j:j + 1, j:j + 1] + modes.R[None]
        else:
            y = (modes.H[None] @ x[..., None])[..., 0]  # (B, K, m)
            C = modes.H[None] @ P @ HT[None] + modes.R[None]  # (B, K, m, m)
        ym, Cm = _mixture(y, C, mu[:, :, None])
        mean[:, h], cov[:, h] = ym[:, 0], Cm[:, 0]
        mus[:, h] = mu
    try:
        _check_pd(cov, modes.models[0], "the predictive covariance", horizon)
    except FilterError as e:
        names = ", ".join(ss.name for ss in modes.models)
        raise FilterError(f"IMM of [{names}]: {e}") from None
    return mean, cov, mus
