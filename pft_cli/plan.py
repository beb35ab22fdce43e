"""`pft learn plan` (and its alias `pft learn-plan`): learn a plan from recorded demonstration files.

    pft learn-plan --label box_bin_ball_x --demos DIR --library lib.npz [--interactive]

Reads every ``*.jsonl``/``*.npz`` trial in ``DIR`` (:func:`pft.recording.load_demos`;
keyframed trials carry the discrete channel ``key``), learns the plan into
the library file (created when missing) and prints the voted activity
sequence, each trial's keyframes and confidence, and which trials still need
validation. With ``--interactive`` low-confidence segmentations are shown on
the terminal to accept or reject, and when none is right the keyframes of
one trial can be typed in.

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
    p = subparsers.add_parser(name, help="learn a plan (a sequence of activities) from demonstration files")
    p.add_argument("--label", required=True, help="the plan's label")
    p.add_argument("--demos", required=True, type=Path, metavar="DIR",
                   help="directory of demonstration files (*.jsonl, *.npz); keyframed trials carry D['key']")
    p.add_argument("--library", required=True, type=Path, metavar="FILE",
                   help="task library file (.npz), read if it exists and written back")
    p.add_argument("--interactive", action="store_true",
                   help="ask on the terminal about low-confidence segmentations")
    p.add_argument("--threshold", type=float, default=None,
                   help="confidence at or above which a segmentation is accepted (default 0.5)")
    p.add_argument("--n-envs", type=int, default=100, help="environments new activities are pre-learned in")
    p.add_argument("--seed", type=int, default=None, help="seed of the pre-learned environments")
    p.set_defaults(func=_run)
    return p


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
    from pft import TaskLibrary
    from pft.plan import learn_plan
    from pft.plan.learn import CONFIDENCE_THRESHOLD
    from pft.recording import load_demos

    try:
        demos = [traj for traj, _ in load_demos(args.demos)]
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
