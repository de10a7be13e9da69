"""daVinciNet's hyperparameter groups, their flat aliases, and fits stored in the flat format."""

import pickle

import numpy as np
import pytest
import torch
from sklearn.base import clone

from benchmarks.cache import cache_key
from benchmarks.methods.davincinet import PAPER, QUICK, RECIPE
from dvbase.checks import default_check_data
from dvbase.data import make_windows
from davincinet.checkpoint import load_checkpoint, save_checkpoint
from davincinet.fusion import FusionKVE
from davincinet.params import ALIASES, GROUPS, ArchitectureParams, AugmentationParams, TrainingParams
from davincinet.predictors import DaVinciNetPredictor

FLAT = ['angles', 'backbone', 'backbone_weights', 'base', 'batch_chunk', 'batch_size', 'cache_dir', 'decoder_hidden',
        'device', 'dropout', 'ensemble', 'epochs', 'estimator', 'estimator_crossfit', 'history_hidden',
        'history_input', 'history_noise', 'horizon', 'image_size', 'input_noise', 'kin_hidden', 'lr', 'memory',
        'patience', 'predict_batch_size', 'probabilistic', 'progress', 'random_state', 'roi_channels',
        'roi_features', 'roi_hidden', 'roi_size', 'rotate_deg', 'scene_dim', 'scene_hidden', 'scene_input',
        'select_s', 'shrink', 'state_residual', 'state_weight', 'step_weighting', 't_obs', 'time_jitter',
        'train_stride', 'trajectory_norm', 'trajectory_series', 'valid_stride', 'variant', 'vision_dropout',
        'weight_decay']
"""``get_params(deep=False)`` of the predictor before the groups existed."""

TINY = dict(variant="kin", kin_hidden=8, decoder_hidden=12, epochs=2, batch_size=32, t_obs=10, horizon=5,
            train_stride=3, valid_stride=3, estimator_crossfit=0, progress=False)


@pytest.fixture(scope="module")
def data():
    d = default_check_data(0)
    u = d.users()
    return d.select(users=u[:-2]), d.select(users=u[-2]), d.select(users=u[-1])


@pytest.fixture(scope="module")
def fitted(data):
    train, valid, _ = data
    est = FusionKVE(modalities=("kinematics",), epochs=2, hidden=8, levels=2)
    return DaVinciNetPredictor(estimator=est, base="kf-singer", select_s=0.3, shrink="per-step", ensemble=2,
                               **TINY).fit(train, valid)


def _forecasts(pred, windows):
    fc = pred.predict_trajectory(windows, 5)
    return [fc.mean, pred.predict_states(windows, 5).probs]


def test_flat_names_are_the_parameters_and_route_into_groups():
    pred = DaVinciNetPredictor(epochs=5, kin_hidden=8, rotate_deg=3.0, variant="kin")
    assert sorted(pred.get_params(deep=False)) == FLAT
    assert pred.training.epochs == 5 and pred.architecture.kin_hidden == 8 and pred.augmentation.rotate_deg == 3.0
    assert pred.epochs == 5 and pred.lr == TrainingParams().lr
    assert set(ALIASES) | {"variant", "t_obs", "horizon", "estimator", "predict_batch_size", "cache_dir", "memory",
                           "random_state", "device", "progress"} == set(FLAT)
    assert repr(pred) == "DaVinciNetPredictor(epochs=5, kin_hidden=8, rotate_deg=3.0, variant='kin')"


def test_clone_and_nested_parameters():
    pred = DaVinciNetPredictor(epochs=5, roi_channels=(8, 16), angles=("drop", "sincos"))
    twin = clone(pred)
    assert twin.get_params(deep=False) == pred.get_params(deep=False)
    assert twin.training is not pred.training and twin.training == pred.training
    deep = pred.get_params(deep=True)
    assert deep["training__epochs"] == 5 and deep["architecture__roi_channels"] == (8, 16)
    assert isinstance(deep["augmentation"], AugmentationParams)
    pred.set_params(training__epochs=7, lr=0.5, augmentation=AugmentationParams(time_jitter=0.1))
    assert pred.epochs == 7 and pred.training.lr == 0.5 and pred.time_jitter == 0.1
    assert clone(TrainingParams(epochs=3)).epochs == 3


