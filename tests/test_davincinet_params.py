"""daVinciNet's hyperparameter groups, their flat aliases, and fits stored in the flat format."""

import pickle

import numpy as np
import pytest
import torch
from sklearn.base import clone

from dvbase.data import make_windows
from davincinet.checkpoint import load_checkpoint, save_checkpoint
from davincinet.fusion import FusionKVE
from davincinet.params import ALIASES, GROUPS, ArchitectureParams, AugmentationParams, TrainingParams
from davincinet.predictors import DaVinciNetPredictor

DEFAULTS = {
    'angles': 'sincos', 'backbone': 'small-cnn', 'backbone_weights': None, 'base': None, 'batch_chunk': 1,
    'batch_size': 64, 'cache_dir': None, 'decoder_hidden': 96, 'device': 'cpu', 'dropout': 0.0, 'ensemble': 1,
    'epochs': 30, 'estimator': None, 'estimator_crossfit': 2, 'history_hidden': 16, 'history_input': 'target',
    'history_noise': 0.0, 'horizon': 20, 'image_size': None, 'input_noise': 0.0, 'kin_hidden': 32, 'lr': 0.001,
    'memory': 'shared', 'patience': 5, 'predict_batch_size': 512, 'probabilistic': False, 'progress': True,
    'random_state': 0, 'roi_channels': (16, 32), 'roi_features': 100, 'roi_hidden': 32, 'roi_size': 32,
    'rotate_deg': 0.0, 'scene_dim': 1024, 'scene_hidden': 32, 'scene_input': 'features', 'select_s': None,
    'shrink': False, 'state_residual': True, 'state_weight': 1.0, 'step_weighting': 'balanced', 't_obs': 20,
    'time_jitter': 0.0, 'train_stride': 1, 'trajectory_norm': 'l2', 'trajectory_series': 'offsets',
    'valid_stride': 2, 'variant': 'full', 'vision_dropout': 0.0, 'weight_decay': 0.0}
"""``get_params(deep=False)`` of a default predictor before the groups existed: what the benchmark's cache
keys, manifests and resume keys are made of (with the class's dotted path, unchanged)."""
FLAT = sorted(DEFAULTS)

from test_davincinet_recipe import TINY, data  # noqa: E402,F401  (the recipe tests' small model and split)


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


def test_flat_params_are_those_of_before_the_groups():
    # the benchmark's cache key of a configuration is made of these (benchmarks' canonical())
    assert list(DaVinciNetPredictor().get_params(deep=False).items()) == list(DEFAULTS.items())
    given = dict(variant="kin", kin_hidden=16, roi_channels=(8, 16), epochs=3, lr=3e-3, train_stride=10,
                 base="kf-singer", shrink="per-step", angles=("drop", "sincos"), time_jitter=0.1, progress=False)
    params = DaVinciNetPredictor(**given).get_params(deep=False)
    assert params == {**DEFAULTS, **given}
    assert all(params[k] is v for k, v in given.items())  # stored as given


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
