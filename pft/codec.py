"""Typed JSON decoding with errors that name the field: msgspec's checks, pft's wording.

A payload type is a frozen ``msgspec.Struct``; msgspec checks the JSON types and
``Meta`` constraints, the Struct's ``__post_init__`` the meaning. Messages a
``__post_init__`` (or a ``dec_hook``) raises start with the field path relative
to the Struct (``".q: expected a unit quaternion"``, ``": expected ..."``), so
that :func:`decode` can prefix the path msgspec reports. The result is one
:class:`PayloadError` per bad payload, ``state.effector.q: expected 4 numbers, got 3``.

Before any parsing, :func:`decode` bounds what it reads: at most ``max_bytes``
bytes (:data:`MAX_PAYLOAD_BYTES` unless the caller says) and at most
:data:`MAX_DEPTH` nested lists/objects (msgspec and the stdlib recurse per level
and raise RecursionError on deep documents). Those rejections are
:class:`PayloadTooLarge` and :class:`PayloadTooDeep`, each with its own
:attr:`PayloadError.counter`.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any, Callable, TypeVar

import msgspec
import numpy as np

T = TypeVar("T")
Hook = Callable[[type, Any], Any] | None

_SEGMENT = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_TYPE_WORDS = {"float": "a number", "int": "an integer", "str": "a string", "bool": "true or false",
               "object": "a JSON object", "array": "a list", "null": "null", "bytes": "base64 text"}
_REWRITES = [
    (re.compile(r"Expected `([^`]+)`, got `(\w+)`"), lambda m: f"expected {_words(m[1])}, got {m[2]}"),
    (re.compile(r"Expected `str` of length >= 1"), lambda m: "expected a non-empty string"),
    (re.compile(r"Expected `array` of length >= 1"), lambda m: "expected a non-empty list"),
    (re.compile(r"Expected `(\w+)` (.+)"), lambda m: f"expected {_words(m[1])} {m[2]}"),
    (re.compile(r"Number out of range"), lambda m: "number out of range"),
    (re.compile(r"Invalid base64 encoded string"), lambda m: "invalid base64"),
    (re.compile(r"Invalid value (.+)"), lambda m: f"invalid value {m[1]}"),
]


MAX_PAYLOAD_BYTES = 1 << 20   # bytes of one payload, unless its type declares its own bound
MAX_BULK_BYTES = 128 << 20    # bytes of a payload carrying entries or demonstrations (its type says so)
MAX_DEPTH = 32                # nested JSON lists/objects; every pft payload nests far less

_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
_DEPTH = np.zeros(256, dtype=np.int8)
_DEPTH[[ord("["), ord("{")]], _DEPTH[[ord("]"), ord("}")]] = 1, -1


class PayloadError(ValueError):
    """A payload that does not follow its schema; the message names the field.

    ``counter`` is the suffix of the service counter a rejection goes to (``bad`` → ``bad_state``)."""

    counter = "bad"


class PayloadTooLarge(PayloadError):
    """A payload over its size bound, refused before decoding."""

    counter = "too_large"


class PayloadTooDeep(PayloadError):
    """A payload nested deeper than :data:`MAX_DEPTH`, refused before decoding."""

    counter = "too_deep"


def counter_name(what: str, error: Exception) -> str:
    """The counter a rejected ``what`` payload goes to: ``bad_state``, ``state_too_large``, ``state_too_deep``."""
    suffix = getattr(error, "counter", "bad")
    return f"bad_{what}" if suffix == "bad" else f"{what}_{suffix}"


def nesting_depth(data: bytes) -> int:
    """How deep lists/objects nest in JSON ``data`` (brackets inside strings not counted), without recursion."""
    steps = _DEPTH[np.frombuffer(_STRING.sub(b"", data), dtype=np.uint8)]
    return int(np.cumsum(steps, dtype=np.int64).max(initial=0))


def check_bounds(data: bytes, what: str, max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
    """:class:`PayloadTooLarge` over ``max_bytes`` bytes, :class:`PayloadTooDeep` over :data:`MAX_DEPTH` levels."""
    if len(data) > max_bytes:
        raise PayloadTooLarge(f"{what}: payload of {len(data)} bytes, over the limit of {max_bytes}")
    # the depth is at most the count of opening brackets: only documents with more are scanned
    if data.count(b"[") + data.count(b"{") > MAX_DEPTH and nesting_depth(data) > MAX_DEPTH:
        raise PayloadTooDeep(f"{what}: JSON nested deeper than {MAX_DEPTH} levels")


def _words(types: str) -> str:
    return " or ".join(_TYPE_WORDS.get(t, t) for t in types.split(" | "))


def _segments(path: str) -> list[str | int]:
    """``"$.objects[...].p"`` → ``["objects", "...", "p"]`` (indexes as int)."""
    return [m[1] if m[1] is not None else (int(m[2]) if m[2].isdigit() else m[2]) for m in _SEGMENT.finditer(path)]


def _render(segments: list[str | int]) -> str:
    return "".join(f"[{s}]" if isinstance(s, int) else f".{s}" for s in segments)


def _members(node: Any) -> list[Any]:
    """The types ``node`` (a ``msgspec.inspect`` type) may be: unions flattened, ``Meta`` unwrapped."""
    if isinstance(node, msgspec.inspect.Metadata):
        return _members(node.type)
    if isinstance(node, msgspec.inspect.UnionType):
        return [m for t in node.types for m in _members(t)]
    return [node]


def _children(node: Any, segment: str | int) -> list[Any]:
    """The types at ``segment`` inside ``node``: a Struct's field, a map's value, a list's item."""
    if isinstance(node, msgspec.inspect.StructType):
        return [f.type for f in node.fields if f.encode_name == segment]
    if isinstance(node, msgspec.inspect.DictType):
        return [node.value_type]
    return [node.item_type] if hasattr(node, "item_type") else []


