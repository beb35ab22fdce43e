"""Payloads every service answers: its counters on ``pft/stats/{service}/{id}`` and error replies."""

from __future__ import annotations

from typing import ClassVar

from .base import Message


class Stats(Message, frozen=True):
    """``{"v":1,"service","id","pid","uptime_s","counters":{name: count}}``: one service instance."""

    what: ClassVar[str] = "stats"
    service: str
    id: str
    pid: int
    uptime_s: float
    counters: dict[str, int] = {}


class ErrorReply(Message, frozen=True, omit_defaults=True):
    """The error reply of any query: ``{"v":1,"ok":false,"error","label"}`` (``label`` when there is one)."""

    what: ClassVar[str] = "error"
    error: str
    ok: bool = False
    label: str = ""
