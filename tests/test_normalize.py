import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pft import State, Trajectory, identify_motion_variables
from pft.geometry import IDENTITY, axis_angle, diameter, qmul, qnormalize, rotation_2d
from pft.normalize import (GRAVITY, MIN_SPAN_RATIO, Anchors, anchors, channel_maps, check_gravity,
                           normalize_orientations, normalize_positions, orientation_map, position_map)

Z = [0.0, 0.0, 1.0]


def target(start, end=None, q_start=IDENTITY, q_end=None):
    return Anchors(np.asarray(start, float), None if end is None else np.asarray(end, float),
                   np.asarray(q_start, float), None if q_end is None else np.asarray(q_end, float))


def same_rotations(p, q, atol=1e-9):
    """Rows of p and q are the same rotations (equal up to sign)."""
    p, q = np.atleast_2d(p), np.atleast_2d(q)
    err = np.minimum(np.linalg.norm(p - q, axis=-1), np.linalg.norm(p + q, axis=-1))
    assert np.all(err < atol), (p, q)


# -- positions: hand-computed ---------------------------------------------------------------------

def test_2d_scale_translate_rotate_onto_new_start_and_end():
    # (0,0) → (1,0) with a detour through (0.5, 0.5), onto A = (2,3), B = (2,5):
    # scale 2, rotate +90°, translate to A; the detour point lands at A + 2·R90·(0.5, 0.5) = (1, 4)
    P = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
    out = normalize_positions(P, target([2.0, 3.0], [2.0, 5.0]))
    assert out.shape == (3, 2)
    np.testing.assert_allclose(out, [[2.0, 3.0], [1.0, 4.0], [2.0, 5.0]], atol=1e-12)
    sim = position_map(P[0], P[-1], target([2.0, 3.0], [2.0, 5.0]), extent=1.0)
    assert sim.scale == pytest.approx(2.0)
    np.testing.assert_allclose(sim.R, rotation_2d(np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(sim.linear, 2.0 * rotation_2d(np.pi / 2), atol=1e-12)


def test_3d_scale_translate_rotate_onto_new_start_and_end_without_gravity():
    # (0,0,0) → (1,0,0) via (0.5, 0.5, 0), onto (1,1,1) → (1,1,3): scale 2 and the minimal
    # rotation x → z (a quarter turn about −y), which keeps y and sends x to z: via → (1, 2, 2)
    P = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
    out = normalize_positions(P, target([1.0, 1.0, 1.0], [1.0, 1.0, 3.0]), gravity=None)
    assert out.shape == (3, 3)
    np.testing.assert_allclose(out, [[1.0, 1.0, 1.0], [1.0, 2.0, 2.0], [1.0, 1.0, 3.0]], atol=1e-12)


def test_3d_under_gravity_rotates_about_the_vertical_only():
    # (0,0,0) → (1,0,0) via (0.5, 0.5, 0.2), onto (1,1,1) → (1,3,1.5): a quarter turn about +z and
    # scale |(0, 2, 0.5)|; the end keeps its height (it misses the target by the height difference)
    P = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.2], [1.0, 0.0, 0.0]])
    tgt = target([1.0, 1.0, 1.0], [1.0, 3.0, 1.5])
    sim = position_map(P[0], P[-1], tgt, extent=1.0)
    s = np.sqrt(4.25)
    assert sim.scale == pytest.approx(s)
    np.testing.assert_allclose(sim.R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    out = normalize_positions(P, tgt)
    np.testing.assert_allclose(out, [[1.0, 1.0, 1.0], [1.0 - 0.5 * s, 1.0 + 0.5 * s, 1.0 + 0.2 * s],
                                     [1.0, 1.0 + s, 1.0]], atol=1e-12)
    # another vertical axis (gravity along y, either sign): x turns onto the horizontal part −z, about y
    np.testing.assert_allclose(position_map(P[0], P[-1], target([0, 0, 0], [0.0, 0.3, -1.0]), 1.0,
                                            gravity=[0.0, -2.0, 0.0]).R, [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],
                               atol=1e-12)


def test_a_vertical_motion_keeps_its_heading_under_gravity():
    P = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.5], [0.0, 0.0, 1.0]])      # a lift with a bulge along +x
    for want in ([0.5, 0.5, 2.0], [0.0, 0.0, 2.0]):
        sim = position_map(P[0], P[-1], target([0, 0, 0], want), extent=1.0)
        np.testing.assert_array_equal(sim.R, np.eye(3))
    sideways = position_map(P[0], P[-1], target([0, 0, 0], [2.0, 0.0, 0.0]), extent=1.0)
    np.testing.assert_array_equal(sideways.R, np.eye(3))   # no heading to turn from: not tipped over
    tipped = position_map(P[0], P[-1], target([0, 0, 0], [2.0, 0.0, 0.0]), extent=1.0, gravity=None)
    np.testing.assert_allclose(tipped.R @ [0, 0, 1.0], [1.0, 0, 0], atol=1e-12)


