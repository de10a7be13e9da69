"""Markov-model state predictors behind the predictor protocol.

Where the current state comes from is what separates the methods:

- ``markov`` / ``semi-markov``: a Markov chain / explicit-duration chain fed the
  *estimated* state history, the label sequence a causal state estimator decodes
  (the arg-max of its beliefs at each past frame; an :class:`HMMFilter` by default,
  any :class:`~dvbase.forecast.StateEstimator` can be given). The forecast starts
  from the last decoded state and, for the semi-Markov chain, the frames it has been
  decoded for: the way daVinciNet's state decoder consumes Fusion-KVE's estimates.
- ``markov-oracle`` / ``semi-markov-oracle``: the same models fed the true labels of
  the past (oracles: an upper bound of what a perfect recognizer would give).
- ``hmm``: the HMM as one probabilistic model: its causal filter's full belief
  (over states, or over states and elapsed time with ``duration="semi-markov"``) is
  propagated through its own dynamics.

All return full probability vectors (N, H, K). Every trial of a window set is
filtered once, up to the last row any of its windows observes (``windows.by_trial()``
of the causal windows the base class hands over; a causal filter, so earlier windows
see no later row). The input checks (fitted, horizon, state vocabulary) are the base
class's (:class:`~dvbase.forecast.Predictor`).
"""

from __future__ import annotations

import numpy as np
from sklearn.base import clone

from ..data.trial import UNLABELED
from ..forecast import ESTIMATE, StateForecast, StatePredictor
from .chain import MarkovChain
from .hmm import HMMFilter
from .inference import forecast_chain, forecast_semimarkov
from .semimarkov import SemiMarkovChain
from .sequences import check_vocabulary, current_and_elapsed


# ------------------------------------------------------------ where the history comes from
class _LabelHistory:
    """Oracle: the true labels of the past."""

    oracle = True

    def _fit_history(self, train, valid):
        pass

    def _label_sequence(self, past) -> np.ndarray:
        return past.states  # ground truth: this is what makes it an oracle


class _EstimatedHistory:
    """The labels a causal state estimator decodes from the past."""

    oracle = False

    def _fit_history(self, train, valid):
        est = HMMFilter() if self.estimator is None else clone(self.estimator)
        if "random_state" in est.get_params(deep=False):  # so that --seeds reaches a learned estimator
            est.set_params(random_state=self.random_state)
        if ESTIMATE not in getattr(est, "tasks", ()):
            raise ValueError(f"estimator must be a StateEstimator (filter_trial), got {type(est).__name__}")
        if getattr(est, "oracle", False):
            raise ValueError(f"estimator {type(est).__name__} is an oracle; a non-oracle predictor needs a "
                             "causal estimator that does not read labels")
        self.estimator_ = est.fit(train, valid)

    def _label_sequence(self, past) -> np.ndarray:
        return np.argmax(self.estimator_.filter_trial(past), axis=1)


class _HistoryPredictor(StatePredictor):
    """Shared fit / history code of the chain and semi-Markov predictors."""

    def _fit_model(self, train):  # pragma: no cover - interface
        raise NotImplementedError

    def fit(self, train, valid=None):
        """Fit the model on the labels of all training users (``train`` and ``valid``).

        Parameters
        ----------
        train : TrialSet
        valid : TrialSet, optional
            A validation user drawn from the training users: the state estimator
            chooses its emission weight on it; the chain counts its labels too.
        """
        data = train
        if valid is not None:
            check_vocabulary(train.state_names, valid.state_names, "validation trials")
            data = train.union(valid)
        self.state_names_ = tuple(train.state_names)
        self.model_ = self._fit_model(data)
        self._fit_history(train, valid)
        return self

    def _current(self, windows):
        """Current state (-1 before any label) and frames spent in it, shapes (N,)."""
        state = np.empty(len(windows), dtype=np.int64)
        elapsed = np.empty(len(windows), dtype=np.int64)
        for sel, past in windows.by_trial():
            cur, el = current_and_elapsed(self._label_sequence(past))
            state[sel], elapsed[sel] = cur[windows.t[sel]], el[windows.t[sel]]
        return state, elapsed


