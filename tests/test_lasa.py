"""LASA benchmark: the loader, the online baselines it compares with, the metrics, and `pft bench lasa --quick`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.lasa import (FRAME_SPAN, METHODS, Run, frac_correct, initial_frame, make_method, per_shape, relative,
                             select_scoring, summarize)
from pft.features import identify_motion_variables
from pft.normalize import anchors
from pft.baselines.lr_hmm import LeftRightHMM, observations
from pft.baselines.nearest import DTWNearest, EuclideanNearest, dtw_open_end
from pft.datasets import lasa

ROOT = Path(__file__).resolve().parents[1]


# -- loader -------------------------------------------------------------------

@pytest.fixture(scope="module")
def two_shapes():
    return lasa.load(["Angle", "Sine"])


def test_loader_shapes_and_points(two_shapes):
    assert list(two_shapes) == ["Angle", "Sine"]
    for demos in two_shapes.values():
        assert len(demos) == lasa.N_DEMOS
        for d in demos:
            assert d.P.shape == (100, 2, 2)
            assert d.t.shape == (100,)
            assert d.names == ("pen", "goal")
            assert not d.has_orientation


def test_loader_goal_at_origin_and_pen_ends_there(two_shapes):
    for demos in two_shapes.values():
        for d in demos:
            np.testing.assert_array_equal(d.P[:, d.index("goal")], 0.0)
            np.testing.assert_allclose(d.P[-1, 0], 0.0, atol=1e-9)


def test_loader_units_millimetres_and_seconds(two_shapes):
    angle = two_shapes["Angle"][0]
    # the raw file: Angle demo 0 starts at (-43.79, -3.10) mm and lasts 2.4515 s
    np.testing.assert_allclose(angle.P[0, 0], [-43.793103, -3.103448], atol=1e-5)
    assert angle.t[0] == 0.0
    assert angle.duration == pytest.approx(2.45147, abs=1e-4)
    for demos in two_shapes.values():
        extent = np.ptp(np.concatenate([d.P[:, 0] for d in demos]), axis=0).max()
        assert 40.0 < extent < 60.0          # the tablet drawings span about 50 mm


def test_loader_resamples_uniformly_in_time():
    demos = lasa.load_shape("Sine", n_samples=30)
    assert demos[0].n_steps == 30
    steps = np.diff(demos[0].t)
    np.testing.assert_allclose(steps, steps[0])


def test_resample_interpolates_linearly():
    t, X = lasa.resample(np.array([0.0, 1.0, 3.0]), np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 2.0]]), 4)
    np.testing.assert_allclose(t, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(X, [[0.0, 0.0], [1.0, 2.0], [2.0, 2.0], [3.0, 2.0]])


def test_loader_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown LASA shape 'Circle'"):
        lasa.load_shape("Circle")
    with pytest.raises(ValueError, match="n_samples"):
        lasa.load_shape("Angle", n_samples=1)


# -- random environments --------------------------------------------------------

def _similarity(a: np.ndarray, b: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Scale, angle and shift of the 2-D similarity taking points ``a (n, 2)`` onto ``b``, and its worst residual."""
    za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
    m = np.linalg.lstsq(np.stack([za, np.ones_like(za)], axis=1), zb, rcond=None)[0]
    fit = m[0] * za + m[1]
    return abs(m[0]), float(np.angle(m[0])), np.array([m[1].real, m[1].imag]), float(np.max(np.abs(fit - zb)))


def test_random_environment_is_a_similarity_with_the_goal_at_the_pen_end(two_shapes):
    rng = np.random.default_rng(3)
    angles = []
    for d in two_shapes["Sine"]:
        e = lasa.random_environment(d, rng)
        assert e.names == d.names and e.P.shape == d.P.shape
        np.testing.assert_array_equal(e.t, d.t)            # same times: a scaled motion changes speed
        scale, angle, shift, residual = _similarity(d.P[:, 0], e.P[:, 0])
        assert residual < 1e-9
        assert lasa.ENV_SCALE[0] <= scale <= lasa.ENV_SCALE[1]
        assert np.all(np.abs(shift) <= lasa.ENV_TRANSLATION)
        goal = e.P[:, e.index("goal")]
        np.testing.assert_allclose(goal, np.broadcast_to(shift, goal.shape), atol=1e-9)   # the landmark stays put
        np.testing.assert_allclose(e.P[-1, 0], goal[-1], atol=1e-9)                       # where the pen ends
        angles.append(angle)
    assert np.ptp(angles) > 1.0                               # each demonstration turned its own way


