"""Fusion-KVE: causal surgical-state estimation from kinematics, vision and events.

After Qin et al., ICRA 2020 ("Temporal Segmentation of Surgical Sub-tasks through
Deep Learning with Multiple Data Sources"): one temporal model per modality gives
per-frame class probabilities, and a weighted average fuses them, with weights
selected on a validation user. As built here:

- **Per-modality model**: a causal temporal convolutional network
  (:class:`~davincinet.tcn.CausalTCN`: a 1x1 input projection, residual blocks of two
  dilated causal convolutions with ReLU, dilations 1, 2, 4, ..., a 1x1 output layer).
  Its output at row t depends on rows ``t - receptive_field + 1 .. t`` only, so it
  runs online; it trains on whole trials in parallel over time.
- **Modalities**: ``kinematics`` (the input series, Euler angles as sine and cosine,
  and the tool-tip positions, each standardised on training rows), ``vision``
  (per-frame backbone features of the whole frame, standardised) and ``events``
  (the 0/1 system events). ``events`` is dropped when the data has none
  (Fusion-KV); the fitted ``modalities_`` says what was used.
- **Fusion**: ``p = sum_m w_m p_m`` (a linear opinion pool) with ``w`` on the
  simplex, chosen by a grid search (step ``weight_step``) maximising frame accuracy
  on the validation user (ties: the higher mean log-likelihood); equal weights
  without validation data.
- **Memory**: a fit with the same hyperparameters on the same data is copied from
  ``memory`` (:class:`~davincinet.base.FitMemory`) instead of trained again.
"""

from __future__ import annotations

import copy
import itertools

import numpy as np
import torch
from sklearn.utils.validation import check_is_fitted
from torch import nn

from dvbase.data import TrialSet
from dvbase.data.trial import UNLABELED
from dvbase.forecast import StateEstimator

from .base import (SHARED, TorchPredictor, add_input_noise, candidates, check_video, crossfit_beliefs,
                   float64_copy, pad_right, resolve_memory)
from .inputs import ANGLE_MODES, InputLayout, Standardizer, check_finite, expand_angles
from .tcn import CausalTCN
from .training import FitHistory, fit_module, limit_threads, seed_torch, shuffled_batches, split_seed

MODALITIES = ("kinematics", "vision", "events")