def test_groups_given_whole_are_kept_and_conflicts_are_errors():
    arch = ArchitectureParams(kin_hidden=4)
    pred = DaVinciNetPredictor(architecture=arch, epochs=2)
    assert pred.architecture is arch and pred.kin_hidden == 4 and pred.epochs == 2
    assert clone(pred).get_params(deep=False) == pred.get_params(deep=False)
    with pytest.raises(TypeError, match=r"\['kin_hidden'\] given both as keywords and in architecture="):
        DaVinciNetPredictor(architecture=arch, kin_hidden=8)
    with pytest.raises(TypeError, match="training must be a TrainingParams, got ArchitectureParams"):
        DaVinciNetPredictor(training=arch)
    with pytest.raises(TypeError, match=r"DaVinciNetPredictor.__init__\(\) got an unexpected keyword argument 'epoch'"):
        DaVinciNetPredictor(epoch=3)


def test_cache_keys_of_flat_configurations_are_unchanged():
    # the keys the code before the groups gave these configurations (benchmarks/cache.py)
    assert cache_key({"m": DaVinciNetPredictor()}) == \
        "bf0e6aeb5ab815edd0ddf8290d2cd8e4cae3399927047b5d2e310851f3a80012"
    quick = DaVinciNetPredictor(variant="kin", estimator=FusionKVE(modalities=("kinematics",)), **QUICK)
    assert cache_key({"m": quick}) == "c95107286f4deca983b4fe3df7971e79dfb715230abcb0ad04567c11b8ad2be7"
    paper = DaVinciNetPredictor(variant="kin", **{**PAPER, **RECIPE})
    assert cache_key({"m": paper}) == "8b2abeb68a6b9d4993890523260519fc01c3ff148b28148c5088ee4745e9d712"


def _flat_state(pred) -> dict:
    """The pickled state of ``pred`` as the code before the groups and the pipeline wrote it."""
    state = pred.__getstate__()
    for name in GROUPS:
        state.update(state.pop(name).get_params(deep=False))
    pipe, head = state.pop("pipeline_"), state.pop("head_")
    state.update(kin_scaler_=pipe.kin_scaler, pos_scale_=pipe.pos_scale, step_scale_=pipe.step_scale,
                 inc_scale_=pipe.inc_scale, scene_scaler_=pipe.scene_scaler, rotation_=pipe.rotation,
                 _velocity_index_=pipe.velocity_index, base_model_=head.base_model,
                 correction_scales_=head.correction_scales)
    return state


def test_a_pickle_of_the_flat_format_loads(fitted, data):
    w = make_windows(data[2], t_obs=10, horizon=5)
    old = DaVinciNetPredictor.__new__(DaVinciNetPredictor)
    old.__setstate__(_flat_state(fitted))
    assert old.get_params(deep=False).keys() == fitted.get_params(deep=False).keys()
    assert old.epochs == fitted.epochs and old.correction_scales_ == fitted.correction_scales_
    for a, b in zip(_forecasts(fitted, w), _forecasts(old, w)):
        np.testing.assert_array_equal(a, b)
    back = pickle.loads(pickle.dumps(fitted))
    for a, b in zip(_forecasts(fitted, w), _forecasts(back, w)):
        np.testing.assert_array_equal(a, b)


def test_a_checkpoint_of_flat_params_loads(fitted, data, tmp_path):
    # the file format is the one before the groups: flat params, the normalisation as its own entry
    path = save_checkpoint(fitted, tmp_path / "model.pt")
    body = torch.load(path, weights_only=True)["body"]
    assert sorted(body["params"]) == sorted(set(FLAT) - {"estimator", "memory"})
    assert set(body["normalization"]) == {"kin", "pos_scale", "step_scale", "inc_scale", "scene"}
    # a version-1 body: one model, one history, no base, scales or angle choice
    v1 = {k: v for k, v in body.items() if k not in ("model_states", "histories", "base", "correction_scales",
                                                     "angles", "angle_scores")}
    v1.update(model_state=body["model_states"][0], history=body["histories"][0])
    v1["params"] = {**body["params"], "ensemble": 1, "base": None, "select_s": None, "shrink": False}
    torch.save({"format": "davincinet-checkpoint", "version": 1, "body": v1}, tmp_path / "v1.pt")
    back = load_checkpoint(tmp_path / "v1.pt", trials=data[2])
    assert back.correction_scales_ == [1.0] and back.base_model_ is None and back.angles_ == "sincos"
    w = make_windows(data[2], t_obs=10, horizon=5)
    again = load_checkpoint(path, trials=data[2])
    for a, b in zip(_forecasts(fitted, w), _forecasts(again, w)):
        np.testing.assert_array_equal(a, b)
