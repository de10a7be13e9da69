"""Proper scores of trajectory forecasts (CRPS, interval, energy, coverage levels), the
calibration scores of state forecasts (ECE, log loss, reliability bins) and hold-gauss."""

import numpy as np
import pytest
from scipy.stats import chi2, norm

from benchmarks import registry
from benchmarks.run.jobs import score_forecasts
from dvbase.data import make_windows
from dvbase.data.trial import Trial, TrialSet
from dvbase.forecast import TRAJECTORY, StateForecast, TrajectoryForecast
from dvbase.metrics import (COVERAGE_LEVELS, ENERGY_MEMBERS, classification_scores, energy_draws,
                            reliability_bins, state_scores, trajectory_scores)
from dvbase.reference import HoldPredictor

NAMES = ("x1", "y1", "z1", "x2", "y2", "z2")
Z95 = norm.ppf(0.975)
PROPER = {"crps", "interval95", "energy", "nll"} | {f"coverage{lv}" for lv in COVERAGE_LEVELS}


def random_forecast(rng, N, H, scale=1.0):
    """Means (N, H, 6) and SPD covariances (N, H, 6, 6), anisotropic and correlated."""
    A = rng.normal(size=(N, H, 6, 6)) * rng.uniform(0.3, 2.0, size=(N, H, 1, 1))
    cov = scale * (A @ np.swapaxes(A, 2, 3) + 0.1 * np.eye(6))
    return rng.normal(scale=5.0, size=(N, H, 6)), cov


def draw(rng, mu, cov):
    """Truths from the forecast Gaussian, shape of mu."""
    L = np.linalg.cholesky(cov)
    return mu + np.einsum("...ij,...j->...i", L, rng.normal(size=mu.shape))


# ----------------------------------------------------------------------- CRPS
def test_crps_is_the_gaussian_closed_form(rng):
    mu, cov = random_forecast(rng, 50, 2)
    y = mu + rng.normal(scale=3.0, size=mu.shape)
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    for j, name in enumerate(NAMES):
        sigma = np.sqrt(cov[:, 1, j, j])
        z = (y[:, 1, j] - mu[:, 1, j]) / sigma
        by_hand = sigma * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z) - 1 / np.sqrt(np.pi))
        assert s.value("crps", name, 2) == pytest.approx(by_hand.mean(), rel=1e-12)


# ------------------------------------------------------------- interval score
def test_interval_score_is_width_plus_2_over_alpha_times_the_miss():
    # x1 ~ N(0, 2^2), 95 % interval [-3.92, 3.92]: truths inside, below by 1.08, above by 0.08
    mu, cov = np.zeros((3, 1, 6)), np.broadcast_to(4.0 * np.eye(6), (3, 1, 6, 6)).copy()
    y = np.zeros((3, 1, 6))
    y[:, 0, 0] = [1.0, -2 * Z95 - 1.08, 2 * Z95 + 0.08]
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    width = 4 * Z95
    per_truth = [width, width + (2 / 0.05) * 1.08, width + (2 / 0.05) * 0.08]  # 2 / alpha = 40
    assert s.value("interval95", "x1", 1) == pytest.approx(np.mean(per_truth), rel=1e-12)
    assert s.value("interval95", "y1", 1) == pytest.approx(width)  # all truths at the mean


# --------------------------------------------------------------- energy score
def reference_energy(y, mu, cov, rng, M=20_000):
    """E||X - y|| - E||X - X'|| / 2 by plain Monte Carlo, independent of scoringrules, (n,)."""
    L = np.linalg.cholesky(cov)
    out = np.empty(len(y))
    for n in range(len(y)):
        x = mu[n] + rng.normal(size=(M, 3)) @ L[n].T
        x2 = mu[n] + rng.normal(size=(M, 3)) @ L[n].T
        out[n] = np.linalg.norm(x - y[n], axis=1).mean() - 0.5 * np.linalg.norm(x - x2, axis=1).mean()
    return out


def test_energy_score_matches_a_large_M_reference(rng):
    N = 300
    mu, cov = random_forecast(rng, N, 1)
    # truths from over- and under-dispersed versions of the forecast, plus a bias
    y = mu + (draw(rng, np.zeros_like(mu), cov) * rng.choice([0.5, 1.0, 2.0], size=(N, 1, 1))
              + rng.normal(size=mu.shape))
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    for k, cols in ((1, [0, 1, 2]), (2, [3, 4, 5])):
        ref = reference_energy(y[:, 0, cols], mu[:, 0, cols], cov[:, 0][:, cols][:, :, cols], rng)
        # the reference's own error is ~0.05 %; the estimator's here -0.8 % (documented: ~1 % rms)
        assert s.value("energy", f"arm{k}", 1) == pytest.approx(ref.mean(), rel=0.02)


