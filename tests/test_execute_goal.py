"""pft.execute.goal: the motion ends on the task's end target, smoothly, stiffer near it as its precision says."""

from __future__ import annotations

import numpy as np
import pytest
from execute_scene import learned, scene, tube

from pft.execute import Current, end_target, mirror_state, plan_execution
from pft.execute.compliance import translational_stiffness
from pft.execute.limits import DEFAULT_LIMITS
from pft.trajectory import State

RATE = 500.0


def test_go_home_ends_at_home_and_is_stiffer_there():
    home, entry, initial = tube("go_home"), learned("go_home"), scene("go_home")
    goal = end_target(entry, initial)
    v = entry.features.best("P", "absEnd")
    np.testing.assert_allclose(goal[0], v.mean)               # go_home's end is a pose of the world
    free = plan_execution(home, rate_hz=RATE)
    ex = plan_execution(home, rate_hz=RATE, goal=goal)
    np.testing.assert_allclose(ex.p[-1], goal[0], atol=1e-9)
    np.testing.assert_allclose(ex.p[0], free.p[0], atol=1e-9)  # the start stays anchored
    finite = np.diff(ex.p, axis=0) * RATE                      # the velocity is the bent path's derivative
    mid = 0.5 * (ex.velocity[1:] + ex.velocity[:-1])
    assert np.max(np.linalg.norm(finite - mid, axis=1)) < 0.02 * np.max(np.linalg.norm(ex.velocity, axis=1))
    assert np.max(np.linalg.norm(np.diff(ex.velocity, axis=0), axis=1)) < 0.01   # no velocity jump
    k_free, k_goal = np.linalg.eigvalsh(free.stiffness[-1]), np.linalg.eigvalsh(ex.stiffness[-1])
    assert k_goal[0] > 2 * k_free[0]                           # the soft axis of the tube's end stiffened
    np.testing.assert_allclose(ex.stiffness[0], free.stiffness[0], atol=1e-9 * np.max(free.stiffness[0]))
    np.testing.assert_allclose(ex.cov, free.cov)               # the tube still bounds the path
    # a target inside the tube's end keeps the bent path inside the tube
    assert ex.report.collision_free == (ex.report.max_mahalanobis <= 3.0)


def test_the_end_follows_an_object_that_stays_put():
    entry, initial = learned("ball_to_bin"), scene("ball_to_bin")
    v = entry.features.best("P", "relEffEnd", entry.features.static_points)
    assert v is not None and v.name == "bin"
    p, cov = end_target(entry, initial)
    moved = initial.P.copy()
    moved[initial.index("bin")] += [0.05, -0.02, 0.0]
    shifted = State(initial.t, moved, initial.Q, initial.names, initial.C, initial.D, initial.sizes)
    p2, cov2 = end_target(entry, shifted)
    np.testing.assert_allclose(p2 - p, [0.05, -0.02, 0.0], atol=1e-12)
    np.testing.assert_allclose(cov2, cov)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    pm, _ = end_target(entry, initial, mirror=True)              # the other arm ends on the mirrored goal
    pt, _ = end_target(entry, mirror_state(initial))
    np.testing.assert_allclose(pm, pt * [1.0, -1.0, 1.0])


def test_without_an_end_variable_there_is_no_goal():
    assert end_target(learned("unwind_cable"), scene("unwind_cable")) is None


def test_the_stiffness_near_the_end_is_that_of_the_product_of_the_two_gaussians():
    home, entry, initial = tube("go_home"), learned("go_home"), scene("go_home")
    goal = end_target(entry, initial)
    ex = plan_execution(home, rate_hz=RATE, goal=goal)
    product = np.linalg.inv(np.linalg.inv(ex.cov[-1]) + np.linalg.inv(goal[1]))
    np.testing.assert_allclose(ex.stiffness[-1], translational_stiffness(product[None], DEFAULT_LIMITS)[0],
                               rtol=1e-6)


def test_a_bad_goal_names_the_field():
    home = tube("go_home")
    with pytest.raises(ValueError, match="goal"):
        plan_execution(home, rate_hz=RATE, goal=np.zeros(3))
    with pytest.raises(ValueError, match="goal position"):
        plan_execution(home, rate_hz=RATE, goal=([0.0, np.nan, 0.0], np.eye(3)))
    with pytest.raises(ValueError, match="goal covariance"):
        plan_execution(home, rate_hz=RATE, goal=([0.0, 0.0, 0.0], -np.eye(3)))
    with pytest.raises(ValueError, match="goal covariance"):
        plan_execution(home, rate_hz=RATE, goal=([0.0, 0.0, 0.0], np.eye(2)))


def test_a_join_longer_than_the_rest_of_the_motion_still_ends_on_the_goal_inside_the_tube():
    ball, entry, initial = tube("ball_to_bin"), learned("ball_to_bin"), scene("ball_to_bin")
    goal = end_target(entry, initial)
    late = int(0.9 * ball.n_steps)   # the recognizer ran ahead: the arm is far behind the matched step
    current = Current(ball.positions[int(0.3 * ball.n_steps)], np.zeros(3), ball.orientations[late])
    ex = plan_execution(ball, rate_hz=RATE, start=late, current=current, goal=goal)
    assert ex.report.join_time > ex.tube_time[-1] - ex.tube_time[0]
    np.testing.assert_allclose(ex.p[0], current.p, atol=1e-9)
    np.testing.assert_allclose(ex.p[-1], goal[0], atol=1e-9)
    assert ex.report.collision_free and ex.report.max_mahalanobis < 3.0
