"""The calibrated "unknown" class (pft.open_set) and its bench."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pft import Recognizer, TaskLibrary
from pft.datasets.world2d import generate
from pft.library import UNKNOWN, TaskEntry
from pft.open_set import Calibration, fit, unknown_rule

KNOWN = ("to_bin", "left", "to_x")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def world():
    rng = np.random.default_rng(7)
    lib = TaskLibrary()
    for motion in KNOWN:
        lib.learn_activity(motion, generate(motion, 12, rng=rng), n_envs=10, rng=0)
    tests = {m: generate(m, 5, rng=rng) for m in KNOWN + ("cw", "xo")}
    return lib, tests


def _last(lib, traj, **kw):
    """The last result with the calibrated rule (``rule="pft"``) unless ``kw`` says otherwise."""
    return list(Recognizer(lib, traj.initial_state(), **{"rule": "pft", **kw}).run(traj))[-1]


def test_motions_the_library_does_not_hold_end_as_unknown(world):
    lib, tests = world
    for motion in ("cw", "xo"):
        for traj in tests[motion]:
            res = _last(lib, traj)
            assert res.best == UNKNOWN, (motion, res.loglik)
            assert res.loglik[UNKNOWN] > max(res.ll)


def test_known_motions_stay_right(world):
    lib, tests = world
    for motion in KNOWN:
        for traj in tests[motion]:
            assert _last(lib, traj).best == motion


def test_thesis_rule_gives_the_thesis_values(world):
    lib, tests = world
    for traj in tests["cw"][:2] + tests["to_x"][:2]:
        for res in Recognizer(lib, traj.initial_state(), rule="thesis", tau=-1000.0).run(traj):
            assert res.unknown == pytest.approx(-1000.0 - float(np.max(res.ll)))
            assert res.best == (UNKNOWN if res.unknown > np.max(res.ll) else res.labels[int(np.argmax(res.ll))])


def test_a_library_without_calibrations_falls_back_to_the_thesis_rule(world):
    lib, tests = world
    bare = TaskLibrary([TaskEntry(e.label, e.features, e.tubes, e.env_keys, e.env_tube, e.env_P, e.n_demos,
                                  tube_anchors=e.tube_anchors) for e in lib])
    traj = tests["xo"][0]
    a, b = _last(bare, traj), _last(lib, traj, rule="thesis")
    assert a.unknown == pytest.approx(b.unknown) and a.best == b.best


def test_a_library_file_without_calibrations_loads_without_them(world, tmp_path):
    lib, _ = world
    bare = TaskLibrary([TaskEntry(e.label, e.features, e.tubes, e.env_keys, e.env_tube, e.env_P, e.n_demos,
                                  tube_anchors=e.tube_anchors) for e in lib])
    bare.save(tmp_path / "old.npz")
    assert all(e.calibration is None for e in TaskLibrary.load(tmp_path / "old.npz"))


def test_calibration_survives_save_and_load(world, tmp_path):
    lib, _ = world
    lib.save(tmp_path / "lib.npz")
    back = TaskLibrary.load(tmp_path / "lib.npz")
    for motion in KNOWN:
        assert lib[motion].calibration is not None
        np.testing.assert_array_equal(back[motion].calibration.thresholds, lib[motion].calibration.thresholds)


def test_unknown_wins_exactly_when_every_task_fails_its_test():
    cals = [Calibration(np.array([-5.0, -2.0])), Calibration(np.array([-1.0, -1.0])), None]
    log_count = np.log(np.array([1.0, 1.0, 2.0]) / 4.0)
    lengths = np.array([10, 4, 6], dtype=np.int64)
    rule = unknown_rule("pft", -1000.0, cals, log_count, lengths)
    n_star = np.array([9, 0, 5], dtype=np.int64)        # bins 1, 0, 1
    rng = np.random.default_rng(0)
    for _ in range(200):
        ll = rng.uniform(-8.0, 1.0, 3)
        ll[2] = rng.choice([-600.0, -400.0])            # the uncalibrated task: thesis test ll ≥ τ/2
        passes = [ll[0] - log_count[0] >= -2.0, ll[1] - log_count[1] >= -1.0, ll[2] >= -500.0]
        assert (rule(ll, n_star) > np.max(ll)) == (not any(passes))
    assert rule(np.full(3, -np.inf), n_star) == np.inf


def test_thresholds_are_the_runs_median_level_less_a_margin_growing_with_progress():
    runs = [np.array([0, 1, 4, 9]), np.array([0, 9]), np.array([0, 9])]
    scores = [np.array([-1.0, -3.0, -7.0, -2.0]), np.array([-5.0, -4.0]), np.array([-9.0, -6.0])]
    cal = fit(runs, [10, 10, 10], scores, n_bins=5, margin_start=1.0, margin_end=3.0)
    # bin of (n* + 1)/N: 0 for n* = 0, 1 for 1, 2 for 4, 4 for 9; bin 0's run levels -1, -5, -9
    centre = (np.arange(5) + 0.5) / 5
    margin = 1.0 + 2.0 * centre
    # bin 3 was not reached: it takes the nearest reached bin's threshold (a tie: the lower bin)
    np.testing.assert_allclose(cal.thresholds, [-5.0 - margin[0], -3.0 - margin[1], -7.0 - margin[2],
                                                -7.0 - margin[2], -4.0 - margin[4]])


def test_bars_that_reject_their_own_runs_fall_to_the_runs_order_statistic():
    from pft.open_set import order_low
    n_star = [np.zeros(4, dtype=np.int64)] * 6
    far = [np.full(4, 10.0)] * 4 + [np.full(4, -20.0), np.full(4, -30.0)]   # two runs far below the rest
    evidence = [{"position": np.full(4, v)} for v in (0.0, 0.0, 0.0, 0.0, 0.0, -5.0)]
    kw = dict(n_bins=1, margin_start=1.0, margin_end=1.0, channel_margin=2.0, channel_quantile=0.2,
              run_share=0.2, rejected_share=0.8)
    cal = fit(n_star, [10] * 6, far, evidence, **kw)
    # 2 of 6 runs rejected > 0.2 of them: the lowest of six runs (k = floor(0.2 * 7) = 1) for every bar
    np.testing.assert_allclose(cal.thresholds, [-30.0])
    np.testing.assert_allclose(cal.channels["position"], [-5.0 - 2.0])
    one = [np.full(4, 10.0)] * 5 + [np.full(4, -20.0)]   # 1 of 6 rejected: the median's bars stay
    cal = fit(n_star, [10] * 6, one, evidence, **kw)
    np.testing.assert_allclose(cal.thresholds, [10.0 - 1.0])
    np.testing.assert_allclose(cal.channels["position"], [0.0 - 2.0])
    values = np.array([[3.0, 1.0], [np.nan, 2.0], [1.0, 5.0], [2.0, 4.0], [5.0, 3.0]])
    np.testing.assert_allclose(order_low(values, 0.2), [1.0, 1.0])          # k = 1 of 4 and of 5
    np.testing.assert_allclose(order_low(np.arange(14.0)[:, None], 0.2), [2.0])   # k = 3 of 14


def test_bad_calibrations_and_rules_are_rejected(world):
    lib, _ = world
    tube = lib["left"].tubes[0]
    with pytest.raises(ValueError, match="calibrations"):
        Recognizer.from_tubes({"left": tube}, calibrations={"right": lib["left"].calibration})
    with pytest.raises(ValueError, match="calibrations"):
        Recognizer.from_tubes({"left": tube}, calibrations={"left": [-1.0]})
    with pytest.raises(ValueError, match="thresholds"):
        Calibration(np.array([np.nan]))
    with pytest.raises(ValueError, match="calibration"):
        Calibration.from_dict({"curve": [1.0]})
    with pytest.raises(ValueError, match="rule"):
        unknown_rule("open", -1000.0, [None], np.zeros(1), np.ones(1, dtype=np.int64))


def test_open_set_bench_cli_writes_the_json(tmp_path):
    out = tmp_path / "open.json"
    proc = subprocess.run([sys.executable, "-m", "pft_cli.main", "bench", "open-set", "--quick", "--datasets",
                           "world2d", "--out", str(tmp_path), "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(out.read_text())["results"]
    assert set(results) == {"pft", "thesis"}
    for rule in results:
        figures = results[rule]["world2d"]
        assert set(figures) == {"unknown_at_end", "unknown_at_50", "known_acc_at_end"}
        assert all(0.0 <= v <= 1.0 for v in figures.values())
    assert results["pft"]["world2d"]["unknown_at_end"] > results["thesis"]["world2d"]["unknown_at_end"]


def test_plan_vote_with_calibrated_unknown_finds_the_sequence():
    from pft.datasets.plans2d import PLANS, generate_activity, generate_plan
    from pft.plan import vote_sequence
    lib = TaskLibrary()
    for i, activity in enumerate(("reach_box", "box_to_bin")):
        lib.learn_activity(activity, generate_activity(activity, 12, rng=100 + i), n_envs=10, rng=0)
    keyed = [t.traj for t in generate_plan("box_bin_ball_x", 3, n_keyed=3, rng=0)]
    truth = tuple(a if a in lib else UNKNOWN for a in PLANS["box_bin_ball_x"])
    assert vote_sequence(lib, keyed, rule="calibrated").sequence == truth
    with pytest.raises(ValueError, match="rule"):
        vote_sequence(lib, keyed, rule="open")


def test_the_default_rule_is_the_thesis_rule(world):
    lib, tests = world
    traj = tests["cw"][0]
    got = list(Recognizer(lib, traj.initial_state()).run(traj))[-1]
    assert got.loglik == _last(lib, traj, rule="thesis").loglik
    assert got.loglik != _last(lib, traj, rule="pft").loglik and _last(lib, traj).best == UNKNOWN


def test_a_task_is_scored_at_its_best_cell_from_lo():
    from pft.open_set import best_cells, log_progress
    S = np.array([[[-4.0, -3.0, -9.0, 0.0], [-1.0, -6.0, 0.0, 0.0]]])   # (1, T=2, n_max=4) sums
    L = np.array([[[2.0, 2.0, 3.0, 0.0], [1.0, 3.0, 0.0, 0.0]]])         # counts; 0 past a tube's end
    columns = np.concatenate([np.zeros_like(S), S, L])
    lengths = np.array([3, 2], dtype=np.int64)
    logp = log_progress(lengths)
    score, step = np.empty(2), np.empty(2, dtype=np.int64)
    best_cells(columns, logp, np.zeros(2, dtype=np.int64), score, step)
    cells = [[-2.0 + np.log(1 / 3), -1.5 + np.log(2 / 3), -3.0], [-1.0 + np.log(1 / 2), -2.0]]
    assert list(step) == [int(np.argmax(cells[0])), int(np.argmax(cells[1]))]
    np.testing.assert_allclose(score, [max(cells[0]), max(cells[1])])
    best_cells(columns, logp, np.array([2, 1], dtype=np.int64), score, step)
    assert list(step) == [2, 1]
    np.testing.assert_allclose(score, [cells[0][2], cells[1][1]])


def test_an_execution_faster_than_every_demonstration_stays_known(world):
    import dataclasses
    lib, tests = world
    for motion in KNOWN:
        for traj in tests[motion][:3]:
            fast = dataclasses.replace(traj, t=traj.t[0] + 0.7 * (traj.t - traj.t[0]))
            assert _last(lib, fast).best == motion


def test_the_calibrated_rule_decides_as_the_thesis_rule_on_known_motions(world):
    from pft.decision import DecisionRule
    lib, tests = world
    rule = DecisionRule(margin=5.0, hold=0.5)
    decided = 0
    for motion in KNOWN:
        for traj in tests[motion][:2]:
            got = _last(lib, traj, decision=rule).decision
            want = _last(lib, traj, decision=rule, rule="thesis").decision
            # the episode's decision; "safe" now may differ where a sample near the end was "unknown"
            assert (got.label, got.t) == (want.label, want.t)
            decided += got.label == motion
    assert decided >= 4   # the calibrated "unknown", a few nats below a passing task, does not hold margins down


def test_best_cells_finds_the_argmax_of_the_cell_scores_over_blocks_and_padding():
    from pft.open_set import BLOCK, best_cells, log_progress
    rng = np.random.default_rng(3)
    lengths = np.array([3 * BLOCK + 5, BLOCK, 2 * BLOCK - 1, 7], dtype=np.int64)
    T, n_max = len(lengths), int(lengths.max())
    S, L = -np.abs(rng.normal(size=(T, n_max))) * 40.0, rng.integers(1, 80, size=(T, n_max)).astype(float)
    for t, N in enumerate(lengths):
        S[t, N:], L[t, N:] = 0.0, 0.0   # padding, as the recognizer's columns leave it
    columns, logp = np.stack([np.zeros_like(S), S, L]), log_progress(lengths)
    with np.errstate(divide="ignore", invalid="ignore"):
        cell = np.where(L > 0, S / L + logp, -np.inf)
    for lo in (np.zeros(T, dtype=np.int64), np.minimum(lengths - 1, [BLOCK + 3, 1, BLOCK, 6])):
        score, step = np.empty(T), np.empty(T, dtype=np.int64)
        best_cells(columns, logp, lo, score, step)
        want = [int(lo[t] + np.argmax(cell[t, lo[t]:])) for t in range(T)]
        assert list(step) == want
        np.testing.assert_allclose(score, cell[np.arange(T), want])
