"""``dvbench score SUBMISSION``: forecasts made outside the registry, scored as a run's are.

The submission (:mod:`benchmarks.external.submission`) is checked against the windows of its
protocol, rebuilt from the dataset (:func:`benchmarks.external.windows.fold_windows`),
scored fold by fold with :func:`benchmarks.run.jobs.score_forecasts`, so its rows are the
rows a run writes, and put beside the methods of a finished run (``--against DIR``)
in a new results folder::

    OUT/metrics.csv                    the --against run's rows of the methods kept, and the submission's
    OUT/manifest.json                  that run's manifest, the submission added (method_info, "submission")
    OUT/jobs/<name>/<fold>.csv         the submission's rows per fold
    OUT/samples/<method>/<fold>.npz    the submission's sample predictions, the others' copied
    OUT/leakage.md                     the leakage checks (:mod:`benchmarks.external.leakage`)
    OUT/summary.md, tables/, figures/  :func:`benchmarks.report.write_report`, with the submission's
                                       section (how much was scored, the checks) at the end of summary.md

The protocol comes from ``--windows EXPORT.json``, else the submission's sidecar, else
the ``--against`` run's configuration; whichever it is, the folds and windows are made
again from the data and must agree with it, and the dataset's fingerprint must be the
export's, the submission's and the run's. Nothing is written before the submission has
passed every check.
"""

from __future__ import annotations

import io
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..config import ConfigError, parse_horizons
from ..report import ReportError, load_run, write_report
from ..results import (atomic_write_bytes, atomic_write_text, job_paths, metrics_csv_text, safe_name, sort_key,
                       write_manifest)
from ..run.jobs import prediction_sample, score_forecasts
from .leakage import diagnose, diagnostics_markdown, window_measures
from .submission import SubmissionError, read_meta, read_submission  # noqa: F401  (SubmissionError re-exported)
from .windows import export_protocol, fold_windows, load_trials, read_export


@dataclass
class ScoreContext:
    """What a submission is scored against, resolved and checked before it is read.

    Attributes
    ----------
    protocol : dict
        Made again from the data (:func:`~benchmarks.external.windows.export_protocol`).
    protocol_source : str
        Where its settings came from.
    spec : str
        The dataset spec.
    trials : TrialSet
    folds : list of (str, Windows)
    against : Path or None
    against_rows : list of dict
        The rows of the methods kept.
    against_manifest : dict or None
    methods : list of str
        The --against methods kept, in the run's order.
    """

    protocol: dict
    protocol_source: str
    spec: str
    trials: object
    folds: list
    against: Path | None = None
    against_rows: list = field(default_factory=list)
    against_manifest: dict | None = None
    methods: list = field(default_factory=list)


def _settings(export: dict | None, meta: dict, manifest: dict | None) -> tuple[dict, str]:
    """``t_obs, horizons, rate_hz, validation, seed, folds`` and where they came from."""
    if export is not None:
        p, src = export["protocol"], "the window export"
    elif meta.get("protocol"):
        p, src = meta["protocol"], "the submission's sidecar"
    elif manifest is not None:
        c = manifest.get("config", {})
        p = {"t_obs": c.get("t_obs"), "horizons": c.get("horizons"), "rate_hz": c.get("rate_hz"),
             "validation": c.get("validation", True), "seed": c.get("seed", 0),
             "folds": [{"fold": f} for f in manifest.get("folds", [])]}
        src = "the --against run's configuration"
    else:
        raise ConfigError("no protocol to score against: give --windows EXPORT.json, a submission sidecar with "
                          "a protocol, or --against DIR")
    try:
        out = {"t_obs": int(p["t_obs"]), "horizons": parse_horizons(list(p["horizons"])),
               "rate_hz": float(p["rate_hz"]), "validation": bool(p.get("validation", True)),
               "seed": int(p.get("seed", 0)), "folds": [str(f["fold"]) for f in p["folds"]] or None}
    except (KeyError, TypeError, ValueError, ConfigError) as e:
        raise ConfigError(f"the protocol of {src} is incomplete or malformed ({e})") from None
    return out, src


