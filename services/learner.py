"""The learner service: demonstrations in on ``pft/learn/activity`` and ``pft/learn/plan``, entries out to the library;
``pft/learn/calibrate`` calibrates the library's decision rule.

A request is a get with a JSON payload holding the label and the
demonstrations in the recording format's per-sample schema. The query
callback only decodes and queues it: learning runs in a worker pool
(``--workers``, default 2), so a long request never blocks another. Every
query is answered: a payload that does not decode gets an error reply naming
the field (counted ``bad_learn``, ``learn_too_large``, ``learn_too_deep`` …),
a full queue "learner busy" (``busy``).

``pft/learn/activity`` (:class:`~services.schema.LearnRequest`): the worker
calls ``TaskLibrary().learn_activity`` (with ``progress`` reported as
:class:`~services.schema.ProgressMessage` on ``pft/learn/progress/{request}``,
at most every 0.1 s), writes the entry and its demonstrations through the
library service (waiting for the library's acknowledgement, i.e. the SQLite
commit) and then replies :class:`~services.schema.LearnReply` with the
relevant motion variables. With ``"append": true`` in the request the
stored demonstrations of the label are fetched from the library and learned
together with the new ones.

``pft/learn/plan`` (:class:`~services.schema.LearnPlanRequest`): the worker
fetches the whole library from the library service and runs
:func:`pft.plan.learn_plan` on the trials (Alg. 6.1). Auto-segmentations
below the request's ``threshold`` are never accepted silently: without
corrections they come back as ``pending`` in the
:class:`~services.schema.LearnPlanReply` and **nothing is stored**. A plan is
stored only when every trial is segmented, so that the library never holds
a plan learned from part of its trials. The caller re-sends the request with
``keyframes`` (trial → keyframes it vouches for) and/or ``accept`` (trials
whose proposal it takes as it comes) and the reply's ``seed``; the service
turns them into a deterministic ``validate`` callback (a vouched-for
keyframe list equal to the proposal counts as validated, another one as a
correction). Storing writes the new activities first (each with its
segments of the trials as demonstrations), then the plan entry (with the
whole trials), each write acknowledged, so a recognizer reloading in
between never sees a plan whose activities are missing. ``pft.plan`` has no
progress hook, so progress comes in coarse stages: ``fetch`` (the
library), ``learn`` (0/1, 1/1) and ``store`` (one step per write).

``pft/learn/calibrate`` (:class:`~services.schema.CalibrateRequest`): the
worker fetches every entry and the stored demonstrations of every activity,
runs :func:`pft.decision.calibrate_library` on them (``folds`` folds over each
activity's demonstrations, each fold's activities relearned with the request's
``n_envs`` and ``seed``, every held-out demonstration recognized) and writes
every entry back with the rule, keeping its demonstrations; the recognizers
reload on the change notices and decide by it. Progress stages: ``fetch``,
``learn`` (one step per fold) and ``store``. The reply
(:class:`~services.schema.CalibrateReply`) holds the rule, or ``ok: false``
naming the problem (no library, no activity with two demonstrations). A
learn request's write waits while a calibration runs, so no entry learned
meanwhile is overwritten by its older calibrated copy; an entry learned after a
calibration stores no rule and needs the next one.

The requester must give the get a timeout long enough for the learning
(``pft learn activity``, ``pft learn plan`` and ``pft learn calibrate`` use 300 s).
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import zenoh

from pft import Recognizer, TaskEntry, TaskLibrary
from pft.decision import calibrate, fold_runs, rule_of, with_rule
from pft.plan import PlanLearning, Proposal, Verdict, learn_plan, split
from pft.plan.learn import CONFIDENCE_THRESHOLD
from pft.recording import demos_from_dicts, demos_to_dicts

from . import client, keys, schema
from .library import relevant_names, task_message
from .args import DEFAULT_WORKERS, add_learner_args, script_args
from .node import Node, reply, reply_error, run_service
from .session import ZenohOptions, options_from_args

log = logging.getLogger(__name__)

PROGRESS_PERIOD_S = 0.1
STORE_TIMEOUT_S = 30.0


def corrections_validator(request: schema.LearnPlanRequest) -> Callable[[Sequence[Proposal]], Verdict | None] | None:
    """The ``validate`` callback of a plan request's corrections (None when it has none).

    A trial with vouched-for ``keyframes`` is validated if its proposal has exactly those
    keyframes and corrected to them otherwise; a trial in ``accept`` is validated as proposed.
    """
    if not request.keyframes and not request.accept:
        return None

    def validate(proposals: Sequence[Proposal]) -> Verdict | None:
        accepted, keyframes = [], {}
        for p in proposals:
            k = request.keyframes.get(p.trial)
            if k is not None and not np.array_equal(p.keyframes, k):
                keyframes[p.trial] = list(k)
            elif k is not None or p.trial in request.accept:
                accepted.append(p.trial)
        return Verdict(accepted, keyframes) if accepted or keyframes else None
    return validate


def plan_reply(result: PlanLearning, *, stored: bool, seed: int, revision: int,
               elapsed_s: float) -> schema.LearnPlanReply:
    """The wire form of a :class:`~pft.plan.PlanLearning`."""
    trials = tuple(schema.PlanTrialMessage(t.trial, tuple(int(k) for k in t.keyframes), float(t.confidence),
                                           t.status, t.method) for t in result.trials)
    fractions = tuple(tuple(float(x) for x in row) for row in result.vote.fractions)
    return schema.LearnPlanReply(ok=True, label=result.entry.label, stored=stored, voted=result.vote.sequence,
                                 sequence=result.sequence, new_activities=result.new_activities,
                                 votes=schema.Votes(result.vote.labels, fractions), trials=trials, seed=seed,
                                 revision=revision, elapsed_s=elapsed_s)


@dataclass(frozen=True)
class Endpoint:
    """One learner queryable: its key, the payload name in errors and counters, its message classes."""

    key: str
    what: str
    request: type
    reply: type


ACTIVITY = Endpoint(keys.LEARN_ACTIVITY, "learn", schema.LearnRequest, schema.LearnReply)
PLAN = Endpoint(keys.LEARN_PLAN, "learn_plan", schema.LearnPlanRequest, schema.LearnPlanReply)
CALIBRATE = Endpoint(keys.LEARN_CALIBRATE, "calibrate", schema.CalibrateRequest, schema.CalibrateReply)


class LearnerService:
    """The ``pft/learn/activity``, ``pft/learn/plan`` and ``pft/learn/calibrate`` queryables and their worker pool."""

    def __init__(self, node: Node, *, workers: int = DEFAULT_WORKERS) -> None:
        self.node = node
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="learn")
        self._busy = threading.Semaphore(workers * 4)  # bound the queue of waiting requests
        self._writes = threading.RLock()   # held by a calibration from its fetch to its last write
        self._queryables = [node.session.declare_queryable(e.key, lambda q, e=e, w=work: self._on_query(q, e, w))
                            for e, work in ((ACTIVITY, self._learn), (PLAN, self._learn_plan),
                                            (CALIBRATE, self._calibrate))]

    def _on_query(self, query: zenoh.Query, endpoint: Endpoint, work: Callable) -> None:
        """Decode and queue one request; every query that is not queued is answered with a named error."""
        try:
            if query.payload is None:
                raise schema.PayloadError(f"{endpoint.what}: a learn request needs a JSON payload")
            request = schema.decode(query.payload.to_bytes(), endpoint.request)
        except schema.PayloadError as exc:
            self.node.bad_input(endpoint.what, exc)
            reply_error(query, str(exc))
            return
        except Exception as exc:  # noqa: BLE001 - a query left unanswered waits out its client's timeout
            self.node.count("failed")
            log.exception("%s request not decoded", endpoint.what)
            reply_error(query, f"{endpoint.what}: internal error decoding the request: {exc!r}")
            return
        if not self._busy.acquire(blocking=False):
            self.node.count("busy")
            reply_error(query, "learner busy: too many requests waiting", label=request.label)
            return
        self.node.count("requests")
        # The query object stays alive in the worker, which answers and then drops it.
        self._pool.submit(self._serve, query, endpoint, request, work)

    def _serve(self, query: zenoh.Query, endpoint: Endpoint, request, work: Callable) -> None:
        """Answer ``work(request, start)``; a failure becomes an ``ok: false`` reply naming the problem."""
        start = time.perf_counter()
        try:
            reply(query, endpoint.key, schema.encode(work(request, start)))
        except (ValueError, TypeError, KeyError, client.ServiceError) as exc:
            self.node.count("failed")
            log.warning("learning %r failed: %s", request.label, exc)
            reply(query, endpoint.key, schema.encode(endpoint.reply(ok=False, label=request.label, error=str(exc),
                                                                    elapsed_s=time.perf_counter() - start)))
        except Exception as exc:
            self.node.count("failed")
            log.exception("learning %r crashed", request.label)
            reply_error(query, f"internal error: {exc!r}", label=request.label)
        finally:
            query.drop()  # sends the final response now rather than when the object is collected
            self._busy.release()

    # -- activities ----------------------------------------------------------------------
    def _learn(self, request: schema.LearnRequest, start: float) -> schema.LearnReply:
        demos = list(request.demos)
        docs = demos_to_dicts(demos, request.label)
        if request.append:
            stored = client.get_demos(self.node.session, request.label).demos
            demos = demos_from_dicts(list(stored), "library.demos") + demos
            docs = list(stored) + docs
        entry = TaskLibrary().learn_activity(request.label, demos, n_envs=request.n_envs, rng=request.seed,
                                             progress=self._progress(request))
        ack = self._store(entry, docs)
        out = schema.LearnReply(ok=True, label=request.label, n_demos=entry.n_demos,
                                relevant=tuple(relevant_names(entry)), features=str(entry.features),
                                revision=ack.revision, elapsed_s=time.perf_counter() - start)
        self.node.count("learned")
        log.info("learned %r from %d demos in %.2f s (revision %d)", request.label, len(demos),
                 out.elapsed_s, ack.revision)
        return out

    # -- plans ---------------------------------------------------------------------------
    def _learn_plan(self, request: schema.LearnPlanRequest, start: float) -> schema.LearnPlanReply:
        seed = secrets.randbelow(2 ** 31) if request.seed is None else request.seed
        self._stage(request, "fetch", 0, 1)
        library = self._library()
        self._stage(request, "fetch", 1, 1)
        self._stage(request, "learn", 0, 1)
        threshold = CONFIDENCE_THRESHOLD if request.threshold is None else request.threshold
        result = learn_plan(library, request.label, list(request.demos), validate=corrections_validator(request),
                            threshold=threshold, n_envs=request.n_envs, rng=seed)
        self._stage(request, "learn", 1, 1)
        for j in sorted(set(request.keyframes) | set(request.accept)):
            if result.trials[j].status == "accepted":
                log.info("plan %r: trial %d was above the threshold this time; its correction was not needed",
                         request.label, j)
        if result.pending:
            self.node.count("plans_pending")
            log.info("plan %r: trials %s need validation; nothing stored", request.label,
                     [t.trial for t in result.pending])
            return plan_reply(result, stored=False, seed=seed, revision=0, elapsed_s=time.perf_counter() - start)
        revision = self._store_plan(request, result, library)
        self.node.count("learned_plans")
        log.info("learned plan %r = %s from %d trials in %.2f s (revision %d)", request.label,
                 " -> ".join(result.sequence), len(request.demos), time.perf_counter() - start, revision)
        return plan_reply(result, stored=True, seed=seed, revision=revision, elapsed_s=time.perf_counter() - start)

    def _library(self) -> TaskLibrary:
        """The library service's entries (an unreadable one is counted and left out)."""
        try:
            entries = client.get_entries(self.node.session, timeout=STORE_TIMEOUT_S,
                                         on_bad=lambda label, exc: self.node.bad_input("task", f"{label}: {exc}"))
        except client.ServiceError as exc:
            raise client.ServiceError(f"{exc}; a plan is learned against the stored activities") from None
        return TaskLibrary(entries)

    def _store_plan(self, request: schema.LearnPlanRequest, result: PlanLearning, library: TaskLibrary) -> int:
        """Write the new activities (with their segments), then the plan (with its trials); the last revision."""
        demos = list(request.demos)
        segments = [split(demos[t.trial], t.keyframes) for t in result.trials]
        writes = [(lb, [segs[i] for segs in segments]) for i, lb in enumerate(result.sequence)
                  if lb in result.new_activities]
        writes.append((request.label, demos))
        revision = 0
        for n, (label, trajs) in enumerate(writes):
            self._stage(request, "store", n, len(writes))
            revision = self._store(library[label], demos_to_dicts(trajs, label)).revision
        self._stage(request, "store", len(writes), len(writes))
        return revision

    # -- the decision rule ---------------------------------------------------------------
    def _calibrate(self, request: schema.CalibrateRequest, start: float) -> schema.CalibrateReply:
        with self._writes:
            self._stage(request, "fetch", 0, 1)
            library = self._library()
            demos = {e.label: demos_from_dicts(list(client.get_demos(self.node.session, e.label).demos),
                                               f"library.{e.label}.demos") for e in library if not e.is_plan}
            self._stage(request, "fetch", 1, 1)
            if not any(len(ds) > 1 for ds in demos.values()):
                raise ValueError("library: calibration needs an activity with at least two stored demonstrations")
            runs = fold_runs(demos, self._fold_fit(request, demos), request.folds)
            calibrated = with_rule(library, calibrate(runs))
            revision = 0
            for n, entry in enumerate(calibrated):
                self._stage(request, "store", n, len(calibrated))
                revision = self._store(entry, []).revision   # no documents: the stored demonstrations stay
            self._stage(request, "store", len(calibrated), len(calibrated))
        rule = rule_of(calibrated)
        self.node.count("calibrated")
        log.info("calibrated %d entries from %d runs: margin %.3g, hold %g s, %g of the tube (revision %d)",
                 len(calibrated), len(runs), rule.margin, rule.hold, rule.progress, revision)
        return schema.CalibrateReply(ok=True, margin=rule.margin, hold=rule.hold, progress=rule.progress,
                                     labels=tuple(e.label for e in calibrated), runs=len(runs), revision=revision,
                                     elapsed_s=time.perf_counter() - start)

    def _fold_fit(self, request: schema.CalibrateRequest, demos: dict) -> Callable:
        """:func:`pft.decision.fold_runs`'s ``fit``: a fold's activities learned as a learn request would."""
        folds = min(request.folds, max(len(ds) for ds in demos.values()))   # fold_runs skips the empty ones
        done = [0]

        def fit(subset: dict) -> Callable:
            sub = TaskLibrary()
            for label, trajs in subset.items():
                sub.learn_activity(label, trajs, n_envs=request.n_envs, rng=request.seed)
            done[0] += 1
            self._stage(request, "learn", done[0], folds)
            return lambda state: Recognizer(sub, state)
        return fit

    # -- shared --------------------------------------------------------------------------
    def _store(self, entry: TaskEntry, docs: list[dict]) -> schema.Reply:
        with self._writes:
            return client.store_task(self.node.session, task_message(entry, docs), timeout=STORE_TIMEOUT_S)

    def _stage(self, request: schema.LearnPlanRequest | schema.CalibrateRequest, stage: str, done: int,
               total: int) -> None:
        if request.request is not None:
            self.node.session.put(keys.progress_key(request.request),
                                  schema.encode(schema.ProgressMessage(request.request, request.label, done, total,
                                                                       stage)))

    def _progress(self, request: schema.LearnRequest):
        if request.request is None:
            return None
        last = [0.0]

        def report(done: int, total: int) -> None:
            now = time.perf_counter()
            if done == total or now - last[0] >= PROGRESS_PERIOD_S:
                last[0] = now
                self._stage(request, "learn", int(done), int(total))
        return report

    def close(self) -> None:
        for queryable in self._queryables:
            queryable.undeclare()
        self._pool.shutdown(wait=False, cancel_futures=True)


def main(options: ZenohOptions | None = None, *, workers: int = DEFAULT_WORKERS, id: str | None = None) -> int:
    """Run the learner service until SIGINT/SIGTERM."""
    return run_service("learner", options, id, lambda node: LearnerService(node, workers=workers),
                       lambda node: f"learner {node.id} serving {keys.LEARN_ACTIVITY}, {keys.LEARN_PLAN} and "
                                    f"{keys.LEARN_CALIBRATE} with {workers} workers")


if __name__ == "__main__":
    _a = script_args(add_learner_args, __doc__)
    raise SystemExit(main(options_from_args(_a), workers=_a.workers, id=_a.id))
