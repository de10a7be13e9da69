"""Models outside the registry: ``dvbench windows export``, ``dvbench score`` and the leakage checks.

On a small synthetic set (4 users, 1 trial each, no video): the export's files, a
submission of ``hold``'s forecasts scoring exactly as ``hold`` does in a run, every
malformed submission stopped with one line naming its first offending row, the leakage
checks flagging leaky forecasts and not causal ones, and examples/external_model.py
end to end.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.external.leakage import diagnose, window_measures
from benchmarks.results import read_metrics
from benchmarks.external.submission import SubmissionError, read_submission, write_submission
from benchmarks.external.tabular import read_table
from benchmarks.external.windows import fold_windows, load_trials, read_export
from dvbase.forecast import TrajectoryForecast
from dvbase.kalman import KalmanPredictor
from dvbase.reference import HoldPredictor, PersistOraclePredictor, PriorPredictor

REPO = Path(__file__).resolve().parents[1]
SMALL = """
[synthetic]
n_users = 4
trials_per_user = 1
cycles = [1, 2]
video = false
"""


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """The small set's export (with inputs), a finished run of hold and persist-oracle, the folds."""
    d = tmp_path_factory.mktemp("external")
    (d / "small.toml").write_text(SMALL)
    cfg = str(d / "small.toml")
    assert main(["windows", "export", "--config", cfg, "--inputs", "--out", str(d / "w.csv")]) == 0
    assert main(["run", "-q", "--no-report", "--methods", "hold", "persist-oracle", "--config", cfg,
                 "--out", str(d / "run")]) == 0
    export = read_export(d / "w.json")
    trials = load_trials("synthetic", 10.0, export["dataset"]["synthetic"])
    return {"dir": d, "cfg": cfg, "export": export, "trials": trials,
            "folds": fold_windows(trials, export["protocol"])}


def _forecasts(env, kind: str) -> dict:
    """Per fold: hold (+ variance 1 mm^2) and prior probabilities, or a leaky kind."""
    out = {}
    rng = np.random.default_rng(0)
    for f, (fold, w) in zip(env["export"]["protocol"]["folds"], env["folds"]):
        train, H = env["trials"].select(users=f["train_users"]), w.horizon
        hold = HoldPredictor().fit(train).predict_trajectory(w, H)
        if kind == "hold":
            r = hold.mean.shape[-1]
            cov = np.broadcast_to(np.eye(r), hold.mean.shape + (r,))
            out[fold] = {"trajectory": TrajectoryForecast(hold.mean, cov, w.target_names),
                         "state": PriorPredictor().fit(train).predict_states(w, H)}
        elif kind == "kf":
            out[fold] = {"trajectory": KalmanPredictor(model="cv").fit(train).predict_trajectory(w, H)}
        elif kind == "future":  # reads the true future, with a little noise
            mean = np.asarray(w.future_targets) + rng.normal(0, 0.3, w.future_targets.shape)
            out[fold] = {"trajectory": TrajectoryForecast(mean, None, w.target_names)}
        elif kind == "last-gesture":  # the true observed label copied forward
            out[fold] = {"state": PersistOraclePredictor().fit(train).predict_states(w, H)}
        elif kind == "trial-end":  # perfect in the last 2 s of each trial only
            last_t = np.array([len(tr) - 1 - H for tr in w.trials])[w.trial_index]
            end = (last_t - w.t < H)[:, None, None]
            out[fold] = {"trajectory": TrajectoryForecast(np.where(end, np.asarray(w.future_targets), hold.mean),
                                                          None, w.target_names)}
    return out


def _submit(env, path, kind="hold", **kw) -> Path:
    fp = env["export"]["dataset"]["fingerprint"]
    write_submission(path, env["folds"], _forecasts(env, kind), method=kw.pop("method", kind), fingerprint=fp,
                     export=env["export"], **kw)
    return Path(path)


