"""Checkpoints round-trip exactly; the streaming predictor reproduces the batch one."""

import numpy as np
import pytest
import torch

from dvbase.checks import default_check_data
from dvbase.data import TrialSet, make_windows
from davincinet.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from davincinet.fusion import FusionKVE
from davincinet.online import OnlineEstimator, OnlinePredictor
from davincinet.predictors import DaVinciNetPredictor
from davincinet.recognizer import RNNFilter

TINY = dict(kin_hidden=8, scene_hidden=8, roi_hidden=8, decoder_hidden=12, scene_dim=16, roi_features=8,
            epochs=1, batch_size=32, t_obs=10, horizon=5, train_stride=3, valid_stride=3, progress=False)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("dvcache"))


@pytest.fixture(scope="module")
def data():
    d = default_check_data(0)
    u = d.users()
    return d.select(users=u[:2]), d.select(users=u[1]), d.select(users=u[2])


@pytest.fixture(scope="module")
def kin_model(data, cache):
    train, valid, _ = data
    est = FusionKVE(modalities=("kinematics", "events"), epochs=2, hidden=8, levels=2, cache_dir=cache)
    return DaVinciNetPredictor(variant="kin", estimator=est, probabilistic=True, cache_dir=cache,
                               **TINY).fit(train, valid)


@pytest.fixture(scope="module")
def full_model(data, cache):
    train, valid, _ = data
    est = FusionKVE(epochs=2, hidden=8, levels=2, cache_dir=cache)
    return DaVinciNetPredictor(variant="full", estimator=est, cache_dir=cache, **TINY).fit(train, valid)


@pytest.fixture(scope="module")
def ensemble_model(data, cache):
    """The new recipe: two members correcting a tuned Kalman filter, with rotation augmentation."""
    train, valid, _ = data
    est = FusionKVE(modalities=("kinematics", "events"), epochs=2, hidden=8, levels=2, cache_dir=cache)
    return DaVinciNetPredictor(variant="kin", estimator=est, probabilistic=True, cache_dir=cache, base="kf-singer",
                               select_s=0.3, rotate_deg=10.0, ensemble=2, shrink="per-step", **TINY).fit(train, valid)


@pytest.fixture(scope="module")
def history_model(data, cache):
    """The state decoder reading the history through its gated encoder, trained on noised beliefs."""
    train, valid, _ = data
    est = FusionKVE(modalities=("kinematics", "events"), epochs=2, hidden=8, levels=2, cache_dir=cache)
    return DaVinciNetPredictor(variant="kin", estimator=est, cache_dir=cache, history_input="gated",
                               history_noise=0.5, history_hidden=6, **TINY).fit(train, valid)


@pytest.fixture(scope="module")
def recognizer_model(data, cache):
    """davincinet-kin whose history comes from the whole-history recogniser (rnn-filter)."""
    train, valid, _ = data
    est = RNNFilter(hidden=8, epochs=2, crop=40, crops_per_trial=1, batch_size=4, horizon=0)
    return DaVinciNetPredictor(variant="kin", estimator=est, cache_dir=cache, **TINY).fit(train, valid)


def _forecasts(pred, windows):
    out = []
    if "trajectory" in pred.tasks:
        fc = pred.predict_trajectory(windows, 5)
        out += [fc.mean] + ([] if fc.cov is None else [fc.cov])
    if "state" in pred.tasks:
        out.append(pred.predict_states(windows, 5).probs)
    return out


@pytest.mark.parametrize("which", ["kin_model", "full_model", "ensemble_model", "history_model"])
def test_checkpoint_round_trip_is_exact(which, data, tmp_path, request):
    pred = request.getfixturevalue(which)
    path = save_checkpoint(pred, tmp_path / "model.pt")
    back = load_checkpoint(path, trials=data[2])
    assert back.get_params(deep=False).keys() == pred.get_params(deep=False).keys()
    w = make_windows(data[2], t_obs=10, horizon=5)
    for a, b in zip(_forecasts(pred, w), _forecasts(back, w)):
        np.testing.assert_array_equal(a, b)
    assert len(back.models_) == len(pred.models_) == int(pred.ensemble)
    for m, m_back in zip(pred.models_, back.models_):
        for k, v in m.state_dict().items():
            assert torch.equal(v, m_back.state_dict()[k])
    assert [h.to_dict() for h in back.histories_] == [h.to_dict() for h in pred.histories_]


