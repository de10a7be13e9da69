"""daVinciNet predictors and Fusion-KVE: the protocol, learning, errors, registration."""

import atexit
import shutil
import tempfile

import numpy as np
import pytest
from sklearn.base import clone

from dvbase.checks import default_check_data, parametrize_with_checks
from dvbase.data import make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.metrics import trajectory_scores
from dvbase.reference import HoldPredictor
from davincinet.fusion import FusionKVE
from davincinet.predictors import VARIANTS, DaVinciNetPredictor

TINY = dict(kin_hidden=8, scene_hidden=8, roi_hidden=8, decoder_hidden=12, scene_dim=16, roi_features=8,
            epochs=1, batch_size=32, t_obs=10, horizon=5, train_stride=3, valid_stride=3, progress=False)
TINY_EST = dict(epochs=2, hidden=8, levels=2)
CACHE = tempfile.mkdtemp(prefix="dvcache-")  # the conformance predictors are made at collection
atexit.register(shutil.rmtree, CACHE, True)


@pytest.fixture(scope="module")
def cache():
    return CACHE


@pytest.fixture(scope="module")
def check_data():
    return default_check_data(0)


def tiny(variant, cache, **kw):
    est = None
    if VARIANTS[variant].history:
        mods = ("kinematics",) if variant == "kin" else ("kinematics", "vision", "events")
        est = FusionKVE(modalities=mods, cache_dir=cache, **TINY_EST)
    return DaVinciNetPredictor(variant=variant, estimator=est, cache_dir=cache, **{**TINY, **kw})


RECIPE = dict(base="kf-singer", select_s=0.3, shrink="per-step", trajectory_norm="l1", rotate_deg=10.0,
              time_jitter=0.1, ensemble=2, angles=("drop", "sincos"))  # the preset's recipe: every option


@parametrize_with_checks({**{v: tiny(v, CACHE) for v in VARIANTS}, "kin-recipe": tiny("kin", CACHE, **RECIPE),
                          "scene-noise": tiny("scene", CACHE, scene_input="noise")},
                         horizon=5, t_obs=10)
def test_every_variant_conforms(check, check_data):
    check(check_data)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_variant_tasks(variant):
    assert tiny(variant, CACHE).tasks == VARIANTS[variant].tasks


@parametrize_with_checks({"fusion-kve": FusionKVE(cache_dir=CACHE, **TINY_EST),
                          "fusion-k-inputs": FusionKVE(modalities=("kinematics",), positions=("relative", True),
                                                       angles=("sincos", "drop"), cache_dir=CACHE, **TINY_EST)}, horizon=5, t_obs=10)
def test_fusion_kve_conforms(check, check_data):
    check(check_data)


def test_fusion_kve_drops_missing_events(cache, check_data):
    est = FusionKVE(cache_dir=cache, **TINY_EST)
    no_events = check_data.map(lambda t: t.replace(events=None, event_names=None))
    users = no_events.users()
    fitted = clone(est).fit(no_events.select(users=users[:2]), no_events.select(users=users[2]))
    assert fitted.modalities_ == ("kinematics", "vision")  # Fusion-KV
    assert fitted.weights_.shape == (2,) and np.isclose(fitted.weights_.sum(), 1.0)


def test_probabilistic_head_gives_a_diagonal_covariance(cache, check_data):
    users = check_data.users()
    pred = tiny("kin", cache, probabilistic=True).fit(check_data.select(users=users[:2]))
    w = make_windows(check_data.select(users=users[2]), t_obs=10, horizon=5)
    fc = pred.predict_trajectory(w, 5)
    assert fc.cov.shape == (len(w), 5, 6, 6)
    off = fc.cov * (1 - np.eye(6))
    assert np.all(off == 0) and np.all(np.diagonal(fc.cov, axis1=2, axis2=3) > 0)
    sc = trajectory_scores(w, fc, steps=[5])
    assert np.isfinite(sc.value("nll", "x1", 5))


def test_kinematics_model_learns_to_beat_hold():
    """On the synthetic task the kinematics-only model must beat holding the last position at 1 s."""
    data = make_synthetic(n_users=4, trials_per_user=1, seed=3, cycles=(3, 3), video=False)
    users = data.users()
    train, valid, test = (data.select(users=users[:2]), data.select(users=users[2]),
                          data.select(users=users[3]))
    est = FusionKVE(modalities=("kinematics",), epochs=8, hidden=16, levels=3, lr=5e-3)
    pred = DaVinciNetPredictor(variant="kin", estimator=est, t_obs=10, horizon=10, kin_hidden=16,
                               decoder_hidden=32, epochs=12, lr=3e-3, batch_size=32, train_stride=1,
                               estimator_crossfit=0, progress=False, random_state=0).fit(train, valid)
    w = make_windows(test, t_obs=10, horizon=10)
    mae = lambda fc: np.mean([trajectory_scores(w, fc, [10]).value("mae", v, 10) for v in w.target_names])  # noqa: E731
    ours, hold = mae(pred.predict_trajectory(w, 10)), mae(HoldPredictor().fit(train).predict_trajectory(w, 10))
    assert ours < 0.9 * hold, (ours, hold)  # 0.83 on this machine
    assert pred.history_.valid_loss[pred.history_.best_epoch - 1] == min(pred.history_.valid_loss)
    acc = np.mean(pred.predict_states(w, 10).labels()[:, 0] == w.future_states[:, 0])
    assert acc > 0.5


