import numpy as np
import pytest

from pft import FlowTube, State, TaskEntry, TaskLibrary
from pft.datasets.plans2d import generate_activity
from pft.plan_tube import carried_points, concatenate, plan_features, plan_tube, state_at_end


def _tube(start, end, n=5, duration=1.0, std=0.1):
    mean = np.linspace(start, end, n)
    cov = np.tile(np.eye(2) * 0.01, (n, 1, 1))
    t = np.linspace(0.0, duration, n)
    return FlowTube.from_moments(mean, cov, t, np.full(n, std), n_dims=2, has_orientation=False,
                                 regularized=True)


def test_concatenate_offsets_time_and_adds_variances():
    a, b = _tube([0, 0], [1, 0], duration=2.0, std=0.3), _tube([1, 0], [1, 1], n=4, duration=1.0, std=0.4)
    c = concatenate([a, b])
    assert c.mean.shape == (9, 2) and c.cov.shape == (9, 2, 2)
    np.testing.assert_allclose(c.time_mean, np.r_[np.linspace(0, 2, 5), 2.0 + np.linspace(0, 1, 4)])
    np.testing.assert_allclose(c.time_std[5:], np.sqrt(0.4 ** 2 + 0.3 ** 2))
    np.testing.assert_allclose(c.time_std[:5], 0.3)
    with pytest.raises(ValueError, match="at least one tube"):
        concatenate([])


@pytest.fixture(scope="module")
def lib():
    lib = TaskLibrary()
    for i, a in enumerate(("reach_box", "box_to_bin")):
        lib.learn_activity(a, generate_activity(a, 8, rng=20 + i), n_envs=4, rng=i)
    return lib


def test_grasped_object_moves_with_the_effector(lib):
    assert carried_points(lib["box_to_bin"].features) == ["box"]
    assert carried_points(lib["reach_box"].features) == []
    demo = generate_activity("reach_box", 1, rng=3)[0]
    state = demo.initial_state()
    after_reach = state_at_end(lib["reach_box"].tube_for(state), state, lib["reach_box"].features)
    np.testing.assert_array_equal(after_reach.P[1:], state.P[1:])           # nothing was carried
    tube = lib["box_to_bin"].tube_for(after_reach)
    end = state_at_end(tube, after_reach, lib["box_to_bin"].features)
    box = state.index("box")
    np.testing.assert_allclose(end.P[0], tube.positions[-1])
    mu = lib["box_to_bin"].features.get("P", "relEffEnd", "box").mean
    np.testing.assert_allclose(end.P[box], end.P[0] + mu)                  # the box came along
    assert np.linalg.norm(end.P[box] - state.position("bin")) < 0.5        # into the bin
    np.testing.assert_array_equal(end.P[state.index("ball")], state.position("ball"))


def _plan_entry(lib, label, subtasks):
    feats = [lib[s].features for s in subtasks if not lib[s].is_plan]
    f = plan_features(feats[0], feats[-1], feats)
    return TaskEntry(label, f, (), np.zeros((0, 0)), np.zeros(0, dtype=np.int64),
                     np.zeros((0, len(f.point_names), 2)), 3, tuple(subtasks), {"plan": {}})


def test_plan_tube_via_library_and_file_roundtrip(lib, tmp_path):
    lib = TaskLibrary(list(lib))
    lib.add(_plan_entry(lib, "tidy", ["reach_box", "box_to_bin"]))
    lib.add(_plan_entry(lib, "tidy_twice", ["tidy", "reach_box"]))   # a plan inside a plan
    state = generate_activity("reach_box", 1, rng=4)[0].initial_state()
    tubes = lib.tubes_from_here(state)
    reach = lib["reach_box"].tube_for(state)
    carry = lib["box_to_bin"].tube_for(state_at_end(reach, state, lib["reach_box"].features))
    np.testing.assert_allclose(tubes["tidy"].mean, np.vstack([reach.mean, carry.mean]))
    np.testing.assert_allclose(tubes["tidy"].time_mean[reach.n_steps:], carry.time_mean + reach.duration)
    assert tubes["tidy_twice"].n_steps > tubes["tidy"].n_steps
    path = tmp_path / "lib.npz"
    lib.save(path)
    back = TaskLibrary.load(path)
    assert back["tidy"].subtasks == ("reach_box", "box_to_bin") and back["tidy"].tubes == ()
    np.testing.assert_allclose(back.tubes_from_here(state, ["tidy"])["tidy"].mean, tubes["tidy"].mean)


def test_plan_tube_errors(lib):
    lib = TaskLibrary(list(lib))
    lib.add(_plan_entry(lib, "broken", ["reach_box", "box_to_bin"]))
    entry = lib["broken"]
    state = generate_activity("reach_box", 1, rng=4)[0].initial_state()
    lib.remove("box_to_bin")
    with pytest.raises(ValueError, match="subtask 'box_to_bin' is not in the library"):
        plan_tube(lib, entry, state)
    lib.add(TaskEntry("loop", entry.features, (), entry.env_keys, entry.env_tube, entry.env_P, 1, ("loop",)))
    with pytest.raises(ValueError, match="contains itself"):
        plan_tube(lib, lib["loop"], state)
    assert isinstance(state, State)
