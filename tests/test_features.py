import numpy as np
import pytest
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from pft import MotionVariables, Trajectory, identify_motion_variables
from pft.features import EPSILON, MODES, QUATERNION_SCALE, MotionVariable, position_scale
from pft.geometry import axis_angle, diameter, qcanonical, qmul, qnormalize, rotation_2d

H = np.sqrt(0.5)


def _two_line_demos():
    a = Trajectory.from_arrays([0.0, 1.0, 2.0], [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    b = Trajectory.from_arrays([0.0, 1.0], [[2.0, 0.0], [3.0, 3.0]])
    return [a, b]


def test_hand_computed_gaussians_spreads_and_thresholds():
    # starts (0,0), (2,0); ends (1,1), (3,3); shifts (1,1), (1,3); effector extent √10, from (2,0) to (3,3)
    mv = identify_motion_variables(_two_line_demos(), eps=0.4)
    assert [(v.kind, v.mode, v.name) for v in mv.variables] == [
        ("P", "absStart", "effector"), ("P", "absEnd", "effector"), ("P", "relInit", "effector")]
    start, end, shift = mv.variables
    np.testing.assert_array_equal(start.mean, [1.0, 0.0])
    np.testing.assert_array_equal(start.cov, [[1.0, 0.0], [0.0, 0.0]])  # ddof 0
    np.testing.assert_array_equal(end.cov, [[1.0, 1.0], [1.0, 1.0]])
    np.testing.assert_array_equal(shift.mean, [1.0, 2.0])
    assert (start.spread, end.spread, shift.spread) == pytest.approx((1.0, np.sqrt(2.0), 1.0))
    assert all(v.threshold == pytest.approx(0.4 * np.sqrt(10.0)) for v in mv.variables)
    assert (start.relevant, end.relevant, shift.relevant) == (True, False, True)
    assert [v.key for v in mv.relevant()] == [("P", "absStart", "effector"), ("P", "relInit", "effector")]
    assert position_scale(_two_line_demos()) == pytest.approx(np.sqrt(10.0))
    assert mv.static_points == () and mv.point_names == ("effector",)
    assert (mv.n_dims, mv.has_orientation, mv.eps) == (2, False, 0.4)


def test_position_scale_is_the_motion_extent_wherever_demonstrations_are_placed():
    a, b = _two_line_demos()                     # extents √2 and √10
    far = Trajectory.from_arrays(b.t, np.asarray(b.P) + [100.0, -50.0])
    assert position_scale([a, b]) == pytest.approx(position_scale([a, far])) == pytest.approx(np.sqrt(10.0))


@pytest.mark.parametrize("shape", [(400, 3), (300, 2), (4, 3), (2, 2)])
def test_diameter_is_the_largest_pairwise_distance(shape):
    x = np.random.default_rng(3).normal(size=shape)
    assert diameter(x) == pytest.approx(pdist(x).max(), rel=1e-12)


def test_diameter_of_straight_flat_and_still_paths():
    u = np.linspace(0.0, 1.0, 50)[:, None]
    line = [1.0, -2.0, 0.5] + u * [3.0, 0.0, 4.0]                 # a straight 3-D path of length 5
    tilt = Rotation.random(random_state=5).as_matrix()
    flat = np.c_[np.random.default_rng(4).normal(size=(60, 2)), np.zeros(60)] @ tilt   # a plane seen at a slant
    assert diameter(line) == pytest.approx(5.0, rel=1e-12)
    assert diameter(flat) == pytest.approx(pdist(flat).max(), rel=1e-12)
    assert diameter(np.ones((7, 3))) == diameter(np.zeros((1, 2))) == diameter(np.zeros((0, 3))) == 0.0
    with pytest.raises(ValueError, match="points"):
        diameter(np.zeros(3))


def test_position_scale_does_not_change_when_the_scene_turns():
    demos = _two_line_demos()
    for angle in np.random.default_rng(6).uniform(-np.pi, np.pi, 5):
        turned = [Trajectory.from_arrays(d.t, np.asarray(d.P) @ rotation_2d(angle).T) for d in demos]
        assert position_scale(turned) == pytest.approx(position_scale(demos), rel=1e-12)


def test_one_demonstration_makes_everything_relevant():
    mv = identify_motion_variables(_two_line_demos()[:1])
    assert all(v.relevant and v.spread == 0.0 for v in mv.variables)
    assert mv.get("P", "relInit", "effector").threshold == pytest.approx(EPSILON * np.sqrt(2.0))


def test_move_box_to_bin_relevance(carry):
    mv = identify_motion_variables(carry)
    rel = {v.key: v.relevant for v in mv.variables}
    # the effector always starts at the box and ends at the bin
    assert rel[("P", "relEffStart", "box")]
    assert rel[("P", "relEffEnd", "bin")]
    # the bin is placed at random relative to the start; the ball never matters; no absolute place
    assert not rel[("P", "relEffStart", "bin")]
    assert not rel[("P", "relEffStart", "ball")] and not rel[("P", "relEffEnd", "ball")]
    assert not rel[("P", "absStart", "effector")] and not rel[("P", "absEnd", "effector")]
    assert not rel[("P", "relInit", "effector")]
    end_bin = mv.get("P", "relEffEnd", "bin")
    np.testing.assert_allclose(end_bin.mean, [0.0, 0.0], atol=0.02)
    assert end_bin.mean.shape == (2,) and end_bin.cov.shape == (2, 2)
    assert end_bin.threshold == pytest.approx(EPSILON * position_scale(carry))
    assert mv.static_points == ("bin", "ball")  # the carried box moves
    # every kind/mode/point combination is present: 3 abs/relInit + 2 relEff per other point, 3 for D
    assert len(mv.variables) == 3 + 3 + 2 * 3
    assert {v.mode for v in mv.variables} == set(MODES)


def test_relevance_threshold_scales_with_eps(carry):
    loose = identify_motion_variables(carry, eps=100.0)
    assert all(v.relevant for v in loose.variables)
    with pytest.raises(ValueError, match="eps: expected a positive ratio, got 0"):
        identify_motion_variables(carry, eps=0)
    with pytest.raises(ValueError, match="eps: expected a positive ratio, got -0.1"):
        identify_motion_variables(carry, eps=-0.1)


def test_continuous_and_discrete_channels():
    rng = np.random.default_rng(3)
    demos = []
    for _ in range(6):
        n = int(rng.integers(5, 9))
        force = np.linspace(0.0, rng.uniform(1.0, 5.0), n)  # always starts at 0, ends anywhere
        grip = np.r_[np.zeros(n - 2), np.ones(2)]            # always closes by 1
        P = rng.uniform(0, 1, (n, 2))
        demos.append(Trajectory.from_arrays(np.arange(n), P, C={"force": force}, D={"grip": grip}))
    mv = identify_motion_variables(demos)
    assert mv.get("C", "absStart", "force").relevant
    assert not mv.get("C", "absEnd", "force").relevant
    assert not mv.get("C", "relInit", "force").relevant
    grip = {m: mv.get("D", m, "grip") for m in ("absStart", "absEnd", "relInit")}
    assert all(v.relevant for v in grip.values())
    np.testing.assert_array_equal(grip["relInit"].mean, [1.0])
    assert grip["absEnd"].mean.shape == (1,) and grip["absEnd"].cov.shape == (1, 1)
    # C and D have no relEff modes
    assert mv.get("C", "relEffStart", "force") is None and mv.get("D", "relEffEnd", "grip") is None
    force_range = max(float(np.ptp(np.concatenate([d.C["force"] for d in demos]))), 0.0)
    assert mv.get("C", "absStart", "force").threshold == pytest.approx(EPSILON * force_range)


def _rotating_demos(n_demos=6, seed=5):
    """3-D, effector only: random start orientation, always the same relative turn r (40° about x)."""
    rng = np.random.default_rng(seed)
    r = axis_angle([1.0, 0.0, 0.0], np.deg2rad(40))
    demos = []
    for _ in range(n_demos):
        q0 = qnormalize(rng.normal(size=4))
        s = np.linspace(0.0, 1.0, 10)[:, None]
        turn = axis_angle([1.0, 0.0, 0.0], np.deg2rad(40) * s[:, 0])
        Q = qmul(q0, turn)                                    # body-frame turn: q(N) = q0 ⊗ r
        Q = Q * np.where(rng.random() < 0.5, -1.0, 1.0)       # the sign of a quaternion must not matter
        P = rng.uniform(0, 1, (1, 3)) + s * [1.0, 0.0, 0.0]
        demos.append(Trajectory.from_arrays(np.arange(10) * 0.1, P, Q))
    return demos, r


def test_quaternion_rel_init_is_relevant_and_abs_modes_are_not():
    demos, r = _rotating_demos()
    mv = identify_motion_variables(demos)
    assert mv.has_orientation
    rel_init = mv.get("Q", "relInit", "effector")
    assert rel_init.relevant
    assert min(np.linalg.norm(rel_init.mean - r), np.linalg.norm(rel_init.mean + r)) < 1e-9
    assert rel_init.mean.shape == (4,) and rel_init.cov.shape == (4, 4)
    assert rel_init.spread < 1e-9
    assert rel_init.threshold == pytest.approx(EPSILON * QUATERNION_SCALE)
    assert not mv.get("Q", "absStart", "effector").relevant
    assert not mv.get("Q", "absEnd", "effector").relevant


def test_quaternion_rel_eff_is_the_direction_to_the_effector_in_the_points_frame():
    # a cup at the origin; the effector starts on the cup's +y side and ends on its +x side
    P = np.array([[[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]], [[2.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    Q_cup_identity = np.broadcast_to([1.0, 0.0, 0.0, 0.0], (2, 2, 4))
    demo = Trajectory.from_arrays([0.0, 1.0], P, Q_cup_identity, names=["effector", "cup"])
    mv = identify_motion_variables([demo])
    np.testing.assert_allclose(mv.get("Q", "relEffStart", "cup").mean, [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(mv.get("Q", "relEffEnd", "cup").mean, [1.0, 0.0, 0.0], atol=1e-15)
    # a cup turned 90° about z sees the +y ray straight ahead, along its own +x
    Q = np.array(Q_cup_identity)
    Q[:, 1] = [H, 0.0, 0.0, H]
    turned = Trajectory.from_arrays([0.0, 1.0], P, Q, names=["effector", "cup"])
    np.testing.assert_allclose(identify_motion_variables([turned]).get("Q", "relEffStart", "cup").mean,
                               [1.0, 0.0, 0.0], atol=1e-15)


def _tool_down_demos(rng, n_demos=8, noise_deg=0.6):
    """Reaches with the tool pointing down (half turn about x) and 0.6° of noise, published with w ≥ 0."""
    demos = []
    for _ in range(n_demos):
        s = np.linspace(0.0, 1.0, 12)[:, None]
        noise = axis_angle(rng.normal(size=(12, 3)), np.deg2rad(noise_deg) * rng.standard_normal(12))
        Q = qcanonical(qmul(noise, [0.0, 1.0, 0.0, 0.0]))
        P = rng.uniform(0, 1, (1, 3)) + s * [1.0, 0.5, 0.0]
        demos.append(Trajectory.from_arrays(np.arange(12) * 0.1, P, Q))
    return demos


def test_tool_down_orientation_is_relevant_although_its_canonical_sign_flips():
    demos = _tool_down_demos(np.random.default_rng(3))
    starts = np.stack([d.Q[0, 0] for d in demos])
    assert (starts[:, 1] > 0).any() and (starts[:, 1] < 0).any()
    mv = identify_motion_variables(demos)
    for mode in ("absStart", "absEnd", "relInit"):
        v = mv.get("Q", mode, "effector")
        assert v.relevant and v.spread < 0.01, (mode, v.spread)
    mean = mv.get("Q", "absStart", "effector").mean
    assert min(np.linalg.norm(mean - [0, 1, 0, 0]), np.linalg.norm(mean + [0, 1, 0, 0])) < 0.01
    assert np.linalg.norm(mean) == pytest.approx(1.0)


def test_printable_table_and_round_trip(carry):
    mv = identify_motion_variables(carry)
    text = str(mv)
    assert text.splitlines()[0] == "motion variables (ε = 0.05; relevant if spread < threshold)"
    assert len(text.splitlines()) == 2 + len(mv.variables)
    row = next(line for line in text.splitlines() if "relEffEnd" in line and "bin" in line)
    assert row.split()[:4] == ["P", "relEffEnd", "bin", "yes"]
    back = MotionVariables.from_dict(mv.to_dict())
    assert [v.key for v in back.variables] == [v.key for v in mv.variables]
    for a, b in zip(back.variables, mv.variables):
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.cov, b.cov)
        assert (a.spread, a.threshold, a.relevant) == (b.spread, b.threshold, b.relevant)
    assert (back.static_points, back.point_names, back.eps) == (mv.static_points, mv.point_names, mv.eps)
    with pytest.raises(ValueError, match="motion variables: missing field 'variables'"):
        MotionVariables.from_dict({"eps": 0.05})
    with pytest.raises(ValueError, match="motion variable: missing field 'spread'"):
        MotionVariable.from_dict({"kind": "P", "mode": "absEnd", "name": "e", "mean": [0], "cov": [[0]]})


def test_best_picks_the_tightest_relevant_variable(carry):
    mv = identify_motion_variables(carry)
    best = mv.best("P", "relEffEnd")
    candidates = [v for v in mv.variables if v.relevant and v.mode == "relEffEnd" and v.kind == "P"]
    assert best is min(candidates, key=lambda v: v.spread / v.threshold)
    assert mv.best("P", "relEffEnd", ["bin"]).name == "bin"
    assert mv.best("P", "relEffEnd", ["ball"]) is None  # not relevant
    assert mv.best("Q", "absStart") is None


def _demo(names=("effector",), n_dims=2, Q=False, C=None):
    P = np.zeros((3, len(names), n_dims))
    P[:, 0, 0] = [0.0, 1.0, 2.0]
    q = np.broadcast_to([1.0, 0, 0, 0], (3, len(names), 4)) if Q else None
    return Trajectory.from_arrays([0.0, 1.0, 2.0], P, q, names=names, C=C)


@pytest.mark.parametrize("other, match", [
    (_demo(names=("effector", "box")),
     r"demos\[1\]: points \['effector', 'box'\] differ from demos\[0\]'s \['effector'\]"),
    (_demo(n_dims=3), r"demos\[1\]: n_dims 3 differs from demos\[0\]'s 2"),
    (_demo(C={"f": [0.0, 1.0, 2.0]}), r"demos\[1\]: channels C=\['f'\] D=\[\] differ"),
    (_demo(Q=True), r"demos\[1\]: orientation given in some demonstrations but not others"),
])
def test_incompatible_demos_are_rejected(other, match):
    with pytest.raises(ValueError, match=match):
        identify_motion_variables([_demo(), other])


def test_empty_or_foreign_demos_are_rejected():
    with pytest.raises(ValueError, match="demos: at least one demonstration is needed"):
        identify_motion_variables([])
    with pytest.raises(TypeError, match=r"demos\[1\]: expected a Trajectory, got ndarray"):
        identify_motion_variables([_demo(), np.zeros((3, 2))])
