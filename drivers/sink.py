"""Where driver output goes: the :class:`Sink` interface, an in-memory sink, and rate-limited logging.

Adapters call ``sink.state(t, P, Q, names, C, D)`` once per sample and
``sink.status(ok, detail)`` on changes and periodically.
:class:`drivers.publisher.ZenohSink` puts them on Zenoh; :class:`MemorySink`
keeps them in lists (tests, benchmarks).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Any, Mapping, Protocol

import numpy as np


class Sink(Protocol):
    def state(self, t: float, P: np.ndarray, Q: np.ndarray, names: tuple[str, ...],
              C: Mapping[str, float], D: Mapping[str, int]) -> None: ...

    def status(self, ok: bool, detail: Mapping[str, Any]) -> None: ...


class MemorySink:
    """Keeps every state as ``(t, P, Q, names, C, D)`` and every status as ``(ok, detail)``."""

    def __init__(self) -> None:
        self.states: list[tuple] = []
        self.statuses: list[tuple[bool, dict[str, Any]]] = []
        self._lock = threading.Lock()

    def state(self, t, P, Q, names, C, D) -> None:
        with self._lock:
            self.states.append((t, np.array(P), np.array(Q), tuple(names), dict(C), dict(D)))

    def sample(self, sample) -> None:
        """A whole :class:`~pft.sample.Sample`, kept as its state's ``(t, P, Q, names, C, D)``."""
        s = sample.to_state()
        self.state(s.t, s.P, s.Q, s.names, s.C, s.D)

    def status(self, ok, detail) -> None:
        with self._lock:
            self.statuses.append((bool(ok), dict(detail)))


class RateLimitedLog:
    """Logs the first event of each kind, then at most one line per ``interval`` seconds with a count of the rest."""

    def __init__(self, logger: logging.Logger, interval: float = 1.0):
        self.logger, self.interval = logger, interval
        self._last: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def warning(self, kind: str, message: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -np.inf) >= self.interval:
            extra = f" (+{self._suppressed[kind]} more since last report)" if self._suppressed[kind] else ""
            self.logger.warning(message + extra, *args)
            self._last[kind] = now
            self._suppressed[kind] = 0
        else:
            self._suppressed[kind] += 1
