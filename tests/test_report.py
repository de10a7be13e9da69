"""The report: statistics over folds, the paper-shaped tables, the figures and summary.md."""

import csv
import io
import re

import numpy as np
import pytest
from scipy.stats import bootstrap, wilcoxon

from benchmarks.cli import main
from benchmarks.report.cells import RunCells, summarize_run
from benchmarks.report.formatting import md_cell, tex_cell
from benchmarks.report.notes import hold_limited, marks_note
from benchmarks.report.quoted import printed_decimals, quoted_number, row_decimals
from benchmarks.report.stats import bootstrap_ci, derived_rows, mark_cells, summarize, wilcoxon_p
from benchmarks.report.summary import summary_markdown
from benchmarks.report.tables import table2, table2b, table3
from test_paper import tex_problems
from test_suite_fakes import fake_methods

FOLDS = ("B", "C", "D", "E", "F", "G")


def rows_of(spec: dict) -> list[dict]:
    """``{method: {(task, step, variable, metric): [value per fold]}}`` as metric rows."""
    rows = []
    for method, cells in spec.items():
        for (task, step, variable, metric), values in cells.items():
            for fold, v in zip(FOLDS, values):
                rows.append({"dataset": "d", "method": method, "task": task, "fold": fold, "horizon_step": step,
                             "horizon_s": step / 10, "variable": variable, "metric": metric, "value": float(v),
                             "n": 100})
    return rows


MANIFEST = {"methods": ["hold", "kf_cv", "markov", "persist-oracle", "hmm-filter"], "folds": list(FOLDS),
            "dataset": {"name": "d", "target_names": ["x1", "y1", "z1", "x2", "y2", "z2"]},
            "method_info": {"persist-oracle": {"oracle": True}}}


def test_bootstrap_ci_is_scipys_percentile_bootstrap_cell_by_cell():
    v = np.random.default_rng(1).normal(size=(3, 6))
    lo, hi = bootstrap_ci(v, seed=5)
    for i in range(3):
        ref = bootstrap((v[i],), np.mean, n_resamples=4999, method="percentile", rng=np.random.default_rng(5),
                        batch=500).confidence_interval
        assert lo[i] == ref.low and hi[i] == ref.high
        assert lo[i] < v[i].mean() < hi[i]
    lo, hi = bootstrap_ci(np.full((1, 6), 2.5))
    assert lo[0] == hi[0] == 2.5
    lo, hi = bootstrap_ci(np.ones((2, 1)))
    assert np.isnan(lo).all() and np.isnan(hi).all()
    # seeded: the same seed gives the same interval
    assert np.array_equal(bootstrap_ci(v, seed=3)[0], bootstrap_ci(v, seed=3)[0])


def test_wilcoxon_p_pairs_by_fold():
    a = {"B": 1.0, "C": 2.0, "D": 3.5, "E": 4.0, "F": 5.0, "G": 7.0}
    b = {"G": 6.1, "F": 5.5, "E": 3.0, "D": 3.0, "C": 1.0, "B": 0.5, "X": 9.0}
    x, y = np.array([a[f] for f in FOLDS]), np.array([b[f] for f in FOLDS])
    assert wilcoxon_p(a, b) == pytest.approx(wilcoxon(x, y).pvalue)
    assert wilcoxon_p(a, dict(a)) == 1.0
    assert np.isnan(wilcoxon_p({"B": 1.0}, {"B": 2.0}))
    # every user agrees: the smallest two-sided p with 6 folds, 2 / 2**6
    assert wilcoxon_p({f: 1.0 + i for i, f in enumerate(FOLDS)},
                      {f: 2.0 + 1.1 * i for i, f in enumerate(FOLDS)}) == pytest.approx(2 / 64)


VARIABLES = ("x1", "y1", "z1", "d1", "x2", "y2", "z2", "d2")


