"""What every payload shares: the version tag, :func:`encode`, :func:`decode` and the codec of pft's types.

Every payload is a UTF-8 JSON object tagged ``"v": 1`` (a payload without
``"v"`` is read as this version). pft's objects travel in their JSON form: a
:class:`~pft.Trajectory` as a demo document of :mod:`pft.recording` (header
fields plus ``"samples"``), a :class:`~pft.State` as a :class:`~pft.sample.Sample`,
a :class:`~pft.FlowTube` as a :class:`Tube`; the Structs hold the JSON form (or
the wrapper) and give the objects as cached properties. Non-finite numbers are written as ``null``.
"""

from __future__ import annotations

import base64
import binascii
import io
from typing import Annotated, Any, ClassVar, TypeVar

import msgspec
import numpy as np

from pft import FlowTube
from pft import codec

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


class Tube:
    """A :class:`~pft.FlowTube` in its JSON form ``{"npz_b64": base64 of np.savez(**tube.to_arrays())}``.

    Not a Struct: wrapping is free, the archive is written by :func:`encode` and read
    (without pickle) by :func:`decode`, so a message of tubes costs nothing until it is sent.
    """

    __slots__ = ("tube",)

    def __init__(self, tube: FlowTube) -> None:
        self.tube = tube

    def document(self) -> dict[str, str]:
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in self.tube.to_arrays().items()})
        return {"npz_b64": base64.b64encode(buf.getvalue()).decode("ascii")}

    @classmethod
    def read(cls, obj: Any) -> "Tube":
        """Errors start with the path relative to the tube (``.npz_b64: invalid base64``)."""
        if not isinstance(obj, dict) or not isinstance(obj.get("npz_b64"), str):
            raise ValueError(f".npz_b64: expected base64 text in an object, got {obj!r:.40}")
        try:
            raw = base64.b64decode(obj["npz_b64"], validate=True)
            with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                arrays = {k: (z[k].item() if z[k].ndim == 0 else z[k]) for k in z.files}
        except binascii.Error as exc:
            raise ValueError(f".npz_b64: invalid base64 ({exc})") from None
        except (OSError, ValueError, EOFError) as exc:
            raise ValueError(f".npz_b64: not a valid npz archive ({exc})") from None
        try:
            return cls(FlowTube.from_arrays(arrays))
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f".npz_b64: {str(exc).strip(chr(39))}") from None


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, Tube):
        return obj.document()
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


def _dec_hook(type_: type, obj: Any) -> Any:
    if type_ is Tube:
        return Tube.read(obj)
    raise NotImplementedError(f"no JSON form for {type_.__name__}")


def schema_hook(type_: type) -> dict[str, Any]:
    """The JSON schema of :class:`Tube` for ``msgspec.json.schema(..., schema_hook=schema_hook)``."""
    if type_ is Tube:
        return {"type": "object", "properties": {"npz_b64": {"type": "string", "contentEncoding": "base64"}},
                "required": ["npz_b64"]}
    raise NotImplementedError


_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)
_DECODERS: dict[type, msgspec.json.Decoder] = {}


def encode(obj: Any) -> bytes:
    """Compact JSON of a payload (or any JSON-able object); non-finite numbers become ``null``."""
    return _ENCODER.encode(obj)


def decoder(type_: type) -> msgspec.json.Decoder:
    """The one decoder of ``type_`` (bound once: the recognizer decodes every state sample)."""
    dec = _DECODERS.get(type_)
    if dec is None:
        dec = _DECODERS.setdefault(type_, msgspec.json.Decoder(type_, dec_hook=_dec_hook))
    return dec


def decode(data: Any, type_: type[T]) -> T:
    """Decode and validate JSON bytes/str/ZBytes as ``type_``; :class:`PayloadError` naming the field."""
    return codec.decode(data, decoder(type_), getattr(type_, "what", "payload"))
