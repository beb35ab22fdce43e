"""A :class:`~pft.FlowTube` as a JSON document: ``{"npz_b64": base64 of np.savez(**tube.to_arrays())}``.

:class:`TubeArchive` wraps a tube for a typed JSON codec (a FlowTube is a
dataclass, which msgspec would otherwise encode field by field); wrapping is
free, the archive is written by :meth:`TubeArchive.document` when the message
is encoded and read back with ``allow_pickle=False``.
"""

from __future__ import annotations

import base64
import binascii
import io
from typing import Any, ClassVar

import numpy as np

from .tube import FlowTube


class TubeArchive:
    """One tube in its JSON form; :meth:`read` errors start with the path relative to the document
    (``.npz_b64: invalid base64``), so a decoder can prefix the field holding it."""

    __slots__ = ("tube",)
    JSON_SCHEMA: ClassVar[dict[str, Any]] = {
        "type": "object", "properties": {"npz_b64": {"type": "string", "contentEncoding": "base64"}},
        "required": ["npz_b64"]}

    def __init__(self, tube: FlowTube) -> None:
        self.tube = tube

    def document(self) -> dict[str, str]:
        """``{"npz_b64": ...}``: the tube's :meth:`~pft.FlowTube.to_arrays` in one npz archive."""
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in self.tube.to_arrays().items()})
        return {"npz_b64": base64.b64encode(buf.getvalue()).decode("ascii")}

    @classmethod
    def read(cls, doc: Any) -> "TubeArchive":
        """The archive of a document written by :meth:`document`; ``ValueError`` naming ``.npz_b64``."""
        if not isinstance(doc, dict) or not isinstance(doc.get("npz_b64"), str):
            raise ValueError(f".npz_b64: expected base64 text in an object, got {doc!r:.40}")
        try:
            raw = base64.b64decode(doc["npz_b64"], validate=True)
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
