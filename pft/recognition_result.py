"""What the recognizer believes after one observation (:class:`RecognitionResult`), built without the
frozen dataclass' per-field cost on the hot path (:func:`fast_result`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .decision import Decision
from .library import UNKNOWN


@dataclass(frozen=True, eq=False)
class RecognitionResult:
    """What the recognizer believes after one observation.

    The per-label values are kept as arrays (``labels``, ``ll``, ``n_star``,
    ``lengths``, in one order) and offered as dicts on first access, so an
    update does not pay for dicts nobody reads.

    Attributes
    ----------
    t : float, elapsed time of the episode, seconds
    step : int, observations so far in the episode (1 after the first)
    best : str, the most likely label (possibly ``"unknown"``)
    loglik : dict, log likelihood of every label and of ``"unknown"``
    progress : dict, matched progress ``(n* + 1)/N`` in 0..1 of every label's tube
    matched : dict, the matched tube step ``n*`` (0-based) of every label
    decision : pft.decision.Decision or None, whether ``best`` is safe to act on and the episode's
        first safe label and time (None without a decision rule)
    """

    t: float
    step: int
    best: str
    labels: tuple[str, ...]
    ll: np.ndarray          # (n_labels,) log likelihoods
    unknown: float          # log likelihood of "unknown"
    n_star: np.ndarray      # (n_labels,) matched steps
    lengths: np.ndarray     # (n_labels,) tube lengths
    decision: Decision | None = None

    @cached_property
    def loglik(self) -> dict[str, float]:
        out = dict(zip(self.labels, self.ll.tolist()))
        out[UNKNOWN] = self.unknown
        return out

    @cached_property
    def progress(self) -> dict[str, float]:
        return dict(zip(self.labels, ((self.n_star + 1) / self.lengths).tolist()))

    @cached_property
    def matched(self) -> dict[str, int]:
        return dict(zip(self.labels, self.n_star.tolist()))


def fast_result(t: float, step: int, best: str, labels: tuple[str, ...], ll: np.ndarray, unknown: float,
            n_star: np.ndarray, lengths: np.ndarray, decision: Decision | None = None) -> RecognitionResult:
    """``RecognitionResult(...)`` for the hot path: written straight into the instance's dict, without
    the per-field ``object.__setattr__`` of a frozen dataclass' ``__init__``."""
    result = object.__new__(RecognitionResult)
    fields = result.__dict__
    fields["t"], fields["step"], fields["best"], fields["labels"] = t, step, best, labels
    fields["ll"], fields["unknown"], fields["n_star"], fields["lengths"] = ll, unknown, n_star, lengths
    fields["decision"] = decision
    return result
