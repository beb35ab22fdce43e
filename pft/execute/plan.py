"""From a tube to an execution (thesis sec. 4.4): :func:`plan_execution`.

The tube's mean (:mod:`pft.execute.nominal`, the demonstrations' timing, slowed where the mean turns
faster than ``limits.max_angular_speed``: :meth:`~pft.execute.nominal.Nominal.warp`) is sampled at the
controller's rate from step 0, or from the recognizer's matched step ``n*``. A join from the robot's current pose
adds to it an error that decays to zero over the join horizon ``H``: with ``u = τ / H``,

    e(τ) = e₀ h₀(u) + ė₀ H h₁(u),  h₀ = 1 − 10u³ + 15u⁴ − 6u⁵,  h₁ = u − 6u³ + 8u⁴ − 3u⁵

(the quintic whose position, velocity and acceleration match ``e₀ = p_now − p_tube(n*)``,
``ė₀ = v_now − v_tube(n*)`` and 0 at τ = 0, and are 0 at τ = H), so neither position nor velocity
jumps. ``H = max(limits.blend_time, 1.875 |e₀| / v_peak)``: the decay's peak speed ``1.875 |e₀| / H``
stays under the tube's own peak speed ``v_peak`` over the rest of the motion (at least
``MIN_JOIN_SPEED``). The orientation error's rotation vector decays by the minimum-jerk
``1 − h₀(u)`` the same way. A grasp in mid-motion bends the path onto the object
(:mod:`pft.execute.grasp`), and the end onto the task's end target (:mod:`pft.execute.goal`).
Obstacles then bend the path (:mod:`pft.execute.obstacles`) and the stiffness follows the tube,
raised where the effector passes an obstacle closely (:mod:`pft.execute.compliance`).
A gripper change the tube makes during the join waits for its end (the hand grasps and lets go on the tube).
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Any, Callable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from .._validate import as_float_array, check_finite, check_shape
from ..geometry import qcontinuous, qmul
from ..tube import FlowTube
from . import compliance
from .execution import GRIPPER, Current, Execution, Report
from .goal import bend_to_goal, goal_covariance, goal_start, goal_weight
from .grasp import bend_to_grasp, grasp_mahalanobis
from .limits import DEFAULT_LIMITS, ExecutionLimits
from .nominal import Nominal
from .obstacles import Effector, Obstacle, avoid, mahalanobis, pinned_samples
from .obstacles import clearance as clearance_of

MIN_JOIN_SPEED = 0.05   # m/s, the slowest a join may close its gap at (tubes that barely move)


def _check(tube: Any, rate_hz: Any, start: Any, limits: Any) -> tuple[float, int, ExecutionLimits]:
    if not isinstance(tube, FlowTube):
        raise TypeError(f"tube: expected a pft.FlowTube, got {type(tube).__name__}")
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz: expected a finite positive rate in Hz, got {rate_hz!r}")
    if start is not None and not (isinstance(start, (int, np.integer)) and 0 <= start < tube.n_steps):
        raise ValueError(f"start: expected a tube step in [0, {tube.n_steps - 1}] or None, got {start!r}")
    limits = DEFAULT_LIMITS if limits is None else limits
    if not isinstance(limits, ExecutionLimits):
        raise TypeError(f"limits: expected ExecutionLimits, got {type(limits).__name__}")
    return float(rate_hz), int(start or 0), limits


def _point(value: Any, name: str) -> np.ndarray:
    """``value`` as a finite position (3,) m; the edge's errors name ``name``."""
    p = as_float_array(value, name)
    check_shape(p, (3,), name)
    check_finite(p, name)
    return p


def join_horizon(nominal: Nominal, t0: float, gap: float, limits: ExecutionLimits) -> float:
    """The join's horizon ``H`` s for a gap of ``gap`` m at tube time ``t0`` s (module docstring)."""
    rest = np.linspace(t0, nominal.duration, 256)
    v_peak = max(float(np.max(np.linalg.norm(nominal.position(rest)[1], axis=1))), MIN_JOIN_SPEED)
    return max(limits.blend_time, 1.875 * gap / v_peak)


