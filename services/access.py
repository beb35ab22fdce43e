"""Access rules of a pft deployment with mTLS: default deny, each role allowed exactly what it needs.

The router checks every message that crosses it against rules keyed by the
common name (CN) of the sender's certificate (:mod:`services.certs`); a CN it
does not list gets nothing at all, reading included. Every listed role may
read (subscribe, query, watch liveliness) and receive everything under
``pft/``; what each may *send* is the table :data:`WRITES` — only the library
answers library queries, only the recognizer publishes likelihoods and tubes,
only the learner and the operator write the library, only the executor publishes offers and setpoints
(``command``) and the operator asks it to execute, and ``driver.{robot}``
publishes ``pft/robots/{robot}/state`` and ``.../status`` and nothing else.
Services, drivers and tools must be Zenoh *clients* of this router: a peer
that links to another peer directly bypasses it.

:func:`write_configs` writes ``router.json5`` and one ``{cn}.json5`` client
file per certificate into the certificate directory; ``pft up --tls DIR``
uses them, and any other process takes its own with ``--config``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from . import keys
from .certs import common_names, robot_of

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
READ_MESSAGES = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]
SERVE = ["declare_queryable", "reply"]
PUBLISH = ["put", "delete"]
EVERYTHING = "pft/**"
READABLE = ["pft/robots/**", "pft/library/tasks/**", keys.LIBRARY_CHANGED, "pft/learn/progress/**", "pft/alive/**",
            "pft/pool/**", "pft/stats/**", "pft/supervisor/**"]


def _service(name: str) -> list[tuple[list[str], list[str]]]:
    """What every service process sends: its liveliness token and its counters."""
    return [(["liveliness_token"], [keys.alive_key(name, keys.ANY)]), (SERVE, [keys.stats_key(name, keys.ANY)])]


# role → [(messages, key expressions)] it may send (ingress at the router)
WRITES: dict[str, list[tuple[list[str], list[str]]]] = {
    "library": [(PUBLISH, [keys.LIBRARY_CHANGED]), (SERVE, [keys.tasks_all(), f"{keys.WRITE}/**"]),
                *_service("library")],
    "learner": [(SERVE, [keys.LEARN_ACTIVITY, keys.LEARN_PLAN, keys.LEARN_CALIBRATE]),
                (PUBLISH, ["pft/learn/progress/**", keys.tasks_all()]),
                (["query"], [f"{keys.WRITE}/**"]), *_service("learner")],
    "recognizer": [(PUBLISH, [keys.likelihoods_key(keys.ANY), keys.tubes_key(keys.ANY), keys.plan_key(keys.ANY)]),
                   (SERVE, [keys.tubes_key(keys.ANY)]), (["liveliness_token"], ["pft/pool/**"]),
                   *_service("recognizer")],
    "executor": [(PUBLISH, [keys.offer_key(keys.ANY), keys.command_key(keys.ANY), keys.execution_key(keys.ANY)]),
                 (SERVE, [keys.execute_key(keys.ANY), keys.cancel_key(keys.ANY)]), *_service("executor")],
    "operator": [(PUBLISH, [keys.episode_key(keys.ANY)]),
                 (["query"], ["pft/learn/**", f"{keys.WRITE}/**", keys.execute_key(keys.ANY), keys.cancel_key(keys.ANY)])],
    "supervisor": [(SERVE, [keys.supervisor_key(keys.ANY)])],
    "viewer": [],
}


def _rule(id: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": id, "permission": "allow", "messages": messages, "flows": flows, "key_exprs": key_exprs}


def _writes(cn: str) -> list[tuple[list[str], list[str]]]:
    robot = robot_of(cn)
    if robot is not None:
        return [(PUBLISH, [keys.state_key(robot), keys.status_key(robot)])]
    if cn not in WRITES:
        raise ValueError(f"cn: {cn!r} is no pft role (expected one of {sorted(WRITES)} or driver.<robot>)")
    return WRITES[cn]


def access_control(cns: Sequence[str]) -> dict[str, Any]:
    """The router's ``access_control`` section for the certificates ``cns`` (``router`` bridges: everything)."""
    rules = [_rule("read", READ_MESSAGES, ["ingress"], READABLE), _rule("receive", ALL_MESSAGES, ["egress"], [EVERYTHING]),
             _rule("bridge", ALL_MESSAGES, ["ingress", "egress"], [EVERYTHING])]
    subjects, policies = [], []
    for cn in cns:
        sid = "cn-" + cn.replace(".", "-")
        subjects.append({"id": sid, "cert_common_names": [cn]})
        if cn == "router":   # another router bridging to this one carries every role's traffic
            policies.append({"rules": ["bridge"], "subjects": [sid]})
            continue
        own = []
        for i, (messages, exprs) in enumerate(_writes(cn)):
            own.append(f"{sid}-{i}")
            rules.append(_rule(own[-1], messages, ["ingress"], exprs))
        policies.append({"rules": ["read", "receive", *own], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _tls(directory: Path, cn: str, side: str) -> dict[str, Any]:
    return {"root_ca_certificate": str(directory / "ca.pem"), f"{side}_certificate": str(directory / f"{cn}.pem"),
            f"{side}_private_key": str(directory / f"{cn}.key"), "enable_mtls": True}


def router_config(directory: str | Path, listen: Sequence[str], connect: Sequence[str] = ()) -> dict[str, Any]:
    """A router on ``listen`` (``tls/...`` endpoints) with mTLS and the access rules of every certificate in
    ``directory``."""
    d = Path(directory).resolve()
    conf: dict[str, Any] = {"mode": "router", "listen": {"endpoints": list(listen)},
                            "scouting": {"multicast": {"enabled": False}},
                            "transport": {"link": {"tls": _tls(d, "router", "listen")}},
                            "access_control": access_control(common_names(d))}
    if connect:
        conf["connect"] = {"endpoints": list(connect)}
        conf["transport"]["link"]["tls"] |= {"connect_certificate": str(d / "router.pem"),
                                             "connect_private_key": str(d / "router.key")}
    return conf


def client_config(directory: str | Path, cn: str, connect: Sequence[str]) -> dict[str, Any]:
    """A client of the router at ``connect`` presenting ``cn``'s certificate (and checking the router's name)."""
    d = Path(directory).resolve()
    tls = _tls(d, cn, "connect") | {"verify_name_on_connect": True}
    return {"mode": "client", "connect": {"endpoints": list(connect)}, "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": tls}}}


def write_configs(directory: str | Path, endpoint: str, connect: Sequence[str] = ()) -> Path:
    """``router.json5`` (listening on ``endpoint``) and a ``{cn}.json5`` client file per certificate in
    ``directory``; returns the router's file."""
    d = Path(directory)
    for cn in common_names(d):
        if cn != "router":
            (d / f"{cn}.json5").write_text(json.dumps(client_config(d, cn, [endpoint]), indent=2) + "\n")
    path = d / "router.json5"
    path.write_text(json.dumps(router_config(d, [endpoint], connect), indent=2) + "\n")
    return path

