"""The episode rule of services/episodes.py, on hand-made samples."""

from __future__ import annotations

import numpy as np

from pft import State
from services.episodes import EpisodeRule, EpisodeTracker


def s(t: float, x: float, grip: int = 0) -> State:
    return State(t=t, P=np.array([[x, 0.0]]), Q=np.array([[1.0, 0.0, 0.0, 0.0]]), names=("effector",),
                 D={"grip": grip})


def actions(tracker, samples):
    return [tracker.observe(x).action for x in samples]


def test_auto_start_on_motion_and_stop_at_rest():
    tr = EpisodeTracker(EpisodeRule(move_threshold=0.1, rest_s=0.3))
    still = [s(0.1 * i, 0.0) for i in range(3)]
    assert actions(tr, still) == ["idle", "idle", "idle"]
    d = tr.observe(s(0.3, 0.5))
    assert d.action == "start" and d.environment.t == 0.2  # T(0) is the last sample before the motion
    assert [x.t for x in d.feed] == [0.2, 0.3]
    assert actions(tr, [s(0.4, 1.0), s(0.5, 1.5)]) == ["continue", "continue"]
    # still at x=1.5 from t=0.5: the episode runs until 0.3 s of rest have passed
    assert actions(tr, [s(0.6, 1.5), s(0.7, 1.55), s(0.8, 1.5)]) == ["continue", "continue", "stop"]
    assert actions(tr, [s(0.9, 1.5), s(1.0, 1.52)]) == ["idle", "idle"]
    assert tr.observe(s(1.1, 2.0)).action == "start"


def test_discrete_change_starts_an_episode():
    tr = EpisodeTracker(EpisodeRule(move_threshold=0.1))
    assert actions(tr, [s(0.0, 0.0), s(0.1, 0.0)]) == ["idle", "idle"]
    d = tr.observe(s(0.2, 0.0, grip=1))
    assert d.action == "start" and d.environment.D["grip"] == 0


def test_slow_drift_counts_from_the_rest_anchor():
    tr = EpisodeTracker(EpisodeRule(move_threshold=0.1))
    drift = [s(0.1 * i, 0.03 * i) for i in range(5)]  # 0.03 per sample, 0.12 after 4
    assert actions(tr, drift) == ["idle", "idle", "idle", "idle", "start"]


def test_explicit_episode_starts_on_next_sample_and_never_stops_by_itself():
    tr = EpisodeTracker(EpisodeRule(auto=False, rest_s=0.1))
    assert actions(tr, [s(0.0, 0.0), s(0.1, 5.0)]) == ["idle", "idle"]
    assert tr.command("start") is False
    d = tr.observe(s(0.2, 5.0))
    assert d.action == "start" and d.environment.t == 0.2 and len(d.feed) == 1
    assert actions(tr, [s(1.0, 5.0), s(2.0, 5.0)]) == ["continue", "continue"]
    assert tr.command("stop") is True
    assert actions(tr, [s(2.1, 9.0)]) == ["idle"]


def test_reset_restarts_the_episode():
    tr = EpisodeTracker(EpisodeRule(auto=False))
    tr.command("start")
    tr.observe(s(0.0, 0.0))
    assert tr.command("reset") is True
    d = tr.observe(s(0.5, 1.0))
    assert d.action == "start" and d.environment.t == 0.5