def test_bad_input_gets_clear_errors(cache, check_data):
    users = check_data.users()
    train, test = check_data.select(users=users[:2]), check_data.select(users=users[2])
    pred = tiny("kin", cache).fit(train)
    with pytest.raises(ValueError, match="observes t_obs = 10"):
        pred.predict_trajectory(make_windows(test, t_obs=5, horizon=5), 5)
    with pytest.raises(ValueError, match="trained for horizon 5"):
        pred.predict_trajectory(make_windows(test, t_obs=10, horizon=5), 8)
    renamed = test.map(lambda t: t.replace(kinematic_names=[f"k{i}" for i in range(t.kinematics.shape[1])]))
    with pytest.raises(ValueError, match="kinematic_names"):
        pred.predict_states(make_windows(renamed, t_obs=10, horizon=5), 5)
    # longer windows are cut to the last t_obs rows
    w20 = make_windows(test, t_obs=12, horizon=5)
    w10 = make_windows(test, t_obs=10, horizon=5)
    np.testing.assert_allclose(pred.predict_trajectory(w20, 5).mean,
                               pred.predict_trajectory(w10.subset(np.isin(w10.t, w20.t)), 5).mean, atol=1e-9)
    with pytest.raises(ValueError, match="unknown daVinciNet variant"):
        DaVinciNetPredictor(variant="huge").fit(train)
    no_video = train.map(lambda t: t.replace(video=None))
    with pytest.raises(ValueError, match="needs video"):
        tiny("scene", cache).fit(no_video)
    with pytest.raises(ValueError, match="scene_input"):
        tiny("scene", cache, scene_input="pixels").fit(train)
    nan = train.map(lambda t: t.replace(kinematics=np.where(np.arange(len(t))[:, None] == 3, np.nan,
                                                            t.kinematics), missing_ok=True))
    with pytest.raises(ValueError, match="row 3"):
        tiny("kin", cache).fit(nan)
    with pytest.raises(ValueError, match="row 3"):  # the validation user is checked as well
        tiny("kin", cache).fit(train, nan)
    with pytest.raises(TypeError, match="does not do 'trajectory'"):
        tiny("state-est", cache).fit(train).predict_trajectory(w10, 5)


@pytest.mark.parametrize("scene_input", ["frames", "keypoints"])
def test_end_to_end_scene_backbone_trains(scene_input, cache, check_data):
    users = check_data.users()
    pred = tiny("scene", cache, scene_input=scene_input, image_size=32).fit(
        check_data.select(users=users[:2]), check_data.select(users=users[1]))
    assert pred.model_.scene.backbone is not None
    w = make_windows(check_data.select(users=users[2]), t_obs=10, horizon=5)
    assert np.isfinite(pred.predict_trajectory(w, 5).mean).all()


def test_random_features_control_reads_no_video(cache, check_data):
    from davincinet.online import OnlinePredictor
    from davincinet.predictors import noise_features
    from davincinet.vision.backbones import OUT_FEATURES

    users = check_data.users()
    train, valid = check_data.select(users=users[:2]), check_data.select(users=users[1])
    a, b = train[0], train[1]
    na = noise_features(a, 7)
    assert na.shape == (len(a), 7) and na.dtype == np.float32
    np.testing.assert_array_equal(na, noise_features(a, 7))  # the same vectors in every fit
    assert not np.allclose(na[:5], noise_features(b, 7)[:5])  # and another trial's are others
    assert abs(na.mean()) < 0.2 and abs(na.std() - 1) < 0.2

    pred = tiny("scene", cache, scene_input="noise")
    assert not pred.needs_video and tiny("scene", cache).needs_video
    assert tiny("full", cache, scene_input="noise").needs_video  # the RoI crops still read frames
    no_video = train.map(lambda t: t.replace(video=None))
    pred.fit(no_video, valid.map(lambda t: t.replace(video=None)))
    assert pred.model_.config.scene_in == OUT_FEATURES[pred.backbone]
    w = make_windows(check_data.select(users=users[2]).map(lambda t: t.replace(video=None)), t_obs=10, horizon=5)
    fc = pred.predict_trajectory(w, 5).mean
    assert np.isfinite(fc).all()
    np.testing.assert_array_equal(fc, pred.predict_trajectory(w, 5).mean)
    with pytest.raises(ValueError, match="random-features control"):
        OnlinePredictor(pred)


