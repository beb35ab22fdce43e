"""The simulated 2-D world of thesis chapter 7 and a generator of human-like demonstrations.

The world (sec. 7.1, Fig. 5-1) holds six points of interest, in this order
(:data:`NAMES`): the effector (index 0, the user's mouse), a red ``box``, a
green ``bin``, a blue ``ball`` and the fixed locations ``x`` = (5, 5) and
``o`` = (5, 3). Positions are 2-D in world units; there is no orientation
(``Q`` is absent). The workspace is about 10 × 8 units.

Every demonstration starts with the effector on the box, which it grabs: the
discrete channel ``D["grip"]`` is 1 while the box is held (the whole trial)
and the box moves rigidly with the effector. The seven motions
(:data:`MOTIONS`) are

``to_bin``  move the box to the bin;
``left``    move the box 1 unit to the left;
``to_x``    move the box to x;
``cw``      circle the bin clockwise with the box, ending where the box started;
``ccw``     the same counter-clockwise;
``xo``      anchor loop (figure 8) through the midpoint m = (5, 4): around x
            (counter-clockwise), then around o (clockwise), ending at m;
``ox``      the same loops in the other order: around o, then around x.

The two anchor loops have the same loops with the same sense of rotation, so
locally they look alike; only the order tells them apart.

Human-like motion
-----------------
A motion is a list of segments (polylines the held point follows). Along each
segment the hand follows a minimum-jerk profile over arc length (quintic with
zero end accelerations; it stops at the end of a goal-directed segment and
keeps a through speed between the segments of a loop). On top of that:

Variability parameters (all in :class:`Variability`, scaled together by
:meth:`Variability.scaled`, which is what ``--noise F`` of the benchmarks does):

``speed``      σ of the log of the between-trial duration factor (0.15: a trial
               is typically 15 % faster or slower than the nominal duration
               ``2 s + 1 s·sqrt(path length)``).
``warp``       amplitude of the smooth within-trial time warp (0.2: the hand
               is up to ~20 % ahead of or behind the nominal phase; capped so
               time stays monotone).
``wander``     σ of the smooth lateral (normal to the path) wander, in units
               per sqrt(unit of segment length) (0.08: ±0.18 units on a 5-unit
               reach); 1–3 half-sine modes, zero at the segment ends.
``endpoint``   σ of the miss of each segment's target, units (0.08).
``grasp``      σ of where on the box the effector grabs it, units (0.05).
``sensor``     σ of white observation noise on effector and box, units (0.015).
``dwell``      up to this many still samples before the start and after the
               end (3), uniformly drawn.

The sample period is fixed (:data:`SAMPLE_PERIOD` = 0.1 s), so trials have
different lengths, typically 30–80 samples. Environments: :func:`random_environment`
places box, bin and ball at random (apart from each other and from x and o),
:func:`static_environment` is one fixed layout in the spirit of Fig. 5-1.

The primitives :func:`move_along` (human-like timing along segments) and
:func:`render` (a trajectory with a carried object) are public so other
worlds (e.g. multi-step plans) can reuse them.

Everything is seeded: the same ``rng`` seed gives identical arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..trajectory import Trajectory
from .trials import trials
from .variability import Spreads

NAMES = ("effector", "box", "bin", "ball", "x", "o")
MOTIONS = ("to_bin", "left", "to_x", "cw", "ccw", "xo", "ox")
X_POINT = np.array([5.0, 5.0])
O_POINT = np.array([5.0, 3.0])
MIDPOINT = (X_POINT + O_POINT) / 2  # where the two anchor loops touch
LOOP_RADIUS = float(np.linalg.norm(X_POINT - O_POINT) / 2)
WORKSPACE = np.array([10.0, 8.0])   # (width, height), units
SAMPLE_PERIOD = 0.1                 # seconds between samples
ENVIRONMENTS = ("variable", "static")

_BASE_DURATION = 2.0    # s, nominal duration = _BASE_DURATION + _DURATION_PER_SQRT_LEN * sqrt(L)
_DURATION_PER_SQRT_LEN = 1.0
_LOOP_THROUGH = 0.8     # speed kept between loop segments, fraction of the mean speed
_MIN_SEPARATION = 2.5   # box–bin distance in random environments, units
_MIN_FIXED_CLEARANCE = 1.5  # box to x / o distance in random environments, units
_CURVE_SAMPLES = 64     # polyline vertices per full circle


@dataclass(frozen=True)
class Variability(Spreads):
    """Every variability parameter of the generator (see the module docstring for units)."""

    speed: float = 0.15
    warp: float = 0.2
    wander: float = 0.08
    endpoint: float = 0.08
    grasp: float = 0.05
    sensor: float = 0.015
    dwell: int = 3



@dataclass(frozen=True)
class Environment:
    """Initial positions of the movable objects, shape (2,) each, world units."""

    box: np.ndarray
    bin: np.ndarray
    ball: np.ndarray

    def objects(self) -> dict[str, np.ndarray]:
        """Every point of interest except the effector, in :data:`NAMES` order."""
        return {"box": np.asarray(self.box, float), "bin": np.asarray(self.bin, float),
                "ball": np.asarray(self.ball, float), "x": X_POINT.copy(), "o": O_POINT.copy()}


def static_environment() -> Environment:
    """The one fixed layout of the static-environment experiment (sec. 7.1.2)."""
    return Environment(box=np.array([7.0, 2.0]), bin=np.array([7.8, 4.2]), ball=np.array([2.0, 6.5]))


def random_environment(rng: np.random.Generator | int | None = None) -> Environment:
    """Box, bin and ball at random in the workspace, kept apart (rejection sampling).

    The box stays at least 1.5 units from the left edge (room for ``left``),
    2.5 units from the bin and 1.5 units from x and o.
    """
    rng = np.random.default_rng(rng)
    lo, hi = np.array([1.0, 1.0]), WORKSPACE - 1.0
    while True:
        box = rng.uniform([1.5, 1.0], hi)
        bin_ = rng.uniform(lo, hi)
        ball = rng.uniform(lo, hi)
        if (np.linalg.norm(box - bin_) >= _MIN_SEPARATION
                and min(np.linalg.norm(box - X_POINT), np.linalg.norm(box - O_POINT)) >= _MIN_FIXED_CLEARANCE
                and min(np.linalg.norm(ball - box), np.linalg.norm(ball - bin_)) >= 1.0):
            return Environment(box=box, bin=bin_, ball=ball)


# -- geometry of the motions ---------------------------------------------------

def circle(center: np.ndarray, start: np.ndarray, turns: float, clockwise: bool) -> np.ndarray:
    """Polyline of shape (n, 2) going ``turns`` times around ``center`` from ``start`` (excluded)."""
    center, start = np.asarray(center, float), np.asarray(start, float)
    radius = float(np.linalg.norm(start - center))
    phi0 = np.arctan2(*(start - center)[::-1])
    n = max(int(np.ceil(_CURVE_SAMPLES * turns)), 4)
    sign = -1.0 if clockwise else 1.0
    phi = phi0 + sign * 2 * np.pi * turns * np.arange(1, n + 1) / n
    return center + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def motion_segments(motion: str, env: Environment) -> list[tuple[np.ndarray, float]]:
    """The segments of ``motion`` for the box starting at ``env.box``.

    Returns
    -------
    list of (polyline of shape (n, 2), through)
        Each polyline starts after the previous segment's end; ``through`` is
        the speed kept at its end as a fraction of its mean speed (0 = stop).
    """
    check_motion(motion)
    box = np.asarray(env.box, float)
    if motion == "to_bin":
        return [(np.asarray(env.bin, float)[None], 0.0)]
    if motion == "left":
        return [((box - [1.0, 0.0])[None], 0.0)]
    if motion == "to_x":
        return [(X_POINT[None], 0.0)]
    if motion in ("cw", "ccw"):
        return [(circle(env.bin, box, 1.0, clockwise=motion == "cw"), 0.0)]
    # anchor loops: x counter-clockwise and o clockwise, touching at MIDPOINT (a figure 8)
    loops = {"x": circle(X_POINT, MIDPOINT, 1.0, clockwise=False),
             "o": circle(O_POINT, MIDPOINT, 1.0, clockwise=True)}
    first, second = motion[0], motion[1]
    return [(MIDPOINT[None], _LOOP_THROUGH), (loops[first], _LOOP_THROUGH), (loops[second], 0.0)]


def check_motion(motion: str) -> str:
    if motion not in MOTIONS:
        raise ValueError(f"motion: expected one of {MOTIONS}, got {motion!r}")
    return motion


# -- human-like timing ---------------------------------------------------------

def _arc_length(poly: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])


def _quintic(u: np.ndarray, v0: float, v1: float) -> np.ndarray:
    """Minimum-jerk-style profile on [0, 1]: s(0)=0, s(1)=1, s'(0)=v0, s'(1)=v1, zero end accelerations."""
    u2, u3 = u * u, u * u * u
    h5 = u3 * (10 - 15 * u + 6 * u2)
    h1 = u - u3 * (6 - 8 * u + 3 * u2)
    h4 = u3 * (-4 + 7 * u - 3 * u2)
    return h5 + v0 * h1 + v1 * h4


def _time_warp(tau: np.ndarray, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth monotone map of [0, 1] onto itself: the hand runs ahead of or behind the nominal phase."""
    k = np.arange(1, 4)
    coef = rng.normal(0.0, amplitude, size=3) / k
    # derivative 1 + sum(c_k k pi cos(k pi tau)) must stay positive: cap the total slope excursion
    slope = np.sum(np.abs(coef) * k * np.pi)
    if slope > 0.8:
        coef *= 0.8 / slope
    return tau + np.sin(np.pi * np.outer(tau, k)) @ coef


