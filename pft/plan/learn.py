"""Offline plan learning (thesis Alg. 6.1, OFFLINEPLANLEARNING), with validation (sec. 6.4).

:func:`learn_plan` takes the K trials of a plan, some keyframed
(``D["key"]``), and

1. votes the activity sequence ``q`` from the keyframe trials
   (:func:`~pft.plan.voting.vote_sequence`, with "unknown" segments);
2. repeatedly: learns the unknown activities from the segmented trials
   under new labels (Alg. 6.3, :func:`learn_unknown_activities`), proposes
   keyframes for every unsegmented trial (:func:`auto_segment`: time
   proportions, then motion variables, then the recognition optimization
   where no variable applies) with a confidence γ, accepts proposals with
   ``γ >= threshold`` and hands the others to ``validate``;
3. pre-learns the new activities from all segmented trials and adds them
   and the plan entry (subtasks ``q'``, plan-level motion variables of
   Alg. 6.7 lines 10–14, ``tubes=()``; its tubes are made on demand by
   :func:`~pft.plan_tube.plan_tube`; a gamma duration per activity fitted from
   the segmented trials, :mod:`~pft.plan.durations`) to the library.

Validation. ``validate(proposals)`` gets the low-confidence
:class:`Proposal` s of a round and returns a :class:`Verdict`: the trials
whose proposals are right and/or corrected keyframes (for one trial, as
the thesis asks when none is right). Without a callback nothing
low-confidence is accepted: those trials are left out of learning and
reported back as ``pending`` in the :class:`PlanLearning` result. Rounds
repeat while trials get segmented (new segmented trials sharpen the
learned activities and so the next proposals).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import numpy as np

from ..features import check_demos
from ..library import DEFAULT_ENVIRONMENTS, UNKNOWN, TaskEntry, check_label
from ..trajectory import Trajectory
from .durations import KEY as DURATIONS, Duration, fit_durations, to_extra
from .keyframes import check_keyframes, keyframes_of, proportional_keyframes, split, strip_keyframes
from .optimize import SegmentScorer, compatible_labels, update_using_recognition_optimization
from .segmentation import update_using_motion_variables
from ..plan_tube import plan_features
from .voting import PLAN_TAU, Vote, vote_sequence

if TYPE_CHECKING:
    from ..library import TaskLibrary

METHODS = ("auto", "motion_variables", "recognition_optimization")
CONFIDENCE_THRESHOLD = 0.5
LOOP_ENVIRONMENTS = 10   # pre-learned environments of the provisional activities inside the loop


@dataclass(frozen=True, eq=False)
class Proposal:
    """Proposed keyframes for one unsegmented trial.

    Attributes
    ----------
    trial : int, index of the trial in the demonstrations
    keyframes : ndarray of shape (M − 1,), sample indexes
    confidence : float, γ in [0, 1]
    method : str, ``"motion_variables"``, ``"recognition_optimization"`` or both joined by ``"+"``
    sources : tuple of str, the motion variable that placed each keyframe ("" where the optimizer did)
    """

    trial: int
    keyframes: np.ndarray
    confidence: float
    method: str
    sources: tuple[str, ...] = ()


@dataclass(frozen=True)
class Verdict:
    """What ``validate`` says about a round's proposals: which are right, and corrected keyframes."""

    accepted: Sequence[int] = ()
    keyframes: Mapping[int, Sequence[int]] = field(default_factory=dict)


Validate = Callable[[Sequence[Proposal]], "Verdict | None"]
NewLabel = Callable[[int, Sequence[Trajectory]], str]


@dataclass(frozen=True, eq=False)
class TrialSegmentation:
    """How one trial ended up segmented.

    ``status``: ``"keyframed"`` (given), ``"accepted"`` (confidence above threshold),
    ``"validated"`` (accepted by ``validate``), ``"corrected"`` (keyframes from ``validate``),
    ``"pending"`` (low confidence, not validated: not used for learning).
    """

    trial: int
    keyframes: np.ndarray
    confidence: float
    status: str
    method: str = ""


