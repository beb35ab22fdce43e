"""The bridge's controller: Cartesian setpoints → IK → joint targets over MAVLink at the limb's rate, with safety.

Each :meth:`LimbController.tick` (call it at the limb's rate, ``rate`` Hz)
sends one SET_ACTUATOR_CONTROL_TARGET (:mod:`drivers.athlete.mavlink`):

* ``track``: the latest setpoint's pose (a :class:`~services.schema.command.CommandMessage`:
  ``p``, ``q``, ``gripper``) through :class:`~drivers.athlete.ik.LimbIK`, warm
  started from the last target; the limb is a position-servoed machine, so
  the setpoint's stiffness fields are not used (its servos are stiff), nor its
  feed-forward velocity (the targets follow the setpoints at the limb's rate).
* Joint-velocity limit: the target moves at most ``joint_speed`` rad/s per
  joint toward the IK solution; joint limits: targets stay
  :data:`LIMIT_MARGIN` inside ``[lower, upper]``.
* Watchdog: no fresh setpoint for ``watchdog`` s (100 ms) while tracking →
  ``hold`` (the last target is kept) and a ``watchdog`` fault.
* ``stop`` (the setpoint's mode): hold and refuse further setpoints of that
  execution; a newer ``execution`` number starts again. ``hold``: keep the
  last target. Setpoints of an older execution are ignored (counted).
* Faults, counted and reported by :meth:`status` (the bridge puts them on
  its ``status``): ``watchdog``, ``unreachable`` (IK left more than
  :data:`UNREACHABLE` m or rad), ``joint_limit`` (a target clipped),
  ``stopped``, ``no_joints`` (no joint angles from the limb yet: nothing is sent).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from typing import Any

import numpy as np

from drivers.dh import Chain
from services.schema import PayloadError, decode
from services.schema.command import CommandMessage

from . import mavlink as mav
from .ik import LimbIK

JOINT_SPEED = 0.6        # rad/s per joint
WATCHDOG = 0.1           # s
LIMIT_MARGIN = 0.02      # rad
UNREACHABLE = 0.01       # m (position) and rad (orientation) of IK error that count as a fault
INBOX = 256              # setpoints kept between two control cycles (the oldest go first)


class LimbController:
    """Streams joint targets on ``conn`` to the limb ``target`` = (system, component).

    ``observe`` the measured joints (the bridge calls it for each joint array),
    ``command`` each setpoint, ``tick`` at ``rate`` Hz.
    """

    def __init__(self, conn: Any, chain: Chain, *, target: tuple[int, int] = (mav.LIMB_SYSTEM, 0),
                 rate: float = 100.0, joint_speed: float = JOINT_SPEED, watchdog: float = WATCHDOG,
                 ik: LimbIK | None = None):
        for name, value in (("rate", rate), ("joint_speed", joint_speed), ("watchdog", watchdog)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive number, got {value}")
        self.conn, self.chain, self.target, self.rate = conn, chain, target, float(rate)
        self.joint_speed, self.watchdog = float(joint_speed), float(watchdog)
        self.ik = ik or LimbIK(chain)
        self.mode = "hold"
        self.execution = -1
        self.stopped_execution = -1
        self.setpoint: CommandMessage | None = None
        self.q_measured: np.ndarray | None = None
        self.q_target: np.ndarray | None = None
        self.closure = 0.0
        self.faults: Counter[str] = Counter()
        self.counters: Counter[str] = Counter()
        self._last_command = -np.inf
        self._last_ik_error = (0.0, 0.0)

    def observe(self, q: np.ndarray, closure: float | None, now: float) -> None:
        """The limb's measured joints (n_joints,) rad and gripper closure (or None)."""
        self.q_measured = np.asarray(q, dtype=float)
        if self.q_target is None:
            self.q_target = np.clip(self.q_measured, self.chain.lower + LIMIT_MARGIN, self.chain.upper - LIMIT_MARGIN)
            self.closure = 0.0 if closure is None else float(closure)

    def command(self, msg: CommandMessage, now: float) -> bool:
        """Take one setpoint; returns whether it was accepted."""
        if msg.execution < self.execution or msg.execution <= self.stopped_execution:
            self.counters["stale_execution"] += 1
            return False
        self.execution = msg.execution
        self.counters["setpoints"] += 1
        if msg.mode == "stop":
            self.mode, self.stopped_execution, self.setpoint = "stop", msg.execution, None
            self.faults["stopped"] += 1
            return True
        self.mode, self.setpoint, self._last_command = msg.mode, msg, now
        if msg.gripper is not None:
            self.closure = 1.0 if msg.gripper else 0.0
        return True

    def tick(self, now: float) -> np.ndarray | None:
        """Send this cycle's joint target (n_joints,) rad and return it; None before any joints arrived."""
        if self.q_target is None:
            self.faults["no_joints"] += 1
            return None
        if self.mode == "track" and now - self._last_command > self.watchdog:
            self.mode = "hold"
            self.faults["watchdog"] += 1
        goal = self._goal() if self.mode == "track" else self.q_target
        step = self.joint_speed / self.rate
        q = self.q_target + np.clip(goal - self.q_target, -step, step)
        lo, hi = self.chain.lower + LIMIT_MARGIN, self.chain.upper - LIMIT_MARGIN
        if np.any((q < lo) | (q > hi)):
            self.faults["joint_limit"] += 1
        self.q_target = np.clip(q, lo, hi)
        self.conn.mav.send(mav.targets_message(self.conn.mav, self.target, self.q_target, self.closure,
                                               self.chain.lower, self.chain.upper, int(time.time() * 1e6)))
        self.counters["targets"] += 1
        return self.q_target.copy()

    def _goal(self) -> np.ndarray:
        sp = self.setpoint
        sol = self.ik.solve(np.asarray(sp.p), np.asarray(sp.q), self.q_target)
        self._last_ik_error = (sol.position_error, sol.orientation_error)
        if sol.position_error > UNREACHABLE or sol.orientation_error > UNREACHABLE:
            self.faults["unreachable"] += 1
        return sol.q

    def status(self) -> dict[str, Any]:
        """Mode, execution, faults and counters, for the bridge's ``status`` detail."""
        return {"mode": self.mode, "execution": self.execution, "faults": dict(self.faults),
                "counters": dict(self.counters), "ik_error": list(self._last_ik_error),
                "closure": self.closure}


class CommandInbox:
    """Setpoints arriving on another thread (the ``command`` subscription) for the control loop.

    ``put`` decodes one payload (a :class:`CommandMessage` for ``robot``; others are counted and dropped),
    ``drain`` hands over what arrived since the last call, oldest first.
    """

    def __init__(self, robot: str):
        self.robot = robot
        self.counters: Counter[str] = Counter()
        self._queue: deque[CommandMessage] = deque(maxlen=INBOX)
        self._lock = threading.Lock()

    def put(self, data: bytes) -> bool:
        try:
            msg = decode(data, CommandMessage)
        except PayloadError:
            self.counters["bad_command"] += 1
            return False
        if msg.robot != self.robot:
            self.counters["other_robot"] += 1
            return False
        with self._lock:
            self._queue.append(msg)
        return True

    def drain(self) -> list[CommandMessage]:
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out
