"""The learner service: demonstrations in on ``pft/learn/activity``, learned entries stored in the library.

A request (:class:`~services.schema.LearnRequest`) is a get with a JSON
payload holding the label and the demonstrations in the recording format's
per-sample schema. The query callback only decodes and queues it: learning
runs in a worker pool (``--workers``, default 2), so a long request never
blocks another. The worker calls ``TaskLibrary().learn_activity`` (with
``progress`` reported as :class:`~services.schema.ProgressMessage` on
``pft/learn/progress/{request}``, at most every 0.1 s), writes the entry and
its demonstrations through the library service (waiting for the library's
acknowledgement, i.e. the SQLite commit) and then replies
:class:`~services.schema.LearnReply` with the relevant motion variables.
With ``"append": true`` in the request the stored demonstrations of the label
are fetched from the library and learned together with the new ones.

The requester must give the get a timeout long enough for the learning
(``pft learn activity`` uses 300 s).
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh

from pft import TaskLibrary

from . import client, schema
from .library import relevant_names, task_message
from .args import add_learner_args
from .node import Node, reply, reply_error
from .session import ZenohOptions, options_from_args

log = logging.getLogger(__name__)

PROGRESS_PERIOD_S = 0.1
STORE_TIMEOUT_S = 30.0


class LearnerService:
    """The ``pft/learn/activity`` queryable and its worker pool."""

    def __init__(self, node: Node, *, workers: int = 2) -> None:
        self.node = node
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="learn")
        self._queryable = node.session.declare_queryable(schema.LEARN_ACTIVITY, self._on_query)
        self._busy = threading.Semaphore(workers * 4)  # bound the queue of waiting requests

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            if query.payload is None:
                raise schema.PayloadError("learn: a learn request needs a JSON payload")
            request = schema.LearnRequest.from_json(query.payload.to_bytes())
        except schema.PayloadError as exc:
            self.node.bad_input("learn", exc)
            reply_error(query, str(exc))
            return
        if not self._busy.acquire(blocking=False):
            reply_error(query, "learner busy: too many requests waiting", label=request.label)
            return
        self.node.count("requests")
        # The query object stays alive in the worker, which answers and then drops it.
        self._pool.submit(self._learn, query, request)

    def _learn(self, query: zenoh.Query, request: schema.LearnRequest) -> None:
        start = time.perf_counter()
        try:
            demos = list(request.demos)
            docs = schema.encode_demos(demos, request.label)
            if request.append:
                stored = client.get_demos(self.node.session, request.label).demos
                demos = schema.decode_demos(list(stored), "library.demos") + demos
                docs = list(stored) + docs
            entry = TaskLibrary().learn_activity(request.label, demos, n_envs=request.n_envs, rng=request.seed,
                                                 progress=self._progress(request))
            ack = client.store_task(self.node.session, task_message(entry, docs), timeout=STORE_TIMEOUT_S)
            out = schema.LearnReply(True, request.label, entry.n_demos, tuple(relevant_names(entry)),
                                    str(entry.features), ack.revision, time.perf_counter() - start)
            self.node.count("learned")
            log.info("learned %r from %d demos in %.2f s (revision %d)", request.label, len(demos),
                     out.elapsed_s, ack.revision)
            reply(query, schema.LEARN_ACTIVITY, out.to_json())
        except (ValueError, TypeError, KeyError, client.ServiceError) as exc:
            self.node.count("failed")
            log.warning("learning %r failed: %s", request.label, exc)
            reply(query, schema.LEARN_ACTIVITY,
                  schema.LearnReply(False, request.label, error=str(exc),
                                    elapsed_s=time.perf_counter() - start).to_json())
        except Exception as exc:
            self.node.count("failed")
            log.exception("learning %r crashed", request.label)
            reply_error(query, f"internal error: {exc!r}", label=request.label)
        finally:
            query.drop()  # sends the final response now rather than when the object is collected
            self._busy.release()

    def _progress(self, request: schema.LearnRequest):
        if request.request is None:
            return None
        key, session = schema.progress_key(request.request), self.node.session
        last = [0.0]

        def report(done: int, total: int) -> None:
            now = time.perf_counter()
            if done == total or now - last[0] >= PROGRESS_PERIOD_S:
                last[0] = now
                session.put(key, schema.ProgressMessage(request.request, request.label, int(done), int(total)).to_json())
        return report

    def close(self) -> None:
        self._queryable.undeclare()
        self._pool.shutdown(wait=False, cancel_futures=True)


def main(options: ZenohOptions | None = None, *, workers: int = 2, id: str | None = None) -> int:
    """Run the learner service until SIGINT/SIGTERM."""
    with Node("learner", options, id=id) as node:
        node.install_signal_handlers()
        service = LearnerService(node, workers=workers)
        node.announce()
        log.info("learner %s serving %s with %d workers", node.id, schema.LEARN_ACTIVITY, workers)
        node.wait()
        service.close()
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_learner_args(_p)
    _a = _p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    raise SystemExit(main(options_from_args(_a), workers=_a.workers, id=_a.id))
