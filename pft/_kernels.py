"""The recognizer's compiled update (numba): the one implementation of Alg. 5.1's step.

One call of :func:`step` advances every tube of a recognizer by one observation: the observation
vector (with its velocity), local distance and log density at every tube step, the DTW column with
its path statistics, and the matched step n*. ``tests/test_recognize.py`` holds it equal to a
from-scratch reference.

Its state is grouped in :class:`TubeStack` (the tubes, fixed for an episode) and :class:`Episode` (what
one call leaves for the next); :func:`bind_step` passes their fields to :func:`step` by name. The compiled
functions take arrays, not the records: numba increfs every array of a record argument on entry to each
function and cannot prune those atomic operations. ``cache=True`` keeps the machine code in
``__pycache__`` beside this file, so a new process loads it instead of compiling (the one file numba
writes; it holds no data).
"""

from __future__ import annotations

import functools
import inspect
import math
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from ._progress_kernels import _advance_furthest, _log_still_there, _open_end

# places in Episode.counters
HEAD, COUNT, COLUMNS = 0, 1, 2   # velocity ring head, samples in it, DTW columns so far
PAIRWISE_CHANNELS = 6   # tubes of at most this many channels take their local terms pair by pair


class TubeStack(NamedTuple):
    """The tubes of a recognizer, padded to ``n_max`` steps, channel-major so the loops over tube
    steps are contiguous. ``T`` tubes, ``d`` channels (:func:`pft.tube.layout`)."""

    mean: np.ndarray         # (T, d, n_max) tube means minus ``origin``
    inv_packed: np.ndarray   # (T, d(d+1)/2, n_max) float32 upper triangle of Σ⁻¹ row by row, off-diagonals doubled
    log_norm: np.ndarray     # (T, n_max) G
    time_a: np.ndarray       # (T, n_max) n* time term ½((t − μ_t)/σ_t)² = (t·a − b)²: a = √½/σ_t
    time_b: np.ndarray       # (T, n_max) b = a·μ_t
    log_t_std: np.ndarray    # (T, n_max) log σ_t, +inf on the padding
    lengths: np.ndarray      # (T,) int64 tube steps N
    log_count: np.ndarray    # (T,) log(#ℓ / #all)
    origin: np.ndarray       # (d,) subtracted from observations (the centroid of the tubes' positions)
    dist_w: np.ndarray       # (T, d) weights of the squared differences in the distance: 1, C channels s²
    d_values: np.ndarray     # (n_discrete, V_max) values of each discrete channel over all tubes, NaN padded
    d_count: np.ndarray      # (n_discrete,) int64 values of each channel; slot d_offset + d_count is "other"
    d_offset: np.ndarray     # (n_discrete,) int64 first slot of each channel
    d_logp: np.ndarray       # (T, n_slots, n_max) log p_n(v) of each slot (pft.channels)
    d_sq: np.ndarray         # (T, n_slots, n_max) w² ‖e_v − p_n‖², the slot's share of ‖δ‖²
    n_dims: int              # position dimensions
    k: int                   # first quaternion channel
    n_continuous: int        # continuous channels, the last of the d
    velocity: bool
    orientation: bool
    min_dt: float            # seconds: velocity against the newest sample at least this old
    max_speed: float         # observed speeds clipped to this (position units)
    velocity_time: float     # seconds: velocity channels are v · velocity_time
    prior: int = 0           # progress prior, index in pft.progress_prior.PRIORS: 0 thesis, 1 time
    back: float = math.inf   # share of a tube's steps n* may fall behind the furthest point (or the open end)
    by_path: bool = False    # the band trails the DTW column's open end, not n*'s furthest point
    pace: float = math.inf   # the furthest point's speed bound, in multiples of the tube's mean steps per second
    rest_speed: float = 0.0  # smoothed speeds below this (velocity channels' units), after a motion, are a rest
    rest_time: float = math.inf   # seconds: time constant of that smoothing
    rest_from: float = 0.0   # share of a tube n* must have matched for a rest to score the whole tube


