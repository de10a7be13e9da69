"""The suite: config resolution, job kinds, determinism, executors, cache, failures, resume."""

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import registry
from benchmarks.cli import main
from benchmarks.config import ConfigError, load_preset, resolve_config
from benchmarks.registry import MethodSpec
from benchmarks.results import read_metrics
from benchmarks.run.suite import plan_run
from dvbase.checks import parametrize_with_checks
from test_suite_fakes import SMALL_CONFIG, CountingPrior, JointFake, NoisyVelocity, SpeedEstimator, fake_methods

@pytest.fixture
def fakes():
    with fake_methods():
        yield


def run_cli(config, out, *extra, methods=("fake-cv", "fake-prior"), report=False):
    # in this process unless extra names --jobs (a later --jobs wins): the fakes count their fits here
    return main(["run", "-q", "--config", config, "--horizons", "1-10", "--out", str(out),
                 "--methods", *methods, "--jobs", "1", *extra] + ([] if report else ["--no-report"]))


@parametrize_with_checks([NoisyVelocity(random_state=0), CountingPrior(random_state=0), SpeedEstimator(),
                          JointFake(random_state=0)], ids=lambda p: type(p).__name__)
def test_fakes_follow_the_protocol(check):
    check()


def test_config_precedence_preset_then_file_then_command_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('preset = "paper"\nseed = 2\nhorizons = "5,10"\n[synthetic]\nn_users = 4\n')
    cfg = resolve_config({"seed": 3}, str(f))
    assert cfg.preset == "paper" and cfg.seed == 3 and cfg.horizons == [5, 10]
    assert cfg.synthetic == {"n_users": 4}  # the file's table replaces the preset's
    assert resolve_config({}).synthetic["image_size"] == 64  # quick preset
    assert resolve_config({"preset": "paper"}).synthetic["image_size"] == 128


def test_the_davincinet_synthetic_config_plans(tmp_path):
    root = Path(__file__).resolve().parents[1]
    cfg = resolve_config({"out": str(tmp_path / "o")}, str(root / "docs" / "davincinet-synthetic.toml"))
    plan = plan_run(cfg, progress=False)  # every override is a hyperparameter of its method
    assert cfg.synthetic["cue_lead_s"] == 1.0 and len(plan.trials) == 24
    assert [f.test_user for f in plan.folds] == ["D", "E", "F"]
    assert plan.method_info["davincinet"]["params"]["scene_input"] == "frames"


def test_every_registry_preset_has_a_file():
    for name in registry.PRESETS:
        p = load_preset(name)
        assert p["t_obs"] == 20 and p["horizons"] == "1-20" and p["dataset"] == "synthetic"


@pytest.mark.parametrize("cli, match", [
    ({"preset": "huge"}, "unknown preset 'huge'; allowed: quick, paper"),
    ({"methods": ["nope"]}, "unknown method 'nope'; allowed: hold"),
    ({"horizons": "3-1"}, "bad --horizons"),
    ({"jobs": 0}, "bad --jobs 0"),
    ({"executor": "spark://x"}, "bad --executor 'spark://x'; allowed: local, dask://HOST:PORT"),
    ({"resume": True}, "--resume needs --out"),
])
def test_resolve_config_rejects_bad_options(cli, match):
    with pytest.raises(ConfigError, match=match.replace("(", r"\(").replace("*", r"\*")):
        resolve_config(cli)


