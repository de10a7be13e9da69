"""Loader for the JIGSAWS release layout (Gao et al. 2014).

Layout of one task folder (``Suturing``, ``Knot_Tying`` or ``Needle_Passing``)::

    kinematics/AllGestures/<Task>_<User><NNN>.txt   76 whitespace columns, 30 Hz, metres
    transcriptions/<Task>_<User><NNN>.txt           "start end Gk", 1-based inclusive frames
    video/<Task>_<User><NNN>_capture1.avi           left endoscope camera, 30 fps
    meta_file_<Task>.txt                            skill level, GRS total and its six parts

and two optional folders this project adds (``dvbench data synth`` writes them):
``events/<trial>.txt`` (a ``# name ...`` header, then one row of 0/1 per kinematics
row) and ``tooltips/<trial>.txt`` (a ``# u1 v1 u2 v2`` header, then the ground-truth
tool-tip pixels of each video frame).

Targets are the slave (patient-side) tool-tip positions, columns 39-41 and 58-60
(1-based), converted from m to mm; the inputs are, per slave arm, the rotation,
linear velocity (m/s -> mm/s), rotational velocity and gripper angle: 20 series
with Euler angles (see :func:`convert_raw_kinematics` for the other encodings).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .errors import DataFormatError, report_quirk
from .trial import UNLABELED, Trial, TrialSet
from .video import VideoFileSource

N_COLUMNS = 76
SOURCE_RATE_HZ = 30.0

_ARM_FIELDS = (["x", "y", "z"] + [f"R{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
               + ["vx", "vy", "vz", "wx", "wy", "wz", "gripper"])
COLUMN_NAMES = tuple(f"{side}_{arm}_{f}" for side in ("master", "slave")
                     for arm in ("left", "right") for f in _ARM_FIELDS)
"""The 76 kinematics columns in file order (``slave_left_x`` is column 39, 1-based)."""

SLAVE_BLOCKS = {1: 38, 2: 57}
"""0-based first column of each slave arm's 19-column block (arm 1 = left)."""

TASK_GESTURES = {
    "Suturing": (1, 2, 3, 4, 5, 6, 8, 9, 10, 11),
    "Knot_Tying": (1, 11, 12, 13, 14, 15),
    "Needle_Passing": (1, 2, 3, 4, 5, 6, 8, 11),
}
"""Gestures used in each JIGSAWS task (the release's readme.txt); G7 never occurs."""

ROTATIONS = ("euler", "sincos", "6d", "matrix")
TARGET_NAMES = ("x1", "y1", "z1", "x2", "y2", "z2")

_TRIAL_RE = re.compile(r"^(?P<task>.+)_(?P<user>[A-Za-z]+)(?P<rep>\d{3})$")


# --------------------------------------------------------------------------- columns
def kinematic_names(rotation: str = "euler") -> tuple:
    """Names of the input series :func:`convert_raw_kinematics` returns."""
    rot = {"euler": ["ex", "ey", "ez"],
           "sincos": ["sin_ex", "cos_ex", "sin_ey", "cos_ey", "sin_ez", "cos_ez"],
           "6d": ["r11", "r21", "r31", "r12", "r22", "r32"],
           "matrix": [f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]}
    if rotation not in rot:
        raise ValueError(f"rotation must be one of {ROTATIONS}, got {rotation!r}")
    names = []
    for arm in (1, 2):
        names += [f"{n}{arm}" for n in rot[rotation]]
        names += [f"{n}{arm}" for n in ("vx", "vy", "vz", "wx", "wy", "wz", "grip")]
    return tuple(names)


EULER_NAME = re.compile(r"^e[xyz]\d*$")
"""Kinematic names of Euler angles (``rotation="euler"`` gives ``ex1`` ... ``ez2``)."""


def angle_columns(names) -> list[int]:
    """Indices of the Euler-angle columns among kinematic ``names``."""
    return [i for i, n in enumerate(names) if EULER_NAME.match(n)]