def test_random_environment_repeats_with_the_seed_and_rejects_3d(two_shapes):
    d = two_shapes["Angle"][0]
    a = lasa.random_environment(d, np.random.default_rng(5))
    b = lasa.random_environment(d, np.random.default_rng(5))
    np.testing.assert_array_equal(a.P, b.P)
    flat = lasa.randomize({"Angle": two_shapes["Angle"][:2]}, np.random.default_rng(5))
    assert [x.n_steps for x in flat["Angle"]] == [100, 100]
    from pft import Trajectory
    with pytest.raises(ValueError, match="planar"):
        lasa.random_environment(Trajectory.from_arrays([0.0, 1.0], np.zeros((2, 1, 3))), np.random.default_rng(0))


def test_random_environments_anchor_tubes_at_the_pen_and_the_landmark():
    # turned, scaled and moved demonstrations fix only where the pen ends (at the landmark): their
    # start→end shifts are no motion variable, not even a weak one, and a tube starts where the pen is
    # (BendedLine once took its shift for relevant; Leaf_2, PShape, JShape_2 placed starts by it)
    data = lasa.randomize(lasa.load(), np.random.default_rng([0, 11]))
    for shape, demos in data.items():
        mv = identify_motion_variables(demos[1:])
        assert [v.key for v in mv.relevant() if v.kind == "P"] == [("P", "relEffEnd", "goal")], shape
        test = demos[0].initial_state()
        a = anchors(mv, test)
        np.testing.assert_allclose(a.start, test.P[0], atol=1e-9, err_msg=shape)
        np.testing.assert_allclose(a.end, test.P[test.index("goal")], atol=1e-9, err_msg=shape)


def test_initial_frame_undoes_the_environment_from_the_initial_state_alone(two_shapes):
    rng = np.random.default_rng(7)
    for d in two_shapes["Angle"][:3]:
        x = initial_frame(d)
        np.testing.assert_allclose(x[0], [-FRAME_SPAN, 0.0], atol=1e-9)
        np.testing.assert_allclose(x[-1], [0.0, 0.0], atol=1e-9)
        for _ in range(3):                         # any rotation, scale and placement gives the same frame
            np.testing.assert_allclose(initial_frame(lasa.random_environment(d, rng)), x, atol=1e-9)
    # the pen relative to the goal, turned (not mirrored) and scaled: x = rel · M with M = k · rotation
    x, rel = initial_frame(d), relative(d)
    M = np.linalg.lstsq(rel, x, rcond=None)[0]
    k = FRAME_SPAN / np.linalg.norm(rel[0])
    np.testing.assert_allclose(rel @ M, x, atol=1e-9)
    np.testing.assert_allclose(M @ M.T, k ** 2 * np.eye(2), atol=1e-9)
    assert np.linalg.det(M) > 0


def test_initial_frame_rejects_a_pen_starting_on_the_goal():
    from pft import Trajectory
    still = Trajectory.from_arrays([0.0, 1.0], np.zeros((2, 2, 2)), names=lasa.POINT_NAMES)
    with pytest.raises(ValueError, match="traj: the pen starts on the goal"):
        initial_frame(still)


def test_baselines_get_the_initial_frame_in_random_environments_only():
    assert make_method("dtw", env="clean").frame is relative
    assert all(make_method(m, env="random").frame is initial_frame for m in METHODS if not m.startswith("pft"))
    with pytest.raises(ValueError, match="env: unknown environments 'moon'"):
        make_method("dtw", env="moon")


