"""Temperature scaling: the pure functions recover known temperatures, the wrapper conforms."""

import pickle

import numpy as np
import pytest
from scipy.special import softmax
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from dvbase.checks import parametrize_with_checks
from dvbase.data import TrialSet, make_windows
from dvbase.forecast import JointForecast, StateForecast, StatePredictor
from dvbase.markov import HMMFilter, HMMPredictor, MarkovChainPredictor
from dvbase.metrics import state_scores
from dvbase.reference import HoldPredictor, PersistOraclePredictor, PriorPredictor
from dvbase.temperature import TemperatureScaledPredictor, fit_temperature, temper, tempered_log_loss
from test_suite_fakes import JointFake

H, T_OBS = 5, 10


def _draw(n=20000, K=6, seed=0, unlabeled=0.1):
    """Calibrated probabilities q (n, K) and states drawn from them, a share left unlabeled."""
    rng = np.random.default_rng(seed)
    q = softmax(rng.normal(0.0, 1.5, (n, K)), axis=1)
    y = np.minimum((q.cumsum(axis=1) < rng.random(n)[:, None]).sum(axis=1), K - 1)
    y[rng.random(n) < unlabeled] = -1
    return q, y


def _power(q, a):
    p = q ** a
    return p / p.sum(axis=1, keepdims=True)


# ------------------------------------------------------------------ pure functions
@pytest.mark.parametrize("a, expected", [(3.0, 3.0), (1.0, 1.0), (0.5, 0.5)])
def test_fit_temperature_recovers_a_known_power(a, expected):
    # p ∝ q^a is q tempered with T = 1 / a; the T that undoes it is a
    q, y = _draw()
    T = fit_temperature(_power(q, a), y)
    assert T == pytest.approx(expected, rel=0.05)
    # the fit is the minimum of the objective, and no worse than T = 1
    p = _power(q, a)
    assert tempered_log_loss(p, y, T) <= min(tempered_log_loss(p, y, T * f) for f in (0.9, 1.1))
    assert tempered_log_loss(p, y, T) <= tempered_log_loss(p, y) + 1e-12
    ok = p.min(axis=1) > 1e-12  # rows the clip at 1e-12 leaves alone
    np.testing.assert_allclose(temper(p, a)[ok], q[ok], atol=1e-9)  # tempering with the power undoes it


def test_fit_temperature_ignores_unlabeled_rows():
    q, y = _draw(n=4000)
    p = _power(q, 2.0)
    lab = y >= 0
    assert fit_temperature(p, y) == fit_temperature(p[lab], y[lab])


def test_temper_is_a_calibration_map():
    rng = np.random.default_rng(1)
    p = softmax(rng.normal(0.0, 2.0, (50, H, 4)), axis=2)
    p[0, 0] = [1.0, 0.0, 0.0, 0.0]  # zeros stay finite under any T
    np.testing.assert_array_equal(temper(p, 1.0), p)  # T = 1 is the identity
    T = np.array([0.2, 0.5, 1.0, 2.0, 7.0])
    out = temper(p, T)
    assert out.shape == p.shape and np.isfinite(out).all() and (out >= 0).all()
    np.testing.assert_allclose(out.sum(axis=2), 1.0, atol=1e-12)
    np.testing.assert_array_equal(out.argmax(axis=2), p.argmax(axis=2))
    np.testing.assert_array_equal(out[:, 2], p[:, 2])  # the step with T = 1 is untouched
    for h in range(H):  # broadcasting over (N, H, K) is the per-step (N, K) map
        np.testing.assert_allclose(out[:, h], temper(p[:, h], T[h]), rtol=1e-12)
    # high T flattens towards uniform, low T sharpens towards the arg-max
    assert np.abs(temper(p[:, 0], 20.0) - 0.25).max() < np.abs(p[:, 0] - 0.25).max()
    assert (temper(p[:, 0], 0.05).max(axis=1) >= p[:, 0].max(axis=1) - 1e-12).all()


