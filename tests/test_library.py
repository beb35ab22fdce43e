import io
import json
import zipfile

import numpy as np
import pytest

from pft import FlowTube, State, TaskEntry, TaskLibrary, Trajectory
from pft.geometry import IDENTITY, axis_angle, diameter, qangle, qmul, qnormalize
from pft.library import FORMAT, VERSION, check_label, random_environments
from pft.normalize import anchors
from pft.tube import POSITION_FLOOR

TUBE_ARRAYS = ("mean", "cov", "inv", "log_norm", "whiten", "time_mean", "time_std", "channel_range")
NEW_ENV = State.from_arrays(0.0, [[0.0, 0.0], [1.5, 0.5], [5.0, 2.5], [2.0, 5.0]],
                            names=["effector", "box", "bin", "ball"])


def reverse(demo: Trajectory) -> Trajectory:
    """The effector's path played backwards, from the bin to the box, which stays put."""
    P = np.array(demo.P[::-1])
    P[:, 1] = demo.P[0, 1]
    return Trajectory.from_arrays(demo.t, P, names=demo.names, D=dict(demo.D))


@pytest.fixture(scope="module")
def lib(carry):
    lib = TaskLibrary()
    # position-only tubes (the thesis' model): these tests pin its layout and values by hand
    lib.learn_activity("to_bin", carry, n_envs=5, rng=0, n_similar=4, velocity=False)
    lib.learn_activity("from_bin", [reverse(d) for d in carry], n_envs=5, rng=1, n_similar=4, velocity=False)
    return lib


def assert_same_tube(a: FlowTube, b: FlowTube) -> None:
    for name in TUBE_ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (a.n_dims, a.has_orientation) == (b.n_dims, b.has_orientation)


