"""``pft bench execution-reach``: whether the WAM reaches every pose the bench's runs command, by IK only.

Reachability needs no physics. For each task and scene of the ``tasks`` part (``TEST_SEED`` + i) the
execution is planned exactly as :func:`benchmarks.execution.run_task` plans it (:func:`benchmarks.execution_scene.plan_for`); its tool
poses are sampled at the start, :data:`N_ALONG` steps in between and the end, each with the orientation
tolerance the bench allows there (:func:`benchmarks.execution_scene.turn_tolerance`). A scene is
``reachable`` when IK reaches its start and end pose (the bench's criterion: a run fails as "unreachable"
when :func:`~benchmarks.execution_scene.rig_at` or :func:`~benchmarks.execution_scene.check_reachable`
raises); ``along`` when, in addition, IK seeded from the previous pose's joint angles reaches every sampled
pose in turn, so the whole path is one continuous branch of the arm within its limits. ``along`` is the
stricter of the two: the impedance controller follows the path in steps of one cycle, its orientation
compliant and its null space free, and completes runs whose sparse samples this check cannot chain.
The ``from_partial`` trials' start and end are their test demonstration's first and last effector
pose, at the full tolerance, as the bench places them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchmarks import execution_scene as es
from benchmarks.report import Report, Table
from pft.trajectory import Trajectory

N_ALONG = 8   # poses sampled between the start and the end of a plan


def plan_poses(entry, scene: es.Scene, n_along: int = N_ALONG) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tool poses of ``scene``'s execution: positions ``(n_along + 2, 3)`` m, orientations ``(n_along + 2, 4)``
    [w, x, y, z] and orientation tolerances ``(n_along + 2,)`` rad; the first is the start, the last the end."""
    tube, ex = es.plan_for(entry, scene)
    idx = np.unique(np.linspace(0, len(ex) - 1, n_along + 2).round().astype(int))
    steps = np.interp(idx, [0, len(ex) - 1], [0, tube.n_steps - 1]).round().astype(int)
    turns = np.array([es.turn_tolerance(tube, int(s)) for s in steps])
    return ex.p[idx], ex.q[idx], turns


def reach_of(P: np.ndarray, Q: np.ndarray, turns: np.ndarray, offset: np.ndarray | None = None) -> dict[str, Any]:
    """IK on poses ``P (n, 3)`` m, ``Q (n, 4)``, ``turns (n,)`` rad (start first, end last); ``offset (3,)`` m is
    added to every position (the same scene seen from a base moved by ``-offset``, axes parallel)."""
    from drivers.wam.ik import IKError
    P = P if offset is None else P + offset
    out: dict[str, Any] = {"start": True, "end": True, "along": True, "error": None}
    joints = []
    for k in (0, len(P) - 1):
        try:
            joints.append(es.wam_ik(turns[k]).solve(P[k], Q[k]))
        except IKError as exc:
            out["start" if k == 0 else "end"], out["along"], out["error"] = False, False, str(exc)
    if not out["along"]:
        return out
    q = joints[0]
    for k in range(1, len(P)):   # one branch: each pose from the last one's joint angles, no restart
        q, ok = es.wam_ik(turns[k]).continue_from(P[k], Q[k], q)
        if not ok:
            out["along"], out["error"] = False, f"pose {k} of {len(P)} not reached from pose {k - 1}'s branch"
            break
    return out


