"""``pft record`` through the simulated robots, with real processes: record, learn, recognize (issue 11).

For each robot, a simulator (one process per episode) feeds its driver:
the WAM with a BarrettHand (``pft drive wam-sim`` on a udp_multicast CAN bus
kept on this host, polled by ``pft drive wam``) and the ATHLETE limb with
its gripper (``pft drive athlete-sim`` over MAVLink 2 on UDP loopback, read
by ``pft drive athlete-bridge``). ``pft record`` writes each explicit
episode to a file. Two tasks share the arm's path and differ in the hand:
"grasp" closes it during the reach, "reach" keeps it open. The files must
carry the effector's orientation (Q) and the hand channel (D); the library
learned from them must name the task of a new episode played through the
same chain (library + recognizer services).
"""

from __future__ import annotations

import json
import socket
import subprocess
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from drivers.athlete.kinematics import DEFAULT_CHAIN, load_chain
from drivers.dh import Chain
from drivers.motion import JointMotion
from drivers.wam.kinematics import wam7
from pft import TaskLibrary
from pft.recording import load_demos
from services import client, keys, schema
from services.harness import Collector, LocalCluster, free_port, spawn_pft, stop_processes, wait_until

REACH_S = 1.0
END_S = 10.0      # held until the episode is stopped (the ATHLETE simulator loops its motion)
RATE = 100.0
TASKS = {"grasp": True, "reach": False}   # label -> the hand closes during the reach
N_TRIALS = 3


class _Robot:
    """One robot's driver and simulator command lines, its chain, its reach (``ready + s·swing``) and how
    long a new simulator holds still first (``hold_s``: the WAM adapter wakes the new pucks meanwhile)."""

    def __init__(self, name: str, chain: Chain, ready, swing, driver: list[str], sim: list[str],
                 hold_s: float) -> None:
        self.name, self.chain, self.ready, self.swing = name, chain, np.asarray(ready), np.asarray(swing)
        self.driver, self.sim, self.hold_s = driver, sim, hold_s


def _wam() -> _Robot:
    port = str(free_port(socket.SOCK_DGRAM))
    return _Robot("wam1", wam7().chain, [0.0, 0.6, 0.0, 1.2, 0.0, 0.0, 0.0], np.linspace(0.5, -0.3, 7),
                  ["wam", "--port", port, "--rate", str(RATE), "--robot", "wam1"], ["wam-sim", "--port", port], 1.0)


def _athlete() -> _Robot:
    port = free_port(socket.SOCK_DGRAM)
    doc = json.loads(DEFAULT_CHAIN.read_text())
    return _Robot("athlete1", load_chain(), doc["ready"], doc["swing"],
                  ["athlete-bridge", "--url", f"udpin:127.0.0.1:{port}", "--robot", "athlete1"],
                  ["athlete-sim", "--url", f"udpout:127.0.0.1:{port}", "--rate", str(RATE)], 0.5)


def _motion(robot: _Robot, closes: bool, scale: float, duration: float) -> JointMotion:
    """Hold, reach (``s`` a half raised cosine), hold; the hand closes over the second half of the reach."""
    t = np.arange(0.0, robot.hold_s + duration + END_S, 1.0 / RATE)
    u = np.clip((t - robot.hold_s) / duration, 0.0, 1.0)
    q = robot.ready + (0.5 - 0.5 * np.cos(np.pi * u))[:, None] * (scale * robot.swing)
    hand = np.clip(2.0 * u - 1.0, 0.0, 1.0) if closes else np.zeros_like(t)
    return JointMotion.from_arrays(t, q, hand)


