"""`pft bench execution` on one task and one environment: the JSON has issue 13's shape, and success is judged
from the simulated arm (a setpoint stream the physics cannot follow fails, though the plan is the same)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from benchmarks import execution as bench
from benchmarks import execution_obstacles as eo
from benchmarks import execution_scene as es
from pft.execute import plan_execution

TASK = "reach"


@pytest.fixture(scope="module")
def library():
    return bench.learn((TASK,), seed=0, quick=True)


def test_quick_run_has_the_issue_13_shape(tmp_path, library, monkeypatch):
    monkeypatch.setattr(bench, "learn", lambda tasks, seed, quick: library)
    args = argparse.Namespace(quick=True, n=1, n_trials=None, tasks=TASK, parts="tasks,from_partial,compliance,athlete", seed=0)
    report = bench.run(args)
    doc = json.loads(json.dumps(report.data))
    row = doc["tasks"][TASK]
    assert set(row) >= {"n", "success", "in_tube_fraction", "goal_error_m", "tracking_rms_m"} and row["n"] == 1
    assert 0.0 <= row["success"] <= 1.0 and 0.0 <= row["in_tube_fraction"] <= 1.0
    assert row["goal_error_m"] < 0.05 and 0.0 < row["tracking_rms_m"] < 0.05
    assert set(doc["from_partial"]) >= {"n", "success", "max_jump_ratio"} and doc["from_partial"]["n"] == 1
    assert doc["from_partial"]["max_jump_ratio"] > 0.0
    assert set(doc["compliance"]) >= {"tube_width_ratio", "deflection_ratio", "returned_to_tube"}
    assert doc["compliance"]["deflection_ratio"] > 0.0
    assert set(doc["athlete"]) >= {"n", "success"}
    if doc["athlete"]["n"] == 0:
        assert doc["athlete"]["success"] is None and doc["athlete"]["blocked"]
    for method in eo.OBSTACLE_METHODS:
        assert doc["obstacles"][method]["n"] == 0 and "skipped" in doc["obstacles"][method]
    assert doc["latency"]["skipped"]
    assert TASK in report.tables[0].to_markdown()


def test_success_is_read_from_the_physics_not_the_plan(library):
    scene = es.make_scene(TASK, bench.TEST_SEED)
    ex = plan_execution(library[TASK].tube_for(scene.initial), rate_hz=es.RATE)
    run = es.track(es.rig_at(scene, ex.p[0], ex.q[0]), ex.setpoints(), scene.held)
    error, goal, _ = es.outcome(run, scene, ex.p[-1], es.release_pose(ex))
    assert goal and error < es.GOAL_TOLERANCE
    assert np.linalg.norm(run.end - ex.p[-1]) == pytest.approx(error)

    # the same plan with no stiffness: the commanded path is the tube's, but the arm does not follow it
    limp = [{**sp, "stiffness": [0.0] * 9, "rotational_stiffness": [0.0] * 3} for sp in ex.setpoints()]
    run = es.track(es.rig_at(scene, ex.p[0], ex.q[0]), limp, scene.held)
    np.testing.assert_allclose(run.commanded[-1], ex.p[-1])
    error, goal, _ = es.outcome(run, scene, ex.p[-1], es.release_pose(ex))
    assert not goal and error > es.GOAL_TOLERANCE


def test_scene_objects_are_bodies_where_the_state_tracks_them():
    scene = es.make_scene("ball_to_bin", bench.TEST_SEED)
    objects = es.objects_of(scene.initial)
    assert {"ball", "bin", "cup", "post_left"} <= set(objects)
    rig = es.rig_at(scene, scene.initial.P[0], scene.initial.Q[0])
    poses = rig.physics.object_poses()
    i = scene.initial.index("bin")
    np.testing.assert_allclose(poses["bin"][0], scene.initial.P[i], atol=1e-6)   # MJCF: 6 digits
    assert es.objects_of(scene.initial, "ball", np.array([0.5, 0.0, 0.3]))["ball"] == (0.5, 0.0, 0.3)


def test_the_arm_is_placed_clear_of_its_joint_limits_and_of_the_scene():
    from drivers.wam.control import LIMIT_ZONE
    from drivers.wam.kinematics import wam7
    # wind_cable near the base: the first IK posture puts a joint 0.076 rad from its limit, inside the limit zone
    scene = es.make_scene("wind_cable", 910010)
    p, q = scene.demo.P[0, 0], scene.demo.Q[0, 0]
    rig = es.rig_at(scene, p, q, carry_from_start=True)
    assert es.touching(rig.physics) == []
    j = rig.physics.data.qpos[:7]
    chain = wam7().chain
    assert np.min(np.minimum(j - chain.lower, chain.upper - j)) > LIMIT_ZONE
    np.testing.assert_allclose(rig.tool()[0], p, atol=1e-4)
    rig.run(0.1)   # no kick: free mode holds without tripping the velocity fault
    assert rig.controller.mode == "free" and not rig.controller.faults


def test_an_orientation_within_the_tubes_spread_is_reach_enough():
    from drivers.wam.ik import IKError
    ik = es.wam_ik(np.radians(7.0))
    assert ik.tol_r == pytest.approx(np.radians(7.0)) and ik.tol_p == es.POSITION_TOLERANCE
    assert es.wam_ik().tol_p < es.POSITION_TOLERANCE
    with pytest.raises(IKError):
        es.check_reachable(np.array([2.0, 0.0, 0.3]), np.array([0.0, 1.0, 0.0, 0.0]), np.radians(7.0))


def test_sphere_is_placed_clear_of_start_and_goal():
    p = np.linspace([0.0, 0.0, 0.0], [0.4, 0.0, 0.0], 401)
    c = eo._sphere_on_path(p, np.random.default_rng(0))
    need = eo.SPHERE_RADIUS + eo.SPHERE_CLEAR
    assert 0.1 - 1e-9 <= c[0] <= 0.3 + 1e-9 and np.linalg.norm(c - p[0]) >= need and np.linalg.norm(c - p[-1]) >= need
    assert eo._sphere_on_path(p[:41], np.random.default_rng(0)) is None   # a 4 cm path has no room
    assert eo._sphere_on_path(p, np.random.default_rng(0), lambda c: False) is None


class _Path:
    """An execution's positions ``p`` and orientations ``q`` (the hand pointing down), as the bench reads them."""

    def __init__(self, p: np.ndarray):
        self.p, self.q = p, np.tile([0.0, 1.0, 0.0, 0.0], (len(p), 1))

    def __len__(self) -> int:
        return len(self.p)


