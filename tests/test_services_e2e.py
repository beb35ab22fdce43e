"""The three services as real subprocesses over Zenoh on 127.0.0.1 (no mocks)."""

from __future__ import annotations

import json
import math
import os
import signal
import time

import numpy as np
import pytest

from pft import Trajectory
from pft.datasets import world2d
from pft.recording import load_demo, save_demo
from services import client, keys, schema
from services.harness import Collector, LocalCluster

TASKS = ("to_bin", "left", "to_x")


def learn(session, label: str, seed: int = 1, n: int = 6) -> schema.LearnReply:
    demos = world2d.generate(label, n, rng=seed)
    return client.learn_activity(session, schema.LearnRequest.of(label, tuple(demos), n_envs=20, seed=0), timeout=60)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with LocalCluster(tmp_path_factory.mktemp("cluster")) as c:
        for label in TASKS:
            learn(c.session, label)
        c.wait_counter("recognizer", "reloads", 2)
        time.sleep(0.3)  # the last change notice's reload
        yield c


def run_episode(cluster, robot: str, traj, collector=None):
    own = collector is None
    collector = collector or Collector(cluster.session, robot)
    pub = cluster.publisher(robot)
    cluster.episode(robot, "start")
    time.sleep(0.1)
    cluster.publish_states(robot, traj, publisher=pub, period_s=0.002)
    msgs = collector.wait(traj.n_steps)
    pub.undeclare()
    if own:
        collector.close()
    return msgs


def test_learner_replies_with_relevant_variables_and_library_stores_them(cluster):
    tasks = {t.label: t for t in client.list_tasks(cluster.session)}
    assert sorted(tasks) == sorted(TASKS)
    assert all(t.entry is None and t.n_demos == 6 for t in tasks.values())  # summaries carry no blob
    assert "P.relEffEnd.bin" in tasks["to_bin"].relevant
    full = client.get_task(cluster.session, "to_bin")
    assert full.entry is not None and full.n_demos == 6
    demos = client.get_demos(cluster.session, "left").trajectories()
    assert len(demos) == 6 and demos[0].names == tuple(world2d.NAMES)


def test_recorded_demonstration_is_recognized(cluster, tmp_path):
    path = save_demo(tmp_path / "left.jsonl", world2d.generate("left", 1, rng=77)[0], label="left")
    traj, meta = load_demo(path)
    assert meta["label"] == "left"
    msgs = run_episode(cluster, "wam1", traj)
    assert len(msgs) == traj.n_steps
    assert [m.seq for m in msgs] == list(range(traj.n_steps))
    last = msgs[-1]
    assert last.best == "left"
    assert set(last.loglik) == set(TASKS) | {"unknown"}
    assert all(0.0 <= p <= 1.0 for p in last.progress.values())
    assert last.latency_s < 0.05


def test_tubes_are_published_and_queryable(cluster):
    traj = world2d.generate("to_x", 1, rng=5)[0]
    got = []
    sub = cluster.session.declare_subscriber(keys.tubes_key("tuber"),
                                             lambda s: got.append(schema.decode(s.payload.to_bytes(), schema.TubesMessage)))
    run_episode(cluster, "tuber", traj)
    sub.undeclare()
    assert got and set(got[-1].tubes) == set(TASKS)
    queried = schema.decode(client.query_one(cluster.session, keys.tubes_key("tuber")), schema.TubesMessage)
    assert queried.episode == got[-1].episode and queried.tubes["to_x"].n_dims == 2


def _started(cluster, robot, motion, seed):
    """A trial of ``motion``, a collector of the robot's likelihoods and its state publisher, episode started."""
    traj = world2d.generate(motion, 1, rng=seed)[0]
    collector = Collector(cluster.session, robot)
    pub = cluster.publisher(robot)
    cluster.episode(robot, "start")
    time.sleep(0.1)
    return traj, collector, pub


