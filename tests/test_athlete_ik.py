"""IK with orientation for the limb: reachable poses are reached, q and -q alike, limits kept, bad input refused."""

import numpy as np
import pytest

from drivers.athlete.ik import ORIENTATION_TOLERANCE, POSITION_TOLERANCE, LimbIK
from drivers.athlete.kinematics import load_chain
from pft.geometry import qangle


@pytest.fixture(scope="module")
def ik():
    return LimbIK(load_chain())


def _inside(chain, rng, n):
    margin = 0.2 * (chain.upper - chain.lower) / 2
    return rng.uniform(chain.lower + margin, chain.upper - margin, size=(n, chain.n_joints))


def test_reachable_poses_are_reached_from_a_nearby_start(ik):
    chain = ik.chain
    rng = np.random.default_rng(1)
    for q_true in _inside(chain, rng, 30):
        p, quat = chain.pose(q_true)
        start = np.clip(q_true + rng.normal(0.0, 0.2, size=6), chain.lower, chain.upper)
        sol = ik.solve(p, quat, start)
        assert sol.converged, (sol.position_error, sol.orientation_error)
        p_got, q_got = chain.pose(sol.q)
        assert np.linalg.norm(p_got - p) <= POSITION_TOLERANCE
        assert qangle(q_got, quat) <= 2 * ORIENTATION_TOLERANCE


def test_the_sign_of_the_target_quaternion_does_not_matter(ik):
    chain = ik.chain
    q_true = np.array([0.2, 1.0, -1.7, -0.8, -1.4, 1.2])
    p, quat = chain.pose(q_true)
    start = q_true + 0.15
    a, b = ik.solve(p, quat, start), ik.solve(p, -quat, start)
    assert a.converged and b.converged
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)


def test_unreachable_targets_end_within_limits_and_say_so(ik):
    chain = ik.chain
    sol = ik.solve(np.array([6.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(6))
    assert not sol.converged and sol.position_error > 1.0
    assert np.all(sol.q >= chain.lower) and np.all(sol.q <= chain.upper)


def test_mujoco_pose_is_the_chains(ik):
    q = np.array([0.3, 0.4, -1.0, 0.5, 0.2, -0.7])
    p, quat = ik.pose(q)
    p_ref, q_ref = ik.chain.pose(q)
    np.testing.assert_allclose(p, p_ref, atol=1e-9)
    assert qangle(quat, q_ref) < 1e-7


@pytest.mark.parametrize("args, field", [
    ((np.array([1.0, np.nan, 0.0]), np.array([1.0, 0, 0, 0]), np.zeros(6)), "p"),
    ((np.zeros(3), np.array([1.0, 1.0, 0, 0]), np.zeros(6)), "quat"),
    ((np.zeros(3), np.array([1.0, 0, 0]), np.zeros(6)), "quat"),
    ((np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(5)), "q0"),
])
def test_bad_input_names_the_field(ik, args, field):
    with pytest.raises(ValueError, match=field):
        ik.solve(*args)
