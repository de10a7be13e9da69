"""What the torch predictors share: vision inputs, float64 inference, training noise, a fit memory.

:class:`TorchPredictor` is the mixin of :class:`~davincinet.predictors.DaVinciNetPredictor`
and :class:`~davincinet.fusion.FusionKVE`. It holds what both do the same way:

- the frame backbone's per-frame features (:meth:`TorchPredictor._frame_features`,
  under the key :attr:`TorchPredictor._feature_key`), computed through
  :func:`davincinet.vision.frame_features` with a seeded backbone, and the check
  that trials have the video they need (:func:`check_video`);
- float64 copies of the trained modules for inference (:func:`float64_copy`), which
  are rebuilt on demand and so left out of a pickle (``__getstate__``);
- Gaussian input noise while training (:func:`add_input_noise`);
- the classical forecast a net learns to correct (:func:`make_base`, the
  ``base=`` parameter of :class:`~davincinet.gru.GRUPredictor` and
  :class:`~davincinet.predictors.DaVinciNetPredictor`).

:class:`FitMemory` is what their ``memory=`` parameter takes, in the role of
scikit-learn's ``Pipeline(memory=...)``: a Fusion-KVE fit with the same
hyperparameters on the same data is copied from it instead of trained again.
"""

from __future__ import annotations

import copy
from collections import OrderedDict

import numpy as np
import torch

from dvbase.data import TrialSet

from .training import seed_torch, split_seed

MEMO_SIZE = 32
"""Fits a :class:`FitMemory` keeps by default."""

BASES = ("hold", "kf-cv", "kf-ca", "kf-singer")
"""Names a ``base=`` parameter takes: the trajectory forecasters of :mod:`dvbase` a net corrects."""

SHARED = "shared"
"""The ``memory`` value naming the process-wide :data:`SHARED_MEMORY` (the default)."""


class FitMemory:
    """Fitted attributes kept in this process, keyed by hyperparameters and data.

    An estimator given a memory (``memory=``) looks its fit up by a key made of its
    hyperparameters (all but ``memory`` and ``progress``) and the fingerprints of
    its training and validation data; when the key is there, the fitted attributes
    are copied from the memory instead of trained again (training is
    deterministic, so the result is the same), and otherwise the new fit is stored.

    A memory is a handle, like the location of a ``joblib.Memory``: copying it
    (``copy.copy``, ``copy.deepcopy``, and so :func:`sklearn.base.clone` of an
    estimator that holds it) gives the same memory, so an estimator, its clones
    and the estimator a predictor clones from its ``estimator`` parameter share
    it. Pickled, it comes back empty (what it holds is a cache), except
    :data:`SHARED_MEMORY`, which comes back as the receiving process's own.

    Parameters
    ----------
    maxsize : int, default 32
        Fits kept; the least recently used one is dropped first.
    """

    def __init__(self, maxsize: int = MEMO_SIZE):
        if int(maxsize) < 1:
            raise ValueError(f"FitMemory: maxsize must be >= 1, got {maxsize!r}")
        self.maxsize = int(maxsize)
        self._fits: OrderedDict = OrderedDict()

    def __len__(self) -> int:
        return len(self._fits)

    def __contains__(self, key) -> bool:
        return key in self._fits

    def get(self, key) -> dict | None:
        """A deep copy of the attributes stored under ``key`` (now the most recently used), or None."""
        if key not in self._fits:
            return None
        self._fits.move_to_end(key)
        return copy.deepcopy(self._fits[key])

    def put(self, key, attrs: dict) -> None:
        """Store a deep copy of ``attrs`` (attribute name to value) under ``key``.

        Parameters
        ----------
        key : hashable
            The fit's hyperparameters and data fingerprints.
        attrs : dict of str to object
            The fitted attributes to restore on a later hit.
        """
        self._fits[key] = copy.deepcopy(attrs)
        while len(self._fits) > self.maxsize:
            self._fits.popitem(last=False)

    def clear(self) -> None:
        """Forget every fit."""
        self._fits.clear()

    def __copy__(self) -> "FitMemory":
        return self

    def __deepcopy__(self, memo) -> "FitMemory":
        return self

    def __reduce__(self):
        if self is SHARED_MEMORY:
            return (_shared_memory, ())
        return (type(self), (self.maxsize,))

    def __repr__(self) -> str:
        return f"FitMemory(maxsize={self.maxsize})"


SHARED_MEMORY = FitMemory(MEMO_SIZE)
"""The process-wide memory that ``memory="shared"`` names: within one process (one
benchmark worker), the joint model, the state-only model and the estimator method of
a fold fit the same Fusion-KVE once."""


def _shared_memory() -> FitMemory:
    return SHARED_MEMORY


def resolve_memory(memory) -> FitMemory | None:
    """The :class:`FitMemory` a ``memory`` parameter names.

    Parameters
    ----------
    memory : None, "shared" or FitMemory
        None: no memory (every fit trains); ``"shared"``: :data:`SHARED_MEMORY`; a
        FitMemory: that one.

    Returns
    -------
    FitMemory or None

    Raises
    ------
    ValueError
        Any other value.
    """
    if memory is None:
        return None
    if isinstance(memory, FitMemory):
        return memory
    if isinstance(memory, str) and memory == SHARED:
        return SHARED_MEMORY
    raise ValueError(f"memory must be None, {SHARED!r} or a FitMemory, got {memory!r}")


