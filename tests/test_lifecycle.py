"""The recognizer service's per-robot lifecycle (services/lifecycle.py) with a fake builder, effects and clock."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from pft import FlowTube, Recognizer, State
from services import lifecycle as lc
from services.episodes import EpisodeRule
from services.lifecycle import (Ahead, BuildAhead, BuildStart, Lifecycle, LifecycleError, Phase, Switch,
                                fits)

RULE = EpisodeRule(move_threshold=0.1, rest_s=0.3)


class Library:
    """Stands for a TaskLibrary: the fake builder only needs its name and size."""

    def __init__(self, name: str, n: int = 2) -> None:
        self.name, self.n = name, n

    def __len__(self) -> int:
        return self.n


class FakeRecognizer:
    """Records the states it is fed; a result is (library name, number of updates, t)."""

    def __init__(self, library: Library, environment: State) -> None:
        self.library, self.environment, self.fed = library, environment, []

    def update(self, state: State) -> tuple[str, int, float]:
        self.fed.append(state.t)
        return self.library.name, len(self.fed), state.t


class Effects:
    def __init__(self) -> None:
        self.answers: list[tuple] = []   # (episode, seq, t, result)
        self.tubes_for: list[tuple] = []  # (episode, recognizer)
        self.jobs: list = []
        self.counts: Counter[str] = Counter()
        self.warnings: list[str] = []

    def answer(self, episode, seq, t, result, received) -> None:
        self.answers.append((episode, seq, t, result))

    def tubes(self, episode, recognizer, environment) -> None:
        self.tubes_for.append((episode, recognizer))

    def submit(self, job) -> None:
        self.jobs.append(job)

    def count(self, counter, n=1) -> None:
        self.counts[counter] += n

    def warn(self, reason, message, *args) -> None:
        self.warnings.append(reason)


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def state(t: float, x: float = 0.0, *, obj: float = 5.0, angle: float = 0.0) -> State:
    """Effector at (x, 0) and one object at (obj, 0), the object turned ``angle`` rad about z."""
    q = np.array([[1.0, 0, 0, 0], [math.cos(angle / 2), 0, 0, math.sin(angle / 2)]])
    return State(t=t, P=np.array([[x, 0.0], [obj, 0.0]]), Q=q, names=("effector", "box"))


def make(rule: EpisodeRule = RULE, fail: bool = False, empty: bool = False):
    """A lifecycle whose builder makes FakeRecognizers (None with ``empty``, raising with ``fail``)."""
    effects, clock = Effects(), Clock()
    built = []

    def build(library, environment):
        if fail:
            raise ValueError("no box in this environment")
        built.append(None if empty else FakeRecognizer(library, environment))
        return built[-1]

    life = Lifecycle("r1", rule, effects, build=build, library=Library("v0"), revision=0, clock=clock)
    return life, effects, clock, built


def run(life: Lifecycle, effects: Effects):
    """Play the episode-start thread: run every submitted job, as the service's ``run`` does."""
    while effects.jobs:
        job = effects.jobs.pop(0)
        while job is not None:
            try:
                recognizer, error = life.build(job), None
            except Exception as exc:
                recognizer, error = None, exc
            job = life.on_tubes_ready(job, recognizer, error)


def feed(life: Lifecycle, samples, seq0: int = 0) -> None:
    for i, s in enumerate(samples):
        life.on_state(seq0 + i, s, 0.0)


# -- idle and tubes built ahead --------------------------------------------------------------
def test_idle_samples_are_not_answered_and_ask_for_one_build_ahead():
    life, effects, clock, _ = make()
    feed(life, [state(0.0), state(0.1), state(0.2)])
    assert effects.answers == []
    assert (life.phase, life.ahead) == (Phase.IDLE, Ahead.BUILDING)
    assert [type(j) for j in effects.jobs] == [BuildAhead]
    assert effects.jobs[0].environment.t == 0.1 and effects.jobs[0].revision == 0   # not on a robot's first sample
    run(life, effects)
    assert life.ahead is Ahead.READY and life.ready.environment.t == 0.1 and life.ready.revision == 0


def test_an_episode_starting_where_the_tubes_were_built_ahead_runs_at_once():
    life, effects, clock, built = make()
    feed(life, [state(0.0), state(0.1)])
    run(life, effects)
    life.on_command("start")
    feed(life, [state(0.2, 0.05), state(0.3, 0.5)], seq0=2)   # T(0) within move_threshold of the rest pose
    assert (life.phase, life.ahead) == (Phase.RUNNING, Ahead.NONE)
    assert effects.counts["episodes"] == effects.counts["episodes_ready"] == 1
    assert effects.tubes_for == [(1, built[0])] and effects.jobs == []
    assert effects.answers == [(1, 2, 0.2, ("v0", 1, 0.2)), (1, 3, 0.3, ("v0", 2, 0.3))]


