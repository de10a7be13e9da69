"""``neural-hsmm`` (HybridHSMM): the protocol, the scaled likelihood, the weight choice, bad estimators."""

import numpy as np
import pytest

from dvbase.checks import default_check_data, parametrize_with_checks
from dvbase.data import make_windows
from dvbase.data.synthetic import make_synthetic
from dvbase.data.trial import UNLABELED
from dvbase.forecast import StateEstimator
from dvbase.markov import HMMFilter
from dvbase.markov.hmm import filter_log_lik
from dvbase.markov.hybrid import HybridHSMM
from dvbase.markov.inference import forecast_semimarkov
from dvbase.markov.predictors import SemiMarkovOraclePredictor
from davincinet.recognizer import RNNFilter

TINY_RNN = RNNFilter(hidden=8, epochs=2, crop=40, crops_per_trial=1, batch_size=4, horizon=0)


class PriorEstimator(StateEstimator):
    """Beliefs equal to the training label frequencies at every row (no evidence)."""

    def fit(self, train, valid=None):
        self.state_names_ = tuple(train.state_names)
        c = train.union(valid).state_counts().astype(float) if valid is not None else train.state_counts()
        self.p_ = (c + 1.0) / (c.sum() + len(c))
        return self

    def filter_trial(self, trial):
        return np.tile(self.p_, (len(trial), 1))


@pytest.fixture(scope="module")
def check_data():
    return default_check_data(0)


@pytest.fixture(scope="module")
def data():
    ts = make_synthetic(n_users=4, trials_per_user=2, seed=7, video=False)
    u = ts.users()
    return ts.select(users=u[:2]), ts.select(users=[u[2]]), ts.select(users=[u[3]])


@parametrize_with_checks({"hmm-filter": HybridHSMM(), "rnn-filter": HybridHSMM(estimator=TINY_RNN),
                          "geometric": HybridHSMM(duration="geometric", emission_weight=0.5)},
                         horizon=5, t_obs=10)
def test_conforms(check, check_data):
    check(check_data)


def test_scaled_likelihood_of_the_prior_is_no_evidence(data):
    # a posterior equal to the prior carries no evidence: the filter only propagates the duration model
    train, valid, test = data
    model = HybridHSMM(estimator=PriorEstimator(), emission_weight=1.0).fit(train, valid)
    trial = test[0]
    np.testing.assert_allclose(model.log_likelihood(trial), 0.0, atol=1e-12)
    K = len(model.state_names_)
    np.testing.assert_allclose(model.filter_trial(trial),
                               filter_log_lik(model.chain_, model.semimarkov_, np.zeros((len(trial), K))),
                               atol=1e-12)


def test_forecast_is_the_duration_model_from_the_filtered_joint(data):
    train, valid, test = data
    model = HybridHSMM(estimator=HMMFilter(), emission_weight=0.3).fit(train, valid)
    w = make_windows(test, t_obs=10, horizon=5)
    probs = model.predict_states(w, 5).probs
    i = len(w) // 2
    trial = test[int(w.trial_index[i])]
    row = int(w.t[i])
    _, joint = model.filter_joint(trial, [row])  # the whole trial: the filter is causal
    sm = model.semimarkov_
    np.testing.assert_allclose(probs[i], forecast_semimarkov(joint, sm.hazard, sm.seg_transmat, 5)[0], atol=1e-10)


@pytest.mark.parametrize("select_by", ["forecast", "brier"])
def test_weight_is_chosen_from_the_grid_on_the_validation_user(select_by, data):
    train, valid, _ = data
    grid = (0.05, 0.3, 1.0)
    model = HybridHSMM(estimator=HMMFilter(), weight_grid=grid, select_by=select_by).fit(train, valid)
    assert set(model.validation_scores_) == set(grid)
    assert model.emission_weight_ == min(model.validation_scores_, key=model.validation_scores_.get)
    # without a validation user the choice is made on a held-out training user
    alone = HybridHSMM(estimator=HMMFilter(), weight_grid=grid, select_by=select_by).fit(train.union(valid))
    assert alone.emission_weight_ in grid


