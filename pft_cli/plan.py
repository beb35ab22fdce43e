"""`pft learn plan` (and its alias `pft learn-plan`): learn a plan from recorded demonstration files.

    pft learn plan --label box_bin_ball_x --demos PATH... [--map MAPPING] [--library lib.npz] [--interactive]

Reads every ``*.jsonl``/``*.npz`` trial in each directory, or one trial per rosbag through ``--map``
(:func:`drivers.ros2.bags.load_demo_paths`; keyframed trials carry the discrete channel ``key``) and prints the voted
activity sequence, each trial's keyframes and confidence, and which trials
still need validation.

With ``--library FILE`` the plan is learned offline into that library file
(created when missing; trials left pending are not used). Without it the
command is a client of the learner service (``pft/learn/plan``, connection
flags as for the other clients): the learner learns against the library
service and stores the plan there only once every trial is segmented (exit
status 0 when stored, 3 when trials are left pending, 1 on a service error).

With ``--interactive`` low-confidence segmentations are shown on the
terminal to accept or reject, and when none is right the keyframes of one
trial can be typed in. Offline that is the ``validate`` callback of
:func:`pft.plan.learn_plan`; against the services the answers are sent back
to the learner as corrections (the accepted proposals' keyframes and the
typed ones, with the seed of the reply) until no trial is pending.

Registration: ``learn-plan`` is always added at the top level; ``plan`` is
also added under an existing ``learn`` command group (the services CLI owns
``pft learn``; it can call :func:`add_learn_plan` on its group).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence


def add_learn_plan(subparsers: argparse._SubParsersAction, name: str = "plan") -> argparse.ArgumentParser:
    """Add the plan-learning command called ``name`` to ``subparsers``."""
    from pft.plan.learn import CONFIDENCE_THRESHOLD
    from services import client, schema
    from services.args import defaults
    from services.session import add_zenoh_args

    d = defaults(schema.LearnPlanRequest) | defaults(client.learn_plan)

    p = subparsers.add_parser(name, help="learn a plan (a sequence of activities) from demonstration files")
    p.add_argument("--label", required=True, help="the plan's label")
    add_demos_args(p, " (keyframed trials carry D['key'])")
    p.add_argument("--library", type=Path, metavar="FILE", default=None,
                   help="learn offline into this task library file (.npz), read if it exists and written back; "
                        "without it the learner service learns the plan into the library service")
    p.add_argument("--interactive", action="store_true",
                   help="ask on the terminal about low-confidence segmentations")
    p.add_argument("--threshold", type=float, default=None,
                   help=f"confidence at or above which a segmentation is accepted (default {CONFIDENCE_THRESHOLD})")
    add_learner_args(p, d, "environments new activities are pre-learned in",
                     "seconds to wait for each answer of the learner service (default %(default)s)")
    add_zenoh_args(p)
    p.set_defaults(func=_run)
    return p


def add_learner_args(p: argparse.ArgumentParser, d: dict, envs_help: str,
                     timeout_help: str = "seconds to wait for the learner (default %(default)s)") -> None:
    """``--n-envs``, ``--seed`` and ``--timeout`` of a learner request, defaults ``d`` from its typed signature."""
    p.add_argument("--n-envs", type=int, default=d["n_envs"], help=envs_help)
    p.add_argument("--seed", type=int, default=d["seed"], help="seed of the pre-learned environments")
    p.add_argument("--timeout", type=float, default=d["timeout"], help=timeout_help)


def add_demos_args(p: argparse.ArgumentParser, note: str = "") -> None:
    """``--demos PATH…`` (directories of pft files or rosbags) and ``--map`` (the ROS mapping bags need)."""
    p.add_argument("--demos", required=True, type=Path, nargs="+", metavar="PATH",
                   help="directories of demonstration files (*.jsonl, *.npz) or rosbags (rosbag2 directories, "
                        ".mcap, .db3, ROS 1 .bag; one demonstration per bag)" + note)
    p.add_argument("--map", type=Path, default=None, metavar="MAPPING",
                   help="ROS mapping file (docs/ros2.md): which topics give the effector, objects and channels")


def read_demos(args: argparse.Namespace) -> list:
    """``(Trajectory, meta)`` of every demonstration ``--demos`` names (bags through ``--map``)."""
    from drivers.ros2.bags import load_demo_paths
    try:
        return load_demo_paths(args.demos, args.map)
    except ImportError as exc:
        raise SystemExit(f"--demos: reading rosbags needs the ros2 extra (pip install 'pft[ros2]'): {exc}")


def register(subparsers: argparse._SubParsersAction) -> None:
    add_learn_plan(subparsers, "learn-plan")
    learn = subparsers.choices.get("learn")
    if learn is not None:
        groups = [a for a in learn._actions if isinstance(a, argparse._SubParsersAction)]
        if groups and "plan" not in groups[0].choices:
            add_learn_plan(groups[0], "plan")


def terminal_validator(ask: Callable[[str], str] = input, out: Callable[[str], None] = print):
    """A ``validate`` callback for :func:`pft.plan.learn_plan` that asks on the terminal (sec. 6.4)."""
    from pft.plan import Verdict

    def validate(proposals: Sequence) -> Verdict | None:
        out(f"{len(proposals)} segmentation(s) below the confidence threshold:")
        for p in proposals:
            out(f"  trial {p.trial}: keyframes {p.keyframes.tolist()}  confidence {p.confidence:.3f}  ({p.method})")
        accepted = [p.trial for p in proposals
                    if ask(f"is trial {p.trial} segmented right at {p.keyframes.tolist()}? [y/N] ").strip().lower()
                    in ("y", "yes")]
        if accepted:
            return Verdict(accepted=accepted)
        first = proposals[0]
        m = len(first.keyframes)
        for _ in range(3):
            text = ask(f"none is right: type the {m} keyframes of trial {first.trial} "
                       f"(sample indexes, comma-separated; empty to skip): ").strip()
            if not text:
                return None
            try:
                keyframes = [int(x) for x in text.replace(",", " ").split()]
            except ValueError:
                out("  keyframes must be integers")
                continue
            if len(keyframes) != m:
                out(f"  expected {m} keyframes, got {len(keyframes)}")
                continue
            return Verdict(keyframes={first.trial: keyframes})
        return None

    return validate


def _run(args: argparse.Namespace) -> int:
    return _run_offline(args) if args.library is not None else _run_services(args)


def _run_offline(args: argparse.Namespace) -> int:
    from pft import TaskLibrary
    from pft.plan import learn_plan
    from pft.plan.learn import CONFIDENCE_THRESHOLD

    try:
        demos = [traj for traj, _ in read_demos(args)]
        library = TaskLibrary.load(args.library) if args.library.exists() else TaskLibrary()
        result = learn_plan(library, args.label, demos,
                            validate=terminal_validator() if args.interactive else None,
                            threshold=CONFIDENCE_THRESHOLD if args.threshold is None else args.threshold,
                            n_envs=args.n_envs, rng=args.seed)
    except (ValueError, TypeError) as exc:
        print(f"pft learn plan: {exc}", file=sys.stderr)
        return 2
    print(result.vote.table())
    print()
    print(result.summary())
    library.save(args.library)
    print(f"\nwrote {args.library} ({len(library)} tasks)")
    if result.pending:
        print("the pending trials were not used; run with --interactive to validate them")
    return 0


def corrected_request(request, reply, verdict):
    """``request`` re-sent with the corrections of ``verdict`` on ``reply``'s pending trials.

    An accepted proposal is sent as the keyframes the reply showed (so the learner uses exactly
    those), together with the reply's seed (so its other proposals come out the same).
    """
    from msgspec.structs import replace

    shown = {t.trial: t.keyframes for t in reply.trials}
    keyframes = dict(request.keyframes)
    keyframes.update({j: tuple(shown[j]) for j in verdict.accepted})
    keyframes.update({j: tuple(int(x) for x in k) for j, k in verdict.keyframes.items()})
    return replace(request, seed=reply.seed, keyframes=keyframes)


def render_plan_reply(reply) -> str:
    """The vote table, sequence and per-trial segmentation of a :class:`~services.schema.LearnPlanReply`."""
    import numpy as np

    from pft.plan import Vote

    lines = [Vote(reply.voted, reply.votes.labels, np.array(reply.votes.fractions)).table(), "",
             f"plan {reply.label!r}: {' -> '.join(reply.sequence)}"]
    if reply.new_activities:
        lines.append(f"new activities: {', '.join(reply.new_activities)}")
    lines.append(f"{'trial':>5}  {'status':10} {'confidence':>10}  keyframes")
    lines += [f"{t.trial:>5}  {t.status:10} {t.confidence:10.3f}  {list(t.keyframes)}"
              + (f"  ({t.method})" if t.method else "") for t in reply.trials]
    if reply.pending:
        lines.append(f"need validation: trials {reply.pending}")
    return "\n".join(lines)


def _run_services(args: argparse.Namespace) -> int:
    import uuid

    import numpy as np

    from pft.plan import Proposal
    from services import client, schema
    from services.session import open_session, options_from_args, with_hub

    demos = tuple(traj for traj, _ in read_demos(args))
    request = schema.LearnPlanRequest.of(args.label, demos, n_envs=args.n_envs, seed=args.seed,
                                      request=uuid.uuid4().hex[:12], threshold=args.threshold)
    validate = terminal_validator() if args.interactive else None

    def progress(p: schema.ProgressMessage) -> None:
        print(f"\r  learning plan {p.label}: {p.stage} {p.done}/{p.total}    ", end="", flush=True)

    with open_session(with_hub(options_from_args(args), client=True)) as session:
        try:
            client.wait_for(session, "learner", timeout=10.0)
            for _ in range(len(demos) + 1):   # every round segments at least one more trial, or stops
                reply = client.learn_plan(session, request, timeout=args.timeout, on_progress=progress)
                print("\n" + render_plan_reply(reply))
                pending = [Proposal(t.trial, np.array(t.keyframes), t.confidence, t.method)
                           for t in reply.trials if t.status == "pending"]
                verdict = validate(pending) if pending and validate is not None else None
                if verdict is None:
                    break
                request = corrected_request(request, reply, verdict)
        except client.ServiceError as exc:
            print(f"\npft learn plan: {exc}", file=sys.stderr)
            return 1
    if reply.stored:
        print(f"\nstored {reply.label!r} and {len(reply.new_activities)} new activities in the library "
              f"(revision {reply.revision}, seed {reply.seed})")
        return 0
    print(f"\nnothing stored: trials {reply.pending} need validation"
          + ("" if args.interactive else "; run with --interactive to validate them"))
    return 3
