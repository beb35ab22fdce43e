"""Payloads of the robot topics: ``pft/robots/{robot}/state|status|episode|likelihoods|tubes|plan``."""

from __future__ import annotations

import functools
import math
import re
from typing import Annotated, Any, Callable, ClassVar, Mapping

import msgspec
import numpy as np

from pft import FlowTube, State, codec
from pft.codec import PayloadError
from pft.decision import Decision
from pft.library import UNKNOWN
from pft.sample import MAX_SAMPLE_BYTES, Sample
from pft.tube_archive import TubeArchive

from ..keys import check_name
from .base import VERSION, Count, Message, RobotMessage, decoder, encode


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

EPISODE_COMMANDS = ("start", "stop", "reset")


class EpisodeMessage(Message, frozen=True):
    """An episode command on ``pft/robots/{robot}/episode`` (README "episode")."""

    what: ClassVar[str] = "episode"
    chunks: ClassVar[tuple[str, ...]] = ("robot",)
    robot: str | None = None
    command: str | msgspec.UnsetType = msgspec.UNSET   # required; UNSET only so that robot can come first
    t: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.command is msgspec.UNSET:
            raise ValueError(".command: missing")
        if self.command not in EPISODE_COMMANDS:
            raise ValueError(f".command: expected one of {list(EPISODE_COMMANDS)}, got {self.command!r}")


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


def _unchecked(struct: type) -> type:
    """A Struct of ``struct``'s fields, names and tag that types and checks nothing: it encodes as ``struct`` does,
    and building one runs no ``__post_init__``."""
    config, fields = struct.__struct_config__, msgspec.structs.fields(struct)
    return msgspec.defstruct(struct.__name__, [(f.name, object) if f.required else (f.name, object, f.default)
                                               for f in fields],
                             rename={f.name: f.encode_name for f in fields}, tag_field=config.tag_field,
                             tag=config.tag, omit_defaults=config.omit_defaults, array_like=config.array_like,
                             gc=False)


_LIKELIHOODS = _unchecked(LikelihoodsMessage)
_UNNAMEABLE = re.compile(r'["\\\x00-\x1f]')   # msgspec takes no field name with these


@functools.lru_cache(maxsize=256)
def _row(keys: tuple[str, ...]) -> Callable[..., Any]:
    """``row(*values)``: what encodes as the JSON object ``{keys[i]: values[i]}``, a Struct named by ``keys`` (no
    dict built per sample), or a dict for keys msgspec cannot name a field."""
    if any(_UNNAMEABLE.search(k) for k in keys):
        return lambda *values: dict(zip(keys, values))
    names = [f"f{i}" for i in range(len(keys))]
    return msgspec.defstruct("Row", names, rename=dict(zip(names, keys)), gc=False)


class LikelihoodsEncoder:
    """Likelihoods payloads of one label order (``labels``, as in the recognizer's arrays), from its arrays: the
    JSON of the :class:`LikelihoodsMessage` of the same values."""

    def __init__(self, labels: tuple[str, ...] | list[str]) -> None:
        self.labels = tuple(labels)
        self._loglik, self._row = _row((*self.labels, UNKNOWN)), _row(self.labels)

    def encode(self, robot: str, episode: int, seq: int, t: float, ll: np.ndarray, unknown: float, best: str,
               n_star: np.ndarray, lengths: np.ndarray, latency_s: float, decision: Decision | None = None) -> bytes:
        """Payload of log likelihoods ``ll``, matched steps ``n_star`` and tube ``lengths``, each ``(n_labels,)``,
        and the ``decision`` state (none: not safe, undecided)."""
        row, matched = self._row, n_star.tolist()
        # in Python: numpy's per-call overhead on ten numbers costs more than the arithmetic
        progress = [(m + 1) / n for m, n in zip(matched, lengths.tolist())]
        return encode(_LIKELIHOODS(robot, episode, seq, t, self._loglik(*ll.tolist(), unknown), best, row(*progress),
                                   row(*matched), latency_s,
                                   *((decision.safe, decision.label, decision.t) if decision else ())))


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
