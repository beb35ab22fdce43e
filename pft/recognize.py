"""Online recognition (thesis Alg. 5.1, sec. 5.1–5.3) with incremental DTW.

For every tube ℓ and every new observation x (the effector pose in the
tube's layout, :func:`pft.tube.layout`: position, velocity for tubes with
velocity channels, quaternion for tubes with orientation, the continuous
channels C; and the values of the discrete channels D), one update

1. computes the distance ``d_n = ‖x − μ_ℓ(n)‖`` and the log density
   ``g_n = G_ℓ(n) − ½ δᵀ I_ℓ(n) δ`` at every tube step n (δ = x − μ_ℓ(n),
   quaternions taken in the hemisphere of μ; the C channels' differences enter
   d_n times the tube's ``channel_scale``, as in the alignment that built
   it, :mod:`pft.channels`); each discrete channel adds
   ``w² ‖e_v − p_n‖²`` to ``d_n²`` and ``d · log p_n(v)`` to ``g_n`` for its
   observed value v, d the pose channels (:mod:`pft.channels`);
2. picks the matched step ``n* = argmin_n d_n / p_n`` with ``p_n`` the
   density of the elapsed time under the tube's time statistics (lines 2–6;
   with ``progress="path"``, the default, n* stays within a band behind the DTW column's open end,
   with ``"monotone"`` behind its own furthest point, with ``"paced"`` that furthest point advances
   at a bounded pace, :mod:`pft.progress_prior`);
3. advances the DTW between the whole tube and the execution by one column
   (line 8). Each cell keeps, besides its cumulative cost, the sum and count
   of the log densities along its best path, so the likelihood of line 9,
   ``ll_ℓ = π_ℓ + (1/|w|) Σ_w g``, is read at cell ``n*`` without
   backtracking. DTW(PFT(1..n*), T_curr) is exactly the column's cell n*. With any
   ``progress`` but ``"free"``, while the hand rests after a motion, no tube matched near its end
   scores above its whole length, the column's last cell (:mod:`pft.progress_prior`).

The cost of an update is O(tube length) per task, independent of how long
the execution has run: all tasks are stacked into padded arrays
(:func:`pft.tube_stack.stack_tubes`) and updated in one compiled call,
:func:`pft._kernels.step`, the only implementation of the update.

Position spread (on request, ``position_spread``; a deviation from the thesis): velocity tubes
scored with widened positions, :func:`pft.tube_stack.widened`.

Priors (sec. 5.3): ``π_ℓ = log(#ℓ / #all) + log(n*_ℓ / N_ℓ)``, or with ``prior="time"`` the
elapsed time's log density at n* in place of the second term (:mod:`pft.progress_prior`). Unknown: each
task's calibrated open-set test (:mod:`pft.open_set`, rule ``"pft"``), or
``ll_unknown = τ − max_ℓ ll_ℓ`` (rule ``"thesis"``, τ = −1000 in the thesis).
"""

from __future__ import annotations

from typing import Iterator, Mapping

import numpy as np

from . import _kernels, open_set, progress_prior, unknown_step
from .tube_stack import stack_tubes, widened
from .decision import Decider, DecisionRule, margin
from .library import UNKNOWN, TaskLibrary
from .recognition_result import RecognitionResult, fast_result
from .trajectory import State, Trajectory
from .tube import FlowTube

TAU = -1000.0
HISTORY_CAPACITY = 64   # initial samples of the velocity ring (doubled when a stream needs more)
_FLOAT = np.dtype(np.float64)