def test_rest_pose_moved_beyond_tolerance_invalidates_the_ready_tubes():
    life, effects, clock, built = make(EpisodeRule(auto=False, move_threshold=0.1))
    feed(life, [state(0.0), state(0.0)])
    run(life, effects)
    feed(life, [state(0.1, obj=5.05)], seq0=1)                # within tolerance: still ready
    assert life.ahead is Ahead.READY and effects.jobs == []
    feed(life, [state(0.2, obj=5.5)], seq0=2)                 # the box moved: the tubes no longer fit
    assert life.ahead is Ahead.NONE and life.ready is None
    assert effects.jobs == []                                 # the last build ahead was less than READY_PERIOD_S ago
    clock.now += lc.READY_PERIOD_S
    feed(life, [state(0.3, obj=5.5)], seq0=3)
    assert life.ahead is Ahead.BUILDING and effects.jobs[0].environment.t == 0.3
    run(life, effects)
    life.on_command("start")
    feed(life, [state(0.4, obj=5.0)], seq0=4)                 # the box went back: the new tubes do not fit
    assert life.phase is Phase.STARTING and [type(j) for j in effects.jobs] == [BuildStart]
    assert effects.counts["episodes_ready"] == 0


def test_ready_tubes_fit_a_sign_flipped_quaternion_but_not_a_larger_turn():
    a = state(0.0, angle=0.3)
    flipped = State(t=1.0, P=a.P, Q=-a.Q, names=a.names)
    assert fits(a, flipped, 0.1)
    assert fits(a, state(1.0, angle=0.3 + lc.READY_ROTATION_RAD / 2), 0.1)
    assert not fits(a, state(1.0, angle=0.3 + 2 * lc.READY_ROTATION_RAD), 0.1)
    assert not fits(a, state(1.0, obj=5.2), 0.1)
    other = State(t=1.0, P=a.P, Q=a.Q, names=("effector", "bin"))
    assert not fits(a, other, 0.1)


def test_failed_build_ahead_is_dropped_and_the_start_reports_it():
    life, effects, clock, _ = make(EpisodeRule(auto=False), fail=True)
    feed(life, [state(0.0)])
    run(life, effects)
    assert life.ahead is Ahead.NONE and effects.counts["no_tubes"] == 0
    life.on_command("start")
    feed(life, [state(0.1), state(0.2)], seq0=1)
    run(life, effects)
    assert effects.counts["no_tubes"] == 1 and effects.warnings == ["build"]
    assert [a[3] for a in effects.answers] == [None, None]     # answered, everything unknown


# -- starting, running, stopping ----------------------------------------------------------------
def test_samples_wait_for_the_tubes_and_are_then_answered_in_order():
    life, effects, clock, built = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.0), state(0.1, 0.3), state(0.2, 0.6)])
    assert life.phase is Phase.STARTING and effects.answers == []
    job = effects.jobs.pop()
    assert isinstance(job, BuildStart) and job.episode == 1 and job.environment.t == 0.0
    assert life.on_tubes_ready(job, life.build(job)) is None
    assert life.phase is Phase.RUNNING
    feed(life, [state(0.3, 0.9)], seq0=3)
    assert [a[:3] for a in effects.answers] == [(1, 0, 0.0), (1, 1, 0.1), (1, 2, 0.2), (1, 3, 0.3)]
    assert built[-1].fed == [0.0, 0.1, 0.2, 0.3] and effects.tubes_for == [(1, built[-1])]


def test_stop_before_the_tubes_arrive_answers_every_sample():
    life, effects, clock, built = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.1 * i, 0.3 * i) for i in range(5)])
    late = effects.jobs.pop()
    life.on_command("stop")
    assert life.phase is Phase.IDLE
    assert [a[1] for a in effects.answers] == [0, 1, 2, 3, 4]
    assert [a[3][1] for a in effects.answers] == [1, 2, 3, 4, 5]   # built at the stop, fed every sample
    assert life.on_tubes_ready(late, life.build(late)) is None       # the episode-start thread's, too late
    assert life.phase is Phase.IDLE and len(effects.answers) == 5


