"""Command-line flags of the live viewer, kept apart from it so `pft --help` does not import the viewer."""

from __future__ import annotations

import argparse

from services.session import add_zenoh_args

DEFAULT_RATE_HZ = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of the live viewer (shared by ``pft view`` and ``python -m viewer.live``)."""
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="render rate, Hz (default %(default)s)")
    parser.add_argument("--zmq-url", default=None, help="an already running meshcat server (default: start one)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--stats", default=None, metavar="FILE", help="write render statistics as JSON on exit")
    parser.add_argument("--open", action="store_true", help="open the viewer in a web browser")
    parser.add_argument("--arm", choices=("wam7",), default=None,
                        help="draw the arm from the effector pose by IK (the state carries no joint angles)")
    parser.add_argument("--id", default=None, help="instance id of the liveliness token (default: zenoh id)")
    add_zenoh_args(parser)
