"""KalmanPredictor and IMMPredictor: protocol, tuning, modes, known results, bad input."""

import json

import numpy as np
import pytest

from dvbase.checks import parametrize_with_checks
from dvbase.data import Trial, TrialSet, leave_one_user_out, make_windows
from dvbase.kalman import IMMPredictor, KalmanPredictor, Singer
from dvbase.kalman.tuning import hold_limit
from dvbase.metrics import trajectory_scores
from dvbase.reference import HoldPredictor

TARGETS = ("x1", "y1", "z1", "x2", "y2", "z2")
IMM_PARAMS = {"hold.q_pos": 10.0, "cv.q": 100.0, "ca.q": 1e4, "r": 0.01, "p_stay": 0.9, "v0_std": 10.0,
              "a0_std": 100.0}


def simulate(model, users, T=500, seed=0, scales=(1.0, 2.0, 0.5, 1.5, 1.0, 3.0)):
    """Trials whose six target axes follow ``model`` exactly (axis k scaled by scales[k])."""
    rng = np.random.default_rng(seed)
    ss = model.state_space()
    L = np.linalg.cholesky(ss.Q + 1e-15 * np.eye(ss.n))
    v0 = np.sqrt(model.prior_cov()[1, 1]) if model.n > 1 else 0.0
    trials = []
    for u in users:
        tgt = np.empty((T, 6))
        for k in range(6):
            x = np.zeros(ss.n)
            if model.n > 1:
                x[1] = rng.normal(0, v0)
            for t in range(T):
                x = ss.F @ x + L @ rng.normal(size=ss.n) if t else x
                tgt[t, k] = x[0] + rng.normal(0, np.sqrt(model.r))
        tgt *= np.asarray(scales)
        trials.append(Trial(f"sim_{u}001", u, 1.0 / model.dt, np.zeros((T, 1)), ("k",), tgt, TARGETS,
                            np.zeros(T, dtype=int)))
    return TrialSet(trials, "simulated", ("S",))


@pytest.fixture(scope="module")
def singer_data():
    return simulate(Singer(tau=0.3, sigma=10.0, r=0.05, dt=0.1), "BCDE")


# ---------------------------------------------------------------- protocol
@parametrize_with_checks({
    "cv": KalmanPredictor("cv"), "ca": KalmanPredictor("ca"), "singer": KalmanPredictor("singer"),
    "singer-stream": KalmanPredictor("singer", filtering="stream", tune_stride=10),
    "cv-mle": KalmanPredictor("cv", objective="mle"), "imm": IMMPredictor(params=IMM_PARAMS),
    "imm-stream": IMMPredictor(filtering="stream", params=IMM_PARAMS),
})
def test_every_predictor_passes_the_conformance_checker(check, small_synthetic):
    check(small_synthetic)


@parametrize_with_checks({"imm-tuned": IMMPredictor()}, check_determinism=False)
def test_the_tuned_imm_passes_the_conformance_checker(check, small_synthetic):
    check(small_synthetic)


# ---------------------------------------------------------------- tuning
@pytest.mark.parametrize("pred", [KalmanPredictor("cv"), KalmanPredictor("ca"), KalmanPredictor("singer"),
                                  KalmanPredictor("singer", filtering="stream", tune_stride=10), IMMPredictor()],
                         ids=["cv", "ca", "singer", "singer-stream", "imm"])
def test_a_tuned_filter_never_loses_to_hold_on_its_tuning_windows(pred, synthetic_4users):
    pred.fit(synthetic_4users)
    # the hold corner is scored through the filter's weights: equal up to round-off
    assert pred.tuning_.score <= pred.tuning_.hold_score * (1 + 1e-9)
    assert pred.tuning_.n_evaluated > 1


