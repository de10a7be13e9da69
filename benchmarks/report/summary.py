"""``summary.md``: what ran, the headline tables, the figures and the glossary."""

from __future__ import annotations

import math
from pathlib import Path

from . import paper
from .formatting import count_or_unknown, count_text, md_cell, method_label, var_md
from .glossary import glossary
from .notes import cell_legend, marks_note
from .quoted import axis_mean, md_rule, quoted_number, row_precision
from .stats import AXIS_MEAN


def _hold_mean(t2: dict, metric: str = "mae") -> float | None:
    c = t2["cells"].get(("hold", AXIS_MEAN, metric))
    return c["mean"] if c and math.isfinite(c["mean"]) and c["mean"] > 0 else None


HOLD_NOTE = "× hold: the row's mean x,y,z {metric} over this run's `hold`."
CROSS_COPY_NOTE = (f"(cross-copy): a quoted row's mean x,y,z is the mean of its six printed cells, on the paper's "
                   f"copy ({paper.PAPER_COPY}), over this run's `hold` on this copy; the paper reports no hold.")
_HEADLINE_LABELS = {"mae": "MAE", "rmse": "RMSE"}


def _headline(t2: dict, manifest: dict, metric: str = "mae") -> list[str]:
    """A headline table of the summary: ``metric`` (MAE or RMSE) per column at 1 s, its ratio to hold, notes."""
    cols = t2["columns"]
    hold = _hold_mean(t2, metric) if AXIS_MEAN in cols else None
    ratio = ["× hold"] if hold else []
    name = _HEADLINE_LABELS[metric]
    lines = [f"### Trajectory {name} (mm) at {t2['seconds']:g} s", "",
             "| method | " + " | ".join([var_md(v) for v in cols] + ratio) + " |",
             "|---|" + "---|" * (len(cols) + len(ratio))]
    for m in t2["methods"]:
        mean = t2["cells"].get((m, AXIS_MEAN, metric))
        extra = [f"{mean['mean'] / hold:.3f}" if mean else "–"] if hold else []
        lines.append(f"| {method_label(manifest, m)} | "
                     + " | ".join([md_cell(t2["cells"].get((m, v, metric))) for v in cols] + extra) + " |")
    if t2.get("quoted"):
        lines.append(md_rule(len(cols) + len(ratio) + 1))
        for m, values in t2["quoted"].items():
            mean = axis_mean(values, metric, cols)
            digits = row_precision(values, metric)
            row = [quoted_number(mean if v == AXIS_MEAN else values.get((v, metric)), metric, digits) for v in cols]
            extra = [f"{mean / hold:.3f} (cross-copy)" if mean is not None else "–"] if hold else []
            lines.append(f"| {m} | " + " | ".join(row + extra) + " |")
    lines += ["", marks_note(manifest, short=True)]
    if hold:
        lines += ["", HOLD_NOTE.format(metric=name) + (" " + CROSS_COPY_NOTE if t2.get("quoted") else "")]
    lines += [x for note in t2.get("notes", ()) for x in ("", note)]
    return lines + [""]


def _seeds_lines(manifest: dict) -> list[str]:
    seeds = manifest.get("seeds")
    if seeds is None:
        return []
    info = manifest.get("method_info", {})
    seeded = [m for m in manifest.get("methods", []) if info.get(m, {}).get("seeds")]
    once = [m for m in manifest.get("methods", []) if m not in seeded]
    text = (f"- {count_text(len(seeds), 'seed')} ({', '.join(str(s) for s in seeds)}): "
            + (", ".join(f"`{m}`" for m in seeded) + " trained once per seed (its random_state)"
               if seeded else "no method here is trained per seed"))
    if once:
        text += f"; {', '.join(f'`{m}`' for m in once)} once, with seed {manifest.get('seed')}"
    return [text]


def _horizons(hs: list[int], rate: float) -> str:
    if not hs:
        return "horizons ?"
    if min(hs) == max(hs):
        return f"horizon {count_text(min(hs), 'step')} ({min(hs) / rate:g} s)"
    return f"horizons {min(hs)}-{max(hs)} steps ({min(hs) / rate:g}-{max(hs) / rate:g} s)"


