"""The viewer's pure scene: geometry values, diffs of SceneView, the one send()."""

import numpy as np
import pytest
from meshcat.commands import Delete, SetObject, SetTransform

from pft import FlowTube, State
from viewer import scene as s
from viewer.view import SceneView, mode_of


def line_tube(start, end, n=20, sigma=0.1, d=2):
    u = np.linspace(0.0, 1.0, n)[:, None]
    mean = (1 - u) * np.asarray(start, float) + u * np.asarray(end, float)
    cov = np.tile(np.eye(d) * sigma ** 2, (n, 1, 1))
    return FlowTube.from_moments(mean, cov, 2.0 * u[:, 0], np.full(n, 0.1), n_dims=d, has_orientation=False,
                                 regularized=True)


def env2d():
    return State.from_arrays(0.0, [[0.0, 0.0], [0.0, 0.0], [4.0, 3.0]], names=["effector", "box", "bin"])


class Recorder:
    def __init__(self):
        self.sent = []

    def send(self, command):
        self.sent.append(command.lower())


def paths(cmds, kind=None):
    return [c.lower()["path"] for c in cmds if kind is None or c.lower()["type"] == kind]


def test_ellipsoid_transform_of_axis_aligned_covariance_is_hand_computed():
    tube = FlowTube.from_moments([[1.0, 2.0]], [[[4.0, 0.0], [0.0, 1.0]]], [0.0], [1.0], n_dims=2,
                                 has_orientation=False, regularized=True)
    (T,) = s.ellipsoid_transforms(tube, flat=0.01)
    # Unit circle → ellipse with semi-axes 2 (x) and 1 (y): the columns span ±2 along x, ±1 along y.
    assert np.allclose(np.abs(T[:2, :2]), [[0.0, 2.0], [1.0, 0.0]])
    assert np.isclose(np.linalg.det(T[:3, :3]), 2.0 * 1.0 * 0.01)
    assert np.allclose(T[:3, 3], [1.0, 2.0, 0.0])
    assert np.allclose(T[3], [0, 0, 0, 1])


def test_ellipsoid_transforms_reproduce_3d_covariance_with_proper_rotations():
    rng = np.random.default_rng(0)
    n = 7
    M = rng.normal(size=(n, 3, 3))
    cov = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(3)
    tube = FlowTube.from_moments(rng.normal(size=(n, 3)), cov, np.arange(n, dtype=float), np.ones(n), n_dims=3,
                                 has_orientation=False, regularized=True)
    T = s.ellipsoid_transforms(tube)
    A = T[:, :3, :3]
    assert T.shape == (n, 4, 4)
    assert np.allclose(A @ np.swapaxes(A, 1, 2), cov)        # 1σ: A Aᵀ = Σ
    assert np.all(np.linalg.det(A) > 0)                      # no mirrored spheres
    assert np.allclose(T[:, :3, 3], tube.positions)


def test_ellipsoids_are_subsampled_keeping_both_ends():
    tube = line_tube([0, 0], [1, 0], n=200)
    T = s.ellipsoid_transforms(tube, max_count=10)
    assert T.shape == (10, 4, 4)
    assert np.allclose(T[0, :2, 3], [0, 0]) and np.allclose(T[-1, :2, 3], [1, 0])


def test_task_colors_are_sorted_palette_with_grey_unknown():
    colors = s.task_colors(["to_x", "left", "to_bin", "unknown"])
    assert colors == {"left": s.PALETTE[0], "to_bin": s.PALETTE[1], "to_x": s.PALETTE[2], "unknown": s.UNKNOWN_COLOR}


def test_bar_lengths_show_the_distance_to_the_leader():
    lengths = s.bar_lengths({"a": -5.0, "b": -25.0, "unknown": -float("inf"), "d": -500.0},
                            ["a", "b", "unknown", "c", "d"], span=40.0)
    assert np.allclose(lengths, [1.0, 0.5, s.BAR_MIN, s.BAR_MIN, s.BAR_MIN])
    assert np.allclose(s.bar_lengths({"a": -3.0, "b": -3.0}, ["a", "b"]), [1.0, 1.0])
    assert np.allclose(s.bar_lengths({}, ["a"]), [s.BAR_MIN])


def test_bar_label_marks_the_leader_and_shows_the_value():
    assert s.bar_label_text("pour", -12.345, True) == "▶ pour  -12.3"
    assert s.bar_label_text("stir", None, False) == "stir"
    assert s.bar_label_text("stir", -float("inf"), False) == "stir  -inf"


