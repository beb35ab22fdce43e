"""The plan recognizer's compiled update (numba): one explicit-duration HMM forward step.

States are (activity slot s, start time), a slot being one activity of one plan
(the plans' activities stacked as the tubes of one :class:`pft._kernels.TubeStack`).
A hypothesis (a *row*) is one row ``r`` of its slot: its start, the log mass
``entry`` with which the activity was entered (everything before the start), the
offset of the observed start from the tube's, and the alignment column of the
slot's tube against the samples since the start. Its forward log probability is

    alpha = entry + lam + log S_s(age),   lam = max_n V[n],

``V[n]`` the log likelihood of the samples since the start under the best
monotone alignment onto tube steps 0..n ending at n (:func:`_align`), ``S_s`` the
survival of the slot's duration and ``age`` the seconds since the start.

Observations. A sample is scored once, at its aligned step, by the log density of
:func:`pft._kernels._local_terms` (the activity recognizer's local terms), the log
density of its age under the step's time statistics, and the log probability of
advancing j = 0..JUMP steps since the previous sample (:func:`_paces`: a Gaussian
of the time the tube's steps take for those j, from their mean times, around the
elapsed time, so the alignment keeps the tube's own pace, where its steps are
dense as where they are sparse, through the slow starts and ends where positions
say nothing; a row's first sample comes from a step −1 at the mean step period,
:func:`_jumps`). One pace for all steps would let a tube whose still start spans
many steps hold a still hand there longer than its time statistics say, and lead
its rivals sample after sample before the hand moves.
The age in the time density is taken at the row's tempo (:func:`_tempo`): the
seconds the row took to reach its matched step over the tube's mean time there,
both plus :data:`TEMPO_PRIOR`, so that an execution slower or faster than the
tube's pace throughout is judged by its shape, not pushed out of the activity
before its end (or held in it after) by the absolute age; the absolute age
stays in the survival, which is where the duration belongs.
The first sample of a row is scored against the tube's start region as it is;
the later ones against the tube moved by the row's start offset, fully at step 0
and linearly less up to none at the end (:func:`_conditioned`): given where the
activity began, the rest of its motion is judged by its shape, not again by the
start's distance to where the tube put it.

Transitions. A row can end once its alignment is within JUMP steps of the tube's
end: the mass entering slot s at time t is
``logsumexp_r(entry + end + log(S(age_prev) − S(age)))`` over the previous slot's
rows of the same plan (``end`` = max over the last JUMP steps n of
``V[n] + lp[n, N − n]`` after the previous sample, the advance past the last step
that ending from n takes): they ended between that sample and this one. Without
that price a row still JUMP steps short of its end would leave as cheaply as one
at it, and hand its activity over early.

Bounds: a row older than the slot's ``upper`` age is dropped, and a slot keeps at
most ``R − 1`` rows (one more row takes the newcomer; the weakest by alpha goes),
so a sample costs O(slots · R · tube length) however long the plan runs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .. import _kernels

# rows[s, r, :] fields
START, ENTRY, LAM, NSTAR, COUNT, ALPHA, END, TEMPO, ARRIVE = 0, 1, 2, 3, 4, 5, 6, 7, 8
N_FIELDS = 9
JUMP = 3          # tube steps a sample may advance past the previous one's (executions up to JUMP times faster)
JUMP_SPREAD = 1.6  # tube steps: std of the advance per sample around the elapsed time over the step period
TEMPO_PRIOR = 1.0  # seconds added to both sides of a row's tempo (:func:`_tempo`)


class Model(NamedTuple):
    """The fixed parts of a plan recognizer's HSMM, per slot (``T`` slots)."""

    first: np.ndarray       # (T,) bool: the slot is its plan's first activity
    upper: np.ndarray       # (T,) seconds: the age bound of a row
    log_sf: np.ndarray      # (T, n_ages) log survival of the slot's duration on the age grid
    remaining: np.ndarray   # (T, n_ages) seconds: expected remaining duration on the age grid
    age_step: float         # seconds between age grid cells
    step_dt: np.ndarray     # (T,) seconds per tube step


