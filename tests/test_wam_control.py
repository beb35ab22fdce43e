"""The WAM host-side controller through the CAN protocol, against the simulator's MuJoCo arm.

Most tests run host and simulator in lockstep (:mod:`drivers.wam.lockstep`:
the real frames, a shared clock advanced 2 ms per cycle). One test runs both
on their own threads over a python-can virtual bus in real time, and one puts
setpoints on Zenoh.
"""

import time
import uuid

import numpy as np
import pytest

from drivers.bus import open_bus
from drivers.motion import JointMotion
from drivers.sink import MemorySink
from drivers.wam.adapter import WamAdapter
from drivers.wam.control import MAX_STIFFNESS, VELOCITY_LIMIT, WamController
from drivers.wam.kinematics import READY7, wam7
from drivers.wam.lockstep import LockstepRig as Rig, push_deflection
from drivers.wam.model import TORQUE_LIMIT
from drivers.wam.physics import WamPhysics
from drivers.wam.simulator import WamSimulator
from services.harness import wait_until
from services.schema.command import CommandMessage

from conftest import running

def test_gravity_compensation_holds_still():
    rig = Rig()
    rig.run(0.05)                                    # first readings; the controller is free (no setpoint)
    p0, _ = rig.tool()
    rig.run(1.0)
    p1, _ = rig.tool()
    assert rig.controller.mode == "free"
    assert np.linalg.norm(p1 - p0) < 1e-3
    assert rig.sim.counters["torque_frames"] >= 2 * 500


def test_a_setpoint_is_tracked_over_the_can_protocol():
    rig = Rig()
    p0, q0 = rig.tool()
    target = p0 + np.array([0.05, -0.04, 0.06])
    rig.run(2.0, rig.setpoint(target, q0))
    p, q = rig.tool()
    assert rig.controller.mode == "track"
    assert np.linalg.norm(p - target) < 3e-3
    # turning the hand about its TCP, 0.18 m past the wrist, moves the shoulder joints, whose friction 10 N·m/rad
    # holds to a few degrees
    assert np.degrees(2 * np.arccos(min(1.0, abs(float(q @ q0))))) < 3.0
    _, detail = rig.sink.statuses[-1]
    assert detail["control"]["mode"] == "track" and detail["control"]["execution"] == 1


def test_the_watchdog_holds_position_100_ms_after_the_last_setpoint():
    rig = Rig()
    p0, q0 = rig.tool()
    target = p0 + np.array([0.0, 0.0, 0.04])
    rig.run(1.0, rig.setpoint(target, q0))
    rig.run(0.09)
    assert rig.controller.mode == "track"
    rig.run(0.02)
    assert rig.controller.mode == "hold" and rig.controller.hold_reason == "watchdog"
    p_hold, _ = rig.tool()
    rig.run(1.0)
    assert np.linalg.norm(rig.tool()[0] - p_hold) < 2e-3
    rig.run(0.1, rig.setpoint(target, q0))           # a fresh setpoint resumes tracking
    assert rig.controller.mode == "track"


def test_stop_and_emergency_stop_hold_and_are_reported():
    rig = Rig()
    p0, q0 = rig.tool()
    rig.run(0.2, rig.setpoint(p0, q0, execution=3))
    rig.run(0.01, rig.setpoint(p0, q0, execution=3, mode="stop"))
    assert rig.controller.mode == "hold" and rig.controller.hold_reason == "stop"
    rig.run(0.05, rig.setpoint(p0 + [0, 0, 0.05], q0, execution=3))
    assert rig.controller.mode == "hold"             # the stopped execution's setpoints are ignored
    rig.run(0.02, rig.setpoint(p0, q0, execution=4))
    assert rig.controller.mode == "track"            # a newer execution runs
    rig.adapter.controller.estop()
    rig.run(0.2, rig.setpoint(p0 + [0, 0, 0.05], q0, execution=5))
    assert rig.controller.mode == "estop"
    ok, detail = rig.sink.statuses[-1]
    assert not ok and detail["control"]["faults"] == ["estop"] and detail["control"]["mode"] == "estop"
    assert np.linalg.norm(rig.tool()[0] - p0) < 3e-3
    rig.controller.reset()
    rig.run(0.02, rig.setpoint(p0, q0, execution=6))
    assert rig.controller.mode == "track" and rig.controller.faults == []