def test_a_sphere_the_hand_touches_at_start_goal_or_a_gripper_change_is_not_clear_of_the_fixed_poses():
    free = _Path(np.linspace([0.5, 0.0, 0.2], [0.8, 0.0, 0.2], 301))
    clear = eo.clear_of_the_fixed_poses(free, eo.wam_effector())
    assert clear(np.array([0.5, 0.0, 0.2 - 0.06]))        # below the fingertips: clear
    assert not clear(np.array([0.5, 0.0, 0.2 + 0.06]))    # in the palm, over the tool point
    assert not clear(np.array([0.8 + 0.07, 0.0, 0.2]))    # beside the goal, at the fingers
    assert clear(np.array([0.65, 0.0, 0.2]))              # mid-way: 15 cm from either end
    free.channels = {"gripper": (np.arange(301) >= 150).astype(int)}   # the hand closes mid-way
    assert eo.fixed_samples(free) == [0, 150, 300]
    assert not eo.clear_of_the_fixed_poses(free, eo.wam_effector())(np.array([0.65, 0.0, 0.2 + 0.06]))


def _arm(q: np.ndarray):
    from drivers.wam.physics import WamPhysics
    return WamPhysics(table=False, q0=q)


def test_arm_clearance_measures_the_links_the_wrist_and_the_hand():
    from drivers.wam.kinematics import READY7, TCP7
    from drivers.wam.model import FINGER_RADIUS, FINGER_SPREAD, PALM_LENGTH
    from pft.geometry import quat_to_matrix
    ph = _arm(READY7)
    geoms = eo._arm_geoms(ph)
    p, q = ph.tool_pose()
    R = quat_to_matrix(q)
    # the tool point is between the fingertips: clear of the fingers' rounded ends and of the palm
    between = min(np.hypot(FINGER_SPREAD, FINGER_RADIUS) - FINGER_RADIUS, TCP7 - PALM_LENGTH)
    assert eo.arm_clearance(ph, p, geoms) == pytest.approx(between, abs=1e-6)
    assert eo.arm_clearance(ph, p + R @ [FINGER_SPREAD, 0.0, 0.0], geoms) == pytest.approx(0.0, abs=1e-9)   # a tip
    palm_middle = p + R @ [0.0, 0.0, -(TCP7 - PALM_LENGTH / 2)]
    assert eo.arm_clearance(ph, palm_middle, geoms) == pytest.approx(-PALM_LENGTH / 2, abs=1e-6)
    assert eo.arm_clearance(ph, p + R @ [0.0, 0.0, -(TCP7 + 0.03)], geoms) < -0.03   # the last link's middle
    elbow = ph.data.xpos[ph.model.body("link4").id]
    assert eo.arm_clearance(ph, elbow, geoms) < 0.0
    assert eo.arm_clearance(ph, np.array([5.0, 5.0, 5.0]), geoms) > 4.0


