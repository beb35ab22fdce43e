import numpy as np
import pytest

from pft import FlowTube, Recognizer, TaskLibrary, Trajectory
from pft.channels import PSEUDOCOUNT, DiscreteChannel
from pft.geometry import axis_angle, qcanonical, qcontinuous, qmul
from pft.tube import (CHANNEL_FLOOR, MIN_EXTENT, ORIENTATION_FLOOR, POSITION_FLOOR, TIME_FLOOR, dtw_mean, regularize, transform,
                      tube_from_aligned)


def line_tube(n=3, cov=None, time_std=None, **kw):
    """A 2-D tube along x from 0 to n−1 (extent n−1), one step per second."""
    mean = np.zeros((n, 2))
    mean[:, 0] = np.arange(n)
    cov = np.zeros((n, 2, 2)) if cov is None else cov
    time_std = np.zeros(n) if time_std is None else time_std
    return FlowTube.from_moments(mean, cov, np.arange(n, dtype=float), time_std, n_dims=2,
                                 has_orientation=False, **kw)


def pose_tube(n=4):
    """A 3-D tube with orientation (7 channels): along z, turning about z."""
    q = axis_angle(np.tile([0.0, 0.0, 1.0], (n, 1)), np.linspace(0.0, 1.0, n))
    mean = np.hstack([np.column_stack([np.zeros(n), np.zeros(n), np.linspace(0, 2, n)]), q])
    return FlowTube.from_moments(mean, np.zeros((n, 7, 7)), np.linspace(0, 3, n), np.zeros(n), n_dims=3,
                                 has_orientation=True, n_demos=3)


# -- regularization floor ---------------------------------------------------------------------------

def test_zero_covariance_is_clamped_to_the_documented_floor():
    tube = line_tube(n=3)  # extent 2 → position std floor 0.05 · 2 = 0.1
    floor = (POSITION_FLOOR * 2.0) ** 2
    np.testing.assert_allclose(tube.cov, np.broadcast_to(np.eye(2) * floor, (3, 2, 2)), rtol=1e-12)
    np.testing.assert_allclose(tube.time_std, TIME_FLOOR * 2.0)  # duration 2 s
    # G = −log(2π) − log σ² for a 2-D isotropic Gaussian, the peak log density
    np.testing.assert_allclose(tube.log_norm, -np.log(2 * np.pi) - np.log(floor), rtol=1e-12)
    np.testing.assert_allclose(tube.log_density(tube.mean), tube.log_norm, rtol=1e-12)


def test_orientation_channels_get_their_own_floor():
    tube = pose_tube()
    diag = np.diagonal(tube.cov, axis1=1, axis2=2)
    np.testing.assert_allclose(diag[:, :3], (POSITION_FLOOR * 2.0) ** 2, rtol=1e-12)
    np.testing.assert_allclose(diag[:, 3:], ORIENTATION_FLOOR ** 2, rtol=1e-12)
    np.testing.assert_allclose(tube.cov - np.diag(diag[0])[None], 0.0, atol=1e-15)


def test_a_motion_that_does_not_move_uses_the_minimum_extent():
    tube = FlowTube.from_moments(np.ones((2, 2)), np.zeros((2, 2, 2)), [0.0, 0.0], [0.0, 0.0],
                                 n_dims=2, has_orientation=False)
    np.testing.assert_allclose(tube.cov[0], np.eye(2) * (POSITION_FLOOR * MIN_EXTENT) ** 2)
    assert np.all(np.isfinite(tube.log_norm)) and np.all(tube.time_std > 0)


def test_clamp_keeps_wide_directions_and_large_covariances():
    u = np.array([1.0, 1.0]) / np.sqrt(2)
    wide = 4.0 * np.outer(u, u)  # variance 4 along the diagonal, 0 across
    out = regularize(wide[None], 2, extent=2.0)[0]
    floor = (POSITION_FLOOR * 2.0) ** 2
    assert u @ out @ u == pytest.approx(4.0)
    v = np.array([1.0, -1.0]) / np.sqrt(2)
    assert v @ out @ v == pytest.approx(floor)
    big = np.array([[[2.0, 0.3], [0.3, 1.0]]])
    np.testing.assert_allclose(regularize(big, 2, extent=2.0), big, rtol=1e-12)
    cov7 = np.diag([1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.4])[None]
    np.testing.assert_allclose(regularize(cov7, 3, extent=1.0), cov7, rtol=1e-12)
    asym = np.array([[[1.0, 0.2], [0.0, 1.0]]])
    np.testing.assert_allclose(regularize(asym, 2, extent=1.0), [[[1.0, 0.1], [0.1, 1.0]]], rtol=1e-12)


