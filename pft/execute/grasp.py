"""A grasp in mid-motion: bend the path so the hand closes where the object is.

A tube normalized with one map (:mod:`pft.normalize`) anchors only the task's start and end, so a grasp in
between (``ball_to_bin``: close on the ball, carry it to the bin) lands wherever that map puts it, which
need not be on the object. The executor's tube (:func:`pft.execute.tube_for`) is normalized piecewise at
the key steps the demonstrations agree on (:mod:`pft.key_steps`), which puts the tube's mean on the
object at the closing; the bend takes up what remains (the object itself rather than the learned offset
to it, a tube learned without key steps). :func:`bend_to_grasp` adds to the path a displacement
``d · w(t)`` with ``d = target − p(t_c)`` at the closing sample ``t_c``::

    w = s((t − t_a) / (t_c − t_a))   for t_a ≤ t < t_c   (t_a = max(t_from, t_c − r), t_from the join's end)
    w = 1                            while the hand stays closed in place, until t_h
    w = 1 − s((t − t_h) / τ)         after, to 0 at t_h + τ, τ = min(f, t_e − t_h)
                                     (t_e: the next opening, or the end)

with the minimum-jerk ``s(u) = 10u³ − 15u⁴ + 6u⁵``, so position, velocity and acceleration stay
continuous and the anchored start and end are untouched. The rise ``r`` and fall ``f`` are chosen among
:data:`BEND_TIMES` against the tube (its mean and covariance per sample): the longest (the gentlest)
that keeps the bent path within ``max_mahalanobis`` of the tube, else the one that leaves it for the
fewest samples.
When the object itself lies outside the tube at the closing no bend stays inside: the plan's report
then says so (:func:`grasp_mahalanobis`; ``Report.collision_free`` is False and the executor does not
run it). :func:`grasp_object` names the object to close on: the one of the state nearest the hand at
the closing sample.
"""

from __future__ import annotations

import numpy as np

from ..trajectory import State

GRASP_REACH = 0.15   # m: an object farther than this from the planned closing point is not the one grasped
STILL_SPEED = 0.02   # m/s: the hand counts as staying in place below this speed after closing
BEND_TIMES = (1.5, 1.0, 0.5, 0.25)   # s the bend may take to rise before the closing and to fall after, gentlest first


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


def min_jerk(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk ``s(u)`` and ``ds/du`` for ``u`` clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * u * u * (1.0 - u) ** 2


def _weight(t: np.ndarray, c: int, h: int, e: int, t_a: float, fall: float) -> tuple[np.ndarray, np.ndarray]:
    """The bend's weight ``w (T,)`` and ``dw/dt (T,)`` 1/s (module docstring): rising from ``t_a`` to sample
    ``c``, held to ``h``, falling over ``fall`` s (none if the hand opens at ``h``, sample ``e``)."""
    rise, drise = min_jerk((t - t_a) / (t[c] - t_a))
    w = np.where(t < t[c], rise, 1.0)
    dw = np.where(t < t[c], drise / (t[c] - t_a), 0.0)
    if e > h:
        span = min(t[e] - t[h], fall)
        down, ddown = min_jerk((t - t[h]) / span)
        after = t >= t[h]
        w = np.where(after, 1.0 - down, w)
        dw = np.where(after, -ddown / span, dw)
    return w, dw


def _events(t: np.ndarray, v: np.ndarray, grip: np.ndarray, t_from: float) -> tuple[int, int, int] | None:
    """Samples ``(c, h, e)``: the closing, where the hand moves on, where it opens next (or the last)."""
    c = closing_sample(grip)
    if c is None or t[c] <= t_from:
        return None
    opens = np.flatnonzero((grip[c:] != 1))
    e = c + int(opens[0]) if len(opens) else len(t) - 1
    moving = np.flatnonzero(np.linalg.norm(v[c:e + 1], axis=1) > STILL_SPEED)
    return c, (c + int(moving[0]) if len(moving) else e), e


def bend_to_grasp(t: np.ndarray, p: np.ndarray, v: np.ndarray, grip: np.ndarray, target: np.ndarray,
                  mean: np.ndarray, cov: np.ndarray, t_from: float = 0.0,
                  max_mahalanobis: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities ``(T, 3)`` bent so the hand is at ``target (3,)`` m when ``grip (T,)`` closes.

    ``t (T,)`` s, ``p``, ``v (T, 3)`` m, m/s; ``mean (T, 3)`` m and ``cov (T, 3, 3)`` m² the tube at each
    sample, which the bend keeps within ``max_mahalanobis`` where it can (module docstring); the bend
    starts at ``t_from`` s at the earliest (after a join). Unchanged when the gripper never closes after
    ``t_from``."""
    events = _events(t, v, grip, t_from)
    if events is None:
        return p, v
    c, h, e = events
    d = np.asarray(target, float) - p[c]
    after = t >= t_from
    prec = np.linalg.inv(cov[after])
    off = (p - mean)[after]
    a = np.einsum("ti,tij,tj->t", off, prec, off)
    b = np.einsum("i,tij,tj->t", d, prec, off)
    dd = np.einsum("i,tij,j->t", d, prec, d)
    best = None
    for rise in BEND_TIMES:
        for fall in BEND_TIMES:
            w, dw = _weight(t, c, h, e, max(t_from, t[c] - rise), fall)
            m2 = a + 2 * w[after] * b + w[after] ** 2 * dd
            out = int(np.sum(m2 > max_mahalanobis ** 2))
            score = (out, float(np.max(m2)) if out else 0.0)   # samples outside first: a tie keeps the gentler
            if best is None or score < best[0]:
                best = (score, w, dw)
    _, w, dw = best
    return p + w[:, None] * d, v + dw[:, None] * d


def grasp_mahalanobis(t: np.ndarray, grip: np.ndarray, target: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                      t_from: float = 0.0) -> float:
    """The Mahalanobis distance of ``target (3,)`` m from the tube (``mean (T, 3)``, ``cov (T, 3, 3)``) at the
    closing of ``grip (T,)`` after ``t_from`` s; 0 without one. Above the tube's bound no bend stays inside."""
    c = closing_sample(grip)
    if c is None or t[c] <= t_from:
        return 0.0
    e = np.asarray(target, float) - mean[c]
    return float(np.sqrt(e @ np.linalg.solve(cov[c], e)))


def grasp_target(ex, state: State, reach: float = GRASP_REACH) -> np.ndarray | None:
    """The centre (3,) m in ``state`` of the object execution ``ex`` closes its gripper on
    (:func:`grasp_object` at its closing sample), for ``plan_execution(..., grasp_at=...)``; None if none."""
    c = closing_sample(ex.channels.get("gripper"))
    if c is None:
        return None
    name = grasp_object(state, ex.p[c], reach)
    return None if name is None else np.asarray(state.P[state.index(name)], float).copy()
