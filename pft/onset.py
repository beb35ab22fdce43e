"""The motion's onset: the clock of a tube and of the recognizer starts when the effector leaves its start.

Rule (the one definition, for demonstrations and live streams alike). Sample i ≥ 1 has *left* the start
(sample 0) if any of

- ``‖P_i − P_0‖ > r_p`` (effector position),
- the chord ``min(‖q_i − q_0‖, ‖q_i + q_0‖) > r_q`` (effector quaternion, sign-invariant; only for
  motions with orientation, so a pure wrist tilt starts the clock),
- ``|C_i − C_0| > r_c`` for a continuous channel,
- ``D_i ≠ D_0`` for a discrete channel (a gripper-only task starts the clock when the gripper acts).

The onset is the first sample that has left; the onset time ``t_on`` is the time of the sample before it,
the last one still at the start. The motion's clock is ``max(t − t_on, 0)``: 0 until the effector leaves,
then the time since the last still sample. A motion that moves from its first sample keeps its clock
``t − t_0`` unchanged. A demonstration that never leaves keeps ``t − t_0``; a live stream's clock stays 0
until it leaves.

Radii: ``r = √2 · σ · √(χ²_k quantile 1 − FALSE_START)``: the distance two samples of a still effector
reach with probability ``FALSE_START`` under white sensor noise of std σ per coordinate (√2: both samples
are noisy; k = position dimensions, 3 for the quaternion's tangent, 1 per channel). σ per channel kind is
estimated from demonstrations by :func:`sensor_noise` and kept in the tube (``FlowTube.onset_noise``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy.stats import chi2

from ._validate import as_float_array, check_finite, check_shape
from .geometry import qcontinuous
from .trajectory import Trajectory

FALSE_START = 1e-6   # per-sample probability that sensor noise alone is taken for the onset
MAD_SCALE = 1.4826   # median absolute deviation to std of a normal distribution
SECOND_DIFFERENCE_VAR = 6.0   # variance of x[i+1] − 2x[i] + x[i−1] in units of one sample's noise variance


def _noise(x: np.ndarray) -> float:
    """Std of white noise per coordinate of samples ``x (n, k)`` from their second differences (robust:
    their median absolute value; smooth motion contributes next to nothing), 0 with fewer than 3 samples."""
    if len(x) < 3:
        return 0.0
    d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return float(MAD_SCALE * np.median(np.abs(d2)) / math.sqrt(SECOND_DIFFERENCE_VAR))


def sensor_noise(demos: Sequence[Trajectory], orientation: bool, continuous: Sequence[str]) -> np.ndarray:
    """The sensor noise ``(2 + len(continuous),)``: std per coordinate of the effector position (its
    units), of the quaternion components (0 without ``orientation``) and of each continuous channel (its
    units), pooled over ``demos`` (the median over them)."""
    pos = np.median([_noise(d.P[:, 0]) for d in demos])
    quat = np.median([_noise(qcontinuous(d.Q[:, 0])) for d in demos]) if orientation else 0.0
    chans = [np.median([_noise(np.asarray(d.C[c], dtype=float)[:, None]) for d in demos]) for c in continuous]
    return np.array([pos, quat, *chans], dtype=float)


def checked_noise(noise: object, n_continuous: int) -> np.ndarray:
    """``noise`` checked as finite stds ≥ 0 of shape (2 + n_continuous,), read-only; None: zeros."""
    if noise is None:
        noise = np.zeros(2 + n_continuous)
    noise = np.array(as_float_array(noise, "onset_noise"))
    check_shape(noise, (2 + n_continuous,), "onset_noise")
    check_finite(noise, "onset_noise")
    if np.any(noise < 0):
        raise ValueError(f"onset_noise: standard deviations must be ≥ 0, got {noise}")
    noise.setflags(write=False)
    return noise


def mapped_noise(noise: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``noise`` of positions mapped by ``A (k, k)``: the position std times ``|det A|^(1/k)``, the
    map's mean scale."""
    out = np.array(noise, dtype=float)
    out[0] *= abs(float(np.linalg.det(A))) ** (1.0 / A.shape[0])
    out.setflags(write=False)
    return out


def radii(noise: np.ndarray, n_dims: int) -> np.ndarray:
    """The radii ``[r_p, r_q, r_c...]`` of the rule for ``noise`` of :func:`sensor_noise` (same layout)."""
    noise = np.asarray(noise, dtype=float)
    k = np.array([n_dims, 3] + [1] * (len(noise) - 2), dtype=float)
    return math.sqrt(2.0) * noise * np.sqrt(chi2.isf(FALSE_START, k))


