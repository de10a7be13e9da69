"""Supervised HMM over surgical states with a causal (forward-only) filter.

The hidden states are the surgical states themselves, so nothing is learned by EM:
the start distribution and transition matrix are counted from the training labels
(:class:`~dvbase.markov.chain.MarkovChain`), and each state's emission model is a
Gaussian (or a Gaussian mixture) fit to the standardised features of the frames
labeled with it (:mod:`dvbase.markov.features`). The parameters are set on an
hmmlearn ``GaussianHMM`` / ``GMMHMM`` (``model_``), hmmlearn having no supervised
fit, so the model can be used with hmmlearn's own tools; the filter itself is
:func:`~dvbase.markov.inference.forward_filter`, since hmmlearn's ``predict`` and
``predict_proba`` use the whole sequence (look-ahead here).

Consecutive frames at 10 Hz are far from independent given the state, so raw
emission likelihoods make the filter over-confident and jumpy; ``emission_weight``
w < 1 tempers them (``w * log p(x | s)``), and ``"auto"`` picks w on a validation
user by a score of the filtered beliefs (``select_by``, the Brier score by default).
``duration="semi-markov"`` swaps the chain for the explicit-duration model
(:mod:`dvbase.markov.semimarkov`) in the filter.

Treatment of a state with no (or fewer than m + 1) training frames: its emission is
the Gaussian of all labeled training frames; a state with no training transitions
gets the typical transition row (:meth:`MarkovChain.fit`), is entered with the
Dirichlet smoothing mass, and takes the pooled duration fit. It keeps a little
probability and never raises.
"""

from __future__ import annotations

import numpy as np
from hmmlearn.hmm import GaussianHMM, GMMHMM
from hmmlearn.stats import log_multivariate_normal_density
from scipy.special import logsumexp
from sklearn.mixture import GaussianMixture
from sklearn.utils.validation import check_is_fitted
from threadpoolctl import threadpool_limits

from ..data.trial import UNLABELED
from ..forecast import StateEstimator
from .chain import MarkovChain
from .features import KinematicFeatures
from .inference import forward_filter, semimarkov_forward_filter
from .semimarkov import SemiMarkovChain
from .sequences import check_vocabulary

DURATIONS = ("geometric", "semi-markov")
COVARIANCE_TYPES = ("full", "diag")
SELECT_BY = ("brier", "accuracy", "log_loss")


def _small_blas():
    """One BLAS thread: the HMM's matrices are small (m ~ 40), where extra threads only
    contend for the cores (a several-fold slow-down on a busy machine)."""
    return threadpool_limits(limits=1, user_api="blas")


def filter_log_lik(chain, semimarkov, log_lik, keep=None):
    """Causal beliefs from per-row log-likelihoods under a chain or an explicit-duration chain.

    Parameters
    ----------
    chain : MarkovChain
        Used when ``semimarkov`` is None.
    semimarkov : SemiMarkovChain or None
    log_lik : ndarray, shape (T, K)
        Tempered emission log-likelihoods (or scaled likelihoods).
    keep : array of int, optional
        Rows whose joint (state, elapsed) belief to return as well.

    Returns
    -------
    beliefs : ndarray, shape (T, K)
        Alone when ``keep`` is None; else with ``joint`` (len(keep), K, D), None for the chain.
    """
    if semimarkov is None:
        beliefs = forward_filter(log_lik, chain.startprob, chain.transmat)[0]
        return beliefs if keep is None else (beliefs, None)
    out = semimarkov_forward_filter(log_lik, semimarkov.startprob, semimarkov.hazard, semimarkov.seg_transmat,
                                    keep)
    return out[0] if keep is None else (out[0], out[2])


def check_emission_weight(emission_weight, weight_grid, who: str = "") -> None:
    """Raise a ValueError unless ``emission_weight`` is > 0, or "auto" with a non-empty grid of values > 0.

    Parameters
    ----------
    emission_weight : float or "auto"
    weight_grid : sequence of float
        The candidates of "auto".
    who : str, default ""
        Put before the message (e.g. ``"HybridHSMM: "``).
    """
    grid = [emission_weight] if emission_weight != "auto" else list(weight_grid)
    if not grid or any(isinstance(w, str) or not w > 0 for w in grid):
        raise ValueError(f"{who}emission_weight must be > 0 or 'auto' with a non-empty weight_grid of "
                         f"values > 0, got {emission_weight!r} and {weight_grid!r}")


