"""The report of a run of several tasks: one headline table over the tasks, a paired test, a figure.

Each task folder of such a run (``OUT/tasks/<Task>/``) has its own report
(:func:`benchmarks.report.write.write_report`). Over them this module writes

- ``tables/tasks_headline.{md,csv}``: per task, ``hold``, the best tuned filter and
  the best learned model (trajectory MAE, mean over x1..z2, at 0.5 / 1 / 2 s), the
  best Markov model and the best learned model (state accuracy at the same
  horizons), and the best causal recogniser (current-frame accuracy and Edit),
  each with its 95 % bootstrap CI over the task's users;
- two paired tests over every user of every task (:func:`paired_tests`): the best
  learned trajectory row against the best filter (on the ratio to the user's
  ``hold``, so that tasks of different scales pair), and the best learned state
  forecaster against the best Markov model (accuracy);
- ``figures/fig_tasks_ratio.{png,pdf}``: each trajectory method's MAE as a ratio to
  ``hold`` against the horizon, one panel per task (:func:`fig_tasks_ratio`);
- ``summary.md``: the headline, the tests, the figure and a link to each task's summary.

"Best" is the table's best: the non-oracle member of the family with the best
mean at the horizon shown, as the bold cells of each task's tables. The paired
test pairs, per task, the rows the table names at 1 s.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from .cells import ReportError, load_cells
from .figures.selection import method_family
from ..results import TASKS_DIR, atomic_write_text
from .stats import AXIS_MEAN, wilcoxon_p
from .write import write_report

HEADLINE_S = (0.5, 1.0, 2.0)
"""The horizons (s) of the headline table."""
TEST_S = 1.0
"""The horizon (s) of the paired tests and of the rows they pair."""
LEARNED = ("gru", "davincinet")
"""The families of learned methods (:func:`benchmarks.report.figures.selection.method_family`)."""


def task_folders(out) -> list[str]:
    """The tasks of a run of several tasks, in the run's order (its manifest, else the folders' names).

    Raises
    ------
    ReportError
        ``out`` holds no run of several tasks.
    """
    out = Path(out)
    man = out / "manifest.json"
    if not (out / TASKS_DIR).is_dir():
        raise ReportError(f"{out} holds no run of several tasks (no {TASKS_DIR}/ folder)")
    names = []
    if man.is_file():
        try:
            names = list(json.loads(man.read_text()).get("dataset", {}).get("tasks", []))
        except ValueError as e:
            raise ReportError(f"cannot read {man}: {e}") from None
    names = names or sorted(p.name for p in (out / TASKS_DIR).iterdir() if p.is_dir())
    return [t for t in names if (out / TASKS_DIR / t / "metrics.csv").is_file()]


def is_tasks_run(out) -> bool:
    """Whether ``out`` is the folder of a run of several tasks."""
    return (Path(out) / TASKS_DIR).is_dir()


def _family(manifest: dict, method: str) -> str:
    return method_family(manifest, method)


def cells_at(cells: list[dict], task: str, metric: str, seconds: float, variable: str | None = None) -> dict:
    """``{method: cell}`` at each method's scored horizon closest to ``seconds`` (ties: the shorter).

    Parameters
    ----------
    cells : list of dict
        A run's cells (:func:`benchmarks.report.load_cells`).
    task, metric : str
        The forecast kind and metric of the cells to take.
    seconds : float
    variable : str, optional
        Only the cells of this variable (e.g. the mean over x, y, z).
    """
    out: dict = {}
    for c in cells:
        if c["task"] != task or c["metric"] != metric or (variable is not None and c["variable"] != variable):
            continue
        old = out.get(c["method"])
        key = (abs(float(c["horizon_s"]) - seconds), float(c["horizon_s"]))
        if old is None or key < (abs(float(old["horizon_s"]) - seconds), float(old["horizon_s"])):
            out[c["method"]] = c
    return out


def is_learned(manifest: dict, method: str) -> bool:
    """Whether a method learns: of a learned family, or trained once per seed (a Markov chain on
    Fusion-K's beliefs, ``semi-markov-fusion-k``, is; ``hsmm`` is not).

    Parameters
    ----------
    manifest : dict
        The task run's manifest (its ``method_info``).
    method : str

    Returns
    -------
    bool
    """
    return _family(manifest, method) in LEARNED or "seeds" in manifest.get("method_info", {}).get(method, {})


def _best(at: dict, manifest: dict, methods: list[str], families, higher: bool, learned=None) -> str | None:
    """The non-oracle method of ``families`` with the best mean in ``at`` (ties: table order).

    ``learned``: True keeps learned methods only (:func:`is_learned`; any family), False
    classical ones only (of ``families``), None any of ``families``.
    """
    best = None
    for m in methods:
        c = at.get(m)
        if c is None or c.get("oracle") or not math.isfinite(c["mean"]):
            continue
        if learned is True and not is_learned(manifest, m):
            continue
        if learned is not True and (_family(manifest, m) not in families
                                    or (learned is False and is_learned(manifest, m))):
            continue
        if best is None or (c["mean"] > at[best]["mean"] if higher else c["mean"] < at[best]["mean"]):
            best = m
    return best


ROLES = (
    # (role, kind, families or None for any, higher is better, learned: True / False / None for either)
    ("hold", TRAJECTORY, None, False, None),
    ("best filter", TRAJECTORY, ("kalman",), False, False),
    ("best learned", TRAJECTORY, LEARNED, False, True),
    ("best Markov", STATE, ("markov",), True, False),
    ("best learned state", STATE, LEARNED, True, True),
    ("best recogniser", ESTIMATE, None, True, None),
    ("least flicker", ESTIMATE, None, True, None),
)
"""The headline's rows: their kind of cell, the families they are chosen from, the direction,
and whether they learn (:func:`is_learned`: the Markov row is a classical model, fitted once;
a Markov chain on a learned recogniser counts as learned).
The recognisers' two rows: the best by frame accuracy, and the best by Edit score (the one
whose recognised sequence flickers least)."""


def _metric(kind: str, role: str = "") -> tuple[str, str | None]:
    if role == "least flicker":
        return "edit", None
    return ("mae", AXIS_MEAN) if kind == TRAJECTORY else ("accuracy", None)


def choose_rows(cells: list[dict], manifest: dict, methods: list[str]) -> dict:
    """``{role: method}`` of one task, each role of :data:`ROLES` that the run has, chosen at :data:`TEST_S`.

    ``hold`` is the method named ``hold``; the recognisers are the best non-oracle
    estimators of any family, by frame accuracy and by Edit.

    Parameters
    ----------
    cells : list of dict
        :func:`benchmarks.report.cells.load_cells` of the task's folder.
    manifest : dict
    methods : list of str
        In table order (ties go to the first).
    """
    out = {}
    for role, kind, families, higher, learned in ROLES:
        metric, variable = _metric(kind, role)
        at = cells_at(cells, kind, metric, TEST_S if kind != ESTIMATE else 0.0, variable)
        if role == "hold":
            if "hold" in at:
                out[role] = "hold"
            continue
        fams = families or {_family(manifest, m) for m in methods}
        best = _best(at, manifest, methods, fams, higher, learned)
        if best:
            out[role] = best
    return out


def headline_records(per_task: dict) -> list[dict]:
    """The headline's cells, one record per (task, role, horizon or metric).

    Parameters
    ----------
    per_task : dict of str to RunCells
        ``{task: RunCells}`` of :func:`benchmarks.report.cells.load_cells` (it unpacks as
        ``cells, manifest, methods``).

    Returns
    -------
    list of dict
        Keys ``task, role, method, kind, metric, horizon_s, mean, ci_low, ci_high,
        ratio_to_hold`` (the trajectory rows' mean over the users of their
        ratio to ``hold``, NaN elsewhere).
    """
    records = []
    for task, (cells, manifest, methods) in per_task.items():
        rows = choose_rows(cells, manifest, methods)
        hold = {s: cells_at(cells, TRAJECTORY, "mae", s, AXIS_MEAN).get("hold") for s in HEADLINE_S}
        for role, kind, *_ in ROLES:
            method = rows.get(role)
            if method is None:
                continue
            if kind == ESTIMATE:
                wanted = [("accuracy", 0.0), ("edit", 0.0), ("f1_50", 0.0)]
            else:
                wanted = [(_metric(kind)[0], s) for s in HEADLINE_S]
            for metric, s in wanted:
                c = cells_at(cells, kind, metric, s, AXIS_MEAN if kind == TRAJECTORY else None).get(method)
                if c is None:
                    continue
                ratio = ratio_to_hold(c, hold.get(s)) if kind == TRAJECTORY else float("nan")
                records.append({"task": task, "role": role, "method": method, "kind": kind, "metric": metric,
                                "horizon_s": float(c["horizon_s"]), "mean": float(c["mean"]),
                                "ci_low": float(c["ci_low"]), "ci_high": float(c["ci_high"]),
                                "ratio_to_hold": ratio})
    return records


def ratio_to_hold(cell: dict, hold: dict | None) -> float:
    """The mean over users of the cell's per-user ratio to ``hold`` (NaN without a common user).

    Parameters
    ----------
    cell, hold : dict
        Cells of one horizon and variable (their ``folds``: the value per held-out user);
        ``hold`` None gives NaN.
    """
    if hold is None:
        return float("nan")
    common = sorted(set(cell.get("folds") or {}) & set(hold.get("folds") or {}))
    if not common:
        return float("nan")
    return float(np.mean([cell["folds"][f] / hold["folds"][f] for f in common]))


def paired_tests(per_task: dict) -> list[dict]:
    """The learned-against-classical tests over every user of every task, at :data:`TEST_S`.

    Per task the rows :func:`choose_rows` names are paired user by user: the best
    learned trajectory row against the best filter on the ratio to that user's
    ``hold`` MAE, and the best learned state forecaster against the best Markov
    model on accuracy. A two-sided Wilcoxon signed-rank test
    (:func:`benchmarks.report.stats.wilcoxon_p`) over all the pairs.

    Returns
    -------
    list of dict
        Keys ``question, n, wins`` (users where the learned row is better),
        ``mean_a, mean_b`` (learned, classical), ``p`` and ``pairs`` (the
        (task, method a, method b) paired).
    """
    tests = []
    for question, a_role, b_role, kind in (("trajectory: best learned vs best filter (MAE / hold)",
                                            "best learned", "best filter", TRAJECTORY),
                                           ("state: best learned vs best Markov (accuracy)",
                                            "best learned state", "best Markov", STATE)):
        a, b, pairs = {}, {}, []
        for task, (cells, manifest, methods) in per_task.items():
            rows = choose_rows(cells, manifest, methods)
            if a_role not in rows or b_role not in rows:
                continue
            metric, variable = _metric(kind)
            at = cells_at(cells, kind, metric, TEST_S, variable)
            ca, cb = at[rows[a_role]], at[rows[b_role]]
            hold = at.get("hold") if kind == TRAJECTORY else None
            if kind == TRAJECTORY and hold is None:
                continue
            for f in sorted(set(ca["folds"]) & set(cb["folds"])):
                scale = hold["folds"].get(f) if hold else 1.0
                if not scale:
                    continue
                a[f"{task}:{f}"] = ca["folds"][f] / scale
                b[f"{task}:{f}"] = cb["folds"][f] / scale
            pairs.append((task, rows[a_role], rows[b_role]))
        if not a:
            continue
        diff = np.array([a[k] - b[k] for k in a])
        wins = int(np.sum(diff > 0 if kind != TRAJECTORY else diff < 0))
        tests.append({"question": question, "n": len(a), "wins": wins, "mean_a": float(np.mean(list(a.values()))),
                      "mean_b": float(np.mean(list(b.values()))), "p": wilcoxon_p(a, b), "pairs": pairs})
    return tests


def _cell_text(r: dict) -> str:
    # accuracy is a fraction in metrics.csv, Edit and F1 already in %
    scale, d = {"accuracy": (100.0, 1), "edit": (1.0, 1), "f1_50": (1.0, 1)}.get(r["metric"], (1.0, 3))
    text = f"{scale * r['mean']:.{d}f}"
    if math.isfinite(r["ci_low"]):
        text += f" [{scale * r['ci_low']:.{d}f}, {scale * r['ci_high']:.{d}f}]"
    if math.isfinite(r["ratio_to_hold"]) and r["role"] != "hold":
        text += f" ({r['ratio_to_hold']:.3f}×)"
    return text


def headline_markdown(records: list[dict], tests: list[dict]) -> str:
    """The headline table and the paired tests in Markdown.

    Parameters
    ----------
    records : list of dict
        :func:`headline_records`.
    tests : list of dict
        :func:`paired_tests`.
    """
    tasks = list(dict.fromkeys(r["task"] for r in records))
    by = {(r["task"], r["role"], r["metric"], r["horizon_s"]): r for r in records}
    lines = [f"## {len(tasks)} tasks: the headline", "",
             "Trajectory rows: MAE in mm (mean over x1..z2), mean over the task's users [95 % bootstrap CI], "
             "in brackets the mean over users of the ratio to `hold`. State rows: accuracy in %. The "
             "recognisers: current-frame accuracy, Edit and F1@50 in %, the best by accuracy and the best by "
             "Edit (the least flicker). Each row is the best non-oracle member of its family at "
             f"{TEST_S:g} s on that task (the bold row of the task's tables).", ""]
    for title, roles, cols in (("Trajectories", ("hold", "best filter", "best learned"),
                                [("mae", s) for s in HEADLINE_S]),
                               ("States", ("best Markov", "best learned state"),
                                [("accuracy", s) for s in HEADLINE_S]),
                               ("Recognition", ("best recogniser", "least flicker"),
                                [("accuracy", 0.0), ("edit", 0.0), ("f1_50", 0.0)])):
        present = [(t, role) for t in tasks for role in roles
                   if any((t, role, m, s) in by for m, s in cols)]
        if not present:
            continue
        names = {"edit": "Edit", "f1_50": "F1@50", "accuracy": "accuracy", "mae": "MAE"}
        heads = [f"{names[m]}{'' if s == 0.0 else f' {s:g} s'}" for m, s in cols]
        lines += [f"### {title}", "", "| task | row | method | " + " | ".join(heads) + " |",
                  "|---|---|---|" + "---|" * len(cols)]
        for t, role in present:
            method = next(r["method"] for (tt, rr, _, _), r in by.items() if tt == t and rr == role)
            cells = [by.get((t, role, m, s)) for m, s in cols]
            lines.append(f"| {t} | {role} | `{method}` | " + " | ".join(_cell_text(c) if c else "–" for c in cells)
                         + " |")
        lines.append("")
    if tests:
        lines += [f"### Learned against classical, paired over every user of every task ({TEST_S:g} s)", "",
                  "| question | pairs | learned better | mean learned | mean classical | Wilcoxon p |",
                  "|---|---|---|---|---|---|"]
        for t in tests:
            scale, d = (100.0, 1) if t["question"].startswith("state") else (1.0, 3)
            lines.append(f"| {t['question']} | {t['n']} | {t['wins']} of {t['n']} | {scale * t['mean_a']:.{d}f} | "
                         f"{scale * t['mean_b']:.{d}f} | {t['p']:.3g} |")
        lines += ["", "Paired: " + "; ".join(f"{task}: `{a}` vs `{b}`" for t in tests for task, a, b in t["pairs"])
                  + ".", ""]
    return "\n".join(lines)


def headline_csv(records: list[dict]) -> str:
    """The headline's records as CSV."""
    return records_csv(records, ["task", "role", "method", "kind", "metric", "horizon_s", "mean", "ci_low",
                                 "ci_high", "ratio_to_hold"])


