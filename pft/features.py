"""Motion variables (thesis sec. 4.1, Alg. 4.2): which features stay constant across demonstrations.

For every channel kind X ∈ {C, D, P, Q} and mode

- ``absStart``   X(0) of the effector (C, D: of the channel),
- ``absEnd``     X(N),
- ``relInit``    Δ(X(0), X(N)), the change from start to end,
- ``relEffStart`` P: P^b(0) − P^eff(0); Q: the direction from b to the effector in b's frame,
  ``(Q^b)⁻¹ (P^eff − P^b) Q^b / ‖P^eff − P^b‖`` at the first sample, for every other point b,
- ``relEffEnd``  the same at the last sample,

a Gaussian ⟨μ, Σ⟩ is fitted over the K demonstrations, with Δ = X₂ − X₁
(Q: X₁⁻¹ X₂). C and D have no relEff modes.

Quaternion modes (absStart, absEnd, relInit) are fitted sign-invariantly: μ
is the eigenvector mean of the samples (:func:`pft.geometry.qmean`) and Σ the
covariance about μ of the samples taken in μ's hemisphere, so a tool pointing
down (w ≈ 0, where a w ≥ 0 sign convention flips) has a tight spread.

Deviations from the thesis (documented):

- Relevance: the thesis compares the largest covariance eigenvalue (units²)
  against ε·range (units); we compare the spread ``sqrt(max eig Σ)`` (a
  standard deviation, same units as the data) with ``ε · scale``, where
  ``scale`` is the motion's extent for P (:func:`position_scale`: the largest
  diameter of one demonstration's effector path, which turning the scene leaves
  unchanged), 2 for quaternion components and unit directions, and the
  channel's range (at least 1) for C and D. ``EPSILON`` is the default ε.
- Q relEff: the thesis takes ``(Q^b)⁻¹ TOQUATERNION(P^eff − P^b)``, whose roll
  about the ray is arbitrary (the minimal rotation of +x onto the ray), so the
  same direction in b's frame gives quaternions far apart once the scene is
  rotated. We keep what it means, the direction of the ray in b's frame, as a
  unit 3-vector; it is invariant under any rotation of the whole scene.
- P relEff under gravity: where the demonstrations start with orientations
  that vary in the world about a ``gravity`` axis (Q absStart not
  consistent, 3-D), P relEffStart and relEffEnd are measured in the frame
  of the effector's start heading, ``R_kᵀ (P^b − P^eff)`` with ``R_k`` the
  twist about the vertical (:func:`heading_rotation`) taking the mean start
  orientation onto demonstration k's, instead of the world frame. A
  demonstrator faces the task, so "beside the bowl" or "around the left
  post" is an offset in the frame the hand starts in; in world axes the same
  offset turns with every scene and is never consistent. Where every
  demonstration starts with one orientation the two frames differ by a
  constant rotation and the world frame is kept. ``gravity=None`` is the
  thesis' world frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Sequence

import numpy as np

from .geometry import body_direction, diameter, qdiff, qinv, qmean_aligned, qmul, quat_to_matrix
from .trajectory import Trajectory

EPSILON = 0.05
MODES = ("absStart", "absEnd", "relInit", "relEffStart", "relEffEnd")
KINDS = ("C", "D", "P", "Q")
QUATERNION_SCALE = 2.0


@dataclass(frozen=True, eq=False)
class MotionVariable:
    """One candidate motion variable ⟨μ, Σ, relevant⟩ of kind ``kind`` and ``mode``.

    ``name`` is the channel name for C/D, the effector's name for P/Q in the
    abs and relInit modes, and the other point's name in relEff modes.
    ``mean (dim,)``, ``cov (dim, dim)``; ``spread`` and ``threshold`` are in
    the units of the data.
    """

    kind: str
    mode: str
    name: str
    mean: np.ndarray
    cov: np.ndarray
    spread: float
    threshold: float
    relevant: bool

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.kind, self.mode, self.name)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "mode": self.mode, "name": self.name, "mean": self.mean.tolist(),
                "cov": self.cov.tolist(), "spread": self.spread, "threshold": self.threshold,
                "relevant": self.relevant}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MotionVariable":
        try:
            return cls(str(d["kind"]), str(d["mode"]), str(d["name"]), np.asarray(d["mean"], dtype=float),
                       np.asarray(d["cov"], dtype=float), float(d["spread"]), float(d["threshold"]),
                       bool(d["relevant"]))
        except KeyError as exc:
            raise ValueError(f"motion variable: missing field {exc.args[0]!r}") from None


@dataclass(frozen=True, eq=False)
class MotionVariables:
    """The tuple of features 𝓕 of a task, plus which points stayed put in every demonstration, and,
    where the P relEff offsets are in the start heading's frame (module docstring), that frame's
    reference orientation and vertical (both None: world frame)."""

    variables: tuple[MotionVariable, ...]
    eps: float
    point_names: tuple[str, ...]
    static_points: tuple[str, ...]
    n_dims: int
    has_orientation: bool
    heading_ref: np.ndarray | None = None    # (4,) mean start orientation of a heading frame, or None
    heading_axis: np.ndarray | None = None   # (3,) unit vertical of that frame, or None (world frame)

    def offset(self, v: MotionVariable, q_start: np.ndarray) -> np.ndarray:
        """The world-frame offset ``P^b − P^eff (n_dims,)`` of P relEff variable ``v`` for an effector
        that starts with orientation ``q_start (4,)`` (``v.mean`` itself in the world frame)."""
        if self.heading_ref is None or self.heading_axis is None:
            return v.mean
        return heading_rotation(self.heading_ref, q_start, self.heading_axis) @ v.mean

    def relevant(self) -> list[MotionVariable]:
        return [v for v in self.variables if v.relevant]

    def get(self, kind: str, mode: str, name: str) -> MotionVariable | None:
        for v in self.variables:
            if v.key == (kind, mode, name):
                return v
        return None

    @cached_property
    def _ranked(self) -> dict[tuple[str, str], list[MotionVariable]]:
        ranked: dict[tuple[str, str], list[MotionVariable]] = {}
        for v in sorted(self.relevant(), key=lambda v: v.spread / v.threshold):
            ranked.setdefault((v.kind, v.mode), []).append(v)
        return ranked

    def best(self, kind: str, mode: str, names: Sequence[str] | None = None) -> MotionVariable | None:
        """The relevant variable of ``kind``/``mode`` with the smallest spread/threshold ratio."""
        for v in self._ranked.get((kind, mode), ()):
            if names is None or v.name in names:
                return v
        return None

    def __str__(self) -> str:
        rows = [f"motion variables (ε = {self.eps}; relevant if spread < threshold)",
                f"{'kind':4} {'mode':11} {'point/channel':14} {'relevant':8} {'spread':>9} {'threshold':>9}  mean"]
        for v in self.variables:
            mean = np.array2string(v.mean, precision=3, suppress_small=True, separator=", ")
            rows.append(f"{v.kind:4} {v.mode:11} {v.name:14} {'yes' if v.relevant else 'no':8} "
                        f"{v.spread:9.4g} {v.threshold:9.4g}  {mean}")
        return "\n".join(rows)

    def to_dict(self) -> dict[str, Any]:
        out = {"eps": self.eps, "point_names": list(self.point_names), "static_points": list(self.static_points),
               "n_dims": self.n_dims, "has_orientation": self.has_orientation,
               "variables": [v.to_dict() for v in self.variables]}
        if self.heading_ref is not None and self.heading_axis is not None:
            out["heading_ref"], out["heading_axis"] = self.heading_ref.tolist(), self.heading_axis.tolist()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MotionVariables":
        try:
            heading = [_optional_vector(d, k, n) for k, n in (("heading_ref", 4), ("heading_axis", 3))]
            return cls(tuple(MotionVariable.from_dict(v) for v in d["variables"]), float(d["eps"]),
                       tuple(d["point_names"]), tuple(d["static_points"]), int(d["n_dims"]),
                       bool(d["has_orientation"]), *heading)
        except KeyError as exc:
            raise ValueError(f"motion variables: missing field {exc.args[0]!r}") from None


def _optional_vector(d: dict[str, Any], key: str, size: int) -> np.ndarray | None:
    """``d[key]`` as a finite vector of ``size`` values, or None when absent."""
    if d.get(key) is None:
        return None
    try:
        v = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        raise ValueError(f"motion variables: {key} must be {size} finite numbers, got {d[key]!r}")
    return v


def check_demos(demos: Sequence[Trajectory], name: str = "demos") -> list[Trajectory]:
    """Validate that ``demos`` is a non-empty list of compatible trajectories."""
    demos = list(demos)
    if not demos:
        raise ValueError(f"{name}: at least one demonstration is needed")
    first = demos[0]
    for k, d in enumerate(demos):
        if not isinstance(d, Trajectory):
            raise TypeError(f"{name}[{k}]: expected a Trajectory, got {type(d).__name__}")
        if d.names != first.names:
            raise ValueError(f"{name}[{k}]: points {list(d.names)} differ from {name}[0]'s {list(first.names)}")
        if d.n_dims != first.n_dims:
            raise ValueError(f"{name}[{k}]: n_dims {d.n_dims} differs from {name}[0]'s {first.n_dims}")
        if set(d.C) != set(first.C) or set(d.D) != set(first.D):
            raise ValueError(f"{name}[{k}]: channels C={sorted(d.C)} D={sorted(d.D)} differ from "
                             f"{name}[0]'s C={sorted(first.C)} D={sorted(first.D)}")
        if d.has_orientation != first.has_orientation:
            raise ValueError(f"{name}[{k}]: orientation given in some demonstrations but not others")
    return demos


def _fit(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean, covariance (ddof 0 so one demo gives zero spread) and spread of samples (K, dim)."""
    mean = samples.mean(axis=0)
    centred = samples - mean
    cov = centred.T @ centred / samples.shape[0]
    spread = float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))
    return mean, cov, spread


