"""Kalman-filter and IMM trajectory predictors (``kf-cv``, ``kf-ca``, ``kf-singer``, ``kf-imm``).

Each target axis (x1 ... z2) is an independent scalar series with the same motion
model; all axes share the model's parameters, given in **standardized units**: each
axis is divided by its RMS one-step change on the training users
(:func:`~dvbase.kalman.runners.axis_scale`), so one parameter set fits axes that
move at different speeds (on JIGSAWS they differ by a factor of two). The
predictive covariance is diagonal over the axes, shape (N, H, r, r).

``fit`` uses only the users it is given (``train`` and ``valid`` together: a few
noise intensities cannot overfit tens of thousands of windows, and one validation
user alone would make the choice depend on one surgeon's style): the axis scales,
the noise tuning (:mod:`dvbase.kalman.tuning`) and the covariance scale.

What the filter runs over (``filtering=``; not to be confused with an IMM's motion
``modes``):

- ``"window"`` (default): the filter sees only each window's ``t_obs`` observed
  rows, like the learned models, and starts afresh in every window.
- ``"stream"``: the filter runs over the trial's whole past up to the window's
  last observed row (a trial of the causal windows the base class hands over ends
  at its last window's row), as a deployed filter would; a trial is filtered once
  for all its windows. Its state has converged, so it knows more
  about the current velocity than a 2 s window can tell.

Both see no row after the window's last observed one. The input checks (fitted,
horizon, target names) are the base class's (:class:`~dvbase.forecast.Predictor`).
"""

from __future__ import annotations

import numpy as np

from ..data.windows import make_windows
from ..forecast import TRAJECTORY, TrajectoryForecast, TrajectoryPredictor
from . import tuning
from .engine import single_blas_thread
from .models import MODELS, make_model
from .runners import axis_scale, from_series, imm_stream, imm_windows, kf_stream, kf_windows, to_series

FILTERING = ("window", "stream")


def _check_common(est):
    name = type(est).__name__
    if est.filtering not in FILTERING:
        raise ValueError(f"{name}: filtering (what the filter runs over) must be one of {FILTERING}, "
                         f"got {est.filtering!r}; an IMM's motion models are its modes=")
    if est.objective not in tuning.OBJECTIVES:
        raise ValueError(f"{name}: objective must be one of {tuning.OBJECTIVES}, got {est.objective!r}")
    for attr in ("tune_step", "t_obs", "tune_stride"):
        v = getattr(est, attr)
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: {attr} must be an integer >= 1, got {v!r}")


def _stream_series(trials, scale):
    """Whole trials as standardized series, padded to one length with each trial's
    last row (padding comes after every row a window may see, so it changes nothing).

    Returns z (len(trials) r, L) and the row of trial k, axis j: ``k r + j``.
    """
    r = len(scale)
    L = max(len(tr) for tr in trials)
    z = np.empty((len(trials) * r, L))
    for k, tr in enumerate(trials):
        a = np.asarray(tr.targets, dtype=np.float64) / scale  # (T, r)
        z[k * r:(k + 1) * r, :len(tr)] = a.T
        z[k * r:(k + 1) * r, len(tr):] = a[-1][:, None]
    return z


def _window_index(windows, r):
    """Series row and time of every (window, axis), axis-major per window: (N r,) each."""
    series = (windows.trial_index[:, None] * r + np.arange(r)).ravel()
    t = np.repeat(windows.t, r)
    return series, t


class _FilterPredictor(TrajectoryPredictor):
    """What the Kalman and IMM predictors share: scaling, tuning data, forecasting."""

    def _tuning_windows(self, data):
        H = 2 * self.tune_step
        w = make_windows(data, t_obs=self.t_obs, horizon=H, stride=self.tune_stride)
        if len(w) == 0:
            raise ValueError(f"{type(self).__name__}: no training trial has {self.t_obs + H} rows "
                             f"(t_obs = {self.t_obs} plus twice tune_step = {self.tune_step})")
        return w

    def _fit_common(self, train, valid):
        _check_common(self)
        data = train.union(valid)
        if not len(data):
            raise ValueError(f"{type(self).__name__}: no training trials")
        self.target_names_ = tuple(data.target_names)
        self.dt_ = 1.0 / float(data.rate_hz)
        self.axis_scale_ = axis_scale(data)
        return data

    def _tuning_arrays(self, data):
        """Tuning windows as series: observed Z (B, T), futures Y (B, H), and for
        stream mode the whole series z with each window's row and time."""
        w = self._tuning_windows(data)
        Z = to_series(w.targets, self.axis_scale_)
        Y = to_series(w.future_targets, self.axis_scale_)
        if self.filtering == "window":
            return {"Z": Z, "Y": Y}
        series, t = _window_index(w, len(self.axis_scale_))
        return {"Z": Z, "Y": Y, "z": _stream_series(list(data), self.axis_scale_), "series": series, "t": t}

    def _calibrate(self, arrays):
        """Closed-form covariance scale from the tuning windows' forecast errors at
        steps 1 .. 2 tune_step."""
        H = arrays["Y"].shape[1]
        mean, var = self._series_forecast(arrays, H)
        return tuning.forecast_scale(mean - arrays["Y"], var)

    def _predict_arrays(self, windows):
        """The (causal) windows as series: observed Z (N r, T), or for stream mode
        each trial's past, which is what a trial of causal windows holds
        (:meth:`~dvbase.data.Windows.causal`), with every (window, axis)'s row and time."""
        if self.filtering == "window":
            return {"Z": to_series(windows.targets, self.axis_scale_)}
        r = len(self.axis_scale_)
        return {"z": _stream_series(list(windows.trials), self.axis_scale_),
                "series": (windows.trial_index[:, None] * r + np.arange(r)).ravel(),
                "t": np.repeat(windows.t, r)}

    @single_blas_thread
    def _predict_trajectory(self, windows, H) -> TrajectoryForecast:
        """Forecast every (checked, causal) window ``H`` steps ahead.

        Returns
        -------
        TrajectoryForecast
            ``mean`` (N, H, r) in the targets' units, ``cov`` (N, H, r, r), diagonal.
        """
        N, r = len(windows), len(self.axis_scale_)
        mean, var = self._series_forecast(self._predict_arrays(windows), H)
        mean, var = from_series(mean, var * self.cov_scale_, N, self.axis_scale_)
        cov = np.zeros((N, H, r, r))
        idx = np.arange(r)
        cov[:, :, idx, idx] = var
        return TrajectoryForecast(mean, cov, self.target_names_)


