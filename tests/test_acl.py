"""Default-deny access under mTLS: `pft certs` + `pft up --tls` (real processes on loopback), each probe of
benchmarks.reliability_cluster.acl refused and the legitimate flows working; the docs' rules are the module's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from benchmarks.reliability_cluster import SecureDeployment, acl_probes
from services import access, certs

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    with SecureDeployment(tmp_path_factory.mktemp("acl")) as dep:
        yield dep


@pytest.fixture(scope="module")
def probes(deployment):
    return acl_probes(deployment)


def test_every_probe_is_refused(probes):
    assert probes["unlisted_cn_write_refused"]
    assert probes["viewer_forge_refused"]
    assert probes["driver_other_robot_refused"]


def test_the_legitimate_flows_still_work(probes):
    assert probes["legitimate_flows"]
    assert probes["wam1_likelihoods"] > 0 and probes["library_labels"] == ["left"]


def test_status_shows_every_supervised_process_through_mtls(deployment, probes):
    out = subprocess.run([sys.executable, "-m", "pft_cli.main", "status", "--mode", "client", "--config",
                          str(deployment.certs / "operator.json5")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    for name in ("router", "library", "learner", "recognizer"):
        assert any(line.split()[:2] == [name, "running"] for line in out.stdout.splitlines()), out.stdout
    assert "pid" in out.stdout.split("supervised")[0]   # the services' counters answered through the rules


def test_a_client_without_a_certificate_is_refused(deployment):
    conf = zenoh.Config.from_file(str(deployment.certs / "viewer.json5"))
    conf.insert_json5("transport/link/tls/enable_mtls", "false")
    conf.insert_json5("transport/link/tls/connect_certificate", '""')
    conf.insert_json5("transport/link/tls/connect_private_key", '""')
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)


def test_the_docs_router_config_holds_the_module_rules():
    path = ROOT / "docs" / "zenoh" / "router-mtls.json5"
    zenoh.Config.from_file(str(path))   # zenoh accepts it
    body = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("//"))
    assert json.loads(body)["access_control"] == access.access_control([*certs.ROLES, "driver.wam1", "driver.wam2"])


def test_rules_deny_by_default_and_bind_drivers_to_their_robot():
    rules = access.access_control(["library", "driver.wam1"])
    assert rules["default_permission"] == "deny"
    by_id = {r["id"]: r for r in rules["rules"]}
    driver = [by_id[r] for p in rules["policies"] if p["subjects"] == ["cn-driver-wam1"] for r in p["rules"]]
    sends = [r for r in driver if r["flows"] == ["ingress"] and "put" in r["messages"]]
    assert [r["key_exprs"] for r in sends] == [["pft/robots/wam1/state", "pft/robots/wam1/status"]]
    with pytest.raises(ValueError, match="mallory"):
        access.access_control(["mallory"])


def test_certs_are_signed_by_the_ca_and_name_their_role(tmp_path):
    made = certs.create(tmp_path, ["wam1"], roles=("viewer",))
    assert made == ["viewer", "driver.wam1"] and certs.common_names(tmp_path) == ["driver.wam1", "viewer"]
    out = subprocess.run(["openssl", "verify", "-CAfile", str(tmp_path / "ca.pem"), str(tmp_path / "driver.wam1.pem")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    subject = subprocess.run(["openssl", "x509", "-noout", "-subject", "-in", str(tmp_path / "driver.wam1.pem")],
                             capture_output=True, text=True).stdout
    assert "CN = driver.wam1" in subject or "CN=driver.wam1" in subject
    assert (tmp_path / "viewer.key").stat().st_mode & 0o077 == 0
    with pytest.raises(Exception, match="robot"):
        certs.driver_cn("wam/1")
