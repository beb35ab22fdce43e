import numpy as np
import pytest

from pft import Trajectory
from pft.plan.keyframes import (KEY, add_keyframes, bounds, check_keyframes, has_keyframes, keyframes_of,
                                proportional_keyframes, segmentation_error, split, step_labels, strip_keyframes)


def _line(n=12):
    t = np.arange(n) * 0.1
    P = np.stack([np.arange(n, dtype=float), np.zeros(n)], axis=1)
    return Trajectory.from_arrays(t, P)


def test_proportional_initialization_worked_example_of_sec_6_3():
    # 120 samples; keyframe trials [5, 20]/40, [30, 60]/80, [25, 75]/100 -> 120/3 * (...) = [30, 80]
    k = proportional_keyframes(120, [([5, 20], 40), ([30, 60], 80), ([25, 75], 100)])
    assert k.tolist() == [30, 80]
    assert k.dtype == np.int64


def test_proportional_initialization_stays_strictly_inside():
    # fractions that round onto each other or onto the ends are pushed apart
    k = proportional_keyframes(5, [([1, 2, 3], 100)])
    assert k.tolist() == [1, 2, 3]
    with pytest.raises(ValueError, match="cannot hold 4 keyframes"):
        proportional_keyframes(5, [([1, 2, 3, 4], 100)])
    with pytest.raises(ValueError, match="at least one keyframe trial"):
        proportional_keyframes(10, [])


def test_add_split_and_read_back():
    traj = add_keyframes(_line(12), [4, 8])
    assert has_keyframes(traj)
    assert keyframes_of(traj).tolist() == [4, 8]
    assert traj.D[KEY].tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]
    segs = split(traj)
    assert [s.n_steps for s in segs] == [5, 5, 4]          # adjacent segments share their boundary sample
    assert [s.P[0, 0, 0] for s in segs] == [0.0, 4.0, 8.0]
    assert all(KEY not in s.D for s in segs)
    assert not has_keyframes(_line()) and keyframes_of(_line()).size == 0
    assert KEY not in strip_keyframes(traj).D
    assert bounds(np.array([4, 8]), 12).tolist() == [0, 4, 8, 11]


def test_step_labels_and_error_rate():
    assert step_labels([2, 4], 6).tolist() == [0, 0, 1, 1, 2, 2]
    assert segmentation_error([3], [2], 10) == pytest.approx(0.1)
    assert segmentation_error([2, 5], [2, 5], 8) == 0.0


@pytest.mark.parametrize("bad, match", [([0, 5], "must lie in 1..10"), ([5, 11], "must lie in 1..10"),
                                        ([6, 6], "strictly increasing"), ([2.5], "integer")])
def test_bad_keyframes(bad, match):
    with pytest.raises(ValueError, match=match):
        check_keyframes(bad, 12)
