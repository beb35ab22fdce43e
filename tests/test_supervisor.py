"""The supervisor of `pft up`: the router is a supervised child, a failing child backs off and is visible with
its last error on pft/supervisor/{id} and in `pft status`; real processes on loopback, multicast off."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from services import client, keys, schema
from services.harness import free_port, wait_until
from services.session import ZenohOptions, open_session
from benchmarks.reliability_cluster import wait_spare
from services.supervisor import BACKOFF_S, Child, Supervisor, exit_reason

FAILING = "print('library: file is not a database', flush=True); raise SystemExit(3)"
SERVING = ("import os, time; from services.supervisor import await_turn; await_turn(); "
           "print('serving', os.getpid(), flush=True); time.sleep(120)")


@pytest.fixture
def supervised(tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"
    log = open(tmp_path / "broken.log", "ab")
    sup = Supervisor([Child("broken", [sys.executable, "-c", FAILING], log)], listen=(hub,), grace_s=2.0)
    sup.start()
    thread = threading.Thread(target=sup.run, daemon=True)
    thread.start()
    session = open_session(ZenohOptions(mode="client", connect=(hub,)))
    try:
        yield sup, session, hub
    finally:
        session.close()
        sup.shutdown()
        thread.join(5)
        log.close()


def supervision(session) -> schema.Supervision:
    replies = client.query(session, keys.supervisor_key(keys.ANY), timeout=2.0)
    assert len(replies) == 1
    return schema.decode(replies[0][1], schema.Supervision)


def test_a_failing_child_backs_off_and_shows_its_last_error(supervised):
    sup, session, _ = supervised
    broken = sup.children[0]
    wait_until(lambda: broken.restarts >= 2, 10, "two restarts")
    assert broken.backoff >= 2 * BACKOFF_S   # the first restart at once, then doubled at each exit
    status = {s.name: s for s in supervision(session).services}
    assert list(status) == ["router", "broken"] and status["router"].state == "running"
    assert status["broken"].restarts >= 2
    assert status["broken"].last_error == "exit code 3: library: file is not a database"


def test_status_lists_the_supervised_processes_with_their_last_error(supervised):
    sup, _, hub = supervised
    wait_until(lambda: sup.children[0].restarts >= 1, 10, "a restart")
    out = subprocess.run([sys.executable, "-m", "pft_cli.main", "status", "--connect", hub, "--timeout", "2"],
                         capture_output=True, text=True, timeout=60)
    assert "router" in out.stdout and "last error: exit code 3: library: file is not a database" in out.stdout
    assert out.returncode in (0, 1)   # 1 while the broken child waits out its backoff
    if "restarting" in out.stdout:
        assert out.returncode == 1


def test_a_killed_router_is_restarted_and_clients_reconnect(supervised):
    sup, session, _ = supervised
    sup.router.process.kill()
    wait_until(lambda: sup.router.restarts == 1 and sup.router.process is not None, 10, "the router's restart")
    assert sup.router.last_error == "killed by signal 9"
    deadline = time.monotonic() + 5
    while True:   # the supervisor's session and this one both find the new router
        try:
            status = {s.name: s for s in supervision(session).services}
            break
        except (AssertionError, client.ServiceError):
            assert time.monotonic() < deadline, "no supervision reply after the router restart"
            time.sleep(0.1)
    assert status["router"].state == "running" and status["router"].restarts == 1


def test_exit_reason_names_the_signal_or_the_code_and_log_line(tmp_path):
    log = open(tmp_path / "x.log", "ab")
    log.write(b"first\n\nlast words\n\n")
    log.flush()
    child = Child("x", [], log)
    assert exit_reason(child, -9) == "killed by signal 9: last words"
    assert exit_reason(Child("y", []), 2) == "exit code 2"
    log.close()


def test_the_router_must_come_up(tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"
    bad = Child("router", [sys.executable, "-c", "raise SystemExit('no such interface')"])
    sup = Supervisor([], listen=(hub,), router=bad)
    with pytest.raises(RuntimeError, match="router exited: exit code 1"):
        sup.start()
    sup.shutdown()


def test_a_standby_child_is_restarted_from_its_spare(tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"
    log = open(tmp_path / "svc.log", "ab")
    child = Child("svc", [sys.executable, "-c", SERVING], log, standby=True)
    sup = Supervisor([child], listen=(hub,), grace_s=2.0)
    sup.start()
    thread = threading.Thread(target=sup.run, daemon=True)
    thread.start()
    try:
        wait_spare(child, timeout=30)
        spare, first = child.spare.pid, child.process.pid
        child.process.kill()
        killed = time.monotonic()
        wait_until(lambda: child.pid == spare, 2, "the spare's hand-over")
        took = time.monotonic() - killed
        wait_until(lambda: f"serving {spare}" in (tmp_path / "svc.log").read_text(), 5, "the spare serving")
        assert took < 1.0 and child.restarts == 1 and child.last_error == f"killed by signal 9: serving {first}"
        wait_until(lambda: child.spare is not None, 10, "a new spare")
        assert child.spare.pid not in (spare, first)
    finally:
        sup.shutdown()
        thread.join(5)
        log.close()
    assert child.process.poll() is not None and child.spare.poll() is not None   # spares stop with the rest


def test_only_a_lone_recognizer_gets_a_spare(tmp_path):
    from services.supervisor import default_children
    alone = {c.name: c.standby for c in default_children("tcp/127.0.0.1:1", tmp_path, recognizers=1)}
    shared = {c.name: c.standby for c in default_children("tcp/127.0.0.1:1", tmp_path, recognizers=2)}
    assert alone == {"library": False, "learner": False, "recognizer": True, "executor": False}
    assert not any(shared.values()) and len(shared) == 5
