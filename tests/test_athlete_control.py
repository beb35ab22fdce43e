"""Joint targets over signed MAVLink 2: the message, the controller's limits, watchdog and stop, the limb's checks."""

import numpy as np
import pytest

from drivers.athlete import mavlink as mav
from drivers.athlete.control import JOINT_SPEED, LIMIT_MARGIN, WATCHDOG, LimbController
from drivers.athlete.kinematics import load_chain
from drivers.athlete.physics import LimbPhysics
from drivers.athlete.rig import LimbRig
from drivers.athlete.simulator import LimbSimulator
from drivers.athlete.teleop import Setpoints
from pft.datasets.athlete import TOOL_DOWN, Placement, operator_path, start_pose
from services.schema.command import CommandMessage

KEY = bytes(range(32))
PLACEMENT = Placement(np.array([2.0, -0.45]), np.array([2.0, 0.9]))
CHAIN = load_chain()
Q0 = np.array([-0.22, 1.10, -1.81, -0.86, -1.57, 1.35])   # tool down above the box of PLACEMENT


class _Wire:
    """A pymavlink connection stand-in that keeps the bytes it sends; ``frames()`` parses them back."""

    def __init__(self, key=None):
        self.buffer = bytearray()
        self.mav = mav.mavlink.MAVLink(self, srcSystem=mav.BRIDGE_SYSTEM, srcComponent=191)
        if key:
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing = key, True
        self.reader = mav.mavlink.MAVLink(None)

    def write(self, data):
        self.buffer += data

    def frames(self):
        out = self.reader.parse_buffer(bytes(self.buffer)) or []
        self.buffer.clear()
        return out


def _cmd(p, execution=0, seq=1, mode="track", gripper=None):
    return CommandMessage(robot="athlete1", execution=execution, seq=seq, t=0.0, p=list(p), q=TOOL_DOWN.tolist(),
                          gripper=gripper, mode=mode)


def test_targets_message_round_trips_joints_and_gripper():
    wire = _Wire()
    q = np.array([0.3, -1.2, 2.0, -0.5, 1.9, -3.0])
    wire.mav.send(mav.targets_message(wire.mav, (1, 191), q, 1.0, CHAIN.lower, CHAIN.upper, 123))
    (msg,) = wire.frames()
    assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and (msg.target_system, msg.target_component) == (1, 191)
    got, closure, t = mav.decode_targets(msg, CHAIN.lower, CHAIN.upper)
    np.testing.assert_allclose(got, q, atol=1e-6)
    assert closure == 1.0 and t == pytest.approx(123e-6)


def test_foreign_actuator_messages_are_refused():
    wire = _Wire()
    wire.mav.send(wire.mav.set_actuator_control_target_encode(0, 0, 1, 191, [0.0] * 8))
    wire.mav.send(wire.mav.set_actuator_control_target_encode(0, mav.TARGET_GROUP, 1, 191, [1.5] + [0.0] * 7))
    wrong_group, out_of_range = wire.frames()
    with pytest.raises(mav.MessageError, match="group_mlx"):
        mav.decode_targets(wrong_group, CHAIN.lower, CHAIN.upper)
    with pytest.raises(mav.MessageError, match="controls"):
        mav.decode_targets(out_of_range, CHAIN.lower, CHAIN.upper)


def _controller():
    wire = _Wire(KEY)
    ctl = LimbController(wire, CHAIN, rate=100.0)
    return ctl, wire


def test_nothing_is_sent_before_the_limb_reports_joints():
    ctl, wire = _controller()
    assert ctl.tick(0.0) is None and ctl.faults["no_joints"] == 1 and wire.frames() == []


def test_targets_move_at_most_the_joint_speed_and_stay_inside_the_limits():
    ctl, wire = _controller()
    ctl.observe(Q0, 0.0, 0.0)
    far = start_pose(PLACEMENT) + [0.0, 1.2, 0.3]
    last = Q0
    for k in range(50):
        ctl.command(_cmd(far, seq=k + 1), k / 100)
        q = ctl.tick(k / 100)
        assert np.all(np.abs(q - last) <= JOINT_SPEED / 100 + 1e-12)
        assert np.all(q >= CHAIN.lower + LIMIT_MARGIN - 1e-12) and np.all(q <= CHAIN.upper - LIMIT_MARGIN + 1e-12)
        last = q
    assert np.abs(last - Q0).max() > 0.25   # it did move
    assert len(wire.frames()) == 50 and ctl.counters["targets"] == 50


