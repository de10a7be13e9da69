"""``gru``: the minimal learned reference, the floor below which no learned method is worth reporting.

One GRU layer reads the observation window and three linear heads read its last
hidden state (Cho et al. 2014; the recipe is the one that first beat ``hold`` on
JIGSAWS here):

- inputs per observed step, each column standardised on the training windows:
  positions relative to the last observed row, their first differences, and the
  kinematic series (for JIGSAWS the 20 slave series that are not targets);
- trajectory head: the H displacements from the last observed position (or, with
  ``base="kf-singer"``, the correction to the tuned filter's forecast; the head
  starts at zero, so the untrained net returns the base forecast exactly), trained
  with an L1 loss;
- spread head: a Laplace scale per step and variable, trained on the detached
  errors (so it never pulls the mean), reported as the covariance
  ``diag(2 b^2)``;
- state head: logits of the state at every future step, cross-entropy on labeled
  frames. It reads kinematics only, so it is no oracle.

Adam with weight decay and dropout; the epoch kept is the one with the lowest mean
absolute error at ``select_s`` seconds on the validation user, and the untrained
net (the base forecast itself) is a candidate too.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from dvbase.data import make_windows
from dvbase.forecast import JointPredictor, StateForecast, TrajectoryForecast

from .base import float64_copy, make_base
from .inputs import Standardizer
from .training import fit_module, limit_threads, seed_torch, shuffled_batches, split_seed, state_loss

def window_inputs(targets: np.ndarray, kinematics: np.ndarray) -> np.ndarray:
    """The GRU's input rows of each window, before scaling.

    Parameters
    ----------
    targets : ndarray, shape (N, T, r)
        Observed positions, mm.
    kinematics : ndarray, shape (N, T, l)
        Observed kinematic series.

    Returns
    -------
    ndarray, shape (N, T, 2 r + l)
        Positions minus the last observed row, their first differences (zero at the
        first step) and the kinematics.
    """
    pos = np.asarray(targets, dtype=np.float64)
    rel = pos - pos[:, -1:]
    diff = np.concatenate([np.zeros_like(pos[:, :1]), np.diff(pos, axis=1)], axis=1)
    return np.concatenate([rel, diff, np.asarray(kinematics, dtype=np.float64)], axis=2)


class GRUNet(nn.Module):
    """GRU encoder with trajectory, log-scale and state heads.

    Parameters
    ----------
    n_in, horizon, r, K, hidden : int
        Input columns, steps, target variables, states, hidden units.
    dropout : float
        Dropout on the last hidden state.
    """

    def __init__(self, n_in: int, horizon: int, r: int, K: int, hidden: int, dropout: float):
        super().__init__()
        self.horizon, self.r, self.K = horizon, r, K
        self.gru = nn.GRU(n_in, hidden, batch_first=True)
        self.drop = nn.Dropout(dropout)
        self.traj = nn.Linear(hidden, horizon * r)
        self.log_scale = nn.Linear(hidden, horizon * r)
        self.state = nn.Linear(hidden, horizon * K)
        nn.init.zeros_(self.traj.weight)  # the untrained net forecasts the base exactly
        nn.init.zeros_(self.traj.bias)

    def forward(self, x: torch.Tensor):
        """Heads of the last hidden state.

        Parameters
        ----------
        x : Tensor, shape (B, T, n_in)
            Scaled input rows.

        Returns
        -------
        traj : Tensor, shape (B, H, r)
            Displacements from the base forecast, in units of the scale.
        log_scale : Tensor, shape (B, H, r)
            Log Laplace scales, same units.
        logits : Tensor, shape (B, H, K)
            State logits per future step.
        """
        _, h = self.gru(x)
        z = self.drop(h[-1])
        B = x.shape[0]
        return (self.traj(z).view(B, self.horizon, self.r), self.log_scale(z).view(B, self.horizon, self.r),
                self.state(z).view(B, self.horizon, self.K))


class GRUPredictor(JointPredictor):
    """Minimal learned joint forecaster: one GRU over the window, three linear heads.

    Parameters
    ----------
    t_obs, horizon : int, default 20
        Observed steps and the longest horizon trained.
    hidden : int, default 64
    dropout : float, default 0.2
    lr, weight_decay : float, default 1e-3, 1e-4
        Adam's.
    epochs, patience : int, default 40, 6
        At most ``epochs``; stop after ``patience`` without a better validation score.
    batch_size : int, default 256
    train_stride : int, default 1
        Rows between training windows.
    state_weight : float, default 0.1
        Weight of the state cross-entropy (per step) against the trajectory L1.
    base : str or Predictor, default "hold"
        Forecast the net corrects (:func:`davincinet.base.make_base`): ``hold``
        (displacements from the last position) or ``kf-singer`` (the Singer Kalman
        filter, tuned on the same training users), ...
    select_s : float, default 1.0
        Horizon (s) whose validation MAE selects the epoch.
    random_state : int, default 0
    progress : bool, default False
        Each epoch's losses on stderr (a tqdm bar on a terminal, one line per epoch
        otherwise; :func:`~davincinet.training.fit_module`).
    """

    seeded = True  # initialisation, batch order and dropout come from random_state

    def __init__(self, t_obs: int = 20, horizon: int = 20, hidden: int = 64, dropout: float = 0.2,
                 lr: float = 1e-3, weight_decay: float = 1e-4, epochs: int = 40, patience: int = 6,
                 batch_size: int = 256, train_stride: int = 1, state_weight: float = 0.1, base: str = "hold",
                 select_s: float = 1.0, random_state: int = 0, progress: bool = False):
        self.t_obs, self.horizon, self.hidden, self.dropout = t_obs, horizon, hidden, dropout
        self.lr, self.weight_decay, self.epochs, self.patience = lr, weight_decay, epochs, patience
        self.batch_size, self.train_stride, self.state_weight = batch_size, train_stride, state_weight
        self.base, self.select_s, self.random_state, self.progress = base, select_s, random_state, progress

    # ------------------------------------------------------------------ data
    def _base_mean(self, windows, horizon: int) -> np.ndarray:
        """The base forecast, shape (N, horizon, r)."""
        return self.base_model_.predict_trajectory(windows, horizon).mean

    def _inputs(self, windows) -> np.ndarray:
        """Scaled inputs, shape (N, t_obs, 2 r + l)."""
        x = window_inputs(windows.targets, windows.kinematics)
        return self.scaler_(x.reshape(-1, x.shape[2])).reshape(x.shape)

    def _displacements(self, windows) -> np.ndarray:
        """Training targets: the true future minus the base forecast, shape (N, horizon, r), mm."""
        return np.asarray(windows.future_targets, dtype=np.float64) - self._base_mean(windows, self.horizon)

    def _tensors(self, windows, disp: np.ndarray) -> dict:
        """float32 inputs ``x``, targets ``y`` (``disp`` in units of the scale) and future states ``s``."""
        return {"x": torch.as_tensor(self._inputs(windows), dtype=torch.float32),
                "y": torch.as_tensor(disp / self.scale_, dtype=torch.float32),
                "s": torch.as_tensor(np.array(windows.future_states), dtype=torch.long)}

    # ------------------------------------------------------------------ fit
    def fit(self, train, valid=None):
        """Train on the windows of ``train``; select the epoch on ``valid`` (``train`` without one).

        Parameters
        ----------
        train : TrialSet
        valid : TrialSet, optional

        Returns
        -------
        self
        """
        if self.base is None:
            raise ValueError("GRUPredictor needs a base forecast to correct ('hold' for plain displacements)")
        base = make_base(self.base)  # an unknown base is an error before anything trains
        limit_threads()
        self.target_names_, self.state_names_ = tuple(train.target_names), tuple(train.state_names)
        self.base_model_ = base.fit(train, valid)
        w = make_windows(train, self.t_obs, self.horizon, stride=self.train_stride)
        if len(w) == 0:
            raise ValueError(f"{train.name}: no training windows of {self.t_obs} + {self.horizon} rows")
        x = window_inputs(w.targets, w.kinematics)
        self.scaler_ = Standardizer.fit(x.reshape(-1, x.shape[2]))
        disp = self._displacements(w)  # the base forecast of every training window, computed once
        self.scale_ = float(np.mean(np.abs(disp))) or 1.0  # one mm scale keeps the L1 in mm ratios
        data = self._tensors(w, disp)
        vw = make_windows(valid if valid is not None and len(valid) else train, self.t_obs, self.horizon)
        vdata = self._tensors(vw, self._displacements(vw))
        step = int(np.clip(round(self.select_s * train.rate_hz), 1, self.horizon)) - 1

        seed_torch(split_seed(self.random_state, "gru"))
        net = GRUNet(data["x"].shape[2], self.horizon, len(self.target_names_), len(self.state_names_),
                     self.hidden, self.dropout)

        def loss(idx):
            traj, log_b, logits = net(data["x"][idx])
            err = (traj - data["y"][idx]).abs()
            b = log_b.clamp(-8.0, 8.0).exp()
            spread = (err.detach() / b + log_b.clamp(-8.0, 8.0)).mean()
            return err.mean() + spread + self.state_weight * state_loss(logits, data["s"][idx]) / self.horizon

        def valid_mae():
            return float((net(vdata["x"])[0][:, step] - vdata["y"][:, step]).abs().mean())

        net.eval()
        with torch.no_grad():
            mae0 = valid_mae()
        self.history_ = fit_module(net, batches=lambda rng: shuffled_batches(len(data["x"]), self.batch_size, rng),
                                   loss_fn=loss, valid_fn=valid_mae, epochs=self.epochs, lr=self.lr,
                                   weight_decay=self.weight_decay, patience=self.patience,
                                   seed=split_seed(self.random_state, "gru-batches"), progress=self.progress,
                                   desc="gru")
        if min(self.history_.valid_loss) >= mae0:
            # no epoch beat the base forecast on the validation user: keep the base (the
            # trajectory head back at zero) and the best epoch's spread and state heads
            with torch.no_grad():
                net.traj.weight.zero_()
                net.traj.bias.zero_()
            self.history_.best_epoch = 0
        self.history_.valid_loss0 = mae0  # the base forecast's score, in the same units as valid_loss
        self.valid_mae0_ = mae0 * self.scale_
        self.net_ = float64_copy(net)  # float64 inference: forecasts do not depend on the batch
        return self

    # ------------------------------------------------------------------ predict
    def _outputs(self, windows, horizon: int):
        if horizon > self.horizon:
            raise ValueError(f"GRUPredictor was trained for {self.horizon} steps; asked for {horizon}")
        x = torch.as_tensor(self._inputs(windows))
        with torch.no_grad():
            traj, log_b, logits = self.net_(x)
        return traj[:, :horizon].numpy(), log_b[:, :horizon].numpy(), logits[:, :horizon]

    def _predict_trajectory(self, windows, horizon) -> TrajectoryForecast:
        traj, log_b, _ = self._outputs(windows, horizon)
        mean = self._base_mean(windows, horizon) + traj * self.scale_
        var = 2.0 * (np.exp(np.clip(log_b, -8.0, 8.0)) * self.scale_) ** 2  # Laplace variance
        cov = var[..., :, None] * np.eye(var.shape[2])
        return TrajectoryForecast(mean, cov, self.target_names_)

    def _predict_states(self, windows, horizon) -> StateForecast:
        _, _, logits = self._outputs(windows, horizon)
        return StateForecast(torch.softmax(logits, dim=2).numpy(), self.state_names_)
