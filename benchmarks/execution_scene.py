"""One execution in MuJoCo through the WAM's CAN protocol, for ``pft bench execution``.

A :class:`Scene` is a world3d environment no demonstration used, with a test demonstration in it (its
initial state is what pft generalizes the tube to; the operator of ``from_partial`` plays it). The
scene's objects become MuJoCo bodies (:func:`objects_of`); the arm is placed by IK at the pose the run
starts from (:func:`rig_at`), then :func:`track` streams setpoints, one per 500 Hz cycle, through
:class:`~drivers.wam.lockstep.LockstepRig` (adapter → CAN frames → simulator → physics) and records the
simulated tool. :func:`outcome` judges the run from the physics: the simulated tool at the end against
the tube's end, and the carried object where it belongs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from pft.datasets import world3d
from pft.geometry import quat_to_matrix
from pft.trajectory import State, Trajectory

RATE = 500.0            # Hz, the WAM's control rate: setpoints per second
SETTLE = 0.5            # s the last setpoint is held before the end pose is read
GOAL_TOLERANCE = 0.02   # m, issue 13's "within 2 cm of its learned end"
LIMIT_CLEARANCE = 0.15  # rad kept from a joint limit when placing the arm: past drivers.wam.control.LIMIT_ZONE
POSITION_TOLERANCE = 1e-3   # m an IK pose may miss by when its orientation need only be within the tube


@dataclass(frozen=True)
class Scene:
    """``motion`` in a new random environment ``env`` (seeded ``seed``); ``demo`` a test demonstration there,
    ``held`` the object the motion carries (None if none)."""

    motion: str
    seed: int
    env: world3d.Environment
    demo: Trajectory
    held: str | None

    @property
    def initial(self) -> State:
        return self.demo.initial_state()


def make_scene(motion: str, seed: int) -> Scene:
    """A scene for ``motion`` from ``seed`` (the environment and the test demonstration share it)."""
    env = world3d.random_environment(seed)
    demo = world3d.demonstrate(motion, env, rng=seed)
    return Scene(motion, seed, env, demo, world3d.motion_plan(motion, env, rng=seed).held)


def objects_of(state: State, held: str | None = None, at: np.ndarray | None = None) -> dict[str, tuple[float, ...]]:
    """MuJoCo objects name → (x, y, z) m from ``state``'s tracked centres; ``held`` is put at ``at`` (3,) instead."""
    from drivers.wam.model import OBJECT_GEOMS
    out = {}
    for i, name in enumerate(state.names[1:], start=1):
        if name in OBJECT_GEOMS:
            p = at if (name == held and at is not None) else state.P[i]
            out[name] = tuple(float(x) for x in p)
    return out


def wam_ik(turn_tolerance: float | None = None, rest: np.ndarray | None = None):
    """The WAM's IK (:class:`~drivers.wam.ik.WamIK`, null space toward ``rest``); with ``turn_tolerance`` (rad,
    e.g. :func:`turn_tolerance`) an orientation within that angle of the target's is enough, the position
    within :data:`POSITION_TOLERANCE`: the arm tracks the orientation compliantly, as the tube allows."""
    from drivers.wam.ik import WamIK
    if turn_tolerance is None:
        return WamIK(rest)
    return WamIK(rest, tol_p=POSITION_TOLERANCE, tol_r=max(float(turn_tolerance), 1e-3))


def turn_tolerance(tube, step: int) -> float:
    """Three standard deviations (rad) of ``tube``'s orientation at ``step``, about its narrowest axis."""
    from pft.execute.compliance import angular_spread
    from pft.execute.nominal import Nominal
    cov = Nominal.of(tube).orientation_covariance()
    if cov is None:
        return 0.0
    return 3.0 * float(angular_spread(tube.orientations[step:step + 1], cov[step:step + 1]).min())