class _ChainForecast(_HistoryPredictor):
    def _fit_model(self, train):
        return MarkovChain.fit(train, self.alpha)

    def _predict_states(self, windows, h) -> StateForecast:
        """State distributions ``h`` steps ahead, ``probs`` (N, h, K).

        Before the first label of a trial the chain starts from its start
        distribution.
        """
        state, _ = self._current(windows)
        known = state != UNLABELED
        belief = np.broadcast_to(self.model_.startprob, (len(state), self.model_.n_states)).copy()
        belief[known] = 0.0
        belief[np.flatnonzero(known), state[known]] = 1.0
        return StateForecast(self.model_.forecast(belief, h), self.state_names_)


class _SemiMarkovForecast(_HistoryPredictor):
    def _fit_model(self, train):
        return SemiMarkovChain.fit(train, self.alpha, self.duration, max_duration=self.max_duration,
                                   bandwidth=self.bandwidth, prior_segments=self.prior_segments)

    def _predict_states(self, windows, h) -> StateForecast:
        """State distributions ``h`` steps ahead, ``probs`` (N, h, K).

        The forecast conditions on the frames already spent in the current state.
        Before the first label of a trial a segment drawn from the start
        distribution begins.
        """
        state, elapsed = self._current(windows)
        m = self.model_
        probs = np.empty((len(state), h, m.n_states))
        known = state != UNLABELED
        if known.any():
            probs[known] = m.forecast_from(state[known], elapsed[known], h)
        if (~known).any():
            start = np.zeros((1, m.n_states, m.max_duration))
            start[0, :, 0] = m.startprob
            probs[~known] = m.forecast(start, h)[0]
        return StateForecast(probs, self.state_names_)


# ------------------------------------------------------------------------ the methods
class MarkovChainPredictor(_EstimatedHistory, _ChainForecast):
    """First-order chain from the estimated current state (``markov``).

    Parameters
    ----------
    alpha : float, default 0.1
        Dirichlet pseudo-count of the transition counts.
    estimator : StateEstimator, optional
        Decodes the state history (cloned, given this predictor's ``random_state``
        where it has one, and fit with the predictor); ``HMMFilter()`` by default.
    random_state : int, default 0

    Attributes
    ----------
    model_ : MarkovChain
    estimator_ : StateEstimator
    state_names_ : tuple of str
    """

    def __init__(self, alpha: float = 0.1, estimator=None, random_state: int = 0):
        self.alpha = alpha
        self.estimator = estimator
        self.random_state = random_state


class MarkovChainOraclePredictor(_LabelHistory, _ChainForecast):
    """ORACLE: the first-order chain from the true current state (``markov-oracle``).

    Parameters
    ----------
    alpha : float, default 0.1
    """

    def __init__(self, alpha: float = 0.1):
        self.alpha = alpha


class SemiMarkovPredictor(_EstimatedHistory, _SemiMarkovForecast):
    """Explicit-duration chain from the estimated state and its decoded duration
    (``semi-markov``).

    Parameters
    ----------
    duration : {"negbin", "empirical"}, default "negbin"
        Duration family (see :mod:`dvbase.markov.durations`).
    alpha : float, default 0.1
        Dirichlet pseudo-count of the segment-level transition counts.
    max_duration : int, optional
        Durations tracked explicitly (by default the 99 % quantile of the fits).
    bandwidth : float, optional
        Kernel bandwidth in frames of the ``empirical`` family.
    prior_segments : float, default 1.0
        Shrinkage of the ``empirical`` family towards the negative binomial.
    estimator : StateEstimator, optional
        As for :class:`MarkovChainPredictor`.
    random_state : int, default 0

    Attributes
    ----------
    model_ : SemiMarkovChain
    estimator_ : StateEstimator
    state_names_ : tuple of str
    """

    def __init__(self, duration: str = "negbin", alpha: float = 0.1, max_duration=None, bandwidth=None,
                 prior_segments: float = 1.0, estimator=None, random_state: int = 0):
        self.duration = duration
        self.alpha = alpha
        self.max_duration = max_duration
        self.bandwidth = bandwidth
        self.prior_segments = prior_segments
        self.estimator = estimator
        self.random_state = random_state


