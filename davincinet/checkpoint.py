"""Checkpoints of fitted daVinciNet predictors and Fusion-KVE estimators.

A checkpoint is one ``torch.save`` file of plain containers and tensors (it loads
with ``weights_only=True``, so opening one runs no code). It holds the
hyperparameters, the model configuration, every state dict (one per ensemble
member), the normalisation (scalers fit on the training users), the fitted base
forecaster (``hold`` or a Kalman filter's tuned parameters), the vocabulary and
the input layout; loading
it gives a predictor whose forecasts equal the saved one's exactly. The fit memory
(``memory``, a cache of this process) is not stored: a loaded predictor has the
default one.

::

    save_checkpoint(pred, "kin.pt")
    pred2 = load_checkpoint("kin.pt", trials=test)   # raises if test's layout differs
"""

from __future__ import annotations

import dataclasses
import os
import tempfile

import numpy as np
import torch

from dvbase.kalman import KalmanPredictor
from dvbase.kalman.models import make_model
from dvbase.reference import HoldPredictor

from .fusion import FusionKVE
from .inputs import InputLayout, Standardizer
from .model import DaVinciNet, ModelConfig
from .predictors import DaVinciNetPredictor
from .tcn import CausalTCN
from .training import FitHistory

FORMAT = "davincinet-checkpoint"
VERSION = 2  # 2: one state dict and history per ensemble member, and the base forecaster
READS = (1, 2)  # versions load_checkpoint reads


class CheckpointError(ValueError):
    """A file that is not a daVinciNet checkpoint, or one this code cannot read."""


def _plain(v):
    """Parameters as containers ``weights_only`` loading accepts (tuples become lists)."""
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if isinstance(v, dict) and all(isinstance(k, str) for k in v):
        return {k: _plain(x) for k, x in v.items()}
    raise TypeError(f"cannot store a parameter of type {type(v).__name__} in a checkpoint")


NOT_STORED = ("memory",)
"""Parameters a checkpoint leaves out (they do not change a fitted model's forecasts)."""


def _params(est, skip=()) -> dict:
    return {k: _plain(v) for k, v in est.get_params(deep=False).items() if k not in skip + NOT_STORED}


def _tuples(params: dict, keys) -> dict:
    return {k: (tuple(v) if k in keys and isinstance(v, list) else v) for k, v in params.items()}


# ---------------------------------------------------------------- Fusion-KVE
def _estimator_state(est: FusionKVE) -> dict:
    return {
        "class": "FusionKVE",
        "params": _params(est),
        "layout": est.layout_.to_dict(),
        "modalities": list(est.modalities_),
        "state_names": list(est.state_names_),
        "scalers": {m: s.to_dict() for m, s in est.scalers_.items()},
        "weights": [float(w) for w in est.weights_],
        "nets": {m: {"n_in": int(net.inp.in_channels), "state_dict": net.state_dict()}
                 for m, net in est.nets_.items()},
        "histories": {m: h.to_dict() for m, h in est.histories_.items()},
        "positions": getattr(est, "positions_", est.positions),  # fits made before the choice: the parameter
        # keys are "relative", True or False: stored as pairs (a dict's keys must be strings)
        "position_scores": [[k, float(v)] for k, v in getattr(est, "position_scores_", {}).items()],
        "angles": getattr(est, "angles_", est.angles),
        "angle_scores": {k: float(v) for k, v in getattr(est, "angle_scores_", {}).items()},
    }


