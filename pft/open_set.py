"""Open-set recognition: the "unknown" class (thesis sec. 5.3), calibrated per task.

The thesis scores "unknown" as ``ll_unknown = τ − max_ℓ ll_ℓ`` with a fixed
τ (−1000): "unknown" wins only when the best task's log likelihood falls
below τ/2, far below what an unrelated motion scores. Here each task learns
its own test from its demonstrations instead (rule ``"pft"``):

- **score** of task ℓ: its best DTW cell at or after the matched step,
  ``s_ℓ = max_{n ≥ n*_ℓ} S_n/L_n + log((n + 1)/N_ℓ)`` (:func:`best_cells`): the
  mean log density along the best path ending at tube step n plus the thesis'
  progress prior there. Not the recognizer's ll at n* alone: the elapsed time
  holds n* where the demonstrations were at that time
  (:mod:`pft.progress_prior`), so an execution faster than all of them (LASA's
  demonstration 0 of each shape) is matched behind its pose and scores tens
  of nats below its own path further on. Cells behind n* are not searched:
  there a motion's prefix fits some early part of almost any tube;
- **calibration** (at learn time, ``TaskLibrary.learn_activity`` with
  :func:`loo_run` and :func:`fit`): leave one demonstration out, build the
  tube of its own environment from the others, run the demonstration through
  the recognizer as it would be seen online, and collect the best cell's
  step and score at every sample. A run's level in a bin of progress is its median
  score there; the bin's bar is the median over runs of the levels minus a
  margin that grows linearly with progress, from :data:`MARGIN_START` nats
  at the start to :data:`MARGIN_END` at the end. Early in a tube a foreign
  motion's prefix still fits, and only a bar close to the demonstrations'
  own level rejects it; at the end a new execution of the task has
  gathered all of its deviations (speed, end pose) into its mean, and it
  needs the room to stay known;
- **test**: task ℓ passes when ``m_ℓ = s_ℓ − θ_ℓ(bin of (n_ℓ + 1)/N_ℓ) ≥ 0``, n_ℓ its best cell's step;
- **unknown**: ``ll_unknown = max_ℓ ll_ℓ − max_ℓ m_ℓ``, so "unknown" beats
  the best task exactly when every task fails its own test.

A task without a calibration (a plan, a library file written before
calibrations, fewer than :data:`MIN_DEMOS` demonstrations, whose
leave-one-out tubes say too little about a new execution) is tested as the thesis does:
``θ_ℓ = τ/2 − log(#ℓ/#all)`` in every bin. When no task has one, rule
``"pft"`` is the thesis' rule; ``rule="thesis"`` forces it.

Choosing the constants. :data:`MARGIN_START`, :data:`MARGIN_END` and
:data:`N_BINS` were chosen on validation data that holds no test trial of
``pft bench open-set`` (:mod:`benchmarks.open_set_validation`): world2d
generated with seeds 1 and 2, world3d with seed 1 (the bench uses seed 0), and LASA's four
``Multi_Models`` shapes (the bench loads the 26 single ones), each task left
out of the library in turn, by the bench's three figures.

The default (:data:`DEFAULT_RULE`) is still the thesis' rule: with few
demonstrations (six in ``tests/test_executor_e2e.py``, ``static-env --quick``)
the bar's median rests on few leave-one-out runs and a known execution can
fall below it mid-motion, so no offer is made. With ``rule="pft"`` the
"unknown" sits the best task's margin ``m`` (a few nats) below a passing
task, so the decision (:func:`pft.decision.margin`) counts "unknown" as a
rival only when it wins: its own test is this module's.

The plan voter (:mod:`pft.plan.voting`) keeps no DTW columns and calls the
rule without them: its tasks are scored at n*, at most their best cell's score.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numba import njit

from ._kernels import bind
from .trajectory import Trajectory
from .tube import FlowTube

N_BINS = 20          # progress bins of a threshold curve
MARGIN_START = 0.0   # nats below the runs' median level at the start of the tube
MARGIN_END = 5.5     # nats below it at the end (linear in between)
RULES = ("pft", "thesis")
DEFAULT_RULE = "thesis"
MIN_DEMOS = 5    # demonstrations a task needs for a calibration


@dataclass(frozen=True, eq=False)
class Calibration:
    """A task's open-set test: ``thresholds (n_bins,)`` on the score ``s`` (nats, the per-step mean log
    density plus the progress prior) by bin of matched progress ``(n* + 1)/N`` in 0..1."""

    thresholds: np.ndarray

    def __post_init__(self) -> None:
        th = np.asarray(self.thresholds, dtype=float)
        if th.ndim != 1 or th.size < 1 or not np.all(np.isfinite(th)):
            raise ValueError(f"thresholds: expected a non-empty 1-D array of finite values, got {self.thresholds!r}")
        object.__setattr__(self, "thresholds", th)

    def to_dict(self) -> dict[str, Any]:
        return {"thresholds": self.thresholds.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Calibration":
        if not isinstance(d, Mapping) or "thresholds" not in d:
            raise ValueError(f"calibration: expected a mapping with 'thresholds', got {d!r}")
        return cls(np.asarray(d["thresholds"], dtype=float))


@njit(cache=True, nogil=True)
def progress_bins(n_star, lengths, n_bins, out):  # pragma: no cover
    """Bin of matched progress ``(n* + 1)/N`` of each entry of ``n_star`` into ``out`` (int64)."""
    for i in range(n_star.shape[0]):
        b = ((n_star[i] + 1) * n_bins) // lengths[i]
        out[i] = min(max(b, 0), n_bins - 1)


def fit(n_star: Sequence[np.ndarray], lengths: Sequence[int], scores: Sequence[np.ndarray], *,
        n_bins: int = N_BINS, margin_start: float = MARGIN_START, margin_end: float = MARGIN_END) -> Calibration:
    """The threshold curve from leave-one-out runs: per run ``n_star (n,)`` matched steps, ``lengths`` its
    tube's steps, ``scores (n,)`` its scores ``s`` (nats). A run's level in a bin is the median of its
    scores there; a bin's threshold is the median over runs of the levels minus the margin at the bin's
    centre p, ``margin_start + (margin_end − margin_start) p``; a bin no run reached takes the nearest
    reached bin's."""
    if not scores:
        raise ValueError("scores: at least one leave-one-out run is needed")
    levels = np.full((len(scores), n_bins), np.nan)
    for r, (ns, N, s) in enumerate(zip(n_star, lengths, scores)):
        s = np.asarray(s, dtype=float)
        if not np.all(np.isfinite(s)):
            raise ValueError("scores: a leave-one-out run has non-finite scores")
        b = np.empty(len(s), dtype=np.int64)
        progress_bins(np.asarray(ns, dtype=np.int64), np.full(len(s), int(N), dtype=np.int64), n_bins, b)
        for i in np.unique(b):
            levels[r, i] = np.median(s[b == i])
    reached = np.flatnonzero(np.any(np.isfinite(levels), axis=0))
    centre = (np.arange(n_bins) + 0.5) / n_bins
    bars = np.nanmedian(levels[:, reached], axis=0) - (margin_start + (margin_end - margin_start) * centre[reached])
    nearest = np.argmin(np.abs(np.arange(n_bins)[:, None] - reached[None, :]), axis=1)
    return Calibration(bars[nearest])


