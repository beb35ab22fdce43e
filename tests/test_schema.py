"""Keys (services/keys.py) and payloads (services/schema/): round trips and errors that name the field."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from pft import FlowTube, State
from services import keys, schema


def make_state(t: float = 1.5) -> State:
    return State(t=t, P=np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]]),
                 Q=np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]), names=("effector", "box"),
                 C={"force": 2.5}, D={"hand_closed": 1})


def test_keys():
    assert keys.state_key("wam1") == "pft/robots/wam1/state"
    assert keys.episode_key("wam1") == "pft/robots/wam1/episode"
    assert keys.likelihoods_key("wam1") == "pft/robots/wam1/likelihoods"
    assert keys.tubes_key("wam1") == "pft/robots/wam1/tubes"
    assert keys.status_key("wam1") == "pft/robots/wam1/status"
    assert keys.task_key("pour") == "pft/library/tasks/pour"
    assert keys.demos_key("pour") == "pft/library/tasks/pour/demos"
    assert keys.alive_key("library", "abc") == "pft/alive/library/abc"
    assert keys.LEARN_ACTIVITY == "pft/learn/activity" and keys.LEARN_PLAN == "pft/learn/plan"
    assert keys.robot_from_key("pft/robots/wam1/state") == "wam1"
    assert keys.parse_task_key("pft/library/tasks/pour/demos") == ("pour", "demos")
    assert keys.alive_from_key("pft/alive/recognizer/x1") == ("recognizer", "x1")


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x?y", "$z", "h#"])
def test_key_chunks_are_checked(bad):
    with pytest.raises(schema.PayloadError, match="robot"):
        keys.state_key(bad)


def test_state_round_trip():
    msg = schema.StateMessage.from_state("wam1", 17, make_state())
    doc = json.loads(schema.encode(msg))
    assert doc["v"] == 1 and doc["robot"] == "wam1" and doc["seq"] == 17 and doc["t"] == 1.5
    assert doc["effector"] == {"p": [0.1, 0.2, 0.3], "q": [1.0, 0.0, 0.0, 0.0]}
    back = schema.decode(schema.encode(msg), schema.StateMessage)
    assert back == msg
    state = back.to_state()
    np.testing.assert_array_equal(state.P, make_state().P)
    np.testing.assert_array_equal(state.Q, make_state().Q)
    assert state.names == ("effector", "box") and state.C == {"force": 2.5} and state.D == {"hand_closed": 1}
    assert state.t == 1.5 and state.position("box").tolist() == [1.0, 2.0, 3.0]
    assert not state.P.flags.writeable and not state.Q.flags.writeable


def test_state_minimal_payload_from_any_client():
    robot, seq, state = schema.decode_state(b'{"v": 1, "t": 0.25, "effector": {"p": [1, 2]}}', robot="r2")
    assert robot == "r2" and seq == 0 and state.P.shape == (1, 2)
    np.testing.assert_array_equal(state.Q, [[1.0, 0.0, 0.0, 0.0]])
    _, _, state = schema.decode_state(b'{"t": 0, "effector": {"p": [1, 2]}}', robot="r2")   # no "v": this version
    assert state.t == 0.0


@pytest.mark.parametrize("type_", schema.PAYLOADS, ids=lambda t: t.__name__)
def test_every_payload_names_itself_in_framing_errors(type_):
    decoders = [lambda data: schema.decode(data, type_)]
    if type_ is schema.StateMessage:
        decoders.append(lambda data: schema.decode_state(data, robot="r1"))
    for decode in decoders:
        for data, error in ((b"{nope", ": invalid JSON"), (b"[1, 2]", ": expected a JSON object, got array"),
                            (b'{"v": 2, "t": 0, "effector": {"p": [1, 2]}}', ".v: unsupported version 2")):
            with pytest.raises(schema.PayloadError, match="^" + re.escape(type_.what + error)):
                decode(data)


@pytest.mark.parametrize("payload, match", [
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
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}, "D": {"grip": 0.5}}', r"state\.D\.grip: expected an integer, got float"),
    (b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}, "C": {"f": Infinity}}', r"state\.C\.f: expected a finite"),
    (b'{"v": 1, "t": 0, "seq": -1, "effector": {"p": [1, 2]}}', r"state\.seq: expected an integer >= 0"),
])
def test_state_errors_name_the_field(payload, match):
    with pytest.raises(schema.PayloadError, match=match):
        schema.decode_state(payload, robot="r1")
    with pytest.raises(schema.PayloadError, match=match):
        schema.decode(payload, schema.StateMessage)


def test_state_without_robot_anywhere():
    with pytest.raises(schema.PayloadError, match=r"state\.robot: missing"):
        schema.decode_state(b'{"v": 1, "t": 0, "effector": {"p": [1, 2]}}')
    with pytest.raises(schema.PayloadError, match=r"state\.robot: .a/b. contains ./., not allowed in a key chunk"):
        schema.decode_state(b'{"v": 1, "robot": "a/b", "t": 0, "effector": {"p": [1, 2]}}')


def test_likelihoods_round_trip_with_minus_infinity_as_null():
    msg = schema.LikelihoodsMessage("wam1", 3, 17, 12.5, {"pour": -12.0, "stir": -math.inf, "unknown": -30.0},
                                    "pour", {"pour": 0.5, "stir": 0.0}, {"pour": 10, "stir": 0}, 0.0004)
    doc = json.loads(schema.encode(msg))
    assert doc["loglik"] == {"pour": -12.0, "stir": None, "unknown": -30.0}
    back = schema.decode(schema.encode(msg), schema.LikelihoodsMessage)
    assert back.loglik["stir"] == -math.inf and back.best == "pour" and back.matched == {"pour": 10, "stir": 0}
    assert back.episode == 3 and back.seq == 17 and back.latency_s == 0.0004


def test_likelihoods_missing_field():
    with pytest.raises(schema.PayloadError, match=r"likelihoods\.best: missing"):
        schema.decode(b'{"v":1,"robot":"a","episode":1,"seq":0,"t":0,"loglik":{}}', schema.LikelihoodsMessage)


def test_tubes_round_trip_as_base64_npz():
    mean = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    tube = FlowTube.from_moments(mean, np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)), [0.0, 0.5, 1.0], [0.1] * 3,
                                 n_dims=2, has_orientation=False, n_demos=4)
    env = State(t=0.0, P=np.zeros((1, 2)), Q=np.array([[1.0, 0, 0, 0]]), names=("effector",))
    msg = schema.TubesMessage.of("wam1", 2, {"pour": tube}, env)
    doc = json.loads(schema.encode(msg))
    assert set(doc["tubes"]["pour"]) == {"npz_b64"}
    back = schema.decode(schema.encode(msg), schema.TubesMessage)
    np.testing.assert_allclose(back.tubes["pour"].mean, mean)
    np.testing.assert_allclose(back.tubes["pour"].cov, tube.cov)
    assert back.tubes["pour"].n_demos == 4 and back.episode == 2 and back.environment.n_dims == 2


def test_tubes_bad_base64():
    bad = b'{"v":1,"robot":"a","episode":1,"environment":{"t":0,"effector":{"p":[0,0]}},"tubes":{"x":{"npz_b64":"@@"}}}'
    with pytest.raises(schema.PayloadError, match=r"tubes\.tubes\.x\.npz_b64: invalid base64"):
        schema.decode(bad, schema.TubesMessage)


def test_episode_status_change_ack_progress():
    ep = schema.decode(b'{"v":1,"command":"start"}', schema.EpisodeMessage)
    assert ep == schema.EpisodeMessage(command="start")
    with pytest.raises(schema.PayloadError, match=r"episode\.command: missing"):
        schema.decode(b'{"v":1,"robot":"a"}', schema.EpisodeMessage)
    with pytest.raises(schema.PayloadError, match=r"episode\.command: expected one of"):
        schema.decode(b'{"v":1,"robot":"a","command":"go"}', schema.EpisodeMessage)
    st = schema.StatusMessage("wam1", "wam-can", 3.0, True, {"pucks": 7})
    assert schema.decode(schema.encode(st), schema.StatusMessage) == st
    note = schema.ChangeNotice("pour", "put", 12)
    assert schema.decode(schema.encode(note), schema.ChangeNotice) == note
    ack = schema.Reply(ok=False, label="pour", revision=3, error="nope")
    assert schema.decode(schema.encode(ack), schema.Reply) == ack
    pr = schema.ProgressMessage("r1", "pour", 3, 10)
    assert schema.decode(schema.encode(pr), schema.ProgressMessage) == pr


def test_task_and_learn_messages():
    task = schema.TaskMessage("pour", b"\x00\x01npz", 5, (), ("P.absEnd.effector",), "table", 7, 1.0)
    back = schema.decode(schema.encode(task), schema.TaskMessage)
    assert back.entry == b"\x00\x01npz" and back.relevant == ("P.absEnd.effector",) and back.revision == 7
    from pft import Trajectory
    demo = Trajectory.from_arrays([0.0, 0.1, 0.2], [[0, 0], [1, 0], [2, 0]], D={"g": [1, 1, 1]})
    req = schema.LearnRequest.of("pour", (demo,), n_envs=5, seed=3, request="abc", append=True)
    back = schema.decode(schema.encode(req), schema.LearnRequest)
    assert back.label == "pour" and back.n_envs == 5 and back.seed == 3 and back.append
    np.testing.assert_array_equal(back.demos[0].P, demo.P)
    np.testing.assert_array_equal(back.demos[0].t, demo.t)
    doc = json.loads(schema.encode(req))
    doc["demos"][0]["samples"][1]["effector"]["p"] = [1]
    with pytest.raises(schema.PayloadError, match=r"learn\.demos\[0\]\.samples\[1\]\.effector\.p: expected 2 or 3 numbers, got 1"):
        schema.decode(json.dumps(doc).encode(), schema.LearnRequest)
    reply = schema.LearnReply(ok=True, label="pour", n_demos=5, relevant=("a.b.c",), features="tbl", revision=2,
                              elapsed_s=0.5)
    assert schema.decode(schema.encode(reply), schema.LearnReply) == reply


def test_encode_writes_non_finite_numbers_as_null():
    assert json.loads(schema.encode({"x": float("nan"), "y": -math.inf})) == {"x": None, "y": None}


# -- the recognizer's state decode --------------------------------------------------------
_BASE_DOCS = [
    {"v": 1, "robot": "r1", "seq": 3, "t": 0.5, "effector": {"p": [1.0, 2.0]},
     "objects": {"box": {"p": [3, 4.5]}, "bin": {"p": [0.0, -1.0]}}, "D": {"grip": 1}},
    {"v": 1, "seq": 0, "t": 2, "effector": {"p": [0.1, 0.2, 0.3], "q": [0.0, 1.0, 0.0, 0.0], "name": "hand"},
     "objects": {"cup": {"p": [1.0, 2.0, 3.0], "q": [0.7071, 0.7071, 0.0, 0.0]}}, "C": {"force": 2.5}},
]
_BAD_LEAVES = [None, True, "1", float("nan"), float("inf"), [], {}, [1.0, 2.0], [1, 0, 0, 0], 0, -1, 2.0, 1.5, 10**400]
_DELETE = object()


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


def test_every_mutated_state_is_a_valid_state_or_an_error_naming_a_field():
    accepted = rejected = 0
    for base in _BASE_DOCS:
        docs = [base] + [_mutated(base, path, v) for path, _ in _leaves(base) if path for v in (*_BAD_LEAVES, _DELETE)]
        for doc in docs:
            try:
                name, seq, state = schema.decode_state(json.dumps(doc).encode(), robot="r1")
            except schema.PayloadError as exc:
                assert str(exc).startswith("state") and ": " in str(exc), exc
                rejected += 1
                continue
            checked = State.from_arrays(state.t, state.P, state.Q, state.names, state.C, state.D)  # pft's own checks
            np.testing.assert_allclose(checked.Q, state.Q)
            assert isinstance(name, str) and seq >= 0 and not state.P.flags.writeable and not state.Q.flags.writeable
            accepted += 1
    assert accepted > 10 and rejected > 50


def test_map_keys_are_named_in_errors():
    doc = dict(_BASE_DOCS[1], objects={"cup": {"p": [1.0, 2.0, 3.0]}, "lid": {"p": [1.0, 2.0, 3.0], "q": [1, 0, 0]}})
    with pytest.raises(schema.PayloadError, match=r"state\.objects\.lid\.q: expected 4 numbers, got 3"):
        schema.decode(json.dumps(doc), schema.StateMessage)


def test_state_number_out_of_range_is_a_payload_error():
    with pytest.raises(schema.PayloadError, match=r"state.t: number out of range"):
        schema.decode_state(b'{"v":1,"t":1' + b"0" * 400 + b',"effector":{"p":[1,2]}}', robot="r1")


_VALID = {
    schema.CommandMessage: {"v": 1, "robot": "a", "execution": 0, "seq": 0, "t": 0, "p": [0, 0, 0], "q": [1, 0, 0, 0]},
    schema.ExecutionEvent: {"v": 1, "robot": "a", "execution": 0, "label": "x", "event": "done", "t": 0},
    schema.ChangeNotice: {"v": 1, "label": "a", "action": "put", "revision": 1},
    schema.Supervision: {"v": 1, "id": "a", "pid": 1, "services": [{"name": "n", "state": "running"}]},
    schema.LearnPlanReply: {"v": 1, "ok": True, "trials": [{"trial": 0, "keyframes": [], "confidence": 0.5,
                                                            "status": "pending"}]},
    schema.ExecuteRequest: {"v": 1, "from": "now", "obstacles": [{"p": [1, 2, 3], "size": [1]}]},
}


@pytest.mark.parametrize("type_, change, match", [
    (schema.CommandMessage, lambda d: d.update(mode="fly"),
     r"^command\.mode: expected one of \['hold', 'stop', 'track'\], got 'fly'$"),
    (schema.CommandMessage, lambda d: d.update(p=[0, 0]), r"^command\.p: expected a list of length >= 3$"),
    (schema.CommandMessage, lambda d: d.update(stiffness=[0] * 10), r"^command\.stiffness: expected a list of length <= 9"),
    (schema.CommandMessage, lambda d: d.update(rotational_stiffness=[0, -1, 0]), r"^command\.rotational_stiffness\[1\]: "),
    (schema.ExecutionEvent, lambda d: d.update(event="boom"), r"^execution\.event: expected one of \[.*'done'.*\], got"),
    (schema.ChangeNotice, lambda d: d.update(action="x"), r"^changed\.action: expected one of \['delete', 'put'\]"),
    (schema.Supervision, lambda d: d["services"][0].update(state="dead"), r"^supervisor\.services\[0\]\.state: expected"),
    (schema.LearnPlanReply, lambda d: d["trials"][0].update(status="meh"), r"^learned_plan\.trials\[0\]\.status: "),
    (schema.LearnPlanReply, lambda d: d["trials"][0].update(confidence=1.5),
     r"^learned_plan\.trials\[0\]\.confidence: expected a number <= 1"),
    (schema.ExecuteRequest, lambda d: d.update({"from": "later"}), r"^execute\.from: expected one of \['now', 'start'\]"),
    (schema.ExecuteRequest, lambda d: d["obstacles"][0].update(p=[1, 2]), r"^execute\.obstacles\[0\]\.p: expected a list"),
    (schema.ExecuteRequest, lambda d: d["obstacles"][0].update(size=[1, 2]),
     r"^execute\.obstacles\[0\]\.size: expected 1 \(sphere radius\) or 3 \(box half-extents\)"),
    (schema.ExecuteRequest, lambda d: d["obstacles"][0].update(size=[-1]),
     r"^execute\.obstacles\[0\]\.size: expected 1 .* positive numbers in m, got \[-1\.0\]$"),
])
def test_literals_and_lengths_are_msgspecs_checks_naming_the_field(type_, change, match):
    doc = json.loads(json.dumps(_VALID[type_]))
    schema.decode(json.dumps(doc), type_)
    change(doc)
    with pytest.raises(schema.PayloadError, match=match):
        schema.decode(json.dumps(doc), type_)


def test_only_state_and_episode_match_the_recognizers_one_subscription():
    # the recognizer takes both through one subscription (one queue keeps their order)
    import zenoh

    sub = zenoh.KeyExpr(keys.sibling(keys.state_key(keys.ANY), "$*e"))
    assert str(sub) == "pft/robots/*/$*e"
    topics = (keys.state_key, keys.episode_key, keys.likelihoods_key, keys.tubes_key, keys.status_key)
    matched = [key("r1") for key in topics if sub.intersects(zenoh.KeyExpr(key("r1")))]
    assert matched == [keys.state_key("r1"), keys.episode_key("r1")]


def test_wildcard_keys_come_from_the_builders():
    assert keys.state_key(keys.ANY) == "pft/robots/*/state" and keys.write_key(keys.ANY) == "pft/library/write/*"
    assert keys.alive_key("library", keys.ANY) == "pft/alive/library/*" and keys.stats_key("*", "*") == "pft/stats/*/*"
    assert keys.tasks_all() == "pft/library/tasks/**" and keys.alive_all() == "pft/alive/**"
    assert keys.sibling("pft/robots/wam1/state", "tubes") == "pft/robots/wam1/tubes"
    with pytest.raises(schema.PayloadError, match="robots"):
        keys.sibling("pft/robots/*/tubes", "$*e")
