"""Dynamic time warping: exact (vectorized), banded, and the FastDTW of Salvador & Chan.

Every function takes sequences ``x (m, n_channels)`` and ``y (n, n_channels)``
(1-D inputs are taken as one channel) with the local cost
``c[i, j] = ‖x[i] − y[j]‖`` (Euclidean) and returns ``(cost, path)``, in that
order everywhere: ``cost`` is the minimal cumulative cost and ``path`` an int
array of shape ``(p, 2)`` with ``x[path[k, 0]]`` matched to ``y[path[k, 1]]``,
from ``(0, 0)`` to ``(m − 1, n − 1)``.

Sequences whose channels ``quaternion:quaternion + 4`` are a quaternion pass
``quaternion``: those channels then cost ``min(‖q_x − q_y‖, ‖q_x + q_y‖)``
inside the Euclidean norm (q and −q are the same rotation), in the compiled
kernel and the numpy ones alike.

Recurrence (thesis sec. 4.2)::

    C[i, j] = c[i, j] + min(C[i−1, j−1], C[i−1, j], C[i, j−1])

Each row is computed in one vectorized step: with ``a[j] = min(C[i−1, j],
C[i−1, j−1])`` and ``S`` the running sum of row ``i``'s local costs,
``C[i, j] = S[j] + min_{k ≤ j}(a[k] − S[k−1])``, a cumulative minimum.

>>> cost, path = dtw([1, 2, 3], [1., 2., 2., 3.])
>>> float(cost), path.tolist()
(0.0, [[0, 0], [1, 1], [1, 2], [2, 3]])
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.distance import cdist

from . import _dtw_kernels
from ._validate import as_float_array, check_finite
from .geometry import qalign


def _as_sequence(x: Any, name: str) -> np.ndarray:
    arr = as_float_array(x, name)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ValueError(f"{name}: expected shape (n_steps, n_channels) with n_steps >= 1, got {arr.shape}")
    check_finite(arr, name)
    return arr


def _check_pair(x: Any, y: Any, quaternion: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    x = _as_sequence(x, "x")
    y = _as_sequence(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same number of channels, got {x.shape[1]} and {y.shape[1]}")
    if quaternion is not None and not 0 <= quaternion <= x.shape[1] - 4:
        raise ValueError(f"quaternion: channels {quaternion}..{quaternion + 3} do not fit in {x.shape[1]} channels")
    return x, y


def local_cost(x: np.ndarray, y: np.ndarray, quaternion: int | None = None) -> np.ndarray:
    """The local cost matrix ``(m, n)``: Euclidean, sign-invariant on the quaternion channels if given."""
    if quaternion is None:
        return cdist(x, y)
    q = slice(quaternion, quaternion + 4)
    rest = np.delete(np.arange(x.shape[1]), np.arange(quaternion, quaternion + 4))
    sq = cdist(x[:, rest], y[:, rest], "sqeuclidean")
    sq_q = np.minimum(cdist(x[:, q], y[:, q], "sqeuclidean"), cdist(x[:, q], -y[:, q], "sqeuclidean"))
    return np.sqrt(sq + sq_q)


def accumulate(cost: np.ndarray, lo: np.ndarray | None = None, hi: np.ndarray | None = None) -> np.ndarray:
    """Cumulative cost matrix of a local cost matrix ``(m, n)``; cells outside ``[lo[i], hi[i])`` are inf.

    Kernel: trusts its inputs (``lo[0] == 0``, bands overlapping row to row).
    """
    m, n = cost.shape
    if lo is None:
        lo = np.zeros(m, dtype=np.int64)
        hi = np.full(m, n, dtype=np.int64)
    acc = np.full((m, n), np.inf)
    acc[0, lo[0]:hi[0]] = np.cumsum(cost[0, lo[0]:hi[0]])
    for i in range(1, m):
        a_, b_ = lo[i], hi[i]
        c = cost[i, a_:b_]
        up = acc[i - 1, a_:b_]
        diag = np.empty_like(up)
        diag[1:] = acc[i - 1, a_:b_ - 1]
        diag[0] = acc[i - 1, a_ - 1] if a_ > 0 else np.inf
        a = np.minimum(up, diag)
        s = np.cumsum(c)
        acc[i, a_:b_] = s + np.minimum.accumulate(a - (s - c))
    return acc


def backtrack(acc: np.ndarray) -> np.ndarray:
    """The optimal path ``(p, 2)`` through a cumulative cost matrix ``(m, n)``; ties prefer the diagonal, then
    ``(i, j−1)``. One walk for both kernels (compiled): the hand-computed paths of the tests hold its tie rule."""
    return _dtw_kernels.dtw_backtrack(np.ascontiguousarray(acc, dtype=np.float64))


def dtw(x: Any, y: Any, *, window: int | None = None, compiled: bool = True,
        quaternion: int | None = None) -> tuple[float, np.ndarray]:
    """Exact DTW, optionally within a Sakoe–Chiba band of ``window`` cells around the diagonal.

    Parameters
    ----------
    x : array_like of shape (m, n_channels) or (m,)
    y : array_like of shape (n, n_channels) or (n,)
    window : int, optional
        Band half-width in cells (widened to at least ``|m − n|`` so a path exists).
    compiled : bool
        Accumulate with the numba kernel, or with the numpy :func:`accumulate` (the reference); both
        backtrack with :func:`backtrack`.
    quaternion : int, optional
        First of 4 quaternion channels, compared sign-invariantly (module docstring).

    Returns
    -------
    cost : float
    path : ndarray of shape (p, 2), int
    """
    x, y = _check_pair(x, y, quaternion)
    m, n = x.shape[0], y.shape[0]
    if window is None:
        lo, hi = np.zeros(m, dtype=np.int64), np.full(m, n, dtype=np.int64)
    else:
        if window < 0:
            raise ValueError(f"window: expected a non-negative band width, got {window}")
        w = max(int(window), abs(m - n))
        centre = np.round(np.arange(m) * (n - 1) / max(m - 1, 1)).astype(np.int64)
        lo = np.clip(centre - w, 0, n - 1)
        hi = np.clip(centre + w + 1, 1, n)
        lo[0] = 0
        hi[-1] = n
    return _banded(x, y, lo, hi, compiled, quaternion)


def _banded(x: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray, compiled: bool,
            quaternion: int | None = None) -> tuple[float, np.ndarray]:
    """DTW within per-row bands, compiled (numba) or with the numpy kernels above."""
    if compiled:
        acc = np.empty((x.shape[0], y.shape[0]))
        _dtw_kernels.dtw_accumulate(x, y, lo, hi, -1 if quaternion is None else int(quaternion), acc)
        return float(acc[-1, -1]), backtrack(acc)
    cost = local_cost(x, y, quaternion)
    full = bool(np.all(lo == 0) and np.all(hi == y.shape[0]))
    acc = accumulate(cost) if full else accumulate(cost, lo, hi)
    return float(acc[-1, -1]), backtrack(acc)


def _coarsen(x: np.ndarray, quaternion: int | None = None) -> np.ndarray:
    n = x.shape[0] // 2 * 2
    second = x[1:n:2].copy()
    if quaternion is not None:   # average the pair's quaternions in one hemisphere
        q = slice(quaternion, quaternion + 4)
        second[:, q] = qalign(second[:, q], x[:n:2, q])
    coarse = 0.5 * (x[:n:2] + second)
    return np.vstack([coarse, x[n:]]) if x.shape[0] % 2 else coarse


def _fast(x: np.ndarray, y: np.ndarray, radius: int, compiled: bool,
          quaternion: int | None = None) -> tuple[float, np.ndarray]:
    m, n = x.shape[0], y.shape[0]
    min_size = radius + 2
    if m <= min_size or n <= min_size:
        return _banded(x, y, np.zeros(m, dtype=np.int64), np.full(m, n, dtype=np.int64), compiled, quaternion)
    _, coarse_path = _fast(_coarsen(x, quaternion), _coarsen(y, quaternion), radius, compiled, quaternion)
    lo, hi = _projected_band(coarse_path, m, n, radius)
    return _banded(x, y, lo, hi, compiled, quaternion)


def _projected_band(coarse_path: np.ndarray, m: int, n: int, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-row bands ``[lo, hi)`` of an ``(m, n)`` matrix: the cells of ``coarse_path`` at twice the
    resolution, widened by ``radius`` cells each way, in O(path · radius) (no (m, n) mask)."""
    rows = np.minimum(2 * coarse_path[:, :1] + np.array([0, 1]), m - 1).ravel()
    c_lo = np.repeat(np.minimum(2 * coarse_path[:, 1], n - 1), 2) - radius
    c_hi = np.repeat(np.minimum(2 * coarse_path[:, 1] + 1, n - 1), 2) + radius + 1
    lo, hi = np.full(m, n, dtype=np.int64), np.zeros(m, dtype=np.int64)
    for shift in range(-radius, radius + 1):
        r = rows + shift
        ok = (r >= 0) & (r < m)
        np.minimum.at(lo, r[ok], c_lo[ok])
        np.maximum.at(hi, r[ok], c_hi[ok])
    lo, hi = np.maximum(lo, 0), np.maximum.accumulate(np.minimum(hi, n))
    lo[0], hi[-1] = 0, n
    return lo, hi


