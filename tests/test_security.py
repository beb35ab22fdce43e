"""TLS/mTLS and access control from docs/zenoh/*.json5 with freshly generated certificates.

A router (subprocess, ``pft router --config``) with the access rules of
``docs/zenoh/router-mtls.json5`` and a library service (subprocess) with its
own certificate; the test acts as learner, driver and recognizer with theirs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from pft import TaskLibrary
from pft.datasets import world2d
from services import client, keys
from services.harness import free_port, stop_processes
from services.library import task_message

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "zenoh"
ROLES = ("router", "library", "learner", "driver.wam1", "recognizer", "operator")


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=pft-test-ca", cwd=d)
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n"
                               "extendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n")
    for cn in ROLES:
        openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
                f"{cn}.key", "-out", f"{cn}.csr", "-subj", f"/CN={cn}", cwd=d)
        openssl("x509", "-req", "-in", f"{cn}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                "-out", f"{cn}.pem", "-days", "1", "-extfile", "ext.cnf", cwd=d)
    return d


def config(example: str, certs: Path, role: str, endpoint: str, *, mtls: bool = True) -> zenoh.Config:
    """The docs example with this test's certificates and endpoint."""
    conf = zenoh.Config.from_file(str(DOCS / example))
    side = "listen" if role == "router" else "connect"
    conf.insert_json5(f"{side}/endpoints", json.dumps([endpoint]))
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
    if mtls:
        conf.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(str(certs / f"{role}.pem")))
        conf.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(str(certs / f"{role}.key")))
    else:
        conf.insert_json5("transport/link/tls/enable_mtls", "false")
    return conf


def write_config(conf: zenoh.Config, path: Path) -> Path:
    path.write_text(str(conf))
    return path


@pytest.fixture(scope="module")
def secure(certs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secure")
    endpoint = f"tls/localhost:{free_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    router_conf = write_config(config("router-mtls.json5", certs, "router", endpoint), tmp / "router.json5")
    lib_conf = write_config(config("client-mtls.json5", certs, "library", endpoint), tmp / "library.json5")
    procs = [subprocess.Popen([sys.executable, "-m", "pft_cli.main", "router", "--config", str(router_conf)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)]
    sessions = {}
    try:
        deadline = time.monotonic() + 15
        while True:
            try:
                sessions["learner"] = zenoh.open(config("client-mtls.json5", certs, "learner", endpoint))
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        procs.append(subprocess.Popen([sys.executable, "-m", "services.library", "--mode", "client", "--config",
                                       str(lib_conf), "--db", str(tmp / "lib.sqlite")], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
        for role in ("driver.wam1", "recognizer", "operator"):
            sessions[role] = zenoh.open(config("client-mtls.json5", certs, role, endpoint))
        client.wait_for(sessions["learner"], "library", timeout=15)
        yield endpoint, sessions
    finally:
        for s in sessions.values():
            s.close()
        stop_processes(list(reversed(procs)))


@pytest.fixture(scope="module")
def entry():
    return TaskLibrary().learn_activity("left", world2d.generate("left", 4, rng=0), n_envs=3, rng=0)


def test_only_the_learner_writes_the_library(secure, entry):
    _, s = secure
    assert client.store_task(s["learner"], task_message(entry)).ok
    for role in ("driver.wam1", "recognizer"):
        with pytest.raises(client.ServiceError, match="no reply"):
            client.store_task(s[role], task_message(entry), timeout=1.0)
    s["driver.wam1"].put(keys.task_key("left"), b'{"v": 1, "label": "left"}')
    time.sleep(0.3)
    assert [t.label for t in client.list_tasks(s["recognizer"])] == ["left"]  # reading is allowed
    assert client.stats(s["learner"], "library")[0]["counters"].get("bad_task", 0) == 0  # the put never arrived


def test_drivers_may_only_put_state(secure):
    _, s = secure
    got = []
    sub = s["recognizer"].declare_subscriber(keys.robots_all(), lambda x: got.append(str(x.key_expr)))
    time.sleep(0.3)
    s["driver.wam1"].put(keys.state_key("wam1"), b'{"v": 1, "t": 0, "effector": {"p": [0, 0]}}')
    s["driver.wam1"].put(keys.state_key("wam2"), b'{"v": 1, "t": 0, "effector": {"p": [0, 0]}}')
    s["driver.wam1"].put(keys.likelihoods_key("wam1"), b"{}")
    s["driver.wam1"].put(keys.episode_key("wam1"), b'{"v": 1, "command": "start"}')
    s["operator"].put(keys.episode_key("wam1"), b'{"v": 1, "command": "start"}')
    time.sleep(0.5)
    sub.undeclare()
    assert sorted(got) == [keys.episode_key("wam1"), keys.state_key("wam1")]


def test_client_without_certificate_is_refused(secure, certs):
    endpoint, _ = secure
    with pytest.raises(zenoh.ZError):
        zenoh.open(config("client-mtls.json5", certs, "driver.wam1", endpoint, mtls=False))
