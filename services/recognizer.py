"""The recognizer service: live state in, likelihoods out, for many robots at once.

Subscribes ``pft/robots/*/state`` (or the slice given by ``--robots``) and
``pft/robots/*/episode``. Each robot has its own episode (the rule is in
:mod:`services.episodes`: explicit ``start``/``stop``/``reset`` messages, or
automatically when the effector starts moving after rest or a discrete
channel changes). At episode start the service builds
``pft.Recognizer(library, T(0))`` — the tubes of every task for that initial
environment — publishes them once on ``pft/robots/{robot}/tubes`` if that
key has a subscriber (answering gets there with the latest ones in any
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
(:func:`services.schema.decode_state`: orjson plus whole-point checks, the
field-by-field validator only for payloads it does not accept outright), one
``Recognizer.update``, encode straight from the result's arrays
(:class:`services.schema.LikelihoodsEncoder`, orjson), put — in the Zenoh
callback thread, with no queue hop (only the compiled kernel inside
``update`` runs without the GIL, a small part of the per-sample work, so a
worker thread would mostly add a hand-off). A bad sample (invalid JSON,
missing field, NaN, wrong quaternion size, wrong dimension) is logged,
counted (``bad_state``) and dropped; the next good sample is processed
normally.

Counters (``pft status``, ``pft/stats/recognizer/{id}``): ``states``,
``likelihoods``, ``bad_state``, ``missed_states`` (gaps in a robot's
``seq``: samples Zenoh dropped because this process fell behind),
``episodes``, ``robots``, ``reloads``, ``tasks`` and ``busy_us`` (time spent
in the state callback).
"""

from __future__ import annotations

import argparse
import gc
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import zenoh

from pft import FlowTube, RecognitionResult, Recognizer, State, TaskEntry, TaskLibrary
from pft.recognize import TAU

from . import client, schema
from .args import add_recognizer_args, rule_from_args
from .episodes import EpisodeRule, EpisodeTracker
from .node import Node, reply
from .session import ZenohOptions, options_from_args

log = logging.getLogger(__name__)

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
        self.last_seq = -1
        self.tubes_message: schema.TubesMessage | None = None   # the latest tubes (episode start, reload)
        self.tubes_json: bytes | None = None                    # ... encoded, once someone needed them
        self.encoder: schema.LikelihoodsEncoder | None = None
        self.likelihoods = session.declare_publisher(schema.likelihoods_key(robot))
        self.tubes = session.declare_publisher(schema.tubes_key(robot))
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

    def __init__(self, node: Node, *, robots: str = schema.STATE_ALL, rule: EpisodeRule = EpisodeRule(),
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
        self._worker = threading.Thread(target=self._reload_loop, name="library-reload", daemon=True)
        s = node.session
        # State and episode callbacks run on Zenoh's receiving thread (indirect=False): by default each
        # subscriber gets a Python thread of its own, and a "stop" could then overtake the last state
        # samples still queued for the state thread (the bench lost one likelihood per run that way).
        self._subs = [
            s.declare_subscriber(robots, zenoh.handlers.Callback(self._on_state, indirect=False)),
            s.declare_subscriber(robots[: -len("/state")] + "/episode",
                                 zenoh.handlers.Callback(self._on_episode, indirect=False)),
            s.declare_subscriber(schema.LIBRARY_CHANGED, self._on_change),
            s.liveliness().declare_subscriber("pft/alive/library/*", self._on_library_alive, history=True),
        ]
        self._tubes_q = s.declare_queryable(robots[: -len("/state")] + "/tubes", self._on_tubes_query)
        self._reload.set()
        self._worker.start()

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

    def _on_state(self, sample: zenoh.Sample) -> None:
        received = time.perf_counter()
        key = str(sample.key_expr)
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
            return
        if decision.action == "stop":
            self._end(stream)
            return
        if decision.action == "start":
            self._start(stream, decision.environment)
        result = None
        for s in decision.feed:
            result = stream.recognizer.update(s) if stream.recognizer is not None else None
            if len(stream.history) < MAX_REPLAY:
                # A plain tuple, not the State: the cycle collector stops tracking it after one pass,
                # so 10 robots' replay buffers do not make every full collection scan ~100k objects.
                stream.history.append((s.t, s.P, s.Q, s.names, s.C, s.D))
        self._publish(stream, seq, state.t, result, received)

    def _start(self, stream: RobotStream, environment: State) -> None:
        stream.episode += 1
        stream.environment = environment
        stream.history, stream.recognizer = [], None
        library, stream.library_revision = self.library, self.revision
        self.node.count("episodes")
        t0 = time.perf_counter()
        stream.recognizer = build_recognizer(library, environment, self.tau)
        self._publish_tubes(stream)
        log.info("robot %s: episode %d started (%d tasks; tubes built in %.1f ms)", stream.robot, stream.episode,
                 len(library), (time.perf_counter() - t0) * 1e3)

    def _end(self, stream: RobotStream) -> None:
        log.info("robot %s: episode %d ended after %d samples", stream.robot, stream.episode, len(stream.history))
        stream.recognizer, stream.history = None, []

    def _publish(self, stream: RobotStream, seq: int, t: float, result: RecognitionResult | None,
                 received: float) -> None:
        if result is None:
            data = schema.likelihoods_json(stream.robot, stream.episode, seq, t, {UNKNOWN: 0.0}, UNKNOWN, {}, {},
                                           time.perf_counter() - received)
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
        message = schema.TubesMessage(stream.robot, stream.episode, tubes, stream.environment)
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
        data = message.to_json()  # outside the lock: the hot path need not wait for it
        with stream.lock:
            if stream.tubes_message is not message:
                return None
            stream.tubes_json = data
        return data

    def _on_episode(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        robot = key.split("/", 3)[2]
        try:
            msg = schema.EpisodeMessage.from_json(sample.payload.to_bytes(), robot=robot)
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
            if not wanted.intersects(zenoh.KeyExpr(schema.tubes_key(robot))):
                continue
            data, message = stream.tubes_json, stream.tubes_message
            if data is None and message is not None:
                data = self._tubes_json(stream, message)
            if data is not None:
                reply(query, schema.tubes_key(robot), data)

    # -- library reloads -------------------------------------------------------------------
    def _on_change(self, sample: zenoh.Sample) -> None:
        try:
            notice = schema.ChangeNotice.from_json(sample.payload.to_bytes())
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
        tasks = client.list_tasks(self.node.session, summary=False, timeout=5.0)
        # An empty library answers nothing, and so does a library that is down or slow: only the
        # first is a reason to drop every task.
        if not tasks and not any(service == "library" for service, _ in client.alive(self.node.session)):
            log.warning("no library service answered; keeping the %d tasks loaded", len(self.library))
            self.node.count("reload_no_library")
            return
        entries = []
        for task in tasks:
            try:
                entries.append(TaskEntry.from_bytes(task.entry))
            except (ValueError, TypeError, KeyError) as exc:
                self.node.bad_input("task", f"{task.label}: {exc}")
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
        for sub in self._subs:
            sub.undeclare()
        self._tubes_q.undeclare()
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
    robots = robots or schema.STATE_ALL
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
