"""The obstacle part of ``pft bench execution``: a sphere on the nominal path, pft and the DMP around it, the
simulated arm's clearance (see :mod:`benchmarks.execution`'s protocol).

The arm's bulk is its links 1-7 (the model's colliding links and the wrist) and the hand (palm and fingers,
from the tool plate to the grasp point, the tool point every method tracks). pft plans with the hand, the
wrist and the forearm (links 4-7) as spheres (:func:`arm_effector`).

The hand's spheres are grown by :data:`TRACKING_ALLOWANCE` for the impedance controller's lag, which
pft's plan does not model (its tool position, and its orientation turning the hand about the tool
point). The allowance is checked, not tuned, on scenes no part of the bench draws
(:data:`CALIBRATION_SEED`, :func:`calibrate`: ``python -m benchmarks.execution_obstacles N JSON``): the
simulated arm's clearance falls short of the planned clearance of the bulk as modelled by a loss, and a
plan at the planner's clearance stays clear of the sphere while the allowance plus that clearance
exceeds the loss. ``benchmarks/results/execution-obstacles-calibration.json`` holds the losses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from benchmarks import execution_scene as es

SPHERE_RADIUS = 0.02         # m
SPHERE_CLEAR = 0.03          # m between the sphere's surface and the tool point, and the hand, where the path is fixed
TRACKING_ALLOWANCE = 0.02    # m the planned path keeps beyond the sphere for the impedance controller's lag
OBSTACLE_METHODS = ("pft", "pft_tool", "dmp")
FOREARM = ("link4", "link5")   # the elbow and the forearm, which the wrist's joints move relative to the tool
ROOM_TRIES = 10                # places beside which the room is judged before a scene is given up
SPHERE_SCENES = 5              # scenes drawn for one obstacle trial before it is given up as skipped
FOREARM_POSES = 40             # tube steps (evenly spaced) the forearm is placed at; a step takes the nearest's


def _sphere_on_path(p: np.ndarray, rng: np.random.Generator, clear: Callable[[np.ndarray], bool] = lambda c: True):
    """A sphere centre on the path ``p (T, 3)`` between 25 and 75 % of it, clear of start and goal (its surface
    :data:`SPHERE_CLEAR` from the tool point there) and ``clear(centre)``; None if none."""
    need = SPHERE_RADIUS + SPHERE_CLEAR
    for _ in range(50):
        c = p[int(rng.uniform(0.25, 0.75) * (len(p) - 1))]
        if np.linalg.norm(c - p[0]) >= need and np.linalg.norm(c - p[-1]) >= need and clear(c):
            return c
    return None


def fixed_samples(free) -> list[int]:
    """The samples of the execution ``free`` where its pose is fixed: the start, the goal and every change of
    its gripper channel (a grasp or a release moved elsewhere misses its object)."""
    from pft.execute import GRIPPER
    grip = getattr(free, "channels", {}).get(GRIPPER)
    changes = [] if grip is None else (np.flatnonzero(np.diff(np.asarray(grip)) != 0) + 1).tolist()
    return sorted({0, len(free) - 1, *changes})


def clear_of_the_fixed_poses(free, effector: tuple[np.ndarray, np.ndarray]) -> Callable[[np.ndarray], bool]:
    """Whether a sphere at a centre (3,) m is :data:`SPHERE_CLEAR` from the effector's bulk ``effector``
    (:func:`wam_effector`) at every :func:`fixed_samples` pose of the execution ``free``: a sphere the hand
    touches there cannot be avoided by a run that starts, grasps, releases and ends where the tube does."""
    from pft.execute import Obstacle
    from pft.execute.obstacles import Effector, clearance
    ends = fixed_samples(free)
    bulk = Effector.of(*effector).at(free.q[ends])

    def clear(c: np.ndarray) -> bool:
        return bool(np.min(clearance(free.p[ends], (Obstacle.of(c, SPHERE_RADIUS),), bulk)) >= SPHERE_CLEAR)
    return clear


def room_beside(free, bulk, mean: np.ndarray | None = None) -> Callable[[np.ndarray], bool]:
    """Whether the tube leaves the effector room to pass a sphere at a centre (3,) m, judged on the scene and
    the tube alone, before any plan: :func:`pft.execute.room.has_room` along the nominal execution ``free``
    (every sample, its orientation and gripper pins) with the bulk ``bulk`` (an
    :class:`pft.execute.obstacles.Effector`), the tube's ``mean`` ``(T, 3)`` m (``free``'s path without one),
    the planner's bound and clearance: a continuous sequence of shifts inside the bound that keeps the bulk
    clear wherever the nominal path does not."""
    from pft.execute import GRIPPER, Obstacle
    from pft.execute.limits import DEFAULT_LIMITS
    from pft.execute.obstacles import pinned_samples
    from pft.execute.room import has_room
    at = bulk.at(free.q, free.tube_step)
    pinned = pinned_samples(free.t, free.channels.get(GRIPPER))
    centres = free.p if mean is None else np.asarray(mean)

    def room(c: np.ndarray) -> bool:
        return has_room(free.p, centres, free.cov, at, (Obstacle.of(c, SPHERE_RADIUS),), pinned,
                        DEFAULT_LIMITS.max_mahalanobis, DEFAULT_LIMITS.clearance)
    return room


def _geom_distance(kind: int, size: np.ndarray, local: np.ndarray) -> float:
    """Signed distance (m) from a point ``local (3,)`` in a geom's frame to the surface of a MuJoCo sphere (2),
    capsule (3) or cylinder (5) of ``size``."""
    if kind == 2:
        return float(np.linalg.norm(local) - size[0])
    if kind == 3:
        return float(np.linalg.norm(local - [0.0, 0.0, np.clip(local[2], -size[1], size[1])]) - size[0])
    radial, axial = float(np.hypot(local[0], local[1])) - size[0], abs(float(local[2])) - size[1]
    return float(np.hypot(max(radial, 0.0), max(axial, 0.0)) + min(max(radial, axial), 0.0))


def _arm_geoms(physics) -> tuple[np.ndarray, np.ndarray]:
    """The arm's bulk: geom ids ``(G,)`` of links 1-7 and the hand, and the MuJoCo shape ``(G,)`` of each.

    Links 1-4 are the model's colliding class, links 5-7 the wrist, and the hand its palm and fingers between
    the tool plate and the grasp point (the tool site)."""
    from drivers.wam.model import HAND_BODY, LINK_NAMES
    m = physics.model
    arm = {m.body(name).id for name in LINK_NAMES + (HAND_BODY,)}
    ids = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in arm and m.geom_type[g] in (2, 3, 5)])
    return ids, m.geom_type[ids].astype(int)


def geom_clearances(physics, centre: np.ndarray, geoms: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Distances ``(G,)`` m from ``centre (3,)`` to the surface of each of the arm's ``geoms``
    (:func:`_arm_geoms`) now."""
    m, d = physics.model, physics.data
    return np.array([_geom_distance(int(kind), m.geom_size[g],
                                    d.geom_xmat[g].reshape(3, 3).T @ (centre - d.geom_xpos[g]))
                     for g, kind in zip(*geoms)])


