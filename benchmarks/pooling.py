"""Training across tasks: which tasks' trials a method fits on, and the choice on the validation user.

A run of several tasks (``--dataset jigsaws:JIGSAWS``) scores each method on one task
at a time. By default a method fits on that task's training users (``same``); with
``train_tasks`` it fits on those users' trials of other tasks too:

- ``"same"``: the target task only (the default);
- ``"all"``: every task of the dataset folder;
- a list of task names: those tasks (the target task is always included);
- ``"choose"``: fit both ``same`` and ``all`` and keep, per forecast kind
  (trajectory, state, current-state estimate), the one that scores better on the
  fold's validation user (:func:`choose_on_validation`);
- ``"unseen"``: every *other* task and not the target: the method never sees a
  trial of the task it is scored on (``dvbench study tasks``). Its validation user's
  trials are those of the other tasks too.

The held-out user and the fold's validation user are left out of every task's
training data; validation stays on the target task (but for ``unseen``). State models train in the union
vocabulary (:func:`dvbase.data.tasks.pool_tasks`, gestures matched by name) and their
forecasts are masked to the target task's vocabulary (:func:`mask_to_task`), so a
pooled state model never predicts a gesture the target task does not have.

It is set for a whole run (``--train-tasks``, ``train_tasks`` in the TOML file), per
method (``[method_params.NAME] train_tasks = "all"``), or by the method's name,
``NAME@all``, ``NAME@choose``, ``NAME@Suturing+Needle_Passing``, so that pooled and
same-task rows sit side by side in one run.
"""

from __future__ import annotations

import numpy as np

from dvbase.data import TrialSet, make_windows
from dvbase.data.tasks import pool_tasks, shared_states, with_vocabulary
from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY, StateForecast

from .errors import ConfigError

SAME, ALL, CHOOSE, UNSEEN = "same", "all", "choose", "unseen"
KEYWORDS = (SAME, ALL, CHOOSE, UNSEEN)
ALLOWED = "allowed: same, all, choose, unseen, or task names (a list, or joined by ',' or '+')"


def check_train_tasks(value, what: str = "train_tasks"):
    """``value`` as ``"same"``, ``"all"``, ``"choose"`` or a tuple of task names.

    Parameters
    ----------
    value : str or sequence of str
        A keyword, a list of names, or names joined by ``,`` or ``+``.
    what : str
        The option's name in the message.

    Raises
    ------
    ConfigError
        Not a string or list of strings, or an empty list.
    """
    if isinstance(value, str):
        text = value.strip()
        if text in KEYWORDS:
            return text
        names = [t.strip() for t in text.replace("+", ",").split(",") if t.strip()]
    elif isinstance(value, (list, tuple)) and all(isinstance(t, str) for t in value):
        names = [t.strip() for t in value if t.strip()]
    else:
        raise ConfigError(f"bad {what} {value!r}; {ALLOWED}")
    if not names:
        raise ConfigError(f"bad {what} {value!r}: no task; {ALLOWED}")
    if len(names) == 1 and names[0] in KEYWORDS:
        return names[0]
    return tuple(dict.fromkeys(names))


def label(value) -> str:
    """How a train_tasks value is written in names and records: ``all``, ``Suturing+Needle_Passing``."""
    return value if isinstance(value, str) else "+".join(value)


def candidates(value, target: str, tasks) -> list[tuple[str, tuple]]:
    """The training sets a method is fitted on for ``target``: ``[(label, other tasks), ...]``.

    Parameters
    ----------
    value : str or tuple
        A :func:`check_train_tasks` value.
    target : str
        The task being scored.
    tasks : sequence of str
        Every task the dataset folder holds (what ``all`` means).

    Returns
    -------
    list of (str, tuple of str)
        One entry, or two for ``choose`` (``same`` first); the other tasks exclude
        the target (for ``unseen`` they are all the fit sees).

    Raises
    ------
    ConfigError
        A task name the dataset folder does not hold.
    """
    others = tuple(t for t in tasks if t != target)
    if value == SAME:
        return [(SAME, ())]
    if value == ALL:
        return [(ALL, others)]
    if value == CHOOSE:
        return [(SAME, ()), (ALL, others)]
    if value == UNSEEN:
        if not others:
            raise ConfigError("train_tasks 'unseen' needs a dataset of two tasks or more")
        return [(UNSEEN, others)]
    unknown = [t for t in value if t not in tasks]
    if unknown:
        raise ConfigError(f"train_tasks: task {unknown[0]!r} is not in the dataset; its tasks: {', '.join(tasks)}")
    return [(label(value), tuple(t for t in value if t != target))]


def check_pooling(method: str, method_tasks, target, others: dict) -> None:
    """A one-line error when ``method`` cannot pool ``target`` with ``others``.

    Parameters
    ----------
    method : str
    method_tasks : sequence of str
        What the method does (``trajectory``, ``state``, ``estimate``).
    target : TrialSet
        The target task's trials.
    others : dict of str to TrialSet
        The other tasks it would train on.

    Raises
    ------
    ConfigError
        A task whose target variables differ from the target task's, or, for a state
        method, a task with no gesture in common with it.
    """
    for name, ts in others.items():
        if TRAJECTORY in method_tasks and tuple(ts.target_names) != tuple(target.target_names):
            raise ConfigError(f"{method}: cannot pool task {name} with {target.name}: they share no target "
                              f"names ({', '.join(ts.target_names)} against {', '.join(target.target_names)})")
        if (STATE in method_tasks or ESTIMATE in method_tasks) and not shared_states(target, ts):
            raise ConfigError(f"{method}: cannot pool task {name} with {target.name}: they have no gesture in "
                              f"common ({', '.join(ts.state_names)} against {', '.join(target.state_names)})")


