import csv
import json
import subprocess
import sys

import pytest

from benchmarks.cli import main


def test_run_writes_tidy_metrics_and_manifest(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "-q", "--methods", "hold", "prior", "persist-oracle", "--horizons", "5,10",
               "--folds", "B,C", "--out", str(out)])
    assert rc == 0
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["dataset", "method", "task", "fold", "horizon_step", "horizon_s", "variable",
                             "metric", "value", "n"]
    assert {r["fold"] for r in rows} == {"B", "C"} and {r["horizon_step"] for r in rows} == {"5", "10"}
    assert {r["method"] for r in rows} == {"hold", "prior", "persist-oracle"}
    man = json.loads((out / "manifest.json").read_text())
    assert man["failed"] == {} and man["dataset"]["fingerprint"] and man["versions"]["numpy"]
    assert "hold" in (out / "summary.md").read_text()
    assert "results in" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["run", "--methods", "nope"], "unknown method 'nope'; allowed: hold"),
    (["run", "--preset", "huge"], "unknown preset 'huge'; allowed: quick, paper"),
    (["run", "--dataset", "mystery"], "unknown dataset 'mystery'; allowed: synthetic"),
    (["run", "--dataset", "jigsaws:/nonexistent"], "cannot load dataset 'jigsaws:/nonexistent'"),
    (["run", "--horizons", "5-1"], "bad --horizons"),
    (["run", "--horizons", "0-3"], "bad --horizons"),
    (["run", "--horizons", "1-5000"], "have no trial of t_obs + max horizon"),
    (["run", "--folds", "B,Z"], "bad --folds: synthetic: no user(s) ['Z']; users are ['B', 'C'"),
    (["run", "--config", "/nonexistent/c.toml"], "config file /nonexistent/c.toml does not exist"),
    (["run", "--jobs", "0"], "bad --jobs 0; allowed"),
    (["run", "--jobs", "two"], "argument --jobs: invalid int value: 'two'"),
    (["run", "--executor", "ray://x"], "bad --executor 'ray://x'; allowed: local, dask://HOST:PORT"),
    (["run", "--bogus"], "unrecognized arguments: --bogus"),
    (["run", "--resume"], "--resume needs --out"),
    (["perf", "nothing"], "unknown perf target"),
])
def test_bad_arguments_exit_2_with_one_line(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a default results folder would land here
    out = [] if argv[0] != "run" or "--resume" in argv else ["--out", str(tmp_path / "x")]
    assert main(argv + out) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_unreadable_config_file_is_a_usage_error(tmp_path, capsys):
    bad = tmp_path / "c.toml"
    bad.write_text("methods = [\"hold\"\n")
    assert main(["run", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"config file {bad} is not valid TOML" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_data_check_synthetic(capsys):
    assert main(["data", "check", "synthetic"]) == 0
    out = capsys.readouterr().out
    assert "24 over 8 users" in out and "8 classes" in out and "10 Hz" in out


def test_data_synth_then_check(tmp_path, capsys):
    assert main(["data", "synth", str(tmp_path), "--users", "2", "--trials-per-user", "1",
                 "--image-size", "32", "-q"]) == 0
    assert main(["data", "check", str(tmp_path / "Synthetic")]) == 0
    out = capsys.readouterr().out
    assert "2 over 2 users" in out and "clutch" in out


@pytest.mark.jigsaws
def test_data_check_jigsaws(jigsaws_path, capsys):
    assert main(["data", "check", str(jigsaws_path)]) == 0
    out = capsys.readouterr().out
    assert "10 classes" in out and "10 Hz" in out and "(mm, camera frame)" in out


def test_console_entry_point_lists_methods():
    r = subprocess.run([sys.executable, "-m", "benchmarks.cli", "methods"], capture_output=True, text=True)
    assert r.returncode == 0 and "persist-oracle" in r.stdout and "ORACLE" in r.stdout
    lines = {ln.split()[0]: ln for ln in r.stdout.splitlines() if ln.strip()}
    assert "[per seed]" in lines["gru"] and "[per seed]" not in lines["kf-singer"]
