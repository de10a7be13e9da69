"""``rnn-filter``: causal state recognition (and forecasting) from the whole history of a trial.

A GRU runs over the trial from its first row and carries its state forward one row
per tick, so the belief at row t reads rows 0..t and nothing later (the recurrence
is the only memory; no window cuts the history). Per row, a linear layer reads the
hidden state and gives the logits of the state now (head 0) and, with
``horizon = H > 0``, of the state 1..H rows ahead (heads 1..H): one net is then both
a recogniser (``estimate``) and a state forecaster (``state``).

Inputs per row, standardised on the training rows:

- the kinematic series, Euler angles as sine and cosine
  (:func:`~davincinet.inputs.expand_angles`);
- the tool-tip velocities (backward difference of the positions times the rate,
  mm/s; zero at the first row);
- the tool-tip positions, as recorded (``"absolute"``), or relative to the trial's
  first row (``"relative"``, which removes each setup's offset), or none; by
  default the one of the first two whose net scores best on the validation user.

Training reads random crops of whole training trials (``crop`` rows each,
``crops_per_trial`` per trial and epoch, each from a random start: the recurrent
state starts at zero there, as a new trial's does), with the augmentation of the trajectory models that is
physically valid in the camera frame (:mod:`davincinet.augment`): one random
rotation of the scene per crop, applied to the velocities, orientations and
positions; a random pace (time jitter); Gaussian input noise. The cross-entropy is
taken over labeled rows only (an unlabeled gap is read, and the state runs through
it, but it is never a target). The epoch kept is the one with the lowest validation
error (the mean of the current-state error and the error ``select_s`` ahead; ties
broken by the cross-entropy) on the validation user; with ``refit`` (the default)
a net initialised alike is then trained that many epochs on the training and
validation users together (on JIGSAWS, with 4 + 1 training users per fold, this
raised recognition from 65.9 to 68.9 %, one seed).

:class:`RecognizerStream` runs a fitted recogniser one row at a time with constant
work per tick (one GRU step); its beliefs equal :meth:`RNNFilter.filter_trial`'s on
the same prefix.
"""

from __future__ import annotations

import numpy as np
import torch
from sklearn.utils.validation import check_is_fitted
from torch import nn

from dvbase.data import TrialSet
from dvbase.data.jigsaws import angle_columns
from dvbase.data.trial import UNLABELED
from dvbase.forecast import ESTIMATE, STATE, StateEstimator, StateForecast

from ._recurrent_heads import RecurrentHeads, heads_loss, shifted_labels
from .augment import SceneRotation, interpolate_rows, random_rotations, velocity_columns
from .base import add_input_noise, candidates, crossfit_beliefs, float64_copy, pad_right
from .inputs import InputLayout, Standardizer, check_finite, expand_angles
from .training import fit_module, limit_threads, seed_torch, split_seed

__all__ = ["POSITIONS", "SOURCES", "RNNFilter", "RecognizerStream", "RecurrentHeads", "heads_loss", "row_inputs",
           "shifted_labels"]

POSITIONS = ("relative", "absolute", "none")
SOURCES = ("decoder", "persist")


def row_inputs(kinematics: np.ndarray, rel_positions: np.ndarray, kinematic_names, rate_hz: float,
               angles: str = "sincos", positions: str = "relative", prev_position=None,
               origin=None) -> np.ndarray:
    """The recogniser's input rows, before scaling.

    Parameters
    ----------
    kinematics : ndarray, shape (T, l)
        Kinematic series, Euler angles in radians.
    rel_positions : ndarray, shape (T, r)
        Tool-tip positions relative to the trial's first row, mm.
    kinematic_names : sequence of str, length l
    rate_hz : float
    angles : {"sincos", "raw", "drop"}, default "sincos"
    positions : {"relative", "absolute", "none"}, default "relative"
        Which positions are inputs beside the velocities: relative to the trial's
        first row, as recorded (``origin + rel_positions``), or none.
    prev_position : ndarray, shape (r,), optional
        The relative position of the row before the first (streaming); without it
        the first row's velocity is zero, as at a trial's start.
    origin : ndarray, shape (r,), optional
        The trial's first position (needed for ``positions="absolute"``).

    Returns
    -------
    ndarray, shape (T, l' + r) or (T, l' + 2 r)
        Kinematics (l' columns after the angle coding), velocities, and the
        positions unless ``positions="none"``.
    """
    pos = np.asarray(rel_positions, dtype=np.float64)
    before = pos[:1] if prev_position is None else np.asarray(prev_position, dtype=np.float64)[None]
    vel = np.diff(pos, axis=0, prepend=before) * float(rate_hz)
    cols = [expand_angles(kinematics, kinematic_names, angles), vel]
    if positions == "relative":
        cols.append(pos)
    elif positions == "absolute":
        cols.append(pos + np.asarray(origin, dtype=np.float64))
    return np.concatenate(cols, axis=1)


