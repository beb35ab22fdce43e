"""The whole chain with real processes: device simulator → driver → Zenoh → recognizer → likelihoods.

Both robots at once: a simulated WAM on a udp_multicast CAN bus (kept on
this host) polled by ``pft drive wam``, and a simulated ATHLETE limb on
MAVLink 2 over UDP loopback read by ``pft drive athlete-bridge``. Each
simulator holds still, then performs a "reach"; the recognizer, with
"reach" and "retract" learned from FK demonstrations of both robots, must
name "reach" for each robot.
"""

from __future__ import annotations

import json
import socket
import time

import numpy as np

from drivers.athlete.kinematics import DEFAULT_CHAIN, load_chain
from drivers.motion import JointMotion
from drivers.wam.kinematics import wam7
from pft import TaskLibrary, Trajectory
from services import client, keys, schema
from services.harness import Collector, LocalCluster, free_port, spawn_pft, stop_processes, wait_until

HOLD_S = 2.0
REACH_S = 3.0
WAM_READY, WAM_SWING = np.array([0, 0.6, 0, 1.2, 0, 0, 0.0]), np.linspace(0.5, -0.3, 7)


def _reach(ready, swing, scale, duration, rate, hold=0.0):
    """Joint path ``ready + s(t)·scale·swing`` with ``s`` a half raised cosine 0 → 1, after ``hold`` seconds still."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    q = ready + s[:, None] * (scale * swing)
    if hold:
        th = np.arange(0.0, hold, 1.0 / rate)
        q = np.concatenate([np.repeat(q[:1], len(th), 0), q])
        t = np.concatenate([th, t + hold])
    return t, q


def _learn(lib, prefix, chain, ready, swing, rng):
    for label, sign in (("reach", 1.0), ("retract", -1.0)):
        demos = []
        for _ in range(5):
            t, q = _reach(ready, swing, sign * rng.uniform(0.9, 1.1), rng.uniform(0.9, 1.1) * REACH_S, 50.0)
            demos.append(Trajectory.from_arrays(t, chain.transform(q)[:, :3, 3]))
        # noise-free synthetic demos: an open-set test calibrated on them rejects the driver chain's own noise
        lib.learn_activity(f"{prefix}_{label}", demos, n_envs=20, rng=0, calibrate=False)


def _library_and_motions(tmp_path):
    """Reach/retract tasks of both robots, and a reach of each as a joint motion file; returns the library."""
    rng = np.random.default_rng(0)
    arm, limb = wam7(), load_chain()
    doc = json.loads(DEFAULT_CHAIN.read_text())
    lib = TaskLibrary()
    for name, chain, ready, swing in (("wam", arm.chain, WAM_READY, WAM_SWING),
                                      ("limb", limb, np.array(doc["ready"]), np.array(doc["swing"]))):
        _learn(lib, name, chain, ready, swing, rng)
        t, q = _reach(ready, swing, 1.0, REACH_S, 100.0, hold=HOLD_S)
        JointMotion.from_arrays(t, q).save(tmp_path / f"{name}.npz")
    return lib


def _start_episodes(cluster, states, timeout=30.0):
    """Start each robot's episode at its first state: T(0) is the arm at rest before the reach."""
    started = set()
    deadline = time.monotonic() + timeout
    while len(started) < len(states) and time.monotonic() < deadline:
        for robot in states:
            if states[robot] and robot not in started:
                cluster.episode(robot, "start")
                started.add(robot)
        time.sleep(0.02)
    assert started == set(states)


def test_simulators_to_likelihoods_for_wam_and_athlete(tmp_path):
    lib = _library_and_motions(tmp_path)
    can_port, mav_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    procs = []
    with LocalCluster(tmp_path, services=("library", "recognizer")) as cluster:
        try:
            for label in lib.labels:
                entry = lib[label]
                client.store_task(cluster.session, schema.TaskMessage(label, entry.to_bytes(), n_demos=entry.n_demos))
            cluster.wait_counter("recognizer", "reloads", 2)
            time.sleep(0.5)

            states = {"wam1": [], "athlete1": []}
            statuses = {"wam1": [], "athlete1": []}
            subs = [cluster.session.declare_subscriber(keys.state_key(r), lambda s, r=r: states[r].append(
                schema.decode(s.payload.to_bytes(), schema.StateMessage))) for r in states]
            subs += [cluster.session.declare_subscriber(keys.status_key(r), lambda s, r=r: statuses[r].append(
                schema.decode(s.payload.to_bytes(), schema.StatusMessage))) for r in statuses]
            collectors = {r: Collector(cluster.session, r) for r in states}

            zenoh_args = ["--mode", "client", "--connect", cluster.hub]
            # drivers first, so the simulators' first frames find them listening
            procs.append(spawn_pft(tmp_path, "wam", "drive", "wam", "--port", str(can_port), "--rate", "100",
                                   "--robot", "wam1", *zenoh_args))
            procs.append(spawn_pft(tmp_path, "bridge", "drive", "athlete-bridge", "--url",
                                   f"udpin:127.0.0.1:{mav_port}", "--robot", "athlete1", *zenoh_args))
            wait_until(lambda: statuses["wam1"] and statuses["athlete1"], 30, "driver status")
            assert not statuses["wam1"][-1].ok                       # no pucks yet: reported, not fatal
            procs.append(spawn_pft(tmp_path, "wam-sim", "drive", "wam-sim", "--port", str(can_port), "--joints",
                                   str(tmp_path / "wam.npz")))
            procs.append(spawn_pft(tmp_path, "athlete-sim", "drive", "athlete-sim", "--joints", str(tmp_path / "limb.npz"),
                                   "--url", f"udpout:127.0.0.1:{mav_port}", "--rate", "100"))
            _start_episodes(cluster, states)
            time.sleep(HOLD_S + REACH_S + 0.5)
            # on a loaded machine the recognizer may lag: wait until it has caught up with the reach's end
            ends = {r: states[r][-1].seq for r in states}
            wait_until(lambda: all(collectors[r].messages and collectors[r].messages[-1].seq >= ends[r]
                                   for r in states), 20, "likelihoods of the end of the reach")

            assert statuses["wam1"][-1].ok and statuses["wam1"][-1].detail["missing_pucks"] == []
            assert statuses["athlete1"][-1].ok and statuses["athlete1"][-1].detail["link"] == "up"
            for robot, prefix in (("wam1", "wam"), ("athlete1", "limb")):
                msgs = collectors[robot].messages
                assert len(msgs) > 100, robot
                last = msgs[-1]
                assert last.best == f"{prefix}_reach", (robot, last.loglik)
                assert last.loglik[f"{prefix}_reach"] > last.loglik[f"{prefix}_retract"]
                assert last.progress[f"{prefix}_reach"] > 0.8
            # the published pose is the FK of the simulated joints: the WAM's last state is the end of the reach
            end = wam7().chain.pose(WAM_READY + WAM_SWING)[0]
            assert np.linalg.norm(states["wam1"][-1].to_state().P[0] - end) < 0.01
            for s in subs:
                s.undeclare()
            for c in collectors.values():
                c.close()
        finally:
            stop_processes(procs)
