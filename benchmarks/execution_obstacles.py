"""The obstacle part of ``pft bench execution``: a sphere on the nominal path, pft and the DMP around it, the
simulated arm's clearance (see :mod:`benchmarks.execution`'s protocol)."""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks import execution_scene as es

SPHERE_RADIUS = 0.02         # m
SPHERE_CLEAR = 0.03          # m beyond the radius kept from start and goal
TRACKING_ALLOWANCE = 0.02    # m the planned path keeps beyond the sphere for the impedance controller's lag
OBSTACLE_METHODS = ("pft", "pft_tool", "dmp")


def _sphere_on_path(p: np.ndarray, rng: np.random.Generator):
    """A sphere centre on the path ``p (T, 3)`` between 25 and 75 % of it, clear of start and goal; None if none."""
    need = SPHERE_RADIUS + SPHERE_CLEAR
    for _ in range(50):
        c = p[int(rng.uniform(0.25, 0.75) * (len(p) - 1))]
        if np.linalg.norm(c - p[0]) >= need and np.linalg.norm(c - p[-1]) >= need:
            return c
    return None


def _geom_distance(kind: int, size: np.ndarray, local: np.ndarray) -> float:
    """Signed distance (m) from a point ``local (3,)`` in a geom's frame to the surface of a MuJoCo sphere (2),
    capsule (3) or cylinder (5) of ``size``."""
    if kind == 2:
        return float(np.linalg.norm(local) - size[0])
    if kind == 3:
        return float(np.linalg.norm(local - [0.0, 0.0, np.clip(local[2], -size[1], size[1])]) - size[0])
    radial, axial = float(np.hypot(local[0], local[1])) - size[0], abs(float(local[2])) - size[1]
    return float(np.hypot(max(radial, 0.0), max(axial, 0.0)) + min(max(radial, axial), 0.0))


def _arm_geoms(physics) -> np.ndarray:
    """The geoms of the simulated arm's links and hand (every one, colliding with the table or not)."""
    from drivers.wam.model import HAND_BODY, LINK_NAMES
    m = physics.model
    arm = {m.body(name).id for name in (*LINK_NAMES, HAND_BODY)}
    return np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in arm and m.geom_type[g] in (2, 3, 5)])


def geom_clearances(physics, centre: np.ndarray, geoms: np.ndarray) -> np.ndarray:
    """Distances ``(G,)`` m from ``centre (3,)`` to the surface of each of the arm's ``geoms`` now."""
    m, d = physics.model, physics.data
    return np.array([_geom_distance(int(m.geom_type[g]), m.geom_size[g],
                                    d.geom_xmat[g].reshape(3, 3).T @ (centre - d.geom_xpos[g])) for g in geoms])


def arm_clearance(physics, centre: np.ndarray, geoms: np.ndarray) -> float:
    """The smallest distance (m) from ``centre (3,)`` to the surface of the arm's ``geoms`` now."""
    return float(np.min(geom_clearances(physics, centre, geoms)))


def wam_effector() -> tuple[np.ndarray, np.ndarray]:
    """The WAM's effector bulk as spheres in the tool frame: centres ``(E, 3)`` m and radii ``(E,)`` m.

    From the MuJoCo model's geoms that joints 5-7 cannot move relative to the tool (the wrist's sphere, the
    last link's capsule, the hand's cylinder); a capsule or cylinder becomes spheres of its radius a third of
    it apart along its axis (ends included, so a cylinder's rim is covered)."""
    from drivers.wam.model import HAND_BODY as hand, LINK_NAMES as links, TOOL_SITE
    from drivers.wam.physics import WamPhysics
    ph = WamPhysics(table=False)
    m, d = ph.model, ph.data
    R, o = d.site_xmat[m.site(TOOL_SITE).id].reshape(3, 3), d.site_xpos[m.site(TOOL_SITE).id]
    fixed = {m.body(name).id for name in (links[5], links[6], hand)}
    centres, radii = [], []
    for g in (g for g in range(m.ngeom) if m.geom_bodyid[g] in fixed):
        r, half = float(m.geom_size[g][0]), float(m.geom_size[g][1]) if m.geom_type[g] in (3, 5) else 0.0
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
        for s in np.linspace(-half, half, max(int(np.ceil(2 * half / (r / 3))), 0) + 1):
            centres.append(R.T @ (d.geom_xpos[g] + s * axis - o))
            radii.append(r)
    return np.array(centres), np.array(radii)


