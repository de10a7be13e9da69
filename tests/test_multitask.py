"""Runs of several tasks: task folders, per-task results, training across tasks, its errors."""

import json
import pickle
import re
import shutil

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.config import ConfigError, RunConfig, default_jobs, resolve_config
from benchmarks.datasets import DatasetSpecError, load_tasks, task_selection
from benchmarks.run.jobs import FoldData, run_job
from benchmarks.run.multitask import plan_tasks
from benchmarks.pooling import (candidates, check_train_tasks, choose_on_validation, mask_to_task,
                                training_data)
from benchmarks.registry import MethodSpec, get
from benchmarks import registry
from dvbase.data import load_jigsaws
from dvbase.data.tasks import pool_tasks, union_vocabulary, with_vocabulary
from dvbase.forecast import StateForecast, TrajectoryForecast, TrajectoryPredictor
from test_suite_fakes import fake_methods


class TrainRecorder(TrajectoryPredictor):
    """Hold, remembering which trials and vocabulary it was fitted on."""

    def __init__(self, random_state=None):
        self.random_state = random_state

    def fit(self, train, valid=None):
        self.train_ids_ = [t.trial_id for t in train]
        self.valid_ids_ = [t.trial_id for t in valid] if valid is not None else []
        self.state_names_ = tuple(train.state_names)
        self.target_names_ = tuple(train.target_names)
        return self

    def _predict_trajectory(self, windows, h):
        last = np.asarray(windows.targets[:, -1], dtype=np.float64)
        return TrajectoryForecast(np.repeat(last[:, None], h, axis=1), None, self.target_names_)


def write_tasks(root, tasks, tmp_path, n_users=4):
    """Task folders in the JIGSAWS layout from the synthetic simulator.

    ``tasks`` maps a task name to the offset added to each gesture number (its
    vocabulary is G(1+k)..G(8+k)), or None for a task with no transcription.
    """
    from dvbase.data.synthetic import write_synthetic

    src = write_synthetic(tmp_path / "src", n_users=n_users, trials_per_user=1, seed=3, cycles=(1, 2),
                          video=False)
    for i, (task, shift) in enumerate(tasks.items()):
        d = root / task
        (d / "kinematics" / "AllGestures").mkdir(parents=True)
        for p in sorted((src / "kinematics" / "AllGestures").glob("*.txt")):
            raw = np.loadtxt(p)
            raw[:, 38:41] += 0.001 * i  # each task's own positions
            np.savetxt(d / "kinematics" / "AllGestures" / p.name.replace("Synthetic", task), raw, fmt="%.17g")
        if shift is not None:
            (d / "transcriptions").mkdir()
            for p in sorted((src / "transcriptions").glob("*.txt")):
                text = re.sub(r"G(\d+)", lambda m: f"G{int(m.group(1)) + shift}", p.read_text())
                (d / "transcriptions" / p.name.replace("Synthetic", task)).write_text(text)
            (d / "readme.txt").write_text(f"{task}: " + ", ".join(str(k + shift) for k in range(1, 9)) + "\n")
        else:
            (d / "readme.txt").write_text(f"{task}: " + ", ".join(str(k) for k in range(1, 9)) + "\n")
    return root


