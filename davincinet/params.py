"""The hyperparameter groups of :class:`~davincinet.predictors.DaVinciNetPredictor`.

Each group is a small scikit-learn style parameter object (hyperparameters in
``__init__``, ``get_params`` / ``set_params``, :func:`sklearn.base.clone`):

- :class:`ArchitectureParams`: the model's sizes, its inputs and its wiring;
- :class:`TrainingParams`: the loss, the optimiser, the epoch and scale selection,
  the training windows and the ensemble;
- :class:`AugmentationParams`: the random changes made to the training windows.

A predictor takes a group whole (``training=TrainingParams(epochs=5)``) or its
parameters one by one under their own names (``epochs=5``): :data:`ALIASES` maps
each such flat name to its group, and :func:`route_aliases` sorts flat keywords
into groups.
"""

from __future__ import annotations

from sklearn.base import BaseEstimator

from .model import ModelConfig as _MC  # the model's fields: the defaults of the parameters of the same names


class ParamGroup(BaseEstimator):
    """Base of the hyperparameter groups: the parameters are its ``__init__`` arguments."""

    @classmethod
    def names(cls) -> tuple:
        """The group's parameter names, sorted (as ``get_params`` lists them)."""
        return tuple(cls._get_param_names())

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and self.get_params(deep=False) == other.get_params(deep=False)

    __hash__ = None  # mutable through set_params


class ArchitectureParams(ParamGroup):
    """The model's sizes, inputs and wiring.

    Parameters
    ----------
    kin_hidden, scene_hidden, roi_hidden, decoder_hidden : int
        n_kin = 32, n_scene = 32, n_RoI = 32 (per instrument), n' = 96. These and
        ``scene_dim``, ``roi_features``, ``roi_size``, ``roi_channels``,
        ``probabilistic``, ``dropout``, ``vision_dropout``, ``state_residual``,
        ``history_input`` and ``history_hidden`` are the
        :class:`~davincinet.model.ModelConfig` fields of the same names, with its
        defaults.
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
        of its features (:func:`~davincinet.predictors.noise_features`: fixed per
        trial and row, no video read), which says what the scene encoder gains from
        the frames' content. Not streamed by :class:`~davincinet.online.OnlinePredictor`.
    probabilistic : bool, default False
        A mean and variance head (Gaussian NLL); forecasts then carry a diagonal
        covariance.
    dropout : float, default 0.0
        Dropout on the feature tensor Q while training.
    vision_dropout : float, default 0.0
        Dropout on the per-frame scene and RoI embeddings while training.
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
    """

    def __init__(self, kin_hidden: int = _MC.kin_hidden, scene_hidden: int = _MC.scene_hidden,
                 roi_hidden: int = _MC.roi_hidden, decoder_hidden: int = _MC.decoder_hidden,
                 scene_dim: int = _MC.scene_dim, roi_features: int = _MC.roi_features,
                 roi_size: int = _MC.roi_size, roi_channels: tuple = _MC.roi_channels,
                 backbone: str = "small-cnn", image_size: int | None = None, backbone_weights=None,
                 scene_input: str = "features", probabilistic: bool = _MC.probabilistic,
                 dropout: float = _MC.dropout, vision_dropout: float = _MC.vision_dropout,
                 state_residual: bool = _MC.state_residual, history_input: str = _MC.history_input,
                 history_hidden: int = _MC.history_hidden, trajectory_series: str = "offsets",
                 angles: str = "sincos", base=None):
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
        self.state_residual = state_residual
        self.history_input = history_input
        self.history_hidden = history_hidden
        self.trajectory_series = trajectory_series
        self.angles = angles
        self.base = base


