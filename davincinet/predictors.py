"""daVinciNet as predictors of the project's protocol: the paper's ablation rows.

:class:`DaVinciNetPredictor` trains one :class:`~davincinet.model.DaVinciNet` per
fit. Its ``variant`` picks the row of the paper's Tables II and III
(:data:`VARIANTS`):

========== ===================================== ===================================== ===============
variant    trajectory decoder attends over        state decoder attends over            history from
========== ===================================== ===================================== ===============
kin        H_kin                                  H_kin                                 Fusion-K
scene      H_scene, H_kin                         (none)
full       Q = H_scene, H_RoI, H_kin              Q                                     Fusion-KVE/KV
state-q    (none)                                 Q                                     (none)
state-qh   (none)                                 Q                                     Fusion-KVE/KV
state-est  (none)                                 (nothing)                             Fusion-KVE/KV
========== ===================================== ===================================== ===============

``state-qh`` is the full model's state path trained alone (no trajectory decoder sharing
its encoders): with ``state-q`` and ``state-est`` it separates what Q and the history
each bring to the state forecast.

The state decoder's historic state sequence is always the causal estimator's belief
(:class:`~davincinet.fusion.FusionKVE`), never the labels. On the training users
those beliefs are cross-fitted (``estimator_crossfit``), so the decoder learns to
trust them as much as they deserve on a new user.

Vision inputs are computed inside ``fit`` and ``predict`` through
:mod:`davincinet.vision` (cached on disk, so repeated calls are cheap): per-frame
backbone features (``scene_input="features"``) or resized frames for a backbone
trained end to end (``"frames"``), and RoI crops around each tracked end-effector.
Prediction reads only trials cut after each window's last observed row (the
:meth:`~dvbase.data.Windows.causal` view that :class:`~dvbase.forecast.Predictor`
hands the family's ``_predict_trajectory`` / ``_predict_states``), and runs in float64
so that a forecast does not depend on which other windows share its batch.

The hyperparameters come in groups (:mod:`davincinet.params`: architecture,
training, augmentation), each also taken by its flat names. The model's sizes and
wiring options are the fields of :class:`~davincinet.model.ModelConfig`: the
parameters of the same names take their defaults from it, and ``fit`` passes them on
through :func:`dataclasses.fields`, so each is written down once. What ``fit`` learns
is held by two objects the batch predictor, :class:`~davincinet.online.OnlinePredictor`
and the checkpoints share: the input pipeline (``pipeline_``: scalers, scales, batches)
and the output head (``head_``: offsets, base, correction scales, the members' mixture).
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import torch
from sklearn.base import clone

from dvbase.data import TrialSet, make_windows
from dvbase.forecast import STATE, TRAJECTORY, JointPredictor, StateForecast, TrajectoryForecast

from ._head import OutputHead
from ._pipeline import InputPipeline
from ._training_loop import SHRINK_GRID, JointLoss, MemberData, run_model, train_member, zero_correction
from ._variants import KVE, VARIANTS, Variant
from ._vision_inputs import VisionInputs, noise_features
from .augment import SceneRotation, mix_beliefs
from .base import SHARED, TorchPredictor, base_window_mean, candidates, float64_copy, make_base
from .encoders import KeypointCNN
from .fusion import FusionKVE
from .inputs import ANGLE_MODES, InputLayout, RowTable, check_finite, expand_angles
from .model import HISTORY_INPUTS, DaVinciNet, ModelConfig
from .params import GROUPS, GroupedParams, route_aliases
from .training import limit_threads, seed_torch, split_seed

__all__ = ["DaVinciNetPredictor", "KVE", "SCENE_INPUTS", "SHRINK_GRID", "VARIANTS", "Variant", "mix_beliefs",
           "noise_features"]


SCENE_INPUTS = ("features", "frames", "keypoints", "noise")


def _fitted(holder: str, name: str, doc: str) -> property:
    """A read-only fitted attribute of the predictor that lives on ``pipeline_`` or ``head_``."""
    def get(self):
        return getattr(getattr(self, holder), name)
    get.__doc__ = doc
    return property(get)


class DaVinciNetPredictor(GroupedParams, VisionInputs, TorchPredictor, JointPredictor):
    """daVinciNet (Qin et al., IROS 2020), one ablation variant.

    ``predict_trajectory`` and ``predict_states`` (:class:`~dvbase.forecast.Predictor`)
    read windows with ``t_obs`` >= this predictor's (the model reads the last
    ``t_obs`` rows) and forecast up to the training ``horizon``: ``mean`` (N, H, r) in
    mm and, with ``probabilistic``, a diagonal ``cov`` (N, H, r, r); ``probs``
    (N, H, K), the softmax of the model's state logits. Besides the protocol's
    checks they raise a ValueError for a longer horizon, shorter windows or data
    whose layout differs from the training data's.

    The hyperparameters of the model, its training and its augmentation are three
    parameter objects of :mod:`davincinet.params`, where each one's parameters are
    documented; every parameter of a group is also a keyword and an attribute of its
    own (``epochs=5`` is ``training=TrainingParams(epochs=5)``; ``pred.epochs`` reads
    and writes ``pred.training.epochs``). The scikit-learn contract is kept on the
    flat names: ``get_params(deep=False)`` returns the ungrouped parameters and every
    group's parameter under its own name (the parameters as they were before the
    groups), so :func:`sklearn.base.clone` rebuilds the predictor from flat keywords
    and a configuration, a cache key or a checkpoint that names flat parameters is the
    same as before. ``get_params(deep=True)`` adds each group and its parameters as
    ``training__epochs``, and ``set_params`` takes every one of those names. A group
    given whole is kept as the same object; a group given with a flat keyword of its
    own is a TypeError. Pickles of the flat format load (``__setstate__``).

    Parameters
    ----------
    variant : {"kin", "scene", "full", "state-q", "state-qh", "state-est"}, default "full"
    t_obs : int, default 20
        Observed steps per window (the model is built for this length; longer
        windows are cut to their last ``t_obs`` rows).
    horizon : int, default 20
        Steps trained; forecasts up to this many steps.
    architecture : ArchitectureParams, optional
        Sizes, inputs and wiring (:class:`~davincinet.params.ArchitectureParams`);
        None: its defaults, with the flat keywords given.
    training : TrainingParams, optional
        Loss, optimiser, selection, ensemble (:class:`~davincinet.params.TrainingParams`).
    augmentation : AugmentationParams, optional
        Training augmentation (:class:`~davincinet.params.AugmentationParams`).
    estimator : FusionKVE or RNNFilter, optional
        The state estimator's hyperparameters (cloned in ``fit``, where it takes those
        of this predictor's ``random_state``, ``device``, ``backbone``, ``image_size``,
        ``backbone_weights``, ``angles``, ``cache_dir`` and ``memory`` it has); by
        default a FusionKVE with the variant's modalities. Any causal estimator with
        ``filter_trials`` and ``crossfit_beliefs`` works in batch; the online predictor
        streams a FusionKVE or a :class:`~davincinet.recognizer.RNNFilter`.
    predict_batch_size : int, default 512
    cache_dir : str, optional
        Vision feature cache.
    memory : None, "shared" or FitMemory, default "shared"
        The estimator's fit memory (see :class:`~davincinet.fusion.FusionKVE`):
        ``"shared"``, the process-wide one, so that the variants of one fold fit
        their common estimator once; None: the estimator always trains.
    random_state : int, default 0
    device : str, default "cpu"
        ``"cuda"`` trains on the GPU; prediction runs there too, in float64.
    progress : bool, default True
        tqdm bars over epochs (and feature extraction).
    **aliases
        The groups' parameters by their flat names (:data:`davincinet.params.ALIASES`).

    Attributes
    ----------
    pipeline_ : InputPipeline
        The fitted inputs (scalers, scales, batches); ``kin_scaler_``,
        ``scene_scaler_``, ``pos_scale_`` (r,), ``step_scale_`` (H,), ``inc_scale_``
        (r,) and ``rotation_`` read it.
    head_ : OutputHead
        The fitted output (base, correction scales, mixture); ``base_model_`` and
        ``correction_scales_`` read it.
    models_, histories_ : list
        The ensemble's trained models and their :class:`~davincinet.training.FitHistory`.
    """

    _float64_copies = ("_model64",)  # float64 copies of models_, rebuilt on demand
    _FLAT_FIT = ("kin_scaler_", "pos_scale_", "step_scale_", "inc_scale_", "scene_scaler_", "rotation_",
                 "base_model_", "correction_scales_", "_velocity_index_")
    """Fitted attributes of the flat format that ``pipeline_`` and ``head_`` hold now."""

    def __init__(self, variant: str = "full", t_obs: int = 20, horizon: int = 20, architecture=None,
                 training=None, augmentation=None, estimator=None, predict_batch_size: int = 512, cache_dir=None,
                 memory=SHARED, random_state: int = 0, device: str = "cpu", progress: bool = True, **aliases):
        self.variant = variant
        self.t_obs = t_obs
        self.horizon = horizon
        groups = route_aliases("DaVinciNetPredictor", {"architecture": architecture, "training": training,
                                                       "augmentation": augmentation}, aliases)
        self.architecture = groups["architecture"]
        self.training = groups["training"]
        self.augmentation = groups["augmentation"]
        self.estimator = estimator
        self.predict_batch_size = predict_batch_size
        self.cache_dir = cache_dir
        self.memory = memory
        self.random_state = random_state
        self.device = device
        self.progress = progress

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        old = {k: state.pop(k) for k in self._FLAT_FIT if k in state}
        super().__setstate__(state)  # the parameters into their groups
        if "kin_scaler_" in old:  # a fit of the flat format: its parts into pipeline_ and head_
            self.models_ = getattr(self, "models_", None) or [self.model_]
            self.histories_ = getattr(self, "histories_", None) or [self.history_]
            self.angles_ = getattr(self, "angles_", self.angles)
            self.restore_fitted(old["kin_scaler_"], old["pos_scale_"], old["step_scale_"], old["inc_scale_"],
                                old.get("scene_scaler_"), old.get("base_model_"),
                                old.get("correction_scales_") or [1.0] * len(self.models_), old.get("rotation_"))

    def restore_fitted(self, kin_scaler, pos_scale, step_scale, inc_scale, scene_scaler=None, base_model=None,
                       correction_scales=(), rotation=None) -> None:
        """Set ``pipeline_`` and ``head_`` from their fitted parts (a checkpoint's, an old pickle's).

        The rest comes from this predictor's hyperparameters and its ``layout_`` and
        ``angles_``, which must be set.

        Parameters
        ----------
        kin_scaler : Standardizer
        pos_scale : ndarray, shape (r,)
        step_scale : ndarray, shape (H,)
        inc_scale : ndarray, shape (r,)
        scene_scaler : Standardizer, optional
        base_model : Predictor, optional
            The fitted base forecast.
        correction_scales : sequence
            One per ensemble member (a float, or a list of one per step).
        rotation : SceneRotation, optional
        """
        enc = self.wiring.encoders
        self.pipeline_ = InputPipeline(self.layout_, self.angles_, frozenset(enc), self.trajectory_series,
                                       kin_scaler, pos_scale, step_scale, inc_scale, scene_scaler,
                                       self._scene_key if "scene" in enc else None,
                                       self._roi_key if "roi" in enc else None, rotation)
        self.head_ = OutputHead(self.trajectory_series, pos_scale, inc_scale, self.probabilistic, base_model,
                                list(correction_scales))

    kin_scaler_ = _fitted("pipeline_", "kin_scaler", "The kinematics' scaler (``pipeline_.kin_scaler``).")
    scene_scaler_ = _fitted("pipeline_", "scene_scaler", "The scene features' scaler or None.")
    pos_scale_ = _fitted("pipeline_", "pos_scale", "The offsets' unit per variable, mm, shape (r,).")
    step_scale_ = _fitted("pipeline_", "step_scale", "Each step's spread in ``pos_scale_`` units, shape (H,).")
    inc_scale_ = _fitted("pipeline_", "inc_scale", "The increments' unit per variable, mm, shape (r,).")
    rotation_ = _fitted("pipeline_", "rotation", "The rotation augmentation's column map, or None.")
    base_model_ = _fitted("head_", "base_model", "The fitted base forecast the decoder corrects, or None.")

    @property
    def correction_scales_(self) -> list:
        """Each member's correction scale (a float, or a list of one per step), as ``head_`` holds them."""
        return self.head_.correction_scales

    @correction_scales_.setter
    def correction_scales_(self, value) -> None:
        self.head_ = replace(self.head_, correction_scales=list(value))

    # ------------------------------------------------------------ wiring
    @property
    def wiring(self) -> Variant:
        """The :class:`Variant` that ``variant`` names (a ValueError for an unknown one)."""
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown daVinciNet variant {self.variant!r}; allowed: {', '.join(VARIANTS)}")
        return VARIANTS[self.variant]

    @property
    def tasks(self) -> tuple:
        """The forecasts of this ``variant`` (:attr:`Variant.tasks`).

        A property, unlike the base class attribute, because it depends on the
        ``variant`` hyperparameter.
        """
        return self.wiring.tasks

    @property
    def needs_video(self) -> bool:
        """Whether ``fit`` and ``predict`` need the trials' video.

        True when the variant has a RoI encoder, a scene encoder that reads the frames
        (any ``scene_input`` but ``"noise"``), or its state estimator
        (``estimator``, or the default one) reads the ``vision`` modality.
        """
        v = self.wiring
        est = self._estimator_template()
        video = {"roi"} if self.scene_input == "noise" else {"scene", "roi"}
        return bool(v.encoders & video) or (est is not None and "vision" in getattr(est, "modalities", ()))

    def _estimator_template(self):
        v = self.wiring
        if not v.history:
            return None
        if self.estimator is not None:
            return self.estimator
        return FusionKVE(modalities=v.estimator, **self._shared_estimator_params())

    def angle_choices(self) -> tuple:
        """The angle codings ``angles`` names: one, or the candidates ``fit`` chooses among (a tuple)."""
        return candidates(self.angles, ANGLE_MODES, "angles")

    def _shared_estimator_params(self) -> dict:
        """What the estimator takes from this predictor: the frame backbone, the inputs' coding, the caches."""
        return {"backbone": self.backbone, "image_size": self.image_size, "backbone_weights": self.backbone_weights,
                "angles": self.angles, "cache_dir": self.cache_dir, "memory": self.memory}

    def _check_params(self):
        if self.scene_input not in SCENE_INPUTS:
            raise ValueError(f"scene_input must be one of {SCENE_INPUTS}, got {self.scene_input!r}")
        for name in ("t_obs", "horizon", "epochs", "batch_size", "train_stride", "valid_stride",
                     "batch_chunk", "predict_batch_size", "ensemble"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
        if self.state_weight < 0:
            raise ValueError(f"state_weight must be >= 0, got {self.state_weight}")
        if self.history_input not in HISTORY_INPUTS:
            raise ValueError(f"history_input must be one of {HISTORY_INPUTS}, got {self.history_input!r}")
        if int(self.history_hidden) != self.history_hidden or self.history_hidden < 1:
            raise ValueError(f"history_hidden must be a whole number >= 1, got {self.history_hidden!r}")
        if not isinstance(self.history_noise, (int, float)) or not 0 <= self.history_noise <= 1:
            raise ValueError(f"history_noise must be in [0, 1], got {self.history_noise!r}")
        if self.history_input == "gated" and self.wiring.history and self.wiring.state == ():
            raise ValueError(f"history_input='gated' gates the history against Q, and variant {self.variant!r} "
                             f"has no encoders on its state decoder; use 'encoder'")
        if self.trajectory_series not in ("increments", "offsets"):
            raise ValueError(f"trajectory_series must be 'increments' or 'offsets', got {self.trajectory_series!r}")
        if self.trajectory_norm not in ("l2", "l1"):
            raise ValueError(f"trajectory_norm must be 'l2' or 'l1', got {self.trajectory_norm!r}")
        if self.step_weighting not in ("balanced", "none"):
            raise ValueError(f"step_weighting must be 'balanced' or 'none', got {self.step_weighting!r}")
        if not self.rotate_deg >= 0:
            raise ValueError(f"rotate_deg must be >= 0, got {self.rotate_deg!r}")
        if not 0 <= self.time_jitter < 1:
            raise ValueError(f"time_jitter must be in [0, 1), got {self.time_jitter!r}")
        self.angle_choices()  # a bad candidate is an error before anything trains
        if self.shrink not in (False, True, "per-step"):
            raise ValueError(f"shrink must be False, True or 'per-step', got {self.shrink!r}")
        if self.select_s is not None and not self.select_s > 0:
            raise ValueError(f"select_s must be None or > 0 seconds, got {self.select_s!r}")
        make_base(self.base)  # an unknown base is an error before anything trains

    # ------------------------------------------------------------ fit
    def fit(self, train: TrialSet, valid: TrialSet | None = None) -> "DaVinciNetPredictor":
        """Train on ``train`` (early stopping on ``valid`` when given).

        Fits, in order: the state estimator (when the variant reads its history) and
        its cross-fitted beliefs on ``train``; the input pipeline ``pipeline_`` (the
        scalers of the kinematics and scene features, the position scales
        ``pos_scale_``, ``step_scale_`` and ``inc_scale_``) and the base forecast on
        ``train``; then the models, with Adam and early stopping on ``valid``'s joint
        loss, and the output head ``head_``.

        Parameters
        ----------
        train : TrialSet
            The training users.
        valid : TrialSet, optional
            A validation user (early stopping, and the estimator's own validation);
            None or empty: ``epochs`` epochs, no early stopping.

        Returns
        -------
        self
        """
        limit_threads()
        self._check_params()
        if not isinstance(self.angles, str):
            return self._fit_angle_choice(train, valid)
        self.angles_, self.angle_scores_ = self.angles, {}
        _ = self.wiring  # an unknown variant is an error before the data is read
        check_finite(train, "DaVinciNetPredictor")
        self._check_video(train, "training users")
        if valid is not None and len(valid):
            check_finite(valid, "DaVinciNetPredictor")
            self._check_video(valid, "validation user")
        else:
            valid = None
        self.layout_ = InputLayout.of(train)
        self.state_names_ = tuple(train.state_names)
        self.target_names_ = tuple(train.target_names)
        train = self._with_vision(train)
        valid = None if valid is None else self._with_vision(valid)
        beliefs = self._fit_estimator(train, valid)
        self._fit_inputs(train, valid)
        self._fit_members(train, valid, *beliefs)
        return self

    def _fit_estimator(self, train: TrialSet, valid: TrialSet | None) -> tuple:
        """Fit the causal state estimator ``estimator_``, whose beliefs are the state decoder's history.

        Returns its cross-fitted beliefs on ``train`` and its beliefs on ``valid``
        (lists of (T, K) arrays, or None).
        """
        self.estimator_ = None
        tmpl = self._estimator_template()
        if tmpl is None:
            return None, None
        # what the estimator takes of this predictor's settings (a FusionKVE all of them;
        # another StateEstimator, such as an RNNFilter, those it has)
        shared = {"random_state": self.random_state, "device": self.device, **self._shared_estimator_params()}
        has = tmpl.get_params(deep=False)
        est = clone(tmpl).set_params(**{k: v for k, v in shared.items() if k in has})
        est.fit(train, valid)
        self.estimator_ = est
        train_beliefs = est.crossfit_beliefs(train, valid, int(self.estimator_crossfit))
        return train_beliefs, None if valid is None else est.filter_trials(valid)

    def _fit_inputs(self, train: TrialSet, valid: TrialSet | None) -> None:
        """Fit ``pipeline_`` and the base forecast on the training users; start ``head_`` (no scales yet)."""
        enc = self.wiring.encoders
        pipeline = InputPipeline.fit(
            train, angles=self.angles_, horizon=int(self.horizon), encoders=enc,
            trajectory_series=self.trajectory_series, scene_key=self._scene_key if "scene" in enc else None,
            roi_key=self._roi_key, scale_scene=self.scene_input in ("features", "noise"))
        base = None  # the classical forecast the decoder corrects, fit on the same users
        if self.base is not None and self.wiring.trajectory is not None:
            base = make_base(self.base).fit(train, valid)
        if self.rotate_deg > 0:
            pipeline.rotation = SceneRotation(train.kinematic_names, train.target_names)
        if self.time_jitter > 0 and base is not None:
            base_window_mean(base, train[0].targets[None, :2], 1)  # a clear error for another base
        self.pipeline_ = pipeline
        self.head_ = OutputHead(self.trajectory_series, pipeline.pos_scale, pipeline.inc_scale, self.probabilistic,
                                base)

    def _table(self, trials: TrialSet, beliefs, stride: int, augment: bool) -> tuple:
        """The row table of ``trials``' windows and their base offsets (N, H, r) float32 (None without a base)."""
        w = make_windows(trials, t_obs=self.t_obs, horizon=self.horizon, stride=stride)
        if len(w) == 0:
            raise ValueError(f"{trials.name}: no trial is long enough for windows of t_obs = {self.t_obs} "
                             f"plus horizon = {self.horizon}")
        arrays = self.pipeline_.row_arrays(trials, beliefs, raw_kin=augment)
        base = self.head_.base_offsets(w, int(self.horizon))
        tab = RowTable.build(trials, w.trial_index, w.t, self.t_obs, arrays)
        return tab, None if base is None else base.astype(np.float32)

    def _fit_members(self, train: TrialSet, valid: TrialSet | None, train_beliefs, valid_beliefs) -> None:
        """Train the ``ensemble`` models on the row tables; their scales complete ``head_``."""
        train_tab, train_base = self._table(train, train_beliefs, int(self.train_stride), self.rotation_ is not None)
        valid_tab = valid_base = None
        if valid is not None:
            valid_tab, valid_base = self._table(valid, valid_beliefs, int(self.valid_stride), False)
        self.config_ = self._model_config(train)
        data = MemberData(self.pipeline_, self.head_, train_tab, train_base, valid_tab, valid_base,
                          int(self.horizon), int(self.batch_size), int(self.batch_chunk), self.augmentation,
                          device=self.device)
        self.models_, self.histories_, scales = [], [], []
        for k in range(int(self.ensemble)):
            model, hist, scale = self._train_model(k, data, train.rate_hz)
            self.models_.append(model)
            self.histories_.append(hist)
            scales.append(scale)
        self.head_ = replace(self.head_, correction_scales=scales)
        self.model_, self.history_ = self.models_[0], self.histories_[0]
        self.n_train_windows_ = len(train_tab)
        self._model64 = None

    def _train_model(self, member: int, data: MemberData, rate_hz: float) -> tuple:
        """Train ensemble member ``member``: its model, FitHistory and correction scale.

        The scale is 1 unless ``shrink`` chose another on the validation user. Member
        0 draws its initial weights and batches from ``random_state`` as a single
        model does; member k > 0 from seeds derived from it and k.
        """
        tag = () if member == 0 else (str(member),)
        seed_torch(split_seed(self.random_state, "model", *tag))
        model = DaVinciNet(self.config_).to(self.device)
        if self.base_model_ is not None:  # the untrained model forecasts the base exactly
            zero_correction(model)
        data = replace(data, belief_rng=np.random.default_rng(split_seed(self.random_state, "history-noise", *tag)))
        H, select = int(self.horizon), None
        if self.select_s is not None and self.config_.trajectory_inputs is not None:
            select = int(np.clip(round(float(self.select_s or 0) * rate_hz), 1, H)) - 1
        hist, scale = train_member(
            model, data, JointLoss(self.head_, self.pipeline_.step_scale, self.training), select_step=select,
            shrink=self.shrink, epochs=int(self.epochs), lr=self.lr, weight_decay=self.weight_decay,
            patience=int(self.patience), seed=split_seed(self.random_state, "batches", *tag),
            progress=self.progress, desc=f"davincinet-{self.variant}")
        return model.cpu().eval(), hist, scale

    def _fit_angle_choice(self, train: TrialSet, valid: TrialSet | None) -> "DaVinciNetPredictor":
        """Fit one predictor per ``angles`` candidate; keep the validation user's best.

        Sets ``angles_`` (the candidate kept), ``angle_scores_`` (each candidate's
        :meth:`_validation_score`; empty without a validation user, where the first
        candidate is fit alone) and the kept fit's fitted attributes.
        """
        choices = self.angle_choices() if valid is not None and len(valid) else self.angle_choices()[:1]
        fits = {a: clone(self).set_params(angles=a).fit(train, valid) for a in choices}
        scores = {a: f._validation_score() for a, f in fits.items()} if len(fits) > 1 else {}
        kept = min(choices, key=lambda a: scores.get(a, 0.0))  # ties keep the earlier candidate
        hyper = {*self.get_params(deep=False), *GROUPS}  # the groups are hyperparameters too
        self.__dict__.update({k: v for k, v in vars(fits[kept]).items() if k not in hyper})
        self.angles_, self.angle_scores_ = kept, scores
        return self

    def _validation_score(self) -> float:
        """The validation score of the kept epoch (lower is better), averaged over the members.

        The 1-s MAE (mm) with ``select_s``, the base's where it was kept (epoch 0);
        else the joint validation loss.
        """
        kept = [h.valid_loss0 if h.best_epoch == 0 and h.valid_loss0 is not None
                else h.valid_loss[max(h.best_epoch, 1) - 1] for h in self.histories_]
        return float(np.mean(kept))

    def _model_config(self, train: TrialSet) -> ModelConfig:
        v = self.wiring
        scene_in, scene_backbone = 0, None
        if "scene" in v.encoders and self.scene_input == "keypoints":
            scene_in, scene_backbone = KeypointCNN().out_features, "keypoints"
        elif "scene" in v.encoders:
            from .vision.backbones import OUT_FEATURES

            scene_in = OUT_FEATURES[self.backbone]
            if self.scene_input == "frames":
                scene_backbone = self.backbone
        n_kin = expand_angles(train[0].kinematics[:1], train.kinematic_names, self.angles_).shape[1]
        # every field that is also a parameter of this predictor comes from it (ModelConfig
        # coerces the types); the others from the data and the variant
        params = self.get_params(deep=False)
        given = {f.name: params[f.name] for f in fields(ModelConfig) if f.name in params}
        return ModelConfig(
            n_kin=n_kin, n_targets=len(train.target_names), n_states=len(train.state_names),
            trajectory_inputs=v.trajectory, state_inputs=v.state, state_history=v.history,
            scene_in=scene_in, scene_backbone=scene_backbone,
            trajectory_cumulative=self.trajectory_series == "offsets", **given)

    # ------------------------------------------------------------ predict
    def _inference_models(self) -> list:
        """Float64 copies of the trained models, on ``device``."""
        if getattr(self, "_model64", None) is None:
            self._model64 = [float64_copy(m, self.device) for m in self.models_]
        return self._model64

    def _forecast(self, cv, h: int, task: str) -> dict:
        """Decoder outputs of the causal windows ``cv`` (checked by the base class), ``h`` steps."""
        if h > int(self.horizon):
            raise ValueError(f"this daVinciNet was trained for horizon {self.horizon}; asked for {h} steps")
        if cv.t_obs < int(self.t_obs):
            raise ValueError(f"this daVinciNet observes t_obs = {self.t_obs} steps; the windows have "
                             f"only {cv.t_obs}")
        trials = cv.trials  # cut after the windows' last observed rows: no later row exists
        self.layout_.check(trials, "DaVinciNetPredictor")
        check_finite(trials, "DaVinciNetPredictor")
        self._check_video(trials, "prediction")
        trials = self._with_vision(trials)
        beliefs = None if self.estimator_ is None else self.estimator_.filter_trials(trials)
        tab = RowTable.build(trials, cv.trial_index, cv.t, int(self.t_obs), self.pipeline_.row_arrays(trials, beliefs))
        models = self._inference_models()
        parts = {"trajectory": [], "state": [], "last": []}
        with torch.no_grad():
            bs = int(self.predict_batch_size)
            for s in range(0, len(tab), bs):
                idx = np.arange(s, min(s + bs, len(tab)))
                b = self.pipeline_.batch(tab, idx, h, torch.float64, targets=False, device=self.device)
                outs = [run_model(m, b, h, decoders=(task,)) for m in models]
                parts["last"].append(b["last"])
                for k in ("trajectory", "state"):
                    if k in outs[0]:  # (M, B, h, .): one slice per ensemble member
                        parts[k].append(np.stack([o[k].cpu().numpy() for o in outs]))
        out = {k: np.concatenate(v, axis=0 if k == "last" else 1) for k, v in parts.items() if v}
        if task == TRAJECTORY:
            out["base"] = self.head_.base_offsets(cv, h)
        return out

    def _predict_trajectory(self, windows, horizon: int) -> TrajectoryForecast:
        out = self._forecast(windows, horizon, TRAJECTORY)
        raw = out["trajectory"]  # (M, N, H, r or 2r), M members
        mean, cov = self.head_.mixture(self.head_.member_positions(raw, out["last"], out["base"]), raw)
        return TrajectoryForecast(mean, cov, self.target_names_)

    def _predict_states(self, windows, horizon: int) -> StateForecast:
        logits = self._forecast(windows, horizon, STATE)["state"]  # (M, N, H, K)
        p = np.exp(logits - logits.max(axis=3, keepdims=True))
        return StateForecast((p / p.sum(axis=3, keepdims=True)).mean(axis=0), self.state_names_)
