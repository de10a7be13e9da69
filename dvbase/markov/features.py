"""Per-frame observation features of the HMM, causal and standardised.

From a trial's rows (nothing after a row is used for that row):

- the input series (``kinematics``), with each Euler-angle column (``ex1``, ``ey2``,
  ...: the JIGSAWS loader's names) replaced by its sine and cosine, so that an angle
  wrapping at +-pi stays one cluster;
- optionally the end-effector positions (``targets``, mm) and their velocities
  (backward difference times the rate, mm/s; zero at the first row).

The standardisation (mean and standard deviation per feature) is fit on training
trials only. Rows with a missing value (NaN) are left out of the fit and reported
as missing by :meth:`KinematicFeatures.transform`.
"""

from __future__ import annotations

import numpy as np

from ..data.jigsaws import angle_columns


def raw_features(trial, angles: str = "sincos", target_position: bool = True,
                 target_velocity: bool = True) -> tuple[np.ndarray, tuple]:
    """Unscaled features of every row of a trial.

    Parameters
    ----------
    trial : Trial
    angles : {"sincos", "raw"}, default "sincos"
    target_position, target_velocity : bool, default True

    Returns
    -------
    X : ndarray, shape (T, m)
    names : tuple of str, length m
    """
    if angles not in ("sincos", "raw"):
        raise ValueError(f"angles must be 'sincos' or 'raw', got {angles!r}")
    kin = trial.kinematics
    wrap = set(angle_columns(trial.kinematic_names)) if angles == "sincos" else set()
    cols, names = [], []
    for j, n in enumerate(trial.kinematic_names):
        if j in wrap:
            cols += [np.sin(kin[:, j]), np.cos(kin[:, j])]
            names += [f"sin_{n}", f"cos_{n}"]
        else:
            cols.append(kin[:, j])
            names.append(n)
    if target_position:
        cols += list(trial.targets.T)
        names += list(trial.target_names)
    if target_velocity:
        v = np.zeros_like(trial.targets)
        v[1:] = np.diff(trial.targets, axis=0) * trial.rate_hz
        cols += list(v.T)
        names += [f"v_{n}" for n in trial.target_names]
    X = np.stack(cols, axis=1) if cols else np.empty((len(trial), 0))
    return X, tuple(names)


class KinematicFeatures:
    """Standardised HMM features; :meth:`fit` on training trials only.

    Parameters
    ----------
    angles : {"sincos", "raw"}, default "sincos"
    target_position, target_velocity : bool, default True

    Attributes
    ----------
    Set by ``fit``:

    names_ : tuple of str
    mean_, scale_ : ndarray, shape (m,)
    kinematic_names_ : tuple of str
        The input layout it was fit on (a trial with another layout is refused).
    """

    def __init__(self, angles: str = "sincos", target_position: bool = True,
                 target_velocity: bool = True):
        self.angles = angles
        self.target_position = target_position
        self.target_velocity = target_velocity

    def _raw(self, trial):
        return raw_features(trial, self.angles, self.target_position, self.target_velocity)

    def fit(self, trials) -> "KinematicFeatures":
        """Fit the standardisation on the finite rows of ``trials`` (a TrialSet)."""
        parts = [self._raw(t)[0] for t in trials]
        X = np.concatenate(parts) if parts else np.empty((0, 0))
        X = X[np.isfinite(X).all(axis=1)]
        if len(X) < 2:
            raise ValueError(f"{getattr(trials, 'name', 'trials')}: fewer than 2 complete rows to fit "
                             "the feature scaling on")
        self.kinematic_names_ = tuple(trials[0].kinematic_names)
        self.names_ = self._raw(trials[0])[1]
        self.mean_ = X.mean(axis=0)
        sd = X.std(axis=0)
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)  # a constant feature stays constant
        return self

    def transform(self, trial) -> tuple[np.ndarray, np.ndarray]:
        """Standardised features of every row.

        Returns
        -------
        X : ndarray, shape (T, m)
            Missing rows hold zeros.
        ok : ndarray of bool, shape (T,)
            False where a feature is missing (NaN).

        Raises
        ------
        ValueError
            The trial's kinematic layout differs from the one fit on.
        """
        if tuple(trial.kinematic_names) != self.kinematic_names_:
            raise ValueError(f"trial {trial.trial_id}: kinematic_names {tuple(trial.kinematic_names)} "
                             f"differ from the training layout {self.kinematic_names_}")
        X = (self._raw(trial)[0] - self.mean_) / self.scale_
        ok = np.isfinite(X).all(axis=1)
        X[~ok] = 0.0
        return X, ok
