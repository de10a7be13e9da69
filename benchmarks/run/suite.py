"""The benchmark harness: dataset x methods x LOUO folds x horizons.

A run is a set of jobs, one per (method, held-out user). Each job fits the method on
the fold's training users (or loads the fit from the model cache), forecasts every
window of the held-out user and scores every requested horizon step
(:mod:`benchmarks.run.jobs`). Jobs run in this process, in joblib workers or on a Dask
cluster (:mod:`benchmarks.run.executors`); the driver writes each job's results
atomically, the metric rows last (the file helpers are in :mod:`benchmarks.results`)::

    OUT/jobs/<method>/<fold>.csv     metric rows (its presence marks the job done)
    OUT/jobs/<method>/<fold>.json    timings, cache hit or miss, host
    OUT/samples/<method>/<fold>.npz  sample predictions for the figures
    OUT/cache/models/                fitted predictors (unless --cache-dir)
    OUT/metrics.csv                  sorted union of the job rows, METRIC_COLUMNS
    OUT/manifest.json                config, versions, commit, fingerprint, timings, failures
    OUT/run.log, OUT/summary.md, OUT/tables/, OUT/figures/

So a run killed at any point and resumed (``--resume``) skips the finished jobs and
writes the same ``metrics.csv``, byte for byte, as an uninterrupted run: the rows
depend only on the data, the methods' configs and the seed; timings and host facts
live in the manifest and the job ``.json`` files.

With ``--seeds`` (``config.seeds``) each learned method
(:attr:`~benchmarks.registry.MethodSpec.per_seed`) has one job per (fold, seed),
fitted with ``random_state`` set to the seed; its files are
``OUT/jobs/<method>/<fold>@seed<k>.csv`` and so on, its name ``method/fold/seed<k>``,
and ``metrics.csv`` gains a ``seed`` column after ``fold`` (empty for the methods that
run once, with ``random_state = seed`` as without ``--seeds``).

:func:`plan_run` checks everything (dataset, methods, folds, horizons, the results
folder) before anything is written; :func:`execute` runs the plan.
"""

from __future__ import annotations

import inspect
import io
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvbase.data import DataFormatError, TrialSet, leave_one_user_out
from dvbase.forecast import ESTIMATE, STATE

from .. import registry
from ..config import ConfigError, RunConfig, resolve_config  # noqa: F401  (re-exported)
from ..datasets import DatasetSpecError, load_dataset
from ..pooling import SAME, UNSEEN, candidates, check_pooling
from ..pooling import label as pooling_label
from ..results import (RunResult, atomic_write_bytes, atomic_write_text, check_resume, clean_partial, collect_rows,
                       job_paths, metrics_csv_text, sort_key, write_manifest)
from . import _provenance as provenance
from ._pooled import fold_other_tasks, fold_valid_other_tasks, method_train_tasks, pooled_key
from .cache import IGNORED_PARAMS, ModelCache, cache_key, canonical, code_fingerprint
from .executors import make_executor
from .jobs import FoldData, Job, JobResult
from .progress import JobProgress

log = logging.getLogger("dvbench")

# options that change where and how fast a run goes, not its results
_NOT_RESULTS = ("jobs", "executor", "out", "cache_dir", "resume", "report", "quoted", "figure_methods")


# --------------------------------------------------------------------------- planning
@dataclass
class RunPlan:
    """A checked run: what :func:`execute` does, decided before anything is written.

    Attributes
    ----------
    config : RunConfig
    trials : TrialSet
        The loaded dataset.
    methods : list of str
    folds : list of Fold
    jobs : list of Job
    out, cache_dir : Path
    method_info : dict
        Per method: tasks, oracle flag, description, resolved hyperparameters.
    resume_key : dict
        What a resumed run must agree on.
    progress : bool
        The job report on stderr (:class:`JobProgress`).
    fold_others : dict or None
        Per held-out user, the other tasks' trials its pooled jobs may train on
        (:class:`~benchmarks.run.jobs.FoldData` ``others``); None when no job pools.
    skipped : list of str
        Methods left out because the dataset has no labeled frame (they only
        forecast or recognise states).
    task : str or None
        The task's name in a run of several tasks (the progress lines show it).
    fold_valid_others : dict or None
        Per held-out user, its validation user's trials of the other tasks (for
        ``unseen`` fits, which validate there).
    """

    config: RunConfig
    trials: TrialSet
    methods: list
    folds: list
    jobs: list
    out: Path
    cache_dir: Path
    method_info: dict
    resume_key: dict
    progress: bool = True
    fold_others: dict | None = None
    skipped: list = field(default_factory=list)
    task: str | None = None
    fold_valid_others: dict | None = None


