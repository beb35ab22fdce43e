"""The tubes of a recognizer as the compiled kernel takes them (:class:`pft._kernels.TubeStack`): padded to the
longest, centred, inverse covariances packed, with the time statistics, priors and channel weights of each tube."""

from __future__ import annotations

import numpy as np

from . import _kernels, channels, progress_prior
from .tube import VELOCITY_TIME, FlowTube, layout

VELOCITY_CLIP = 3.0   # observed speed at most this many times the fastest tube's mean speed


def _min_dt(tubes: list[FlowTube]) -> float:
    """Seconds: velocity of an observation against the newest earlier sample at least 0.9 tube
    steps back (the previous one at the demonstrations' rate, despite jitter; several back on
    faster streams)."""
    return 0.9 * float(np.median([t.duration / max(t.n_steps - 1, 1) for t in tubes]))


def _max_speed(tubes: list[FlowTube]) -> float:
    """A glitch (a jump in position) must not weigh more than the position error it comes from:
    observed speeds are clipped to VELOCITY_CLIP times the fastest mean speed of any tube."""
    return VELOCITY_CLIP * max((float(np.max(np.linalg.norm(t.velocities, axis=1)))
                                for t in tubes if t.has_velocity), default=np.inf)


def _distance_weights(tubes: list[FlowTube]) -> np.ndarray:
    """``(T, d)`` weights of each channel's squared difference in the DTW distance: 1, and the
    tube's ``channel_scale²`` on the continuous channels (:mod:`pft.channels`)."""
    w = np.ones((len(tubes), tubes[0].n_channels))
    for i, tube in enumerate(tubes):
        w[i, tube.n_channels - len(tube.continuous):] = tube.channel_scale ** 2
    return w


def stack_tubes(tubes: list[FlowTube], log_count: np.ndarray,
                prior: str = progress_prior.DEFAULT_PRIOR) -> _kernels.TubeStack:
    """The tubes padded to the longest (the padding repeats the last step and is masked out of n*)
    with their log priors ``log_count (T,)`` and the progress ``prior``, as the compiled kernel takes them."""
    T, n_max, d = len(tubes), max(t.n_steps for t in tubes), tubes[0].n_channels
    first = tubes[0]
    origin = np.zeros(d)
    origin[:first.n_dims] = np.mean(np.concatenate([t.positions for t in tubes]), axis=0)
    mean = np.empty((T, n_max, d))
    inv = np.empty((T, n_max, d, d))
    log_norm = np.empty((T, n_max))
    time_a, time_b = np.zeros((T, n_max)), np.zeros((T, n_max))
    log_t_std = np.full((T, n_max), np.inf)   # +inf masks the padding out of n*
    for i, tube in enumerate(tubes):
        n = tube.n_steps
        mean[i, :n], mean[i, n:] = tube.mean - origin, tube.mean[-1] - origin
        inv[i, :n], inv[i, n:] = tube.inv, tube.inv[-1]
        log_norm[i, :n], log_norm[i, n:] = tube.log_norm, tube.log_norm[-1]
        time_a[i, :n] = np.sqrt(0.5) / tube.time_std
        time_b[i, :n] = time_a[i, :n] * tube.time_mean
        log_t_std[i, :n] = np.log(tube.time_std)
    iu = np.triu_indices(d)
    # float32: the packed inverse is most of what an update reads; the kernel accumulates in float64
    packed = np.moveaxis((inv * (2.0 - np.eye(d)))[:, :, iu[0], iu[1]], 2, 1)
    if np.max(np.abs(packed)) > np.finfo(np.float32).max:
        raise ValueError("tubes: inverse covariances beyond float32's range (variances below about 1e-38)")
    inv_packed = np.ascontiguousarray(packed, dtype=np.float32)
    return _kernels.TubeStack(
        mean=np.ascontiguousarray(np.moveaxis(mean, 2, 1)), inv_packed=inv_packed, log_norm=log_norm,
        time_a=time_a, time_b=time_b, log_t_std=log_t_std,
        lengths=np.array([t.n_steps for t in tubes], dtype=np.int64),
        log_count=np.ascontiguousarray(log_count, dtype=float), origin=origin,
        dist_w=_distance_weights(tubes), n_dims=int(first.n_dims),
        k=int(layout(first.n_dims, first.has_velocity, first.has_orientation)[1]),
        velocity=bool(first.has_velocity), orientation=bool(first.has_orientation), min_dt=_min_dt(tubes),
        max_speed=float(_max_speed(tubes)), velocity_time=float(VELOCITY_TIME),
        n_continuous=len(first.continuous), prior=progress_prior.prior_code(prior), **channels.stack(tubes, n_max))


def widened(tubes: list[FlowTube], spread: float) -> list[FlowTube]:
    """``tubes`` as the recognizer scores them with ``position_spread`` ``spread`` (a deviation from the
    thesis, off at 0): velocity tubes with ``(spread · Ē)²`` (position units²) added to the variance of each
    position dimension at every step, Ē the mean of their :attr:`pft.tube.FlowTube.extent`, one spread for all.

    Why: a position error persists from sample to sample (a motion drawn a few millimetres off its tube stays
    off), a velocity error does not; at the tubes' floors the position densities count one offset over and
    over, and where two tubes share their start the one whose mean start lies nearer decides the first samples
    (LASA's Sharpc and CShape). Widened, the shape's velocity decides them. Not the default: where the start
    position tells tasks apart (world2d's static environment) it delays the decisions. Tubes without velocity
    channels have no evidence free of the offset and are returned as learned; the open-set calibrations are
    learned on unwidened tubes.
    """
    if spread == 0.0 or not tubes[0].has_velocity:   # the recognizer's tubes share one layout
        return tubes
    var = (spread * float(np.mean([t.extent for t in tubes]))) ** 2
    return [_widened(t, var) for t in tubes]


def _widened(tube: FlowTube, var: float) -> FlowTube:
    """``tube`` with ``var`` added to the variance of each position dimension at every step."""
    cov = np.array(tube.cov)
    dims = np.arange(tube.n_dims)
    cov[:, dims, dims] += var
    return FlowTube.from_moments(tube.mean, cov, tube.time_mean, tube.time_std, n_dims=tube.n_dims,
                                 has_orientation=tube.has_orientation, n_demos=tube.n_demos, regularized=True,
                                 has_velocity=True, continuous=tube.continuous, discrete=tube.discrete,
                                 channel_range=tube.channel_range)
