import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pft.geometry import (IDENTITY, axis_angle, body_direction, left_matrix, matrix_to_quat, qalign, qangle, qcanonical,
                          qcontinuous, qdiff, qinv, qmean, qmean_aligned, qmul, qnormalize, qrotate, quat_to_matrix,
                          rotation_2d, rotation_between, slerp)

H = np.sqrt(0.5)
Z90 = np.array([H, 0.0, 0.0, H])  # 90° about +z

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1).map(qnormalize)
vecs = arrays(np.float64, 3, elements=finite).filter(lambda v: np.linalg.norm(v) > 0.1)


def same_rotation(p, q, atol=1e-9):
    """p and q are the same rotation: equal up to sign (robust at w = 0, where the canonical sign is not)."""
    assert min(np.linalg.norm(p - q), np.linalg.norm(p + q)) < atol, (p, q)


def test_hamilton_products_of_basis_quaternions():
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(qmul(i, j), k)
    np.testing.assert_array_equal(qmul(j, i), -k)
    np.testing.assert_array_equal(qmul(j, k), i)
    np.testing.assert_array_equal(qmul(k, i), j)
    np.testing.assert_array_equal(qmul(i, i), -IDENTITY)
    np.testing.assert_array_equal(qmul([1.0, 2.0, 3.0, 4.0], IDENTITY), [1.0, 2.0, 3.0, 4.0])


def test_functions_broadcast_over_leading_axes():
    q = axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (5, 3)), np.linspace(0, 1, 5))
    assert q.shape == (5, 4)
    assert qmul(q, IDENTITY).shape == (5, 4)
    assert qmul(q[:, None], q[None, :]).shape == (5, 5, 4)
    assert qinv(q).shape == qdiff(q, q).shape == qcanonical(q).shape == (5, 4)
    assert slerp(q, q[::-1], 0.5).shape == (5, 4)
    assert qangle(q, IDENTITY).shape == (5,)
    assert quat_to_matrix(q).shape == (5, 3, 3)
    assert matrix_to_quat(quat_to_matrix(q)).shape == (5, 4)
    assert left_matrix(q).shape == (5, 4, 4)
    assert rotation_2d(np.zeros(5)).shape == (5, 2, 2)
    assert body_direction(q, np.ones((5, 2))).shape == (5, 3)
    assert qalign(q, IDENTITY).shape == (5, 4)
    assert qmean(np.stack([q, -q], axis=1)).shape == (5, 4)
    assert rotation_between(np.ones((5, 3)), np.eye(3)[[0, 1, 2, 0, 1]]).shape == (5, 4)


