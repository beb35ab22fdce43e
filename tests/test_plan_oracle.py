import numpy as np

from benchmarks import plan_oracle as oracle
from pft.datasets.plans2d import PLANS, generate_plan
from pft.plan import step_labels


def _truth(trial) -> np.ndarray:
    return np.array(PLANS[trial.plan])[step_labels(trial.truth, trial.traj.n_steps)]


def test_window_match_finds_the_shift_of_a_delayed_copy():
    y = np.cumsum(np.random.default_rng(0).normal(size=(60, 2)), axis=0)
    x = np.concatenate([np.repeat(y[:1], 4, axis=0), y])[:60]   # y started 4 samples later
    cost, idx = oracle.window_match(x, y, window=8, lag=6)
    assert np.allclose(cost[10:], 0.0)
    assert np.array_equal(idx[10:], np.arange(10, 60) - 4)


def test_window_match_weighs_where_the_hand_is_by_anchor():
    y = np.zeros((20, 2))
    x = y + 1.0   # the same (still) shape, one unit away on both axes
    assert np.allclose(oracle.window_match(x, y, anchor=0.0)[0], 0.0)
    assert np.allclose(oracle.window_match(x, y, anchor=0.5)[0], 1.0)


def test_a_reference_equal_to_the_test_gives_its_labels_and_plan():
    trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=3)[0]
    refs = oracle.references(trial, 3, np.random.default_rng(1))
    assert {p for p, _, _ in refs} == set(PLANS) and len(refs) == 3 * len(PLANS)
    env, start = oracle.scene(trial.traj)
    # every fresh trial starts where the test did (up to its own sensor noise)
    assert all(np.linalg.norm(y[0] - start) < 0.1 for _, y, _ in refs)
    own = (trial.plan, trial.traj.P[:, 0], _truth(trial))
    acts, plans = oracle.oracle_labels(trial, refs + [own], k=1)
    assert acts == _truth(trial).tolist()
    assert plans[-1] == trial.plan


def test_oracle_is_causal():
    trial = generate_plan("box_bin_ball_x", 1, n_keyed=0, rng=4)[0]
    refs = oracle.references(trial, 4, np.random.default_rng(2))
    acts, plans = oracle.oracle_labels(trial, refs)
    cut = trial.traj.n_steps // 2
    short = type(trial)(trial.plan, trial.traj.slice(0, cut), trial.truth[trial.truth < cut], False, trial.env)
    head_acts, head_plans = oracle.oracle_labels(short, refs)
    assert head_acts == acts[:cut] and head_plans == plans[:cut]
