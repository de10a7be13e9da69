"""From trials to model inputs: layout checks, scalers, per-row tables, window batches.

Everything here is fit on training users only (the scalers) and reads a trial's
rows only up to what the caller hands it; prediction code hands it trials cut
after each window's last observed row (:meth:`dvbase.data.Windows.causal`), so no
future row can reach a model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvbase.data import TrialSet
from dvbase.data.jigsaws import angle_columns

ANGLE_MODES = ("sincos", "raw", "drop")


# ---------------------------------------------------------------------- layout
@dataclass(frozen=True)
class InputLayout:
    """What a fitted model expects of its data (checked at predict and load time).

    Attributes
    ----------
    kinematic_names, target_names, state_names : tuple of str
        The trials' kinematic series (l), target variables (r) and states (K), in order.
    event_names : tuple of str or None
        The system events; None when the data has none.
    rate_hz : float
        Sampling rate of the rows.
    """

    kinematic_names: tuple
    target_names: tuple
    state_names: tuple
    event_names: tuple | None
    rate_hz: float

    @classmethod
    def of(cls, trials: TrialSet) -> "InputLayout":
        """The layout of a :class:`~dvbase.data.TrialSet` (its names and rate)."""
        ev = trials.event_names
        return cls(tuple(trials.kinematic_names), tuple(trials.target_names), tuple(trials.state_names),
                   None if ev is None else tuple(ev), float(trials.rate_hz))

    def to_dict(self) -> dict:
        """Plain lists of str, None and a float (what a checkpoint stores); :meth:`from_dict` inverts it."""
        return {"kinematic_names": list(self.kinematic_names), "target_names": list(self.target_names),
                "state_names": list(self.state_names),
                "event_names": None if self.event_names is None else list(self.event_names),
                "rate_hz": self.rate_hz}

    @classmethod
    def from_dict(cls, d: dict) -> "InputLayout":
        """The layout :meth:`to_dict` wrote (lists become tuples again)."""
        ev = d.get("event_names")
        return cls(tuple(d["kinematic_names"]), tuple(d["target_names"]), tuple(d["state_names"]),
                   None if ev is None else tuple(ev), float(d["rate_hz"]))

    def check(self, trials: TrialSet, what: str, needs_events: bool = False) -> None:
        """Raise a ValueError naming the first field where ``trials`` differ.

        Parameters
        ----------
        trials : TrialSet
        what : str
            Who is checking (put in the message).
        needs_events : bool
            The model reads events, so their names must match too.
        """
        got = InputLayout.of(trials)
        fields = ["kinematic_names", "target_names", "state_names", "rate_hz"]
        if needs_events:
            fields.append("event_names")
        for f in fields:
            a, b = getattr(self, f), getattr(got, f)
            if a != b:
                raise ValueError(f"{what}: the data's {f} {b!r} differ from the {f} the model was "
                                 f"trained with {a!r} (dataset {trials.name!r})")


# ---------------------------------------------------------------------- scalers
@dataclass
class Standardizer:
    """``(x - mean) / std`` per column, fit on training rows.

    Attributes
    ----------
    mean, std : ndarray, shape (d,)
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, X: np.ndarray, min_std: float = 1e-6) -> "Standardizer":
        """Column means and standard deviations of training rows.

        Parameters
        ----------
        X : ndarray, shape (R, ...)
            Training rows; the trailing axes are flattened into d columns.
        min_std : float, default 1e-6
            Floor of each std, so that a constant column is not divided by zero.

        Raises
        ------
        ValueError
            ``X`` has no rows.
        """
        X = np.asarray(X, dtype=np.float64).reshape(len(X), -1)
        if len(X) == 0:
            raise ValueError("cannot fit a scaler on zero rows")
        return cls(X.mean(axis=0), np.maximum(X.std(axis=0), min_std))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        shape = X.shape
        return ((X.reshape(len(X), -1) - self.mean) / self.std).reshape(shape)

    def to_dict(self) -> dict:
        """``mean`` and ``std`` as lists (what a checkpoint stores); :meth:`from_dict` inverts it."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Standardizer":
        """The scaler :meth:`to_dict` wrote (float64 arrays, shape (d,))."""
        return cls(np.asarray(d["mean"], dtype=np.float64), np.asarray(d["std"], dtype=np.float64))


def expand_angles(kinematics: np.ndarray, names, mode: str = "sincos") -> np.ndarray:
    """Replace each Euler-angle column by its sine and cosine (they wrap at +-pi).

    Parameters
    ----------
    kinematics : ndarray, shape (T, l)
    names : sequence of str, length l
    mode : {"sincos", "raw", "drop"}
        ``raw`` keeps the columns as they are (the paper's input); ``drop`` leaves
        the orientation out (it is in each setup's camera frame, so it may not
        carry over to a new user).

    Returns
    -------
    ndarray, shape (T, l + n_angles) for ``sincos``, (T, l - n_angles) for ``drop``, else (T, l)
        Non-angle columns first, in order, then sin and cos of the angle columns.
    """
    if mode not in ANGLE_MODES:
        raise ValueError(f"angles must be one of {ANGLE_MODES}, got {mode!r}")
    X = np.asarray(kinematics, dtype=np.float64)
    if mode == "raw":
        return X
    ang = angle_columns(names)
    if not ang:
        return X
    rest = [i for i in range(X.shape[1]) if i not in ang]
    if mode == "drop":
        return X[:, rest]
    return np.concatenate([X[:, rest], np.sin(X[:, ang]), np.cos(X[:, ang])], axis=1)


def check_finite(trials: TrialSet, what: str) -> None:
    """Raise a ValueError naming the trial, field, row and column of a non-finite input.

    Only ``kinematics`` and ``targets`` are checked (NaN or +-inf); the first bad
    value found is reported.

    Parameters
    ----------
    trials : TrialSet
    what : str
        Who is checking (put in the message).
    """
    for tr in trials:
        for field in ("kinematics", "targets"):
            a = getattr(tr, field)
            bad = ~np.isfinite(a)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise ValueError(f"{what}: trial {tr.trial_id} field {field} has a missing value at row "
                                 f"{r}, column {c}; daVinciNet needs complete kinematics and targets")


# ---------------------------------------------------------------------- windows
def trial_offsets(trials: TrialSet) -> np.ndarray:
    """First row of each trial in the concatenation of all trials' rows, shape (n_trials,)."""
    lengths = np.array([len(t) for t in trials], dtype=np.int64)
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64) if len(lengths) else lengths


