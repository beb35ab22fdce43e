"""The recognizer service: live state in, likelihoods out, for many robots at once.

Subscribes ``pft/robots/*/state`` (or the slice given by ``--robots``) and
``pft/robots/*/episode``. What happens to each robot's samples is its
:class:`~services.lifecycle.Lifecycle` (the states and transitions are drawn
there); this module only wires it to Zenoh and threads. In short: each robot
has its own episode (the rule is in :mod:`services.episodes`: explicit
``start``/``stop``/``reset`` messages, or automatically when the effector
starts moving after rest or a discrete channel changes). At episode start the
service uses ``pft.Recognizer(library, T(0))`` — the tubes of every task for
that initial environment — built ahead while the robot rested there, or built
at the start on the episode-start thread while that robot's samples wait
(other robots are not held up; an episode stopped before they arrive builds
them at the stop, so every sample is answered). It publishes them once on
``pft/robots/{robot}/tubes`` if that key has a subscriber (answering gets
there with the latest ones in any case, encoded on first demand), and then
publishes one :class:`~services.schema.LikelihoodsMessage` on
``pft/robots/{robot}/likelihoods`` for every state sample of the episode, and
when the library holds plans one :class:`~services.schema.PlanMessage` on
``pft/robots/{robot}/plan`` (:mod:`services.plan_recognition`).
Outside an episode nothing is published. With an empty library every
sample's likelihoods are ``{"unknown": 0.0}`` (everything is unknown).
Recognizers serving every robot (no ``--robots`` slice) divide the robots
among themselves (:mod:`services.pool`).

The library is fetched from the library service at start-up, again whenever a
``pft/library/changed`` notice arrives or a library service comes alive.
Running episodes are switched to the new library without dropping a sample:
a new recognizer is built for the episode's T(0) and fed the episode's
samples so far off the hot path; only the few samples that arrived meanwhile
are replayed under the robot's lock before the swap (an episode longer than
:data:`services.lifecycle.MAX_REPLAY` samples keeps its tubes until it ends).

Per sample the work is: decode and validate the JSON
(:func:`services.schema.decode_state`: one typed msgspec decode, whose Structs
check the meaning too), one
``Recognizer.update``, encode straight from the result's arrays
(:class:`services.likelihoods_encoder.LikelihoodsEncoder`, msgspec), put. Zenoh's
receiving thread only queues the samples (a ring channel, no GIL); all the
Python work runs on one "states" thread, so Zenoh's own work on the next
samples overlaps it (work in Zenoh's callback would serialize both on one
thread). ``latency_s`` in the
likelihoods counts from when that thread takes the sample off the queue.
A bad sample (invalid JSON, missing field, NaN, out of range, wrong quaternion
size, wrong dimension) is logged (at most once per reason every
:data:`services.node.WARN_PERIOD_S`), counted and dropped; the next good
sample is processed normally. Rejections have their own counters:
``bad_state``, ``state_too_large``, ``state_too_deep`` (refused before
decoding), ``time_backwards`` and ``seq_jump`` (:mod:`services.lifecycle`),
``robot_limit`` (a new robot beyond ``max_robots``), ``failed_state`` (a valid
sample the recognizer could not use). A robot silent for ``robot_idle_s`` is
forgotten (``robots_expired``), so made-up robot names cost nothing lasting.

Counters (``pft status``, ``pft/stats/recognizer/{id}``): ``states``,
``likelihoods``, the rejections above, ``missed_states`` (gaps in a robot's
``seq``: samples Zenoh dropped because this process fell behind),
``plans`` (plan messages), ``episodes`` (``episodes_ready``: of them, started with tubes built ahead;
``no_tubes``: no tubes for their environment), ``bad_episode`` (a malformed episode command),
``bad_switch`` (a running episode kept its old tubes), ``robots`` (tracked now),
``robots_moved_in``/``robots_moved_out`` (robots the pool moved to or from this recognizer; one moved in
starts an episode at its next sample unless it runs explicit episodes only and its last command was a stop),
``reloads``,
``tasks``, ``busy_us`` (time spent on the state samples) and ``states_cpu_us`` (CPU time of the thread that
takes them, read every :data:`CPU_EVERY` samples: unlike ``busy_us`` it does not count the time other
processes held the core).
"""

from __future__ import annotations

import functools
import gc
import logging
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np
import zenoh

from pft import FlowTube, Recognizer, State, TaskLibrary, open_set
from pft.recognize import TAU

