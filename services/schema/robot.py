"""Payloads of the robot topics: ``pft/robots/{robot}/state|status|episode|likelihoods|tubes|plan``."""

from __future__ import annotations

import functools
import math
from typing import Annotated, Any, ClassVar, Literal, Mapping, get_args

import msgspec
import numpy as np

from pft import FlowTube, State, codec
from pft.codec import PayloadError
from pft.sample import MAX_SAMPLE_BYTES, Sample
from pft.tube_archive import TubeArchive

from ..keys import check_name
from .base import VERSION, Count, Message, RobotMessage, decoder


class StateMessage(Sample, frozen=True, tag_field="v", tag=VERSION, kw_only=True):
    """One world-state sample on ``pft/robots/{robot}/state``: a :class:`~pft.sample.Sample` (README "state")."""

    what: ClassVar[str] = "state"
    max_bytes: ClassVar[int] = MAX_SAMPLE_BYTES
    robot: str | None = None
    seq: Annotated[int, msgspec.Meta(ge=0, le=MAX_SEQ)] = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.robot is not None:   # a Sample, not a Message: its chunk check is here
            check_name(self.robot, ".robot")

    @classmethod
    def from_state(cls, robot: str, seq: int, state: State, *, orientation: bool = True) -> "StateMessage":
        """The message of ``state``; ``orientation=False`` leaves out every ``"q"`` (planar worlds)."""
        s = Sample.from_state(state, orientation=orientation)
        return cls(s.t, s.effector, s.objects, s.C, s.D, robot=robot, seq=int(seq))


def decode_state(data: Any, *, robot: str | None = None) -> tuple[str, int, State]:
    """``(robot, seq, State)`` of a state payload, ``robot`` (from the key) where the payload has none."""
    msg = codec.decode(data, _STATE_DECODER, StateMessage.what, MAX_SAMPLE_BYTES)
    name = robot if msg.robot is None else msg.robot
    if name is None:
        raise PayloadError("state.robot: missing")
    return name, msg.seq, msg.to_state()


class StatusMessage(RobotMessage, frozen=True):
    """Driver health on ``pft/robots/{robot}/status`` (README "status")."""

    what: ClassVar[str] = "status"
    source: str
    t: float
    ok: bool
    detail: dict[str, Any] = {}


MAX_SEQ = 2 ** 53   # a state's sequence number: exact as a float, ages at 500 Hz
_STATE_DECODER = decoder(StateMessage)   # bound once: the cached lookup hashes the class on every sample

EpisodeCommand = Literal["start", "stop", "reset"]
EPISODE_COMMANDS: tuple[str, ...] = get_args(EpisodeCommand)


class EpisodeMessage(Message, frozen=True, kw_only=True):
    """An episode command on ``pft/robots/{robot}/episode`` (README "episode")."""

    what: ClassVar[str] = "episode"
    chunks: ClassVar[tuple[str, ...]] = ("robot",)
    robot: str | None = None
    command: EpisodeCommand
    t: float = 0.0


class _PerSample(RobotMessage, frozen=True):
    """The fields of every answer to one state sample: where and when it was taken."""

    episode: Count
    seq: Count
    t: float


class LikelihoodsMessage(_PerSample, frozen=True):
    """Recognition output for one state sample on ``pft/robots/{robot}/likelihoods`` (README "likelihoods")."""

    what: ClassVar[str] = "likelihoods"
    loglik: dict[str, float | None]
    best: str
    progress: dict[str, float]
    matched: dict[str, int]
    latency_s: float
    safe: bool = False              # the best label is safe to act on now (pft.decision)
    decided: str | None = None      # the episode's first safe label, None before it
    decided_t: float | None = None  # seconds of the episode when it was decided

    def __post_init__(self) -> None:
        if None in self.loglik.values():   # JSON has no -inf: null stands for it
            loglik = {k: -math.inf if v is None else v for k, v in self.loglik.items()}
            msgspec.structs.force_setattr(self, "loglik", loglik)


class TubesMessage(RobotMessage, frozen=True, dict=True):
    """The tubes of an episode on ``pft/robots/{robot}/tubes`` (README "tubes")."""

    what: ClassVar[str] = "tubes"
    max_bytes: ClassVar[int] = codec.MAX_BULK_BYTES
    episode: Count
    sample: Sample = msgspec.field(name="environment")
    archives: dict[str, TubeArchive] = msgspec.field(name="tubes")

    @classmethod
    def of(cls, robot: str, episode: int, tubes: Mapping[str, FlowTube], environment: State) -> "TubesMessage":
        return cls(robot, int(episode), Sample.from_state(environment),
                   {label: TubeArchive(t) for label, t in tubes.items()})

    @functools.cached_property
    def tubes(self) -> dict[str, FlowTube]:
        return {label: a.tube for label, a in self.archives.items()}

    @functools.cached_property
    def environment(self) -> State:
        return self.sample.to_state()


class PlanBeliefMessage(msgspec.Struct, frozen=True):
    """One plan in a :class:`PlanMessage`: :class:`pft.plan.online.PlanBelief`'s fields, arrays as lists."""

    probability: float
    activities: list[str]
    activity_probability: list[float]
    activity_progress: list[float]
    remaining_s: list[float]
    progress: float
    current: str
    next: str | None


class PlanMessage(_PerSample, frozen=True):
    """Plan recognition for one state sample on ``pft/robots/{robot}/plan`` (README "plan")."""

    what: ClassVar[str] = "plan"
    best: str
    unknown: float
    plans: dict[str, PlanBeliefMessage]

    @classmethod
    def of(cls, robot: str, episode: int, seq: int, t: float, result: Any) -> "PlanMessage":
        """The message of a :class:`pft.plan.online.PlanResult`."""
        plans = {lb: PlanBeliefMessage(**{k: np.asarray(v).tolist() if isinstance(v, (tuple, np.ndarray)) else v
                                          for k, v in vars(b).items()}) for lb, b in result.plans.items()}
        return cls(robot, int(episode), int(seq), float(t), result.best, result.unknown, plans)
