"""Submissions: forecasts made outside the registry, read and checked against the exported windows.

A submission is a long table, CSV or Parquet (:mod:`benchmarks.external.tabular`), with one
row per (window, horizon step); the windows are those of ``dvbench windows export``::

    fold, trial_id, t, step     the window, as the export names it, and the step, 1 .. horizon
    mean_<target>               predicted position, mm, for every target (x1 .. z2)
    var_<target>                optional: its predictive variance, mm^2 (a diagonal covariance)
    cov_<a>_<b>                 optional, instead of var_: the full covariance, a <= b in target order
    sample, sample_<target>     optional, instead of mean_ / var_ / cov_: S >= r + 1 draws per
                                (window, step), one row each (sample = 0 .. S - 1)
    p_<state>                   optional: state probabilities, every state of the vocabulary
    fingerprint                 optional: the dataset fingerprint (else in the sidecar)

beside a sidecar ``SUBMISSION.json``: ``{"format": "dvbench-submission/1", "method":
..., "dataset_fingerprint": ..., "oracle": false, "description": ..., "protocol":
..., "dataset": ...}`` (the last two copied from the export's sidecar; optional).
Samples are scored through their mean and covariance (ddof 1), and the state
probabilities of a window's samples are averaged. Probabilities must sum to
one within :data:`PROB_ATOL` (they are then renormalised).

:func:`read_submission` checks everything before anything is scored: the columns,
the fingerprint, the keys (a window the export does not have, a step outside 1 ..
horizon, a duplicate), every value (NaN, inf, a variance <= 0, a covariance that is
not positive definite, probabilities that are negative or do not sum to one), every
window complete, and every window of the protocol there (unless ``allow_missing``).
Each failure is one line naming the file and the first offending row (rows counted
from 1, the header not counted).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvbase.forecast import STATE, TRAJECTORY, StateForecast, TrajectoryForecast

from ..results import atomic_write_text
from .tabular import TableError, read_table, write_table

FORMAT = "dvbench-submission/1"
KEY_COLUMNS = ("fold", "trial_id", "t", "step")
SAMPLE_COLUMN = "sample"
FINGERPRINT_COLUMN = "fingerprint"
TEXT_COLUMNS = ("fold", "trial_id", FINGERPRINT_COLUMN)
PROB_ATOL = 1e-3
"""How far a row's probabilities may sum from one."""


class SubmissionError(ValueError):
    """A malformed submission: one line naming the file and the first offending row."""


def column_groups(target_names, state_names) -> dict:
    """The optional column groups of a submission, each all or none.

    Parameters
    ----------
    target_names : sequence of str
        The r targets.
    state_names : sequence of str
        The K states.

    Returns
    -------
    dict of str to list of str
        ``mean``, ``var``, ``cov`` (upper triangle, a <= b), ``sample`` and ``p``.
    """
    r = list(target_names)
    return {"mean": [f"mean_{n}" for n in r], "var": [f"var_{n}" for n in r],
            "cov": [f"cov_{a}_{b}" for i, a in enumerate(r) for b in r[i:]],
            "sample": [f"sample_{n}" for n in r], "p": [f"p_{s}" for s in state_names]}


def sidecar_of(path) -> Path:
    """The sidecar of a submission file: its name with ``.json``."""
    return Path(path).with_suffix(".json")