def test_energy_score_of_a_tiny_spread_is_the_euclidean_error(rng):
    mu = rng.normal(size=(40, 2, 6))
    y = mu + rng.normal(size=mu.shape)
    cov = np.broadcast_to(1e-10 * np.eye(6), (40, 2, 6, 6)).copy()
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    for k in (1, 2):
        assert s.value("energy", f"arm{k}", 2) == pytest.approx(s.value("fde", f"arm{k}", 2), abs=1e-4)


def test_energy_draws_are_fixed_standard_normal_pairs():
    z = energy_draws()
    assert z.shape == (ENERGY_MEMBERS, 3) and not z.flags.writeable
    np.testing.assert_array_equal(z, energy_draws())  # deterministic: same seed, same draws
    big = energy_draws(2 ** 14)
    np.testing.assert_allclose(big.mean(axis=0), 0.0, atol=0.01)
    np.testing.assert_allclose(np.cov(big, rowvar=False), np.eye(3), atol=0.02)
    K = len(big) // 2  # the akr_circperm pairs (m, m + M/2) are independent draws
    np.testing.assert_allclose(np.cov(big[:K].T, big[K:].T)[:3, 3:], 0.0, atol=0.03)
    with pytest.raises(ValueError, match="power of 2"):
        energy_draws(48)


# -------------------------------------------------------------- coverage levels
def test_coverage_levels_are_monotone_and_nominal(rng):
    mu, cov = random_forecast(rng, 4000, 1)
    y = draw(rng, mu, cov)
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    for var in ("arm1", "arm2", "all"):
        cover = [s.value(f"coverage{lv}", var, 1) for lv in COVERAGE_LEVELS]
        assert np.all(np.diff(cover) >= 0)
        # binomial sd at n = 4000 is at most 0.8 %
        np.testing.assert_allclose(cover, np.array(COVERAGE_LEVELS) / 100, atol=0.03)


def test_arm_coverage_uses_the_arm_marginal_and_3_dof(rng):
    mu, cov = random_forecast(rng, 500, 1)
    y = mu + 1.5 * rng.normal(size=mu.shape)
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    e, c = (y - mu)[:, 0, 3:], cov[:, 0, 3:, 3:]
    m2 = np.einsum("ni,ni->n", e, np.linalg.solve(c, e[..., None])[..., 0])
    assert s.value("coverage80", "arm2", 1) == np.mean(m2 <= chi2.ppf(0.8, 3))


def test_point_forecasts_get_no_proper_scores(rng):
    mu = rng.normal(size=(10, 3, 6))
    s = trajectory_scores(mu + 1.0, TrajectoryForecast(mu, None, NAMES))
    assert not PROPER & set(s.metrics())


def test_missing_truths_are_left_out_of_the_proper_scores(rng):
    mu, cov = random_forecast(rng, 6, 1)
    y = draw(rng, mu, cov)
    y[0, 0, 0] = np.nan   # arm 1 of window 0
    y[1, 0, 4] = np.nan   # arm 2 of window 1
    s = trajectory_scores(y, TrajectoryForecast(mu, cov, NAMES))
    n = {(r["metric"], r["variable"]): r["n"] for r in s}
    assert n["crps", "x1"] == 5 and n["interval95", "y1"] == 6
    assert n["energy", "arm1"] == 5 and n["coverage50", "arm2"] == 5 and n["coverage99", "all"] == 4
    assert np.isfinite([r["value"] for r in s]).all()


def test_a_covariance_not_positive_definite_is_named_with_method_and_fold(rng):
    mu = rng.normal(size=(4, 1, 6))
    cov = np.broadcast_to(np.diag([1.0, -1.0, -1.0, 1.0, 1.0, 1.0]), (4, 1, 6, 6)).copy()  # det > 0
    fc = TrajectoryForecast(mu, cov, NAMES)
    with pytest.raises(ValueError, match="^forecast covariance is not positive definite$"):
        trajectory_scores(mu, fc)
    with pytest.raises(ValueError, match="^kf-cv on fold B: forecast covariance is not positive definite$"):
        score_forecasts(mu, {TRAJECTORY: fc}, [1], "synthetic", "kf-cv", "B")


# ------------------------------------------------------- state calibration scores
def test_ece_is_zero_for_calibrated_bins():
    # 10 frames at confidence 0.7 with 7 right, 5 at confidence 1 all right
    p = np.array([[0.7, 0.3]] * 10 + [[0.0, 1.0]] * 5)
    y = np.array([0] * 7 + [1] * 3 + [1] * 5)
    assert classification_scores(y, p)["ece"] == pytest.approx(0.0, abs=1e-12)