class KalmanPredictor(_FilterPredictor):
    """A Kalman filter with one motion model per target axis, noise tuned on the training users.

    Parameters
    ----------
    model : {"cv", "ca", "singer", "hold"}, default "singer"
        Constant velocity, constant acceleration, Singer / damped velocity, or a
        position random walk (see :mod:`dvbase.kalman.models`).
    filtering : {"window", "stream"}, default "window"
        What the filter runs over: each observation window afresh, or the trial's
        whole past (see the module docstring).
    objective : {"mae", "mle"}, default "mae"
        Noise tuning: MAE at ``tune_step`` (the benchmark's measure; the search
        contains ``hold``, so the tuned filter is never worse than ``hold`` on the
        tuning windows) or the innovation log-likelihood (see
        :mod:`dvbase.kalman.tuning`).
    tune_step : int, default 10
        Horizon step of the MAE objective (1 s at 10 Hz); the covariance scale is
        fit over steps 1 .. 2 tune_step.
    t_obs : int, default 20
        Window length the noise is tuned for (the suite's windows).
    tune_stride : int, default 5
        Rows between tuning windows (neighbouring windows share all but one row).
    params : dict, optional
        Fixed model parameters in standardized units (no tuning), e.g.
        ``{"tau": 0.3, "sigma": 3.0, "r": 0.0, "q_pos": 0.0}``.

    Attributes
    ----------
    model_ : MotionModel
        The tuned model (standardized units).
    axis_scale_ : ndarray, shape (r,)
        Each axis's RMS one-step change on the training users (its unit).
    cov_scale_ : float
        Multiplier of every variance of ``model_``: with it the forecast means do
        not change and the predictive covariance is maximum-likelihood (MAE
        objective: from the tuning windows' forecast errors; MLE objective: from
        the innovations, the profiled scale).
    tuning_ : TuningResult or None
        Score of the chosen parameters, ``hold``'s score, how many were tried.
    """

    def __init__(self, model: str = "singer", filtering: str = "window", objective: str = "mae",
                 tune_step: int = 10, t_obs: int = 20, tune_stride: int = 5, params: dict | None = None):
        self.model = model
        self.filtering = filtering
        self.objective = objective
        self.tune_step = tune_step
        self.t_obs = t_obs
        self.tune_stride = tune_stride
        self.params = params

    @single_blas_thread
    def fit(self, train, valid=None):
        if self.model not in MODELS:
            raise ValueError(f"KalmanPredictor: model must be one of {tuple(MODELS)}, got {self.model!r}")
        data = self._fit_common(train, valid)
        arrays = self._tuning_arrays(data)
        step = self.tune_step
        if self.params is not None:
            self.model_ = make_model(self.model, dt=self.dt_, **self.params)
            self.tuning_ = None
        elif self.filtering == "window":
            self.tuning_ = tuning.tune_kf_window(self.model, self.dt_, arrays["Z"], arrays["Y"],
                                                 objective=self.objective, step=step)
            self.model_ = make_model(self.model, dt=self.dt_, **self.tuning_.params)
        else:
            evaluate = tuning.kf_stream_objective(self.model, self.dt_, arrays["z"], arrays["series"],
                                                  arrays["t"], arrays["Y"], self.objective, step)
            self.tuning_ = tuning.coordinate_search(evaluate, tuning.kf_grid(self.model, self.dt_),
                                                    tuning.hold_limit(self.model, self.dt_))
            self.tuning_.hold_score = tuning.hold_score(arrays["Z"], arrays["Y"], step)
            self.model_ = make_model(self.model, dt=self.dt_, **self.tuning_.params)
        if self.objective == "mle":
            self.cov_scale_ = (tuning.kf_profile_scale(self.model_, arrays["Z"]) if self.filtering == "window"
                               else tuning.kf_stream_scale(self.model_, arrays["z"]))
        else:
            self.cov_scale_ = self._calibrate(arrays)
        if self.tuning_ is not None:
            self.tuning_.cov_scale = self.cov_scale_
        return self

    def _series_forecast(self, arrays, H):
        if self.filtering == "window":
            return kf_windows(self.model_, arrays["Z"], H)
        return kf_stream(self.model_, arrays["z"], arrays["series"], arrays["t"], H)