def float64_copy(module: torch.nn.Module, device=None) -> torch.nn.Module:
    """A float64 copy of a trained module in eval mode, for inference.

    In float64 a forecast does not depend on which other windows share its batch.

    Parameters
    ----------
    module : torch.nn.Module
    device : str or torch.device, optional
        Where the copy goes (it stays where ``module`` is when None).

    Returns
    -------
    torch.nn.Module
    """
    m = copy.deepcopy(module).double()
    if device is not None:
        m = m.to(device)
    return m.eval()


def make_base(base):
    """The unfitted classical forecaster a ``base=`` parameter names.

    A net with a base predicts the correction to the base's forecast (fit on the
    same training users), starting at zero so that the untrained net returns the
    base forecast exactly.

    Parameters
    ----------
    base : str, Predictor or None
        One of :data:`BASES` (``hold``: the last position; ``kf-*``: the Kalman
        filter of that motion model, noise tuned on the training users), a
        :class:`~dvbase.forecast.Predictor` that makes trajectory forecasts (cloned),
        or None (no base).

    Returns
    -------
    Predictor or None

    Raises
    ------
    ValueError
        An unknown name, or a predictor without trajectory forecasts.
    """
    from sklearn.base import clone

    from dvbase.forecast import TRAJECTORY

    if base is None:
        return None
    if isinstance(base, str):
        if base not in BASES:
            raise ValueError(f"base must be None or one of {', '.join(BASES)} (a trajectory forecaster), "
                             f"got {base!r}")
        if base == "hold":
            from dvbase.reference import HoldPredictor

            return HoldPredictor()
        from dvbase.kalman import KalmanPredictor

        return KalmanPredictor(model=base.split("-", 1)[1])
    if TRAJECTORY not in getattr(base, "tasks", ()):
        raise ValueError(f"base must make trajectory forecasts; {type(base).__name__} does "
                         f"{tuple(getattr(base, 'tasks', ()))}")
    return clone(base)


def base_window_mean(base, pos: np.ndarray, horizon: int) -> np.ndarray:
    """A fitted base's forecast from each window's observed positions alone.

    What the online predictor runs at every tick (a window-mode Kalman filter is a
    fixed linear map of the window); the batch predictor's ``predict_trajectory``
    of the same windows gives the same numbers.

    Parameters
    ----------
    base : HoldPredictor or KalmanPredictor
        Fitted (a Kalman filter with ``filtering="window"``).
    pos : ndarray, shape (B, T, r)
        Observed positions of each window.
    horizon : int

    Returns
    -------
    ndarray, shape (B, horizon, r)

    Raises
    ------
    ValueError
        Another kind of base (it needs more than the window).
    """
    from dvbase.kalman import KalmanPredictor
    from dvbase.kalman.runners import from_series, kf_windows, to_series
    from dvbase.reference import HoldPredictor

    pos = np.asarray(pos, dtype=np.float64)
    if isinstance(base, HoldPredictor):
        return np.repeat(pos[:, -1:], int(horizon), axis=1)
    if isinstance(base, KalmanPredictor) and base.filtering == "window":
        mean, var = kf_windows(base.model_, to_series(pos, base.axis_scale_), int(horizon))
        return from_series(mean, var, len(pos), base.axis_scale_)[0]
    raise ValueError(f"a base forecast from the window alone needs hold or a window-mode Kalman filter, "
                     f"got {type(base).__name__}")


def crossfit_beliefs(estimator, train: TrialSet, valid: TrialSet | None, n_splits: int, adopt=None) -> list:
    """Out-of-fold beliefs of a fitted estimator for its training trials, a list of (T, K) arrays.

    The training users are split into ``n_splits`` groups; each group's beliefs come
    from a clone of ``estimator`` (its hyperparameters, a seed of its own) fit on the
    other groups, so a model trained on them sees beliefs as noisy as on a new user.
    ``n_splits < 2`` (or fewer users) returns the estimator's in-sample beliefs.

    Parameters
    ----------
    estimator : StateEstimator
        Fitted, with ``filter_trials(trials)`` and a ``random_state`` parameter.
    train : TrialSet
        The training users it was fit on.
    valid : TrialSet or None
        The validation user each clone early-stops on (as the estimator did).
    n_splits : int
        Groups of users (at most one per user).
    adopt : callable, optional
        ``adopt(clone)`` after each clone's fit (e.g. to give it the estimator's fusion weights).

    Returns
    -------
    list of ndarray, each of shape (T, K)
        One per trial of ``train``, in its order.
    """
    from sklearn.base import clone

    users = train.users()
    if n_splits < 2 or len(users) < 2:
        return estimator.filter_trials(train)
    groups = np.array_split(np.array(users), min(int(n_splits), len(users)))
    quiet = {"progress": False} if "progress" in estimator.get_params(deep=False) else {}
    by_id = {}
    for g, members in enumerate(groups):
        inner = clone(estimator).set_params(random_state=split_seed(estimator.random_state, "crossfit", str(g)),
                                            **quiet)
        inner.fit(train.select(exclude=list(members)), valid)
        if adopt is not None:
            adopt(inner)
        held = train.select(users=list(members))
        for t, b in zip(held, inner.filter_trials(held)):
            by_id[t.trial_id] = b
    return [by_id[t.trial_id] for t in train]


