"""The WAM adapter against the simulator on a python-can virtual bus: identify, poll, faults, recovery."""

import time
import uuid

import can
import numpy as np
import pytest

from drivers.bus import open_bus
from drivers.motion import JointMotion
from drivers.sink import MemorySink
from drivers.wam import codec
from drivers.wam.adapter import WamAdapter
from drivers.wam.kinematics import demo_motion, wam7
from drivers.wam.simulator import WamSimulator
from services.harness import wait_until

from conftest import running


@pytest.fixture
def rig():
    """A simulator serving on its own thread and an adapter, sharing a fresh virtual bus."""
    channel = f"wam-test-{uuid.uuid4().hex}"
    sim_bus, host_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    arm = wam7()
    sim = WamSimulator(sim_bus, arm, demo_motion(arm), wake_time=0.02)
    sink = MemorySink()
    adapter = WamAdapter(host_bus, arm, sink, rate=200.0, reply_timeout=0.004, probe_interval=0.05)
    try:
        with running(sim.serve, poll=0.01):
            yield sim, adapter, sink
    finally:
        sim_bus.shutdown()
        host_bus.shutdown()


def test_identify_wakes_and_reads_firmware(rig):
    sim, adapter, sink = rig
    info = adapter.identify()
    assert sorted(info) == [1, 2, 3, 4, 5, 6, 7, 11, 12, 13]
    assert all(v["cts"] == 4096 and v["vers"] >= codec.MIN_FIRMWARE for v in info.values())
    assert all(p.stat == codec.STATUS_READY for p in sim.pucks.values())
    assert adapter.hand == (11, 12, 13)
    ok, detail = sink.statuses[-1]
    assert ok and detail["missing_pucks"] == []


def test_published_pose_is_forward_kinematics_of_the_simulated_joints(rig):
    sim, adapter, sink = rig
    adapter.identify()
    adapter.run(duration=0.5)
    assert adapter.published >= 0.5 * adapter.cycle > 0
    t, P, Q, names, C, D = sink.states[-1]
    assert names == ("effector",) and P.shape == (1, 3) and Q.shape == (1, 4)
    assert D["gripper"] in (0, 1)
    # compare with FK of the joints the simulator had when it answered (within ~a cycle of motion)
    q_now, _ = sim.motion.at(time.monotonic() - sim.t0)
    p_now, _ = adapter.model.chain.pose(q_now)
    assert np.linalg.norm(P[0] - p_now) < 0.02
    assert 0 <= adapter.status_detail()["latency_p99_s"] < 0.1


def test_malformed_frames_are_counted_and_never_crash(rig, caplog):
    _, adapter, sink = rig
    adapter.identify()
    caplog.set_level("WARNING", logger="drivers.wam.adapter")
    bad = [
        can.Message(arbitration_id=codec.encode_bus_id(3, codec.GROUP_POSITION), data=bytes(2), is_extended_id=False),
        can.Message(arbitration_id=codec.encode_bus_id(20, codec.GROUP_POSITION), data=bytes(3), is_extended_id=False),
        can.Message(arbitration_id=codec.encode_bus_id(3, codec.GROUP_PROPERTY), data=bytes([5, 0, 0, 0]),
                    is_extended_id=False),
        can.Message(arbitration_id=0, is_error_frame=True, data=bytes(8), is_extended_id=False),
    ]
    for msg in bad:
        adapter.handle(msg)
    assert adapter.counters["malformed"] == 2
    assert adapter.counters["unknown_puck"] == 1
    assert adapter.counters["error_frames"] == 1
    logged = caplog.text
    assert "malformed frame from puck 3" in logged and "unknown puck 20" in logged and "error frame" in logged
    assert adapter.step() in (True, False)  # the loop carries on


