"""``dvbench windows export``: the evaluation windows of every LOUO fold, as a documented file.

The windows are the ones ``dvbench run`` scores: for each fold (one held-out user),
:func:`dvbase.data.make_windows` of that user's trials with the run's ``t_obs`` and
longest horizon, stride 1. Three files go out, side by side::

    OUT.csv (or OUT.parquet)    one row per window: WINDOW_COLUMNS
    OUT.json                    the sidecar: dataset and its fingerprint, the protocol (folds,
                                training and validation users, t_obs, horizons), every
                                column's meaning, the rules of a submission
    OUT.inputs.csv (--inputs)   the observed rows: for each trial, rows 0 .. the last row any
                                of its windows observes, with the kinematics and positions

The inputs file holds what the project's own predictors are handed
(:meth:`dvbase.data.Windows.causal`): every trial cut after the last row any window
observes, no labels, no future. Window ``(trial, t)`` may read rows ``<= t`` of its
trial and nothing else (a window model its own ``t_obs`` rows ``t - t_obs + 1 .. t``).
:func:`fold_windows` rebuilds the same windows, in the same order, for scoring.
"""

from __future__ import annotations

import importlib.metadata as md
import json
from pathlib import Path

import numpy as np

from dvbase.data import leave_one_user_out, make_windows

from ..config import ConfigError
from ..datasets import DatasetSpecError, load_dataset
from ..results import atomic_write_text
from .tabular import table_format, write_table

FORMAT = "dvbench-windows/1"

WINDOW_COLUMNS = {
    "fold": "the held-out user of the LOUO fold that scores this window (a user's windows all belong to "
            "the fold that holds the user out)",
    "window": "position of the window in its fold, 0-based: the order in which `dvbench run` forecasts them",
    "trial_id": "the trial (recording) the window is cut from",
    "user": "the trial's user (the same as fold)",
    "first_row": "first observed row, t - t_obs + 1 (rows are 0-based, at rate_hz)",
    "t": "last observed row (0-based, at rate_hz); forecast step h is for row t + h",
    "frame": "30 Hz video and kinematics frame of row t (the JIGSAWS files' frame index, 0-based)",
}
"""Columns of the windows file and their meaning (written into the sidecar)."""

INPUT_KEY_COLUMNS = {
    "fold": "the held-out user of the fold whose windows read this row",
    "trial_id": "the trial",
    "user": "the trial's user",
    "row": "row of the trial, 0-based at rate_hz; window (trial_id, t) may read rows <= t only",
    "frame": "30 Hz video and kinematics frame of the row",
}
"""Key columns of the inputs file; the kinematics, positions and events follow, one column each."""

RULES = (
    "A forecast for window (trial_id, t) may use rows <= t of that trial (inputs file) and, to train, "
    "anything of the fold's train_users and valid_user; nothing of a later row, nothing of another "
    "trial of the held-out user.",
    "The state labels of observed rows are not exported: a method that reads them (from the dataset) "
    "is an oracle and must say so (\"oracle\": true in the submission's sidecar, or --oracle).",
    "Select epochs and hyperparameters on each fold's valid_user, never on the held-out user.",
    "Submit for every window of every fold listed here, steps 1 .. protocol.horizon: see docs/external.md.",
)


def _version() -> str | None:
    try:
        return md.version("dvbench")
    except md.PackageNotFoundError:  # pragma: no cover
        return None


def load_trials(spec: str, rate_hz: float = 10.0, synthetic: dict | None = None):
    """The dataset a spec names, its loading errors as one-line :class:`ConfigError`.

    Parameters
    ----------
    spec : str
        ``synthetic``, ``jigsaws:PATH`` or ``table:SPEC``.
    rate_hz : float, default 10.0
    synthetic : dict, optional
        ``make_synthetic`` options.

    Returns
    -------
    TrialSet
    """
    try:
        return load_dataset(spec, rate_hz=rate_hz, synthetic=synthetic)
    except DatasetSpecError as e:
        raise ConfigError(str(e)) from None
    except (OSError, ValueError, TypeError) as e:
        raise ConfigError(f"cannot load dataset {spec!r}: {e}".replace("\n", " ")) from None


