"""Markov-model estimators and predictors: hmmlearn parity, the protocol, known results."""

import warnings

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from dvbase.checks import parametrize_with_checks, predictor_checks
from dvbase.data import TrialSet, leave_one_user_out, load_jigsaws, make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.markov import (HMMFilter, HMMPredictor, KinematicFeatures, MarkovChain, MarkovChainOraclePredictor,
                           MarkovChainPredictor, SemiMarkovChain, SemiMarkovOraclePredictor, SemiMarkovPredictor)
from dvbase.markov.features import raw_features
from dvbase.metrics import classification_scores, state_scores
from dvbase.reference import PersistOraclePredictor, PriorPredictor


@pytest.fixture(scope="module")
def split():
    """Synthetic train (B, C), validation (D) and test (E) users; peaked durations."""
    ts = make_synthetic(n_users=4, trials_per_user=2, seed=2, cycles=(2, 3), video=False)
    return ts.select(users=["B", "C"]), ts.select(users="D"), ts.select(users="E")


@pytest.fixture(scope="module")
def test_windows(split):
    return make_windows(split[2], t_obs=10, horizon=20)


# ----------------------------------------------------------------------- the HMM filter
@pytest.mark.parametrize("n_mix", [1, 2])
def test_filter_equals_hmmlearn_forward_pass_at_the_last_frame(split, n_mix):
    train, _, test = split
    f = HMMFilter(n_mix=n_mix, emission_weight=1.0).fit(train)
    trial = test[0]
    beliefs = f.filter_trial(trial)
    X, ok = f.features_.transform(trial)
    assert ok.all()
    # the filter's parameters live on hmmlearn's model object, whose posterior at the last
    # frame of a prefix is the forward-pass (filtered) posterior
    for t in (0, 5, 60, len(trial) - 1):
        np.testing.assert_allclose(beliefs[t], f.model_.predict_proba(X[:t + 1])[-1], rtol=1e-6, atol=1e-9)
    assert type(f.model_).__name__ == ("GaussianHMM" if n_mix == 1 else "GMMHMM")


def test_tempered_filter_is_the_filter_of_scaled_likelihoods(split):
    from dvbase.markov.inference import forward_filter

    train, _, test = split
    f = HMMFilter(emission_weight=0.3).fit(train)
    one = HMMFilter(emission_weight=1.0).fit(train)
    ll = one.log_likelihood(test[0])
    np.testing.assert_allclose(f.log_likelihood(test[0]), 0.3 * ll)
    expected = forward_filter(0.3 * ll, f.chain_.startprob, f.chain_.transmat)[0]
    np.testing.assert_allclose(f.filter_trial(test[0]), expected)


def test_auto_weight_is_chosen_on_validation_only(split):
    train, valid, test = split
    f = HMMFilter(weight_grid=(0.1, 1.0)).fit(train, valid)
    assert set(f.validation_scores_) == {0.1, 1.0}
    best = min(f.validation_scores_, key=lambda w: f.validation_scores_[w]["brier"])
    assert f.emission_weight_ == best
    # the kept model is fit on train and valid; the test user never enters the fit
    both = train.union(valid)
    np.testing.assert_allclose(f.chain_.counts, MarkovChain.fit(both).counts)
    assert f.validation_scores_[0.1]["n"] == valid.state_counts().sum()  # scored on valid's frames
    # without a validation set a training user is held out for the choice
    h = HMMFilter(weight_grid=(0.1, 1.0)).fit(both)
    assert h.emission_weight_ in (0.1, 1.0) and h.validation_scores_[h.emission_weight_]["n"] > 0
    with pytest.raises(ValueError, match="at least 2 training users"):
        HMMFilter().fit(train.select(users="B"))


def test_filter_recognizes_synthetic_states(split, test_windows):
    train, valid, _ = split
    prior = classification_scores(test_windows.states[:, -1],
                                  PriorPredictor().fit(train).predict(test_windows, 1).probs[:, 0])
    for duration in ("geometric", "semi-markov"):
        f = HMMFilter(duration=duration).fit(train, valid)
        sc = classification_scores(test_windows.states[:, -1], f.predict_current(test_windows))
        assert sc["accuracy"] > 0.7 > prior["accuracy"] + 0.4


