"""Compliance from the tube (thesis sec. 8.1.1): stiff where the tube is narrow, compliant where it is wide.

The law
-------
Per sample, with the tube's position covariance ``Σ = V diag(σ²) Vᵀ`` (m²),

    K = V diag(clip(k_max · σ_stiff / σ, k_min, k_max)) Vᵀ      (N/m)

that is ``K = k_max σ_stiff Σ^(-1/2)`` clipped to the robot's range. This is the stationary
feedback gain of minimal-intervention control (Todorov & Jordan 2002; Calinon, "A tutorial on
task-parameterized movement learning and retrieval", Intell. Serv. Robot. 2016, the LQT of
pbdlib): tracking cost ``Σ⁻¹`` and control cost ``r`` on a unit-mass double integrator give,
per principal axis, the Riccati gain ``K_p = √(q/r) = 1/(σ√r)``; ``r`` is set by ``σ_stiff``,
the spread that earns ``k_max``. So a push of a given force moves the arm by a distance in
proportion to the tube's width there. The rotational stiffness (N·m/rad, about the effector's
axes) follows the same law from the orientation spread in the effector's frame,
``Σ_ω = J Σ_q Jᵀ`` with ``J = 2 L(q̄⁻¹)[1:]`` (the rotation vector of ``q̄⁻¹ q``), per axis.

Limits: the law is per sample, with no look-ahead (a Riccati pass over the horizon would
stiffen ahead of a narrowing); damping is the driver's (critical for the commanded K). The
deflection under a push is ``K⁻¹ F``, whose norm is ``‖F‖ √(uᵀ Σ u) / (k_max σ_stiff)`` for a
push along ``u``: in proportion to the tube's width along the push wherever K is not clipped.
On an arm, the joints' Coulomb friction holds back part of the push, by a share that depends on
the posture, so a ratio of deflections there falls somewhat short of the ratio of widths.

Near an obstacle
----------------
Where the path passes an obstacle with a gap ``g`` (m, the effector's clearance there), the arm's
error must stay within ``g`` at the tube's bound ``M`` (``limits.max_mahalanobis``) standard
deviations, whatever the tube's width: the gap's information is added to the tube's, as the goal's
is (:mod:`pft.execute.goal`), and the stiffness is computed from (:func:`clearance_covariance`)

    Σ_g = (Σ⁻¹ + (M / g)² I)⁻¹

with ``g`` floored at ``limits.clearance`` and, at each sample, the smallest gap within
:data:`CLEARANCE_HOLD` before or after it (:func:`held_gap`): an impedance controller that was
compliant until the closest pass would still carry the error it built up there. Far from every
obstacle ``(M / g)²`` vanishes and the compliance is the tube's. A turn of the effector by θ
moves its bulk by at most ``L θ`` (``L`` its farthest point from the reference point), so the
rotational stiffness is at least the law's for the spread ``g / (M L)``
(:func:`clearance_rotational_stiffness`). Being stiff only where the gap is small keeps the arm
compliant elsewhere, and the impedance controller's lag small where it could
bring the arm into the obstacle.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter1d

from ..geometry import left_matrix, qinv
from ..tube import FlowTube, layout
from .limits import ExecutionLimits

SIGMA_STIFF = 0.005          # m, the positional spread that earns k_max
SIGMA_STIFF_ROTATION = 0.05  # rad, the angular spread that earns kr_max
CLEARANCE_HOLD = 0.5         # s either side of a close pass the stiffness it asks for holds


def translational_stiffness(cov: np.ndarray, limits: ExecutionLimits) -> np.ndarray:
    """Stiffness ``(T, 3, 3)`` N/m, symmetric positive definite, from position covariances ``cov (T, 3, 3)`` m²."""
    w, v = np.linalg.eigh(cov)
    sigma = np.sqrt(np.maximum(w, 1e-18))
    k = np.clip(limits.k_max * SIGMA_STIFF / sigma, limits.k_min, limits.k_max)
    K = (v * k[:, None, :]) @ np.swapaxes(v, -1, -2)
    return 0.5 * (K + np.swapaxes(K, -1, -2))


def angular_spread(q: np.ndarray, cov_q: np.ndarray) -> np.ndarray:
    """Standard deviations ``(T, 3)`` rad about the effector's axes, from the mean quaternions ``q (T, 4)``
    and their covariances ``cov_q (T, 4, 4)`` (quaternion components)."""
    J = 2.0 * left_matrix(qinv(q))[:, 1:, :]
    cov_w = J @ cov_q @ np.swapaxes(J, -1, -2)
    return np.sqrt(np.maximum(np.diagonal(cov_w, axis1=-2, axis2=-1), 1e-18))


def rotational_stiffness(spread: np.ndarray | None, n: int, limits: ExecutionLimits) -> np.ndarray:
    """Stiffness ``(n, 3)`` N·m/rad about the effector's axes from ``spread (n, 3)`` rad; without a learned
    orientation (``None``) the orientation is held at ``kr_max``."""
    if spread is None:
        return np.full((n, 3), limits.kr_max)
    return np.clip(limits.kr_max * SIGMA_STIFF_ROTATION / spread, limits.kr_min, limits.kr_max)


def step_stiffness(tube: FlowTube, step: int, limits: ExecutionLimits) -> tuple[np.ndarray, np.ndarray]:
    """Translational ``(3, 3)`` N/m and rotational ``(3,)`` N·m/rad stiffness at one tube ``step``: what an
    execution commands there, without planning it (e.g. its first setpoint)."""
    if not 0 <= step < tube.n_steps:
        raise ValueError(f"step: expected a tube step in [0, {tube.n_steps - 1}], got {step!r}")
    K = translational_stiffness(tube.cov[step:step + 1, :3, :3], limits)[0]
    if not tube.has_orientation:
        return K, rotational_stiffness(None, 1, limits)[0]
    q0 = layout(3, tube.has_velocity, False)[1]
    spread = angular_spread(tube.orientations[step:step + 1], tube.cov[step:step + 1, q0:q0 + 4, q0:q0 + 4])
    return K, rotational_stiffness(spread, 1, limits)[0]


def clearance_covariance(cov: np.ndarray, gap: np.ndarray, limits: ExecutionLimits) -> np.ndarray:
    """``(Σ⁻¹ + (M / g)² I)⁻¹ (T, 3, 3)`` m² (module docstring) from position covariances ``cov (T, 3, 3)`` m²
    and the effector's gaps to the nearest obstacle ``gap (T,)`` m (inf where there is none)."""
    info = (limits.max_mahalanobis / np.maximum(np.asarray(gap, float), limits.clearance)) ** 2
    out = np.linalg.inv(np.linalg.inv(cov) + info[:, None, None] * np.eye(3))
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def clearance_rotational_stiffness(kr: np.ndarray, gap: np.ndarray, reach: float,
                                   limits: ExecutionLimits) -> np.ndarray:
    """Rotational stiffness ``(T, 3)`` N·m/rad: ``kr (T, 3)`` raised to at least the law's for the angular spread
    ``g / (M L)`` at gaps ``gap (T,)`` m, ``L = reach`` m the bulk's farthest point from the reference point."""
    if reach <= 0:
        return kr
    g = np.maximum(np.asarray(gap, float), limits.clearance)
    return np.maximum(kr, rotational_stiffness((g / (limits.max_mahalanobis * reach))[:, None], len(g), limits))


def held_gap(gap: np.ndarray, rate_hz: float) -> np.ndarray:
    """Per sample ``(T,)`` m the smallest of the gaps ``gap (T,)`` m within :data:`CLEARANCE_HOLD` s of it, for
    samples ``1 / rate_hz`` s apart."""
    half = int(round(CLEARANCE_HOLD * rate_hz))
    return minimum_filter1d(np.asarray(gap, float), size=2 * half + 1, mode="nearest")