@njit(cache=True, nogil=True)
def best_cells(columns, log_progress, lo, score, step):  # pragma: no cover
    """Per task t the tube step n ≥ ``lo[t]`` maximizing the cell score ``S/L + log((n + 1)/N)`` of the
    DTW ``columns [D, S, L] (3, T, n_max)``, into ``step (T,)`` (int64) and its score into ``score (T,)``;
    ``log_progress (T, n_max)`` holds ``log((n + 1)/N)``, −inf on the padding."""
    S, L = columns[1], columns[2]
    for t in range(S.shape[0]):
        best, arg = -np.inf, lo[t]
        for n in range(lo[t], S.shape[1]):
            v = S[t, n] / L[t, n] + log_progress[t, n] if L[t, n] > 0.0 else -np.inf
            if v > best:
                best, arg = v, n
        score[t], step[t] = best, arg


def log_progress(lengths: np.ndarray) -> np.ndarray:
    """``log((n + 1)/N) (T, n_max)`` of tubes of ``lengths (T,)`` steps, −inf past each tube's end."""
    lengths = np.asarray(lengths, dtype=np.int64)
    n = np.arange(int(lengths.max()))[None, :]
    with np.errstate(divide="ignore"):
        return np.where(n < lengths[:, None], np.log((n + 1) / lengths[:, None]), -np.inf)


