"""One world-state sample as JSON: the type shared by recording files and the ``state`` topic.

::

    {"t": 0.02,                                        # seconds, required
     "effector": {"p": [x, y, z], "q": [w, x, y, z]},  # required; "q" optional (identity),
                                                       #   optional "name" (default "effector")
     "objects": {"box": {"p": [...], "q": [...],       # optional, by name
                         "size": [0.1, 0.05, 0.05]}},  #   optional size, m (below)
     "C": {"force": 1.5},                              # optional continuous channels
     "D": {"gripper": 1}}                          # optional integer channels

Positions have 2 or 3 numbers (the same for every point), quaternions 4 numbers
[w, x, y, z] of unit norm (renormalized within ``QUATERNION_TOLERANCE``).
A point's optional ``size`` is 1 number, a sphere's radius, or 3, a box's half-extents along the
point's own axes (turned by its ``q``), in metres, finite and positive (execution avoids sized
objects; see :mod:`pft.trajectory`).
Unknown keys are ignored, so a live state message is a valid sample too.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from .trajectory import QUATERNION_TOLERANCE, State

_MAX_EXACT = 2 ** 53   # integers beyond this are not exact as floats
_IDENTITY_ROWS = np.tile([1.0, 0.0, 0.0, 0.0], (64, 1))
_IDENTITY_ROWS.setflags(write=False)

Numbers = Annotated[list[float], msgspec.Meta(description="2 or 3 coordinates (the same for every point)")]
Quaternion = Annotated[list[float], msgspec.Meta(description="unit quaternion [w, x, y, z]")]
Size = Annotated[list[float], msgspec.Meta(description="1 number (sphere radius) or 3 (box half-extents), m")]


class Pose(msgspec.Struct, frozen=True, gc=False, omit_defaults=True):
    """One point: position ``p`` (2 or 3 numbers), optional unit quaternion ``q`` [w, x, y, z], optional
    ``size`` (m, module docstring); :class:`Sample` checks them (one check per sample, not one per point:
    it runs on every live sample)."""

    p: Numbers
    q: Quaternion | None = None
    name: str | None = None   # the effector's name (default "effector"); ignored on objects
    size: Size | None = None


def _check_size(size: list[float], where: str) -> None:
    if len(size) not in (1, 3) or not all(math.isfinite(x) and x > 0 for x in size):
        raise ValueError(f"{where}: expected 1 (sphere radius) or 3 (box half-extents) finite positive numbers "
                         f"in m, got {size}")


def _check_quaternion(q: list[float], where: str) -> None:
    if len(q) != 4:
        raise ValueError(f"{where}: expected 4 numbers, got {len(q)}")
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"{where}: expected a unit quaternion [w, x, y, z], got norm {norm:.6g}")


class Sample(msgspec.Struct, frozen=True, gc=False, omit_defaults=True):
    """One world-state sample (see the module docstring); ``t`` in seconds."""

    t: float
    effector: Pose
    objects: dict[str, Pose] = {}
    C: dict[str, float] = {}
    D: dict[str, Annotated[int, msgspec.Meta(ge=-_MAX_EXACT, le=_MAX_EXACT)]] = {}

    def __post_init__(self) -> None:
        effector = self.effector
        n_dims = len(effector.p)
        if n_dims not in (2, 3):
            raise ValueError(f".effector.p: expected 2 or 3 numbers, got {n_dims}")
        if effector.q is not None:
            _check_quaternion(effector.q, ".effector.q")
        if effector.name == "":
            raise ValueError(".effector.name: expected a non-empty string")
        if effector.size is not None:
            _check_size(effector.size, ".effector.size")
        for name, pose in self.objects.items():
            if len(pose.p) != n_dims:
                raise ValueError(f".objects.{name}.p: expected {n_dims} numbers, got {len(pose.p)}")
            if pose.q is not None:
                _check_quaternion(pose.q, f".objects.{name}.q")
            if pose.size is not None:
                _check_size(pose.size, f".objects.{name}.size")
        if (effector.name or "effector") in self.objects or "" in self.objects:
            raise ValueError(f".objects: duplicate or empty point names in {[self.effector_name, *self.objects]}")
        if "" in self.C or "" in self.D:
            raise ValueError(f".{'C' if '' in self.C else 'D'}: channel names must be non-empty")

    @property
    def effector_name(self) -> str:
        return self.effector.name or "effector"

    @property
    def has_orientation(self) -> bool:
        """Whether any point carries an explicit ``q``."""
        return self.effector.q is not None or any(p.q is not None for p in self.objects.values())

    def to_state(self, names: tuple[str, ...] | None = None) -> State:
        """The :class:`State`: ``P (n_points, n_dims)``, ``Q (n_points, 4)`` read-only, points in the order
        of ``names`` (effector first; every object of ``names[1:]`` must be present and no other) or as sent."""
        objects = self.objects
        if names is None:
            order: tuple[str, ...] = tuple(objects)
            points = [self.effector, *objects.values()]
        else:
            order = tuple(names[1:])
            if len(order) != len(objects) or any(n not in objects for n in order):
                missing = [n for n in order if n not in objects]
                extra = [n for n in objects if n not in order]
                raise ValueError(f".objects: points {list(objects)} differ from {list(order)} "
                                 f"(missing {missing}, unexpected {extra})")
            points = [self.effector, *[objects[n] for n in order]]
        P = np.array([pt.p for pt in points])
        P.setflags(write=False)
        names = (self.effector_name, *order)
        sizes = {n: tuple(pt.size) for n, pt in zip(names, points) if pt.size is not None}
        return State(t=self.t, P=P, Q=_quaternions(points), names=names, C=self.C, D=self.D, sizes=sizes)

    @classmethod
    def from_state(cls, state: State, *, orientation: bool = True) -> "Sample":
        """The sample of ``state``; ``orientation=False`` leaves out every ``q`` (planar worlds)."""
        P, Q, sizes = state.P.tolist(), state.Q.tolist(), state.sizes
        poses = [Pose(P[i], Q[i] if orientation else None, None,
                      list(sizes[name]) if name in sizes else None) for i, name in enumerate(state.names)]
        if state.names[0] != "effector":
            poses[0] = Pose(P[0], poses[0].q, state.names[0], poses[0].size)
        return cls(float(state.t), poses[0], dict(zip(state.names[1:], poses[1:])),
                   {k: float(v) for k, v in state.C.items()}, {k: int(v) for k, v in state.D.items()})


def _quaternions(points: list[Pose]) -> np.ndarray:
    """``(n_points, 4)`` read-only unit quaternions, identity where a point has none."""
    quats = [pt.q for pt in points]
    if quats.count(None) == len(quats) and len(quats) <= len(_IDENTITY_ROWS):
        return _IDENTITY_ROWS[:len(quats)]
    Q = np.array([[1.0, 0.0, 0.0, 0.0] if q is None else q for q in quats])
    Q /= np.sqrt(np.einsum("ij,ij->i", Q, Q))[:, None]
    Q.setflags(write=False)
    return Q