def resolve_methods(config: RunConfig, trials) -> list[str]:
    """The methods to run: those asked for (checked against the data), or every default one the data supports.

    Parameters
    ----------
    config : RunConfig
    trials : TrialSet
    """
    def missing(spec):
        return [n for n, ok in (("video", trials.has_video), ("events", trials.has_events))
                if n in spec.needs and not ok]

    if config.methods:
        for m in config.methods:
            try:
                spec = registry.get(m)
            except KeyError as e:
                raise ConfigError(e.args[0]) from None
            lacking = missing(spec)
            if lacking:
                raise ConfigError(f"method {m!r} needs {' and '.join(lacking)}, which dataset "
                                  f"{trials.name!r} does not have")
        return list(dict.fromkeys(config.methods))
    return [s.name for s in registry.all_specs() if s.default and not missing(s)]


def load_config_trials(config: RunConfig) -> TrialSet:
    """The trials of ``config.dataset`` (the synthetic set with ``config.synthetic``'s options).

    Parameters
    ----------
    config : RunConfig

    Raises
    ------
    ConfigError
        An unknown ``[synthetic]`` option, or a dataset spec or folder that cannot be read.
    """
    from dvbase.data.synthetic import make_synthetic

    allowed = [p for p in inspect.signature(make_synthetic).parameters if p != "rate_hz"]
    bad = sorted(set(config.synthetic) - set(allowed))
    if bad:
        raise ConfigError(f"unknown [synthetic] option(s) {bad}; allowed: {', '.join(allowed)}")
    try:
        return load_dataset(config.dataset, rate_hz=config.rate_hz, synthetic=config.synthetic)
    except DatasetSpecError as e:
        raise ConfigError(str(e)) from None
    except (DataFormatError, OSError, ValueError, TypeError) as e:
        raise ConfigError(f"cannot load dataset {config.dataset!r}: {e}".replace("\n", " ")) from None


def job_params(spec, config: RunConfig, parallel: bool, progress: bool, seed: int | None = None) -> dict:
    """Constructor arguments of a method in this run.

    Where the predictor has them and ``method_params`` does not set them, the run
    sets ``random_state`` (``seed`` for a job of one of ``--seeds``, else the run's
    seed), ``device`` and ``progress`` / ``verbose`` (the bars inside a job: ``progress``
    here, off in workers) over the preset's values, and ``t_obs`` and ``horizon`` (the run's window and
    longest horizon) unless the preset sets them. A wrapper's ``estimator`` is its
    wrapped method made in the same way (with that method's ``method_params``).

    Parameters
    ----------
    spec : MethodSpec
    config : RunConfig
    parallel : bool
        Jobs run in workers (their bars are off).
    progress : bool
        The bars inside the job.
    seed : int, optional
        The job's seed (one of ``--seeds``); default ``config.seed``.

    Raises
    ------
    ConfigError
        ``method_params`` names a parameter the method does not have.
    """
    params = spec.params(config.preset)
    overrides = dict(config.method_params.get(spec.name, {}))
    overrides.pop("train_tasks", None)  # the harness's choice of training data, not a hyperparameter
    if spec.inner is not None and "estimator" not in overrides:
        # a wrapper (conformal(NAME)): the wrapped method with its own run settings
        inner = registry.get(spec.inner)
        params["estimator"] = inner.factory(**job_params(inner, config, parallel, progress, seed))
    try:
        have = spec.factory(**params).get_params(deep=False)
    except Exception:  # a broken method: its jobs fail (and are recorded), the others run
        return {**params, **overrides}
    bad = sorted(set(overrides) - set(have))
    if bad:
        raise ConfigError(f"method {spec.name!r} has no hyperparameter(s) {bad}; it has: {', '.join(have)}")
    if seed is not None and "random_state" in overrides:
        raise ConfigError(f"[method_params.{spec.name}] sets random_state, which --seeds sets for each of its "
                          "jobs; drop one of them")
    run = {"random_state": config.seed if seed is None else seed, "device": config.device,
           **{name: bool(progress and not parallel) for name in IGNORED_PARAMS}}
    windows = {"t_obs": config.t_obs, "horizon": max(config.horizons)}
    out = {**{k: v for k, v in windows.items() if k in have}, **params,
           **{k: v for k, v in run.items() if k in have}, **overrides}
    return out


