"""Per-row frame features and resized frame stacks, cached on disk.

:func:`frame_features` runs a backbone over the video frame of every trial row and
attaches the result as ``trial.features[feature_key(backbone, size)]`` (T, m);
:func:`frame_stack` attaches the resized frames themselves,
``trial.features[f"frames@{S}"]`` (T, 3, S, S) uint8, for a scene encoder trained
end to end. Both store one row per *video frame* in a :class:`~.cache.FrameStore`,
so a 10 Hz and a 30 Hz view of one video share the work, an interrupted run resumes,
and a cache hit opens no video.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from dvbase.data import TrialSet

from .backbones import BACKBONES, DEFAULT_IMAGE_SIZE, OUT_FEATURES, build_backbone, weights_identity
from .cache import FrameStore, resolve_cache_dir

RESIZE = "cv2.INTER_AREA, whole frame to a square"


def feature_key(backbone: str, image_size: int | None = None) -> str:
    """Name of a backbone's features in ``Trial.features``, e.g. ``"efficientnet-lite0@224"``.

    Parameters
    ----------
    backbone : str
        One of :data:`BACKBONES`.
    image_size : int, optional
        Input side; the backbone's default when None.
    """
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; choose one of {BACKBONES}")
    size = DEFAULT_IMAGE_SIZE[backbone] if image_size is None else int(image_size)
    return f"{backbone}@{size}"


def resize_frame(frame: np.ndarray, size: int) -> np.ndarray:
    """A frame resized to a square (the whole view, squashed).

    Parameters
    ----------
    frame : ndarray, shape (H, W, 3)
        uint8.
    size : int

    Returns
    -------
    ndarray, shape (size, size, 3)
        uint8.
    """
    import cv2

    return cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)


def _check_trials(trials, what: str) -> TrialSet:
    if not isinstance(trials, TrialSet):
        raise TypeError(f"{what}: trials must be a TrialSet, got {type(trials).__name__}")
    for t in trials:
        if t.video is None:
            raise ValueError(f"{what}: trial {t.trial_id} has no video (load it with video=True)")
        fi = t.frame_index
        if len(fi) and (fi[0] < 0 or fi[-1] >= t.video.n_frames):
            raise ValueError(f"{what}: trial {t.trial_id} field frame_index reaches frame {fi[-1]} "
                             f"but its video has {t.video.n_frames} frames")
    return trials


def _progress(total: int, desc: str, enabled: bool, unit: str = "frame"):
    """A progress report with tqdm's ``update`` / ``close``: a tqdm bar when stderr is a terminal,
    else (a log file, a pipe) :class:`_ProgressLines`, which writes no carriage returns."""
    from tqdm import tqdm

    if enabled and total and not _stderr_is_terminal():
        return _ProgressLines(total, desc, unit)
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled or total == 0, dynamic_ncols=True)


def _progress_iter(items: list, desc: str, enabled: bool, unit: str):
    """``items``, one :func:`_progress` step after each."""
    with _progress(len(items), desc, enabled, unit) as bar:
        for item in items:
            yield item
            bar.update(1)


def _stderr_is_terminal() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError, OSError):  # no stderr, or a closed one
        return False


class _ProgressLines:
    """Progress for a log: one line on stderr, flushed, at each tenth of ``total`` done (at most 10)."""

    def __init__(self, total: int, desc: str, unit: str):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.n, self._tenths, self._t0 = 0, 0, time.perf_counter()

    def update(self, k: int = 1) -> None:
        self.n += int(k)
        tenths = min(10, 10 * self.n // self.total)
        if tenths > self._tenths:
            self._tenths = tenths
            took = time.perf_counter() - self._t0
            eta = f", ETA {took / self.n * (self.total - self.n):.0f} s" if self.n < self.total else ""
            sys.stderr.write(f"{self.desc}: {self.n}/{self.total} {self.unit}s, {took:.1f} s{eta}\n")
            sys.stderr.flush()

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _fill(trials: TrialSet, stores: list[FrameStore], compute, batch_size: int, desc: str,
          progress: bool) -> None:
    """Compute the rows not stored yet for every trial, in batches of decoded frames.

    ``compute(frames)`` maps a list of (H, W, 3) uint8 RGB frames to an array of rows.
    """
    todo = [(t, s, s.missing(t.frame_index)) for t, s in zip(trials, stores)]
    todo = [x for x in todo if len(x[2])]
    with _progress(sum(len(m) for _, _, m in todo), desc, progress) as bar:
        for trial, store, _ in todo:
            with store.writer() as write:
                missing = store.missing(trial.frame_index)  # another process may have filled some
                idx, frames = [], []
                for i, frame in trial.video.read_many(missing):
                    idx.append(i)
                    frames.append(frame)
                    if len(idx) == batch_size:
                        write(idx, compute(frames))
                        bar.update(len(idx))
                        idx, frames = [], []
                if idx:
                    write(idx, compute(frames))
                    bar.update(len(idx))


def frame_features(trials: TrialSet, backbone: str, *, image_size: int | None = None, cache_dir=None,
                   batch_size: int = 32, device: str = "cpu", progress: bool = True,
                   weights=None) -> TrialSet:
    """Backbone features of the video frame of every row, cached on disk.

    Parameters
    ----------
    trials : TrialSet
        Trials with video; row t uses frame ``trial.frame_index[t]``.
    backbone : {"small-cnn", "efficientnet-lite0", "vgg16"}
    image_size : int, optional
        Side S the whole frame is resized to (``cv2.INTER_AREA``); the backbone's default.
    cache_dir : str or Path, optional
        Default ``$DVBENCH_CACHE`` or ``~/.cache/dvbench``.
    batch_size : int, default 32
    device : str, default "cpu"
    progress : bool, default True
        A tqdm bar over the frames still to extract (one line per tenth of them when
        stderr is no terminal).
    weights : str or Path, optional
        State dict for the backbone (required for ``vgg16``; see :func:`build_backbone`).

    Returns
    -------
    TrialSet
        The same trials with ``features[feature_key(backbone, S)]`` of shape
        (T, out_features) float32, memory-mapped read-only from the cache (a view when
        the rows' frames are evenly spaced, as after resampling).

    Notes
    -----
    The cache entry of a video is keyed by the video's fingerprint, the backbone, the
    SHA-256 of its weights and S; rows are flushed batch by batch, so an interrupted
    extraction continues where it stopped, and a request whose frames are all stored
    decodes no video and runs no network. ``small-cnn`` without ``weights`` is drawn
    from torch's global RNG, so seed it first for a stable cache entry.
    """
    import torch

    key = feature_key(backbone, image_size)
    size = int(key.rsplit("@", 1)[1])
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    trials = _check_trials(trials, "frame_features")
    root = resolve_cache_dir(cache_dir)

    # random small-cnn weights are identified by their state dict, so build it now
    model = None
    if backbone == "small-cnn" and weights is None:
        model = build_backbone(backbone, image_size=size)
    elif backbone == "vgg16" and weights is None:
        build_backbone(backbone, image_size=size)  # raises: vgg16 needs weights=PATH
    wid = weights_identity(backbone, weights=weights, model=model)
    stores = [FrameStore(root, "features", {"video": t.video.fingerprint(), "backbone": backbone,
                                            "weights": wid, "image_size": size, "resize": RESIZE},
                         t.video.n_frames, (OUT_FEATURES[backbone],), np.float32) for t in trials]

    if any(len(s.missing(t.frame_index)) for t, s in zip(trials, stores)):
        if model is None:
            model = build_backbone(backbone, weights=weights, image_size=size)
        # channels-last convolutions are several times faster on CPU (oneDNN)
        model = model.to(device).eval().to(memory_format=torch.channels_last)

        def compute(frames):
            x = np.stack([resize_frame(f, size) for f in frames])
            x = torch.from_numpy(x).to(device).permute(0, 3, 1, 2).float().div_(255.0)
            with torch.inference_mode():
                return model(x.contiguous(memory_format=torch.channels_last)).float().cpu().numpy()

        _fill(trials, stores, compute, int(batch_size), f"features {key}", progress)
    return _attach_all(trials, key, stores)


def _attach_all(trials: TrialSet, key: str, stores: list[FrameStore]) -> TrialSet:
    """The trials with ``features[key]`` read from their stores (one per trial, in order)."""
    by_id = {t.trial_id: s for t, s in zip(trials, stores)}
    return trials.map(lambda t: t.replace(features={**t.features, key: by_id[t.trial_id].rows(t.frame_index)}))


def frame_stack(trials: TrialSet, *, image_size: int = 64, cache_dir=None, progress: bool = True,
                batch_size: int = 64) -> TrialSet:
    """The resized video frame of every row, cached on disk.

    Parameters
    ----------
    trials : TrialSet
        Trials with video.
    image_size : int, default 64
        Side S (the whole frame, ``cv2.INTER_AREA``).
    cache_dir : str or Path, optional
    progress : bool, default True
        As for :func:`frame_features`.
    batch_size : int, default 64
        Frames written to the cache at a time.

    Returns
    -------
    TrialSet
        The same trials with ``features[f"frames@{S}"]`` of shape (T, 3, S, S) uint8 RGB.
    """
    size = int(image_size)
    if size < 8:
        raise ValueError(f"image_size must be >= 8, got {image_size}")
    trials = _check_trials(trials, "frame_stack")
    root = resolve_cache_dir(cache_dir)
    stores = [FrameStore(root, "frames", {"video": t.video.fingerprint(), "image_size": size,
                                          "resize": RESIZE}, t.video.n_frames, (3, size, size), np.uint8)
              for t in trials]

    def compute(frames):
        return np.stack([resize_frame(f, size) for f in frames]).transpose(0, 3, 1, 2)

    key = f"frames@{size}"
    _fill(trials, stores, compute, int(batch_size), f"frames {key}", progress)
    return _attach_all(trials, key, stores)
