"""The executor service with real processes: the operator starts a task, pft offers, the offer is accepted and the
robot finishes it; cancelling and the operator's push stop it (issue 13, item 5).

The robot is a perfect tracker played by the test: each setpoint on ``command`` comes back as the next state
sample (physics and the drivers' controllers are tested with the simulators).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from pft import TaskLibrary
from pft.datasets import world3d as w
from services import client, keys, schema
from services.harness import LocalCluster, wait_until

TASKS = ("reach", "ball_to_bin")
TRUTH = "ball_to_bin"
SHARE = 0.45   # of the test motion the operator does before the offer is accepted


@pytest.fixture(scope="module")
def library() -> TaskLibrary:
    lib = TaskLibrary()
    for i, label in enumerate(TASKS):
        lib.learn_activity(label, w.generate(label, 6, rng=10 + i), n_envs=20, rng=0)
    return lib


class Follower:
    """Plays the operator (a prefix of a motion), then the robot: every command is the next state sample."""

    def __init__(self, cluster: LocalCluster, robot: str, motion) -> None:
        self.cluster, self.robot, self.motion = cluster, robot, motion
        self.pub = cluster.publisher(robot)
        self.seq, self.t = 0, 0.0
        self.offset = np.zeros(3)      # added to the tracked pose: the operator pushing the arm
        self.commands: list[schema.CommandMessage] = []
        self.events: list[schema.ExecutionEvent] = []
        self.offers: list[schema.OfferMessage] = []
        self._lock = threading.Lock()
        s = cluster.session
        self._subs = [s.declare_subscriber(keys.command_key(robot), self._on_command),
                      s.declare_subscriber(keys.execution_key(robot), self._on_event),
                      s.declare_subscriber(keys.offer_key(robot), self._on_offer)]

    def state(self, i: int, p=None, q=None) -> None:
        state = self.motion.state(i)
        P = np.array(state.P)
        Q = np.array(state.Q)
        if p is not None:
            P[0], Q[0] = p, q
        message = schema.StateMessage.from_state(self.robot, self.seq, type(state)(self.t, P, Q, state.names,
                                                                                  state.C, state.D))
        self.pub.put(schema.encode(message))
        self.seq += 1

    def operate(self, until: int) -> None:
        for i in range(until):
            self.t = float(self.motion.t[i] - self.motion.t[0])
            self.state(i)

    def _on_command(self, sample) -> None:
        cmd = schema.decode(sample.payload.to_bytes(), schema.CommandMessage)
        with self._lock:
            self.commands.append(cmd)
            self.t += 1.0 / 500.0
            self.state(self.motion.n_steps - 1, np.array(cmd.p) + self.offset, cmd.q)

    def _on_event(self, sample) -> None:
        self.events.append(schema.decode(sample.payload.to_bytes(), schema.ExecutionEvent))

    def _on_offer(self, sample) -> None:
        self.offers.append(schema.decode(sample.payload.to_bytes(), schema.OfferMessage))

    def wait_event(self, event: str, timeout: float = 30.0) -> schema.ExecutionEvent:
        wait_until(lambda: any(e.event == event for e in self.events), timeout, f"execution event {event}")
        return next(e for e in self.events if e.event == event)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.pub.undeclare()


@pytest.fixture()
def cluster(tmp_path, library):
    with LocalCluster(tmp_path, services=("library", "recognizer", "executor")) as c:
        for label in library.labels:
            entry = library[label]
            client.store_task(c.session, schema.TaskMessage(label, entry.to_bytes(), n_demos=entry.n_demos))
        c.wait_tasks(len(TASKS))
        yield c


def _start(cluster, robot: str, seed: int) -> Follower:
    motion = w.generate(TRUTH, 1, rng=seed)[0]
    follower = Follower(cluster, robot, motion)
    cluster.episode(robot, "start")
    follower.operate(int(SHARE * motion.n_steps))
    wait_until(lambda: any(o.active and o.label == TRUTH for o in follower.offers), 20, "an offer")
    return follower


def test_offer_accepted_and_finished_from_now(cluster):
    follower = _start(cluster, "wam1", seed=3)
    reply = client.execute(cluster.session, "wam1", schema.ExecuteRequest())   # no label: accept the offer
    assert reply.label == TRUTH and reply.from_step > 0 and reply.collision_free
    assert 0.0 <= reply.plan_s < 1.0
    done = follower.wait_event("done", timeout=60)
    assert done.step == reply.n_setpoints == len(follower.commands) - 1   # then one hold at the end
    assert [c.mode for c in follower.commands[-2:]] == ["track", "hold"]
    P = np.array([c.p for c in follower.commands])
    end = follower.motion.P[-1, 0]
    assert np.linalg.norm(P[-1] - end) < 0.03, (P[-1], end)   # the task's end in this scene
    steps = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert steps.max() < 0.01                                 # no jump at the join or after (500 Hz)
    assert {c.execution for c in follower.commands} == {reply.execution}
    follower.close()


def test_cancel_and_operator_push_stop_the_execution(cluster):
    follower = _start(cluster, "wam2", seed=4)
    reply = client.execute(cluster.session, "wam2", schema.ExecuteRequest(TRUTH, "now"))
    wait_until(lambda: len(follower.commands) > 50, 20, "setpoints")
    event = client.cancel(cluster.session, "wam2")
    assert event.event == "cancelled" and event.execution == reply.execution
    assert follower.commands[-1].mode in ("stop", "track")
    wait_until(lambda: follower.commands[-1].mode == "stop", 5, "the stop setpoint")
    with pytest.raises(client.ServiceError, match="no execution is running"):
        client.cancel(cluster.session, "wam2")

    reply = client.execute(cluster.session, "wam2", schema.ExecuteRequest(TRUTH, "start"))
    assert reply.from_step == 0
    wait_until(lambda: len(follower.commands) > 200, 20, "setpoints")
    follower.offset = np.array([0.0, 0.0, 0.3])            # the operator lifts the arm 30 cm out of the tube
    stopped = follower.wait_event("stopped_by_operator", timeout=10)
    assert stopped.execution == reply.execution and stopped.step < reply.n_setpoints
    follower.close()


def test_execute_errors_are_named(cluster):
    with pytest.raises(client.ServiceError, match="no label given and no offer"):
        client.execute(cluster.session, "nobody", schema.ExecuteRequest())
    follower = _start(cluster, "wam3", seed=5)
    with pytest.raises(client.ServiceError, match="no task 'pour' in the library"):
        client.execute(cluster.session, "wam3", schema.ExecuteRequest("pour"))
    with pytest.raises(client.ServiceError, match="execute.from"):
        client.query_one(cluster.session, keys.execute_key("wam3"), b'{"v": 1, "from": "later"}')
    assert cluster.stats("executor").get("bad_execute", 0) >= 3
    follower.close()
