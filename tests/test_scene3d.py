"""A 3-D scene under gravity: reach from above a cup to above a bin with the tool pointing down.

The tool-down orientation is a half turn about x, where w ≈ 0 and the canonical (w ≥ 0) sign that
drivers publish flips from sample to sample. Rotating the whole scene about the vertical must change
no motion variable and no recognition; a clockwise arc must stay clockwise in a new environment.
"""

import dataclasses

import numpy as np
import pytest

from pft import Recognizer, State, TaskLibrary, Trajectory, identify_motion_variables
from pft.geometry import axis_angle, qcanonical, qmul, qrotate
from pft.library import random_environments

DOWN = np.array([0.0, 1.0, 0.0, 0.0])   # the tool pointing down
UP = np.array([0.0, 0.0, 1.0])
NAMES = ("effector", "cup", "bin")


def _min_jerk(u):
    return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5


def reach(rng, sense, heading=None, drop=0.0):
    """One reach from 0.12 above a cup to 0.15 above a bin about 0.5 away, lifting 0.08 in the middle,
    along an arc that bulges 0.15 to the right of the travel direction and so turns counter-clockwise
    seen from above (``sense`` +1), or to the left, turning clockwise (−1). The bin sits ``drop``
    below the cup; cup and bin stand upright at random yaws; the tool points down with 0.6° of noise;
    quaternions are published with w ≥ 0."""
    n = int(rng.integers(36, 44))
    heading = rng.uniform(-0.5, 0.5) if heading is None else heading
    cup = np.r_[rng.uniform(-0.2, 0.2, 2), 0.0]
    bin_ = cup + rng.uniform(0.45, 0.55) * np.array([np.cos(heading), np.sin(heading), 0.0]) - [0, 0, drop]
    start, end = cup + 0.12 * UP, bin_ + 0.15 * UP
    u = np.linspace(0.0, 1.0, n)
    s = _min_jerk(u)[:, None]
    chord = end - start
    left = np.cross(UP, chord) / np.linalg.norm(np.cross(UP, chord))
    bulge = np.sin(np.pi * s)
    eff = start + s * chord - sense * 0.15 * bulge * left + 0.08 * bulge * UP + rng.normal(0, 0.002, (n, 3))
    P = np.stack([eff, np.broadcast_to(cup, (n, 3)), np.broadcast_to(bin_, (n, 3))], axis=1)
    noise = axis_angle(rng.normal(size=(n, 3)), np.deg2rad(0.6) * rng.standard_normal(n))
    yaws = axis_angle(np.tile(UP, (2, 1)), rng.uniform(-np.pi, np.pi, 2))
    Q = np.stack([qmul(noise, DOWN), np.broadcast_to(yaws[0], (n, 4)), np.broadcast_to(yaws[1], (n, 4))], axis=1)
    return Trajectory.from_arrays(np.arange(n) * 0.05, P, qcanonical(Q), NAMES)


def rotated(traj, angle):
    """``traj`` with the whole scene turned by ``angle`` about the vertical through the origin,
    republished with w ≥ 0."""
    r = axis_angle(UP, angle)
    return Trajectory.from_arrays(traj.t, qrotate(r, traj.P), qcanonical(qmul(r, traj.Q)), traj.names)


def rotated_state(state, angle):
    r = axis_angle(UP, angle)
    return State.from_arrays(state.t, qrotate(r, state.P), qcanonical(qmul(r, state.Q)), state.names)