def export_protocol(config, trials) -> dict:
    """The evaluation protocol of a run configuration on a dataset: folds, users, windows.

    Parameters
    ----------
    config : RunConfig
        Its ``t_obs``, ``horizons``, ``folds``, ``validation`` and ``seed`` are used, as
        ``dvbench run`` uses them (the validation user of each fold drawn the same way).
    trials : TrialSet

    Returns
    -------
    dict
        ``split, rate_hz, t_obs, horizons, horizon, stride, validation, seed, folds``;
        each fold ``fold, test_user, train_users, valid_user, trials, n_windows``.

    Raises
    ------
    ConfigError
        A fold user not in the data, too few users, or a held-out user with no trial
        of ``t_obs + max(horizons)`` rows.
    """
    try:
        folds = list(leave_one_user_out(trials, users=config.folds, validation=config.validation,
                                        seed=config.seed))
    except KeyError as e:
        raise ConfigError(f"bad --folds: {e.args[0]}") from None
    except ValueError as e:
        raise ConfigError(str(e)) from None
    horizon = max(config.horizons)
    need = config.t_obs + horizon
    short = [f.test_user for f in folds if all(len(t) < need for t in f.test)]
    if short:
        raise ConfigError(f"user(s) {short} have no trial of t_obs + max horizon = {need} rows; "
                          "use shorter --horizons or --t-obs")
    out = []
    for f in folds:
        n = len(make_windows(f.test, t_obs=config.t_obs, horizon=horizon))
        out.append({"fold": f.test_user, "test_user": f.test_user, "train_users": list(f.train.users()),
                    "valid_user": f.valid_user, "trials": [t.trial_id for t in f.test], "n_windows": n})
    return {"split": "leave-one-user-out", "rate_hz": float(trials.rate_hz), "t_obs": int(config.t_obs),
            "horizons": [int(h) for h in config.horizons], "horizon": int(horizon), "stride": 1,
            "validation": bool(config.validation), "seed": int(config.seed), "folds": out}


def fold_windows(trials, protocol: dict) -> list:
    """The windows of each fold of a protocol, in the export's order.

    Parameters
    ----------
    trials : TrialSet
        The dataset the protocol was made on.
    protocol : dict
        :func:`export_protocol` (or the ``protocol`` block of an export's sidecar).

    Returns
    -------
    list of (str, Windows)
        ``(fold, windows)``; the windows carry their futures (``horizon`` steps) for
        scoring.
    """
    out = []
    for f in protocol["folds"]:
        test = trials.select(users=f["test_user"])
        out.append((f["fold"], make_windows(test, t_obs=int(protocol["t_obs"]), horizon=int(protocol["horizon"]))))
    return out


def window_columns(folds: list) -> dict:
    """The windows file's columns (:data:`WINDOW_COLUMNS`) of :func:`fold_windows`."""
    cols: dict = {k: [] for k in WINDOW_COLUMNS}
    for fold, w in folds:
        ids = [tr.trial_id for tr in w.trials]
        users = [tr.user for tr in w.trials]
        frames = [tr.frame_index for tr in w.trials]
        ti = w.trial_index
        cols["fold"] += [fold] * len(w)
        cols["window"].append(np.arange(len(w)))
        cols["trial_id"] += [ids[k] for k in ti]
        cols["user"] += [users[k] for k in ti]
        cols["first_row"].append(w.t - w.t_obs + 1)
        cols["t"].append(w.t)
        cols["frame"].append(np.array([frames[k][t] for k, t in zip(ti, w.t)], dtype=np.int64))
    for k in ("window", "first_row", "t", "frame"):
        cols[k] = np.concatenate(cols[k]) if cols[k] else np.empty(0, np.int64)
    return cols


def input_names(trials) -> dict:
    """The value columns of the inputs file by kind: ``kinematics``, ``targets``, ``events``.

    Raises
    ------
    ValueError
        A name that two kinds share, or that is a key column.
    """
    kinds = {"kinematics": list(trials.kinematic_names), "targets": list(trials.target_names),
             "events": list(trials.event_names or ())}
    names = [n for v in kinds.values() for n in v] + list(INPUT_KEY_COLUMNS)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{trials.name}: column name(s) {twice} are used twice in the inputs file")
    return kinds


def input_columns(folds: list) -> dict:
    """The inputs file's columns: each trial's rows 0 .. the last row its windows observe.

    Parameters
    ----------
    folds : list of (str, Windows)
        :func:`fold_windows`.

    Returns
    -------
    dict
        :data:`INPUT_KEY_COLUMNS`, then one column per kinematic input, target and
        event (:func:`input_names`).
    """
    kinds = input_names(folds[0][1].trials)
    cols: dict = {k: [] for k in INPUT_KEY_COLUMNS}
    values: dict = {n: [] for v in kinds.values() for n in v}
    for fold, w in folds:
        for sel, past in w.causal().by_trial():  # each trial cut after the last row a window observes
            n = len(past)
            cols["fold"] += [fold] * n
            cols["trial_id"] += [past.trial_id] * n
            cols["user"] += [past.user] * n
            cols["row"].append(np.arange(n))
            cols["frame"].append(np.asarray(past.frame_index, dtype=np.int64))
            for kind, attr in (("kinematics", "kinematics"), ("targets", "targets"), ("events", "events")):
                arr = getattr(past, attr)
                for j, name in enumerate(kinds[kind]):
                    values[name].append(np.asarray(arr[:, j], dtype=np.float64 if kind != "events" else np.int64))
    for k in ("row", "frame"):
        cols[k] = np.concatenate(cols[k])
    return {**cols, **{n: np.concatenate(v) for n, v in values.items()}}


