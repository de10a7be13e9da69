"""``tcn-filter``: a causal multi-stage temporal convolutional recogniser (MS-TCN, forward-only).

The field's standard gesture recogniser is the multi-stage TCN (Farha and Gall, CVPR
2019; MS-TCN++, Li et al. 2020): a first stage of dilated residual convolutions maps
each frame's features to class logits, and each refinement stage reads the previous
stage's per-frame probabilities and refines them. Here every convolution is
*causal* (:class:`~davincinet.tcn.CausalTCN`: left padding only), so the belief at
row t reads rows ``t - receptive_field + 1 .. t`` of the trial and nothing later, and
the net runs online (:class:`TCNFilterStream`, one column of every layer per tick).

It shares everything else with :class:`~davincinet.recognizer.RNNFilter`: the
inputs per row, the augmented crops, the heads (the state now and 1..H rows
ahead, so it recognises and forecasts), the epoch choice on the validation user,
the refit, the position candidates. The loss is MS-TCN's: each stage's
cross-entropy of every head, plus ``smooth_weight`` times the truncated mean squared
difference of consecutive rows' log-probabilities (current-state head; clamped at
``smooth_tau``, the previous row detached), which penalises flicker.
"""

from __future__ import annotations

import torch
from torch import nn

from dvbase.data.trial import UNLABELED

from .recognizer import RNNFilter, heads_loss
from .tcn import CausalTCN, TCNStream


def smoothing_loss(logits: torch.Tensor, labels: torch.Tensor, tau: float) -> torch.Tensor:
    """MS-TCN's truncated MSE between consecutive rows' log-probabilities of the current-state head.

    Parameters
    ----------
    logits : Tensor, shape (B, T, H + 1, K)
    labels : Tensor of int, shape (B, T, H + 1)
        Rows whose current label is UNLABELED (right padding, gaps) are left out,
        with the row after them.
    tau : float
        The clamp on the absolute difference.

    Returns
    -------
    Tensor, shape ()
        The mean over the rows kept and the states; 0 with none.
    """
    logp = torch.log_softmax(logits[:, :, 0], dim=-1)  # (B, T, K)
    diff = (logp[:, 1:] - logp[:, :-1].detach()).abs().clamp(max=tau) ** 2
    keep = ((labels[:, 1:, 0] != UNLABELED) & (labels[:, :-1, 0] != UNLABELED)).to(diff.dtype)
    return (diff.mean(dim=-1) * keep).sum() / keep.sum().clamp(min=1.0)


class MultiStageTCN(nn.Module):
    """Causal MS-TCN with heads: stage 1 reads the inputs, each further stage the previous probabilities.

    Parameters
    ----------
    n_in, K : int
        Input columns and states.
    horizon : int
        Future heads H (>= 0): each stage gives (H + 1) x K logits per row.
    hidden, levels, stages, kernel_size : int
        Channels, residual blocks per stage (dilations 1 .. 2 ** (levels - 1)),
        stages (>= 1), convolution width.
    dropout : float

    Attributes
    ----------
    receptive_field : int
        Rows a belief reads: ``stages * (r - 1) + 1`` for a stage's ``r``.
    """

    def __init__(self, n_in: int, K: int, horizon: int, hidden: int, levels: int, stages: int, kernel_size: int,
                 dropout: float):
        super().__init__()
        self.K, self.horizon = K, horizon
        n_out = (horizon + 1) * K
        self.stages = nn.ModuleList(
            [CausalTCN(n_in if s == 0 else n_out, n_out, hidden, levels, kernel_size, dropout) for s in range(stages)])
        self.receptive_field = stages * (self.stages[0].receptive_field - 1) + 1

    def stage_logits(self, x: torch.Tensor) -> list:
        """Every stage's logits, a list of Tensors of shape (B, T, H + 1, K), the last the refined one.

        Parameters
        ----------
        x : Tensor, shape (B, T, n_in)
        """
        B, T = x.shape[:2]
        out, inp = [], x
        for stage in self.stages:
            logits = stage(inp).view(B, T, self.horizon + 1, self.K)
            out.append(logits)
            inp = torch.softmax(logits, dim=-1).reshape(B, T, -1)
        return out

    def forward(self, x: torch.Tensor, h0=None):
        """The last stage's logits and None (no recurrent state), as RNNFilter's net returns them.

        Parameters
        ----------
        x : Tensor, shape (B, T, n_in)
        h0 : None
            Unused: a convolution keeps no state between calls.

        Returns
        -------
        logits : Tensor, shape (B, T, H + 1, K)
        state : None
        """
        return self.stage_logits(x)[-1], None