def rig_at(scene: Scene, p: np.ndarray, q: np.ndarray, *, carry_from_start: bool = False,
           turn: float | None = None):
    """A lockstep WAM with ``scene``'s objects, its tool placed by IK at ``p`` (3,) m, ``q`` (4,).

    ``carry_from_start``: if the test demonstration starts holding its object, the object starts in the
    hand, where the demonstration holds it relative to the tool (the first closed-gripper setpoint welds
    it); an object grasped later stays where the scene has it. ``turn``: :func:`wam_ik`'s ``turn_tolerance``."""
    from drivers.wam.lockstep import LockstepRig
    initial = scene.initial
    at = None
    if carry_from_start and scene.held is not None and scene.demo.D["gripper"][0] == 1:
        at = np.asarray(p) + initial.P[initial.index(scene.held)] - initial.P[0]
    objects = objects_of(initial, scene.held, at)
    first = None
    for q0 in postures(np.asarray(p, float), np.asarray(q, float), turn):
        rig = LockstepRig(table=True, hand=True, objects=objects, q0=q0)
        if not touching(rig.physics):   # a start inside an object kicks the arm
            return rig
        first = first or rig
    return first


def start_joints(scene: Scene, p: np.ndarray, q: np.ndarray, turn: float | None = None) -> np.ndarray:
    """The joint angles (7,) rad the arm of :func:`rig_at` (carrying from the start) starts in at ``p``, ``q``."""
    return rig_at(scene, p, q, carry_from_start=True, turn=turn).physics.q()


def postures(p: np.ndarray, q: np.ndarray, turn: float | None = None) -> list[np.ndarray]:
    """Joint angles (7,) rad placing the tool at ``p (3,)`` m, ``q (4,)``, one per rest posture of :func:`_rests`
    IK reaches it from, nearest the WAM's ready posture first: where an engineer leaves the arm, not a branch
    with the shoulder turned half round against its limits (IK from one rest can land there). Raises the IK's
    IKError if no rest reaches the pose."""
    from drivers.wam.ik import IKError
    from drivers.wam.kinematics import READY7
    found, error = [], None
    for rest in _rests():
        try:
            found.append(clear_of_limits(wam_ik(turn, rest), p, q))
        except IKError as exc:
            error = exc
    if not found:
        raise error
    return sorted(found, key=lambda j: float(np.linalg.norm(j - READY7)))


