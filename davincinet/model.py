"""The daVinciNet joint model: encoders, the feature tensor Q, two decoders.

:class:`DaVinciNet` builds the encoders that its decoders need (``scene``, ``roi``,
``kin``), concatenates their hidden states over the feature axis into Q (per
decoder, the encoders it is given), and runs a trajectory decoder and/or a state
decoder (:class:`~davincinet.decoders.AttentionDecoder`). Which encoders feed which
decoder is the ablation axis of the paper's Tables II and III; see
:data:`davincinet.predictors.VARIANTS`. The state estimator's belief history reaches
the state decoder as its target series (``ModelConfig.history_input="target"``, the
default) or through a history encoder whose states join the state decoder's Q
(``"encoder"``, ``"gated"``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn

from .decoders import AttentionDecoder
from .encoders import HistoryEncoder, HistoryGate, InputAttentionEncoder, KeypointCNN, RoIEncoder, SceneEncoder

ENCODERS = ("scene", "roi", "kin")
"""Encoder names in the order their hidden states are stacked into Q."""

HISTORY_INPUTS = ("target", "encoder", "gated")
"""Ways the state decoder reads the estimator's belief history (``ModelConfig.history_input``)."""

_CASTS = {"int": int, "float": float, "bool": bool}  # by a field's annotation (a string here)


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and wiring of a :class:`DaVinciNet`.

    The one place where the model's hyperparameters are written down:
    :class:`~davincinet.predictors.DaVinciNetPredictor` takes its parameters of the
    same names (``kin_hidden``, ``dropout``, ...) with these defaults and passes them
    on field by field. The ``int``, ``float`` and ``bool`` fields are coerced to
    their type, and ``roi_channels`` to a tuple of int (hyperparameters read from a
    TOML file arrive as lists).

    Attributes
    ----------
    n_kin, n_targets, n_states, t_obs : int
        l (input series after preprocessing), r, K, T_obs.
    trajectory_inputs : tuple of str or None
        Encoders the trajectory decoder attends over; None: no trajectory decoder.
    state_inputs : tuple of str or None
        Encoders the state decoder attends over (``()``: none, the estimator history
        alone); None: no state decoder.
    state_history : bool
        The state decoder reads the estimator's belief history (as ``history_input``
        says); else its target series is a constant uniform series that carries no
        information.
    history_input : {"target", "encoder", "gated"}
        How the state decoder reads the history (with ``state_history``).
        ``"target"`` (the paper's wiring here): the beliefs are the decoder's target
        series, read before it is unrolled. ``"encoder"``: an LSTM over the beliefs
        (:class:`~davincinet.encoders.HistoryEncoder`, ``history_hidden`` units) gives H_hist, appended
        to the state decoder's Q as one more encoder, and the target series is the
        uniform one (no ``state_residual``). ``"gated"``: as ``"encoder"``, with
        H_hist multiplied by a sigmoid gate per unit and row computed from both
        ``[q_t; h_t]`` (:class:`~davincinet.encoders.HistoryGate`), so that the decoder can shut a history
        that does not help, window by window.
    history_hidden : int
        Hidden size of the history encoder (``"encoder"`` and ``"gated"`` only).
    kin_hidden, scene_hidden, roi_hidden, decoder_hidden : int
        n_kin, n_scene, n_RoI (per instrument), n'.
    scene_in : int
        Per-frame scene input size (the backbone's ``out_features`` when
        ``scene_backbone`` is set, else the precomputed feature size).
    scene_dim : int
        m, the projected frame feature size.
    scene_backbone : str or None
        Trained end to end on frames: a :func:`davincinet.vision.build_backbone` name,
        or ``"keypoints"`` (:class:`~davincinet.encoders.KeypointCNN`).
    roi_size, roi_features, n_arms : int
        Crop side, conv features per crop, instruments.
    roi_channels : (int, int)
        Output channels of the two RoI convolutions.
    probabilistic : bool
        The trajectory head outputs a mean and a log-variance per variable.
    vision_dropout : float
        Dropout on the per-frame scene and RoI embeddings while training (0: none,
        as in the paper).
    dropout : float
        Dropout on the feature tensor Q while training (0: none, as in the paper).
    state_residual : bool
        With the estimator history as the target series (``history_input="target"``),
        the state logits are the decoder's output plus the log of the last observed
        belief (the state counterpart of predicting
        positions as offsets from the last one): persistence is what an untrained
        decoder predicts, and training learns the departures from it.
    trajectory_cumulative : bool
        The trajectory decoder outputs each step's change of its series, added to the
        previous value (the last observed one, then the previous forecast), so its
        forecasts are running sums (the predictor's ``trajectory_series="offsets"``);
        False: it outputs each value of its series as it is (``"increments"``, which
        the predictor sums into positions itself).
    """

    n_kin: int
    n_targets: int
    n_states: int
    t_obs: int
    trajectory_inputs: tuple | None = ("scene", "roi", "kin")
    state_inputs: tuple | None = ("scene", "roi", "kin")
    state_history: bool = True
    history_input: str = "target"
    history_hidden: int = 16
    kin_hidden: int = 32
    scene_in: int = 0
    scene_dim: int = 1024
    scene_hidden: int = 32
    scene_backbone: str | None = None
    roi_size: int = 32
    roi_features: int = 100
    roi_hidden: int = 32
    roi_channels: tuple = (16, 32)
    n_arms: int = 2
    decoder_hidden: int = 96
    probabilistic: bool = False
    vision_dropout: float = 0.0
    dropout: float = 0.0
    state_residual: bool = True
    trajectory_cumulative: bool = True

    def __post_init__(self):
        for f in fields(self):
            cast = _CASTS.get(f.type)
            if cast is not None:
                object.__setattr__(self, f.name, cast(getattr(self, f.name)))
        object.__setattr__(self, "roi_channels", tuple(int(c) for c in self.roi_channels))
        for name in ("trajectory_inputs", "state_inputs"):
            v = getattr(self, name)
            if v is None:
                continue
            v = tuple(v)
            bad = [e for e in v if e not in ENCODERS]
            if bad:
                raise ValueError(f"{name} has unknown encoder(s) {bad}; allowed: {ENCODERS}")
            object.__setattr__(self, name, tuple(e for e in ENCODERS if e in v))
        if self.trajectory_inputs is None and self.state_inputs is None:
            raise ValueError("a DaVinciNet needs a trajectory decoder, a state decoder or both")
        if self.trajectory_inputs == ():
            raise ValueError("the trajectory decoder needs at least one encoder")
        if self.state_inputs == () and not self.state_history:
            raise ValueError("a state decoder with no encoders needs the estimator history")
        if self.history_input not in HISTORY_INPUTS:
            raise ValueError(f"history_input must be one of {HISTORY_INPUTS}, got {self.history_input!r}")
        if self.history_hidden < 1:
            raise ValueError(f"history_hidden must be >= 1, got {self.history_hidden}")
        if self.history_input == "gated" and self.state_history and self.state_inputs == ():
            raise ValueError("history_input='gated' gates the history against Q: the state decoder needs "
                             "encoders (use 'encoder' for the history alone)")
        if "scene" in self.encoders and self.scene_in <= 0:
            raise ValueError("the scene encoder needs scene_in > 0 (per-frame input size)")

    @property
    def history_encoder(self) -> bool:
        """Whether the state decoder reads the history through a :class:`~davincinet.encoders.HistoryEncoder`."""
        return self.state_inputs is not None and self.state_history and self.history_input != "target"

    @property
    def encoders(self) -> tuple:
        """Encoders any decoder uses, in Q order."""
        used = set(self.trajectory_inputs or ()) | set(self.state_inputs or ())
        return tuple(e for e in ENCODERS if e in used)

    def to_dict(self) -> dict:
        """Every field by name (:func:`dataclasses.asdict`); :meth:`from_dict` inverts it."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """The config :meth:`to_dict` wrote.

        The tuple fields come back as tuples (a checkpoint stores them as lists), so
        that the config compares and hashes like the original. The field
        ``trajectory_cumulative`` was called ``trajectory_increments`` before; a dict
        with that name reads the same.
        """
        d = dict(d)
        if "trajectory_increments" in d:
            d["trajectory_cumulative"] = d.pop("trajectory_increments")
        for k in ("trajectory_inputs", "state_inputs", "roi_channels"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


class DaVinciNet(nn.Module):
    """Encoders + trajectory and/or state decoder.

    Parameters
    ----------
    config : ModelConfig
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = c = config
        sizes = {}
        if "kin" in c.encoders:
            self.kin = InputAttentionEncoder(c.n_kin, c.t_obs, c.kin_hidden)
            sizes["kin"] = c.kin_hidden
        if "scene" in c.encoders:
            backbone = None
            if c.scene_backbone == "keypoints":
                backbone = KeypointCNN()
            elif c.scene_backbone is not None:
                from .vision import build_backbone

                backbone = build_backbone(c.scene_backbone, pretrained=False)
            self.scene = SceneEncoder(c.scene_in, c.scene_dim, c.scene_hidden, backbone)
            sizes["scene"] = c.scene_hidden
        if "roi" in c.encoders:
            self.roi = RoIEncoder(c.roi_size, c.n_arms, c.roi_features, c.roi_hidden, tuple(c.roi_channels))
            sizes["roi"] = self.roi.out_features
        self.q_sizes = sizes
        if c.trajectory_inputs is not None:
            q = sum(sizes[e] for e in c.trajectory_inputs)
            out = 2 * c.n_targets if c.probabilistic else c.n_targets
            self.trajectory = AttentionDecoder(q, c.n_targets, out, c.decoder_hidden,
                                               feedback="mean" if c.probabilistic else "identity",
                                               cumulative=c.trajectory_cumulative)
        if c.state_inputs is not None:
            q = sum(sizes[e] for e in c.state_inputs)
            q_state = q + (c.history_hidden if c.history_encoder else 0)
            self.state = AttentionDecoder(q_state, c.n_states, c.n_states, c.decoder_hidden, feedback="softmax")
        if c.history_encoder:  # made last: the other modules draw the same initial weights as with "target"
            self.history = HistoryEncoder(c.n_states, c.history_hidden)
            if c.history_input == "gated":
                self.history_gate = HistoryGate(q, c.history_hidden)

    # ------------------------------------------------------------------ pieces
    def embed_scene(self, frames: torch.Tensor) -> torch.Tensor:
        """Per-frame scene embeddings (:meth:`~davincinet.encoders.SceneEncoder.embed`).

        Parameters
        ----------
        frames : Tensor, shape (N, 3, S, S) or (N, scene_in)
            uint8 frames when the config has a ``scene_backbone``, else precomputed
            (scaled) per-frame features.

        Returns
        -------
        Tensor, shape (N, m)
        """
        return self.scene.embed(frames)

    def embed_roi(self, crops: torch.Tensor) -> torch.Tensor:
        """Per-row RoI crop embeddings (:meth:`~davincinet.encoders.RoIEncoder.embed`).

        Parameters
        ----------
        crops : Tensor, shape (N, n_arms, 3, S, S)
            uint8 crops around each instrument's end-effector, S = ``roi_size``.

        Returns
        -------
        Tensor, shape (N, n_arms, roi_features)
        """
        return self.roi.embed(crops)

    def encode(self, batch: dict, compiled: bool = False) -> dict:
        """Hidden states of every encoder the decoders use, each (B, T, n_e).

        Parameters
        ----------
        batch : dict
            ``kin`` (B, T, l); ``scene_emb`` (B, T, m); ``roi_emb`` (B, T, n_arms, f).
        compiled : bool
            Run the recurrences compiled with TorchScript (the same numbers).
        """
        H = {}
        if "kin" in self.q_sizes:
            H["kin"] = self.kin(batch["kin"], compiled=compiled)
        p = self.config.vision_dropout
        if "scene" in self.q_sizes:
            H["scene"] = self.scene(F.dropout(batch["scene_emb"], p, self.training))
        if "roi" in self.q_sizes:
            H["roi"] = self.roi(F.dropout(batch["roi_emb"], p, self.training))
        return H

    def feature_tensor(self, H: dict, inputs: tuple) -> torch.Tensor | None:
        """Q: the hidden states of ``inputs`` concatenated over features, (B, T, q).

        Parameters
        ----------
        H : dict of str to Tensor
            Hidden states of :meth:`encode`, each of shape (B, T, n_e).
        inputs : tuple of str
            Encoders to stack, in :data:`ENCODERS` order (the config's
            ``trajectory_inputs`` or ``state_inputs``).

        Returns
        -------
        Tensor, shape (B, T, q), or None
            q = the sum of the encoders' sizes; dropout ``config.dropout`` applied
            while training. None when ``inputs`` is empty (a decoder without attention).
        """
        if not inputs:
            return None
        return F.dropout(torch.cat([H[e] for e in inputs], dim=2), self.config.dropout, self.training)

    def forward(self, batch: dict, horizon: int, decoders: tuple = ("trajectory", "state"),
                compiled: bool = False) -> dict:
        """Forecast ``horizon`` steps.

        Parameters
        ----------
        batch : dict of Tensor
            ``target_hist`` (B, T, r) scaled positions relative to the last observed
            one; ``state_hist`` (B, T, K) estimator beliefs (when the state decoder
            reads the history: as its target series, or through the history encoder,
            ``config.history_input``); and the encoder inputs of :meth:`encode`.
        horizon : int
        decoders : tuple of str
            Which of the model's decoders to run.
        compiled : bool
            Run the recurrences compiled with TorchScript (the same numbers, less
            overhead per step: online inference).

        Returns
        -------
        dict
            ``trajectory`` (B, H, r) or (B, H, 2r) [mean, log-variance], scaled
            offsets from the last observed position; ``state`` (B, H, K) logits.
        """
        c = self.config
        H = self.encode(batch, compiled)
        out = {}
        if c.trajectory_inputs is not None and "trajectory" in decoders:
            out["trajectory"] = self.trajectory(self.feature_tensor(H, c.trajectory_inputs),
                                                batch["target_hist"], horizon, compiled)
        if c.state_inputs is not None and "state" in decoders:
            Q = self.feature_tensor(H, c.state_inputs)
            if c.state_history and not c.history_encoder:
                hist = batch["state_hist"]
            else:  # a series that carries no information: no history, or the history read by an encoder
                ref = batch["target_hist"] if "target_hist" in batch else batch["kin"]
                hist = ref.new_full((ref.shape[0], c.t_obs, c.n_states), 1.0 / c.n_states)
            if c.history_encoder:
                Q = self.history_features(Q, batch["state_hist"])
            # residual: the logits are departures from the last belief, and what is fed back
            # is the forecast distribution itself
            residual = c.state_history and c.state_residual and not c.history_encoder
            bias = torch.log(hist[:, -1].clamp_min(1e-6)) if residual else None
            out["state"] = self.state(Q, hist, horizon, compiled, bias)
        return out

    def history_features(self, Q: torch.Tensor | None, beliefs: torch.Tensor,
                         return_gate: bool = False):
        """The state decoder's feature tensor with the history encoder's states (``history_input`` not "target").

        Parameters
        ----------
        Q : Tensor, shape (B, T, q), or None
            :meth:`feature_tensor` of the state decoder's encoders (None: none).
        beliefs : Tensor, shape (B, T, K)
            The estimator's beliefs over the window.
        return_gate : bool, default False
            Also return the gate (``"gated"``; None otherwise).

        Returns
        -------
        Tensor, shape (B, T, q + n_hist)
            ``[Q; H_hist]`` (``"encoder"``) or ``[Q; g * H_hist]`` (``"gated"``);
            dropout ``config.dropout`` on H_hist while training, as on Q.
        g : Tensor, shape (B, T, n_hist), or None
            Only with ``return_gate``.
        """
        Hh = F.dropout(self.history(beliefs), self.config.dropout, self.training)
        g = None
        if self.config.history_input == "gated":
            out, g = self.history_gate(Q, Hh, return_gate=True)
        else:
            out = Hh if Q is None else torch.cat([Q, Hh], dim=2)
        return (out, g) if return_gate else out
