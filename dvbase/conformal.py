"""Split-conformal prediction regions around any trajectory predictor.

:class:`ConformalPredictor` wraps a :class:`~dvbase.forecast.TrajectoryPredictor`
and rescales its predictive covariance (or, for a point forecaster, makes one) so
that, at each horizon step and for each arm, the ``level`` chi-square ellipsoid of
the forecast is the split-conformal region calibrated on windows the fit did not
see: the validation user's (``calibration="valid"``) or each training user's, from
a clone fitted on the other training users (``calibration="cross"``). The mean
forecast is the wrapped estimator's, unchanged.

Nonconformity score of a window at step h for a group g of targets (an arm's
``x, y, z``, see :func:`dvbase.metrics.arm_groups`; any other target is a group of
its own): the Mahalanobis distance ``sqrt(e' Σ_g^{-1} e)`` of the group's error
under the forecast's marginal covariance of the group, or, without a covariance (or
with ``scale=False``), the Euclidean norm ``|e|`` of the group's error (mm). The
radius ``q[h, g]`` is the conformal quantile of the calibration scores
(:func:`conformal_quantile`).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.stats import chi2
from sklearn.base import clone

from .data.windows import make_windows
from .forecast import TRAJECTORY, TrajectoryForecast, TrajectoryPredictor, WrappedEstimator
from .metrics import arm_groups

CALIBRATIONS = ("valid", "cross")
"""The allowed values of ``ConformalPredictor(calibration=...)``."""

_MIN_RADIUS = 1e-9
# a zero radius (every calibration error exactly zero) would make the covariance
# singular; the floor keeps it positive definite and changes nothing measurable


def check_level(level) -> float:
    """The coverage level as a float, checked to be a number strictly between 0 and 1.

    For a configuration loader to call when it reads the level, before any fit.

    Parameters
    ----------
    level : float
        Nominal coverage, e.g. 0.95.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        ``level`` is not a real number in (0, 1) (booleans, NaN, 0 and 1 included).
    """
    if isinstance(level, bool) or not isinstance(level, numbers.Real) or not 0.0 < float(level) < 1.0:
        raise ValueError(f"conformal level must be a number in (0, 1) (e.g. 0.95), got {level!r}")
    return float(level)


def conformal_rank(n: int, level: float) -> int:
    """The rank ``k = ceil((n + 1) level)`` of the conformal quantile among n scores.

    ``(n + 1) level`` is rounded to 9 decimals before the ceiling, so that a product
    that is a whole number in decimal (``20 * 0.9 = 18``) is not pushed to the next
    rank by the binary representation of ``level``.

    Parameters
    ----------
    n : int
        Number of calibration scores.
    level : float
        Nominal coverage in (0, 1).

    Returns
    -------
    int
        k; the quantile exists when ``k <= n``.
    """
    return int(math.ceil(round((int(n) + 1) * float(level), 9)))


def min_calibration(level: float) -> int:
    """The fewest calibration scores for which the conformal quantile at ``level`` exists.

    Parameters
    ----------
    level : float
        Nominal coverage in (0, 1), e.g. 0.95 (needs 19).

    Returns
    -------
    int
        The smallest n with ``conformal_rank(n, level) <= n``.
    """
    n = max(1, int(math.floor(level / (1.0 - level))) - 1)
    while conformal_rank(n, level) > n:
        n += 1
    return n


def conformal_quantile(scores, level: float) -> float:
    """The split-conformal quantile: the ``ceil((n + 1) level)``-th smallest score.

    With n calibration scores exchangeable with a new one, the new score is at most
    this value with probability at least ``level`` (and less than
    ``level + 1 / (n + 1)`` when there are no ties).

    Parameters
    ----------
    scores : array_like, shape (n,)
        Finite calibration scores.
    level : float
        Nominal coverage in (0, 1).

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Fewer scores than the level needs (the rank exceeds n): the region would be
        unbounded.
    """
    s = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    n, k = len(s), conformal_rank(len(s), level)
    if k > n:
        raise ValueError(f"{n} calibration scores are too few for level {level}: the conformal quantile is "
                         f"the ceil((n + 1) * level) = {k}-th smallest; level {level} needs at least "
                         f"{min_calibration(level)}")
    return float(s[k - 1])


def target_groups(target_names) -> dict:
    """The groups of targets the regions are calibrated for, in column order.

    Parameters
    ----------
    target_names : sequence of str, length r

    Returns
    -------
    dict of str to tuple of int
        ``arm{k}`` -> the columns of ``x{k}, y{k}, z{k}`` (:func:`dvbase.metrics.arm_groups`);
        every other target -> its own column, keyed by its name.
    """
    names = tuple(target_names)
    groups = {f"arm{k}": tuple(cols) for k, cols in arm_groups(names).items()}
    taken = {c for cols in groups.values() for c in cols}
    groups.update({names[j]: (j,) for j in range(len(names)) if j not in taken})
    return dict(sorted(groups.items(), key=lambda kv: min(kv[1])))


def _users(ts) -> str:
    return ", ".join(ts.users()) or "(none)"


def _check_int(name, value):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"ConformalPredictor: {name} must be an integer >= 1, got {value!r}")


class ConformalPredictor(WrappedEstimator, TrajectoryPredictor):
    """Split-conformal regions per horizon step and arm around any trajectory predictor.

    The mean forecast is the wrapped estimator's; the covariance is rescaled (or,
    for a point forecaster, made) so that each group's ``level`` chi-square
    ellipsoid, ``e' Σ'_g^{-1} e <= chi2.ppf(level, d_g)``, is the calibrated
    conformal region at that step (see the module docstring for the scores).

    Guarantee: if the windows of a new user are exchangeable with the calibration
    windows (a new user drawn like the calibration users, at a window drawn at
    random from their windows), a region at step h for group g holds the truth with
    probability at least ``level`` (and, without ties, less than ``level + 1 / (n + 1)``).
    The coverage is marginal: not conditional on the user or on the window (hard
    windows can be under-covered, easy ones over-covered), and it holds for each
    step and group on its own, not for all steps at once (a whole path inside all
    H regions is covered less often).

    It needs calibration windows the fit did not learn from: with ``"valid"``, an
    estimator that learns from ``valid`` too (the Kalman predictors tune on train
    and valid together, learned models stop early on it) makes the scores slightly
    optimistic; with ``"cross"`` the scores are out of sample, but come from fits on
    one user fewer than the final one, so the guarantee holds as far as the fit is
    stable to one more user (cross-validation scores have no worst-case guarantee).

    Parameters
    ----------
    estimator : TrajectoryPredictor
        The unfitted predictor to wrap (cloned in ``fit``).
    level : float, default 0.95
        Nominal coverage in (0, 1).
    calibration : {"valid", "cross"}, default "valid"
        Where the calibration windows come from: the validation user(s) ``fit`` is
        given, or cross-fitting over the training users (for each training user, a
        clone fitted on the others, with the same ``valid``, forecasts its windows; the
        scores of all users are pooled; better with few users, costs one fit per
        training user more).
    scale : bool, default True
        Scores in the units of the estimator's covariance (Mahalanobis distance;
        the region keeps the covariance's shape and cross-arm correlations) where it
        has one; False: Euclidean distances and spherical regions per group.
    t_obs : int, default 20
        Observed rows of a calibration window (the suite's windows).
    horizon : int, default 20
        Steps calibrated; forecasts may be as long or shorter.

    Attributes
    ----------
    estimator_ : TrajectoryPredictor
        The clone fitted on ``train`` and ``valid``; it makes the forecasts.
    groups_ : dict of str to tuple of int
        Group name (``arm1``, ``arm2``, or a target not in an arm) -> its columns,
        in the order of the columns of ``radius_``.
    radius_ : ndarray, shape (H, G)
        Calibrated radius ``q[h, g]``: Mahalanobis units where ``scaled_``, else mm.
    n_calibration_ : ndarray of int, shape (H, G)
        Calibration scores per step and group (windows with a finite truth).
    scaled_ : bool
        Whether the scores were Mahalanobis distances (``scale`` and the estimator
        forecast a covariance).
    calibration_users_ : tuple of str
        The users whose windows were scored.
    target_names_ : tuple of str
        The targets of the fit.
    """

    def __init__(self, estimator, level: float = 0.95, calibration: str = "valid", scale: bool = True,
                 t_obs: int = 20, horizon: int = 20):
        self.estimator = estimator
        self.level = level
        self.calibration = calibration
        self.scale = scale
        self.t_obs = t_obs
        self.horizon = horizon

    # ------------------------------------------------------------------ fit
    def _check_params(self):
        check_level(self.level)
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"ConformalPredictor: calibration must be one of {CALIBRATIONS}, "
                             f"got {self.calibration!r}")
        _check_int("t_obs", self.t_obs)
        _check_int("horizon", self.horizon)
        if TRAJECTORY not in self.tasks or not hasattr(self.estimator, "predict_trajectory"):
            raise TypeError(f"ConformalPredictor: the estimator {type(self.estimator).__name__} makes no "
                            f"trajectory forecasts (tasks={self.tasks}); wrap a TrajectoryPredictor")

    def fit(self, train, valid=None):
        """Fit the wrapped estimator and calibrate its regions.

        Parameters
        ----------
        train : TrialSet
            The training users; ``estimator_`` is fitted on them (and ``valid``).
        valid : TrialSet, optional
            Validation user(s): the calibration windows of ``calibration="valid"``.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            A bad ``level``, ``calibration``, ``t_obs`` or ``horizon``; no calibration
            windows (the message names the users and the window length); too few
            calibration windows for the level at some step and group.
        TypeError
            The estimator makes no trajectory forecasts.
        """
        self._check_params()
        length = f"{self.t_obs} + {self.horizon} rows"
        if self.calibration == "valid":
            if valid is None or not len(valid):
                raise ValueError(f"conformal calibration: calibration='valid' but no validation user was given "
                                 f"(valid is None or empty); it needs a validation user with a window of {length}, "
                                 f"or calibration='cross' over the training user(s) {_users(train)}")
            windows = make_windows(valid, self.t_obs, self.horizon)
            if len(windows) == 0:
                raise ValueError(f"conformal calibration: validation user(s) {_users(valid)} have no window "
                                 f"of {length}")
            estimator = clone(self.estimator).fit(train, valid)
            scaled, scores = self._score(estimator, windows)
            users = valid.users()
        else:
            scaled, scores, users = self._cross_scores(train, valid)
            estimator = clone(self.estimator).fit(train, valid)
        names = tuple(getattr(estimator, "target_names_", train.target_names))
        groups = target_groups(names)
        radius, n = self._radii(scores, list(groups), users)
        # fitted attributes only once everything succeeded: a failed fit leaves the wrapper unfitted
        self.estimator_ = estimator
        self.target_names_ = names
        if hasattr(estimator, "state_names_"):
            self.state_names_ = tuple(estimator.state_names_)
        self.groups_ = groups
        self.scaled_ = scaled
        self.calibration_users_ = tuple(users)
        self.radius_, self.n_calibration_ = radius, n
        return self

    def _cross_scores(self, train, valid):
        """Pooled scores of every training user's windows, each forecast by a clone fitted on the others.

        Each clone is given the fold's ``valid`` as the final fit is (a learned model
        stops early on it, a filter tunes on it too), so it differs from the final fit
        by one training user only; without it a learned clone would draw its own
        validation user from the remaining training users and train on one user fewer.
        """
        users = train.users()
        length = f"{self.t_obs} + {self.horizon} rows"
        if len(users) < 2:
            raise ValueError(f"conformal calibration: calibration='cross' needs at least 2 training users, "
                             f"got {_users(train)} (windows of {length})")
        parts, scaled_by_user, scored = [], [], []
        for u in users:
            windows = make_windows(train.select(users=u), self.t_obs, self.horizon)
            if len(windows) == 0:
                continue  # a user too short to score is still in the others' fits
            est = clone(self.estimator).fit(train.select(exclude=u), valid)
            scaled, scores = self._score(est, windows)
            parts.append(scores)
            scaled_by_user.append(scaled)
            scored.append(u)
        if not parts:
            raise ValueError(f"conformal calibration: training user(s) {_users(train)} have no window of {length}")
        if len(set(scaled_by_user)) > 1:
            raise ValueError("conformal calibration: the cross-fitted clones of "
                             f"{type(self.estimator).__name__} forecast a covariance for some users only")
        return scaled_by_user[0], np.concatenate(parts, axis=0), scored

    def _score(self, estimator, windows):
        """Nonconformity scores of the windows' forecasts, shape (N, H, G), NaN where the truth is missing."""
        fc = estimator.predict_trajectory(windows, self.horizon)
        scaled = bool(self.scale) and fc.cov is not None
        groups = target_groups(windows.target_names)
        e = np.asarray(windows.future_targets, dtype=np.float64) - fc.mean  # (N, H, r)
        out = np.empty(e.shape[:2] + (len(groups),))
        for j, (name, cols) in enumerate(groups.items()):
            cols = list(cols)
            eg = e[:, :, cols]
            ok = np.isfinite(eg).all(axis=2)
            eg = np.where(ok[..., None], eg, 0.0)
            if scaled:
                sigma = fc.cov[:, :, cols][:, :, :, cols]  # the group's marginal covariance (N, H, d, d)
                try:
                    L = np.linalg.cholesky(sigma)
                except np.linalg.LinAlgError:
                    raise ValueError(f"conformal calibration: {type(estimator).__name__}'s covariance of "
                                     f"{name} is not positive definite") from None
                # |L^{-1} e| = sqrt(e' Σ^{-1} e)
                s = np.linalg.norm(np.linalg.solve(L, eg[..., None])[..., 0], axis=2)
            else:
                s = np.linalg.norm(eg, axis=2)
            out[:, :, j] = np.where(ok, s, np.nan)
        return scaled, out

    def _radii(self, scores, names, users):
        """Conformal radius and number of scores per step and group, each shape (H, G)."""
        H, G = scores.shape[1:]
        radius, n = np.empty((H, G)), np.zeros((H, G), dtype=np.int64)
        for h in range(H):
            for g in range(G):
                s = scores[:, h, g]
                s = s[np.isfinite(s)]
                n[h, g] = len(s)
                try:
                    radius[h, g] = conformal_quantile(s, self.level)
                except ValueError as e:
                    raise ValueError(f"conformal calibration at step {h + 1}, {names[g]} (users "
                                     f"{', '.join(users)}): {e}") from None
        return radius, n

    # -------------------------------------------------------------- predict
    def _scales(self, horizon):
        """Per-step, per-target factor ``q / sqrt(chi2.ppf(level, d_g))``, shape (horizon, r)."""
        r = len(self.target_names_)
        s = np.empty((horizon, r))
        q = np.maximum(self.radius_[:horizon], _MIN_RADIUS)
        for g, cols in enumerate(self.groups_.values()):
            s[:, list(cols)] = (q[:, g] / math.sqrt(chi2.ppf(self.level, len(cols))))[:, None]
        return s

    def _predict_trajectory(self, windows, horizon) -> TrajectoryForecast:
        """The estimator's mean and the calibrated covariance, ``cov`` (N, horizon, r, r)."""
        H = self.radius_.shape[0]
        if horizon > H:
            raise ValueError(f"ConformalPredictor: calibrated for {H} steps (horizon={H}), asked for {horizon}; "
                             f"fit with horizon >= {horizon}")
        fc = self.estimator_.predict_trajectory(windows, horizon)
        s = self._scales(horizon)  # (horizon, r)
        if self.scaled_:
            if fc.cov is None:
                raise ValueError(f"ConformalPredictor: {type(self.estimator_).__name__} forecast a covariance "
                                 "when calibrated but none now")
            # S Σ S: each group's ellipsoid scaled to the calibrated radius, correlations kept
            cov = fc.cov * s[None, :, :, None] * s[None, :, None, :]
        else:
            r = s.shape[1]
            block = np.zeros((horizon, r, r))
            for cols in self.groups_.values():
                cols = list(cols)
                block[:, cols, cols] = s[:, cols] ** 2
            cov = np.broadcast_to(block, (len(fc),) + block.shape).copy()
        return TrajectoryForecast(fc.mean, cov, fc.target_names)

    def _predict_states(self, windows, horizon):
        """The wrapped (joint) estimator's state forecast, unchanged."""
        return self.estimator_.predict_states(windows, horizon)

    def _estimate(self, windows):
        """The wrapped estimator's beliefs, unchanged, shape (N, t_obs, K)."""
        return self.estimator_.estimate(windows)


__all__ = ["CALIBRATIONS", "ConformalPredictor", "check_level", "conformal_quantile", "conformal_rank",
           "min_calibration", "target_groups"]
