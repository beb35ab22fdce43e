"""Standard Denavit–Hartenberg chains: link transforms and forward kinematics.

One link is ``A = Rz(θ) · Tz(d) · Tx(a) · Rx(α)`` (standard, not modified,
DH). A chain is a table ``dh`` of shape (n_joints, 3) holding ``(α, a, d)``
per revolute joint (radians, metres) plus a fixed ``tool`` transform (4×4)
applied after the last link. Joint angles ``q`` have shape (n_joints,) or
(n_samples, n_joints); poses are expressed in the base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pft.geometry import matrix_to_quat


def link_transforms(dh: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Every link's transform ``A_i(q_i)``.

    Parameters
    ----------
    dh : ndarray of shape (n_joints, 3)
        Rows ``(alpha, a, d)``.
    q : ndarray of shape (..., n_joints)
        Joint angles, radians.

    Returns
    -------
    ndarray of shape (..., n_joints, 4, 4)
    """
    q = np.asarray(q, dtype=float)
    alpha, a, d = dh[:, 0], dh[:, 1], dh[:, 2]
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(alpha), np.sin(alpha)
    A = np.zeros(q.shape + (4, 4))
    A[..., 0, 0], A[..., 0, 1], A[..., 0, 2], A[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    A[..., 1, 0], A[..., 1, 1], A[..., 1, 2], A[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    A[..., 2, 1], A[..., 2, 2], A[..., 2, 3] = sa, ca, d
    A[..., 3, 3] = 1.0
    return A


def dh_tool(alpha: float = 0.0, a: float = 0.0, d: float = 0.0, theta: float = 0.0) -> np.ndarray:
    """A fixed DH transform (a tool plate), 4×4."""
    return link_transforms(np.array([[alpha, a, d]]), np.array([theta]))[0]


@dataclass(frozen=True, eq=False)
class Chain:
    """A serial chain of revolute joints.

    Attributes
    ----------
    dh : ndarray of shape (n_joints, 3)
        ``(alpha, a, d)`` per joint, radians and metres.
    tool : ndarray of shape (4, 4)
        Fixed transform from the last link frame to the tool frame.
    lower, upper : ndarray of shape (n_joints,)
        Joint limits, radians.
    names : tuple of str
        Joint names.
    base : ndarray of shape (4, 4)
        Fixed transform from the robot's base frame to the first joint's frame.
    """

    dh: np.ndarray
    tool: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    names: tuple[str, ...]
    base: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def n_joints(self) -> int:
        return self.dh.shape[0]

    def check_joints(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """``q`` as a float array of shape (n_joints,); ``ValueError`` naming ``name`` otherwise."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n_joints,):
            raise ValueError(f"{name}: expected {self.n_joints} joint angles, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{name}: joint angles must be finite, got {q.tolist()}")
        return q

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of shape (..., n_joints): joints inside ``[lower - margin, upper + margin]``."""
        return (q >= self.lower - margin) & (q <= self.upper + margin)

    def transform(self, q: np.ndarray) -> np.ndarray:
        """Tool transform(s) in the base frame, shape (..., 4, 4)."""
        if np.ndim(q) == 1:
            return self._transform_one(q)
        A = link_transforms(self.dh, q)
        T = self.base @ A[..., 0, :, :]
        for i in range(1, self.n_joints):
            T = T @ A[..., i, :, :]
        return T @ self.tool

    def _transform_one(self, q: np.ndarray) -> np.ndarray:
        # one pose per control cycle: Python floats avoid allocating (n_joints, 4, 4) arrays
        T = self.base
        for (alpha, a, d), theta in zip(self._rows, q.tolist() if hasattr(q, "tolist") else q):
            ct, st = math.cos(theta), math.sin(theta)
            ca, sa = alpha
            T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                              [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
        return T @ self.tool

    @cached_property
    def _rows(self) -> list[tuple[tuple[float, float], float, float]]:
        return [((math.cos(al), math.sin(al)), a, d) for al, a, d in self.dh.tolist()]

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (..., 3) in metres and orientation (..., 4) as [w, x, y, z]."""
        T = self.transform(q)
        return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3])

    def position_jacobian(self, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
        """d(position)/dq by central differences, shape (3, n_joints)."""
        dq = np.eye(self.n_joints) * step
        plus = self.transform(q + dq)[:, :3, 3]
        minus = self.transform(q - dq)[:, :3, 3]
        return ((plus - minus) / (2 * step)).T

    def inverse_position(self, target: np.ndarray, q0: np.ndarray, *, iterations: int = 100,
                         damping: float = 1e-3, tol: float = 1e-6) -> np.ndarray:
        """Joint angles placing the tool at ``target`` (metres), by damped least squares from ``q0``.

        Orientation is left free; the result is clipped to the joint limits
        at every step, so an unreachable target gives the nearest reachable
        configuration found rather than an error.
        """
        q = np.clip(np.asarray(q0, dtype=float), self.lower, self.upper)
        target = np.asarray(target, dtype=float)
        for _ in range(iterations):
            err = target - self.transform(q)[:3, 3]
            if np.linalg.norm(err) < tol:
                break
            J = self.position_jacobian(q)
            step = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(3), err)
            q = np.clip(q + step, self.lower, self.upper)
        return q