def arm_clearance(physics, centre: np.ndarray, geoms: tuple[np.ndarray, np.ndarray]) -> float:
    """The smallest distance (m) from ``centre (3,)`` to the surface of the arm's ``geoms`` now."""
    return float(np.min(geom_clearances(physics, centre, geoms)))


def _cylinder_spheres(top: np.ndarray, plate: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres ``(E, 3)``, radii ``(E,)`` m) inside a cylinder of radius ``r`` from ``top (3,)`` to its
    flat end ``plate (3,)``: spheres of radius r on the axis no nearer the plate than r, and a ring of
    radius-r/3 spheres along the plate's rim. None reaches past the plate (a pass over an obstacle is not
    charged for bulk that is not there); the rim's corner is left out by at most (√2 − 1) r/3."""
    length = float(np.linalg.norm(plate - top))
    axis = (plate - top) / length
    s = np.linspace(0.0, max(length - r, 0.0), max(int(np.ceil(max(length - r, 0.0) / (r / 3))), 0) + 1)
    rho = r / 3
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    a = np.linspace(0.0, 2 * np.pi, int(np.ceil(2 * np.pi * (r - rho) / rho)), endpoint=False)
    ring = plate - rho * axis + (r - rho) * (np.outer(np.cos(a), e1) + np.outer(np.sin(a), e2))
    return np.vstack([top + np.outer(s, axis), ring]), np.concatenate([np.full(len(s), r), np.full(len(a), rho)])


