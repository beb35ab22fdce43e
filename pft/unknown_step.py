"""The calibrated open-set rule (:mod:`pft.open_set`, rule ``"pft"``) inside the recognizer's compiled update.

With that rule the recognizer calls :func:`step` in place of :func:`pft._kernels.step`: one compiled call
advances the tubes and then scores "unknown" from the new DTW columns (best cells, rest cells, the channel
groups' smoothed evidence and each task's bars), so an update crosses into compiled code once, as with
the thesis' rule. A call pays for each array it is passed (numba unboxes every argument), so the rule's
arrays are few: :class:`Rule` packs them when the recognizer is set up and :func:`bind` fixes them with
the step's. The computation is :mod:`pft.open_set`'s and :mod:`pft.channel_evidence`'s own functions;
``tests/test_open_set_channels.py`` (``test_the_compiled_rule_is_the_rule_of_its_parts``) holds this step
to them.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from numba import njit

from . import _kernels, channel_evidence, open_set
from .tube import FlowTube


class Rule(NamedTuple):
    """The calibrated rule's arrays for ``T`` tasks and ``G`` channel groups (0 when no task has channel
    bars), packed into two (:func:`views` unpacks them): ``data`` float64, one after the other,

    - ``log_progress (T, n_max)``: log((n + 1)/N), −inf past each tube's end;
    - ``norm (T, G, n_max)`` and ``prec (T, G, n_max, g_max, g_max)``: the groups' Gaussian log normalizers
      and precisions (:class:`pft.channel_evidence.Evidence`);
    - ``bars (T, 1 + G, n_bins)``: the score's thresholds, then each group's (−inf: none);
    - ``evidence (2, T, G)``: the groups' evidence now and smoothed;
    - ``work (2T + 2,)``: each task's score and least group margin, the last sample's elapsed seconds, and
      last ll_unknown (so ``data[-1]``);

    ``meta`` int64: ``T, n_max, G, g_max, n_bins`` and the orientation group (−1: none), then ``groups
    (G, g_max + 2)`` (each group's size, discrete channel or −1, channels) and ``cells (2, T)`` (each task's
    best cell and its progress bin)."""

    data: np.ndarray
    meta: np.ndarray
    time_constant: float   # seconds: the evidence's exponential mean
    rest_cell: bool        # :data:`pft.open_set.REST_CELL`: at rest, a tube matched far enough is scored at its last cell


def rule(tau: float, calibrations: Sequence[open_set.Calibration | None], log_count: np.ndarray,
         stack: _kernels.TubeStack, tubes: Sequence[FlowTube]) -> Rule:
    """The arrays of the calibrated rule for tasks with ``calibrations`` (None: the thesis' test at τ),
    class priors ``log_count (T,)``, on the recognizer's ``stack`` of ``tubes``."""
    table = open_set._table(tau, calibrations, log_count)
    T, n_bins = table.shape
    ev = channel_evidence.evidence(tubes)
    bars = np.full((T, len(ev.names), n_bins), -np.inf)
    for i, c in enumerate(calibrations):
        for g, name in enumerate(ev.names):
            if c is not None and name in c.channels:
                bars[i, g] = open_set.resampled(c.channels[name], n_bins)
    used = slice(None) if np.any(np.isfinite(bars)) else slice(0)   # no channel bars: no evidence to compute
    groups = np.column_stack([ev.size, ev.discrete, ev.index])[used]
    G, n_max, g_max = len(groups), stack.mean.shape[2], ev.index.shape[1]
    data = [open_set.log_progress(stack.lengths), ev.norm[:, used], ev.prec[:, used],
            np.concatenate([table[:, None], bars[:, used]], 1), np.zeros((2, T, G)), np.zeros(2 * T + 2)]
    meta = [np.array([T, n_max, G, g_max, n_bins, ev.quaternion if G else -1]), groups, np.zeros((2, T))]
    return Rule(np.concatenate([np.ravel(a) for a in data]).astype(float),
                np.concatenate([np.ravel(a) for a in meta]).astype(np.int64), open_set.TIME_CONSTANT,
                bool(open_set.REST_CELL))


@njit(cache=True, nogil=True)
def views(data, meta):  # pragma: no cover
    """The arrays :class:`Rule` packs: ``(log_progress, norm, prec, bars, evidence, work, groups, cells,
    quaternion)``, views of ``data`` and ``meta``."""
    T, n_max, G, g, n_bins = meta[0], meta[1], meta[2], meta[3], meta[4]
    sizes = (T * n_max, T * G * n_max, T * G * n_max * g * g, T * (1 + G) * n_bins, 2 * T * G)
    o = 0
    log_progress = data[o:o + sizes[0]].reshape((T, n_max))
    o += sizes[0]
    norm = data[o:o + sizes[1]].reshape((T, G, n_max))
    o += sizes[1]
    prec = data[o:o + sizes[2]].reshape((T, G, n_max, g, g))
    o += sizes[2]
    bars = data[o:o + sizes[3]].reshape((T, 1 + G, n_bins))
    o += sizes[3]
    evidence = data[o:o + sizes[4]].reshape((2, T, G))
    work = data[o + sizes[4]:]
    groups = meta[6:6 + G * (g + 2)].reshape((G, g + 2))
    cells = meta[6 + G * (g + 2):].reshape((2, T))
    return log_progress, norm, prec, bars, evidence, work, groups, cells, meta[5]


@njit(cache=True)
def step(data, meta, time_constant, rest_cell, origin, n_dims,
         k_pose, n_continuous, velocity, orientation, d_values, d_count, d_offset, min_dt, max_speed, velocity_time,
         mean, inv_packed, log_norm, time_a, time_b, log_t_std, lengths, log_count, dist_w, d_logp, d_sq, prior, back,
         by_path, pace, rest_speed, rest_time, rest_from, x, slots, counters, hist_t, hist_p, acc, scratch, furthest,
         front, motion, P, Q, values, t, elapsed, n_star, ll):  # pragma: no cover
    """:func:`pft._kernels.step` (its arguments from ``origin`` on, ``k_pose`` its ``k``, the first quaternion
    channel of the observation and of :class:`pft.channel_evidence.Evidence` alike), then ``data[-1]`` =
    ll_unknown of the calibrated rule (:mod:`pft.open_set`): each task scored at its best cell at or after n*
    (with ``rest_cell``, its last cell while the hand rests after moving), its channel groups' evidence there smoothed, both
    against its bars at the cell's progress. The arguments before ``origin`` are :class:`Rule`'s. Returns the
    step's index of the largest ll, or −1 (nothing changed)."""
    top = _kernels.step(origin, n_dims, k_pose, n_continuous, velocity, orientation, d_values, d_count, d_offset,
                        min_dt, max_speed, velocity_time, mean, inv_packed, log_norm, time_a, time_b, log_t_std,
                        lengths, log_count, dist_w, d_logp, d_sq, prior, back, by_path, pace, rest_speed, rest_time,
                        rest_from, x, slots, counters, hist_t, hist_p, acc, scratch, furthest, front, motion, P, Q,
                        values, t, elapsed, n_star, ll)
    if top < 0:
        return top
    T = ll.shape[0]
    log_progress, norm, prec, bars, evidence, work, groups, cells, quaternion = views(data, meta)
    columns = acc[(counters[_kernels.COLUMNS] + 1) % 2]
    cell, bins, score = cells[0], cells[1], work[:T]
    open_set.best_cells(columns, log_progress, n_star, score, cell)
    if rest_cell:
        open_set.rest_cells(columns, lengths, n_star, motion, n_dims, rest_speed, rest_from, score, cell)
    G = groups.shape[0]
    if G:
        channel_evidence.local(groups[:, 2:], groups[:, 0], groups[:, 1], prec, norm, quaternion, k_pose, mean,
                               d_logp, x, slots, cell, evidence[0])
        channel_evidence.smooth(evidence[0], evidence[1], elapsed, work[2 * T:2 * T + 1], time_constant)
    channel = work[T:2 * T]
    open_set.progress_bins(cell, lengths, bars.shape[2], bins)
    state = evidence[1]
    for i in range(T):
        m = np.inf
        for g in range(G):
            m = min(m, state[i, g] - bars[i, 1 + g, bins[i]])
        channel[i] = m
    work[2 * T + 1] = open_set.unknown_of(ll, score, bars[:, 0], bins, channel)
    return top


_RULE = Rule._fields


def bind(r: Rule, tubes: _kernels.TubeStack, ep: _kernels.Episode, values: np.ndarray, n_star: np.ndarray,
         ll: np.ndarray):
    """:func:`step` bound to ``r`` and, as :func:`pft._kernels.bind_step`, to ``tubes`` and ``ep``: called as
    ``entry(P, Q, values, t, elapsed, n_star, ll)``; ll_unknown is then ``r.data[-1]``."""
    return _kernels.bind_step(tubes, ep, values, n_star, ll, kernel=step, lead=tuple(getattr(r, n) for n in _RULE))
