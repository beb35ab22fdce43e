"""Quaternions ([w, x, y, z], unit) and rotations, vectorized over leading axes.

Every function accepts arrays of shape ``(..., 4)`` (quaternions) or
``(..., 3)`` (vectors) and broadcasts over the leading axes. ``q`` and ``−q``
are the same rotation: everything that averages, compares or interpolates
here is sign-invariant (:func:`qalign`, :func:`qmean`, :func:`qangle`,
:func:`slerp`); :func:`qcanonical` is for output only. :func:`diameter` is
the extent of a point set that no rotation changes.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

QUATERNION_TOLERANCE = 1e-3  # |‖q‖ − 1| above this is an error, below it we renormalize


def unit_quaternions(Q: np.ndarray, field_name: str) -> np.ndarray:
    """``Q (..., 4)`` [w, x, y, z] divided by its norms; ValueError naming ``field_name`` (and, for several,
    the first bad entry) when a norm is off 1 by more than :data:`QUATERNION_TOLERANCE`."""
    norms = np.linalg.norm(Q, axis=-1)
    bad = np.abs(norms - 1.0) > QUATERNION_TOLERANCE
    if bad.any():
        if Q.ndim == 1:
            raise ValueError(f"{field_name}: expected a unit quaternion [w, x, y, z], got norm {float(norms):.6g}")
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{field_name}: quaternions must have unit norm; entry {idx} has norm {norms[idx]:.6g}")
    return Q / norms[..., None]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_X_AXIS = np.array([1.0, 0.0, 0.0])
DIRECT_PAIRS = 512      # up to this many points :func:`diameter` compares every pair (centred Gram matrix)
SPAN_TOLERANCE = 1e-9   # singular values below this fraction of the largest are rounding: not a direction of the span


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
    """The sign of ``q`` with ``w >= 0`` (q and −q are the same rotation), for output only.

    It flips at ``w ≈ 0`` (half turns), so never average or compare canonical
    quaternions; use :func:`qalign` and :func:`qmean`.
    """
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0, -q, q)


def qdiff(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """The thesis' quaternion difference ``Δ(q1, q2) = q1⁻¹ q2`` (Alg. 4.2); its sign follows the inputs'."""
    return qmul(qinv(q1), q2)


def qalign(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q (..., 4)`` with each sign chosen in the hemisphere of ``ref`` (broadcast): ``q · ref >= 0``."""
    q = np.asarray(q, dtype=float)
    return np.where(np.sum(q * np.asarray(ref, dtype=float), axis=-1, keepdims=True) < 0, -q, q)