@pytest.mark.parametrize("call, match", [
    (lambda: temper(np.full((2, 3), 1 / 3), 0.0), "temperatures must be finite and > 0"),
    (lambda: temper(np.full((2, 3), 1 / 3), [1.0, -1.0]), "temperatures must be finite and > 0"),
    (lambda: fit_temperature(np.full((2, 3), 1 / 3), [0, 1, 2]), r"probs must be \(N, K\) and y \(N,\)"),
    (lambda: fit_temperature(np.full((2, 3), 1 / 3), [-1, -1]), "no labeled states"),
    (lambda: fit_temperature(np.full((2, 3), 1 / 3), [0, 3]), "states outside -1..2"),
    (lambda: fit_temperature(np.full((2, 3), 1 / 3), [0, 1], bounds=(1, -1)), "low < high"),
])
def test_pure_functions_reject_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ------------------------------------------------------------------ the wrapper
@pytest.fixture(scope="module")
def split(synthetic_4users):
    ts = synthetic_4users
    return ts.select(users=["B", "C"]), ts.select(users="D"), ts.select(users="E")


@pytest.fixture(scope="module")
def test_windows(split):
    return make_windows(split[2], t_obs=T_OBS, horizon=H)


class Overconfident(StatePredictor):
    """A wrapped state method's forecasts raised to a known power (made over-confident)."""

    def __init__(self, estimator=None, power: float = 3.0):
        self.estimator = estimator
        self.power = power

    def fit(self, train, valid=None):
        self.estimator_ = clone(self.estimator).fit(train, valid)
        self.state_names_ = self.estimator_.state_names_
        return self

    def _predict_states(self, windows, h):
        p = self.estimator_.predict_states(windows, h).probs ** self.power
        return StateForecast(p / p.sum(axis=2, keepdims=True), self.state_names_)


class HMMBoth(HMMPredictor):
    """The HMM forecasting and estimating: a state method that also gives current-frame beliefs."""

    tasks = ("state", "estimate")


class SeededPrior(PriorPredictor):
    seeded = True


METHODS = {"prior": PriorPredictor(), "hmm": HMMPredictor(), "markov": MarkovChainPredictor()}


@pytest.fixture(scope="module")
def fitted(split):
    train, valid, _ = split
    return {(name, ps): TemperatureScaledPredictor(est, per_step=ps, t_obs=T_OBS, horizon=H).fit(train, valid)
            for name, est in METHODS.items() for ps in (True, False)}


@pytest.mark.parametrize("per_step", [True, False])
@pytest.mark.parametrize("name", list(METHODS))
def test_fit_lowers_the_validation_log_loss(fitted, split, name, per_step):
    ts = fitted[name, per_step]
    assert ts.estimator is METHODS[name] and not hasattr(ts.estimator, "state_names_")  # left unfitted
    assert type(ts.estimator_) is type(ts.estimator) and hasattr(ts.estimator_, "state_names_")  # a fitted clone
    T, ll = ts.temperature_, ts.valid_log_loss_
    assert T.shape == (H,) and (T > 0).all() and ll["before"].shape == ll["after"].shape == ll["n"].shape == (H,)
    if per_step:  # each step's own fit: never worse at any step
        assert (ll["after"] <= ll["before"] + 1e-9).all()
    else:  # one T, fitted on every step pooled: never worse pooled
        assert len(set(T)) == 1
        assert np.average(ll["after"], weights=ll["n"]) <= np.average(ll["before"], weights=ll["n"]) + 1e-9
    # the recorded losses are those of the estimator's validation forecasts
    w = make_windows(split[1], t_obs=T_OBS, horizon=H)
    p = ts.estimator_.predict_states(w, H).probs
    assert ll["n"][0] == (w.future_states[:, 0] >= 0).sum()
    assert ll["after"][0] == pytest.approx(tempered_log_loss(p[:, 0], w.future_states[:, 0], T[0]))


