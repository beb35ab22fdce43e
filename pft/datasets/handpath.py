"""Hand paths in 3-D: a motion as pose segments, and its human-like execution.

A pose is ``[x, y, z, tilt, yaw]`` (m, rad) in a scene frame: position, and
the tool's orientation ``Rz(yaw) Rx(π + tilt)`` (tilt 0 = tool down). A
:class:`Plan` lists :class:`Segment` s of poses followed one after the other
with the gripper open or closed; :func:`timeline` executes it as a person
guiding the arm would: a minimum-jerk profile over each segment's length
(the quintic and time warp of :mod:`pft.datasets.world2d`), with the
variability of :class:`Variability`. :func:`turn_wander` is the smooth
orientation wander and :func:`mirror` reflects an execution in a vertical
plane (a clockwise twin of a counter-clockwise motion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .variability import Spreads
from .world2d import _quintic, _time_warp

ANGLE_LENGTH = 0.15    # m of path the timing counts per radian of a wrist-only move
_SEG_BASE, _SEG_PER_SQRT_M = 0.4, 2.5    # s: nominal segment duration = base + per_sqrt_m * sqrt(length)


@dataclass(frozen=True)
class Variability(Spreads):
    """Every variability parameter; lengths in m, angles in rad, times in s.

    ``speed`` σ of the log duration factor; ``warp`` amplitude of the smooth
    time warp; ``pause`` probability of one pause (up to ``pause_s``) in the
    middle 20–80 % of a trial; ``dwell`` most still samples before and after;
    ``start`` σ of the start position; ``endpoint`` σ of each segment's miss;
    ``wander`` σ of the smooth path deviation per sqrt(m of segment); ``grasp``
    σ of where an object sits in the hand; ``yaw`` σ of the hand's yaw about
    the vertical; ``turn`` σ of the smooth orientation wander; ``sensor`` and
    ``orientation`` σ of the effector's white position and orientation noise.
    """

    speed: float = 0.15
    warp: float = 0.15
    pause: float = 0.3
    pause_s: float = 0.5
    dwell: int = 10
    start: float = 0.02
    endpoint: float = 0.01
    wander: float = 0.02
    grasp: float = 0.005
    yaw: float = 0.08
    turn: float = 0.03
    sensor: float = 0.001
    orientation: float = 0.012

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.pause > 1:
            raise ValueError(f"Variability.pause: expected a probability <= 1, got {self.pause}")

    def capped(self, values: dict[str, float]) -> dict[str, float]:
        """``pause`` is a probability: :meth:`scaled` caps it at 1."""
        return {**values, "pause": min(values["pause"], 1.0)}


@dataclass(frozen=True)
class Segment:
    """Poses ``to (n, 5)`` followed after the previous end, with the gripper at ``grip``;
    ``through`` is the speed kept at the end (fraction of the mean, 0 = stop), ``extra``
    the length (m) the timing adds for wrist-only moves; a ``still`` segment keeps the
    position where the previous one ended and only turns the wrist (or works the gripper)."""

    to: np.ndarray
    grip: int
    through: float = 0.0
    extra: float = 0.0
    still: bool = False


@dataclass(frozen=True)
class Plan:
    """A motion in one environment: start pose (5,), segments, the object gripped when the
    gripper is closed (or None), a tempo factor on durations, and the scene-frame y of the
    vertical plane (parallel to x) the whole demonstration is mirrored about (or None)."""

    start: np.ndarray
    segments: tuple[Segment, ...]
    held: str | None = None
    tempo: float = 1.0
    mirror_y: float | None = None


def _arc(poly: np.ndarray) -> np.ndarray:
    """Cumulative length (n,) along poses (n, 5): metres of path plus ANGLE_LENGTH per radian."""
    step = np.diff(poly, axis=0) * np.array([1.0, 1.0, 1.0, ANGLE_LENGTH, ANGLE_LENGTH])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(step, axis=1))])


def _along(poly: np.ndarray, frac: np.ndarray, wander: float, rng: np.random.Generator) -> np.ndarray:
    """Poses (len(frac), 5) at arc fractions ``frac`` of ``poly``, with a smooth 3-D deviation zero at both ends."""
    arc = _arc(poly)
    s = np.clip(frac, 0.0, 1.0) * arc[-1]
    out = np.stack([np.interp(s, arc, poly[:, j]) if arc[-1] > 0 else np.full(len(s), poly[0, j])
                    for j in range(5)], axis=1)
    n_modes = int(rng.integers(1, 4))
    k = np.arange(1, 4)
    path_len = float(np.linalg.norm(np.diff(poly[:, :3], axis=0), axis=1).sum())
    amp = rng.normal(0.0, wander * np.sqrt(path_len), size=(3, 3)) / k[:, None] * (k <= n_modes)[:, None]
    out[:, :3] += np.sin(np.pi * np.outer(np.clip(frac, 0.0, 1.0), k)) @ amp
    return out


def timeline(plan: Plan, var: Variability, rng: np.random.Generator, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free scene-frame poses (n, 5) and gripper values (n,) of one execution of ``plan``."""
    pos = plan.start.copy()
    pos[:3] += rng.normal(0.0, var.start, size=3)
    polys, lengths = [], []
    for seg in plan.segments:
        poly = np.vstack([pos, seg.to])
        miss = rng.normal(0.0, var.endpoint, size=3)
        if seg.still:
            poly[:, :3] = pos[:3]
        else:
            poly[:, :3] += np.linspace(0.0, 1.0, len(poly))[:, None] * miss
        polys.append(poly)
        lengths.append(np.linalg.norm(np.diff(poly[:, :3], axis=0), axis=1).sum() + seg.extra)
        pos = poly[-1]
    durations = plan.tempo * (_SEG_BASE + _SEG_PER_SQRT_M * np.sqrt(np.array(lengths)))
    total = durations.sum() * np.exp(rng.normal(0.0, var.speed))
    n_move = max(int(round(total / dt)), 2)
    tau = _time_warp(np.linspace(0.0, 1.0, n_move + 1), var.warp, rng)
    bounds = np.concatenate([[0.0], np.cumsum(durations) / durations.sum()])
    X, grip = np.empty((len(tau), 5)), np.empty(len(tau), dtype=np.int64)
    last = len(polys) - 1
    for i, (poly, seg) in enumerate(zip(polys, plan.segments)):
        sel = (tau >= bounds[i]) & ((tau < bounds[i + 1]) | (i == last))
        u = np.clip((tau[sel] - bounds[i]) / (bounds[i + 1] - bounds[i]), 0.0, 1.0)
        v0 = plan.segments[i - 1].through if i else 0.0
        X[sel] = _along(poly, _quintic(u, v0, seg.through), var.wander, rng)
        grip[sel] = seg.grip
    keep = np.arange(len(X))
    if rng.uniform() < var.pause:   # hold still somewhere in the middle
        at = int(rng.uniform(0.2, 0.8) * len(X))
        keep = np.insert(keep, at, np.full(int(rng.uniform(0.2, 1.0) * var.pause_s / dt), at))
    before, after = rng.integers(0, var.dwell + 1, size=2)
    keep = np.concatenate([np.zeros(before, int), keep, np.full(after, len(X) - 1)])
    X[:, 4] += rng.normal(0.0, var.yaw)
    return X[keep], grip[keep]


def turn_wander(n: int, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth rotation vector (n, 3), rad, zero at both ends of the trial."""
    k = np.arange(1, 4)
    amp = rng.normal(0.0, sigma, size=(3, 3)) / k[:, None]
    return np.sin(np.pi * np.outer(np.linspace(0.0, 1.0, n), k)) @ amp


def mirror(X: np.ndarray, turn: np.ndarray, y0: float) -> tuple[np.ndarray, np.ndarray]:
    """Reflect poses and rotation vectors in the vertical plane y = y0 of the scene frame."""
    X = X.copy()
    X[:, 1] = 2 * y0 - X[:, 1]
    X[:, 3:] = -X[:, 3:]
    return X, turn * np.array([-1.0, 1.0, -1.0])   # rotation vectors are pseudo-vectors