def test_the_hold_limit_of_each_model_is_exactly_hold(synthetic_4users):
    w = make_windows(synthetic_4users, t_obs=20, horizon=10)
    hold = HoldPredictor().fit(synthetic_4users).predict(w, 10).mean
    for kind in ("cv", "ca", "singer"):
        kf = KalmanPredictor(kind, params=hold_limit(kind, 0.1)).fit(synthetic_4users)
        np.testing.assert_allclose(kf.predict(w, 10).mean, hold, atol=1e-9)


def test_mle_recovers_the_time_constant_of_simulated_singer_motion(singer_data):
    train, test = singer_data.select(users=("B", "C", "D")), singer_data.select(users="E")
    kf = KalmanPredictor("singer", objective="mle", tune_stride=2).fit(train)
    assert kf.model_.tau == pytest.approx(0.3)
    assert kf.model_.r / kf.model_.sigma ** 2 < 0.01  # low noise relative to motion, as simulated
    w = make_windows(test, t_obs=20, horizon=10)
    sc = trajectory_scores(w, kf.predict(w, 10), steps=[1, 5, 10])
    for step in (1, 5, 10):
        assert 0.92 <= sc.value("coverage95", "all", step) <= 0.98
    # and it forecasts better than hold on motion that keeps its velocity for ~0.3 s
    hold = trajectory_scores(w, HoldPredictor().fit(train).predict(w, 10), steps=[1, 5])
    assert sc.value("mae", "x1", 1) < 0.8 * hold.value("mae", "x1", 1)
    assert sc.value("mae", "x1", 5) < 0.9 * hold.value("mae", "x1", 5)  # the velocity fades by then


def test_per_axis_scales_make_one_parameter_set_fit_axes_of_different_speed(singer_data):
    kf = KalmanPredictor("singer", objective="mle", tune_stride=4).fit(singer_data)
    ratio = kf.axis_scale_ / kf.axis_scale_[0]
    np.testing.assert_allclose(ratio, [1.0, 2.0, 0.5, 1.5, 1.0, 3.0], rtol=0.15)


def test_the_covariance_scale_calibrates_the_forecasts(synthetic_4users):
    train, test = synthetic_4users.select(users=("B", "C", "D")), synthetic_4users.select(users="E")
    kf = KalmanPredictor("singer").fit(train)
    w = make_windows(test, t_obs=20, horizon=20)
    sc = trajectory_scores(w, kf.predict(w, 20))
    cover = np.mean([sc.value("coverage95", v, s) for v in TARGETS for s in range(1, 21)])
    assert 0.85 <= cover <= 0.99


# ---------------------------------------------------------------- modes, missing data
def test_stream_mode_equals_window_mode_on_each_trials_first_window(synthetic_4users):
    w = make_windows(synthetic_4users, t_obs=20, horizon=5)
    first = np.flatnonzero(w.t == 19)
    params = {"tau": 0.3, "sigma": 10.0, "r": 0.01, "q_pos": 1.0}
    win = KalmanPredictor("singer", params=params).fit(synthetic_4users).predict(w.subset(first), 5)
    stream = KalmanPredictor("singer", filtering="stream", params=params).fit(synthetic_4users)
    st = stream.predict(w.subset(first), 5)
    np.testing.assert_allclose(st.mean, win.mean, atol=1e-9)
    assert stream.cov_scale_ > 0
    imm_w = IMMPredictor(params=IMM_PARAMS).fit(synthetic_4users).predict(w.subset(first), 5)
    imm_s = IMMPredictor(filtering="stream", params=IMM_PARAMS).fit(synthetic_4users).predict(w.subset(first), 5)
    np.testing.assert_allclose(imm_s.mean, imm_w.mean, atol=1e-9)


