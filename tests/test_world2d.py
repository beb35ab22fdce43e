import numpy as np
import pytest

from pft.datasets import world2d
from pft.datasets.world2d import (MOTIONS, NAMES, Variability, demonstrate, generate, move_along,
                                  random_environment, static_environment)


@pytest.mark.parametrize("environment", ["variable", "static"])
def test_same_seed_same_arrays(environment):
    a = generate("xo", 3, environment=environment, rng=7)
    b = generate("xo", 3, environment=environment, rng=7)
    c = generate("xo", 3, environment=environment, rng=8)
    for ta, tb in zip(a, b):
        np.testing.assert_array_equal(ta.t, tb.t)
        np.testing.assert_array_equal(ta.P, tb.P)
        np.testing.assert_array_equal(ta.D["grip"], tb.D["grip"])
    assert not np.array_equal(a[0].P[:5], c[0].P[:5])


@pytest.mark.parametrize("motion", MOTIONS)
def test_shapes_names_and_lengths(motion):
    trials = generate(motion, 8, rng=1)
    lengths = {len(tr) for tr in trials}
    assert len(lengths) > 1  # trials differ in length
    for tr in trials:
        assert tr.names == NAMES
        assert tr.P.shape == (len(tr), 6, 2)
        assert not tr.has_orientation
        assert 20 <= len(tr) <= 120
        np.testing.assert_allclose(np.diff(tr.t), world2d.SAMPLE_PERIOD)


def test_box_follows_effector_while_gripped():
    tr = demonstrate("ccw", static_environment(), rng=3)
    assert np.all(tr.D["grip"] == 1)
    offset = tr.P[:, 1] - tr.P[:, 0]
    spread = np.linalg.norm(offset - offset.mean(axis=0), axis=1)
    # rigid grasp up to sensor noise (sigma 0.015 on each of the two points)
    assert spread.max() < 0.1
    moved = np.linalg.norm(tr.P[:, 1] - tr.P[0, 1], axis=1).max()
    assert moved > 3.0


def test_fixed_points_and_still_objects_do_not_move():
    for tr in generate("to_bin", 3, rng=2):
        np.testing.assert_array_equal(tr.P[:, NAMES.index("x")], np.broadcast_to([5.0, 5.0], (len(tr), 2)))
        np.testing.assert_array_equal(tr.P[:, NAMES.index("o")], np.broadcast_to([5.0, 3.0], (len(tr), 2)))
        for name in ("bin", "ball"):
            b = NAMES.index(name)
            assert np.all(tr.P[:, b] == tr.P[0, b])


def test_goal_directed_motions_reach_their_targets():
    env = static_environment()
    ends = {m: np.mean([tr.P[-1, 1] for tr in generate(m, 10, environment="static", rng=4)], axis=0)
            for m in ("to_bin", "left", "to_x", "cw", "xo")}
    np.testing.assert_allclose(ends["to_bin"], env.bin, atol=0.15)
    np.testing.assert_allclose(ends["left"], env.box - [1.0, 0.0], atol=0.15)
    np.testing.assert_allclose(ends["to_x"], [5.0, 5.0], atol=0.15)
    np.testing.assert_allclose(ends["cw"], env.box, atol=0.15)
    np.testing.assert_allclose(ends["xo"], [5.0, 4.0], atol=0.15)


def test_circles_turn_the_right_way():
    env = static_environment()
    for motion, sign in (("cw", -1), ("ccw", 1)):
        tr = demonstrate(motion, env, variability=Variability().scaled(0.0), rng=0)
        rel = tr.P[:, 1] - env.bin
        angle = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        np.testing.assert_allclose(angle[-1] - angle[0], sign * 2 * np.pi, atol=1e-6)


def test_noise_free_reach_is_minimum_jerk_straight_line():
    path = move_along([0.0, 0.0], [(np.array([[4.0, 0.0]]), 0.0)],
                      variability=Variability().scaled(0.0), rng=0)
    np.testing.assert_allclose(path[0], [0.0, 0.0])
    np.testing.assert_allclose(path[-1], [4.0, 0.0])
    np.testing.assert_allclose(path[:, 1], 0.0)
    speed = np.diff(path[:, 0])
    assert np.all(speed >= -1e-12)
    assert speed.argmax() in range(len(speed) // 2 - 2, len(speed) // 2 + 3)  # bell-shaped, peak mid-way
    # nominal duration 2 s + 1 s * sqrt(4) = 4 s -> 41 samples at 0.1 s
    assert len(path) == 41


def test_random_environments_keep_objects_apart():
    rng = np.random.default_rng(0)
    for _ in range(50):
        env = random_environment(rng)
        assert np.linalg.norm(env.box - env.bin) >= 2.5
        assert np.linalg.norm(env.box - [5.0, 5.0]) >= 1.5
        assert 1.5 <= env.box[0] <= 9.0 and 1.0 <= env.box[1] <= 7.0


def test_scaled_variability():
    v = Variability().scaled(2.0)
    assert v.sensor == pytest.approx(2 * Variability().sensor)
    assert v.dwell == 2 * Variability().dwell
    with pytest.raises(ValueError, match="factor"):
        Variability().scaled(-1.0)
    with pytest.raises(ValueError, match="Variability.wander"):
        Variability(wander=-0.1)


def test_validation_errors():
    with pytest.raises(ValueError, match="motion: expected one of"):
        generate("to_moon", 2)
    with pytest.raises(ValueError, match="motion"):
        demonstrate("spin", static_environment())
    with pytest.raises(ValueError, match="environment"):
        generate("left", 2, environment="lunar")
    with pytest.raises(ValueError, match="n: expected"):
        generate("left", -1)
    with pytest.raises(ValueError, match="held"):
        world2d.render(np.zeros((3, 2)), {"box": np.zeros(2)}, held="cup")
