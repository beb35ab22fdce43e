"""The decision output: a margin held over time, latched at the first safe update, calibrated on folds."""

from __future__ import annotations

import numpy as np
import pytest

from pft import Recognizer, TaskLibrary
from pft.decision import Decider, DecisionRule, Run, calibrate, decide, fold_runs, held_margins, margin
from pft.library import UNKNOWN
from test_recognize import _line_demos   # the same straight-line demonstrations


def test_margin_is_the_gap_to_the_strongest_other_label_unknown_only_when_it_wins():
    ll = np.array([1.0, 3.0, 2.5])
    assert margin(ll, -10.0, 1) == pytest.approx(0.5)
    assert margin(ll, 2.9, 1) == pytest.approx(0.5)    # the label passed its open-set test
    assert margin(ll, 3.4, 1) == pytest.approx(-0.4)


def test_safe_only_after_the_margin_held_with_the_same_label():
    d = Decider(DecisionRule(margin=1.0, hold=0.2, progress=0.0))
    assert not d.update(0.0, "a", 2.0, 0.1).safe
    assert not d.update(0.1, "a", 2.0, 0.1).safe
    first = d.update(0.2, "a", 2.0, 0.1)
    assert first.safe and first.label == "a" and first.t == 0.2
    d.reset()
    d.update(0.0, "a", 2.0, 0.1)
    d.update(0.1, "b", 2.0, 0.1)            # a new best label starts the hold again
    assert not d.update(0.25, "b", 2.0, 0.1).safe
    assert d.update(0.35, "b", 2.0, 0.1).label == "b"


def test_safe_only_once_the_best_labels_progress_advanced_while_the_margin_held():
    d = Decider(DecisionRule(margin=1.0, hold=0.2, progress=0.15))
    for t, p in [(0.0, 0.05), (0.1, 0.08), (0.2, 0.12), (0.5, 0.19)]:
        assert not d.update(t, "a", 50.0, p).safe      # a large margin held long enough, over too short a stretch
    assert not d.update(0.6, "a", 0.5, 0.3).safe          # the margin dropped: the hold starts again
    assert not d.update(0.7, "a", 2.0, 0.31).safe
    assert not d.update(0.9, "a", 2.0, 0.45).safe
    assert d.update(1.0, "a", 2.0, 0.46).label == "a"


def test_the_decision_is_kept_when_the_margin_drops_and_unknown_is_never_safe():
    d = Decider(DecisionRule(margin=1.0, hold=0.0, progress=0.0))
    assert not d.update(0.0, UNKNOWN, 50.0, 0.5).safe
    assert d.update(0.1, "a", 1.5, 0.5).label == "a"
    later = d.update(0.2, "b", 0.5, 0.5)
    assert not later.safe and later.label == "a" and later.t == 0.1


def test_a_bad_rule_is_refused_by_field():
    with pytest.raises(ValueError, match="margin"):
        DecisionRule(margin=-1.0)
    with pytest.raises(ValueError, match="hold"):
        DecisionRule(margin=1.0, hold=float("nan"))
    with pytest.raises(ValueError, match="progress"):
        DecisionRule(margin=1.0, progress=1.5)
    with pytest.raises(ValueError, match="runs"):
        calibrate([])


def _run(truth, best, m, dt=0.25, dp=0.1):
    return Run(truth, np.arange(len(best)) * dt, tuple(best), np.array(m, float), np.arange(len(best)) * dp)


def test_calibration_takes_a_margin_above_every_margin_a_wrong_label_held():
    runs = [_run("a", ["b", "b", "a", "a", "a"], [0.4, 0.6, 0.2, 1.0, 2.0]),
            _run("b", ["a", "b", "b", "a", "a"], [0.3, 1.5, 1.5, 0.9, 0.7])]
    rule = calibrate(runs, hold=0.0, progress=0.0, slack=1.0, floor=0.0)
    assert rule.margin == pytest.approx(0.9)          # run b's late wrong label counts too
    assert all(decide(r, rule).label in (None, r.truth) for r in runs)
    held = calibrate(runs, hold=0.25, progress=0.0, slack=1.0, floor=0.0)   # over two samples: min(0.4, 0.6), min(0.9, 0.7)
    assert held.margin == pytest.approx(0.7)
    assert calibrate(runs, hold=0.0, progress=0.0, slack=2.0, floor=0.0).margin == pytest.approx(1.8)
    assert calibrate(runs, hold=0.0, progress=0.0, slack=1.0, floor=5.0).margin == 5.0
    np.testing.assert_array_equal(held_margins(runs[0], 0.25, 0.0), [-np.inf, 0.4, -np.inf, 0.2, 1.0])


def test_calibration_holds_over_progress_as_the_decider_does():
    runs = [_run("a", ["b", "b", "b", "a", "a", "a"], [5.0, 3.0, 1.0, 2.0, 2.0, 2.0], dp=0.1)]
    # 0.15 of progress spans two steps: a label is held from its third update on, over its last three
    np.testing.assert_array_equal(held_margins(runs[0], 0.0, 0.15), [-np.inf, -np.inf, 1.0, -np.inf, -np.inf, 2.0])
    below = DecisionRule(margin=0.99, hold=0.0, progress=0.15)
    assert decide(runs[0], below).label == "b"             # under the held margin the wrong label is safe
    assert decide(runs[0], DecisionRule(margin=1.01, hold=0.0, progress=0.15)).label == "a"


