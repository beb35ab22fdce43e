"""Demonstrations from rosbags: tf trees with a moving object, JointState chains, learned and recognized."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1                      # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer                  # noqa: E402

from drivers.ros2.bags import load_demo_paths, read_bag, recording_mapping, write_mcap   # noqa: E402
from drivers.ros2 import cdr                                       # noqa: E402
from drivers.ros2.cdr import JOINT_STATE, TF_MESSAGE, typestore    # noqa: E402
from drivers.ros2.mapping import Assembler, mapping_from_dict      # noqa: E402
from drivers.ros2.bags import pose_stamped                         # noqa: E402
from pft import TaskLibrary, Trajectory                            # noqa: E402
from pft.geometry import axis_angle, qrotate                 # noqa: E402
from pft.recognize import Recognizer                               # noqa: E402

T = typestore().types
BASE = np.array([0.5, -0.2, 0.1])          # world → base, static
YAW = axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)

MAPPING = {"robot": "arm1",
           "effector": {"topic": "/tf", "type": TF_MESSAGE, "frame": "tool", "parent": "world"},
           "objects": {"cup": {"topic": "/tf", "type": TF_MESSAGE, "frame": "cup", "parent": "world"},
                       "target": {"topic": "/target", "type": "geometry_msgs/PoseStamped"}},
           "D": {"gripper": {"topic": "/gripper", "type": "std_msgs/msg/Bool"}}}


def _tr(parent, child, p, q, ns):
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return T["geometry_msgs/msg/TransformStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])))


def motion(task, scale, n=60):
    """Tool path in the world (n, 3) and the cup's (it rides on a moving tray): reach along x, lift along z."""
    s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n))
    direction = np.array([0.3, 0.0, 0.0]) if task == "reach" else np.array([0.0, 0.0, 0.3])
    tool = BASE + np.array([0.2, 0.1, 0.3]) + scale * s[:, None] * direction
    cup = np.array([0.9, 0.3, 0.0]) + np.stack([0.05 * s, 0.1 * s, 0 * s], 1)
    return tool, cup, (s > 0.5)


def messages(task, scale, t0_ns=10**18):
    """``(topic, typename, ns, message)`` of one demonstration as a ROS system would record it."""
    tool, cup, grip = motion(task, scale)
    out = [("/tf_static", TF_MESSAGE, t0_ns, T[TF_MESSAGE](transforms=[_tr("world", "base", BASE, YAW, t0_ns)]))]
    for i in range(len(tool)):
        ns = t0_ns + (i + 1) * 20_000_000
        # the tool is published in the rotated base frame, the cup on a tray frame moving in the world
        p_base = qrotate(np.array([YAW[0], -YAW[1], -YAW[2], -YAW[3]]), tool[i] - BASE)
        tray = cup[i] - np.array([0.0, 0.0, 0.05])
        target = pose_stamped(np.array([1.0, 0.0, 0.5]), np.array([1.0, 0, 0, 0]), ns, "world")
        out.append(("/target", "geometry_msgs/msg/PoseStamped", ns - 1000, target))
        out.append(("/gripper", "std_msgs/msg/Bool", ns - 500, T["std_msgs/msg/Bool"](data=bool(grip[i]))))
        out.append(("/tf", TF_MESSAGE, ns, T[TF_MESSAGE](transforms=[
            _tr("world", "tray", tray, np.array([1.0, 0, 0, 0]), ns),
            _tr("tray", "cup", np.array([0, 0, 0.05]), YAW, ns),
            _tr("base", "tool", p_base, np.array([YAW[0], -YAW[1], -YAW[2], -YAW[3]]), ns)])))
    return out


def write_bag2(path, msgs, storage=StoragePlugin.MCAP):
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {}
        for topic, typ, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=typestore())
            w.write(conns[topic], ns, typestore().serialize_cdr(msg, typ))
    return path


