"""An oracle of early recognition in the 2-D world: how much of a motion's prefix is ambiguous at all.

For every test motion the oracle draws :data:`ORACLE_DEMOS` fresh demonstrations of *every* motion in
the test's own environment (the generator's true distribution there, which no recognizer is given).
After each sample it labels the test's prefix with the motion whose :data:`K_NEAREST` nearest
demonstration prefixes are nearest on average (open-end DTW on the effector position: the prefix
against the best-matching beginning of each demonstration, cost per test sample). What it gets wrong
is the time during which a prefix looks as much like another motion's beginning as like its own
(the motions leave the box after a dwell and a slow start). Its % of execution time correct estimates
what a recognizer of these motions can reach: an estimate, not a proof (a better classifier of the
same prefixes could beat k-NN by a little; one learned from fewer demonstrations, in other
environments, does not).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from pft import _dtw_kernels

ORACLE_DEMOS = 30   # fresh demonstrations per motion and test environment
K_NEAREST = 5       # demonstrations whose mean prefix cost scores a motion


def _environment(traj):
    """The world2d environment of ``traj``'s first sample (object positions with their sensor noise)."""
    from pft.datasets.world2d import NAMES, Environment
    P = traj.P[0]
    return Environment(box=P[NAMES.index("box")], bin=P[NAMES.index("bin")], ball=P[NAMES.index("ball")])


def prefix_costs(x: np.ndarray, y: np.ndarray, quaternion: int = -1) -> np.ndarray:
    """Open-end DTW of every prefix of ``x (m, d)`` against ``y (n, d)``: ``(m,)`` the least cumulative
    cost over ``y``'s prefixes, divided by the prefix's length (feature units per sample); channels
    ``quaternion:quaternion + 4`` sign-invariant (the kernel's), none if ``quaternion < 0``."""
    m, n = len(x), len(y)
    acc = np.empty((m, n))
    _dtw_kernels.dtw_accumulate(np.ascontiguousarray(x, float), np.ascontiguousarray(y, float),
                            np.zeros(m, dtype=np.int64), np.full(m, n, dtype=np.int64), quaternion, acc)
    return acc.min(axis=1) / np.arange(1, m + 1)


def prefix_scores(x: np.ndarray, references: dict[str, list[np.ndarray]], quaternion: int = -1) -> np.ndarray:
    """``(n_motions, m)``: after every sample of ``x (m, d)``, the mean cost of the :data:`K_NEAREST`
    nearest prefixes (:func:`prefix_costs`) of each motion's feature sequences ``(n_k, d)``, in the
    order of ``references`` (motion → sequences)."""
    return np.stack([np.sort([prefix_costs(x, r, quaternion) for r in rs], axis=0)[:K_NEAREST].mean(axis=0)
                     for rs in references.values()])


def nearest_labels(x: np.ndarray, references: dict[str, list[np.ndarray]], quaternion: int = -1) -> list[str]:
    """The label after every sample of ``x (m, d)``: the motion of ``references`` whose
    :func:`prefix_scores` is least."""
    motions = list(references)
    return [motions[i] for i in np.argmin(prefix_scores(x, references, quaternion), axis=0)]


def oracle_labels(test, references: dict[str, list]) -> list[str]:
    """The oracle's label after every sample of ``test``: :func:`nearest_labels` on the effector position
    (``references``: motion → trajectories)."""
    return nearest_labels(test.P[:, 0], {m: [r.P[:, 0] for r in rs] for m, rs in references.items()})


def references(motions: list[str], environment: str, rng: np.random.Generator) -> Callable[[object], dict]:
    """test trajectory → :data:`ORACLE_DEMOS` fresh demonstrations of each of ``motions`` in its
    environment (``environment`` ``"static"``: the one static layout, drawn once)."""
    from pft.datasets.world2d import demonstrate, static_environment

    def draw(env) -> dict[str, list]:
        return {m: [demonstrate(m, env, rng=rng) for _ in range(ORACLE_DEMOS)] for m in motions}
    if environment == "static":
        fixed = draw(static_environment())
        return lambda test: fixed
    return lambda test: draw(_environment(test))