def test_stream_mode_knows_the_velocity_better_late_in_a_trial(synthetic_4users):
    w = make_windows(synthetic_4users, t_obs=20, horizon=5)
    late = w.subset(np.flatnonzero(w.t > 60))
    params = {"q": 100.0, "r": 0.1, "q_pos": 0.0, "v0_std": 30.0}
    win = KalmanPredictor("cv", params=params).fit(synthetic_4users)
    stream = KalmanPredictor("cv", filtering="stream", params=params).fit(synthetic_4users)
    # the same filter, having seen the whole past, is more certain than after 20 rows
    v_win = win.predict(late, 5).cov[:, :, 0, 0] / win.cov_scale_
    v_stream = stream.predict(late, 5).cov[:, :, 0, 0] / stream.cov_scale_
    assert (v_stream < v_win).all()


def _with_missing(trials, rng):
    out = []
    for tr in trials:
        tg = tr.targets.copy()
        tg[rng.random(tg.shape) < 0.003] = np.nan
        out.append(tr.replace(targets=tg, missing_ok=True))
    return TrialSet(out, trials.name, trials.state_names)


@pytest.mark.parametrize("pred", [KalmanPredictor("singer", params={"tau": 0.3, "sigma": 10.0, "r": 0.01,
                                                                    "q_pos": 1.0}),
                                  IMMPredictor(params=IMM_PARAMS)], ids=["kf", "imm"])
def test_windows_with_missing_observations_are_filtered_not_a_crash(pred, synthetic_4users, rng):
    data = _with_missing(synthetic_4users, rng)
    pred.fit(synthetic_4users)
    w = make_windows(data, t_obs=20, horizon=5)
    fc = pred.predict(w, 5)
    assert np.isfinite(fc.mean).all() and np.isfinite(fc.cov).all()
    clean = np.flatnonzero(np.isfinite(w.targets).all(axis=(1, 2)))
    holes = np.flatnonzero(~np.isfinite(w.targets).all(axis=(1, 2)))
    assert len(clean) and len(holes)
    # a complete window is forecast as without the others (fixed path, exact start)
    np.testing.assert_allclose(fc.mean[clean], pred.predict(w.subset(clean), 5).mean, atol=1e-9)


def test_tuning_on_data_with_missing_observations(synthetic_4users, rng):
    kf = KalmanPredictor("cv").fit(_with_missing(synthetic_4users, rng))
    assert kf.tuning_.score <= kf.tuning_.hold_score * (1 + 1e-9)


def test_imm_mode_probabilities(synthetic_4users):
    imm = IMMPredictor(modes=("hold", "cv"), params={"hold.q_pos": 10.0, "cv.q": 100.0, "r": 0.01,
                                                     "p_stay": 0.9, "v0_std": 10.0}).fit(synthetic_4users)
    w = make_windows(synthetic_4users, t_obs=20, horizon=5, stride=10)
    mu = imm.mode_probabilities(w)
    assert mu.shape == (len(w), 6, 2)
    np.testing.assert_allclose(mu.sum(axis=2), 1.0)
    # a tool moving at a steady 4 units a step is in the constant-velocity mode
    T = 40
    ramp = np.outer(np.arange(T), np.full(6, 4.0)) * imm.axis_scale_
    tr = synthetic_4users[0]
    steady = TrialSet([tr.replace(kinematics=tr.kinematics[:T], targets=ramp, states=tr.states[:T],
                                  events=tr.events[:T], frame_index=tr.frame_index[:T], video=None, features={})],
                      "ramp", synthetic_4users.state_names)
    mu_ramp = imm.mode_probabilities(make_windows(steady, t_obs=20, horizon=0))
    assert (mu_ramp[..., 1] > 0.99).all()


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("pred,match", [
    (KalmanPredictor("kalman"), "model must be one of"),
    (KalmanPredictor(filtering="batch"), r"filtering \(what the filter runs over\) must be one of"),
    (IMMPredictor(modes="stream"), r"got the string 'stream' \(what the filter runs over is filtering=\)"),
    (KalmanPredictor(objective="rmse"), "objective must be one of"),
    (KalmanPredictor(tune_step=0), "tune_step must be an integer >= 1"),
    (KalmanPredictor("cv", params={"q": -1.0}), "parameter q must be >= 0"),
    (IMMPredictor(modes=("hold", "jerk")), "unknown mode 'jerk'"),
    (IMMPredictor(params={"cv.q": 1.0, "tau": 2.0}), r"unknown IMM parameter\(s\) \['tau'\]"),
    (KalmanPredictor(t_obs=500), "no training trial has 520 rows"),
])
def test_bad_hyperparameters_name_what_is_wrong(pred, match, synthetic_4users):
    with pytest.raises(ValueError, match=match):
        pred.fit(synthetic_4users)


