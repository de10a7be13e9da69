"""The daVinciNet encoders: kinematics (input attention), scene and RoI tool-scene.

Each encoder maps an observation window to a sequence of hidden states, shape
(B, T_obs, n); the model concatenates them over the feature axis into the
feature tensor Q that the decoders attend over.

- :class:`InputAttentionEncoder` (``H_kin``): an LSTM whose input at step t is the
  kinematic vector re-weighted by DA-RNN input attention (Qin et al., IJCAI 2017)::

      e_t^k   = v_e^T tanh(W_e [h_{t-1}; s_{t-1}] + U_e x^k)     x^k in R^T: series k
      alpha_t = softmax_k(e_t)                                  over the l series
      h_t     = LSTM(alpha_t * x_t, (h_{t-1}, s_{t-1}))

- :class:`SceneEncoder` (``H_scene``): per-frame features of the whole endoscope frame
  (a backbone's output, or the backbone itself when trained end to end), projected
  to ``m`` (1024 in the paper), then an LSTM.
- :class:`RoIEncoder` (``H_RoI``): per instrument, a crop around its end-effector
  through two convolutions with ReLU to 100 features, then one LSTM per instrument.

The per-frame parts (:meth:`SceneEncoder.embed`, :meth:`RoIEncoder.embed`) are
separate from the recurrences so that a frame is embedded once and reused by every
window that observes it (batch prediction and online inference).
"""

from __future__ import annotations

import math
from typing import List

import torch
import torch.nn.functional as F
from torch import nn

from ._compiled import compiled


def input_attention_encode(x: torch.Tensor, W_e: torch.Tensor, b_e: torch.Tensor, U_e: torch.Tensor,
                           v_e: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor, b_ih: torch.Tensor,
                           b_hh: torch.Tensor) -> List[torch.Tensor]:
    """The input-attention LSTM recurrence (a pure function; TorchScript compiles it).

    Parameters
    ----------
    x : Tensor, shape (B, T, l)
    W_e, b_e : Tensor, shapes (T, 2n), (T,)
    U_e : Tensor, shape (T, T)
    v_e : Tensor, shape (1, T)
    w_ih, w_hh, b_ih, b_hh : Tensor, shapes (4n, l), (4n, n), (4n,), (4n,)
        The LSTM cell (hidden n), as in :class:`torch.nn.LSTMCell`.

    Returns
    -------
    [H, alpha] : Tensors of shapes (B, T, n) and (B, T, l)
        Hidden states and the attention weights of every step.
    """
    B = x.shape[0]
    T = x.shape[1]
    ux = F.linear(x.transpose(1, 2), U_e)  # (B, l, T): the series term, the same at every step
    h = torch.zeros(B, w_hh.shape[1], dtype=x.dtype, device=x.device)
    s = h
    hs: List[torch.Tensor] = []
    alphas: List[torch.Tensor] = []
    for t in range(T):
        e = F.linear(torch.tanh(F.linear(torch.cat([h, s], 1), W_e, b_e).unsqueeze(1) + ux), v_e).squeeze(2)
        alpha = torch.softmax(e, 1)  # over the l series
        h, s = torch.lstm_cell(alpha * x[:, t], [h, s], w_ih, w_hh, b_ih, b_hh)
        hs.append(h)
        alphas.append(alpha)
    return [torch.stack(hs, 1), torch.stack(alphas, 1)]


def compiled_encode():
    """:func:`input_attention_encode` compiled with TorchScript (once per process)."""
    return compiled(input_attention_encode)