def _fit_quaternions(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Sign-invariant mean, covariance about it (ddof 0) and spread of quaternions (K, 4)."""
    mean, aligned = qmean_aligned(samples)
    centred = aligned - mean
    cov = centred.T @ centred / samples.shape[0]
    return mean, cov, float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))


def _variable(kind: str, mode: str, name: str, samples: np.ndarray, threshold: float,
              quaternion: bool = False) -> MotionVariable:
    mean, cov, spread = _fit_quaternions(samples) if quaternion else _fit(samples)
    # zero spread: the same in every demonstration, relevant even where the scale is 0
    return MotionVariable(kind, mode, name, mean, cov, spread, threshold, spread < threshold or spread == 0.0)


def _channel_variables(kind: str, demos: list[Trajectory], eps: float) -> list[MotionVariable]:
    out = []
    channels = demos[0].C if kind == "C" else demos[0].D
    for ch in channels:
        series = [np.asarray((d.C if kind == "C" else d.D)[ch], dtype=float) for d in demos]
        scale = max(float(np.ptp(np.concatenate(series))), 1.0 if kind == "D" else 0.0) or 1.0
        start = np.array([[s[0]] for s in series])
        end = np.array([[s[-1]] for s in series])
        for mode, samples in (("absStart", start), ("absEnd", end), ("relInit", end - start)):
            out.append(_variable(kind, mode, ch, samples, eps * scale))
    return out


def position_scale(demos: Sequence[Trajectory]) -> float:
    """Extent of the motion: the largest diameter (:func:`pft.geometry.diameter`) of any one
    demonstration's effector path, in position units; no rotation of the scene changes it.

    Per demonstration, not over all of them pooled: demonstrations placed apart
    in varied environments would otherwise inflate the thresholds with their
    placement and make start-to-end shifts of randomly turned motions look relevant.
    """
    return max(diameter(d.P[:, 0]) for d in demos)


def check_gravity(gravity: Any) -> np.ndarray | None:
    """``gravity`` as a unit 3-vector (the vertical axis, either sign), or None for the thesis' frames."""
    if gravity is None:
        return None
    try:
        g = np.asarray(gravity, dtype=float)
    except (TypeError, ValueError):
        g = np.zeros(0)
    if g.shape != (3,) or not np.all(np.isfinite(g)) or not np.linalg.norm(g) > 0:
        raise ValueError(f"gravity: expected None or a finite non-zero 3-vector, got {gravity!r}")
    return g / np.linalg.norm(g)


def heading_rotation(q_from: np.ndarray, q_to: np.ndarray, g: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) about unit axis ``g (3,)`` of the twist (swing–twist decomposition)
    of ``q_to ⊗ q_from⁻¹`` (quaternions (4,)); the identity for a half-turn swing, whose twist is
    undefined. q and −q give the same twist."""
    offset = qmul(np.asarray(q_to, float), qinv(np.asarray(q_from, float)))
    twist = np.append(offset[0], (offset[1:] @ g) * g)
    norm = float(np.linalg.norm(twist))
    if norm < 1e-6:
        return np.eye(3)
    return quat_to_matrix(twist / norm)


def _heading_frame(demos: list[Trajectory], q_start: MotionVariable | None,
                   gravity: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """``(heading_ref (4,), axis (3,))`` where P relEff offsets are measured in the start heading's
    frame (3-D, orientation, a ``gravity`` axis, Q absStart not consistent), else None."""
    g = check_gravity(gravity)
    if g is None or q_start is None or demos[0].n_dims != 3 or q_start.spread < q_start.threshold:
        return None
    return q_start.mean / np.linalg.norm(q_start.mean), g


def _rel_eff(demos: list[Trajectory], frame: tuple[np.ndarray, np.ndarray] | None,
             p_thr: float) -> list[MotionVariable]:
    """P relEffStart and relEffEnd of every other point, in the world or the heading frame."""
    names = demos[0].names
    P0 = np.stack([d.P[0] for d in demos])   # (K, B, k)
    PN = np.stack([d.P[-1] for d in demos])
    off0, offN = P0[:, 1:] - P0[:, :1], PN[:, 1:] - PN[:, :1]   # (K, B-1, k), P^b − P^eff
    if frame is not None:
        R = np.stack([heading_rotation(frame[0], d.Q[0, 0], frame[1]) for d in demos])   # (K, 3, 3)
        off0, offN = np.einsum("kji,kbj->kbi", R, off0), np.einsum("kji,kbj->kbi", R, offN)
    out = []
    for b in range(1, len(names)):
        out += [_variable("P", "relEffStart", names[b], off0[:, b - 1], p_thr),
                _variable("P", "relEffEnd", names[b], offN[:, b - 1], p_thr)]
    return out


def identify_motion_variables(demos: Sequence[Trajectory], *, eps: float = EPSILON,
                              gravity: Any = None) -> MotionVariables:
    """IDENTIFYMOTIONVARS (Alg. 4.2) over demonstrations of one task.

    Parameters
    ----------
    demos : sequence of Trajectory
        K ≥ 1 demonstrations with the same points and channels.
    eps : float
        Relevance ratio ε (see the module docstring).
    gravity : 3-vector or None
        The vertical axis of 3-D motions: P relEff offsets in the start heading's frame where the
        start orientation varies (see the module docstring); None: the world frame (the thesis').

    Returns
    -------
    MotionVariables
    """
    demos = check_demos(demos)
    if not eps > 0:
        raise ValueError(f"eps: expected a positive ratio, got {eps}")
    check_gravity(gravity)
    first = demos[0]
    names = first.names
    p_thr = eps * position_scale(demos)
    q_thr = eps * QUATERNION_SCALE
    P0 = np.stack([d.P[0] for d in demos])   # (K, B, k)
    PN = np.stack([d.P[-1] for d in demos])
    out = _channel_variables("C", demos, eps) + _channel_variables("D", demos, eps)
    eff = names[0]
    out += [_variable("P", "absStart", eff, P0[:, 0], p_thr), _variable("P", "absEnd", eff, PN[:, 0], p_thr),
            _variable("P", "relInit", eff, PN[:, 0] - P0[:, 0], p_thr)]
    frame = None
    if first.has_orientation:
        Q0 = np.stack([d.Q[0] for d in demos])
        QN = np.stack([d.Q[-1] for d in demos])
        q_vars = [_variable("Q", "absStart", eff, Q0[:, 0], q_thr, quaternion=True),
                  _variable("Q", "absEnd", eff, QN[:, 0], q_thr, quaternion=True),
                  _variable("Q", "relInit", eff, qdiff(Q0[:, 0], QN[:, 0]), q_thr, quaternion=True)]
        frame = _heading_frame(demos, q_vars[0], gravity)
        out += _rel_eff(demos, frame, p_thr) + q_vars
        for b in range(1, len(names)):
            for mode, P, Q in (("relEffStart", P0, Q0), ("relEffEnd", PN, QN)):
                out.append(_variable("Q", mode, names[b], body_direction(Q[:, b], P[:, 0] - P[:, b]), q_thr))
    else:
        out += _rel_eff(demos, None, p_thr)
    moved = np.linalg.norm(PN[:, 1:] - P0[:, 1:], axis=-1).max(axis=0) if len(names) > 1 else np.zeros(0)
    static = tuple(n for n, m in zip(names[1:], moved) if m < p_thr)
    heading = (None, None) if frame is None else frame
    return MotionVariables(tuple(out), float(eps), names, static, first.n_dims, first.has_orientation, *heading)