@pytest.fixture(scope="module")
def tasks_root(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tasks")
    return write_tasks(tmp / "JIGSAWS", {"Alpha": 0, "Beta": 4, "Gamma": None}, tmp)


@pytest.fixture(scope="module")
def disjoint_root(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("disjoint")
    return write_tasks(tmp / "JIGSAWS", {"Alpha": 0, "Delta": 20}, tmp)


def _run(root, out, *extra, methods=("fake-cv", "fake-prior")):
    return main(["run", "-q", "--dataset", f"jigsaws:{root}", "--horizons", "1-5", "--out", str(out),
                 "--methods", *methods, "--no-report", "--jobs", "1", *extra])


def test_a_folder_of_task_folders_names_each_task(tasks_root):
    assert task_selection(f"jigsaws:{tasks_root}") == (str(tasks_root), ("Alpha", "Beta", "Gamma"))
    assert task_selection(f"jigsaws:{tasks_root}:Beta,Alpha") == (str(tasks_root), ("Beta", "Alpha"))
    assert task_selection(f"jigsaws:{tasks_root / 'Alpha'}") is None  # one task folder: a run as before
    assert task_selection("synthetic") is None
    with pytest.raises(DatasetSpecError, match="task 'Omega' is not in .*its tasks: Alpha, Beta, Gamma"):
        task_selection(f"jigsaws:{tasks_root}:Alpha,Omega")
    with pytest.raises(DatasetSpecError, match="does not exist"):
        task_selection(f"jigsaws:{tasks_root / 'nope'}:Alpha")


def test_data_check_summarises_each_task(tasks_root, capsys):
    assert main(["data", "check", str(tasks_root)]) == 0
    out = capsys.readouterr().out
    assert [ln for ln in out.splitlines() if ln.startswith("== task")] == [
        "== task Alpha (1 of 3) ==", "== task Beta (2 of 3) ==", "== task Gamma (3 of 3) =="]
    assert "dataset      jigsaws-beta" in out and "labeled      0.0 % of frames" in out


def test_the_union_vocabulary_keeps_the_target_task_first(tasks_root):
    sets = load_tasks(str(tasks_root), ("Alpha", "Beta"))
    a, b = sets["Alpha"], sets["Beta"]
    vocab = union_vocabulary(a, [b])
    assert vocab[:8] == a.state_names and vocab[8:] == ("G9", "G10", "G11", "G12")
    pooled = pool_tasks(a, [b])
    assert pooled.state_names == vocab and len(pooled) == len(a) + len(b)
    for t in b:  # every state of the other task is the same gesture by name
        p = pooled[t.trial_id]
        lab = t.states >= 0
        assert [vocab[k] for k in p.states[lab]] == [b.state_names[k] for k in t.states[lab]]
        assert (p.states[~lab] == -1).all()
    for t in a:
        np.testing.assert_array_equal(pooled[t.trial_id].states, t.states)
    with pytest.raises(ValueError, match="not in the vocabulary"):
        with_vocabulary(b, a.state_names)


def test_pooled_forecasts_are_masked_to_the_target_tasks_gestures():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(6), size=(5, 3))
    p[0, 0] = [0, 0, 0, 0.5, 0.5, 0]  # all of it on gestures the task has not
    names = ("G1", "G2", "G3")
    out = mask_to_task({"state": StateForecast(p, ()), "estimate": p[:, 0]}, 3, names)
    assert out["state"].probs.shape == (5, 3, 3) and out["state"].state_names == names
    np.testing.assert_allclose(out["state"].probs.sum(axis=-1), 1.0)
    np.testing.assert_allclose(out["state"].probs[0, 0], 1 / 3)
    np.testing.assert_allclose(out["state"].probs[1, 2], p[1, 2, :3] / p[1, 2, :3].sum())
    assert out["estimate"].shape == (5, 3)


def test_train_tasks_values_and_candidates():
    assert check_train_tasks("all") == "all" and check_train_tasks(["choose"]) == "choose"
    assert check_train_tasks("Alpha+Beta") == ("Alpha", "Beta") == check_train_tasks(["Alpha", "Beta"])
    with pytest.raises(ConfigError, match="no task"):
        check_train_tasks([])
    with pytest.raises(ConfigError, match="bad train_tasks 3"):
        check_train_tasks(3)
    tasks = ("Alpha", "Beta", "Gamma")
    assert candidates("same", "Beta", tasks) == [("same", ())]
    assert candidates("all", "Beta", tasks) == [("all", ("Alpha", "Gamma"))]
    assert candidates("choose", "Beta", tasks) == [("same", ()), ("all", ("Alpha", "Gamma"))]
    assert candidates(("Alpha", "Beta"), "Beta", tasks) == [("Alpha+Beta", ("Alpha",))]
    with pytest.raises(ConfigError, match="task 'Delta' is not in the dataset"):
        candidates(("Delta",), "Beta", tasks)


def test_the_choice_keeps_the_own_task_unless_another_is_better():
    scores = {"same": {"trajectory": 2.0, "state": 0.3}, "all": {"trajectory": 2.0 - 1e-12, "state": 0.2}}
    assert choose_on_validation(scores, ["trajectory", "state", "estimate"]) == {
        "trajectory": "same", "state": "all", "estimate": "same"}  # a tie up to rounding keeps same


def test_a_method_name_sets_its_training_tasks():
    spec = get("kf-cv@all")
    assert spec.name == "kf-cv@all" and spec.train_tasks == "all" and spec.factory is get("kf-cv").factory
    assert get("kf-cv@Suturing,Needle_Passing").name == "kf-cv@Suturing+Needle_Passing"
    assert get("conformal(kf-cv@choose)").train_tasks == "choose"
    with pytest.raises(KeyError, match="already names"):
        get("kf-cv@all@same")


def test_a_run_of_several_tasks_writes_each_task_as_a_run_of_it_alone(tasks_root, tmp_path):
    with fake_methods():
        assert _run(tasks_root, tmp_path / "multi", "--seeds", "0,1") == 0
        assert main(["run", "-q", "--dataset", f"jigsaws:{tasks_root / 'Beta'}", "--horizons", "1-5",
                     "--out", str(tmp_path / "beta"), "--methods", "fake-cv", "fake-prior", "--no-report",
                     "--seeds", "0,1"]) == 0
    multi = tmp_path / "multi"
    assert sorted(p.name for p in (multi / "tasks").iterdir()) == ["Alpha", "Beta", "Gamma"]
    # the same rows, byte for byte, as the task folder run alone (with --jobs 2 there)
    assert (multi / "tasks" / "Beta" / "metrics.csv").read_bytes() == (tmp_path / "beta" / "metrics.csv").read_bytes()
    parts = [(multi / "tasks" / t / "metrics.csv").read_text().splitlines() for t in ("Alpha", "Beta", "Gamma")]
    assert (multi / "metrics.csv").read_text().splitlines() == parts[0] + parts[1][1:] + parts[2][1:]
    man = json.loads((multi / "manifest.json").read_text())
    assert man["status"] == "complete" and list(man["tasks"]) == ["Alpha", "Beta", "Gamma"]
    assert man["tasks"]["Gamma"]["skipped"] == ["fake-prior"]  # no labeled frame: its state method is left out
    assert {r.split(",")[0] for r in parts[2][1:]} == {"jigsaws-gamma"}
    assert {r.split(",")[1] for r in parts[2][1:]} == {"fake-cv"}


def test_a_run_of_several_tasks_resumes_to_the_same_files(tasks_root, tmp_path):
    with fake_methods():
        assert _run(tasks_root, tmp_path / "a") == 0
        whole = (tmp_path / "a" / "metrics.csv").read_bytes()
        for p in (tmp_path / "a" / "tasks" / "Beta" / "jobs").glob("*/B.csv"):
            p.unlink()  # as if killed during Beta
        shutil.rmtree(tmp_path / "a" / "tasks" / "Gamma")
        (tmp_path / "a" / "metrics.csv").unlink()
        assert _run(tasks_root, tmp_path / "a") == 2  # it holds a run: --resume to continue it
        assert _run(tasks_root, tmp_path / "a", "--resume") == 0
        assert (tmp_path / "a" / "metrics.csv").read_bytes() == whole
        root2 = f"{tasks_root}:Alpha"
        assert main(["run", "-q", "--dataset", f"jigsaws:{root2}", "--horizons", "1-5", "--out",
                     str(tmp_path / "a"), "--methods", "fake-cv", "fake-prior", "--no-report",
                     "--resume"]) == 2  # other tasks: a different run


def test_a_pooled_fit_sees_the_other_tasks_but_never_the_held_out_or_validation_user(tasks_root, tmp_path):
    registry.register(MethodSpec("fake-recorder", TrainRecorder, "remembers its training trials"))
    try:
        cfg = resolve_config({"dataset": f"jigsaws:{tasks_root}:Beta", "methods": ["fake-recorder@all",
                              "fake-recorder", "fake-recorder@unseen"], "horizons": "1-5",
                              "out": str(tmp_path / "o"), "jobs": 1})
        plan = plan_tasks(cfg, progress=False)
        beta = plan.plans["Beta"]
        for fold in beta.folds:
            data = FoldData(fold.train, fold.valid, fold.test, beta.fold_others[fold.test_user],
                            beta.fold_valid_others[fold.test_user])
            for job in (j for j in beta.jobs if j.fold == fold.test_user):
                res = run_job(job, data, str(tmp_path / "cache"))
                assert res.ok, res.error
                key = job.fits()[0][2]
                fitted = pickle.loads((tmp_path / "cache" / "models" / f"{key}.pkl").read_bytes())
                users = {tid.split("_")[1][0] for tid in fitted.train_ids_}
                assert fold.test_user not in users and fold.valid_user not in users
                tasks = {tid.split("_")[0] for tid in fitted.train_ids_}
                if job.method == "fake-recorder@all":
                    assert tasks == {"Alpha", "Beta", "Gamma"}
                    assert fitted.state_names_[:8] == beta.trials.state_names  # the union, Beta's first
                    assert len(fitted.state_names_) == 12
                elif job.method == "fake-recorder@unseen":  # never a trial of Beta, validated off Beta too
                    assert tasks == {"Alpha", "Gamma"} and fitted.state_names_[:8] == beta.trials.state_names
                    assert {tid.split("_")[0] for tid in fitted.valid_ids_} == {"Alpha", "Gamma"}
                    assert {tid.split("_")[1][0] for tid in fitted.valid_ids_} == {fold.valid_user}
                    continue
                else:
                    assert tasks == {"Beta"} and fitted.state_names_ == beta.trials.state_names
                assert {tid.split("_")[0] for tid in fitted.valid_ids_} == {"Beta"}  # validation stays on Beta
        assert plan.plans["Beta"].method_info["fake-recorder@all"]["train_tasks"] == "all"
        keys = {j.method: j.cache_key for j in beta.jobs if j.fold == beta.folds[0].test_user}
        assert len(set(keys.values())) == 3  # three different fits, three cache entries
    finally:
        registry._REGISTRY.pop("fake-recorder", None)
        registry._WRAPPED.clear()


def test_choose_records_the_training_set_chosen_per_forecast_kind(tasks_root, tmp_path):
    with fake_methods():
        assert _run(tasks_root, tmp_path / "c", "--train-tasks", "choose",
                    methods=("fake-joint", "fake-cv@same")) == 0
    man = json.loads((tmp_path / "c" / "tasks" / "Alpha" / "manifest.json").read_text())
    assert man["config"]["train_tasks"] == "choose"
    job = man["jobs"]["fake-joint/B"]
    assert set(job["chosen"]) == {"train_tasks.trajectory", "train_tasks.state"}
    assert set(job["chosen"].values()) <= {"same", "all"} and set(job["train_tasks_scores"]) == {"same", "all"}
    assert "chosen" not in man["jobs"]["fake-cv@same/B"]  # its name keeps it on its own task


@pytest.mark.parametrize("args, match", [
    (["--methods", "fake-prior@all", "--dataset", "{disjoint}:Alpha"],
     "cannot pool task Delta with .*no gesture in common"),
    (["--methods", "fake-cv@all", "--dataset", "{root}/Alpha"], "needs a dataset of several tasks"),
    (["--methods", "fake-cv", "--train-tasks", "Delta", "--dataset", "{root}"], "task 'Delta' is not in the dataset"),
    (["--methods", "fake-prior", "--dataset", "{root}:Gamma"], "has no labeled frame"),
])
def test_bad_training_tasks_are_one_line_errors_before_anything_is_written(tasks_root, disjoint_root, tmp_path,
                                                                          capsys, args, match):
    args = [a.format(root=f"jigsaws:{tasks_root}", disjoint=f"jigsaws:{disjoint_root}") for a in args]
    with fake_methods():
        assert main(["run", "-q", "--out", str(tmp_path / "o"), "--horizons", "1-5", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.search(match, err), err
    assert not (tmp_path / "o").exists()


def test_tasks_with_other_targets_cannot_be_pooled(tasks_root, tmp_path):
    sets = load_tasks(str(tasks_root), ("Alpha", "Beta"))
    b = sets["Beta"]
    renamed = type(b)([t.replace(target_names=("a", "b", "c", "d", "e", "f")) for t in b], b.name, b.state_names)
    from benchmarks.pooling import check_pooling

    with pytest.raises(ConfigError, match="share no target names"):
        check_pooling("kf-cv@all", ("trajectory",), sets["Alpha"], {"Beta": renamed})
    with pytest.raises(ValueError, match="target_names differ"):
        training_data(sets["Alpha"], None, [renamed])


def test_jobs_default_to_the_cores_this_process_may_use():
    assert RunConfig().jobs == default_jobs() >= 1


def test_the_shared_copys_tasks_load_with_their_quirks():
    from conftest import REPO

    root = REPO.parent / "shared" / "data" / "JIGSAWS"
    if not (root / "Needle_Passing").is_dir():
        pytest.skip("no shared JIGSAWS copy with all three tasks")
    sel = task_selection(f"jigsaws:{root}")
    assert sel[1] == ("Knot_Tying", "Needle_Passing", "Suturing")
    np_ = load_jigsaws(root, task="Needle_Passing")
    assert np_.state_names == ("G1", "G2", "G3", "G4", "G5", "G6", "G8", "G11")
    assert not any((t.states >= 0).any() for t in np_.select(users="G"))  # G has no Needle_Passing labels


def _cells(task_kind, metric, variable, seconds, values, method, oracle=False):
    """Report cells of one method at several horizons: ``values[s]`` is ``{fold: value}``."""
    out = []
    for step, s in enumerate(seconds, start=1):
        folds = values[s]
        v = np.array(list(folds.values()))
        out.append({"method": method, "task": task_kind, "horizon_step": 0 if s == 0 else step, "horizon_s": s,
                    "variable": variable, "metric": metric, "mean": float(v.mean()), "ci_low": float(v.min()),
                    "ci_high": float(v.max()), "folds": folds, "oracle": oracle})
    return out


def _task_cells(scale):
    """One task's cells: hold, two filters, a GRU, a Markov model, a recogniser; per-user values scaled."""
    from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

    users, secs = ("B", "C", "D"), (0.5, 1.0, 2.0)
    traj = lambda k: {s: {u: scale * k * s * (1 + 0.1 * i) for i, u in enumerate(users)} for s in secs}
    acc = lambda a: {s: {u: a - 0.01 * i for i, u in enumerate(users)} for s in secs}
    cells = (_cells(TRAJECTORY, "mae", "xyz", secs, traj(10.0), "hold")
             + _cells(TRAJECTORY, "mae", "xyz", secs, traj(9.0), "kf-a")
             + _cells(TRAJECTORY, "mae", "xyz", secs, traj(9.5), "kf-b")
             + _cells(TRAJECTORY, "mae", "xyz", secs, traj(8.0), "gru-c")
             + _cells(TRAJECTORY, "mae", "xyz", secs, traj(1.0), "oracle-d", oracle=True)
             + _cells(STATE, "accuracy", "state", secs, acc(0.6), "hsmm")
             + _cells(STATE, "accuracy", "state", secs, acc(0.7), "gru-c")
             + _cells(STATE, "accuracy", "state", secs, acc(0.65), "semi-e")
             + _cells(ESTIMATE, "accuracy", "state", (0.0,), {0.0: {u: 0.8 for u in users}}, "hsmm-filter")
             + _cells(ESTIMATE, "edit", "state", (0.0,), {0.0: {u: 70.0 for u in users}}, "hsmm-filter")
             + _cells(ESTIMATE, "accuracy", "state", (0.0,), {0.0: {u: 0.85 for u in users}}, "gru-c")
             + _cells(ESTIMATE, "edit", "state", (0.0,), {0.0: {u: 40.0 for u in users}}, "gru-c"))
    factories = {"hold": "dvbase.reference.Hold", "kf-a": "dvbase.kalman.K", "kf-b": "dvbase.kalman.K",
                 "gru-c": "davincinet.gru.G", "oracle-d": "dvbase.reference.O", "hsmm": "dvbase.markov.H",
                 "hsmm-filter": "dvbase.markov.H", "semi-e": "dvbase.markov.S"}
    manifest = {"method_info": {m: {"factory": f, "oracle": m == "oracle-d"} for m, f in factories.items()}}
    manifest["method_info"]["semi-e"]["seeds"] = [0, 1]  # a Markov chain on a learned recogniser
    return cells, manifest, list(factories)


def test_the_cross_task_headline_names_each_familys_best_and_pairs_every_user_of_every_task():
    from benchmarks.report.crosstask import choose_rows, headline_markdown, headline_records, paired_tests

    per_task = {"Alpha": _task_cells(1.0), "Beta": _task_cells(3.0)}
    rows = choose_rows(*per_task["Alpha"])
    assert rows == {"hold": "hold", "best filter": "kf-a", "best learned": "gru-c", "best Markov": "hsmm",
                    "best learned state": "gru-c", "best recogniser": "gru-c",
                    "least flicker": "hsmm-filter"}  # never the oracle
    records = headline_records(per_task)
    learned = [r for r in records if r["role"] == "best learned"]
    assert len(learned) == 6 and all(abs(r["ratio_to_hold"] - 0.8) < 1e-12 for r in learned)
    beta_1s = next(r for r in learned if r["task"] == "Beta" and r["horizon_s"] == 1.0)
    assert abs(beta_1s["mean"] - 3.0 * 8.0 * 1.1) < 1e-12  # the mean over users (1.0, 1.1, 1.2)
    traj, state = paired_tests(per_task)
    assert traj["n"] == 6 and traj["wins"] == 6  # three users of each of two tasks, all for the GRU
    assert abs(traj["mean_a"] - 0.8) < 1e-12 and abs(traj["mean_b"] - 0.9) < 1e-12
    assert abs(traj["p"] - 2 / 2 ** 6) < 1e-12  # the exact two-sided p when all six agree
    assert state["n"] == 6 and state["wins"] == 6
    md = headline_markdown(records, [traj, state])
    assert "| Beta | best filter | `kf-a` |" in md and "| Alpha | best recogniser | `gru-c` | 85.0" in md
    assert "| Alpha | least flicker | `hsmm-filter` | 80.0 [80.0, 80.0] | 70.0" in md


def test_the_study_of_tasks_trains_each_method_three_ways(tasks_root, tmp_path, capsys):
    from benchmarks.studies.tasks import coverage, study_methods

    loaded = load_tasks(str(tasks_root), ("Alpha", "Beta", "Gamma"))
    # Alpha has G1-G8, Beta G5-G12, Gamma no labels: Beta covers Alpha's G5-G8 frames only
    share = coverage(loaded["Alpha"], [loaded["Beta"], loaded["Gamma"]])
    a = loaded["Alpha"]
    frames = np.concatenate([t.states for t in a])
    assert abs(share - np.mean(frames[frames >= 0] >= 4)) < 1e-12
    assert coverage(loaded["Gamma"], [a]) == 0.0
    with fake_methods():
        names = study_methods(["fake-cv", "fake-prior"], "Beta", loaded)
        assert names[:3] == ["fake-cv", "fake-cv@all", "fake-cv@unseen"]
        assert ("fake-prior@unseen" in names) == (coverage(loaded["Beta"], [a, loaded["Gamma"]]) >= 0.5)
        out = tmp_path / "study"
        assert main(["study", "tasks", "-q", "--dataset", f"jigsaws:{tasks_root}:Alpha,Beta", "--methods",
                     "fake-cv", "--out", str(out), "--jobs", "1"]) == 0
        assert main(["study", "tasks", "-q", "--dataset", f"jigsaws:{tasks_root}", "--methods", "fake-cv@all",
                     "--out", str(tmp_path / "o")]) == 2
    assert "makes the same, all, unseen rows itself" in capsys.readouterr().err
    text = (out / "study.md").read_text()
    for task in ("Alpha", "Beta"):
        assert f"| {task} | `fake-cv` |" in text
    assert (out / "figures" / "fig_tasks_study.png").stat().st_size > 0
    assert (out / "tables" / "tasks_headline.md").exists() and (out / "summary.md").exists()
    man = json.loads((out / "tasks" / "Beta" / "manifest.json").read_text())
    assert man["method_info"]["fake-cv@unseen"]["train_tasks"] == "unseen"
    before = (out / "study.md").read_bytes()
    (out / "study.md").unlink()
    assert main(["report", str(out)]) == 0  # the report of a study writes its tables again
    assert (out / "study.md").read_bytes() == before
