"""Training one daVinciNet ensemble member, apart from the module it trains.

The pieces :func:`train_member` hands to the generic loop
(:func:`~davincinet.training.fit_module`), each on its own:

- :class:`MemberData`: the training batches (augmented) and the validation batches
  of the row tables;
- :class:`JointLoss`: the loss of the model's outputs on a batch;
- the validation score: the joint loss, or (``select_s``) the mean absolute error
  at one horizon step, at the best scale of the correction
  (:func:`correction_errors`);

and what is chosen after the loop: the base forecast when no epoch beat it, the
correction's scale per step (:func:`per_step_scales`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ._head import OutputHead
from ._pipeline import InputPipeline
from .augment import mix_beliefs
from .base import add_input_noise
from .inputs import RowTable
from .params import AugmentationParams, TrainingParams
from .training import FitHistory, chunked_batches, fit_module, state_loss, trajectory_loss

SHRINK_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Scales of the decoder's correction that ``shrink`` chooses from on the validation user."""


def run_model(model, batch: dict, horizon: int, decoders=("trajectory", "state")) -> dict:
    """Embed each distinct frame / crop of ``batch`` once, then the model's forward pass.

    Parameters
    ----------
    model : DaVinciNet
    batch : dict
        From :meth:`InputPipeline.batch <davincinet._pipeline.InputPipeline.batch>`.
    horizon : int
    decoders : tuple of str
        The decoders to run.

    Returns
    -------
    dict of str to Tensor
        ``trajectory`` (B, horizon, r or 2r) and / or ``state`` (B, horizon, K).
    """
    inputs = dict(batch)
    if "scene_rows" in batch:
        inputs["scene_emb"] = model.embed_scene(batch["scene_rows"])[batch["scene_index"]]
    if "roi_rows" in batch:
        inputs["roi_emb"] = model.embed_roi(batch["roi_rows"])[batch["roi_index"]]
    return model(inputs, horizon, decoders)


def zero_correction(model) -> None:
    """Set the trajectory decoder's output layer to zero: the model then forecasts its base exactly."""
    with torch.no_grad():
        model.trajectory.out.weight.zero_()
        model.trajectory.out.bias.zero_()


@dataclass
class MemberData:
    """The row tables one member trains and validates on, and how their batches are made.

    Attributes
    ----------
    pipeline : InputPipeline
    head : OutputHead
    train, valid : RowTable, RowTable or None
        Training and validation windows.
    train_base, valid_base : ndarray, shape (N, H, r), or None
        The base forecast's offsets of each table window (None without a base).
    horizon, batch_size, batch_chunk : int
    augmentation : AugmentationParams
    belief_rng : numpy.random.Generator
        The stream of the belief mixing (``history_noise``), one per member.
    device : str
    """

    pipeline: InputPipeline
    head: OutputHead
    train: RowTable
    train_base: np.ndarray | None
    valid: RowTable | None
    valid_base: np.ndarray | None
    horizon: int
    batch_size: int
    batch_chunk: int
    augmentation: AugmentationParams
    belief_rng: np.random.Generator | None = None
    device: str = "cpu"

    def _with_base(self, batch: dict, base, idx) -> dict:
        if base is not None:
            batch["base"] = torch.as_tensor(base[idx], device=self.device)
        return batch

    def train_batches(self, rng: np.random.Generator):
        """Yield one epoch's augmented training batches (dicts of tensors), in an order drawn from ``rng``."""
        aug, H, f32 = self.augmentation, self.horizon, torch.float32
        jitter, noise, belief_noise = float(aug.time_jitter), float(aug.input_noise), float(aug.history_noise)
        for idx in chunked_batches(len(self.train), self.batch_size, self.batch_chunk, rng):
            speed = None if jitter == 0 else rng.uniform(1.0 - jitter, 1.0 + jitter, len(idx))
            b = self.pipeline.batch(self.train, idx, H, f32, targets=True, speed=speed, device=self.device)
            if speed is None:
                self._with_base(b, self.train_base, idx)
            elif self.head.base_model is not None:  # the base forecast of the resampled window
                b["base"] = torch.as_tensor(self.head.window_base_offsets(b["pos"], H), dtype=f32,
                                            device=self.device)
            if self.pipeline.rotation is not None:
                self.pipeline.rotate(b, self.train, idx, aug.rotate_deg, rng)
            b["kin"] = add_input_noise(b["kin"], noise, rng)
            if "state_hist" in b:
                b["state_hist"] = mix_beliefs(b["state_hist"], belief_noise, self.belief_rng)
            yield b

    def valid_batches(self):
        """Yield ``(idx, batch)`` over the validation windows, with targets (and base)."""
        bs = 4 * self.batch_size
        for s in range(0, len(self.valid), bs):
            idx = np.arange(s, min(s + bs, len(self.valid)))
            b = self.pipeline.batch(self.valid, idx, self.horizon, torch.float32, targets=True, device=self.device)
            yield idx, self._with_base(b, self.valid_base, idx)


@dataclass
class JointLoss:
    """The joint loss of a model's outputs on a batch (see :mod:`davincinet.training`).

    Attributes
    ----------
    head : OutputHead
    step_scale : ndarray, shape (H,)
        Each step's spread (the weights with ``step_weighting="balanced"``).
    training : TrainingParams
    """

    head: OutputHead
    step_scale: np.ndarray
    training: TrainingParams

    def __call__(self, out: dict, batch: dict) -> torch.Tensor:
        """The loss (a scalar tensor) of outputs ``out`` (:func:`run_model`) on ``batch``."""
        loss = 0.0
        if "trajectory" in out:
            w = None
            if self.training.step_weighting == "balanced":
                w = torch.as_tensor(self.step_scale ** -2.0, dtype=out["trajectory"].dtype,
                                    device=out["trajectory"].device)
            raw = out["trajectory"]
            r = batch["y"].shape[2]
            pred = torch.cat([self.head.mean_offsets(raw[..., :r], batch.get("base")), raw[..., r:]], dim=2)
            loss = loss + trajectory_loss(pred, batch["y"], self.head.probabilistic, w,
                                          self.training.trajectory_norm)
        if "state" in out:
            loss = loss + self.training.state_weight * state_loss(out["state"], batch["labels"])
        return loss