def move_along(start: np.ndarray, segments: Sequence[tuple[np.ndarray, float]], *,
               variability: Variability = Variability(), rng: np.random.Generator | int | None = None,
               dt: float = SAMPLE_PERIOD) -> np.ndarray:
    """Positions of a hand-moved point following ``segments`` with human-like timing.

    Parameters
    ----------
    start : array_like of shape (2,)
        Where the moved point starts, world units.
    segments : sequence of (array_like of shape (n_i, 2), float)
        Polylines followed one after the other (each without its start
        point) and the through speed at each end (fraction of the segment's
        mean speed, 0 = the hand stops there). Each segment's target is
        missed by ``variability.endpoint`` (the whole segment is shifted by
        a linearly growing offset).
    variability : Variability
        Speed, warp, wander, endpoint and dwell parameters are used here;
        ``grasp`` and ``sensor`` are used by :func:`render`.
    rng : numpy Generator, int or None
    dt : float
        Sample period, seconds.

    Returns
    -------
    ndarray of shape (n_steps, 2)
        Noise-free positions sampled every ``dt`` seconds; the first row is
        ``start``.
    """
    rng = np.random.default_rng(rng)
    pos = np.asarray(start, float)
    polys, throughs = [], []
    for path, through in segments:
        path = np.asarray(path, float).reshape(-1, 2)
        poly = np.vstack([pos, path])
        miss = rng.normal(0.0, variability.endpoint, size=2)
        poly = poly + np.linspace(0.0, 1.0, len(poly))[:, None] * miss
        polys.append(poly)
        throughs.append(float(through))
        pos = poly[-1]
    lengths = np.array([_arc_length(p)[-1] for p in polys])
    total = _BASE_DURATION + _DURATION_PER_SQRT_LEN * np.sqrt(lengths.sum())
    total *= np.exp(rng.normal(0.0, variability.speed))
    # segment durations grow sub-linearly with length, as reaches do (Fitts-like)
    share = np.sqrt(np.maximum(lengths, 1e-9))
    durations = total * share / share.sum()
    n_move = max(int(round(total / dt)), 2)
    tau = _time_warp(np.linspace(0.0, 1.0, n_move + 1), variability.warp, rng)
    bounds = np.concatenate([[0.0], np.cumsum(durations) / total])
    out = np.empty((len(tau), 2))
    for i, poly in enumerate(polys):
        sel = (tau >= bounds[i]) & ((tau < bounds[i + 1]) | (i == len(polys) - 1))
        u = np.clip((tau[sel] - bounds[i]) / (bounds[i + 1] - bounds[i]), 0.0, 1.0)
        v0 = throughs[i - 1] if i else 0.0
        s = _quintic(u, v0, throughs[i]) * lengths[i]
        out[sel] = _follow(poly, s, lengths[i], variability.wander, rng)
    n_before, n_after = rng.integers(0, variability.dwell + 1, size=2)
    return np.vstack([np.repeat(out[:1], n_before, axis=0), out, np.repeat(out[-1:], n_after, axis=0)])


