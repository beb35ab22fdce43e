"""What every payload shares (version tag, :func:`encode`, :func:`decode`, pft's objects in their JSON form, given
back as cached properties) and the payloads every service answers: replies, counters, its supervisor's report."""

from __future__ import annotations

import functools
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import msgspec
import numpy as np

from pft import codec
from pft.sample import Coordinate
from pft.tube_archive import TubeArchive

from ..keys import check_name

VERSION = 1
T = TypeVar("T")

Count = Annotated[int, msgspec.Meta(ge=0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


def numbers(n: int, item: Any = float) -> Any:
    """The type of a list of exactly ``n`` ``item``, its length checked by msgspec."""
    return Annotated[list[item], msgspec.Meta(min_length=n, max_length=n)]


Point = numbers(3, Coordinate)   # x, y, z within pft.sample's bound on coordinates


class Message(msgspec.Struct, frozen=True, tag_field="v", tag=VERSION):
    """Base of every payload; ``what`` prefixes its errors, ``chunks`` are fields that must be one key chunk,
    ``max_bytes`` bounds its JSON (README "Limits")."""

    what: ClassVar[str] = "payload"
    chunks: ClassVar[tuple[str, ...]] = ()
    max_bytes: ClassVar[int] = codec.MAX_PAYLOAD_BYTES

    def __post_init__(self) -> None:
        for name in self.chunks:
            if getattr(self, name) is not None:
                check_name(getattr(self, name), f".{name}")


class RobotMessage(Message, frozen=True):
    """Base of the payloads of one robot's topics ``pft/robots/{robot}/…``: ``robot`` first, one key chunk."""

    chunks: ClassVar[tuple[str, ...]] = ("robot",)
    robot: str


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, TubeArchive):
        return obj.document()
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


def _dec_hook(type_: type, obj: Any) -> Any:
    if type_ is TubeArchive:
        return TubeArchive.read(obj)
    raise NotImplementedError(f"no JSON form for {type_.__name__}")


def schema_hook(type_: type) -> dict[str, Any]:
    """The JSON schema of a tube for ``msgspec.json.schema(..., schema_hook=schema_hook)``."""
    if type_ is TubeArchive:
        return TubeArchive.JSON_SCHEMA
    raise NotImplementedError


_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)


def encode(obj: Any) -> bytes:
    """Compact JSON of a payload (or any JSON-able object); non-finite numbers become ``null``."""
    return _ENCODER.encode(obj)


@functools.cache
def decoder(type_: type) -> msgspec.json.Decoder:
    """The decoder of ``type_``, bound once (the recognizer decodes every state sample)."""
    return msgspec.json.Decoder(type_, dec_hook=_dec_hook)


def decode(data: Any, type_: type[T]) -> T:
    """Decode and validate JSON bytes/str/ZBytes as ``type_``; :class:`PayloadError` naming the field."""
    return codec.decode(data, decoder(type_), getattr(type_, "what", "payload"),
                        getattr(type_, "max_bytes", codec.MAX_PAYLOAD_BYTES))


class Reply(Message, frozen=True, kw_only=True, omit_defaults=True):
    """A service's answer to a query (the library's to a write as it stands, README "ack"; the learner's add fields):
    ``ok``, false with ``error`` (a sentence) on failure; ``label`` the task it concerns; ``revision`` the library's
    after it."""

    what: ClassVar[str] = "ack"
    ok: bool
    label: str = ""
    revision: Count = 0
    error: str = ""


class ErrorReply(Message, frozen=True, omit_defaults=True):
    """The error reply of any query: ``{"v":1,"error","label"}`` (``label`` when there is one; ``ok`` false)."""

    what: ClassVar[str] = "error"
    error: str
    ok: bool = False
    label: str = ""


class Stats(Message, frozen=True):
    """``{"v":1,"service","id","pid","uptime_s","counters":{name: count}}``: one service instance."""

    what: ClassVar[str] = "stats"
    service: str
    id: str
    pid: int
    uptime_s: float
    counters: dict[str, int] = {}


class ServiceState(msgspec.Struct, frozen=True):
    """One process a supervisor runs, ``running`` or ``restarting`` (``retry_in_s`` from now)."""

    name: str
    state: Literal["running", "restarting"]
    pid: Count = 0
    restarts: Count = 0
    last_error: str = ""
    retry_in_s: float = 0.0


class Supervision(Message, frozen=True):
    """The reply of ``pft/supervisor/{id}`` (README "supervisor"): the router and the services of one ``pft up``,
    failing ones too."""

    what: ClassVar[str] = "supervisor"
    id: str
    pid: Count
    services: tuple[ServiceState, ...] = ()
