"""Reference predictors that prove the interface end to end.

- :class:`HoldPredictor` (``hold``): the last observed position, zero velocity;
  with ``spread="gaussian"`` (``hold-gauss``) also the training users' per-horizon
  Gaussian spread of the displacement.
- :class:`PriorPredictor` (``prior``): training-set state frequencies.
- :class:`PersistOraclePredictor` (``persist-oracle``): the true current state persists.
  An oracle: it reads the label of the last observed frame.
"""

from __future__ import annotations

import numpy as np

from .data.trial import UNLABELED
from .forecast import StateForecast, StatePredictor, TrajectoryForecast, TrajectoryPredictor, check_horizon


def state_frequencies(train, alpha: float = 1.0) -> np.ndarray:
    """Labeled-frame frequencies with Dirichlet smoothing, shape (K,).

    Parameters
    ----------
    train : TrialSet
    alpha : float, default 1.0
        Pseudo-count added to every state, so a state never seen in training keeps
        some probability.
    """
    counts = train.state_counts().astype(np.float64) + alpha
    if counts.sum() <= 0:
        raise ValueError(f"{train.name}: no labeled frames and alpha = 0")
    return counts / counts.sum()


def displacement_covariance(train, horizon: int) -> np.ndarray:
    """Covariance of the h-step displacement ``y[t + h] - y[t]`` of the targets, h = 1..horizon.

    Every row pair ``(t, t + h)`` of every trial with both positions finite counts
    once; the covariance is numpy's (about the displacements' mean, ddof = 1).

    Parameters
    ----------
    train : TrialSet
    horizon : int
        Longest step, >= 1.

    Returns
    -------
    ndarray, shape (horizon, r, r)

    Raises
    ------
    ValueError
        Fewer than two displacements at some step, or a covariance that is not
        positive definite (a target that never moves).
    """
    out = []
    for h in range(1, horizon + 1):
        d = [tr.targets[h:] - tr.targets[:-h] for tr in train if len(tr.targets) > h]
        d = np.concatenate(d) if d else np.empty((0, len(train.target_names)))
        d = d[np.isfinite(d).all(axis=1)]
        if len(d) < 2:
            raise ValueError(f"{train.name}: {len(d)} displacement(s) of {h} steps; need 2 for a covariance")
        out.append(np.cov(d, rowvar=False).reshape(d.shape[1], d.shape[1]))
    cov = np.stack(out)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(f"{train.name}: the displacement covariance is not positive definite "
                         "(a target that never moves?)") from None
    return cov


class HoldPredictor(TrajectoryPredictor):
    """Predicts that every end-effector stays where it was last seen.

    Without ``spread`` there is no covariance: ``hold`` has no noise model. With
    ``spread="gaussian"`` (method ``hold-gauss``) the forecast at step h is
    N(last position, Sigma_h), Sigma_h the covariance of the h-step displacement
    over the training users' trials (:func:`displacement_covariance`): a spread
    that depends on the horizon only, not on the window.

    Parameters
    ----------
    spread : {None, "gaussian"}, default None
    horizon : int, default 20
        Longest step ``fit`` learns a spread for (the suite sets it to the run's
        longest horizon); unused without ``spread``.

    Attributes
    ----------
    target_names_ : tuple of str
    cov_ : ndarray, shape (horizon, r, r), or None
        The fitted ``Sigma_h``, h = 1..horizon; None without ``spread``.
    """

    SPREADS = (None, "gaussian")

    def __init__(self, spread=None, horizon: int = 20):
        self.spread = spread
        self.horizon = horizon

    def fit(self, train, valid=None):
        if self.spread not in self.SPREADS:
            raise ValueError(f"spread must be one of {list(self.SPREADS)}, got {self.spread!r}")
        self.target_names_ = tuple(train.target_names)
        self.cov_ = None
        if self.spread == "gaussian":
            self.cov_ = displacement_covariance(train, check_horizon(self.horizon))
        return self

    def _predict_trajectory(self, windows, h) -> TrajectoryForecast:
        last = np.asarray(windows.targets[:, -1], dtype=np.float64)  # (N, r)
        mean = np.repeat(last[:, None, :], h, axis=1)
        cov = None
        if self.cov_ is not None:
            if h > len(self.cov_):
                raise ValueError(f"HoldPredictor was fitted for a horizon of {len(self.cov_)} steps, "
                                 f"asked for {h}; set horizon >= {h}")
            cov = np.repeat(self.cov_[None, :h], len(last), axis=0)  # (N, h, r, r)
        return TrajectoryForecast(mean, cov, self.target_names_)


class PriorPredictor(StatePredictor):
    """Predicts the training-set state frequencies at every step.

    Parameters
    ----------
    alpha : float, default 1.0
        Dirichlet pseudo-count per state.
    """

    def __init__(self, alpha: float = 1.0):
        self.alpha = alpha

    def fit(self, train, valid=None):
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        self.state_names_ = tuple(train.state_names)
        self.prior_ = state_frequencies(train, self.alpha)
        return self

    def _predict_states(self, windows, h) -> StateForecast:
        probs = np.broadcast_to(self.prior_, (len(windows), h, len(self.prior_))).copy()
        return StateForecast(probs, self.state_names_)


class PersistOraclePredictor(StatePredictor):
    """Oracle: the true state of the last observed frame persists over the horizon.

    Where that frame is unlabeled, the last labeled state of the window is used, and
    where the window has none, the training prior.

    Parameters
    ----------
    alpha : float, default 1.0
        Pseudo-count of the fallback prior.
    """

    oracle = True

    def __init__(self, alpha: float = 1.0):
        self.alpha = alpha

    def fit(self, train, valid=None):
        self.state_names_ = tuple(train.state_names)
        self.prior_ = state_frequencies(train, self.alpha)
        return self

    def _predict_states(self, windows, h) -> StateForecast:
        obs = np.asarray(windows.states)  # (N, t_obs) ground truth: this is the oracle
        K = len(self.prior_)
        labeled = obs != UNLABELED
        has = labeled.any(axis=1)
        last_pos = obs.shape[1] - 1 - np.argmax(labeled[:, ::-1], axis=1)
        current = obs[np.arange(len(obs)), last_pos]
        probs = np.broadcast_to(self.prior_, (len(obs), K)).copy()
        probs[has] = 0.0
        probs[np.flatnonzero(has), current[has]] = 1.0
        return StateForecast(np.repeat(probs[:, None, :], h, axis=1), self.state_names_)
