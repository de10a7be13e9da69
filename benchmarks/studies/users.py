"""``dvbench study users``: a learning curve over the number of training users.

It answers "with how much training data does a learned model beat a tuned filter?".
For each leave-one-user-out fold, with its validation user drawn exactly as the suite
draws it, and for n = 1 .. all training users of the fold, each method is fitted on the
first n training users in an order drawn per fold (so the subsets are nested: n = 2
holds n = 1's user), selects or early-stops on the fold's validation user (never the
held-out one), and is scored on the held-out user: the mean MAE over the target
variables x1..z2 at 0.5, 1 and 2 s, the ``mean x,y,z`` column of the suite's tables.
A learned method (:attr:`~benchmarks.registry.MethodSpec.per_seed`) runs once per
seed of ``--seeds``, the others once.

One job per (method, fold, seed, n), fitted and scored by the suite's own
:func:`benchmarks.run.jobs.run_job`; the driver writes each job's record atomically::

    OUT/study.json                                 options, folds, user orders, failures
    OUT/jobs/<method>/<fold>@n<n>[@seed<k>].json   one job: its users and MAE, or its error
    OUT/users.csv                                  method, fold, seed, n_users, horizon_s, mae
    OUT/users.md                                   mean ± sd over folds x seeds per method and n
    OUT/figures/users.png (and .pdf)               MAE vs n, one panel per horizon

``--resume`` skips the jobs whose record holds a result (failed ones run again), so
an interrupted study continues to the same ``users.csv``.
"""

from __future__ import annotations

import csv
import io
import json
from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from dvbase.data import Fold, TrialSet
from dvbase.forecast import TRAJECTORY

from .. import registry
from ..config import ConfigError, RunConfig
from ..report.figures.plotting import colours as palette, legend_below, save
from ..run.jobs import FoldData, Job, job_name, run_job
from ..results import atomic_write_text, check_resume, clean_partial, safe_name
from ..report.stats import AXIS_MEAN, seed_values
from ..run.progress import JobProgress
from ..run.suite import default_out, job_params, load_config_trials, louo_folds, resolve_methods

HORIZONS_S = (0.5, 1.0, 2.0)
"""Lead times scored (s); the steps follow from the dataset's rate."""
DEFAULT_METHODS = ("hold", "kf-singer", "gru")
DEFAULT_SEEDS = (0,)
CSV_COLUMNS = ("method", "fold", "seed", "n_users", "horizon_s", "mae")
_ORDER_STREAM = 1  # keeps the order draw apart from the validation draw of the same (seed, fold)


@dataclass(frozen=True)
class StudyJob:
    """One fit of the study: a method on the first ``n_users`` training users of a fold.

    Attributes
    ----------
    job : Job
        The suite's job (method, fold, factory, parameters, horizon steps, seed).
    n_users : int
    train_users : tuple of str
        The users it trains on: the first ``n_users`` of the fold's order.
    valid_user : str
        The fold's validation user (selection and early stopping).
    """

    job: Job
    n_users: int
    train_users: tuple
    valid_user: str

    @property
    def name(self) -> str:
        """``method/fold/nN`` (``method/fold/seedK/nN`` for a seeded job)."""
        return f"{job_name(self.job.method, self.job.fold, self.job.seed)}/n{self.n_users}"


@dataclass
class StudyPlan:
    """A checked study, decided before anything is written.

    Attributes
    ----------
    config : RunConfig
    trials : TrialSet
    methods : list of str
    seeds : list of int
    folds : list of Fold
    orders : dict of str to tuple of str
        Per held-out user, its fold's training users in the drawn order.
    steps : tuple of int
        Horizon steps of :data:`HORIZONS_S` at the dataset's rate.
    jobs : list of StudyJob
    out : Path
    key : dict
        What a resumed study must agree on.
    progress : bool
        The job report on stderr (:class:`benchmarks.run.progress.JobProgress`).
    """

    config: RunConfig
    trials: TrialSet
    methods: list
    seeds: list
    folds: list
    orders: dict
    steps: tuple
    jobs: list
    out: Path
    key: dict
    progress: bool = True


# --------------------------------------------------------------------------- planning
def horizon_steps(rate_hz: float) -> tuple:
    """The steps of :data:`HORIZONS_S` at ``rate_hz`` (5, 10, 20 at 10 Hz)."""
    return tuple(max(1, int(round(s * rate_hz))) for s in HORIZONS_S)


