"""Property tests of every payload decoder: any bytes, any JSON and any mutation of a valid payload is either
decoded or refused with a PayloadError (never another exception, never a RecursionError), and what is decoded
keeps every number in its documented range."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pft import State, TaskEntry, TaskLibrary, codec, sample
from services import schema
from services.library import task_message

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70),
                    st.floats(allow_nan=False, allow_infinity=False), st.floats(), st.text(max_size=12))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                           st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                           max_leaves=24)


def _state_doc() -> dict:
    s = State(t=1.5, P=np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]]), Q=np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]),
              names=("effector", "box"), C={"force": 1.0}, D={"hand_closed": 1})
    return msgspec.to_builtins(schema.StateMessage.from_state("wam1", 7, s))


@pytest.fixture(scope="module")
def valid_docs(carry) -> dict[type, dict]:
    entry = TaskLibrary().learn_activity("carry", carry[:4], n_envs=4, rng=0)
    learn = schema.LearnRequest.of("carry", carry[:2], n_envs=4, seed=0)
    return {schema.StateMessage: _state_doc(),
            schema.EpisodeMessage: {"v": 1, "robot": "wam1", "command": "start", "t": 0.0},
            schema.TaskMessage: msgspec.to_builtins(task_message(entry)),
            schema.LearnRequest: msgspec.to_builtins(learn),
            schema.LearnPlanRequest: msgspec.to_builtins(schema.LearnPlanRequest.of("plan", carry[:2], n_envs=4)),
            schema.ChangeNotice: {"v": 1, "label": "carry", "action": "put", "revision": 3}}


def _refused_or_decoded(data: bytes, type_: type) -> object | None:
    try:
        return schema.decode(data, type_)
    except schema.PayloadError as exc:
        assert str(exc).startswith(getattr(type_, "what", "payload")), exc
        return None


def _mutate(doc, path: list, value):
    """``doc`` with the node at ``path`` (indexes into dicts/lists, modulo their size) replaced by ``value``."""
    if not path or not isinstance(doc, (dict, list)) or not doc:
        return value
    if isinstance(doc, dict):
        key = sorted(doc)[path[0] % len(doc)]
        return {**doc, key: _mutate(doc[key], path[1:], value)}
    i = path[0] % len(doc)
    return [*doc[:i], _mutate(doc[i], path[1:], value), *doc[i + 1:]]


@pytest.mark.parametrize("type_", schema.PAYLOADS, ids=lambda t: t.__name__)
@FUZZ
@given(data=st.binary(max_size=200))
def test_any_bytes_are_decoded_or_refused(type_, data):
    _refused_or_decoded(data, type_)


@pytest.mark.parametrize("type_", schema.PAYLOADS, ids=lambda t: t.__name__)
@FUZZ
@given(doc=json_values)
def test_any_json_is_decoded_or_refused(type_, doc):
    _refused_or_decoded(json.dumps(doc).encode(), type_)


@pytest.mark.parametrize("name", ["StateMessage", "EpisodeMessage", "TaskMessage", "LearnRequest",
                                  "LearnPlanRequest", "ChangeNotice"])
@FUZZ
@given(path=st.lists(st.integers(0, 50), max_size=7), value=json_values)
def test_any_mutation_of_a_valid_payload_is_decoded_or_refused(valid_docs, name, path, value):
    type_ = getattr(schema, name)
    decoded = _refused_or_decoded(json.dumps(_mutate(valid_docs[type_], path, value)).encode(), type_)
    if isinstance(decoded, schema.StateMessage):
        state = decoded.to_state()
        assert np.all(np.abs(state.P) <= sample.MAX_COORDINATE) and abs(state.t) <= sample.MAX_TIME
        assert all(abs(v) <= sample.MAX_DISCRETE for v in state.D.values())


@pytest.mark.parametrize("type_", schema.PAYLOADS, ids=lambda t: t.__name__)
@settings(max_examples=20, deadline=None)
@given(depth=st.integers(codec.MAX_DEPTH + 1, 200_000), opener=st.sampled_from(["[", '{"a":']))
def test_deep_nesting_is_refused_before_decoding(type_, depth, opener):
    closer = "]" if opener == "[" else "}"
    data = ('{"v":1,"t":' + opener * depth + "1" + closer * depth + "}").encode()
    if len(data) > getattr(type_, "max_bytes", codec.MAX_PAYLOAD_BYTES):
        with pytest.raises(codec.PayloadTooLarge):
            schema.decode(data, type_)
        return
    with pytest.raises(codec.PayloadTooDeep, match=rf"nested deeper than {codec.MAX_DEPTH} levels"):
        schema.decode(data, type_)


def test_brackets_inside_strings_are_not_nesting():
    doc = dict(_state_doc(), robot="wam1")
    doc["effector"]["name"] = "[" * 90 + '\\"{' * 10
    assert codec.nesting_depth(json.dumps(doc).encode()) == 4   # {"objects": {"box": {"p": [
    assert schema.decode(json.dumps(doc).encode(), schema.StateMessage).effector.name.startswith("[[[")


def test_an_oversized_payload_is_refused_before_decoding():
    data = json.dumps(dict(_state_doc(), pad="x" * sample.MAX_SAMPLE_BYTES)).encode()
    with pytest.raises(codec.PayloadTooLarge, match=r"state: payload of \d+ bytes, over the limit of 65536"):
        schema.decode_state(data)
    assert codec.counter_name("state", codec.PayloadTooLarge("x")) == "state_too_large"
    assert codec.counter_name("state", codec.PayloadTooDeep("x")) == "state_too_deep"
    assert codec.counter_name("state", codec.PayloadError("x")) == "bad_state"


@pytest.mark.parametrize("field, value, match", [
    (("effector", "p", 0), 1e300, r"state\.effector\.p\[0\]: expected a number >= -1000000.0 and <= 1000000.0|"
                                  r"state\.effector\.p\[0\]: expected a number <= 1000000.0"),
    (("objects", "box", "p", 1), -1e7, r"state\.objects\.box\.p\[1\]"),
    (("t",), -1e11, r"state\.t: expected a number >= -10000000000.0"),
    (("seq",), 10 ** 30, r"state\.seq"),
    (("D", "hand_closed"), 10 ** 20, r"state\.D\.hand_closed"),
    (("C", "force"), 1e12, r"state\.C\.force"),
])
def test_numbers_out_of_range_are_refused_naming_the_field(field, value, match):
    doc = _state_doc()
    node = doc
    for key in field[:-1]:
        node = node[key]
    node[field[-1]] = value
    with pytest.raises(schema.PayloadError, match=match):
        schema.decode(json.dumps(doc).encode(), schema.StateMessage)


def test_numbers_at_their_limits_are_accepted():
    doc = _state_doc()
    doc["effector"]["p"] = [sample.MAX_COORDINATE, -sample.MAX_COORDINATE, 0.0]
    doc["t"], doc["seq"], doc["D"]["hand_closed"] = -sample.MAX_TIME, schema.MAX_SEQ, sample.MAX_DISCRETE
    state = schema.decode(json.dumps(doc).encode(), schema.StateMessage).to_state()
    assert state.P[0, 0] == sample.MAX_COORDINATE and math.isfinite(float(np.sum(state.P ** 2)))


@pytest.fixture(scope="module")
def entry_bytes(carry) -> bytes:
    return TaskLibrary().learn_activity("carry", carry[:4], n_envs=4, rng=0).to_bytes()


@FUZZ
@given(data=st.binary(max_size=400))
def test_any_bytes_as_an_entry_are_refused_with_a_value_error(data):
    with pytest.raises(ValueError, match=r"^entry bytes: "):
        TaskEntry.from_bytes(data)


@FUZZ
@given(where=st.integers(0, 10 ** 6), junk=st.binary(min_size=1, max_size=64))
def test_a_damaged_entry_is_refused_with_a_value_error_or_read_whole(entry_bytes, where, junk):
    i = where % len(entry_bytes)
    data = entry_bytes[:i] + junk + entry_bytes[i + len(junk):]
    try:
        entry = TaskEntry.from_bytes(data)
    except ValueError as exc:
        assert str(exc).startswith("entry bytes")
        return
    assert entry.label == "carry"
