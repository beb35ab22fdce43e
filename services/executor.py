"""The executor service: offers to finish the task a teleoperator is performing, and finishes it when asked.

Per robot it follows three topics and answers two queries:

* ``pft/robots/{robot}/likelihoods`` feeds a :class:`pft.offer.OfferPolicy` with the recognizer's decision
  (``safe``: :mod:`pft.decision`); its offers (and their withdrawal) go out on ``pft/robots/{robot}/offer``;
* ``pft/robots/{robot}/tubes`` gives the tubes of the current episode's environment (the recognizer's);
* ``pft/robots/{robot}/state`` gives the robot's pose, from which an execution joins its tube, and against which
  the operator's upper hand is checked: while an execution runs, a pose more than ``override_sigma`` standard
  deviations out of the tube (Mahalanobis, covariance floored at ``override_floor_m``) from every setpoint due over
  the last ``TRACKING_LAG_S`` (:mod:`services.execution_run`) for ``override_hold_s`` stops it, and the stop is
  reported;
* ``get pft/robots/{robot}/execute`` (payload :class:`~services.schema.ExecuteRequest`) plans the execution
  (:func:`pft.execute.plan_execution`), answers its summary, and streams its setpoints on
  ``pft/robots/{robot}/command`` at ``rate_hz``; ``get pft/robots/{robot}/cancel`` stops it;
* what happens to an execution is published on ``pft/robots/{robot}/execution``.

Counters (``pft status``): ``offers``, ``executions``, ``done``, ``cancelled``, ``stopped_by_operator``,
``bad_execute`` (named error replies), ``bad_likelihoods``, ``bad_state``, ``bad_tubes``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zenoh

from pft import TaskEntry
from pft.execute import DEFAULT_LIMITS
from pft.offer import OfferPolicy

from . import client, keys, schema
from .args import script_args
from .execution_run import ExecutionRun, RobotView, first_setpoint, plan_resolved, resolve_request
from .node import Node, reply, reply_error, run_service
from .session import ZenohOptions, declare_publisher, options_from_args

log = logging.getLogger(__name__)

DEFAULT_RATE_HZ = 500.0
DEFAULT_OVERRIDE_SIGMA = 4.0
DEFAULT_OVERRIDE_HOLD_S = 0.1
DEFAULT_OVERRIDE_FLOOR_M = 0.02
TUBES_TIMEOUT_S = 10.0    # the recognizer encodes a robot's tubes when first asked: seconds on a loaded host
OFFER_REPUBLISH_S = 0.1   # an active offer is repeated at most this often (sample time), for late subscribers


@dataclass
class RobotSlot:
    """What the executor holds for one robot: its view (pose, tubes, matched steps), offers, the running execution."""

    robot: str
    view: RobotView
    policy: OfferPolicy
    offer_sent_t: float = -np.inf
    offered: str | None = None
    run: ExecutionRun | None = None
    publishers: dict[str, Any] = field(default_factory=dict)


class ExecutorService:
    """The executor's subscriptions and queryables on ``node``'s session (see the module docstring)."""

    def __init__(self, node: Node, *, robots: str = keys.state_key(keys.ANY), rate_hz: float = DEFAULT_RATE_HZ,
                 policy: Callable[[], OfferPolicy] = OfferPolicy, override_sigma: float = DEFAULT_OVERRIDE_SIGMA,
                 override_hold_s: float = DEFAULT_OVERRIDE_HOLD_S,
                 override_floor_m: float = DEFAULT_OVERRIDE_FLOOR_M) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz: expected a positive number, got {rate_hz}")
        self.node, self.rate_hz, self._policy = node, float(rate_hz), policy
        self.override = (float(override_sigma), float(override_hold_s), float(override_floor_m))
        self.slots: dict[str, RobotSlot] = {}
        self._lock = threading.Lock()
        self._executions = 0
        self._entries: dict[str, TaskEntry] = {}   # library entries by label, dropped when the library changes
        s = node.session
        self._subs = [s.declare_subscriber(keys.sibling(robots, topic), handler) for topic, handler in
                      (("likelihoods", self._on_likelihoods), ("tubes", self._on_tubes), ("state", self._on_state))]
        self._subs.append(s.declare_subscriber(keys.LIBRARY_CHANGED, self._on_change))
        self._queryables = [s.declare_queryable(keys.sibling(robots, "execute"), self._on_execute),
                            s.declare_queryable(keys.sibling(robots, "cancel"), self._on_cancel)]

    def slot(self, robot: str) -> RobotSlot:
        with self._lock:
            if robot not in self.slots:
                self.slots[robot] = RobotSlot(robot, RobotView(robot), self._policy())
            return self.slots[robot]

    def publish(self, slot: RobotSlot, topic: str, payload: bytes) -> None:
        pub = slot.publishers.get(topic)
        if pub is None:
            pub = slot.publishers[topic] = declare_publisher(self.node.session, keys.robot_key(slot.robot, topic))
        pub.put(payload)

    def _decoded(self, sample: zenoh.Sample, type_: type, what: str) -> Any | None:
        try:
            return schema.decode(sample.payload, type_)
        except schema.PayloadError as exc:
            self.node.bad_input(what, exc)
            return None

    def _on_likelihoods(self, sample: zenoh.Sample) -> None:
        msg = self._decoded(sample, schema.LikelihoodsMessage, "likelihoods")
        if msg is None:
            return
        slot = self.slot(msg.robot)
        if slot.view.episode != msg.episode:
            slot.policy.reset()
        slot.view.likelihoods(msg)
        if slot.run is not None and slot.run.active:
            return
        offer = slot.policy.update(msg.t, msg.loglik, msg.progress, msg.matched, msg.safe)
        self._send_offer(slot, msg, offer)

    def _send_offer(self, slot: RobotSlot, msg: schema.LikelihoodsMessage, offer: Any) -> None:
        if offer is None:
            if slot.offered is not None:
                self.publish(slot, "offer", schema.encode(schema.OfferMessage(
                    slot.robot, msg.episode, msg.t, slot.offered, active=False)))
                slot.offered = None
            return
        if offer.label == slot.offered and msg.t - slot.offer_sent_t < OFFER_REPUBLISH_S:
            return
        if offer.label != slot.offered:
            self.node.count("offers")
            # fetched now, so that accepting the offer does not wait for them
            threading.Thread(target=self._prefetch, args=(slot, offer.label), daemon=True).start()
        slot.offered, slot.offer_sent_t = offer.label, msg.t
        self.publish(slot, "offer", schema.encode(schema.OfferMessage(
            slot.robot, msg.episode, msg.t, offer.label, True, offer.probability, offer.margin, offer.progress,
            offer.matched, offer.since)))

    def entry(self, label: str) -> TaskEntry:
        """The library entry of ``label`` (cached until the library changes); LookupError if there is none."""
        entry = self._entries.get(label)
        if entry is None:
            try:
                message = client.get_task(self.node.session, label, timeout=2.0)
            except client.ServiceError as exc:
                raise LookupError(f"task {label!r}: {exc}") from None
            if message.entry is None:
                raise LookupError(f"task {label!r}: the library gave no entry")
            entry = self._entries[label] = TaskEntry.from_bytes(message.entry)
        return entry

    def _refresh_tubes(self, slot: RobotSlot) -> None:
        """Ask the recognizer for the episode's tubes when none (or an older episode's) came on the topic: a
        publication can precede the route to this subscriber."""
        held = slot.view.tubes_message
        if held is not None and held.episode == slot.view.episode:
            return
        try:
            replies = client.query(self.node.session, keys.tubes_key(slot.robot), timeout=TUBES_TIMEOUT_S)
        except client.ServiceError as exc:
            raise LookupError(f"tubes of {slot.robot}: {exc}") from None
        for _, data in replies:
            slot.view.tubes_message = schema.decode(data, schema.TubesMessage)

    def _prefetch(self, slot: RobotSlot, label: str) -> None:
        try:
            self.entry(label)
            self._refresh_tubes(slot)
        except (LookupError, schema.PayloadError) as exc:
            log.warning("%s: cannot prefetch what %s needs: %s", slot.robot, label, exc)

    def _on_change(self, sample: zenoh.Sample) -> None:
        msg = self._decoded(sample, schema.ChangeNotice, "changed")
        if msg is not None:
            self._entries.pop(msg.label, None)

    def _on_tubes(self, sample: zenoh.Sample) -> None:
        msg = self._decoded(sample, schema.TubesMessage, "tubes")
        if msg is not None:
            self.slot(msg.robot).view.tubes_message = msg

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            robot, _, state = schema.decode_state(sample.payload, robot=keys.robot_from_key(sample.key_expr))
        except schema.PayloadError as exc:
            self.node.bad_input("state", exc)
            return
        slot = self.slot(robot)
        slot.view.state(state)
        run = slot.run
        if run is not None and run.active and run.operator_pushed(state, time.perf_counter(), *self.override):
            run.finish("stopped_by_operator", "the operator moved the arm out of the tube")

    def _on_execute(self, query: zenoh.Query) -> None:
        robot = keys.robot_from_key(query.key_expr)
        try:
            request = schema.decode(query.payload if query.payload is not None else b"{}", schema.ExecuteRequest)
            self.execute(robot, request, lambda summary: reply(query, query.key_expr, schema.encode(summary)))
        except (schema.PayloadError, ValueError, LookupError, TypeError) as exc:
            self.node.count("bad_execute")
            reply_error(query, f"execute {robot}: {exc}")

    def execute(self, robot: str, request: schema.ExecuteRequest, answer: Callable[[Any], None]) -> ExecutionRun:
        """Plan ``request`` for ``robot``, ``answer`` its summary, then stream it (raises ValueError/LookupError).

        A join from the current pose with no obstacle to refuse it sends its first setpoint (the pose now, the
        tube's stiffness there) before planning the rest. A path that cannot clear an obstacle inside the tube
        is refused, never run outside the tube."""
        slot = self.slot(robot)
        label = request.label or slot.offered
        if label is None:
            raise LookupError("no label given and no offer to accept")
        t0 = time.perf_counter()
        self._refresh_tubes(slot)
        resolved = resolve_request(slot.view, label, request, self.entry(label))
        first = first_setpoint(resolved)
        number, first_sent = self._next_number(), None
        if first is not None:
            self._replace(slot)
            self.publish(slot, "command", schema.encode(schema.CommandMessage(robot, number, 0, mode="track", **first)))
            first_sent = time.perf_counter()
        try:
            execution = plan_resolved(resolved, self.rate_hz)
        except Exception:
            if first_sent is not None:   # the arm must not keep tracking a setpoint nothing follows
                self.publish(slot, "command", schema.encode(schema.CommandMessage(robot, number, 0, mode="stop",
                                                                                  **first)))
            raise
        plan_s = time.perf_counter() - t0
        report = execution.report
        if not report.collision_free:
            grasp = (f"; the object to grasp lies at Mahalanobis {report.grasp_mahalanobis:.2f} from it"
                     if report.grasp_mahalanobis > DEFAULT_LIMITS.max_mahalanobis else "")
            raise ValueError(f"no collision-free path inside the tube of {label!r} (clearance "
                             f"{report.min_clearance:.3f} m, Mahalanobis {report.max_mahalanobis:.2f}{grasp}): not run")
        self._replace(slot)
        run = ExecutionRun(robot, number, label, execution, lambda topic, data: self.publish(slot, topic, data),
                           self.node.count, first_sent)
        slot.run = run
        run.start()
        answer(schema.ExecuteReply(robot, number, label, int(resolved.start or 0), len(execution), self.rate_hz,
                                   execution.duration, True, float(report.max_mahalanobis), plan_s))
        self.node.count("executions")
        return run

    def _next_number(self) -> int:
        with self._lock:
            self._executions += 1
            return self._executions

    @staticmethod
    def _replace(slot: RobotSlot) -> None:
        """End the robot's running execution, if any, before a new one commands the arm."""
        if slot.run is not None and slot.run.active:
            slot.run.finish("cancelled", "replaced by a new execution")

    def _on_cancel(self, query: zenoh.Query) -> None:
        robot = keys.robot_from_key(query.key_expr)
        slot = self.slots.get(robot)
        if slot is None or slot.run is None or not slot.run.active:
            reply_error(query, f"cancel {robot}: no execution is running")
            return
        slot.run.finish("cancelled", "cancelled on request")
        reply(query, query.key_expr, schema.encode(slot.run.event("cancelled", "cancelled on request")))

    def close(self) -> None:
        for slot in list(self.slots.values()):
            if slot.run is not None and slot.run.active:
                slot.run.finish("cancelled", "the executor stopped")
        for handle in (*self._subs, *self._queryables):
            handle.undeclare()


def main(options: ZenohOptions | None = None, *, robots: str | None = None, rate_hz: float | None = None,
         min_progress: float | None = None, hold_s: float | None = None,
         override_sigma: float | None = None, id: str | None = None) -> int:
    """Run the executor service until SIGINT/SIGTERM (None: this module's and :class:`pft.offer.OfferPolicy`'s
    defaults)."""
    robots = robots or keys.state_key(keys.ANY)
    rate_hz = DEFAULT_RATE_HZ if rate_hz is None else rate_hz
    override_sigma = DEFAULT_OVERRIDE_SIGMA if override_sigma is None else override_sigma
    given = {k: v for k, v in (("min_progress", min_progress), ("hold_s", hold_s))
             if v is not None}
    OfferPolicy(**given)   # bad thresholds fail here, before the service starts

    def start(node: Node) -> ExecutorService:
        return ExecutorService(node, robots=robots, rate_hz=rate_hz, policy=lambda: OfferPolicy(**given),
                               override_sigma=override_sigma)

    return run_service("executor", options, id, start, lambda node: f"executor {node.id} on {robots} at {rate_hz} Hz")


if __name__ == "__main__":
    from .args import add_executor_args
    _a = script_args(add_executor_args, __doc__)
    raise SystemExit(main(options_from_args(_a), robots=_a.robots, rate_hz=_a.rate,
                          min_progress=_a.min_progress, hold_s=_a.hold, override_sigma=_a.override_sigma, id=_a.id))
