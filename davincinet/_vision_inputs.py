"""The scene and RoI inputs of :class:`~davincinet.predictors.DaVinciNetPredictor`, computed through :mod:`davincinet.vision`.

:class:`VisionInputs` is the predictor's mixin that adds to trials the per-row inputs
its encoders read (cached on disk, so repeated calls are cheap): backbone features,
resized frames, the random-features control (:func:`noise_features`) and RoI crops.
"""

from __future__ import annotations

import zlib

import numpy as np

from dvbase.data import TrialSet

from .base import check_video

KEYPOINTS_IMAGE_SIZE = 64


def noise_features(trial, dim: int) -> np.ndarray:
    """Standard normal stand-ins for a trial's frame features: the random-features control.

    Drawn from a generator seeded by the trial's id, so a trial gets the same vectors
    in every fit, whichever users train, and two trials get different ones.

    Parameters
    ----------
    trial : Trial
    dim : int
        The size of the features they stand in for.

    Returns
    -------
    ndarray, shape (len(trial), dim), float32
    """
    rng = np.random.default_rng(zlib.crc32(str(trial.trial_id).encode()))
    return rng.standard_normal((len(trial), int(dim)), dtype=np.float32)


class VisionInputs:
    """Mixin of :class:`~davincinet.predictors.DaVinciNetPredictor`: the vision inputs its variant reads.

    It reads the hyperparameters ``scene_input``, ``backbone``, ``image_size``,
    ``roi_size``, ``cache_dir``, ``progress`` and ``variant``, the ``wiring`` and
    ``needs_video`` properties, and :class:`~davincinet.base.TorchPredictor`'s frame features.
    """

    @property
    def _scene_key(self) -> str:
        from .vision.backbones import DEFAULT_IMAGE_SIZE

        if self.scene_input == "features":
            return self._feature_key
        if self.scene_input == "noise":
            from .vision.backbones import OUT_FEATURES

            return f"noise@{OUT_FEATURES[self.backbone]}"
        if self.scene_input == "keypoints":
            return f"frames@{self.image_size or KEYPOINTS_IMAGE_SIZE}"
        size = self.image_size or DEFAULT_IMAGE_SIZE[self.backbone]
        return f"frames@{size}"

    @property
    def _roi_key(self) -> str:
        return f"roi@{int(self.roi_size)}"

    def _with_vision(self, trials: TrialSet) -> TrialSet:
        """The trials with the scene and RoI inputs this variant reads (cached)."""
        enc = self.wiring.encoders
        if "scene" in enc and not all(self._scene_key in t.features for t in trials):
            from .vision import frame_stack

            if self.scene_input == "features":
                trials = self._frame_features(trials)
            elif self.scene_input == "noise":
                key, dim = self._scene_key, int(self._scene_key.split("@")[1])
                trials = trials.map(lambda t: t.replace(features={**t.features, key: noise_features(t, dim)}))
            else:
                trials = frame_stack(trials, image_size=int(self._scene_key.split("@")[1]),
                                     cache_dir=self.cache_dir, progress=self.progress)
        if "roi" in enc and not all(self._roi_key in t.features for t in trials):
            from .vision import roi_crops

            trials = roi_crops(trials, size=int(self.roi_size), cache_dir=self.cache_dir, progress=self.progress)
        return trials

    def _check_video(self, trials: TrialSet, what: str):
        if self.needs_video:
            check_video(trials, f"daVinciNet variant {self.variant!r}", what)