from . import client, keys, plan_recognition, schema
from .args import DEFAULT_MAX_ROBOTS, DEFAULT_ROBOT_IDLE_S, add_recognizer_args, rule_from_args, script_args
from .episodes import EpisodeRule
from .lifecycle import Job, Phase
from .node import WARN_PERIOD_S, Node, reply, run_service
from .pool import CACHE_MAX, Pool
from .robot_stream import RobotStream
from .session import ZenohOptions, options_from_args
from .supervisor import await_turn

log = logging.getLogger(__name__)

# samples queued for the states thread at most: 3.3 s of ten robots at 500 Hz, older ones are of no use online,
# and each holds a few hundred bytes in Zenoh's ring, which stay resident once it has filled
QUEUE = 1 << 14
RELOAD_DEBOUNCE_S = 0.05   # change notices arriving within this window cause one reload
SWEEP_PERIOD_S = 1.0       # how often silent robots are looked for
CPU_EVERY = 16             # states_cpu_us is read every this many samples (a power of two)


@functools.cache   # once per process: a spare has done it before it was handed over
def warm_up() -> None:
    """Run one tiny recognition per channel layout so the compiled kernel (numba) is loaded before
    the first live sample; otherwise that sample waits for compilation and a 500 Hz stream backs up."""
    for n_dims, orientation in ((2, False), (3, False), (3, True)):
        d = n_dims + (4 if orientation else 0)
        mean = np.zeros((3, d))
        if orientation:
            mean[:, n_dims] = 1.0
        tube = FlowTube.from_moments(mean, np.broadcast_to(np.eye(d), (3, d, d)), np.arange(3.0), np.ones(3),
                                     n_dims=n_dims, has_orientation=orientation)
        rec = Recognizer.from_tubes({"warm": tube})
        state = State(t=0.0, P=np.zeros((1, n_dims)), Q=np.array([[1.0, 0.0, 0.0, 0.0]]), names=("effector",))
        rec.update(state)
        rec.update(State(t=0.1, P=state.P, Q=state.Q, names=state.names))


def build_recognizer(library: TaskLibrary, environment: State, tau: float,
                     unknown_rule: str = open_set.DEFAULT_RULE) -> Recognizer | None:
    """``Recognizer(library, T(0))``, or None for an empty library; with the plans' recognizer beside it
    when the library holds plans (:mod:`services.plan_recognition`)."""
    return plan_recognition.build(library, environment, tau, unknown_rule)