def test_frame_maps_the_scene_box_onto_the_unit_box_at_the_scene_centre():
    frame = s.Frame.around(np.array([[0.0, 0.0], [10.0, 4.0]]), "2d")
    assert np.isclose(frame.size, 11.0)
    T = frame.scene_matrix()
    centre = T @ np.array([5.0, 2.0, 0.0, 1.0])
    corner = T @ np.array([10.0, 4.0, 0.0, 1.0])
    assert np.allclose(centre[:2], s.SCENE_CENTRE)
    assert np.isclose(corner[0] - centre[0], 5.0 / 11.0)


def test_3d_view_basis_is_a_rotation_with_z_up_on_screen():
    B = s.VIEW_3D
    assert np.allclose(B.T @ B, np.eye(3)) and np.isclose(np.linalg.det(B), 1.0)
    assert B[2, 0] == pytest.approx(0.0)       # screen-right is horizontal
    assert B[2, 1] > 0.7                       # screen-up mostly world z


def test_tube_mesh_shapes_and_radius():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    v, f = s.tube_mesh(pts, 0.5, sides=6)
    assert v.shape == (18, 3) and f.shape == (2 * 2 * 6, 3)
    assert np.allclose(np.linalg.norm(v[:, 1:], axis=1), 0.5)
    assert f.max() == 17


def test_mode_follows_the_dimension_of_tubes_and_state():
    assert mode_of({"a": line_tube([0, 0], [1, 0])}, None) == "2d"
    assert mode_of({"a": line_tube([0, 0, 0], [1, 0, 0], d=3)}, None) == "3d"
    assert mode_of({}, env2d()) == "2d"


def test_set_tubes_draws_mean_ellipsoids_marker_and_name_per_tube():
    tubes = {"to_bin": line_tube([0, 0], [4, 3], n=20), "left": line_tube([0, 0], [-1, 0], n=80)}
    view = SceneView(max_ellipsoids=30)
    cmds = view.set_tubes(tubes, env2d())
    objs = paths(cmds, "set_object")
    for label, n in (("to_bin", 20), ("left", 30)):
        assert f"/meshcat/pft/scene/tubes/{label}/mean" in objs
        assert f"/meshcat/pft/scene/tubes/{label}/matched" not in objs    # drawn with the first n*
        assert f"/meshcat/pft/scene/tubes/{label}/name" in objs
        assert sum(p.startswith(f"/meshcat/pft/scene/tubes/{label}/sigma/") for p in objs) == n
    assert "/meshcat/pft/scene/objects/bin/body" in objs
    # Ellipsoids are unit spheres placed by their full transform.
    sphere = next(c.lower() for c in cmds if isinstance(c, SetObject) and "/sigma/0" in c.path.lower())
    assert sphere["object"]["geometries"][0]["radius"] == 1.0
    assert view.colors == {"left": s.PALETTE[0], "to_bin": s.PALETTE[1], "unknown": s.UNKNOWN_COLOR}


def test_set_state_sends_only_what_moved():
    view = SceneView()
    view.set_tubes({"a": line_tube([0, 0], [4, 3])}, env2d())
    state = State.from_arrays(0.0, [[1.0, 1.0], [0.0, 0.0], [4.0, 3.0]], names=["effector", "box", "bin"])
    first = view.set_state(state)
    assert "/meshcat/pft/scene/effector" in paths(first, "set_transform")
    assert view.set_state(state) == []        # nothing moved: nothing to send
    moved = State.from_arrays(0.1, [[2.0, 1.0], [0.0, 0.0], [4.0, 3.0]], names=["effector", "box", "bin"])
    cmds = view.set_state(moved)
    assert paths(cmds, "set_transform") == ["/meshcat/pft/scene/effector"]
    assert "/meshcat/pft/scene/trail/0" in paths(cmds, "set_object")
    carried = State.from_arrays(0.2, [[2.0, 1.0], [2.0, 1.0], [4.0, 3.0]], names=["effector", "box", "bin"])
    cmds = view.set_state(carried)            # the box moved: its cube and name follow, nothing is rebuilt
    assert paths(cmds) == ["/meshcat/pft/scene/objects/box/body", "/meshcat/pft/scene/objects/box/name"]
    assert np.allclose(cmds[0].matrix[:3, 3], [2.0, 1.0, 0.0])


