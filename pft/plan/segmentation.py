"""Auto-segmentation by motion variables (thesis sec. 6.3, Alg. 6.4 and 6.5, UPDATEUSINGMOTIONVARS).

Candidate keyframes ``K`` (from :func:`~pft.plan.keyframes.proportional_keyframes`)
are moved one at a time, in order. Keyframe ``K_i`` (the end of activity
``q_i``, the start of ``q_{i+1}``) is searched strictly between ``K_{i−1}``
(already updated) and ``K_{i+1}`` (``K_0`` = first sample, ``K_M`` = last)
and placed at the sample where the effector comes closest to the target
the most important relevant motion variable sets, in the priority order of
sec. 6.3:

1. ``relEffEnd`` of ``q_i``   target ``avg_b(P^b(t) − μ_b)``
2. ``relInit`` of ``q_i``     ``P^eff(K_{i−1}) + μ``
3. ``absEnd`` of ``q_i``      ``μ``
4. ``relEffStart`` of ``q_{i+1}``  ``avg_b(P^b(t) − μ_b)``
5. ``absStart`` of ``q_{i+1}``     ``μ``

Positions (Alg. 6.4) are tried first; a keyframe with no relevant position
variable is tried with the orientation variables (Alg. 6.5; distances are
rotation angles; targets ``Q^eff(K_{i−1}) ⊗ μ`` for relInit and ``μ`` for the
abs modes). A keyframe with neither is *free*: it keeps its candidate and is
left to the recognition optimization (:mod:`pft.plan.optimize`).

Choices the thesis leaves open (documented deviations):

- relEff variables use only points that stay put during their activity
  (``features.static_points``): the offset to a carried object is constant
  through the whole carry and marks no instant (the same rule as the
  anchors of :mod:`pft.normalize`). The point is taken where it is in the
  middle of the candidate segment of that activity and held there: it is
  still then but may be picked up right after, and a target that followed
  it would be met all along the carry.
- The keyframe is not the single closest sample: among the samples within
  the variable's tolerance of the closest approach (:func:`_stretch`) it is
  where the motion stops, found by fitting a minimum-jerk stop to
  :data:`STOP_HALF_WIDTH` seconds either side (:func:`_stop`). Near a stop the
  distance and the speed are flat within the sensor noise for several
  samples; the fit uses the whole slow-down and speed-up.
- Orientation relEff variables are the direction of the ray from ``b`` to the
  effector in ``b``'s frame, a unit 3-vector (as :mod:`pft.features` defines
  them); the distance is the angle between the observed direction and ``μ``.
  Quaternion distances (abs and relInit modes) are the same for q and −q.
- Keyframe goodness ``α N(0, Σ)(δ) = exp(−½ δᵀ Σ'⁻¹ δ)`` with ``δ`` the
  residual at the chosen sample and ``Σ' = Σ + thr² I``: the covariance of
  the variable floored by its relevance threshold, so that a few keyframe
  trials with nearly equal ends do not make every small deviation
  improbable. ``γ`` is the product over the keyframes placed here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Mapping, Sequence

import numpy as np

from ..features import MotionVariable, MotionVariables
from ..geometry import body_direction, qangle, qmul
from ..trajectory import Trajectory
from .keyframes import check_keyframes

PRIORITY = ("relEffEnd", "relInit", "absEnd", "relEffStart", "absStart")
STOP_HALF_WIDTH = 0.7    # seconds each side of a candidate stop that its fit uses (the slow-down of a reach)
MIN_STOP_HALF_WIDTH = 3   # samples


@dataclass(frozen=True, eq=False)
class _Match:
    """What a motion variable asks of the window: ``observed`` should equal ``target`` (both (n_w, d)).

    ``quaternion``: rows are quaternions (compared up to sign); ``direction``: unit vectors (compared
    by angle)."""

    observed: np.ndarray
    target: np.ndarray
    variables: tuple[MotionVariable, ...]
    quaternion: bool
    source: str
    direction: bool = False

    def distance(self) -> np.ndarray:
        if self.quaternion:
            return qangle(self.observed, self.target)
        if self.direction:
            return np.arccos(np.clip(np.einsum("nd,nd->n", self.observed, self.target), -1.0, 1.0))
        return np.linalg.norm(self.observed - self.target, axis=1)

    def aligned(self) -> np.ndarray:
        """``observed`` with quaternions on the target's hemisphere, so that their components vary smoothly."""
        if not self.quaternion:
            return self.observed
        flip = np.einsum("nd,nd->n", self.observed, self.target) < 0
        return np.where(flip[:, None], -self.observed, self.observed)

    @property
    def tolerance(self) -> float:
        """Distances within this of the closest approach count as reaching the target: the
        variable's standard deviation floored by its threshold (quaternion components ≈ half angles)."""
        spread = float(np.mean([v.spread for v in self.variables]))
        return float(np.hypot(spread, _threshold(self.variables))) * (2.0 if self.quaternion else 1.0)

    def goodness(self, j: int) -> float:
        delta = self.observed[j] - self.target[j]
        if self.quaternion and np.dot(self.observed[j], self.target[j]) < 0:
            delta = self.observed[j] + self.target[j]
        return float(np.exp(-0.5 * delta @ np.linalg.solve(_floored(self.variables), delta)))


