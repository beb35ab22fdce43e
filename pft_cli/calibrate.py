"""`pft learn calibrate`: ask the learner service to calibrate the library's decision rule.

The learner relearns the library's activities on folds of their stored
demonstrations, recognizes each held-out one and stores in every entry the
margin no wrong label held (:func:`pft.decision.calibrate_library`); the
recognizers reload and decide by it. Run it after learning or updating
activities: an entry learned later stores no rule of its own.
"""

from __future__ import annotations

import argparse
import sys
import time


def add_learn_calibrate(subparsers: argparse._SubParsersAction, name: str = "calibrate") -> argparse.ArgumentParser:
    """Add the calibration command called ``name`` to ``subparsers`` (the ``pft learn`` group)."""
    from services import client, schema
    from services.args import defaults
    from services.session import add_zenoh_args

    from pft_cli.plan import add_learner_args

    d = defaults(schema.CalibrateRequest) | defaults(client.calibrate)
    p = subparsers.add_parser(name, help="calibrate the library's decision rule from its stored demonstrations")
    p.add_argument("--folds", type=int, default=d["folds"],
                   help="folds over each activity's demonstrations (default %(default)s)")
    add_learner_args(p, d, "environments each fold's activities are pre-learned in (default %(default)s)")
    add_zenoh_args(p)
    p.set_defaults(func=_run)
    return p


def _run(args: argparse.Namespace) -> int:
    from services import client, schema
    from services.session import open_session, options_from_args, with_hub

    request = schema.CalibrateRequest(folds=args.folds, n_envs=args.n_envs, seed=args.seed)   # the learner checks it
    with open_session(with_hub(options_from_args(args), client=True)) as session:
        client.wait_for(session, "learner", timeout=10.0)
        return ask(session, request, args.timeout)


def ask(session, request, timeout: float) -> int:
    """Send ``request`` (a :class:`services.schema.CalibrateRequest`, given a progress id here) and print the
    rule; 0, or 1 with the learner's error on stderr."""
    import uuid

    import msgspec

    from services import client, schema

    request = msgspec.structs.replace(request, request=uuid.uuid4().hex[:12])

    def progress(p: schema.ProgressMessage) -> None:
        print(f"\r  calibrating: {p.stage} {p.done}/{p.total}   ", end="", flush=True)

    start = time.perf_counter()
    try:
        reply = client.calibrate(session, request, timeout=timeout, on_progress=progress)
    except client.ServiceError as exc:
        print(f"\npft learn calibrate: {exc}", file=sys.stderr)
        return 1
    print(f"\ncalibrated {len(reply.labels)} entries from {reply.runs} held-out demonstrations in "
          f"{time.perf_counter() - start:.2f} s (library revision {reply.revision})")
    print(f"decision rule: margin {reply.margin:.4g} held {reply.hold:g} s and {reply.progress:g} of the tube")
    return 0
