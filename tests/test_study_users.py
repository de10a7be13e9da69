"""``dvbench study users``: nested user subsets, one record per job, resume, the suite's MAE, usage errors.

One study on the suite tests' small synthetic set (4 users B-E, so each fold trains on
2 users and validates on 1) is run once for the module and read by the tests below.
"""

import csv
import json

import numpy as np
import pytest
from test_suite_fakes import SMALL_CONFIG, fake_methods

import benchmarks.studies.users as su
from benchmarks.cli import main
from benchmarks.config import resolve_config
from benchmarks.results import read_metrics
from dvbase.data import leave_one_user_out

METHODS = ("hold", "kf-cv", "gru")
FOLDS = ("B", "C")


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _records(out):
    return {p.relative_to(out / "jobs").as_posix(): json.loads(p.read_text())
            for p in sorted((out / "jobs").rglob("*.json"))}


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "small.toml"
    path.write_text(SMALL_CONFIG)
    return str(path)


@pytest.fixture(scope="module")
def study(config_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "users"
    rc = main(["study", "users", "-q", "--config", config_file, "--methods", *METHODS, "--folds", ",".join(FOLDS),
               "--out", str(out)])
    assert rc == 0
    return out


def test_writes_csv_table_and_figure(study):
    rows = _read_csv(study / "users.csv")
    assert list(rows[0]) == ["method", "fold", "seed", "n_users", "horizon_s", "mae"]
    # 3 methods x 2 folds x 1 seed x n = 1, 2 x 3 horizons
    assert len(rows) == len(METHODS) * len(FOLDS) * 1 * 2 * 3
    assert {r["horizon_s"] for r in rows} == {"0.5", "1.0", "2.0"}
    assert {r["seed"] for r in rows if r["method"] == "gru"} == {"0"}  # learned: once per seed
    assert {r["seed"] for r in rows if r["method"] != "gru"} == {""}  # classical: once
    assert all(np.isfinite(float(r["mae"])) and float(r["mae"]) > 0 for r in rows)
    md = (study / "users.md").read_text()
    for label in ("hold", "kf-cv", "gru (1 seed)"):
        for n in (1, 2):
            assert f"| {label} | {n} | " in md
    assert (study / "figures" / "users.png").read_bytes()[:4] == b"\x89PNG"


def test_subsets_are_nested_and_never_hold_the_validation_or_test_user(study, config_file):
    recs = _records(study)
    assert len(recs) == len(METHODS) * len(FOLDS) * 2
    trials = su.load_config_trials(resolve_config({}, config_file))
    folds = {f.test_user: f for f in leave_one_user_out(trials, validation=True, seed=0)}
    for rec in recs.values():
        fold = folds[rec["fold"]]
        assert rec["valid_user"] == fold.valid_user  # the suite's validation user
        assert rec["fold"] not in rec["train_users"] and rec["valid_user"] not in rec["train_users"]
        assert len(rec["train_users"]) == rec["n_users"]
    for fold in FOLDS:
        by_n = {r["n_users"]: r["train_users"] for r in recs.values() if r["fold"] == fold}
        assert by_n[2][:1] == by_n[1] and set(by_n[2]) == set(folds[fold].train.users())
        # every method of a fold trains on the same users
        assert len({tuple(r["train_users"]) for r in recs.values() if r["fold"] == fold and r["n_users"] == 1}) == 1


def test_the_fit_sees_only_its_subset(config_file, tmp_path, monkeypatch):
    seen = []

    def spy(job, data, cache_dir=None):
        seen.append((job.fold, data.train.users(), data.valid.users(), data.test.users()))
        return run_job(job, data, cache_dir)

    run_job = su.run_job
    monkeypatch.setattr(su, "run_job", spy)
    config = resolve_config({"methods": ["hold"], "out": str(tmp_path / "s"), "jobs": 1}, config_file)  # in-process
    out, failed = su.execute_study(su.plan_study(config, progress=False))
    assert not failed and len(seen) == 4 * 2  # 4 folds x n = 1, 2
    for fold, train, valid, test in seen:
        assert test == (fold,) and not set(train) & {fold, *valid} and len(valid) == 1


def test_hold_and_kf_cv_match_the_suite_at_full_n(study, config_file, tmp_path):
    suite = tmp_path / "run"
    assert main(["run", "-q", "--config", config_file, "--methods", "hold", "kf-cv", "--folds", "B",
                 "--horizons", "5,10,20", "--no-report", "--out", str(suite)]) == 0
    metrics = read_metrics(suite / "metrics.csv")
    targets = ("x1", "y1", "z1", "x2", "y2", "z2")
    ours = {(r["method"], float(r["horizon_s"])): float(r["mae"]) for r in _read_csv(study / "users.csv")
            if r["fold"] == "B" and r["n_users"] == "2"}
    for method in ("hold", "kf-cv"):
        for step, secs in ((5, 0.5), (10, 1.0), (20, 2.0)):
            theirs = np.mean([r["value"] for r in metrics if r["method"] == method and r["fold"] == "B"
                              and r["horizon_step"] == step and r["metric"] == "mae" and r["variable"] in targets])
            assert ours[(method, secs)] == pytest.approx(theirs, rel=1e-12, abs=0)


def test_resume_runs_and_writes_no_job(study, config_file, monkeypatch, capsys):
    before = {p: p.stat().st_mtime_ns for p in (study / "jobs").rglob("*") if p.is_file()}
    csv_before = (study / "users.csv").read_bytes()

    def no_fit(*args, **kwargs):
        raise AssertionError("a finished job ran again")

    monkeypatch.setattr(su, "run_job", no_fit)
    assert main(["study", "users", "-q", "--config", config_file, "--methods", *METHODS, "--folds", ",".join(FOLDS),
                 "--out", str(study), "--resume"]) == 0
    after = {p: p.stat().st_mtime_ns for p in (study / "jobs").rglob("*") if p.is_file()}
    assert after == before and (study / "users.csv").read_bytes() == csv_before
    assert "users.csv" in capsys.readouterr().out


def test_a_failing_job_is_recorded_and_the_others_go_on(config_file, tmp_path, capsys):
    out = tmp_path / "s"
    with fake_methods():  # fake-fail raises in fit when user C is in neither train nor valid
        rc = main(["study", "users", "-q", "--config", config_file, "--methods", "hold", "fake-fail",
                   "--folds", "C", "--out", str(out)])
    assert rc == 1
    assert "jobs failed (fake-fail/C/n1, fake-fail/C/n2)" in capsys.readouterr().err
    rec = json.loads((out / "jobs" / "fake-fail" / "C@n1.json").read_text())
    assert "deliberate failure" in rec["error"] and "mae" not in rec
    rows = _read_csv(out / "users.csv")
    assert {r["method"] for r in rows} == {"hold"} and len(rows) == 2 * 3
    assert set(json.loads((out / "study.json").read_text())["failed"]) == {"fake-fail/C/n1", "fake-fail/C/n2"}


@pytest.mark.parametrize("argv, match", [
    (["--methods", "nope"], "unknown method 'nope'; allowed: hold"),
    (["--methods", "hold", "prior"], "method(s) ['prior'] make no trajectory forecasts"),
    (["--seeds", "1,1"], "bad --seeds '1,1': seed 1 is given twice"),
    (["--seeds", "x"], "bad --seeds 'x'"),
    (["--max-users", "0"], "bad --max-users 0"),
    (["--max-users", "two"], "argument --max-users: invalid int value: 'two'"),
    (["--folds", "Z"], "bad --folds: synthetic: no user(s) ['Z']"),
    (["--preset", "huge"], "unknown preset 'huge'"),
    (["--resume"], "--resume needs --out"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(argv, match, config_file, tmp_path, monkeypatch,
                                                              capsys):
    monkeypatch.chdir(tmp_path)  # a default study folder would land here
    out = [] if "--resume" in argv else ["--out", str(tmp_path / "x")]
    assert main(["study", "users", "--config", config_file, *argv, *out]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_a_folder_with_a_study_needs_resume(study, config_file, capsys):
    assert main(["study", "users", "--config", config_file, "--methods", "hold", "--out", str(study)]) == 2
    err = capsys.readouterr().err.strip()
    assert "already holds a study; pass --resume" in err and len(err.splitlines()) == 1


def test_resume_refuses_a_different_study(study, config_file, capsys):
    assert main(["study", "users", "--config", config_file, "--preset", "paper", "--methods", "hold",
                 "--out", str(study), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds a different study (it differs in preset)" in err and len(err.splitlines()) == 1


def test_parallel_jobs_give_the_same_csv(study, config_file, tmp_path):
    out = tmp_path / "par"
    rc = main(["study", "users", "-q", "--config", config_file, "--methods", *METHODS, "--folds", ",".join(FOLDS),
               "--out", str(out), "--jobs", "2"])
    assert rc == 0
    assert (out / "users.csv").read_text() == (study / "users.csv").read_text()
