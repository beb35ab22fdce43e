"""When the best label is safe to act on: a calibrated log-likelihood margin held over time and progress.

Per update the recognizer's best label ℓ has the margin ``m = ll_ℓ − max ll_other`` (log
likelihood units; "unknown" is no rival here unless it beats ℓ, its own test (:mod:`pft.open_set`)
already decides whether ℓ is best at all) and its matched progress ``p = (n*+1)/N``. The label is
*safe* once ``m ≥ margin`` has held, with the same best label, for at least ``hold`` seconds and
while ``p`` advanced by at least ``progress``; the first safe update of an episode is its
*decision* (label and elapsed time), kept to the end of the episode. This is TEASER's second tier
(a prediction accepted only once a safety test has agreed for a while) with the recognizer's own
posterior margin as the test. The hold in progress is what keeps a decision off the first samples:
there a tight tube start gives a wrong label a margin of tens of nats over a few samples, which a
hold in seconds alone lets through.

``margin`` is calibrated on training data only: :func:`fold_runs` recognizes every training
demonstration with a recognizer learned without it (k folds over the demonstrations of each
label), and :func:`calibrate` takes a margin above every margin a wrong label held in those
runs, over two thirds of the progress hold (a hold as long as the decision's let a margin
calibrated on few folds through where the folds had seen a wrong label hold part of it), times
:data:`SLACK`. The test split is never seen. A test split holds more runs than the folds, and its
worst wrong margin lies well past theirs (on static-env up to four times): :data:`SLACK` is the least
of 1.5, 2, 2.2, 2.4, 2.5, 2.7 and 3 with which the validation seeds (1 and 2 of ``pft bench
static-env``, ``variable-env``, ``wam`` and ``world3d``) commit wrong on at most one of static-env's 700 tests and on none of the others
(``benchmarks/results/decision-slack.md``). :func:`calibrate_library` does this at learn time and stores
the rule in the library's entries (:class:`pft.entry.TaskEntry` ``decision``, saved in its files);
:func:`rule_of` reads it back, :data:`DEFAULT_RULE` for entries saved without one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from .decision_rule import DEFAULT_RULE, HOLD_PROGRESS, HOLD_S, DecisionRule
from .library import UNKNOWN, TaskLibrary

__all__ = ["CALIBRATION_SHARE", "DEFAULT_RULE", "HOLD_PROGRESS", "HOLD_S", "Decider", "Decision", "DecisionRule", "Run", "calibrate", "calibrate_library",
           "decide", "fold_runs", "held_margins", "margin", "record", "rule_of", "with_rule"]

SLACK = 2.5        # the calibrated margin times this: the training folds are few (chosen on validation, below)
# log likelihood: folds without a wrong label are no evidence of none at test; a decision needs at least
# a likelihood ratio of e over every rival
MIN_MARGIN = 1.0
# the margin is calibrated over this share of the progress hold: a wrong label the few folds show holding a
# margin over part of the hold is evidence of one holding it over all of it at test
CALIBRATION_SHARE = 2 / 3


@dataclass(frozen=True)
class Decision:
    """The decision state after one update: ``safe`` (the best label is safe now), ``label`` and
    ``t`` (seconds, elapsed) of the episode's first safe update, None before it."""

    safe: bool
    label: str | None
    t: float | None


def margin(ll: np.ndarray, unknown: float, top: int) -> float:
    """``ll[top] − max(other ll)`` for per-label log likelihoods ``ll (T,)``, at most ``ll[top] − unknown``
    when "unknown" beats ``top`` (the calibrated "unknown" sits its open-set margin below a passing task)."""
    best = float(ll[top])
    rival = -math.inf if unknown <= best else unknown
    for i, v in enumerate(ll.tolist()):
        if i != top and v > rival:
            rival = v
    return best - rival


class Decider:
    """Tracks one episode's decision under ``rule``; :meth:`update` once per recognizer update."""

    def __init__(self, rule: DecisionRule) -> None:
        if not isinstance(rule, DecisionRule):
            raise TypeError(f"rule: expected a pft.decision.DecisionRule, got {type(rule).__name__}")
        self.rule = rule
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self._label: str | None = None
        self._since = math.inf
        self._from = math.inf
        self.decision = Decision(False, None, None)

    def update(self, t: float, best: str, m: float, progress: float) -> Decision:
        """The decision after an update at elapsed ``t`` seconds with best label ``best``, margin ``m``
        and the best label's matched progress ``progress`` (0..1)."""
        rule = self.rule
        above = best != UNKNOWN and m >= rule.margin
        if not above or best != self._label:
            self._since, self._from = (t, progress) if above else (math.inf, math.inf)
            self._label = best if above else None
        safe = above and t - self._since >= rule.hold and progress - self._from >= rule.progress
        d = self.decision
        if safe and d.label is None:
            d = Decision(True, best, t)
        elif safe != d.safe:
            d = Decision(safe, d.label, d.t)
        self.decision = d
        return d


@dataclass(frozen=True)
class Run:
    """One recognized demonstration: ``truth``, per update elapsed ``t (n,)`` seconds, ``best``
    labels, margins ``m (n,)`` and the best label's matched progress ``p (n,)`` (0..1)."""

    truth: str
    t: np.ndarray
    best: tuple[str, ...]
    m: np.ndarray
    p: np.ndarray


