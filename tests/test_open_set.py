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
    """The last result with the calibrated rule (``rule="pft"``, opt-in) unless ``kw`` says otherwise."""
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
    want = _last(lib, traj, rule="thesis")
    assert got.loglik == want.loglik
