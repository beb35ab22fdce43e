"""The decision rule of :mod:`pft.decision`: a log-likelihood margin held for a time.

Its own module so a library entry can store the rule calibrated for its library
(:class:`pft.entry.TaskEntry`'s ``decision``) without importing the recognizer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

HOLD_S = 0.2       # seconds a margin must hold: one glitching sample is not a decision


@dataclass(frozen=True)
class DecisionRule:
    """Safe once ``margin`` (log likelihood, ≥ 0) has held for ``hold`` seconds (≥ 0)."""

    margin: float
    hold: float = HOLD_S

    def __post_init__(self) -> None:
        for name in ("margin", "hold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"decision.{name}: expected a finite number >= 0, got {value!r}")

    def to_dict(self) -> dict[str, float]:
        return {"margin": float(self.margin), "hold": float(self.hold)}

    @classmethod
    def from_dict(cls, d: Any) -> "DecisionRule":
        """The rule of ``to_dict``'s mapping; names the field that is missing or wrong."""
        if not isinstance(d, Mapping) or set(d) != {"margin", "hold"}:
            raise ValueError(f"decision: expected a mapping with exactly 'margin' and 'hold', got {d!r}")
        return cls(d["margin"], d["hold"])


# for a library whose entries store no calibrated rule (files learned before it was stored)
DEFAULT_RULE = DecisionRule(margin=10.0, hold=0.5)