class TrainingParams(ParamGroup):
    """The loss, the optimiser, the selection of the epoch and of the correction's scale, the ensemble.

    Parameters
    ----------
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
    select_s : float, optional
        Select the epoch on the validation user's mean absolute error at this
        horizon (s) instead of the joint loss; with a ``base``, the untrained model
        (the base forecast) is a candidate too. Only for variants with a trajectory
        decoder (the others select on the loss).
    ensemble : int, default 1
        Train this many models (the first with the predictor's ``random_state``, the
        others with seeds drawn from it) on the same inputs; the forecast is their
        mean, with the probabilistic head the covariance the mixture's (members'
        variances plus the spread of their means), the state probabilities their
        mean.
    shrink : bool or "per-step", default False
        With ``select_s``: also choose, on the validation user, the factor (one of
        :data:`~davincinet.predictors.SHRINK_GRID`) by which the decoder's correction
        is multiplied: 0 is the base (or ``hold``), 1 the model as trained. True: one
        factor, chosen with the epoch at the ``select_s`` horizon, for every step;
        ``"per-step"``: the epoch chosen so, then a factor per horizon step (a step
        where the correction does not help on the validation user keeps the base
        forecast).
    epochs, batch_size, lr, weight_decay, patience : int, int, float, float, int
        Adam with early stopping on the validation user's joint loss (defaults 30,
        64, 1e-3, 0, 5).
    train_stride, valid_stride : int
        Rows between consecutive training / validation windows (defaults 1, 2).
    batch_chunk : int, default 1
        Build each training batch from runs of this many consecutive windows
        (which share frames, so a backbone trained end to end embeds fewer of them);
        1 draws windows independently.
    estimator_crossfit : int, default 2
        Groups of training users for the out-of-fold beliefs the state decoder
        trains on (0 or 1: in-sample beliefs).
    """

    def __init__(self, state_weight: float = 1.0, trajectory_norm: str = "l2", step_weighting: str = "balanced",
                 select_s: float | None = None, ensemble: int = 1, shrink: bool = False, epochs: int = 30,
                 batch_size: int = 64, lr: float = 1e-3, weight_decay: float = 0.0, patience: int = 5,
                 train_stride: int = 1, valid_stride: int = 2, batch_chunk: int = 1, estimator_crossfit: int = 2):
        self.state_weight = state_weight
        self.trajectory_norm = trajectory_norm
        self.step_weighting = step_weighting
        self.select_s = select_s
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
        self.estimator_crossfit = estimator_crossfit


class AugmentationParams(ParamGroup):
    """Random changes of the training windows (validation and prediction read the data as it is).

    Parameters
    ----------
    input_noise : float, default 0.0
        Standard deviation of Gaussian noise added to the scaled kinematic inputs.
    history_noise : float in [0, 1], default 0.0
        Each training window's beliefs become ``(1 - a) b_t + a u``, with ``a`` drawn
        uniformly in [0, history_noise] and ``u`` a random distribution
        (Dirichlet(1, ..., 1)), both once per window, so the state decoder learns
        from beliefs that are off as a held-out user's can be
        (:func:`~davincinet.augment.mix_beliefs`); the draws come from their own
        stream of ``random_state``.
    rotate_deg : float, default 0.0
        Turn each training window by a random rotation of up to this many degrees
        (:mod:`davincinet.augment`: positions, velocities and Euler orientations
        alike).
    time_jitter : float, default 0.0
        Resample each training window at a pace drawn uniformly in
        [1 - time_jitter, 1 + time_jitter] (the same motion a little slower or
        faster; :meth:`~davincinet.inputs.RowTable.warped_rows`): positions,
        kinematics and beliefs interpolated between rows, velocities multiplied by
        the pace, labels and frames from the nearest row, and the base forecast made
        again on the resampled window (so the base must be ``hold`` or a window-mode
        Kalman filter).
    """

    def __init__(self, input_noise: float = 0.0, history_noise: float = 0.0, rotate_deg: float = 0.0,
                 time_jitter: float = 0.0):
        self.input_noise = input_noise
        self.history_noise = history_noise
        self.rotate_deg = rotate_deg
        self.time_jitter = time_jitter


GROUPS = {"architecture": ArchitectureParams, "training": TrainingParams, "augmentation": AugmentationParams}
"""The predictor's parameter name of each group, and the group's class."""

ALIASES = {name: group for group, cls in GROUPS.items() for name in cls.names()}
"""Each flat parameter name (``epochs``, ``kin_hidden``, ...) and the group that holds it."""