def test_ece_and_log_loss_by_hand():
    p = np.array([[0.9, 0.1], [0.9, 0.1], [0.65, 0.35], [0.3, 0.7], [0.5, 0.5]])
    y = np.array([0, 1, 0, 1, -1])  # the last frame is unlabeled
    sc = classification_scores(y, p)
    # bins: {0.9, 0.9} half right, {0.65} right, {0.7} right
    assert sc["ece"] == pytest.approx(2 / 4 * abs(0.5 - 0.9) + 1 / 4 * (1 - 0.65) + 1 / 4 * (1 - 0.7))
    assert sc["log_loss"] == pytest.approx(-np.mean(np.log([0.9, 0.1, 0.65, 0.7])))
    zero = classification_scores(np.array([0, 1]), np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert zero["log_loss"] == pytest.approx(0.5 * -np.log(1e-12))  # clipped, not inf
    none = classification_scores(np.array([-1]), np.array([[0.5, 0.5]]))
    assert none["n"] == 0 and np.isnan(none["ece"]) and np.isnan(none["log_loss"])


def test_reliability_bins_sum_to_the_labeled_frames(rng):
    p = rng.dirichlet(np.ones(4), size=300)
    y = rng.integers(-1, 4, size=300)
    b = reliability_bins(y, p)
    lab = y >= 0
    assert b.count.shape == b.confidence.shape == b.correct.shape == (15,)
    assert b.count.sum() == lab.sum()
    assert b.correct.sum() == np.sum(p[lab].argmax(1) == y[lab])
    assert b.confidence.sum() == pytest.approx(p[lab].max(1).sum())
    # bins of two folds add up to those of both, and give the same ECE
    b1, b2 = reliability_bins(y[:100], p[:100]), reliability_bins(y[100:], p[100:])
    np.testing.assert_array_equal(b1.count + b2.count, b.count)
    ece = np.abs(b.correct - b.confidence).sum() / b.count.sum()
    assert classification_scores(y, p)["ece"] == pytest.approx(ece)
    assert reliability_bins(np.array([0]), np.array([[1.0, 0.0]]), n_bins=4).count.tolist() == [0, 0, 0, 1]


def test_state_scores_emit_ece_and_log_loss():
    p = np.full((3, 2, 2), 0.5)
    s = state_scores(np.array([[0, 1], [1, 1], [0, -1]]), StateForecast(p), rate_hz=10.0)
    assert s.value("log_loss", "state", 1) == pytest.approx(np.log(2))
    # ties go to state 0 (argmax): step 1 has 2 of 3 right at confidence 0.5, step 2 none of 2
    assert s.value("ece", "state", 1) == pytest.approx(2 / 3 - 0.5)
    assert s.value("ece", "state", 2) == pytest.approx(0.5)
    assert next(r["n"] for r in s if r["metric"] == "ece" and r["horizon_step"] == 2) == 2


# ------------------------------------------------------------------ hold-gauss
def tiny_trials(rng):
    def trial(k, T):
        tgt = np.cumsum(rng.normal(size=(T, 6)), axis=0)
        return Trial(f"T{k}", f"U{k}", 10.0, np.zeros((T, 1)), ("k",), tgt, NAMES, np.zeros(T, int))
    return TrialSet([trial(0, 9), trial(1, 13)], "tiny", ("S0",))


def test_hold_gauss_fits_numpys_covariance_of_the_displacements(rng):
    trials = tiny_trials(rng)
    pred = HoldPredictor(spread="gaussian", horizon=4).fit(trials)
    assert pred.cov_.shape == (4, 6, 6)
    for h in range(1, 5):
        d = np.concatenate([t.targets[h:] - t.targets[:-h] for t in trials])
        np.testing.assert_allclose(pred.cov_[h - 1], np.cov(d, rowvar=False), rtol=1e-12)
    w = make_windows(trials, t_obs=3, horizon=4)
    fc = pred.predict(w, 3)
    assert fc.cov.shape == (len(w), 3, 6, 6)
    np.testing.assert_array_equal(fc.cov[-1], pred.cov_[:3])
    np.testing.assert_array_equal(fc.mean[:, 2], w.targets[:, -1])
    with pytest.raises(ValueError, match="fitted for a horizon of 4 steps, asked for 5"):
        pred.predict(w, 5)
    assert HoldPredictor().fit(trials).predict(w, 3).cov is None
    with pytest.raises(ValueError, match=r"spread must be one of \[None, 'gaussian'\], got 'laplace'"):
        HoldPredictor(spread="laplace").fit(trials)


def test_hold_gauss_is_registered():
    # its conformance: tests/test_reference_and_checks.py::test_reference_predictors_conform
    spec = registry.get("hold-gauss")
    assert spec.make("quick").get_params() == {"spread": "gaussian", "horizon": 20}
    assert spec.tasks == (TRAJECTORY,)