class SemiMarkovOraclePredictor(_LabelHistory, _SemiMarkovForecast):
    """ORACLE: the explicit-duration chain from the true state and the true time
    spent in it (``semi-markov-oracle``).

    Parameters
    ----------
    duration, alpha, max_duration, bandwidth, prior_segments
        As for :class:`SemiMarkovPredictor`.
    """

    def __init__(self, duration: str = "negbin", alpha: float = 0.1, max_duration=None, bandwidth=None,
                 prior_segments: float = 1.0):
        self.duration = duration
        self.alpha = alpha
        self.max_duration = max_duration
        self.bandwidth = bandwidth
        self.prior_segments = prior_segments


class HMMPredictor(HMMFilter, StatePredictor):
    """The HMM's own forecast: its causal belief propagated through its dynamics
    (``hmm``; ``duration="semi-markov"``: the explicit-duration HMM).

    Parameters are those of :class:`HMMFilter`, and :meth:`~HMMFilter.filter_trial`
    is the same causal filter; its one task is the state forecast (``estimate`` is
    not among its ``tasks``: use an :class:`HMMFilter` for that).
    """

    tasks = StatePredictor.tasks

    def _predict_states(self, windows, h, batch: int = 256) -> StateForecast:
        """State distributions ``h`` steps ahead, ``probs`` (N, h, K) (:func:`propagate_filter`)."""
        return propagate_filter(self, windows, h, batch)


def propagate_filter(model, windows, h: int, batch: int = 256) -> StateForecast:
    """A causal filter's belief at each window's last row, propagated ``h`` steps through its dynamics.

    Parameters
    ----------
    model : HMMFilter-like
        Fitted: ``state_names_``, ``chain_`` (a :class:`MarkovChain`), ``semimarkov_``
        (a :class:`SemiMarkovChain` or None) and ``filter_joint(trial, rows)`` ->
        (beliefs (T, K), joint (n, K, D) or None).
    windows : Windows
        Checked, causal windows.
    h : int
    batch : int, default 256
        Windows propagated together by the explicit-duration forecast.

    Returns
    -------
    StateForecast
        ``probs`` (N, h, K).
    """
    K = len(model.state_names_)
    probs = np.empty((len(windows), h, K))
    for sel, past in windows.by_trial():
        rows = windows.t[sel]
        beliefs, joint = model.filter_joint(past, rows)
        probs[sel] = forecast_filtered(model.chain_, model.semimarkov_, beliefs[rows], joint, h, batch)
    return StateForecast(probs, model.state_names_)


def forecast_filtered(chain, semimarkov, beliefs: np.ndarray, joint, h: int, batch: int = 256) -> np.ndarray:
    """Forecasts ``h`` steps ahead from filtered beliefs, under the chain or the explicit-duration chain.

    Parameters
    ----------
    chain : MarkovChain
        Used when ``semimarkov`` is None.
    semimarkov : SemiMarkovChain or None
    beliefs : ndarray, shape (n, K)
        The state beliefs at the forecast rows (what the chain propagates).
    joint : ndarray, shape (n, K, D), or None
        The joint (state, elapsed) beliefs at those rows (what the explicit-duration
        chain propagates; None for the chain).
    h : int
    batch : int, default 256
        Rows propagated together by the explicit-duration forecast.

    Returns
    -------
    ndarray, shape (n, h, K)
    """
    if semimarkov is None:
        return forecast_chain(beliefs, chain.transmat, h)
    out = np.empty((len(joint), h, joint.shape[1]))
    for s in range(0, len(joint), batch):
        out[s:s + batch] = forecast_semimarkov(joint[s:s + batch], semimarkov.hazard, semimarkov.seg_transmat, h)
    return out
