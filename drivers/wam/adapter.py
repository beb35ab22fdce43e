"""The WAM adapter: wake and identify the pucks, poll positions at a fixed rate, publish the effector state.

One cycle (500 Hz by default): send ``GET P`` to the WAM group, collect one
position frame per puck until every puck has answered or ``reply_timeout``
passes, convert counts → motor angles → joint angles (``inv(j2mp)``), run
forward kinematics and hand the effector pose to the sink, stamped when the
request went out (a puck latches its position on the request). CAN frames
carry no sequence number, so replies are matched to requests by order:
frames queued when a cycle starts, and a puck's first frame after it missed
the previous request, answer an earlier request (``late_replies``). A cycle
in which a puck did not answer its request publishes no state
(``incomplete_cycles``; the controller still acts on the held readings). Every
``hand_every``-th cycle (and every cycle until each hand puck has answered
since it was identified) also polls the hand group; the hand is ``closed``
(discrete channel ``gripper`` = 1, the name :mod:`pft.execute` and
:mod:`pft.datasets.world3d` use) when its fingers average more than
``hand_threshold`` of the closed count.

A CAN bus carries no object poses, so the scene's objects are given to the
adapter (``objects``: name → position (3,) m and orientation (4,) [w, x, y, z],
the table frame (drivers.wam.model: the mount), as a calibrated table layout or a mocap system would give
them) and every state sample carries them after the effector, in that order.

Faults never stop the loop. Error frames, frames of the wrong length,
unknown pucks and joint angles outside the limits are counted (``counters``)
and logged at most once a second per kind. A puck that has not answered for
``max_stale`` cycles is *missing*: no state is published until it answers
again (the controller holds its last reading for up to ``max_stale``
cycles), and the status says which pucks are missing. Missing pucks are probed every
``probe_interval`` seconds and woken again if they report STAT 0.

The sink is any object with ``state(t, P, Q, names, C, D)`` and
``status(ok, detail)`` (:class:`drivers.publisher.ZenohSink` on Zenoh).

With a ``controller`` (:class:`drivers.wam.control.WamController`, opt-in) the
adapter is also libbarrett's host-side loop: every cycle with a full reading
it computes joint torques, converts them to puck torques
(``IPNM · inv(j2mp)ᵀ τ``) and sends them packed to groups 0x401 (pucks 1–4)
and 0x402 (5–7). Setpoints reach it through :meth:`WamAdapter.command`; a
setpoint's gripper goes to the hand pucks as ``SET M`` (0 open, the closed
count closed) when it changes. In a
cycle without a reading it sends zero torques (counted as
``control_blind``), as a real WAM's safety module idles the motors. The
status gains ``control`` (see :meth:`WamController.status_detail`) and is
not ok while the controller has a latched fault.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from typing import TYPE_CHECKING, Any, Callable, Iterable

import can
import numpy as np

from drivers.sink import RateLimitedLog, Sink
from pft.execute.execution import GRIPPER
from pft.geometry import unit_quaternions

from . import codec

from .kinematics import WamModel
from .simulator import HAND_CLOSED_COUNTS

if TYPE_CHECKING:
    from services.schema.command import CommandMessage

    from .control import WamController

log = logging.getLogger(__name__)

OUT_OF_RANGE_MARGIN = 0.2  # radians beyond the joint limits before a reading is rejected


class WamAdapter:
    """Polls a WAM's pucks over ``bus`` and publishes its effector pose to ``sink``.

    Parameters
    ----------
    bus : can.BusABC
    model : WamModel
    sink : Sink
    rate : float
        Poll rate, Hz (libbarrett's control loop runs at 500 Hz).
    hand_pucks : iterable of int
        Hand pucks to look for; those that do not answer at start are ignored.
    reply_timeout : float, optional
        Seconds to wait for the position replies of one cycle; default 60 % of the period.
    objects : dict name → (p (3,), q (4,) [w, x, y, z]), optional
        Fixed scene objects published with the effector in every state sample (table frame, m).
    """

    def __init__(self, bus: can.BusABC, model: WamModel, sink: Sink, *, rate: float = 500.0,
                 hand_pucks: Iterable[int] = (11, 12, 13), hand_every: int = 10, hand_threshold: float = 0.5,
                 reply_timeout: float | None = None, max_stale: int = 10, probe_interval: float = 0.5,
                 status_interval: float = 1.0, wake_timeout: float = 2.0, latency_window: int = 100_000,
                 clock: Callable[[], float] = time.perf_counter, controller: "WamController | None" = None,
                 objects: dict[str, tuple[Any, Any]] | None = None):
        if rate <= 0:
            raise ValueError(f"rate: expected a positive poll rate in Hz, got {rate}")
        self._names, self._obj_P, self._obj_Q = scene_rows(objects or {})
        self.bus, self.model, self.sink = bus, model, sink
        self.rate, self.period = rate, 1.0 / rate
        self.reply_timeout = 0.6 * self.period if reply_timeout is None else reply_timeout
        self.hand_candidates = tuple(hand_pucks)
        self.hand_every, self.hand_threshold = max(1, hand_every), hand_threshold
        self.max_stale, self.probe_interval, self.status_interval = max_stale, probe_interval, status_interval
        self.wake_timeout, self.clock = wake_timeout, clock
        self.controller = controller
        self._control_state: tuple[str, tuple[str, ...]] = ("free", ())
        self._gripper_sent: int | None = None  # the gripper value last sent to the hand (0 open, 1 closed)
        self.info: dict[int, dict[str, int]] = {}     # puck -> {"vers", "cts", "ipnm"}
        self.hand: tuple[int, ...] = ()
        self.counts: dict[int, int] = {}
        self.last_seen: dict[int, int] = {}         # puck -> cycle of its last position reply
        self.counters: Counter[str] = Counter()
        self.latencies: deque[float] = deque(maxlen=latency_window)
        self.cycle = 0
        self.published = 0
        self._pending: dict[tuple[int, int], int] = {}
        self._this_cycle: set[int] = set()  # arm pucks that answered this cycle's request
        self._heard: set[int] = set()       # arm pucks that sent a position frame since the last request
        self._owed: set[int] = set()        # arm pucks whose next frame answers the previous request
        self._draining = self._asked = False
        self._missing: tuple[int, ...] = ()
        self._t0 = clock()
        self._last_status = -np.inf
        self._last_probe = -np.inf
        self._log = RateLimitedLog(log)
        self._pucks = model.pucks
        self._wanted = set(self._pucks)
        self._known = self._wanted | set(self.hand_candidates)
        self._cts = np.ones(model.dof)

    # -- frames in --------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        """Account for one received frame: store positions and property replies, count the rest."""
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            self._log.warning("error_frame", "CAN error frame received")
            return
        try:
            sender, to = codec.decode_bus_id(msg.arbitration_id)
        except codec.CodecError as exc:
            self.counters["malformed"] += 1
            self._log.warning("malformed", "unparseable frame: %s", exc)
            return
        if sender == codec.HOST_ID or to not in (codec.GROUP_POSITION, codec.GROUP_PROPERTY, codec.HOST_ID):
            return  # requests on the bus (ours or another host's), not replies to us
        if sender not in self._known:
            if sender in (codec.FT_SENSOR, codec.SAFETY_MODULE):
                self.counters["other_nodes"] += 1  # real nodes on a WAM bus that this adapter does not use
                return
            self.counters["unknown_puck"] += 1
            self._log.warning("unknown_puck", "frame from unknown puck %d (id 0x%03x)", sender, msg.arbitration_id)
            return
        try:
            if to == codec.GROUP_POSITION:
                self.counts[sender], _ = codec.decode_position(msg.data)  # a late reading is still the newest
                self.last_seen[sender] = self.cycle
                if not (sender in self._wanted and self._late(sender)):
                    self._this_cycle.add(sender)
            else:
                prop, value = codec.decode_property(msg.data)
                self._pending[(sender, prop)] = value
        except codec.CodecError as exc:
            self.counters["malformed"] += 1
            self._log.warning("malformed", "malformed frame from puck %d: %s", sender, exc)

    def _late(self, puck: int) -> bool:
        """Whether this position frame of an arm ``puck`` answers an earlier request than the last one sent."""
        self._heard.add(puck)
        if not (self._draining or puck in self._owed):
            return False
        self._owed.discard(puck)
        self.counters["late_replies"] += 1
        return True

    def _recv(self, timeout: float) -> bool:
        try:
            msg = self.bus.recv(max(timeout, 0.0))
        except can.CanError as exc:
            self.counters["bus_errors"] += 1
            self._log.warning("bus_error", "CAN receive failed: %s", exc)
            time.sleep(min(max(timeout, 0.0), 0.01))
            return False
        if msg is not None:
            self.handle(msg)
        return msg is not None

    def _send(self, to: int, data: bytes) -> bool:
        try:
            self.bus.send(can.Message(arbitration_id=codec.encode_bus_id(codec.HOST_ID, to), data=data,
                                      is_extended_id=False))
            return True
        except can.CanError as exc:
            self.counters["bus_errors"] += 1
            self._log.warning("bus_error", "CAN send failed: %s", exc)
            return False

    # -- properties -------------------------------------------------------------
    def get_property(self, puck: int, prop: int, timeout: float = 0.05, retries: int = 2) -> int | None:
        """``GET prop`` from ``puck``; ``None`` when no reply came within ``timeout`` on any try."""
        for _ in range(retries + 1):
            self._pending.pop((puck, prop), None)
            self._send(puck, codec.encode_get(prop))
            deadline = self.clock() + timeout
            while (puck, prop) not in self._pending and self.clock() < deadline:
                self._recv(deadline - self.clock())
            if (puck, prop) in self._pending:
                return self._pending.pop((puck, prop))
        return None

    def set_property(self, puck: int, prop: int, value: int) -> None:
        self._send(puck, codec.encode_set(prop, value))

    def identify(self, pucks: Iterable[int] | None = None, timeout: float = 0.05, *,
                 quiet: bool = False) -> dict[int, dict[str, int]]:
        """Wake ``pucks`` (default: the WAM's and the hand candidates) and read VERS, CTS and IPNM.

        Pucks that do not answer are left out of :attr:`info` (and so count as missing);
        ``quiet`` logs them at debug level only (the periodic probe of missing pucks).
        """
        say = log.debug if quiet else log.warning
        pucks = list(self.model.pucks + self.hand_candidates if pucks is None else pucks)
        stat_id = codec.property_id("STAT", None)
        stats = {p: self.get_property(p, stat_id, timeout) for p in pucks}
        asleep = [p for p, s in stats.items() if s == codec.STATUS_RESET]
        for p in asleep:
            self.set_property(p, stat_id, codec.STATUS_READY)
        deadline = self.clock() + self.wake_timeout
        while asleep and self.clock() < deadline:
            asleep = [p for p in asleep if self.get_property(p, stat_id, timeout, retries=0) != codec.STATUS_READY]
        for p, s in stats.items():
            if s is None or p in asleep:
                say("puck %d: %s", p, "no reply" if s is None else "did not wake")
                continue
            vers = self.get_property(p, codec.property_id("VERS", None), timeout)
            if vers is None or vers < codec.MIN_FIRMWARE:
                log.warning("puck %d: firmware %s is not supported (need >= %d)", p, vers, codec.MIN_FIRMWARE)
                continue
            cts = self.get_property(p, codec.property_id("CTS", vers), timeout)
            ipnm = self.get_property(p, codec.property_id("IPNM", vers), timeout)
            if cts is None or cts <= 0:
                log.warning("puck %d: no usable CTS (%s)", p, cts)
                continue
            self.info[p] = {"vers": vers, "cts": cts, "ipnm": ipnm or 0}
            self.counts.pop(p, None)   # a reading from before it went missing is not its position now
            self.last_seen.setdefault(p, self.cycle)  # give a newly found puck max_stale cycles to start answering
        self.hand = tuple(p for p in self.hand_candidates if p in self.info)   # hand pucks found so far
        self._cts = np.array([self.info.get(p, {"cts": 1})["cts"] for p in self._pucks], dtype=float)
        (log.debug if quiet else log.info)("identified pucks %s (hand %s)", sorted(self.info), self.hand or "none")
        self._publish_status(force=True)
        return self.info

    # -- the cycle ---------------------------------------------------------------
    def step(self) -> bool:
        """One poll cycle; returns whether a state was published."""
        self.cycle += 1
        self._drain()
        # a puck silent since the last request still owes its reply to it: that reply comes first
        self._owed = self._wanted - self._heard if self._asked else set()
        self._this_cycle, self._heard = set(), set()
        t_poll = self.clock()
        p_id = codec.MOTOR_PROPERTIES_V68["P"]
        self._asked = self._send(codec.GROUP_WAM, codec.encode_get(p_id))
        if self.hand and (self.cycle % self.hand_every == 0 or not all(p in self.counts for p in self.hand)):
            self._send(codec.GROUP_HAND, codec.encode_get(p_id))
        deadline = t_poll + self.reply_timeout
        while not self._wanted <= self._this_cycle:
            remaining = deadline - self.clock()
            if remaining <= 0:
                break
            self._recv(remaining)
        published = self._publish(t_poll)
        self._publish_status()
        return published

    def _drain(self, limit: int = 256) -> None:
        # frames that came in between cycles answer the last request (or an older one), never the next
        self._draining = True
        try:
            while limit and self._recv(0.0):
                limit -= 1
        finally:
            self._draining = False

    def _publish(self, t_poll: float) -> bool:
        stale = [p for p in self._pucks
                 if p not in self.info or self.cycle - self.last_seen.get(p, -10**9) > self.max_stale]
        if tuple(stale) != self._missing:
            if stale:
                log.warning("pucks %s missing", stale)
            else:
                log.info("all pucks answering again")
            self._missing = tuple(stale)
            self._publish_status(force=True)
        if stale:
            self.counters["cycles_missing_pucks"] += 1
            self._control(None, t_poll)
            return False
        if any(p not in self.counts for p in self._pucks):
            self._control(None, t_poll)
            return False  # identified but no reading yet: nothing to publish, not missing either
        counts = np.array([self.counts[p] for p in self._pucks], dtype=float)
        q = self.model.joint_from_counts(counts, self._cts)
        if not self.model.chain.within_limits(q, OUT_OF_RANGE_MARGIN).all():
            self.counters["out_of_range"] += 1
            self._log.warning("out_of_range", "joint angles out of range: %s", np.round(q, 3).tolist())
            self._control(None, t_poll)
            return False
        self._control(q, t_poll)
        if not self._wanted <= self._this_cycle:
            self.counters["incomplete_cycles"] += 1  # some readings are from an earlier instant: no consistent state
            return False
        P, Q = self.model.chain.pose(q)
        D = {}
        if self.hand:
            # present from the first sample (0 until the hand answers): every sample has the same channels
            fingers = [self.counts[p] for p in self.hand if p in self.counts]
            D[GRIPPER] = int(bool(fingers) and np.mean(fingers) > self.hand_threshold * HAND_CLOSED_COUNTS)
        self.sink.state(t_poll - self._t0, np.vstack([P[None], self._obj_P]), np.vstack([Q[None], self._obj_Q]),
                        self._names, {}, D)
        self.published += 1
        self.latencies.append(self.clock() - t_poll)
        return True

    # -- control -----------------------------------------------------------------
    def command(self, msg: "CommandMessage") -> None:
        """A setpoint for the controller (any thread); without a controller it is counted and dropped.

        Once the controller accepts it, its ``gripper`` (0 open, 1 closed) goes to the hand pucks as ``SET M``.
        """
        if self.controller is None:
            self.counters["commands_without_control"] += 1
            return
        self.controller.command(msg)

    def _send_gripper(self) -> None:
        wanted = self.controller.gripper
        if wanted is None or wanted == self._gripper_sent or not self.hand:
            return
        counts = HAND_CLOSED_COUNTS if wanted else 0
        self._send(codec.GROUP_HAND, codec.encode_set(codec.MOTOR_PROPERTIES_V68["M"], counts))
        self._gripper_sent = wanted

    def _control(self, q: np.ndarray | None, t_poll: float) -> None:
        if self.controller is None:
            return
        if q is None:
            self.counters["control_blind"] += 1
            tau = np.zeros(self.model.dof)
        else:
            tau = self.controller.update(q, t_poll)
        self.send_torques(tau)
        self._send_gripper()
        state = (self.controller.mode, tuple(self.controller.faults))
        if state != self._control_state:
            self._control_state = state
            self._publish_status(force=True)

    def send_torques(self, tau: np.ndarray) -> None:
        """Joint torques (dof,) N·m as packed puck torques (``IPNM`` per puck; saturation counted)."""
        ipnm = np.array([self.info.get(p, {}).get("ipnm", 0) for p in self._pucks], dtype=float)
        puck = self.model.motor_torque_from_joint(tau) * ipnm
        if np.any(np.abs(puck) > codec.MAX_PUCK_TORQUE):
            self.counters["puck_torque_saturated"] += 1
        prop = codec.MOTOR_PROPERTIES_V68["T"]
        self._send(codec.GROUP_LOWER_WAM, codec.encode_torques(puck[:4].tolist(), prop))
        if self.model.dof > 4:
            self._send(codec.GROUP_UPPER_WAM, codec.encode_torques(puck[4:].tolist(), prop))

    # -- status ------------------------------------------------------------------
    def status_detail(self) -> dict[str, Any]:
        lat = np.array(self.latencies) if self.latencies else np.zeros(1)
        detail = {
            "model": self.model.name, "rate_hz": self.rate, "cycles": self.cycle, "published": self.published,
            "missing_pucks": list(self._missing), "pucks": {str(p): v for p, v in sorted(self.info.items())},
            "hand": list(self.hand), "counters": dict(self.counters),
            "latency_p99_s": float(np.percentile(lat, 99)),
        }
        if self.controller is not None:
            detail["control"] = self.controller.status_detail(self.clock())
        return detail

    def _publish_status(self, force: bool = False) -> None:
        now = self.clock()
        if not force and now - self._last_status < self.status_interval:
            return
        self._last_status = now
        ok = not self._missing and bool(self.info) and not (self.controller and self.controller.faults)
        self.sink.status(ok, self.status_detail())

    def _probe_missing(self) -> None:
        now = self.clock()
        if not self._missing or now - self._last_probe < self.probe_interval:
            return
        self._last_probe = now
        # the hand is identified again with the arm: found where the arm (re)starts, read afresh after an outage
        self.identify(self._missing + self.hand_candidates, timeout=0.005, quiet=True)

    # -- the loop ----------------------------------------------------------------
    def run(self, stop: threading.Event | None = None, duration: float | None = None) -> None:
        """Poll at :attr:`rate` until ``stop`` is set or ``duration`` seconds pass.

        Cycles are scheduled on a fixed grid; when the loop falls behind, the
        cycles it missed are counted (``counters["overruns"]``) so that
        ``published / cycles`` is the true published fraction.
        """
        stop = stop or threading.Event()
        start = self.clock()
        k = 0
        while not stop.is_set() and (duration is None or self.clock() - start < duration):
            self.step()
            self._probe_missing()
            k += 1
            next_t = start + k * self.period
            late = self.clock() - next_t
            if late > self.period:
                skipped = int(late // self.period)
                self.counters["overruns"] += skipped
                self.cycle += skipped
                k += skipped
                next_t = start + k * self.period
            _sleep_until(next_t, self.clock)
        self._publish_status(force=True)


def scene_rows(objects: dict[str, tuple[Any, Any]]) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Point names (effector first), positions (n, 3) m and unit quaternions (n, 4) of the scene ``objects``."""
    names, P, Q = ["effector"], [], []
    for name, (p, q) in objects.items():
        p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError(f"objects.{name}: expected a finite position (3,) and quaternion (4,), got {p}, {q}")
        if name == "effector" or name in names:
            raise ValueError(f"objects.{name}: the name is taken")
        names.append(name)
        P.append(p)
        Q.append(unit_quaternions(q, f"objects.{name}.q"))
    return tuple(names), np.array(P).reshape(-1, 3), np.array(Q).reshape(-1, 4)


def _sleep_until(t: float, clock: Callable[[], float]) -> None:
    # time.sleep overshoots: sleep short of the target and spin the rest
    remaining = t - clock()
    if remaining > 3e-4:
        time.sleep(remaining - 2e-4)
    while clock() < t:
        pass


def main(interface: str, channel: str, *, port: int, options: Any = None, robot: str = "wam1", dof: int = 7,
         rate: float = 500.0, duration: float | None = None, identify_timeout: float = 0.05,
         stop: threading.Event | None = None, control: bool = False, watchdog: float = 0.1,
         objects: dict[str, tuple[Any, Any]] | None = None) -> int:
    """The adapter process: open the bus and a Zenoh session, identify the pucks, poll until Ctrl-C.

    ``control``: also run the impedance controller on ``pft/robots/{robot}/command`` setpoints
    (``watchdog`` s without one: hold). ``objects``: the scene, published in every state sample.
    """
    from drivers.bus import open_bus
    from drivers.publisher import ZenohSink, subscribe_commands
    from services.session import open_session
    from .kinematics import model as wam_model

    arm = wam_model(dof)
    controller = None
    if control:
        if dof != 7:
            raise SystemExit("--control: the controller's model is the 7-DOF WAM")
        from .control import WamController
        controller = WamController(rate=rate, watchdog=watchdog)
    with open_bus(interface, channel, port=port) as bus, open_session(options) as session:
        sink = ZenohSink(session, robot, "wam")
        adapter = WamAdapter(bus, arm, sink, rate=rate, controller=controller, objects=objects)
        commands = subscribe_commands(session, robot, adapter.command) if controller else None
        adapter.identify(timeout=identify_timeout)
        log.info("polling %s at %.0f Hz on %s %s as robot %r%s", arm.name, rate, interface, channel, robot,
                 " with impedance control" if controller else "")
        try:
            adapter.run(stop, duration)
        except KeyboardInterrupt:
            pass
        finally:
            if controller is not None:
                adapter.send_torques(np.zeros(arm.dof))  # leave the pucks without a held torque
        detail = adapter.status_detail()
        log.info("published %d of %d cycles; p99 latency %.3g ms", detail["published"], detail["cycles"],
                 1e3 * detail["latency_p99_s"])
        if commands is not None:
            commands.undeclare()
        sink.close()
    return 0
