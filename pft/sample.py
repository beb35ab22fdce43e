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

Every number has a range (README "Limits"): coordinates within
±:data:`MAX_COORDINATE` position units, ``t`` within ±:data:`MAX_TIME` s,
C values within ±:data:`MAX_CONTINUOUS`, D values within ±:data:`MAX_DISCRETE`;
at most :data:`MAX_POINTS` objects and :data:`MAX_CHANNELS` channels of each kind,
names of at most :data:`MAX_NAME` characters, at most :data:`MAX_SAMPLE_BYTES` bytes of JSON. Squares of in-range numbers stay
far from float overflow, which keeps every log likelihood finite.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from .geometry import QUATERNION_TOLERANCE
from .trajectory import State

MAX_COORDINATE = 1e6       # position units: a kilometre in metres, a metre in micrometres
MAX_TIME = 1e10            # seconds: unix time for the next centuries
MAX_CONTINUOUS = 1e9       # a C channel's value
MAX_DISCRETE = 2 ** 31 - 1   # a D channel's value (a category)
MAX_POINTS = 64            # objects in one sample
MAX_CHANNELS = 64          # C channels, and D channels, in one sample
MAX_NAME = 128             # characters of a point or channel name
MAX_SAMPLE_BYTES = 64 * 1024   # bytes of one state payload
_IDENTITY_ROWS = np.tile([1.0, 0.0, 0.0, 0.0], (64, 1))
_IDENTITY_ROWS.setflags(write=False)
_IDENTITIES = tuple(_IDENTITY_ROWS[:n] for n in range(len(_IDENTITY_ROWS) + 1))   # one read-only view per count

Coordinate = Annotated[float, msgspec.Meta(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Numbers = Annotated[list[Coordinate], msgspec.Meta(max_length=3,
                                                   description="2 or 3 coordinates (the same for every point)")]
Quaternion = Annotated[list[Annotated[float, msgspec.Meta(ge=-2.0, le=2.0)]],
                       msgspec.Meta(max_length=4, description="unit quaternion [w, x, y, z]")]
Name = Annotated[str, msgspec.Meta(max_length=MAX_NAME)]
Seconds = Annotated[float, msgspec.Meta(ge=-MAX_TIME, le=MAX_TIME)]
# no max_length: the check in Sample names the object (msgspec's path stops at the dict)
Size = Annotated[list[Coordinate], msgspec.Meta(description="1 number (sphere radius) or 3 (box half-extents), m")]


class Pose(msgspec.Struct, frozen=True, gc=False, omit_defaults=True):
    """One point: position ``p`` (2 or 3 numbers), optional unit quaternion ``q`` [w, x, y, z], optional
    ``size`` (m, module docstring); :class:`Sample` checks them (one check per sample, not one per point:
    it runs on every live sample)."""

    p: Numbers
    q: Quaternion | None = None
    name: Name | None = None   # the effector's name (default "effector"); ignored on objects
    size: Size | None = None


def check_size(size: list[float], where: str) -> None:
    """ValueError naming ``where`` unless ``size`` is 1 number (a sphere's radius) or 3 (a box's half-extents), m."""
    if len(size) not in (1, 3) or not all(math.isfinite(x) and x > 0 for x in size):
        raise ValueError(f"{where}: expected 1 (sphere radius) or 3 (box half-extents) finite positive numbers "
                         f"in m, got {size}")


def check_quaternion(q: list[float], where: str) -> None:
    """ValueError naming ``where`` unless ``q`` is 4 numbers of unit norm (the per-sample form, in plain Python)."""
    if len(q) != 4:
        raise ValueError(f"{where}: expected 4 numbers, got {len(q)}")
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"{where}: expected a unit quaternion [w, x, y, z], got norm {norm:.6g}")


class Sample(msgspec.Struct, frozen=True, gc=False, omit_defaults=True):
    """One world-state sample (see the module docstring); ``t`` in seconds."""

    t: Seconds
    effector: Pose
    objects: Annotated[dict[Name, Pose], msgspec.Meta(max_length=MAX_POINTS)] = {}
    C: Annotated[dict[Name, Annotated[float, msgspec.Meta(ge=-MAX_CONTINUOUS, le=MAX_CONTINUOUS)]],
                 msgspec.Meta(max_length=MAX_CHANNELS)] = {}
    D: Annotated[dict[Name, Annotated[int, msgspec.Meta(ge=-MAX_DISCRETE, le=MAX_DISCRETE)]],
                 msgspec.Meta(max_length=MAX_CHANNELS)] = {}

    def __post_init__(self) -> None:
        effector = self.effector
        n_dims = len(effector.p)
        if n_dims not in (2, 3):
            raise ValueError(f".effector.p: expected 2 or 3 numbers, got {n_dims}")
        if effector.q is not None:
            check_quaternion(effector.q, ".effector.q")
        if effector.name == "":
            raise ValueError(".effector.name: expected a non-empty string")
        if effector.size is not None:
            check_size(effector.size, ".effector.size")
        for name, pose in self.objects.items():
            if len(pose.p) != n_dims:
                raise ValueError(f".objects.{name}.p: expected {n_dims} numbers, got {len(pose.p)}")
            if pose.q is not None:
                check_quaternion(pose.q, f".objects.{name}.q")
            if pose.size is not None:
                check_size(pose.size, f".objects.{name}.size")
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
        effector, objects = self.effector, self.objects
        if names is None:
            order: tuple[str, ...] = tuple(objects)
            points = [effector, *objects.values()]
        else:
            order = tuple(names[1:])
            if len(order) != len(objects) or any(n not in objects for n in order):
                missing = [n for n in order if n not in objects]
                extra = [n for n in objects if n not in order]
                raise ValueError(f".objects: points {list(objects)} differ from {list(order)} "
                                 f"(missing {missing}, unexpected {extra})")
            points = [effector, *[objects[n] for n in order]]
        P = np.array([pt.p for pt in points])
        P.setflags(write=False)
        names = (effector.name or "effector", *order)
        n, sized, quats = len(points), [pt.size for pt in points], [pt.q for pt in points]
        # most samples size nothing and turn nothing: one count each instead of work per point
        sizes = {} if sized.count(None) == n else {nm: tuple(size) for nm, size in zip(names, sized) if size is not None}
        Q = _IDENTITIES[n] if quats.count(None) == n and n < len(_IDENTITIES) else _quaternions(quats)
        return _state(self.t, P, Q, names, self.C, self.D, sizes)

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


def _state(t: float, P: np.ndarray, Q: np.ndarray, names: tuple[str, ...], C: dict[str, float],
           D: dict[str, int], sizes: dict[str, tuple[float, ...]]) -> State:
    """``State(t, P, Q, names, C, D, sizes)`` for the per-sample path: the fields written straight into the
    instance's dict, without the per-field ``object.__setattr__`` of a frozen dataclass' ``__init__``
    (``tests/test_sample.py`` holds it equal to the constructor)."""
    state = object.__new__(State)
    fields = state.__dict__
    fields["t"], fields["P"], fields["Q"], fields["names"], fields["C"], fields["D"] = t, P, Q, names, C, D
    fields["sizes"] = sizes
    return state


def _quaternions(quats: list[list[float] | None]) -> np.ndarray:
    """``(n_points, 4)`` read-only unit quaternions of the points' ``q``, identity where a point has none."""
    Q = np.array([[1.0, 0.0, 0.0, 0.0] if q is None else q for q in quats])
    Q /= np.sqrt(np.einsum("ij,ij->i", Q, Q))[:, None]
    Q.setflags(write=False)
    return Q
