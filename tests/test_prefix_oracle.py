import numpy as np

from benchmarks.prefix_oracle import ORACLE_DEMOS, oracle_labels, prefix_costs, references
from pft.datasets.world2d import demonstrate, generate, random_environment


def test_prefix_costs_are_zero_on_a_demonstration_s_own_beginning():
    y = np.cumsum(np.random.default_rng(0).normal(size=(40, 2)), axis=0)
    assert np.allclose(prefix_costs(y[:25], y), 0.0)
    shifted = prefix_costs(y[:25] + [0.5, 0.0], y)
    assert shifted.shape == (25,) and np.all(shifted > 0.0)


def test_prefix_costs_are_per_sample():
    # a constant offset costs the offset per sample, whatever the prefix's length
    y = np.column_stack([np.linspace(0.0, 10.0, 50), np.zeros(50)])
    assert np.allclose(prefix_costs(y + [0.0, 0.3], y), 0.3)


def test_the_oracle_draws_in_the_test_s_environment_and_is_right_at_the_end():
    rng = np.random.default_rng(1)
    env = random_environment(rng)
    test = demonstrate("to_x", env, rng=rng)
    refs = references(["to_bin", "left", "to_x"], "variable", rng)(test)
    assert {m: len(r) for m, r in refs.items()} == {"to_bin": ORACLE_DEMOS, "left": ORACLE_DEMOS, "to_x": ORACLE_DEMOS}
    box = test.P[0, 1]
    assert all(np.linalg.norm(r.P[0, 1] - box) < 0.2 for rs in refs.values() for r in rs)
    labels = oracle_labels(test, refs)
    assert len(labels) == len(test.P) and labels[-1] == "to_x"


def test_static_references_are_drawn_once():
    draw = references(["left", "cw"], "static", np.random.default_rng(2))
    test = generate("cw", 1, environment="static", rng=3)[0]
    assert draw(test) is draw(test)