def concat_rows(trials: TrialSet, fn) -> np.ndarray:
    """``fn(trial)`` of every trial, concatenated over trials along rows.

    Parameters
    ----------
    trials : TrialSet
    fn : callable
        ``fn(trial)`` -> array of shape (T, ...), one entry per row of the trial.

    Returns
    -------
    ndarray, shape (R, ...)
        R = the total rows of ``trials``, in trial order (row ``trial_offsets(trials)[k]``
        is the first of trial k); shape (0,) when ``trials`` is empty.
    """
    parts = [np.asarray(fn(t)) for t in trials]
    return np.concatenate(parts, axis=0) if parts else np.empty((0,))


@dataclass
class RowTable:
    """Per-row model inputs of some trials, concatenated, and windows over them.

    Attributes
    ----------
    arrays : dict of str to ndarray
        ``kin`` (R, l') scaled kinematics, ``pos`` (R, r) positions in mm, and where
        used ``beliefs`` (R, K), ``scene`` (R, ...), ``roi`` (R, n_arms, 3, S, S).
    states : ndarray of int, shape (R,)
        Labels (only read for training targets).
    offsets : ndarray, shape (n_trials,)
    starts : ndarray, shape (N,)
        First observed row of each window.
    t_obs : int
    """

    arrays: dict
    states: np.ndarray
    offsets: np.ndarray
    starts: np.ndarray
    t_obs: int

    @classmethod
    def build(cls, trials: TrialSet, trial_index, t, t_obs: int, arrays: dict) -> "RowTable":
        """Windows of ``t_obs`` rows ending at rows ``t`` of trials ``trial_index``.

        Parameters
        ----------
        trials : TrialSet
            The trials whose rows ``arrays`` holds, in the same order.
        trial_index : array_like of int, shape (N,)
            Trial of each window (index into ``trials``).
        t : array_like of int, shape (N,)
            Last observed row of each window, within its trial.
        t_obs : int
            Observed rows per window.
        arrays : dict of str to ndarray
            Per-row inputs, each of shape (R, ...) (see the class docstring).

        Returns
        -------
        RowTable
            ``states`` read from ``trials`` (as int64), ``starts = offsets[trial_index] + t - t_obs + 1``.
        """
        offsets = trial_offsets(trials)
        starts = offsets[np.asarray(trial_index)] + np.asarray(t) - int(t_obs) + 1
        states = concat_rows(trials, lambda tr: tr.states).astype(np.int64)
        return cls(arrays, states, offsets, starts.astype(np.int64), int(t_obs))

    def __len__(self) -> int:
        return len(self.starts)

    def observed_rows(self, idx) -> np.ndarray:
        """Global rows observed by windows ``idx``, shape (B, T)."""
        return self.starts[idx, None] + np.arange(self.t_obs)

    def future_rows(self, idx, horizon: int) -> np.ndarray:
        """Global rows of the next ``horizon`` steps of windows ``idx``, shape (B, H).

        Parameters
        ----------
        idx : ndarray of int, shape (B,)
            Windows.
        horizon : int
            H, the steps after each window's last observed row.

        Returns
        -------
        ndarray of int, shape (B, H)
            Not checked against the trial's end: the caller builds the windows so that
            they have ``horizon`` rows left (training targets only).
        """
        return self.starts[idx, None] + self.t_obs + np.arange(horizon)

    def warped_rows(self, idx, horizon: int, speed) -> tuple:
        """Fractional rows of windows ``idx`` resampled at ``speed`` times the recorded pace.

        The last observed row stays where it is; the observed rows are ``speed`` rows
        apart before it and the future ones after it, so a window at speed 1.2 covers
        what a surgeon 20 % faster would have done in its 2 + 2 s. A speed is lowered
        where the window's trial has no rows left for it (it never drops below 1,
        since the windows were made with ``t_obs + horizon`` rows).

        Parameters
        ----------
        idx : ndarray of int, shape (B,)
        horizon : int
        speed : ndarray, shape (B,)
            Wanted speeds (> 0).

        Returns
        -------
        observed : ndarray, shape (B, t_obs)
        future : ndarray, shape (B, horizon)
            Global fractional rows, inside each window's trial.
        speed : ndarray, shape (B,)
            The speeds used.
        """
        idx = np.asarray(idx)
        T = self.t_obs
        last = self.starts[idx] + T - 1
        trial = np.searchsorted(self.offsets, self.starts[idx], side="right") - 1
        ends = np.append(self.offsets[1:], len(self.states)) - 1  # last row of each trial
        room = np.minimum((last - self.offsets[trial]) / max(T - 1, 1), (ends[trial] - last) / max(horizon, 1))
        s = np.minimum(np.asarray(speed, dtype=np.float64), room)
        observed = last[:, None] - s[:, None] * np.arange(T - 1, -1, -1)
        future = last[:, None] + s[:, None] * np.arange(1, horizon + 1)
        return observed, future, s