def _decay(tau: np.ndarray, H: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``h₀, h₀', h₁, h₁'`` (each ``(T,)``, derivatives per second) of the join at times ``tau`` s."""
    u = np.clip(tau / H, 0.0, 1.0)
    h0 = 1.0 - u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
    d0 = -30.0 * u * u * (1.0 - u) ** 2 / H
    h1 = u - u ** 3 * (6.0 - 8.0 * u + 3.0 * u * u)
    d1 = 1.0 - u * u * (18.0 - 32.0 * u + 15.0 * u * u)
    return h0, d0, h1 * H, np.where(u < 1.0, d1, 0.0)


def _joined(tau: np.ndarray, p: np.ndarray, v: np.ndarray, q: np.ndarray, current: Current | None, H: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities and quaternions ``(T, 3|3|4)`` joined from ``current`` over ``H`` s."""
    if current is None or H <= 0.0:
        return p, v, q
    e0, de0 = current.p - p[0], current.velocity - v[0]
    h0, d0, h1, d1 = _decay(tau, H)
    p = p + e0 * h0[:, None] + de0 * h1[:, None]
    v = v + e0 * d0[:, None] + de0 * d1[:, None]
    if current.q is not None:
        r0 = (Rotation.from_quat(q[0, [1, 2, 3, 0]]).inv() * Rotation.from_quat(current.q[[1, 2, 3, 0]])).as_rotvec()
        err = Rotation.from_rotvec(h0[:, None] * r0).as_quat()[:, [3, 0, 1, 2]]
        q = qcontinuous(qmul(q, err))
    return p, v, q


def _tube_times(nominal: Nominal, t0: float, H: float, rate_hz: float, limits: ExecutionLimits
                ) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray], float]:
    """The motion's execution time ``rest`` s from tube time ``t0`` s, and two maps of execution times ``(T,)``
    s: to tube times ``(T,)`` s (:meth:`Nominal.warp`; held at the end after it) and to the pace ``dτ/dt (T,)``
    (0 after the end, where the tube's end pose holds at rest)."""
    t_of, grid = nominal.warp(t0, rate_hz, limits.max_angular_speed)
    rest = float(t_of[-1])

    def tau(t: np.ndarray) -> np.ndarray:
        return np.interp(t, t_of, grid)

    def pace(t: np.ndarray) -> np.ndarray:
        w = nominal.angular_speed(tau(t))
        return np.where(t <= rest, np.minimum(1.0, limits.max_angular_speed / np.maximum(w, 1e-12)), 0.0)
    return tau, pace, rest


def _times(rest: float, H: float, rate_hz: float) -> np.ndarray:
    """Sample times ``(T,)`` s every ``1/rate_hz`` from 0 until the motion and the join have both ended."""
    return np.arange(int(math.ceil(max(rest, H) * rate_hz - 1e-9)) + 1) / rate_hz


