"""``tcn-filter``: the protocol, causality, streaming parity, short trials, the smoothing loss, bad input."""

import numpy as np
import pytest
import torch

from dvbase.checks import default_check_data, parametrize_with_checks
from dvbase.data import make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.data.trial import UNLABELED
from davincinet.tcn_filter import MultiStageTCN, TCNFilter, TCNFilterStream, smoothing_loss

TINY = dict(hidden=8, levels=3, stages=2, epochs=2, crop=60, crops_per_trial=1, batch_size=4, horizon=5)


@pytest.fixture(scope="module")
def check_data():
    return default_check_data(0)


@pytest.fixture(scope="module")
def data():
    ts = make_synthetic(n_users=4, trials_per_user=2, seed=5, video=False)
    u = ts.users()
    return ts.select(users=u[:2]), ts.select(users=[u[2]]), ts.select(users=[u[3]])


@pytest.fixture(scope="module")
def fitted(data):
    train, valid, _ = data
    return TCNFilter(**TINY).fit(train, valid)


@parametrize_with_checks({"forecast": TCNFilter(**TINY), "recognise-only": TCNFilter(**dict(TINY, horizon=0))},
                         horizon=5, t_obs=10)
def test_conforms(check, check_data):
    check(check_data)


def test_receptive_field_of_the_stages():
    net = MultiStageTCN(4, 3, 2, hidden=8, levels=3, stages=2, kernel_size=3, dropout=0.0).eval()
    per_stage = 1 + 2 * 2 * (2 ** 3 - 1)  # two convolutions per block, dilations 1, 2, 4
    assert net.receptive_field == 2 * (per_stage - 1) + 1
    torch.manual_seed(0)
    x = torch.randn(1, 120, 4, dtype=torch.float32)
    y = x.clone()
    y[0, 0] += 10.0  # row 0 reaches the rows before receptive_field, and no further
    a, b = net(x)[0], net(y)[0]
    assert not torch.allclose(a[0, :net.receptive_field], b[0, :net.receptive_field])
    torch.testing.assert_close(a[0, net.receptive_field:], b[0, net.receptive_field:])


def test_beliefs_are_causal(fitted, data):
    trial = data[2][0]
    full = fitted.trial_probs(trial)
    n = len(trial) // 2
    cut = make_windows(trial, t_obs=n, horizon=1).subset([0]).causal().trials[0]  # rows 0 .. n - 1
    np.testing.assert_allclose(fitted.trial_probs(cut), full[:n], atol=1e-12)


def test_stream_equals_batch_on_every_row(fitted, data):
    trial = data[2][0]
    batch = fitted.trial_probs(trial)
    stream = TCNFilterStream(fitted)
    steps = np.stack([stream.step(k, p) for k, p in zip(trial.kinematics, trial.targets)])
    np.testing.assert_allclose(steps, batch, atol=1e-9)  # the belief now and every future head
    np.testing.assert_allclose(stream.run(trial), fitted.filter_trial(trial), atol=1e-9)
    assert stream.t == len(trial)
    np.testing.assert_allclose(TCNFilterStream(fitted, "float32").run(trial), fitted.filter_trial(trial), atol=1e-4)
    with pytest.raises(ValueError, match="dtype"):
        TCNFilterStream(fitted, "float16")


def test_a_trial_shorter_than_the_receptive_field_is_recognised_from_its_first_row(fitted, data):
    trial = data[2][0]
    short = make_windows(trial, t_obs=3, horizon=1).subset([0]).causal().trials[0]
    assert len(short) == 3 < fitted.receptive_field_
    probs = fitted.filter_trial(short)
    assert probs.shape == (3, len(fitted.state_names_)) and np.isfinite(probs).all()
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(probs, fitted.filter_trial(trial)[:3], atol=1e-12)  # the zeros before row 0


def test_smoothing_loss_by_hand():
    labels = torch.zeros(1, 3, 1, dtype=torch.long)
    flat = torch.zeros(1, 3, 1, 2)
    assert float(smoothing_loss(flat, labels, 4.0)) == 0.0  # no change between rows: no loss
    jump = torch.tensor([[[[0.0, 0.0]], [[3.0, 0.0]], [[3.0, 0.0]]]])
    lp = torch.log_softmax(jump[0, :, 0], dim=-1)
    expected = float(((lp[1] - lp[0]) ** 2).mean() / 2)  # the one change over two pairs of rows
    assert abs(float(smoothing_loss(jump, labels, 4.0)) - expected) < 1e-6
    assert float(smoothing_loss(jump * 100, labels, 1.0)) <= 1.0  # clamped at tau
    labels[0, 1, 0] = UNLABELED  # both pairs touch an unlabeled row: none is kept
    assert float(smoothing_loss(jump, labels, 4.0)) == 0.0


def test_bad_input(data):
    train, valid, _ = data
    for name, value in (("levels", 0), ("stages", 1.5), ("kernel_size", -1)):
        with pytest.raises(ValueError, match=f"TCNFilter: {name}"):
            TCNFilter(**dict(TINY, **{name: value})).fit(train, valid)
    with pytest.raises(ValueError, match="smooth_weight"):
        TCNFilter(**dict(TINY, smooth_weight=-1.0)).fit(train, valid)
    with pytest.raises(ValueError, match="TCNFilter: positions"):
        TCNFilter(**dict(TINY, positions="camera")).fit(train, valid)


def test_each_forecast_step_takes_the_source_the_validation_user_chose(fitted, data):
    _, valid, test = data
    assert fitted.sources == ("decoder", "persist") and len(fitted.sources_) == fitted.horizon
    for h, s in enumerate(fitted.sources_):  # the better validation accuracy, the decoder on a tie
        scores = fitted.source_scores_
        assert s == ("persist" if scores["persist"][h] > scores["decoder"][h] else "decoder")
    w = make_windows(test, t_obs=10, horizon=5)
    fc = fitted.predict_states(w, 5).probs
    for sel, past in w.by_trial():
        p = fitted.trial_probs(past)[w.t[sel]]
        for h, s in enumerate(fitted.sources_):
            np.testing.assert_allclose(fc[sel, h], p[:, 0 if s == "persist" else h + 1], atol=1e-12)


def test_one_source_is_no_choice(data):
    train, valid, _ = data
    m = TCNFilter(**dict(TINY, sources="decoder")).fit(train, valid)
    assert m.sources_ == ("decoder",) * 5 and m.source_scores_ == {}
    with pytest.raises(ValueError, match="TCNFilter: sources"):
        TCNFilter(**dict(TINY, sources=("decoder", "oracle"))).fit(train, valid)
