"""Online inference: one tick of data in, both forecasts out.

:class:`OnlinePredictor` wraps a fitted :class:`~davincinet.predictors.DaVinciNetPredictor`.
Each :meth:`~OnlinePredictor.step` takes the newest row (kinematics, tool-tip
positions, the endoscope frame, system events) and returns the trajectory and state
forecasts made at that tick. What it keeps between ticks:

- the per-row work, done once per tick and kept for the ``t_obs`` rows of the
  current window: scaled kinematics, the frame's scene embedding (backbone
  features or the trained backbone, projected to m), the RoI crop embeddings of
  the two instruments (the tracker itself runs incrementally, with its state);
- the state estimator's streaming state (:class:`OnlineEstimator`: for every
  causal convolution of each modality's TCN, the inputs it still needs; for an
  :class:`~davincinet.recognizer.RNNFilter` estimator, its GRU state) and its
  belief history.

With a ``base`` (the classical forecast the trajectory decoder corrects), the base
filter runs inside the tick on the kept window (:func:`~davincinet.base.base_window_mean`);
with an ensemble, every member reads the tick and the forecasts are averaged as the
batch predictor averages them.

The window encoders are recurrent over the window only (their state starts at zero
at the window's first row, as in training), so at each tick they re-read the
``t_obs`` kept embeddings; that costs a few small LSTM steps, while the expensive
per-frame CNN work is never repeated. The forecasts equal the batch predictor's on
the same rows (a test checks this to 1e-6 in float64).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from sklearn.utils.validation import check_is_fitted

from .fusion import FusionKVE
from .predictors import DaVinciNetPredictor
from .recognizer import RecognizerStream, RNNFilter
from .tcn import TCNStream
from .training import seed_torch, split_seed

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass(frozen=True)
class OnlineForecast:
    """What one tick returns.

    Attributes
    ----------
    t : int
        Row index of the tick (0 = first row since :meth:`OnlinePredictor.reset`).
    trajectory : ndarray, shape (H, r), or None
        Forecast positions (mm), steps 1..H after this row.
    trajectory_cov : ndarray, shape (H, r, r), or None
        Diagonal covariance with the probabilistic head.
    states : ndarray, shape (H, K), or None
        Forecast state distributions.
    belief : ndarray, shape (K,), or None
        The estimator's belief about the current state.
    """

    t: int
    trajectory: np.ndarray | None
    trajectory_cov: np.ndarray | None
    states: np.ndarray | None
    belief: np.ndarray | None


def _frame_backbone(name: str, weights, image_size, seed: int):
    """The backbone ``frame_features`` used for these features (random ones seeded alike)."""
    from .vision import build_backbone

    seed_torch(split_seed(seed, "backbone"))
    return build_backbone(name, weights=weights, image_size=image_size).eval()


def _resize(frame: np.ndarray, size: int) -> torch.Tensor:
    """(H, W, 3) uint8 -> (1, 3, S, S) uint8, resized as the feature cache does."""
    from .vision.features import resize_frame

    return torch.from_numpy(np.ascontiguousarray(resize_frame(frame, size).transpose(2, 0, 1)))[None]


class _BackboneFeatures:
    """Per-frame features of one frame, as :func:`davincinet.vision.frame_features` computes them."""

    def __init__(self, name: str, weights, image_size, seed: int):
        from .vision.features import feature_key

        self.key = feature_key(name, image_size)
        self.size = int(self.key.rsplit("@", 1)[1])
        self.net = _frame_backbone(name, weights, self.size, seed)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = _resize(frame, self.size).float().div_(255.0)
            return self.net(x).float().numpy()[0]


class _LiveFrames:
    """A frame source fed one frame per tick, for the tracker's streaming generator."""

    fps = 30.0

    def __init__(self, frame_size):
        self.frame_size = tuple(frame_size)
        self.n_frames = 2 ** 62
        self.pending = None

    def read_many(self, indices):
        i = 0
        while True:
            frame, self.pending = self.pending, None
            if frame is None:
                raise RuntimeError("online tracker: no frame was given for this tick")
            yield i, frame
            i += 1


class _LiveTrial:
    """The fields :meth:`InstrumentTracker.stream` reads, for frames that arrive one by one."""

    def __init__(self, frame_size, n_targets: int):
        self.trial_id = "online"
        self.video = _LiveFrames(frame_size)
        self.frame_index = range(2 ** 62)
        self.targets = np.zeros((1, n_targets))


