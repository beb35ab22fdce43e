"""`pft bench reliability --json FILE`: the probes of issue 15 against real processes on loopback, one JSON.

Cluster probes (:mod:`benchmarks.reliability_cluster`): ``kill_recognizer``
(``pft up``'s default of two recognizers sharing the robots, and
``kill_recognizer_alone``: one, taken over by its spare), ``kill_router``,
``failover`` (automatic episodes; ``failover_explicit``: started by commands),
``acl`` and ``soak`` (``--soak-recognizers``, two by default as under ``pft
up``, sharing the robots). Input probes (``fuzz``, ``bomb``, ``poison``,
``robot_flood``, ``kill_library``, ``corruption``) come from
:mod:`benchmarks.reliability_inputs` when that module is present; without it
their keys say so. ``--probes`` picks some; ``--quick`` shortens the soak to
half a minute and the kill windows.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any, Callable

from benchmarks import reliability_cluster as cluster
from benchmarks.reliability_soak import soak
from benchmarks.report import Report, Table

INPUT_PROBES = ("fuzz", "bomb", "poison", "robot_flood", "kill_library", "corruption")
CLUSTER_PROBES = ("kill_recognizer", "kill_recognizer_alone", "kill_router", "failover", "failover_explicit", "acl",
                  "soak")
TARGETS = {  # (probe, figure) → target, as the issue states them
    ("fuzz", "accepted_invalid"): "0", ("fuzz", "tracebacks"): "0", ("fuzz", "services_alive"): "yes",
    ("fuzz", "valid_cost_ratio"): "≤ 1.2", ("fuzz", "valid_p99_ratio"): "≤ 1.2", ("bomb", "rejected"): "yes", ("poison", "likelihoods_null_after"): "0",
    ("robot_flood", "valid_cost_ratio"): "≤ 1.2", ("robot_flood", "valid_p99_ratio"): "≤ 1.2", ("kill_library", "missing"): "0",
    ("corruption", "served_partial"): "no", ("corruption", "reported"): "yes",
    ("kill_recognizer", "resume_s"): "≤ 2", ("kill_recognizer_alone", "resume_s"): "≤ 2",
    ("kill_recognizer_alone", "resume_task_s"): "≤ 2",
    ("kill_router", "resume_s"): "≤ 2", ("failover", "moved_within_s"): "≤ 2",
    ("failover", "unanswered_samples_after_move"): "0", ("failover_explicit", "moved_within_s"): "≤ 2",
    ("failover_explicit", "unanswered_samples_after_move"): "0", ("acl", "unlisted_cn_write_refused"): "yes",
    ("acl", "viewer_forge_refused"): "yes", ("acl", "driver_other_robot_refused"): "yes",
    ("acl", "legitimate_flows"): "yes", ("soak", "rss_growth_fraction"): "≤ 0.05", ("soak", "dropped"): "0",
}


def _cluster_probes(args: argparse.Namespace) -> dict[str, Callable[[], dict]]:
    window = dict(before_s=1.0, after_s=3.0) if args.quick else dict(before_s=2.0, after_s=6.0)
    minutes = args.soak_minutes if args.soak_minutes else (0.5 if args.quick else 10.0)
    return {
        "kill_recognizer": lambda: cluster.kill_recognizer(recognizers=2, **window),
        # a whole process start (imports, kernel warm-up) on a loaded machine: a longer window
        "kill_recognizer_alone": lambda: cluster.kill_recognizer(recognizers=1, **(window | {"after_s": 15.0})),
        "kill_router": lambda: cluster.kill_router(**window),
        "failover": lambda: cluster.failover(recognizers=3, robots=args.robots, **window),
        "failover_explicit": lambda: cluster.failover(recognizers=3, robots=args.robots, explicit=True, **window),
        "acl": cluster.acl,
        "soak": lambda: soak(robots=args.robots, rate=args.rate, minutes=minutes,
                             recognizers=args.soak_recognizers),
    }


def _input_probe(name: str) -> Callable[[], dict]:
    try:
        inputs = importlib.import_module("benchmarks.reliability_inputs")
    except ImportError:
        return lambda: {"not_run": "benchmarks.reliability_inputs is not installed in this tree"}
    return getattr(inputs, name)


def run(args: argparse.Namespace) -> Report:
    chosen = [p.strip() for p in args.probes.split(",")] if args.probes else [*INPUT_PROBES, *CLUSTER_PROBES]
    unknown = set(chosen) - set(INPUT_PROBES) - set(CLUSTER_PROBES)
    if unknown:
        raise ValueError(f"--probes: unknown {sorted(unknown)}; expected some of {[*INPUT_PROBES, *CLUSTER_PROBES]}")
    probes = _cluster_probes(args)
    data: dict[str, Any] = {}
    for name in chosen:
        print(f"reliability: {name} …", flush=True)
        data[name] = probes[name]() if name in probes else _input_probe(name)()
    table = Table("reliability probes (real processes on loopback)", ["probe", "figure", "value", "target"])
    for name, result in data.items():
        for figure, value in result.items():
            rows = value.items() if isinstance(value, dict) else [("", value)]
            for part, v in rows:   # a dict of figures (the soak's hops) one row each
                if not isinstance(v, (list, dict)):
                    label = f"{figure}.{part}" if part else figure
                    table.add(name, label, v, TARGETS.get((name, label), ""))
    return Report("reliability", data, [table])


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reliability", help="kill -9, failover, access rules, soak (and the input probes)")
    p.add_argument("--probes", default="", help=f"comma-separated subset of {', '.join((*INPUT_PROBES, *CLUSTER_PROBES))}")
    p.add_argument("--robots", type=int, default=10, help="robots of the failover and the soak (default 10)")
    p.add_argument("--rate", type=float, default=500.0, help="state rate of the soak per robot, Hz (default 500)")
    p.add_argument("--soak-recognizers", type=int, default=2, help="recognizers sharing the soak's robots "
                   "(default 2, as pft up)")
    p.add_argument("--soak-minutes", type=float, default=0.0, help="soak length (default 10, --quick 0.5)")
    p.set_defaults(bench=run)