def test_out_of_range_counts_are_rejected():
    arm = wam7()
    sink = MemorySink()
    adapter = WamAdapter(None, arm, sink)
    adapter.info = {p: {"vers": 200, "cts": 4096, "ipnm": 2700} for p in arm.pucks}
    adapter.cycle = 1
    # puck 1 at the largest 22-bit count: base yaw far beyond its ±2.6 rad range
    for p in arm.pucks:
        counts = codec.POSITION_MAX if p == 1 else 0
        adapter.handle(can.Message(arbitration_id=codec.encode_bus_id(p, codec.GROUP_POSITION),
                                   data=codec.encode_position(counts), is_extended_id=False))
    assert adapter._publish(0.0) is False
    assert adapter.counters["out_of_range"] == 1
    assert sink.states == []


def test_dropped_puck_shows_in_status_and_recovers(rig):
    sim, adapter, sink = rig
    adapter.identify()
    with running(adapter.run):
        time.sleep(0.3)
        sim.drop_puck(4)
        wait_until(lambda: not sink.statuses[-1][0] and sink.statuses[-1][1]["missing_pucks"] == [4], 5.0,
                   "puck 4 reported missing", poll_s=0.01)
        n = adapter.published
        time.sleep(0.2)
        assert adapter.published == n          # no pose while a joint is unknown
        sim.restore_puck(4, reset=True)        # power-cycled: the adapter must wake it again
        wait_until(lambda: sink.statuses[-1][0] and sink.statuses[-1][1]["missing_pucks"] == [], 5.0,
                   "every puck back", poll_s=0.01)
        wait_until(lambda: adapter.published > n + 10, 5.0, "poses again", poll_s=0.01)
        assert sim.pucks[4].stat == codec.STATUS_READY


def test_missing_puck_at_start_is_reported():
    channel = f"wam-test-{uuid.uuid4().hex}"
    arm = wam7()
    with open_bus("virtual", channel) as sim_bus, open_bus("virtual", channel) as host_bus:
        sim = WamSimulator(sim_bus, arm, JointMotion.from_arrays([0, 1], np.zeros((2, 7))), awake=True, hand_pucks=())
        sim.drop_puck(7)
        sink = MemorySink()
        adapter = WamAdapter(host_bus, arm, sink, rate=100.0, reply_timeout=0.004)
        with running(sim.serve, poll=0.01):
            info = adapter.identify(timeout=0.01)
            adapter.run(duration=0.1)
    assert 7 not in info and adapter.hand == ()
    ok, detail = sink.statuses[-1]
    assert not ok and detail["missing_pucks"] == [7]
    assert adapter.published == 0


def test_a_hand_that_comes_up_with_the_arm_is_in_every_sample():
    """The adapter starts before the pucks are on the bus: the hand is found with the arm, and the
    first published sample already carries ``gripper``, as every later one."""
    channel = f"wam-test-{uuid.uuid4().hex}"
    arm = wam7()
    with open_bus("virtual", channel) as sim_bus, open_bus("virtual", channel) as host_bus:
        hand = np.array([0.0, 1.0])
        sim = WamSimulator(sim_bus, arm, JointMotion.from_arrays([0, 0.2], np.zeros((2, 7)), hand), wake_time=0.02)
        for p in sim.pucks:
            sim.drop_puck(p)
        sink = MemorySink()
        adapter = WamAdapter(host_bus, arm, sink, rate=200.0, reply_timeout=0.004, probe_interval=0.05)
        adapter.identify(timeout=0.005)
        assert adapter.info == {} and adapter.hand == ()
        for p in sim.pucks:
            sim.restore_puck(p)
        with running(sim.serve, poll=0.01):
            adapter.run(duration=0.8)
    assert adapter.hand == (11, 12, 13) and adapter.published > 0
    channels = [set(D) for *_, D in sink.states]
    assert all(c == {"gripper"} for c in channels)
    assert sink.states[-1][5]["gripper"] == 1      # the motion ends with the hand closed