def assert_same_entry(a: TaskEntry, b: TaskEntry) -> None:
    assert a.label == b.label and a.n_demos == b.n_demos and a.subtasks == b.subtasks
    assert len(a.tubes) == len(b.tubes)
    for ta, tb in zip(a.tubes, b.tubes):
        assert_same_tube(ta, tb)
    for name in ("env_keys", "env_tube", "env_P"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.features.to_dict() == b.features.to_dict()
    assert a.gravity == b.gravity


# -- labels ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("label", ["to_bin", "box-left.1", "Anchor_XO", "ü"])
def test_good_labels(label):
    assert check_label(label) == label


@pytest.mark.parametrize("label, match", [
    ("", r"label: expected a non-empty string, got ''"),
    (None, r"label: expected a non-empty string, got None"),
    (3, r"label: expected a non-empty string, got 3"),
    ("a/b", r"label: 'a/b' contains characters not allowed in a task label: \['/'\]"),
    ("to bin", r"not allowed in a task label: \[' '\]"),
    ("box*", r"\['\*'\]"),
    ("what?", r"\['\?'\]"),
    ("#1", r"\['#'\]"),
    ("$x", r"\['\$'\]"),
    ("tab\there", r"not allowed"),
    ("unknown", r"label: 'unknown' is reserved for the unknown class"),
])
def test_bad_labels(label, match):
    with pytest.raises(ValueError, match=match):
        check_label(label)


def test_learning_rejects_a_bad_label_and_leaves_the_library_unchanged(carry):
    lib = TaskLibrary()
    with pytest.raises(ValueError, match="label: 'unknown' is reserved"):
        lib.learn_activity("unknown", carry[:2], n_envs=1, rng=0)
    with pytest.raises(ValueError, match="contains characters not allowed"):
        lib.learn_activity("a/b", carry[:2], n_envs=1, rng=0)
    assert len(lib) == 0


# -- learning -------------------------------------------------------------------------------------

def test_learned_entry_shapes_and_features(lib, carry):
    entry = lib["to_bin"]
    assert isinstance(entry, TaskEntry)
    assert entry.label == "to_bin" and entry.n_demos == 8 and entry.subtasks == () and not entry.is_plan
    assert 1 <= len(entry.tubes) <= 5
    assert entry.env_keys.shape == (5, 2)  # the start→end displacement of each environment
    assert entry.env_tube.shape == (5,) and entry.env_tube.dtype == np.int64
    assert set(entry.env_tube.tolist()) == set(range(len(entry.tubes)))  # every tube is used
    assert entry.env_P.shape == (5, 4, 2)
    relevant = {v.key for v in entry.features.relevant()}
    assert ("P", "relEffStart", "box") in relevant and ("P", "relEffEnd", "bin") in relevant
    for tube in entry.tubes:
        assert tube.n_dims == 2 and not tube.has_orientation and tube.n_channels == 2
        assert 25 <= tube.n_steps <= 35  # the median length of the selected demos
        assert tube.n_demos == 4         # n_similar demonstrations per environment


def test_container_behaviour(lib):
    assert lib.labels == ["to_bin", "from_bin"] and len(lib) == 2
    assert "to_bin" in lib and "to_moon" not in lib
    assert [e.label for e in lib] == lib.labels
    assert lib.counts() == {"to_bin": 8, "from_bin": 8}
    with pytest.raises(KeyError, match=r"no task 'to_moon' in the library; known: \['to_bin', 'from_bin'\]"):
        lib["to_moon"]
    copy = TaskLibrary(list(lib))
    removed = copy.remove("to_bin")
    assert removed is lib["to_bin"] and copy.labels == ["from_bin"]
    copy.add(removed)
    assert copy.labels == ["from_bin", "to_bin"]
    with pytest.raises(TypeError, match="entry: expected a TaskEntry, got dict"):
        copy.add({"label": "x"})
    with pytest.raises(KeyError, match="no task 'gone'"):
        copy.remove("gone")
    assert len(TaskLibrary()) == 0 and repr(copy) == "TaskLibrary(['from_bin', 'to_bin'])"


def test_relearning_replaces_the_entry(carry):
    lib = TaskLibrary()
    first = lib.learn_activity("to_bin", carry[:3], n_envs=2, rng=0)
    second = lib.learn_activity("to_bin", carry[3:6], n_envs=2, rng=0)
    assert len(lib) == 1 and lib["to_bin"] is second and second is not first


def test_progress_is_reported_once_per_environment_then_per_calibration_fold(carry):
    calls = []
    TaskLibrary().learn_activity("to_bin", carry[:5], n_envs=4, rng=0, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(i, 9) for i in range(1, 10)]


def test_environments_are_seeded_and_inside_the_demonstrated_range(carry):
    a = random_environments(carry, 6, rng=3)
    b = random_environments(carry, 6, rng=np.random.default_rng(3))
    c = random_environments(carry, 6, rng=4)
    assert len(a) == 6 and all(isinstance(s, State) for s in a)
    assert all(np.array_equal(x.P, y.P) for x, y in zip(a, b))
    assert not np.array_equal(a[0].P, c[0].P)
    P0 = np.stack([d.P[0] for d in carry])
    for s in a:
        assert s.P.shape == (4, 2) and s.names == carry[0].names and s.t == 0.0
        assert np.all(s.P >= P0.min(axis=0)) and np.all(s.P <= P0.max(axis=0))
    e1 = TaskLibrary().learn_activity("to_bin", carry[:3], n_envs=3, rng=7)
    e2 = TaskLibrary().learn_activity("to_bin", carry[:3], n_envs=3, rng=7)
    assert np.array_equal(e1.env_P, e2.env_P)
    assert_same_entry(e1, e2)


def test_explicit_environments(carry):
    envs = [d.initial_state() for d in carry[:3]]
    entry = TaskLibrary().learn_activity("to_bin", carry[:4], envs=envs, n_envs=99)
    assert entry.env_P.shape == (3, 4, 2)
    np.testing.assert_array_equal(entry.env_P, np.stack([e.P for e in envs]))


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_envs=0), r"n_envs: expected at least 1, got 0"),
    (dict(envs=[]), r"envs: at least one environment state is needed"),
    (dict(n_similar=0, n_envs=1), r"n_similar: expected at least 1, got 0"),
    (dict(method="slow", n_envs=1), r"method: expected 'exact' or 'fast', got 'slow'"),
    (dict(eps=0.0, n_envs=1), r"eps: expected a positive ratio"),
])
def test_learning_rejects_bad_parameters(carry, kwargs, match):
    with pytest.raises(ValueError, match=match):
        TaskLibrary().learn_activity("to_bin", carry[:3], rng=0, **kwargs)