def fastdtw(x: Any, y: Any, *, radius: int = 1, compiled: bool = True,
            quaternion: int | None = None) -> tuple[float, np.ndarray]:
    """FastDTW (Salvador & Chan 2007): coarsen, solve, project, refine within ``radius`` cells.

    For a fixed radius the band holds O(m + n) cells, so the work is linear (the cumulative
    cost matrix is still an (m, n) array); the cost is an upper bound on the exact DTW cost. Quaternion channels are averaged in one hemisphere when coarsening.
    Same parameters and returns as :func:`dtw`.
    """
    x, y = _check_pair(x, y, quaternion)
    if radius < 0:
        raise ValueError(f"radius: expected a non-negative integer, got {radius}")
    return _fast(x, y, int(radius), compiled, quaternion)


def align(x: Any, y: Any, *, method: str = "exact", radius: int = 1,
          quaternion: int | None = None) -> tuple[float, np.ndarray]:
    """Dispatch to :func:`dtw` (``method="exact"``) or :func:`fastdtw` (``"fast"``)."""
    if method == "exact":
        return dtw(x, y, quaternion=quaternion)
    if method == "fast":
        return fastdtw(x, y, radius=radius, quaternion=quaternion)
    raise ValueError(f"method: expected 'exact' or 'fast', got {method!r}")
