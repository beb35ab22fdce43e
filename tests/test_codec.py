"""pft.codec: msgspec's typed decode with errors that name the field path, map keys included."""

from __future__ import annotations

import msgspec
import pytest

from pft.codec import PayloadError, convert, decode


class Leaf(msgspec.Struct, frozen=True):
    x: float
    tags: list[str] = []

    def __post_init__(self) -> None:
        if self.x < 0:
            raise ValueError(f".x: expected a non-negative number, got {self.x}")


class Doc(msgspec.Struct, frozen=True, tag_field="v", tag=1):
    leaves: dict[str, Leaf]
    rows: list[dict[str, Leaf]] = []
    n: int | None = None


DECODER = msgspec.json.Decoder(Doc)


@pytest.mark.parametrize("payload, match", [
    (b"{", r"doc: invalid JSON"),
    (b"[]", r"doc: expected a JSON object, got array"),
    (b'{"v": 2, "leaves": {}}', r"doc\.v: unsupported version 2"),
    (b"{}", r"doc\.leaves: missing"),
    (b'{"leaves": {"a": {"x": 1}, "b": {}}}', r"doc\.leaves\.b\.x: missing"),
    (b'{"leaves": {"a": {"x": 1}, "b": {"x": "1"}}}', r"doc\.leaves\.b\.x: expected a number, got str"),
    (b'{"leaves": {"a": {"x": -1}}}', r"doc\.leaves\.a\.x: expected a non-negative number, got -1"),
    (b'{"leaves": {}, "rows": [{}, {"k": {"x": 1, "tags": [1]}}]}', r"doc\.rows\[1\]\.k\.tags\[0\]: expected a string"),
    (b'{"leaves": {"a": {"x": NaN}}}', r"doc\.leaves\.a\.x: expected a finite number, got nan"),
    (b'{"leaves": {}, "n": 1.5}', r"doc\.n: expected an integer or null, got float"),
    (b'{"leaves": {"a": {"x": 1' + b"0" * 400 + b"}}}", r"doc\.leaves\.a\.x: number out of range"),
])
def test_errors_name_the_field(payload, match):
    with pytest.raises(PayloadError, match=match):
        decode(payload, DECODER, "doc")


def test_valid_documents_decode_and_convert():
    doc = decode(b'{"v": 1, "leaves": {"a": {"x": 1}}, "n": 3}', DECODER, "doc")
    assert doc == Doc({"a": Leaf(1.0)}, n=3)
    assert convert({"leaves": {"a": {"x": 2}}}, Doc, "doc").leaves["a"].x == 2.0
    with pytest.raises(PayloadError, match=r"doc\.leaves\.a\.x: expected a finite number, got inf"):
        convert({"leaves": {"a": {"x": float("inf")}}}, Doc, "doc")