def test_the_gripper_command_closes_the_hand_over_can_and_the_cup_is_carried():
    rig = Rig(table=True, hand=True)
    _, q0 = rig.tool()
    cup, _ = rig.physics.object_poses()["cup"]
    rig.run(2.0, rig.setpoint(cup + [0, 0, 0.02], q0, gripper=0))
    assert np.linalg.norm(rig.tool()[0] - cup - [0, 0, 0.02]) < 0.01
    rig.run(0.1, rig.setpoint(cup + [0, 0, 0.02], q0, gripper=1))
    assert rig.physics.grasped == "cup" and rig.physics.hand == 1.0
    rig.run(1.5, rig.setpoint(cup + [0, 0, 0.2], q0, gripper=1))
    assert rig.physics.object_poses()["cup"][0][2] - cup[2] > 0.15
    assert rig.sink.states[-1][5]["gripper"] == 1          # the fingers report closed on the state topic
    rig.run(0.1, rig.setpoint(cup + [0, 0, 0.2], q0, gripper=0))
    assert rig.physics.grasped is None


def test_the_operator_guides_the_compensated_arm_and_the_state_follows():
    """Teleoperation: the simulator's operator (a joint motion played through the tool spring) moves the
    arm the controller only gravity-compensates; the adapter publishes the path."""
    end = READY7 + np.array([0.3, -0.2, 0.0, 0.3, 0.0, -0.2, 0.0])
    motion = JointMotion.from_arrays([0.0, 2.0], [READY7, end], hand=[0.0, 1.0])
    rig = Rig(operator=motion, hand=True)
    rig.run(3.0)
    goal, _ = wam7().chain.pose(end)
    assert rig.controller.mode == "free"
    assert np.linalg.norm(rig.tool()[0] - goal) < 0.02
    t, P, *_, D = rig.sink.states[-1]
    assert np.linalg.norm(P[0] - rig.tool()[0]) < 1e-3 and D["gripper"] == 1
    start = rig.sink.states[0][1][0]
    assert np.linalg.norm(start - wam7().chain.pose(READY7)[0]) < 0.01


def test_torque_and_velocity_limits_clip():
    c = WamController(clock=lambda: 0.0)
    far = np.array([1.5, 1.5, 1.5])
    c.command(CommandMessage(robot="wam1", execution=1, seq=0, t=0.0, p=list(far), q=[1.0, 0, 0, 0],
                             stiffness=[5 * MAX_STIFFNESS, 0, 0, 0, 5 * MAX_STIFFNESS, 0, 0, 0, 5 * MAX_STIFFNESS],
                             rotational_stiffness=[1000.0] * 3))
    tau = c.update(READY7, 0.0)
    c._kinematics(READY7)
    control = tau - c._gravity()
    assert np.all(np.abs(control) <= TORQUE_LIMIT + 1e-9)
    assert c.counters["torque_clipped"] == 1 and c.counters["force_clipped"] == 1
    assert np.all(np.linalg.eigvalsh(c.setpoint.K) <= MAX_STIFFNESS + 1e-6)
    # joint 1 turning at 1.2 × its limit: its torque brakes (opposes the motion) whatever the setpoint asks
    c = WamController(clock=lambda: 0.0)
    q = READY7.copy()
    for k in range(60):
        q = q + np.eye(7)[0] * 1.2 * VELOCITY_LIMIT[0] * c.dt
        tau = c.update(q, k * c.dt)
    assert c.counters["velocity_limited"] > 0 and c.mode == "free"
    assert tau[0] < 0
    # beyond the fault speed: e-stop, latched
    for k in range(60, 120):
        q = q + np.eye(7)[0] * 2.0 * VELOCITY_LIMIT[0] * c.dt
        c.update(q, k * c.dt)
    assert c.mode == "estop" and c.faults == ["velocity"]


def test_a_joint_near_its_limit_is_pushed_back():
    c = WamController(clock=lambda: 0.0)
    q = READY7.copy()
    q[0] = c.upper[0] - 0.02
    c._kinematics(q)
    tau = c.update(q, 0.0)
    assert tau[0] - c._gravity()[0] < -10.0 and c.counters["joint_limit"] == 1


def test_compliance_low_stiffness_deflects_more_under_the_same_push():
    """The issue's compliance figure: a 10 N push deflects ≥ max(2, ½ × stiffness ratio) more when soft."""
    push = np.array([0.0, 10.0, 0.0])
    soft, soft_back = push_deflection(200.0, push)
    stiff, stiff_back = push_deflection(2000.0, push)
    assert soft / stiff >= max(2.0, 0.5 * 10.0)
    assert soft == pytest.approx(10.0 / 200.0, rel=0.2)   # the spring law: x = F / K
    # back where it was, but for what joint friction holds against the spring
    assert soft_back < 0.1 * soft + 1e-3 and stiff_back < 0.1 * stiff + 1e-3


