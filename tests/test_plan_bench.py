import argparse

from benchmarks import plan as bench

FIELDS = {"time_mean_s", "time_std_s", "error_mean", "error_std", "sequence_ok"}


def test_bench_document_has_the_issue_fields(monkeypatch):
    monkeypatch.setattr(bench, "QUICK_TRIALS", 5)
    monkeypatch.setattr(bench, "QUICK_OPTIMIZED", 1)
    monkeypatch.setattr(bench, "N_LIBRARY_DEMOS", 8)
    monkeypatch.setattr(bench, "N_LIBRARY_ENVS", 4)
    report = bench.run(argparse.Namespace(quick=True, seed=0))
    results = report.data["results"]
    assert set(report.data) == {"results"}
    assert set(results) == {"box_bin_ball_x", "box_x_bin"}
    for plan in results.values():
        assert set(plan) == {"motion_variables", "recognition_optimization"}
        for fields in plan.values():
            assert set(fields) == FIELDS
            assert fields["sequence_ok"] is True
            assert 0.0 <= fields["error_mean"] < 0.3 and fields["time_mean_s"] > 0
    assert [row[3] for row in report.tables[1].rows] == [True, True]