def _restore_estimator(d: dict) -> FusionKVE:
    est = FusionKVE(**_tuples(d["params"], ("modalities", "positions", "angles")))
    est.layout_ = InputLayout.from_dict(d["layout"])
    est.modalities_ = tuple(d["modalities"])
    est.state_names_ = tuple(d["state_names"])
    est.scalers_ = {m: Standardizer.from_dict(s) for m, s in d["scalers"].items()}
    est.weights_ = np.asarray(d["weights"], dtype=np.float64)
    est.nets_ = {}
    K = len(est.state_names_)
    for m, nd in d["nets"].items():
        net = CausalTCN(nd["n_in"], K, est.hidden, est.levels, est.kernel_size, est.dropout)
        net.load_state_dict(nd["state_dict"])
        est.nets_[m] = net.eval()
    est.histories_ = {m: FitHistory(**h) for m, h in d["histories"].items()}
    est.positions_ = d.get("positions", est.position_choices()[0])
    est.position_scores_ = {k: v for k, v in d.get("position_scores") or []}
    est.angles_ = d.get("angles", est.angle_choices()[0])
    est.angle_scores_ = dict(d.get("angle_scores") or {})
    return est


# ---------------------------------------------------------------- base forecasters
def _base_state(b) -> dict | None:
    """The fitted base forecaster of a predictor as plain containers (None: no base)."""
    if b is None:
        return None
    if isinstance(b, HoldPredictor):
        return {"class": "HoldPredictor", "target_names": list(b.target_names_)}
    if isinstance(b, KalmanPredictor):
        return {"class": "KalmanPredictor", "params": _params(b), "target_names": list(b.target_names_),
                "dt": float(b.dt_), "axis_scale": [float(x) for x in b.axis_scale_],
                "cov_scale": float(b.cov_scale_), "model": _plain(dataclasses.asdict(b.model_))}
    raise TypeError(f"cannot store a base forecaster of type {type(b).__name__} (hold and KalmanPredictor can be)")


def _restore_base(d: dict | None):
    if d is None:
        return None
    if d["class"] == "HoldPredictor":
        b = HoldPredictor()
    else:
        b = KalmanPredictor(**d["params"])
        b.dt_, b.cov_scale_ = d["dt"], d["cov_scale"]
        b.axis_scale_ = np.asarray(d["axis_scale"], dtype=np.float64)
        b.model_, b.tuning_ = make_model(b.model, **d["model"]), None
    b.target_names_ = tuple(d["target_names"])
    return b


# ---------------------------------------------------------------- daVinciNet
def _predictor_state(p: DaVinciNetPredictor) -> dict:
    if p.estimator is not None and not isinstance(p.estimator, FusionKVE):
        raise TypeError(f"cannot store an estimator of type {type(p.estimator).__name__}")
    return {
        "class": "DaVinciNetPredictor",
        "params": _params(p, skip=("estimator",)),
        "estimator_param": None if p.estimator is None else _params(p.estimator),
        "layout": p.layout_.to_dict(),
        "state_names": list(p.state_names_),
        "target_names": list(p.target_names_),
        "model_config": {k: _plain(v) for k, v in p.config_.to_dict().items()},
        "model_states": [m.state_dict() for m in p.models_],
        "normalization": {
            "kin": p.kin_scaler_.to_dict(),
            "pos_scale": [float(x) for x in p.pos_scale_],
            "step_scale": [float(x) for x in p.step_scale_],
            "inc_scale": [float(x) for x in p.inc_scale_],
            "scene": None if p.scene_scaler_ is None else p.scene_scaler_.to_dict(),
        },
        "estimator": None if p.estimator_ is None else _estimator_state(p.estimator_),
        "histories": [h.to_dict() for h in getattr(p, "histories_", None) or [p.history_]],
        "base": _base_state(getattr(p, "base_model_", None)),
        "correction_scales": [_plain(a) for a in p.correction_scales_],  # a float, or one per step
        "angles": p.angles_, "angle_scores": dict(getattr(p, "angle_scores_", {})),
        "n_train_windows": int(p.n_train_windows_),
    }