def test_precomputed_inverse_normalizer_and_whitening():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 7, 7))
    cov = A @ np.swapaxes(A, 1, 2) + np.eye(7)
    mean = np.hstack([rng.normal(size=(5, 3)), np.tile([1.0, 0, 0, 0], (5, 1))])
    tube = FlowTube.from_moments(mean, cov, np.arange(5.0), np.ones(5), n_dims=3, has_orientation=True)
    assert tube.inv.shape == tube.whiten.shape == tube.cov.shape == (5, 7, 7)
    assert tube.log_norm.shape == tube.time_mean.shape == tube.time_std.shape == (5,)
    np.testing.assert_allclose(tube.inv @ tube.cov, np.broadcast_to(np.eye(7), (5, 7, 7)), atol=1e-9)
    np.testing.assert_allclose(np.swapaxes(tube.whiten, 1, 2) @ tube.whiten, tube.inv, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(tube.log_norm,
                               -0.5 * (7 * np.log(2 * np.pi) + np.linalg.slogdet(tube.cov)[1]), rtol=1e-12)
    x = mean + rng.normal(size=(5, 7))
    delta = x - mean
    want = tube.log_norm - 0.5 * np.einsum("ni,nij,nj->n", delta, tube.inv, delta)
    np.testing.assert_allclose(tube.log_density(x), want, rtol=1e-12)
    assert tube.log_density(x).shape == (5,)


def test_properties_shapes_and_read_only():
    tube = pose_tube(n=4)
    assert (tube.n_steps, tube.n_channels, tube.n_dims, tube.has_orientation, tube.n_demos) == (4, 7, 3, True, 3)
    assert tube.mean.shape == (4, 7) and tube.positions.shape == (4, 3)
    assert tube.orientations.shape == (4, 4)
    np.testing.assert_allclose(np.linalg.norm(tube.orientations, axis=1), 1.0)
    assert tube.duration == 3.0
    assert line_tube().orientations is None
    assert repr(line_tube()).startswith("FlowTube(n_steps=3, n_channels=2, n_dims=2, has_orientation=False")
    for arr in (tube.mean, tube.cov, tube.inv, tube.log_norm, tube.whiten, tube.time_mean, tube.time_std):
        assert not arr.flags.writeable


def test_array_round_trip_is_exact():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 2, 2))
    cov = A @ np.swapaxes(A, 1, 2)
    tube = line_tube(n=4, cov=cov, time_std=rng.uniform(0.5, 1.0, 4), n_demos=5)
    d = tube.to_arrays()
    assert set(d) == {"mean", "cov", "time_mean", "time_std", "n_dims", "has_orientation", "n_demos", "has_velocity",
                      "continuous", "discrete", "channel_range"}
    back = FlowTube.from_arrays(d)
    for name in ("mean", "cov", "inv", "log_norm", "whiten", "time_mean", "time_std"):
        assert np.array_equal(getattr(back, name), getattr(tube, name)), name
    assert (back.n_dims, back.has_orientation, back.n_demos) == (2, False, 5)
    with pytest.raises(ValueError, match=r"flow tube: missing fields \['cov', 'time_std'\]"):
        FlowTube.from_arrays({k: v for k, v in d.items() if k not in ("cov", "time_std")})


# -- validation ---------------------------------------------------------------------------------

def _args(n=3, d=2):
    return dict(mean=np.zeros((n, d)), cov=np.broadcast_to(np.eye(d), (n, d, d)), time_mean=np.arange(n, dtype=float),
                time_std=np.ones(n))


