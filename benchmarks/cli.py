"""The ``dvbench`` command line.

::

    dvbench run [--preset quick|paper] [--dataset synthetic|jigsaws:PATH|table:SPEC]
                [--methods M ...] [--horizons 1-20] [--folds B,C] [--out DIR] [--jobs N]
                [--executor local|dask://HOST:PORT] [--device cpu] [--seed N] [--seeds 0,1,2]
                [--resume] [--config FILE.toml] [--cache-dir DIR] [--no-report] [--no-quoted]
                [--figure-methods M ...] [-q | -v]
    dvbench report DIR [--seed N] [--no-quoted] [--figure-methods M ...]
    dvbench methods
    dvbench data check PATH|synthetic
    dvbench data synth OUT
    dvbench perf TARGET
    dvbench study users [--dataset ...] [--preset quick|paper] [--methods M ...] [--seeds 0,1,2] [--jobs N]
                        [--folds B,C] [--max-users N] [--out DIR] [--resume] [--device cpu]
                        [--config FILE.toml] [-q | -v]
    dvbench study tasks --dataset jigsaws:JIGSAWS [--preset quick|paper] [--methods M ...] [--seeds 0,1,2]
                        [--folds B,C] [--out DIR] [--resume] [--cache-dir DIR] [--jobs N] [--no-report]
    dvbench windows export --out FILE.csv|FILE.parquet [--dataset ...] [--preset ...] [--t-obs N]
                           [--horizons 1-20] [--rate-hz 10] [--folds B,C] [--seed N] [--inputs]
                           [--config FILE.toml]
    dvbench score SUBMISSION [--windows EXPORT.json] [--against DIR] [--methods M ...] [--dataset ...]
                             [--name NAME] [--oracle] [--allow-missing] [--out DIR] [-q]

Exit codes, the same for every subcommand:

- **2**: the command line cannot be used as given, and nothing is written (no results
  folder is made). One line on stderr says what is wrong and what is allowed. This is
  an unknown or malformed option, a list option given no names (``--methods``,
  ``--folds`` or ``--figure-methods`` alone), a ``--figure-methods`` name that is
  not one of the run's methods (for ``run`` checked once the dataset is loaded,
  before anything is written; for ``report`` before the report is written), a ``--device`` this machine's torch does not have (checked
  before the run starts; with a Dask ``--executor`` the string is only parsed, the
  workers having devices of their own), an ``--out`` that is a file, and a path that does not exist
  or is not of the kind the command needs (``report DIR`` that is no run folder,
  ``data check PATH`` with no such folder or spec file, ``score SUBMISSION`` with no
  such file). For ``run``, ``study users``, ``windows export`` and ``score``, loading
  the dataset is part of checking the options: a ``--dataset`` that cannot be loaded
  (missing, or failing validation) is exit 2, with the loader's first complaint.
- **1**: the arguments were fine and the work they asked for failed: a job of ``run``
  or ``study users`` failed (its traceback is in the run's ``manifest.json`` / the
  study's job records), ``data check`` found that the dataset, which exists, fails
  validation (one line naming the file and what is wrong), ``score`` found the
  submission malformed (one line naming its first offending row; nothing is written).
- **0**: otherwise.
"""

from __future__ import annotations

import argparse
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


FIGURE_METHODS_HELP = ("the run's methods drawn in fig4, fig5, fig_per_user, fig6 and fig_trajectory_sample, "
                       "e.g. hold kf-singer gru (default: the best method of each family at 1 s, never an "
                       "oracle, plus hold in fig4 and prior and the oracles in fig5; every method in fig6 "
                       "and the sample)")


class UsageError(Exception):
    """A bad argument: printed as one line, exit code 2."""


def _split_list(values):
    from .config import split_list

    return split_list(values)


