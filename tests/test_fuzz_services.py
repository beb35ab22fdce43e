"""Property tests of every queryable and subscription of the running services (real processes on 127.0.0.1):
whatever arrives, every query is answered (an invalid one with a named error), nothing is stored from an
invalid write, nothing raises a traceback, and every service stays up."""

from __future__ import annotations

import json
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.reliability_inputs import _tracebacks, malformed
from pft.datasets import world2d
from services import client, keys, schema
from services.harness import LocalCluster

SERVICE_FUZZ = settings(max_examples=40, deadline=None,
                        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), st.floats(), st.text(max_size=10))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                           st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                           max_leaves=20)
payloads = st.one_of(st.binary(max_size=120), json_values.map(lambda d: json.dumps(d).encode()),
                     st.integers(33, 20_000).map(lambda n: b"[" * n + b"]" * n),
                     st.dictionaries(st.sampled_from(["v", "label", "entry_npz_b64", "demos", "n_envs", "robot",
                                                      "command", "t", "effector", "seq"]), json_values, max_size=6)
                     .map(lambda d: json.dumps(d).encode()))

QUERIES = {"library_write": keys.write_key("fz"), "library_delete": keys.write_key("fz") + "?delete=true",
           "library_read": keys.task_key("fz"), "learn": keys.LEARN_ACTIVITY, "learn_plan": keys.LEARN_PLAN}
PUTS = {"state": keys.state_key("fz"), "episode": keys.episode_key("fz"), "changed": keys.LIBRARY_CHANGED,
        "task_put": keys.task_key("fz")}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with LocalCluster(tmp_path_factory.mktemp("fuzz")) as c:
        demos = world2d.generate("to_bin", 5, rng=1)
        client.learn_activity(c.session, schema.LearnRequest.of("to_bin", tuple(demos), n_envs=5, seed=0), timeout=60)
        c.wait_tasks(1)
        yield c


def _answers(cluster, selector: str, payload: bytes) -> list:
    replies = list(cluster.session.get(selector, payload=payload, timeout=10.0))
    assert replies, f"{selector}: no answer"
    return replies


@pytest.mark.parametrize("endpoint", sorted(QUERIES))
@SERVICE_FUZZ
@given(payload=payloads)
def test_every_query_is_answered_and_nothing_invalid_is_stored(cluster, endpoint, payload):
    replies = _answers(cluster, QUERIES[endpoint], payload)
    for r in replies:
        if r.ok is None:   # an error reply: named, in pft's error payload
            assert schema.decode(r.err.payload.to_bytes(), schema.ErrorReply).error
    if endpoint == "library_write":
        assert all(r.ok is None for r in replies)
    assert "fz" not in {t.label for t in client.list_tasks(cluster.session)}


@pytest.mark.parametrize("endpoint", sorted(PUTS))
@SERVICE_FUZZ
@given(payload=payloads)
def test_every_subscription_survives_any_payload(cluster, endpoint, payload):
    cluster.session.put(PUTS[endpoint], payload)


def test_malformed_payloads_are_each_counted_and_the_services_stay_up(cluster):
    def rejections() -> int:
        return sum(v for s in ("library", "learner", "recognizer") for k, v in cluster.stats(s).items()
                   if k.startswith("bad_") or k.endswith(("_too_large", "_too_deep")))
    time.sleep(0.5)
    before, states = rejections(), cluster.stats("recognizer").get("states", 0)
    sent = 0
    for endpoint, payload in malformed(400, seed=3):
        if endpoint in PUTS:
            cluster.session.put(PUTS[endpoint], payload)
        else:
            selector = {"library_write": QUERIES["library_write"], "library_read": QUERIES["library_read"],
                        "learn": QUERIES["learn"], "learn_plan": QUERIES["learn_plan"]}[endpoint]
            assert all(r.ok is None for r in _answers(cluster, selector, payload))
        sent += 1
    deadline = time.monotonic() + 20.0
    while rejections() - before < sent and time.monotonic() < deadline:
        time.sleep(0.1)
    assert rejections() - before == sent
    assert cluster.stats("recognizer").get("states", 0) == states
    stats = cluster.stats("recognizer")
    assert stats.get("state_too_deep", 0) > 0 and stats.get("state_too_large", 0) > 0
    assert all(cluster.stats(s) for s in ("library", "learner", "recognizer"))
    assert all(c.restarts == 0 for c in cluster.children)
    assert _tracebacks(cluster) == 0


def test_robots_beyond_the_limit_are_refused_and_silent_ones_forgotten(tmp_path):
    with LocalCluster(tmp_path, ("recognizer",),
                      recognizer_args=("--no-auto", "--max-robots", "3", "--robot-idle-s", "1.0")) as c:
        state = b'{"v":1,"t":0.0,"effector":{"p":[0.0,0.0]}}'
        for i in range(5):
            c.session.put(keys.state_key(f"ghost{i}"), state)
        assert c.wait_counter("recognizer", "robot_limit", 2) == 2
        assert c.stats("recognizer")["robots"] == 3
        time.sleep(2.5)                                  # silent for longer than --robot-idle-s
        c.session.put(keys.state_key("fresh"), state)    # the sweep forgets the ghosts; fresh is admitted
        assert c.wait_counter("recognizer", "robots_expired", 3) == 3
        assert c.stats("recognizer")["robots"] == 1 and c.stats("recognizer")["robot_limit"] == 2
