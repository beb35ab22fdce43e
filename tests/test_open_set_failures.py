"""The failure analysis and the background score of benchmarks/open_set_failures.py."""

import numpy as np
import pytest

from benchmarks import open_set as bench
from benchmarks.open_set_failures import _running_background, _time_term, background, failures
from benchmarks.open_set_validation import Data, collect_split, figures
from pft import Recognizer


@pytest.fixture(scope="module")
def world2d(tmp_path_factory):
    split = bench.LOADERS["world2d"](True, 0)[0]
    path = tmp_path_factory.mktemp("failures") / "world2d_s0_0.npz"
    np.savez(path, **collect_split(split, 0))
    return split, Data(path)


def test_false_alarms_are_the_known_samples_with_every_task_failing(world2d):
    _, data = world2d
    found = failures([data], {})["world2d_s0"]
    pooled = figures([data], {})["world2d_s0"]["known_unknown_samples"]
    assert (len(found["known"]) > 0) == (pooled > 0)
    assert all(margin < 0 and 0 < progress <= 1 for _, progress, margin, _ in found["known"])
    held = [h for h in found["held"] if h[0] == "end"]
    assert np.mean([not passes for _, passes, _, _ in held]) == pytest.approx(figures([data], {})["world2d_s0"]["unknown_at_end"])
    low = failures([data], {"margin_start": 1e6, "margin_end": 1e6, "channel_margin": 1e6})["world2d_s0"]
    assert low["known"] == [] and all(passes for _, passes, _, _ in low["held"])


def test_the_background_is_the_tubes_steps_pooled(world2d):
    (train, tests, kwargs), _ = world2d
    from pft import TaskLibrary
    lib = TaskLibrary()
    for task, demos in train.items():
        lib.learn_activity(task, demos[:6], rng=0, **kwargs)
    trial = next(iter(tests.values()))[0]
    rec = Recognizer(lib, trial.initial_state(), rule="thesis")
    xs = []
    for state in trial.states():
        rec.update(state)
        xs.append(rec._episode.x.copy())
    for t, (idx, mean, prec, norm) in enumerate(background(rec)):
        tube, N = rec.tubes[rec.labels[t]], int(rec._stack.lengths[t])
        steps = rec._stack.mean[t][idx, :N].T
        total = sum(tube.cov[n][np.ix_(idx, idx)] + np.outer(steps[n] - mean, steps[n] - mean) for n in range(N)) / N
        assert mean == pytest.approx(steps.mean(axis=0))
        assert np.linalg.inv(prec) == pytest.approx(total, rel=1e-6, abs=1e-9)
    F = _running_background(rec, xs)
    assert F.shape == (trial.n_steps, len(rec.labels)) and np.all(np.isfinite(F))


def test_the_time_term_is_half_the_squared_deviation_at_each_tasks_cell():
    mean = np.array([[0.0, 1.0, 2.0], [0.0, 2.0, 4.0]])
    std = np.array([[1.0, 0.5, 1.0], [1.0, 1.0, 2.0]])
    t, n = np.array([1.0, 3.0]), np.array([[1, 2], [2, 1]])
    expected = [[0.5 * ((1.0 - 1.0) / 0.5) ** 2, 0.5 * ((1.0 - 4.0) / 2.0) ** 2],
                [0.5 * ((3.0 - 2.0) / 1.0) ** 2, 0.5 * ((3.0 - 2.0) / 1.0) ** 2]]
    assert _time_term(t, mean, std, n) == pytest.approx(np.array(expected))