def _left(dP: np.ndarray, dots: np.ndarray | None, dC: np.ndarray, dD: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Which samples have left (n,): position offsets ``dP (n, k)``, quaternion dots with the start
    ``dots (n,)`` (None: no orientation), channel offsets ``dC (n, n_c)``, discrete changes ``dD (n, n_d)``."""
    out = np.einsum("ij,ij->i", dP, dP) > r[0] * r[0]
    if dots is not None:
        out |= 2.0 - 2.0 * np.minimum(np.abs(dots), 1.0) > r[1] * r[1]
    if dC.shape[1]:
        out |= np.any(np.abs(dC) > r[2:], axis=1)
    if dD.shape[1]:
        out |= np.any(dD, axis=1)
    return out


def onset_time(traj: Trajectory, noise: np.ndarray, orientation: bool, continuous: Sequence[str]) -> float:
    """``t_on`` of ``traj`` (seconds, on its own time axis) under the rule with ``noise`` of
    :func:`sensor_noise` for its effector and the ``continuous`` channels (all its discrete ones count)."""
    r = radii(noise, traj.n_dims)
    P, t = traj.P[:, 0], traj.t
    dots = traj.Q[:, 0] @ traj.Q[0, 0] if orientation else None
    dC = np.column_stack([np.asarray(traj.C[c], dtype=float) - traj.C[c][0] for c in continuous]) \
        if continuous else np.zeros((len(t), 0))
    dD = np.column_stack([np.asarray(v) != v[0] for v in traj.D.values()]) if traj.D else np.zeros((len(t), 0), bool)
    left = _left(P - P[0], dots, dC, dD, r)
    left[0] = False
    return float(t[np.argmax(left) - 1]) if left.any() else float(t[0])


def clock(traj: Trajectory, noise: np.ndarray, orientation: bool, continuous: Sequence[str]) -> np.ndarray:
    """The motion's clock at every sample of ``traj`` (n,), seconds: ``max(t − t_on, 0)``."""
    return np.maximum(traj.t - onset_time(traj, noise, orientation, continuous), 0.0)


class Tracker:
    """The rule on a live stream, one sample at a time: :meth:`left` tests a sample against the start,
    :meth:`record` commits it; the clock is 0 while ``onset`` is None, then ``t − onset``. O(1) per
    sample, and no test runs once the onset is found.

    ``radii`` of :func:`radii`; ``orientation``: whether quaternions count; ``n_continuous``: the first
    values of each sample are the continuous channels, the rest discrete ones.
    """

    def __init__(self, radii: np.ndarray, orientation: bool, n_continuous: int) -> None:
        self._r = np.asarray(radii, dtype=float)
        self._orientation = orientation
        self._n_c = n_continuous
        self.reset()

    def reset(self) -> None:
        """A new stream: no start yet, clock 0."""
        self._start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.onset: float | None = None   # t_on, seconds, once the stream has left its start
        self.still = 0.0   # seconds: time of the last sample still at the start

    def left(self, p: np.ndarray, q: np.ndarray, values: np.ndarray) -> bool:
        """Whether the sample at effector position ``p (k,)``, quaternion ``q (4,)`` and channel values
        ``values (n_continuous + n_discrete,)`` has left the start (False for the first sample)."""
        if self._start is None:
            return False
        p0, q0, v0 = self._start
        n_c = self._n_c
        return bool(_left((p - p0)[None], np.array([q @ q0]) if self._orientation else None,
                          (values[:n_c] - v0[:n_c])[None], (values[n_c:] != v0[n_c:])[None], self._r)[0])

    def record(self, t: float, left: bool, p: np.ndarray, q: np.ndarray, values: np.ndarray) -> None:
        """Commit the sample at ``t`` seconds whose :meth:`left` was ``left``."""
        if self._start is None:
            self._start = (np.array(p, dtype=float), np.array(q, dtype=float), np.array(values, dtype=float))
        if left:
            self.onset = self.still
        else:
            self.still = t

    def clock(self, t: float, left: bool) -> float:
        """The clock at ``t`` seconds of a sample whose :meth:`left` was ``left``, before :meth:`record`."""
        if self.onset is not None:
            return t - self.onset
        return t - self.still if left else 0.0
