"""Temperature scaling of state forecasts, fitted on the validation user.

Temperature scaling (Guo et al., "On Calibration of Modern Neural Networks", ICML
2017) recalibrates a classifier's probabilities by one scalar: ``softmax(log p / T)``.
T > 1 softens over-confident forecasts, T < 1 sharpens under-confident ones, and no
T > 0 changes which state is most probable, so accuracy and macro-F1 stay as they
are while the log-loss and the Brier score can only move with the calibration.

As in dynamax, pure functions do the work and an object wraps them:

- :func:`temper`: tempered probabilities, (N, K), or (N, H, K) with one T per step;
- :func:`fit_temperature`: the T > 0 minimising the mean negative log-likelihood of
  labeled states;
- :func:`tempered_log_loss`: that objective.
- :class:`TemperatureScaledPredictor`: a scikit-learn style meta-estimator around any
  state method, fitting one temperature per horizon step (or one for all steps) on
  the validation user's windows.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import log_softmax, logsumexp
from sklearn.base import clone
from sklearn.utils.validation import check_is_fitted

from .data.trial import UNLABELED
from .data.windows import make_windows
from .forecast import ESTIMATE, STATE, TRAJECTORY, Predictor, StateForecast, WrappedEstimator, check_horizon

EPS = 1e-12
"""Probabilities are clipped here before the log, so a zero stays finite under any T."""
LOG_T_BOUNDS = (-3.0, 3.0)
"""Range of log T searched by :func:`fit_temperature` (T from about 0.05 to 20)."""


# ------------------------------------------------------------------ pure functions
def _log_probs(probs) -> np.ndarray:
    p = np.clip(np.asarray(probs, dtype=np.float64), EPS, None)
    return np.log(p / p.sum(axis=-1, keepdims=True))


def _check_temperature(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if not (np.isfinite(T).all() and (T > 0).all()):
        raise ValueError(f"temperatures must be finite and > 0, got {T.tolist()}")
    return T


def temper(probs, T) -> np.ndarray:
    """Tempered probabilities ``softmax(log p / T)`` along the last axis.

    Probabilities are clipped at :data:`EPS` and renormalised before the log. Where
    T == 1 the input is returned unchanged (a copy). For T > 0 the order of the
    states in each row is kept, so the arg-max is unchanged (up to floating-point
    ties between states whose probabilities differ in the last bits).

    Parameters
    ----------
    probs : array_like, shape (N, K) or (N, H, K)
        Rows of non-negative probabilities summing to one.
    T : float or array_like, shape (H,)
        Temperature(s) > 0; an array applies ``T[h]`` to ``probs[:, h]`` (it
        broadcasts as ``T[..., None]`` against ``probs``).

    Returns
    -------
    ndarray, shape (N, K) or (N, H, K)
        Tempered rows, summing to one.
    """
    p = np.asarray(probs, dtype=np.float64)
    T = _check_temperature(T)[..., None]  # one T per row of the last axis
    out = np.exp(log_softmax(_log_probs(p) / T, axis=-1))
    return np.where(T == 1.0, p, out)  # exactly the input where nothing is tempered


def _labeled(probs, y, who: str = "fit_temperature"):
    p = np.asarray(probs, dtype=np.float64)
    y = np.asarray(y)
    if p.ndim != 2 or y.shape != p.shape[:1]:
        raise ValueError(f"{who}: probs must be (N, K) and y (N,), got {p.shape} and {y.shape}")
    K = p.shape[1]
    if (y < UNLABELED).any() or (y >= K).any():
        raise ValueError(f"{who}: states outside -1..{K - 1}")
    lab = y != UNLABELED
    if not lab.any():
        raise ValueError(f"{who}: no labeled states (every y is -1)")
    z = _log_probs(p[lab])
    return z, z[np.arange(len(z)), y[lab]]


def _nll(z, zy, log_t) -> float:
    beta = np.exp(-log_t)  # 1 / T: the objective is convex in it
    return float(np.mean(logsumexp(beta * z, axis=1) - beta * zy))


def tempered_log_loss(probs, y, T=1.0) -> float:
    """Mean negative log-likelihood of the labeled states under ``temper(probs, T)``.

    Parameters
    ----------
    probs : array_like, shape (N, K)
    y : array_like of int, shape (N,)
        True states; -1 (unlabeled) rows are left out.
    T : float, default 1.0
        Temperature > 0.

    Returns
    -------
    float
        Nats per labeled row (probabilities clipped at :data:`EPS`).
    """
    z, zy = _labeled(probs, y, "tempered_log_loss")
    return _nll(z, zy, float(np.log(_check_temperature(T))))


def fit_temperature(probs, y, bounds=LOG_T_BOUNDS, xatol: float = 1e-5) -> float:
    """The temperature minimising :func:`tempered_log_loss` of the labeled states.

    A bounded scalar search (:func:`scipy.optimize.minimize_scalar`) over log T,
    where the objective is unimodal (it is convex in 1 / T). The result is never
    worse than T = 1: when the search does not improve on it, 1.0 is returned.

    Parameters
    ----------
    probs : array_like, shape (N, K)
        Forecast probabilities.
    y : array_like of int, shape (N,)
        True states; -1 (unlabeled) rows are left out.
    bounds : (float, float), default :data:`LOG_T_BOUNDS`
        Range of log T.
    xatol : float, default 1e-5
        Tolerance in log T.

    Returns
    -------
    float
        T > 0.

    Raises
    ------
    ValueError
        Shapes that do not match, states outside -1..K-1, or no labeled row.
    """
    z, zy = _labeled(probs, y)
    lo, hi = map(float, bounds)
    if not lo < hi:
        raise ValueError(f"fit_temperature: bounds must be (low, high) with low < high, got {bounds}")
    res = minimize_scalar(lambda s: _nll(z, zy, s), bounds=(lo, hi), method="bounded",
                          options={"xatol": xatol})
    if not res.fun < _nll(z, zy, 0.0):  # keep T = 1 unless the search beat it
        return 1.0
    return float(np.exp(res.x))


# ------------------------------------------------------------------ the wrapper
class TemperatureScaledPredictor(WrappedEstimator, Predictor):
    """A state method whose forecasts are temperature-scaled on the validation user.

    ``fit(train, valid)`` fits a clone of ``estimator`` on ``(train, valid)``, then
    forecasts the validation user's windows (``make_windows(valid, t_obs, horizon)``)
    and fits, by :func:`fit_temperature`, one temperature per horizon step
    (``per_step=True``) or one for all steps on the labeled future states.
    :meth:`predict_states` returns the estimator's forecast tempered with ``T_h``
    at step h; the arg-max, hence accuracy and macro-F1, is unchanged.

    Everything else passes through unchanged: a joint predictor's trajectory
    forecasts, and a state estimator's current-frame beliefs (:meth:`estimate`,
    :meth:`predict_current`, :meth:`filter_trial`): only the forecast
    probabilities are tempered. ``tasks``, ``oracle`` and ``seeded`` are the
    estimator's.

    The validation user also enters the estimator's fit (as every method of the
    suite is given it), so the temperatures correct the estimator's calibration on
    a user it has seen; they are not a held-out fit.

    Parameters
    ----------
    estimator : Predictor
        Unfitted, with ``"state"`` in its ``tasks``; cloned in ``fit``.
    per_step : bool, default True
        One temperature per horizon step (True) or one for all steps.
    t_obs : int, default 20
        Observed steps of the validation windows (the run's window).
    horizon : int, default 20
        Steps whose temperatures are fitted, H; forecasts may not go further.

    Attributes
    ----------
    estimator_ : Predictor
        The fitted clone of ``estimator``.
    temperature_ : ndarray, shape (H,)
        T_h > 0 of each step (all equal when ``per_step=False``; 1.0 at a step with
        no labeled validation state).
    valid_log_loss_ : dict of str to ndarray
        ``"before"`` and ``"after"``: the validation log-loss per step, shape (H,),
        of the estimator's and the tempered forecasts; ``"n"``: labeled validation
        windows per step, shape (H,).
    state_names_ : tuple of str
        The state vocabulary of the fit.

    Examples
    --------
    >>> from dvbase.markov import HMMPredictor
    >>> ts = TemperatureScaledPredictor(HMMPredictor(), t_obs=20, horizon=20)
    >>> # ts.fit(train, valid).predict_states(windows, 20).probs   # (N, 20, K)
    """

    def __init__(self, estimator, per_step: bool = True, t_obs: int = 20, horizon: int = 20):
        self.estimator = estimator
        self.per_step = per_step
        self.t_obs = t_obs
        self.horizon = horizon

    # ------------------------------------------------ fitting
    def _check_params(self, valid):
        who = type(self).__name__
        name = type(self.estimator).__name__
        if STATE not in self.tasks:
            raise ValueError(f"{who} tempers state forecasts; {name} makes none (tasks={self.tasks})")
        for key in ("t_obs", "horizon"):
            v = getattr(self, key)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{who}: {key} must be a whole number >= 1, got {v!r}")
        if valid is None:
            raise ValueError(f"{who} needs a validation user: temperature scaling fits its temperatures on "
                             "the validation user's windows, and fit was given valid=None")

    def fit(self, train, valid=None):
        """Fit the estimator on ``(train, valid)``, then the temperatures on ``valid``'s windows.

        Parameters
        ----------
        train : TrialSet
            The fold's training users.
        valid : TrialSet
            The validation user(s): required, the temperatures are fitted on their
            windows of ``t_obs + horizon`` rows.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            ``valid`` is None; the estimator makes no state forecasts; or the
            validation user(s) have no labeled window of ``t_obs + horizon`` rows.
        """
        self._check_params(valid)
        t_obs, H = int(self.t_obs), int(self.horizon)
        # check the validation windows before the (possibly long) estimator fit
        w = make_windows(valid, t_obs=t_obs, horizon=H)
        y = np.asarray(w.future_states)  # (N, H)
        if len(w) == 0 or not (y != UNLABELED).any():
            raise ValueError(f"{type(self).__name__}: the validation user(s) {list(valid.users())} have no "
                             f"labeled window of t_obs + horizon = {t_obs + H} rows")
        est = clone(self.estimator).fit(train, valid)
        probs = est.predict_states(w, H).probs  # (N, H, K)
        n = (y != UNLABELED).sum(axis=0)
        if self.per_step:
            T = np.array([fit_temperature(probs[:, h], y[:, h]) if n[h] else 1.0 for h in range(H)])
        else:  # one T for all steps: pool every labeled (window, step)
            T = np.full(H, fit_temperature(probs.reshape(-1, probs.shape[2]), y.reshape(-1)))
        before = [tempered_log_loss(probs[:, h], y[:, h]) if n[h] else np.nan for h in range(H)]
        after = [tempered_log_loss(probs[:, h], y[:, h], T[h]) if n[h] else np.nan for h in range(H)]
        self.estimator_ = est
        self.state_names_ = tuple(getattr(est, "state_names_", valid.state_names))
        self.temperature_ = T
        self.valid_log_loss_ = {"before": np.array(before), "after": np.array(after), "n": n}
        return self

    # ------------------------------------------------ forecasting
    def _fitted(self, task):
        if task not in self.tasks:
            raise TypeError(f"{type(self).__name__} does not do {task!r} (tasks={self.tasks})")
        check_is_fitted(self)
        return self.estimator_

    def predict_states(self, windows, horizon) -> StateForecast:
        """The estimator's state forecast, tempered with ``temperature_[h]`` at step h.

        Parameters
        ----------
        windows : dvbase.data.Windows
            N >= 1 observation windows.
        horizon : int
            Steps to forecast, 1 <= horizon <= H (the fitted ``horizon``).

        Returns
        -------
        StateForecast
            ``probs`` (N, horizon, K), with the estimator's arg-max.
        """
        h = check_horizon(horizon)
        est = self._fitted(STATE)
        H = len(self.temperature_)
        if h > H:
            raise ValueError(f"{type(self).__name__}: horizon {h} > the {H} steps whose temperatures were fitted "
                             f"(fit with horizon >= {h})")
        fc = est.predict_states(windows, h)
        return StateForecast(temper(fc.probs, self.temperature_[:h]), fc.state_names)

    def predict_trajectory(self, windows, horizon):
        """The estimator's trajectory forecast, unchanged (joint predictors).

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
        return self._fitted(TRAJECTORY).predict_trajectory(windows, h)

    def estimate(self, windows) -> np.ndarray:
        """The estimator's current-frame beliefs, unchanged (not tempered).

        Parameters
        ----------
        windows : dvbase.data.Windows
            N >= 1 observation windows.

        Returns
        -------
        ndarray, shape (N, t_obs, K)
        """
        return self._fitted(ESTIMATE).estimate(windows)

    def predict_current(self, windows) -> np.ndarray:
        """The estimator's belief at each window's last observed step, unchanged, shape (N, K)."""
        return self._fitted(ESTIMATE).predict_current(windows)

    def filter_trial(self, trial) -> np.ndarray:
        """The estimator's causal beliefs of every row of ``trial``, unchanged, shape (T, K)."""
        check_is_fitted(self)
        if not callable(getattr(self.estimator_, "filter_trial", None)):
            raise TypeError(f"{type(self.estimator_).__name__} has no filter_trial")
        return self.estimator_.filter_trial(trial)