@njit(cache=True, nogil=True)
def _calibrated(ll, score, step, lengths, table, bins):  # pragma: no cover
    """``max ll − max_ℓ (score_ℓ − table[ℓ, bin of step_ℓ])``: above ``max ll`` exactly when every task fails."""
    progress_bins(step, lengths, table.shape[1], bins)
    best, margin = -np.inf, -np.inf
    for i in range(ll.shape[0]):
        best = max(best, ll[i])
        margin = max(margin, score[i] - table[i, bins[i]])
    if margin == -np.inf:   # every task impossible: unknown wins, not NaN
        return np.inf
    return best - margin


def unknown_rule(rule: str, tau: float, calibrations: Sequence[Calibration | None], log_count: np.ndarray,
                 lengths: np.ndarray) -> Callable[..., float]:
    """The function ``(ll (T,), n_star (T,), columns=None) -> ll_unknown`` of ``rule`` for T tasks with
    class priors ``log_count (T,)`` and tube steps ``lengths (T,)``; ``calibrations`` one per task (None:
    thesis test). With the DTW ``columns [D, S, L] (3, T, n_max)`` a task is scored at its best cell at
    or after n* (:func:`best_cells`); without (a scorer that keeps no columns), at n*: ``ll − log_count``. It takes
    C-contiguous float64 ``ll``, ``columns`` and int64 ``n_star`` unchecked (it runs once per update)."""
    if rule not in RULES:
        raise ValueError(f"rule: expected one of {RULES}, got {rule!r}")
    if not np.isfinite(tau):
        raise ValueError(f"tau: expected a finite threshold, got {tau}")
    if rule == "thesis" or all(c is None for c in calibrations):
        return lambda ll, n_star, columns=None: tau - max(ll.tolist())   # numpy's reduction costs more than T floats
    table = _table(tau, calibrations, log_count)
    offset = np.ascontiguousarray(log_count, dtype=float)
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    logp = log_progress(lengths)
    bins, step, score = np.empty(len(calibrations), dtype=np.int64), np.empty(len(calibrations), dtype=np.int64), \
        np.empty(len(calibrations))
    entry = bind(_calibrated, (offset, offset, bins, lengths, table, bins))
    cells = bind(best_cells, (np.empty((3, 1, 1)), logp, step, score, step))

    def unknown(ll: np.ndarray, n_star: np.ndarray, columns: np.ndarray | None = None) -> float:
        if columns is None:
            return entry(ll, ll - offset, n_star, lengths, table, bins)
        cells(columns, logp, n_star, score, step)
        return entry(ll, score, step, lengths, table, bins)
    return unknown


def _table(tau: float, calibrations: Sequence[Calibration | None], log_count: np.ndarray) -> np.ndarray:
    """The thresholds ``(T, n_bins)`` by task and bin; a task without a calibration takes the thesis' test."""
    n_bins = max(len(c.thresholds) for c in calibrations if c is not None)
    table = np.empty((len(calibrations), n_bins))
    for i, c in enumerate(calibrations):
        # a curve of another bin count is resampled at the bins' centres
        table[i] = tau / 2.0 - log_count[i] if c is None else \
            np.interp((np.arange(n_bins) + 0.5) / n_bins, (np.arange(len(c.thresholds)) + 0.5) / len(c.thresholds),
                      c.thresholds)
    return table


def loo_run(label: str, tube: FlowTube, demo: Trajectory) -> tuple[np.ndarray, int, np.ndarray]:
    """``demo`` through a recognizer of ``tube`` alone, as online: after each sample the step ``(n,)`` and
    score ``(n,)`` of its best cell at or after n* (:func:`best_cells`), and the tube's steps N."""
    from .recognize import Recognizer   # the recognizer imports this module
    rec = Recognizer.from_tubes({label: tube}, rule="thesis")
    logp = log_progress(np.array([tube.n_steps]))
    steps, scores = np.empty(demo.n_steps, dtype=np.int64), np.empty(demo.n_steps)
    for i, state in enumerate(demo.states()):
        res = rec.update(state)
        best_cells(rec.columns, logp, res.n_star, scores[i:i + 1], steps[i:i + 1])
    return steps, tube.n_steps, scores
