import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pft.dtw import accumulate, align, backtrack, dtw, fastdtw


def reference_dtw(x, y, lo=None, hi=None):
    """O(mn) Python DTW straight from the thesis' recurrence (inf border), cells outside [lo[i], hi[i]) barred."""
    x = np.asarray(x, float).reshape(len(x), -1)
    y = np.asarray(y, float).reshape(len(y), -1)
    m, n = len(x), len(y)
    C = np.full((m + 1, n + 1), np.inf)
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            if lo is not None and not lo[i - 1] <= j - 1 < hi[i - 1]:
                continue
            c = float(np.linalg.norm(x[i - 1] - y[j - 1]))
            C[i, j] = c if i == j == 1 else c + min(C[i - 1, j - 1], C[i - 1, j], C[i, j - 1])
    return C[m, n]


def check_alignment(x, y, cost, path, exact=None):
    """``path`` is a warping path of ``x`` against ``y`` ((p, 2) ints from (0, 0) to (m−1, n−1) in
    steps (1,0), (0,1), (1,1)) whose local costs sum to ``cost``, and ``cost`` is at least ``exact``."""
    x = np.asarray(x, float).reshape(len(x), -1)
    y = np.asarray(y, float).reshape(len(y), -1)
    m, n = len(x), len(y)
    assert path.ndim == 2 and path.shape[1] == 2 and path.dtype.kind == "i"
    assert max(m, n) <= path.shape[0] <= m + n - 1
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (m - 1, n - 1)
    assert {tuple(s) for s in np.diff(path, axis=0)} <= {(1, 0), (0, 1), (1, 1)}
    assert np.linalg.norm(x[path[:, 0]] - y[path[:, 1]], axis=1).sum() == pytest.approx(cost, rel=1e-12, abs=1e-12)
    if exact is not None:
        assert cost >= exact - 1e-9


# both kernels: the numba one (where numba is installed) and the numpy reference
KERNELS = [pytest.param(True, id="compiled"), pytest.param(False, id="numpy")]


# -- hand-computed cases ------------------------------------------------------------------------

HAND_CASES = [
    # the doctest
    ([1, 2, 3], [1.0, 2.0, 2.0, 3.0], 0.0, [[0, 0], [1, 1], [1, 2], [2, 3]]),
    # c = [[0, 1], [3, 2], [1, 0]]; C = [[0, 1], [3, 2], [4, 2]]: the cheap way is (1,1), then down
    ([0.0, 3.0, 1.0], [0.0, 1.0], 2.0, [[0, 0], [1, 1], [2, 1]]),
    # c = [[0, 2], [1, 1], [2, 0]]; C = [[0, 2], [1, 1], [3, 1]]: from (2,1) the diagonal (1,0) and the
    # cell above (1,1) both cost 1, and the documented tie rule takes the diagonal
    ([0.0, 1.0, 2.0], [0.0, 2.0], 1.0, [[0, 0], [1, 0], [2, 1]]),
    # the same shift both ways: x lags y by one sample
    ([0.0, 0.0, 1.0, 2.0], [0.0, 1.0, 2.0, 2.0], 0.0, [[0, 0], [1, 0], [2, 1], [3, 2], [3, 3]]),
    # two channels, Euclidean: the 3-4-5 triangle, one unavoidable mismatch
    ([[0.0, 0.0], [3.0, 4.0]], [[0.0, 0.0], [0.0, 0.0]], 5.0, [[0, 0], [1, 1]]),
    ([[0.0, 0.0], [3.0, 4.0]], [[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]], 0.0, [[0, 0], [0, 1], [1, 2]]),
    # single samples: 0 + 1 + 3
    ([1.0], [1.0, 2.0, 4.0], 4.0, [[0, 0], [0, 1], [0, 2]]),
    ([[2.0]], [[5.0]], 3.0, [[0, 0]]),
]


@pytest.mark.parametrize("compiled", KERNELS)
@pytest.mark.parametrize("x, y, cost, path", HAND_CASES)
def test_hand_computed_costs_and_pinned_paths(x, y, cost, path, compiled):
    got_cost, got_path = dtw(x, y, compiled=compiled)
    assert got_cost == cost
    assert got_path.tolist() == path
    assert got_path.shape == (len(path), 2)