# --------------------------------------------------------------------------- export
def test_export_writes_the_windows_their_inputs_and_a_sidecar(env):
    d, export = env["dir"], env["export"]
    header, cols = read_table(d / "w.csv", ("fold", "trial_id", "user"))
    assert header == ["fold", "window", "trial_id", "user", "first_row", "t", "frame"]
    assert len(cols["fold"]) == export["n_windows"] == sum(len(w) for _, w in env["folds"])
    assert export["dataset"]["fingerprint"] == env["trials"].fingerprint()
    assert set(export["columns"]["windows"]) == set(header) and export["rules"]
    run = json.loads((d / "run" / "manifest.json").read_text())
    assert {f["fold"]: f["valid_user"] for f in export["protocol"]["folds"]} == run["validation_users"]
    # the inputs file: each trial's rows up to its last window's t, and the windows' observed rows are those rows
    ih, inp = read_table(d / "w.inputs.csv", ("fold", "trial_id", "user"))
    assert "x1" in ih and "ex1" in ih and not any(h.startswith("state") for h in ih)
    for fold, w in env["folds"]:
        for k, tr in enumerate(w.trials):
            rows = [i for i, t in enumerate(inp["trial_id"]) if t == tr.trial_id]
            assert inp["row"][rows].max() == w.t[w.trial_index == k].max()  # nothing after the last observed row
            i = int(np.flatnonzero(w.trial_index == k)[7])
            got = np.stack([inp[n][rows] for n in w.target_names], axis=1)[w.t[i] - w.t_obs + 1:w.t[i] + 1]
            assert np.array_equal(got, np.asarray(w.targets[i]))
    assert np.array_equal(cols["frame"][:3], [57, 60, 63])  # 30 Hz frames of rows 19, 20, 21


def test_export_parquet_holds_what_the_csv_holds(env, tmp_path):
    assert main(["windows", "export", "--config", env["cfg"], "--out", str(tmp_path / "w.parquet")]) == 0
    _, a = read_table(env["dir"] / "w.csv", ("fold", "trial_id", "user"))
    _, b = read_table(tmp_path / "w.parquet", ("fold", "trial_id", "user"))
    assert a.keys() == b.keys() and all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


