"""The split-conformal wrapper: the quantile rule (parity with crepes), coverage, the
calibrated covariance, cross-fitting, bad input and the protocol."""

from fractions import Fraction
import math
import warnings

import numpy as np
import pytest
from crepes import ConformalRegressor
from scipy.stats import chi2
from sklearn.base import clone

from dvbase.checks import check_predictor, parametrize_with_checks
from dvbase.conformal import (ConformalPredictor, check_level, conformal_quantile, conformal_rank,
                              min_calibration, target_groups)
from dvbase.data import Trial, TrialSet, make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.forecast import JointPredictor, TrajectoryForecast, TrajectoryPredictor
from dvbase.kalman import KalmanPredictor
from dvbase.reference import HoldPredictor, PriorPredictor

TARGETS = ("x1", "y1", "z1", "x2", "y2", "z2", "w")  # two arms and a target of its own
STEPS = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 0.5)  # per-target random-walk step (mm)
T_OBS, H = 10, 5


def walk(users, trials, rows, seed, names=TARGETS, steps=STEPS, varying=False, nan_tail=0):
    """Random-walk targets: every window's errors are drawn alike (exchangeable windows).

    ``varying`` modulates the step size over time (heteroscedastic errors); ``nan_tail``
    makes the last rows of arm 1 missing (only ever a future truth, never observed).
    """
    rng = np.random.default_rng(seed)
    out = []
    for u in users:
        for k in range(trials):
            sd = np.asarray(steps, dtype=float)[None, :] * np.ones((rows, 1))
            if varying:
                sd = sd * (0.2 + 2.0 * np.abs(np.sin(np.arange(rows) / 40.0 + k)))[:, None]
            y = np.cumsum(rng.normal(size=(rows, len(names))) * sd, axis=0)
            if nan_tail:
                y[rows - nan_tail:, :3] = np.nan
            out.append(Trial(f"{u}{k:03d}", u, 10.0, np.zeros((rows, 1)), ("k",), y, names,
                             np.zeros(rows, dtype=int), missing_ok=bool(nan_tail)))
    return TrialSet(out, "walk", ("S",))


class SpreadHold(TrajectoryPredictor):
    """Hold, with a per-window variance: ``h`` times the window's mean squared step (heteroscedastic)."""

    def fit(self, train, valid=None):
        self.target_names_ = tuple(train.target_names)
        return self

    def _predict_trajectory(self, windows, h):
        tg = np.asarray(windows.targets, dtype=np.float64)
        v = np.mean(np.diff(tg, axis=1) ** 2, axis=1) + 1e-6  # (N, r)
        mean = np.repeat(tg[:, -1:], h, axis=1)
        cov = np.zeros(mean.shape + (tg.shape[2],))
        idx = np.arange(tg.shape[2])
        cov[:, :, idx, idx] = np.arange(1, h + 1)[None, :, None] * v[:, None, :]
        return TrajectoryForecast(mean, cov, self.target_names_)


class DenseHold(TrajectoryPredictor):
    """Hold with a fixed dense covariance (cross-arm correlations), ``h`` times it at step h."""

    def fit(self, train, valid=None):
        r = len(train.target_names)
        a = np.random.default_rng(3).normal(size=(r, r))
        self.target_names_ = tuple(train.target_names)
        self.base_ = a @ a.T + 0.5 * np.eye(r)
        return self

    def _predict_trajectory(self, windows, h):
        last = np.asarray(windows.targets[:, -1], dtype=np.float64)
        mean = np.repeat(last[:, None], h, axis=1)
        cov = np.arange(1, h + 1)[:, None, None] * self.base_
        return TrajectoryForecast(mean, np.broadcast_to(cov, (len(last),) + cov.shape).copy(), self.target_names_)


class NarrowKalman(KalmanPredictor):
    """A Kalman filter whose standard deviations are 3x too small (over-confident)."""

    def _predict_trajectory(self, windows, H):
        fc = super()._predict_trajectory(windows, H)
        return TrajectoryForecast(fc.mean, fc.cov / 9.0, fc.target_names)


