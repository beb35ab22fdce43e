"""Probabilistic flow tubes (Definition 6, Alg. 4.1 lines 4–6, Alg. 4.3).

A flow tube of ``n_steps`` steps over a pose vector of ``n_channels``
channels: the effector position (``n_dims`` = 2 or 3, metres or world units),
then, for tubes with velocity, the effector velocity times ``VELOCITY_TIME``
(``n_dims`` channels, position units: the backward difference of successive
samples, 0 at the first), then, when the demonstrations carry orientation,
the effector quaternion [w, x, y, z] (4 channels), then the continuous channels
C of the demonstrations (one each, by name, in their own units; they enter the
DTW distance scaled by :func:`pft.channels.continuous_scale` of the tube's
``channel_range``). ``mean (n_steps, n_channels)``,
``cov (n_steps, n_channels, n_channels)``, and per step the time since the
start of the motion, ``time_mean`` and ``time_std`` (seconds). The discrete
channels D are per-step categoricals aligned by the same DTW, outside the
Gaussian (:mod:`pft.channels`).

Regularization (the one place it is defined)
--------------------------------------------
After normalization every demonstration starts, and often ends, at the same
point, so the raw covariance is singular there. Every covariance is
eigen-clamped from below in the basis scaled by the floors: with
``f = (POSITION_FLOOR · extent)`` for the position channels (``extent`` the
diameter of the tube's mean positions, :func:`pft.geometry.diameter`, at least
``MIN_EXTENT``) and ``f = ORIENTATION_FLOOR`` for the quaternion channels,
``Σ ← F · max(eig(F⁻¹ Σ F⁻¹), 1) · F`` with ``F = diag(f)``. For a
position-only tube that is a clamp of Σ's own eigenvalues at f², keeping its
eigenvectors, so a wide direction stays as wide as the data says. Time
standard deviations are floored the same way at ``TIME_FLOOR`` of the mean
duration. Velocity channels (already in position units through
``VELOCITY_TIME``) share the position floor, or one sample's sensor noise where that is larger
(``velocity_noise``, :mod:`pft.sensor_noise`). A continuous channel's floor is
``CHANNEL_FLOOR`` of its range across the aligned demonstrations (across the
mean's steps for a tube built from moments), at least ``MIN_CHANNEL_RANGE``,
in the channel's units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np

from . import channels as _channels
from ._validate import as_float_array, check_finite, check_shape
from .channels import MIN_CHANNEL_RANGE, DiscreteChannel
from .geometry import diameter, qalign, qcontinuous, qmean, qnormalize

POSITION_FLOOR = 0.05     # std floor as a fraction of the motion's extent
ORIENTATION_FLOOR = 0.02  # std floor of quaternion components (≈ 2.3°)
TIME_FLOOR = 0.05         # std floor of time as a fraction of the mean duration
MIN_EXTENT = 1e-3         # extent used for motions that barely move (same units as positions)
MIN_DURATION = 1e-3       # seconds
VELOCITY_TIME = 1.0       # seconds: velocity channels are v · VELOCITY_TIME, in position units
CHANNEL_FLOOR = 0.05      # std floor of a continuous channel as a fraction of its range
SIMILARITY_TOLERANCE = 1e-12   # relative: a position map M with M Mᵀ this close to s² I keeps diameters × s


def layout(n_dims: int, has_velocity: bool, has_orientation: bool, n_continuous: int = 0) -> tuple[int, int]:
    """(n_channels, first quaternion channel) of a pose vector; the ``n_continuous`` C channels
    are its last ones."""
    q0 = n_dims * (2 if has_velocity else 1)
    return q0 + (4 if has_orientation else 0) + n_continuous, q0


def regularize(cov: np.ndarray, n_dims: int, extent: float, has_velocity: bool = False,
               channel_range: np.ndarray | None = None, velocity_noise: float = 0.0) -> np.ndarray:
    """Eigen-clamp covariances ``(n_steps, n_channels, n_channels)`` to the documented floors;
    ``channel_range (n_continuous,)`` the ranges of the last channels, the continuous ones;
    ``velocity_noise`` a variance (position units²) below which no velocity channel's floor lies."""
    n_ch = cov.shape[-1]
    floor = np.full(n_ch, ORIENTATION_FLOOR ** 2)
    floor[:n_dims * (2 if has_velocity else 1)] = (POSITION_FLOOR * max(extent, MIN_EXTENT)) ** 2
    if has_velocity:
        floor[n_dims:2 * n_dims] = np.maximum(floor[n_dims:2 * n_dims], velocity_noise)
    if channel_range is not None and len(channel_range):
        floor[n_ch - len(channel_range):] = (CHANNEL_FLOOR * np.maximum(channel_range, MIN_CHANNEL_RANGE)) ** 2
    sym = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    # Clamp in the basis of the scaled matrix so position and orientation floors both hold.
    scale = np.sqrt(floor)
    scaled = sym / scale[:, None] / scale[None, :]
    w, v = np.linalg.eigh(scaled)
    w = np.maximum(w, 1.0)
    clamped = (v * w[..., None, :]) @ np.swapaxes(v, -1, -2)
    return clamped * scale[:, None] * scale[None, :]


