"""Segment likelihoods (Alg. 6.2) and auto-segmentation by recognition optimization (Alg. 6.6).

:class:`SegmentScorer` runs the online recognizer (Alg. 5.1) on a segment of
a trial that starts at sample ``a``, with the tubes generated in the state
``T(a)``: ``LL_ℓ(t)`` for ``t = a, a+1, …``. The recognizer is online, so
``LL_ℓ(t)`` does not depend on where the segment ends; the scorer caches one
run per (start, label) and the optimizer re-uses it for every candidate end.

UPDATEUSINGRECOGOPTIMIZATION minimizes ``J(K) = −Σ_t LL_q(t)``, the log
likelihoods of the plan's activity sequence ``q`` over the segments ``K``
cuts the trial into, with Nelder–Mead (``scipy.optimize.minimize``) over the
free keyframes (keyframes are rounded to samples; orderings that are not
strictly increasing cost a penalty). Documented deviations: J sums the
mean log densities without the priors of sec. 5.3 — the progress prior
``log(n*/N)`` charges the first samples of every segment (n* ≈ 0) and so
pushes every keyframe late into the next activity — and relative to each
tube's mean log-normalizer ``G`` — else the still samples at a boundary go
to whichever adjacent tube is narrower, because it is narrower (the keyframe
errors are in benchmarks/results/plan-segmentation.md) — and the confidence
(line 7) is ``γ = exp(mean_t(LL_q(t) − max_ℓ LL_ℓ(t)))``, the per-sample
geometric mean of the thesis' ratio ``exp Σ LL_q / exp Σ max_ℓ LL``, so the
same threshold serves trials of any length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..recognize import Recognizer
from ..trajectory import State, Trajectory
from .keyframes import bounds, check_keyframes

if TYPE_CHECKING:
    from ..library import TaskLibrary

NO_TUBE = -1e6        # log likelihood of a label whose tube cannot be generated in a state
PENALTY = 1e12        # J of keyframes that are out of order or out of the trial
SIMPLEX_FRACTION = 0.5  # initial simplex step: this fraction of the mean segment length


def compatible_labels(library: "TaskLibrary", traj: Trajectory) -> list[str]:
    """Activities of ``library`` whose points, dimensions and orientation fit ``traj``."""
    out = []
    for entry in library.activities():
        f = entry.features
        if (entry.tubes and f.n_dims == traj.n_dims and f.has_orientation == traj.has_orientation
                and all(n in traj.names for n in f.point_names)):
            out.append(entry.label)
    return out


class SegmentScorer:
    """Online log likelihoods of segments of one trial, cached per (start sample, label).

    Parameters
    ----------
    library : TaskLibrary
    traj : Trajectory, the trial
    labels : sequence of str, the activities scored (with the library's training counts as priors)
    """

    def __init__(self, library: "TaskLibrary", traj: Trajectory, labels: Sequence[str]) -> None:
        self.library = library
        self.traj = traj
        self.labels = list(labels)
        counts = library.counts()
        total = float(sum(counts[lb] for lb in self.labels)) or 1.0
        self._log_prior = {lb: float(np.log(counts[lb] / total)) for lb in self.labels}
        self._states: dict[int, State] = {}
        self._cache: dict[tuple[int, str], np.ndarray] = {}   # (start, label) -> (3, n) LL with/without priors, n*
        self._steps: dict[tuple[int, str], int] = {}          # (start, label) -> tube steps N

    def _state(self, i: int) -> State:
        s = self._states.get(i)
        if s is None:
            s = self._states[i] = self.traj.state(i)
        return s

    def _run(self, start: int, label: str, stop: int) -> np.ndarray:
        """Cached ``(3, n)`` array: the full ``LL_label(t)``, the same without the priors and
        relative to the tube's mean log-normalizer (the term J sums, see the module docstring), and n*."""
        have = self._cache.get((start, label))
        if have is not None and have.shape[1] >= stop - start:
            return have[:, : stop - start]
        try:
            tube = self.library[label].tube_for(self._state(start))
        except ValueError:   # a degenerate environment for this task: it cannot be what happens here
            out = np.full((3, stop - start), NO_TUBE)
            out[2] = 0.0
            self._steps[(start, label)] = 1
        else:
            rec = Recognizer.from_tubes({label: tube}, rule="thesis")
            out = np.empty((3, stop - start))
            self._steps[(start, label)] = tube.n_steps
            for j, t in enumerate(range(start, stop)):
                res = rec.update(self._state(t))
                out[0, j] = res.loglik[label]
                out[1, j] = res.loglik[label] - np.log(res.progress[label])  # one tube: no count prior
                out[2, j] = res.n_star[0]
            out[0] += self._log_prior[label]
            out[1] -= tube.log_norm.mean()
        self._cache[(start, label)] = out
        return out

    def loglik(self, start: int, label: str, stop: int | None = None, *, priors: bool = True) -> np.ndarray:
        """``LL_label(t)`` for ``t = start .. stop − 1`` (default: to the end of the trial), shape (stop − start,).

        ``priors=False``: the mean log density alone (no count and progress priors of sec. 5.3), less the
        mean log-normalizer ``G`` of the label's tube.
        """
        stop = self.traj.n_steps if stop is None else stop
        return self._run(start, label, stop)[0 if priors else 1]

    @property
    def log_priors(self) -> np.ndarray:
        """``log(#ℓ/#all) (n_labels,)`` over the scored labels, in their order."""
        return np.array([self._log_prior[lb] for lb in self.labels])

    def segment_matched(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """``n* (stop − start, n_labels)`` int64 of every label on the segment, and the tubes' steps ``(n_labels,)``."""
        n_star = np.stack([self._run(start, lb, stop)[2] for lb in self.labels], axis=1).astype(np.int64)
        return n_star, np.array([self._steps[(start, lb)] for lb in self.labels], dtype=np.int64)

    def segment_logliks(self, start: int, stop: int) -> np.ndarray:
        """``LL (stop − start, n_labels)`` of every label on the segment ``start .. stop − 1``."""
        return np.stack([self.loglik(start, lb, stop) for lb in self.labels], axis=1)

    def sequence_loglik(self, keyframes: np.ndarray, sequence: Sequence[str], *, priors: bool = True) -> np.ndarray:
        """``LL_q(t)`` for every sample, the segments cut at ``keyframes`` labelled by ``sequence``."""
        b = bounds(keyframes, self.traj.n_steps)
        b[-1] += 1   # the last segment takes the last sample
        return np.concatenate([self.loglik(int(b[i]), sequence[i], int(b[i + 1]), priors=priors)
                               for i in range(len(sequence))])

    def best_loglik(self, keyframes: np.ndarray) -> np.ndarray:
        """``max_ℓ LL_ℓ(t)`` for every sample, each segment's tubes generated at its start."""
        b = bounds(keyframes, self.traj.n_steps)
        b[-1] += 1
        return np.concatenate([self.segment_logliks(int(b[i]), int(b[i + 1])).max(axis=1)
                               for i in range(len(b) - 1)])


@dataclass(frozen=True)
class OptimizationResult:
    """Keyframes found by :func:`update_using_recognition_optimization`, their confidence γ and the J evaluations."""

    keyframes: np.ndarray
    confidence: float
    n_evaluations: int


def confidence(scorer: SegmentScorer, keyframes: np.ndarray, sequence: Sequence[str]) -> float:
    """γ of Alg. 6.6 line 7 (per-sample geometric mean, see the module docstring)."""
    diff = scorer.sequence_loglik(keyframes, sequence) - scorer.best_loglik(keyframes)
    return float(np.exp(np.mean(diff)))


def update_using_recognition_optimization(scorer: SegmentScorer, sequence: Sequence[str],
                                          keyframes: Sequence[int] | np.ndarray, *,
                                          free: np.ndarray | None = None, max_evaluations: int | None = None,
                                          ) -> OptimizationResult:
    """UPDATEUSINGRECOGOPTIMIZATION (Alg. 6.6): Nelder–Mead on ``J(K) = −Σ_t LL_q(t)``.

    Parameters
    ----------
    scorer : SegmentScorer, over the trial and the labels of ``sequence``
    sequence : sequence of str, M activity labels
    keyframes : sequence of int, shape (M − 1,), the initial guess
    free : ndarray of bool, shape (M − 1,), optional; the keyframes to optimize (default all),
        the others are held fixed
    max_evaluations : int, optional cap on evaluations of J (default 100 per free keyframe)
    """
    from scipy.optimize import minimize

    n = scorer.traj.n_steps
    K0 = check_keyframes(keyframes, n)
    if len(K0) != len(sequence) - 1:
        raise ValueError(f"keyframes: a plan of {len(sequence)} activities needs {len(sequence) - 1} keyframes, "
                         f"got {len(K0)}")
    free = np.ones(len(K0), dtype=bool) if free is None else np.asarray(free, dtype=bool)
    idx = np.flatnonzero(free)
    if idx.size == 0:
        return OptimizationResult(K0, confidence(scorer, K0, sequence), 0)
    count = [0]

    def full(x: np.ndarray) -> np.ndarray:
        K = K0.copy()
        K[idx] = np.rint(x).astype(np.int64)
        return K

    def J(x: np.ndarray) -> float:
        count[0] += 1
        K = full(x)
        b = bounds(K, n)
        gaps = np.diff(b)
        if np.any(gaps[:-1] < 1) or gaps[-1] < 1:
            return PENALTY * (1.0 + float(np.sum(np.maximum(1 - gaps, 0))))
        return -float(np.sum(scorer.sequence_loglik(K, sequence, priors=False)))

    step = max(2.0, SIMPLEX_FRACTION * n / len(sequence))
    x0 = K0[idx].astype(float)
    simplex = np.vstack([x0] + [x0 + step * np.eye(len(idx))[j] * (1 if j % 2 else -1) for j in range(len(idx))])
    cap = max_evaluations if max_evaluations is not None else 100 * len(idx)
    res = minimize(J, x0, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 0.5, "fatol": 1e-3, "maxfev": cap})
    K = full(res.x)
    if J(res.x) >= PENALTY:   # never leave the trial cut out of order
        K = K0
    return OptimizationResult(K, confidence(scorer, K, sequence), count[0])
