"""The silhouette geometry of :mod:`~davincinet.vision.tracker`: instrument candidates in a frame.

Region growing inside a mask, pairs of touching shafts split (two RANSAC lines, or tip to
tip along one), each instrument's tip and entry along its main axis, and the assignment
of candidates to the two arms. Pure functions of one frame's pixels; the tracker calls
them in its per-frame pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Candidate:
    """One instrument silhouette found in a frame (pixel coordinates of the full frame).

    Attributes
    ----------
    tip : ndarray, shape (2,)
        ``u, v``.
    entry : ndarray, shape (2,)
        The end where the shaft comes in.
    area : float
        Pixels, in the work resolution.
    """

    tip: np.ndarray      # (2,) u, v
    entry: np.ndarray    # (2,) the end where the shaft comes in
    area: float          # pixels, in the work resolution


def grow_within(seed: np.ndarray, mask: np.ndarray, steps: int) -> np.ndarray:
    """Pixels of ``mask`` within ``steps`` 8-connected steps of ``seed`` inside it (uint8)."""
    import cv2

    k3 = np.ones((3, 3), np.uint8)
    grown = seed & mask
    for _ in range(steps):
        nxt = cv2.dilate(grown, k3) & mask
        if np.array_equal(nxt, grown):
            break
        grown = nxt
    return grown


def quantile_u8(x: np.ndarray, q: float) -> float:
    """The q-quantile of a uint8 image, from its histogram."""
    c = np.cumsum(np.bincount(x.ravel(), minlength=256))
    return float(np.searchsorted(c, q * c[-1]))


def ransac_line(pts: np.ndarray, band: float, rng: np.random.Generator, n_iter: int = 64):
    """The line (point, unit direction) through most of ``pts`` (N, 2) within ``band`` px."""
    i, j = rng.integers(0, len(pts), (2, n_iter))
    d = pts[j] - pts[i]
    norm = np.hypot(d[:, 0], d[:, 1])
    ok = norm >= 2 * band  # too short a pair defines no direction
    if not ok.any():
        return None
    i, d = i[ok], d[ok] / norm[ok, None]
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)  # (k, 2)
    dist = np.abs(pts @ normal.T - np.sum(pts[i] * normal, axis=1))  # (N, k)
    best = int(np.argmax(np.count_nonzero(dist < band, axis=0)))
    return pts[i[best]], d[best]


def split_lines(pts: np.ndarray, band: float, min_px: float) -> list[np.ndarray]:
    """Split a component's pixels (N, 2) into one or two straight instruments.

    Two shafts that touch (tips together, or crossing) make one component; a first
    RANSAC line takes the dominant shaft, a second one what is left, and if the second
    has enough support every pixel goes to the nearer line.
    """
    rng = np.random.default_rng(len(pts))  # deterministic per component
    first = ransac_line(pts, band, rng)
    if first is None:
        return [pts]
    normal1 = np.array([-first[1][1], first[1][0]])
    d1 = np.abs((pts - first[0]) @ normal1)
    rest = pts[d1 >= 2 * band]
    if len(rest) < max(min_px, 0.2 * len(pts)):
        return [pts]
    second = ransac_line(rest, band, rng)
    if second is None:
        return [pts]
    normal2 = np.array([-second[1][1], second[1][0]])
    d2 = np.abs((pts - second[0]) @ normal2)
    if np.count_nonzero(d2 < band) < max(min_px, 0.2 * len(pts)) or abs(first[1] @ second[1]) > 0.97:
        return [pts]  # no second shaft, or a parallel one (the same instrument's edge)
    nearer1 = d1 <= d2
    return [pts[nearer1], pts[~nearer1]]


def split_entries(pts: np.ndarray, size: tuple, margin: float) -> list[np.ndarray]:
    """Split a straight silhouette that two instruments make tip to tip.

    Instruments come in from the sides; a straight silhouette that reaches the image
    edge at both ends, or spans from the left quarter to the right quarter of the
    frame, is two of them meeting along one line. The cut goes where it is narrowest
    in its middle part (where the jaws meet).
    """
    w, h = size
    centre = pts.mean(axis=0)
    axis = np.linalg.eigh(np.cov((pts - centre).T))[1][:, -1]
    proj = (pts - centre) @ axis
    lo, hi = proj.min(), proj.max()
    a_end, b_end = pts[np.argmin(proj)], pts[np.argmax(proj)]

    def edge(p):
        return min(p[0], p[1], w - 1 - p[0], h - 1 - p[1]) < margin

    if hi - lo < 8:
        return [pts]
    counts = np.bincount(np.round(proj - lo).astype(int))
    smooth = np.convolve(counts, np.ones(3) / 3, mode="same")
    a, b = int(0.2 * len(smooth)), int(0.8 * len(smooth))
    k = a + int(np.argmin(smooth[a:b]))
    # spanning the frame counts only with a neck: a single long shaft is as wide throughout
    spans = (min(a_end[0], b_end[0]) < 0.25 * w and max(a_end[0], b_end[0]) > 0.75 * w
             and smooth[k] < 0.5 * min(np.median(smooth[:a + 1]), np.median(smooth[b:])))
    if not (spans or (edge(a_end) and edge(b_end))):
        return [pts]
    return [pts[proj < lo + k], pts[proj >= lo + k]]


def silhouettes(pts: np.ndarray, size: tuple, min_px: float, band: float) -> list[Candidate]:
    """Candidates from one component's pixels (N, 2): per instrument, its tip and entry ends."""
    parts = [q for p in split_lines(pts, band, min_px) for q in split_entries(p, size, 2 * band)]
    return [shaft_ends(part, size, band) for part in parts if len(part) >= 0.5 * min_px]