def training_order(fold: Fold, seed: int) -> tuple:
    """The fold's training users in the order the study adds them, drawn from ``(seed, fold)``.

    Parameters
    ----------
    fold : Fold
        With its validation user already taken out of ``train``.
    seed : int
        The seed that drew the fold's validation user.

    Returns
    -------
    tuple of str
        A permutation of ``fold.train.users()``; its first n are the n-user subset.
    """
    users = fold.train.users()
    rng = np.random.default_rng([int(seed), int(fold.index), _ORDER_STREAM])
    return tuple(users[i] for i in rng.permutation(len(users)))


def _check_methods(methods: list) -> None:
    """Every method is registered and forecasts trajectories (the study scores trajectory MAE)."""
    try:
        lacking = [m for m in methods if TRAJECTORY not in registry.get(m).tasks]
    except KeyError as e:
        raise ConfigError(e.args[0]) from None
    if lacking:
        allowed = [s.name for s in registry.all_specs() if TRAJECTORY in s.tasks]
        raise ConfigError(f"method(s) {lacking} make no trajectory forecasts, which the study scores; "
                          f"allowed: {', '.join(allowed)}")


def _folds(config: RunConfig, trials: TrialSet) -> list:
    """The suite's LOUO folds, each with a validation user (same draw as ``dvbench run``)."""
    return louo_folds(config, trials, validation=True)


def _method_jobs(name: str, config: RunConfig, seeds: list, folds: list, orders: dict,
                 n_max: int | None, dataset: str, verbose: bool = False) -> list:
    """The study jobs of one method: per seed (learned) or once, per fold, per n (``verbose``:
    the predictors' own bars, where jobs run in this process)."""
    spec = registry.get(name)
    per = seeds if spec.per_seed else [None]
    out = []
    for seed in per:
        # built as the suite builds it: preset, overrides, random_state from the seed
        params = job_params(spec, config, parallel=int(config.jobs) > 1, progress=verbose, seed=seed)
        for fold in folds:
            job = Job(name, fold.test_user, spec.factory, params, "", dataset, config.t_obs,
                      tuple(config.horizons), seed=seed)
            order = orders[fold.test_user]
            for n in range(1, min(len(order), n_max or len(order)) + 1):
                out.append(StudyJob(job, n, order[:n], fold.valid_user))
    return out


def _out_dir(config: RunConfig, key: dict) -> Path:
    """The results folder, checked: a new one, or (``--resume``) a study with the same key."""
    out = Path(config.out) if config.out else default_out(f"users-{config.preset}")
    if (out / "manifest.json").exists():
        raise ConfigError(f"{out} holds a `dvbench run`, not a study; choose another --out")
    if (out / "study.json").exists() or (out / "jobs").is_dir():
        check_resume(out, key, resume=config.resume, what="study", meta="study.json", field="key")
    return out


def plan_study(config: RunConfig, max_users: int | None = None, trials: TrialSet | None = None,
               progress: bool = True, verbose: bool = False) -> StudyPlan:
    """Check a study and decide its jobs; nothing is written.

    Parameters
    ----------
    config : RunConfig
        From :func:`benchmarks.config.resolve_config`. Used: dataset, preset, methods
        (default :data:`DEFAULT_METHODS`), seeds (default :data:`DEFAULT_SEEDS`), folds,
        seed (draws the validation users and the user orders), t_obs, device,
        synthetic, method_params, out, resume. The horizons are :data:`HORIZONS_S`.
    max_users : int, optional
        Largest n (all training users of a fold by default).
    trials : TrialSet, optional
        Use these trials instead of loading ``config.dataset``.
    progress : bool, default True
        The job report on stderr (a bar on a terminal, one line per finished job
        otherwise; :class:`benchmarks.run.progress.JobProgress`); False: nothing.
    verbose : bool, default False
        With ``progress``, also each fit's own bars (per epoch, per video frame), when
        jobs run in this process (``dvbench study users -v``).

    Raises
    ------
    ConfigError
        An unknown method, a method without trajectory forecasts or whose inputs the
        data lacks, a bad ``max_users`` or fold, a results folder that holds another
        run or (without ``resume``) a study.
    """
    methods = list(config.methods or DEFAULT_METHODS)
    _check_methods(methods)
    if max_users is not None and max_users < 1:
        raise ConfigError(f"bad --max-users {max_users}; allowed: a whole number >= 1")
    if trials is None:
        trials = load_config_trials(config)
    steps = horizon_steps(trials.rate_hz)
    # the predictors' own horizon (gru, daVinciNet) is the longest step, as in the suite
    config = replace(config, methods=methods, horizons=list(steps))
    methods = resolve_methods(config, trials)
    seeds = list(config.seeds if config.seeds is not None else DEFAULT_SEEDS)
    folds = _folds(config, trials)
    orders = {f.test_user: training_order(f, config.seed) for f in folds}
    jobs = [j for m in methods for j in _method_jobs(m, config, seeds, folds, orders, max_users, trials.name,
                                                     verbose=progress and verbose)]
    key = {"dataset_fingerprint": trials.fingerprint(), "preset": config.preset, "t_obs": config.t_obs,
           "rate_hz": float(config.rate_hz), "seed": config.seed, "steps": list(steps),
           "synthetic": config.synthetic, "method_params": config.method_params}
    key = json.loads(json.dumps(key, default=str))
    return StudyPlan(config, trials, methods, seeds, folds, orders, steps, jobs, _out_dir(config, key),
                     key, progress)