def qcontinuous(Q: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """A sequence ``Q (n, 4)`` with signs flipped so each sample is in the hemisphere of its predecessor,
    the first in that of ``ref`` (default: its own sign), so the components vary smoothly."""
    Q = np.asarray(Q, dtype=float)
    flips = np.where(np.sum(Q[1:] * Q[:-1], axis=-1) < 0, -1.0, 1.0)
    first = 1.0 if ref is None or Q[0] @ np.asarray(ref, dtype=float) >= 0 else -1.0
    return Q * np.cumprod(np.concatenate([[first], flips]))[:, None]


def qmean(q: np.ndarray, weights: np.ndarray | None = None, ref: np.ndarray | None = None) -> np.ndarray:
    """Sign-invariant mean of quaternions ``q (..., K, 4)`` over the ``K`` axis, shape ``(..., 4)``.

    The eigenvector of the largest eigenvalue of ``Σ_k w_k q_k q_kᵀ`` (Markley
    et al. 2007, "Averaging quaternions"), which ``−q_k`` leaves unchanged; its
    sign is the hemisphere of ``ref (..., 4)`` (default: the first sample).
    ``weights (..., K)`` default to equal.
    """
    q = np.asarray(q, dtype=float)
    w = np.ones(q.shape[:-1]) if weights is None else np.broadcast_to(np.asarray(weights, dtype=float), q.shape[:-1])
    M = np.einsum("...k,...ki,...kj->...ij", w, q, q)
    mean = np.linalg.eigh(M)[1][..., -1]
    return qalign(mean, q[..., 0, :] if ref is None else ref)


def qmean_aligned(q: np.ndarray, ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean (:func:`qmean`) and the samples of ``q (..., K, 4)`` aligned to the mean's hemisphere."""
    mean = qmean(q, ref=ref)
    return mean, qalign(q, mean[..., None, :])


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
    # a zero vector gives the identity below; a unit stand-in keeps the arithmetic finite meanwhile
    u = np.where(zero[..., None], _X_AXIS, u / np.where(nu < 1e-12, 1.0, nu))
    v = np.where(zero[..., None], _X_AXIS, v / np.where(nv < 1e-12, 1.0, nv))
    q = _half_way(u, v)
    near = np.linalg.norm(u + v, axis=-1) < 1e-4
    if np.any(near):
        # near −u the half-way vector is lost in rounding: turn u onto −u by π about an axis
        # perpendicular to it, then take −u to v (a small, well-conditioned rotation)
        basis = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
        perp = np.cross(u, basis)
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        flip = np.concatenate([np.zeros(perp.shape[:-1] + (1,)), perp], axis=-1)
        q = np.where(near[..., None], qmul(_half_way(-u, v), flip), q)
    q = qnormalize(q)
    return np.where(zero[..., None], IDENTITY, q)


def _half_way(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The rotation ``[u·h, u×h]`` taking unit ``u`` to unit ``v`` through the half-way unit vector ``h``."""
    h = u + v
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-300)
    return np.concatenate([np.sum(u * h, axis=-1, keepdims=True), np.cross(u, h)], axis=-1)


def qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors ``v (..., 3)`` rotated by quaternions ``q (..., 4)``: ``q v q⁻¹``; sign-invariant."""
    v = np.asarray(v, dtype=float)
    pure = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], axis=-1)
    return qmul(qmul(q, pure), qinv(q))[..., 1:]


def body_direction(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The unit direction of world vectors ``v (..., 2 | 3)`` in the frame of a body with orientation
    ``q (..., 4)``: ``q⁻¹ v q / ‖v‖``, shape ``(..., 3)``; a zero vector gives a zero direction.

    2-D vectors are embedded in the z = 0 plane. Rotating the world (body and
    vector together) leaves it unchanged, and it is the same for ``q`` and ``−q``.
    """
    v = np.asarray(v, dtype=float)
    if v.shape[-1] == 2:
        v = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return qrotate(qinv(q), v / np.where(n < 1e-12, np.inf, n))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of shape ``(..., 3, 3)`` from unit quaternions."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation matrices ``(..., 3, 3)``, canonical sign (``w >= 0``, for publishing)."""
    R = np.asarray(R, dtype=float)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(canonical=True)
    return xyzw[:, [3, 0, 1, 2]].reshape(R.shape[:-2] + (4,))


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


def diameter(points: np.ndarray) -> float:
    """The largest distance between two of ``points (n, k)``, in their units; 0 for fewer than two.

    A motion's extent that no rotation or translation of the scene changes (an
    axis-aligned box side changes by up to √k when the scene turns). Exact and
    cheap for thousands of points: up to :data:`DIRECT_PAIRS` points every pair
    is compared, beyond that only the vertices of the convex hull (where the
    farthest pair lies), taken in the points' own span so that a straight or
    flat path has one.
    """
    x = np.asarray(points, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"points: expected shape (n, k), got {x.shape}")
    if len(x) < 2:
        return 0.0
    x = x - x.mean(axis=0)
    if len(x) <= DIRECT_PAIRS:          # exact over every pair: O(n²), no hull to build, for a tube's steps
        sq = np.einsum("ij,ij->i", x, x)
        return float(np.sqrt(max(float(np.max(sq[:, None] + sq[None, :] - 2.0 * (x @ x.T))), 0.0)))
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    rank = int(np.sum(s > SPAN_TOLERANCE * s[0]))
    if rank == 0:
        return 0.0
    y = x @ vt[:rank].T                    # distances kept: the dropped directions carry only rounding
    if rank == 1:
        return float(np.ptp(y))
    try:
        y = y[ConvexHull(y).vertices]
    except QhullError:                      # too thin for qhull's precision: compare every pair
        pass
    return float(pdist(y).max())
