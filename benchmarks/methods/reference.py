"""Reference methods: hold, hold-gauss, prior, persist-oracle."""

from dvbase.reference import HoldPredictor, PersistOraclePredictor, PriorPredictor

from ..registry import MethodSpec, register

register(MethodSpec(
    "hold", HoldPredictor, "last observed position, zero velocity (no covariance)"))
register(MethodSpec(
    "hold-gauss", HoldPredictor,
    "last observed position with the training users' per-horizon Gaussian spread of the displacement",
    presets={"quick": {"spread": "gaussian"}, "paper": {"spread": "gaussian"}}))
register(MethodSpec(
    "prior", PriorPredictor, "training-set state frequencies at every step"))
register(MethodSpec(
    "persist-oracle", PersistOraclePredictor,
    "ORACLE: the true state of the last observed frame persists"))