def decide(run: Run, rule: DecisionRule) -> Decision:
    """The decision at the end of ``run`` under ``rule``."""
    decider = Decider(rule)
    for t, best, m, p in zip(run.t.tolist(), run.best, run.m.tolist(), run.p.tolist()):
        if decider.update(t, best, m, p).label is not None:
            break
    return decider.decision


def held_margins(run: Run, hold: float, progress: float = HOLD_PROGRESS) -> np.ndarray:
    """Per update of ``run`` the smallest margin since the latest update at least ``hold`` seconds and
    ``progress`` of matched progress before it, if the best label stayed the same since, else −inf:
    the largest margin under which :class:`Decider` finds the update safe (exact while progress does
    not fall back) (n,)."""
    out = np.full(len(run.best), -np.inf)
    t, p = run.t, run.p
    start = 0
    for i, b in enumerate(run.best):
        if i and b != run.best[i - 1]:
            start = i
        if b == UNKNOWN:
            continue
        ok = np.flatnonzero((t[start:i + 1] <= t[i] - hold) & (p[start:i + 1] <= p[i] - progress))
        if len(ok):
            out[i] = float(np.min(run.m[start + ok[-1]:i + 1]))
    return out


def calibrate(runs: Sequence[Run], hold: float = HOLD_S, progress: float = HOLD_PROGRESS, slack: float = SLACK,
              floor: float = MIN_MARGIN) -> DecisionRule:
    """The rule holding for ``hold`` seconds and ``progress`` whose margin is ``slack`` times the largest
    margin any wrong best label of ``runs`` held for ``hold`` seconds and :data:`CALIBRATION_SHARE` of
    ``progress`` (before or after a right one: a fold's order of events is no evidence for a test's),
    and at least ``floor``."""
    if not runs:
        raise ValueError("runs: at least one calibration run is needed")
    wrong = [float(np.max(h[mask], initial=-np.inf)) for r in runs
             for h, mask in [(held_margins(r, hold, CALIBRATION_SHARE * progress),
                              np.asarray(r.best, dtype=object) != r.truth)]]
    worst = max(wrong)
    return DecisionRule(float(max(np.nextafter(max(worst, 0.0), np.inf) * slack, floor)), hold, progress)


def record(truth: str, results: Sequence) -> Run:
    """A :class:`Run` of ``results``, the :class:`pft.recognize.RecognitionResult` of one demonstration."""
    best = tuple(r.best for r in results)
    top = [r.labels.index(b) if b != UNKNOWN else int(np.argmax(r.ll)) for r, b in zip(results, best)]
    m = np.array([margin(r.ll, r.unknown, k) if b != UNKNOWN else -np.inf for r, b, k in zip(results, best, top)])
    p = np.array([(r.n_star[k] + 1) / r.lengths[k] for r, k in zip(results, top)], dtype=float)
    return Run(truth, np.array([r.t for r in results]), best, m, p)


def fold_runs(train: Mapping[str, Sequence], fit: Callable[[dict], Callable], folds: int = 5) -> list[Run]:
    """Runs of every training demonstration by a recognizer fitted without it: ``fit(subset)``
    returns ``make(initial_state) -> Recognizer``; demonstration i of each label is held out in
    fold ``i % folds``; a label with one demonstration is never held out (it would have no tube)."""
    if folds < 2:
        raise ValueError(f"folds: expected at least 2, got {folds}")
    runs = []
    for k in range(folds):
        held = {lb: [d for i, d in enumerate(ds) if i % folds == k and len(ds) > 1] for lb, ds in train.items()}
        if not any(held.values()):
            continue
        subset = {lb: [d for i, d in enumerate(ds) if i % folds != k or len(ds) == 1] for lb, ds in train.items()}
        make = fit(subset)
        for lb, demos in held.items():
            for demo in demos:
                rec = make(demo.initial_state())
                runs.append(record(lb, list(rec.run(demo))))
    return runs


def with_rule(library: TaskLibrary, rule: DecisionRule) -> TaskLibrary:
    """``library`` with ``rule`` stored in each of its entries (saved with them, :mod:`pft.entry`)."""
    if not isinstance(rule, DecisionRule):
        raise TypeError(f"rule: expected a pft.decision.DecisionRule, got {type(rule).__name__}")
    return TaskLibrary([replace(entry, decision=rule) for entry in library])


def rule_of(library: TaskLibrary) -> DecisionRule:
    """The rule the entries of ``library`` store, the strictest (largest margin, longest holds) where they
    differ (entries calibrated with other libraries); :data:`DEFAULT_RULE` if none stores one."""
    rules = [e.decision for e in library if e.decision is not None]
    if not rules:
        return DEFAULT_RULE
    return DecisionRule(max(r.margin for r in rules), max(r.hold for r in rules), max(r.progress for r in rules))


def calibrate_library(library: TaskLibrary, demos: Mapping[str, Sequence], learn: Callable[[dict], TaskLibrary],
                      folds: int = 5, **recognizer: object) -> TaskLibrary:
    """``library`` (learned from ``demos``, label → demonstrations) with the rule :func:`calibrate` takes
    from :func:`fold_runs` stored in its entries; ``learn(subset)`` learns a library of a fold's demos as
    ``library`` was learned, ``recognizer`` are the keyword arguments of :class:`pft.Recognizer`."""
    from .recognize import Recognizer   # the recognizer imports this module

    def fit(subset: dict) -> Callable:
        sub = learn(subset)
        return lambda state: Recognizer(sub, state, **recognizer)
    return with_rule(library, calibrate(fold_runs(demos, fit, folds)))
