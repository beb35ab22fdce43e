"""The learner's ``pft/learn/plan`` queryable against a real local deployment (router + 3 services)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pft import TaskEntry
from pft.datasets.plans2d import generate_activity, generate_plan
from pft.library import UNKNOWN
from pft.plan import Proposal, Verdict, add_keyframes
from pft.recording import save_demo
from pft_cli import plan as plan_cli
from pft_cli.main import main
from services import client, keys, schema
from services.harness import Collector, LocalCluster
from services.learner import corrections_validator

KNOWN = ("reach_box", "box_to_bin")
N_ENVS = 5


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with LocalCluster(tmp_path_factory.mktemp("plan")) as c:
        for i, a in enumerate(KNOWN):
            demos = tuple(generate_activity(a, 6, rng=100 + i))
            client.learn_activity(c.session, schema.LearnRequest.of(a, demos, n_envs=10, seed=0), timeout=60)
        yield c


def trials(plan: str, n: int = 6, seed: int = 1):
    return generate_plan(plan, n, n_keyed=3, rng=seed)


def labels(cluster) -> set[str]:
    return {t.label for t in client.list_tasks(cluster.session)}


# -- payloads (no services) -------------------------------------------------------------
def test_request_and_reply_round_trip():
    ts = [t.traj for t in trials("box_x_bin", 5)]
    req = schema.LearnPlanRequest.of("p", tuple(ts), n_envs=7, seed=3, request="r1", threshold=0.25,
                                  keyframes={4: (30, 70, 110)}, accept=(3,))
    back = schema.decode(schema.encode(req), schema.LearnPlanRequest)
    assert (back.label, back.n_envs, back.seed, back.request, back.threshold) == ("p", 7, 3, "r1", 0.25)
    assert back.keyframes == {4: (30, 70, 110)} and back.accept == (3,)
    assert back.demos[0].D["key"].sum() == 3 and back.demos[4].D["key"].sum() == 0   # keyframes travel in D
    assert json.loads(schema.encode(req))["keyframes"] == {"4": [30, 70, 110]}
    rep = schema.LearnPlanReply(ok=True, label="p", stored=False, voted=("a", UNKNOWN), sequence=("a", "p.2"),
                                new_activities=("p.2",), votes=schema.Votes(("a", UNKNOWN), ((0.75, 0.25), (0.0, 1.0))),
                                trials=(schema.PlanTrialMessage(0, (40,), 1.0, "keyframed"),
                                        schema.PlanTrialMessage(1, (38,), 0.25, "pending", "motion_variables")), seed=5)
    doc = json.loads(schema.encode(rep))
    assert doc["pending"] == [1] and doc["votes"]["fractions"] == [[0.75, 0.25], [0.0, 1.0]]
    again = schema.decode(schema.encode(rep), schema.LearnPlanReply)
    assert again.pending == [1] and again.trials == rep.trials and again.seed == 5 and not again.stored


@pytest.mark.parametrize("change, match", [
    (lambda d: d.update(demos=[]), r"learn_plan\.demos: expected a non-empty list"),
    (lambda d: d.update(threshold=2), r"learn_plan\.threshold: expected a number <= 1"),
    (lambda d: d.update(keyframes={"0": [30, 70, 110]}), r"learn_plan\.keyframes\.0: trial 0 carries keyframes"),
    (lambda d: d.update(keyframes={"4": [30, 70]}), r"learn_plan\.keyframes\.4: expected 3 keyframes"),
    (lambda d: d.update(keyframes={"9": [30, 70, 110]}), r"learn_plan\.keyframes\.9: '9' is not a trial index"),
    (lambda d: d.update(keyframes={"4": [70, 30, 110]}), r"learn_plan\.keyframes\.4: keyframes must be strictly"),
    (lambda d: d.update(accept=[3, 3]), r"learn_plan\.accept: a trial is listed twice"),
    (lambda d: d.update(accept=[4], keyframes={"4": [30, 70, 110]}), r"learn_plan\.accept: trial 4 is in keyframes"),
    (lambda d: d.update(seed="x"), r"learn_plan\.seed: expected an integer"),
    (lambda d: d["demos"][0]["samples"][0]["D"].update(key=1), r"learn_plan\.demos\[0\]\.D\.key: .* must lie in"),
])
def test_bad_request_names_the_field(change, match):
    doc = json.loads(schema.encode(schema.LearnPlanRequest.of("p", tuple(t.traj for t in trials("box_x_bin", 5)))))
    change(doc)
    with pytest.raises(schema.PayloadError, match=match):
        schema.decode(json.dumps(doc), schema.LearnPlanRequest)


def test_corrections_become_a_deterministic_validate_callback():
    demos = tuple(t.traj for t in trials("box_x_bin", 6))
    assert corrections_validator(schema.LearnPlanRequest.of("p", demos)) is None
    validate = corrections_validator(schema.LearnPlanRequest.of("p", demos, keyframes={3: (30, 70, 110), 4: (1, 2, 3)},
                                                             accept=(5,)))
    props = [Proposal(3, np.array([30, 70, 110]), 0.2, "m"), Proposal(4, np.array([31, 70, 110]), 0.3, "m"),
             Proposal(5, np.array([20, 60, 100]), 0.1, "m")]
    assert validate(props) == Verdict([3, 5], {4: [1, 2, 3]})
    assert validate([Proposal(2, np.array([1, 2, 3]), 0.1, "m")]) is None   # nothing said about trial 2


# -- the service ------------------------------------------------------------------------
def test_plan_with_unknown_activities_is_learned_and_stored(cluster):
    ts = trials("box_bin_ball_x", 6, seed=2)
    progress = []
    req = schema.LearnPlanRequest.of("box_bin_ball_x", tuple(t.traj for t in ts), n_envs=N_ENVS, seed=0,
                                  request="plan1", threshold=0.0)
    reply = client.learn_plan(cluster.session, req, timeout=60, on_progress=progress.append)
    assert reply.voted == ("reach_box", "box_to_bin", UNKNOWN, UNKNOWN, UNKNOWN)
    new = ("box_bin_ball_x.3", "box_bin_ball_x.4", "box_bin_ball_x.5")
    assert reply.sequence == KNOWN + new and reply.new_activities == new
    assert reply.stored and reply.pending == [] and reply.revision > 0 and reply.seed == 0
    assert [t.status for t in reply.trials] == ["keyframed"] * 3 + ["accepted"] * 3
    assert reply.trials[0].keyframes == tuple(ts[0].truth.tolist())
    assert np.allclose(np.sum(reply.votes.fractions, axis=1), 1.0) and reply.votes.labels[-1] == UNKNOWN
    assert {"box_bin_ball_x", *new} <= labels(cluster)
    entry = TaskEntry.from_bytes(client.get_task(cluster.session, "box_bin_ball_x").entry)
    assert entry.subtasks == KNOWN + new and entry.n_demos == 6
    assert len(client.get_demos(cluster.session, "box_bin_ball_x").demos) == 6        # the whole trials
    segments = client.get_demos(cluster.session, new[0]).trajectories()              # one segment per trial
    assert len(segments) == 6 and "key" not in segments[0].D
    stages = [(p.stage, p.done, p.total) for p in progress]
    assert stages[:4] == [("fetch", 0, 1), ("fetch", 1, 1), ("learn", 0, 1), ("learn", 1, 1)]
    assert stages[-1] == ("store", 4, 4)                   # 3 new activities, then the plan
    cluster.wait_tasks(len(KNOWN) + len(new) + 1)          # the recognizer reloads a library with a plan
    collector = Collector(cluster.session, "planbot")      # ... and recognizes with the plan's tube
    pub = cluster.publisher("planbot")
    cluster.episode("planbot", "start")
    trial = generate_plan("box_bin_ball_x", 1, n_keyed=0, rng=9)[0].traj
    cluster.publish_states("planbot", trial, publisher=pub, period_s=0.001)
    msgs = collector.wait(trial.n_steps)
    pub.undeclare()
    collector.close()
    assert len(msgs) == trial.n_steps and msgs[-1].best == "box_bin_ball_x"   # the whole trial: the plan wins


def test_low_confidence_is_reported_back_and_corrections_complete_it(cluster):
    ts = trials("box_x_bin", 6, seed=1)
    before = labels(cluster)
    req = schema.LearnPlanRequest.of("box_x_bin", tuple(t.traj for t in ts), n_envs=N_ENVS, threshold=0.99)
    first = client.learn_plan(cluster.session, req, timeout=60)
    assert first.voted == ("reach_box", UNKNOWN, "box_to_bin", UNKNOWN)
    assert first.pending == [3, 4, 5] and not first.stored and first.revision == 0
    assert all(0 <= t.confidence < 0.99 and len(t.keyframes) == 3 for t in first.trials[3:])
    assert labels(cluster) == before                       # nothing stored, not even the new activities
    shown = {t.trial: t.keyframes for t in first.trials}
    fixed = schema.LearnPlanRequest.of(req.label, req.demos, n_envs=N_ENVS, threshold=0.99, seed=first.seed,
                                    keyframes={3: shown[3], 4: tuple(ts[4].truth.tolist())}, accept=(5,))
    second = client.learn_plan(cluster.session, fixed, timeout=60)
    assert second.stored and second.pending == []
    assert [t.status for t in second.trials[3:]] == ["validated", "corrected", "validated"]
    assert second.trials[3].keyframes == shown[3] and second.trials[4].keyframes == tuple(ts[4].truth.tolist())
    assert second.trials[4].confidence == 1.0
    assert {"box_x_bin", "box_x_bin.2", "box_x_bin.4"} <= labels(cluster)
    assert client.get_task(cluster.session, "box_x_bin").subtasks == ("reach_box", "box_x_bin.2", "box_to_bin",
                                                                      "box_x_bin.4")


def test_bad_plan_requests_get_an_error_naming_the_problem(cluster):
    ts = [t.traj for t in trials("box_x_bin", 5, seed=3)]
    doc = json.loads(schema.encode(schema.LearnPlanRequest.of("p", tuple(ts))))
    doc["demos"] = []
    with pytest.raises(client.ServiceError, match=r"learn_plan\.demos: expected a non-empty list"):
        client.query_one(cluster.session, keys.LEARN_PLAN, json.dumps(doc).encode(), timeout=10)
    assert cluster.stats("learner")["bad_learn_plan"] >= 1
    with pytest.raises(client.ServiceError, match=r"'reach_box' is an activity in the library"):
        client.learn_plan(cluster.session, schema.LearnPlanRequest.of("reach_box", tuple(ts), n_envs=2), timeout=30)
    short = list(ts)
    short[1] = add_keyframes(ts[1], trials("box_x_bin", 5, seed=3)[1].truth[:2])
    with pytest.raises(client.ServiceError, match=r"demos\[1\]: 3 segments \(2 keyframes\), but demos\[0\] has 4"):
        client.learn_plan(cluster.session, schema.LearnPlanRequest.of("p", tuple(short), n_envs=2), timeout=30)
    assert "p" not in labels(cluster)


def test_cli_against_the_services_asks_and_resends(cluster, tmp_path, monkeypatch, capsys):
    for i, t in enumerate(trials("box_x_bin", 5, seed=4)):
        save_demo(tmp_path / f"trial{i:02d}.npz", t.traj, label="box_x_bin")
    argv = ["learn", "plan", "--label", "cli_plan", "--demos", str(tmp_path), "--threshold", "0.99",
            "--n-envs", str(N_ENVS), "-e", cluster.hub]
    assert main(argv) == 3                                 # not interactive: reported, nothing stored
    out = capsys.readouterr().out
    assert "need validation: trials [3, 4]" in out and "nothing stored" in out
    # the vote table, then the sequence (the new activities may be known by now from box_x_bin)
    assert "-> voted" in out and "plan 'cli_plan': reach_box -> " in out and " -> box_to_bin -> " in out
    assert "cli_plan" not in labels(cluster)
    answers = iter(["y", "y"])                             # accept both proposals
    real = plan_cli.terminal_validator
    monkeypatch.setattr(plan_cli, "terminal_validator", lambda: real(ask=lambda prompt: next(answers)))
    assert main(argv + ["--interactive"]) == 0
    out = capsys.readouterr().out
    assert "stored 'cli_plan' and" in out and out.count("validated") == 2
    subtasks = client.get_task(cluster.session, "cli_plan").subtasks
    assert len(subtasks) == 4 and subtasks[0] == "reach_box" and subtasks[2] == "box_to_bin"