class HoldAndPrior(JointPredictor):
    """A joint predictor: hold paths and the training prior (for the delegation of states)."""

    def fit(self, train, valid=None):
        self.hold_ = HoldPredictor().fit(train)
        self.prior_ = PriorPredictor().fit(train)
        self.target_names_, self.state_names_ = self.hold_.target_names_, self.prior_.state_names_
        return self

    def _predict_trajectory(self, windows, h):
        return self.hold_.predict_trajectory(windows, h)

    def _predict_states(self, windows, h):
        return self.prior_.predict_states(windows, h)


KF = {"model": "hold", "params": {"q_pos": 1.0, "r": 0.0}, "t_obs": T_OBS, "tune_step": 2}
# a fixed random-walk filter: no noise search, only its covariance scale is fit


def group_maha(fc, y, cols):
    """Squared Mahalanobis distance of each (window, step)'s group error, shape (N, H)."""
    e = (y - fc.mean)[:, :, cols]
    sigma = fc.cov[:, :, cols][:, :, :, cols]
    return np.einsum("nhi,nhi->nh", e, np.linalg.solve(sigma, e[..., None])[..., 0])


@pytest.fixture(scope="module")
def walks():
    """train (B, C), valid (D, many windows), test (E: independent windows, stride t_obs + H)."""
    train = walk("BC", 2, 400, seed=1)
    valid = walk("D", 4, 1500, seed=2)
    test = make_windows(walk("E", 10, 1500, seed=3), T_OBS, H, stride=T_OBS + H)
    return train, valid, test


# ------------------------------------------------------------------ the quantile rule
def test_the_rank_is_the_exact_ceiling_and_the_minimum_n_follows():
    for n in range(1, 300):
        for level in (0.5, 0.8, 0.9, 0.95, 0.99):
            exact = math.ceil(Fraction(str(level)) * (n + 1))  # decimal arithmetic
            assert conformal_rank(n, level) == exact
    assert [min_calibration(lv) for lv in (0.5, 0.8, 0.9, 0.95, 0.99)] == [1, 4, 9, 19, 99]
    s = np.arange(19.0)[::-1]
    assert conformal_quantile(s, 0.95) == 18.0  # n = 19: the largest
    assert conformal_quantile(np.arange(19.0), 0.9) == 17.0  # (n + 1) 0.9 = 18: the 18th smallest
    with pytest.raises(ValueError, match=r"18 calibration scores are too few for level 0.95.*at least 19"):
        conformal_quantile(np.arange(18.0), 0.95)


