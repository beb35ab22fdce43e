"""Client calls of the pft services, shared by the CLI, the services themselves and the tests.

Each function takes an open :class:`zenoh.Session` and speaks the payloads
of :mod:`services.schema`.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable

import msgspec
import zenoh

from pft import TaskEntry

from . import keys, schema

log = logging.getLogger(__name__)


ZENOH_TIMEOUT = "Timeout"  # payload of the error reply zenoh itself sends when a get times out


class ServiceError(RuntimeError):
    """A service answered with an error, or nobody answered in time."""


def _error_text(reply: zenoh.Reply) -> str:
    raw = reply.err.payload.to_bytes()
    try:
        return schema.decode(raw, schema.ErrorReply).error
    except schema.PayloadError:
        return raw.decode(errors="replace")


def query(session: zenoh.Session, selector: str, payload: bytes | None = None, *,
          timeout: float = 10.0) -> list[tuple[str, bytes]]:
    """All ``(key, payload)`` replies to ``selector``; :class:`ServiceError` on an error reply."""
    replies = session.get(selector, payload=payload, timeout=timeout,
                          consolidation=zenoh.ConsolidationMode.NONE)
    out = []
    for reply in replies:
        if reply.ok is not None:
            out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
            continue
        text = _error_text(reply)
        if text == ZENOH_TIMEOUT:
            break  # zenoh's own "no (more) replies in time": the caller decides whether that is an error
        raise ServiceError(f"{selector}: {text}")
    return out


def query_one(session: zenoh.Session, selector: str, payload: bytes | None = None, *,
              timeout: float = 10.0) -> bytes:
    """The first reply to ``selector``; :class:`ServiceError` when none comes within ``timeout``."""
    replies = query(session, selector, payload, timeout=timeout)
    if not replies:
        raise ServiceError(f"{selector}: no reply within {timeout:g} s (is the service running?)")
    return replies[0][1]


def list_tasks(session: zenoh.Session, *, summary: bool = True, timeout: float = 10.0) -> list[schema.TaskMessage]:
    """Every library entry, sorted by label; ``summary`` leaves the entry blobs out."""
    selector = keys.task_key(keys.ANY) + ("?summary=true" if summary else "")
    tasks = {}
    for _, data in query(session, selector, timeout=timeout):
        task = schema.decode(data, schema.TaskMessage)
        # Several library replicas may answer; keep the newest revision of each label.
        if task.label not in tasks or task.revision > tasks[task.label].revision:
            tasks[task.label] = task
    return [tasks[k] for k in sorted(tasks)]


def get_task(session: zenoh.Session, label: str, *, timeout: float = 10.0) -> schema.TaskMessage:
    return schema.decode(query_one(session, keys.task_key(label), timeout=timeout), schema.TaskMessage)


def get_demos(session: zenoh.Session, label: str, *, timeout: float = 10.0) -> schema.DemosMessage:
    return schema.decode(query_one(session, keys.demos_key(label), timeout=timeout), schema.DemosMessage)


def store_task(session: zenoh.Session, task: schema.TaskMessage, *, timeout: float = 10.0) -> schema.Reply:
    """Write ``task`` through the library and wait for its acknowledgement (sent after the commit)."""
    data = query_one(session, keys.write_key(task.label), schema.encode(task), timeout=timeout)
    ack = schema.decode(data, schema.Reply)
    if not ack.ok:
        raise ServiceError(f"library refused {task.label!r}: {ack.error}")
    return ack


def delete_task(session: zenoh.Session, label: str, *, timeout: float = 10.0) -> schema.Reply:
    """Remove ``label`` from the library (acknowledged)."""
    data = query_one(session, f"{keys.write_key(label)}?delete=true", b"{}", timeout=timeout)
    return schema.decode(data, schema.Reply)


def learn_activity(session: zenoh.Session, request: schema.LearnRequest, *, timeout: float = 300.0,
                   on_progress: Callable[[schema.ProgressMessage], Any] | None = None) -> schema.LearnReply:
    """Ask the learner to learn one activity; ``on_progress`` sees its progress messages."""
    return _ask_learner(session, keys.LEARN_ACTIVITY, request, schema.LearnReply, timeout, on_progress)


def alive(session: zenoh.Session, *, timeout: float = 2.0) -> list[tuple[str, str]]:
    """``(service, id)`` of every liveliness token under ``pft/alive``, sorted."""
    out = set()
    for reply in session.liveliness().get(keys.alive_all(), timeout=timeout):
        if reply.ok is not None:
            try:
                out.add(keys.alive_from_key(reply.ok.key_expr))
            except schema.PayloadError:
                continue
    return sorted(out)


def stats(session: zenoh.Session, service: str = "*", id: str = "*", *, timeout: float = 2.0) -> list[dict]:
    """The counters of every matching service instance."""
    selector = keys.stats_key(service, id)
    docs = []
    for _, data in query(session, selector, timeout=timeout):
        try:
            docs.append(msgspec.to_builtins(schema.decode(data, schema.Stats)))
        except schema.PayloadError as exc:
            log.warning("bad stats reply: %s", exc)
    return docs


def wait_for(session: zenoh.Session, service: str, *, timeout: float = 10.0) -> str:
    """Block until a ``service`` liveliness token appears; returns its id."""
    found = threading.Event()
    ids: list[str] = []

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            ids.append(keys.alive_from_key(sample.key_expr)[1])
            found.set()

    sub = session.liveliness().declare_subscriber(keys.alive_key(service, keys.ANY), on_token, history=True)
    try:
        if not found.wait(timeout):
            raise ServiceError(f"no {service} service came up within {timeout:g} s")
        return ids[0]
    finally:
        sub.undeclare()


def learn_plan(session: zenoh.Session, request: schema.LearnPlanRequest, *, timeout: float = 300.0,
               on_progress: Callable[[schema.ProgressMessage], Any] | None = None) -> schema.LearnPlanReply:
    """Ask the learner to learn a plan; the reply's ``pending`` trials need validation (nothing is stored
    then: re-send with ``keyframes``/``accept`` corrections and the reply's ``seed``)."""
    return _ask_learner(session, keys.LEARN_PLAN, request, schema.LearnPlanReply, timeout, on_progress)


