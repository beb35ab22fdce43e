"""A simulated ATHLETE limb: HEARTBEAT at 1 Hz and its joint angles at a fixed rate over MAVLink 2.

Scripted mode plays a :class:`~drivers.motion.JointMotion` (default: the
demo swing of ``limb.json``), its ``hand`` as the gripper's closure when the
limb has one, and can also stream ATT_POS_MOCAP poses of fixed objects, one
component id per object (``MOCAP_COMPONENT + i``), as a motion-capture
system would. ``silent`` windows ``(start_s, end_s)`` send nothing at all:
a link loss the bridge must report and recover from.

Physics mode (``physics=`` a :class:`~drivers.athlete.physics.LimbPhysics`)
runs the MuJoCo limb in step with the clock: it applies the joint targets
and gripper closure of every SET_ACTUATOR_CONTROL_TARGET addressed to it,
streams the simulated joints and closure, and the box and platform poses as
mocap (components ``MOCAP_COMPONENT`` and ``+ 1``) at the joint rate.
Frames that fail signing (unsigned or wrongly signed) arrive as
``BAD_DATA`` and are counted in :attr:`LimbSimulator.received`, never applied.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Sequence

from drivers.motion import JointMotion

from . import mavlink as mav

if TYPE_CHECKING:
    from .physics import LimbPhysics

log = logging.getLogger(__name__)

MOCAP_RATE = 10.0


class LimbSimulator:
    """Sends the limb's MAVLink stream on ``conn``.

    Parameters
    ----------
    conn : pymavlink connection
    motion : JointMotion or None
        Six joint angles over time (scripted mode).
    physics : LimbPhysics or None
        The MuJoCo limb driven by received joint targets (physics mode; give ``motion=None``).
    limb : int
        ``array_id`` of the joint arrays.
    rate : float
        Joint messages per second.
    objects : mapping of name to (x, y, z)
        Fixed object positions streamed as ATT_POS_MOCAP, metres.
    gripper : bool
        Send the motion's hand closure as the gripper's (``data[6]``); else 0.
    """

    def __init__(self, conn: Any, motion: JointMotion | None, *, limb: int = 1, rate: float = 100.0,
                 objects: Mapping[str, Sequence[float]] | None = None, silent: Iterable[tuple[float, float]] = (),
                 gripper: bool = False, physics: "LimbPhysics | None" = None,
                 clock: Callable[[], float] = time.monotonic):
        if rate <= 0:
            raise ValueError(f"rate: expected a positive message rate in Hz, got {rate}")
        if (motion is None) == (physics is None):
            raise ValueError("motion, physics: give exactly one (scripted or physics mode)")
        self.conn, self.motion, self.physics, self.limb, self.rate = conn, motion, physics, limb, rate
        self.objects, self.gripper = dict(objects or {}), gripper or physics is not None
        self.received: Counter[str] = Counter()
        self.silent = list(silent)
        self.clock = clock
        self.t0 = clock()
        self._epoch = time.time()
        self.sent = {"heartbeat": 0, "joints": 0, "mocap": 0}
        self._next = {"heartbeat": self.t0, "joints": self.t0, "mocap": self.t0}

    def is_silent(self, now: float) -> bool:
        rel = now - self.t0
        return any(a <= rel < b for a, b in self.silent)

    def step(self, now: float | None = None) -> float:
        """Send whatever is due at ``now``; returns the clock time of the next send."""
        now = self.clock() if now is None else now
        quiet = self.is_silent(now)
        if self.physics is not None:
            self.receive()
            self.physics.step_to(now - self.t0)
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
                if self.physics is not None:   # the objects first: the joints of the same instant complete a sample
                    self._send_mocap(self._physics_poses(), now)
                q, hand = self._joints(now)
                self.conn.mav.send(mav.joints_message(self.conn.mav, self.limb, q, self._stamp(now),
                                                      hand if self.gripper else 0.0))
                self.sent["joints"] += 1
        if self.objects and now >= self._next["mocap"]:
            self._next["mocap"] += 1.0 / MOCAP_RATE
            if not quiet:
                self._send_mocap({n: (p, (1.0, 0.0, 0.0, 0.0)) for n, p in self.objects.items()}, now)
        return min(self._next.values())

    def _stamp(self, now: float) -> int:
        """Sample time, µs since the Unix epoch: wall time in scripted mode, the simulated clock in physics mode."""
        if self.physics is None:
            return int(time.time() * 1e6)
        return int(round((self._epoch + now - self.t0) * 1e6))

    def _joints(self, now: float) -> tuple[Sequence[float], float]:
        if self.physics is None:
            return self.motion.at(now - self.t0)
        return self.physics.joints, self.physics.closure

    def _physics_poses(self) -> dict[str, tuple[Sequence[float], Sequence[float]]]:
        return {"box": self.physics.box_pose(), "platform": self.physics.platform_pose()}

    def _send_mocap(self, poses: Mapping[str, tuple[Sequence[float], Sequence[float]]], now: float) -> None:
        own = self.conn.mav.srcComponent
        try:
            for i, (name, (p, q)) in enumerate(sorted(poses.items())):
                self.conn.mav.srcComponent = mav.MOCAP_COMPONENT + i
                self.conn.mav.send(mav.mocap_message(self.conn.mav, p, q, self._stamp(now)))
                self.sent["mocap"] += 1
        finally:
            self.conn.mav.srcComponent = own

    def receive(self) -> int:
        """Apply every joint-target frame waiting on the connection; returns how many were applied."""
        applied = 0
        msg = self.conn.recv_match(blocking=False)
        while msg is not None:
            applied += self.handle(msg)
            msg = self.conn.recv_match(blocking=False)
        return applied

    def handle(self, msg: Any) -> bool:
        """Account for one received frame; apply it when it is a joint target for this limb."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", "")).lower()
            self.received["rejected_signature" if "signature" in reason else "bad_data"] += 1
            return False
        if kind != "SET_ACTUATOR_CONTROL_TARGET" or self.physics is None:
            self.received["ignored"] += 1
            return False
        if (msg.target_system, msg.target_component) != (self.conn.mav.srcSystem, self.conn.mav.srcComponent):
            self.received["other_target"] += 1
            return False
        chain = self.physics.chain
        try:
            q, closure, _ = mav.decode_targets(msg, chain.lower, chain.upper)
        except mav.MessageError as exc:
            self.received["bad_targets"] += 1
            log.warning("%s", exc)
            return False
        self.physics.command(q, closure)
        self.received["targets"] += 1
        return True

    def run(self, stop: threading.Event | None = None, duration: float | None = None) -> None:
        stop = stop or threading.Event()
        while not stop.is_set() and (duration is None or self.clock() - self.t0 < duration):
            wait = self.step() - self.clock()
            if wait > 0:
                stop.wait(wait)


