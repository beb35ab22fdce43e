"""Typed JSON decoding with errors that name the field: msgspec's checks, pft's wording.

A payload type is a frozen ``msgspec.Struct``; msgspec checks the JSON types and
``Meta`` constraints, the Struct's ``__post_init__`` the meaning. Messages a
``__post_init__`` (or a ``dec_hook``) raises start with the field path relative
to the Struct (``".q: expected a unit quaternion"``, ``": expected ..."``), so
that :func:`decode` can prefix the path msgspec reports. The result is one
:class:`PayloadError` per bad payload, ``state.effector.q: expected 4 numbers, got 3``.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any, Callable, TypeVar

import msgspec

T = TypeVar("T")
Hook = Callable[[type, Any], Any] | None

_SEGMENT = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")
_TYPE_WORDS = {"float": "a number", "int": "an integer", "str": "a string", "bool": "true or false",
               "object": "a JSON object", "array": "a list", "null": "null", "bytes": "base64 text"}
_REWRITES = [
    (re.compile(r"Expected `([^`]+)`, got `(\w+)`"), lambda m: f"expected {_words(m[1])}, got {m[2]}"),
    (re.compile(r"Expected `str` of length >= 1"), lambda m: "expected a non-empty string"),
    (re.compile(r"Expected `(\w+)` (.+)"), lambda m: f"expected {_words(m[1])} {m[2]}"),
    (re.compile(r"Number out of range"), lambda m: "number out of range"),
    (re.compile(r"Invalid base64 encoded string"), lambda m: "invalid base64"),
    (re.compile(r"Invalid value (.+)"), lambda m: f"invalid value {m[1]}"),
]


class PayloadError(ValueError):
    """A payload that does not follow its schema; the message names the field."""


def _words(types: str) -> str:
    return " or ".join(_TYPE_WORDS.get(t, t) for t in types.split(" | "))


def _segments(path: str) -> list[str | int]:
    """``"$.objects[...].p"`` → ``["objects", "...", "p"]`` (indexes as int)."""
    return [m[1] if m[1] is not None else (int(m[2]) if m[2].isdigit() else m[2]) for m in _SEGMENT.finditer(path)]


def _render(segments: list[str | int]) -> str:
    return "".join(f"[{s}]" if isinstance(s, int) else f".{s}" for s in segments)


def _message(text: str, segments: list[str | int], what: str) -> str:
    """pft's wording of one msgspec error ``text`` at ``segments``."""
    where = what + _render(segments)
    missing = re.fullmatch(r"Object missing required field `(.+)`", text)
    if missing:
        return f"{where}.{missing[1]}: missing"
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
    return PayloadError(_message(text, segments, what))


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


def decode(data: Any, decoder: msgspec.json.Decoder, what: str) -> Any:
    """JSON bytes/str (or anything with ``to_bytes``) through ``decoder``; :class:`PayloadError` naming the field.

    NaN and Infinity (which Python clients write by default) fail msgspec's strict
    parse; the stdlib reads them so that the error names the field.
    """
    if hasattr(data, "to_bytes"):
        data = data.to_bytes()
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