def _rests(n: int = 6) -> list[np.ndarray | None]:
    """Rest postures the IK's null space pulls toward, tried in turn: the default, then the elbow swung about
    the shoulder–wrist line (joint 3) and the shoulder turned (joint 1) either way."""
    from drivers.wam.kinematics import READY7
    out: list[np.ndarray | None] = [None]
    for k in range(1, n + 1):
        r = READY7.copy()
        r[2] += 0.5 * k * (-1) ** k
        r[0] += 0.2 * k * (-1) ** (k // 2)
        out.append(r)
    return out


def touching(physics) -> list[str]:
    """The bodies the arm's links 1-7 touch at the physics' current state, by name."""
    import mujoco
    from drivers.wam.model import LINK_NAMES
    m, d = physics.model, physics.data
    mujoco.mj_forward(m, d)
    links = {m.body(n).id for n in LINK_NAMES}
    out = []
    for c in d.contact[:d.ncon]:
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if (b1 in links) != (b2 in links):
            out.append(m.body(b2 if b1 in links else b1).name)
    return out


def clear_of_limits(ik, p: np.ndarray, q: np.ndarray, iterations: int = 200) -> np.ndarray:
    """Joint angles (7,) rad placing the tool at ``p (3,)`` m, ``q (4,)``, moved along the seventh degree of
    freedom out of the controller's joint-limit zone where the pose allows (``LIMIT_CLEARANCE`` from every
    limit): an arm placed inside it is pushed back at once, and a light wrist joint kicked that hard trips
    the velocity fault. ``ik``: a :class:`~drivers.wam.ik.WamIK`; raises its IKError if the pose is out of reach."""
    from drivers.wam.ik import rotation_error
    j = ik.solve(p, q)
    lo, hi = ik.chain.lower + LIMIT_CLEARANCE, ik.chain.upper - LIMIT_CLEARANCE
    out = j
    for _ in range(iterations):
        x, xq, J = ik.pose_jacobian(out)
        e = np.concatenate([p - x, rotation_error(q, xq)])
        push = np.maximum(lo - out, 0.0) + np.minimum(hi - out, 0.0)
        if not push.any() and np.linalg.norm(e[:3]) < ik.tol_p and np.linalg.norm(e[3:]) < ik.tol_r:
            return out
        Jp = np.linalg.pinv(J)
        out = np.clip(out + Jp @ e + (np.eye(7) - Jp @ J) @ (0.5 * push), ik.chain.lower, ik.chain.upper)
    x, xq, _ = ik.pose_jacobian(out)
    on_pose = np.linalg.norm(p - x) < ik.tol_p and np.linalg.norm(rotation_error(q, xq)) < ik.tol_r
    margin = lambda a: float(np.min(np.minimum(a - ik.chain.lower, ik.chain.upper - a)))   # noqa: E731
    return out if on_pose and margin(out) > margin(j) else j


def plan_for(entry, scene: Scene, **options):
    """``(tube, execution)`` that ``pft bench execution`` runs in ``scene`` from step 0: the executor's tube
    (:func:`pft.execute.tube_for`), drawn onto its learned end, a grasp bent onto the scene's object.
    ``options``: more of ``plan_execution``'s (e.g. ``obstacles`` and ``effector``), given to both plans."""
    from pft.execute import end_target, plan_execution, tube_for
    from pft.execute.grasp import grasp_target
    tube = tube_for(entry, scene.initial)
    goal = end_target(entry, scene.initial)
    ex = plan_execution(tube, rate_hz=RATE, goal=goal, **options)
    return tube, plan_execution(tube, rate_hz=RATE, grasp_at=grasp_target(ex, scene.initial), goal=goal, **options)


def check_reachable(p: np.ndarray, q: np.ndarray, turn: float | None = None) -> None:
    """Raise :class:`~drivers.wam.ik.IKError` if IK cannot place the tool at ``p`` (3,) m, ``q`` (4,) (a run's end);
    ``turn``: :func:`wam_ik`'s ``turn_tolerance``."""
    wam_ik(turn).solve(np.asarray(p, float), np.asarray(q, float))


@dataclass
class Run:
    """What the physics did: ``p (T, 3)`` m and ``q (T, 4)`` the simulated tool after each setpoint's cycle,
    ``commanded (T, 3)`` the setpoints' positions, ``end`` the tool after :data:`SETTLE`, ``grasped`` the
    object welded to the hand at the end, ``grip_offset`` the held object's centre in the tool frame when
    it was grasped (m; None if never), ``released_at`` its final centre (3,) m."""

    p: np.ndarray
    q: np.ndarray
    commanded: np.ndarray
    end: np.ndarray
    grasped: str | None
    grip_offset: np.ndarray | None = None
    objects: dict[str, np.ndarray] = field(default_factory=dict)


def _command(rig, sp: dict):
    from services.schema.command import CommandMessage
    rig.seq += 1
    return CommandMessage(robot=rig.robot, execution=1, seq=rig.seq, mode="track",
                          **{**sp, "t": rig.clock.now})


def grip_offset(rig, held: str | None) -> np.ndarray | None:
    """The centre of ``held`` in the tool frame (3,) m if the hand holds it now, else None."""
    ph = rig.physics
    if held is None or ph.grasped != held:
        return None
    p, q = ph.tool_pose()
    return quat_to_matrix(q).T @ (ph.object_poses()[held][0] - p)


def track(rig, setpoints: Iterable[dict], held: str | None = None, settle: float = SETTLE,
          offset: np.ndarray | None = None, watch: Callable[[object], None] | None = None) -> Run:
    """Stream ``setpoints`` (:meth:`pft.execute.Execution.setpoint` dicts), one per cycle, then hold the last
    for ``settle`` s; records the simulated tool (see :class:`Run`). ``offset``: a grasp seen before (the
    operator's), kept if the hand lets go before grasping again. ``watch``: called with the physics after
    every cycle, the settling included (e.g. to measure the arm's clearance)."""
    from drivers.wam.lockstep import PERIOD
    ph = rig.physics
    P, Q, C, last = [], [], [], None
    for sp in setpoints:
        last = sp
        rig.run(PERIOD, lambda r, sp=sp: _command(r, sp))
        p, q = ph.tool_pose()
        P.append(p)
        Q.append(q)
        C.append(sp["p"])
        if watch is not None:
            watch(ph)
        if held is not None and ph.grasped == held:
            offset = grip_offset(rig, held)
    if last is not None:
        for _ in range(int(round(settle / PERIOD))):
            rig.run(PERIOD, lambda r: _command(r, last))
            if watch is not None:
                watch(ph)
    objects = {name: pose[0] for name, pose in ph.object_poses().items()}
    return Run(np.array(P), np.array(Q), np.array(C, float), ph.tool_pose()[0], ph.grasped, offset, objects)


def release_pose(ex) -> tuple[np.ndarray, np.ndarray]:
    """The tube's tool pose ``p (3,)``, ``q (4,)`` where the hand opens last (execution ``ex`` from step 0),
    or at its end if it never holds."""
    grip = ex.channels.get("gripper")
    closed = np.flatnonzero(grip == 1) if grip is not None else np.array([], int)
    i = int(closed[-1]) if len(closed) else len(ex) - 1
    return ex.p[i], ex.q[i]


def closes_gripper(ex) -> bool:
    """Whether the execution ``ex`` has the gripper closed anywhere (a grasp or a hold still to do)."""
    grip = ex.channels.get("gripper")
    return grip is not None and bool(np.any(np.asarray(grip) == 1))


def outcome(run: Run, scene: Scene, end_p: np.ndarray, release: tuple[np.ndarray, np.ndarray]
            ) -> tuple[float, bool, bool]:
    """``(goal_error_m, goal_met, object_ok)`` of ``run`` against the tube's end ``end_p (3,)`` m.

    The carried object (one the test demonstration grips at some point): if the demonstration still holds it
    at its end, it must be welded to the hand at the end; if it lets go, it must have been grasped, let go,
    and rest within :data:`GOAL_TOLERANCE` horizontally of where the grasp puts it with the tool at the
    tube's ``release`` pose (:func:`release_pose`; a released object drops straight down)."""
    error = float(np.linalg.norm(run.end - end_p))
    goal = error <= GOAL_TOLERANCE
    if scene.held is None or not np.any(scene.demo.D["gripper"] == 1):   # e.g. reach: near the cup, never holding it
        return error, goal, True
    if scene.demo.D["gripper"][-1] == 1:
        return error, goal, run.grasped == scene.held
    if run.grip_offset is None or run.grasped is not None:
        return error, goal, False
    expected = np.asarray(release[0]) + quat_to_matrix(np.asarray(release[1])) @ run.grip_offset
    return error, goal, float(np.linalg.norm((run.objects[scene.held] - expected)[:2])) <= GOAL_TOLERANCE


def sim_state(rig, like: State, t: float) -> State:
    """The state the recognizer sees now: ``like`` with the simulated tool, hand and free objects."""
    ph = rig.physics
    P, Q = like.P.copy(), like.Q.copy()
    P[0], Q[0] = ph.tool_pose()
    for name, (p, q) in ph.object_poses().items():
        if name in like.names:
            i = like.index(name)
            P[i], Q[i] = p, q
    D = {**like.D, "gripper": int(ph.hand > 0.5)}
    return State(t, P, Q, like.names, like.C, D, like.sizes)


def demo_operator(demo: Trajectory, t_begin: float):
    """An operator target (``drivers.wam.physics``) playing ``demo``'s effector from simulated time ``t_begin``."""
    t = demo.t - demo.t[0]
    P, Q, grip = demo.P[:, 0], demo.Q[:, 0], demo.D["gripper"]

    def target(now: float):
        s = now - t_begin
        i = int(np.clip(np.searchsorted(t, s), 0, len(t) - 1))
        p = np.array([np.interp(s, t, P[:, k]) for k in range(3)])
        return p, Q[i], float(grip[i])
    return target
