"""Leave-one-user-out (LOUO) cross-validation splits."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from .trial import TrialSet


@dataclass(frozen=True)
class Fold:
    """One LOUO fold.

    Unpacks as ``train, test`` so that ``for train, test in leave_one_user_out(ts)``
    works; ``valid`` (a user drawn from the training users, excluded from ``train``)
    is there when validation was asked for.

    Attributes
    ----------
    test_user : str
    train, test : TrialSet
    valid : TrialSet or None
    index : int
        Position of the fold in sorted-user order.
    """

    test_user: str
    train: TrialSet
    test: TrialSet
    valid: TrialSet | None = None
    index: int = 0

    def __iter__(self):
        return iter((self.train, self.test))

    @property
    def valid_user(self) -> str | None:
        """The validation user, or None without a validation split."""
        return None if self.valid is None else self.valid.users()[0]

    @property
    def train_and_valid(self) -> TrialSet:
        """All training users (``train`` plus ``valid``)."""
        return self.train.union(self.valid)


def leave_one_user_out(trials: TrialSet, *, users: Sequence[str] | None = None,
                       validation: bool = False, seed: int = 0) -> Iterator[Fold]:
    """Folds that each hold out one user.

    Parameters
    ----------
    trials : TrialSet
    users : sequence of str, optional
        Only the folds that hold out these users (all users by default).
    validation : bool, default False
        Also hold out one training user per fold as ``valid``, drawn with a
        generator seeded by ``(seed, fold index)`` so every run draws the same,
        among the training users with a labeled frame (all of them when none has
        one), so that state models can select on it too.
    seed : int, default 0

    Yields
    ------
    Fold

    Raises
    ------
    KeyError
        ``users`` names a user not in the data.
    ValueError
        Fewer than two users (three with validation).
    """
    all_users = trials.users()
    need = 3 if validation else 2
    if len(all_users) < need:
        raise ValueError(
            f"{trials.name}: leave-one-user-out needs at least {need} users, found {list(all_users)}"
        )
    chosen = all_users if users is None else tuple(users)
    missing = sorted(set(chosen) - set(all_users))
    if missing:
        raise KeyError(f"{trials.name}: no user(s) {missing}; users are {list(all_users)}")
    labeled = {t.user for t in trials if (t.states >= 0).any()}
    for i, user in enumerate(all_users):
        if user not in chosen:
            continue
        rest = [u for u in all_users if u != user]
        valid = None
        if validation:
            rng = np.random.default_rng([int(seed), i])
            pool = [u for u in rest if u in labeled] or rest
            vu = pool[int(rng.integers(len(pool)))]
            valid = trials.select(users=vu)
            rest = [u for u in rest if u != vu]
        yield Fold(user, trials.select(users=rest), trials.select(users=user), valid, i)
