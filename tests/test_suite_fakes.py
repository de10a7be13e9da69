"""Small predictors for the suite's tests, one per job kind, and their registration.

Importable by name (``test_suite_fakes``) from joblib and Dask worker processes and
from the subprocess of the SIGKILL test. Each is a real predictor of the protocol
(they pass the conformance checks of :mod:`dvbase.checks`, see test_suite.py), seeded
through ``random_state`` so that the seed visibly changes the metrics. Like every family,
they implement only the underscored methods (the base class checks the input), and the
registry reads their tasks from the class.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from sklearn.utils.validation import check_is_fitted

from benchmarks import registry
from benchmarks.registry import MethodSpec
from dvbase.forecast import (JointPredictor, StateEstimator, StateForecast, StatePredictor, TrajectoryForecast,
                             TrajectoryPredictor)
from dvbase.reference import state_frequencies

SMALL_CONFIG = """
[synthetic]
n_users = 4
trials_per_user = 1
cycles = [1, 2]
video = false
"""
"""The suite tests' small synthetic set (4 users B-E, 1 trial each, no video) as a TOML config."""


class NoisyVelocity(TrajectoryPredictor):
    """Constant velocity from the last two observed rows, plus a bias drawn in ``fit``.

    The covariance grows with the step and couples x and y, so the report's
    ellipses are tilted.
    """

    def __init__(self, bias_mm: float = 0.2, delay_s: float = 0.0, random_state=None):
        self.bias_mm = bias_mm
        self.delay_s = delay_s
        self.random_state = random_state

    def fit(self, train, valid=None):
        if self.delay_s:
            time.sleep(self.delay_s)
        rng = np.random.default_rng(self.random_state)
        self.target_names_ = tuple(train.target_names)
        self.bias_ = rng.normal(0.0, self.bias_mm, len(self.target_names_))
        steps = np.concatenate([np.diff(t.targets, axis=0) for t in train])
        self.step_std_ = np.maximum(steps.std(axis=0), 1e-3)
        return self

    def _predict_trajectory(self, windows, h):
        tg = np.asarray(windows.targets, dtype=np.float64)
        v = tg[:, -1] - tg[:, -2]
        k = np.arange(1, h + 1)[None, :, None]
        mean = tg[:, -1][:, None, :] + k * v[:, None, :] + self.bias_
        r = mean.shape[2]
        base = np.diag(self.step_std_ ** 2)
        for a in range(0, r - 1, 3):  # correlate x and y of each arm
            c = 0.6 * self.step_std_[a] * self.step_std_[a + 1]
            base[a, a + 1] = base[a + 1, a] = c
        cov = (k[0, :, 0] ** 2)[:, None, None] * base + 1e-6 * np.eye(r)
        return TrajectoryForecast(mean, np.broadcast_to(cov, (len(tg), h, r, r)).copy(), self.target_names_)


class CountingPrior(StatePredictor):
    """Training frequencies, tilted by a seeded perturbation; counts its fits (cache tests)."""

    fits = 0

    def __init__(self, alpha: float = 1.0, random_state=None):
        self.alpha = alpha
        self.random_state = random_state

    def fit(self, train, valid=None):
        type(self).fits += 1
        rng = np.random.default_rng(self.random_state)
        p = state_frequencies(train, self.alpha) * rng.uniform(0.5, 1.5, train.n_states)
        self.prior_ = p / p.sum()
        self.state_names_ = tuple(train.state_names)
        return self

    def _predict_states(self, windows, h):
        return StateForecast(np.broadcast_to(self.prior_, (len(windows), h, len(self.prior_))).copy(),
                             self.state_names_)


def _speed(kinematics: np.ndarray) -> np.ndarray:
    """Speed of each row from its own kinematic velocities (columns 3-5 and 13-15): causal."""
    k = np.asarray(kinematics, dtype=np.float64)
    return np.linalg.norm(k[..., 3:6], axis=-1) + np.linalg.norm(k[..., 13:16], axis=-1)


