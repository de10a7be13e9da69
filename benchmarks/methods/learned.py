"""Learned references: ``gru``, the floor below which no learned method is worth reporting,
and ``gru-kf``, the same net correcting the tuned Singer filter's forecast.

``quick`` keeps the default ``dvbench run`` short (a stride over the training windows,
few epochs); ``paper`` is the recipe measured on JIGSAWS in docs/methods.md (64 units,
Adam 1e-3 with weight decay 1e-4, dropout 0.2, epoch chosen on the validation user's
1-s MAE).
"""

from davincinet.gru import GRUPredictor

from ..registry import MethodSpec, register

QUICK = dict(hidden=32, epochs=6, patience=3, train_stride=4, progress=False)
PAPER = dict(hidden=64, epochs=40, patience=6)

register(MethodSpec(
    "gru", GRUPredictor,
    "minimal learned reference: one GRU over the window, L1 on displacements, state and spread heads",
    presets={"quick": dict(QUICK), "paper": dict(PAPER)}))
register(MethodSpec(
    "gru-kf", GRUPredictor,
    "the gru net trained on the residual of kf-singer's forecast (starts as the filter)",
    presets={"quick": dict(QUICK, base="kf-singer"), "paper": dict(PAPER, base="kf-singer")}))
