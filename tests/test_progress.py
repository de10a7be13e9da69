"""Progress reports: a job bar on a terminal, one plain line per job in a log, nothing with ``-q``.

A run whose stderr is no terminal (here: captured by pytest, as by ``dvbench run > log 2>&1``)
writes one flushed line per finished job, without carriage returns and without the
per-epoch bars; ``-v`` adds those as lines; ``-q`` writes nothing. The bars inside a job
reach the predictors as ``progress``, which no cache key holds.
"""

import io
import re

import pytest
from test_suite_fakes import fake_methods

from benchmarks.cli import main
from benchmarks.config import resolve_config
from benchmarks.run.progress import JobProgress, format_duration
from benchmarks.run.suite import plan_run

JOB_LINE = re.compile(r"^\[(\d+)/(\d+)\] (\S+) (ok|FAILED) \d+\.\d s \((ETA .+|done in .+)\)(: .+)?$")


@pytest.fixture
def fakes():
    with fake_methods():
        yield


def _run(config, out, *extra, methods=("fake-cv", "gru"), folds=("B", "C")):
    # in this process, one job after the other (--jobs defaults to the cores)
    return main(["run", "--config", config, "--horizons", "1-5", "--out", str(out), "--no-report",
                 "--methods", *methods, "--folds", *folds, "--jobs", "1", *extra])


def _job_lines(err):
    return [ln for ln in err.splitlines() if ln.startswith("[")]


def test_a_log_gets_one_plain_line_per_job_and_no_epoch_bars(small_config, tmp_path, fakes, capfd):
    assert _run(small_config, tmp_path / "run") == 0
    out, err = capfd.readouterr()
    assert "\r" not in err and "\x1b" not in err  # no bar updates, no cursor moves
    lines = _job_lines(err)
    assert len(lines) == 4, err
    assert all(JOB_LINE.match(ln) for ln in lines), lines
    assert [JOB_LINE.match(ln).group(1, 2, 3, 4) for ln in lines] == [
        ("1", "4", "fake-cv/B", "ok"), ("2", "4", "fake-cv/C", "ok"), ("3", "4", "gru/B", "ok"),
        ("4", "4", "gru/C", "ok")]
    assert "ETA" in lines[0] and "done in" in lines[-1]
    assert "epoch" not in err  # the training bars need -v when stderr is no terminal
    assert err.strip().splitlines() == lines  # nothing else on stderr
    assert "results in" in out


def test_verbose_adds_the_epoch_lines(small_config, tmp_path, fakes, capfd):
    assert _run(small_config, tmp_path / "run", "-v", methods=("gru",), folds=("B",)) == 0
    err = capfd.readouterr().err
    assert "\r" not in err
    epochs = [ln for ln in err.splitlines() if re.match(r"^gru epoch \d+/\d+: loss \S+, valid \S+$", ln)]
    assert epochs and epochs[0].startswith("gru epoch 1/")
    assert len(_job_lines(err)) == 1 and JOB_LINE.match(_job_lines(err)[0])


def test_quiet_writes_nothing_on_stderr(small_config, tmp_path, fakes, capfd):
    assert _run(small_config, tmp_path / "run", "-q", methods=("fake-cv", "gru"), folds=("B",)) == 0
    out, err = capfd.readouterr()
    assert err == ""
    assert "results in" in out


def test_a_study_logs_one_line_per_job(small_config, tmp_path, fakes, capfd):
    assert main(["study", "users", "--config", small_config, "--methods", "fake-cv", "--folds", "B",
                 "--out", str(tmp_path / "study"), "--jobs", "1"]) == 0
    err = capfd.readouterr().err
    assert "\r" not in err
    lines = _job_lines(err)
    assert [JOB_LINE.match(ln).group(3, 4) for ln in lines] == [("fake-cv/B/n1", "ok"), ("fake-cv/B/n2", "ok")]
    assert err.strip().splitlines() == lines


def test_quiet_and_verbose_together_are_a_usage_error(small_config, tmp_path, capsys):
    assert main(["run", "-q", "-v", "--config", small_config, "--out", str(tmp_path / "o")]) == 2
    assert "not allowed with" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_failed_job_line_says_why(small_config, tmp_path, fakes, capfd):
    assert _run(small_config, tmp_path / "run", methods=("fake-fail",), folds=("B", "C")) == 1
    lines = _job_lines(capfd.readouterr().err)
    assert [ln.split()[1:3] for ln in lines] == [["fake-fail/B", "ok"], ["fake-fail/C", "FAILED"]]
    assert lines[1].endswith("RuntimeError: deliberate failure on the fold that holds out user C")


