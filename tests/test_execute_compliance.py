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
