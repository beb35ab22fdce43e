"""The sample type's per-sample path: to_state builds the same State as State's own constructor."""

from __future__ import annotations

import dataclasses

import msgspec
import numpy as np
import pytest

from pft import State
from pft.sample import Sample, _state


def test_to_state_equals_the_constructor_field_by_field():
    doc = b'{"t": 0.5, "effector": {"p": [1, 2, 3], "q": [0, 1, 0, 0]}, "objects": {"box": {"p": [4, 5, 6]}}, ' \
          b'"C": {"force": 1.5}, "D": {"grip": 1}}'
    sample = msgspec.json.decode(doc, type=Sample)
    state = sample.to_state()
    want = State(t=0.5, P=np.array([[1.0, 2, 3], [4, 5, 6]]), Q=np.array([[0.0, 1, 0, 0], [1, 0, 0, 0]]),
                 names=("effector", "box"), C={"force": 1.5}, D={"grip": 1})
    assert [f.name for f in dataclasses.fields(State)] == list(vars(state))   # every field, none more
    for f in dataclasses.fields(State):
        got, expected = getattr(state, f.name), getattr(want, f.name)
        if isinstance(expected, np.ndarray):
            assert got.dtype == np.float64 and not got.flags.writeable
            np.testing.assert_array_equal(got, expected)
        else:
            assert got == expected, f.name
    assert type(state) is State and dataclasses.is_dataclass(state)
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.t = 1.0


def test_state_helper_writes_exactly_the_given_fields():
    P, Q = np.zeros((1, 2)), np.array([[1.0, 0, 0, 0]])
    state = _state(0.25, P, Q, ("effector",), {}, {"grip": 0}, {})
    assert state.P is P and state.Q is Q
    assert (state.t, state.names, state.C, state.D) == (0.25, ("effector",), {}, {"grip": 0})
