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
import sys

from . import _commands as commands
from . import registry
from ._commands import PERF_TARGETS, UsageError  # noqa: F401  (PERF_TARGETS: the perf targets, documented here)

FIGURE_METHODS_HELP = ("the run's methods drawn in fig4, fig5, fig_per_user, fig6 and fig_trajectory_sample, "
                       "e.g. hold kf-singer gru (default: the best method of each family at 1 s, never an "
                       "oracle, plus hold in fig4 and prior and the oracles in fig5; every method in fig6 "
                       "and the sample)")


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


_FOLDS_HELP = "only the folds that hold out these users, e.g. B,C (default: every fold)"
_DEVICE_HELP = ("torch device of the methods that have one: cpu, cuda, cuda:N, mps; checked against this "
                "machine's before anything runs")
SHARED_OPTIONS = {
    "--dataset": dict(help="synthetic (default), jigsaws:PATH or table:SPEC"),
    "--preset": dict(help=f"{' or '.join(registry.PRESETS)} (default quick)"),
    "--methods": dict(nargs="*"),
    "--folds": dict(nargs="*", help=_FOLDS_HELP),
    "--seeds": dict(),
    "--out": dict(),
    "--resume": dict(action="store_true", default=None),
    "--device": dict(help=f"{_DEVICE_HELP} (default cpu)"),
    "--jobs": dict(type=int, help="parallel jobs on this machine (default: its cores)"),
    "--config": dict(help="a TOML file of `dvbench run` options (default: none)"),
    "--cache-dir": dict(),
    "--no-report": dict(action="store_true"),
}
"""The options several subcommands share: their kind, and the help where it is the same."""


def add_shared(parser: argparse.ArgumentParser, flag: str, help: str | None = None, **kwargs) -> None:
    """Add option ``flag`` of :data:`SHARED_OPTIONS` to ``parser``, with its own ``help`` if given.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    flag : str
        E.g. ``"--folds"``.
    help : str, optional
        The subcommand's own help text (default: the shared one).
    **kwargs
        Further ``add_argument`` keywords (``required=True``).
    """
    spec = {**SHARED_OPTIONS[flag], **kwargs}
    if help is not None:
        spec["help"] = help
    parser.add_argument(flag, **spec)


def add_verbosity(parser: argparse.ArgumentParser, quiet: str, verbose: str) -> None:
    """``-q/--quiet`` or ``-v/--verbose`` (not both), with the subcommand's help texts.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    quiet, verbose : str
        The help of each flag.
    """
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-q", "--quiet", action="store_true", help=quiet)
    group.add_argument("-v", "--verbose", action="store_true", help=verbose)