def test_trail_is_chunked_and_old_chunks_are_deleted():
    view = SceneView()
    view.set_tubes({"a": line_tube([0, 0], [1000, 0])}, None)   # points 2 apart, above MIN_STEP
    sent = []
    n = s.TRAIL_CHUNK * (s.MAX_TRAIL_CHUNKS + 1) + 5
    for i in range(n):
        sent += view.set_state(State.from_arrays(i * 0.01, [[2.0 * i, 0.0]]))
    deleted = [c.path.lower() for c in sent if isinstance(c, Delete) and "/trail" in c.path.lower()]
    assert deleted == ["/meshcat/pft/scene/trail/0", "/meshcat/pft/scene/trail/1"]
    last = [c for c in sent if isinstance(c, SetObject)][-1]
    assert last.path.lower() == f"/meshcat/pft/scene/trail/{(n - 1) // s.TRAIL_CHUNK}"
    assert len(view._trail.points) <= s.MAX_TRAIL_CHUNKS * s.TRAIL_CHUNK
    assert view.reset_trail()[0].path.lower() == "/meshcat/pft/scene/trail"


def test_likelihoods_update_bars_highlight_and_matched_points_only_on_change():
    tubes = {"a": line_tube([0, 0], [4, 3], n=10), "b": line_tube([0, 0], [-4, 0], n=10)}
    view = SceneView()
    view.set_tubes(tubes, env2d())
    ll = {"a": -5.0, "b": -20.0, "unknown": -995.0}
    cmds = view.set_likelihoods(ll, "a", {"a": 3, "b": 0})
    objs = paths(cmds, "set_object")
    assert "/meshcat/pft/scene/highlight" in objs
    assert {"/meshcat/pft/scene/tubes/a/matched", "/meshcat/pft/scene/tubes/b/matched"} <= set(objs)
    assert {"/meshcat/pft/bars/a/bar", "/meshcat/pft/bars/b/bar", "/meshcat/pft/bars/unknown/bar"} <= set(objs)
    marker = next(c for c in cmds if isinstance(c, SetTransform) and c.path.lower().endswith("/a/matched"))
    assert np.allclose(marker.matrix[:2, 3], tubes["a"].positions[3])
    bar_a = next(c for c in cmds if isinstance(c, SetTransform) and c.path.lower() == "/meshcat/pft/bars/a/bar")
    assert bar_a.matrix[0, 0] == pytest.approx(s.BAR_LENGTH)          # the leader's bar is full length
    assert view.set_likelihoods(ll, "a", {"a": 3, "b": 0}) == []      # unchanged: nothing to send
    cmds = view.set_likelihoods({"a": -30.0, "b": -20.0, "unknown": -995.0}, "b", {"a": 3, "b": 1})
    hl = next(c for c in cmds if isinstance(c, SetObject) and c.path.lower().endswith("/highlight"))
    assert hl.object.material.color == view.colors["b"]
    texts = [c.lower()["object"]["textures"][0]["text"] for c in cmds
             if isinstance(c, SetObject) and c.path.lower().endswith("/text")]
    assert "▶ b  -20.0" in texts


def test_likelihood_text_can_be_held_back_while_bars_move():
    view = SceneView()
    view.set_tubes({"a": line_tube([0, 0], [1, 0])}, None)
    view.set_likelihoods({"a": -1.0, "b": -10.0, "unknown": -990.0}, "a")
    cmds = view.set_likelihoods({"a": -1.0, "b": -500.0, "unknown": -990.0}, "a", update_text=False)
    assert cmds and not [c for c in cmds if c.path.lower().endswith("/text")]


def test_send_passes_every_command_to_the_transport_in_order():
    view = SceneView()
    cmds = view.set_tubes({"a": line_tube([0, 0], [1, 0], n=3)}, None)
    rec = Recorder()
    assert s.send(cmds, rec) == len(cmds)
    assert [d["path"] for d in rec.sent] == paths(cmds)


def test_arm_is_drawn_by_ik_from_the_effector_pose():
    """`pft view --arm wam7`: the WAM's joints from its effector pose, a line from the base to the effector."""
    from drivers.wam.kinematics import READY7, wam7
    from viewer.arm import ArmSolver

    chain = wam7().chain
    q = READY7 + np.array([0.3, -0.2, 0.1, 0.2, 0.0, 0.3, 0.1])
    p, quat = chain.pose(q)
    view = SceneView(arm=ArmSolver())
    cmds = view.set_state(State(0.0, np.array([p, [0.5, 0.2, 0.05]]), np.array([quat, [1.0, 0, 0, 0]]),
                                ("effector", "cup")))
    arm = [c for c in cmds if c.path.lower() == "/meshcat/pft/scene/arm"]
    assert len(arm) == 1
    points = view.arm.points(p, quat)
    assert points.shape == (chain.n_joints + 2, 3)
    assert np.allclose(points[0], chain.base[:3, 3]) and np.allclose(points[-1], p, atol=1e-3)   # mount to the tool
    assert view.arm.points(np.array([3.0, 0.0, 0.0]), quat) is None                 # out of reach: no arm
    with pytest.raises(ValueError, match="arm: expected one of"):
        ArmSolver("pr2")