@pytest.mark.parametrize("n", [37, 120, 500])
@pytest.mark.parametrize("level", [0.8, 0.9, 0.95])
def test_parity_with_crepes_on_one_variable_one_step(n, level):
    # (n + 1) level is not a whole number here: there crepes truncates (1 - level)(n + 1) in
    # binary and can take one rank more than the exact ceil((n + 1) level), which this module takes
    assert (Fraction(str(level)) * (n + 1)).denominator != 1
    cal = walk("C", 1, n + T_OBS, seed=n, names=("w",), steps=(1.0,), varying=True)  # n windows of 10 + 1
    train, test = walk("B", 1, 60, seed=0, names=("w",), steps=(1.0,)), walk("D", 1, 300, seed=9, names=("w",),
                                                                            steps=(1.0,), varying=True)
    wc, wt = make_windows(cal, T_OBS, 1), make_windows(test, T_OBS, 1)
    assert len(wc) == n

    # absolute residuals: the radius is crepes' half-width
    cp = ConformalPredictor(HoldPredictor(), level=level, t_obs=T_OBS, horizon=1).fit(train, cal)
    resid = wc.future_targets[:, 0, 0] - HoldPredictor().fit(train).predict(wc, 1).mean[:, 0, 0]
    y_hat = cp.predict(wt, 1).mean[:, 0, 0]
    crepes_int = ConformalRegressor().fit(resid).predict_int(y_hat, confidence=level)
    assert cp.n_calibration_.tolist() == [[n]] and not cp.scaled_
    np.testing.assert_allclose(crepes_int[:, 1] - y_hat, cp.radius_[0, 0], rtol=1e-12)
    np.testing.assert_allclose(y_hat - crepes_int[:, 0], cp.radius_[0, 0], rtol=1e-12)
    # and the wrapper's own interval at the level is that half-width
    half = np.sqrt(chi2.ppf(level, 1) * cp.predict(wt, 1).cov[:, 0, 0, 0])
    np.testing.assert_allclose(half, crepes_int[:, 1] - y_hat, rtol=1e-9)

    # normalised: residuals divided by sigma (crepes' sigmas), the interval alpha * sigma_test
    ncp = ConformalPredictor(SpreadHold(), level=level, t_obs=T_OBS, horizon=1).fit(train, cal)
    base = SpreadHold().fit(train)
    sig_cal, sig_test = base.predict(wc, 1).std()[:, 0, 0], base.predict(wt, 1).std()[:, 0, 0]
    assert ncp.scaled_ and np.ptp(sig_cal) > 1.0  # heteroscedastic: normalising matters
    ncr = ConformalRegressor().fit(resid, sigmas=sig_cal)
    n_int = ncr.predict_int(y_hat, sigmas=sig_test, confidence=level)
    np.testing.assert_allclose(ncp.radius_[0, 0], ncr.alphas[::-1][conformal_rank(n, level) - 1], rtol=1e-12)
    n_half = np.sqrt(chi2.ppf(level, 1) * ncp.predict(wt, 1).cov[:, 0, 0, 0])
    np.testing.assert_allclose(n_half, n_int[:, 1] - y_hat, rtol=1e-9)
    assert not np.allclose(n_half, n_half[0])  # a width per window, not one for all


# ------------------------------------------------------------------ coverage
def _coverage(fc, windows, groups, level):
    """Share of truths inside each group's level ellipsoid, shape (H, G)."""
    y = windows.future_targets[:, :fc.horizon]
    return np.stack([np.mean(group_maha(fc, y, list(cols)) <= chi2.ppf(level, len(cols)), axis=0)
                     for cols in groups.values()], axis=1)


@pytest.mark.parametrize("make", [HoldPredictor, lambda: NarrowKalman(**KF)], ids=["hold", "narrow-kalman"])
def test_coverage_on_fresh_exchangeable_data_is_near_the_level(make, walks):
    train, valid, test = walks
    level = 0.9
    cp = ConformalPredictor(make(), level=level, t_obs=T_OBS, horizon=H).fit(train, valid)
    assert list(cp.groups_) == ["arm1", "arm2", "w"] and cp.radius_.shape == (H, 3)
    cover = _coverage(cp.predict(test, H), test, cp.groups_, level)
    # 3 sigma of the binomial spread of the test share plus that of the calibration quantile:
    # a random-walk forecast's error at step h is the sum of the h steps after the window,
    # so calibration windows (stride 1) fewer than H apart share steps: n / H independent ones
    n_test, n_cal = len(test), cp.n_calibration_.min()
    tol = 3 * math.sqrt(level * (1 - level) * (1 / n_test + H / n_cal))  # 0.039 here
    assert np.all(np.abs(cover - level) < tol), (cover, tol)
    assert abs(cover.mean() - level) < 0.02
    if isinstance(cp.estimator_, KalmanPredictor):
        own = _coverage(cp.estimator_.predict(test, H), test, cp.groups_, level)
        assert np.all(own < 0.5), own  # the over-confident base: far below the level
        assert cp.scaled_


def test_missing_truths_are_left_out_of_the_calibration():
    train, valid = walk("BC", 1, 200, seed=1), walk("D", 1, 300, seed=2, nan_tail=3)
    cp = ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=H).fit(train, valid)
    n = 300 - T_OBS - H + 1
    # the last 3 rows of arm 1 are the truth of 1, 2 and 3 windows at steps H - 2, H - 1, H
    assert cp.n_calibration_[:, 0].tolist() == [n, n, n - 1, n - 2, n - 3]
    assert (cp.n_calibration_[:, 1:] == n).all() and np.isfinite(cp.radius_).all()


