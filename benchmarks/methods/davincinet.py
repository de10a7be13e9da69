"""daVinciNet methods: the rows of the paper's Tables II and III, and Fusion-KVE.

``quick`` is small enough for the default ``dvbench run`` (a few seconds per fold on
the synthetic set: small layers, a stride over the training windows, few epochs);
``paper`` has the paper's sizes (n_kin = n_scene = n_RoI = 32, n' = 96, m = 1024,
100 RoI features, T_obs = H = 20) and frozen EfficientNet-Lite0 frame features (the
paper's came from a pretrained VGG-16, whose weights are not shipped). For the synthetic
data, docs/davincinet-synthetic.toml trains the small-cnn end to end instead.

The paper does not fix a training recipe. The ``paper`` preset of the trajectory rows
(``davincinet-kin``, ``davincinet-scene``, ``davincinet``) uses the one that generalises
across users on JIGSAWS (:data:`RECIPE`, measured in docs/davincinet.md): the decoder
corrects the tuned ``kf-singer`` forecast and starts as it, the epoch and the scale of
the correction (one per horizon step) are chosen on the validation user's 1-s MAE, the
camera-frame orientation (left out, or as sine and cosine) is chosen per fold on the
validation user too, an L1 loss and a low learning rate. ``davincinet-kin-literal`` is
the recipe this code had before (no base, squared error, Euler angles as sine and
cosine, the epoch of the lowest joint validation loss), reported beside it.
"""

from davincinet.fusion import FusionKVE
from davincinet.predictors import KVE, DaVinciNetPredictor
from dvbase.markov import HMMFilter, SemiMarkovPredictor
from dvbase.markov.hybrid import HybridHSMM

from ..registry import MethodSpec, register

QUICK = dict(kin_hidden=16, scene_hidden=16, roi_hidden=16, decoder_hidden=32, scene_dim=128,
             roi_features=32, roi_channels=(8, 16), vision_dropout=0.3, epochs=3, batch_size=64, lr=3e-3,
             patience=2, train_stride=10, valid_stride=10, estimator_crossfit=2, progress=False)
PAPER = dict(epochs=20, batch_size=128, lr=2e-3, patience=4, train_stride=2, valid_stride=4,
             estimator_crossfit=2)
RECIPE = dict(base="kf-singer", select_s=1.0, shrink="per-step", trajectory_norm="l1", lr=2e-4, weight_decay=1e-4,
              angles=("drop", "sincos"), epochs=20, patience=5)
"""The training recipe of the trajectory rows' ``paper`` preset (the architecture is the paper's)."""
PAPER_VISION = dict(backbone="efficientnet-lite0")  # frozen ImageNet features (the paper: VGG-16's)
QUICK_ESTIMATOR = dict(hidden=16, levels=4, epochs=6, lr=1e-2, patience=2, batch_size=8)
PAPER_ESTIMATOR = dict(hidden=32, levels=5, dropout=0.3, epochs=60, lr=3e-3, patience=10, batch_size=4,
                       positions=("relative", True), angles=("sincos", "drop"))
"""The paper preset's Fusion-KVE: the kinematics modality reads the tool-tip positions relative to the
trial's first row or as recorded, then the Euler angles as sine and cosine or not at all, whichever the
validation user prefers (docs/davincinet.md). Inside a daVinciNet the estimator reads the angles the
daVinciNet reads (its own choice)."""


ESTIMATORS = {"quick": QUICK_ESTIMATOR, "paper": PAPER_ESTIMATOR}
"""Each preset's Fusion-KVE settings."""


def _presets(variant: str, modalities=None, vision: bool = True, recipe: bool = False) -> dict:
    out = {}
    for name, base in (("quick", QUICK), ("paper", PAPER)):
        params = {"variant": variant, **base}
        if vision and name == "paper":
            params.update(PAPER_VISION)
        if recipe and name == "paper":
            params.update(RECIPE)
        if modalities is not None:
            params["estimator"] = FusionKVE(modalities=modalities, **ESTIMATORS[name])
        out[name] = params
    return out


register(MethodSpec(
    "davincinet-kin", DaVinciNetPredictor,
    "daVinciNet on kinematics only: trajectory and state decoders on H_kin, history from Fusion-K",
    presets=_presets("kin", ("kinematics",), vision=False, recipe=True)))
register(MethodSpec(
    "davincinet-kin-literal", DaVinciNetPredictor,
    "davincinet-kin trained as before the recipe: no base, squared error, joint-loss epoch, sin/cos Euler angles",
    presets=_presets("kin", ("kinematics",), vision=False)))
register(MethodSpec(
    "davincinet-scene", DaVinciNetPredictor,
    "daVinciNet trajectory decoder on {H_scene, H_kin}",
    needs=("video",), presets=_presets("scene", recipe=True)))
register(MethodSpec(
    "davincinet", DaVinciNetPredictor,
    "full daVinciNet: both decoders on Q = {H_scene, H_RoI, H_kin}, state history from Fusion-KVE",
    needs=("video",), presets=_presets("full", KVE, recipe=True)))
register(MethodSpec(
    "davincinet-state-q", DaVinciNetPredictor,
    "daVinciNet state decoder on Q only (no estimator history)",
    needs=("video",), presets=_presets("state-q")))
register(MethodSpec(
    "davincinet-state-est", DaVinciNetPredictor,
    "daVinciNet state decoder on the Fusion-KVE history only (no Q)",
    needs=("video",), presets=_presets("state-est", KVE)))
register(MethodSpec(
    "fusion-kve", FusionKVE,
    "Fusion-KVE causal state estimator (kinematics, vision, events; KV without events)",
    needs=("video",),
    presets={"quick": dict(QUICK_ESTIMATOR), "paper": {**PAPER_ESTIMATOR, **PAPER_VISION}}))
register(MethodSpec(
    "fusion-k", FusionKVE,
    "Fusion-K: Fusion-KVE on kinematics alone, davincinet-kin's estimator (its inputs chosen on the validation user)",
    presets={name: {"modalities": ("kinematics",), **est} for name, est in ESTIMATORS.items()}))
register(MethodSpec(
    "fusion-k-hsmm", HybridHSMM,
    "hsmm's explicit-duration filter and forecast on Fusion-K's scaled likelihood plus the Gaussian HMM's "
    "emissions (recognition that does not flicker)",
    presets={name: {"hmm": HMMFilter(), "estimator": FusionKVE(modalities=("kinematics",), **est)}
             for name, est in ESTIMATORS.items()}, default=False))
register(MethodSpec(
    "semi-markov-fusion-k", SemiMarkovPredictor,
    "explicit-duration semi-Markov chain from the state and time-in-state Fusion-K decodes causally",
    seeded=True,
    presets={name: {"estimator": FusionKVE(modalities=("kinematics",), **est)} for name, est in ESTIMATORS.items()}))