def _sense(P):
    """+1 for a counter-clockwise path seen from above (+z), −1 for clockwise: the sign of the area its
    horizontal projection encloses with the chord back to the start."""
    x, y = P[:, 0], P[:, 1]
    return np.sign(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_a_clockwise_arc_stays_clockwise_under_gravity_and_the_thesis_rotation_can_flip_it():
    # a clockwise half circle over a bowl, from its west rim over the north to its east rim, lifting
    # 0.1 in the middle
    a = np.linspace(np.pi, 0.0, 25)
    arc = np.column_stack([0.2 * np.cos(a), 0.2 * np.sin(a), 0.1 * np.sin(a)])
    assert _sense(arc) == -1
    rng = np.random.default_rng(5)
    for _ in range(20):
        yaw = rng.uniform(-np.pi, np.pi)
        want = 0.4 * np.array([np.cos(yaw), np.sin(yaw), rng.uniform(-0.05, 0.05)])
        start = rng.uniform(-1, 1, 3)
        out = normalize_positions(arc, target(start, start + want))
        assert _sense(out) == -1
        assert np.all(out[1:-1, 2] > np.minimum(out[0, 2], out[-1, 2]))   # still arching upwards
    # the new environment wants the reverse heading and a slightly lower end: the minimal rotation is a
    # half turn about a horizontal axis, which turns the arc upside down and counter-clockwise
    want = np.array([-0.4, 0.0, -0.01])
    thesis = normalize_positions(arc, target([0, 0, 0], want), gravity=None)
    assert _sense(thesis) == 1 and np.all(thesis[1:-1, 2] < 0.0)
    assert _sense(normalize_positions(arc, target([0, 0, 0], want))) == -1
    assert GRAVITY == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0], [1.0, 0.0], [np.nan, 0.0, 1.0], "up"])
def test_bad_gravity_is_rejected_naming_the_field(bad):
    with pytest.raises(ValueError, match="gravity"):
        check_gravity(bad)
    np.testing.assert_allclose(check_gravity([0.0, 0.0, -3.0]), [0.0, 0.0, -1.0])
    assert check_gravity(None) is None


def test_translate_only_without_an_end_or_for_a_loop():
    P = np.array([[1.0, 1.0], [2.0, 3.0], [4.0, 1.0]])
    np.testing.assert_allclose(normalize_positions(P, target([0.0, 0.0])), P - [1.0, 1.0])
    loop = np.array([[1.0, 1.0], [2.0, 3.0], [1.0, 1.0]])  # ends where it started
    np.testing.assert_allclose(normalize_positions(loop, target([0.0, 0.0], [5.0, 5.0])), loop - [1.0, 1.0])
    # extent 4 (the x side), span 0.5 <= MIN_SPAN_RATIO · 4: a loop, so only translated
    assert 0.5 <= MIN_SPAN_RATIO * 4.0
    near_loop = np.array([[0.0, 0.0], [4.0, 1.0], [0.5, 0.0]])
    np.testing.assert_allclose(normalize_positions(near_loop, target([1.0, 1.0], [9.0, 9.0])), near_loop + 1.0)


finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 3).flatmap(lambda k: st.tuples(
    arrays(np.float64, st.tuples(st.integers(2, 8), st.just(k)), elements=finite),
    arrays(np.float64, k, elements=finite), arrays(np.float64, k, elements=finite))))
def test_normalized_positions_start_and_end_at_the_anchors(case):
    P, start, end = case
    extent = diameter(P)
    assume(np.linalg.norm(P[-1] - P[0]) > MIN_SPAN_RATIO * extent + 0.1 and np.linalg.norm(end - start) > 0.1)
    out = normalize_positions(P, target(start, end), gravity=None)
    assert out.shape == P.shape
    np.testing.assert_allclose(out[0], start, atol=1e-9)
    np.testing.assert_allclose(out[-1], end, atol=1e-9)
    # a similarity: distance ratios are kept
    ratio = np.linalg.norm(end - start) / np.linalg.norm(P[-1] - P[0])
    np.testing.assert_allclose(np.linalg.norm(out[1:] - out[0], axis=1),
                               ratio * np.linalg.norm(P[1:] - P[0], axis=1), rtol=1e-9, atol=1e-9)


# -- orientations --------------------------------------------------------------------------------

def test_orientation_offset_then_slerp_hand_case():
    # a constant identity orientation, desired start 90° about x, desired end a further 90° about the
    # world z: the offset is q_start, and the remaining 90° about z is applied 0, ½ and all of the way
    q_start = axis_angle([1.0, 0, 0], np.pi / 2)
    q_end = qmul(axis_angle(Z, np.pi / 2), q_start)
    Q = np.tile(IDENTITY, (3, 1))
    out = normalize_orientations(Q, target([0, 0], q_start=q_start, q_end=q_end))
    assert out.shape == (3, 4)
    same_rotations(out, [q_start, qmul(axis_angle(Z, np.pi / 4), q_start), q_end], atol=1e-12)


def test_orientation_offset_only_without_an_end():
    Q = axis_angle(np.tile(Z, (4, 1)), np.array([0.0, 0.1, 0.2, 0.3]))
    q_start = axis_angle([0.0, 1.0, 0.0], 0.5)
    out = normalize_orientations(Q, target([0, 0], q_start=q_start))
    offset = qmul(q_start, [Q[0, 0], -Q[0, 1], -Q[0, 2], -Q[0, 3]])
    same_rotations(out, qmul(offset, Q), atol=1e-12)
    r = orientation_map(Q, target([0, 0], q_start=q_start))
    assert r.shape == (4, 4)
    same_rotations(r, np.tile(offset, (4, 1)), atol=1e-12)


quats = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(qnormalize)


@settings(max_examples=60, deadline=None)
@given(st.lists(quats, min_size=2, max_size=8), quats, quats)
def test_normalized_orientations_start_and_end_at_the_desired_quaternions(seq, q_start, q_end):
    Q = np.array(seq)
    out = normalize_orientations(Q, target([0.0, 0.0], q_start=q_start, q_end=q_end))
    assert out.shape == Q.shape
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    same_rotations(out[0], q_start, atol=1e-9)
    same_rotations(out[-1], q_end, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.lists(quats, min_size=2, max_size=8), quats, quats, st.lists(st.booleans(), min_size=10, max_size=10))
def test_normalized_orientations_do_not_depend_on_quaternion_signs(seq, q_start, q_end, flips):
    Q = np.array(seq)
    sign = np.where(flips, -1.0, 1.0)
    flipped = Q * sign[:len(Q), None]
    out = normalize_orientations(Q, target([0.0, 0.0], q_start=q_start, q_end=q_end))
    got = normalize_orientations(flipped, target([0.0, 0.0], q_start=sign[-1] * q_start, q_end=sign[-2] * q_end),
                                 source=target([0.0, 0.0], q_start=sign[-3] * Q[0], q_end=sign[-4] * Q[-1]))
    same_rotations(got, out, atol=1e-9)


