"""Online nearest-neighbour baselines: open-end DTW 1-NN and Euclidean 1-NN on prefixes.

Both classify the prefix ``x_1 .. x_n`` of a motion as the label of the
nearest training demonstration and are updated one sample at a time.
Training demonstrations are arrays ``(n_steps, n_dims)`` grouped by label;
each ``update(x)`` returns one score per label (higher is better: the
negated distance to the label's nearest demonstration).

* :class:`DTWNearest` — exact open-end DTW of the prefix against each full
  training demonstration: the prefix is aligned with the best-matching
  *beginning* of the demonstration, ``min_j C(n, j) / |w(n, j)|``, where
  ``C`` is the cumulative DTW cost with Euclidean local cost and ``|w|`` the
  number of cells on the optimal path (cost normalized by path length).
  One update costs O(n_refs · n_steps), one compiled pass over the row
  (:func:`_dtw_update`), with no loop over the execution's samples.
* :class:`EuclideanNearest` — sample ``k`` of the prefix against sample
  ``k`` of each demonstration (demonstrations resampled to a common number
  of samples, so sample ``k`` is the same fraction of every motion); the
  score is the mean distance so far. Past a demonstration's end its last
  sample is used.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from typing import Mapping, Sequence

import numpy as np
from numba import njit


def _stack(demos: Mapping[str, Sequence[np.ndarray]]) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Pad demos into ``R (n_refs, max_steps, n_dims)`` (NaN past each end); lengths and label index."""
    if not demos:
        raise ValueError("demos: expected at least one label")
    labels = list(demos)
    arrays, owner = [], []
    for i, label in enumerate(labels):
        if len(demos[label]) == 0:
            raise ValueError(f"demos[{label!r}]: expected at least one demonstration")
        for X in demos[label]:
            X = np.asarray(X, dtype=float)
            if X.ndim != 2 or X.shape[0] < 1:
                raise ValueError(f"demos[{label!r}]: expected arrays of shape (n_steps, n_dims), got {X.shape}")
            arrays.append(X)
            owner.append(i)
    n_dims = {X.shape[1] for X in arrays}
    if len(n_dims) != 1:
        raise ValueError(f"demos: every demonstration needs the same n_dims, got {sorted(n_dims)}")
    lengths = np.array([len(X) for X in arrays])
    R = np.full((len(arrays), lengths.max(), n_dims.pop()), np.nan)
    for r, X in enumerate(arrays):
        R[r, : len(X)] = X
    return labels, R, lengths, np.array(owner)


def _per_label_max(scores: np.ndarray, owner: np.ndarray, n_labels: int) -> np.ndarray:
    out = np.full(n_labels, -np.inf)
    np.maximum.at(out, owner, scores)
    return out


class _Nearest(ABC):
    """Shared fit/validation of the two 1-NN classifiers."""

    def fit(self, demos: Mapping[str, Sequence[np.ndarray]]) -> "_Nearest":
        """Store the training demonstrations ``{label: [X (n_steps, n_dims), ...]}``; returns ``self``."""
        self.labels_, self.refs_, self.lengths_, self.owner_ = _stack(demos)
        self.start()
        return self

    def _check_sample(self, x: np.ndarray) -> np.ndarray:
        if not hasattr(self, "refs_"):
            raise RuntimeError(f"{type(self).__name__}: call fit() before update()")
        x = np.asarray(x, dtype=float)
        if x.shape != (self.refs_.shape[2],):
            raise ValueError(f"x: expected shape ({self.refs_.shape[2]},), got {x.shape}")
        return x

    @abstractmethod
    def start(self) -> None:
        """Begin a new prefix (an episode)."""


class DTWNearest(_Nearest):
    """Open-end DTW 1-NN, updated online (see the module docstring).

    State per reference: the last row of the cumulative cost ``C(n, ·)`` and of
    the path length ``|w(n, ·)|``. A new sample adds one row; the horizontal
    recursion ``C(n, j) = c(n, j) + min(C(n-1, j), C(n-1, j-1), C(n, j-1))`` is
    solved without a loop over ``j`` through ``C(n, j) = S(j) + min_{k≤j}
    (E(k) − S(k))`` with ``S`` the running sum of local costs along the row and
    ``E(k) = c(n, k) + min(C(n-1, k), C(n-1, k-1))``.
    """

    def start(self) -> None:
        """Begin a new motion."""
        if hasattr(self, "refs_"):
            self._cost = np.zeros(self.refs_.shape[:2])
            self._length = np.zeros(self.refs_.shape[:2])
            self._best = np.empty(self.refs_.shape[0])
        self._first = True

    def update(self, x: np.ndarray) -> np.ndarray:
        """Add sample ``x (n_dims,)``; returns scores ``(n_labels,)``, −(normalized open-end DTW cost)."""
        x = self._check_sample(x)
        _dtw_update(self.refs_, self.lengths_, x, self._cost, self._length, self._first, self._best)
        self._first = False
        return _per_label_max(-self._best, self.owner_, len(self.labels_))


