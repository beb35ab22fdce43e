"""What the generators' variability parameters share: every one a finite value >= 0, all scaled together."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import TypeVar

import numpy as np

V = TypeVar("V", bound="Spreads")


@dataclass(frozen=True)
class Spreads:
    """Base of a generator's ``Variability`` dataclass; its ``dwell`` field (samples) stays an integer."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{type(self).__name__}.{f.name}: expected a finite value >= 0, got {value}")

    def capped(self, values: dict[str, float]) -> dict[str, float]:
        """The scaled float fields within their bounds (none here; probabilities in a subclass)."""
        return values

    def scaled(self: V, factor: float) -> V:
        """All parameters multiplied by ``factor`` (``dwell`` rounded); ``scaled(2)`` doubles variability."""
        factor = float(factor)
        if not np.isfinite(factor) or factor < 0:
            raise ValueError(f"factor: expected a finite value >= 0, got {factor}")
        values = {f.name: getattr(self, f.name) * factor for f in fields(self) if f.name != "dwell"}
        return replace(self, **self.capped(values), dwell=int(round(self.dwell * factor)))