def test_config_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = [unclosed\n")
    with pytest.raises(ConfigError, match="bad.toml is not valid TOML"):
        resolve_config({}, str(bad))
    with pytest.raises(ConfigError, match="does not exist"):
        resolve_config({}, str(tmp_path / "missing.toml"))
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("sed = 1\n")
    with pytest.raises(ConfigError, match=r"unknown option\(s\) \['sed'\]; allowed: dataset"):
        resolve_config({}, str(unknown))


def test_plan_checks_folds_inputs_horizons_and_params(small_config, tmp_path, fakes):
    base = {"horizons": "1-10", "out": str(tmp_path / "o")}
    with pytest.raises(ConfigError, match=r"bad --folds: .*no user\(s\) \['Z'\]; users are \['B', 'C', 'D', 'E'\]"):
        plan_run(resolve_config({**base, "folds": ["B", "Z"]}, small_config))
    with pytest.raises(ConfigError, match="have no trial of t_obs \\+ max horizon = 2020 rows"):
        plan_run(resolve_config({**base, "horizons": "2000"}, small_config))
    registry.register(MethodSpec("fake-video", NoisyVelocity, "needs video", needs=("video",)))
    try:
        with pytest.raises(ConfigError, match="method 'fake-video' needs video, which dataset 'synthetic'"):
            plan_run(resolve_config({**base, "methods": ["fake-video"]}, small_config))
        # without --methods, the methods the data cannot feed are left out
        assert "fake-video" not in plan_run(resolve_config(base, small_config)).methods
    finally:
        registry._REGISTRY.pop("fake-video")
    f = tmp_path / "p.toml"
    f.write_text(SMALL_CONFIG + "\n[method_params.fake-cv]\nbias = 1.0\n")
    with pytest.raises(ConfigError, match=r"method 'fake-cv' has no hyperparameter\(s\) \['bias'\]; it has: bias_mm"):
        plan_run(resolve_config({**base, "methods": ["fake-cv"]}, str(f)))
    f.write_text(SMALL_CONFIG + "cycles_typo = 1\n")
    with pytest.raises(ConfigError, match=r"unknown \[synthetic\] option\(s\) \['cycles_typo'\]"):
        plan_run(resolve_config(base, str(f)))
    assert not (tmp_path / "o").exists()


def test_plan_sets_seed_preset_params_and_overrides(small_config, tmp_path, fakes):
    f = tmp_path / "p.toml"
    f.write_text(SMALL_CONFIG + "\n[method_params.fake-slow]\ndelay_s = 0.0\n")
    plan = plan_run(resolve_config({"out": str(tmp_path / "o"), "seed": 7, "preset": "paper",
                                    "methods": ["fake-cv", "fake-slow", "fake-fail"]}, str(f)))
    params = {j.method: j.params for j in plan.jobs}
    assert params["fake-cv"] == {"bias_mm": 0.1, "random_state": 7}  # paper preset + seed
    assert params["fake-slow"]["delay_s"] == 0.0  # override beats the preset
    assert params["fake-fail"] == {}  # no random_state parameter, none set
    assert len(plan.jobs) == 3 * 4 and len({j.cache_key for j in plan.jobs}) == 12


class Windowed(NoisyVelocity):
    def __init__(self, t_obs=5, horizon=3, random_state=None, progress=True):
        super().__init__(random_state=random_state)
        self.t_obs, self.horizon, self.progress = t_obs, horizon, progress


def test_plan_sets_windows_unless_the_preset_does(small_config, tmp_path, fakes):
    registry.register(MethodSpec("fake-win", Windowed, "window parameters",
                                 presets={"paper": {"t_obs": 8}}))
    try:
        def params(**cli):
            plan = plan_run(resolve_config({"out": str(tmp_path / "o"), "methods": ["fake-win"], "horizons": "1-10",
                                            **cli}, small_config))
            return plan.jobs[0].params

        assert params(jobs=1) == {"t_obs": 20, "horizon": 10, "random_state": 0, "progress": True}
        assert params(preset="paper")["t_obs"] == 8  # the preset's own window wins
        assert params(jobs=2)["progress"] is False  # no training bars from worker processes
    finally:
        registry._REGISTRY.pop("fake-win")


def test_job_kinds_and_samples(small_config, tmp_path, fakes):
    out = tmp_path / "run"
    assert run_cli(small_config, out, methods=("fake-cv", "fake-prior", "fake-est", "fake-joint")) == 0
    rows = read_metrics(out / "metrics.csv")
    tasks = {(r["method"], r["task"]) for r in rows}
    assert tasks == {("fake-cv", "trajectory"), ("fake-prior", "state"), ("fake-est", "estimate"),
                     ("fake-joint", "trajectory"), ("fake-joint", "state")}
    assert {r["horizon_step"] for r in rows if r["task"] == "estimate"} == {0}
    assert {r["horizon_step"] for r in rows if r["task"] == "trajectory"} == set(range(1, 11))
    metrics = {(r["method"], r["metric"]) for r in rows}
    assert ("fake-cv", "coverage95") in metrics and ("fake-joint", "coverage95") not in metrics
    assert {r["fold"] for r in rows} == {"B", "C", "D", "E"}
    # windows are scored on the held-out user's trials only: n equals its window count
    man = json.loads((out / "manifest.json").read_text())
    n_windows = {k: v["n_windows"] for k, v in man["jobs"].items()}
    for r in rows:
        if r["task"] in ("trajectory",) and r["variable"] == "x1":
            assert r["n"] == n_windows[f"{r['method']}/{r['fold']}"]
    s_cv = np.load(out / "samples/fake-cv/B.npz")
    s_joint = np.load(out / "samples/fake-joint/B.npz")
    s_est = np.load(out / "samples/fake-est/B.npz")
    assert s_cv["traj_cov"].shape == (10, 6, 6) and "traj_cov" not in s_joint.files
    assert int(s_cv["traj_t"]) == int(s_joint["traj_t"])  # one sample window for every method
    assert int(s_joint["state_step"]) == 10 and len(s_joint["state_pred"]) == len(s_joint["state_t"])
    assert np.array_equal(s_est["estimate_t"] + 10, s_joint["state_t"])
    assert man["status"] == "complete" and man["failed"] == {} and man["jobs_done"] == 4 * 4
    assert man["method_info"]["fake-cv"]["given"] == {"bias_mm": 0.2, "random_state": 0}
    assert man["method_info"]["fake-cv"]["params"] == {"bias_mm": 0.2, "delay_s": 0.0, "random_state": 0}
    assert man["validation_users"]["B"] in ("C", "D", "E")
    assert "timings_s" in man and "total_s" not in (out / "metrics.csv").read_text()


def test_same_command_twice_gives_identical_metrics_and_the_seed_matters(small_config, tmp_path, fakes):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert run_cli(small_config, a) == 0 and run_cli(small_config, b) == 0
    assert (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()
    assert run_cli(small_config, c, "--seed", "1") == 0
    assert (a / "metrics.csv").read_bytes() != (c / "metrics.csv").read_bytes()


def test_joblib_and_dask_run_the_same_jobs(small_config, tmp_path, fakes):
    from distributed import LocalCluster

    serial, par, dask = tmp_path / "serial", tmp_path / "joblib", tmp_path / "dask"
    methods = ("fake-cv", "fake-prior", "fake-est")
    assert run_cli(small_config, serial, "--jobs", "1", methods=methods) == 0  # --jobs defaults to the cores
    assert run_cli(small_config, par, "--jobs", "2", methods=methods) == 0
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        port = cluster.scheduler_address.rsplit(":", 1)[1]
        assert run_cli(small_config, dask, "--executor", f"dask://127.0.0.1:{port}", methods=methods) == 0
    ref = (serial / "metrics.csv").read_bytes()
    assert (par / "metrics.csv").read_bytes() == ref
    assert (dask / "metrics.csv").read_bytes() == ref
    man = json.loads((dask / "manifest.json").read_text())
    assert man["executor"] == f"dask://127.0.0.1:{port}"
    import os
    assert all(v["pid"] != os.getpid() for v in man["jobs"].values())  # ran on the worker


def test_unreachable_dask_scheduler_is_a_usage_error(small_config, tmp_path, fakes, capsys, monkeypatch):
    import socket

    from benchmarks.run import executors

    with socket.socket() as s:  # a free port with no scheduler behind it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    assert run_cli(small_config, tmp_path / "o", "--executor", f"dask://127.0.0.1:{port}") == 2
    err = capsys.readouterr().err.strip()
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_model_cache_hit_skips_fit(small_config, tmp_path, fakes):
    cache = tmp_path / "cache"
    CountingPrior.fits = 0
    assert run_cli(small_config, tmp_path / "a", "--cache-dir", str(cache), methods=("fake-prior",)) == 0
    assert CountingPrior.fits == 4
    assert run_cli(small_config, tmp_path / "b", "--cache-dir", str(cache), methods=("fake-prior",)) == 0
    assert CountingPrior.fits == 4  # every fit came from the cache
    man = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert {v["cache"] for v in man["jobs"].values()} == {"hit"}
    assert (tmp_path / "a" / "metrics.csv").read_bytes() == (tmp_path / "b" / "metrics.csv").read_bytes()
    # another hyperparameter, another model
    f = tmp_path / "alpha.toml"
    f.write_text(SMALL_CONFIG + "\n[method_params.fake-prior]\nalpha = 3.0\n")
    assert main(["run", "-q", "--config", str(f), "--horizons", "1-10", "--out", str(tmp_path / "c"),
                 "--methods", "fake-prior", "--cache-dir", str(cache), "--no-report", "--jobs", "1"]) == 0
    assert CountingPrior.fits == 8
    assert len(list((cache / "models").glob("*.pkl"))) == 8


def test_a_failing_job_is_recorded_and_the_others_go_on(small_config, tmp_path, fakes, capsys):
    out = tmp_path / "run"
    assert run_cli(small_config, out, methods=("fake-fail", "fake-cv"), report=True) == 1
    man = json.loads((out / "manifest.json").read_text())
    assert list(man["failed"]) == ["fake-fail/C"] and man["status"] == "failed"
    assert "deliberate failure on the fold that holds out user C" in man["failed"]["fake-fail/C"]
    assert "Traceback" in man["failed"]["fake-fail/C"]
    rows = read_metrics(out / "metrics.csv")
    assert {r["fold"] for r in rows if r["method"] == "fake-fail"} == {"B", "D", "E"}
    assert {r["fold"] for r in rows if r["method"] == "fake-cv"} == {"B", "C", "D", "E"}
    assert "fake-fail/C" in (out / "summary.md").read_text()
    assert "deliberate failure" in (out / "run.log").read_text()
    assert "1 of 8 jobs failed (fake-fail/C)" in capsys.readouterr().err


def test_resume_runs_only_the_missing_jobs(small_config, tmp_path, fakes, capsys):
    out = tmp_path / "run"
    assert run_cli(small_config, out) == 0
    ref = (out / "metrics.csv").read_bytes()
    before = json.loads((out / "manifest.json").read_text())["jobs"]
    (out / "jobs" / "fake-cv" / "C.csv").unlink()
    (out / "metrics.csv").unlink()
    assert run_cli(small_config, out, "--resume") == 0
    assert (out / "metrics.csv").read_bytes() == ref
    after = json.loads((out / "manifest.json").read_text())["jobs"]
    assert after["fake-cv/C"]["cache"] == "hit"  # its model was cached by the first run
    assert all(after[k] == before[k] for k in before if k != "fake-cv/C")  # the others were not rerun
    # the same folder without --resume, or with other results options, is refused
    assert run_cli(small_config, out) == 2
    assert "already holds a run; pass --resume" in capsys.readouterr().err
    assert main(["run", "-q", "--config", small_config, "--horizons", "1-5", "--out", str(out),
                 "--methods", "fake-cv", "fake-prior", "--resume", "--no-report"]) == 2
    err = capsys.readouterr().err
    assert "holds a different run (it differs in horizons)" in err and len(err.strip().splitlines()) == 1
    assert (out / "metrics.csv").read_bytes() == ref


def test_perf_emulation_adds_two_users_of_five_copied_trials(synthetic_4users):
    from benchmarks.perf.suite import classical_methods, emulate_full_suturing

    em = emulate_full_suturing(synthetic_4users, n_copies=6)
    assert len(em) == len(synthetic_4users) + 6
    assert em.users() == ("B", "C", "D", "E", "H", "I")
    assert em.summary()["users"]["H"] == 3 and em.summary()["users"]["I"] == 3
    copy, orig = em[len(synthetic_4users)], synthetic_4users[0]
    assert copy.user == "H" and copy.trial_id != orig.trial_id and copy.targets is orig.targets
    assert "hold" in classical_methods() and not any(m.startswith("davincinet") for m in classical_methods())


def test_cache_key_sees_nested_estimators_and_arrays():
    from benchmarks.run.cache import cache_key, canonical

    a = {"estimator": NoisyVelocity(bias_mm=0.1), "w": np.arange(3.0)}
    assert cache_key(a) == cache_key({"estimator": NoisyVelocity(bias_mm=0.1), "w": np.arange(3.0)})
    assert cache_key(a) != cache_key({"estimator": NoisyVelocity(bias_mm=0.2), "w": np.arange(3.0)})
    assert cache_key(a) != cache_key({"estimator": NoisyVelocity(bias_mm=0.1), "w": np.arange(4.0)})
    assert canonical(a)["estimator"]["__class__"] == "test_suite_fakes.NoisyVelocity"


def test_a_method_that_cannot_be_built_fails_its_jobs_only(small_config, tmp_path, fakes):
    registry.register(MethodSpec("fake-broken", NoisyVelocity, "a preset with a wrong name",
                                 presets={"quick": {"no_such_parameter": 1}}))
    try:
        assert run_cli(small_config, tmp_path / "o", methods=("fake-broken", "fake-cv")) == 1
    finally:
        registry._REGISTRY.pop("fake-broken")
    man = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert sorted(man["failed"]) == [f"fake-broken/{u}" for u in "BCDE"]
    assert "no_such_parameter" in man["failed"]["fake-broken/B"]
    assert {r["method"] for r in read_metrics(tmp_path / "o" / "metrics.csv")} == {"fake-cv"}
