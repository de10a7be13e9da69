"""The ablation rows of daVinciNet: which encoders each decoder attends over, and the history.

:data:`VARIANTS` names the rows of the paper's Tables II and III that
:class:`~davincinet.predictors.DaVinciNetPredictor`'s ``variant`` picks (its module
docstring has the table).
"""

from __future__ import annotations

from dataclasses import dataclass

from dvbase.forecast import STATE, TRAJECTORY


@dataclass(frozen=True)
class Variant:
    """Wiring of one ablation row (see the module docstring).

    Attributes
    ----------
    trajectory : tuple of str or None
        Encoders the trajectory decoder attends over; None: no trajectory decoder.
    state : tuple of str or None
        Encoders the state decoder attends over (``()``: none); None: no state decoder.
    history : bool
        The state decoder reads the causal estimator's belief history.
    estimator : tuple of str or None
        Modalities of the default :class:`~davincinet.fusion.FusionKVE` estimator
        (``events`` is dropped when the data has none); None: no estimator.
    """

    trajectory: tuple | None
    state: tuple | None
    history: bool
    estimator: tuple | None

    @property
    def tasks(self) -> tuple:
        """The forecasts the row makes: ``"trajectory"`` and/or ``"state"``, one per decoder."""
        return tuple(t for t, d in ((TRAJECTORY, self.trajectory), (STATE, self.state)) if d is not None)

    @property
    def encoders(self) -> set:
        """Encoders any decoder uses (a subset of ``{"scene", "roi", "kin"}``)."""
        return set(self.trajectory or ()) | set(self.state or ())


KVE = ("kinematics", "vision", "events")
VARIANTS = {
    "kin": Variant(("kin",), ("kin",), True, ("kinematics",)),
    "scene": Variant(("scene", "kin"), None, False, None),
    "full": Variant(("scene", "roi", "kin"), ("scene", "roi", "kin"), True, KVE),
    "state-q": Variant(None, ("scene", "roi", "kin"), False, None),
    "state-qh": Variant(None, ("scene", "roi", "kin"), True, KVE),
    "state-est": Variant(None, (), True, KVE),
}
