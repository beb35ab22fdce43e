"""One robot of the recognizer service: its :class:`~services.lifecycle.Lifecycle` and the publishers that
carry what the lifecycle produces (likelihoods, tubes, plans), declared on the robot's second message."""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

import zenoh

from pft import RecognitionResult, Recognizer, State, TaskLibrary
from pft.library import UNKNOWN

from . import keys, schema
from .lifecycle import Job, Lifecycle
from .likelihoods_encoder import LikelihoodsEncoder
from .node import WARN_PERIOD_S
from .session import declare_publisher

if TYPE_CHECKING:  # pft.plan only in annotations: a recognizer without plans does not import it
    from pft.plan.online import PlanResult

    from .recognizer import RecognizerService

log = logging.getLogger(__name__)


class RobotStream:
    """One robot's :class:`~services.lifecycle.Lifecycle` and its publishers (the lifecycle's
    :class:`~services.lifecycle.Effects`); the lifecycle is only called under :attr:`lock`."""

    def __init__(self, robot: str, service: RecognizerService, library: TaskLibrary, revision: int) -> None:
        self.robot = robot
        self.lock = threading.Lock()
        self._service = service
        self._counters = service.node.counters
        self.tubes_message: schema.TubesMessage | None = None   # the latest tubes (episode start, reload)
        self.tubes_json: bytes | None = None                    # ... encoded, once someone needed them
        self._encoder: LikelihoodsEncoder | None = None
        self.publishers: tuple[zenoh.Publisher, zenoh.Publisher, zenoh.Publisher] | None = None
        self._declaring = threading.Lock()
        self._warned: dict[str, float] = {}
        self.last_seen = time.perf_counter()   # of its last state sample
        self.lifecycle = Lifecycle(robot, service.rule, self, build=service.build, library=library,
                                   revision=revision)

    def answer(self, episode: int, seq: int, t: float, result: RecognitionResult | None, received: float) -> None:
        if result is None:
            data = schema.encode(schema.LikelihoodsMessage(self.robot, episode, seq, t, {UNKNOWN: 0.0}, UNKNOWN,
                                                           {}, {}, time.perf_counter() - received))
        else:
            encoder = self._encoder
            if encoder is None or encoder.labels is not result.labels:   # a new recognizer (library reload)
                encoder = self._encoder = LikelihoodsEncoder(result.labels)
            data = encoder.encode(self.robot, episode, seq, t, result.ll, result.unknown, result.best,
                                  result.n_star, result.lengths, time.perf_counter() - received, result.decision)
        (self.publishers or self.declare())[0].put(data)
        self._counters["likelihoods"] += 1

    def plan(self, episode: int, seq: int, t: float, result: PlanResult) -> None:
        data = schema.encode(schema.PlanMessage.of(self.robot, episode, seq, t, result))
        (self.publishers or self.declare())[2].put(data)
        self._counters["plans"] += 1

    def tubes(self, episode: int, recognizer: Recognizer | None, environment: State) -> None:
        """Publish the episode's tubes, encoded on the side thread, if anyone subscribes to them.

        Encoding tubes holds the GIL long enough to delay every stream when many robots start at
        once, so without a subscriber (no viewer) they are encoded only when a get on
        ``pft/robots/{robot}/tubes`` asks for them.
        """
        message = schema.TubesMessage.of(self.robot, episode, recognizer.tubes if recognizer is not None else {},
                                         environment)
        self.tubes_message, self.tubes_json = message, None
        if (self.publishers or self.declare())[1].matching_status.matching:
            self._service.side.submit(self._send_tubes, message)

    def submit(self, job: Job) -> None:
        self._service.builder.submit(self._service.run, self, job)

    def count(self, counter: str, n: int = 1) -> None:
        self._counters[counter] += n

    def warn(self, reason: str, message: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._warned.get(reason, -WARN_PERIOD_S) >= WARN_PERIOD_S:
            self._warned[reason] = now
            log.warning("robot %s: " + message, self.robot, *args)

    def _send_tubes(self, message: schema.TubesMessage) -> None:
        data = self.encoded_tubes(message)
        if data is not None:
            (self.publishers or self.declare())[1].put(data)

    def encoded_tubes(self, message: schema.TubesMessage) -> bytes | None:
        """The JSON of ``message``, kept for later gets; None if newer tubes replaced it meanwhile."""
        data = schema.encode(message)  # outside the lock: the hot path need not wait for it
        with self.lock:
            if self.tubes_message is not message:
                return None
            self.tubes_json = data
        return data

    def declare(self) -> tuple[zenoh.Publisher, zenoh.Publisher, zenoh.Publisher]:
        """The likelihoods, tubes and plan publishers, declared at the robot's second message (or first
        use): a robot name that sends one sample costs no Zenoh declarations."""
        with self._declaring:   # the states and episode-start threads may both get here first
            if self.publishers is None:
                session = self._service.node.session
                self.publishers = (declare_publisher(session, keys.likelihoods_key(self.robot)),
                                   declare_publisher(session, keys.tubes_key(self.robot)),
                                   declare_publisher(session, keys.plan_key(self.robot)))
        return self.publishers

    def close(self) -> None:
        for publisher in self.publishers or ():
            publisher.undeclare()
