"""pft.execute.compliance: stiffness from the tube's covariance, stiff where narrow, compliant where wide."""

from __future__ import annotations

import numpy as np
import pytest
from execute_scene import tube

from pft.execute import SIGMA_STIFF, SIGMA_STIFF_ROTATION, ExecutionLimits, plan_execution
from pft.execute.compliance import angular_spread, rotational_stiffness, translational_stiffness
from pft.geometry import axis_angle, qmul
from pft.tube import FlowTube

LIMITS = ExecutionLimits()


def _widening_tube(n: int = 40) -> tuple[FlowTube, np.ndarray]:
    """A straight 3-D tube whose isotropic std grows from 4 mm to 15 cm (both clips reached)."""
    sigma = np.geomspace(0.004, 0.15, n)
    mean = np.column_stack([np.linspace(0.0, 1.0, n), np.zeros(n), np.zeros(n)])
    cov = sigma[:, None, None] ** 2 * np.eye(3)
    return FlowTube.from_moments(mean, cov, np.linspace(0.0, 4.0, n), np.full(n, 0.1), n_dims=3,
                                 has_orientation=False, regularized=True), sigma


def test_stiffness_is_monotone_in_tube_width_and_clipped():
    tube_, sigma = _widening_tube()
    K = translational_stiffness(np.asarray(tube_.cov), LIMITS)
    k = np.linalg.eigvalsh(K)
    assert np.all(np.diff(k[:, 0]) <= 1e-9) and np.all(np.diff(k[:, -1]) <= 1e-9)
    assert np.all(k >= LIMITS.k_min - 1e-9) and np.all(k <= LIMITS.k_max + 1e-9)
    law = np.clip(LIMITS.k_max * SIGMA_STIFF / sigma, LIMITS.k_min, LIMITS.k_max)
    assert np.allclose(k, law[:, None])
    assert k[0, 0] == pytest.approx(LIMITS.k_max) and k[-1, 0] == pytest.approx(LIMITS.k_min)


def test_stiffness_shares_the_covariance_axes_and_deflection_follows_width():
    rng = np.random.default_rng(0)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    sigma = np.array([0.006, 0.012, 0.024])     # inside the unclipped range
    cov = (R * sigma ** 2) @ R.T
    K = translational_stiffness(cov[None], LIMITS)[0]
    assert np.allclose(K, K.T) and np.all(np.linalg.eigvalsh(K) > 0)
    assert np.allclose(K @ cov, cov @ K)        # same principal axes
    force = 10.0                                 # N, along each principal axis in turn
    deflection = np.array([np.linalg.norm(np.linalg.solve(K, force * R[:, i])) for i in range(3)])
    assert np.allclose(deflection / deflection[0], sigma / sigma[0])


def test_rotational_stiffness_falls_with_the_orientation_spread():
    q = np.tile(qmul(axis_angle([0.0, 0.0, 1.0], 0.7), [0.0, 1.0, 0.0, 0.0]), (3, 1))
    spread_rad = np.array([0.02, 0.1, 1.5])
    # Quaternion covariance of a small isotropic body-frame rotation: dq = ½ q ⊗ [0, ω].
    from pft.geometry import left_matrix
    Lq = left_matrix(q)[:, :, 1:]
    cov_q = 0.25 * spread_rad[:, None, None] ** 2 * Lq @ np.swapaxes(Lq, -1, -2)
    spread = angular_spread(q, cov_q)
    assert np.allclose(spread, spread_rad[:, None])
    k = rotational_stiffness(spread, 3, LIMITS)
    assert np.all(np.diff(k, axis=0) <= 0) and k[0, 0] == LIMITS.kr_max and k[-1, 0] == LIMITS.kr_min
    assert k[1, 0] == pytest.approx(LIMITS.kr_max * SIGMA_STIFF_ROTATION / 0.1)
    assert np.all(rotational_stiffness(None, 4, LIMITS) == LIMITS.kr_max)


