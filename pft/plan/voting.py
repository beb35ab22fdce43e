"""Determining a plan's activity sequence from its keyframe trials (thesis sec. 6.1, Alg. 6.2, Fig. 6-3).

RECOGNIZETASKSUSINGKEYFRAMETRIALS runs the online recognizer on every
segment of every keyframe trial, with tubes generated in the state at the
segment's start (:class:`~pft.plan.optimize.SegmentScorer`), giving
``LL_ℓ(t)`` for every library activity and for ``"unknown"``
(``τ − max_ℓ LL_ℓ``, as in :class:`pft.Recognizer`). VOTEACTIVITYSEQUENCE:
in each segment, the fraction of samples at which each label has the
highest log likelihood; the fractions are averaged over the trials and the
label with the most votes is the segment's activity.

Two documented deviations, both calibrated on the 2-D plan world:

- Only the last :data:`VOTE_TAIL` of each segment's samples vote. The
  recognizer's log likelihood is a mean along the DTW path, and every
  activity's tube starts at the effector, so early in a segment all
  activities fit about equally and their votes are noise; the evidence is
  complete at the segment's end.
- τ for plans is :data:`PLAN_TAU` (= −6): a segment sample is "unknown"
  when the best activity's log likelihood is below τ/2 = −3, i.e. the
  motion stayed about two tube standard deviations off every known
  activity. The recognizer's τ = −1000 would let any wrong but nearby
  activity win. On that world right activities end their segments above
  τ/2 and wrong ones below it. The value is for planar position tubes (2
  channels); τ is scaled by ``n_channels / 2`` for other layouts (velocity
  channels: 4 in the plane).

``rule="calibrated"`` scores "unknown" by the activities' own open-set tests
instead (:mod:`pft.open_set`, as the recognizer does). The constant stays the
default: over 5 seeds and both plans (``python -m benchmarks.plan_vote_rules``)
the two vote the same sequences at the generator's noise and at twice it, and
the constant one segment more right when the plan trials are noisier than the
library's demonstrations (their segments fail the calibrated tests and are
voted "unknown").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .. import open_set
from ..library import UNKNOWN
from ..trajectory import Trajectory
from .keyframes import bounds, keyframes_of
from .optimize import SegmentScorer, compatible_labels

if TYPE_CHECKING:
    from ..library import TaskLibrary

PLAN_TAU = -6.0
VOTE_RULES = ("constant", "calibrated")
VOTE_TAIL = 0.1


@dataclass(frozen=True)
class Vote:
    """The voted activity sequence.

    Attributes
    ----------
    sequence : tuple of str, one label (or ``"unknown"``) per segment
    labels : tuple of str, the candidate labels, ``"unknown"`` last
    fractions : ndarray of shape (n_segments, n_labels + 1), mean fraction of each segment's
        samples at which each label was the most likely (rows sum to 1)
    """

    sequence: tuple[str, ...]
    labels: tuple[str, ...]
    fractions: np.ndarray

    def table(self) -> str:
        """The votes as text, one row per segment (Fig. 6-3)."""
        head = f"{'segment':8} " + " ".join(f"{lb[:12]:>12}" for lb in self.labels) + "  -> voted"
        rows = [head]
        for i, (row, q) in enumerate(zip(self.fractions, self.sequence)):
            rows.append(f"{i:<8} " + " ".join(f"{100 * f:11.0f}%" for f in row) + f"  -> {q}")
        return "\n".join(rows)


def _channels(library: "TaskLibrary", labels: Sequence[str]) -> int:
    """Channels of the activities' tubes (all tubes of a recognizer share one layout)."""
    for lb in labels:
        entry = library[lb]
        if entry.tubes:
            return entry.tubes[0].n_channels
    return 2


