"""The ``dvbench`` subcommands: each ``cmd_*`` runs one on parsed arguments and returns its exit code.

The parser and the exit codes are in :mod:`benchmarks.cli`.
"""

from __future__ import annotations

import importlib
import sys
import time
import warnings

from . import registry

PERF_TARGETS: dict[str, str] = {
    "kalman": "benchmarks.perf.kalman",
    "suite": "benchmarks.perf.suite",
    "online": "benchmarks.perf.online",
    "vision": "benchmarks.perf.vision",
}
"""``dvbench perf NAME`` runs ``main(argv)`` of the module named here."""


class UsageError(Exception):
    """A bad argument: printed as one line, exit code 2."""


def split_list(values):
    from .config import split_list

    return split_list(values)


def check_folder(path, what: str) -> None:
    from .config import ConfigError, check_folder

    try:
        check_folder(path, what)
    except ConfigError as e:
        raise UsageError(str(e)) from None


def figure_methods_of(args) -> list | None:
    """The ``--figure-methods`` names (None: not given)."""
    if getattr(args, "figure_methods", None) is None:
        return None
    names = split_list(args.figure_methods)
    if not names:
        raise UsageError("--figure-methods needs at least one method name; leave it out for the default selection")
    return names


def check_figure_methods(names, methods) -> None:
    """A one-line error for a ``--figure-methods`` name that is not one of the run's ``methods``."""
    unknown = [n for n in names if n not in methods]
    if unknown:
        raise UsageError(f"--figure-methods: {', '.join(repr(n) for n in unknown)} "
                         f"{'is not a method' if len(unknown) == 1 else 'are not methods'} of this run; "
                         f"allowed: {', '.join(methods)}")


def write_run_report(result, several: bool, **options) -> None:
    """The report of a finished run (a RunResult): each task's and the headline over them, or the run's."""
    if several:
        from .report.crosstask import write_tasks_report

        if result.rows:  # a headline needs some task's results
            write_tasks_report(result.out, **options)
    else:
        from .report import write_report

        write_report(result.out, **options)