class TCNFilter(RNNFilter):
    """Causal multi-stage TCN recogniser and state forecaster.

    Parameters
    ----------
    hidden : int, default 64
        Channels of every stage.
    levels : int, default 6
        Residual blocks per stage: a stage reads ``1 + 2 (k - 1) (2 ** levels - 1)``
        rows (253 for the defaults, 25 s at 10 Hz).
    stages : int, default 3
        One prediction stage and ``stages - 1`` refinement stages.
    kernel_size : int, default 3
    smooth_weight : float, default 0.15
        Weight of the smoothing loss (:func:`smoothing_loss`); 0: none.
    smooth_tau : float, default 4.0
    dropout : float, default 0.2
    crop : int, default 1200
        Rows per training crop (longer than a stage's reach, so a crop trains the
        far context too).
    sources : tuple, default ("decoder", "persist")
        Candidates for each forecast step's source, chosen on the validation user
        (:class:`~davincinet.recognizer.RNNFilter`'s ``sources``).
    horizon, future_weight, crops_per_trial, batch_size, epochs, patience, lr, weight_decay, rotate_deg, \
time_jitter, input_noise, angles, positions, select_s, refit, random_state, progress
        As for :class:`~davincinet.recognizer.RNNFilter`.

    Attributes
    ----------
    net_ : MultiStageTCN
    receptive_field_ : int
        Rows the belief at a row reads (that row and the ones before it).

    Notes
    -----
    The other fitted attributes are :class:`~davincinet.recognizer.RNNFilter`'s.
    """

    _name = "tcn-filter"

    def __init__(self, hidden: int = 64, levels: int = 6, stages: int = 3, kernel_size: int = 3,
                 smooth_weight: float = 0.15, smooth_tau: float = 4.0, dropout: float = 0.2, horizon: int = 20,
                 future_weight: float = 0.5, crop: int = 1200, crops_per_trial: int = 2, batch_size: int = 4,
                 epochs: int = 80, patience: int = 12, lr: float = 3e-3, weight_decay: float = 1e-4,
                 rotate_deg: float = 15.0, time_jitter: float = 0.1, input_noise: float = 0.05, angles: str = "sincos",
                 positions=("absolute", "relative"), select_s: float = 1.0, refit: bool = True,
                 sources=("decoder", "persist"), random_state: int = 0, progress: bool = False):
        self.hidden, self.levels, self.stages, self.kernel_size = hidden, levels, stages, kernel_size
        self.smooth_weight, self.smooth_tau, self.dropout, self.horizon = smooth_weight, smooth_tau, dropout, horizon
        self.future_weight, self.crop, self.crops_per_trial = future_weight, crop, crops_per_trial
        self.batch_size, self.epochs, self.patience, self.lr = batch_size, epochs, patience, lr
        self.weight_decay, self.rotate_deg, self.time_jitter = weight_decay, rotate_deg, time_jitter
        self.input_noise, self.angles, self.positions, self.select_s = input_noise, angles, positions, select_s
        self.refit, self.sources, self.random_state, self.progress = refit, sources, random_state, progress

    _whole = ("hidden", "levels", "stages", "kernel_size", "crop", "crops_per_trial", "batch_size")

    def _check_params(self):
        super()._check_params()
        if not self.smooth_weight >= 0 or not self.smooth_tau > 0:
            raise ValueError(f"TCNFilter: smooth_weight must be >= 0 and smooth_tau > 0, got "
                             f"{self.smooth_weight!r} and {self.smooth_tau!r}")

    def _make_net(self, n_in: int, K: int, H: int) -> MultiStageTCN:
        return MultiStageTCN(n_in, K, H, int(self.hidden), int(self.levels), int(self.stages),
                             int(self.kernel_size), self.dropout)

    def _loss(self, net, X, Y):
        total = 0.0
        for logits in net.stage_logits(X):
            total = total + heads_loss(logits, Y, self.future_weight)
            if self.smooth_weight > 0:
                total = total + self.smooth_weight * smoothing_loss(logits, Y, self.smooth_tau)
        return total

    def fit(self, train, valid=None) -> "TCNFilter":
        """Train as :meth:`RNNFilter.fit` does, with the multi-stage net and its loss.

        Parameters
        ----------
        train : TrialSet
        valid : TrialSet, optional

        Returns
        -------
        self
        """
        super().fit(train, valid)
        self.receptive_field_ = self.net_.receptive_field
        return self


