"""Hybrid explicit-duration HMM: a learned recogniser's posterior as the emission of the duration model.

The hybrid HMM/neural-network recognisers of speech (Bourlard & Morgan 1994) divide
a network's state posterior by the state prior to get a *scaled likelihood*,
``p(x_t | s) / p(x_t) = p(s | x) / p(s)``, and let the HMM's dynamics do the rest.
:class:`HybridHSMM` does that with any causal :class:`~dvbase.forecast.StateEstimator`
(a whole-history recurrent recogniser, for ``neural-hsmm``) and the explicit-duration
chain of ``hsmm`` (:class:`~dvbase.markov.semimarkov.SemiMarkovChain`):

    log-likelihood(t, k) = w * (log max(p_est(k | rows 0..t), floor) - log p(k))

filtered causally over (state, time in state)
(:func:`~dvbase.markov.inference.semimarkov_forward_filter`), so the elapsed time
is carried from row to row, and the joint belief at a window's last row is
propagated through the duration model for the forecast
(:func:`~dvbase.markov.predictors.propagate_filter`). The recogniser gives the
accuracy now, the duration model the shape of the next seconds.

A recurrent recogniser's posterior already reads the whole past, so successive rows'
scaled likelihoods are far from independent; the weight w < 1 tempers them (as
``emission_weight`` does for the Gaussian HMM) and is chosen on the validation user.

With ``belief="posterior"`` the recogniser's posterior is not treated as evidence
at all: it *is* the state marginal of every row, and the duration model only carries
the time spent in each state from row to row
(:func:`~dvbase.markov.inference.semimarkov_posterior_filter`), so recognition is
the recogniser's and the forecast the duration model's from there.

With ``hmm`` (an :class:`~dvbase.markov.hmm.HMMFilter`) the Gaussian HMM's tempered
emission log-likelihood of each row is added to the scaled likelihood: two
recognisers that make different errors, combined as a product of experts inside
one duration-aware filter.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import clone
from sklearn.utils.validation import check_is_fitted

from ..forecast import ESTIMATE, STATE, StateEstimator, StateForecast
from .chain import MarkovChain
from .hmm import DURATIONS, HMMFilter, _held_out_user, check_emission_weight, filter_log_lik
from .inference import semimarkov_posterior_filter
from .predictors import forecast_filtered, propagate_filter
from .semimarkov import SemiMarkovChain
from .sequences import check_vocabulary

SELECT_BY = ("forecast", "brier")
BELIEFS = ("likelihood", "posterior")


class HybridHSMM(StateEstimator):
    """Explicit-duration forecasts from a learned recogniser's beliefs (``neural-hsmm``).

    Parameters
    ----------
    estimator : StateEstimator, optional
        The causal recogniser whose posterior becomes the scaled likelihood (cloned
        and fit with the same training and validation users; given this
        predictor's ``random_state`` when it takes one). Default: a Gaussian
        :class:`~dvbase.markov.hmm.HMMFilter`.
    duration : {"semi-markov", "geometric"}, default "semi-markov"
        Dynamics of the filter and the forecast: the explicit-duration chain, or
        the first-order chain.
    duration_family : {"negbin", "empirical"}, default "negbin"
    belief : {"likelihood", "posterior"}, default "likelihood"
        The recogniser's posterior as a tempered scaled likelihood filtered by the
        duration model, or as the state marginal itself, the duration model carrying
        only the elapsed time (``duration="semi-markov"`` only; ``emission_weight``
        and ``hmm`` do not apply).
    alpha : float, default 0.1
        Dirichlet pseudo-count of the transition counts.
    emission_weight : float or "auto", default "auto"
        The weight w of the scaled log-likelihoods; ``"auto"`` picks it from
        ``weight_grid`` on the validation user (or, without one, on a training user
        drawn with ``random_state``, the recogniser fit on the others for the choice).
    weight_grid : tuple of float, default (0.03, 0.1, 0.2, 0.3, 0.5, 1.0)
    select_by : {"forecast", "brier"}, default "forecast"
        The validation score ``"auto"`` minimises: the Brier score of the forecast
        ``select_s`` ahead, or that of the filtered current-state beliefs.
    select_s : float, default 1.0
    floor : float, default 1e-4
        Smallest posterior probability used (a recogniser's near-zero probability
        would otherwise veto a state for good).
    hmm : HMMFilter, optional
        A Gaussian HMM whose tempered emission log-likelihoods are added (fit on the
        training users with its own emission-weight choice; for the choice of w, a
        copy with that weight fit on ``train`` alone scores the validation user).
        None: the recogniser alone.
    random_state : int, default 0

    Attributes
    ----------
    estimator_ : StateEstimator
    state_names_ : tuple of str
    chain_ : MarkovChain
    semimarkov_ : SemiMarkovChain or None
    log_prior_ : ndarray, shape (K,)
        Log label frequencies of the training users (add-one smoothed).
    hmm_ : HMMFilter or None
    emission_weight_ : float or None
        None with ``belief="posterior"``.
    validation_scores_ : dict of float to float
        The ``select_by`` score per candidate weight (``"auto"`` only).
    """

    tasks = (STATE, ESTIMATE)

    def __init__(self, estimator=None, duration: str = "semi-markov", duration_family: str = "negbin",
                 belief: str = "likelihood", alpha: float = 0.1, emission_weight="auto",
                 weight_grid: tuple = (0.03, 0.1, 0.2, 0.3, 0.5, 1.0), select_by: str = "forecast",
                 select_s: float = 1.0, floor: float = 1e-4, hmm=None, random_state: int = 0):
        self.estimator = estimator
        self.duration = duration
        self.duration_family = duration_family
        self.belief = belief
        self.alpha = alpha
        self.emission_weight = emission_weight
        self.weight_grid = weight_grid
        self.select_by = select_by
        self.select_s = select_s
        self.floor = floor
        self.hmm = hmm
        self.random_state = random_state

    @property
    def seeded(self) -> bool:
        """Whether the recogniser's fit depends on ``random_state`` (a learned one)."""
        return bool(getattr(self._template(), "seeded", False))

    def _template(self):
        return HMMFilter(random_state=self.random_state) if self.estimator is None else self.estimator

    def _new_estimator(self):
        est = clone(self._template())
        if ESTIMATE not in getattr(est, "tasks", ()):
            raise ValueError(f"HybridHSMM: estimator must be a StateEstimator (filter_trial), got "
                             f"{type(est).__name__}")
        if getattr(est, "oracle", False):
            raise ValueError(f"HybridHSMM: estimator {type(est).__name__} is an oracle; the hybrid needs a causal "
                             "recogniser that does not read labels")
        if "random_state" in est.get_params(deep=False):
            est.set_params(random_state=self.random_state)
        return est

    def _check_params(self):
        if self.duration not in DURATIONS:
            raise ValueError(f"HybridHSMM: duration must be one of {DURATIONS}, got {self.duration!r}")
        if self.belief not in BELIEFS:
            raise ValueError(f"HybridHSMM: belief must be one of {BELIEFS}, got {self.belief!r}")
        if self.belief == "posterior" and (self.duration != "semi-markov" or self.hmm is not None):
            raise ValueError("HybridHSMM: belief='posterior' needs duration='semi-markov' and no hmm (the "
                             "posterior is the state marginal; there is no likelihood to add to)")
        if self.select_by not in SELECT_BY:
            raise ValueError(f"HybridHSMM: select_by must be one of {SELECT_BY}, got {self.select_by!r}")
        if not 0 < self.floor < 1:
            raise ValueError(f"HybridHSMM: floor must be in (0, 1), got {self.floor!r}")
        check_emission_weight(self.emission_weight, self.weight_grid, "HybridHSMM: ")

    # ------------------------------------------------------------------ fit
    def _dynamics(self, trials) -> dict:
        """Chain, duration model and log prior fit on the labels of ``trials``."""
        counts = trials.state_counts().astype(np.float64)
        if counts.sum() == 0:
            raise ValueError(f"{trials.name}: no labeled frames to fit HybridHSMM on")
        semi = (SemiMarkovChain.fit(trials, self.alpha, self.duration_family)
                if self.duration == "semi-markov" else None)
        return {"chain_": MarkovChain.fit(trials, self.alpha), "semimarkov_": semi,
                "log_prior_": np.log((counts + 1.0) / (counts.sum() + len(counts)))}

    def fit(self, train, valid=None):
        """Fit the recogniser on ``train`` (early-stopping on ``valid``), the dynamics on both.

        Parameters
        ----------
        train : TrialSet
        valid : TrialSet, optional
            A validation user: the recogniser's epoch choice and the weight choice.

        Returns
        -------
        self
        """
        self._check_params()
        has_valid = valid is not None and len(valid) > 0
        everything = train
        if has_valid:
            check_vocabulary(train.state_names, valid.state_names, "validation trials")
            everything = train.union(valid)
        self.state_names_ = tuple(train.state_names)
        self.estimator_ = self._new_estimator().fit(train, valid if has_valid else None)
        self.hmm_ = None if self.hmm is None else clone(self.hmm).fit(train, valid if has_valid else None)
        if self.belief == "posterior":
            weight = None
        elif self.emission_weight == "auto":
            if has_valid:
                est, sel_train, sel_valid = self.estimator_, train, valid
            else:  # choose on a held-out training user, with a recogniser that never saw it
                sel_train, sel_valid = _held_out_user(train, self.random_state)
                est = self._new_estimator().fit(sel_train)
            sel_dyn = self._dynamics(sel_train)
            if self.hmm_ is not None:  # the HMM with its chosen weight, fit without the scored user
                sel_dyn["hmm_"] = clone(self.hmm).set_params(emission_weight=self.hmm_.emission_weight_).fit(sel_train)
            self.validation_scores_ = self._validation_scores(est, sel_dyn, sel_valid)
            weight = min(self.validation_scores_, key=self.validation_scores_.get)
        else:
            weight = float(self.emission_weight)
        for k, v in self._dynamics(everything).items():
            setattr(self, k, v)
        self.emission_weight_ = weight
        return self

    def _validation_scores(self, est, dyn: dict, trials, stride: int = 5) -> dict:
        """Per candidate weight, the ``select_by`` Brier score over the labeled rows of ``trials``."""
        from ..metrics import classification_scores  # as HMMFilter's validation scores do

        posts = [est.filter_trial(t) for t in trials]
        hmm = dyn.get("hmm_")  # its emissions do not depend on the weight: computed once per trial
        hmm_lls = [0.0 if hmm is None else hmm.log_likelihood(t) for t in trials]
        step = max(1, int(round(self.select_s * trials.rate_hz)))
        out = {}
        for w in self.weight_grid:
            probs, truth = [], []
            for t, post, hmm_ll in zip(trials, posts, hmm_lls):
                ll = self._scaled_log_lik(post, dyn["log_prior_"], float(w)) + hmm_ll
                if self.select_by == "brier":
                    probs.append(filter_log_lik(dyn["chain_"], dyn["semimarkov_"], ll))
                    truth.append(t.states)
                    continue
                rows = np.arange(0, len(t) - step, stride)
                if len(rows):
                    beliefs, joint = filter_log_lik(dyn["chain_"], dyn["semimarkov_"], ll, keep=rows)
                    probs.append(forecast_filtered(dyn["chain_"], dyn["semimarkov_"], beliefs[rows], joint,
                                                   step)[:, -1])
                    truth.append(t.states[rows + step])
            # no forecast row at all (trials shorter than select_s): every weight scores alike
            out[float(w)] = (classification_scores(np.concatenate(truth), np.concatenate(probs))["brier"]
                             if probs else 0.0)
        return out

    # ------------------------------------------------------------------ inference
    def _scaled_log_lik(self, posterior: np.ndarray, log_prior: np.ndarray, weight: float) -> np.ndarray:
        """``w * (log max(p, floor) - log prior)``, shape (T, K)."""
        return weight * (np.log(np.maximum(posterior, self.floor)) - log_prior)

    def log_likelihood(self, trial) -> np.ndarray:
        """The tempered scaled log-likelihoods of every row of ``trial`` (plus the HMM's), shape (T, K)."""
        check_is_fitted(self, "estimator_")
        if self.belief == "posterior":
            raise ValueError("HybridHSMM: with belief='posterior' the recogniser's posterior is the belief itself; "
                             "there is no likelihood")
        ll = self._scaled_log_lik(self.estimator_.filter_trial(trial), self.log_prior_, self.emission_weight_)
        return ll if self.hmm_ is None else ll + self.hmm_.log_likelihood(trial)

    def filter_trial(self, trial) -> np.ndarray:
        """Causal beliefs ``p(state_t | rows 0..t)``, shape (T, K)."""
        if self.belief == "posterior":
            check_is_fitted(self, "estimator_")
            return self.estimator_.filter_trial(trial)
        return filter_log_lik(self.chain_, self.semimarkov_, self.log_likelihood(trial))

    def filter_joint(self, trial, rows):
        """Beliefs and the joint (state, elapsed) beliefs at some rows.

        Parameters
        ----------
        trial : Trial
        rows : array_like of int, shape (n,)

        Returns
        -------
        beliefs : ndarray, shape (T, K)
        joint : ndarray, shape (n, K, D), or None
            None for the first-order chain (``duration="geometric"``).
        """
        if self.belief == "posterior":
            post = self.filter_trial(trial)
            sm = self.semimarkov_
            return post, semimarkov_posterior_filter(post, sm.hazard, sm.seg_transmat, np.asarray(rows))
        return filter_log_lik(self.chain_, self.semimarkov_, self.log_likelihood(trial), keep=np.asarray(rows))

    def _predict_states(self, windows, h) -> StateForecast:
        return propagate_filter(self, windows, h)
