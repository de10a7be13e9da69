"""The report's figures: the methods they draw (families, the default, --figure-methods), the state
strip's vocabulary and gaps, the per-user figure."""

import csv
import json

import numpy as np
import pytest

from benchmarks.report.figures import horizon, samples, selection, values
from benchmarks.cli import main
from benchmarks.report.cells import RunCells, method_order, summarize_run

FOLDS = ("B", "C", "D")
AXES = ("x1", "y1", "z1", "x2", "y2", "z2")
STEPS = (5, 10, 20)
FACTORY = {"ref": "dvbase.reference.HoldPredictor", "kf": "dvbase.kalman.predictors.KalmanPredictor",
           "mk": "dvbase.markov.predictors.HMMPredictor", "dv": "davincinet.predictors.DaVinciNetPredictor",
           "gru": "davincinet.gru.GRUPredictor", "cp": "dvbase.conformal.ConformalPredictor",
           "hf": "dvbase.markov.hmm.HMMFilter", "fk": "davincinet.fusion.FusionKVE", "ext": "external submission"}
# method: (factory, oracle, MAE scale in mm at 1 s or None, state accuracy or None, recognition accuracy or None)
METHODS = {
    "hold": ("ref", False, 5.0, None, None),
    "prior": ("ref", False, None, 0.25, None),
    "kf-cv": ("kf", False, 4.5, None, None),
    "kf-singer": ("kf", False, 4.0, None, None),
    "conformal(kf-singer)": ("cp", False, 4.0, None, None),  # the same means: the plain one is the family's best
    "kf-oracle": ("kf", True, 1.0, None, None),  # the lowest MAE, never a family's best
    "hmm": ("mk", False, None, 0.65, None),
    "hsmm": ("mk", False, None, 0.70, None),
    "hmm-filter": ("hf", False, None, None, 0.78),
    "davincinet-kin": ("dv", False, 4.1, 0.62, None),
    "fusion-kve": ("fk", False, None, None, 0.80),
    "gru": ("gru", False, 4.2, 0.60, None),
    "gru-kf": ("gru", False, 3.9, 0.55, None),
    "my-submission": ("ext", False, 4.4, None, None),  # no known family: one of its own
    "persist-oracle": ("ref", True, None, 0.90, None),
    "markov-oracle": ("mk", True, None, 0.80, None),
    "semi-markov-oracle": ("mk", True, None, 0.85, None),
}


def _row(method, task, fold, step, variable, metric, value):
    return {"dataset": "d", "method": method, "task": task, "fold": fold, "horizon_step": step,
            "horizon_s": step / 10, "variable": variable, "metric": metric, "value": float(value), "n": 100}


def make_rows() -> list[dict]:
    rows = []
    for method, (_, _, mae, acc, rec) in METHODS.items():
        for k, fold in enumerate(FOLDS):
            user = 1.0 + 0.15 * k  # the users differ
            for step in STEPS:
                if mae is not None:
                    for j, v in enumerate(AXES + ("d1", "d2")):
                        rows.append(_row(method, "trajectory", fold, step, v, "mae",
                                         mae * step / 10 * user * (1 + 0.05 * j)))
                if acc is not None:
                    for metric in ("accuracy", "macro_f1"):
                        rows.append(_row(method, "state", fold, step, "state", metric, acc / user - 0.01 * step))
            if rec is not None:
                for metric in ("accuracy", "macro_f1"):
                    rows.append(_row(method, "estimate", fold, 0, "state", metric, rec / user))
    return rows


def make_manifest(spec="synthetic", names=tuple(f"G{i}" for i in range(1, 9)), name="synthetic") -> dict:
    tasks = {m: [t for t, x in (("trajectory", v[2]), ("state", v[3]), ("estimate", v[4])) if x is not None]
             for m, v in METHODS.items()}
    return {"methods": list(METHODS), "folds": list(FOLDS), "seed": 0,
            "config": {"horizons": list(STEPS), "t_obs": 20, "seed": 0, "preset": "quick"},
            "dataset": {"name": name, "spec": spec, "state_names": list(names), "target_names": list(AXES),
                        "rate_hz": 10.0},
            "method_info": {m: {"factory": FACTORY[v[0]], "oracle": v[1], "tasks": tasks[m]}
                            for m, v in METHODS.items()}}


@pytest.fixture(scope="module")
def run():
    rows, manifest = make_rows(), make_manifest()
    methods = method_order(manifest, rows)
    return RunCells(summarize_run(rows, manifest, methods, seed=0), manifest, methods)


def labels(ax) -> list[str]:
    """The labelled lines of a panel (not the band edges)."""
    return [ln.get_label() for ln in ax.get_lines() if not ln.get_label().startswith("_")]