def _whole_number(lo: int, hi: int | None = None):
    """An argparse ``type``: a whole number in ``lo .. hi``."""
    allowed = f"a whole number {lo}..{hi}" if hi is not None else f"a whole number >= {lo}"

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid value {text!r}; allowed: {allowed}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"invalid value {text!r}; allowed: {allowed}")
        return value

    return parse


def _positive_float(text):
    """An argparse ``type``: a finite number > 0."""
    import math

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"invalid value {text!r}; allowed: a finite number > 0")
    return value


def _seed(text):
    from .config import MAX_SEED

    return _whole_number(0, MAX_SEED)(text)


def _check_folder(path, what: str) -> None:
    from .config import ConfigError, check_folder

    try:
        check_folder(path, what)
    except ConfigError as e:
        raise UsageError(str(e)) from None


def _figure_methods(args) -> list | None:
    """The ``--figure-methods`` names (None: not given)."""
    if getattr(args, "figure_methods", None) is None:
        return None
    names = _split_list(args.figure_methods)
    if not names:
        raise UsageError("--figure-methods needs at least one method name; leave it out for the default selection")
    return names


def _check_figure_methods(names, methods) -> None:
    """A one-line error for a ``--figure-methods`` name that is not one of the run's ``methods``."""
    unknown = [n for n in names if n not in methods]
    if unknown:
        raise UsageError(f"--figure-methods: {', '.join(repr(n) for n in unknown)} "
                         f"{'is not a method' if len(unknown) == 1 else 'are not methods'} of this run; "
                         f"allowed: {', '.join(methods)}")


