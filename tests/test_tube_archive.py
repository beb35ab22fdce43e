"""pft.tube_archive: a FlowTube as ``{"npz_b64": ...}`` and back, without pickle."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest

from pft import FlowTube
from pft.tube_archive import TubeArchive


def _tube() -> FlowTube:
    mean = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    return FlowTube.from_moments(mean, np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)), [0.0, 0.5, 1.0], [0.1] * 3,
                                 n_dims=2, has_orientation=False, n_demos=4)


def test_document_round_trip():
    tube = _tube()
    doc = TubeArchive(tube).document()
    assert set(doc) == {"npz_b64"}
    back = TubeArchive.read(doc).tube
    np.testing.assert_array_equal(back.mean, tube.mean)
    np.testing.assert_array_equal(back.cov, tube.cov)
    assert (back.n_demos, back.n_dims, back.has_orientation) == (4, 2, False)


def _b64(**arrays) -> dict[str, str]:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return {"npz_b64": base64.b64encode(buf.getvalue()).decode()}


@pytest.mark.parametrize("doc, match", [
    ({"npz_b64": 3}, r"^\.npz_b64: expected base64 text"),
    ("text", r"^\.npz_b64: expected base64 text"),
    ({"npz_b64": "@@"}, r"^\.npz_b64: invalid base64"),
    ({"npz_b64": base64.b64encode(b"not a zip").decode()}, r"^\.npz_b64: not a valid npz archive"),
    (_b64(mean=np.zeros((3, 2))), r"^\.npz_b64: flow tube: missing fields"),
    (_b64(mean=np.array([{"a": 1}], dtype=object)), r"^\.npz_b64: not a valid npz archive"),   # pickled: refused
])
def test_bad_documents_name_the_field(doc, match):
    with pytest.raises(ValueError, match=match):
        TubeArchive.read(doc)
