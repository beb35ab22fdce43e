"""The tube's mean as a function of time: positions, velocities, orientations, covariances and the
discrete channels' most likely values, at any times since the motion's start.

Timing is the demonstrations': step ``n`` of the tube is at its mean time ``time_mean[n]`` (s since the
start). Positions are a smoothing cubic spline in time (scipy's ``make_smoothing_spline`` with
``λ = ρ SMOOTHING_TIME⁴``, ρ the tube's steps per second: the DTW mean averages positions and times
separately, so steps crowded in time carry position noise that an interpolating spline turns into
velocity spikes); its derivative is the feed-forward velocity, m/s. Orientations are the same
smoothing spline through the sign-continuous quaternions (normalized), each step weighted by
``min(1, (σ_r / σ)²)``, ``σ`` its largest angular spread and ``σ_r`` the spread that earns full
rotational stiffness (:data:`pft.execute.compliance.SIGMA_STIFF_ROTATION`): where the demonstrations
agree the path follows the mean, where they disagree (a mean of widely spread headings can swing by
over 100° in one step) it bridges smoothly, inside that spread, between the steps they agree on.
Covariances are linear between steps (a convex blend of SPD matrices stays SPD).

:meth:`Nominal.warp` maps an execution's time to the tube's: the demonstrations' timing, slowed
(``dτ/dt = min(1, ω_max / ω(τ))``) wherever the mean turns faster than the robot's wrist can
follow, ``ω(τ)`` the mean's angular speed; a human turns a tool faster than an arm's wrist joints
may, and an arm held to its joint-velocity limits lags in position as well. Before the first step and after the last the
tube's end poses hold, at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_smoothing_spline

from ..geometry import qcontinuous
from ..tube import FlowTube, layout
from .compliance import SIGMA_STIFF_ROTATION, angular_spread

MIN_STEP_TIME = 1e-6   # s, ties in the tube's mean times are spread this far apart
WARP_OVERSAMPLE = 2    # tube-time grid points per execution sample on which the warp is integrated
SMOOTHING_TIME = 0.05  # s, the time scale of the position spline's smoothing


@dataclass(frozen=True, eq=False)
class Nominal:
    """The mean of ``tube`` over time. ``times (n_steps,)`` s, strictly increasing from 0."""

    tube: FlowTube
    times: np.ndarray
    spline: BSpline
    turn: BSpline | None

    @classmethod
    def of(cls, tube: FlowTube) -> "Nominal":
        if tube.n_dims != 3:
            raise ValueError(f"tube: expected a 3-D tube to execute, got n_dims={tube.n_dims}")
        if tube.n_steps < 5:
            raise ValueError(f"tube: expected at least 5 steps to execute, got {tube.n_steps}")
        t = np.maximum.accumulate(np.asarray(tube.time_mean, float) - float(tube.time_mean[0]))
        t = t + MIN_STEP_TIME * np.cumsum(np.r_[0, np.diff(t) <= 0])
        lam = len(t) / t[-1] * SMOOTHING_TIME ** 4
        spline = make_smoothing_spline(t, tube.positions, lam=lam, axis=0)
        turn = None
        if tube.has_orientation:
            q = qcontinuous(tube.orientations)
            spread = angular_spread(q, _quaternion_cov(tube)).max(axis=1)
            w = np.minimum(1.0, (SIGMA_STIFF_ROTATION / spread) ** 2)
            turn = make_smoothing_spline(t, q, w=w, lam=lam, axis=0)
        return cls(tube, t, spline, turn)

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
        if self.turn is None:
            q = np.array([1.0, 0.0, 0.0, 0.0]) if fallback is None else np.asarray(fallback, float)
            return np.tile(q, (len(t), 1))
        q = self.turn(np.clip(t, 0.0, self.duration))
        return qcontinuous(q / np.linalg.norm(q, axis=1, keepdims=True))

    def angular_speed(self, t: np.ndarray) -> np.ndarray:
        """The mean's angular speed ``(T,)`` rad/s at times ``t (T,)`` s (zeros without orientation)."""
        if self.turn is None:
            return np.zeros(len(t))
        tc = np.clip(t, 0.0, self.duration)
        q, dq = self.turn(tc), self.turn(tc, 1)
        n = np.linalg.norm(q, axis=1, keepdims=True)
        u = q / n
        return 2.0 * np.linalg.norm(dq - u * np.sum(u * dq, axis=1, keepdims=True), axis=1) / n[:, 0]

    def warp(self, t0: float, rate_hz: float, max_angular_speed: float) -> tuple[np.ndarray, np.ndarray]:
        """The execution's time ``(G,)`` s at each tube time ``(G,)`` s of a grid from ``t0`` to the end, and
        that grid: ``dτ/dt = min(1, max_angular_speed / ω(τ))`` (module docstring), integrated by trapezoids."""
        n = max(int(math.ceil((self.duration - t0) * rate_hz * WARP_OVERSAMPLE)), 1) + 1
        tau = np.linspace(t0, self.duration, n)
        slow = np.maximum(self.angular_speed(tau) / max_angular_speed, 1.0)   # dt/dτ
        return np.concatenate([[0.0], np.cumsum(np.diff(tau) * 0.5 * (slow[1:] + slow[:-1]))]), tau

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
        return _quaternion_cov(self.tube) if self.tube.has_orientation else None

    def discrete(self, steps: np.ndarray) -> dict[str, np.ndarray]:
        """Each discrete channel's most likely seen value ``(T,)`` int at tube ``steps (T,)`` (the "other"
        column is never a command)."""
        return {ch.name: np.asarray(ch.values)[np.argmax(ch.log_prob[:, :-1], axis=1)][steps].astype(np.int64)
                for ch in self.tube.discrete}


def _quaternion_cov(tube: FlowTube) -> np.ndarray:
    """The quaternion block ``(n_steps, 4, 4)`` of a tube with orientation's covariances."""
    q0 = layout(3, tube.has_velocity, False)[1]
    return tube.cov[:, q0:q0 + 4, q0:q0 + 4]