def test_scaling_and_features_use_training_rows_only(split):
    train, _, test = split
    feats = KinematicFeatures().fit(train)
    X = np.concatenate([raw_features(t)[0] for t in train])
    np.testing.assert_allclose(feats.mean_, X.mean(axis=0))
    Z, ok = feats.transform(train[0])
    assert ok.all() and np.isfinite(Z).all()
    # Euler angles enter as sine and cosine, positions and their velocities are added
    names = feats.names_
    assert "sin_ex1" in names and "cos_ez2" in names and "ex1" not in names
    assert {"x1", "z2", "v_x1", "v_z2"} <= set(names)
    assert len(names) == 20 + 6 + 12


def test_missing_features_carry_no_evidence(split):
    train, _, test = split
    f = HMMFilter(emission_weight=1.0).fit(train)
    tr = test[0]
    kin = tr.kinematics.copy()
    kin[30:35, 2] = np.nan
    holed = tr.replace(kinematics=kin, missing_ok=True)
    ll = f.log_likelihood(holed)
    assert np.isfinite(ll).all() and (ll[30:35] == 0).all()
    b = f.filter_trial(holed)
    np.testing.assert_allclose(b[34], b[29] @ np.linalg.matrix_power(f.chain_.transmat, 5))


# ----------------------------------------------------------------------- the protocol
PREDICTORS = [
    MarkovChainPredictor(), MarkovChainOraclePredictor(), SemiMarkovPredictor(),
    SemiMarkovOraclePredictor(), SemiMarkovOraclePredictor(duration="empirical"),
    HMMPredictor(), HMMPredictor(duration="semi-markov", duration_family="empirical"),
    HMMFilter(), HMMFilter(duration="semi-markov"),
]


def _markov_id(p):
    return f"{type(p).__name__}-{p.get_params().get('duration')}"


@parametrize_with_checks(PREDICTORS, ids=_markov_id)
def test_markov_methods_conform(check, small_synthetic):
    check(small_synthetic)


@pytest.mark.parametrize("pred", PREDICTORS, ids=_markov_id)
def test_only_non_oracles_are_checked_for_label_reading(pred):
    assert ("no label reading" in [n for n, _ in predictor_checks(pred)]) == (not pred.oracle)


def test_oracle_flags():
    assert MarkovChainOraclePredictor.oracle and SemiMarkovOraclePredictor.oracle
    assert not (MarkovChainPredictor.oracle or SemiMarkovPredictor.oracle or HMMPredictor.oracle
                or HMMFilter.oracle)
    assert HMMPredictor.tasks == ("state",) and HMMFilter.tasks == ("estimate",)


def test_predicting_before_fit_raises(test_windows):
    for pred in (MarkovChainPredictor(), SemiMarkovOraclePredictor(), HMMPredictor()):
        with pytest.raises(NotFittedError):
            pred.predict_states(test_windows, 3)
    with pytest.raises(NotFittedError):
        HMMFilter().filter_trial(test_windows.trials[0])


# ----------------------------------------------------------------------- known results
def test_oracle_chain_forecast_is_the_transition_matrix_row(split, test_windows):
    train, valid, _ = split
    p = MarkovChainOraclePredictor().fit(train, valid)
    fc = p.predict_states(test_windows, 4)
    i = int(np.flatnonzero(test_windows.states[:, -1] >= 0)[0])
    A = p.model_.transmat
    np.testing.assert_allclose(fc.probs[i, 3], np.linalg.matrix_power(A, 4)[test_windows.states[i, -1]])


def test_semi_markov_oracle_beats_the_chain_far_ahead(split, test_windows):
    # synthetic durations are gamma (peaked): knowing the time spent pays off at 2 s
    train, valid, _ = split
    acc = {}
    for p in (MarkovChainOraclePredictor(), SemiMarkovOraclePredictor(), PersistOraclePredictor()):
        sc = state_scores(test_windows, p.fit(train, valid).predict_states(test_windows, 20), [1, 20])
        acc[type(p).__name__] = (sc.value("accuracy", "state", 1), sc.value("accuracy", "state", 20))
    assert acc["SemiMarkovOraclePredictor"][1] > acc["MarkovChainOraclePredictor"][1] + 0.05
    assert acc["MarkovChainOraclePredictor"][1] > acc["PersistOraclePredictor"][1]
    assert acc["SemiMarkovOraclePredictor"][0] > 0.9


