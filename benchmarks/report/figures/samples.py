"""The run's prediction samples, the dataset's state vocabulary and the state strip they draw (fig6).

The samples come from ``samples/<method>/<fold>.npz``, written by each job for the
first trial of its held-out user; the figures use the run's first fold that has
them (:func:`load_samples`). Only :func:`fig_state_strip` draws (matplotlib).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...results import sample_path
from .plotting import legend_below

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def load_samples(out: Path, manifest: dict, methods) -> tuple[str | None, dict]:
    """``(fold, {method: arrays})`` of the run's first fold that has samples.

    A method trained once per seed (``--seeds``) shows its first seed's sample.

    Parameters
    ----------
    out : Path
        The results folder.
    manifest : dict
    methods : list of str
    """
    for fold in manifest.get("folds", []):
        found = {}
        for m in methods:
            path = sample_path(out, manifest, m, fold)
            if path.exists():
                with np.load(path, allow_pickle=False) as z:
                    found[m] = {k: z[k] for k in z.files}
        if found:
            return fold, found
    return None, {}


JIGSAWS_GESTURES = {
    "G1": "reaching for needle with right hand",
    "G2": "positioning needle",
    "G3": "pushing needle through tissue",
    "G4": "transferring needle from left to right",
    "G5": "moving to center with needle in grip",
    "G6": "pulling suture with left hand",
    "G7": "pulling suture with right hand",
    "G8": "orienting needle",
    "G9": "using right hand to help tighten suture",
    "G10": "loosening more suture",
    "G11": "dropping suture at end and moving to end points",
    "G12": "reaching for needle with left hand",
    "G13": "making C loop around right hand",
    "G14": "reaching for suture with right hand",
    "G15": "pulling suture with both hands",
}
"""The JIGSAWS gesture vocabulary (Gao et al. 2014, Table 1 and the release's readme)."""
_VOCABULARY_LINE = re.compile(r"\s*(G\d+)\s*[:=.\-\u2013\t ]\s*([A-Za-z].*?)\s*")
_README_NAMES = ("readme.txt", "README.txt", "README.md", "readme.md", "gestures.txt", "vocabulary.txt")


def _read_vocabulary(folder: Path) -> dict:
    """``{Gk: description}`` from the first readme of ``folder`` (or its parent) that lists gestures."""
    for where in (folder, folder.parent):
        for name in _README_NAMES:
            path = where / name
            if not path.is_file():
                continue
            found = {}
            for line in path.read_text(errors="replace").splitlines():
                m = _VOCABULARY_LINE.fullmatch(line)
                if m and not re.match(r"G\d+\b", m.group(2)):
                    found.setdefault(m.group(1), m.group(2))
            if found:
                return found
    return {}


def state_vocabulary(manifest: dict) -> dict:
    """``{state name: description}`` of the run's dataset, as far as it is known.

    The synthetic dataset's :data:`dvbase.data.synthetic.STATE_DESCRIPTIONS`; for a
    JIGSAWS copy (``jigsaws:PATH``) the gesture lines (``G1 reaching for ...`` or
    ``G1: ...``) of a readme in its folder or the folder above (``dvbench data synth``
    writes them; the full JIGSAWS release has them), else the JIGSAWS vocabulary
    :data:`JIGSAWS_GESTURES`; otherwise none.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json`` (its ``dataset``: ``spec``, ``state_names``).
    """
    ds = manifest.get("dataset", {})
    names = [str(n) for n in ds.get("state_names", [])]
    spec = str(ds.get("spec") or "")
    vocabulary: dict = {}
    if spec == "synthetic":
        from dvbase.data.synthetic import STATE_DESCRIPTIONS

        vocabulary = dict(STATE_DESCRIPTIONS)
    elif spec.startswith("jigsaws:") or ds.get("name", "").startswith("jigsaws"):
        kind, _, path = spec.partition(":")
        if kind == "jigsaws" and path:
            try:
                vocabulary = _read_vocabulary(Path(path).expanduser())
            except OSError:
                vocabulary = {}
        if not vocabulary and all(re.fullmatch(r"G\d+", n) for n in names):
            vocabulary = dict(JIGSAWS_GESTURES)
    return {n: vocabulary[n] for n in names if n in vocabulary}


def fig_state_strip(samples: dict, fold: str, manifest, methods) -> Figure | None:
    """Rows: the true states, then each method's states predicted 1 s ahead (or recognised).

    The legend names the states by the dataset's vocabulary (:func:`state_vocabulary`,
    e.g. "G1 reaching for needle with right hand") and says what white is: the
    rows with no forecast yet (the first ``t_obs`` rows and the steps ahead; the
    time axis starts at the trial's start) and unlabeled frames.

    Parameters
    ----------
    samples : dict of str to dict
        Per method, the arrays of :func:`benchmarks.run.jobs.prediction_sample`.
    fold : str
        The held-out user the samples come from.
    manifest : dict
    methods : list of str
    """
    rows = []
    truth = {}
    for m in methods:
        s = samples.get(m, {})
        if "state_pred" in s:
            rows.append((f"{m} ({float(s['state_step']) / float(s['rate_hz']):g} s ahead)", s["state_t"],
                         s["state_pred"]))
            truth.update(zip(s["state_t"].tolist(), s["state_true"].tolist()))
        if "estimate_pred" in s:
            rows.append((f"{m} (recognition)", s["estimate_t"], s["estimate_pred"]))
            truth.update(zip(s["estimate_t"].tolist(), s["estimate_true"].tolist()))
    if not rows:
        return None
    names = [str(n) for n in manifest.get("dataset", {}).get("state_names", [])]
    K = max(len(names), 1 + max(int(np.max(r[2])) for r in rows), 1 + max(truth.values(), default=0))
    names += [str(k) for k in range(len(names), K)]
    vocabulary = state_vocabulary(manifest)
    t_all = np.array(sorted(truth))
    t1 = int(t_all.max())
    rate = float(next(iter(samples.values()))["rate_hz"])
    strips = [("truth", t_all, np.array([truth[t] for t in t_all]))] + rows
    img = np.full((len(strips), t1 + 1), np.nan)  # from the trial's first row: before any forecast, white
    for i, (_, t, lab) in enumerate(strips):
        lab = np.asarray(lab, dtype=float)
        lab[lab < 0] = np.nan  # unlabeled
        img[i, np.asarray(t)] = lab
    from matplotlib import colormaps
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    colours = list(colormaps["tab10" if K <= 10 else "tab20"].colors)[:K]  # one hue per state
    cmap = ListedColormap(colours).with_extremes(bad="white")
    fig = Figure(figsize=(11, 0.45 * len(strips) + 1.8))
    ax = fig.subplots()
    ax.imshow(np.ma.masked_invalid(img), aspect="auto", interpolation="nearest", cmap=cmap,
              norm=BoundaryNorm(np.arange(K + 1) - 0.5, K),
              extent=(0.0, (t1 + 1) / rate, len(strips) - 0.5, -0.5))
    ax.set_yticks(range(len(strips)), [s[0] for s in strips], fontsize=8)
    ax.set_xlabel("time in trial (s)")
    trial = str(next(iter(samples.values()))["trial_id"])
    ax.set_title(f"Predicted vs true states, trial {trial} (held-out user {fold})", fontsize=10)
    present = sorted({int(v) for v in np.unique(img[np.isfinite(img)])})
    labels = [f"{names[k]} {vocabulary[names[k]]}" if names[k] in vocabulary else names[k] for k in present]
    handles = [Patch(color=colours[k]) for k in present]
    first = min(int(np.min(t)) for _, t, _ in rows)
    ends_early = any(int(np.max(t)) < t1 for _, t, _ in rows)  # a recognition row: no window past the last
    gaps = []
    if first > 0 or any(np.isnan(img[i]).any() for i in range(1, len(strips))):
        parts = [f"the first {first / rate:g} s"] * (first > 0) + ["after the last window"] * ends_early
        gaps.append(("no forecast" if ends_early else "no forecast yet") + (f" ({'; '.join(parts)})" if parts else ""))
    truth_row = img[0, int(t_all.min()):]
    if np.isnan(truth_row).any():
        gaps.append("unlabeled frame")
    if gaps:
        handles.append(Patch(facecolor="white", edgecolor="0.4", lw=0.8))
        labels.append("white: " + " / ".join(gaps))
    ax.set_xlim(0.0, (t1 + 1) / rate)
    legend_below(fig, handles, labels, ncol=3 if vocabulary else 11)
    return fig