def main(url: str, *, limb: int = 1, rate: float = 100.0, key: bytes | None = None, joints: str | None = None,
         objects: Mapping[str, Sequence[float]] | None = None, silent: Iterable[tuple[float, float]] = (),
         duration: float | None = None, system: int | None = None, chain_path: str | None = None,
         physics: bool = False, placement_seed: int = 0, stop: threading.Event | None = None) -> int:
    """The simulator process; prints nothing, logs what it sent when it stops.

    ``physics``: the MuJoCo limb driven by received joint targets, the box and platform placed from
    ``placement_seed`` and the tool at the task's start above the box (``joints`` and ``objects`` unused).
    """
    from .kinematics import demo_motion, has_gripper, load_chain

    conn = mav.connect(url, system=system or mav.LIMB_SYSTEM, key=key)
    if physics:
        sim = LimbSimulator(conn, None, limb=limb, rate=rate, silent=silent,
                            physics=_placed_limb(load_chain(chain_path), placement_seed))
    else:
        motion = JointMotion.load(joints, loop=True) if joints else demo_motion(chain_path)
        sim = LimbSimulator(conn, motion, limb=limb, rate=rate, objects=objects, silent=silent,
                            gripper=has_gripper(chain_path))
    log.info("ATHLETE limb %d simulator (%s) -> %s at %.0f Hz (%s)", limb, "physics" if physics else "scripted",
             url, rate, "signed" if key else "unsigned")
    try:
        sim.run(stop, duration)
    except KeyboardInterrupt:
        pass
    finally:
        log.info("sent %s, received %s", sim.sent, dict(sim.received))
        conn.close()
    return 0


def _placed_limb(chain: Any, seed: int) -> "LimbPhysics":
    from pft.datasets.athlete import random_placement

    from .ik import LimbIK
    from .physics import LimbPhysics
    from .rig import start_joints

    physics, placement = LimbPhysics(chain), random_placement(seed)
    physics.reset(start_joints(LimbIK(chain), placement), placement)
    return physics
