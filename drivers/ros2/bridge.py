"""`pft drive ros2 --map MAPPING`: ROS 2 topics on rmw_zenoh keys ↔ pft topics, without ROS.

In: every mapped topic is subscribed as rmw_zenoh keys it (:mod:`.rmw`), decoded from CDR (:mod:`.cdr`) and
run through the mapping's :class:`~drivers.ros2.mapping.Assembler`; each completed sample goes out on
``pft/robots/{robot}/state``. Payloads whose type or type hash differ from the mapping's are counted
``unknown``, ones that do not decode or fit ``bad``; neither is published.

Out (:class:`RosOutput`): the robot's ``likelihoods`` and ``offer`` become ROS 2 topics of a node
``pft_{robot}``, all ``diagnostic_msgs/msg/DiagnosticStatus`` but the best label:

``/pft/{robot}/likelihoods``
    ``message`` the best label, one ``KeyValue`` per task ``loglik/<label>`` and ``progress/<label>``.
``/pft/{robot}/best``
    ``std_msgs/msg/String``, the best label.
``/pft/{robot}/offer``
    the executor's offer (:class:`~services.schema.OfferMessage`): ``message`` the label, ``level`` OK (0)
    while the offer stands and STALE (3) when it is withdrawn; ``KeyValue`` ``active``, ``probability``,
    ``margin``, ``progress``, ``matched``, ``since``, ``episode``.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections import Counter
from typing import Any

import zenoh

from pft.codec import PayloadError
from services import keys, schema

from . import cdr
from .mapping import Assembler, Mapping, load_mapping
from .rmw import RosNode, TopicKey, decode_attachment, type_hash

log = logging.getLogger(__name__)
DIAGNOSTIC = "diagnostic_msgs/msg/DiagnosticStatus"
STRING = "std_msgs/msg/String"
OK, STALE = 0, 3   # diagnostic_msgs/DiagnosticStatus levels


class Ros2Bridge:
    """Mapped ROS topics → ``sink.sample``; thread-safe (Zenoh calls back from its own threads).

    ``sink`` takes whole samples (:meth:`drivers.publisher.ZenohSink.sample`). ``counters``: ``received``,
    ``published``, ``bad`` (CDR or content), ``unknown`` (type or hash), plus the assembler's ``waiting`` and
    ``stale``.
    """

    def __init__(self, node: RosNode, mapping: Mapping, sink: Any) -> None:
        self.mapping, self.sink = mapping, sink
        self.assembler = Assembler(mapping)
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._topics = mapping.topics()
        self._effector = mapping.effector.topic
        # per topic, what a payload must declare: (type name, RIHS01 hash)
        self._expect = {t: (typ, type_hash(typ)) for t, typ in self._topics.items()}
        for topic, typ in self._topics.items():
            # static transforms are sent once, transient-local: a bridge started later fetches them
            node.subscribe(topic, typ, self.on_message, transient_local=topic == mapping.tf_static)

    def on_message(self, key: TopicKey | cdr.MessageError, payload: bytes, attachment: Any) -> None:
        """One rmw_zenoh sample (see :meth:`RosNode.subscribe`)."""
        with self._lock:
            self.counters["received"] += 1
            try:
                sample = self._decode(key, payload, attachment)
            except cdr.MessageError as exc:
                self.counters["bad"] += 1
                log.debug("rejected: %s", exc)
                return
            if sample is None:
                return
            self.sink.sample(sample)
            self.counters["published"] += 1

    def _decode(self, key: TopicKey | cdr.MessageError, payload: bytes, attachment: Any) -> Any:
        expect = None if isinstance(key, cdr.MessageError) else self._expect.get(key.topic)
        if expect is None or key.typename != expect[0] or key.hash != expect[1]:
            self.counters["unknown"] += 1
            log.debug("%s: unexpected type or hash, expected %s", key, expect)
            return None
        msg = cdr.decode(payload, expect[0])
        # the source timestamp stands in for a header stamp of zero, where a sample is made
        stamp = 0
        if not msg.stamp_ns and key.topic == self._effector:
            stamp = decode_attachment(attachment)[1] if attachment is not None else time.time_ns()
        return self.assembler.feed(key.topic, msg, stamp)

    def stats(self) -> dict[str, int]:
        with self._lock:
            a = self.assembler
            return {**self.counters, "waiting": a.waiting, "stale": a.stale}


class RosOutput:
    """The recognizer's ``likelihoods`` and the executor's ``offer`` of ``robot`` as ROS 2 topics (module
    docstring). ``sent`` counts likelihoods, ``offers`` offers, ``bad`` payloads that did not decode."""

    def __init__(self, session: zenoh.Session, robot: str, *, domain: int = 0) -> None:
        robot = keys.check_name(robot, "robot")
        self.node = RosNode(session, f"pft_{robot}", domain=domain)
        self.likelihoods = self.node.publisher(f"/pft/{robot}/likelihoods", DIAGNOSTIC)
        self.best = self.node.publisher(f"/pft/{robot}/best", STRING)
        self.offer = self.node.publisher(f"/pft/{robot}/offer", DIAGNOSTIC)
        self.sent = self.offers = self.bad = 0
        self._subs = [session.declare_subscriber(keys.likelihoods_key(robot), self._on(schema.LikelihoodsMessage,
                                                                                        self.publish)),
                      session.declare_subscriber(keys.offer_key(robot), self._on(schema.OfferMessage,
                                                                                  self.publish_offer))]

    def _on(self, type_: type, publish: Any) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = schema.decode(sample.payload.to_bytes(), type_)
            except PayloadError as exc:
                self.bad += 1
                log.warning("rejected %s: %s", type_.what, exc)
                return
            publish(msg)
        return on_sample

    def publish(self, msg: Any) -> None:
        """One :class:`~services.schema.LikelihoodsMessage` as a DiagnosticStatus and a String."""
        T = cdr.typestore().types
        values = [(f"loglik/{k}", repr(float(v))) for k, v in msg.loglik.items()]
        values += [(f"progress/{k}", repr(float(v))) for k, v in msg.progress.items()]
        stamp = int(msg.t * 1e9)
        self.likelihoods.put(_status(OK, msg.robot, msg.best, values), stamp)
        self.best.put(T[STRING](data=msg.best), stamp)
        self.sent += 1

    def publish_offer(self, msg: Any) -> None:
        """One :class:`~services.schema.OfferMessage` as a DiagnosticStatus (module docstring)."""
        values = [("active", "true" if msg.active else "false"), ("probability", repr(float(msg.probability))),
                  ("margin", repr(float(msg.margin))), ("progress", repr(float(msg.progress))),
                  ("matched", str(int(msg.matched))), ("since", repr(float(msg.since))),
                  ("episode", str(int(msg.episode)))]
        self.offer.put(_status(OK if msg.active else STALE, msg.robot, msg.label, values), int(msg.t * 1e9))
        self.offers += 1

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.node.close()


def _status(level: int, robot: str, message: str, values: list[tuple[str, str]]) -> Any:
    """A ``diagnostic_msgs/msg/DiagnosticStatus`` named ``pft/{robot}`` with ``values`` as KeyValues."""
    T = cdr.typestore().types
    kv = T["diagnostic_msgs/msg/KeyValue"]
    return T[DIAGNOSTIC](level=level, name=f"pft/{robot}", message=message, hardware_id=robot,
                         values=[kv(key=k, value=v) for k, v in values])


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
        gc.collect()
        gc.freeze()   # what start-up built stays out of every later collection (shorter pauses per message)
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
