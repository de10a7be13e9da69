"""Sequence metrics of gesture recognition: segments, edit score, segmental F1, and their rows in a job."""

from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks.run.jobs import score_forecasts
from dvbase.forecast import ESTIMATE, STATE, StateForecast
from dvbase.metrics import SEQUENCE_METRICS, edit_score, segmental_f1, segments, sequence_scores

A, B, C = 0, 1, 2


def seq(text: str) -> list[int]:
    """``"AAB-"`` as labels 0, 0, 1, -1."""
    return [-1 if ch == "-" else "ABC".index(ch) for ch in text]


def test_metric_names():
    assert SEQUENCE_METRICS == ("edit", "f1_10", "f1_25", "f1_50")


def test_segments_are_runs_with_exclusive_ends():
    assert segments(seq("AAABBBCC")) == [(A, 0, 3), (B, 3, 6), (C, 6, 8)]
    assert segments(seq("ABA")) == [(A, 0, 1), (B, 1, 2), (A, 2, 3)]
    assert segments([5]) == [(5, 0, 1)]
    assert segments([]) == []
    with pytest.raises(ValueError, match="1-D"):
        segments(np.zeros((2, 2), dtype=int))


def test_a_shifted_boundary_keeps_edit_and_f1_at_100():
    # true A[0,3) B[3,6) C[6,8); pred A[0,2) B[2,6) C[6,8): IoUs 2/3, 3/4, 1, all >= 0.5
    sc = sequence_scores(seq("AABBBBCC"), seq("AAABBBCC"))
    assert sc == {"edit": 100.0, "f1_10": 100.0, "f1_25": 100.0, "f1_50": 100.0, "n": 8}


def test_a_segment_below_the_overlap_is_a_false_positive_and_its_truth_a_miss():
    # pred A[0,5) B[5,6) C[6,8) against A[0,3) B[3,6) C[6,8): IoUs 3/5, 1/3, 1
    pred, true = seq("AAAAABCC"), seq("AAABBBCC")
    assert edit_score(pred, true) == 100.0
    assert segmental_f1(pred, true, 0.10) == pytest.approx(100.0)
    assert segmental_f1(pred, true, 0.25) == pytest.approx(100.0)
    # at 50 %: TP 2 (A, C), FP 1 (B), FN 1 (B): P = R = 2/3
    assert segmental_f1(pred, true, 0.50) == pytest.approx(100 * 2 / 3)


def test_an_extra_short_segment():
    # true A[0,5) B[5,10); pred A[0,2) B[2,3) A[3,5) B[5,10)
    pred, true = seq("AABAABBBBB"), seq("AAAAABBBBB")
    # segment labels A B A B vs A B: two deletions over max(4, 2) segments
    assert edit_score(pred, true) == pytest.approx(50.0)
    # A[0,2): IoU 2/5 with A[0,5), a hit below 40 %; B[2,3) overlaps no B: FP; A[3,5): its best, A[0,5), is taken:
    # FP; B[5,10): IoU 1, TP. At 10 and 25 %: TP 2, FP 2, FN 0: P 1/2, R 1, F1 2/3
    assert segmental_f1(pred, true, 0.10) == pytest.approx(100 * 2 / 3)
    assert segmental_f1(pred, true, 0.25) == pytest.approx(100 * 2 / 3)
    # at 50 %: A[0,2) misses too: TP 1, FP 3, FN 1: P 1/4, R 1/2, F1 1/3
    assert segmental_f1(pred, true, 0.50) == pytest.approx(100 / 3)


def test_the_best_true_segment_already_matched_makes_a_false_positive_as_in_the_authors_code():
    # true A[0,10) B[10,12) A[12,14); pred A[0,5) C[5,6) A[6,13) B[13,14)
    true = seq("AAAAAAAAAABBAA")
    pred = seq("AAAAACAAAAAAAB")
    # A[0,5) hits A[0,10) (IoU 1/2); A[6,13): IoU 4/13 with A[0,10) (taken), 1/8 with A[12,14): its best is
    # taken, so a false positive although A[12,14) passes 10 %. TP 1, FP 3, FN 2: P 1/4, R 1/3, F1 2/7
    assert segmental_f1(pred, true, 0.10) == pytest.approx(100 * 2 / 7)
    # A C A B vs A B A: one substitution and one deletion over 4 segments
    assert edit_score(pred, true) == pytest.approx(50.0)


def test_identical_sequences_score_100_everywhere():
    for text in ("A", "AAAA", "ABCABC", "AABBBCCCCAB"):
        sc = sequence_scores(seq(text), seq(text))
        assert all(sc[m] == 100.0 for m in SEQUENCE_METRICS) and sc["n"] == len(text)


def test_one_segment_and_empty_sequences():
    sc = sequence_scores(seq("BBBB"), seq("AAAA"))      # the wrong single segment
    assert all(sc[m] == 0.0 for m in SEQUENCE_METRICS)
    # A B vs A: one insertion over 2 segments; A[0,3) has IoU exactly 1/2 with A[0,6): a hit even at 50 %
    sc = sequence_scores(seq("AAABBB"), seq("AAAAAA"))
    assert sc["edit"] == pytest.approx(50.0)
    assert sc["f1_10"] == sc["f1_25"] == sc["f1_50"] == pytest.approx(100 * 2 / 3)  # TP 1, FP 1, FN 0
    empty = sequence_scores([], [])
    assert empty["n"] == 0 and all(np.isnan(empty[m]) for m in SEQUENCE_METRICS)
    assert np.isnan(edit_score([], [])) and np.isnan(segmental_f1([], [], 0.5))
    unlabeled = sequence_scores(seq("AB"), seq("--"))
    assert unlabeled["n"] == 0 and all(np.isnan(unlabeled[m]) for m in SEQUENCE_METRICS)


