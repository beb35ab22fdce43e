"""The task's end target: the path's end bent onto where the motion variables put it, and the stiffness
near the end raised to the precision they give it.

A generalized tube maps the task's anchors with one similarity about the vertical
(:mod:`pft.normalize`), which need not land its end on the learned end: ``go_home`` starts anywhere and
ends at a fixed pose, and a map that keeps the vertical cannot stretch every start→end onto it. The
tube's end is also wide along the way it was travelled (the demonstrations reach it at different
times), so its stiffness there is the least the limits allow and joint friction stops the arm short.
The task's own end variable (relEffEnd to an object that stays put, else absEnd: the tube's anchor,
:func:`pft.execute.bindings.end_target`) says where the motion ends, ``p_g``, and how precisely, ``Σ_g``.
:func:`bend_to_goal` adds to the path ``d · w(t)``, ``d = p_g − p(t_e)``,

    w = s((t − t_a) / (t_e − t_a)),  s(u) = 10u³ − 15u⁴ + 6u⁵  (clipped to [0, 1])

with ``t_e`` the execution's last sample (the motion and any join from the current pose have both
ended there) and ``t_a`` the last change of the gripper (else the start), at most ``t_e`` minus the
shortest blend: position, velocity and acceleration stay continuous, the start stays where the join
leaves from, and a grasp before ``t_a`` is untouched. :func:`goal_covariance` is the covariance
the stiffness is computed from, ``(Σ⁻¹ + w_k Σ_g⁻¹)⁻¹``, ``w_k`` the same ``s`` over the last
``blend_time`` only: the goal's information added as the arm arrives, at the end the product of the
two Gaussians (the tube's own covariance still bounds the path); earlier the compliance is the tube's.
"""

from __future__ import annotations

import numpy as np

from .grasp import min_jerk


def goal_weight(t: np.ndarray, t_end: float, t_a: float) -> tuple[np.ndarray, np.ndarray]:
    """The bend's weight ``w (T,)`` and ``dw/dt (T,)`` 1/s at times ``t (T,)`` s: 0 before ``t_a``, 1 from ``t_end``."""
    span = max(t_end - t_a, 1e-9)
    w, dw = min_jerk((t - t_a) / span)
    return w, dw / span


def goal_start(t: np.ndarray, grip: np.ndarray | None, blend: float) -> float:
    """``t_a`` s (module docstring) for an execution at times ``t (T,)`` with gripper channel ``grip (T,)``."""
    changes = np.flatnonzero(np.diff(grip) != 0) + 1 if grip is not None else np.array([], int)
    t_grip = float(t[changes[-1]]) if len(changes) else 0.0
    return float(np.clip(t_grip, 0.0, max(t[-1] - blend, 0.0)))


def bend_to_goal(t: np.ndarray, p: np.ndarray, v: np.ndarray, goal: np.ndarray, t_a: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities ``(T, 3)`` m, m/s bent so the execution ends (its last sample, where the
    motion and any join have ended) on ``goal (3,)`` m; ``t (T,)`` s, ``p``, ``v (T, 3)``."""
    d = np.asarray(goal, float) - p[-1]
    w, dw = goal_weight(t, float(t[-1]), t_a)
    return p + w[:, None] * d, v + dw[:, None] * d


def goal_covariance(cov: np.ndarray, goal_cov: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(Σ⁻¹ + w Σ_g⁻¹)⁻¹ (T, 3, 3)`` m² from the tube's ``cov (T, 3, 3)``, the goal's ``goal_cov (3, 3)`` and
    the weights ``w (T,)``."""
    info = np.linalg.inv(cov) + w[:, None, None] * np.linalg.inv(goal_cov)[None]
    out = np.linalg.inv(info)
    return 0.5 * (out + np.swapaxes(out, -1, -2))
