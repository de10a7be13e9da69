"""daVinciNet's fitted input pipeline: from trials to the model's batches.

:class:`InputPipeline` is what :meth:`DaVinciNetPredictor.fit
<davincinet.predictors.DaVinciNetPredictor.fit>` learns about the inputs on the
training users (the scalers, the position and increment scales, the rotation
augmentation) and what turns rows into tensors with it: the per-row arrays of a
:class:`~davincinet.inputs.RowTable`, the batches of its windows (resampled at a
pace with time jitter, turned with rotation augmentation) and the trajectory
decoder's target series. The batch predictor, its training and
:class:`~davincinet.online.OnlinePredictor` share it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from dvbase.data import TrialSet
from dvbase.data.jigsaws import angle_columns

from .augment import SceneRotation, interpolate_rows, random_rotations, velocity_columns
from .inputs import (InputLayout, RowTable, Standardizer, concat_rows, displacement_scale, expand_angles, step_scale,
                     trial_offsets)


@dataclass
class InputPipeline:
    """The fitted inputs of one daVinciNet.

    Attributes
    ----------
    layout : InputLayout
        The training data's names and rate.
    angles : str
        The Euler angles' coding (:func:`~davincinet.inputs.expand_angles`).
    encoders : frozenset of str
        The encoders the model reads (``"scene"``, ``"roi"``, ``"kin"``).
    trajectory_series : {"offsets", "increments"}
        The trajectory decoder's target series.
    kin_scaler : Standardizer
        Of the coded kinematics (l columns).
    pos_scale : ndarray, shape (r,)
        Spread of the displacements over 1..horizon steps (mm): the offsets' unit.
    step_scale : ndarray, shape (H,)
        Spread of each step's displacement in ``pos_scale`` units (the loss's weights).
    inc_scale : ndarray, shape (r,)
        Spread of one step's displacement (mm): the increments' unit.
    scene_scaler : Standardizer or None
        Of the scene features (None: frames, or no scene encoder).
    scene_key, roi_key : str or None
        The ``Trial.features`` keys of the scene and RoI inputs.
    rotation : SceneRotation or None
        The rotation augmentation's column map (None: no rotation).
    velocity_index : dict of str to list of int
        Velocity columns of the ``kin`` and ``kin_raw`` rows (what a pace scales).
    """

    layout: InputLayout
    angles: str
    encoders: frozenset
    trajectory_series: str
    kin_scaler: Standardizer
    pos_scale: np.ndarray
    step_scale: np.ndarray
    inc_scale: np.ndarray
    scene_scaler: Standardizer | None = None
    scene_key: str | None = None
    roi_key: str | None = None
    rotation: SceneRotation | None = None
    velocity_index: dict = field(init=False, repr=False)

    def __post_init__(self):
        names = list(self.layout.kinematic_names)
        angle = set(angle_columns(names))
        kept = names if self.angles == "raw" else [n for i, n in enumerate(names) if i not in angle]
        self.velocity_index = {"kin": velocity_columns(kept), "kin_raw": velocity_columns(names)}

    @classmethod
    def fit(cls, train: TrialSet, *, angles: str, horizon: int, encoders, trajectory_series: str,
            scene_key: str | None, roi_key: str | None, scale_scene: bool) -> "InputPipeline":
        """Fit the scalers and scales on the training users (no ``rotation``: the caller sets it).

        Parameters
        ----------
        train : TrialSet
            The training users, with the scene and RoI features the encoders read.
        angles : str
            The angle coding.
        horizon : int
            Steps the position and step scales span.
        encoders : set of str
        trajectory_series : {"offsets", "increments"}
        scene_key, roi_key : str or None
        scale_scene : bool
            Standardise the scene inputs (features; frames are not).

        Returns
        -------
        InputPipeline
        """
        kin_scaler = Standardizer.fit(concat_rows(train, lambda t: expand_angles(
            t.kinematics, t.kinematic_names, angles)))
        pos = concat_rows(train, lambda t: t.targets)
        lengths = np.array([len(t) for t in train])
        pos_scale = displacement_scale(pos, trial_offsets(train), lengths, int(horizon))
        steps = step_scale(pos, trial_offsets(train), lengths, int(horizon), pos_scale)
        inc_scale = displacement_scale(pos, trial_offsets(train), lengths, 1)
        scene_scaler = None
        if "scene" in encoders and scale_scene:
            scene_scaler = Standardizer.fit(concat_rows(train, lambda t: t.features[scene_key]))
        return cls(InputLayout.of(train), angles, frozenset(encoders), trajectory_series, kin_scaler, pos_scale,
                   steps, inc_scale, scene_scaler, scene_key if "scene" in encoders else None,
                   roi_key if "roi" in encoders else None)

    # ------------------------------------------------------------ rows
    def scale_kinematics(self, kinematics: np.ndarray) -> np.ndarray:
        """Rows of recorded kinematics, shape (T, l), coded and scaled as the model reads them.

        Parameters
        ----------
        kinematics : ndarray, shape (T, l)
            In the layout's ``kinematic_names``.

        Returns
        -------
        ndarray, shape (T, n_kin)
        """
        return self.kin_scaler(expand_angles(kinematics, self.layout.kinematic_names, self.angles))

    def row_arrays(self, trials: TrialSet, beliefs: list | None, raw_kin: bool = False) -> dict:
        """Per-row inputs of ``trials``, scaled, for :meth:`RowTable.build <davincinet.inputs.RowTable.build>`.

        Parameters
        ----------
        trials : TrialSet
            With the scene and RoI features the encoders read.
        beliefs : list of ndarray, each of shape (T_i, K), or None
            The estimator's beliefs per trial.
        raw_kin : bool, default False
            Also the kinematics as they are (``kin_raw``, what a rotation turns).

        Returns
        -------
        dict of str to ndarray
            ``kin`` (R, n_kin) float32, ``pos`` (R, r) float64 (mm) and, as present,
            ``kin_raw`` (R, l), ``beliefs`` (R, K), ``scene`` (R, F) or frames, ``roi``
            (R, 2, 3, S, S) uint8.
        """
        arrays = {
            "kin": self.kin_scaler(concat_rows(trials, lambda t: expand_angles(
                t.kinematics, t.kinematic_names, self.angles))).astype(np.float32),
            "pos": concat_rows(trials, lambda t: t.targets).astype(np.float64),
        }
        if raw_kin:
            arrays["kin_raw"] = concat_rows(trials, lambda t: t.kinematics).astype(np.float64)
        if beliefs is not None:
            arrays["beliefs"] = np.concatenate(beliefs).astype(np.float32)
        if "scene" in self.encoders:
            scene = concat_rows(trials, lambda t: t.features[self.scene_key])
            arrays["scene"] = scene if self.scene_scaler is None else self.scene_scaler(scene).astype(np.float32)
        if "roi" in self.encoders:
            arrays["roi"] = concat_rows(trials, lambda t: t.features[self.roi_key])
        return arrays

    def target_history(self, pos: np.ndarray) -> np.ndarray:
        """The trajectory decoder's target series from observed positions.

        Parameters
        ----------
        pos : ndarray, shape (B, T, r)
            Observed positions, mm.

        Returns
        -------
        ndarray, shape (B, T, r)
            Offsets from the last row in ``pos_scale`` units, or increments in ``inc_scale`` units.
        """
        if self.trajectory_series == "offsets":
            return (pos - pos[:, -1:]) / self.pos_scale
        return np.diff(pos, axis=1, prepend=pos[:, :1]) / self.inc_scale

    def angle_columns(self) -> dict:
        """Euler-angle columns of the ``kin_raw`` rows and, with ``angles="raw"``, of ``kin`` (dict of str to list)."""
        ang = angle_columns(self.layout.kinematic_names)
        return {"kin_raw": ang, "kin": ang if self.angles == "raw" else ()}

    def scaled_velocity(self, name: str, v: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Velocity columns of array ``name`` at a pace: ``v`` times the pace, in that array's units.

        ``kin`` is standardised, ``(x - m) / s``, so its velocities become
        ``speed * x' + (speed - 1) m / s``; ``kin_raw`` is as recorded.

        Parameters
        ----------
        name : {"kin", "kin_raw"}
        v : ndarray, shape (B, T, c)
            The velocity columns of a batch.
        speed : ndarray, shape (B,)

        Returns
        -------
        ndarray, shape (B, T, c)
        """
        k = speed[:, None, None]
        if name == "kin_raw":
            return v * k
        cols = self.velocity_index["kin"]
        m, s = self.kin_scaler.mean[cols], self.kin_scaler.std[cols]
        return v * k + (k - 1.0) * (m / s)

    # ------------------------------------------------------------ batches
    def _reader(self, table: RowTable, idx, horizon: int, targets: bool, speed):
        """Rows of windows ``idx`` and how to read an array at them (see :meth:`batch`)."""
        A = table.arrays
        if speed is None:
            obs = table.observed_rows(idx)
            fut = table.future_rows(idx, horizon) if targets else None

            def take(name, rows):
                return A[name][rows]
            return obs, fut, obs, fut, speed, take
        obs, fut, speed = table.warped_rows(idx, horizon, speed)
        angle_cols = self.angle_columns()

        def take(name, rows):
            out = interpolate_rows(A[name], rows, angle_cols.get(name, ()))
            vel = self.velocity_index.get(name)
            if vel:  # a faster pace moves faster: velocities times the pace
                out[..., vel] = self.scaled_velocity(name, out[..., vel], speed)
            return out
        return obs, fut, np.rint(obs).astype(np.int64), np.rint(fut).astype(np.int64), speed, take

    def batch(self, table: RowTable, idx, horizon: int, dtype, targets: bool, speed=None, device="cpu") -> dict:
        """Tensors of windows ``idx`` of ``table`` (and their training targets).

        Parameters
        ----------
        table : RowTable
            Rows from :meth:`row_arrays`.
        idx : ndarray of int, shape (B,)
            Windows of the table.
        horizon : int
            Future steps of the targets.
        dtype : torch.dtype
            Of the float tensors.
        targets : bool
            Also ``y`` (B, horizon, r), the future offsets in ``pos_scale`` units, and
            ``labels`` (B, horizon).
        speed : ndarray, shape (B,), optional
            Each window resampled at that pace (``time_jitter``): rows are read at
            fractional positions (:meth:`RowTable.warped_rows
            <davincinet.inputs.RowTable.warped_rows>`), continuous inputs
            interpolated, labels and frames from the nearest row. The batch then also
            holds the observed positions ``pos`` (B, T, r), mm, and, when the table has
            them, the raw kinematics ``kin_raw`` (B, T, l).
        device : str or torch.device, default "cpu"

        Returns
        -------
        dict
            ``kin`` (B, T, n_kin), ``target_hist`` (B, T, r), ``last`` (B, r) ndarray
            (mm) and, as the table has them, ``state_hist`` (B, T, K) and the distinct
            scene / RoI rows with each window row's index into them.
        """
        A = table.arrays
        obs, fut, near_obs, near_fut, speed, take = self._reader(table, idx, horizon, targets, speed)
        pos = take("pos", obs)
        last = pos[:, -1]
        batch = {
            "kin": torch.as_tensor(take("kin", obs), dtype=dtype, device=device),
            "target_hist": torch.as_tensor(self.target_history(pos), dtype=dtype, device=device),
            "last": last,
        }
        if speed is not None:
            batch["pos"] = pos
            if "kin_raw" in A:
                batch["kin_raw"] = take("kin_raw", obs)
        if "beliefs" in A:
            batch["state_hist"] = torch.as_tensor(take("beliefs", obs), dtype=dtype, device=device)
        for name in ("scene", "roi"):
            if name in A:  # each distinct row once: windows of a batch overlap
                uniq, inv = np.unique(near_obs, return_inverse=True)
                rows = torch.as_tensor(np.asarray(A[name][uniq]), device=device)
                batch[f"{name}_rows"] = rows if rows.dtype == torch.uint8 else rows.to(dtype)
                batch[f"{name}_index"] = torch.as_tensor(inv.reshape(near_obs.shape), device=device)
        if targets:
            batch["y"] = torch.as_tensor((take("pos", fut) - last[:, None]) / self.pos_scale, dtype=dtype,
                                         device=device)
            batch["labels"] = torch.as_tensor(table.states[near_fut], device=device)
        return batch

    def rotate(self, batch: dict, table: RowTable, idx, max_deg: float, rng: np.random.Generator) -> None:
        """Turn each training window of ``batch`` by a random rotation (:mod:`davincinet.augment`), in place.

        Parameters
        ----------
        batch : dict
            From :meth:`batch` (``kin``, ``target_hist`` and, as present, ``y``,
            ``base`` and a resampled ``kin_raw``, which is used up).
        table : RowTable
            The table of the batch, with ``kin_raw`` rows.
        idx : ndarray of int, shape (B,)
        max_deg : float
            Largest rotation angle.
        rng : numpy.random.Generator
            The batch stream (one rotation per window).
        """
        R = random_rotations(len(idx), float(max_deg), rng)
        raw = batch.pop("kin_raw", None)  # resampled rows, with time jitter
        if raw is None:
            raw = table.arrays["kin_raw"][table.observed_rows(idx)]
        raw = self.rotation.kinematics(raw, R)
        B, T = raw.shape[:2]
        kin = self.scale_kinematics(raw.reshape(B * T, -1)).reshape(B, T, -1)
        hist_scale = self.pos_scale if self.trajectory_series == "offsets" else self.inc_scale
        for key, scale in (("kin", None), ("target_hist", hist_scale), ("y", self.pos_scale),
                           ("base", self.pos_scale)):
            if key not in batch:
                continue
            x = batch[key]
            new = kin if scale is None else self.rotation.targets(x.cpu().numpy() * scale, R) / scale
            batch[key] = torch.as_tensor(new, dtype=x.dtype, device=x.device)
