"""Seeds in the suite: ``--seeds`` runs each learned method once per seed.

A fake learned predictor (registered with ``seeded=True``) stands in for the torch
methods, so the runs take a second; one test runs the real ``gru`` with tiny settings.
"""

import csv
import json

import numpy as np
import pytest

from benchmarks import registry
from benchmarks.cli import main
from benchmarks.config import ConfigError, parse_seeds, resolve_config
from benchmarks.registry import MethodSpec
from benchmarks.report.formatting import CELL_COLUMNS, SEED_CELL_COLUMNS
from benchmarks.results import METRIC_COLUMNS, SEEDED_METRIC_COLUMNS, read_metrics
from benchmarks.report.stats import summarize
from benchmarks.run.suite import plan_run
from test_suite_fakes import SMALL_CONFIG, NoisyVelocity, fake_methods

class LearnedFake(NoisyVelocity):
    """A "learned" fake: its seed draws the bias; counts its fits; can stop the run or fail on a seed."""

    fits = []
    interrupt_at = None  # (fold user, seed): raise KeyboardInterrupt there, like a killed run
    nan_seed = None  # this seed's fit fails like a NaN training loss

    def fit(self, train, valid=None):
        held_out = next(u for u in self.all_users if u not in train.users() and
                        (valid is None or u not in valid.users()))
        if LearnedFake.interrupt_at == (held_out, self.random_state):
            raise KeyboardInterrupt
        if LearnedFake.nan_seed == self.random_state:
            raise FloatingPointError("fake: the training loss became nan at epoch 1; lower lr or check the inputs")
        LearnedFake.fits.append((held_out, self.random_state))
        return super().fit(train, valid)

    all_users = tuple("BCDE")  # the users of the SMALL_CONFIG synthetic set


SPECS = (MethodSpec("fake-learned", LearnedFake, "a learned fake, trained per seed", seeded=True),)


@pytest.fixture
def fakes():
    with fake_methods():
        for spec in SPECS:
            registry.register(spec)
        LearnedFake.fits, LearnedFake.interrupt_at, LearnedFake.nan_seed = [], None, None
        try:
            yield
        finally:
            for spec in SPECS:
                registry._REGISTRY.pop(spec.name, None)


def run(config, out, *extra, methods=("fake-learned", "fake-cv"), report=True):
    # in this process unless extra names --jobs (a later --jobs wins): the fakes count their fits here
    return main(["run", "-q", "--config", config, "--horizons", "1-5", "--folds", "B,C", "--out", str(out),
                 "--methods", *methods, "--jobs", "1", *extra] + ([] if report else ["--no-report"]))


def header(path):
    with open(path, newline="") as f:
        return next(csv.reader(f))


def test_which_methods_run_per_seed():
    per_seed = {s.name: s.per_seed for s in registry.all_specs()}
    assert all(per_seed[m] for m in ("gru", "gru-kf", "davincinet-kin", "davincinet", "fusion-kve", "fusion-k",
                                      "semi-markov-fusion-k"))
    # deterministic fits: their random_state (the Markov / HMM ones) does not change them in the suite
    assert not any(per_seed[m] for m in ("hold", "kf-cv", "kf-singer", "kf-imm", "markov", "hmm", "hmm-filter"))
    assert MethodSpec("x", NoisyVelocity, "has random_state, not seeded").per_seed is False
    assert MethodSpec("x", NoisyVelocity, "declared", seeded=True).per_seed is True


def test_seeds_parse_from_the_command_line_and_a_config_file(tmp_path):
    assert parse_seeds("2,0,1") == [0, 1, 2] and parse_seeds("0-3") == [0, 1, 2, 3]
    f = tmp_path / "c.toml"
    f.write_text("seeds = [0, 1, 2]\n")
    assert resolve_config({}, str(f)).seeds == [0, 1, 2]
    assert resolve_config({"seeds": "3,4"}, str(f)).seeds == [3, 4]  # the command line wins
    assert resolve_config({}).seeds is None