@pytest.mark.parametrize("name", list(METHODS))
def test_forecasts_are_the_tempered_estimator_forecasts(fitted, test_windows, name):
    ts = fitted[name, True]
    fc, raw = ts.predict_states(test_windows, H), ts.estimator_.predict_states(test_windows, H)
    assert isinstance(fc, StateForecast) and fc.probs.shape == (len(test_windows), H, 8)
    assert (fc.probs >= 0).all() and np.allclose(fc.probs.sum(axis=2), 1.0)
    assert fc.state_names == raw.state_names == ts.state_names_
    np.testing.assert_allclose(fc.probs, temper(raw.probs, ts.temperature_))
    np.testing.assert_array_equal(fc.labels(), raw.labels())  # the arg-max never moves
    acc = [r["value"] for r in state_scores(test_windows, fc) if r["metric"] == "accuracy"]
    assert acc == [r["value"] for r in state_scores(test_windows, raw) if r["metric"] == "accuracy"]
    # a shorter horizon is the first steps; predict() is predict_states for a state method
    np.testing.assert_allclose(ts.predict_states(test_windows, 2).probs, fc.probs[:, :2])
    np.testing.assert_allclose(ts.predict(test_windows, H).probs, fc.probs)
    with pytest.raises(ValueError, match=f"horizon {H + 1} > the {H} steps whose temperatures were fitted"):
        ts.predict_states(test_windows, H + 1)


def test_a_fitted_wrapper_pickles(fitted, test_windows):
    ts = fitted["hmm", True]
    again = pickle.loads(pickle.dumps(ts))
    np.testing.assert_array_equal(again.predict_states(test_windows, H).probs, ts.predict_states(test_windows, H).probs)


def test_an_overconfident_method_gets_its_power_back(split, fitted):
    # softmax(log(p^3) / T) = softmax(log p / (T / 3)): three times the temperature, to the optimiser's tolerance
    train, valid, _ = split
    ts = TemperatureScaledPredictor(Overconfident(PriorPredictor(), 3.0), t_obs=T_OBS, horizon=H).fit(train, valid)
    np.testing.assert_allclose(ts.temperature_, 3.0 * fitted["prior", True].temperature_, rtol=1e-3)
    assert (ts.temperature_ > 2.5).all()
    assert (ts.valid_log_loss_["after"] < ts.valid_log_loss_["before"] - 0.01).all()


def test_scikit_learn_meta_estimator_conventions():
    est = HMMPredictor(emission_weight=0.3)
    ts = TemperatureScaledPredictor(est, per_step=False, t_obs=12, horizon=7)
    assert ts.estimator is est  # stored unchanged
    assert ts.get_params(deep=False) == {"estimator": est, "per_step": False, "t_obs": 12, "horizon": 7}
    assert ts.get_params()["estimator__emission_weight"] == 0.3
    twin = clone(ts)
    assert twin.estimator is not est and twin.get_params()["estimator__emission_weight"] == 0.3
    assert twin.set_params(estimator__alpha=0.5, horizon=3).estimator.alpha == 0.5 and twin.horizon == 3
    assert repr(ts).startswith("TemperatureScaledPredictor(estimator=HMMPredictor(emission_weight=0.3)")


def test_predictor_attributes_are_the_estimators():
    assert TemperatureScaledPredictor(PriorPredictor()).tasks == ("state",)
    assert TemperatureScaledPredictor(JointFake()).tasks == ("trajectory", "state")
    assert TemperatureScaledPredictor(HMMBoth()).tasks == ("state", "estimate")
    assert TemperatureScaledPredictor(PersistOraclePredictor()).oracle
    assert not TemperatureScaledPredictor(PriorPredictor()).oracle
    assert TemperatureScaledPredictor(SeededPrior()).seeded
    assert not TemperatureScaledPredictor(PriorPredictor()).seeded


