"""The results folder: where a run's files go, how they are written and read back.

One module for the folder's layout and file formats, shared by the harness
(:mod:`benchmarks.run.suite`, which writes), the report (:mod:`benchmarks.report`) and the
figures (:mod:`benchmarks.report.figures`), which read it. It imports no other module of
:mod:`benchmarks`, so any of them can import it at the top::

    OUT/jobs/<method>/<fold>.csv     metric rows of one job (its presence marks the job done)
    OUT/jobs/<method>/<fold>.json    timings, cache hit or miss, host
    OUT/samples/<method>/<fold>.npz  sample predictions for the figures
    OUT/metrics.csv                  sorted union of the job rows, METRIC_COLUMNS

With ``--seeds``, a method trained once per seed has one job per (fold, seed), whose
files are ``<fold>@seed<k>.csv`` (``.json``, ``.npz``), and every row of the run has a
:data:`SEED_COLUMN` after ``fold`` (:data:`SEEDED_METRIC_COLUMNS`), empty for the
methods that ran once. Without ``--seeds`` nothing of this appears.

Every write is atomic (:func:`atomic_write_bytes`): a reader sees the old file or
the new one, never a part, so a run killed at any point leaves no half-written
file behind, only temporary ones that :func:`clean_partial` removes.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

METRIC_COLUMNS = ("dataset", "method", "task", "fold", "horizon_step", "horizon_s", "variable",
                  "metric", "value", "n")
SEED_COLUMN = "seed"
"""The column a run with ``--seeds`` adds: the job's ``random_state``, empty for a method run once."""
TASKS_DIR = "tasks"
"""The folder of a run of several tasks that holds one results folder per task."""
SEEDED_METRIC_COLUMNS = METRIC_COLUMNS[:4] + (SEED_COLUMN,) + METRIC_COLUMNS[4:]


@dataclass(frozen=True)
class RunResult:
    """What a run returns (:func:`benchmarks.run.execute`): the results folder and its final manifest.

    ``os.fspath(result)`` is the folder, so ``Path(result) / "metrics.csv"`` works as it
    did when a run returned the folder. The report is a separate step on ``result.out``.

    Attributes
    ----------
    out : Path
        The results folder (``metrics.csv``, ``manifest.json``, ``jobs/``).
    manifest : dict
        ``manifest.json`` as written (see :mod:`benchmarks.run.suite`).
    rows : list of dict
        The rows of ``metrics.csv``, as :func:`read_metrics` gives them.
    """

    out: Path
    manifest: dict
    rows: list

    @property
    def failed(self) -> dict:
        """Name of each job that raised -> its traceback (empty when none did)."""
        return self.manifest.get("failed", {})

    def __fspath__(self) -> str:
        return str(self.out)


def write_manifest(out: Path, manifest: dict) -> dict:
    """Write ``out/manifest.json`` atomically; return the manifest as a reader of the file sees it.

    Parameters
    ----------
    out : Path
        The results folder.
    manifest : dict
        Values that are not JSON (paths, numpy scalars) are written as their ``str``.
    """
    text = json.dumps(manifest, indent=2, default=str)
    atomic_write_text(Path(out) / "manifest.json", text + "\n")
    return json.loads(text)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file so that readers see the old or the new content, never a part.

    Parameters
    ----------
    path : Path
    data : bytes
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text.

    Parameters
    ----------
    path : Path
    text : str
    """
    atomic_write_bytes(path, text.encode("utf-8"))


def metrics_csv_text(rows: list[dict], seeded: bool = False) -> str:
    """Rows as CSV text; floats as ``repr`` (exact round trip).

    Parameters
    ----------
    rows : list of dict
    seeded : bool, default False
        Write :data:`SEEDED_METRIC_COLUMNS` (a run with ``--seeds``; a row without a
        seed gets an empty one) instead of :data:`METRIC_COLUMNS`.
    """
    columns = SEEDED_METRIC_COLUMNS if seeded else METRIC_COLUMNS
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        if seeded:
            r = {**r, SEED_COLUMN: "" if r.get(SEED_COLUMN) is None else int(r[SEED_COLUMN])}
        w.writerow([repr(float(r[c])) if isinstance(r[c], (float, np.floating)) else r[c]
                    for c in columns])
    return buf.getvalue()


def read_metrics(path) -> list[dict]:
    """Rows of a ``metrics.csv`` (or a job file) with numbers parsed (an empty seed as None)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["horizon_step"] = int(r["horizon_step"])
        r["n"] = int(r["n"])
        for c in ("horizon_s", "value"):
            r[c] = float(r[c])
        if SEED_COLUMN in r:
            r[SEED_COLUMN] = int(r[SEED_COLUMN]) if r[SEED_COLUMN] != "" else None
    return rows


