"""Quaternions ([w, x, y, z], unit) and rotations, vectorized over leading axes.

Every function accepts arrays of shape ``(..., 4)`` (quaternions) or
``(..., 3)`` (vectors) and broadcasts over the leading axes.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_X_AXIS = np.array([1.0, 0.0, 0.0])


def qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q``.

    >>> qmul([0., 1., 0., 0.], [0., 1., 0., 0.]).tolist()
    [-1.0, 0.0, 0.0, 0.0]
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def qinv(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion (its conjugate)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qnormalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def qcanonical(q: np.ndarray) -> np.ndarray:
    """The sign of ``q`` with ``w >= 0`` (q and −q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0, -q, q)


def qdiff(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """The thesis' quaternion difference ``Δ(q1, q2) = q1⁻¹ q2`` (Alg. 4.2), canonical sign."""
    return qcanonical(qmul(qinv(q1), q2))


def slerp(q1: np.ndarray, q2: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation from ``q1`` (s=0) to ``q2`` (s=1), shortest arc."""
    q1 = np.asarray(q1, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    s = np.asarray(s, dtype=float)[..., None]
    dot = np.sum(q1 * q2, axis=-1, keepdims=True)
    q2 = np.where(dot < 0, -q2, q2)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    w1 = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    w2 = np.where(near, s, np.sin(s * theta) / safe)
    return qnormalize(w1 * q1 + w2 * q2)


def qangle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle (radians, 0..π) between two orientations."""
    dot = np.abs(np.sum(np.asarray(q1, float) * np.asarray(q2, float), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def axis_angle(axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` (radians) about ``axis`` (need not be unit)."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)[..., None]
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    u = axis / np.where(n == 0, 1.0, n)
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * u], axis=-1)


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The minimal rotation (quaternion) taking direction ``u`` to direction ``v`` (3-vectors).

    Opposite vectors rotate by π about an axis perpendicular to ``u``; a zero
    vector gives the identity.
    """
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    nu = np.linalg.norm(u, axis=-1, keepdims=True)
    nv = np.linalg.norm(v, axis=-1, keepdims=True)
    zero = (nu[..., 0] < 1e-12) | (nv[..., 0] < 1e-12)
    u = u / np.where(nu < 1e-12, 1.0, nu)
    v = v / np.where(nv < 1e-12, 1.0, nv)
    w = 1.0 + np.sum(u * v, axis=-1, keepdims=True)
    xyz = np.cross(u, v)
    opposite = w[..., 0] < 1e-9
    if np.any(opposite):
        # any axis perpendicular to u: cross with the least-aligned basis vector
        basis = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
        perp = np.cross(u, basis)
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        xyz = np.where(opposite[..., None], perp, xyz)
        w = np.where(opposite[..., None], 0.0, w)
    q = qnormalize(np.concatenate([w, xyz], axis=-1))
    return np.where(zero[..., None], IDENTITY, q)


def ray_quaternion(v: np.ndarray) -> np.ndarray:
    """TOQUATERNION of Alg. 4.2: the orientation of the ray ``v`` as the rotation of +x onto it.

    2-D vectors are embedded in the z = 0 plane.
    """
    v = np.asarray(v, dtype=float)
    if v.shape[-1] == 2:
        v = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    return rotation_between(np.broadcast_to(_X_AXIS, v.shape), v)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of shape ``(..., 3, 3)`` from unit quaternions."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (canonical sign) from rotation matrices of shape ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Shepperd's method: pick the largest of four candidates for numerical stability
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300)) * 2
    r = R
    q = np.empty(R.shape[:-2] + (4,))
    qs = [
        np.stack([s / 4, (r[..., 2, 1] - r[..., 1, 2]) / s, (r[..., 0, 2] - r[..., 2, 0]) / s, (r[..., 1, 0] - r[..., 0, 1]) / s], -1),
        np.stack([(r[..., 2, 1] - r[..., 1, 2]) / s, s / 4, (r[..., 0, 1] + r[..., 1, 0]) / s, (r[..., 0, 2] + r[..., 2, 0]) / s], -1),
        np.stack([(r[..., 0, 2] - r[..., 2, 0]) / s, (r[..., 0, 1] + r[..., 1, 0]) / s, s / 4, (r[..., 1, 2] + r[..., 2, 1]) / s], -1),
        np.stack([(r[..., 1, 0] - r[..., 0, 1]) / s, (r[..., 0, 2] + r[..., 2, 0]) / s, (r[..., 1, 2] + r[..., 2, 1]) / s, s / 4], -1),
    ]
    for i in range(4):
        q = np.where((k == i)[..., None], qs[i], q)
    return qcanonical(qnormalize(q))


def left_matrix(q: np.ndarray) -> np.ndarray:
    """The 4×4 matrix ``L(q)`` with ``L(q) @ p == qmul(q, p)``; orthogonal for unit ``q``."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([
        np.stack([w, -x, -y, -z], -1),
        np.stack([x, w, -z, y], -1),
        np.stack([y, z, w, -x], -1),
        np.stack([z, -y, x, w], -1),
    ], -2)


def rotation_2d(angle: np.ndarray | float) -> np.ndarray:
    """2×2 rotation matrices for angles in radians, shape ``(..., 2, 2)``."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