class InputAttentionEncoder(nn.Module):
    """LSTM over the kinematic series with DA-RNN input attention.

    Parameters
    ----------
    n_inputs : int
        Number of input series l.
    t_obs : int
        Window length T (the attention scores each whole series of length T).
    hidden : int, default 32
        n_kin.
    """

    def __init__(self, n_inputs: int, t_obs: int, hidden: int = 32):
        super().__init__()
        self.n_inputs, self.t_obs, self.hidden = int(n_inputs), int(t_obs), int(hidden)
        self.W_e = nn.Linear(2 * self.hidden, self.t_obs)
        self.U_e = nn.Linear(self.t_obs, self.t_obs, bias=False)
        self.v_e = nn.Linear(self.t_obs, 1, bias=False)
        self.cell = nn.LSTMCell(self.n_inputs, self.hidden)

    def forward(self, x: torch.Tensor, return_attention: bool = False, compiled: bool = False):
        """Encode a batch of windows.

        Parameters
        ----------
        x : Tensor, shape (B, T, l)
        return_attention : bool, default False
        compiled : bool, default False
            Run the TorchScript version (the same numbers, less overhead per step).

        Returns
        -------
        H : Tensor, shape (B, T, n_kin)
        alpha : Tensor, shape (B, T, l)
            Only with ``return_attention``: the input-attention weights per step.
        """
        B, T, l = x.shape
        if T != self.t_obs or l != self.n_inputs:
            raise ValueError(f"InputAttentionEncoder expects (B, {self.t_obs}, {self.n_inputs}), "
                             f"got {tuple(x.shape)}")
        fn = compiled_encode() if compiled else input_attention_encode
        c = self.cell
        H, alpha = fn(x, self.W_e.weight, self.W_e.bias, self.U_e.weight, self.v_e.weight,
                      c.weight_ih, c.weight_hh, c.bias_ih, c.bias_hh)
        return (H, alpha) if return_attention else H