def convert_raw_kinematics(raw: np.ndarray, rotation: str = "euler"):
    """The paper's inputs and targets from the 76 raw columns.

    Parameters
    ----------
    raw : ndarray, shape (T, 76)
        A JIGSAWS kinematics file (positions in m, velocities in m/s).
    rotation : {"euler", "sincos", "6d", "matrix"}, default "euler"
        How each slave arm's 3x3 rotation matrix (row-major in the file) is encoded:
        ``euler`` = extrinsic x-y-z angles in rad (3 series, the paper's choice; they
        wrap at +-pi), ``sincos`` = sine and cosine of those angles (6, continuous),
        ``6d`` = the first two columns of the matrix (6, continuous; Zhou et al. 2019),
        ``matrix`` = all nine entries.

    Returns
    -------
    kinematics : ndarray, shape (T, l)
        Per arm: rotation, linear velocity (mm/s), rotational velocity (rad/s),
        gripper angle (rad); l = 20 for ``euler``.
    targets : ndarray, shape (T, 6)
        Slave tool-tip positions x1, y1, z1, x2, y2, z2 in mm.
    """
    from scipy.spatial.transform import Rotation

    raw = np.asarray(raw, dtype=np.float64)
    if raw.ndim != 2 or raw.shape[1] != N_COLUMNS:
        raise ValueError(f"raw kinematics must have shape (T, {N_COLUMNS}), got {raw.shape}")
    names = kinematic_names(rotation)  # validates rotation
    T = raw.shape[0]
    cols, targets = [], []
    for arm, c in SLAVE_BLOCKS.items():
        targets.append(raw[:, c:c + 3] * 1000.0)
        R = raw[:, c + 3:c + 12].reshape(T, 3, 3)
        if rotation == "matrix":
            rot = R.reshape(T, 9)
        elif rotation == "6d":
            rot = np.concatenate([R[:, :, 0], R[:, :, 1]], axis=1)
        else:
            eul = Rotation.from_matrix(R).as_euler("xyz") if T else np.empty((0, 3))
            rot = eul if rotation == "euler" else np.stack(
                [f(eul[:, i]) for i in range(3) for f in (np.sin, np.cos)], axis=1)
        cols += [rot, raw[:, c + 12:c + 15] * 1000.0, raw[:, c + 15:c + 18], raw[:, c + 18:c + 19]]
    kin = np.concatenate(cols, axis=1)
    assert kin.shape[1] == len(names)
    return kin, np.concatenate(targets, axis=1)


# --------------------------------------------------------------------------- parsers
def _number_error(path, lineno, tokens, trial):
    for j, tok in enumerate(tokens):
        try:
            v = float(tok)
        except ValueError:
            raise DataFormatError(f"{tok!r} is not a number", path=path, line=lineno,
                                  field=f"{j + 1} ({COLUMN_NAMES[j]})", trial=trial) from None
        if not np.isfinite(v):
            raise DataFormatError(f"{tok!r} is not a finite number", path=path, line=lineno,
                                  field=f"{j + 1} ({COLUMN_NAMES[j]})", trial=trial)


def parse_kinematics(text: str, *, path="<text>", trial=None, strict: bool = False,
                     quirks: list | None = None) -> np.ndarray:
    """Parse a JIGSAWS kinematics file's text.

    Parameters
    ----------
    text : str
    path, trial : str, optional
        For messages.
    strict : bool, default False
        Raise on a truncated last row instead of dropping it with a warning.
    quirks : list, optional
        Where what was dropped is recorded.

    Returns
    -------
    ndarray, shape (T, 76)

    Raises
    ------
    DataFormatError
        An empty file, a row with the wrong number of columns (other than a
        truncated last row when not strict), or a field that is not a finite number;
        the message names the file, line and column.
    """
    lines = text.splitlines()
    # Trailing blank lines are not rows; blank lines inside the file are.
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise DataFormatError("empty kinematics file", path=path, trial=trial)
    last = lines[-1].split()
    if len(last) < N_COLUMNS and len(lines) > 1:
        report_quirk(f"truncated last row ({len(last)} of {N_COLUMNS} fields): dropped",
                     strict=strict, quirks=quirks, path=path, line=len(lines), trial=trial)
        lines = lines[:-1]
    try:
        flat = np.array(" ".join(lines).split(), dtype=np.float64)
    except ValueError:
        flat = None
    ok = flat is not None and flat.size == len(lines) * N_COLUMNS and np.isfinite(flat).all()
    if ok:
        raw = flat.reshape(len(lines), N_COLUMNS)
        # Equal totals can hide a short row next to a long one: check each row.
        counts = np.fromiter((len(ln.split()) for ln in lines), dtype=np.int64, count=len(lines))
        if np.all(counts == N_COLUMNS):
            return raw
    for i, ln in enumerate(lines, start=1):
        tokens = ln.split()
        if len(tokens) != N_COLUMNS:
            raise DataFormatError(f"{len(tokens)} fields, expected {N_COLUMNS}", path=path, line=i,
                                  trial=trial)
        _number_error(path, i, tokens, trial)
    raise AssertionError("a parse failure was not located")  # pragma: no cover