# ------------------------------------------------------------------ the calibrated forecast
@pytest.mark.parametrize("make", [HoldPredictor, DenseHold, lambda: KalmanPredictor(**KF)],
                         ids=["hold", "dense", "kalman"])
def test_mean_unchanged_cov_positive_definite_and_the_ellipsoid_is_the_radius(make, walks):
    train, valid, test = walks
    level = 0.95
    cp = ConformalPredictor(make(), level=level, t_obs=T_OBS, horizon=H).fit(train, valid)
    w = test.subset(slice(0, 40))
    fc, own = cp.predict(w, H), cp.estimator_.predict(w, H)
    assert np.array_equal(fc.mean, own.mean) and fc.target_names == own.target_names
    assert np.linalg.eigvalsh(fc.cov).min() > 0 and np.allclose(fc.cov, np.swapaxes(fc.cov, 2, 3))
    rng = np.random.default_rng(0)
    for g, cols in enumerate(cp.groups_.values()):
        cols = list(cols)
        d = len(cols)
        # a point at distance q[h, g] from the mean, in the units the score was measured in
        u = rng.normal(size=(len(w), H, d))
        u /= np.linalg.norm(u, axis=2, keepdims=True)
        if cp.scaled_:
            u = np.einsum("nhij,nhj->nhi", np.linalg.cholesky(own.cov[:, :, cols][:, :, :, cols]), u)
        y = np.array(fc.mean)
        y[:, :, cols] += cp.radius_[None, :, g, None] * u
        np.testing.assert_allclose(group_maha(fc, y, cols), chi2.ppf(level, d), rtol=1e-9)
    if own.cov is not None:  # S Σ S: the correlations, cross-arm ones included, are the estimator's
        def corr(c):
            s = np.sqrt(np.diagonal(c, axis1=2, axis2=3))
            return c / s[..., :, None] / s[..., None, :]
        np.testing.assert_allclose(corr(fc.cov), corr(own.cov), atol=1e-12)
    else:  # a point forecaster: spherical blocks, nothing across groups
        assert not fc.cov[:, :, :3, 3:].any() and np.allclose(fc.cov[:, :, 0, 0], fc.cov[:, :, 1, 1])


def test_scale_false_gives_spherical_regions_from_euclidean_scores(walks):
    train, valid, test = walks
    cp = ConformalPredictor(DenseHold(), scale=False, t_obs=T_OBS, horizon=H).fit(train, valid)
    assert not cp.scaled_
    hold = ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=H).fit(train, valid)
    np.testing.assert_array_equal(cp.radius_, hold.radius_)  # same means, same Euclidean scores
    fc = cp.predict(test.subset(slice(0, 5)), 3)
    assert fc.cov.shape == (5, 3, 7, 7) and fc.cov[:, :, 0, 1].max() == 0.0
    np.testing.assert_allclose(fc.cov[0, :, 6, 6], hold.radius_[:3, 2] ** 2 / chi2.ppf(0.95, 1))


def test_a_longer_horizon_than_calibrated_is_refused(walks):
    train, valid, test = walks
    cp = ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=3).fit(train, valid)
    assert cp.predict(test, 2).cov.shape[1] == 2
    with pytest.raises(ValueError, match=r"^ConformalPredictor: calibrated for 3 steps \(horizon=3\), "
                                         r"asked for 5; fit with horizon >= 5$"):
        cp.predict(test, 5)