class Episode(NamedTuple):
    """What one :func:`step` leaves for the next; :func:`new_episode` builds it."""

    acc: np.ndarray        # (2, 3, T, n_max) two sets of DTW columns [D, S, L]; column c writes set c % 2
    counters: np.ndarray   # (3,) int64 at HEAD, COUNT, COLUMNS
    hist_t: np.ndarray     # (cap,) velocity ring: sample times, seconds
    hist_p: np.ndarray     # (cap, n_dims) velocity ring: sample positions
    x: np.ndarray          # (d,) the last observation minus origin
    slots: np.ndarray      # (n_discrete,) int64 the last observation's discrete slots
    scratch: np.ndarray    # (d + 5, n_max) work space
    furthest: np.ndarray   # (T,) steps: the furthest point, n*'s maximum so far as fast as the pace bound lets it
    front: np.ndarray      # (T,) steps: furthest minus the pace bound's steps per second × the elapsed time
    motion: np.ndarray     # (n_dims + 2,) the smoothed velocity, the last sample's time, 1 once the hand has moved


def new_episode(tubes: TubeStack, capacity: int) -> Episode:
    """An empty episode for ``tubes`` with a velocity ring of ``capacity`` samples."""
    T, d, n_max = tubes.mean.shape
    return Episode(np.zeros((2, 3, T, n_max)), np.zeros(3, dtype=np.int64), np.empty(capacity),
                   np.empty((capacity, tubes.n_dims)), np.empty(d), np.zeros(len(tubes.d_count), dtype=np.int64),
                   np.empty((d + 5, n_max)), np.zeros(T), np.zeros(T), np.zeros(tubes.n_dims + 2))


def grow_ring(ep: Episode) -> Episode:
    """``ep`` with its velocity ring doubled, oldest sample first (same dtypes; bind the step again)."""
    head, count = int(ep.counters[HEAD]), int(ep.counters[COUNT])
    order = (head + np.arange(count)) % len(ep.hist_t)
    counters = ep.counters.copy()
    counters[HEAD], counters[COUNT] = 0, count
    return ep._replace(counters=counters, hist_t=np.concatenate([ep.hist_t[order], np.empty(count)]),
                       hist_p=np.concatenate([ep.hist_p[order], np.empty_like(ep.hist_p)]))


def columns(ep: Episode) -> np.ndarray:
    """The DTW columns ``[D, S, L] (3, T, n_max)`` of the last observation (zeros before the first)."""
    return ep.acc[(int(ep.counters[COLUMNS]) + 1) % 2]


@njit(cache=True, nogil=True)
def _local_terms(tubes, t, x, slots, scratch):  # pragma: no cover
    """:func:`_full_terms` of tube ``t`` of ``tubes`` (a record, for callers outside the recognizer's step)."""
    _full_terms(tubes.mean, tubes.inv_packed, tubes.dist_w, tubes.d_sq, tubes.d_logp, tubes.lengths, tubes.k,
                tubes.orientation, t, x, slots, scratch)


@njit(cache=True, nogil=True, fastmath={"contract"})   # fused multiply-adds; no reassociation
def _full_terms(means, inv_packed, dist_w, d_sq, d_logp, lengths, k, orientation, t, x, slots,
                scratch):  # pragma: no cover
    """Distance ``cost = √(Σ_i w_i δ_i²)`` (``w = dist_w[t]``) into ``scratch[d + 2]`` and
    ``maha = δᵀ I δ − 2 log p_n`` into ``scratch[d + 1]`` at every step of tube ``t``, δ = x − μ(n)
    (quaternion in the hemisphere of μ(n); the discrete channels' ``slots`` add their distance
    and log-probability terms). The arrays are :class:`TubeStack`'s."""
    mean = means[t]
    d = mean.shape[0]
    N = lengths[t]
    delta = scratch[:d]
    sq, maha, cost, sgn = scratch[d], scratch[d + 1], scratch[d + 2], scratch[d + 4]
    row = scratch[d + 3]   # free until _column writes the time term there
    for n in range(N):
        sq[n] = 0.0
        maha[n] = 0.0
    if orientation:
        q0, q1, q2, q3 = mean[k], mean[k + 1], mean[k + 2], mean[k + 3]
        x0, x1, x2, x3 = x[k], x[k + 1], x[k + 2], x[k + 3]
        for n in range(N):
            sgn[n] = -1.0 if x0 * q0[n] + x1 * q1[n] + x2 * q2[n] + x3 * q3[n] < 0.0 else 1.0
    for i in range(d):
        xi, m, di = x[i], mean[i], delta[i]
        if orientation and k <= i < k + 4:
            for n in range(N):
                di[n] = xi * sgn[n] - m[n]
        else:
            for n in range(N):
                di[n] = xi - m[n]
    _quadratic_forms(inv_packed[t], dist_w[t], delta, N, row, maha, sq)
    _discrete_terms(d_sq, d_logp, t, N, slots, sq, maha, cost)


