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

The model's sizes and wiring options are the fields of
:class:`~davincinet.model.ModelConfig`: the predictor's parameters of the same names
take their defaults from it, and ``fit`` passes them on through
:func:`dataclasses.fields`, so each is written down once.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, fields

import numpy as np
import torch
from sklearn.base import clone

from dvbase.data import TrialSet, make_windows
from dvbase.data.jigsaws import angle_columns
from dvbase.forecast import STATE, TRAJECTORY, JointPredictor, StateForecast, TrajectoryForecast

from .augment import SceneRotation, interpolate_rows, random_rotations, velocity_columns
from .base import (SHARED, TorchPredictor, add_input_noise, base_window_mean, candidates, check_video, float64_copy,
                   make_base)
from .fusion import FusionKVE
from .inputs import (ANGLE_MODES, InputLayout, RowTable, Standardizer, check_finite, concat_rows,
                     displacement_scale, expand_angles, step_scale, trial_offsets)
from .encoders import KeypointCNN
from .model import HISTORY_INPUTS, DaVinciNet, ModelConfig
from .training import (LOGVAR_RANGE, chunked_batches, fit_module, limit_threads, seed_torch, split_seed,
                       state_loss, trajectory_loss)


@dataclass(frozen=True)
class Variant:
    """Wiring of one ablation row (see the module docstring).

    Attributes
    ----------
    trajectory : tuple of str or None
        Encoders the trajectory decoder attends over; None: no trajectory decoder.
    state : tuple of str or None
        Encoders the state decoder attends over (``()``: none); None: no state decoder.
    history : bool
        The state decoder reads the causal estimator's belief history.
    estimator : tuple of str or None
        Modalities of the default :class:`~davincinet.fusion.FusionKVE` estimator
        (``events`` is dropped when the data has none); None: no estimator.
    """

    trajectory: tuple | None
    state: tuple | None
    history: bool
    estimator: tuple | None

    @property
    def tasks(self) -> tuple:
        """The forecasts the row makes: ``"trajectory"`` and/or ``"state"``, one per decoder."""
        return tuple(t for t, d in ((TRAJECTORY, self.trajectory), (STATE, self.state)) if d is not None)

    @property
    def encoders(self) -> set:
        """Encoders any decoder uses (a subset of ``{"scene", "roi", "kin"}``)."""
        return set(self.trajectory or ()) | set(self.state or ())


KVE = ("kinematics", "vision", "events")
VARIANTS = {
    "kin": Variant(("kin",), ("kin",), True, ("kinematics",)),
    "scene": Variant(("scene", "kin"), None, False, None),
    "full": Variant(("scene", "roi", "kin"), ("scene", "roi", "kin"), True, KVE),
    "state-q": Variant(None, ("scene", "roi", "kin"), False, None),
    "state-qh": Variant(None, ("scene", "roi", "kin"), True, KVE),
    "state-est": Variant(None, (), True, KVE),
}
SCENE_INPUTS = ("features", "frames", "keypoints", "noise")
KEYPOINTS_IMAGE_SIZE = 64
SHRINK_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Scales of the decoder's correction that ``shrink`` chooses from on the validation user."""
_MC = ModelConfig  # the model's fields: the defaults of the parameters of the same names


def noise_features(trial, dim: int) -> np.ndarray:
    """Standard normal stand-ins for a trial's frame features: the random-features control.

    Drawn from a generator seeded by the trial's id, so a trial gets the same vectors
    in every fit, whichever users train, and two trials get different ones.

    Parameters
    ----------
    trial : Trial
    dim : int
        The size of the features they stand in for.

    Returns
    -------
    ndarray, shape (len(trial), dim), float32
    """
    rng = np.random.default_rng(zlib.crc32(str(trial.trial_id).encode()))
    return rng.standard_normal((len(trial), int(dim)), dtype=np.float32)


def mix_beliefs(beliefs: torch.Tensor, noise: float, rng: np.random.Generator) -> torch.Tensor:
    """Training beliefs mixed with a random distribution (``history_noise``).

    Parameters
    ----------
    beliefs : Tensor, shape (B, T, K)
        The estimator's beliefs of one training batch.
    noise : float
        Largest mixing weight; ``beliefs`` is returned unchanged when it is not > 0.
    rng : numpy.random.Generator
        Its own stream: one uniform weight and one Dirichlet(1, ..., 1) draw per window.

    Returns
    -------
    Tensor, shape (B, T, K)
        ``(1 - a) b_t + a u`` per window (a in [0, noise], u the same for every row of
        the window), still distributions; dtype and device of ``beliefs``.
    """
    if not noise > 0:
        return beliefs
    B, _, K = beliefs.shape
    a = torch.as_tensor(rng.uniform(0.0, noise, (B, 1, 1)), dtype=beliefs.dtype, device=beliefs.device)
    u = torch.as_tensor(rng.dirichlet(np.ones(K), B)[:, None, :], dtype=beliefs.dtype, device=beliefs.device)
    return (1.0 - a) * beliefs + a * u


def _zero_correction(model: DaVinciNet) -> None:
    """Set the trajectory decoder's output layer to zero: the model then forecasts its base exactly."""
    with torch.no_grad():
        model.trajectory.out.weight.zero_()
        model.trajectory.out.bias.zero_()


