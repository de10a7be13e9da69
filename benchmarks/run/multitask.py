"""A run of several tasks: each task its own benchmark, one results folder over them.

``--dataset jigsaws:JIGSAWS`` (the folder of the release's task folders) or
``jigsaws:JIGSAWS:Knot_Tying,Needle_Passing`` runs every method on each task, LOUO
within the task, as ``dvbench run`` on that task folder alone would, into::

    OUT/tasks/<Task>/      a whole results folder of the task (metrics.csv, manifest.json,
                           jobs/, summary.md, tables/, figures/), the same as a run of
                           that task folder writes
    OUT/metrics.csv        the tasks' rows one after the other (the ``dataset`` column
                           names the task)
    OUT/manifest.json      the run's config, the tasks, their status and failed jobs
    OUT/summary.md, tables/tasks_headline.*, figures/fig_tasks_ratio.*
                           the cross-task headline (:mod:`benchmarks.report.crosstask`)

A method may train on the other tasks' trials too (``train_tasks``,
:mod:`benchmarks.pooling`); it is still scored on one task. A run killed at any point
continues with ``--resume``: each task folder resumes as a run of one task does.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

from ..config import ConfigError, RunConfig
from ..datasets import DatasetSpecError, load_tasks, task_selection
from ..results import (SEED_COLUMN, TASKS_DIR, RunResult, atomic_write_text, check_resume, metrics_csv_text,
                       write_manifest)

log = logging.getLogger("dvbench")



@dataclass
class TasksPlan:
    """A checked run of several tasks.

    Attributes
    ----------
    config : RunConfig
    root : str
        The folder of the task folders.
    out : Path
    plans : dict of str to RunPlan
        One per task, in the order asked for; each writes ``out/tasks/<Task>``.
    resume_key : dict
        What a resumed run must agree on (the tasks, and each task's own key).
    """

    config: RunConfig
    root: str
    out: Path
    plans: dict
    resume_key: dict

    @property
    def jobs(self) -> list:
        """Every task's jobs."""
        return [j for p in self.plans.values() for j in p.jobs]

    @property
    def methods(self) -> list:
        """Every method of some task, in first-seen order."""
        return list(dict.fromkeys(m for p in self.plans.values() for m in p.methods))


def is_multitask(config: RunConfig) -> bool:
    """Whether ``config.dataset`` names a folder of several JIGSAWS task folders."""
    try:
        return task_selection(config.dataset) is not None
    except DatasetSpecError as e:
        raise ConfigError(str(e)) from None


def _pools(config: RunConfig) -> bool:
    # whether some method may train on other tasks, so that every task folder is loaded
    return (config.train_tasks != "same" or any("@" in m for m in config.methods or ())
            or any("train_tasks" in p for p in config.method_params.values()))


def plan_tasks(config: RunConfig, progress: bool = True, verbose: bool = True, methods_of=None) -> TasksPlan:
    """Check a run of several tasks and decide every task's jobs; nothing is written.

    Parameters
    ----------
    config : RunConfig
        ``config.dataset`` names a folder of task folders (:func:`is_multitask`).
    progress, verbose : bool
        As for :func:`benchmarks.run.suite.plan_run`.
    methods_of : callable, optional
        ``methods_of(task, loaded) -> list of str``, the methods of one task, given
        every loaded task's TrialSet (default: ``config.methods`` on every task).

    Raises
    ------
    ConfigError
        What :func:`~benchmarks.run.suite.plan_run` raises for any task (the message
        names the task), a task folder that cannot be loaded, or a results folder
        that holds another run.
    """
    from dvbase.data import DataFormatError
    from dvbase.data.jigsaws import task_folders

    from .suite import default_out, holds_run, plan_run

    try:
        root, tasks = task_selection(config.dataset)
    except DatasetSpecError as e:
        raise ConfigError(str(e)) from None
    wanted = task_folders(root) if _pools(config) else tasks
    try:
        loaded = load_tasks(root, wanted, rate_hz=config.rate_hz)
    except (DataFormatError, OSError, ValueError) as e:
        raise ConfigError(f"cannot load dataset {config.dataset!r}: {e}".replace("\n", " ")) from None
    out = Path(config.out) if config.out else default_out(config.preset)
    plans = {}
    for task in tasks:
        cfg = replace(config, dataset=f"jigsaws:{Path(root) / task}", out=str(out / TASKS_DIR / task),
                      cache_dir=config.cache_dir,
                      methods=methods_of(task, loaded) if methods_of else config.methods)
        others = {t: ts for t, ts in loaded.items() if t != task} if _pools(config) else None
        try:
            plans[task] = plan_run(cfg, trials=loaded[task], progress=progress, verbose=verbose,
                                   task=task, others=others)
        except ConfigError as e:
            raise ConfigError(f"task {task}: {e}") from None
    resume_key = {"tasks": list(tasks), **{t: p.resume_key for t, p in plans.items()}}
    if holds_run(out) or (out / TASKS_DIR).is_dir():
        check_resume(out, resume_key, resume=config.resume)
    return TasksPlan(config, root, out, plans, resume_key)


def _manifest(plan: TasksPlan, status: str, t0: float, source: dict) -> dict:
    from . import _provenance as provenance

    tasks, failed = {}, {}
    for task, p in plan.plans.items():
        man_path = p.out / "manifest.json"
        man = json.loads(man_path.read_text()) if man_path.exists() else {}
        for name, tb in man.get("failed", {}).items():
            failed[f"{task}:{name}"] = tb
        tasks[task] = {"folder": f"{TASKS_DIR}/{task}", "dataset": p.trials.name,
                       "fingerprint": p.trials.fingerprint(), "status": man.get("status", "pending"),
                       "methods": p.methods, "skipped": p.skipped,
                       "jobs_total": len(p.jobs), "jobs_done": man.get("jobs_done", 0)}
    return {"status": status, "config": plan.config.to_dict(), "resume_key": plan.resume_key,
            "dataset": {"spec": plan.config.dataset, "root": plan.root, "tasks": list(plan.plans)},
            "methods": plan.methods, "tasks": tasks, "seed": plan.config.seed,
            **({"seeds": plan.config.seeds} if plan.config.seeds is not None else {}),
            "jobs_total": len(plan.jobs), "jobs_done": sum(t["jobs_done"] for t in tasks.values()),
            "versions": provenance.versions(), **source, "host": provenance.host(),
            "timings_s": {"this_execution": round(time.time() - t0, 3)}, "failed": failed}


def execute_tasks(plan: TasksPlan) -> RunResult:
    """Run every task's plan in turn, then write the run's ``metrics.csv`` and ``manifest.json``.

    Each task's folder gets its own files as a run of that task alone. The report is a
    separate step: :func:`benchmarks.report.crosstask.write_tasks_report` writes each
    task's and the cross-task headline.

    Returns
    -------
    RunResult
        The results folder and its manifest, whose ``failed`` names the failed jobs as
        ``Task:method/fold``.
    """
    from . import _provenance as provenance
    from .suite import execute

    t0 = time.time()
    source = provenance.source_state()
    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    write_manifest(out, _manifest(plan, "running", t0, source))
    rows = [r for p in plan.plans.values() for r in execute(p).rows]  # each task's metrics.csv rows, in order
    seeded = plan.config.seeds is not None or any(SEED_COLUMN in r for r in rows)
    atomic_write_text(out / "metrics.csv", metrics_csv_text(rows, seeded))
    man = _manifest(plan, "running", t0, source)
    man["status"] = "complete" if all(t["status"] == "complete" for t in man["tasks"].values()) else "failed"
    return RunResult(out, write_manifest(out, man), rows)