def unlabeled_skips(methods: list, trials: TrialSet) -> list:
    """The methods that only forecast or recognise states, when ``trials`` has no labeled frame.

    Parameters
    ----------
    methods : list of str
    trials : TrialSet

    Returns
    -------
    list of str
        Empty when some frame is labeled.
    """
    if any((t.states >= 0).any() for t in trials):
        return []
    return [m for m in methods if set(registry.get(m).tasks) <= {STATE, ESTIMATE}]


def default_out(preset: str) -> Path:
    """``runs/DATE-PRESET``, numbered (``-2``, ``-3``, ...) when a run is there already.

    Parameters
    ----------
    preset : str
    """
    base = Path("runs") / f"{time.strftime('%Y-%m-%d')}-{preset}"
    out, k = base, 1
    while holds_run(out):
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def holds_run(out: Path) -> bool:
    """Whether folder ``out`` holds (part of) a run: a manifest or job files.

    Parameters
    ----------
    out : Path
    """
    return (out / "manifest.json").exists() or (out / "jobs").is_dir()


def louo_folds(config: RunConfig, trials: TrialSet, validation: bool) -> list:
    """The run's leave-one-user-out folds (``--folds``, ``--seed``), checked.

    Parameters
    ----------
    config : RunConfig
    trials : TrialSet
    validation : bool
        Each fold also holds out a validation user, drawn from ``config.seed``.

    Returns
    -------
    list of Fold

    Raises
    ------
    ConfigError
        An unknown fold, too few users, or a held-out user without a trial of
        ``t_obs`` + the longest horizon rows.
    """
    try:
        folds = list(leave_one_user_out(trials, users=config.folds, validation=validation, seed=config.seed))
    except KeyError as e:
        raise ConfigError(f"bad --folds: {e.args[0]}") from None
    except ValueError as e:
        raise ConfigError(str(e)) from None
    need = config.t_obs + max(config.horizons)
    short = [f.test_user for f in folds if all(len(t) < need for t in f.test)]
    if short:
        raise ConfigError(f"user(s) {short} have no trial of t_obs + max horizon = {need} rows; "
                          "use shorter --horizons or t_obs")
    return folds


