"""Payloads of the library: ``pft/library/tasks/{label}[/demos]``, ``pft/library/write/{label}``, ``changed``."""

from __future__ import annotations

from typing import Any, ClassVar

import msgspec

from pft import Trajectory

from .base import Chunk, Count, Message, decode_demos


class TaskMessage(Message, frozen=True, omit_defaults=True):
    """A library entry on ``pft/library/tasks/{label}`` (reply to a get, or a put to store it).

    JSON ``{"v":1,"label","n_demos","subtasks":[...],"relevant":[...],"features":"table text",
    "revision":int,"updated":unix seconds,"entry_npz_b64": base64 of TaskEntry.to_bytes()}``.
    ``entry_npz_b64`` is left out of summaries (a get with parameter ``summary``).
    A put may carry ``"demos": [demo documents]`` (see :class:`DemosMessage`) to store with it.
    """

    what: ClassVar[str] = "task"
    label: Chunk
    entry: bytes | None = msgspec.field(default=None, name="entry_npz_b64")
    n_demos: Count = 0
    subtasks: tuple[str, ...] = ()
    relevant: tuple[str, ...] = ()
    features: str = ""
    revision: Count = 0
    updated: float = 0.0
    demos: tuple[dict[str, Any], ...] = ()


class DemosMessage(Message, frozen=True):
    """The stored demonstrations of a task, reply on ``pft/library/tasks/{label}/demos``.

    JSON ``{"v":1,"label","demos":[demo document, ...]}``; a demo document is the
    recording format's header fields plus ``"samples"`` (see :mod:`pft.recording`).
    """

    what: ClassVar[str] = "demos"
    label: Chunk
    demos: tuple[dict[str, Any], ...]

    def trajectories(self) -> list[Trajectory]:
        return decode_demos(self.demos, "demos.demos")


CHANGE_ACTIONS = ("put", "delete")


class ChangeNotice(Message, frozen=True):
    """Published on ``pft/library/changed`` after every committed write.

    ``{"v":1,"label":"pour","action":"put"|"delete","revision":12}``; ``revision``
    is the library's write counter (strictly increasing).
    """

    what: ClassVar[str] = "changed"
    label: str
    action: str
    revision: Count

    def __post_init__(self) -> None:
        if self.action not in CHANGE_ACTIONS:
            raise ValueError(f".action: expected 'put' or 'delete', got {self.action!r}")


class Ack(Message, frozen=True, omit_defaults=True):
    """Reply to a write query: ``{"v":1,"ok":true,"label","revision"}`` or ``{"v":1,"ok":false,"error"}``."""

    what: ClassVar[str] = "ack"
    ok: bool
    label: str = ""
    revision: Count = 0
    error: str = ""
