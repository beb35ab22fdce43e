"""The MuJoCo limb: its kinematics are the chain's, its servos reach their targets, the grasp and the release."""

import numpy as np
import pytest

from drivers.athlete.ik import LimbIK
from drivers.athlete.kinematics import load_chain
from drivers.athlete.physics import GRASP_RADIUS, JAW_CLOSING, LimbPhysics
from pft.datasets.athlete import BOX_SIZE, TOOL_DOWN, Placement, start_pose

PLACEMENT = Placement(np.array([2.0, -0.45]), np.array([2.0, 0.9]))


@pytest.fixture(scope="module")
def limb():
    return LimbPhysics(load_chain())


def _above_box(limb, dz):
    top = PLACEMENT.centres()[0] + [0.0, 0.0, BOX_SIZE[2] / 2 + dz]
    return LimbIK(limb.chain).solve(top, TOOL_DOWN, np.array([0.0, 1.2, -1.8, -0.9, -1.57, 1.57])).q


def test_mujoco_forward_kinematics_is_the_chains(limb):
    rng = np.random.default_rng(0)
    for q in rng.uniform(limb.chain.lower, limb.chain.upper, size=(20, 6)):
        limb.reset(q, PLACEMENT)
        p, quat = limb.tool_pose()
        p_ref, q_ref = limb.chain.pose(q)
        np.testing.assert_allclose(p, p_ref, atol=1e-9)
        assert min(np.abs(quat - q_ref).max(), np.abs(quat + q_ref).max()) < 1e-9


def test_servos_reach_their_targets_under_gravity(limb):
    q0 = _above_box(limb, 0.3)
    limb.reset(q0, PLACEMENT)
    target = q0 + np.array([0.2, -0.1, 0.15, 0.1, -0.1, 0.3])
    limb.command(target, 0.0)
    limb.step_to(3.0)
    np.testing.assert_allclose(limb.joints, target, atol=2e-3)
    # the box stands still on the ground
    np.testing.assert_allclose(limb.box_pose()[0], PLACEMENT.centres()[0], atol=2e-3)


def test_closing_on_the_box_carries_it_and_opening_drops_it(limb):
    limb.reset(_above_box(limb, 0.0), PLACEMENT)
    limb.command(limb.joints, 1.0)
    limb.step_to(0.1)
    assert limb.grasped
    lifted = _above_box(limb, 0.4)
    limb.command(lifted, 1.0)
    limb.step_to(3.0)
    box, _ = limb.box_pose()
    assert box[2] > PLACEMENT.centres()[0][2] + 0.3      # carried up with the tool
    limb.command(lifted, 0.0)
    limb.step_to(5.0)
    assert not limb.grasped
    np.testing.assert_allclose(limb.box_pose()[0][2], PLACEMENT.centres()[0][2], atol=5e-3)   # fell back to the ground
    assert not limb.box_on_platform()


def test_closing_away_from_the_box_grips_nothing(limb):
    limb.reset(_above_box(limb, 2 * GRASP_RADIUS), PLACEMENT)
    limb.command(limb.joints, 1.0)
    limb.step_to(JAW_CLOSING + 0.1)
    assert not limb.grasped
    # jaws that closed on nothing do not grab a box the tool reaches later
    limb.command(_above_box(limb, 0.0), 1.0)
    limb.step_to(JAW_CLOSING + 3.0)
    assert np.linalg.norm(limb.tool_pose()[0] - (start_pose(PLACEMENT) - [0, 0, 0.25])) < 0.01
    assert not limb.grasped


def test_box_on_the_platform_counts(limb):
    above = PLACEMENT.centres()[1] + [0.0, 0.0, 0.2 + BOX_SIZE[2] + 0.02]
    limb.reset(_above_box(limb, 0.3), PLACEMENT)
    limb.put_box(above - [0.0, 0.0, BOX_SIZE[2] / 2])
    limb.step_to(2.0)
    assert limb.box_on_platform()
    limb.put_box(above + [0.0, 0.5, -BOX_SIZE[2] / 2])   # beside the platform: it falls to the ground
    limb.step_to(4.0)
    assert not limb.box_on_platform()


def test_bad_commands_are_refused(limb):
    limb.reset(_above_box(limb, 0.3), PLACEMENT)
    with pytest.raises(ValueError, match="q_target"):
        limb.command(np.full(5, 0.1), 0.0)
    with pytest.raises(ValueError, match="q_target"):
        limb.command(np.full(6, np.nan), 0.0)
    with pytest.raises(ValueError, match="closure"):
        limb.command(limb.joints, 1.5)
