"""The calibration wrappers in the registry and the suite: conformal(NAME), temperature(NAME)."""

import numpy as np
import pytest

from benchmarks import registry
from benchmarks.cli import main
from benchmarks.config import ConfigError, resolve_config
from benchmarks.results import read_metrics
from benchmarks.run.suite import plan_run
from dvbase.conformal import ConformalPredictor
from dvbase.temperature import TemperatureScaledPredictor


def test_a_wrapper_name_makes_a_spec_around_the_registered_method():
    spec = registry.get("conformal(kf-singer)")
    assert spec.inner == "kf-singer" and spec.factory is ConformalPredictor
    assert spec.tasks == registry.get("kf-singer").tasks and not spec.oracle
    assert registry.get("conformal(kf-singer)") is spec
    pred = spec.make("quick")
    assert isinstance(pred, ConformalPredictor) and pred.estimator.model == "singer"
    assert pred.calibration == "cross"  # one validation user undercovers a new one (docs/calibration.md)
    t = registry.get("temperature(hsmm)")
    assert t.factory is TemperatureScaledPredictor and "state" in t.tasks
    assert registry.get("conformal(gru)").per_seed and not registry.get("conformal(hold)").per_seed
    assert not any("(" in n for n in registry.names())  # a run of every method does not grow by its wrappers


@pytest.mark.parametrize("name, match", [
    ("conformal(hsmm)", "'hsmm' makes no trajectory forecasts"),
    ("temperature(kf-cv)", "'kf-cv' makes no state forecasts"),
    ("wrap(hold)", "unknown method 'wrap\\(hold\\)'.*conformal\\(NAME\\), temperature\\(NAME\\)"),
    ("conformal(nope)", "unknown method 'nope'"),
])
def test_a_bad_wrapper_name_is_a_clear_error(name, match):
    with pytest.raises(KeyError, match=match):
        registry.get(name)
    with pytest.raises(ConfigError, match=match):
        resolve_config({"methods": [name]})


@pytest.mark.parametrize("level", [0, 1, 1.5, -0.1, "high"])
def test_a_conformal_level_outside_0_1_is_rejected_at_configuration_time(tmp_path, level):
    f = tmp_path / "c.toml"
    value = f'"{level}"' if isinstance(level, str) else level
    f.write_text(f'methods = ["conformal(hold)"]\n[method_params."conformal(hold)"]\nlevel = {value}\n')
    with pytest.raises(ConfigError, match=r"level must be a number in \(0, 1\)"):
        resolve_config({}, str(f))


def test_the_wrapped_method_gets_the_run_settings_and_each_seed(small_config, tmp_path):
    cfg = resolve_config({"methods": ["conformal(gru)", "gru"], "seeds": [0, 1], "horizons": "1-10",
                          "out": str(tmp_path / "o"),
                          "method_params": {"gru": {"epochs": 1}, "conformal(gru)": {"level": 0.9}}},
                         small_config)
    plan = plan_run(cfg, progress=False)
    jobs = [j for j in plan.jobs if j.method == "conformal(gru)"]
    assert sorted({j.seed for j in jobs}) == [0, 1]
    for j in jobs:
        est = j.params["estimator"]
        assert j.params["level"] == 0.9 and j.params["horizon"] == 10 and j.params["t_obs"] == cfg.t_obs
        assert est.random_state == j.seed and est.epochs == 1 and est.horizon == 10
    plain = {(j.fold, j.seed): j.cache_key for j in plan.jobs if j.method == "gru"}
    assert all(j.cache_key != plain[(j.fold, j.seed)] for j in jobs)


def test_a_run_scores_the_wrappers_and_draws_the_calibration_figures(small_config, tmp_path):
    out = tmp_path / "run"
    rc = main(["run", "-q", "--config", small_config, "--horizons", "1-10", "--out", str(out),
               "--methods", "hold", "hold-gauss", "conformal(hold)", "conformal(hold-gauss)", "prior",
               "temperature(prior)"])
    assert rc == 0
    rows = read_metrics(out / "metrics.csv")
    by = {}
    for r in rows:
        by.setdefault(r["method"], set()).add((r["metric"], r["variable"]))
    # hold has no spread and is not scored as if it had one; its conformal wrapper has regions
    assert not any(m in {"crps", "energy", "coverage95"} for m, _ in by["hold"])
    for m in ("conformal(hold)", "conformal(hold-gauss)", "hold-gauss"):
        assert {("coverage95", "arm1"), ("energy", "arm2"), ("crps", "x1")} <= by[m]
    assert {("ece", "state"), ("log_loss", "state")} <= by["temperature(prior)"]
    # tempering never changes which state is predicted
    acc = {m: [r["value"] for r in rows if r["method"] == m and r["metric"] == "accuracy"]
           for m in ("prior", "temperature(prior)")}
    np.testing.assert_allclose(acc["prior"], acc["temperature(prior)"])
    figs = {p.name for p in (out / "figures").glob("*.png")}
    assert {"fig_coverage_levels.png", "fig_coverage_horizon.png", "fig_state_reliability.png",
            "fig_conformal_sample.png"} <= figs
