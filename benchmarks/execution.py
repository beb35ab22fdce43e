"""``pft bench execution``: issue 13's figures, every run in MuJoCo through the WAM's CAN protocol.

Protocol. Each task of :data:`pft.datasets.world3d.MOTIONS` (the WAM set and the rest) is learned from
10 demonstrations in random scenes (``pft bench world3d``'s number; seeds from ``--seed``), then run in
``--n`` new random environments whose seeds (``TEST_SEED`` + i) no demonstration used, the first test
demonstration of each giving the scene's initial state. Nothing is tuned on them. The WAM stands on its
mount (:data:`drivers.wam.kinematics.MOUNT7` in world3d's table frame, chosen on scene seeds 1000–1074).

Scenes the robot can reach: as an engineer places the objects where the arm reaches, a scene is kept only
if IK places the WAM, at its full tolerance, at every pose its task fixes there (the start, every gripper
change and the end; :class:`benchmarks.execution_reach.SceneDraw`): of the task done without human
variability for ``tasks`` and ``obstacles``, of the test demonstration the operator plays for
``from_partial``. The check looks at the scene alone, before and without any method's plan; the next seed
is drawn until the part has its scenes, and ``scenes_drawn`` / ``scenes_out_of_reach`` say how many were
drawn and left out (per task for ``tasks``). Each part draws in its own block of 10 000 seeds (``tasks``
from ``TEST_SEED``, ``from_partial`` +10 000, ``obstacles`` +20 000, ``compliance`` +30 000, ``latency``
+40 000), far from the mount's (1000–1074) and from the demonstrations' (``SeedSequence(--seed)``). The
world3d recognition benches keep their scenes as they are. A run whose plan IK cannot reach in a kept
scene still counts as a failure, named in ``unreachable``.

* ``tasks``: ``pft.execute.tube_for(entry, initial state)`` (the executor service's call: the tube normalized
  piecewise at its key steps, :mod:`pft.key_steps`) → ``plan_execution`` at 500 Hz (a grasp in mid-motion
  bent onto the state's object nearest the closing point, :mod:`pft.execute.grasp`) → one setpoint per
  cycle through :class:`~drivers.wam.lockstep.LockstepRig` (adapter, impedance controller with the
  execution's stiffness, CAN frames, simulator, MuJoCo), scene objects as bodies, a carried object
  welded by the hand. ``success``: a plan the executor service would run (not ``refused``) whose
  simulated tool, after holding the last setpoint 0.5 s, is within 2 cm of the tube's end, with the
  carried object where it belongs (:func:`execution_scene.outcome`; ``physics_success`` the same without
  the refusal: what the run did in the physics);
  ``in_tube_fraction``: executed samples whose simulated tool is within Mahalanobis 3 of the tube's
  position at that sample (the tube's, not the bent path's); ``tracking_rms_m``: simulated vs commanded
  position; ``refused``: runs whose plan the executor service would not run (its report: a grasp bend
  onto an object outside the tube leaves it): a task the product does not finish, so a failure in
  ``success``; they are run all the same for the other figures.
* ``from_partial``: the operator spring of :mod:`drivers.wam.physics` plays the test demonstration on
  the gravity-compensated arm and lets go at a random 30–60 %; ``pft.Recognizer`` (every task learned)
  runs on the simulated states at 50 Hz. The take-over is executed for the operator's task, as an
  operator accepting the offer for the task they are doing (``pft execute ROBOT LABEL --from now``):
  the recognizer's matched step n* *for that label* and the simulated pose start
  ``plan_execution(start=n*, current=...)``; ``recognized``, whether the recognizer's own best label
  at the stop was that task, is reported beside it (issue 17's figure, not this one). An object the
  operator has already let go of, with no grasp left in the take-over, must rest where the operator's hand
  left it (the release is the operator's, not the tube's); otherwise where the tube releases it.
  ``max_jump_ratio``: the largest commanded step (from the simulated pose on) over the tube's own
  largest step at 500 Hz.
* ``obstacles``: a sphere of ``SPHERE_RADIUS`` on the nominal path of the tool point (the hand's grasp
  point, :data:`drivers.wam.kinematics.TCP7`; the path is the plan ``tasks`` runs in the scene, drawn onto
  the learned end, a grasp bent onto its object), 25–75 % of the way, its surface at least 3 cm from the
  tool point at start and goal and from the hand's bulk wherever the path is fixed: the start, the goal
  and every gripper change (a sphere the hand touches there cannot be avoided by a run that starts,
  grasps, releases and ends where the tube does), and with room in the tube beside it
  (:func:`benchmarks.execution_obstacles.room_beside`, :func:`pft.execute.room.has_room`: through every
  stretch where the nominal path brings pft's planning bulk within the planner's clearance of it, a continuous
  sequence of shifts on a lattice inside the tube's 3σ keeps the bulk clear; without such a witness the
  passage is absent or too thin to count on). A scene with no such place (judged at its first
  ``ROOM_TRIES`` places clear of the fixed poses) is counted in ``scenes_skipped`` by reason and the next one
  drawn for the task, up to ``SPHERE_SCENES`` per trial (both in :mod:`benchmarks.execution_obstacles`), then
  the next task takes the trial: scenes are drawn in seed order until ``--n-trials``
  have a sphere. ``pft`` plans as ``tasks`` does (the learned
  end, the grasp bend), around the sphere with the WAM's bulk as spheres: wrist, last link, palm and
  fingers of the MuJoCo model (:func:`wam_effector`), turned with the planned orientation sample by sample, and the forearm (links
  4-5) at IK postures along the nominal path (:func:`arm_effector`); ``pft_tool`` with the tool point
  alone; both grown by ``TRACKING_ALLOWANCE``, with the path kept on its reference around a gripper change
  (a refused plan counts as a failure in every figure); movement_primitives' DMP
  with its obstacle coupling term on the sphere's centre and its goal the nominal path's end, run with
  the same tool point, orientation, gripper and stiffness. ``success`` as in ``tasks``, against the
  nominal path's end and release. ``collision_free``: no geom of the simulated arm's links 1-7 and hand
  ever within the sphere, the settling included. ``tool_clear``: the tool point never within it.
* ``compliance``: the same 10 N push (world +y) while the arm holds the sample of one task where the
  tube is widest along y, then where it is narrowest (stiffness from the execution).
* ``latency``: through the executor service on loopback: accepting from now (the operator a third of the
  way), and a request from the start; ``plan_s`` a 10 s task with a sphere.

Trials of ``from_partial`` and ``obstacles`` go round the tasks, ``--n-trials`` in all (default ``--n``).
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Callable

import numpy as np

from benchmarks import execution_scene as es
from benchmarks.execution_obstacles import OBSTACLE_METHODS, SPHERE_RADIUS, obstacles_section
from benchmarks.execution_reach import SceneDraw
from benchmarks.report import Report, Table

N_TRAIN = 10
TEST_SEED = 900_000          # test environments' seeds start here; demonstrations use SeedSequence(--seed)
PUSH = 10.0                  # N
COMPLIANCE_TASK = "ball_to_bin"
QUICK_TASKS = ("reach", "ball_to_bin")
PARTS = ("tasks", "from_partial", "obstacles", "compliance", "athlete", "latency")


def log(msg: str) -> None:
    print(msg, flush=True)


def learn(tasks: tuple[str, ...], seed: int, quick: bool):
    """A TaskLibrary with every task learned from :data:`N_TRAIN` world3d demonstrations."""
    from pft import TaskLibrary
    from pft.datasets import world3d
    lib = TaskLibrary()
    seeds = np.random.SeedSequence(seed).spawn(len(world3d.MOTIONS))   # a task's demonstrations: whatever the others
    for task in tasks:
        demos = world3d.generate(task, N_TRAIN, rng=np.random.default_rng(seeds[world3d.MOTIONS.index(task)]))
        lib.learn_activity(task, demos, rng=seed, **({"n_envs": 10} if quick else {}))
    return lib


def _tube_position(tube, ex) -> np.ndarray:
    """The tube's mean position ``(T, 3)`` m at each sample of ``ex`` (at the tube time it stands for)."""
    from pft.execute.nominal import Nominal
    return Nominal.of(tube).position(ex.tube_time)[0]


