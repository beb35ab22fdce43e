"""Normalization to a new environment (thesis Fig. 4-5, NORMALIZESCALEROTATE).

Positions: scale a motion so its start-to-end distance matches the desired
one, translate its start onto the desired start, rotate so its end lands on
the desired end (2-D: a planar rotation). Orientations: rotate every
quaternion by the offset between the motion's start and the desired start,
then apply a growing fraction (slerp, shortest arc) of the
remaining offset at the end; both are the same for q and −q. The fraction
of the end offset applied at a step follows how far the motion itself has
turned from its start towards its end (:func:`rotation_progress`), not the
sample index: a wrist turns on its own timing, and a correction spread
evenly over the samples would twist the middle of the motion away from
where it was.

3-D rotation under gravity (deviation from the thesis, documented): the
thesis rotates by the minimal rotation between the two start→end vectors,
which tilts a motion and can turn it upside down (a clockwise circle seen
from above becomes counter-clockwise); a manipulation under gravity is never
right tilted. With a ``gravity`` axis (:data:`GRAVITY`, world +z, by
default) the rotation is a yaw about that axis only: the one taking the
horizontal part of the motion's start→end vector onto that of the desired
one. The end then lands on the desired end up to the difference in height
of the two (scaled) vectors. A start→end vector that is vertical (horizontal
part under ``VERTICAL_RATIO`` of its length, on either side) has no heading
to follow, and the motion keeps the heading it was demonstrated with (no
rotation). ``gravity=None`` is the thesis' minimal rotation. 2-D motions
ignore ``gravity``. The orientation map needs no yaw of its own: it takes
the source start orientation onto the desired one, which in a scene turned
about the vertical is that same yaw.

Where the motion variables fix neither an end position nor an end
orientation, the motion is only translated (and offset-rotated). A motion
that ends near where it started (a loop: start→end distance under
``MIN_SPAN_RATIO`` of its extent) is also only translated: its start→end
vector is mostly noise, and scaling or rotating by it would distort the loop
at random.

Heading under gravity (deviation from the thesis, documented): a 3-D motion
with orientation and a ``gravity`` axis whose start→end vector gives no
heading (no end, a loop, or a vertical span), demonstrated with start
orientations that vary in the world (Q absStart of the effector not
consistent), turns with the effector's start orientation instead: positions rotate by the twist about the vertical
(swing–twist decomposition) of the rotation taking the source start
orientation onto the desired one, the same offset the orientation map
applies. A demonstrator faces the task, so a motion with no fixed end (a
spiral about a spool, "move left") is defined in the frame the tool starts
in; translating it only would keep the heading of whichever scene it was
demonstrated in. Where every demonstration starts with the same orientation
the world frame is theirs and a turn by the hand's yaw jitter would only
blur the tube. Otherwise (no orientations, ``gravity=None``) such
motions are translated only, as in the thesis.

Anchors (where a motion must start and end in an environment) come from the
relevant motion variables, in this priority order (relEff offsets measured in
the start heading's frame, :mod:`pft.features`, are turned by the current
effector's heading first):

- start position: relEffStart to a point b (P^b(0) − μ), absStart (μ); else
  a weakly consistent relEffStart to a point; else, where the end is fixed
  by a point or absEnd, a weakly consistent start→end shift (relInit)
  subtracted from the end; weakly consistent: spread under ``WEAK_FACTOR``
  thresholds and under the offset's own length (randomly turned offsets
  average out to less), or, for relEffStart, under the offset's length and
  ``DOMINANCE`` times less (in thresholds) than every other point's (the one
  point the demonstrations keep their start near: a stir that starts a few
  centimetres around the bowl, whatever its small extent makes of the
  threshold). Demonstrations that start a few millimetres apart
  still say where a motion starts: anchoring such a tube at the effector
  would make its start fit any start (a spiral about a spool would be
  placed wherever a stir above a bowl begins) and, with a fixed end,
  stretch it, scaled by that distance, from wherever the effector is to its
  end. Without a fixed end, a motion that converges on the point (its
  demonstrations end about one offset from it, relEffEnd weakly consistent,
  tighter than they started about it and than about one shift from their
  own start, relInit: a spiral about a spool) is placed
  by the weak relEffStart too, and its demonstrations keep their spread
  about it; a tube placed at the effector, with every demonstration's start
  collapsed onto it, would fit any start within that spread better than an
  anchored rival (an unwind spiral started where a wind spiral starts). A
  start-relative motion (move left) instead has its start bounded by the
  weak relEffStart: the effector's position where it lies within
  ``WEAK_FACTOR`` thresholds or spreads (the larger) of the anchor (the start is then known better
  from the effector than from a loose offset), else the nearest point of that
  ball. Else the effector's current position;
- end position: relEffEnd to a point that stays put in every demonstration
  (P^b(0) − μ), absEnd (μ), relInit (start + μ), else none;
- start orientation: absStart (μ), else the effector's current orientation;
- end orientation: absEnd (μ), relInit (start ⊗ μ), else none.

A point that moves during the demonstrations (a carried box) says nothing
about where the motion ends in a new environment, so relEffEnd to it is not
an anchor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .features import MotionVariable, MotionVariables, check_gravity, heading_rotation
from scipy.spatial.transform import Rotation

from .geometry import diameter, left_matrix, qangle, qinv, qmul, quat_to_matrix, rotation_between, slerp
from .trajectory import State

MIN_SPAN_RATIO = 0.2  # start→end distance below this fraction of the motion's extent: translate only
WEAK_FACTOR = 3.0     # relEffStart or relInit this many thresholds wide still places an unanchored start
DOMINANCE = 5.0       # a relEffStart this many times tighter (in thresholds) than any other point's is the anchor
GRAVITY = (0.0, 0.0, 1.0)  # the default vertical of 3-D motions; None: the thesis' minimal rotation
VERTICAL_RATIO = 0.05  # horizontal part of a start→end vector below this fraction of its length: vertical
MIN_ROTATION = 0.2    # rad a motion must turn for its end correction to follow its own turning


@dataclass(frozen=True, eq=False)
class Anchors:
    """Where a motion starts and ends: positions ``(n_dims,)``, quaternions ``(4,)``; ends may be None;
    ``heading (4,)`` the orientation a motion without a heading of its own turns with, or None."""

    start: np.ndarray
    end: np.ndarray | None
    q_start: np.ndarray
    q_end: np.ndarray | None
    heading: np.ndarray | None = None

    def key(self) -> np.ndarray:
        """The similarity key of SIMILARINITCONDSEQS: the start→end displacement (empty without an end)."""
        if self.end is None:
            return np.zeros(0)
        return self.end - self.start


def anchors(features: MotionVariables, state: State) -> Anchors:
    """Anchors of a task with motion variables ``features`` in environment ``state``."""
    names = list(state.names)
    missing = [n for n in features.point_names if n not in names]
    if missing:
        raise ValueError(f"state: the task needs points {missing}, the environment has {names}")
    others = features.point_names[1:]
    end = None
    fixed_end = True
    if (v := features.best("P", "relEffEnd", features.static_points)) is not None:
        end = state.P[names.index(v.name)] - features.offset(v, state.Q[0])
    elif (v := features.best("P", "absEnd")) is not None:
        end = v.mean.copy()
    else:
        fixed_end = False
    v = features.best("P", "relEffStart", others)
    if v is not None:
        start = state.P[names.index(v.name)] - features.offset(v, state.Q[0])
    elif (v := features.best("P", "absStart")) is not None:
        start = v.mean.copy()
    elif (v := _weak_rel_eff_start(features, others)) is not None:
        start = state.P[names.index(v.name)] - features.offset(v, state.Q[0])
        if end is None and not _laid_out_about(features, v.name):   # a start-relative motion: the effector, in the spread
            start = _nearest_within(start, state.P[0], WEAK_FACTOR * max(v.threshold, v.spread))
    elif end is not None and (ri := _weak_relinit(features)) is not None:
        start = end - ri.mean
    else:
        start = state.P[0].copy()
    if not fixed_end and (v := features.best("P", "relInit")) is not None:
        end = start + v.mean
    q_start = state.Q[0].copy()
    q_end = None
    if features.has_orientation:
        if (v := features.best("Q", "absStart")) is not None:
            q_start = v.mean / np.linalg.norm(v.mean)
        if (v := features.best("Q", "absEnd")) is not None:
            q_end = v.mean / np.linalg.norm(v.mean)
        elif (v := features.best("Q", "relInit")) is not None:
            q_end = qmul(q_start, v.mean / np.linalg.norm(v.mean))
    return Anchors(start, end, q_start, q_end, q_start if _turns_with_start(features) else None)


def _turns_with_start(features: MotionVariables) -> bool:
    """The demonstrations started with orientations that vary in the world (Q absStart inconsistent)."""
    v = features.get("Q", "absStart", features.point_names[0]) if features.has_orientation else None
    return v is not None and v.spread >= v.threshold


def _weak(v: MotionVariable | None) -> MotionVariable | None:
    """``v`` if it is at least weakly consistent: spread under ``WEAK_FACTOR`` thresholds and under
    the length of its mean (an offset that varies more than it measures places nothing), else None."""
    if v is None or v.spread >= WEAK_FACTOR * v.threshold:
        return None
    return v if v.spread < float(np.linalg.norm(v.mean)) else None


def _weak_rel_eff_start(features: MotionVariables, names: list[str]) -> MotionVariable | None:
    """The weakly consistent P relEffStart to one of ``names`` with the smallest spread/threshold
    ratio, else the one :data:`DOMINANCE` times tighter than every other's, under its offset's length;
    or None."""
    offsets = sorted((v for n in names if (v := features.get("P", "relEffStart", n)) is not None), key=_ratio)
    weak = [v for v in offsets if _weak(v) is not None]
    if weak:
        return weak[0]
    if len(offsets) > 1 and DOMINANCE * _ratio(offsets[0]) <= _ratio(offsets[1]) \
            and offsets[0].spread < float(np.linalg.norm(offsets[0].mean)):
        return offsets[0]
    return None


def _laid_out_about(features: MotionVariables, name: str) -> bool:
    """The demonstrations converge on point ``name``: they end about one offset from it (P relEffEnd at
    least weakly consistent, :func:`_weak`), closer to it than they started (P relEffStart) and than to
    one shift from their own start (P relInit). A start-relative motion carries its start's scatter to
    its end instead."""
    end = _weak(features.get("P", "relEffEnd", name))
    start = features.get("P", "relEffStart", name)
    shift = features.get("P", "relInit", features.point_names[0])
    return end is not None and start is not None and shift is not None and end.spread < min(start.spread,
                                                                                              shift.spread)


def _ratio(v: MotionVariable) -> float:
    return v.spread / v.threshold


def _nearest_within(anchor: np.ndarray, p: np.ndarray, radius: float) -> np.ndarray:
    """The point within ``radius`` of ``anchor`` nearest to ``p`` (positions (n_dims,))."""
    d = p - anchor
    n = float(np.sqrt(d @ d))
    return p.copy() if n <= radius else anchor + d * (radius / n)


def _weak_relinit(features: MotionVariables) -> MotionVariable | None:
    """relInit of P if it is at least weakly consistent (:func:`_weak`)."""
    return _weak(features.get("P", "relInit", features.point_names[0]))


@dataclass(frozen=True, eq=False)
class Similarity:
    """The map of positions ``p ↦ offset + scale · R (p − origin)`` found by :func:`position_map`."""

    origin: np.ndarray
    offset: np.ndarray
    scale: float
    R: np.ndarray

    def apply(self, p: np.ndarray) -> np.ndarray:
        return self.offset + self.scale * (np.asarray(p) - self.origin) @ self.R.T

    @property
    def linear(self) -> np.ndarray:
        return self.scale * self.R


def position_map(start: np.ndarray, end: np.ndarray, target: Anchors, extent: float,
                 gravity: Any = GRAVITY, heading: np.ndarray | None = None) -> Similarity:
    """The scale–translate–rotate taking a motion from ``start``→``end`` onto ``target``'s anchors.

    ``extent`` is the motion's diameter (:func:`pft.geometry.diameter`, same units);
    ``gravity`` the vertical axis of a 3-D motion, or None; ``heading (4,)`` the orientation the motion
    turns with when the span gives no heading, with ``target.heading`` (see the module docstring).
    """
    k = start.shape[0]
    span = end - start
    span_len = float(np.sqrt(span @ span))
    g = check_gravity(gravity) if k == 3 else None
    if target.end is None or span_len <= MIN_SPAN_RATIO * extent or span_len == 0.0:
        return Similarity(start, target.start, 1.0, _heading(heading, target.heading, g, k))
    want = target.end - target.start
    scale = float(np.sqrt(want @ want)) / span_len
    if k == 2:
        angle = np.arctan2(want[1], want[0]) - np.arctan2(span[1], span[0])
        c, s = np.cos(angle), np.sin(angle)
        R = np.array([[c, -s], [s, c]])
    elif g is None:
        R = quat_to_matrix(rotation_between(span, want))
    else:
        R = _yaw(span, want, g)
        if R is None:
            R = _heading(heading, target.heading, g, k)
    return Similarity(start, target.start, scale, R)


def _yaw(span: np.ndarray, want: np.ndarray, g: np.ndarray) -> np.ndarray | None:
    """The rotation matrix about unit axis ``g`` taking the horizontal part of ``span`` onto that of
    ``want``; None when either is vertical."""
    h_span = span - (span @ g) * g
    h_want = want - (want @ g) * g
    if (np.linalg.norm(h_span) <= VERTICAL_RATIO * np.linalg.norm(span)
            or np.linalg.norm(h_want) <= VERTICAL_RATIO * np.linalg.norm(want)):
        return None
    angle = np.arctan2(g @ np.cross(h_span, h_want), h_span @ h_want)
    return Rotation.from_rotvec(angle * g).as_matrix()


def _heading(q_from: np.ndarray | None, q_to: np.ndarray | None, g: np.ndarray | None, k: int) -> np.ndarray:
    """The rotation matrix (k, k) about unit axis ``g`` of the twist of ``q_to ⊗ q_from⁻¹``
    (:func:`pft.features.heading_rotation`); the identity without both orientations or without ``g``."""
    if g is None or q_from is None or q_to is None:
        return np.eye(k)
    return heading_rotation(q_from, q_to, g)


def rotation_progress(Q: np.ndarray) -> np.ndarray:
    """How far ``Q (n, 4)`` has turned from its first orientation towards its last, 0..1 per step
    (non-decreasing): the angle to the first over the angle between first and last, where that
    rotation exceeds ``MIN_ROTATION``; else the sample index's fraction."""
    n = Q.shape[0]
    if n < 2:
        return np.zeros(n)
    total = float(qangle(Q[0], Q[-1]))
    if total <= MIN_ROTATION:
        return np.linspace(0.0, 1.0, n)
    frac = np.clip(qangle(Q[:1], Q) / total, 0.0, 1.0)
    frac[0], frac[-1] = 0.0, 1.0   # exactly, whatever arccos rounds to
    return np.maximum.accumulate(frac)