def route_aliases(owner: str, groups: dict, aliases: dict) -> dict:
    """The groups of a predictor from its group arguments and its flat keywords.

    Parameters
    ----------
    owner : str
        The class whose ``__init__`` is called (named in the errors).
    groups : dict of str to ParamGroup or None
        The group arguments as given, keyed by :data:`GROUPS` name; None: the defaults.
    aliases : dict of str to object
        Flat keywords, each a name in :data:`ALIASES`.

    Returns
    -------
    dict of str to ParamGroup
        Every group of :data:`GROUPS`: the one given (the same object, unchanged)
        or one made from the defaults and the flat keywords.

    Raises
    ------
    TypeError
        A keyword that is no parameter (the message Python gives), a group of the
        wrong class, or a flat keyword given with its group.
    """
    unknown = [k for k in aliases if k not in ALIASES]
    if unknown:
        raise TypeError(f"{owner}.__init__() got an unexpected keyword argument {unknown[0]!r}")
    out = {}
    for name, cls in GROUPS.items():
        given, flat = groups.get(name), {k: v for k, v in aliases.items() if ALIASES[k] == name}
        if given is None:
            out[name] = cls(**flat)
            continue
        if not isinstance(given, cls):
            raise TypeError(f"{owner}: {name} must be a {cls.__name__}, got {type(given).__name__}")
        if flat:
            raise TypeError(f"{owner}: {sorted(flat)} given both as keywords and in {name}=; give each once")
        out[name] = given
    return out


def _alias(group: str, name: str) -> property:
    """The flat attribute ``name``: reads and writes the parameter of the same name of ``group``."""
    def get(self):
        return getattr(getattr(self, group), name)

    def set(self, value):
        setattr(getattr(self, group), name, value)
    get.__doc__ = f"``{group}.{name}`` (:class:`{GROUPS[group].__name__}`)."
    return property(get, set)


class GroupedParams:
    """Mixin of an estimator whose ``__init__`` takes the :data:`GROUPS` and their flat :data:`ALIASES`.

    The estimator's ``__init__`` stores each group (:func:`route_aliases`) under its
    name and its other parameters as usual. The mixin gives it the scikit-learn
    contract on the flat names: every alias is an attribute that reads and writes its
    group, ``get_params(deep=False)`` returns the ungrouped parameters and the aliases
    (so :func:`sklearn.base.clone` rebuilds it from flat keywords),
    ``get_params(deep=True)`` adds each group and ``group__name``, ``set_params``
    takes all of these, ``repr`` shows the parameters that differ from their
    defaults, and a pickle of the flat format (each alias an attribute of its own)
    loads into groups.
    """

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name, group in ALIASES.items():
            setattr(cls, name, _alias(group, name))

    @classmethod
    def _own_params(cls) -> dict:
        """The ungrouped parameters of ``__init__`` and their defaults."""
        import inspect

        return {n: p.default for n, p in inspect.signature(cls.__init__).parameters.items()
                if n != "self" and p.kind != p.VAR_KEYWORD and n not in GROUPS}

    @classmethod
    def _get_param_names(cls) -> list:
        """The flat parameter names, sorted: what ``get_params(deep=False)`` returns."""
        return sorted([*cls._own_params(), *ALIASES])

    def get_params(self, deep: bool = True) -> dict:
        """The hyperparameters by their flat names; with ``deep``, also each group and ``group__name``.

        Parameters
        ----------
        deep : bool, default True
            Also the parameters of nested estimators (``estimator__hidden``) and of
            the groups (``training``, ``training__epochs``).

        Returns
        -------
        dict of str to object
        """
        out = super().get_params(deep=deep)
        if deep:
            for name in GROUPS:
                group = getattr(self, name)
                out[name] = group
                out.update((f"{name}__{k}", v) for k, v in group.get_params(deep=False).items())
        return out

    def __repr__(self, N_CHAR_MAX: int = 700) -> str:
        defaults = {**self._own_params(), **{k: v for g in GROUPS.values() for k, v in g().get_params().items()}}
        changed = [f"{k}={v!r}" for k, v in self.get_params(deep=False).items() if repr(v) != repr(defaults[k])]
        return f"{type(self).__name__}({', '.join(changed)})"

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        for name, cls in GROUPS.items():
            if name not in state:  # the flat format: each parameter was an attribute of its own
                state[name] = cls(**{k: state.pop(k) for k in cls.names() if k in state})
        super().__setstate__(state)
