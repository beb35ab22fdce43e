"""The execution bench's test scenes: kept only where the WAM reaches the poses the task fixes, drawn seed by
seed in each part's own block; the sphere placed only where the tube leaves the hand room beside it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from execute_scene import tube

from benchmarks import execution as bench
from benchmarks import execution_scene as es
from benchmarks.execution_obstacles import SPHERE_RADIUS, room_beside
from benchmarks.execution_reach import MOUNT_SCENES, MOUNT_SEED, SEED_BLOCK, SceneDraw, nominal, out_of_reach, task_poses
from pft.execute import plan_execution
from pft.execute.obstacles import Effector, pinned_samples


def test_the_task_poses_are_the_start_every_gripper_change_and_the_end():
    traj = nominal(es.make_scene("ball_to_bin", bench.TEST_SEED))
    P, Q = task_poses(traj)
    grip = traj.D["gripper"]
    changes = np.flatnonzero(np.diff(grip) != 0) + 1
    assert len(changes) == 2 and len(P) == len(Q) == 4   # grasp and release
    assert np.allclose(P, traj.P[[0, *changes, traj.n_steps - 1], 0])
    assert np.allclose(P[0], traj.P[0, 0]) and np.allclose(Q[-1], traj.Q[-1, 0])


def test_the_nominal_task_is_the_scenes_plan_without_human_variability():
    scene = es.make_scene("move_left", bench.TEST_SEED)
    a, b = nominal(scene), nominal(scene)
    assert np.array_equal(a.P, b.P)                      # no noise drawn
    assert np.linalg.norm(a.P[0, 0] - scene.demo.P[0, 0]) < 0.1   # the same free start as the test demonstration


def test_a_scene_is_kept_only_where_ik_reaches_every_pose_its_task_fixes():
    draw = SceneDraw(bench.TEST_SEED)
    kept = [draw.scene("pour_done") for _ in range(3)]
    assert all(out_of_reach(nominal(s)) is None for s in kept)
    assert draw.drawn == len(kept) + len(draw.rejected) and draw.rejected   # pour_done leaves some scenes out
    seeds = [s.seed for s in kept] + [int(r.split("seed ")[1].split(":")[0]) for r in draw.rejected]
    assert sorted(seeds) == list(range(bench.TEST_SEED, bench.TEST_SEED + draw.drawn))
    first_out = int(draw.rejected[0].split("seed ")[1].split(":")[0])
    assert out_of_reach(nominal(es.make_scene("pour_done", first_out))) is not None
    assert draw.counts() == {"scenes_drawn": draw.drawn, "scenes_out_of_reach": len(draw.rejected)}


def test_the_operators_scenes_are_checked_on_the_test_demonstration():
    draw = SceneDraw(bench.TEST_SEED + 10_000, operator=True)
    scene = draw.scene("ball_to_bin")
    assert out_of_reach(scene.demo) is None


def test_a_draw_never_leaves_its_seed_block():
    with pytest.raises(RuntimeError, match="no reachable reach scene"):
        SceneDraw(bench.TEST_SEED, drawn=SEED_BLOCK).scene("reach")


def test_the_parts_seed_blocks_stay_clear_of_the_mounts_scenes():
    assert SEED_BLOCK <= 10_000   # the parts' blocks start 10 000 apart from TEST_SEED
    assert MOUNT_SEED + MOUNT_SCENES <= bench.TEST_SEED


@pytest.fixture(scope="module")
def free():
    return plan_execution(tube("ball_to_bin"), rate_hz=es.RATE)


def _centre_away_from_the_gripper(free) -> np.ndarray:
    pinned = pinned_samples(free.t, free.channels["gripper"])
    k = np.flatnonzero(~pinned[: len(free) * 3 // 4])[-1]
    return free.p[k]


def test_a_sphere_has_room_beside_it_where_the_tube_is_wide_and_none_where_it_is_narrow(free):
    point = Effector.of(np.zeros((1, 3)), [0.0])
    c = _centre_away_from_the_gripper(free)
    width = np.sqrt(np.linalg.eigvalsh(free.cov).max(axis=1))
    assert 3.0 * width.max() > 2 * SPHERE_RADIUS     # the tube itself is wide enough somewhere
    assert room_beside(free, point)(c)
    narrow = dataclasses.replace(free, cov=free.cov * 1e-4)    # 3 sigma well under the sphere's radius
    assert not room_beside(narrow, point)(c)


def test_a_sphere_the_bulk_cannot_get_around_inside_the_tube_has_no_room(free):
    c = _centre_away_from_the_gripper(free)
    hand = Effector.of(np.zeros((1, 3)), [0.5])      # far wider than the tube
    assert not room_beside(free, hand)(c)
    assert room_beside(free, hand)(c + [0.0, 0.0, 5.0])   # nowhere near the path: nothing to pass


def test_the_room_is_measured_from_the_tubes_mean_not_from_a_path_bent_off_it(free):
    point = Effector.of(np.zeros((1, 3)), [0.0])
    c = _centre_away_from_the_gripper(free)                  # on the tube's mean
    sigma = 0.02 / 3.0                                       # the bound 2 cm away: short of radius + clearance
    tube_ = dataclasses.replace(free, cov=np.tile(sigma ** 2 * np.eye(3), (len(free), 1, 1)))
    k = int(np.argmin(np.linalg.norm(free.p - c, axis=1)))
    across = np.cross(free.velocity[k], [0.0, 0.0, 1.0] if abs(free.velocity[k][2]) < 0.9 * np.linalg.norm(
        free.velocity[k]) else [1.0, 0.0, 0.0])
    bent = dataclasses.replace(tube_, p=free.p + (SPHERE_RADIUS + 0.005) * across / np.linalg.norm(across))  # 5 mm off it
    assert room_beside(bent, point)(c)                # shifts from the bent path would clear it
    assert not room_beside(bent, point, free.p)(c)    # no shift inside the tube's bound does


def test_the_allowances_calibration_draws_no_scene_of_the_bench():
    from benchmarks.execution_obstacles import CALIBRATION_SEED
    from benchmarks.execution_reach import SEED_BLOCK
    parts = [bench.TEST_SEED + k * SEED_BLOCK for k in range(5)]   # tasks, from_partial, obstacles, compliance, latency
    assert all(CALIBRATION_SEED >= first + SEED_BLOCK or CALIBRATION_SEED + SEED_BLOCK <= first for first in parts)


def test_the_clearance_loss_is_the_planned_clearance_of_the_bulk_less_the_simulated_arms():
    from execute_scene import learned

    from benchmarks.execution_obstacles import CALIBRATION_SEED, clearance_loss, wam_effector
    from pft.execute.limits import DEFAULT_LIMITS
    effector, rng = wam_effector(), np.random.default_rng(0)
    row = next(r for r in (clearance_loss(learned("reach"), es.make_scene("reach", CALIBRATION_SEED + k), rng,
                                          effector) for k in range(10)) if r is not None)
    assert row["task"] == "reach" and row["seed"] >= CALIBRATION_SEED
    assert row["loss_m"] == pytest.approx(row["planned_m"] - row["simulated_m"])
    if not row["refused"]:   # the hand planned grown by the allowance, the forearm at the planner's clearance alone
        assert row["planned_m"] >= DEFAULT_LIMITS.clearance - 1e-3
    assert np.isfinite(row["simulated_m"]) and isinstance(row["closest"], str)


def test_the_sphere_trial_plans_as_the_tasks_part_with_the_sphere_added():
    from execute_scene import learned

    from pft.execute import Obstacle, end_target
    entry, scene = learned("ball_to_bin"), es.make_scene("ball_to_bin", bench.TEST_SEED)
    tube, nominal = es.plan_for(entry, scene)
    k = len(nominal) // 2
    _, around = es.plan_for(entry, scene, obstacles=[Obstacle.of(nominal.p[k], SPHERE_RADIUS)])
    goal = end_target(entry, scene.initial)[0]
    assert around.report.avoided and np.linalg.norm(around.p[-1] - goal) < 1e-6   # the learned end kept
    assert np.linalg.norm(nominal.p[-1] - goal) < 1e-6 and np.linalg.norm(around.p[k] - nominal.p[k]) > 0.01
    grip = nominal.channels["gripper"]
    closing = int(np.flatnonzero(np.diff(grip) > 0)[0]) + 1
    assert np.linalg.norm(around.p[closing] - nominal.p[closing]) < 1e-3   # the grasp bent onto the same object


def test_the_sphere_part_draws_scenes_in_seed_order_until_every_trial_has_a_sphere(monkeypatch):
    from benchmarks import execution_obstacles as eo
    from benchmarks import execution_reach

    class Draw:   # every scene reachable, seeds in order from the part's first
        def __init__(self, first):
            self.first, self.drawn, self.rejected = first, 0, []

        def scene(self, task):
            self.drawn += 1
            return dataclasses.make_dataclass("S", ["motion", "seed"])(task, self.first + self.drawn - 1)

        def counts(self):
            return {"scenes_drawn": self.drawn, "scenes_out_of_reach": 0}

    figures = {m: {"collision_free": True, "success": True, "refused": False, "planned_clearance_m": 0.02,
                   "tool_clear": True, "mahalanobis": 0.5, "hit": []} for m in eo.OBSTACLE_METHODS}

    def run(entry, scene, rng, effector):   # "never" has no place; "often" has one in every other scene
        if scene.motion == "never" or scene.seed % 2:
            return {"skipped": eo.NO_ROOM if scene.motion == "often" else eo.NO_PLACE}
        return {**figures, "centre": [0.0, 0.0, 0.0]}

    monkeypatch.setattr(execution_reach, "SceneDraw", Draw)
    monkeypatch.setattr(eo, "wam_effector", lambda: None)
    monkeypatch.setattr(eo, "run_obstacle", run)
    out = eo.obstacles_section({"never": None, "often": None}, ("never", "often"), 4, 0, [])
    assert out["pft"]["n"] == out["trials"] == 4 and out["pft"]["collision_free"] == 1.0
    assert out["trials_given_up"] == 4                                   # every turn of "never"
    assert out[f"scenes_skipped: {eo.NO_PLACE}"] == 4 * eo.SPHERE_SCENES
    assert out["scenes_drawn"] == out["scenes_skipped"] + 4 and out["not_successful"] == []
    hopeless = eo.obstacles_section({"never": None}, ("never",), 4, 0, [])   # gives up when every task runs out
    assert hopeless["trials"] == 0 and hopeless["scenes_drawn"] == eo.SPHERE_SCENES


def test_the_arm_starts_in_the_posture_nearest_the_ready_one():
    from drivers.wam.kinematics import READY7
    from drivers.wam.ik import WamIK
    scene = es.make_scene("pour_done", 900054)   # far out with the cup tilted: IK from the default rest turns the base
    p, q = scene.demo.P[0, 0], scene.demo.Q[0, 0]
    found = es.postures(p, q)
    assert abs(es.clear_of_limits(WamIK(), p, q)[0]) > 2.0   # the shoulder turned half round, a joint at its clearance
    assert abs(found[0][0]) < 1.0
    distance = [float(np.linalg.norm(j - READY7)) for j in found]
    assert distance == sorted(distance)
    rig = es.rig_at(scene, p, q, carry_from_start=True)
    np.testing.assert_allclose(rig.physics.data.qpos[:7], found[0], atol=1e-9)