class _RoIStream:
    """Incremental instrument tracking and crops (the tracker keeps its state)."""

    def __init__(self, size: int, n_targets: int):
        from .vision import InstrumentTracker

        self.tracker = InstrumentTracker()
        self.size, self.n_targets = int(size), n_targets
        self.gen = None

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        import inspect

        from .vision import roi_crops
        from .vision.roi import crop_around

        if self.gen is None:
            self.live = _LiveTrial(frame.shape[:2], self.n_targets)
            self.gen = self.tracker.stream(self.live)
            fraction = inspect.signature(roi_crops).parameters["crop_fraction"].default
            self.side = max(2, int(round(float(fraction) * min(frame.shape[:2]))))
        self.live.video.pending = frame
        _, _, tip, _, _ = next(self.gen)
        return crop_around(frame, tip, self.side, self.size)  # (2, 3, S, S)


class OnlineEstimator:
    """Fusion-KVE one row at a time: the belief about the current state at each tick.

    Parameters
    ----------
    estimator : FusionKVE
        Fitted.
    dtype : {"float64", "float32"}, default "float64"
    """

    def __init__(self, estimator: FusionKVE, dtype: str = "float64"):
        check_is_fitted(estimator)
        import copy

        self.est = estimator
        self.dtype = DTYPES[dtype]
        self.streams = {m: TCNStream(copy.deepcopy(n).to(self.dtype).eval()) for m, n in estimator.nets_.items()}
        self.vision = None
        if "vision" in estimator.modalities_:
            self.vision = _BackboneFeatures(estimator.backbone, estimator.backbone_weights,
                                            estimator.image_size, estimator.random_state)
        self.reset()

    def reset(self) -> None:
        """Forget every row: the next :meth:`step` is row 0 of a new recording."""
        self.first_targets = None  # positions are relative to the first row of a recording
        for stream in self.streams.values():
            stream.reset()

    def step(self, kinematics, targets, frame=None, events=None, vision_features=None) -> np.ndarray:
        """Belief (K,) at this row, from this and earlier rows.

        Parameters
        ----------
        kinematics : ndarray, shape (l,)
        targets : ndarray, shape (r,)
        frame : ndarray, shape (H, W, 3) uint8, optional
            Needed for the vision modality (unless ``vision_features`` is given).
        events : ndarray, shape (e,), optional
            Needed for the events modality.
        vision_features : ndarray, shape (F,), optional
            This frame's backbone features (unscaled, as ``frame_features`` stores
            them), when the caller computed them already; then ``frame`` is not read.

        Returns
        -------
        ndarray, shape (K,)
            The fused belief ``sum_m w_m p_m`` over the estimator's modalities.
        """
        est = self.est
        row = {}
        for m in est.modalities_:
            if m == "kinematics":
                pos = np.asarray(targets, np.float64)
                if self.first_targets is None:
                    self.first_targets = pos
                x = est.kinematic_inputs(np.asarray(kinematics, np.float64)[None], est.layout_.kinematic_names,
                                         pos[None], self.first_targets)[0]
            elif m == "vision":
                if vision_features is None:
                    if frame is None:
                        raise ValueError("OnlineEstimator: the vision modality needs this tick's frame")
                    vision_features = self.vision(frame)
                x = np.asarray(vision_features, np.float64)
            else:
                if events is None:
                    raise ValueError("OnlineEstimator: the events modality needs this tick's events")
                x = np.asarray(events, np.float64)
            scaler = est.scalers_.get(m)
            row[m] = x if scaler is None else scaler(x[None])[0]
        probs = []
        with torch.no_grad():
            for m in est.modalities_:
                logits = self.streams[m].step(torch.as_tensor(row[m], dtype=self.dtype))
                probs.append(torch.softmax(logits, dim=0).double().numpy())
        return np.tensordot(est.weights_, np.stack(probs), axes=1)


class _OnlineRecognizer:
    """An :class:`~davincinet.recognizer.RNNFilter` estimator in :class:`OnlineEstimator`'s place.

    One GRU step per tick (:class:`~davincinet.recognizer.RecognizerStream`); it reads
    no frame and no event.
    """

    vision = None

    def __init__(self, estimator: RNNFilter, dtype: str = "float64"):
        self.stream = RecognizerStream(estimator, dtype)

    def reset(self) -> None:
        """Forget every row: the next :meth:`step` is row 0 of a new recording."""
        self.stream.reset()

    def step(self, kinematics, targets, frame=None, events=None, vision_features=None) -> np.ndarray:
        """Belief (K,) at this row, from this and earlier rows."""
        return self.stream.step(kinematics, targets)[0]


