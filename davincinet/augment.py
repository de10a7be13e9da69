"""Training augmentation that is physically valid in the camera frame: rotations of the scene, time jitter.

A setup's camera looks at the workspace from its own angle, so a new user's
trajectories are, to first order, the training users' seen from a slightly turned
camera. :func:`rotate_windows` turns every window of a batch by its own random
rotation, about a random axis by at most ``max_deg`` degrees, applied consistently
to every 3-vector it holds:

- positions (as offsets from the last observed one: a rotation of the scene about
  any point turns offsets the same way) and their future targets;
- linear and rotational velocities (``vx vy vz``, ``wx wy wz`` per arm);
- orientations: the tool's rotation matrix becomes ``R @ R_tool``, its extrinsic
  x-y-z Euler angles (``ex ey ez``, the JIGSAWS loader's default) recomputed.

Columns are found by name (:func:`vector_columns`), so any data in the JIGSAWS
naming works; data without such columns gets a clear error rather than a silent
partial rotation.

Time jitter resamples a training window at a random pace (the same motion, a little
faster or slower): :func:`interpolate_rows` reads rows at fractional positions
(:meth:`~davincinet.inputs.RowTable.warped_rows`), Euler angles the short way
round, and velocities (:func:`velocity_columns`) are multiplied by the pace.

Belief mixing (:func:`mix_beliefs`) makes the state estimator's beliefs that a state
decoder trains on a little off, as a held-out user's can be.
"""

from __future__ import annotations

import re

import numpy as np
import torch

VELOCITY_PREFIXES = (("vx", "vy", "vz"), ("wx", "wy", "wz"))
VELOCITY_NAME = re.compile(r"^[vw][xyz]\d+$")
EULER_PREFIXES = ("ex", "ey", "ez")
POSITION_PREFIXES = ("x", "y", "z")


def vector_columns(names, prefixes) -> list[tuple[int, int, int]]:
    """Column triples ``(prefix0 + s, prefix1 + s, prefix2 + s)`` of ``names``, for each suffix s.

    Parameters
    ----------
    names : sequence of str
        Column names, e.g. ``("x1", "y1", "z1", "x2", "y2", "z2")``.
    prefixes : (str, str, str)
        The three components' prefixes, e.g. ``("vx", "vy", "vz")``.

    Returns
    -------
    list of (int, int, int)
        Indices of each complete triple, in the order of the first prefix's columns.
    """
    names = list(names)
    pat = re.compile(rf"^{re.escape(prefixes[0])}(\d+)$")
    out = []
    for i, n in enumerate(names):
        m = pat.match(n)
        if m is None:
            continue
        s = m.group(1)
        others = [f"{p}{s}" for p in prefixes[1:]]
        if all(o in names for o in others):
            out.append((i, names.index(others[0]), names.index(others[1])))
    return out