def test_non_oracle_methods_beat_the_prior(split, test_windows):
    train, valid, _ = split
    prior = state_scores(test_windows, PriorPredictor().fit(train).predict_states(test_windows, 10), [10])
    for p in (MarkovChainPredictor(), SemiMarkovPredictor(), HMMPredictor()):
        sc = state_scores(test_windows, p.fit(train, valid).predict_states(test_windows, 10), [10])
        assert sc.value("accuracy", "state", 10) > prior.value("accuracy", "state", 10) + 0.2
        assert sc.value("brier", "state", 10) < prior.value("brier", "state", 10)


def test_history_comes_from_the_estimator(split, test_windows):
    train, valid, _ = split
    est = HMMFilter(emission_weight=0.3)
    p = MarkovChainPredictor(estimator=est).fit(train, valid)
    assert p.estimator_ is not est and p.estimator_.emission_weight_ == 0.3  # cloned, then fit
    decoded = p.estimator_.predict_current(test_windows).argmax(axis=1)
    fc = p.predict_states(test_windows, 1)
    np.testing.assert_allclose(fc.probs[:, 0], p.model_.transmat[decoded])


def test_semi_markov_history_is_the_decoded_run_length(split, test_windows):
    train, valid, _ = split
    p = SemiMarkovPredictor(estimator=HMMFilter(emission_weight=0.3)).fit(train, valid)
    state, elapsed = p._current(test_windows)
    tr = test_windows.trials[0]
    decoded = p.estimator_.filter_trial(tr).argmax(axis=1)
    i = int(np.flatnonzero(test_windows.trial_index == 0)[40])
    t = test_windows.t[i]
    assert state[i] == decoded[t]
    run = t - np.flatnonzero(decoded[:t + 1] != decoded[t]).max() if (decoded[:t + 1] != decoded[t]).any() else t + 1
    assert elapsed[i] == run
    np.testing.assert_allclose(p.predict_states(test_windows.subset([i]), 5).probs[0],
                               p.model_.forecast_from(state[[i]], elapsed[[i]], 5)[0])


# ----------------------------------------------------------------------- bad input
def test_vocabulary_mismatch_raises(split, test_windows):
    train, valid, test = split
    renamed = TrialSet(test.trials, test.name, tuple(f"S{k}" for k in range(test.n_states)))
    w = make_windows(renamed, t_obs=10, horizon=5)
    # the base class checks the vocabulary once for every family, naming what differs
    for p in (MarkovChainOraclePredictor(), SemiMarkovOraclePredictor(), HMMPredictor(emission_weight=0.3)):
        p.fit(train, valid)
        with pytest.raises(ValueError, match=rf"{type(p).__name__} was fitted on states .*not in the fit: \['S0'"):
            p.predict_states(w, 5)
    with pytest.raises(ValueError, match=r"HMMFilter was fitted on states .*; missing: \['G1'"):
        HMMFilter(emission_weight=0.3).fit(train).estimate(w)
    shuffled = TrialSet(test.trials, test.name, test.state_names[::-1])
    with pytest.raises(ValueError, match="the same names in another order"):
        MarkovChainOraclePredictor().fit(train).predict_states(make_windows(shuffled, t_obs=10, horizon=5), 5)
    with pytest.raises(ValueError, match="validation trials"):
        HMMFilter().fit(train, TrialSet(valid.trials, valid.name, renamed.state_names))