@njit(cache=True, nogil=True)
def _discrete_terms(d_sq, d_logp, t, N, slots, sq, maha, cost):  # pragma: no cover
    """The discrete channels' ``slots`` into ``sq``, ``maha`` at the first ``N`` steps of tube ``t``; cost = √sq."""
    for s in slots:
        for n in range(N):
            sq[n] += d_sq[t, s, n]
            maha[n] -= 2.0 * d_logp[t, s, n]   # g = G − ½ maha then adds log p_n(v)
    for n in range(N):
        cost[n] = math.sqrt(sq[n])


@njit(cache=True, nogil=True)
def _pairwise_terms(means, inv_packed, dist_w, d_sq, d_logp, lengths, k, orientation, t, x, slots,
                    scratch):  # pragma: no cover
    """:func:`_full_terms` one pass per pair (i ≤ j) of channels, the squared distance in the pass
    that writes δ: for a few channels these short passes over few arrays beat its longer ones."""
    mean, w, inv = means[t], dist_w[t], inv_packed[t]
    d = mean.shape[0]
    N = lengths[t]
    delta = scratch[:d]
    sq, maha, cost, sgn = scratch[d], scratch[d + 1], scratch[d + 2], scratch[d + 4]
    if orientation:
        for n in range(N):
            dot = 0.0
            for i in range(k, k + 4):
                dot += x[i] * mean[i, n]
            sgn[n] = -1.0 if dot < 0.0 else 1.0
    for n in range(N):
        sq[n] = 0.0
        maha[n] = 0.0
    for i in range(d):
        xi, wi = x[i], w[i]
        if orientation and k <= i < k + 4:
            for n in range(N):
                v = xi * sgn[n] - mean[i, n]
                delta[i, n] = v
                sq[n] += wi * (v * v)
        else:
            for n in range(N):
                v = xi - mean[i, n]
                delta[i, n] = v
                sq[n] += wi * (v * v)
    p = 0
    for i in range(d):
        for j in range(i, d):
            for n in range(N):
                maha[n] += inv[p, n] * delta[i, n] * delta[j, n]
            p += 1
    _discrete_terms(d_sq, d_logp, t, N, slots, sq, maha, cost)


@njit(cache=True, nogil=True, fastmath={"contract"})
def _quadratic_forms(inv, w, delta, N, row, maha, sq):  # pragma: no cover
    """``maha[n] += δᵀ I δ`` and ``sq[n] += Σ_i w_i δ_i²`` over the first ``N`` cells; ``inv
    (d(d+1)/2, n_max)`` the packed upper triangle, row by row: ``row = Σ_j I_ij δ_j``, up to four
    terms per pass over the cells (loads and stores of ``row`` are what bounds the loop; the
    order of summation is j's), then times ``δ_i``; the distance rides on each row's first pass."""
    d = delta.shape[0]
    p = 0
    for i in range(d):
        a, da, wi = inv[p], delta[i], w[i]
        for n in range(N):
            v = da[n]
            row[n] = a[n] * v
            sq[n] += wi * (v * v)
        p += 1
        j = i + 1
        while j + 4 <= d:
            a, b, c, e = inv[p], inv[p + 1], inv[p + 2], inv[p + 3]
            da, db, dc, de = delta[j], delta[j + 1], delta[j + 2], delta[j + 3]
            for n in range(N):
                row[n] = row[n] + a[n] * da[n] + b[n] * db[n] + c[n] * dc[n] + e[n] * de[n]
            p += 4
            j += 4
        if j + 2 <= d:
            a, b, da, db = inv[p], inv[p + 1], delta[j], delta[j + 1]
            for n in range(N):
                row[n] = row[n] + a[n] * da[n] + b[n] * db[n]
            p += 2
            j += 2
        if j < d:
            a, da = inv[p], delta[j]
            for n in range(N):
                row[n] += a[n] * da[n]
            p += 1
        di = delta[i]
        for n in range(N):
            maha[n] += row[n] * di[n]


