"""The slack's validation protocol (benchmarks/decision_slack.py) scores recorded runs as the decision rule would."""

import io

import numpy as np

from benchmarks import decision_slack
from pft import decision


def _run(truth: str, best: list[str], m: list[float]) -> decision.Run:
    n = len(best)
    return decision.Run(truth, np.arange(n) * 0.1, tuple(best), np.array(m), np.linspace(0.0, 1.0, n))


def test_recorded_runs_load_back_and_score_as_the_rule_decides(tmp_path):
    fold_wrong = _run("a", ["b"] * 10 + ["a"] * 10, [2.0] * 10 + [9.0] * 10)   # b held 2 nats over a third of it
    tests = [_run("a", ["a"] * 20, [6.0] * 20), _run("b", ["a"] * 20, [4.0] * 20)]
    out = io.StringIO()
    out.write('{"kind": "split"}\n')
    decision_slack._write(out, "fold", fold_wrong)
    for run in tests:
        decision_slack._write(out, "test", run)
    path = tmp_path / "wam-s1.jsonl"
    path.write_text(out.getvalue())
    [(folds, got)] = decision_slack.load(path)
    assert [r.truth for r in got] == ["a", "b"] and np.array_equal(folds[0].m, fold_wrong.m)
    # slack 1.5: margin 3, both tests decided, the second wrong; slack 2.5: just over 5, only the first
    assert decision_slack.decided([(folds, got)], 1.5) == (100.0, 1, 2)
    assert decision_slack.decided([(folds, got)], 2.5) == (50.0, 0, 2)
    assert decision.calibrate(folds, slack=2.5).margin == decision.calibrate([fold_wrong], slack=2.5).margin


def test_recording_keeps_a_calibration_and_the_test_runs_of_a_bench(tmp_path):
    import benchmarks.world3d  # noqa: F401 - imported first, as the suite's other tests may: it holds evaluate by name
    from pft_cli.main import main
    with open(tmp_path / "rec.jsonl", "w") as out, decision_slack._recording(out):
        main(["bench", "wam", "--quick", "--methods", "pft", "--seed", "1", "--out", str(tmp_path)])
    splits = decision_slack.load(tmp_path / "rec.jsonl")
    assert len(splits) == 1
    folds, tests = splits[0]
    assert len(tests) == 25 and len(folds) > 0   # quick: one 5/5 split of the five WAM motions
    assert all(len(r.best) == len(r.m) == len(r.p) for r in folds + tests)
    assert decision.calibrate.__name__ == "calibrate"   # the benches run unwrapped again
