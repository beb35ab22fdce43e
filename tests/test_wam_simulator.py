"""The WAM puck simulator: what it answers to GET/SET, position polls and torques, and its faults."""

import can
import numpy as np
import pytest

from drivers.motion import JointMotion
from drivers.wam import codec
from drivers.wam.kinematics import wam7
from drivers.wam.simulator import HAND_CLOSED_COUNTS, WamSimulator


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def _msg(to, data):
    return can.Message(arbitration_id=codec.encode_bus_id(0, to), data=data, is_extended_id=False)


def _sim(**kw):
    arm = wam7()
    q = np.array([[0.0, 0.5, 0.1, 1.0, 0.0, 0.2, 0.0], [0.2, 0.7, 0.1, 1.2, 0.1, 0.2, 0.3]])
    motion = JointMotion.from_arrays([0.0, 2.0], q, hand=[0.0, 1.0])
    clock = FakeClock()
    sim = WamSimulator(None, arm, motion, clock=clock, wake_time=0.5, **kw)
    return sim, arm, motion, clock


def _poll(sim, to=codec.GROUP_WAM):
    return sim.handle(_msg(to, codec.encode_get(48)))


def test_pucks_start_in_reset_and_wake_on_set_stat():
    sim, _, _, clock = _sim()
    (reply,) = sim.handle(_msg(3, codec.encode_get(5)))
    assert reply.arbitration_id == codec.encode_bus_id(3, codec.GROUP_PROPERTY)
    assert codec.decode_property(reply.data) == (5, codec.STATUS_RESET)
    assert _poll(sim) == []                       # monitor firmware does not report positions
    for p in range(1, 8):
        sim.handle(_msg(p, codec.encode_set(5, 2)))
    assert _poll(sim) == []                       # still waking: off the bus
    clock.now += 0.6
    assert len(_poll(sim)) == 7


def test_position_poll_reports_counts_of_the_motion():
    sim, arm, motion, clock = _sim(awake=True)
    clock.now += 1.0                              # half-way through the motion
    replies = _poll(sim)
    assert [r.arbitration_id for r in replies] == [codec.encode_bus_id(p, codec.GROUP_POSITION) for p in range(1, 8)]
    counts = [codec.decode_position(r.data)[0] for r in replies]
    q, _ = motion.at(1.0)
    np.testing.assert_array_equal(counts, arm.counts_from_joint(q, 4096))


def test_hand_group_reports_finger_counts():
    sim, *_ = _sim(awake=True, hand_pucks=(11, 12))
    sim.clock.now += 2.0
    replies = _poll(sim, codec.GROUP_HAND)
    assert [codec.decode_bus_id(r.arbitration_id) for r in replies] == [(11, 0x403), (12, 0x403)]
    assert [codec.decode_position(r.data)[0] for r in replies] == [HAND_CLOSED_COUNTS] * 2


def test_property_reads_and_set_position():
    sim, *_ = _sim(awake=True)
    (reply,) = sim.handle(_msg(2, codec.encode_get(68)))
    assert codec.decode_property(reply.data) == (68, 4096)
    (reply,) = sim.handle(_msg(2, codec.encode_get(0)))
    assert codec.decode_property(reply.data)[1] >= codec.MIN_FIRMWARE
    sim.handle(_msg(2, codec.encode_set(48, 12345)))  # definePosition
    (reply,) = sim.handle(_msg(2, codec.encode_get(48)))
    assert codec.decode_position(reply.data) == (12345, None)


def test_packed_torques_are_stored():
    sim, *_ = _sim(awake=True)
    assert sim.handle(_msg(codec.GROUP_LOWER_WAM, codec.encode_torques([10, -20, 30, -40]))) == []
    assert sim.handle(_msg(codec.GROUP_UPPER_WAM, codec.encode_torques([1, 2, 3]))) == []
    assert [sim.pucks[p].torque for p in range(1, 8)] == [10, -20, 30, -40, 1, 2, 3]
    assert sim.counters["torque_frames"] == 2


def test_malformed_requests_are_counted_not_fatal():
    sim, *_ = _sim(awake=True)
    assert sim.handle(_msg(3, bytes([0x30, 0x00]))) == []              # GET with DLC 2
    assert sim.handle(_msg(codec.GROUP_LOWER_WAM, bytes([0xAA, 0]))) == []  # torque frame with DLC 2
    assert sim.counters["malformed"] == 2
    assert len(_poll(sim)) == 7


def test_frames_not_from_the_host_are_ignored():
    sim, *_ = _sim(awake=True)
    reply = can.Message(arbitration_id=codec.encode_bus_id(4, codec.GROUP_WAM), data=codec.encode_get(48),
                        is_extended_id=False)
    assert sim.handle(reply) == []
    assert sim.counters["received"] == 0


