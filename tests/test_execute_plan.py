"""pft.execute.plan_execution: the tube's mean at the controller's rate, with the demonstrations' timing, and
the join from the robot's current pose at the recognizer's matched step (no jump in position or velocity)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from execute_scene import tube

from pft.execute import Current, ExecutionLimits, plan_execution
from pft.execute.compliance import angular_spread
from pft.execute.nominal import Nominal
from pft.geometry import qangle, qmul
from pft.tube import FlowTube, layout
from services.schema.command import CommandMessage

RATE = 500.0


def _max_step(p: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)))


@pytest.fixture(scope="module")
def ball() -> FlowTube:
    return tube("ball_to_bin")


def test_from_step_zero_follows_the_tube_with_its_timing(ball):
    ex = plan_execution(ball, rate_hz=RATE)
    assert np.allclose(np.diff(ex.t), 1.0 / RATE)
    assert ex.duration == pytest.approx(ball.time_mean[-1] - ball.time_mean[0], abs=1.0 / RATE)
    # At each tube step's mean time the execution is at that step's mean position (the spline only smooths).
    i = np.searchsorted(ex.t, ball.time_mean - ball.time_mean[0]).clip(0, len(ex) - 1)
    assert np.max(np.linalg.norm(ex.p[i] - ball.positions, axis=1)) < 0.005
    assert np.all(np.abs(ex.tube_step[i] - np.arange(ball.n_steps)) <= 1)
    assert np.all(np.diff(ex.tube_step) >= 0) and ex.tube_step[-1] == ball.n_steps - 1
    assert ex.report.collision_free and ex.report.join_time == 0.0 and ex.report.max_mahalanobis < 0.5


def test_velocity_is_the_derivative_of_the_path(ball):
    ex = plan_execution(ball, rate_hz=RATE)
    finite = np.diff(ex.p, axis=0) * RATE
    mid = 0.5 * (ex.velocity[1:] + ex.velocity[:-1])
    peak = np.max(np.linalg.norm(ex.velocity, axis=1))
    assert np.max(np.linalg.norm(finite - mid, axis=1)) < 0.02 * peak
    assert np.linalg.norm(ex.velocity[0]) < 0.1 * peak and np.linalg.norm(ex.velocity[-1]) < 0.1 * peak


def test_orientations_are_unit_sign_continuous_and_on_the_tube(ball):
    ex = plan_execution(ball, rate_hz=RATE)
    assert np.allclose(np.linalg.norm(ex.q, axis=1), 1.0)
    assert np.all(np.sum(ex.q[1:] * ex.q[:-1], axis=1) > 0)
    nominal = Nominal.of(ball)
    spread = angular_spread(ball.orientations, nominal.orientation_covariance()).max(axis=1)
    # where the demonstrations agree on the orientation the path keeps within one spread of the mean
    assert np.all(qangle(nominal.orientation(nominal.times), ball.orientations) < spread)
    i = np.searchsorted(ex.tube_time, nominal.times).clip(0, len(ex) - 1)
    assert np.all(qangle(ex.q[i], ball.orientations) < spread + 0.01)


def _turning_speed(q: np.ndarray) -> np.ndarray:
    """rad/s between consecutive samples of ``q (T, 4)`` at :data:`RATE`."""
    return qangle(q[1:], q[:-1]) * RATE


def test_a_mean_that_turns_faster_than_the_wrist_may_is_slowed_there():
    home = tube("go_home")   # from any heading to a fixed one: the demonstrators turn the tool fast
    nominal = Nominal.of(home)
    limits = ExecutionLimits()
    assert np.max(nominal.angular_speed(nominal.times)) > 2 * limits.max_angular_speed
    ex = plan_execution(home, rate_hz=RATE)
    assert np.max(_turning_speed(ex.q)) <= limits.max_angular_speed * 1.01
    assert ex.duration > nominal.duration   # slowed where it turns, nowhere hurried
    assert np.all(np.diff(ex.tube_time) <= 1.0 / RATE + 1e-12) and np.all(np.diff(ex.tube_time) >= 0)
    assert ex.tube_time[-1] == pytest.approx(nominal.duration)
    finite = np.diff(ex.p, axis=0) * RATE   # the feed-forward velocity is the slowed path's
    mid = 0.5 * (ex.velocity[1:] + ex.velocity[:-1])
    assert np.max(np.linalg.norm(finite - mid, axis=1)) < 0.02 * np.max(np.linalg.norm(ex.velocity, axis=1))


def test_a_mean_that_swings_where_the_demonstrations_disagree_is_bridged(ball):
    # one step's mean turned by 140° about the tool axis, where the orientation spread is wide (0.6 rad)
    q0 = layout(3, ball.has_velocity, False)[1]
    k = ball.n_steps // 2
    mean, cov = ball.mean.copy(), ball.cov.copy()
    turn = np.array([np.cos(0.7 * np.pi), 0.0, 0.0, np.sin(0.7 * np.pi)])
    mean[k, q0:q0 + 4] = qmul(ball.orientations[k], turn)
    cov[k - 10:k + 11, q0:q0 + 4, q0:q0 + 4] += 0.09 * np.eye(4)
    swung = dataclasses.replace(ball, mean=mean, cov=cov)
    nominal = Nominal.of(swung)
    q = nominal.orientation(nominal.times)
    assert qangle(q[k], ball.orientations[k]) < 0.3   # the swing is not followed
    assert np.max(_turning_speed(plan_execution(swung, rate_hz=RATE).q)) <= ExecutionLimits().max_angular_speed * 1.01


def test_gripper_follows_the_tube_and_setpoints_are_command_messages(ball):
    ex = plan_execution(ball, rate_hz=RATE)
    ch = ball.discrete[0]
    expected = ch.values[np.argmax(ch.log_prob[:, :-1], axis=1)]
    assert np.array_equal(ex.channels["gripper"], expected[ex.tube_step])
    assert set(np.unique(ex.channels["gripper"])) == {0, 1}
    for i in (0, len(ex) // 2, len(ex) - 1):
        msg = CommandMessage(robot="wam1", execution=1, seq=i, **ex.setpoint(i))
        assert msg.gripper == ex.channels["gripper"][i] and len(msg.stiffness) == 9
    assert sum(1 for _ in ex.setpoints()) == len(ex)
    assert ex.sample_at(1.0) == int(RATE)


def test_a_gripper_change_inside_the_join_waits_for_the_path_to_be_on_the_tube(ball):
    free = plan_execution(ball, rate_hz=RATE)
    grip = free.channels["gripper"]
    change = int(np.flatnonzero(np.diff(grip) != 0)[0]) + 1    # the grasp
    n = int(free.tube_step[max(change - int(0.1 * RATE), 0)])   # 0.1 s before it
    nominal = Nominal.of(ball)
    p_n, v_n = nominal.position(np.array([nominal.times[n]]))
    ex = plan_execution(ball, rate_hz=RATE, start=n, current=Current(p_n[0] + [0.03, 0.0, 0.0], v_n[0], None))
    H = ex.report.join_time
    assert H > 0.1
    assert np.all(ex.channels["gripper"][ex.t < H] == grip[change - 1])      # not during the join
    after = ex.t >= H
    ch = ball.discrete[0]
    expected = ch.values[np.argmax(ch.log_prob[:, :-1], axis=1)]
    assert np.array_equal(ex.channels["gripper"][after], expected[ex.tube_step[after]])   # then the tube's
    assert ex.channels["gripper"][np.argmax(after)] == grip[change]


@pytest.mark.parametrize("fraction", [0.3, 0.45, 0.6])
@pytest.mark.parametrize("offset", [[0.0, 0.0, 0.0], [0.03, -0.02, 0.01], [-0.05, 0.04, -0.02]])
def test_join_from_the_matched_step_has_no_jump(ball, fraction, offset):
    own = _max_step(plan_execution(ball, rate_hz=RATE).p)
    n = int(fraction * ball.n_steps)
    nominal = Nominal.of(ball)
    p_n, v_n = nominal.position(np.array([nominal.times[n]]))
    cur = Current(p_n[0] + offset, v_n[0] * 0.5, None)
    ex = plan_execution(ball, rate_hz=RATE, start=n, current=cur)
    assert np.allclose(ex.p[0], cur.p) and np.allclose(ex.velocity[0], cur.velocity)
    assert _max_step(ex.p) <= 2.0 * own
    assert np.max(np.linalg.norm(np.diff(ex.velocity, axis=0), axis=1)) * RATE < 10.0   # m/s², no velocity jump
    after = ex.t >= ex.report.join_time
    p_tube = nominal.position(nominal.times[n] + ex.t[after])[0]
    assert np.allclose(ex.p[after], p_tube, atol=1e-9)
    assert ex.report.join_time >= ExecutionLimits().blend_time
    assert ex.tube_step[0] == n


def test_join_blends_the_orientation(ball):
    n = ball.n_steps // 2
    q_tube = ball.orientations[n]
    turn = np.array([np.cos(0.2), np.sin(0.2), 0.0, 0.0])   # 0.4 rad about x
    from pft.geometry import qmul
    q_now = -qmul(q_tube, turn)   # the sign a driver may publish
    cur = Current(ball.positions[n], np.zeros(3), q_now)
    ex = plan_execution(ball, rate_hz=RATE, start=n, current=cur)
    assert qangle(ex.q[0], q_now) < 1e-6
    assert np.all(np.sum(ex.q[1:] * ex.q[:-1], axis=1) > 0)
    steps = qangle(ex.q[1:], ex.q[:-1])
    assert np.max(steps) < 0.4 / (ex.report.join_time * RATE) * 2.5
    after = ex.t >= ex.report.join_time
    assert np.max(qangle(ex.q[after], Nominal.of(ball).orientation(Nominal.of(ball).times[n] + ex.t[after]))) < 1e-6


def test_bad_input_names_the_argument(ball):
    with pytest.raises(ValueError, match="rate_hz"):
        plan_execution(ball, rate_hz=0.0)
    with pytest.raises(ValueError, match="start"):
        plan_execution(ball, rate_hz=RATE, start=ball.n_steps, current=Current(np.zeros(3), np.zeros(3)))
    with pytest.raises(ValueError, match="current"):
        plan_execution(ball, rate_hz=RATE, start=3)
    with pytest.raises(ValueError, match="current.p"):
        plan_execution(ball, rate_hz=RATE, start=3, current=Current(np.zeros(2), np.zeros(3)))
    with pytest.raises(ValueError, match="current.velocity"):
        plan_execution(ball, rate_hz=RATE, start=3, current=Current(np.zeros(3), np.array([np.nan, 0, 0])))
    with pytest.raises(ValueError, match="current.q"):
        plan_execution(ball, rate_hz=RATE, start=3, current=Current(np.zeros(3), np.zeros(3), np.ones(4)))
    with pytest.raises(TypeError, match="tube"):
        plan_execution("tube", rate_hz=RATE)
    with pytest.raises(ValueError, match="limits.k_min"):
        ExecutionLimits(k_min=-1.0)
    flat = FlowTube.from_moments(np.zeros((10, 2)), np.tile(np.eye(2), (10, 1, 1)), np.arange(10.0), np.ones(10),
                                 n_dims=2, has_orientation=False)
    with pytest.raises(ValueError, match="3-D"):
        plan_execution(flat, rate_hz=RATE)


def test_current_may_be_a_state_at_rest(ball):
    from pft.trajectory import State
    n = ball.n_steps // 3
    q = ball.orientations[n]
    state = State.from_arrays(0.0, [ball.positions[n] + [0.0, 0.02, 0.0]], [q], names=("effector",))
    ex = plan_execution(ball, rate_hz=RATE, start=n, current=state)
    assert np.allclose(ex.p[0], state.P[0]) and np.allclose(ex.velocity[0], 0.0)
    assert qangle(ex.q[0], q) < 1e-6
