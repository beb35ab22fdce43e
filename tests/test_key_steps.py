"""Key steps (pft.key_steps): ball_to_bin's closing is anchored on the ball, so the tube generated for a new
scene has its mean on the ball there, with no jump and a positive definite covariance at every step."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import execution_scene as es
from pft import TaskLibrary, TaskEntry
from pft.datasets import world3d
from pft.execute import tube_for
from pft.features import identify_motion_variables
from pft.key_steps import EXTRA_KEY, KeyStep, changes, from_extra, key_steps, piecewise_maps, tube_key_steps
from pft.normalize import GRAVITY, anchors

SCENES = (1000, 1003, 1008, 1016)   # no bench's scenes; the single map puts the first three closings 2-4σ off


def _demos(task: str, n: int = 10):
    return world3d.generate(task, n, rng=np.random.default_rng(7))


@pytest.fixture(scope="module")
def entry() -> TaskEntry:
    return TaskLibrary().learn_activity("ball_to_bin", _demos("ball_to_bin"), n_envs=10, rng=0, calibrate=False)


def _closing(tube) -> int:
    ch = tube.discrete[[c.name for c in tube.discrete].index("gripper")]
    g = np.asarray(ch.values)[np.argmax(ch.log_prob[:, :-1], axis=1)]
    return int(np.flatnonzero((g[1:] == 1) & (g[:-1] != 1))[0] + 1)


def _mahalanobis(tube, step: int, p: np.ndarray) -> float:
    e = p - tube.positions[step]
    return float(np.sqrt(e @ np.linalg.solve(tube.cov[step, :3, :3], e)))


def test_ball_to_bin_closes_on_the_ball_and_other_tasks_have_no_key_step():
    demos = _demos("ball_to_bin")
    keys = key_steps(demos, identify_motion_variables(demos, gravity=GRAVITY))
    assert [(k.channel, k.change, k.variable.name) for k in keys] == [("gripper", 0, "ball")]
    assert np.linalg.norm(keys[0].variable.mean) < 0.01 and keys[0].variable.relevant
    assert KeyStep.from_dict(keys[0].to_dict()).variable.name == "ball"
    for task in ("put_on_table", "grasp", "stir"):   # opens at the end, closes at the end, never changes
        demos = _demos(task)
        assert key_steps(demos, identify_motion_variables(demos, gravity=GRAVITY)) == ()


def test_changes():
    np.testing.assert_array_equal(changes(np.array([0, 0, 1, 1, 0])), [2, 4])
    assert changes(np.array([1, 1])).size == 0


@pytest.mark.parametrize("seed", SCENES)
def test_the_piecewise_tube_closes_on_the_ball(entry, seed):
    state = es.make_scene("ball_to_bin", seed).initial
    single, pw = entry.tube_for(state), tube_for(entry, state)
    c = _closing(pw)
    ball = state.P[state.index("ball")]
    assert _mahalanobis(pw, c, ball) < 0.5
    assert np.linalg.norm(pw.positions[c] - ball) < 0.01
    assert _mahalanobis(single, c, ball) > _mahalanobis(pw, c, ball)
    assert np.all(np.linalg.eigvalsh(pw.cov) > 0)
    steps = np.linalg.norm(np.diff(pw.positions, axis=0), axis=1)
    window = slice(c - 15, c + 15)   # across the blend: no step larger than the motion's own largest elsewhere
    assert steps[window].max() <= 1.5 * np.delete(steps, np.arange(c - 15, c + 15)).max()
    np.testing.assert_array_equal(pw.time_mean, single.time_mean)


def test_the_maps_hit_every_anchor(entry):
    state = es.make_scene("ball_to_bin", SCENES[1]).initial
    target = anchors(entry.features, state)
    tube = entry.tubes[int(entry.env_tube[0])]
    source = entry.tube_anchors[int(entry.env_tube[0])]
    keys = from_extra(entry.extra)
    A, b = piecewise_maps(tube, keys, state, entry.features, target, source, entry.gravity)
    (c, key), = tube_key_steps(tube, keys)
    on = lambda n, x: A[n, :3, :3] @ x + b[n, :3]   # noqa: E731
    np.testing.assert_allclose(on(0, source.start), target.start, atol=1e-9)
    np.testing.assert_allclose(on(-1, tube.positions[-1]), target.end, atol=1e-9)
    want = state.P[state.index("ball")] - entry.features.offset(key.variable, state.Q[0])
    np.testing.assert_allclose(on(c, tube.positions[c]), want, atol=1e-9)
    s = np.linalg.svd(A[:, :3, :3], compute_uv=False)   # every step a similarity: one positive scale
    np.testing.assert_allclose(s, s[:, :1] * np.ones((1, 3)), rtol=1e-9)
    assert np.all(s > 0)


@pytest.mark.parametrize("motion", ["reach", "pour_into"])
def test_a_task_without_key_steps_is_one_segment_ending_on_its_anchor(motion):
    lib = TaskLibrary()
    entry = lib.learn_activity(motion, _demos(motion, 6), n_envs=5, rng=0, calibrate=False)
    assert EXTRA_KEY not in entry.extra
    for seed in SCENES:
        state = es.make_scene(motion, seed).initial
        single, pw = entry.tube_for(state), entry.tube_for(state, piecewise=True)
        target = anchors(entry.features, state)
        assert target.end is not None
        np.testing.assert_allclose(pw.positions[-1], target.end, atol=1e-9)   # the single map misses by the rise
        np.testing.assert_allclose(pw.positions[0], single.positions[0], atol=1e-12)
        np.testing.assert_allclose(pw.cov[:, :3, :3], single.cov[:, :3, :3], rtol=1e-9, atol=1e-15)
        np.testing.assert_array_equal(pw.orientations, single.orientations)
        drawn = pw.positions - single.positions   # the end error, drawn in as one translation over the motion
        np.testing.assert_allclose(np.cross(drawn, drawn[-1]), 0.0, atol=1e-12)
        assert np.all(np.diff(np.linalg.norm(drawn, axis=1)) >= -1e-12)


@pytest.mark.parametrize("motion", ["pour_into", "hold_over"])
def test_the_executors_tube_ends_on_its_end_target(motion):
    from pft.execute import end_target
    entry = TaskLibrary().learn_activity(motion, _demos(motion, 6), n_envs=5, rng=0, calibrate=False)
    for seed in SCENES:
        state = es.make_scene(motion, seed).initial
        np.testing.assert_allclose(tube_for(entry, state).positions[-1], end_target(entry, state)[0], atol=1e-9)


def test_a_2d_tube_keeps_the_single_map():
    from pft.datasets import world2d
    lib = TaskLibrary()
    entry = lib.learn_activity("to_bin", world2d.generate("to_bin", 6, rng=np.random.default_rng(0)),
                               n_envs=3, rng=0, calibrate=False)
    state = world2d.generate("to_bin", 1, rng=np.random.default_rng(1))[0].initial_state()
    np.testing.assert_array_equal(entry.tube_for(state, piecewise=True).mean, entry.tube_for(state).mean)


def test_key_steps_survive_the_file_format(entry):
    again = TaskEntry.from_bytes(entry.to_bytes())
    state = es.make_scene("ball_to_bin", SCENES[2]).initial
    assert [k.to_dict() for k in from_extra(again.extra)] == [k.to_dict() for k in from_extra(entry.extra)]
    np.testing.assert_allclose(tube_for(again, state).mean, tube_for(entry, state).mean)