# -- channel maps: the same normalization as affine maps of pose vectors ---------------------------

def test_channel_maps_reproduce_position_and_orientation_normalization():
    rng = np.random.default_rng(0)
    P = np.cumsum(rng.normal(size=(6, 3)), axis=0)
    Q = qnormalize(IDENTITY + 0.2 * rng.normal(size=(6, 4)))
    tgt = target([1.0, 2.0, 3.0], [4.0, 2.0, 0.0], axis_angle(Z, 0.3), axis_angle([1.0, 0, 0], 1.0))
    A, b = channel_maps(P, Q, tgt)
    assert A.shape == (6, 7, 7) and b.shape == (6, 7)
    assert not np.allclose(A[0, :3, :3], np.eye(3))  # a real scale-rotate, not the loop fallback
    x = np.hstack([P, Q])
    mapped = np.einsum("nij,nj->ni", A, x) + b
    np.testing.assert_allclose(mapped[:, :3], normalize_positions(P, tgt), atol=1e-12)
    np.testing.assert_allclose(mapped[:, 3:], normalize_orientations(Q, tgt), atol=1e-12)
    A2, b2 = channel_maps(P[:, :2], None, target([0.0, 0.0], [1.0, 1.0]))
    assert A2.shape == (1, 2, 2) and b2.shape == (1, 2)
    np.testing.assert_allclose(P[:, :2] @ A2[0].T + b2[0],
                               normalize_positions(P[:, :2], target([0.0, 0.0], [1.0, 1.0])), atol=1e-12)


# -- anchors from motion variables ---------------------------------------------------------------

def test_anchors_of_move_box_to_bin_are_the_box_and_the_bin(carry):
    features = identify_motion_variables(carry)
    P = np.array([[9.0, 9.0], [1.0, 2.0], [5.0, 1.0], [3.0, 5.0]])
    state = State.from_arrays(0.0, P, names=["effector", "box", "bin", "ball"])
    a = anchors(features, state)
    box_off = features.get("P", "relEffStart", "box").mean
    bin_off = features.get("P", "relEffEnd", "bin").mean
    np.testing.assert_allclose(a.start, [1.0, 2.0] - box_off)
    np.testing.assert_allclose(a.end, [5.0, 1.0] - bin_off)
    np.testing.assert_array_equal(a.q_start, IDENTITY)
    assert a.q_end is None
    np.testing.assert_allclose(a.key(), a.end - a.start)
    assert a.key().shape == (2,)
    # the points may come in any order; extra points are ignored
    shuffled = State.from_arrays(0.0, np.vstack([P[[0, 3, 2, 1]], [[0.0, 0.0]]]),
                                 names=["effector", "ball", "bin", "box", "lamp"])
    np.testing.assert_allclose(anchors(features, shuffled).start, a.start)
    with pytest.raises(ValueError, match=r"state: the task needs points \['bin', 'ball'\]"):
        anchors(features, State.from_arrays(0.0, P[:2], names=["effector", "box"]))


