"""The embedded default dataset: a seeded simulator of a suturing-like sub-task.

What it simulates, and why each part is there:

- **States.** Eight states (``G1``-``G8``, see :data:`STATE_DESCRIPTIONS`) in the order
  reach needle, then per suture throw position, push, grasp, pull and hand back, then
  tie and retract. Durations are gamma distributed (shape 8: peaked, not geometric) and
  whether *pull* is followed by *hand back* or *tie* depends on how many throws are done,
  which a first-order Markov chain cannot know. A user-specific chance of a *pause*
  (``G8``, clutch) after a pull adds real uncertainty.
- **Motion.** Two arms (1 = left, 2 = right) move between state-dependent targets with
  minimum-jerk profiles along slightly curved paths, after a reaction delay at the start
  of each state; wrist roll turns while driving the needle (crossing +-pi, which is why
  Euler angles wrap), grippers open and close with the grasps. Tremor is band-limited
  noise. Velocities are backward differences, so no row carries a later position.
- **Users.** Eight users (``B``-``I`` as in JIGSAWS), each with a speed, tremor,
  reaction delay, path curvature, target offset and pause rate, so that
  leave-one-user-out means something.
- **Events.** Five binary system events tied to states: clutch (pause/retract),
  camera follow (start of hand back and tie), instrument follow (an arm moves fast),
  probe1 (needle in tissue), probe2 (pulling); 2 % of event frames drop out.
- **Video.** Endoscope frames rendered with OpenCV (128x128 by default): tissue with an
  incision, finished stitches, the two instruments (dark shafts, metal jaws opening with
  the gripper) and the needle. At the start of each state the target of each arm that
  is about to move appears as a coloured marker, before the arm moves: a cue that only
  vision can see. Ground-truth tool-tip pixels are kept in ``meta["tooltip_px"]``
  (one row ``u1 v1 u2 v2`` per video frame). The renderer, its :class:`Scene` and the
  scene geometry are in :mod:`dvbase.data.synthetic_video`.

Everything is generated at 30 Hz as the 76 raw JIGSAWS columns and converted with the
same function the JIGSAWS loader uses, so ``dvbench data synth`` output loads back with
:func:`~dvbase.data.load_jigsaws` to the same arrays.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .jigsaws import (SOURCE_RATE_HZ, TARGET_NAMES, convert_raw_kinematics, kinematic_names)
# the video half of the simulator (Scene, project and RenderedVideoSource import from here too)
from .synthetic_video import _CLOSED, _OPEN, _PORT, _TISSUE_Z, RenderedVideoSource, Scene, project  # noqa: F401
from .trial import UNLABELED, Trial, TrialSet

TASK = "Synthetic"
STATE_NAMES = tuple(f"G{i}" for i in range(1, 9))
STATE_DESCRIPTIONS = {
    "G1": "reach for the needle (right arm)",
    "G2": "position the needle at the entry point",
    "G3": "push the needle through the tissue",
    "G4": "grasp the needle tip with the left arm",
    "G5": "pull the suture through",
    "G6": "hand the needle back for the next throw",
    "G7": "tie the knot",
    "G8": "pause (clutch) or retract",
}
EVENT_NAMES = ("clutch", "camera_follow", "instrument_follow", "probe1", "probe2")
USERS = tuple("BCDEFGHI")

_MEAN_DURATION_S = {0: 2.5, 1: 2.0, 2: 3.0, 3: 1.5, 4: 2.5, 5: 2.0, 6: 4.0, 7: 1.5}
_DURATION_SHAPE = 8.0
_REST = {1: np.array([-35.0, 12.0, 108.0]), 2: np.array([35.0, 12.0, 108.0])}
_BASE_ROLL = {1: -0.4, 2: 2.6}
_SPACING = 14.0
#: Seconds before a state starts that the markers of its targets appear (see ``simulate``).
CUE_LEAD_S = 0.0


@dataclass(frozen=True)
class UserStyle:
    """How one simulated user operates (all drawn from the dataset seed).

    Attributes
    ----------
    user : str
    speed : float
        Durations are divided by this (0.75-1.3).
    tremor_mm : float
        Innovation std of the AR(1) tremor, mm.
    delay_s : float
        Reaction delay after a state starts, s.
    curvature_mm : float
        Bulge of the paths, mm.
    offset_mm : tuple of float, length 3
        Constant offset of every target, mm.
    pause_rate : float
        Chance of a pause after each pull.
    """

    user: str
    speed: float          # durations are divided by this
    tremor_mm: float      # innovation std of the AR(1) tremor
    delay_s: float        # reaction delay after a state starts
    curvature_mm: float   # bulge of the paths
    offset_mm: tuple      # constant offset of every target
    pause_rate: float     # chance of a pause after each pull

    @property
    def skill(self) -> str:
        """Skill label from the speed, as JIGSAWS has them: ``E``, ``I`` or ``N``."""
        return "E" if self.speed > 1.1 else ("I" if self.speed > 0.9 else "N")


def _user_styles(rng: np.random.Generator, n_users: int) -> list[UserStyle]:
    if not 1 <= n_users <= len(USERS):
        raise ValueError(f"n_users must be in 1..{len(USERS)}, got {n_users}")
    styles = []
    for u in USERS[:n_users]:
        styles.append(UserStyle(
            user=u, speed=float(rng.uniform(0.75, 1.3)), tremor_mm=float(rng.uniform(0.03, 0.15)),
            delay_s=float(rng.uniform(0.3, 0.6)), curvature_mm=float(rng.uniform(-6.0, 6.0)),
            offset_mm=tuple(float(x) for x in rng.normal(0.0, 2.0, 3)),
            pause_rate=float(rng.uniform(0.1, 0.35))))
    return styles


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u ** 2)


def _frame_from_axis(z_axis: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Rotation matrices (T, 3, 3) whose third column is ``z_axis`` (T, 3), rolled by ``roll``."""
    z = z_axis / np.linalg.norm(z_axis, axis=1, keepdims=True)
    up = np.array([0.0, 1.0, 0.0])
    x0 = np.cross(up, z)
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    y0 = np.cross(z, x0)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x = c * x0 + s * y0
    y = -s * x0 + c * y0
    return np.stack([x, y, z], axis=2)