@pytest.mark.parametrize("change, kw, match", [
    (dict(mean=np.zeros(3)), {}, r"mean: expected shape \(n_steps, n_channels\), got \(3,\)"),
    (dict(mean=np.zeros((0, 2)), cov=np.zeros((0, 2, 2)), time_mean=[], time_std=[]), {},
     r"mean: expected shape \(n_steps, n_channels\), got \(0, 2\)"),
    ({}, dict(n_dims=4), r"n_dims: expected 2 or 3, got 4"),
    (dict(mean=np.zeros((3, 3))), {}, r"mean: expected 2 channels for n_dims=2, has_velocity=False, has_orientation=False, got 3"),
    ({}, dict(has_orientation=True), r"mean: expected 6 channels for n_dims=2, has_velocity=False, has_orientation=True, got 2"),
    (dict(cov=np.zeros((3, 2))), {}, r"cov: expected shape \(3, 2, 2\), got \(3, 2\)"),
    (dict(cov=np.zeros((2, 2, 2))), {}, r"cov: expected shape \(3, 2, 2\), got \(2, 2, 2\)"),
    (dict(time_mean=np.zeros(2)), {}, r"time_mean: expected shape \(3,\), got \(2,\)"),
    (dict(time_std=np.zeros((3, 1))), {}, r"time_std: expected shape \(3,\), got \(3, 1\)"),
    (dict(mean=np.full((3, 2), np.nan)), {}, r"mean: values must be finite; entry \(0, 0\)"),
    (dict(cov=np.full((3, 2, 2), np.inf)), {}, r"cov: values must be finite"),
    (dict(time_mean=[0.0, np.nan, 1.0]), {}, r"time_mean: values must be finite"),
    (dict(time_std=[0.0, 1.0, np.inf]), {}, r"time_std: values must be finite"),
    # already-regularized input is taken as is, so it must be usable
    (dict(time_std=[1.0, 0.0, 1.0]), dict(regularized=True), r"time_std: standard deviations must be positive"),
    (dict(cov=np.broadcast_to([[1.0, 2.0], [2.0, 1.0]], (3, 2, 2))), dict(regularized=True),
     r"cov: covariances must be symmetric positive definite"),
    (dict(cov=np.zeros((3, 2, 2))), dict(regularized=True), r"cov: covariances must be symmetric positive definite"),
])
def test_from_moments_rejects_bad_input_naming_the_field(change, kw, match):
    args = _args() | change
    with pytest.raises(ValueError, match=match):
        FlowTube.from_moments(**args, **({"n_dims": 2, "has_orientation": False} | kw))


def test_from_moments_rejects_non_numeric_input():
    with pytest.raises(TypeError, match="cov: expected a numeric array"):
        FlowTube.from_moments(np.zeros((3, 2)), "cov", np.arange(3.0), np.ones(3), n_dims=2, has_orientation=False)


# -- building tubes from demonstrations (Alg. 4.3) ---------------------------------------------------

def test_identical_demos_give_the_demo_as_mean_and_finite_log_densities():
    seq = np.column_stack([np.linspace(0, 4, 12), np.sin(np.linspace(0, 3, 12))])
    t = np.linspace(0.0, 1.1, 12)
    mean, aligned, aligned_t = dtw_mean([seq] * 4, [t] * 4, length=12)
    assert mean.shape == (12, 2) and aligned.shape == (4, 12, 2) and aligned_t.shape == (4, 12)
    np.testing.assert_allclose(mean, seq, atol=1e-12)
    np.testing.assert_allclose(aligned, np.broadcast_to(seq, (4, 12, 2)), atol=1e-12)
    np.testing.assert_allclose(aligned_t, np.broadcast_to(t, (4, 12)), atol=1e-12)
    tube = tube_from_aligned(aligned, aligned_t, n_dims=2, has_orientation=False)
    assert tube.n_demos == 4 and tube.n_steps == 12
    # the raw covariance is exactly zero: only the floor makes the tube usable
    floor = (POSITION_FLOOR * np.hypot(4.0, np.sin(3.0))) ** 2   # the extent: first to last point
    np.testing.assert_allclose(tube.cov, np.broadcast_to(np.eye(2) * floor, (12, 2, 2)), rtol=1e-9)
    np.testing.assert_allclose(tube.time_std, TIME_FLOOR * 1.1)
    for x in (seq, seq + 1.0, seq + 100.0):
        ll = tube.log_density(x)
        assert ll.shape == (12,) and np.all(np.isfinite(ll))
    assert np.all(tube.log_density(seq) > tube.log_density(seq + 1.0))