def frame_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy over the labeled frames.

    Parameters
    ----------
    logits : Tensor, shape (B, T, K)
    labels : Tensor of int, shape (B, T)
        ``UNLABELED`` (-1) for unlabeled frames and right padding; those are left out.

    Returns
    -------
    Tensor, shape ()
        Zero (still attached to the graph of ``logits``) when no frame is labeled.
    """
    mask = labels != UNLABELED
    if not mask.any():
        return logits.sum() * 0.0
    return nn.functional.cross_entropy(logits[mask], labels[mask])


def simplex_grid(n: int, step: float) -> np.ndarray:
    """Every weight vector of ``n`` non-negative multiples of ``step`` summing to one.

    Parameters
    ----------
    n : int
        Number of weights (modalities).
    step : float
        Grid step; ``1 / step`` must be a whole number.

    Returns
    -------
    ndarray, shape (G, n)
        G = C(k + n - 1, n - 1) vectors with k = 1 / step, in lexicographic order of
        their multiples of ``step``.

    Raises
    ------
    ValueError
        ``step`` does not divide 1.
    """
    k = int(round(1.0 / step))
    if k < 1 or abs(k * step - 1.0) > 1e-9:
        raise ValueError(f"weight_step must divide 1 (e.g. 0.1, 0.25), got {step}")
    rows = [c for c in itertools.product(range(k + 1), repeat=n) if sum(c) == k]
    return np.asarray(rows, dtype=np.float64) / k


def select_weights(probs: list, labels: np.ndarray, step: float = 0.1) -> np.ndarray:
    """Fusion weights maximising accuracy (then mean log-likelihood) on labeled frames.

    Parameters
    ----------
    probs : list of ndarray, each (F, K)
        Per-modality probabilities of the same F frames.
    labels : ndarray of int, shape (F,)
        Truth; -1 frames are left out.
    step : float

    Returns
    -------
    ndarray, shape (n_modalities,)
    """
    n = len(probs)
    ok = labels != UNLABELED
    if n == 1 or not ok.any():
        return np.full(n, 1.0 / n)
    P = np.stack([p[ok] for p in probs])  # (n, F, K)
    y = labels[ok]
    best, best_key = None, None
    for w in simplex_grid(n, step):
        fused = np.tensordot(w, P, axes=1)  # (F, K)
        acc = float(np.mean(fused.argmax(axis=1) == y))
        ll = float(np.mean(np.log(fused[np.arange(len(y)), y] + 1e-12)))
        key = (round(acc, 12), ll)
        if best_key is None or key > best_key:
            best, best_key = w, key
    return best


class FusionKVE(TorchPredictor, StateEstimator):
    """Causal per-frame state estimation fused over modalities (Fusion-KVE / KV / K).

    Parameters
    ----------
    modalities : tuple of str, default ("kinematics", "vision", "events")
        Any of :data:`MODALITIES`; ``events`` is dropped when the data has none.
    hidden, levels, kernel_size, dropout :
        Size of each :class:`~davincinet.tcn.CausalTCN`.
    epochs, batch_size, lr, weight_decay, patience :
        Adam on whole training trials (``batch_size`` trials per step), early
        stopping on the validation user (see ``stop_on``).
    weight_step : float, default 0.1
        Grid step of the fusion-weight search.
    backbone : str, default "small-cnn"
        Frame backbone of the ``vision`` modality (:func:`davincinet.vision.build_backbone`).
    image_size : int, optional
        Its input side (the backbone's default).
    backbone_weights : str, optional
        Weights file for the backbone (``vgg16`` needs one).
    angles : {"sincos", "raw", "drop"} or tuple of them, default "sincos"
        Euler-angle inputs of the kinematics modality as sine and cosine, as they
        are, or left out (:func:`davincinet.inputs.expand_angles`). A tuple is a
        choice made on the validation user as for ``positions``, after it (with the
        chosen positions): ``angles_``, ``angle_scores_``.
    positions : {"relative", True, False} or tuple of them, default "relative"
        The kinematics modality also reads the tool-tip positions (``targets``):
        relative to the trial's first row (which removes each setup's offset), as
        they are (True), or not at all. A tuple is a choice made on the validation
        user: the kinematics net is trained once per candidate (its epoch chosen as
        usual) and the one with the lower early-stopping score is kept
        (``positions_``); without a validation user, the first candidate.
    input_noise : float, default 0.0
        Standard deviation of Gaussian noise added to the standardised kinematics and
        vision inputs while training (augmentation against memorising trials).
    stop_on : {"accuracy", "loss"}, default "accuracy"
        Early stopping keeps the epoch with the best validation frame accuracy (ties:
        the lower cross-entropy) or the lowest validation cross-entropy.
    cache_dir : str, optional
        Feature cache (``$DVBENCH_CACHE`` or ``~/.cache/dvbench`` by default).
    memory : None, "shared" or FitMemory, default "shared"
        Where fits are remembered (:class:`~davincinet.base.FitMemory`): a fit whose
        hyperparameters (all but ``memory`` and ``progress``) and training and
        validation data are those of a remembered one is copied from it (training is
        deterministic, so the result is the same). ``"shared"``: the process-wide
        :data:`~davincinet.base.SHARED_MEMORY`, so the joint model, the state-only
        model and the estimator method of one benchmark fold train the estimator
        once; a FitMemory: that one (clones share it); None: every fit trains.
    random_state : int, default 0
    device : str, default "cpu"
    progress : bool, default False

    Attributes
    ----------
    positions_ : {"relative", True, False}
        The position inputs of the kinematics net (the validation user's choice
        among ``positions``).
    position_scores_ : dict
        Each candidate's early-stopping score on the validation user (the lower,
        the better; empty without a choice).
    angles_ : {"sincos", "raw", "drop"}
        The angle inputs of the kinematics net (the choice among ``angles``).
    angle_scores_ : dict
        As ``position_scores_``, for ``angles``.
    """

    _float64_copies = ("_nets64",)  # float64 copies of nets_, rebuilt on demand

    def __init__(self, modalities=MODALITIES, hidden: int = 32, levels: int = 5, kernel_size: int = 3,
                 dropout: float = 0.1, epochs: int = 60, batch_size: int = 4, lr: float = 3e-3,
                 weight_decay: float = 1e-4, patience: int = 10, weight_step: float = 0.1,
                 backbone: str = "small-cnn", image_size: int | None = None, backbone_weights=None,
                 angles="sincos", positions="relative", input_noise: float = 0.0,
                 stop_on: str = "accuracy", cache_dir=None, memory=SHARED, random_state: int = 0,
                 device: str = "cpu", progress: bool = False):
        self.modalities = modalities
        self.hidden = hidden
        self.levels = levels
        self.kernel_size = kernel_size
        self.dropout = dropout
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.weight_decay = weight_decay
        self.patience = patience
        self.weight_step = weight_step
        self.backbone = backbone
        self.image_size = image_size
        self.backbone_weights = backbone_weights
        self.angles = angles
        self.positions = positions
        self.input_noise = input_noise
        self.stop_on = stop_on
        self.cache_dir = cache_dir
        self.memory = memory
        self.random_state = random_state
        self.device = device
        self.progress = progress

    # ------------------------------------------------------------ inputs
    def _resolve_modalities(self, train: TrialSet) -> tuple:
        if self.stop_on not in ("accuracy", "loss"):
            raise ValueError(f"FusionKVE: stop_on must be 'accuracy' or 'loss', got {self.stop_on!r}")
        self.position_choices()
        mods = tuple(self.modalities) if not isinstance(self.modalities, str) else (self.modalities,)
        bad = [m for m in mods if m not in MODALITIES]
        if bad or not mods:
            raise ValueError(f"FusionKVE: unknown modalities {bad or mods}; allowed: {MODALITIES}")
        if "events" in mods and not train.has_events:
            mods = tuple(m for m in mods if m != "events")  # Fusion-KV: the data has no events
        if not mods:
            raise ValueError(f"FusionKVE: dataset {train.name!r} has none of the modalities {self.modalities}")
        if "vision" in mods:
            check_video(train, "FusionKVE: the vision modality", "load them with video")
        return tuple(m for m in MODALITIES if m in mods)

    @property
    def needs_video(self) -> bool:
        """Whether ``fit`` and ``filter_trials`` need the trials' video (the ``vision`` modality)."""
        return "vision" in self.modalities

    def position_choices(self) -> tuple:
        """The position inputs ``positions`` names: one, or the candidates ``fit`` chooses among (a tuple)."""
        return candidates(self.positions, ("relative", True, False), "FusionKVE: positions")

    def angle_choices(self) -> tuple:
        """The angle codings ``angles`` names: one, or the candidates ``fit`` chooses among (a tuple)."""
        return candidates(self.angles, ANGLE_MODES, "FusionKVE: angles")

    @property
    def _positions(self):
        """The fitted position inputs (fits made before the choice existed: ``positions``)."""
        return getattr(self, "positions_", self.positions)

    @property
    def _angles(self) -> str:
        """The fitted angle inputs (fits made before the choice existed: ``angles``)."""
        return getattr(self, "angles_", self.angles)

    def kinematic_inputs(self, kinematics: np.ndarray, kinematic_names, targets: np.ndarray,
                         origin: np.ndarray) -> np.ndarray:
        """The kinematics modality's rows before scaling, with the fitted angle coding and position inputs.

        Parameters
        ----------
        kinematics : ndarray, shape (T, l)
        kinematic_names : sequence of str
        targets : ndarray, shape (T, r)
            Tool-tip positions, mm.
        origin : ndarray, shape (r,) or (1, r)
            The recording's first position (``positions="relative"`` reads the
            positions relative to it).

        Returns
        -------
        ndarray, shape (T, n)
        """
        kin = expand_angles(kinematics, kinematic_names, self._angles)
        if self._positions is False:
            return kin
        pos = targets - origin if self._positions == "relative" else targets
        return np.concatenate([kin, pos], axis=1)

    def _raw_inputs(self, trial, modality: str) -> np.ndarray:
        if modality == "kinematics":
            return self.kinematic_inputs(trial.kinematics, trial.kinematic_names, trial.targets, trial.targets[:1])
        if modality == "vision":
            return np.asarray(trial.features[self._feature_key], dtype=np.float64)
        return trial.events.astype(np.float64)

    def _inputs(self, trial, modality: str) -> np.ndarray:
        x = self._raw_inputs(trial, modality)
        scaler = self.scalers_.get(modality)
        return x if scaler is None else scaler(x)

    # ------------------------------------------------------------ fit
    _FITTED = ("layout_", "modalities_", "state_names_", "scalers_", "nets_", "histories_", "weights_",
               "positions_", "position_scores_", "angles_", "angle_scores_")

    def _memo_key(self, train: TrialSet, valid: TrialSet | None, mods: tuple) -> tuple:
        def data(ts):
            if ts is None:
                return None
            videos = tuple(t.video.fingerprint() for t in ts) if "vision" in mods else ()
            return ts.fingerprint(), videos

        params = sorted((k, repr(v)) for k, v in self.get_params(deep=False).items()
                        if k not in ("progress", "memory"))
        return repr(params), data(train), data(valid)

    def fit(self, train: TrialSet, valid: TrialSet | None = None) -> "FusionKVE":
        """Train one TCN per modality, then select the fusion weights on ``valid``.

        A fit with the same hyperparameters on the same data as one in ``memory``
        (the joint model, the state-only model and the estimator method of one fold
        all fit the same estimator) is copied from it instead: training is
        deterministic, so the result is the same.

        Parameters
        ----------
        train : TrialSet
            The training users; the scalers and the nets are fit on them.
        valid : TrialSet, optional
            A validation user: early stopping and the fusion weights. Without it (or
            when empty) every net trains ``epochs`` epochs and the weights are equal.

        Returns
        -------
        self
        """
        limit_threads()
        check_finite(train, "FusionKVE")
        if valid is not None:
            check_finite(valid, "FusionKVE")
        mods = self._resolve_modalities(train)
        memory = resolve_memory(self.memory)
        if memory is None:
            self._fit(train, valid, mods)
            return self
        key = self._memo_key(train, valid if valid is not None and len(valid) else None, mods)
        fitted = memory.get(key)
        if fitted is not None:
            for name, value in fitted.items():
                setattr(self, name, value)
            self._nets64 = None
            return self
        self._fit(train, valid, mods)
        memory.put(key, {name: getattr(self, name) for name in self._FITTED})
        return self

    def _fit(self, train: TrialSet, valid: TrialSet | None, mods: tuple) -> None:
        if "vision" in mods:
            train = self._frame_features(train)
            valid = None if valid is None else self._frame_features(valid)
        self.layout_ = InputLayout.of(train)
        self.modalities_ = mods
        self.state_names_ = tuple(train.state_names)
        K = len(self.state_names_)
        self.scalers_, self.nets_, self.histories_ = {}, {}, {}
        self.position_scores_, self.angle_scores_ = {}, {}
        choices = {"positions": self.position_choices(), "angles": self.angle_choices()}
        self.positions_, self.angles_ = choices["positions"][0], choices["angles"][0]
        for m in mods:
            self._fit_modality(m, train, valid, K)
        if "kinematics" in mods and valid is not None and len(valid):
            for name in ("positions", "angles"):  # one after the other: 2 + 1 fits for two pairs, not 4
                if len(choices[name]) > 1:
                    self._choose_input(name, choices[name], train, valid, K)
        self._nets64 = None
        if valid is not None and len(valid):
            probs = [np.concatenate(p) for p in zip(*[self._modality_probs(t) for t in valid])]
            labels = np.concatenate([t.states for t in valid])
            self.weights_ = select_weights(probs, labels, self.weight_step)
        else:
            self.weights_ = np.full(len(mods), 1.0 / len(mods))

    def _fit_modality(self, m: str, train: TrialSet, valid: TrialSet | None, K: int) -> None:
        """Fit modality ``m``'s scaler (not for events) and net, with the current ``positions_`` and ``angles_``."""
        if m != "events":
            self.scalers_[m] = Standardizer.fit(np.concatenate([self._raw_inputs(t, m) for t in train]))
        seed_torch(split_seed(self.random_state, "net", m))
        net = CausalTCN(self._inputs(train[0], m).shape[1], K, self.hidden, self.levels,
                        self.kernel_size, self.dropout).to(self.device)
        self.histories_[m] = self._train_net(net, m, train, valid)
        self.nets_[m] = net.cpu()

    def _choose_input(self, name: str, choices: tuple, train: TrialSet, valid: TrialSet, K: int) -> None:
        """Fit the kinematics net for every other candidate of input ``name``; keep the lowest
        early-stopping score.

        ``name`` is "positions" or "angles". The kinematics net of the current inputs
        (``choices[0]``) is fitted already; sets ``positions_`` / ``angles_``, their
        ``position_scores_`` / ``angle_scores_`` and the kept candidate's scaler, net and history.
        """
        attr, scores = {"positions": ("positions_", "position_scores_"), "angles": ("angles_", "angle_scores_")}[name]

        def kept():
            return self.scalers_["kinematics"], self.nets_["kinematics"], self.histories_["kinematics"]

        fits = {choices[0]: kept()}
        for value in choices[1:]:
            setattr(self, attr, value)
            self._fit_modality("kinematics", train, valid, K)
            fits[value] = kept()
        scored = {v: min(f[2].valid_loss) for v, f in fits.items()}
        best = min(choices, key=scored.get)  # ties keep the earlier candidate
        setattr(self, attr, best)
        setattr(self, scores, scored)
        self.scalers_["kinematics"], self.nets_["kinematics"], self.histories_["kinematics"] = fits[best]

    def _sequences(self, trials, modality):
        xs = [torch.as_tensor(self._inputs(t, modality), dtype=torch.float32) for t in trials]
        ys = [torch.as_tensor(t.states, dtype=torch.long) for t in trials]
        return xs, ys

    @staticmethod
    def _pad(xs, ys, idx, device):
        X, Y = pad_right([xs[i] for i in idx], [ys[i] for i in idx])
        return X.to(device), Y.to(device)

    def _train_net(self, net, modality, train, valid) -> FitHistory:
        xs, ys = self._sequences(train, modality)
        bs = max(1, int(self.batch_size))

        noise = float(self.input_noise) if modality != "events" else 0.0

        def batches(rng):
            for idx in shuffled_batches(len(xs), bs, rng):
                X, Y = self._pad(xs, ys, idx, self.device)
                yield add_input_noise(X, noise, rng), Y

        def loss(batch):
            X, Y = batch
            return frame_loss(net(X), Y)

        valid_fn = None
        if valid is not None and len(valid):
            vx, vy = self._sequences(valid, modality)
            vX, vY = self._pad(vx, vy, list(range(len(vx))), self.device)

            def valid_fn():
                logits = net(vX)
                ce = float(frame_loss(logits, vY))
                if self.stop_on == "loss":
                    return ce
                mask = vY != UNLABELED
                err = float((logits.argmax(dim=2)[mask] != vY[mask]).float().mean()) if mask.any() else 0.0
                return err + 1e-3 * min(ce, 100.0)  # ties broken by the cross-entropy
        return fit_module(net, batches=batches, loss_fn=loss, valid_fn=valid_fn, epochs=self.epochs,
                          lr=self.lr, weight_decay=self.weight_decay, patience=self.patience,
                          seed=split_seed(self.random_state, "batches", modality), progress=self.progress,
                          desc=f"fusion {modality}")

    # ------------------------------------------------------------ inference
    def _inference_nets(self) -> dict:
        """float64 copies of the nets: results that do not depend on batch or length."""
        if getattr(self, "_nets64", None) is None:
            self._nets64 = {m: float64_copy(net) for m, net in self.nets_.items()}
        return self._nets64

    def _modality_probs(self, trial) -> list:
        """Per-modality beliefs of every row of a (vision-ready) trial, each (T, K)."""
        nets = self._inference_nets()
        out = []
        with torch.no_grad():
            for m in self.modalities_:
                x = torch.as_tensor(self._inputs(trial, m), dtype=torch.float64).unsqueeze(0)
                out.append(torch.softmax(nets[m](x)[0], dim=1).numpy())
        return out

    def _prepare(self, trials: TrialSet) -> TrialSet:
        self.layout_.check(trials, "FusionKVE", needs_events="events" in self.modalities_)
        check_finite(trials, "FusionKVE")
        if "events" in self.modalities_ and not trials.has_events:
            raise ValueError(f"FusionKVE was trained with events; dataset {trials.name!r} has none")
        return self._frame_features(trials) if "vision" in self.modalities_ else trials

    def filter_trials(self, trials: TrialSet) -> list:
        """Fused beliefs of every row of every trial, a list of (T, K) arrays."""
        check_is_fitted(self)
        trials = self._prepare(trials)
        return [np.tensordot(self.weights_, np.stack(self._modality_probs(t)), axes=1) for t in trials]

    def filter_trial(self, trial) -> np.ndarray:
        """Beliefs ``p(state_t | rows 0..t)`` for every row, shape (T, K)."""
        check_is_fitted(self)
        return self.filter_trials(TrialSet([trial], "trial", self.state_names_))[0]

    def crossfit_beliefs(self, train: TrialSet, valid: TrialSet | None, n_splits: int) -> list:
        """Out-of-fold beliefs for the training trials, a list of (T, K) arrays.

        The training users are split into ``n_splits`` groups; each group's beliefs
        come from an estimator fit (with these hyperparameters) on the other groups,
        so a model trained on them sees beliefs as noisy as on a new user. The
        fusion weights of this (fitted) estimator are used for every group.
        ``n_splits < 2`` (or fewer users) returns this estimator's in-sample beliefs.

        Parameters
        ----------
        train : TrialSet
            The training users this estimator was fit on.
        valid : TrialSet or None
            The validation user each inner estimator early-stops on (as in :meth:`fit`).
        n_splits : int
            Groups of users (at most one per user).

        Returns
        -------
        list of ndarray, each of shape (T, K)
            One per trial of ``train``, in its order.
        """
        check_is_fitted(self)

        def adopt(inner):
            inner.weights_ = self.weights_

        # the inner fits read the inputs chosen here instead of choosing again
        fixed = copy.copy(self)
        fixed.positions, fixed.angles = self._positions, self._angles
        return crossfit_beliefs(fixed, train, valid, n_splits, adopt)
