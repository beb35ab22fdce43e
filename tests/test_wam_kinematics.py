"""WAM forward kinematics against known poses and an independent composition of DH matrices."""

import numpy as np
import pytest

from drivers.dh import link_transforms
from drivers.wam.kinematics import CTS_MAGNETIC, MOUNT7, READY7, TCP7, model, mount7, wam4, wam7


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _trans(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _reference_fk(rows, q, tool, base=np.eye(4)):
    """A = Rz(θ)·Tz(d)·Tx(a)·Rx(α), composed from elementary matrices, one link at a time, after ``base``."""
    T = base
    for (alpha, a, d), theta in zip(rows, q):
        T = T @ _rz(theta) @ _trans(0, 0, d) @ _trans(a, 0, 0) @ _rx(alpha)
    return T @ tool


WAM7_ROWS = [(-np.pi / 2, 0, 0), (np.pi / 2, 0, 0), (-np.pi / 2, 0.045, 0.55), (np.pi / 2, -0.045, 0),
             (-np.pi / 2, 0, 0.30), (np.pi / 2, 0, 0), (0, 0, 0.0609)]


def test_the_7dof_arm_stands_on_its_mount():
    """Poses are in the table frame: the base is MOUNT7 away, axes parallel."""
    np.testing.assert_allclose(wam7().chain.base, mount7())
    np.testing.assert_allclose(mount7()[:3, 3], MOUNT7)
    assert MOUNT7[2] > 0.0                                   # the shoulder above the table top


def test_zero_pose_points_straight_up():
    p, q = wam7().chain.pose(np.zeros(7))
    np.testing.assert_allclose(p - MOUNT7, [0, 0, 0.55 + 0.30 + 0.0609 + TCP7], atol=1e-12)   # up to the hand's TCP
    np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-12)
    p4, _ = wam4().chain.pose(np.zeros(4))
    np.testing.assert_allclose(p4, [0, 0, 0.55 + 0.36], atol=1e-12)


def test_shoulder_pitched_forward_lies_along_x():
    # q2 = pi/2 turns the whole (straight) arm from +z onto +x; the ±0.045 elbow offsets cancel.
    p, _ = wam7().chain.pose(np.array([0, np.pi / 2, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(p - MOUNT7, [0.9109 + TCP7, 0, 0], atol=1e-12)


def test_base_yaw_rotates_about_z():
    arm = wam7()
    q = np.array([0.0, 0.7, 0.2, 1.1, -0.3, 0.4, 0.5])
    p0 = arm.chain.pose(q)[0] - MOUNT7
    q[0] = 0.9
    p1 = arm.chain.pose(q)[0] - MOUNT7
    c, s = np.cos(0.9), np.sin(0.9)
    np.testing.assert_allclose(p1, [c * p0[0] - s * p0[1], s * p0[0] + c * p0[1], p0[2]], atol=1e-12)


def test_elbow_bent_90_degrees():
    # upper arm up to z = 0.55 with the elbow 0.045 forward; the forearm (0.3609 m) and the hand then point
    # along +x, and the -0.045 offset moves down along -z.
    p, _ = wam7().chain.pose(np.array([0, 0, 0, np.pi / 2, 0, 0, 0]))
    np.testing.assert_allclose(p - MOUNT7, [0.045 + 0.3609 + TCP7, 0, 0.55 + 0.045], atol=1e-12)


@pytest.mark.parametrize("dof", [4, 7])
def test_fk_matches_independent_dh_composition(dof):
    arm = model(dof)
    rows = WAM7_ROWS[:dof]
    tool = _trans(0, 0, 0.36) if dof == 4 else _trans(0, 0, TCP7)
    rng = np.random.default_rng(7)
    Q = rng.uniform(-np.pi, np.pi, size=(200, dof))
    worst_p, worst_R = 0.0, 0.0
    for q in Q:
        ref = _reference_fk(rows, q, tool, mount7() if dof == 7 else np.eye(4))
        T = arm.chain.transform(q)
        worst_p = max(worst_p, np.abs(T[:3, 3] - ref[:3, 3]).max())
        worst_R = max(worst_R, np.abs(T[:3, :3] - ref[:3, :3]).max())
    assert worst_p < 1e-9
    assert worst_R < 1e-9
    # the batched form agrees with one-at-a-time
    np.testing.assert_allclose(arm.chain.transform(Q)[:, :3, 3], [arm.chain.transform(q)[:3, 3] for q in Q], atol=1e-12)


def test_pose_quaternion_matches_rotation():
    from pft.geometry import quat_to_matrix
    arm = wam7()
    q = np.array([0.3, -0.5, 1.0, 1.5, -1.0, 0.8, 2.0])
    T = arm.chain.transform(q)
    _, quat = arm.chain.pose(q)
    np.testing.assert_allclose(quat_to_matrix(quat), T[:3, :3], atol=1e-12)
    assert quat[0] >= 0


def test_tcp_is_the_barretthand_grasp_point_and_ready_holds_it_over_the_table():
    assert TCP7 == pytest.approx(0.12)   # jhu-lcsr/barrett_model bhand_grasp_joint
    p, q = wam7().chain.pose(READY7)
    from pft.geometry import quat_to_matrix
    assert quat_to_matrix(q)[2, 2] < -0.99           # the hand points down
    assert 0.1 < p[2] < 0.2 and 0.3 < p[0] < 0.8      # its grasp point over the table, in front of the base


def test_link_transform_shape():
    A = link_transforms(np.array(WAM7_ROWS), np.zeros((5, 7)))
    assert A.shape == (5, 7, 4, 4)


def test_transmission_couplings():
    arm = wam7()
    m = arm.motor_from_joint(np.array([0, 1.0, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(m, [0, 28.25, -28.25, 0, 0, 0, 0])
    m = arm.motor_from_joint(np.array([0, 0, 0, 0, 1.0, 0, 0]))
    np.testing.assert_allclose(m, [0, 0, 0, 0, 9.7, 9.7, 0])
    q = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6, -0.7])
    np.testing.assert_allclose(arm.joint_from_motor(arm.motor_from_joint(q)), q, atol=1e-12)


def test_counts_round_trip_within_one_count():
    arm = wam7()
    q = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6, -0.7])
    counts = arm.counts_from_joint(q, CTS_MAGNETIC)
    assert counts.dtype == np.int64
    # one count is 2π/4096 rad at the motor, at most 2π/4096/9.7·2 rad at a joint
    np.testing.assert_allclose(arm.joint_from_counts(counts, CTS_MAGNETIC), q, atol=2 * 2 * np.pi / 4096 / 9.7)


def test_inverse_position_reaches_a_reachable_target():
    arm = wam7()
    target, _ = arm.chain.pose(np.array([0.2, 0.6, 0.1, 1.2, 0.0, 0.3, 0.0]))
    q = arm.chain.inverse_position(target, np.array([0, 0.5, 0, 1.0, 0, 0, 0]))
    np.testing.assert_allclose(arm.chain.pose(q)[0], target, atol=1e-5)


def test_model_rejects_other_dof():
    with pytest.raises(ValueError, match="dof: a WAM has 4 or 7 joints"):
        model(6)
