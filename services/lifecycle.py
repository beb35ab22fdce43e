"""The recognizer service's per-robot lifecycle: episodes, their tubes and library switches (no Zenoh, no threads).

One :class:`Lifecycle` per robot. It is driven by four kinds of event and
answers through an :class:`Effects` object (the service's publishers and
episode-start thread; fakes in the tests):

- :meth:`Lifecycle.on_state`: a decoded state sample (the hot path);
- :meth:`Lifecycle.on_command`: an episode command (``start``/``stop``/``reset``);
- :meth:`Lifecycle.on_tubes_ready`: the result of a :data:`Job` it asked for,
  built elsewhere with :meth:`Lifecycle.build`;
- :meth:`Lifecycle.on_library`: a new library revision.

When episodes start and stop is the :class:`~services.episodes.EpisodeTracker`'s
rule. The lifecycle has two state variables, the episode's :class:`Phase`
and the slot of tubes built ahead (:class:`Ahead`)::

        ┌───────────── start, tubes built ahead fit T(0) ─────────────┐
        │                                                             ▼
      IDLE ── start ──► STARTING ── tubes ready (BuildStart) ──► RUNNING ──┐ library reload:
       ▲ ▲                 │                                     │  ▲      │ Switch built,
       │ └───── stop ──────┘ tubes built at the stop,            │  └──────┘ then swapped in
       │                     every waiting sample answered       │
       └─────────────────────────── stop ────────────────────────┘

      NONE ── idle sample (not the robot's first), READY_PERIOD_S after the last build ──► BUILDING
      BUILDING ── tubes ready, the library unchanged ──► READY
      BUILDING ── build failed, or the library changed ──► NONE
      READY ── episode start (used or not), rest pose moved, library reload ──► NONE

Within an episode time runs forward: a sample older than the episode's last
is dropped and counted (``time_backwards``); a jump in ``seq`` larger than
:data:`MAX_SEQ_GAP` is a restarted or forged stream (``seq_jump``), not
missed samples.

In IDLE no sample is answered; in STARTING each is kept until the tubes come
(or the episode stops) and then answered in order; in RUNNING each is
answered at once. Tubes built ahead serve an episode starting where no point
moved more than the rule's ``move_threshold`` nor turned more than
``READY_ROTATION_RAD`` since they were built. A transition not drawn here
raises :class:`LifecycleError`; results of jobs that events overtook (the
episode ended, another started, a newer library came) are dropped.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, NamedTuple, Protocol, Union

import numpy as np

from pft import RecognitionResult, Recognizer, State, TaskLibrary

if TYPE_CHECKING:  # annotations only: pft.plan is not imported by a recognizer without plans
    from pft.plan.online import PlanResult

from .episodes import EpisodeRule, EpisodeTracker
from .schema import EPISODE_COMMANDS

log = logging.getLogger(__name__)

READY_ROTATION_RAD = 0.02   # tubes built ahead serve an episode whose points turned at most this much
READY_PERIOD_S = 0.5        # at most one build ahead per robot in this period
MAX_SEQ_GAP = 1 << 16      # more samples than the recognizer's queue holds: a jump beyond is no loss of ours
MAX_REPLAY = 10_000         # samples of a running episode kept for replay after a library change (20 s at 500 Hz)


class LifecycleError(RuntimeError):
    """An event that has no transition from the current state."""


class Phase(enum.Enum):
    """Where a robot's episode is."""

    IDLE = "idle"           # no episode: samples only feed the tubes built ahead
    STARTING = "starting"   # an episode whose tubes are being built; its samples wait
    RUNNING = "running"     # an episode with its tubes; every sample answered at once


class Ahead(enum.Enum):
    """The tubes built ahead while the robot rests."""

    NONE = "none"
    BUILDING = "building"   # a BuildAhead job is out
    READY = "ready"         # built for :attr:`Lifecycle.ready`'s environment and the current revision


# Enum member lookup is a descriptor call in Python 3.11, so the per-sample path compares with these.
_IDLE, _STARTING, _BUILDING, _READY = Phase.IDLE, Phase.STARTING, Ahead.BUILDING, Ahead.READY

_PHASES = {
    (Phase.IDLE, "start_ready"): Phase.RUNNING,
    (Phase.IDLE, "start"): Phase.STARTING,
    (Phase.STARTING, "tubes"): Phase.RUNNING,
    (Phase.STARTING, "stop"): Phase.IDLE,
    (Phase.RUNNING, "switch"): Phase.RUNNING,
    (Phase.RUNNING, "stop"): Phase.IDLE,
}
_AHEAD = {
    (Ahead.NONE, "build"): Ahead.BUILDING,
    (Ahead.BUILDING, "built"): Ahead.READY,
    (Ahead.BUILDING, "dropped"): Ahead.NONE,
    (Ahead.READY, "dropped"): Ahead.NONE,
}