def _geom_spheres(m, d, g: int, o: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering geom ``g`` of the MuJoCo model ``m`` in state ``d``: centres ``(n, 3)`` m in the frame at
    ``o (3,)``, ``R (3, 3)`` (the tool's), radii ``(n,)`` m. A sphere is itself, a capsule spheres along its axis
    every third of its radius, a cylinder :func:`_cylinder_spheres` with its flat end the one nearer ``o``."""
    kind, r, pos = int(m.geom_type[g]), float(m.geom_size[g][0]), d.geom_xpos[g]
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    if kind == 5:
        half = m.geom_size[g][1] * axis
        ends = sorted((pos - half, pos + half), key=lambda e: -np.linalg.norm(e - o))
        c, rr = _cylinder_spheres(ends[0], ends[1], r)
    else:
        half = float(m.geom_size[g][1]) if kind == 3 else 0.0
        s = np.linspace(-half, half, max(int(np.ceil(2 * half / (r / 3))), 0) + 1)
        c, rr = pos + np.outer(s, axis), np.full(len(s), r)
    return (c - o) @ R, rr


def _tool_frame(m, d) -> tuple[np.ndarray, np.ndarray]:
    from drivers.wam.model import TOOL_SITE
    site = m.site(TOOL_SITE).id
    return d.site_xpos[site], d.site_xmat[site].reshape(3, 3)


def wam_effector() -> tuple[np.ndarray, np.ndarray]:
    """The WAM's effector bulk as spheres in the tool frame: centres ``(E, 3)`` m and radii ``(E,)`` m.

    The geoms of :func:`_arm_geoms` that joints 5-7 cannot move relative to the tool: the wrist's sphere, the
    last link's capsule, the fingers' capsules (spheres along their axes) and the palm's cylinder, whose flat
    end is the palm surface (:func:`_cylinder_spheres`)."""
    from drivers.wam.model import HAND_BODY, LINK_NAMES as links
    from drivers.wam.physics import WamPhysics
    ph = WamPhysics(table=False)
    m, d = ph.model, ph.data
    o, R = _tool_frame(m, d)
    fixed = {m.body(name).id for name in links[5:] + (HAND_BODY,)}
    spheres = [_geom_spheres(m, d, g, o, R) for g in _arm_geoms(ph)[0] if m.geom_bodyid[g] in fixed]
    return np.vstack([c for c, _ in spheres]), np.concatenate([r for _, r in spheres])


def arm_effector(effector: tuple[np.ndarray, np.ndarray], free, start: np.ndarray):
    """The bulk pft plans with along the nominal execution ``free``: the hand's rigid spheres ``effector``
    (:func:`wam_effector`, with the radii the caller gives them) and the forearm's (:data:`FOREARM`, their
    own radii), per tube step, at the IK configuration of the nominal pose at :data:`FOREARM_POSES` of the
    steps (continued from ``start (7,)`` rad, the posture the run starts in, e.g.
    :func:`execution_scene.start_joints`, then within 1 mm and 1°): an :class:`pft.execute.obstacles.Effector`.
    A pose IK cannot reach from the last posture keeps it."""
    import mujoco
    from drivers.wam.ik import IKError, WamIK
    from drivers.wam.model import JOINT_NAMES
    from drivers.wam.physics import WamPhysics
    from pft.execute.obstacles import Effector
    ph = WamPhysics(table=False)
    m, d = ph.model, ph.data
    adr = m.jnt_qposadr[[m.joint(n).id for n in JOINT_NAMES]]
    forearm = [g for g in _arm_geoms(ph)[0] if m.body(m.geom_bodyid[g]).name in FOREARM]
    joints = np.asarray(start, dtype=float)
    ik = WamIK(tol_p=1e-3, tol_r=np.radians(1.0), restarts=0)
    n_steps = int(free.tube_step[-1]) + 1
    placed = np.unique(np.rint(np.linspace(0, n_steps - 1, min(FOREARM_POSES, n_steps))).astype(np.int64))
    rows = []
    for i in np.minimum(np.searchsorted(free.tube_step, placed), len(free) - 1):
        try:
            joints = ik.solve(free.p[i], free.q[i], joints)
        except IKError:
            pass
        d.qpos[adr] = joints
        mujoco.mj_kinematics(m, d)
        o, R = _tool_frame(m, d)
        rows.append([_geom_spheres(m, d, g, o, R) for g in forearm])
    offsets, radii = effector
    nearest = np.argmin(np.abs(np.arange(n_steps)[:, None] - placed[None, :]), axis=1)
    moving = np.stack([np.vstack([c for c, _ in row]) for row in rows])[nearest]
    return Effector.of(np.concatenate([np.broadcast_to(offsets, (n_steps,) + offsets.shape), moving], axis=1),
                       np.concatenate([radii] + [r for _, r in rows[0]]))


def _obstacle_figures(run: es.Run, scene, nominal, tube, centre, hits: dict[str, float]) -> dict[str, Any]:
    """A run's figures against the plan without the sphere ``nominal``: its end and release pose are the goal,
    its tube's mean position at each sample what the Mahalanobis distance is taken to."""
    from pft.execute.nominal import Nominal
    from pft.execute.obstacles import mahalanobis
    T = min(len(run.p), len(nominal))
    error, goal, obj = es.outcome(run, scene, nominal.p[-1], es.release_pose(nominal))
    gap = np.linalg.norm(np.vstack([run.p, run.end]) - centre, axis=1)
    mean = Nominal.of(tube).position(nominal.tube_time[:T])[0]
    arm_gap = min(hits.values())
    return {"collision_free": bool(arm_gap > SPHERE_RADIUS), "tool_clear": bool(gap.min() > SPHERE_RADIUS),
            "success": goal and obj, "arm_clearance_m": arm_gap - SPHERE_RADIUS, "goal_error_m": error,
            "object": obj, "hit": sorted(body for body, g in hits.items() if g <= SPHERE_RADIUS),
            "mahalanobis": float(np.mean(mahalanobis(run.p[:T], mean, nominal.cov[:T])))}


def _tracked(scene: es.Scene, p0, q0, setpoints, centre, turn: float) -> tuple[es.Run, dict[str, float]]:
    """:func:`execution_scene.track` from ``p0, q0`` (within ``turn`` rad, as the tasks part places the arm), and
    each arm body's smallest clearance (m) to ``centre``."""
    rig = es.rig_at(scene, p0, q0, carry_from_start=True, turn=turn)
    geoms = _arm_geoms(rig.physics)
    gap = np.full(len(geoms[0]), np.inf)
    run = es.track(rig, setpoints, scene.held, watch=lambda ph: np.minimum(gap, geom_clearances(ph, centre, geoms),
                                                                           out=gap))
    m = rig.physics.model
    bodies = [m.body(m.geom_bodyid[g]).name for g in geoms[0]]
    return run, {b: float(min(g for bb, g in zip(bodies, gap) if bb == b)) for b in set(bodies)}


def _pft_obstacle(entry, scene: es.Scene, nominal, centre, bulk, turn: float) -> dict[str, Any]:
    """pft planned around the sphere at ``centre`` as the executor plans (the goal, a grasp bent onto its object:
    :func:`execution_scene.plan_for`) with the effector's ``bulk`` (an :class:`pft.execute.obstacles.Effector`),
    run if not refused (the arm placed within ``turn`` rad); judged against ``nominal``, the plan without it."""
    from pft.execute import Obstacle
    tube, ex = es.plan_for(entry, scene, obstacles=[Obstacle.of(centre, SPHERE_RADIUS)], effector=bulk)
    if not ex.report.collision_free:
        return {"collision_free": False, "tool_clear": False, "success": False, "arm_clearance_m": float("nan"),
                "goal_error_m": float("nan"), "object": False, "hit": [], "mahalanobis": float("nan"),
                "refused": True, "planned_clearance_m": ex.report.min_clearance}
    run, hits = _tracked(scene, ex.p[0], ex.q[0], ex.setpoints(), centre, turn)
    return {**_obstacle_figures(run, scene, nominal, tube, centre, hits), "refused": False,
            "planned_clearance_m": ex.report.min_clearance}


@dataclass(frozen=True, eq=False)
class Placed:
    """A sphere trial's scene: ``tube``, ``nominal`` (the plan pft runs there without the sphere,
    :func:`execution_scene.plan_for`, as the tasks part), the arm's placement tolerance ``turn`` rad, the bulk
    pft plans with (``bulk``, an :class:`pft.execute.obstacles.Effector`), the sphere's ``centre (3,)`` m and the
    joint angles ``start (7,)`` rad the arm starts in."""

    tube: Any
    nominal: Any
    turn: float
    bulk: Any
    centre: np.ndarray
    start: np.ndarray


NO_PLACE = "no place clear of the start, goal and gripper changes"
NO_ROOM = "no room in the tube beside any place"


def place_sphere(entry, scene: es.Scene, rng: np.random.Generator, effector) -> Placed | str:
    """The sphere on the nominal path of ``scene`` (module docstring; :data:`NO_PLACE` or :data:`NO_ROOM`: no
    place for one, and why), with the bulk pft
    plans with: the effector's ``effector`` (:func:`wam_effector`, turned with the planned orientation) grown
    by :data:`TRACKING_ALLOWANCE` and the forearm at IK configurations along the nominal path
    (:func:`arm_effector`; nearer the shoulder, planned with the planner's clearance alone)."""
    from pft.execute.nominal import Nominal
    tube, nominal = es.plan_for(entry, scene)
    turn = es.turn_tolerance(tube, 0)
    es.check_reachable(nominal.p[-1], nominal.q[-1], es.turn_tolerance(tube, tube.n_steps - 1))
    offsets, radii = effector
    fixed = clear_of_the_fixed_poses(nominal, effector)
    if _sphere_on_path(nominal.p, np.random.default_rng(scene.seed), fixed) is None:   # no place, before the IK's cost
        return NO_PLACE
    start = es.start_joints(scene, nominal.p[0], nominal.q[0], turn)
    bulk = arm_effector((offsets, radii + TRACKING_ALLOWANCE), nominal, start)
    room = room_beside(nominal, bulk, Nominal.of(tube).position(nominal.tube_time)[0])
    tried = []   # the room is judged at the first ROOM_TRIES places clear of the fixed poses, its cost bounded

    def roomy(c: np.ndarray) -> bool:
        tried.append(c)
        return len(tried) <= ROOM_TRIES and room(c)
    centre = _sphere_on_path(nominal.p, rng, lambda c: fixed(c) and roomy(c))
    if centre is None:
        return NO_ROOM if tried else NO_PLACE
    return Placed(tube, nominal, turn, bulk, centre, start)


def run_obstacle(entry, scene: es.Scene, rng: np.random.Generator, effector) -> dict[str, Any]:
    """pft and the DMP around one sphere on the nominal path of ``scene`` (:func:`place_sphere`; ``{"skipped":
    why}``: no place for one). ``pft`` plans with the bulk :func:`place_sphere` gives, ``pft_tool`` with the tool point alone
    grown by :data:`TRACKING_ALLOWANCE`; the DMP's coupling term is given the sphere's centre, the point obstacle
    it is documented for, and its goal the nominal path's end."""
    from pft.execute.obstacles import Effector
    placed = place_sphere(entry, scene, rng, effector)
    if isinstance(placed, str):
        return {"skipped": placed}
    nominal, centre, turn = placed.nominal, placed.centre, placed.turn
    out = {"pft": _pft_obstacle(entry, scene, nominal, centre, placed.bulk, turn),
           "pft_tool": _pft_obstacle(entry, scene, nominal, centre,
                                     Effector.of(np.zeros((1, 3)), [TRACKING_ALLOWANCE]), turn)}
    return {**out, "dmp": _dmp_obstacle(placed.tube, scene, nominal, centre, turn), "centre": centre.tolist()}


def clearance_loss(entry, scene: es.Scene, rng: np.random.Generator, effector) -> dict[str, Any] | None:
    """What :data:`TRACKING_ALLOWANCE` must cover, on one scene: pft planned around the sphere as
    :func:`run_obstacle` plans it and run in the physics even if refused; ``planned_m``, the smallest clearance
    of the arm's bulk as modelled (not grown) along the plan, ``simulated_m``, the simulated arm's (the settling
    included), and ``loss_m`` the first less the second (None: no place for a sphere)."""
    from pft.execute import Obstacle
    from pft.execute.obstacles import clearance
    placed = place_sphere(entry, scene, rng, effector)
    if isinstance(placed, str):
        return None
    sphere = Obstacle.of(placed.centre, SPHERE_RADIUS)
    _, ex = es.plan_for(entry, scene, obstacles=[sphere], effector=placed.bulk)
    bare = arm_effector(effector, placed.nominal, placed.start)
    planned = float(np.min(clearance(ex.p, (sphere,), bare.at(ex.q, ex.tube_step))))
    run, hits = _tracked(scene, ex.p[0], ex.q[0], ex.setpoints(), placed.centre, placed.turn)
    simulated = min(hits.values()) - SPHERE_RADIUS
    return {"task": scene.motion, "seed": scene.seed, "refused": not ex.report.collision_free,
            "planned_m": planned, "simulated_m": simulated, "loss_m": planned - simulated,
            "closest": min(hits, key=hits.get)}


def _dmp_obstacle(tube, scene: es.Scene, nominal, centre, turn: float) -> dict[str, Any]:
    """movement_primitives' DMP with its coupling term on the sphere at ``centre`` and its goal ``nominal``'s end,
    run with ``nominal``'s orientation, gripper and stiffness."""
    from pft.baselines.dmp import dmp_execution
    from pft.execute import Obstacle
    dmp = dmp_execution(tube, rate_hz=es.RATE, obstacles=[Obstacle.of(centre, SPHERE_RADIUS)], goal=nominal.p[-1])
    T = min(len(dmp.p), len(nominal))
    setpoints = [{**nominal.setpoint(i), "p": dmp.p[i].tolist(), "velocity": dmp.velocity[i].tolist()}
                 for i in range(T)]
    run, hits = _tracked(scene, dmp.p[0], nominal.q[0], setpoints, centre, turn)
    return {**_obstacle_figures(run, scene, nominal, tube, centre, hits), "refused": False}


def obstacles_section(lib, tasks: tuple[str, ...], n: int, seed: int, failures: list) -> dict[str, Any]:
    """``n`` sphere trials going round ``tasks``, pft and the DMP on each; a scene with no place for the sphere, or
    whose plan IK cannot reach, is counted (``scenes_skipped`` by reason) and the next one drawn for the same
    task, at most ``SPHERE_SCENES`` per trial (a motion that never leaves the hand's reach of its start,
    e.g. shake, has no place in any); a trial given up there is taken by the next task, so the part has ``n``
    spheres unless every task runs out."""
    from benchmarks.execution import TEST_SEED, _guarded, log
    from benchmarks.execution_reach import SceneDraw
    effector = wam_effector()
    rows, draw, skipped, unreachable, j, misses = [], SceneDraw(TEST_SEED + 20_000), {}, 0, 0, 0
    while len(rows) < n and misses < len(tasks):
        task, found = tasks[j % len(tasks)], False
        j += 1
        for _ in range(SPHERE_SCENES):
            scene, before = draw.scene(task), len(failures)
            rng = np.random.default_rng((seed + 2, scene.seed))   # a scene's sphere its own: one trial reruns alone
            row = _guarded(lambda: run_obstacle(lib[task], scene, rng, effector), failures,
                           f"obstacles {task} seed {scene.seed}")
            unreachable += len(failures) > before
            if row is not None and "skipped" in row:
                skipped[row["skipped"]] = skipped.get(row["skipped"], 0) + 1
            log(f"  obstacles {task} seed {scene.seed}: {row}")
            if row is not None and "skipped" not in row:
                rows.append({**row, "task": task, "seed": scene.seed})
                found = True
                break
        misses = 0 if found else misses + 1
    failures.extend(f"out of reach, not run: obstacles {r}" for r in draw.rejected)
    return {**obstacle_summary(rows), "trials": len(rows), "trials_given_up": j - len(rows),
            "scenes_skipped": sum(skipped.values()),
            **{f"scenes_skipped: {why}": count for why, count in sorted(skipped.items())},
            "unreachable": unreachable, **draw.counts(),
            "trials_run": [{"task": r["task"], "seed": r["seed"], "planned_clearance_m": r["pft"]["planned_clearance_m"]}
                           for r in rows],
            "not_successful": [{"task": r["task"], "seed": r["seed"], "centre": r.get("centre"),
                                "pft": {k: r["pft"][k] for k in ("collision_free", "success", "refused",
                                                                 "planned_clearance_m")}}
                               for r in rows if not (r["pft"]["collision_free"] and r["pft"]["success"])]}


def obstacle_summary(rows: list) -> dict[str, Any]:
    """pft's and the DMP's figures over the sphere scenes ``rows``."""
    from benchmarks.execution import _mean
    out = {}
    for method in OBSTACLE_METHODS:
        ok = [r[method] for r in rows]
        out[method] = {"n": len(ok), "collision_free": _mean(ok, "collision_free", len(ok)),
                       "success": _mean(ok, "success", len(ok)), "mean_mahalanobis": _mean(ok, "mahalanobis"),
                       "tool_clear": _mean(ok, "tool_clear", len(ok)),
                       "hits_by_body": {b: sum(b in r["hit"] for r in ok)
                                        for b in sorted({b for r in ok for b in r["hit"]})},
                       "collision_free_and_success": _mean([{"v": r["collision_free"] and r["success"]} for r in ok],
                                                           "v", len(ok)),
                       "refused": int(sum(r["refused"] for r in ok))}
    return out


CALIBRATION_SEED = 950_000   # the allowance's scenes: past every block ``pft bench execution`` draws from


def calibrate(n: int, seed: int = 0) -> list[dict[str, Any]]:
    """:func:`clearance_loss` on ``n`` sphere scenes drawn from :data:`CALIBRATION_SEED` as the bench's obstacle
    part draws its own (going round the tasks, up to ``SPHERE_SCENES`` scenes a trial), none a test scene."""
    from benchmarks import execution as bench
    from benchmarks.execution_reach import SceneDraw
    from drivers.wam.ik import IKError
    from pft.datasets.world3d import MOTIONS
    lib, effector = bench.learn(MOTIONS, seed, False), wam_effector()
    rng, draw, rows = np.random.default_rng(seed + 2), SceneDraw(CALIBRATION_SEED), []
    for j in range(n):
        for _ in range(SPHERE_SCENES):
            scene = draw.scene(MOTIONS[j % len(MOTIONS)])
            try:
                row = clearance_loss(lib[scene.motion], scene, rng, effector)
            except IKError as exc:   # as the bench: counted out, the next scene drawn
                print(f"unreachable: {scene.motion} seed {scene.seed}: {exc}", flush=True)
                continue
            if row is not None:
                print(row, flush=True)
                rows.append(row)
                break
    return rows


if __name__ == "__main__":   # python -m benchmarks.execution_obstacles N [JSON]: the allowance's calibration
    import json
    import sys
    found = calibrate(int(sys.argv[1]) if len(sys.argv) > 1 else 50)
    loss = [r["loss_m"] for r in found]
    summary = {"scenes": len(found), "allowance_m": TRACKING_ALLOWANCE, "max_loss_m": max(loss),
               "median_loss_m": float(np.median(loss)), "min_simulated_m": min(r["simulated_m"] for r in found),
               "refused": sum(r["refused"] for r in found), "rows": found}
    print({k: v for k, v in summary.items() if k != "rows"})
    if len(sys.argv) > 2:
        with open(sys.argv[2], "w") as out:
            json.dump(summary, out, indent=1)
