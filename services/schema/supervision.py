"""What ``pft up``'s supervisor reports on ``pft/supervisor/{id}``: every process it manages, failing ones too."""

from __future__ import annotations

from typing import ClassVar

import msgspec

from .base import Count, Message

SERVICE_STATES = ("running", "restarting")


class ServiceState(msgspec.Struct, frozen=True):
    """One supervised process: ``state`` is one of :data:`SERVICE_STATES`; ``retry_in_s`` while restarting."""

    name: str
    state: str
    pid: Count = 0
    restarts: Count = 0
    last_error: str = ""
    retry_in_s: float = 0.0

    def __post_init__(self) -> None:
        if self.state not in SERVICE_STATES:
            raise ValueError(f".state: expected one of {list(SERVICE_STATES)}, got {self.state!r}")


class Supervision(Message, frozen=True):
    """The reply of ``pft/supervisor/{id}`` (README "supervisor"): the router and the services of one ``pft up``."""

    what: ClassVar[str] = "supervisor"
    id: str
    pid: Count
    services: tuple[ServiceState, ...] = ()