def parse_transcription(text: str, n_rows: int, gestures: dict, *, path="<text>", trial=None,
                        strict: bool = False, quirks: list | None = None) -> np.ndarray:
    """Per-row states from a transcription's ``start end Gk`` lines.

    Parameters
    ----------
    text : str
    n_rows : int
        Rows of the trial's kinematics (frames are 1-based and inclusive).
    gestures : dict of str to int
        Label (``"G1"``) to state index.
    path, trial : str, optional
        For messages.
    strict : bool, default False
        Raise on a bad line or segment instead of warning and leaving its frames
        unlabeled (a segment past the end is clipped to the last row instead).
    quirks : list, optional
        Where each quirk met is recorded.

    Returns
    -------
    ndarray of int, shape (n_rows,)
        State index per row, ``-1`` where no segment covers the row.

    Raises
    ------
    DataFormatError
        (strict) a line without three fields, a frame that is not an integer,
        a reversed or overlapping segment, an unknown label, a segment past the end.
    """
    states = np.full(n_rows, UNLABELED, dtype=np.int64)
    segs = []
    for i, ln in enumerate(text.splitlines(), start=1):
        tokens = ln.split()
        if not tokens:
            continue
        where = dict(path=path, line=i, trial=trial)
        if len(tokens) != 3:
            report_quirk(f"{len(tokens)} fields, expected 'start end label': line ignored",
                         strict=strict, quirks=quirks, **where)
            continue
        try:
            start, end = int(tokens[0]), int(tokens[1])
        except ValueError:
            report_quirk(f"frames {tokens[0]!r} {tokens[1]!r} are not integers: line ignored",
                         strict=strict, quirks=quirks, field="start/end", **where)
            continue
        label = tokens[2]
        if label not in gestures:
            report_quirk(f"unknown gesture label {label!r} (known: {', '.join(gestures)}): "
                         "frames left unlabeled", strict=strict, quirks=quirks, field="label", **where)
            continue
        if start < 1 or end < start:
            report_quirk(f"reversed or empty segment {start}-{end}: frames left unlabeled",
                         strict=strict, quirks=quirks, field="start/end", **where)
            continue
        if end > n_rows:
            report_quirk(f"segment {start}-{end} ends past the last kinematics row {n_rows}: clipped",
                         strict=strict, quirks=quirks, field="end", **where)
            end = n_rows
            if start > n_rows:
                continue
        segs.append((start, end, gestures[label], i))
    segs.sort()
    prev_end = 0
    for start, end, k, i in segs:
        if start <= prev_end:
            report_quirk(f"segment {start}-{end} overlaps the one ending at {prev_end}: "
                         "overlap kept with the earlier label", strict=strict, quirks=quirks,
                         path=path, line=i, field="start", trial=trial)
            start = prev_end + 1
            if start > end:
                continue
        states[start - 1:end] = k
        prev_end = end
    return states


def parse_meta_file(text: str, *, path="<text>", strict=False, quirks=None) -> dict:
    """Skill level and GRS per trial from ``meta_file_<Task>.txt``.

    Parameters
    ----------
    text : str
        The file's text: per line the trial, skill, GRS total and its six parts.
    path : str, optional
        For messages.
    strict : bool, default False
        Raise on a malformed line instead of warning and ignoring it.
    quirks : list, optional
        Where each ignored line is recorded.

    Returns
    -------
    dict of str to dict
        ``trial -> {"skill": "N"|"I"|"E", "grs": int, "grs_parts": [6 ints]}``.
    """
    out = {}
    for i, ln in enumerate(text.splitlines(), start=1):
        tokens = ln.split()
        if not tokens:
            continue
        try:
            if len(tokens) != 9:
                raise ValueError(f"{len(tokens)} fields, expected 9")
            out[tokens[0]] = {"skill": tokens[1], "grs": int(tokens[2]),
                              "grs_parts": [int(x) for x in tokens[3:]]}
        except ValueError as e:
            report_quirk(f"{e}: line ignored", strict=strict, quirks=quirks, path=path, line=i)
    return out


