"""The summary's closing glossary: what each column, mark and metric of the report means."""

from __future__ import annotations

import re

from . import paper
from ..results import is_oracle
from .tables import NO_SPREAD


GLOSSARY = (
    (r"\| x1 \|", "x1, y1, z1, x2, y2, z2",
     "the camera-frame coordinates of arm 1's and arm 2's end-effector (the tool tip), in mm; a cell is the "
     "error in that coordinate."),
    (r"\| d1 \|", "d1, d2",
     "the distance of arm k's end-effector from the camera (the norm of its camera-frame position); a cell is "
     "the error in that distance, predicted minus true, not the 3-D position error."),
    (r"mean x,y,z", "mean x,y,z",
     "per fold, the mean of the six coordinate cells x1..z2 (d1, d2 left out), then over folds like any cell; "
     "for MAE and RMSE only (the MAPE of a coordinate that passes near 0 would swamp it)."),
    (r"Trajectory MAE", "MAE, RMSE",
     "mean absolute error and root mean squared error over the held-out user's frames at that horizon, in mm; "
     "RMSE weighs large misses more."),
    (r"Trajectory MAE", "MAPE (Table II)",
     "MAPE (% of range): 100 × MAE / the range of the variable's true values over the held-out user's windows "
     "at that horizon (the span between their 1st and 99th percentiles, so a stray sample does not set it), in "
     "%: a fixed scale that does not depend on where the camera frame's origin is."),
    (re.escape(paper.QUOTED_NOTE), "MAPE (|e/y|, paper)",
     "Table II's MAPE in the paper's definition, beside its quoted rows only: the mean of |error / true value|, "
     "in %, frames with a true value of 0 left out. It depends on where the camera frame's origin is (a "
     "coordinate whose positions pass near 0 gets a huge one, one far from 0 a small one)."),
    (r"× hold", "× hold",
     "the row's mean x,y,z over that of `hold` (the last observed position, held still): below 1 beats "
     "standing still."),
    (r"cross-copy", "(cross-copy)",
     "a ratio of a quoted row (on the paper's copy of the data) to this run's `hold` (on this copy)."),
    (r"Table IIb", "CRPS",
     "continuous ranked probability score of each coordinate's Gaussian forecast (for a point forecast it "
     "would be the MAE), mean over x1..z2, in mm; lower is better."),
    (r"Table IIb", "IS95",
     "interval score of each coordinate's central 95 % interval: its width plus 40 × the distance by which the "
     "truth falls outside it, mean over x1..z2, in mm; lower is better."),
    (r"Table IIb", "ES",
     "energy score of each arm's 3-D forecast (the CRPS of a vector), mean over arm1, arm2, in mm; lower is "
     "better."),
    (r"Table IIb", "3-D coverage95",
     "the share of frames whose true arm position lies inside the forecast's 95 % ellipsoid, mean over arm1, "
     "arm2, in %: 95 is calibrated, below is overconfident, above underconfident (no best)."),
    (r"Table IIb", NO_SPREAD, "the method forecasts a point (no covariance), so it has no probabilistic score."),
    (r"\| accuracy \d", "accuracy 0.5 s, 1 s, 2 s",
     "the share of labeled frames whose state predicted that far ahead is the true one, in % (unlabeled frames "
     "left out)."),
    (r"macro-F1", "macro-F1",
     "the F1 score of each state that occurs at that step, averaged with equal weight, in %: rare gestures count "
     "as much as common ones."),
    (r"Brier", "Brier",
     "the squared error of the predicted state probabilities, summed over states and averaged over frames: 0 is "
     "perfect, lower is better."),
    (r"Current-frame recognition", "current-frame recognition (0 s)",
     "a causal state estimator's reading of the current state, no look-ahead, scored like a prediction 0 s "
     "ahead."),
    (r"\| Edit \|", "Edit",
     "the edit score of the recognised gesture sequence (Lea et al. 2016): each test trial's frames, in time order "
     "and unlabeled ones removed, are cut into segments (runs of one state); 100 × (1 − the Levenshtein distance "
     "between the predicted and the true sequences of segment labels / the longer one's number of segments), in %, "
     "per trial, then the mean over the held-out user's trials. 100: the right gestures in the right order; a "
     "brief flicker to another state and back costs two edits; where the boundaries fall does not count."),
    (r"\| F1@\d+", "F1@10, F1@25, F1@50",
     "the segmental F1 score at an overlap of 10, 25, 50 % (Lea et al. 2017), in %, per trial, then the mean over "
     "the held-out user's trials: a predicted segment is a hit when its best-overlapping true segment of the same "
     "state, not yet hit, overlaps it by at least that share of their union (IoU), else a false positive; missed "
     "true segments are false negatives; F1 = 2PR / (P + R). Unlike frame accuracy it punishes over-segmentation, "
     "and the higher overlap asks for the boundaries too."),
    (r"\*\*\d", "bold, ▲, ▼",
     "bold: the best non-oracle method of a column; ▲ / ▼: a cell significantly better / worse than it "
     "(two-sided Wilcoxon signed-rank test paired over the held-out users, p < 0.05). Coverage has no best."),
    (r"oracle", "(oracle)",
     "a method that reads the true state labels: an upper reference, not a competitor, so never bold and never "
     "marked."),
    (r"\(\d+ seeds?\)", "(k seeds)",
     "a learned method trained once per seed: its cell is the mean over seeds of its fold-averaged value ± its "
     "std over seeds."),
    (re.escape(paper.QUOTED_NOTE), "quoted rows",
     f"the rows under the rule are the daVinciNet paper's ({paper.SHORT_CITATION}) as printed, on its copy of "
     "the data: never bold, in no test and no CI."),
    (r"H_kin", "H_kin",
     "daVinciNet's encoding of the kinematics window: an LSTM with input attention over the kinematic series."),
    (r"H_scene", "H_scene",
     "daVinciNet's encoding of the endoscope video: per-frame features of the whole frame, then an LSTM."),
    (r"H_RoI", "H_RoI",
     "daVinciNet's encoding of the tool scene: a small CNN over a crop around each instrument's end-effector "
     "(found by the instrument tracker), then an LSTM per instrument."),
    (r"\bQ\b", "Q = {H_scene, H_RoI, H_kin}",
     "the three encodings concatenated over features: what the full model's decoders attend over "
     "(H_scene+H_kin: without the RoI encoding)."),
    (r"Fusion-K", "Fusion-KVE",
     "the causal state estimator from Kinematics, Vision and system Events that supplies the historic state "
     "sequence (Fusion-K: kinematics only; KV: without events)."),
)
"""``(pattern, term, meaning)``: the summary's glossary has an entry where its text matches the pattern."""
GLOSSARY_WITHOUT_MAPE_RANGE = {
    "MAPE (Table II)": "the mean of |error / true value|, in %, frames with a true value of 0 left out; a coordinate "
                       "whose positions pass near 0 gets a huge MAPE, so read it down a column, not across.",
    "MAPE (|e/y|, paper)": None}
