"""Several tasks of one recording setup: their union vocabulary and pooled training sets.

JIGSAWS recorded Suturing, Knot_Tying and Needle_Passing with the same robot, the same
surgeons and one gesture vocabulary, of which each task uses a part (Needle_Passing
uses Suturing's G1-G6, G8 and G11; Knot_Tying G1 and G11-G15). A model of one task
can train on the others' trials too: :func:`pool_tasks` joins them in one
:class:`~dvbase.data.TrialSet` whose vocabulary starts with the target task's own
states, in its order (so a target-task trial keeps its state indices) and goes on
with the gestures only the other tasks have (:func:`union_vocabulary`); states are
matched by name.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .trial import UNLABELED, TrialSet


def union_vocabulary(target: TrialSet, others: Sequence[TrialSet]) -> tuple:
    """The target's state names, then those only the others have, in order of appearance.

    Parameters
    ----------
    target : TrialSet
    others : sequence of TrialSet

    Returns
    -------
    tuple of str
        Length K >= ``target.n_states``; its first ``target.n_states`` names are
        ``target.state_names``.
    """
    names = list(target.state_names)
    for ts in others:
        names += [s for s in ts.state_names if s not in names]
    return tuple(names)


def with_vocabulary(trials: TrialSet, state_names: Sequence[str], name: str | None = None) -> TrialSet:
    """The same trials with their states re-indexed into ``state_names`` (matched by name).

    Parameters
    ----------
    trials : TrialSet
    state_names : sequence of str
        Must hold every state name of ``trials``.
    name : str, optional
        The new set's name (``trials.name`` by default).

    Raises
    ------
    ValueError
        A state of ``trials`` that ``state_names`` lacks (named).
    """
    vocab = tuple(str(s) for s in state_names)
    missing = [s for s in trials.state_names if s not in vocab]
    if missing:
        raise ValueError(f"{trials.name}: states {missing} are not in the vocabulary {vocab}")
    if vocab == trials.state_names:
        out = trials
    else:
        lookup = np.array([vocab.index(s) for s in trials.state_names] + [UNLABELED], dtype=np.int64)

        def remap(t):  # index -1 (unlabeled) reads the last entry, which is -1 again
            return t.replace(states=lookup[t.states])

        out = TrialSet([remap(t) for t in trials], trials.name, vocab, trials.quirks)
    if name is not None and name != out.name:
        out = TrialSet(out.trials, name, out.state_names, out.quirks)
    return out


def pool_tasks(target: TrialSet, others: Sequence[TrialSet], include_target: bool = True) -> TrialSet:
    """The target's trials and the others' in one set, in their union vocabulary.

    Parameters
    ----------
    target : TrialSet
        The task a model is scored on (its trials come first).
    others : sequence of TrialSet
        Trials of other tasks with the same kinematic series, targets and rate.
    include_target : bool, default True
        False: only the others' trials (training for a task never seen), still in
        the vocabulary that lists the target's states first.

    Returns
    -------
    TrialSet
        Named after ``target``; vocabulary :func:`union_vocabulary`.

    Raises
    ------
    ValueError
        A set whose kinematic series, targets, events or rate differ from the
        target's (the message names both sets and the field).
    """
    vocab = union_vocabulary(target, others)
    trials = list(with_vocabulary(target, vocab).trials) if include_target else []
    for ts in others:
        for field in ("kinematic_names", "target_names", "event_names", "rate_hz"):
            if len(ts) and len(target) and getattr(ts, field) != getattr(target, field):
                raise ValueError(f"cannot pool {ts.name} with {target.name}: their {field} differ "
                                 f"({getattr(ts, field)!r} against {getattr(target, field)!r})")
        trials += with_vocabulary(ts, vocab).trials
    return TrialSet(trials, target.name, vocab, target.quirks)


def shared_states(target: TrialSet, other: TrialSet) -> tuple:
    """The state names ``target`` and ``other`` both have, in the target's order.

    Parameters
    ----------
    target, other : TrialSet

    Returns
    -------
    tuple of str
    """
    theirs = set(other.state_names)
    return tuple(s for s in target.state_names if s in theirs)
