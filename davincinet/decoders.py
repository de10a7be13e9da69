"""LSTM decoders with temporal attention over the feature tensor Q.

One decoder class serves both tasks. At every step the decoder attends over the
T_obs columns of Q with weights from its previous hidden and cell state (DA-RNN's
temporal attention), embeds the attended feature and the previous target value
with a learned affine map, and advances its LSTM::

    l_j^i  = v_d^T tanh(W_d [d_{j-1}; s_{j-1}] + U_d q_i)      i = 1..T_obs
    beta_j = softmax_i(l_j)
    c_j    = sum_i beta_j^i q_i
    y~_j   = W~ [y_{j-1}; c_j] + b~
    d_j, s_j = LSTM(y~_j, (d_{j-1}, s_{j-1}))

It first reads the observed target series y_1..y_T (teacher forced, as DA-RNN's
decoder does), then is unrolled over H future steps: step h outputs
``W_o [d; c] + b_o`` and feeds its prediction back as the next previous target, so
the first forecast follows the last observed value and each later one the previous
prediction.

- Trajectory decoder: the target series is the positions (relative to the last
  observed one, scaled); outputs r values per step, or 2r (mean and log-variance)
  with a probabilistic head.
- State decoder: the target series is the state estimator's belief history
  (K probabilities per step); outputs K logits per step, plus a fixed ``bias``
  per window (the log of the last belief, when the model predicts departures from
  it); the fed-back prediction is the softmax of those logits, that is the
  forecast distribution itself.

A decoder with ``q_dim = 0`` has no attention: its input is the target series alone
(the "estimator history only" ablation).

The recurrence is a pure function (:func:`attention_decode`) of the weights and the
inputs, written so that TorchScript compiles it: :func:`compiled_decode` is the same
computation without Python overhead per step, used for online inference (a test
checks that both give identical numbers).
"""

from __future__ import annotations

from typing import List, Optional

import torch
import torch.nn.functional as F
from torch import nn

from ._compiled import compiled

FEEDBACK = {"identity": 0, "softmax": 1, "mean": 2}