def test_what_the_filter_runs_over_is_not_called_mode():
    # IMMPredictor(modes=..., mode=...) was a trap: the motion models are modes, the run is filtering
    for pred in (KalmanPredictor(), IMMPredictor()):
        params = pred.get_params()
        assert params["filtering"] == "window" and "mode" not in params
    with pytest.raises(TypeError, match="mode"):
        IMMPredictor(mode="stream")


def test_windows_with_other_targets_are_rejected(synthetic_4users):
    kf = KalmanPredictor("cv", params={"q": 1.0, "r": 0.1}).fit(synthetic_4users)
    tr = synthetic_4users[0]
    other = TrialSet([tr.replace(target_names=("a", "b", "c", "d", "e", "f"))], "x", synthetic_4users.state_names)
    with pytest.raises(ValueError, match=r"KalmanPredictor was fitted on targets .*not in the fit: \[.a., .b.,"):
        kf.predict(make_windows(other, 20, 5), 5)


# ---------------------------------------------------------------- suite and perf
def test_the_methods_are_registered():
    from benchmarks import registry

    for name, model in (("kf-cv", "cv"), ("kf-ca", "ca"), ("kf-singer", "singer")):
        assert registry.get(name).make("quick").model == model
    assert isinstance(registry.get("kf-imm").make("paper"), IMMPredictor)


def test_perf_kalman_prints_the_agreed_json_keys(capsys):
    from benchmarks.perf.kalman import main

    assert main(["--n-windows", "40", "--imm-windows", "4", "--repeat", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("n_windows", "filterpy_s", "batched_s", "speedup", "max_abs_diff", "imm_speedup"):
        assert key in out
    assert out["n_windows"] == 40 and out["max_abs_diff"] <= 1e-9 and out["imm_max_rel_diff"] <= 1e-9


# ---------------------------------------------------------------- real data
@pytest.mark.jigsaws
def test_on_jigsaws_the_tuned_singer_filter_beats_hold_at_every_horizon(jigsaws_path):
    import warnings

    from dvbase.data import load_jigsaws

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ts = load_jigsaws(jigsaws_path, video=False)
    fold = next(iter(leave_one_user_out(ts, users=[ts.users()[0]], validation=True)))
    w = make_windows(fold.test, t_obs=20, horizon=20)
    kf = KalmanPredictor("singer", tune_stride=10).fit(fold.train, fold.valid)
    ours = trajectory_scores(w, kf.predict(w, 20))
    hold = trajectory_scores(w, HoldPredictor().fit(fold.train).predict(w, 20))
    for step in range(1, 21):
        mae = np.mean([ours.value("mae", v, step) for v in TARGETS])
        assert mae <= np.mean([hold.value("mae", v, step) for v in TARGETS])


@pytest.mark.parametrize("pred", [KalmanPredictor("cv", objective="mle", filtering="stream", tune_stride=10),
                                  IMMPredictor(objective="mle", tune_stride=40)], ids=["kf-stream", "imm"])
def test_the_likelihood_objective_on_data_with_missing_observations(pred, synthetic_4users, rng):
    pred.fit(_with_missing(synthetic_4users, rng))
    assert np.isfinite(pred.tuning_.score) and pred.cov_scale_ > 0