def random_rotations(n: int, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` rotation matrices about uniformly random axes by angles uniform in [0, max_deg].

    Parameters
    ----------
    n : int
    max_deg : float
        Largest angle, degrees.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n, 3, 3)
        Proper rotations (orthonormal, determinant +1); identities when ``max_deg`` is 0.
    """
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=(n, 3))
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    angle = np.deg2rad(rng.uniform(0.0, float(max_deg), size=(n, 1)))
    return Rotation.from_rotvec(axis * angle).as_matrix().reshape(n, 3, 3)


def rotate_columns(x: np.ndarray, triples, R: np.ndarray) -> np.ndarray:
    """``x`` with every column triple turned by its window's rotation.

    Parameters
    ----------
    x : ndarray, shape (B, T, c)
    triples : list of (int, int, int)
        Columns holding 3-vectors (:func:`vector_columns`).
    R : ndarray, shape (B, 3, 3)

    Returns
    -------
    ndarray, shape (B, T, c)
        A copy; the other columns unchanged.
    """
    out = np.array(x, dtype=np.float64, copy=True)
    for tri in triples:
        idx = list(tri)
        out[..., idx] = np.einsum("bij,btj->bti", R, out[..., idx])
    return out


def rotate_euler(x: np.ndarray, triples, R: np.ndarray) -> np.ndarray:
    """``x`` with every extrinsic x-y-z Euler triple replaced by that of ``R @ R_tool``.

    Parameters
    ----------
    x : ndarray, shape (B, T, c)
    triples : list of (int, int, int)
        The ``ex ey ez`` columns of each arm.
    R : ndarray, shape (B, 3, 3)

    Returns
    -------
    ndarray, shape (B, T, c)
        A copy, angles in (-pi, pi].
    """
    from scipy.spatial.transform import Rotation

    out = np.array(x, dtype=np.float64, copy=True)
    B, T = out.shape[:2]
    Rb = np.repeat(R, T, axis=0)  # (B * T, 3, 3), window by window
    for tri in triples:
        idx = list(tri)
        tool = Rotation.from_euler("xyz", out[..., idx].reshape(B * T, 3)).as_matrix()
        out[..., idx] = Rotation.from_matrix(Rb @ tool).as_euler("xyz").reshape(B, T, 3)
    return out


def velocity_columns(names) -> list[int]:
    """Indices of the linear and rotational velocity columns (``vx1`` ... ``wz2``) of ``names``."""
    return [i for i, n in enumerate(names) if VELOCITY_NAME.match(n)]


def interpolate_rows(rows: np.ndarray, at: np.ndarray, angle_columns=()) -> np.ndarray:
    """Rows of ``rows`` at fractional positions, linearly interpolated.

    Parameters
    ----------
    rows : ndarray, shape (R, ...)
        Per-row values (float).
    at : ndarray, shape (B, T)
        Fractional row positions in [0, R - 1].
    angle_columns : sequence of int
        Columns (of the last axis) holding angles in radians: interpolated the
        short way round, the result wrapped to [-pi, pi).

    Returns
    -------
    ndarray, shape (B, T, ...)
        In the dtype of ``rows``; at whole positions exactly those rows.
    """
    lo = np.floor(at).astype(np.int64)
    hi = np.minimum(lo + 1, len(rows) - 1)
    w = (at - lo).reshape(at.shape + (1,) * (rows.ndim - 1))
    a = np.asarray(rows[lo], dtype=np.float64)
    d = np.asarray(rows[hi], dtype=np.float64) - a
    cols = list(angle_columns)
    if cols:
        d[..., cols] = (d[..., cols] + np.pi) % (2 * np.pi) - np.pi
    out = a + w * d
    if cols:  # wrapped where interpolated; a whole position keeps its row exactly
        out[..., cols] = np.where(w == 0, a[..., cols], (out[..., cols] + np.pi) % (2 * np.pi) - np.pi)
    return out.astype(rows.dtype, copy=False)


class SceneRotation:
    """The columns a scene rotation turns, found once from the data's names.

    Parameters
    ----------
    kinematic_names, target_names : sequence of str

    Raises
    ------
    ValueError
        The targets hold no ``x y z`` triple, or the kinematics hold orientation
        columns other than ``ex ey ez`` (which this cannot turn consistently).
    """

    def __init__(self, kinematic_names, target_names):
        self.positions = vector_columns(target_names, POSITION_PREFIXES)
        if not self.positions:
            raise ValueError(f"rotation augmentation needs x/y/z target columns (x1, y1, z1, ...); the targets "
                             f"are {list(target_names)}")
        self.vectors = [t for p in VELOCITY_PREFIXES for t in vector_columns(kinematic_names, p)]
        self.euler = vector_columns(kinematic_names, EULER_PREFIXES)
        other = [n for n in kinematic_names if re.match(r"^(sin_|cos_)?e[xyz]\d+$|^r\d\d\d*$", n)
                 and not re.match(r"^e[xyz]\d+$", n)]
        if other:
            raise ValueError(f"rotation augmentation turns Euler angles (ex1, ey1, ez1, ...) only; the kinematics "
                             f"encode orientation as {other[:3]}... (load them with rotation='euler')")

    def kinematics(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Raw kinematic rows turned by ``R``: velocities and orientations.

        Parameters
        ----------
        x : ndarray, shape (B, T, l)
        R : ndarray, shape (B, 3, 3)

        Returns
        -------
        ndarray, shape (B, T, l)
        """
        return rotate_euler(rotate_columns(x, self.vectors, R), self.euler, R)

    def targets(self, x: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Position offsets (or their differences) turned by ``R``.

        Parameters
        ----------
        x : ndarray, shape (B, T, r)
            In mm.
        R : ndarray, shape (B, 3, 3)

        Returns
        -------
        ndarray, shape (B, T, r)
        """
        return rotate_columns(x, self.positions, R)


def mix_beliefs(beliefs: torch.Tensor, noise: float, rng: np.random.Generator) -> torch.Tensor:
    """Training beliefs mixed with a random distribution (``history_noise``).

    Parameters
    ----------
    beliefs : Tensor, shape (B, T, K)
        The estimator's beliefs of one training batch.
    noise : float
        Largest mixing weight; ``beliefs`` is returned unchanged when it is not > 0.
    rng : numpy.random.Generator
        Its own stream: one uniform weight and one Dirichlet(1, ..., 1) draw per window.

    Returns
    -------
    Tensor, shape (B, T, K)
        ``(1 - a) b_t + a u`` per window (a in [0, noise], u the same for every row of
        the window), still distributions; dtype and device of ``beliefs``.
    """
    if not noise > 0:
        return beliefs
    B, _, K = beliefs.shape
    a = torch.as_tensor(rng.uniform(0.0, noise, (B, 1, 1)), dtype=beliefs.dtype, device=beliefs.device)
    u = torch.as_tensor(rng.dirichlet(np.ones(K), B)[:, None, :], dtype=beliefs.dtype, device=beliefs.device)
    return (1.0 - a) * beliefs + a * u