def orientation_map(Q: np.ndarray, target: Anchors, source: Anchors | None = None) -> np.ndarray:
    """Per-step rotations ``r (n_steps, 4)`` with ``r[n] ⊗ Q[n]`` the normalized orientations.

    ``Q (n_steps, 4)``: the motion's orientations; ``source``: the anchors of the
    motion's own environment (default: its first and last orientation).
    """
    n = Q.shape[0]
    q0 = Q[0] if source is None else source.q_start
    qN = Q[-1] if source is None or source.q_end is None else source.q_end
    offset = qmul(target.q_start, qinv(q0))
    if target.q_end is None:
        return np.broadcast_to(offset, (n, 4)).copy()
    end_now = qmul(offset, qN)
    correction = qmul(target.q_end, qinv(end_now))   # either sign: slerp takes the shortest arc
    frac = rotation_progress(Q)
    steps = slerp(np.broadcast_to(np.array([1.0, 0, 0, 0]), (n, 4)), np.broadcast_to(correction, (n, 4)), frac)
    return qmul(steps, offset)


def _source_map(P: np.ndarray, target: Anchors, source: Anchors | None, gravity: Any,
                extent: float | None = None) -> Similarity:
    start = P[0] if source is None else source.start
    end = P[-1] if source is None or source.end is None else source.end
    heading = None if source is None else source.heading
    return position_map(start, end, target, diameter(P) if extent is None else extent, gravity, heading)


