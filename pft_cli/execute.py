"""`pft execute ROBOT [LABEL]` and `pft cancel ROBOT`: ask the executor service to finish a task, or stop it."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    from services.args import defaults
    from services.client import execute
    from services.session import add_zenoh_args

    p = subparsers.add_parser("execute", help="ask the executor to finish a task on a robot (or accept its offer)")
    p.add_argument("robot")
    p.add_argument("label", nargs="?", default=None, help="task label (default: accept the robot's current offer)")
    p.add_argument("--from", dest="start_from", choices=("now", "start"), default="now",
                   help="now: join the tube where the recognizer has matched the motion; start: from step 0")
    p.add_argument("--bind", action="append", default=[], metavar="LEARNED=SCENE",
                   help="use scene object SCENE in place of the object LEARNED the task was learned with")
    p.add_argument("--mirror", action="store_true", help="mirror the task to the other arm (about the x-z plane)")
    p.add_argument("--obstacle", action="append", default=[], metavar="X,Y,Z,R",
                   help="a sphere of radius R (m) at X,Y,Z to avoid inside the tube (repeatable)")
    p.add_argument("--timeout", type=float, default=defaults(execute)["timeout"])
    add_zenoh_args(p)
    p.set_defaults(func=_execute)

    p = subparsers.add_parser("cancel", help="stop a robot's running execution")
    p.add_argument("robot")
    add_zenoh_args(p)
    p.set_defaults(func=_cancel)


def _request(args: argparse.Namespace):
    from services import schema
    bindings = {}
    for item in args.bind:
        learned, sep, scene = item.partition("=")
        if not sep or not learned or not scene:
            raise ValueError(f"--bind: expected LEARNED=SCENE, got {item!r}")
        bindings[learned] = scene
    obstacles = []
    for item in args.obstacle:
        try:
            x, y, z, r = (float(v) for v in item.split(","))
        except ValueError:
            raise ValueError(f"--obstacle: expected X,Y,Z,R (metres), got {item!r}") from None
        obstacles.append(schema.Obstacle([x, y, z], [r]))
    return schema.ExecuteRequest(args.label, args.start_from, bindings, args.mirror, obstacles)


def _execute(args: argparse.Namespace) -> int:
    import msgspec

    from pft_cli.services import _options
    from services.client import ServiceError, execute
    from services.session import open_session
    try:
        request = _request(args)
    except ValueError as exc:
        print(f"pft execute: {exc}", file=sys.stderr)
        return 2
    with open_session(_options(args)) as session:
        try:
            reply = execute(session, args.robot, request, timeout=args.timeout)
        except ServiceError as exc:
            print(f"pft execute: {exc}", file=sys.stderr)
            return 1
    print(json.dumps(msgspec.to_builtins(reply)))
    return 0


def _cancel(args: argparse.Namespace) -> int:
    from pft_cli.services import _options
    from services.client import ServiceError, cancel
    from services.session import open_session
    with open_session(_options(args)) as session:
        try:
            event = cancel(session, args.robot)
        except ServiceError as exc:
            print(f"pft cancel: {exc}", file=sys.stderr)
            return 1
    print(f"{event.robot}: execution {event.execution} of {event.label} cancelled at setpoint {event.step}")
    return 0
