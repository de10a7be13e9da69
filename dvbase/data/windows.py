"""Sliding observation/forecast windows over trials.

Every field of every trial is concatenated once into one flat array; a window is a
start row into it. The arrays a window set hands out are strided views of the flat
array (no copy) where the windows form an arithmetic progression over it (one trial,
any stride), and one vectorised gather otherwise: never a copy per window.
"""

from __future__ import annotations

from functools import cached_property
from typing import Iterable, Iterator

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .trial import Trial, TrialSet


def _as_trialset(trials) -> TrialSet:
    if isinstance(trials, TrialSet):
        return trials
    trials = [trials] if isinstance(trials, Trial) else list(trials)
    # bare trials carry no vocabulary: name the states by their index
    K = max((int(t.states.max()) + 1 for t in trials if t.states.size), default=0)
    return TrialSet(trials, name=trials[0].trial_id if len(trials) == 1 else "trials",
                    state_names=[str(k) for k in range(K)])


def _rows(flat: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """``flat[s : s + length]`` for each start, shape (N, length, *flat.shape[1:]).

    A view when the starts are an arithmetic progression, one gather otherwise.
    """
    win = sliding_window_view(flat, length, axis=0)  # (M, *rest, length)
    win = np.moveaxis(win, -1, 1)  # (M, length, *rest), still a view
    n = len(starts)
    if n == 0:
        return win[:0]
    if n == 1:
        return win[starts[0]:starts[0] + 1]
    step = starts[1] - starts[0]
    if step > 0 and np.all(np.diff(starts) == step):
        return win[starts[0]:starts[-1] + 1:step]
    return win[starts]


class Windows:
    """Aligned observation windows and their futures.

    Window ``i`` observes rows ``t[i] - t_obs + 1 ... t[i]`` of trial
    ``trials[trial_index[i]]`` and its future is rows ``t[i] + 1 ... t[i] + horizon``.
    A predictor may read only the observed fields and the trial's rows up to
    ``t[i]`` (see :meth:`past`); ``future_*`` are the truth for scoring.

    Attributes
    ----------
    trials : TrialSet
    t_obs, horizon : int
    trial_index : ndarray of int, shape (N,)
    t : ndarray of int, shape (N,)
        Last observed row of each window, in its trial.
    kinematics : ndarray, shape (N, t_obs, l)
    targets : ndarray, shape (N, t_obs, r)
    states : ndarray of int, shape (N, t_obs)
        Observed labels (only oracles may read them).
    events : ndarray of int8, shape (N, t_obs, e) or None
    frame_index : ndarray of int, shape (N, t_obs)
        Video frame of each observed step.
    future_targets : ndarray, shape (N, horizon, r)
    future_states : ndarray of int, shape (N, horizon)

    The array attributes are read-only views where possible; copy before writing.
    """

    def __init__(self, trials: TrialSet, t_obs: int, horizon: int, trial_index, t,
                 _flat=None, _offsets=None):
        self.trials = trials
        self.t_obs = int(t_obs)
        self.horizon = int(horizon)
        self.trial_index = np.asarray(trial_index, dtype=np.int64)
        self.t = np.asarray(t, dtype=np.int64)
        if self.trial_index.shape != self.t.shape or self.t.ndim != 1:
            raise ValueError("trial_index and t must be 1-D of the same length")
        self._flat = _flat if _flat is not None else {}
        if _offsets is None:
            lengths = np.array([len(tr) for tr in trials], dtype=np.int64)
            _offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]) if len(lengths) else lengths
        self._offsets = _offsets

    # ---------------------------------------------------------------- flat data
    def _flat_field(self, name: str) -> np.ndarray:
        if name not in self._flat:
            parts = [getattr(tr, name) for tr in self.trials]
            if any(p is None for p in parts):
                self._flat[name] = None
            else:
                arr = np.concatenate(parts, axis=0) if parts else np.empty((0,))
                arr.setflags(write=False)
                self._flat[name] = arr
        return self._flat[name]

    @property
    def _global_t(self) -> np.ndarray:
        return self._offsets[self.trial_index] + self.t

    def _observed(self, name):
        flat = self._flat_field(name)
        if flat is None:
            return None
        return _rows(flat, self._global_t - self.t_obs + 1, self.t_obs)

    def _future(self, name):
        flat = self._flat_field(name)
        if flat is None or self.horizon == 0:
            shape = (len(self), 0) + (() if flat is None else flat.shape[1:])
            return None if flat is None else np.empty(shape, dtype=flat.dtype)
        return _rows(flat, self._global_t + 1, self.horizon)

    # ---------------------------------------------------------------- fields
    def __len__(self) -> int:
        return len(self.t)

    @cached_property
    def kinematics(self) -> np.ndarray:
        """Observed kinematic inputs, shape (N, t_obs, l)."""
        return self._observed("kinematics")

    @cached_property
    def targets(self) -> np.ndarray:
        """Observed end-effector positions, shape (N, t_obs, r), mm."""
        return self._observed("targets")

    @cached_property
    def states(self) -> np.ndarray:
        """Observed state labels, shape (N, t_obs); -1 unlabeled. Only oracles may read them."""
        return self._observed("states")

    @cached_property
    def events(self) -> np.ndarray | None:
        """Observed events, shape (N, t_obs, e), or None when the trials have none."""
        return self._observed("events")

    @cached_property
    def frame_index(self) -> np.ndarray:
        """Video frame of each observed row, shape (N, t_obs)."""
        return self._observed("frame_index")

    @cached_property
    def future_targets(self) -> np.ndarray:
        """The true future positions, shape (N, horizon, r): for scoring, never for predicting."""
        return self._future("targets")

    @cached_property
    def future_states(self) -> np.ndarray:
        """The true future states, shape (N, horizon): for scoring, never for predicting."""
        return self._future("states")

    @property
    def state_names(self) -> tuple:
        """The state vocabulary, K names."""
        return self.trials.state_names

    @property
    def target_names(self) -> tuple:
        """Names of the r targets."""
        return self.trials.target_names

    @property
    def rate_hz(self) -> float:
        """Rate of the rows, Hz."""
        return self.trials.rate_hz

    def features(self, name: str) -> np.ndarray:
        """Precomputed features of the observed steps, shape (N, t_obs, m).

        Gathered trial by trial, so memory-mapped feature files are read only
        where a window needs them.
        """
        sample = None
        for tr in self.trials:
            if name not in tr.features:
                raise KeyError(f"trial {tr.trial_id} has no features {name!r}; it has {sorted(tr.features)}")
            sample = tr.features[name]
        out = np.empty((len(self), self.t_obs) + sample.shape[1:], dtype=sample.dtype)
        for k in np.unique(self.trial_index):
            sel = np.flatnonzero(self.trial_index == k)
            rows = self.t[sel, None] + self.observed_steps
            out[sel] = np.asarray(self.trials[int(k)].features[name][rows.ravel()]).reshape(
                (len(sel), self.t_obs) + sample.shape[1:])
        return out

    def past(self, i: int) -> Trial:
        """Trial of window ``i`` cut after its last observed row (stream-mode input)."""
        tr = self.trials[int(self.trial_index[i])]
        end = int(self.t[i]) + 1
        return tr.replace(
            kinematics=tr.kinematics[:end], targets=tr.targets[:end], states=tr.states[:end],
            events=None if tr.events is None else tr.events[:end],
            frame_index=tr.frame_index[:end],
            features={n: f[:end] for n, f in tr.features.items()},
        )

    @property
    def observed_steps(self) -> np.ndarray:
        """Offsets of the observed rows from each window's last one, ``-t_obs + 1 .. 0``, shape (t_obs,)."""
        return np.arange(-self.t_obs + 1, 1)

    def by_trial(self) -> Iterator[tuple[np.ndarray, Trial]]:
        """Each trial's windows and the trial cut after the last row they observe.

        The one per-trial loop of causal predictors: filter ``past`` once, then read
        each window's rows ``t[sel] + observed_steps`` of the result.

        Yields
        ------
        sel : ndarray of int, shape (n_k,)
            Indices of the windows of one trial, in window order.
        past : Trial
            That trial's rows ``0 .. max(t[sel])``: nothing after them.
        """
        for k in np.unique(self.trial_index):
            sel = np.flatnonzero(self.trial_index == k)
            last = int(sel[np.argmax(self.t[sel])])
            tr = self.trials[int(k)]
            yield sel, (tr if len(tr) == self.t[last] + 1 else self.past(last))

    def causal(self) -> "Windows":
        """The same windows over trials cut after the last row any of their windows observes.

        What a predictor is handed (see :class:`dvbase.forecast.Predictor`): the
        returned windows have ``horizon = 0`` (no future fields) and each trial ends at
        ``max(t)`` of its windows, so whatever is computed from them cannot depend on
        a later row. Trials without windows are dropped; ``t`` is unchanged.
        """
        cut, ti_new = [], np.empty(len(self), dtype=np.int64)
        for j, (sel, past) in enumerate(self.by_trial()):
            cut.append(past)
            ti_new[sel] = j
        ts = TrialSet(cut, self.trials.name, self.trials.state_names)
        return Windows(ts, self.t_obs, 0, ti_new, self.t.copy())

    # ---------------------------------------------------------------- subsets
    def subset(self, idx) -> "Windows":
        """Windows ``idx`` (int array, slice or bool mask), sharing the flat storage."""
        ti = self.trial_index[idx]
        t = self.t[idx]
        return Windows(self.trials, self.t_obs, self.horizon, np.atleast_1d(ti), np.atleast_1d(t),
                       _flat=self._flat, _offsets=self._offsets)

    def with_horizon(self, horizon: int) -> "Windows":
        """The same windows with a shorter future (for scoring fewer steps)."""
        if horizon > self.horizon:
            raise ValueError(f"horizon {horizon} > the windows' horizon {self.horizon}")
        return Windows(self.trials, self.t_obs, horizon, self.trial_index, self.t,
                       _flat=self._flat, _offsets=self._offsets)

    def batches(self, batch_size: int) -> Iterator["Windows"]:
        """Consecutive subsets of at most ``batch_size`` windows."""
        for s in range(0, len(self), batch_size):
            yield self.subset(slice(s, s + batch_size))

    def __repr__(self) -> str:
        return (f"Windows(N={len(self)}, t_obs={self.t_obs}, horizon={self.horizon}, "
                f"trials={len(self.trials)})")