@njit(cache=True, nogil=True)
def _column(log_norms, time_as, time_bs, log_t_stds, N, t, elapsed, first, old, new, scratch):  # pragma: no cover
    """The DTW column ``new = [D, S, L] (3, T, n_max)`` of tube ``t`` from ``old`` and the local terms
    in ``scratch``; writes the log density g over ``scratch[d + 1]`` and the n* time term into
    ``scratch[d + 3]``.

    Predecessor order on ties: diagonal, (n, j−1), (n−1, j), as :func:`pft.dtw.backtrack`."""
    d = scratch.shape[0] - 5
    g, cost, r = scratch[d + 1], scratch[d + 2], scratch[d + 3]
    log_norm, time_a, time_b, log_t_std = log_norms[t], time_as[t], time_bs[t], log_t_stds[t]
    for n in range(N):
        g[n] = log_norm[n] - 0.5 * g[n]
        w = elapsed * time_a[n] - time_b[n]
        r[n] = w * w + log_t_std[n]
    D, S, L = new[0, t], new[1, t], new[2, t]
    D_old, S_old, L_old = old[0, t], old[1, t], old[2, t]
    if first:
        dp, sp, lp = cost[0], g[0], 1.0
    else:
        dp, sp, lp = D_old[0] + cost[0], S_old[0] + g[0], L_old[0] + 1.0
    D[0], S[0], L[0] = dp, sp, lp
    for n in range(1, N):   # the running cell (dp, sp, lp) stays in registers
        if first:
            a, sa, la = dp, sp, lp
        else:
            diag = D_old[n - 1] <= D_old[n]
            a = D_old[n - 1] if diag else D_old[n]
            sa = S_old[n - 1] if diag else S_old[n]
            la = L_old[n - 1] if diag else L_old[n]
            up = dp < a
            a = dp if up else a
            sa = sp if up else sa
            la = lp if up else la
        dp, sp, lp = a + cost[n], sa + g[n], la + 1.0
        D[n], S[n], L[n] = dp, sp, lp


@njit(cache=True, nogil=True)
def _matched_step(lo, hi, cost, r):  # pragma: no cover
    """n* = argmin over steps ``lo..hi−1`` of ``log cost + r``; ``log c_min + r`` bounds it from
    below, so the log is taken only where that bound can still beat the best so far."""
    arg = lo
    c_min = cost[lo]
    for n in range(lo + 1, hi):
        if r[n] < r[arg]:
            arg = n
        if cost[n] < c_min:
            c_min = cost[n]
    best = math.log(cost[arg] + 1e-300) + r[arg]
    bound = math.log(c_min + 1e-300)
    for n in range(lo, hi):
        if bound + r[n] <= best:
            sc = math.log(cost[n] + 1e-300) + r[n]
            if sc < best or (sc == best and n < arg):
                best = sc
                arg = n
    return arg


@njit(cache=True, nogil=True)
def advance(mean, inv_packed, log_norm, time_a, time_b, log_t_std, lengths, log_count, dist_w, d_logp, d_sq, k,
            orientation, prior, back, by_path, pace, rest_from, acc, counters, x, slots, scratch, furthest, front,
            elapsed, rest, n_star, ll):  # pragma: no cover
    """Advance all tubes by the observation ``x``: writes the next DTW column, n* (T,) and
    ``ll (T,) = S/L + log_count + prior`` at n*, the prior ``log((n* + 1)/N)`` (thesis) or the
    elapsed time's log density at n* up to a constant, ``−r[n*]`` (time; :mod:`pft.progress_prior`);
    n* at most ``back · N`` steps before the column's open end (``by_path``, :func:`_open_end`) or else
    before the furthest point so far (kept only then), which follows n* forward at most ``pace`` times the tube's mean
    pace (:func:`_advance_furthest`, :mod:`pft.progress_prior`); while the
    hand ``rest``s, ll of a tube with n* at ``rest_from · N`` or later is at most its whole tube's, its
    cell N − 1 with prior 0 (thesis) or ``−r[N − 1]`` (time), and a tube with n* before it adds
    :func:`_log_still_there` of the elapsed time at n*; returns the index of the largest ll. The arrays are :class:`TubeStack`'s and :class:`Episode`'s."""
    col = counters[COLUMNS]
    old, new = acc[(col + 1) % 2], acc[col % 2]
    T, d = mean.shape[0], mean.shape[1]
    for t in range(T):
        N = lengths[t]
        if d <= PAIRWISE_CHANNELS:
            _pairwise_terms(mean, inv_packed, dist_w, d_sq, d_logp, lengths, k, orientation, t, x, slots, scratch)
        else:
            _full_terms(mean, inv_packed, dist_w, d_sq, d_logp, lengths, k, orientation, t, x, slots, scratch)
        _column(log_norm, time_a, time_b, log_t_std, N, t, elapsed, col == 0, old, new, scratch)
        if col == 0 or back >= 1.0:
            lo = 0
        else:
            anchor = _open_end(new[1, t], new[2, t], N) if by_path else int(furthest[t])
            lo = max(0, anchor - int(back * N))
        arg = _matched_step(lo, N, scratch[d + 2], scratch[d + 3])
        n_star[t] = arg
        if not by_path:   # the open-end band never reads the furthest point
            _advance_furthest(time_a[t, N - 1], time_b[t, N - 1], N, t, col == 0, arg, pace, elapsed, furthest, front)
        p = math.log((arg + 1.0) / N) if prior == 0 else -scratch[d + 3, arg]
        if rest and arg < rest_from * N:   # resting at a step its demonstrations had left by now
            p += _log_still_there(elapsed * time_a[t, arg] - time_b[t, arg])
        ll[t] = new[1, t, arg] / new[2, t, arg] + log_count[t] + p
        if rest and arg >= rest_from * N:   # the motion may be over: a prefix scores no better than the whole tube
            whole = new[1, t, N - 1] / new[2, t, N - 1] + log_count[t] + (0.0 if prior == 0 else -scratch[d + 3, N - 1])
            ll[t] = min(ll[t], whole)
    counters[COLUMNS] = col + 1
    top = 0
    for t in range(1, T):
        if ll[t] > ll[top]:
            top = t
    return top