def records_csv(records: list[dict], cols: list[str]) -> str:
    """Records as CSV with the columns ``cols``, floats to 6 significant digits.

    Parameters
    ----------
    records : list of dict
    cols : list of str

    Returns
    -------
    str
    """
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in records:
        w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in cols})
    return buf.getvalue()


def ratio_curves(per_task: dict) -> dict:
    """``{task: {method: (seconds, ratio)}}``: each non-oracle trajectory method's mean per-user MAE ratio to ``hold``.

    The mean over x1..z2 at every scored horizon; the ratio per user, then the mean
    over the task's users. Arrays of shape (n_horizons,).
    """
    out = {}
    for task, (cells, _, methods) in per_task.items():
        traj = [c for c in cells if c["task"] == TRAJECTORY and c["metric"] == "mae" and c["variable"] == AXIS_MEAN]
        hold = {c["horizon_step"]: c for c in traj if c["method"] == "hold"}
        curves = {}
        for m in methods:
            mine = sorted((c for c in traj if c["method"] == m and not c.get("oracle") and c["horizon_step"] in hold),
                          key=lambda c: c["horizon_step"])
            if mine and m != "hold":
                curves[m] = (np.array([float(c["horizon_s"]) for c in mine]),
                             np.array([ratio_to_hold(c, hold[c["horizon_step"]]) for c in mine]))
        out[task] = curves
    return out


