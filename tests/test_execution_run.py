"""services.execution_run: the first setpoint known before planning, and the stream that follows it."""

from __future__ import annotations

import time

import numpy as np
import pytest
from execute_scene import tube

from pft.execute import DEFAULT_LIMITS, Current, Obstacle, plan_execution
from pft.execute.compliance import step_stiffness
from pft.geometry import axis_angle, qmul
from services import schema
from services.execution_run import ROWS_CHUNK, ExecutionRun, Resolved, first_setpoint, plan_resolved


@pytest.fixture(scope="module")
def ball():
    return tube("ball_to_bin")


def _resolved(ball, obstacles=()) -> Resolved:
    n = ball.n_steps // 3
    p = ball.positions[n] + np.array([0.02, -0.01, 0.015])
    q = qmul(ball.orientations[n], axis_angle(np.array([0.0, 0.0, 1.0]), 0.2))
    return Resolved(ball, n, Current(p, np.array([0.05, 0.0, -0.02]), q), tuple(obstacles))


def test_first_setpoint_is_the_planned_first_sample(ball):
    resolved = _resolved(ball)
    first = first_setpoint(resolved)
    planned = plan_resolved(resolved, 500.0).setpoint(0)
    for key in ("p", "velocity", "stiffness", "rotational_stiffness"):
        assert np.allclose(first[key], planned[key], atol=1e-9), key
    assert abs(abs(np.dot(first["q"], planned["q"])) - 1.0) < 1e-9   # the same rotation (q ~ -q)
    assert first["t"] == planned["t"] == 0.0 and first["gripper"] is None
    command = schema.CommandMessage("wam1", 1, 0, **first)
    assert schema.decode(schema.encode(command), schema.CommandMessage) == command   # valid as the driver decodes it


def test_no_first_setpoint_before_a_plan_that_could_be_refused(ball):
    assert first_setpoint(Resolved(ball, None, None, ())) is None             # from the start: no join to leave from
    sphere = Obstacle.of(ball.positions[ball.n_steps // 2], 0.02)
    assert first_setpoint(_resolved(ball, [sphere])) is None                  # an obstacle may refuse it


def test_step_stiffness_is_the_executions_at_that_step(ball):
    n = ball.n_steps // 2
    ex = plan_execution(ball, rate_hz=500.0, start=n, current=Current(ball.positions[n], np.zeros(3),
                                                                      ball.orientations[n]))
    K, kr = step_stiffness(ball, n, DEFAULT_LIMITS)
    assert np.allclose(K, ex.stiffness[0]) and np.allclose(kr, ex.rotational_stiffness[0])
    with pytest.raises(ValueError, match="step"):
        step_stiffness(ball, ball.n_steps, DEFAULT_LIMITS)


def test_a_stream_after_its_first_setpoint_sends_every_other_sample_once_in_order(ball):
    resolved = _resolved(ball)
    ex = plan_resolved(resolved, 500.0)
    sent: list[schema.CommandMessage] = []
    counted: list[str] = []

    def publish(topic: str, data: bytes) -> None:
        if topic == "command":
            sent.append(schema.decode(data, schema.CommandMessage))

    run = ExecutionRun("wam1", 1, "ball_to_bin", ex, publish, counted.append, first_sent=time.perf_counter() - 1e3)
    run.start()   # its start long past: every sample is due at once
    assert run.wait(30.0) and run.outcome == "done" and counted == ["done"]
    seqs = [m.seq for m in sent[:-1]]
    assert seqs == list(range(1, len(ex))) and len(ex) > 2 * ROWS_CHUNK   # chunks crossed
    assert sent[-1].mode == "hold" and sent[-1].seq == len(ex) - 1
    for m in (sent[0], sent[ROWS_CHUNK], sent[-2]):
        i = m.seq
        assert np.allclose(m.p, ex.p[i]) and np.allclose(m.stiffness, ex.stiffness[i].ravel()) and m.t == ex.t[i]


def test_a_cancel_is_the_last_command_even_while_a_setpoint_is_going_out(ball):
    import threading
    ex = plan_resolved(_resolved(ball), 500.0)
    sent: list[str] = []
    in_flight, cancelling = threading.Event(), threading.Event()

    def publish(topic: str, data: bytes) -> None:
        if topic != "command":
            return
        mode = schema.decode(data, schema.CommandMessage).mode
        if mode == "track" and len(sent) == 20:   # the stream has checked for a stop and is sending
            in_flight.set()
            assert cancelling.wait(10.0)
            time.sleep(0.02)                     # the cancel runs meanwhile
        sent.append(mode)

    run = ExecutionRun("wam1", 1, "ball_to_bin", ex, publish, lambda event: None, first_sent=time.perf_counter() - 1e3)
    run.start()
    assert in_flight.wait(10.0)
    cancelling.set()
    run.finish("cancelled", "cancelled on request")
    assert run.wait(10.0) and run.outcome == "cancelled"
    assert sent[-1] == "stop" and sent.count("stop") == 1 and "hold" not in sent and len(sent) < len(ex)


def test_the_executor_closes_a_grasp_still_to_come_on_the_scenes_object(ball):
    from execute_scene import scene
    from pft.execute.grasp import closing_sample
    initial = scene("ball_to_bin")
    planned = plan_resolved(Resolved(ball, None, None, (), initial), 500.0)
    c = closing_sample(planned.channels["gripper"])
    np.testing.assert_allclose(planned.p[c], initial.P[initial.index("ball")], atol=1e-9)
    as_tube = plan_resolved(Resolved(ball, None, None, ()), 500.0)   # no scene: the grasp where the tube has it
    assert np.linalg.norm(as_tube.p[c] - planned.p[c]) > 1e-3


def test_an_arm_that_lags_its_setpoints_is_not_taken_for_the_operator(ball):
    from pft.trajectory import State
    from services.execution_run import TRACKING_LAG_S
    ex = plan_resolved(Resolved(ball, None, None, ()), 500.0)
    run = ExecutionRun("wam1", 1, "ball_to_bin", ex, lambda topic, data: None, lambda event: None)
    speed = np.linalg.norm(np.diff(ex.p, axis=0), axis=1) / np.diff(ex.t)
    i = int(np.argmax(speed))                   # the fastest sample: lagging there is the farthest behind
    now = ex.t[i]

    def pushed(p, at):
        state = State(0.0, np.asarray(p, float)[None], ex.q[i][None], names=("effector",))
        return run.operator_pushed(state, at, 1.0, 0.0, 0.001)
    behind = ex.p[ex.sample_at(now - 0.8 * TRACKING_LAG_S)]             # on the path, 0.2 s behind
    d = behind - ex.p[i]
    assert d @ np.linalg.solve(ex.cov[i] + np.eye(3) * 1e-6, d) > 1.0   # out of the tube at the sample due now
    assert not pushed(behind, now)
    assert pushed(ex.p[i] + np.array([0.0, 0.0, 0.2]), now)              # 20 cm off the path: the operator