def plan_run(config: RunConfig, trials: TrialSet | None = None, progress: bool = True,
             verbose: bool = True, *, task: str | None = None, others: dict | None = None) -> RunPlan:
    """Check a run and decide its jobs; nothing is written.

    Parameters
    ----------
    config : RunConfig
    trials : TrialSet, optional
        Use these trials instead of loading ``config.dataset`` (scripts, emulations).
    progress : bool, default True
        The job report on stderr (:class:`JobProgress`: a bar on a terminal, one line
        per finished job otherwise); False: nothing (``-q``).
    verbose : bool, default True
        With ``progress``, also each job's own bars (per epoch, per video frame), when
        jobs run in this process. ``dvbench run`` sets it with ``-v`` or when stderr is
        a terminal. It reaches the predictors' ``progress`` / ``verbose``, which no
        cache key holds.
    task : str, optional
        The name of this task, in a run of several tasks.
    others : dict of str to TrialSet, optional
        The other tasks of that run, which a method with ``train_tasks`` other than
        ``same`` trains on (:mod:`benchmarks.pooling`); None for a dataset of one task.

    Raises
    ------
    ConfigError
        An unknown method or a method the data lacks inputs for, a fold user who is
        not in the data, horizons longer than every trial of a user, a
        ``random_state`` in ``method_params`` of a method that ``seeds`` sets, a
        results folder that already holds a run (without ``resume``) or a different
        run.
    """
    if trials is None:
        trials = load_config_trials(config)
    methods = resolve_methods(config, trials)
    skipped = unlabeled_skips(methods, trials)
    methods = [m for m in methods if m not in skipped]
    if not methods:
        raise ConfigError(f"no registered method can run on dataset {trials.name!r}"
                          + (" (it has no labeled frame)" if skipped else ""))
    folds = louo_folds(config, trials, config.validation)
    tasks = (task, *others) if others is not None else ()
    fold_others = fold_valid_others = None

    parallel = config.executor != "local" or config.jobs > 1
    fp = trials.fingerprint()
    jobs, info = [], {}
    for name in methods:
        spec = registry.get(name)
        # a learned method runs once per seed of --seeds, the others once (seed None)
        seeds = list(config.seeds) if config.seeds is not None and spec.per_seed else [None]
        params_of = {s: job_params(spec, config, parallel, progress and verbose, seed=s) for s in seeds}
        keyed_of = {s: {k: v for k, v in p.items() if k not in IGNORED_PARAMS} for s, p in params_of.items()}
        params, keyed = params_of[seeds[0]], keyed_of[seeds[0]]  # what the manifest shows
        code = code_fingerprint(spec.factory)
        factory_name = f"{spec.factory.__module__}.{getattr(spec.factory, '__qualname__', spec.factory)}"
        try:  # every hyperparameter, defaults included, for the manifest
            resolved = spec.factory(**params).get_params(deep=False)
        except Exception:
            resolved = params
        # a seeded method's random_state is its "seeds", not one value
        shown = ("random_state",) if seeds[0] is not None else ()
        info[name] = {"description": spec.description, "tasks": list(spec.tasks), "oracle": spec.oracle,
                      "needs": list(spec.needs), "factory": factory_name,
                      "given": canonical({k: v for k, v in keyed.items() if k not in shown}),
                      "params": canonical({k: v for k, v in resolved.items()
                                           if k not in IGNORED_PARAMS + shown})}
        if seeds[0] is not None:
            info[name]["seeds"] = seeds
        train_tasks = method_train_tasks(spec, config)
        if train_tasks != SAME and others is None:
            raise ConfigError(f"method {name!r} trains on tasks {pooling_label(train_tasks)!r}, which needs a "
                              "dataset of several tasks: --dataset jigsaws:PATH, PATH the folder of the task folders")
        fits = candidates(train_tasks, task, tasks) if others is not None else [(SAME, ())]
        check_pooling(name, spec.tasks, trials, {t: others[t] for _, ot in fits for t in ot})
        if train_tasks != SAME:
            info[name]["train_tasks"] = pooling_label(train_tasks)
            if fold_others is None:
                fold_others = {f.test_user: fold_other_tasks(f, others) for f in folds}
                fold_valid_others = {f.test_user: fold_valid_other_tasks(f, others) for f in folds}
        for seed in seeds:
            for fold in folds:
                # the seed is in the key through params["random_state"]: the same fit as an
                # unseeded run whose --seed is this seed, so a shared cache serves both
                base = {"dataset": fp, "method": name, "factory": factory_name,
                        "params": keyed_of[seed], "train": [t.trial_id for t in fold.train],
                        "valid": [t.trial_id for t in fold.valid] if fold.valid is not None else None,
                        "code": code}
                keyed = [(lb, ot, pooled_key(base, fold_others, fold.test_user, ot, lb == UNSEEN,
                                              fold_valid_others)) for lb, ot in fits]
                if len(keyed) == 1:
                    jobs.append(Job(name, fold.test_user, spec.factory, params_of[seed], keyed[0][2], trials.name,
                                    config.t_obs, tuple(config.horizons), code, seed, train_tasks=keyed[0][1],
                                    unseen=keyed[0][0] == UNSEEN))
                else:
                    jobs.append(Job(name, fold.test_user, spec.factory, params_of[seed],
                                    cache_key({"choices": [k for *_, k in keyed]}), trials.name, config.t_obs,
                                    tuple(config.horizons), code, seed, choices=tuple(keyed)))

    resume_key = {"dataset_fingerprint": fp, "methods": methods, "folds": [f.test_user for f in folds],
                  "method_params": {m: info[m]["params"] for m in methods},
                  **{k: v for k, v in config.to_dict().items()
                     if k not in _NOT_RESULTS + ("methods", "folds", "dataset", "method_params")}}
    if config.seeds is None:  # the resume key of a run without --seeds is what it was before them
        resume_key.pop("seeds", None)
    if config.train_tasks == SAME:  # nor is that of a run that trains every method on its own task
        resume_key.pop("train_tasks", None)
    pooled = {m: info[m]["train_tasks"] for m in methods if "train_tasks" in info[m]}
    if pooled:
        resume_key["method_train_tasks"] = pooled
    resume_key = json.loads(json.dumps(canonical(resume_key)))

    out = Path(config.out) if config.out else default_out(config.preset)
    if holds_run(out):
        check_resume(out, resume_key, resume=config.resume)
    cache_dir = Path(config.cache_dir) if config.cache_dir else out / "cache"
    return RunPlan(config, trials, methods, folds, jobs, out, cache_dir, info, resume_key, progress,
                   fold_others, skipped, task, fold_valid_others)