def test_automatic_stop_while_starting_answers_every_sample():
    life, effects, clock, built = make()
    moving = [state(0.0), state(0.1), state(0.2, 0.5), state(0.3, 1.0)]
    still = [state(0.4 + 0.1 * i, 1.0) for i in range(3)]         # 0.3 s at rest since t = 0.3: the stop
    feed(life, moving + still)
    assert life.phase is Phase.IDLE and effects.counts["episodes"] == 1
    assert [a[1] for a in effects.answers] == [2, 3, 4, 5]         # every sample of the episode
    assert effects.answers[0][3] == ("v0", 2, 0.2)                 # T(0) (t = 0.1) fed first


def test_reset_ends_the_episode_and_the_next_sample_starts_another():
    life, effects, clock, _ = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.0), state(0.1)])
    run(life, effects)
    life.on_command("reset")
    assert life.phase is Phase.IDLE
    feed(life, [state(0.2)], seq0=2)
    assert life.phase is Phase.STARTING and life.episode == 2 and life.environment.t == 0.2


def test_bad_episode_command_names_the_field_and_changes_nothing():
    life, effects, clock, _ = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.0)])
    with pytest.raises(ValueError, match=r"episode\.command: expected one of \['start', 'stop', 'reset'\], got 'halt'"):
        life.on_command("halt")
    assert life.phase is Phase.STARTING and life.episode == 1


def test_gaps_in_seq_are_counted_as_missed_states():
    life, effects, clock, _ = make()
    for seq in (0, 1, 4, 5, 9):
        life.on_state(seq, state(0.1 * seq), 0.0)
    assert effects.counts["missed_states"] == 2 + 3


def test_a_robot_that_sends_one_sample_gets_no_tubes_built_ahead():
    life, effects, clock, built = make()
    feed(life, [state(0.0)])
    assert life.ahead is Ahead.NONE and effects.jobs == [] and built == []


def test_a_seq_jump_beyond_the_queue_is_counted_apart_from_missed_states():
    life, effects, clock, _ = make()
    for seq in (0, 1, 1 + lc.MAX_SEQ_GAP + 2, 2 ** 53):
        life.on_state(seq, state(0.1), 0.0)
    assert effects.counts["seq_jump"] == 2 and effects.counts["missed_states"] == 0


def test_time_going_backwards_within_an_episode_is_dropped_and_counted():
    life, effects, clock, _ = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(1.0), state(1.1), state(-100.0), state(1.05), state(1.2)])
    run(life, effects)
    assert [a[1] for a in effects.answers] == [0, 1, 4]   # seq 2 and 3 went back in time
    assert effects.counts["time_backwards"] == 2 and effects.warnings.count("time") == 2
    life.on_command("stop")
    feed(life, [state(0.0)], seq0=5)                      # a new stream after the episode: accepted
    assert effects.counts["time_backwards"] == 2 and life.last_t == 0.0


def test_empty_library_answers_every_sample_unknown():
    life, effects, clock, _ = make(EpisodeRule(auto=False), empty=True)
    life.on_command("start")
    feed(life, [state(0.0), state(0.1)])
    run(life, effects)
    feed(life, [state(0.2)], seq0=2)
    assert [a[3] for a in effects.answers] == [None, None, None]
    assert effects.tubes_for == [(1, None)]


# -- library reloads -------------------------------------------------------------------------
def test_library_reload_mid_episode_switches_without_losing_a_sample():
    life, effects, clock, built = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.0), state(0.1)])
    run(life, effects)
    job = life.on_library(Library("v1"), 1)
    assert isinstance(job, Switch) and job.revision == 1 and len(job.history) == 2
    new = life.build(job)                                      # off the lock: fed the history so far
    feed(life, [state(0.2)], seq0=2)                           # arrives during the build: the old tubes answer
    assert effects.answers[-1][3] == ("v0", 3, 0.2)
    assert life.on_tubes_ready(job, new) is None
    assert life.phase is Phase.RUNNING and life.recognizer is new and life.tubes_revision == 1
    feed(life, [state(0.3)], seq0=3)
    assert effects.answers[-1][3] == ("v1", 4, 0.3) and new.fed == [0.0, 0.1, 0.2, 0.3]
    assert [a[0] for a in effects.answers] == [1, 1, 1, 1] and effects.tubes_for[-1] == (1, new)


def test_library_reload_while_starting_switches_once_the_tubes_come():
    life, effects, clock, built = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.0), state(0.1)])
    assert life.on_library(Library("v1"), 1) is None
    start = effects.jobs.pop()
    switch = life.on_tubes_ready(start, life.build(start))
    assert [a[3][0] for a in effects.answers] == ["v0", "v0"]   # answered with the tubes built for them
    assert isinstance(switch, Switch) and switch.library.name == "v1"
    life.on_tubes_ready(switch, life.build(switch))
    feed(life, [state(0.2)], seq0=2)
    assert effects.answers[-1][3] == ("v1", 3, 0.2)