def _sense(P):
    """+1 counter-clockwise seen from above, −1 clockwise (signed area with the chord back to the start)."""
    x, y = P[:, 0], P[:, 1]
    return np.sign(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@pytest.fixture(scope="module")
def demos():
    rng = np.random.default_rng(11)
    return {"cw": [reach(rng, -1) for _ in range(8)], "ccw": [reach(rng, +1) for _ in range(8)]}


def test_tool_down_and_upright_points_make_orientation_variables_relevant(demos):
    mv = identify_motion_variables(demos["cw"])
    for key in (("Q", "absStart", "effector"), ("Q", "absEnd", "effector"), ("Q", "relInit", "effector"),
                ("Q", "relEffStart", "cup"), ("Q", "relEffEnd", "bin")):
        v = mv.get(*key)
        assert v.relevant and v.spread < 0.3 * v.threshold, (key, v.spread)
    mean = mv.get("Q", "absStart", "effector").mean
    assert abs(mean @ DOWN) == pytest.approx(1.0, abs=1e-4)
    np.testing.assert_allclose(mv.get("Q", "relEffStart", "cup").mean, UP, atol=0.02)   # cup below the tool
    assert not mv.get("Q", "relEffStart", "bin").relevant   # the bin's yaw is random


def test_rotating_the_scene_about_the_vertical_changes_no_motion_variable(demos):
    base = identify_motion_variables(demos["cw"])
    for angle in np.random.default_rng(0).uniform(-np.pi, np.pi, 6):
        mv = identify_motion_variables([rotated(d, angle) for d in demos["cw"]])
        assert [v.key for v in mv.variables] == [v.key for v in base.variables]
        assert [v.relevant for v in mv.variables] == [v.relevant for v in base.variables]
        # the P thresholds follow the motion's diameter, which no rotation changes
        np.testing.assert_allclose([v.threshold for v in mv.variables], [v.threshold for v in base.variables],
                                   rtol=1e-12)
        np.testing.assert_allclose([v.spread for v in mv.variables], [v.spread for v in base.variables],
                                   rtol=1e-6, atol=1e-12)
        assert mv.static_points == base.static_points
        for v in mv.variables:
            if v.kind == "Q" and v.mode.startswith("relEff"):
                np.testing.assert_allclose(v.mean, base.get(*v.key).mean, atol=1e-9)


def _library(demos, angle, **kwargs):
    envs = random_environments(demos["cw"], 4, rng=0)
    lib = TaskLibrary()
    for label, group in demos.items():
        lib.learn_activity(label, [rotated(d, angle) for d in group],
                           envs=[rotated_state(e, angle) for e in envs], **kwargs)
    return lib


def _run(lib, trial):
    """The recognition result after every sample of ``trial``."""
    return list(Recognizer(lib, trial.initial_state()).run(trial))


def _recognize(lib, trial):
    return _run(lib, trial)[-1]


def test_rotating_the_scene_about_the_vertical_changes_no_recognition(demos):
    rng = np.random.default_rng(12)
    trials = [("cw", reach(rng, -1)), ("ccw", reach(rng, +1)), ("cw", reach(rng, -1)), ("ccw", reach(rng, +1))]
    lib = _library(demos, 0.0)
    base = [_run(lib, trial) for _, trial in trials]
    for (label, _), results in zip(trials, base):
        assert results[-1].best == label, (label, results[-1].loglik)
        assert results[-1].progress[label] > 0.8
    for angle in np.random.default_rng(1).uniform(-np.pi, np.pi, 3):
        lib = _library(demos, angle)
        for (label, trial), want in zip(trials, base):
            got = _run(lib, rotated(trial, angle))
            assert [r.loglik.keys() for r in got] == [r.loglik.keys() for r in want]
            # every sample's log-likelihoods, equal up to the kernel's float32 inverse: 1e-6 × max(|ll|, 1)
            np.testing.assert_allclose([list(r.loglik.values()) for r in got],
                                       [list(r.loglik.values()) for r in want], rtol=1e-6, atol=1e-6)
            np.testing.assert_array_equal([r.n_star for r in got], [r.n_star for r in want])


def test_clockwise_and_counter_clockwise_stay_apart_in_new_headings_under_gravity(demos):
    lib = _library(demos, 0.0)
    rng = np.random.default_rng(13)
    for heading in (np.pi, np.pi / 2, -2.5):        # far outside the demonstrated headings (±0.5 rad)
        for label, sense in (("cw", -1), ("ccw", +1)):
            trial = reach(rng, sense, heading=heading, drop=0.01)
            tubes = lib.tubes_from_here(trial.initial_state())
            assert _sense(tubes[label].positions) == sense
            assert _recognize(lib, trial).best == label


def test_the_thesis_minimal_rotation_turns_a_reversed_arc_upside_down(demos):
    lib = _library(demos, 0.0, gravity=None)
    built = lib["cw"].tube_anchors[0]
    assert len(lib["cw"].tubes) == 1 and built.end[2] > built.start[2]    # the tube's reach rises
    span = built.end - built.start
    # the reverse heading, the bin 15 cm lower so that the reach descends: the minimal rotation is a
    # near half turn about a horizontal axis
    rng = np.random.default_rng(14)
    trial = reach(rng, -1, heading=np.arctan2(span[1], span[0]) + np.pi, drop=0.15)
    tube = lib.tubes_from_here(trial.initial_state())["cw"]
    P = tube.positions
    assert _sense(P) == +1                              # the clockwise tube now turns counter-clockwise
    assert _lift(P) < -0.02                            # and dips where the motion lifts
    upright = _library(demos, 0.0)
    assert lib["cw"].gravity is None and upright["cw"].gravity == (0.0, 0.0, 1.0)
    P = upright.tubes_from_here(trial.initial_state())["cw"].positions
    assert _sense(P) == -1 and _lift(P) > 0.02


def _lift(P):
    """Mean height of a path above the straight line from its start to its end, at the same progress
    along that line."""
    chord = P[-1] - P[0]
    along = np.clip((P - P[0]) @ chord / (chord @ chord), 0.0, 1.0)
    return float(np.mean(P[:, 2] - (P[0, 2] + along * chord[2])))


def beside_bowl(rng, yaw):
    """Cup in hand from 0.12 above the cup to beside a bowl, ``[-0.07, 0, 0.12]`` from it in the frame
    of a scene turned by ``yaw`` about the vertical; the tool points down, turned with the scene."""
    n = int(rng.integers(30, 36))
    turn = axis_angle(UP, yaw)
    cup = np.r_[rng.uniform(-0.2, 0.2, 2), 0.0]
    bowl = cup + qrotate(turn, np.r_[rng.uniform(0.3, 0.4), rng.uniform(-0.1, 0.1), 0.0])
    start, end = cup + 0.12 * UP, bowl + qrotate(turn, np.array([-0.07, 0.0, 0.12]))
    s = _min_jerk(np.linspace(0.0, 1.0, n))[:, None]
    eff = start + s * (end - start) + rng.normal(0, 0.001, (n, 3))
    P = np.stack([eff, np.broadcast_to(bowl, (n, 3))], axis=1)
    noise = axis_angle(rng.normal(size=(n, 3)), np.deg2rad(0.6) * rng.standard_normal(n))
    tool = qmul(noise, qmul(turn, DOWN))
    Q = np.stack([tool, np.broadcast_to(turn, (n, 4))], axis=1)
    return Trajectory.from_arrays(np.arange(n) * 0.05, P, qcanonical(Q), ("effector", "bowl"))


def test_an_offset_to_a_point_in_the_frame_the_tool_starts_in_is_relevant_under_gravity():
    from pft.normalize import GRAVITY, anchors
    rng = np.random.default_rng(5)
    demos = [beside_bowl(rng, yaw) for yaw in rng.uniform(-np.pi, np.pi, 10)]
    world = identify_motion_variables(demos)   # the thesis' world frame: the offset turns with every scene
    assert not world.get("P", "relEffEnd", "bowl").relevant
    mv = identify_motion_variables(demos, gravity=GRAVITY)
    v = mv.get("P", "relEffEnd", "bowl")
    assert v.relevant and v.spread < 0.3 * v.threshold, (v.spread, v.threshold)
    for yaw in (-2.5, 0.4, 3.0):
        trial = beside_bowl(rng, yaw)
        got = anchors(mv, trial.initial_state())
        np.testing.assert_allclose(got.end, trial.P[-1, 0], atol=0.01)
    again = mv.from_dict(mv.to_dict())   # the heading frame is saved with the variables
    np.testing.assert_allclose(again.heading_ref, mv.heading_ref)
    np.testing.assert_allclose(anchors(again, trial.initial_state()).end, got.end)


def test_a_bad_gravity_or_heading_frame_is_named():
    rng = np.random.default_rng(2)
    demos = [beside_bowl(rng, yaw) for yaw in (0.0, 1.0, 2.0)]
    with pytest.raises(ValueError, match="gravity"):
        identify_motion_variables(demos, gravity=[0.0, 0.0, 0.0])
    d = identify_motion_variables(demos, gravity=UP).to_dict()
    with pytest.raises(ValueError, match="heading_ref must be 4 finite numbers"):
        type(identify_motion_variables(demos)).from_dict({**d, "heading_ref": [1.0, float("nan"), 0.0, 0.0]})


def test_a_plans_end_offset_is_turned_into_the_frame_of_its_first_activity():
    from pft.plan_tube import plan_features
    rng = np.random.default_rng(4)
    mv = identify_motion_variables([beside_bowl(rng, yaw) for yaw in rng.uniform(-np.pi, np.pi, 10)], gravity=UP)
    turned = dataclasses.replace(mv, heading_ref=qmul(axis_angle(UP, 0.5), mv.heading_ref))
    plan = plan_features(turned, mv, [turned, mv])
    v, w = plan.get("P", "relEffEnd", "bowl"), mv.get("P", "relEffEnd", "bowl")
    np.testing.assert_allclose(v.mean, qrotate(axis_angle(UP, 0.5), w.mean), atol=1e-12)
    world = plan_features(identify_motion_variables([beside_bowl(rng, 0.0) for _ in range(4)], gravity=UP), mv, [mv])
    assert world.heading_ref is None and not world.get("P", "relEffEnd", "bowl").relevant