# --------------------------------------------------------------------------- running
def _manifest(plan: RunPlan, status: str, t0: float, failed: dict, executor_name: str,
              source: dict) -> dict:
    cfg, trials = plan.config, plan.trials
    summary = trials.summary()
    jobs = {}
    for job in plan.jobs:
        p = job_paths(plan.out, job.method, job.fold, job.seed)
        if p["json"].exists() and p["csv"].exists():
            try:
                jobs[job.name] = json.loads(p["json"].read_text())
            except (OSError, ValueError):
                pass
    done = sum(job_paths(plan.out, j.method, j.fold, j.seed)["csv"].exists() for j in plan.jobs)
    return {
        "status": status,
        "config": cfg.to_dict(),
        "resume_key": plan.resume_key,
        "methods": plan.methods,
        "method_info": plan.method_info,
        "folds": [f.test_user for f in plan.folds],
        "validation_users": {f.test_user: f.valid_user for f in plan.folds},
        "dataset": {"spec": cfg.dataset, "name": trials.name, "fingerprint": trials.fingerprint(),
                    **{k: v for k, v in summary.items()
                       if k in ("n_trials", "users", "frames", "rate_hz", "target_names", "state_names",
                                "event_names", "video", "quirks")}},
        "seed": cfg.seed,
        **({"seeds": cfg.seeds} if cfg.seeds is not None else {}),
        "jobs_total": len(plan.jobs), "jobs_done": done,
        "versions": provenance.versions(), **source,
        "host": provenance.host(), "executor": executor_name, "cache_dir": str(plan.cache_dir),
        "timings_s": {"this_execution": round(time.time() - t0, 3),
                      "jobs": {k: v.get("total_s") for k, v in jobs.items()}},
        "peak_rss_mb": provenance.peak_rss_mb(),
        "jobs": jobs,
        "failed": failed,
    }