class Beam(NamedTuple):
    """What one :func:`step` leaves for the next (``R`` rows per slot); :func:`new_beam` builds it."""

    alive: np.ndarray      # (T, R) bool
    rows: np.ndarray       # (T, R, N_FIELDS)
    cols: np.ndarray       # (T, R, n_max) alignment columns V
    offsets: np.ndarray    # (T, R, n_dims) observed start minus the tube's start, position units
    incoming: np.ndarray   # (T,) log mass entering each slot at this sample
    scratch: np.ndarray    # (d + 5, n_max) the local terms' work space
    G: np.ndarray          # (n_max,) log densities of the sample at a slot's steps (its tube as is)
    Gc: np.ndarray         # (n_max,) the same against a row's moved tube
    lj: np.ndarray         # (JUMP + 1,) log probability of advancing 0..JUMP steps (:func:`_jumps`)
    lp: np.ndarray         # (n_max, JUMP + 1) the same from each step at the tube's own pace (:func:`_paces`)


def new_beam(tubes: _kernels.TubeStack, rows: int) -> Beam:
    """An empty beam of ``rows`` rows per slot for ``tubes``."""
    T, d, n_max = tubes.mean.shape
    return Beam(np.zeros((T, rows), dtype=np.bool_), np.zeros((T, rows, N_FIELDS)), np.zeros((T, rows, n_max)),
                np.zeros((T, rows, tubes.n_dims)), np.empty(T), np.empty((d + 5, n_max)), np.empty(n_max),
                np.empty(n_max), np.empty(JUMP + 1), np.empty((n_max, JUMP + 1)))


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
def _jumps(dt, step_dt, lj):  # pragma: no cover
    """``lj (JUMP + 1,)``: log probability that a sample ``dt`` seconds after the previous one advances
    j = 0..JUMP steps of ``step_dt`` seconds, ∝ exp(−½((j − dt/step_dt)/JUMP_SPREAD)²)."""
    u = dt / step_dt
    for j in range(JUMP + 1):
        lj[j] = -0.5 * ((j - u) / JUMP_SPREAD) ** 2
    _log_normalize(lj)


@njit(cache=True, nogil=True, inline="always")
def _log_normalize(row):  # pragma: no cover
    """``row`` in place minus its log-sum-exp, so that ``exp(row)`` sums to 1 (loops: numba's array methods
    on a row view cost twice as much)."""
    top = -np.inf
    for j in range(row.shape[0]):
        top = max(top, row[j])
    z = 0.0
    for j in range(row.shape[0]):
        z += math.exp(row[j] - top)
    log_z = top + math.log(z)
    for j in range(row.shape[0]):
        row[j] -= log_z


@njit(cache=True, nogil=True)
def _paces(tb, ta, N, dt, step_dt, lp):  # pragma: no cover
    """``lp (n_max, JUMP + 1)``: log probability that a sample ``dt`` seconds after the previous one
    advances j = 0..JUMP steps from step m, ∝ exp(−½((μ_{m+j} − μ_m − dt)/(JUMP_SPREAD·step_dt))²), μ the
    step's mean time (``tb / ta``), continued past the last step at ``step_dt`` per step."""
    last = tb[N - 1] / ta[N - 1]
    for m in range(N):
        mu_m = tb[m] / ta[m]
        for j in range(JUMP + 1):
            k = m + j
            mu = tb[k] / ta[k] if k < N else last + (k - N + 1) * step_dt
            e = (mu - mu_m - dt) / (JUMP_SPREAD * step_dt)
            lp[m, j] = -0.5 * e * e
        _log_normalize(lp[m])


@njit(cache=True, nogil=True)
def _align(g, N, first, V, age, ta, tb, lt, lj, lp):  # pragma: no cover
    """The next column ``V (n_max,)`` in place: ``V[n] = g[n] − h_n(age) + max_j(V_old[n − j] + lp[n − j, j])``,
    the best monotone alignment of the samples since the start onto steps 0..n (each sample at one
    step, j = 0..JUMP steps ahead of the previous one's, :func:`_paces`);
    ``h_n(age) = ((age − μ_t)/σ_t)²/2 + log σ_t`` of the step's time statistics (``ta, tb, lt`` as
    :class:`pft._kernels.TubeStack`'s time_a, time_b, log_t_std; ``age`` at the row's tempo). The
    first column starts at steps n = 0..JUMP − 1, scored ``lj[n + 1]`` as if from a step −1."""
    if first:
        for n in range(N):
            w = age * ta[n] - tb[n]
            V[n] = g[n] - w * w - lt[n] + lj[n + 1] if n < JUMP else -np.inf
        return
    for n in range(N - 1, -1, -1):   # downward: V_old[n − j] is still unwritten
        best = V[n] + lp[n, 0]
        for j in range(1, JUMP + 1):
            if n - j >= 0 and V[n - j] + lp[n - j, j] > best:
                best = V[n - j] + lp[n - j, j]
        w = age * ta[n] - tb[n]
        V[n] = g[n] - w * w - lt[n] + best


