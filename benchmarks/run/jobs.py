"""One job of a run: fit one method on one LOUO fold, forecast the held-out user, score.

:func:`run_job` is a pure function of its arguments (a :class:`Job`, the fold's
data and the cache folder) that returns a :class:`JobResult` and writes nothing but
the model cache, so the same job runs unchanged in this process, in a joblib
worker or on a Dask worker; the driver writes the results.

Besides the metric rows a job keeps a small sample of its predictions for the
report's figures: for the first test trial, the state predicted 1 s ahead (and the
current-frame recognition of an estimator) at every window, and for one window of
that trial the forecast path with its covariance.
"""

from __future__ import annotations

import copy
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from dvbase.data import make_windows
from dvbase.data.tasks import with_vocabulary
from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY
from dvbase.metrics import (SEQUENCE_METRICS, classification_scores, reliability_bins, sequence_scores, state_scores,
                            trajectory_scores)

from ..pooling import (choose_on_validation, mask_to_task, training_data, validation_scores,
                      validation_windows)
from .cache import ModelCache

SAMPLE_STEP_S = 1.0
"""Lead time of the sampled state sequence (the paper's Fig. 6 is at 1 s)."""


@dataclass(frozen=True)
class Job:
    """What one job runs.

    Attributes
    ----------
    method : str
    fold : str
        The held-out user.
    factory : callable
        Builds the predictor from ``params`` (shipped with the job, so a worker
        needs no registry).
    params : dict
        Constructor arguments: the preset's hyperparameters, overrides, and the
        run's ``random_state`` / ``device`` where the predictor has them.
    cache_key : str
    dataset : str
        Dataset name written in every row.
    t_obs : int
    horizons : tuple of int
    code : str
        Fingerprint of the library code (recorded with the result).
    seed : int or None
        The ``random_state`` of this job when its method runs once per seed
        (``--seeds``; written in the rows' ``seed`` column); None otherwise.
    train_tasks : tuple of str
        Other tasks whose training-user trials the fit adds (:mod:`benchmarks.pooling`);
        empty: the target task only.
    choices : tuple of (str, tuple of str, str)
        ``(label, other tasks, cache key)`` of each training set to fit and choose
        among on the validation user, per forecast kind (``train_tasks = "choose"``);
        empty: no choice.
    unseen : bool
        The fit sees the :attr:`train_tasks` alone, never the target task
        (``train_tasks = "unseen"``).
    """

    method: str
    fold: str
    factory: Callable
    params: dict
    cache_key: str
    dataset: str
    t_obs: int
    horizons: tuple
    code: str = ""
    seed: int | None = None
    train_tasks: tuple = ()
    choices: tuple = ()
    unseen: bool = False

    @property
    def name(self) -> str:
        """``method/fold`` (``method/fold/seedK`` for a seeded job), as the logs and the manifest name a job."""
        return job_name(self.method, self.fold, self.seed)

    def fits(self) -> tuple:
        """The fits the job makes: ``((label, other tasks, cache key), ...)``.

        One fit, on the target task plus :attr:`train_tasks`, unless :attr:`choices`
        lists candidates to choose among on the validation user
        (:mod:`benchmarks.pooling`).
        """
        return self.choices or ((None, self.train_tasks, self.cache_key),)


def job_name(method: str, fold: str, seed: int | None = None) -> str:
    """``method/fold``, or ``method/fold/seedK`` for a job of seed K.

    Parameters
    ----------
    method, fold : str
    seed : int, optional
    """
    return f"{method}/{fold}" if seed is None else f"{method}/{fold}/seed{seed}"


@dataclass
class FoldData:
    """The trials of one fold: training users, the validation user, the held-out user.

    Attributes
    ----------
    train : TrialSet
    valid : TrialSet or None
    test : TrialSet
    others : dict of str to TrialSet, optional
        Other tasks' trials of every user but the held-out and the validation one,
        for jobs that train across tasks (None when none does).
    valid_others : dict of str to TrialSet, optional
        The validation user's trials of the other tasks, where an ``unseen`` fit
        validates.
    """

    train: object
    valid: object
    test: object
    others: dict | None = None
    valid_others: dict | None = None