def dataset_block(spec: str, trials, synthetic: dict | None = None) -> dict:
    """What the sidecar says of the dataset: spec, name, fingerprint, names, users.

    Parameters
    ----------
    spec : str
        The ``--dataset`` spec it was loaded from.
    trials : TrialSet
    synthetic : dict, optional
        The ``make_synthetic`` options, for ``spec == "synthetic"`` (so that the
        same set can be made again to score).
    """
    s = trials.summary()
    out = {"spec": spec, "name": trials.name, "fingerprint": trials.fingerprint(), "rate_hz": float(trials.rate_hz),
           "n_trials": s["n_trials"], "users": s["users"], "target_names": list(trials.target_names),
           "state_names": list(trials.state_names), "kinematic_names": list(trials.kinematic_names),
           "event_names": list(trials.event_names or ())}
    if spec == "synthetic":
        out["synthetic"] = dict(synthetic or {})
    return out


def sidecar_path(path) -> Path:
    """The JSON sidecar of a table file: the same name with ``.json``."""
    return Path(path).with_suffix(".json")


def inputs_path(path) -> Path:
    """The inputs file of an export: ``OUT.inputs.csv`` beside ``OUT.csv`` (``.parquet`` likewise)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.inputs{path.suffix}")


def export_windows(trials, config, out, *, inputs: bool = False, spec: str | None = None) -> list[Path]:
    """Write the windows file, its sidecar and (with ``inputs``) the observed rows.

    Parameters
    ----------
    trials : TrialSet
    config : RunConfig
        ``t_obs``, ``horizons``, ``folds``, ``validation``, ``seed`` (and ``synthetic``
        for the sidecar).
    out : str or Path
        The windows file, ``.csv`` or ``.parquet``; the sidecar is ``.json`` beside it.
    inputs : bool, default False
        Also write ``OUT.inputs.csv`` (``.parquet``): every row a causal predictor
        is handed.
    spec : str, optional
        The dataset spec (``config.dataset`` by default).

    Returns
    -------
    list of Path
        The files written (the sidecar last).
    """
    out = Path(out)
    table_format(out)
    protocol = export_protocol(config, trials)
    folds = fold_windows(trials, protocol)
    written = [write_table(out, window_columns(folds))]
    columns = {"windows": WINDOW_COLUMNS}
    if inputs:
        cols = input_columns(folds)
        written.append(write_table(inputs_path(out), cols))
        kinds = input_names(trials)
        columns["inputs"] = {**INPUT_KEY_COLUMNS,
                             **{n: "kinematic input (as the loader names it)" for n in kinds["kinematics"]},
                             **{n: "end-effector position, mm, camera frame (a target)" for n in kinds["targets"]},
                             **{n: "system event, 0 or 1" for n in kinds["events"]}}
    meta = {"format": FORMAT, "dvbench": _version(),
            "dataset": dataset_block(spec or config.dataset, trials, getattr(config, "synthetic", None)),
            "protocol": protocol, "n_windows": sum(len(w) for _, w in folds),
            "files": {"windows": out.name, "inputs": inputs_path(out).name if inputs else None},
            "columns": columns, "rules": list(RULES),
            "submission": "docs/external.md: a long table keyed by fold, trial_id, t, step with mean_<target>, "
                          "optional var_<target> / cov_<a>_<b> / sample_<target>, and p_<state> columns, "
                          "plus a sidecar with dataset_fingerprint"}
    side = sidecar_path(out)
    atomic_write_text(side, json.dumps(meta, indent=1) + "\n")
    return written + [side]


def read_export(path) -> dict:
    """An export's sidecar, from its path or the path of its windows file.

    Raises
    ------
    ConfigError
        No such file, not JSON, or not a window export.
    """
    path = Path(path)
    side = path if path.suffix == ".json" else sidecar_path(path)
    try:
        meta = json.loads(side.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no window export sidecar {side}; give the .json that `dvbench windows export` "
                          "wrote") from None
    except (OSError, ValueError) as e:
        raise ConfigError(f"cannot read {side}: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or "protocol" not in meta:
        raise ConfigError(f"{side} is not a window export's sidecar (format {FORMAT!r})")
    return meta
