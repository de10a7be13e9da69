"""``rnn-filter``: the protocol, causality, streaming parity, gaps, crops, bad input."""

import numpy as np
import pytest
import torch

from dvbase.checks import default_check_data, parametrize_with_checks
from dvbase.data import TrialSet, make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.data.trial import UNLABELED
from davincinet.recognizer import RecognizerStream, RNNFilter, heads_loss, row_inputs, shifted_labels

TINY = dict(hidden=8, epochs=2, crop=40, crops_per_trial=1, batch_size=4, horizon=5)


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
    return RNNFilter(**TINY).fit(train, valid)


@parametrize_with_checks({"forecast": RNNFilter(**TINY), "recognise-only": RNNFilter(**dict(TINY, horizon=0))},
                         horizon=5, t_obs=10)
def test_conforms(check, check_data):
    check(check_data)


def test_tasks_follow_the_future_heads():
    assert RNNFilter(horizon=3).tasks == ("estimate", "state")
    assert RNNFilter(horizon=0).tasks == ("estimate",)


def test_shifted_labels_by_hand():
    s = np.array([0, 0, 1, -1, 2])
    out = shifted_labels(s, 2)
    np.testing.assert_array_equal(out[:, 0], s)
    np.testing.assert_array_equal(out[:, 1], [0, 1, -1, 2, -1])
    np.testing.assert_array_equal(out[:, 2], [1, -1, 2, -1, -1])


def test_heads_loss_leaves_unlabeled_rows_out():
    torch.manual_seed(0)
    logits = torch.randn(2, 6, 3, 4)
    labels = torch.full((2, 6, 3), UNLABELED, dtype=torch.long)
    labels[:, :, 0] = torch.randint(0, 4, (2, 6))
    ce0 = torch.nn.functional.cross_entropy(logits[:, :, 0].reshape(-1, 4), labels[:, :, 0].reshape(-1))
    # no labeled future row: the loss is the current state's alone
    torch.testing.assert_close(heads_loss(logits, labels, 0.5), ce0)
    labels[0, 0, 2] = 1
    ce2 = torch.nn.functional.cross_entropy(logits[0, 0, 2][None], torch.tensor([1]))
    torch.testing.assert_close(heads_loss(logits, labels, 0.5), ce0 + 0.5 * (0.0 + ce2) / 2)


def test_row_inputs_velocities_and_positions():
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    kin = np.zeros((3, 1))
    x = row_inputs(kin, pos, ("grip1",), 10.0, positions="relative")
    np.testing.assert_array_equal(x[0, 1:4], 0.0)  # no velocity at a trial's first row
    np.testing.assert_allclose(x[2, 1:4], [20.0, 0.0, -20.0])
    np.testing.assert_array_equal(x[:, 4:], pos)
    origin = np.array([10.0, 0.0, 0.0])
    np.testing.assert_array_equal(row_inputs(kin, pos, ("grip1",), 10.0, positions="absolute",
                                             origin=origin)[:, 4:], pos + origin)
    assert row_inputs(kin, pos, ("grip1",), 10.0, positions="none").shape == (3, 4)


def test_beliefs_are_causal(fitted, data):
    trial = data[2][0]
    full = fitted.trial_probs(trial)
    n = len(trial) // 2
    cut = make_windows(trial, t_obs=n, horizon=1).subset([0]).causal().trials[0]  # rows 0 .. n - 1
    assert len(cut) == n
    np.testing.assert_allclose(fitted.trial_probs(cut), full[:n], atol=1e-12)


def test_stream_equals_batch_on_every_prefix(fitted, data):
    trial = data[2][0]
    batch = fitted.trial_probs(trial)
    stream = RecognizerStream(fitted)
    steps = np.stack([stream.step(k, p) for k, p in zip(trial.kinematics, trial.targets)])
    np.testing.assert_allclose(steps, batch, atol=1e-6)  # belief now and every future head
    np.testing.assert_allclose(stream.run(trial), fitted.filter_trial(trial), atol=1e-6)
    assert stream.t == len(trial)
    np.testing.assert_allclose(RecognizerStream(fitted, "float32").run(trial), fitted.filter_trial(trial), atol=1e-4)


def test_stream_of_another_layout_is_the_layout_error(fitted, data):
    trial = data[2][0]
    other = trial.replace(kinematics=trial.kinematics[:, :-1], kinematic_names=trial.kinematic_names[:-1])
    with pytest.raises(ValueError, match="kinematic_names"):
        RecognizerStream(fitted).run(other)
    with pytest.raises(ValueError, match="kinematic_names"):
        RecognizerStream(fitted).step(other.kinematics[0], other.targets[0])