class _Arm:
    """The state stream of one robot and one episode at a time, each played by a fresh simulator process."""

    def __init__(self, cluster: LocalCluster, tmp_path: Path, robot: _Robot) -> None:
        self.cluster, self.tmp, self.robot = cluster, tmp_path, robot
        self.states: list[schema.StateMessage] = []
        self._sub = cluster.session.declare_subscriber(keys.state_key(robot.name), lambda s: self.states.append(
            schema.decode(s.payload.to_bytes(), schema.StateMessage)))
        self.episodes = 0

    def _near(self, q: np.ndarray, tol: float = 0.002) -> bool:
        p = self.robot.chain.pose(q)[0]
        return bool(self.states) and np.linalg.norm(np.array(self.states[-1].effector.p) - p) < tol

    def play(self, motion: JointMotion, at_end: Callable[[int], None] | None = None) -> None:
        """Run one episode: start when the arm is at ready, stop once it has reached the end and the hand
        has followed (after ``at_end(seq of the last state)``); the simulator is stopped after it."""
        self.episodes += 1
        path = self.tmp / f"motion-{self.episodes}.npz"
        motion.save(path)
        n = len(self.states)
        sim = spawn_pft(self.tmp, f"sim-{self.episodes}", "drive", *self.robot.sim, "--joints", str(path))
        try:
            wait_until(lambda: len(self.states) > n and self._near(motion.q[0]), 20,
                       "states of the new simulator at ready")
            self.cluster.episode(self.robot.name, "start")
            hand = int(motion.hand[-1] > 0.5)
            end = motion.q[-1]
            wait_until(lambda: self._near(end) and self.states[-1].D.get("gripper") == hand, 20,
                       "the end of the reach")
            time.sleep(0.1)
            if at_end is not None:
                at_end(self.states[-1].seq)
            self.cluster.episode(self.robot.name, "stop")
        finally:
            stop_processes([sim])

    def close(self) -> None:
        self._sub.undeclare()


def _record(arm: _Arm, label: str, rng: np.random.Generator) -> Path:
    out = arm.tmp / "demos" / label
    rec = spawn_pft(arm.tmp, f"record-{label}", "record", arm.robot.name, "--label", label, "--trials", str(N_TRIALS),
                    "--no-auto", "--out", str(out), "--mode", "client", "--connect", arm.cluster.hub,
                    stdout=subprocess.PIPE)
    try:
        assert rec.stdout.readline().startswith(b"recording " + arm.robot.name.encode()), "pft record did not start"
        for _ in range(N_TRIALS):
            arm.play(_motion(arm.robot, TASKS[label], rng.uniform(0.9, 1.1), rng.uniform(0.9, 1.1) * REACH_S))
        assert rec.wait(10) == 0
        assert rec.stdout.read().count(b" samples, orientation, D: gripper)\n") == N_TRIALS   # what it says it saved
    finally:
        stop_processes([rec])
    return out


def _check_recorded(traj, closes: bool) -> None:
    assert traj.has_orientation and set(traj.D) == {"gripper"}
    # the wrist turns with the reach: the recorded orientation is the arm's, not the identity
    assert abs(traj.Q[0, 0] @ traj.Q[-1, 0]) < 1.0 - 1e-3
    assert traj.D["gripper"][0] == 0 and traj.D["gripper"][-1] == int(closes)


@pytest.mark.parametrize("make_robot", [_wam, _athlete], ids=["wam", "athlete"])
def test_recorded_orientation_and_hand_learn_and_recognize(tmp_path, make_robot):
    robot = make_robot()
    rng = np.random.default_rng(0)
    procs = []
    with LocalCluster(tmp_path, services=("library", "recognizer")) as cluster:
        try:
            procs.append(spawn_pft(tmp_path, "driver", "drive", *robot.driver, "--mode", "client",
                                   "--connect", cluster.hub))
            arm = _Arm(cluster, tmp_path, robot)
            lib = TaskLibrary()
            for label, closes in TASKS.items():
                demos = [traj for traj, _ in load_demos(_record(arm, label, rng))]
                assert len(demos) == N_TRIALS
                for traj in demos:
                    _check_recorded(traj, closes)
                lib.learn_activity(label, demos, n_envs=20, rng=0)
            for label in lib.labels:
                entry = lib[label]
                client.store_task(cluster.session, schema.TaskMessage(label, entry.to_bytes(), n_demos=entry.n_demos))
            cluster.wait_tasks(len(TASKS))

            collector = Collector(cluster.session, robot.name)
            ends = {}
            for label, closes in TASKS.items():
                def caught_up(seq: int, label: str = label) -> None:   # the recognizer may lag on a loaded machine
                    wait_until(lambda: collector.messages and collector.messages[-1].seq >= seq, 20, "likelihoods")
                    ends[label] = collector.messages[-1]
                arm.play(_motion(robot, closes, 1.0, REACH_S), caught_up)
            collector.close()
            arm.close()
            for label, last in ends.items():
                other = next(k for k in TASKS if k != label)
                assert last.best == label, (label, last.loglik)
                assert last.loglik[label] > last.loglik[other] and last.progress[label] > 0.8
        finally:
            stop_processes(procs)
