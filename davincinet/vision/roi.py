"""RoI crops around each tracked end-effector, cached per trial."""

from __future__ import annotations

import numpy as np

from dvbase.data import TrialSet

from .cache import array_sha256, load_or_build, resolve_cache_dir
from .features import _check_trials, _progress_iter
from .tracker import TRACKER_VERSION, InstrumentTracker


def crop_around(frame: np.ndarray, centres: np.ndarray, side: int, size: int) -> np.ndarray:
    """Square crops of ``side`` pixels centred on each point, resized to ``size``.

    Parameters
    ----------
    frame : ndarray, shape (H, W, 3) uint8
    centres : ndarray, shape (k, 2)
        (u, v) pixel centres; parts of a crop outside the frame are black.
    side : int
        Crop side in frame pixels.
    size : int
        Output side.

    Returns
    -------
    ndarray, shape (k, 3, size, size) uint8
    """
    import cv2

    pad = side // 2 + 1
    padded = cv2.copyMakeBorder(frame, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=(0, 0, 0))
    H, W = frame.shape[:2]
    out = np.empty((len(centres), 3, size, size), dtype=np.uint8)
    for k, (u, v) in enumerate(np.asarray(centres, dtype=np.float64)):
        # clamp: a centre far outside the frame still gives a (mostly black) crop
        x0 = int(round(np.clip(u, -pad, W + pad))) - side // 2 + pad
        y0 = int(round(np.clip(v, -pad, H + pad))) - side // 2 + pad
        x0 = int(np.clip(x0, 0, padded.shape[1] - side))
        y0 = int(np.clip(y0, 0, padded.shape[0] - side))
        crop = padded[y0:y0 + side, x0:x0 + side]
        interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
        out[k] = cv2.resize(crop, (size, size), interpolation=interp).transpose(2, 0, 1)
    return out


def roi_crops(trials: TrialSet, *, size: int = 32, tracker: InstrumentTracker | None = None,
              crop_fraction: float = 0.25, cache_dir=None, progress: bool = True) -> TrialSet:
    """A crop around each tracked end-effector per row, cached per trial.

    Parameters
    ----------
    trials : TrialSet
        Trials with video.
    size : int, default 32
        Side of the stored crops.
    tracker : InstrumentTracker, optional
        Default ``InstrumentTracker()`` (unseeded). A tracker with
        ``use_kinematics=True`` must be fit (on training trials) first.
    crop_fraction : float, default 0.25
        Crop side as a fraction of the frame's shorter side (120 px of a 640x480
        JIGSAWS frame, 32 px of a 128 px synthetic one), so a crop covers the same
        part of the view at any resolution.
    cache_dir : str or Path, optional
        Default ``$DVBENCH_CACHE`` or ``~/.cache/dvbench``.
    progress : bool, default True
        A tqdm bar over the trials (one line per tenth of them when stderr is no terminal).

    Returns
    -------
    TrialSet
        The same trials with ``features[f"roi@{size}"]`` of shape (T, 2, 3, size, size)
        uint8 RGB, arm order as the targets, memory-mapped from the cache.

    Notes
    -----
    The tracker is causal, so the crop of row t depends on the frames of rows 0..t
    (and, with kinematic seeding, their targets). An entry is keyed by the video
    fingerprint, the rows' frame indices, the tracker's hyperparameters, version and cameras,
    the targets when seeded, ``size`` and ``crop_fraction``; it is written when its trial
    is done, so an interrupted run resumes at the first trial not done.
    """
    size = int(size)
    if size < 4:
        raise ValueError(f"roi_crops: size must be >= 4, got {size}")
    if not 0 < float(crop_fraction) <= 1:
        raise ValueError(f"roi_crops: crop_fraction must be in (0, 1], got {crop_fraction}")
    tracker = InstrumentTracker() if tracker is None else tracker
    if not isinstance(tracker, InstrumentTracker):
        raise TypeError(f"roi_crops: tracker must be an InstrumentTracker, got {type(tracker).__name__}")
    trials = _check_trials(trials, "roi_crops")
    root = resolve_cache_dir(cache_dir)
    cams = None
    if tracker.use_kinematics:
        if not hasattr(tracker, "cameras_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("roi_crops: the tracker uses kinematics; fit it on training trials first")
        cams = array_sha256(*[c.P_ for c in tracker.cameras_])
    key = f"roi@{size}"
    out = {}
    for trial in _progress_iter(list(trials), f"RoI crops {key}", progress, "trial"):
        parts = {"video": trial.video.fingerprint(), "frames": array_sha256(trial.frame_index),
                 "tracker": repr(sorted(tracker.get_params().items())), "tracker_version": TRACKER_VERSION,
                 "cameras": cams,
                 "targets": array_sha256(trial.targets) if cams else None,
                 "size": size, "crop_fraction": float(crop_fraction)}

        def build(trial=trial):
            H, W = trial.video.frame_size
            side = max(2, int(round(float(crop_fraction) * min(H, W))))
            crops = np.empty((len(trial), 2, 3, size, size), dtype=np.uint8)
            tips = np.empty((len(trial), 2, 2), dtype=np.float32)
            for t, frame, tip, _, _ in tracker.stream(trial):  # one decoding pass
                crops[t] = crop_around(frame, tip, side, size)
                tips[t] = tip
            return {"crops": crops, "tips": tips}

        out[trial.trial_id] = load_or_build(root, "roi", parts, build)["crops"]
    return trials.map(lambda t: t.replace(features={**t.features, key: out[t.trial_id]}))