@dataclass(frozen=True)
class MotionVariableUpdate:
    """Result of :func:`update_using_motion_variables`.

    Attributes
    ----------
    keyframes : ndarray of shape (M − 1,), updated keyframes
    confidence : float, γ, product of the goodness of the keyframes placed by a motion variable
    free : ndarray of bool, shape (M − 1,), keyframes no motion variable applies to
    sources : tuple of str, the variable that placed each keyframe ("" when free)
    """

    keyframes: np.ndarray
    confidence: float
    free: np.ndarray
    sources: tuple[str, ...]

    @property
    def complete(self) -> bool:
        """``u`` of Alg. 6.4: every keyframe was placed by a motion variable."""
        return not bool(self.free.any())


def _relevant(features: MotionVariables, kind: str, mode: str, names: Sequence[str] | None = None
              ) -> list[MotionVariable]:
    return [v for v in features.variables if v.relevant and v.kind == kind and v.mode == mode
            and (names is None or v.name in names)]


def _floored(variables: Sequence[MotionVariable]) -> np.ndarray:
    cov = np.mean([v.cov for v in variables], axis=0)
    return cov + _threshold(variables) ** 2 * np.eye(cov.shape[0])


def _threshold(variables: Sequence[MotionVariable]) -> float:
    return float(max(v.threshold for v in variables))


def _stretch(distance: np.ndarray, tolerance: float) -> tuple[int, int]:
    """The samples ``lo..hi`` (inclusive) around the closest approach whose distance stays within
    ``tolerance`` of the minimum: all of them are consistent with the motion variable."""
    j = int(np.argmin(distance))
    near = distance <= distance[j] + tolerance
    lo = 0 if near[: j + 1].all() else j - int(np.argmin(near[j::-1])) + 1
    hi = len(distance) - 1 if near[j:].all() else j + int(np.argmin(near[j:])) - 1
    return lo, hi


def _stop(x: np.ndarray, lo: int, hi: int, half_width: int) -> int:
    """The sample in ``lo..hi`` where the motion ``x (n, d)`` comes to a stop between two movements.

    A reach ends and the next one begins with zero velocity and acceleration;
    a minimum-jerk movement (Flash & Hogan 1985) leaves and enters a stop as a
    cubic in time. Each candidate ``b`` is scored by the least-squares residual of
    ``x(t) = p + a·max(b − t, 0)³ + c·max(t − b, 0)³`` over ``|t − b| ≤ half_width``
    (``p, a, c`` fitted per candidate, so approach and departure may differ in
    speed and direction); the best-fitting ``b`` is the stop. This uses the whole
    slow-down and speed-up around the boundary, where the distance to the target
    and the speed alone are flat within the sensor noise for several samples.
    """
    b = np.arange(lo, hi + 1)
    t = b[:, None] + np.arange(-half_width, half_width + 1)[None, :]     # (n_b, m)
    inside = (t >= 0) & (t < len(x))
    tau = (t - b[:, None]) / half_width
    A = np.stack([np.ones_like(tau), np.maximum(-tau, 0.0) ** 3, np.maximum(tau, 0.0) ** 3], axis=-1)
    A = A * inside[..., None]
    y = x[np.clip(t, 0, len(x) - 1)] * inside[..., None]              # (n_b, m, d)
    gram = np.einsum("bmi,bmj->bij", A, A) + 1e-9 * np.eye(3)
    coef = np.linalg.solve(gram, np.einsum("bmi,bmd->bid", A, y))
    residual = np.sum((np.einsum("bmi,bid->bmd", A, coef) - y) ** 2, axis=(1, 2)) / inside.sum(axis=1)
    return int(b[np.argmin(residual)])


def _half_width(dt: float, before: int, after: int) -> int:
    """Samples each side of a candidate stop that :func:`_stop` fits: :data:`STOP_HALF_WIDTH` seconds at
    the trial's sample period ``dt``, but no more than the shorter of the two neighbouring candidate
    activities (``before``, ``after`` samples)."""
    return max(MIN_STOP_HALF_WIDTH, min(int(round(STOP_HALF_WIDTH / dt)), before, after))


def _hold_at(mode: str, lo: int, mid: int, hi: int) -> int:
    """The sample at which a point is taken for a relEff target (see the module docstring)."""
    return (mid + hi) // 2 if mode == "relEffStart" else (lo + mid) // 2


def _candidates(kind: str, traj: Trajectory, cur: MotionVariables, nxt: MotionVariables,
                labels: tuple[str, str]) -> Iterator[tuple[str, str, list[MotionVariable]]]:
    """(mode, activity label, relevant variables) in priority order; relEff only to points that stay put."""
    for mode in PRIORITY:
        owner, label = (cur, labels[0]) if mode in ("relEffEnd", "relInit", "absEnd") else (nxt, labels[1])
        names = None
        if mode in ("relEffEnd", "relEffStart"):
            names = [b for b in owner.point_names[1:] if b in traj.names and b in owner.static_points]
        vs = _relevant(owner, kind, mode, names)
        if vs:
            yield mode, label, vs


