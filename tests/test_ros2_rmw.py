"""rmw_zenoh's wire conventions and the bridge's conversion, with a simulated rmw_zenoh node on loopback."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rosbags")

from drivers.ros2 import rmw                                       # noqa: E402
from drivers.ros2.bags import pose_stamped                         # noqa: E402
from drivers.ros2.bridge import Ros2Bridge                         # noqa: E402
from drivers.ros2.cdr import POSE_STAMPED, MessageError, typestore  # noqa: E402
from drivers.ros2.mapping import mapping_from_dict                 # noqa: E402
from drivers.sink import MemorySink                                # noqa: E402
from services.harness import free_port                             # noqa: E402
from services.session import ZenohOptions, open_session            # noqa: E402

# verbatim from rmw_zenoh's docs/design.md (a Jazzy talker)
DESIGN_TOKEN = ("@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
                "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")


def test_keys_and_tokens_match_the_design_document():
    assert rmw.endpoint_token(0, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "talker", "/chatter",
                              "std_msgs/msg/String", depth=7) == DESIGN_TOKEN
    assert rmw.topic_key(0, "/chatter", "std_msgs/msg/String", rmw.type_hash("std_msgs/msg/String")) == \
        "0/chatter/std_msgs::msg::dds_::String_/" + DESIGN_TOKEN.split("/")[11]
    assert rmw.node_token(3, "abc", 0, "listener") == "@ros2_lv/3/abc/0/0/NN/%/%/listener"
    key = rmw.parse_topic_key("7/robot1/ee_pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_x")
    assert key == (7, "/robot1/ee_pose", "geometry_msgs/msg/PoseStamped", "RIHS01_x")
    token = rmw.parse_token(DESIGN_TOKEN)
    assert (token["kind"], token["node"], token["topic"], token["typename"]) == \
        ("MP", "talker", "/chatter", "std_msgs/msg/String")
    with pytest.raises(ValueError, match="absolute ROS name"):
        rmw.topic_key(0, "chatter", "std_msgs/msg/String")


def test_attachment_round_trip_and_bytes():
    gid = bytes(range(16))
    raw = rmw.encode_attachment(5, 1_700_000_000_123_456_789, gid)
    assert raw[:8] == (5).to_bytes(8, "little") and raw[16] == 16 and raw[17:] == gid
    assert rmw.decode_attachment(raw) == (5, 1_700_000_000_123_456_789, gid)
    with pytest.raises(MessageError, match="attachment"):
        rmw.decode_attachment(raw[:10])
    with pytest.raises(MessageError, match="source_gid"):
        rmw.decode_attachment(raw[:16] + bytes([3]) + gid[:3])       # a 3-byte gid


MAP = {"robot": "arm1", "effector": {"topic": "/ee_pose", "type": "geometry_msgs/msg/PoseStamped"},
       "D": {"gripper": {"topic": "/gripper", "type": "std_msgs/msg/Bool"}}}


@pytest.fixture()
def sessions():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(ZenohOptions(listen=(endpoint,)))
    # the simulated ROS side timestamps its samples, as rmw_zenoh's default configuration does
    b = open_session(ZenohOptions(mode="client", connect=(endpoint,), extra={"timestamping/enabled": True}))
    yield a, b
    b.close()
    a.close()


def _wait(cond, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond():
        time.sleep(0.02)
    return cond()


def test_bridge_counts_bad_cdr_and_unknown_types(sessions):
    a, b = sessions
    sink = MemorySink()
    bridge = Ros2Bridge(rmw.RosNode(a, "bridge"), mapping_from_dict(MAP), sink)
    talker = rmw.RosNode(b, "talker")
    pose = talker.publisher("/ee_pose", "geometry_msgs/msg/PoseStamped")
    grip = talker.publisher("/gripper", "std_msgs/msg/Bool")
    wrong = talker.publisher("/ee_pose", "geometry_msgs/msg/PointStamped")     # same topic, other type
    time.sleep(0.5)
    grip.put(typestore().types["std_msgs/msg/Bool"](data=True))
    # the gripper first: poses that arrive before every mapped topic has a value are held back, not published
    assert _wait(lambda: bridge.stats().get("received", 0) >= 1)
    for i in range(5):
        pose.put(pose_stamped(np.array([0.1 * i, 0, 0]), np.array([1.0, 0, 0, 0]), (i + 1) * 10**9, "world"))
    pose.put_raw(b"\x00\x01\x00\x00\xff")                                       # truncated CDR
    wrong.put_raw(bytes(64))
    assert _wait(lambda: bridge.stats().get("received", 0) >= 8)
    stats = bridge.stats()
    assert stats["published"] == 5 and stats["bad"] == 1 and stats["unknown"] == 1
    np.testing.assert_allclose([s[1][0, 0] for s in sink.states], 0.1 * np.arange(5))
    assert [s[0] for s in sink.states] == [1.0, 2.0, 3.0, 4.0, 5.0] and sink.states[0][5] == {"gripper": 1}


def test_simulated_node_announces_itself_with_liveliness_tokens(sessions):
    a, b = sessions
    node = rmw.RosNode(b, "talker", domain=4)
    node.publisher("/robot1/ee_pose", "geometry_msgs/msg/PoseStamped")
    node.subscribe("/cmd", "std_msgs/msg/String", lambda *_: None)
    assert _wait(lambda: len(list(a.liveliness().get("@ros2_lv/4/**", timeout=1.0))) >= 3)
    tokens = [rmw.parse_token(r.ok.key_expr) for r in a.liveliness().get("@ros2_lv/4/**", timeout=1.0)]
    kinds = sorted((t["kind"], t.get("topic")) for t in tokens)
    assert kinds == [("MP", "/robot1/ee_pose"), ("MS", "/cmd"), ("NN", None)]
    assert all(t["zid"] == str(b.info.zid()) for t in tokens)


def test_drive_ros2_names_the_bad_mapping_field(tmp_path):
    from pft_cli.main import main
    bad = tmp_path / "map.json"
    bad.write_text('{"effector": {"topic": "/tf", "type": "tf2_msgs/msg/TFMessage", "frame": "tool"}}')
    with pytest.raises(SystemExit, match=r"map\.json\.effector\.parent: required"):
        main(["drive", "ros2", "--map", str(bad), "--duration", "0.1"])


def test_the_type_hashes_used_are_the_same_in_later_distributions():
    from rosbags.typesys import Stores, get_typestore

    from drivers.ros2.bridge import DIAGNOSTIC, STRING
    from drivers.ros2.cdr import BOOL, FLOAT64, JOINT_STATE, POSE_STAMPED, TF_MESSAGE
    used = (POSE_STAMPED, TF_MESSAGE, JOINT_STATE, BOOL, FLOAT64, STRING, DIAGNOSTIC)
    for store in (Stores.ROS2_IRON, Stores.ROS2_KILTED, Stores.ROS2_LYRICAL):
        other = get_typestore(store)
        assert [other.hash_rihs01(t) for t in used] == [rmw.type_hash(t) for t in used], store


def test_a_late_bridge_gets_the_static_transforms_sent_before_it_started(sessions):
    from drivers.ros2.cdr import TF_MESSAGE
    a, b = sessions
    T = typestore().types
    talker = rmw.RosNode(b, "tf_pub")
    static = talker.publisher("/tf_static", TF_MESSAGE, depth=1, transient_local=True)
    dynamic = talker.publisher("/tf", TF_MESSAGE)

    def tf(parent, child, x):
        return T[TF_MESSAGE](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=parent),
            child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))])
    static.put(tf("world", "base", 1.0))
    time.sleep(0.3)
    sink = MemorySink()
    mapping = mapping_from_dict({"effector": {"topic": "/tf", "type": TF_MESSAGE, "frame": "tool", "parent": "world"}})
    bridge = Ros2Bridge(rmw.RosNode(a, "late_bridge"), mapping, sink)
    assert _wait(lambda: bridge.stats().get("received", 0) >= 1, 5.0)     # the cached static transform
    time.sleep(0.3)
    for i in range(3):
        msg = tf("base", "tool", 0.5)
        msg.transforms[0].header.stamp.sec = 2 + i
        dynamic.put(msg)
    assert _wait(lambda: len(sink.states) == 3)
    np.testing.assert_allclose(sink.states[-1][1][0], [1.5, 0.0, 0.0])
    assert rmw.endpoint_token(0, "z", 0, 1, "MP", "n", "/tf_static", TF_MESSAGE, depth=1,
                              transient_local=True).endswith("/:1:,1:,:,:,,")


def test_offers_become_a_ros_topic_with_attachment_and_token(sessions):
    from drivers.ros2.bridge import DIAGNOSTIC, RosOutput
    from drivers.ros2.cdr import deserialize
    from services import keys, schema
    a, b = sessions
    out = RosOutput(a, "arm1")
    got = []
    listener = rmw.RosNode(b, "listener")
    listener.subscribe("/pft/arm1/offer", DIAGNOSTIC, lambda key, raw, att: got.append(
        (key, deserialize(raw, DIAGNOSTIC), rmw.decode_attachment(att))))
    assert _wait(lambda: any(t["kind"] == "MP" and t.get("topic") == "/pft/arm1/offer" for t in
                             map(rmw.parse_token, (r.ok.key_expr for r in b.liveliness().get("@ros2_lv/0/**",
                                                                                              timeout=1.0)))))
    time.sleep(0.3)
    offer = schema.OfferMessage("arm1", 2, 12.5, "pour", True, 0.91, 0.4, 0.35, 17, 12.25)
    b.put(keys.offer_key("arm1"), schema.encode(offer))
    b.put(keys.offer_key("arm1"), b'{"v":1,"robot":"arm1"}')   # not an offer: counted, not published
    b.put(keys.offer_key("arm1"), schema.encode(schema.OfferMessage("arm1", 2, 13.0, "pour", active=False)))
    assert _wait(lambda: len(got) == 2 and out.bad == 1)
    (key, status, (seq, stamp, gid)), (_, withdrawn, (seq2, _, _)) = got
    assert key.typename == DIAGNOSTIC and key.hash == rmw.type_hash(DIAGNOSTIC)
    assert (seq, seq2, stamp, len(gid)) == (1, 2, 12_500_000_000, 16)
    values = {kv.key: kv.value for kv in status.values}
    assert (status.level, status.message, status.name, status.hardware_id) == (0, "pour", "pft/arm1", "arm1")
    assert values == {"active": "true", "probability": "0.91", "margin": "0.4", "progress": "0.35",
                      "matched": "17", "since": "12.25", "episode": "2"}
    assert (withdrawn.level, withdrawn.message, {kv.key: kv.value for kv in withdrawn.values}["active"]) == \
        (3, "pour", "false")
    assert out.offers == 2
    out.close()
    listener.close()


def test_the_attachment_is_read_only_for_a_sample_time_the_header_lacks():
    class Node:
        def subscribe(self, *args, **kwargs) -> None:
            pass

    sink = MemorySink()
    bridge = Ros2Bridge(Node(), mapping_from_dict({"effector": {"topic": "/ee", "type": POSE_STAMPED}}), sink)
    key = rmw.TopicKey(0, "/ee", POSE_STAMPED, rmw.type_hash(POSE_STAMPED))
    def raw(ns: int) -> bytes:
        msg = pose_stamped(np.zeros(3), np.array([1.0, 0, 0, 0]), ns, "w")
        return bytes(typestore().serialize_cdr(msg, POSE_STAMPED))
    good = rmw.encode_attachment(1, 7_000_000_000, bytes(16))
    bridge.on_message(key, raw(5_000_000_000), b"broken")     # stamped: the attachment is not needed
    bridge.on_message(key, raw(0), good)                      # unstamped: the source timestamp gives t
    bridge.on_message(key, raw(0), b"broken")                 # unstamped, unreadable attachment: bad
    assert [s[0] for s in sink.states] == [5.0, 7.0]
    assert bridge.stats()["bad"] == 1 and bridge.stats()["published"] == 2