def _attach_log(out: Path) -> logging.Handler:
    handler = logging.FileHandler(out / "run.log", mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    return handler


def execute(plan: RunPlan) -> RunResult:
    """Run a plan's unfinished jobs, then write ``metrics.csv`` and the manifest.

    The report is a separate step: :func:`benchmarks.report.write_report` of the
    result's folder (the CLI calls it unless ``config.report`` is False).

    Returns
    -------
    RunResult
        The results folder and its final manifest, whose ``failed`` names the jobs
        that raised, with their tracebacks.
    """
    t0 = time.time()
    source = provenance.source_state()  # the code this process imported, not what the tree holds when it ends
    cfg, out = plan.config, plan.out
    executor = make_executor(cfg.executor, cfg.jobs)  # may raise ConfigError: nothing written yet
    executor_name = cfg.executor if cfg.executor != "local" else f"local (jobs={cfg.jobs})"
    out.mkdir(parents=True, exist_ok=True)
    handler = _attach_log(out)
    failed: dict = {}
    try:
        clean_partial(out)
        # a cache of this run alone holds no other run's writes in progress
        private = plan.cache_dir.resolve().is_relative_to(out.resolve())
        ModelCache(plan.cache_dir).clean_stale(older_than_s=0.0 if private else 3600.0)
        seeded = cfg.seeds is not None  # metrics.csv and the job files have a seed column
        pending = [j for j in plan.jobs if not job_paths(out, j.method, j.fold, j.seed)["csv"].exists()]
        log.info("run %s: %d jobs, %d to do (%s), dataset %s %s", out, len(plan.jobs), len(pending),
                 executor_name, plan.trials.name, plan.trials.fingerprint()[:12])
        write_manifest(out, _manifest(plan, "running", t0, failed, executor_name, source))
        if plan.skipped:  # said once, here and in the log
            msg = (f"{plan.trials.name} has no labeled frame: its state methods were skipped "
                   f"({', '.join(plan.skipped)})")
            log.warning(msg)
            if plan.progress:
                print(f"dvbench: {msg}", file=sys.stderr, flush=True)
        progress = JobProgress(len(plan.jobs), len(plan.jobs) - len(pending), enabled=plan.progress,
                               label=plan.task)

        def on_result(res: JobResult):
            paths = job_paths(out, res.method, res.fold, res.seed)
            if res.ok:
                if res.sample:
                    buf = io.BytesIO()
                    np.savez(buf, **res.sample)
                    atomic_write_bytes(paths["sample"], buf.getvalue())
                atomic_write_text(paths["json"], json.dumps(res.info, indent=1, default=str) + "\n")
                atomic_write_text(paths["csv"], metrics_csv_text(sorted(res.rows, key=sort_key), seeded))
                log.info("job %s done in %.2f s (fit %.2f s, cache %s, %d windows)", res.name,
                         res.info.get("total_s", 0), res.info.get("fit_s", 0), res.info.get("cache"),
                         res.info.get("n_windows", 0))
            else:
                failed[res.name] = res.error
                log.error("job %s failed:\n%s", res.name, res.error)
            progress.finish(res.name, res.ok, res.info.get("total_s"), res.error)

        try:
            others, valid_others = plan.fold_others or {}, plan.fold_valid_others or {}
            executor.map(pending, {f.test_user: FoldData(f.train, f.valid, f.test, others.get(f.test_user),
                                                         valid_others.get(f.test_user))
                                   for f in plan.folds},
                         # absolute: a reused joblib worker keeps the working folder it started in
                         str(plan.cache_dir.resolve()), on_result, on_start=lambda job: progress.start(job.name))
        finally:
            progress.close()
            executor.close()

        rows = collect_rows(out, plan.jobs)
        atomic_write_text(out / "metrics.csv", metrics_csv_text(rows, seeded))
        status = "complete" if not failed else "failed"
        manifest = write_manifest(out, _manifest(plan, status, t0, failed, executor_name, source))
        log.info("run %s %s in %.1f s; %d failed job(s)", out, status, time.time() - t0, len(failed))
    finally:
        log.removeHandler(handler)
        handler.close()
    return RunResult(out, manifest, rows)


def run(config: RunConfig, progress: bool = True, trials: TrialSet | None = None,
        verbose: bool = True) -> RunResult:
    """Run the suite and return its results (see :func:`plan_run` and :func:`execute`); no report.

    Parameters
    ----------
    config : RunConfig
        E.g. from :func:`benchmarks.config.resolve_config`.
    progress : bool, default True
        The job report on stderr (see :func:`plan_run`).
    trials : TrialSet, optional
        Data already loaded (instead of ``config.dataset``).
    verbose : bool, default True
        Also the bars inside each job (see :func:`plan_run`).

    Returns
    -------
    RunResult
        ``result.out`` is the results folder; :func:`benchmarks.report.write_report`
        of it writes the tables, figures and ``summary.md``.
    """
    return execute(plan_run(config, trials=trials, progress=progress, verbose=verbose))