def test_anchors_from_abs_start_and_rel_init():
    a = Trajectory.from_arrays([0.0, 1.0, 2.0], [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    b = Trajectory.from_arrays([0.0, 1.0], [[2.0, 0.0], [3.0, 3.0]])
    features = identify_motion_variables([a, b], eps=0.4)  # absStart (1, 0) and relInit (1, 2) relevant
    got = anchors(features, State.from_arrays(0.0, [[7.0, 7.0]]))
    np.testing.assert_allclose(got.start, [1.0, 0.0])
    np.testing.assert_allclose(got.end, [2.0, 2.0])
    free = identify_motion_variables([a, b], eps=0.01)  # nothing relevant: start where the effector is
    got = anchors(free, State.from_arrays(0.0, [[7.0, 7.0]]))
    np.testing.assert_allclose(got.start, [7.0, 7.0])
    assert got.end is None and got.key().shape == (0,)


def _to_goal(*paths):
    """Demonstrations of an effector following ``paths`` to a goal fixed at the origin."""
    return [Trajectory.from_arrays(np.arange(len(p), dtype=float), np.stack([p, np.zeros_like(p)], axis=1),
                                   names=["effector", "goal"]) for p in np.asarray(paths, float)]


def test_weak_start_shift_places_the_start_only_when_it_stands_out_of_its_spread():
    # extent 10, threshold 0.04 · 10; shifts (10, 0) and (10, -1): spread 0.5, weakly consistent
    alike = identify_motion_variables(_to_goal([[-10, 0], [-5, 0], [0, 0]], [[-10, 1], [-5, 0], [0, 0]]), eps=0.04)
    env = State.from_arrays(0.0, [[3.0, 3.0], [20.0, 20.0]], names=["effector", "goal"])
    np.testing.assert_allclose(anchors(alike, env).start, [10.0, 20.5])
    # shifts (0.5, 0) and (-0.5, 0): as narrow, but their mean (0, 0) is shorter than their spread
    turned = identify_motion_variables(_to_goal([[-0.5, 0], [0, 10], [0, 0]], [[0.5, 0], [0, 10], [0, 0]]), eps=0.04)
    got = anchors(turned, env)
    np.testing.assert_allclose(got.start, [3.0, 3.0])
    np.testing.assert_allclose(got.end, [20.0, 20.0])


def test_orientation_anchors_from_rel_init():
    rng = np.random.default_rng(1)
    r = axis_angle([1.0, 0.0, 0.0], 0.7)
    demos = []
    for _ in range(5):
        q0 = qnormalize(rng.normal(size=4))
        s = np.linspace(0.0, 1.0, 6)
        Q = qmul(q0, axis_angle(np.tile([1.0, 0, 0], (6, 1)), 0.7 * s))
        demos.append(Trajectory.from_arrays(s, s[:, None] * [1.0, 0.0, 0.0], Q))
    features = identify_motion_variables(demos)
    here = axis_angle([0.0, 1.0, 0.0], 0.4)
    got = anchors(features, State.from_arrays(0.0, [[0.0, 0.0, 0.0]], Q=[here]))
    same_rotations(got.q_start, here, atol=1e-12)
    same_rotations(got.q_end, qmul(here, r), atol=1e-9)


def test_a_motion_without_heading_turns_with_the_start_orientation_about_gravity():
    import dataclasses
    down = np.array([0.0, 1.0, 0.0, 0.0])
    loop = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.1, 0.0], [0.0, 0.0, 0.0]])   # a loop, no end
    source = target([0.0, 0.0, 0.0], q_start=down)
    turned = qmul(axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2), down)
    expected = loop @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T + [1.0, 2.0, 0.5]
    for q in (turned, -turned):   # q and −q give the same heading
        out = normalize_positions(loop, dataclasses.replace(target([1.0, 2.0, 0.5], q_start=q), heading=q),
                                  dataclasses.replace(source, heading=down))
        np.testing.assert_allclose(out, expected, atol=1e-12)
    # without gravity, or without headings (start orientations the same in every demonstration), only translated
    want = dataclasses.replace(target([1.0, 2.0, 0.5], q_start=turned), heading=turned)
    np.testing.assert_allclose(normalize_positions(loop, want, dataclasses.replace(source, heading=down), gravity=None),
                               loop + [1.0, 2.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(normalize_positions(loop, target([1.0, 2.0, 0.5], q_start=turned), source),
                               loop + [1.0, 2.0, 0.5], atol=1e-12)


def test_the_end_correction_follows_the_motion_s_own_turning():
    from pft.normalize import rotation_progress
    turn = axis_angle(np.array(Z), np.array([0.0, 0.05, 0.5, 0.95, 1.0]))   # a minimum-jerk-like turn
    np.testing.assert_allclose(rotation_progress(turn), [0.0, 0.05, 0.5, 0.95, 1.0], atol=1e-12)
    still = axis_angle(np.array(Z), np.array([0.0, 0.01, 0.02]))            # too little turning: by index
    np.testing.assert_allclose(rotation_progress(still), [0.0, 0.5, 1.0])


def test_a_weakly_consistent_start_offset_places_the_start_of_a_tube_with_a_fixed_end():
    # a goal and a mark placed apart at random; every demonstration starts about (-1, 0) from the mark
    # (spread 1.5 thresholds: not relevant, weakly consistent) and ends on the goal (relevant)
    rng = np.random.default_rng(3)
    demos = []
    for _ in range(8):
        goal, mark = rng.uniform(-10, 10, 2), rng.uniform(-10, 10, 2)
        start = mark + [-1.0, 0.0] + rng.normal(0.0, 0.12, 2)
        path = start + np.linspace(0.0, 1.0, 12)[:, None] * (goal - start)
        P = np.stack([path, np.broadcast_to(goal, (12, 2)), np.broadcast_to(mark, (12, 2))], axis=1)
        demos.append(Trajectory.from_arrays(np.arange(12.0), P, names=["effector", "goal", "mark"]))
    features = identify_motion_variables(demos, eps=0.003)
    v = features.get("P", "relEffStart", "mark")
    assert v.threshold < v.spread < 3 * v.threshold, (v.spread, v.threshold)
    assert features.get("P", "relEffEnd", "goal").relevant
    env = State.from_arrays(0.0, [[30.0, 30.0], [5.0, 0.0], [0.0, 4.0]], names=["effector", "goal", "mark"])
    got = anchors(features, env)
    np.testing.assert_allclose(got.start, [0.0, 4.0] - v.mean)   # not the effector's (30, 30)
    np.testing.assert_allclose(got.end, [5.0, 0.0], atol=1e-9)


def _strokes_about_a_spool(end_of, n: int = 8) -> list[Trajectory]:
    """``n`` straight 12-sample strokes, each about its own spool placed at random: from about (0.07, 0) of
    it (spread 0.015) to ``end_of(rng, spool, start)`` (2,)."""
    rng = np.random.default_rng(8)
    demos = []
    for _ in range(n):
        spool = rng.uniform(-1, 1, 2)
        start = spool + [0.07, 0.0] + rng.normal(0.0, 0.015, 2)
        path = start + np.linspace(0.0, 1.0, 12)[:, None] * (end_of(rng, spool, start) - start)
        P = np.stack([path, np.broadcast_to(spool, (12, 2))], axis=1)
        demos.append(Trajectory.from_arrays(np.arange(12.0), P, names=["effector", "spool"]))
    return demos


def test_a_weakly_consistent_start_offset_places_a_motion_without_an_end():
    # a stroke about a spool placed at random, started about (0.07, 0) from it (spread 1.5 thresholds),
    # ending nowhere in particular: an effector far from the spool does not carry the start with it
    features = identify_motion_variables(
        _strokes_about_a_spool(lambda rng, spool, start: start + rng.uniform(-0.3, 0.3, 2)))
    v = features.get("P", "relEffStart", "spool")
    assert v.threshold < v.spread < 3 * v.threshold, (v.spread, v.threshold)
    anchor, radius = np.array([0.5, 0.5]) - v.mean, 3 * max(v.threshold, v.spread)   # WEAK_FACTOR of the larger
    got = anchors(features, State.from_arrays(0.0, [[3.0, 3.0], [0.5, 0.5]], names=["effector", "spool"]))
    assert got.end is None   # far from the spool: at the edge of the start's spread, towards the effector
    np.testing.assert_allclose(got.start, anchor + radius * (np.array([3.0, 3.0]) - anchor)
                               / np.linalg.norm(np.array([3.0, 3.0]) - anchor))
    near = anchor + [0.5 * radius, 0.0]   # within the spread: where the effector is, as without an anchor
    got = anchors(features, State.from_arrays(0.0, [near, [0.5, 0.5]], names=["effector", "spool"]))
    np.testing.assert_allclose(got.start, near)


def test_a_motion_laid_out_about_a_point_keeps_its_start_there_and_its_demonstrations_their_spread():
    # strokes about a spool placed at random, from about (0.07, 0) to about (0, 0.25) of it: the ends
    # scatter about the spool less than the starts did and less than about the starts, yet too much to fix
    # an end
    demos = _strokes_about_a_spool(lambda rng, spool, start: spool + [0.0, 0.25] + rng.normal(0.0, 0.012, 2))
    features = identify_motion_variables(demos)
    v, end = features.get("P", "relEffStart", "spool"), features.get("P", "relEffEnd", "spool")
    assert v.threshold < v.spread < 3 * v.threshold, (v.spread, v.threshold)
    assert end.threshold <= end.spread < min(v.spread, features.get("P", "relInit", "effector").spread)
    near = np.array([0.5, 0.5]) - v.mean + [0.5 * v.spread, 0.0]   # within the start's spread
    got = anchors(features, State.from_arrays(0.0, [near, [0.5, 0.5]], names=["effector", "spool"]))
    assert got.end is None
    np.testing.assert_allclose(got.start, np.array([0.5, 0.5]) - v.mean)   # the anchor, not the effector
    own = [anchors(features, d.initial_state()).start for d in demos]   # each demo's source start: its anchor
    np.testing.assert_allclose([d.P[0, 1] - s for d, s in zip(demos, own)], np.broadcast_to(v.mean, (8, 2)))


def _circles_about(spread: float, seed: int, n: int = 8) -> list:
    """Small loops started about (0.04, 0) from a bowl placed at random (start σ ``spread``), with a
    cup placed at random too."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n):
        bowl, cup = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        start = bowl + [0.04, 0.0] + rng.normal(0.0, spread, 2)
        phi = np.linspace(0.0, 2 * np.pi, 24)[:, None]
        path = start + 0.04 * np.hstack([np.cos(phi) - 1.0, np.sin(phi)])
        P = np.stack([path, np.broadcast_to(bowl, (24, 2)), np.broadcast_to(cup, (24, 2))], axis=1)
        demos.append(Trajectory.from_arrays(np.arange(24.0), P, names=["effector", "bowl", "cup"]))
    return demos


def test_a_start_offset_far_tighter_than_any_other_places_a_small_motion():
    # a stir: its extent is small, so its threshold is, and its start spread is several thresholds; the
    # bowl is still the one point the demonstrations start near (DOMINANCE times tighter than the cup)
    from pft.normalize import DOMINANCE, WEAK_FACTOR
    features = identify_motion_variables(_circles_about(0.012, seed=4))
    bowl, cup = features.get("P", "relEffStart", "bowl"), features.get("P", "relEffStart", "cup")
    ratio = bowl.spread / bowl.threshold
    assert WEAK_FACTOR < ratio and DOMINANCE * ratio < cup.spread / cup.threshold, (ratio, cup.spread / cup.threshold)
    env = State.from_arrays(0.0, [[3.0, 3.0], [0.5, 0.5], [-0.5, 0.0]], names=["effector", "bowl", "cup"])
    got = anchors(features, env)
    anchor = np.array([0.5, 0.5]) - bowl.mean
    assert np.linalg.norm(got.start - anchor) == pytest.approx(WEAK_FACTOR * bowl.spread)   # pulled to the bowl
    near = anchor + [bowl.spread, 0.0]   # a start within its spread stays where the effector is
    got = anchors(features, State.from_arrays(0.0, [near, [0.5, 0.5], [-0.5, 0.0]], names=["effector", "bowl", "cup"]))
    np.testing.assert_allclose(got.start, near)


def test_no_start_offset_dominates_when_the_demonstrations_start_anywhere():
    from pft.normalize import WEAK_FACTOR
    features = identify_motion_variables(_circles_about(0.5, seed=5))
    assert all(v.spread > WEAK_FACTOR * v.threshold for v in features.variables
               if v.kind == "P" and v.mode == "relEffStart")
    env = State.from_arrays(0.0, [[3.0, 3.0], [0.5, 0.5], [-0.5, 0.0]], names=["effector", "bowl", "cup"])
    np.testing.assert_allclose(anchors(features, env).start, [3.0, 3.0])   # at the effector, as in the thesis
