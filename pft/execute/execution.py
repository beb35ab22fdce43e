"""An execution: the time-parametrized path a robot follows, sample by sample, and its feasibility report.

Every array has one row per controller sample: ``t (T,)`` s since the execution's start, ``p (T, 3)``
m, ``q (T, 4)`` [w, x, y, z] sign-continuous, ``velocity (T, 3)`` m/s, ``cov (T, 3, 3)`` m² (the tube's
position covariance there), ``stiffness (T, 3, 3)`` N/m, ``rotational_stiffness (T, 3)`` N·m/rad about
the effector's axes, ``tube_step (T,)`` the tube step each sample stands for and ``tube_time (T,)`` s the
tube's time there (the demonstrations' timing, slowed where the robot cannot follow it), and each discrete
channel ``(T,)`` int by name. :meth:`Execution.setpoint` gives the fields of one
``services.schema.CommandMessage`` (``robot``, ``execution``, ``seq`` and ``mode`` are the caller's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import numpy as np

from .._validate import as_float_array, check_finite, check_shape
from ..geometry import unit_quaternions
from ..trajectory import State

GRIPPER = "gripper"   # the discrete channel a setpoint's ``gripper`` field carries


@dataclass(frozen=True)
class Current:
    """The robot's effector now: ``p (3,)`` m, ``velocity (3,)`` m/s, ``q (4,)`` [w, x, y, z] or None."""

    p: np.ndarray
    velocity: np.ndarray
    q: np.ndarray | None = None

    @classmethod
    def of(cls, current: Any) -> "Current":
        """A validated :class:`Current` from a Current or a :class:`pft.State` (its effector, at rest)."""
        if isinstance(current, State):
            if current.n_dims != 3:
                raise ValueError(f"current: expected a 3-D state, got n_dims={current.n_dims}")
            return cls(np.asarray(current.P[0], float), np.zeros(3), np.asarray(current.Q[0], float))
        if not isinstance(current, Current):
            raise TypeError(f"current: expected a pft.execute.Current or a pft.State, got {type(current).__name__}")
        p = as_float_array(current.p, "current.p")
        v = as_float_array(current.velocity, "current.velocity")
        for arr, name in ((p, "current.p"), (v, "current.velocity")):
            check_shape(arr, (3,), name)
            check_finite(arr, name)
        q = None
        if current.q is not None:
            q = as_float_array(current.q, "current.q")
            check_shape(q, (4,), "current.q")
            check_finite(q, "current.q")
            q = unit_quaternions(q, "current.q")
        return cls(p, v, q)


@dataclass(frozen=True)
class Report:
    """Feasibility of an execution.

    ``collision_free``: every sample keeps ``limits.clearance`` from every obstacle's surface while the
    path stays in the tube (``max_mahalanobis <= limits.max_mahalanobis``); when it is False the path
    is not to be run. ``min_clearance`` m, the smallest distance from the effector's centre to an
    obstacle's surface (inf without obstacles). ``max_mahalanobis``: the largest Mahalanobis distance of
    a position to the tube after the join (``join_time`` s, during which the path leaves the current
    pose for the tube). ``avoided``: whether the path was bent around obstacles. ``grasp_mahalanobis``:
    the Mahalanobis distance from the tube of the object a grasp in mid-motion closes on (0 without one);
    above the tube's bound the bend onto it cannot stay inside (:mod:`pft.execute.grasp`).
    """

    collision_free: bool
    min_clearance: float
    max_mahalanobis: float
    join_time: float
    avoided: bool = False
    grasp_mahalanobis: float = 0.0


@dataclass(frozen=True, eq=False)
class Execution:
    """A planned execution (see the module docstring for the arrays' shapes and units)."""

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    velocity: np.ndarray
    channels: Mapping[str, np.ndarray]
    cov: np.ndarray
    stiffness: np.ndarray
    rotational_stiffness: np.ndarray
    tube_step: np.ndarray
    report: Report
    rate_hz: float
    tube_time: np.ndarray

    def __post_init__(self) -> None:
        arrays = (self.t, self.p, self.q, self.velocity, self.cov, self.stiffness, self.rotational_stiffness,
                  self.tube_step, self.tube_time, *self.channels.values())
        for arr in arrays:
            arr.setflags(write=False)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        """Seconds from the first sample to the last."""
        return float(self.t[-1])

    def setpoint(self, i: int) -> dict[str, Any]:
        """The ``CommandMessage`` fields of sample ``i``: ``t``, ``p``, ``q``, ``velocity``, ``stiffness``
        (9 numbers, row-major), ``rotational_stiffness`` and ``gripper`` (None without a gripper channel)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"setpoint index {i} out of range for {len(self)} samples")
        gripper = self.channels.get(GRIPPER)
        return {"t": float(self.t[i]), "p": self.p[i].tolist(), "q": self.q[i].tolist(),
                "velocity": self.velocity[i].tolist(), "stiffness": self.stiffness[i].ravel().tolist(),
                "rotational_stiffness": self.rotational_stiffness[i].tolist(),
                "gripper": None if gripper is None else int(gripper[i])}

    def setpoints(self) -> Iterator[dict[str, Any]]:
        """:meth:`setpoint` of every sample, in order."""
        for i in range(len(self)):
            yield self.setpoint(i)

    def sample_at(self, t: float) -> int:
        """The sample due at ``t`` s since the start (the last at or before it; clamped)."""
        if not math.isfinite(t):
            raise ValueError(f"t: expected a finite time in s, got {t}")
        return int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self) - 1))
