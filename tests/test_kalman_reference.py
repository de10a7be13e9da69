"""The batched engine against filterpy's KalmanFilter and IMMEstimator run window by window.

Means, covariances, likelihoods and mode probabilities agree within 1e-9 (float64;
relative to the value where it exceeds 1, since 2-s covariances reach 1e3-1e5), on
random windows and on JIGSAWS-like windows of the synthetic surgical task, with and
without missing observations.
"""

import numpy as np
import pytest
from scipy.linalg import block_diag

from dvbase.data import make_windows
from dvbase.kalman import (ConstantAcceleration, ConstantVelocity, FilterError, Hold, IMMModel, Singer,
                           StateSpace, filter_forecast, filter_general, imm_filter, imm_forecast, riccati)
from dvbase.kalman import engine, runners
from dvbase.kalman.filterpy_loops import imm_loop, kf_loop
from dvbase.kalman.models import kf_start_cov
from dvbase.kalman.tuning import kf_innovation_weights, kf_profile_scale

TOL = 1e-9
MODELS = {
    "cv": ConstantVelocity(q=20.0, r=0.05, q_pos=0.5, v0_std=8.0),
    "ca": ConstantAcceleration(q=300.0, r=0.05, v0_std=5.0, a0_std=30.0),
    "singer": Singer(tau=0.4, sigma=8.0, r=0.02, q_pos=0.3),
    "hold": Hold(q_pos=5.0, r=0.05),
}


def assert_agree(a, b):
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(np.asarray(a) - b).max() <= TOL * scale, np.abs(np.asarray(a) - b).max()


def random_windows(rng, B=40, T=20, m=1):
    """Random-walk velocity tracks: (B, T, m)."""
    v = np.cumsum(rng.normal(0, 0.5, (B, T, m)), axis=1)
    return np.cumsum(v, axis=1) * 0.1 + rng.normal(0, 0.1, (B, T, m))


@pytest.fixture(scope="module")
def jigsaws_like():
    """Standardized target windows (B, 20, 6) of the synthetic surgical task."""
    from dvbase.data.synthetic import make_synthetic

    ts = make_synthetic(n_users=2, trials_per_user=1, seed=3, video=False, cycles=(1, 1))
    w = make_windows(ts, t_obs=20, horizon=0, stride=7)
    return np.asarray(w.targets) / runners.axis_scale(ts)


def _block(model, k):
    ss = model.state_space().tile(k)
    return ss, block_diag(*[model.prior_cov()] * k)


def _x0(z, n_axis, n):
    x0 = np.zeros((len(z), n))
    x0[:, ::n_axis] = np.where(np.isfinite(z[:, 0]), z[:, 0], 0.0)
    return x0


@pytest.mark.parametrize("kind", list(MODELS))
@pytest.mark.parametrize("k", [1, 3])
def test_both_paths_match_filterpy_on_random_windows(kind, k, rng):
    model = MODELS[kind]
    ss, P0 = _block(model, k)
    z = random_windows(rng, m=k)
    x0 = _x0(z, model.n, ss.n)
    mean, cov, ll = kf_loop(ss, z, x0, P0, 20)
    for path in ("fixed", "general"):
        fc = filter_forecast(ss, z, x0, P0, 20, path=path)
        assert_agree(fc.mean, mean)
        assert_agree(fc.cov, cov)
    assert_agree(filter_general(ss, z, x0, P0).loglik, ll)
    fixed = engine.filter_fixed(ss, riccati(ss, P0, z.shape[1]), z, x0)
    assert_agree(fixed.loglik, ll)


@pytest.mark.parametrize("kind", ["cv", "singer", "ca"])
def test_engine_matches_filterpy_on_jigsaws_like_windows(kind, jigsaws_like):
    model = MODELS[kind]
    ss, P0 = _block(model, 6)
    z = jigsaws_like
    x0 = _x0(z, model.n, ss.n)
    mean, cov, _ = kf_loop(ss, z, x0, P0, 20)
    fc = filter_forecast(ss, z, x0, P0, 20)
    assert_agree(fc.mean, mean)
    assert_agree(fc.cov, cov)