class TCNFilterStream:
    """A fitted :class:`TCNFilter` run one row at a time: one column of every convolution per tick.

    Each stage is a :class:`~davincinet.tcn.TCNStream` (it keeps the inputs its
    dilated convolutions still need); a refinement stage reads the previous stage's
    probabilities at the same row. In float64 its output equals the batch form's
    (:meth:`RNNFilter.trial_probs`) on the same prefix.

    Parameters
    ----------
    recognizer : TCNFilter
        Fitted.
    dtype : {"float64", "float32"}, default "float64"
        float64 equals the batch beliefs to rounding; float32 runs the training copy.

    Attributes
    ----------
    t : int
        Rows read since :meth:`reset`.
    """

    def __init__(self, recognizer: TCNFilter, dtype: str = "float64"):
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(recognizer, "net_")
        if dtype not in ("float64", "float32"):
            raise ValueError(f"TCNFilterStream: dtype must be 'float64' or 'float32', got {dtype!r}")
        self.recognizer, self.dtype = recognizer, dtype
        self.net = recognizer._inference_net() if dtype == "float64" else recognizer.net_.eval()
        self._torch_dtype = torch.float64 if dtype == "float64" else torch.float32
        self.streams = [TCNStream(stage) for stage in self.net.stages]
        self.reset()

    def reset(self) -> None:
        """Forget the trial: the next row is a trial's first."""
        self.t, self._first, self._prev = 0, None, None
        for s in self.streams:
            s.reset()

    def step(self, kinematics, targets):
        """Read one row; the probabilities of every head at it, shape (H + 1, K).

        Parameters
        ----------
        kinematics : array_like, shape (l,)
        targets : array_like, shape (r,)
            Tool-tip positions, mm.
        """
        import numpy as np

        rec = self.recognizer
        kin = np.asarray(kinematics, dtype=np.float64).reshape(1, -1)
        pos = np.asarray(targets, dtype=np.float64).reshape(1, -1)
        layout = rec.layout_
        if kin.shape[1] != len(layout.kinematic_names) or pos.shape[1] != len(layout.target_names):
            raise ValueError(f"TCNFilterStream: a row of {kin.shape[1]} kinematics and {pos.shape[1]} targets; the "
                             f"model was trained with kinematic_names {layout.kinematic_names!r} and "
                             f"target_names {layout.target_names!r}")
        if not (np.isfinite(kin).all() and np.isfinite(pos).all()):
            raise ValueError(f"TCNFilterStream: row {self.t} has a missing value")
        if self._first is None:
            self._first = pos[0].copy()
        rel = pos - self._first
        u = torch.as_tensor(rec.scaler_(rec._raw(kin, rel, self._first, self._prev))[0], dtype=self._torch_dtype)
        H1, K = self.net.horizon + 1, self.net.K
        with torch.no_grad():
            for stream in self.streams:
                probs = torch.softmax(stream.step(u).view(H1, K), dim=-1)
                u = probs.reshape(-1)
        self._prev = rel[0]
        self.t += 1
        return probs.double().numpy()

    def run(self, trial):
        """Stream every row of a trial from a reset; the beliefs over the current state, shape (T, K)."""
        import numpy as np

        self.recognizer._check_trial(trial, "TCNFilterStream")
        self.reset()
        return np.stack([self.step(k, p)[0] for k, p in zip(trial.kinematics, trial.targets)])