@dataclass
class JobResult:
    """What a job hands back: metric rows, the prediction sample, or the traceback.

    Attributes
    ----------
    method, fold : str
    rows : list of dict, optional
        Metric rows (the columns of ``metrics.csv``).
    sample : dict, optional
        Arrays for the figures (:func:`prediction_sample`).
    error : str, optional
        The traceback when the job failed.
    info : dict
        Timings, cache hit, fitted summary.
    seed : int or None
        The job's seed (:attr:`Job.seed`).
    """

    method: str
    fold: str
    rows: list | None = None
    sample: dict | None = None
    error: str | None = None
    info: dict = field(default_factory=dict)
    seed: int | None = None

    @property
    def name(self) -> str:
        """``method/fold`` (``method/fold/seedK`` for a seeded job)."""
        return job_name(self.method, self.fold, self.seed)

    @property
    def ok(self) -> bool:
        """The job finished without an error."""
        return self.error is None


def fitted_predictor(job: Job, data: FoldData, cache: ModelCache, key: str | None = None):
    """The job's predictor fitted on ``data.train`` (or loaded from the cache).

    Parameters
    ----------
    job : Job
    data : FoldData
    cache : ModelCache
    key : str, optional
        The cache key of this fit (default ``job.cache_key``).

    Returns
    -------
    predictor, str
        ``"hit"``, ``"miss"`` or ``"off"`` (no cache).
    """
    key = job.cache_key if key is None else key
    # a fresh copy of every parameter, so that jobs never share an estimator object
    # (as they do not when a worker unpickles its job)
    pred = job.factory(**copy.deepcopy(job.params))
    cached = cache.load(key, pred)
    if cached is not None:
        return cached, "hit"
    pred.fit(data.train, data.valid)
    if cache.root is None:
        return pred, "off"
    cache.save(key, pred)
    return pred, "miss"


def forecast_all(pred, windows, horizon: int) -> dict:
    """Every forecast the predictor makes for ``windows``, keyed by task.

    Parameters
    ----------
    pred : Predictor
        Fitted.
    windows : Windows
    horizon : int

    Returns
    -------
    dict
        ``trajectory``: TrajectoryForecast (N, horizon, r); ``state``: StateForecast
        (N, horizon, K); ``estimate``: beliefs at the last observed step (N, K).
    """
    out = {}
    if TRAJECTORY in pred.tasks:
        out[TRAJECTORY] = pred.predict_trajectory(windows, horizon)
    if STATE in pred.tasks:
        out[STATE] = pred.predict_states(windows, horizon)
    if ESTIMATE in pred.tasks:
        out[ESTIMATE] = np.asarray(pred.predict_current(windows))
    return out


def sample_step(rate_hz: float, horizon: int) -> int:
    """The horizon step of :data:`SAMPLE_STEP_S` (1 s) at ``rate_hz``, within 1..``horizon``.

    Parameters
    ----------
    rate_hz : float
    horizon : int
        Steps forecast.
    """
    return min(max(1, int(round(SAMPLE_STEP_S * rate_hz))), int(horizon))


def trial_windows(windows, k: int) -> np.ndarray:
    """Indices of trial ``k``'s windows in time order, shape (n,).

    Parameters
    ----------
    windows : Windows
    k : int
        A value of ``windows.trial_index``.
    """
    sel = np.flatnonzero(windows.trial_index == k)
    return sel[np.argsort(windows.t[sel], kind="stable")]


