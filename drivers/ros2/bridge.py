"""`pft drive ros2 --map MAPPING`: ROS 2 topics on rmw_zenoh keys ↔ pft topics, without ROS.

In: every mapped topic is subscribed as rmw_zenoh keys it (:mod:`.rmw`), decoded from CDR with rosbags and
run through the mapping's :class:`~drivers.ros2.mapping.Assembler`; each completed sample goes out on
``pft/robots/{robot}/state``. Payloads whose type or type hash differ from the mapping's are counted
``unknown``, ones that do not decode or fit ``bad``; neither is published.

Out (:class:`RosOutput`): the robot's ``likelihoods`` become ROS 2 topics of a node ``pft_{robot}``:
``/pft/{robot}/likelihoods`` (``diagnostic_msgs/msg/DiagnosticStatus``: ``message`` the best label, one
``KeyValue`` per task ``loglik/<label>`` and ``progress/<label>``, the offers of how far each task is) and
``/pft/{robot}/best`` (``std_msgs/msg/String``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Any

import zenoh

from pft.codec import PayloadError
from services import keys, schema

from .mapping import Assembler, Mapping, MessageError, decode_cdr, load_mapping, typestore
from .rmw import RosNode, TopicKey, decode_attachment, type_hash

log = logging.getLogger(__name__)
DIAGNOSTIC = "diagnostic_msgs/msg/DiagnosticStatus"
STRING = "std_msgs/msg/String"


class Ros2Bridge:
    """Mapped ROS topics → ``sink.state``; thread-safe (Zenoh calls back from its own threads).

    ``counters``: ``received``, ``published``, ``bad`` (CDR or content), ``unknown`` (type or hash), plus
    the assembler's ``waiting`` and ``stale``.
    """

    def __init__(self, node: RosNode, mapping: Mapping, sink: Any) -> None:
        self.mapping, self.sink = mapping, sink
        self.assembler = Assembler(mapping)
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._topics = mapping.topics()
        self._hashes = {t: type_hash(typ) for t, typ in self._topics.items()}
        for topic, typ in self._topics.items():
            # static transforms are sent once, transient-local: a bridge started later fetches them
            node.subscribe(topic, typ, self.on_message, transient_local=topic == mapping.tf_static)

    def on_message(self, key: TopicKey | MessageError, payload: bytes, attachment: bytes | None) -> None:
        """One rmw_zenoh sample (see :meth:`RosNode.subscribe`)."""
        with self._lock:
            self.counters["received"] += 1
            try:
                sample = self._decode(key, payload, attachment)
            except MessageError as exc:
                self.counters["bad"] += 1
                log.debug("rejected: %s", exc)
                return
            if sample is None:
                return
            self.sink.state(*_state_args(sample))
            self.counters["published"] += 1

    def _decode(self, key: TopicKey | MessageError, payload: bytes, attachment: bytes | None) -> Any:
        if isinstance(key, MessageError) or key.topic not in self._topics:
            self.counters["unknown"] += 1
            return None
        typ = self._topics[key.topic]
        if key.typename != typ or key.hash != self._hashes[key.topic]:
            self.counters["unknown"] += 1
            log.debug("%s: type %s %s, expected %s %s", key.topic, key.typename, key.hash, typ, self._hashes[key.topic])
            return None
        stamp = decode_attachment(attachment)[1] if attachment is not None else time.time_ns()
        return self.assembler.feed(key.topic, decode_cdr(payload, typ), stamp)

    def stats(self) -> dict[str, int]:
        with self._lock:
            a = self.assembler
            return {**self.counters, "waiting": a.waiting, "stale": a.stale}


def _state_args(sample: Any) -> tuple:
    s = sample.to_state()
    return s.t, s.P, s.Q, s.names, s.C, s.D


class RosOutput:
    """The recognizer's ``likelihoods`` of ``robot`` republished as ROS 2 topics (module docstring)."""

    def __init__(self, session: zenoh.Session, robot: str, *, domain: int = 0) -> None:
        robot = keys.check_name(robot, "robot")
        self.node = RosNode(session, f"pft_{robot}", domain=domain)
        self.likelihoods = self.node.publisher(f"/pft/{robot}/likelihoods", DIAGNOSTIC)
        self.best = self.node.publisher(f"/pft/{robot}/best", STRING)
        self.sent = self.bad = 0
        self._sub = session.declare_subscriber(keys.likelihoods_key(robot), self._on_likelihoods)

    def _on_likelihoods(self, sample: zenoh.Sample) -> None:
        try:
            msg = schema.decode(sample.payload.to_bytes(), schema.LikelihoodsMessage)
        except PayloadError as exc:
            self.bad += 1
            log.warning("rejected likelihoods: %s", exc)
            return
        self.publish(msg)

    def publish(self, msg: Any) -> None:
        """One :class:`~services.schema.LikelihoodsMessage` as a DiagnosticStatus and a String."""
        T = typestore().types
        kv = T["diagnostic_msgs/msg/KeyValue"]
        values = [kv(key=f"loglik/{k}", value="nan" if v is None else repr(float(v))) for k, v in msg.loglik.items()]
        values += [kv(key=f"progress/{k}", value=repr(float(v))) for k, v in msg.progress.items()]
        stamp = int(msg.t * 1e9)
        self.likelihoods.put(T[DIAGNOSTIC](level=0, name=f"pft/{msg.robot}", message=msg.best,
                                           hardware_id=msg.robot, values=values), stamp)
        self.best.put(T[STRING](data=msg.best), stamp)
        self.sent += 1

    def close(self) -> None:
        self._sub.undeclare()
        self.node.close()


def main(mapping_path: str, *, options: Any = None, robot: str | None = None, output: bool = True,
         duration: float | None = None, stop: threading.Event | None = None, status_period: float = 1.0) -> int:
    """The bridge process: mapped ROS topics → ``pft/robots/{robot}/state``; likelihoods → ROS topics."""
    from drivers.publisher import ZenohSink
    from services.session import open_session

    mapping = load_mapping(mapping_path)
    robot = robot or mapping.robot
    stop = stop or threading.Event()
    with open_session(options) as session:
        sink = ZenohSink(session, robot, "ros2")
        node = RosNode(session, f"pft_bridge_{robot}", domain=mapping.domain)
        bridge = Ros2Bridge(node, mapping, sink)
        out = RosOutput(session, robot, domain=mapping.domain) if output else None
        log.info("ROS 2 bridge (domain %d, topics %s) as robot %r", mapping.domain, sorted(mapping.topics()), robot)
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while not stop.wait(status_period) and (deadline is None or time.monotonic() < deadline):
                sink.status(True, bridge.stats())
        except KeyboardInterrupt:
            pass
        finally:
            log.info("bridge counters %s", bridge.stats())
            if out is not None:
                out.close()
            node.close()
            sink.close()
    return 0
