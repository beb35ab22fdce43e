"""The motion's onset (pft.onset): detection on synthetic streams, the tube's clock per demonstration, and a
late-starting execution whose n* stays at the start until the hand leaves it."""

from __future__ import annotations

import numpy as np
import pytest

from pft import Recognizer, TaskLibrary, Trajectory, onset
from pft.geometry import axis_angle

DT = 0.02
SIGMA = 1e-3   # metres of white sensor noise per coordinate


def _path(n: int, shape: str) -> np.ndarray:
    """Positions (n, 3) of a smooth motion of 0.3 m: ``line`` or ``arc``."""
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, n))
    if shape == "line":
        return np.column_stack([0.3 * s, 0.1 * s, np.zeros(n)])
    return np.column_stack([0.15 * np.sin(np.pi * s), 0.3 * s, 0.05 * s])


def _stream(rng, wait: float, shape: str = "line", n_move: int = 100, sigma: float = SIGMA,
            D: dict | None = None, Q: np.ndarray | None = None) -> Trajectory:
    """Still for ``wait`` seconds at the start, then the motion, with white noise of ``sigma`` m."""
    n_wait = int(round(wait / DT))
    P = np.vstack([np.zeros((n_wait, 3)), _path(n_move, shape)]) + rng.normal(0, sigma, (n_wait + n_move, 3))
    t = np.arange(len(P)) * DT
    return Trajectory.from_arrays(t, P[:, None, :], None if Q is None else Q[:, None, :], D=D)


def _tracked(traj: Trajectory, r: np.ndarray, orientation: bool, n_c: int = 0) -> tuple[float | None, list]:
    """The live tracker over ``traj``: its onset and its clock per sample."""
    tr = onset.Tracker(r, orientation, n_c)
    clocks = []
    for i in range(len(traj)):
        s = traj.state(i)
        values = np.array([*(s.C[c] for c in sorted(s.C)), *(s.D[c] for c in sorted(s.D))], dtype=float)
        left = tr.onset is None and tr.left(s.P[0], s.Q[0], values)
        clocks.append(tr.clock(float(s.t), left))
        tr.record(float(s.t), left, s.P[0], s.Q[0], values)
    return tr.onset, clocks


def test_sensor_noise_recovers_white_noise_on_a_moving_stream():
    rng = np.random.default_rng(1)
    for sigma in (5e-4, 1e-3, 3e-3):
        demos = [_stream(rng, 0.5, sigma=sigma) for _ in range(5)]
        est = onset.sensor_noise(demos, False, ())
        assert est.shape == (2,) and est[1] == 0.0
        assert est[0] == pytest.approx(sigma, rel=0.15)
    smooth = [_stream(rng, 0.5, sigma=0.0)]
    assert onset.sensor_noise(smooth, False, ())[0] < 1e-5


def test_noise_alone_never_starts_the_clock():
    rng = np.random.default_rng(2)
    noise = np.array([SIGMA, 0.0])
    r = onset.radii(noise, 3)
    assert 5 * SIGMA < r[0] < 10 * SIGMA
    for _ in range(20):
        still = _stream(rng, 4.0, n_move=0)
        assert onset.onset_time(still, noise, False, ()) == 0.0   # never leaves: from its first sample
        assert np.array_equal(onset.clock(still, noise, False, ()), still.t)
        seen, clocks = _tracked(still, r, False)
        assert seen is None and not any(clocks)   # live: the clock stays 0


def test_late_start_found_offline_and_live_alike():
    rng = np.random.default_rng(3)
    noise = np.array([SIGMA, 0.0])
    r = onset.radii(noise, 3)
    for wait in (0.0, 0.5, 1.0, 2.0):
        traj = _stream(rng, wait)
        t_on = onset.onset_time(traj, noise, False, ())
        assert wait - DT <= t_on <= wait + 0.25   # left by r (8 mm of a 0.3 m motion) within its first quarter s
        seen, clocks = _tracked(traj, r, False)
        assert seen == t_on
        assert np.allclose(clocks, onset.clock(traj, noise, False, ()))
        assert all(c == 0.0 for c, t in zip(clocks, traj.t) if t <= t_on)


def test_an_immediate_noise_free_motion_keeps_its_clock():
    traj = _stream(np.random.default_rng(4), 0.0, sigma=0.0)
    noise = onset.sensor_noise([traj], False, ())
    # the smooth start's own curvature reads as a little noise: the clock may start a sample or two late
    shift = traj.t - onset.clock(traj, noise, False, ())
    assert np.allclose(shift[2:], shift[-1]) and shift[-1] <= 2 * DT + 1e-12