def score_forecasts(windows, forecasts: dict, horizons, dataset: str, method: str, fold: str) -> list[dict]:
    """Tidy metric rows (the columns of ``metrics.csv``) of one job's forecasts.

    Estimators are scored on the current frame, horizon step 0.

    The sequence metrics of :func:`dvbase.metrics.sequence_scores` (``edit``,
    ``f1_10``, ``f1_25``, ``f1_50``, variable ``state``) are computed per test trial
    on its windows in time order (``windows.trial_index``, ``windows.t``) and
    averaged over the trials with a labeled frame, each trial weighing the same;
    their ``n`` is that number of trials. An estimator's sequence is its
    current-frame recognitions (the argmax of its beliefs, step 0) against the
    true current states; a state forecaster's is its predictions at the step
    :func:`prediction_sample` plots (the 1 s step, at most the longest horizon),
    made at t for t + step, against the truth at t + step, written only when that
    step is one of ``horizons``. Frames of unlabeled truth are removed from both
    sequences before they are cut into segments.

    Parameters
    ----------
    windows : Windows
    forecasts : dict
        :func:`forecast_all` of the windows.
    horizons : sequence of int
        Steps scored.
    dataset, method, fold : str
        Written in every row.

    Raises
    ------
    ValueError
        A forecast that cannot be scored (e.g. a covariance that is not positive
        definite), with the method and fold named.
    """
    rows = []

    def add(task, scores):
        rows.extend({"dataset": dataset, "method": method, "task": task, "fold": fold, **r} for r in scores)

    def sequence_rows(pred, true, step, seconds):
        # per trial in time order, then the mean over the trials with a labeled frame (n = trials)
        per_trial = []
        for k in np.unique(windows.trial_index):
            sel = trial_windows(windows, k)
            sc = sequence_scores(pred[sel], true[sel])
            if sc["n"]:
                per_trial.append(sc)
        return [{"horizon_step": int(step), "horizon_s": float(seconds), "variable": "state", "metric": m,
                 "value": float(np.mean([sc[m] for sc in per_trial])), "n": len(per_trial)}
                for m in SEQUENCE_METRICS] if per_trial else []

    try:
        if TRAJECTORY in forecasts:
            add(TRAJECTORY, trajectory_scores(windows, forecasts[TRAJECTORY], list(horizons)))
        if STATE in forecasts:
            add(STATE, state_scores(windows, forecasts[STATE], list(horizons)))
            probs = forecasts[STATE].probs
            step = sample_step(windows.rate_hz, probs.shape[1])
            if step in set(int(h) for h in horizons):
                add(STATE, sequence_rows(probs[:, step - 1].argmax(axis=1),
                                         np.asarray(windows.future_states[:, step - 1]), step,
                                         round(step / windows.rate_hz, 6)))
        if ESTIMATE in forecasts:
            sc = classification_scores(windows.states[:, -1], forecasts[ESTIMATE])
            if sc["n"]:  # every metric classification_scores gives (accuracy, ..., ece, log_loss)
                add(ESTIMATE, [{"horizon_step": 0, "horizon_s": 0.0, "variable": "state", "metric": m,
                                "value": float(v), "n": sc["n"]} for m, v in sc.items() if m != "n"])
            add(ESTIMATE, sequence_rows(np.asarray(forecasts[ESTIMATE]).argmax(axis=1),
                                        np.asarray(windows.states[:, -1]), 0, 0.0))
    except ValueError as e:
        raise ValueError(f"{method} on fold {fold}: {e}") from e
    return rows


def sample_window(windows, sel: np.ndarray) -> int:
    """The window of ``sel`` to plot: the one at the 90th percentile of true displacement.

    Chosen from the data alone (the same window for every method), so that the plot
    shows real motion rather than a pause; the truth is used only to pick it.

    Parameters
    ----------
    windows : Windows
    sel : ndarray of int, shape (n,)
        Candidate windows (one trial's).
    """
    fut = np.asarray(windows.future_targets[sel, -1], dtype=np.float64)
    now = np.asarray(windows.targets[sel, -1], dtype=np.float64)
    disp = np.nan_to_num(np.linalg.norm(fut - now, axis=1), nan=-1.0)
    order = np.argsort(disp, kind="stable")
    return int(sel[order[int(0.9 * (len(order) - 1))]])


