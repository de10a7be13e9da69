"""daVinciNet's training recipe: the base forecast it corrects, selection, rotations, ensembles."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dvbase.checks import default_check_data
from dvbase.data import make_windows
from dvbase.data.jigsaws import kinematic_names
from dvbase.kalman import KalmanPredictor
from dvbase.reference import HoldPredictor, PriorPredictor
from davincinet.augment import (SceneRotation, interpolate_rows, random_rotations, rotate_columns, rotate_euler,
                               vector_columns)
from davincinet.base import base_window_mean, make_base
from davincinet.inputs import RowTable
from davincinet.predictors import SHRINK_GRID, DaVinciNetPredictor
from davincinet.training import trajectory_loss

TINY = dict(variant="kin", kin_hidden=8, decoder_hidden=12, epochs=2, batch_size=32, t_obs=10, horizon=5,
            train_stride=3, valid_stride=3, estimator_crossfit=0, progress=False)


@pytest.fixture(scope="module")
def data():
    d = default_check_data(0)
    u = d.users()
    return d.select(users=u[:-2]), d.select(users=u[-2]), d.select(users=u[-1])


@pytest.fixture(scope="module")
def windows(data):
    return make_windows(data[2], t_obs=10, horizon=5)


@pytest.mark.parametrize("base, reference", [("hold", HoldPredictor()), ("kf-singer", KalmanPredictor())])
def test_untrained_model_returns_the_base_forecast_exactly(base, reference, data, windows):
    # lr = 0: the weights stay where they start, and the output layer starts at zero
    train, valid, _ = data
    pred = DaVinciNetPredictor(base=base, lr=0.0, **TINY).fit(train, valid)
    want = reference.fit(train, valid).predict_trajectory(windows, 5).mean
    np.testing.assert_allclose(pred.predict_trajectory(windows, 5).mean, want, rtol=0, atol=1e-9)


def test_base_from_the_window_alone_equals_the_predictor(data, windows):
    # the online tick's form of the base forecast and the batch predictor's are one computation
    for base in (HoldPredictor(), KalmanPredictor(model="singer")):
        base.fit(data[0], data[1])
        np.testing.assert_allclose(base_window_mean(base, windows.targets, 5),
                                   base.predict_trajectory(windows, 5).mean, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="window-mode Kalman filter"):
        base_window_mean(KalmanPredictor(filtering="stream"), windows.targets, 5)


def test_selection_keeps_the_base_when_no_epoch_beats_it(data, windows):
    train, valid, _ = data
    pred = DaVinciNetPredictor(base="kf-singer", select_s=0.3, lr=0.0, **TINY).fit(train, valid)
    hist = pred.history_
    assert hist.best_epoch == 0 and hist.valid_loss0 is not None
    assert min(hist.valid_loss) >= hist.valid_loss0 - 1e-6  # no epoch was better
    kf = KalmanPredictor().fit(train, valid).predict_trajectory(windows, 5).mean
    np.testing.assert_allclose(pred.predict_trajectory(windows, 5).mean, kf, atol=1e-9)


def test_selection_scores_the_validation_mae_in_mm(data):
    # the score of the untrained model is the base's own 0.3-s MAE on the validation user
    train, valid, _ = data
    pred = DaVinciNetPredictor(base="hold", select_s=0.3, **TINY).fit(train, valid)
    vw = make_windows(valid, t_obs=10, horizon=5, stride=3)
    step = int(round(0.3 * valid.rate_hz)) - 1
    hold = np.abs(vw.future_targets[:, step] - vw.targets[:, -1]).mean()
    assert pred.history_.valid_loss0 == pytest.approx(hold, rel=1e-5)
    assert len(pred.history_.valid_loss) >= 1


def test_bad_base_is_an_error_before_training(data):
    train, valid, _ = data
    with pytest.raises(ValueError, match=r"base must be None or one of hold, kf-cv, kf-ca, kf-singer.*'hsmm'"):
        DaVinciNetPredictor(base="hsmm", **TINY).fit(train, valid)
    with pytest.raises(ValueError, match="base must make trajectory forecasts; PriorPredictor does"):
        DaVinciNetPredictor(base=PriorPredictor(), **TINY).fit(train, valid)
    with pytest.raises(ValueError, match="rotate_deg must be >= 0"):
        DaVinciNetPredictor(rotate_deg=-1, **TINY).fit(train, valid)
    with pytest.raises(ValueError, match="ensemble must be a whole number >= 1"):
        DaVinciNetPredictor(ensemble=0, **TINY).fit(train, valid)
    assert make_base(None) is None


def test_ensemble_member_zero_is_the_single_model(data, windows):
    train, valid, _ = data
    one = DaVinciNetPredictor(random_state=3, **TINY).fit(train, valid)
    ens = DaVinciNetPredictor(random_state=3, ensemble=3, **TINY).fit(train, valid)
    assert len(ens.models_) == 3 and len(ens.histories_) == 3
    for k, v in one.model_.state_dict().items():
        assert torch.equal(v, ens.models_[0].state_dict()[k])
    # the forecast is the members' mean; point members give no covariance (members that agree
    # would give a zero, not positive definite, variance)
    members = []
    for m in ens.models_:
        single = DaVinciNetPredictor(random_state=3, **TINY).fit(train, valid)
        single.model_, single.models_, single._model64 = m, [m], None
        members.append(single.predict_trajectory(windows, 5).mean)
    fc = ens.predict_trajectory(windows, 5)
    np.testing.assert_allclose(fc.mean, np.mean(members, axis=0), atol=1e-12)
    assert fc.cov is None and one.predict_trajectory(windows, 5).cov is None
    # with the variance head: the mixture's, members' variances plus the spread of their means
    prob = DaVinciNetPredictor(random_state=3, ensemble=2, probabilistic=True, **TINY).fit(train, valid)
    parts = []
    for m in prob.models_:
        single = DaVinciNetPredictor(random_state=3, probabilistic=True, **TINY).fit(train, valid)
        single.model_, single.models_, single._model64 = m, [m], None
        parts.append(single.predict_trajectory(windows, 5))
    mix = prob.predict_trajectory(windows, 5)
    var = np.mean([np.diagonal(f.cov, axis1=2, axis2=3) for f in parts], axis=0) + np.var([f.mean for f in parts], axis=0)
    np.testing.assert_allclose(np.diagonal(mix.cov, axis1=2, axis2=3), var, rtol=1e-10)
    probs = ens.predict_states(windows, 5).probs
    np.testing.assert_allclose(probs.sum(axis=2), 1.0)


def test_l1_loss_is_the_mean_absolute_error():
    g = torch.Generator().manual_seed(0)
    out, y = torch.randn(4, 3, 2, generator=g), torch.randn(4, 3, 2, generator=g)
    want = (out - y).abs().mean(dim=(0, 2)).sum()
    assert torch.allclose(trajectory_loss(out, y, False, norm="l1"), want)
    w = torch.tensor([4.0, 1.0, 0.25])
    want_w = ((out - y).abs().mean(dim=(0, 2)) * w.sqrt()).sum()
    assert torch.allclose(trajectory_loss(out, y, False, w, norm="l1"), want_w)
    with pytest.raises(ValueError, match="norm must be"):
        trajectory_loss(out, y, False, norm="l3")


# ------------------------------------------------------------------ rotations
def test_random_rotations_are_proper_and_bounded():
    R = random_rotations(200, 15.0, np.random.default_rng(0))
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    angles = np.rad2deg(np.linalg.norm(Rotation.from_matrix(R).as_rotvec(), axis=1))
    assert angles.max() <= 15.0 + 1e-9 and angles.max() > 10.0
    np.testing.assert_allclose(random_rotations(3, 0.0, np.random.default_rng(0)), np.broadcast_to(np.eye(3), (3, 3, 3)))


def test_euler_rotation_equals_the_rotated_matrix():
    # two forms of the same computation: turn the Euler angles, or the tool's matrix
    rng = np.random.default_rng(1)
    names = kinematic_names("euler")
    x = rng.normal(size=(4, 6, len(names)))
    R = random_rotations(4, 30.0, rng)
    tri = vector_columns(names, ("ex", "ey", "ez"))
    assert len(tri) == 2
    out = rotate_euler(x, tri, R)
    for b in range(4):
        for t in range(6):
            for cols in tri:
                before = Rotation.from_euler("xyz", x[b, t, list(cols)]).as_matrix()
                after = Rotation.from_euler("xyz", out[b, t, list(cols)]).as_matrix()
                np.testing.assert_allclose(after, R[b] @ before, atol=1e-10)


def test_scene_rotation_turns_vectors_and_keeps_the_rest():
    rng = np.random.default_rng(2)
    names = kinematic_names("euler")
    rot = SceneRotation(names, ("x1", "y1", "z1", "x2", "y2", "z2"))
    assert len(rot.vectors) == 4 and len(rot.positions) == 2  # v and w of each arm
    x = rng.normal(size=(3, 5, len(names)))
    R = random_rotations(3, 20.0, rng)
    out = rot.kinematics(x, R)
    grip = [names.index("grip1"), names.index("grip2")]
    np.testing.assert_array_equal(out[..., grip], x[..., grip])
    v = [names.index(n) for n in ("vx1", "vy1", "vz1")]
    np.testing.assert_allclose(np.linalg.norm(out[..., v], axis=2), np.linalg.norm(x[..., v], axis=2))
    np.testing.assert_allclose(out[..., v], np.einsum("bij,btj->bti", R, x[..., v]))
    # a rotation of the scene commutes with taking differences of positions
    p = rng.normal(size=(3, 5, 6))
    np.testing.assert_allclose(np.diff(rot.targets(p, R), axis=1), rot.targets(np.diff(p, axis=1), R), atol=1e-12)
    np.testing.assert_array_equal(rotate_columns(p, [], R), p)


def test_scene_rotation_refuses_what_it_cannot_turn():
    with pytest.raises(ValueError, match="needs x/y/z target columns"):
        SceneRotation(kinematic_names("euler"), ("a", "b"))
    with pytest.raises(ValueError, match="load them with rotation='euler'"):
        SceneRotation(kinematic_names("sincos"), ("x1", "y1", "z1"))


def test_rotation_augmentation_trains_deterministically(data, windows):
    train, valid, _ = data
    a = DaVinciNetPredictor(rotate_deg=15.0, input_noise=0.05, random_state=1, **TINY).fit(train, valid)
    b = DaVinciNetPredictor(rotate_deg=15.0, input_noise=0.05, random_state=1, **TINY).fit(train, valid)
    c = DaVinciNetPredictor(random_state=1, **TINY).fit(train, valid)
    np.testing.assert_array_equal(a.predict_trajectory(windows, 5).mean, b.predict_trajectory(windows, 5).mean)
    assert not np.allclose(a.predict_trajectory(windows, 5).mean, c.predict_trajectory(windows, 5).mean)


def test_shrink_scales_the_correction_chosen_on_validation(data, windows):
    train, valid, _ = data
    pred = DaVinciNetPredictor(base="kf-singer", select_s=0.3, shrink=True, lr=3e-3, epochs=3, **{
        k: v for k, v in TINY.items() if k != "epochs"}).fit(train, valid)
    (a,) = pred.correction_scales_
    assert a in SHRINK_GRID
    base = KalmanPredictor().fit(train, valid).predict_trajectory(windows, 5).mean
    shrunk = pred.predict_trajectory(windows, 5).mean
    pred.correction_scales_ = [1.0]
    full = pred.predict_trajectory(windows, 5).mean
    np.testing.assert_allclose(shrunk - base, a * (full - base), atol=1e-9)


# ------------------------------------------------------------------ time jitter
def test_interpolate_rows_is_exact_at_rows_and_wraps_angles():
    rows = np.array([[0.0, np.pi - 0.1], [2.0, -np.pi + 0.1], [4.0, 0.0]])
    out = interpolate_rows(rows, np.array([[0.0, 0.5, 1.0, 1.25]]), angle_columns=[1])
    np.testing.assert_allclose(out[0, :, 0], [0.0, 1.0, 2.0, 2.5])
    assert abs(abs(out[0, 1, 1]) - np.pi) < 1e-12  # the short way round, not through 0
    np.testing.assert_array_equal(out[0, [0, 2]], rows[[0, 1]])


def test_warped_rows_stay_in_their_trial(data):
    pred = DaVinciNetPredictor(**TINY).fit(data[0], data[1])
    w = make_windows(data[0], t_obs=10, horizon=5, stride=3)
    arrays = pred.pipeline_.row_arrays(data[0], None)
    tab = RowTable.build(data[0], w.trial_index, w.t, 10, arrays)
    idx = np.arange(len(tab))
    obs, fut, s = tab.warped_rows(idx, 5, np.full(len(idx), 1.4))
    start = tab.offsets[w.trial_index]
    end = np.append(tab.offsets[1:], len(tab.states))[w.trial_index] - 1
    assert (obs >= start[:, None] - 1e-9).all() and (fut <= end[:, None] + 1e-9).all()
    assert (s >= 1.0).all() and (s <= 1.4).all() and (s < 1.4).any()  # lowered at the trials' ends
    np.testing.assert_array_equal(obs[:, -1], tab.starts + 9)  # the last observed row stays
    # at pace 1 the resampled batch is the recorded one
    plain = pred.pipeline_.batch(tab, idx[:7], 5, torch.float64, targets=True)
    warped = pred.pipeline_.batch(tab, idx[:7], 5, torch.float64, targets=True, speed=np.ones(7))
    for key in ("kin", "target_hist", "y", "labels"):
        assert torch.equal(plain[key], warped[key]), key


def test_time_jitter_scales_velocities_with_the_pace(data):
    pred = DaVinciNetPredictor(angles="drop", **TINY).fit(data[0], data[1])
    w = make_windows(data[0], t_obs=10, horizon=5, stride=50)
    tab = RowTable.build(data[0], w.trial_index, w.t, 10, pred.pipeline_.row_arrays(data[0], None))
    idx = np.arange(min(len(tab), 5))
    speed = np.full(len(idx), 1.0)
    obs, _, used = tab.warped_rows(idx, 5, speed * 1.2)
    assert (used > 1.0).any()
    fast = pred.pipeline_.batch(tab, idx, 5, torch.float64, targets=False, speed=speed * 1.2)
    vel = pred.pipeline_.velocity_index["kin"]
    assert len(vel) == 12  # v and w of both arms
    m, sd = pred.kin_scaler_.mean[vel], pred.kin_scaler_.std[vel]
    raw = interpolate_rows(tab.arrays["kin"], obs)[..., vel] * sd + m  # recorded velocities there
    got = fast["kin"].numpy()[..., vel] * sd + m
    np.testing.assert_allclose(got, used[:, None, None] * raw, rtol=1e-5, atol=1e-4)


def test_time_jitter_trains_deterministically_and_needs_a_window_base(data, windows):
    train, valid, _ = data
    a = DaVinciNetPredictor(time_jitter=0.2, base="kf-singer", random_state=2, **TINY).fit(train, valid)
    b = DaVinciNetPredictor(time_jitter=0.2, base="kf-singer", random_state=2, **TINY).fit(train, valid)
    c = DaVinciNetPredictor(base="kf-singer", random_state=2, **TINY).fit(train, valid)
    np.testing.assert_array_equal(a.predict_trajectory(windows, 5).mean, b.predict_trajectory(windows, 5).mean)
    assert not np.allclose(a.predict_trajectory(windows, 5).mean, c.predict_trajectory(windows, 5).mean)
    with pytest.raises(ValueError, match="window-mode Kalman filter"):
        DaVinciNetPredictor(time_jitter=0.2, base=KalmanPredictor(filtering="stream"), **TINY).fit(train, valid)
    with pytest.raises(ValueError, match=r"time_jitter must be in \[0, 1\)"):
        DaVinciNetPredictor(time_jitter=1.5, **TINY).fit(train, valid)


def test_per_step_shrink_scales_each_step_of_the_correction(data, windows):
    train, valid, _ = data
    pred = DaVinciNetPredictor(base="kf-singer", select_s=0.3, shrink="per-step", lr=3e-3, epochs=3, **{
        k: v for k, v in TINY.items() if k != "epochs"}).fit(train, valid)
    (a,) = pred.correction_scales_
    if pred.history_.best_epoch == 0:  # the base was kept: nothing to scale
        assert a == 1.0
        return
    assert len(a) == 5 and set(a) <= set(SHRINK_GRID)
    base = KalmanPredictor().fit(train, valid).predict_trajectory(windows, 5).mean
    shrunk = pred.predict_trajectory(windows, 5).mean
    pred.correction_scales_ = [1.0]
    full = pred.predict_trajectory(windows, 5).mean
    np.testing.assert_allclose(shrunk - base, np.asarray(a)[None, :, None] * (full - base), atol=1e-9)
    with pytest.raises(ValueError, match="shrink must be"):
        DaVinciNetPredictor(shrink="yes", **TINY).fit(train, valid)


def test_angles_are_chosen_on_the_validation_user(data, windows, tmp_path):
    from davincinet.checkpoint import load_checkpoint, save_checkpoint

    train, valid, _ = data
    params = dict(TINY, base="kf-singer", select_s=0.3, lr=3e-3)
    both = DaVinciNetPredictor(**dict(params, angles=("sincos", "drop"))).fit(train, valid)
    assert set(both.angle_scores_) == {"sincos", "drop"}
    assert both.angle_scores_[both.angles_] == min(both.angle_scores_.values())
    assert both.get_params()["angles"] == ("sincos", "drop")  # the hyperparameter stays as given
    # the kept fit is the one made with that candidate alone
    alone = DaVinciNetPredictor(**dict(params, angles=both.angles_)).fit(train, valid)
    assert alone._validation_score() == both.angle_scores_[both.angles_]
    mean = both.predict_trajectory(windows, 5).mean
    np.testing.assert_allclose(mean, alone.predict_trajectory(windows, 5).mean, atol=1e-9)
    back = load_checkpoint(save_checkpoint(both, tmp_path / "choice.pt"))
    assert (back.angles_, back.angle_scores_, back.angles) == (both.angles_, both.angle_scores_, both.angles)
    np.testing.assert_allclose(back.predict_trajectory(windows, 5).mean, mean, atol=1e-12)
    # no validation user, nothing to choose on: the first candidate
    assert DaVinciNetPredictor(**dict(params, angles=("drop", "sincos"))).fit(train).angles_ == "drop"
    for bad in ((), ("sincos", "cos")):
        with pytest.raises(ValueError, match="angles must be"):
            DaVinciNetPredictor(**dict(params, angles=bad)).fit(train, valid)
