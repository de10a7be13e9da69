import numpy as np
import pytest
from scipy.stats import multivariate_normal

from dvbase.forecast import StateForecast, TrajectoryForecast
from dvbase.metrics import classification_scores, state_scores, trajectory_scores


def test_known_errors_per_step():
    y = np.zeros((4, 2, 6))
    y[..., :3] = [3.0, 4.0, 12.0]     # arm 1 at distance 13
    y[..., 3:] = [1.0, 1.0, 1.0]
    mu = y.copy()
    mu[:, 0, 0] += [1, -1, 1, -1]      # step 1: x1 error +-1
    mu[:, 1, 0] += 2.0                 # step 2: x1 error 2
    s = trajectory_scores(y, TrajectoryForecast(mu), rate_hz=10.0,
                          target_names=["x1", "y1", "z1", "x2", "y2", "z2"])
    assert s.value("mae", "x1", 1) == 1.0 and s.value("rmse", "x1", 2) == 2.0
    assert s.value("mape", "x1", 2) == pytest.approx(100 * 2 / 3)
    assert s.value("mae", "y1", 1) == 0.0
    assert s.value("fde", "arm1", 2) == 2.0 and s.value("ade", "arm1", 2) == 1.5
    d_pred = np.linalg.norm([5.0, 4.0, 12.0])
    assert s.value("mae", "d1", 2) == pytest.approx(d_pred - 13.0)
    assert s.value("ade", "arms", 2) == pytest.approx(0.75)
    row = next(r for r in s if r["metric"] == "mae" and r["horizon_step"] == 2)
    assert row["horizon_s"] == 0.2 and row["n"] == 4


def test_mape_range_is_the_mae_over_the_span_of_the_truths_1st_to_99th_percentile():
    N = 101
    y = np.zeros((N, 1, 3))
    y[:, 0, 0] = np.arange(N)           # x1: 0..100, its 1st and 99th percentiles 1 and 99: range 98
    y[:, 0, 1] = 5.0                    # y1: constant, a zero range
    y[:, 0, 2] = np.arange(N)
    y[-1, 0, 2] = 1e4                   # z1: one stray sample, which the percentiles do not see
    mu = y + np.where(np.arange(N) % 2, 2.0, -2.0)[:, None, None]  # |e| = 2 everywhere
    s = trajectory_scores(y, TrajectoryForecast(mu), target_names=["x1", "y1", "z1"])
    assert s.value("mape_range", "x1", 1) == pytest.approx(100 * 2 / 98)
    assert s.value("mape_range", "z1", 1) == pytest.approx(100 * 2 / 98)
    row = next(r for r in s if r["metric"] == "mape_range" and r["variable"] == "x1")
    assert row["n"] == N
    with pytest.raises(KeyError):       # a zero range leaves the row out; the paper's MAPE stays
        s.value("mape_range", "y1", 1)
    assert s.value("mape", "y1", 1) == pytest.approx(100 * 2 / 5)
    assert s.value("mape", "x1", 1) == pytest.approx(100 * np.mean(2 / np.arange(1, N)))  # y = 0 left out


def test_moving_the_origin_leaves_mape_range_and_changes_mape(rng):
    y = rng.normal(size=(50, 2, 3)) * 10.0
    mu = y + rng.normal(size=y.shape)
    names = ["x1", "y1", "z1"]
    s = trajectory_scores(y, TrajectoryForecast(mu), target_names=names)
    moved = trajectory_scores(y + 300.0, TrajectoryForecast(mu + 300.0), target_names=names)
    for v in names:
        for step in (1, 2):
            assert moved.value("mape_range", v, step) == pytest.approx(s.value("mape_range", v, step), rel=1e-9)
            assert moved.value("mape", v, step) < 0.1 * s.value("mape", v, step)  # |e / y| shrinks far from 0


def test_nll_and_coverage_match_scipy(rng):
    N, H, r = 200, 3, 6
    A = rng.normal(size=(N, H, r, r))
    cov = A @ np.swapaxes(A, 2, 3) + 0.5 * np.eye(r)
    mu = rng.normal(size=(N, H, r))
    y = np.stack([[rng.multivariate_normal(mu[n, h], cov[n, h]) for h in range(H)] for n in range(N)])
    s = trajectory_scores(y, TrajectoryForecast(mu, cov), target_names=["x1", "y1", "z1", "x2", "y2", "z2"])
    ref = -np.mean([multivariate_normal(mu[n, 1], cov[n, 1]).logpdf(y[n, 1]) for n in range(N)])
    assert s.value("nll", "all", 2) == pytest.approx(ref)
    ref_x = -np.mean([multivariate_normal(mu[n, 0, 0], cov[n, 0, 0, 0]).logpdf(y[n, 0, 0]) for n in range(N)])
    assert s.value("nll", "x1", 1) == pytest.approx(ref_x)
    # truths drawn from the forecast: coverage near 95 %
    assert 0.88 < s.value("coverage95", "all", 3) < 1.0
    assert 0.88 < s.value("coverage95", "z2", 3) < 1.0


def test_missing_truth_is_left_out():
    y = np.ones((3, 1, 6))
    y[0, 0, 0] = np.nan
    s = trajectory_scores(y, TrajectoryForecast(np.zeros((3, 1, 6))),
                          target_names=["x1", "y1", "z1", "x2", "y2", "z2"])
    assert s.value("mae", "x1", 1) == 1.0
    assert next(r["n"] for r in s if r["variable"] == "x1") == 2


def test_state_metrics_mask_unlabeled():
    y = np.array([[0, 1], [1, 1], [-1, 0], [2, -1]])
    p = np.zeros((4, 2, 3))
    p[:, 0] = [[1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 0, 0]]   # step 1: 2 of 3 labeled right
    p[:, 1] = [1 / 3, 1 / 3, 1 / 3]
    s = state_scores(y, StateForecast(p), rate_hz=10.0)
    assert s.value("accuracy", "state", 1) == pytest.approx(2 / 3)
    assert s.value("brier", "state", 1) == pytest.approx(2 / 3)      # one miss costs 2, over 3 frames
    assert s.value("brier", "state", 2) == pytest.approx(2 / 3)      # uniform over 3 states
    sc = classification_scores(y[:, 0], p[:, 0])
    # labels 0, 1, 2 in the truth: F1 = 2/3 (one false positive), 1, 0
    assert sc["macro_f1"] == pytest.approx(5 / 9) and sc["n"] == 3


def test_shape_errors():
    with pytest.raises(ValueError, match="does not match"):
        trajectory_scores(np.zeros((2, 3, 6)), TrajectoryForecast(np.zeros((3, 3, 6))))
    with pytest.raises(ValueError, match="outside 1..3"):
        trajectory_scores(np.zeros((2, 3, 6)), TrajectoryForecast(np.zeros((2, 3, 6))), steps=[4])
    with pytest.raises(ValueError, match="sum to one"):
        StateForecast(np.full((1, 1, 2), 0.7))
