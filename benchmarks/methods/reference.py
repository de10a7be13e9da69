"""Reference methods: hold, prior, persist-oracle."""

from dvbase.reference import HoldPredictor, PersistOraclePredictor, PriorPredictor

from ..registry import MethodSpec, register

register(MethodSpec(
    "hold", HoldPredictor, "last observed position, zero velocity (no covariance)"))
register(MethodSpec(
    "prior", PriorPredictor, "training-set state frequencies at every step"))
register(MethodSpec(
    "persist-oracle", PersistOraclePredictor,
    "ORACLE: the true state of the last observed frame persists"))
