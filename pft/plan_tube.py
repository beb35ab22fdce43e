"""Plan flow tubes and plan-level motion variables (thesis Alg. 6.7, GENERATEPLANPFT).

A plan's tube is generated on demand in any environment: the tubes of its
activities are concatenated, each generated in the environment state
predicted at the end of the previous one (ENVSTATEATEND). At the end of an
activity the effector is at its tube's mean end pose, and an object the
activity carries (:func:`carried_points`) has moved with it; everything
else stays where it was.

Time statistics of the concatenation: step ``n`` of activity ``i`` is
``time_mean + Σ_{j<i} duration_j`` seconds after the plan starts, and the
variances add (``time_std² + Σ_{j<i} time_std_j(end)²``), as for a sum of
independent durations.
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .channels import concatenate as concatenate_discrete
from .features import MotionVariable, MotionVariables, heading_rotation
from .geometry import qinv, qmul
from .trajectory import State
from .tube import FlowTube

if TYPE_CHECKING:  # the library imports this module: only type names are needed here
    from .library import TaskEntry, TaskLibrary

START_MODES = ("absStart", "relEffStart")
END_MODES = ("absEnd", "relEffEnd")


def carried_points(features: MotionVariables) -> list[str]:
    """Points an activity carries: they move, and their offset to the effector is the same relevant
    ``relEffStart`` and ``relEffEnd`` position variable (within its threshold)."""
    out = []
    for name in features.point_names[1:]:
        if name in features.static_points:
            continue
        start = features.get("P", "relEffStart", name)
        end = features.get("P", "relEffEnd", name)
        if (start is not None and end is not None and start.relevant and end.relevant
                and np.linalg.norm(start.mean - end.mean) < end.threshold):
            out.append(name)
    return out


def state_at_end(tube: FlowTube, state: State, features: MotionVariables) -> State:
    """ENVSTATEATEND: the world after an activity with motion variables ``features`` and tube ``tube``
    (generated in ``state``) has been performed."""
    P = np.array(state.P, dtype=float)
    Q = np.array(state.Q, dtype=float)
    P[0] = tube.positions[-1]
    turn = None
    if tube.has_orientation:
        q_end = tube.orientations[-1]
        turn = qmul(q_end, qinv(Q[0]))
        Q[0] = q_end
    for name in carried_points(features):
        b = state.names.index(name)
        P[b] = P[0] + features.offset(features.get("P", "relEffEnd", name), state.Q[0])   # P^b − P^eff at the end
        if turn is not None:
            Q[b] = qmul(turn, Q[b])
    C, D = dict(state.C), dict(state.D)
    for channels, kind in ((C, "C"), (D, "D")):
        for ch in list(channels):
            if (v := features.get(kind, "absEnd", ch)) is not None and v.relevant:
                channels[ch] = float(v.mean[0])
            elif (v := features.get(kind, "relInit", ch)) is not None and v.relevant:
                channels[ch] = channels[ch] + float(v.mean[0])
            if kind == "D":
                channels[ch] = int(round(channels[ch]))
    return State(state.t, P, Q, state.names, MappingProxyType(C), MappingProxyType(D))


def concatenate(tubes: Sequence[FlowTube]) -> FlowTube:
    """One tube following ``tubes`` one after the other (time offsets and variances accumulate)."""
    if not tubes:
        raise ValueError("tubes: at least one tube is needed")
    layouts = {(t.n_dims, t.has_orientation, t.continuous, tuple(c.name for c in t.discrete)) for t in tubes}
    if len(layouts) != 1:
        raise ValueError(f"tubes: all tubes must share one channel layout, got {sorted(layouts)}")
    offsets = np.concatenate([[0.0], np.cumsum([t.time_mean[-1] for t in tubes])[:-1]])
    end_var = np.concatenate([[0.0], np.cumsum([t.time_std[-1] ** 2 for t in tubes])[:-1]])
    mean = np.vstack([t.mean for t in tubes])
    cov = np.concatenate([t.cov for t in tubes])
    t_mean = np.concatenate([t.time_mean + o for t, o in zip(tubes, offsets)])
    t_std = np.concatenate([np.sqrt(t.time_std ** 2 + v) for t, v in zip(tubes, end_var)])
    first = tubes[0]
    return FlowTube.from_moments(mean, cov, t_mean, t_std, n_dims=first.n_dims,
                                 has_orientation=first.has_orientation, has_velocity=first.has_velocity,
                                 continuous=first.continuous, discrete=concatenate_discrete([t.discrete for t in tubes]),
                                 n_demos=min(t.n_demos for t in tubes), regularized=True)


def plan_tube(library: "TaskLibrary", entry: "TaskEntry", state: State) -> FlowTube:
    """GENERATEPLANPFT lines 1–6: the tube of plan ``entry`` in environment ``state``.

    Raises
    ------
    ValueError
        If the plan has no subtasks, names a missing task, or (through nested
        plans) contains itself.
    """
    return concatenate([tube for _, tube in activity_tubes(library, entry, state)])


def activity_tubes(library: "TaskLibrary", entry: "TaskEntry", state: State) -> list[tuple[str, FlowTube]]:
    """The activities of plan ``entry`` (nested plans flattened) with their tubes, each generated in
    the environment predicted at the end of the previous one; errors as :func:`plan_tube`."""
    out: list[tuple[str, FlowTube]] = []
    _activity_tubes(library, entry, state, (), out)
    return out


def _activity_tubes(library: "TaskLibrary", entry: "TaskEntry", state: State, seen: tuple[str, ...],
                    out: list[tuple[str, FlowTube]]) -> State:
    """Appends ``entry``'s (label, tube) pairs to ``out``; returns the state at its end."""
    if not entry.subtasks:
        raise ValueError(f"plan {entry.label!r}: no subtasks")
    if entry.label in seen:
        raise ValueError(f"plan {entry.label!r} contains itself (through {' -> '.join(seen)})")
    here = state
    for label in entry.subtasks:
        if label not in library:
            raise ValueError(f"plan {entry.label!r}: subtask {label!r} is not in the library")
        sub = library[label]
        if sub.is_plan:
            here = _activity_tubes(library, sub, here, seen + (entry.label,), out)
            continue
        tube = sub.tube_for(here)
        out.append((label, tube))
        here = state_at_end(tube, here, sub.features)
    return here


