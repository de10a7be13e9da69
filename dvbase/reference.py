"""Reference predictors that prove the interface end to end.

- :class:`HoldPredictor` (``hold``): the last observed position, zero velocity.
- :class:`PriorPredictor` (``prior``): training-set state frequencies.
- :class:`PersistOraclePredictor` (``persist-oracle``): the true current state persists.
  An oracle: it reads the label of the last observed frame.
"""

from __future__ import annotations

import numpy as np

from .data.trial import UNLABELED
from .forecast import StateForecast, StatePredictor, TrajectoryForecast, TrajectoryPredictor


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


class HoldPredictor(TrajectoryPredictor):
    """Predicts that every end-effector stays where it was last seen.

    No covariance: ``hold`` has no noise model.
    """

    def fit(self, train, valid=None):
        self.target_names_ = tuple(train.target_names)
        return self

    def _predict_trajectory(self, windows, h) -> TrajectoryForecast:
        last = np.asarray(windows.targets[:, -1], dtype=np.float64)  # (N, r)
        mean = np.repeat(last[:, None, :], h, axis=1)
        return TrajectoryForecast(mean, None, self.target_names_)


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