class RecognizerService:
    """Subscriptions, threads and library reloads of one recognizer process, driving one
    :class:`~services.lifecycle.Lifecycle` per robot."""

    def __init__(self, node: Node, *, robots: str = keys.state_key(keys.ANY), rule: EpisodeRule = EpisodeRule(),
                 tau: float = TAU, unknown_rule: str = open_set.DEFAULT_RULE, max_robots: int = DEFAULT_MAX_ROBOTS,
                 robot_idle_s: float = DEFAULT_ROBOT_IDLE_S) -> None:
        if not robots.endswith("/state"):
            raise ValueError(f"robots: expected a key expression ending in /state, got {robots!r}")
        if max_robots < 1 or not robot_idle_s > 0:
            raise ValueError(f"max_robots, robot_idle_s: expected >= 1 and > 0, got {max_robots}, {robot_idle_s}")
        open_set.check_rule(unknown_rule, tau)
        self.node, self.rule, self.tau, self.unknown_rule = node, rule, float(tau), unknown_rule
        self.max_robots, self.robot_idle_s = int(max_robots), float(robot_idle_s)
        self._swept = time.perf_counter()
        self._limit_warned = -WARN_PERIOD_S
        warm_up()
        self.library = TaskLibrary()
        self.revision = -1                       # bumped on every local reload
        self.loaded = threading.Event()          # set after the first successful fetch
        self.streams: dict[str, RobotStream] = {}
        self._streams_lock = threading.Lock()    # new streams and library revisions, in one order
        self._reload = threading.Event()
        self.side = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tubes")
        self.builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-start")
        self._worker = threading.Thread(target=self._reload_loop, name="library-reload", daemon=True)
        s = node.session
        # States and episode commands come through one subscription and one queue, in the order they
        # arrived: with two, a "stop" could overtake the last states queued before it.
        # "$*e" is the chunk of both names, and of no other topic
        # (tests/test_schema.py holds the topics to that). Zenoh's receiving thread only queues
        # (no GIL); this process' Python work runs on the "states" thread, alongside it. A ring, not a
        # FIFO: when full it drops the oldest (missed_states counts them) rather than block Zenoh's
        # receiving thread, which would stall library notices and queries too.
        self._samples = s.declare_subscriber(keys.sibling(robots, "$*e"), zenoh.handlers.RingChannel(QUEUE))
        self._states = threading.Thread(target=self._drain, name="states", daemon=True)
        self._subs = [
            s.declare_subscriber(keys.LIBRARY_CHANGED, self._on_change),
            s.liveliness().declare_subscriber(keys.alive_key("library", keys.ANY), self._on_library_alive,
                                              history=True),
        ]
        self._tubes_q = s.declare_queryable(keys.sibling(robots, "tubes"), self._on_tubes_query)
        self._moved_in: set[str] = set()      # robots the pool moved here, until their next sample
        self._explicit: dict[str, bool] = {}  # explicit episode running, on robots others serve
        # a hand-written slice is served whole; every robot: shared with the other recognizers
        self.pool = Pool(s, node.id, self._on_moved) if robots == keys.state_key(keys.ANY) else None
        self._reload.set()
        self._worker.start()
        self._states.start()

    def _drain(self) -> None:
        """Take the queued state and episode samples in order until the subscription is undeclared."""
        counters, n = self.node.counters, 0
        for sample in self._samples:
            n += 1
            if not n & CPU_EVERY - 1:   # a clock read per sample would cost more than the figure resolves
                counters["states_cpu_us"] = time.thread_time_ns() // 1000
            key = str(sample.key_expr)
            try:
                if key.endswith("/state"):
                    self._on_state(key, sample)
                elif key.endswith("/episode"):
                    self._on_episode(key, sample)
            except Exception:  # noqa: BLE001 - nothing may stop the stream of every robot
                log.exception("unexpected error on %s", sample.key_expr)

    # -- streams -----------------------------------------------------------------------
    def stream(self, robot: str) -> RobotStream | None:
        """The robot's stream, made on its first sample; None (counted ``robot_limit``) when
        ``max_robots`` are tracked and none of them has been silent for ``robot_idle_s``."""
        stream = self.streams.get(robot)
        if stream is None:
            with self._streams_lock:
                stream = self.streams.get(robot)
                if stream is None:
                    if len(self.streams) >= self.max_robots and not self._expire(time.perf_counter()):
                        self._refuse(robot)
                        return None
                    stream = RobotStream(robot, self, self.library, self.revision)
                    self.streams[robot] = stream
                    self.node.counters["robots"] = len(self.streams)
                    log.info("new robot %s", robot)
        return stream

    def _refuse(self, robot: str) -> None:
        self.node.count("robot_limit")
        now = time.monotonic()
        if now - self._limit_warned >= WARN_PERIOD_S:
            self._limit_warned = now
            log.warning("robot %s refused: %d robots tracked (--max-robots)", robot, len(self.streams))

    def _expire(self, now: float) -> int:
        """Forget the robots silent for ``robot_idle_s`` (none whose tubes are being built); how many.
        Called with the streams lock held, on the states thread, so no sample is using them."""
        silent = [r for r, s in self.streams.items()
                  if now - s.last_seen > self.robot_idle_s and s.lifecycle.phase is not Phase.STARTING]
        for robot in silent:
            self.streams.pop(robot).close()
        if silent:
            self.node.count("robots_expired", len(silent))
            self.node.counters["robots"] = len(self.streams)
            log.info("forgot %d silent robots (%d tracked)", len(silent), len(self.streams))
        return len(silent)

    def _sweep(self, now: float) -> None:
        self._swept = now
        with self._streams_lock:
            self._expire(now)

    def build(self, library: TaskLibrary, environment: State) -> Recognizer | None:
        """The tubes of every task for ``environment`` (the lifecycles' builder)."""
        return build_recognizer(library, environment, self.tau, self.unknown_rule)

    def run(self, stream: RobotStream, job: Job | None) -> None:
        """Run a lifecycle's ``job`` and the jobs it leads to on this thread: each build outside the robot's
        lock (other robots' samples go on meanwhile), its result under it."""
        lifecycle = stream.lifecycle
        while job is not None:
            t0 = time.perf_counter()
            try:
                recognizer, error = lifecycle.build(job), None
            except Exception as exc:  # noqa: BLE001 - the lifecycle reports it (bad_episode, bad_switch)
                recognizer, error = None, exc
            try:
                with stream.lock:
                    job = lifecycle.on_tubes_ready(job, recognizer, error, time.perf_counter() - t0)
            except Exception:  # noqa: BLE001 - on the episode-start thread nobody else would see it
                log.exception("robot %s: %s not applied", stream.robot, type(job).__name__)
                return

    def _on_state(self, key: str, sample: zenoh.Sample) -> None:
        received = time.perf_counter()
        robot = key.split("/", 3)[2]
        if self.pool is not None and not self.pool.owns(robot):
            return
        try:
            name, seq, state = schema.decode_state(sample.payload.to_bytes(), robot=robot)
            if name != robot:
                raise schema.PayloadError(f"state.robot: {name!r} does not match the key's robot {robot!r}")
        except schema.PayloadError as exc:
            self.node.bad_input("state", exc, key)
            return
        counters = self.node.counters
        stream = self.streams.get(robot)
        if stream is None:
            stream = self.stream(robot)
        elif stream.publishers is None:
            stream.declare()
        if received - self._swept > SWEEP_PERIOD_S:
            self._sweep(received)
        if stream is None:
            return
        counters["states"] += 1
        stream.last_seen = received
        try:
            with stream.lock:
                if self._moved_in and robot in self._moved_in:
                    self._restart_moved(stream, seq)
                stream.lifecycle.on_state(seq, state, received)
        except Exception as exc:  # one bad sample or one broken tube must not stop the stream
            counters["failed_state"] += 1
            stream.warn("update", "sample %d not recognized: %s", seq, exc)
        # Time spent in this callback, so `pft status` shows how loaded the recognizer is.
        counters["busy_us"] += int((time.perf_counter() - received) * 1e6)

    def _on_episode(self, key: str, sample: zenoh.Sample) -> None:
        robot = key.split("/", 3)[2]
        if self.pool is not None and not self.pool.owns(robot):
            self._note_command(robot, sample)
            return
        try:
            msg = schema.decode(sample.payload.to_bytes(), schema.EpisodeMessage)
        except schema.PayloadError as exc:
            self.node.bad_input("episode", exc, key)
            return
        stream = self.stream(robot)
        if stream is None:
            return
        if stream.publishers is None:
            stream.declare()
        with stream.lock:
            stream.lifecycle.on_command(msg.command)
        log.info("robot %s: episode command %s", robot, msg.command)

    # -- robots moving between the recognizers of the pool -----------------------------------
    def _note_command(self, robot: str, sample: zenoh.Sample) -> None:
        """Whether an explicit episode runs on a robot another recognizer serves (its owner counts bad ones)."""
        try:
            command = schema.decode(sample.payload.to_bytes(), schema.EpisodeMessage).command
        except schema.PayloadError:
            return
        if len(self._explicit) >= CACHE_MAX:
            self._explicit.clear()
        self._explicit[robot] = command != "stop"

    def _on_moved(self, gained: list[str], lost: list[str]) -> None:
        """The pool moved robots (on the states thread): stop and drop the streams of those lost; those gained
        start an episode at their next sample (:meth:`_restart_moved`)."""
        for robot in lost:
            with self._streams_lock:
                stream = self.streams.pop(robot, None)
            if stream is not None:
                with stream.lock:   # samples waiting for their tubes are still answered, at the stop
                    self._explicit[robot] = stream.lifecycle.tracker.explicit   # in case it comes back
                    stream.lifecycle.on_command("stop")
                self.builder.submit(stream.close)   # after the builds already out for it
            self.node.count("robots_moved_out")
            log.info("robot %s: now served by another recognizer", robot)
        self._moved_in.update(gained)

    def _restart_moved(self, stream: RobotStream, seq: int) -> None:
        """A robot that moved here: the episode that may run elsewhere restarts at this sample (reported)."""
        self._moved_in.discard(stream.robot)
        self.node.count("robots_moved_in")
        running = self._explicit.pop(stream.robot, None)
        # an episode may run elsewhere unless explicit-only and seen stopped; at rest, the automatic rule ends it
        if running or self.rule.auto or running is None:
            stream.lifecycle.on_command("start")
            log.warning("robot %s: moved to this recognizer; its episode restarts at sample %d", stream.robot, seq)
        else:
            log.info("robot %s: moved to this recognizer at sample %d", stream.robot, seq)

    def _on_tubes_query(self, query: zenoh.Query) -> None:
        wanted = zenoh.KeyExpr(str(query.key_expr))
        for robot, stream in list(self.streams.items()):
            if not wanted.intersects(zenoh.KeyExpr(keys.tubes_key(robot))):
                continue
            data, message = stream.tubes_json, stream.tubes_message
            if data is None and message is not None:
                data = stream.encoded_tubes(message)
            if data is not None:
                reply(query, keys.tubes_key(robot), data)

    # -- library reloads -------------------------------------------------------------------
    def _on_change(self, sample: zenoh.Sample) -> None:
        try:
            notice = schema.decode(sample.payload.to_bytes(), schema.ChangeNotice)
        except schema.PayloadError as exc:
            self.node.bad_input("changed", exc)
            return
        log.info("library changed: %s %r (revision %d)", notice.action, notice.label, notice.revision)
        self._reload.set()

    def _on_library_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._reload.set()

    def _reload_loop(self) -> None:
        while not self.node.stop.is_set():
            if not self._reload.wait(1.0):
                continue
            time.sleep(RELOAD_DEBOUNCE_S)
            self._reload.clear()
            try:
                self.reload()
            except client.ServiceError as exc:
                log.info("library not reachable yet: %s", exc)
            except Exception:
                log.exception("library reload failed")
            if self.pool is not None:
                self.pool.join()   # after the first load: a member that joins can answer at once

    def reload(self) -> None:
        """Fetch the whole library and switch every stream to it (running episodes without dropping a sample)."""
        try:
            entries = client.get_entries(self.node.session, timeout=5.0,
                                         on_bad=lambda label, exc: self.node.bad_input("task", f"{label}: {exc}"))
        except client.ServiceError as exc:
            # An empty library answers nothing, and so does a library that is down or slow: only the
            # first is a reason to drop every task.
            log.warning("%s; keeping the %d tasks loaded", exc, len(self.library))
            self.node.count("reload_no_library")
            return
        library = TaskLibrary(entries)
        freeze_heap()   # the library lives until the next reload
        with self._streams_lock:   # a stream made from now on starts with this library
            self.library, self.revision = library, self.revision + 1
            streams, revision = list(self.streams.values()), self.revision
        self.loaded.set()
        self.node.count("reloads")
        self.node.counters["tasks"] = len(entries)
        log.info("library loaded: %d tasks %s", len(entries), library.labels)
        for stream in streams:
            with stream.lock:
                job = stream.lifecycle.on_library(library, revision)
            self.run(stream, job)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.leave()       # the others take this recognizer's robots at once
        self._samples.undeclare()   # ends _drain
        self._states.join(timeout=5.0)
        for sub in self._subs:
            sub.undeclare()
        self._tubes_q.undeclare()
        self.builder.shutdown(wait=True)
        self.side.shutdown(wait=True)
        for stream in self.streams.values():
            stream.close()