def test_families_come_from_the_factory_then_the_name():
    manifest = make_manifest()
    assert {m: selection.method_family(manifest, m) for m in ("hold", "kf-oracle", "conformal(kf-singer)", "hsmm",
                                                        "fusion-kve", "gru-kf", "my-submission")} == {
        "hold": "reference", "kf-oracle": "kalman", "conformal(kf-singer)": "kalman", "hsmm": "markov",
        "fusion-kve": "davincinet", "gru-kf": "gru", "my-submission": "my-submission"}
    bare = {}  # an older manifest, without factories
    assert [selection.method_family(bare, m) for m in ("kf-ca", "semi-markov-oracle", "davincinet-state-q",
                                               "temperature(hsmm)", "persist-oracle", "fake-cv")] == [
        "kalman", "markov", "davincinet", "markov", "reference", "fake-cv"]


def test_the_default_is_the_best_of_each_family_plus_hold_and_never_an_oracle(run):
    cells, manifest, methods = run
    sel = selection.default_selection(run)
    assert sel["trajectory"] == ["hold", "kf-singer", "davincinet-kin", "gru-kf", "my-submission"]
    families = [selection.method_family(manifest, m) for m in sel["trajectory"]]
    assert len(set(families)) == len(families)
    assert not any(manifest["method_info"][m]["oracle"] for m in sel["trajectory"])
    # fig5: the best of each family (by accuracy at 1 s), prior, and of three oracles the best one
    assert sel["state"] == ["prior", "hsmm", "davincinet-kin", "gru", "persist-oracle"]
    assert sel["estimate"] == ["hmm-filter", "fusion-kve"]
    fig = horizon.fig_mae(run)
    head = fig.axes[-2]  # the headline panel (the legend's axes is last)
    assert head.get_title().startswith("headline: mean over x1..z2")
    assert labels(head) == ["hold (reference)", "kf-singer (Kalman)", "davincinet-kin (daVinciNet)",
                            "gru-kf (learned gru)", "my-submission"]
    assert "best of each family" in fig.get_suptitle()
    styles = selection.family_styles(manifest, sel["trajectory"])
    assert len({str(s["linestyle"]) for s in styles.values()}) == len(styles)  # a line style per family
    drawn = [ln for ln in head.get_lines() if not ln.get_label().startswith("_")]
    assert [ln.get_marker() for ln in drawn] == [styles[m]["marker"] for m in sel["trajectory"]]
    # the headline is the mean over x1..z2 (the per-fold mean of stats' "xyz"), one y-scale per row
    s, mean = (head.get_lines()[0].get_xdata(), head.get_lines()[0].get_ydata())
    assert np.isclose(mean[list(s).index(1.0)], np.mean([5.0 * (1 + 0.05 * j) for j in range(6)]) * 1.15)
    x1, y1 = fig.axes[0], fig.axes[1]
    assert x1.get_ylim() == y1.get_ylim() and x1.get_title() == "x1"


def test_figure_methods_restrict_the_lines(run):
    cells, manifest, methods = run
    fig = horizon.fig_mae(run, shown=["gru", "hold"])
    for ax in fig.axes:
        if ax.get_visible() and ax.get_lines():
            assert labels(ax) == ["gru (learned gru)", "hold (reference)"]
    assert "--figure-methods" in fig.get_suptitle()
    fig = horizon.fig_accuracy(run, shown=["hold", "gru", "markov-oracle", "hmm-filter"])
    assert fig.axes[0].get_legend_handles_labels()[1] == [
        "gru (learned gru)", "markov-oracle (Markov/HMM, oracle)",
        "hmm-filter (Markov/HMM), recognition at 0 s"]  # hold has no states
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    assert lines["markov-oracle (Markov/HMM, oracle)"].get_linestyle() == "--"
    assert lines["gru (learned gru)"].get_linestyle() == "-"
    sel = selection.figure_selection(run, ["hold"])  # what --figure-methods hands the report
    assert sel == {"trajectory": ["hold"], "state": [], "estimate": []}
    assert horizon.fig_accuracy(run, shown=sel["state"] + sel["estimate"]) is None
    assert labels(horizon.fig_mae(run, shown=sel["trajectory"]).axes[0]) == ["hold (reference)"]
    assert selection.figure_selection(run)["trajectory"][0] == "hold"  # the default again


