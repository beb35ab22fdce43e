"""Limb simulator → bridge over MAVLink 2 on UDP loopback: joints, mocap, signing and link loss."""

import json
import socket
import time

import numpy as np
import pytest

from drivers.athlete import mavlink as mav
from drivers.athlete.bridge import LimbBridge
from drivers.athlete.kinematics import DEFAULT_CHAIN, demo_motion, has_gripper, load_chain
from drivers.athlete.simulator import LimbSimulator
from drivers.motion import JointMotion
from drivers.sink import MemorySink
from services.harness import free_port

from conftest import running

KEY = bytes(range(32))


def _run(duration, *, bridge_key=None, sim_key=None, silent=(), objects=None, bridge_objects=None,
         heartbeat_timeout=3.0, extra=None):
    port = free_port(socket.SOCK_DGRAM)
    bridge_conn = mav.connect(f"udpin:127.0.0.1:{port}", system=mav.BRIDGE_SYSTEM, key=bridge_key)
    sim_conn = mav.connect(f"udpout:127.0.0.1:{port}", system=mav.LIMB_SYSTEM, key=sim_key)
    sink = MemorySink()
    bridge = LimbBridge(bridge_conn, load_chain(), sink, objects=bridge_objects, heartbeat_timeout=heartbeat_timeout,
                        status_interval=0.1)
    sim = LimbSimulator(sim_conn, demo_motion(), rate=100.0, objects=objects, silent=silent)
    try:
        with running(sim.run, duration):
            if extra:
                time.sleep(0.2)
                extra(sim_conn)
            bridge.run(duration=duration)
    finally:
        bridge_conn.close()
        sim_conn.close()
    return bridge, sim, sink


def test_joints_become_tool_poses():
    bridge, sim, sink = _run(0.6)
    assert bridge.published >= 0.6 * sim.sent["joints"] > 0
    t, P, Q, names, C, D = sink.states[-1]
    assert names == ("effector",) and P.shape == (1, 3)
    # the pose is FK of some sample of the demo motion: within the swept workspace
    chain, motion = load_chain(), demo_motion()
    swept = chain.transform(motion.q)[:, :3, 3]
    assert np.min(np.linalg.norm(swept - P[0], axis=1)) < 0.05
    ok, detail = sink.statuses[-1]
    assert ok and detail["link"] == "up" and detail["signing"] is False


def test_signed_link_is_accepted():
    bridge, _, sink = _run(0.5, bridge_key=KEY, sim_key=KEY)
    assert bridge.published > 10
    assert bridge.counters["rejected_signature"] == 0
    assert sink.statuses[-1][1]["signing"] is True


@pytest.mark.parametrize("sim_key", [None, bytes(32)], ids=["unsigned", "wrong-key"])
def test_unsigned_or_badly_signed_traffic_is_rejected(sim_key):
    bridge, sim, sink = _run(0.5, bridge_key=KEY, sim_key=sim_key)
    assert bridge.published == 0 and sink.states == []
    assert bridge.counters["rejected_signature"] >= sim.sent["joints"] // 2 > 0
    ok, detail = sink.statuses[-1]
    assert not ok and detail["link"] == "down"   # even the heartbeat is not trusted


def test_link_loss_shows_in_status_and_recovers():
    # heartbeats at t = 0, 1, 2, 3 s; silent from 0.5 to 2.5 s, so none arrive at 1 and 2
    bridge, _, sink = _run(3.4, silent=[(0.5, 2.5)], heartbeat_timeout=1.3)
    links = [d["link"] for _, d in sink.statuses]
    first_down = links.index("down", links.index("up"))
    assert "up" in links[first_down:]
    assert sink.statuses[-1][0] is True
    assert bridge.counters["heartbeats"] >= 2