def test_state_unseen_in_training_gets_smoothing_mass(split):
    train, valid, test = split
    k = 6  # G7, the knot: drop it from training by unlabeling its frames
    strip = lambda t: t.replace(states=np.where(t.states == k, -1, t.states))  # noqa: E731
    train2, valid2 = train.map(strip), valid.map(strip)
    assert train2.state_counts()[k] == 0 and test.state_counts()[k] > 0
    w = make_windows(test, t_obs=10, horizon=10)
    for p in (MarkovChainOraclePredictor(), SemiMarkovOraclePredictor(),
              SemiMarkovOraclePredictor(duration="empirical"), MarkovChainPredictor(),
              HMMPredictor(duration="semi-markov")):
        fc = p.fit(train2, valid2).predict_states(w, 10)
        assert np.isfinite(fc.probs).all() and (fc.probs[:, :, k] > 0).all()
    A = MarkovChainOraclePredictor(alpha=0.1).fit(train2).model_.transmat
    np.testing.assert_allclose(A.sum(axis=1), 1.0)
    seen = np.arange(len(A)) != k
    # the unseen state's row is a typical one: the mean self-transition, the rest spread evenly
    assert A[k, k] == pytest.approx(np.diag(A)[seen].mean())
    np.testing.assert_allclose(A[k, seen], (1 - A[k, k]) / (len(A) - 1))
    assert (A[seen, k] > 0).all()


def test_kinematic_layout_mismatch_raises(split):
    train, _, test = split
    f = HMMFilter(emission_weight=0.3).fit(train)
    tr = test[0]
    other = tr.replace(kinematic_names=tuple(f"k{i}" for i in range(tr.kinematics.shape[1])))
    with pytest.raises(ValueError, match=f"trial {tr.trial_id}: kinematic_names"):
        f.filter_trial(other)


@pytest.mark.parametrize("params, match", [
    ({"duration": "hsmm"}, "duration must be"), ({"covariance_type": "tied"}, "covariance_type"),
    ({"n_mix": 0}, "n_mix"), ({"emission_weight": -1.0}, "emission_weight"),
    ({"weight_grid": ()}, "weight_grid"), ({"select_by": "f1"}, "select_by"),
    ({"reg_covar": -1}, "reg_covar"), ({"duration": "semi-markov", "duration_family": "gamma"}, "family"),
])
def test_bad_hmm_parameters_raise(split, params, match):
    with pytest.raises(ValueError, match=match):
        HMMFilter(**params).fit(split[0], split[1])


def test_bad_estimator_raises(split):
    train, valid, _ = split
    with pytest.raises(ValueError, match="must be a StateEstimator"):
        MarkovChainPredictor(estimator=PriorPredictor()).fit(train, valid)
    with pytest.raises(ValueError, match="alpha"):
        SemiMarkovOraclePredictor(alpha=-1).fit(train)


def test_unlabeled_training_data_raises(split):
    train, _, _ = split
    blank = train.map(lambda t: t.replace(states=np.full(len(t), -1)))
    with pytest.raises(ValueError, match="no labeled transitions"):
        MarkovChain.fit(blank)
    with pytest.raises(ValueError, match="no labeled segments"):
        SemiMarkovChain.fit(blank)


# ----------------------------------------------------------------------- registration
def test_methods_are_registered():
    from benchmarks import registry

    expected = {"markov": False, "semi-markov": False, "hmm": False, "hsmm": False, "markov-oracle": True,
                "semi-markov-oracle": True, "hmm-filter": False, "hsmm-filter": False}
    for name, oracle in expected.items():
        spec = registry.get(name)
        assert spec.oracle == oracle
        pred = spec.make("quick")
        assert pred.oracle == oracle and set(spec.tasks) == set(pred.tasks)
    assert registry.get("hsmm").make("paper").duration == "semi-markov"
    assert registry.get("hmm-filter").tasks == ("estimate",)


# ----------------------------------------------------------------------- real data
@pytest.mark.jigsaws
def test_real_jigsaws_fold(jigsaws_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ts = load_jigsaws(jigsaws_path, video=False)
    fold = next(f for f in leave_one_user_out(ts, validation=True) if f.test_user == "C")
    w = make_windows(fold.test, t_obs=20, horizon=10)
    f = HMMFilter().fit(fold.train, fold.valid)
    rec = classification_scores(w.states[:, -1], f.predict_current(w))
    prior = state_scores(w, PriorPredictor().fit(fold.train).predict_states(w, 10), [10])
    hmm = state_scores(w, HMMPredictor().fit(fold.train, fold.valid).predict_states(w, 10), [10])
    assert rec["accuracy"] > 0.6
    assert hmm.value("accuracy", "state", 10) > prior.value("accuracy", "state", 10) + 0.1