def plan_execution(tube: FlowTube, *, rate_hz: float, start: int | None = None, current: Any = None,
                   obstacles: Sequence[Obstacle] = (), limits: ExecutionLimits | None = None,
                   grasp_at: Any = None, goal: Any = None, effector: Effector | None = None) -> Execution:
    """The execution of ``tube`` (a tube already generalized to the current scene, e.g.
    :meth:`pft.TaskEntry.tube_for`) at ``rate_hz`` samples per second.

    ``start``: None runs from step 0; a step ``n*`` (the recognizer's matched step) runs the rest of the
    motion from it. ``current`` (:class:`Current`, or a :class:`pft.State` whose effector is at rest):
    the robot's pose now, joined without a jump (module docstring); required with ``start``.
    ``grasp_at``: the centre (3,) m of the object the gripper closes on (e.g. its position in the state,
    :func:`pft.execute.grasp.grasp_object`); the path reaches it when the gripper closes.
    ``goal``: the task's end target ``(position (3,) m, covariance (3, 3) m²)``, e.g.
    :func:`pft.execute.bindings.end_target`; the motion ends on it, with the stiffness near the end from
    its precision (:mod:`pft.execute.goal`).
    ``obstacles``: spheres and boxes the path bends around inside the tube (``report.collision_free`` is
    False when it cannot), keeping the ``effector``'s bulk clear of them (:class:`~pft.execute.obstacles.Effector`,
    turned with the planned orientation, per tube step if given so; the tool point alone without one), with
    the path on its reference around a gripper change (:func:`~pft.execute.obstacles.pinned_samples`).
    Raises ValueError or TypeError naming the argument on bad input.
    """
    rate_hz, n0, limits = _check(tube, rate_hz, start, limits)
    if start is not None and current is None:
        raise ValueError("current: required when start is given (the pose the join leaves from)")
    cur = None if current is None else Current.of(current)
    nominal = Nominal.of(tube)
    t0 = float(nominal.times[n0])
    p_tube = nominal.position(np.array([t0]))[0]
    H = 0.0 if cur is None else join_horizon(nominal, t0, float(np.linalg.norm(cur.p - p_tube[0])), limits)
    tau, pace, rest = _tube_times(nominal, t0, H, rate_hz, limits)
    t = _times(rest, H, rate_hz)
    tau, pace = tau(t), pace(t)
    mean, v = nominal.position(tau)
    v = v * pace[:, None]
    q = nominal.orientation(tau, None if cur is None else cur.q)
    p, v, q = _joined(t, mean, v, q, cur, H)
    steps = nominal.step(tau)
    channels = _grip_after_join(nominal.discrete(steps), t, H)
    cov = nominal.covariance(tau)
    grasp = 0.0
    if grasp_at is not None and GRIPPER in channels:
        target = _point(grasp_at, "grasp_at")
        p, v = bend_to_grasp(t, p, v, channels[GRIPPER], target, mean, cov, H, limits.max_mahalanobis)
        grasp = grasp_mahalanobis(t, channels[GRIPPER], target, mean, cov, H)
    stiffness_cov = cov
    if goal is not None:
        goal_p, goal_cov = _goal(goal)
        p, v = bend_to_goal(t, p, v, goal_p, goal_start(t, channels.get(GRIPPER), limits.blend_time))
        arriving = goal_weight(t, float(t[-1]), float(t[-1]) - limits.blend_time)[0]
        stiffness_cov = goal_covariance(cov, goal_cov, arriving)
    after = t >= H
    p, v, avoided, gaps, mahalanobis = _around(tuple(obstacles), effector, t, p, v, q, steps, mean, cov, after,
                                              channels.get(GRIPPER), limits)
    clearance = float(np.min(gaps))
    report = Report(collision_free=bool(clearance >= limits.clearance and mahalanobis <= limits.max_mahalanobis),
                    min_clearance=clearance, max_mahalanobis=mahalanobis, join_time=H, avoided=avoided,
                    grasp_mahalanobis=grasp)
    K, kr = _stiffness(nominal, tau, stiffness_cov, gaps if obstacles else None, effector, rate_hz, limits)
    return Execution(t=t, p=p, q=q, velocity=v, channels=MappingProxyType(channels), cov=cov, stiffness=K,
                     rotational_stiffness=kr, tube_step=steps, tube_time=tau, report=report, rate_hz=rate_hz)


