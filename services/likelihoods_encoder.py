"""The recognizer's encoder of likelihoods payloads: the bytes of ``schema.encode(LikelihoodsMessage(...))``
written from its arrays, without building and checking the message (it runs once per state sample)."""

from __future__ import annotations

import functools
import re
from typing import Any, Callable

import msgspec
import numpy as np

from pft.decision import Decision
from pft.library import UNKNOWN

from .schema import LikelihoodsMessage, encode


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
    JSON of the :class:`~services.schema.LikelihoodsMessage` of the same values."""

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
