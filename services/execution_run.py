"""One execution on one robot: its setpoints streamed at the controller's rate, the operator's upper hand, its events.

:class:`RobotView` is what the executor knows of a robot (its latest pose and velocity, the recognizer's matched
steps, the tubes of its episode); :func:`plan_for_request` turns an execute request into a
:class:`pft.execute.Execution` from that view; :class:`ExecutionRun` streams it on a thread of its own.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import numpy as np

from pft import State
from pft.execute import Execution, plan_execution

from . import schema

log = logging.getLogger(__name__)

Publish = Callable[[str, bytes], None]


class RobotView:
    """The latest of a robot's topics the executor reads: pose + velocity, matched steps, tubes."""

    def __init__(self, robot: str) -> None:
        self.robot = robot
        self.episode = -1
        self.matched: dict[str, int] = {}
        self.tubes_message: schema.TubesMessage | None = None
        self.last: State | None = None
        self.velocity = np.zeros(3)

    def likelihoods(self, msg: schema.LikelihoodsMessage) -> None:
        self.episode, self.matched = msg.episode, msg.matched

    def state(self, state: State) -> None:
        last = self.last
        if last is not None and state.t > last.t and last.P.shape == state.P.shape:
            self.velocity = (state.P[0] - last.P[0]) / (state.t - last.t)
        self.last = state


def plan_for_request(view: RobotView, label: str, request: schema.ExecuteRequest,
                     rate_hz: float) -> tuple[Execution, int]:
    """The execution of ``label`` for ``request`` from ``view`` and the tube step it starts at.

    Raises LookupError when the robot has no tubes or pose yet or the label is not among its tubes.
    """
    tubes = view.tubes_message
    if tubes is None or view.last is None:
        raise LookupError("no tubes or state of this robot yet (is the recognizer running and the robot publishing?)")
    if label not in tubes.tubes:
        raise LookupError(f"label {label!r} is not one of this episode's tasks {sorted(tubes.tubes)}")
    tube = tubes.tubes[label]
    start = view.matched.get(label) if request.start_from == "now" else None
    if request.start_from == "now" and start is None:
        raise LookupError(f"from now: the recognizer has not matched {label!r} yet")
    current = (view.last.P[0], view.last.Q[0], view.velocity) if start is not None else None
    execution = plan_execution(tube, rate_hz=rate_hz, start=start, current=current,
                               obstacles=[(o.p, o.size) for o in request.obstacles])
    return execution, int(start or 0)


class ExecutionRun:
    """Streams ``execution`` as :class:`~services.schema.CommandMessage` setpoints on ``command`` at its own times."""

    def __init__(self, robot: str, number: int, label: str, execution: Execution, publish: Publish,
                 count: Callable[[str], None]) -> None:
        self.robot, self.number, self.label, self.execution = robot, number, label, execution
        self._publish, self._count = publish, count
        self._stop = threading.Event()
        self._finished = threading.Lock()
        self.outcome: str | None = None
        self.step = 0
        self.t0 = 0.0
        self._outside_since: float | None = None
        ex = execution
        gripper = next(iter(ex.channels.values()), None)   # the discrete channel the task learned, if any
        # lists once: a setpoint is then built without numpy's per-call cost, at the controller's rate
        self._rows = (ex.t.tolist(), ex.p.tolist(), ex.q.tolist(), ex.velocity.tolist(),
                      ex.stiffness.reshape(-1, 9).tolist(), ex.rotational_stiffness.tolist(),
                      None if gripper is None else np.asarray(gripper).astype(int).tolist())
        self._thread = threading.Thread(target=self._stream, name=f"execute-{robot}", daemon=True)

    @property
    def active(self) -> bool:
        return self.outcome is None

    def event(self, event: str, detail: str = "") -> schema.ExecutionEvent:
        return schema.ExecutionEvent(self.robot, self.number, self.label, event, time.time(), self.step,
                                     len(self.execution.t), detail)

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self._publish("execution", schema.encode(self.event("started")))
        self._thread.start()

    def finish(self, outcome: str, detail: str = "") -> None:
        """End the execution once (``done``, ``cancelled``, ``stopped_by_operator``, ``failed``): hold, report."""
        if not self._finished.acquire(blocking=False):
            return
        self.outcome = outcome
        self._stop.set()
        if outcome != "done":
            self._send(self.step - 1 if self.step else 0, "stop")
        self._count(outcome)
        self._publish("execution", schema.encode(self.event(outcome, detail)))
        log.info("%s: execution %d of %s %s %s", self.robot, self.number, self.label, outcome, detail)

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _send(self, i: int, mode: str = "track") -> None:
        t, p, q, v, k, kr, g = self._rows
        self._publish("command", schema.encode(schema.CommandMessage(
            self.robot, self.number, i, t[i], p[i], q[i], v[i], k[i], kr[i], None if g is None else g[i], mode)))

    def _stream(self) -> None:
        times = self.execution.t - self.execution.t[0]
        try:
            for i, due in enumerate(times.tolist()):
                delay = self.t0 + due - time.perf_counter()
                if delay > 0 and self._stop.wait(delay):
                    return
                if self._stop.is_set():
                    return
                self._send(i)
                self.step = i + 1
            self._send(len(times) - 1, "hold")
            self.finish("done")
        except Exception as exc:   # a failed put must end the execution visibly, not kill a thread silently
            log.exception("%s: execution %d failed", self.robot, self.number)
            self.finish("failed", f"{type(exc).__name__}: {exc}")

    def operator_pushed(self, state: State, now: float, sigma: float, hold_s: float, floor_m: float) -> bool:
        """Whether the effector has stayed more than ``sigma`` out of the tube for ``hold_s`` (s) by ``now``."""
        ex = self.execution
        i = min(int(np.searchsorted(ex.t - ex.t[0], now - self.t0)), len(ex.t) - 1)
        d = state.P[0, :3] - ex.p[i]
        cov = ex.cov[i] + np.eye(3) * floor_m ** 2
        outside = float(d @ np.linalg.solve(cov, d)) > sigma * sigma
        if not outside:
            self._outside_since = None
            return False
        if self._outside_since is None:
            self._outside_since = now
        return now - self._outside_since >= hold_s
