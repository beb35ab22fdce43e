"""The recognizer service: live state in, likelihoods out, for many robots at once.

Subscribes ``pft/robots/*/state`` (or the slice given by ``--robots``) and
``pft/robots/*/episode``. Each robot has its own episode (the rule is in
:mod:`services.episodes`: explicit ``start``/``stop``/``reset`` messages, or
automatically when the effector starts moving after rest or a discrete
channel changes). At episode start the service builds
``pft.Recognizer(library, T(0))`` — the tubes of every task for that initial
environment. While a robot is idle the service builds them ahead for the
pose it rests in (on its episode-start thread, at most every
``READY_PERIOD_S``), and an episode starting where no point moved more than
the episode rule's ``move_threshold`` (nor turned more than
``READY_ROTATION_RAD``) uses them at once; otherwise they are built at the
start on that thread (the robot's samples arriving meanwhile wait and are
then answered in order; other robots are not held up; an episode stopped
before they arrive builds them at the stop, so every sample is answered). It publishes them
once on ``pft/robots/{robot}/tubes`` if that key has a subscriber (answering gets there with the latest ones in any
case, encoded on first demand), and then publishes one
:class:`~services.schema.LikelihoodsMessage` on
``pft/robots/{robot}/likelihoods`` for every state sample of the episode.
Outside an episode nothing is published. With an empty library every
sample's likelihoods are ``{"unknown": 0.0}`` (everything is unknown).

The library is fetched from the library service at start-up, again whenever a
``pft/library/changed`` notice arrives or a library service comes alive.
Running episodes are switched to the new library without dropping a sample:
a new recognizer is built for the episode's T(0) and fed the episode's
samples so far off the hot path; only the few samples that arrived meanwhile
are replayed under the robot's lock before the swap. An episode longer than
``MAX_REPLAY`` samples keeps its tubes until it ends (the next one uses the
new library).

Per sample the work is: decode and validate the JSON
(:func:`services.schema.decode_state`: one typed msgspec decode, whose Structs
check the meaning too), one
``Recognizer.update``, encode straight from the result's arrays
(:class:`services.schema.LikelihoodsEncoder`, msgspec), put. Zenoh's
receiving thread only queues the samples (a ring channel, no GIL); all the
Python work runs on one "states" thread, so Zenoh's own work on the next
samples overlaps it (with the work in Zenoh's callback, one thread carried
both and ten robots at 500 Hz were out of reach). ``latency_s`` in the
likelihoods counts from when that thread takes the sample off the queue.
A bad sample (invalid JSON, missing field, NaN, wrong quaternion size, wrong
dimension) is logged, counted (``bad_state``) and dropped; the next good
sample is processed normally.

Counters (``pft status``, ``pft/stats/recognizer/{id}``): ``states``,
``likelihoods``, ``bad_state``, ``missed_states`` (gaps in a robot's
``seq``: samples Zenoh dropped because this process fell behind),
``episodes`` (``episodes_ready``: of them, started with tubes built ahead;
``bad_episode``: no tubes for their environment), ``robots``, ``reloads``,
``tasks`` and ``busy_us`` (time spent on the state samples).
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np
import zenoh

from pft import FlowTube, RecognitionResult, Recognizer, State, TaskLibrary
from pft.recognize import TAU

from . import client, keys, schema
from .args import add_recognizer_args, rule_from_args
from .episodes import EpisodeRule, EpisodeTracker
from .node import Node, reply
from .session import ZenohOptions, options_from_args

log = logging.getLogger(__name__)

QUEUE = 1 << 16             # samples queued for the states thread at most (13 s of ten robots at 500 Hz)
READY_ROTATION_RAD = 0.02   # tubes built ahead serve an episode whose points turned at most this much
READY_PERIOD_S = 0.5        # at most one build ahead per robot in this period
MAX_REPLAY = 10_000        # samples of a running episode kept for replay after a library change (20 s at 500 Hz)
RELOAD_DEBOUNCE_S = 0.05   # change notices arriving within this window cause one reload
WARN_PERIOD_S = 5.0        # at most one warning per robot and reason in this period
UNKNOWN = "unknown"


class RobotStream:
    """Episode, recognizer and publishers of one robot; every method runs under :attr:`lock`."""

    def __init__(self, robot: str, session: zenoh.Session, rule: EpisodeRule) -> None:
        self.robot = robot
        self.lock = threading.Lock()
        self.tracker = EpisodeTracker(rule)
        self.episode = 0
        self.recognizer: Recognizer | None = None
        self.environment: State | None = None
        self.library_revision = -1
        self.history: list[tuple] = []     # State fields (t, P, Q, names, C, D) of the episode so far
        # samples (seq, t, states fed, received) waiting for the episode's recognizer, being built off
        # the hot path; None once it is there
        self.pending: list[tuple[int, float, tuple[State, ...], float]] | None = None
        # tubes built ahead, while the robot is idle, for where it rests: (environment, revision, recognizer)
        self.ready: tuple[State, int, Recognizer | None] | None = None
        self.preparing = False
        self.prepared_at = -math.inf   # time.monotonic() of the last build ahead
        self.last_seq = -1
        self.tubes_message: schema.TubesMessage | None = None   # the latest tubes (episode start, reload)
        self.tubes_json: bytes | None = None                    # ... encoded, once someone needed them
        self.encoder: schema.LikelihoodsEncoder | None = None
        self.likelihoods = session.declare_publisher(keys.likelihoods_key(robot))
        self.tubes = session.declare_publisher(keys.tubes_key(robot))
        self._warned: dict[str, float] = {}

    def warn(self, reason: str, message: str, *args) -> None:
        now = time.monotonic()
        if now - self._warned.get(reason, -WARN_PERIOD_S) >= WARN_PERIOD_S:
            self._warned[reason] = now
            log.warning("robot %s: " + message, self.robot, *args)

    def close(self) -> None:
        self.likelihoods.undeclare()
        self.tubes.undeclare()


def warm_up() -> None:
    """Run one tiny recognition per channel layout so the compiled kernel (numba) is loaded before
    the first live sample; otherwise that sample waits ~1 s for compilation and a 500 Hz stream backs up."""
    import numpy as np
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


def build_recognizer(library: TaskLibrary, environment: State, tau: float) -> Recognizer | None:
    """``Recognizer(library, T(0))``, or None for an empty library."""
    return Recognizer(library, environment, tau=tau) if len(library) else None


class RecognizerService:
    """Subscriptions, per-robot streams and library reloads of one recognizer process."""

    def __init__(self, node: Node, *, robots: str = keys.state_key(keys.ANY), rule: EpisodeRule = EpisodeRule(),
                 tau: float = TAU) -> None:
        if not robots.endswith("/state"):
            raise ValueError(f"robots: expected a key expression ending in /state, got {robots!r}")
        self.node, self.rule, self.tau = node, rule, float(tau)
        warm_up()
        freeze_heap()
        self.library = TaskLibrary()
        self.revision = -1                       # bumped on every local reload
        self.loaded = threading.Event()          # set after the first successful fetch
        self.streams: dict[str, RobotStream] = {}
        self._streams_lock = threading.Lock()
        self._reload = threading.Event()
        self._side = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tubes")
        self._builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-start")
        self._worker = threading.Thread(target=self._reload_loop, name="library-reload", daemon=True)
        s = node.session
        # States and episode commands come through one subscription and one queue, in the order they
        # arrived: with two, a "stop" could overtake the last states queued before it (the bench lost
        # one likelihood per run that way). "$*e" is the chunk of both names, and of no other topic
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
        self._reload.set()
        self._worker.start()
        self._states.start()

    def _drain(self) -> None:
        """Take the queued state and episode samples in order until the subscription is undeclared."""
        for sample in self._samples:
            key = str(sample.key_expr)
            try:
                if key.endswith("/state"):
                    self._on_state(key, sample)
                elif key.endswith("/episode"):
                    self._on_episode(key, sample)
            except Exception:  # noqa: BLE001 - nothing may stop the stream of every robot
                log.exception("unexpected error on %s", sample.key_expr)

    # -- streams -----------------------------------------------------------------------
    def stream(self, robot: str) -> RobotStream:
        stream = self.streams.get(robot)
        if stream is None:
            with self._streams_lock:
                stream = self.streams.get(robot)
                if stream is None:
                    stream = RobotStream(robot, self.node.session, self.rule)
                    self.streams[robot] = stream
                    self.node.count("robots")
                    log.info("new robot %s", robot)
        return stream

    def _on_state(self, key: str, sample: zenoh.Sample) -> None:
        received = time.perf_counter()
        robot = key.split("/", 3)[2]
        try:
            name, seq, state = schema.decode_state(sample.payload.to_bytes(), robot=robot)
            if name != robot:
                raise schema.PayloadError(f"state.robot: {name!r} does not match the key's robot {robot!r}")
        except schema.PayloadError as exc:
            self.node.bad_input("state", f"{key}: {exc}")
            return
        counters = self.node.counters
        counters["states"] += 1
        stream = self.streams.get(robot) or self.stream(robot)
        try:
            with stream.lock:
                self._handle(stream, seq, state, received)
        except Exception as exc:  # one bad sample or one broken tube must not stop the stream
            counters["bad_state"] += 1
            stream.warn("update", "sample %d not recognized: %s", seq, exc)
        # Time spent in this callback, so `pft status` shows how loaded the recognizer is.
        counters["busy_us"] += int((time.perf_counter() - received) * 1e6)

    def _handle(self, stream: RobotStream, seq: int, state: State, received: float) -> None:
        if stream.last_seq >= 0 and seq > stream.last_seq + 1:
            # Zenoh drops samples when this process falls behind; seq gaps make that visible in `pft status`.
            self.node.count("missed_states", seq - stream.last_seq - 1)
        stream.last_seq = seq
        decision = stream.tracker.observe(state)
        if decision.action == "idle":
            self._prepare(stream, state)
            return
        if decision.action == "stop":
            self._end(stream)
            return
        if decision.action == "start":
            self._start(stream, decision.environment)
        for s in decision.feed:
            if len(stream.history) < MAX_REPLAY:
                # A plain tuple, not the State: the cycle collector stops tracking it after one pass,
                # so 10 robots' replay buffers do not make every full collection scan ~100k objects.
                stream.history.append((s.t, s.P, s.Q, s.names, s.C, s.D))
        if stream.pending is not None:
            stream.pending.append((seq, state.t, decision.feed, received))
            return
        self._recognize(stream, seq, state.t, decision.feed, received)

    def _recognize(self, stream: RobotStream, seq: int, t: float, feed: tuple[State, ...], received: float) -> None:
        result = None
        if stream.recognizer is not None:
            for s in feed:
                result = stream.recognizer.update(s)
        self._publish(stream, seq, t, result, received)

    def _start(self, stream: RobotStream, environment: State) -> None:
        """Begin an episode with the tubes built ahead for this rest pose if they fit (:meth:`_prepare`);
        otherwise they are built on the episode-start thread, so that ten robots starting together do not
        stall every stream for the ~4 ms each build takes (the robot's samples wait in ``pending``)."""
        stream.episode += 1
        stream.environment = environment
        stream.history, stream.recognizer, stream.pending = [], None, None
        self.node.count("episodes")
        ready, stream.ready = stream.ready, None
        if ready is not None and ready[1] == self.revision and self._fits(ready[0], environment):
            stream.recognizer, stream.library_revision = ready[2], ready[1]
            self.node.count("episodes_ready")
            self._publish_tubes(stream)
            return
        stream.pending = []
        self._builder.submit(self._build, stream, stream.episode, self.library, self.revision, environment)

    def _fits(self, built_for: State, environment: State) -> bool:
        """Whether tubes built for ``built_for`` serve an episode starting in ``environment``: the same
        points, none moved more than the episode rule's ``move_threshold`` (what the rule calls rest)
        nor turned more than READY_ROTATION_RAD."""
        if built_for.names != environment.names or built_for.P.shape != environment.P.shape:
            return False
        if float(np.max(np.abs(built_for.P - environment.P))) > self.rule.move_threshold:
            return False
        dots = np.abs(np.einsum("ij,ij->i", built_for.Q, environment.Q))
        return bool(np.all(dots >= math.cos(READY_ROTATION_RAD / 2)))

    def _prepare(self, stream: RobotStream, state: State) -> None:
        """While the robot is idle, keep tubes built for where it rests, so an episode starting from
        there needs no build (one build per rest pose and library revision, on the episode-start thread)."""
        ready = stream.ready
        if stream.preparing or (ready is not None and ready[1] == self.revision and self._fits(ready[0], state)):
            return
        now = time.monotonic()
        if now - stream.prepared_at < READY_PERIOD_S:   # things keep moving: do not build on every sample
            return
        stream.preparing, stream.prepared_at = True, now
        self._builder.submit(self._build_ready, stream, self.library, self.revision, state)

    def _build_ready(self, stream: RobotStream, library: TaskLibrary, revision: int, environment: State) -> None:
        try:
            rec = build_recognizer(library, environment, self.tau)
        except Exception:  # noqa: BLE001 - the episode start will build again and report it
            rec = None
            revision = -1
        with stream.lock:
            stream.ready, stream.preparing = (environment, revision, rec), False

    def _build(self, stream: RobotStream, episode: int, library: TaskLibrary, revision: int,
               environment: State) -> None:
        t0 = time.perf_counter()
        rec = self._tubes_for(stream, episode, library, environment)
        built_ms = (time.perf_counter() - t0) * 1e3
        with stream.lock:
            if stream.episode != episode or stream.pending is None:
                return   # ended (its samples answered by _end) or restarted meanwhile
            waited = self._attach(stream, rec, revision)
        log.info("robot %s: episode %d started (%d tasks; tubes built in %.1f ms, %d samples waited)",
                 stream.robot, episode, len(library), built_ms, waited)
        if revision != self.revision:   # the library changed while the tubes were built
            self._switch(stream, self.library, self.revision)

    def _tubes_for(self, stream: RobotStream, episode: int, library: TaskLibrary,
                   environment: State) -> Recognizer | None:
        try:
            return build_recognizer(library, environment, self.tau)
        except Exception as exc:  # noqa: BLE001 - e.g. an environment without a task's objects
            self.node.count("bad_episode")
            stream.warn("build", "episode %d: no tubes for this environment (%s); its samples are unknown",
                        episode, exc)
            return None

    def _attach(self, stream: RobotStream, rec: Recognizer | None, revision: int) -> int:
        """Give the episode its recognizer and answer the samples that waited for it (under the lock)."""
        stream.recognizer, stream.library_revision = rec, revision
        pending, stream.pending = stream.pending or [], None
        for seq, t, feed, received in pending:
            self._recognize(stream, seq, t, feed, received)
        self._publish_tubes(stream)
        return len(pending)

    def _end(self, stream: RobotStream) -> None:
        if stream.pending is not None:
            # it ends before its tubes came from the episode-start thread: build them here, so that
            # every sample of the episode is still answered
            self._attach(stream, self._tubes_for(stream, stream.episode, self.library, stream.environment),
                         self.revision)
        log.info("robot %s: episode %d ended after %d samples", stream.robot, stream.episode, len(stream.history))
        stream.recognizer, stream.history, stream.pending = None, [], None

    def _publish(self, stream: RobotStream, seq: int, t: float, result: RecognitionResult | None,
                 received: float) -> None:
        if result is None:
            data = schema.encode(schema.LikelihoodsMessage(stream.robot, stream.episode, seq, t, {UNKNOWN: 0.0},
                                                           UNKNOWN, {}, {}, time.perf_counter() - received))
        else:
            encoder = stream.encoder
            if encoder is None or encoder.labels is not result.labels:   # a new recognizer (library reload)
                encoder = stream.encoder = schema.LikelihoodsEncoder(result.labels)
            data = encoder.encode(stream.robot, stream.episode, seq, t, result.ll, result.unknown, result.best,
                                  result.n_star, result.lengths, time.perf_counter() - received)
        stream.likelihoods.put(data)
        self.node.counters["likelihoods"] += 1

    def _publish_tubes(self, stream: RobotStream) -> None:
        """Publish the episode's tubes, encoded on the side thread, if anyone subscribes to them.

        Encoding ten tubes holds the GIL for ~5 ms; when many robots start at once that is latency
        for every stream, so without a subscriber (no viewer) the tubes are encoded only when a
        get on ``pft/robots/{robot}/tubes`` asks for them.
        """
        tubes = stream.recognizer.tubes if stream.recognizer is not None else {}
        message = schema.TubesMessage.of(stream.robot, stream.episode, tubes, stream.environment)
        stream.tubes_message, stream.tubes_json = message, None
        if stream.tubes.matching_status.matching:
            self._side.submit(self._send_tubes, stream, message)

    def _send_tubes(self, stream: RobotStream, message: schema.TubesMessage) -> None:
        data = self._tubes_json(stream, message)
        if data is not None:
            stream.tubes.put(data)

    @staticmethod
    def _tubes_json(stream: RobotStream, message: schema.TubesMessage) -> bytes | None:
        """The JSON of ``message``, kept for later gets; None if newer tubes replaced it meanwhile."""
        data = schema.encode(message)  # outside the lock: the hot path need not wait for it
        with stream.lock:
            if stream.tubes_message is not message:
                return None
            stream.tubes_json = data
        return data

    def _on_episode(self, key: str, sample: zenoh.Sample) -> None:
        robot = key.split("/", 3)[2]
        try:
            msg = schema.decode(sample.payload.to_bytes(), schema.EpisodeMessage)
        except schema.PayloadError as exc:
            self.node.bad_input("episode", f"{key}: {exc}")
            return
        stream = self.stream(robot)
        with stream.lock:
            if stream.tracker.command(msg.command):
                self._end(stream)
        log.info("robot %s: episode command %s", robot, msg.command)

    def _on_tubes_query(self, query: zenoh.Query) -> None:
        wanted = zenoh.KeyExpr(str(query.key_expr))
        for robot, stream in list(self.streams.items()):
            if not wanted.intersects(zenoh.KeyExpr(keys.tubes_key(robot))):
                continue
            data, message = stream.tubes_json, stream.tubes_message
            if data is None and message is not None:
                data = self._tubes_json(stream, message)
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

    def reload(self) -> None:
        """Fetch the whole library and switch every stream to it."""
        try:
            entries = client.get_entries(self.node.session, timeout=5.0,
                                         on_bad=lambda label, exc: self.node.bad_input("task", f"{label}: {exc}"))
        except client.ServiceError as exc:
            # An empty library answers nothing, and so does a library that is down or slow: only the
            # first is a reason to drop every task.
            log.warning("%s; keeping the %d tasks loaded", exc, len(self.library))
            self.node.count("reload_no_library")
            return
        self.library = TaskLibrary(entries)
        freeze_heap()   # the library lives until the next reload
        self.revision += 1
        self.loaded.set()
        self.node.count("reloads")
        self.node.counters["tasks"] = len(entries)
        log.info("library loaded: %d tasks %s", len(entries), self.library.labels)
        for stream in list(self.streams.values()):
            try:
                self._switch(stream, self.library, self.revision)
            except Exception as exc:  # noqa: BLE001 - one robot's environment must not stop the others' switch
                self.node.count("bad_switch")
                log.warning("robot %s: could not switch to the new library: %s", stream.robot, exc)

    def _switch(self, stream: RobotStream, library: TaskLibrary, revision: int) -> None:
        with stream.lock:
            if stream.recognizer is None and stream.environment is None:
                return
            if stream.pending is not None:
                return   # its tubes are being built; the build switches to the newest library when done
            active = stream.tracker.active
            environment, episode, done = stream.environment, stream.episode, len(stream.history)
            history = list(stream.history)
        if not active:
            return
        if done >= MAX_REPLAY:
            log.info("robot %s: episode %d is too long to replay; the new library applies from the next episode",
                     stream.robot, episode)
            return
        rec = build_recognizer(library, environment, self.tau)
        _feed(rec, history)
        with stream.lock:
            if stream.episode != episode or not stream.tracker.active:
                return  # the episode ended meanwhile; the next one uses the new library anyway
            _feed(rec, stream.history[done:])
            stream.recognizer, stream.library_revision = rec, revision
            self._publish_tubes(stream)
        log.info("robot %s: episode %d switched to the new library after %d samples", stream.robot, episode,
                 len(history))

    def close(self) -> None:
        self._samples.undeclare()   # ends _drain
        self._states.join(timeout=5.0)
        for sub in self._subs:
            sub.undeclare()
        self._tubes_q.undeclare()
        self._builder.shutdown(wait=True)
        self._side.shutdown(wait=True)
        for stream in self.streams.values():
            stream.close()


def _feed(rec: Recognizer | None, history: list[tuple]) -> None:
    if rec is not None:
        for fields in history:
            rec.update(State(*fields))


def freeze_heap() -> None:
    """Move every object alive now (modules, numba, the library) out of the cycle collector's view.

    A full collection over a fresh recognizer's ~110k tracked objects takes ~30 ms (measured on
    this machine): one of them mid-stream is a p99 of 30 ms for every robot. Frozen objects are
    still freed by reference counting. Unfreezing first lets this collection reclaim cycles left
    by the library and recognizers a reload replaced, so reloads do not accumulate memory.
    """
    gc.unfreeze()
    gc.collect()
    gc.freeze()


def main(options: ZenohOptions | None = None, *, robots: str | None = None, rule: EpisodeRule = EpisodeRule(),
         tau: float | None = None, id: str | None = None,
         ready: Callable[[RecognizerService], None] | None = None) -> int:
    """Run the recognizer service until SIGINT/SIGTERM (``robots``/``tau`` None: every robot, pft's τ)."""
    # A thread building tubes holds the GIL for up to the switch interval (5 ms by default) before
    # the states thread gets it back; 1 ms keeps that out of the p99 of every other stream.
    sys.setswitchinterval(0.001)
    robots = robots or keys.state_key(keys.ANY)
    tau = TAU if tau is None else tau
    with Node("recognizer", options, id=id) as node:
        node.install_signal_handlers()
        service = RecognizerService(node, robots=robots, rule=rule, tau=tau)
        node.announce()
        log.info("recognizer %s on %s (auto episodes: %s)", node.id, robots, rule.auto)
        if ready is not None:
            ready(service)
        node.wait()
        service.close()
    return 0


if __name__ == "__main__":
    _p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_recognizer_args(_p)
    _a = _p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    raise SystemExit(main(options_from_args(_a), robots=_a.robots, rule=rule_from_args(_a), tau=_a.tau, id=_a.id))