def write_bag1(path, msgs):
    ts1 = typestore()   # its definitions written in ROS 1 form (the noetic store has no tf2_msgs)
    with Writer1(path) as w:
        conns = {}
        for topic, typ, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts1)
            w.write(conns[topic], ns, ts1.serialize_ros1(msg, typ))
    return path


def test_tf_composition_with_a_moving_object_frame(tmp_path):
    traj = read_bag(write_bag2(tmp_path / "demo", messages("reach", 1.0)), mapping_from_dict(MAPPING))
    tool, cup, grip = motion("reach", 1.0)
    assert traj.names == ("effector", "cup", "target") and traj.n_steps == len(tool)
    np.testing.assert_allclose(traj.P[:, 0], tool, atol=1e-9)
    np.testing.assert_allclose(traj.P[:, 1], cup, atol=1e-9)       # world → tray (moving) → cup
    np.testing.assert_allclose(np.abs(np.einsum("ij,j->i", traj.Q[:, 1], YAW)), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(traj.Q[:, 0, 0]), 1.0, atol=1e-9)   # tool: base yaw undone
    np.testing.assert_array_equal(traj.D["gripper"], grip.astype(int))
    np.testing.assert_allclose(np.diff(traj.t), 0.02, atol=1e-6)   # float64 seconds since 1970


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "ros1"])
def test_bags_of_every_kind_learned_and_recognized(tmp_path, kind):
    mapping_file = tmp_path / "map.json"
    mapping_file.write_text(json.dumps(MAPPING))
    paths = {}
    for task in ("reach", "lift"):
        for i, scale in enumerate((0.9, 1.0, 1.1, 0.95, 1.05)):
            msgs = messages(task, scale)
            path = tmp_path / f"{task}{i}"
            if kind == "ros1":
                path = write_bag1(path.with_suffix(".bag"), msgs)
            else:
                write_bag2(path, msgs, StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
            paths.setdefault(task, []).append(path)
    lib = TaskLibrary()
    for task, bag_paths in paths.items():
        demos = [t for t, _ in load_demo_paths(bag_paths[:4], mapping_file)]
        lib.learn_activity(task, demos, n_envs=10, rng=0, calibrate=False)
    for task, bag_paths in paths.items():
        (test, meta), = load_demo_paths(bag_paths[4:], mapping_file)
        assert meta["robot"] == "arm1"
        assert list(Recognizer(lib, test.initial_state()).run(test))[-1].best == task


def test_a_recording_written_as_mcap_reads_back(tmp_path):
    rng = np.random.default_rng(0)
    n = 40
    P = np.cumsum(rng.normal(0, 0.01, (n, 2, 3)), axis=0)
    Q = np.tile([1.0, 0, 0, 0], (n, 2, 1))
    traj = Trajectory.from_arrays(np.arange(n) * 0.01 + 5.0, P, Q, ("effector", "box"),
                                  {"force": rng.normal(size=n)}, {"gripper": (np.arange(n) > 20).astype(int)})
    path = write_mcap(tmp_path / "rec", traj, "wam1")
    assert (path / "metadata.yaml").is_file() and list(path.glob("*.mcap"))
    back = read_bag(path, recording_mapping("wam1", traj.names, ["force"], ["gripper"]))
    np.testing.assert_allclose(back.P, traj.P)
    np.testing.assert_allclose(back.t, traj.t, atol=1e-9)
    np.testing.assert_allclose(back.C["force"], traj.C["force"])
    np.testing.assert_array_equal(back.D["gripper"], traj.D["gripper"])


def test_joint_state_chain_gives_the_tool_pose_and_a_gripper_joint():
    from drivers.athlete.kinematics import DEFAULT_CHAIN, load_chain
    chain = load_chain(DEFAULT_CHAIN)
    m = mapping_from_dict({"effector": {"topic": "/joint_states", "type": JOINT_STATE, "chain": str(DEFAULT_CHAIN)},
                           "C": {"knee": {"topic": "/joint_states", "type": JOINT_STATE, "joint": "knee_pitch"}},
                           "D": {"hand": {"topic": "/joint_states", "type": JOINT_STATE, "joint": "finger",
                                          "above": 0.02}}})
    asm = Assembler(m)
    q = np.array([0.1, 0.4, -1.0, 0.6, 0.1, 0.2])
    msg = T[JOINT_STATE](header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=3, nanosec=0),
                                                          frame_id=""),
                         name=[*chain.names, "finger"], position=np.r_[q, 0.03], velocity=np.array([]),
                         effort=np.array([]))
    sample = asm.feed("/joint_states", cdr.decode(typestore().serialize_cdr(msg, JOINT_STATE), JOINT_STATE), 0)
    p, quat = chain.pose(q)
    np.testing.assert_allclose(sample.effector.p, p)
    assert sample.t == 3.0 and sample.D == {"hand": 1} and sample.C == {"knee": -1.0}