@dataclass(frozen=True, eq=False)
class PlanLearning:
    """Result of :func:`learn_plan`: the plan entry (also in the library) and how it was found."""

    entry: TaskEntry
    vote: Vote
    sequence: tuple[str, ...]
    new_activities: tuple[str, ...]
    trials: tuple[TrialSegmentation, ...]

    @property
    def pending(self) -> list[TrialSegmentation]:
        return [t for t in self.trials if t.status == "pending"]

    def summary(self) -> str:
        lines = [f"plan {self.entry.label!r}: {' -> '.join(self.sequence)}",
                 f"voted sequence: {' -> '.join(self.vote.sequence)}"]
        if self.new_activities:
            lines.append(f"new activities: {', '.join(self.new_activities)}")
        lines.append(f"{'trial':>5}  {'status':10} {'confidence':>10}  keyframes")
        for t in self.trials:
            lines.append(f"{t.trial:>5}  {t.status:10} {t.confidence:10.3f}  {t.keyframes.tolist()}"
                         + (f"  ({t.method})" if t.method else ""))
        if self.pending:
            lines.append(f"need validation: trials {[t.trial for t in self.pending]}")
        return "\n".join(lines)


def default_new_label(plan: str) -> NewLabel:
    """GETNEWLABEL without a user: ``<plan>.<position in the plan, from 1>``."""
    return lambda i, segments: f"{plan}.{i + 1}"


def learn_unknown_activities(library: "TaskLibrary", segments: Sequence[Sequence[Trajectory]],
                             sequence: Sequence[str], labels: Mapping[int, str], *, n_envs: int,
                             rng: np.random.Generator | int | None = None, copy: bool = True,
                             calibrate: bool = True) -> tuple["TaskLibrary", tuple[str, ...]]:
    """LEARNUNKNOWNACTIVITIESINPLAN (Alg. 6.3).

    Parameters
    ----------
    library : TaskLibrary
    segments : per segmented trial, its M activity segments
    sequence : M labels, ``"unknown"`` where the activity is new
    labels : position -> new label, for every unknown position
    n_envs : environments to pre-learn each new activity in
    copy : learn into a copy of ``library`` (the provisional 𝓛′) instead of ``library`` itself
    calibrate : learn each new activity's open-set test (:mod:`pft.open_set`)

    Returns
    -------
    (library with the new activities, sequence with the new labels)
    """
    from ..library import TaskLibrary

    target = TaskLibrary(list(library)) if copy else library
    rng = np.random.default_rng(rng)
    out = list(sequence)
    for i, lb in enumerate(sequence):
        if lb == UNKNOWN:
            out[i] = labels[i]
            target.learn_activity(labels[i], [segs[i] for segs in segments], n_envs=n_envs, rng=rng,
                                  calibrate=calibrate)
    return target, tuple(out)


