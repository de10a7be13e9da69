"""The daVinciNet paper's published numbers (its Tables II and III) as the suite's tidy rows.

Qin, Feyzabadi, Allan, Burdick, Azizian, "daVinciNet: Joint Prediction of Motion and
Surgical State in Robot-Assisted Surgery", IROS 2020 (:data:`CITATION`). Its Table II
(trajectory RMSE, MAE and MAPE per coordinate and ``d`` on JIGSAWS Suturing) and
Table III (state accuracy) are package data, as printed, in ``benchmarks/report/reference/``
(:data:`TABLE2_FILE`, :data:`TABLE3_FILE`; see the README there). They are read and
checked when this module is imported, so a file whose columns or values are not the
expected ones stops the import with a one-line :class:`PaperReferenceError` naming the
file and the field, and never reaches a report.

:func:`quoted_rows` gives them in the shape of ``metrics.csv`` rows: method
``daVinciNet (paper, H_kin)`` and so on (:func:`method_name`), fold ``"quoted"``,
horizon step 10 (1 s at 10 Hz), MAE and RMSE in mm, MAPE in % (metric ``mape``, the
paper's mean ``|e / y|``: compared with the suite's ``mape``, never its ``mape_range``),
accuracy as a fraction like the suite's, and ``n`` = 0 (the paper gives no count). The report
(:mod:`benchmarks.report.tables`, :mod:`benchmarks.report.comparison`) shows them beside a run whose protocol is the paper's
(:func:`protocol_mismatch`): JIGSAWS Suturing at 10 Hz, T_obs = 20 and a scored 1 s
step. They are never summarised: no mean over folds, no CI, no test, never bold.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from dvbase.forecast import STATE, TRAJECTORY

from ..results import METRIC_COLUMNS

CITATION = ('Qin, Feyzabadi, Allan, Burdick, Azizian, "daVinciNet: Joint Prediction of Motion and Surgical '
            'State in Robot-Assisted Surgery", IROS 2020')
"""The paper the quoted numbers come from."""
SHORT_CITATION = "Qin et al. 2020"
QUOTED_NOTE = f"quoted from {SHORT_CITATION}, not computed here"
"""How the report marks the paper's rows."""
QUOTED_FOLD = "quoted"
"""The ``fold`` of every quoted row."""

REFERENCE_DIR = Path(__file__).resolve().parent / "reference"
TABLE2_FILE = "davincinet_2020.csv"
TABLE3_FILE = "davincinet_2020_table3.csv"
TABLE2_VARIABLES = ("x1", "y1", "z1", "d1", "x2", "y2", "z2", "d2")
TABLE2_COLUMNS = ("dataset", "features", "metric") + TABLE2_VARIABLES
TABLE3_COLUMNS = ("dataset", "decoder_input", "accuracy_percent")
TABLE2_METRICS = ("rmse", "mae", "mape")

DATASET = "jigsaws-suturing"
"""The suite's name of the JIGSAWS Suturing copy (``load_jigsaws``'s default)."""
RATE_HZ, T_OBS, STEP = 10.0, 20, 10
"""The paper's protocol: 10 Hz rows, 20 observed steps, the numbers 10 steps (1 s) ahead."""
PAPER_COPY = "39 trials of 8 users"
"""What the paper's JIGSAWS Suturing copy holds."""
COUNTERPARTS = {"H_kin": "davincinet-kin", "H_scene+H_kin": "davincinet-scene", "Q": "davincinet",
                "Q only": "davincinet-state-q", "Fusion-KVE only": "davincinet-state-est",
                "Q+Fusion-KVE": "davincinet"}
"""The registered method that reproduces each of the paper's rows."""


class PaperReferenceError(ValueError):
    """A reference file whose columns or values are not the expected ones."""


def method_name(features: str) -> str:
    """The method name of one of the paper's rows: ``daVinciNet (paper, H_kin)``."""
    return f"daVinciNet (paper, {features})"