def _in_tube(run: es.Run, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    from pft.execute.obstacles import mahalanobis
    return mahalanobis(run.p, mean, cov)


def run_task(entry, scene: es.Scene) -> dict[str, Any]:
    """One execution from step 0 in ``scene``: the figures of one environment."""
    tube, ex = es.plan_for(entry, scene)
    es.check_reachable(ex.p[-1], ex.q[-1], es.turn_tolerance(tube, tube.n_steps - 1))
    rig = es.rig_at(scene, ex.p[0], ex.q[0], carry_from_start=True, turn=es.turn_tolerance(tube, 0))
    run = es.track(rig, ex.setpoints(), scene.held)
    error, goal, obj = es.outcome(run, scene, ex.p[-1], es.release_pose(ex))
    m = _in_tube(run, _tube_position(tube, ex), ex.cov)
    refused = not ex.report.collision_free
    return {"success": goal and obj and not refused, "physics_success": goal and obj, "goal": goal, "object": obj,
            "in_tube": float(np.mean(m <= 3.0)), "refused": refused, "grasp_mahalanobis": ex.report.grasp_mahalanobis,
            "goal_error_m": error, "tracking_rms_m": float(np.sqrt(np.mean(np.sum((run.p - run.commanded) ** 2, 1))))}


def run_partial(library, entry, scene: es.Scene, fraction: float) -> dict[str, Any]:
    """The operator does ``fraction`` of the test demonstration, pft finishes from the recognizer's n*."""
    from pft import Recognizer
    from pft.datasets.world3d import SAMPLE_PERIOD
    from pft.execute import Current, end_target, plan_execution, tube_for
    from pft.execute.grasp import grasp_target
    demo = scene.demo
    es.check_reachable(demo.P[-1, 0], demo.Q[-1, 0])
    rig = es.rig_at(scene, demo.P[0, 0], demo.Q[0, 0], carry_from_start=True)
    initial = es.sim_state(rig, scene.initial, 0.0)
    rec = Recognizer(library, initial)
    rig.physics.set_operator(es.demo_operator(demo, rig.physics.t))
    result, offset, released = rec.update(initial), None, None
    for k in range(1, max(int(fraction * demo.n_steps), 2)):
        held_before = rig.physics.grasped
        rig.run(SAMPLE_PERIOD)
        result = rec.update(es.sim_state(rig, scene.initial, k * SAMPLE_PERIOD))
        offset = es.grip_offset(rig, scene.held) if rig.physics.grasped else offset
        if held_before is not None and rig.physics.grasped is None:   # the operator let go: the object is placed
            released = rig.tool()
    rig.physics.set_operator(None)
    n_star = int(result.matched[scene.motion])
    p_now, q_now = rig.tool()
    tube = tube_for(entry, initial)
    current = Current(p_now, rig.physics.tool_velocity(), q_now)
    goal = end_target(entry, initial)
    ex = plan_execution(tube, rate_hz=es.RATE, start=n_star, current=current, goal=goal)
    if rig.physics.grasped is None:   # the grasp is still to come: on the object where it is now
        now = es.sim_state(rig, scene.initial, rig.physics.t)
        ex = plan_execution(tube, rate_hz=es.RATE, start=n_star, current=current, grasp_at=grasp_target(ex, now),
                            goal=goal)
    free = plan_execution(tube, rate_hz=es.RATE, goal=goal)
    own = float(np.max(np.linalg.norm(np.diff(free.p, axis=0), axis=1)))
    steps = np.linalg.norm(np.diff(np.vstack([p_now, ex.p]), axis=0), axis=1)
    run = es.track(rig, ex.setpoints(), scene.held, offset=offset)
    placed = released if released is not None and run.grasped is None and not es.closes_gripper(ex) else None
    error, goal, obj = es.outcome(run, scene, ex.p[-1], placed or es.release_pose(free))
    return {"success": goal and obj, "goal_error_m": error, "max_jump_ratio": float(steps.max() / own),
            "recognized": result.best == scene.motion, "n_star": n_star, "fraction": fraction}


def _push_at(scene: es.Scene, ex, i: int, u: np.ndarray, tube, settle=0.5, push=1.5, release=1.5):
    """Deflection (m) under :data:`PUSH` N along ``u`` holding sample ``i``, and Mahalanobis after release."""
    from pft.execute.obstacles import mahalanobis
    rig = es.rig_at(scene, ex.p[i], ex.q[i])
    sp = {**ex.setpoint(i), "velocity": [0.0, 0.0, 0.0], "gripper": None}
    command = lambda r: es._command(r, sp)   # noqa: E731
    rig.run(settle, command)
    rest = rig.tool()[0]
    rig.physics.push(PUSH * u)
    rig.run(push, command)
    deflection = float(np.linalg.norm(rig.tool()[0] - rest))
    rig.physics.push(None)
    rig.run(release, command)
    mean = _tube_position(tube, ex)[i]
    back = float(mahalanobis(rig.tool()[0][None], mean[None], ex.cov[i][None])[0])
    return deflection, back


def compliance_section(entry, task: str, tries: int = 10) -> dict[str, Any]:
    """:func:`run_compliance` in the first of ``tries`` new scenes whose held poses IK can reach."""
    from drivers.wam.ik import IKError
    reasons = []
    for k in range(tries):
        try:
            return {**run_compliance(entry, es.make_scene(task, TEST_SEED + 30_000 + k)), "scenes_unreachable": k}
        except IKError as exc:
            reasons.append(str(exc))
    return {"task": task, "tube_width_ratio": None, "deflection_ratio": None, "returned_to_tube": None,
            "blocked": f"no reachable scene in {tries}: {reasons[-1]}"}


def run_compliance(entry, scene: es.Scene) -> dict[str, Any]:
    """The same push where ``scene``'s tube is widest and narrowest along world y."""
    from pft.execute import plan_execution, tube_for
    tube = tube_for(entry, scene.initial)
    ex = plan_execution(tube, rate_hz=es.RATE)
    u = np.array([0.0, 1.0, 0.0])
    width = np.sqrt(np.einsum("i,tij,j->t", u, ex.cov, u))
    core = slice(len(ex) // 10, len(ex) - len(ex) // 10)   # away from the ends, where the join and goal pin it
    idx = np.arange(len(ex))[core]
    wide, narrow = int(idx[np.argmax(width[core])]), int(idx[np.argmin(width[core])])
    d_wide, back_wide = _push_at(scene, ex, wide, u, tube)
    d_narrow, back_narrow = _push_at(scene, ex, narrow, u, tube)
    return {"task": scene.motion, "tube_width_ratio": float(width[wide] / width[narrow]),
            "deflection_ratio": d_wide / d_narrow, "deflection_m": {"wide": d_wide, "narrow": d_narrow},
            "returned_to_tube": float(np.mean([back_wide <= 3.0, back_narrow <= 3.0])),
            "mahalanobis_after_release": {"wide": back_wide, "narrow": back_narrow}}


def run_athlete(n: int, seed: int) -> dict[str, Any]:
    """ATHLETE's "move box to platform" (benchmarks.athlete, if present), else why not."""
    try:
        from benchmarks import athlete
    except ImportError as exc:
        return {"n": 0, "success": None, "blocked": f"benchmarks.athlete is not on this branch ({exc})"}
    return athlete.run(n, seed)


def _first_command_s(c, robot: str, request, arrivals: list, repeats: int) -> float:
    """Median seconds from sending ``request`` to the first command message of its execution (``repeats`` runs)."""
    from services import client
    from services.harness import wait_until
    figures = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        reply = client.execute(c.session, robot, request)
        wait_until(lambda: any(e == reply.execution for _, e in arrivals), 10, "a command")
        figures.append(min(t for t, e in arrivals if e == reply.execution) - t0)
        client.cancel(c.session, robot)
        time.sleep(0.2)
    return float(np.median(figures))


def run_latency(library, label: str, scene: es.Scene, repeats: int) -> dict[str, Any]:
    """Execute query → first command message, through the executor service on loopback (median of ``repeats``):
    accepting ``label`` from now (the operator has done a third of ``scene``'s demonstration), and asking for it
    from the start."""
    import tempfile
    from services import client, keys, schema
    from services.harness import LocalCluster
    robot, arrivals = "wam1", []
    with tempfile.TemporaryDirectory() as tmp, LocalCluster(tmp, services=("library", "recognizer", "executor")) as c:
        for name in library.labels:
            entry = library[name]
            client.store_task(c.session, schema.TaskMessage(name, entry.to_bytes(), n_demos=entry.n_demos))
        c.wait_tasks(len(library.labels))
        sub = c.session.declare_subscriber(keys.command_key(robot), lambda s: arrivals.append(
            (time.perf_counter(), schema.decode(s.payload.to_bytes(), schema.CommandMessage).execution)))
        pub = c.publisher(robot)
        c.episode(robot, "start")
        for i in range(max(scene.demo.n_steps // 3, 2)):
            pub.put(schema.encode(schema.StateMessage.from_state(robot, i, scene.demo.state(i))))
        time.sleep(0.5)
        out = {"accept_to_first_command_s": _first_command_s(c, robot, schema.ExecuteRequest(label, "now"), arrivals,
                                                             repeats),
               "from_start_to_first_command_s": _first_command_s(c, robot, schema.ExecuteRequest(label, "start"),
                                                                 arrivals, repeats)}
        sub.undeclare()
        pub.undeclare()
    return {**out, "repeats": repeats}


def plan_seconds(repeats: int = 10) -> float:
    """Median seconds of ``plan_execution`` for a 10 s task at 500 Hz with a sphere on its path."""
    from benchmarks.execute_timing import ten_second_tube
    from pft.execute import Obstacle, plan_execution
    tube = ten_second_tube()
    free = plan_execution(tube, rate_hz=es.RATE)
    sphere = Obstacle.of(free.p[len(free) // 2], 0.01)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan_execution(tube, rate_hz=es.RATE, obstacles=[sphere])
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _guarded(fn: Callable[[], dict], failures: list, what: str) -> dict | None:
    """``fn()``, or None with the reason kept (an unreachable pose is a failure of that trial, not of the bench)."""
    from drivers.wam.ik import IKError
    try:
        return fn()
    except IKError as exc:
        failures.append(f"{what}: {exc}")
        return None


def _mean(rows: list, key: str, n: int | None = None) -> float | None:
    vals = [float(r[key]) for r in rows if r is not None and not (isinstance(r[key], float) and np.isnan(r[key]))]
    if n is not None:   # failures without figures count as failures
        return float(sum(vals) / n) if n else None
    return float(np.mean(vals)) if vals else None


def tasks_section(lib, tasks: tuple[str, ...], n: int, failures: list) -> dict[str, dict]:
    """Figures per task over ``n`` new environments the WAM reaches (:class:`SceneDraw`; a plan IK cannot reach
    in one of them counts as a failure)."""
    out = {}
    for task in tasks:
        rows, draw = [], SceneDraw(TEST_SEED)
        for i in range(n):
            scene = draw.scene(task)
            row = _guarded(lambda: run_task(lib[task], scene), failures, f"{task} seed {scene.seed}")
            rows.append(row if row is None else {**row, "seed": scene.seed})
            log(f"  {task} seed {scene.seed}: {row}")
        out[task] = {**task_summary(rows), **draw.counts()}
        failures.extend(f"out of reach, not run: {r}" for r in draw.rejected)
    return out


def task_summary(rows: list) -> dict[str, Any]:
    """One task's figures over its environments ``rows`` (None: a pose IK could not reach)."""
    n = len(rows)
    ok = [r for r in rows if r is not None]
    return {"n": n, "success": _mean(ok, "success", n), "physics_success": _mean(ok, "physics_success", n),
            "in_tube_fraction": _mean(ok, "in_tube"),
            "goal_error_m": _mean(ok, "goal_error_m"), "tracking_rms_m": _mean(ok, "tracking_rms_m"),
            "unreachable": n - len(ok), "goal": _mean(ok, "goal", n), "object": _mean(ok, "object", n),
            "refused": int(sum(r["refused"] for r in ok)),
            "not_successful": [{k: r.get(k) for k in ("seed", "goal_error_m", "object", "refused")}
                               for r in ok if not r["success"]]}


def _round_robin(tasks: tuple[str, ...], n: int, offset: int):
    """``n`` (task, scene seed) pairs going round ``tasks``; seeds from ``TEST_SEED + offset``."""
    return [(tasks[j % len(tasks)], TEST_SEED + offset + j) for j in range(n)]


def partial_section(lib, tasks: tuple[str, ...], n: int, seed: int, failures: list) -> dict[str, Any]:
    """``n`` takeovers going round ``tasks``, each in the next scene whose test demonstration the WAM reaches."""
    rng = np.random.default_rng(seed + 1)
    rows, draw = [], SceneDraw(TEST_SEED + 10_000, operator=True)
    for j in range(n):
        task = tasks[j % len(tasks)]
        scene, fraction = draw.scene(task), float(rng.uniform(0.3, 0.6))
        row = _guarded(lambda: run_partial(lib, lib[task], scene, fraction), failures,
                       f"from_partial {task} seed {scene.seed}")
        rows.append(row)
        log(f"  from_partial {task} seed {scene.seed}: {row}")
    failures.extend(f"out of reach, not run: from_partial {r}" for r in draw.rejected)
    return {**partial_summary(rows), **draw.counts()}


def partial_summary(rows: list) -> dict[str, Any]:
    """The takeover figures of ``rows`` (None: a trial IK could not start)."""
    n = len(rows)
    ok = [r for r in rows if r is not None]
    jumps = [r["max_jump_ratio"] for r in ok]
    return {"n": n, "success": _mean(ok, "success", n), "max_jump_ratio": float(max(jumps)) if jumps else None,
            "recognized": _mean(ok, "recognized", n), "unreachable": n - len(ok)}


def _protocol(args, tasks) -> str:
    from drivers.wam.kinematics import MOUNT7
    return (f"execution in MuJoCo through the WAM's CAN protocol (LockstepRig, 500 Hz), the WAM's base at "
            f"{MOUNT7.tolist()} m in the table frame: {len(tasks)} world3d tasks, "
            f"each learned from {N_TRAIN} demonstrations (seed {args.seed}), run in {args.n} new random environments "
            f"(seeds {TEST_SEED}+, no demonstration's; a scene kept only if IK reaches the poses its task fixes: "
            f"start, gripper changes, end), {args.n_trials or args.n} from_partial and obstacle trials; "
            f"success = a plan the executor would run (refused: a failure) whose simulated tool is within 2 cm of the "
            f"tube's end after {es.SETTLE:g} s with the carried object where it belongs (physics_success: the same, "
            f"refusals run anyway); in tube = Mahalanobis <= 3")


def _tables(doc: dict, protocol: str) -> list[Table]:
    t = Table(protocol, ["task", "n", "success (refused = failed)", "physics_success", "in_tube_fraction",
                         "goal_error_m", "tracking_rms_m", "unreachable", "refused", "scenes_drawn",
                         "scenes_out_of_reach"])
    for task, r in doc["tasks"].items():
        t.add(task, r["n"], r["success"], r.get("physics_success"), r["in_tube_fraction"], r["goal_error_m"],
              r["tracking_rms_m"], r["unreachable"], r["refused"], r.get("scenes_drawn"), r.get("scenes_out_of_reach"))
    fp = doc["from_partial"]
    partial = Table("from_partial: the operator (physics spring) plays a test demonstration to 30-60 %; pft finishes "
                    "the operator's task (the offer accepted for that label) from the recognizer's n* for that label; "
                    "recognized = the recognizer's own best label at the stop was that task (issue 17's figure)",
                    ["n", "success", "max_jump_ratio", "recognized", "unreachable", "scenes_drawn",
                     "scenes_out_of_reach"])
    partial.add(fp.get("n"), fp.get("success"), fp.get("max_jump_ratio"), fp.get("recognized"), fp.get("unreachable"),
                fp.get("scenes_drawn"), fp.get("scenes_out_of_reach"))
    obstacles = Table(f"obstacles: a {SPHERE_RADIUS * 100:g} cm sphere on the nominal path (25-75 %), 3 cm "
                      "clear of the hand where the path is fixed (start, goal, gripper changes), with room in the "
                      "tube's 3 sigma beside it (pft.execute.room.has_room: a continuous clear path on a lattice "
                      f"inside the bound), scenes drawn in seed order (seeds {TEST_SEED + 20_000}+) until every "
                      "trial has a sphere, the same scenes for every method; "
                      "collision_free: no geom of the simulated arm (links 1-7 and the hand) within the sphere; "
                      "tool_clear: the tool point outside it; pft plans with the bulk of the hand, wrist and forearm "
                      "(links 4-7) along the path, pft_tool with the tool point",
                      ["method", "n", "collision_free", "tool_clear", "success", "collision_free_and_success",
                       "mean_mahalanobis", "refused"])
    for method in OBSTACLE_METHODS:
        r = doc["obstacles"].get(method, {})
        obstacles.add(method, r.get("n"), r.get("collision_free"), r.get("tool_clear"), r.get("success"),
                      r.get("collision_free_and_success"), r.get("mean_mahalanobis"), r.get("refused"))
    other = Table("compliance (10 N push along +y, wide vs narrow sample of one tube), athlete, latency",
                  ["figure", "value"])
    for section in ("obstacles", "compliance", "athlete", "latency"):
        for key, value in doc[section].items():
            if not isinstance(value, dict) and key != "trials_run":   # the JSON keeps every trial's seed
                other.add(f"{section}.{key}", value)
    return [t, partial, obstacles, other]


def _skipped(part: str) -> dict[str, Any]:
    return {"n": 0, "skipped": f"not run (--parts without {part})"}


def run(args: argparse.Namespace) -> Report:
    """The bench: every part of :data:`PARTS` asked for by ``--parts``."""
    from pft.datasets.world3d import MOTIONS
    tasks = tuple(t.strip() for t in args.tasks.split(",") if t.strip()) if args.tasks else \
        (QUICK_TASKS if args.quick else MOTIONS)
    if set(tasks) - set(MOTIONS):
        raise SystemExit(f"--tasks: expected world3d motions, got {sorted(set(tasks) - set(MOTIONS))}")
    parts = tuple(p.strip() for p in args.parts.split(","))
    if set(parts) - set(PARTS):
        raise SystemExit(f"--parts: expected a comma-separated subset of {','.join(PARTS)}, got {args.parts!r}")
    args.n = args.n or (2 if args.quick else 50)
    trials = args.n_trials or args.n
    t0 = time.perf_counter()
    lib = learn(tasks, args.seed, args.quick)
    log(f"execution: learned {len(tasks)} tasks in {time.perf_counter() - t0:.0f} s")
    failures: list[str] = []
    doc: dict[str, Any] = {"tasks": tasks_section(lib, tasks, args.n, failures) if "tasks" in parts else {},
                           "from_partial": partial_section(lib, tasks, trials, args.seed, failures)
                           if "from_partial" in parts else _skipped("from_partial")}
    doc["obstacles"] = obstacles_section(lib, tasks, trials, args.seed, failures) if "obstacles" in parts else \
        {m: _skipped("obstacles") for m in OBSTACLE_METHODS}
    task = COMPLIANCE_TASK if COMPLIANCE_TASK in tasks else tasks[0]
    doc["compliance"] = compliance_section(lib[task], task) if "compliance" in parts else _skipped("compliance")
    doc["athlete"] = run_athlete(5 if args.quick else 20, args.seed) if "athlete" in parts else _skipped("athlete")
    doc["latency"] = ({**run_latency(lib, tasks[0], es.make_scene(tasks[0], TEST_SEED + 40_000), 3 if args.quick else 10),
                       "plan_s": plan_seconds(10)} if "latency" in parts else _skipped("latency"))
    doc["unreachable"] = failures
    doc["protocol"] = _protocol(args, tasks)
    doc["wall_s"] = time.perf_counter() - t0
    return Report("execution", doc, _tables(doc, doc["protocol"]),
                  notes=[f"Unreachable by IK ({len(failures)}): " + "; ".join(failures)] if failures else [])


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("execution", help="issue 13: tasks executed in MuJoCo through the WAM's CAN protocol")
    parser.add_argument("--n", type=int, default=None, help="new environments per task (default 50; 2 with --quick)")
    parser.add_argument("--n-trials", type=int, default=None,
                        help="from_partial and obstacle trials in all, going round the tasks (default: --n)")
    parser.add_argument("--tasks", default="", help="comma-separated world3d motions (default: all; a few with --quick)")
    parser.add_argument("--parts", default=",".join(PARTS), help="comma-separated subset of %(default)s")
    parser.add_argument("--seed", type=int, default=0, help="demonstrations' seed (default %(default)s)")
    parser.set_defaults(bench=run)
