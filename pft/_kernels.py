"""Compiled kernel of the recognizer's update (numba), equal to the numpy path of
:mod:`pft.recognize` up to rounding; a test asserts they agree.

One call advances every tube of a recognizer by one observation: local
distance and log density at every tube step, the DTW column with its path
statistics, and the matched step n*. It fuses what the numpy path does in
~40 array operations into one pass over the cells, which is what makes one
update of 10 tasks × 200 steps × 7-D cost tens of microseconds.

``AVAILABLE`` is False where numba cannot be imported; the recognizer then
uses the numpy path. ``cache=True`` lets numba keep the compiled machine code
in ``__pycache__`` beside this file, so a new process loads it in
milliseconds instead of compiling for about a second (the one file numba
writes; it holds no data).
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
def advance(x, mean, inv_packed, log_norm, lengths, k, orientation, D_old, S_old, L_old, first,
            elapsed, time_a, time_b, log_t_std, log_count, D, S, L, n_star, ll, scratch):  # pragma: no cover
    """Advance all tubes by one observation ``x (d,)``: writes D/S/L (T, n_max), n* (T,) and
    ``ll (T,) = S/L + log_count + log((n* + 1)/N)`` at n*; returns the index of the largest ll.

    Channel-major layout so the loops over tube steps are contiguous (and vectorize):
    ``mean (T, d, n_max)``, ``inv_packed (T, d(d+1)/2, n_max)`` the upper triangle of each
    inverse covariance row by row with off-diagonal entries doubled; ``scratch (d + 5, n_max)``.
    n* minimizes ``log c + r`` with ``r`` the time term; ``log c_min + r`` bounds it from
    below, so the log is taken only where that bound can still beat the best so far.
    """
    T = mean.shape[0]
    d = mean.shape[1]
    delta = scratch[:d]
    sq, maha, cost, r, sgn = scratch[d], scratch[d + 1], scratch[d + 2], scratch[d + 3], scratch[d + 4]
    for t in range(T):
        N = lengths[t]
        for n in range(N):
            sgn[n] = 1.0
        if orientation:
            for n in range(N):
                dot = 0.0
                for i in range(k, d):
                    dot += x[i] * mean[t, i, n]
                if dot < 0.0:
                    sgn[n] = -1.0
        for n in range(N):
            sq[n] = 0.0
            maha[n] = 0.0
        for i in range(d):
            xi = x[i]
            if i >= k:
                for n in range(N):
                    v = xi * sgn[n] - mean[t, i, n]
                    delta[i, n] = v
                    sq[n] += v * v
            else:
                for n in range(N):
                    v = xi - mean[t, i, n]
                    delta[i, n] = v
                    sq[n] += v * v
        p = 0
        for i in range(d):
            for j in range(i, d):
                for n in range(N):
                    maha[n] += inv_packed[t, p, n] * delta[i, n] * delta[j, n]
                p += 1
        for n in range(N):
            cost[n] = math.sqrt(sq[n])
            w = elapsed * time_a[t, n] - time_b[t, n]
            r[n] = w * w + log_t_std[t, n]
        # the DTW column; predecessor order on ties: diagonal, (n, j−1), (n−1, j)
        for n in range(N):
            c = cost[n]
            g = log_norm[t, n] - 0.5 * maha[n]
            if first:
                if n == 0:
                    D[t, 0], S[t, 0], L[t, 0] = c, g, 1.0
                else:
                    D[t, n], S[t, n], L[t, n] = D[t, n - 1] + c, S[t, n - 1] + g, L[t, n - 1] + 1.0
            else:
                if n > 0 and D_old[t, n - 1] <= D_old[t, n]:
                    a, sa, la = D_old[t, n - 1], S_old[t, n - 1], L_old[t, n - 1]
                else:
                    a, sa, la = D_old[t, n], S_old[t, n], L_old[t, n]
                if n > 0 and D[t, n - 1] < a:
                    a, sa, la = D[t, n - 1], S[t, n - 1], L[t, n - 1]
                D[t, n], S[t, n], L[t, n] = a + c, sa + g, la + 1.0
        # n*: start from the most time-consistent step, then only steps whose bound can win
        arg = 0
        c_min = cost[0]
        for n in range(1, N):
            if r[n] < r[arg]:
                arg = n
            if cost[n] < c_min:
                c_min = cost[n]
        best = math.log(cost[arg] + 1e-300) + r[arg]
        bound = math.log(c_min + 1e-300)
        for n in range(N):
            if bound + r[n] <= best:
                sc = math.log(cost[n] + 1e-300) + r[n]
                if sc < best or (sc == best and n < arg):
                    best = sc
                    arg = n
        n_star[t] = arg
        ll[t] = S[t, arg] / L[t, arg] + log_count[t] + math.log((arg + 1.0) / N)
    top = 0
    for t in range(1, T):
        if ll[t] > ll[top]:
            top = t
    return top


@njit(cache=True, nogil=True)
def observe(pose, n_dims, t, velocity, orientation, hist_t, hist_p, ring, min_dt, max_speed, velocity_time,
            origin, x):  # pragma: no cover
    """The observation ``x (d,)`` (minus ``origin``) of ``pose = [p (n_dims,), q (4,)]`` at time ``t``;
    returns False, recording nothing, if the pose is not finite.

    With velocity channels the velocity is the backward difference × ``velocity_time`` against
    the newest recorded sample at least ``min_dt`` older (0 if none), its norm clipped at
    ``max_speed``, as :meth:`pft.recognize.Recognizer._velocity` computes it. The samples are
    kept in a ring, ``hist_t (cap,)``, ``hist_p (cap, n_dims)``, ``ring = [head, count]``;
    the caller grows it before it is full.
    """
    for i in range(n_dims + (4 if orientation else 0)):
        if not math.isfinite(pose[i]):
            return False
    for i in range(n_dims):
        x[i] = pose[i] - origin[i]
    j = n_dims
    if velocity:
        cap = hist_t.shape[0]
        head, count = ring[0], ring[1]
        while count > 1 and t - hist_t[(head + 1) % cap] >= min_dt:
            head = (head + 1) % cap
            count -= 1
        speed2 = 0.0
        old = count > 0 and t - hist_t[head] >= min_dt
        for i in range(n_dims):
            v = (pose[i] - hist_p[head, i]) / (t - hist_t[head]) * velocity_time if old else 0.0
            x[n_dims + i] = v
            speed2 += v * v
        speed = math.sqrt(speed2)
        if speed > max_speed:
            for i in range(n_dims):
                x[n_dims + i] *= max_speed / speed
        for i in range(n_dims):
            x[n_dims + i] -= origin[n_dims + i]
        tail = (head + count) % cap
        hist_t[tail] = t
        for i in range(n_dims):
            hist_p[tail, i] = pose[i]
        ring[0], ring[1] = head, count + 1
        j = 2 * n_dims
    if orientation:
        for i in range(4):
            x[j + i] = pose[n_dims + i] - origin[j + i]
    return True


@njit(cache=True)
def step(pose, n_dims, t, velocity, hist_t, hist_p, ring, min_dt, max_speed, velocity_time, origin, x,
         mean, inv_packed, log_norm, lengths, k, orientation, D_old, S_old, L_old, first,
         elapsed, time_a, time_b, log_t_std, log_count, D, S, L, n_star, ll, scratch):  # pragma: no cover
    """:func:`observe` then :func:`advance` in one call; returns the index of the largest ll, or −1
    (nothing changed) if the pose is not finite.

    Without ``nogil``: a call takes microseconds, and releasing the GIL for it lets another thread
    take it, after which this one waits a whole switch interval to get it back (the recognizer
    service measured higher latency with ``nogil=True``)."""
    if not observe(pose, n_dims, t, velocity, orientation, hist_t, hist_p, ring, min_dt, max_speed,
                   velocity_time, origin, x):
        return -1
    return advance(x, mean, inv_packed, log_norm, lengths, k, orientation, D_old, S_old, L_old, first,
                   elapsed, time_a, time_b, log_t_std, log_count, D, S, L, n_star, ll, scratch)


def bind(dispatcher, args: tuple):
    """The compiled entry point of ``dispatcher`` for exactly the types of ``args``.

    Calling it skips numba's per-call type dispatch, which costs about half a microsecond per
    argument (:func:`step` has 33). It does not check types: every later call must pass arguments of
    the same types as ``args`` (the recognizer builds all of them itself).
    """
    from numba import typeof
    return dispatcher.compile(tuple(typeof(a) for a in args))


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