def _allowed(type_: Any, segments: list[str | int]) -> list[Any]:
    """The values of the ``Literal`` at ``segments`` of ``type_``: msgspec's enum error does not list them."""
    nodes = _members(msgspec.inspect.type_info(type_))
    for segment in segments:
        nodes = [m for n in nodes for child in _children(n, segment) for m in _members(child)]
    return [v for n in nodes if isinstance(n, msgspec.inspect.LiteralType) for v in n.values]


def _message(text: str, segments: list[str | int], what: str, type_: Any) -> str:
    """pft's wording of one msgspec error ``text`` at ``segments`` of ``type_``."""
    where = what + _render(segments)
    missing = re.fullmatch(r"Object missing required field `(.+)`", text)
    if missing:
        return f"{where}.{missing[1]}: missing"
    enum = re.fullmatch(r"Invalid enum value (.+)", text)
    if enum:
        return f"{where}: expected one of {_allowed(type_, segments)}, got {enum[1]}"
    if text[:1] in ".[:":
        return where + text
    if segments == ["v"] and text.startswith("Invalid value"):   # "v" is the version tag of every payload
        return f"{where}: unsupported version {text[len('Invalid value '):]}"
    for pattern, rewrite in _REWRITES:
        m = pattern.fullmatch(text)
        if m:
            return f"{where}: {rewrite(m)}"
    return f"{where}: {text}"


def _with(doc: Any, segments: list[str | int], value: Any) -> Any:
    """``doc`` with the container at ``segments`` replaced by ``value`` (only the path is copied)."""
    if not segments:
        return value
    head, rest = segments[0], segments[1:]
    out = dict(doc) if isinstance(doc, dict) else list(doc)
    out[head] = _with(doc[head], rest, value)
    return out


def _locate(doc: Any, segments: list[str | int], text: str, check: Callable[[Any], str | None]) -> list[str | int]:
    """``segments`` with each ``...`` (a map key msgspec leaves out) replaced by the key at fault."""
    try:
        i = segments.index("...")
    except ValueError:
        return segments
    node = doc
    for s in segments[:i]:
        node = node[s]
    if isinstance(node, dict):
        for key, value in node.items():
            if check(_with(doc, segments[:i], {key: value})) == f"{text}|{_render(segments)}":
                return _locate(doc, [*segments[:i], key, *segments[i + 1:]], text, check)
    return segments


def _failure(exc: msgspec.ValidationError, doc: Any, type_: type, what: str, dec_hook: Hook) -> PayloadError:
    text, _, path = str(exc).partition(" - at `")
    segments = _segments(path.rstrip("`"))
    if "..." in segments and doc is not None:
        def check(candidate: Any) -> str | None:
            try:
                msgspec.convert(candidate, type_, dec_hook=dec_hook)
            except msgspec.ValidationError as again:
                t, _, p = str(again).partition(" - at `")
                return f"{t}|{_render(_segments(p.rstrip('`')))}"
            return None
        try:
            segments = _locate(doc, segments, text, check)
        except (KeyError, IndexError, TypeError):
            pass
    return PayloadError(_message(text, segments, what, type_))


def _check_finite(doc: Any, where: str) -> None:
    """Strict JSON has no NaN or infinity; documents read by the stdlib may: name the first one."""
    if type(doc) is float:
        if not math.isfinite(doc):
            raise PayloadError(f"{where}: expected a finite number, got {doc}")
    elif isinstance(doc, dict):
        for k, v in doc.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            _check_finite(v, f"{where}[{i}]")


def convert(doc: Any, type_: type[T], what: str, *, dec_hook: Hook = None) -> T:
    """``doc`` (parsed JSON: dicts, lists, numbers) as ``type_``; :class:`PayloadError` naming the field."""
    _check_finite(doc, what)
    try:
        return msgspec.convert(doc, type_, dec_hook=dec_hook)
    except msgspec.ValidationError as exc:
        raise _failure(exc, doc, type_, what, dec_hook) from None


def decode(data: Any, decoder: msgspec.json.Decoder, what: str, max_bytes: int = MAX_PAYLOAD_BYTES) -> Any:
    """JSON bytes/str (or anything with ``to_bytes``) through ``decoder``; :class:`PayloadError` naming the field.

    Size and depth are checked first (:func:`check_bounds`). NaN and Infinity (which
    Python clients write by default) fail msgspec's strict parse; the stdlib reads
    them so that the error names the field.
    """
    if hasattr(data, "to_bytes"):
        data = data.to_bytes()
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogatepass")
    elif not isinstance(data, bytes):
        data = bytes(data)
    check_bounds(data, what, max_bytes)
    try:
        return decoder.decode(data)
    except msgspec.ValidationError as exc:
        try:
            doc = msgspec.json.decode(data)
        except msgspec.DecodeError:
            doc = None
        raise _failure(exc, doc, decoder.type, what, decoder.dec_hook) from None
    except msgspec.DecodeError:
        pass
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError, TypeError, RecursionError) as exc:
        raise PayloadError(f"{what}: invalid JSON ({exc})") from None
    return convert(doc, decoder.type, what, dec_hook=decoder.dec_hook)