def features_of(method: str) -> str | None:
    """The inverse of :func:`method_name`: ``"H_kin"`` of ``daVinciNet (paper, H_kin)``, else None."""
    head, tail = "daVinciNet (paper, ", ")"
    return method[len(head):-len(tail)] if method.startswith(head) and method.endswith(tail) else None


def _read(path: Path, columns: tuple) -> list[tuple[int, dict]]:
    """``(line, record)`` of a CSV file whose header must be ``columns``."""
    try:
        with open(path, newline="") as f:
            lines = list(csv.reader(f))
    except OSError as e:
        raise PaperReferenceError(f"{path}: cannot read the paper's reference file: {e.strerror or e}") from None
    if not lines:
        raise PaperReferenceError(f"{path}: empty; expected the columns {', '.join(columns)}")
    header = [c.strip() for c in lines[0]]
    if tuple(header) != columns:
        bad = next((i for i, (a, b) in enumerate(zip(header, columns)) if a != b), min(len(header), len(columns)))
        got = repr(header[bad]) if bad < len(header) else "missing"
        want = repr(columns[bad]) if bad < len(columns) else "no column"
        raise PaperReferenceError(f"{path}: column {bad + 1} is {got}, expected {want} (expected columns: "
                                  f"{', '.join(columns)})")
    out = []
    for i, fields in enumerate(lines[1:], start=2):
        if not any(x.strip() for x in fields):
            continue
        if len(fields) != len(columns):
            raise PaperReferenceError(f"{path}, line {i}: {len(fields)} fields, expected {len(columns)}")
        out.append((i, dict(zip(columns, (x.strip() for x in fields)))))
    if not out:
        raise PaperReferenceError(f"{path}: no rows under the header")
    return out


def _number(path: Path, line: int, field: str, text: str, low: float, high: float) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and low <= value <= high):
        raise PaperReferenceError(f"{path}, line {line}, field {field}: {text!r} is not a number in "
                                  f"[{low:g}, {high:g}]")
    return value


def _unique(path: Path, records: list[tuple[int, dict]], keys: tuple) -> None:
    seen = {}
    for line, r in records:
        key = tuple(r[k] for k in keys)
        if not all(key):
            field = keys[[bool(k) for k in key].index(False)]
            raise PaperReferenceError(f"{path}, line {line}, field {field}: empty")
        if key in seen:
            raise PaperReferenceError(f"{path}, line {line}: {', '.join(keys)} {key} already on line {seen[key]}")
        seen[key] = line


def read_table2(path) -> list[dict]:
    """The paper's Table II: one record per (dataset, features, metric).

    Parameters
    ----------
    path : str or Path
        A CSV file with the columns :data:`TABLE2_COLUMNS`.

    Returns
    -------
    list of dict
        Keys ``dataset``, ``features``, ``metric`` (``rmse``, ``mae`` or ``mape``)
        and a float per variable of :data:`TABLE2_VARIABLES`.

    Raises
    ------
    PaperReferenceError
        Other columns, an unknown metric, a value that is not a non-negative
        number, an empty key or a row given twice; the message names the file and
        the field.
    """
    path = Path(path)
    records = _read(path, TABLE2_COLUMNS)
    _unique(path, records, ("dataset", "features", "metric"))
    out = []
    for line, r in records:
        if r["metric"] not in TABLE2_METRICS:
            raise PaperReferenceError(f"{path}, line {line}, field metric: {r['metric']!r}; allowed: "
                                      f"{', '.join(TABLE2_METRICS)}")
        out.append({**{k: r[k] for k in ("dataset", "features", "metric")},
                    **{v: _number(path, line, v, r[v], 0.0, math.inf) for v in TABLE2_VARIABLES}})
    return out


