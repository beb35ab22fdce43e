"""Open-set recognition: the "unknown" class (thesis sec. 5.3), calibrated per task.

The thesis scores "unknown" as ``ll_unknown = τ − max_ℓ ll_ℓ`` with a fixed
τ (−1000): "unknown" wins only when the best task's log likelihood falls
below τ/2, far below what an unrelated motion scores. Here each task learns
its own tests from its demonstrations instead (rule ``"pft"``), and a task
passes only when it passes all of them:

- **score** of task ℓ: its best DTW cell at or after the matched step,
  ``s_ℓ = max_{n ≥ n*_ℓ} S_n/L_n + log((n + 1)/N_ℓ)`` (:func:`best_cells`): the
  mean log density along the best path ending at tube step n plus the thesis'
  progress prior there. Not the recognizer's ll at n* alone: the elapsed time
  holds n* where the demonstrations were at that time
  (:mod:`pft.progress_prior`), so an execution faster than all of them (LASA's
  demonstration 0 of each shape) is matched behind its pose and scores tens
  of nats below its own path further on. Cells behind n* are not searched:
  there a motion's prefix fits some early part of almost any tube. While the
  hand rests after moving, a tube matched past the kernel's rest share is
  scored at its last cell (:func:`rest_cells`): a motion that stopped must
  have done all of its task;
- **channel groups** (:mod:`pft.channel_evidence`): position, velocity,
  orientation, the continuous channels and each discrete channel, each one's
  own log density at the best cell, smoothed over :data:`TIME_CONSTANT`.
  Sec. 5.3 judges the summed log density only, which dilutes a mismatch in one
  channel among all the others: a grasp seen by the reach tube differs from a
  reach in its gripper alone, a pour seen by the hold tube in the wrist tilt
  alone, and the sum loses less to that than a varied execution of the known
  task loses to its own deviations. A group's evidence keeps the mismatch
  whole (the gripper's categorical with its floor makes a closed gripper
  plainly improbable where the tube's demonstrations kept it open);
- **calibration** (at learn time, ``TaskLibrary.learn_activity`` with
  :func:`loo_run` and :func:`fit`): leave one demonstration out, build the
  tube of its own environment from the others, run the demonstration through
  the recognizer as it would be seen online, and collect the best cell's
  step, score and group evidence at every sample. For the score: a run's level in a bin of
  progress is its median score there; the bin's bar is the median over runs of the levels minus a
  margin that grows linearly with progress, from :data:`MARGIN_START` nats
  at the start to :data:`MARGIN_END` at the end. Early in a tube a foreign
  motion's prefix still fits, and only a bar close to the demonstrations'
  own level rejects it; at the end a new execution of the task has
  gathered all of its deviations (speed, end pose) into its mean, and it
  needs the room to stay known. For a group: a run's level in a bin is its
  lowest evidence there, and the bar is the :data:`CHANNEL_QUANTILE` of the
  levels over runs less :data:`CHANNEL_MARGIN`: several groups are tested at
  every sample, so each bar sits well below its runs (a Bonferroni-style room)
  and a task that passes its score test keeps passing (both lowered where they reject
  their own runs, below);
- **test**: task ℓ's margin is ``m_ℓ = min(s_ℓ − θ_ℓ(b), min_g e_ℓg − θ_ℓg(b))``,
  b the bin of its best cell's progress ``(n_ℓ + 1)/N_ℓ``, e its smoothed group evidence;
- **unknown**: ``ll_unknown = max_ℓ ll_ℓ − max_ℓ m_ℓ``, so "unknown" beats
  the best task exactly when every task fails a test of its own.

A task without a calibration (a plan, a library file written before
calibrations, fewer than :data:`MIN_DEMOS` demonstrations, whose
leave-one-out tubes say too little about a new execution) is tested as the thesis does:
``θ_ℓ = τ/2 − log(#ℓ/#all)`` in every bin; a calibration written before the
channel bars tests the score alone. When no task has one, rule
``"pft"`` is the thesis' rule; ``rule="thesis"`` forces it.

Choosing the constants. The margins, :data:`N_BINS`, the channel constants, the time constant and
:data:`REST_CELL` were chosen on validation data that holds no test trial of
``pft bench open-set`` (:mod:`benchmarks.open_set_validation`): world2d
generated with seeds 1 and 2, world3d with seed 1 (the bench uses seed 0), and LASA's four
``Multi_Models`` shapes (the bench loads the 26 single ones), each task left
out of the library in turn, by the bench's three figures; :data:`RUN_SHARE`
and :data:`REJECTED_SHARE` also on world3d and world2d generated with seed 1
from six demonstrations a task, where they keep the held-out figures.
:data:`CHANNEL_MARGIN` and :data:`TIME_CONSTANT` are the grid's least short on
all of those sets together (of four tied, the one that keeps the quantile and the rest cell);
:data:`CHANNEL_QUANTILE` the least short again once the tubes' velocity floor and the recognizer's
band changed every score (``benchmarks/results/open-set-validation.md``, last section).

Few demonstrations. The bars above assume the leave-one-out runs are alike,
each within the margins of the median. With few demonstrations in random
scenes (six in ``tests/test_executor_e2e.py``) a new scene is often one the
other demonstrations do not cover: some runs score tens of nats below the
others for most of the motion, a new execution does so as often, the
median's bars reject it, and the offer it needs is withdrawn. So :func:`fit`
checks its bars against the runs they come from: when they reject more than
:data:`RUN_SHARE` of the runs (a run is rejected when it falls below a bar at
more than :data:`REJECTED_SHARE` of its samples), every bar is lowered to at
most the order statistic of the runs that a new execution exchangeable with
them falls below with probability at most :data:`RUN_SHARE`
(:func:`order_low`; of six runs, the lowest). On the validation data, bars
set that way for every task, or in every bin where some runs fall low, cost
the held-out figures: a varied run of a task and a foreign motion's prefix
overlap in score, and where the runs agree the median's bars are kept.

The default (:data:`DEFAULT_RULE`) stays sec. 5.3's rule: where every
trial is of a known task, this rule's "unknown" in some samples costs
the recognizer its earliness (the README's "unknown" section gives the
LASA figures), so it is chosen with ``rule="pft"``. Those samples are not
only a trial's first: a known trial's stretches below its own bars lie
across its motion, as deep as a held-out motion's at half of its samples, so
a hold or a smoothing of the margin over time, or bars wider early in an
episode, spare them only as far as they also spare the held-out motions
(the validation's ``known_unknown_samples``, :mod:`benchmarks.open_set_validation`). The score is what
fails, not the bars (:mod:`benchmarks.open_set_failures`): most of a known trial's false alarms are just
below the score's bar, where the held-out motions caught at half of their samples also sit; a
background ("filler") model, a time term or a gap to the second best task move along the same trade-off.
With the thesis' τ
"unknown" wins only far below what an unrelated motion scores. With
``rule="pft"`` the "unknown" sits the best task's margin ``m`` (a few nats)
below a passing task, so the decision (:func:`pft.decision.margin`) counts
"unknown" as a rival only when it wins: its own test is this module's.

The recognizer runs the rule inside its compiled update (:mod:`pft.unknown_step`),
so an update is one call into compiled code under either rule. The plan voter
(:mod:`pft.plan.voting`) keeps no DTW columns and calls :func:`unknown_rule`:
its tasks are scored at n*, at most their best cell's score, by the score test alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numba import njit

from . import channel_evidence
from ._kernels import bind
from .trajectory import Trajectory
from .tube import FlowTube

N_BINS = 20          # progress bins of a threshold curve
MARGIN_START = 0.0   # nats below the runs' median level at the start of the tube
MARGIN_END = 5.5     # nats below it at the end (linear in between)
RULES = ("pft", "thesis")
DEFAULT_RULE = "thesis"   # the calibrated rule on request: rule="pft"
MIN_DEMOS = 5    # demonstrations a task needs for a calibration
RUN_SHARE = 0.2   # of a task's own leave-one-out runs its bars may reject before they are set by order statistics
REJECTED_SHARE = 0.8   # a run is rejected when the bars reject more than this share of its samples
CHANNEL_MARGIN = 10.0   # nats below the low leave-one-out evidence of a channel group in a bin
CHANNEL_QUANTILE = 0.3   # that low: this quantile over the runs of each one's lowest evidence in the bin
TIME_CONSTANT = 0.1   # seconds: the channel evidence's exponential mean
REST_CELL = True       # while the hand rests, a tube matched past its rest share is scored at its last cell
BLOCK = 16   # tube steps best_cells tests at once for a better cell


@dataclass(frozen=True, eq=False)
class Calibration:
    """A task's open-set test: ``thresholds (n_bins,)`` on the score ``s`` (nats, the per-step mean log
    density plus the progress prior) by bin of matched progress ``(n* + 1)/N`` in 0..1, and per channel
    group (:mod:`pft.channel_evidence`) ``channels[name] (n_bins,)`` on that group's smoothed evidence (nats)."""

    thresholds: np.ndarray
    channels: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        th = np.asarray(self.thresholds, dtype=float)
        if th.ndim != 1 or th.size < 1 or not np.all(np.isfinite(th)):
            raise ValueError(f"thresholds: expected a non-empty 1-D array of finite values, got {self.thresholds!r}")
        object.__setattr__(self, "thresholds", th)
        if not isinstance(self.channels, Mapping):
            raise ValueError(f"channels: expected a mapping of group names to thresholds, got {self.channels!r}")
        chans = {}
        for name, bars in self.channels.items():
            bars = np.asarray(bars, dtype=float)
            if not isinstance(name, str) or bars.ndim != 1 or bars.size < 1 or not np.all(np.isfinite(bars)):
                raise ValueError(f"channels[{name!r}]: expected a non-empty 1-D array of finite thresholds, got {bars!r}")
            chans[name] = bars
        object.__setattr__(self, "channels", chans)

    def to_dict(self) -> dict[str, Any]:
        return {"thresholds": self.thresholds.tolist(), "channels": {k: v.tolist() for k, v in self.channels.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Calibration":
        if not isinstance(d, Mapping) or "thresholds" not in d:
            raise ValueError(f"calibration: expected a mapping with 'thresholds', got {d!r}")
        return cls(np.asarray(d["thresholds"], dtype=float), dict(d.get("channels", {})))


@njit(cache=True, nogil=True)
def progress_bins(n_star, lengths, n_bins, out):  # pragma: no cover
    """Bin of matched progress ``(n* + 1)/N`` of each entry of ``n_star`` into ``out`` (int64)."""
    for i in range(n_star.shape[0]):
        b = ((n_star[i] + 1) * n_bins) // lengths[i]
        out[i] = min(max(b, 0), n_bins - 1)


def fit(n_star: Sequence[np.ndarray], lengths: Sequence[int], scores: Sequence[np.ndarray],
        evidence: Sequence[Mapping[str, np.ndarray]] | None = None, *, n_bins: int = N_BINS,
        margin_start: float = MARGIN_START, margin_end: float = MARGIN_END,
        channel_margin: float = CHANNEL_MARGIN, channel_quantile: float = CHANNEL_QUANTILE,
        run_share: float = RUN_SHARE, rejected_share: float = REJECTED_SHARE) -> Calibration:
    """The test from leave-one-out runs: per run ``n_star (n,)`` best cells' steps, ``lengths`` its
    tube's steps, ``scores (n,)`` its scores ``s`` (nats) and optionally ``evidence`` its smoothed
    evidence ``(n,)`` (nats) by channel group. A run's level in a bin is the median of its scores there;
    a bin's threshold is the median over runs of the levels minus the margin at the bin's centre p,
    ``margin_start + (margin_end − margin_start) p``. A group's threshold in a bin is the
    ``channel_quantile`` over runs of each run's lowest evidence there, less ``channel_margin``. A bin no
    run reached takes the nearest reached bin's. When these bars reject more than ``run_share`` of the
    runs (a run rejected: below a bar at more than ``rejected_share`` of its samples), every bar is
    lowered to at most :func:`order_low` at ``run_share`` of the same per-run values (less the group margin)."""
    if not scores:
        raise ValueError("scores: at least one leave-one-out run is needed")
    bins = []
    for ns, N, s in zip(n_star, lengths, scores):
        if not np.all(np.isfinite(np.asarray(s, dtype=float))):
            raise ValueError("scores: a leave-one-out run has non-finite scores")
        b = np.empty(len(s), dtype=np.int64)
        progress_bins(np.asarray(ns, dtype=np.int64), np.full(len(s), int(N), dtype=np.int64), n_bins, b)
        bins.append(b)
    centre = (np.arange(n_bins) + 0.5) / n_bins
    margin = margin_start + (margin_end - margin_start) * centre
    level, nearest = _binned(bins, scores, n_bins, np.median, np.nanmedian)
    values = {"": [np.asarray(s, dtype=float) for s in scores]}
    bars = {"": level - margin[nearest]}
    for name in (evidence[0] if evidence else {}):
        values[name] = [np.asarray(e[name], dtype=float) for e in evidence]
        if not all(np.all(np.isfinite(r)) for r in values[name]):
            raise ValueError(f"evidence[{name!r}]: a leave-one-out run has non-finite evidence")
        bars[name] = _binned(bins, values[name], n_bins, np.min,
                             lambda a, axis: np.nanquantile(a, channel_quantile, axis=axis))[0] - channel_margin
    if _rejected(bins, values, bars, rejected_share) > run_share * len(bins):
        for name in bars:
            within, less = (np.median, 0.0) if name == "" else (np.min, channel_margin)
            low = _binned(bins, values[name], n_bins, within, lambda a, axis: order_low(a, run_share))[0]
            bars[name] = np.minimum(bars[name], low - less)
    score_bars = bars.pop("")
    return Calibration(score_bars, bars)


def _rejected(bins: list[np.ndarray], values: Mapping[str, list[np.ndarray]], bars: Mapping[str, np.ndarray],
              rejected_share: float) -> int:
    """The runs that ``bars`` (by name, ``(n_bins,)``) reject: below one of them at more than
    ``rejected_share`` of the run's samples; ``values`` by name, per run ``(n,)``."""
    out = []
    for r, b in enumerate(bins):
        below = np.zeros(len(b), dtype=bool)
        for name, bar in bars.items():
            below |= values[name][r] < bar[b]
        out.append(np.mean(below) > rejected_share)
    return int(np.sum(out))


def order_low(values: np.ndarray, share: float) -> np.ndarray:
    """Per column of ``values (K, m)`` (NaN: no value) its k-th smallest of the K' finite values,
    ``k = max(1, ⌊share · (K' + 1)⌋)``: a new value exchangeable with them falls below it with
    probability ``k/(K' + 1)``, at most ``share`` once K' ≥ 1/share − 1 (a distribution-free prediction
    bound from the order statistics)."""
    ordered = np.sort(values, axis=0)   # NaN last
    finite = np.sum(np.isfinite(values), axis=0)
    k = np.maximum(1, np.floor(share * (finite + 1)).astype(np.int64))
    return ordered[np.minimum(k, np.maximum(finite, 1)) - 1, np.arange(values.shape[1])]


def _binned(bins: list[np.ndarray], values: Sequence[np.ndarray], n_bins: int, within: Callable,
            across: Callable) -> tuple[np.ndarray, np.ndarray]:
    """``across`` runs of ``within`` a run's ``values`` by bin ``(n_bins,)``, an empty bin the nearest reached
    one's, and that bin ``(n_bins,)``."""
    levels = np.full((len(values), n_bins), np.nan)
    for r, (b, v) in enumerate(zip(bins, values)):
        v = np.asarray(v, dtype=float)
        for i in np.unique(b):
            levels[r, i] = within(v[b == i])
    reached = np.flatnonzero(np.any(np.isfinite(levels), axis=0))
    nearest = reached[np.argmin(np.abs(np.arange(n_bins)[:, None] - reached[None, :]), axis=1)]
    return across(levels[:, nearest], axis=0), nearest


@njit(cache=True, nogil=True)
def best_cells(columns, log_progress, lo, score, step):  # pragma: no cover
    """Per task t the tube step n ≥ ``lo[t]`` maximizing the cell score ``S/L + log((n + 1)/N)`` of the
    DTW ``columns [D, S, L] (3, T, n_max)``, into ``step (T,)`` (int64) and its score into ``score (T,)``;
    ``log_progress (T, n_max)`` holds ``log((n + 1)/N)``, −inf on the padding (where L is 0 or any)."""
    S, L = columns[1], columns[2]
    # unsigned steps: numba then checks no negative index, and the block's test runs on vectors
    n_max, block = np.uint64(S.shape[1]), np.uint64(BLOCK)
    for t in range(S.shape[0]):
        best, arg = -np.inf, lo[t]
        s, c, lp = S[t], L[t], log_progress[t]
        a = np.uint64(lo[t])
        while a < n_max:
            b = min(a + block, n_max)
            # S/L + lp > best without a division (L > 0; padding gives NaN or +inf on the right), branch-free
            # over a block: a block rarely holds a better cell
            hit = False
            for n in range(a, b):
                hit |= s[n] > (best - lp[n]) * c[n]
            if hit:
                for n in range(a, b):
                    if s[n] > (best - lp[n]) * c[n]:
                        best, arg = s[n] / c[n] + lp[n], np.int64(n)
            a = b
        score[t], step[t] = best, arg


@njit(cache=True, nogil=True)
def rest_cells(columns, lengths, n_star, motion, n_dims, rest_speed, rest_from, score, step):  # pragma: no cover
    """While the hand rests after moving (the kernel's test, :func:`pft._kernels._at_rest`, on the smoothed
    velocity it keeps in ``motion``), a task whose n* has reached ``rest_from`` of its tube is scored at its
    last cell, ``S/L`` of step N − 1 into ``score``/``step``: a motion that stopped must have done all of it."""
    speed2 = 0.0
    for i in range(n_dims):
        speed2 += motion[i] * motion[i]
    if rest_speed <= 0.0 or motion[n_dims + 1] <= 0.0 or speed2 >= rest_speed * rest_speed:
        return
    for t in range(lengths.shape[0]):
        N = lengths[t]
        if n_star[t] >= rest_from * N:
            step[t], score[t] = N - 1, columns[1, t, N - 1] / columns[2, t, N - 1]


def log_progress(lengths: np.ndarray) -> np.ndarray:
    """``log((n + 1)/N) (T, n_max)`` of tubes of ``lengths (T,)`` steps, −inf past each tube's end."""
    lengths = np.asarray(lengths, dtype=np.int64)
    n = np.arange(int(lengths.max()))[None, :]
    with np.errstate(divide="ignore"):
        return np.where(n < lengths[:, None], np.log((n + 1) / lengths[:, None]), -np.inf)


@njit(cache=True, nogil=True)
def _calibrated(ll, score, step, lengths, table, bins, channel):  # pragma: no cover
    """:func:`unknown_of` with ``bins`` the progress bins of ``step`` in tubes of ``lengths`` steps."""
    progress_bins(step, lengths, table.shape[1], bins)
    return unknown_of(ll, score, table, bins, channel)


@njit(cache=True, nogil=True)
def unknown_of(ll, score, table, bins, channel):  # pragma: no cover
    """``max ll − max_ℓ min(score_ℓ − table[ℓ, bins_ℓ], channel_ℓ)``: above ``max ll`` exactly when every
    task fails its score's or a channel group's test (``channel (T,)`` its least group margin)."""
    best, margin = -np.inf, -np.inf
    for i in range(ll.shape[0]):
        best = max(best, ll[i])
        margin = max(margin, min(score[i] - table[i, bins[i]], channel[i]))
    if margin == -np.inf:   # every task impossible: unknown wins, not NaN
        return np.inf
    return best - margin


def unknown_rule(rule: str, tau: float, calibrations: Sequence[Calibration | None], log_count: np.ndarray,
                 lengths: np.ndarray) -> Callable[[np.ndarray, np.ndarray], float]:
    """The function ``(ll (T,), n_star (T,)) -> ll_unknown`` of ``rule`` for T tasks with class priors
    ``log_count (T,)`` and tube steps ``lengths (T,)``; ``calibrations`` one per task (None: thesis test).
    A task is scored at n*, ``ll − log_count``, by its score test alone: for a scorer that keeps no DTW
    columns (:mod:`pft.plan.voting`); the recognizer's own rule, with best cells, rest cells and channel
    groups, runs inside its compiled step (:mod:`pft.unknown_step`). It takes C-contiguous float64 ``ll``
    and int64 ``n_star`` unchecked."""
    check_rule(rule, tau)
    if rule == "thesis" or all(c is None for c in calibrations):
        # numpy's reduction costs more than T floats
        return lambda ll, n_star: tau - max(ll.tolist())
    table = _table(tau, calibrations, log_count)
    T = len(calibrations)
    offset = np.ascontiguousarray(log_count, dtype=float)
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    bins = np.empty(T, dtype=np.int64)
    passing = np.full(T, np.inf)
    entry = bind(_calibrated, (offset, offset, bins, lengths, table, bins, passing))
    return lambda ll, n_star: entry(ll, ll - offset, n_star, lengths, table, bins, passing)


def check_rule(rule: str, tau: float) -> None:
    """Raises ValueError naming ``rule`` or ``tau`` when the rule is not one of :data:`RULES` or τ is not finite."""
    if rule not in RULES:
        raise ValueError(f"rule: expected one of {RULES}, got {rule!r}")
    if not np.isfinite(tau):
        raise ValueError(f"tau: expected a finite threshold, got {tau}")


def _table(tau: float, calibrations: Sequence[Calibration | None], log_count: np.ndarray) -> np.ndarray:
    """The thresholds ``(T, n_bins)`` by task and bin; a task without a calibration takes the thesis' test."""
    n_bins = max(len(c.thresholds) for c in calibrations if c is not None)
    return np.array([np.full(n_bins, tau / 2.0 - log_count[i]) if c is None else resampled(c.thresholds, n_bins)
                     for i, c in enumerate(calibrations)])


def resampled(curve: np.ndarray, n_bins: int) -> np.ndarray:
    """A threshold curve ``(m,)`` over m progress bins at the centres of ``n_bins`` bins ``(n_bins,)``
    (linear between the curve's own centres, its end values beyond them)."""
    return np.interp((np.arange(n_bins) + 0.5) / n_bins, (np.arange(len(curve)) + 0.5) / len(curve), curve)


def loo_run(label: str, tube: FlowTube, demo: Trajectory, time_constant: float = TIME_CONSTANT,
            rest_cell: bool | None = None) -> tuple[np.ndarray, int, np.ndarray, dict[str, np.ndarray]]:
    """``demo`` through a recognizer of ``tube`` alone, as online: after each sample the step ``(n,)`` and
    score ``(n,)`` of its best cell at or after n* (:func:`best_cells`; at rest with ``rest_cell``,
    :func:`rest_cells`), the tube's steps N, and each channel
    group's evidence there ``(n,)`` smoothed over ``time_constant`` seconds (:mod:`pft.channel_evidence`)."""
    from .recognize import Recognizer   # the recognizer imports this module
    rec = Recognizer.from_tubes({label: tube}, rule="thesis")
    logp = log_progress(np.array([tube.n_steps]))
    ev = channel_evidence.evidence([tube])
    steps, scores = np.empty(demo.n_steps, dtype=np.int64), np.empty(demo.n_steps)
    value, state, last = np.empty((1, len(ev.names))), np.zeros((1, len(ev.names))), np.zeros(1)
    out = np.empty((demo.n_steps, len(ev.names)))
    for i, state_i in enumerate(demo.states()):
        res = rec.update(state_i)
        best_cells(rec.columns, logp, res.n_star, scores[i:i + 1], steps[i:i + 1])
        if REST_CELL if rest_cell is None else rest_cell:   # read at call time, as the online step reads it
            stack = rec._stack
            rest_cells(rec.columns, stack.lengths, res.n_star, rec._episode.motion, stack.n_dims, stack.rest_speed,
                       stack.rest_from, scores[i:i + 1], steps[i:i + 1])
        channel_evidence.local(ev.index, ev.size, ev.discrete, ev.prec, ev.norm, ev.quaternion, ev.k,
                               rec._stack.mean, rec._stack.d_logp, rec._episode.x, rec._episode.slots,
                               steps[i:i + 1], value)
        channel_evidence.smooth(value, state, res.t, last, time_constant)
        out[i] = state[0]
    return steps, tube.n_steps, scores, {name: out[:, g].copy() for g, name in enumerate(ev.names)}
