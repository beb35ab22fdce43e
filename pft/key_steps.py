"""Key steps: a tube normalized piecewise at the discrete channels' changes, each piece anchored on the
object where that change happens.

The thesis normalizes a motion with one map from its start and end anchors (sec. 4.2, Fig. 4-5) and
builds longer tasks as plans, sequences of activities each normalized with its own anchors (sec. 4.4).
A task whose gripper closes in mid-motion (``ball_to_bin``: down to the ball, close, carry it to the
bin) is one activity with a plan's structure: the relative position effector → ball at the closing is
the same in every demonstration (a motion variable in the sense of sec. 4.1, here measured at the
change instead of at the start or end), but one map honours only the start and the end, so in a new
scene whose ball–bin span differs from the tube's the closing lands off the ball by that difference,
scaled.

Choice: the pieces of sec. 4.4, inside one tube. :func:`key_steps` finds, over the demonstrations,
the changes of a discrete channel that every demonstration makes the same number of times, and at each
the point (other than the effector) that stays where it started until then with the offset
``P^b − P^eff`` consistent across the demonstrations (spread under the same ``ε · scale`` threshold as
:mod:`pft.features`, in the start heading's frame where the task's relEff offsets are). A change
where the hand stays within ``MIN_SPAN_RATIO`` of the motion's extent of its start or its end is
dropped: the start and end anchors already place it. The key steps are found at pre-learning
(:func:`pft.prelearn.prelearn`) and kept in the entry's ``extra``; entries learned without them keep
the single map. :func:`piecewise_maps` then maps each segment between anchors (start, key steps,
end) with its own similarity (:func:`pft.normalize.position_map`: scale, rotation about the vertical,
translation, exact at the segment's first anchor), the tube's own mean at a key step taken onto the
object's position minus the learned offset, and its mean at the end onto the end anchor. What a rotation
about the vertical cannot match at the segment's last anchor (two spans that rise differently; the
demonstrations, each normalized with one map, end off their anchors by the same) is drawn in as a
translation over the segment (minimum-jerk in its time, its rate added to the velocity channels), so the
tube's mean at every key step and at the end lands exactly where the anchors say, whatever the map of the
whole motion would do between.
Adjacent maps are blended over ``BLEND`` of the shorter segment on each side of a key step
(minimum-jerk weight; the key point's image and the scale interpolated, the rotation slerped), so the
mean has no jump; every per-step map is a similarity with a positive scale, so ``A Σ Aᵀ`` stays
positive definite. Velocity channels map by each step's linear part, as the single map's do (the
blend's own rate of change is not added). Orientations keep the whole motion's map
(:func:`pft.normalize.orientation_map`). A 3-D task without a key step (or a tube whose
discrete channel does not change as its demonstrations did) is one segment: the single map, with the
end error drawn in the same way where its anchors give an end (a fixed end, or a consistent start-to-end
shift: :func:`pft.normalize.anchors`), so a scene whose start and end differ in
height otherwise than the demonstrations' did still ends where its end anchor says. A 2-D tube, and a
task with neither a key step nor an anchored end, keep the single map.

Who uses it: execution (:func:`pft.execute.tube_for`, the executor service and ``pft bench execution``).
Recognition (:meth:`pft.entry.TaskEntry.tube_for` by default) keeps the single map: on validation scenes
the piecewise tubes recognized no motion more, and the decision rule calibrated on them decided fewer early.

The alternative, one time-varying warp interpolating the key steps' similarities over the whole
motion, blends every step between two maps; the pieces keep each segment one similarity and a translation (the shape the
thesis' normalization gives a motion between two anchors) except near a key step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .features import MotionVariable, MotionVariables, heading_rotation, position_scale
from .geometry import diameter, left_matrix
from .normalize import MIN_SPAN_RATIO, Anchors, Similarity, orientation_map, position_map
from .trajectory import State, Trajectory

BLEND = 0.2        # fraction of the shorter adjoining segment blended on each side of a key step
EXTRA_KEY = "key_steps"   # where a TaskEntry's extra holds them


@dataclass(frozen=True, eq=False)
class KeyStep:
    """The ``change``-th change (0: the first) of discrete channel ``channel``, at which the effector stands at
    ``variable``'s offset ``P^b − P^eff (n_dims,)`` from point ``variable.name`` (mode ``relEffKey``)."""

    channel: str
    change: int
    variable: MotionVariable

    def to_dict(self) -> dict[str, Any]:
        return {"channel": self.channel, "change": self.change, "variable": self.variable.to_dict()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "KeyStep":
        try:
            return cls(str(d["channel"]), int(d["change"]), MotionVariable.from_dict(d["variable"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"key step: missing or malformed field {exc}") from None


def changes(values: np.ndarray) -> np.ndarray:
    """Indexes ``i > 0`` where the discrete series ``values (T,)`` differs from the sample before."""
    values = np.asarray(values)
    return np.flatnonzero(values[1:] != values[:-1]) + 1


def _frames(demos: Sequence[Trajectory], features: MotionVariables) -> np.ndarray:
    """Per demonstration the rotation ``(K, 3, 3)`` whose transpose takes a world offset into the frame
    the task's relEff offsets are measured in (identity: the world frame)."""
    k = demos[0].n_dims
    if features.heading_ref is None or features.heading_axis is None:
        return np.broadcast_to(np.eye(k), (len(demos), k, k))
    return np.stack([heading_rotation(features.heading_ref, d.Q[0, 0], features.heading_axis) for d in demos])


def _relation(demos: Sequence[Trajectory], steps: np.ndarray, R: np.ndarray, threshold: float
              ) -> MotionVariable | None:
    """The point with the most consistent offset to the effector at ``steps (K,)``, among those still where
    they started; None when none is consistent."""
    best = None
    for b, name in enumerate(demos[0].names[1:], start=1):
        moved = max(float(np.linalg.norm(d.P[c, b] - d.P[0, b])) for d, c in zip(demos, steps))
        if moved >= threshold:
            continue
        off = np.stack([R[k].T @ (d.P[c, b] - d.P[c, 0]) for k, (d, c) in enumerate(zip(demos, steps))])
        mean = off.mean(axis=0)
        cov = (off - mean).T @ (off - mean) / len(off)
        spread = float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))
        if spread < threshold and (best is None or spread < best.spread):
            best = MotionVariable("P", "relEffKey", name, mean, cov, spread, threshold, True)
    return best


def _between_anchors(demos: Sequence[Trajectory], steps: np.ndarray) -> bool:
    """The effector at ``steps (K,)`` is away from its start and its end in every demonstration."""
    for d, c in zip(demos, steps):
        reach = MIN_SPAN_RATIO * diameter(d.P[:, 0])
        if min(np.linalg.norm(d.P[c, 0] - d.P[0, 0]), np.linalg.norm(d.P[c, 0] - d.P[-1, 0])) <= reach:
            return False
    return True


def key_steps(demos: Sequence[Trajectory], features: MotionVariables) -> tuple[KeyStep, ...]:
    """The key steps of a task from its demonstrations (module docstring), in the order of the changes of
    each discrete channel."""
    threshold = features.eps * position_scale(demos)
    R = _frames(demos, features)
    out = []
    for channel in sorted(demos[0].D):
        per_demo = [changes(d.D[channel]) for d in demos]
        if len({len(c) for c in per_demo}) != 1:
            continue
        for j in range(len(per_demo[0])):
            steps = np.array([c[j] for c in per_demo])
            if not _between_anchors(demos, steps):
                continue
            v = _relation(demos, steps, R, threshold)
            if v is not None:
                out.append(KeyStep(channel, j, v))
    return tuple(out)


def from_extra(extra: Mapping[str, Any]) -> tuple[KeyStep, ...]:
    """The key steps a TaskEntry's ``extra`` holds (none for entries learned without them)."""
    return tuple(KeyStep.from_dict(d) for d in extra.get(EXTRA_KEY, ()))


def tube_key_steps(tube, keys: Sequence[KeyStep]) -> list[tuple[int, KeyStep]] | None:
    """``(tube step, key step)`` of each key step in ``tube``'s most likely discrete values, in step order;
    None when the tube's channel changes another number of times than its key steps need."""
    names = [c.name for c in tube.discrete]
    out = []
    for key in keys:
        if key.channel not in names:
            return None
        ch = tube.discrete[names.index(key.channel)]
        idx = changes(np.asarray(ch.values)[np.argmax(ch.log_prob[:, :-1], axis=1)])
        if key.change >= len(idx):
            return None
        out.append((int(idx[key.change]), key))
    out.sort(key=lambda x: x[0])
    steps = [s for s, _ in out]
    if len(set(steps)) != len(steps) or (steps and (steps[0] <= 0 or steps[-1] >= tube.n_steps - 1)):
        return None
    return out


def _key_points(keyed: list[tuple[int, KeyStep]], tube, state: State, features: MotionVariables
                ) -> tuple[np.ndarray, np.ndarray]:
    """The key steps' points in the tube's frame (its own mean there) and in ``state`` (the object plus the
    learned offset, turned by the current heading), both ``(n_keys, 3)``."""
    names = list(state.names)
    src, dst = [], []
    for step, key in keyed:
        v = key.variable
        if v.name not in names:
            raise ValueError(f"state: the task's key step needs point {v.name!r}, the environment has {names}")
        src.append(tube.positions[step])
        dst.append(state.P[names.index(v.name)] - features.offset(v, state.Q[0]))
    return np.array(src).reshape(-1, 3), np.array(dst).reshape(-1, 3)


def _segment_maps(bounds: list[int], src: np.ndarray, dst: list, positions: np.ndarray,
                  target: Anchors, source: Anchors | None, gravity: Any) -> tuple[list[Similarity], np.ndarray]:
    """One similarity per segment between anchors ``src[i] → dst[i]`` (rows: start, key steps, end) at steps
    ``bounds`` (:func:`pft.normalize.position_map`, exact at the segment's first anchor), and the error
    ``(n_segments, 3)`` it leaves between the tube's own mean ``positions (n_steps, 3)`` at the segment's last
    step and its anchor (a rotation about the vertical cannot match the rise of two different spans, and the
    demonstrations normalized with one map each end off their anchors by theirs); a segment with no target end
    (``dst[-1]`` None) keeps the previous segment's scale and rotation and no error."""
    maps: list[Similarity] = []
    errors = np.zeros((len(bounds) - 1, 3))
    heading = None if source is None else source.heading
    for i in range(len(bounds) - 1):
        if dst[i + 1] is None:
            maps.append(Similarity(src[i], dst[i], maps[-1].scale, maps[-1].R))
            continue
        span = Anchors(dst[i], dst[i + 1], target.q_start, None, target.heading)
        maps.append(position_map(src[i], src[i + 1], span, diameter(positions[bounds[i]:bounds[i + 1] + 1]),
                                 gravity, heading))
        errors[i] = dst[i + 1] - maps[i].apply(positions[bounds[i + 1]])
    return maps, errors


def _segment_offsets(maps: list[Similarity], errors: np.ndarray, bounds: list[int], times: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Per segment and step the translation ``(n_segments, n_steps, 3)`` of its map with its end error drawn in
    over the segment (minimum-jerk in its own time), and that draw's rate ``(n_segments, n_steps, 3)`` per s."""
    from .execute.grasp import min_jerk   # here: pft.execute imports pft.entry, which imports this module
    b = np.empty((len(maps), len(times), 3))
    rate = np.empty_like(b)
    for i, m in enumerate(maps):
        t0, t1 = times[bounds[i]], times[bounds[i + 1]]
        span = max(float(t1 - t0), 1e-9)
        w, dw = min_jerk((times - t0) / span)
        b[i] = (m.offset - m.linear @ m.origin) + w[:, None] * errors[i]
        rate[i] = np.where(((times >= t0) & (times <= t1))[:, None], dw[:, None] / span * errors[i], 0.0)
    return b, rate


def _blend(A: np.ndarray, b: np.ndarray, maps: list[Similarity], offsets: np.ndarray, bounds: list[int],
           src: np.ndarray) -> None:
    """Blend, in place, the per-step position maps ``A (n, 3, 3)``, ``b (n, 3)`` across each key step (module
    docstring): the key point's image and the scale interpolated, the rotation slerped."""
    from .execute.grasp import min_jerk   # here: pft.execute imports pft.entry, which imports this module
    for i in range(1, len(bounds) - 1):
        c = bounds[i]
        h = max(1, int(round(BLEND * min(c - bounds[i - 1], bounds[i + 1] - c))))
        n = np.arange(max(c - h, 0), min(c + h, bounds[-1]) + 1)
        w = min_jerk((n - (c - h)) / (2.0 * h))[0]
        m0, m1 = maps[i - 1], maps[i]
        s = (1.0 - w) * m0.scale + w * m1.scale
        R = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([m0.R, m1.R])))(w).as_matrix()
        y = (1.0 - w)[:, None] * (m0.linear @ src[i] + offsets[i - 1, n]) \
            + w[:, None] * (m1.linear @ src[i] + offsets[i, n])
        A[n] = s[:, None, None] * R
        b[n] = y - np.einsum("nij,j->ni", A[n], src[i])