class KeypointCNN(nn.Module):
    """Frames to spatial soft-argmax keypoints (Levine et al., JMLR 2016).

    Three convolutions make ``keypoints`` feature maps; each map's softmax over the
    image positions gives the expected position (u, v) in [-1, 1] of what it
    responds to, and its maximum says how strongly. Unlike a globally pooled
    backbone it keeps where things are (a target marker, a tool tip), which is what
    a trajectory forecast needs from the scene.

    Parameters
    ----------
    keypoints : int, default 32
    channels : (int, int), default (16, 32)
        Channels of the first two convolutions (stride 2 each).

    Input (B, 3, S, S) in [0, 1]; output (B, 3 * keypoints).
    """

    def __init__(self, keypoints: int = 32, channels: tuple = (16, 32)):
        super().__init__()
        c1, c2 = (int(c) for c in channels)
        self.keypoints = int(keypoints)
        self.out_features = 3 * self.keypoints
        self.conv = nn.Sequential(
            nn.Conv2d(3, c1, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(c2, self.keypoints, 3, padding=1))
        self.log_temperature = nn.Parameter(torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Keypoints of a batch of frames.

        Parameters
        ----------
        x : Tensor, shape (B, 3, S, S)
            Float frames in [0, 1] (normalised here as ``(x - 0.5) / 0.25``).

        Returns
        -------
        Tensor, shape (B, 3 * keypoints)
            Expected horizontal positions u of every map, then vertical positions v
            (both in [-1, 1]), then each map's maximum response. The softmax
            temperature ``exp(log_temperature)`` is learned.
        """
        f = self.conv((x - 0.5) / 0.25)  # (B, K, h, w)
        B, K, h, w = f.shape
        attn = torch.softmax(f.flatten(2) / torch.exp(self.log_temperature), dim=2).reshape(B, K, h, w)
        v = torch.linspace(-1.0, 1.0, h, dtype=f.dtype, device=f.device)
        u = torch.linspace(-1.0, 1.0, w, dtype=f.dtype, device=f.device)
        pu = (attn.sum(dim=2) * u).sum(dim=2)  # (B, K)
        pv = (attn.sum(dim=3) * v).sum(dim=2)
        return torch.cat([pu, pv, f.flatten(2).amax(dim=2)], dim=1)


class SceneEncoder(nn.Module):
    """Whole-frame features, projected to ``m``, then an LSTM.

    Parameters
    ----------
    in_features : int
        Size of the per-frame input: the backbone's ``out_features`` when
        ``backbone`` is given, else the size of the precomputed features.
    m : int, default 1024
        Projected feature size (the paper's CNN feature size).
    hidden : int, default 32
        n_scene.
    backbone : nn.Module, optional
        Trained end to end: takes frames (B, 3, S, S) in [0, 1], returns
        (B, in_features). Without it the input is a precomputed feature vector.
    """

    def __init__(self, in_features: int, m: int = 1024, hidden: int = 32, backbone: nn.Module | None = None):
        super().__init__()
        self.in_features, self.m, self.hidden = int(in_features), int(m), int(hidden)
        self.backbone = backbone
        self.project = nn.Linear(self.in_features, self.m)
        self.lstm = nn.LSTM(self.m, self.hidden, batch_first=True)

    def embed(self, frames: torch.Tensor) -> torch.Tensor:
        """Per-frame embedding (the recurrence's input).

        Parameters
        ----------
        frames : Tensor
            (N, 3, S, S) uint8 frames when the encoder has a backbone, else
            (N, in_features) features.

        Returns
        -------
        Tensor, shape (N, m)
        """
        if self.backbone is not None:
            x = frames.to(self.project.weight.dtype) / 255.0
            x = self.backbone(x)
        else:
            x = frames.to(self.project.weight.dtype)
        return torch.relu(self.project(x))

    def forward(self, emb: torch.Tensor) -> torch.Tensor:
        """The LSTM over a window of frame embeddings (state zero at the window's first row).

        Parameters
        ----------
        emb : Tensor, shape (B, T, m)
            Per-frame embeddings from :meth:`embed`.

        Returns
        -------
        Tensor, shape (B, T, n_scene)
        """
        return self.lstm(emb)[0]


class RoIEncoder(nn.Module):
    """Per-instrument crops through two convolutions to 100 features, then an LSTM each.

    Parameters
    ----------
    crop_size : int, default 32
        Side of the square crops.
    n_arms : int, default 2
    features : int, default 100
        Output of the convolutional part per crop.
    hidden : int, default 32
        n_RoI, per instrument (the LSTMs of the two instruments are separate; the
        convolutions are shared).
    channels : (int, int), default (16, 32)
        Output channels of the two convolutions.
    """

    def __init__(self, crop_size: int = 32, n_arms: int = 2, features: int = 100, hidden: int = 32,
                 channels: tuple = (16, 32)):
        super().__init__()
        self.crop_size, self.n_arms, self.features, self.hidden = int(crop_size), int(n_arms), int(features), int(hidden)
        c1, c2 = (int(c) for c in channels)
        self.conv = nn.Sequential(
            nn.Conv2d(3, c1, kernel_size=5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(c1, c2, kernel_size=3, stride=2, padding=1), nn.ReLU(),
        )
        side = math.ceil(math.ceil(self.crop_size / 2) / 2)  # after two stride-2 convolutions
        self.fc = nn.Linear(c2 * side * side, self.features)
        self.lstms = nn.ModuleList(nn.LSTM(self.features, self.hidden, batch_first=True)
                                   for _ in range(self.n_arms))

    @property
    def out_features(self) -> int:
        """Size of a step's hidden state, ``n_arms * hidden`` (the instruments' LSTMs side by side)."""
        return self.n_arms * self.hidden

    def embed(self, crops: torch.Tensor) -> torch.Tensor:
        """Per-row crop features.

        Parameters
        ----------
        crops : Tensor, shape (N, n_arms, 3, S, S), uint8

        Returns
        -------
        Tensor, shape (N, n_arms, features)
        """
        N = crops.shape[0]
        if crops.shape[1:] != (self.n_arms, 3, self.crop_size, self.crop_size):
            raise ValueError(f"RoIEncoder expects crops (N, {self.n_arms}, 3, {self.crop_size}, "
                             f"{self.crop_size}), got {tuple(crops.shape)}")
        x = crops.reshape(N * self.n_arms, 3, self.crop_size, self.crop_size)
        x = x.to(self.fc.weight.dtype) / 255.0
        x = self.conv(x).flatten(1)
        return torch.relu(self.fc(x)).reshape(N, self.n_arms, self.features)

    def forward(self, emb: torch.Tensor) -> torch.Tensor:
        """One LSTM per instrument over a window of crop embeddings, outputs concatenated.

        Parameters
        ----------
        emb : Tensor, shape (B, T, n_arms, features)
            Per-row crop embeddings from :meth:`embed`.

        Returns
        -------
        Tensor, shape (B, T, n_arms * n_RoI)
            Instrument k's hidden states in columns ``k * n_RoI .. (k + 1) * n_RoI - 1``.
        """
        return torch.cat([lstm(emb[:, :, k])[0] for k, lstm in enumerate(self.lstms)], dim=2)


class HistoryEncoder(nn.Module):
    """An LSTM over the state estimator's beliefs of the window (``H_hist``).

    The alternative to reading the beliefs as the state decoder's target series
    (``ModelConfig.history_input = "encoder"`` or ``"gated"``): their hidden states
    join the feature tensor Q that the decoder attends over, so the decoder weighs
    them against the other encoders' features instead of starting from them.

    Parameters
    ----------
    n_states : int
        K, the size of one belief.
    hidden : int, default 16
        n_hist.
    """

    def __init__(self, n_states: int, hidden: int = 16):
        super().__init__()
        self.n_states, self.hidden = int(n_states), int(hidden)
        self.lstm = nn.LSTM(self.n_states, self.hidden, batch_first=True)

    def forward(self, beliefs: torch.Tensor) -> torch.Tensor:
        """Encode a window of beliefs (state zero at the window's first row).

        Parameters
        ----------
        beliefs : Tensor, shape (B, T, K)
            The estimator's probabilities per row.

        Returns
        -------
        Tensor, shape (B, T, n_hist)
        """
        if beliefs.shape[2] != self.n_states:
            raise ValueError(f"HistoryEncoder expects beliefs (B, T, {self.n_states}), got {tuple(beliefs.shape)}")
        return self.lstm(beliefs)[0]


class HistoryGate(nn.Module):
    """A sigmoid gate per history unit and row, from both paths: ``[q_t; g_t * h_t]``.

    ``g_t = sigmoid(W_g [q_t; h_t] + b_g)`` in (0, 1)^n_hist, so the net can shut
    the history (g near 0) in the windows where Q is the better guide, and open it
    where the history helps. Q itself passes unchanged.

    Parameters
    ----------
    q_dim : int
        Feature size of Q (the state decoder's encoders).
    hist_dim : int
        n_hist.
    """

    def __init__(self, q_dim: int, hist_dim: int):
        super().__init__()
        self.q_dim, self.hist_dim = int(q_dim), int(hist_dim)
        self.gate = nn.Linear(self.q_dim + self.hist_dim, self.hist_dim)

    def forward(self, Q: torch.Tensor, H: torch.Tensor, return_gate: bool = False):
        """The gated feature tensor.

        Parameters
        ----------
        Q : Tensor, shape (B, T, q_dim)
        H : Tensor, shape (B, T, hist_dim)
        return_gate : bool, default False

        Returns
        -------
        Tensor, shape (B, T, q_dim + hist_dim)
            ``[Q; g * H]``.
        g : Tensor, shape (B, T, hist_dim)
            Only with ``return_gate``.
        """
        g = torch.sigmoid(self.gate(torch.cat([Q, H], dim=2)))
        out = torch.cat([Q, g * H], dim=2)
        return (out, g) if return_gate else out