def _dataset_source(dataset: str | None, export: dict | None, meta: dict, manifest: dict | None):
    """The dataset spec (and synthetic options) to score on: --dataset, else the export's, the sidecar's, the run's."""
    known = [(b["spec"], b.get("synthetic")) for b in ((export or {}).get("dataset"), meta.get("dataset"))
             if isinstance(b, dict) and b.get("spec")]
    if manifest is not None and manifest.get("config", {}).get("dataset"):
        known.append((manifest["config"]["dataset"], manifest["config"].get("synthetic")))
    if dataset is not None:  # the options of the same spec, where a source has them
        return dataset, next((syn for spec, syn in known if spec == dataset), None)
    if not known:
        raise ConfigError("no dataset to score on: give --dataset, or --windows EXPORT.json / --against DIR")
    return known[0]


def _check_same_protocol(given: dict, made: dict, src: str):
    old = [(f["fold"], f.get("n_windows")) for f in given.get("folds", [])]
    new = [(f["fold"], f["n_windows"]) for f in made["folds"]]
    if any(n is not None for _, n in old) and old != new:
        raise ConfigError(f"the windows of {src} ({old[:3]}...) are not those the data gives ({new[:3]}...)")


def _against(path, protocol: dict, fingerprint: str, methods, name: str):
    try:
        rows, manifest = load_run(path)
    except ReportError as e:
        raise ConfigError(f"--against: {e}") from None
    fp = manifest.get("dataset", {}).get("fingerprint")
    if fp != fingerprint:
        raise ConfigError(f"--against {path} was run on other data (fingerprint {str(fp)[:12]}..., the dataset's "
                          f"{fingerprint[:12]}...)")
    c = manifest.get("config", {})
    for key, mine in (("t_obs", protocol["t_obs"]), ("rate_hz", protocol["rate_hz"]),
                      ("horizons", protocol["horizons"])):
        if c.get(key) is not None and c.get(key) != mine:
            raise ConfigError(f"--against {path} was run with {key} {c.get(key)}, the windows have {mine}")
    have = list(manifest.get("methods", []))
    keep = have if not methods else list(methods)
    bad = [m for m in keep if m not in have]
    if bad:
        raise ConfigError(f"--methods: {bad[0]!r} is not a method of {path} (it has {', '.join(have)})")
    if name in keep:
        raise ConfigError(f"{path} has a method named {name!r} already; give the submission another --name")
    return [r for r in rows if r["method"] in keep], manifest, [m for m in have if m in keep]


def score_context(submission, *, windows=None, against=None, methods=None, dataset=None,
                  name: str | None = None) -> ScoreContext:
    """Resolve and check the protocol, the dataset and the --against run (nothing is read of the forecasts).

    Parameters
    ----------
    submission : str or Path
        The submission file (its sidecar is read).
    windows : str or Path, optional
        A window export's sidecar (or its windows file).
    against : str or Path, optional
        A finished results folder.
    methods : list of str, optional
        The --against methods to show (all by default).
    dataset : str, optional
        The dataset spec (default: the export's, the sidecar's or the run's).
    name : str, optional
        The submission's name (to check it against the run's methods).

    Raises
    ------
    ConfigError
        A missing or inconsistent protocol, dataset, export or run.
    SubmissionError
        An unreadable sidecar.
    """
    meta = read_meta(submission)
    export = read_export(windows) if windows is not None else None
    manifest = None
    if against is not None:
        try:
            _, manifest = load_run(against)
        except ReportError as e:
            raise ConfigError(f"--against: {e}") from None
    settings, src = _settings(export, meta, manifest)
    spec, synthetic = _dataset_source(dataset, export, meta, manifest)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # data quirks: `dvbench data check` lists them
        trials = load_trials(spec, settings["rate_hz"], synthetic)
    fp = trials.fingerprint()
    if export is not None and export["dataset"].get("fingerprint") != fp:
        raise ConfigError(f"the window export {windows} was made on other data (fingerprint "
                          f"{str(export['dataset'].get('fingerprint'))[:12]}..., {spec} has {fp[:12]}...)")
    protocol = export_protocol(SimpleNamespace(**settings), trials)
    if export is not None or meta.get("protocol"):
        _check_same_protocol(export["protocol"] if export is not None else meta["protocol"], protocol, src)
    ctx = ScoreContext(protocol, src, spec, trials, fold_windows(trials, protocol))
    if against is not None:
        sub_name = name or meta.get("method") or Path(submission).stem
        ctx.against_rows, ctx.against_manifest, ctx.methods = _against(against, protocol, fp, methods, sub_name)
        ctx.against = Path(against)
    elif methods:
        raise ConfigError("--methods picks methods of the --against run; give --against DIR")
    return ctx