def fig_tasks_ratio(per_task: dict):
    """The ratio to ``hold`` against the horizon, one panel per task; None without trajectories.

    Parameters
    ----------
    per_task : dict of str to RunCells
        ``{task: RunCells}`` (:func:`load_tasks`).
    """
    from matplotlib.figure import Figure

    from .figures.plotting import legend_below
    from .figures.selection import family_styles, legend_label

    curves = ratio_curves(per_task)
    tasks = [t for t, c in curves.items() if c]
    if not tasks:
        return None
    fig = Figure(figsize=(4.0 * len(tasks), 3.8))
    axes = fig.subplots(1, len(tasks), sharey=True, squeeze=False)[0]
    seen = {}
    for ax, task in zip(axes, tasks):
        _, manifest, methods = per_task[task]
        styles = family_styles(manifest, [m for m in methods if m in curves[task]])
        for m, (s, r) in curves[task].items():
            st = styles[m]
            (line,) = ax.plot(s, r, color=st["color"], linestyle=st["linestyle"], marker=st["marker"],
                              mfc=st["mfc"], markevery=max(1, len(s) // 5), lw=1.4, ms=4)
            seen.setdefault(legend_label(m, st), line)
        ax.axhline(1.0, color="0.4", lw=0.8)
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("horizon (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("MAE / hold's MAE (mean over users)")
    legend_below(fig, list(seen.values()), list(seen), ncol=4)
    return fig


def load_tasks(out, seed: int | None = None) -> dict:
    """``{task: RunCells}`` (:func:`benchmarks.report.cells.load_cells`) of each task folder of ``out``.

    Parameters
    ----------
    out : str or Path
        A run of several tasks.
    seed : int, optional
        Bootstrap seed (each task run's own by default).
    """
    return {t: load_cells(Path(out) / TASKS_DIR / t, seed) for t in task_folders(out)}


def write_tasks_report(out, seed: int | None = None, quoted: bool = True, each: bool = True,
                       figure_methods=None) -> list[Path]:
    """Write the cross-task headline, the figure and ``summary.md`` of a run of several tasks.

    Parameters
    ----------
    out : str or Path
        A folder written by ``dvbench run`` on a folder of task folders.
    seed : int, optional
        Bootstrap seed (each task run's seed by default).
    quoted : bool, default True
        As for :func:`benchmarks.report.write.write_report`, for each task's report.
    each : bool, default True
        Also (re)write each task folder's own report.
    figure_methods : list of str, optional
        The methods each task's figures draw (``--figure-methods``,
        :func:`benchmarks.report.write.write_report`); None: each one's default selection.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ReportError
        ``out`` holds no run of several tasks, or no task of it has results.
    """
    from .figures.plotting import save

    out = Path(out)
    tasks = task_folders(out)
    if not tasks:
        raise ReportError(f"{out} holds no task with results")
    written = []
    if each:
        for t in tasks:
            written += write_report(out / TASKS_DIR / t, seed=seed, quoted=quoted, figure_methods=figure_methods)
    per_task = load_tasks(out, seed)
    records = headline_records(per_task)
    tests = paired_tests(per_task)
    md = headline_markdown(records, tests)
    for name, text in (("tasks_headline.md", md), ("tasks_headline.csv", headline_csv(records))):
        atomic_write_text(out / "tables" / name, text)
        written.append(out / "tables" / name)
    fig = fig_tasks_ratio(per_task)
    figures = save(fig, out, "fig_tasks_ratio") if fig is not None else []
    written += figures
    links = "\n".join(f"- {t}: [tasks/{t}/summary.md]({TASKS_DIR}/{t}/summary.md)" for t in tasks)
    figure = "\n".join(f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in figures if p.suffix == ".png")
    summary = (f"# Results over {len(tasks)} tasks\n\nEach task is its own benchmark (leave one user out within "
               f"the task); its tables and figures are in its folder:\n\n{links}\n\n{md}\n"
               + (f"### The ratio to `hold`, per task\n\n{figure}\n" if figure else ""))
    atomic_write_text(out / "summary.md", summary)
    written.append(out / "summary.md")
    return written