def test_scene_objects_follow_the_effector_in_every_state(rig):
    """A CAN bus carries no object poses: the given scene is published with the effector, in its order."""
    sim, _, _ = rig
    sink = MemorySink()
    yaw = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
    adapter = WamAdapter(rig[1].bus, wam7(), sink, rate=200.0, reply_timeout=0.004,
                         objects={"bin": ([0.4, -0.4, 0.06], yaw), "cup": ([0.55, 0.2, 0.05], [1, 0, 0, 0])})
    adapter.identify()
    adapter.run(duration=0.2)
    assert adapter.published > 0
    for _, P, Q, names, _, D in sink.states:
        assert names == ("effector", "bin", "cup") and P.shape == (3, 3) and Q.shape == (3, 4)
        assert np.allclose(P[1:], [[0.4, -0.4, 0.06], [0.55, 0.2, 0.05]]) and np.allclose(Q[1], yaw)
        assert set(D) == {"gripper"}


@pytest.mark.parametrize("objects, message", [
    ({"bin": ([0.4, 0.0], [1, 0, 0, 0])}, r"objects\.bin: expected a finite position \(3,\)"),
    ({"bin": ([0.4, 0.0, np.nan], [1, 0, 0, 0])}, r"objects\.bin: expected a finite"),
    ({"bin": ([0.4, 0.0, 0.1], [2, 0, 0, 0])}, r"objects\.bin\.q: expected a unit quaternion"),
    ({"effector": ([0.4, 0.0, 0.1], [1, 0, 0, 0])}, r"objects\.effector: the name is taken"),
])
def test_bad_scene_objects_are_named(objects, message):
    with pytest.raises(ValueError, match=message):
        WamAdapter(None, wam7(), MemorySink(), objects=objects)


class _LateBus:
    """The simulator at the far end, answering at once, except that the replies of the pucks in ``late``
    to the next request are held back: delivered after the following request (``after_next``) or
    while the adapter sleeps before it. ``recv`` advances the shared clock by its timeout when empty."""

    def __init__(self, sim: WamSimulator, clock) -> None:
        self.sim, self.clock, self.queue, self.held = sim, clock, [], []
        self.late: set[int] = set()
        self.after_next = True

    def send(self, msg: can.Message) -> None:
        self.queue += self.held if self.after_next else []
        self.held = []
        for reply in self.sim.handle(msg):
            late = codec.decode_bus_id(reply.arbitration_id)[0] in self.late
            (self.held if late else self.queue).append(reply)
        self.late = set()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.queue:
            return self.queue.pop(0)
        self.clock.now += timeout or 0.0
        if not self.after_next:
            self.queue, self.held = self.held, []   # the late replies come in after the wait
        return None


def test_late_replies_are_not_taken_for_the_next_request():
    """CAN replies carry no sequence number: a reply that misses its cycle's wait must not stand in for the
    next request's, or a state mixes joints from two instants. Every published pose is the forward
    kinematics of the joints at its stamp; the late replies are counted and their cycles left out."""
    clock = type("Clock", (), {"now": 0.0, "__call__": lambda self: self.now})()
    arm = wam7()
    ready = np.array([0.0, 0.6, 0.0, 1.2, 0.0, 0.0, 0.0])
    swing = JointMotion.from_arrays([0.0, 1.0], [ready, ready + np.linspace(0.5, -0.3, 7)])   # a brisk reach
    sim = WamSimulator(None, arm, swing, awake=True, hand_pucks=(), clock=clock)
    bus = _LateBus(sim, clock)
    sink = MemorySink()
    adapter = WamAdapter(bus, arm, sink, rate=100.0, hand_pucks=(), clock=clock)
    adapter.identify(timeout=0.01)
    for k in range(60):
        if k in (10, 30):
            bus.late, bus.after_next = {3, 4}, k == 10
        adapter.step()
        clock.now += adapter.period
    assert adapter.counters["late_replies"] == 4 and adapter.counters["incomplete_cycles"] == 2
    assert len(sink.states) == 58
    for t, P, *_ in sink.states:
        q, _ = sim.motion.at(t)
        assert np.linalg.norm(P[0] - arm.chain.pose(q)[0]) < 1e-3
