"""The wire format held byte for byte: every payload in ``tests/data/wire_v1.txt`` decodes and encodes to itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pft import FlowTube, State
from services import schema

WIRE = Path(__file__).parent / "data" / "wire_v1.txt"


def _payloads() -> list[tuple[str, bytes]]:
    lines = WIRE.read_text(encoding="utf-8").splitlines()
    return [(name, data.encode()) for name, _, data in (line.partition(" ") for line in lines if line[:1] != "#")]


def test_the_file_covers_every_payload():
    assert {name for name, _ in _payloads()} == {t.__name__ for t in schema.PAYLOADS} - {"TubesMessage"}


@pytest.mark.parametrize("name, data", _payloads(), ids=lambda x: x if isinstance(x, str) else "")
def test_payload_encodes_to_the_same_bytes(name, data):
    assert schema.encode(schema.decode(data, getattr(schema, name))) == data


def test_tubes_payload_bytes():
    tube = FlowTube.from_moments(np.zeros((2, 2)), np.broadcast_to(np.eye(2), (2, 2, 2)), [0.0, 1.0], [0.1, 0.1],
                                 n_dims=2, has_orientation=False, n_demos=2)
    env = State(t=0.0, P=np.zeros((1, 2)), Q=np.array([[1.0, 0, 0, 0]]), names=("effector",))
    data = schema.encode(schema.TubesMessage.of("wam1", 3, {"pour": tube}, env))
    assert schema.encode(schema.decode(data, schema.TubesMessage)) == data
    npz = json.loads(data)["tubes"]["pour"]["npz_b64"]
    assert npz and data.replace(f'"npz_b64":"{npz}"'.encode(), b"") == (
        b'{"v":1,"robot":"wam1","episode":3,"environment":{"t":0.0,"effector":{"p":[0.0,0.0],"q":[1.0,0.0,0.0,0.0]}},'
        b'"tubes":{"pour":{}}}')