def score_rows(sub, ctx: ScoreContext) -> tuple[list, dict, list]:
    """Score a checked submission fold by fold.

    Parameters
    ----------
    sub : Submission
    ctx : ScoreContext

    Returns
    -------
    rows : list of dict
        ``metrics.csv`` rows (:func:`benchmarks.run.jobs.score_forecasts`).
    samples : dict
        Fold -> :func:`benchmarks.run.jobs.prediction_sample`.
    parts : list of dict
        :func:`benchmarks.external.leakage.window_measures` per fold.
    """
    trials, fold_of = ctx.trials, dict(ctx.folds)
    train_of = {f["fold"]: f["train_users"] for f in ctx.protocol["folds"]}
    rows, samples, parts = [], {}, []
    for fs in sub.folds:
        w = fold_of[fs.fold]
        ws = w if len(fs.index) == len(w) else w.subset(fs.index)
        fc = fs.forecasts(w.target_names, w.state_names)
        rows += score_forecasts(ws, fc, ctx.protocol["horizons"], trials.name, sub.method, fs.fold)
        samples[fs.fold] = prediction_sample(ws, fc, trials.rate_hz)
        parts.append(window_measures(ws, fc, trials.select(users=train_of[fs.fold])))
    return rows, samples, parts


def _scored(sub) -> int:
    return sum(len(fs.index) for fs in sub.folds)


def method_description(sub, diag: dict) -> str:
    """The submission's line in the summary's method list: the file, what was scored, the flags.

    Parameters
    ----------
    sub : Submission
    diag : dict
        :func:`benchmarks.external.leakage.diagnose`.
    """
    text = f"external submission {sub.path.name} (sha256 {sub.sha256[:12]})"
    if sub.description:
        text += f": {sub.description}"
    if sub.oracle:
        text += "; declared an ORACLE (reads labels of observed rows)"
    if sub.missing:
        text += (f"; PARTIAL: {_scored(sub)} of {sub.n_windows} windows scored, {sub.missing} missing "
                 "(--allow-missing)")
    if diag["flags"]:
        text += f"; leakage checks (heuristics) flag: {', '.join(f.replace('_', ' ') for f in diag['flags'])}"
    return text


def _dataset_manifest(ctx: ScoreContext) -> dict:
    s = ctx.trials.summary()
    return {"spec": ctx.spec, "name": ctx.trials.name, "fingerprint": ctx.trials.fingerprint(),
            **{k: v for k, v in s.items() if k in ("n_trials", "users", "frames", "rate_hz", "target_names",
                                                   "state_names", "event_names", "quirks")}}