@pytest.mark.parametrize("argv, match", [
    (["--out", "w.txt"], "unknown table format '.txt'; allowed: .csv, .parquet"),
    (["--out", "w.csv", "--folds", "Z"], "bad --folds: synthetic: no user(s) ['Z']"),
    (["--out", "w.csv", "--horizons", "1-5000"], "have no trial of t_obs + max horizon"),
    ([], "the following arguments are required: --out"),
])
def test_export_bad_arguments_exit_2_with_one_line(env, argv, match, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["windows", "export", "--config", env["cfg"]] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert [p.name for p in tmp_path.iterdir()] == []


# --------------------------------------------------------------------------- scoring
def test_hold_submitted_scores_exactly_as_hold_in_the_run(env, tmp_path, capsys):
    sub = _submit(env, tmp_path / "hold.csv", method="hold-ext")
    out = tmp_path / "score"
    assert main(["score", str(sub), "--against", str(env["dir"] / "run"), "--out", str(out)]) == 0
    rows = read_metrics(out / "metrics.csv")
    mine = {(r["task"], r["fold"], r["horizon_step"], r["variable"], r["metric"]): r["value"]
            for r in rows if r["method"] == "hold-ext"}
    theirs = {(r["task"], r["fold"], r["horizon_step"], r["variable"], r["metric"]): r["value"]
              for r in rows if r["method"] == "hold"}
    assert theirs and all(mine[k] == v for k, v in theirs.items())  # the same windows, the same metrics
    assert any(k[4] == "nll" for k in mine) and any(k[0] == "state" for k in mine)  # variances, probabilities
    summary = (out / "summary.md").read_text()
    assert "| hold-ext |" in summary and "## Submission `hold-ext`" in summary
    assert "Leakage checks (heuristics)" in summary and "every window scored: 893 of 893" in summary
    assert (out / "leakage.md").is_file() and (out / "figures" / "fig4_mae_vs_horizon.png").is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["methods"] == ["hold", "persist-oracle", "hold-ext"] and manifest["submission"]["missing"] == 0
    assert "Leakage checks" in capsys.readouterr().out
    assert main(["report", str(out)]) == 0  # the report made again keeps the submission's section
    assert (out / "summary.md").read_text() == summary


def _base_lines(env, tmp_path) -> tuple[list[str], Path]:
    sub = _submit(env, tmp_path / "base.csv", method="base")
    return sub.read_text().splitlines(), sub


def _field(lines, row: int, column: str, value: str) -> list[str]:
    """``lines`` with data row ``row`` (1-based) given ``value`` in ``column``."""
    header = lines[0].split(",")
    cells = next(csv.reader(io.StringIO(lines[row])))
    cells[header.index(column)] = value
    return lines[:row] + [",".join(cells)] + lines[row + 1:]


def _drop_column(lines, column):
    j = lines[0].split(",").index(column)
    return [",".join(c for k, c in enumerate(ln.split(",")) if k != j) for ln in lines]


MALFORMED = {
    "missing window": (lambda L: L[:1] + L[21:], "1 of 893 windows are missing, the first: fold B, trial "
                                                 "Synthetic_B001, t 19 (row 1 of the export's windows file)"),
    "duplicate": (lambda L: L[:3] + L[2:], "row 3 (fold B, trial Synthetic_B001, t 19, step 2): duplicate of row 2"),
    "missing step": (lambda L: L[:3] + L[4:], "row 1 (fold B, trial Synthetic_B001, t 19, step 1): the window "
                                              "has 19 of its 20 steps; step 3 is missing"),
    "step 21": (lambda L: _field(L, 20, "step", "21"), "row 20 (fold B, trial Synthetic_B001, t 19, step 21): "
                                                      "step 21 is outside 1 .. 20"),
    "step 0": (lambda L: _field(L, 4, "step", "0"), "row 4 (fold B, trial Synthetic_B001, t 19, step 0): step = 0 is "
                                                   "not a whole number >= 1"),
    "t not whole": (lambda L: _field(L, 6, "t", "19.5"), "row 6 (fold B, trial Synthetic_B001, t 19.5, step 6): "
                                                        "t = 19.5 is not a whole number >= 0"),
    "no window at t": (lambda L: _field(L, 2, "t", "5"), "row 2 (fold B, trial Synthetic_B001, t 5, step 2): trial "
                                                        "Synthetic_B001 has no window ending at row t = 5: its windows "
                                                        "end at rows 19 .. 297"),
    "wrong fold": (lambda L: _field(L, 8, "fold", "C"), "row 8 (fold C, trial Synthetic_B001, t 19, step 8): trial "
                                                       "'Synthetic_B001' belongs to fold B, not C"),
    "unknown fold": (lambda L: _field(L, 8, "fold", "Z"),
                     "fold 'Z' is not a fold of the export (its folds: B, C, D, E)"),
    "missing column": (lambda L: _drop_column(L, "mean_z2"), "header: has 5 of the 6 mean_ columns, not 'mean_z2' (a "
                                                             "group's columns come all or none)"),
    "unknown column": (lambda L: [L[0].replace("mean_x1", "mean_X1")] + L[1:], "header: unknown column 'mean_X1'"),
    "no key column": (lambda L: _drop_column(L, "step"), "header: no column 'step'"),
    "NaN": (lambda L: _field(L, 5, "mean_x1", "nan"), "row 5 (fold B, trial Synthetic_B001, t 19, step 5): mean_x1 "
                                                     "is NaN"),
    "inf": (lambda L: _field(L, 9, "var_y2", "inf"),
            "row 9 (fold B, trial Synthetic_B001, t 19, step 9): var_y2 is inf"),
    "empty": (lambda L: _field(L, 7, "mean_x1", ""), "row 7: mean_x1 is empty"),
    "text": (lambda L: _field(L, 7, "p_G2", "abc"), "row 7: p_G2 = 'abc' is not a number"),
    "short row": (lambda L: L[:3] + [L[3].rsplit(",", 1)[0]] + L[4:], "row 3: 23 fields, the header has 24"),
    "variance 0": (lambda L: _field(L, 11, "var_x1", "0.0"), "row 11 (fold B, trial Synthetic_B001, t 19, step 11): "
                                                            "var_x1 = 0.0 is not > 0"),
    "negative p": (lambda L: _field(L, 12, "p_G3", "-0.1"), "row 12 (fold B, trial Synthetic_B001, t 19, step 12): "
                                                           "p_G3 = -0.1 is negative"),
    "p sum": (lambda L: _field(L, 13, "p_G3", "0.9"), "row 13 (fold B, trial Synthetic_B001, t 19, step 13): the p_ "
                                                     "columns sum to"),
    "empty table": (lambda L: L[:1], "has a header and no rows"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_submission_is_one_line_naming_the_first_offending_row(env, case, tmp_path, capsys):
    lines, base = _base_lines(env, tmp_path)
    edit, match = MALFORMED[case]
    base.write_text("\n".join(edit(lines)) + "\n")
    out = tmp_path / "score"
    assert main(["score", str(base), "--against", str(env["dir"] / "run"), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert match in err, err
    assert err.startswith(f"dvbench: error: {base}") and len(err.splitlines()) == 1
    assert not out.exists()  # nothing scored partially


@pytest.mark.parametrize("edit, match", [
    (lambda m: m.update(dataset_fingerprint="0" * 64), "dataset_fingerprint 000000000000... is not the dataset's"),
    (lambda m: m.pop("dataset_fingerprint"), "no dataset fingerprint: give a sidecar base.json with "
                                             "dataset_fingerprint"),
])
def test_fingerprint_mismatch_is_one_line(env, edit, match, tmp_path, capsys):
    _, base = _base_lines(env, tmp_path)
    meta = json.loads(base.with_suffix(".json").read_text())
    edit(meta)
    base.with_suffix(".json").write_text(json.dumps(meta))
    assert main(["score", str(base), "--out", str(tmp_path / "score")]) == 1
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1 and not (tmp_path / "score").exists()


def test_fingerprint_column_mismatch_names_its_row(env, tmp_path):
    lines, base = _base_lines(env, tmp_path)
    fp = env["export"]["dataset"]["fingerprint"]
    lines = [lines[0] + ",fingerprint"] + [ln + "," + fp for ln in lines[1:]]
    lines = _field(lines, 30, "fingerprint", "f" * 64)
    base.write_text("\n".join(lines) + "\n")
    with pytest.raises(SubmissionError, match=r"base.csv row 30: fingerprint ffffffffffff\.\.\. is not the dataset's"):
        read_submission(base, env["folds"], fp)


def test_allow_missing_scores_the_rest_and_says_so(env, tmp_path):
    lines, base = _base_lines(env, tmp_path)
    base.write_text("\n".join(lines[:1] + lines[41:]) + "\n")  # the first two windows of fold B left out
    out = tmp_path / "score"
    assert main(["score", str(base), "--allow-missing", "-q", "--out", str(out)]) == 0
    summary = (out / "summary.md").read_text()
    assert "**partial, scored with --allow-missing**: 891 of 893 windows, 2 missing" in summary
    assert "PARTIAL: 891 of 893 windows scored, 2 missing (--allow-missing)" in summary  # the methods list too
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["submission"]["missing"] == 2 and manifest["submission"]["n_scored"] == 891
    n = {r["n"] for r in read_metrics(out / "metrics.csv") if r["fold"] == "B" and r["metric"] == "mae"
         and r["horizon_step"] == 1 and r["variable"] == "x1"}
    assert n == {279 - 2}


@pytest.mark.parametrize("argv, match", [
    (["--against", "/nonexistent"], "--against: /nonexistent has no metrics.csv"),
    (["--methods", "hold"], "--methods picks methods of the --against run; give --against DIR"),
    (["--against", "RUN", "--methods", "kf-ca"], "--methods: 'kf-ca' is not a method of"),
    (["--against", "RUN", "--name", "hold"], "has a method named 'hold' already"),
    (["--against", "RUN", "--out", "RUN"], "is the --against run"),
    (["--windows", "/nonexistent.json"], "no window export sidecar /nonexistent.json"),
])
def test_score_bad_arguments_exit_2_with_one_line(env, argv, match, tmp_path, capsys):
    sub = _submit(env, tmp_path / "s.csv", method="s")
    argv = [str(env["dir"] / "run") if a == "RUN" else a for a in argv]
    assert main(["score", str(sub)] + argv + ([] if "--out" in argv else ["--out", str(tmp_path / "o")])) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1 and not (tmp_path / "o").exists()


def test_no_protocol_is_a_usage_error(env, tmp_path, capsys):
    sub = _submit(env, tmp_path / "s.csv", method="s")
    meta = json.loads(sub.with_suffix(".json").read_text())
    del meta["protocol"], meta["dataset"]
    sub.with_suffix(".json").write_text(json.dumps(meta))
    assert main(["score", str(sub), "--out", str(tmp_path / "o")]) == 2
    assert "no protocol to score against" in capsys.readouterr().err
    # the --against run's configuration is a protocol too (its dataset, folds, validation draws)
    assert main(["score", str(sub), "--against", str(env["dir"] / "run"), "-q", "--out", str(tmp_path / "o")]) == 0
    assert "protocol from the --against run's configuration" in (tmp_path / "o" / "summary.md").read_text()


def test_samples_full_covariance_and_parquet_read_back(env, tmp_path):
    fp = env["export"]["dataset"]["fingerprint"]
    kf = _forecasts(env, "kf")
    write_submission(tmp_path / "kf.parquet", env["folds"], kf, method="kf", fingerprint=fp, cov="full")
    sub = read_submission(tmp_path / "kf.parquet", env["folds"], fp)
    assert sub.tasks == ("trajectory",) and np.allclose(sub.folds[0].cov, kf["B"]["trajectory"].cov)
    # samples: S = 8 draws per (window, step), scored through their mean and covariance
    _, w = env["folds"][0]
    hold = _forecasts(env, "hold")
    rng = np.random.default_rng(1)
    lines = ["fold,trial_id,t,step,sample," + ",".join(f"sample_{n}" for n in w.target_names)]
    draws = {}
    for fold, wf in env["folds"]:
        x = hold[fold]["trajectory"].mean[:, :, None] + rng.normal(0, 1, (len(wf), wf.horizon, 8, 6))
        draws[fold] = x
        for i in range(len(wf)):
            tid = wf.trials[int(wf.trial_index[i])].trial_id
            lines += [f"{fold},{tid},{wf.t[i]},{h + 1},{s}," + ",".join(repr(v) for v in x[i, h, s].tolist())
                      for h in range(wf.horizon) for s in range(8)]
    (tmp_path / "smp.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "smp.json").write_text(json.dumps({"method": "smp", "dataset_fingerprint": fp}))
    sub = read_submission(tmp_path / "smp.csv", env["folds"], fp)
    assert np.allclose(sub.folds[0].mean, draws["B"].mean(axis=2))
    d = draws["B"] - draws["B"].mean(axis=2, keepdims=True)
    assert np.allclose(sub.folds[0].cov, np.einsum("nhsi,nhsj->nhij", d, d) / 7)


# --------------------------------------------------------------------------- leakage
def _diagnose(env, kind):
    fc = _forecasts(env, kind)
    parts = [window_measures(w, fc[fold], env["trials"].select(users=f["train_users"]))
             for f, (fold, w) in zip(env["export"]["protocol"]["folds"], env["folds"])]
    return diagnose(parts, 10.0, 20)


def test_leakage_checks_flag_leaky_forecasts_and_not_causal_ones(env):
    assert _diagnose(env, "hold")["flags"] == [] and _diagnose(env, "kf")["flags"] == []
    gesture = _diagnose(env, "last-gesture")
    assert gesture["flags"] == ["state_agreement"]
    at = next(r for r in gesture["state_agreement"]["steps"] if r["step"] == 10)
    assert at["agree"] == 1.0 and at["oracle_agree"] == 1.0 and at["oracle_accuracy"] < 0.9
    future = _diagnose(env, "future")
    assert "future_closeness" in future["flags"] and future["future_closeness"]["share"] > 0.9
    assert _diagnose(env, "kf")["future_closeness"]["share"] < 0.02
    end = _diagnose(env, "trial-end")
    assert end["boundaries"]["flag"] and end["boundaries"]["trajectory"]["end"]["relative"] < 0.1
    assert all("heuristic" in d["note"].lower() for d in (gesture, future, end))


def test_a_leaky_submission_is_flagged_in_the_summary(env, tmp_path):
    sub = _submit(env, tmp_path / "leak.csv", "last-gesture", description="the true last gesture copied forward")
    out = tmp_path / "score"
    assert main(["score", str(sub), "--against", str(env["dir"] / "run"), "-q", "--out", str(out)]) == 0
    summary = (out / "summary.md").read_text()
    assert "Flagged: state agreement." in summary and "| **FLAG** |" in summary
    assert "leakage checks (heuristics) flag: state agreement" in summary  # in the methods list too
    # ... and beside persist-oracle it scores as persist-oracle does: it is the oracle, undeclared
    rows = read_metrics(out / "metrics.csv")
    acc = {r["method"]: r["value"] for r in rows if r["metric"] == "accuracy" and r["fold"] == "C"
           and r["horizon_step"] == 10}
    assert acc["last-gesture"] == pytest.approx(acc["persist-oracle"])


# --------------------------------------------------------------------------- the example
def test_external_model_example_runs_on_synthetic_data(env, tmp_path):
    spec = importlib.util.spec_from_file_location("external_model", REPO / "examples" / "external_model.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    out = tmp_path / "ext"
    assert example.main(["--config", env["cfg"], "--out", str(out), "--against", str(env["dir"] / "run"),
                         "--epochs", "2", "--hidden", "16"]) == 0
    meta = json.loads((out / "submission.json").read_text())
    assert meta["dataset_fingerprint"] == env["export"]["dataset"]["fingerprint"] and meta["oracle"] is False
    summary = (out / "score" / "summary.md").read_text()
    assert "| tiny-mlp |" in summary and "every window scored: 893 of 893" in summary
    assert {r["method"] for r in read_metrics(out / "score" / "metrics.csv")} == {"hold", "persist-oracle",
                                                                                    "tiny-mlp"}
