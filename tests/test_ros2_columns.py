"""A bag read column-wise gives the samples the assembler gives one message at a time: random interleavings,
waiting starts, stale and repeated times, header stamps of zero, a topic shared by two sources, payloads of
mixed layouts (which go to the assembler)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin, Writer                  # noqa: E402

from drivers.ros2 import bags, columns                             # noqa: E402
from drivers.ros2.bags import pose_stamped, read_bag               # noqa: E402
from drivers.ros2.cdr import BOOL, FLOAT64, POSE_STAMPED, typestore   # noqa: E402
from drivers.ros2.mapping import mapping_from_dict                 # noqa: E402

T = typestore().types
MAPPING = {"effector": {"topic": "/ee", "type": POSE_STAMPED},
           "objects": {"box": {"topic": "/box", "type": POSE_STAMPED},
                       "twin": {"topic": "/ee", "type": POSE_STAMPED}},   # the effector's own topic again
           "C": {"force": {"topic": "/force", "type": FLOAT64}},
           "D": {"gripper": {"topic": "/gripper", "type": BOOL}}}


def _message(topic: str, rng, ns: int, frames: dict[str, str]):
    if topic == "/gripper":
        return BOOL, T[BOOL](data=bool(rng.random() < 0.5))
    if topic == "/force":
        return FLOAT64, T[FLOAT64](data=float(rng.normal()))
    q = rng.normal(size=4)
    stamp = 0 if rng.random() < 0.1 else ns + int(rng.integers(-3, 3)) * 10**7   # some repeat or go back
    return POSE_STAMPED, pose_stamped(rng.normal(size=3), q, max(stamp, 0), frames[topic])


def write_random_bag(path, rng, n: int, frames: dict[str, str]):
    """``n`` messages of the mapping's topics in a random order (the effector less often at the start)."""
    topics = ["/ee", "/box", "/force", "/gripper"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, typ, typestore=typestore())
                 for t, typ in zip(topics, (POSE_STAMPED, POSE_STAMPED, FLOAT64, BOOL))}
        for i in range(n):
            topic = topics[int(rng.choice(4, p=[0.4, 0.2, 0.2, 0.2]))]
            ns = 10**9 + i * 10**7
            typ, msg = _message(topic, rng, ns, frames(i) if callable(frames) else frames)
            w.write(conns[topic], ns, typestore().serialize_cdr(msg, typ))
    return path


def _same(a, b):
    assert a.names == b.names
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.Q, b.Q)
    assert a.C.keys() == b.C.keys() and a.D.keys() == b.D.keys()
    for k in a.C:
        np.testing.assert_array_equal(a.C[k], b.C[k])
    for k in a.D:
        np.testing.assert_array_equal(a.D[k], b.D[k])


@pytest.mark.parametrize("seed", range(6))
def test_columns_equal_the_assembler_on_random_bags(tmp_path, seed, monkeypatch):
    rng, mapping = np.random.default_rng(seed), mapping_from_dict(MAPPING)
    path = write_random_bag(tmp_path / "bag", rng, 400, {"/ee": "world", "/box": "a_longer_frame_name"})
    slow = read_bag(path, mapping, by_columns=False)
    monkeypatch.setattr(bags, "_assemble", None)   # the column path alone
    fast = read_bag(path, mapping)
    assert fast.n_steps > 10
    _same(fast, slow)


def test_payloads_of_mixed_layouts_go_to_the_assembler(tmp_path, monkeypatch):
    rng, mapping = np.random.default_rng(9), mapping_from_dict(MAPPING)
    frames = lambda i: {"/ee": "w" * (1 + i % 3), "/box": "world"}   # noqa: E731  frame_id length varies
    path = write_random_bag(tmp_path / "bag", rng, 300, frames)
    with pytest.raises(columns.Declined):
        from rosbags.rosbag2 import Reader
        with Reader(path) as reader:
            conn = next(c for c in reader.connections if c.topic == "/ee")
            columns.poses([raw for _, _, raw in reader.messages(connections=[conn])])
    _same(read_bag(path, mapping), read_bag(path, mapping, by_columns=False))


def test_a_zero_quaternion_is_rejected_by_both(tmp_path):
    mapping = mapping_from_dict({"effector": {"topic": "/ee", "type": POSE_STAMPED}})
    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/ee", POSE_STAMPED, typestore=typestore())
        for i in range(5):
            q = np.zeros(4) if i == 3 else np.array([1.0, 0, 0, 0])
            w.write(conn, 10**9 + i, typestore().serialize_cdr(pose_stamped(np.zeros(3), q, 10**9 + i, "w"),
                                                               POSE_STAMPED))
    for by_columns in (True, False):
        with pytest.raises(ValueError, match=r"/ee.*non-zero quaternion"):
            read_bag(tmp_path / "bag", mapping, by_columns=by_columns)


@pytest.mark.parametrize("mode", ["FILE", "MESSAGE", "STORAGE"])
def test_zstd_compressed_bags_read_the_same(tmp_path, mode):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode
    mapping = mapping_from_dict({"effector": {"topic": "/ee", "type": POSE_STAMPED}})
    writer = Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode[mode], CompressionFormat.ZSTD)
    P = np.random.default_rng(4).normal(size=(30, 3))
    with writer:
        conn = writer.add_connection("/ee", POSE_STAMPED, typestore=typestore())
        for i, p in enumerate(P):
            ns = 10**9 + i * 10**7
            writer.write(conn, ns, typestore().serialize_cdr(pose_stamped(p, np.array([1.0, 0, 0, 0]), ns, "w"),
                                                             POSE_STAMPED))
    traj = read_bag(tmp_path / "bag", mapping)
    np.testing.assert_array_equal(traj.P[:, 0], P)
    _same(traj, read_bag(tmp_path / "bag", mapping, by_columns=False))