def test_a_forecaster_that_also_recognises_is_drawn_once_and_is_a_learned_gru():
    rows, manifest = make_rows(), make_manifest()
    for fold in FOLDS:
        for metric in ("accuracy", "macro_f1"):
            rows += [_row("rnn-filter", "state", fold, step, "state", metric, 0.9 - 0.01 * step) for step in STEPS]
            rows.append(_row("rnn-filter", "estimate", fold, 0, "state", metric, 0.95))
    manifest["methods"].append("rnn-filter")
    manifest["method_info"]["rnn-filter"] = {"factory": "davincinet.recognizer.RNNFilter", "oracle": False,
                                             "tasks": ["estimate", "state"]}
    assert selection.method_family(manifest, "rnn-filter") == selection.method_family({}, "rnn-filter") == "gru"
    methods = method_order(manifest, rows)
    fig = horizon.fig_accuracy(RunCells(summarize_run(rows, manifest, methods, seed=0), manifest, methods))
    shown = fig.axes[0].get_legend_handles_labels()[1]
    assert len(shown) == len(set(shown))  # selected as a forecaster and as a recogniser, drawn once as each
    assert {"rnn-filter (learned gru)", "rnn-filter (learned gru), recognition at 0 s"} <= set(shown)


def test_fig5_gives_each_family_a_colour_and_a_marker_and_dashes_the_oracles(run):
    cells, manifest, methods = run
    fig = horizon.fig_accuracy(run)
    lines = [ln for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert [ln.get_label().split(" ")[0] for ln in lines] == ["prior", "hsmm", "davincinet-kin", "gru",
                                                              "persist-oracle"]
    plain = [ln for ln in lines if "oracle" not in ln.get_label()]
    assert len({ln.get_color() for ln in plain}) == len({ln.get_marker() for ln in plain}) == len(plain) == 4
    assert [ln.get_linestyle() for ln in lines] == ["-", "-", "-", "-", "--"]
    assert len(fig.legends[0].get_texts()) == 7  # 5 lines and 2 recognition points: no longer 18


def _strip_samples(rate=10.0):
    t = np.arange(29, 120)  # t_obs = 20 rows observed, 1 s (10 steps) ahead: the first forecast is row 29
    true = np.repeat([0, 1, 2, 3, 4, 5, 6, 7, 8], 11)[:t.size]
    true[40:45] = -1  # unlabeled frames
    pred = np.roll(np.clip(true, 0, None), 3)
    return {"hsmm": {"trial_id": np.array("Suturing_B001"), "rate_hz": np.array(rate), "state_step": np.array(10),
                     "state_t": t, "state_true": true, "state_pred": pred}}


def _legend(fig) -> list[str]:
    return [t.get_text() for t in fig.legends[0].get_texts()]


def test_the_strip_names_the_gestures_and_the_white_gaps(tmp_path):
    names = ("G1", "G2", "G3", "G4", "G5", "G6", "G8", "G9", "G10", "G11")
    # a JIGSAWS copy without a gesture list (like the shared one): the JIGSAWS vocabulary
    manifest = make_manifest(f"jigsaws:{tmp_path / 'Suturing'}", names, "jigsaws-suturing")
    legend = _legend(samples.fig_state_strip(_strip_samples(), "B", manifest, ["hsmm"]))
    assert legend[0] == "G1 reaching for needle with right hand"
    assert "G10 loosening more suture" in legend
    assert legend[-1] == "white: no forecast yet (the first 2.9 s) / unlabeled frame"
    # a readme in the data folder that lists the gestures wins
    (tmp_path / "Suturing").mkdir()
    (tmp_path / "Suturing" / "readme.txt").write_text("Gesture used in each task:\nSuturing: 1, 2, 3\n\n"
                                                      "G1: reach out\nG2 Positioning the needle\n")
    legend = _legend(samples.fig_state_strip(_strip_samples(), "B", manifest, ["hsmm"]))
    assert legend[:3] == ["G1 reach out", "G2 Positioning the needle", "G3"]
    # the synthetic dataset's own vocabulary; a table dataset: the labels alone
    from dvbase.data.synthetic import STATE_DESCRIPTIONS

    legend = _legend(samples.fig_state_strip(_strip_samples(), "B", make_manifest(), ["hsmm"]))
    assert legend[0] == f"G1 {STATE_DESCRIPTIONS['G1']}"
    legend = _legend(samples.fig_state_strip(_strip_samples(), "B", make_manifest("table:spec.toml", names, "t"),
                                       ["hsmm"]))
    assert legend[:2] == ["G1", "G2"]


def test_the_per_user_figure_has_one_x_position_per_fold(run):
    cells, manifest, methods = run
    fig = horizon.fig_per_user(run)
    mae_ax, acc_ax = fig.axes
    for ax in (mae_ax, acc_ax):
        assert [t.get_text() for t in ax.get_xticklabels()] == list(FOLDS)
        for ln in ax.get_lines():
            assert np.array_equal(np.round(ln.get_xdata()), np.arange(len(FOLDS)))
    assert labels(mae_ax)[0] == "hold (reference)" and labels(acc_ax)[0] == "prior (reference)"
    hold = mae_ax.get_lines()[0].get_ydata()  # user D's mean MAE over x1..z2 at 1 s
    assert np.isclose(hold[2], np.mean([5.0 * (1 + 0.05 * j) for j in range(6)]) * 1.3)
    fig = horizon.fig_per_user(run, shown=["gru"])
    assert [labels(ax) for ax in fig.axes] == [["gru (learned gru)"], ["gru (learned gru)"]]


def test_the_per_user_numbers_are_computed_without_a_figure(run):
    cells, manifest, methods = run
    (traj, mae, scale, _, task, _), (state, acc, *_) = values.per_user_panels(run)
    assert task == "trajectory" and scale == 1.0 and traj[0] == "hold" and state[0] == "prior"
    assert list(mae["hold"]) == list(FOLDS)  # user D: the mean over x1..z2 at 1 s
    assert np.isclose(mae["hold"]["D"], np.mean([5.0 * (1 + 0.05 * j) for j in range(6)]) * 1.3)


def test_the_selection_and_the_numbers_need_no_matplotlib():
    import subprocess
    import sys

    code = ("import sys, benchmarks.report.figures.selection, benchmarks.report.figures.values; "
            "sys.exit('matplotlib' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# ------------------------------------------------------------------ --figure-methods on the command line
def write_run(folder, rows, manifest):
    folder.mkdir()
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


@pytest.fixture
def drawn(monkeypatch):
    """The ``shown`` of every fig4 / fig5 the report draws."""
    seen = {"fig_mae": [], "fig_accuracy": []}
    for name in seen:
        original = getattr(horizon, name)

        def record(*args, _name=name, _original=original, **kw):
            seen[_name].append(kw.get("shown"))
            return _original(*args, **kw)

        monkeypatch.setattr(horizon, name, record)
    return seen


def test_report_draws_the_named_methods_and_refuses_an_unknown_one(tmp_path, capsys, drawn):
    rows = [r for r in make_rows() if r["method"] in ("hold", "kf-singer", "gru", "prior")]
    manifest = make_manifest()
    manifest["methods"] = ["hold", "kf-singer", "gru", "prior"]
    folder = write_run(tmp_path / "run", rows, manifest)
    assert main(["report", str(folder), "--figure-methods", "hold", "nope", "kf-cv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'nope', 'kf-cv' are not methods of this run" in err[0] and "allowed: hold" in err[0]
    assert sorted(p.name for p in folder.iterdir()) == ["manifest.json", "metrics.csv"]  # nothing written
    assert main(["report", str(folder), "--figure-methods"]) == 2
    assert "--figure-methods needs at least one" in capsys.readouterr().err
    assert main(["report", str(folder), "--figure-methods", "gru,hold"]) == 0
    assert drawn["fig_mae"] == [["gru", "hold"]] and drawn["fig_accuracy"] == [["gru"]]
    assert (folder / "figures" / "fig_per_user.png").exists()
    # none of the named methods has states: no fig5, and not an earlier report's either
    assert main(["report", str(folder), "--figure-methods", "hold"]) == 0
    assert not (folder / "figures" / "fig5_accuracy_vs_horizon.png").exists()
    assert main(["report", str(folder)]) == 0  # the default again
    assert drawn["fig_mae"][-1] is None and (folder / "figures" / "fig5_accuracy_vs_horizon.png").exists()


def test_run_checks_figure_methods_before_writing_and_hands_them_to_its_report(tmp_path, capsys, drawn):
    from test_suite_fakes import SMALL_CONFIG

    (tmp_path / "c.toml").write_text(SMALL_CONFIG)
    args = ["run", "-q", "--config", str(tmp_path / "c.toml"), "--methods", "hold", "prior", "--folds", "B",
            "--horizons", "10"]
    assert main(args + ["--out", str(tmp_path / "bad"), "--figure-methods", "kf-cv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'kf-cv' is not a method of this run; allowed: hold, prior" in err[0]
    assert not (tmp_path / "bad").exists()
    assert main(args + ["--out", str(tmp_path / "ok"), "--figure-methods", "prior"]) == 0
    assert drawn["fig_mae"] == [[]] and drawn["fig_accuracy"] == [["prior"]]
    assert not (tmp_path / "ok" / "figures" / "fig4_mae_vs_horizon.png").exists()