def test_a_seeded_run_has_one_job_per_seed_a_seed_column_and_mean_sd_over_seeds(fakes, small_config, tmp_path):
    out = tmp_path / "s"
    assert run(small_config, out, "--seeds", "0,1,2") == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["seeds"] == [0, 1, 2] and man["config"]["seeds"] == [0, 1, 2] and man["seed"] == 0
    assert man["method_info"]["fake-learned"]["seeds"] == [0, 1, 2]
    assert "seeds" not in man["method_info"]["fake-cv"]
    assert sorted(man["jobs"]) == sorted([f"fake-learned/{u}/seed{s}" for u in "BC" for s in (0, 1, 2)]
                                         + ["fake-cv/B", "fake-cv/C"])
    assert man["jobs_total"] == man["jobs_done"] == 8
    assert sorted(LearnedFake.fits) == [(u, s) for u in "BC" for s in (0, 1, 2)]  # fitted with random_state=seed
    assert (out / "jobs" / "fake-learned" / "B@seed2.csv").exists()
    assert (out / "samples" / "fake-learned" / "C@seed0.npz").exists()
    assert (out / "jobs" / "fake-cv" / "B.csv").exists()

    assert tuple(header(out / "metrics.csv")) == SEEDED_METRIC_COLUMNS
    assert SEEDED_METRIC_COLUMNS.index("seed") == METRIC_COLUMNS.index("fold") + 1
    rows = read_metrics(out / "metrics.csv")
    assert {r["seed"] for r in rows if r["method"] == "fake-learned"} == {0, 1, 2}
    assert {r["seed"] for r in rows if r["method"] == "fake-cv"} == {None}  # run once: an empty seed
    # the seed changes the fit, so the values
    mae = {(r["fold"], r["seed"]): r["value"] for r in rows
           if r["method"] == "fake-learned" and r["metric"] == "mae" and r["variable"] == "x1"
           and r["horizon_step"] == 5}
    assert len(set(mae.values())) == 6

    # the table: mean over seeds of the fold-averaged value, ± its std over seeds
    per_seed = [np.mean([mae[(u, s)] for u in "BC"]) for s in (0, 1, 2)]
    with open(out / "tables" / "per_horizon.csv", newline="") as f:
        cells = list(csv.DictReader(f))
    assert list(cells[0]) == SEED_CELL_COLUMNS
    cell = next(c for c in cells if c["method"] == "fake-learned" and c["metric"] == "mae"
                and c["variable"] == "x1" and c["horizon_step"] == "5")
    assert float(cell["mean"]) == pytest.approx(np.mean(per_seed), rel=1e-5)
    assert float(cell["std_seeds"]) == pytest.approx(np.std(per_seed, ddof=1), rel=1e-5)
    assert cell["n_seeds"] == "3" and cell["n_folds"] == "2"
    once = next(c for c in cells if c["method"] == "fake-cv" and c["metric"] == "mae" and c["variable"] == "x1"
                and c["horizon_step"] == "5")
    assert once["n_seeds"] == "0"
    table = (out / "tables" / "table2.md").read_text()
    lines = table.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("| fake-learned (3 seeds) | RMSE"))
    assert lines[first + 1].startswith("|  | MAE (mm) |")
    x1 = lines[first + 1].split(" | ")[2]  # method, metric, x1, ...
    assert x1.split(" [")[0].endswith(f" ± {np.std(per_seed, ddof=1):.2f}")
    assert "(k seeds) was trained once per seed" in table
    summary = (out / "summary.md").read_text()
    assert "- 3 seeds (0, 1, 2): `fake-learned` trained once per seed" in summary
    assert "`fake-cv` once, with seed 0" in summary and "fake-learned (3 seeds)" in summary


def test_a_run_without_seeds_has_no_seed_column_and_the_same_rows(fakes, small_config, tmp_path):
    assert run(small_config, tmp_path / "plain", report=True) == 0
    assert run(small_config, tmp_path / "s", "--seeds", "0,1") == 0
    plain = tmp_path / "plain"
    assert tuple(header(plain / "metrics.csv")) == METRIC_COLUMNS
    assert header(plain / "tables" / "per_horizon.csv") == CELL_COLUMNS
    assert not list((plain / "jobs").rglob("*@seed*"))
    man = json.loads((plain / "manifest.json").read_text())
    assert "seeds" not in man and man["config"]["seeds"] is None and "seeds" not in man["resume_key"]
    assert "seeds" not in (plain / "summary.md").read_text() and "seed)" not in (plain / "summary.md").read_text()
    # seed 0 of a seeded run (the run's --seed), and the methods run once, are the unseeded run's rows
    seeded = [r for r in read_metrics(tmp_path / "s" / "metrics.csv") if r.pop("seed") in (None, 0)]
    assert seeded == read_metrics(plain / "metrics.csv")


