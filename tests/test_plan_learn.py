import numpy as np
import pytest

from pft import TaskLibrary, Trajectory
from pft.datasets.plans2d import PLANS, generate_activity, generate_plan
from pft.geometry import qmul, slerp
from pft.library import UNKNOWN
from pft.plan import (Verdict, add_keyframes, auto_segment, learn_plan, segmentation_error,
                      vote_sequence)


@pytest.fixture(scope="module")
def known():
    """A library knowing every activity of "box to x, then bin"."""
    lib = TaskLibrary()
    for i, a in enumerate(PLANS["box_x_bin"]):
        lib.learn_activity(a, generate_activity(a, 8, rng=10 + i), n_envs=5, rng=i)
    return lib


def _subset(lib, labels):
    return TaskLibrary([lib[lb] for lb in labels])


def _copy(lib):
    return TaskLibrary(list(lib))


def test_plan_of_known_activities(known):
    lib = _copy(known)
    trials = generate_plan("box_x_bin", 6, n_keyed=3, rng=1)
    res = learn_plan(lib, "box_x_bin", [t.traj for t in trials], n_envs=5, rng=0)
    assert res.vote.sequence == PLANS["box_x_bin"]
    assert res.new_activities == () and res.sequence == PLANS["box_x_bin"]
    entry = lib["box_x_bin"]
    assert entry.subtasks == PLANS["box_x_bin"] and entry.tubes == () and entry.n_demos == 6
    assert res.vote.fractions.shape == (4, len(known) + 1)
    np.testing.assert_allclose(res.vote.fractions.sum(axis=1), 1.0)
    assert [t.status for t in res.trials[:3]] == ["keyframed"] * 3
    for seg, trial in zip(res.trials[3:], trials[3:]):
        assert seg.status == "accepted" and seg.method == "motion_variables"
        assert segmentation_error(seg.keyframes, trial.truth, trial.traj.n_steps) < 0.1
    # plan-level motion variables: start modes of the first activity, end modes of the last (Alg. 6.7)
    modes = {v.mode for v in entry.features.variables}
    assert modes == {"absStart", "relEffStart", "absEnd", "relEffEnd"}
    # the plan's tube concatenates its activities' tubes; the whole trial is recognized as the plan
    state = trials[4].traj.initial_state()
    tube = lib.tubes_from_here(state, ["box_x_bin"])["box_x_bin"]
    parts = [lib[a].tube_for(state).n_steps for a in PLANS["box_x_bin"]]
    assert tube.n_steps == sum(parts)
    assert np.all(np.diff(tube.time_mean) >= -1e-9)
    first = lib["reach_box"].tube_for(state)
    np.testing.assert_allclose(tube.time_mean[first.n_steps], first.duration + lib["box_to_x"].tube_for(
        state).time_mean[0], atol=1e-9)
    # the box was reached: the second part (box to x) starts at the box
    np.testing.assert_allclose(tube.positions[first.n_steps], state.position("box"), atol=0.3)


def test_plan_with_unknown_activities_learned_under_new_labels(known):
    lib = _subset(known, ["reach_box", "box_to_bin"])
    trials = generate_plan("box_bin_ball_x", 6, n_keyed=3, rng=2)
    names = {2: "get_ball", 3: "ball_home", 4: "finish"}
    calls = []

    def new_label(i, segments):
        calls.append((i, len(segments)))
        return names[i]

    res = learn_plan(lib, "box_bin_ball_x", [t.traj for t in trials], new_label=new_label, threshold=0.0,
                     n_envs=5, rng=0)
    assert res.vote.sequence == ("reach_box", "box_to_bin", UNKNOWN, UNKNOWN, UNKNOWN)
    assert res.sequence == ("reach_box", "box_to_bin", "get_ball", "ball_home", "finish")
    assert calls == [(2, 3), (3, 3), (4, 3)]                 # named from the 3 keyframe trials' segments
    assert set(res.new_activities) == set(names.values()) <= set(lib.labels)
    assert lib["get_ball"].n_demos == 6                       # finally pre-learned from every segmented trial
    errors = [segmentation_error(s.keyframes, t.truth, t.traj.n_steps) for s, t in zip(res.trials, trials)]
    assert max(errors) < 0.1
    # default labels are generated from the plan's label
    lib2 = _subset(known, ["reach_box", "box_to_bin"])
    res2 = learn_plan(lib2, "bbbx", [t.traj for t in trials], n_envs=3, rng=0)
    assert res2.new_activities == ("bbbx.3", "bbbx.4", "bbbx.5")
    # learning the plan again replaces it; the activities it learned before are now known
    res3 = learn_plan(lib2, "bbbx", [t.traj for t in trials[:4]], n_envs=3, rng=0)
    assert res3.vote.sequence == res2.sequence and res3.new_activities == ()
    assert lib2["bbbx"].n_demos == 4 - len(res3.pending)


def _smooth(u):
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def _turn_trial(rng, qa, qb):
    """3-D effector wandering at random while turning to orientation qa, then to qb."""
    n1, n2 = int(rng.integers(30, 40)), int(rng.integers(30, 40))
    q0 = rng.normal(size=4)
    q0 /= np.linalg.norm(q0)
    u1, u2 = _smooth(np.linspace(0, 1, n1)), _smooth(np.linspace(0, 1, n2))[1:]
    Q = np.vstack([slerp(np.broadcast_to(q0, (n1, 4)), np.broadcast_to(qa, (n1, 4)), u1),
                   slerp(np.broadcast_to(qa, (n2 - 1, 4)), np.broadcast_to(qb, (n2 - 1, 4)), u2)])
    p = rng.uniform(-1, 1, size=(3, 3))
    P = np.vstack([p[0] + u1[:, None] * (p[1] - p[0]), p[1] + u2[:, None] * (p[2] - p[1])])
    P += rng.normal(0, 0.005, size=P.shape)
    t = np.arange(len(P)) * 0.05
    return Trajectory.from_arrays(t, P, Q), np.array([n1 - 1])


