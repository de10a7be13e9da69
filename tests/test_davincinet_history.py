"""How the state decoder reads the estimator's history: ``history_input`` and ``history_noise``."""

import numpy as np
import pytest
import torch

from dvbase.checks import default_check_data
from dvbase.data import TrialSet, make_windows
from davincinet.checkpoint import load_checkpoint, save_checkpoint
from davincinet.fusion import FusionKVE
from davincinet.model import HISTORY_INPUTS, DaVinciNet, ModelConfig
from davincinet.online import OnlinePredictor
from davincinet.predictors import DaVinciNetPredictor, mix_beliefs

TINY = dict(kin_hidden=8, scene_hidden=8, roi_hidden=8, decoder_hidden=12, scene_dim=16, roi_features=8,
            history_hidden=6, epochs=1, batch_size=32, t_obs=10, horizon=5, train_stride=3, valid_stride=3,
            progress=False)
KIN_EVENTS = ("kinematics", "events")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("dvcache"))


@pytest.fixture(scope="module")
def data():
    d = default_check_data(0)
    u = d.users()
    return d.select(users=u[:2]), d.select(users=u[1]), d.select(users=u[2])


def fit(data, cache, variant="kin", modalities=KIN_EVENTS, **kw):
    train, valid, _ = data
    est = FusionKVE(modalities=modalities, epochs=2, hidden=8, levels=2, cache_dir=cache)
    return DaVinciNetPredictor(variant=variant, estimator=est, cache_dir=cache, **{**TINY, **kw}).fit(train, valid)


@pytest.fixture(scope="module")
def encoder_model(data, cache):
    return fit(data, cache, history_input="encoder", history_noise=0.5)


@pytest.fixture(scope="module")
def gated_model(data, cache):
    return fit(data, cache, history_input="gated", probabilistic=True)


def test_history_encoder_shapes():
    torch.manual_seed(0)
    batch = {"kin": torch.randn(2, 5, 4), "target_hist": torch.randn(2, 5, 6),
             "state_hist": torch.softmax(torch.randn(2, 5, 3), dim=2)}
    for how in ("encoder", "gated"):
        cfg = ModelConfig(4, 6, 3, 5, trajectory_inputs=("kin",), state_inputs=("kin",), kin_hidden=4,
                          decoder_hidden=6, history_input=how, history_hidden=7)
        m = DaVinciNet(cfg)
        assert cfg.history_encoder and m.state.q_dim == 4 + 7
        out = m(batch, 3)
        assert out["trajectory"].shape == (2, 3, 6) and out["state"].shape == (2, 3, 3)
        Q = m.feature_tensor(m.encode(batch), cfg.state_inputs)
        feats, g = m.history_features(Q, batch["state_hist"], return_gate=True)
        assert feats.shape == (2, 5, 4 + 7)
        assert torch.equal(feats[..., :4], Q)  # Q itself passes unchanged
        if how == "gated":
            assert g.shape == (2, 5, 7) and bool(((g > 0) & (g < 1)).all())
        else:
            assert g is None
        # the history reaches the forecast through the encoder: other beliefs, other forecast
        other = dict(batch, state_hist=torch.softmax(torch.randn(2, 5, 3), dim=2))
        assert not torch.allclose(m(other, 3)["state"], out["state"])
        assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    # "encoder" with no other encoder: the history's states are the decoder's whole Q
    cfg = ModelConfig(4, 6, 3, 5, trajectory_inputs=None, state_inputs=(), history_input="encoder",
                      history_hidden=5, decoder_hidden=6)
    assert DaVinciNet(cfg)(batch, 2)["state"].shape == (2, 2, 3)
    # the default wiring has no history encoder; a config without the field reads as "target"
    cfg = ModelConfig(4, 6, 3, 5, trajectory_inputs=("kin",), state_inputs=("kin",), kin_hidden=4)
    assert cfg.history_input == "target" and not cfg.history_encoder and not hasattr(DaVinciNet(cfg), "history")
    old = {k: v for k, v in cfg.to_dict().items() if k not in ("history_input", "history_hidden")}
    assert ModelConfig.from_dict(old) == cfg


def test_bad_values_are_clear_errors(data, cache):
    with pytest.raises(ValueError, match="history_input must be one of"):
        ModelConfig(4, 6, 3, 5, history_input="decoder")
    with pytest.raises(ValueError, match="gates the history against Q"):
        ModelConfig(4, 6, 3, 5, trajectory_inputs=None, state_inputs=(), history_input="gated")
    train, valid, _ = data
    for kw, match in ((dict(history_input="decoder"), "history_input must be one of"),
                      (dict(history_noise=1.5), r"history_noise must be in \[0, 1\]"),
                      (dict(history_noise=-0.1), r"history_noise must be in \[0, 1\]"),
                      (dict(history_hidden=0), "history_hidden must be a whole number"),
                      (dict(variant="state-est", history_input="gated"), "has no encoders on its state decoder")):
        pred = DaVinciNetPredictor(**{**TINY, "variant": "kin", **kw})
        assert pred.get_params()[next(iter(kw))] == next(iter(kw.values()))  # stored unchanged
        with pytest.raises(ValueError, match=match):
            pred.fit(train, valid)
    assert set(HISTORY_INPUTS) == {"target", "encoder", "gated"}


