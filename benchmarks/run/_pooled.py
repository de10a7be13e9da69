"""The other tasks' data a pooled job trains on (``train_tasks``), and the cache key of such a fit."""

from __future__ import annotations

from ..config import RunConfig
from ..pooling import check_train_tasks
from .cache import cache_key


def method_train_tasks(spec, config: RunConfig):
    """The tasks a method trains on: its name's (``NAME@all``), its ``method_params``', else the run's.

    Parameters
    ----------
    spec : MethodSpec
    config : RunConfig

    Returns
    -------
    str or tuple of str
        A :func:`benchmarks.pooling.check_train_tasks` value.
    """
    if spec.train_tasks is not None:
        return spec.train_tasks
    given = config.method_params.get(spec.name, {}).get("train_tasks")
    if given is not None:
        return check_train_tasks(given, f"[method_params.{spec.name}] train_tasks")
    return check_train_tasks(config.train_tasks)


def fold_other_tasks(fold, others: dict) -> dict:
    """The other tasks' trials a pooled fit of ``fold`` may train on: all but its held-out and validation users.

    Parameters
    ----------
    fold : Fold
    others : dict of str to TrialSet
    """
    out = {}
    for task, ts in others.items():
        leave = [u for u in (fold.test_user, fold.valid_user) if u is not None and u in ts.users()]
        out[task] = ts.select(exclude=leave) if leave else ts
    return out


def fold_valid_other_tasks(fold, others: dict) -> dict:
    """The validation user's trials of the other tasks (where a fit on them alone validates, ``unseen``).

    Parameters
    ----------
    fold : Fold
    others : dict of str to TrialSet

    Returns
    -------
    dict of str to TrialSet
        Only the tasks that hold a trial of that user.
    """
    if fold.valid_user is None:
        return {}
    return {task: ts.select(users=[fold.valid_user]) for task, ts in others.items() if fold.valid_user in ts.users()}


def pooled_key(base: dict, fold_others: dict | None, user: str, other_tasks: tuple, unseen: bool = False,
                fold_valid_others: dict | None = None) -> str:
    """The cache key of a fit on ``base``'s training trials plus those of ``other_tasks``.

    Without other tasks it is the key of a run of one task, so such a run's cache serves it.
    ``unseen``: on the other tasks' trials alone, validated on the validation user's trials of them.

    Parameters
    ----------
    base : dict
        The key parts of the fit on the task's own training trials (``base["train"]`` their ids).
    fold_others, fold_valid_others : dict, optional
        Per held-out user, :func:`fold_other_tasks` and :func:`fold_valid_other_tasks`.
    user : str
        The fold's held-out user.
    other_tasks : tuple of str
    unseen : bool, default False
    """
    if not other_tasks:
        return cache_key(base)
    extra = [fold_others[user][t] for t in other_tasks]
    if unseen:
        valid = [fold_valid_others[user][t] for t in other_tasks if t in fold_valid_others[user]]
        return cache_key({**base, "train": [t.trial_id for ts in extra for t in ts],
                          "valid": [t.trial_id for ts in valid for t in ts], "train_tasks": list(other_tasks),
                          "unseen": True, "others": [ts.fingerprint() for ts in extra + valid]})
    return cache_key({**base, "train": base["train"] + [t.trial_id for ts in extra for t in ts],
                      "train_tasks": list(other_tasks), "others": [ts.fingerprint() for ts in extra]})