# ------------------------------------------------------------------ cross-fitting
def test_cross_pools_the_scores_of_every_training_user():
    train, valid = walk("BCD", 1, 120, seed=4), walk("E", 1, 100, seed=5)
    cp = ConformalPredictor(KalmanPredictor(**KF), calibration="cross", t_obs=T_OBS, horizon=H).fit(train, valid)
    n_train = len(make_windows(train, T_OBS, H))
    assert (cp.n_calibration_ == n_train).all() and cp.calibration_users_ == ("B", "C", "D")
    # the same radii by hand: each user's windows forecast by a filter fitted on the others
    scores = []
    for u in "BCD":
        est = KalmanPredictor(**KF).fit(train.select(exclude=u), valid)  # the fold's valid, as the final fit
        w = make_windows(train.select(users=u), T_OBS, H)
        fc = est.predict(w, H)
        scores.append(np.sqrt(group_maha(fc, w.future_targets, [3, 4, 5])))  # arm 2
    pooled = np.concatenate(scores)
    np.testing.assert_allclose(cp.radius_[:, 1], [conformal_quantile(pooled[:, h], 0.95) for h in range(H)],
                               rtol=1e-12)
    # the final filter is fitted on every training user (and valid), as without the wrapper
    assert cp.estimator_.cov_scale_ == KalmanPredictor(**KF).fit(train, valid).cov_scale_
    # a point forecaster's pooled scores do not depend on the fits: its errors on every window
    hold = ConformalPredictor(HoldPredictor(), calibration="cross", t_obs=T_OBS, horizon=H).fit(train)
    w = make_windows(train, T_OBS, H)
    err = np.linalg.norm(w.future_targets[:, :, 6:] - w.targets[:, -1:, 6:], axis=2)
    np.testing.assert_allclose(hold.radius_[:, 2], [conformal_quantile(err[:, h], 0.95) for h in range(H)])


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("level", [0, 1, 1.5, -0.1, float("nan"), True, "0.9", None])
def test_a_level_outside_0_1_is_refused_at_configuration_and_in_fit(level):
    with pytest.raises(ValueError, match=r"^conformal level must be a number in \(0, 1\)"):
        check_level(level)
    cp = ConformalPredictor(HoldPredictor(), level=level)  # stored unchanged, checked in fit
    assert cp.get_params()["level"] is level
    with pytest.raises(ValueError, match=r"^conformal level must be a number in \(0, 1\)"):
        cp.fit(walk("B", 1, 60, seed=0), walk("C", 1, 60, seed=1))
    assert check_level(0.9) == 0.9


@pytest.mark.parametrize("kwargs, error, message", [
    ({"calibration": "loo"}, ValueError,
     r"^ConformalPredictor: calibration must be one of \('valid', 'cross'\), got 'loo'$"),
    ({"t_obs": 0}, ValueError, r"^ConformalPredictor: t_obs must be an integer >= 1, got 0$"),
    ({"horizon": 2.5}, ValueError, r"^ConformalPredictor: horizon must be an integer >= 1, got 2.5$"),
    ({"estimator": PriorPredictor()}, TypeError,
     r"^ConformalPredictor: the estimator PriorPredictor makes no trajectory forecasts \(tasks=\('state',\)\); "
     r"wrap a TrajectoryPredictor$"),
])
def test_bad_parameters_are_one_line_errors(kwargs, error, message):
    params = {"estimator": HoldPredictor(), **kwargs}
    with pytest.raises(error, match=message):
        ConformalPredictor(**params).fit(walk("B", 1, 60, seed=0), walk("C", 1, 60, seed=1))


def test_no_calibration_windows_names_the_users_and_the_window_length():
    train, short = walk("BC", 1, 80, seed=0), walk("DE", 2, 30, seed=1)  # 30 rows < 20 + 20
    cases = [
        (train, None, {}, "conformal calibration: calibration='valid' but no validation user was given (valid is "
                          "None or empty); it needs a validation user with a window of 20 + 20 rows, or "
                          "calibration='cross' over the training user(s) B, C"),
        (train, short.select(users="D"), {}, "conformal calibration: validation user(s) D have no window of "
                                             "20 + 20 rows"),
        (train.select(users="B"), None, {"calibration": "cross"},
         "conformal calibration: calibration='cross' needs at least 2 training users, got B (windows of 20 + 20 rows)"),
        (short, None, {"calibration": "cross"},
         "conformal calibration: training user(s) D, E have no window of 20 + 20 rows"),
    ]
    for tr, valid, kwargs, message in cases:
        with pytest.raises(ValueError) as e:
            ConformalPredictor(HoldPredictor(), **kwargs).fit(tr, valid)
        assert str(e.value) == message


