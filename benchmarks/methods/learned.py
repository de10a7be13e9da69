"""Learned references: ``gru``, the floor below which no learned method is worth reporting,
and ``gru-kf``, the same net correcting the tuned Singer filter's forecast; the
whole-history state models ``rnn-filter`` (a causal GRU from the trial's first row)
and ``neural-hsmm`` (its posterior as a scaled likelihood, with the Gaussian HMM's
emissions, in ``hsmm``'s explicit-duration filter and forecast); ``tcn-filter``, a
causal multi-stage TCN (MS-TCN, forward-only) in ``rnn-filter``'s place, and
``tcn-hsmm``, the explicit-duration filter on its scaled likelihood.

``quick`` keeps the default ``dvbench run`` short (a stride over the training windows,
few epochs); ``paper`` is the recipe measured on JIGSAWS in docs/methods.md (64 units,
Adam 1e-3 with weight decay 1e-4, dropout 0.2, epoch chosen on the validation user's
1-s MAE).
"""

from davincinet.gru import GRUPredictor
from davincinet.recognizer import RNNFilter
from davincinet.tcn_filter import TCNFilter
from dvbase.markov import HMMFilter
from dvbase.markov.hybrid import HybridHSMM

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

RNN_QUICK = dict(hidden=32, epochs=5, patience=3, crops_per_trial=2, refit=False, progress=False)
register(MethodSpec(
    "rnn-filter", RNNFilter,
    "causal whole-history GRU from the trial's first row: the current state and the state 1..H rows ahead",
    presets={"quick": dict(RNN_QUICK), "paper": {}}))
HYBRID = dict(hmm=HMMFilter())  # the Gaussian HMM's emissions beside rnn-filter's scaled likelihood
register(MethodSpec(
    "neural-hsmm", HybridHSMM,
    "hsmm's explicit-duration filter and forecast on rnn-filter's scaled likelihood plus the Gaussian HMM's emissions",
    presets={"quick": dict(HYBRID), "paper": dict(HYBRID)}, inner="rnn-filter"))
register(MethodSpec(
    "neural-hsmm-post", HybridHSMM,
    "rnn-filter's posterior as the state belief, hsmm's duration model carrying the time in state and forecasting",
    presets={"quick": {"belief": "posterior"}, "paper": {"belief": "posterior"}}, inner="rnn-filter"))

TCN_QUICK = dict(hidden=32, levels=4, stages=2, epochs=5, patience=3, crop=400, crops_per_trial=2, refit=False,
                 progress=False)
register(MethodSpec(
    "tcn-filter", TCNFilter,
    "causal multi-stage TCN (MS-TCN, forward-only) with its smoothing loss: the current state and 1..H rows ahead",
    # paper: the recorded positions a priori (Fusion-K kept them in 16 of 18 fits on Suturing) and 40 epochs,
    # which halves the fit against choosing the positions too
    presets={"quick": dict(TCN_QUICK), "paper": dict(positions="absolute", epochs=40, patience=8)}, default=False))
register(MethodSpec(
    "tcn-hsmm", HybridHSMM,
    "hsmm's explicit-duration filter and forecast on tcn-filter's scaled likelihood plus the Gaussian HMM's emissions",
    presets={"quick": dict(HYBRID), "paper": dict(HYBRID)}, inner="tcn-filter", default=False))