def _held_out_user(trials, random_state):
    """Split ``trials`` into (rest, one user drawn with ``random_state``)."""
    users = trials.users()
    if len(users) < 2:
        raise ValueError(f"{trials.name}: emission_weight='auto' needs a validation set or at least 2 "
                         f"training users, found {list(users)}")
    u = users[int(np.random.default_rng(random_state).integers(len(users)))]
    return trials.select(exclude=u), trials.select(users=u)


class HMMFilter(StateEstimator):
    """Causal state recognition with a supervised Gaussian HMM.

    Parameters
    ----------
    n_mix : int, default 1
        Gaussians per state (1: hmmlearn ``GaussianHMM``; more: ``GMMHMM``, each
        state's mixture fit by scikit-learn's ``GaussianMixture``).
    covariance_type : {"full", "diag"}, default "full"
    reg_covar : float, default 0.3
        Added to the diagonal of every covariance, in standardised units (a
        shrinkage that keeps rare states' covariances well conditioned).
    emission_weight : float or "auto", default "auto"
        Exponent w of the emission likelihoods; ``"auto"`` picks it from
        ``weight_grid`` by the filtered beliefs' ``select_by`` score (the Brier score
        by default) on the validation trials (or, when ``fit`` is given none, on one
        training user drawn with ``random_state``, fitting on the others for the
        choice).
    weight_grid : tuple of float, default (0.03, 0.1, 0.3, 1.0)
    select_by : {"brier", "accuracy", "log_loss"}, default "brier"
        Validation score of the filtered beliefs that ``"auto"`` minimises (the
        Brier score and log-loss) or maximises (accuracy).
    duration : {"geometric", "semi-markov"}, default "geometric"
        State dynamics of the filter: the first-order chain, or the explicit-duration
        chain (duration-aware recognition).
    duration_family : {"negbin", "empirical"}, default "negbin"
        Duration distributions when ``duration="semi-markov"``.
    alpha : float, default 0.1
        Dirichlet pseudo-count of the transition counts.
    angles : {"sincos", "raw"}, default "sincos"
    target_position, target_velocity : bool, default True
        Feature options (see :mod:`dvbase.markov.features`).
    random_state : int, default 0

    Attributes
    ----------
    state_names_ : tuple of str
    features_ : KinematicFeatures
    chain_ : MarkovChain
    semimarkov_ : SemiMarkovChain or None
    weights_, means_, covars_ : ndarray
        Emission mixtures: (K, M), (K, M, m) and (K, M, m, m) or (K, M, m).
    model_ : hmmlearn GaussianHMM or GMMHMM
        The same parameters on hmmlearn's model object.
    emission_weight_ : float
    validation_scores_ : dict of float to dict
        Per candidate weight, the filter's validation ``accuracy``, ``macro_f1``,
        ``brier``, ``log_loss`` and ``n`` (``"auto"`` only).
    """

    def __init__(self, n_mix: int = 1, covariance_type: str = "full", reg_covar: float = 0.3,
                 emission_weight="auto", weight_grid: tuple = (0.03, 0.1, 0.3, 1.0), select_by: str = "brier",
                 duration: str = "geometric", duration_family: str = "negbin", alpha: float = 0.1,
                 angles: str = "sincos", target_position: bool = True, target_velocity: bool = True,
                 random_state: int = 0):
        self.n_mix = n_mix
        self.covariance_type = covariance_type
        self.reg_covar = reg_covar
        self.emission_weight = emission_weight
        self.weight_grid = weight_grid
        self.select_by = select_by
        self.duration = duration
        self.duration_family = duration_family
        self.alpha = alpha
        self.angles = angles
        self.target_position = target_position
        self.target_velocity = target_velocity
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting
    def _check_params(self):
        if int(self.n_mix) != self.n_mix or self.n_mix < 1:
            raise ValueError(f"n_mix must be a whole number >= 1, got {self.n_mix!r}")
        if self.covariance_type not in COVARIANCE_TYPES:
            raise ValueError(f"covariance_type must be one of {COVARIANCE_TYPES}, got {self.covariance_type!r}")
        if not self.reg_covar >= 0:
            raise ValueError(f"reg_covar must be >= 0, got {self.reg_covar!r}")
        if self.select_by not in SELECT_BY:
            raise ValueError(f"select_by must be one of {SELECT_BY}, got {self.select_by!r}")
        if self.duration not in DURATIONS:
            raise ValueError(f"duration must be one of {DURATIONS}, got {self.duration!r}")
        check_emission_weight(self.emission_weight, self.weight_grid)

    def fit(self, train, valid=None):
        """Fit on all training users (``train`` and ``valid`` together).

        With ``emission_weight="auto"`` every candidate weight is first scored by
        the filter of a model fit on ``train`` alone, run over ``valid`` (over a
        user drawn from ``train`` when ``valid`` is None or has no labeled frame);
        the model kept is then fit on both (both are training users; the held-out
        user is never seen).

        Parameters
        ----------
        train : TrialSet
            Labeled training trials.
        valid : TrialSet, optional
            A validation user's trials (same vocabulary and layout).
        """
        self._check_params()
        with _small_blas():
            return self._fit(train, valid)

    def _fit(self, train, valid):
        everything = train
        if valid is not None:
            check_vocabulary(train.state_names, valid.state_names, "validation trials")
            everything = train.union(valid)
        if self.emission_weight == "auto":
            # a validation user with no labeled frame cannot score a weight: one of train instead
            labeled = valid is not None and any((t.states != UNLABELED).any() for t in valid)
            sel_train, sel_valid = (train, valid) if labeled else _held_out_user(train, self.random_state)
            sel = self._fit_params(sel_train)
            self.validation_scores_ = self._validation_scores(sel, sel_valid, self.weight_grid)
            sign = -1.0 if self.select_by == "accuracy" else 1.0
            weight = min(self.validation_scores_, key=lambda w: sign * self.validation_scores_[w][self.select_by])
        else:
            weight = float(self.emission_weight)
        for k, v in self._fit_params(everything).items():
            setattr(self, k, v)
        self.emission_weight_ = weight
        return self

    def _fit_params(self, trials) -> dict:
        """Everything fit from ``trials``, as the fitted attributes it becomes."""
        K = trials.n_states
        if K < 1:
            raise ValueError(f"{trials.name}: no state vocabulary")
        feats = KinematicFeatures(self.angles, self.target_position, self.target_velocity).fit(trials)
        X, S = [], []
        for t in trials:
            x, ok = feats.transform(t)
            keep = ok & (t.states != UNLABELED)
            X.append(x[keep])
            S.append(t.states[keep])
        X, S = np.concatenate(X), np.concatenate(S)
        if len(X) == 0:
            raise ValueError(f"{trials.name}: no labeled frames with complete features to fit the HMM on")
        chain = MarkovChain.fit(trials, self.alpha)
        semi = (SemiMarkovChain.fit(trials, self.alpha, self.duration_family)
                if self.duration == "semi-markov" else None)
        weights, means, covars = self._fit_emissions(X, S, K)
        return {"state_names_": tuple(trials.state_names), "features_": feats, "chain_": chain,
                "semimarkov_": semi, "weights_": weights, "means_": means, "covars_": covars,
                "model_": self._hmmlearn_model(chain, weights, means, covars)}

    def _fit_emissions(self, X, S, K):
        m, M, diag = X.shape[1], int(self.n_mix), self.covariance_type == "diag"
        weights = np.full((K, M), 1.0 / M)
        means = np.empty((K, M, m))
        covars = np.empty((K, M, m) if diag else (K, M, m, m))
        for k in range(K):
            x = X[S == k]
            if len(x) < max(m + 1, M):  # unseen or too rare: the pooled labeled frames
                x = X
            if M == 1:
                means[k, 0] = x.mean(axis=0)
                c = np.cov(x, rowvar=False).reshape(m, m)
                covars[k, 0] = np.diag(c) + self.reg_covar if diag else c + self.reg_covar * np.eye(m)
            else:
                gm = GaussianMixture(M, covariance_type=self.covariance_type, reg_covar=max(self.reg_covar, 1e-6),
                                     random_state=self.random_state).fit(x)
                weights[k], means[k], covars[k] = gm.weights_, gm.means_, gm.covariances_
        return weights, means, covars

    def _hmmlearn_model(self, chain, weights, means, covars):
        K, M, m = means.shape
        if M == 1:
            model = GaussianHMM(K, covariance_type=self.covariance_type, init_params="", params="")
            model.means_, model.covars_ = means[:, 0], covars[:, 0]
        else:
            model = GMMHMM(K, n_mix=M, covariance_type=self.covariance_type, init_params="", params="")
            model.weights_, model.means_, model.covars_ = weights, means, covars
        model.n_features = m
        model.startprob_, model.transmat_ = chain.startprob, chain.transmat
        return model

    # ---------------------------------------------------------------- inference
    def _emission_log_lik(self, params, trial):
        """Untempered ``log p(x_t | s_t = k)``, shape (T, K); rows with a missing feature are 0."""
        X, ok = params["features_"].transform(trial)
        K, M, _ = params["means_"].shape
        out = np.empty((len(X), K))
        for k in range(K):
            dens = log_multivariate_normal_density(X, params["means_"][k], params["covars_"][k],
                                                   self.covariance_type)  # (T, M)
            out[:, k] = logsumexp(dens + np.log(params["weights_"][k]), axis=1)
        out[~ok] = 0.0  # a frame with a missing feature carries no evidence
        return out

    @staticmethod
    def _filter_ll(params, log_lik, keep=None):
        """Filter tempered log-likelihoods: beliefs (T, K), plus the joint at ``keep``."""
        return filter_log_lik(params["chain_"], params["semimarkov_"], log_lik, keep)

    def _validation_scores(self, params, trials, weights) -> dict:
        """Per weight: filtered accuracy, macro-F1, Brier score, log-loss over the labeled
        frames of ``trials`` (the emissions are computed once for all weights)."""
        from ..metrics import classification_scores

        lls = [self._emission_log_lik(params, t) for t in trials]
        states = np.concatenate([t.states for t in trials])
        lab = states != UNLABELED
        out = {}
        for w in weights:
            beliefs = np.concatenate([self._filter_ll(params, w * ll) for ll in lls])
            sc = classification_scores(states, beliefs)
            sc["log_loss"] = float(-np.mean(np.log(np.clip(beliefs[lab, states[lab]], 1e-12, None))))
            out[float(w)] = sc
        return out

    @property
    def _params(self) -> dict:
        check_is_fitted(self, "model_")
        return {k: getattr(self, k) for k in ("features_", "chain_", "semimarkov_", "weights_", "means_",
                                              "covars_")}

    def log_likelihood(self, trial) -> np.ndarray:
        """Tempered emission log-likelihoods ``w * log p(x_t | s_t = k)``, shape (T, K)."""
        params = self._params
        with _small_blas():
            return self.emission_weight_ * self._emission_log_lik(params, trial)

    def filter_trial(self, trial) -> np.ndarray:
        """Causal beliefs ``p(state_t | rows 0..t)``, shape (T, K)."""
        return self._filter_ll(self._params, self.log_likelihood(trial))

    def filter_joint(self, trial, rows) -> tuple[np.ndarray, np.ndarray | None]:
        """Beliefs and, for ``duration="semi-markov"``, the joint (state, elapsed) beliefs at some rows.

        Parameters
        ----------
        trial : Trial
        rows : array_like of int, shape (n,)
            Rows whose joint belief is kept.

        Returns
        -------
        beliefs : ndarray, shape (T, K)
        joint : ndarray, shape (n, K, D), or None
            None for the first-order chain's (``duration="geometric"``) filter.
        """
        return self._filter_ll(self._params, self.log_likelihood(trial), keep=np.asarray(rows))
