"""One execution on one robot: its setpoints streamed at the controller's rate, the operator's upper hand, its events.

:class:`RobotView` is what the executor knows of a robot (its latest pose and velocity, the recognizer's matched
steps, the tubes of its episode); :func:`resolve_request` turns an execute request into what to plan from that
view, :func:`plan_resolved` plans it (:class:`pft.execute.Execution`), :func:`first_setpoint` gives its first
sample when that is known before planning; :class:`ExecutionRun` streams it on a thread of its own.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pft import FlowTube, State, TaskEntry
from pft.execute import (DEFAULT_LIMITS, GRIPPER, Current, Execution, Obstacle, compliance, end_target,
                         obstacles_from_state, plan_execution, tube_for)
from pft.execute.grasp import grasp_target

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


def task_objects(entry: TaskEntry) -> set[str]:
    """The objects a task moves relative to (its relevant relEff motion variables): never its obstacles."""
    return {v.name for v in entry.features.relevant() if v.mode.startswith("relEff")}


@dataclass(frozen=True, eq=False)
class Resolved:
    """What an execute request asks for, before planning: the ``tube``, the ``start`` step (None:
    step 0), the pose it joins from (``current``, with ``start``), the ``obstacles`` it avoids, the
    ``scene`` whose objects a grasp still to come closes on (None: the grasp as the tube has it) and the
    task's end target ``goal`` (:func:`pft.execute.end_target`; None: the tube's end)."""

    tube: FlowTube
    start: int | None
    current: Current | None
    obstacles: tuple[Obstacle, ...]
    scene: State | None = None
    goal: tuple[np.ndarray, np.ndarray] | None = None


def resolve_request(view: RobotView, label: str, request: schema.ExecuteRequest, entry: TaskEntry) -> Resolved:
    """``request`` for ``label`` (library ``entry``) against ``view``, ready to plan.

    The tube is the recognizer's for the episode (the one its matched steps refer to), regeneralized only when
    the request binds objects or mirrors. Obstacles: the request's, and every sized object of the scene that is
    not one of the task's (nor bound in place of one). Raises LookupError when the robot has no tubes or pose yet
    or the label is not among its tubes, ValueError/KeyError naming a bad binding.
    """
    tubes, scene = view.tubes_message, view.last
    if scene is None:
        raise LookupError("no state of this robot yet (is its driver publishing?)")
    if tubes is None:
        raise LookupError("no tubes for this robot's episode (is the recognizer running, and an episode started?)")
    if label not in tubes.tubes:
        raise LookupError(f"label {label!r} is not one of this episode's tasks {sorted(tubes.tubes)}")
    tube = tubes.tubes[label]
    if request.bindings or request.mirror:
        tube = tube_for(entry, tubes.environment, bindings=request.bindings, mirror=request.mirror)
    start = None
    if request.start_from == "now":
        if label not in view.matched:
            raise LookupError(f"from now: the recognizer has not matched {label!r} yet")
        start = min(view.matched[label], tube.n_steps - 1)
    current = Current(scene.P[0], view.velocity, scene.Q[0]) if start is not None else None
    spared = task_objects(entry) | set(request.bindings.values())
    obstacles = (*(Obstacle.of(o.p, o.size, name=o.name) for o in request.obstacles),
                 *obstacles_from_state(scene, [n for n in scene.names[1:] if n in scene.sizes and n not in spared]))
    goal = end_target(entry, tubes.environment, bindings=request.bindings, mirror=request.mirror)
    return Resolved(tube, start, current, obstacles, scene, goal)


def plan_resolved(resolved: Resolved, rate_hz: float) -> Execution:
    """:func:`pft.execute.plan_execution` of ``resolved``, ending on its goal; a grasp still to come is bent
    onto the scene's object nearest its closing point (:mod:`pft.execute.grasp`), which takes a second plan."""
    options = dict(rate_hz=rate_hz, start=resolved.start, current=resolved.current, obstacles=resolved.obstacles,
                   goal=resolved.goal)
    execution = plan_execution(resolved.tube, **options)
    target = None if resolved.scene is None else grasp_target(execution, resolved.scene)
    return execution if target is None else plan_execution(resolved.tube, grasp_at=target, **options)


def first_setpoint(resolved: Resolved) -> dict | None:
    """Sample 0 of ``resolved``'s execution, known before it is planned, or None when it is not.

    A join from the current pose starts at that pose and velocity (:mod:`pft.execute.plan`), with the tube's
    stiffness at the start step; so when nothing can make the plan refuse (no obstacle), this setpoint can go
    out while the rest is planned. ``gripper`` is None (left as it is) until the planned samples."""
    if resolved.current is None or resolved.obstacles or resolved.current.q is None:
        return None
    K, kr = compliance.step_stiffness(resolved.tube, resolved.start, DEFAULT_LIMITS)
    cur = resolved.current
    return {"t": 0.0, "p": cur.p.tolist(), "q": cur.q.tolist(), "velocity": cur.velocity.tolist(),
            "stiffness": K.ravel().tolist(), "rotational_stiffness": kr.tolist(), "gripper": None}


ROWS_CHUNK = 500   # samples converted to lists at a time, as the stream reaches them
TRACKING_LAG_S = 0.25   # s the arm may lag its setpoints before a pose away from them counts as the operator's


