"""daVinciNet's fitted output head: from the decoders' outputs to forecast positions.

:class:`OutputHead` turns each ensemble member's trajectory decoder outputs into
positions (mm): the decoder's series as offsets from the last observed position,
the member's correction scale, the base forecast it corrects, and then the members'
Gaussian mixture. The batch predictor, its training and
:class:`~davincinet.online.OnlinePredictor` share it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .base import base_window_mean
from .training import LOGVAR_RANGE


@dataclass
class OutputHead:
    """The fitted output of one daVinciNet.

    Attributes
    ----------
    trajectory_series : {"offsets", "increments"}
        What the trajectory decoder outputs.
    pos_scale : ndarray, shape (r,)
        The offsets' unit (mm).
    inc_scale : ndarray, shape (r,)
        The increments' unit (mm).
    probabilistic : bool
        The decoder outputs a log-variance per variable after the r means.
    base_model : Predictor or None
        The fitted classical forecast the decoder corrects.
    correction_scales : list
        Per ensemble member, the factor of its correction: a float, or a list of one
        per horizon step (``shrink="per-step"``).
    """

    trajectory_series: str
    pos_scale: np.ndarray
    inc_scale: np.ndarray
    probabilistic: bool
    base_model: object = None
    correction_scales: list = field(default_factory=list)

    def offsets(self, raw):
        """Decoder means as offsets from the last observed position in ``pos_scale`` units.

        Parameters
        ----------
        raw : ndarray or Tensor, shape (B, H, r)
            The decoder's means.

        Returns
        -------
        ndarray or Tensor, shape (B, H, r)
            Of the type of ``raw``.
        """
        if self.trajectory_series == "offsets":
            return raw
        ratio = self.inc_scale / self.pos_scale
        if isinstance(raw, torch.Tensor):
            ratio = torch.as_tensor(ratio, dtype=raw.dtype, device=raw.device)
        return raw.cumsum(1) * ratio

    def mean_offsets(self, raw, base=None, scale=1.0):
        """Forecast offsets from the last observed position, in ``pos_scale`` units.

        Parameters
        ----------
        raw : ndarray or Tensor, shape (B, H, r)
            The decoder's means (:meth:`offsets`).
        base : ndarray or Tensor, shape (B, H', r), optional
            The base forecast's offsets, H' >= H.
        scale : float or sequence of float
            The correction's factor (a member's ``correction_scales`` entry), one or
            one per step.

        Returns
        -------
        ndarray or Tensor, shape (B, H, r)
        """
        off = self.offsets(raw)
        if np.ndim(scale):  # one scale per step (shrink="per-step")
            s = np.asarray(scale, dtype=np.float64)[:off.shape[1]]
            off = off * (torch.as_tensor(s, dtype=off.dtype, device=off.device) if isinstance(off, torch.Tensor)
                         else s)[None, :, None]
        elif scale != 1.0:
            off = off * scale
        return off if base is None else off + base[:, :off.shape[1]]

    def base_offsets(self, windows, horizon: int) -> np.ndarray | None:
        """The base forecast of ``windows`` as offsets from their last position, in ``pos_scale`` units.

        Parameters
        ----------
        windows : Windows
            Causal windows (their ``targets`` (N, T, r)).
        horizon : int

        Returns
        -------
        ndarray, shape (N, horizon, r), or None
            None without a base.
        """
        if self.base_model is None:
            return None
        mean = self.base_model.predict_trajectory(windows, horizon).mean
        return (mean - np.asarray(windows.targets[:, -1:], dtype=np.float64)) / self.pos_scale

    def window_base_offsets(self, pos: np.ndarray, horizon: int) -> np.ndarray:
        """The base forecast from each window's observed positions alone, as offsets.

        What a resampled training window and the online tick use
        (:func:`~davincinet.base.base_window_mean`).

        Parameters
        ----------
        pos : ndarray, shape (B, T, r)
            Observed positions, mm.
        horizon : int

        Returns
        -------
        ndarray, shape (B, horizon, r)
            In ``pos_scale`` units.
        """
        return (base_window_mean(self.base_model, pos, horizon) - pos[:, -1][:, None]) / self.pos_scale

    def member_positions(self, raw: np.ndarray, last: np.ndarray, base: np.ndarray | None) -> np.ndarray:
        """Each member's forecast positions.

        Parameters
        ----------
        raw : ndarray, shape (M, N, H, r or 2r)
            Each member's decoder outputs.
        last : ndarray, shape (N, r)
            The last observed positions, mm.
        base : ndarray, shape (N, H', r), or None
            The base offsets (:meth:`base_offsets`), H' >= H.

        Returns
        -------
        ndarray, shape (M, N, H, r)
            mm.
        """
        r = last.shape[-1]
        return np.stack([last[:, None, :] + self.mean_offsets(m[..., :r], base, a) * self.pos_scale
                         for m, a in zip(raw, self.correction_scales)])

    def mixture(self, means: np.ndarray, raw: np.ndarray) -> tuple:
        """The ensemble's forecast from its members'.

        Parameters
        ----------
        means : ndarray, shape (M, ..., r)
            Each member's forecast positions, mm.
        raw : ndarray, shape (M, ..., r or 2r)
            Each member's decoder outputs (log-variances after the first r with the
            probabilistic head).

        Returns
        -------
        mean : ndarray, shape (..., r)
            The members' mean.
        cov : ndarray, shape (..., r, r), or None
            Diagonal: the mixture's variance (members' variances plus the spread of
            their means) with the probabilistic head; None without it, since members
            that are point forecasts (and often agree: each may have kept its base)
            give no predictive variance.
        """
        r = means.shape[-1]
        mean = means.mean(axis=0)
        if not self.probabilistic:
            return mean, None
        var = (np.exp(np.clip(raw[..., r:], *LOGVAR_RANGE)) * self.pos_scale ** 2).mean(axis=0) + means.var(axis=0)
        return mean, var[..., :, None] * np.eye(r)