@njit(cache=True, nogil=True)
def observe(tubes, ep, P, Q, values, t):  # pragma: no cover
    """:func:`_observe` on the arrays of ``tubes`` and ``ep`` (for callers outside :func:`step`)."""
    return _observe(tubes.origin, tubes.n_dims, tubes.k, tubes.n_continuous, tubes.velocity, tubes.orientation,
                    tubes.d_values, tubes.d_count, tubes.d_offset, tubes.min_dt, tubes.max_speed,
                    tubes.velocity_time, ep.x, ep.slots, ep.counters, ep.hist_t, ep.hist_p, P, Q, values, t)


@njit(cache=True, nogil=True)
def _observe(origin, n_dims, k, n_c, velocity, orientation, d_values, d_count, d_offset, min_dt,
             max_speed, velocity_time, x, slots, counters, hist_t, hist_p, P, Q, values, t):  # pragma: no cover
    """The observation ``x (d,)`` (minus ``origin``) and ``slots`` of the effector's position
    ``P[0] (n_dims,)``, quaternion ``Q[0] (4,)`` and channel values ``values = [C (n_continuous,),
    D (n_discrete,)]`` (``n_c`` continuous) at time ``t`` seconds; returns False, recording nothing, if the
    pose or a continuous channel is not finite. The other arrays are :class:`TubeStack`'s and :class:`Episode`'s.

    With velocity channels the velocity is the backward difference × ``velocity_time`` against
    the newest recorded sample at least ``min_dt`` older (0 if none), its norm clipped at
    ``max_speed``. The samples are kept in the episode's ring; the caller grows it before it is full.
    """
    for i in range(n_dims):
        if not math.isfinite(P[0, i]):
            return False
    if orientation:
        for i in range(4):
            if not math.isfinite(Q[0, i]):
                return False
    for i in range(n_c):
        if not math.isfinite(values[i]):
            return False
    for i in range(n_dims):
        x[i] = P[0, i] - origin[i]
    c0 = x.shape[0] - n_c
    for i in range(n_c):
        x[c0 + i] = values[i] - origin[c0 + i]
    for j in range(d_count.shape[0]):
        v = values[n_c + j]
        slots[j] = d_offset[j] + d_count[j]
        for u in range(d_count[j]):
            if d_values[j, u] == v:
                slots[j] = d_offset[j] + u
    if velocity:
        _velocity(origin, n_dims, min_dt, max_speed, velocity_time, x, counters, hist_t, hist_p, P, t)
    if orientation:
        for i in range(4):
            x[k + i] = Q[0, i] - origin[k + i]
    return True


@njit(cache=True, nogil=True)
def _velocity(origin, n_dims, min_dt, max_speed, velocity_time, x, counters, hist_t, hist_p, P,
              t):  # pragma: no cover
    """Velocity channels of ``x`` for the effector at ``P[0]`` (see :func:`_observe`); records the
    sample in the ring."""
    cap = hist_t.shape[0]
    head, count = counters[HEAD], counters[COUNT]
    # keep the head the newest sample at least min_dt old: amortized O(1) however fast the stream
    while count > 1 and t - hist_t[(head + 1) % cap] >= min_dt:
        head = (head + 1) % cap
        count -= 1
    speed2 = 0.0
    old = count > 0 and t - hist_t[head] >= min_dt
    for i in range(n_dims):
        v = (P[0, i] - hist_p[head, i]) / (t - hist_t[head]) * velocity_time if old else 0.0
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
        hist_p[tail, i] = P[0, i]
    counters[HEAD], counters[COUNT] = head, count + 1