def _rotvec_rates(R: np.ndarray, dt: float) -> np.ndarray:
    """Backward-difference angular velocity (T, 3) of rotations R (T, 3, 3)."""
    from scipy.spatial.transform import Rotation

    w = np.zeros((len(R), 3))
    if len(R) > 1:
        rel = np.einsum("tji,tjk->tik", R[:-1], R[1:])  # R_{t-1}^T R_t
        w[1:] = Rotation.from_matrix(rel).as_rotvec() / dt
    return w


@dataclass
class SimulatedTrial:
    """One simulated recording at 30 Hz, before conversion to a :class:`Trial`.

    Attributes
    ----------
    trial_id, user : str
    raw : ndarray, shape (T, 76)
        The JIGSAWS kinematics columns (m, m/s).
    states : ndarray, shape (T,)
    events : ndarray, shape (T, 5)
    scene : Scene
    meta : dict
        ``skill``, ``grs``, ``n_cycles``.
    """

    trial_id: str
    user: str
    raw: np.ndarray           # (T, 76) JIGSAWS columns (m, m/s)
    states: np.ndarray        # (T,)
    events: np.ndarray        # (T, 5)
    scene: "Scene"
    meta: dict


def _simulate_trial(rng: np.random.Generator, style: UserStyle, trial_id: str,
                    cycles: tuple[int, int], cue_lead_s: float) -> SimulatedTrial:
    dt = 1.0 / SOURCE_RATE_HZ
    n_cycles = int(rng.integers(cycles[0], cycles[1] + 1))
    offset = np.array(style.offset_mm)
    x0 = -_SPACING * (n_cycles - 1) / 2.0
    stitch_x = x0 + _SPACING * np.arange(n_cycles) + rng.normal(0, 1.0, n_cycles)
    needle = np.array([30.0, -22.0, _TISSUE_Z]) + rng.normal(0, 3.0, 3) * [1, 1, 0]

    def entry(i):
        return np.array([stitch_x[i], -6.0, _TISSUE_Z])

    def exit_(i):
        return np.array([stitch_x[i], 6.0, _TISSUE_Z])

    # (state, cycle) sequence; state -1 = unlabeled head / tail
    seq = [(0, 0)]
    for i in range(n_cycles):
        seq += [(1, i), (2, i), (3, i), (4, i)]
        if rng.random() < style.pause_rate:
            seq.append((7, i))
        if i < n_cycles - 1:
            seq.append((5, i))
    seq += [(6, n_cycles - 1), (7, n_cycles - 1)]

    def targets(state, i, p):
        """Arm targets (mm), gripper targets and needle holder for a state of cycle i."""
        p1, p2 = p[1], p[2]
        if state == 0:
            t = {1: _REST[1] + [5, -4, 4], 2: needle + [0, 0, -1.5]}
            g, holder = (_CLOSED, _OPEN), 2
        elif state == 1:
            t = {1: exit_(i) + [-10, 10, -8], 2: entry(i) + [0, -4, -6]}
            g, holder = (_OPEN, _CLOSED), 2
        elif state == 2:
            t = {1: p1, 2: exit_(i) + [0, -2, 2]}
            g, holder = (_OPEN, _CLOSED), 2
        elif state == 3:
            t = {1: exit_(i) + [0, 4, -2], 2: p2 + [4, -3, -4]}
            g, holder = (_CLOSED, _OPEN), 1
        elif state == 4:
            t = {1: exit_(i) + [-18, 22, -22], 2: _REST[2] + [-4, -8, 4]}
            g, holder = (_CLOSED, _OPEN), 1
        elif state == 5:
            nx = stitch_x[min(i + 1, n_cycles - 1)]
            t = {1: np.array([nx - 10, 4, 112.0]), 2: np.array([nx + 6, 0, 112.0])}
            g, holder = (_OPEN, _CLOSED), 2
        elif state == 6:
            t = {1: np.array([stitch_x[-1] - 6, 2, 114.0]), 2: np.array([stitch_x[-1] + 6, 2, 114.0])}
            g, holder = (_CLOSED, _CLOSED), 2
        else:
            t = {1: p1 + [-6, 8, -8], 2: p2 + [6, 8, -8]}
            g, holder = (_CLOSED, _CLOSED), None
        for a in (1, 2):
            if not np.array_equal(t[a], p[a]):  # an arm that moves: user offset and jitter
                t[a] = np.asarray(t[a], float) + offset + rng.normal(0, 0.8, 3)
        return t, g, holder

    head = int(rng.uniform(0.3, 1.0) * SOURCE_RATE_HZ)
    tail = int(rng.uniform(0.3, 1.0) * SOURCE_RATE_HZ)
    durations = [max(int(SOURCE_RATE_HZ * 0.6),
                     int(round(rng.gamma(_DURATION_SHAPE, _MEAN_DURATION_S[s] / _DURATION_SHAPE)
                               / style.speed * SOURCE_RATE_HZ))) for s, _ in seq]
    T = head + sum(durations) + tail

    pos = {a: np.repeat(_REST[a][None] + offset * 0.5, T, axis=0) for a in (1, 2)}
    roll = {a: np.full(T, _BASE_ROLL[a]) for a in (1, 2)}
    grip = {1: np.full(T, _CLOSED), 2: np.full(T, _CLOSED)}
    states = np.full(T, UNLABELED, dtype=np.int64)
    cues = np.zeros((T, 2, 3))
    cue_vis = np.zeros((T, 2), dtype=bool)
    stitches = np.zeros(T, dtype=np.int64)
    needle_arm = np.zeros(T, dtype=np.int64)
    moving = np.zeros(T, dtype=bool)
    ev = np.zeros((T, len(EVENT_NAMES)), dtype=np.int8)

    cur = {a: pos[a][0].copy() for a in (1, 2)}
    cur_roll = dict(_BASE_ROLL)
    cur_grip = {1: _CLOSED, 2: _CLOSED}
    done = 0
    holder = 0
    s0 = head
    lead_frames = int(round(cue_lead_s * SOURCE_RATE_HZ))
    for (state, i), L, prev_len in zip(seq, durations, [head] + durations[:-1]):
        tgt, gtgt, new_holder = targets(state, i, cur)
        delay = min(int((style.delay_s + rng.uniform(-0.1, 0.1)) * SOURCE_RATE_HZ), L // 3)
        M = max(3, int(0.75 * (L - delay)))
        tau = np.arange(L)
        mj = _min_jerk((tau - delay) / M)
        grip_u = _min_jerk((tau - delay - 0.7 * M) / (0.3 * M + 1.0))
        seg = slice(s0, s0 + L)
        states[seg] = state
        for k, a in enumerate((1, 2)):
            delta = tgt[a] - cur[a]
            dist = float(np.linalg.norm(delta))
            path = cur[a][None] + delta[None] * mj[:, None]
            if dist > 1e-6:
                n_hat = np.cross(delta, [0.0, 0.0, 1.0])
                if np.linalg.norm(n_hat) > 1e-6:
                    n_hat /= np.linalg.norm(n_hat)
                    path += style.curvature_mm * min(1.0, dist / 20.0) * np.sin(np.pi * mj)[:, None] * n_hat
            if state == 6:  # knot: loops of the left arm around the right
                loop = 5.0 * np.sin(2 * np.pi * 2 * mj)
                path[:, 1] += loop if a == 1 else 0.3 * loop
            if state == 2 and a == 2:  # needle drive: down into tissue and up again
                path[:, 2] += 4.0 * np.sin(np.pi * mj)
            pos[a][seg] = path
            if dist > 2.0:
                # the marker shows from cue_lead_s before the state starts (at most through the
                # previous state) to its end; it draws no random numbers, so only the video changes
                cue = slice(s0 - min(lead_frames, prev_len), s0 + L)
                cues[cue, k] = tgt[a]
                cue_vis[cue, k] = True
                moving[seg] |= (mj > 0) & (mj < 1)
            r_target = _BASE_ROLL[a] + (1.6 if (state == 2 and a == 2) else 0.0)
            roll[a][seg] = cur_roll[a] + (r_target - cur_roll[a]) * mj
            grip[a][seg] = cur_grip[a] + (gtgt[k] - cur_grip[a]) * grip_u
            cur[a], cur_roll[a], cur_grip[a] = path[-1].copy(), r_target, gtgt[k]
        # the needle changes hands when the grasping motion ends (None: nobody grasps)
        if new_holder is not None:
            needle_arm[seg] = np.where(mj < 1.0, holder, new_holder)
            holder = new_holder
        else:
            needle_arm[seg] = holder
        if state == 4:
            stitches[s0 + L:] = done + 1
            done += 1
        # events tied to states
        if state == 7:
            ev[seg, 0] = 1
        if state in (5, 6):
            ev[s0:s0 + min(L, int(0.7 * SOURCE_RATE_HZ)), 1] = 1
        if state == 2:
            ev[seg, 3] = (tau >= delay).astype(np.int8)
        if state == 4:
            ev[seg, 4] = ((mj > 0) & (mj < 1)).astype(np.int8)
        s0 += L
    for a in (1, 2):  # stillness through the tail
        pos[a][s0:] = cur[a]
        roll[a][s0:] = cur_roll[a]
        grip[a][s0:] = cur_grip[a]

    # tremor: AR(1) band-limited noise, added to the commanded path
    from scipy.signal import lfilter  # here, not at the top: scipy.signal takes a second to import
    for a in (1, 2):
        pos[a] = pos[a] + lfilter([1.0], [1.0, -0.8], rng.normal(0.0, style.tremor_mm, (T, 3)), axis=0)
    needle_arm[s0:] = holder

    raw = np.zeros((T, 76))
    vel = {}
    for a in (1, 2):
        v = np.zeros((T, 3))
        v[1:] = np.diff(pos[a], axis=0) / dt
        vel[a] = v
        R = _frame_from_axis(pos[a] - _PORT[a], roll[a])
        w = _rotvec_rates(R, dt)
        for side, scale, c in (("slave", 1.0, 38 + 19 * (a - 1)), ("master", 3.0, 19 * (a - 1))):
            raw[:, c:c + 3] = pos[a] * scale / 1000.0 + (0.0 if side == "slave" else 0.05)
            raw[:, c + 3:c + 12] = R.reshape(T, 9)
            raw[:, c + 12:c + 15] = v * scale / 1000.0
            raw[:, c + 15:c + 18] = w
            raw[:, c + 18] = grip[a]
    speed = np.maximum(np.linalg.norm(vel[1], axis=1), np.linalg.norm(vel[2], axis=1))
    ev[:, 2] = (speed > 15.0).astype(np.int8)
    drop = rng.random(ev.shape) < 0.02
    ev[drop] = 0

    tips = np.stack([pos[1], pos[2]], axis=1)
    scene = Scene(tips=tips, grips=np.stack([grip[1], grip[2]], axis=1), cues=cues,
                  cue_visible=cue_vis, stitches=stitches, stitch_x=stitch_x, needle_arm=needle_arm,
                  needle_home=needle, texture_seed=int(rng.integers(2 ** 31)))
    grs = int(np.clip(round(8 + 16 * (style.speed - 0.75) / 0.55 + rng.normal(0, 2)), 6, 30))
    meta = {"skill": style.skill, "grs": grs, "n_cycles": n_cycles}
    return SimulatedTrial(trial_id, style.user, raw, states, ev, scene, meta)


# --------------------------------------------------------------------------- public API
def simulate(n_users: int = 8, trials_per_user: int = 3, *, seed: int = 0,
             cycles: tuple[int, int] = (3, 4), cue_lead_s: float = CUE_LEAD_S) -> list[SimulatedTrial]:
    """The raw 30 Hz simulation behind :func:`make_synthetic` and ``dvbench data synth``.

    Parameters
    ----------
    n_users : int, default 8
    trials_per_user : int, default 3
    seed : int, default 0
    cycles : (int, int), default (3, 4)
        Range of suture throws per trial.
    cue_lead_s : float, default :data:`CUE_LEAD_S`
        How long before a state starts the marker of each arm's next target appears
        (at most through the previous state). It changes the video only: the
        kinematics, states and events are the same for every value.

    Returns
    -------
    list of SimulatedTrial
    """
    if trials_per_user < 1:
        raise ValueError(f"trials_per_user must be >= 1, got {trials_per_user}")
    if not (1 <= cycles[0] <= cycles[1]):
        raise ValueError(f"cycles must be (min, max) with 1 <= min <= max, got {cycles}")
    if not (np.isfinite(cue_lead_s) and cue_lead_s >= 0):
        raise ValueError(f"cue_lead_s must be a finite number >= 0, got {cue_lead_s}")
    rng = np.random.default_rng(seed)
    styles = _user_styles(rng, n_users)
    out = []
    for style in styles:
        for k in range(1, trials_per_user + 1):
            out.append(_simulate_trial(rng, style, f"{TASK}_{style.user}{k:03d}", tuple(cycles),
                                      float(cue_lead_s)))
    return out


def _to_trial(sim: SimulatedTrial, rotation: str, image_size: int, video: bool) -> Trial:
    kin, targets = convert_raw_kinematics(sim.raw, rotation)
    src = RenderedVideoSource(sim.scene, image_size)
    meta = {"task": TASK, "source": "make_synthetic", **sim.meta, "tooltip_px": src.tooltips()}
    return Trial(trial_id=sim.trial_id, user=sim.user, rate_hz=SOURCE_RATE_HZ, kinematics=kin,
                 kinematic_names=kinematic_names(rotation), targets=targets, target_names=TARGET_NAMES,
                 states=sim.states, events=sim.events, event_names=EVENT_NAMES,
                 video=src if video else None, meta=meta)


def make_synthetic(n_users: int = 8, trials_per_user: int = 3, rate_hz: float | None = 10.0, *,
                   seed: int = 0, image_size: int = 128, video: bool = True,
                   rotation: str = "euler", cycles: tuple[int, int] = (3, 4),
                   cue_lead_s: float = CUE_LEAD_S, name: str = "synthetic") -> TrialSet:
    """The embedded default dataset (see the module docstring for what it simulates).

    Parameters
    ----------
    n_users : int, default 8
        Users ``B`` onward (at most 8).
    trials_per_user : int, default 3
    rate_hz : float or None, default 10.0
        Rate after resampling the 30 Hz simulation (None keeps 30 Hz).
    seed : int, default 0
        Everything is drawn from ``numpy.random.default_rng(seed)``.
    image_size : int, default 128
        Side of the rendered square frames.
    video : bool, default True
        Attach a lazy :class:`RenderedVideoSource` to each trial.
    rotation : str, default "euler"
        Rotation encoding, as in :func:`~dvbase.data.load_jigsaws`.
    cycles : (int, int), default (3, 4)
        Range of suture throws per trial.
    cue_lead_s : float, default :data:`CUE_LEAD_S`
        Seconds before a state starts that its target markers appear (video only).
    name : str, default "synthetic"

    Returns
    -------
    TrialSet
        8 states ``G1``-``G8``, 20 kinematic series, 6 targets (mm), 5 events;
        ``meta["tooltip_px"]`` (n_video_frames, 4) holds ground-truth tool-tip pixels.
    """
    trials = [_to_trial(s, rotation, image_size, video) for s in
              simulate(n_users, trials_per_user, seed=seed, cycles=cycles, cue_lead_s=cue_lead_s)]
    if rate_hz is not None:
        trials = [t.resample(rate_hz) for t in trials]
    return TrialSet(trials, name=name, state_names=STATE_NAMES)


def write_synthetic(out, n_users: int = 8, trials_per_user: int = 3, *, seed: int = 0,
                    image_size: int = 128, video: bool = True, cycles: tuple[int, int] = (3, 4),
                    cue_lead_s: float = CUE_LEAD_S, progress: bool = False) -> Path:
    """Write the synthetic dataset in the JIGSAWS release layout.

    Writes ``<out>/Synthetic/`` with ``kinematics/AllGestures``, ``transcriptions``,
    ``video`` (MJPG AVI, 30 fps), ``meta_file_Synthetic.txt``, ``readme.txt`` (with
    the gesture list the loader reads), and the project's ``events/`` and
    ``tooltips/`` folders. Numbers are written with 17 significant digits so that
    :func:`~dvbase.data.load_jigsaws` returns the same arrays as
    :func:`make_synthetic` with the same arguments.

    Parameters
    ----------
    out : str or Path
        Parent folder; the task folder ``Synthetic`` is made inside it.
    n_users, trials_per_user, seed, cycles, cue_lead_s
        As for :func:`make_synthetic`.
    image_size : int, default 128
        Side of the video frames.
    video : bool, default True
        Write the videos (the slow part: about half a second per trial).
    progress : bool, default False
        A tqdm bar over the trials.

    Returns
    -------
    Path
        The task folder.
    """
    import cv2

    root = Path(os.fspath(out)) / TASK
    for sub in ("kinematics/AllGestures", "transcriptions", "video", "events", "tooltips"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    sims = simulate(n_users, trials_per_user, seed=seed, cycles=cycles, cue_lead_s=cue_lead_s)
    meta_lines = []
    items = sims
    if progress:
        from tqdm import tqdm
        items = tqdm(sims, desc="writing trials", unit="trial")
    for sim in items:
        tid = sim.trial_id
        np.savetxt(root / "kinematics" / "AllGestures" / f"{tid}.txt", sim.raw, fmt="%.17g")
        lines = []
        s = sim.states
        change = np.flatnonzero(np.diff(s)) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [len(s)]])
        for a, b in zip(starts, ends):
            if s[a] != UNLABELED:
                lines.append(f"{a + 1} {b} {STATE_NAMES[s[a]]} \r\n")
        (root / "transcriptions" / f"{tid}.txt").write_bytes("".join(lines).encode())
        with open(root / "events" / f"{tid}.txt", "w") as f:
            f.write("# " + " ".join(EVENT_NAMES) + "\n")
            np.savetxt(f, sim.events, fmt="%d")
        src = RenderedVideoSource(sim.scene, image_size)
        with open(root / "tooltips" / f"{tid}.txt", "w") as f:
            f.write("# u1 v1 u2 v2\n")
            np.savetxt(f, src.tooltips(), fmt="%.17g")
        if video:
            path = str(root / "video" / f"{tid}_capture1.avi")
            writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), SOURCE_RATE_HZ,
                                     (image_size, image_size))
            if not writer.isOpened():
                raise RuntimeError(f"OpenCV cannot write MJPG video to {path}")
            for i in range(src.n_frames):
                writer.write(cv2.cvtColor(src.read(i), cv2.COLOR_RGB2BGR))
            writer.release()
        parts = " ".join(str(int(np.clip(round(sim.meta["grs"] / 5), 1, 5))) for _ in range(6))
        meta_lines.append(f"{tid}\t\t{sim.meta['skill']}\t{sim.meta['grs']}\t\t{parts}\r\n")
    (root / f"meta_file_{TASK}.txt").write_bytes("".join(meta_lines).encode())
    readme = ["Synthetic suturing-like task written by dvbench data synth (dvbase.data.synthetic).",
              f"seed {seed}, {n_users} users, {trials_per_user} trials per user, {image_size}x{image_size} video",
              "", "Gesture used in each task:",
              f"{TASK}: " + ", ".join(str(i) for i in range(1, 9)), ""]
    readme += [f"{k}: {v}" for k, v in STATE_DESCRIPTIONS.items()]
    (root / "readme.txt").write_text("\n".join(readme) + "\n")
    return root
