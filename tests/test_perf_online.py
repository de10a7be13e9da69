"""dvbench perf online: it times the forecasts the batch predictor makes, and reports what it timed."""

import json

import numpy as np
import pytest

from benchmarks.perf import online as perf_online
from dvbase.data import TrialSet, make_windows


@pytest.mark.parametrize("method, atol", [("davincinet-kin", 1e-9), ("davincinet", 1e-4)])
def test_the_timed_ticks_forecast_what_the_batch_predictor_does(method, atol):
    from davincinet.online import OnlinePredictor

    pred, trial = perf_online._fit_small(method, seed=0)  # what measure() times
    online = OnlinePredictor(pred)
    n = online.T + 12
    times, ticks = perf_online.stream(online, trial, n)
    assert len(times) == len(ticks) == n - online.T + 1 and all(t > 0 for t in times)
    assert [f.t for f in ticks] == list(range(online.T - 1, n))
    w = make_windows(TrialSet([trial], "one", pred.state_names_), t_obs=online.T, horizon=0)
    w = w.subset(np.flatnonzero(w.t < n))
    np.testing.assert_array_equal(w.t, [f.t for f in ticks])
    h = online.horizon
    if "trajectory" in pred.tasks:
        np.testing.assert_allclose(np.stack([f.trajectory for f in ticks]), pred.predict_trajectory(w, h).mean,
                                   atol=atol)
    if "state" in pred.tasks:
        np.testing.assert_allclose(np.stack([f.states for f in ticks]), pred.predict_states(w, h).probs,
                                   atol=atol)
    # the float32 latency is that of (nearly) the same forecasts
    _, ticks32 = perf_online.stream(OnlinePredictor(pred, dtype="float32"), trial, n)
    np.testing.assert_allclose(np.stack([f.trajectory for f in ticks32]), np.stack([f.trajectory for f in ticks]),
                               atol=1e-2)
    row = perf_online.latency_row(method, "float64", "small-cnn" if online.needs_frames else None, times)
    assert row["ticks"] == len(times) - perf_online.WARMUP_TICKS
    assert row["max_ms"] == pytest.approx(1e3 * max(times[perf_online.WARMUP_TICKS:]))


def test_latency_row_leaves_out_the_warm_up_and_reads_the_targets():
    times = [1.0] * perf_online.WARMUP_TICKS + [0.001 * k for k in range(1, 102)]  # 1..101 ms
    row = perf_online.latency_row("davincinet", "float32", "small-cnn", times)
    assert row["ticks"] == 101 and row["median_ms"] == pytest.approx(51.0)
    assert row["p99_ms"] == pytest.approx(100.0) and row["max_ms"] == pytest.approx(101.0)
    assert row["target_ms"] == 50.0 and row["backbone"] == "small-cnn"
    assert perf_online.latency_row("davincinet-kin", "float64", None, times)["target_ms"] == 10.0
    assert perf_online.latency_row("davincinet", "float64", "efficientnet-lite0", times)["target_ms"] is None


def test_measure_reports_latency_rows():
    kin = perf_online.measure("davincinet-kin", ticks=5, dtype="float32")
    assert kin["method"] == "davincinet-kin" and kin["dtype"] == "float32"
    assert kin["backbone"] is None and kin["target_ms"] == 10.0
    assert kin["ticks"] >= 5
    assert 0 < kin["median_ms"] <= kin["p99_ms"] <= kin["max_ms"]


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_measure_streams_the_whole_history_recogniser(dtype):
    row = perf_online.measure("rnn-filter", ticks=8, dtype=dtype)
    assert row["method"] == "rnn-filter" and row["dtype"] == dtype and row["backbone"] is None
    assert row["ticks"] == 8 and 0 < row["median_ms"] <= row["p99_ms"] <= row["max_ms"]


def test_main_prints_the_rows_it_measured(capsys, tmp_path, monkeypatch):
    calls = []

    def fake_measure(method, ticks, dtype, seed, backbone):
        calls.append((method, ticks, dtype, seed, backbone))
        p99 = {"davincinet-kin": 12.0, "davincinet": 20.0}[method]
        return perf_online.latency_row(method, dtype, None if method == "davincinet-kin" else backbone,
                                       [1.0] * perf_online.WARMUP_TICKS + [0.001, p99 / 1e3, p99 / 1e3])

    monkeypatch.setattr(perf_online, "measure", fake_measure)
    out = tmp_path / "rows.json"
    assert perf_online.main(["--methods", "davincinet-kin", "davincinet", "--ticks", "3", "--dtype", "float32",
                             "float64", "--json", str(out)]) == 0
    assert calls == [(m, 3, d, 0, "small-cnn") for m in ("davincinet-kin", "davincinet")
                     for d in ("float32", "float64")]
    rows = json.loads(out.read_text())
    assert [(r["method"], r["dtype"]) for r in rows] == [(c[0], c[2]) for c in calls]
    lines = [line.split() for line in capsys.readouterr().out.splitlines()
             if line.startswith("davincinet")]
    assert [line[:2] for line in lines] == [[r["method"], r["dtype"]] for r in rows]
    for line, r in zip(lines, rows):
        assert line[3] == str(r["ticks"]) and float(line[5]) == pytest.approx(r["p99_ms"])
        assert line[-1] == ("MISSED" if r["method"] == "davincinet-kin" else "met")  # p99 12 > 10; 20 < 50


def test_main_prints_a_table(capsys, tmp_path):
    out = tmp_path / "rows.json"
    assert perf_online.main(["--methods", "davincinet-kin", "--ticks", "5", "--dtype", "float64",
                             "--json", str(out)]) == 0
    text = capsys.readouterr().out
    rows = json.loads(out.read_text())
    assert [(r["method"], r["dtype"]) for r in rows] == [("davincinet-kin", "float64")]
    assert "davincinet-kin" in text and "p99 ms" in text and f"{rows[0]['p99_ms']:.2f}" in text
