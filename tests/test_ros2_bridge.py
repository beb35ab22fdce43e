"""A simulated rmw_zenoh node streams CDR poses through `pft drive ros2` to the recognizer, and reads the
likelihoods back as ROS 2 topics (with attachments and liveliness tokens)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

pytest.importorskip("rosbags")

from drivers.ros2 import rmw                                       # noqa: E402
from drivers.ros2.bags import pose_stamped                         # noqa: E402
from drivers.ros2.bridge import DIAGNOSTIC, STRING                 # noqa: E402
from drivers.ros2.cdr import deserialize                          # noqa: E402
from pft import TaskLibrary, Trajectory                            # noqa: E402
from services import client, keys, schema                          # noqa: E402
from services.harness import Collector, LocalCluster, spawn_pft, stop_processes, wait_until   # noqa: E402

RATE = 100.0
START = np.array([0.4, 0.0, 0.3])
DIRECTIONS = {"reach": np.array([0.3, 0.0, 0.0]), "lift": np.array([0.0, 0.0, 0.3])}


def path(task, scale, duration=2.0):
    t = np.arange(0.0, duration + 1e-9, 1.0 / RATE)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    return t, START + scale * s[:, None] * DIRECTIONS[task]


def _library():
    lib, rng = TaskLibrary(), np.random.default_rng(0)
    for task in DIRECTIONS:
        demos = []
        for _ in range(5):
            t, P = path(task, rng.uniform(0.9, 1.1), rng.uniform(1.8, 2.2))
            demos.append(Trajectory.from_arrays(t, P[:, None], np.tile([1.0, 0, 0, 0], (len(t), 1, 1))))
        lib.learn_activity(task, demos, n_envs=10, rng=0, calibrate=False)
    return lib


def _play_reach(cluster, pub, states) -> np.ndarray:
    """A reach as ROS poses: at rest until the episode starts, then the path at RATE; its sample times."""
    t, P = path("reach", 1.0)
    t0 = time.time_ns()
    for _ in range(10):
        pub.put(pose_stamped(P[0], np.array([1.0, 0, 0, 0]), t0, "world"))
        time.sleep(0.02)
    wait_until(lambda: states, 10, "the first state")
    cluster.episode("arm1", "start")
    time.sleep(0.3)
    for ti, p in zip(t, P):
        pub.put(pose_stamped(p, np.array([1.0, 0, 0, 0]), t0 + int((ti + 0.3) * 1e9), "world"))
        time.sleep(1.0 / RATE)
    return t


def test_cdr_poses_through_the_bridge_to_the_recognizer_and_back(tmp_path):
    lib = _library()
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"robot": "arm1", "domain": 5,
                                   "effector": {"topic": "/arm1/ee_pose", "type": "geometry_msgs/msg/PoseStamped"}}))
    with LocalCluster(tmp_path, services=("library", "recognizer")) as cluster:
        proc = None
        try:
            for label in lib.labels:
                entry = lib[label]
                client.store_task(cluster.session, schema.TaskMessage(label, entry.to_bytes(), n_demos=entry.n_demos))
            cluster.wait_tasks(2)
            session = cluster.session
            statuses, states, best, diagnostics = [], [], [], []
            subs = [session.declare_subscriber(keys.status_key("arm1"), lambda s: statuses.append(
                        schema.decode(s.payload.to_bytes(), schema.StatusMessage))),
                    session.declare_subscriber(keys.state_key("arm1"), lambda s: states.append(1))]
            collector = Collector(session, "arm1")
            talker = rmw.RosNode(session, "talker", domain=5)
            pub = talker.publisher("/arm1/ee_pose", "geometry_msgs/msg/PoseStamped")
            talker.subscribe("/pft/arm1/best", STRING, lambda key, raw, att: best.append(
                (key, deserialize(raw, STRING).data, rmw.decode_attachment(att))))
            talker.subscribe("/pft/arm1/likelihoods", DIAGNOSTIC,
                             lambda key, raw, att: diagnostics.append(deserialize(raw, DIAGNOSTIC)))
            proc = spawn_pft(tmp_path, "bridge", "drive", "ros2", "--map", str(mapping), "--mode", "client",
                             "--connect", cluster.hub)
            wait_until(lambda: statuses, 30, "bridge status")
            # the bridge's own node and its topics are announced as rmw_zenoh announces them
            tokens = [rmw.parse_token(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/5/**", timeout=2.0)]
            announced = {(t["kind"], t.get("topic")) for t in tokens if t["node"].startswith("pft_")}
            assert {("MS", "/arm1/ee_pose"), ("MP", "/pft/arm1/likelihoods"), ("MP", "/pft/arm1/best"),
                    ("MP", "/pft/arm1/offer")} <= announced

            t = _play_reach(cluster, pub, states)
            wait_until(lambda: collector.messages and collector.messages[-1].seq >= len(states) - 1, 20,
                       "likelihoods of the end of the reach")
            assert collector.messages[-1].best == "reach"
            wait_until(lambda: best and best[-1][1] == "reach", 10, "the ROS best-label topic")
            key, label, (seq, stamp, gid) = best[-1]
            assert key.typename == STRING and key.hash == rmw.type_hash(STRING) and seq >= 1 and len(gid) == 16
            wait_until(lambda: statuses[-1].detail.get("published", 0) >= len(t), 10, "the bridge's counters")
            assert statuses[-1].detail.get("bad", 0) == 0 and statuses[-1].detail.get("unknown", 0) == 0
            status = diagnostics[-1]
            values = {kv.key: float(kv.value) for kv in status.values}
            assert status.message == "reach" and {"loglik/reach", "loglik/lift", "progress/reach"} <= set(values)
            assert values["loglik/reach"] > values["loglik/lift"]
            for s in subs:
                s.undeclare()
            collector.close()
            talker.close()
        finally:
            if proc is not None:
                stop_processes([proc])