def score_manifest(ctx: ScoreContext, sub, diag: dict, seconds: float) -> dict:
    """The results folder's manifest: the --against run's, with the submission added.

    Parameters
    ----------
    ctx : ScoreContext
    sub : Submission
    diag : dict
        :func:`benchmarks.external.leakage.diagnose`.
    seconds : float
        Time the scoring took.
    """
    base = dict(ctx.against_manifest or {})
    p = ctx.protocol
    info = {m: base.get("method_info", {}).get(m, {}) for m in ctx.methods}
    info[sub.method] = {"description": method_description(sub, diag), "tasks": list(sub.tasks),
                        "oracle": sub.oracle, "needs": [], "factory": "external submission", "given": {},
                        "params": {}}
    jobs = {k: v for k, v in base.get("jobs", {}).items() if k.split("/")[0] in ctx.methods}
    config = base.get("config") or {"dataset": ctx.spec, "preset": "(external)", "t_obs": p["t_obs"],
                                    "horizons": p["horizons"], "rate_hz": p["rate_hz"],
                                    "validation": p["validation"], "seed": p["seed"]}
    folds = list(dict.fromkeys(list(base.get("folds", [])) + [fs.fold for fs in sub.folds]))
    return {**base, "status": "complete", "config": config, "methods": ctx.methods + [sub.method],
            "method_info": info, "folds": folds, "dataset": base.get("dataset") or _dataset_manifest(ctx),
            "validation_users": {f["fold"]: f["valid_user"] for f in p["folds"]} | base.get("validation_users", {}),
            "seed": base.get("seed", p["seed"]), "jobs_total": len(jobs) + len(sub.folds),
            "jobs_done": len(jobs) + len(sub.folds), "jobs": jobs, "failed": {},
            "executor": "dvbench score", "timings_s": {"this_execution": round(seconds, 3)},
            "scored_against": None if ctx.against is None else str(ctx.against),
            "submission": {"file": str(sub.path), "sha256": sub.sha256, "method": sub.method, "oracle": sub.oracle,
                           "tasks": list(sub.tasks), "columns": sub.columns, "n_windows": sub.n_windows,
                           "n_scored": _scored(sub), "missing": sub.missing, "first_missing": sub.first_missing,
                           "allow_missing": bool(sub.missing), "protocol_source": ctx.protocol_source,
                           "protocol": p, "leakage": diag}}


def submission_markdown(ctx: ScoreContext, sub, diag: dict) -> str:
    """The section appended to ``summary.md``: the file, what was scored, the leakage checks.

    Parameters
    ----------
    ctx : ScoreContext
    sub : Submission
    diag : dict
        :func:`benchmarks.external.leakage.diagnose`.
    """
    p = ctx.protocol
    n = _scored(sub)
    lines = [f"## Submission `{sub.method}`", "",
             f"- file `{sub.path}` (sha256 `{sub.sha256[:12]}`), columns {', '.join(sub.columns[:6])}"
             + (", ..." if len(sub.columns) > 6 else ""),
             f"- protocol from {ctx.protocol_source}: T_obs {p['t_obs']}, horizons {min(p['horizons'])}-"
             f"{max(p['horizons'])} steps at {p['rate_hz']:g} Hz, folds {', '.join(f['fold'] for f in p['folds'])}; "
             f"dataset `{ctx.spec}` (fingerprint `{ctx.trials.fingerprint()[:12]}`, the submission's)"]
    if sub.missing:
        lines.append(f"- **partial, scored with --allow-missing**: {n} of {sub.n_windows} windows, {sub.missing} "
                     f"missing (the first: {sub.first_missing}); its cells average over fewer windows than the "
                     "other methods'")
    else:
        lines.append(f"- every window scored: {n} of {sub.n_windows}")
    lines.append(f"- {'declared an **oracle**: it reads labels of observed rows' if sub.oracle else 'not an oracle'}"
                 + (f"; beside the methods of `{ctx.against}`: {', '.join(ctx.methods)}" if ctx.against else ""))
    horizon_s = p["horizon"] / p["rate_hz"]
    return "\n".join(lines) + "\n\n" + diagnostics_markdown(diag, horizon_s).replace("## ", "### ", 1)


def _default_out(method: str) -> Path:
    base = Path("runs") / f"{time.strftime('%Y-%m-%d')}-score-{safe_name(method)}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = base.with_name(f"{base.name}-{k}")
    return out


