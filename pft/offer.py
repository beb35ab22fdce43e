"""When to offer to finish the task a teleoperator is performing: a confident label, held long enough.

An :class:`OfferPolicy` reads one recognition update at a time (the posterior over the tasks, each task's
progress, and, where the recognizer gives it, its *decision* that the best label is safe to act on) and says
when an offer starts and when it is withdrawn:

* a label is a *candidate* while it is the best, not ``unknown``, its posterior leads the second by at least
  ``margin`` (where the recognizer gives a decision, that decision instead), and its progress lies in
  ``[min_progress, max_progress]`` (an offer at 99 % leaves nothing to finish);
* the candidate becomes an *offer* once it has stayed one for ``hold_s`` seconds of sample time, so that a
  label that flickers for a few samples is never offered;
* an offer is withdrawn as soon as its label stops being a candidate; a new candidate starts its hold again.

The policy is pure: its caller (the executor service) publishes what :meth:`OfferPolicy.update` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.special import softmax

from .entry import UNKNOWN

DEFAULT_MARGIN = 0.5
DEFAULT_MIN_PROGRESS = 0.1
DEFAULT_MAX_PROGRESS = 0.95
DEFAULT_HOLD_S = 0.3


def posterior(loglik: Mapping[str, float]) -> dict[str, float]:
    """Probabilities of log likelihoods by label (a softmax; ``-inf`` → 0, all ``-inf`` → all 0)."""
    labels = list(loglik)
    values = np.array([loglik[k] for k in labels], dtype=float)
    if not np.isfinite(values).any():
        return {k: 0.0 for k in labels}
    values[np.isnan(values)] = -np.inf
    return dict(zip(labels, softmax(values).tolist()))


@dataclass(frozen=True)
class Offer:
    """An offer to finish ``label``: its posterior ``probability``, its lead ``margin`` over the second label,
    its ``progress`` (0–1) and matched tube step at sample time ``t`` (s), offered since ``since`` (s)."""

    label: str
    probability: float
    margin: float
    progress: float
    matched: int
    t: float
    since: float


@dataclass
class OfferPolicy:
    """See the module docstring; thresholds are documented flags of ``pft executor``."""

    margin: float = DEFAULT_MARGIN
    min_progress: float = DEFAULT_MIN_PROGRESS
    max_progress: float = DEFAULT_MAX_PROGRESS
    hold_s: float = DEFAULT_HOLD_S
    _candidate: str | None = field(default=None, init=False)
    _since: float = field(default=0.0, init=False)
    offer: Offer | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.margin <= 1.0:
            raise ValueError(f"margin: expected a number in [0, 1], got {self.margin}")
        if not 0.0 <= self.min_progress <= self.max_progress <= 1.0:
            raise ValueError(f"min_progress, max_progress: expected 0 <= min <= max <= 1, "
                             f"got {self.min_progress}, {self.max_progress}")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0.0):
            raise ValueError(f"hold_s: expected a finite number >= 0, got {self.hold_s}")

    def reset(self) -> None:
        """Forget the candidate and the offer (a new episode)."""
        self._candidate, self.offer = None, None

    def update(self, t: float, loglik: Mapping[str, float], progress: Mapping[str, float],
               matched: Mapping[str, int], decided: bool | None = None) -> Offer | None:
        """The current offer after the update at sample time ``t`` (s), or None.

        ``loglik`` by label (``unknown`` included), ``progress`` (0–1) and ``matched`` (tube steps) by task
        label; ``decided``: the recognizer's decision that its best label is safe (None if it gives none).
        """
        prob = posterior(loglik)
        ranked = sorted(prob, key=prob.__getitem__, reverse=True)
        best = ranked[0] if ranked else None
        lead = prob[best] - (prob[ranked[1]] if len(ranked) > 1 else 0.0) if best is not None else 0.0
        confident = lead >= self.margin if decided is None else decided
        ok = (best is not None and best != UNKNOWN and best in progress and confident
              and self.min_progress <= progress[best] <= self.max_progress)
        if not ok:
            self._candidate, self.offer = None, None
            return None
        if best != self._candidate:
            self._candidate, self._since, self.offer = best, t, None
        if t - self._since >= self.hold_s:
            self.offer = Offer(best, prob[best], lead, float(progress[best]), int(matched.get(best, 0)), t,
                               self.offer.since if self.offer is not None else t)
        return self.offer