def test_default_is_the_target_series(data, cache):
    assert DaVinciNetPredictor().history_input == "target" and DaVinciNetPredictor().history_noise == 0.0
    a = fit(data, cache)
    b = fit(data, cache, history_input="target", history_noise=0.0, history_hidden=99)
    assert not hasattr(a.model_, "history")
    w = make_windows(data[2], t_obs=10, horizon=5)
    np.testing.assert_array_equal(a.predict_states(w, 5).probs, b.predict_states(w, 5).probs)
    np.testing.assert_array_equal(a.predict_trajectory(w, 5).mean, b.predict_trajectory(w, 5).mean)


def test_mix_beliefs():
    b = torch.softmax(torch.randn(4, 6, 3, generator=torch.Generator().manual_seed(0)), dim=2)
    assert mix_beliefs(b, 0.0, np.random.default_rng(0)) is b
    m1 = mix_beliefs(b, 0.6, np.random.default_rng(1))
    np.testing.assert_array_equal(m1, mix_beliefs(b, 0.6, np.random.default_rng(1)))  # seeded
    assert m1.shape == b.shape and m1.dtype == b.dtype and not torch.equal(m1, b)
    np.testing.assert_allclose(m1.sum(dim=2), 1.0, atol=1e-6)
    assert bool((m1 >= 0).all())
    # one weight a and one distribution u per window: m_t - m_s = (1 - a)(b_t - b_s) for any rows t, s
    ratio = (m1[:, 1:] - m1[:, :1]) / (b[:, 1:] - b[:, :1])
    a = 1.0 - ratio.flatten(1)
    np.testing.assert_allclose(a, a[:, :1].expand_as(a), atol=1e-4)
    assert bool(((a >= -1e-4) & (a <= 0.6 + 1e-4)).all())


def test_noise_changes_training_only(encoder_model, data, cache):
    quiet = fit(data, cache, history_input="encoder")
    again = fit(data, cache, history_input="encoder", history_noise=0.5)
    w = make_windows(data[2], t_obs=10, horizon=5)
    p = encoder_model.predict_states(w, 5).probs
    assert p.shape == (len(w), 5, len(encoder_model.state_names_))
    np.testing.assert_array_equal(p, encoder_model.predict_states(w, 5).probs)  # prediction draws nothing
    np.testing.assert_array_equal(p, again.predict_states(w, 5).probs)  # the draws are seeded
    assert not np.array_equal(p, quiet.predict_states(w, 5).probs)  # training saw other beliefs
    # the noise does not touch the other streams: the same initial weights and batch order
    noisy_loss, quiet_loss = encoder_model.history_.train_loss, quiet.history_.train_loss
    assert len(noisy_loss) == len(quiet_loss) and noisy_loss != quiet_loss


@pytest.mark.parametrize("which", ["encoder_model", "gated_model"])
def test_checkpoint_round_trip(which, data, tmp_path, request):
    pred = request.getfixturevalue(which)
    back = load_checkpoint(save_checkpoint(pred, tmp_path / "model.pt"), trials=data[2])
    assert back.history_input == pred.history_input and back.config_ == pred.config_
    assert hasattr(back.model_, "history") and hasattr(back.model_, "history_gate") == (which == "gated_model")
    w = make_windows(data[2], t_obs=10, horizon=5)
    np.testing.assert_array_equal(pred.predict_states(w, 5).probs, back.predict_states(w, 5).probs)
    a, b = pred.predict_trajectory(w, 5), back.predict_trajectory(w, 5)
    np.testing.assert_array_equal(a.mean, b.mean)
    if a.cov is not None:
        np.testing.assert_array_equal(a.cov, b.cov)


def _online_equals_batch(pred, trial, atol):
    ticks = OnlinePredictor(pred).run(trial)
    w = make_windows(TrialSet([trial], "one", pred.state_names_), t_obs=int(pred.t_obs), horizon=0)
    np.testing.assert_allclose(np.stack([ticks[t].states for t in w.t]), pred.predict_states(w, 5).probs,
                               atol=atol)
    if "trajectory" in pred.tasks:
        np.testing.assert_allclose(np.stack([ticks[t].trajectory for t in w.t]),
                                   pred.predict_trajectory(w, 5).mean, atol=atol)


@pytest.mark.parametrize("which", ["encoder_model", "gated_model"])
def test_online_equals_batch(which, data, request):
    _online_equals_batch(request.getfixturevalue(which), data[2][0], atol=1e-9)


def test_online_full_model_gated_equals_batch(data, cache):
    # the full model with the scene backbone trained on frames, so that the online tick and the
    # batch read the same frames (no frozen features computed one frame at a time)
    pred = fit(data, cache, variant="full", history_input="gated", history_noise=0.3, scene_input="frames",
               image_size=32)
    _online_equals_batch(pred, data[2][0], atol=1e-6)