def make_windows(trials: TrialSet | Trial | Iterable[Trial], t_obs: int = 20, horizon: int = 20,
                 stride: int = 1) -> Windows:
    """Every window of ``t_obs`` observed rows followed by ``horizon`` future rows.

    Parameters
    ----------
    trials : TrialSet, Trial or iterable of Trial
    t_obs : int, default 20
        Observed steps (2 s at 10 Hz).
    horizon : int, default 20
        Future steps kept for scoring (2 s at 10 Hz); 0 gives windows up to each
        trial's last row.
    stride : int, default 1
        Rows between consecutive windows of a trial.

    Returns
    -------
    Windows
        ``kinematics`` (N, t_obs, l), ``targets`` (N, t_obs, r), ``future_targets``
        (N, horizon, r), ``states`` (N, t_obs), ``future_states`` (N, horizon),
        ``events`` (N, t_obs, e) or None, ``frame_index`` (N, t_obs), ``trial_index``
        and ``t`` (N,). Trials shorter than ``t_obs + horizon`` give no windows.
    """
    if int(t_obs) < 1:
        raise ValueError(f"t_obs must be >= 1, got {t_obs}")
    if int(horizon) < 0:
        raise ValueError(f"horizon must be >= 0, got {horizon}")
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    ts = _as_trialset(trials)
    idx, last = [], []
    for k, tr in enumerate(ts):
        t = np.arange(t_obs - 1, len(tr) - horizon, stride, dtype=np.int64)
        idx.append(np.full(len(t), k, dtype=np.int64))
        last.append(t)
    ti = np.concatenate(idx) if idx else np.empty(0, np.int64)
    tt = np.concatenate(last) if last else np.empty(0, np.int64)
    return Windows(ts, t_obs, horizon, ti, tt)