# --------------------------------------------------------------------------- running
def job_file(out: Path, sj: StudyJob) -> Path:
    """Where a study job's record goes: ``OUT/jobs/<method>/<fold>@n<n>[@seed<k>].json``.

    Parameters
    ----------
    out : Path
        The study folder.
    sj : StudyJob
    """
    stem = f"{safe_name(sj.job.fold)}@n{sj.n_users}"  # '@' is in no safe_name: no clash
    if sj.job.seed is not None:
        stem += f"@seed{int(sj.job.seed)}"
    return out / "jobs" / safe_name(sj.job.method) / f"{stem}.json"


def read_record(path: Path) -> dict | None:
    """A job record, or None when it is missing or unreadable (the job runs again)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _done(out: Path, sj: StudyJob) -> bool:
    rec = read_record(job_file(out, sj))
    return rec is not None and rec.get("error") is None


def xyz_mae(rows: list, method: str, steps) -> list:
    """The mean MAE over x1..z2 of one job's metric rows at each step, as the suite's tables compute it.

    Parameters
    ----------
    rows : list of dict
        The rows of :func:`benchmarks.run.jobs.score_forecasts` (one job: one fold, one seed).
    method : str
    steps : sequence of int

    Returns
    -------
    list of dict
        ``horizon_step``, ``horizon_s``, ``mae`` (mm) for each step that has a value.
    """
    cells = seed_values([r for r in rows if r["task"] == TRAJECTORY and r["metric"] == "mae"])
    secs = {r["horizon_step"]: r["horizon_s"] for r in rows if r["task"] == TRAJECTORY}
    out = []
    for s in steps:
        values = list(cells.get((method, TRAJECTORY, s, AXIS_MEAN, "mae"), {}).values())
        if values:
            out.append({"horizon_step": int(s), "horizon_s": float(secs[s]), "mae": float(values[0])})
    return out


def run_study_job(sj: StudyJob, fold: Fold, steps) -> dict:
    """Fit one study job on its users, score the held-out user; never raises.

    Parameters
    ----------
    sj : StudyJob
    fold : Fold
        The job's fold.
    steps : sequence of int
        Steps scored.

    Returns
    -------
    dict
        The job's record: method, fold, seed, n_users, train_users, valid_user, and
        ``mae`` (see :func:`xyz_mae`) and ``info`` (timings), or ``error`` (the traceback).
    """
    data = FoldData(fold.train.select(users=list(sj.train_users)), fold.valid, fold.test)
    res = run_job(sj.job, data, cache_dir=None)
    rec = {"method": sj.job.method, "fold": sj.job.fold, "seed": sj.job.seed, "n_users": sj.n_users,
           "train_users": list(sj.train_users), "valid_user": sj.valid_user}
    if not res.ok:
        return {**rec, "error": res.error, "info": res.info}
    return {**rec, "mae": xyz_mae(res.rows, sj.job.method, steps), "info": res.info}


def _study_json(plan: StudyPlan, status: str, failed: dict) -> str:
    folds = {f.test_user: {"valid_user": f.valid_user, "train_order": list(plan.orders[f.test_user])}
             for f in plan.folds}
    return json.dumps({"status": status, "key": plan.key, "config": plan.config.to_dict(),
                       "methods": plan.methods, "seeds": plan.seeds,
                       "seeded": [m for m in plan.methods if registry.get(m).per_seed],
                       "horizons_s": list(HORIZONS_S), "folds": folds, "jobs_total": len(plan.jobs),
                       "failed": failed}, indent=2, default=str) + "\n"


def _paired(sj, fold, steps) -> tuple:
    return sj, run_study_job(sj, fold, steps)


def _run_jobs(pending: list, folds: dict, steps, n_jobs: int, on_start=None):
    """``(job, record)`` of every pending job: in this process, or in ``n_jobs`` joblib workers
    (records in completion order, each written by the driver as it arrives). ``on_start(sj)``
    is called before each job that runs in this process."""
    if n_jobs <= 1 or len(pending) <= 1:
        for sj in pending:
            if on_start is not None:
                on_start(sj)
            yield _paired(sj, folds[sj.job.fold], steps)
        return
    from joblib import Parallel, delayed

    yield from Parallel(n_jobs=n_jobs, return_as="generator_unordered")(
        delayed(_paired)(sj, folds[sj.job.fold], steps) for sj in pending)


def execute_study(plan: StudyPlan) -> tuple:
    """Run the plan's unfinished jobs, then write ``users.csv``, ``users.md`` and the figure.

    Returns
    -------
    Path
        The study folder.
    dict
        ``{job name: traceback}`` of the jobs that raised in this execution.
    """
    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    clean_partial(out)
    failed: dict = {}
    atomic_write_text(out / "study.json", _study_json(plan, "running", failed))
    folds = {f.test_user: f for f in plan.folds}
    pending = [sj for sj in plan.jobs if not _done(out, sj)]
    progress = JobProgress(len(plan.jobs), len(plan.jobs) - len(pending), enabled=plan.progress)
    try:
        for sj, rec in _run_jobs(pending, folds, plan.steps, int(plan.config.jobs),
                                 on_start=lambda sj: progress.start(sj.name)):
            atomic_write_text(job_file(out, sj), json.dumps(rec, indent=1, default=str) + "\n")
            if rec.get("error") is not None:
                failed[sj.name] = rec["error"]
            progress.finish(sj.name, rec.get("error") is None, (rec.get("info") or {}).get("total_s"),
                            rec.get("error"))
    finally:
        progress.close()
    write_outputs(plan, collect_rows(plan))
    atomic_write_text(out / "study.json", _study_json(plan, "failed" if failed else "complete", failed))
    return out, failed


# --------------------------------------------------------------------------- outputs
def collect_rows(plan: StudyPlan) -> list:
    """The rows of ``users.csv``: every finished job of the plan, one row per horizon, sorted.

    Parameters
    ----------
    plan : StudyPlan

    Returns
    -------
    list of dict
        Keys :data:`CSV_COLUMNS`; ``seed`` is None for a method run once.
    """
    rank = {m: i for i, m in enumerate(plan.methods)}
    rows = []
    for sj in plan.jobs:
        rec = read_record(job_file(plan.out, sj))
        if rec is None or rec.get("error") is not None:
            continue
        rows += [{"method": rec["method"], "fold": rec["fold"], "seed": rec["seed"], "n_users": rec["n_users"],
                  "horizon_s": v["horizon_s"], "mae": v["mae"]} for v in rec["mae"]]
    return sorted(rows, key=lambda r: (rank[r["method"]], r["fold"], -1 if r["seed"] is None else r["seed"],
                                       r["n_users"], r["horizon_s"]))


def users_csv_text(rows: list) -> str:
    """Rows as CSV text with :data:`CSV_COLUMNS`; floats as ``repr`` (exact), no seed as empty."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([r["method"], r["fold"], "" if r["seed"] is None else int(r["seed"]), int(r["n_users"]),
                    repr(float(r["horizon_s"])), repr(float(r["mae"]))])
    return buf.getvalue()