def task_poses(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """The effector poses a task fixes along ``traj`` (a world3d trajectory): its start, every change of its gripper
    and its end; positions ``(k, 3)`` m, orientations ``(k, 4)`` [w, x, y, z]."""
    grip = traj.D.get("gripper")
    changes = [] if grip is None else (np.flatnonzero(np.diff(np.asarray(grip)) != 0) + 1).tolist()
    idx = sorted({0, traj.n_steps - 1, *changes})
    return traj.P[idx, 0], traj.Q[idx, 0]


def nominal(scene: es.Scene) -> Trajectory:
    """The scene's task done without human variability (the noise-free rendering of its world3d plan)."""
    from pft.datasets import world3d
    from pft.datasets.handpath import Variability
    return world3d.demonstrate(scene.motion, scene.env, variability=Variability().scaled(0.0), rng=scene.seed)


def out_of_reach(traj: Trajectory) -> str | None:
    """Why the WAM cannot be placed at one of :func:`task_poses` of ``traj`` by IK at its full tolerance
    (:func:`benchmarks.execution_scene.wam_ik`), or None if it reaches them all: a check on the scene, made
    before and without any method's plan."""
    from drivers.wam.ik import IKError
    P, Q = task_poses(traj)
    for k in range(len(P)):
        try:
            es.wam_ik().solve(P[k], Q[k])
        except IKError as exc:
            return f"task pose {k} of {len(P)}: {exc}"
    return None


SEED_BLOCK = 10_000   # seeds one part of the execution bench may draw: its block is [first, first + SEED_BLOCK)


@dataclass
class SceneDraw:
    """Test scenes drawn in seed order from ``first``, each kept only if the WAM reaches the poses its task fixes
    (:func:`out_of_reach`: of the noise-free task, or with ``operator`` of the test demonstration the operator
    plays); ``drawn`` seeds used so far, ``rejected`` each scene left out, with IK's reason."""

    first: int
    operator: bool = False
    drawn: int = 0
    rejected: list[str] = field(default_factory=list)

    def scene(self, task: str) -> es.Scene:
        """The next scene of ``task`` the WAM reaches (seeds never leave the part's block)."""
        while self.drawn < SEED_BLOCK:
            seed = self.first + self.drawn
            self.drawn += 1
            scene = es.make_scene(task, seed)
            why = out_of_reach(scene.demo if self.operator else nominal(scene))
            if why is None:
                return scene
            self.rejected.append(f"{task} seed {seed}: {why}")
        raise RuntimeError(f"scenes: no reachable {task} scene left in seeds {self.first}+{SEED_BLOCK}")

    def counts(self) -> dict[str, int]:
        return {"scenes_drawn": self.drawn, "scenes_out_of_reach": len(self.rejected)}


def scene_seeds(which: str, n: int) -> list[int]:
    """Scene seeds: ``test``, the ``tasks`` part's (``TEST_SEED`` + i), or ``mount``, the ones the mount was chosen on
    (:data:`MOUNT_SEED` + i, at most :data:`MOUNT_SCENES`)."""
    from benchmarks.execution import TEST_SEED
    if which == "test":
        return [TEST_SEED + i for i in range(n)]
    if which == "mount":
        return [MOUNT_SEED + i for i in range(min(n, MOUNT_SCENES))]
    raise ValueError(f"scenes: expected 'test' or 'mount', got {which!r}")


MOUNT_SEED, MOUNT_SCENES = 1000, 75   # drivers.wam.model: the mount is chosen on these scenes, never on test ones


def tasks_reach(lib, tasks: tuple[str, ...], seeds: list[int], offset: np.ndarray | None, along: bool
                ) -> tuple[dict[str, dict], list[str]]:
    """Per task: ``n``, ``reachable`` (start and end), ``along`` (the whole path on one branch; None if not asked)
    over the scenes of ``seeds``; and every unreachable scene with IK's reason."""
    out, failures = {}, []
    for task in tasks:
        rows = []
        for seed in seeds:
            P, Q, turns = plan_poses(lib[task], es.make_scene(task, seed))
            if not along:
                P, Q, turns = P[[0, -1]], Q[[0, -1]], turns[[0, -1]]
            r = reach_of(P, Q, turns, offset)
            rows.append(r)
            if not (r["start"] and r["end"]):
                failures.append(f"{task} seed {seed} ({'start' if not r['start'] else 'end'}): {r['error']}")
        out[task] = {"n": len(rows), "reachable": sum(r["start"] and r["end"] for r in rows),
                     "along": sum(r["along"] for r in rows) if along else None}
    return out, failures


def partial_reach(tasks: tuple[str, ...], n: int, offset: np.ndarray | None) -> tuple[dict[str, Any], list[str]]:
    """The ``from_partial`` trials' start and end poses (their test demonstration's), as the bench places them."""
    from benchmarks.execution import _round_robin
    ok, failures = 0, []
    for task, seed in _round_robin(tasks, n, 10_000):
        demo = es.make_scene(task, seed).demo
        r = reach_of(demo.P[[0, -1], 0], demo.Q[[0, -1], 0], np.array([None, None]), offset)
        ok += r["start"] and r["end"]
        if not (r["start"] and r["end"]):
            failures.append(f"from_partial {task} seed {seed}: {r['error']}")
    return {"n": n, "reachable": ok}, failures


def run(args) -> Report:
    """The reach of every task's runs (``--scenes``) and of the take-overs, from the mount or ``--mount``."""
    from benchmarks.execution import learn
    from drivers.wam.kinematics import MOUNT7
    from pft.datasets.world3d import MOTIONS
    tasks = tuple(t.strip() for t in args.tasks.split(",") if t.strip()) or MOTIONS
    if set(tasks) - set(MOTIONS):
        raise SystemExit(f"--tasks: expected world3d motions, got {sorted(set(tasks) - set(MOTIONS))}")
    mount = MOUNT7 if not args.mount else np.array([float(x) for x in args.mount.split(",")])
    if mount.shape != (3,):
        raise SystemExit(f"--mount: expected x,y,z in metres, got {args.mount!r}")
    offset = None if not args.mount else MOUNT7 - mount
    n = args.n or (2 if args.quick else 50)
    lib = learn(tasks, args.seed, args.quick)
    doc, failures = {}, []
    doc["tasks"], failures = tasks_reach(lib, tasks, scene_seeds(args.scenes, n), offset, args.along)
    doc["from_partial"], more = partial_reach(tasks, n, offset) if args.scenes == "test" else ({}, [])
    doc["unreachable"] = failures + more
    doc["protocol"] = (f"IK only (drivers.wam.ik), the WAM's base at {mount.tolist()} m in the table frame: "
                       f"each task's "
                       f"execution planned as pft bench execution plans it in {n} {args.scenes} scenes; reachable = IK "
                       f"reaches its start and end pose; along = also each of {N_ALONG} poses between, each from the "
                       f"last one's joint angles")
    t = Table(doc["protocol"], ["task", "n", "reachable", "along"])
    for task, r in doc["tasks"].items():
        t.add(task, r["n"], r["reachable"], r["along"])
    if doc["from_partial"]:
        t.add("from_partial", doc["from_partial"]["n"], doc["from_partial"]["reachable"], None)
    return Report("execution-reach", doc, [t], notes=[f"Unreachable ({len(doc['unreachable'])}): "
                                                      + "; ".join(doc["unreachable"])] if doc["unreachable"] else [])


def register(sub) -> None:
    parser = sub.add_parser("execution-reach", help="issue 13: whether the WAM reaches the execution bench's poses "
                                                    "(IK only, no physics)")
    parser.add_argument("--n", type=int, default=None, help="scenes per task (default 50; 2 with --quick)")
    parser.add_argument("--tasks", default="", help="comma-separated world3d motions (default: all)")
    parser.add_argument("--scenes", default="test", choices=("test", "mount"),
                        help="the execution bench's test scenes, or the ones the mount is chosen on (seeds 1000-1074)")
    parser.add_argument("--mount", default="", help="x,y,z m: the base elsewhere in the table frame (axes parallel)")
    parser.add_argument("--along", action="store_true", help="also check the path between start and end")
    parser.add_argument("--seed", type=int, default=0, help="demonstrations' seed (default %(default)s)")
    parser.set_defaults(bench=run)