def test_cache_keys_differ_per_seed_and_match_an_unseeded_run_of_that_seed(fakes, small_config, tmp_path):
    base = {"methods": ["fake-learned", "fake-cv"], "folds": ["B"], "horizons": [1, 2]}
    seeded = plan_run(resolve_config({**base, "seeds": [1, 0], "out": str(tmp_path / "a")}, small_config),
                      progress=False)
    plain = plan_run(resolve_config({**base, "out": str(tmp_path / "b")}, small_config), progress=False)
    keys = {(j.method, j.seed): j.cache_key for j in seeded.jobs}
    assert set(keys) == {("fake-learned", 0), ("fake-learned", 1), ("fake-cv", None)}
    assert keys[("fake-learned", 0)] != keys[("fake-learned", 1)]
    assert [j.params["random_state"] for j in seeded.jobs if j.method == "fake-learned"] == [0, 1]
    assert next(j for j in seeded.jobs if j.method == "fake-cv").params["random_state"] == 0  # the run's --seed
    # the same fit as the unseeded run whose --seed is that seed: a shared cache serves both
    assert keys[("fake-learned", 0)] == next(j.cache_key for j in plain.jobs if j.method == "fake-learned")
    assert keys[("fake-cv", None)] == next(j.cache_key for j in plain.jobs if j.method == "fake-cv")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()  # planning writes nothing