def test_dtw_mean_of_time_warped_copies():
    # the same path sampled at different speeds: the mean stays on the path, every step gets a sample
    base = lambda s: np.column_stack([s, s**2])  # noqa: E731
    seqs = [base(np.linspace(0, 1, n) ** p) for n, p in ((10, 1.0), (14, 1.5), (8, 0.7))]
    times = [np.linspace(0, 1, len(s)) for s in seqs]
    mean, aligned, aligned_t = dtw_mean(seqs, times, length=11)
    assert mean.shape == (11, 2) and aligned.shape == (3, 11, 2) and aligned_t.shape == (3, 11)
    np.testing.assert_allclose(mean[:, 1], mean[:, 0] ** 2, atol=0.06)
    np.testing.assert_allclose(mean[[0, -1]], [[0.0, 0.0], [1.0, 1.0]], atol=1e-12)
    assert np.all(np.diff(aligned_t, axis=1) >= 0)  # aligned times stay ordered
    np.testing.assert_allclose(aligned_t[:, [0, -1]], [[0.0, 1.0]] * 3)
    fast_mean, _, _ = dtw_mean(seqs, times, length=11, method="fast", radius=1)
    assert fast_mean.shape == (11, 2)


def test_tube_from_aligned_covariance_by_hand():
    # three demos, two steps; at step 1 the x values are 0, 1, 2 → mean 1, sample variance 1
    aligned = np.array([[[0.0, 0.0], [0.0, 5.0]], [[0.0, 0.0], [1.0, 5.0]], [[0.0, 0.0], [2.0, 5.0]]])
    aligned_t = np.array([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]])
    tube = tube_from_aligned(aligned, aligned_t, n_dims=2, has_orientation=False)
    np.testing.assert_allclose(tube.mean, [[0.0, 0.0], [1.0, 5.0]])
    floor = (POSITION_FLOOR * np.sqrt(26.0)) ** 2  # extent of the mean positions: (0, 0) to (1, 5)
    np.testing.assert_allclose(tube.cov[1], [[1.0, 0.0], [0.0, floor]], rtol=1e-12)
    np.testing.assert_allclose(tube.time_mean, [0.0, 2.0])
    np.testing.assert_allclose(tube.time_std, [TIME_FLOOR * 2.0, 1.0])


def test_transform_maps_means_affinely_and_covariances_as_a_sandwich():
    tube = line_tube(n=3)
    b = np.array([[10.0, -1.0]])
    shifted = transform(tube, np.eye(2)[None], b)
    np.testing.assert_allclose(shifted.mean, tube.mean + b)
    np.testing.assert_array_equal(shifted.cov, tube.cov)
    np.testing.assert_array_equal(shifted.time_mean, tube.time_mean)
    R = np.array([[0.0, -2.0], [2.0, 0.0]])  # rotate 90° and scale 2
    turned = transform(tube, R[None], np.zeros((1, 2)))
    np.testing.assert_allclose(turned.positions, tube.mean @ R.T, atol=1e-15)
    np.testing.assert_allclose(turned.cov, R @ tube.cov @ R.T, rtol=1e-12)  # the floor scales with the motion
    assert turned.n_demos == tube.n_demos and turned.n_steps == 3
    per_step = transform(tube, np.broadcast_to(np.eye(2), (3, 2, 2)), np.arange(6.0).reshape(3, 2))
    np.testing.assert_allclose(per_step.mean, tube.mean + np.arange(6.0).reshape(3, 2))