def _position_match(traj: Trajectory, lo: int, mid: int, hi: int, cur: MotionVariables, nxt: MotionVariables,
                    labels: tuple[str, str]) -> _Match | None:
    eff = traj.P[lo + 1:hi, 0]
    for mode, label, vs in _candidates("P", traj, cur, nxt, labels):
        if mode in ("relEffEnd", "relEffStart"):
            j = _hold_at(mode, lo, mid, hi)
            owner = cur if mode == "relEffEnd" else nxt
            q = traj.Q[j, 0] if traj.has_orientation else None   # the heading a heading-frame offset turns with
            target = np.mean([traj.P[j, traj.index(v.name)] - (v.mean if q is None else owner.offset(v, q))
                              for v in vs], axis=0)
            return _Match(eff, np.broadcast_to(target, eff.shape), tuple(vs), False,
                          f"P {mode} {','.join(v.name for v in vs)} of {label}")
        base = traj.P[lo, 0] if mode == "relInit" else 0.0
        return _Match(eff, np.broadcast_to(base + vs[0].mean, eff.shape), tuple(vs), False, f"P {mode} of {label}")
    return None


def _orientation_match(traj: Trajectory, lo: int, mid: int, hi: int, cur: MotionVariables, nxt: MotionVariables,
                       labels: tuple[str, str]) -> _Match | None:
    if not (traj.has_orientation and cur.has_orientation):
        return None
    w = slice(lo + 1, hi)
    for mode, label, vs in _candidates("Q", traj, cur, nxt, labels):
        if mode in ("relEffEnd", "relEffStart"):
            v = min(vs, key=lambda x: x.spread / x.threshold)   # frames of different points: take the tightest
            b, j = traj.index(v.name), _hold_at(mode, lo, mid, hi)
            observed = body_direction(traj.Q[j, b], traj.P[w, 0] - traj.P[j, b])
            target = np.broadcast_to(v.mean / np.linalg.norm(v.mean), observed.shape)
            return _Match(observed, target, (v,), False, f"Q {mode} {v.name} of {label}", direction=True)
        mu = vs[0].mean / np.linalg.norm(vs[0].mean)
        target = qmul(traj.Q[lo, 0], mu) if mode == "relInit" else mu
        q_eff = traj.Q[w, 0]
        return _Match(q_eff, np.broadcast_to(target, q_eff.shape), tuple(vs), True, f"Q {mode} of {label}")
    return None


def update_using_motion_variables(traj: Trajectory, sequence: Sequence[str],
                                  features: Mapping[str, MotionVariables], keyframes: Sequence[int] | np.ndarray,
                                  *, kinds: Sequence[str] = ("P", "Q")) -> MotionVariableUpdate:
    """UPDATEUSINGMOTIONVARS (Alg. 6.4 positions, then 6.5 orientations) for one trial.

    Parameters
    ----------
    traj : Trajectory, the unsegmented plan trial (n_steps samples)
    sequence : sequence of str, the M activity labels of the plan
    features : mapping label -> MotionVariables, for every label of ``sequence``
    keyframes : sequence of int, shape (M − 1,), candidate keyframes
    kinds : which of ``"P"``, ``"Q"`` to use (both by default)

    Returns
    -------
    MotionVariableUpdate
    """
    n = traj.n_steps
    K = check_keyframes(keyframes, n).copy()
    if len(K) != len(sequence) - 1:
        raise ValueError(f"keyframes: a plan of {len(sequence)} activities needs {len(sequence) - 1} keyframes, "
                         f"got {len(K)}")
    missing = [lb for lb in sequence if lb not in features]
    if missing:
        raise ValueError(f"features: no motion variables for {missing}")
    dt = float(np.median(np.diff(traj.t))) if n > 1 else 1.0   # the median sample period, seconds
    free = np.zeros(len(K), dtype=bool)
    sources = []
    gamma = 1.0
    for i in range(len(K)):
        lo = int(K[i - 1]) if i else 0
        hi = int(K[i + 1]) if i + 1 < len(K) else n - 1
        if hi - lo < 2:
            free[i] = True
            sources.append("")
            continue
        cur, nxt = features[sequence[i]], features[sequence[i + 1]]
        labels = (sequence[i], sequence[i + 1])
        match = _position_match(traj, lo, int(K[i]), hi, cur, nxt, labels) if "P" in kinds else None
        if match is None and "Q" in kinds:
            match = _orientation_match(traj, lo, int(K[i]), hi, cur, nxt, labels)
        if match is None:
            free[i] = True
            sources.append("")
            continue
        lo_j, hi_j = _stretch(match.distance(), match.tolerance)
        j = _stop(match.aligned(), lo_j, hi_j, _half_width(dt, int(K[i]) - lo, hi - int(K[i])))
        K[i] = lo + 1 + j
        gamma *= match.goodness(j)
        sources.append(match.source)
    return MotionVariableUpdate(K, float(gamma), free, tuple(sources))