def test_the_inner_bars_reach_the_predictors_but_not_the_cache_keys(small_config, tmp_path, fakes):
    def plan(**kw):
        config = resolve_config({"out": str(tmp_path / "o"), "methods": ["gru", "fake-cv"], "folds": ["B"],
                                 "horizons": "1-5", "jobs": 1}, small_config)
        return {j.method: j for j in plan_run(config, **kw).jobs}

    quiet, plain, verbose = plan(progress=False), plan(verbose=False), plan(verbose=True)
    assert quiet["gru"].params["progress"] is False
    assert plain["gru"].params["progress"] is False
    assert verbose["gru"].params["progress"] is True
    assert quiet["gru"].cache_key == plain["gru"].cache_key == verbose["gru"].cache_key
    assert "progress" not in verbose["fake-cv"].params  # only where the predictor has one

    from benchmarks.studies.users import plan_study

    config = resolve_config({"out": str(tmp_path / "s"), "methods": ["gru"], "folds": ["B"], "jobs": 1},
                            small_config)
    assert plan_study(config).jobs[0].job.params["progress"] is False  # the study: only with -v
    assert plan_study(config, verbose=True).jobs[0].job.params["progress"] is True


def test_on_a_terminal_one_bar_names_the_job_running_and_finished():
    stream = io.StringIO()
    p = JobProgress(3, done=1, stream=stream, terminal=True)
    p.start("gru/B/seed0")
    assert "gru/B/seed0 running" in stream.getvalue()
    p.finish("gru/B/seed0", True, 21.3)
    p.close()
    text = stream.getvalue()
    assert "\r" in text and "jobs" in text and "2/3" in text and "gru/B/seed0 ok" in text
    assert "\n[" not in text  # no log lines beside the bar


def test_log_lines_count_on_from_a_resumed_run_and_flush():
    class Flushed(io.StringIO):
        flushes = 0

        def flush(self):
            type(self).flushes += 1

    stream = Flushed()
    p = JobProgress(64, done=11, stream=stream, terminal=False)
    p.start("gru/B/seed0")  # nothing for a starting job in a log
    assert stream.getvalue() == ""
    p.finish("gru/B/seed0", True, 21.3)
    line = stream.getvalue()
    assert re.fullmatch(r"\[12/64\] gru/B/seed0 ok 21\.3 s \(ETA \d+ s\)\n", line), line
    assert Flushed.flushes == 1
    quiet = io.StringIO()
    q = JobProgress(2, stream=quiet, terminal=False, enabled=False)
    q.finish("a/B", True, 1.0)
    q.close()
    assert quiet.getvalue() == ""


@pytest.mark.parametrize("seconds, text", [(0.2, "0 s"), (40, "40 s"), (59.4, "59 s"), (60, "1 min"),
                                           (14 * 60 + 10, "14 min"), (3600, "1 h 00 min"),
                                           (2 * 3600 + 5 * 60, "2 h 05 min")])
def test_durations_read_as_a_person_says_them(seconds, text):
    assert format_duration(seconds) == text


def test_frame_progress_in_a_log_is_a_few_plain_lines(capsys):
    from davincinet.vision.features import _progress

    with _progress(100, "frames frames@64", True) as bar:
        for k in (32, 32, 32, 4):
            bar.update(k)
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert [ln.split(",")[0] for ln in lines] == [f"frames frames@64: {n}/100 frames" for n in (32, 64, 96, 100)]
    assert "ETA" in lines[0] and "ETA" not in lines[-1]
    with _progress(100, "frames frames@64", False) as bar:
        bar.update(100)
    assert capsys.readouterr().err == ""


def test_training_in_a_log_writes_one_line_per_epoch(capsys):
    import torch

    from davincinet.training import fit_module

    net = torch.nn.Linear(2, 1)
    x, y = torch.randn(16, 2), torch.randn(16, 1)
    fit_module(net, batches=lambda rng: [slice(None)], loss_fn=lambda b: ((net(x[b]) - y[b]) ** 2).mean(),
               valid_fn=lambda: 1.0, epochs=5, patience=2, desc="toy")
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert len(lines) == 4, err
    assert all(re.fullmatch(rf"toy epoch {i}/5: loss \S+, valid 1", ln) for i, ln in enumerate(lines[:3], 1))
    assert lines[3] == "toy stopped early after epoch 3; best epoch 1"
