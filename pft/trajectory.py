"""Hybrid demonstrated trajectories (thesis Definition 1) and world states.

A trajectory samples, at ``n_steps`` times ``t`` (seconds), the positions ``P``
and unit quaternions ``Q`` ([w, x, y, z]) of ``n_points`` points of interest
(index 0 is the robot effector), plus named continuous channels ``C`` and
discrete channels ``D``.

Shapes: ``t (n_steps,)``, ``P (n_steps, n_points, n_dims)`` with n_dims 2 or 3,
``Q (n_steps, n_points, 4)``, each channel ``(n_steps,)``.

Sizes: a point may have a size, by name (``sizes``, constant over a trajectory): one number, a
sphere's radius, or three, a box's half-extents along the point's own axes (turned by its
quaternion), in metres (the world's units), finite and positive. Execution treats sized objects as
obstacles (:mod:`pft.execute.obstacles`); recognition ignores sizes.

A :class:`State` is one time slice ``T(t)``; ``traj.initial_state()`` is the
environment state ``T(0)`` that flow tubes are generated for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Iterator, Mapping

import numpy as np

from ._validate import as_float_array, check_finite, check_shape
from .geometry import unit_quaternions

EFFECTOR = 0


def _frozen(mapping: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
    for arr in mapping.values():
        arr.setflags(write=False)
    return MappingProxyType(dict(mapping))


def _check_names(names: Any, n_points: int) -> tuple[str, ...]:
    if names is None:
        return ("effector",) + tuple(f"point{b}" for b in range(1, n_points))
    names = tuple(names)
    if len(names) != n_points:
        raise ValueError(f"names: expected {n_points} names (one per point), got {len(names)}")
    for name in names:
        if not isinstance(name, str) or not name:
            raise ValueError(f"names: every name must be a non-empty string, got {name!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"names: duplicate point names in {names}")
    return names


def check_sizes(sizes: Any, names: tuple[str, ...], field_name: str = "sizes") -> Mapping[str, tuple[float, ...]]:
    """Validated read-only ``{point name: (radius,) or (hx, hy, hz)}`` in metres (module docstring)."""
    if sizes is None:
        return MappingProxyType({})
    if not isinstance(sizes, Mapping):
        raise TypeError(f"{field_name}: expected a mapping of point name -> size, got {type(sizes).__name__}")
    out = {}
    for name, size in sizes.items():
        if name not in names:
            raise ValueError(f"{field_name}: no point named {name!r}; known points: {list(names)}")
        values = tuple(float(x) for x in np.atleast_1d(np.asarray(size, dtype=float)))
        if len(values) not in (1, 3) or not all(np.isfinite(x) and x > 0 for x in values):
            raise ValueError(f"{field_name}[{name!r}]: expected 1 (sphere radius) or 3 (box half-extents) "
                             f"finite positive numbers in m, got {list(values)}")
        out[name] = values
    return MappingProxyType(out)


def _check_channels(channels: Any, n_steps: int, field_name: str, discrete: bool) -> dict[str, np.ndarray]:
    if channels is None:
        return {}
    if not isinstance(channels, Mapping):
        raise TypeError(f"{field_name}: expected a mapping of name -> array, got {type(channels).__name__}")
    out = {}
    for name, values in channels.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{field_name}: channel names must be non-empty strings, got {name!r}")
        arr = as_float_array(values, f"{field_name}[{name!r}]")
        check_shape(arr, (n_steps,), f"{field_name}[{name!r}]")
        check_finite(arr, f"{field_name}[{name!r}]")
        if discrete:
            if not np.all(arr == np.round(arr)):
                raise ValueError(f"{field_name}[{name!r}]: discrete channel values must be integers")
            arr = arr.astype(np.int64)
        out[name] = arr
    return out


@dataclass(frozen=True, eq=False)
class State:
    """One time slice ``T(t)`` of the world.

    Attributes
    ----------
    t : float
        Time in seconds on the trajectory's clock (the recognizer measures
        elapsed time from the first state of an episode).
    P : ndarray of shape (n_points, n_dims)
        Positions; row 0 is the effector.
    Q : ndarray of shape (n_points, 4)
        Unit quaternions [w, x, y, z].
    names : tuple of str
        Point names, ``names[0]`` is the effector.
    C, D : mapping of str to float / int
        Continuous and discrete channel values.
    sizes : mapping of str to tuple of float
        Sizes of the points that have one, by name (module docstring), metres.
    """

    t: float
    P: np.ndarray
    Q: np.ndarray
    names: tuple[str, ...]
    C: Mapping[str, float] = field(default_factory=dict)
    D: Mapping[str, int] = field(default_factory=dict)
    sizes: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    @classmethod
    def from_arrays(cls, t: float, P: Any, Q: Any = None, names: Any = None,
                    C: Mapping[str, float] | None = None, D: Mapping[str, int] | None = None,
                    sizes: Mapping[str, Any] | None = None) -> "State":
        """Validated constructor; the one-step analogue of :meth:`Trajectory.from_arrays`."""
        traj = Trajectory.from_arrays(
            [float(t), float(t) + 1.0],
            np.repeat(np.asarray(P, dtype=float)[None], 2, axis=0),
            None if Q is None else np.repeat(np.asarray(Q, dtype=float)[None], 2, axis=0),
            names,
            None if C is None else {k: [v, v] for k, v in C.items()},
            None if D is None else {k: [v, v] for k, v in D.items()},
            sizes,
        )
        return traj.state(0)

    @property
    def n_points(self) -> int:
        return self.P.shape[0]

    @property
    def n_dims(self) -> int:
        return self.P.shape[1]

    def index(self, name: str) -> int:
        """Index of the point called ``name``; ``KeyError`` naming the known points otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no point named {name!r}; known points: {list(self.names)}") from None

    def position(self, name: str) -> np.ndarray:
        return self.P[self.index(name)]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A demonstrated hybrid trajectory ⟨C, D, P, Q⟩ (Definition 1).

    Build one with :meth:`from_arrays`, which validates every field. Arrays
    are read-only once built.
    """

    t: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    names: tuple[str, ...]
    C: Mapping[str, np.ndarray]
    D: Mapping[str, np.ndarray]
    has_orientation: bool = False
    sizes: Mapping[str, tuple[float, ...]] = field(default_factory=lambda: MappingProxyType({}))

    @classmethod
    def from_arrays(cls, t: Any, P: Any, Q: Any = None, names: Any = None,
                    C: Mapping[str, Any] | None = None, D: Mapping[str, Any] | None = None,
                    sizes: Mapping[str, Any] | None = None) -> "Trajectory":
        """Build and validate a trajectory.

        Parameters
        ----------
        t : array_like of shape (n_steps,)
            Strictly increasing times, seconds.
        P : array_like of shape (n_steps, n_points, n_dims)
            Positions, n_dims 2 or 3; point 0 is the effector. A
            (n_steps, n_dims) array is taken as the effector alone.
        Q : array_like of shape (n_steps, n_points, 4), optional
            Unit quaternions [w, x, y, z]; identity when absent.
        names : sequence of str, optional
            One name per point; default ``effector, point1, ...``.
        C, D : mapping of str to array_like of shape (n_steps,), optional
            Continuous and (integer-valued) discrete channels.
        sizes : mapping of str to 1 or 3 numbers, optional, point sizes by name, m (module docstring)

        Raises
        ------
        ValueError
            Naming the field: wrong shape, non-finite values, non-increasing
            time, quaternions far from unit norm, fewer than 2 samples.
        """
        t = as_float_array(t, "t")
        if t.ndim != 1:
            raise ValueError(f"t: expected shape (n_steps,), got {t.shape}")
        if t.shape[0] < 2:
            raise ValueError(f"t: a trajectory needs at least 2 samples, got {t.shape[0]}")
        check_finite(t, "t")
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise ValueError(f"t: time must be strictly increasing; t[{i + 1}]={t[i + 1]} <= t[{i}]={t[i]}")
        n = t.shape[0]
        P = as_float_array(P, "P")
        if P.ndim == 2:
            P = P[:, None, :]
        if P.ndim != 3 or P.shape[0] != n or P.shape[2] not in (2, 3):
            raise ValueError(f"P: expected shape ({n}, n_points, 2 or 3), got {P.shape}")
        check_finite(P, "P")
        b = P.shape[1]
        has_orientation = Q is not None
        if Q is None:
            Q = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), (n, b, 4)).copy()
        else:
            Q = as_float_array(Q, "Q")
            if Q.ndim == 2 and b == 1:
                Q = Q[:, None, :]
            check_shape(Q, (n, b, 4), "Q")
            check_finite(Q, "Q")
            Q = unit_quaternions(Q, "Q")
        names = _check_names(names, b)
        C = _check_channels(C, n, "C", discrete=False)
        D = _check_channels(D, n, "D", discrete=True)
        for arr in (t, P, Q):
            arr.setflags(write=False)
        return cls(t, P, Q, names, _frozen(C), _frozen(D), has_orientation, check_sizes(sizes, names))

    # -- shape -------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self.t.shape[0]

    @property
    def n_points(self) -> int:
        return self.P.shape[1]

    @property
    def n_dims(self) -> int:
        return self.P.shape[2]

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return self.n_steps

    def index(self, name: str) -> int:
        """Index of the point called ``name``; ``KeyError`` naming the known points otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no point named {name!r}; known points: {list(self.names)}") from None

    # -- slices ------------------------------------------------------------
    def state(self, i: int) -> State:
        """The world state ``T(i)`` at sample ``i`` (negative indices count from the end)."""
        if not -self.n_steps <= i < self.n_steps:
            raise IndexError(f"state index {i} out of range for {self.n_steps} samples")
        return State(
            t=float(self.t[i]),
            P=self.P[i],
            Q=self.Q[i],
            names=self.names,
            C=MappingProxyType({k: float(v[i]) for k, v in self.C.items()}),
            D=MappingProxyType({k: int(v[i]) for k, v in self.D.items()}),
            sizes=self.sizes,
        )

    def initial_state(self) -> State:
        """The initial environment state ``T(0)``."""
        return self.state(0)

    def final_state(self) -> State:
        return self.state(-1)

    def states(self) -> Iterator[State]:
        for i in range(self.n_steps):
            yield self.state(i)

    def slice(self, start: int, stop: int) -> "Trajectory":
        """Samples ``start .. stop-1`` as a new trajectory (time is kept, not re-zeroed)."""
        sl = slice(start, stop)
        out = Trajectory.from_arrays(
            self.t[sl], self.P[sl], self.Q[sl] if self.has_orientation else None, self.names,
            {k: v[sl] for k, v in self.C.items()}, {k: v[sl] for k, v in self.D.items()}, self.sizes,
        )
        return out

    def with_channels(self, C: Mapping[str, Any] | None = None, D: Mapping[str, Any] | None = None) -> "Trajectory":
        """A copy with channels added or replaced."""
        return Trajectory.from_arrays(
            self.t, self.P, self.Q if self.has_orientation else None, self.names,
            {**self.C, **(C or {})}, {**self.D, **(D or {})}, self.sizes,
        )

    # -- serialization (plain arrays; files are written by pft.io) --------
    def to_arrays(self) -> dict[str, Any]:
        """Plain arrays and lists, the inverse of :meth:`from_arrays` (``Trajectory.from_arrays(**d)``)."""
        return {
            "t": np.asarray(self.t), "P": np.asarray(self.P),
            "Q": np.asarray(self.Q) if self.has_orientation else None,
            "names": list(self.names),
            "C": {k: np.asarray(v) for k, v in self.C.items()},
            "D": {k: np.asarray(v) for k, v in self.D.items()},
            "sizes": {k: list(v) for k, v in self.sizes.items()},
        }

    def __repr__(self) -> str:
        return (f"Trajectory(n_steps={self.n_steps}, n_points={self.n_points}, n_dims={self.n_dims}, "
                f"names={list(self.names)}, C={list(self.C)}, D={list(self.D)}, "
                f"duration={self.duration:.3g}s)")
