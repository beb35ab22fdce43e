"""Plan messages of the recognizer service: the lifecycle publishes one per answered sample when the library
holds plans (services/plan_recognition.py), and the payload round-trips through the schema."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import plan_recognition as bench
from pft import Recognizer, TaskLibrary
from pft.datasets.plans2d import PLANS, generate_plan
from pft.recognize import TAU
from services import keys, plan_recognition, schema
from services.episodes import EpisodeRule
from services.lifecycle import Lifecycle


class Effects:
    def __init__(self) -> None:
        self.answers, self.plans, self.jobs = [], [], []

    def answer(self, episode, seq, t, result, received) -> None:
        self.answers.append(seq)

    def plan(self, episode, seq, t, result) -> None:
        self.plans.append((episode, seq, t, result))

    def tubes(self, episode, recognizer, environment) -> None:
        pass

    def submit(self, job) -> None:
        self.jobs.append(job)

    def count(self, counter, n=1) -> None:
        pass

    def warn(self, reason, message, *args) -> None:
        raise AssertionError(message % args)


@pytest.fixture(scope="module")
def library() -> TaskLibrary:
    return bench.train(1, n_activity_demos=8, n_envs=8, n_train=10)


def _episode(library: TaskLibrary, traj) -> Effects:
    effects = Effects()
    life = Lifecycle("r1", EpisodeRule(auto=False), effects, library=library, revision=0,
                     build=lambda lib, env: plan_recognition.build(lib, env, TAU))
    life.on_command("start")
    for seq, s in enumerate(traj.states()):
        life.on_state(seq, s, 0.0)
        while effects.jobs:
            job = effects.jobs.pop(0)
            life.on_tubes_ready(job, life.build(job))
    return effects


def test_lifecycle_publishes_a_plan_message_per_sample(library):
    trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=4321)[0]
    effects = _episode(library, trial.traj)
    assert [p[1] for p in effects.plans] == effects.answers == list(range(trial.traj.n_steps))
    last = effects.plans[-1][3]
    assert last.best == "box_x_bin"
    msg = schema.PlanMessage.of("r1", 1, effects.plans[-1][1], effects.plans[-1][2], last)
    back = schema.decode(schema.encode(msg), schema.PlanMessage)
    assert back == msg and back.plans["box_x_bin"].activities == list(PLANS["box_x_bin"])
    assert math.isclose(back.unknown + sum(b.probability for b in back.plans.values()), 1.0, rel_tol=1e-9)
    assert back.plans["box_x_bin"].next is None and back.plans["box_x_bin"].current == "done_box"


def test_no_plans_no_plan_messages(library):
    activities = TaskLibrary(library.activities())
    trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=4321)[0]
    assert isinstance(plan_recognition.build(activities, next(trial.traj.states()), TAU), Recognizer)
    effects = _episode(activities, trial.traj)
    assert effects.plans == [] and len(effects.answers) == trial.traj.n_steps


def test_the_service_recognizer_takes_the_open_set_rule_it_is_given(library):
    from services.recognizer import RecognizerService
    activities = TaskLibrary(library.activities())
    state = next(generate_plan("box_x_bin", 1, n_keyed=0, rng=4321)[0].traj.states())
    unknown = {}
    for rule in ("pft", "thesis"):
        recognizer = plan_recognition.build(activities, state, TAU, rule)
        assert recognizer.rule == rule
        unknown[rule] = recognizer.update(state).loglik["unknown"]
    assert unknown["pft"] != unknown["thesis"]   # the rule given is the one that scores
    with pytest.raises(ValueError, match="rule: expected one of"):
        plan_recognition.build(activities, state, TAU, "bogus")
    with pytest.raises(ValueError, match="rule: expected one of"):   # before the service touches its node
        RecognizerService(None, unknown_rule="bogus")


def test_plans_without_durations_fall_back_to_activities(library):
    plan = library["box_x_bin"]
    old = TaskLibrary(library.activities())
    old.add(type(plan)(plan.label, plan.features, plan.tubes, plan.env_keys, plan.env_tube, plan.env_P,
                       plan.n_demos, plan.subtasks, {}))
    state = next(generate_plan("box_x_bin", 1, n_keyed=0, rng=1)[0].traj.states())
    assert isinstance(plan_recognition.build(old, state, TAU), Recognizer)


def test_plan_key_and_bad_payloads():
    assert keys.plan_key("wam1") == "pft/robots/wam1/plan"
    with pytest.raises(ValueError):
        keys.plan_key("a/b")
    with pytest.raises(schema.PayloadError, match="plan"):
        schema.decode(b'{"v": 1, "robot": "r", "episode": -1, "seq": 0, "t": 0, "best": "x", "unknown": 0,'
                      b' "plans": {}}', schema.PlanMessage)
    assert np.isfinite(schema.decode(b'{"v": 1, "robot": "r", "episode": 0, "seq": 0, "t": 0, "best": "unknown",'
                                     b' "unknown": 1.0, "plans": {}}', schema.PlanMessage).unknown)


def test_watch_renders_the_current_plan_and_activities(library):
    from pft_cli.services import render_plan

    trial = generate_plan("box_bin_ball_x", 1, n_keyed=0, rng=99)[0]
    effects = _episode(library, trial.traj)
    episode, seq, t, result = effects.plans[len(effects.plans) // 3]
    text = render_plan(schema.PlanMessage.of("r1", episode, seq, t, result))
    b = result.plans[result.best]
    assert f"plan: {result.best}" in text and f"activity: {b.current}" in text and f"next: {b.next}" in text
    gone = schema.PlanMessage("r1", 1, 0, 0.0, "unknown", 1.0, {})
    assert render_plan(gone) == "  plan: unknown (100%)"


def test_recognizer_service_publishes_plan_messages_over_zenoh(library, tmp_path):
    import threading
    import time

    from services import client
    from services.harness import Collector, LocalCluster

    trial = generate_plan("box_bin_ball_x", 1, n_keyed=0, rng=2468)[0]
    traj = trial.traj.slice(0, 60)
    plans: list = []
    got = threading.Condition()

    def on_plan(sample) -> None:
        with got:
            plans.append(schema.decode(sample.payload.to_bytes(), schema.PlanMessage))
            got.notify_all()

    with LocalCluster(tmp_path, services=("library", "recognizer")) as c:
        for entry in library:
            client.store_task(c.session, schema.TaskMessage(entry.label, entry.to_bytes(), entry.n_demos,
                                                            entry.subtasks))
        c.wait_tasks(len(library))
        sub = c.session.declare_subscriber(keys.plan_key("planner"), on_plan)
        collector = Collector(c.session, "planner")
        pub = c.publisher("planner")
        c.episode("planner", "start")
        time.sleep(0.1)
        c.publish_states("planner", traj, publisher=pub, period_s=0.002)
        assert len(collector.wait(traj.n_steps, timeout=20)) == traj.n_steps
        with got:
            got.wait_for(lambda: len(plans) >= traj.n_steps, 20)
        sub.undeclare()
        collector.close()
        pub.undeclare()
    assert [m.seq for m in plans] == list(range(traj.n_steps))
    assert all(set(m.plans) == set(PLANS) for m in plans)
    assert plans[-1].plans["box_bin_ball_x"].activities == list(PLANS["box_bin_ball_x"])


def test_viewer_shows_the_current_plan_and_next_activity(library):
    from viewer.live import LiveViewer
    from viewer.loadtest import demo_tubes

    class Recorder:
        def __init__(self):
            self.sent = []

        def send(self, command):
            self.sent.append(command.lower())

    trial = generate_plan("box_x_bin", 1, n_keyed=0, rng=4321)[0]
    effects = _episode(library, trial.traj)
    episode, seq, t, result = effects.plans[len(effects.plans) // 2]
    tubes, env = demo_tubes(10)
    rec = Recorder()
    viewer = LiveViewer("r1", rec, budget_s=10.0)
    viewer.slots["tubes"].put(schema.encode(schema.TubesMessage.of("r1", 0, tubes, env)))
    viewer.frame()
    viewer.slots["plan"].put(schema.encode(schema.PlanMessage.of("r1", episode, seq, t, result)))
    n = len(rec.sent)
    viewer.frame()
    texts = [d["object"]["textures"][0]["text"] for d in rec.sent[n:]
             if d["type"] == "set_object" and d["path"].startswith("/meshcat/pft/bars/_plan/")]
    b = result.plans[result.best]
    assert texts == [f"plan: {result.best} {b.probability * 100:.0f}%", f"now: {b.current}", f"next: {b.next}"]
    m = len(rec.sent)
    viewer.slots["plan"].put(schema.encode(schema.PlanMessage.of("r1", episode, seq, t, result)))
    viewer.frame()
    assert not any("/_plan/" in d["path"] for d in rec.sent[m:])   # unchanged text is not redrawn
