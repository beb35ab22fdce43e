"""Payloads of the executor's topics: ``pft/robots/{robot}/offer|execute|cancel|execution`` (README "offer" …)."""

from __future__ import annotations

from typing import ClassVar, Literal

import msgspec

from pft.sample import Size, check_size

from .base import Count, Message, Point, RobotMessage


class OfferMessage(RobotMessage, frozen=True):
    """An offer to finish a task on ``pft/robots/{robot}/offer``; ``active`` false withdraws it.

    ``probability`` the label's posterior, ``margin`` its lead over the second label, ``progress`` 0–1,
    ``matched`` the matched tube step, ``t`` and ``since`` sample times (s) of this update and of the offer's start.
    """

    what: ClassVar[str] = "offer"
    episode: Count
    t: float
    label: str
    active: bool = True
    probability: float = 0.0
    margin: float = 0.0
    progress: float = 0.0
    matched: Count = 0
    since: float = 0.0


class Obstacle(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A sphere (``size`` = [radius]) or a box (``size`` = 3 half-extents) at ``p``, metres."""

    p: Point
    size: Size
    name: str = "obstacle"

    def __post_init__(self) -> None:
        check_size(self.size, ".size")


class ExecuteRequest(Message, frozen=True, forbid_unknown_fields=True):
    """The payload of ``get pft/robots/{robot}/execute``: run ``label`` (none: accept the current offer).

    ``from``: ``now`` joins the tube at the recognizer's matched step from the robot's current pose, ``start``
    runs it from step 0; ``bindings`` maps a learned object to the scene object to use in its place;
    ``mirror`` runs it on the other arm (mirrored about the x–z plane); ``obstacles`` are avoided inside the tube
    beside every object of the scene that has a ``size`` and is not one of the task's.
    """

    what: ClassVar[str] = "execute"
    label: str | None = None
    start_from: Literal["now", "start"] = msgspec.field(default="now", name="from")
    bindings: dict[str, str] = {}
    mirror: bool = False
    obstacles: list[Obstacle] = []


class ExecuteReply(RobotMessage, frozen=True):
    """The answer to an execute query: the execution's summary.

    ``execution`` numbers it (its setpoints carry it); ``from_step`` the tube step it starts at; ``n_setpoints``
    at ``rate_hz`` over ``duration_s``; ``collision_free`` whether the path clears every obstacle inside the tube
    (Mahalanobis ≤ 3), ``max_mahalanobis`` its deepest excursion; ``plan_s`` the planning time (s).
    """

    what: ClassVar[str] = "execute reply"
    execution: Count
    label: str
    from_step: Count
    n_setpoints: Count
    rate_hz: float
    duration_s: float
    collision_free: bool
    max_mahalanobis: float
    plan_s: float
    ok: bool = True


class ExecutionEvent(RobotMessage, frozen=True):
    """What happened to an execution, on ``pft/robots/{robot}/execution``.

    ``event``: started, done, cancelled, stopped_by_operator (the operator pushed the arm out of the tube),
    failed; ``step`` of ``n_setpoints`` sent so far; ``detail`` a sentence for people.
    """

    what: ClassVar[str] = "execution"
    execution: Count
    label: str
    event: Literal["started", "done", "cancelled", "stopped_by_operator", "failed"]
    t: float
    step: Count = 0
    n_setpoints: Count = 0
    detail: str = ""
