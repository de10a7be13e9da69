"""Forecast types and the predictor protocol.

Every predictor follows scikit-learn's estimator contract: hyperparameters only in
``__init__`` (stored unchanged, so ``get_params`` / ``clone`` work), ``fit(train,
valid=None)`` returns ``self``, learned attributes end in ``_``. Prediction sees
only the observation windows it is given (or, for streaming, a trial's rows up to
the window's last observed step): nothing after time t.

- :class:`TrajectoryPredictor` implements ``predict_trajectory(windows, horizon)``
  returning a :class:`TrajectoryForecast`.
- :class:`StatePredictor` implements ``predict_states(windows, horizon)`` returning
  a :class:`StateForecast`.
- :class:`JointPredictor` implements both (daVinciNet).
- :class:`StateEstimator` recognises the state at every frame causally
  (``filter_trial``); it is the historic-state source of non-oracle state predictors.

``predict(windows, horizon)`` returns the predictor's own kind of forecast (a
:class:`JointForecast` for joint predictors), so single-task predictors read as in
scikit-learn while the harness calls the explicit methods. The conformance checker
is :func:`dvbase.checks.check_predictor`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

TRAJECTORY = "trajectory"
STATE = "state"
ESTIMATE = "estimate"


@dataclass(frozen=True, eq=False)
class TrajectoryForecast:
    """Predicted end-effector positions.

    Attributes
    ----------
    mean : ndarray, shape (N, H, r)
        mm, camera frame, step h = h + 1 ticks after the last observed row.
    cov : ndarray, shape (N, H, r, r), or None
        Predictive covariance, where the method has one.
    target_names : tuple of str, length r
    """

    mean: np.ndarray
    cov: np.ndarray | None = None
    target_names: tuple = ()

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=np.float64)
        if mean.ndim != 3:
            raise ValueError(f"TrajectoryForecast.mean must be (N, H, r), got shape {mean.shape}")
        if not np.isfinite(mean).all():
            raise ValueError("TrajectoryForecast.mean has NaN or inf values")
        object.__setattr__(self, "mean", mean)
        if self.cov is not None:
            cov = np.asarray(self.cov, dtype=np.float64)
            r = mean.shape[2]
            if cov.shape != mean.shape + (r,):
                raise ValueError(f"TrajectoryForecast.cov must be {mean.shape + (r,)}, got {cov.shape}")
            if not np.isfinite(cov).all():
                raise ValueError("TrajectoryForecast.cov has NaN or inf values")
            object.__setattr__(self, "cov", cov)
        names = tuple(self.target_names)
        if names and len(names) != mean.shape[2]:
            raise ValueError(f"{len(names)} target_names for r = {mean.shape[2]}")
        object.__setattr__(self, "target_names", names)

    @property
    def horizon(self) -> int:
        """Steps forecast, H."""
        return self.mean.shape[1]

    def __len__(self) -> int:
        return self.mean.shape[0]

    def std(self) -> np.ndarray | None:
        """Marginal standard deviations, shape (N, H, r), or None."""
        if self.cov is None:
            return None
        return np.sqrt(np.clip(np.diagonal(self.cov, axis1=2, axis2=3), 0.0, None))

    def subset(self, idx) -> "TrajectoryForecast":
        """The forecasts of the windows ``idx`` selects (an index array, slice or mask over N)."""
        return TrajectoryForecast(self.mean[idx], None if self.cov is None else self.cov[idx],
                                  self.target_names)


@dataclass(frozen=True, eq=False)
class StateForecast:
    """Predicted state distributions.

    Attributes
    ----------
    probs : ndarray, shape (N, H, K)
        Non-negative, each (n, h) row sums to one.
    state_names : tuple of str, length K
    """

    probs: np.ndarray
    state_names: tuple = ()

    def __post_init__(self):
        p = np.asarray(self.probs, dtype=np.float64)
        if p.ndim != 3:
            raise ValueError(f"StateForecast.probs must be (N, H, K), got shape {p.shape}")
        if not np.isfinite(p).all() or (p < 0).any():
            raise ValueError("StateForecast.probs must be finite and non-negative")
        if p.size and not np.allclose(p.sum(axis=2), 1.0, atol=1e-6):
            raise ValueError("StateForecast.probs rows must sum to one")
        object.__setattr__(self, "probs", p)
        names = tuple(self.state_names)
        if names and len(names) != p.shape[2]:
            raise ValueError(f"{len(names)} state_names for K = {p.shape[2]}")
        object.__setattr__(self, "state_names", names)

    @property
    def horizon(self) -> int:
        """Steps forecast, H."""
        return self.probs.shape[1]

    def __len__(self) -> int:
        return self.probs.shape[0]

    def labels(self) -> np.ndarray:
        """Most probable state per (window, step), shape (N, H)."""
        return self.probs.argmax(axis=2)

    def subset(self, idx) -> "StateForecast":
        """The forecasts of the windows ``idx`` selects (an index array, slice or mask over N)."""
        return StateForecast(self.probs[idx], self.state_names)


class JointForecast(NamedTuple):
    """Both forecasts of a joint predictor.

    Attributes
    ----------
    trajectory : TrajectoryForecast
    states : StateForecast
    """

    trajectory: TrajectoryForecast
    states: StateForecast


def check_horizon(horizon) -> int:
    """Validate a forecast horizon (steps >= 1)."""
    h = int(horizon)
    if h < 1 or h != horizon:
        raise ValueError(f"horizon must be a whole number >= 1, got {horizon!r}")
    return h


def _check_names(fitted: tuple, given: tuple, what: str, who: str, where: str = ""):
    fitted, given = tuple(fitted), tuple(given)
    if fitted != given:
        new = [s for s in given if s not in fitted]
        gone = [s for s in fitted if s not in given]
        parts = ([f"not in the fit: {new}"] if new else []) + ([f"missing: {gone}"] if gone else [])
        detail = "; ".join(parts) or "the same names in another order"
        raise ValueError(f"{who} was fitted on {what} {list(fitted)}; these windows{where} have "
                         f"{list(given)} ({detail})")


class Predictor(BaseEstimator):
    """Base of every predictor (scikit-learn's ``BaseEstimator`` gives get/set_params).

    The public methods (:meth:`predict_trajectory`, :meth:`predict_states`,
    :meth:`estimate`) check their input once, here, for every family, then call the
    family's ``_predict_trajectory`` / ``_predict_states`` / ``_estimate`` with the
    :meth:`~dvbase.data.Windows.causal` view of the windows, whose trials end at the
    last row any window observes and which carry no future. The checks: the
    predictor is fitted, the horizon is a whole number >= 1, there is at least one
    window, and the windows' target names (``target_names_``) and state vocabulary
    (``state_names_``) are those of the fit, where the predictor recorded them.

    Attributes
    ----------
    tasks : tuple of str
        Which of ``"trajectory"``, ``"state"``, ``"estimate"`` it implements.
    oracle : bool
        True when it reads ground-truth labels of the observed window.
    seeded : bool
        True when what ``fit`` learns depends on ``random_state`` (a learned model:
        initialisation, batch order, dropout), so that results rest on several seeds;
        the suite's ``--seeds`` runs such a predictor once per seed.
    """

    tasks: tuple = ()
    oracle: bool = False
    seeded: bool = False

    def fit(self, train, valid=None):  # pragma: no cover - interface
        """Learn from the training users of one fold.

        Parameters
        ----------
        train : TrialSet
            The fold's training users: everything fitted (scalers, noise parameters,
            hyperparameter search) comes from these and ``valid``.
        valid : TrialSet, optional
            A validation user drawn from the training users (early stopping, model
            selection); None when the run has no validation split.

        Returns
        -------
        self
        """
        raise NotImplementedError

    def _checked(self, windows, task: str):
        """The causal view of ``windows`` once every protocol check has passed."""
        who = type(self).__name__
        if task not in self.tasks:
            raise TypeError(f"{who} does not do {task!r} (tasks={self.tasks})")
        check_is_fitted(self)
        if len(windows) == 0:
            raise ValueError(f"{who}: no windows to forecast (of {windows.trials.name!r})")
        where = f" (of {windows.trials.name!r})"
        if TRAJECTORY in self.tasks and hasattr(self, "target_names_"):
            _check_names(self.target_names_, windows.target_names, "targets", who, where)
        if (STATE in self.tasks or ESTIMATE in self.tasks) and hasattr(self, "state_names_"):
            _check_names(self.state_names_, windows.state_names, "states", who, where)
        return windows.causal()

    def predict(self, windows, horizon):
        """The predictor's own kind of forecast (joint predictors: :class:`JointForecast`).

        Parameters
        ----------
        windows : dvbase.data.Windows
            N observation windows.
        horizon : int
            Steps to forecast, H >= 1.

        Returns
        -------
        TrajectoryForecast, StateForecast or JointForecast
        """
        h = check_horizon(horizon)
        if TRAJECTORY in self.tasks and STATE in self.tasks:
            return JointForecast(self.predict_trajectory(windows, h), self.predict_states(windows, h))
        if TRAJECTORY in self.tasks:
            return self.predict_trajectory(windows, h)
        if STATE in self.tasks:
            return self.predict_states(windows, h)
        raise TypeError(f"{type(self).__name__} makes no forecasts (tasks={self.tasks})")

    def predict_trajectory(self, windows, horizon) -> TrajectoryForecast:
        """Forecast ``horizon`` steps after each window's last observed row.

        Checks the input (see the class docstring), then calls the family's
        ``_predict_trajectory(causal_windows, horizon)``.

        Parameters
        ----------
        windows : dvbase.data.Windows
            N >= 1 observation windows.
        horizon : int
            Steps to forecast, H >= 1.

        Returns
        -------
        TrajectoryForecast
            ``mean`` (N, horizon, r), optional ``cov`` (N, horizon, r, r).
        """
        h = check_horizon(horizon)
        return self._predict_trajectory(self._checked(windows, TRAJECTORY), h)

    def predict_states(self, windows, horizon) -> StateForecast:
        """Forecast state distributions ``horizon`` steps ahead.

        Checks the input (see the class docstring), then calls the family's
        ``_predict_states(causal_windows, horizon)``.

        Parameters
        ----------
        windows : dvbase.data.Windows
            N >= 1 observation windows.
        horizon : int
            Steps to forecast, H >= 1.

        Returns
        -------
        StateForecast
            ``probs`` (N, horizon, K).
        """
        h = check_horizon(horizon)
        return self._predict_states(self._checked(windows, STATE), h)

    def estimate(self, windows) -> np.ndarray:
        """Causal beliefs over the current state at every observed step.

        Checks the input (see the class docstring), then calls the family's
        ``_estimate(causal_windows)``.

        Parameters
        ----------
        windows : dvbase.data.Windows
            N >= 1 observation windows.

        Returns
        -------
        ndarray, shape (N, t_obs, K)
            The belief at each observed step, computed from the trial's rows up to
            that step only.
        """
        return self._estimate(self._checked(windows, ESTIMATE))

    def _predict_trajectory(self, windows, horizon) -> TrajectoryForecast:  # pragma: no cover
        """The family's trajectory forecast of checked, causal windows (see :meth:`predict_trajectory`)."""
        raise NotImplementedError

    def _predict_states(self, windows, horizon) -> StateForecast:  # pragma: no cover
        """The family's state forecast of checked, causal windows (see :meth:`predict_states`)."""
        raise NotImplementedError

    def _estimate(self, windows) -> np.ndarray:  # pragma: no cover
        """The family's beliefs of checked, causal windows, shape (N, t_obs, K) (see :meth:`estimate`)."""
        raise NotImplementedError