def test_sharper_recogniser_beats_no_evidence(data):
    train, valid, test = data
    w = make_windows(test, t_obs=10, horizon=5)
    truth = w.future_states[:, -1]
    lab = truth != UNLABELED

    def acc(est):
        p = HybridHSMM(estimator=est).fit(train, valid).predict_states(w, 5).probs[:, -1]
        return (p.argmax(axis=1) == truth)[lab].mean()

    assert acc(HMMFilter()) > acc(PriorEstimator()) + 0.1


def test_seeds_reach_the_recogniser(data):
    train, valid, _ = data
    model = HybridHSMM(estimator=TINY_RNN, random_state=3).fit(train, valid)
    assert model.estimator_.random_state == 3
    assert HybridHSMM(estimator=TINY_RNN).seeded and not HybridHSMM().seeded


def test_bad_estimators_and_parameters(data):
    train, valid, _ = data
    with pytest.raises(ValueError, match="oracle"):
        HybridHSMM(estimator=OracleEstimator()).fit(train, valid)
    with pytest.raises(ValueError, match="StateEstimator"):
        HybridHSMM(estimator=SemiMarkovOraclePredictor()).fit(train, valid)
    with pytest.raises(ValueError, match="duration"):
        HybridHSMM(duration="poisson").fit(train, valid)
    with pytest.raises(ValueError, match="select_by"):
        HybridHSMM(select_by="accuracy").fit(train, valid)
    with pytest.raises(ValueError, match="emission_weight"):
        HybridHSMM(emission_weight=0.0).fit(train, valid)


class OracleEstimator(PriorEstimator):
    oracle = True


def test_gaussian_hmm_emissions_are_added_to_the_scaled_likelihood(data):
    train, valid, test = data
    alone = HybridHSMM(estimator=HMMFilter(), emission_weight=0.5).fit(train, valid)
    both = HybridHSMM(estimator=HMMFilter(), emission_weight=0.5, hmm=HMMFilter(duration="geometric")).fit(train, valid)
    trial = test[0]
    assert alone.hmm_ is None and both.hmm_.emission_weight_ in HMMFilter().weight_grid
    np.testing.assert_allclose(both.log_likelihood(trial),
                               alone.log_likelihood(trial) + both.hmm_.log_likelihood(trial), atol=1e-12)
    auto = HybridHSMM(estimator=HMMFilter(), weight_grid=(0.1, 1.0), hmm=HMMFilter()).fit(train, valid)
    assert set(auto.validation_scores_) == {0.1, 1.0}


def test_posterior_filter_of_one_hot_labels_is_the_point_joint():
    from dvbase.markov.inference import point_joint, semimarkov_posterior_filter
    from dvbase.markov.sequences import current_and_elapsed

    rng = np.random.default_rng(0)
    K, D = 3, 12
    hazard = rng.uniform(0.05, 0.5, (K, D))
    B = rng.uniform(size=(K, K)) * (1 - np.eye(K))
    B /= B.sum(axis=1, keepdims=True)
    labels = np.array([0] * 4 + [2] * 7 + [1] * 3 + [0] * 5)
    rows = np.arange(len(labels))
    joint = semimarkov_posterior_filter(np.eye(K)[labels], hazard, B, rows)
    state, elapsed = current_and_elapsed(labels)
    np.testing.assert_allclose(joint, point_joint(state, elapsed, K, D), atol=1e-12)


def test_posterior_belief_keeps_the_recogniser_and_forecasts_with_the_durations(data):
    train, valid, test = data
    model = HybridHSMM(estimator=HMMFilter(), belief="posterior").fit(train, valid)
    trial = test[0]
    np.testing.assert_allclose(model.filter_trial(trial), model.estimator_.filter_trial(trial), atol=1e-12)
    _, joint = model.filter_joint(trial, [5, 40])
    np.testing.assert_allclose(joint.sum(axis=2), model.estimator_.filter_trial(trial)[[5, 40]], atol=1e-12)
    assert model.emission_weight_ is None
    w = make_windows(test, t_obs=10, horizon=5)
    assert np.allclose(model.predict_states(w, 5).probs.sum(axis=2), 1.0)
    with pytest.raises(ValueError, match="no likelihood"):
        model.log_likelihood(trial)
    with pytest.raises(ValueError, match="belief='posterior' needs"):
        HybridHSMM(belief="posterior", hmm=HMMFilter()).fit(train, valid)