def correction_errors(model, data: MemberData, horizon: int, grid: torch.Tensor) -> torch.Tensor:
    """Summed absolute validation error (mm) of ``base + a * correction`` for every scale a of ``grid``.

    Parameters
    ----------
    model : DaVinciNet
    data : MemberData
        With validation windows.
    horizon : int
        Steps decoded (1 .. horizon are scored).
    grid : Tensor, shape (G,)

    Returns
    -------
    Tensor, shape (G, horizon)
        Summed over windows and variables.
    """
    pos_scale = torch.as_tensor(data.pipeline.pos_scale, dtype=torch.float32, device=data.device)
    total, r = torch.zeros(len(grid), horizon, device=data.device), len(data.pipeline.layout.target_names)
    for _, b in data.valid_batches():
        corr = data.head.offsets(run_model(model, b, horizon, decoders=("trajectory",))["trajectory"][..., :r])
        base = 0.0 if b.get("base") is None else b["base"][:, :horizon]
        pred = base + grid[:, None, None, None] * corr  # (G, B, horizon, r)
        total += ((pred - b["y"][:, :horizon]).abs() * pos_scale).sum(dim=(1, 3))
    return total


def per_step_scales(model, data: MemberData) -> list:
    """The scale in :data:`SHRINK_GRID` of the trained model's correction at each horizon step.

    Chosen per step on the validation user's mean absolute error, so a step where
    the correction does not help there keeps the base forecast.

    Parameters
    ----------
    model : DaVinciNet
        Trained.
    data : MemberData
        With validation windows.

    Returns
    -------
    list of float, length ``data.horizon``
    """
    grid = torch.as_tensor(SHRINK_GRID, dtype=torch.float32, device=data.device)
    model.eval()
    with torch.no_grad():
        total = correction_errors(model, data, data.horizon, grid)
    return [float(grid[k]) for k in total.argmin(dim=0)]


class _MAEScore:
    """Validation mean absolute error (mm) at one step, at the best scale of the correction in ``grid``.

    Each call appends the scale it chose to ``scales``.
    """

    def __init__(self, model, data: MemberData, step: int, grid: tuple):
        self.model, self.data, self.step = model, data, step
        self.grid = torch.as_tensor(grid, dtype=torch.float32, device=data.device)
        self.scales: list = []

    def __call__(self) -> float:
        total = correction_errors(self.model, self.data, self.step + 1, self.grid)[:, self.step]
        k = int(torch.argmin(total))
        self.scales.append(float(self.grid[k]))
        return float(total[k]) / (len(self.data.valid) * len(self.data.pipeline.layout.target_names))


class _LossScore:
    """Validation joint loss, averaged over the windows."""

    def __init__(self, data: MemberData, loss_fn):
        self.data, self.loss_fn = data, loss_fn
        self.scales: list = []  # no scale is chosen with the loss

    def __call__(self) -> float:
        valid = self.data.valid
        return sum(float(self.loss_fn(b)) * len(idx) for idx, b in self.data.valid_batches()) / len(valid)


def train_member(model, data: MemberData, loss: JointLoss, *, select_step: int | None, shrink,
                 **loop) -> tuple[FitHistory, object]:
    """Train ``model`` in place on ``data`` with :func:`~davincinet.training.fit_module`.

    Parameters
    ----------
    model : DaVinciNet
        Initialised (its correction at zero with a base).
    data : MemberData
    loss : JointLoss
    select_step : int or None
        Select the epoch on the validation MAE at this step (0-based) instead of the loss.
    shrink : bool or "per-step"
        Also choose the correction's scale (see :class:`~davincinet.params.TrainingParams`).
    **loop
        ``fit_module``'s ``epochs``, ``lr``, ``weight_decay``, ``patience``, ``seed``,
        ``progress``, ``desc``.

    Returns
    -------
    hist : FitHistory
        With ``valid_loss0``: the base forecast's score (None unless it was a candidate).
    scale : float or list of float
        The correction's scale, or one per horizon step.
    """
    def loss_fn(batch):
        return loss(run_model(model, batch, data.horizon), batch)

    score = None
    if data.valid is not None:
        score = (_LossScore(data, loss_fn) if select_step is None
                 else _MAEScore(model, data, select_step, SHRINK_GRID if shrink else (1.0,)))
    mae0 = None
    if score is not None and select_step is not None and data.head.base_model is not None:
        model.eval()
        with torch.no_grad():
            mae0 = score()  # the base forecast's own score: a candidate
        score.scales.clear()
    hist = fit_module(model, batches=data.train_batches, loss_fn=loss_fn, valid_fn=score, **loop)
    if mae0 is not None and min(hist.valid_loss) >= mae0:
        # no epoch beat the base on the validation user: keep the base forecast (the
        # trajectory output back at zero) and the best epoch's state decoder
        zero_correction(model)
        hist.best_epoch = 0
    hist.valid_loss0 = mae0
    scales = [] if score is None else score.scales
    scale = scales[hist.best_epoch - 1] if scales and hist.best_epoch > 0 else 1.0
    if shrink == "per-step" and score is not None and select_step is not None and hist.best_epoch > 0:
        scale = per_step_scales(model, data)
    return hist, scale