class ExecutionRun:
    """Streams ``execution`` as :class:`~services.schema.CommandMessage` setpoints on ``command`` at its own times.

    ``first_sent``: the perf_counter time sample 0 already went out (:func:`first_setpoint`); the stream then
    keeps that time as its start and goes on from sample 1."""

    def __init__(self, robot: str, number: int, label: str, execution: Execution, publish: Publish,
                 count: Callable[[str], None], first_sent: float | None = None) -> None:
        self.robot, self.number, self.label, self.execution = robot, number, label, execution
        self._publish, self._count = publish, count
        self._stop = threading.Event()
        self._finished = threading.Lock()
        self._sending = threading.Lock()   # a stop is the last command: no setpoint checked before it goes out after it
        self.outcome: str | None = None
        self.step = 0 if first_sent is None else 1
        self.t0 = 0.0
        self._first_sent = first_sent
        self._outside_since: float | None = None
        self._times = execution.t.tolist()
        self._chunks: dict[int, tuple] = {}
        self._thread = threading.Thread(target=self._stream, name=f"execute-{robot}", daemon=True)

    def _rows(self, i: int) -> tuple:
        """The setpoint lists of sample ``i``'s chunk: a setpoint is then built without numpy's per-call cost, and
        the first goes out without waiting for the whole execution's conversion."""
        c = i // ROWS_CHUNK
        rows = self._chunks.get(c)
        if rows is None:
            ex, s = self.execution, slice(c * ROWS_CHUNK, (c + 1) * ROWS_CHUNK)
            gripper = ex.channels.get(GRIPPER)
            rows = self._chunks[c] = (ex.p[s].tolist(), ex.q[s].tolist(), ex.velocity[s].tolist(),
                                      ex.stiffness[s].reshape(-1, 9).tolist(), ex.rotational_stiffness[s].tolist(),
                                      None if gripper is None else np.asarray(gripper[s]).astype(int).tolist())
            self._chunks.pop(c - 1, None)
        return rows

    @property
    def active(self) -> bool:
        return self.outcome is None

    def event(self, event: str, detail: str = "") -> schema.ExecutionEvent:
        return schema.ExecutionEvent(self.robot, self.number, self.label, event, time.time(), self.step,
                                     len(self.execution.t), detail)

    def start(self) -> None:
        self.t0 = time.perf_counter() if self._first_sent is None else self._first_sent
        self._publish("execution", schema.encode(self.event("started")))
        self._thread.start()

    def finish(self, outcome: str, detail: str = "") -> None:
        """End the execution once (``done``, ``cancelled``, ``stopped_by_operator``, ``failed``): hold, report."""
        if not self._finished.acquire(blocking=False):
            return
        self.outcome = outcome
        self._stop.set()   # before the lock: the stream's next check fails, so the stop waits one setpoint at most
        with self._sending:
            if outcome != "done":
                self._send(self.step - 1 if self.step else 0, "stop")
        self._count(outcome)
        self._publish("execution", schema.encode(self.event(outcome, detail)))
        log.info("%s: execution %d of %s %s %s", self.robot, self.number, self.label, outcome, detail)

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _send(self, i: int, mode: str = "track") -> None:
        p, q, v, k, kr, g = self._rows(i)
        j = i % ROWS_CHUNK
        self._publish("command", schema.encode(schema.CommandMessage(
            self.robot, self.number, i, self._times[i], p[j], q[j], v[j], k[j], kr[j], None if g is None else g[j],
            mode)))

    def _send_unless_stopped(self, i: int, mode: str = "track") -> bool:
        """:meth:`_send` sample ``i`` unless the execution has ended (False then)."""
        with self._sending:
            if self._stop.is_set():
                return False
            self._send(i, mode)
            return True

    def _stream(self) -> None:
        times = self._times   # s since the execution's start (Execution.t begins at 0)
        try:
            for i in range(self.step, len(times)):
                delay = self.t0 + times[i] - time.perf_counter()
                if delay > 0 and self._stop.wait(delay):
                    return
                if not self._send_unless_stopped(i):
                    return
                self.step = i + 1
            if self._send_unless_stopped(len(times) - 1, "hold"):
                self.finish("done")
        except Exception as exc:   # a failed put must end the execution visibly, not kill a thread silently
            log.exception("%s: execution %d failed", self.robot, self.number)
            self.finish("failed", f"{type(exc).__name__}: {exc}")

    def _away(self, p: np.ndarray, j: int, k: int, sigma: float, floor_m: float) -> bool:
        """Whether ``p (3,)`` is more than ``sigma`` (Mahalanobis) from every sample ``j..k−1`` (True if none)."""
        d = p - self.execution.p[j:k]
        cov = self.execution.cov[j:k] + np.eye(3) * floor_m ** 2
        maha = np.einsum("ki,ki->k", d, np.linalg.solve(cov, d[..., None])[..., 0])
        return bool(maha.size == 0 or maha.min() > sigma * sigma)

    def operator_pushed(self, state: State, now: float, sigma: float, hold_s: float, floor_m: float) -> bool:
        """Whether the effector has stayed more than ``sigma`` out of the tube for ``hold_s`` (s) by ``now``: away
        from every sample due over the last :data:`TRACKING_LAG_S`, so an arm that lags its setpoints (a loaded
        host, a fast segment) is not taken for an operator pushing it."""
        ex = self.execution
        i = ex.sample_at(now - self.t0)
        outside = self._away(state.P[0, :3], i, i + 1, sigma, floor_m)   # the common case: on the sample due now
        if outside:
            outside = self._away(state.P[0, :3], ex.sample_at(now - self.t0 - TRACKING_LAG_S), i, sigma, floor_m)
        if not outside:
            self._outside_since = None
            return False
        if self._outside_since is None:
            self._outside_since = now
        return now - self._outside_since >= hold_s
