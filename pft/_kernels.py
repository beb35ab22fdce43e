"""Compiled kernel of the recognizer's update (numba), equal to the numpy path of
:mod:`pft.recognize` up to rounding; a test asserts they agree.

One call advances every tube of a recognizer by one observation: local
distance and log density at every tube step, the DTW column with its path
statistics, and the matched step n*. It fuses what the numpy path does in
~40 array operations into one pass over the cells, which is what makes one
update of 10 tasks × 200 steps × 7-D cost tens of microseconds.

``AVAILABLE`` is False where numba cannot be imported; the recognizer then
uses the numpy path.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit
    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f
        return wrap


@njit(cache=True, nogil=True)
def advance(x, mean, whiten, log_norm, lengths, k, orientation, D_old, S_old, L_old, first,
            elapsed, time_a, time_b, log_t_std, D, S, L, n_star, S_star, L_star):  # pragma: no cover
    """Advance all tubes by one observation ``x (d,)``, writing D/S/L (T, n_max) and n*, S, L at n*.

    Predecessor order on ties: diagonal, then (n, j−1), then (n−1, j), as in
    :func:`pft.dtw.backtrack`.
    """
    T = mean.shape[0]
    d = mean.shape[2]
    delta = np.empty(d)
    for t in range(T):
        N = lengths[t]
        best = np.inf
        arg = 0
        for n in range(N):
            sign = 1.0
            if orientation:
                dot = 0.0
                for i in range(k, d):
                    dot += x[i] * mean[t, n, i]
                if dot < 0.0:
                    sign = -1.0
            sq = 0.0
            for i in range(d):
                v = x[i] * (sign if i >= k else 1.0) - mean[t, n, i]
                delta[i] = v
                sq += v * v
            maha = 0.0
            for i in range(d):
                z = 0.0
                for j in range(d):
                    z += whiten[t, n, i, j] * delta[j]
                maha += z * z
            c = math.sqrt(sq)
            g = log_norm[t, n] - 0.5 * maha
            if first:
                if n == 0:
                    D[t, n] = c
                    S[t, n] = g
                    L[t, n] = 1.0
                else:
                    D[t, n] = D[t, n - 1] + c
                    S[t, n] = S[t, n - 1] + g
                    L[t, n] = L[t, n - 1] + 1.0
            else:
                # diagonal, then same tube step at the previous observation
                if n > 0 and D_old[t, n - 1] <= D_old[t, n]:
                    a, sa, la = D_old[t, n - 1], S_old[t, n - 1], L_old[t, n - 1]
                else:
                    a, sa, la = D_old[t, n], S_old[t, n], L_old[t, n]
                if n > 0 and D[t, n - 1] < a:
                    a, sa, la = D[t, n - 1], S[t, n - 1], L[t, n - 1]
                D[t, n] = a + c
                S[t, n] = sa + g
                L[t, n] = la + 1.0
            w = elapsed * time_a[t, n] - time_b[t, n]
            score = math.log(c + 1e-300) + w * w + log_t_std[t, n]
            if score < best:
                best = score
                arg = n
        n_star[t] = arg
        S_star[t] = S[t, arg]
        L_star[t] = L[t, arg]


@njit(cache=True, nogil=True)
def dtw_accumulate(x, y, lo, hi, acc):  # pragma: no cover
    """Cumulative DTW cost of ``x (m, d)`` against ``y (n, d)`` within bands ``[lo[i], hi[i])``.

    Writes ``acc (m, n)`` (inf outside the bands); the recurrence of :mod:`pft.dtw`.
    """
    m, d = x.shape
    n = y.shape[0]
    for i in range(m):
        for j in range(n):
            acc[i, j] = np.inf
    for i in range(m):
        for j in range(lo[i], hi[i]):
            s = 0.0
            for k in range(d):
                v = x[i, k] - y[j, k]
                s += v * v
            c = math.sqrt(s)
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
    """The optimal path through ``acc``; ties prefer the diagonal, then (i, j−1), as in :mod:`pft.dtw`."""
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