def test_execution_is_stiffer_where_its_tube_is_narrower():
    ex = plan_execution(tube("ball_to_bin"), rate_hz=100.0)
    width = np.sqrt(np.linalg.eigvalsh(ex.cov)[:, -1])
    k = np.linalg.eigvalsh(ex.stiffness)[:, 0]
    narrow, wide = np.argmin(width), np.argmax(width)
    assert k[narrow] > k[wide]
    assert k[narrow] / k[wide] == pytest.approx(min(width[wide] / width[narrow],
                                                   LIMITS.k_max / LIMITS.k_min), rel=0.15)
    assert np.all(ex.rotational_stiffness >= LIMITS.kr_min) and np.all(ex.rotational_stiffness <= LIMITS.kr_max)


def test_a_small_gap_to_an_obstacle_adds_its_precision_to_the_tubes():
    from pft.execute.compliance import clearance_covariance
    cov = np.tile(0.1 ** 2 * np.eye(3), (4, 1, 1))            # a wide tube: k_min alone
    gap = np.array([np.inf, 0.09, 0.03, 0.001])               # none, far, near, below the floor
    out = clearance_covariance(cov, gap, LIMITS)
    sigma = np.sqrt(np.linalg.eigvalsh(out))
    expect = 1.0 / np.sqrt(1.0 / 0.1 ** 2 + (LIMITS.max_mahalanobis / np.maximum(gap, LIMITS.clearance)) ** 2)
    assert np.allclose(sigma, expect[:, None])
    k = np.linalg.eigvalsh(translational_stiffness(out, LIMITS))[:, 0]
    assert k[0] == pytest.approx(LIMITS.k_min) and k[0] < k[1] < k[2] and k[3] == pytest.approx(LIMITS.k_max)


def test_the_gap_a_close_pass_asks_for_holds_either_side_of_it():
    from pft.execute.compliance import CLEARANCE_HOLD, held_gap
    rate = 100.0
    gap = np.full(301, 0.2)
    gap[150] = 0.02
    held = held_gap(gap, rate)
    half = int(round(CLEARANCE_HOLD * rate))
    assert np.all(held[150 - half:150 + half + 1] == 0.02)
    assert np.all(held[:150 - half] == 0.2) and np.all(held[150 + half + 1:] == 0.2)


def test_a_close_pass_raises_the_rotational_stiffness_by_the_bulks_reach():
    from pft.execute.compliance import clearance_rotational_stiffness
    kr = np.full((3, 3), LIMITS.kr_min)
    gap = np.array([np.inf, 0.1, 0.01])
    out = clearance_rotational_stiffness(kr, gap, 0.1, LIMITS)
    need = LIMITS.kr_max * SIGMA_STIFF_ROTATION * LIMITS.max_mahalanobis * 0.1 / 0.1
    assert np.allclose(out[0], LIMITS.kr_min) and np.allclose(out[1], need) and np.allclose(out[2], LIMITS.kr_max)
    assert np.array_equal(clearance_rotational_stiffness(kr, gap, 0.0, LIMITS), kr)   # the point alone cannot turn


def test_the_arm_is_stiff_where_it_passes_an_obstacle_and_as_compliant_as_the_tube_away_from_it():
    from pft.execute import Obstacle
    from pft.execute.compliance import CLEARANCE_HOLD
    ball = tube("ball_to_bin")
    free = plan_execution(ball, rate_hz=100.0)
    k = int(np.argmax(np.linalg.eigvalsh(free.cov)[:, 0]))     # where the tube is widest
    sphere = Obstacle.of(free.p[k] + [0.0, 0.0, 0.08], 0.02)
    ex = plan_execution(ball, rate_hz=100.0, obstacles=[sphere])
    stiff, plain = np.linalg.eigvalsh(ex.stiffness)[:, 0], np.linalg.eigvalsh(free.stiffness)[:, 0]
    assert stiff[k] > 1.5 * plain[k] and np.all(stiff >= plain - 1e-6)
    gap = sphere.distance(ex.p)[0]
    far = np.flatnonzero(gap > 0.3)
    assert len(far) and np.all(stiff[far] <= 1.15 * plain[far])   # a gap of 30 cm asks for little
    assert np.all(ex.rotational_stiffness >= free.rotational_stiffness - 1e-9)
    assert CLEARANCE_HOLD > 0
