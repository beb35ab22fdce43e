"""A WAM on a CAN bus: pucks 1–dof and hand pucks answering GET/SET and position polls.

The simulator sits on any python-can bus (the same interface the adapter
uses on a real robot). Its arm is either *scripted*, playing a
:class:`~drivers.motion.JointMotion`, or *physical*: a
:class:`~drivers.wam.physics.WamPhysics` that integrates the packed torques
the host sends (puck torque / IPNM = motor torque, ``j2mpᵀ`` → joint
torques, held until the next frame) in steps of 1 ms kept level with the
clock, under gravity: with no torque the arm sags. In physics mode a motion,
if given, is the operator's (played through the spring of
:mod:`drivers.wam.physics`); with ``let_go`` the operator lets go of the arm
that many seconds in (the arm is then the host's to move). Either way the counts a puck reports are
``floor(j2mp @ q · CTS / 2π)`` plus the offset set by ``SET P`` plus optional
Gaussian noise.

Behaviour of each simulated puck, after libbarrett's firmware model:

* it starts in STAT 0 (reset / monitor) unless ``awake``; in reset it answers
  only VERS, ROLE, SN, ID, ERROR and STAT; ``SET STAT 2`` wakes it after
  ``wake_time`` seconds, during which it is silent;
* ``GET P`` to the puck, the WAM group (0x404), the hand group (0x405, hand
  pucks) or the whole bus (0x400) is answered on ``(puck << 5) | 0x403``
  with the position when the request arrived (its receive timestamp, so a
  late-scheduled simulator does not report a later position than a puck would);
* other GETs are answered on ``(puck << 5) | 0x406``; SETs are applied;
* packed torques to 0x401 / 0x402 are decoded and stored (and, in physics
  mode, applied to the arm);
* in physics mode, ``SET M`` (move target, counts) to the hand pucks closes
  the hand to the mean target over ``HAND_CLOSED_COUNTS`` (the fingers are
  not modelled: the closure decides the grasp, see :mod:`drivers.wam.physics`).

Faults: ``drop_rate`` (probability a reply is never sent), ``error_rate``
(probability an error frame is sent after a request), ``noise_counts``
(standard deviation of count noise), and :meth:`WamSimulator.drop_puck` /
:meth:`restore_puck` to take a puck off the bus and back. Frames the
simulator cannot parse are counted in ``counters`` and logged; they never
stop it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterable

import can
import numpy as np

from . import codec
from .kinematics import CTS_MAGNETIC, WamModel
from drivers.motion import JointMotion

if TYPE_CHECKING:
    from .physics import WamPhysics

log = logging.getLogger(__name__)

FIRMWARE_VERSION = 200
ROLE_TATER = 0          # a WAM motor puck
ROLE_BHAND = 5          # a BarrettHand puck
HAND_CLOSED_COUNTS = 140_000  # finger counts when fully closed (BarrettHand fingers span about 0..195000)
IPNM = 2700
_READY_ONLY = {"P", "T", "M", "MODE", "CTS", "PIDX", "IPNM"}


@dataclass
class SimPuck:
    """One puck's registers."""

    id: int
    role: int
    cts: int
    vers: int = FIRMWARE_VERSION
    stat: int = codec.STATUS_RESET
    offset: int = 0
    mode: int = 0
    torque: int = 0
    target: int = 0
    present: bool = True
    ready_at: float = 0.0


# property number -> name, for the firmware the simulated pucks report (VERS 200)
PROPERTY_NAMES = {v: k for k, v in (codec.COMMON_PROPERTIES | codec.MOTOR_PROPERTIES_V68).items()}