def piecewise_maps(tube, keys: Sequence[KeyStep], state: State, features: MotionVariables, target: Anchors,
                   source: Anchors | None, gravity: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-step affine maps ``A (n_steps, d, d)``, ``b (n_steps, d)`` of ``tube``'s pose vectors into ``state``
    (as :func:`pft.normalize.channel_maps`), piecewise at ``keys`` (module docstring); without a key step (none
    learned, or a tube whose channel changes otherwise) one segment, the single map with its end error drawn
    in; None where the single map applies as it is (a 2-D tube, or no key step and ``target.end`` None)."""
    if tube.n_dims != 3:
        return None
    keyed = (tube_key_steps(tube, keys) if keys else None) or []
    if not keyed and target.end is None:
        return None
    P = tube.positions
    k_src, k_dst = _key_points(keyed, tube, state, features)
    start = P[0] if source is None else source.start
    end = P[-1] if source is None or source.end is None else source.end
    src = np.vstack([start, k_src, end])
    dst = [target.start, *k_dst, target.end]
    bounds = [0, *(s for s, _ in keyed), tube.n_steps - 1]
    maps, errors = _segment_maps(bounds, src, dst, P, target, source, gravity)
    offsets, rates = _segment_offsets(maps, errors, bounds, np.asarray(tube.time_mean, float))
    seg = np.searchsorted(np.array(bounds[1:-1]), np.arange(tube.n_steps), side="right")
    steps = np.arange(tube.n_steps)
    A3 = np.stack([m.linear for m in maps])[seg]
    b3 = offsets[seg, steps]
    _blend(A3, b3, maps, offsets, bounds, src)
    q0 = 3 * (2 if tube.has_velocity else 1)
    d = q0 + (4 if tube.has_orientation else 0)
    A = np.zeros((tube.n_steps, d, d))
    b = np.zeros((tube.n_steps, d))
    A[:, :3, :3], b[:, :3] = A3, b3
    if tube.has_velocity:
        A[:, 3:6, 3:6], b[:, 3:6] = A3, rates[seg, steps]
    if tube.has_orientation:
        A[:, q0:, q0:] = left_matrix(orientation_map(tube.orientations, target, source))
    return A, b
