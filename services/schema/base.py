"""What every payload shares: the version tag, :func:`encode`, :func:`decode` and the codec of pft's types.

Every payload is a UTF-8 JSON object tagged ``"v": 1`` (a payload without
``"v"`` is read as this version). pft's objects travel in their JSON form: a
:class:`~pft.Trajectory` as a demo document of :mod:`pft.recording` (header
fields plus ``"samples"``), a :class:`~pft.State` as a :class:`~pft.sample.Sample`,
a :class:`~pft.FlowTube` as a :class:`~pft.tube_archive.TubeArchive`; the Structs
hold the JSON form (or the wrapper) and give the objects as cached properties. Non-finite numbers are written as ``null``.
"""

from __future__ import annotations

import functools
from typing import Annotated, Any, ClassVar, TypeVar

import msgspec
import numpy as np

from pft import codec
from pft.tube_archive import TubeArchive

from ..keys import check_name

VERSION = 1
T = TypeVar("T")

Count = Annotated[int, msgspec.Meta(ge=0)]


class Message(msgspec.Struct, frozen=True, tag_field="v", tag=VERSION):
    """Base of every payload; ``what`` prefixes its error messages, ``chunks`` names the fields that must
    be one key chunk (:func:`services.keys.check_name`) when set."""

    what: ClassVar[str] = "payload"
    chunks: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        for name in self.chunks:
            if getattr(self, name) is not None:
                check_name(getattr(self, name), f".{name}")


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
    return codec.decode(data, decoder(type_), getattr(type_, "what", "payload"))