def candidates(value, allowed, what: str) -> tuple:
    """The options a parameter names: one (a string) or a tuple of candidates to choose among.

    Parameters
    ----------
    value : str, bool or a tuple or list of them
    allowed : tuple
    what : str
        The parameter, as the error names it.

    Returns
    -------
    tuple

    Raises
    ------
    ValueError
        No candidate, or one not in ``allowed``.
    """
    choices = tuple(value) if isinstance(value, (tuple, list)) else (value,)
    if not choices or any(c not in allowed for c in choices):
        raise ValueError(f"{what} must be one of {allowed} or a tuple of them, got {value!r}")
    return choices


def pad_right(xs, ys) -> tuple[torch.Tensor, torch.Tensor]:
    """Sequences of different lengths as one right-padded batch.

    Right padding leaves a causal net's outputs before it unchanged; the padded
    labels are UNLABELED, so no loss reads them.

    Parameters
    ----------
    xs : list of ndarray or Tensor, each of shape (T_i, n)
        Inputs per sequence.
    ys : list of ndarray or Tensor of int, each of shape (T_i,)
        Labels per sequence (-1 = unlabeled).

    Returns
    -------
    X : Tensor, shape (B, max T_i, n), float32
        Zeros after each sequence's end.
    Y : Tensor, shape (B, max T_i), int64
        UNLABELED after each sequence's end.
    """
    from dvbase.data.trial import UNLABELED

    T = max(len(x) for x in xs)
    X = torch.zeros(len(xs), T, xs[0].shape[1])
    Y = torch.full((len(xs), T), UNLABELED, dtype=torch.long)
    for j, (x, y) in enumerate(zip(xs, ys)):
        X[j, :len(x)] = torch.as_tensor(x, dtype=torch.float32)
        Y[j, :len(y)] = torch.as_tensor(y, dtype=torch.long)
    return X, Y


def add_input_noise(x: torch.Tensor, noise: float, rng: np.random.Generator) -> torch.Tensor:
    """``x`` plus Gaussian noise of standard deviation ``noise`` (training augmentation).

    Parameters
    ----------
    x : Tensor, shape (B, ...)
        Scaled inputs of one training batch.
    noise : float
        Standard deviation; ``x`` is returned unchanged when it is not > 0.
    rng : numpy.random.Generator
        The batch generator's stream (one normal draw per element of ``x``).

    Returns
    -------
    Tensor, shape (B, ...)
        In the dtype and on the device of ``x``.
    """
    if not noise > 0:
        return x
    return x + torch.as_tensor(rng.normal(0.0, noise, tuple(x.shape)), dtype=x.dtype, device=x.device)


def check_video(trials: TrialSet, who: str, what: str) -> None:
    """Raise a ValueError naming up to three trials of ``trials`` without video.

    Parameters
    ----------
    trials : TrialSet
    who : str
        What needs the video (the message starts with it).
    what : str
        Said in brackets at the end of the message.
    """
    if not trials.has_video:
        missing = [t.trial_id for t in trials if t.video is None][:3]
        raise ValueError(f"{who} needs video; trials {missing} of {trials.name!r} have none ({what})")


class TorchPredictor:
    """Mixin of the torch predictors (see the module docstring).

    It reads the hyperparameters ``backbone``, ``image_size``, ``backbone_weights``,
    ``cache_dir``, ``device``, ``progress`` and ``random_state`` of the class it is
    mixed into, and leaves the attributes named in ``_float64_copies`` (float64
    inference copies, rebuilt on demand) out of a pickle.
    """

    seeded = True  # initialisation, batch order and dropout come from random_state
    _float64_copies: tuple = ()

    def __getstate__(self):
        state = dict(self.__dict__)
        for name in self._float64_copies:
            state.pop(name, None)
        return state

    @property
    def _feature_key(self) -> str:
        """Name of the frame backbone's per-frame features in ``Trial.features``.

        For example ``"small-cnn@64"`` (:func:`davincinet.vision.feature_key` of
        ``backbone`` and ``image_size``).
        """
        from .vision import feature_key

        return feature_key(self.backbone, self.image_size)

    def _frame_features(self, trials: TrialSet) -> TrialSet:
        """The trials with the backbone's per-frame features (cached on disk)."""
        from .vision import frame_features

        if all(self._feature_key in t.features for t in trials):
            return trials
        # a randomly initialised backbone is drawn from torch's global generator: seed it
        seed_torch(split_seed(self.random_state, "backbone"))
        return frame_features(trials, self.backbone, image_size=self.image_size, cache_dir=self.cache_dir,
                              device=self.device, progress=self.progress, weights=self.backbone_weights)
