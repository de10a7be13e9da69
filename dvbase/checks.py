"""The conformance checker every predictor is run through in a test.

In the spirit of scikit-learn's ``check_estimator``::

    from dvbase.checks import check_predictor
    check_predictor(MyPredictor(random_state=0))

It checks that hyperparameters survive ``clone``, that predicting before ``fit``
raises ``NotFittedError``, that ``fit`` returns self and sets ``_`` attributes, the
shapes and validity of the forecasts, that predicting a subset of windows gives the
same forecasts as predicting all of them, seeded determinism (two fits from clones
give identical forecasts), and **no look-ahead**: replacing everything after a time
t in the test trial (kinematics, targets, states, events, features, video frames)
leaves every forecast made at or before t unchanged.

In a test suite, each check can be its own pytest item, so that a failure names the
check (as scikit-learn's ``parametrize_with_checks``), at the cost of one fit per
predictor all the same::

    from dvbase.checks import parametrize_with_checks

    @parametrize_with_checks([MyPredictor(random_state=0)])
    def test_conforms(check, small_synthetic):
        check(small_synthetic)

:func:`predictor_checks` yields the ``(name, check)`` pairs both are built on.
"""

from __future__ import annotations

import re

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from .data.trial import UNLABELED, Trial, TrialSet
from .data.windows import make_windows
from .forecast import ESTIMATE, STATE, TRAJECTORY, StateForecast, TrajectoryForecast


class ConformanceError(AssertionError):
    """A predictor broke the protocol; the message says which check and how."""


def _fail(name, check, msg):
    raise ConformanceError(f"{name}: check '{check}' failed: {msg}")


class _ScrambledAfter:
    """A frame source that returns noise for frames after ``cutoff_frame``."""

    def __init__(self, source, cutoff_frame: int, seed: int):
        self.source = source
        self.cutoff_frame = int(cutoff_frame)
        self.seed = seed
        self.n_frames, self.frame_size, self.fps = source.n_frames, source.frame_size, source.fps

    def __len__(self):
        return self.n_frames

    def read(self, index):
        index = int(index)
        if index <= self.cutoff_frame:
            return self.source.read(index)
        rng = np.random.default_rng([self.seed, index])
        return rng.integers(0, 256, tuple(self.frame_size) + (3,), dtype=np.uint8)

    def read_many(self, indices):
        for i in sorted(set(int(i) for i in indices)):
            yield i, self.read(i)

    def fingerprint(self):
        return f"scrambled-after-{self.cutoff_frame}-{self.seed}-{self.source.fingerprint()}"


def scramble_after(trial: Trial, cutoff: int, K: int, seed: int = 0) -> Trial:
    """A copy of ``trial`` with every row after ``cutoff`` replaced by noise.

    Parameters
    ----------
    trial : Trial
    cutoff : int
        Last row kept as it is.
    K : int
        Number of states (scrambled labels are drawn from 0..K-1).
    seed : int, default 0
    """
    rng = np.random.default_rng(seed)
    c = int(cutoff) + 1

    def noisy(a):
        a = np.array(a, dtype=np.float64, copy=True)
        scale = np.nanstd(a[:c], axis=0) + 1.0
        a[c:] = rng.normal(0.0, 3.0, a[c:].shape) * scale + np.nanmean(a[:c], axis=0)
        return a

    states = trial.states.copy()
    states[c:] = rng.integers(-1, K, len(states) - c)
    events = None
    if trial.events is not None:
        events = trial.events.copy()
        events[c:] = rng.integers(0, 2, events[c:].shape)
    feats = {n: noisy(f) for n, f in trial.features.items()}
    video = None
    if trial.video is not None:
        video = _ScrambledAfter(trial.video, trial.frame_index[cutoff], seed)
    return trial.replace(kinematics=noisy(trial.kinematics), targets=noisy(trial.targets),
                         states=states, events=events, features=feats, video=video)


def default_check_data(seed: int = 0) -> TrialSet:
    """A small synthetic set for the checker: 3 users, 1 trial each, with video."""
    from .data.synthetic import make_synthetic

    return make_synthetic(n_users=3, trials_per_user=1, seed=seed, cycles=(1, 2), image_size=64)


def _forecasts(pred, windows, horizon):
    out = {}
    if TRAJECTORY in pred.tasks:
        out[TRAJECTORY] = pred.predict_trajectory(windows, horizon)
    if STATE in pred.tasks:
        out[STATE] = pred.predict_states(windows, horizon)
    if ESTIMATE in pred.tasks:
        out[ESTIMATE] = pred.estimate(windows)
    return out


def _arrays(fc) -> list:
    if isinstance(fc, TrajectoryForecast):
        return [fc.mean] + ([] if fc.cov is None else [fc.cov])
    if isinstance(fc, StateForecast):
        return [fc.probs]
    return [np.asarray(fc)]