def shaft_ends(pts: np.ndarray, size: tuple, band: float) -> Candidate:
    """The two ends of a straight silhouette along its main axis (PCA); the tip is the
    end farther from the image edges, the entry the other.

    Only pixels within ``band`` of the axis count for the ends, so something held
    across the jaws (a needle) does not move the tip sideways or forwards.
    """
    w, h = size
    centre = pts.mean(axis=0)
    cov = np.cov((pts - centre).T) if len(pts) > 2 else np.eye(2)
    axis = np.linalg.eigh(cov)[1][:, -1]
    rel = pts - centre
    near = np.abs(rel @ np.array([-axis[1], axis[0]])) <= band
    if np.count_nonzero(near) >= 2:
        pts, rel = pts[near], rel[near]
    proj = rel @ axis
    ends = []
    for sgn in (1.0, -1.0):
        p = sgn * proj
        ends.append(pts[p >= p.max() - 1.5].mean(axis=0))  # the last 1.5 px along the axis

    def inside(p):  # distance to the nearest image edge
        return min(p[0], p[1], w - 1 - p[0], h - 1 - p[1])

    tip, entry = (ends[0], ends[1]) if inside(ends[0]) >= inside(ends[1]) else (ends[1], ends[0])
    return Candidate(tip=tip + 0.5, entry=entry + 0.5, area=float(len(pts)))


def assign(cands: list[Candidate], preds: list, width: float) -> list:
    """The candidate of each arm (or None): left-entering for arm 1, right for arm 2.

    The cost of giving a candidate to an arm is 3 if it enters from the other half of
    the frame (an instrument may reach across, but it comes in from its own side), plus
    its tip's distance to the arm's prediction in frame widths; the cheapest pair of
    distinct candidates wins (one candidate goes to its cheaper arm).
    """
    out = [None, None]
    if not cands:
        return out

    def cost(c, a):
        side = 0.0 if (c.entry[0] < width / 2) == (a == 0) else 3.0
        dist = 0.0 if preds[a] is None else np.hypot(*(c.tip - preds[a])) / width
        return side + dist

    if len(cands) == 1:
        c = cands[0]
        out[int(cost(c, 1) < cost(c, 0))] = c
        return out
    best, pair = np.inf, out
    for i, ci in enumerate(cands):
        for j, cj in enumerate(cands):
            if i != j and cost(ci, 0) + cost(cj, 1) < best:
                best, pair = cost(ci, 0) + cost(cj, 1), [ci, cj]
    return pair
