"""Demonstration files (pft/recording.py): JSON Lines and npz round trips, errors naming file, line and field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pft import Trajectory
from pft.recording import demo_from_dict, demo_to_dict, load_demo, load_demos, parse_sample, save_demo


def planar() -> Trajectory:
    return Trajectory.from_arrays([10.0, 10.1, 10.2], [[[0, 0], [5, 5]], [[1, 0], [5, 5]], [[2, 1], [5, 5]]],
                                  names=["hand", "box"], D={"grip": [0, 1, 1]}, C={"force": [0.0, 0.5, 1.0]})


def spatial() -> Trajectory:
    q = np.array([1.0, 0.0, 0.0, 0.0])
    Q = np.stack([q, [np.cos(0.1), np.sin(0.1), 0, 0], [np.cos(0.2), np.sin(0.2), 0, 0]])[:, None, :]
    return Trajectory.from_arrays([0.0, 0.01, 0.02], [[0.1, 0.2, 0.3], [0.1, 0.2, 0.4], [0.1, 0.3, 0.5]], Q)


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
@pytest.mark.parametrize("make", [planar, spatial])
def test_round_trip(tmp_path, suffix, make):
    traj = make()
    path = save_demo(tmp_path / f"demo{suffix}", traj, label="pour", robot="wam1", meta={"trial": 3})
    back, meta = load_demo(path)
    assert meta == {"label": "pour", "robot": "wam1", "meta": {"trial": 3}}
    np.testing.assert_array_equal(back.t, traj.t)  # the recorded clock is kept
    np.testing.assert_allclose(back.P, traj.P)
    np.testing.assert_allclose(back.Q, traj.Q)
    assert back.names == traj.names and back.has_orientation == traj.has_orientation
    assert {k: list(v) for k, v in back.D.items()} == {k: list(v) for k, v in traj.D.items()}
    assert set(back.C) == set(traj.C)


def test_jsonl_layout(tmp_path):
    path = save_demo(tmp_path / "d.jsonl", planar(), label="pour")
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["format"] == "pft-demo" and header["v"] == 1 and header["names"] == ["hand", "box"]
    assert header["n_samples"] == 3 and header["has_orientation"] is False
    first = json.loads(lines[1])
    assert first == {"t": 10.0, "effector": {"p": [0.0, 0.0], "name": "hand"}, "objects": {"box": {"p": [5.0, 5.0]}},
                     "C": {"force": 0.0}, "D": {"grip": 0}}


def test_bad_line_is_named(tmp_path):
    path = save_demo(tmp_path / "d.jsonl", planar(), label="pour")
    lines = path.read_text().splitlines()
    sample = json.loads(lines[2])
    sample["objects"]["box"]["p"] = [5.0]
    lines[2] = json.dumps(sample)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"d\.jsonl:3 sample\.objects\.box\.p: expected 2 numbers, got 1"):
        load_demo(path)


def test_invalid_json_line_and_header(tmp_path):
    path = tmp_path / "x.jsonl"
    path.write_text('{"format": "pft-demo", "v": 1}\n{"t": 0, oops}\n')
    with pytest.raises(ValueError, match=r"x\.jsonl:2: invalid JSON"):
        load_demo(path)
    path.write_text('{"format": "other", "v": 1}\n')
    with pytest.raises(ValueError, match=r"x\.jsonl:1 header\.format: expected 'pft-demo'"):
        load_demo(path)


def test_time_must_increase(tmp_path):
    path = save_demo(tmp_path / "d.jsonl", planar())
    lines = path.read_text().splitlines()
    sample = json.loads(lines[3])
    sample["t"] = 10.0
    lines[3] = json.dumps(sample)
    path.write_text("\n".join(lines))
    with pytest.raises(ValueError, match=r"d\.jsonl:4 sample\.t: time must increase"):
        load_demo(path)


def test_sample_count_is_checked(tmp_path):
    path = save_demo(tmp_path / "d.jsonl", planar())
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-1]))
    with pytest.raises(ValueError, match=r"header\.n_samples: says 3, the file has 2 samples"):
        load_demo(path)


def test_load_demos_directory(tmp_path):
    save_demo(tmp_path / "b.npz", planar(), label="pour")
    save_demo(tmp_path / "a.jsonl", planar(), label="stir")
    (tmp_path / "notes.txt").write_text("ignored")
    demos = load_demos(tmp_path)
    assert [m["label"] for _, m in demos] == ["stir", "pour"]  # sorted by file name
    assert [m["label"] for _, m in load_demos(tmp_path, label="pour")] == ["pour"]
    with pytest.raises(ValueError, match="no demonstrations labelled 'cut'"):
        load_demos(tmp_path, label="cut")


def test_demo_documents_and_sample_parser():
    traj, info = demo_from_dict(demo_to_dict(planar(), label="pour"))
    assert info["label"] == "pour" and traj.n_steps == 3
    bare, _ = demo_from_dict({"samples": [{"t": 0, "effector": {"p": [0, 0]}}, {"t": 1, "effector": {"p": [1, 0]}}]})
    assert bare.names == ("effector",) and not bare.has_orientation
    state, has_q = parse_sample({"t": 2, "effector": {"p": [1, 2, 3], "q": [0, 0, 0, 1]}})
    assert has_q and state.Q[0].tolist() == [0.0, 0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match=r"demo\.samples: a demonstration needs at least 2 samples, got 1"):
        demo_from_dict({"samples": [{"t": 0, "effector": {"p": [0, 0]}}]})
    with pytest.raises(ValueError, match=r"samples\[1\]\.objects: points"):
        demo_from_dict({"samples": [{"t": 0, "effector": {"p": [0, 0]}},
                                    {"t": 1, "effector": {"p": [0, 0]}, "objects": {"box": {"p": [1, 1]}}}]})


def test_a_number_too_large_for_a_float_is_a_named_error():
    with pytest.raises(ValueError, match=r"sample\.t: number out of range"):
        parse_sample({"t": 10 ** 400, "effector": {"p": [0, 0]}})
    with pytest.raises(ValueError, match=r"sample\.C\.f: expected a finite number, got nan"):
        parse_sample({"t": 0, "effector": {"p": [0, 0]}, "C": {"f": float("nan")}})
