"""The net of :class:`~davincinet.recognizer.RNNFilter` and its loss: a GRU with a head per horizon step.

:class:`RecurrentHeads` gives per row the logits of the state now and 1..H rows
ahead; :func:`shifted_labels` are their targets and :func:`heads_loss` their
cross-entropy (also the loss of :class:`~davincinet.tcn_filter.TCNFilter`'s heads).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from dvbase.data.trial import UNLABELED


def shifted_labels(states: np.ndarray, horizon: int) -> np.ndarray:
    """The label of each row now and 1..H rows later (UNLABELED past the end).

    Parameters
    ----------
    states : ndarray of int, shape (..., T)
    horizon : int
        H >= 0.

    Returns
    -------
    ndarray of int, shape (..., T, H + 1)
        ``out[..., t, h] = states[..., t + h]``.
    """
    s = np.asarray(states, dtype=np.int64)
    T = s.shape[-1]
    out = np.full(s.shape + (horizon + 1,), UNLABELED, dtype=np.int64)
    for h in range(horizon + 1):
        out[..., :T - h, h] = s[..., h:]
    return out


def heads_loss(logits: torch.Tensor, labels: torch.Tensor, future_weight: float) -> torch.Tensor:
    """Cross-entropy of head 0 plus ``future_weight`` times the mean over the future heads.

    Parameters
    ----------
    logits : Tensor, shape (B, T, H + 1, K)
    labels : Tensor of int, shape (B, T, H + 1); UNLABELED rows are left out
    future_weight : float

    Returns
    -------
    Tensor, shape ()
        Each head's loss is its mean over its labeled rows (0 without any).
    """
    K = logits.shape[-1]
    ce = nn.functional.cross_entropy(logits.reshape(-1, K), labels.reshape(-1).clamp(min=0),
                                     reduction="none").reshape(labels.shape)
    mask = (labels != UNLABELED).to(ce.dtype)
    per_head = (ce * mask).sum(dim=(0, 1)) / mask.sum(dim=(0, 1)).clamp(min=1.0)  # (H + 1,)
    if per_head.shape[0] == 1:
        return per_head[0]
    return per_head[0] + future_weight * per_head[1:].mean()


class RecurrentHeads(nn.Module):
    """GRU over the rows, one linear layer to the logits of every head.

    Parameters
    ----------
    n_in, K, hidden, layers : int
        Input columns, states, hidden units, stacked GRU layers.
    horizon : int
        Future heads H (>= 0).
    dropout : float
        On the hidden states (and between layers).
    """

    def __init__(self, n_in: int, K: int, hidden: int, layers: int, horizon: int, dropout: float):
        super().__init__()
        self.K, self.horizon = K, horizon
        self.gru = nn.GRU(n_in, hidden, num_layers=layers, batch_first=True,
                          dropout=dropout if layers > 1 else 0.0)
        self.drop = nn.Dropout(dropout)
        self.out = nn.Linear(hidden, (horizon + 1) * K)

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None = None):
        """Logits of every row and head.

        Parameters
        ----------
        x : Tensor, shape (B, T, n_in)
        h0 : Tensor, shape (layers, B, hidden), optional
            The recurrent state before the first row (zeros when None).

        Returns
        -------
        logits : Tensor, shape (B, T, H + 1, K)
        h : Tensor, shape (layers, B, hidden)
            The state after the last row.
        """
        z, h = self.gru(x, h0)
        B, T = x.shape[:2]
        return self.out(self.drop(z)).view(B, T, self.horizon + 1, self.K), h
