"""A simulated ATHLETE limb: HEARTBEAT at 1 Hz and its joint angles at a fixed rate over MAVLink 2.

It plays a :class:`~drivers.motion.JointMotion` (default: the demo swing of
``limb.json``), its ``hand`` as the gripper's closure when the limb has one,
and can also stream ATT_POS_MOCAP poses of fixed objects, one
component id per object (``MOCAP_COMPONENT + i``), as a motion-capture
system would. ``silent`` windows ``(start_s, end_s)`` send nothing at all:
a link loss the bridge must report and recover from.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

from drivers.motion import JointMotion

from . import mavlink as mav

log = logging.getLogger(__name__)

MOCAP_RATE = 10.0


class LimbSimulator:
    """Sends the limb's MAVLink stream on ``conn``.

    Parameters
    ----------
    conn : pymavlink connection
    motion : JointMotion
        Six joint angles over time.
    limb : int
        ``array_id`` of the joint arrays.
    rate : float
        Joint messages per second.
    objects : mapping of name to (x, y, z)
        Fixed object positions streamed as ATT_POS_MOCAP, metres.
    gripper : bool
        Send the motion's hand closure as the gripper's (``data[6]``); else 0.
    """

    def __init__(self, conn: Any, motion: JointMotion, *, limb: int = 1, rate: float = 100.0,
                 objects: Mapping[str, Sequence[float]] | None = None, silent: Iterable[tuple[float, float]] = (),
                 gripper: bool = False, clock: Callable[[], float] = time.monotonic):
        if rate <= 0:
            raise ValueError(f"rate: expected a positive message rate in Hz, got {rate}")
        self.conn, self.motion, self.limb, self.rate = conn, motion, limb, rate
        self.objects, self.gripper = dict(objects or {}), gripper
        self.silent = list(silent)
        self.clock = clock
        self.t0 = clock()
        self.sent = {"heartbeat": 0, "joints": 0, "mocap": 0}
        self._next = {"heartbeat": self.t0, "joints": self.t0, "mocap": self.t0}

    def is_silent(self, now: float) -> bool:
        rel = now - self.t0
        return any(a <= rel < b for a, b in self.silent)

    def step(self, now: float | None = None) -> float:
        """Send whatever is due at ``now``; returns the clock time of the next send."""
        now = self.clock() if now is None else now
        quiet = self.is_silent(now)
        if now >= self._next["heartbeat"]:
            self._next["heartbeat"] += 1.0
            if not quiet:
                mav.heartbeat(self.conn)
                self.sent["heartbeat"] += 1
        if now >= self._next["joints"]:
            self._next["joints"] += 1.0 / self.rate
            if now - self._next["joints"] > 1.0:   # fell far behind (e.g. suspended): do not burst
                self._next["joints"] = now
            if not quiet:
                q, hand = self.motion.at(now - self.t0)
                self.conn.mav.send(mav.joints_message(self.conn.mav, self.limb, q, int(time.time() * 1e6),
                                                      hand if self.gripper else 0.0))
                self.sent["joints"] += 1
        if self.objects and now >= self._next["mocap"]:
            self._next["mocap"] += 1.0 / MOCAP_RATE
            if not quiet:
                self._send_mocap()
        return min(self._next.values())

    def _send_mocap(self) -> None:
        own = self.conn.mav.srcComponent
        try:
            for i, (name, p) in enumerate(sorted(self.objects.items())):
                self.conn.mav.srcComponent = mav.MOCAP_COMPONENT + i
                self.conn.mav.send(mav.mocap_message(self.conn.mav, p, (1.0, 0.0, 0.0, 0.0), int(time.time() * 1e6)))
                self.sent["mocap"] += 1
        finally:
            self.conn.mav.srcComponent = own

    def run(self, stop: threading.Event | None = None, duration: float | None = None) -> None:
        stop = stop or threading.Event()
        while not stop.is_set() and (duration is None or self.clock() - self.t0 < duration):
            wait = self.step() - self.clock()
            if wait > 0:
                stop.wait(wait)


def main(url: str, *, limb: int = 1, rate: float = 100.0, key: bytes | None = None, joints: str | None = None,
         objects: Mapping[str, Sequence[float]] | None = None, silent: Iterable[tuple[float, float]] = (),
         duration: float | None = None, system: int | None = None, chain_path: str | None = None) -> int:
    """The simulator process; prints nothing, logs what it sent when it stops."""
    from .kinematics import demo_motion, has_gripper

    motion = JointMotion.load(joints, loop=True) if joints else demo_motion(chain_path)
    conn = mav.connect(url, system=system or mav.LIMB_SYSTEM, key=key)
    sim = LimbSimulator(conn, motion, limb=limb, rate=rate, objects=objects, silent=silent,
                        gripper=has_gripper(chain_path))
    log.info("ATHLETE limb %d simulator -> %s at %.0f Hz (%s)", limb, url, rate, "signed" if key else "unsigned")
    try:
        sim.run(duration=duration)
    except KeyboardInterrupt:
        pass
    finally:
        log.info("sent %s", sim.sent)
        conn.close()
    return 0
