"""Dataset specs of the command line: ``synthetic``, ``jigsaws:PATH``, ``table:SPEC``.

``jigsaws:PATH`` names one task folder (``JIGSAWS/Suturing``) or a folder of task
folders (the release's ``JIGSAWS/``): then each task is its own benchmark
(:func:`task_selection`), all of them or those named after a colon,
``jigsaws:JIGSAWS:Knot_Tying,Needle_Passing``.
"""

from __future__ import annotations

import os
import re

from dvbase.data import TrialSet, load_jigsaws
from dvbase.data.jigsaws import task_folders
from dvbase.data.synthetic import make_synthetic
from dvbase.data.table import load_table

KINDS = ("synthetic", "jigsaws:PATH", "table:SPEC")


class DatasetSpecError(ValueError):
    """A dataset spec that names no known kind."""


def parse_dataset(spec: str) -> tuple[str, str | None]:
    """``(kind, path)`` of a dataset spec.

    A bare path is understood too: a ``.toml`` file is a table spec, a folder a
    JIGSAWS copy.
    """
    spec = str(spec).strip()
    if spec == "synthetic":
        return "synthetic", None
    kind, sep, path = spec.partition(":")
    if sep and kind in ("jigsaws", "table"):
        if not path:
            raise DatasetSpecError(f"dataset {spec!r} needs a path after '{kind}:'")
        return kind, os.path.expanduser(path)
    expanded = os.path.expanduser(spec)
    if expanded.endswith(".toml") and os.path.isfile(expanded):
        return "table", expanded
    if os.path.isdir(expanded):
        return "jigsaws", expanded
    raise DatasetSpecError(f"unknown dataset {spec!r}; allowed: {', '.join(KINDS)}")


def task_selection(spec: str) -> tuple[str, tuple] | None:
    """``(root, tasks)`` when ``spec`` names a folder of JIGSAWS task folders, else None.

    Parameters
    ----------
    spec : str
        ``jigsaws:ROOT`` (every task folder in ROOT) or ``jigsaws:ROOT:T1,T2`` (those
        tasks, in that order); a bare folder path is read as ``jigsaws:``.

    Returns
    -------
    (str, tuple of str) or None
        The root folder and the tasks to run; None for any other dataset (one task
        folder, ``synthetic``, a table spec).

    Raises
    ------
    DatasetSpecError
        A task name that is not a task folder of ROOT, or a ROOT that does not
        exist (with a task list after it); the message lists the task folders.
    """
    kind, path = parse_dataset(spec)
    if kind != "jigsaws":
        return None
    root, tasks = path, None
    head, sep, tail = path.rpartition(":")
    if sep and head and re.fullmatch(r"[\w\s,.-]+", tail) and not os.path.isdir(path):
        root, tasks = head, [t.strip() for t in tail.split(",") if t.strip()]
        if not os.path.isdir(root):
            raise DatasetSpecError(f"dataset {spec!r}: {root} does not exist; give the folder that holds "
                                   "the JIGSAWS task folders")
        if not tasks:
            raise DatasetSpecError(f"dataset {spec!r} names no task after '{root}:'")
    have = task_folders(root)
    if not have:
        if tasks is not None:
            raise DatasetSpecError(f"dataset {spec!r}: {root} holds no JIGSAWS task folder "
                                   "(one with kinematics/AllGestures)")
        return None
    if tasks is None:
        return root, have
    unknown = [t for t in tasks if t not in have]
    if unknown:
        raise DatasetSpecError(f"dataset {spec!r}: task {unknown[0]!r} is not in {root}; "
                               f"its tasks: {', '.join(have)}")
    return root, tuple(dict.fromkeys(tasks))


def load_tasks(root: str, tasks, *, rate_hz: float = 10.0, strict: bool = False) -> dict:
    """Each task of a JIGSAWS folder as its own :class:`~dvbase.data.TrialSet`.

    Parameters
    ----------
    root : str
        The folder that holds the task folders.
    tasks : sequence of str
        Task folder names.
    rate_hz : float, default 10.0
    strict : bool, default False

    Returns
    -------
    dict of str to TrialSet
        In the order of ``tasks``.
    """
    return {t: load_jigsaws(root, task=t, rate_hz=rate_hz, strict=strict) for t in tasks}


def load_dataset(spec: str, *, rate_hz: float = 10.0, synthetic: dict | None = None,
                 strict: bool = False) -> TrialSet:
    """Load the dataset a spec names.

    Parameters
    ----------
    spec : str
        ``synthetic``, ``jigsaws:PATH`` or ``table:SPEC`` (see :func:`parse_dataset`).
    rate_hz : float, default 10.0
        Rate of the rows (JIGSAWS and synthetic are resampled from 30 Hz).
    synthetic : dict, optional
        Keyword arguments of :func:`~dvbase.data.synthetic.make_synthetic`.
    strict : bool, default False
        Raise on data quirks instead of warning.
    """
    kind, path = parse_dataset(spec)
    selection = task_selection(spec) if kind == "jigsaws" else None
    if selection is not None:
        root, tasks = selection
        if len(tasks) > 1:
            raise DatasetSpecError(f"dataset {spec!r} holds {len(tasks)} tasks ({', '.join(tasks)}); this "
                                   f"command takes one: jigsaws:{os.path.join(root, tasks[0])}")
        return load_jigsaws(root, task=tasks[0], rate_hz=rate_hz, strict=strict)
    if kind == "synthetic":
        return make_synthetic(rate_hz=rate_hz, **(synthetic or {}))
    if kind == "jigsaws":
        return load_jigsaws(path, rate_hz=rate_hz, strict=strict)
    ts = load_table(path, strict=strict)
    if ts.rate_hz != rate_hz:
        ts = ts.resample(rate_hz)
    return ts