def _calibrated_unknown(scorer: SegmentScorer, calibrations: list, LL: np.ndarray, a: int, b: int) -> np.ndarray:
    """``ll_unknown (n,)`` of the recognizer's calibrated rule (:mod:`pft.open_set`) at every sample of a segment."""
    n_star, lengths = scorer.segment_matched(a, b)
    rule = open_set.unknown_rule("pft", PLAN_TAU, calibrations, scorer.log_priors, lengths)
    return np.array([rule(np.ascontiguousarray(LL[t]), np.ascontiguousarray(n_star[t])) for t in range(len(LL))])


def segment_logliks(library: "TaskLibrary", traj: Trajectory, keyframes: np.ndarray, labels: Sequence[str],
                    *, tau: float = PLAN_TAU, rule: str = "constant") -> list[np.ndarray]:
    """RECOGNIZETASKSUSINGKEYFRAMETRIALS for one trial: per segment ``LL (n_samples, n_labels + 1)``,
    the last column ``"unknown"``. A segment covers ``k_i .. k_{i+1} − 1`` (the last one the final sample too).
    ``rule="calibrated"``: "unknown" by the activities' calibrated tests when they all have one."""
    if rule not in VOTE_RULES:
        raise ValueError(f"rule: expected one of {VOTE_RULES}, got {rule!r}")
    b = bounds(keyframes, traj.n_steps)
    b[-1] += 1
    out = []
    if not labels:
        return [np.full((int(b[i + 1] - b[i]), 1), tau) for i in range(len(b) - 1)]
    scorer = SegmentScorer(library, traj, labels)
    calibrations = [library[lb].calibration for lb in labels]
    calibrated = rule == "calibrated" and all(c is not None for c in calibrations)
    # τ is calibrated on 2-channel (planar position) tubes; a log density over d channels is
    # about d/2 times as large, so the threshold scales with it (velocity channels double d)
    tau = tau * _channels(library, labels) / 2.0
    for i in range(len(b) - 1):
        LL = scorer.segment_logliks(int(b[i]), int(b[i + 1]))
        unknown = _calibrated_unknown(scorer, calibrations, LL, int(b[i]), int(b[i + 1])) if calibrated \
            else tau - LL.max(axis=1)
        out.append(np.column_stack([LL, unknown]))
    return out


def vote_sequence(library: "TaskLibrary", trials: Sequence[Trajectory], *, tau: float = PLAN_TAU,
                  keyframes: Sequence[np.ndarray] | None = None, rule: str = "constant") -> Vote:
    """Alg. 6.2 + VOTEACTIVITYSEQUENCE over keyframe trials.

    Parameters
    ----------
    library : TaskLibrary, its activities are the candidates
    trials : sequence of Trajectory, keyframe trials with the same number of segments
    tau : float, threshold of the unknown class
    keyframes : optional per-trial keyframes (default: each trial's ``D["key"]``)
    rule : ``"constant"`` (τ, above) or ``"calibrated"`` (the activities' open-set tests)

    Raises
    ------
    ValueError
        If ``trials`` is empty or the trials have different numbers of segments.
    """
    if not trials:
        raise ValueError("trials: at least one keyframe trial is needed to vote an activity sequence")
    ks = [keyframes_of(t) for t in trials] if keyframes is None else [np.asarray(k) for k in keyframes]
    n_seg = {len(k) + 1 for k in ks}
    if len(n_seg) != 1:
        counts = [len(k) + 1 for k in ks]
        raise ValueError(f"trials: keyframe trials must have the same number of segments, got {counts}")
    labels = compatible_labels(library, trials[0])
    fractions = np.zeros((n_seg.pop(), len(labels) + 1))
    for traj, k in zip(trials, ks):
        for i, LL in enumerate(segment_logliks(library, traj, k, labels, tau=tau, rule=rule)):
            LL = LL[int(np.floor((1.0 - VOTE_TAIL) * LL.shape[0])):]
            best = np.argmax(LL, axis=1)
            fractions[i] += np.bincount(best, minlength=LL.shape[1]) / LL.shape[0]
    fractions /= len(trials)
    names = tuple(labels) + (UNKNOWN,)
    return Vote(tuple(names[j] for j in np.argmax(fractions, axis=1)), names, fractions)
