"""Running a task with other objects and with the other arm (thesis sec. 7.1.4).

Binding: the task learned with object ``a`` runs on object ``b`` of the scene when its tube is
generalized (:meth:`pft.TaskEntry.tube_for`) for the scene with ``a``'s pose (and size) replaced by
``b``'s: the motion variables that were relative to ``a`` now follow ``b``.

Mirroring: the other arm of a two-armed robot works in the workspace mirrored about the x–z plane of
the torso frame (y = 0). A point maps as (x, y, z) → (x, −y, z) and a rotation ``R`` as ``M R M`` with
``M = diag(1, −1, 1)``, which is the quaternion [w, x, y, z] → [w, −x, y, −z]. The thesis' "invert
the sign of y and of q_w, q_y" gives [−w, x, −y, z], the negative of it: the same rotation (q and −q
are one). The mirrored task's tube for a scene is the mirror of the learned task's tube for the
mirrored scene, so the learned arm's motion variables hold on the other side.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

import numpy as np

from ..entry import TaskEntry
from ..features import heading_rotation
from ..trajectory import State
from ..tube import FlowTube, layout, transform

POINT_MIRROR = np.array([1.0, -1.0, 1.0])
QUATERNION_MIRROR = np.array([1.0, -1.0, 1.0, -1.0])
GOAL_FLOOR = 1e-3   # m added in quadrature to an end variable's spread: the tracker's own millimetre


def bind(state: State, bindings: Mapping[str, str]) -> State:
    """``state`` with each learned object ``a`` of ``bindings {a: b}`` at object ``b``'s pose and size.

    Raises KeyError naming the unknown point, ValueError if the effector is bound."""
    P, Q = np.array(state.P), np.array(state.Q)
    sizes = dict(state.sizes)
    for learned, other in bindings.items():
        i, j = state.index(learned), state.index(other)
        if i == 0 or j == 0:
            raise ValueError(f"bindings: the effector cannot be bound ({learned!r} -> {other!r})")
        P[i], Q[i] = state.P[j], state.Q[j]
        if other in state.sizes:
            sizes[learned] = state.sizes[other]
        else:
            sizes.pop(learned, None)
    for arr in (P, Q):
        arr.setflags(write=False)
    return State(state.t, P, Q, state.names, state.C, state.D, MappingProxyType(sizes))


def mirror_quaternion(q: np.ndarray) -> np.ndarray:
    """The mirrored rotation of quaternions ``q (..., 4)`` [w, x, y, z]: [w, −x, y, −z]."""
    return np.asarray(q, dtype=float) * QUATERNION_MIRROR


def mirror_state(state: State) -> State:
    """``state`` mirrored about the x–z plane (3-D states)."""
    if state.n_dims != 3:
        raise ValueError(f"state: expected a 3-D state to mirror, got n_dims={state.n_dims}")
    P, Q = state.P * POINT_MIRROR, mirror_quaternion(state.Q)
    for arr in (P, Q):
        arr.setflags(write=False)
    return State(state.t, P, Q, state.names, state.C, state.D, state.sizes)


def mirror_tube(tube: FlowTube) -> FlowTube:
    """``tube`` mirrored about the x–z plane: positions, velocities and quaternions map linearly
    (``diag`` of :data:`POINT_MIRROR` / :data:`QUATERNION_MIRROR`), covariances as ``A Σ Aᵀ``."""
    if tube.n_dims != 3:
        raise ValueError(f"tube: expected a 3-D tube to mirror, got n_dims={tube.n_dims}")
    d, _ = layout(3, tube.has_velocity, tube.has_orientation)
    diag = np.concatenate([POINT_MIRROR] * (2 if tube.has_velocity else 1)
                          + ([QUATERNION_MIRROR] if tube.has_orientation else []))
    return transform(tube, np.diag(diag)[None], np.zeros((1, d)))


def tube_for(entry: TaskEntry, state: State, *, bindings: Mapping[str, str] | None = None,
             mirror: bool = False) -> FlowTube:
    """The tube of activity ``entry`` for the scene ``state``, normalized piecewise at its key steps
    (:mod:`pft.key_steps`: a grasp in mid-motion on its object), with objects rebound (:func:`bind`) and
    for the other arm (``mirror``)."""
    scene = bind(state, bindings) if bindings else state
    if not mirror:
        return entry.tube_for(scene, piecewise=True)
    return mirror_tube(entry.tube_for(mirror_state(scene), piecewise=True))


def end_target(entry: TaskEntry, state: State, *, bindings: Mapping[str, str] | None = None,
               mirror: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
    """Where activity ``entry`` ends in the scene ``state`` by its motion variables, and how precisely:
    ``(position (3,) m, covariance (3, 3) m²)`` of the effector-position end variable that fixes the end,
    in the priority of the tube's anchors (:func:`pft.normalize.anchors`: relEffEnd to an object that
    stays put, else absEnd); None when no end variable fixes it (e.g. relInit). ``bindings`` and
    ``mirror`` as in :func:`tube_for`; for :func:`pft.execute.plan_execution`'s ``goal``."""
    scene = bind(state, bindings) if bindings else state
    scene = mirror_state(scene) if mirror else scene
    f = entry.features
    if (v := f.best("P", "relEffEnd", f.static_points)) is not None:
        R = np.eye(3) if f.heading_ref is None or f.heading_axis is None else \
            heading_rotation(f.heading_ref, scene.Q[0], f.heading_axis)
        p, cov = scene.P[scene.index(v.name)] - R @ v.mean, R @ v.cov @ R.T
    elif (v := f.best("P", "absEnd")) is not None:
        p, cov = v.mean.copy(), v.cov.copy()
    else:
        return None
    if mirror:
        M = np.diag(POINT_MIRROR)
        p, cov = M @ p, M @ cov @ M
    return np.asarray(p, float), np.asarray(cov, float) + np.eye(3) * GOAL_FLOOR ** 2