class RNNFilter(StateEstimator):
    """Causal whole-history recogniser and state forecaster: a GRU from the trial's first row.

    Parameters
    ----------
    hidden : int, default 64
    layers : int, default 1
    dropout : float, default 0.2
    horizon : int, default 20
        Future heads (rows ahead) for state forecasts; 0: recognition only.
    future_weight : float, default 0.5
        Weight of the future heads' mean cross-entropy against the current state's.
    crop : int, default 400
        Rows per training crop (a trial shorter than that is read whole).
    crops_per_trial : int, default 4
        Crops drawn from each training trial per epoch.
    batch_size : int, default 8
        Crops per step.
    epochs, patience : int, default 80, 12
    lr, weight_decay : float, default 3e-3, 1e-4
        Adam's.
    rotate_deg : float, default 15.0
        Largest angle of the random scene rotation of a crop; 0: none.
    time_jitter : float, default 0.1
        The pace of a crop is drawn from [1 - j, 1 + j]; 0: none.
    input_noise : float, default 0.05
        Standard deviation of Gaussian noise on the scaled inputs while training.
    angles : {"sincos", "raw", "drop"}, default "sincos"
    positions : {"relative", "absolute", "none"} or tuple of them, default ("absolute", "relative")
        Position inputs beside the velocities (:func:`row_inputs`); a scene
        rotation turns the scene about the trial's first position. A tuple lists
        candidates: a net is trained with each, and the one with the lowest
        validation error (the epoch choice's score) is kept (``positions_``);
        without a validation user, the first. Where the instruments are in the
        camera frame tells the gestures apart (the HMM's features hold them too),
        but the camera moves between setups, so which helps depends on the users.
    select_s : float, default 1.0
        The forecast horizon (s) whose validation error counts in the epoch choice
        beside the current state's (with ``horizon = 0``: the current state only).
    refit : bool, default True
        After the epoch choice, train again on the training and validation users
        together for the chosen number of epochs (see :meth:`fit`).
    sources : {"decoder", "persist"} or tuple of them, default "decoder"
        Where the state forecast ``h`` rows ahead comes from: the future head ``h``
        (``"decoder"``), or the current belief persisted (``"persist"``, head 0).
        A tuple lists candidates, chosen per step on the validation user by the
        accuracy of the net whose epoch it chose (before the refit), so that a step
        where the history's belief beats the decoder keeps it (``sources_``).
    random_state : int, default 0
    progress : bool, default False

    Attributes
    ----------
    layout_ : InputLayout
    state_names_ : tuple of str
    scaler_ : Standardizer
    net_ : RecurrentHeads
        float32 training copy (inference uses a float64 copy).
    positions_ : str
        The position inputs used (the validation user's choice among ``positions``).
    position_scores_ : dict
        Each candidate's best validation error (empty with a single candidate or
        no validation user).
    history_ : FitHistory
        The training with the epoch choice on the validation user (of the chosen
        candidate).
    refit_history_ : FitHistory or None
        The refit on every training user (``refit``), else None.
    sources_ : tuple of str
        The source of each forecast step 1..H (:attr:`sources`).
    source_scores_ : dict of str to ndarray
        Each candidate source's validation accuracy per step, shape (H,) (empty
        without a choice).
    """

    seeded = True  # initialisation, crops, augmentation and dropout come from random_state

    def __init__(self, hidden: int = 64, layers: int = 1, dropout: float = 0.2, horizon: int = 20,
                 future_weight: float = 0.5, crop: int = 400, crops_per_trial: int = 4, batch_size: int = 8,
                 epochs: int = 80, patience: int = 12, lr: float = 3e-3, weight_decay: float = 1e-4,
                 rotate_deg: float = 15.0, time_jitter: float = 0.1, input_noise: float = 0.05, angles: str = "sincos",
                 positions=("absolute", "relative"), select_s: float = 1.0, refit: bool = True,
                 sources="decoder", random_state: int = 0, progress: bool = False):
        self.hidden, self.layers, self.dropout, self.horizon = hidden, layers, dropout, horizon
        self.future_weight, self.crop, self.crops_per_trial = future_weight, crop, crops_per_trial
        self.batch_size = batch_size
        self.epochs, self.patience, self.lr, self.weight_decay = epochs, patience, lr, weight_decay
        self.rotate_deg, self.time_jitter, self.input_noise = rotate_deg, time_jitter, input_noise
        self.angles, self.positions, self.select_s, self.refit = angles, positions, select_s, refit
        self.sources, self.random_state, self.progress = sources, random_state, progress

    @property
    def tasks(self) -> tuple:
        """``estimate``, and ``state`` when the net has future heads (``horizon > 0``)."""
        return (ESTIMATE, STATE) if int(self.horizon) > 0 else (ESTIMATE,)

    # ------------------------------------------------------------------ inputs
    _whole = ("hidden", "layers", "crop", "crops_per_trial", "batch_size")  # whole numbers >= 1

    def _check_params(self):
        self._position_choices()  # a bad candidate is an error before anything trains
        self._source_choices()
        what = type(self).__name__
        for name in self._whole:
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{what}: {name} must be a whole number >= 1, got {v!r}")
        if int(self.horizon) != self.horizon or self.horizon < 0:
            raise ValueError(f"{what}: horizon must be a whole number >= 0, got {self.horizon!r}")
        if not 0 <= self.time_jitter < 1:
            raise ValueError(f"{what}: time_jitter must be in [0, 1), got {self.time_jitter!r}")
        if not self.rotate_deg >= 0 or not self.input_noise >= 0:
            raise ValueError(f"{what}: rotate_deg and input_noise must be >= 0")

    def _source_choices(self) -> tuple:
        return candidates(self.sources, SOURCES, f"{type(self).__name__}: sources")

    def _position_choices(self) -> tuple:
        return candidates(self.positions, POSITIONS, f"{type(self).__name__}: positions")

    def _raw(self, kinematics, rel_positions, origin, prev_position=None) -> np.ndarray:
        return row_inputs(kinematics, rel_positions, self.layout_.kinematic_names, self.layout_.rate_hz,
                          self.angles, self.positions_, prev_position, origin)

    def _trial_inputs(self, trial) -> np.ndarray:
        """Scaled input rows of a whole trial, shape (T, n_in)."""
        return self.scaler_(self._raw(trial.kinematics, trial.targets - trial.targets[:1], trial.targets[0]))

    def _augmented_crop(self, trial, rng: np.random.Generator, rotation: SceneRotation | None):
        """Scaled inputs (L, n_in) and labels (L,) of one random, augmented crop of ``trial``."""
        T = len(trial)
        pace = rng.uniform(1.0 - self.time_jitter, 1.0 + self.time_jitter) if self.time_jitter > 0 else 1.0
        L = int(min(self.crop, np.floor((T - 1) / pace) + 1))
        start = int(rng.integers(0, int(max(np.floor(T - 1 - pace * (L - 1)), 0)) + 1))  # a whole row
        at = np.minimum(start + pace * np.arange(L), T - 1)
        ang = angle_columns(trial.kinematic_names)
        kin = interpolate_rows(trial.kinematics, at[None], ang)[0]
        pos = interpolate_rows(trial.targets - trial.targets[:1], at[None])[0]
        if pace != 1.0:
            kin[:, velocity_columns(trial.kinematic_names)] *= pace  # the same motion done faster or slower
        if rotation is not None:
            R = random_rotations(1, self.rotate_deg, rng)
            kin = rotation.kinematics(kin[None], R)[0]
            pos = rotation.targets(pos[None], R)[0]
        # the row before the crop gives its first velocity, as in the whole trial
        prev = None
        if at[0] >= pace:
            prev = interpolate_rows(trial.targets - trial.targets[:1], np.array([[at[0] - pace]]))[0, 0]
            if rotation is not None:
                prev = rotation.targets(prev[None, None], R)[0, 0]
        x = self.scaler_(self._raw(kin, pos, trial.targets[0], prev))
        labels = trial.states[np.rint(at).astype(np.int64)]
        return x, labels

    # ------------------------------------------------------------------ fit
    def fit(self, train: TrialSet, valid: TrialSet | None = None) -> "RNNFilter":
        """Train on random crops of the training trials; choose the epoch on ``valid``.

        With several ``positions`` candidates, a net is trained (and its epoch
        chosen) with each, and the validation user's best is kept. With ``refit``
        (and a validation user) a second net, initialised alike, is then trained
        for the chosen number of epochs on the training and validation users
        together: the choices are the validation user's, the weights use every
        training user.

        Parameters
        ----------
        train : TrialSet
            Labeled training trials.
        valid : TrialSet, optional
            A validation user's trials: the epoch choice. Without one (or an empty
            one) the net trains ``epochs`` epochs on ``train``.

        Returns
        -------
        self
        """
        self._check_params()
        limit_threads()
        check_finite(train, "RNNFilter")
        if len(train) == 0:
            raise ValueError("RNNFilter: no training trials")
        self.layout_ = InputLayout.of(train)
        self.state_names_ = tuple(train.state_names)
        has_valid = valid is not None and len(valid) > 0
        if has_valid:
            self.layout_.check(valid, "RNNFilter (validation trials)")
            check_finite(valid, "RNNFilter")
        everything = train.union(valid) if has_valid else train
        choices = self._position_choices() if has_valid else self._position_choices()[:1]
        self.position_scores_, best = {}, None
        for positions in choices:
            self.positions_ = positions
            self.scaler_ = Standardizer.fit(np.concatenate(  # every training user's rows; labels unused
                [self._raw(t.kinematics, t.targets - t.targets[:1], t.targets[0]) for t in everything]))
            net, history = self._train(train, valid if has_valid else None, int(self.epochs))
            if len(choices) > 1:
                self.position_scores_[positions] = score = min(history.valid_loss)
                if best is not None and score >= best[0]:
                    continue  # ties keep the earlier candidate
            best = (self.position_scores_.get(positions), positions, self.scaler_, net, history)
        _, self.positions_, self.scaler_, net, self.history_ = best
        self._choose_sources(net, valid if has_valid else None)
        self.refit_history_ = None
        if self.refit and has_valid:
            net, self.refit_history_ = self._train(everything, None, max(self.history_.best_epoch, 1))
        self.net_ = net
        self._net64 = None
        return self

    _name = "rnn-filter"  # the seeds' labels and the progress bar's

    def _make_net(self, n_in: int, K: int, H: int) -> nn.Module:
        """The untrained net: ``net(x) -> (logits (B, T, H + 1, K), state)``."""
        return RecurrentHeads(n_in, K, int(self.hidden), int(self.layers), H, self.dropout)

    def _loss(self, net: nn.Module, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        """The training loss of a batch: inputs (B, T, n_in), labels (B, T, H + 1)."""
        return heads_loss(net(X)[0], Y, self.future_weight)

    def _choose_sources(self, net: nn.Module, valid: TrialSet | None) -> None:
        """``sources_`` per forecast step: the candidate with the best accuracy on ``valid`` (ties: the first)."""
        choices, H = self._source_choices(), int(self.horizon)
        self.sources_, self.source_scores_ = (choices[0],) * H, {}
        if len(choices) < 2 or valid is None or H == 0:
            return
        net64 = float64_copy(net)
        hits = {s: np.zeros(H) for s in choices}
        counts = np.zeros(H)
        for trial in valid:
            x = torch.as_tensor(self._trial_inputs(trial), dtype=torch.float64)[None]
            with torch.no_grad():
                pred = net64(x)[0][0].argmax(dim=-1).numpy()  # (T, H + 1)
            labels = shifted_labels(trial.states, H)  # (T, H + 1)
            for h in range(1, H + 1):
                lab = labels[:, h]
                ok = lab != UNLABELED
                counts[h - 1] += ok.sum()
                for s in choices:
                    hits[s][h - 1] += np.sum((pred[:, h] if s == "decoder" else pred[:, 0])[ok] == lab[ok])
        self.source_scores_ = {s: hits[s] / np.maximum(counts, 1) for s in choices}
        self.sources_ = tuple(max(choices, key=lambda s: (self.source_scores_[s][h], -choices.index(s)))
                              for h in range(H))

    def _train(self, train: TrialSet, valid: TrialSet | None, epochs: int):
        """A net trained on ``train`` for at most ``epochs`` (early-stopped on ``valid``), and its FitHistory."""
        K, H = len(self.state_names_), int(self.horizon)
        rotation = SceneRotation(train.kinematic_names, train.target_names) if self.rotate_deg > 0 else None
        seed_torch(split_seed(self.random_state, self._name))
        net = self._make_net(self.scaler_.mean.shape[0], K, H)
        trials = list(train)

        def batches(rng):
            order = rng.permutation(np.repeat(np.arange(len(trials)), int(self.crops_per_trial)))
            for s in range(0, len(order), int(self.batch_size)):
                crops = [self._augmented_crop(trials[i], rng, rotation) for i in order[s:s + int(self.batch_size)]]
                X, Y = pad_right([c[0] for c in crops], [c[1] for c in crops])
                yield add_input_noise(X, self.input_noise, rng), torch.as_tensor(shifted_labels(Y.numpy(), H))

        def loss(batch):
            return self._loss(net, *batch)

        valid_fn = None
        if valid is not None:
            vX, vY = pad_right([self._trial_inputs(t) for t in valid], [t.states for t in valid])
            vY = torch.as_tensor(shifted_labels(vY.numpy(), H))
            heads = sorted({0, int(np.clip(round(self.select_s * train.rate_hz), 0, H))})

            def valid_fn():
                logits = net(vX)[0]
                errs = []
                for h in heads:
                    lab = vY[:, :, h]
                    mask = lab != UNLABELED
                    errs.append(float((logits[:, :, h].argmax(dim=2)[mask] != lab[mask]).float().mean())
                                if mask.any() else 0.0)
                ce = float(heads_loss(logits, vY, self.future_weight))
                return float(np.mean(errs)) + 1e-3 * min(ce, 100.0)

        history = fit_module(net, batches=batches, loss_fn=loss, valid_fn=valid_fn, epochs=epochs, lr=self.lr,
                             weight_decay=self.weight_decay, patience=int(self.patience),
                             seed=split_seed(self.random_state, f"{self._name}-batches"), progress=self.progress,
                             desc=self._name if valid is not None else f"{self._name} refit")
        return net, history

    # ------------------------------------------------------------------ inference
    def _inference_net(self) -> RecurrentHeads:
        """A float64 copy (beliefs do not depend on batching or trial length)."""
        if getattr(self, "_net64", None) is None:
            self._net64 = float64_copy(self.net_)
        return self._net64

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_net64", None)  # rebuilt on demand
        return state

    def _check_trial(self, trial, what: str) -> None:
        self.layout_.check(TrialSet([trial], trial.trial_id, self.state_names_), what)
        check_finite(TrialSet([trial], trial.trial_id, self.state_names_), what)

    def trial_probs(self, trial) -> np.ndarray:
        """Probabilities of every head at every row of a trial, shape (T, H + 1, K).

        Row t reads rows 0..t of ``trial`` only (a causal recurrence).
        """
        check_is_fitted(self, "net_")
        self._check_trial(trial, "RNNFilter")
        x = torch.as_tensor(self._trial_inputs(trial), dtype=torch.float64)[None]
        with torch.no_grad():
            logits = self._inference_net()(x)[0][0]
        return torch.softmax(logits, dim=-1).numpy()

    def filter_trial(self, trial) -> np.ndarray:
        """Causal beliefs ``p(state_t | rows 0..t)``, shape (T, K)."""
        return self.trial_probs(trial)[:, 0]

    def filter_trials(self, trials: TrialSet) -> list:
        """:meth:`filter_trial` of every trial, a list of (T, K) arrays."""
        return [self.filter_trial(t) for t in trials]

    def crossfit_beliefs(self, train: TrialSet, valid: TrialSet | None, n_splits: int) -> list:
        """Out-of-fold beliefs for the training trials (:func:`davincinet.base.crossfit_beliefs`).

        What daVinciNet's state decoder trains on when this is its estimator.

        Parameters
        ----------
        train : TrialSet
        valid : TrialSet or None
        n_splits : int

        Returns
        -------
        list of ndarray, each of shape (T, K)
        """
        check_is_fitted(self, "net_")
        return crossfit_beliefs(self, train, valid, n_splits)

    def _predict_states(self, windows, horizon) -> StateForecast:
        if horizon > int(self.horizon):
            raise ValueError(f"RNNFilter was trained with {self.horizon} future heads; asked for {horizon} steps")
        probs = np.empty((len(windows), horizon, len(self.state_names_)))
        sources = getattr(self, "sources_", ("decoder",) * int(self.horizon))  # a fit from before the option
        heads = np.array([h if sources[h - 1] == "decoder" else 0 for h in range(1, horizon + 1)])
        for sel, past in windows.by_trial():
            probs[sel] = self.trial_probs(past)[windows.t[sel]][:, heads]
        return StateForecast(probs, self.state_names_)


class RecognizerStream:
    """A fitted :class:`RNNFilter` run one row at a time, with constant work per tick.

    What it keeps between ticks: the GRU's hidden state, the trial's first tool-tip
    position (positions are relative to it) and the previous one (for the velocity).

    Parameters
    ----------
    recognizer : RNNFilter
        Fitted.
    dtype : {"float64", "float32"}, default "float64"
        float64 equals the batch beliefs to 1e-6 (to rounding); float32 is the
        training copy, faster, equal to about 1e-5.

    Attributes
    ----------
    t : int
        Rows read since :meth:`reset` (the next row's index).
    """

    def __init__(self, recognizer: RNNFilter, dtype: str = "float64"):
        check_is_fitted(recognizer, "net_")
        if dtype not in ("float64", "float32"):
            raise ValueError(f"RecognizerStream: dtype must be 'float64' or 'float32', got {dtype!r}")
        self.recognizer, self.dtype = recognizer, dtype
        self.net = recognizer._inference_net() if dtype == "float64" else recognizer.net_.eval()
        self._torch_dtype = torch.float64 if dtype == "float64" else torch.float32
        self.reset()

    def reset(self) -> None:
        """Forget the trial: the next row is a trial's first."""
        self.t, self._h, self._first, self._prev = 0, None, None, None

    def step(self, kinematics, targets) -> np.ndarray:
        """Read one row; the probabilities of every head at it.

        Parameters
        ----------
        kinematics : array_like, shape (l,)
        targets : array_like, shape (r,)
            Tool-tip positions, mm.

        Returns
        -------
        ndarray, shape (H + 1, K)
            Row 0: the belief over the current state; row h: the state h rows ahead.
        """
        layout = self.recognizer.layout_
        kin = np.asarray(kinematics, dtype=np.float64).reshape(1, -1)
        pos = np.asarray(targets, dtype=np.float64).reshape(1, -1)
        if kin.shape[1] != len(layout.kinematic_names) or pos.shape[1] != len(layout.target_names):
            raise ValueError(f"RecognizerStream: a row of {kin.shape[1]} kinematics and {pos.shape[1]} targets; "
                             f"the model was trained with kinematic_names {layout.kinematic_names!r} and "
                             f"target_names {layout.target_names!r}")
        if not (np.isfinite(kin).all() and np.isfinite(pos).all()):
            raise ValueError(f"RecognizerStream: row {self.t} has a missing value")
        if self._first is None:
            self._first = pos[0].copy()
        rel = pos - self._first
        x = self.recognizer.scaler_(self.recognizer._raw(kin, rel, self._first, self._prev))
        with torch.no_grad():
            logits, self._h = self.net(torch.as_tensor(x, dtype=self._torch_dtype)[None], self._h)
        self._prev = rel[0]
        self.t += 1
        return torch.softmax(logits[0, 0], dim=-1).double().numpy()

    def run(self, trial) -> np.ndarray:
        """Stream every row of a trial from a reset; the beliefs over the current state, shape (T, K).

        Raises
        ------
        ValueError
            The trial's layout (kinematic or target names, states, rate) is not the fit's.
        """
        self.recognizer._check_trial(trial, "RecognizerStream")
        self.reset()
        return np.stack([self.step(k, p)[0] for k, p in zip(trial.kinematics, trial.targets)])