class WamSimulator:
    """Pucks of one WAM (and optionally a hand) behind a python-can bus.

    Parameters
    ----------
    bus : can.BusABC
    model : WamModel
    motion : JointMotion or None
        Scripted mode: joint angles (model.dof,) and hand closure over time.
        Physics mode: the operator's motion (optional).
    physics : WamPhysics, optional
        The simulated arm (physics mode); ``None``: scripted mode.
    cts : int
        Encoder counts per motor revolution (4096 magnetic, 40960 optical).
    hand_pucks : iterable of int
        Hand puck ids (11–14); empty for no hand.
    awake : bool
        Start in STAT 2 instead of waiting for the host to wake the pucks.
    clock : callable
        Seconds, monotonic; time 0 of the motion is the first reading.
    let_go : float, optional
        Physics mode: seconds of simulated time after which the operator lets go.
    """

    def __init__(self, bus: can.BusABC, model: WamModel, motion: JointMotion | None, *, cts: int = CTS_MAGNETIC,
                 hand_pucks: Iterable[int] = (11, 12, 13), awake: bool = False, wake_time: float = 0.05,
                 noise_counts: float = 0.0, drop_rate: float = 0.0, error_rate: float = 0.0,
                 rng: np.random.Generator | int | None = None, clock: Callable[[], float] = time.monotonic,
                 physics: "WamPhysics | None" = None, max_lag: float = 0.05, let_go: float | None = None):
        if physics is None and motion is None:
            raise ValueError("motion: the scripted simulator needs a joint motion (or pass physics)")
        if physics is not None and model.dof != 7:
            raise ValueError(f"physics: the MuJoCo model is the 7-DOF WAM, got {model.name}")
        if motion is not None and motion.q.shape[1] != model.dof:
            raise ValueError(f"motion: expected {model.dof} joints for {model.name}, got {motion.q.shape[1]}")
        for name, p in (("drop_rate", drop_rate), ("error_rate", error_rate)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name}: expected a probability in [0, 1], got {p}")
        self.bus, self.model, self.motion, self.physics = bus, model, motion, physics
        self.max_lag, self.let_go = max_lag, let_go
        if physics is not None and motion is not None:
            physics.set_operator(motion)
        self.wake_time, self.noise_counts = wake_time, noise_counts
        self.drop_rate, self.error_rate = drop_rate, error_rate
        self.rng = np.random.default_rng(rng)
        self.clock = clock
        self.t0 = clock()
        stat = codec.STATUS_READY if awake else codec.STATUS_RESET
        self.pucks = {i: SimPuck(i, ROLE_TATER, cts, stat=stat) for i in model.pucks}
        self.hand = tuple(hand_pucks)
        for i in self.hand:
            self.pucks[i] = SimPuck(i, ROLE_BHAND, cts, stat=stat)
        self.counters: Counter[str] = Counter()  # received, replies, dropped, error_frames, malformed, torque_frames
        self._lock = threading.Lock()

    # -- faults ----------------------------------------------------------------
    def drop_puck(self, puck: int) -> None:
        """Take ``puck`` off the bus: it answers nothing until restored."""
        with self._lock:
            self.pucks[puck].present = False

    def restore_puck(self, puck: int, *, reset: bool = False) -> None:
        """Put ``puck`` back; ``reset`` models a power cycle (STAT 0, needs waking again)."""
        with self._lock:
            p = self.pucks[puck]
            p.present = True
            if reset:
                p.stat = codec.STATUS_RESET

    # -- the device --------------------------------------------------------------
    def advance(self, now: float | None = None) -> None:
        """Physics mode: step the arm to ``now`` (clock seconds); a lag over ``max_lag`` s is dropped and counted."""
        if self.physics is None:
            return
        now = self.clock() if now is None else now
        target = now - self.t0
        if target - self.physics.t > self.max_lag:
            self.counters["lag_dropped_ms"] += int(1e3 * (target - self.physics.t - self.max_lag))
            self.t0 += target - self.physics.t - self.max_lag
            target = now - self.t0
        if self.let_go is not None and target >= self.let_go and self.physics.operator is not None:
            self.physics.step_to(self.let_go)
            self.physics.set_operator(None)
            log.info("simulator: the operator lets go at %.2f s", self.let_go)
        self.physics.step_to(target)

    def _joints(self, now: float) -> tuple[np.ndarray, float]:
        if self.physics is None:
            return self.motion.at(now - self.t0)
        self.advance(now)
        return self.physics.q(), self.physics.hand

    def counts(self, now: float | None = None) -> dict[int, int]:
        """Counts every puck would report at ``now`` (clock seconds), before noise."""
        now = self.clock() if now is None else now
        q, hand = self._joints(now)
        cts = np.array([self.pucks[i].cts for i in self.model.pucks])
        arm = self.model.counts_from_joint(q, cts)
        out = {i: int(c) + self.pucks[i].offset for i, c in zip(self.model.pucks, arm)}
        out.update({i: int(hand * HAND_CLOSED_COUNTS) + self.pucks[i].offset for i in self.hand})
        return out

    def handle(self, msg: can.Message, now: float | None = None) -> list[can.Message]:
        """The frames the pucks send in reply to ``msg`` (already thinned by the drop rate)."""
        now = self.clock() if now is None else now
        if msg.is_error_frame or msg.is_remote_frame:
            return []
        try:
            sender, to = codec.decode_bus_id(msg.arbitration_id)
        except codec.CodecError:
            return []
        if sender != codec.HOST_ID:
            return []  # only the host talks to pucks; other pucks' replies are not requests
        targets = self._targets(to)
        if not targets:
            return []
        self.counters["received"] += 1
        data = bytes(msg.data)
        if to in (codec.GROUP_LOWER_WAM, codec.GROUP_UPPER_WAM):
            return self._torques(to, data)
        request = self._decode(codec.decode_request, data, to, "request")
        if request is None:
            return []
        prop, value = request
        with self._lock:
            replies = self._answer(targets, prop, value, now)
        if self.error_rate and self.rng.random() < self.error_rate:
            self.counters["error_frames"] += 1
            replies.append(can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False, data=bytes(8)))
        if self.drop_rate:
            keep = self.rng.random(len(replies)) >= self.drop_rate
            self.counters["dropped"] += int(len(replies) - keep.sum())
            replies = [r for r, k in zip(replies, keep) if k]
        self.counters["replies"] += len(replies)
        return replies

    def _targets(self, to: int) -> list[int]:
        if to == codec.GROUP_WHOLE_BUS:
            return list(self.pucks)
        if to == codec.GROUP_WAM:
            return list(self.model.pucks)
        if to == codec.GROUP_HAND:
            return list(self.hand)
        if to == codec.GROUP_LOWER_WAM:
            return [i for i in self.model.pucks if i <= 4]
        if to == codec.GROUP_UPPER_WAM:
            return [i for i in self.model.pucks if i > 4]
        return [to] if to in self.pucks else []

    def _answer(self, targets: list[int], prop: int, value: int | None, now: float) -> list[can.Message]:
        counts = None
        out = []
        for i in targets:
            p = self.pucks[i]
            if p.stat == codec.STATUS_READY and now < p.ready_at:
                continue  # still waking up: transceiver off the bus
            if not p.present:
                continue
            name = PROPERTY_NAMES.get(prop)
            if name is None or (name in _READY_ONLY and p.stat != codec.STATUS_READY):
                continue  # firmware ignores properties it does not have in this state
            if value is not None:
                self._set(p, name, value, now)
                continue
            if name == "P":
                if counts is None:
                    counts = self.counts(now)
                c = counts[i]
                if self.noise_counts:
                    c += int(round(self.rng.normal(0.0, self.noise_counts)))
                c = min(max(c, codec.POSITION_MIN), codec.POSITION_MAX)
                out.append(_frame(codec.encode_bus_id(i, codec.GROUP_POSITION), codec.encode_position(c)))
            else:
                out.append(_frame(codec.encode_bus_id(i, codec.GROUP_PROPERTY),
                                  codec.encode_set(prop, self._get(p, name))))
        return out

    def _get(self, p: SimPuck, name: str) -> int:
        return {"VERS": p.vers, "ROLE": p.role, "SN": 1000 + p.id, "ID": p.id, "ERROR": 0, "STAT": p.stat,
                "MODE": p.mode, "T": p.torque, "M": p.target, "CTS": p.cts, "PIDX": (p.id - 1) % 4 + 1, "IPNM": IPNM}.get(name, 0)

    def _set(self, p: SimPuck, name: str, value: int, now: float) -> None:
        if name == "STAT" and value == codec.STATUS_READY and p.stat != codec.STATUS_READY:
            p.stat, p.ready_at = codec.STATUS_READY, now + self.wake_time
        elif name == "STAT" and value == codec.STATUS_RESET:
            p.stat = codec.STATUS_RESET
        elif name == "P":
            # definePosition: the current reading becomes ``value``
            p.offset = 0
            p.offset = value - self.counts(now)[p.id]
        elif name == "MODE":
            p.mode = value
        elif name == "T":
            p.torque = value
        elif name == "M" and p.role == ROLE_BHAND:
            p.target = value
            if self.physics is not None:
                self.advance(now)
                self.physics.set_hand(np.mean([self.pucks[i].target for i in self.hand]) / HAND_CLOSED_COUNTS)

    def _decode(self, decode: Callable[[bytes], Any], data: bytes, to: int, what: str) -> Any:
        """``decode(data)``, or None after counting and logging a malformed frame (the firmware ignores it)."""
        try:
            return decode(data)
        except codec.CodecError as exc:
            self.counters["malformed"] += 1
            log.warning("simulator: malformed %s to 0x%03x: %s", what, to, exc)
            return None

    def _torques(self, to: int, data: bytes) -> list[can.Message]:
        decoded = self._decode(codec.decode_torques, data, to, "torque frame")
        if decoded is None:
            return []
        torques = decoded[1]
        self.counters["torque_frames"] += 1
        first = 1 if to == codec.GROUP_LOWER_WAM else 5
        with self._lock:
            for k, tq in enumerate(torques):
                if first + k in self.pucks:
                    self.pucks[first + k].torque = tq
            if self.physics is not None:
                self.advance()  # the old torque acted until now
                motor = np.array([self.pucks[i].torque for i in self.model.pucks], dtype=float) / IPNM
                self.physics.set_torque(self.model.joint_torque_from_motor(motor))
        return []

    # -- the loop ----------------------------------------------------------------
    def serve(self, stop: threading.Event, *, poll: float = 0.05) -> None:
        """Answer frames until ``stop`` is set; bus errors are logged and the loop goes on.

        In physics mode the arm is stepped between frames, at least every 2 ms.
        """
        if self.physics is not None:
            poll = min(poll, 0.002)
        while not stop.is_set():
            if self.physics is not None:
                with self._lock:
                    self.advance()
            try:
                msg = self.bus.recv(poll)
            except can.CanError as exc:
                log.warning("simulator: receive failed: %s", exc)
                continue
            if msg is None:
                continue
            for reply in self.handle(msg, self._arrival(msg)):
                try:
                    self.bus.send(reply)
                except can.CanError as exc:
                    log.warning("simulator: send failed: %s", exc)

    def _arrival(self, msg: can.Message) -> float:
        """When ``msg`` reached the bus (clock seconds), from its receive timestamp; now if that is unusable."""
        # a puck latches its position when the request arrives, not when this process gets round to it
        now = self.clock()
        age = time.time() - msg.timestamp
        return now - age if 0.0 <= age < self.max_lag else now