@njit(cache=True, nogil=True)
def _tempo(tubes, s, n, arrive):  # pragma: no cover
    """A row's tempo: the seconds it took to reach its matched step ``n`` (``arrive``) over the tube's
    mean time there, both plus :data:`TEMPO_PRIOR` seconds (a young row keeps the tube's pace)."""
    mu = tubes.time_b[s, n] / tubes.time_a[s, n]
    return (arrive + TEMPO_PRIOR) / (mu + TEMPO_PRIOR)


@njit(cache=True, nogil=True)
def _score(tubes, model, s, r, age, N, rows, cols, lp):  # pragma: no cover
    """The matched step, lam, end score, tempo and alpha of row ``r`` of slot ``s`` after its column;
    the end score from step n pays the advance ``lp[n, N − n]`` past the last step that ending there takes."""
    V = cols[s, r]
    arg = 0
    for n in range(1, N):
        if V[n] > V[arg]:
            arg = n
    if arg != int(rows[s, r, NSTAR]):
        rows[s, r, ARRIVE] = age
    rows[s, r, NSTAR] = arg
    rows[s, r, LAM] = V[arg]
    end = -np.inf
    for n in range(max(N - JUMP, 0), N):   # the next sample jumps past the end from these
        if V[n] + lp[n, N - n] > end:
            end = V[n] + lp[n, N - n]
    rows[s, r, END] = end
    rows[s, r, TEMPO] = _tempo(tubes, s, arg, rows[s, r, ARRIVE])
    rows[s, r, ALPHA] = rows[s, r, ENTRY] + V[arg] + _interp(model.log_sf[s], model.age_step, age)


@njit(cache=True, nogil=True)
def _incoming(model, beam, t_now, t_prev, started):  # pragma: no cover
    """The log mass entering every slot at ``t_now`` (from the previous sample's rows)."""
    alive, rows, incoming = beam.alive, beam.rows, beam.incoming
    T, R = alive.shape
    for s in range(T):
        if model.first[s]:
            incoming[s] = -np.inf if started else 0.0
            continue
        p = s - 1
        best = -np.inf
        for r in range(R):
            if alive[p, r]:
                st = rows[p, r, START]
                v = rows[p, r, ENTRY] + rows[p, r, END] + _log_leave(model.log_sf[p], model.age_step, t_prev - st,
                                                                     t_now - st)
                if v > best:
                    best = v
        if best == -np.inf:
            incoming[s] = best
            continue
        acc = 0.0
        for r in range(R):
            if alive[p, r]:
                st = rows[p, r, START]
                v = rows[p, r, ENTRY] + rows[p, r, END] + _log_leave(model.log_sf[p], model.age_step, t_prev - st,
                                                                     t_now - st)
                acc += math.exp(v - best)
        incoming[s] = best + math.log(acc)


@njit(cache=True, nogil=True)
def _local(tubes, s, x, slots, scratch, G):  # pragma: no cover
    """The slot's log densities ``G (n_max,)`` at the observation ``x``; leaves the deltas and the
    Mahalanobis terms of :func:`pft._kernels._local_terms` in ``scratch``."""
    d = tubes.mean.shape[1]
    _kernels._local_terms(tubes, s, x, slots, scratch)
    ln = tubes.log_norm[s]
    for n in range(tubes.lengths[s]):
        G[n] = ln[n] - 0.5 * scratch[d + 1, n]