def online_estimator(estimator, dtype: str = "float64"):
    """The streaming form of a fitted state estimator: :class:`OnlineEstimator` or a recogniser's stream.

    Parameters
    ----------
    estimator : FusionKVE or RNNFilter
        Fitted.
    dtype : {"float64", "float32"}, default "float64"

    Raises
    ------
    TypeError
        An estimator of another kind (it has no streaming form).
    """
    if isinstance(estimator, RNNFilter):
        return _OnlineRecognizer(estimator, dtype)
    if isinstance(estimator, FusionKVE):
        return OnlineEstimator(estimator, dtype)
    raise TypeError(f"OnlinePredictor streams a FusionKVE or RNNFilter estimator, not {type(estimator).__name__}")


class OnlinePredictor:
    """Streaming daVinciNet: :meth:`step` per tick, forecasts once ``t_obs`` rows are in.

    Parameters
    ----------
    predictor : DaVinciNetPredictor
        Fitted.
    horizon : int, optional
        Steps to forecast (the predictor's training horizon by default).
    dtype : {"float64", "float32"}, default "float64"
        float64 reproduces the batch predictor; float32 is faster.

    Examples
    --------
    >>> online = OnlinePredictor(pred)                     # doctest: +SKIP
    >>> for t in range(len(trial)):                        # doctest: +SKIP
    ...     fc = online.step(trial.kinematics[t], trial.targets[t], frame=..., events=...)
    """

    def __init__(self, predictor: DaVinciNetPredictor, horizon: int | None = None, dtype: str = "float64"):
        check_is_fitted(predictor)
        import copy

        if dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {tuple(DTYPES)}, got {dtype!r}")
        self.p = predictor
        self.horizon = int(predictor.horizon if horizon is None else horizon)
        if not 1 <= self.horizon <= int(predictor.horizon):
            raise ValueError(f"horizon must be in 1..{predictor.horizon}, got {horizon}")
        self.dtype = DTYPES[dtype]
        enc = predictor.pipeline_.encoders
        if "scene" in enc and predictor.scene_input == "noise":
            raise ValueError("OnlinePredictor: scene_input='noise' is the random-features control of an "
                             "evaluation, not a model to stream; fit with scene_input='features'")
        self.models = [copy.deepcopy(m).to(self.dtype).eval() for m in predictor.models_]
        self.model = self.models[0]
        self.T = int(predictor.t_obs)
        self.scene = None
        if "scene" in enc and predictor.scene_input == "features":
            self.scene = _BackboneFeatures(predictor.backbone, predictor.backbone_weights,
                                           predictor.image_size, predictor.random_state)
        elif "scene" in enc:
            self.scene_size = int(predictor.pipeline_.scene_key.split("@")[1])
        self.uses_scene, self.uses_roi = "scene" in enc, "roi" in enc
        self.estimator = None if predictor.estimator_ is None else online_estimator(predictor.estimator_, dtype)
        self.reset()

    @property
    def needs_frames(self) -> bool:
        """Whether :meth:`step` needs every tick's frame (scene or RoI encoder, or a vision estimator)."""
        return self.uses_scene or self.uses_roi or (
            self.estimator is not None and self.estimator.vision is not None)

    def reset(self) -> None:
        """Forget everything: the next tick is row 0 of a new recording."""
        T = self.T
        self.t = -1
        self.kin, self.pos = deque(maxlen=T), deque(maxlen=T)
        M = len(self.models)  # each ensemble member embeds the frames its own way
        self.scene_emb = [deque(maxlen=T) for _ in range(M)]
        self.roi_emb = [deque(maxlen=T) for _ in range(M)]
        self.beliefs = deque(maxlen=T)
        self.roi = _RoIStream(self.p.roi_size, len(self.p.target_names_)) if self.uses_roi else None
        if self.estimator is not None:
            self.estimator.reset()

    def _check_row(self, name, x, n):
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (n,) or not np.isfinite(x).all():
            raise ValueError(f"OnlinePredictor: {name} must be {n} finite values, got shape {x.shape}")
        return x

    def step(self, kinematics, targets, frame=None, events=None) -> OnlineForecast:
        """Take one row and forecast from the window that ends at it.

        Parameters
        ----------
        kinematics : ndarray, shape (l,)
            The input series of this row (as in ``Trial.kinematics``).
        targets : ndarray, shape (r,)
            The tool-tip positions of this row (mm).
        frame : ndarray, shape (H, W, 3) uint8 RGB, optional
            This row's endoscope frame (needed by variants that use vision).
        events : ndarray, shape (e,), optional
            This row's system events (needed when the estimator uses them).

        Returns
        -------
        OnlineForecast
            ``trajectory`` / ``states`` are None until ``t_obs`` rows have been seen.
        """
        p, lay = self.p, self.p.layout_
        kin = self._check_row("kinematics", kinematics, len(lay.kinematic_names))
        pos = self._check_row("targets", targets, len(lay.target_names))
        if self.needs_frames and frame is None:
            raise ValueError(f"OnlinePredictor: variant {p.variant!r} needs the frame of every tick")
        self.t += 1
        dt = self.dtype
        # rows are kept in float32, as the batch predictor's row tables keep them
        self.kin.append(p.pipeline_.scale_kinematics(kin[None])[0].astype(np.float32))
        self.pos.append(pos)
        feats = None
        with torch.no_grad():
            if self.uses_scene:
                if self.scene is not None:
                    feats = self.scene(frame)
                    x = torch.as_tensor(p.pipeline_.scene_scaler(feats[None]).astype(np.float32), dtype=dt)
                else:
                    x = _resize(frame, self.scene_size)
                for m, kept in zip(self.models, self.scene_emb):
                    kept.append(m.embed_scene(x)[0])
            if self.uses_roi:
                crops = torch.from_numpy(self.roi(frame))[None]
                for m, kept in zip(self.models, self.roi_emb):
                    kept.append(m.embed_roi(crops)[0])
        belief = None
        if self.estimator is not None:
            est_feats = feats if (self.scene is not None and self.estimator.vision is not None
                                  and self.scene.key == self.estimator.vision.key) else None
            belief = self.estimator.step(kin, pos, frame, events, vision_features=est_feats)
            self.beliefs.append(belief.astype(np.float32))
        if len(self.kin) < self.T:
            return OnlineForecast(self.t, None, None, None, belief)
        return self._forecast(belief)

    def _forecast(self, belief) -> OnlineForecast:
        p, dt, h = self.p, self.dtype, self.horizon
        pos = np.stack(self.pos)
        last = pos[-1]
        batch = {"kin": torch.as_tensor(np.stack(self.kin), dtype=dt)[None],
                 "target_hist": torch.as_tensor(p.pipeline_.target_history(pos[None])[0], dtype=dt)[None]}
        if self.beliefs:
            batch["state_hist"] = torch.as_tensor(np.stack(self.beliefs), dtype=dt)[None]
        outs = []
        with torch.no_grad():
            for k, m in enumerate(self.models):
                if self.uses_scene:
                    batch["scene_emb"] = torch.stack(list(self.scene_emb[k]))[None]
                if self.uses_roi:
                    batch["roi_emb"] = torch.stack(list(self.roi_emb[k]))[None]
                outs.append(m(batch, h, compiled=True))
        traj = cov = states = None
        if "trajectory" in outs[0]:
            raw = np.stack([o["trajectory"][0].double().numpy() for o in outs])  # (M, h, r or 2r)
            head = p.head_
            # the base filter runs in the tick, on the kept window
            base = None if head.base_model is None else head.window_base_offsets(pos[None], h)
            traj, cov = head.mixture(head.member_positions(raw[:, None], last[None], base)[:, 0], raw)
        if "state" in outs[0]:
            states = np.mean([torch.softmax(o["state"][0].double(), dim=1).numpy() for o in outs], axis=0)
        return OnlineForecast(self.t, traj, cov, states, belief)

    def run(self, trial) -> list:
        """Stream every row of a trial (frames decoded in order); the forecast of each tick."""
        frames = trial.video.read_many(trial.frame_index) if self.needs_frames else None
        out = []
        for t in range(len(trial)):
            frame = next(frames)[1] if frames is not None else None
            ev = None if trial.events is None else trial.events[t]
            out.append(self.step(trial.kinematics[t], trial.targets[t], frame, ev))
        return out