def test_orientation_driven_segmentation_in_3d():
    rng = np.random.default_rng(5)
    qa = np.array([np.cos(0.6), np.sin(0.6), 0.0, 0.0])
    qb = qmul(qa, np.array([np.cos(0.7), 0.0, 0.0, np.sin(0.7)]))
    data = [_turn_trial(rng, qa, qb) for _ in range(7)]
    demos = [add_keyframes(tr, k) if i < 3 else tr for i, (tr, k) in enumerate(data)]
    lib = TaskLibrary()
    res = learn_plan(lib, "turn_twice", demos, n_envs=3, rng=0)   # an empty library: everything is new
    assert res.vote.sequence == (UNKNOWN, UNKNOWN)
    first, second = res.sequence
    assert not [v for v in lib[first].features.relevant() if v.kind == "P"]   # positions say nothing here
    keyed = [(k, tr.n_steps) for tr, k in data[:3]]
    for tr, truth in data[3:]:
        p = auto_segment(tr, res.sequence, lib, keyed)
        assert p.method == "motion_variables" and p.sources[0].startswith("Q absEnd")
        assert abs(int(p.keyframes[0]) - int(truth[0])) <= 3


def _corner_trial(rng):
    """2-D effector moving right by a random length, then up by a random length: no motion variable fixes
    where the corner is (random start, lengths vary more than the relevance threshold)."""
    a, b = rng.uniform(1.0, 4.0, size=2)
    n1, n2 = int(rng.integers(25, 35)), int(rng.integers(25, 35))
    p0 = rng.uniform(0, 8, size=2)
    u1, u2 = _smooth(np.linspace(0, 1, n1)), _smooth(np.linspace(0, 1, n2))[1:]
    P = np.vstack([p0 + np.outer(u1, [a, 0.0]), p0 + [a, 0.0] + np.outer(u2, [0.0, b])])
    P += rng.normal(0, 0.01, size=P.shape)
    return Trajectory.from_arrays(np.arange(len(P)) * 0.1, P), np.array([n1 - 1])


def test_no_motion_variable_applies_so_the_optimizer_is_used():
    rng = np.random.default_rng(3)
    data = [_corner_trial(rng) for _ in range(6)]
    demos = [add_keyframes(tr, k) if i < 3 else tr for i, (tr, k) in enumerate(data)]
    lib = TaskLibrary()
    res = learn_plan(lib, "corner", demos, n_envs=3, threshold=0.0, rng=0)
    for seg, (tr, truth) in zip(res.trials[3:], data[3:]):
        assert seg.method == "motion_variables+recognition_optimization"
        assert seg.status == "accepted"
        assert segmentation_error(seg.keyframes, truth, tr.n_steps) < 0.15


def test_validate_is_called_for_low_confidence_trials_and_its_corrections_are_used(known):
    lib = _copy(known)
    trials = generate_plan("box_x_bin", 6, n_keyed=3, rng=4)
    calls = []

    def validate(proposals):
        calls.append([p.trial for p in proposals])
        if len(calls) == 1:   # none is right: give the keyframes of one trial
            j = proposals[0].trial
            return Verdict(keyframes={j: trials[j].truth})
        return Verdict(accepted=[p.trial for p in proposals])

    res = learn_plan(lib, "box_x_bin", [t.traj for t in trials], validate=validate, threshold=1.0,
                     n_envs=3, rng=0)
    assert calls == [[3, 4, 5], [4, 5]]
    status = {t.trial: t for t in res.trials}
    assert status[3].status == "corrected" and status[3].keyframes.tolist() == trials[3].truth.tolist()
    assert status[4].status == status[5].status == "validated"
    assert not res.pending and lib["box_x_bin"].n_demos == 6


def test_without_validate_low_confidence_trials_are_reported_not_accepted(known):
    lib = _copy(known)
    trials = generate_plan("box_x_bin", 5, n_keyed=3, rng=4)
    res = learn_plan(lib, "box_x_bin", [t.traj for t in trials], threshold=1.0, n_envs=3, rng=0)
    assert [t.trial for t in res.pending] == [3, 4]
    assert all(0.0 <= t.confidence < 1.0 for t in res.pending)
    assert lib["box_x_bin"].n_demos == 3                      # only the keyframe trials were used
    assert "need validation: trials [3, 4]" in res.summary()
    assert lib["box_x_bin"].extra["plan"]["segmentations"][3]["status"] == "pending"


def test_bad_input(known):
    lib = _copy(known)
    trials = generate_plan("box_x_bin", 4, n_keyed=2, rng=6)
    other = generate_plan("box_bin_ball_x", 1, n_keyed=1, rng=6)[0]
    with pytest.raises(ValueError, match=r"demos\[2\]: 5 segments .* but demos\[0\] has 4"):
        learn_plan(lib, "p", [trials[0].traj, trials[1].traj, other.traj])
    with pytest.raises(ValueError, match="at least one demonstration"):
        learn_plan(lib, "p", [])
    with pytest.raises(ValueError, match="'reach_box' is an activity"):
        learn_plan(lib, "reach_box", [t.traj for t in trials])
    with pytest.raises(ValueError, match="no trial has keyframes"):
        learn_plan(lib, "p", [t.traj for t in trials[2:]])
    with pytest.raises(ValueError, match="method: expected one of"):
        learn_plan(lib, "p", [t.traj for t in trials], method="guess")
    with pytest.raises(ValueError, match="at least one keyframe trial"):
        vote_sequence(lib, [])
    assert "p" not in lib