def _inside_cylinder(rng, n: int, r: float, z0: float, z1: float) -> np.ndarray:
    a, rad = rng.uniform(0, 2 * np.pi, n), r * np.sqrt(rng.uniform(0, 1, n))
    return np.column_stack([rad * np.cos(a), rad * np.sin(a), rng.uniform(z0, z1, n)])


@pytest.mark.parametrize("wrist", [(0.0, 0.0, 0.0), (0.8, -0.6, 1.2)])
def test_the_effector_spheres_cover_the_wrist_and_the_hand_and_stop_at_the_tool_point_whatever_the_wrist(wrist):
    from drivers.wam.kinematics import READY7, TCP7
    from drivers.wam.model import HAND_RADIUS, PALM_LENGTH
    from pft.geometry import quat_to_matrix
    q = np.array(READY7, float)
    q[4:] += wrist
    ph = _arm(q)
    geoms = eo._arm_geoms(ph)
    offsets, radii = eo.wam_effector()
    p, qt = ph.tool_pose()
    R = quat_to_matrix(qt)
    centres = p + offsets @ R.T
    assert np.max(offsets[:, 2] + radii) <= 1e-9   # nothing past the fingertips' plane along the tool's z
    rng = np.random.default_rng(0)
    last_link = _inside_cylinder(rng, 300, 0.045, -TCP7 - 0.06, -TCP7)
    palm = _inside_cylinder(rng, 300, HAND_RADIUS, -TCP7, -(TCP7 - PALM_LENGTH))
    points = p + np.vstack([last_link, palm]) @ R.T
    assert np.all([eo.arm_clearance(ph, x, geoms) <= 1e-9 for x in points[::10]])   # the points are the arm's
    gap = np.linalg.norm(points[:, None, :] - centres[None], axis=2) - radii
    assert np.max(np.min(gap, axis=1)) <= (np.sqrt(2.0) - 1.0) * HAND_RADIUS / 3 + 2e-3   # the palm rim's corner
    wrist_centre = ph.data.xpos[ph.model.body("link6").id]
    assert np.min(np.linalg.norm(centres - wrist_centre, axis=1) - radii) <= -0.059   # the wrist's sphere is one


def test_a_refused_plan_counts_as_a_failure():
    base = {"goal": True, "object": True, "in_tube": 1.0, "goal_error_m": 0.001, "tracking_rms_m": 0.005}
    rows = [{**base, "success": True, "physics_success": True, "refused": False},
            {**base, "success": False, "physics_success": True, "refused": True}, None]
    summary = bench.task_summary(rows)
    assert summary["success"] == pytest.approx(1 / 3) and summary["physics_success"] == pytest.approx(2 / 3)
    assert summary["refused"] == 1 and summary["unreachable"] == 1


def test_the_forearm_is_placed_by_ik_along_the_path_beside_the_hands_rigid_spheres():
    from drivers.wam.kinematics import READY7
    from pft.geometry import quat_to_matrix
    p0, q0 = _arm(READY7).tool_pose()
    free = _Path(np.linspace(p0, p0 + [0.0, 0.15, -0.05], 401))
    free.q = np.tile(q0, (len(free), 1))
    free.tube_step = np.arange(len(free)) // 4                 # 101 tube steps
    hand, radii = eo.wam_effector()
    bulk = eo.arm_effector((hand, radii + 0.01), free, es.clear_of_limits(es.wam_ik(), p0, q0))
    assert bulk.offsets.shape[0] == 101 and bulk.offsets.shape[1] > len(hand)
    assert np.allclose(bulk.offsets[:, :len(hand)], hand) and np.allclose(bulk.radii[:len(hand)], radii + 0.01)
    for step in (0, 100):
        i = int(np.flatnonzero(free.tube_step == step)[0])
        ph = _arm(es.wam_ik().solve(free.p[i], free.q[i], es.clear_of_limits(es.wam_ik(), p0, q0)))
        geoms = eo._arm_geoms(ph)
        centres = free.p[i] + bulk.offsets[step, len(hand):] @ quat_to_matrix(free.q[i]).T
        gaps = np.array([eo.arm_clearance(ph, c, geoms) for c in centres])
        assert np.all(gaps <= -bulk.radii[len(hand):] + 2e-3)   # each sphere inside the forearm's capsule
    assert np.max(np.abs(bulk.offsets[100, len(hand):] - bulk.offsets[0, len(hand):])) > 0.01   # it moves