class IMMPredictor(_FilterPredictor):
    """An interacting-multiple-model filter per target axis (default modes hold, CV, CA).

    Parameters
    ----------
    modes : tuple of str, default ("hold", "cv", "ca")
        Distinct motion models (``hold``, ``cv``, ``ca``, ``singer``), the IMM's modes.
    filtering, objective, tune_step, t_obs : see :class:`KalmanPredictor`
    tune_stride : int, default 80
        Rows between tuning windows: an IMM evaluation filters every tuning window,
        so the coordinate search runs on a sparser set than the Kalman filters' grid
        (windows 8 s apart: some 1700 series per fold on JIGSAWS, where a denser set
        changes the chosen parameters' test MAE by less than 1 %).
    params : dict, optional
        Fixed flat parameters (no tuning): ``"hold.q_pos"``, ``"cv.q"``, ``"ca.q"``,
        ``"singer.tau"``, ``"singer.sigma"``, ``"r"``, ``"p_stay"``, ``"v0_std"``,
        ``"a0_std"`` (standardized units).

    Attributes
    ----------
    imm_ : IMMModel
    axis_scale_ : ndarray, shape (r,)
    cov_scale_ : float
        Multiplier of the predictive covariance, from the tuning windows' forecast
        errors (MAE objective; it calibrates the output only, since the IMM's mode
        probabilities depend on the noise level) or 1 (MLE objective).
    tuning_ : TuningResult or None
    """

    def __init__(self, modes: tuple = ("hold", "cv", "ca"), filtering: str = "window", objective: str = "mae",
                 tune_step: int = 10, t_obs: int = 20, tune_stride: int = 80, params: dict | None = None):
        self.modes = modes
        self.filtering = filtering
        self.objective = objective
        self.tune_step = tune_step
        self.t_obs = t_obs
        self.tune_stride = tune_stride
        self.params = params

    @single_blas_thread
    def fit(self, train, valid=None):
        if isinstance(self.modes, str):
            raise ValueError(f"IMMPredictor: modes must be a sequence of motion models such as ('hold', 'cv'), "
                             f"got the string {self.modes!r} (what the filter runs over is filtering=)")
        kinds = tuple(self.modes)
        for k in kinds:
            if k not in tuning.MODE_PARAMS:
                raise ValueError(f"IMMPredictor: unknown mode {k!r}; allowed: {', '.join(tuning.MODE_PARAMS)}")
        data = self._fit_common(train, valid)
        arrays = self._tuning_arrays(data)
        if self.params is not None:
            self.imm_ = tuning.make_imm(kinds, self.dt_, dict(self.params))
            self.tuning_ = None
        else:
            evaluate = tuning.imm_objective(kinds, self.dt_, self.objective, self.tune_step, **arrays)
            self.tuning_ = tuning.coordinate_search(evaluate, tuning.imm_grid(kinds, self.dt_),
                                                    tuning.imm_start(kinds, self.dt_))
            self.tuning_.hold_score = tuning.hold_score(arrays["Z"], arrays["Y"], self.tune_step)
            self.imm_ = tuning.make_imm(kinds, self.dt_, self.tuning_.params)
        self.cov_scale_ = self._calibrate(arrays) if self.objective == "mae" else 1.0
        if self.tuning_ is not None:
            self.tuning_.cov_scale = self.cov_scale_
        return self

    def _series_forecast(self, arrays, H, with_modes=False):
        if self.filtering == "window":
            mean, var, mu = imm_windows(self.imm_, arrays["Z"], H)
        else:
            mean, var, mu = imm_stream(self.imm_, arrays["z"], arrays["series"], arrays["t"], H)
        return (mean, var, mu) if with_modes else (mean, var)

    @single_blas_thread
    def mode_probabilities(self, windows) -> np.ndarray:
        """Mode probabilities after each window's last observation.

        Parameters
        ----------
        windows : dvbase.data.Windows
            N >= 1 observation windows (checked as for :meth:`predict_trajectory`).

        Returns
        -------
        ndarray, shape (N, r, K)
            Per window and target axis, the probability of each of the K ``modes``.
        """
        windows = self._checked(windows, TRAJECTORY)
        _, _, mu = self._series_forecast(self._predict_arrays(windows), 1, with_modes=True)
        return mu.reshape(len(windows), len(self.axis_scale_), -1)
