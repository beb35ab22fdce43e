"""Keys and payloads of services/schema.py: round trips and errors that name the field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pft import FlowTube, State
from services import schema


def make_state(t: float = 1.5) -> State:
    return State(t=t, P=np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]]),
                 Q=np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]), names=("effector", "box"),
                 C={"force": 2.5}, D={"hand_closed": 1})


def test_keys():
    assert schema.state_key("wam1") == "pft/robots/wam1/state"
    assert schema.episode_key("wam1") == "pft/robots/wam1/episode"
    assert schema.likelihoods_key("wam1") == "pft/robots/wam1/likelihoods"
    assert schema.tubes_key("wam1") == "pft/robots/wam1/tubes"
    assert schema.status_key("wam1") == "pft/robots/wam1/status"
    assert schema.task_key("pour") == "pft/library/tasks/pour"
    assert schema.demos_key("pour") == "pft/library/tasks/pour/demos"
    assert schema.alive_key("library", "abc") == "pft/alive/library/abc"
    assert schema.LEARN_ACTIVITY == "pft/learn/activity" and schema.LEARN_PLAN == "pft/learn/plan"
    assert schema.robot_from_key("pft/robots/wam1/state") == "wam1"
    assert schema.parse_task_key("pft/library/tasks/pour/demos") == ("pour", "demos")
    assert schema.alive_from_key("pft/alive/recognizer/x1") == ("recognizer", "x1")


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x?y", "$z", "h#"])
def test_key_chunks_are_checked(bad):
    with pytest.raises(schema.PayloadError, match="robot"):
        schema.state_key(bad)


def test_state_round_trip():
    msg = schema.StateMessage.from_state("wam1", 17, make_state())
    doc = json.loads(msg.to_json())
    assert doc["v"] == 1 and doc["robot"] == "wam1" and doc["seq"] == 17 and doc["t"] == 1.5
    assert doc["effector"] == {"p": [0.1, 0.2, 0.3], "q": [1.0, 0.0, 0.0, 0.0]}
    back = schema.StateMessage.from_json(msg.to_json())
    np.testing.assert_array_equal(back.P, msg.P)
    np.testing.assert_array_equal(back.Q, msg.Q)
    assert back.names == ("effector", "box") and back.C == {"force": 2.5} and back.D == {"hand_closed": 1}
    state = back.to_state()
    assert state.t == 1.5 and state.position("box").tolist() == [1.0, 2.0, 3.0]


def test_state_minimal_payload_from_any_client():
    msg = schema.StateMessage.from_json(b'{"v": 1, "t": 0.25, "effector": {"p": [1, 2]}}', robot="r2")
    assert msg.robot == "r2" and msg.seq == 0 and msg.P.shape == (1, 2)
    np.testing.assert_array_equal(msg.Q, [[1.0, 0.0, 0.0, 0.0]])


@pytest.mark.parametrize("payload, match", [
    (b"{nope", r"state: invalid JSON"),
    (b"[1, 2]", r"state: expected a JSON object"),
    (b'{"t": 0, "effector": {"p": [1, 2]}}', r"state\.v: missing"),
    (b'{"v": 2, "t": 0, "effector": {"p": [1, 2]}}', r"state\.v: unsupported version 2"),
    (b'{"v": 1, "effector": {"p": [1, 2]}}', r"state\.t: missing"),
    (b'{"v": 1, "t": NaN, "effector": {"p": [1, 2]}}', r"state\.t: expected a finite number, got nan"),
    (b'{"v": 1, "t": 0}', r"state\.effector: missing"),
    (b'{"v": 1, "t": 0, "effector": {}}', r"state\.effector\.p: missing"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1]}}', r"state\.effector\.p: expected 2 or 3 numbers, got 1"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, "2"]}}', r"state\.effector\.p\[1\]: expected a number, got str"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, true]}}', r"state\.effector\.p\[1\]: expected a number, got bool"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2], "q": [1, 0, 0]}}', r"state\.effector\.q: expected 4 numbers, got 3"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2], "q": [2, 0, 0, 0]}}', r"state\.effector\.q: expected a unit"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}, "objects": {"box": {"p": [1, 2, 3]}}}',
     r"state\.objects\.box\.p: expected 2 numbers, got 3"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}, "D": {"grip": 0.5}}', r"state\.D\.grip: discrete"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}, "C": {"f": Infinity}}', r"state\.C\.f: expected a finite"),
    (b'{"v": 1, "t": 0, "seq": -1, "effector": {"p": [1, 2]}}', r"state\.seq: expected an integer >= 0"),
])
def test_state_errors_name_the_field(payload, match):
    with pytest.raises(schema.PayloadError, match=match):
        schema.StateMessage.from_json(payload, robot="r1")


def test_state_without_robot_anywhere():
    with pytest.raises(schema.PayloadError, match=r"state\.robot: missing"):
        schema.StateMessage.from_json(b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}}')


def test_likelihoods_round_trip_with_minus_infinity_as_null():
    msg = schema.LikelihoodsMessage("wam1", 3, 17, 12.5, {"pour": -12.0, "stir": -math.inf, "unknown": -30.0},
                                    "pour", {"pour": 0.5, "stir": 0.0}, {"pour": 10, "stir": 0}, 0.0004)
    doc = json.loads(msg.to_json())
    assert doc["loglik"] == {"pour": -12.0, "stir": None, "unknown": -30.0}
    back = schema.LikelihoodsMessage.from_json(msg.to_json())
    assert back.loglik["stir"] == -math.inf and back.best == "pour" and back.matched == {"pour": 10, "stir": 0}
    assert back.episode == 3 and back.seq == 17 and back.latency_s == 0.0004


def test_likelihoods_missing_field():
    with pytest.raises(schema.PayloadError, match=r"likelihoods\.best: missing"):
        schema.LikelihoodsMessage.from_json(b'{"v":1,"robot":"a","episode":1,"seq":0,"t":0,"loglik":{}}')


def test_tubes_round_trip_as_base64_npz():
    mean = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    tube = FlowTube.from_moments(mean, np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)), [0.0, 0.5, 1.0], [0.1] * 3,
                                 n_dims=2, has_orientation=False, n_demos=4)
    env = State(t=0.0, P=np.zeros((1, 2)), Q=np.array([[1.0, 0, 0, 0]]), names=("effector",))
    msg = schema.TubesMessage("wam1", 2, {"pour": tube}, env)
    doc = json.loads(msg.to_json())
    assert set(doc["tubes"]["pour"]) == {"npz_b64"}
    back = schema.TubesMessage.from_json(msg.to_json())
    np.testing.assert_allclose(back.tubes["pour"].mean, mean)
    np.testing.assert_allclose(back.tubes["pour"].cov, tube.cov)
    assert back.tubes["pour"].n_demos == 4 and back.episode == 2 and back.environment.n_dims == 2


def test_tubes_bad_base64():
    bad = b'{"v":1,"robot":"a","episode":1,"environment":{"t":0,"effector":{"p":[0,0]}},"tubes":{"x":{"npz_b64":"@@"}}}'
    with pytest.raises(schema.PayloadError, match=r"tubes\.tubes\.x\.npz_b64: invalid base64"):
        schema.TubesMessage.from_json(bad)


def test_episode_status_change_ack_progress():
    ep = schema.EpisodeMessage.from_json(b'{"v":1,"command":"start"}', robot="wam1")
    assert ep == schema.EpisodeMessage("wam1", "start", 0.0)
    with pytest.raises(schema.PayloadError, match=r"episode\.command: expected one of"):
        schema.EpisodeMessage.from_json(b'{"v":1,"robot":"a","command":"go"}')
    st = schema.StatusMessage("wam1", "wam-can", 3.0, True, {"pucks": 7})
    assert schema.StatusMessage.from_json(st.to_json()) == st
    note = schema.ChangeNotice("pour", "put", 12)
    assert schema.ChangeNotice.from_json(note.to_json()) == note
    ack = schema.Ack(False, "pour", 3, "nope")
    assert schema.Ack.from_json(ack.to_json()) == ack
    pr = schema.ProgressMessage("r1", "pour", 3, 10)
    assert schema.ProgressMessage.from_json(pr.to_json()) == pr


def test_task_and_learn_messages():
    task = schema.TaskMessage("pour", b"\x00\x01npz", 5, (), ("P.absEnd.effector",), "table", 7, 1.0)
    back = schema.TaskMessage.from_json(task.to_json())
    assert back.entry == b"\x00\x01npz" and back.relevant == ("P.absEnd.effector",) and back.revision == 7
    from pft import Trajectory
    demo = Trajectory.from_arrays([0.0, 0.1, 0.2], [[0, 0], [1, 0], [2, 0]], D={"g": [1, 1, 1]})
    req = schema.LearnRequest("pour", (demo,), n_envs=5, seed=3, request="abc", append=True)
    back = schema.LearnRequest.from_json(req.to_json())
    assert back.label == "pour" and back.n_envs == 5 and back.seed == 3 and back.append
    np.testing.assert_array_equal(back.demos[0].P, demo.P)
    np.testing.assert_array_equal(back.demos[0].t, demo.t)
    doc = json.loads(req.to_json())
    doc["demos"][0]["samples"][1]["effector"]["p"] = [1]
    with pytest.raises(schema.PayloadError, match=r"learn\.demos\[0\]\.samples\[1\]\.effector\.p: expected 2 or 3 numbers, got 1"):
        schema.LearnRequest.from_json(json.dumps(doc).encode())
    reply = schema.LearnReply(True, "pour", 5, ("a.b.c",), "tbl", 2, 0.5)
    assert schema.LearnReply.from_json(reply.to_json()) == reply


def test_dumps_rejects_nan():
    with pytest.raises(ValueError):
        schema.dumps({"x": float("nan")})


# -- the recognizer's fast state decode --------------------------------------------------
_BASE_DOCS = [
    {"v": 1, "robot": "r1", "seq": 3, "t": 0.5, "effector": {"p": [1.0, 2.0]},
     "objects": {"box": {"p": [3, 4.5]}, "bin": {"p": [0.0, -1.0]}}, "D": {"grip": 1}},
    {"v": 1, "seq": 0, "t": 2, "effector": {"p": [0.1, 0.2, 0.3], "q": [0.0, 1.0, 0.0, 0.0], "name": "hand"},
     "objects": {"cup": {"p": [1.0, 2.0, 3.0], "q": [0.7071, 0.7071, 0.0, 0.0]}}, "C": {"force": 2.5}},
]
_BAD_LEAVES = [None, True, "1", float("nan"), float("inf"), [], {}, [1.0, 2.0], [1, 0, 0, 0], 0, -1, 2.0, 1.5, 10**400]


def _leaves(doc, path=()):
    """Every (path, value) of a nested dict/list document, containers included."""
    yield path, doc
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        yield from _leaves(v, path + (k,))


def _mutated(doc, path, value):
    out = json.loads(json.dumps(doc))
    *head, last = path
    target = out
    for k in head:
        target = target[k]
    if value is _DELETE:
        del target[last]
    else:
        target[last] = value
    return out


_DELETE = object()


def _decode_both(doc):
    """(fast result or None, slow result or the PayloadError it raised)."""
    fast = schema._fast_state(json.dumps(doc).encode(), "r1")
    try:
        slow = schema.StateMessage.from_dict(doc, robot="r1")
    except schema.PayloadError as exc:
        slow = exc
    return fast, slow


def test_fast_state_accepts_exactly_what_the_field_by_field_path_accepts():
    checked = 0
    for base in _BASE_DOCS:
        docs = [base]
        for path, _ in _leaves(base):
            if path:
                docs += [_mutated(base, path, v) for v in (*_BAD_LEAVES, _DELETE)]
        for doc in docs:
            try:
                fast, slow = _decode_both(doc)
            except OverflowError:
                continue  # 10**400 as a float: decode_state turns this into a PayloadError (test below)
            if fast is None:
                continue  # the fast path is allowed to defer to the slow one
            assert not isinstance(slow, Exception), (doc, slow)
            name, seq, state = fast
            assert (name, seq, state.t, state.names) == (slow.robot, slow.seq, slow.t, slow.names)
            np.testing.assert_allclose(state.P, slow.P)
            np.testing.assert_allclose(state.Q, slow.Q)
            assert state.C == slow.C and state.D == slow.D
            assert not state.P.flags.writeable and not state.Q.flags.writeable
            checked += 1
        assert schema._fast_state(json.dumps(base).encode(), "r1") is not None  # the common case is fast
    assert checked > 20


def test_state_number_out_of_range_is_a_payload_error():
    with pytest.raises(schema.PayloadError, match=r"state.t: number out of range"):
        schema.decode_state(b'{"v":1,"t":1' + b"0" * 400 + b',"effector":{"p":[1,2]}}', robot="r1")


def test_likelihoods_encoder_from_arrays():
    enc = schema.LikelihoodsEncoder(("pour", "stir"))
    data = enc.encode("wam1", 3, 17, 12.5, np.array([-12.0, -np.inf]), -30.0, "pour", np.array([9, 0]),
                      np.array([20, 10]), 0.0004)
    doc = json.loads(data)
    assert doc["loglik"] == {"pour": -12.0, "stir": None, "unknown": -30.0}
    assert doc["progress"] == {"pour": 0.5, "stir": 0.1} and doc["matched"] == {"pour": 9, "stir": 0}
    back = schema.LikelihoodsMessage.from_json(data)
    assert back.loglik["stir"] == -math.inf and back.best == "pour" and back.seq == 17 and back.episode == 3


def test_only_state_and_episode_match_the_recognizers_one_subscription():
    # the recognizer takes both through "pft/robots/*/$*e" (one queue keeps their order)
    import zenoh

    sub = zenoh.KeyExpr("pft/robots/*/$*e")
    topics = (schema.state_key, schema.episode_key, schema.likelihoods_key, schema.tubes_key, schema.status_key)
    matched = [key("r1") for key in topics if sub.intersects(zenoh.KeyExpr(key("r1")))]
    assert matched == [schema.state_key("r1"), schema.episode_key("r1")]