def _in_frame_of(v: MotionVariable, source: MotionVariables, target: MotionVariables) -> MotionVariable:
    """P relEff ``v`` of ``source`` re-expressed in ``target``'s start heading frame: turned between
    their reference headings when both have one; not relevant when only ``source`` has one (an
    offset in a heading frame says nothing in world axes); else ``v`` as it is."""
    if v.kind != "P" or not v.mode.startswith("relEff") or source.heading_ref is None:
        return v
    if target.heading_ref is None:
        return dataclasses.replace(v, relevant=False)
    R = heading_rotation(source.heading_ref, target.heading_ref, source.heading_axis)
    return dataclasses.replace(v, mean=R @ v.mean, cov=R @ v.cov @ R.T)


def plan_features(first: MotionVariables, last: MotionVariables, subtasks: Sequence[MotionVariables]
                  ) -> MotionVariables:
    """Plan-level motion variables (Alg. 6.7 lines 10–14): the start modes of the first activity and
    the end modes of the last; points are static when static in every activity."""
    variables: list[MotionVariable] = [v for v in first.variables if v.mode in START_MODES]
    variables += [_in_frame_of(v, last, first) for v in last.variables if v.mode in END_MODES]
    static = tuple(n for n in first.static_points if all(n in f.static_points for f in subtasks))
    return MotionVariables(tuple(variables), first.eps, first.point_names, static, first.n_dims,
                           first.has_orientation, first.heading_ref, first.heading_axis)
