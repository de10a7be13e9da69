"""daVinciNet building blocks against independent NumPy forms of the same equations."""

import numpy as np
import pytest
import torch

from davincinet.decoders import AttentionDecoder
from davincinet.encoders import InputAttentionEncoder, KeypointCNN, RoIEncoder, SceneEncoder
from davincinet.fusion import select_weights, simplex_grid
from davincinet.model import DaVinciNet, ModelConfig
from davincinet.tcn import CausalTCN, TCNStream
from davincinet.training import state_loss, trajectory_loss


def _np(t):
    return t.detach().double().numpy()


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _lstm_step(cell, x, h, c):
    """torch's LSTMCell in NumPy: gates i, f, g, o."""
    z = _np(cell.weight_ih) @ x + _np(cell.bias_ih) + _np(cell.weight_hh) @ h + _np(cell.bias_hh)
    i, f, g, o = np.split(z, 4)
    c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
    return _sigmoid(o) * np.tanh(c), c


def _softmax(x):
    e = np.exp(x - x.max())
    return e / e.sum()


def input_attention_numpy(enc, x):
    """DA-RNN's input attention written out for one window x (T, l)."""
    T, l = x.shape
    We, be, Ue, ve = _np(enc.W_e.weight), _np(enc.W_e.bias), _np(enc.U_e.weight), _np(enc.v_e.weight)[0]
    h = c = np.zeros(enc.hidden)
    H, A = [], []
    for t in range(T):
        e = np.array([ve @ np.tanh(We @ np.concatenate([h, c]) + be + Ue @ x[:, k]) for k in range(l)])
        a = _softmax(e)
        h, c = _lstm_step(enc.cell, a * x[t], h, c)
        H.append(h)
        A.append(a)
    return np.array(H), np.array(A)


def attention_decoder_numpy(dec, Q, y, horizon, bias=None):
    """The decoder recurrence written out for one window: Q (T, q) or None, y (T, y_dim), bias (out,)."""
    att = dec.attention
    We, be = _np(dec.embed.weight), _np(dec.embed.bias)
    Wo, bo = _np(dec.out.weight), _np(dec.out.bias)
    d = s = np.zeros(dec.hidden)

    def context(d, s):
        if att is None:
            return np.zeros(0)
        Wd, bd, Ud, vd = _np(att.W_d.weight), _np(att.W_d.bias), _np(att.U_d.weight), _np(att.v_d.weight)[0]
        score = np.array([vd @ np.tanh(Wd @ np.concatenate([d, s]) + bd + Ud @ q) for q in Q])
        return _softmax(score) @ Q

    for t in range(len(y)):
        c = context(d, s)
        d, s = _lstm_step(dec.cell, We @ np.concatenate([y[t], c]) + be, d, s)
    outs = []
    prev = y[-1]
    for _ in range(horizon):
        c = context(d, s)
        out = Wo @ np.concatenate([d, c]) + bo + (0.0 if bias is None else bias)
        if dec.cumulative:  # the change from the previous value
            out = np.concatenate([prev + out[:dec.y_dim], out[dec.y_dim:]])
        outs.append(out)
        prev = {"identity": out, "softmax": _softmax(out), "mean": out[:dec.y_dim]}[dec.feedback]
        d, s = _lstm_step(dec.cell, We @ np.concatenate([prev, c]) + be, d, s)
    return np.array(outs)


def test_input_attention_matches_numpy_form():
    torch.manual_seed(0)
    enc = InputAttentionEncoder(n_inputs=5, t_obs=7, hidden=6).double()
    x = torch.randn(3, 7, 5, dtype=torch.float64)
    H, alpha = enc(x, return_attention=True)
    assert H.shape == (3, 7, 6) and alpha.shape == (3, 7, 5)
    np.testing.assert_allclose(_np(alpha.sum(dim=2)), 1.0, atol=1e-12)
    for b in range(3):
        Hn, An = input_attention_numpy(enc, _np(x[b]))
        np.testing.assert_allclose(_np(H[b]), Hn, atol=1e-10)
        np.testing.assert_allclose(_np(alpha[b]), An, atol=1e-10)
    # the TorchScript form computes the same numbers
    assert torch.equal(enc(x, compiled=True), H)


def test_input_attention_rejects_other_window_length():
    enc = InputAttentionEncoder(5, 7, 6)
    with pytest.raises(ValueError, match=r"expects \(B, 7, 5\)"):
        enc(torch.randn(2, 8, 5))


@pytest.mark.parametrize("q_dim,feedback,out_dim,cumulative", [
    (4, "identity", 3, False), (4, "identity", 3, True), (4, "softmax", 3, False), (0, "softmax", 3, False),
    (4, "mean", 6, False), (4, "mean", 6, True)])
