"""The client commands (`pft learn activity`, `pft status`, `pft tasks`, `pft watch`, `pft record`)
as subprocesses against a real local deployment."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pft.datasets import world2d
from pft.recording import load_demos, save_demo
from services.harness import LocalCluster

ROOT = Path(__file__).resolve().parent.parent


def pft(*args: str, timeout: float = 60.0, background: bool = False):
    cmd = [sys.executable, "-m", "pft_cli.main", *args]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if background:
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with LocalCluster(tmp_path_factory.mktemp("cli")) as c:
        yield c


def test_learn_status_tasks(cluster, tmp_path):
    for i, traj in enumerate(world2d.generate("to_x", 5, rng=4)):
        save_demo(tmp_path / f"to_x-{i}.jsonl", traj, label="to_x")
    out = pft("learn", "activity", "--label", "to_x", "--demos", str(tmp_path), "--n-envs", "10", "-e", cluster.hub)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "learned 'to_x' from 5 demonstrations" in out.stdout and "relevant motion variables:" in out.stdout
    status = pft("status", "-e", cluster.hub)
    assert status.returncode == 0
    alive, _, supervised = status.stdout.partition("supervised by")
    assert {line.split()[0] for line in alive.splitlines()} == {"library", "learner", "recognizer"}
    assert [line.split()[:2] for line in supervised.splitlines()[1:]] == [
        ["router", "running"], ["library", "running"], ["learner", "running"], ["recognizer", "running"]]
    tasks = pft("tasks", "-e", cluster.hub)
    assert tasks.stdout.split()[:2] == ["to_x", "5"]


def test_watch_and_record(cluster, tmp_path):
    cluster.wait_tasks(1)
    # past the motion's first fifth, where the calibrated "unknown" may still lead a one-task library
    watch = pft("watch", "r9", "--count", "20", "-e", cluster.hub, background=True)
    record = pft("record", "r9", "--label", "to_x", "--out", str(tmp_path), "--no-auto", "--trials", "1",
                 "-e", cluster.hub, background=True)
    try:
        assert watch.stdout.readline().startswith("watching")     # printed once subscribed
        assert record.stdout.readline().startswith("recording")
        time.sleep(0.5)  # subscriptions propagated through the router
        traj = world2d.generate("to_x", 1, rng=6)[0]
        cluster.episode("r9", "start")
        time.sleep(0.1)
        cluster.publish_states("r9", traj, period_s=0.002)
        cluster.episode("r9", "stop")
        watch_out, _ = watch.communicate(timeout=20)
        record_out, _ = record.communicate(timeout=20)
    finally:
        for p in (watch, record):
            if p.poll() is None:
                p.kill()
    assert "best: to_x" in watch_out and "█" in watch_out
    assert "saved" in record_out
    (demo, meta), = load_demos(tmp_path)
    assert meta["label"] == "to_x" and meta["robot"] == "r9" and demo.n_steps == traj.n_steps


def test_flag_defaults_are_those_of_the_typed_mains():
    from drivers.athlete import bridge
    from drivers.wam import adapter, simulator
    from pft_cli.main import build_parser
    from services import client, schema
    from services.args import defaults

    parse = build_parser().parse_args
    wam = parse(["drive", "wam"])
    assert (wam.rate, wam.robot, wam.dof) == tuple(defaults(adapter.main)[k] for k in ("rate", "robot", "dof"))
    sim = parse(["drive", "wam-sim"])
    assert sim.cts == defaults(simulator.WamSimulator.__init__)["cts"]
    assert parse(["drive", "athlete-bridge"]).heartbeat_timeout == defaults(bridge.main)["heartbeat_timeout"]
    learn = parse(["learn", "activity", "--label", "a", "--demos", "d"])
    assert (learn.n_envs, learn.timeout) == (defaults(schema.LearnRequest)["n_envs"],
                                             defaults(client.learn_activity)["timeout"])


def test_up_and_router_take_the_shared_zenoh_flags():
    from pft_cli.main import build_parser

    parse = build_parser().parse_args
    up = parse(["up", "-l", "tcp/0.0.0.0:7447", "--connect", "tcp/127.0.0.2:7447"])
    assert (up.listen, up.connect) == (["tcp/0.0.0.0:7447"], ["tcp/127.0.0.2:7447"])
    router = parse(["router", "--config", "r.json5"])
    assert (router.listen, router.connect, router.zenoh_config) == ([], [], "r.json5")
    assert parse(["router"]).listen == []          # the shared default list is not mutated by a parse
    with pytest.raises(SystemExit):
        parse(["up", "--mode", "client"])          # a router's flags only: no --mode


def test_the_unknown_rule_flag_reaches_the_recognizers_and_a_bad_one_is_refused_at_once(tmp_path):
    from pft_cli.main import build_parser
    from pft_cli.services import _up_supervisor

    parse = build_parser().parse_args
    assert parse(["recognizer", "--unknown-rule", "pft"]).unknown_rule == "pft"
    assert parse(["up"]).unknown_rule is None        # the recognizer's own default
    supervisor, _ = _up_supervisor(parse(["up", "--unknown-rule", "pft"]), tmp_path, None)
    argvs = [c.argv for c in supervisor.children if c.name.startswith("recognizer")]
    assert argvs and all(a[a.index("--unknown-rule") + 1] == "pft" for a in argvs)
    for command in ("up", "recognizer"):   # refused by the parser, before any session or child
        with pytest.raises(SystemExit):
            parse([command, "--unknown-rule", "bogus"])
    from pft.open_set import RULES
    from services.args import UNKNOWN_RULES
    assert sorted(UNKNOWN_RULES) == sorted(RULES)
