"""What every service process shares: its Zenoh session, liveliness token, counters and shutdown.

A :class:`Node` opens the session, declares ``pft/alive/{service}/{id}``
(``id`` defaults to the session's Zenoh id) once :meth:`Node.announce` says
the service is ready, and a queryable
``pft/stats/{service}/{id}`` that answers ``{"v":1,"service","id","pid","counters":{...}}``
(what ``pft status`` shows and the tests read to check bad input is counted).
SIGINT/SIGTERM set :attr:`Node.stop`; :meth:`Node.wait` blocks until then.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections import Counter
from typing import Any, Callable

import msgspec
import zenoh

from pft import codec

from . import keys, schema
from .session import ZenohOptions, open_session

log = logging.getLogger(__name__)

PARENT_ENV = "PFT_SUPERVISOR_PID"  # set by ``pft up`` for its children
WARN_PERIOD_S = 5.0   # at most one warning per reason (and robot) in this period


class Node:
    """One service's session and bookkeeping.

    Parameters
    ----------
    service : str
        ``library``, ``learner``, ``recognizer`` …
    options : ZenohOptions
        Connection settings.
    id : str, optional
        Instance id of the liveliness token; default the Zenoh session id.
    """

    def __init__(self, service: str, options: ZenohOptions | None = None, *, id: str | None = None) -> None:
        self.service = keys.check_name(service, "service")
        self.session = open_session(options)
        self.id = keys.check_name(id or str(self.session.zid()), "id")
        self.counters: Counter[str] = Counter()
        self.stop = threading.Event()
        self.started = time.time()
        self._stats = self.session.declare_queryable(keys.stats_key(self.service, self.id), self._on_stats)
        self._token = None
        self._warned: dict[str, tuple[float, int]] = {}   # counter → (last warning, its count then)

    def announce(self) -> None:
        """Declare the liveliness token; call it once the service's subscriptions are in place."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(keys.alive_key(self.service, self.id))

    def count(self, what: str, n: int = 1) -> None:
        self.counters[what] += n

    def bad_input(self, what: str, error: Exception | str, where: str = "") -> None:
        """Count a payload that failed validation under its reason's name (:func:`pft.codec.counter_name`:
        ``bad_state``, ``state_too_large`` …) and log it (``where`` it came from first), at most once per
        reason in WARN_PERIOD_S."""
        name = codec.counter_name(what, error) if isinstance(error, Exception) else f"bad_{what}"
        error = f"{where}: {error}" if where else error
        self.counters[name] += 1
        now, count = time.monotonic(), self.counters[name]
        last, then = self._warned.get(name, (-WARN_PERIOD_S, 0))
        if now - last >= WARN_PERIOD_S:
            self._warned[name] = (now, count)
            more = f" ({count - then - 1} more since the last warning)" if count - then > 1 else ""
            log.warning("%s: rejected %s payload: %s%s", self.service, what, error, more)

    def stats(self) -> dict[str, Any]:
        return msgspec.to_builtins(schema.Stats(self.service, self.id, os.getpid(), time.time() - self.started,
                                                dict(self.counters)))

    def _on_stats(self, query: zenoh.Query) -> None:
        # its own key, not the wildcard asked for: the access rules allow a service to answer only its own
        query.reply(keys.stats_key(self.service, self.id), schema.encode(self.stats()))

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM stop the node (main thread only)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.stop.set())

    def wait(self, timeout: float | None = None) -> bool:
        """Block until stopped (or ``timeout``); a child of ``pft up`` also stops when its supervisor dies."""
        parent = os.environ.get(PARENT_ENV)
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.stop.wait(0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))):
            if parent and os.getppid() != int(parent):
                log.warning("%s: supervisor %s is gone; stopping", self.service, parent)
                self.stop.set()
            if deadline is not None and time.monotonic() >= deadline:
                break
        return self.stop.is_set()

    def close(self) -> None:
        self.stop.set()
        for entity in (self._token, self._stats):
            if entity is None:
                continue
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
        self.session.close()

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def reply(query: zenoh.Query, key: Any, payload: bytes) -> None:
    """Reply to ``query``; a requester that already went away is not an error."""
    try:
        query.reply(key, payload)
    except zenoh.ZError as exc:
        log.info("reply to %s dropped: %s", query.key_expr, exc)


def reply_error(query: zenoh.Query, message: str, **fields: Any) -> None:
    """An error reply ``{"v":1,"ok":false,"error":message,...}``."""
    try:
        query.reply_err(schema.encode(schema.ErrorReply(message, **fields)))
    except zenoh.ZError as exc:
        log.info("error reply to %s dropped: %s", query.key_expr, exc)


def run_service(name: str, options: ZenohOptions | None, id: str | None, start: Callable[[Node], Any],
                describe: Callable[[Node], str]) -> int:
    """One service process until SIGINT/SIGTERM: ``start(node)`` declares the service (an object with
    ``close()``), the token is announced, ``describe(node)`` is logged, and the service is closed at the end."""
    with Node(name, options, id=id) as node:
        node.install_signal_handlers()
        service = start(node)
        node.announce()
        log.info("%s", describe(node))
        node.wait()
        service.close()
    return 0
