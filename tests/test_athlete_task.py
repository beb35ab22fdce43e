"""The "move box to platform" task: scene, teleoperator, and the benchmark's learn-then-execute loop."""

import numpy as np
import pytest

from benchmarks import athlete as bench
from pft.datasets.athlete import (APPROACH, BOX_AREA, BOX_SIZE, GROUND, PLACE_CLEARANCE, PLATFORM_AREA, PLATFORM_SIZE,
                                  ATHLETE_VARIABILITY, Placement, operator_path, random_placement, start_pose)


def test_random_placements_stay_in_their_areas():
    for seed in range(50):
        pl = random_placement(seed)
        assert np.all(pl.box >= BOX_AREA[0]) and np.all(pl.box <= BOX_AREA[1])
        assert np.all(pl.platform >= PLATFORM_AREA[0]) and np.all(pl.platform <= PLATFORM_AREA[1])
    box, platform = random_placement(0).centres()
    assert box[2] == GROUND + BOX_SIZE[2] / 2 and platform[2] == GROUND + PLATFORM_SIZE[2] / 2


@pytest.mark.parametrize("field, value", [("box", [1.0]), ("platform", [np.nan, 0.0])])
def test_bad_placements_name_the_field(field, value):
    args = {"box": np.zeros(2), "platform": np.zeros(2), field: np.array(value)}
    with pytest.raises(ValueError, match=f"Placement.{field}"):
        Placement(**args)


def test_the_operator_grips_over_the_box_and_releases_over_the_platform():
    pl = random_placement(3)
    t, P, Q, grip = operator_path(pl, rng=7, dt=0.01)
    assert P.shape == (len(t), 3) and Q.shape == (len(t), 4) and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.linalg.norm(Q, axis=1), 1.0, atol=1e-12)
    changes = np.flatnonzero(np.diff(grip))
    assert grip[0] == 0 and grip[-1] == 0 and len(changes) == 2   # open, closed, open
    box, platform = pl.centres()
    closed, opened = P[changes[0] + 1], P[changes[1] + 1]
    assert np.linalg.norm(closed - (box + [0, 0, BOX_SIZE[2] / 2])) < 0.05
    want = platform[2] + PLATFORM_SIZE[2] / 2 + BOX_SIZE[2] + PLACE_CLEARANCE
    assert np.linalg.norm(opened[:2] - platform[:2]) < 0.05 and abs(opened[2] - want) < 0.05
    assert np.linalg.norm(P[0] - start_pose(pl)) < 5 * ATHLETE_VARIABILITY.start
    assert start_pose(pl)[2] == pytest.approx(box[2] + BOX_SIZE[2] / 2 + APPROACH)
    again = operator_path(pl, rng=7, dt=0.01)
    np.testing.assert_array_equal(again[1], P)


def test_operator_path_refuses_a_bad_period():
    with pytest.raises(ValueError, match="dt"):
        operator_path(random_placement(0), dt=0.0)


def test_learned_from_five_demonstrations_it_moves_the_box_in_new_placements():
    result = bench.run(3, seed=0)
    assert result["n"] == 3 and result["demos_success"] == 1.0
    assert result["success"] == 1.0, result