def attention_decode(Q: Optional[torch.Tensor], keys: Optional[torch.Tensor], y_hist: torch.Tensor,
                     horizon: int, feedback: int, y_dim: int, cumulative: bool,
                     W_d: Optional[torch.Tensor], b_d: Optional[torch.Tensor], v_d: Optional[torch.Tensor],
                     W_e: torch.Tensor, b_e: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor,
                     b_ih: torch.Tensor, b_hh: torch.Tensor, W_o: torch.Tensor, b_o: torch.Tensor,
                     bias: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The decoder recurrence (see the module docstring).

    Parameters
    ----------
    Q : Tensor, shape (B, T, q), or None (no attention)
    keys : Tensor, shape (B, T, q), or None
        ``U_d Q``.
    y_hist : Tensor, shape (B, T, y_dim)
    horizon : int
    feedback : int
        0: the output is fed back as it is; 1: its softmax; 2: its first ``y_dim`` values.
    y_dim : int
    cumulative : bool
        The first ``y_dim`` outputs of a step are added to the previous target value
        (the last observed one, then the previous forecast): the decoder predicts
        each step's change, and its forecasts are their running sums.
    W_d, b_d, v_d : Tensor, shapes (q, 2n'), (q,), (1, q), or None
        Attention weights (None without attention).
    W_e, b_e : Tensor, shapes (n', y_dim + q), (n',)
        The target embedding (affine map of ``[y; c]``); q = 0 without attention.
    w_ih, w_hh, b_ih, b_hh : Tensor, shapes (4n', n'), (4n', n'), (4n',), (4n',)
        The LSTM cell (hidden n'), as in :class:`torch.nn.LSTMCell`.
    W_o, b_o : Tensor, shapes (out, n' + q), (out,)
        The output layer on ``[d; c]``.
    bias : Tensor, shape (B, out), optional
        Added to every unrolled output before it is fed back.

    Returns
    -------
    Tensor, shape (B, horizon, out)
        The outputs of the ``horizon`` unrolled steps (after the changes are
        added, when ``cumulative``).
    """
    B = y_hist.shape[0]
    T = y_hist.shape[1]
    d = torch.zeros(B, w_hh.shape[1], dtype=y_hist.dtype, device=y_hist.device)
    s = d
    c = d[:, :0]  # no attention: an empty context
    outs: List[torch.Tensor] = []
    y_prev = y_hist[:, 0]
    for j in range(T + horizon):
        if Q is not None and keys is not None and W_d is not None and v_d is not None:
            score = F.linear(torch.tanh(F.linear(torch.cat([d, s], 1), W_d, b_d).unsqueeze(1) + keys), v_d)
            c = torch.bmm(torch.softmax(score.squeeze(2), 1).unsqueeze(1), Q).squeeze(1)
        if j < T:  # read the observed target series
            y_prev = y_hist[:, j]
        else:
            out = F.linear(torch.cat([d, c], 1), W_o, b_o)
            if bias is not None:
                out = out + bias
            if cumulative:
                out = torch.cat([y_prev + out[:, :y_dim], out[:, y_dim:]], 1)
            outs.append(out)
            if j + 1 == T + horizon:
                break
            if feedback == 1:
                y_prev = torch.softmax(out, 1)
            elif feedback == 2:
                y_prev = out[:, :y_dim]
            else:
                y_prev = out
        d, s = torch.lstm_cell(F.linear(torch.cat([y_prev, c], 1), W_e, b_e), [d, s], w_ih, w_hh, b_ih, b_hh)
    return torch.stack(outs, 1)


def compiled_decode():
    """:func:`attention_decode` compiled with TorchScript (once per process)."""
    return compiled(attention_decode)


class TemporalAttention(nn.Module):
    """Additive attention over the steps of Q from the decoder state (weights only).

    Parameters
    ----------
    q_dim : int
        Feature size of Q.
    hidden : int
        Decoder hidden size n'.
    """

    def __init__(self, q_dim: int, hidden: int):
        super().__init__()
        self.W_d = nn.Linear(2 * hidden, q_dim)
        self.U_d = nn.Linear(q_dim, q_dim, bias=False)
        self.v_d = nn.Linear(q_dim, 1, bias=False)


class AttentionDecoder(nn.Module):
    """LSTM decoder with temporal attention, unrolled over a horizon.

    Parameters
    ----------
    q_dim : int
        Feature size of Q (0: no attention, the target series alone).
    y_dim : int
        Size of one target value (r for trajectories, K for states).
    out_dim : int
        Outputs per step (r, 2r with a variance head, or K).
    hidden : int, default 96
        n'.
    feedback : {"identity", "softmax", "mean"}, default "identity"
        How an output becomes the next previous target: as it is, its softmax
        (state logits), or its first ``y_dim`` values (mean of a mean/variance head).
    cumulative : bool, default False
        Each step outputs the change from the previous target value, added to it
        (see :func:`attention_decode`).
    """

    def __init__(self, q_dim: int, y_dim: int, out_dim: int, hidden: int = 96, feedback: str = "identity",
                 cumulative: bool = False):
        super().__init__()
        if feedback not in FEEDBACK:
            raise ValueError(f"feedback must be one of {tuple(FEEDBACK)}, got {feedback!r}")
        if feedback == "mean" and out_dim < y_dim:
            raise ValueError(f"feedback 'mean' needs out_dim >= y_dim, got {out_dim} < {y_dim}")
        self.q_dim, self.y_dim, self.out_dim, self.hidden = int(q_dim), int(y_dim), int(out_dim), int(hidden)
        self.feedback = feedback
        self.cumulative = bool(cumulative)
        self.attention = TemporalAttention(self.q_dim, self.hidden) if self.q_dim else None
        self.embed = nn.Linear(self.y_dim + self.q_dim, self.hidden)
        self.cell = nn.LSTMCell(self.hidden, self.hidden)
        self.out = nn.Linear(self.hidden + self.q_dim, self.out_dim)

    def forward(self, Q: torch.Tensor | None, y_hist: torch.Tensor, horizon: int, compiled: bool = False,
                bias: torch.Tensor | None = None):
        """Forecast ``horizon`` steps.

        Parameters
        ----------
        Q : Tensor, shape (B, T, q_dim), or None when ``q_dim == 0``
        y_hist : Tensor, shape (B, T, y_dim)
            The observed target series.
        horizon : int
        compiled : bool, default False
            Run the TorchScript version (the same numbers, less overhead per step).
        bias : Tensor, shape (B, out_dim), optional
            Added to every step's output before it is fed back (see
            :func:`attention_decode`).

        Returns
        -------
        Tensor, shape (B, horizon, out_dim)
        """
        B, T, _ = y_hist.shape
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if y_hist.shape[2] != self.y_dim:
            raise ValueError(f"decoder expects a target series of size {self.y_dim}, got {tuple(y_hist.shape)}")
        if bias is not None and bias.shape != (B, self.out_dim):
            raise ValueError(f"decoder expects a bias of shape ({B}, {self.out_dim}), got {tuple(bias.shape)}")
        att = self.attention
        keys = W_d = b_d = v_d = None
        if att is not None:
            if Q is None or Q.shape[:2] != (B, T) or Q.shape[2] != self.q_dim:
                raise ValueError(f"decoder expects Q of shape ({B}, {T}, {self.q_dim}), "
                                 f"got {None if Q is None else tuple(Q.shape)}")
            keys = F.linear(Q, att.U_d.weight)
            W_d, b_d, v_d = att.W_d.weight, att.W_d.bias, att.v_d.weight
        else:
            Q = None
        fn = compiled_decode() if compiled else attention_decode
        cell = self.cell
        return fn(Q, keys, y_hist, int(horizon), FEEDBACK[self.feedback], self.y_dim, self.cumulative,
                  W_d, b_d, v_d,
                  self.embed.weight, self.embed.bias, cell.weight_ih, cell.weight_hh, cell.bias_ih,
                  cell.bias_hh, self.out.weight, self.out.bias, bias)