def test_shape_lists():
    assert len(lasa.SHAPES) == 26 and len(lasa.MULTI_SHAPES) == 4
    assert set(lasa.SHAPES).isdisjoint(lasa.MULTI_SHAPES)


# -- baselines ------------------------------------------------------------------

def test_dtw_open_end_hand_computed():
    q = np.array([[0.0], [2.0]])
    r = np.array([[0.0], [1.0], [2.0], [9.0]])
    # best path (0,0) (1,1) (1,2): costs 0 + 1 + 0 over 3 cells
    assert dtw_open_end(q, r) == pytest.approx(1.0 / 3.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dtw_nearest_online_equals_reference(seed):
    rng = np.random.default_rng(seed)
    refs = {"a": [rng.normal(size=(n, 2)) for n in (4, 9)], "b": [rng.integers(0, 3, size=(6, 2)).astype(float)]}
    query = rng.integers(0, 3, size=(8, 2)).astype(float)   # integer data exercises ties
    model = DTWNearest().fit(refs)
    for n in range(1, len(query) + 1):
        scores = model.update(query[n - 1])
        want = [-min(dtw_open_end(query[:n], r) for r in refs[label]) for label in ("a", "b")]
        np.testing.assert_allclose(scores, want)
    assert model.labels_ == ["a", "b"]


def test_euclidean_nearest_hand_computed():
    model = EuclideanNearest().fit({"a": [np.array([[0.0, 0.0], [1.0, 0.0]])], "b": [np.array([[3.0, 4.0]])]})
    np.testing.assert_allclose(model.update(np.array([0.0, 0.0])), [0.0, -5.0])
    # second sample: a's distance 1, b past its end keeps its last sample (3, 4): distance √13
    np.testing.assert_allclose(model.update(np.array([1.0, 1.0])), [-0.5, -(5.0 + 13.0 ** 0.5) / 2])
    model.start()
    np.testing.assert_allclose(model.update(np.array([3.0, 4.0])), [-5.0, 0.0])


def test_nearest_validates():
    with pytest.raises(RuntimeError, match="call fit"):
        DTWNearest().update(np.zeros(2))
    model = DTWNearest().fit({"a": [np.zeros((3, 2))]})
    with pytest.raises(ValueError, match=r"x: expected shape \(2,\)"):
        model.update(np.zeros(3))
    with pytest.raises(ValueError, match="same n_dims"):
        EuclideanNearest().fit({"a": [np.zeros((3, 2))], "b": [np.zeros((3, 3))]})


def test_observations_with_velocity():
    X = np.array([[0.0, 1.0], [2.0, 1.0], [3.0, 0.0]])
    np.testing.assert_array_equal(observations(X, velocity=False), X)
    np.testing.assert_array_equal(observations(X, velocity=True)[:, 2:], [[0.0, 0.0], [2.0, 0.0], [1.0, -1.0]])


@pytest.mark.parametrize("velocity", [False, True])
def test_hmm_online_forward_equals_hmmlearn_score(two_shapes, velocity):
    train = {s: [d.P[:, 0] for d in demos[1:]] for s, demos in two_shapes.items()}
    model = LeftRightHMM(n_states=10, velocity=velocity, n_iter=5, rng=0).fit(train)
    X = two_shapes["Sine"][0].P[:, 0]
    for x in X:
        scores = model.update(x)
    want = [m.score(observations(X, velocity)) for m in model.models_]
    np.testing.assert_allclose(scores, want, rtol=1e-9)
    assert model.labels_[int(np.argmax(scores))] == "Sine"
    # left to right: the chain starts in state 0 and never moves back
    trans = model.models_[0].transmat_
    np.testing.assert_array_equal(np.tril(trans, -1), 0.0)
    assert model.models_[0].startprob_[0] == 1.0


# -- metrics and the benchmark command ------------------------------------------

def test_summarize_hand_computed():
    # 20 samples: 25 % → sample 5 (index 4), 50 % → index 9; "from 5 %" starts at index 0
    right = ["A"] * 20
    late = ["B"] * 10 + ["A"] * 10
    runs = [Run("A", 0, right, [1e-5] * 20), Run("A", 1, late, [3e-5] * 20)]
    r = summarize(runs)
    assert r["acc@25"] == 0.5 and r["acc@50"] == 0.5 and r["acc@75"] == 1.0 and r["acc@100"] == 1.0
    assert r["mean_frac_correct"] == pytest.approx((1.0 + 0.5) / 2)
    assert r["t_update_s"] == pytest.approx(2e-5)
    assert per_shape(runs)["A"]["confused_with"] == {"B": 0.25}


def test_frac_correct_counts_from_five_percent():
    # 40 samples: from 5 % is index 1 on; the first sample's miss does not count
    assert frac_correct(["B"] + ["A"] * 39, "A") == 1.0
    assert frac_correct(["B", "B"] + ["A"] * 38, "A") == pytest.approx(38 / 39)


def test_select_scoring_sees_only_the_training_demos_and_keeps_the_first_of_equals():
    from pft import TaskLibrary
    data = lasa.load(["Angle", "Sine"], n_samples=30)
    train = {s: demos[:3] for s, demos in data.items()}
    seen = []

    def learn(subset):
        seen.append({s: [id(d) for d in demos] for s, demos in subset.items()})
        lib = TaskLibrary()
        for shape, demos in subset.items():
            lib.learn_activity(shape, demos, n_envs=2, rng=0, calibrate=False)
        return lib
    same = [{"prior": "thesis", "position_spread": 0.0}, {"prior": "thesis"}]   # one scoring, spelled twice
    assert select_scoring(train, learn, same) == same[0]
    allowed = {s: {id(d) for d in demos} for s, demos in train.items()}
    assert len(seen) == 3   # one library per held-out demo number
    for i, subset in enumerate(seen):
        for s, ids in subset.items():
            assert set(ids) == allowed[s] - {id(train[s][i])}
    picked = select_scoring(train, learn, [{"prior": "time", "position_spread": 0.1}])
    assert picked == {"prior": "time", "position_spread": 0.1}


def test_select_scoring_validates():
    data = lasa.load(["Angle"], n_samples=30)
    with pytest.raises(ValueError, match="two demos per shape"):
        select_scoring({"Angle": data["Angle"][:1]}, lambda subset: None, [{}])
    with pytest.raises(ValueError, match="a candidate"):
        select_scoring({"Angle": data["Angle"][:3]}, lambda subset: None, [])


@pytest.mark.parametrize("env", ["clean", "random"])
def test_bench_quick_writes_every_field(tmp_path, env):
    out = tmp_path / "lasa.json"
    methods = ["pft", "dtw", "teaser"]   # one of each kind: with a decision, without, the early classifier
    proc = subprocess.run([sys.executable, "-m", "pft_cli.main", "bench", "lasa", "--quick", "--env", env,
                           "--methods", ",".join(methods), "--json", str(out), "--out", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "acc@25" in proc.stdout
    assert ("rotated, scaled and translated at random (±180°, ×0.5–2, ±100 mm)" in proc.stdout) == (env == "random")
    assert ("baselines on pen − landmark turned and scaled by the initial state" in proc.stdout) == (env == "random")
    doc = json.loads(out.read_text())
    assert doc["config"]["env"] == env
    assert (tmp_path / ("lasa-quick.md" if env == "clean" else "lasa-random-quick.md")).exists()
    results = doc["results"]
    assert set(results) == set(methods) and "settle %" in proc.stdout
    for method, r in results.items():
        for key in ("acc@25", "acc@50", "acc@75", "acc@100", "mean_frac_correct", "settle"):
            assert 0.0 <= r[key] <= 1.0, (method, key)
        if method == "dtw":
            assert r["decided"] is r["dec_early"] is r["dec_acc"] is r["dec_err"] is None
        else:
            assert 0.0 <= r["dec_err"] <= r["decided"] <= 1.0, method
        assert r["t_update_s"] > 0.0
