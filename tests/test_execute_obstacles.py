"""pft.execute.obstacles: spheres and boxes avoided inside the tube, and reported when they cannot be."""

from __future__ import annotations

import numpy as np
import pytest
from execute_scene import tube

from pft.execute import ExecutionLimits, Obstacle, obstacles_from_state, plan_execution
from pft.execute.obstacles import PIN_TIME, Effector, avoid, clearance, mahalanobis, pinned_samples
from pft.geometry import quat_to_matrix
from pft.tube import FlowTube
from pft.trajectory import State

RATE = 500.0
LIMITS = ExecutionLimits()


def _max_step(p: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)))


@pytest.fixture(scope="module")
def ball() -> FlowTube:
    return tube("ball_to_bin")


@pytest.fixture(scope="module")
def free(ball):
    return plan_execution(ball, rate_hz=RATE)


def test_signed_distances_and_gradients():
    sphere = Obstacle.of([1.0, 0.0, 0.0], 0.5)
    d, n = sphere.distance(np.array([[3.0, 0.0, 0.0], [1.0, 0.2, 0.0]]))
    assert np.allclose(d, [1.5, -0.3]) and np.allclose(n, [[1, 0, 0], [0, 1, 0]])
    turn = np.array([np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)])     # 45° about z
    box = Obstacle.of([0.0, 0.0, 0.0], [0.1, 0.2, 0.3], turn)
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.5, 0.5, size=(200, 3))
    d, n = box.distance(x)
    eps = 1e-6
    numeric = np.stack([(box.distance(x + eps * e)[0] - box.distance(x - eps * e)[0]) / (2 * eps)
                        for e in np.eye(3)], axis=1)
    assert np.allclose(n, numeric, atol=1e-4)
    corner = np.array([[np.sqrt(0.5) * (0.1 - 0.2), np.sqrt(0.5) * (0.1 + 0.2), 0.3]])   # (0.1, 0.2, 0.3) turned
    assert abs(box.distance(corner)[0][0]) < 1e-9
    assert box.distance(np.zeros((1, 3)))[0][0] == pytest.approx(-0.1)


def test_bad_obstacles_name_the_field():
    with pytest.raises(ValueError, match="obstacle.size"):
        Obstacle.of([0, 0, 0], [0.1, 0.2])
    with pytest.raises(ValueError, match="obstacle.size"):
        Obstacle.of([0, 0, 0], -0.1)
    with pytest.raises(ValueError, match="obstacle.center"):
        Obstacle.of([0, 0, np.nan], 0.1)
    with pytest.raises(ValueError, match="obstacle.q"):
        Obstacle.of([0, 0, 0], [0.1, 0.1, 0.1], [1.0, 1.0, 0.0, 0.0])


@pytest.mark.parametrize("where", [0.35, 0.5, 0.65])
def test_a_sphere_on_the_nominal_path_is_avoided_inside_the_tube(ball, free, where):
    obstacle = Obstacle.of(free.p[int(where * len(free))], 0.01)
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[obstacle])
    r = ex.report
    assert r.avoided and r.collision_free
    assert r.min_clearance >= LIMITS.clearance and r.max_mahalanobis <= LIMITS.max_mahalanobis
    assert np.min(obstacle.distance(ex.p)[0]) >= LIMITS.clearance
    assert np.allclose(ex.p[0], free.p[0]) and np.allclose(ex.p[-1], free.p[-1])
    assert _max_step(ex.p) <= 2.0 * _max_step(free.p)
    assert np.max(np.linalg.norm(np.diff(ex.p, axis=0) * RATE - 0.5 * (ex.velocity[1:] + ex.velocity[:-1]),
                                 axis=1)) < 0.02