@pytest.mark.parametrize("doc, field", [
    ({"effector": {"topic": "/p", "type": "std_msgs/msg/String"}}, "mapping.effector.type"),
    ({"effector": {"topic": "p", "type": "geometry_msgs/msg/PoseStamped"}}, "mapping.effector.topic"),
    ({"effector": {"topic": "/tf", "type": TF_MESSAGE, "frame": "tool"}}, "mapping.effector.parent"),
    ({"effector": {"topic": "/j", "type": JOINT_STATE}}, "mapping.effector.chain"),
    ({"effector": {"topic": "/p", "type": "geometry_msgs/msg/PoseStamped"},
      "D": {"g": {"topic": "/p", "type": "std_msgs/msg/Bool"}}}, "mapping.D.g.type"),
    ({"effector": {"topic": "/p", "type": "geometry_msgs/msg/PoseStamped"}, "domain": 300}, "mapping.domain"),
    ({"effector": {"topic": "/p", "type": "geometry_msgs/msg/PoseStamped", "colour": 1}}, "colour"),
])
def test_bad_mappings_name_the_field(doc, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        mapping_from_dict(doc)


def test_a_bag_without_a_mapped_topic_is_named(tmp_path):
    msgs = [m for m in messages("reach", 1.0) if m[0] != "/gripper"]
    with pytest.raises(ValueError, match=r"\['/gripper'\] are not in the bag"):
        read_bag(write_bag2(tmp_path / "b", msgs), mapping_from_dict(MAPPING))


def test_learn_commands_take_bags_through_the_mapping(tmp_path):
    import argparse

    from pft_cli import plan, services
    mapping_file = tmp_path / "map.json"
    mapping_file.write_text(json.dumps(MAPPING))
    bags = [write_bag2(tmp_path / f"b{i}", messages("reach", s)) for i, s in enumerate((0.9, 1.1))]
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    services.register(sub)
    args = parser.parse_args(["learn", "activity", "--label", "reach", "--demos", *map(str, bags),
                              "--map", str(mapping_file)])
    demos = plan.read_demos(args)
    assert [d.n_steps for d, _ in demos] == [60, 60]
    args.map = None
    with pytest.raises(ValueError, match="needs --map"):
        plan.read_demos(args)


def test_a_chain_path_is_read_relative_to_the_mapping_file(tmp_path):
    import shutil

    from drivers.athlete.kinematics import DEFAULT_CHAIN
    from drivers.ros2.mapping import load_mapping
    shutil.copy(DEFAULT_CHAIN, tmp_path / "arm.json")
    (tmp_path / "map.json").write_text(json.dumps(
        {"effector": {"topic": "/joint_states", "type": JOINT_STATE, "chain": "arm.json"}}))
    m = load_mapping(tmp_path / "map.json")
    assert m.effector.chain == str(tmp_path / "arm.json")
    (tmp_path / "map.json").write_text(json.dumps(
        {"effector": {"topic": "/joint_states", "type": JOINT_STATE, "chain": "missing.json"}}))
    with pytest.raises(ValueError, match=r"map\.json\.effector\.chain: .*missing\.json"):
        load_mapping(tmp_path / "map.json")
