"""A grasp in mid-motion: bend the path so the hand closes where the object is.

A generalized tube anchors the task's start and end to their objects (one similarity map per tube), so a
grasp in between (``ball_to_bin``: close on the ball, carry it to the bin) lands wherever that map puts
it, which need not be on the object. :func:`bend_to_grasp` adds to the path a displacement
``d · w(t)`` with ``d = target − p(t_c)`` at the closing sample ``t_c``::

    w = s((t − t_a) / (t_c − t_a))   for t_a ≤ t < t_c      (0 before t_a: the join, or the start)
    w = 1                            while the hand stays closed in place
    w = 1 − s((t − t_h) / (t_e − t_h)) after, to 0 at t_e  (the next opening, or the end)

with the minimum-jerk ``s(u) = 10u³ − 15u⁴ + 6u⁵``, so position, velocity and acceleration stay
continuous and the anchored start and end are untouched. :func:`grasp_object` names the object to close
on: the one of the state nearest the hand at the closing sample.
"""

from __future__ import annotations

import numpy as np

from ..trajectory import State

GRASP_REACH = 0.15   # m: an object farther than this from the planned closing point is not the one grasped
STILL_SPEED = 0.02   # m/s: the hand counts as staying in place below this speed after closing


def closing_sample(grip: np.ndarray | None) -> int | None:
    """The first sample ``i > 0`` where the gripper channel ``grip (T,)`` goes from open to closed, or None."""
    if grip is None:
        return None
    closes = np.flatnonzero((grip[1:] == 1) & (grip[:-1] != 1)) + 1
    return int(closes[0]) if len(closes) else None


def grasp_object(state: State, p_close: np.ndarray, reach: float = GRASP_REACH) -> str | None:
    """The name of ``state``'s object (rows 1..) nearest ``p_close (3,)`` m, if within ``reach`` m; else None."""
    if len(state.names) < 2:
        return None
    gaps = np.linalg.norm(state.P[1:] - np.asarray(p_close, float), axis=1)
    i = int(np.argmin(gaps))
    return state.names[1 + i] if gaps[i] <= reach else None


def _smooth(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk ``s(u)`` and ``ds/du`` for ``u`` clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * u * u * (1.0 - u) ** 2


def bend_to_grasp(t: np.ndarray, p: np.ndarray, v: np.ndarray, grip: np.ndarray, target: np.ndarray,
                  t_from: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities ``(T, 3)`` bent so the hand is at ``target (3,)`` m when ``grip (T,)`` closes.

    ``t (T,)`` s, ``p``, ``v (T, 3)`` m, m/s; the bend starts at ``t_from`` s (after a join). Unchanged
    when the gripper never closes after ``t_from``. See the module docstring for the weight."""
    c = closing_sample(grip)
    if c is None or t[c] <= t_from:
        return p, v
    d = np.asarray(target, float) - p[c]
    opens = np.flatnonzero((grip[c:] != 1))
    e = c + int(opens[0]) if len(opens) else len(t) - 1
    moving = np.flatnonzero(np.linalg.norm(v[c:e + 1], axis=1) > STILL_SPEED)
    h = c + int(moving[0]) if len(moving) else e
    rise, drise = _smooth((t - t_from) / (t[c] - t_from))
    w = np.where(t < t[c], rise, 1.0)
    dw = np.where(t < t[c], drise / (t[c] - t_from), 0.0)
    if e > h:
        fall, dfall = _smooth((t - t[h]) / (t[e] - t[h]))
        after = t >= t[h]
        w = np.where(after, 1.0 - fall, w)
        dw = np.where(after, -dfall / (t[e] - t[h]), dw)
    return p + w[:, None] * d, v + dw[:, None] * d