def _spec():
    t = "trajectory"
    steps = (5, 10, 20)
    kf = {(t, 10, v, m): [3.0 + i for i in range(6)] for v in VARIABLES for m in ("rmse", "mae", "mape")}
    kf[(t, 10, "x1", "mae")] = [2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    kf[(t, 10, "y1", "mae")] = [3.0, 4.0, 5.0, 6.0, 7.0, 13.0]
    return {
        "hold": {(t, 10, v, m): [4.0 + i for i in range(6)] for v in VARIABLES for m in ("rmse", "mae", "mape")},
        "kf_cv": kf,
        "markov": {("state", s, "state", m): [0.5 + 0.01 * i - 0.01 * s for i in range(6)]
                   for s in steps for m in ("accuracy", "macro_f1")}
        | {("state", s, "state", "brier"): [0.6] * 6 for s in steps},
        "persist-oracle": {("state", s, "state", m): [0.9] * 6 for s in steps for m in ("accuracy", "macro_f1")}
        | {("state", s, "state", "brier"): [0.2] * 6 for s in steps},
        "hmm-filter": {("estimate", 0, "state", m): [0.7] * 6 for m in ("accuracy", "macro_f1", "brier")},
    }


def test_summarize_finds_the_best_and_tests_against_it():
    cells = summarize(rows_of(_spec()), oracles=["persist-oracle"], seed=0)
    at = {(c["method"], c["task"], c["horizon_step"], c["variable"], c["metric"]): c for c in cells}
    kf = at[("kf_cv", "trajectory", 10, "z1", "mae")]
    hold = at[("hold", "trajectory", 10, "z1", "mae")]
    assert kf["best"] and not hold["best"] and hold["best_method"] == "kf_cv"
    assert kf["mean"] == pytest.approx(5.5) and kf["std"] == pytest.approx(np.std(np.arange(6), ddof=1))
    assert kf["ci_low"] < 5.5 < kf["ci_high"] and kf["n_folds"] == 6
    assert hold["p_vs_best"] == pytest.approx(1 / 32)  # every user agrees; the differences are all 1
    assert np.isnan(kf["p_vs_best"])
    # the oracle is shown but never the best
    acc = {m: at[(m, "state", 10, "state", "accuracy")] for m in ("markov", "persist-oracle")}
    assert acc["markov"]["best"] and not acc["persist-oracle"]["best"] and acc["persist-oracle"]["oracle"]
    # the xyz mean over the six axes, per fold
    xyz = at[("kf_cv", "trajectory", 10, "xyz", "mae")]
    per_fold = np.mean([[2.0, 3.0, 4.0, 5.0, 6.0, 7.0], [3.0, 4.0, 5.0, 6.0, 7.0, 13.0]]
                       + [[3.0 + i for i in range(6)]] * 4, axis=0)
    assert xyz["mean"] == pytest.approx(per_fold.mean())
    assert ("kf_cv", "trajectory", 10, "xyz", "rmse") in at and ("kf_cv", "trajectory", 10, "xyz", "mape") not in at


def test_table2_has_the_papers_shape_marks_and_formats():
    cells = summarize(rows_of(_spec()), oracles=["persist-oracle"], seed=0)
    t2 = table2(RunCells(cells, MANIFEST, MANIFEST["methods"]))
    md = t2["md"]
    assert "Table II: trajectory prediction at 1 s" in md
    assert "| method | metric | x1 | y1 | z1 | d1 | x2 | y2 | z2 | d2 | mean x,y,z |" in md
    lines = md.splitlines()
    i = lines.index(next(line for line in lines if line.startswith("| hold | RMSE (mm) |")))
    assert lines[i + 1].startswith("|  | MAE (mm) |") and lines[i + 2].startswith("|  | MAPE (%) |")
    assert "**4.50** ± 1.87 [" in md  # kf_cv's z1 MAE is the best: bold
    # hold, significantly worse than the bold cell (every user agrees): ▼, where the old report starred it
    assert "| hold | RMSE (mm) | 6.50▼ ± 1.87 [" in md and "*" not in md.replace("**", "")
    # y1 MAE: kf_cv is best by its mean, but one user disagrees, so hold gets no mark
    assert lines[i + 4].split(" | ")[3].startswith("**6.33**")
    assert lines[i + 1].split(" | ")[3].startswith("6.50 ± 1.87")
    assert "▲ / ▼: significantly better / worse than the bold cell of the column" in md.split("| kf_cv |")[-1]
    tex = t2["tex"]
    for cmd in ("\\toprule", "\\midrule", "\\bottomrule", "\\textbf{", "$^{\\blacktriangledown}$", "kf\\_cv",
                "$x_{1}$", "\\scriptsize[", "\\caption{Trajectory prediction at 1 s (d)."):
        assert cmd in tex
    assert "±" not in tex and "$\\pm$" in tex and "$^{*}$" not in tex
    assert tex.startswith("% table2.tex: a booktabs table") and "%   \\usepackage{booktabs,amssymb}" in tex
    recs = list(csv.DictReader(io.StringIO(t2["csv"])))
    assert {r["metric"] for r in recs} == {"rmse", "mae", "mape"} and {r["method"] for r in recs} == {"hold", "kf_cv"}
    assert float(next(r for r in recs if r["method"] == "kf_cv" and r["variable"] == "z1" and r["metric"] == "mae")
                 ["mean"]) == pytest.approx(5.5)


def test_table3_has_accuracy_at_three_horizons_and_the_recognition_block():
    cells = summarize(rows_of(_spec()), oracles=["persist-oracle"], seed=0)
    t3 = table3(RunCells(cells, MANIFEST, MANIFEST["methods"]))
    md = t3["md"]
    assert "| method | accuracy 0.5 s | accuracy 1 s | accuracy 2 s | macro-F1 1 s | Brier 1 s |" in md
    assert "| markov | **47.5** ± 1.9 [" in md  # 0.5 s: 0.45 + 0.01 i
    # the oracle is better than markov for every user, yet not marked: it reads the labels, it is no competitor
    # (the old report starred it, 90.0*, as if it were a significant rival)
    assert "| persist-oracle | 90.0 ± 0.0 [90.0, 90.0]" in md
    assert "Oracles read the true labels: never bold, never marked." in md
    assert "Current-frame recognition" in md and "| hmm-filter | **70.0** ± 0.0" in md
    assert "\\begin{tabular}{lrrrrr}" in t3["tex"] and "Recognition (0 s)" in t3["tex"]
    assert "\\caption{Surgical state prediction (d)." in t3["tex"]
    # a run without the sequence metrics reports as before
    assert "| method | accuracy | macro-F1 | Brier |\n|---|---|---|---|" in md and "Edit" not in md + t3["tex"]
    assert "Accuracy and macro-F1 in %." in md and "\\begin{tabular}{lrrr}" in t3["tex"]


def test_table3_recognition_block_has_edit_and_segmental_f1_where_the_run_has_them():
    from benchmarks.report.glossary import glossary

    spec = _spec()
    seq = {"edit": [60.0 + i for i in range(6)], "f1_10": [70.0] * 6, "f1_25": [65.0] * 6,
           "f1_50": [50.0 + i for i in range(6)]}
    spec["hmm-filter"] |= {("estimate", 0, "state", m): v for m, v in seq.items()}
    # a second estimator, below hmm-filter for every user in edit and F1@50, tied in F1@10
    spec["hsmm-filter"] = {("estimate", 0, "state", m): [0.6] * 6 for m in ("accuracy", "macro_f1", "brier")} | {
        ("estimate", 0, "state", m): [x - 5.0 if m in ("edit", "f1_50") else x for x in v] for m, v in seq.items()}
    # a forecaster's 1 s rows (in metrics.csv and per_horizon.csv only, not in the table)
    spec["markov"] |= {("state", 10, "state", m): [40.0] * 6 for m in seq}
    manifest = {**MANIFEST, "methods": MANIFEST["methods"] + ["hsmm-filter"]}
    cells = summarize_run(rows_of(spec), manifest, manifest["methods"])
    t3 = table3(RunCells(cells, manifest, manifest["methods"]))
    md = t3["md"]
    assert ("| method | accuracy | macro-F1 | Brier | Edit | F1@10 | F1@25 | F1@50 |\n"
            "|---|---|---|---|---|---|---|---|") in md
    # higher is better: hmm-filter is bold, hsmm-filter worse for every user (p = 1/32 < 0.05); F1@10 tied: no mark
    # (hsmm-filter has the better Brier)
    assert "| hmm-filter | **70.0** ± 0.0 [70.0, 70.0] | **70.0** ± 0.0 [70.0, 70.0] | 0.700▼ ± 0.000" in md
    line = next(x for x in md.splitlines() if x.startswith("| hmm-filter |")).split(" | ")
    assert line[4].startswith("**62.50** ± 1.87 [") and line[5].startswith("**70.00** ± 0.00")
    assert line[7].startswith("**52.50** ± 1.87")
    line = next(x for x in md.splitlines() if x.startswith("| hsmm-filter |")).split(" | ")
    assert line[4].startswith("57.50▼ ± 1.87") and line[5].startswith("70.00 ± 0.00") and line[7].startswith("47.50▼")
    assert "Edit, F1@10, F1@25 and F1@50 in % (Edit and F1 per test trial" in md
    assert "\\begin{tabular}{lrrrrrrr}" in t3["tex"] and "Recognition (0 s) & accuracy & macro-F1 & Brier & Edit & F1@10" \
        in t3["tex"] and "$^{\\blacktriangledown}$" in t3["tex"]
    assert "| markov | " in md and "40.0" not in md  # the forecaster's sequence rows are not in Table III
    recs = list(csv.DictReader(io.StringIO(t3["csv"])))
    assert {r["metric"] for r in recs if r["task"] == "estimate"} >= {"edit", "f1_10", "f1_25", "f1_50"}
    best = next(r for r in recs if r["method"] == "hmm-filter" and r["metric"] == "edit")
    assert best["best"] == "True" and best["better"] == "higher"
    # benchmarks.report.stats ranks them itself (higher is better), like accuracy
    assert all(c["better"] == "higher" for c in cells if c["metric"] in seq)
    text = "\n".join(glossary(t3["body"], {c["metric"] for c in cells}))
    assert "- **Edit**: the edit score" in text and "- **F1@10, F1@25, F1@50**: the segmental F1" in text
    assert "  - **edit, f1_10, f1_25, f1_50**: " in text
    run = RunCells(summarize_run(rows_of(_spec()), MANIFEST, MANIFEST["methods"]), MANIFEST, MANIFEST["methods"])
    assert "**Edit**" not in "\n".join(glossary(table3(run)["body"]))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    (tmp / "c.toml").write_text('horizons = "1-20"\n[synthetic]\nn_users = 4\ntrials_per_user = 1\n'
                                'cycles = [1, 2]\nvideo = false\n')
    with fake_methods():
        rc = main(["run", "-q", "--config", str(tmp / "c.toml"), "--out", str(tmp / "run"), "--methods",
                   "hold", "fake-cv", "fake-joint", "prior", "persist-oracle", "fake-est"])
    assert rc == 0
    return tmp / "run"


def test_a_run_writes_tables_figures_and_summary(run_dir):
    import matplotlib.image as mpimg

    for name in ("table2", "table3"):
        for ext in ("md", "tex", "csv"):
            assert (run_dir / "tables" / f"{name}.{ext}").stat().st_size > 200
    per_h = list(csv.DictReader(open(run_dir / "tables" / "per_horizon.csv")))
    assert {int(r["horizon_step"]) for r in per_h if r["task"] == "trajectory"} == set(range(1, 21))
    for stem in ("fig4_mae_vs_horizon", "fig5_accuracy_vs_horizon", "fig6_state_strip", "fig_trajectory_sample",
                 "fig_per_user"):
        img = mpimg.imread(run_dir / "figures" / f"{stem}.png")
        assert img.shape[0] > 300 and img.shape[1] > 600
        assert img[..., :3].std() > 0.05  # not a blank canvas
        assert (run_dir / "figures" / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
    summary = (run_dir / "summary.md").read_text()
    assert "# dvbench run: synthetic" in summary and "### Trajectory MAE (mm) at 1 s" in summary
    assert "| persist-oracle |" in summary and "`fake-est` (estimate)" in summary
    import re
    for link in re.findall(r"\]\(([^)]+)\)", summary):
        assert (run_dir / link).exists(), link


def test_report_command_rewrites_a_copied_folder_without_the_registry(run_dir, tmp_path, capsys):
    # a results folder copied elsewhere reports from its manifest alone: the fakes are not registered now
    import shutil

    from benchmarks import registry

    assert "fake-cv" not in registry.names()
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("cache", "tables", "figures", "summary.md"))
    assert main(["report", str(copy)]) == 0
    assert "wrote" in capsys.readouterr().out
    for name in ("table2.md", "table3.tex", "per_horizon.csv"):  # seeded: the same bytes again
        assert (copy / "tables" / name).read_bytes() == (run_dir / "tables" / name).read_bytes()
    assert (copy / "figures" / "fig_trajectory_sample.png").exists()
    assert "fake-cv" in (copy / "summary.md").read_text()


def test_report_of_a_folder_without_a_run_is_a_usage_error(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "has no metrics.csv" in err and len(err.splitlines()) == 1


# ------------------------------------------------------------------ marks, notes, Table IIb, the summary
def test_marks_follow_the_users_and_spare_the_oracles():
    # 12 users: "b" beats "a" for 11 of them, by a little, and loses by a lot for one; "a" is best by its mean
    folds = [f"U{i:02d}" for i in range(12)]
    a = [10.0 + 0.1 * i for i in range(12)]
    b = [x - 0.5 - 0.01 * i for i, x in enumerate(a[:11])] + [a[11] + 60.0]
    c = [x + 1.0 + 0.01 * i for i, x in enumerate(a)]
    rows = [{"dataset": "d", "method": m, "task": "trajectory", "fold": f, "horizon_step": 10, "horizon_s": 1.0,
             "variable": "x1", "metric": "mae", "value": v, "n": 10}
            for m, vals in (("a", a), ("b", b), ("c", c), ("seer-oracle", [x - 2.0 for x in a]))
            for f, v in zip(folds, vals)]
    manifest = {"methods": ["a", "b", "c", "seer-oracle"], "folds": folds,
                "method_info": {"seer-oracle": {"oracle": True}}}
    cells = {x["method"]: x for x in summarize_run(rows, manifest, manifest["methods"]) if x["variable"] == "x1"}
    assert cells["a"]["best"] and cells["b"]["mean"] > cells["a"]["mean"]
    assert all(cells[m]["p_vs_best"] < 0.05 for m in ("b", "c", "seer-oracle"))
    # b's mean is worse, but 11 of 12 users say it is better: the mark is the test's direction
    assert cells["b"]["mark"] == "▲" and md_cell(cells["b"]).startswith(f"{cells['b']['mean']:.2f}▲ ± ")
    assert cells["c"]["mark"] == "▼" and "$^{\\blacktriangledown}$" in tex_cell(cells["c"])
    assert cells["seer-oracle"]["mark"] == "" and md_cell(cells["a"]).startswith("**")
    # without per-fold values, the means give the direction
    bare = mark_cells([dict(x, folds={}) for x in cells.values()])
    assert {x["method"]: x["mark"] for x in bare} == {"a": "", "b": "▼", "c": "▼", "seer-oracle": ""}
    # higher is better: an accuracy below the best's is worse
    acc = [dict(r, metric="accuracy", value=1 - r["value"] / 100) for r in rows if r["method"] in ("a", "c")]
    marks = {x["method"]: x["mark"] for x in summarize_run(acc, manifest, manifest["methods"])}
    assert marks == {"a": "", "c": "▼"}


def test_too_few_folds_say_so_in_the_marks_note():
    assert "With 1 LOUO fold there is no test" in marks_note({"folds": ["B"]})
    assert "smallest attainable p is 2 / 32 = 0.0625, so no cell can be marked" in marks_note({"folds": list("BCDEF")})
    assert "attainable" not in marks_note({"folds": list(FOLDS)})


def _with_hold_twin(spec):
    """``kf-ca``: hold to every digit at steps 5 and 10; ``kf-cv``: hold but 1e-6 mm off in one fold."""
    t = "trajectory"
    spec["hold"] |= {(t, 5, v, "mae"): [1.0 + i for i in range(6)] for v in VARIABLES}
    spec["kf-ca"] = {k: list(v) for k, v in spec["hold"].items()}
    spec["kf-cv"] = {k: list(v) for k, v in spec["hold"].items()}
    spec["kf-cv"][(t, 10, "x2", "mae")][3] += 1e-6
    return spec


def test_a_method_tuned_to_hold_gets_a_note_under_table2():
    spec = _with_hold_twin(_spec())
    manifest = {**MANIFEST, "methods": ["hold", "kf-cv", "kf-ca", "kf_cv"]}
    cells = summarize_run(rows_of(spec), manifest, manifest["methods"])
    assert hold_limited(cells, manifest["methods"]) == ["kf-ca"]  # kf-cv is 1e-6 mm off in one fold
    t2 = table2(RunCells(cells, manifest, manifest["methods"]))
    note = ("`kf-ca` is tuned to hold (its fitted noise chose the hold limit): its MAE equals `hold`'s in every "
            "fold at every step (within 1e-9 mm).")
    assert t2["notes"] == [note] and t2["md"].rstrip().endswith(note)
    assert "\\texttt{kf-ca} is tuned to hold" in t2["tex"]
    # without per-fold values (cells straight from summarize) there is no evidence, so no note
    assert table2(RunCells(summarize(rows_of(spec)), manifest, manifest["methods"]))["notes"] == []


PROPER = (("crps", ("x1", "y1", "z1", "x2", "y2", "z2")), ("interval95", ("x1", "y1", "z1", "x2", "y2", "z2")),
          ("energy", ("arm1", "arm2")), ("coverage95", ("arm1", "arm2", "all")))


def _with_proper_scores(spec):
    t = "trajectory"
    for method, base in (("kf_cv", 2.0), ("kf-wide", 3.0)):
        spec.setdefault(method, {k: [x + 0.5 for x in v] for k, v in spec["kf_cv"].items()})
        for metric, variables in PROPER:
            for j, v in enumerate(variables):
                if metric == "coverage95":
                    vals = [0.90 + 0.01 * i for i in range(6)] if method == "kf_cv" else [0.99] * 6
                else:
                    vals = [base + 0.1 * j + 0.2 * i for i in range(6)]
                spec[method][(t, 10, v, metric)] = vals
    return spec


def test_table2b_gives_the_proper_scores_and_says_no_spread():
    spec = _with_proper_scores(_spec())
    manifest = {**MANIFEST, "methods": ["hold", "kf_cv", "kf-wide", "markov"]}
    cells = summarize_run(rows_of(spec), manifest, manifest["methods"])
    t = table2b(RunCells(cells, manifest, manifest["methods"]))
    md = t["md"]
    assert "## Table IIb: probabilistic scores at 1 s (d)" in md
    assert "| method | CRPS (mm) | IS95 (mm) | ES (mm) | 3-D coverage95 (%) |" in md
    assert "| hold | no spread | no spread | no spread | no spread |" in md
    row = next(line for line in md.splitlines() if line.startswith("| kf_cv |")).split(" | ")
    # CRPS: the mean over x1..z2 per fold (2.0 + 0.1 j + 0.2 i), so 2.25 + 0.5; best, bold
    assert row[1].startswith("**2.75** ± 0.37 [") and row[3].startswith("**2.55**")
    assert row[4].startswith("92.5 ± ")  # coverage: mean of arm1, arm2 in %, no best, never bold
    wide = next(line for line in md.splitlines() if line.startswith("| kf-wide |")).split(" | ")
    assert wide[1].startswith("3.75▼ ± ") and wide[4].startswith("99.0 ± ")
    assert "CRPS: continuous ranked probability score" in md and "▲ / ▼" in md
    recs = list(csv.DictReader(io.StringIO(t["csv"])))
    assert {(r["method"], r["note"]) for r in recs} == {("kf_cv", ""), ("kf-wide", ""), ("hold", "no spread")}
    assert {(r["variable"], r["metric"]) for r in recs} == {("xyz", "crps"), ("xyz", "interval95"), ("arms", "energy"),
                                                            ("arms", "coverage95")}
    assert tex_problems(t["tex"]) == [] and "\\caption{Probabilistic scores at 1 s (d)." in t["tex"]
    # a run made before these metrics existed has no Table IIb, and its other tables are as before
    plain = summarize_run(rows_of(_spec()), MANIFEST, MANIFEST["methods"])
    assert table2b(RunCells(plain, MANIFEST, MANIFEST["methods"])) is None
    assert table2(RunCells(plain, MANIFEST, MANIFEST["methods"]))["md"] == table2(
        RunCells([c for c in cells if c["method"] != "kf-wide"], MANIFEST, MANIFEST["methods"]))["md"]


def test_derived_rows_average_coordinates_and_arms_per_fold():
    rows = rows_of(_with_proper_scores(_spec()))
    got = {(r["method"], r["fold"], r["variable"], r["metric"]): r["value"] for r in derived_rows(rows)}
    assert got[("kf_cv", "B", "xyz", "crps")] == pytest.approx(2.25)
    assert got[("kf_cv", "C", "arms", "energy")] == pytest.approx(2.25)
    assert got[("kf-wide", "B", "arms", "coverage95")] == pytest.approx(0.99)
    assert not any(k[2] == "xyz" and k[3] in ("mae", "rmse") for k in got)  # those are stats.py's
    # a fold that lacks a coordinate gets no mean; a mean the rows hold already is not made again
    partial = [r for r in rows if not (r["fold"] == "B" and r["variable"] == "z2" and r["metric"] == "crps")]
    assert ("kf_cv", "B", "xyz", "crps") not in {(r["method"], r["fold"], r["variable"], r["metric"])
                                                 for r in derived_rows(partial)}
    own = rows + [dict(r, variable="arms") for r in rows if r["variable"] == "arm1" and r["metric"] == "energy"]
    assert not any(r["metric"] == "energy" for r in derived_rows(own))


def test_summary_has_both_headlines_counts_right_and_a_glossary(tmp_path):
    spec = _with_hold_twin(_with_proper_scores(_spec()))
    one = {m: {k: v[:1] for k, v in cells.items()} for m, cells in spec.items()}  # one fold only
    manifest = {**MANIFEST, "methods": ["hold", "kf_cv", "kf-ca", "kf-wide", "markov", "persist-oracle"],
                "folds": ["B"], "jobs_total": 1, "jobs_done": 1,
                "dataset": {**MANIFEST["dataset"], "n_trials": 1, "frames": 1, "users": {"B": 1}},
                "config": {"horizons": [10], "t_obs": 20, "seed": 0, "preset": "quick"},
                "method_info": {"persist-oracle": {"oracle": True}, "kf_cv": {"seeds": [0]}}}
    methods = manifest["methods"]
    cells = summarize_run(rows_of(one), manifest, methods)
    run = RunCells(cells, manifest, methods)
    t2, t2b, t3 = table2(run), table2b(run), table3(run)
    (tmp_path / "tables").mkdir()
    text = summary_markdown(manifest, t2, t3, [], tmp_path, t2b=t2b, cells=cells)
    assert "1 of 1 job done" in text and "1 trial of 1 user, 1 row at 10 Hz" in text
    assert "horizon 10 steps (1 s)" in text and "over 1 LOUO fold [" in text and "kf_cv (1 seed)" in text
    assert "With 1 LOUO fold there is no test, so no mark." in text
    for head in ("### Trajectory MAE (mm) at 1 s", "### Trajectory RMSE (mm) at 1 s",
                 "### Probabilistic scores at 1 s (Table IIb)", "### State prediction"):
        assert head in text
    assert text.index("Trajectory MAE") < text.index("Trajectory RMSE") < text.index("Probabilistic scores")
    assert "× hold: the row's mean x,y,z RMSE over this run's `hold`." in text
    assert text.count("`kf-ca` is tuned to hold (its fitted noise chose the hold limit)") == 2  # MAE and RMSE
    glossary_text = text.split("## Glossary", 1)[1]
    for term in ("x1, y1, z1, x2, y2, z2", "d1, d2", "mean x,y,z", "MAE, RMSE", "MAPE (Table II)", "× hold", "CRPS",
                 "IS95", "ES", "3-D coverage95", "no spread", "accuracy 0.5 s, 1 s, 2 s", "macro-F1", "Brier",
                 "bold, ▲, ▼", "(oracle)", "(k seeds)"):
        assert f"- **{term}**: " in glossary_text, term
    assert "distance of arm k's end-effector from the camera" in glossary_text
    assert "H_kin" not in glossary_text and "quoted rows" not in glossary_text  # neither is used here
    assert "  - **crps, interval95, energy**: " in glossary_text


def test_quoted_numbers_keep_the_papers_precision():
    assert quoted_number(0.843, "accuracy") == "84.3" and quoted_number(0.6411, "accuracy") == "64.11"
    assert quoted_number(0.765, "accuracy") == "76.5" and quoted_number(None, "accuracy") == "–"
    assert printed_decimals(3.8, "rmse") == 1
    assert quoted_number(3.8, "rmse", row_decimals([3.8, 2.81], "rmse")) == "3.80"
    assert quoted_number(5.0, "mae") == "5"
    from benchmarks.report import paper

    cells = summarize_run(rows_of(_spec()), MANIFEST, MANIFEST["methods"])
    quoted = paper.quoted_rows()
    t3 = table3(RunCells(cells, MANIFEST, MANIFEST["methods"]), quoted)
    assert "| daVinciNet (paper, Q+Fusion-KVE) | – | 84.3 | – | – | – |" in t3["md"]
    t2 = table2(RunCells(cells, MANIFEST, MANIFEST["methods"]), quoted)
    assert "| daVinciNet (paper, H_kin) | RMSE (mm) | 2.81 | 2.42 | 3.28 | 4.16 | 3.80 |" in t2["md"]


def _with_mape_range(spec: dict) -> dict:
    """``spec`` with ``mape_range`` rows for hold (12 + fold) and kf_cv (10 + fold)."""
    t = "trajectory"
    return {m: cells | ({(t, 10, v, "mape_range"): [base + i for i in range(6)] for v in VARIABLES} if base else {})
            for m, cells in spec.items() for base in [{"hold": 12.0, "kf_cv": 10.0}.get(m)]}


def test_table2_gives_mape_as_a_share_of_the_range_and_the_papers_only_beside_its_rows():
    from benchmarks.report import paper
    from benchmarks.report.comparison import paper_comparison
    from benchmarks.report.glossary import glossary

    methods = MANIFEST["methods"]
    cells = summarize_run(rows_of(_with_mape_range(_spec())), MANIFEST, methods)
    t2 = table2(RunCells(cells, MANIFEST, methods))
    lines = t2["md"].splitlines()
    i = lines.index(next(line for line in lines if line.startswith("| hold | RMSE (mm) |")))
    # ranked lower-is-better: kf_cv bold, hold worse for every user
    assert lines[i + 2].startswith("|  | MAPE (% of range) | 14.50▼ ± 1.87 [")
    assert lines[i + 3].startswith("| kf_cv | RMSE (mm) |")
    assert lines[i + 5].startswith("|  | MAPE (% of range) | **12.50**")
    assert "MAPE (%) |" not in t2["md"] and "e/y" not in t2["md"]  # the paper's definition: only beside its rows
    divided = ("MAPE (% of range): 100 × MAE / the range of that variable's true values (the span between their 1st "
               "and 99th percentiles, so a stray sample does not set it)")
    assert divided in lines[2]
    assert "\\caption{Trajectory prediction at 1 s (d). " in t2["tex"] and tex_structure(t2["tex"]) == []
    assert "MAPE (\\% of range): 100 $\\times$ MAE / the range" in t2["tex"].split("\\label")[0]
    recs = list(csv.DictReader(io.StringIO(t2["csv"])))
    assert {r["metric"] for r in recs} == {"rmse", "mae", "mape_range"}
    assert {r["better"] for r in recs if r["metric"] == "mape_range"} == {"lower"}
    # quoting the paper: its rows and ours beside them in its definition, |e / y|
    q = table2(RunCells(cells, MANIFEST, methods), paper.quoted_rows())
    md = q["md"].splitlines()
    assert md[i + 2].startswith("|  | MAPE (% of range) | 14.50▼")
    assert md[i + 3].startswith("|  | MAPE (\\|e/y\\|, paper) | 6.50▼")
    assert "|  | MAPE (\\|e/y\\|, paper) | 6.80 | 6.09 | 7.39 | 8.93 | 7.77 | 8.03 | 8.20 | 10.14 | – |" in md
    assert "MAPE (|e/y|, paper): the mean of |error / true value| in %, the paper's definition" in md[2]
    assert "MAPE (\\textbar{}e/y\\textbar{}, paper) & " in q["tex"] and tex_structure(q["tex"]) == []
    assert {r["metric"] for r in csv.DictReader(io.StringIO(q["csv"])) if r["source"] != "computed"} == \
        {"rmse", "mae", "mape"}
    comparison = paper_comparison(RunCells(cells, MANIFEST, methods), paper.quoted_rows())  # on mape, as the paper's
    assert "|  | MAPE (\\|e/y\\|, paper) | 5.50 | 5.50 |" in comparison and "% of range) |" not in comparison
    assert "MAPE is the paper's definition, the mean of |error / true value|" in comparison
    # a run without mape_range rows (written before it): as before
    old = table2(RunCells(summarize_run(rows_of(_spec()), MANIFEST, methods), MANIFEST, methods), paper.quoted_rows())
    assert "|  | MAPE (%) | 6.50▼" in old["md"] and "|  | MAPE (%) | 6.80 | 6.09 |" in old["md"]
    assert "of range" not in old["md"] + old["tex"] and "e/y" not in old["md"] + old["tex"]
    new_entry, old_entry = (next(x for x in glossary("Trajectory MAE", {m}) if "MAPE (Table II)" in x)
                            for m in ("mape_range", "mape"))
    assert "MAPE (% of range): 100 × MAE / the range" in new_entry and "of range" not in old_entry
    quoting = "Trajectory MAE " + paper.QUOTED_NOTE
    assert any("**MAPE (|e/y|, paper)**: " in x for x in glossary(quoting, {"mape_range"}))
    assert not any("e/y" in x for x in glossary(quoting, {"mape"}) + glossary("Trajectory MAE", {"mape_range"}))


# ------------------------------------------------------------------ every .tex table: compiled, or checked
def _preamble(tex: str) -> list[str]:
    """The document of a table's header comment, ``\\input`` line included."""
    return [m.group(1) for m in re.finditer(r"^%   (\\.*?)(?:  %.*)?$", tex, re.M)]


def tex_structure(tex: str) -> list[str]:
    """:func:`test_paper.tex_problems` plus the header and the captions."""
    problems = tex_problems(tex)
    doc = _preamble(tex)
    if not (doc and doc[0] == "\\documentclass{article}" and any("booktabs" in x for x in doc)
            and doc[-1] == "\\end{document}"):
        problems.append("no preamble header")
    if "\\blacktriangle" in tex and not any("amssymb" in x for x in doc):
        problems.append("marks without amssymb in the header")
    for cap in re.findall(r"\\caption\{(.)", tex):
        if not cap.isupper():
            problems.append(f"caption starts with {cap!r}")
    if not re.search(r"\\caption\{", tex):
        problems.append("no caption")
    return problems


def test_the_structure_check_catches_what_it_should():
    cells = summarize_run(rows_of(_spec()), MANIFEST, MANIFEST["methods"])
    tex = table2(RunCells(cells, MANIFEST, MANIFEST["methods"]))["tex"]
    assert tex_structure(tex) == []
    assert tex_structure(tex.replace("\\caption{Trajectory", "\\caption{trajectory")) == ["caption starts with 't'"]
    assert tex_structure(tex.replace("booktabs,amssymb", "booktabs")) == ["marks without amssymb in the header"]
    assert "no preamble header" in tex_structure(tex.split("\n", 7)[-1])
    assert any("cells in a" in p for p in tex_structure(tex.replace("\\\\\n\\midrule", "& x \\\\\n\\midrule", 1)))
    assert "\\end{table*} without its \\begin" in tex_structure(tex.replace("\\begin{table*}[t]", ""))


@pytest.fixture(scope="module")
def reported_with_scores(run_dir, tmp_path_factory):
    """A copy of the run with the proper scores in its metrics, reported by ``dvbench report``.

    Where the run's metrics have none (dvbase.metrics before it scored them), ``fake-cv``'s
    are made up from its MAE and ADE rows.
    """
    import shutil

    copy = tmp_path_factory.mktemp("scores") / "run"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("cache", "tables", "figures", "summary.md"))
    with open(copy / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        header, rows = reader.fieldnames, list(reader)
    extra = []
    for r in rows if not any(r["metric"] == "crps" for r in rows) else ():
        if r["method"] == "fake-cv" and r["metric"] == "mae" and r["variable"] in VARIABLES[:3] + VARIABLES[4:7]:
            extra += [dict(r, metric="crps", value=str(0.8 * float(r["value"]))),
                      dict(r, metric="interval95", value=str(4 * float(r["value"])))]
        if r["method"] == "fake-cv" and r["metric"] == "ade" and r["variable"] in ("arm1", "arm2"):
            extra += [dict(r, metric="energy", value=str(0.9 * float(r["value"]))), dict(r, metric="coverage95",
                                                                                     value="0.93")]
    with open(copy / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, header, lineterminator="\n")
        w.writeheader()
        w.writerows(rows + extra)
    assert main(["report", str(copy)]) == 0
    return copy


def test_per_horizon_csv_and_the_summary_carry_the_new_metrics(reported_with_scores):
    per_h = list(csv.DictReader(open(reported_with_scores / "tables" / "per_horizon.csv")))
    got = {(r["variable"], r["metric"]) for r in per_h if r["method"] == "fake-cv"}
    for key in (("x1", "crps"), ("z2", "interval95"), ("arm1", "energy"), ("arm2", "coverage95"), ("xyz", "crps"),
                ("xyz", "interval95"), ("arms", "energy"), ("arms", "coverage95")):
        assert key in got, key
    assert {int(r["horizon_step"]) for r in per_h if r["metric"] == "crps"} == set(range(1, 21))
    summary = (reported_with_scores / "summary.md").read_text()
    assert "### Probabilistic scores at 1 s (Table IIb)" in summary and "| hold | no spread |" in summary
    assert "[table2b.tex](tables/table2b.tex)" in summary and "## Glossary" in summary


def test_every_tex_table_compiles_or_is_well_formed(reported_with_scores, tmp_path):
    import shutil
    import subprocess

    tables = sorted((reported_with_scores / "tables").glob("*.tex"))
    assert [p.name for p in tables] == ["table2.tex", "table2b.tex", "table3.tex"]
    for path in tables:
        tex = path.read_text()
        assert tex_structure(tex) == [], path.name
        if not shutil.which("pdflatex"):
            continue  # the structure above is what can be checked here
        shutil.copy(path, tmp_path / path.name)
        (tmp_path / "doc.tex").write_text("\n".join(_preamble(tex)) + "\n")
        r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (path.name, r.stdout[-2000:])
        assert (tmp_path / "doc.pdf").stat().st_size > 1000