def test_a_wrist_tilt_and_a_gripper_start_the_clock():
    rng = np.random.default_rng(5)
    n = 150
    angle = np.concatenate([np.zeros(50), np.linspace(0.0, 0.8, 100)])
    Q = axis_angle(np.array([0.0, 1.0, 0.0]), angle)
    Q = Q * np.where(np.arange(n) % 2, -1.0, 1.0)[:, None]   # q and −q: the same rotation
    tilt = Trajectory.from_arrays(np.arange(n) * DT, rng.normal(0, SIGMA, (n, 1, 3)), Q[:, None, :])
    noise = np.array([SIGMA, 1e-3])
    t_on = onset.onset_time(tilt, noise, True, ())
    assert 49 * DT <= t_on <= 60 * DT
    assert onset.onset_time(tilt, noise, False, ()) == 0.0   # position alone: never left
    assert _tracked(tilt, onset.radii(noise, 3), True)[0] == t_on
    grip = np.concatenate([np.zeros(70), np.ones(80)])
    gripper = Trajectory.from_arrays(np.arange(n) * DT, rng.normal(0, SIGMA, (n, 1, 3)), D={"grip": grip})
    assert onset.onset_time(gripper, noise[:1].repeat(2), False, ()) == pytest.approx(69 * DT)
    assert _tracked(gripper, onset.radii(noise, 3), False)[0] == pytest.approx(69 * DT)


def test_noise_is_checked_and_scaled_with_the_tube():
    with pytest.raises(ValueError, match="onset_noise"):
        onset.checked_noise([1e-3, -1.0], 0)
    with pytest.raises(ValueError, match="onset_noise"):
        onset.checked_noise([1e-3, 0.0], 1)
    assert onset.mapped_noise(np.array([1e-3, 2e-3]), 2.0 * np.eye(3))[0] == pytest.approx(2e-3)


def _library(rng, waits: dict[str, list[float]]) -> TaskLibrary:
    lib = TaskLibrary()
    for label, shape in (("line", "line"), ("arc", "arc")):
        demos = [_stream(rng, w, shape) for w in waits[label]]
        lib.learn_activity(label, demos, n_envs=1, rng=0, calibrate=False)
    return lib


def test_tube_times_count_from_each_demonstrations_onset():
    rng = np.random.default_rng(6)
    waits = [0.1, 0.3, 0.6, 0.9, 1.2]
    lib = _library(rng, {"line": waits, "arc": waits})
    tube = lib["line"].tubes[0]
    assert tube.onset_noise[0] == pytest.approx(SIGMA, rel=0.2)
    motion = 100 * DT
    # the demos' waits (spread 0.43 s) are gone from the tube's time: it lasts the motion, alike in each
    assert motion - 0.3 < tube.duration <= motion   # main: motion + the mean wait, 2.6 s
    assert tube.time_std[-1] < 0.1
    assert tube.time_mean[0] < 0.05


def test_late_start_keeps_n_star_at_the_start_until_onset():
    rng = np.random.default_rng(7)
    lib = _library(rng, {"line": [0.2, 0.3, 0.4, 0.3, 0.2], "arc": [0.2, 0.4, 0.3, 0.2, 0.3]})
    test = _stream(rng, 1.5, "arc")
    rec = Recognizer(lib, test.initial_state())
    t_on = onset.onset_time(test, rec.tubes["arc"].onset_noise, False, ())
    assert t_on >= 1.5 - DT
    results = list(rec.run(test))
    before = [r for r, t in zip(results, test.t) if t <= t_on]
    assert before and all(r.t == 0.0 for r in before)
    i = rec.labels.index("arc")
    tube = rec.tubes["arc"]
    # the start: the tube's steps near step 0, where the demos' still samples and their first motion
    # within the onset radius went (the velocity channels' noise moves n* among them)
    near = np.linalg.norm(tube.mean[:, :3] - tube.mean[0, :3], axis=1) < 2 * onset.radii(tube.onset_noise, 3)[0]
    assert near[:int(np.argmin(near))].sum() < 0.3 * tube.n_steps
    assert all(near[int(r.n_star[i])] and int(r.n_star[i]) < np.argmin(near) for r in before)
    after = [r for r, t in zip(results, test.t) if t > t_on]
    assert after[0].t == pytest.approx(DT)
    assert results[-1].best == "arc"