def test_learning_rejects_bad_demonstrations(carry):
    with pytest.raises(ValueError, match="demos: at least one demonstration is needed"):
        TaskLibrary().learn_activity("to_bin", [], n_envs=1)
    other = Trajectory.from_arrays([0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match=r"demos\[1\]: points \['effector'\] differ"):
        TaskLibrary().learn_activity("to_bin", [carry[0], other], n_envs=1)


def test_fast_dtw_learning_gives_usable_tubes(carry):
    entry = TaskLibrary().learn_activity("to_bin", carry[:4], n_envs=2, rng=0, method="fast", radius=1)
    tube = entry.tube_for(NEW_ENV)
    assert np.all(np.isfinite(tube.log_density(tube.mean)))


# -- tubes from here ------------------------------------------------------------------------------

def test_tubes_from_here_gives_one_normalized_tube_per_label(lib):
    tubes = lib.tubes_from_here(NEW_ENV)
    assert list(tubes) == ["to_bin", "from_bin"]
    assert all(isinstance(t, FlowTube) for t in tubes.values())
    to_bin = tubes["to_bin"]
    target = anchors(lib["to_bin"].features, NEW_ENV)
    # the tube starts at the box and ends at the bin of the new environment, up to the mean of
    # how far the demonstrations' own ends were from their anchors (kept, not snapped away)
    np.testing.assert_allclose(to_bin.positions[0], target.start, atol=0.01)
    np.testing.assert_allclose(to_bin.positions[-1], target.end, atol=0.01)
    np.testing.assert_allclose(target.start, NEW_ENV.position("box"), atol=0.05)
    np.testing.assert_allclose(target.end, NEW_ENV.position("bin"), atol=0.05)
    np.testing.assert_allclose(tubes["from_bin"].positions[0], NEW_ENV.position("bin"), atol=0.05)
    np.testing.assert_allclose(tubes["from_bin"].positions[-1], NEW_ENV.position("box"), atol=0.05)
    for tube in tubes.values():
        assert tube.mean.shape == (tube.n_steps, 2) and tube.cov.shape == (tube.n_steps, 2, 2)
        assert np.all(np.isfinite(tube.log_density(tube.mean)))
    assert list(lib.tubes_from_here(NEW_ENV, labels=["from_bin"])) == ["from_bin"]
    with pytest.raises(KeyError, match="no task 'nope'"):
        lib.tubes_from_here(NEW_ENV, labels=["nope"])
    with pytest.raises(TypeError, match="state: expected a pft.State, got ndarray"):
        lib.tubes_from_here(np.zeros((4, 2)))


def test_tubes_from_here_in_a_learned_environment_equals_the_learned_tube(lib):
    entry = lib["to_bin"]
    env = State(0.0, entry.env_P[2], np.tile([1.0, 0, 0, 0], (4, 1)), entry.features.point_names)
    tube = lib.tubes_from_here(env)["to_bin"]
    learned = entry.tubes[int(entry.env_tube[2])]
    # not exact: the DTW mean's first and last steps average a few samples near the anchors, so the
    # learned tube is re-normalized by a hair (scale ≈ 1 ± 1e-3) onto the same anchors
    np.testing.assert_allclose(tube.mean, learned.mean, atol=0.01)
    np.testing.assert_allclose(tube.cov, learned.cov, rtol=0.01, atol=1e-12)


def test_tubes_from_here_needs_the_task_points(lib):
    with pytest.raises(ValueError, match=r"state: the task needs points \['bin', 'ball'\]"):
        lib.tubes_from_here(State.from_arrays(0.0, [[0.0, 0.0], [1.0, 1.0]], names=["effector", "box"]))


def test_identical_demos_still_give_finite_log_densities(carry):
    entry = TaskLibrary().learn_activity("to_bin", [carry[0]] * 4, n_envs=3, rng=0, velocity=False)
    tube = entry.tube_for(NEW_ENV)
    for x in (tube.mean, tube.mean + 0.5, tube.mean - 20.0):
        ll = tube.log_density(x)
        assert ll.shape == (tube.n_steps,) and np.all(np.isfinite(ll))
    # the covariance is the isotropic floor alone, scaled with the motion onto the new environment
    learned = entry.tubes[0]
    extent = diameter(learned.positions)
    np.testing.assert_allclose(learned.cov, np.broadcast_to(np.eye(2) * (POSITION_FLOOR * extent) ** 2,
                                                            learned.cov.shape), rtol=1e-9)
    span = lambda p: np.linalg.norm(p[-1] - p[0])  # noqa: E731
    scale = span(tube.positions) / span(learned.positions)
    np.testing.assert_allclose(np.linalg.eigvalsh(tube.cov), (scale * POSITION_FLOOR * extent) ** 2, rtol=1e-9)


def _turn_demos(rng):
    """3-D with orientation: the hand starts 0.3 above a cup, moves (1, 0.5, 0) while turning 0.8 rad
    about its own z; cup place and hand start orientation are random."""
    demos = []
    for _ in range(6):
        n = int(rng.integers(15, 20))
        s = np.linspace(0.0, 1.0, n)
        cup = rng.uniform(-1.0, 1.0, 3)
        Q = np.empty((n, 2, 4))
        Q[:, 0] = qmul(qnormalize(rng.normal(size=4)), axis_angle(np.tile([0.0, 0, 1], (n, 1)), 0.8 * s))
        Q[:, 1] = [1.0, 0.0, 0.0, 0.0]
        P = np.empty((n, 2, 3))
        P[:, 0] = cup + [0.0, 0.0, 0.3] + s[:, None] * [1.0, 0.5, 0.0] + 0.05 * np.sin(np.pi * s)[:, None] * [0, 0, 1]
        P[:, 1] = cup
        demos.append(Trajectory.from_arrays(2.0 * s, P, Q, names=["hand", "cup"]))
    return demos


def test_pose_tubes_start_and_end_at_the_desired_positions_and_orientations(tmp_path):
    lib = TaskLibrary()
    entry = lib.learn_activity("turn", _turn_demos(np.random.default_rng(0)), n_envs=4, rng=0, velocity=False)
    assert entry.env_P.shape == (4, 2, 3) and entry.env_keys.shape == (4, 3)
    here = axis_angle([1.0, 0.0, 0.0], 0.3)
    state = State.from_arrays(0.0, [[0.0, 0.0, 0.0], [2.0, 1.0, 0.0]], Q=[here, [1.0, 0, 0, 0]], names=["hand", "cup"])
    tube = lib.tubes_from_here(state)["turn"]
    assert tube.n_dims == 3 and tube.has_orientation and tube.mean.shape == (tube.n_steps, 7)
    assert tube.cov.shape == (tube.n_steps, 7, 7)
    # relEffStart cup fixes the start, relInit the end; relInit of Q turns the current orientation by r
    np.testing.assert_allclose(tube.positions[[0, -1]], [[2.0, 1.0, 0.3], [3.0, 1.5, 0.3]], atol=1e-9)
    r = axis_angle([0.0, 0.0, 1.0], 0.8)
    assert qangle(tube.orientations[0], here) == pytest.approx(0.0, abs=1e-6)
    assert qangle(tube.orientations[-1], qmul(here, r)) == pytest.approx(0.0, abs=1e-6)
    assert np.all(np.isfinite(tube.log_density(tube.mean)))
    lib.save(tmp_path / "pose.npz")
    back = TaskLibrary.load(tmp_path / "pose.npz")
    assert_same_entry(back["turn"], entry)
    assert_same_tube(back.tubes_from_here(state)["turn"], tube)


# -- files --------------------------------------------------------------------------------------------

def test_save_load_round_trip_gives_identical_tubes(lib, tmp_path):
    path = tmp_path / "lib.npz"
    lib.save(path)
    assert not (tmp_path / "lib.npz.tmp").exists()
    back = TaskLibrary.load(path)
    assert back.labels == lib.labels
    for label in lib.labels:
        assert_same_entry(back[label], lib[label])
    here, there = lib.tubes_from_here(NEW_ENV), back.tubes_from_here(NEW_ENV)
    for label in lib.labels:
        assert_same_tube(here[label], there[label])
    lib.save(path)  # overwriting works
    assert TaskLibrary.load(path).labels == lib.labels


def test_round_trip_keeps_each_tubes_demo_count(lib):
    entry = lib["to_bin"]
    back = TaskEntry.from_bytes(entry.to_bytes())
    assert [t.n_demos for t in back.tubes] == [t.n_demos for t in entry.tubes] == [4] * len(entry.tubes)


def test_entry_and_library_bytes_round_trip(lib):
    entry = lib["from_bin"]
    data = entry.to_bytes()
    assert isinstance(data, bytes) and zipfile.is_zipfile(io.BytesIO(data))
    assert_same_entry(TaskEntry.from_bytes(data), entry)
    back = TaskLibrary.from_bytes(lib.to_bytes())
    assert back.labels == lib.labels
    with pytest.raises(ValueError, match="entry bytes: expected exactly one entry, got 2"):
        TaskEntry.from_bytes(lib.to_bytes())
    with pytest.raises(ValueError, match="entry bytes: expected exactly one entry, got 0"):
        TaskEntry.from_bytes(TaskLibrary().to_bytes())
    assert len(TaskLibrary.from_bytes(TaskLibrary().to_bytes())) == 0


def _arrays(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _with_header(data: bytes, header: bytes | dict, drop: str | None = None) -> bytes:
    arrays = _arrays(data)
    raw = header if isinstance(header, bytes) else json.dumps(header).encode()
    arrays["header"] = np.frombuffer(raw, dtype=np.uint8)
    if drop:
        arrays = {k: v for k, v in arrays.items() if not k.endswith(drop)}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def test_file_is_npz_with_a_json_header(lib):
    arrays = _arrays(lib.to_bytes())
    header = json.loads(arrays["header"].tobytes().decode())
    assert header["format"] == FORMAT == "pft-library" and header["version"] == VERSION == 1
    assert [e["label"] for e in header["entries"]] == lib.labels
    assert all(a.dtype != object for a in arrays.values())


def _header(lib):
    return json.loads(_arrays(lib.to_bytes())["header"].tobytes().decode())


@pytest.mark.parametrize("make, match", [
    (lambda lib: b"", r"not a pft library file"),
    (lambda lib: b"definitely not a zip file" * 10, r"not a pft library file"),
    (lambda lib: lib.to_bytes()[: len(lib.to_bytes()) // 2], r"not a pft library file"),
    (lambda lib: _npz(weights=np.ones(3)), r"not a pft library file \(no header\)"),
    (lambda lib: _npz(header=np.frombuffer(b"{not json", dtype=np.uint8)), r"corrupt header"),
    (lambda lib: _npz(header=np.frombuffer(b"\xff\xfe", dtype=np.uint8)), r"corrupt header"),
    (lambda lib: _with_header(lib.to_bytes(), {"format": "other", "version": 1, "entries": []}),
     r"not a pft library file \(format 'other'\)"),
    (lambda lib: _with_header(lib.to_bytes(), b"[1, 2]"), r"not a pft library file \(format None\)"),
    (lambda lib: _with_header(lib.to_bytes(), _header(lib) | {"version": 99}),
     r"library format version 99, this pft reads version 1"),
    (lambda lib: _with_header(lib.to_bytes(), {"format": FORMAT, "entries": []}),
     r"library format version None, this pft reads version 1"),
    (lambda lib: _with_header(lib.to_bytes(), _header(lib), drop="tube0/cov"), r"corrupt library entry"),
    (lambda lib: _with_header(lib.to_bytes(), {"format": FORMAT, "version": 1}), r"corrupt library entry"),
    (lambda lib: _npz(header=np.array([{"format": FORMAT}], dtype=object)), r"not a pft library file"),
])
def test_corrupt_or_foreign_files_raise_a_clear_value_error(lib, tmp_path, make, match):
    path = tmp_path / "bad.npz"
    path.write_bytes(make(lib))
    with pytest.raises(ValueError, match=match):
        TaskLibrary.load(path)
    with pytest.raises(ValueError, match=match):
        TaskLibrary.from_bytes(path.read_bytes())


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # object arrays are pickled by numpy: load must refuse them
    return buf.getvalue()


def test_a_reserved_label_in_a_file_is_rejected(lib):
    header = _header(lib)
    header["entries"][0]["label"] = "unknown"
    with pytest.raises(ValueError, match="label: 'unknown' is reserved"):
        TaskLibrary.from_bytes(_with_header(lib.to_bytes(), header))


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such library file"):
        TaskLibrary.load(tmp_path / "missing.npz")


def test_velocity_tubes_carry_position_velocity_and_orientation_channels(tmp_path):
    entry = TaskLibrary().learn_activity("turn", _turn_demos(np.random.default_rng(0)), n_envs=3, rng=0)
    tube = entry.tubes[0]
    assert tube.has_velocity and tube.n_channels == 3 + 3 + 4
    assert tube.velocities.shape == (tube.n_steps, 3)
    np.testing.assert_allclose(tube.velocities[0], 0.0, atol=1e-9)   # no earlier sample at the start
    back = TaskEntry.from_bytes(entry.to_bytes())
    assert_same_entry(back, entry)


def test_gravity_is_saved_with_the_entry_and_old_files_load_with_the_thesis_rotation():
    demos = _turn_demos(np.random.default_rng(0))
    lib = TaskLibrary()
    default = lib.learn_activity("turn", demos, n_envs=3, rng=0, velocity=False)
    tilted = lib.learn_activity("turn_y", demos, n_envs=3, rng=0, velocity=False, gravity=[0.0, 2.0, 0.0])
    thesis = lib.learn_activity("turn_thesis", demos, n_envs=3, rng=0, velocity=False, gravity=None)
    assert (default.gravity, tilted.gravity, thesis.gravity) == ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), None)
    back = TaskLibrary.from_bytes(lib.to_bytes())
    for label in lib.labels:
        assert_same_entry(back[label], lib[label])
    # a file written before entries carried gravity: its tubes were pre-learned with the minimal rotation
    header = _header(lib)
    for meta in header["entries"]:
        del meta["gravity"]
    old = TaskLibrary.from_bytes(_with_header(lib.to_bytes(), header))
    assert all(old[label].gravity is None for label in old.labels)
    state = State.from_arrays(0.0, [[0.0, 0.0, 0.0], [-2.0, 1.0, -0.5]], Q=[IDENTITY, IDENTITY], names=["hand", "cup"])
    assert_same_tube(old["turn_thesis"].tube_for(state), thesis.tube_for(state))
    header["entries"][0]["gravity"] = [0.0, 0.0]
    with pytest.raises(ValueError, match="gravity"):
        TaskLibrary.from_bytes(_with_header(lib.to_bytes(), header))
    with pytest.raises(ValueError, match="gravity"):
        TaskLibrary().learn_activity("turn", demos, n_envs=1, rng=0, gravity=[0.0, 0.0, 0.0])


def test_an_entry_listing_discrete_channels_without_their_arrays_names_them():
    n = 15
    t = np.linspace(0.0, 1.4, n)
    P = np.column_stack([np.linspace(0, 2, n), np.zeros(n)])[:, None, :]
    demo = Trajectory.from_arrays(t, P, C={"force": np.linspace(0, 5, n)}, D={"grip": (np.arange(n) >= 7).astype(int)})
    lib = TaskLibrary()
    lib.learn_activity("close", [demo] * 3, n_envs=1, rng=0, velocity=False)
    data = lib.to_bytes()
    assert TaskLibrary.from_bytes(data)["close"].tubes[0].discrete[0].name == "grip"
    for kind in ("values", "log_prob"):
        with pytest.raises(ValueError, match=rf"library bytes: corrupt library entry 'close': missing arrays "
                                             rf"\['e0/tube0/discrete_{kind}/grip'\] "
                                             r"\(the entry lists discrete channels \['grip'\]\)"):
            TaskLibrary.from_bytes(_with_header(data, _header(lib), drop=f"discrete_{kind}/grip"))
    header = _header(lib)
    header["entries"][0]["discrete"] = ["grip", "valve"]     # a channel the tubes never had
    with pytest.raises(ValueError, match=r"entry bytes: corrupt library entry 'close': missing arrays "
                                         r"\['e0/tube0/discrete_log_prob/valve', "
                                         r"'e0/tube0/discrete_values/valve'\]"):
        TaskEntry.from_bytes(_with_header(data, header))
    header["entries"][0]["discrete"] = "grip"
    with pytest.raises(ValueError, match=r"corrupt library entry 'close': discrete: "
                                         r"expected a list of channel names, got 'grip'"):
        TaskLibrary.from_bytes(_with_header(data, header))