def curves(rows: list) -> dict:
    """Mean, sd and count over folds x seeds of each (method, n_users, horizon).

    Parameters
    ----------
    rows : list of dict
        :func:`collect_rows`.

    Returns
    -------
    dict
        ``{method: {horizon_s: (n, mean, sd, count)}}`` with arrays of shape (m,) over the
        m values of n_users, sorted; ``sd`` (ddof = 1) is NaN where count < 2.
    """
    cells = defaultdict(list)
    for r in rows:
        cells[(r["method"], r["horizon_s"], r["n_users"])].append(r["mae"])
    out: dict = defaultdict(dict)
    for (m, h) in sorted({k[:2] for k in cells}):
        ns = sorted(k[2] for k in cells if k[:2] == (m, h))
        vals = [np.asarray(cells[(m, h, n)], dtype=np.float64) for n in ns]
        out[m][h] = (np.array(ns), np.array([v.mean() for v in vals]),
                     np.array([v.std(ddof=1) if len(v) > 1 else np.nan for v in vals]),
                     np.array([len(v) for v in vals]))
    return dict(out)


def _horizons(plan: StudyPlan, rows: list) -> list:
    """The lead times (s) of the columns and panels: those of the rows, else the plan's steps."""
    return sorted({r["horizon_s"] for r in rows}) or [s / plan.trials.rate_hz for s in plan.steps]


