"""A silhouette-based instrument tracker for the RoI crops (OpenCV).

Per frame, in order (``track`` never reads a frame after the current row):

1. **Silhouette.** The frame is resized to ``work_width`` pixels wide. Instrument
   shafts are *dark*: HSV value below ``dark_ratio`` times the frame's 90th
   percentile of value. Jaws and wrists are *metal*: greyer than the scene (saturation
   ``metal_change`` below the frame's median), or grey and darker than this pixel has
   been (metal over a white phantom), and within ``metal_reach`` of a shaft along the
   silhouette. A causal background model, the running maximum of value that forgets
   ``background_decay`` per second, removes what has stayed dark since ``warmup_s``
   (the dark rim and corners of an endoscope view, dark objects around the scene).
2. **Contours.** Connected components above ``min_area`` (a fraction of the frame)
   that contain shaft pixels are instruments or touching pairs. A pair is split: two
   shafts at an angle by two RANSAC lines (each pixel goes to the nearer), two shafts
   meeting tip to tip along one line at the narrowest point between them. Along the
   main axis of each instrument (PCA; the shafts are straight) the *tip* is the end
   farther inside the image, the *entry* the other; the end-effector point is
   ``tip_inset`` back from the tip along the shaft (the jaws reach beyond it). A tip
   whose surroundings are dark (``surround_ratio``) is dropped: instruments work over
   the lit scene.
3. **Arms.** Arm 1 (left) takes an instrument entering from the left half, arm 2 from
   the right; among several, the one nearest the arm's prediction.
4. **Smoothing.** A causal alpha-beta filter per arm (position and velocity) with a
   gate: a detection farther than ``gate`` (fraction of the frame diagonal, widening
   while the arm is lost) from the prediction is ignored and the filter coasts.

With ``use_kinematics=True``, :meth:`InstrumentTracker.fit` fits a
:class:`~.camera.CameraModel` per arm to the unseeded detections of the training
trials (tool-tip positions in mm against detected pixels), and tracking then moves
each arm's prediction with its projected kinematic tool tip (dead reckoning corrected
by the detections) and starts it there. On the synthetic task the cameras fit to a
pixel; on JIGSAWS the kinematics do not register to the video by one camera (see
docs/vision.md), so the default tracker is unseeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.exceptions import NotFittedError

from ._silhouettes import Candidate, assign, grow_within, quantile_u8, silhouettes
from .camera import CameraModel

TRACKER_VERSION = 2
"""Bumped whenever the tracker's output changes for the same hyperparameters, so cached
RoI crops made by an older tracker are not reused."""


@dataclass
class TrackResult:
    """What :meth:`InstrumentTracker.track_detail` returns.

    Attributes
    ----------
    tips : ndarray, shape (T, 2, 2)
        Smoothed (u, v) per row and arm (what :meth:`~InstrumentTracker.track` returns).
    detections : ndarray, shape (T, 2, 2)
        The detection accepted for each arm, NaN where none.
    seeds : ndarray, shape (T, 2, 2) or None
        Projected kinematic tool tips (with ``use_kinematics``).
    """

    tips: np.ndarray
    detections: np.ndarray
    seeds: np.ndarray | None = None


class _Background:
    """Causal background brightness: a running maximum of value that forgets slowly.

    Each frame lowers the previous maximum by ``decay`` (so a change of view or of
    exposure is forgotten) and raises it to the frame's value. ``n`` counts the frames
    seen; until ``warmup`` of them the model is not used.
    """

    def __init__(self, warmup: int = 0, decay: float = 0.0):
        self.v = None
        self.n = 0
        self.warmup, self.decay = warmup, decay

    def update(self, v: np.ndarray) -> None:
        if self.v is None:
            self.v = v.copy()
        else:
            self.v -= self.decay
            np.maximum(self.v, v, out=self.v)
        self.n += 1


class InstrumentTracker(BaseEstimator):
    """Causal tracker of the two end-effector tips in endoscope video.

    Parameters
    ----------
    work_width : int, default 160
        Frames are resized to this width before segmentation (small ones enlarged,
        so thin jaws survive the morphology).
    dark_ratio : float, default 0.35
        A pixel is dark (shaft) when its HSV value is below this times the frame's
        90th percentile of value.
    metal_saturation : float, default 0.18
        Saturation below which a pixel that got darker may be metal over a white scene.
    metal_change : float, default 0.15
        How much less saturated than the frame's median, or darker than the
        background, a metal pixel must be.
    metal_reach : float, default 0.2
        Metal counts up to this far from a shaft, along the silhouette (fraction of
        the frame width): wrist and jaws, not a patch of background that touches it.
    surround_ratio : float, default 0.6
        A tip is kept only where the median value around it, off the silhouette, is
        at least this times the frame's 90th percentile (instruments work over the lit
        scene, not in the dark rim of the view).
    shaft_width : float, default 0.05
        Typical shaft width as a fraction of the frame width (the band of the lines
        that split two touching instruments).
    tip_inset : float, default 0.035
        The end-effector point lies this far (fraction of the frame width) back from
        the far end of the silhouette along the shaft (the jaws reach beyond it).
    min_area : float, default 0.003
        Smallest instrument silhouette, as a fraction of the frame area.
    warmup_s : float, default 2.0
        Seconds of video before the background model removes always-dark pixels.
    background_decay : float, default 0.03
        How fast (value units per second) the background forgets brightness, so it
        recovers from a change of view or exposure; an instrument at rest fades into
        it after about 10 s.
    alpha, beta : float, default 0.7, 0.2
        Alpha-beta filter gains for position and velocity.
    gate : float, default 0.12
        Largest accepted jump from the prediction, fraction of the frame diagonal;
        it widens by that much per frame the arm goes undetected.
    use_kinematics : bool, default False
        Seed the tracker with the kinematic tool tips (``trial.targets``) projected
        through per-arm cameras fitted by :meth:`fit`.
    random_state : int, default 0
        Seed of the camera fit's RANSAC.

    Attributes
    ----------
    cameras_ : list of CameraModel
        Per arm, after :meth:`fit` with ``use_kinematics=True``.
    """

    def __init__(self, work_width: int = 160, dark_ratio: float = 0.35, metal_saturation: float = 0.18,
                 metal_change: float = 0.15, metal_reach: float = 0.2, surround_ratio: float = 0.6,
                 shaft_width: float = 0.05, tip_inset: float = 0.035, min_area: float = 0.003,
                 warmup_s: float = 2.0, background_decay: float = 0.03, alpha: float = 0.7,
                 beta: float = 0.2, gate: float = 0.12, use_kinematics: bool = False, random_state: int = 0):
        self.work_width = work_width
        self.dark_ratio = dark_ratio
        self.metal_saturation = metal_saturation
        self.metal_change = metal_change
        self.metal_reach = metal_reach
        self.surround_ratio = surround_ratio
        self.shaft_width = shaft_width
        self.tip_inset = tip_inset
        self.min_area = min_area
        self.warmup_s = warmup_s
        self.background_decay = background_decay
        self.alpha = alpha
        self.beta = beta
        self.gate = gate
        self.use_kinematics = use_kinematics
        self.random_state = random_state

    # ------------------------------------------------------------------ checks
    def _validate(self):
        for name, lo, hi in (("dark_ratio", 0, 1), ("metal_saturation", 0, 1), ("metal_change", 0, 1),
                             ("metal_reach", 0, 1), ("surround_ratio", 0, 1), ("shaft_width", 0, 1),
                             ("min_area", 0, 1), ("alpha", 0, 1), ("beta", 0, 1), ("gate", 0, 10)):
            val = getattr(self, name)
            if not (lo < float(val) <= hi):
                raise ValueError(f"InstrumentTracker: {name} must be in ({lo}, {hi}], got {val}")
        if int(self.work_width) < 32:
            raise ValueError(f"InstrumentTracker: work_width must be >= 32, got {self.work_width}")
        if not 0 <= float(self.tip_inset) < 0.5:
            raise ValueError(f"InstrumentTracker: tip_inset must be in [0, 0.5), got {self.tip_inset}")
        if float(self.background_decay) < 0:
            raise ValueError(f"InstrumentTracker: background_decay must be >= 0, got {self.background_decay}")
        if float(self.warmup_s) < 0:
            raise ValueError(f"InstrumentTracker: warmup_s must be >= 0, got {self.warmup_s}")

    def _check_trial(self, trial):
        if trial.video is None:
            raise ValueError(f"InstrumentTracker: trial {trial.trial_id} has no video")
        fi = trial.frame_index
        if len(fi) and fi[-1] >= trial.video.n_frames:
            raise ValueError(f"InstrumentTracker: trial {trial.trial_id} field frame_index reaches frame "
                             f"{fi[-1]} but its video has {trial.video.n_frames} frames")
        if self.use_kinematics and trial.targets.shape[1] != 6:
            raise ValueError(f"InstrumentTracker: kinematic seeding needs 6 targets (x1 y1 z1 x2 y2 z2); "
                             f"trial {trial.trial_id} has {trial.targets.shape[1]}")

    # ---------------------------------------------------------------- fitting
    def fit(self, train, valid=None):
        """Fit the per-arm cameras for kinematic seeding (a no-op without ``use_kinematics``).

        Parameters
        ----------
        train : TrialSet
            Training trials with video; their unseeded detections are matched with
            their tool-tip targets (mm).
        valid : ignored

        Returns
        -------
        self
        """
        self._validate()
        if not self.use_kinematics:
            return self
        unseeded = clone(self).set_params(use_kinematics=False)
        pairs = []
        for trial in train:
            self._check_trial(trial)
            pairs.append(camera_pairs(trial, unseeded.track_detail(trial).detections))
        self.cameras_ = fit_cameras(pairs, random_state=self.random_state)
        return self

    # ---------------------------------------------------------------- tracking
    def track(self, trial) -> np.ndarray:
        """End-effector pixels per row, shape (T, 2, 2): ``[t, arm] = (u, v)``.

        Arm order as the targets (0 = arm 1 = left). Causal: row t uses the frames
        of rows 0..t only (and, with ``use_kinematics``, the targets of rows 0..t).
        """
        return self.track_detail(trial).tips

    def track_detail(self, trial) -> TrackResult:
        """:meth:`track` plus the accepted detections and kinematic seeds (for overlays, fitting)."""
        T = len(trial)
        tips, dets = np.zeros((T, 2, 2)), np.full((T, 2, 2), np.nan)
        seeds = np.full((T, 2, 2), np.nan) if self.use_kinematics else None
        for t, _, tip, det, seed in self.stream(trial):
            tips[t], dets[t] = tip, det
            if seeds is not None:
                seeds[t] = seed
        return TrackResult(tips=tips, detections=dets, seeds=seeds)

    def stream(self, trial):
        """Track row by row: yields ``(t, frame, tips, detections, seeds)`` for each row.

        ``frame`` is the row's video frame (H, W, 3) uint8 RGB, ``tips`` the smoothed
        (2, 2) estimate, ``detections`` the accepted detections (2, 2) (NaN where
        none) and ``seeds`` the projected kinematic tips (2, 2) (NaN without
        ``use_kinematics``). One decoding pass, so a caller can crop the frame it is given.
        """
        self._check_trial(trial)
        live = self.online(trial.video.frame_size, rate_hz=getattr(trial, "rate_hz", 10.0))
        targets = trial.targets
        for t, (_, frame) in enumerate(trial.video.read_many(trial.frame_index)):
            tip = live.step(frame, targets[t] if self.use_kinematics else None)
            yield t, frame, tip, live.detections, live.seeds

    def online(self, frame_size, rate_hz: float = 10.0) -> "OnlineTracker":
        """A tracker fed one frame at a time (for streaming inference).

        Parameters
        ----------
        frame_size : (int, int)
            ``(height, width)`` of the frames.
        rate_hz : float, default 10.0
            Rate of the frames it will be given (sets the background warm-up).

        Returns
        -------
        OnlineTracker
            ``step(frame, targets=None) -> (2, 2)`` tips; the same numbers as
            :meth:`track` on the same frames.
        """
        self._validate()
        if self.use_kinematics and not hasattr(self, "cameras_"):
            raise NotFittedError("InstrumentTracker(use_kinematics=True) must be fit on training "
                                 "trials before track (it fits the cameras that project the kinematics)")
        return OnlineTracker(self, tuple(int(x) for x in frame_size), float(rate_hz))

    # ------------------------------------------------------------- one frame
    def _masks(self, frame: np.ndarray, bg: _Background):
        """Dark-shaft and metal masks (bool) of a work-resolution frame; updates ``bg``."""
        import cv2

        hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
        s = hsv[..., 1].astype(np.float32) * (1.0 / 255.0)
        v = hsv[..., 2].astype(np.float32) * (1.0 / 255.0)
        ref = quantile_u8(hsv[..., 2], 0.9) / 255.0
        dark = v < self.dark_ratio * ref
        if bg.v is not None and bg.n >= bg.warmup:  # drop what has been dark in every frame so far
            dark &= bg.v >= self.dark_ratio * ref + 0.1
        # metal is greyer than the scene (jaws over coloured tissue, thin antialiased parts
        # too), or grey and darker than this pixel has been (metal over a white phantom)
        metal = quantile_u8(hsv[..., 1], 0.5) / 255.0 - s > self.metal_change
        if bg.v is not None:
            metal |= (s < self.metal_saturation) & (bg.v - v > self.metal_change)
        metal &= ~dark
        bg.update(v)
        return dark, metal, v, ref

    def _candidates(self, frame, bg) -> list[Candidate]:
        import cv2

        dark, metal, v, ref = self._masks(frame, bg)
        k3 = np.ones((3, 3), np.uint8)
        # opening drops dark thread and speckle (metal is kept: thin jaws would not survive
        # it, and metal counts only where it joins a shaft); closing joins shaft and jaws
        dark = cv2.morphologyEx(dark.astype(np.uint8), cv2.MORPH_OPEN, k3)
        mask = cv2.morphologyEx(dark | metal.astype(np.uint8), cv2.MORPH_CLOSE, k3)
        h, w = mask.shape
        # metal counts within metal_reach of a shaft along the silhouette (geodesic), so a
        # changed patch of background that touches a shaft does not stretch it
        mask = grow_within(dark, mask, max(1, int(round(self.metal_reach * w))))
        dark = dark.astype(bool)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        min_px = self.min_area * h * w
        out = []
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] < min_px:
                continue
            inside = labels == k
            if np.count_nonzero(inside & dark) < 0.25 * min_px:  # metal alone is no instrument
                continue
            ys, xs = np.nonzero(inside)
            pts = np.stack([xs, ys], axis=1).astype(np.float64)
            out.extend(silhouettes(pts, (w, h), min_px, band=max(1.5, self.shaft_width * w / 2)))
        # a tip works over the lit scene: drop ends whose surroundings are dark (the rim
        # and corners of the view, dark objects around it)
        r = max(2, int(round(self.shaft_width * w)))
        keep = []
        for c in out:
            x, y = int(round(c.tip[0])), int(round(c.tip[1]))
            box = (slice(max(0, y - r), y + r + 1), slice(max(0, x - r), x + r + 1))
            around = v[box][mask[box] == 0]
            if around.size and np.median(around) >= self.surround_ratio * ref:
                keep.append(c)
        return keep


class OnlineTracker:
    """The per-trial state of :class:`InstrumentTracker`: background model and filters.

    Made by :meth:`InstrumentTracker.online`. After each :meth:`step`,
    ``detections`` (2, 2) holds the detections it accepted (NaN where none) and
    ``seeds`` (2, 2) the projected kinematic tips (NaN without kinematics).

    Parameters
    ----------
    tracker : InstrumentTracker
        Fitted when it seeds from kinematics.
    frame_size : (int, int)
        ``(height, width)`` of the video.
    rate_hz : float
        Rate of the rows (the tracking filters' step).
    """

    def __init__(self, tracker: InstrumentTracker, frame_size: tuple, rate_hz: float):
        self.tracker = tracker
        H, W = frame_size
        self.frame_size = (H, W)
        self.scale = float(tracker.work_width) / W  # small frames are enlarged: thin jaws survive
        self.work_size = (max(1, int(round(W * self.scale))), max(1, int(round(H * self.scale))))
        self.bg = _Background(warmup=int(round(float(tracker.warmup_s) * rate_hz)),
                              decay=float(tracker.background_decay) / rate_hz)
        diag = float(np.hypot(W, H))
        self.filters = [_AlphaBeta(tracker.alpha, tracker.beta, tracker.gate * diag) for _ in range(2)]
        self.default = np.array([[0.3 * W, 0.5 * H], [0.7 * W, 0.5 * H]])
        self.detections = np.full((2, 2), np.nan)
        self.seeds = np.full((2, 2), np.nan)
        self._last_seeds = None

    def step(self, frame: np.ndarray, targets: np.ndarray | None = None) -> np.ndarray:
        """Track one frame; returns the tips (2, 2) ``[arm] = (u, v)``.

        Parameters
        ----------
        frame : ndarray, shape (H, W, 3) uint8 RGB
        targets : ndarray, shape (6,), optional
            This tick's tool tips (mm), used with ``use_kinematics``.
        """
        import cv2

        tr, (H, W) = self.tracker, self.frame_size
        if frame.shape[:2] != (H, W):
            raise ValueError(f"OnlineTracker: frame of shape {frame.shape[:2]}, expected {(H, W)}")
        interp = cv2.INTER_AREA if self.scale < 1 else cv2.INTER_LINEAR
        cands = tr._candidates(cv2.resize(frame, self.work_size, interpolation=interp), self.bg)
        for c in cands:  # back to full-frame pixels, and from the jaw ends to the end-effector
            c.tip, c.entry = c.tip / self.scale, c.entry / self.scale
            d = c.tip - c.entry
            c.tip = c.tip - tr.tip_inset * W * d / max(np.hypot(*d), 1e-9)
        seeds = None
        if tr.use_kinematics:
            if targets is None:
                raise ValueError("OnlineTracker: use_kinematics needs this tick's targets (6,)")
            tg = np.asarray(targets, dtype=np.float64).reshape(2, 3)
            seeds = np.stack([tr.cameras_[a].project(tg[a]) for a in range(2)]) * W
        preds = []
        for a, f in enumerate(self.filters):
            seed = None if seeds is None or not np.isfinite(seeds[a]).all() else seeds[a]
            motion = None
            if seed is not None and self._last_seeds is not None and np.isfinite(self._last_seeds[a]).all():
                motion = seed - self._last_seeds[a]  # dead reckoning from the kinematics
            preds.append(f.predict(motion, seed))
        self._last_seeds = seeds
        assigned = assign(cands, preds, W)
        self.detections = np.full((2, 2), np.nan)
        tips = np.empty((2, 2))
        for a in range(2):
            meas = assigned[a]
            if self.filters[a].update(None if meas is None else meas.tip):
                self.detections[a] = meas.tip
            x = self.filters[a].x
            tips[a] = x if x is not None else self.default[a]
        self.seeds = np.full((2, 2), np.nan) if seeds is None else seeds
        return tips


def camera_pairs(trial, detections: np.ndarray) -> list:
    """Per arm, the (targets (n, 3) mm, detections (n, 2) in frame widths) rows where both exist.

    Parameters
    ----------
    trial : Trial
        With video.
    detections : ndarray, shape (T, 2, 2)
        Accepted detections per row and arm (NaN where none), pixels.
    """
    W = trial.video.frame_size[1]
    tg = trial.targets.reshape(-1, 2, 3)
    out = []
    for a in range(2):
        ok = np.isfinite(detections[:, a]).all(axis=1) & np.isfinite(tg[:, a]).all(axis=1)
        out.append((tg[ok, a], detections[ok, a] / W))
    return out


def fit_cameras(pairs: list, random_state: int = 0) -> list:
    """One :class:`CameraModel` per arm from :func:`camera_pairs` of several trials.

    Pixels are in frame widths, so videos of different resolutions (JIGSAWS G001-G005
    are 320x240) share the cameras; inliers are within 3 % of the frame width.

    Parameters
    ----------
    pairs : list
        :func:`camera_pairs` of each trial.
    random_state : int, default 0
        RANSAC seed.
    """
    cams = []
    for a in range(2):
        P = np.concatenate([p[a][0] for p in pairs])
        U = np.concatenate([p[a][1] for p in pairs])
        if len(P) < 12:
            raise ValueError(f"InstrumentTracker.fit: only {len(P)} detections of arm {a + 1} in the "
                             "training trials; cannot fit a camera")
        cams.append(CameraModel(random_state=random_state).fit(P, U, inlier_px=0.03))
    return cams


class _AlphaBeta:
    """Causal alpha-beta filter of one tip (pixels) with a gate that widens while lost.

    ``predict(motion, seed)`` moves the estimate by ``motion`` (the projected kinematic
    tip's step, when seeded) or by the filter's velocity; before the first detection
    the prediction is the seed. ``update(meas)`` blends in a detection that falls
    inside the gate and returns whether it did.
    """

    def __init__(self, alpha: float, beta: float, gate: float):
        self.alpha, self.beta, self.gate = alpha, beta, gate
        self.x = None             # position (2,)
        self.v = np.zeros(2)      # velocity per row
        self.missed = 0
        self._pred = None

    def predict(self, motion=None, seed=None):
        if self.x is None:
            self._pred = None if seed is None else np.asarray(seed, dtype=float)
        else:
            self._pred = self.x + (motion if motion is not None else self.v)
        return self._pred

    def update(self, meas) -> bool:
        pred = self._pred
        if meas is not None and (pred is None or np.hypot(*(meas - pred)) <= self.gate * (1 + self.missed)):
            if pred is None or self.x is None or self.missed >= 3:  # (re)acquired: start from the detection
                self.x, self.v = np.asarray(meas, dtype=float), np.zeros(2)
            else:
                r = meas - pred
                self.x = pred + self.alpha * r
                self.v = self.v + self.beta * r
                speed = np.hypot(*self.v)
                if speed > 0.5 * self.gate:  # a jump is no velocity: keep the prediction sane
                    self.v *= 0.5 * self.gate / speed
            self.missed = 0
            return True
        if pred is not None:
            self.x = pred
            self.v = 0.5 * self.v  # coasting: let the velocity die out
        self.missed += 1
        return False
