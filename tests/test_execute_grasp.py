"""pft.execute.grasp: a grasp in mid-motion bends the path onto the object, smoothly, leaving start and end."""

from __future__ import annotations

import numpy as np
import pytest
from execute_scene import scene, tube

from pft.execute import plan_execution
from pft.execute.grasp import bend_to_grasp, closing_sample, grasp_mahalanobis, grasp_object, grasp_target
from pft.execute.obstacles import mahalanobis
from pft.trajectory import State

RATE = 500.0


def _line(T: int = 1001):
    t = np.arange(T) / RATE
    s = t / t[-1]
    p = np.stack([s, np.zeros(T), np.zeros(T)], axis=1)
    v = np.tile([1.0 / t[-1], 0.0, 0.0], (T, 1))
    grip = np.zeros(T, np.int64)
    grip[400:800] = 1
    return t, p, v, grip


def _wide(p: np.ndarray, sigma: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """A tube about ``p (T, 3)``: its mean and an isotropic covariance of ``sigma`` m."""
    return p, np.tile(np.eye(3) * sigma ** 2, (len(p), 1, 1))


def test_the_hand_is_on_the_target_when_it_closes_and_start_and_end_stay():
    t, p, v, grip = _line()
    target = p[400] + [0.0, 0.08, -0.03]
    bent, vb = bend_to_grasp(t, p, v, grip, target, *_wide(p))
    assert closing_sample(grip) == 400
    np.testing.assert_allclose(bent[400], target)
    np.testing.assert_allclose(bent[0], p[0])
    np.testing.assert_allclose(bent[800:], p[800:])          # back on the path when the hand opens
    finite = np.diff(bent, axis=0) * RATE                    # the velocity is the path's derivative
    assert np.max(np.abs(finite - 0.5 * (vb[1:] + vb[:-1]))) < 1e-3
    assert np.max(np.linalg.norm(np.diff(vb, axis=0), axis=1)) < 0.01   # no velocity jump


def test_no_closing_or_a_closing_before_the_join_leaves_the_path():
    t, p, v, grip = _line()
    same = bend_to_grasp(t, p, v, np.zeros_like(grip), p[400] + 0.1, *_wide(p))
    assert same[0] is p and same[1] is v
    late = bend_to_grasp(t, p, v, grip, p[400] + 0.1, *_wide(p), t_from=t[500])
    assert late[0] is p
    assert closing_sample(None) is None and closing_sample(np.ones(5, np.int64)) is None


def test_the_bend_keeps_inside_the_tube_where_it_can():
    t, p, v, grip = _line()
    mean, cov = _wide(p, 0.005)                      # narrow, except for 0.3 s around the closing
    near = np.abs(t - t[400]) <= 0.3
    cov[near] = np.eye(3) * 0.03 ** 2
    target = p[400] + [0.0, 0.06, 0.0]             # 2 sigma off where the tube is wide
    bent, _ = bend_to_grasp(t, p, v, grip, target, mean, cov)
    np.testing.assert_allclose(bent[400], target)
    assert np.max(mahalanobis(bent, mean, cov)) <= 3.0
    gentle = bend_to_grasp(t, p, v, grip, target, *_wide(p, 0.03))[0]   # chosen against a wide tube: 1.5 s
    assert np.max(mahalanobis(gentle, mean, cov)) > 3.0
    assert grasp_mahalanobis(t, grip, target, mean, cov) == pytest.approx(2.0)
    far = p[400] + [0.0, 0.15, 0.0]                  # 5 sigma off: no bend stays inside, and it is said
    assert grasp_mahalanobis(t, grip, far, mean, cov) == pytest.approx(5.0)
    assert np.max(mahalanobis(bend_to_grasp(t, p, v, grip, far, mean, cov)[0], mean, cov)) > 3.0


def test_the_grasped_object_is_the_nearest_within_reach():
    state = State(0.0, np.array([[0.0, 0, 0], [0.5, 0, 0], [0.62, 0, 0]]), np.tile([1.0, 0, 0, 0], (3, 1)),
                  ("effector", "ball", "cup"))
    assert grasp_object(state, np.array([0.58, 0.0, 0.0])) == "cup"
    assert grasp_object(state, np.array([0.45, 0.05, 0.0])) == "ball"
    assert grasp_object(state, np.array([0.5, 0.5, 0.0])) is None


def test_ball_to_bin_closes_on_the_ball():
    """world3d's ball_to_bin: the generalized tube's grasp lands off the ball; the bend puts it on."""
    ball_tube, initial = tube("ball_to_bin"), scene("ball_to_bin")
    free = plan_execution(ball_tube, rate_hz=RATE)
    target = grasp_target(free, initial)
    np.testing.assert_allclose(target, initial.P[initial.index("ball")])
    ex = plan_execution(ball_tube, rate_hz=RATE, grasp_at=target)
    c = closing_sample(ex.channels["gripper"])
    assert np.linalg.norm(ex.p[c] - target) < 1e-9
    # the report says whether the ball lies inside the tube, and so whether the bent path can
    m = ex.report.grasp_mahalanobis
    assert m == pytest.approx(float(mahalanobis(target[None], free.p[c][None], free.cov[c][None])[0]))
    assert ex.report.collision_free == (ex.report.max_mahalanobis <= 3.0)
    assert m <= 3.0 or not ex.report.collision_free
    off = target + 10 * np.sqrt(np.linalg.eigvalsh(free.cov[c])[-1]) * np.array([0.0, 0.0, 1.0])
    far = plan_execution(ball_tube, rate_hz=RATE, grasp_at=off)
    assert far.report.grasp_mahalanobis > 3.0 and not far.report.collision_free
    np.testing.assert_allclose(ex.p[[0, -1]], free.p[[0, -1]], atol=1e-9)
    with pytest.raises(ValueError, match="grasp_at"):
        plan_execution(ball_tube, rate_hz=RATE, grasp_at=[0.0, np.nan, 0.0])
