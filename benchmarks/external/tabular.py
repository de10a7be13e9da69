"""Column tables in CSV or Parquet: the files of the window export and of submissions.

A table is a dict of equal-length columns, name -> list of str or 1-D array. CSV is
read and written with the standard library alone; Parquet needs pyarrow, imported
only when a Parquet file is read or written. Floats go out as ``repr`` in CSV and as
float64 in Parquet, so a value read back is the value written.

Errors are one line that names the file, the row and the column: rows are counted
from 1, the header not counted (row N of a CSV file is its line N + 1).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..results import atomic_write_bytes

FORMATS = {".csv": "csv", ".parquet": "parquet"}
"""File suffix -> table format."""
CHUNK_ROWS = 65536
"""Rows of a CSV file converted to numbers at a time (bounds the memory of a large file)."""


class TableError(ValueError):
    """A table that cannot be read: one line naming the file, and the row and column where there is one."""


def table_format(path) -> str:
    """``"csv"`` or ``"parquet"``, from the file's suffix.

    Raises
    ------
    TableError
        Another suffix.
    """
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise TableError(f"{path}: unknown table format {Path(path).suffix or '(no suffix)'!r}; "
                         f"allowed: {', '.join(FORMATS)}")
    return fmt


def _pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:  # pragma: no cover - pyarrow is a dependency
        raise TableError("Parquet files need pyarrow (`pip install pyarrow`); CSV files do not") from None
    return pyarrow, pyarrow.parquet


def _text(values) -> list[str]:
    """A column as CSV fields: floats as ``repr`` (exact), integers and strings as they are."""
    arr = np.asarray(values)
    if arr.dtype.kind == "f":
        return [repr(v) for v in arr.astype(np.float64).tolist()]
    return [str(v) for v in arr.tolist()]


def write_table(path, columns: dict) -> Path:
    """Write columns to a CSV or Parquet file (by its suffix), atomically.

    Parameters
    ----------
    path : str or Path
    columns : dict of str to list or ndarray
        Equal-length columns (each of shape (n,)), in file order.

    Returns
    -------
    Path
    """
    path = Path(path)
    lengths = {len(v) for v in columns.values()}
    if len(lengths) > 1:
        raise ValueError(f"{path}: columns of different lengths {sorted(lengths)}")
    if table_format(path) == "parquet":
        pa, pq = _pyarrow()
        table = pa.table({k: pa.array(np.asarray(v).tolist() if np.asarray(v).dtype.kind in "OUS" else np.asarray(v))
                          for k, v in columns.items()})
        buf = io.BytesIO()
        pq.write_table(table, buf)
        atomic_write_bytes(path, buf.getvalue())
        return path
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(columns))
    w.writerows(zip(*(_text(v) for v in columns.values())))
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))
    return path


def _numbers(path, name: str, cells: list, first_row: int) -> np.ndarray:
    """CSV fields as float64; a field that is not a number is an error naming its row."""
    try:
        return np.asarray(cells, dtype=np.float64)
    except ValueError:
        for i, c in enumerate(cells):
            try:
                float(c)
            except ValueError:
                what = "is empty" if not str(c).strip() else f"= {c!r} is not a number"
                raise TableError(f"{path} row {first_row + i}: {name} {what}") from None
        raise  # pragma: no cover


def _read_csv(path: Path, text_columns) -> tuple[list[str], dict]:
    try:
        f = open(path, newline="", encoding="utf-8")
    except OSError as e:
        raise TableError(f"cannot read {path}: {e.strerror or e}") from None
    with f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header:
            raise TableError(f"{path} is empty (no header row)")
        header = [h.strip() for h in header]
        width = len(header)
        text = {j for j, h in enumerate(header) if h in text_columns}
        cols: dict = {j: [] for j in range(width)}
        chunk: list = []
        row_no = 0

        def flush():
            for j in range(width):
                cells = [r[j] for r in chunk]
                cols[j].append(cells if j in text else _numbers(path, header[j], cells, row_no - len(chunk) + 1))

        try:
            for row in reader:
                row_no += 1
                if len(row) != width:
                    raise TableError(f"{path} row {row_no}: {len(row)} fields, the header has {width}")
                chunk.append(row)
                if len(chunk) == CHUNK_ROWS:
                    flush()
                    chunk = []
        except csv.Error as e:
            raise TableError(f"{path} row {row_no + 1}: {e}") from None
        except UnicodeDecodeError as e:
            raise TableError(f"{path}: not UTF-8 text ({e.reason})") from None
        if chunk:
            flush()
    out = {}
    for j, h in enumerate(header):
        parts = cols[j]
        if j in text:
            out[h] = [c for p in parts for c in p]
        else:
            out[h] = np.concatenate(parts) if parts else np.empty(0)
    return header, out


def _read_parquet(path: Path, text_columns) -> tuple[list[str], dict]:
    pa, pq = _pyarrow()
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise TableError(f"cannot read {path} as Parquet: {e}".replace("\n", " ")) from None
    out = {}
    for name in table.column_names:
        col = table.column(name)
        if col.null_count:
            first = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise TableError(f"{path} row {first + 1}: {name} is empty")
        if name in text_columns:
            out[name] = [str(v) for v in col.to_pylist()]
        elif pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
            out[name] = col.to_numpy().astype(np.float64)
        else:
            out[name] = _numbers(path, name, [str(v) for v in col.to_pylist()], 1)
    return list(table.column_names), out


def read_table(path, text_columns=()) -> tuple[list[str], dict]:
    """The header and the columns of a CSV or Parquet file.

    Parameters
    ----------
    path : str or Path
    text_columns : iterable of str
        Columns read as strings; every other column must hold numbers (``nan`` and
        ``inf`` are numbers here: the caller decides whether it takes them).

    Returns
    -------
    header : list of str
    columns : dict
        Name -> list of str (the text columns) or float64 ndarray, shape (n,).

    Raises
    ------
    TableError
        An unknown suffix, an unreadable file, a row of the wrong width, an empty
        field or one that is not a number, naming the first such row.
    """
    path = Path(path)
    fmt = table_format(path)
    if not path.is_file():
        raise TableError(f"{path} does not exist")
    text_columns = set(text_columns)
    return _read_csv(path, text_columns) if fmt == "csv" else _read_parquet(path, text_columns)
