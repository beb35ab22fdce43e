"""The direct CDR reader of the mapped types equals rosbags' decode on random messages, and declines to rosbags
whatever it does not read (big-endian, truncated, padded, foreign)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from drivers.ros2 import cdr                                       # noqa: E402
from drivers.ros2.cdr import (BOOL, FLOAT64, JOINT_STATE, POSE_STAMPED, TF_MESSAGE, MessageError,  # noqa: E402
                              typestore)

T = typestore().types
ALPHABET = list("abcxyz_/0123456789") + ["é", "→", "工"]
SPECIAL = [0.0, -0.0, 1e-300, -1e300, math.inf, -math.inf, 5e-324]


def _name(rng, empty: bool = True) -> str:
    return "".join(rng.choice(ALPHABET, size=rng.integers(0 if empty else 1, 12)))


def _float(rng) -> float:
    return float(rng.choice(SPECIAL)) if rng.random() < 0.1 else float(rng.normal(0, 10.0 ** rng.integers(-3, 6)))


def _header(rng):
    stamp = T["builtin_interfaces/msg/Time"](sec=int(rng.integers(-2**31, 2**31)), nanosec=int(rng.integers(0, 2**32)))
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=_name(rng))


def _pose(rng, stamped: bool):
    xyz = [_float(rng) for _ in range(7)]
    if stamped:
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=xyz[3], y=xyz[4],
                                                                                         z=xyz[5], w=xyz[6]))
    return T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                                            rotation=T["geometry_msgs/msg/Quaternion"](x=xyz[3], y=xyz[4], z=xyz[5],
                                                                                       w=xyz[6]))


def random_message(typename: str, rng):
    """A rosbags message of ``typename`` with random strings, counts, stamps and values (inf included)."""
    if typename == POSE_STAMPED:
        return T[typename](header=_header(rng), pose=_pose(rng, True))
    if typename == TF_MESSAGE:
        trs = [T["geometry_msgs/msg/TransformStamped"](header=_header(rng), child_frame_id=_name(rng),
                                                       transform=_pose(rng, False))
               for _ in range(rng.integers(0, 4))]
        return T[typename](transforms=trs)
    if typename == JOINT_STATE:
        n = int(rng.integers(0, 7))
        seq = lambda k: np.array([_float(rng) for _ in range(k)], dtype=float)   # noqa: E731
        return T[typename](header=_header(rng), name=[_name(rng) for _ in range(n)], position=seq(n),
                           velocity=seq(int(rng.choice([0, n]))), effort=seq(int(rng.choice([0, n]))))
    if typename == BOOL:
        return T[typename](data=bool(rng.random() < 0.5))
    return T[typename](data=_float(rng))


TYPES = (POSE_STAMPED, TF_MESSAGE, JOINT_STATE, BOOL, FLOAT64)


@pytest.mark.parametrize("typename", TYPES)
def test_the_direct_reader_equals_rosbags_on_random_messages(typename):
    rng, direct = np.random.default_rng(TYPES.index(typename)), 0
    for _ in range(300):
        raw = bytes(typestore().serialize_cdr(random_message(typename, rng), typename))
        reference = cdr.from_message(typestore().deserialize_cdr(raw, typename), typename)
        assert cdr.decode(raw, typename) == reference
        read = cdr._READERS[typename]
        try:
            read(raw)
            direct += 1
        except cdr._Declined:
            pass
    assert direct == 300   # every well-formed little-endian message takes the direct path


@pytest.mark.parametrize("typename", TYPES)
def test_big_endian_and_padded_payloads_decode_as_rosbags_does(typename):
    rng = np.random.default_rng(7)
    for _ in range(50):
        msg = random_message(typename, rng)
        big = bytes(typestore().serialize_cdr(msg, typename, little_endian=False))
        assert cdr.decode(big, typename) == cdr.from_message(typestore().deserialize_cdr(big, typename), typename)
        little = bytes(typestore().serialize_cdr(msg, typename))
        assert cdr.decode(little + b"\0" * (-len(little) % 4), typename) == cdr.decode(little, typename)


@pytest.mark.parametrize("typename", TYPES)
def test_truncated_or_overlong_payloads_are_rejected_as_rosbags_rejects_them(typename):
    rng = np.random.default_rng(3)
    for _ in range(40):
        raw = bytes(typestore().serialize_cdr(random_message(typename, rng), typename))
        for bad in (raw[:int(rng.integers(0, len(raw)))], raw + b"\0" * 8, raw + b"\x01" * 5):
            try:
                reference = cdr.from_message(typestore().deserialize_cdr(bad, typename), typename)
            except Exception:
                with pytest.raises(MessageError, match=typename):
                    cdr.decode(bad, typename)
            else:
                assert cdr.decode(bad, typename) == reference


def test_a_huge_declared_count_is_rejected_not_allocated():
    for typename in (TF_MESSAGE, JOINT_STATE):
        raw = bytearray(typestore().serialize_cdr(random_message(typename, np.random.default_rng(1)), typename))
        where = 4 if typename == TF_MESSAGE else None
        if where is None:   # JointState: the name count follows the header's frame_id
            n = int.from_bytes(raw[12:16], "little")
            where = (16 + n + 3) & ~3
        raw[where:where + 4] = (2**32 - 1).to_bytes(4, "little")
        with pytest.raises(MessageError, match=typename):
            cdr.decode(bytes(raw), typename)


def test_other_types_are_not_read():
    raw = bytes(typestore().serialize_cdr(T["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    with pytest.raises(MessageError, match="not one the mapping reads"):
        cdr.decode(raw, "std_msgs/msg/String")