def test_resuming_an_interrupted_seeded_run_skips_the_finished_seeds(fakes, small_config, tmp_path):
    ref = tmp_path / "ref"
    assert run(small_config, ref, "--seeds", "0,1,2", report=False) == 0
    out = tmp_path / "o"
    LearnedFake.fits, LearnedFake.interrupt_at = [], ("C", 1)
    with pytest.raises(KeyboardInterrupt):
        run(small_config, out, "--seeds", "0,1,2", report=False)
    finished = set(LearnedFake.fits)  # seed by seed: both folds of seed 0, then B of seed 1
    assert finished == {("B", 0), ("C", 0), ("B", 1)}
    assert sorted(p.name for p in (out / "jobs" / "fake-learned").glob("*.csv")) == \
        ["B@seed0.csv", "B@seed1.csv", "C@seed0.csv"]
    assert not (out / "metrics.csv").exists()
    LearnedFake.fits, LearnedFake.interrupt_at = [], None
    # a resume with other seeds is another run
    assert run(small_config, out, "--seeds", "0,1", "--resume", report=False) == 2
    assert run(small_config, out, "--seeds", "0,1,2", "--resume", report=False) == 0
    assert set(LearnedFake.fits).isdisjoint(finished)  # the finished seeds are not fitted again
    assert set(LearnedFake.fits) | finished == {(u, s) for u in "BC" for s in (0, 1, 2)}
    assert (out / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()


def test_a_seed_whose_fit_fails_stops_only_that_job_and_is_named(fakes, small_config, tmp_path, capsys):
    out = tmp_path / "o"
    LearnedFake.nan_seed = 1
    assert run(small_config, out, "--seeds", "0,1,2") == 1
    man = json.loads((out / "manifest.json").read_text())
    assert sorted(man["failed"]) == ["fake-learned/B/seed1", "fake-learned/C/seed1"]
    last = man["failed"]["fake-learned/B/seed1"].strip().splitlines()[-1]
    assert last.startswith("job fake-learned/B/seed1 failed (method fake-learned, fold B, seed 1): "
                           "FloatingPointError: fake: the training loss became nan")
    assert man["jobs_done"] == 6 and man["status"] == "failed"
    rows = read_metrics(out / "metrics.csv")
    assert {r["seed"] for r in rows if r["method"] == "fake-learned"} == {0, 2}
    assert "fake-learned/B/seed1" in capsys.readouterr().err
    summary = (out / "summary.md").read_text()
    assert "- `fake-learned/C/seed1`: job fake-learned/C/seed1 failed (method fake-learned, fold C, seed 1)" \
        in summary


@pytest.mark.parametrize("seeds, match", [
    ("", "bad --seeds ''; allowed:"),
    ("a,b", "bad --seeds 'a,b'; allowed:"),
    ("-1", "bad --seeds '-1': seed -1 is out of range"),
    ("0,-2", "bad --seeds '0,-2': seed -2 is out of range"),
    ("1,1", "bad --seeds '1,1': seed 1 is given twice"),
    ("0-2,2", "seed 2 is given twice"),
    ("3-1", "bad --seeds '3-1'; allowed:"),
    ("1.5", "bad --seeds '1.5'; allowed:"),
])
def test_bad_seeds_are_a_one_line_error_before_anything_is_written(seeds, match, tmp_path, capsys,
                                                                   monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--methods", "hold", "--seeds", seeds, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1 and err.startswith("dvbench: error: ")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("toml, match", [
    ("seeds = []", "seeds []: no seed"),
    ('seeds = ["a"]', "bad seeds ['a']"),
    ("seeds = [1, 1]", "seed 1 is given twice"),
    ("seeds = [-3]", "seed -3 is out of range"),
    ("seeds = [true]", "bad seeds [True]"),
])
def test_bad_seeds_in_a_config_file(toml, match, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(toml + "\n")
    assert main(["run", "--config", str(f), "--methods", "hold", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and f"config file {f}" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()
    with pytest.raises(ConfigError, match="given twice"):
        parse_seeds([2, 2])


def test_seeds_and_a_random_state_override_conflict(fakes, small_config, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(SMALL_CONFIG + "\n[method_params.fake-learned]\nrandom_state = 5\n")
    assert main(["run", "-q", "--config", str(f), "--methods", "fake-learned", "--seeds", "0,1",
                 "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "[method_params.fake-learned] sets random_state, which --seeds sets" in err
    assert not (tmp_path / "x").exists()
    # without --seeds the override is a plain hyperparameter
    assert main(["run", "-q", "--config", str(f), "--methods", "fake-learned", "--folds", "B", "--horizons", "1",
                 "--no-report", "--out", str(tmp_path / "y")]) == 0


def test_stats_average_seeds_per_fold_before_the_ci_and_the_test():
    rows = []
    for method, seeds in (("a", (0, 1)), ("b", (None,))):
        for fold, base in (("B", 1.0), ("C", 2.0), ("D", 3.0)):
            for s in seeds:
                v = base + (0.0 if method == "b" else 0.5 + 0.2 * (s or 0))
                rows.append({"method": method, "task": "trajectory", "fold": fold, "seed": s, "horizon_step": 1,
                             "horizon_s": 0.1, "variable": "x1", "metric": "mae", "value": v, "n": 1})
    cells = {c["method"]: c for c in summarize(rows, seed=0, n_resamples=99) if c["variable"] == "x1"}
    a, b = cells["a"], cells["b"]
    assert a["mean"] == pytest.approx(2.6) and a["n_folds"] == 3 and a["n_seeds"] == 2
    assert a["std_seeds"] == pytest.approx(np.std([2.5, 2.7], ddof=1))
    assert a["std"] == pytest.approx(1.0)  # over folds, of the per-fold means over seeds
    assert b["n_seeds"] == 0 and np.isnan(b["std_seeds"]) and b["best"]
    assert a["best_method"] == "b" and a["p_vs_best"] == pytest.approx(0.25)  # paired over 3 folds


def test_gru_with_tiny_settings_runs_once_per_seed(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("t_obs = 10\nseeds = [0, 1]\n" + SMALL_CONFIG + "\n[method_params.gru]\n"
                 "hidden = 8\nepochs = 1\ntrain_stride = 4\n")
    out = tmp_path / "g"
    assert main(["run", "-q", "--config", str(f), "--methods", "hold", "gru", "--folds", "B", "--horizons", "1-5",
                 "--out", str(out)]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert sorted(man["jobs"]) == ["gru/B/seed0", "gru/B/seed1", "hold/B"] and man["failed"] == {}
    rows = read_metrics(out / "metrics.csv")
    by_seed = {s: [r["value"] for r in rows if r["method"] == "gru" and r["seed"] == s] for s in (0, 1)}
    assert len(by_seed[0]) == len(by_seed[1]) > 0 and by_seed[0] != by_seed[1]
    assert len(list((out / "cache" / "models").iterdir())) == 3  # one fit per seed, and hold's
    assert "| gru (2 seeds) |" in (out / "tables" / "table2.md").read_text()
    # a learned job records its training curve (one per net); a filter's job has none
    (curve,) = man["jobs"]["gru/B/seed0"]["training"]
    assert len(curve["valid_loss"]) == 1 and curve["best_epoch"] in (0, 1)
    assert "training" not in man["jobs"]["hold/B"]
    assert (out / "figures" / "fig_training_curves.png").stat().st_size > 0  # the report draws them