@dataclass(frozen=True, eq=False)
class BuildAhead:
    """Tubes for the pose an idle robot rests in, for an episode that may start there."""

    library: TaskLibrary
    revision: int
    environment: State


@dataclass(frozen=True, eq=False)
class BuildStart:
    """Tubes for the T(0) of ``episode``, whose samples wait for them."""

    episode: int
    library: TaskLibrary
    revision: int
    environment: State


@dataclass(frozen=True, eq=False)
class Switch:
    """A recognizer of a newer library for the running ``episode``, fed its first ``len(history)`` samples."""

    episode: int
    library: TaskLibrary
    revision: int
    environment: State
    history: tuple[tuple, ...]   # State fields (t, P, Q, names, C, D) per sample


Job = Union[BuildAhead, BuildStart, Switch]


class Ready(NamedTuple):
    """Tubes built ahead: the recognizer (None for an empty library) for ``environment`` at ``revision``."""

    environment: State
    revision: int
    recognizer: Recognizer | None


class Effects(Protocol):
    """What a lifecycle asks of its service; every call comes under the robot's lock."""

    def answer(self, episode: int, seq: int, t: float, result: RecognitionResult | None,
               received: float) -> None:
        """Publish the likelihoods of sample ``seq`` (``result`` None: everything unknown)."""

    def plan(self, episode: int, seq: int, t: float, result: PlanResult) -> None:
        """Publish the plan belief after sample ``seq`` (only for recognizers with plans)."""

    def tubes(self, episode: int, recognizer: Recognizer | None, environment: State) -> None:
        """The episode's tubes are new (episode start or library switch)."""

    def submit(self, job: Job) -> None:
        """Run :meth:`Lifecycle.build` on ``job`` off the hot path, then :meth:`Lifecycle.on_tubes_ready`."""

    def count(self, counter: str, n: int = 1) -> None:
        """Add ``n`` to a service counter."""

    def warn(self, reason: str, message: str, *args: object) -> None:
        """Log a warning about this robot (rate-limited per ``reason``)."""


Builder = Callable[[TaskLibrary, State], Union[Recognizer, None]]


