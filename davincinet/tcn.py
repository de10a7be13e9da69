"""Causal temporal convolutional networks: per-frame logits that see no later frame.

:class:`CausalTCN` is the per-modality model of Fusion-KVE
(:class:`~davincinet.fusion.FusionKVE`): a 1x1 input projection, residual blocks of
two dilated causal convolutions with ReLU (:class:`CausalBlock`, dilations 1, 2, 4,
...), a 1x1 output layer. Its output at row t depends on rows
``t - receptive_field + 1 .. t`` only, so it trains on whole trials in parallel over
time and runs online; :class:`TCNStream` is the same net one row at a time.
"""

from __future__ import annotations

from collections import deque

import torch
import torch.nn.functional as F
from torch import nn


class CausalBlock(nn.Module):
    """Two dilated causal convolutions with ReLU and dropout, plus a residual.

    Input and output (B, C, T): each convolution's input is padded on the left only,
    by ``(kernel_size - 1) * dilation`` steps, so step t sees steps <= t.

    Parameters
    ----------
    channels : int
        C, the input and output channels of both convolutions (so the residual adds).
    kernel_size : int
    dilation : int
    dropout : float
        Dropout after each ReLU while training.
    """

    def __init__(self, channels: int, kernel_size: int, dilation: int, dropout: float):
        super().__init__()
        self.pad = (kernel_size - 1) * dilation
        self.conv1 = nn.Conv1d(channels, channels, kernel_size, dilation=dilation)
        self.conv2 = nn.Conv1d(channels, channels, kernel_size, dilation=dilation)
        self.drop = nn.Dropout(dropout)

    def forward(self, x):  # (B, C, T): left padding only, so step t sees steps <= t
        y = self.drop(torch.relu(self.conv1(nn.functional.pad(x, (self.pad, 0)))))
        y = self.drop(torch.relu(self.conv2(nn.functional.pad(y, (self.pad, 0)))))
        return x + y


class CausalTCN(nn.Module):
    """Per-frame class logits from a causal dilated TCN.

    Parameters
    ----------
    n_in : int
        Input features per frame.
    n_out : int
        Classes K.
    hidden : int, default 32
    levels : int, default 5
        Residual blocks, dilations ``1, 2, ..., 2 ** (levels - 1)``.
    kernel_size : int, default 3
    dropout : float, default 0.1
    """

    def __init__(self, n_in: int, n_out: int, hidden: int = 32, levels: int = 5, kernel_size: int = 3,
                 dropout: float = 0.1):
        super().__init__()
        self.inp = nn.Conv1d(n_in, hidden, 1)
        self.blocks = nn.Sequential(*[CausalBlock(hidden, kernel_size, 2 ** i, dropout) for i in range(levels)])
        self.out = nn.Conv1d(hidden, n_out, 1)
        self.receptive_field = 1 + 2 * (kernel_size - 1) * (2 ** levels - 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Per-frame logits of a batch of sequences.

        Parameters
        ----------
        x : Tensor, shape (B, T, n_in)

        Returns
        -------
        Tensor, shape (B, T, K)
            The logits at row t depend on rows ``t - receptive_field + 1 .. t`` only.
        """
        return self.out(self.blocks(self.inp(x.transpose(1, 2)))).transpose(1, 2)


class TCNStream:
    """A :class:`CausalTCN` run one row at a time (online inference).

    Each convolution keeps the ``(kernel_size - 1) * dilation`` inputs before the
    current one (zeros before the first row, as the batch form's left padding), so
    a step costs one column of every layer; the logits equal the batch form's at
    the same row.

    Parameters
    ----------
    net : CausalTCN
        In eval mode (dropout off).
    """

    def __init__(self, net: CausalTCN):
        self.net = net
        self.reset()

    def reset(self) -> None:
        """Forget every kept input: the next :meth:`step` is row 0 (zeros before it)."""
        self.past = []
        for block in self.net.blocks:
            w = block.conv1.weight
            z = torch.zeros(w.shape[0], dtype=w.dtype, device=w.device)
            self.past.append([deque([z] * block.pad, maxlen=block.pad) for _ in range(2)])

    @staticmethod
    def _conv_step(conv: nn.Conv1d, past, x: torch.Tensor) -> torch.Tensor:
        d = conv.dilation[0]
        taps = torch.stack([past[i] for i in range(0, len(past), d)] + [x], dim=1)  # (C, k)
        past.append(x)
        return torch.einsum("ock,ck->o", conv.weight, taps) + conv.bias

    def step(self, u: torch.Tensor) -> torch.Tensor:
        """Logits of the newest row from its inputs, after the rows of earlier steps.

        Parameters
        ----------
        u : Tensor, shape (n_in,)
            The row's (scaled) inputs, in the dtype of the net.

        Returns
        -------
        Tensor, shape (K,)
        """
        net = self.net
        x = F.linear(u, net.inp.weight[:, :, 0], net.inp.bias)
        for block, (p1, p2) in zip(net.blocks, self.past):
            y = torch.relu(self._conv_step(block.conv1, p1, x))
            y = torch.relu(self._conv_step(block.conv2, p2, y))
            x = x + y
        return F.linear(x, net.out.weight[:, :, 0], net.out.bias)
