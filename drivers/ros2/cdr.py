"""The mapped message types as plain records: a direct CDR reader for them, rosbags as reference and fallback.

:func:`decode` turns a CDR payload of one of the mapping's types into a :class:`Decoded`; :func:`from_message`
does the same from a rosbags message object (ROS 1 bags, and every payload the direct reader declines).
``value`` per type (positions m, quaternions in the message's order x, y, z, w)::

    geometry_msgs/msg/PoseStamped   (px, py, pz, qx, qy, qz, qw)
    tf2_msgs/msg/TFMessage          ((parent, child, (px, py, pz, qx, qy, qz, qw)), ...) one per transform
    sensor_msgs/msg/JointState      (names, positions): a tuple of str and a tuple of float
    std_msgs/msg/Bool               bool
    std_msgs/msg/Float64            float

The direct reader takes little-endian plain CDR (rmw_zenoh's and rosbag2's encoding) and reads the fixed
layout with :mod:`struct`; it hands anything else (big-endian, truncated, trailing bytes, bad strings) to
rosbags' generated deserializer, which stays the reference (``tests/test_ros2_cdr.py`` holds both equal).
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any, Callable, NamedTuple

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
BOOL = "std_msgs/msg/Bool"
FLOAT64 = "std_msgs/msg/Float64"
CDR_LE = b"\x00\x01\x00\x00"   # encapsulation: plain CDR, little endian, no options

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")        # builtin_interfaces/Time: sec, nanosec
_STAMP = struct.Struct("<iII")      # a Header at offset 4: sec, nanosec, the frame_id's length with its NUL
_POSE = struct.Struct("<7d")
_BOOL = struct.Struct("<?")
_F64 = struct.Struct("<d")


class MessageError(ValueError):
    """A ROS message that does not decode or does not fit the mapping (counted, never published)."""


class Decoded(NamedTuple):
    """One message: ``stamp_ns`` its header stamp (the first transform's for a TFMessage; 0 when it has none
    or it is zero), ``value`` as the module docstring gives per type."""

    stamp_ns: int
    value: Any


class _Declined(Exception):
    """The direct reader leaves this payload to rosbags."""


def _string(raw: bytes, o: int) -> tuple[str, int]:
    """The CDR string at the next 4-aligned offset (length with its NUL, bytes) and the offset after it."""
    o = (o + 3) & ~3
    (n,) = _U32.unpack_from(raw, o)
    end = o + 4 + n
    if n == 0 or end > len(raw) or raw[end - 1] != 0:
        raise _Declined
    return raw[o + 4:end - 1].decode(), end


def _header(raw: bytes, o: int) -> tuple[int, str, int]:
    """``(stamp ns, frame_id, offset after it)`` of a std_msgs/Header at the next 4-aligned offset."""
    o = (o + 3) & ~3
    sec, nsec = _TIME.unpack_from(raw, o)
    frame, o = _string(raw, o + 8)
    return sec * 1_000_000_000 + nsec, frame, o


def _align8(o: int) -> int:
    """The next 8-aligned offset (CDR aligns relative to the end of the 4-byte encapsulation header)."""
    return 4 + ((o - 4 + 7) & ~7)


def _pose_stamped(raw: bytes) -> tuple[Any, int]:
    # _header and _align8 written out: this is the bridge's most frequent message
    sec, nsec, n = _STAMP.unpack_from(raw, 4)
    end = 16 + n
    if n == 0 or raw[end - 1] != 0:
        raise _Declined
    raw[16:end - 1].decode()   # rosbags rejects a frame_id that is not UTF-8
    o = 4 + ((end + 3) & ~7)
    return Decoded(sec * 1_000_000_000 + nsec, _POSE.unpack_from(raw, o)), o + 56


def _tf_message(raw: bytes) -> tuple[Any, int]:
    (n,) = _U32.unpack_from(raw, 4)
    if n > len(raw) // 80:   # a transform takes at least 80 bytes: a count that cannot fit
        raise _Declined
    o, out, first = 8, [], 0
    for i in range(n):
        stamp, parent, o = _header(raw, o)
        child, o = _string(raw, o)
        o = _align8(o)
        out.append((parent, child, _POSE.unpack_from(raw, o)))
        first = stamp if i == 0 else first
        o += 56
    return Decoded(first, tuple(out)), o


def _doubles(raw: bytes, o: int) -> tuple[tuple[float, ...], int]:
    """A sequence<double> at the next 4-aligned offset: its values and the offset after it."""
    o = (o + 3) & ~3
    (n,) = _U32.unpack_from(raw, o)
    o += 4
    if n == 0:
        return (), o
    o = _align8(o)
    if o + 8 * n > len(raw):
        raise _Declined
    return struct.unpack_from(f"<{n}d", raw, o), o + 8 * n


def _joint_state(raw: bytes) -> tuple[Any, int]:
    stamp, _, o = _header(raw, 4)
    o = (o + 3) & ~3
    (n,) = _U32.unpack_from(raw, o)
    if n > len(raw) // 5:
        raise _Declined
    o += 4
    names = []
    for _ in range(n):
        name, o = _string(raw, o)
        names.append(name)
    position, o = _doubles(raw, o)
    _, o = _doubles(raw, o)   # velocity
    _, o = _doubles(raw, o)   # effort
    return Decoded(stamp, (tuple(names), position)), o


def _bool(raw: bytes) -> tuple[Any, int]:
    return Decoded(0, _BOOL.unpack_from(raw, 4)[0]), 5


def _float64(raw: bytes) -> tuple[Any, int]:
    return Decoded(0, _F64.unpack_from(raw, 4)[0]), 12


_READERS: dict[str, Callable[[bytes], tuple[Any, int]]] = {
    POSE_STAMPED: _pose_stamped, TF_MESSAGE: _tf_message, JOINT_STATE: _joint_state, BOOL: _bool,
    FLOAT64: _float64}


def decode(raw: bytes | memoryview, typename: str) -> Decoded:
    """A CDR payload of a mapped type as a :class:`Decoded`; :class:`MessageError` if it does not decode."""
    if not isinstance(raw, bytes):
        raw = bytes(raw)
    read = _READERS.get(typename)
    if read is not None and raw[:4] == CDR_LE:
        try:
            out, end = read(raw)
        except (_Declined, struct.error, IndexError, UnicodeDecodeError):
            pass
        else:
            if (len(raw) - end) in (0, 1, 2, 3):   # CDR pads a message to a multiple of 4 bytes
                return out
    return from_message(deserialize(raw, typename), typename)


def deserialize(raw: bytes | memoryview, typename: str) -> Any:
    """A CDR payload as a rosbags message object; :class:`MessageError` if it does not decode as ``typename``."""
    try:
        return typestore().deserialize_cdr(raw, typename)
    except Exception as exc:   # rosbags raises assorted struct/index/key errors on truncated or foreign data
        raise MessageError(f"{typename}: payload does not decode as CDR ({type(exc).__name__}: {exc})") from None


def _stamp(header: Any) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _pq(pose: Any) -> tuple[float, ...]:
    p = getattr(pose, "position", None) or pose.translation
    o = getattr(pose, "orientation", None) or pose.rotation
    return (float(p.x), float(p.y), float(p.z), float(o.x), float(o.y), float(o.z), float(o.w))


def from_message(msg: Any, typename: str) -> Decoded:
    """The :class:`Decoded` of a rosbags message object of ``typename`` (one of the module docstring's)."""
    if typename == POSE_STAMPED:
        return Decoded(_stamp(msg.header), _pq(msg.pose))
    if typename == TF_MESSAGE:
        trs = msg.transforms
        return Decoded(_stamp(trs[0].header) if len(trs) else 0,
                       tuple((tr.header.frame_id, tr.child_frame_id, _pq(tr.transform)) for tr in trs))
    if typename == JOINT_STATE:
        return Decoded(_stamp(msg.header), (tuple(msg.name), tuple(float(x) for x in msg.position)))
    if typename == BOOL:
        return Decoded(0, bool(msg.data))
    if typename == FLOAT64:
        return Decoded(0, float(msg.data))
    raise MessageError(f"type {typename!r}: not one the mapping reads ({sorted(_READERS)})")


@lru_cache(maxsize=None)
def typestore():
    """The rosbags typestore of ROS 2 Jazzy (message definitions, CDR codecs, RIHS01 hashes)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)