class WrappedEstimator:
    """Mixin of a meta-predictor around ``self.estimator`` (conformal, temperature).

    What the wrapped estimator is, the wrapper is: its ``tasks``, whether it is an
    oracle and whether its fit depends on ``random_state`` (the wrapper's own
    calibration does not).
    """

    @property
    def tasks(self) -> tuple:
        """The wrapped estimator's tasks."""
        return tuple(getattr(self.estimator, "tasks", ()))

    @property
    def oracle(self) -> bool:
        """Whether the wrapped estimator reads ground-truth labels of the observed window."""
        return bool(getattr(self.estimator, "oracle", False))

    @property
    def seeded(self) -> bool:
        """Whether the wrapped estimator's fit depends on its ``random_state``."""
        return bool(getattr(self.estimator, "seeded", False))


class TrajectoryPredictor(Predictor):
    """Predicts future end-effector positions from observation windows.

    Subclasses implement ``_predict_trajectory(windows, horizon)``.
    """

    tasks = (TRAJECTORY,)


class StatePredictor(Predictor):
    """Predicts future surgical-state distributions from observation windows.

    Subclasses implement ``_predict_states(windows, horizon)``.
    """

    tasks = (STATE,)


class JointPredictor(TrajectoryPredictor, StatePredictor):
    """Predicts both (daVinciNet)."""

    tasks = (TRAJECTORY, STATE)


class StateEstimator(Predictor):
    """Causal recognition of the current state at every frame.

    Subclasses implement :meth:`filter_trial`; :meth:`estimate` then gives every
    observed step of every window its belief, computed from the trial's rows up to
    that step only.
    """

    tasks = (ESTIMATE,)

    def filter_trial(self, trial) -> np.ndarray:  # pragma: no cover - interface
        """Beliefs ``p(state_t | rows 0..t)`` for every row, shape (T, K)."""
        raise NotImplementedError

    def _estimate(self, windows) -> np.ndarray:
        # each (causal) trial is filtered once: it ends at the last row any window observes
        out = np.empty((len(windows), windows.t_obs, len(windows.state_names)))
        for sel, past in windows.by_trial():
            beliefs = self.filter_trial(past)
            out[sel] = beliefs[windows.t[sel, None] + windows.observed_steps]
        return out

    def predict_current(self, windows) -> np.ndarray:
        """Belief at each window's last observed step, shape (N, K)."""
        return self.estimate(windows)[:, -1]
