"""The 3-D tabletop world: shapes, units, canonical quaternions, gripper and carried objects, pairs, seeding;
and `pft bench wam --quick` / `pft bench world3d --quick` end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pft.datasets import world3d as w
from pft.geometry import qangle, qinv, qmul, quat_to_matrix

ROOT = Path(__file__).resolve().parents[1]
QUIET = w.Variability(sensor=0.0, orientation=0.0)   # pair members compared without white noise


@pytest.fixture(scope="module")
def demos():
    return {m: w.generate(m, 2, rng=7) for m in w.MOTIONS}


def test_motion_sets():
    assert len(w.WAM_MOTIONS) == 5 and len(w.PR2_MOTIONS) == 9
    assert set(w.MOTIONS) == set(w.WAM_MOTIONS) | set(w.PR2_MOTIONS) | set(w.PAIR_MOTIONS)
    assert all(a in w.MOTIONS and b in w.MOTIONS for a, b in w.PAIRS.values())


def test_shapes_units_and_sampling(demos):
    for motion, trajs in demos.items():
        for t in trajs:
            assert t.names == w.NAMES
            assert t.P.shape == (t.n_steps, len(w.NAMES), 3) and t.Q.shape == (t.n_steps, len(w.NAMES), 4)
            assert t.has_orientation and set(t.D) == {"gripper"}
            np.testing.assert_allclose(np.diff(t.t), w.SAMPLE_PERIOD)
            assert 1.2 < t.duration < 10.0, motion
            # metres: the effector stays above the table and within reach of the arm
            assert t.P[:, 0, 2].min() > 0.0 and t.P[:, :, 2].max() < 0.7, motion
            reach = np.linalg.norm(t.P[:, :, :2], axis=-1)
            assert 0.1 < reach.min() and reach.max() < 1.0, motion


def test_quaternions_canonical_and_flip_with_the_tool_down(demos):
    for trajs in demos.values():
        for t in trajs:
            assert np.all(t.Q[..., 0] >= 0.0)
            np.testing.assert_allclose(np.linalg.norm(t.Q, axis=-1), 1.0, atol=1e-9)
    t = demos["move_left"][0]
    # tool down has w = 0: the published sign of x flips between samples although the rotation barely moves
    assert np.any(np.diff(np.sign(t.Q[:, 0, 1])) != 0)
    assert np.max(qangle(t.Q[1:, 0], t.Q[:-1, 0])) < np.deg2rad(10.0)


def test_tool_points_down_by_default(demos):
    for motion in ("move_left", "reach", "wind_cable", "anchor_lr", "stir"):
        tool_axis = quat_to_matrix(demos[motion][0].Q[:, 0])[..., 2]   # the gripper's z axis
        assert np.all(tool_axis[:, 2] < -0.9), motion


def test_gripper_semantics(demos):
    g = {m: [t.D["gripper"] for t in trajs] for m, trajs in demos.items()}
    for grip in g["ball_to_bin"]:
        assert grip[0] == 0 and grip[-1] == 0 and grip.max() == 1
        assert np.count_nonzero(np.diff(grip)) == 2          # closes once, opens once
    for motion in ("wind_cable", "anchor_rl", "pour_into", "shake", "stir"):
        assert all(np.all(grip == 1) for grip in g[motion]), motion
    assert all(np.all(grip == 0) for grip in g["reach"] + g["move_left"] + g["go_home"])
    assert all(grip[0] == 0 and grip[-1] == 1 for grip in g["grasp"])
    assert all(grip[0] == 1 and grip[-1] == 0 for grip in g["put_on_table"])


def _relative_pose(t, b):
    R = quat_to_matrix(t.Q[:, 0])
    return np.einsum("nji,nj->ni", R, t.P[:, b] - t.P[:, 0]), qmul(qinv(t.Q[:, 0]), t.Q[:, b])


def test_carried_object_follows_the_effector():
    env = w.random_environment(3)
    t = w.demonstrate("ball_to_bin", env, variability=QUIET, rng=4)
    b = t.index("ball")
    held = np.flatnonzero(t.D["gripper"] == 1)
    k0, k1 = held[0], held[-1]
    assert np.abs(t.P[:k0 + 1, b] - t.P[0, b]).max() == 0.0               # still until grasped
    offset, rel = _relative_pose(t, b)
    assert np.abs(offset[held] - offset[k0]).max() < 1e-9                  # rigid while held
    assert np.all(qangle(rel[held], rel[k0]) < 1e-6)
    assert np.linalg.norm(t.P[k1, b] - t.P[k0, b]) > 0.1                   # it was carried
    assert np.abs(t.P[k1:, b] - t.P[k1, b]).max() == 0.0                   # stays where released
    bin_ = t.P[0, t.index("bin")]
    assert np.linalg.norm(t.P[-1, b, :2] - bin_[:2]) < 0.06                # over the bin
    others = [i for i in range(1, len(w.NAMES)) if i != b]
    np.testing.assert_allclose(t.P[:, others], t.P[:1, others].repeat(t.n_steps, axis=0))


def test_cup_tilts_with_the_wrist_when_pouring():
    t = w.demonstrate("pour_into", w.random_environment(5), variability=QUIET, rng=5)
    c = t.index("cup")
    assert np.all(t.D["gripper"] == 1)
    up = quat_to_matrix(t.Q[:, c])[..., 2]               # the cup's axis
    assert up[0, 2] > 0.99 and up[-1, 2] < 0.0            # upright, then tilted past horizontal
    assert qangle(t.Q[0, 0], t.Q[-1, 0]) == pytest.approx(w.POUR_TILT, abs=0.15)


def _pair(a, b, env, variability, seed=11):
    return (w.demonstrate(a, env, variability=variability, rng=seed),
            w.demonstrate(b, env, variability=variability, rng=seed))


def test_gripper_pair_differs_only_by_the_gripper():
    ta, tb = _pair(*w.PAIRS["gripper"], w.random_environment(1), w.Variability())
    np.testing.assert_array_equal(ta.t, tb.t)
    np.testing.assert_array_equal(ta.P[:, 0], tb.P[:, 0])
    np.testing.assert_array_equal(ta.Q[:, 0], tb.Q[:, 0])
    assert np.all(ta.D["gripper"] == 0) and tb.D["gripper"][-1] == 1
    # the closing hand holds the cup where it stands
    np.testing.assert_allclose(ta.P[:, 1:], tb.P[:, 1:], atol=1e-3)


def test_wrist_pair_differs_only_by_the_wrist():
    ta, tb = _pair(*w.PAIRS["wrist"], w.random_environment(2), w.Variability())
    np.testing.assert_array_equal(ta.t, tb.t)
    np.testing.assert_array_equal(ta.P[:, 0], tb.P[:, 0])
    np.testing.assert_array_equal(ta.D["gripper"], tb.D["gripper"])
    tilt = qangle(ta.Q[:, 0], tb.Q[:, 0])
    assert tilt[0] < 1e-9 and tilt[-1] == pytest.approx(w.POUR_TILT, abs=1e-6)


def test_sense_pair_is_a_mirror_image():
    env = w.random_environment(4)
    ta, tb = _pair(*w.PAIRS["sense"], env, QUIET)
    np.testing.assert_array_equal(ta.t, tb.t)
    np.testing.assert_array_equal(ta.D["gripper"], tb.D["gripper"])
    bowl = env.scene_position("bowl")
    a, b = env.to_scene(ta.P[:, 0]) - bowl, env.to_scene(tb.P[:, 0]) - bowl
    np.testing.assert_allclose(b, a * [1.0, -1.0, 1.0], atol=1e-12)
    turns = np.unwrap(np.arctan2(a[:, 1], a[:, 0]))
    assert turns[-1] - turns[0] > 5 * np.pi                                 # counter-clockwise, three times


def test_random_scenes_vary_in_yaw_and_fixed_scene_is_fixed():
    envs = [w.random_environment(s) for s in range(30)]
    yaws = np.array([e.yaw for e in envs])
    assert yaws.min() < -2.0 and yaws.max() > 2.0
    for e in envs:
        pts = np.array([e.layout[n] for n in w.OBJECTS])
        gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[np.triu_indices(len(pts), 1)]
        assert gaps.min() >= 0.13 - 1e-12
        np.testing.assert_allclose(e.to_scene(e.to_world(np.eye(3))), np.eye(3), atol=1e-12)
    fixed = w.generate("wind_cable", 2, env="fixed", rng=0)
    np.testing.assert_array_equal(fixed[0].P[0, 1:], fixed[1].P[0, 1:])


def test_go_home_ends_at_the_home_pose_in_any_scene():
    for seed in range(4):
        t = w.demonstrate("go_home", w.random_environment(seed), variability=QUIET, rng=seed)
        assert np.linalg.norm(t.P[-1, 0] - w.HOME) < 0.05
        assert qangle(t.Q[-1, 0], w.TOOL_DOWN) < 0.15


def test_determinism_per_seed():
    a, b = w.generate("anchor_lr", 2, rng=5), w.generate("anchor_lr", 2, rng=5)
    c = w.generate("anchor_lr", 2, rng=6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.P, y.P)
        np.testing.assert_array_equal(x.Q, y.Q)
        np.testing.assert_array_equal(x.D["gripper"], y.D["gripper"])
    assert a[0].n_steps != c[0].n_steps or not np.array_equal(a[0].P, c[0].P)


def test_noise_scales_variability():
    quiet = w.generate("move_left", 1, noise=0.0, rng=1)[0]
    np.testing.assert_allclose(np.linalg.norm(np.diff(quiet.P[:, 0], axis=0), axis=1).sum(), 0.2, atol=1e-6)
    assert w.Variability().scaled(2.0).sensor == pytest.approx(0.002)
    assert w.Variability(pause=0.8).scaled(2.0).pause == 1.0


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="motion"):
        w.generate("juggle", 1)
    with pytest.raises(ValueError, match="env"):
        w.generate("stir", 1, env="moon")
    with pytest.raises(ValueError, match="n:"):
        w.generate("stir", -1)
    with pytest.raises(ValueError, match="Variability.sensor"):
        w.Variability(sensor=-1.0)
    with pytest.raises(ValueError, match="dt"):
        w.demonstrate("stir", w.fixed_environment(), dt=0.0)
    with pytest.raises(TypeError, match="variability"):
        w.demonstrate("stir", w.fixed_environment(), variability=replace)


@pytest.mark.parametrize("bench", ["wam", "world3d"])
def test_bench_quick_writes_every_field(tmp_path, bench):
    out = tmp_path / f"{bench}.json"
    proc = subprocess.run([sys.executable, "-m", "pft_cli.main", "bench", bench, "--quick", "--json", str(out),
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(out.read_text())["results"]
    assert set(results) == {"pft", "pft_free", "hmm_vel", "dtw"}
    for method, rows in results.items():
        assert "total" in rows
        for motion, r in rows.items():
            assert set(r) >= {"correct", "n", "pct_time", "acc@25", "acc@50", "acc@75", "acc@100", "t_update_s"}
            assert 0 <= r["correct"] <= r["n"] and r["n"] > 0, (method, motion)
            assert r["acc@100"] == pytest.approx(100.0 * r["correct"] / r["n"])
            assert 0.0 <= r["pct_time"] <= 100.0 and r["t_update_s"] > 0.0
    if bench == "world3d":   # where acc@25 is lost: what each motion is taken for, one row per method and motion
        text = (tmp_path / "world3d-quick.md").read_text()
        assert "labels after 25 % of the motion" in text and "| pft | grasp |" in text