def test_estimator_checkpoint_and_layout_errors(data, cache, tmp_path):
    train, valid, test = data
    est = FusionKVE(epochs=2, hidden=8, levels=2, cache_dir=cache).fit(train, valid)
    back = load_checkpoint(save_checkpoint(est, tmp_path / "est.pt"))
    w = make_windows(test, t_obs=10, horizon=0)
    np.testing.assert_array_equal(est.estimate(w), back.estimate(w))
    other = test.map(lambda t: t.replace(target_names=["a", "b", "c", "d", "e", "f"]))
    with pytest.raises(ValueError, match="target_names"):
        load_checkpoint(tmp_path / "est.pt", trials=other)
    no_events = test.map(lambda t: t.replace(events=None, event_names=None))
    with pytest.raises(ValueError, match="event_names"):
        load_checkpoint(tmp_path / "est.pt", trials=no_events)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"hello": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a daVinciNet checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def _streams_and_keeps_its_choice(est, trial, tmp_path, *fitted):
    """Streamed row by row with the chosen inputs it equals the batch beliefs; a checkpoint keeps the choice."""
    online = OnlineEstimator(est)
    stream = np.stack([online.step(trial.kinematics[t], trial.targets[t]) for t in range(len(trial))])
    np.testing.assert_allclose(stream, est.filter_trial(trial), atol=1e-9)
    back = load_checkpoint(save_checkpoint(est, tmp_path / "est.pt"))
    assert all(getattr(back, a) == getattr(est, a) for a in fitted)
    np.testing.assert_array_equal(back.filter_trial(trial), est.filter_trial(trial))