def _same(a: dict, b: dict, exact: bool, rtol=1e-6, atol=1e-8):
    for task in a:
        for x, y in zip(_arrays(a[task]), _arrays(b[task])):
            if x.shape != y.shape:
                return f"{task}: shapes {x.shape} and {y.shape}"
            if exact and not np.array_equal(x, y):
                return f"{task}: max difference {np.max(np.abs(x - y)):.3g}"
            if not exact and not np.allclose(x, y, rtol=rtol, atol=atol):
                return f"{task}: max difference {np.max(np.abs(x - y)):.3g}"
    return None


CHECKS = ("clone", "not fitted", "fit returns self", "shapes", "batch independence", "no look-ahead",
          "determinism", "no label reading")
"""Every check's name, in the order they run (:func:`predictor_checks` leaves out those that do not apply)."""


class _Run:
    """What the checks of one predictor on one data set share, each computed on first use.

    The fitted clone and its forecasts are made once, so running the checks one by one
    (one pytest item each) fits as often as :func:`check_predictor` does: once, and once
    more for the determinism check. A failure is kept too, so a fit that raises is not
    tried again by every later check.
    """

    def __init__(self, predictor, trials, horizon, t_obs, seed):
        self.predictor, self.name = predictor, type(predictor).__name__
        self.horizon, self.t_obs, self.seed = horizon, t_obs, seed
        self.trials = trials if trials is not None else default_check_data(seed)
        users = self.trials.users()
        if len(users) < 3:
            raise ValueError("check_predictor needs trials of at least 3 users")
        self.train = self.trials.select(users=users[:-2])
        self.valid = self.trials.select(users=users[-2])
        self.test = self.trials.select(users=users[-1])
        self._memo: dict = {}

    def _once(self, key, make):
        if key not in self._memo:
            try:
                self._memo[key] = (True, make())
            except Exception as e:
                self._memo[key] = (False, e)
        ok, value = self._memo[key]
        if not ok:
            raise value
        return value

    def fail(self, check, msg):
        _fail(self.name, check, msg)

    def require_tasks(self):
        if not self.predictor.tasks:
            self.fail("tasks", "declares no tasks")

    @property
    def windows(self):
        def make():
            w = make_windows(self.test, t_obs=self.t_obs, horizon=self.horizon)
            if len(w) < 10:
                raise ValueError("the test trial is too short for the checker's windows")
            return w
        return self._once("windows", make)

    @property
    def fitted(self):
        """``(est, what fit returned, the public attributes ending in '_' right after fit)``."""
        def make():
            est = clone(self.predictor)
            ret = est.fit(self.train, self.valid)
            return est, ret, [k for k in vars(est) if k.endswith("_") and not k.startswith("_")]
        return self._once("fitted", make)

    @property
    def est(self):
        return self.fitted[0]

    @property
    def fc(self):
        return self._once("fc", lambda: _forecasts(self.est, self.windows, self.horizon))


def _check_clone(run):
    # hyperparameters survive clone: __init__ stores them unchanged
    predictor = run.predictor
    try:
        twin = clone(predictor)
    except Exception as e:  # sklearn raises RuntimeError for a mangled parameter
        run.fail("clone", f"{type(e).__name__}: {e}")
    p0, p1 = predictor.get_params(deep=False), twin.get_params(deep=False)
    if set(p0) != set(p1) or any(p0[k] is not p1[k] and repr(p0[k]) != repr(p1[k]) for k in p0):
        run.fail("clone", f"get_params changed from {p0} to {p1}")


def _check_not_fitted(run):
    windows = run.windows
    try:
        _forecasts(clone(run.predictor), windows.subset(slice(0, 2)), run.horizon)
    except NotFittedError:
        pass
    except Exception as e:
        run.fail("not fitted", f"predicting before fit raised {type(e).__name__}, not NotFittedError: {e}")
    else:
        run.fail("not fitted", "predicting before fit did not raise NotFittedError")


def _check_fit_returns_self(run):
    est, ret, attributes = run.fitted
    if ret is not est:
        run.fail("fit returns self", f"fit returned {type(ret).__name__}")
    if not attributes:
        run.fail("fitted attributes", "fit set no attribute ending in '_'")