def test_dropped_puck_is_silent_until_restored():
    sim, *_ = _sim(awake=True)
    sim.drop_puck(3)
    assert [codec.decode_bus_id(r.arbitration_id)[0] for r in _poll(sim)] == [1, 2, 4, 5, 6, 7]
    sim.restore_puck(3, reset=True)
    assert len(_poll(sim)) == 6                  # power-cycled: back in reset
    (reply,) = sim.handle(_msg(3, codec.encode_get(5)))
    assert codec.decode_property(reply.data) == (5, codec.STATUS_RESET)


def test_drop_and_error_rates():
    sim, *_ = _sim(awake=True, drop_rate=1.0, error_rate=1.0, rng=0)
    replies = _poll(sim)
    assert len(replies) == 0 or all(r.is_error_frame for r in replies)
    assert sim.counters["dropped"] >= 7
    assert sim.counters["error_frames"] == 1


def test_noise_perturbs_counts():
    sim, *_ = _sim(awake=True, noise_counts=50.0, rng=1)
    clean, *_ = _sim(awake=True)
    noisy = [codec.decode_position(r.data)[0] for r in _poll(sim)]
    exact = [codec.decode_position(r.data)[0] for r in _poll(clean)]
    assert noisy != exact
    assert np.max(np.abs(np.subtract(noisy, exact))) < 500


def test_invalid_settings_are_rejected():
    arm = wam7()
    motion = JointMotion.from_arrays([0, 1], np.zeros((2, 4)))
    with pytest.raises(ValueError, match="motion: expected 7 joints"):
        WamSimulator(None, arm, motion)
    with pytest.raises(ValueError, match="drop_rate"):
        WamSimulator(None, arm, JointMotion.from_arrays([0, 1], np.zeros((2, 7))), drop_rate=2.0)


def test_cartesian_path_is_followed_through_ik(tmp_path):
    from pft import Trajectory
    from drivers.motion import from_trajectory
    arm = wam7()
    t = np.linspace(0.0, 2.0, 30)
    q = np.array([0, 0.6, 0, 1.2, 0, 0, 0]) + np.outer(t / 2, [0.3, 0.2, 0, -0.2, 0, 0, 0])
    P = arm.chain.transform(q)[:, :3, 3]
    traj = Trajectory.from_arrays(t, P, D={"gripper": (t > 1).astype(int)})
    motion = from_trajectory(arm.chain, traj, arm.home)
    np.testing.assert_allclose(arm.chain.transform(motion.q)[:, :3, 3], P, atol=1e-5)
    assert motion.hand[0] == 0 and motion.hand[-1] == 1
    motion.save(tmp_path / "m.npz")
    again = JointMotion.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(again.q, motion.q)


def test_motion_interpolates_holds_and_loops():
    motion = JointMotion.from_arrays([0.0, 1.0, 2.0], [[0.0], [1.0], [3.0]])
    assert motion.at(0.5)[0][0] == 0.5
    assert motion.at(1.5)[0][0] == 2.0
    assert motion.at(9.0)[0][0] == 3.0                      # holds the end
    looped = JointMotion.from_arrays([0.0, 1.0, 2.0], [[0.0], [1.0], [3.0]], loop=True)
    assert looped.at(2.5)[0][0] == 0.5
    with pytest.raises(ValueError, match="t: expected at least 2 strictly increasing times"):
        JointMotion.from_arrays([0.0, 0.0], [[0.0], [1.0]])


def test_udp_multicast_bus_stays_on_loopback():
    """The group is joined on lo only and the socket is bound to the group, not to every interface."""
    import socket as _socket

    from drivers.bus import open_bus

    with _socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    a, b = open_bus(port=port), open_bus(port=port)
    try:
        import can
        a.send(can.Message(arbitration_id=0x123, data=[1, 2, 3], is_extended_id=False))
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x123
        group = "".join(f"{int(x):02X}" for x in reversed("239.74.163.2".split(".")))
        devices, current = {}, None
        for line in open("/proc/net/igmp").read().splitlines()[1:]:
            if not line.startswith("\t"):
                current = line.split()[1]
            elif line.split()[0] == group:
                devices[current] = True
        assert list(devices) == ["lo"]
        bound = [ln.split()[1] for ln in open("/proc/net/udp").read().splitlines()[1:]
                 if ln.split()[1].endswith(f":{port:04X}")]
        assert bound and all(addr.startswith(group) for addr in bound)
    finally:
        a.shutdown()
        b.shutdown()