def test_library_reload_drops_tubes_built_ahead_for_the_old_one():
    life, effects, clock, _ = make()
    feed(life, [state(0.0)])
    run(life, effects)
    assert life.on_library(Library("v1"), 1) is None and life.ahead is Ahead.NONE
    clock.now += lc.READY_PERIOD_S
    feed(life, [state(0.1)], seq0=1)
    assert life.on_library(Library("v2"), 2) is None and life.ahead is Ahead.BUILDING
    run(life, effects)                                         # built for v1: dropped
    assert life.ahead is Ahead.NONE and life.ready is None


def test_switch_overtaken_by_the_episode_end_or_failing_keeps_things_as_they_are():
    life, effects, clock, built = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.0)])
    run(life, effects)
    old = life.recognizer
    job = life.on_library(Library("v1"), 1)
    assert life.on_tubes_ready(job, None, ValueError("no box")) is None
    assert life.recognizer is old and effects.counts["bad_switch"] == 1 and effects.warnings == ["switch"]
    job = life.on_library(Library("v2"), 2)
    life.on_command("stop")
    life.on_tubes_ready(job, life.build(job))
    assert life.phase is Phase.IDLE and life.recognizer is None


def test_an_episode_too_long_to_replay_keeps_its_tubes(monkeypatch):
    monkeypatch.setattr(lc, "MAX_REPLAY", 3)
    life, effects, clock, _ = make(EpisodeRule(auto=False))
    life.on_command("start")
    feed(life, [state(0.1 * i) for i in range(5)])
    run(life, effects)
    assert len(life.history) == 3
    assert life.on_library(Library("v1"), 1) is None
    assert life.phase is Phase.RUNNING and life.tubes_revision == 0


def test_a_switch_gives_the_likelihoods_of_tubes_built_with_that_library_from_the_start():
    def tube(shift: float) -> FlowTube:
        mean = np.column_stack([np.linspace(0, 1, 20) + shift, np.zeros(20)])
        return FlowTube.from_moments(mean, np.broadcast_to(0.01 * np.eye(2), (20, 2, 2)), np.linspace(0, 1, 20),
                                     np.ones(20), n_dims=2, has_orientation=False)

    libraries = {"v0": {"a": tube(0.0)}, "v1": {"a": tube(0.0), "b": tube(0.2)}}
    effects = Effects()
    life = Lifecycle("r1", EpisodeRule(auto=False), effects, library="v0", revision=0,
                     build=lambda library, environment: Recognizer.from_tubes(libraries[library]))
    samples = [State(t=0.05 * i, P=np.array([[0.05 * i, 0.0]]), Q=np.array([[1.0, 0, 0, 0]]), names=("effector",))
               for i in range(20)]
    life.on_command("start")
    feed(life, samples[:10])
    run(life, effects)
    job = life.on_library("v1", 1)
    life.on_tubes_ready(job, life.build(job))
    feed(life, samples[10:], seq0=10)
    fresh = Recognizer.from_tubes(libraries["v1"])
    expected = [fresh.update(s) for s in samples][-1]
    assert effects.answers[-1][3].labels == expected.labels
    np.testing.assert_allclose(effects.answers[-1][3].ll, expected.ll, rtol=1e-12)


# -- invalid transitions --------------------------------------------------------------------
def test_events_with_no_transition_raise():
    life, effects, clock, _ = make(EpisodeRule(auto=False))
    env = state(0.0)
    with pytest.raises(LifecycleError, match="episode 3, which has not begun"):
        life.on_tubes_ready(BuildStart(3, Library("v0"), 0, env), None)
    with pytest.raises(LifecycleError, match="not asked for"):
        life.on_tubes_ready(BuildAhead(Library("v0"), 0, env), None)
    with pytest.raises(LifecycleError, match="revision 0 after 0"):
        life.on_library(Library("v0"), 0)
    with pytest.raises(TypeError, match="job: expected BuildAhead, BuildStart or Switch, got str"):
        life.on_tubes_ready("tubes", None)
    with pytest.raises(LifecycleError, match="no transition 'tubes' from IDLE"):
        life._go("tubes")
    assert (life.phase, life.ahead) == (Phase.IDLE, Ahead.NONE)


def test_every_phase_transition_leads_to_a_phase_and_every_phase_is_reachable():
    targets = {to for to in lc._PHASES.values()} | {frm for frm, _ in lc._PHASES}
    assert targets == set(Phase)
    assert {to for to in lc._AHEAD.values()} | {frm for frm, _ in lc._AHEAD} == set(Ahead)