def _check_shapes(run):
    windows, est, fc, horizon, trials = run.windows, run.est, run.fc, run.horizon, run.trials
    N, K, r = len(windows), trials.n_states, len(trials.target_names)
    if TRAJECTORY in fc:
        t = fc[TRAJECTORY]
        if not isinstance(t, TrajectoryForecast) or t.mean.shape != (N, horizon, r):
            run.fail("shapes", f"trajectory mean {getattr(t, 'mean', t).shape}, expected {(N, horizon, r)}")
        if t.cov is not None:
            if not np.allclose(t.cov, np.swapaxes(t.cov, 2, 3), atol=1e-8):
                run.fail("shapes", "trajectory covariance is not symmetric")
            if np.linalg.eigvalsh(t.cov).min() <= 0:
                run.fail("shapes", "trajectory covariance is not positive definite")
        h2 = max(1, horizon // 2)
        if est.predict_trajectory(windows, h2).mean.shape != (N, h2, r):
            run.fail("shapes", f"horizon {h2} did not give {h2} steps")
    if STATE in fc:
        s = fc[STATE]
        if not isinstance(s, StateForecast) or s.probs.shape != (N, horizon, K):
            run.fail("shapes", f"state probs {getattr(s, 'probs', s).shape}, expected {(N, horizon, K)}")
        if not np.allclose(s.probs.sum(axis=2), 1.0, atol=1e-6):
            run.fail("shapes", "state probabilities do not sum to one")
    if ESTIMATE in fc:
        b = fc[ESTIMATE]
        if b.shape != (N, run.t_obs, K) or not np.allclose(b.sum(axis=2), 1.0, atol=1e-6) or (b < 0).any():
            run.fail("shapes", f"estimate beliefs of shape {b.shape} are not (N, t_obs, K) distributions")


def _check_batch_independence(run):
    windows, fc = run.windows, run.fc
    idx = np.arange(1, len(windows), 3)
    diff = _same({k: (v.subset(idx) if hasattr(v, "subset") else v[idx]) for k, v in fc.items()},
                 _forecasts(run.est, windows.subset(idx), run.horizon), exact=False)
    if diff:
        run.fail("batch independence", f"forecasts of a subset differ from the subset of forecasts: {diff}")


def _check_no_look_ahead(run):
    # scramble the test trial after a cutoff
    windows, fc, test = run.windows, run.fc, run.test
    cutoff = int(windows.t[len(windows) // 2])
    scrambled = TrialSet([scramble_after(test[0], cutoff, run.trials.n_states, run.seed)], test.name,
                         test.state_names)
    w2 = make_windows(scrambled, t_obs=run.t_obs, horizon=run.horizon)
    keep = np.flatnonzero(windows.t <= cutoff)
    a = {k: (v.subset(keep) if hasattr(v, "subset") else v[keep]) for k, v in fc.items()}
    b = _forecasts(run.est, w2.subset(keep), run.horizon)
    diff = _same(a, b, exact=False, rtol=1e-7, atol=1e-9)
    if diff:
        run.fail("no look-ahead", f"changing rows after t = {cutoff} changed forecasts made at t <= {cutoff}: {diff}")


def _check_determinism(run):
    fc = run.fc
    again = clone(run.predictor).fit(run.train, run.valid)
    diff = _same(fc, _forecasts(again, run.windows, run.horizon), exact=True)
    if diff:
        run.fail("determinism", f"two fits with the same seed differ: {diff}")


def _label_tasks(predictor) -> list:
    return [t for t in (STATE, ESTIMATE) if t in predictor.tasks]


def _check_no_label_reading(run):
    # a non-oracle must not read the observed labels
    fc, test, label_tasks = run.fc, run.test, _label_tasks(run.predictor)
    tr = test[0]
    relabeled = TrialSet([tr.replace(states=np.full(len(tr), UNLABELED))], test.name, test.state_names)
    w3 = make_windows(relabeled, t_obs=run.t_obs, horizon=run.horizon)
    unlabeled = _forecasts(run.est, w3, run.horizon)
    diff = _same({t: fc[t] for t in label_tasks}, {t: unlabeled[t] for t in label_tasks}, exact=False)
    if diff:
        run.fail("no label reading", "a non-oracle predictor's state forecast changed when the test "
                 f"labels were removed (set oracle = True if it reads them): {diff}")


_CHECK_FUNCTIONS = dict(zip(CHECKS, (_check_clone, _check_not_fitted, _check_fit_returns_self, _check_shapes,
                                     _check_batch_independence, _check_no_look_ahead, _check_determinism,
                                     _check_no_label_reading)))


def predictor_checks(predictor, *, horizon: int = 5, t_obs: int = 10, seed: int = 0,
                     check_determinism: bool = True):
    """The protocol's checks of one predictor, one at a time (as scikit-learn's generated checks).

    The checks yielded by one call share one context: the predictor is cloned and
    fitted once per data set (and once more by ``determinism``), whichever checks
    run and in whatever order, so one pytest item per check costs what
    :func:`check_predictor` costs. The shared fit is let go once every check has run.

    Parameters
    ----------
    predictor : Predictor
        Unfitted, with its hyperparameters (small ones keep the checks fast).
    horizon, t_obs : int
        Window sizes used.
    seed : int
        Seed of :func:`default_check_data` and of the scrambled rows.
    check_determinism : bool, default True
        Include ``determinism`` (fit twice from clones, require identical forecasts).

    Yields
    ------
    name : str
        One of :data:`CHECKS`: every check but ``determinism`` when it is left out,
        and ``no label reading`` only for a non-oracle that forecasts or estimates states.
    check : callable
        ``check(trials=None)`` runs that check on ``trials`` (a TrialSet of at least 3
        users, the last one the test user and the one before it the validation user;
        :func:`default_check_data` by default) and raises :class:`ConformanceError`
        naming the predictor and the check when it fails.
    """
    names = [n for n in CHECKS
             if (n != "determinism" or check_determinism)
             and (n != "no label reading" or (not getattr(predictor, "oracle", False)
                                              and _label_tasks(predictor)))]
    runs: dict = {}  # the data set's key -> its _Run (the last data set only)
    pending = set(names)

    def run_for(trials):
        key = None if trials is None else id(trials)
        if key not in runs:
            runs.clear()
            runs[key] = _Run(predictor, trials, horizon, t_obs, seed)
        return runs[key]

    def make_check(name):
        def check(trials: TrialSet | None = None) -> None:
            try:
                run = run_for(trials)
                run.require_tasks()
                _CHECK_FUNCTIONS[name](run)
            finally:
                pending.discard(name)
                if not pending:
                    runs.clear()
                    pending.update(names)  # a second round fits again
        check.__name__ = check.__qualname__ = f"check {name!r} of {type(predictor).__name__}"
        return check

    for name in names:
        yield name, make_check(name)


def check_predictor(predictor, trials: TrialSet | None = None, *, horizon: int = 5,
                    t_obs: int = 10, seed: int = 0, check_determinism: bool = True) -> list[str]:
    """Run a predictor through the protocol's checks, in order, stopping at the first failure.

    Parameters
    ----------
    predictor : Predictor
        Unfitted, with its hyperparameters (small ones keep the check fast).
    trials : TrialSet, optional
        At least 3 users; the last user is the test user, the one before it the
        validation user. :func:`default_check_data` by default.
    horizon, t_obs : int
        Window sizes used.
    seed : int
    check_determinism : bool, default True
        Fit twice from clones and require identical forecasts.

    Returns
    -------
    list of str
        The checks that passed.

    Raises
    ------
    ConformanceError
        The first check that failed, naming the predictor and the check.

    See Also
    --------
    predictor_checks, parametrize_with_checks : the same checks one at a time.
    """
    passed = []
    for name, check in predictor_checks(predictor, horizon=horizon, t_obs=t_obs, seed=seed,
                                        check_determinism=check_determinism):
        check(trials)
        passed.append(name)
    return passed


def parametrize_with_checks(predictors, *, ids=None, **options):
    """A pytest decorator that makes each check of each predictor its own test item.

    As scikit-learn's ``parametrize_with_checks``: a failure names the predictor and
    the check (``test_conforms[KalmanPredictor(model='cv')-no-look-ahead]``), and a
    predictor is fitted once for all of its checks (see :func:`predictor_checks`). The
    decorated test takes the argument ``check`` and calls it with the data::

        @parametrize_with_checks([HoldPredictor(), PriorPredictor(alpha=0.5)])
        def test_conforms(check, small_synthetic):
            check(small_synthetic)

    Parameters
    ----------
    predictors : iterable of Predictor, or dict of str to Predictor
        Unfitted predictors; a dict's keys name them in the test ids.
    ids : callable or list of str, optional
        The predictors' names in the test ids (a function of the predictor, or one
        name each); ``repr`` by default.
    **options
        ``horizon``, ``t_obs``, ``seed``, ``check_determinism`` of :func:`predictor_checks`.

    Returns
    -------
    pytest.MarkDecorator
        ``pytest.mark.parametrize("check", ...)`` with one item per check.
    """
    import pytest

    if isinstance(predictors, dict):
        labels, predictors = list(predictors), list(predictors.values())
    else:
        predictors = list(predictors)
        if ids is None:
            labels = [re.sub(r"\s+", "", repr(p)) for p in predictors]
        elif callable(ids):
            labels = [ids(p) for p in predictors]
        else:
            labels = list(ids)
    if len(labels) != len(predictors):
        raise ValueError(f"{len(labels)} ids for {len(predictors)} predictors")
    params = [pytest.param(check, id=f"{label}-{name.replace(' ', '-')}")
              for label, pred in zip(labels, predictors)
              for name, check in predictor_checks(pred, **options)]
    return pytest.mark.parametrize("check", params)
