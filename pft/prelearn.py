"""Pre-learning (thesis Alg. 4.4): motion variables and one flow tube per environment, and the
open-set calibration of a task (:mod:`pft.open_set`) from leave-one-out runs of its demonstrations."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from . import channels, key_steps, open_set
from .sensor_noise import velocity_noise
from .entry import TaskEntry, _gravity_tuple, check_label
from .features import EPSILON, MotionVariables, check_demos, identify_motion_variables
from .geometry import qcontinuous
from .normalize import GRAVITY, Anchors, anchors, normalize_orientations, normalize_positions
from .trajectory import State, Trajectory
from .tube import FlowTube, backward_velocity, dtw_mean, layout, tube_from_aligned

DEFAULT_ENVIRONMENTS = 100
DEFAULT_SIMILAR = 10
DEFAULT_VELOCITY = True   # velocity channels tell apart shapes that share a path (README, LASA section)

Progress = Callable[[int, int], None]


def random_environments(demos: Sequence[Trajectory], n: int, rng: np.random.Generator | int | None = None
                        ) -> list[State]:
    """RANDOMENVIRONMENTSTATES: ``n`` states with every point drawn uniformly in the box its
    initial positions span over the demonstrations (orientations and channels of a random demo)."""
    rng = np.random.default_rng(rng)
    P0 = np.stack([d.P[0] for d in demos])            # (K, B, k)
    lo, hi = P0.min(axis=0), P0.max(axis=0)
    P = rng.uniform(lo, hi, size=(n,) + lo.shape)
    picks = rng.integers(len(demos), size=n)
    out = []
    for i in range(n):
        base = demos[int(picks[i])].initial_state()
        out.append(State(0.0, P[i], base.Q, base.names, base.C, base.D))
    return out


def _similar(keys: np.ndarray, key: np.ndarray, n_similar: int) -> tuple[int, ...]:
    """SIMILARINITCONDSEQS: indexes of the demos nearest in key (all ties at the cut included)."""
    if key.size == 0:
        return tuple(range(keys.shape[0]))
    dist = np.sqrt(np.sum((keys - key) ** 2, axis=1))
    cut = np.sort(dist)[min(n_similar, len(dist)) - 1]
    return tuple(int(i) for i in np.flatnonzero(dist <= cut))


@dataclass(frozen=True)
class _Prepared:
    demos: list[Trajectory]
    anchors: list[Anchors]   # each demonstration's anchors in its own environment
    keys: np.ndarray         # (K, key_dim)
    times: list[np.ndarray]
    discrete: dict[str, np.ndarray]   # the values of each D channel over all demonstrations


def _make_tube(prep: _Prepared, subset: Sequence[int], target: Anchors, features: MotionVariables,
               method: str, radius: int, velocity: bool, gravity: tuple[float, ...] | None) -> FlowTube:
    """One tube from demonstrations ``subset`` normalized to ``target``: pose, C and D channels
    aligned together (see :mod:`pft.channels` for why D is in the alignment)."""
    continuous = tuple(sorted(prep.demos[0].C))
    seqs, times, velocities = [], [], []
    for k in subset:
        d = prep.demos[k]
        source = prep.anchors[k]
        parts = [normalize_positions(d.P[:, 0], target, source, gravity)]
        if velocity:
            velocities.append(backward_velocity(parts[0], d.t))
            parts.append(velocities[-1])
        if features.has_orientation:
            q = normalize_orientations(qcontinuous(d.Q[:, 0], target.q_start), target, source)
            parts.append(qcontinuous(q, target.q_start))
        parts.extend(np.asarray(d.C[c], dtype=float)[:, None] for c in continuous)
        seqs.append(np.hstack(parts))
        times.append(prep.times[k])
    w = channels.weight(np.concatenate([s[:, :features.n_dims] for s in seqs]))
    seqs = [np.hstack([s, channels.encode(prep.demos[k].D, prep.discrete, w, len(s))]) for s, k in zip(seqs, subset)]
    length = int(np.median([len(s) for s in seqs]))
    q0 = layout(features.n_dims, velocity, True)[1] if features.has_orientation else None
    d = layout(features.n_dims, velocity, features.has_orientation, len(continuous))[0]
    scale = channels.alignment_scale(seqs, features.n_dims, slice(d - len(continuous), d))
    _, aligned, aligned_t = dtw_mean(seqs, times, length=length, method=method, radius=radius, quaternion=q0,
                                     scale=scale)
    return tube_from_aligned(aligned, aligned_t, n_dims=features.n_dims, has_orientation=features.has_orientation,
                             has_velocity=velocity, continuous=continuous, discrete_values=prep.discrete,
                             discrete_weight=w, velocity_noise=velocity_noise(velocities))


def _calibrate(label: str, prep: _Prepared, features: MotionVariables, n_similar: int, method: str, radius: int,
               velocity: bool, gravity: tuple[float, ...] | None,
               progress: Callable[[int], None]) -> open_set.Calibration | None:
    """The open-set test from leave-one-out runs: demo k through the tube of its own environment built
    from the other demos (None with fewer than ``open_set.MIN_DEMOS``)."""
    K = len(prep.demos)
    if K < open_set.MIN_DEMOS:
        return None
    runs = []
    for k in range(K):
        others = np.array([i for i in range(K) if i != k])
        subset = tuple(int(others[j]) for j in _similar(prep.keys[others], prep.keys[k], n_similar))
        tube = _make_tube(prep, subset, prep.anchors[k], features, method, radius, velocity, gravity)
        runs.append(open_set.loo_run(label, tube, prep.demos[k]))
        progress(k + 1)
    return open_set.fit(*zip(*runs))


def prelearn(label: str, demos: Sequence[Trajectory], envs: Sequence[State], *, eps: float = EPSILON,
             n_similar: int = DEFAULT_SIMILAR, method: str = "exact", radius: int = 1,
             velocity: bool = False, gravity: Any = GRAVITY, calibrate: bool = True,
             progress: Progress | None = None) -> TaskEntry:
    """PRELEARNPFTS (Alg. 4.4): motion variables and one tube per environment of ``envs``; with
    ``calibrate`` the open-set test (:mod:`pft.open_set`). ``progress(done, total)`` counts the
    environments, then the leave-one-out folds."""
    label = check_label(label)
    gravity = _gravity_tuple(gravity)
    demos = check_demos(demos)
    if n_similar < 1:
        raise ValueError(f"n_similar: expected at least 1, got {n_similar}")
    if not envs:
        raise ValueError("envs: at least one environment state is needed")
    features = identify_motion_variables(demos, eps=eps, gravity=gravity)
    own = [anchors(features, d.initial_state()) for d in demos]
    prep = _Prepared(demos, own, np.stack([a.key() for a in own]), [np.asarray(d.t - d.t[0]) for d in demos],
                     channels.seen_values([d.D for d in demos], sorted(demos[0].D)))
    tubes: list[FlowTube] = []
    built_for: list[Anchors] = []
    by_subset: dict[tuple[int, ...], int] = {}
    env_keys, env_tube = [], []
    total = len(envs) + (len(demos) if calibrate and len(demos) >= open_set.MIN_DEMOS else 0)
    for i, env in enumerate(envs):
        target = anchors(features, env)
        subset = _similar(prep.keys, target.key(), n_similar)
        if subset not in by_subset:
            by_subset[subset] = len(tubes)
            tubes.append(_make_tube(prep, subset, target, features, method, radius, velocity, gravity))
            built_for.append(target)
        env_keys.append(target.key())
        env_tube.append(by_subset[subset])
        if progress is not None:
            progress(i + 1, total)
    calibration = None
    if calibrate:
        fold_done = (lambda k: progress(len(envs) + k, total)) if progress is not None else (lambda k: None)
        calibration = _calibrate(label, prep, features, n_similar, method, radius, velocity, gravity, fold_done)
    env_P = np.stack([np.asarray(e.P, dtype=float) for e in envs])
    keys = key_steps.key_steps(demos, features)
    return TaskEntry(label, features, tuple(tubes), np.stack(env_keys).reshape(len(envs), -1),
                     np.asarray(env_tube, dtype=np.int64), env_P, len(demos),
                     extra={key_steps.EXTRA_KEY: [k.to_dict() for k in keys]} if keys else {},
                     tube_anchors=tuple(built_for),
                     gravity=gravity, calibration=calibration)


# -- the library --------------------------------------------------------------