@pytest.mark.parametrize("compiled", KERNELS)
def test_zero_window_on_equal_lengths_is_the_diagonal(compiled):
    x = np.array([0.0, 0.0, 1.0, 2.0])
    y = np.array([0.0, 1.0, 2.0, 2.0])
    cost, path = dtw(x, y, window=0, compiled=compiled)
    assert cost == 2.0  # |0−0| + |0−1| + |1−2| + |2−2|; unconstrained the shift costs nothing
    assert path.tolist() == [[0, 0], [1, 1], [2, 2], [3, 3]]


def test_accumulate_and_backtrack_kernels_on_a_hand_matrix():
    c = np.array([[0.0, 2.0], [1.0, 1.0], [2.0, 0.0]])
    acc = accumulate(c)
    np.testing.assert_array_equal(acc, [[0.0, 2.0], [1.0, 1.0], [3.0, 1.0]])
    assert backtrack(acc).tolist() == [[0, 0], [1, 0], [2, 1]]
    banded = accumulate(c, np.array([0, 0, 1]), np.array([1, 2, 2]))
    np.testing.assert_array_equal(banded, [[0.0, np.inf], [1.0, 1.0], [np.inf, 1.0]])


# -- against a brute-force reference --------------------------------------------------------------

def _random_pair(rng, lo=1, hi=15, walk=False):
    m, n, d = rng.integers(lo, hi), rng.integers(lo, hi), rng.integers(1, 4)
    x, y = rng.normal(size=(m, d)), rng.normal(size=(n, d))
    return (np.cumsum(x, axis=0), np.cumsum(y, axis=0)) if walk else (x, y)


@pytest.mark.parametrize("compiled", KERNELS)
@pytest.mark.parametrize("seed", range(6))
def test_dtw_equals_brute_force_reference(seed, compiled):
    x, y = _random_pair(np.random.default_rng(seed))
    cost, path = dtw(x, y, compiled=compiled)
    assert cost == pytest.approx(reference_dtw(x, y), rel=1e-12)
    check_alignment(x, y, cost, path)


@pytest.mark.parametrize("seed", range(6))
def test_compiled_kernel_equals_the_numpy_reference(seed):
    x, y = _random_pair(np.random.default_rng(50 + seed), 1, 40)
    for kw in ({}, {"window": 2}):
        c1, p1 = dtw(x, y, compiled=True, **kw)
        c0, p0 = dtw(x, y, compiled=False, **kw)
        assert c1 == pytest.approx(c0, rel=1e-12)
        np.testing.assert_array_equal(p1, p0)
    c1, p1 = fastdtw(x, y, radius=1, compiled=True)
    c0, p0 = fastdtw(x, y, radius=1, compiled=False)
    assert c1 == pytest.approx(c0, rel=1e-12)
    np.testing.assert_array_equal(p1, p0)


@pytest.mark.parametrize("compiled", KERNELS)
@pytest.mark.parametrize("seed", range(6))
def test_fastdtw_is_an_upper_bound_and_exact_for_a_large_radius(seed, compiled):
    x, y = _random_pair(np.random.default_rng(100 + seed), 20, 60, walk=True)
    exact, _ = dtw(x, y)
    for radius in (0, 1, 3):
        cost, path = fastdtw(x, y, radius=radius, compiled=compiled)
        check_alignment(x, y, cost, path, exact)
    cost, path = fastdtw(x, y, radius=max(len(x), len(y)), compiled=compiled)
    assert cost == pytest.approx(exact, rel=1e-12)


def test_fastdtw_recursion_on_long_sequences_is_close_to_exact():
    t = np.linspace(0, 1, 300)
    x = np.column_stack([np.sin(2 * np.pi * t), t])
    y = np.column_stack([np.sin(2 * np.pi * t**1.3), t])[:257]
    exact, _ = dtw(x, y)
    cost, path = fastdtw(x, y, radius=2)
    check_alignment(x, y, cost, path, exact)
    assert cost <= 1.05 * exact


