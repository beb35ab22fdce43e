"""Driver I/O on Zenoh: ``state`` samples and ``status`` reports of one robot out, ``command`` setpoints in.

:class:`ZenohSink` is the one place drivers touch the transport; adapters
call ``sink.state(...)`` and ``sink.status(...)``, and tests pass a recording
sink instead. State goes out on an *express* publisher (no batching), since
each sample is latency-bound, that waits rather than drops when a link's queue is full
(:data:`services.session.CONGESTION`): the recognizer owes every sample an answer.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np
import zenoh

from pft import State
from pft.sample import Sample
from drivers.sink import RateLimitedLog
from services import keys, schema
from services.session import declare_publisher

if TYPE_CHECKING:
    from services.schema.command import CommandMessage

log = logging.getLogger(__name__)


class ZenohSink:
    """Puts :class:`~services.schema.StateMessage` and :class:`~services.schema.StatusMessage` for ``robot``.

    Parameters
    ----------
    session : zenoh.Session
    robot : str
        Robot name in the keys ``pft/robots/{robot}/state`` and ``.../status``.
    source : str
        Which driver this is (``"wam"``, ``"athlete"``, ``"replay"``), reported in the status.
    """

    def __init__(self, session: zenoh.Session, robot: str, source: str):
        self.robot = keys.check_name(robot, "robot")
        self.source = source
        self._state = declare_publisher(session, keys.state_key(robot), express=True)
        self._status = declare_publisher(session, keys.status_key(robot))
        self.seq = 0
        self.last_status: tuple[bool, dict[str, Any]] | None = None

    def state(self, t: float, P: np.ndarray, Q: np.ndarray, names: tuple[str, ...],
              C: Mapping[str, float], D: Mapping[str, int]) -> None:
        """Publish one sample; ``P (n_points, 3)`` metres, ``Q (n_points, 4)`` [w, x, y, z], row 0 the effector."""
        msg = schema.StateMessage.from_state(self.robot, self.seq, State(float(t), P, Q, tuple(names), C, D))
        self._state.put(schema.encode(msg))
        self.seq += 1

    def sample(self, sample: Sample) -> None:
        """Publish one :class:`~pft.sample.Sample` as it stands (drivers that assemble samples themselves)."""
        msg = schema.StateMessage(sample.t, sample.effector, sample.objects, sample.C, sample.D, robot=self.robot,
                                  seq=self.seq)
        self._state.put(schema.encode(msg))
        self.seq += 1

    def status(self, ok: bool, detail: Mapping[str, Any]) -> None:
        if self.last_status is None or self.last_status[0] != ok:
            (log.info if ok else log.warning)("%s %s status: %s", self.source, self.robot, "ok" if ok else "NOT ok")
        self.last_status = (ok, dict(detail))
        msg = schema.StatusMessage(self.robot, self.source, time.time(), bool(ok), dict(detail))
        self._status.put(schema.encode(msg))

    def wait_for_subscribers(self, timeout: float) -> bool:
        """Block until someone subscribes to our state (or ``timeout`` seconds pass); returns whether they did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._state.matching_status.matching:  # (a MatchingStatus object itself is always truthy)
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self._state.undeclare()
        self._status.undeclare()


def subscribe_commands(session: zenoh.Session, robot: str,
                       on_command: Callable[["CommandMessage"], None]) -> "zenoh.Subscriber":
    """Call ``on_command`` with each :class:`~services.schema.command.CommandMessage` put for ``robot``.

    Payloads that do not decode, or name another robot, are logged (rate-limited) and dropped; the
    callback runs on Zenoh's thread, so it must only hand the setpoint over.
    """
    from services.schema.command import CommandMessage

    name = keys.check_name(robot, "robot")
    warn = RateLimitedLog(log)

    def handle(sample: zenoh.Sample) -> None:
        try:
            msg = schema.decode(sample.payload.to_bytes(), CommandMessage)
        except ValueError as exc:
            warn.warning("bad_command", "%s: dropped a command: %s", name, exc)
            return
        if msg.robot != name:
            warn.warning("wrong_robot", "%s: dropped a command for robot %r", name, msg.robot)
            return
        on_command(msg)

    return session.declare_subscriber(keys.robot_key(name, "command"), handle)
