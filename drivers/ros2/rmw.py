"""What rmw_zenoh puts on Zenoh (Jazzy and later, rmw_zenoh's docs/design.md): data keys, attachments, tokens.

Data key      ``<domain>/<topic without its leading '/'>/<pkg>::msg::dds_::<Type>_/<RIHS01 type hash>``
Attachment    zenoh-ext serialization of (sequence_number int64, source_timestamp int64 ns, source_gid 16 bytes):
              two little-endian int64 then a LEB128 length (16) and the bytes, as rmw_zenoh's ``AttachmentData``.
Liveliness    ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/<node>`` for a node, plus
              ``/<topic>/<dds type>/<hash>/<qos>`` for a publisher or subscription; names with '/' as '%',
              an empty one as '%'; ``qos`` with rmw_zenoh's defaults left empty (``::,<depth>:,:,:,,``).

:class:`RosNode` is a node of its own on a Zenoh session: it declares these tokens, publishes CDR messages
with attachments and subscribes to topics, as an rmw_zenoh node does.
"""

from __future__ import annotations

import hashlib
import itertools
import re
import struct
import time
from typing import Any, Callable, NamedTuple

import zenoh
from zenoh.ext import (CacheConfig, HistoryConfig, Int64, declare_advanced_publisher, declare_advanced_subscriber,
                       z_deserialize, z_serialize)

from pft.codec import PayloadError

from .cdr import MessageError, typestore

LIVELINESS = "@ros2_lv"
GID_SIZE = 16
KEY_CACHE = 64   # distinct data keys a subscription remembers parsed (a topic has one per type and hash)
_ATTACHMENT = struct.Struct("<qqB16s")   # the usual attachment: the gid's LEB128 length is the one byte 16
_ROS_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


def dds_type(typename: str) -> str:
    """``geometry_msgs/msg/PoseStamped`` → ``geometry_msgs::msg::dds_::PoseStamped_``."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type(dds: str) -> str:
    """Inverse of :func:`dds_type`; :class:`MessageError` for anything else."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise MessageError(f"type {dds!r}: not an rmw_zenoh type name pkg::msg::dds_::Type_")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def type_hash(typename: str) -> str:
    """The RIHS01 hash of ``typename`` in the supported distribution's definitions."""
    return typestore().hash_rihs01(typename)


def check_topic(topic: str, what: str = "topic") -> str:
    """An absolute ROS topic name (``/a/b``, letters, digits, underscores)."""
    if not isinstance(topic, str) or not _ROS_NAME.match(topic):
        raise PayloadError(f"{what}: expected an absolute ROS name like '/pft/robot1/best', got {topic!r}")
    return topic


def topic_key(domain: int, topic: str, typename: str | None, hash_: str | None = None) -> str:
    """The data key of ``topic``; ``typename``/``hash_`` None for a wildcard chunk (``*``)."""
    dds = "*" if typename is None else dds_type(typename)
    return f"{int(domain)}/{check_topic(topic).lstrip('/')}/{dds}/{'*' if hash_ is None else hash_}"


class TopicKey(NamedTuple):
    domain: int
    topic: str
    typename: str
    hash: str


