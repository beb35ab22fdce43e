"""The limb bridge: MAVLink 2 joints and mocap in, ``state`` and link ``status`` out.

Each accepted DEBUG_FLOAT_ARRAY of our limb becomes one state sample: the
tool pose from the chain's forward kinematics, plus the latest pose of every
configured mocap object, in the order of the configuration; on a limb with a
gripper, the discrete channel ``gripper`` is 1
while the closure sent after the joints is above ``GRIPPER_CLOSED``. Until every
configured object has been seen once, states are held back (counted as
``waiting_for_objects``), so all samples of a stream have the same points. The link is *up* while a valid
HEARTBEAT arrived within ``heartbeat_timeout`` seconds; the status reports
``link`` up/down on every change and once a second.

Counted, logged, never fatal: frames rejected for a missing or bad signature
and other unparseable frames (``BAD_DATA``), joint arrays of other limbs or
with the wrong layout, joints outside the limits, unusable mocap poses and
mocap from unconfigured sources.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np

from drivers.dh import Chain
from drivers.sink import RateLimitedLog, Sink

from . import mavlink as mav

if TYPE_CHECKING:
    from .control import CommandInbox, LimbController

log = logging.getLogger(__name__)

OUT_OF_RANGE_MARGIN = 0.2  # radians beyond the limits before a joint array is rejected
GRIPPER_CLOSED = 0.5       # closure above which the gripper counts as closed


class LimbBridge:
    """Turns the limb's MAVLink stream on ``conn`` into samples for ``sink``.

    Parameters
    ----------
    conn : pymavlink connection
    chain : Chain
        The limb (``load_chain()``).
    sink : Sink
    limb : int
        Only DEBUG_FLOAT_ARRAY with this ``array_id`` are used.
    objects : mapping of (system, component) to name
        Which mocap source is which object.
    gripper : bool
        The limb ends in a gripper (``has_gripper()``): every state carries ``D["gripper"]``.
    controller : LimbController, optional
        Sees every accepted joint array (``observe``); its ``status()`` is the status's ``control``.
    """

    def __init__(self, conn: Any, chain: Chain, sink: Sink, *, limb: int = 1,
                 objects: Mapping[tuple[int, int], str] | None = None, gripper: bool = False,
                 controller: "LimbController | None" = None, heartbeat_timeout: float = 3.0,
                 status_interval: float = 1.0, latency_window: int = 100_000,
                 clock: Callable[[], float] = time.monotonic):
        self.conn, self.chain, self.sink, self.limb = conn, chain, sink, limb
        self.objects, self.gripper, self.controller = dict(objects or {}), gripper, controller
        self.heartbeat_timeout, self.status_interval, self.clock = heartbeat_timeout, status_interval, clock
        self.counters: Counter[str] = Counter()
        self.latencies: deque[float] = deque(maxlen=latency_window)
        self.poses: dict[str, tuple[list[float], list[float]]] = {}
        self.published = 0
        self.link_up = False
        self._last_heartbeat = -np.inf
        self._last_status = -np.inf
        self._t0 = clock()
        self._t_sample0: float | None = None
        self._t_last: float | None = None
        self._log = RateLimitedLog(log)

    # -- messages ----------------------------------------------------------------
    def handle(self, msg: Any, now: float | None = None) -> bool:
        """Account for one parsed message; returns whether a state was published."""
        now = self.clock() if now is None else now
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            key = "rejected_signature" if "signature" in reason.lower() else "bad_data"
            self.counters[key] += 1
            self._log.warning(key, "MAVLink frame rejected: %s", reason)
            return False
        if kind == "HEARTBEAT":
            self.counters["heartbeats"] += 1
            self._last_heartbeat = now
            self._update_link(now)
            return False
        if kind == "ATT_POS_MOCAP":
            self._mocap(msg)
            return False
        if kind == "DEBUG_FLOAT_ARRAY":
            return self._joints(msg)
        self.counters["ignored"] += 1
        return False

    def _mocap(self, msg: Any) -> None:
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        name = self.objects.get(source)
        if name is None:
            self.counters["unknown_mocap"] += 1
            self._log.warning("unknown_mocap", "ATT_POS_MOCAP from unconfigured source %s ignored", source)
            return
        try:
            self.poses[name] = mav.decode_mocap(msg)
            self.counters["mocap"] += 1
        except mav.MessageError as exc:
            self.counters["bad_mocap"] += 1
            self._log.warning("bad_mocap", "%s", exc)

    def _joints(self, msg: Any) -> bool:
        try:
            limb, q, t_sample = mav.decode_joints(msg, self.chain.n_joints)
            closure = mav.decode_gripper(msg, self.chain.n_joints) if self.gripper else None
        except mav.MessageError as exc:
            self.counters["bad_joints"] += 1
            self._log.warning("bad_joints", "%s", exc)
            return False
        if limb != self.limb:
            self.counters["other_limb"] += 1
            return False
        q = np.array(q)
        if not self.chain.within_limits(q, OUT_OF_RANGE_MARGIN).all():
            self.counters["out_of_range"] += 1
            self._log.warning("out_of_range", "limb joints out of range: %s", np.round(q, 3).tolist())
            return False
        self.counters["joints"] += 1
        if self.controller is not None:
            self.controller.observe(q, closure, self.clock())
        order = self._object_order()
        if len(self.poses) < len(order):
            # every sample of a stream carries the same points: hold off until each configured object was seen
            self.counters["waiting_for_objects"] += 1
            self._log.warning("waiting", "no pose yet for objects %s; state held back",
                              [n for n in order if n not in self.poses])
            return False
        p, quat = self.chain.pose(q)
        names = ["effector"] + order
        P = np.array([p] + [self.poses[n][0] for n in names[1:]])
        Q = np.array([quat] + [self.poses[n][1] for n in names[1:]])
        # the sender's sample time: arrivals bunch up under load, and the recognizer's velocity differences stamps
        if self._t_sample0 is None:
            self._t_sample0 = t_sample
        if self._t_last is not None and t_sample <= self._t_last:
            # reordered UDP or a device clock that went back: a state must not go back in time
            self.counters["stale_time"] += 1
            self._log.warning("stale_time", "joint sample at %.6f s not after the last one; dropped", t_sample)
            return False
        self._t_last = t_sample
        D = {} if closure is None else {"gripper": int(closure > GRIPPER_CLOSED)}
        self.sink.state(t_sample - self._t_sample0, P, Q, tuple(names), {}, D)
        self.published += 1
        self.latencies.append(time.time() - t_sample)
        return True

    def _object_order(self) -> list[str]:
        return list(dict.fromkeys(self.objects.values()))

    # -- link and status ----------------------------------------------------------
    def _update_link(self, now: float) -> None:
        up = now - self._last_heartbeat < self.heartbeat_timeout
        if up != self.link_up:
            self.link_up = up
            (log.info if up else log.warning)("limb %d link %s", self.limb, "up" if up else "DOWN (no heartbeat)")
            self.publish_status(now, force=True)

    def status_detail(self, now: float) -> dict[str, Any]:
        lat = np.array(self.latencies) if self.latencies else np.zeros(1)
        age = now - self._last_heartbeat
        return {"link": "up" if self.link_up else "down", "limb": self.limb,
                "heartbeat_age_s": float(age) if np.isfinite(age) else None,
                "signing": self.conn.mav.signing.secret_key is not None, "published": self.published,
                "objects": sorted(self.poses), "counters": dict(self.counters),
                "latency_p99_s": float(np.percentile(lat, 99)),
                **({"control": self.controller.status()} if self.controller is not None else {})}

    def publish_status(self, now: float | None = None, force: bool = False) -> None:
        now = self.clock() if now is None else now
        if not force and now - self._last_status < self.status_interval:
            return
        self._last_status = now
        self.sink.status(self.link_up, self.status_detail(now))

    # -- the loop ----------------------------------------------------------------
    def poll(self, timeout: float = 0.1) -> None:
        """Handle every message that arrives within ``timeout`` seconds (at least one wait), then the link state."""
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        while msg is not None:
            self.handle(msg)
            msg = self.conn.recv_match(blocking=False)
        now = self.clock()
        self._update_link(now)
        self.publish_status(now)

    def run(self, stop: threading.Event | None = None, duration: float | None = None,
            inbox: "CommandInbox | None" = None) -> None:
        """Poll until ``stop`` or ``duration``; with a controller, one control cycle per its period, fed by ``inbox``.
        """
        stop = stop or threading.Event()
        start = self.clock()
        period = 0.05 if self.controller is None else 1.0 / self.controller.rate
        next_cycle = start
        while not stop.is_set() and (duration is None or self.clock() - start < duration):
            self.poll(min(0.05, period))
            now = self.clock()
            if self.controller is not None and now >= next_cycle:
                next_cycle = max(next_cycle + period, now - period)   # behind: skip cycles rather than burst
                for msg in inbox.drain() if inbox is not None else ():
                    self.controller.command(msg, now)
                self.controller.tick(now)
        self.publish_status(force=True)


def main(url: str, *, options: Any = None, robot: str = "athlete1", limb: int = 1, key: bytes | None = None,
         objects: Mapping[tuple[int, int], str] | None = None, heartbeat_timeout: float = 3.0,
         duration: float | None = None, chain_path: str | None = None, stop: threading.Event | None = None,
         system: int | None = None, control: bool = False, limb_system: int = mav.LIMB_SYSTEM) -> int:
    """The bridge process: MAVLink on ``url`` → ``pft/robots/{robot}/state`` and ``.../status``.

    ``control``: also take setpoints from ``pft/robots/{robot}/command`` and stream joint targets to the
    limb ``limb_system`` (:mod:`drivers.athlete.control`); the controller's state is the status's ``control``.
    """
    from drivers.publisher import ZenohSink
    from services.keys import robot_key
    from services.session import open_session

    from .control import CommandInbox, LimbController
    from .kinematics import has_gripper, load_chain

    chain, gripper = load_chain(chain_path), has_gripper(chain_path)
    conn = mav.connect(url, system=system or mav.BRIDGE_SYSTEM, key=key)
    controller = LimbController(conn, chain, target=(limb_system, mav.LIMB_COMPONENT)) if control else None
    inbox = CommandInbox(robot)
    with open_session(options) as session:
        sink = ZenohSink(session, robot, "athlete")
        commands = session.declare_subscriber(robot_key(robot, "command"),
                                              lambda sample: inbox.put(sample.payload.to_bytes())) if control else None
        bridge = LimbBridge(conn, chain, sink, limb=limb, objects=objects, gripper=gripper, controller=controller,
                            heartbeat_timeout=heartbeat_timeout)
        bridge.publish_status(force=True)
        log.info("ATHLETE bridge on %s (limb %d, %s%s) as robot %r", url, limb, "signed" if key else "unsigned",
                 ", control" if control else "", robot)
        try:
            bridge.run(stop, duration, inbox)
        except KeyboardInterrupt:
            pass
        finally:
            log.info("published %d states; counters %s", bridge.published, dict(bridge.counters))
            if commands is not None:
                commands.undeclare()
            sink.close()
            conn.close()
    return 0
