"""``dvbench study tasks``: how the forecasters transfer to a surgical task they never saw.

For each task of a folder of task folders (``--dataset jigsaws:JIGSAWS``) and each
method, three fits per LOUO fold, all scored on the held-out user's trials of that
task:

- ``same``: the task's own training users (the benchmark's row);
- ``all``: those users' trials of every task (``NAME@all``, :mod:`benchmarks.pooling`);
- ``unseen``: the other tasks alone (``NAME@unseen``): no trial of the task scored,
  and the validation user's trials of the other tasks for every choice a method makes
  on its validation user.

The held-out user is left out of every task's training data. A state method gets its
``all`` and ``unseen`` rows only on a task whose labelled frames are mostly of
gestures the other tasks have (:data:`MIN_COVERAGE`; on JIGSAWS: Suturing and
Needle_Passing, not Knot_Tying), and ``hold``, which fits nothing, only its
``same`` row.

The study is a run of several tasks (:mod:`benchmarks.run.multitask`) with those method
names, so its folder has every task's results and the cross-task headline; it adds
``study.md`` / ``study.csv`` (:func:`study_records`) and
``figures/fig_tasks_study.{png,pdf}`` (:func:`fig_tasks_study`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from .. import registry
from ..config import ConfigError, RunConfig
from ..report.crosstask import cells_at, load_tasks, ratio_to_hold, records_csv
from ..run.multitask import TasksPlan, execute_tasks, plan_tasks
from ..results import atomic_write_text
from ..report.stats import AXIS_MEAN

MODES = ("same", "all", "unseen")
"""The training sets compared, in the table's order."""
DEFAULT_METHODS = ("hold", "kf-singer", "gru-kf", "hsmm-filter", "hsmm")
MIN_COVERAGE = 0.5
"""A state method is trained on other tasks only where they have the gestures of at least
this share of the target task's labelled frames."""
STUDY_S = (0.5, 1.0, 2.0)


def coverage(target, others) -> float:
    """The share of ``target``'s labelled frames whose gesture some trial of ``others`` has labelled.

    Parameters
    ----------
    target : TrialSet
    others : sequence of TrialSet

    Returns
    -------
    float
        In [0, 1]; 0 for a target with no labelled frame.
    """
    theirs = set()
    for ts in others:
        for t in ts:
            s = np.asarray(t.states)
            theirs |= {ts.state_names[k] for k in np.unique(s[s >= 0])}
    counts: dict = {}
    for t in target:
        s = np.asarray(t.states)
        for k, n in zip(*np.unique(s[s >= 0], return_counts=True)):
            counts[target.state_names[k]] = counts.get(target.state_names[k], 0) + int(n)
    total = sum(counts.values())
    return sum(n for g, n in counts.items() if g in theirs) / total if total else 0.0


def study_methods(methods, task: str, loaded: dict) -> list[str]:
    """The method names of one task of the study: ``NAME``, ``NAME@all``, ``NAME@unseen`` per method.

    Parameters
    ----------
    methods : sequence of str
        Registered method names (without ``@``).
    task : str
        The task scored.
    loaded : dict of str to TrialSet
        Every task of the folder.
    """
    others = [ts for t, ts in loaded.items() if t != task]
    transfers = coverage(loaded[task], others) >= MIN_COVERAGE
    out = []
    for m in methods:
        spec = registry.get(m)
        out.append(m)
        if m == "hold":
            continue
        if TRAJECTORY in spec.tasks or transfers:
            out += [f"{m}@all", f"{m}@unseen"]
    return out


def plan_study_tasks(config: RunConfig, progress: bool = True, verbose: bool = True) -> TasksPlan:
    """Check the study and decide its jobs; nothing is written.

    Parameters
    ----------
    config : RunConfig
        ``config.dataset`` a folder of task folders; ``config.methods`` the methods
        (default :data:`DEFAULT_METHODS`), none of them named with ``@``; ``hold``
        is added when missing, for the ratios.
    progress, verbose : bool
        As for :func:`benchmarks.run.suite.plan_run`.

    Raises
    ------
    ConfigError
        A dataset of one task, a method name with ``@``, or what
        :func:`benchmarks.run.multitask.plan_tasks` raises.
    """
    from dataclasses import replace

    from ..run.multitask import is_multitask

    if not is_multitask(config):
        raise ConfigError(f"study tasks needs a folder of task folders (--dataset jigsaws:PATH, PATH the "
                          f"release's JIGSAWS folder), not {config.dataset!r}")
    methods = list(config.methods or DEFAULT_METHODS)
    if "hold" not in methods:  # the ratios are to hold's MAE
        methods.insert(0, "hold")
    for m in methods:
        if "@" in m:
            raise ConfigError(f"study tasks makes the {', '.join(MODES)} rows itself; name {m.split('@')[0]!r} "
                              "without '@'")
        try:
            registry.get(m)
        except KeyError as e:
            raise ConfigError(str(e).strip("'\"")) from None
    every = [n for m in methods for n in (m, f"{m}@all", f"{m}@unseen")]
    cfg = replace(config, methods=every)
    return plan_tasks(cfg, progress=progress, verbose=verbose,
                      methods_of=lambda task, loaded: study_methods(methods, task, loaded))