@njit(cache=True, nogil=True)
def _conditioned(tubes, s, scratch, offset, Gc):  # pragma: no cover
    """``Gc (n_max,)``: the slot's log densities at the sample with the tube's mean positions moved by
    ``w_n · offset`` (``w_n`` from 1 at step 0 to 0 at the end), from what :func:`_local` left in
    ``scratch``: δ' = δ − w_n·offset on the position channels, ``δ'ᵀIδ' = δᵀIδ + Σ I_ij (δ'_iδ'_j − δ_iδ_j)``."""
    d, nd = tubes.mean.shape[1], tubes.n_dims
    N = tubes.lengths[s]
    inv, ln = tubes.inv_packed[s], tubes.log_norm[s]
    delta, maha = scratch[:d], scratch[d + 1]
    for n in range(N):
        w = 1.0 - n / max(N - 1, 1)
        m = maha[n]
        p = 0
        for i in range(d):
            a0 = delta[i, n]
            a1 = a0 - w * offset[i] if i < nd else a0
            for j in range(i, d):
                if i < nd:   # the packed upper triangle: a pair changes only through a position channel
                    b0 = delta[j, n]
                    b1 = b0 - w * offset[j] if j < nd else b0
                    m += inv[p, n] * (a1 * b1 - a0 * b0)
                p += 1
        Gc[n] = ln[n] - 0.5 * m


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
def _enter(tubes, model, beam, s, x, t_now):  # pragma: no cover
    """A new row of slot ``s`` starting at ``t_now`` with the mass entering it, scored on the tube as is."""
    r = _admit(s, beam.alive)
    beam.alive[s, r] = True
    rows = beam.rows
    rows[s, r, START], rows[s, r, ENTRY], rows[s, r, COUNT] = t_now, beam.incoming[s], 1.0
    rows[s, r, NSTAR], rows[s, r, ARRIVE] = -1.0, 0.0
    for i in range(tubes.n_dims):
        beam.offsets[s, r, i] = x[i] - tubes.mean[s, i, 0]
    _align(beam.G, tubes.lengths[s], True, beam.cols[s, r], 0.0, tubes.time_a[s], tubes.time_b[s],
           tubes.log_t_std[s], beam.lj, beam.lp)
    _score(tubes, model, s, r, 0.0, tubes.lengths[s], rows, beam.cols, beam.lp)
    _cap(s, beam.alive, rows)


@njit(cache=True, nogil=True)
def step(tubes, model, beam, x, slots, t_now, t_prev, started):  # pragma: no cover
    """One sample ``x`` (the observation minus origin, :func:`pft._kernels.observe`) and its discrete
    ``slots`` at ``t_now`` seconds (``t_prev`` the previous sample's, ``started`` False on the first):
    enter, advance, score, admit and bound the rows of every slot."""
    alive, rows = beam.alive, beam.rows
    T, R = alive.shape
    _incoming(model, beam, t_now, t_prev, started)
    for s in range(T):
        any_alive = False
        for r in range(R):
            if alive[s, r] and t_now - rows[s, r, START] > model.upper[s]:
                alive[s, r] = False   # older than the duration's upper quantile
            any_alive = any_alive or alive[s, r]
        if not any_alive and beam.incoming[s] == -np.inf:
            continue
        N = tubes.lengths[s]
        dt = t_now - t_prev if started else model.step_dt[s]
        if beam.incoming[s] > -np.inf:   # only a row's first column (:func:`_enter`) reads lj
            _jumps(dt, model.step_dt[s], beam.lj)
        _paces(tubes.time_b[s], tubes.time_a[s], N, dt, model.step_dt[s], beam.lp)
        _local(tubes, s, x, slots, beam.scratch, beam.G)
        for r in range(R):
            if alive[s, r]:
                age = t_now - rows[s, r, START]
                _conditioned(tubes, s, beam.scratch, beam.offsets[s, r], beam.Gc)
                _align(beam.Gc, N, False, beam.cols[s, r], age / rows[s, r, TEMPO], tubes.time_a[s], tubes.time_b[s],
                       tubes.log_t_std[s], beam.lj, beam.lp)
                rows[s, r, COUNT] += 1.0
                _score(tubes, model, s, r, age, N, rows, beam.cols, beam.lp)
        if beam.incoming[s] > -np.inf:
            _enter(tubes, model, beam, s, x, t_now)


@njit(cache=True, nogil=True)
def summarize(tubes, model, beam, t_now, out):  # pragma: no cover
    """Per slot into ``out (T, 4)``: log mass (logsumexp of alpha), and under the rows' posterior
    the progress (n* + 1)/N, the expected remaining seconds and the mean log density per sample."""
    alive, rows = beam.alive, beam.rows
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
                z += w
                prog += w * (rows[s, r, NSTAR] + 1.0) / tubes.lengths[s]
                rem += w * _interp(model.remaining[s], model.age_step, t_now - rows[s, r, START])
                fit += w * rows[s, r, LAM] / rows[s, r, COUNT]
        out[s, 0], out[s, 1], out[s, 2], out[s, 3] = best + math.log(z), prog / z, rem / z, fit / z
