"""The tube's mean as a function of time: positions, velocities, orientations, covariances and the
discrete channels' most likely values, at any times since the motion's start.

Timing is the demonstrations': step ``n`` of the tube is at its mean time ``time_mean[n]`` (s since the
start). Positions are a smoothing cubic spline in time (scipy's ``make_smoothing_spline`` with
``λ = ρ SMOOTHING_TIME⁴``, ρ the tube's steps per second: the DTW mean averages positions and times
separately, so steps crowded in time carry position noise that an interpolating spline turns into
velocity spikes); its derivative is the feed-forward velocity, m/s. Orientations are a slerp between steps (scipy's ``Slerp``, sign-invariant), covariances linear between
steps (a convex blend of SPD matrices stays SPD). Before the first step and after the last the
tube's end poses hold, at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_smoothing_spline
from scipy.spatial.transform import Rotation, Slerp

from ..geometry import qcontinuous
from ..tube import FlowTube, layout

MIN_STEP_TIME = 1e-6   # s, ties in the tube's mean times are spread this far apart
SMOOTHING_TIME = 0.05  # s, the time scale of the position spline's smoothing


@dataclass(frozen=True, eq=False)
class Nominal:
    """The mean of ``tube`` over time. ``times (n_steps,)`` s, strictly increasing from 0."""

    tube: FlowTube
    times: np.ndarray
    spline: BSpline
    slerp: Slerp | None

    @classmethod
    def of(cls, tube: FlowTube) -> "Nominal":
        if tube.n_dims != 3:
            raise ValueError(f"tube: expected a 3-D tube to execute, got n_dims={tube.n_dims}")
        if tube.n_steps < 5:
            raise ValueError(f"tube: expected at least 5 steps to execute, got {tube.n_steps}")
        t = np.maximum.accumulate(np.asarray(tube.time_mean, float) - float(tube.time_mean[0]))
        t = t + MIN_STEP_TIME * np.cumsum(np.r_[0, np.diff(t) <= 0])
        spline = make_smoothing_spline(t, tube.positions, lam=len(t) / t[-1] * SMOOTHING_TIME ** 4, axis=0)
        slerp = None
        if tube.has_orientation:
            q = qcontinuous(tube.orientations)
            slerp = Slerp(t, Rotation.from_quat(q[:, [1, 2, 3, 0]]))
        return cls(tube, t, spline, slerp)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def fraction(self, t: np.ndarray) -> np.ndarray:
        """Fractional step index ``(T,)`` of times ``t (T,)`` s, clamped to the tube."""
        return np.interp(t, self.times, np.arange(len(self.times), dtype=float))

    def step(self, t: np.ndarray) -> np.ndarray:
        """The nearest tube step ``(T,)`` of times ``t (T,)`` s."""
        return np.rint(self.fraction(t)).astype(np.int64)

    def position(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(T, 3)`` m and velocities ``(T, 3)`` m/s at times ``t (T,)`` s."""
        tc = np.clip(t, 0.0, self.duration)
        inside = ((t >= 0.0) & (t <= self.duration))[:, None]
        return self.spline(tc), np.where(inside, self.spline(tc, 1), 0.0)

    def orientation(self, t: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
        """Unit quaternions ``(T, 4)`` [w, x, y, z], sign-continuous; without a learned orientation
        ``fallback (4,)`` (default identity) throughout."""
        if self.slerp is None:
            q = np.array([1.0, 0.0, 0.0, 0.0]) if fallback is None else np.asarray(fallback, float)
            return np.tile(q, (len(t), 1))
        xyzw = self.slerp(np.clip(t, 0.0, self.duration)).as_quat()
        return qcontinuous(xyzw[:, [3, 0, 1, 2]])

    def between(self, values: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Per-step ``values (n_steps, ...)`` linearly interpolated to times ``t (T,)`` s: ``(T, ...)``."""
        f = self.fraction(t)
        lo = np.floor(f).astype(np.int64)
        hi = np.minimum(lo + 1, len(self.times) - 1)
        w = (f - lo).reshape((-1,) + (1,) * (values.ndim - 1))
        return (1.0 - w) * values[lo] + w * values[hi]

    def covariance(self, t: np.ndarray) -> np.ndarray:
        """Position covariances ``(T, 3, 3)`` m² at times ``t (T,)`` s."""
        return self.between(self.tube.cov[:, :3, :3], t)

    def orientation_covariance(self) -> np.ndarray | None:
        """The tube's quaternion covariances ``(n_steps, 4, 4)`` per step; None without orientation."""
        if not self.tube.has_orientation:
            return None
        q0 = layout(3, self.tube.has_velocity, False)[1]
        return self.tube.cov[:, q0:q0 + 4, q0:q0 + 4]

    def discrete(self, steps: np.ndarray) -> dict[str, np.ndarray]:
        """Each discrete channel's most likely seen value ``(T,)`` int at tube ``steps (T,)`` (the "other"
        column is never a command)."""
        return {ch.name: np.asarray(ch.values)[np.argmax(ch.log_prob[:, :-1], axis=1)][steps].astype(np.int64)
                for ch in self.tube.discrete}