def _split(name: str) -> tuple[str, str]:
    base, _, mode = name.partition("@")
    return base, mode or "same"


def study_records(per_task: dict) -> list[dict]:
    """One record per (task, method, mode, kind, horizon): the study's cells.

    Parameters
    ----------
    per_task : dict of str to tuple
        ``{task: (cells, manifest, methods)}`` of :func:`benchmarks.report.crosstask.load_tasks`.

    Returns
    -------
    list of dict
        Keys ``task, method, mode, kind, metric, horizon_s, mean, ci_low, ci_high,
        ratio_to_hold``: trajectory MAE (mean over x1..z2) and its per-user ratio to
        ``hold``; state accuracy; current-frame recognition accuracy (horizon 0).
        An ``unseen`` state row only on a task where the state-only methods got theirs
        (:func:`study_methods`): elsewhere the other tasks lack most of its gestures,
        and a trajectory method's state head trained there says nothing.
    """
    records = []
    for task, (cells, manifest, methods) in per_task.items():
        info = manifest.get("method_info", {})
        transfers = any(n.endswith("@unseen") and TRAJECTORY not in info.get(n, {}).get("tasks", [TRAJECTORY])
                        for n in methods)
        for kind, metric, seconds in ((TRAJECTORY, "mae", STUDY_S), (STATE, "accuracy", STUDY_S),
                                      (ESTIMATE, "accuracy", (0.0,))):
            for s in seconds:
                at = cells_at(cells, kind, metric, s, AXIS_MEAN if kind == TRAJECTORY else None)
                hold = at.get("hold") if kind == TRAJECTORY else None
                for name in methods:
                    c = at.get(name)
                    if c is None or c.get("oracle"):
                        continue
                    base, mode = _split(name)
                    if kind != TRAJECTORY and mode == "unseen" and not transfers:
                        continue
                    records.append({"task": task, "method": base, "mode": mode, "kind": kind, "metric": metric,
                                    "horizon_s": float(c["horizon_s"]), "mean": float(c["mean"]),
                                    "ci_low": float(c["ci_low"]), "ci_high": float(c["ci_high"]),
                                    "ratio_to_hold": ratio_to_hold(c, hold) if hold is not None else float("nan")})
    return records


def _text(r: dict | None) -> str:
    if r is None:
        return "–"
    if r["metric"] == "accuracy":
        return f"{100 * r['mean']:.1f}"
    ratio = f" ({r['ratio_to_hold']:.3f}×)" if math.isfinite(r["ratio_to_hold"]) and r["method"] != "hold" else ""
    return f"{r['mean']:.3f}{ratio}"


def study_markdown(records: list[dict]) -> str:
    """The study's tables: trajectories (MAE, ratio to hold), states (accuracy), recognition."""
    by = {(r["task"], r["method"], r["mode"], r["kind"], r["horizon_s"]): r for r in records}
    tasks = list(dict.fromkeys(r["task"] for r in records))
    lines = ["# Transfer across tasks", "",
             "Each row scored on the held-out user's trials of the task; trained on the task's own training users "
             "(same), on those users' trials of every task (all), or on the other tasks alone (unseen: no trial "
             "of the task scored). Mean over the task's users; trajectories in mm (mean over x1..z2) with the mean "
             "per-user ratio to `hold`, states and recognition in %.", ""]
    for kind, title, seconds in ((TRAJECTORY, "Trajectory MAE", STUDY_S), (STATE, "State accuracy", STUDY_S),
                                 (ESTIMATE, "Current-frame recognition", (0.0,))):
        rows = list(dict.fromkeys((r["task"], r["method"]) for r in records if r["kind"] == kind))
        if not rows:
            continue
        heads = [f"{mode} {s:g} s" if s else mode for s in seconds for mode in MODES]
        lines += [f"## {title}", "", "| task | method | " + " | ".join(heads) + " |",
                  "|---|---|" + "---|" * len(heads)]
        for t, m in sorted(rows, key=lambda k: tasks.index(k[0])):
            lines.append(f"| {t} | `{m}` | " + " | ".join(
                _text(by.get((t, m, mode, kind, s))) for s in seconds for mode in MODES) + " |")
        lines.append("")
    return "\n".join(lines)