def build_parser() -> argparse.ArgumentParser:
    """The ``dvbench`` argument parser with its subcommands."""
    p = _Parser(prog="dvbench", description="Surgical motion and state prediction benchmark.")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    r = sub.add_parser("run", help="run the benchmark suite (default: the quick preset on synthetic data)",
                       description="Run methods x LOUO folds x horizons and write metrics.csv, manifest.json, "
                                   "tables, figures and summary.md. Options given here override --config, "
                                   "which overrides the preset.")
    add_shared(r, "--preset", help=f"{' or '.join(registry.PRESETS)} (default quick): dataset options, "
                                    "windows, horizons and the methods' hyperparameters")
    add_shared(r, "--dataset", help="synthetic (default), jigsaws:PATH or table:SPEC; PATH a task folder, or "
                                    "the folder of the task folders (each task its own benchmark), with the "
                                    "tasks to run after a colon: jigsaws:JIGSAWS:Knot_Tying,Needle_Passing")
    add_shared(r, "--methods", help="method names, e.g. hold kf-cv (default: every registered "
                                    "method the dataset has inputs for; see `dvbench methods`); "
                                    "NAME@all trains NAME on every task of the dataset, NAME@choose "
                                    "on its task or every task, chosen on the validation user, "
                                    "NAME@unseen on the other tasks only")
    r.add_argument("--train-tasks", help="the tasks every method trains on in a run of several tasks: same "
                                         "(default), all, choose (same or all, per fold on the validation user), "
                                         "unseen (the other tasks only) or task names, e.g. Suturing,Needle_Passing")
    r.add_argument("--horizons", help="horizon steps at 10 Hz, e.g. 1-20 (default) or 5,10,20")
    add_shared(r, "--folds", help="run only the folds that hold out these users, e.g. B,C "
                                  "(default: every fold)")
    add_shared(r, "--out", help="results folder (default runs/DATE-PRESET, numbered if taken)")
    add_shared(r, "--jobs", help="parallel fold x method jobs on this machine (joblib; default: the "
                                 "cores this process may use; the results do not depend on it)")
    r.add_argument("--executor", help="local (default) or dask://HOST:PORT to run the jobs on a Dask cluster")
    add_shared(r, "--device", help="torch device of the methods that have one: cpu, cuda, cuda:N, mps; checked "
                                   "against this machine's before anything runs, only parsed with a Dask "
                                   "--executor (default cpu)")
    r.add_argument("--seed", type=int, help="random_state of every method (with --seeds: of those run once), "
                                            "validation draws, bootstrap (default 0)")
    add_shared(r, "--seeds", help="run each learned method once per seed, e.g. 0,1,2 or 0-4: its random_state; "
                                  "metrics.csv gets a seed column, the tables mean ± std over seeds; --seed "
                                  "still draws the validation users and seeds the bootstrap (default: none, "
                                  "one run per method with --seed)")
    add_shared(r, "--resume", help="continue the run in --out, skipping finished jobs")
    add_shared(r, "--config", help="a TOML file with any of these options (and [method_params.NAME]) "
                                   "(default: none)")
    add_shared(r, "--cache-dir", help="trained-model cache (default OUT/cache); share it between runs")
    add_shared(r, "--no-report", help="skip the tables and figures (`dvbench report "
                                      "DIR` writes them later)")
    r.add_argument("--no-quoted", action="store_true", help="leave out the daVinciNet paper's quoted rows, which "
                                                             "the report shows beside a JIGSAWS Suturing run of "
                                                             "the paper's protocol")
    add_verbosity(r, "no progress report, no summary",
                  "the progress inside each job too (per epoch, per video frame), also when stderr is no "
                  "terminal (default: on a terminal a job bar and those bars; otherwise one line per "
                  "finished job)")
    r.add_argument("--figure-methods", nargs="*", help=FIGURE_METHODS_HELP)
    r.set_defaults(func=commands.cmd_run)

    rep = sub.add_parser("report", help="tables, figures and summary.md of a results folder")
    rep.add_argument("dir", help="a folder written by `dvbench run`")
    rep.add_argument("--seed", type=_seed, help="bootstrap seed (default: the run's seed)")
    rep.add_argument("--no-quoted", action="store_true", help="leave out the daVinciNet paper's quoted rows "
                                                               "(Tables II and III, summary, fig4, "
                                                               "tables/paper_comparison.md)")
    rep.add_argument("--figure-methods", nargs="*", help=FIGURE_METHODS_HELP)
    rep.set_defaults(func=commands.cmd_report)

    m = sub.add_parser("methods", help="list the registered methods")
    m.set_defaults(func=commands.cmd_methods)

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
    c.set_defaults(func=commands.cmd_data_check)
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
    s.set_defaults(func=commands.cmd_data_synth)

    st = sub.add_parser("study", help="studies beyond the suite's table")
    stsub = st.add_subparsers(dest="study_command", parser_class=_Parser)
    st.set_defaults(func=_no_subcommand(st))
    u = stsub.add_parser("users", help="learning curve: MAE vs number of training users, per LOUO fold",
                         description="For each LOUO fold (its validation user drawn as `dvbench run` draws it) "
                                     "and n = 1 .. all its training users, fit each method on the first n "
                                     "training users (a nested subset), select on the validation user, score "
                                     "the held-out user's mean MAE over x1..z2 at 0.5, 1 and 2 s. Writes "
                                     "users.csv, users.md and figures/users.png.")
    add_shared(u, "--dataset", help="synthetic (default), jigsaws:PATH or table:SPEC")
    add_shared(u, "--preset", help=f"{' or '.join(registry.PRESETS)} (default quick): dataset options, "
                                    "windows and the methods' hyperparameters")
    add_shared(u, "--methods", help="methods with trajectory forecasts (default: hold kf-singer gru)")
    add_shared(u, "--seeds", help="seeds of the learned methods, e.g. 0,1,2 or 0-4 (default 0); the others "
                                  "run once")
    add_shared(u, "--folds")
    u.add_argument("--max-users", type=int, help="largest number of training users (default: all of a fold's)")
    add_shared(u, "--out", help="study folder (default runs/DATE-users-PRESET, numbered if taken)")
    add_shared(u, "--resume", help="continue the study in --out, skipping finished jobs")
    add_shared(u, "--device", help="torch device of the methods that have one: cpu, cuda, cuda:N, mps; checked "
                                   "against this machine's before anything runs (default cpu)")
    add_shared(u, "--jobs", help="parallel jobs on this machine (joblib workers; default: its cores)")
    add_shared(u, "--config", help="a TOML file of `dvbench run` options ([synthetic], [method_params.NAME]); "
                                   "the horizons are fixed at 0.5, 1 and 2 s (default: none)")
    add_verbosity(u, "no progress report, no table",
                  "the progress inside each job too (per epoch) (default: a job bar on a terminal, "
                  "one line per finished job otherwise)")
    u.set_defaults(func=commands.cmd_study_users)

    tk = stsub.add_parser("tasks", help="transfer across tasks: each method trained on its own task, on every "
                                        "task, and on the other tasks only",
                          description="For each task of a folder of task folders and each LOUO fold, fit each "
                                      "method on the task's training users (same), on their trials of every "
                                      "task (all), and on the other tasks alone (unseen), and score the "
                                      "held-out user's trials of the task. Writes study.md, study.csv, "
                                      "figures/fig_tasks_study.png, and every task's results as `dvbench run` "
                                      "on the folder would.")
    add_shared(tk, "--dataset", required=True, help="jigsaws:PATH, PATH the folder of the task folders (the release's JIGSAWS "
                                                    "folder), optionally with tasks after a colon")
    add_shared(tk, "--preset", help=f"{' or '.join(registry.PRESETS)} (default quick)")
    add_shared(tk, "--methods", help="methods, without '@' (default: hold kf-singer gru-kf "
                                     "hsmm-filter hsmm)")
    add_shared(tk, "--seeds", help="seeds of the learned methods, e.g. 0,1,2 (default: one run)")
    add_shared(tk, "--folds", help="only the folds that hold out these users (default: every fold)")
    add_shared(tk, "--out", help="study folder (default runs/DATE-PRESET, numbered if taken)")
    add_shared(tk, "--resume", help="continue the study in --out, skipping finished jobs")
    add_shared(tk, "--cache-dir", help="model cache shared with other runs (default OUT/tasks/TASK/cache): a "
                                       "run's same-task fits are reused")
    add_shared(tk, "--device", help="torch device of the methods that have one (default cpu)")
    add_shared(tk, "--jobs", help="parallel jobs on this machine (default: its cores)")
    add_shared(tk, "--config", help="a TOML file of `dvbench run` options (default: none)")
    add_shared(tk, "--no-report", help="no tables and figures (dvbench report DIR later)")
    add_verbosity(tk, "no progress report, no table",
                  "the progress inside each job too")
    tk.set_defaults(func=commands.cmd_study_tasks)

    wn = sub.add_parser("windows", help="the evaluation windows, for models outside the registry")
    wsub = wn.add_subparsers(dest="windows_command", parser_class=_Parser)
    wn.set_defaults(func=_no_subcommand(wn))
    we = wsub.add_parser("export", help="write every LOUO fold's evaluation windows to a documented file",
                         description="Write the windows `dvbench run` scores (every LOUO fold, stride 1) to FILE "
                                     "(.csv or .parquet), a JSON sidecar beside it (protocol, dataset "
                                     "fingerprint, column meanings) and, with --inputs, FILE.inputs.csv: the "
                                     "rows a causal predictor may read. See docs/external.md.")
    add_shared(we, "--out", required=True, help="the windows file, FILE.csv or FILE.parquet")
    add_shared(we, "--dataset", help="synthetic (default), jigsaws:PATH or table:SPEC")
    add_shared(we, "--preset", help=f"{' or '.join(registry.PRESETS)} (default quick): windows and horizons")
    we.add_argument("--t-obs", type=int, help="observed steps per window (default: the preset's, 20)")
    we.add_argument("--horizons", help="horizon steps, e.g. 1-20 (default: the preset's)")
    we.add_argument("--rate-hz", type=_positive_float, help="row rate the dataset is resampled to, in Hz "
                                                            "(default 10)")
    add_shared(we, "--folds")
    we.add_argument("--seed", type=int, help="draws each fold's validation user as `dvbench run --seed` does "
                                             "(default 0)")
    we.add_argument("--inputs", action="store_true", help="also write the observed rows (kinematics, positions, "
                                                          "events; no labels) to FILE.inputs.csv / .parquet")
    add_shared(we, "--config", help="a TOML file of `dvbench run` options (its [synthetic] table too) "
                                    "(default: none)")
    we.set_defaults(func=commands.cmd_windows_export)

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
    add_shared(sc, "--methods", help="only these methods of the --against run, e.g. hold kf-singer "
                                     "(default: all of them)")
    add_shared(sc, "--dataset", help="the dataset spec (default: the export's, the sidecar's or the run's)")
    sc.add_argument("--name", help="the submission's name in the tables (default: the sidecar's method)")
    sc.add_argument("--oracle", action="store_true", help="declare it an oracle (it reads labels of observed rows)")
    sc.add_argument("--allow-missing", action="store_true", help="score the windows present when some are "
                                                                 "missing (stated in the summary)")
    add_shared(sc, "--out", help="the new results folder (default runs/DATE-score-NAME)")
    sc.add_argument("-q", "--quiet", action="store_true", help="no summary on the terminal")
    sc.set_defaults(func=commands.cmd_score)

    pf = sub.add_parser("perf", help="speed benchmarks")
    pf.add_argument("target", help="what to time: " + (", ".join(PERF_TARGETS) or "none installed"))
    pf.add_argument("rest", nargs=argparse.REMAINDER, help="the target's own options: see `dvbench perf "
                                                           "TARGET --help`")
    pf.set_defaults(func=commands.cmd_perf)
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