def test_unlabeled_frames_are_removed_from_both_before_segmenting():
    # without the two unlabeled frames both are A A A B B: the B B under them in pred do not count
    sc = sequence_scores(seq("AABBABB"), seq("AA--ABB"))
    assert sc == {"edit": 100.0, "f1_10": 100.0, "f1_25": 100.0, "f1_50": 100.0, "n": 5}
    # ... and the segments on either side of them join: A - A is one true segment, the B under it is gone
    sc = sequence_scores(seq("ABA"), seq("A-A"))
    assert all(sc[m] == 100.0 for m in SEQUENCE_METRICS) and sc["n"] == 2


def test_shapes_and_overlaps_are_checked():
    with pytest.raises(ValueError, match="do not match"):
        sequence_scores([0, 1], [0, 1, 1])
    with pytest.raises(ValueError, match="do not match"):
        edit_score([0, 1], [0])
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="overlap"):
            segmental_f1([0], [0], bad)


def _levenshtein_reference(a, b):
    d = np.zeros((len(a) + 1, len(b) + 1), dtype=int)
    d[:, 0], d[0, :] = np.arange(len(a) + 1), np.arange(len(b) + 1)
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            d[i, j] = min(d[i - 1, j] + 1, d[i, j - 1] + 1, d[i - 1, j - 1] + (a[i - 1] != b[j - 1]))
    return d[-1, -1]


def test_edit_score_matches_the_textbook_levenshtein_table(rng):
    for _ in range(200):
        pred = rng.integers(0, 3, size=int(rng.integers(1, 30)))
        true = rng.integers(0, 3, size=len(pred))
        a, b = [s[0] for s in segments(pred)], [s[0] for s in segments(true)]
        ref = 100 * (1 - _levenshtein_reference(a, b) / max(len(a), len(b)))
        assert edit_score(pred, true) == pytest.approx(ref)


def _windows(states: dict):
    """Windows of stride 1 over trials ``{k: states}``, t_obs 1, horizon 2, listed out of time order."""
    trial_index, t, now, future = [], [], [], []
    for k, y in states.items():
        y = np.asarray(y)
        for i in range(len(y) - 2):
            trial_index.append(k)
            t.append(i)
            now.append([y[i]])
            future.append(y[i + 1:i + 3])
    order = np.random.default_rng(0).permutation(len(t))  # the job must sort them by t within each trial
    take = lambda x: np.asarray(x)[order]  # noqa: E731
    return SimpleNamespace(trial_index=take(trial_index), t=take(t), states=take(now), future_states=take(future),
                           future_targets=None,
                           rate_hz=2.0)


def _onehot(labels, K=3):
    return np.eye(K)[np.asarray(labels)]


def test_a_job_scores_the_sequences_per_trial_and_averages_over_trials():
    trials = {0: seq("AAAABBBBCC"), 1: seq("BBBBBBAA--"), 2: seq("----------")}  # the last has no labeled frame
    w = _windows(trials)
    # the estimator recognises the current state: right in trial 0, one flicker in trial 1
    cur = w.states[:, 0].copy()
    flick = (w.trial_index == 1) & (w.t == 2)
    cur[flick] = A
    beliefs = _onehot(np.where(cur < 0, 0, cur))
    # the forecaster's 1 s step is 2 at 2 Hz: it predicts the current state (persistence) for t + 2
    probs = np.stack([_onehot(np.where(cur < 0, 0, cur))] * 2, axis=1)
    rows = score_forecasts(w, {ESTIMATE: beliefs, STATE: StateForecast(probs)}, [1, 2], "d", "m", "F")
    est = {r["metric"]: r for r in rows if r["task"] == ESTIMATE}
    y1_true = np.asarray(trials[1])[:8]  # trial 1's windows: t = 0..7
    y1_pred = y1_true.copy()
    y1_pred[2] = A
    ref = [sequence_scores(np.asarray(trials[0])[:8], np.asarray(trials[0])[:8]), sequence_scores(y1_pred, y1_true)]
    for m in SEQUENCE_METRICS:
        r = est[m]
        assert (r["horizon_step"], r["horizon_s"], r["variable"], r["n"]) == (0, 0.0, "state", 2)
        assert r["value"] == pytest.approx(np.mean([sc[m] for sc in ref]))
    assert est["edit"]["value"] == pytest.approx((100 + 100 * (1 - 2 / 4)) / 2)  # B A B A vs B A
    assert est["accuracy"]["n"] == 16  # the frame metrics keep counting frames
    state = {(r["metric"], r["horizon_step"]): r for r in rows if r["task"] == STATE}
    assert {m for m, s in state if s == 1} == {"accuracy", "macro_f1", "brier", "ece", "log_loss"}
    # the 1 s step (2): the prediction made at t against the truth at t + 2
    ref = [sequence_scores(cur[w.trial_index == k][np.argsort(w.t[w.trial_index == k])],
                           w.future_states[w.trial_index == k, 1][np.argsort(w.t[w.trial_index == k])])
           for k in (0, 1)]
    for m in SEQUENCE_METRICS:
        r = state[(m, 2)]
        assert r["horizon_s"] == 1.0 and r["n"] == 2
        assert r["value"] == pytest.approx(np.mean([sc[m] for sc in ref]))
    # no 1 s step among the scored horizons: no sequence rows for the forecaster
    rows = score_forecasts(w, {STATE: StateForecast(probs)}, [1], "d", "m", "F")
    assert not {r["metric"] for r in rows} & set(SEQUENCE_METRICS)
