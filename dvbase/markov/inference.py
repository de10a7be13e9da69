"""Pure inference functions: causal forward filters and k-step forecasts.

Two kinds of hidden dynamics over K states:

- a first-order chain with transition matrix ``A`` (K, K);
- an explicit-duration (semi-Markov) chain on pairs (k, e): state k entered e
  frames ago, e = 1 .. D (index e - 1; the last index stands for every e >= D).
  After each frame the segment ends with the hazard ``h[k, e - 1]`` and the next
  state is drawn from the segment-level matrix ``B`` (K, K, zero diagonal);
  otherwise e grows by one.

The filters are forward-only: the belief at row t uses emissions of rows 0..t alone
(hmmlearn's ``predict_proba`` smooths with the backward pass, which looks ahead).
Arrays are plain numpy; the model objects in :mod:`dvbase.markov.hmm` and
:mod:`dvbase.markov.predictors` wrap these functions.
"""

from __future__ import annotations

import numpy as np


def _likelihoods(log_lik: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row rescaled likelihoods ``exp(log_lik - max)`` and the maxima."""
    log_lik = np.asarray(log_lik, dtype=np.float64)
    if log_lik.ndim != 2:
        raise ValueError(f"log_lik must be (T, K), got shape {log_lik.shape}")
    if np.isnan(log_lik).any():
        raise ValueError("log_lik has NaN values (give a row of zeros for a frame with no observation)")
    shift = log_lik.max(axis=1)
    if not np.isfinite(shift).all():
        t = int(np.flatnonzero(~np.isfinite(shift))[0])
        raise ValueError(f"log_lik row {t} is -inf or inf for every state")
    return np.exp(log_lik - shift[:, None]), shift


def _check_stochastic(M: np.ndarray, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=np.float64)
    if (M < 0).any() or not np.allclose(M.sum(axis=-1), 1.0, atol=1e-8):
        raise ValueError(f"{name} must be non-negative with rows summing to one")
    return M


def forward_filter(log_lik: np.ndarray, startprob: np.ndarray, transmat: np.ndarray):
    """Causal HMM filter.

    Parameters
    ----------
    log_lik : ndarray, shape (T, K)
        Emission log-likelihoods ``log p(x_t | s_t = k)``; a row of zeros is a
        frame with no observation (the belief is only propagated).
    startprob : ndarray, shape (K,)
        ``p(s_0)``.
    transmat : ndarray, shape (K, K)
        ``A[i, j] = p(s_{t+1} = j | s_t = i)``.

    Returns
    -------
    beliefs : ndarray, shape (T, K)
        ``p(s_t | x_0..t)``.
    log_norm : ndarray, shape (T,)
        ``log p(x_t | x_0..t-1)``; its cumulative sum is the log-likelihood of each
        prefix.
    """
    lik, shift = _likelihoods(log_lik)
    pred = _check_stochastic(startprob, "startprob")
    A = _check_stochastic(transmat, "transmat")
    T, K = lik.shape
    if pred.shape != (K,) or A.shape != (K, K):
        raise ValueError(f"startprob {pred.shape} and transmat {A.shape} do not match K = {K}")
    beliefs = np.empty((T, K))
    norm = np.empty(T)
    for t in range(T):
        a = pred * lik[t]
        s = a.sum()
        if not s > 0:
            raise ValueError(f"row {t}: the observation has zero likelihood under every reachable state")
        beliefs[t] = a / s
        norm[t] = s
        pred = beliefs[t] @ A
    return beliefs, np.log(norm) + shift


def forecast_chain(belief: np.ndarray, transmat: np.ndarray, horizon: int) -> np.ndarray:
    """k-step state distributions of a first-order chain.

    Parameters
    ----------
    belief : ndarray, shape (N, K)
        Current-state distributions.
    transmat : ndarray, shape (K, K)
    horizon : int

    Returns
    -------
    ndarray, shape (N, horizon, K)
        Row h is ``belief @ A^(h + 1)``.
    """
    b = np.asarray(belief, dtype=np.float64)
    A = _check_stochastic(transmat, "transmat")
    out = np.empty((b.shape[0], int(horizon), b.shape[1]))
    for h in range(int(horizon)):
        b = b @ A
        out[:, h] = b
    return out


def semimarkov_step(joint: np.ndarray, hazard: np.ndarray, seg_transmat: np.ndarray) -> np.ndarray:
    """One frame of the explicit-duration chain.

    Parameters
    ----------
    joint : ndarray, shape (..., K, D)
        ``p(s = k, elapsed = e)`` (index e - 1).
    hazard : ndarray, shape (K, D)
    seg_transmat : ndarray, shape (K, K)
        Zero diagonal.

    Returns
    -------
    ndarray, shape (..., K, D)
        The distribution one frame later.
    """
    end = np.einsum("...kd,kd->...k", joint, hazard)  # segments that end after this frame
    stay = joint * (1.0 - hazard)
    new = np.empty_like(joint)
    new[..., 1:] = stay[..., :-1]
    new[..., 0] = end @ seg_transmat
    new[..., -1] += stay[..., -1]  # e >= D keeps its constant tail hazard
    return new


def _check_semimarkov(hazard, seg_transmat):
    h = np.asarray(hazard, dtype=np.float64)
    if h.ndim != 2 or (h < 0).any() or (h > 1).any():
        raise ValueError(f"hazard must be (K, D) in [0, 1], got shape {h.shape}")
    B = _check_stochastic(seg_transmat, "seg_transmat")
    if B.shape != (h.shape[0],) * 2:
        raise ValueError(f"seg_transmat {B.shape} does not match hazard {h.shape}")
    return h, B


def semimarkov_forward_filter(log_lik: np.ndarray, startprob: np.ndarray, hazard: np.ndarray,
                              seg_transmat: np.ndarray, keep=None):
    """Causal filter of an explicit-duration HMM (duration-aware recognition).

    The first row starts a segment (elapsed 1) drawn from ``startprob``.

    Parameters
    ----------
    log_lik : ndarray, shape (T, K)
        As for :func:`forward_filter`; the emission depends on the state only.
    startprob : ndarray, shape (K,)
    hazard : ndarray, shape (K, D)
    seg_transmat : ndarray, shape (K, K)
    keep : array of int, optional
        Rows whose joint (state, elapsed) belief to return.

    Returns
    -------
    beliefs : ndarray, shape (T, K)
        ``p(s_t | x_0..t)``, the joint belief summed over elapsed time.
    log_norm : ndarray, shape (T,)
    joint : ndarray, shape (len(keep), K, D)
        Only when ``keep`` is given.
    """
    lik, shift = _likelihoods(log_lik)
    h, B = _check_semimarkov(hazard, seg_transmat)
    T, K = lik.shape
    pi = _check_stochastic(startprob, "startprob")
    if pi.shape != (K,) or h.shape[0] != K:
        raise ValueError(f"startprob {pi.shape} and hazard {h.shape} do not match K = {K}")
    keep_rows = None if keep is None else np.asarray(keep, dtype=np.int64)
    slot = {} if keep_rows is None else {int(r): i for i, r in enumerate(keep_rows)}
    joint_out = None if keep_rows is None else np.empty((len(keep_rows), K, h.shape[1]))
    pred = np.zeros((K, h.shape[1]))
    pred[:, 0] = pi
    beliefs = np.empty((T, K))
    norm = np.empty(T)
    for t in range(T):
        a = pred * lik[t][:, None]
        s = a.sum()
        if not s > 0:
            raise ValueError(f"row {t}: the observation has zero likelihood under every reachable state")
        a /= s
        beliefs[t] = a.sum(axis=1)
        norm[t] = s
        if t in slot:
            joint_out[slot[t]] = a
        pred = semimarkov_step(a, h, B)
    if keep_rows is not None:
        return beliefs, np.log(norm) + shift, joint_out
    return beliefs, np.log(norm) + shift


def semimarkov_posterior_filter(posteriors: np.ndarray, hazard: np.ndarray, seg_transmat: np.ndarray,
                                keep) -> np.ndarray:
    """Joint (state, elapsed) beliefs whose state marginal is a recogniser's posterior.

    The explicit-duration chain carries, for each state, the distribution of the time
    spent in it; the state marginal at each row is replaced by the given posterior
    ``p_t(k)``, and the result is carried to the next row::

        pred_t = step(a_{t-1}),   a_t(k, e) = p_t(k) * pred_t(k, e) / sum_e pred_t(k, e)

    (the first row starts a segment: e = 1). With one-hot posteriors of a label
    sequence, ``a_t`` is the point mass at the current label and the frames it has
    lasted (:func:`point_joint`), as long as that is below D.

    Parameters
    ----------
    posteriors : ndarray, shape (T, K)
        Causal state beliefs (rows sum to one).
    hazard : ndarray, shape (K, D)
    seg_transmat : ndarray, shape (K, K)
    keep : array of int, shape (n,)
        Rows whose joint belief to return.

    Returns
    -------
    ndarray, shape (n, K, D)
    """
    P = np.asarray(posteriors, dtype=np.float64)
    h, B = _check_semimarkov(hazard, seg_transmat)
    if P.ndim != 2 or P.shape[1] != h.shape[0]:
        raise ValueError(f"posteriors must be (T, {h.shape[0]}), got shape {P.shape}")
    keep_rows = np.asarray(keep, dtype=np.int64)
    K, D = h.shape
    out = np.empty((len(keep_rows), K, D))
    if len(keep_rows) == 0:
        return out
    slot = {}
    for i, r in enumerate(keep_rows):
        slot.setdefault(int(r), []).append(i)
    fresh = np.zeros((K, D))
    fresh[:, 0] = 1.0  # a state with no carried mass has just been entered
    pred = fresh.copy()
    for t in range(int(keep_rows.max()) + 1):
        mass = pred.sum(axis=1, keepdims=True)
        cond = np.where(mass > 1e-300, pred / np.maximum(mass, 1e-300), fresh)
        a = P[t][:, None] * cond
        for i in slot.get(t, ()):
            out[i] = a
        pred = semimarkov_step(a, h, B)
    return out


def forecast_semimarkov(joint: np.ndarray, hazard: np.ndarray, seg_transmat: np.ndarray,
                        horizon: int) -> np.ndarray:
    """k-step state distributions of the explicit-duration chain.

    Parameters
    ----------
    joint : ndarray, shape (N, K, D)
        Current ``p(state, elapsed)``.
    hazard : ndarray, shape (K, D)
    seg_transmat : ndarray, shape (K, K)
    horizon : int

    Returns
    -------
    ndarray, shape (N, horizon, K)
    """
    h, B = _check_semimarkov(hazard, seg_transmat)
    b = np.asarray(joint, dtype=np.float64)
    out = np.empty((b.shape[0], int(horizon), b.shape[1]))
    for step in range(int(horizon)):
        b = semimarkov_step(b, h, B)
        out[:, step] = b.sum(axis=2)
    return out


def point_joint(state: np.ndarray, elapsed: np.ndarray, K: int, D: int) -> np.ndarray:
    """One-hot joint beliefs at (state, min(elapsed, D)).

    Parameters
    ----------
    state, elapsed : ndarray of int, shape (N,)
        Current state and frames spent in it (>= 1).
    K, D : int
        States and tracked durations.

    Returns
    -------
    ndarray, shape (N, K, D)
    """
    state = np.asarray(state, dtype=np.int64)
    e = np.clip(np.asarray(elapsed, dtype=np.int64), 1, D) - 1
    out = np.zeros((len(state), K, D))
    out[np.arange(len(state)), state, e] = 1.0
    return out


def semimarkov_transmat(hazard: np.ndarray, seg_transmat: np.ndarray) -> np.ndarray:
    """The explicit-duration chain as a dense first-order chain on K * D states.

    Flat index ``k * D + (e - 1)``. For checks and small models: the structured
    recursion of :func:`semimarkov_step` is the fast form of the same computation.

    Parameters
    ----------
    hazard : ndarray, shape (K, D)
    seg_transmat : ndarray, shape (K, K)
        Segment-level transitions (zero diagonal).

    Returns
    -------
    ndarray, shape (K * D, K * D)
    """
    h, B = _check_semimarkov(hazard, seg_transmat)
    K, D = h.shape
    M = np.zeros((K, D, K, D))
    for k in range(K):
        for e in range(D):
            M[k, e, k, min(e + 1, D - 1)] += 1.0 - h[k, e]
            M[k, e, :, 0] += h[k, e] * B[k]
    return M.reshape(K * D, K * D)