def prediction_sample(windows, forecasts: dict, rate_hz: float) -> dict:
    """Arrays of one sample test trial for the report's figures.

    Parameters
    ----------
    windows : Windows
        The held-out user's windows.
    forecasts : dict
        :func:`forecast_all` of them.
    rate_hz : float

    Returns
    -------
    dict of ndarray
        ``trial_id``, ``rate_hz``; with states: ``state_step`` (steps ahead),
        ``state_t`` (row predicted), ``state_true``, ``state_pred``, ``state_conf``, and
        ``rel_count``, ``rel_conf``, ``rel_correct`` (n_bins,): the reliability bins of
        every window's state forecast at that step (:func:`dvbase.metrics.reliability_bins`);
        with an estimator: ``estimate_t``, ``estimate_true``, ``estimate_pred``; with
        trajectories: ``traj_t``, ``traj_observed`` (t_obs, r), ``traj_true`` (H, r),
        ``traj_mean`` (H, r), optional ``traj_cov`` (H, r, r), ``target_names``.
    """
    if len(windows) == 0:
        return {}
    k0 = int(windows.trial_index.min())
    sel = trial_windows(windows, k0)
    out = {"trial_id": np.array(windows.trials[k0].trial_id), "rate_hz": np.array(float(rate_hz))}
    if STATE in forecasts:
        probs = forecasts[STATE].probs
        step = sample_step(rate_hz, probs.shape[1])
        out.update(state_step=np.array(step), state_t=windows.t[sel] + step,
                   state_true=np.asarray(windows.future_states[sel, step - 1]),
                   state_pred=probs[sel, step - 1].argmax(axis=1),
                   state_conf=probs[sel, step - 1].max(axis=1))
        # every window's, not only the sample trial's: the folds' bins add up to a reliability diagram
        bins = reliability_bins(np.asarray(windows.future_states[:, step - 1]), probs[:, step - 1])
        out.update(rel_count=bins.count, rel_conf=bins.confidence, rel_correct=bins.correct)
    if ESTIMATE in forecasts:
        b = forecasts[ESTIMATE]
        out.update(estimate_t=windows.t[sel], estimate_true=np.asarray(windows.states[sel, -1]),
                   estimate_pred=b[sel].argmax(axis=1))
    if TRAJECTORY in forecasts:
        fc = forecasts[TRAJECTORY]
        i = sample_window(windows, sel)
        out.update(traj_t=np.array(int(windows.t[i])),
                   traj_observed=np.asarray(windows.targets[i], dtype=np.float64),
                   traj_true=np.asarray(windows.future_targets[i, :fc.horizon], dtype=np.float64),
                   traj_mean=fc.mean[i], target_names=np.array(windows.target_names))
        if fc.cov is not None:
            out["traj_cov"] = fc.cov[i]
    return out


def training_curves(pred) -> list:
    """The training histories of a fitted learned predictor, one per trained net (ensemble member).

    Parameters
    ----------
    pred : Predictor

    Returns
    -------
    list of dict
        :meth:`davincinet.training.FitHistory.to_dict` of ``histories_`` (or of
        ``history_``); empty for a predictor that trains no net.
    """
    hists = getattr(pred, "histories_", None) or [getattr(pred, "history_", None)]
    return [h.to_dict() for h in hists if hasattr(h, "to_dict")]


CHOICES = ("angles_", "positions_", "sources_")
"""Fitted attributes that hold an input option chosen on the validation user among candidates."""


def validation_choices(pred) -> dict:
    """The input options a fitted predictor (and its state estimator) chose among candidates.

    Parameters
    ----------
    pred : Predictor

    Returns
    -------
    dict
        ``{"angles": "drop", "estimator.positions": True}`` for a daVinciNet model given
        ``angles=("drop", "sincos")`` and an estimator given ``positions=("relative", True)``;
        only options given as a tuple of candidates, so empty for most methods.
    """
    out = {}
    for prefix, obj in (("", pred), ("estimator.", getattr(pred, "estimator_", None))):
        for attr in CHOICES if obj is not None else ():
            if hasattr(obj, attr) and isinstance(getattr(obj, attr[:-1], None), tuple):
                out[prefix + attr[:-1]] = getattr(obj, attr)
    return out