def test_calibration_takes_the_margin_over_part_of_the_progress_hold():
    from pft.decision import CALIBRATION_SHARE
    runs = [_run("a", ["b", "b", "b", "a", "a", "a"], [5.0, 3.0, 1.0, 2.0, 2.0, 2.0], dp=0.1)]
    rule = calibrate(runs, hold=0.0, progress=0.15, slack=1.0, floor=0.0)
    assert rule.progress == 0.15 and CALIBRATION_SHARE * 0.15 <= 0.1
    assert rule.margin == pytest.approx(3.0)               # over 0.1 of progress: min(5, 3) at the second update
    assert decide(runs[0], rule).label is None             # stricter than the margin over the full hold (1.0)


def _learn(subset: dict) -> TaskLibrary:
    lib = TaskLibrary()
    for label, demos in subset.items():
        lib.learn_activity(label, demos, n_envs=3, rng=0)
    return lib


def test_fold_runs_calibrate_a_recognizer_that_decides_right_before_the_end():
    rng = np.random.default_rng(3)
    train = {"right": _line_demos(np.array([2.0, 0.0]), 4, rng), "up": _line_demos(np.array([0.0, 2.0]), 4, rng)}

    def fit(subset):
        lib = _learn(subset)
        return lambda state: Recognizer(lib, state)

    runs = fold_runs(train, fit, folds=2)
    assert sorted(r.truth for r in runs) == ["right"] * 4 + ["up"] * 4
    rule = calibrate(runs)
    test = _line_demos(np.array([0.0, 2.0]), 1, rng)[0]
    lib = _learn(train)
    results = list(Recognizer(lib, test.initial_state(), decision=rule).run(test))
    final = results[-1].decision
    assert final.label == "up" and 0 < final.t < results[-1].t
    safe_at = [r.t for r in results if r.decision.safe]
    assert safe_at[0] == final.t
    assert Recognizer(lib, test.initial_state()).update(test.initial_state()).decision is None


def test_the_likelihoods_payload_carries_the_decision():
    from services.likelihoods_encoder import LikelihoodsEncoder
    from services.schema import LikelihoodsMessage, decode
    from pft.decision import Decision
    enc = LikelihoodsEncoder(("a", "b"))
    args = ("r1", 1, 2, 0.5, np.array([1.0, -1.0]), -5.0, "a", np.array([3, 4]), np.array([10, 10]), 1e-4)
    msg = decode(enc.encode(*args, Decision(True, "a", 0.4)), LikelihoodsMessage)
    assert (msg.safe, msg.decided, msg.decided_t) == (True, "a", 0.4)
    before = decode(enc.encode(*args), LikelihoodsMessage)
    assert (before.safe, before.decided, before.decided_t) == (False, None, None)


def test_a_library_stores_its_calibrated_rule_in_its_entries_and_files(tmp_path):
    from pft.decision import DEFAULT_RULE, calibrate_library, rule_of, with_rule
    rng = np.random.default_rng(4)
    train = {"right": _line_demos(np.array([2.0, 0.0]), 4, rng), "up": _line_demos(np.array([0.0, 2.0]), 4, rng)}

    plain = _learn(train)
    assert rule_of(plain) == DEFAULT_RULE   # files learned before the rule was stored
    lib = calibrate_library(plain, train, _learn, folds=2)
    rule = rule_of(lib)
    assert rule == calibrate(fold_runs(train, lambda s: (lambda sub: lambda st: Recognizer(sub, st))(_learn(s)), 2))
    assert all(e.decision == rule for e in lib) and all(e.decision is None for e in plain)
    path = tmp_path / "lib.npz"
    lib.save(path)
    assert rule_of(TaskLibrary.load(path)) == rule
    strict = DecisionRule(margin=rule.margin + 5.0, hold=0.1, progress=0.3)
    mixed = TaskLibrary([lib["right"], with_rule(lib, strict)["up"]])
    assert rule_of(mixed) == DecisionRule(rule.margin + 5.0, max(rule.hold, 0.1), 0.3)


def test_a_stored_rule_is_validated_when_read():
    from pft.decision_rule import DecisionRule as Rule
    assert Rule.from_dict({"margin": 2.0, "hold": 0.3, "progress": 0.1}) == Rule(2.0, 0.3, 0.1)
    assert Rule.from_dict({"margin": 2.0, "hold": 0.3}) == Rule(2.0, 0.3)   # a file saved before progress was stored
    assert Rule.from_dict(Rule(2.0, 0.3, 0.25).to_dict()) == Rule(2.0, 0.3, 0.25)
    with pytest.raises(ValueError, match="decision: expected a mapping"):
        Rule.from_dict({"margin": 2.0})
    with pytest.raises(ValueError, match="decision.margin"):
        Rule.from_dict({"margin": float("inf"), "hold": 0.3})
    with pytest.raises(ValueError, match="decision.hold"):
        Rule.from_dict({"margin": 1.0, "hold": True})
    with pytest.raises(ValueError, match="decision: expected a mapping"):
        Rule.from_dict({"margin": 1.0, "hold": 0.2, "pace": 1.0})