def summary_markdown(manifest: dict, t2: dict | None, t3: dict | None, figures: list[Path],
                     out: Path, t2b: dict | None = None, cells: list[dict] = ()) -> str:
    """The page a person reads first: what ran, the headline tables, the figures, a glossary.

    Parameters
    ----------
    manifest : dict
    t2, t3 : dict or None
        :func:`~benchmarks.report.tables.table2` and :func:`~benchmarks.report.tables.table3`.
    figures : list of Path
        The figure files written.
    out : Path
        The results folder (links are relative to it).
    t2b : dict, optional
        :func:`~benchmarks.report.tables.table2b`, shown after the trajectory tables.
    cells : list of dict, optional
        The run's cells: the glossary also names the metrics of ``per_horizon.csv``
        that they hold.
    """
    cfg = manifest.get("config", {})
    ds = manifest.get("dataset", {})
    hs = cfg.get("horizons", [])
    rate = ds.get("rate_hz") or cfg.get("rate_hz") or 10.0
    users = ds.get("users", {})
    timing = manifest.get("timings_s", {})
    failed = manifest.get("failed", {})
    lines = [f"# dvbench run: {ds.get('name', '')}", "",
             f"- status **{manifest.get('status', '?')}**: {manifest.get('jobs_done', '?')} of "
             f"{count_or_unknown(manifest.get('jobs_total', '?'), 'job')} done, {len(failed)} failed in the last "
             "execution "
             f"({timing.get('this_execution', 0):.1f} s, executor {manifest.get('executor', 'local')})",
             f"- dataset `{cfg.get('dataset')}` (fingerprint `{str(ds.get('fingerprint', ''))[:12]}`): "
             f"{count_or_unknown(ds.get('n_trials', '?'), 'trial')} of {count_text(len(users), 'user')}, "
             f"{count_or_unknown(ds.get('frames', '?'), 'row')} at {rate:g} Hz",
             f"- preset `{cfg.get('preset')}`, seed {cfg.get('seed')}, T_obs {cfg.get('t_obs')}, "
             + _horizons(hs, rate),
             *_seeds_lines(manifest),
             f"- LOUO folds (held-out users): {', '.join(manifest.get('folds', []))}"
             + ("; a validation user is drawn from each fold's training users" if cfg.get("validation") else ""),
             f"- git commit `{str(manifest.get('git_commit') or '?')[:10]}`"
             + (" (with uncommitted changes)" if manifest.get("git_dirty") else ""), ""]
    lines += ["## Methods", ""]
    for m in manifest.get("methods", []):
        info = manifest.get("method_info", {}).get(m, {})
        lines.append(f"- `{m}` ({'+'.join(info.get('tasks', []))}): {info.get('description', '')}")
    lines += ["", "## Headline results", "", cell_legend(manifest) + " " + marks_note(manifest), ""]
    if t2:
        lines += _headline(t2, manifest, "mae") + _headline(t2, manifest, "rmse")
    if t2b:
        lines += [f"### Probabilistic scores at {t2b['seconds']:g} s (Table IIb)", "", t2b["body"].strip(), ""]
    if t3:
        lines += ["### State prediction (accuracy and macro-F1 in %)", "", t3["body"].strip(), "",
                  marks_note(manifest, short=True), ""]
    lines += ["Full tables: " + ", ".join(f"[{p.name}](tables/{p.name})" for p in
                                         sorted((out / "tables").glob("*")) if p.suffix in (".md", ".tex", ".csv")),
              ""]
    if figures:
        lines += ["## Figures", ""]
        for p in figures:
            if p.suffix == ".png":
                rel = p.relative_to(out).as_posix()
                lines += [f"![{p.stem}]({rel})", f"[{p.stem} (PDF)]({rel[:-4]}.pdf)", ""]
    if failed:
        lines += ["## Failed jobs", "", "Tracebacks are in `manifest.json` (`failed`) and `run.log`.", ""]
        lines += [f"- `{k}`: {v.strip().splitlines()[-1] if v else ''}" for k, v in failed.items()] + [""]
    lines += glossary("\n".join(lines), {c["metric"] for c in cells}, manifest)
    return "\n".join(lines)