def _stiffness(nominal: Nominal, tau: np.ndarray, cov: np.ndarray, gaps: np.ndarray | None,
               effector: Effector | None, rate_hz: float, limits: ExecutionLimits) -> tuple[np.ndarray, np.ndarray]:
    """Translational ``(T, 3, 3)`` N/m and rotational ``(T, 3)`` N·m/rad stiffness at tube times ``tau (T,)`` s
    from the covariance ``cov (T, 3, 3)`` m² the arm is held to, raised where the bulk's ``gaps (T,)`` m to an
    obstacle are small (compliance's "near an obstacle"; None: no obstacle)."""
    kr = nominal.between(_rotational_stiffness(nominal, limits), tau)
    if gaps is not None:
        near = compliance.held_gap(gaps, rate_hz)
        cov = compliance.clearance_covariance(cov, near, limits)
        kr = compliance.clearance_rotational_stiffness(kr, near, _reach(effector), limits)
    return compliance.translational_stiffness(cov, limits), kr


def _grip_after_join(channels: dict[str, np.ndarray], t: np.ndarray, H: float) -> dict[str, np.ndarray]:
    """``channels`` with the gripper ``(T,)`` held at its first value during the join (times ``t (T,)`` s before
    ``H`` s): a grasp or a release the tube makes then waits until the path is on the tube, so the hand lets go
    or closes where the tube does, not on the way from the robot's pose."""
    grip = channels.get(GRIPPER)
    if grip is None or H <= 0.0:
        return channels
    held = np.where(t < H, grip[0], grip)
    return {**channels, GRIPPER: held.astype(grip.dtype)}


def _around(obstacles: tuple[Obstacle, ...], effector: Any, t: np.ndarray, p: np.ndarray, v: np.ndarray,
            q: np.ndarray, steps: np.ndarray, mean: np.ndarray, cov: np.ndarray, after: np.ndarray,
            grip: np.ndarray | None, limits: ExecutionLimits
            ) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray, float]:
    """The path ``p, v`` bent around ``obstacles`` with the ``effector``'s bulk (:mod:`pft.execute.obstacles`),
    whether it was, the bulk's clearance ``(T,)`` m per sample (inf without obstacles) and the largest
    Mahalanobis distance after the join."""
    if effector is not None and not isinstance(effector, Effector):
        raise TypeError(f"effector: expected a pft.execute.obstacles.Effector, got {type(effector).__name__}")
    bulk = None if effector is None else effector.at(q, steps)
    avoided = False
    if obstacles:
        p, v, avoided = avoid(t, p, v, mean, cov, after, obstacles, limits, bulk, pinned_samples(t, grip))
    m = mahalanobis(p[after], mean[after], cov[after]) if np.any(after) else np.zeros(1)
    return p, v, avoided, clearance_of(p, obstacles, bulk), float(np.max(m))


def _reach(effector: Effector | None) -> float:
    """The farthest point (m) of ``effector``'s bulk from its reference point (0 for the point alone)."""
    if effector is None:
        return 0.0
    return float(np.max(np.linalg.norm(effector.offsets, axis=-1) + effector.radii))


def _rotational_stiffness(nominal: Nominal, limits: ExecutionLimits) -> np.ndarray:
    """Per tube step the rotational stiffness ``(n_steps, 3)`` N·m/rad (:mod:`pft.execute.compliance`; samples
    between steps blend it linearly)."""
    tube = nominal.tube
    cov_q = nominal.orientation_covariance()
    spread = None if cov_q is None else compliance.angular_spread(tube.orientations, cov_q)
    return compliance.rotational_stiffness(spread, tube.n_steps, limits)


def _goal(goal: Any) -> tuple[np.ndarray, np.ndarray]:
    """``goal`` as ``(position (3,) m, covariance (3, 3) m², symmetric positive definite)``."""
    if not (isinstance(goal, (tuple, list)) and len(goal) == 2):
        raise ValueError(f"goal: expected (position (3,), covariance (3, 3)), got {type(goal).__name__}")
    p = _point(goal[0], "goal position")
    cov = as_float_array(goal[1], "goal covariance")
    check_shape(cov, (3, 3), "goal covariance")
    check_finite(cov, "goal covariance")
    if not (np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)):
        raise ValueError("goal covariance: expected a symmetric positive definite (3, 3) matrix in m²")
    return p, cov