def normalize_positions(P: np.ndarray, target: Anchors, source: Anchors | None = None,
                        gravity: Any = GRAVITY) -> np.ndarray:
    """Effector positions ``P (n_steps, n_dims)`` normalized onto ``target`` (Fig. 4-5 left).

    The map takes ``source``'s anchors (those of the motion's own environment)
    onto ``target``'s; without ``source``, the motion's first and last
    positions, which is the thesis' normalization; ``gravity`` as in
    :func:`position_map`. With the source anchors a
    demonstration keeps how far it started and ended from where its
    environment said it should, so a tube's ends are as wide as the
    demonstrations' ends really were instead of collapsing to a point.
    """
    return _source_map(P, target, source, gravity).apply(P)


def normalize_orientations(Q: np.ndarray, target: Anchors, source: Anchors | None = None) -> np.ndarray:
    """Effector quaternions ``Q (n_steps, 4)`` normalized onto ``target`` (Fig. 4-5 right)."""
    return qmul(orientation_map(Q, target, source), Q)


def channel_maps(P: np.ndarray, Q: np.ndarray | None, target: Anchors, source: Anchors | None = None,
                 has_velocity: bool = False, gravity: Any = GRAVITY,
                 extent: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-step affine maps of tube pose vectors: ``x' = A[n] @ x + b[n]``.

    ``P (n_steps, n_dims)`` are the motion's positions, ``Q (n_steps, 4)`` its
    orientations or None, ``source`` the anchors it was built for, ``extent`` the
    diameter of ``P`` if known (:attr:`pft.tube.FlowTube.extent`); velocity
    channels (after the positions) map by the linear part alone. Returns
    ``A (n_steps | 1, d, d)`` and ``b (n_steps | 1, d)``; covariances map as
    ``A Σ Aᵀ``.
    """
    sim = _source_map(P, target, source, gravity, extent)
    k = P.shape[1]
    q0 = k * (2 if has_velocity else 1)
    n = 1 if Q is None else Q.shape[0]
    d = q0 + (0 if Q is None else 4)
    A = np.zeros((n, d, d))
    A[:, :k, :k] = sim.linear
    if has_velocity:
        A[:, k:q0, k:q0] = sim.linear
    b = np.zeros((n, d))
    b[:, :k] = sim.offset - sim.linear @ sim.origin
    if Q is not None:
        A[:, q0:, q0:] = left_matrix(orientation_map(Q, target, source))
    return A, b