class Lifecycle:
    """Episode, tubes and library revision of one robot (not thread-safe: the caller holds one lock).

    Parameters
    ----------
    robot : the robot's name, for the log
    rule : when episodes start and stop
    effects : where answers, tubes, jobs, counts and warnings go
    build : ``Recognizer(library, T(0))`` or None for an empty library; may raise for an environment
        without a task's objects
    library, revision : the library in force and its revision (bumped by every reload)
    clock : seconds, monotonic; paces the builds ahead
    """

    def __init__(self, robot: str, rule: EpisodeRule, effects: Effects, *, build: Builder,
                 library: TaskLibrary, revision: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.robot, self.rule = robot, rule
        self.tracker = EpisodeTracker(rule)
        self.phase, self.ahead = Phase.IDLE, Ahead.NONE
        self.library, self.revision = library, revision
        self.episode = 0
        self.environment: State | None = None       # T(0) of the current or last episode
        self.recognizer: Recognizer | None = None   # the episode's, once its tubes are there
        self.tubes_revision = -1                    # library revision of the episode's tubes
        self.history: list[tuple] = []              # State fields of the episode's samples, for a Switch
        self.ready: Ready | None = None             # set while ahead is READY
        self.last_seq = -1
        self.last_t = -math.inf                     # time of the episode's last sample
        self._pending: list[tuple[int, float, tuple[State, ...], float]] = []   # (seq, t, feed, received)
        self._prepared_at = -math.inf
        self._rested = False                        # an idle sample came: the next one may build ahead
        self._effects, self._builder, self._clock = effects, build, clock
        self._answer, self._count = effects.answer, effects.count

    # -- events ----------------------------------------------------------------------
    def on_state(self, seq: int, state: State, received: float) -> None:
        """One state sample, ``seq`` its number in the robot's stream, ``received`` its perf_counter()."""
        if state.t < self.last_t and self.phase is not _IDLE:
            self._count("time_backwards")
            self._effects.warn("time", "sample %d at t=%.6g s is before the episode's last at %.6g s; dropped",
                               seq, state.t, self.last_t)
            return
        self.last_t = state.t
        last, self.last_seq = self.last_seq, seq
        if seq > last + 1 and last >= 0:
            self._count_gap(seq - last - 1)
        decision = self.tracker.observe(state)
        action = decision.action
        if action == "idle":
            self._rest(state)
            return
        if action == "stop":
            self._end()
            return
        if action == "start":
            self._start(decision.environment)
        feed = decision.feed
        history = self.history
        for s in feed:
            if len(history) < MAX_REPLAY:
                # a plain tuple, not the State: the cycle collector stops tracking it after one pass
                history.append((s.t, s.P, s.Q, s.names, s.C, s.D))
        if self.phase is _STARTING:
            self._pending.append((seq, state.t, feed, received))
            return
        self._recognize(seq, state.t, feed, received)

    def _count_gap(self, gap: int) -> None:
        """Count the ``gap`` samples missing before this one in ``seq``: lost upstream (this process fell behind),
        or a restarted or forged stream beyond :data:`MAX_SEQ_GAP`."""
        if gap > MAX_SEQ_GAP:
            self._count("seq_jump")
        else:
            self._count("missed_states", gap)

    def on_command(self, command: str) -> None:
        """An episode command: ``start`` (the next sample is T(0)), ``stop`` or ``reset`` (stop, then start)."""
        if command not in EPISODE_COMMANDS:
            raise ValueError(f"episode.command: expected one of {list(EPISODE_COMMANDS)}, got {command!r}")
        if self.tracker.command(command):
            self._end()

    def on_library(self, library: TaskLibrary, revision: int) -> Switch | None:
        """A new library; returns the :class:`Switch` the running episode needs, to be built and handed to
        :meth:`on_tubes_ready` (None: nothing to switch; a STARTING episode switches once its tubes come)."""
        if revision <= self.revision:
            raise LifecycleError(f"revision: library revision {revision} after {self.revision}")
        self.library, self.revision = library, revision
        if self.ahead is Ahead.READY:
            self._drop_ready()
        return self._switch()

    def on_tubes_ready(self, job: Job, recognizer: Recognizer | None, error: Exception | None = None,
                       built_s: float = 0.0) -> Job | None:
        """The result of ``job`` (``error``: what :meth:`build` raised, ``built_s``: how long it took, for the
        log). Returns a follow-up job (a Switch when the library changed during a BuildStart) or None."""
        if isinstance(job, BuildStart):
            return self._started(job, recognizer, error, built_s)
        if isinstance(job, Switch):
            self._switched(job, recognizer, error)
            return None
        if isinstance(job, BuildAhead):
            self._built_ahead(job, recognizer, error)
            return None
        raise TypeError(f"job: expected BuildAhead, BuildStart or Switch, got {type(job).__name__}")

    def build(self, job: Job) -> Recognizer | None:
        """The recognizer ``job`` asks for. Reads only ``job``, so it runs outside the robot's lock."""
        recognizer = self._builder(job.library, job.environment)
        if isinstance(job, Switch):
            _feed(recognizer, job.history)
        return recognizer

    # -- transitions ---------------------------------------------------------------------
    def _go(self, event: str) -> None:
        try:
            self.phase = _PHASES[self.phase, event]
        except KeyError:
            raise LifecycleError(f"robot {self.robot}: no transition {event!r} from {self.phase.name}") from None

    def _go_ahead(self, event: str) -> None:
        try:
            self.ahead = _AHEAD[self.ahead, event]
        except KeyError:
            raise LifecycleError(f"robot {self.robot}: no tubes-ahead transition {event!r} from "
                                 f"{self.ahead.name}") from None

    def _start(self, environment: State) -> None:
        """Begin an episode with the tubes built ahead if they fit, else ask for them (the samples wait)."""
        self.episode += 1
        self.environment, self.recognizer, self.history = environment, None, []
        self._count("episodes")
        ready = self.ready
        if self.ahead is Ahead.READY:
            self._drop_ready()
            if fits(ready.environment, environment, self.rule.move_threshold):
                self._go("start_ready")
                self.recognizer, self.tubes_revision = ready.recognizer, ready.revision
                self._count("episodes_ready")
                self._effects.tubes(self.episode, self.recognizer, environment)
                return
        self._go("start")
        self._effects.submit(BuildStart(self.episode, self.library, self.revision, environment))

    def _started(self, job: BuildStart, recognizer: Recognizer | None, error: Exception | None,
                 built_s: float) -> Job | None:
        if job.episode > self.episode:
            raise LifecycleError(f"robot {self.robot}: tubes for episode {job.episode}, which has not begun")
        if job.episode != self.episode or self.phase is not Phase.STARTING:
            return None   # ended (its samples answered at the stop) or restarted meanwhile
        waited = self._attach(recognizer, job.revision, error)
        self._go("tubes")
        log.info("robot %s: episode %d started (%d tasks; tubes built in %.1f ms, %d samples waited)",
                 self.robot, job.episode, len(job.library), built_s * 1e3, waited)
        return self._switch() if job.revision != self.revision else None

    def _attach(self, recognizer: Recognizer | None, revision: int, error: Exception | None) -> int:
        """Give the episode its recognizer and answer the samples that waited for it; returns how many."""
        if error is not None:
            self._count("no_tubes")
            self._effects.warn("build", "episode %d: no tubes for this environment (%s); its samples are unknown",
                               self.episode, error)
            recognizer = None
        self.recognizer, self.tubes_revision = recognizer, revision
        # tubes first: a client acting on the likelihoods below (the executor's offer) finds them in place
        self._effects.tubes(self.episode, recognizer, self.environment)
        pending, self._pending = self._pending, []
        for seq, t, feed, received in pending:
            self._recognize(seq, t, feed, received)
        return len(pending)

    def _recognize(self, seq: int, t: float, feed: tuple[State, ...], received: float) -> None:
        result = None
        recognizer = self.recognizer
        if recognizer is not None:
            for s in feed:
                result = recognizer.update(s)
        self._answer(self.episode, seq, t, result, received)
        plan = getattr(recognizer, "plan_result", None)   # set by services.plan_recognition.WithPlans
        if plan is not None:
            self._effects.plan(self.episode, seq, t, plan)

    def _end(self) -> None:
        if self.phase is Phase.STARTING:
            # it ends before its tubes came: build them here, so that every sample is still answered
            try:
                recognizer, error = self._builder(self.library, self.environment), None
            except Exception as exc:  # noqa: BLE001 - reported as a bad episode, its samples unknown
                recognizer, error = None, exc
            self._attach(recognizer, self.revision, error)
        self._go("stop")
        log.info("robot %s: episode %d ended after %d samples", self.robot, self.episode, len(self.history))
        self.recognizer, self.history = None, []

    def _switch(self) -> Switch | None:
        if self.phase is not Phase.RUNNING or self.tubes_revision == self.revision:
            return None
        if len(self.history) >= MAX_REPLAY:
            log.info("robot %s: episode %d is too long to replay; the new library applies from the next episode",
                     self.robot, self.episode)
            return None
        return Switch(self.episode, self.library, self.revision, self.environment, tuple(self.history))

    def _switched(self, job: Switch, recognizer: Recognizer | None, error: Exception | None) -> None:
        if job.episode != self.episode or self.phase is not Phase.RUNNING or job.revision <= self.tubes_revision:
            return   # the episode ended, or newer tubes came meanwhile
        if error is not None:
            self._count("bad_switch")
            self._effects.warn("switch", "could not switch to the new library: %s", error)
            return
        _feed(recognizer, self.history[len(job.history):])   # the samples that came during the build
        self._go("switch")
        self.recognizer, self.tubes_revision = recognizer, job.revision
        self._effects.tubes(self.episode, recognizer, self.environment)
        log.info("robot %s: episode %d switched to the new library after %d samples", self.robot, job.episode,
                 len(job.history))

    def _rest(self, state: State) -> None:
        """While the robot is idle, keep tubes built for where it rests (objects included, not only the
        effector), so an episode starting from there needs no build."""
        ahead = self.ahead
        if ahead is _BUILDING:
            return
        if ahead is _READY:
            if fits(self.ready.environment, state, self.rule.move_threshold):
                return
            self._drop_ready()   # the rest pose moved beyond tolerance
        if not self._rested:   # a name that sends one sample and no more is not worth tubes
            self._rested = True
            return
        now = self._clock()
        if now - self._prepared_at < READY_PERIOD_S:   # things keep moving: do not build on every sample
            return
        self._prepared_at = now
        self._go_ahead("build")
        self._effects.submit(BuildAhead(self.library, self.revision, state))

    def _built_ahead(self, job: BuildAhead, recognizer: Recognizer | None, error: Exception | None) -> None:
        if self.ahead is not Ahead.BUILDING:
            raise LifecycleError(f"robot {self.robot}: tubes built ahead that were not asked for")
        if error is not None or job.revision != self.revision:
            self._go_ahead("dropped")   # an episode start builds again and reports a failure
            return
        self._go_ahead("built")
        self.ready = Ready(job.environment, job.revision, recognizer)

    def _drop_ready(self) -> None:
        self._go_ahead("dropped")
        self.ready = None


def fits(built_for: State, environment: State, move_threshold: float) -> bool:
    """Whether tubes built for ``built_for`` serve an episode starting in ``environment``: the same points,
    none moved more than ``move_threshold`` (position units) nor turned more than READY_ROTATION_RAD."""
    if built_for.names != environment.names or built_for.P.shape != environment.P.shape:
        return False
    if float(np.max(np.abs(built_for.P - environment.P))) > move_threshold:
        return False
    dots = np.abs(np.einsum("ij,ij->i", built_for.Q, environment.Q))   # |q·q'|: q and -q are one rotation
    return bool(np.all(dots >= math.cos(READY_ROTATION_RAD / 2)))


def _feed(recognizer: Recognizer | None, history: list[tuple] | tuple[tuple, ...]) -> None:
    if recognizer is not None:
        for fields in history:
            recognizer.update(State(*fields))
