import numpy as np
import pytest

from pft.datasets.plans2d import (DONE_POINT, MIN_CARRY, PLANS, generate_activity, generate_plan,
                                  plan_environment)
from pft.datasets.world2d import NAMES, X_POINT
from pft.plan.keyframes import has_keyframes, keyframes_of, split


def test_same_seed_same_arrays_and_keyed_trials():
    a = generate_plan("box_bin_ball_x", 5, n_keyed=3, rng=4)
    b = generate_plan("box_bin_ball_x", 5, n_keyed=3, rng=4)
    for ta, tb in zip(a, b):
        np.testing.assert_array_equal(ta.traj.P, tb.traj.P)
        np.testing.assert_array_equal(ta.truth, tb.truth)
    assert [t.keyed for t in a] == [True, True, True, False, False]
    for t in a:
        assert t.traj.names == NAMES and t.traj.P.shape[2] == 2
        assert len(t.truth) == len(PLANS["box_bin_ball_x"]) - 1
        assert has_keyframes(t.traj) == t.keyed
        if t.keyed:
            np.testing.assert_array_equal(keyframes_of(t.traj), t.truth)   # ground truth kept for scoring


@pytest.mark.parametrize("plan", sorted(PLANS))
def test_objects_move_with_the_effector_and_done_ends_upper_right(plan):
    trial = generate_plan(plan, 1, n_keyed=1, rng=2)[0]
    traj, seq = trial.traj, PLANS[plan]
    segs = split(traj)
    assert len(segs) == len(seq)
    box = traj.index("box")
    for seg, activity in zip(segs, seq):
        moved = np.linalg.norm(seg.P[-1, box] - seg.P[0, box])
        if activity.startswith("box_to"):
            # carried: the box keeps its offset to the effector (up to sensor noise)
            offset = seg.P[:, box] - seg.P[:, 0]
            assert moved > 1.0 and np.ptp(offset, axis=0).max() < 0.15
        elif activity.startswith("reach"):
            assert moved < 0.1
    assert np.linalg.norm(traj.P[-1, 0] - DONE_POINT) < 1.5
    assert traj.P[-1, 0, 0] > 7.5 and traj.P[-1, 0, 1] > 5.5


def test_environment_and_activity_demos():
    env = plan_environment(3)
    assert np.linalg.norm(env.bin - X_POINT) >= MIN_CARRY and np.linalg.norm(env.ball - X_POINT) >= MIN_CARRY
    demos = generate_activity("box_to_bin", 3, rng=1)
    for d in demos:
        bin_ = d.P[0, d.index("bin")]
        assert np.linalg.norm(d.P[-1, d.index("box")] - bin_) < 0.5    # the box ends in the bin
        assert np.linalg.norm(d.P[0, 0] - d.P[0, d.index("box")]) < 0.5  # and starts in hand


def test_bad_arguments():
    with pytest.raises(ValueError, match="plan: expected one of"):
        generate_plan("tidy_up", 3)
    with pytest.raises(ValueError, match="n_keyed"):
        generate_plan("box_x_bin", 3, n_keyed=4)
    with pytest.raises(ValueError, match="activity: expected one of"):
        generate_activity("juggle", 2)