@pytest.mark.parametrize("kind", ["cv", "singer"])
def test_the_predictors_exact_start_matches_filterpy_started_after_the_first_row(kind, jigsaws_like):
    # runners.kf_windows starts at the exact diffuse-prior posterior of row 0
    model = MODELS[kind]
    z = np.ascontiguousarray(jigsaws_like[:20].transpose(0, 2, 1)).reshape(-1, 20)  # 120 series
    mean, var = runners.kf_windows(model, z, 20)
    ss = model.state_space()
    P00 = kf_start_cov(model)
    x1 = np.zeros((len(z), ss.n))
    x1[:, 0] = z[:, 0]
    ref_mean, ref_cov, _ = kf_loop(ss, z[:, 1:, None], x1 @ ss.F.T, ss.F @ P00 @ ss.F.T + ss.Q, 20)
    assert_agree(mean, ref_mean[:, :, 0])
    assert_agree(var, ref_cov[:, :, 0, 0])
    # and the diffuse prior on the general path is the same filter to within r / DIFFUSE_VAR
    zn = z.copy()
    zn[:, 5] = np.nan
    m_gen, _ = runners.kf_windows(model, zn, 20)
    m_ref, _, _ = kf_loop(ss, zn[:, 1:, None], x1 @ ss.F.T, ss.F @ P00 @ ss.F.T + ss.Q, 20)
    np.testing.assert_allclose(m_gen, m_ref[:, :, 0], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("k", [1, 3])
def test_missing_observations_skip_their_update_like_filterpy(k, rng):
    model = MODELS["cv"]
    ss, P0 = _block(model, k)
    z = random_windows(rng, m=k)
    z[rng.random(z.shape) < 0.25] = np.nan
    z[:3, 4:9] = np.nan  # whole steps missing
    x0 = _x0(z, model.n, ss.n)
    mean, cov, ll = kf_loop(ss, z, x0, P0, 10)
    fc = filter_forecast(ss, z, x0, P0, 10)  # auto: NaN takes the general path
    assert_agree(fc.mean, mean)
    assert_agree(fc.cov, cov)
    assert_agree(filter_general(ss, z, x0, P0).loglik, ll)
    with pytest.raises(ValueError, match="fixed path needs"):
        filter_forecast(ss, z, x0, P0, 10, path="fixed")


@pytest.mark.parametrize("mean_form", ["gain", "solve"])
def test_one_update_step_is_filterpys_update_with_the_observed_components(mean_form, rng):
    # the update both the engine's general path and the IMM's modes use
    from filterpy.kalman import KalmanFilter

    ss, _ = _block(MODELS["cv"], 2)  # two position observations, n = 4, m = 2
    B, n, m = 5, ss.n, ss.m
    A = rng.normal(size=(B, n, n))
    P = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n)
    x = rng.normal(size=(B, n))
    R = np.array([[0.3, 0.1], [0.1, 0.5]])
    z = rng.normal(size=(B, m))
    z[1, 0] = np.nan  # one component missing
    z[3] = np.nan  # the whole row missing: no update
    xo, Po, e, S, Se = engine._condition_on(x, P, ss.H, R, z, ss=ss, step=7, mean_form=mean_form)
    for b in range(B):
        kf = KalmanFilter(dim_x=n, dim_z=m)
        kf.x, kf.P, kf.H, kf.R = x[b].reshape(-1, 1).copy(), P[b].copy(), ss.H.copy(), R.copy()
        obs = np.isfinite(z[b])
        if obs.any():
            kf.update(z[b, obs].reshape(-1, 1), R=R[np.ix_(obs, obs)], H=ss.H[obs])
            np.testing.assert_allclose(e[b, obs], kf.y[:, 0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(S[b][np.ix_(obs, obs)], kf.S, rtol=1e-12)
            loglik = -0.5 * (e[b] @ Se[b] + np.linalg.slogdet(S[b])[1] + obs.sum() * np.log(2 * np.pi))
            assert loglik == pytest.approx(kf.log_likelihood, rel=1e-12)
        else:
            kf.update(None)
        assert (e[b, ~obs] == 0).all()
        np.testing.assert_allclose(xo[b], kf.x[:, 0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Po[b], kf.P, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(xo[3], x[3])
    broken = StateSpace(np.eye(1), np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), "broken(q=0, r=0)")
    with pytest.raises(FilterError, match=r"broken\(q=0, r=0\).*not positive definite at step 7, window 1"):
        engine._condition_on(np.zeros((2, 1)), np.array([[[1.0]], [[0.0]]]), broken.H, broken.R,
                             np.ones((2, 1)), ss=broken, step=7)


def test_time_varying_measurement_noise_matches_filterpy(rng):
    model = MODELS["singer"]
    ss, P0 = model.state_space(), model.prior_cov()
    z = random_windows(rng, B=10)
    R = rng.uniform(0.01, 0.5, (10, 20, 1, 1))
    x0 = _x0(z, 2, 2)
    fc = filter_forecast(ss, z, x0, P0, 5, R=R)
    from filterpy.kalman import KalmanFilter

    for b in range(10):
        kf = KalmanFilter(2, 1)
        kf.F, kf.Q, kf.H = ss.F.copy(), ss.Q.copy(), ss.H.copy()
        kf.x, kf.P = x0[b].reshape(-1, 1).copy(), P0.copy()
        for t in range(20):
            if t:
                kf.predict()
            kf.update(z[b, t], R=R[b, t])
        kf.predict()
        assert abs(kf.x[0, 0] - fc.mean[b, 0, 0]) <= TOL
        assert abs(kf.P[0, 0] + ss.R[0, 0] - fc.cov[b, 0, 0, 0]) <= TOL


def test_window_operator_and_innovation_weights_are_the_filter(rng):
    model = MODELS["singer"]
    z = random_windows(rng, B=30)[:, :, 0]
    # innovations as a linear map give the filter's own quadratic form
    A, S = kf_innovation_weights(model, z.shape[1])
    ss = model.state_space()
    x1 = np.zeros((len(z), 2))
    x1[:, 0] = z[:, 0]
    P00 = kf_start_cov(model)
    fr = engine.filter_fixed(ss, riccati(ss, ss.F @ P00 @ ss.F.T + ss.Q, 19), z[:, 1:, None], x1 @ ss.F.T,
                             loglik_from=0)
    np.testing.assert_allclose(((z @ A) ** 2 / S).sum(axis=1), fr.quad, rtol=1e-10)
    assert kf_profile_scale(model, z) == pytest.approx(fr.quad.sum() / fr.count.sum(), rel=1e-10)


# ---------------------------------------------------------------- IMM
def _imm(r=0.05):
    return IMMModel((Hold(q_pos=5.0, r=r), ConstantVelocity(q=50.0, r=r), ConstantAcceleration(q=500.0, r=r)),
                    p_stay=0.85, v0_std=5.0, a0_std=20.0, mu0=(0.5, 0.3, 0.2))


def _imm_prior(imm, z):
    K, n = len(imm.modes), imm.n
    x0 = np.zeros((len(z), K, n))
    x0[:, :, 0] = np.where(np.isfinite(z[:, 0, 0]), z[:, 0, 0], 0.0)[:, None]
    return x0, np.broadcast_to(imm.prior_cov(), (K, n, n)).copy()


@pytest.mark.parametrize("missing", [False, True])
def test_imm_matches_filterpy_imm_estimator(missing, rng):
    imm = _imm()
    sss, M, mu0 = imm.state_spaces(), imm.transition(), imm.mode_probs0()
    z = random_windows(rng, B=25)
    if missing:
        z[rng.random(z.shape) < 0.2] = np.nan
        z[:, 0] = 0.1
    x0, P0 = _imm_prior(imm, z)
    mean, cov, mu = imm_loop(sss, M, mu0, z, x0, P0, 20)
    st = imm_filter(sss, M, z, x0, P0, mu0)
    bm, bc, bmu = imm_forecast(sss, M, st, 20)
    assert_agree(bm, mean)
    assert_agree(bc, cov)
    assert_agree(st.mu, mu)
    # forecast mode probabilities follow the chain: mu_T M^h
    np.testing.assert_allclose(bmu[:, 4], st.mu @ np.linalg.matrix_power(M, 5), atol=1e-12)


def test_imm_matches_filterpy_on_jigsaws_like_windows_and_the_predictors_start(jigsaws_like):
    imm = IMMModel((Hold(q_pos=10.0, r=0.0), ConstantVelocity(q=100.0, r=0.0), ConstantAcceleration(q=1e3, r=0.0)),
                   p_stay=0.9, v0_std=10.0, a0_std=100.0)
    z = np.ascontiguousarray(jigsaws_like[::6].transpose(0, 2, 1)).reshape(-1, 20)  # 60 series
    mean, var, mu = runners.imm_windows(imm, z, 20)
    sss, M, mu0 = imm.state_spaces(), imm.transition(), imm.mode_probs0()
    x1, P1 = runners._imm_start(imm, z[:, 0])
    ref_mean, ref_cov, ref_mu = imm_loop(sss, M, mu0, z[:, 1:, None], x1, P1, 20)
    assert_agree(mean, ref_mean[:, :, 0])
    assert_agree(var, ref_cov[:, :, 0, 0])
    assert_agree(mu, ref_mu)


def test_imm_vector_observations_match_filterpy(rng):
    # two axes in one block state: one shared mode, the Joseph-form vector update
    modes = (Hold(q_pos=5.0, r=0.05), ConstantVelocity(q=50.0, r=0.05))
    sss = [m.state_space(order=1).tile(2) for m in modes]
    M = np.array([[0.9, 0.1], [0.2, 0.8]])
    mu0 = np.array([0.6, 0.4])
    z = random_windows(rng, B=15, m=2)
    x0 = np.zeros((15, 2, 4))
    x0[:, :, ::2] = z[:, 0][:, None]
    P0 = np.broadcast_to(block_diag(*[ConstantVelocity(v0_std=5.0).prior_cov()] * 2), (2, 4, 4)).copy()
    mean, cov, mu = imm_loop(sss, M, mu0, z, x0, P0, 10)
    st = imm_filter(sss, M, z, x0, P0, mu0)
    bm, bc, _ = imm_forecast(sss, M, st, 10)
    assert_agree(bm, mean)
    assert_agree(bc, cov)
    assert_agree(st.mu, mu)


def test_imm_with_one_mode_certain_is_that_kalman_filter(rng):
    imm = IMMModel((ConstantVelocity(q=50.0, r=0.05), Hold(q_pos=5.0, r=0.05)), p_stay=1.0, mu0=(1.0, 0.0),
                   v0_std=5.0)
    sss, M, mu0 = imm.state_spaces(), imm.transition(), imm.mode_probs0()
    z = random_windows(rng, B=10)
    x0, P0 = _imm_prior(imm, z)
    st = imm_filter(sss, M, z, x0, P0, mu0)
    bm, bc, _ = imm_forecast(sss, M, st, 8)
    fc = filter_forecast(sss[0], z, x0[:, 0], P0[0], 8)
    assert_agree(bm, fc.mean)
    assert_agree(bc, fc.cov)


# ---------------------------------------------------------------- bad input
def test_a_covariance_that_is_not_positive_definite_names_the_model():
    ss = StateSpace(np.eye(1), np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), "broken(q=0, r=0)")
    z = np.ones((3, 4, 1))
    with pytest.raises(FilterError, match=r"broken\(q=0, r=0\).*not positive definite at step 0"):
        filter_forecast(ss, z, np.zeros((3, 1)), np.zeros((1, 1)), 2)
    with pytest.raises(FilterError, match=r"broken\(q=0, r=0\).*step 0, window 0"):
        filter_general(ss, z, np.zeros((3, 1)), np.zeros((1, 1)))
    other = StateSpace(np.eye(1), np.eye(1), np.ones((1, 1)), np.eye(1), "fine")
    with pytest.raises(FilterError, match=r"broken\(q=0, r=0\)"):
        imm_filter([ss, other], np.eye(2), z, np.zeros((3, 1)), np.zeros((1, 1)))


def test_bad_engine_inputs_get_clear_errors():
    ss = MODELS["cv"].state_space()
    P0 = MODELS["cv"].prior_cov()
    with pytest.raises(ValueError, match=r"observations must be \(B, T, 1\)"):
        filter_forecast(ss, np.zeros((3, 4)), np.zeros((3, 2)), P0, 2)
    with pytest.raises(ValueError, match="inf values"):
        filter_forecast(ss, np.full((3, 4, 1), np.inf), np.zeros((3, 2)), P0, 2)
    with pytest.raises(ValueError, match=r"x0 must be \(B, n\)"):
        filter_forecast(ss, np.zeros((3, 4, 1)), np.zeros((3, 3)), P0, 2)
    with pytest.raises(ValueError, match="transition matrix must be non-negative"):
        imm_filter([ss, ss], np.array([[0.5, 0.6], [0.5, 0.5]]), np.zeros((2, 3, 1)), np.zeros((2, 2)), P0)
