"""The plan recognizer's compiled update (numba): one explicit-duration HMM forward step.

States are (activity slot s, start time), a slot being one activity of one plan
(the plans' activities stacked as the tubes of one :class:`pft._kernels.TubeStack`).
A hypothesis (a *candidate*) is one row ``r`` of its slot: its start, the log
mass ``entry`` with which the activity was entered (everything before the start),
and the alignment column of the slot's tube against the samples since the start.
Its forward log probability after a sample is

    alpha = entry + lam + log S_s(age),   lam = max_n V[n],

``V[n]`` the log likelihood of the samples since the start under the best
monotone alignment onto tube steps 0..n ending at n (:func:`_align`; each sample
scored once by the log density of :func:`pft._kernels._local_terms` and that of
its age under the step's time statistics), ``S_s`` the
survival of the slot's duration and ``age`` the seconds since the start. A row
can end once its alignment is within JUMP steps of the tube's end: the mass
entering slot s at time t is ``logsumexp_r(entry + end + log(S(age_prev) − S(age)))``
over the previous slot's rows of the same plan (``end`` = max of V over the last
JUMP steps after the previous sample): they ended between that sample and this one.

Bounds: a row older than the slot's ``upper`` age is dropped, and a slot keeps at
most ``R − 1`` rows (one more row takes the newcomer; the weakest by alpha goes),
so a sample costs O(slots · R · tube length) however long the plan runs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import _kernels

NEG = -np.inf


@njit(cache=True, nogil=True)
def _interp(table, step, age):  # pragma: no cover
    """Linear interpolation of ``table`` (n_ages,) on the grid ``0, step, …`` at ``age`` seconds."""
    u = age / step
    i = int(u)
    if i >= table.shape[0] - 1:
        return table[table.shape[0] - 1]
    f = u - i
    a, b = table[i], table[i + 1]
    if f == 0.0 or a == b:
        return a
    return a + f * (b - a)


@njit(cache=True, nogil=True)
def _log_leave(log_sf, step, a0, a1):  # pragma: no cover
    """log(S(a0) − S(a1)): the log probability of ending between ages a0 < a1."""
    l0, l1 = _interp(log_sf, step, a0), _interp(log_sf, step, a1)
    if not l1 < l0:
        return -np.inf
    return l0 + math.log1p(-math.exp(l1 - l0))


@njit(cache=True, nogil=True)
def _align(g, N, first, V, age, ta, tb, lt):  # pragma: no cover
    """The next column ``V (n_max,)`` in place: ``V[n] = g[n] − h_n(age) + max(V_old[n − JUMP .. n])``,
    the best monotone alignment of the samples since the start onto steps 0..n (each sample at one
    step, up to JUMP steps ahead of the previous one's); ``h_n(age) = ((age − μ_t)/σ_t)²/2 + log σ_t``
    of the step's time statistics (``ta, tb, lt`` as :class:`pft._kernels.TubeStack`'s time_a,
    time_b, log_t_std). The first column starts at steps 0..JUMP − 1."""
    if first:
        for n in range(N):
            w = age * ta[n] - tb[n]
            V[n] = g[n] - w * w - lt[n] if n < JUMP else -np.inf
        return
    for n in range(N - 1, -1, -1):   # downward: V_old[n − j] is still unwritten
        best = V[n]
        for j in range(1, JUMP + 1):
            if n - j >= 0 and V[n - j] > best:
                best = V[n - j]
        w = age * ta[n] - tb[n]
        V[n] = g[n] - w * w - lt[n] + best


@njit(cache=True, nogil=True)
def _score(s, r, age, N, rows, cols, log_sf, step):  # pragma: no cover
    """The matched step, lam, end score and alpha of row ``r`` of slot ``s`` after its column."""
    V = cols[s, r]
    arg = 0
    for n in range(1, N):
        if V[n] > V[arg]:
            arg = n
    rows[s, r, NSTAR] = arg
    rows[s, r, LAM] = V[arg]
    end = V[N - 1]
    for n in range(max(N - JUMP, 0), N - 1):   # the next sample could jump past the end from these
        if V[n] > end:
            end = V[n]
    rows[s, r, END] = end
    rows[s, r, ALPHA] = rows[s, r, ENTRY] + V[arg] + _interp(log_sf[s], step, age)


# rows[s, r, :] fields
START, ENTRY, LAM, NSTAR, COUNT, ALPHA, END = 0, 1, 2, 3, 4, 5, 6
N_FIELDS = 7
JUMP = 3   # tube steps a sample may advance past the previous one's (executions up to JUMP times faster)


@njit(cache=True, nogil=True)
def _incoming(first_act, alive, rows, log_sf, step, t_now, t_prev, started, incoming):  # pragma: no cover
    """The log mass entering every slot at ``t_now`` (from the previous sample's rows)."""
    T, R = alive.shape
    for s in range(T):
        if first_act[s]:
            incoming[s] = -np.inf if started else 0.0
            continue
        p = s - 1
        best = -np.inf
        for r in range(R):
            if alive[p, r]:
                st = rows[p, r, START]
                v = rows[p, r, ENTRY] + rows[p, r, END] + _log_leave(log_sf[p], step, t_prev - st, t_now - st)
                if v > best:
                    best = v
        if best == -np.inf:
            incoming[s] = best
            continue
        acc = 0.0
        for r in range(R):
            if alive[p, r]:
                st = rows[p, r, START]
                v = rows[p, r, ENTRY] + rows[p, r, END] + _log_leave(log_sf[p], step, t_prev - st, t_now - st)
                acc += math.exp(v - best)
        incoming[s] = best + math.log(acc)


@njit(cache=True, nogil=True)
def _local(tubes, s, x, slots, scratch, G):  # pragma: no cover
    """The slot's log densities ``G[s]`` at the observation ``x``."""
    d = tubes.mean.shape[1]
    _kernels._local_terms(tubes, s, x, slots, scratch)
    ln = tubes.log_norm[s]
    for n in range(tubes.lengths[s]):
        G[s, n] = ln[n] - 0.5 * scratch[d + 1, n]


@njit(cache=True, nogil=True)
def _admit(s, alive):  # pragma: no cover
    """A free row of slot ``s`` (there is always one: at most R − 1 stay alive between samples)."""
    for r in range(alive.shape[1]):
        if not alive[s, r]:
            return r
    return -1


@njit(cache=True, nogil=True)
def _cap(s, alive, rows):  # pragma: no cover
    """Drop the weakest row of slot ``s`` when all its R rows are alive."""
    worst = -1
    for r in range(alive.shape[1]):
        if not alive[s, r]:
            return
        if worst < 0 or rows[s, r, ALPHA] < rows[s, worst, ALPHA]:
            worst = r
    alive[s, worst] = False


@njit(cache=True, nogil=True)
def step(tubes, x, slots, scratch, G, first_act, upper, log_sf, step_s, t_now, t_prev, started,
         alive, rows, cols, incoming):  # pragma: no cover
    """One sample ``x`` (the observation minus origin, :func:`pft._kernels.observe`) at ``t_now``
    seconds: enter, advance, score, admit and bound the rows of every slot."""
    T, R = alive.shape
    _incoming(first_act, alive, rows, log_sf, step_s, t_now, t_prev, started, incoming)
    for s in range(T):
        any_alive = False
        for r in range(R):
            if alive[s, r] and t_now - rows[s, r, START] > upper[s]:
                alive[s, r] = False   # older than the duration's upper quantile
            any_alive = any_alive or alive[s, r]
        if not any_alive and incoming[s] == -np.inf:
            continue
        N = tubes.lengths[s]
        _local(tubes, s, x, slots, scratch, G)
        for r in range(R):
            if alive[s, r]:
                _align(G[s], N, False, cols[s, r], t_now - rows[s, r, START], tubes.time_a[s], tubes.time_b[s],
                       tubes.log_t_std[s])
                rows[s, r, COUNT] += 1.0
                _score(s, r, t_now - rows[s, r, START], N, rows, cols, log_sf, step_s)
        if incoming[s] > -np.inf:
            r = _admit(s, alive)
            alive[s, r] = True
            rows[s, r, START], rows[s, r, ENTRY], rows[s, r, COUNT] = t_now, incoming[s], 1.0
            _align(G[s], N, True, cols[s, r], 0.0, tubes.time_a[s], tubes.time_b[s], tubes.log_t_std[s])
            _score(s, r, 0.0, N, rows, cols, log_sf, step_s)
            _cap(s, alive, rows)


@njit(cache=True, nogil=True)
def summarize(tubes, alive, rows, remaining, step_s, t_now, out):  # pragma: no cover
    """Per slot into ``out (T, 4)``: log mass (logsumexp of alpha), and under the rows' posterior
    the progress (n* + 1)/N, the expected remaining seconds and the mean log density per sample."""
    T, R = alive.shape
    for s in range(T):
        best = -np.inf
        for r in range(R):
            if alive[s, r] and rows[s, r, ALPHA] > best:
                best = rows[s, r, ALPHA]
        out[s, 0], out[s, 1], out[s, 2], out[s, 3] = best, 0.0, 0.0, -np.inf
        if best == -np.inf:
            continue
        z, prog, rem, fit = 0.0, 0.0, 0.0, 0.0
        for r in range(R):
            if alive[s, r]:
                w = math.exp(rows[s, r, ALPHA] - best)
                n = int(rows[s, r, NSTAR])
                z += w
                prog += w * (n + 1.0) / tubes.lengths[s]
                rem += w * _interp(remaining[s], step_s, t_now - rows[s, r, START])
                fit += w * rows[s, r, LAM] / rows[s, r, COUNT]
        out[s, 0], out[s, 1], out[s, 2], out[s, 3] = best + math.log(z), prog / z, rem / z, fit / z