def test_controller_over_a_threaded_virtual_bus_in_real_time():
    """Both ends on their own threads, the simulator stepping physics with the clock: setpoints streamed
    from this thread at 100 Hz hold the tool where it started."""
    channel = f"wam-ctl-{uuid.uuid4().hex}"
    arm = wam7()
    with open_bus("virtual", channel) as sim_bus, open_bus("virtual", channel) as host_bus:
        sim = WamSimulator(sim_bus, arm, None, physics=WamPhysics(table=False), awake=True, hand_pucks=())
        p0, q0 = sim.physics.tool_pose()
        controller = WamController()
        adapter = WamAdapter(host_bus, arm, MemorySink(), controller=controller, hand_pucks=(), reply_timeout=0.0015)
        with running(sim.serve, poll=0.002):
            adapter.identify(timeout=0.02)
            with running(adapter.run):
                for seq in range(100):
                    adapter.command(CommandMessage(robot="wam1", execution=1, seq=seq, t=0.0, p=list(p0), q=list(q0),
                                                   stiffness=[1000.0, 0, 0, 0, 1000.0, 0, 0, 0, 1000.0],
                                                   rotational_stiffness=[10.0] * 3))
                    time.sleep(0.01)
                p1, _ = sim.physics.tool_pose()
    assert adapter.published > 100 and sim.counters["torque_frames"] > 200
    # a starved test thread may let the watchdog hold between setpoints, which holds the arm all the same
    assert controller.counters["commands"] >= 50 and controller.faults == []
    assert controller.mode == "track" or controller.hold_reason == "watchdog"
    assert np.linalg.norm(p1 - p0) < 0.01


def test_setpoints_arrive_from_zenoh():
    from drivers.publisher import subscribe_commands
    from services import keys, schema
    from services.harness import free_port
    from services.session import ZenohOptions, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got = []
    with open_session(ZenohOptions(listen=(endpoint,))) as a, \
            open_session(ZenohOptions(mode="client", connect=(endpoint,))) as b:
        sub = subscribe_commands(a, "wam1", got.append)
        time.sleep(0.3)
        msg = CommandMessage(robot="wam1", execution=2, seq=1, t=0.0, p=[0.5, 0.0, 0.2], q=[1.0, 0, 0, 0])
        b.put(keys.robot_key("wam1", "command"), schema.encode(msg))
        b.put(keys.robot_key("wam1", "command"), b'{"v": 1, "robot": "wam1"}')     # dropped: fields missing
        wait_until(lambda: got, 5.0, "a command")
        time.sleep(0.2)
        sub.undeclare()
    assert len(got) == 1 and got[0].execution == 2 and got[0].p == [0.5, 0.0, 0.2]


def _circle_error(rig: Rig, k: float = 500.0, radius: float = 0.08, period: float = 1.5, seconds: float = 3.0):
    """RMS distance (m) of the tool from a setpoint going round a horizontal circle, its velocity fed forward."""
    p0, q0 = rig.tool()
    w = 2 * np.pi / period
    errors = []

    def command(r: Rig) -> CommandMessage:
        t = r.clock.now
        p = p0 + radius * np.array([np.cos(w * t) - 1.0, np.sin(w * t), 0.0])
        v = radius * w * np.array([-np.sin(w * t), np.cos(w * t), 0.0])
        r.seq += 1
        errors.append(np.linalg.norm(r.tool()[0] - p))
        return CommandMessage(robot=r.robot, execution=1, seq=r.seq, t=t, p=list(p), q=list(q0), velocity=list(v),
                              stiffness=[k, 0, 0, 0, k, 0, 0, 0, k], rotational_stiffness=[10.0] * 3)
    rig.run(seconds, command)
    return float(np.sqrt(np.mean(np.square(errors[len(errors) // 3:]))))


def test_the_setpoints_acceleration_is_fed_forward(monkeypatch):
    """The difference of consecutive setpoints' velocities over their times: a curved path lags less."""
    import drivers.wam.control as control
    with_ff = _circle_error(Rig())
    monkeypatch.setattr(control, "MAX_FEEDFORWARD_ACCEL", 0.0)
    without = _circle_error(Rig())
    assert with_ff < 0.8 * without
    make = lambda t, v, execution=1: CommandMessage(robot="wam1", execution=execution, seq=1, t=t, p=[0.5, 0, 0.3],  # noqa: E731
                                                    q=[0, 0, 1, 0], velocity=v)
    monkeypatch.setattr(control, "MAX_FEEDFORWARD_ACCEL", 10.0)
    first = control._setpoint(make(1.0, [0.0, 0, 0]), 0.0)
    np.testing.assert_allclose(first.a, 0.0)
    np.testing.assert_allclose(control._setpoint(make(1.002, [0.004, 0, 0]), 0.0, first).a, [2.0, 0, 0])
    np.testing.assert_allclose(control._setpoint(make(1.002, [1.0, 0, 0]), 0.0, first).a, [10.0, 0, 0])   # clipped
    np.testing.assert_allclose(control._setpoint(make(1.5, [0.004, 0, 0]), 0.0, first).a, 0.0)    # too far apart
    np.testing.assert_allclose(control._setpoint(make(1.002, [0.004, 0, 0], 2), 0.0, first).a, 0.0)  # another execution