def study_csv(records: list[dict]) -> str:
    """The study's records as CSV."""
    return records_csv(records, ["task", "method", "mode", "kind", "metric", "horizon_s", "mean", "ci_low",
                                 "ci_high", "ratio_to_hold"])


def fig_tasks_study(records: list[dict], seconds: float = 1.0):
    """Grouped bars: each trajectory method's ratio to ``hold`` at ``seconds``, per mode, one panel per task.

    Parameters
    ----------
    records : list of dict
        :func:`study_records`.
    seconds : float, default 1.0
        A horizon of the records.

    Returns
    -------
    Figure or None
        None without trajectory records.
    """
    from matplotlib.figure import Figure

    from ..report.figures.plotting import legend_below

    traj = [r for r in records if r["kind"] == TRAJECTORY and r["horizon_s"] == seconds and r["method"] != "hold"
            and math.isfinite(r["ratio_to_hold"])]
    tasks = list(dict.fromkeys(r["task"] for r in traj))
    if not tasks:
        return None
    fig = Figure(figsize=(4.0 * len(tasks), 3.6))
    axes = fig.subplots(1, len(tasks), sharey=True, squeeze=False)[0]
    colours = {"same": "#1f77b4", "all": "#2ca02c", "unseen": "#d62728"}
    width = 0.8 / len(MODES)
    handles = {}
    for ax, task in zip(axes, tasks):
        methods = list(dict.fromkeys(r["method"] for r in traj if r["task"] == task))
        at = {(r["method"], r["mode"]): r["ratio_to_hold"] for r in traj if r["task"] == task}
        for j, mode in enumerate(MODES):
            x = [i + (j - 1) * width for i, m in enumerate(methods) if (m, mode) in at]
            y = [at[(m, mode)] for m in methods if (m, mode) in at]
            if x:
                handles[mode] = ax.bar(x, y, width, color=colours[mode], label=mode)
        ax.axhline(1.0, color="0.4", lw=0.8)
        ax.set_xticks(range(len(methods)), methods, rotation=20, fontsize=8)
        ax.set_title(task, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    lo = min(r["ratio_to_hold"] for r in traj)
    hi = max(r["ratio_to_hold"] for r in traj)
    axes[0].set_ylim(max(0.0, lo - 0.05), hi + 0.05)
    axes[0].set_ylabel(f"MAE / hold's MAE at {seconds:g} s")
    legend_below(fig, list(handles.values()),
                 [{"same": "same task", "all": "all tasks", "unseen": "other tasks only (unseen)"}[m]
                  for m in handles], ncol=3)
    return fig


def write_study_report(out, seed: int | None = None) -> list[Path]:
    """The study's tables and figure (``study.md``, ``study.csv``, ``figures/fig_tasks_study.*``).

    The task folders' reports and the headline over them are
    :func:`benchmarks.report.crosstask.write_tasks_report`'s.

    Parameters
    ----------
    out : str or Path
        The study's folder.
    seed : int, optional
        Bootstrap seed (each task run's own by default).

    Returns
    -------
    list of Path
        The files written.
    """
    from ..report.figures.plotting import save

    out = Path(out)
    written = []
    records = study_records(load_tasks(out, seed))
    md = study_markdown(records)
    for name, text in (("study.md", md), ("study.csv", study_csv(records))):
        atomic_write_text(out / name, text)
        written.append(out / name)
    fig = fig_tasks_study(records)
    if fig is not None:
        written += save(fig, out, "fig_tasks_study")
    return written


def is_study(out) -> bool:
    """Whether the run of several tasks in ``out`` is a ``study tasks`` (some method named ``@unseen``)."""
    import json

    man = Path(out) / "manifest.json"
    try:
        return any(m.endswith("@unseen") for m in json.loads(man.read_text()).get("methods", []))
    except (OSError, ValueError):
        return False


def execute_study_tasks(plan: TasksPlan):
    """Run the study's jobs: each task's folder as a run (:func:`~benchmarks.run.execute_tasks`).

    Its tables are a separate step: :func:`~benchmarks.report.crosstask.write_tasks_report`,
    then :func:`write_study_report`.

    Returns
    -------
    RunResult
        The study's folder and manifest.
    """
    return execute_tasks(plan)