def parse_topic_key(key: Any) -> TopicKey:
    """``(domain, topic, typename, hash)`` of a data key; :class:`MessageError` if it is not one."""
    parts = str(key).split("/")
    if len(parts) < 4 or not parts[0].isdigit():
        raise MessageError(f"key {key!r}: not <domain>/<topic>/<type>/<hash>")
    return TopicKey(int(parts[0]), "/" + "/".join(parts[1:-2]), ros_type(parts[-2]), parts[-1])


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """The attachment rmw_zenoh sends with every message (module docstring)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"gid: expected {GID_SIZE} bytes, got {len(gid)}")
    return z_serialize((Int64(seq), Int64(stamp_ns), bytes(gid))).to_bytes()


def decode_attachment(data: Any) -> tuple[int, int, bytes]:
    """``(sequence_number, source_timestamp ns, source_gid)``; :class:`MessageError` if malformed."""
    if isinstance(data, zenoh.ZBytes):
        data = data.to_bytes()
    if isinstance(data, bytes) and len(data) == _ATTACHMENT.size and data[16] == GID_SIZE:
        seq, stamp, _, gid = _ATTACHMENT.unpack(data)
        return seq, stamp, gid
    raw = data if isinstance(data, zenoh.ZBytes) else zenoh.ZBytes(bytes(data))
    try:
        seq, stamp, gid = z_deserialize(tuple[Int64, Int64, bytes], raw)
    except Exception as exc:   # zenoh raises ZDeserializeError or ValueError on short input
        raise MessageError(f"attachment: not rmw_zenoh's (sequence, timestamp, gid) ({exc})") from None
    if len(gid) != GID_SIZE:
        raise MessageError(f"attachment.source_gid: expected {GID_SIZE} bytes, got {len(gid)}")
    return int(seq), int(stamp), bytes(gid)


def mangle(name: str) -> str:
    """A name inside a liveliness token: '/' as '%', the empty name as '%'."""
    return name.replace("/", "%") if name else "%"


def qos_chunk(depth: int = 10, transient_local: bool = False) -> str:
    """Reliable, keep-last ``depth``, volatile or transient-local (rmw's enum value 1): every other field at
    rmw_zenoh's default (empty)."""
    return f":{'1' if transient_local else ''}:,{int(depth)}:,:,:,,"


def node_token(domain: int, zid: str, nid: int, node: str, namespace: str = "", enclave: str = "") -> str:
    return f"{LIVELINESS}/{int(domain)}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{mangle(namespace)}/{node}"


def endpoint_token(domain: int, zid: str, nid: int, eid: int, kind: str, node: str, topic: str, typename: str,
                   *, depth: int = 10, transient_local: bool = False, namespace: str = "", enclave: str = "") -> str:
    """A publisher's (``kind`` ``"MP"``) or subscription's (``"MS"``) liveliness token."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind: expected 'MP' or 'MS', got {kind!r}")
    return (f"{LIVELINESS}/{int(domain)}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{mangle(namespace)}/{node}/"
            f"{mangle(check_topic(topic))}/{dds_type(typename)}/{type_hash(typename)}/"
            f"{qos_chunk(depth, transient_local)}")


def parse_token(key: Any) -> dict[str, Any]:
    """The fields of a liveliness token (``kind``, ``node``, and for endpoints ``topic``, ``typename``, ``hash``)."""
    parts = str(key).split("/")
    if len(parts) < 9 or parts[0] != LIVELINESS or parts[5] not in ("NN", "MP", "MS", "SS", "SC"):
        raise MessageError(f"token {key!r}: not an rmw_zenoh liveliness token")
    out: dict[str, Any] = {"domain": int(parts[1]), "zid": parts[2], "nid": int(parts[3]), "eid": int(parts[4]),
                           "kind": parts[5], "namespace": parts[7].replace("%", "/"), "node": parts[8]}
    if len(parts) >= 13:
        out.update(topic=parts[9].replace("%", "/"), typename=ros_type(parts[10]), hash=parts[11], qos=parts[12])
    return out


class RosPublisher:
    """One ROS 2 publisher on rmw_zenoh's keys: CDR payloads with the attachment, a liveliness token.
    ``transient_local`` keeps the last ``depth`` messages for late subscribers (a Zenoh advanced publisher's
    cache, as rmw_zenoh does for that durability)."""

    def __init__(self, node: "RosNode", topic: str, typename: str, depth: int = 10,
                 transient_local: bool = False) -> None:
        self.topic, self.typename = check_topic(topic), typename
        eid = next(node.ids)
        self.gid = hashlib.sha256(f"{node.zid}/{eid}".encode()).digest()[:GID_SIZE]
        self.seq = 0
        session = node.session
        key = topic_key(node.domain, topic, typename, type_hash(typename))
        if transient_local:
            self._pub = declare_advanced_publisher(session, key, express=True, cache=CacheConfig(depth),
                                                   publisher_detection=True)
        else:
            self._pub = session.declare_publisher(key, express=True)
        self._token = session.liveliness().declare_token(
            endpoint_token(node.domain, node.zid, node.nid, eid, "MP", node.name, topic, typename, depth=depth,
                           transient_local=transient_local, namespace=node.namespace))

    def put(self, msg: Any, stamp_ns: int | None = None) -> None:
        """Serialize ``msg`` (a rosbags message object of our type) and publish it."""
        self.put_raw(typestore().serialize_cdr(msg, self.typename), stamp_ns)

    def put_raw(self, payload: bytes | memoryview, stamp_ns: int | None = None) -> None:
        self.seq += 1   # rmw_zenoh numbers from 1
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        self._pub.put(bytes(payload), attachment=encode_attachment(self.seq, stamp, self.gid))

    def close(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosNode:
    """A ROS 2 node as rmw_zenoh declares one: a node token, then publishers and subscriptions of its own.

    ``callback(key, payload, attachment)`` of :meth:`subscribe` gets the :class:`TopicKey` (parsed, or the
    :class:`MessageError` a foreign key raised), the CDR bytes and the attachment as Zenoh has it (``ZBytes``,
    None when absent; :func:`decode_attachment` reads it, only when needed).
    """

    def __init__(self, session: zenoh.Session, name: str, *, domain: int = 0, namespace: str = "") -> None:
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", name):
            raise PayloadError(f"node: expected a ROS node name (letters, digits, '_'), got {name!r}")
        self.session, self.name, self.domain, self.namespace = session, name, int(domain), namespace
        self.zid = str(session.info.zid())
        self.ids = itertools.count(0)   # one counter for the node and its entities, as rmw_zenoh's context
        self.nid = next(self.ids)
        self._owned: list[Any] = [session.liveliness().declare_token(
            node_token(self.domain, self.zid, self.nid, name, namespace))]

    def publisher(self, topic: str, typename: str, depth: int = 10, transient_local: bool = False) -> RosPublisher:
        pub = RosPublisher(self, topic, typename, depth, transient_local)
        self._owned.append(pub)
        return pub

    def subscribe(self, topic: str, typename: str | None,
                  callback: Callable[[TopicKey | MessageError, bytes, Any], None], depth: int = 10,
                  transient_local: bool = False) -> None:
        """Subscribe to ``topic`` of any type and hash (the callback checks them); token when ``typename``;
        ``transient_local`` also fetches what transient-local publishers kept (also those that start later)."""
        on_sample = self.handler(callback)
        key = topic_key(self.domain, topic, None)
        if transient_local:
            self._owned.append(declare_advanced_subscriber(
                self.session, key, on_sample, history=HistoryConfig(detect_late_publishers=True),
                subscriber_detection=True))
        else:
            self._owned.append(self.session.declare_subscriber(key, on_sample))
        if typename is not None:
            self._owned.append(self.session.liveliness().declare_token(
                endpoint_token(self.domain, self.zid, self.nid, next(self.ids), "MS", self.name, topic, typename,
                               depth=depth, transient_local=transient_local, namespace=self.namespace)))

    def handler(self, callback: Callable[[TopicKey | MessageError, bytes, Any], None]
                ) -> Callable[[zenoh.Sample], None]:
        """The Zenoh callback that parses a sample's key (each distinct key once) and calls ``callback``."""
        parsed: dict[str, TopicKey | MessageError] = {}

        def on_sample(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr)
            key = parsed.get(name)
            if key is None:
                try:
                    key = parse_topic_key(name)
                except MessageError as exc:
                    key = exc
                if isinstance(key, TopicKey) and len(parsed) < KEY_CACHE:
                    parsed[name] = key
            callback(key, sample.payload.to_bytes(), sample.attachment)
        return on_sample

    def close(self) -> None:
        for thing in reversed(self._owned):
            (thing.close if isinstance(thing, RosPublisher) else thing.undeclare)()
        self._owned.clear()