def test_axis_angle_and_matrix_of_a_quarter_turn_about_z():
    np.testing.assert_allclose(axis_angle([0.0, 0.0, 2.0], np.pi / 2), Z90)
    np.testing.assert_allclose(quat_to_matrix(Z90), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(rotation_2d(np.pi / 2), [[0, -1], [1, 0]], atol=1e-15)
    np.testing.assert_array_equal(axis_angle([0.0, 0.0, 0.0], 1.0)[1:], 0.0)  # zero axis: no NaN


def test_inverse_difference_and_canonical_sign():
    q = axis_angle([1.0, 2.0, 3.0], 0.7)
    np.testing.assert_allclose(qmul(q, qinv(q)), IDENTITY, atol=1e-15)
    p = axis_angle([0.0, 0.0, 1.0], 0.2)
    r = axis_angle([0.0, 0.0, 1.0], 0.5)
    np.testing.assert_allclose(qdiff(p, r), axis_angle([0.0, 0.0, 1.0], 0.3), atol=1e-15)  # p⁻¹ r
    np.testing.assert_allclose(qmul(p, qdiff(p, r)), r, atol=1e-15)
    np.testing.assert_array_equal(qcanonical([-0.5, 0.5, -0.5, 0.5]), [0.5, -0.5, 0.5, -0.5])
    np.testing.assert_array_equal(qcanonical([0.5, 0.5, -0.5, 0.5]), [0.5, 0.5, -0.5, 0.5])
    same_rotation(qdiff(IDENTITY, -IDENTITY), IDENTITY)  # q and −q: no rotation


def test_slerp_end_points_midpoint_and_shortest_arc():
    a = IDENTITY
    b = axis_angle([0.0, 0.0, 1.0], np.pi / 2)
    np.testing.assert_allclose(slerp(a, b, 0.0), a, atol=1e-15)
    np.testing.assert_allclose(slerp(a, b, 1.0), b, atol=1e-15)
    np.testing.assert_allclose(slerp(a, b, 0.5), axis_angle([0.0, 0.0, 1.0], np.pi / 4), atol=1e-15)
    np.testing.assert_allclose(slerp(a, -b, 0.5), axis_angle([0.0, 0.0, 1.0], np.pi / 4), atol=1e-15)
    np.testing.assert_allclose(slerp(a, a, np.array([0.0, 0.3, 1.0])), np.tile(a, (3, 1)), atol=1e-15)
    s = np.linspace(0.0, 1.0, 5)
    np.testing.assert_allclose(qangle(slerp(a, b, s), a), s * np.pi / 2, atol=1e-7)


def test_angle_between_orientations():
    assert qangle(IDENTITY, Z90) == pytest.approx(np.pi / 2)
    assert qangle(IDENTITY, -IDENTITY) == pytest.approx(0.0)
    assert qangle(IDENTITY, [0.0, 1.0, 0.0, 0.0]) == pytest.approx(np.pi)


def test_rotation_between_special_cases():
    np.testing.assert_allclose(rotation_between([1.0, 0, 0], [0, 3.0, 0]), Z90, atol=1e-15)
    np.testing.assert_allclose(rotation_between([1.0, 2, 3], [2.0, 4, 6]), IDENTITY, atol=1e-15)
    q = rotation_between([1.0, 0, 0], [-1.0, 0, 0])  # opposite: a half turn about a perpendicular axis
    assert q[0] == pytest.approx(0.0) and q[1] == pytest.approx(0.0)
    np.testing.assert_allclose(quat_to_matrix(q) @ [1.0, 0, 0], [-1.0, 0, 0], atol=1e-12)
    np.testing.assert_array_equal(rotation_between([0.0, 0, 0], [1.0, 0, 0]), IDENTITY)
    np.testing.assert_array_equal(rotation_between([1.0, 0, 0], [0.0, 0, 0]), IDENTITY)


def test_body_direction_is_the_ray_in_the_bodys_frame():
    np.testing.assert_allclose(body_direction(IDENTITY, [0.0, 2.0]), [0.0, 1.0, 0.0], atol=1e-15)  # 2-D: z = 0
    # a body turned 90° about z sees the world's +y straight ahead (+x), whatever the quaternion's sign
    np.testing.assert_allclose(body_direction(Z90, [0.0, 3.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(body_direction(-Z90, [0.0, 3.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(body_direction(Z90, [0.0, 0.0, 0.0]), [0.0, 0.0, 0.0])  # no ray: no NaN
    np.testing.assert_allclose(qrotate(Z90, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(quats, quats, vecs)
def test_body_direction_is_invariant_when_the_world_rotates(r, q, v):
    np.testing.assert_allclose(body_direction(qmul(r, q), qrotate(r, v)), body_direction(q, v), atol=1e-9)


# -- sign invariance --------------------------------------------------------------------------

def tool_down(rng, n, noise_deg=0.6):
    """Tool-down orientations (half turn about x) with small noise, published canonically (w ≥ 0)."""
    axes = rng.normal(size=(n, 3))
    noise = axis_angle(axes, np.deg2rad(noise_deg) * rng.standard_normal(n))
    return qcanonical(qmul(noise, [0.0, 1.0, 0.0, 0.0]))


def test_canonical_tool_down_samples_flip_sign_and_their_mean_does_not():
    q = tool_down(np.random.default_rng(0), 40)
    assert (q[:, 1] > 0).any() and (q[:, 1] < 0).any()        # w ≈ 0: the canonical sign flips
    mean = qmean(q)
    same_rotation(mean, [0.0, 1.0, 0.0, 0.0], atol=0.01)
    assert np.linalg.norm(q.mean(axis=0)) < 0.5                 # what a plain average would give
    _, aligned = qmean_aligned(q)
    assert np.all(aligned @ mean > 0.99)


def test_eigenvector_mean_weights_and_sign():
    a, b = axis_angle([0.0, 0, 1], 0.0), axis_angle([0.0, 0, 1], 0.6)
    np.testing.assert_allclose(qmean(np.stack([a, -b])), axis_angle([0.0, 0, 1], 0.3), atol=1e-12)
    np.testing.assert_allclose(qmean(np.stack([a, b]), weights=[1.0, 0.0]), a, atol=1e-12)
    np.testing.assert_allclose(qmean(np.stack([a, b]), ref=-a), -axis_angle([0.0, 0, 1], 0.3), atol=1e-12)
    # batched over leading axes: one mean per row
    batch = np.stack([np.stack([a, -b]), np.stack([b, b])])
    np.testing.assert_allclose(qmean(batch, ref=[a, a]), [axis_angle([0.0, 0, 1], 0.3), b], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(quats, quats, st.lists(st.booleans(), min_size=3, max_size=3))
def test_mean_is_the_same_rotation_whatever_the_signs(p, q, flips):
    samples = np.stack([p, q, qmul(p, q)])
    signs = np.where(flips, -1.0, 1.0)[:, None]
    same_rotation(qmean(samples * signs), qmean(samples), atol=1e-6)


def test_align_and_continuous_signs():
    a = axis_angle([1.0, 0, 0], np.linspace(2.8, 3.4, 7))       # passes through a half turn
    canon = qcanonical(a)
    assert np.any(np.sum(canon[1:] * canon[:-1], axis=1) < 0)   # the canonical sign jumps
    smooth = qcontinuous(canon)
    assert np.all(np.sum(smooth[1:] * smooth[:-1], axis=1) > 0)
    np.testing.assert_allclose(np.abs(smooth), np.abs(a), atol=1e-15)
    assert qcontinuous(canon, ref=-canon[0])[0] @ canon[0] < 0
    np.testing.assert_allclose(qalign(canon, a[3]) @ a[3], np.abs(canon @ a[3]), atol=1e-15)


def test_left_matrix_is_left_multiplication():
    q = axis_angle([1.0, -2.0, 0.5], 1.1)
    p = np.array([0.1, 0.2, -0.3, 0.4])
    np.testing.assert_allclose(left_matrix(q) @ p, qmul(q, p), atol=1e-15)
    np.testing.assert_allclose(left_matrix(q) @ left_matrix(q).T, np.eye(4), atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(quats)
def test_matrix_round_trip_gives_the_same_rotation(q):
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    same_rotation(matrix_to_quat(R), q, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(vecs, vecs)
def test_rotation_between_takes_u_to_the_direction_of_v(u, v):
    q = rotation_between(u, v)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(quat_to_matrix(q) @ (u / np.linalg.norm(u)), v / np.linalg.norm(v), atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(quats, quats)
def test_qdiff_composes_back(p, q):
    d = qdiff(p, q)
    same_rotation(qmul(p, d), q, atol=1e-12)
    assert qangle(p, q) == pytest.approx(qangle(IDENTITY, d), abs=1e-6)