@pytest.mark.parametrize("compiled", KERNELS)
@pytest.mark.parametrize("seed", range(4))
def test_banded_dtw_matches_a_banded_reference(seed, compiled):
    x, y = _random_pair(np.random.default_rng(200 + seed), 5, 20)
    m, n = len(x), len(y)
    exact, _ = dtw(x, y)
    for window in (0, 1, 3):
        cost, path = dtw(x, y, window=window, compiled=compiled)
        check_alignment(x, y, cost, path, exact)
        # the band: |j − round(i (n−1)/(m−1))| <= max(window, |m − n|), first and last rows open
        w = max(window, abs(m - n))
        centre = np.round(np.arange(m) * (n - 1) / (m - 1)).astype(int)
        lo, hi = np.clip(centre - w, 0, n - 1), np.clip(centre + w + 1, 1, n)
        lo[0], hi[-1] = 0, n
        assert np.all((path[:, 1] >= lo[path[:, 0]]) & (path[:, 1] < hi[path[:, 0]]))
        assert cost == pytest.approx(reference_dtw(x, y, lo, hi), rel=1e-12)
    cost, _ = dtw(x, y, window=max(m, n), compiled=compiled)
    assert cost == pytest.approx(exact, rel=1e-12)


def test_align_dispatches():
    x, y = [0.0, 1.0, 2.0], [0.0, 2.0]
    assert align(x, y)[0] == dtw(x, y)[0]
    assert align(x, y, method="fast", radius=0)[0] == fastdtw(x, y, radius=0)[0]


# -- properties ---------------------------------------------------------------------------------

values = st.floats(-10, 10, allow_nan=False)
sequence = arrays(np.float64, st.tuples(st.integers(1, 20), st.integers(1, 3)), elements=values)
pairs = st.integers(1, 3).flatmap(lambda d: st.tuples(
    *2 * [arrays(np.float64, st.tuples(st.integers(1, 12), st.just(d)), elements=values)]))


@settings(max_examples=60, deadline=None)
@given(sequence, st.booleans())
def test_dtw_of_a_sequence_with_itself_costs_zero_on_the_diagonal(x, compiled):
    cost, path = dtw(x, x, compiled=compiled)
    assert cost == 0.0
    np.testing.assert_array_equal(path, np.column_stack([np.arange(len(x))] * 2))


@settings(max_examples=60, deadline=None)
@given(pairs)
def test_dtw_is_symmetric_in_cost_and_matches_the_reference(pair):
    x, y = pair
    cost, path = dtw(x, y)
    assert cost == pytest.approx(dtw(y, x)[0], rel=1e-9, abs=1e-9)
    assert cost == pytest.approx(reference_dtw(x, y), rel=1e-9, abs=1e-9)
    assert dtw(x, y, compiled=False)[0] == pytest.approx(cost, rel=1e-9, abs=1e-9)
    check_alignment(x, y, cost, path)
    check_alignment(x, y, *fastdtw(x, y, radius=1), exact=cost)


# -- validation ---------------------------------------------------------------------------------

@pytest.mark.parametrize("x, y, match", [
    (np.zeros((3, 2)), np.zeros((3, 3)), r"x and y must have the same number of channels, got 2 and 3"),
    ([], [1.0], r"x: expected shape \(n_steps, n_channels\) with n_steps >= 1, got \(0, 1\)"),
    ([1.0], np.zeros((2, 2, 2)), r"y: expected shape \(n_steps, n_channels\)"),
    ([1.0, np.nan], [1.0], r"x: values must be finite"),
    ([1.0], [np.inf], r"y: values must be finite"),
])
def test_bad_sequences_are_rejected(x, y, match):
    for fn in (dtw, fastdtw):
        with pytest.raises(ValueError, match=match):
            fn(x, y)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="window: expected a non-negative band width, got -1"):
        dtw([1.0], [1.0], window=-1)
    with pytest.raises(ValueError, match="radius: expected a non-negative integer, got -2"):
        fastdtw([1.0], [1.0], radius=-2)
    with pytest.raises(ValueError, match="method: expected 'exact' or 'fast', got 'slow'"):
        align([1.0], [1.0], method="slow")
    with pytest.raises(TypeError, match="x: expected a numeric array"):
        dtw(["a"], [1.0])


# -- quaternion channels: q and −q are the same rotation ---------------------------------------------

def _pose_sequence(rng, n):
    """Positions (2 channels) then a quaternion turning through a half turn about x (w crosses 0)."""
    from pft.geometry import axis_angle
    q = axis_angle(np.tile([1.0, 0.0, 0.0], (n, 1)), np.linspace(2.6, 3.6, n))
    return np.hstack([np.cumsum(rng.normal(size=(n, 2)), axis=0), q])