@pytest.mark.parametrize("bad", [
    b"{not json",
    json.dumps({"v": 1, "t": 0.0}).encode(),                                        # missing effector
    b'{"v": 1, "t": NaN, "effector": {"p": [1.0, 2.0]}}',                              # NaN
    json.dumps({"v": 1, "t": 0.0, "effector": {"p": [1, 2], "q": [1, 0, 0]}}).encode(),  # wrong quaternion size
    json.dumps({"v": 1, "t": 0.0, "effector": {"p": [1, 2, 3]}}).encode(),           # 3-D state, 2-D tubes
])
def test_malformed_state_is_counted_and_next_sample_processed(cluster, bad):
    robot = "noisy"
    traj, collector, pub = _started(cluster, robot, "to_bin", 8)
    rejected = ("bad_state", "failed_state", "time_backwards")   # each rejection has its own counter
    before = sum(cluster.stats("recognizer").get(name, 0) for name in rejected)
    cluster.publish_states(robot, traj.slice(0, 3), publisher=pub)
    collector.wait(3)
    pub.put(bad)
    cluster.publish_states(robot, traj.slice(3, 6), publisher=pub, seq0=3)
    msgs = collector.wait(6)
    collector.close()
    pub.undeclare()
    def count() -> int:
        return sum(cluster.stats("recognizer").get(name, 0) for name in rejected)
    deadline = time.monotonic() + 10.0
    while count() < before + 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert count() == before + 1
    assert [m.seq for m in msgs] == [0, 1, 2, 3, 4, 5]
    assert cluster.child("recognizer").process.poll() is None


def test_unknown_robot_gets_its_own_episode(cluster):
    traj = world2d.generate("to_bin", 1, rng=9)[0]
    a = Collector(cluster.session, "alpha")
    msgs = run_episode(cluster, "never-seen-before", traj)
    time.sleep(0.1)
    assert len(msgs) == traj.n_steps and msgs[0].episode == 1
    assert a.messages == []  # nothing leaks to other robots
    a.close()


def test_tubes_built_while_the_robot_rests_serve_its_episode(cluster):
    traj = world2d.generate("left", 1, rng=21)[0]
    cold = run_episode(cluster, "cold-starter", traj)          # tubes built when the episode starts
    robot = "rester"
    collector = Collector(cluster.session, robot)
    pub = cluster.publisher(robot)
    rest = Trajectory.from_arrays(traj.t[0] - 0.1 * np.arange(20, 0, -1), np.repeat(traj.P[:1], 20, axis=0),
                                  names=traj.names)
    ready = cluster.stats("recognizer").get("episodes_ready", 0)
    cluster.publish_states(robot, rest, publisher=pub)          # idle: no episode yet
    time.sleep(0.3)                                             # the build ahead, on the side thread
    cluster.episode(robot, "start")
    time.sleep(0.1)
    cluster.publish_states(robot, traj, publisher=pub, seq0=rest.n_steps)
    msgs = collector.wait(traj.n_steps)
    collector.close()
    pub.undeclare()
    assert cluster.stats("recognizer").get("episodes_ready", 0) == ready + 1
    assert [m.seq for m in msgs] == list(range(rest.n_steps, rest.n_steps + traj.n_steps))
    for a, b in zip(msgs, cold):                                # the same tubes: the same likelihoods
        assert a.best == b.best
        assert a.loglik == pytest.approx(b.loglik, rel=1e-12, abs=1e-12)


def test_a_stop_right_after_the_states_does_not_overtake_them(cluster):
    robot = "hasty"
    traj = world2d.generate("to_x", 1, rng=23)[0]
    collector = Collector(cluster.session, robot)
    pub = cluster.publisher(robot)
    stop = cluster.session.declare_publisher(keys.episode_key(robot))
    cluster.episode(robot, "start")
    time.sleep(0.1)
    cluster.publish_states(robot, traj, publisher=pub)          # as fast as the session sends
    stop.put(schema.encode(schema.EpisodeMessage(robot=robot, command="stop")))
    msgs = collector.wait(traj.n_steps)
    collector.close()
    pub.undeclare()
    stop.undeclare()
    assert [m.seq for m in msgs] == list(range(traj.n_steps))