def _cmd_run(args) -> int:
    import json

    from .config import ConfigError, resolve_config
    from contextlib import nullcontext as drawing  # until the run passes figure_methods to write_report
    from .run.multitask import execute_tasks, is_multitask, plan_tasks
    from .run.suite import execute, plan_run, stderr_is_terminal

    shown = _figure_methods(args)
    cli = {"preset": args.preset, "dataset": args.dataset, "horizons": args.horizons,
           "methods": args.methods, "folds": args.folds, "out": args.out, "jobs": args.jobs,
           "executor": args.executor, "device": args.device, "train_tasks": args.train_tasks,
           "seed": args.seed, "seeds": args.seeds, "resume": args.resume, "cache_dir": args.cache_dir,
           "report": False if args.no_report else None, "quoted": False if args.no_quoted else None}
    t0 = time.time()
    try:
        config = resolve_config(cli, args.config)
        several = is_multitask(config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # data quirks are listed in the manifest
            make_plan = plan_tasks if several else plan_run
            plan = make_plan(config, progress=not args.quiet, verbose=args.verbose or stderr_is_terminal())
        if shown is not None:  # the dataset is loaded, nothing is written yet
            _check_figure_methods(shown, plan.methods)
        with drawing(shown):  # the report at the end of the run draws them
            out = (execute_tasks if several else execute)(plan)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    manifest = json.loads((out / "manifest.json").read_text())
    if config.report:
        if not args.quiet and (out / "summary.md").exists():
            print((out / "summary.md").read_text())
        print(f"results in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json, summary.md, "
              f"tables in {out}/tables/, figures in {out}/figures/"
              + (f"; each task's in {out}/tasks/TASK/" if several else ""))
    else:
        print(f"results in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json; "
              f"tables and figures: dvbench report {out}")
    failed = manifest.get("failed", {})
    if failed:
        print(f"dvbench: {len(failed)} of {manifest['jobs_total']} jobs failed ({', '.join(failed)}); "
              f"tracebacks in {out}/manifest.json and {out}/run.log", file=sys.stderr)
        return 1
    return 0


def _cmd_study_users(args) -> int:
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


def _cmd_study_tasks(args) -> int:
    import json

    from .config import ConfigError, resolve_config
    from .studies.tasks import execute_study_tasks, plan_study_tasks
    from .run.suite import stderr_is_terminal

    cli = {"preset": args.preset, "dataset": args.dataset, "methods": args.methods, "folds": args.folds,
           "seeds": args.seeds, "out": args.out, "resume": args.resume, "device": args.device, "jobs": args.jobs,
           "cache_dir": args.cache_dir, "report": False if args.no_report else None}
    t0 = time.time()
    try:
        config = resolve_config(cli, args.config)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # data quirks: `dvbench data check` lists them
            plan = plan_study_tasks(config, progress=not args.quiet, verbose=args.verbose or stderr_is_terminal())
        out = execute_study_tasks(plan)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    if config.report:
        if not args.quiet:
            print((out / "study.md").read_text())
        print(f"study in {out}/ ({time.time() - t0:.1f} s): study.md, study.csv, figures/fig_tasks_study.png; "
              f"the headline over the tasks in summary.md; each task's results in {out}/tasks/TASK/")
    else:
        print(f"study in {out}/ ({time.time() - t0:.1f} s): metrics.csv, manifest.json; tables and figures: "
              f"dvbench report {out}")
    failed = json.loads((out / "manifest.json").read_text()).get("failed", {})
    if failed:
        print(f"dvbench: {len(failed)} of {len(plan.jobs)} jobs failed ({', '.join(failed)}); "
              f"tracebacks in {out}/manifest.json", file=sys.stderr)
        return 1
    return 0


def _cmd_windows_export(args) -> int:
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


def _cmd_score(args) -> int:
    from .config import ConfigError
    from .external.scoring import SubmissionError, score_submission

    from pathlib import Path

    methods = None
    if args.methods is not None:
        methods = _split_list(args.methods)
        if not methods:
            raise UsageError("--methods needs at least one method of the --against run; leave it out for all")
    sub = Path(args.submission).expanduser()
    if not sub.is_file():
        raise UsageError(f"submission {args.submission} {'is not a file' if sub.exists() else 'does not exist'}; "
                         "give the .csv or .parquet of your forecasts")
    _check_folder(args.out, "--out")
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


def _cmd_report(args) -> int:
    from .report.crosstask import is_tasks_run, write_tasks_report
    from .studies.tasks import is_study, write_study_report
    from .report import ReportError, load_run, method_order, write_report

    shown = _figure_methods(args)
    try:
        if shown is not None:  # before anything is written
            rows, manifest = load_run(args.dir)
            _check_figure_methods(shown, method_order(manifest, rows))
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


def _cmd_methods(args) -> int:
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


def _cmd_data_check(args) -> int:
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


def _cmd_data_synth(args) -> int:
    from dvbase.data.synthetic import USERS, write_synthetic

    if args.users > len(USERS):  # the parser does not import the simulator (slow) to know its users
        raise UsageError(f"argument --users: invalid value '{args.users}'; allowed: a whole number "
                         f"1..{len(USERS)}; see `dvbench data synth --help`")
    _check_folder(args.out, "OUT")
    root = write_synthetic(args.out, n_users=args.users, trials_per_user=args.trials_per_user,
                           seed=args.seed, image_size=args.image_size, video=not args.no_video,
                           progress=not args.quiet)
    print(f"wrote the synthetic dataset in the JIGSAWS layout to {root}")
    print(f"load it with: dvbench data check {root}")
    return 0


def _cmd_perf(args) -> int:
    if args.target not in PERF_TARGETS:
        allowed = ", ".join(PERF_TARGETS) or "(none installed)"
        raise UsageError(f"unknown perf target {args.target!r}; allowed: {allowed}")
    return int(importlib.import_module(PERF_TARGETS[args.target]).main(args.rest) or 0)


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line errors (exit code 2)."""

    def error(self, message):
        raise UsageError(f"{message}; see `{self.prog} --help`")


def _choices(parser: argparse.ArgumentParser) -> list[str]:
    """The subcommand names of ``parser``."""
    return [name for a in parser._actions if isinstance(a, argparse._SubParsersAction) for name in a.choices]


def _no_subcommand(parser: argparse.ArgumentParser):
    """The ``func`` of a command given without its subcommand (``dvbench data``): a one-line error."""
    def fail(args):
        raise UsageError(f"choose a subcommand: {', '.join(_choices(parser))}; see `{parser.prog} --help`")

    return fail


def build_parser() -> argparse.ArgumentParser:
    """The ``dvbench`` argument parser with its subcommands."""
    p = _Parser(prog="dvbench", description="Surgical motion and state prediction benchmark.")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    r = sub.add_parser("run", help="run the benchmark suite (default: the quick preset on synthetic data)",
                       description="Run methods x LOUO folds x horizons and write metrics.csv, manifest.json, "
                                   "tables, figures and summary.md. Options given here override --config, "
                                   "which overrides the preset.")
    r.add_argument("--preset", help=f"{' or '.join(registry.PRESETS)} (default quick): dataset options, "
                                    "windows, horizons and the methods' hyperparameters")
    r.add_argument("--dataset", help="synthetic (default), jigsaws:PATH or table:SPEC; PATH a task folder, or "
                                     "the folder of the task folders (each task its own benchmark), with the "
                                     "tasks to run after a colon: jigsaws:JIGSAWS:Knot_Tying,Needle_Passing")
    r.add_argument("--methods", nargs="*", help="method names, e.g. hold kf-cv (default: every registered "
                                                "method the dataset has inputs for; see `dvbench methods`); "
                                                "NAME@all trains NAME on every task of the dataset, NAME@choose "
                                                "on its task or every task, chosen on the validation user, "
                                                "NAME@unseen on the other tasks only")
    r.add_argument("--train-tasks", help="the tasks every method trains on in a run of several tasks: same "
                                         "(default), all, choose (same or all, per fold on the validation user), "
                                         "unseen (the other tasks only) or task names, e.g. Suturing,Needle_Passing")
    r.add_argument("--horizons", help="horizon steps at 10 Hz, e.g. 1-20 (default) or 5,10,20")
    r.add_argument("--folds", nargs="*", help="run only the folds that hold out these users, e.g. B,C "
                                              "(default: every fold)")
    r.add_argument("--out", help="results folder (default runs/DATE-PRESET, numbered if taken)")
    r.add_argument("--jobs", type=int, help="parallel fold x method jobs on this machine (joblib; default: the "
                                            "cores this process may use; the results do not depend on it)")
    r.add_argument("--executor", help="local (default) or dask://HOST:PORT to run the jobs on a Dask cluster")
    r.add_argument("--device", help="torch device of the methods that have one: cpu, cuda, cuda:N, mps; checked "
                                    "against this machine's before anything runs, only parsed with a Dask "
                                    "--executor (default cpu)")
    r.add_argument("--seed", type=int, help="random_state of every method (with --seeds: of those run once), "
                                            "validation draws, bootstrap (default 0)")
    r.add_argument("--seeds", help="run each learned method once per seed, e.g. 0,1,2 or 0-4: its random_state; "
                                   "metrics.csv gets a seed column, the tables mean ± std over seeds; --seed "
                                   "still draws the validation users and seeds the bootstrap (default: none, "
                                   "one run per method with --seed)")
    r.add_argument("--resume", action="store_true", default=None,
                   help="continue the run in --out, skipping finished jobs")
    r.add_argument("--config", help="a TOML file with any of these options (and [method_params.NAME]) "
                                    "(default: none)")
    r.add_argument("--cache-dir", help="trained-model cache (default OUT/cache); share it between runs")
    r.add_argument("--no-report", action="store_true", help="skip the tables and figures (`dvbench report "
                                                             "DIR` writes them later)")
    r.add_argument("--no-quoted", action="store_true", help="leave out the daVinciNet paper's quoted rows, which "
                                                             "the report shows beside a JIGSAWS Suturing run of "
                                                             "the paper's protocol")
    rv = r.add_mutually_exclusive_group()
    rv.add_argument("-q", "--quiet", action="store_true", help="no progress report, no summary")
    rv.add_argument("-v", "--verbose", action="store_true",
                    help="the progress inside each job too (per epoch, per video frame), also when stderr is no "
                         "terminal (default: on a terminal a job bar and those bars; otherwise one line per "
                         "finished job)")
    r.add_argument("--figure-methods", nargs="*", help=FIGURE_METHODS_HELP)
    r.set_defaults(func=_cmd_run)

    rep = sub.add_parser("report", help="tables, figures and summary.md of a results folder")
    rep.add_argument("dir", help="a folder written by `dvbench run`")
    rep.add_argument("--seed", type=_seed, help="bootstrap seed (default: the run's seed)")
    rep.add_argument("--no-quoted", action="store_true", help="leave out the daVinciNet paper's quoted rows "
                                                               "(Tables II and III, summary, fig4, "
                                                               "tables/paper_comparison.md)")
    rep.add_argument("--figure-methods", nargs="*", help=FIGURE_METHODS_HELP)
    rep.set_defaults(func=_cmd_report)

    m = sub.add_parser("methods", help="list the registered methods")
    m.set_defaults(func=_cmd_methods)

    d = sub.add_parser("data", help="check or write datasets")
    dsub = d.add_subparsers(dest="data_command", parser_class=_Parser)
    d.set_defaults(func=_no_subcommand(d))
    c = dsub.add_parser("check", help="validate a dataset and print its summary",
                        description="Load a dataset as `dvbench run --dataset` does and print its summary. "
                                    "Exit code 2 when PATH names nothing (no such folder or spec file), "
                                    "1 when the dataset fails validation.")
    c.add_argument("path", help="a JIGSAWS task folder, a table spec (.toml), jigsaws:PATH, table:SPEC or "
                                "'synthetic'")
    c.add_argument("--rate-hz", type=_positive_float, default=10.0,
                   help="row rate the dataset is resampled to, in Hz (default %(default)s)")
    c.add_argument("--strict", action="store_true", help="fail on the first quirk (default: list them)")
    c.set_defaults(func=_cmd_data_check)
    s = dsub.add_parser("synth", help="write the synthetic dataset in the JIGSAWS layout")
    s.add_argument("out", help="parent folder: the task folder Synthetic/ is written inside it")
    s.add_argument("--users", type=_whole_number(1), default=8,
                   help="number of users (default %(default)s, all the simulator has)")
    s.add_argument("--trials-per-user", type=_whole_number(1), default=3,
                   help="trials of each user (default %(default)s)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the simulation (default %(default)s)")
    s.add_argument("--image-size", type=_whole_number(32), default=128,
                   help="side of the video frames in pixels, >= 32 (default %(default)s)")
    s.add_argument("--no-video", action="store_true", help="write no videos, the slow part (default: write them)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_data_synth)

    st = sub.add_parser("study", help="studies beyond the suite's table")
    stsub = st.add_subparsers(dest="study_command", parser_class=_Parser)
    st.set_defaults(func=_no_subcommand(st))
    u = stsub.add_parser("users", help="learning curve: MAE vs number of training users, per LOUO fold",
                         description="For each LOUO fold (its validation user drawn as `dvbench run` draws it) "
                                     "and n = 1 .. all its training users, fit each method on the first n "
                                     "training users (a nested subset), select on the validation user, score "
                                     "the held-out user's mean MAE over x1..z2 at 0.5, 1 and 2 s. Writes "
                                     "users.csv, users.md and figures/users.png.")
    u.add_argument("--dataset", help="synthetic (default), jigsaws:PATH or table:SPEC")
    u.add_argument("--preset", help=f"{' or '.join(registry.PRESETS)} (default quick): dataset options, "
                                    "windows and the methods' hyperparameters")
    u.add_argument("--methods", nargs="*", help="methods with trajectory forecasts (default: hold kf-singer gru)")
    u.add_argument("--seeds", help="seeds of the learned methods, e.g. 0,1,2 or 0-4 (default 0); the others "
                                   "run once")
    u.add_argument("--folds", nargs="*", help="only the folds that hold out these users, e.g. B,C "
                                              "(default: every fold)")
    u.add_argument("--max-users", type=int, help="largest number of training users (default: all of a fold's)")
    u.add_argument("--out", help="study folder (default runs/DATE-users-PRESET, numbered if taken)")
    u.add_argument("--resume", action="store_true", default=None,
                   help="continue the study in --out, skipping finished jobs")
    u.add_argument("--device", help="torch device of the methods that have one: cpu, cuda, cuda:N, mps; checked "
                                    "against this machine's before anything runs (default cpu)")
    u.add_argument("--jobs", type=int, help="parallel jobs on this machine (joblib workers; default: its cores)")
    u.add_argument("--config", help="a TOML file of `dvbench run` options ([synthetic], [method_params.NAME]); "
                                    "the horizons are fixed at 0.5, 1 and 2 s (default: none)")
    uv = u.add_mutually_exclusive_group()
    uv.add_argument("-q", "--quiet", action="store_true", help="no progress report, no table")
    uv.add_argument("-v", "--verbose", action="store_true",
                    help="the progress inside each job too (per epoch) (default: a job bar on a terminal, "
                         "one line per finished job otherwise)")
    u.set_defaults(func=_cmd_study_users)

    tk = stsub.add_parser("tasks", help="transfer across tasks: each method trained on its own task, on every "
                                        "task, and on the other tasks only",
                          description="For each task of a folder of task folders and each LOUO fold, fit each "
                                      "method on the task's training users (same), on their trials of every "
                                      "task (all), and on the other tasks alone (unseen), and score the "
                                      "held-out user's trials of the task. Writes study.md, study.csv, "
                                      "figures/fig_tasks_study.png, and every task's results as `dvbench run` "
                                      "on the folder would.")
    tk.add_argument("--dataset", required=True, help="jigsaws:PATH, PATH the folder of the task folders (the release's JIGSAWS "
                                      "folder), optionally with tasks after a colon")
    tk.add_argument("--preset", help=f"{' or '.join(registry.PRESETS)} (default quick)")
    tk.add_argument("--methods", nargs="*", help="methods, without '@' (default: hold kf-singer gru-kf "
                                                 "hsmm-filter hsmm)")
    tk.add_argument("--seeds", help="seeds of the learned methods, e.g. 0,1,2 (default: one run)")
    tk.add_argument("--folds", nargs="*", help="only the folds that hold out these users (default: every fold)")
    tk.add_argument("--out", help="study folder (default runs/DATE-PRESET, numbered if taken)")
    tk.add_argument("--resume", action="store_true", default=None,
                    help="continue the study in --out, skipping finished jobs")
    tk.add_argument("--cache-dir", help="model cache shared with other runs (default OUT/tasks/TASK/cache): a "
                                        "run's same-task fits are reused")
    tk.add_argument("--device", help="torch device of the methods that have one (default cpu)")
    tk.add_argument("--jobs", type=int, help="parallel jobs on this machine (default: its cores)")
    tk.add_argument("--config", help="a TOML file of `dvbench run` options (default: none)")
    tk.add_argument("--no-report", action="store_true", help="no tables and figures (dvbench report DIR later)")
    tv = tk.add_mutually_exclusive_group()
    tv.add_argument("-q", "--quiet", action="store_true", help="no progress report, no table")
    tv.add_argument("-v", "--verbose", action="store_true", help="the progress inside each job too")
    tk.set_defaults(func=_cmd_study_tasks)

    wn = sub.add_parser("windows", help="the evaluation windows, for models outside the registry")
    wsub = wn.add_subparsers(dest="windows_command", parser_class=_Parser)
    wn.set_defaults(func=_no_subcommand(wn))
    we = wsub.add_parser("export", help="write every LOUO fold's evaluation windows to a documented file",
                         description="Write the windows `dvbench run` scores (every LOUO fold, stride 1) to FILE "
                                     "(.csv or .parquet), a JSON sidecar beside it (protocol, dataset "
                                     "fingerprint, column meanings) and, with --inputs, FILE.inputs.csv: the "
                                     "rows a causal predictor may read. See docs/external.md.")
    we.add_argument("--out", required=True, help="the windows file, FILE.csv or FILE.parquet")
    we.add_argument("--dataset", help="synthetic (default), jigsaws:PATH or table:SPEC")
    we.add_argument("--preset", help=f"{' or '.join(registry.PRESETS)} (default quick): windows and horizons")
    we.add_argument("--t-obs", type=int, help="observed steps per window (default: the preset's, 20)")
    we.add_argument("--horizons", help="horizon steps, e.g. 1-20 (default: the preset's)")
    we.add_argument("--rate-hz", type=_positive_float, help="row rate the dataset is resampled to, in Hz "
                                                            "(default 10)")
    we.add_argument("--folds", nargs="*", help="only the folds that hold out these users, e.g. B,C "
                                               "(default: every fold)")
    we.add_argument("--seed", type=int, help="draws each fold's validation user as `dvbench run --seed` does "
                                             "(default 0)")
    we.add_argument("--inputs", action="store_true", help="also write the observed rows (kinematics, positions, "
                                                          "events; no labels) to FILE.inputs.csv / .parquet")
    we.add_argument("--config", help="a TOML file of `dvbench run` options (its [synthetic] table too) "
                                     "(default: none)")
    we.set_defaults(func=_cmd_windows_export)

    sc = sub.add_parser("score", help="score forecasts made outside the registry, beside a run's methods",
                        description="Check a submission (forecasts for the windows of `dvbench windows export`) "
                                    "and score it with the metrics, tables, CIs, paired tests and figures of "
                                    "`dvbench run`, beside the methods of a finished run, plus leakage checks "
                                    "(heuristics). See docs/external.md.")
    sc.add_argument("submission", help="the submission, .csv or .parquet, with its .json sidecar beside it")
    sc.add_argument("--windows", help="the export's sidecar (.json) the forecasts were made for (default: the "
                                      "protocol in the submission's sidecar, else the --against run's)")
    sc.add_argument("--against", help="a finished `dvbench run` folder whose methods go beside the submission "
                                      "(default: none, the submission alone)")
    sc.add_argument("--methods", nargs="*", help="only these methods of the --against run, e.g. hold kf-singer "
                                             "(default: all of them)")
    sc.add_argument("--dataset", help="the dataset spec (default: the export's, the sidecar's or the run's)")
    sc.add_argument("--name", help="the submission's name in the tables (default: the sidecar's method)")
    sc.add_argument("--oracle", action="store_true", help="declare it an oracle (it reads labels of observed rows)")
    sc.add_argument("--allow-missing", action="store_true", help="score the windows present when some are "
                                                                 "missing (stated in the summary)")
    sc.add_argument("--out", help="the new results folder (default runs/DATE-score-NAME)")
    sc.add_argument("-q", "--quiet", action="store_true", help="no summary on the terminal")
    sc.set_defaults(func=_cmd_score)

    pf = sub.add_parser("perf", help="speed benchmarks")
    pf.add_argument("target", help="what to time: " + (", ".join(PERF_TARGETS) or "none installed"))
    pf.add_argument("rest", nargs=argparse.REMAINDER, help="the target's own options: see `dvbench perf "
                                                           "TARGET --help`")
    pf.set_defaults(func=_cmd_perf)
    return p


def main(argv=None) -> int:
    """Run ``dvbench`` with ``argv`` (``sys.argv[1:]`` by default); returns the exit code."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        argv = ["run"]  # with no arguments: the quick preset on the synthetic dataset
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            raise UsageError(f"choose a command: {', '.join(_choices(parser))}; see `dvbench --help`")
        return args.func(args)
    except UsageError as e:
        print(f"dvbench: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
