import numpy as np
import pytest

from pft import TaskLibrary, Trajectory
from pft.sensor_noise import velocity_noise
from pft.tube import POSITION_FLOOR, FlowTube, backward_velocity, regularize

DT = 0.02   # s, the world3d generator's sample period


def _circle(n: int, radius: float = 0.1, seconds: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth horizontal circle (n, 3) in metres and its sample times."""
    t = np.arange(n) * DT
    phi = 2 * np.pi * t / seconds
    return np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.zeros(n)]), t


@pytest.mark.parametrize("sigma", [0.0005, 0.001, 0.003])
def test_white_position_noise_gives_two_sigma_squared_over_dt_squared(sigma):
    rng = np.random.default_rng(3)
    velocities = []
    for _ in range(5):
        P, t = _circle(200)
        velocities.append(backward_velocity(P + rng.normal(0.0, sigma, P.shape), t))
    assert velocity_noise(velocities) == pytest.approx(2 * sigma ** 2 / DT ** 2, rel=0.1)


def test_smooth_noise_free_motion_stays_under_the_position_floor():
    P, t = _circle(200)   # extent 0.2 m; its acceleration × Δt is all the estimate sees
    assert velocity_noise([backward_velocity(P, t)]) < 0.25 * (POSITION_FLOOR * 0.2) ** 2
    line = np.column_stack([np.linspace(0, 0.3, 50), np.zeros(50), np.zeros(50)])
    assert velocity_noise([backward_velocity(line, np.arange(50) * DT)]) == pytest.approx(0.0, abs=1e-20)


def test_a_few_bursts_of_acceleration_do_not_raise_the_estimate():
    rng = np.random.default_rng(4)
    P, t = _circle(300)
    P = P + rng.normal(0.0, 0.001, P.shape)
    jerked = P.copy()
    jerked[::60] += 0.02   # a 2 cm jump every 60 samples
    clean, bursts = velocity_noise([backward_velocity(P, t)]), velocity_noise([backward_velocity(jerked, t)])
    assert bursts == pytest.approx(clean, rel=0.15)


def test_too_few_samples_give_zero_and_non_finite_ones_are_refused():
    assert velocity_noise([]) == 0.0
    assert velocity_noise([np.zeros((2, 3))]) == 0.0
    bad = np.zeros((5, 3))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="velocities"):
        velocity_noise([bad])


def test_the_velocity_floor_is_the_larger_of_the_position_floor_and_the_sensor_noise():
    cov = np.zeros((2, 6, 6))
    extent = 0.2
    position_floor = (POSITION_FLOOR * extent) ** 2
    out = regularize(cov, 3, extent, has_velocity=True, velocity_noise=4 * position_floor)
    diag = np.diagonal(out, axis1=1, axis2=2)
    np.testing.assert_allclose(diag[:, :3], position_floor)      # positions keep their own floor
    np.testing.assert_allclose(diag[:, 3:], 4 * position_floor)   # velocities are floored at the noise
    low = regularize(cov, 3, extent, has_velocity=True, velocity_noise=0.25 * position_floor)
    np.testing.assert_allclose(np.diagonal(low, axis1=1, axis2=2), position_floor)


def test_from_moments_refuses_a_bad_velocity_noise():
    mean = np.zeros((3, 6))
    mean[:, 0] = [0.0, 0.1, 0.2]
    for bad in (-1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="velocity_noise"):
            FlowTube.from_moments(mean, np.zeros((3, 6, 6)), [0.0, 0.5, 1.0], np.zeros(3), n_dims=3,
                                  has_orientation=False, has_velocity=True, velocity_noise=bad)


def test_learned_tubes_do_not_claim_velocities_finer_than_one_noisy_sample():
    rng = np.random.default_rng(5)
    sigma = 0.001
    demos = []
    for _ in range(5):
        P, t = _circle(150 + int(rng.integers(0, 30)), seconds=6.0)
        P = P + rng.normal(0.0, 0.01, 3) + rng.normal(0.0, sigma, P.shape)
        demos.append(Trajectory.from_arrays(t, P[:, None, :], np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1, 1)),
                                            names=["effector"]))
    lib = TaskLibrary()
    lib.learn_activity("circle", demos, rng=0, n_envs=2, calibrate=False)
    tube = lib.tubes_from_here(demos[0].initial_state())["circle"]
    velocity_var = np.diagonal(tube.cov, axis1=1, axis2=2)[:, 3:6]
    # the floor's own eigen-clamp can only widen, so every step is at least the sensor's share
    assert np.all(velocity_var >= 0.8 * 2 * sigma ** 2 / DT ** 2)


def test_the_estimate_is_the_same_in_a_turned_scene():
    rng = np.random.default_rng(5)
    P, t = _circle(200)
    P = P + rng.normal(0.0, 0.001, P.shape) + np.outer(t, [0.05, 0.0, 0.02])   # a drift along x
    c, s = np.cos(0.7), np.sin(0.7)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    v = backward_velocity(P, t)
    assert velocity_noise([v @ turn.T]) == pytest.approx(velocity_noise([v]), rel=1e-12)