def _label(plan: StudyPlan, method: str) -> str:
    """``gru (3 seeds)`` for a learned method, the name for one run once (as the report labels them)."""
    if not registry.get(method).per_seed:
        return method
    k = len(plan.seeds)
    return f"{method} ({k} seed{'' if k == 1 else 's'})"


def users_markdown(plan: StudyPlan, rows: list) -> str:
    """``users.md``: one row per method and n_users, MAE at 0.5 / 1 / 2 s as mean ± sd.

    Parameters
    ----------
    plan : StudyPlan
    rows : list of dict
        :func:`collect_rows`.
    """
    c = curves(rows)
    hs = _horizons(plan, rows)
    head = "| method | training users | " + " | ".join(f"MAE {h:g} s (mm)" for h in hs) + " | folds × seeds |"
    lines = [f"# Learning curve: MAE vs number of training users ({plan.trials.name})", "",
             f"Mean MAE over x1..z2 on the held-out user, mean ± sd over LOUO folds × seeds "
             f"(folds {', '.join(f.test_user for f in plan.folds)}; seeds {', '.join(map(str, plan.seeds))} "
             f"for the learned methods, the others run once); preset `{plan.config.preset}`. "
             "Each fold trains on its first n training users and selects on its validation user.", "",
             head, "|---|---|" + "---|" * (len(hs) + 1)]
    for m in plan.methods:
        if m not in c:
            continue
        ns = sorted({int(n) for h in hs if h in c[m] for n in c[m][h][0]})
        for n in ns:
            cells, count = [], 0
            for h in hs:
                at = c[m].get(h)
                i = np.flatnonzero(at[0] == n) if at is not None else []
                if len(i) == 0:
                    cells.append("–")
                    continue
                mean, sd, k = at[1][i[0]], at[2][i[0]], int(at[3][i[0]])
                cells.append(f"{mean:.2f} ± {sd:.2f}" if np.isfinite(sd) else f"{mean:.2f}")
                count = max(count, k)
            lines.append(f"| {_label(plan, m)} | {n} | " + " | ".join(cells) + f" | {count} |")
    return "\n".join(lines) + "\n"


def fig_users(plan: StudyPlan, rows: list) -> Figure | None:
    """Three panels (0.5, 1, 2 s): MAE against training users, a line and a ±sd band per method.

    Learned methods are solid with circles, classical ones dashed with squares, in the
    same panels. None when there are no rows.

    Parameters
    ----------
    plan : StudyPlan
    rows : list of dict
        :func:`collect_rows`.
    """
    c = curves(rows)
    if not c:
        return None
    hs = _horizons(plan, rows)
    methods = [m for m in plan.methods if m in c]
    colours = dict(zip(methods, palette(len(methods))))
    fig = Figure(figsize=(11, 4.2))
    axes = fig.subplots(1, len(hs))
    for ax, h in zip(axes, hs):
        for m in methods:
            if h not in c[m]:
                continue
            n, mean, sd, _ = c[m][h]
            learned = registry.get(m).per_seed
            kind = "learned" if learned else "classical"
            ax.plot(n, mean, color=colours[m], lw=1.6, linestyle="-" if learned else "--",
                    marker="o" if learned else "s", ms=4, label=f"{_label(plan, m)}, {kind}")
            ok = np.isfinite(sd)
            if ok.any():
                ax.fill_between(n[ok], (mean - sd)[ok], (mean + sd)[ok], color=colours[m], alpha=0.15, lw=0)
        ax.set_title(f"{h:g} s ahead", fontsize=10)
        ax.set_xlabel("training users (n)")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("MAE, mean over x1..z2 (mm)")
    fig.suptitle(f"Learning curve ({plan.trials.name}): held-out MAE vs training users, "
                 "mean over LOUO folds × seeds, band: ± sd", fontsize=10)
    legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=4)
    return fig


def write_outputs(plan: StudyPlan, rows: list) -> list:
    """Write ``users.csv``, ``users.md`` and ``figures/users.png`` (and ``.pdf``) of the rows.

    Parameters
    ----------
    plan : StudyPlan
    rows : list of dict
        :func:`collect_rows`.

    Returns
    -------
    list of Path
        The files written.
    """
    out = plan.out
    atomic_write_text(out / "users.csv", users_csv_text(rows))
    atomic_write_text(out / "users.md", users_markdown(plan, rows))
    paths = [out / "users.csv", out / "users.md"]
    fig = fig_users(plan, rows)
    if fig is not None:
        paths += save(fig, out, "users")
    return paths

