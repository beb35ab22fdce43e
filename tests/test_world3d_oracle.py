"""The world3d prefix oracle: its features, the replayed scenes of the bench's tests, and on a tiny case
(two motions alike until the midpoint) ambiguous early and separated late."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import world3d_oracle as wo
from benchmarks.prefix_oracle import prefix_costs, prefix_scores
from pft.datasets import world3d as w


def test_features_are_sign_invariant_through_the_kernel():
    t = w.generate("move_left", 1, rng=0)[0]
    f = wo.features(t)
    assert f.shape == (t.n_steps, 9)
    flipped = f.copy()
    flipped[:, wo.QUATERNION:wo.QUATERNION + 4] *= -1.0   # −q is the same rotation
    refs = {"move_left": [f] * 5}
    np.testing.assert_allclose(prefix_scores(flipped, refs, wo.QUATERNION), 0.0, atol=1e-9)
    assert np.all(prefix_scores(flipped, refs)[0, 5:] > 1.0)   # without the sign-invariant channels it costs


def test_replayed_scenes_are_the_bench_s_and_a_changed_test_is_refused():
    motions = ["reach", "stir"]
    seeds = np.random.SeedSequence(3).spawn(len(motions))
    data = {m: w.generate(m, 4, rng=np.random.default_rng(ss)) for m, ss in zip(motions, seeds)}
    tests = {m: d[2:] for m, d in data.items()}
    scenes = wo.scenes_of(motions, 2, tests, 3, 1.0)
    for m in motions:
        for traj, scene in zip(tests[m], scenes[m]):
            P, _ = scene.poses()
            free = [i for i, name in enumerate(w.OBJECTS) if name != "cup"]   # reach may hold the cup at the end
            np.testing.assert_array_equal(traj.P[0, 1:][free], P[free])
    with pytest.raises(ValueError, match=r"tests\['stir'\]"):
        wo.scenes_of(motions, 2, {"reach": tests["reach"], "stir": tests["stir"][::-1]}, 3, 1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_motions_that_differ_only_after_the_midpoint_are_ambiguous_early_and_separated_late(seed):
    # pour_into and hold_over carry the cup beside the bowl alike; only pour_into then tilts it
    rng = np.random.default_rng(seed)
    scene = w.random_environment(rng)
    refs = wo.references(["pour_into", "hold_over"], scene, 1.0, rng, n=12)
    test = w.demonstrate("pour_into", scene, rng=rng)
    x = wo.features(test)
    gap = dict(zip(refs, prefix_scores(x, refs, wo.QUATERNION)))
    gap = gap["hold_over"] - gap["pour_into"]   # > 0: the truth is nearer
    half = test.n_steps // 2
    # ambiguous: before the midpoint the two motions differ by less than the truth's own demonstrations do
    own = np.std([prefix_costs(x, r, wo.QUATERNION) for r in refs["pour_into"]], axis=0)
    assert np.abs(gap[:half]).mean() < 0.7 * own[:half].mean()
    # separated: at the end the truth is nearer by more than the early difference, and the label is right
    assert gap[-1] > 1.5 * np.abs(gap[:half]).mean()
    assert wo.oracle_labels(test, refs)[-1] == "pour_into"


def test_the_oracle_is_right_on_distinct_motions_from_their_start():
    rng = np.random.default_rng(2)
    scene = w.random_environment(rng)
    refs = wo.references(["ball_to_bin", "wind_cable"], scene, 1.0, rng, n=6)
    test = w.demonstrate("wind_cable", scene, rng=rng)
    labels = wo.oracle_labels(test, refs)
    assert len(labels) == test.n_steps and set(labels[test.n_steps // 4:]) == {"wind_cable"}


def test_a_subset_of_motions_gets_the_labels_the_whole_run_gives_it():
    from benchmarks.recognition import Tally
    motions = ["reach", "stir", "move_left"]
    seeds = np.random.SeedSequence(4).spawn(len(motions))
    tests = {m: w.generate(m, 3, rng=np.random.default_rng(ss))[1:] for m, ss in zip(motions, seeds)}
    scenes = wo.scenes_of(motions, 1, tests, 4, 1.0)
    whole, part = Tally(), Tally()
    wo.evaluate(tests, scenes, 4, 1.0, whole, n=3)
    wo.evaluate(tests, scenes, 4, 1.0, part, n=3, motions=["stir"])
    assert list(part.outcomes["oracle"]) == ["stir"]
    assert [o.labels for o in part.outcomes["oracle"]["stir"]] == [o.labels for o in whole.outcomes["oracle"]["stir"]]


def test_the_tables_beside_pft():
    from benchmarks.recognition import Tally, build_report
    motions = ["wind_cable", "stir"]
    seeds = np.random.SeedSequence(6).spawn(len(motions))
    data = {m: w.generate(m, 5, rng=np.random.default_rng(ss)) for m, ss in zip(motions, seeds)}
    train, tests = {m: d[:3] for m, d in data.items()}, {m: d[3:] for m, d in data.items()}
    tally = Tally()
    wo.evaluate(tests, wo.scenes_of(motions, 3, tests, 6, 1.0), 6, 1.0, tally, n=4)
    results = build_report("world3d", "t", ["oracle"], motions, tally).data["results"]
    table = wo.table("world3d", ["oracle"], motions, results)
    assert [r[0] for r in table.rows] == motions + ["total"] and len(table.columns) == 4
    misses = wo.pft_misses(train, tests, tally, 6, 10)
    assert misses.columns[:3] == ["truth", "test", "pft label"]
    for truth, i, label, margin, *_ in misses.rows:
        assert label != truth and margin >= 0.0 and wo.at_25([tally.outcomes["oracle"][truth][i]]) == [True]


def test_the_wam_oracle_draws_in_the_fixed_scene_and_reports_per_motion():
    from benchmarks.recognition import Tally, build_report
    from benchmarks.world3d import oracle_fixed
    motions = ["wind_cable", "unwind_cable"]
    seeds = np.random.SeedSequence(3).spawn(len(motions))
    tests = {m: w.generate(m, 2, env="fixed", rng=np.random.default_rng(ss)) for m, ss in zip(motions, seeds)}
    tally = Tally()
    oracle_fixed(tests, 3, 1.0, tally, n=3)
    for m in motions:
        assert [len(o.labels) for o in tally.outcomes["oracle"][m]] == [t.n_steps for t in tests[m]]
    results = build_report("wam", "t", ["oracle"], motions, tally).data["results"]["oracle"]
    assert results["wind_cable"]["n"] == 2 and results["total"]["n"] == 4
    assert results["total"]["pct_time"] > 80.0   # the two spirals start 5 cm apart: told apart from the start