class SpeedEstimator(StateEstimator):
    """Current state from the speed of the current row: per-state Gaussian on speed."""

    def __init__(self, random_state=None):
        self.random_state = random_state

    def fit(self, train, valid=None):
        K = train.n_states
        s = np.concatenate([_speed(t.kinematics) for t in train])
        y = np.concatenate([t.states for t in train])
        self.means_ = np.array([s[y == k].mean() if (y == k).any() else s.mean() for k in range(K)])
        self.std_ = float(s.std()) + 1e-9
        self.prior_ = state_frequencies(train)
        return self

    def _beliefs(self, speed):
        logp = -0.5 * ((speed[..., None] - self.means_) / self.std_) ** 2 + np.log(self.prior_)
        p = np.exp(logp - logp.max(axis=-1, keepdims=True))
        return p / p.sum(axis=-1, keepdims=True)

    def filter_trial(self, trial):
        check_is_fitted(self)
        return self._beliefs(_speed(trial.kinematics))


class JointFake(JointPredictor):
    """Both tasks: :class:`NoisyVelocity` paths and the speed estimator's belief, held."""

    def __init__(self, random_state=None):
        self.random_state = random_state

    def fit(self, train, valid=None):
        self.traj_ = NoisyVelocity(random_state=self.random_state).fit(train)
        self.est_ = SpeedEstimator().fit(train)
        self.state_names_ = tuple(train.state_names)
        return self

    def _predict_trajectory(self, windows, h):
        fc = self.traj_.predict_trajectory(windows, h)
        return TrajectoryForecast(fc.mean, None, fc.target_names)

    def _predict_states(self, windows, h):
        b = self.est_._beliefs(_speed(np.asarray(windows.kinematics)[:, -1]))
        return StateForecast(np.repeat(b[:, None, :], h, axis=1), self.state_names_)


class FailingFor(TrajectoryPredictor):
    """Raises in ``fit`` on the fold that holds out ``user``; a hold predictor otherwise."""

    def __init__(self, user: str = "C"):
        self.user = user

    def fit(self, train, valid=None):
        if self.user not in train.users() and (valid is None or self.user not in valid.users()):
            raise RuntimeError(f"deliberate failure on the fold that holds out user {self.user}")
        self.target_names_ = tuple(train.target_names)
        return self

    def _predict_trajectory(self, windows, h):
        last = np.asarray(windows.targets[:, -1], dtype=np.float64)
        return TrajectoryForecast(np.repeat(last[:, None], h, axis=1), None, self.target_names_)


FAKES = (
    MethodSpec("fake-cv", NoisyVelocity, "constant velocity plus a seeded bias, with covariance",
               presets={"quick": {"bias_mm": 0.2}, "paper": {"bias_mm": 0.1}}),
    MethodSpec("fake-slow", NoisyVelocity, "fake-cv that sleeps in fit",
               presets={"quick": {"delay_s": 0.25}, "paper": {"delay_s": 0.25}}),
    MethodSpec("fake-prior", CountingPrior, "seeded tilted prior that counts its fits"),
    MethodSpec("fake-est", SpeedEstimator, "state from the current speed"),
    MethodSpec("fake-joint", JointFake, "both tasks"),
    MethodSpec("fake-fail", FailingFor, "fails on the fold of user C"),
)


def register_fakes() -> None:
    """Add the fakes to the registry (idempotent), after the real methods."""
    registry.names()
    for spec in FAKES:
        registry.register(spec)


def unregister_fakes() -> None:
    registry.names()  # load the real methods first
    for spec in FAKES:
        registry._REGISTRY.pop(spec.name, None)


@contextlib.contextmanager
def fake_methods():
    """The fakes registered inside the block only."""
    register_fakes()
    try:
        yield
    finally:
        unregister_fakes()