def _displacements(pos_rows, offsets, lengths, horizon: int, scale=None):
    """Yield ``(h, pos[t + h] - pos[t])`` for every trial and step h = 1..horizon inside it.

    Parameters
    ----------
    pos_rows : ndarray, shape (R, r)
        Concatenated positions of the trials' rows.
    offsets, lengths : ndarray of int, shape (n_trials,)
        First row and rows of each trial.
    horizon : int
        Largest step h (a trial of L rows gives steps up to ``L - 1``).
    scale : ndarray, shape (r,), optional
        The positions are divided by it first.

    Yields
    ------
    h : int
    d : ndarray, shape (L - h, r)
    """
    for o, L in zip(offsets, lengths):
        p = pos_rows[o:o + L] if scale is None else pos_rows[o:o + L] / scale
        for h in range(1, min(horizon, L - 1) + 1):
            yield h, p[h:] - p[:-h]


def displacement_scale(pos_rows: np.ndarray, offsets: np.ndarray, lengths: np.ndarray, horizon: int,
                       min_scale: float = 1e-3) -> np.ndarray:
    """Per-variable spread of ``pos[t + h] - pos[t]`` over training rows, shape (r,).

    The root mean square over every row t and step h = 1..horizon inside a trial;
    the trajectory decoder's targets and history are divided by it.

    Parameters
    ----------
    pos_rows : ndarray, shape (R, r)
        Positions of the training trials' rows, concatenated (:func:`concat_rows`).
    offsets : ndarray of int, shape (n_trials,)
        First row of each trial in ``pos_rows`` (:func:`trial_offsets`).
    lengths : ndarray of int, shape (n_trials,)
        Rows of each trial.
    horizon : int
        Largest step h (a trial of L rows contributes steps up to ``L - 1``).
    min_scale : float, default 1e-3
        Floor of each variable's scale (a variable that never moves).

    Returns
    -------
    ndarray, shape (r,)

    Raises
    ------
    ValueError
        No trial has two rows (or ``horizon < 1``).
    """
    sq, n = 0.0, 0
    for _, d in _displacements(pos_rows, offsets, lengths, horizon):
        sq = sq + (d ** 2).sum(axis=0)
        n += len(d)
    if n == 0:
        raise ValueError("trials too short to fit the trajectory scale")
    return np.maximum(np.sqrt(sq / n), min_scale)


def step_scale(pos_rows: np.ndarray, offsets: np.ndarray, lengths: np.ndarray, horizon: int,
               scale: np.ndarray, min_scale: float = 1e-3) -> np.ndarray:
    """Root mean square of ``(pos[t + h] - pos[t]) / scale`` per step h, shape (horizon,).

    Pooled over training rows and variables: how far a step's target typically is in
    the decoder's units (small for h = 1, large for h = horizon).

    Parameters
    ----------
    pos_rows : ndarray, shape (R, r)
        Positions of the training trials' rows, concatenated (:func:`concat_rows`).
    offsets : ndarray of int, shape (n_trials,)
        First row of each trial in ``pos_rows`` (:func:`trial_offsets`).
    lengths : ndarray of int, shape (n_trials,)
        Rows of each trial.
    horizon : int
        Steps h = 1..horizon.
    scale : ndarray, shape (r,)
        Per-variable scale the displacements are divided by (:func:`displacement_scale`).
    min_scale : float, default 1e-3
        Floor of each step's scale.

    Returns
    -------
    ndarray, shape (horizon,)

    Raises
    ------
    ValueError
        Some step h has no pair of rows in any trial (every trial has at most h rows).
    """
    sq, n = np.zeros(horizon), np.zeros(horizon)
    for h, d in _displacements(pos_rows, offsets, lengths, horizon, scale):
        sq[h - 1] += (d ** 2).sum()
        n[h - 1] += d.size
    if not n.all():
        raise ValueError(f"trials too short to fit the step scales of horizon {horizon}")
    return np.maximum(np.sqrt(sq / n), min_scale)
