"""The conformance checks one at a time: names, one fit per predictor, failures that name the check."""

import numpy as np
import pytest

from dvbase.checks import (CHECKS, ConformanceError, check_predictor, parametrize_with_checks,
                           predictor_checks)
from dvbase.forecast import TrajectoryForecast
from test_suite_fakes import CountingPrior, JointFake, NoisyVelocity, SpeedEstimator


class OraclePrior(CountingPrior):
    """An oracle: the label-reading check does not apply to it."""

    oracle = True


class Peeking(NoisyVelocity):
    """Reads the last future position: only the look-ahead check fails."""

    def predict_trajectory(self, windows, horizon):
        fc = super().predict_trajectory(windows, horizon)
        if windows.horizon:
            return TrajectoryForecast(np.repeat(windows.future_targets[:, -1:], horizon, axis=1), fc.cov,
                                      fc.target_names)
        return fc


class FailingFit(CountingPrior):
    """Raises in fit (after counting it)."""

    def fit(self, train, valid=None):
        type(self).fits += 1
        raise RuntimeError("deliberate")


def _params(mark):
    name, params = mark.args
    assert name == "check"
    return [p.id for p in params], [p.values[0] for p in params]


def test_the_checks_one_by_one_are_check_predictor_in_order(small_synthetic):
    for pred in (NoisyVelocity(random_state=0), CountingPrior(random_state=0), OraclePrior(random_state=0),
                 SpeedEstimator(), JointFake(random_state=0)):
        names = [n for n, _ in predictor_checks(pred)]
        assert names == check_predictor(pred, small_synthetic)
        assert names == [n for n in CHECKS if n in names]
        assert ("no label reading" in names) == (not pred.oracle and pred.tasks != ("trajectory",))
    assert "determinism" not in [n for n, _ in predictor_checks(NoisyVelocity(), check_determinism=False)]


def test_one_fit_per_predictor_for_all_its_checks(small_synthetic):
    CountingPrior.fits = 0
    checks = list(predictor_checks(CountingPrior(random_state=0)))
    for _, check in checks:
        check(small_synthetic)
    assert CountingPrior.fits == 2  # the shared fit and the determinism check's second one
    CountingPrior.fits = 0
    checks[3][1](small_synthetic)  # after a full round the shared fit was let go: a new round fits again
    checks[4][1](small_synthetic)
    assert CountingPrior.fits == 1


def test_a_failing_check_is_named_and_the_others_pass(small_synthetic):
    failed = {}
    for name, check in predictor_checks(Peeking(random_state=0)):
        try:
            check(small_synthetic)
        except ConformanceError as e:
            failed[name] = str(e)
    assert list(failed) == ["no look-ahead"]
    assert failed["no look-ahead"].startswith("Peeking: check 'no look-ahead' failed: changing rows after t =")
    with pytest.raises(ConformanceError, match="check 'no look-ahead'"):
        check_predictor(Peeking(random_state=0), small_synthetic)


def test_a_fit_that_raises_is_tried_once(small_synthetic):
    FailingFit.fits = 0
    results = {}
    for name, check in predictor_checks(FailingFit(), check_determinism=False):
        try:
            check(small_synthetic)
            results[name] = "ok"
        except RuntimeError as e:
            results[name] = str(e)
    assert results["clone"] == results["not fitted"] == "ok"
    assert all(results[n] == "deliberate" for n in ("fit returns self", "shapes", "no look-ahead"))
    assert FailingFit.fits == 1


def test_parametrize_with_checks_gives_one_item_per_check():
    preds = [NoisyVelocity(random_state=0), OraclePrior()]
    ids, checks = _params(parametrize_with_checks(preds))
    assert ids[:2] == ["NoisyVelocity(random_state=0)-clone", "NoisyVelocity(random_state=0)-not-fitted"]
    assert "NoisyVelocity(random_state=0)-no-look-ahead" in ids
    assert "OraclePrior()-determinism" in ids and "OraclePrior()-no-label-reading" not in ids
    assert len(ids) == len(set(ids)) == 7 + 7 and all(callable(c) for c in checks)
    ids, _ = _params(parametrize_with_checks({"cv": NoisyVelocity()}, check_determinism=False))
    assert ids == [f"cv-{n.replace(' ', '-')}" for n in CHECKS[:6]]
    ids, _ = _params(parametrize_with_checks([NoisyVelocity()], ids=lambda p: "nv"))
    assert ids[0] == "nv-clone"
    with pytest.raises(ValueError, match="2 ids for 1 predictors"):
        parametrize_with_checks([NoisyVelocity()], ids=["a", "b"])


@parametrize_with_checks({"joint": JointFake(random_state=0)})
def test_the_decorator_runs_on_the_fixture_data(check, small_synthetic):
    check(small_synthetic)
