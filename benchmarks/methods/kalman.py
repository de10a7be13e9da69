"""Kalman-filter trajectory baselines: kf-cv, kf-ca, kf-singer, kf-imm.

Every one is tuned per LOUO fold on the fold's training users (MAE at 1 s by
default, see :mod:`dvbase.kalman.tuning`) and filters each observation window
afresh (``filtering="window"``, like the learned models). ``paper`` tunes on denser
tuning windows.
"""

from dvbase.kalman import IMMPredictor, KalmanPredictor

from ..registry import MethodSpec, register


def _presets(**params):
    return {"quick": dict(params), "paper": {**params, "tune_stride": 1}}


register(MethodSpec(
    "kf-cv", KalmanPredictor, "Kalman filter, constant velocity per axis, noise tuned on training users",
    presets=_presets(model="cv")))
register(MethodSpec(
    "kf-ca", KalmanPredictor, "Kalman filter, constant acceleration per axis, noise tuned on training users",
    presets=_presets(model="ca")))
register(MethodSpec(
    "kf-singer", KalmanPredictor,
    "Kalman filter, Singer / damped (Ornstein-Uhlenbeck) velocity per axis, noise tuned on training users",
    presets=_presets(model="singer")))
register(MethodSpec(
    "kf-imm", IMMPredictor, "IMM of hold, CV and CA filters per axis, noise and switching tuned on training users",
    presets={"quick": {}, "paper": {"tune_stride": 10}}))