def _obstacle_figures(run: es.Run, scene, ex_free, tube, centre, hits: dict[str, float]) -> dict[str, Any]:
    from pft.execute.obstacles import mahalanobis
    T = min(len(run.p), len(ex_free))
    error, goal, obj = es.outcome(run, scene, ex_free.p[-1], es.release_pose(ex_free))
    gap = np.linalg.norm(np.vstack([run.p, run.end]) - centre, axis=1)
    mean = ex_free.p[:T]   # from step 0, with no join and no obstacle: the tube's mean
    arm_gap = min(hits.values())
    return {"collision_free": bool(arm_gap > SPHERE_RADIUS), "tool_clear": bool(gap.min() > SPHERE_RADIUS),
            "success": goal and obj, "arm_clearance_m": arm_gap - SPHERE_RADIUS,
            "hit": sorted(body for body, g in hits.items() if g <= SPHERE_RADIUS),
            "mahalanobis": float(np.mean(mahalanobis(run.p[:T], mean, ex_free.cov[:T])))}


def _tracked(scene: es.Scene, p0, q0, setpoints, centre) -> tuple[es.Run, dict[str, float]]:
    """:func:`execution_scene.track` from ``p0, q0``, and each arm body's smallest clearance (m) to ``centre``."""
    rig = es.rig_at(scene, p0, q0, carry_from_start=True)
    geoms = _arm_geoms(rig.physics)
    gap = np.full(len(geoms), np.inf)
    run = es.track(rig, setpoints, scene.held, watch=lambda ph: np.minimum(gap, geom_clearances(ph, centre, geoms),
                                                                           out=gap))
    m = rig.physics.model
    bodies = [m.body(m.geom_bodyid[g]).name for g in geoms]
    return run, {b: float(min(g for bb, g in zip(bodies, gap) if bb == b)) for b in set(bodies)}


def _pft_obstacle(tube, scene: es.Scene, free, centre, seen) -> dict[str, Any]:
    """pft planned around the obstacles ``seen`` (the sphere as its planner is told of it), run if not refused."""
    from pft.execute import plan_execution
    ex = plan_execution(tube, rate_hz=es.RATE, obstacles=seen)
    if not ex.report.collision_free:
        return {"collision_free": False, "tool_clear": False, "success": False, "arm_clearance_m": float("nan"),
                "hit": [], "mahalanobis": float("nan"), "refused": True, "planned_clearance_m": ex.report.min_clearance}
    run, hits = _tracked(scene, ex.p[0], ex.q[0], ex.setpoints(), centre)
    return {**_obstacle_figures(run, scene, free, tube, centre, hits), "refused": False}


def run_obstacle(entry, scene: es.Scene, rng: np.random.Generator, effector) -> dict[str, Any] | None:
    """pft and the DMP around one sphere on the nominal path of ``scene`` (None: no place for one).

    ``pft`` plans around the sphere swept by the effector's bulk ``effector`` (:func:`wam_effector`) at the
    tube's orientation where the path passes it, ``pft_tool`` around the sphere alone (the tool point), both
    grown by :data:`TRACKING_ALLOWANCE`; the DMP's coupling term is given the sphere's centre, the point
    obstacle it is documented for."""
    from pft.baselines.dmp import dmp_execution
    from pft.execute import Obstacle, plan_execution
    from pft.execute.obstacles import swept
    tube = entry.tube_for(scene.initial)
    free = plan_execution(tube, rate_hz=es.RATE)
    es.check_reachable(free.p[-1], free.q[-1])
    centre = _sphere_on_path(free.p, rng)
    if centre is None:
        return None
    sphere, q_near = Obstacle.of(centre, SPHERE_RADIUS), free.q[int(np.argmin(np.linalg.norm(free.p - centre, axis=1)))]
    offsets, radii = effector
    bulk = swept([sphere], offsets, radii + TRACKING_ALLOWANCE, q_near)
    point = swept([sphere], np.zeros((1, 3)), [TRACKING_ALLOWANCE], q_near)
    out = {"pft": _pft_obstacle(tube, scene, free, centre, bulk),
           "pft_tool": _pft_obstacle(tube, scene, free, centre, point)}
    dmp = dmp_execution(tube, rate_hz=es.RATE, obstacles=[sphere])
    T = min(len(dmp.p), len(free))
    setpoints = [{**free.setpoint(i), "p": dmp.p[i].tolist(), "velocity": dmp.velocity[i].tolist()} for i in range(T)]
    run, hits = _tracked(scene, dmp.p[0], free.q[0], setpoints, centre)
    out["dmp"] = {**_obstacle_figures(run, scene, free, tube, centre, hits), "refused": False}
    return out