class DaVinciNetPredictor(TorchPredictor, JointPredictor):
    """daVinciNet (Qin et al., IROS 2020), one ablation variant.

    ``predict_trajectory`` and ``predict_states`` (:class:`~dvbase.forecast.Predictor`)
    read windows with ``t_obs`` >= this predictor's (the model reads the last
    ``t_obs`` rows) and forecast up to the training ``horizon``: ``mean`` (N, H, r) in
    mm and, with ``probabilistic``, a diagonal ``cov`` (N, H, r, r); ``probs``
    (N, H, K), the softmax of the model's state logits. Besides the protocol's
    checks they raise a ValueError for a longer horizon, shorter windows or data
    whose layout differs from the training data's.

    Parameters
    ----------
    variant : {"kin", "scene", "full", "state-q", "state-qh", "state-est"}, default "full"
    t_obs : int, default 20
        Observed steps per window (the model is built for this length; longer
        windows are cut to their last ``t_obs`` rows).
    horizon : int, default 20
        Steps trained; forecasts up to this many steps.
    kin_hidden, scene_hidden, roi_hidden, decoder_hidden : int
        n_kin = 32, n_scene = 32, n_RoI = 32 (per instrument), n' = 96. These and
        ``scene_dim``, ``roi_features``, ``roi_size``, ``roi_channels``,
        ``probabilistic``, ``dropout``, ``vision_dropout`` and ``state_residual`` are
        the :class:`~davincinet.model.ModelConfig` fields of the same names, with
        its defaults.
    scene_dim : int, default 1024
        m: frame features are projected to this size.
    roi_features, roi_size : int
        100 conv features per crop of ``roi_size`` pixels.
    roi_channels : (int, int), default (16, 32)
        Output channels of the two RoI convolutions.
    backbone : str, default "small-cnn"
        Frame backbone (:func:`davincinet.vision.build_backbone`).
    image_size : int, optional
        Frame side for the backbone (its default when None).
    backbone_weights : str, optional
        Weights file (``vgg16`` needs one).
    scene_input : {"features", "frames", "keypoints", "noise"}, default "features"
        Frozen backbone features (cached); frames through the backbone trained end to
        end with the model; frames through the model's own
        :class:`~davincinet.encoders.KeypointCNN` (spatial soft-argmax), trained end
        to end (``backbone`` then only serves the estimator's vision features); or,
        as a control, standard normal vectors of the backbone's feature size in place
        of its features (:func:`noise_features`: fixed per trial and row, no video
        read), which says what the scene encoder gains from the frames' content.
        Not streamed by :class:`~davincinet.online.OnlinePredictor`.
    probabilistic : bool, default False
        A mean and variance head (Gaussian NLL); forecasts then carry a diagonal
        covariance.
    dropout : float, default 0.0
        Dropout on the feature tensor Q while training.
    vision_dropout : float, default 0.0
        Dropout on the per-frame scene and RoI embeddings while training.
    input_noise : float, default 0.0
        Standard deviation of Gaussian noise added to the scaled kinematic inputs
        while training (augmentation).
    state_weight : float, default 1.0
        Weight of the state cross-entropy in the joint loss (see
        :mod:`davincinet.training`).
    trajectory_norm : {"l2", "l1"}, default "l2"
        The trajectory loss: squared errors (the paper) or absolute errors (the
        benchmark's measure, and robust to the rare fast motions that dominate a
        squared loss). Not used by the probabilistic head (Gaussian NLL).
    step_weighting : {"balanced", "none"}, default "balanced"
        Divide each horizon step's squared error by that step's training spread,
        so that 0.1 s counts as much as 2 s; "none" sums the plain errors.
    state_residual : bool, default True
        State logits = decoder output + log(last estimator belief) (see
        :class:`~davincinet.model.ModelConfig`); False: the decoder output alone.
        Only with ``history_input="target"``.
    history_input : {"target", "encoder", "gated"}, default "target"
        How the state decoder reads the estimator's beliefs over the window (variants
        with a history; see :class:`~davincinet.model.ModelConfig`): as its target
        series (the paper's wiring here, what every preset uses); through an LSTM
        of ``history_hidden`` units whose states join Q (``"encoder"``); or the same
        with a learned sigmoid gate per unit and row, computed from Q and the
        history's states, on the history's part (``"gated"``; needs a variant
        whose state decoder has encoders).
    history_hidden : int, default 16
        Hidden size of that LSTM (``"encoder"`` and ``"gated"``).
    history_noise : float in [0, 1], default 0.0
        Training augmentation of the beliefs the state decoder reads: each training
        window's beliefs become ``(1 - a) b_t + a u``, with ``a`` drawn uniformly
        in [0, history_noise] and ``u`` a random distribution (Dirichlet(1, ..., 1)),
        both once per window, so the decoder learns from beliefs that are off as a
        held-out user's can be. Validation and prediction read the beliefs as they
        are; the draws come from their own stream of ``random_state``.
    trajectory_series : {"offsets", "increments"}, default "offsets"
        The trajectory decoder's target series: the positions relative to the last
        observed one divided by ``pos_scale_``, each decoder output being added to
        the previous forecast (a ``trajectory_cumulative`` decoder,
        :class:`~davincinet.model.ModelConfig`); or each step's change of position
        divided by its training RMS (``inc_scale_``), the decoder forecasting the
        next changes as they are (summed into positions here). Either way the loss
        is on the positions.
    angles : {"sincos", "raw", "drop"} or tuple of them, default "sincos"
        Euler angles as sine and cosine (they wrap at +-pi), as they are, or left out
        (they are in each setup's camera frame, so they may not carry over to a new
        user). A tuple lists candidates: the predictor is fit with each, and the
        one with the best validation score (the score its epoch was chosen on,
        averaged over the ensemble) is kept (``angles_``); without a validation
        user, the first.
    base : str, Predictor or None, default None
        A classical forecast the trajectory decoder corrects (:func:`davincinet.base.make_base`:
        ``"hold"``, ``"kf-singer"``, ... fit on the same training users): the
        forecast is the base's plus the decoder's output, whose last layer starts at
        zero, so the untrained model returns the base forecast exactly. None: the
        decoder forecasts the offsets itself from a random start (the paper).
    select_s : float, optional
        Select the epoch on the validation user's mean absolute error at this
        horizon (s) instead of the joint loss; with a ``base``, the untrained model
        (the base forecast) is a candidate too. Only for variants with a trajectory
        decoder (the others select on the loss).
    rotate_deg : float, default 0.0
        Training augmentation: turn each training window by a random rotation of
        up to this many degrees (:mod:`davincinet.augment`: positions, velocities
        and Euler orientations alike).
    time_jitter : float, default 0.0
        Training augmentation: resample each training window at a pace drawn
        uniformly in [1 - time_jitter, 1 + time_jitter] (the same motion a little
        slower or faster; :meth:`~davincinet.inputs.RowTable.warped_rows`):
        positions, kinematics and beliefs interpolated between rows, velocities
        multiplied by the pace, labels and frames from the nearest row, and the base
        forecast made again on the resampled window (so the base must be ``hold`` or
        a window-mode Kalman filter).
    ensemble : int, default 1
        Train this many models (the first with this ``random_state``, the others
        with seeds drawn from it) on the same inputs; the forecast is their mean,
        with the probabilistic head the covariance the mixture's (members'
        variances plus the spread of their means), the state probabilities their
        mean.
    shrink : bool or "per-step", default False
        With ``select_s``: also choose, on the validation user, the factor (one of
        :data:`SHRINK_GRID`) by which the decoder's correction is multiplied: 0 is
        the base (or ``hold``), 1 the model as trained. True: one factor, chosen with
        the epoch at the ``select_s`` horizon, for every step; ``"per-step"``: the
        epoch chosen so, then a factor per horizon step (a step where the
        correction does not help on the validation user keeps the base forecast).
    epochs, batch_size, lr, weight_decay, patience :
        Adam with early stopping on the validation user's joint loss.
    train_stride, valid_stride : int
        Rows between consecutive training / validation windows.
    batch_chunk : int, default 1
        Build each training batch from runs of this many consecutive windows
        (which share frames, so a backbone trained end to end embeds fewer of them);
        1 draws windows independently.
    estimator : FusionKVE or RNNFilter, optional
        The state estimator's hyperparameters (cloned in ``fit``, where it takes those
        of this predictor's ``random_state``, ``device``, ``backbone``, ``image_size``,
        ``backbone_weights``, ``angles``, ``cache_dir`` and ``memory`` it has); by
        default a FusionKVE with the variant's modalities. Any causal estimator with
        ``filter_trials`` and ``crossfit_beliefs`` works in batch; the online predictor
        streams a FusionKVE or a :class:`~davincinet.recognizer.RNNFilter`.
    estimator_crossfit : int, default 2
        Groups of training users for the out-of-fold beliefs the state decoder
        trains on (0 or 1: in-sample beliefs).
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
    """

    _float64_copies = ("_model64",)  # float64 copies of models_, rebuilt on demand

    def __init__(self, variant: str = "full", t_obs: int = 20, horizon: int = 20,
                 kin_hidden: int = _MC.kin_hidden, scene_hidden: int = _MC.scene_hidden,
                 roi_hidden: int = _MC.roi_hidden, decoder_hidden: int = _MC.decoder_hidden,
                 scene_dim: int = _MC.scene_dim, roi_features: int = _MC.roi_features,
                 roi_size: int = _MC.roi_size, roi_channels: tuple = _MC.roi_channels,
                 backbone: str = "small-cnn",
                 image_size: int | None = None, backbone_weights=None, scene_input: str = "features",
                 probabilistic: bool = _MC.probabilistic, dropout: float = _MC.dropout,
                 vision_dropout: float = _MC.vision_dropout,
                 input_noise: float = 0.0, state_weight: float = 1.0, trajectory_norm: str = "l2",
                 step_weighting: str = "balanced",
                 state_residual: bool = _MC.state_residual, history_input: str = _MC.history_input,
                 history_hidden: int = _MC.history_hidden, history_noise: float = 0.0,
                 trajectory_series: str = "offsets",
                 angles: str = "sincos", base=None, select_s: float | None = None, rotate_deg: float = 0.0,
                 time_jitter: float = 0.0,
                 ensemble: int = 1, shrink: bool = False,
                 epochs: int = 30, batch_size: int = 64, lr: float = 1e-3, weight_decay: float = 0.0,
                 patience: int = 5, train_stride: int = 1, valid_stride: int = 2, batch_chunk: int = 1,
                 estimator=None,
                 estimator_crossfit: int = 2, predict_batch_size: int = 512, cache_dir=None, memory=SHARED,
                 random_state: int = 0, device: str = "cpu", progress: bool = True):
        self.variant = variant
        self.t_obs = t_obs
        self.horizon = horizon
        self.kin_hidden = kin_hidden
        self.scene_hidden = scene_hidden
        self.roi_hidden = roi_hidden
        self.decoder_hidden = decoder_hidden
        self.scene_dim = scene_dim
        self.roi_features = roi_features
        self.roi_size = roi_size
        self.roi_channels = roi_channels
        self.backbone = backbone
        self.image_size = image_size
        self.backbone_weights = backbone_weights
        self.scene_input = scene_input
        self.probabilistic = probabilistic
        self.dropout = dropout
        self.vision_dropout = vision_dropout
        self.input_noise = input_noise
        self.state_weight = state_weight
        self.trajectory_norm = trajectory_norm
        self.step_weighting = step_weighting
        self.state_residual = state_residual
        self.history_input = history_input
        self.history_hidden = history_hidden
        self.history_noise = history_noise
        self.trajectory_series = trajectory_series
        self.angles = angles
        self.base = base
        self.select_s = select_s
        self.rotate_deg = rotate_deg
        self.time_jitter = time_jitter
        self.ensemble = ensemble
        self.shrink = shrink
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.weight_decay = weight_decay
        self.patience = patience
        self.train_stride = train_stride
        self.valid_stride = valid_stride
        self.batch_chunk = batch_chunk
        self.estimator = estimator
        self.estimator_crossfit = estimator_crossfit
        self.predict_batch_size = predict_batch_size
        self.cache_dir = cache_dir
        self.memory = memory
        self.random_state = random_state
        self.device = device
        self.progress = progress

    # ------------------------------------------------------------ wiring
    def _variant(self) -> Variant:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown daVinciNet variant {self.variant!r}; allowed: {', '.join(VARIANTS)}")
        return VARIANTS[self.variant]

    @property
    def tasks(self) -> tuple:
        """The forecasts of this ``variant`` (:attr:`Variant.tasks`).

        A property, unlike the base class attribute, because it depends on the
        ``variant`` hyperparameter.
        """
        return self._variant().tasks

    @property
    def needs_video(self) -> bool:
        """Whether ``fit`` and ``predict`` need the trials' video.

        True when the variant has a RoI encoder, a scene encoder that reads the frames
        (any ``scene_input`` but ``"noise"``), or its state estimator
        (``estimator``, or the default one) reads the ``vision`` modality.
        """
        v = self._variant()
        est = self._estimator_template()
        video = {"roi"} if self.scene_input == "noise" else {"scene", "roi"}
        return bool(v.encoders & video) or (est is not None and "vision" in getattr(est, "modalities", ()))

    def _estimator_template(self):
        v = self._variant()
        if not v.history:
            return None
        if self.estimator is not None:
            return self.estimator
        return FusionKVE(modalities=v.estimator, **self._shared_estimator_params())

    def _angle_choices(self) -> tuple:
        return candidates(self.angles, ANGLE_MODES, "angles")

    @property
    def _angles(self) -> str:
        """The angle coding of the fitted inputs (fits made before the choice existed: ``angles``)."""
        return getattr(self, "angles_", self.angles)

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
        if self.history_input == "gated" and self._variant().history and self._variant().state == ():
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
        self._angle_choices()  # a bad candidate is an error before anything trains
        if self.shrink not in (False, True, "per-step"):
            raise ValueError(f"shrink must be False, True or 'per-step', got {self.shrink!r}")
        if self.select_s is not None and not self.select_s > 0:
            raise ValueError(f"select_s must be None or > 0 seconds, got {self.select_s!r}")
        make_base(self.base)  # an unknown base is an error before anything trains

    # ------------------------------------------------------------ vision inputs
    @property
    def _scene_key(self) -> str:
        from .vision.backbones import DEFAULT_IMAGE_SIZE

        if self.scene_input == "features":
            return self._feature_key
        if self.scene_input == "noise":
            from .vision.backbones import OUT_FEATURES

            return f"noise@{OUT_FEATURES[self.backbone]}"
        if self.scene_input == "keypoints":
            return f"frames@{self.image_size or KEYPOINTS_IMAGE_SIZE}"
        size = self.image_size or DEFAULT_IMAGE_SIZE[self.backbone]
        return f"frames@{size}"

    @property
    def _roi_key(self) -> str:
        return f"roi@{int(self.roi_size)}"

    def _with_vision(self, trials: TrialSet) -> TrialSet:
        """The trials with the scene and RoI inputs this variant reads (cached)."""
        enc = self._variant().encoders
        if "scene" in enc and not all(self._scene_key in t.features for t in trials):
            from .vision import frame_stack

            if self.scene_input == "features":
                trials = self._frame_features(trials)
            elif self.scene_input == "noise":
                key, dim = self._scene_key, int(self._scene_key.split("@")[1])
                trials = trials.map(lambda t: t.replace(features={**t.features, key: noise_features(t, dim)}))
            else:
                trials = frame_stack(trials, image_size=int(self._scene_key.split("@")[1]),
                                     cache_dir=self.cache_dir, progress=self.progress)
        if "roi" in enc and not all(self._roi_key in t.features for t in trials):
            from .vision import roi_crops

            trials = roi_crops(trials, size=int(self.roi_size), cache_dir=self.cache_dir, progress=self.progress)
        return trials

    def _check_video(self, trials: TrialSet, what: str):
        if self.needs_video:
            check_video(trials, f"daVinciNet variant {self.variant!r}", what)

    # ------------------------------------------------------------ row tables
    def _row_arrays(self, trials: TrialSet, beliefs: list | None, raw_kin: bool = False) -> dict:
        """Per-row inputs of ``trials`` (scaled with the fitted scalers); with ``raw_kin``, also
        the kinematics as they are (``kin_raw``, what a rotation turns)."""
        enc = self._variant().encoders
        arrays = {
            "kin": self.kin_scaler_(concat_rows(trials, lambda t: expand_angles(
                t.kinematics, t.kinematic_names, self._angles))).astype(np.float32),
            "pos": concat_rows(trials, lambda t: t.targets).astype(np.float64),
        }
        if raw_kin:
            arrays["kin_raw"] = concat_rows(trials, lambda t: t.kinematics).astype(np.float64)
        if beliefs is not None:
            arrays["beliefs"] = np.concatenate(beliefs).astype(np.float32)
        if "scene" in enc:
            if self.scene_input in ("features", "noise"):
                arrays["scene"] = self.scene_scaler_(concat_rows(
                    trials, lambda t: t.features[self._scene_key])).astype(np.float32)
            else:
                arrays["scene"] = concat_rows(trials, lambda t: t.features[self._scene_key])
        if "roi" in enc:
            arrays["roi"] = concat_rows(trials, lambda t: t.features[self._roi_key])
        return arrays

    def _batch(self, table: RowTable, idx, horizon: int, dtype, targets: bool, speed=None) -> dict:
        """Tensors of windows ``idx`` of ``table`` (and their training targets).

        With ``speed`` (B,), each window is resampled at that pace (``time_jitter``):
        rows are read at fractional positions (:meth:`RowTable.warped_rows`),
        continuous inputs interpolated, labels and frames from the nearest row. The
        batch then also holds the observed positions ``pos`` (B, T, r), mm, and, when
        the table has them, the raw kinematics ``kin_raw`` (B, T, l).
        """
        dev = self.device
        A = table.arrays
        if speed is None:
            obs = table.observed_rows(idx)
            fut = table.future_rows(idx, horizon) if targets else None

            def take(name, rows):
                return A[name][rows]
            near_obs, near_fut = obs, fut
        else:
            obs, fut, speed = table.warped_rows(idx, horizon, speed)
            angle_cols = self._angle_columns()

            def take(name, rows):
                out = interpolate_rows(A[name], rows, angle_cols.get(name, ()))
                vel = self._velocity_index_.get(name)
                if vel:  # a faster pace moves faster: velocities times the pace
                    out[..., vel] = self._scaled_velocity(name, out[..., vel], speed)
                return out
            near_obs, near_fut = np.rint(obs).astype(np.int64), np.rint(fut).astype(np.int64)
        pos = take("pos", obs)
        last = pos[:, -1]
        batch = {
            "kin": torch.as_tensor(take("kin", obs), dtype=dtype, device=dev),
            "target_hist": torch.as_tensor(self._target_history(pos), dtype=dtype, device=dev),
            "last": last,
        }
        if speed is not None:
            batch["pos"] = pos
            if "kin_raw" in A:
                batch["kin_raw"] = take("kin_raw", obs)
        if "beliefs" in A:
            batch["state_hist"] = torch.as_tensor(take("beliefs", obs), dtype=dtype, device=dev)
        for name in ("scene", "roi"):
            if name in A:  # each distinct row once: windows of a batch overlap
                uniq, inv = np.unique(near_obs, return_inverse=True)
                rows = torch.as_tensor(np.asarray(A[name][uniq]), device=dev)
                batch[f"{name}_rows"] = rows if rows.dtype == torch.uint8 else rows.to(dtype)
                batch[f"{name}_index"] = torch.as_tensor(inv.reshape(near_obs.shape), device=dev)
        if targets:
            batch["y"] = torch.as_tensor((take("pos", fut) - last[:, None]) / self.pos_scale_, dtype=dtype,
                                         device=dev)
            batch["labels"] = torch.as_tensor(table.states[near_fut], device=dev)
        return batch

    def _angle_columns(self) -> dict:
        """Euler-angle columns of the ``kin_raw`` rows and, with ``angles="raw"``, of ``kin``."""
        names = self.layout_.kinematic_names
        ang = angle_columns(names)
        return {"kin_raw": ang, "kin": ang if self._angles == "raw" else ()}

    def _scaled_velocity(self, name: str, v: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Velocity columns ``v`` (B, T, c) of array ``name`` at ``speed`` (B,) times the pace.

        ``kin`` is standardised, ``(x - m) / s``, so its velocities become
        ``speed * x' + (speed - 1) m / s``; ``kin_raw`` is as recorded.
        """
        k = speed[:, None, None]
        if name == "kin_raw":
            return v * k
        cols = self._velocity_index_["kin"]
        m, s = self.kin_scaler_.mean[cols], self.kin_scaler_.std[cols]
        return v * k + (k - 1.0) * (m / s)

    def _target_history(self, pos: np.ndarray) -> np.ndarray:
        """The trajectory decoder's target series from observed positions (B, T, r) in mm."""
        if self.trajectory_series == "offsets":
            return (pos - pos[:, -1:]) / self.pos_scale_
        return np.diff(pos, axis=1, prepend=pos[:, :1]) / self.inc_scale_

    def _offsets(self, raw):
        """Decoder means (B, H, r) as offsets from the last observed position in ``pos_scale_`` units.

        Works on NumPy arrays and tensors alike.
        """
        if self.trajectory_series == "offsets":
            return raw
        ratio = self.inc_scale_ / self.pos_scale_
        if isinstance(raw, torch.Tensor):
            ratio = torch.as_tensor(ratio, dtype=raw.dtype, device=raw.device)
        return raw.cumsum(1) * ratio

    def _mean_offsets(self, raw, base=None, scale: float = 1.0):
        """Forecast offsets from the last observed position (``pos_scale_`` units), shape (B, H, r).

        The decoder's means ``raw`` (B, H, r) as offsets (:meth:`_offsets`) times
        ``scale`` (a member's ``correction_scales_`` entry), plus the base forecast's
        offsets ``base`` (B, H', r), H' >= H, when there is a base.
        """
        off = self._offsets(raw)
        if np.ndim(scale):  # one scale per step (shrink="per-step")
            s = np.asarray(scale, dtype=np.float64)[:off.shape[1]]
            off = off * (torch.as_tensor(s, dtype=off.dtype, device=off.device) if isinstance(off, torch.Tensor)
                         else s)[None, :, None]
        elif scale != 1.0:
            off = off * scale
        return off if base is None else off + base[:, :off.shape[1]]

    def _correction_scales(self) -> list:
        """Each member's correction scale (1.0 for fits made before ``shrink`` existed)."""
        return list(getattr(self, "correction_scales_", None) or [1.0] * len(self._members()))

    def _base_offsets(self, windows, horizon: int) -> np.ndarray | None:
        """The base forecast of ``windows`` as offsets from their last position, shape (N, horizon, r).

        In ``pos_scale_`` units; None without a base.
        """
        if self.base_model_ is None:
            return None
        mean = self.base_model_.predict_trajectory(windows, horizon).mean
        return (mean - np.asarray(windows.targets[:, -1:], dtype=np.float64)) / self.pos_scale_

    def _rotate(self, batch: dict, table: RowTable, idx, rng: np.random.Generator) -> None:
        """Turn each training window of ``batch`` by a random rotation (:mod:`davincinet.augment`), in place."""
        R = random_rotations(len(idx), float(self.rotate_deg), rng)
        raw = batch.pop("kin_raw", None)  # resampled rows, with time jitter
        if raw is None:
            raw = table.arrays["kin_raw"][table.observed_rows(idx)]
        raw = self.rotation_.kinematics(raw, R)
        B, T = raw.shape[:2]
        names = self.layout_.kinematic_names
        kin = self.kin_scaler_(expand_angles(raw.reshape(B * T, -1), names, self._angles)).reshape(B, T, -1)
        hist_scale = self.pos_scale_ if self.trajectory_series == "offsets" else self.inc_scale_
        for key, scale in (("kin", None), ("target_hist", hist_scale), ("y", self.pos_scale_),
                           ("base", self.pos_scale_)):
            if key not in batch:
                continue
            x = batch[key]
            new = kin if scale is None else self.rotation_.targets(x.cpu().numpy() * scale, R) / scale
            batch[key] = torch.as_tensor(new, dtype=x.dtype, device=x.device)

    @staticmethod
    def _run(model: DaVinciNet, batch: dict, horizon: int, decoders=("trajectory", "state")) -> dict:
        """Embed each distinct frame / crop once, then the forward pass."""
        inputs = dict(batch)
        if "scene_rows" in batch:
            inputs["scene_emb"] = model.embed_scene(batch["scene_rows"])[batch["scene_index"]]
        if "roi_rows" in batch:
            inputs["roi_emb"] = model.embed_roi(batch["roi_rows"])[batch["roi_index"]]
        return model(inputs, horizon, decoders)

    def _loss(self, out: dict, batch: dict) -> torch.Tensor:
        loss = 0.0
        if "trajectory" in out:
            w = None
            if self.step_weighting == "balanced":
                w = torch.as_tensor(self.step_scale_ ** -2.0, dtype=out["trajectory"].dtype,
                                    device=out["trajectory"].device)
            raw = out["trajectory"]
            r = batch["y"].shape[2]
            pred = torch.cat([self._mean_offsets(raw[..., :r], batch.get("base")), raw[..., r:]], dim=2)
            loss = loss + trajectory_loss(pred, batch["y"], self.probabilistic, w, self.trajectory_norm)
        if "state" in out:
            loss = loss + self.state_weight * state_loss(out["state"], batch["labels"])
        return loss

    # ------------------------------------------------------------ fit
    def fit(self, train: TrialSet, valid: TrialSet | None = None) -> "DaVinciNetPredictor":
        """Train on ``train`` (early stopping on ``valid`` when given).

        Fits, in order: the state estimator (when the variant reads its history) and
        its cross-fitted beliefs on ``train``; the scalers (kinematics, scene
        features) and the position scales ``pos_scale_``, ``step_scale_`` and
        ``inc_scale_`` on ``train``; then the model, with Adam and early stopping on
        ``valid``'s joint loss.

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
        v = self._variant()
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

        # the causal state estimator: its beliefs are the state decoder's history
        train_beliefs = valid_beliefs = None
        self.estimator_ = None
        tmpl = self._estimator_template()
        if tmpl is not None:
            # what the estimator takes of this predictor's settings (a FusionKVE all of them;
            # another StateEstimator, such as an RNNFilter, those it has)
            shared = {"random_state": self.random_state, "device": self.device, **self._shared_estimator_params()}
            has = tmpl.get_params(deep=False)
            est = clone(tmpl).set_params(**{k: v for k, v in shared.items() if k in has})
            est.fit(train, valid)
            self.estimator_ = est
            train_beliefs = est.crossfit_beliefs(train, valid, int(self.estimator_crossfit))
            valid_beliefs = None if valid is None else est.filter_trials(valid)

        # normalisation, fit on the training users only
        self.kin_scaler_ = Standardizer.fit(concat_rows(train, lambda t: expand_angles(
            t.kinematics, t.kinematic_names, self._angles)))
        pos = concat_rows(train, lambda t: t.targets)
        lengths = np.array([len(t) for t in train])
        self.pos_scale_ = displacement_scale(pos, trial_offsets(train), lengths, int(self.horizon))
        self.step_scale_ = step_scale(pos, trial_offsets(train), lengths, int(self.horizon), self.pos_scale_)
        self.inc_scale_ = displacement_scale(pos, trial_offsets(train), lengths, 1)
        self.scene_scaler_ = None
        if "scene" in v.encoders and self.scene_input in ("features", "noise"):
            self.scene_scaler_ = Standardizer.fit(concat_rows(train, lambda t: t.features[self._scene_key]))

        # the classical forecast the decoder corrects, fit on the same users
        self.base_model_ = None
        if self.base is not None and v.trajectory is not None:
            self.base_model_ = make_base(self.base).fit(train, valid)
        self.rotation_ = None
        if self.rotate_deg > 0:
            self.rotation_ = SceneRotation(train.kinematic_names, train.target_names)
        if self.time_jitter > 0 and self.base_model_ is not None:
            base_window_mean(self.base_model_, train[0].targets[None, :2], 1)  # a clear error for another base
        names = list(train.kinematic_names)
        angle = set(angle_columns(names))
        kept = names if self._angles == "raw" else [n for i, n in enumerate(names) if i not in angle]
        self._velocity_index_ = {"kin": velocity_columns(kept), "kin_raw": velocity_columns(names)}

        def table(trials, beliefs, stride, augment):
            w = make_windows(trials, t_obs=self.t_obs, horizon=self.horizon, stride=stride)
            if len(w) == 0:
                raise ValueError(f"{trials.name}: no trial is long enough for windows of t_obs = {self.t_obs} "
                                 f"plus horizon = {self.horizon}")
            arrays = self._row_arrays(trials, beliefs, raw_kin=augment)
            base = self._base_offsets(w, int(self.horizon))
            tab = RowTable.build(trials, w.trial_index, w.t, self.t_obs, arrays)
            return tab, None if base is None else base.astype(np.float32)

        train_tab, train_base = table(train, train_beliefs, int(self.train_stride), self.rotation_ is not None)
        valid_tab = valid_base = None
        if valid is not None:
            valid_tab, valid_base = table(valid, valid_beliefs, int(self.valid_stride), False)

        self.config_ = self._model_config(train)
        self.models_, self.histories_, self.correction_scales_ = [], [], []
        for k in range(int(self.ensemble)):
            model, hist, scale = self._train_model(k, train_tab, train_base, valid_tab, valid_base, train.rate_hz)
            self.models_.append(model)
            self.histories_.append(hist)
            self.correction_scales_.append(scale)
        self.model_, self.history_ = self.models_[0], self.histories_[0]
        self.n_train_windows_ = len(train_tab)
        self._model64 = None
        return self

    def _fit_angle_choice(self, train: TrialSet, valid: TrialSet | None) -> "DaVinciNetPredictor":
        """Fit one predictor per ``angles`` candidate; keep the validation user's best.

        Sets ``angles_`` (the candidate kept), ``angle_scores_`` (each candidate's
        :meth:`_validation_score`; empty without a validation user, where the first
        candidate is fit alone) and the kept fit's fitted attributes.
        """
        choices = self._angle_choices() if valid is not None and len(valid) else self._angle_choices()[:1]
        fits = {a: clone(self).set_params(angles=a).fit(train, valid) for a in choices}
        scores = {a: f._validation_score() for a, f in fits.items()} if len(fits) > 1 else {}
        kept = min(choices, key=lambda a: scores.get(a, 0.0))  # ties keep the earlier candidate
        hyper = self.get_params(deep=False)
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

    def _train_model(self, member: int, train_tab: RowTable, train_base, valid_tab, valid_base, rate_hz: float):
        """Train one model (ensemble member ``member``) on the row tables.

        Returns the model, its FitHistory and the scale of its correction (1 unless
        ``shrink`` chose another on the validation user).

        ``train_base`` / ``valid_base`` (N, H, r): the base forecast's offsets of each
        table window (None without a base). Member 0 draws its initial weights and
        batches from ``random_state`` as a single model does; member k > 0 from
        seeds derived from it and k.
        """
        tag = () if member == 0 else (str(member),)
        seed_torch(split_seed(self.random_state, "model", *tag))
        model = DaVinciNet(self.config_).to(self.device)
        if self.base_model_ is not None:  # the untrained model forecasts the base exactly
            _zero_correction(model)
        H, bs, f32 = int(self.horizon), int(self.batch_size), torch.float32
        noise = float(self.input_noise)
        belief_noise = float(self.history_noise)
        belief_rng = np.random.default_rng(split_seed(self.random_state, "history-noise", *tag))

        def with_base(b, base, idx):
            if base is not None:
                b["base"] = torch.as_tensor(base[idx], device=self.device)
            return b

        jitter = float(self.time_jitter)

        def batches(rng):
            for idx in chunked_batches(len(train_tab), bs, int(self.batch_chunk), rng):
                speed = None if jitter == 0 else rng.uniform(1.0 - jitter, 1.0 + jitter, len(idx))
                b = self._batch(train_tab, idx, H, f32, targets=True, speed=speed)
                if speed is None:
                    with_base(b, train_base, idx)
                elif self.base_model_ is not None:  # the base forecast of the resampled window
                    base = (base_window_mean(self.base_model_, b["pos"], H) - b["last"][:, None]) / self.pos_scale_
                    b["base"] = torch.as_tensor(base, dtype=f32, device=self.device)
                if self.rotation_ is not None:
                    self._rotate(b, train_tab, idx, rng)
                b["kin"] = add_input_noise(b["kin"], noise, rng)
                if "state_hist" in b:
                    b["state_hist"] = mix_beliefs(b["state_hist"], belief_noise, belief_rng)
                yield b

        def loss_fn(batch):
            return self._loss(self._run(model, batch, H), batch)

        def valid_batches():
            for s in range(0, len(valid_tab), 4 * bs):
                idx = np.arange(s, min(s + 4 * bs, len(valid_tab)))
                yield idx, with_base(self._batch(valid_tab, idx, H, f32, targets=True), valid_base, idx)

        select_mae = self.select_s is not None and self.config_.trajectory_inputs is not None
        step = int(np.clip(round(float(self.select_s or 0) * rate_hz), 1, H)) - 1
        pos_scale = torch.as_tensor(self.pos_scale_, dtype=f32, device=self.device)
        valid_fn = None
        if valid_tab is not None and select_mae:
            grid = torch.as_tensor(SHRINK_GRID if self.shrink else (1.0,), dtype=f32, device=self.device)

            def valid_fn():  # mean absolute error at select_s (mm), at the best scale of the correction
                total = self._correction_errors(model, valid_batches, step + 1, grid, pos_scale)[:, step]
                k = int(torch.argmin(total))
                scales.append(float(grid[k]))
                return float(total[k]) / (len(valid_tab) * len(self.target_names_))
        elif valid_tab is not None:
            def valid_fn():
                return sum(float(loss_fn(b)) * len(idx) for idx, b in valid_batches()) / len(valid_tab)

        mae0, scales = None, []
        if valid_fn is not None and select_mae and self.base_model_ is not None:
            model.eval()
            with torch.no_grad():
                mae0 = valid_fn()  # the base forecast's own score: a candidate
            scales.clear()
        hist = fit_module(model, batches=batches, loss_fn=loss_fn, valid_fn=valid_fn,
                          epochs=int(self.epochs), lr=self.lr, weight_decay=self.weight_decay,
                          patience=int(self.patience), seed=split_seed(self.random_state, "batches", *tag),
                          progress=self.progress, desc=f"davincinet-{self.variant}")
        if mae0 is not None and min(hist.valid_loss) >= mae0:
            # no epoch beat the base on the validation user: keep the base forecast (the
            # trajectory output back at zero) and the best epoch's state decoder
            _zero_correction(model)
            hist.best_epoch = 0
        hist.valid_loss0 = mae0
        scale = scales[hist.best_epoch - 1] if scales and hist.best_epoch > 0 else 1.0
        if self.shrink == "per-step" and valid_fn is not None and select_mae and hist.best_epoch > 0:
            scale = self._per_step_scales(model, valid_batches, H, pos_scale)
        return model.cpu().eval(), hist, scale

    def _per_step_scales(self, model, valid_batches, horizon: int, pos_scale) -> list:
        """The scale in :data:`SHRINK_GRID` of the trained model's correction at each step.

        Chosen per horizon step on the validation user's mean absolute error, so a
        step where the correction does not help there keeps the base forecast.

        Returns
        -------
        list of float, length ``horizon``
        """
        grid = torch.as_tensor(SHRINK_GRID, dtype=torch.float32, device=self.device)
        model.eval()
        with torch.no_grad():
            total = self._correction_errors(model, valid_batches, horizon, grid, pos_scale)
        return [float(grid[k]) for k in total.argmin(dim=0)]

    def _correction_errors(self, model, valid_batches, horizon: int, grid, pos_scale) -> torch.Tensor:
        """Summed absolute validation error (mm) of ``base + a * correction`` for every scale a of ``grid``.

        Parameters
        ----------
        model : DaVinciNet
        valid_batches : callable
            Yields ``(idx, batch)`` of the validation windows, with targets (and base).
        horizon : int
            Steps decoded (1 .. horizon are scored).
        grid : Tensor, shape (G,)
        pos_scale : Tensor, shape (r,)

        Returns
        -------
        Tensor, shape (G, horizon)
            Summed over windows and variables.
        """
        total, r = torch.zeros(len(grid), horizon, device=self.device), len(self.target_names_)
        for _, b in valid_batches():
            corr = self._offsets(self._run(model, b, horizon, decoders=("trajectory",))["trajectory"][..., :r])
            base = 0.0 if b.get("base") is None else b["base"][:, :horizon]
            pred = base + grid[:, None, None, None] * corr  # (G, B, horizon, r)
            total += ((pred - b["y"][:, :horizon]).abs() * pos_scale).sum(dim=(1, 3))
        return total

    def _model_config(self, train: TrialSet) -> ModelConfig:
        v = self._variant()
        scene_in, scene_backbone = 0, None
        if "scene" in v.encoders and self.scene_input == "keypoints":
            scene_in, scene_backbone = KeypointCNN().out_features, "keypoints"
        elif "scene" in v.encoders:
            from .vision.backbones import OUT_FEATURES

            scene_in = OUT_FEATURES[self.backbone]
            if self.scene_input == "frames":
                scene_backbone = self.backbone
        n_kin = expand_angles(train[0].kinematics[:1], train.kinematic_names, self._angles).shape[1]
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
    def _members(self) -> list:
        """The trained models: ``models_`` (a fit made before ensembles had only ``model_``)."""
        return list(getattr(self, "models_", None) or [self.model_])

    def _inference_models(self) -> list:
        """Float64 copies of the trained models, on ``device``."""
        if getattr(self, "_model64", None) is None:
            self._model64 = [float64_copy(m, self.device) for m in self._members()]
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
        tab = RowTable.build(trials, cv.trial_index, cv.t, int(self.t_obs), self._row_arrays(trials, beliefs))
        models = self._inference_models()
        parts = {"trajectory": [], "state": [], "last": []}
        with torch.no_grad():
            bs = int(self.predict_batch_size)
            for s in range(0, len(tab), bs):
                idx = np.arange(s, min(s + bs, len(tab)))
                b = self._batch(tab, idx, h, torch.float64, targets=False)
                outs = [self._run(m, b, h, decoders=(task,)) for m in models]
                parts["last"].append(b["last"])
                for k in ("trajectory", "state"):
                    if k in outs[0]:  # (M, B, h, .): one slice per ensemble member
                        parts[k].append(np.stack([o[k].cpu().numpy() for o in outs]))
        out = {k: np.concatenate(v, axis=0 if k == "last" else 1) for k, v in parts.items() if v}
        if task == TRAJECTORY:
            out["base"] = self._base_offsets(cv, h)
        return out

    def _predict_trajectory(self, windows, horizon: int) -> TrajectoryForecast:
        out = self._forecast(windows, horizon, TRAJECTORY)
        r = len(self.target_names_)
        raw, last = out["trajectory"], out["last"]  # raw: (M, N, H, r or 2r), M members
        means = np.stack([last[:, None, :] + self._mean_offsets(m[..., :r], out["base"], a) * self.pos_scale_
                          for m, a in zip(raw, self._correction_scales())])
        mean, cov = self._mixture(means, raw)
        return TrajectoryForecast(mean, cov, self.target_names_)

    def _mixture(self, means: np.ndarray, raw: np.ndarray) -> tuple:
        """The ensemble's forecast from its members' (also what the online tick returns).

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
        var = (np.exp(np.clip(raw[..., r:], *LOGVAR_RANGE)) * self.pos_scale_ ** 2).mean(axis=0) + means.var(axis=0)
        return mean, var[..., :, None] * np.eye(r)

    def _predict_states(self, windows, horizon: int) -> StateForecast:
        logits = self._forecast(windows, horizon, STATE)["state"]  # (M, N, H, K)
        p = np.exp(logits - logits.max(axis=3, keepdims=True))
        return StateForecast((p / p.sum(axis=3, keepdims=True)).mean(axis=0), self.state_names_)