@pytest.mark.parametrize("method", ["exact", "fast"])
def test_quaternion_channels_cost_the_same_whatever_their_signs(method):
    from pft.dtw import local_cost
    rng = np.random.default_rng(4)
    x = _pose_sequence(rng, 30)
    flipped = x.copy()
    flipped[rng.random(30) < 0.5, 2:] *= -1
    cost, path = align(x, flipped, method=method, quaternion=2)
    assert cost == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_array_equal(path, np.column_stack([np.arange(30), np.arange(30)]))
    assert align(x, flipped, method=method)[0] > 1.0                 # the plain Euclidean cost is not
    y = _pose_sequence(rng, 25)
    c = local_cost(x, y, quaternion=2)
    brute = np.sqrt(np.sum((x[:, None, :2] - y[None, :, :2]) ** 2, -1)
                    + np.minimum(np.sum((x[:, None, 2:] - y[None, :, 2:]) ** 2, -1),
                                 np.sum((x[:, None, 2:] + y[None, :, 2:]) ** 2, -1)))
    np.testing.assert_allclose(c, brute, atol=1e-12)
    y_flipped = y.copy()
    y_flipped[rng.random(25) < 0.5, 2:] *= -1
    assert align(x, y_flipped, method=method, quaternion=2)[0] == pytest.approx(
        align(x, y, method=method, quaternion=2)[0], rel=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_sign_invariant_cost_equals_the_numpy_reference_on_random_sign_flips(seed):
    from pft.dtw import local_cost
    rng = np.random.default_rng(300 + seed)
    x, y = _pose_sequence(rng, int(rng.integers(20, 40))), _pose_sequence(rng, int(rng.integers(20, 40)))
    for seq in (x, y):
        seq[rng.random(len(seq)) < 0.5, 2:] *= -1
    for f, kw in ((dtw, {}), (dtw, {"window": 3}), (fastdtw, {"radius": 0}), (fastdtw, {"radius": 2})):
        c1, p1 = f(x, y, compiled=True, quaternion=2, **kw)
        c0, p0 = f(x, y, compiled=False, quaternion=2, **kw)
        assert c1 == pytest.approx(c0, rel=1e-12)
        np.testing.assert_array_equal(p1, p0)
        assert local_cost(x, y, quaternion=2)[p1[:, 0], p1[:, 1]].sum() == pytest.approx(c1, rel=1e-12)
    exact, path = dtw(x, y, quaternion=2)
    assert exact < dtw(x, y)[0]                        # the flips cost nothing here, everything plainly
    assert exact == pytest.approx(dtw(x, y * np.r_[1, 1, -1, -1, -1, -1], quaternion=2)[0], rel=1e-12)


def test_quaternion_channels_must_fit():
    with pytest.raises(ValueError, match="quaternion: channels 2..5 do not fit in 5 channels"):
        dtw(np.zeros((3, 5)), np.zeros((3, 5)), quaternion=2)


@pytest.mark.parametrize("radius", [0, 1, 3])
def test_fastdtw_band_is_the_coarse_path_doubled_and_dilated(radius):
    from scipy.ndimage import binary_dilation

    from pft.dtw import _projected_band
    rng = np.random.default_rng(400 + radius)
    for _ in range(20):
        m, n = rng.integers(4, 60, 2)
        _, coarse = dtw(rng.normal(size=((m + 1) // 2, 2)), rng.normal(size=((n + 1) // 2, 2)))
        mask = np.zeros((m, n), dtype=bool)
        for di in (0, 1):
            for dj in (0, 1):
                mask[np.minimum(2 * coarse[:, 0] + di, m - 1), np.minimum(2 * coarse[:, 1] + dj, n - 1)] = True
        mask = binary_dilation(mask, np.ones((2 * radius + 1,) * 2, dtype=bool)) if radius else mask
        lo = np.where(mask, np.arange(n), n).min(axis=1)
        hi = np.maximum.accumulate(np.where(mask, np.arange(n) + 1, 0).max(axis=1))
        lo[0], hi[-1] = 0, n
        got = _projected_band(coarse, m, n, radius)
        np.testing.assert_array_equal(got[0], lo)
        np.testing.assert_array_equal(got[1], hi)
