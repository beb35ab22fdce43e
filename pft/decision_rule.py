"""The decision rule of :mod:`pft.decision`: a log-likelihood margin held over time and over progress.

Its own module so a library entry can store the rule calibrated for its library
(:class:`pft.entry.TaskEntry`'s ``decision``) without importing the recognizer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

HOLD_S = 0.2       # seconds a margin must hold: one glitching sample is not a decision
# share of the best label's tube its matched progress must advance while the margin holds: a margin
# reached on one stretch of a tube is evidence about that stretch only
HOLD_PROGRESS = 0.15
FIELDS = ("margin", "hold", "progress")


@dataclass(frozen=True)
class DecisionRule:
    """Safe once ``margin`` (log likelihood, ≥ 0) has held for ``hold`` seconds (≥ 0) while the best
    label's matched progress advanced by ``progress`` (share of its tube, 0..1)."""

    margin: float
    hold: float = HOLD_S
    progress: float = HOLD_PROGRESS

    def __post_init__(self) -> None:
        for name in FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"decision.{name}: expected a finite number >= 0, got {value!r}")
        if self.progress > 1:
            raise ValueError(f"decision.progress: expected a share of the tube in 0..1, got {self.progress!r}")

    def to_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in FIELDS}

    @classmethod
    def from_dict(cls, d: Any) -> "DecisionRule":
        """The rule of ``to_dict``'s mapping; names the field that is missing or wrong. A mapping without
        ``progress`` (files saved before it was stored) holds over :data:`HOLD_PROGRESS`, the stricter reading."""
        if not isinstance(d, Mapping) or not {"margin", "hold"} <= set(d) <= set(FIELDS):
            raise ValueError(f"decision: expected a mapping of 'margin', 'hold' and 'progress', got {d!r}")
        return cls(d["margin"], d["hold"], d.get("progress", HOLD_PROGRESS))


# for a library whose entries store no calibrated rule (files learned before it was stored)
DEFAULT_RULE = DecisionRule(margin=10.0, hold=0.5)