@njit(cache=True, nogil=True)
def _dtw_update(refs, lengths, x, cost, length, first, best):  # pragma: no cover
    """One DTW row in place for every reference ``refs (n_refs, m, n_dims)`` (valid up to ``lengths``):
    ``C(n, j) = c(n, j) + min(C(n-1, j-1), C(n-1, j), C(n, j-1))``, ties to the diagonal, then to the
    vertical; ``best (n_refs,)`` gets ``min_j C(n, j) / |w(n, j)|``. Cells past a reference's end stay
    out of reach (+inf), as NaN padding would."""
    n_refs, m, d = refs.shape
    for r in range(n_refs):
        diag, diag_len = np.inf, 1.0   # C(n-1, j-1) and its path length; none left of column 0
        left, left_len = np.inf, 0.0
        best[r] = np.inf
        for j in range(m):
            if j >= lengths[r]:
                cost[r, j] = np.inf
                continue
            c = 0.0
            for k in range(d):
                c += (refs[r, j, k] - x[k]) ** 2
            c = np.sqrt(c)
            if first:
                e, e_len = (c, 1.0) if j == 0 else (np.inf, 0.0)
            else:
                up, up_len = cost[r, j], length[r, j]
                e, e_len = (c + diag, 1.0 + diag_len) if diag <= up else (c + up, 1.0 + up_len)
                diag, diag_len = up, up_len
            if e <= left + c:
                left, left_len = e, e_len
            else:
                left, left_len = left + c, left_len + 1.0
            cost[r, j], length[r, j] = left, left_len
            best[r] = min(best[r], left / left_len)


class EuclideanNearest(_Nearest):
    """Euclidean 1-NN on index-aligned prefixes, updated online (see the module docstring)."""

    def start(self) -> None:
        """Begin a new motion."""
        self._sum = np.zeros(self.refs_.shape[0]) if hasattr(self, "refs_") else None
        self._n = 0

    def update(self, x: np.ndarray) -> np.ndarray:
        """Add sample ``x (n_dims,)``; returns scores ``(n_labels,)``, −(mean distance so far)."""
        x = self._check_sample(x)
        k = np.minimum(self._n, self.lengths_ - 1)
        self._sum += np.linalg.norm(self.refs_[np.arange(len(k)), k] - x, axis=1)
        self._n += 1
        return _per_label_max(-self._sum / self._n, self.owner_, len(self.labels_))


def dtw_open_end(query: np.ndarray, reference: np.ndarray) -> float:
    """Reference kernel: normalized open-end DTW cost of ``query`` against ``reference``.

    Full cost matrix, plain loops; ``min_j C(n, j) / |w(n, j)|`` with ties in the
    recursion broken towards the diagonal, then the vertical, then the horizontal
    move (the order :class:`DTWNearest` uses).

    >>> dtw_open_end(np.array([[0.0], [1.0]]), np.array([[0.0], [1.0], [5.0]]))
    0.0
    """
    q = np.asarray(query, dtype=float)
    r = np.asarray(reference, dtype=float)
    n, m = len(q), len(r)
    C = np.full((n + 1, m + 1), np.inf)
    L = np.zeros((n + 1, m + 1))
    C[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = float(np.linalg.norm(q[i - 1] - r[j - 1]))
            moves = ((C[i - 1, j - 1], L[i - 1, j - 1]), (C[i - 1, j], L[i - 1, j]), (C[i, j - 1], L[i, j - 1]))
            best = min(range(3), key=lambda k: moves[k][0])
            C[i, j] = c + moves[best][0]
            L[i, j] = 1 + moves[best][1]
    return float(np.min(C[n, 1:] / L[n, 1:]))