def _follow(poly: np.ndarray, s: np.ndarray, length: float, wander: float,
            rng: np.random.Generator) -> np.ndarray:
    """Points at arc lengths ``s`` on ``poly``, displaced along the normal by a smooth wander."""
    arc = _arc_length(poly)
    s = np.clip(s, 0.0, arc[-1])
    xy = np.stack([np.interp(s, arc, poly[:, 0]), np.interp(s, arc, poly[:, 1])], axis=1)
    if length <= 1e-9:
        return xy
    seg = np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(poly) - 2)
    tangent = poly[seg + 1] - poly[seg]
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    n_modes = int(rng.integers(1, 4))
    k = np.arange(1, n_modes + 1)
    amp = rng.normal(0.0, wander * np.sqrt(length), size=n_modes) / k
    offset = np.sin(np.pi * np.outer(s / arc[-1], k)) @ amp
    return xy + offset[:, None] * normal


def render(held_path: np.ndarray, objects: Mapping[str, np.ndarray], *, held: str | None = "box",
           variability: Variability = Variability(), rng: np.random.Generator | int | None = None,
           dt: float = SAMPLE_PERIOD) -> Trajectory:
    """A trajectory of the effector moving ``held_path`` (carrying ``held``) among ``objects``.

    Parameters
    ----------
    held_path : ndarray of shape (n_steps, 2)
        Path of the held object's centre (or of the effector when ``held`` is
        None), e.g. from :func:`move_along`.
    objects : mapping of str to array_like of shape (2,)
        Initial positions of every point of interest but the effector, in
        output order; all but ``held`` stay still and are observed exactly.
    held : str or None
        Name of the carried object (grabbed at the first sample at a random
        offset of σ ``variability.grasp``); ``D["grip"]`` is 1 while held.

    Returns
    -------
    Trajectory
        Points ``("effector", *objects)``, sampled every ``dt`` seconds, with
        sensor noise of σ ``variability.sensor`` on the effector and the
        held object.
    """
    rng = np.random.default_rng(rng)
    held_path = np.asarray(held_path, float)
    n = len(held_path)
    names = ("effector",) + tuple(objects)
    if held is not None and held not in objects:
        raise ValueError(f"held: expected one of {list(objects)} or None, got {held!r}")
    grasp = rng.normal(0.0, variability.grasp, size=2) if held is not None else np.zeros(2)
    P = np.empty((n, len(names), 2))
    for b, name in enumerate(names[1:], start=1):
        P[:, b] = np.asarray(objects[name], float)
    P[:, 0] = held_path + grasp
    P[:, 0] += rng.normal(0.0, variability.sensor, size=(n, 2))
    grip = np.zeros(n)
    if held is not None:
        b = names.index(held)
        P[:, b] = held_path + rng.normal(0.0, variability.sensor, size=(n, 2))
        grip[:] = 1
    return Trajectory.from_arrays(np.arange(n) * dt, P, names=names, D={"grip": grip})


