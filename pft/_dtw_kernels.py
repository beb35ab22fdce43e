"""The offline DTW's compiled recurrence and backtrack (numba), for :mod:`pft.dtw`: the banded cumulative
cost of two sequences, with sign-invariant quaternion channels, and the warping path through it."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def dtw_accumulate(x, y, lo, hi, quaternion, acc):  # pragma: no cover
    """Cumulative DTW cost of ``x (m, d)`` against ``y (n, d)`` within bands ``[lo[i], hi[i])``.

    Writes ``acc (m, n)`` (inf outside the bands); the recurrence and local cost of :mod:`pft.dtw`,
    channels ``quaternion:quaternion + 4`` sign-invariant unless ``quaternion < 0``.
    """
    m, d = x.shape
    n = y.shape[0]
    q0 = quaternion if quaternion >= 0 else d
    q1 = quaternion + 4 if quaternion >= 0 else d
    for i in range(m):
        for j in range(n):
            acc[i, j] = np.inf
    for i in range(m):
        for j in range(lo[i], hi[i]):
            s = 0.0
            for k in range(q0):
                v = x[i, k] - y[j, k]
                s += v * v
            for k in range(q1, d):
                v = x[i, k] - y[j, k]
                s += v * v
            same, opposite = 0.0, 0.0
            for k in range(q0, q1):
                v, w = x[i, k] - y[j, k], x[i, k] + y[j, k]
                same += v * v
                opposite += w * w
            c = math.sqrt(s + min(same, opposite))
            if i == 0 and j == 0:
                acc[i, j] = c
                continue
            best = np.inf
            if i > 0 and j > 0:
                best = acc[i - 1, j - 1]
            if i > 0 and acc[i - 1, j] < best:
                best = acc[i - 1, j]
            if j > 0 and acc[i, j - 1] < best:
                best = acc[i, j - 1]
            acc[i, j] = c + best


@njit(cache=True, nogil=True)
def dtw_backtrack(acc):  # pragma: no cover
    """The optimal path through ``acc``; ties prefer the diagonal, then (i, j−1) (:func:`pft.dtw.backtrack`)."""
    m, n = acc.shape
    path = np.empty((m + n, 2), dtype=np.int64)
    i, j = m - 1, n - 1
    p = 0
    path[p, 0], path[p, 1] = i, j
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            dg, left, up = acc[i - 1, j - 1], acc[i, j - 1], acc[i - 1, j]
            if dg <= left and dg <= up:
                i -= 1
                j -= 1
            elif left <= up:
                j -= 1
            else:
                i -= 1
        p += 1
        path[p, 0], path[p, 1] = i, j
    return path[: p + 1][::-1].copy()