def test_decoder_matches_numpy_form(q_dim, feedback, out_dim, cumulative):
    torch.manual_seed(1)
    dec = AttentionDecoder(q_dim, 3, out_dim, hidden=5, feedback=feedback, cumulative=cumulative).double()
    Q = torch.randn(2, 6, q_dim, dtype=torch.float64) if q_dim else None
    y = torch.randn(2, 6, 3, dtype=torch.float64)
    out = dec(Q, y, 4)
    assert out.shape == (2, 4, out_dim)
    for b in range(2):
        ref = attention_decoder_numpy(dec, None if Q is None else _np(Q[b]), _np(y[b]), 4)
        np.testing.assert_allclose(_np(out[b]), ref, atol=1e-10)
    assert torch.equal(dec(Q, y, 4, compiled=True), out)
    # forecasting fewer steps gives the first steps of the longer forecast
    np.testing.assert_allclose(_np(dec(Q, y, 2)), _np(out[:, :2]), atol=1e-14)
    # a per-window bias is added to every output before it is fed back
    bias = torch.randn(2, out_dim, dtype=torch.float64)
    out_b = dec(Q, y, 4, bias=bias)
    for b in range(2):
        ref = attention_decoder_numpy(dec, None if Q is None else _np(Q[b]), _np(y[b]), 4, _np(bias[b]))
        np.testing.assert_allclose(_np(out_b[b]), ref, atol=1e-10)
    assert torch.equal(dec(Q, y, 4, compiled=True, bias=bias), out_b)
    # the biased output is what is fed back, so later steps are not just shifted
    assert not torch.allclose(out_b[:, 1:] - bias[:, None], out[:, 1:])


def test_decoder_checks_its_inputs():
    dec = AttentionDecoder(4, 3, 3, hidden=5)
    with pytest.raises(ValueError, match="expects Q of shape"):
        dec(torch.randn(2, 6, 5), torch.randn(2, 6, 3), 2)
    with pytest.raises(ValueError, match="target series of size 3"):
        dec(torch.randn(2, 6, 4), torch.randn(2, 6, 2), 2)
    with pytest.raises(ValueError, match="feedback"):
        AttentionDecoder(4, 3, 3, feedback="argmax")
    with pytest.raises(ValueError, match="bias of shape"):
        dec(torch.randn(2, 6, 4), torch.randn(2, 6, 3), 2, bias=torch.randn(2, 4))


def test_scene_and_roi_encoders_shapes():
    torch.manual_seed(2)
    scene = SceneEncoder(in_features=10, m=12, hidden=4)
    emb = scene.embed(torch.randn(6, 10))
    assert emb.shape == (6, 12) and (emb >= 0).all()
    assert scene(emb.reshape(2, 3, 12)).shape == (2, 3, 4)
    roi = RoIEncoder(crop_size=16, features=9, hidden=4)
    crops = torch.randint(0, 256, (6, 2, 3, 16, 16), dtype=torch.uint8)
    e = roi.embed(crops)
    assert e.shape == (6, 2, 9)
    assert roi(e.reshape(2, 3, 2, 9)).shape == (2, 3, 8)
    with pytest.raises(ValueError, match="expects crops"):
        roi.embed(torch.zeros(6, 2, 3, 8, 8, dtype=torch.uint8))


def test_model_wiring_and_config_errors():
    cfg = ModelConfig(n_kin=4, n_targets=6, n_states=3, t_obs=5, trajectory_inputs=("kin",),
                      state_inputs=(), kin_hidden=4, decoder_hidden=6)
    assert cfg.encoders == ("kin",)
    m = DaVinciNet(cfg)
    batch = {"kin": torch.randn(2, 5, 4), "target_hist": torch.randn(2, 5, 6),
             "state_hist": torch.softmax(torch.randn(2, 5, 3), dim=2)}
    out = m(batch, 3)
    assert out["trajectory"].shape == (2, 3, 6) and out["state"].shape == (2, 3, 3)
    assert set(m(batch, 3, decoders=("state",))) == {"state"}
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    # a checkpoint written before the rename of trajectory_increments reads the same
    old = {("trajectory_increments" if k == "trajectory_cumulative" else k): v for k, v in cfg.to_dict().items()}
    assert ModelConfig.from_dict(old) == cfg
    # hyperparameters from a TOML file (floats as ints, lists for tuples) are coerced
    toml = ModelConfig(4, 6, 3, 5, trajectory_inputs=["kin"], state_inputs=None, dropout=0, roi_channels=[8, 16])
    assert toml.dropout == 0.0 and type(toml.dropout) is float and toml.roi_channels == (8, 16)
    with pytest.raises(ValueError, match="unknown encoder"):
        ModelConfig(4, 6, 3, 5, trajectory_inputs=("lidar",))
    with pytest.raises(ValueError, match="needs the estimator history"):
        ModelConfig(4, 6, 3, 5, trajectory_inputs=None, state_inputs=(), state_history=False)
    with pytest.raises(ValueError, match="scene_in"):
        ModelConfig(4, 6, 3, 5, trajectory_inputs=("scene", "kin"), state_inputs=None)