def test_methods_are_registered():
    from benchmarks import registry

    names = registry.names()
    for name in ("davincinet-kin", "davincinet-scene", "davincinet", "davincinet-state-q",
                 "davincinet-state-est", "fusion-kve", "fusion-k", "semi-markov-fusion-k"):
        assert name in names
        spec = registry.get(name)
        for preset in ("quick", "paper"):
            pred = spec.make(preset)
            assert tuple(pred.tasks) == tuple(spec.tasks), name
            reads = pred if hasattr(pred, "needs_video") else pred.estimator  # the chain: its estimator
            assert ("video" in spec.needs) == reads.needs_video, name
    paper = registry.get("davincinet").params("paper")
    assert paper.get("t_obs", 20) == 20 and paper.get("horizon", 20) == 20
    # davincinet-kin's estimator, alone and under the duration chain: kinematics only, seeded
    fk = registry.get("fusion-k").make("paper")
    assert fk.modalities == ("kinematics",) and not registry.get("fusion-k").needs
    chain = registry.get("semi-markov-fusion-k")
    assert chain.per_seed and chain.make("paper").estimator.get_params() == fk.get_params()


def test_a_markov_predictor_seeds_its_learned_estimator(check_data):
    from dvbase.markov import SemiMarkovPredictor

    users = check_data.users()
    train, valid = check_data.select(users=users[:2]), check_data.select(users=users[2])
    est = FusionKVE(modalities=("kinematics",), random_state=7, **TINY_EST)
    fits = [SemiMarkovPredictor(estimator=est, random_state=s).fit(train, valid) for s in (0, 1, 1)]
    assert [f.estimator_.random_state for f in fits] == [0, 1, 1] and est.random_state == 7
    w = make_windows(check_data.select(users=users[2]), t_obs=10, horizon=5)
    p0, p1, p1b = (f.predict_states(w, 5).probs for f in fits)
    assert np.array_equal(p1, p1b) and not np.array_equal(p0, p1)  # the seed reaches the estimator's fit


def test_fusion_fits_are_remembered(cache, check_data):
    import copy
    import pickle

    from davincinet.base import SHARED_MEMORY, FitMemory

    users = check_data.users()
    train, valid = check_data.select(users=users[:1]), check_data.select(users=users[1])
    mem = FitMemory()
    mods = ("kinematics", "events")
    a = FusionKVE(modalities=mods, random_state=7, memory=mem, **TINY_EST).fit(train, valid)
    assert len(mem) == 1
    b = FusionKVE(modalities=mods, random_state=7, progress=True, memory=mem, **TINY_EST).fit(train, valid)
    assert len(mem) == 1  # the second fit was a copy
    w = make_windows(check_data.select(users=users[2]), t_obs=10, horizon=0)
    np.testing.assert_array_equal(a.estimate(w), b.estimate(w))
    assert b.nets_["kinematics"] is not a.nets_["kinematics"]
    c = FusionKVE(modalities=mods, random_state=8, memory=mem, **TINY_EST).fit(train, valid)
    assert len(mem) == 2 and not np.array_equal(a.estimate(w), c.estimate(w))
    # a memory is a handle: clones and copies share it; pickled, it comes back empty
    assert clone(a).memory is mem and copy.deepcopy(mem) is mem
    assert len(pickle.loads(pickle.dumps(mem))) == 0 and pickle.loads(pickle.dumps(SHARED_MEMORY)) is SHARED_MEMORY
    # without a memory every fit trains, to the same numbers
    d = FusionKVE(modalities=mods, random_state=7, memory=None, **TINY_EST).fit(train, valid)
    np.testing.assert_array_equal(a.estimate(w), d.estimate(w))
    assert len(mem) == 2
    # "shared" (the default) is the process-wide memory, which daVinciNet passes to its estimator
    n = len(SHARED_MEMORY)
    FusionKVE(modalities=mods, random_state=9, **TINY_EST).fit(train, valid)
    assert len(SHARED_MEMORY) == min(n + 1, SHARED_MEMORY.maxsize)
    pred = tiny("kin", cache, memory=mem, estimator_crossfit=0).fit(train, valid)
    assert pred.estimator_.memory is mem and len(mem) == 3
    with pytest.raises(ValueError, match="memory must be"):
        FusionKVE(memory="disk", **TINY_EST).fit(train, valid)
