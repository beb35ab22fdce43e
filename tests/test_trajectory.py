import numpy as np
import pytest

from pft import State, Trajectory
from pft.geometry import axis_angle


def _arrays(n=4, b=2, k=2):
    t = np.arange(n) * 0.5
    P = np.arange(n * b * k, dtype=float).reshape(n, b, k)
    return t, P


def test_from_arrays_shapes_defaults_and_identity_orientation():
    t, P = _arrays(n=4, b=3, k=3)
    traj = Trajectory.from_arrays(t, P)
    assert traj.t.shape == (4,)
    assert traj.P.shape == (4, 3, 3)
    assert traj.Q.shape == (4, 3, 4)
    assert (traj.n_steps, traj.n_points, traj.n_dims, len(traj)) == (4, 3, 3, 4)
    assert traj.names == ("effector", "point1", "point2")
    np.testing.assert_array_equal(traj.Q, np.broadcast_to([1.0, 0, 0, 0], (4, 3, 4)))
    assert not traj.has_orientation
    assert traj.duration == pytest.approx(1.5)
    assert dict(traj.C) == {} and dict(traj.D) == {}


def test_two_dimensional_positions_are_the_effector_alone():
    traj = Trajectory.from_arrays([0.0, 1.0, 2.0], [[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    assert traj.P.shape == (3, 1, 2)
    assert traj.names == ("effector",)
    np.testing.assert_array_equal(traj.P[:, 0], [[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])


def test_orientation_channels_and_read_only_arrays():
    t, P = _arrays(n=3, b=1, k=3)
    Q = axis_angle([0.0, 0.0, 1.0], np.array([0.0, 0.1, 0.2]))[:, None, :]
    traj = Trajectory.from_arrays(t, P, Q, names=["hand"], C={"force": [0.5, 1.0, 1.5]}, D={"grip": [0, 1, 1]})
    assert traj.has_orientation
    np.testing.assert_allclose(traj.Q, Q)
    assert traj.C["force"].shape == (3,) and traj.D["grip"].dtype == np.int64
    np.testing.assert_array_equal(traj.D["grip"], [0, 1, 1])
    for arr in (traj.t, traj.P, traj.Q, traj.C["force"], traj.D["grip"]):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0
    with pytest.raises(TypeError):
        traj.C["new"] = np.zeros(3)  # the channel mappings are frozen too


def test_quaternions_slightly_off_unit_norm_are_renormalized():
    t, P = _arrays(n=2, b=1)
    Q = np.array([[[1.0005, 0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0, 0.9995]]])
    traj = Trajectory.from_arrays(t, P, Q)
    np.testing.assert_allclose(np.linalg.norm(traj.Q, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(traj.Q[1, 0], [0.0, 0.0, 0.0, 1.0])


def test_states_are_time_slices_on_the_trajectory_clock():
    t = np.array([10.0, 10.5, 11.25])
    P = np.array([[[0.0, 0.0], [5.0, 5.0]], [[1.0, 0.0], [5.0, 5.0]], [[2.0, 0.0], [5.0, 5.0]]])
    traj = Trajectory.from_arrays(t, P, names=["effector", "box"], C={"f": [1.0, 2.0, 3.0]}, D={"g": [0, 0, 1]})
    s = traj.state(1)
    assert isinstance(s, State)
    assert s.t == 10.5
    assert s.P.shape == (2, 2) and s.Q.shape == (2, 4)
    assert (s.n_points, s.n_dims) == (2, 2)
    np.testing.assert_array_equal(s.P, P[1])
    assert dict(s.C) == {"f": 2.0} and dict(s.D) == {"g": 0}
    np.testing.assert_array_equal(s.position("box"), [5.0, 5.0])
    assert s.index("box") == 1 and traj.index("effector") == 0
    assert traj.initial_state().t == 10.0
    np.testing.assert_array_equal(traj.initial_state().P, P[0])
    assert traj.final_state().t == 11.25
    assert traj.state(-1).D["g"] == 1
    assert [st.t for st in traj.states()] == [10.0, 10.5, 11.25]
    with pytest.raises(IndexError, match="state index 3 out of range for 3 samples"):
        traj.state(3)
    with pytest.raises(IndexError, match="out of range"):
        traj.state(-4)
    with pytest.raises(KeyError, match="no point named 'cup'.*'effector', 'box'"):
        s.position("cup")
    with pytest.raises(KeyError, match="no point named 'cup'"):
        traj.index("cup")


def test_state_from_arrays_validates_like_a_trajectory():
    s = State.from_arrays(2.0, [[1.0, 2.0, 3.0]], names=["hand"], C={"f": 0.5}, D={"g": 1})
    assert s.t == 2.0 and s.P.shape == (1, 3) and s.Q.shape == (1, 4)
    np.testing.assert_array_equal(s.Q, [[1.0, 0.0, 0.0, 0.0]])
    assert dict(s.C) == {"f": 0.5} and dict(s.D) == {"g": 1}
    with pytest.raises(ValueError, match="P: values must be finite"):
        State.from_arrays(0.0, [[np.nan, 0.0]])
    with pytest.raises(ValueError, match="Q: quaternions must have unit norm"):
        State.from_arrays(0.0, [[0.0, 0.0]], Q=[[2.0, 0.0, 0.0, 0.0]])


def test_slice_with_channels_and_to_arrays_round_trip():
    t, P = _arrays(n=5, b=2, k=3)
    Q = np.broadcast_to(axis_angle([1.0, 0.0, 0.0], 0.3), (5, 2, 4))
    traj = Trajectory.from_arrays(t, P, Q, names=["e", "b"], C={"f": np.arange(5.0)}, D={"g": [0, 0, 1, 1, 0]})
    part = traj.slice(1, 4)
    assert part.n_steps == 3 and part.has_orientation
    np.testing.assert_array_equal(part.t, t[1:4])  # time is kept, not re-zeroed
    np.testing.assert_array_equal(part.D["g"], [0, 1, 1])
    more = traj.with_channels(C={"h": np.ones(5)}, D={"g": np.zeros(5)})
    assert set(more.C) == {"f", "h"}
    np.testing.assert_array_equal(more.D["g"], np.zeros(5, dtype=np.int64))
    back = Trajectory.from_arrays(**traj.to_arrays())
    for name in ("t", "P", "Q"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))
    assert back.names == traj.names and back.has_orientation
    np.testing.assert_array_equal(back.C["f"], traj.C["f"])
    plain = Trajectory.from_arrays(t, P)
    assert plain.to_arrays()["Q"] is None
    assert not Trajectory.from_arrays(**plain.to_arrays()).has_orientation
    assert "n_steps=5" in repr(traj) and "names=['e', 'b']" in repr(traj)


# -- validation: every error names its field -------------------------------------------------------

T3 = [0.0, 1.0, 2.0]
P3 = np.zeros((3, 2, 2))
Q3 = np.broadcast_to([1.0, 0.0, 0.0, 0.0], (3, 2, 4))


@pytest.mark.parametrize("kwargs, match", [
    # time
    (dict(t=[0.0, np.nan, 2.0]), r"t: values must be finite; entry \(1,\) is nan"),
    (dict(t=[0.0, np.inf, 2.0]), r"t: values must be finite"),
    (dict(t=[0.0, 1.0, 1.0]), r"t: time must be strictly increasing; t\[2\]=1.0 <= t\[1\]=1.0"),
    (dict(t=[0.0, 2.0, 1.0]), r"t: time must be strictly increasing"),
    (dict(t=[[0.0, 1.0, 2.0]]), r"t: expected shape \(n_steps,\), got \(1, 3\)"),
    (dict(t=[0.0], P=np.zeros((1, 2, 2)), Q=None), r"t: a trajectory needs at least 2 samples, got 1"),
    (dict(t=[], P=np.zeros((0, 2, 2)), Q=None), r"t: a trajectory needs at least 2 samples, got 0"),
    # positions
    (dict(P=np.zeros((4, 2, 2))), r"P: expected shape \(3, n_points, 2 or 3\), got \(4, 2, 2\)"),
    (dict(P=np.zeros((3, 2, 4)), Q=None), r"P: expected shape \(3, n_points, 2 or 3\), got \(3, 2, 4\)"),
    (dict(P=np.zeros((3, 2, 1)), Q=None), r"P: expected shape"),
    (dict(P=np.zeros(3), Q=None), r"P: expected shape"),
    (dict(P=np.where(np.arange(12).reshape(3, 2, 2) == 7, np.nan, 0.0)),
     r"P: values must be finite; entry \(1, 1, 1\)"),
    # orientations
    (dict(Q=np.ones((3, 2, 3))), r"Q: expected shape \(3, 2, 4\), got \(3, 2, 3\)"),
    (dict(Q=np.ones((3, 1, 4))), r"Q: expected shape \(3, 2, 4\), got \(3, 1, 4\)"),
    (dict(Q=np.where(np.arange(24).reshape(3, 2, 4) == 0, np.inf, Q3)), r"Q: values must be finite"),
    (dict(Q=np.broadcast_to([1.0, 1.0, 0.0, 0.0], (3, 2, 4))),
     r"Q: quaternions must have unit norm; entry \(0, 0\) has norm 1.41421"),
    (dict(Q=np.zeros((3, 2, 4))), r"Q: quaternions must have unit norm; entry \(0, 0\) has norm 0"),
    (dict(Q=np.concatenate([Q3[:2], [[[1.0, 0, 0, 0], [0.99, 0, 0, 0]]]])), r"Q: .*entry \(2, 1\) has norm 0.99\b"),
    # names
    (dict(names=["effector"]), r"names: expected 2 names \(one per point\), got 1"),
    (dict(names=["effector", "effector"]), r"names: duplicate point names"),
    (dict(names=["effector", ""]), r"names: every name must be a non-empty string, got ''"),
    (dict(names=["effector", 3]), r"names: every name must be a non-empty string, got 3"),
    # channels
    (dict(C={"force": [1.0, 2.0]}), r"C\['force'\]: expected shape \(3,\), got \(2,\)"),
    (dict(C={"force": [[1.0, 2.0, 3.0]]}), r"C\['force'\]: expected shape \(3,\), got \(1, 3\)"),
    (dict(C={"force": [1.0, np.nan, 3.0]}), r"C\['force'\]: values must be finite"),
    (dict(C={"": [1.0, 2.0, 3.0]}), r"C: channel names must be non-empty strings"),
    (dict(D={"grip": [0, 1]}), r"D\['grip'\]: expected shape \(3,\), got \(2,\)"),
    (dict(D={"grip": [0, 0.5, 1]}), r"D\['grip'\]: discrete channel values must be integers"),
    (dict(D={"grip": [0, np.inf, 1]}), r"D\['grip'\]: values must be finite"),
])
def test_from_arrays_rejects_bad_input_naming_the_field(kwargs, match):
    args = dict(t=T3, P=P3, Q=Q3, names=None, C=None, D=None) | kwargs
    with pytest.raises(ValueError, match=match):
        Trajectory.from_arrays(**args)


@pytest.mark.parametrize("kwargs, match", [
    (dict(t="abc"), r"t: expected a numeric array, got str"),
    (dict(P=[[0.0, "x"]] * 3), r"P: expected a numeric array"),
    (dict(C=[("force", [1.0, 2.0, 3.0])]), r"C: expected a mapping of name -> array, got list"),
    (dict(C={"force": ["a", "b", "c"]}), r"C\['force'\]: expected a numeric array"),
])
def test_from_arrays_rejects_non_numeric_input_with_type_error(kwargs, match):
    args = dict(t=T3, P=P3) | kwargs
    with pytest.raises(TypeError, match=match):
        Trajectory.from_arrays(**args)
