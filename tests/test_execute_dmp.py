"""pft.baselines.dmp: the movement_primitives DMP with its obstacle coupling runs on the scenes pft executes."""

from __future__ import annotations

import numpy as np
import pytest
from execute_scene import tube

from pft.baselines.dmp import dmp_execution
from pft.execute import Obstacle, plan_execution

RATE = 100.0


@pytest.fixture(scope="module")
def ball():
    return tube("ball_to_bin")


def test_the_dmp_reproduces_the_tube_mean(ball):
    path = dmp_execution(ball, rate_hz=RATE)
    ex = plan_execution(ball, rate_hz=RATE)
    n = min(len(path.p), len(ex.p))
    assert abs(len(path.p) - len(ex.p)) <= 2
    assert np.max(np.linalg.norm(path.p[:n] - ex.p[:n], axis=1)) < 0.01
    assert np.linalg.norm(path.p[-1] - ex.p[-1]) < 0.005
    assert path.velocity.shape == path.p.shape


def test_the_coupling_term_pushes_away_from_an_obstacle_on_the_path(ball):
    ex = plan_execution(ball, rate_hz=RATE)
    obstacle = Obstacle.of(ex.p[len(ex) // 2], 0.01)
    plain = dmp_execution(ball, rate_hz=RATE)
    coupled = dmp_execution(ball, rate_hz=RATE, obstacles=[obstacle])
    assert np.min(obstacle.distance(coupled.p)[0]) > np.min(obstacle.distance(plain.p)[0]) + 0.005
    assert np.linalg.norm(coupled.p[-1] - plain.p[-1]) < 0.02


def test_bad_arguments_are_named(ball):
    with pytest.raises(ValueError, match="rate_hz"):
        dmp_execution(ball, rate_hz=-1.0)
    with pytest.raises(ValueError, match="n_weights"):
        dmp_execution(ball, rate_hz=RATE, n_weights=1)


def test_the_dmp_ends_on_the_goal_it_is_given(ball):
    plain = dmp_execution(ball, rate_hz=RATE)
    goal = plain.p[-1] + [0.03, -0.02, 0.01]
    moved = dmp_execution(ball, rate_hz=RATE, goal=goal)
    assert np.linalg.norm(moved.p[-1] - goal) < 0.005
    assert np.linalg.norm(moved.p[0] - plain.p[0]) < 1e-9
    with pytest.raises(ValueError, match="goal"):
        dmp_execution(ball, rate_hz=RATE, goal=[0.0, np.nan, 0.0])