def _frame(arbitration_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def main(interface: str, channel: str, *, port: int, dof: int = 7, motion: JointMotion | None = None,
         duration: float | None = None, faults: Iterable[tuple[int, float, float]] = (), physics: bool = False,
         objects: dict[str, tuple[float, float]] | None = None, **options) -> int:
    """Run the simulator until Ctrl-C or ``duration`` seconds; ``faults`` are ``(puck, start_s, end_s)`` drop-outs.

    ``physics``: the arm is the MuJoCo model and ``motion`` (optional) the operator's; otherwise the
    arm plays ``motion`` (default: the built-in demo). ``objects``: the table objects' (x, y), m
    (physics; default :data:`drivers.wam.model.DEFAULT_OBJECTS`).
    """
    from drivers.bus import open_bus
    from .kinematics import demo_motion, model as wam_model

    arm = wam_model(dof)
    if physics:
        from .physics import WamPhysics
        options["physics"] = WamPhysics(objects or None)
    else:
        motion = motion or demo_motion(arm)
    stop = threading.Event()
    with open_bus(interface, channel, port=port) as bus:
        sim = WamSimulator(bus, arm, motion, **options)
        thread = threading.Thread(target=sim.serve, args=(stop,), daemon=True)
        thread.start()
        log.info("WAM simulator (%s, %d pucks, hand %s, %s) on %s %s", arm.name, arm.dof, sim.hand,
                 "physics" if physics else "scripted", interface, channel)
        _run_faults(sim, list(faults), duration, stop)
        stop.set()
        thread.join(1.0)
        log.info("simulator counters: %s", dict(sim.counters))
    return 0


def _run_faults(sim: WamSimulator, faults: list[tuple[int, float, float]], duration: float | None,
                stop: threading.Event) -> None:
    start = time.monotonic()
    dropped: set[int] = set()
    try:
        while duration is None or time.monotonic() - start < duration:
            now = time.monotonic() - start
            for puck, a, b in faults:
                if a <= now < b and puck not in dropped:
                    log.warning("simulator: puck %d off the bus", puck)
                    sim.drop_puck(puck)
                    dropped.add(puck)
                elif now >= b and puck in dropped:
                    log.warning("simulator: puck %d back on the bus", puck)
                    sim.restore_puck(puck)
                    dropped.discard(puck)
            time.sleep(0.01)
    except KeyboardInterrupt:
        pass