def test_too_few_calibration_windows_for_the_level():
    train, valid = walk("B", 1, 60, seed=0), walk("C", 1, T_OBS + H + 9, seed=1)  # 10 windows
    ConformalPredictor(HoldPredictor(), level=0.9, t_obs=T_OBS, horizon=H).fit(train, valid)  # 9 suffice
    with pytest.raises(ValueError, match=r"^conformal calibration at step 1, arm1 \(users C\): 10 calibration "
                                         r"scores are too few for level 0.95: .* needs at least 19$"):
        ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=H).fit(train, valid)
    failed = ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=H)
    with pytest.raises(ValueError):
        failed.fit(train, valid)
    assert not [k for k in vars(failed) if k.endswith("_")]  # a failed fit leaves it unfitted


# ------------------------------------------------------------------ the protocol
def test_clone_get_params_and_delegated_attributes():
    cp = ConformalPredictor(KalmanPredictor("cv"), level=0.8, calibration="cross", scale=False, t_obs=7, horizon=9)
    p = cp.get_params(deep=False)
    assert p == {"estimator": cp.estimator, "level": 0.8, "calibration": "cross", "scale": False, "t_obs": 7,
                 "horizon": 9}
    assert cp.get_params()["estimator__model"] == "cv"
    twin = clone(cp)
    assert twin.estimator is not cp.estimator and repr(twin) == repr(cp)
    assert cp.set_params(estimator__model="ca").estimator.model == "ca"
    assert cp.tasks == ("trajectory",) and cp.oracle is False and cp.seeded is False
    joint = ConformalPredictor(HoldAndPrior())
    assert joint.tasks == ("trajectory", "state")

    class Seeded(HoldPredictor):
        seeded = True
        oracle = True
    assert ConformalPredictor(Seeded()).seeded and ConformalPredictor(Seeded()).oracle
    assert target_groups(TARGETS) == {"arm1": (0, 1, 2), "arm2": (3, 4, 5), "w": (6,)}
    assert target_groups(("w", "x2", "y2", "z2", "x1")) == {"w": (0,), "arm2": (1, 2, 3), "x1": (4,)}


@parametrize_with_checks({
    "hold": ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=H),
    "kalman": ConformalPredictor(KalmanPredictor("cv"), level=0.9, t_obs=T_OBS, horizon=H),
    "joint": ConformalPredictor(HoldAndPrior(), t_obs=T_OBS, horizon=H),
})
def test_the_wrapper_passes_the_conformance_checker(check, small_synthetic):
    check(small_synthetic)


def test_the_checker_on_a_fitted_wrapper_and_with_cross_fitting(small_synthetic):
    fitted = ConformalPredictor(HoldPredictor(), t_obs=T_OBS, horizon=H).fit(
        small_synthetic.select(users="B"), small_synthetic.select(users="C"))
    assert check_predictor(fitted, small_synthetic)  # checked on its clone, as any predictor
    # 4 users of one trial each (the checker scrambles the test user's one trial): 2 to cross-fit over
    four = make_synthetic(n_users=4, trials_per_user=1, seed=2, cycles=(1, 2), video=False)
    assert check_predictor(ConformalPredictor(KalmanPredictor("cv"), calibration="cross", t_obs=T_OBS, horizon=H),
                           four)


def test_joint_estimators_keep_their_state_forecast(small_synthetic):
    train, valid = small_synthetic.select(users="B"), small_synthetic.select(users="C")
    cp = ConformalPredictor(HoldAndPrior(), t_obs=T_OBS, horizon=H).fit(train, valid)
    w = make_windows(small_synthetic.select(users="D"), T_OBS, H)
    out = cp.predict(w, H)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(out.states.probs, cp.estimator_.predict_states(w, H).probs)
    assert out.trajectory.cov is not None and cp.state_names_ == tuple(small_synthetic.state_names)
