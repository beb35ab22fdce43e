"""Payloads of the learner: ``pft/learn/activity``, ``pft/learn/plan``, ``pft/learn/calibrate``,
``pft/learn/progress/{request}``."""

from __future__ import annotations

import functools
from typing import Annotated, Any, ClassVar, Literal

import msgspec

from pft import Trajectory, codec
from pft.recording import Demo, demo_of

from .base import Count, Fraction, Message, Reply

MAX_ENVS = 10_000   # environments pre-learned per request: beyond, one request would hold a worker for hours
Envs = Annotated[int, msgspec.Meta(ge=1, le=MAX_ENVS)]


class _Request(Message, frozen=True, kw_only=True, omit_defaults=True):
    """The options of every learner request: ``n_envs`` environments pre-learned per task, the ``seed``, and the
    ``request`` its progress is published under."""

    chunks: ClassVar[tuple[str, ...]] = ("request",)
    n_envs: Envs = 100
    seed: Count | None = None
    request: str | None = None


class _Learning(_Request, frozen=True, dict=True):
    """The fields both learn requests carry (README "learn")."""

    chunks: ClassVar[tuple[str, ...]] = ("label", "request")
    max_bytes: ClassVar[int] = codec.MAX_BULK_BYTES
    label: str
    documents: Annotated[tuple[Demo, ...], msgspec.Meta(min_length=1)] = msgspec.field(name="demos")

    @classmethod
    def of(cls, label: str, demos: tuple[Trajectory, ...] | list[Trajectory], **options: Any) -> Any:
        """The request to learn ``label`` from ``demos``; ``options`` are the optional fields."""
        return cls(label, tuple(demo_of(d, label=label) for d in demos), **options)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.demos   # noqa: B018 -- building them is the check

    @functools.cached_property
    def demos(self) -> tuple[Trajectory, ...]:
        return tuple(d.trajectory(f".demos[{i}]") for i, d in enumerate(self.documents))


class LearnRequest(_Learning, frozen=True):
    """Query payload on ``pft/learn/activity`` (README "learn")."""

    what: ClassVar[str] = "learn"
    append: bool = False


class LearnReply(Reply, frozen=True):
    """Reply of the learner on ``pft/learn/activity`` (README "learn")."""

    what: ClassVar[str] = "learned"
    n_demos: Count = 0
    relevant: tuple[str, ...] = ()
    features: str = ""
    elapsed_s: float = 0.0


class ProgressMessage(Message, frozen=True):
    """Progress of a learn request on ``pft/learn/progress/{request}`` (README "learn")."""

    what: ClassVar[str] = "progress"
    request: str
    label: str
    done: Count
    total: Count
    stage: str = "learn"


class LearnPlanRequest(_Learning, frozen=True):
    """Query payload on ``pft/learn/plan``: learn a plan from its trials (thesis Alg. 6.1; README "learn plan")."""

    what: ClassVar[str] = "learn_plan"
    threshold: Fraction | None = None
    keyframes: dict[int, tuple[int, ...]] = {}
    accept: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        from pft.plan.corrections import check_corrections   # pft.plan: only the learner needs it
        check_corrections(self.demos, self.keyframes, self.accept)


class PlanTrialMessage(msgspec.Struct, frozen=True):
    """How one trial of a plan was segmented, with what ``confidence`` (README "learn plan")."""

    trial: Count
    keyframes: tuple[int, ...]
    confidence: Fraction
    status: Literal["keyframed", "accepted", "validated", "corrected", "pending"]
    method: str = ""


class Votes(msgspec.Struct, frozen=True):
    """The vote of the keyframed trials: ``fractions`` has one row per segment, one column per label."""

    labels: tuple[str, ...] = ()
    fractions: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        if any(len(row) != len(self.labels) for row in self.fractions):
            raise ValueError(f".fractions: expected one row of {len(self.labels)} numbers per segment")


class LearnPlanReply(Reply, frozen=True):
    """Reply on ``pft/learn/plan`` (README "learn plan"); ``pending``, when not given, is computed from ``trials``."""

    what: ClassVar[str] = "learned_plan"
    stored: bool = False
    voted: tuple[str, ...] = ()
    sequence: tuple[str, ...] = ()
    new_activities: tuple[str, ...] = ()
    votes: Votes = Votes()
    trials: tuple[PlanTrialMessage, ...] = ()
    seed: Count | None = None
    elapsed_s: float = 0.0
    pending: list[int] | msgspec.UnsetType = msgspec.UNSET

    def __post_init__(self) -> None:
        pending = [t.trial for t in self.trials if t.status == "pending"]
        if self.pending is msgspec.UNSET:
            msgspec.structs.force_setattr(self, "pending", pending)
        elif self.pending != pending:
            raise ValueError(f".pending: {self.pending!r} disagrees with the trials' status ({pending})")


MAX_FOLDS = 100    # calibration folds: each relearns the whole library
Folds = Annotated[int, msgspec.Meta(ge=2, le=MAX_FOLDS)]


class CalibrateRequest(_Request, frozen=True):
    """Query payload on ``pft/learn/calibrate``: calibrate the library's decision rule from its stored
    demonstrations (:func:`pft.decision.calibrate_library`; README "learn calibrate")."""

    what: ClassVar[str] = "calibrate"
    label: ClassVar[str] = "library"   # what the learner's errors and progress name: the whole library
    folds: Folds = 5


class CalibrateReply(Reply, frozen=True):
    """Reply on ``pft/learn/calibrate`` (README "learn calibrate"): the rule stored in every entry."""

    what: ClassVar[str] = "calibrated"
    label: str = "library"
    margin: float = 0.0
    hold: float = 0.0
    progress: float = 0.0
    labels: tuple[str, ...] = ()
    runs: Count = 0
    elapsed_s: float = 0.0