"""The meanings of :data:`GLOSSARY` in a run without ``mape_range`` rows (written before it existed); None: no entry."""
GLOSSARY_METRICS = (
    (("mape_range",), "mape, mape_range",
     "mape: the mean of |error / true value|, in %; mape_range: Table II's MAPE (% of range), 100 × MAE / the "
     "1st-99th percentile span of the true values."),
    (("ade", "fde"), "ade, fde",
     "average and final displacement error: an arm's 3-D Euclidean error averaged over steps 1..h and at step "
     "h, in mm (variables arm1, arm2, and arms, their mean)."),
    (("nll",), "nll",
     "Gaussian negative log-likelihood of the truth under the forecast, in nats: per coordinate from its "
     "marginal, `all` from the full covariance; lower is better."),
    (("coverage95",), "coverage95",
     "the share of truths inside the forecast's 95 % region: per coordinate |error| within 1.96 sigma, `all` "
     "the ellipsoid of all coordinates, arm1 / arm2 each arm's 3-D ellipsoid; 95 % is calibrated."),
    (("coverage50", "coverage80", "coverage90", "coverage99"), "coverage50 ... coverage99",
     "the same at the 50-99 % levels."),
    (("crps", "interval95", "energy"), "crps, interval95, energy",
     "CRPS, IS95 and ES per coordinate or arm (Table IIb shows their means)."),
    (("ece",), "ece", "expected calibration error of the state forecasts: the gap between the top state's "
     "predicted probability and how often it is the true one, averaged over confidence bins (0 is calibrated)."),
    (("log_loss",), "log_loss", "the mean negative log probability given to the true state, in nats; lower is "
     "better."),
    (("edit", "f1_10", "f1_25", "f1_50"), "edit, f1_10, f1_25, f1_50",
     "the recognition block's Edit and F1@10/25/50; also for the state forecasters, on each trial's sequence of "
     "predictions 1 s ahead against the truth 1 s later (n: the number of trials)."),
)
"""``(metrics, term, meaning)``: the glossary's entries for the other metrics of ``per_horizon.csv``."""


def glossary(text: str, metrics=(), manifest: dict | None = None) -> list[str]:
    """The summary's closing glossary: every column and mark that ``text`` uses, and the run's other metrics.

    Parameters
    ----------
    text : str
        The summary so far (:data:`GLOSSARY`'s patterns are searched in it).
    metrics : iterable of str
        The metrics of the run's cells: those of :data:`GLOSSARY_METRICS` get an
        entry under ``per_horizon.csv``; without ``mape_range`` the MAPE entry is
        the one of :data:`GLOSSARY_WITHOUT_MAPE_RANGE` (a run written before it).
    manifest : dict, optional
        The run's ``manifest.json``: an oracle among its methods adds the oracle entry.

    Returns
    -------
    list of str
        Markdown lines (none when nothing matched).
    """
    metrics = set(metrics)
    oracles = any(is_oracle(manifest or {}, m) for m in (manifest or {}).get("methods", []))
    old = {} if "mape_range" in metrics else GLOSSARY_WITHOUT_MAPE_RANGE
    entries = [f"- **{term}**: {old.get(term, meaning)}" for pattern, term, meaning in GLOSSARY
               if (oracles if term == "(oracle)" else re.search(pattern, text)) and old.get(term, meaning)]
    extra = [f"  - **{term}**: {meaning}" for names, term, meaning in GLOSSARY_METRICS
             if metrics & set(names)]
    if extra:
        entries += ["- Also in `tables/per_horizon.csv` (every step and variable, with the same statistics):"] + extra
    return ["## Glossary", ""] + entries + [""] if entries else []
