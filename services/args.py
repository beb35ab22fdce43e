"""Command-line flags of the service processes, in a module light enough for ``pft --help``.

Importing this pulls in neither numpy nor ``pft`` (the service modules do),
so the CLI can build every parser without loading the algorithms.
"""

from __future__ import annotations

import argparse
import inspect
from pathlib import Path
from typing import Any, Callable

from .episodes import DEFAULT_MOVE_THRESHOLD, DEFAULT_REST_S, EpisodeRule
from .session import add_zenoh_args

DEFAULT_DB = Path("pft-data") / "library.sqlite"
DEFAULT_WORKERS = 2  # learning requests a learner runs at once
DEFAULT_MAX_ROBOTS = 256      # robots one recognizer tracks at once; samples of more are refused (robot_limit)
DEFAULT_ROBOT_IDLE_S = 60.0   # a robot silent this long is forgotten (its memory freed)


def defaults(func: Callable[..., Any]) -> dict[str, Any]:
    """Parameter name → default of every parameter of ``func`` that has one: the CLI's flags read them here.

    >>> def main(path, *, rate: float = 500.0, robot: str = "wam1"): ...
    >>> defaults(main)
    {'rate': 500.0, 'robot': 'wam1'}
    """
    return {name: p.default for name, p in inspect.signature(func).parameters.items()
            if p.default is not inspect.Parameter.empty}


def script_args(add_args: Callable[[argparse.ArgumentParser], None], doc: str) -> argparse.Namespace:
    """The flags of ``python -m services.<name>`` (declared by ``add_args``), with INFO logging set up."""
    import logging
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    add_args(parser)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return args


def _add_id(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--id", default=None, help="instance id of the liveliness token (default: zenoh id)")


def add_library_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", default=str(DEFAULT_DB), help="SQLite file (default %(default)s)")
    once = parser.add_mutually_exclusive_group()
    once.add_argument("--backup", metavar="DEST", default=None,
                      help="copy the library file to DEST (SQLite online backup, safe while it serves) and exit")
    once.add_argument("--restore", metavar="FROM", default=None,
                      help="replace the library file by a checked copy of FROM and exit (stop the service first)")
    _add_id(parser)
    add_zenoh_args(parser)


def add_learner_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS,
                        help="learning requests run at once (default %(default)s)")
    _add_id(parser)
    add_zenoh_args(parser)


def add_episode_args(parser: argparse.ArgumentParser) -> None:
    """``--no-auto --move-threshold --rest``: the episode rule of :mod:`services.episodes`."""
    g = parser.add_argument_group("episodes")
    g.add_argument("--no-auto", action="store_true", help="only explicit episode messages start episodes")
    g.add_argument("--move-threshold", type=float, default=DEFAULT_MOVE_THRESHOLD,
                   help="effector displacement that starts an episode (default %(default)s)")
    g.add_argument("--rest", type=float, default=DEFAULT_REST_S,
                   help="seconds of stillness that count as rest (default %(default)s)")


def rule_from_args(args: argparse.Namespace) -> EpisodeRule:
    return EpisodeRule(auto=not args.no_auto, move_threshold=args.move_threshold, rest_s=args.rest)


UNKNOWN_RULES = ("pft", "thesis")   # pft.open_set.RULES, kept out of the CLI's imports (a test holds them equal)


def add_unknown_rule_arg(parser: argparse.ArgumentParser) -> None:
    """``--unknown-rule``, the recognizer's open-set rule (``pft recognizer`` and ``pft up``)."""
    parser.add_argument("--unknown-rule", default=None, choices=UNKNOWN_RULES,
                        help="open-set rule of the unknown class: 'thesis' (sec. 5.3, τ − max ll) or 'pft' "
                             "(calibrated per task from its demonstrations; default: pft.open_set.DEFAULT_RULE)")


def add_recognizer_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", default=None,
                        help="key expression of the state topics to serve (default: every robot's state); "
                             "e.g. 'pft/robots/wam$*/state' for a slice")
    add_episode_args(parser)
    parser.add_argument("--max-robots", type=int, default=DEFAULT_MAX_ROBOTS,
                        help="robots tracked at once; samples of more are refused (default %(default)s)")
    parser.add_argument("--robot-idle-s", type=float, default=DEFAULT_ROBOT_IDLE_S,
                        help="seconds of silence after which a robot is forgotten (default %(default)s)")
    parser.add_argument("--tau", type=float, default=None,
                        help="threshold τ of the unknown class (default: pft.recognize.TAU)")
    add_unknown_rule_arg(parser)
    _add_id(parser)
    add_zenoh_args(parser)


def add_executor_args(parser: argparse.ArgumentParser) -> None:
    """Flags of ``pft executor``; None stands for the defaults of :mod:`services.executor` and :mod:`pft.offer`."""
    parser.add_argument("--robots", default=None, help="key expression of the state topics to serve "
                                                       "(default: every robot's state)")
    parser.add_argument("--rate", type=float, default=None, help="setpoints per second (default: the executor's)")
    g = parser.add_argument_group("offers")
    g.add_argument("--min-progress", type=float, default=None,
                   help="progress (0-1) of the best label before it is offered (default: pft.offer's)")
    g.add_argument("--hold", type=float, default=None,
                   help="seconds a label must stay confident before it is offered (default: pft.offer's)")
    parser.add_argument("--override-sigma", type=float, default=None,
                        help="tube standard deviations the operator must push the arm out to stop an execution "
                             "(default: the executor's)")
    _add_id(parser)
    add_zenoh_args(parser)


ADD_ARGS = {"library": add_library_args, "learner": add_learner_args, "recognizer": add_recognizer_args,
            "executor": add_executor_args}
