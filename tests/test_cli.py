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


def _one_line_error(capsys) -> str:
    """The one line a bad invocation printed on stderr (nothing on stdout)."""
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.endswith("\n") and err.startswith("dvbench: error: "), err
    return err.strip()


@pytest.mark.parametrize("argv, match", [
    (["run", "--methods"], "--methods needs at least one method name"),
    (["run", "--methods", ","], "--methods needs at least one method name"),
    (["run", "--folds"], "--folds needs at least one held-out user"),
    (["run", "--device", "tpu"], "bad --device 'tpu': not a torch device; allowed here: cpu"),
    (["run", "--device", ""], "bad --device ''"),
    (["run", "--seed", "-1"], "bad --seed -1; allowed: a whole number 0..4294967295"),
    (["run", "--out", "FILE"], "bad --out"),
    (["run", "--out", "FILE/sub"], "is a file, not a folder"),
    (["run", "--cache-dir", "FILE"], "bad --cache-dir"),
    (["study", "users", "--methods"], "--methods needs at least one method name"),
    (["study", "users", "--folds"], "--folds needs at least one held-out user"),
    (["study", "users", "--device", "tpu"], "bad --device 'tpu'"),
    (["study", "users", "--out", "FILE"], "bad --out"),
    (["windows", "export", "--folds"], "--folds needs at least one held-out user"),
    (["windows", "export", "--rate-hz", "nan"], "argument --rate-hz: invalid value 'nan'"),
    (["windows", "export", "--seed", "-1"], "bad --seed -1"),
    (["score", "SUB", "--methods"], "--methods needs at least one method of the --against run"),
    (["score", "missing.csv"], "submission missing.csv does not exist"),
    (["score", "SUB", "--out", "FILE"], "bad --out"),
    (["report", "missing"], "missing has no metrics.csv"),
    (["report", "missing", "--seed", "-1"], "argument --seed: invalid value '-1'"),
    (["data", "check", "jigsaws:missing"], "missing does not exist; give a JIGSAWS task folder"),
    (["data", "check", "table:missing.toml"], "missing.toml does not exist; give a table spec"),
    (["data", "check", "jigsaws:FILE"], "is not a JIGSAWS task folder"),
    (["data", "check", "missing"], "unknown dataset 'missing'"),
    (["data", "check", "synthetic", "--rate-hz", "0"], "argument --rate-hz: invalid value '0'"),
    (["data", "synth", "OUT", "--users", "0"], "argument --users: invalid value '0'; allowed: a whole number >= 1"),
    (["data", "synth", "OUT", "--users", "99"], "argument --users: invalid value '99'; allowed: a whole number 1..8"),
    (["data", "synth", "OUT", "--trials-per-user", "0"], "argument --trials-per-user: invalid value '0'"),
    (["data", "synth", "OUT", "--seed", "-1"], "argument --seed: invalid value '-1'"),
    (["data", "synth", "OUT", "--image-size", "16"], "argument --image-size: invalid value '16'; allowed: a whole "
                                                     "number >= 32"),
    (["data", "synth", "FILE"], "is a file, not a folder"),
    (["data"], "choose a subcommand: check, synth"),
    (["study"], "choose a subcommand: users"),
    (["windows"], "choose a subcommand: export"),
])
def test_every_bad_invocation_exits_2_with_one_line_before_writing(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a default results folder would land here
    (tmp_path / "FILE").write_text("a file where a folder is needed\n")
    (tmp_path / "SUB.csv").write_text("fold,window\n")  # read by nothing: the options fail first
    argv = [{"SUB": "SUB.csv"}.get(a, a) for a in argv]
    if argv[0] in ("run", "study", "score") and argv != ["study"] and "--out" not in argv \
            and "--cache-dir" not in argv:
        argv += ["--out", "out"]
    if argv[:2] == ["windows", "export"]:
        argv += ["--out", "out/w.csv"]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    assert match in _one_line_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no --out / OUT folder, nothing written


def test_device_is_checked_before_the_run(capsys, tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    assert main(["run", "--device", "cuda", "--methods", "hold", "--out", str(tmp_path / "o")]) == 2
    assert "bad --device 'cuda': torch" in _one_line_error(capsys) and not (tmp_path / "o").exists()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert main(["run", "--device", "cuda:3", "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert "this machine has 1 CUDA device(s); allowed here: cpu, cuda, cuda:0" in err
    assert not (tmp_path / "o").exists()

    from benchmarks.config import check_device, resolve_config

    assert check_device("cuda:0") == "cuda:0" and check_device("cpu") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    # the workers of a Dask cluster have their own devices: the string is only parsed
    assert resolve_config({"device": "cuda:1", "executor": "dask://host:8786"}).device == "cuda:1"
    f = tmp_path / "c.toml"
    f.write_text('device = "tpu"\n')
    assert main(["study", "users", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert f"config file {f}: bad device 'tpu'" in _one_line_error(capsys)
    assert resolve_config({}, str(f), device_check=False).device == "tpu"  # windows export fits nothing


def test_cpu_device_needs_no_torch(monkeypatch):
    from benchmarks.config import ConfigError, check_device, resolve_config

    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` fails
    assert check_device("cpu") == "cpu" and resolve_config({"device": "cpu"}).device == "cpu"
    with pytest.raises(ConfigError, match="torch is not installed; allowed: cpu"):
        check_device("cuda")


def test_empty_lists_in_a_config_file_are_errors(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text("methods = []\n")
    assert main(["run", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert f"config file {f}: methods needs at least one method name" in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_data_check_exit_codes(tmp_path, capsys):
    # 2: the path names nothing; 1: it names a dataset that fails validation
    assert main(["data", "check", str(tmp_path / "missing")]) == 2
    assert "unknown dataset" in _one_line_error(capsys)
    assert main(["data", "check", f"jigsaws:{tmp_path / 'missing'}"]) == 2
    assert "does not exist" in _one_line_error(capsys)
    # a folder with no JIGSAWS layout in it is no dataset: 2, as `dvbench run` says of it
    assert main(["data", "check", str(tmp_path)]) == 2
    assert "not a JIGSAWS task folder" in _one_line_error(capsys)
    assert main(["run", "--dataset", f"jigsaws:{tmp_path}", "--out", str(tmp_path / "o")]) == 2
    assert "not a JIGSAWS task folder" in _one_line_error(capsys)
    kin = tmp_path / "Suturing" / "kinematics" / "AllGestures"
    kin.mkdir(parents=True)  # a JIGSAWS layout whose only trial cannot be read fails validation: 1
    (kin / "Suturing_B001.txt").write_text("1 2 3\n")
    assert main(["data", "check", str(tmp_path / "Suturing")]) == 1
    assert "Suturing_B001" in _one_line_error(capsys)
    spec = tmp_path / "spec.toml"
    spec.write_text("data = [\n")
    assert main(["data", "check", str(spec)]) == 1
    assert "not valid TOML" in _one_line_error(capsys)


def _all_parsers(parser):
    import argparse

    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_parsers(sub)


def test_every_option_has_help_that_states_its_default():
    import argparse

    from benchmarks.cli import build_parser

    problems = []
    for parser in _all_parsers(build_parser()):
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            name = f"{parser.prog} {'/'.join(action.option_strings) or action.dest}"
            if not action.help or action.help == argparse.SUPPRESS:
                problems.append(f"{name}: no help")
                continue
            text = action.help % {**vars(action), "prog": parser.prog}
            takes_value = action.option_strings and action.nargs != 0 and not action.required
            if action.default not in (None, False, argparse.SUPPRESS):
                if "default" not in text or str(action.default) not in text:
                    problems.append(f"{name}: help does not state its default {action.default!r}: {text!r}")
            elif takes_value and "default" not in text:
                problems.append(f"{name}: help does not say what happens without it: {text!r}")
    assert not problems, "\n".join(problems)