def sort_key(r):
    """The order of ``metrics.csv`` rows: method, task, fold, seed (if any), step, variable, metric."""
    seed = r.get(SEED_COLUMN)
    return (r["method"], r["task"], r["fold"], -1 if seed is None else int(seed), r["horizon_step"],
            r["variable"], r["metric"])


def safe_name(name: str) -> str:
    """A file name for a method or user: itself when harmless, else a slug plus a hash."""
    name = str(name)
    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
        return name
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "x"
    return f"{slug}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"


def job_paths(out: Path, method: str, fold: str, seed: int | None = None) -> dict:
    """Where a job's files go: ``{"csv", "json", "sample"}`` paths under ``out``.

    Parameters
    ----------
    out : Path
        The results folder.
    method, fold : str
    seed : int, optional
        The job's seed, for a method run once per seed: the files are
        ``<fold>@seed<k>.*`` (``@`` is in no :func:`safe_name`, so no fold's name
        collides with them).
    """
    m, f = safe_name(method), safe_name(fold)
    if seed is not None:
        f = f"{f}@seed{int(seed)}"
    return {"csv": out / "jobs" / m / f"{f}.csv", "json": out / "jobs" / m / f"{f}.json",
            "sample": out / "samples" / m / f"{f}.npz"}


def collect_rows(out: Path, jobs) -> list[dict]:
    """Every finished job's rows, sorted (what ``metrics.csv`` holds).

    Parameters
    ----------
    out : Path
        The results folder.
    jobs : list of Job
    """
    rows = []
    for job in jobs:
        path = job_paths(out, job.method, job.fold, job.seed)["csv"]
        if path.exists():
            rows += read_metrics(path)
    return sorted(rows, key=sort_key)


def clean_partial(out: Path) -> None:
    """Remove temporary files of atomic writes that a killed run left behind."""
    for sub in ("", "jobs", "samples", "tables", "figures"):
        root = out / sub
        if root.is_dir():
            for p in list(root.glob(".*.tmp")) + list(root.glob("*/.*.tmp")):
                try:
                    p.unlink()
                except OSError:
                    pass


def is_oracle(manifest: dict, method: str) -> bool:
    """Whether the run's manifest marks ``method`` as an oracle.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json``.
    method : str
    """
    return bool(manifest.get("method_info", {}).get(method, {}).get("oracle", False))


def sample_path(out: Path, manifest: dict, method: str, fold: str) -> Path:
    """The prediction-sample file of ``method``'s job on ``fold`` (its first seed's, for a seeded method).

    Parameters
    ----------
    out : Path
        The results folder.
    manifest : dict
        The run's ``manifest.json``.
    method, fold : str
    """
    seed = (manifest.get("method_info", {}).get(method, {}).get("seeds") or [None])[0]
    return job_paths(Path(out), method, fold, seed)["sample"]


def check_resume(out: Path, key: dict, *, resume: bool, what: str = "run", meta: str = "manifest.json",
                 field: str = "resume_key") -> None:
    """The one check of a results folder that already holds work: continue it only as the same work.

    Parameters
    ----------
    out : Path
        A folder that holds a run or a study.
    key : dict
        What the new work must agree on with the recorded one.
    resume : bool
        ``--resume`` was given.
    what : str
        "run" or "study", in the messages.
    meta : str
        The file in ``out`` that records the key (none yet: any key agrees).
    field : str
        The key's field in that file.

    Raises
    ------
    ConfigError
        Without ``resume``; the record cannot be read; or it differs (the message names
        the fields).
    """
    import json

    from .errors import ConfigError

    if not resume:
        raise ConfigError(f"{out} already holds a {what}; pass --resume to continue it, or choose another --out")
    path = out / meta
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text()).get(field, {})
    except (OSError, ValueError) as e:
        raise ConfigError(f"cannot read {path}: {e}") from None
    diff = sorted(k for k in set(old) | set(key) if old.get(k) != key.get(k))
    if diff:
        raise ConfigError(f"{out} holds a different {what} (it differs in {', '.join(diff)}); resume with the "
                          "same options, or choose another --out")

