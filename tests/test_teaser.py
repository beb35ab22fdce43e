"""The TEASER baseline (aeon): per-sample labels from its classification points, a decision, input checks."""

from __future__ import annotations

import numpy as np
import pytest

from pft.baselines.teaser import Teaser


def _series(kind: str, rng, n: int) -> np.ndarray:
    s = np.linspace(0, 1, n)
    y = np.sin(2 * np.pi * s) if kind == "wave" else -s
    return np.stack([s, y], axis=1) + rng.normal(0, 0.02, (n, 2))


def test_teaser_labels_every_sample_and_decides_the_right_class():
    rng = np.random.default_rng(0)
    train = {k: [_series(k, rng, int(rng.integers(36, 44))) for _ in range(8)] for k in ("wave", "ramp")}
    model = Teaser(n_points=4, estimator="knn", rng=0).fit(train)
    assert model.points_[-1] == model.length_ == max(len(x) for v in train.values() for x in v)
    tests = {kind: _series(kind, rng, 30) for kind in ("wave", "ramp")}   # shorter than the longest demo
    for kind, (labels, decided) in zip(tests, model.run(list(tests.values()))):
        assert len(labels) == len(decided) == 30
        assert labels[0] == "" and labels[-1] == kind
        first = next(i for i, d in enumerate(decided) if d is not None)
        assert decided[first] == kind and all(d == kind for d in decided[first:])
        assert first + 1 in model.points_ or first == 29


def test_bad_training_data_is_refused():
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="demos: expected at least two labels"):
        Teaser().fit({"wave": [_series("wave", rng, 20)]})
    with pytest.raises(ValueError, match="demos: every series must be finite"):
        Teaser().fit({"wave": [np.full((20, 2), np.nan)], "ramp": [_series("ramp", rng, 20)]})
    with pytest.raises(ValueError, match="n_points"):
        Teaser(n_points=1)
    with pytest.raises(ValueError, match="estimator"):
        Teaser(estimator="svm").fit({"wave": [_series("wave", rng, 20)], "ramp": [_series("ramp", rng, 20)]})