def test_trajectories_and_current_beliefs_pass_through(split, test_windows):
    train, valid, test = split
    joint = TemperatureScaledPredictor(JointFake(random_state=0), t_obs=T_OBS, horizon=H).fit(train, valid)
    traj = joint.predict_trajectory(test_windows, H)
    np.testing.assert_array_equal(traj.mean, joint.estimator_.predict_trajectory(test_windows, H).mean)
    both = joint.predict(test_windows, H)
    assert isinstance(both, JointForecast)
    np.testing.assert_allclose(both.states.probs, joint.predict_states(test_windows, H).probs)

    hmm = TemperatureScaledPredictor(HMMBoth(), t_obs=T_OBS, horizon=H).fit(train, valid)
    inner = hmm.estimator_
    np.testing.assert_array_equal(hmm.estimate(test_windows), inner.estimate(test_windows))
    np.testing.assert_array_equal(hmm.predict_current(test_windows), inner.predict_current(test_windows))
    np.testing.assert_array_equal(hmm.filter_trial(test[0]), inner.filter_trial(test[0]))
    assert not np.allclose(hmm.predict_states(test_windows, H).probs, inner.predict_states(test_windows, H).probs)
    with pytest.raises(TypeError, match="does not do 'estimate'"):
        joint.estimate(test_windows)
    with pytest.raises(TypeError, match="does not do 'trajectory'"):
        hmm.predict_trajectory(test_windows, H)


def test_predicting_before_fit_raises(test_windows):
    ts = TemperatureScaledPredictor(HMMBoth())
    for call in (lambda: ts.predict_states(test_windows, 3), lambda: ts.estimate(test_windows),
                 lambda: ts.filter_trial(test_windows.trials[0])):
        with pytest.raises(NotFittedError):
            call()


@parametrize_with_checks({
    "prior": TemperatureScaledPredictor(PriorPredictor(alpha=0.5), t_obs=T_OBS, horizon=H),
    "hmm": TemperatureScaledPredictor(HMMPredictor(), t_obs=T_OBS, horizon=H),
    "markov-one-T": TemperatureScaledPredictor(MarkovChainPredictor(), per_step=False, t_obs=T_OBS, horizon=H),
    "oracle": TemperatureScaledPredictor(PersistOraclePredictor(), t_obs=T_OBS, horizon=H),
    "joint": TemperatureScaledPredictor(JointFake(random_state=0), t_obs=T_OBS, horizon=H),
    "hmm-estimate": TemperatureScaledPredictor(HMMBoth(), t_obs=T_OBS, horizon=H),
})
def test_conforms(check, small_synthetic):
    check(small_synthetic)


# ------------------------------------------------------------------ bad input
def _unlabeled(ts: TrialSet) -> TrialSet:
    return ts.map(lambda t: t.replace(states=np.full(len(t), -1)))


@pytest.mark.parametrize("make, valid, match", [
    (lambda: TemperatureScaledPredictor(PriorPredictor()), lambda v: None,
     r"needs a validation user: temperature scaling fits its temperatures on the validation user's windows"),
    (lambda: TemperatureScaledPredictor(HMMFilter()), lambda v: v, r"HMMFilter makes none \(tasks=\('estimate',\)\)"),
    (lambda: TemperatureScaledPredictor(HoldPredictor()), lambda v: v, r"HoldPredictor makes none"),
    (lambda: TemperatureScaledPredictor(PriorPredictor(), t_obs=10, horizon=5), _unlabeled,
     r"the validation user\(s\) \['D'\] have no labeled window of t_obs \+ horizon = 15 rows"),
    (lambda: TemperatureScaledPredictor(PriorPredictor(), t_obs=5000, horizon=20), lambda v: v,
     r"the validation user\(s\) \['D'\] have no labeled window of t_obs \+ horizon = 5020 rows"),
    (lambda: TemperatureScaledPredictor(PriorPredictor(), horizon=0), lambda v: v, "horizon must be a whole number"),
])
def test_bad_input_raises_one_line(split, make, valid, match):
    train, v, _ = split
    with pytest.raises(ValueError, match=match) as info:
        make().fit(train, valid(v))
    assert "\n" not in str(info.value)