def _read_table_file(path: Path, trial, what):
    """A ``# name ...`` header and whitespace rows (events/, tooltips/)."""
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("#"):
        raise DataFormatError(f"{what} file needs a '# name ...' header line", path=path, trial=trial)
    names = lines[0][1:].split()
    rows = []
    for i, ln in enumerate(lines[1:], start=2):
        tokens = ln.split()
        if len(tokens) != len(names):
            raise DataFormatError(f"{len(tokens)} fields, expected {len(names)}", path=path, line=i,
                                  trial=trial)
        try:
            rows.append([float(x) for x in tokens])
        except ValueError:
            raise DataFormatError("a field is not a number", path=path, line=i, trial=trial) from None
    return names, np.array(rows, dtype=np.float64).reshape(-1, len(names))


# --------------------------------------------------------------------------- layout
def _find_task_dir(root: Path, task: str | None):
    if not root.is_dir():
        raise DataFormatError("JIGSAWS folder does not exist", path=root)
    if (root / "kinematics").is_dir() or (root / "transcriptions").is_dir():
        task_dir = root
    elif task is not None and (root / task).is_dir():
        task_dir = root / task
    else:
        tasks = sorted(p.name for p in root.iterdir() if (p / "kinematics").is_dir())
        if len(tasks) == 1 and task is None:
            task_dir = root / tasks[0]
        else:
            raise DataFormatError(
                "not a JIGSAWS task folder (no kinematics/ or transcriptions/); "
                + (f"task folders here: {tasks}, pass task=" if tasks else "expected e.g. JIGSAWS/Suturing"),
                path=root)
    if task is None:
        metas = sorted(task_dir.glob("meta_file_*.txt"))
        if metas:
            task = metas[0].stem[len("meta_file_"):]
        else:
            prefixes = {m.group("task") for p in task_dir.glob("*/**/*.txt")
                        if (m := _TRIAL_RE.match(p.stem))}
            task = sorted(prefixes)[0] if len(prefixes) == 1 else task_dir.name
    return task_dir, task


def task_folders(root) -> tuple:
    """The JIGSAWS task folders directly inside ``root`` (the release's ``JIGSAWS/`` folder).

    A task folder is one with ``kinematics/AllGestures``; ``root`` that is a task
    folder itself holds none.

    Parameters
    ----------
    root : str or Path

    Returns
    -------
    tuple of str
        Folder names, sorted (``("Knot_Tying", "Needle_Passing", "Suturing")``).
    """
    root = Path(os.path.expanduser(os.fspath(root)))
    if not root.is_dir() or (root / "kinematics").is_dir():
        return ()
    return tuple(sorted(p.name for p in root.iterdir() if (p / "kinematics" / "AllGestures").is_dir()))


def _norm(s: str) -> str:
    return s.replace("_", "").replace(" ", "").lower()


def _task_gestures(task_dir: Path, task: str, label_files) -> tuple:
    for name, ids in TASK_GESTURES.items():
        if _norm(name) == _norm(task):
            return tuple(f"G{i}" for i in ids)
    readme = task_dir / "readme.txt"
    if readme.is_file():
        for ln in readme.read_text(errors="replace").splitlines():
            head, _, rest = ln.partition(":")
            if _norm(head) == _norm(task) and rest.strip():
                ids = [int(x) for x in re.findall(r"\d+", rest)]
                return tuple(f"G{i}" for i in ids)
    found = set()
    for p in label_files:
        found |= set(re.findall(r"\bG(\d+)\b", p.read_text(errors="replace")))
    return tuple(f"G{i}" for i in sorted(int(x) for x in found))


