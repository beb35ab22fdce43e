"""``pft/learn/calibrate``: the learner calibrates the library's decision rule from its stored demonstrations,
and the recognizer decides by it (real services over Zenoh on 127.0.0.1)."""

from __future__ import annotations

import time

import pytest

from pft import Recognizer, TaskLibrary
from pft.datasets import world2d
from pft.decision import DEFAULT_RULE, calibrate, fold_runs, rule_of
from services import client, keys, schema
from services.harness import LocalCluster
from test_services_e2e import run_episode   # start, stream at 500 Hz, collect every answer

TASKS = ("to_bin", "left")
N_ENVS = 5


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with LocalCluster(tmp_path_factory.mktemp("calibrate"), services=("library", "learner", "recognizer")) as c:
        for i, label in enumerate(TASKS):
            demos = tuple(world2d.generate(label, 4, environment="static", rng=40 + i))
            client.learn_activity(c.session, schema.LearnRequest.of(label, demos, n_envs=N_ENVS, seed=0), timeout=60)
        c.wait_counter("recognizer", "reloads", 2)
        yield c


def _library(cluster) -> TaskLibrary:
    return TaskLibrary(client.get_entries(cluster.session))


def test_request_defaults_and_a_bad_request_named_by_field():
    request = schema.decode(b'{"v": 1}', schema.CalibrateRequest)
    assert (request.folds, request.n_envs, request.seed, request.request) == (5, 100, None, None)
    with pytest.raises(schema.PayloadError, match=r"calibrate\.folds"):
        schema.decode(b'{"v": 1, "folds": 1}', schema.CalibrateRequest)


def test_calibration_stores_the_rule_in_every_entry_and_the_recognizer_decides_by_it(cluster):
    assert rule_of(_library(cluster)) == DEFAULT_RULE          # learned one activity per request: no rule yet
    reloads = cluster.stats("recognizer").get("reloads", 0)
    progress: list[schema.ProgressMessage] = []
    request = schema.CalibrateRequest(folds=2, n_envs=N_ENVS, seed=0, request="cal1")
    reply = client.calibrate(cluster.session, request, timeout=120, on_progress=progress.append)
    assert reply.ok and sorted(reply.labels) == sorted(TASKS) and reply.runs == 8

    lib = _library(cluster)
    rule = rule_of(lib)
    assert all(e.decision == rule for e in lib)
    assert (rule.margin, rule.hold, rule.progress) == (reply.margin, reply.hold, reply.progress)
    assert all(len(client.get_demos(cluster.session, label).demos) == 4 for label in TASKS)   # demos kept
    assert [p.stage for p in progress if p.done == p.total] == ["fetch", "learn", "store"]

    # the same calibration offline, from the stored demonstrations
    demos = {label: client.get_demos(cluster.session, label).trajectories() for label in TASKS}

    def fit(subset):
        sub = TaskLibrary()
        for label, trajs in subset.items():
            sub.learn_activity(label, trajs, n_envs=N_ENVS, rng=0)
        return lambda state: Recognizer(sub, state)
    assert calibrate(fold_runs(demos, fit, 2)) == rule

    cluster.wait_counter("recognizer", "reloads", reloads + 1)
    time.sleep(0.3)   # the last change notice's reload
    traj = world2d.generate("left", 1, environment="static", rng=80)[0]
    msgs = run_episode(cluster, "cal_robot", traj)
    offline = [r.decision for r in Recognizer(lib, traj.initial_state(), decision=rule).run(traj)]
    assert [(m.decided, m.decided_t) for m in msgs] == [(d.label, d.t) for d in offline]
    uncalibrated = list(Recognizer(lib, traj.initial_state(), decision=DEFAULT_RULE).run(traj))[-1].decision
    assert msgs[-1].decided == uncalibrated.label == "left" and msgs[-1].decided_t < uncalibrated.t


def test_a_library_without_two_demonstrations_of_an_activity_is_an_error_naming_it(tmp_path):
    with LocalCluster(tmp_path, services=("library", "learner")) as c:
        with pytest.raises(client.ServiceError, match="no library|at least two stored demonstrations"):
            client.calibrate(c.session, schema.CalibrateRequest(n_envs=N_ENVS), timeout=30)
        one = tuple(world2d.generate("left", 1, rng=3))
        client.learn_activity(c.session, schema.LearnRequest.of("left", one, n_envs=N_ENVS, seed=0), timeout=60)
        with pytest.raises(client.ServiceError, match="at least two stored demonstrations"):
            client.calibrate(c.session, schema.CalibrateRequest(n_envs=N_ENVS), timeout=30)
        assert c.stats("learner").get("failed", 0) >= 1
        with pytest.raises(client.ServiceError, match=r"calibrate\.n_envs"):
            client.query_one(c.session, keys.LEARN_CALIBRATE, b'{"v": 1, "n_envs": 0}', timeout=10)


def test_cli_learns_an_activity_then_calibrates_the_library(cluster, tmp_path, capsys):
    from pft.recording import save_demo
    from pft_cli.main import main
    for i, traj in enumerate(world2d.generate("to_x", 4, environment="static", rng=60)):
        save_demo(tmp_path / f"to_x-{i}.jsonl", traj, label="to_x")
    argv = ["learn", "activity", "--label", "to_x", "--demos", str(tmp_path), "--n-envs", str(N_ENVS),
            "--seed", "0", "--calibrate", "-e", cluster.hub]
    assert main(argv) == 0
    out = capsys.readouterr().out
    rule = rule_of(_library(cluster))
    assert "calibrated 3 entries from 12 held-out demonstrations" in out
    assert f"decision rule: margin {rule.margin:.4g} held 0.2 s and 0.15 of the tube" in out
    assert all(e.decision == rule for e in _library(cluster))
    assert main(["learn", "calibrate", "--folds", "1", "-e", cluster.hub]) == 1    # the learner names the field
    assert "calibrate.folds: expected an integer >= 2" in capsys.readouterr().err
