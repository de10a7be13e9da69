"""The synthetic dataset's endoscope video: the scene of a simulated trial, rendered on demand.

:func:`~dvbase.data.synthetic.make_synthetic` simulates each trial's motion and fills
a :class:`Scene` (tool tips, grippers, target markers, stitches, needle, per 30 Hz
frame); :class:`RenderedVideoSource` draws its frames with OpenCV when they are read
(128x128 by default): tissue with an incision, finished stitches, the two instruments
(dark shafts, metal jaws opening with the gripper), the needle, and the coloured
markers of the arms' next targets. The camera is a pinhole (:func:`project`). The
scene geometry the simulator moves the arms in (the instruments' ports, the tissue
plane, the gripper angles) is defined here, with the drawing that depends on it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .jigsaws import SOURCE_RATE_HZ

_PORT = {1: np.array([-110.0, 90.0, 20.0]), 2: np.array([110.0, 90.0, 20.0])}
_OPEN, _CLOSED = 0.9, -0.3
_TISSUE_Z = 118.0


@dataclass
class Scene:
    """What the renderer needs per 30 Hz frame (all arrays have T rows).

    Attributes
    ----------
    tips : ndarray, shape (T, 2, 3)
        Tool tips, mm.
    grips : ndarray, shape (T, 2)
        Gripper angles, rad.
    cues : ndarray, shape (T, 2, 3)
        Marker positions, mm.
    cue_visible : ndarray, shape (T, 2)
        bool.
    stitches : ndarray, shape (T,)
        Finished throws.
    stitch_x : ndarray, shape (n_cycles,)
        x of each throw, mm.
    needle_arm : ndarray, shape (T,)
        0 = lying on the tissue, 1 or 2 = held by that arm.
    needle_home : ndarray, shape (3,)
        Where the needle lies before it is picked up.
    texture_seed : int
    """

    tips: np.ndarray          # (T, 2, 3) tool tips, mm
    grips: np.ndarray         # (T, 2) gripper angles, rad
    cues: np.ndarray          # (T, 2, 3) marker positions, mm
    cue_visible: np.ndarray   # (T, 2) bool
    stitches: np.ndarray      # (T,) finished throws
    stitch_x: np.ndarray      # (n_cycles,) x of each throw, mm
    needle_arm: np.ndarray    # (T,) 0 = lying on tissue, 1 or 2 = held by that arm
    needle_home: np.ndarray   # (3,) where it lies before it is picked up
    texture_seed: int


def project(points_mm: np.ndarray, image_size: int) -> np.ndarray:
    """Pinhole projection of camera-frame points in mm to pixels ``(u, v)``.

    The focal length equals the image width, the principal point is the centre.

    Parameters
    ----------
    points_mm : ndarray, shape (..., 3)
    image_size : int

    Returns
    -------
    ndarray, shape (..., 2)
    """
    p = np.asarray(points_mm, dtype=np.float64)
    f = c = float(image_size)
    c = c / 2.0
    return np.stack([c + f * p[..., 0] / p[..., 2], c + f * p[..., 1] / p[..., 2]], axis=-1)


class RenderedVideoSource:
    """Endoscope frames of a simulated trial, rendered on demand (RGB uint8).

    Parameters
    ----------
    scene : Scene
    image_size : int, default 128
    """

    fps = SOURCE_RATE_HZ

    def __init__(self, scene: Scene, image_size: int = 128):
        if image_size < 32:
            raise ValueError(f"image_size must be >= 32, got {image_size}")
        self.scene = scene
        self.image_size = int(image_size)
        self.n_frames = len(scene.tips)
        self.frame_size = (self.image_size, self.image_size)
        self._background = None
        self._fingerprint = None

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return f"RenderedVideoSource(n_frames={self.n_frames}, size={self.frame_size})"

    def _tissue(self) -> np.ndarray:
        import cv2

        if self._background is None:
            S = self.image_size
            rng = np.random.default_rng(self.scene.texture_seed)
            noise = cv2.GaussianBlur(rng.normal(0, 1, (S, S)).astype(np.float32), (0, 0), S / 24)
            noise = (noise - noise.mean()) / (noise.std() + 1e-6)
            base = np.array([205.0, 120.0, 125.0])
            img = base[None, None] + 14.0 * noise[..., None] * np.array([1.0, 0.8, 0.8])
            img = np.clip(img, 0, 255).astype(np.uint8)
            a, b = project(np.array([[-45.0, 0.0, _TISSUE_Z], [45.0, 0.0, _TISSUE_Z]]), S)
            cv2.line(img, tuple(int(x) for x in a), tuple(int(x) for x in b), (120, 30, 40),
                     max(1, S // 64), cv2.LINE_AA)
            self._background = img
        return self._background

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` as RGB uint8, shape (image_size, image_size, 3)."""
        import cv2

        i = int(index)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} outside [0, {self.n_frames})")
        sc, S = self.scene, self.image_size
        img = self._tissue().copy()
        lw = max(1, S // 64)
        for k in range(int(sc.stitches[i])):
            a, b = project(np.array([[sc.stitch_x[k], -6.0, _TISSUE_Z], [sc.stitch_x[k], 6.0, _TISSUE_Z]]), S)
            cv2.line(img, tuple(int(x) for x in a), tuple(int(x) for x in b), (40, 40, 160), lw, cv2.LINE_AA)
        colours = ((40, 220, 60), (40, 200, 235))
        for k in range(2):
            if sc.cue_visible[i, k]:
                u, v = project(sc.cues[i, k], S)
                cv2.circle(img, (int(u), int(v)), max(2, S // 40), colours[k], -1, cv2.LINE_AA)
        # needle: a short silver arc on the tissue or at the holding tip
        holder = int(sc.needle_arm[i])
        centre = sc.needle_home if holder == 0 else sc.tips[i, holder - 1] + [0.0, 3.0, 0.0]
        u, v = project(centre, S)
        r = max(2, int(S * 4.0 / centre[2]))
        cv2.ellipse(img, (int(u), int(v)), (r, r // 2 + 1), 0, 180, 360, (225, 225, 230), lw, cv2.LINE_AA)
        for k, a in enumerate((1, 2)):
            tip = sc.tips[i, k]
            port = _PORT[a]
            # the shaft enters from outside the view: clip the segment port->tip at z = 60 mm
            s = (60.0 - port[2]) / (tip[2] - port[2])
            entry = port + s * (tip - port)
            back = tip + 0.18 * (entry - tip)
            pu = project(np.stack([entry, back, tip]), S)
            w = max(2, int(S * 6.0 / tip[2]))
            cv2.line(img, tuple(int(x) for x in pu[0]), tuple(int(x) for x in pu[1]), (35, 35, 40), w,
                     cv2.LINE_AA)
            cv2.line(img, tuple(int(x) for x in pu[1]), tuple(int(x) for x in pu[2]), (90, 90, 95),
                     max(1, w // 2), cv2.LINE_AA)
            direction = pu[2] - pu[1]
            direction /= np.linalg.norm(direction) + 1e-9
            half = 0.25 + 0.5 * (sc.grips[i, k] - _CLOSED) / (_OPEN - _CLOSED)
            L = max(3, S // 22)
            for sgn in (-1, 1):
                c, s_ = np.cos(sgn * half), np.sin(sgn * half)
                d = np.array([c * direction[0] - s_ * direction[1], s_ * direction[0] + c * direction[1]])
                end = pu[2] + L * d
                cv2.line(img, tuple(int(x) for x in pu[2]), tuple(int(x) for x in end), (200, 200, 205),
                         lw, cv2.LINE_AA)
        return img

    def read_many(self, indices):
        """``(index, frame)`` for each distinct index, in ascending order."""
        for i in sorted(set(int(i) for i in indices)):
            yield i, self.read(i)

    def tooltips(self) -> np.ndarray:
        """Ground-truth tool-tip pixels per frame, shape (n_frames, 4) ``u1 v1 u2 v2``."""
        return project(self.scene.tips, self.image_size).reshape(self.n_frames, 4)

    def fingerprint(self) -> str:
        """SHA-256 of the scene arrays and the image size (what the frames depend on)."""
        if self._fingerprint is None:
            h = hashlib.sha256(f"rendered:{self.image_size}".encode())
            sc = self.scene
            for arr in (sc.tips, sc.grips, sc.cues, sc.cue_visible, sc.stitches, sc.stitch_x,
                        sc.needle_arm, sc.needle_home):
                h.update(np.ascontiguousarray(arr).tobytes())
            h.update(str(sc.texture_seed).encode())
            self._fingerprint = h.hexdigest()
        return self._fingerprint