def test_mocap_objects_join_the_state():
    objects = {"box": (1.0, 2.0, 0.1), "cup": (0.5, -1.0, 0.2)}
    bridge, _, sink = _run(0.6, objects=objects, bridge_objects={(mav.LIMB_SYSTEM, mav.MOCAP_COMPONENT): "box"})
    t, P, Q, names, C, D = sink.states[-1]
    assert names == ("effector", "box")
    np.testing.assert_allclose(P[1], [1.0, 2.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(Q[1], [1, 0, 0, 0], atol=1e-6)
    assert bridge.counters["unknown_mocap"] > 0   # the cup's source is not configured
    assert all(s[3] == ("effector", "box") for s in sink.states)  # held back until the box was seen


def test_states_wait_for_configured_objects():
    bridge, _, sink = _run(0.4, bridge_objects={(mav.LIMB_SYSTEM, 250): "never"})
    assert bridge.published == 0 and bridge.counters["waiting_for_objects"] > 10


def test_other_limbs_and_bad_arrays_are_counted():
    def extra(conn):
        now = int(time.time() * 1e6)
        conn.mav.send(mav.joints_message(conn.mav, 2, [0.0] * 6, now))               # another limb
        conn.mav.send(mav.joints_message(conn.mav, 1, [9.0] + [0.0] * 5, now))        # hip yaw beyond limits
        conn.mav.send(conn.mav.debug_float_array_encode(now, b"other", 1, [0.0] * 58))  # not a limb array
        conn.mav.send(mav.mocap_message(conn.mav, (0, 0, 0), (1.0, 0, 0, 0), now))  # the object "x"
        conn.mav.send(mav.mocap_message(conn.mav, (0, 0, 0), (2.0, 0, 0, 0), now))  # not a unit quaternion
    source = (mav.LIMB_SYSTEM, mav.mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    bridge, _, _ = _run(0.5, extra=extra, bridge_objects={source: "x"})
    assert bridge.counters["bad_mocap"] == 1
    assert bridge.counters["other_limb"] == 1
    assert bridge.counters["out_of_range"] == 1
    assert bridge.counters["bad_joints"] == 1
    assert bridge.published > 10


def test_codec_round_trip():
    m = mav.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mav.joints_message(m, 3, [0.1, -0.2, 0.3, -0.4, 0.5, -0.6], 1_700_000_000_000_000)
    decoded = m.parse_buffer(msg.pack(m))[0]
    limb, q, t = mav.decode_joints(decoded)
    assert limb == 3 and t == pytest.approx(1.7e9)
    np.testing.assert_allclose(q, [0.1, -0.2, 0.3, -0.4, 0.5, -0.6], atol=1e-7)
    with pytest.raises(mav.MessageError, match="ATT_POS_MOCAP.q: expected a unit quaternion"):
        mav.decode_mocap(m.parse_buffer(mav.mocap_message(m, (0, 0, 0), (0.5, 0, 0, 0), 0).pack(m))[0])
    with pytest.raises(ValueError, match="key: a MAVLink 2 signing key is 32 bytes"):
        mav.connect("udpout:127.0.0.1:9", system=1, key=b"short")


def _gripper_run(gripper: bool):
    port = free_port(socket.SOCK_DGRAM)
    bridge_conn = mav.connect(f"udpin:127.0.0.1:{port}", system=mav.BRIDGE_SYSTEM)
    sim_conn = mav.connect(f"udpout:127.0.0.1:{port}", system=mav.LIMB_SYSTEM)
    sink = MemorySink()
    bridge = LimbBridge(bridge_conn, load_chain(), sink, gripper=gripper)
    chain = load_chain()
    q = np.tile(np.zeros(chain.n_joints), (2, 1))
    closing = JointMotion.from_arrays([0.0, 0.4], q, [0.0, 1.0])     # closed after 0.2 s, then held
    sim = LimbSimulator(sim_conn, closing, rate=100.0, gripper=gripper)
    try:
        with running(sim.run, 0.6):
            bridge.run(duration=0.6)
    finally:
        bridge_conn.close()
        sim_conn.close()
    return bridge, sink


def test_gripper_closure_becomes_the_hand_channel():
    assert has_gripper()                                             # the default limb has one
    bridge, sink = _gripper_run(True)
    closed = [D["gripper"] for *_, D in sink.states]
    assert bridge.published > 20 and closed[0] == 0 and closed[-1] == 1
    assert closed == sorted(closed)                                  # closes once, never reopens
    _, sink = _gripper_run(False)
    assert sink.states and all(D == {} for *_, D in sink.states)     # no gripper: no channel


def test_bad_gripper_closure_is_counted(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    bridge_conn = mav.connect(f"udpin:127.0.0.1:{port}", system=mav.BRIDGE_SYSTEM)
    sim_conn = mav.connect(f"udpout:127.0.0.1:{port}", system=mav.LIMB_SYSTEM)
    sink = MemorySink()
    bridge = LimbBridge(bridge_conn, load_chain(), sink, gripper=True)
    try:
        sim_conn.mav.send(mav.joints_message(sim_conn.mav, 1, [0.0] * 6, int(time.time() * 1e6), gripper=3.0))
        bridge.poll(0.5)
    finally:
        bridge_conn.close()
        sim_conn.close()
    assert bridge.counters["bad_joints"] == 1 and sink.states == []
    doc = json.loads(DEFAULT_CHAIN.read_text()) | {"gripper": "yes"}
    (tmp_path / "limb.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"limb\.json\.gripper: expected true or false"):
        has_gripper(tmp_path / "limb.json")