def _precompute(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse ``I``, log-normalizer ``G`` (Alg. 4.1 lines 4–5) and whitening ``W`` (Wᵀ W = Σ⁻¹)."""
    chol = np.linalg.cholesky(cov)
    eye = np.broadcast_to(np.eye(cov.shape[-1]), cov.shape)
    W = np.linalg.solve(chol, eye)  # L⁻¹, so that ‖L⁻¹ δ‖² = δᵀ Σ⁻¹ δ
    inv = np.swapaxes(W, -1, -2) @ W
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    G = -0.5 * (cov.shape[-1] * np.log(2.0 * np.pi) + logdet)
    return inv, G, W


@dataclass(frozen=True, eq=False)
class FlowTube:
    """A probabilistic flow tube ⟨T_eff, Σ_eff, I, G⟩ with time statistics.

    Build with :meth:`from_moments` (which regularizes and precomputes), from
    aligned demonstrations with :func:`tube_from_aligned`, or through
    :meth:`pft.TaskLibrary.learn_activity`.

    Attributes
    ----------
    mean : ndarray of shape (n_steps, n_channels)
    cov : ndarray of shape (n_steps, n_channels, n_channels), regularized
    inv : ndarray of shape (n_steps, n_channels, n_channels), ``cov⁻¹``
    log_norm : ndarray of shape (n_steps,), ``G = −log((2π)^(d/2) |Σ|^(1/2))``
    whiten : ndarray of shape (n_steps, n_channels, n_channels), ``W`` with ``Wᵀ W = cov⁻¹``
        (lower triangular as built; any square root after :func:`transform`)
    time_mean, time_std : ndarray of shape (n_steps,), seconds since the start
    n_dims : int, position dimensions (2 or 3)
    has_orientation : bool, whether the last 4 channels are a quaternion
    n_demos : int, demonstrations the tube was built from
    has_velocity : bool, whether channels ``n_dims:2·n_dims`` are velocity (× VELOCITY_TIME)
    continuous : tuple of str, names of the C channels, the last ``len(continuous)`` channels
    discrete : tuple of DiscreteChannel, the D channels' per-step categoricals
    channel_range : ndarray of shape (len(continuous),), each C channel's range across the
        demonstrations (its units): its floor and its DTW factor :attr:`channel_scale`
    """

    mean: np.ndarray
    cov: np.ndarray
    inv: np.ndarray
    log_norm: np.ndarray
    whiten: np.ndarray
    time_mean: np.ndarray
    time_std: np.ndarray
    n_dims: int
    has_orientation: bool
    n_demos: int
    has_velocity: bool = False
    continuous: tuple[str, ...] = ()
    discrete: tuple[DiscreteChannel, ...] = ()
    channel_range: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def from_moments(cls, mean: Any, cov: Any, time_mean: Any, time_std: Any, *, n_dims: int,
                     has_orientation: bool, n_demos: int = 1, regularized: bool = False,
                     has_velocity: bool = False, continuous: tuple[str, ...] = (),
                     discrete: tuple[DiscreteChannel, ...] = (),
                     channel_range: np.ndarray | None = None, velocity_noise: float = 0.0) -> "FlowTube":
        """Validate, regularize (unless ``regularized``) and precompute a tube; ``channel_range``
        (n_continuous,) sets the continuous channels' floors and DTW factors (default: their range
        over ``mean``); ``velocity_noise`` (position units²) bounds the velocity floor from below.

        Raises
        ------
        ValueError
            On inconsistent shapes, non-finite values or a channel count that
            does not match ``n_dims``/``has_orientation``.
        """
        mean = as_float_array(mean, "mean")
        if mean.ndim != 2 or mean.shape[0] < 1:
            raise ValueError(f"mean: expected shape (n_steps, n_channels), got {mean.shape}")
        n, d = mean.shape
        if n_dims not in (2, 3):
            raise ValueError(f"n_dims: expected 2 or 3, got {n_dims}")
        continuous = tuple(str(c) for c in continuous)
        want, _ = layout(n_dims, has_velocity, has_orientation, len(continuous))
        if d != want:
            raise ValueError(f"mean: expected {want} channels for n_dims={n_dims}, has_velocity={has_velocity}, "
                             f"has_orientation={has_orientation}, got {d}"
                             + (f" (continuous channels {list(continuous)} last)" if continuous else ""))
        for ch in discrete:
            if not isinstance(ch, DiscreteChannel) or ch.log_prob.shape[0] != n:
                raise ValueError(f"discrete: expected DiscreteChannel entries of {n} steps, got {ch!r}")
        cov = as_float_array(cov, "cov")
        check_shape(cov, (n, d, d), "cov")
        time_mean = as_float_array(time_mean, "time_mean")
        time_std = as_float_array(time_std, "time_std")
        check_shape(time_mean, (n,), "time_mean")
        check_shape(time_std, (n,), "time_std")
        for arr, name in ((mean, "mean"), (cov, "cov"), (time_mean, "time_mean"), (time_std, "time_std")):
            check_finite(arr, name)
        channel_range = _channel_range(channel_range, mean[:, d - len(continuous):])
        if not regularized:
            if not (np.isfinite(velocity_noise) and velocity_noise >= 0):
                raise ValueError(f"velocity_noise: expected a finite variance >= 0, got {velocity_noise}")
            cov = regularize(cov, n_dims, _extent(mean[:, :n_dims]), has_velocity, channel_range, velocity_noise)
            duration = max(float(time_mean[-1] - time_mean[0]), MIN_DURATION)
            time_std = np.maximum(time_std, TIME_FLOOR * duration)
        if np.any(time_std <= 0):
            raise ValueError("time_std: standard deviations must be positive")
        try:
            inv, G, W = _precompute(cov)
        except np.linalg.LinAlgError:
            raise ValueError("cov: covariances must be symmetric positive definite") from None
        arrays = (mean, cov, inv, G, W, time_mean, time_std)
        for arr in arrays:
            arr.setflags(write=False)
        return cls(*arrays, n_dims=int(n_dims), has_orientation=bool(has_orientation), n_demos=int(n_demos),
                   has_velocity=bool(has_velocity), continuous=continuous, discrete=tuple(discrete),
                   channel_range=channel_range)

    @property
    def n_steps(self) -> int:
        return self.mean.shape[0]

    @property
    def n_channels(self) -> int:
        return self.mean.shape[1]

    @property
    def velocities(self) -> np.ndarray | None:
        """Mean effector velocities × VELOCITY_TIME, shape (n_steps, n_dims); None without velocity."""
        return self.mean[:, self.n_dims: 2 * self.n_dims] if self.has_velocity else None

    @property
    def positions(self) -> np.ndarray:
        """Mean effector positions, shape (n_steps, n_dims)."""
        return self.mean[:, : self.n_dims]

    @property
    def orientations(self) -> np.ndarray | None:
        """Mean effector quaternions, shape (n_steps, 4), renormalized; None without orientation."""
        if not self.has_orientation:
            return None
        q0 = layout(self.n_dims, self.has_velocity, False)[1]
        q = self.mean[:, q0:q0 + 4]
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    @property
    def channels(self) -> np.ndarray:
        """Mean continuous channels, shape (n_steps, len(continuous))."""
        return self.mean[:, self.n_channels - len(self.continuous):]

    @cached_property
    def extent(self) -> float:
        """The motion's extent, :func:`pft.geometry.diameter` of the mean positions (position units);
        computed once per tube: every recognizer built on the tube reads it."""
        return _extent(self.positions)

    @property
    def discrete_weight(self) -> float:
        """``w`` of :mod:`pft.channels`: the DTW weight of a discrete mismatch on this tube."""
        return _channels.extent_weight(self.extent)

    @property
    def channel_scale(self) -> np.ndarray:
        """``s (len(continuous),)`` of :mod:`pft.channels`: the C channels' factors in the DTW distance."""
        return _channels.continuous_scale(self.discrete_weight, self.channel_range)

    @property
    def duration(self) -> float:
        return float(self.time_mean[-1])

    def log_density(self, x: np.ndarray) -> np.ndarray:
        """Log density of pose vectors ``x (n_steps, n_channels)`` under each step's Gaussian (the
        discrete channels are not in it)."""
        delta = np.asarray(x, dtype=float) - self.mean
        z = np.einsum("nij,nj->ni", self.whiten, delta)
        return self.log_norm - 0.5 * np.sum(z * z, axis=1)

    def to_arrays(self) -> dict[str, Any]:
        """The tube as plain arrays and scalars (for npz + JSON); inverse of :meth:`from_arrays`."""
        return {
            "mean": np.asarray(self.mean), "cov": np.asarray(self.cov),
            "time_mean": np.asarray(self.time_mean), "time_std": np.asarray(self.time_std),
            "n_dims": self.n_dims, "has_orientation": self.has_orientation, "n_demos": self.n_demos,
            "has_velocity": self.has_velocity, "continuous": self.continuous,
            "discrete": tuple(c.name for c in self.discrete), "channel_range": np.asarray(self.channel_range),
            **{f"discrete_values/{c.name}": np.asarray(c.values) for c in self.discrete},
            **{f"discrete_log_prob/{c.name}": np.asarray(c.log_prob) for c in self.discrete},
        }

    @classmethod
    def from_arrays(cls, d: dict[str, Any]) -> "FlowTube":
        """Rebuild a tube saved by :meth:`to_arrays` (the covariances are taken as already regularized)."""
        missing = {"mean", "cov", "time_mean", "time_std", "n_dims", "has_orientation"} - set(d)
        names = [str(c) for c in np.asarray(d.get("discrete", ()), dtype=str).ravel()]
        missing |= {f"discrete_{kind}/{c}" for c in names for kind in ("values", "log_prob")} - set(d)
        if missing:
            raise ValueError(f"flow tube: missing fields {sorted(missing)}")
        n_steps = np.shape(d["mean"])[0]
        discrete = tuple(DiscreteChannel.checked(c, d[f"discrete_values/{c}"], d[f"discrete_log_prob/{c}"], n_steps)
                         for c in names)
        return cls.from_moments(d["mean"], d["cov"], d["time_mean"], d["time_std"],
                                n_dims=int(d["n_dims"]), has_orientation=bool(d["has_orientation"]),
                                has_velocity=bool(d.get("has_velocity", False)),
                                continuous=tuple(str(c) for c in np.asarray(d.get("continuous", ()), dtype=str).ravel()),
                                discrete=discrete, n_demos=int(d.get("n_demos", 1)), regularized=True,
                                channel_range=d.get("channel_range"))

    def __repr__(self) -> str:
        return (f"FlowTube(n_steps={self.n_steps}, n_channels={self.n_channels}, n_dims={self.n_dims}, "
                f"has_orientation={self.has_orientation}, has_velocity={self.has_velocity}, n_demos={self.n_demos}, "
                f"continuous={list(self.continuous)}, discrete={[c.name for c in self.discrete]}, "
                f"duration={self.duration:.3g}s)")