def test_watchdog_holds_when_setpoints_stop():
    ctl, _ = _controller()
    ctl.observe(Q0, 0.0, 0.0)
    ctl.command(_cmd(start_pose(PLACEMENT) + [0.0, 0.3, 0.0]), 0.0)
    ctl.tick(0.0)
    moving = ctl.tick(WATCHDOG / 2)
    held = ctl.tick(WATCHDOG + 0.01)
    assert ctl.mode == "hold" and ctl.faults["watchdog"] == 1
    np.testing.assert_array_equal(held, moving)
    np.testing.assert_array_equal(ctl.tick(1.0), held)


def test_stop_ends_the_execution_and_a_newer_one_starts_again():
    ctl, _ = _controller()
    ctl.observe(Q0, 0.0, 0.0)
    target = start_pose(PLACEMENT) + [0.0, 0.3, 0.0]
    assert ctl.command(_cmd(target, execution=3), 0.0)
    assert ctl.command(_cmd(target, execution=3, seq=2, mode="stop"), 0.01)
    held = ctl.tick(0.02)
    assert not ctl.command(_cmd(target, execution=3, seq=3), 0.03)       # the stopped execution
    assert not ctl.command(_cmd(target, execution=2), 0.03)              # an older one
    np.testing.assert_array_equal(ctl.tick(0.04), held)
    assert ctl.status()["mode"] == "stop" and ctl.faults["stopped"] == 1 and ctl.counters["stale_execution"] == 2
    assert ctl.command(_cmd(target, execution=4, gripper=1), 0.05)
    assert np.any(ctl.tick(0.05) != held) and ctl.closure == 1.0


def test_the_limb_applies_only_targets_signed_with_its_key():
    import socket

    from services.harness import free_port

    port = free_port(socket.SOCK_DGRAM)
    limb_conn = mav.connect(f"udpin:127.0.0.1:{port}", system=mav.LIMB_SYSTEM, key=KEY)
    senders = {name: mav.connect(f"udpout:127.0.0.1:{port}", system=mav.BRIDGE_SYSTEM, key=key)
               for name, key in (("unsigned", None), ("wrong", bytes(32)), ("right", KEY))}
    physics = LimbPhysics(CHAIN)
    physics.reset(Q0, PLACEMENT)
    sim = LimbSimulator(limb_conn, None, physics=physics, clock=lambda: 0.0)
    target = (mav.LIMB_SYSTEM, limb_conn.mav.srcComponent)
    try:
        for i, name in enumerate(("unsigned", "wrong", "right")):
            conn = senders[name]
            conn.mav.send(mav.targets_message(conn.mav, target, Q0 + 0.1 * (i + 1), 1.0, CHAIN.lower, CHAIN.upper, 0))
            msg = limb_conn.recv_match(blocking=True, timeout=2.0)
            sim.handle(msg)
    finally:
        for conn in (limb_conn, *senders.values()):
            conn.close()
    assert sim.received["rejected_signature"] == 2 and sim.received["targets"] == 1
    np.testing.assert_allclose(physics.data.ctrl, Q0 + 0.3, atol=1e-6)


def test_an_operator_moves_the_box_through_the_signed_rig():
    with LimbRig(KEY) as rig:
        t, P, Q, grip = operator_path(PLACEMENT, rng=5)
        out = rig.play(Setpoints.checked(t, P, Q, grip), Q0, PLACEMENT)
    assert out.success
    assert out.limb.get("rejected_signature", 0) == 0 and out.bridge.get("rejected_signature", 0) == 0
    assert out.limb["targets"] == out.control["counters"]["targets"] > 1000
    traj = out.trajectory
    assert traj.names == ("effector", "box", "platform")
    assert set(np.unique(traj.D["gripper"])) == {0, 1}
    np.testing.assert_allclose(traj.P[-1, 1, :2], PLACEMENT.platform, atol=0.1)   # the tracked box ends there


def test_the_inbox_keeps_this_robots_setpoints_and_counts_the_rest():
    from drivers.athlete.control import CommandInbox
    from services.schema import encode

    inbox = CommandInbox("athlete1")
    good = _cmd(start_pose(PLACEMENT))
    assert inbox.put(encode(good))
    assert not inbox.put(b'{"v": 1, "robot": "athlete1"}')
    assert not inbox.put(encode(CommandMessage(robot="athlete2", execution=0, seq=1, t=0.0, p=[0.0, 0.0, 0.0],
                                               q=[1.0, 0.0, 0.0, 0.0])))
    assert inbox.drain() == [good] and inbox.drain() == []
    assert inbox.counters == {"bad_command": 1, "other_robot": 1}
