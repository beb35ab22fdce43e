"""Payloads of the library: ``pft/library/tasks/{label}[/demos]``, ``pft/library/write/{label}``, ``changed``."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import msgspec

from pft import Trajectory, codec
from pft.recording import demos_from_dicts

from .base import Count, Message


class TaskMessage(Message, frozen=True, omit_defaults=True):
    """A library entry on ``pft/library/tasks/{label}`` (README "task"); ``entry`` is ``TaskEntry.to_bytes()``."""

    what: ClassVar[str] = "task"
    max_bytes: ClassVar[int] = codec.MAX_BULK_BYTES
    chunks: ClassVar[tuple[str, ...]] = ("label",)
    label: str
    entry: bytes | None = msgspec.field(default=None, name="entry_npz_b64")
    n_demos: Count = 0
    subtasks: tuple[str, ...] = ()
    relevant: tuple[str, ...] = ()
    features: str = ""
    revision: Count = 0
    updated: float = 0.0
    demos: tuple[dict[str, Any], ...] = ()


class DemosMessage(Message, frozen=True):
    """The stored demonstrations of a task (demo documents), reply on ``pft/library/tasks/{label}/demos``."""

    what: ClassVar[str] = "demos"
    max_bytes: ClassVar[int] = codec.MAX_BULK_BYTES
    chunks: ClassVar[tuple[str, ...]] = ("label",)
    label: str
    demos: tuple[dict[str, Any], ...]

    def trajectories(self) -> list[Trajectory]:
        return demos_from_dicts(self.demos, "demos.demos")


class ChangeNotice(Message, frozen=True):
    """Published on ``pft/library/changed`` after every committed write (README "changed")."""

    what: ClassVar[str] = "changed"
    label: str
    action: Literal["put", "delete"]
    revision: Count