def test_estimator_position_inputs_are_chosen_on_the_validation_user(data, cache, tmp_path):
    train, valid, test = data
    kw = dict(modalities=("kinematics",), epochs=3, hidden=8, levels=2, cache_dir=cache, memory=None)
    both = FusionKVE(positions=("relative", True), **kw).fit(train, valid)
    singles = {p: FusionKVE(positions=p, **kw).fit(train, valid) for p in ("relative", True)}
    assert set(both.position_scores_) == {"relative", True}
    for p, single in singles.items():  # each candidate's score is its own fit's early-stopping score
        assert both.position_scores_[p] == min(single.histories_["kinematics"].valid_loss)
    kept = min(("relative", True), key=lambda p: both.position_scores_[p])
    assert both.positions_ == kept and both.positions == ("relative", True)
    trial = test[0]
    np.testing.assert_allclose(both.filter_trial(trial), singles[kept].filter_trial(trial), atol=1e-12)
    _streams_and_keeps_its_choice(both, trial, tmp_path, "positions_", "position_scores_")
    # the cross-fitted estimators read the chosen inputs (they do not choose again)
    fixed = FusionKVE(positions=kept, **kw).fit(train, valid)
    fixed.weights_ = both.weights_
    for a, b in zip(both.crossfit_beliefs(train, valid, 2), fixed.crossfit_beliefs(train, valid, 2)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    # no validation user: the first candidate, no scores
    alone = FusionKVE(positions=(True, "relative"), **kw).fit(train)
    assert alone.positions_ is True and alone.position_scores_ == {}
    for bad in ((), ("absolute",), "both"):
        with pytest.raises(ValueError, match="positions"):
            FusionKVE(positions=bad, **kw).fit(train, valid)


def test_estimator_angle_inputs_are_chosen_after_the_positions(data, cache, tmp_path):
    train, valid, test = data
    kw = dict(modalities=("kinematics",), epochs=3, hidden=8, levels=2, cache_dir=cache, memory=None)
    both = FusionKVE(positions=("relative", True), angles=("sincos", "drop"), **kw).fit(train, valid)
    pos = FusionKVE(positions=("relative", True), **kw).fit(train, valid)  # the first step alone
    assert both.positions_ == pos.positions_ and both.position_scores_ == pos.position_scores_
    singles = {a: FusionKVE(positions=pos.positions_, angles=a, **kw).fit(train, valid) for a in ("sincos", "drop")}
    for a, single in singles.items():  # then each angle candidate with the chosen positions
        assert both.angle_scores_[a] == min(single.histories_["kinematics"].valid_loss)
    kept = min(("sincos", "drop"), key=both.angle_scores_.get)
    assert both.angles_ == kept and both.angles == ("sincos", "drop")
    trial = test[0]
    np.testing.assert_allclose(both.filter_trial(trial), singles[kept].filter_trial(trial), atol=1e-12)
    _streams_and_keeps_its_choice(both, trial, tmp_path, "angles_", "angle_scores_", "positions_")
    fixed = FusionKVE(positions=pos.positions_, angles=kept, **kw).fit(train, valid)
    fixed.weights_ = both.weights_
    for a, b in zip(both.crossfit_beliefs(train, valid, 2), fixed.crossfit_beliefs(train, valid, 2)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert FusionKVE(angles=("drop", "sincos"), **kw).fit(train).angles_ == "drop"  # no validation user
    with pytest.raises(ValueError, match="angles"):
        FusionKVE(angles=("degrees",), **kw).fit(train, valid)


def _stream_vs_batch(pred, trial, atol):
    online = OnlinePredictor(pred)
    ticks = online.run(trial)
    assert all(f.trajectory is None and f.states is None for f in ticks[:online.T - 1])
    w = make_windows(TrialSet([trial], "one", pred.state_names_), t_obs=online.T, horizon=0)
    assert len(w) == len(ticks) - online.T + 1
    if "trajectory" in pred.tasks:
        batch = pred.predict_trajectory(w, 5)
        stream = np.stack([ticks[t].trajectory for t in w.t])
        np.testing.assert_allclose(stream, batch.mean, atol=atol)
        if batch.cov is not None:
            np.testing.assert_allclose(np.stack([ticks[t].trajectory_cov for t in w.t]), batch.cov,
                                       rtol=1e-6, atol=atol)
    if "state" in pred.tasks:
        np.testing.assert_allclose(np.stack([ticks[t].states for t in w.t]),
                                   pred.predict_states(w, 5).probs, atol=atol)
    if pred.estimator_ is not None:
        beliefs = pred.estimator_.filter_trial(trial)
        np.testing.assert_allclose(np.stack([f.belief for f in ticks]), beliefs, atol=atol)
    return online


def test_online_kinematics_model_equals_batch(kin_model, data):
    trial = data[2][0]
    online = _stream_vs_batch(kin_model, trial, atol=1e-9)
    # reset starts a new recording
    online.reset()
    first = online.step(trial.kinematics[0], trial.targets[0], events=trial.events[0])
    assert first.t == 0 and first.trajectory is None and first.belief.shape == (len(kin_model.state_names_),)
    with pytest.raises(ValueError, match="kinematics must be 20 finite values"):
        online.step(trial.kinematics[0][:5], trial.targets[0], events=trial.events[0])
    with pytest.raises(ValueError, match="events modality needs"):
        OnlineEstimator(kin_model.estimator_).step(trial.kinematics[0], trial.targets[0])


def test_online_full_model_equals_batch(full_model, data):
    # the frame features of a single frame may differ from the cached batch ones in the last
    # float32 digits; the RoI tracker and everything after it are the same computation
    online = _stream_vs_batch(full_model, data[2][0], atol=1e-4)
    assert online.needs_frames
    with pytest.raises(ValueError, match="needs the frame"):
        online.step(data[2][0].kinematics[0], data[2][0].targets[0])


def test_online_base_filter_and_ensemble_equal_batch(ensemble_model, data):
    # the Kalman base runs inside the tick, and the two members are averaged as in batch
    _stream_vs_batch(ensemble_model, data[2][0], atol=1e-9)


def test_online_history_encoder_equals_batch(history_model, data):
    # the beliefs the tick keeps go through the history encoder and its gate as in batch
    _stream_vs_batch(history_model, data[2][0], atol=1e-9)


def test_online_streams_a_whole_history_recogniser(recognizer_model, data, tmp_path):
    # the estimator's GRU steps once per tick; beliefs and forecasts are the batch ones
    assert isinstance(recognizer_model.estimator_, RNNFilter) and not recognizer_model.needs_video
    online = _stream_vs_batch(recognizer_model, data[2][0], atol=1e-9)
    assert not online.needs_frames
    with pytest.raises(TypeError, match="cannot store an estimator of type RNNFilter"):
        save_checkpoint(recognizer_model, tmp_path / "rnn.pt")
    assert not (tmp_path / "rnn.pt").exists()


def test_online_float32_is_close(kin_model, data):
    trial = data[2][0]
    a = OnlinePredictor(kin_model, dtype="float32").run(trial)
    b = OnlinePredictor(kin_model).run(trial)
    np.testing.assert_allclose(a[-1].trajectory, b[-1].trajectory, atol=1e-3)
    with pytest.raises(ValueError, match="dtype"):
        OnlinePredictor(kin_model, dtype="float16")


def test_job_record_names_the_inputs_chosen_on_the_validation_user(recognizer_model, kin_model):
    from benchmarks.run.jobs import validation_choices

    est = recognizer_model.estimator_  # rnn-filter chose among positions=("absolute", "relative")
    assert est.positions_ in ("absolute", "relative") and len(est.position_scores_) == 2
    assert validation_choices(recognizer_model) == {"estimator.positions": est.positions_}
    assert validation_choices(kin_model) == {}  # one angle mode and one position input given: nothing chosen
    assert validation_choices(est) == {"positions": est.positions_}