def test_quaternion_tube_moments_are_sign_invariant():
    # four noisy copies of a reach with the tool down (a half turn about x, where w crosses 0), with
    # each sample's sign flipped at random as canonical (w ≥ 0) publishing does
    rng = np.random.default_rng(2)
    n = 15
    s = np.linspace(0.0, 1.0, n)
    base_q = axis_angle(np.tile([1.0, 0.0, 0.0], (n, 1)), np.pi + 0.3 * (s - 0.5))
    seqs, flipped = [], []
    for _ in range(4):
        noise = axis_angle(rng.normal(size=(n, 3)), np.deg2rad(0.5) * rng.standard_normal(n))
        q = qmul(noise, base_q)
        pos = np.column_stack([s, 0.5 * s, np.zeros(n)]) + 0.002 * rng.normal(size=(n, 3))
        seqs.append(np.hstack([pos, qcontinuous(q)]))
        flipped.append(np.hstack([pos, qcanonical(q)]))
    assert any(np.any(np.sum(f[1:, 3:] * f[:-1, 3:], axis=1) < 0) for f in flipped)   # signs do jump
    times = [np.linspace(0.0, 1.4, n)] * 4
    tubes = []
    for group in (seqs, flipped):
        _, aligned, aligned_t = dtw_mean(group, times, length=n, quaternion=3)
        tubes.append(tube_from_aligned(aligned, aligned_t, n_dims=3, has_orientation=True))
    ref, got = tubes
    q_ref, q_got = ref.orientations, got.orientations
    np.testing.assert_allclose(np.abs(np.sum(q_ref * q_got, axis=1)), 1.0, atol=1e-9)
    assert np.all(np.sum(q_got[1:] * q_got[:-1], axis=1) > 0)          # the tube's mean is sign-continuous
    sign = np.sign(np.sum(q_ref * q_got, axis=1))
    np.testing.assert_allclose(got.cov[:, 3:, 3:], ref.cov[:, 3:, 3:], atol=1e-12)
    np.testing.assert_allclose(got.cov[:, :3, 3:], ref.cov[:, :3, 3:] * sign[:, None, None], atol=1e-12)
    assert np.all(np.linalg.eigvalsh(got.cov[:, 3:, 3:])[:, -1] < 2 * ORIENTATION_FLOOR ** 2)  # tight


# -- continuous and discrete channels ---------------------------------------------