def read_meta(path) -> dict:
    """The submission's sidecar (``{}`` when there is none).

    Raises
    ------
    SubmissionError
        A sidecar that is not a JSON object, or has fields of the wrong type.
    """
    side = sidecar_of(path)
    if not side.is_file():
        return {}
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError) as e:
        raise SubmissionError(f"{side}: not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise SubmissionError(f"{side}: not a JSON object")
    for key, typ in (("method", str), ("dataset_fingerprint", str), ("description", str), ("oracle", bool),
                     ("protocol", dict), ("dataset", dict)):
        if key in meta and not isinstance(meta[key], typ):
            raise SubmissionError(f"{side}: {key} must be a {typ.__name__}, got {meta[key]!r}")
    return meta


@dataclass
class FoldSubmission:
    """The forecasts of one fold, for the windows the submission has.

    Attributes
    ----------
    fold : str
    index : ndarray of int, shape (n,)
        The fold's windows submitted (positions in the export's order), ascending.
    mean : ndarray, shape (n, H, r), or None
    var : ndarray, shape (n, H, r), or None
        A diagonal covariance.
    cov : ndarray, shape (n, H, r, r), or None
        A full covariance (given, or of the samples).
    probs : ndarray, shape (n, H, K), or None
    """

    fold: str
    index: np.ndarray
    mean: np.ndarray | None = None
    var: np.ndarray | None = None
    cov: np.ndarray | None = None
    probs: np.ndarray | None = None

    def forecasts(self, target_names, state_names) -> dict:
        """``{"trajectory": TrajectoryForecast, "state": StateForecast}``, the tasks it has.

        Parameters
        ----------
        target_names, state_names : sequence of str
        """
        out = {}
        if self.mean is not None:
            cov = self.cov
            if cov is None and self.var is not None:
                cov = np.zeros(self.var.shape + (self.var.shape[-1],))
                idx = np.arange(self.var.shape[-1])
                cov[..., idx, idx] = self.var
            out[TRAJECTORY] = TrajectoryForecast(self.mean, cov, tuple(target_names))
        if self.probs is not None:
            out[STATE] = StateForecast(self.probs, tuple(state_names))
        return out


@dataclass
class Submission:
    """A checked submission.

    Attributes
    ----------
    path : Path
    method : str
        Its name in the tables.
    oracle : bool
        Declared to read ground-truth labels of observed rows.
    description : str
    meta : dict
        The sidecar.
    tasks : tuple of str
        ``"trajectory"`` and / or ``"state"``.
    folds : list of FoldSubmission
        The folds it has windows of, in the export's order.
    n_windows : int
        Windows of the protocol.
    missing : int
        Windows of the protocol it has no forecast for (0 unless ``allow_missing``).
    first_missing : str or None
        The first of them, as ``fold F, trial X, t T``.
    sha256 : str
        Of the submission file.
    columns : list of str
    """

    path: Path
    method: str
    oracle: bool
    description: str
    meta: dict
    tasks: tuple
    folds: list
    n_windows: int
    missing: int = 0
    first_missing: str | None = None
    sha256: str = ""
    columns: list = field(default_factory=list)


# --------------------------------------------------------------------------- reading
class _Rows:
    """Row descriptions for the messages: ``FILE row N (fold F, trial X, t T, step S)``."""

    def __init__(self, path: Path, cols: dict):
        self.path, self.cols = path, cols

    @staticmethod
    def _num(v) -> str:
        v = float(v)
        return str(int(v)) if np.isfinite(v) and v == int(v) else repr(v)

    def at(self, i: int) -> str:
        c = self.cols
        return (f"{self.path} row {i + 1} (fold {c['fold'][i]}, trial {c['trial_id'][i]}, "
                f"t {self._num(c['t'][i])}, step {self._num(c['step'][i])})")

    def fail(self, i: int, what: str):
        raise SubmissionError(f"{self.at(int(i))}: {what}")


def _layout(path: Path, header: list, target_names, state_names) -> dict:
    """The column groups present; every header problem as a one-line error."""
    twice = sorted({h for h in header if header.count(h) > 1})
    if twice:
        raise SubmissionError(f"{path} header: column {twice[0]!r} appears twice")
    groups = column_groups(target_names, state_names)
    for k in KEY_COLUMNS:
        if k not in header:
            raise SubmissionError(f"{path} header: no column {k!r}; a submission has the columns "
                                  f"{', '.join(KEY_COLUMNS)}, then mean_<target> and / or p_<state> "
                                  "(see docs/external.md)")
    allowed = set(KEY_COLUMNS) | {SAMPLE_COLUMN, FINGERPRINT_COLUMN} | {c for v in groups.values() for c in v}
    unknown = [h for h in header if h not in allowed]
    if unknown:
        listing = "; ".join(f"{g}: {v[0]} .. {v[-1]}" for g, v in groups.items() if v)
        raise SubmissionError(f"{path} header: unknown column {unknown[0]!r}; allowed: {', '.join(KEY_COLUMNS)}, "
                              f"{SAMPLE_COLUMN}, {FINGERPRINT_COLUMN} and the groups {listing}")
    present = {}
    for g, names in groups.items():
        have = [c for c in names if c in header]
        if have and len(have) < len(names):
            lacking = [c for c in names if c not in header]
            raise SubmissionError(f"{path} header: has {len(have)} of the {len(names)} {g}_ columns, "
                                  f"not {lacking[0]!r} (a group's columns come all or none)")
        if have:
            present[g] = names
    if "var" in present and "cov" in present:
        raise SubmissionError(f"{path} header: has both var_ and cov_ columns; give one of them")
    if ("sample" in present) != (SAMPLE_COLUMN in header):
        raise SubmissionError(f"{path} header: sample_<target> columns and a {SAMPLE_COLUMN!r} column come together")
    if "sample" in present and ({"mean", "var", "cov"} & set(present)):
        raise SubmissionError(f"{path} header: has sample_ columns and mean_ / var_ / cov_ columns; "
                              "samples replace them")
    if not ({"mean", "sample", "p"} & set(present)):
        raise SubmissionError(f"{path} header: no forecast columns: give mean_<target> ({', '.join(groups['mean'])}) "
                              f"and / or p_<state> ({', '.join(groups['p'])})")
    return present


def _check_fingerprint(path: Path, meta: dict, cols: dict, fingerprint: str):
    given = meta.get("dataset_fingerprint")
    if given is not None and given != fingerprint:
        raise SubmissionError(f"{sidecar_of(path)}: dataset_fingerprint {given[:12]}... is not the dataset's "
                              f"{fingerprint[:12]}...: the forecasts were made for other data")
    if FINGERPRINT_COLUMN in cols:
        bad = [i for i, v in enumerate(cols[FINGERPRINT_COLUMN]) if v != fingerprint]
        if bad:
            v = cols[FINGERPRINT_COLUMN][bad[0]]
            raise SubmissionError(f"{path} row {bad[0] + 1}: fingerprint {v[:12]}... is not the dataset's "
                                  f"{fingerprint[:12]}...: the forecasts were made for other data")
    elif given is None:
        raise SubmissionError(f"{path}: no dataset fingerprint: give a sidecar {sidecar_of(path).name} with "
                              "dataset_fingerprint (copy it from the export's sidecar) or a fingerprint column")


def _whole(rows: _Rows, cols: dict, name: str, low: int = 0) -> np.ndarray:
    v = cols[name]
    ok = np.isfinite(v) & (v == np.round(v)) & (v >= low)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        what = "is NaN" if np.isnan(v[i]) else f"= {rows._num(v[i])} is not a whole number >= {low}"
        rows.fail(i, f"{name} {what}")
    return v.astype(np.int64)


def _check_finite(rows: _Rows, cols: dict, names: list):
    first, bad_name = None, None
    for c in names:
        bad = ~np.isfinite(cols[c])
        if bad.any():
            i = int(np.argmax(bad))
            if first is None or i < first:
                first, bad_name = i, c
    if first is not None:
        v = cols[bad_name][first]
        rows.fail(first, f"{bad_name} is {'NaN' if np.isnan(v) else 'inf'}")


def _window_lookup(folds: list) -> tuple[dict, dict, dict, list]:
    """``(fold, trial) -> (first window, first t, last t)``, trial -> fold, fold -> trials, and the keys."""
    index, owner, trials_of, keys = {}, {}, {}, []
    offset = 0
    for fold, w in folds:
        trials_of[fold] = [tr.trial_id for tr in w.trials]
        for tr in w.trials:
            owner[tr.trial_id] = fold
        for k in np.unique(w.trial_index):
            sel = np.flatnonzero(w.trial_index == k)
            tt = w.t[sel]
            if np.any(np.diff(tt) != 1):  # pragma: no cover - the export's windows have stride 1
                raise ValueError("the windows of a trial must be consecutive rows")
            index[(fold, w.trials[int(k)].trial_id)] = (offset + int(sel[0]), int(tt[0]), int(tt[-1]))
        keys += [(fold, w.trials[int(k)].trial_id, int(t)) for k, t in zip(w.trial_index, w.t)]
        offset += len(w)
    return index, owner, trials_of, keys


def _window_ids(rows: _Rows, cols: dict, t: np.ndarray, folds: list) -> tuple[np.ndarray, list]:
    """The export position of every row's window; an unknown window is an error naming its row."""
    index, owner, trials_of, keys = _window_lookup(folds)
    pairs = np.array([f"{f}\x1f{tr}" for f, tr in zip(cols["fold"], cols["trial_id"])], dtype=object)
    uniq, first, inv = np.unique(pairs, return_index=True, return_inverse=True)
    start = np.zeros(len(uniq), np.int64)
    tmin = np.zeros(len(uniq), np.int64)
    tmax = np.zeros(len(uniq), np.int64)
    for u in np.argsort(first, kind="stable"):  # in the order the rows first name them
        fold, trial = str(uniq[u]).split("\x1f", 1)
        if (fold, trial) in index:
            start[u], tmin[u], tmax[u] = index[(fold, trial)]
            continue
        if fold not in trials_of:
            what = f"fold {fold!r} is not a fold of the export (its folds: {', '.join(trials_of)})"
        elif trial in trials_of[fold]:
            what = f"trial {trial!r} has no window (shorter than t_obs + horizon rows)"
        elif trial in owner:
            what = f"trial {trial!r} belongs to fold {owner[trial]}, not {fold}"
        else:
            what = f"no trial {trial!r} in fold {fold} (its trials: {', '.join(trials_of[fold][:4])}, ...)"
        rows.fail(first[u], what)
    lo, hi = tmin[inv], tmax[inv]
    bad = (t < lo) | (t > hi)
    if bad.any():
        i = int(np.argmax(bad))
        rows.fail(i, f"trial {cols['trial_id'][i]} has no window ending at row t = {t[i]}: its windows end at "
                     f"rows {lo[i]} .. {hi[i]}")
    return start[inv] + (t - lo), keys


def _check_duplicates(rows: _Rows, key: np.ndarray):
    order = np.argsort(key, kind="stable")
    ks = key[order]
    dup = np.flatnonzero(ks[1:] == ks[:-1])
    if dup.size:
        later = order[dup + 1]
        i = int(later.min())
        rows.fail(i, f"duplicate of row {int(np.flatnonzero(key == key[i])[0]) + 1}")


def _check_complete(rows: _Rows, g: np.ndarray, step: np.ndarray, sample: np.ndarray, H: int, S: int,
                    n_total: int) -> np.ndarray:
    counts = np.bincount(g, minlength=n_total)
    present = np.flatnonzero(counts)
    short = present[counts[present] != H * S]
    if short.size:
        first_row = np.full(n_total, len(g))
        np.minimum.at(first_row, g, np.arange(len(g)))
        w = int(short[np.argmin(first_row[short])])
        sel = g == w
        have = set((step[sel] * S + sample[sel]).tolist())
        gap = min(k for k in range(S, (H + 1) * S) if k not in have)
        what = (f"step {gap // S} is missing" if S == 1 else f"step {gap // S} sample {gap % S} is missing")
        unit = "steps" if S == 1 else "(step, sample) rows"
        rows.fail(first_row[w], f"the window has {int(counts[w])} of its {H * S} {unit}; {what}")
    return present


def _first_bad(bad: np.ndarray, rowmap: np.ndarray) -> int | None:
    """The earliest file row among the (window, step[, sample]) cells flagged in ``bad``."""
    if not bad.any():
        return None
    return int(rowmap[bad].min())


def _check_cov(rows: _Rows, cov: np.ndarray, rowmap: np.ndarray, what: str):
    eig = np.linalg.eigvalsh(cov)  # (n, H, r)
    i = _first_bad(eig.min(axis=-1) <= 0, rowmap)
    if i is not None:
        rows.fail(i, f"the {what} is not positive definite")


def _trajectory(rows: _Rows, cols: dict, present: dict, rowmap: np.ndarray, out: FoldSubmission):
    def block(names):  # (n, H, S, m)
        return np.stack([cols[c][rowmap] for c in names], axis=-1)

    first = rowmap[:, :, 0]
    if "sample" in present:
        x = block(present["sample"])
        S = x.shape[2]
        out.mean = x.mean(axis=2)
        d = x - out.mean[:, :, None]
        out.cov = np.einsum("nhsi,nhsj->nhij", d, d) / (S - 1)
        _check_cov(rows, out.cov, first, f"covariance of the {S} samples")
        return
    if "mean" not in present:
        return
    out.mean = block(present["mean"])[:, :, 0]
    if "var" in present:
        v = block(present["var"])[:, :, 0]
        i = _first_bad((v <= 0).any(axis=-1), first)
        if i is not None:
            j = int(np.argmax(np.array([cols[c][i] for c in present["var"]]) <= 0))
            rows.fail(i, f"{present['var'][j]} = {float(cols[present['var'][j]][i])!r} is not > 0")
        out.var = v
    elif "cov" in present:
        up = block(present["cov"])[:, :, 0]
        r = out.mean.shape[-1]
        cov = np.zeros(up.shape[:2] + (r, r))
        iu = np.triu_indices(r)
        cov[:, :, iu[0], iu[1]] = up
        cov[:, :, iu[1], iu[0]] = up
        _check_cov(rows, cov, first, "covariance")
        out.cov = cov


def _states(rows: _Rows, cols: dict, names: list, rowmap: np.ndarray, out: FoldSubmission):
    p = np.stack([cols[c][rowmap] for c in names], axis=-1)  # (n, H, S, K)
    i = _first_bad((p < 0).any(axis=-1), rowmap)
    if i is not None:
        j = int(np.argmax(np.array([cols[c][i] for c in names]) < 0))
        rows.fail(i, f"{names[j]} = {float(cols[names[j]][i])!r} is negative")
    s = p.sum(axis=-1)
    i = _first_bad(np.abs(s - 1.0) > PROB_ATOL, rowmap)
    if i is not None:
        total = float(sum(cols[c][i] for c in names))
        rows.fail(i, f"the p_ columns sum to {total:.6g}, not 1 (within {PROB_ATOL:g})")
    out.probs = (p / s[..., None]).mean(axis=2)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_submission(path, folds: list, fingerprint: str, *, name: str | None = None, oracle: bool | None = None,
                    allow_missing: bool = False) -> Submission:
    """Read a submission and check it against the protocol's windows.

    Parameters
    ----------
    path : str or Path
        The submission table (``.csv`` or ``.parquet``); its sidecar is the same
        name with ``.json``.
    folds : list of (str, Windows)
        :func:`benchmarks.external.windows.fold_windows` of the dataset and protocol.
    fingerprint : str
        The dataset's fingerprint.
    name : str, optional
        The method's name in the tables (default: the sidecar's ``method``, else
        the file's stem).
    oracle : bool, optional
        Declare it an oracle (default: the sidecar's ``oracle``, else False).
    allow_missing : bool, default False
        Score the windows it has when some are missing, instead of failing.

    Returns
    -------
    Submission

    Raises
    ------
    SubmissionError
        The first problem found, one line naming the file and row.
    """
    path = Path(path)
    meta = read_meta(path)
    _check_fingerprint(path, meta, {FINGERPRINT_COLUMN: []}, fingerprint)  # the sidecar's, before the table is read
    try:
        header, cols = read_table(path, TEXT_COLUMNS)
    except TableError as e:
        raise SubmissionError(str(e)) from None
    w0 = folds[0][1]
    targets, states, H = tuple(w0.target_names), tuple(w0.state_names), int(w0.horizon)
    present = _layout(path, header, targets, states)
    n = len(cols["fold"])
    if n == 0:
        raise SubmissionError(f"{path}: has a header and no rows")
    rows = _Rows(path, cols)
    _check_fingerprint(path, meta, cols, fingerprint)
    t = _whole(rows, cols, "t")
    step = _whole(rows, cols, "step", low=1)
    sampled = SAMPLE_COLUMN in header
    sample = _whole(rows, cols, SAMPLE_COLUMN) if sampled else np.zeros(n, np.int64)
    _check_finite(rows, cols, [c for v in present.values() for c in v])
    g, keys = _window_ids(rows, cols, t, folds)
    if (step > H).any():
        rows.fail(int(np.argmax(step > H)), f"step {int(step[np.argmax(step > H)])} is outside 1 .. {H}")
    S = int(sample.max()) + 1
    if sampled and S < len(targets) + 1:
        rows.fail(int(np.argmax(sample == sample.max())),
                  f"{S} samples per (window, step); a covariance of {len(targets)} targets needs at least "
                  f"{len(targets) + 1}")
    key = (g * H + (step - 1)) * S + sample
    _check_duplicates(rows, key)
    have = _check_complete(rows, g, step, sample, H, S, len(keys))
    missing = np.setdiff1d(np.arange(len(keys)), have)
    first_missing = None
    if missing.size:
        f, trial, tt = keys[int(missing[0])]
        first_missing = f"fold {f}, trial {trial}, t {tt}"
        if not allow_missing:
            raise SubmissionError(f"{path}: {missing.size} of {len(keys)} windows are missing, the first: "
                                  f"{first_missing} (row {int(missing[0]) + 1} of the export's windows file); "
                                  "pass --allow-missing to score the others")
    order = np.argsort(key, kind="stable").reshape(len(have), H, S)  # rows in (window, step, sample) order
    out, offset = [], 0
    for fold, w in folds:
        sel = (have >= offset) & (have < offset + len(w))
        if sel.any():
            fs = FoldSubmission(fold, have[sel] - offset)
            _trajectory(rows, cols, present, order[sel], fs)
            if "p" in present:
                _states(rows, cols, present["p"], order[sel], fs)
            out.append(fs)
        offset += len(w)
    tasks = tuple(k for k, ok in ((TRAJECTORY, {"mean", "sample"} & set(present)), (STATE, "p" in present)) if ok)
    return Submission(path=path, method=name or meta.get("method") or path.stem,
                      oracle=bool(meta.get("oracle", False) if oracle is None else oracle),
                      description=str(meta.get("description", "")), meta=meta, tasks=tasks, folds=out,
                      n_windows=len(keys), missing=int(missing.size), first_missing=first_missing,
                      sha256=_sha256(path), columns=header)


# --------------------------------------------------------------------------- writing
def submission_columns(folds: list, forecasts: dict, *, cov: str = "diag") -> dict:
    """The columns of a submission of forecasts for every window of the folds.

    Parameters
    ----------
    folds : list of (str, Windows)
        :func:`benchmarks.external.windows.fold_windows`.
    forecasts : dict
        ``fold -> {"trajectory": TrajectoryForecast, "state": StateForecast}`` (either
        or both), N windows of the fold each, in the export's order.
    cov : {"diag", "full", "none"}, default "diag"
        How a trajectory covariance is written: ``var_`` columns, ``cov_`` columns,
        or left out.

    Returns
    -------
    dict
        Column name -> values, in file order.
    """
    cols: dict = {k: [] for k in KEY_COLUMNS}
    values: dict = {}
    for fold, w in folds:
        fc = forecasts[fold]
        H = next(iter(fc.values())).horizon
        ids = [w.trials[int(k)].trial_id for k in w.trial_index]
        cols["fold"] += [fold] * (len(w) * H)
        cols["trial_id"] += [i for i in ids for _ in range(H)]
        cols["t"].append(np.repeat(w.t, H))
        cols["step"].append(np.tile(np.arange(1, H + 1), len(w)))
        groups = column_groups(w.target_names, w.state_names)
        if TRAJECTORY in fc:
            tf = fc[TRAJECTORY]
            r = tf.mean.shape[-1]
            parts = {"mean": tf.mean.reshape(-1, r)}
            if tf.cov is not None and cov == "diag":
                parts["var"] = np.diagonal(tf.cov, axis1=2, axis2=3).reshape(-1, r)
            elif tf.cov is not None and cov == "full":
                iu = np.triu_indices(r)
                parts["cov"] = tf.cov[:, :, iu[0], iu[1]].reshape(-1, len(iu[0]))
            for g, arr in parts.items():
                for j, c in enumerate(groups[g]):
                    values.setdefault(c, []).append(arr[:, j])
        if STATE in fc:
            p = fc[STATE].probs
            for j, c in enumerate(groups["p"]):
                values.setdefault(c, []).append(p[:, :, j].reshape(-1))
    for k in ("t", "step"):
        cols[k] = np.concatenate(cols[k])
    return {**cols, **{c: np.concatenate(v) for c, v in values.items()}}


def write_submission(path, folds: list, forecasts: dict, *, method: str, fingerprint: str,
                     export: dict | None = None, oracle: bool = False, description: str = "",
                     cov: str = "diag") -> list[Path]:
    """Write forecasts as a submission (the table and its sidecar).

    Parameters
    ----------
    path : str or Path
        ``.csv`` or ``.parquet``.
    folds : list of (str, Windows)
    forecasts : dict
        See :func:`submission_columns`.
    method : str
        Its name in the tables.
    fingerprint : str
        The dataset fingerprint (the export sidecar's ``dataset.fingerprint``).
    export : dict, optional
        The window export's sidecar (:func:`benchmarks.external.windows.read_export`):
        its protocol and dataset spec are copied into the submission's sidecar, so
        that ``dvbench score`` needs no ``--windows``.
    oracle : bool, default False
        Whether the forecasts read labels of observed rows.
    description : str, default ""
    cov : {"diag", "full", "none"}, default "diag"

    Returns
    -------
    list of Path
        The table and the sidecar.
    """
    path = Path(path)
    write_table(path, submission_columns(folds, forecasts, cov=cov))
    meta = {"format": FORMAT, "method": method, "description": description, "oracle": bool(oracle),
            "dataset_fingerprint": fingerprint}
    if export is not None:
        meta["protocol"] = export["protocol"]
        meta["dataset"] = {k: v for k, v in export["dataset"].items() if k in ("spec", "name", "fingerprint",
                                                                               "synthetic")}
    atomic_write_text(sidecar_of(path), json.dumps(meta, indent=1) + "\n")
    return [path, sidecar_of(path)]
