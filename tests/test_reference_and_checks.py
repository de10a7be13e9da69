import numpy as np
import pytest
from sklearn.exceptions import NotFittedError
from sklearn.utils.validation import check_is_fitted

from dvbase.checks import ConformanceError, check_predictor, parametrize_with_checks
from dvbase.data import make_windows
from dvbase.forecast import StateForecast, StatePredictor, TrajectoryForecast, TrajectoryPredictor
from dvbase.reference import HoldPredictor, PersistOraclePredictor, PriorPredictor


@parametrize_with_checks([HoldPredictor(), HoldPredictor(spread="gaussian"), PriorPredictor(alpha=0.5),
                          PersistOraclePredictor()])
def test_reference_predictors_conform(check, small_synthetic):
    check(small_synthetic)


def test_hold_repeats_last_position(small_synthetic):
    w = make_windows(small_synthetic, t_obs=5, horizon=4)
    fc = HoldPredictor().fit(small_synthetic).predict(w, 4)
    assert fc.cov is None and fc.mean.shape == (len(w), 4, 6)
    np.testing.assert_array_equal(fc.mean[:, 3], w.targets[:, -1])


def test_persist_oracle_reads_the_label(small_synthetic):
    w = make_windows(small_synthetic, t_obs=5, horizon=3)
    fc = PersistOraclePredictor().fit(small_synthetic).predict(w, 3)
    lab = w.states[:, -1] >= 0
    np.testing.assert_array_equal(fc.labels()[lab, 2], w.states[lab, -1])
    p = PriorPredictor().fit(small_synthetic).predict(w, 3)
    np.testing.assert_allclose(p.probs[0, 0].sum(), 1.0)
    assert p.probs[0, 0].argmax() == np.argmax(small_synthetic.state_counts())


# ------------------------------------------------ the checker catches broken predictors
class Fitted:
    def fit(self, train, valid=None):
        self.names_ = tuple(train.target_names)
        return self


class PeekingPredictor(Fitted, TrajectoryPredictor):
    """Cheats: reads the future targets."""

    def predict_trajectory(self, windows, horizon):
        check_is_fitted(self)
        return TrajectoryForecast(np.array(windows.future_targets[:, :horizon]), None, self.names_)


class WholeTrialPredictor(Fitted, TrajectoryPredictor):
    """Cheats subtly: reads the trial's mean position over all rows."""

    def predict_trajectory(self, windows, horizon):
        check_is_fitted(self)
        m = np.stack([windows.trials[int(k)].targets.mean(axis=0) for k in windows.trial_index])
        return TrajectoryForecast(np.repeat(m[:, None], horizon, axis=1), None, self.names_)


class RandomPredictor(Fitted, TrajectoryPredictor):
    def predict_trajectory(self, windows, horizon):
        check_is_fitted(self)
        return TrajectoryForecast(np.random.normal(size=(len(windows), horizon, 6)), None, self.names_)


class LabelReader(StatePredictor):
    """A non-oracle that reads the observed labels."""

    def fit(self, train, valid=None):
        self.K_ = train.n_states
        return self

    def predict_states(self, windows, horizon):
        check_is_fitted(self)
        p = np.full((len(windows), horizon, self.K_), 1.0 / self.K_)
        p[windows.states[:, -1] >= 0] = np.eye(self.K_)[0]
        return StateForecast(p)


class NoSelf(HoldPredictor):
    def fit(self, train, valid=None):
        super().fit(train)
        return None


class BadInit(HoldPredictor):
    def __init__(self, scale=1.0):
        self.scale = scale * 2


@pytest.mark.parametrize("pred, check", [
    (PeekingPredictor(), "no look-ahead"),
    (WholeTrialPredictor(), "no look-ahead"),
    (RandomPredictor(), "batch independence"),
    (LabelReader(), "no label reading"),
    (NoSelf(), "fit returns self"),
    (BadInit(), "clone"),
])
def test_checker_catches(pred, check, small_synthetic):
    with pytest.raises(ConformanceError, match=f"check '{check}'"):
        check_predictor(pred, small_synthetic)


def test_the_reference_predictors_get_the_base_class_checks(small_synthetic):
    tr = small_synthetic[0]
    w = make_windows(small_synthetic, t_obs=5, horizon=3)
    TrialSet = type(small_synthetic)
    renamed = tr.replace(target_names=tuple("abcdef"))
    other_targets = make_windows(TrialSet([renamed], "other", small_synthetic.state_names), t_obs=5, horizon=3)
    states = [f"S{k}" for k in range(small_synthetic.n_states)]
    other_states = make_windows(TrialSet([tr], "other", states), t_obs=5, horizon=3)
    hold = HoldPredictor().fit(small_synthetic)
    with pytest.raises(ValueError, match=r"HoldPredictor was fitted on targets .* \(of 'other'\) have"):
        hold.predict(other_targets, 3)
    with pytest.raises(ValueError, match="horizon must be a whole number >= 1"):
        hold.predict(w, 0)
    with pytest.raises(ValueError, match="no windows to forecast"):
        hold.predict(w.subset(np.array([], dtype=int)), 3)
    for pred in (PriorPredictor(), PersistOraclePredictor()):
        with pytest.raises(ValueError, match=rf"{type(pred).__name__} was fitted on states"):
            pred.fit(small_synthetic).predict(other_states, 3)


def test_unfitted_predict_raises():
    with pytest.raises(NotFittedError):
        HoldPredictor().predict_trajectory(None, 3)