def load_jigsaws(root, task: str | None = None, rate_hz: float | None = 10.0, *,
                 rotation: str = "euler", users=None, video: bool = True,
                 video_tolerance: int = 30, strict: bool = False, name: str | None = None) -> TrialSet:
    """Load one task of a JIGSAWS copy.

    Parameters
    ----------
    root : str or Path
        The task folder (``.../JIGSAWS/Suturing``) or the folder holding it.
    task : str, optional
        ``"Suturing"``, ``"Knot_Tying"`` or ``"Needle_Passing"`` (or the name of a
        task written by ``dvbench data synth``); inferred from the folder when None.
    rate_hz : float or None, default 10.0
        Resample by keeping every k-th row (30 Hz -> 10 Hz keeps every third), so row
        k still names its video frame; None keeps 30 Hz.
    rotation : {"euler", "sincos", "6d", "matrix"}, default "euler"
        Rotation encoding, see :func:`convert_raw_kinematics`.
    users : sequence of str, optional
        Load only these users.
    video : bool, default True
        Attach each trial's ``capture1`` video as a lazy :class:`VideoFileSource`.
    video_tolerance : int, default 30
        Frames by which video and kinematics lengths may differ (1 s at 30 Hz).
    strict : bool, default False
        Raise :class:`DataFormatError` on every quirk instead of warning (with
        :class:`DataQuirkWarning`) and skipping the trial, leaving it unlabeled,
        or dropping its video.
    name : str, optional
        Dataset name; ``jigsaws-<task>`` by default.

    Returns
    -------
    TrialSet
        Targets (T, 6) in mm, kinematics (T, 20) for Euler angles, states indexing
        the task's gestures (Suturing: G1-G6, G8-G11), -1 where unlabeled; ``meta``
        holds task, skill, GRS, source files and the trial's quirks.

    Notes
    -----
    Quirks of real copies handled by default: a trial without kinematics (skipped,
    warned), a trial without transcription (kept unlabeled, warned), unlabeled head
    and tail frames (-1, noted), a video a few frames longer than the kinematics
    (row i is frame i, noted), a video that cannot be opened or is more than
    ``video_tolerance`` frames shorter (video dropped, warned).
    """
    root = Path(os.path.expanduser(os.fspath(root)))
    task_dir, task = _find_task_dir(root, task)
    kin_dir = task_dir / "kinematics" / "AllGestures"
    lab_dir = task_dir / "transcriptions"
    vid_dir = task_dir / "video"
    if not kin_dir.is_dir():
        raise DataFormatError("missing folder kinematics/AllGestures", path=task_dir)
    quirks: list[str] = []

    kin_files = {p.stem: p for p in kin_dir.glob(f"{task}_*.txt")}
    lab_files = {p.stem: p for p in lab_dir.glob(f"{task}_*.txt")} if lab_dir.is_dir() else {}
    if not lab_dir.is_dir():
        report_quirk("missing folder transcriptions: every trial unlabeled", strict=strict,
                     quirks=quirks, path=task_dir)
    vid_files = ({p.name[:-len("_capture1.avi")]: p for p in vid_dir.glob(f"{task}_*_capture1.avi")}
                 if vid_dir.is_dir() else {})
    if not kin_files:
        raise DataFormatError(f"no {task}_*.txt kinematics files", path=kin_dir)
    gestures = _task_gestures(task_dir, task, lab_files.values())
    gesture_index = {g: i for i, g in enumerate(gestures)}

    meta_path = task_dir / f"meta_file_{task}.txt"
    meta_rows = {}
    if meta_path.is_file():
        meta_rows = parse_meta_file(meta_path.read_text(errors="replace"), path=meta_path,
                                    strict=strict, quirks=quirks)

    wanted = None if users is None else ({users} if isinstance(users, str) else set(users))
    all_ids = sorted(set(kin_files) | set(lab_files) | set(vid_files))
    trials = []
    for tid in all_ids:
        m = _TRIAL_RE.match(tid)
        if not m:
            report_quirk("file name is not <Task>_<User><NNN>: skipped", strict=strict, quirks=quirks,
                         trial=tid)
            continue
        user = m.group("user")
        if wanted is not None and user not in wanted:
            continue
        if tid not in kin_files:
            report_quirk("no kinematics file (has "
                         + " and ".join(x for x, d in (("transcription", lab_files), ("video", vid_files))
                                        if tid in d) + "): skipped",
                         strict=strict, quirks=quirks, path=kin_dir / f"{tid}.txt", trial=tid)
            continue
        tq: list[str] = []
        try:
            trial = _load_trial(tid, user, task, kin_files[tid], lab_files.get(tid),
                                vid_files.get(tid) if video else None, gesture_index, rotation,
                                meta_rows.get(tid, {}), task_dir, video_tolerance, strict, tq)
        except DataFormatError as e:
            if strict:
                raise
            report_quirk(f"{e.reason}: trial skipped", strict=False, quirks=quirks, path=e.path,
                         line=e.line, field=e.field, trial=tid)
            continue
        quirks.extend(tq)
        if rate_hz is not None:
            trial = trial.resample(rate_hz)
        trials.append(trial)
    if not trials:
        skips = [q for q in quirks if q.endswith("skipped")] or quirks
        why = f" ({skips[0]})" if skips else ""
        raise DataFormatError("no trial could be loaded" + (f" for users {sorted(wanted)}" if wanted else "") + why,
                              path=task_dir)
    return TrialSet(trials, name=name or f"jigsaws-{task.lower()}", state_names=gestures, quirks=quirks)


