"""Keyframes (thesis Definition 9): segmentation points of a plan trial as the discrete channel ``D["key"]``.

A keyframed trial of ``n_steps`` samples has ``D["key"][t] == 1`` at the
``M − 1`` interior boundaries ``0 < k_1 < … < k_{M−1} < n_steps − 1`` of its
``M`` activities and 0 elsewhere. Keyframe ``k_i`` is the sample where
activity ``i`` ends and activity ``i + 1`` starts, so segment ``i``
(0-based) is the samples ``k_i .. k_{i+1}`` inclusive (``k_0 = 0``,
``k_M = n_steps − 1``) and adjacent segments share their boundary sample.
For per-step labels (the error rate of sec. 7.2) sample ``t`` belongs to
segment ``i`` when ``k_i <= t < k_{i+1}`` (the last sample to the last
segment).

A trial with no ``key`` channel, or one that is all zeros, has no keyframes.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..trajectory import Trajectory

KEY = "key"


def check_keyframes(keyframes: Sequence[int] | np.ndarray, n_steps: int, name: str = "keyframes") -> np.ndarray:
    """``keyframes`` as a strictly increasing int array of interior sample indexes.

    >>> check_keyframes([30, 80], 120).tolist()
    [30, 80]

    Raises
    ------
    ValueError
        If an index is not an integer, not strictly increasing, or not in
        ``1 .. n_steps − 2``.
    """
    arr = np.asarray(keyframes)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of sample indexes, got shape {arr.shape}")
    if arr.size and not np.all(np.asarray(arr, dtype=float) == np.round(np.asarray(arr, dtype=float))):
        raise ValueError(f"{name}: keyframes must be integer sample indexes, got {arr.tolist()}")
    arr = arr.astype(np.int64)
    if arr.size and (arr[0] < 1 or arr[-1] > n_steps - 2):
        raise ValueError(f"{name}: keyframes must lie in 1..{n_steps - 2} (interior samples of a "
                         f"{n_steps}-sample trial), got {arr.tolist()}")
    if np.any(np.diff(arr) <= 0):
        raise ValueError(f"{name}: keyframes must be strictly increasing, got {arr.tolist()}")
    return arr


def has_keyframes(traj: Trajectory) -> bool:
    """Whether ``traj`` carries at least one keyframe in ``D["key"]``."""
    return KEY in traj.D and bool(np.any(traj.D[KEY] == 1))


def keyframes_of(traj: Trajectory) -> np.ndarray:
    """The keyframes of ``traj`` (int array, possibly empty), validated as interior indexes."""
    if KEY not in traj.D:
        return np.zeros(0, dtype=np.int64)
    return check_keyframes(np.flatnonzero(traj.D[KEY] == 1), traj.n_steps, f"D[{KEY!r}]")


def add_keyframes(traj: Trajectory, keyframes: Sequence[int] | np.ndarray) -> Trajectory:
    """ADDKEYFRAMESTOTRIAL: a copy of ``traj`` whose ``D["key"]`` marks exactly ``keyframes``."""
    k = check_keyframes(keyframes, traj.n_steps)
    key = np.zeros(traj.n_steps, dtype=np.int64)
    key[k] = 1
    return traj.with_channels(D={KEY: key})


def strip_keyframes(traj: Trajectory) -> Trajectory:
    """``traj`` without its ``key`` channel (so segments of keyframed and other trials are compatible)."""
    if KEY not in traj.D:
        return traj
    D = {name: v for name, v in traj.D.items() if name != KEY}
    return Trajectory.from_arrays(traj.t, traj.P, traj.Q if traj.has_orientation else None, traj.names,
                                  dict(traj.C), D)


def bounds(keyframes: np.ndarray, n_steps: int) -> np.ndarray:
    """Segment boundaries ``[0, k_1, …, k_{M−1}, n_steps − 1]`` (int array of length M + 1)."""
    return np.concatenate([[0], np.asarray(keyframes, dtype=np.int64), [n_steps - 1]])


def split(traj: Trajectory, keyframes: Sequence[int] | np.ndarray | None = None) -> list[Trajectory]:
    """The activity segments of a keyframed trial, without the ``key`` channel.

    Parameters
    ----------
    traj : Trajectory
    keyframes : sequence of int, optional
        Defaults to the trial's own ``D["key"]``.

    Returns
    -------
    list of Trajectory, ``len(keyframes) + 1`` segments; segment ``i`` is
    samples ``k_i .. k_{i+1}`` inclusive (times are kept, not re-zeroed).
    """
    k = keyframes_of(traj) if keyframes is None else check_keyframes(keyframes, traj.n_steps)
    plain = strip_keyframes(traj)
    b = bounds(k, traj.n_steps)
    return [plain.slice(int(b[i]), int(b[i + 1]) + 1) for i in range(len(b) - 1)]


def step_labels(keyframes: Sequence[int] | np.ndarray, n_steps: int) -> np.ndarray:
    """The segment index of every sample, shape (n_steps,).

    >>> step_labels([2, 4], 6).tolist()
    [0, 0, 1, 1, 2, 2]
    """
    k = np.asarray(keyframes, dtype=np.int64)
    return np.searchsorted(k, np.arange(n_steps), side="right")


def segmentation_error(keyframes: Sequence[int] | np.ndarray, truth: Sequence[int] | np.ndarray,
                       n_steps: int) -> float:
    """Fraction of samples whose segment label differs between ``keyframes`` and ``truth`` (sec. 7.2).

    >>> segmentation_error([3], [2], 10)
    0.1
    """
    return float(np.mean(step_labels(keyframes, n_steps) != step_labels(truth, n_steps)))


def proportional_keyframes(n_steps: int, keyed: Sequence[tuple[Sequence[int], int]]) -> np.ndarray:
    """INITIALIZEPROPORTIONATELYINTIME (Alg. 6.1 line 9): keyframes at the keyframe trials' mean time fractions.

    ``K_i = n_steps · mean_y(k_{y,i} / N_y)``, rounded, then forced strictly
    increasing inside ``1 .. n_steps − 2``.

    Parameters
    ----------
    n_steps : int, samples of the trial to segment
    keyed : sequence of (keyframes, n_steps) of the keyframe trials

    >>> proportional_keyframes(120, [([5, 20], 40), ([30, 60], 80), ([25, 75], 100)]).tolist()
    [30, 80]
    """
    if not keyed:
        raise ValueError("keyed: at least one keyframe trial is needed")
    fractions = np.array([np.asarray(k, dtype=float) / float(n) for k, n in keyed])
    raw = np.rint(n_steps * fractions.mean(axis=0)).astype(np.int64)
    return _spread_inside(raw, n_steps)


def _spread_inside(k: np.ndarray, n_steps: int) -> np.ndarray:
    """Clamp keyframes into ``1 .. n_steps − 2`` and push them apart to be strictly increasing."""
    m = len(k)
    if m > n_steps - 2:
        raise ValueError(f"n_steps: a {n_steps}-sample trial cannot hold {m} keyframes")
    lo = np.arange(1, m + 1)
    hi = np.arange(n_steps - 1 - m, n_steps - 1)
    out = np.clip(k, lo, hi)
    out = np.maximum.accumulate(out - np.arange(m)) + np.arange(m)   # strictly increasing from the left
    return np.minimum(out, hi)