def _channel_range(channel_range: Any, values: np.ndarray) -> np.ndarray:
    """Validated ``channel_range (n_continuous,)``; None: the range of ``values (n_steps, n_continuous)``."""
    if channel_range is None:
        out = np.ptp(values, axis=0)
    else:
        out = as_float_array(channel_range, "channel_range")
        check_shape(out, (values.shape[1],), "channel_range")
        check_finite(out, "channel_range")
        if np.any(out < 0):
            raise ValueError(f"channel_range: expected non-negative ranges, got {out}")
    out.setflags(write=False)
    return out


def _extent(positions: np.ndarray) -> float:
    """The motion's extent (:func:`pft.geometry.diameter`) of mean positions ``(n_steps, n_dims)``."""
    return diameter(positions)


# -- building tubes from demonstrations (Alg. 4.3) -------------------------

def _resample(x: np.ndarray, length: int) -> np.ndarray:
    """Linear resampling of ``x (p, ...)`` to ``length`` rows, end points kept."""
    p = x.shape[0]
    if p == length:
        return x
    pos = np.linspace(0.0, p - 1, length)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, p - 1)
    w = (pos - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return (1.0 - w) * x[lo] + w * x[hi]


def _group_mean(values: np.ndarray, index: np.ndarray, length: int) -> np.ndarray:
    """Mean of ``values[k]`` over the path cells that share ``index[k]`` (0..length−1)."""
    counts = np.bincount(index, minlength=length).astype(float)
    flat = values.reshape(values.shape[0], -1)
    sums = np.stack([np.bincount(index, weights=flat[:, j], minlength=length) for j in range(flat.shape[1])], 1)
    return (sums / counts[:, None]).reshape((length,) + values.shape[1:])


def _in_hemisphere(values: np.ndarray, ref: np.ndarray, quaternion: int | None) -> np.ndarray:
    """``values (p, n_channels)`` with their quaternion channels in the hemisphere of ``ref``'s."""
    if quaternion is None:
        return values
    out = values.copy()
    q = slice(quaternion, quaternion + 4)
    out[:, q] = qalign(values[:, q], ref[:, q])
    return out


def _renormalized(values: np.ndarray, quaternion: int | None) -> np.ndarray:
    """``values (p, n_channels)`` with unit quaternion channels (averages of unit quaternions are shorter)."""
    if quaternion is None:
        return values
    out = values.copy()
    q = slice(quaternion, quaternion + 4)
    out[:, q] = qnormalize(values[:, q])
    return out


def dtw_mean(seqs: list[np.ndarray], times: list[np.ndarray], *, length: int, method: str = "exact",
             radius: int = 1, quaternion: int | None = None, scale: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The DTW mean of sequences and every sequence aligned to it (Alg. 4.3 lines 4–12).

    Parameters
    ----------
    seqs : list of ndarray of shape (n_k, n_channels)
    times : list of ndarray of shape (n_k,), seconds since each sequence's start
    length : int, steps of the mean (the running mean is resampled to it after every merge,
        so it does not grow with the number of demonstrations)
    quaternion : int, optional, the first of 4 quaternion channels: they are warped with the
        sign-invariant cost of :mod:`pft.dtw`, taken in the running mean's hemisphere before every
        average and renormalized after it, so ``aligned`` holds them in the mean's hemisphere
    scale : ndarray of shape (n_channels,), optional, each channel's factor in the alignment cost
        (:func:`pft.channels.alignment_scale`; 1 on the quaternion channels); the outputs stay in
        the sequences' units

    Returns
    -------
    mean : ndarray of shape (length, n_channels)
    aligned : ndarray of shape (K, length, n_channels)
    aligned_t : ndarray of shape (K, length)
    """
    from .dtw import align

    if scale is not None:
        if quaternion is not None and np.any(scale[quaternion:quaternion + 4] != 1.0):
            raise ValueError("scale: the quaternion channels' factors must be 1")
        mean, aligned, aligned_t = dtw_mean([s * scale for s in seqs], times, length=length, method=method,
                                            radius=radius, quaternion=quaternion)
        return mean / scale, aligned / scale, aligned_t
    first = seqs[0]
    if quaternion is not None:
        first = first.copy()
        first[:, quaternion:quaternion + 4] = qcontinuous(first[:, quaternion:quaternion + 4])
    mean = _renormalized(_resample(first, length), quaternion)
    for k in range(1, len(seqs)):
        _, path = align(mean, seqs[k], method=method, radius=radius, quaternion=quaternion)
        matched = _in_hemisphere(seqs[k][path[:, 1]], mean[path[:, 0]], quaternion)
        merged = (k * mean[path[:, 0]] + matched) / (k + 1)
        mean = _renormalized(_resample(merged, length), quaternion)
    aligned = np.empty((len(seqs), length, mean.shape[1]))
    aligned_t = np.empty((len(seqs), length))
    for k, (seq, t) in enumerate(zip(seqs, times)):
        _, path = align(mean, seq, method=method, radius=radius, quaternion=quaternion)
        matched = _in_hemisphere(seq[path[:, 1]], mean[path[:, 0]], quaternion)
        grouped = _group_mean(np.column_stack([matched, t[path[:, 1]]]), path[:, 0], length)
        aligned[k], aligned_t[k] = _renormalized(grouped[:, :-1], quaternion), grouped[:, -1]
    return mean, aligned, aligned_t


def backward_velocity(P: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Velocity channels of positions ``P (n, n_dims)`` at times ``t (n,)``: backward
    differences × VELOCITY_TIME, 0 at the first sample (as online, where no earlier one exists)."""
    v = np.zeros_like(P)
    v[1:] = np.diff(P, axis=0) / np.diff(t)[:, None] * VELOCITY_TIME
    return v


def tube_from_aligned(aligned: np.ndarray, aligned_t: np.ndarray, *, n_dims: int, has_orientation: bool,
                      has_velocity: bool = False, continuous: tuple[str, ...] = (),
                      discrete_values: Mapping[str, np.ndarray] | None = None,
                      discrete_weight: float = 1.0, velocity_noise: float = 0.0) -> FlowTube:
    """Per-step mean and covariance of aligned demonstrations (Alg. 4.3 lines 13–15).

    ``aligned (K, n_steps, n_channels + Σ V)``, ``aligned_t (K, n_steps)``: the pose channels
    (:func:`layout`, with ``continuous`` last), then the discrete channels' encodings
    (:func:`pft.channels.encode` of ``discrete_values`` with weight ``discrete_weight``). The
    quaternion channels' mean is the eigenvector mean of each step's samples (sign-invariant, kept
    sign-continuous along the tube) and their covariance is about it, with the samples taken in its
    hemisphere. ``velocity_noise``: one velocity sample's sensor noise (:mod:`pft.sensor_noise`).
    """
    K = aligned.shape[0]
    d, q0 = layout(n_dims, has_velocity, has_orientation, len(continuous))
    pose = aligned[..., :d]
    mean = pose.mean(axis=0)
    if has_orientation:
        pose = pose.copy()
        q = slice(q0, q0 + 4)
        mean[:, q] = qcontinuous(qmean(np.swapaxes(pose[:, :, q], 0, 1), ref=mean[:, q]))
        pose[:, :, q] = qalign(pose[:, :, q], mean[None, :, q])
    centred = pose - mean
    cov = np.einsum("knd,kne->nde", centred, centred) / max(K - 1, 1)
    t_mean = aligned_t.mean(axis=0)
    t_std = aligned_t.std(axis=0, ddof=1 if K > 1 else 0)
    discrete = _channels.fit(aligned[..., d:], discrete_values or {}, discrete_weight)
    channel_range = np.ptp(pose[..., d - len(continuous):], axis=(0, 1))   # over demos and steps
    return FlowTube.from_moments(mean, cov, t_mean, t_std, n_dims=n_dims, has_orientation=has_orientation,
                                 has_velocity=has_velocity, continuous=continuous, discrete=discrete, n_demos=K,
                                 channel_range=channel_range, velocity_noise=velocity_noise)


def transform(tube: FlowTube, A: np.ndarray, b: np.ndarray) -> FlowTube:
    """The tube under per-step affine maps ``x' = A[n] x + b[n]`` (``A (n|1, d, d)``, ``b (n|1, d)``);
    channels past ``d`` (the continuous ones) map by identity, the discrete ones are unchanged.

    Means map affinely, covariances as ``A Σ Aᵀ``, and the precomputed terms
    follow without a new factorization: ``Σ'⁻¹ = A⁻ᵀ Σ⁻¹ A⁻¹``, ``W' = W A⁻¹``
    (a whitening matrix, no longer triangular), ``G' = G − log|det A|``. No
    re-regularization, so the floor scales with the motion.
    """
    d, full = A.shape[-1], tube.n_channels
    if d < full:
        A = np.concatenate([np.concatenate([A, np.zeros(A.shape[:-1] + (full - d,))], -1),
                            np.broadcast_to(np.eye(full)[d:], A.shape[:1] + (full - d, full))], -2)
        b = np.concatenate([b, np.zeros(b.shape[:-1] + (full - d,))], -1)
    A_inv = np.linalg.inv(A)
    _, logdet = np.linalg.slogdet(A)
    mean = np.einsum("nij,nj->ni", np.broadcast_to(A, (tube.n_steps,) + A.shape[1:]), tube.mean) + b
    arrays = (mean, A @ tube.cov @ np.swapaxes(A, -1, -2), np.swapaxes(A_inv, -1, -2) @ tube.inv @ A_inv,
              tube.log_norm - logdet, tube.whiten @ A_inv)
    for arr in arrays:
        arr.setflags(write=False)
    out = FlowTube(*arrays, tube.time_mean, tube.time_std, n_dims=tube.n_dims,
                   has_orientation=tube.has_orientation, n_demos=tube.n_demos, has_velocity=tube.has_velocity,
                   continuous=tube.continuous, discrete=tube.discrete, channel_range=tube.channel_range)
    extent = _mapped_extent(tube, A)
    if extent is not None:
        out.__dict__["extent"] = extent   # the cached property's own slot
    return out


def _mapped_extent(tube: FlowTube, A: np.ndarray) -> float | None:
    """The extent of ``tube`` mapped by ``A (n|1, d, d)`` without a new diameter: its cached extent times
    the scale of the similarity that maps the positions at every step; None when that is not the map."""
    if "extent" not in vars(tube):
        return None
    k = tube.n_dims
    rows = A[:, :k]
    if np.any(rows[..., k:]) or np.any(rows[:, :, :k] != rows[:1, :, :k]):
        return None
    gram = rows[0, :, :k] @ rows[0, :, :k].T
    s2 = float(np.trace(gram)) / k
    if not s2 > 0.0 or np.max(np.abs(gram - s2 * np.eye(k))) > SIMILARITY_TOLERANCE * s2:
        return None
    return float(np.sqrt(s2)) * tube.extent
