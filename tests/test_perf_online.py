"""dvbench perf online: the rows it reports, on a few ticks."""

from benchmarks import perf_online


def test_measure_reports_latency_rows():
    kin = perf_online.measure("davincinet-kin", ticks=5, dtype="float32")
    assert kin["backbone"] is None and kin["target_ms"] == 10.0
    full = perf_online.measure("davincinet", ticks=5, dtype="float32")
    assert full["backbone"] == "small-cnn" and full["target_ms"] == 50.0
    for row in (kin, full):
        assert row["ticks"] >= 5
        assert 0 < row["median_ms"] <= row["p99_ms"] <= row["max_ms"]


def test_main_prints_a_table(capsys, tmp_path):
    out = tmp_path / "rows.json"
    assert perf_online.main(["--methods", "davincinet-kin", "--ticks", "5", "--dtype", "float64",
                             "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "davincinet-kin" in text and "p99 ms" in text and out.exists()