def _check_out(out: Path, against: Path | None):
    if against is not None and out.resolve() == against.resolve():
        raise ConfigError(f"--out {out} is the --against run; scoring writes a new folder")
    if (out / "manifest.json").exists() or (out / "metrics.csv").exists():
        raise ConfigError(f"{out} already holds results; choose another --out")


def write_score(out: Path, ctx: ScoreContext, sub, rows: list, samples: dict, diag: dict, seconds: float) -> None:
    """Write the results folder (see the module's notes), the report last.

    Parameters
    ----------
    out : Path
    ctx : ScoreContext
    sub : Submission
    rows : list of dict
        The submission's rows.
    samples : dict
        Fold -> prediction sample.
    diag : dict
        :func:`benchmarks.external.leakage.diagnose`.
    seconds : float
        Time taken so far (for the manifest).
    """
    seeded = (ctx.against_manifest or {}).get("seeds") is not None
    for fs in sub.folds:
        paths = job_paths(out, sub.method, fs.fold)
        mine = sorted((r for r in rows if r["fold"] == fs.fold), key=sort_key)
        if samples.get(fs.fold):
            buf = io.BytesIO()
            np.savez(buf, **samples[fs.fold])
            atomic_write_bytes(paths["sample"], buf.getvalue())
        atomic_write_text(paths["csv"], metrics_csv_text(mine, seeded))
    if ctx.against is not None:
        for m in ctx.methods:
            src = ctx.against / "samples" / safe_name(m)
            for f in sorted(src.glob("*.npz")) if src.is_dir() else []:
                dest = out / "samples" / safe_name(m) / f.name
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f, dest)
    atomic_write_text(out / "metrics.csv", metrics_csv_text(sorted(ctx.against_rows + rows, key=sort_key), seeded))
    manifest = score_manifest(ctx, sub, diag, seconds)
    write_manifest(out, manifest)
    section = submission_markdown(ctx, sub, diag)
    leakage = f"# Leakage checks: `{sub.method}`\n\n" + section + "\n"
    atomic_write_text(out / "leakage.md", leakage)
    write_report(out, seed=int(manifest.get("seed", 0)), leakage=leakage)  # it appends the section


def score_submission(submission, *, windows=None, against=None, methods=None, dataset=None, out=None,
                     name: str | None = None, oracle: bool | None = None, allow_missing: bool = False) -> Path:
    """Check a submission, score it beside a run's methods and write a results folder.

    Parameters
    ----------
    submission : str or Path
        The submission table (``.csv`` or ``.parquet``) with its ``.json`` sidecar.
    windows : str or Path, optional
        The window export's sidecar the forecasts were made for.
    against : str or Path, optional
        A finished ``dvbench run`` folder whose methods go beside the submission.
    methods : list of str, optional
        Only these methods of ``against``.
    dataset : str, optional
        The dataset spec (default: the export's, the sidecar's or the run's).
    out : str or Path, optional
        The new results folder (default ``runs/DATE-score-NAME``).
    name : str, optional
        The submission's name in the tables (default: the sidecar's ``method``).
    oracle : bool, optional
        Declare the submission an oracle (default: the sidecar's ``oracle``).
    allow_missing : bool, default False
        Score the windows present when some are missing (stated in the summary).

    Returns
    -------
    Path
        The results folder.

    Raises
    ------
    ConfigError
        Bad options, a missing or inconsistent protocol, dataset or run.
    SubmissionError
        A malformed submission (nothing is written).
    """
    t0 = time.time()
    ctx = score_context(submission, windows=windows, against=against, methods=methods, dataset=dataset, name=name)
    sub = read_submission(submission, ctx.folds, ctx.trials.fingerprint(), name=name, oracle=oracle,
                          allow_missing=allow_missing)
    out = Path(out) if out else _default_out(sub.method)
    _check_out(out, ctx.against)
    rows, samples, parts = score_rows(sub, ctx)
    diag = diagnose(parts, ctx.protocol["rate_hz"], ctx.protocol["horizon"])
    write_score(out, ctx, sub, rows, samples, diag, time.time() - t0)
    return out
