"""Online plan recognition (thesis sec. 8.1.3, Fig. 8-2): which plan, which activity in it, how far.

Model. A non-stationary HMM whose states are (activity of a plan, time since it
began): staying in activity r is the survival of its gamma duration
(:mod:`pft.plan.durations`), leaving it enters the plan's next activity. The
observation likelihood of an activity started at time s is its flow tube's
(sec. 5.3), generated in the environment predicted at the end of the previous
activity (:func:`pft.plan_tube.activity_tubes`), for the samples since s: an
incremental alignment started at s that scores each sample once, at its step, by
the tube's log density (the activity recognizer's local terms,
:func:`pft._kernels._local_terms`, on the observation the recognizer's kernel
makes, :meth:`pft.Recognizer.observed`), its time since s under the step's time
statistics, and the step's advance against the tube's pace. The first sample is
scored on the tube's start region; the later ones on the tube moved to where the
activity was seen to begin. The forward recursion runs in log space in one
compiled call per sample (:mod:`pft.plan._hsmm`, which says why each term is there).

Durations in this environment (:func:`plan_activities`). An activity's gamma is
taken at the displacement of its tube in the predicted environment
(:meth:`~pft.plan.durations.Duration.at`: a long carry lasts longer), and its
tube's time statistics are stretched to that gamma's mean (:func:`paced`): the
tube's own timing comes from the activity's stand-alone demonstrations in other
environments, the plan's durations from its segmented trials; where they
disagree (long carries) the survival and the time terms push the recognizer out
of an activity still under way. The tubes then share one covariance floor
(:mod:`pft.plan.shared_floor`), so that a still hand is not credited to
whichever activity has the narrowest floor.
Plans that begin with the same activities share those activities' durations
(:func:`pool_prefixes`): until they part, their tubes and scores are the same,
and the prior alone tells them apart. ``hmm_geometric`` in the bench gets the
same tubes and the same means.

Why not the activity recognizer's DTW column. Its path mean of log densities is
not a likelihood of the samples: hypotheses of different start times see
different numbers of samples and cannot be compared by it. Scored by that mean
times the samples seen, plus the time density at its n*, in the same HSMM (a row
per start, each with its own columns from :func:`pft._kernels._column`), the
tuning runs lost about half their activity accuracy; and it has no place for the
pace and start terms above.

Bound. A start-time hypothesis of an activity is dropped once it is older than
:meth:`~pft.plan.durations.Duration.upper` (a margin times the duration's upper
quantile), and each activity keeps at most ``beam`` of them (each new start
enters, then the least probable of them goes). A sample thus costs
O(activities · beam · tube length), whatever the plan's elapsed time. What
this can miss: an activity performed slower than that bound (its hypotheses
expire, and the plan loses its mass unless the next activity explains the
samples), and a start time pruned from the beam while it looked unlikely that
later turns out right.

Unknown (sec. 5.3, the thesis' τ rule: the unknown class wins when the best
log likelihood per sample falls below a threshold). The unknown plan is a
background model of log density ``τ_s = τ · d / 2`` per sample (τ =
:data:`~pft.plan.voting.PLAN_TAU`, the plan vote's threshold on planar tubes,
scaled by the tube's d channels as the vote scales it): a plan whose samples are
explained worse than that on average loses to it. A plan's current activity is
``"unknown"`` when its hypotheses' mean log density per sample is below ``τ_s``.
The activities' calibrated tests (:mod:`pft.open_set`) are not used: they are
calibrated on the DTW path mean, not on this per-sample score.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np

from ..library import UNKNOWN, TaskLibrary
from ..plan_tube import activity_tubes
from ..recognize import Recognizer
from ..trajectory import State
from ..tube import FlowTube
from . import _hsmm
from .durations import KINDS, Duration, from_extra, pooled, survival_tables
from .shared_floor import shared_floor
from .voting import PLAN_TAU

BEAM = 8          # start-time hypotheses kept per activity
AGE_STEPS = 4     # survival table cells per tube step


@dataclass(frozen=True, eq=False)
class PlanBelief:
    """One plan's state after a sample.

    Attributes
    ----------
    probability : float, posterior of the plan (the unknown plan included in the normalization)
    activities : tuple of str, the plan's activities in order (nested plans flattened)
    activity_probability : ndarray (A,), posterior of each activity being the current one, given the plan
    activity_progress : ndarray (A,), expected progress (n* + 1)/N in 0..1 inside each activity
    remaining_s : ndarray (A,), expected seconds each activity still takes if it is the current one
    progress : float, expected fraction of the plan done (elapsed / (elapsed + expected rest))
    current : str, the most probable activity, or ``"unknown"`` (sec. 5.3)
    next : str or None, the activity after ``current`` (None at the plan's end)
    """

    probability: float
    activities: tuple[str, ...]
    activity_probability: np.ndarray
    activity_progress: np.ndarray
    remaining_s: np.ndarray
    progress: float
    current: str
    next: str | None


@dataclass(frozen=True, eq=False)
class PlanResult:
    """What the plan recognizer believes after one sample: ``t`` seconds since the first, ``best``
    the most probable plan or ``"unknown"``, ``unknown`` its probability, ``plans`` per plan."""

    t: float
    step: int
    best: str
    unknown: float
    plans: Mapping[str, PlanBelief]


def plan_durations(library: TaskLibrary, label: str) -> tuple[Duration, ...]:
    """The durations of plan ``label``'s activities, nested plans flattened."""
    entry = library[label]
    own = from_extra(entry.extra, len(entry.subtasks), f"plan {label!r}")
    out: list[Duration] = []
    for sub, d in zip(entry.subtasks, own):
        out.extend(plan_durations(library, sub) if library[sub].is_plan else (d,))
    return tuple(out)


def paced(tube: FlowTube, seconds: float) -> FlowTube:
    """``tube`` with its time statistics (time_mean, time_std, seconds) stretched to last ``seconds``."""
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds: expected a positive duration, got {seconds!r}")
    r = float(seconds) / max(tube.duration, 1e-9)
    return replace(tube, time_mean=tube.time_mean * r, time_std=tube.time_std * r)


def plan_activities(library: TaskLibrary, label: str, state: State
                    ) -> tuple[list[tuple[str, FlowTube]], tuple[Duration, ...]]:
    """Plan ``label``'s activities from ``state``: (activity, tube) pairs, each tube generated in the
    environment predicted at the end of the previous one and timed by the activity's duration at
    the tube's displacement, and those durations (see the module docstring)."""
    pairs, durations = [], []
    for (a, tube), d in zip(activity_tubes(library, library[label], state), plan_durations(library, label)):
        d = d.at(float(np.linalg.norm(tube.positions[-1] - tube.positions[0])))
        pairs.append((a, paced(tube, d.mean)))
        durations.append(d)
    return pairs, tuple(durations)


def pool_prefixes(activities: Mapping[str, tuple[str, ...]], durations: Mapping[str, Sequence[Duration]],
                  weights: Mapping[str, float]) -> dict[str, tuple[Duration, ...]]:
    """Per plan its ``durations``, those of an activity that several plans reach through the same
    activities pooled across them (:func:`~pft.plan.durations.pooled`, by the plans' ``weights``): until
    the plans part they are one hypothesis, and their own fits of the same durations would tell
    them apart by fitting noise."""
    groups: dict[tuple[str, ...], list[tuple[str, int]]] = {}
    for lb, acts in activities.items():
        for i in range(len(acts)):
            groups.setdefault(tuple(acts[:i + 1]), []).append((lb, i))
    out = {lb: list(ds) for lb, ds in durations.items()}
    for members in groups.values():
        if len(members) > 1:
            d = pooled([durations[lb][i] for lb, i in members], [weights[lb] for lb, _ in members])
            for lb, i in members:
                out[lb][i] = d
    return {lb: tuple(ds) for lb, ds in out.items()}


class PlanRecognizer:
    """Online recognition of every plan of ``library`` from ``initial_state``.

    Parameters
    ----------
    library : TaskLibrary with at least one plan (whose entry carries durations)
    initial_state : State, the environment when the plan starts
    beam : int, start-time hypotheses kept per activity
    durations : ``"gamma"`` (the plans' fitted durations) or ``"geometric"`` (a standard HMM's
        memoryless durations of the same means)
    tau : float, the unknown threshold τ on planar tubes (see the module docstring)
    plans : optional subset of the library's plan labels

    Attributes
    ----------
    activities : dict, per plan label its activities in order
    durations : dict, per plan label its activities' gamma durations in this environment
    """

    def __init__(self, library: TaskLibrary, initial_state: State, *, beam: int = BEAM,
                 durations: str = "gamma", tau: float = PLAN_TAU, plans: list[str] | None = None) -> None:
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"library: expected a TaskLibrary, got {type(library).__name__}")
        labels = [e.label for e in library if e.is_plan] if plans is None else list(plans)
        if not labels:
            raise ValueError("library: no plans to recognize")
        for lb in labels:
            if lb not in library or not library[lb].is_plan:
                raise ValueError(f"plans: {lb!r} is not a plan of the library")
        if int(beam) != beam or beam < 1:
            raise ValueError(f"beam: expected a positive integer, got {beam!r}")
        if durations not in KINDS:
            raise ValueError(f"durations: expected one of {KINDS}, got {durations!r}")
        if not np.isfinite(tau):
            raise ValueError(f"tau: expected a finite threshold, got {tau}")
        self.labels = labels
        self.kind = durations
        self.beam = int(beam)
        self._tau = float(tau)
        counts = library.counts()
        self._log_prior = np.log(np.array([counts[lb] for lb in labels], float) / sum(counts[lb] for lb in labels))
        self._library = library
        self._setup(initial_state)

    def _setup(self, state: State) -> None:
        per_plan = {lb: plan_activities(self._library, lb, state) for lb in self.labels}
        self.activities = {lb: tuple(a for a, _ in pairs) for lb, (pairs, _) in per_plan.items()}
        self.durations = pool_prefixes(self.activities, {lb: own for lb, (_, own) in per_plan.items()},
                                       dict(zip(self.labels, np.exp(self._log_prior))))
        tubes, durations, self._slices = {}, [], []
        for lb, (pairs, _) in per_plan.items():
            self._slices.append(slice(len(durations), len(durations) + len(pairs)))
            own = self.durations[lb]
            tubes.update({f"{lb}#{i}": paced(t, d.mean) for i, ((_, t), d) in enumerate(zip(pairs, own))})
            durations.extend(own)
        tubes = shared_floor(tubes)
        self._observer = Recognizer.from_tubes(tubes)
        step_dt = np.array([max(t.duration / max(t.n_steps - 1, 1), 1e-6) for t in tubes.values()])
        age_step = float(np.median(step_dt)) / AGE_STEPS
        log_sf, remaining, upper = survival_tables(durations, self.kind, age_step)
        first = np.zeros(len(tubes), dtype=np.bool_)
        first[[s.start for s in self._slices]] = True
        self._model = _hsmm.Model(first, upper, log_sf, remaining, age_step, step_dt)
        means = np.array([dd.mean for dd in durations])
        # expected seconds of the plan's activities after each one
        self._after = np.concatenate([np.cumsum(means[sl][::-1])[::-1][1:].tolist() + [0.0] for sl in self._slices])
        self._starts = np.array([sl.start for sl in self._slices])
        self._plan_of = np.repeat(np.arange(len(self._slices)), [sl.stop - sl.start for sl in self._slices])
        self._d = next(iter(tubes.values())).n_channels
        self._tau_s = self._tau * self._d / 2.0
        self.reset()

    def reset(self, initial_state: State | None = None) -> None:
        """Start a new plan execution, with tubes for ``initial_state`` when given."""
        if initial_state is not None:
            self._setup(initial_state)
            return
        self._observer.reset()
        self._beam = None
        self._summary = np.empty((len(self._after), 4))
        self._t0 = self._t_prev = None
        self._steps = 0

    @property
    def n_hypotheses(self) -> int:
        """Start-time hypotheses alive now (at most activities × beam)."""
        return 0 if self._beam is None else int(self._beam.alive.sum())

    def update(self, state: State) -> PlanResult:
        """Take one sample and return the belief over plans."""
        if not isinstance(state, State):
            raise TypeError(f"state: expected a pft.State, got {type(state).__name__}")
        t = float(state.t)
        if not np.isfinite(t):
            raise ValueError(f"state: time {t} is not finite")
        if self._t_prev is not None and not t > self._t_prev:
            raise ValueError(f"state: time {t} is not after the previous sample's {self._t_prev}")
        stack, x, slots = self._observer.observed(state)   # validates the state
        if self._beam is None:
            self._beam = _hsmm.new_beam(stack, self.beam + 1)
        _hsmm.step(stack, self._model, self._beam, x, slots, t, t if self._t_prev is None else self._t_prev,
                   self._t_prev is not None)
        _hsmm.summarize(stack, self._model, self._beam, t, self._summary)
        self._t0 = t if self._t0 is None else self._t0
        self._t_prev = t
        self._steps += 1
        return self._result(t - self._t0)

    def _result(self, elapsed: float) -> PlanResult:
        mass, prog, rem, fit = self._summary.T
        top = np.maximum.reduceat(mass, self._starts)
        alive = np.isfinite(top)
        shift = np.where(alive, top, 0.0)[self._plan_of]
        w = np.exp(mass - shift)   # 0 where a slot has no rows
        z = np.add.reduceat(w, self._starts)
        plan_ll = np.where(alive, top + np.log(np.where(z > 0, z, 1.0)), -np.inf) + self._log_prior
        w = w / np.where(z > 0, z, 1.0)[self._plan_of]
        expected = elapsed + rem + self._after
        share = np.where(expected > 0, elapsed / np.maximum(expected, 1e-12), 1.0)
        progress = np.add.reduceat(w * share, self._starts)
        unknown_ll = self._tau_s * self._steps
        best_ll = max(float(plan_ll.max()), unknown_ll)
        post = np.exp(plan_ll - best_ll)
        p_unknown = float(np.exp(unknown_ll - best_ll))
        norm = float(post.sum()) + p_unknown
        post, p_unknown = post / norm, p_unknown / norm
        beliefs = {}
        for i, (lb, sl) in enumerate(zip(self.labels, self._slices)):
            acts = self.activities[lb]
            k = int(np.argmax(w[sl]))
            current = acts[k] if alive[i] and fit[sl.start + k] >= self._tau_s else UNKNOWN
            beliefs[lb] = PlanBelief(float(post[i]), acts, w[sl], prog[sl], rem[sl], float(progress[i]), current,
                                     acts[k + 1] if k + 1 < len(acts) else None)
        best = UNKNOWN if p_unknown >= post.max() else self.labels[int(np.argmax(post))]
        return PlanResult(elapsed, self._steps, best, p_unknown, beliefs)
