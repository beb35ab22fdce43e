"""The limits an execution is planned within (:class:`ExecutionLimits`): stiffness range, join horizon,
the tool's turning speed, obstacle clearance and the tube's bound. Every default of :mod:`pft.execute` is here."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class ExecutionLimits:
    """Bounds of an execution; units in each field's comment.

    The stiffness defaults sit inside a Barrett WAM's Cartesian impedance range (its
    host-side controller runs stiffer than ``k_max`` only for stiff position holds).
    """

    k_min: float = 100.0          # N/m, translational stiffness where the tube is widest
    k_max: float = 2000.0         # N/m, where it is narrowest
    kr_min: float = 2.0           # N·m/rad, rotational stiffness where the orientation spread is widest
    kr_max: float = 40.0          # N·m/rad, where it is narrowest
    blend_time: float = 0.5       # s, shortest horizon over which a join from the current pose decays
    max_angular_speed: float = 1.5  # rad/s the tool may turn at: half a WAM wrist joint's velocity limit
    clearance: float = 0.01       # m, distance kept between the effector's centre and an obstacle's surface
    margin: float = 0.005         # m, the optimizer aims this far beyond ``clearance``
    max_mahalanobis: float = 3.0  # the tube's bound: a planned path stays within this many standard deviations
    grid_steps: int = 200         # waypoints of the coarse grid obstacle avoidance optimizes on

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"limits.{f.name}: expected a finite positive number, got {value!r}")
        if self.k_min > self.k_max or self.kr_min > self.kr_max:
            raise ValueError(f"limits: expected k_min <= k_max and kr_min <= kr_max, got {self}")
        if int(self.grid_steps) != self.grid_steps or self.grid_steps < 4:
            raise ValueError(f"limits.grid_steps: expected an integer >= 4, got {self.grid_steps!r}")


DEFAULT_LIMITS = ExecutionLimits()