def _channel_demos(n_demos=3, n=15):
    """Identical demos: a 2-D line, a force ramp (C) and a gripper closing halfway (D)."""
    t = np.linspace(0.0, 1.4, n)
    P = np.column_stack([np.linspace(0, 2, n), np.zeros(n)])[:, None, :]
    grip = (np.arange(n) >= n // 2).astype(int)
    return [Trajectory.from_arrays(t, P, C={"force": np.linspace(0, 5, n)}, D={"grip": grip})] * n_demos


def test_identical_demos_with_channels_give_finite_likelihoods():
    demos = _channel_demos()
    lib = TaskLibrary()
    lib.learn_activity("close", demos, n_envs=1, rng=0, velocity=False)
    tube = lib["close"].tubes[0]
    assert tube.continuous == ("force",) and [c.name for c in tube.discrete] == ["grip"]
    assert tube.n_channels == 3
    np.testing.assert_allclose(tube.channels[:, 0], np.linspace(0, 5, 15), atol=1e-9)
    # the force channel's variance is exactly zero: its floor is relative to its range (5)
    np.testing.assert_allclose(tube.cov[:, 2, 2], (CHANNEL_FLOOR * 5.0) ** 2, rtol=1e-9)
    grip = tube.discrete[0]
    np.testing.assert_array_equal(grip.values, [0, 1])
    p = np.exp(grip.log_prob)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    # K = 3 identical demos: the seen value gets (3 + α)/(3 + 3α), the others α/(3 + 3α)
    np.testing.assert_allclose(p[0], np.array([3 + PSEUDOCOUNT, PSEUDOCOUNT, PSEUDOCOUNT]) / (3 + 3 * PSEUDOCOUNT))
    np.testing.assert_allclose(p[-1], np.array([PSEUDOCOUNT, 3 + PSEUDOCOUNT, PSEUDOCOUNT]) / (3 + 3 * PSEUDOCOUNT))
    for other in (demos[0], demos[0].with_channels(D={"grip": 1 - demos[0].D["grip"]})):
        results = list(Recognizer(lib, other.initial_state()).run(other))
        assert all(np.isfinite(v) for r in results for v in r.loglik.values())


def test_array_round_trip_with_channels_and_without_pickle(tmp_path):
    lib = TaskLibrary()
    lib.learn_activity("close", _channel_demos(), n_envs=1, rng=0)
    tube = lib["close"].tubes[0]
    np.savez(tmp_path / "tube.npz", **{k: np.asarray(v) for k, v in tube.to_arrays().items()})
    with np.load(tmp_path / "tube.npz", allow_pickle=False) as f:
        back = FlowTube.from_arrays({k: (v.item() if v.ndim == 0 else v) for k, v in f.items()})
    for name in ("mean", "cov", "inv", "log_norm", "time_mean", "time_std"):
        assert np.array_equal(getattr(back, name), getattr(tube, name)), name
    assert back.continuous == ("force",)
    assert np.array_equal(back.discrete[0].values, tube.discrete[0].values)
    assert np.array_equal(back.discrete[0].log_prob, tube.discrete[0].log_prob)
    old = {k: v for k, v in line_tube().to_arrays().items() if k not in ("continuous", "discrete")}
    assert FlowTube.from_arrays(old).discrete == ()   # a file from before the channels still loads
    d = tube.to_arrays()
    del d["discrete_log_prob/grip"]
    with pytest.raises(ValueError, match=r"missing fields \['discrete_log_prob/grip'\]"):
        FlowTube.from_arrays(d)


def test_discrete_channel_validation_names_the_field():
    with pytest.raises(ValueError, match=r"discrete\['grip'\].values"):
        DiscreteChannel.checked("grip", [1, 0], np.log(np.full((2, 3), 1 / 3)), 2)
    with pytest.raises(ValueError, match=r"discrete\['grip'\].log_prob: expected shape \(2, 3\)"):
        DiscreteChannel.checked("grip", [0, 1], np.zeros((2, 2)), 2)
    with pytest.raises(ValueError, match=r"discrete\['grip'\].log_prob: expected finite"):
        DiscreteChannel.checked("grip", [0, 1], np.zeros((2, 3)), 2)


def test_transform_leaves_the_channels_unchanged():
    lib = TaskLibrary()
    lib.learn_activity("close", _channel_demos(), n_envs=1, rng=0, velocity=False)
    tube = lib["close"].tubes[0]
    A = np.array([[[0.0, -2.0], [2.0, 0.0]]])     # the pose channels only: rotate and scale
    moved = transform(tube, A, np.array([[1.0, 3.0]]))
    np.testing.assert_allclose(moved.positions, tube.positions @ A[0].T + [1.0, 3.0], atol=1e-12)
    np.testing.assert_array_equal(moved.channels, tube.channels)
    np.testing.assert_allclose(moved.cov[:, 2, 2], tube.cov[:, 2, 2], rtol=1e-12)
    assert moved.continuous == tube.continuous and moved.discrete is tube.discrete


def _force_demos(unit):
    """Demos on a 2-D line, each warped in time, with a force bump (range ≈ 50 N, in N / ``unit``)
    whose timing disagrees with the position's: unscaled, a force in N would align on the bump."""
    demos = []
    for k, (warp, bump) in enumerate(((1.0, 0.3), (1.6, 0.7), (0.7, 0.5))):
        n = 25 + 3 * k
        s = np.linspace(0, 1, n)
        P = np.column_stack([2.0 * s ** warp, 0.1 * np.sin(3 * s)])[:, None, :]
        force = 50.0 * np.exp(-0.5 * ((s - bump) / 0.08) ** 2) + 0.1 * k
        demos.append(Trajectory.from_arrays(np.linspace(0, 2.0, n), P, C={"force": force / unit}))
    return demos


def test_force_in_newtons_or_kilonewtons_gives_the_same_alignment():
    from pft import channels
    tubes = {}
    for unit in (1.0, 1000.0):
        demos = _force_demos(unit)
        seqs = [np.hstack([d.P[:, 0], d.C["force"][:, None]]) for d in demos]
        scale = channels.alignment_scale(seqs, 2, slice(2, 3))
        np.testing.assert_allclose(scale[:2], 1.0)
        _, aligned, _ = dtw_mean(seqs, [d.t for d in demos], length=25, scale=scale)
        _, raw, _ = dtw_mean(seqs, [d.t for d in demos], length=25)
        tubes[unit] = aligned, raw
        lib = TaskLibrary()
        lib.learn_activity("press", demos, n_envs=1, rng=0, velocity=False)
        tubes[unit, "lib"] = lib["press"].tubes[0]
    (n_al, n_raw), (k_al, k_raw) = tubes[1.0], tubes[1000.0]
    np.testing.assert_allclose(k_al[..., :2], n_al[..., :2], atol=1e-12)        # the same paths
    np.testing.assert_allclose(1000.0 * k_al[..., 2], n_al[..., 2], rtol=1e-12)
    assert np.max(np.abs(k_raw[..., :2] - n_raw[..., :2])) > 0.05                  # raw units: they differ
    n_tube, k_tube = tubes[1.0, "lib"], tubes[1000.0, "lib"]
    np.testing.assert_allclose(k_tube.positions, n_tube.positions, atol=1e-12)
    np.testing.assert_allclose(1000.0 * k_tube.channels, n_tube.channels, rtol=1e-9)
    np.testing.assert_allclose(k_tube.channel_scale, 1000.0 * n_tube.channel_scale, rtol=1e-12)
    # the tube's factor: its force range across the aligned demos weighs w, the discrete mismatch weight
    assert n_tube.channel_scale[0] * n_tube.channel_range[0] == pytest.approx(n_tube.discrete_weight, rel=1e-12)


def test_channel_range_is_kept_through_arrays_and_transform_and_validated():
    lib = TaskLibrary()
    lib.learn_activity("close", _channel_demos(), n_envs=1, rng=0, velocity=False)
    tube = lib["close"].tubes[0]
    np.testing.assert_allclose(tube.channel_range, [5.0])
    assert np.array_equal(FlowTube.from_arrays(tube.to_arrays()).channel_range, tube.channel_range)
    old = {k: v for k, v in tube.to_arrays().items() if k != "channel_range"}
    np.testing.assert_allclose(FlowTube.from_arrays(old).channel_range, np.ptp(tube.channels, axis=0))
    moved = transform(tube, np.array([[[2.0, 0.0], [0.0, 2.0]]]), np.zeros((1, 2)))
    assert np.array_equal(moved.channel_range, tube.channel_range)
    np.testing.assert_allclose(moved.channel_scale, 2.0 * tube.channel_scale)   # a fraction of the motion
    for bad, match in (([1.0, 2.0], r"channel_range: expected shape \(1,\)"), ([-1.0], "non-negative"),
                       ([np.nan], "channel_range: values must be finite")):
        with pytest.raises(ValueError, match=match):
            FlowTube.from_arrays({**tube.to_arrays(), "channel_range": np.array(bad)})


def test_extent_is_the_diameter_of_the_mean_positions_computed_once():
    from pft.channels import extent_weight
    from pft.geometry import diameter
    rng = np.random.default_rng(21)
    mean = np.cumsum(rng.normal(size=(30, 3)), axis=0)
    tube = FlowTube.from_moments(mean, np.broadcast_to(np.eye(3), (30, 3, 3)), np.arange(30.0), np.ones(30),
                                 n_dims=3, has_orientation=False)
    assert tube.extent == diameter(mean)
    assert "extent" in vars(tube)   # cached on the tube: every recognizer built on it reads it
    assert tube.discrete_weight == extent_weight(diameter(mean))


def test_a_transformed_tube_carries_its_extent_when_the_positions_map_is_a_similarity():
    from pft.geometry import diameter, rotation_2d
    rng = np.random.default_rng(22)
    mean = np.cumsum(rng.normal(size=(25, 2)), axis=0)
    tube = FlowTube.from_moments(mean, np.broadcast_to(np.eye(2), (25, 2, 2)), np.arange(25.0), np.ones(25),
                                 n_dims=2, has_orientation=False)
    tube.extent   # cached on the source
    similar = transform(tube, (2.5 * rotation_2d(0.7))[None], np.array([[1.0, -3.0]]))
    assert "extent" in vars(similar)
    assert similar.extent == pytest.approx(diameter(similar.positions), rel=1e-12)
    sheared = transform(tube, np.array([[[2.0, 0.5], [0.0, 1.0]]]), np.zeros((1, 2)))
    assert "extent" not in vars(sheared) and sheared.extent == diameter(sheared.positions)