def test_unlabeled_gap_trains_on_labeled_rows_and_the_state_runs_through_it(data):
    train, valid, test = data
    gapped = []
    for t in train:
        s = t.states.copy()
        s[len(s) // 3: len(s) // 2] = UNLABELED
        gapped.append(t.replace(states=s))
    model = RNNFilter(**TINY).fit(TrialSet(gapped, "gapped", train.state_names), valid)
    assert np.isfinite(model.history_.train_loss).all()
    trial = test[0]
    lo, hi = len(trial) // 3, len(trial) // 3 + 5
    s = trial.states.copy()
    s[lo:hi] = UNLABELED
    trial = trial.replace(states=s)
    kin = trial.kinematics.copy()
    kin[lo - 3:lo] += 1.0  # three rows just before the gap
    moved = model.filter_trial(trial.replace(kinematics=kin))
    base = model.filter_trial(trial)
    np.testing.assert_array_equal(moved[:lo - 3], base[:lo - 3])
    assert np.abs(moved[hi] - base[hi]).max() > 1e-6  # the recurrent state carried the change


def test_crop_without_augmentation_is_the_trial_rows(fitted, data):
    trial = data[0][0]
    plain = RNNFilter(**dict(TINY, time_jitter=0.0, rotate_deg=0.0)).set_params()
    plain.layout_, plain.scaler_, plain.positions_ = fitted.layout_, fitted.scaler_, fitted.positions_
    rng = np.random.default_rng(0)
    x, y = plain._augmented_crop(trial, rng, None)
    whole = fitted._trial_inputs(trial)
    start = int(np.flatnonzero((np.abs(whole - x[0]) < 1e-12).all(axis=1))[0])
    np.testing.assert_allclose(x, whole[start:start + len(x)], atol=1e-12)
    np.testing.assert_array_equal(y, trial.states[start:start + len(x)])


def test_learns_the_synthetic_states(data):
    train, valid, test = data
    model = RNNFilter(hidden=32, epochs=15, crop=100, horizon=5, random_state=0).fit(train, valid)
    hits = [(model.filter_trial(t).argmax(axis=1) == t.states)[t.states != UNLABELED] for t in test]
    acc = np.concatenate(hits).mean()
    counts = train.state_counts()
    majority = counts.max() / counts.sum()
    assert acc > majority + 0.2, (acc, majority)


def test_bad_input(fitted, data):
    train, valid, test = data
    with pytest.raises(ValueError, match="positions"):
        RNNFilter(positions="camera").fit(train, valid)
    for bad_choice in ((), ("absolute", "camera")):
        with pytest.raises(ValueError, match="positions"):
            RNNFilter(**dict(TINY, positions=bad_choice)).fit(train, valid)
    with pytest.raises(ValueError, match="future heads"):
        fitted.predict_states(make_windows(test, t_obs=10, horizon=8), 8)
    bad = train[0].kinematics.copy()
    bad[3, 2] = np.nan
    broken = TrialSet([train[0].replace(kinematics=bad, missing_ok=True)] + list(train)[1:], "b", train.state_names)
    with pytest.raises(ValueError, match=f"{train[0].trial_id}.*kinematics"):
        RNNFilter(**TINY).fit(broken, valid)


def test_refit_trains_the_chosen_epochs_on_every_training_user(data):
    train, valid, test = data
    model = RNNFilter(**dict(TINY, epochs=3)).fit(train, valid)
    assert len(model.refit_history_.train_loss) == max(model.history_.best_epoch, 1)
    assert model.refit_history_.valid_loss == []
    kept = RNNFilter(**dict(TINY, epochs=3, refit=False)).fit(train, valid)
    assert kept.refit_history_ is None
    assert kept.history_.valid_loss == model.history_.valid_loss  # the same epoch choice
    assert not np.allclose(kept.filter_trial(test[0]), model.filter_trial(test[0]))
    assert RNNFilter(**TINY).fit(train).refit_history_ is None  # nothing to refit on without a validation user


def test_positions_are_chosen_on_the_validation_user(data):
    train, valid, test = data
    both = RNNFilter(**dict(TINY, positions=("relative", "absolute"), refit=False)).fit(train, valid)
    assert set(both.position_scores_) == {"relative", "absolute"}
    assert both.position_scores_[both.positions_] == min(both.position_scores_.values())
    # the kept net is the one trained with that candidate alone (same seed, same epoch choice)
    alone = RNNFilter(**dict(TINY, positions=both.positions_, refit=False)).fit(train, valid)
    assert alone.position_scores_ == {}
    assert min(alone.history_.valid_loss) == both.position_scores_[both.positions_]
    np.testing.assert_allclose(both.filter_trial(test[0]), alone.filter_trial(test[0]), atol=1e-12)
    # without a validation user there is nothing to choose on: the first candidate
    assert RNNFilter(**dict(TINY, positions=("relative", "absolute"))).fit(train).positions_ == "relative"