def training_data(train, valid, others: list, unseen: bool = False, valid_others: list = ()):
    """The fit's training and validation sets when ``others`` are pooled with ``train``.

    Parameters
    ----------
    train : TrialSet
        The target task's training users.
    valid : TrialSet or None
        Its validation user.
    others : list of TrialSet
        Other tasks' trials (the held-out and validation users already left out).
    unseen : bool, default False
        Train on ``others`` alone and validate on ``valid_others``: the target
        task's trials are not used at all.
    valid_others : list of TrialSet
        The validation user's trials of the other tasks (for ``unseen``).

    Returns
    -------
    train, valid : TrialSet
        In the union vocabulary (``train`` unchanged when ``others`` is empty);
        ``valid`` None when there is no validation user (or, for ``unseen``, when
        it has no trial of another task).
    """
    if not others:
        return train, valid
    pooled = pool_tasks(train, others, include_target=not unseen)
    if unseen:
        trials = [t for ts in valid_others for t in with_vocabulary(ts, pooled.state_names).trials]
        return pooled, TrialSet(trials, train.name, pooled.state_names, train.quirks) if trials else None
    return pooled, None if valid is None else with_vocabulary(valid, pooled.state_names)


def mask_to_task(forecasts: dict, n_states: int, state_names) -> dict:
    """Forecasts in the union vocabulary cut to the target task's first ``n_states`` states.

    The probability of the other tasks' gestures is dropped and the rest
    renormalised; a row with no mass left is uniform over the task's states.

    Parameters
    ----------
    forecasts : dict
        :func:`benchmarks.run.jobs.forecast_all`'s output: ``state`` (StateForecast,
        (N, H, K_union)), ``estimate`` ((N, K_union)), ``trajectory``.
    n_states : int
        K of the target task.
    state_names : sequence of str
        Its vocabulary.
    """
    def cut(p):
        p = np.asarray(p, dtype=np.float64)[..., :n_states]
        total = p.sum(axis=-1, keepdims=True)
        return np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / n_states)

    out = dict(forecasts)
    if STATE in out and out[STATE].probs.shape[-1] != n_states:
        out[STATE] = StateForecast(cut(out[STATE].probs), tuple(state_names))
    if ESTIMATE in out and np.shape(out[ESTIMATE])[-1] != n_states:
        out[ESTIMATE] = cut(out[ESTIMATE])
    return out


def validation_scores(forecasts: dict, windows) -> dict:
    """One number per forecast kind on the validation user's windows, lower is better.

    Trajectory: the MAE over windows, steps and target variables; state: the error
    rate over every step's labeled frames; estimate: the current-frame error rate.
    A kind with nothing to score (no labeled frame) is left out.

    Parameters
    ----------
    forecasts : dict
        :func:`benchmarks.run.jobs.forecast_all` of ``windows``, in the target vocabulary.
    windows : Windows
    """
    out = {}
    if TRAJECTORY in forecasts:
        fc = forecasts[TRAJECTORY]
        err = np.abs(fc.mean - np.asarray(windows.future_targets[:, :fc.horizon], dtype=np.float64))
        if np.isfinite(err).any():
            out[TRAJECTORY] = float(np.nanmean(err))
    if STATE in forecasts:
        probs = forecasts[STATE].probs
        true = np.asarray(windows.future_states[:, :probs.shape[1]])
        lab = true >= 0
        if lab.any():
            out[STATE] = float(np.mean(probs.argmax(axis=-1)[lab] != true[lab]))
    if ESTIMATE in forecasts:
        true = np.asarray(windows.states[:, -1])
        lab = true >= 0
        if lab.any():
            out[ESTIMATE] = float(np.mean(np.asarray(forecasts[ESTIMATE]).argmax(axis=-1)[lab] != true[lab]))
    return out


def choose_on_validation(scores: dict, kinds) -> dict:
    """Per forecast kind, the candidate with the lowest validation score.

    Parameters
    ----------
    scores : dict of str to dict
        ``{label: validation_scores(...)}``, in candidate order.
    kinds : sequence of str
        The forecast kinds of the method.

    Returns
    -------
    dict of str to str
        Kind -> label; the first candidate (``same``) where no candidate could be
        scored, or where no other is better by more than a relative 1e-9 (a tie:
        a Kalman filter tuned to the same limit on both sets scores the same up to
        rounding).
    """
    labels = list(scores)
    chosen = {}
    for kind in kinds:
        best = labels[0]
        for lb in labels:
            mine, theirs = scores[lb].get(kind), scores[best].get(kind)
            if mine is not None and (theirs is None or mine < theirs - 1e-9 * abs(theirs)):
                best = lb
        chosen[kind] = best
    return chosen


def validation_windows(valid, t_obs: int, horizon: int):
    """The validation user's windows for the choice, or None when it has none.

    Parameters
    ----------
    valid : TrialSet or None
    t_obs, horizon : int
        Rows observed and forecast.

    Returns
    -------
    Windows or None
    """
    if valid is None:
        return None
    w = make_windows(valid, t_obs=t_obs, horizon=horizon)
    return w if len(w) else None
