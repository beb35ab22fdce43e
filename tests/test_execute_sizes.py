"""Object sizes (1 number: a sphere's radius, 3: a box's half-extents, m) on samples, states, trajectories,
recordings and the state payload: validated at the edge and never lost on the way."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from pft.recording import load_demo, save_demo
from pft.sample import Sample
from pft.trajectory import Trajectory
from services import schema

DOC = (b'{"t": 0, "effector": {"p": [0, 0, 0]}, "objects": {"cup": {"p": [1, 0, 0], "size": [0.04]},'
       b' "bin": {"p": [0, 1, 0], "q": [1, 0, 0, 0], "size": [0.1, 0.1, 0.06]}}}')
SIZES = {"cup": (0.04,), "bin": (0.1, 0.1, 0.06)}


def test_a_sample_carries_sizes_to_its_state_and_back():
    sample = msgspec.json.decode(DOC, type=Sample)
    state = sample.to_state()
    assert dict(state.sizes) == SIZES
    again = Sample.from_state(state)
    assert again.objects["cup"].size == [0.04] and again.objects["bin"].size == [0.1, 0.1, 0.06]
    assert again.effector.size is None
    message = schema.StateMessage.from_state("wam1", 1, state)
    decoded = msgspec.json.decode(msgspec.json.encode(message), type=schema.StateMessage)
    assert dict(decoded.to_state().sizes) == SIZES


@pytest.mark.parametrize("size", ["[0.0]", "[0.1, 0.2]", "[-0.1]", "[0.1, 0.1, 0.1, 0.1]"])
def test_bad_sizes_name_the_field(size):
    doc = b'{"t": 0, "effector": {"p": [0, 0, 0]}, "objects": {"cup": {"p": [1, 0, 0], "size": ' + size.encode() + b'}}}'
    with pytest.raises(msgspec.ValidationError, match=r"objects\.cup\.size"):
        msgspec.json.decode(doc, type=Sample)
    with pytest.raises(ValueError, match=r"sizes\['cup'\]"):
        Trajectory.from_arrays([0, 1], np.zeros((2, 2, 3)), names=("effector", "cup"), sizes={"cup": msgspec.json.decode(size)})
    with pytest.raises(ValueError, match="ball"):
        Trajectory.from_arrays([0, 1], np.zeros((2, 2, 3)), names=("effector", "cup"), sizes={"ball": 0.1})


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_recordings_keep_sizes(tmp_path, suffix):
    traj = Trajectory.from_arrays(np.arange(3.0), np.zeros((3, 3, 3)), names=("effector", "cup", "bin"), sizes=SIZES)
    path = save_demo(tmp_path / f"demo{suffix}", traj, label="pour")
    loaded, _ = load_demo(path)
    assert dict(loaded.sizes) == SIZES
    assert dict(loaded.state(1).sizes) == SIZES and dict(loaded.slice(0, 2).sizes) == SIZES
    assert dict(Trajectory.from_arrays(**loaded.to_arrays()).sizes) == SIZES