# -- demonstrations ------------------------------------------------------------

def demonstrate(motion: str, env: Environment, *, variability: Variability = Variability(),
                rng: np.random.Generator | int | None = None) -> Trajectory:
    """One human-like demonstration of ``motion`` in ``env``.

    Returns
    -------
    Trajectory
        Points :data:`NAMES`, 2-D, no orientation, ``D["grip"]`` = 1, sampled
        every :data:`SAMPLE_PERIOD` seconds (typically 30–80 samples).

    Raises
    ------
    ValueError
        If ``motion`` is not one of :data:`MOTIONS`.
    """
    check_motion(motion)
    if not isinstance(variability, Variability):
        raise TypeError(f"variability: expected a Variability, got {type(variability).__name__}")
    rng = np.random.default_rng(rng)
    path = move_along(env.box, motion_segments(motion, env), variability=variability, rng=rng)
    return render(path, env.objects(), held="box", variability=variability, rng=rng)


def generate(motion: str, n: int, *, environment: str = "variable", noise: float = 1.0,
             rng: np.random.Generator | int | None = None) -> list[Trajectory]:
    """``n`` (>= 0) demonstrations of ``motion`` (one of :data:`MOTIONS`), each in a new random environment
    (``environment="variable"``) or all in the static one (``"static"``), with ``Variability().scaled(noise)``;
    the same ``rng`` seed gives identical trajectories."""
    check_motion(motion)
    variability = Variability().scaled(noise)
    scenes = dict(zip(ENVIRONMENTS, (random_environment, lambda _rng: static_environment())))
    return trials(n, "environment", environment, scenes,
                  lambda env, r: demonstrate(motion, env, variability=variability, rng=r), rng)