def cmd_run(args) -> int:
    from .config import ConfigError, resolve_config
    from .run.multitask import execute_tasks, is_multitask, plan_tasks
    from .run.progress import stderr_is_terminal
    from .run.suite import execute, plan_run

    cli = {"preset": args.preset, "dataset": args.dataset, "horizons": args.horizons,
           "methods": args.methods, "folds": args.folds, "out": args.out, "jobs": args.jobs,
           "executor": args.executor, "device": args.device, "train_tasks": args.train_tasks,
           "seed": args.seed, "seeds": args.seeds, "resume": args.resume, "cache_dir": args.cache_dir,
           "report": False if args.no_report else None, "quoted": False if args.no_quoted else None,
           "figure_methods": figure_methods_of(args)}
    t0 = time.time()
    try:
        config = resolve_config(cli, args.config)
        several = is_multitask(config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # data quirks are listed in the manifest
            make_plan = plan_tasks if several else plan_run
            plan = make_plan(config, progress=not args.quiet, verbose=args.verbose or stderr_is_terminal())
        if config.figure_methods is not None:  # the dataset is loaded, nothing is written yet
            check_figure_methods(config.figure_methods, plan.methods)
        result = (execute_tasks if several else execute)(plan)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    out = result.out
    if config.report:  # the report is its own step, after the run
        write_run_report(result, several, seed=config.seed, quoted=config.quoted, figure_methods=config.figure_methods)
        if not args.quiet and (out / "summary.md").exists():
            print((out / "summary.md").read_text())
        print(f"results in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json, summary.md, "
              f"tables in {out}/tables/, figures in {out}/figures/"
              + (f"; each task's in {out}/tasks/TASK/" if several else ""))
    else:
        print(f"results in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json; "
              f"tables and figures: dvbench report {out}")
    failed = result.failed
    if failed:
        print(f"dvbench: {len(failed)} of {result.manifest['jobs_total']} jobs failed ({', '.join(failed)}); "
              f"tracebacks in {out}/manifest.json and {out}/run.log", file=sys.stderr)
        return 1
    return 0


def cmd_study_users(args) -> int:
    from .config import ConfigError, resolve_config
    from .studies.users import execute_study, plan_study

    cli = {"preset": args.preset, "dataset": args.dataset, "methods": args.methods,
           "folds": args.folds, "seeds": args.seeds, "out": args.out,
           "resume": args.resume, "device": args.device, "jobs": args.jobs}
    t0 = time.time()
    try:
        config = resolve_config(cli, args.config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # data quirks: `dvbench data check` lists them
            plan = plan_study(config, max_users=args.max_users, progress=not args.quiet, verbose=args.verbose)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    out, failed = execute_study(plan)
    if not args.quiet:
        print((out / "users.md").read_text())
    print(f"study in {out}/ ({time.time() - t0:.1f} s): {out}/users.csv, {out}/users.md, "
          f"{out}/figures/users.png; one record per job in {out}/jobs/")
    if failed:
        print(f"dvbench: {len(failed)} of {len(plan.jobs)} jobs failed ({', '.join(failed)}); "
              f"tracebacks in their records in {out}/jobs/", file=sys.stderr)
        return 1
    return 0


def cmd_study_tasks(args) -> int:
    from .config import ConfigError, resolve_config
    from .studies.tasks import execute_study_tasks, plan_study_tasks, write_study_report
    from .run.progress import stderr_is_terminal

    cli = {"preset": args.preset, "dataset": args.dataset, "methods": args.methods, "folds": args.folds,
           "seeds": args.seeds, "out": args.out, "resume": args.resume, "device": args.device, "jobs": args.jobs,
           "cache_dir": args.cache_dir, "report": False if args.no_report else None}
    t0 = time.time()
    try:
        config = resolve_config(cli, args.config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # data quirks: `dvbench data check` lists them
            plan = plan_study_tasks(config, progress=not args.quiet, verbose=args.verbose or stderr_is_terminal())
        result = execute_study_tasks(plan)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    out = result.out
    if config.report:  # each task's report, the headline over the tasks, then the study's tables
        write_run_report(result, True, seed=config.seed, quoted=config.quoted)
        write_study_report(out, seed=config.seed)
        if not args.quiet:
            print((out / "study.md").read_text())
        print(f"study in {out}/ ({time.time() - t0:.1f} s): study.md, study.csv, figures/fig_tasks_study.png; "
              f"the headline over the tasks in summary.md; each task's results in {out}/tasks/TASK/")
    else:
        print(f"study in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json; tables and figures: "
              f"dvbench report {out}")
    failed = result.failed
    if failed:
        print(f"dvbench: {len(failed)} of {len(plan.jobs)} jobs failed ({', '.join(failed)}); "
              f"tracebacks in {out}/manifest.json", file=sys.stderr)
        return 1
    return 0


def cmd_windows_export(args) -> int:
    import json

    from .config import ConfigError, resolve_config
    from .external.tabular import TableError
    from .external.windows import export_windows, load_trials

    cli = {"preset": args.preset, "dataset": args.dataset, "horizons": args.horizons, "t_obs": args.t_obs,
           "rate_hz": args.rate_hz, "folds": args.folds, "seed": args.seed}
    try:
        config = resolve_config(cli, args.config, device_check=False)  # it fits nothing
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # data quirks: `dvbench data check` lists them
            trials = load_trials(config.dataset, config.rate_hz, config.synthetic)
        paths = export_windows(trials, config, args.out, inputs=args.inputs)
    except (ConfigError, TableError) as e:
        raise UsageError(str(e)) from None
    n = json.loads(paths[-1].read_text())["n_windows"]
    print(f"wrote {n} windows of {trials.name} (fingerprint {trials.fingerprint()[:12]}): "
          + ", ".join(str(p) for p in paths))
    return 0


def cmd_score(args) -> int:
    from .config import ConfigError
    from .external.scoring import SubmissionError, score_submission

    from pathlib import Path

    methods = None
    if args.methods is not None:
        methods = split_list(args.methods)
        if not methods:
            raise UsageError("--methods needs at least one method of the --against run; leave it out for all")
    sub = Path(args.submission).expanduser()
    if not sub.is_file():
        raise UsageError(f"submission {args.submission} {'is not a file' if sub.exists() else 'does not exist'}; "
                         "give the .csv or .parquet of your forecasts")
    check_folder(args.out, "--out")
    t0 = time.time()
    try:
        out = score_submission(args.submission, windows=args.windows, against=args.against,
                               methods=methods, dataset=args.dataset, out=args.out,
                               name=args.name, oracle=True if args.oracle else None,
                               allow_missing=args.allow_missing)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    except SubmissionError as e:
        print(f"dvbench: error: {e}", file=sys.stderr)
        return 1
    if not args.quiet:
        summary = (out / "summary.md").read_text()
        print(summary[summary.rindex("## Submission"):])
    print(f"results in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json, summary.md, leakage.md, "
          f"tables in {out}/tables/, figures in {out}/figures/")
    return 0


def cmd_report(args) -> int:
    from .report.crosstask import is_tasks_run, write_tasks_report
    from .studies.tasks import is_study, write_study_report
    from .report import ReportError, load_run, method_order, write_report

    shown = figure_methods_of(args)
    try:
        if shown is not None:  # before anything is written
            rows, manifest = load_run(args.dir)
            check_figure_methods(shown, method_order(manifest, rows))
        if is_tasks_run(args.dir):  # each task's report, then the headline over the tasks
            paths = write_tasks_report(args.dir, seed=args.seed, quoted=not args.no_quoted, figure_methods=shown)
            if is_study(args.dir):
                paths += write_study_report(args.dir, seed=args.seed)
        else:
            paths = write_report(args.dir, seed=args.seed, quoted=not args.no_quoted, figure_methods=shown)
    except ReportError as e:
        raise UsageError(str(e)) from None
    print(f"wrote {len(paths)} files in {args.dir}: summary.md, tables/, figures/")
    return 0


def cmd_methods(args) -> int:
    specs = registry.all_specs()
    width = max(len(s.name) for s in specs)
    for s in specs:
        tasks = "+".join(s.tasks)
        needs = f" [needs {', '.join(s.needs)}]" if s.needs else ""
        seeded = " [per seed]" if s.per_seed else ""  # runs once per --seeds entry
        named = "" if s.default else " [named only]"
        print(f"{s.name:<{width}}  {tasks:<16} {s.description}{needs}{seeded}{named}")
    print("[per seed]: the fit depends on the random seed; `dvbench run --seeds 0,1,2` runs it once per seed")
    print("[named only]: not in a run without --methods; name it to run it")
    print("conformal(NAME), temperature(NAME): NAME with calibrated 95 % regions / temperature-scaled states "
          "(docs/calibration.md)")
    return 0


def cmd_data_check(args) -> int:
    from pathlib import Path

    from dvbase.data import DataFormatError
    from dvbase.data.jigsaws import task_folders

    from .datasets import DatasetSpecError, load_dataset, load_tasks, parse_dataset, task_selection

    try:
        kind, path = parse_dataset(args.path)
        selection = task_selection(args.path) if kind == "jigsaws" else None
    except DatasetSpecError as e:
        raise UsageError(str(e)) from None
    if kind != "synthetic" and selection is None:  # a path that names nothing is a bad argument (2)
        p, need = Path(path), ("a JIGSAWS task folder" if kind == "jigsaws" else "a table spec (.toml)")
        if not p.exists():
            raise UsageError(f"dataset {args.path!r}: {path} does not exist; give {need}")
        if p.is_dir() != (kind == "jigsaws"):
            raise UsageError(f"dataset {args.path!r}: {path} is not {need}")
        if kind == "jigsaws" and not any((p / d).is_dir() for d in ("kinematics", "transcriptions")) \
                and not task_folders(p):
            raise UsageError(f"dataset {args.path!r}: {path} is not {need} (no kinematics/ or transcriptions/) "
                             "nor a folder of task folders")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # every quirk is listed in the summary
        try:
            if selection is not None:  # a folder of task folders: each task's summary
                sets = load_tasks(*selection, rate_hz=args.rate_hz, strict=args.strict)
            else:
                sets = {None: load_dataset(args.path, rate_hz=args.rate_hz, strict=args.strict)}
        except DatasetSpecError as e:
            raise UsageError(str(e)) from None
        except DataFormatError as e:
            print(f"dvbench: error: {e}", file=sys.stderr)
            return 1
    for i, (task, ts) in enumerate(sets.items()):
        if task is not None:
            print(("\n" if i else "") + f"== task {task} ({i + 1} of {len(sets)}) ==")
        print(ts.format_summary(per_trial=True))
    return 0


def cmd_data_synth(args) -> int:
    from dvbase.data.synthetic import USERS, write_synthetic

    if args.users > len(USERS):  # the parser does not import the simulator (slow) to know its users
        raise UsageError(f"argument --users: invalid value '{args.users}'; allowed: a whole number "
                         f"1..{len(USERS)}; see `dvbench data synth --help`")
    check_folder(args.out, "OUT")
    root = write_synthetic(args.out, n_users=args.users, trials_per_user=args.trials_per_user,
                           seed=args.seed, image_size=args.image_size, video=not args.no_video,
                           progress=not args.quiet)
    print(f"wrote the synthetic dataset in the JIGSAWS layout to {root}")
    print(f"load it with: dvbench data check {root}")
    return 0


def cmd_perf(args) -> int:
    if args.target not in PERF_TARGETS:
        allowed = ", ".join(PERF_TARGETS) or "(none installed)"
        raise UsageError(f"unknown perf target {args.target!r}; allowed: {allowed}")
    return int(importlib.import_module(PERF_TARGETS[args.target]).main(args.rest) or 0)
