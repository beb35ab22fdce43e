"""pft.execute.bindings: another object bound in place of the learned one, and the task mirrored to the other arm."""

from __future__ import annotations

import numpy as np
import pytest
from execute_scene import learned, scene

from pft.execute import bind, mirror_quaternion, mirror_state, mirror_tube, tube_for
from pft.geometry import qangle, qmul, quat_to_matrix
from pft.trajectory import State

M = np.diag([1.0, -1.0, 1.0])


def test_mirroring_a_rotation_is_m_r_m_and_the_thesis_sign_is_the_same_rotation():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    mirrored = mirror_quaternion(q)
    assert np.allclose(quat_to_matrix(mirrored), M @ quat_to_matrix(q) @ M)
    thesis = q * np.array([-1.0, 1.0, -1.0, 1.0])      # "invert the sign of y and of q_w, q_y"
    assert np.max(qangle(mirrored, thesis)) < 1e-6
    assert np.allclose(mirror_quaternion(mirrored), q)
    # A mirror reverses the sense of rotations: composing mirrors composes the mirrored rotations.
    assert np.max(qangle(mirror_quaternion(qmul(q[:25], q[25:])), qmul(mirrored[:25], mirrored[25:]))) < 1e-6


def test_mirroring_twice_is_the_identity():
    state = scene("reach")
    twice = mirror_state(mirror_state(state))
    assert np.array_equal(twice.P, state.P) and np.array_equal(twice.Q, state.Q) and twice.names == state.names
    tube = learned("reach").tube_for(state)
    back = mirror_tube(mirror_tube(tube))
    for name in ("mean", "cov", "inv", "log_norm"):
        assert np.allclose(getattr(back, name), getattr(tube, name), atol=1e-12), name
    once = mirror_tube(tube)
    assert np.allclose(once.positions, tube.positions * [1, -1, 1])
    x = np.asarray(tube.mean) + 0.01
    assert np.allclose(once.log_density(_mirror_pose(x, tube)), tube.log_density(x))


def _mirror_pose(x: np.ndarray, tube) -> np.ndarray:
    """Pose vectors ``x (n, channels)`` of ``tube``'s layout, mirrored (position, velocity, quaternion)."""
    sign = np.concatenate([[1, -1, 1], [1, -1, 1], [1, -1, 1, -1]])
    assert tube.has_velocity and tube.has_orientation and x.shape[1] == len(sign)
    return x * sign


def test_a_mirrored_task_reaches_the_same_object_from_the_other_side():
    entry, state = learned("reach"), scene("reach")
    cup = state.position("cup")
    plain = tube_for(entry, state)
    mirrored = tube_for(entry, state, mirror=True)
    gap = np.linalg.norm(plain.positions[-1] - cup)
    assert gap < 0.03
    assert np.linalg.norm(mirrored.positions[-1] - cup) == pytest.approx(gap, abs=0.01)
    # the start is placed by the reach's weak start offset to the cup (pft.normalize), on either arm alike
    start_gap = np.linalg.norm(plain.positions[0] - state.P[0])
    assert np.linalg.norm(mirrored.positions[0] - state.P[0]) == pytest.approx(start_gap, abs=0.02)


def test_binding_another_object_runs_the_task_on_it():
    entry, state = learned("reach"), scene("reach")
    cup, box = state.position("cup"), state.position("box")
    gap = np.linalg.norm(tube_for(entry, state).positions[-1] - cup)
    bound = tube_for(entry, state, bindings={"cup": "box"})
    assert np.linalg.norm(bound.positions[-1] - box) == pytest.approx(gap, abs=0.01)
    assert np.linalg.norm(bound.positions[-1] - cup) > 0.05
    assert np.allclose(bound.mean, entry.tube_for(bind(state, {"cup": "box"}), piecewise=True).mean)


def test_bind_moves_pose_and_size_and_checks_names():
    state = State.from_arrays(0.0, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], names=("effector", "cup", "bowl"),
                              sizes={"bowl": 0.06})
    bound = bind(state, {"cup": "bowl"})
    assert np.allclose(bound.position("cup"), [0, 1, 0]) and bound.sizes["cup"] == (0.06,)
    assert np.allclose(bound.position("bowl"), [0, 1, 0]) and np.allclose(state.position("cup"), [1, 0, 0])
    with pytest.raises(KeyError, match="spoon"):
        bind(state, {"cup": "spoon"})
    with pytest.raises(ValueError, match="effector"):
        bind(state, {"effector": "cup"})