def freeze_heap() -> None:
    """Move every object alive now (modules, numba, the library) out of the cycle collector's view.

    A full collection over a fresh recognizer's tracked objects, mid-stream, is a latency spike
    for every robot. Frozen objects are still freed by reference counting. Unfreezing first lets this collection reclaim cycles left
    by the library and recognizers a reload replaced, so reloads do not accumulate memory.
    """
    gc.unfreeze()
    gc.collect()
    gc.freeze()


def main(options: ZenohOptions | None = None, *, robots: str | None = None, rule: EpisodeRule = EpisodeRule(),
         tau: float | None = None, unknown_rule: str | None = None, max_robots: int = DEFAULT_MAX_ROBOTS,
         robot_idle_s: float = DEFAULT_ROBOT_IDLE_S,
         id: str | None = None, ready: Callable[[RecognizerService], None] | None = None) -> int:
    """Run the recognizer service until SIGINT/SIGTERM (``robots``/``tau``/``unknown_rule`` None: every robot,
    pft's τ, :data:`pft.open_set.DEFAULT_RULE`);
    ``ready(service)`` is called once the service is declared, before its token is announced."""
    # A thread building tubes holds the GIL for up to the switch interval before the states thread
    # gets it back; a short interval keeps tube builds out of every other stream's latency.
    sys.setswitchinterval(0.001)
    warm_up()
    freeze_heap()
    await_turn()   # a spare of the supervisor waits here, its imports and kernels loaded
    robots = robots or keys.state_key(keys.ANY)
    tau = TAU if tau is None else tau
    unknown_rule = open_set.DEFAULT_RULE if unknown_rule is None else unknown_rule

    def start(node: Node) -> RecognizerService:
        service = RecognizerService(node, robots=robots, rule=rule, tau=tau, unknown_rule=unknown_rule,
                                    max_robots=max_robots, robot_idle_s=robot_idle_s)
        if ready is not None:
            ready(service)
        return service

    return run_service("recognizer", options, id, start,
                       lambda node: f"recognizer {node.id} on {robots} (auto episodes: {rule.auto})")


if __name__ == "__main__":
    _a = script_args(add_recognizer_args, __doc__)
    raise SystemExit(main(options_from_args(_a), robots=_a.robots, rule=rule_from_args(_a), tau=_a.tau,
                          unknown_rule=_a.unknown_rule,
                          max_robots=_a.max_robots, robot_idle_s=_a.robot_idle_s, id=_a.id))
