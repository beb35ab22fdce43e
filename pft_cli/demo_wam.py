"""The last part of `pft demo` (`pft demo --wam` alone): the whole loop on the simulated WAM, in physics.

pft learns a few tasks of the thesis' WAM set (:data:`pft.datasets.world3d.WAM_MOTIONS`, in the WAM's base
frame) and stores them in the library service; the library, recognizer and executor run as services. The WAM is
the adapter with its impedance controller (what ``pft drive wam --control`` runs) and the CAN simulator with the
arm in MuJoCo (``pft drive wam-sim --physics``, its table objects placed as in the test scene), exchanging the
real CAN frames in one thread paced at 500 Hz (:class:`PacedRig`: two processes on a loaded host miss cycles,
and an arm without torque falls); the adapter publishes the scene's objects in every state sample (a CAN bus
carries no object poses). The operator (the physics simulator's spring on the tool) performs the first part of a
new demonstration of one task, holds still and lets go; the executor's offer is printed and accepted (as
``pft execute ROBOT`` does); the arm finishes the task in physics. The final effector error to the task's
learned end relative to its object is printed, with success meaning within ``SUCCESS_M``.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

import numpy as np

ROBOT = "wam1"
TASKS = ("ball_to_bin", "wind_cable")
APPROACH_S = 2.0     # the operator brings the arm from its ready pose to the task's start
HOLD_S = 2.0         # and holds it there while the episode starts
STOP_S = 1.0         # at its share of the task the operator holds the arm still, then lets go
SCENE_SEED = 1007    # a new scene (no demonstration used it) whose task the WAM reaches within its limits
SUCCESS_M = 0.02     # the effector within 2 cm of the task's end (issue 13's success)
PHYSICAL = ("cup", "bowl", "bin")   # the scene objects that are bodies in the MuJoCo model


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--wam", action="store_true", help="run only the last part: the whole loop on the simulated WAM")
    p.add_argument("--wam-tasks", default=",".join(TASKS), metavar="A,B",
                   help="WAM tasks to learn; the first is performed (default %(default)s)")
    p.add_argument("--wam-train", type=int, default=5, help="demonstrations per WAM task (default %(default)s)")
    p.add_argument("--view", action="store_true",
                   help="also run `pft view wam1 --arm wam7` (its URL is printed): the arm, the tubes, the commanded path")
    p.add_argument("--view-stats", metavar="FILE", default=None, help="with --view: the viewer's statistics, as JSON")
    p.add_argument("--share", type=float, default=0.4,
                   help="share of the task the operator performs before letting go (default %(default)s)")


def operator_motion(traj, share: float):
    """The operator's joint motion: ready pose → the trajectory's start, a hold, ``share`` of the trajectory by
    IK, a hold there (the operator stops the arm before letting go of it).

    ``traj`` is a world3d demonstration (effector row 0, table frame, m); returns the
    :class:`~drivers.motion.JointMotion` and the time (s) the operator lets go.
    """
    from drivers.motion import JointMotion
    from drivers.wam.ik import WamIK
    from drivers.wam.kinematics import READY7
    from pft.execute import GRIPPER

    k = max(2, int(round(share * traj.n_steps)))
    ik = WamIK()
    q, path = READY7, []
    for p, quat in zip(traj.P[:k, 0], traj.Q[:k, 0]):
        q = ik.solve(p, quat, q)
        path.append(q)
    path = np.array(path)
    dt = float(traj.t[1] - traj.t[0])
    n_in, n_hold, n_stop = int(APPROACH_S / dt), int(HOLD_S / dt), int(STOP_S / dt)
    s = (0.5 - 0.5 * np.cos(np.pi * np.arange(n_in) / n_in))[:, None]
    joints = np.vstack([READY7 + s * (path[0] - READY7), np.repeat(path[:1], n_hold, 0), path,
                        np.repeat(path[-1:], n_stop, 0)])
    grip = np.asarray(traj.D.get(GRIPPER, np.zeros(traj.n_steps)), dtype=float)[:k]
    hand = np.concatenate([np.full(n_in + n_hold, grip[0]), grip, np.full(n_stop, grip[-1])])
    t = np.arange(len(joints)) * dt
    return JointMotion.from_arrays(t, joints, hand), float(t[-1])


def learned_end(demos, traj) -> tuple[str, np.ndarray]:
    """The task's end in ``traj``'s scene: the demonstrations' mean effector end in the frame of the object
    nearest to it (at the start: a carried object does not count), placed on that object in ``traj``.

    Returns the object's name and the end (3,), table frame, m.
    """
    from pft.geometry import quat_to_matrix

    names = traj.names[1:]
    obj = 1 + int(np.argmin(np.linalg.norm(traj.P[0, 1:] - traj.P[-1, 0], axis=1)))
    rel = np.mean([quat_to_matrix(d.Q[0, obj]).T @ (d.P[-1, 0] - d.P[0, obj]) for d in demos], axis=0)
    return names[obj - 1], traj.P[0, obj] + quat_to_matrix(traj.Q[0, obj]) @ rel


def scene(traj) -> tuple[dict, dict]:
    """The adapter's scene (every object: position, orientation) and the physics' table objects (x, y)."""
    objects = {n: (p, q) for n, p, q in zip(traj.names[1:], traj.P[0, 1:], traj.Q[0, 1:])}
    return objects, {n: (float(p[0]), float(p[1])) for n, (p, _) in objects.items() if n in PHYSICAL}


class PacedRig:
    """The WAM adapter with its controller and the physics simulator, over the CAN protocol, in one thread.

    :class:`drivers.wam.lockstep.LoopBus` carries every frame; each 500 Hz cycle advances the shared clock one
    period and is then paced to the wall clock, so a late cycle slows the simulated world instead of starving
    its controller. State and status go out on Zenoh (:class:`drivers.publisher.ZenohSink`), setpoints come in
    on ``command``.
    """

    def __init__(self, session, robot: str, motion, let_go: float, objects: dict, table: dict) -> None:
        from drivers.publisher import ZenohSink, subscribe_commands
        from drivers.wam.adapter import WamAdapter
        from drivers.wam.control import WamController
        from drivers.wam.kinematics import wam7
        from drivers.wam.lockstep import Clock, LoopBus
        from drivers.wam.physics import WamPhysics
        from drivers.wam.simulator import WamSimulator

        arm, hand, self.clock = wam7(), (11, 12, 13), Clock()
        self.physics = WamPhysics(table)
        sim = WamSimulator(None, arm, motion, physics=self.physics, awake=True, hand_pucks=hand, clock=self.clock,
                           let_go=let_go)
        self.sink = ZenohSink(session, robot, "wam")
        self.adapter = WamAdapter(LoopBus(sim, self.clock), arm, self.sink, clock=self.clock, hand_pucks=hand,
                                  controller=WamController(clock=self.clock), objects=objects)
        self.adapter.identify()
        self._commands = subscribe_commands(session, robot, self.adapter.command)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wam-rig", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from drivers.wam.lockstep import PERIOD
        start, k = time.perf_counter(), 0
        while not self._stop.is_set():
            self.clock.now += PERIOD
            self.adapter.step()
            k += 1
            wait = start + k * PERIOD - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.1:   # far behind: restart the pacing here rather than rushing to catch up
                start, k = time.perf_counter(), 0

    @property
    def let_go(self) -> bool:
        """Whether the operator has let go of the arm."""
        return self.physics.operator is None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._commands.undeclare()
        self.sink.close()


def run_wam(args: argparse.Namespace) -> int:
    """Learn, start the services and the simulated WAM, let the operator start, accept the offer, report."""
    import tempfile

    from services.harness import LocalCluster, stop_processes

    tasks = [t.strip() for t in args.wam_tasks.split(",") if t.strip()]
    with tempfile.TemporaryDirectory(prefix="pft-demo-wam-") as tmp:
        print("\nthe whole loop on the simulated WAM (MuJoCo behind CAN): starting library, recognizer and "
              "executor ...", flush=True)
        cluster = LocalCluster(tmp, services=("library", "recognizer", "executor"))
        try:
            cluster.start(timeout=120)   # a loaded machine: the services' first imports take long
            print(f"  services up; hub {cluster.hub}", flush=True)
            demos = _learn(cluster, tasks, args.wam_train, args.seed)
            viewer = _viewer(cluster, tmp, args) if args.view else None
            try:
                return _episode(cluster, demos[tasks[0]], tasks[0], args)
            finally:
                if viewer is not None:
                    stop_processes([viewer])
        finally:
            cluster.stop()


def _viewer(cluster, tmp: str, args: argparse.Namespace):
    """`pft view wam1 --arm wam7` on the cluster (its log in ``tmp``); returns once it subscribed, its URL printed."""
    import re

    from services import client
    from services.harness import spawn_pft

    extra = ["--stats", args.view_stats] if args.view_stats else []
    proc = spawn_pft(Path(tmp), "viewer", "view", ROBOT, "--arm", "wam7", "--mode", "client", "--connect",
                     cluster.hub, *extra)
    client.wait_for(cluster.session, "viewer", timeout=60)
    url = re.search(r"meshcat viewer of \S+ at (\S+)", (Path(tmp) / "viewer.log").read_text(errors="replace"))
    print(f"  viewer up (pft view {ROBOT} --arm wam7): {url.group(1) if url else 'see its log'}", flush=True)
    return proc


def _learn(cluster, tasks: list[str], n: int, seed: int) -> dict[str, list]:
    from pft import TaskLibrary
    from pft.datasets import world3d
    from services import client, schema

    lib, demos = TaskLibrary(), {}
    for i, label in enumerate(tasks):
        t0 = time.perf_counter()
        demos[label] = world3d.generate(label, n, rng=seed + 100 + i)
        entry = lib.learn_activity(label, demos[label], n_envs=20, rng=seed)
        client.store_task(cluster.session, schema.TaskMessage(label, entry.to_bytes(), n_demos=entry.n_demos))
        print(f"learned {label:12s} from {n} world3d demonstrations in {time.perf_counter() - t0:.1f} s", flush=True)
    cluster.wait_tasks(len(tasks))
    return demos


def _episode(cluster, demos: list, truth: str, args: argparse.Namespace) -> int:
    from pft.datasets import world3d

    env = world3d.random_environment(SCENE_SEED)
    traj = world3d.demonstrate(truth, env, rng=SCENE_SEED + 1)
    motion, let_go = operator_motion(traj, args.share)
    objects, table = scene(traj)
    watch = Watch(cluster.session, ROBOT)
    rig = PacedRig(cluster.session, ROBOT, motion, let_go, objects, table)
    print(f"the WAM (adapter with --control, CAN simulator in MuJoCo, paced at 500 Hz) is up; the operator performs "
          f"{truth!r} up to {100 * args.share:.0f} % and lets go", flush=True)
    try:
        return watch.loop(cluster, rig, traj, truth, learned_end(demos, traj))
    finally:
        rig.close()
        watch.close()


class Watch:
    """The WAM's ``state`` and ``status`` and the executor's ``offer``, ``execution`` and ``command`` topics, as
    they arrive."""

    def __init__(self, session, robot: str) -> None:
        from services import keys, schema

        self.session, self.robot = session, robot
        self.states, self.statuses, self.offers, self.events, self.commands = [], [], [], [], []
        topics = ((keys.state_key, schema.StateMessage, self.states),
                  (keys.status_key, schema.StatusMessage, self.statuses),
                  (keys.offer_key, schema.OfferMessage, self.offers),
                  (keys.execution_key, schema.ExecutionEvent, self.events),
                  (keys.command_key, schema.CommandMessage, self.commands))
        self._subs = [session.declare_subscriber(key(robot), lambda s, T=T, out=out: out.append(
            schema.decode(s.payload.to_bytes(), T))) for key, T, out in topics]

    def effector(self) -> np.ndarray:
        return np.array(self.states[-1].effector.p) if self.states else np.full(3, np.inf)

    def loop(self, cluster, rig: PacedRig, traj, truth: str, goal: tuple[str, np.ndarray]) -> int:
        """Start the episode at the task's start, accept the offer, wait for the end and report; 0 when the loop
        went through (the right task offered, accepted and executed to its end).

        ``goal``: the task's object and its learned end in this scene (:func:`learned_end`)."""
        from services.harness import wait_until

        wait_until(lambda: np.linalg.norm(self.effector() - traj.P[0, 0]) < 0.03, 60, "the arm at the task's start")
        cluster.episode(self.robot, "start")
        print(f"  the arm is at the start of {truth!r}; episode started", flush=True)
        reply = self._accept(rig)
        final = ("done", "cancelled", "stopped_by_operator", "failed")
        wait_until(lambda: any(e.event in final and e.execution == reply.execution for e in self.events),
                   reply.duration_s + 30, "the end of the execution")
        event = next(e for e in self.events if e.event in final and e.execution == reply.execution)
        time.sleep(1.0)   # the arm settles on the last setpoint
        self._report(event, traj, goal)
        return 0 if event.event == "done" and reply.label == truth else 1

    def _accept(self, rig: PacedRig):
        """Wait for the offer and for the operator to let go (accepting earlier would fight its hand); accept."""
        from services import client, schema
        from services.harness import wait_until

        wait_until(lambda: any(o.active for o in self.offers), 60, "an offer")
        offer = next(o for o in self.offers if o.active)
        print(f"  offer: {offer.label!r} at progress {offer.progress:.2f}; the operator goes on", flush=True)
        wait_until(lambda: rig.let_go, 60, "the operator to let go")
        offer = next(o for o in reversed(self.offers) if o.active)
        print(f"  the operator let go; offer now: {offer.label!r} (probability {offer.probability:.2f}, margin "
              f"{offer.margin:.2f}, progress {offer.progress:.2f}) -- accepting it, as `pft execute {self.robot}` does",
              flush=True)
        reply = client.execute(self.session, self.robot, schema.ExecuteRequest())
        print(f"  execution {reply.execution}: {reply.label!r} from tube step {reply.from_step}, {reply.n_setpoints} "
              f"setpoints at {reply.rate_hz:.0f} Hz over {reply.duration_s:.1f} s (planned in {reply.plan_s:.3f} s)",
              flush=True)
        return reply

    def _report(self, event, traj, goal: tuple[str, np.ndarray]) -> None:
        obj, end = goal
        error = float(np.linalg.norm(self.effector() - end))
        tracking = float(np.linalg.norm(self.effector() - self.commands[-1].p)) if self.commands else float("nan")
        own = float(np.linalg.norm(self.effector() - traj.P[-1, 0]))
        print(f"  execution {event.event} after {len(self.commands)} setpoints"
              f"{': ' + event.detail if event.detail else ''}; the arm is {100 * tracking:.1f} cm from the last "
              f"setpoint and {100 * own:.1f} cm from where this demonstration ended", flush=True)
        print(f"  final effector error to the task's learned end (relative to the {obj}) {100 * error:.1f} cm: "
              f"{'success' if error < SUCCESS_M else 'NOT a success'} (the criterion: within "
              f"{100 * SUCCESS_M:.0f} cm)", flush=True)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