def auto_segment(traj: Trajectory, sequence: Sequence[str], library: "TaskLibrary",
                 keyed: Sequence[tuple[np.ndarray, int]], *, method: str = "auto", trial: int = 0) -> Proposal:
    """Keyframes for one unsegmented trial (Alg. 6.1 lines 9–13).

    Parameters
    ----------
    traj : Trajectory, the trial
    sequence : M activity labels, all in ``library``
    library : TaskLibrary with every activity of ``sequence``
    keyed : (keyframes, n_steps) of the segmented trials, for the proportional start
    method : ``"auto"`` (motion variables, the optimizer for keyframes no variable applies to),
        ``"motion_variables"`` only (such keyframes stay at their proportional place) or
        ``"recognition_optimization"`` only
    trial : index reported in the proposal
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    K = proportional_keyframes(traj.n_steps, keyed)
    gamma, used, sources = 1.0, [], ()
    free = np.ones(len(K), dtype=bool)
    if method != "recognition_optimization":
        up = update_using_motion_variables(traj, sequence, {lb: library[lb].features for lb in sequence}, K)
        K, gamma, free, sources = up.keyframes, up.confidence, up.free, up.sources
        used.append("motion_variables")
    if method != "motion_variables" and free.any():
        scorer = SegmentScorer(library, traj, compatible_labels(library, traj))
        res = update_using_recognition_optimization(scorer, sequence, K, free=free)
        K, gamma = res.keyframes, gamma * res.confidence
        used.append("recognition_optimization")
    return Proposal(trial, K, float(gamma), "+".join(used), tuple(sources))


def _check_trials(demos: Sequence[Trajectory]) -> tuple[dict[int, np.ndarray], list[int]]:
    keyed: dict[int, np.ndarray] = {}
    for i, d in enumerate(demos):
        try:
            k = keyframes_of(d)
        except ValueError as exc:
            raise ValueError(f"demos[{i}]: {exc}") from None
        if k.size:
            keyed[i] = k
    if not keyed:
        raise ValueError("demos: no trial has keyframes (D['key'] == 1); at least one keyframed trial is needed")
    first = next(iter(keyed))
    for i, k in keyed.items():
        if len(k) != len(keyed[first]):
            raise ValueError(f"demos[{i}]: {len(k) + 1} segments ({len(k)} keyframes), but demos[{first}] has "
                             f"{len(keyed[first]) + 1}; every keyframed trial must show the same activities")
    return keyed, [i for i in range(len(demos)) if i not in keyed]


def _new_labels(library: "TaskLibrary", sequence: Sequence[str], plan: str, new_label: NewLabel,
                segments: Sequence[Sequence[Trajectory]]) -> dict[int, str]:
    out: dict[int, str] = {}
    # re-learning a plan may re-learn the activities it introduced before
    reusable = set(library[plan].subtasks) if plan in library else set()
    for i, lb in enumerate(sequence):
        if lb != UNKNOWN:
            continue
        name = check_label(new_label(i, [segs[i] for segs in segments]))
        if (name in library and name not in reusable) or name in out.values() or name == plan:
            raise ValueError(f"new_label: {name!r} for activity {i + 1} is already taken")
        out[i] = name
    return out


def learn_plan(library: "TaskLibrary", label: str, demos: Sequence[Trajectory], *,
               validate: Validate | None = None, threshold: float = CONFIDENCE_THRESHOLD,
               new_label: NewLabel | None = None, method: str = "auto", n_envs: int = DEFAULT_ENVIRONMENTS,
               loop_envs: int = LOOP_ENVIRONMENTS, tau: float = PLAN_TAU,
               rng: np.random.Generator | int | None = None) -> PlanLearning:
    """OFFLINEPLANLEARNING (Alg. 6.1): learn plan ``label`` from its trials into ``library``.

    Parameters
    ----------
    library : TaskLibrary, updated in place with the new activities and the plan
    label : str, the plan's label (re-learned if it is already a plan; an activity's label is an error)
    demos : sequence of Trajectory, the K trials, at least one keyframed
    validate : callable, optional, ``validate(proposals) -> Verdict | None`` for low-confidence trials
    threshold : float, confidence γ at or above which a proposal is accepted without validation
    new_label : callable ``(position, segments) -> str`` naming unknown activities (default ``plan.i``)
    method : auto-segmentation method, see :func:`auto_segment`
    n_envs : environments the new activities are finally pre-learned in
    loop_envs : environments of the provisional activities during auto-segmentation
    tau : unknown threshold of the vote
    rng : random generator or seed (pre-learning environments)

    Returns
    -------
    PlanLearning

    Raises
    ------
    ValueError
        Empty ``demos``; no keyframed trial; keyframed trials with different
        segment counts; ``label`` naming an activity; a generated label that is taken.
    """
    label, demos = _check_request(library, label, demos, threshold, method)
    rng = np.random.default_rng(rng)
    keyed, todo = _check_trials(demos)
    status = {i: TrialSegmentation(i, k, 1.0, "keyframed") for i, k in keyed.items()}
    base = type(library)([e for e in library if e.label != label])
    vote = vote_sequence(base, [demos[i] for i in keyed], tau=tau)
    segments = {i: split(demos[i], k) for i, k in keyed.items()}
    names = _new_labels(library, vote.sequence, label, new_label or default_new_label(label),
                        list(segments.values()))
    while todo:
        # 𝓛′ only serves auto-segmentation, which reads log likelihoods, never "unknown"
        provisional, seq = learn_unknown_activities(base, list(segments.values()), vote.sequence, names,
                                                    n_envs=loop_envs, rng=rng, calibrate=False)
        shape = [(k, demos[i].n_steps) for i, k in keyed.items()]
        proposals = [auto_segment(demos[j], seq, provisional, shape, method=method, trial=j) for j in todo]
        done = _accept(proposals, threshold, validate, demos, status)
        if not done:
            break
        for j, seg in done.items():
            status[j] = seg
            keyed[j] = seg.keyframes
            segments[j] = split(demos[j], seg.keyframes)
        todo = [j for j in todo if j not in done]
    _, sequence = learn_unknown_activities(library, list(segments.values()), vote.sequence, names,
                                           n_envs=n_envs, rng=rng, copy=False)
    entry = _plan_entry(library, label, sequence, demos[0], len(segments), status,
                        fit_durations(list(segments.values())))
    library.add(entry)
    return PlanLearning(entry, vote, sequence, tuple(names.values()), tuple(status[i] for i in range(len(demos))))


def _check_request(library: "TaskLibrary", label: str, demos: Sequence[Trajectory], threshold: float,
                   method: str) -> tuple[str, list[Trajectory]]:
    """The checked plan label and trials of :func:`learn_plan`; ``ValueError`` naming the bad argument."""
    label = check_label(label)
    if label in library and not library[label].is_plan:
        raise ValueError(f"label: {label!r} is an activity in the library; a plan needs a label of its own")
    demos = list(demos)
    check_demos([strip_keyframes(d) if isinstance(d, Trajectory) else d for d in demos])  # "key" may be absent
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold: expected a confidence in [0, 1], got {threshold}")
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    return label, demos


def _accept(proposals: Sequence[Proposal], threshold: float, validate: "Validate | None",
            demos: Sequence[Trajectory], status: dict[int, TrialSegmentation]) -> dict[int, TrialSegmentation]:
    """Proposals accepted by confidence or by ``validate``; the others are marked pending in ``status``."""
    done = {p.trial: TrialSegmentation(p.trial, p.keyframes, p.confidence, "accepted", p.method)
            for p in proposals if p.confidence >= threshold}
    low = [p for p in proposals if p.trial not in done]
    if low and validate is not None:
        done.update(_apply_verdict(validate(low), low, demos))
    for p in low:
        if p.trial not in done:
            status[p.trial] = TrialSegmentation(p.trial, p.keyframes, p.confidence, "pending", p.method)
    return done


def _apply_verdict(verdict: "Verdict | None", low: Sequence[Proposal], demos: Sequence[Trajectory]
                   ) -> dict[int, TrialSegmentation]:
    if verdict is None:
        return {}
    if not isinstance(verdict, Verdict):
        raise TypeError(f"validate: expected a Verdict or None, got {type(verdict).__name__}")
    by_trial = {p.trial: p for p in low}
    out = {}
    for j in verdict.accepted:
        if j not in by_trial:
            raise ValueError(f"validate: accepted trial {j} was not among the proposals {sorted(by_trial)}")
        p = by_trial[j]
        out[j] = TrialSegmentation(j, p.keyframes, p.confidence, "validated", p.method)
    m = len(low[0].keyframes)
    for j, k in verdict.keyframes.items():
        if j not in by_trial:
            raise ValueError(f"validate: keyframes for trial {j}, which was not among the proposals")
        k = check_keyframes(k, demos[j].n_steps, f"validate: keyframes of trial {j}")
        if len(k) != m:
            raise ValueError(f"validate: trial {j} needs {m} keyframes, got {len(k)}")
        out[j] = TrialSegmentation(j, k, 1.0, "corrected")
    return out


def _plan_entry(library: "TaskLibrary", label: str, sequence: Sequence[str], example: Trajectory,
                n_demos: int, status: Mapping[int, TrialSegmentation], durations: Sequence[Duration]) -> TaskEntry:
    feats = [library[lb].features for lb in sequence]
    features = plan_features(feats[0], feats[-1], feats)
    k, b = example.n_dims, len(features.point_names)
    extra = {"plan": {"segmentations": [{"trial": s.trial, "keyframes": s.keyframes.tolist(),
                                         "confidence": s.confidence, "status": s.status}
                                        for s in sorted(status.values(), key=lambda s: s.trial)]},
             DURATIONS: to_extra(durations)}
    return TaskEntry(label, features, (), np.zeros((0, 0)), np.zeros(0, dtype=np.int64), np.zeros((0, b, k)),
                     n_demos, tuple(sequence), extra)