def read_table3(path) -> list[dict]:
    """The paper's Table III: one record per (dataset, state decoder input).

    Parameters
    ----------
    path : str or Path
        A CSV file with the columns :data:`TABLE3_COLUMNS`.

    Returns
    -------
    list of dict
        Keys ``dataset``, ``decoder_input`` and ``accuracy_percent`` (a float in
        [0, 100]).

    Raises
    ------
    PaperReferenceError
        Other columns, an accuracy outside [0, 100], an empty key or a row given
        twice; the message names the file and the field.
    """
    path = Path(path)
    records = _read(path, TABLE3_COLUMNS)
    _unique(path, records, ("dataset", "decoder_input"))
    return [{"dataset": r["dataset"], "decoder_input": r["decoder_input"],
             "accuracy_percent": _number(path, line, "accuracy_percent", r["accuracy_percent"], 0.0, 100.0)}
            for line, r in records]


TABLE2 = read_table2(REFERENCE_DIR / TABLE2_FILE)
"""The paper's Table II (:func:`read_table2`), read when this module is imported."""
TABLE3 = read_table3(REFERENCE_DIR / TABLE3_FILE)
"""The paper's Table III (:func:`read_table3`), read when this module is imported."""


def _row(dataset: str, method: str, task: str, variable: str, metric: str, value: float) -> dict:
    row = {"dataset": dataset, "method": method, "task": task, "fold": QUOTED_FOLD, "horizon_step": STEP,
           "horizon_s": STEP / RATE_HZ, "variable": variable, "metric": metric, "value": float(value), "n": 0}
    return {c: row[c] for c in METRIC_COLUMNS}


def quoted_rows(dataset: str | None = DATASET) -> list[dict]:
    """The paper's numbers as tidy rows with the columns of ``metrics.csv``.

    Parameters
    ----------
    dataset : str or None, default "jigsaws-suturing"
        Only the rows of this dataset (``rious-plus`` for the paper's private
        set, Table III only); None for all.

    Returns
    -------
    list of dict
        Table II rows first (task ``trajectory``, per variable and metric), then
        Table III's (task ``state``, variable ``state``, metric ``accuracy`` as a
        fraction); ``fold`` is ``"quoted"``, ``horizon_step`` 10, ``horizon_s``
        1.0 and ``n`` 0.
    """
    rows = [_row(r["dataset"], method_name(r["features"]), TRAJECTORY, v, r["metric"], r[v])
            for r in TABLE2 if dataset in (None, r["dataset"]) for v in TABLE2_VARIABLES]
    rows += [_row(r["dataset"], method_name(r["decoder_input"]), STATE, "state", "accuracy",
                  r["accuracy_percent"] / 100.0)
             for r in TABLE3 if dataset in (None, r["dataset"])]
    return rows


def protocol_mismatch(manifest: dict) -> str | None:
    """Why a run's protocol is not the paper's, or None when it is.

    The paper's: JIGSAWS Suturing (a dataset named ``jigsaws-suturing`` loaded
    from a JIGSAWS folder), rows at 10 Hz, T_obs = 20 and the 1 s step (10)
    among the scored horizons.

    Parameters
    ----------
    manifest : dict
        A run's ``manifest.json``.
    """
    ds = manifest.get("dataset", {})
    cfg = manifest.get("config", {})
    spec = str(ds.get("spec") or cfg.get("dataset") or "")
    if ds.get("name") != DATASET or spec == "synthetic" or spec.startswith("table:"):
        return f"dataset {ds.get('name')!r} ({spec or 'no spec'}) is not JIGSAWS Suturing"
    rate = ds.get("rate_hz") or cfg.get("rate_hz")
    if rate is None or abs(float(rate) - RATE_HZ) > 1e-9:
        return f"rows at {rate} Hz, not {RATE_HZ:g} Hz"
    if cfg.get("t_obs") != T_OBS:
        return f"T_obs {cfg.get('t_obs')}, not {T_OBS}"
    if STEP not in (cfg.get("horizons") or []):
        return f"the horizons leave out step {STEP} ({STEP / RATE_HZ:g} s)"
    return None


def quoted_for(manifest: dict) -> list[dict]:
    """:func:`quoted_rows` of the run's dataset when its protocol is the paper's, else none.

    Parameters
    ----------
    manifest : dict
        A run's ``manifest.json``.
    """
    return quoted_rows(DATASET) if protocol_mismatch(manifest) is None else []