def test_state_history_ablation_ignores_the_history():
    torch.manual_seed(3)
    cfg = ModelConfig(4, 6, 3, 5, trajectory_inputs=None, state_inputs=("kin",), state_history=False,
                      kin_hidden=4, decoder_hidden=6)
    m = DaVinciNet(cfg)
    kin = torch.randn(2, 5, 4)
    a = m({"kin": kin, "state_hist": torch.rand(2, 5, 3)}, 2)["state"]
    b = m({"kin": kin, "state_hist": torch.rand(2, 5, 3)}, 2)["state"]
    assert torch.equal(a, b)


def test_losses():
    y = torch.zeros(2, 3, 2)
    out = torch.ones(2, 3, 2)
    assert float(trajectory_loss(out, y, False)) == pytest.approx(3.0)  # 1 per step, summed over 3
    prob = torch.cat([torch.zeros(2, 3, 2), torch.zeros(2, 3, 2)], dim=2)  # mean 0, log-variance 0
    assert float(trajectory_loss(prob, y, True)) == pytest.approx(0.0)
    logits = torch.zeros(2, 3, 4)
    labels = torch.tensor([[0, 1, -1], [2, -1, -1]])
    # uniform logits: log 4 per labeled frame, averaged per step, steps summed (the last step has none)
    assert float(state_loss(logits, labels)) == pytest.approx(2 * np.log(4))
    # step weights scale each step's error; more weights than steps use the first H
    w = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert float(trajectory_loss(out, y, False, w)) == pytest.approx(6.0)
    with pytest.raises(ValueError, match="one weight"):
        trajectory_loss(out, y, False, w[:2])


def test_causal_tcn_is_causal_and_its_stream_form_agrees():
    torch.manual_seed(4)
    net = CausalTCN(3, 4, hidden=5, levels=3).double().eval()
    x = torch.randn(1, 60, 3, dtype=torch.float64)
    y = net(x)
    x2 = x.clone()
    x2[0, 30:] = torch.randn(30, 3, dtype=torch.float64) * 10
    np.testing.assert_array_equal(_np(net(x2)[0, :30]), _np(y[0, :30]))
    assert not np.allclose(_np(net(x2)[0, 30:]), _np(y[0, 30:]))
    stream = TCNStream(net)
    online = torch.stack([stream.step(x[0, t]) for t in range(60)])
    np.testing.assert_allclose(_np(online), _np(y[0]), atol=1e-12)
    assert net.receptive_field == 1 + 2 * 2 * (2 ** 3 - 1)


def test_simplex_grid_and_weight_selection():
    g = simplex_grid(3, 0.25)
    assert len(g) == 15 and np.allclose(g.sum(axis=1), 1.0) and (g >= 0).all()
    with pytest.raises(ValueError, match="weight_step"):
        simplex_grid(2, 0.3)
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, 200)
    informative = np.eye(3)[labels] * 0.8 + 0.2 / 3
    noise = rng.dirichlet(np.ones(3), 200)
    w = select_weights([noise, informative], labels, 0.1)
    assert w[1] > w[0]
    np.testing.assert_allclose(select_weights([noise], labels), [1.0])


def test_chunked_batches_cover_every_window_once():
    from davincinet.training import chunked_batches

    rng = np.random.default_rng(0)
    batches = chunked_batches(103, 16, 4, rng)
    allidx = np.concatenate(batches)
    np.testing.assert_array_equal(np.sort(allidx), np.arange(103))
    assert all(len(b) <= 16 for b in batches)
    # made of runs of consecutive windows
    runs = sum(int(np.sum(np.diff(b) != 1)) + 1 for b in batches)
    assert runs <= 103 // 4 + 2
    np.testing.assert_array_equal(np.sort(np.concatenate(chunked_batches(10, 3, 1, rng))), np.arange(10))


def test_keypoints_find_a_bright_spot():
    torch.manual_seed(5)
    net = KeypointCNN(keypoints=4)
    x = torch.zeros(2, 3, 32, 32)
    x[0, :, 4:8, 4:8] = 1.0     # top left
    x[1, :, 24:28, 24:28] = 1.0  # bottom right
    out = net(x)
    assert out.shape == (2, 12)
    assert (out[:, :8].abs() <= 1).all()
    # a keypoint that responds to the spot moves with it
    u, v = out[:, :4], out[:, 4:8]
    assert ((u[1] - u[0]) * (v[1] - v[0]) > 0).any()


def test_expand_angles_modes():
    from davincinet.inputs import expand_angles
    names = ["x1", "ex1", "ey1", "g1"]
    X = np.array([[1.0, 0.5, -3.0, 2.0], [4.0, np.pi, 0.0, 5.0]])
    np.testing.assert_array_equal(expand_angles(X, names, "raw"), X)
    np.testing.assert_array_equal(expand_angles(X, names, "drop"), X[:, [0, 3]])
    sc = expand_angles(X, names, "sincos")
    assert sc.shape == (2, 6)
    np.testing.assert_allclose(sc[:, 2:4], np.sin(X[:, 1:3]))
    np.testing.assert_allclose(sc[:, 4:6], np.cos(X[:, 1:3]))
    with pytest.raises(ValueError):
        expand_angles(X, names, "degrees")