def run_job(job: Job, data: FoldData, cache_dir=None) -> JobResult:
    """Fit (or load), forecast every window of the held-out user, score every horizon.

    Never raises for a failing method: the traceback comes back in ``error``.

    Parameters
    ----------
    job : Job
    data : FoldData
    cache_dir : str or Path, optional
        The model cache (none by default).

    Returns
    -------
    JobResult
    """
    t0 = time.perf_counter()
    info = {"host": socket.gethostname(), "pid": os.getpid(), "code": job.code}
    try:
        cache = ModelCache(cache_dir)
        fits, hits = {}, []
        for label, others, key in job.fits():
            train, valid = training_data(data.train, data.valid, [data.others[t] for t in others],
                                         unseen=job.unseen,
                                         valid_others=[v for t, v in (data.valid_others or {}).items()
                                                       if t in others])
            pred, hit = fitted_predictor(job, FoldData(train, valid, data.test), cache, key)
            fits[label] = (pred, train.state_names)
            hits.append(hit)
        info["cache"] = hits[0] if len(set(hits)) == 1 else "miss"
        t1 = time.perf_counter()
        horizon = max(job.horizons)
        windows = make_windows(data.test, t_obs=job.t_obs, horizon=horizon)
        if len(windows) == 0:
            raise ValueError(f"user {job.fold} has no window of {job.t_obs} + {horizon} rows")

        def forecast(label, trials, w):
            # in the fit's vocabulary (the union of the pooled tasks'), then cut to the target task's
            fitted, vocab = fits[label]
            if vocab == trials.state_names:
                return forecast_all(fitted, w, horizon)
            w = make_windows(with_vocabulary(trials, vocab), t_obs=job.t_obs, horizon=horizon)
            return mask_to_task(forecast_all(fitted, w, horizon), trials.n_states, trials.state_names)

        kinds = [k for k in (TRAJECTORY, STATE, ESTIMATE) if k in next(iter(fits.values()))[0].tasks]
        chosen = {k: next(iter(fits)) for k in kinds}
        if len(fits) > 1:  # train_tasks = "choose": per forecast kind, the better fit on the validation user
            vw = validation_windows(data.valid, job.t_obs, horizon)
            scores = {lb: validation_scores(forecast(lb, data.valid, vw), vw) for lb in fits} if vw else {}
            chosen = choose_on_validation(scores, kinds) if scores else chosen
            info["train_tasks_scores"] = scores
        pred = fits[chosen[kinds[0]]][0] if kinds else next(iter(fits.values()))[0]
        training = training_curves(pred)
        if training:
            info["training"] = training
        choices = validation_choices(pred)
        if len(fits) > 1:
            choices.update({f"train_tasks.{k}": lb for k, lb in chosen.items()})
        if choices:
            info["chosen"] = choices
        forecasts = {}
        for lb in dict.fromkeys(chosen.values()) if kinds else ():
            fc = forecast(lb, data.test, windows)
            forecasts.update({k: fc[k] for k in kinds if chosen[k] == lb})
        t2 = time.perf_counter()
        rows = score_forecasts(windows, forecasts, job.horizons, job.dataset, job.method, job.fold)
        if job.seed is not None:
            for r in rows:
                r["seed"] = job.seed
        sample = prediction_sample(windows, forecasts, data.test.rate_hz)
        t3 = time.perf_counter()
        info.update(fit_s=round(t1 - t0, 3), predict_s=round(t2 - t1, 3), score_s=round(t3 - t2, 3),
                    total_s=round(t3 - t0, 3), n_windows=len(windows))
        return JobResult(job.method, job.fold, rows=rows, sample=sample, info=info, seed=job.seed)
    except Exception as e:
        info["total_s"] = round(time.perf_counter() - t0, 3)
        error = traceback.format_exc()
        if job.seed is not None:  # the last line, which summary.md shows, names the seed too
            error += (f"job {job.name} failed (method {job.method}, fold {job.fold}, seed {job.seed}): "
                      f"{type(e).__name__}: {e}\n")
        return JobResult(job.method, job.fold, error=error, info=info, seed=job.seed)