@njit(cache=True, nogil=True)
def _at_rest(origin, n_dims, rest_speed, rest_time, x, counters, motion, t):  # pragma: no cover
    """Whether the hand rests after having moved: the velocity channels of ``x`` smoothed over
    ``rest_time`` seconds (in ``motion``) below ``rest_speed``, once they have been above twice that."""
    w = 1.0 if counters[COLUMNS] == 0 else 1.0 - math.exp(-(t - motion[n_dims]) / rest_time)
    speed2 = 0.0
    for i in range(n_dims):
        motion[i] += w * (x[n_dims + i] + origin[n_dims + i] - motion[i])
        speed2 += motion[i] * motion[i]
    motion[n_dims] = t
    if speed2 > 4.0 * rest_speed * rest_speed:
        motion[n_dims + 1] = 1.0
    return motion[n_dims + 1] > 0.0 and speed2 < rest_speed * rest_speed


@njit(cache=True)
def step(origin, n_dims, k, n_continuous, velocity, orientation, d_values, d_count, d_offset, min_dt, max_speed,
         velocity_time, mean, inv_packed, log_norm, time_a, time_b, log_t_std, lengths, log_count, dist_w, d_logp,
         d_sq, prior, back, by_path, pace, rest_speed, rest_time, rest_from, x, slots, counters, hist_t, hist_p, acc,
         scratch, furthest, front, motion, P, Q, values, t, elapsed, n_star, ll):  # pragma: no cover
    """:func:`_observe` then :func:`advance` on the fields of a :class:`TubeStack` and an :class:`Episode`, named as
    they are; returns the index of the largest ll, or −1 (nothing changed) if the pose is not finite.

    Without ``nogil``: a call takes microseconds, and releasing the GIL for it lets another thread
    take it, after which this one waits a whole switch interval to get it back."""
    if not _observe(origin, n_dims, k, n_continuous, velocity, orientation, d_values, d_count, d_offset, min_dt,
                    max_speed, velocity_time, x, slots, counters, hist_t, hist_p, P, Q, values, t):
        return -1
    rest = velocity and rest_speed > 0.0 and _at_rest(origin, n_dims, rest_speed, rest_time, x, counters, motion, t)
    return advance(mean, inv_packed, log_norm, time_a, time_b, log_t_std, lengths, log_count, dist_w, d_logp, d_sq,
                   k, orientation, prior, back, by_path, pace, rest_from, acc, counters, x, slots, scratch, furthest,
                   front, elapsed, rest, n_star, ll)


_FIXED = tuple(inspect.signature(step.py_func).parameters)[:-7]   # the records' fields step takes, in order


def bind(dispatcher, args: tuple):
    """The compiled entry point of ``dispatcher`` for exactly the types of ``args`` (a numba type stands for
    itself). Calling it skips numba's per-call type dispatch. It does not check types: every later call must
    pass arguments of the same types as ``args`` (the recognizer builds all of them itself)."""
    from numba import typeof, types
    return dispatcher.compile(tuple(a if isinstance(a, types.Type) else typeof(a) for a in args))


def bind_step(tubes: TubeStack, ep: Episode, values: np.ndarray, n_star: np.ndarray, ll: np.ndarray,
              kernel: Any = None, lead: tuple = ()):
    """:func:`bind` of :func:`step` on ``tubes`` and ``ep``, called as ``entry(P, Q, values, t, elapsed, n_star,
    ll)`` with ``values``, ``n_star``, ``ll`` of these arrays' types and the positions and quaternions as
    float64 2-D arrays of any strides and writability (a state's own ``P``, ``Q``). Bound to ``ep``'s arrays:
    bind again for a new episode or a grown ring. ``kernel``: a step taking ``lead`` arguments before
    :func:`step`'s own (:func:`pft.unknown_step.step`); None: :func:`step`."""
    from numba import types
    fixed = lead + tuple(getattr(ep if name in Episode._fields else tubes, name) for name in _FIXED)
    pose = types.Array(types.float64, 2, "A", readonly=True)
    entry = bind(step if kernel is None else kernel, fixed + (pose, pose, values, 0.0, 0.0, n_star, ll))
    return functools.partial(entry, *fixed)