def _load_trial(tid, user, task, kin_path, lab_path, vid_path, gesture_index, rotation, meta_row,
                task_dir, video_tolerance, strict, quirks) -> Trial:
    raw = parse_kinematics(kin_path.read_text(errors="replace"), path=kin_path, trial=tid,
                           strict=strict, quirks=quirks)
    n = raw.shape[0]
    kin, targets = convert_raw_kinematics(raw, rotation)
    if lab_path is None:
        report_quirk("no transcription: kept unlabeled", strict=strict, quirks=quirks, trial=tid)
        states = np.full(n, UNLABELED, dtype=np.int64)
    else:
        states = parse_transcription(lab_path.read_text(errors="replace"), n, gesture_index,
                                     path=lab_path, trial=tid, strict=strict, quirks=quirks)
        # unlabeled head and tail frames are normal in JIGSAWS (state -1, not warned)
        if not (states != UNLABELED).any():
            report_quirk("transcription labels no frame: kept unlabeled", strict=strict, quirks=quirks,
                         path=lab_path, trial=tid)

    events = event_names = None
    ev_path = task_dir / "events" / f"{tid}.txt"
    if ev_path.is_file():
        event_names, ev = _read_table_file(ev_path, tid, "events")
        if ev.shape[0] != n:
            raise DataFormatError(f"{ev.shape[0]} event rows for {n} kinematics rows", path=ev_path,
                                  trial=tid)
        if not np.isin(ev, (0, 1)).all():
            raise DataFormatError("event values must be 0 or 1", path=ev_path, trial=tid)
        events = ev.astype(np.int8)

    meta = {"task": task, "source": str(kin_path), **meta_row}
    tip_path = task_dir / "tooltips" / f"{tid}.txt"
    if tip_path.is_file():
        meta["tooltip_px"] = _read_table_file(tip_path, tid, "tooltips")[1]

    source = None
    if vid_path is not None:
        try:
            source = VideoFileSource(vid_path)
        except DataFormatError as e:
            report_quirk(f"{e.reason}: video dropped", strict=strict, quirks=quirks, path=vid_path,
                         trial=tid)
        if source is not None:
            diff = source.n_frames - n
            if diff < -video_tolerance:
                report_quirk(f"video has {source.n_frames} frames, {-diff} fewer than the {n} kinematics "
                             f"rows (tolerance {video_tolerance}): video dropped", strict=strict,
                             quirks=quirks, path=vid_path, trial=tid)
                source = None
            elif diff > video_tolerance:
                report_quirk(f"video has {source.n_frames} frames, {diff} more than the {n} kinematics "
                             f"rows (tolerance {video_tolerance}): kinematics may be cut short; "
                             "row i kept as frame i", strict=strict, quirks=quirks, path=vid_path,
                             trial=tid)
            elif diff < 0:
                # Every row must name a frame that exists, so the rows without one go.
                quirks.append(f"trial {tid}: video has {-diff} fewer frames than the {n} kinematics rows: "
                              f"the last {-diff} rows dropped")
                n = source.n_frames
                kin, targets, states = kin[:n], targets[:n], states[:n]
                events = None if events is None else events[:n]
        if source is not None:
            # a few more video frames than rows is normal (row i is frame i): not warned
            meta["video_path"] = str(vid_path)
    meta["quirks"] = list(quirks)
    return Trial(trial_id=tid, user=user, rate_hz=SOURCE_RATE_HZ, kinematics=kin,
                 kinematic_names=kinematic_names(rotation), targets=targets, target_names=TARGET_NAMES,
                 states=states, events=events, event_names=event_names, video=source, meta=meta)
