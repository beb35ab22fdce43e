"""TEASER (Schäfer & Leser 2020), the early time series classifier, as aeon 1.6 ships it.

TEASER builds one classifier per *classification point* (a prefix length), and one
one-class SVM per point on the classifiers' probabilities that accepts a prediction as
safe; a prediction is decided once it has been accepted at ``v`` consecutive points
(``v`` tuned on the training data). It needs series of one length: every training series
``(n_i, d)`` is z-scored per channel (training statistics) and padded with its last sample
to the longest ``L`` (the motion has stopped). A test series is classified at each point
it has reached; at its last sample it is padded the same way and classified at ``L``.

The slave classifiers are aeon's time series forest of ``N_TREES`` trees (``estimator="tsf"``),
not TEASER's default WEASEL, whose fit on these data takes over ten minutes per split (one
core); points are ``n_points`` evenly spaced prefixes of ``L``. Needs aeon (the ``bench`` extra).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

N_POINTS = 8
N_NEIGHBORS = 5
N_TREES = 30


def _estimator(name: str, rng: int):
    if name == "tsf":
        from aeon.classification.interval_based import TimeSeriesForestClassifier
        return TimeSeriesForestClassifier(n_estimators=N_TREES, random_state=rng)
    if name == "knn":
        from aeon.classification.distance_based import KNeighborsTimeSeriesClassifier
        return KNeighborsTimeSeriesClassifier(n_neighbors=N_NEIGHBORS, distance="euclidean")
    if name == "weasel":
        from aeon.classification.dictionary_based import WEASEL
        return WEASEL(random_state=rng)
    raise ValueError(f"estimator: expected 'tsf', 'knn' or 'weasel', got {name!r}")


class Teaser:
    """aeon's TEASER over feature series; :meth:`fit` then :meth:`run` per test series.

    Parameters
    ----------
    n_points : classification points, evenly spaced prefix lengths up to the longest training series
    estimator : ``"tsf"`` (time series forest), ``"knn"`` (5-NN Euclidean) or ``"weasel"`` (TEASER's default, slow)
    rng : int seed of TEASER's one-class SVM tuning and of the estimator
    """

    def __init__(self, *, n_points: int = N_POINTS, estimator: str = "tsf", rng: int = 0) -> None:
        if n_points < 2:
            raise ValueError(f"n_points: expected at least 2, got {n_points}")
        self.n_points, self.estimator, self.rng = int(n_points), estimator, int(rng)

    def _pad(self, x: np.ndarray) -> np.ndarray:
        """``x (n, d)`` z-scored, padded or cut to ``L`` samples, as aeon's ``(d, L)``."""
        z = (np.asarray(x, float) - self._mean) / self._std
        z = np.vstack([z, np.repeat(z[-1:], max(self.length_ - len(z), 0), axis=0)])[:self.length_]
        return z.T

    def fit(self, demos: Mapping[str, Sequence[np.ndarray]]) -> "Teaser":
        """Train on ``{label: [series (n_i, d), ...]}`` (at least two labels)."""
        from aeon.classification.early_classification import TEASER
        if len(demos) < 2 or any(len(v) == 0 for v in demos.values()):
            raise ValueError("demos: expected at least two labels, each with a series")
        series = [np.asarray(x, float) for v in demos.values() for x in v]
        if any(x.ndim != 2 or len(x) < 2 or not np.all(np.isfinite(x)) for x in series):
            raise ValueError("demos: every series must be finite, of shape (n >= 2, d)")
        y = np.array([lb for lb, v in demos.items() for _ in v])
        stacked = np.concatenate(series)
        self._mean, self._std = stacked.mean(axis=0), np.maximum(stacked.std(axis=0), 1e-12)
        self.length_ = max(len(x) for x in series)
        self.points_ = sorted({max(2, round(self.length_ * (k + 1) / self.n_points)) for k in range(self.n_points)})
        self.labels_ = list(demos)
        self.model_ = TEASER(estimator=_estimator(self.estimator, self.rng), classification_points=self.points_,
                             random_state=self.rng)
        self.model_.fit(np.stack([self._pad(x) for x in series]), y)
        self.points_ = list(self.model_._classification_points)
        return self

    def _at(self, z: np.ndarray, p: int) -> tuple[list[str], np.ndarray]:
        """Predictions at point ``p`` of every series ``z (m, d, L)`` (decided or not: TEASER's state
        keeps the latest) and whether each is decided ``(m,)``."""
        self.model_.reset_state_info()
        _, decided = self.model_.predict(z[:, :, :p])
        return [str(self.model_.classes_[int(c)]) for c in self.model_.state_info[:, 2]], np.asarray(decided, bool)

    def run(self, xs: Sequence[np.ndarray]) -> list[tuple[list[str], list[str | None]]]:
        """Per test series ``x (n, d)`` of ``xs``, per sample: the label of the last classification point
        reached ("" before the first) and the decided label (None before TEASER's decision). At a
        series' last sample it is padded to ``L``; all series are classified together, point by point."""
        z = np.stack([self._pad(x) for x in xs])
        at = {p: self._at(z, p) for p in self.points_}
        out = []
        for j, x in enumerate(xs):
            n = len(x)
            labels, decided = [""] * n, [None] * n
            final = None
            for p in self.points_:
                i = min(p, n) - 1                      # the end: padded to L
                if p > n and p != self.length_:
                    continue
                label, ok = at[p][0][j], bool(at[p][1][j])
                final = label if (ok and final is None) else final
                labels[i:], decided[i:] = [label] * (n - i), [final] * (n - i)
            out.append((labels, decided))
        return out