def calibrate(session: zenoh.Session, request: schema.CalibrateRequest, *, timeout: float = 300.0,
              on_progress: Callable[[schema.ProgressMessage], Any] | None = None) -> schema.CalibrateReply:
    """Ask the learner to calibrate the library's decision rule from its stored demonstrations."""
    return _ask_learner(session, keys.LEARN_CALIBRATE, request, schema.CalibrateReply, timeout, on_progress)


def _ask_learner(session: zenoh.Session, key: str, request, answer: type, timeout: float,
                 on_progress: Callable[[schema.ProgressMessage], Any] | None):
    """Send ``request`` on ``key`` and decode the ``answer``; progress of ``request.request`` to ``on_progress``."""
    sub = None
    if on_progress is not None and request.request is not None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                on_progress(schema.decode(sample.payload.to_bytes(), schema.ProgressMessage))
            except schema.PayloadError as exc:
                log.warning("bad progress message: %s", exc)
        sub = session.declare_subscriber(keys.progress_key(request.request), on_sample)
    try:
        reply = schema.decode(query_one(session, key, schema.encode(request), timeout=timeout), answer)
    finally:
        if sub is not None:
            sub.undeclare()
    if not reply.ok:
        raise ServiceError(f"learner failed on {request.label!r}: {reply.error}")
    return reply


def get_entries(session: zenoh.Session, *, timeout: float = 10.0,
                on_bad: Callable[[str, Exception], Any] | None = None) -> list[TaskEntry]:
    """Every library entry decoded as a :class:`pft.TaskEntry`; ``on_bad(label, error)`` sees those that
    do not decode (left out). :class:`ServiceError` when nothing answered and no library is alive (an
    empty library answers nothing too, but then its liveliness token is there)."""
    tasks = list_tasks(session, summary=False, timeout=timeout)
    if not tasks and not any(service == "library" for service, _ in alive(session)):
        raise ServiceError("no library service answered")
    entries = []
    for task in tasks:
        try:
            entries.append(TaskEntry.from_bytes(task.entry))
        except (ValueError, TypeError, KeyError) as exc:
            if on_bad is not None:
                on_bad(task.label, exc)
    return entries


def execute(session: zenoh.Session, robot: str, request: schema.ExecuteRequest, *,
            timeout: float = 10.0) -> schema.ExecuteReply:
    """Ask the executor to run ``request`` on ``robot``; its summary, or :class:`ServiceError` naming the problem."""
    return schema.decode(query_one(session, keys.execute_key(robot), schema.encode(request), timeout=timeout),
                         schema.ExecuteReply)


def cancel(session: zenoh.Session, robot: str, *, timeout: float = 5.0) -> schema.ExecutionEvent:
    """Stop ``robot``'s running execution; the ``cancelled`` event, or :class:`ServiceError`."""
    return schema.decode(query_one(session, keys.cancel_key(robot), timeout=timeout), schema.ExecutionEvent)