class Recognizer:
    """ONLINERECOGNITION over the tasks of a library in one environment.

    Parameters
    ----------
    library : TaskLibrary
    initial_state : State, the environment ``T(0)`` of the episode
    tau : float, threshold τ of the thesis' unknown test
    labels : sequence of str, optional subset of the library's labels
    rule : ``"pft"`` (each task's calibrated test) or ``"thesis"`` (see :mod:`pft.open_set`)
    prior : progress prior, ``"thesis"`` or ``"time"`` (see :mod:`pft.progress_prior`)
    progress : matched progress, ``"free"`` (the thesis), ``"monotone"``, ``"paced"`` or ``"path"`` (see
        :mod:`pft.progress_prior`)
    decision : pft.decision.DecisionRule, optional: each result then says whether its best label is safe
    position_spread : float ≥ 0, std added to velocity tubes' positions as a share of the tubes' mean
        extent (0: as learned, the thesis)
    """

    def __init__(self, library: TaskLibrary, initial_state: State, *, tau: float = TAU,
                 labels: list[str] | None = None, rule: str = open_set.DEFAULT_RULE,
                 prior: str = progress_prior.DEFAULT_PRIOR, decision: DecisionRule | None = None,
                 progress: str = progress_prior.DEFAULT_PROGRESS, position_spread: float = 0.0) -> None:
        if not isinstance(library, TaskLibrary):
            raise TypeError(f"library: expected a TaskLibrary, got {type(library).__name__}")
        if len(library) == 0:
            raise ValueError("library: the library has no tasks to recognize")
        self._library = library
        self._entry = None
        self.rule = rule
        self._options(prior, decision, progress, position_spread)
        tubes = library.tubes_from_here(initial_state, labels)
        counts = library.counts()
        self._calibrations = [library[lb].calibration for lb in tubes]
        self._setup(tubes, {lb: counts[lb] for lb in tubes}, tau)

    @classmethod
    def from_tubes(cls, tubes: Mapping[str, FlowTube], counts: Mapping[str, int] | None = None, *,
                   tau: float = TAU, rule: str = open_set.DEFAULT_RULE,
                   calibrations: Mapping[str, open_set.Calibration] | None = None,
                   prior: str = progress_prior.DEFAULT_PRIOR, decision: DecisionRule | None = None,
                   progress: str = progress_prior.DEFAULT_PROGRESS, position_spread: float = 0.0) -> "Recognizer":
        """A recognizer over given tubes; ``counts`` are the training counts #ℓ (equal by default);
        ``calibrations`` the open-set tests of some labels (the others take the thesis' test)."""
        if not tubes:
            raise ValueError("tubes: at least one tube is needed")
        self = cls.__new__(cls)
        self._library = None
        self._entry = None
        self.rule = rule
        self._options(prior, decision, progress, position_spread)
        calibrations = dict(calibrations or {})
        stray = sorted(set(calibrations) - set(tubes))
        if stray or not all(isinstance(c, open_set.Calibration) for c in calibrations.values()):
            raise ValueError(f"calibrations: expected pft.open_set.Calibration values for labels of tubes, "
                             f"got labels {sorted(calibrations)} for tubes {sorted(tubes)}")
        self._calibrations = [calibrations.get(lb) for lb in tubes]
        counts = dict(counts) if counts is not None else {lb: 1 for lb in tubes}
        missing = set(tubes) - set(counts)
        if missing:
            raise ValueError(f"counts: no training count for {sorted(missing)}")
        self._setup(dict(tubes), counts, tau)
        return self

    def _options(self, prior: str, decision: DecisionRule | None, progress: str, position_spread: float) -> None:
        progress_prior.prior_code(prior)
        if not (isinstance(position_spread, (int, float)) and 0.0 <= position_spread < np.inf):
            raise ValueError(f"position_spread: expected a finite share ≥ 0, got {position_spread!r}")
        self.position_spread = float(position_spread)
        self.prior = prior
        self.progress = progress
        self._back = progress_prior.back_share(progress)
        self._by_path = progress_prior.by_path(progress)
        self._pace = progress_prior.pace_bound(progress)
        self._rest = progress_prior.rest_share(progress)
        self._decider = None if decision is None else Decider(decision)

    def _setup(self, tubes: dict[str, FlowTube], counts: Mapping[str, int], tau: float) -> None:
        layouts = {(t.n_dims, t.has_velocity, t.has_orientation, t.continuous, tuple(c.name for c in t.discrete))
                   for t in tubes.values()}
        if len(layouts) != 1:
            raise ValueError(f"tubes: all tubes must share one channel layout, got {sorted(layouts)}")
        if not np.isfinite(tau):
            raise ValueError(f"tau: expected a finite threshold, got {tau}")
        self.tubes = tubes
        self.labels = list(tubes)
        self._label_tuple = tuple(self.labels)
        self.tau = float(tau)
        total = float(sum(counts[lb] for lb in self.labels))
        log_count = np.log(np.array([counts[lb] for lb in self.labels], dtype=float) / total)
        stack = stack_tubes(widened(list(tubes.values()), self.position_spread), log_count, self.prior)
        rest_speed = self._rest * stack.max_speed if self._rest and stack.velocity else 0.0
        self._stack = stack._replace(back=self._back, by_path=self._by_path, pace=self._pace, rest_speed=rest_speed,
                                     rest_time=progress_prior.REST_TIME, rest_from=progress_prior.REST_FROM)
        open_set.check_rule(self.rule, self.tau)
        calibrated = self.rule == "pft" and any(c is not None for c in self._calibrations)
        # the calibrated rule runs inside the compiled step, which leaves ll_unknown last in its data
        self._rule = unknown_step.rule(self.tau, self._calibrations, log_count, self._stack,
                                       list(tubes.values())) if calibrated else None
        self._thesis = open_set.unknown_rule("thesis", self.tau, self._calibrations, log_count, self._stack.lengths)
        first = next(iter(tubes.values()))
        self._channels = (first.continuous, tuple(c.name for c in first.discrete))
        self.reset()

    def reset(self, initial_state: State | None = None) -> None:
        """Start a new episode, with tubes for ``initial_state`` when given."""
        if initial_state is not None:
            if self._library is None:
                raise ValueError("initial_state: a recognizer built from tubes cannot generate new ones")
            tubes = self._library.tubes_from_here(initial_state, self.labels)
            counts = self._library.counts()
            self._setup(tubes, {lb: counts[lb] for lb in tubes}, self.tau)
            return
        self._episode = _kernels.new_episode(self._stack, HISTORY_CAPACITY)
        self._ring_size = HISTORY_CAPACITY
        C, D = self._channels
        self._fills = tuple((i, kind, name) for i, (kind, name) in enumerate([*(("C", c) for c in C),
                                                                             *(("D", c) for c in D)]))
        self._values = np.zeros(len(self._fills))
        self._entry = None   # bound to the episode's arrays
        self._t0 = None
        self._steps = 0
        if self._decider is not None:
            self._decider.reset()

    @property
    def columns(self) -> np.ndarray:
        """The DTW columns ``[D, S, L] (3, labels, n_max)`` after the last update: cumulative cost, sum
        and count of the log densities along each cell's best path."""
        return _kernels.columns(self._episode)

    def observation(self, state: State) -> np.ndarray:
        """The observation vector (n_channels,) of ``state``'s effector and C channels as the kernel
        sees it; with velocity channels this also records the sample for the next one's velocity."""
        P, Q = self._inputs(state)
        if not _kernels.observe(self._stack, self._episode, P, Q, self._values, float(state.t)):
            raise ValueError("state: the effector pose or a continuous channel has non-finite values")
        return self._episode.x + self._stack.origin

    def observed(self, state: State) -> tuple[_kernels.TubeStack, np.ndarray, np.ndarray]:
        """For a scorer of these tubes of its own (:mod:`pft.plan.online`): the stacked tubes, and
        ``state``'s observation minus their origin (n_channels,) and discrete slots (n_discrete,) as
        :meth:`observation` leaves them (the episode's arrays: the next sample overwrites them)."""
        self.observation(state)
        return self._stack, self._episode.x, self._episode.slots

    def _inputs(self, state: State) -> tuple[np.ndarray, np.ndarray]:
        """``state``'s ``P``, ``Q`` as float64 ``(n_points, n_dims)``, ``(n_points, 4)`` arrays (the kernel
        reads row 0) and its channel values into ``self._values``; the bound entry point checks no
        types and reads the arrays' rows unchecked, so this checks them."""
        if not isinstance(state, State):
            raise TypeError(f"state: expected a pft.State, got {type(state).__name__}")
        P, Q = state.P, state.Q
        if P.dtype is not _FLOAT or Q.dtype is not _FLOAT:
            P, Q = np.asarray(P, dtype=float), np.asarray(Q, dtype=float)
        if P.ndim != 2 or P.shape[1] != self._stack.n_dims or len(P) == 0:
            raise ValueError(f"state: positions have {P.shape[-1]} dimensions, the tubes {self._stack.n_dims}")
        if Q.ndim != 2 or Q.shape[1] != 4 or len(Q) == 0:
            raise ValueError(f"state: expected quaternions of shape (n_points, 4), got {Q.shape}")
        if self._episode.counters[_kernels.COUNT] == self._ring_size:
            self._episode = _kernels.grow_ring(self._episode)
            self._ring_size = len(self._episode.hist_t)
            self._entry = None
        if self._fills:
            self._load_channels(state)
        return P, Q

    def _load_channels(self, state: State) -> None:
        """``state``'s C then D values of the tubes' channels into ``self._values``."""
        values = self._values
        try:
            for i, kind, name in self._fills:
                values[i] = (state.C if kind == "C" else state.D)[name]
        except KeyError:
            C, D = self._channels
            kind, name = next((k, n) for _, k, n in self._fills if n not in (state.C if k == "C" else state.D))
            raise ValueError(f"state: no {kind} channel {name!r}; the tubes have C={list(C)}, D={list(D)}") from None

    def update(self, state: State) -> RecognitionResult:
        """Take one observation and return the posterior log likelihoods."""
        P, Q = self._inputs(state)
        t = float(state.t)
        t0 = t if self._t0 is None else self._t0
        T = len(self._label_tuple)
        n_star, ll = np.empty(T, dtype=np.int64), np.empty(T)
        rule = self._rule
        if self._entry is None:
            self._entry = _kernels.bind_step(self._stack, self._episode, self._values, n_star, ll) if rule is None \
                else unknown_step.bind(rule, self._stack, self._episode, self._values, n_star, ll)
        top = self._entry(P, Q, self._values, t, t - t0, n_star, ll)
        if top < 0:
            raise ValueError("state: the effector pose or a continuous channel has non-finite values")
        self._t0 = t0
        self._steps += 1
        elapsed = t - t0
        unknown = self._thesis(ll, n_star) if rule is None else float(rule.data[-1])
        best = UNKNOWN if unknown > ll[top] else self._label_tuple[top]
        decision = None if self._decider is None else self._decider.update(
            elapsed, best, margin(ll, unknown, top), float(n_star[top] + 1) / float(self._stack.lengths[top]))
        return fast_result(elapsed, self._steps, best, self._label_tuple, ll, unknown, n_star, self._stack.lengths,
                       decision)

    def run(self, traj: Trajectory) -> Iterator[RecognitionResult]:
        """Reset, then yield one result per sample of ``traj``."""
        self.reset()
        for state in traj.states():
            yield self.update(state)