def _restore_predictor(d: dict) -> DaVinciNetPredictor:
    params = _tuples(d["params"], ("angles",))
    if d["estimator_param"] is not None:
        params["estimator"] = FusionKVE(**_tuples(d["estimator_param"], ("modalities",)))
    p = DaVinciNetPredictor(**params)
    p.layout_ = InputLayout.from_dict(d["layout"])
    p.state_names_ = tuple(d["state_names"])
    p.target_names_ = tuple(d["target_names"])
    p.config_ = ModelConfig.from_dict(d["model_config"])
    p.models_ = []
    for state in d.get("model_states") or [d["model_state"]]:  # version 1 held one model
        model = DaVinciNet(p.config_)
        model.load_state_dict(state)
        p.models_.append(model.eval())
    p.model_ = p.models_[0]
    norm = d["normalization"]
    p.estimator_ = None if d["estimator"] is None else _restore_estimator(d["estimator"])
    p.histories_ = [FitHistory(**h) for h in d.get("histories") or [d["history"]]]
    p.history_ = p.histories_[0]
    p.angles_ = d.get("angles", p.angle_choices()[0])
    p.angle_scores_ = dict(d.get("angle_scores") or {})
    p.restore_fitted(  # no rotation: training augmentation only
        Standardizer.from_dict(norm["kin"]), np.asarray(norm["pos_scale"], dtype=np.float64),
        np.asarray(norm["step_scale"], dtype=np.float64), np.asarray(norm["inc_scale"], dtype=np.float64),
        None if norm["scene"] is None else Standardizer.from_dict(norm["scene"]), _restore_base(d.get("base")),
        list(d.get("correction_scales") or [1.0] * len(p.models_)))
    p.n_train_windows_ = d["n_train_windows"]
    return p


# ---------------------------------------------------------------- files
def save_checkpoint(predictor, path) -> str:
    """Write a fitted :class:`DaVinciNetPredictor` or :class:`FusionKVE` to ``path`` (atomically).

    The file is written to a temporary file in the same folder and renamed onto
    ``path``, so a reader never sees a partial checkpoint; missing folders are made.

    Parameters
    ----------
    predictor : DaVinciNetPredictor or FusionKVE
        Fitted.
    path : str or Path

    Returns
    -------
    str
        The path written.

    Raises
    ------
    TypeError
        ``predictor`` is of another class, or a hyperparameter cannot be stored.
    sklearn.exceptions.NotFittedError
        ``predictor`` is not fitted.
    """
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(predictor)
    if isinstance(predictor, DaVinciNetPredictor):
        body = _predictor_state(predictor)
    elif isinstance(predictor, FusionKVE):
        body = _estimator_state(predictor)
    else:
        raise TypeError(f"save_checkpoint takes a DaVinciNetPredictor or FusionKVE, got {type(predictor).__name__}")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".ckpt.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save({"format": FORMAT, "version": VERSION, "body": body}, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load_checkpoint(path, trials=None):
    """A fitted predictor from a checkpoint file.

    Parameters
    ----------
    path : str or Path
    trials : TrialSet, optional
        Data it will be used on: its layout (kinematic, target, state and event
        names, rate) must match the checkpoint's.

    Raises
    ------
    CheckpointError
        Not a daVinciNet checkpoint, or an unknown version.
    ValueError
        ``trials`` has a different input layout (the message names the field).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path!r} does not exist")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a daVinciNet checkpoint")
    if raw.get("version") not in READS:
        raise CheckpointError(f"{path}: checkpoint version {raw.get('version')}, this code reads "
                              f"{', '.join(map(str, READS))}")
    body = raw["body"]
    if body["class"] == "DaVinciNetPredictor":
        pred = _restore_predictor(body)
    elif body["class"] == "FusionKVE":
        pred = _restore_estimator(body)
    else:
        raise CheckpointError(f"{path}: unknown predictor class {body['class']!r}")
    if trials is not None:
        needs_events = isinstance(pred, FusionKVE) and "events" in pred.modalities_
        pred.layout_.check(trials, f"checkpoint {path}", needs_events=needs_events)
    return pred