def test_library_change_during_episode_keeps_stream(cluster):
    robot = "switcher"
    traj, collector, pub = _started(cluster, robot, "to_bin", 11)
    half = traj.n_steps // 2
    cluster.publish_states(robot, traj.slice(0, half), publisher=pub)
    collector.wait(half)
    reloads = cluster.stats("recognizer").get("reloads", 0)
    learn(cluster.session, "ccw", seed=3)
    cluster.wait_counter("recognizer", "reloads", reloads + 1)
    time.sleep(0.2)
    cluster.publish_states(robot, traj.slice(half, traj.n_steps), publisher=pub, seq0=half)
    msgs = collector.wait(traj.n_steps)
    collector.close()
    pub.undeclare()
    assert [m.seq for m in msgs] == list(range(traj.n_steps))
    assert "ccw" not in msgs[0].loglik and "ccw" in msgs[-1].loglik
    assert len({m.episode for m in msgs}) == 1
    assert msgs[-1].best == "to_bin"
    assert client.delete_task(cluster.session, "ccw").ok


def test_supervisor_restarts_a_killed_service(cluster):
    child = cluster.child("recognizer")
    old = child.process.pid
    os.kill(old, signal.SIGKILL)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and (child.process is None or child.process.pid == old):
        time.sleep(0.1)
    assert child.process is not None and child.process.pid != old
    cluster.wait_counter("recognizer", "reloads", 1)
    msgs = run_episode(cluster, "after-restart", world2d.generate("left", 1, rng=12)[0])
    assert msgs[-1].best == "left"


def test_empty_library_publishes_unknown(tmp_path):
    with LocalCluster(tmp_path, services=("library", "recognizer")) as c:
        c.wait_counter("recognizer", "reloads", 1)
        traj = world2d.generate("left", 1, rng=2)[0].slice(0, 5)
        msgs = run_episode(c, "lonely", traj)
        assert len(msgs) == 5
        assert all(m.best == "unknown" and m.loglik == {"unknown": 0.0} for m in msgs)
        assert c.child("recognizer").process.poll() is None
        assert not math.isnan(msgs[-1].latency_s)


def test_long_learning_reports_progress_and_does_not_block(cluster):
    import threading
    # 500 times the pre-learned environments: the big request is still running when the small one is answered
    big = schema.LearnRequest.of("big", tuple(world2d.generate("cw", 30, rng=21)), n_envs=1000, seed=0, request="bigreq")
    small = schema.LearnRequest.of("small", tuple(world2d.generate("left", 3, rng=22)), n_envs=2, seed=0)
    progress, finished = [], []

    def run_big() -> None:
        client.learn_activity(cluster.session, big, timeout=120, on_progress=progress.append)
        finished.append("big")

    thread = threading.Thread(target=run_big)
    thread.start()
    deadline = time.monotonic() + 30
    while not progress and time.monotonic() < deadline:  # the big request is being learned
        time.sleep(0.01)
    client.learn_activity(cluster.session, small, timeout=60)
    finished.append("small")
    thread.join(120)
    assert finished == ["small", "big"]
    assert progress and progress[-1].done == progress[-1].total == 1000 + 30   # environments, then calibration folds
    assert all(p.label == "big" and p.request == "bigreq" for p in progress)
    for label in ("big", "small"):
        assert client.delete_task(cluster.session, label).ok


def test_bad_learn_request_names_the_field_and_append_adds_demos(cluster):
    doc = json.loads(schema.encode(schema.LearnRequest.of("x", tuple(world2d.generate("left", 2, rng=1)), n_envs=2)))
    doc["demos"][1]["samples"][0]["t"] = "soon"
    with pytest.raises(client.ServiceError, match=r"learn\.demos\[1\]\.samples\[0\]\.t: expected a number"):
        client.query_one(cluster.session, keys.LEARN_ACTIVITY, json.dumps(doc).encode(), timeout=10)
    assert cluster.stats("learner")["bad_learn"] >= 1
    more = schema.LearnRequest.of("left", tuple(world2d.generate("left", 2, rng=30)), n_envs=20, seed=0, append=True)
    reply = client.learn_activity(cluster.session, more, timeout=60)
    assert reply.n_demos == 8 and len(client.get_demos(cluster.session, "left").demos) == 8
