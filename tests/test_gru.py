"""The ``gru`` reference: the protocol, the base forecast it starts from, learning, errors."""

import numpy as np
import pytest

from dvbase.checks import default_check_data, parametrize_with_checks
from dvbase.data import make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.kalman import KalmanPredictor
from dvbase.reference import PriorPredictor
from davincinet.gru import GRUPredictor, window_inputs

TINY = dict(t_obs=10, horizon=5, hidden=8, epochs=2, batch_size=64, train_stride=2)


@pytest.fixture(scope="module")
def check_data():
    return default_check_data(0)


def split(ts):
    u = ts.users()
    return ts.select(users=u[:-2]), ts.select(users=u[-2]), ts.select(users=u[-1])


@parametrize_with_checks({b: GRUPredictor(base=b, **TINY) for b in ("hold", "kf-singer")}, horizon=5, t_obs=10)
def test_conforms(check, check_data):
    check(check_data)


def test_window_inputs_are_relative_positions_differences_and_kinematics():
    pos = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2) ** 1.5
    kin = np.ones((2, 4, 3))
    x = window_inputs(pos, kin)
    assert x.shape == (2, 4, 2 * 2 + 3)
    np.testing.assert_array_equal(x[:, -1, :2], 0.0)  # relative to the last observed row
    np.testing.assert_allclose(x[:, 1:, 2:4], pos[:, 1:] - pos[:, :-1])
    np.testing.assert_array_equal(x[:, 0, 2:4], 0.0)
    np.testing.assert_array_equal(x[:, :, 4:], 1.0)


@pytest.mark.parametrize("base", ["hold", "kf-singer"])
def test_untrained_net_returns_the_base_forecast_exactly(base, check_data):
    # lr = 0: no epoch beats the untrained net, which forecasts the base itself
    train, valid, test = split(check_data)
    pred = GRUPredictor(base=base, lr=0.0, **TINY).fit(train, valid)
    assert pred.history_.best_epoch == 0
    w = make_windows(test, t_obs=10, horizon=5)
    mean = pred.predict_trajectory(w, 5).mean
    if base == "hold":
        expected = np.repeat(np.asarray(w.targets[:, -1:]), 5, axis=1)
    else:
        expected = KalmanPredictor(model="singer").fit(train, valid).predict_trajectory(w, 5).mean
    np.testing.assert_array_equal(mean, expected)


def test_learns_to_beat_hold_and_spread_is_positive():
    ts = make_synthetic(n_users=4, trials_per_user=2, seed=3, video=False)
    train, valid, test = split(ts)
    pred = GRUPredictor(t_obs=10, horizon=10, hidden=32, epochs=10, lr=3e-3, batch_size=64).fit(train, valid)
    w = make_windows(test, t_obs=10, horizon=10)
    fc = pred.predict(w, 10)
    hold = np.abs(np.asarray(w.targets[:, -1:]) - w.future_targets).mean()
    assert np.abs(fc.trajectory.mean - w.future_targets).mean() < 0.9 * hold
    assert pred.history_.best_epoch > 0
    var = np.diagonal(fc.trajectory.cov, axis1=2, axis2=3)
    assert (var > 0).all() and (np.diff(var.mean(axis=(0, 2))) > 0).sum() >= 5  # spread grows with h
    labeled = w.future_states >= 0
    prior = np.bincount(w.future_states[labeled]).max() / labeled.sum()
    assert (fc.states.labels() == w.future_states)[labeled].mean() > prior  # above the majority class


def test_bad_input_is_a_clear_error(check_data):
    train, valid, test = split(check_data)
    with pytest.raises(ValueError, match=r"base must be None or one of hold, kf-cv.*got 'kf-nope'"):
        GRUPredictor(base="kf-nope", **TINY).fit(train, valid)
    with pytest.raises(ValueError, match="base must make trajectory forecasts; PriorPredictor"):
        GRUPredictor(base=PriorPredictor(), **TINY).fit(train, valid)
    pred = GRUPredictor(**TINY).fit(train, valid)
    with pytest.raises(ValueError, match="trained for 5 steps"):
        pred.predict_trajectory(make_windows(test, t_obs=10, horizon=5), 6)
    with pytest.raises(ValueError, match="no training windows"):
        GRUPredictor(t_obs=10_000, horizon=5).fit(train, valid)