def test_a_box_on_the_nominal_path_is_avoided(ball, free):
    turn = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
    box = Obstacle.of(free.p[len(free) // 2], [0.01, 0.008, 0.008], turn)
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[box])
    assert ex.report.collision_free and np.min(box.distance(ex.p)[0]) >= LIMITS.clearance


def test_an_obstacle_too_big_for_the_tube_is_reported_and_the_path_stays_in_it(ball, free):
    obstacle = Obstacle.of(free.p[len(free) // 2], 0.2)
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[obstacle])
    assert ex.report.avoided and not ex.report.collision_free
    assert ex.report.min_clearance < LIMITS.clearance
    assert ex.report.max_mahalanobis <= LIMITS.max_mahalanobis + 1e-9
    assert np.max(mahalanobis(ex.p, free.p, ex.cov)) <= LIMITS.max_mahalanobis + 1e-3


def test_an_obstacle_off_the_path_changes_nothing(ball, free):
    far = Obstacle.of(free.p[len(free) // 2] + [0.0, 0.0, 0.5], 0.05)
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[far])
    assert not ex.report.avoided and ex.report.collision_free
    assert np.array_equal(ex.p, free.p)
    assert ex.report.min_clearance == pytest.approx(float(np.min(far.distance(free.p)[0])))


def test_sized_objects_of_the_state_are_obstacles():
    state = State.from_arrays(0.0, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], names=("effector", "cup", "bin"),
                              sizes={"cup": 0.04, "bin": [0.1, 0.1, 0.05]})
    cup, bin_ = obstacles_from_state(state)
    assert cup.name == "cup" and cup.is_sphere and not bin_.is_sphere
    assert np.allclose(bin_.center, [0, 1, 0]) and np.allclose(bin_.size, [0.1, 0.1, 0.05])
    assert obstacles_from_state(state, ["bin"])[0].name == "bin"
    with pytest.raises(KeyError, match="ball"):
        obstacles_from_state(state, ["ball"])
    with pytest.raises(ValueError, match="effector"):
        obstacles_from_state(state, ["effector"])
    with pytest.raises(ValueError, match=r"sizes\['cup'\]"):
        State.from_arrays(0.0, [[0, 0, 0], [1, 0, 0]], names=("effector", "cup"), sizes={"cup": [0.1, 0.2]})


def _effector_gaps(p: np.ndarray, q: np.ndarray, offsets: np.ndarray, radii: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Distances ``(T, E)`` m from each effector sphere (centre ``p + R(q) offset``, radius) to ``ob``'s surface;
    ``q (4,)`` or one per position ``(T, 4)``."""
    R = quat_to_matrix(np.broadcast_to(q, (len(p), 4)))
    centres = p[:, None, :] + np.einsum("tij,ej->tei", R, offsets)
    return ob.distance(centres.reshape(-1, 3))[0].reshape(len(p), -1) - radii


def test_an_effectors_clearance_is_that_of_its_nearest_sphere_turned_with_the_path():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    offsets, radii = rng.normal(0.0, 0.05, size=(4, 3)), np.array([0.01, 0.02, 0.0, 0.03])
    p = rng.uniform(-0.3, 0.3, size=(300, 3))
    bulk = Effector.of(offsets, radii).at(q)
    moved = offsets + np.arange(3)[:, None, None] * np.array([0.0, 0.05, 0.0])   # per step: moved 5 cm each step
    steps = np.arange(300) // 100
    per_step = Effector.of(moved, radii).at(q, steps)
    for ob in (Obstacle.of([0.05, -0.02, 0.01], 0.04),
               Obstacle.of([0.0, 0.1, 0.0], [0.03, 0.05, 0.02], [np.cos(0.3), 0.0, np.sin(0.3), 0.0])):
        assert np.allclose(clearance(p, (ob,), bulk), np.min(_effector_gaps(p, q, offsets, radii, ob), axis=1))
        for k in range(3):
            at = steps == k
            assert np.allclose(clearance(p[at], (ob,), (per_step[0][at], radii)),
                               np.min(_effector_gaps(p[at], q[at], moved[k], radii, ob), axis=1))
    assert np.array_equal(clearance(p, (ob,)), ob.distance(p)[0])   # no effector: the point
    with pytest.raises(ValueError, match="effector.radii"):
        Effector.of(offsets, radii[:3])
    with pytest.raises(ValueError, match="effector.radii"):
        Effector.of(offsets, -radii)
    with pytest.raises(ValueError, match="steps"):
        Effector.of(moved, radii).at(q)


def test_an_effector_that_is_not_one_is_named(ball):
    with pytest.raises(TypeError, match="effector"):
        plan_execution(ball, rate_hz=RATE, effector=(np.zeros((1, 3)), np.zeros(1)))


def test_an_effectors_bulk_across_the_path_is_cleared_by_every_sphere_of_it(ball, free):
    i = len(free) // 2
    side = np.cross(free.velocity[i], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    offsets = np.outer(np.linspace(-0.02, 0.02, 5), quat_to_matrix(free.q[i]).T @ side)   # a bar across the path
    radii = np.full(5, 0.005)
    sphere = Obstacle.of(free.p[i], 0.005)
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[sphere], effector=Effector.of(offsets, radii))
    assert ex.report.avoided and ex.report.collision_free
    assert np.min(_effector_gaps(ex.p, ex.q, offsets, radii, sphere)) >= LIMITS.clearance - 1e-3   # every sample
    assert ex.report.min_clearance == pytest.approx(float(np.min(_effector_gaps(ex.p, ex.q, offsets, radii, sphere))))


@pytest.mark.parametrize("sigma_y, sigma_z, way", [(0.01, 0.02, 2), (0.03, 0.01, 1)])
def test_a_bulk_above_the_tool_point_passes_over_or_beside_whichever_the_tube_makes_cheaper(sigma_y, sigma_z, way):
    t = np.linspace(0.0, 4.0, 2001)
    p = np.column_stack([np.linspace(0.0, 0.4, len(t)), np.zeros((len(t), 2))])   # along x, 10 cm/s
    cov = np.tile(np.diag([0.02, sigma_y, sigma_z]) ** 2, (len(t), 1, 1))
    down = np.tile([0.0, 1.0, 0.0, 0.0], (len(t), 1))   # the tool's z points down, so its -z is up
    column = Effector.of([[0.0, 0.0, -h] for h in (0.0, 0.02, 0.04, 0.06)], [0.0, 0.01, 0.01, 0.01])   # above it
    bulk = column.at(down)
    sphere = (Obstacle.of([0.2, 0.0, 0.0], 0.01),)
    p_new, _, changed = avoid(t, p, np.gradient(p, t, axis=0), p, cov, np.ones(len(t), bool), sphere, LIMITS, bulk)
    d = p_new - p
    k = int(np.argmax(np.linalg.norm(d, axis=1)))
    assert changed and np.min(clearance(p_new, sphere, bulk)) >= LIMITS.clearance
    assert np.max(mahalanobis(p_new, p, cov)) <= LIMITS.max_mahalanobis
    assert abs(d[k, way]) > 3.0 * abs(d[k, 3 - way])   # over (z) in the deep tube, beside (y) in the wide one
    assert way == 1 or d[k, 2] > 0.0                   # over, not under: the bulk is above


def test_pinned_samples_are_those_near_a_gripper_change():
    t = np.arange(1001) / 500.0
    grip = np.where((t >= 0.5) & (t < 1.5), 1.0, 0.0)
    pinned = pinned_samples(t, grip)
    changes = np.array([0.5, 1.5])
    assert np.array_equal(pinned, np.min(np.abs(t[:, None] - changes), axis=1) <= PIN_TIME + 1e-9)
    assert not np.any(pinned_samples(t, np.zeros(len(t)))) and not np.any(pinned_samples(t, None))


def test_the_path_keeps_its_reference_around_a_gripper_change_and_bends_elsewhere(ball, free):
    grip = free.channels["gripper"]
    c = int(np.flatnonzero(np.diff(grip))[0]) + 1          # the grasp
    pinned = np.abs(free.t - free.t[c]) <= PIN_TIME
    away = np.min(np.linalg.norm(free.p[:, None] - free.p[pinned][None, ::10], axis=2), axis=1) > 0.04
    i = c + int(np.flatnonzero(away[c:])[0])                # the first sample after it 4 cm from the pinned ones
    sphere = Obstacle.of(free.p[i], 0.005)
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[sphere])
    assert ex.report.avoided and ex.report.collision_free
    assert np.max(np.linalg.norm(ex.p[pinned] - free.p[pinned], axis=1)) < 1e-3   # the grasp where it was learned
    assert np.max(np.linalg.norm(ex.p - free.p, axis=1)) > 0.01


def test_an_obstacle_at_a_gripper_change_cannot_be_avoided_and_is_reported(ball, free):
    c = int(np.flatnonzero(np.diff(free.channels["gripper"]))[0]) + 1
    ex = plan_execution(ball, rate_hz=RATE, obstacles=[Obstacle.of(free.p[c], 0.005)])
    assert not ex.report.collision_free and ex.report.min_clearance < LIMITS.clearance
    assert np.linalg.norm(ex.p[c] - free.p[c]) < 1e-3


def test_a_path_pulled_back_onto_the_bound_is_not_past_it_by_rounding():
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 4.0, 2001)
    p = np.column_stack([np.linspace(0.0, 0.4, len(t)), np.zeros((len(t), 2))])
    after = np.ones(len(t), bool)
    for _ in range(20):
        a = rng.normal(size=(3, 3)) * 0.01
        cov = np.tile(a @ a.T + np.eye(3) * 1e-4, (len(t), 1, 1))
        sphere = Obstacle.of([0.2, 0.0, 0.0], rng.uniform(0.02, 0.05))   # often wider than the tube's bound
        p_new, _, _ = avoid(t, p, np.gradient(p, t, axis=0), p, cov, after, (sphere,), LIMITS)
        assert np.max(mahalanobis(p_new, p, cov)) <= LIMITS.max_mahalanobis
