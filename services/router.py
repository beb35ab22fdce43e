"""``python -m services.router``: a Zenoh router as its own process, the one ``pft up`` supervises.

It imports only the session module, so a router killed mid-run is listening
again a fraction of a second after the supervisor restarts it; the services
(peers and clients with ``connect/retry`` of :data:`services.session.RECONNECT`)
find it again by themselves. ``--parent PID`` stops it when that process is
gone (the supervisor died without stopping it).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from typing import Sequence

from .session import HUB, ZenohOptions, add_zenoh_args, open_session

PARENT_POLL_S = 0.5


def router_options(listen: Sequence[str], connect: Sequence[str] = (), config_file: str | None = None) -> ZenohOptions:
    """Router mode on ``listen`` (default :data:`~services.session.HUB` unless ``config_file`` names endpoints)."""
    listen = tuple(listen) or ((HUB,) if not config_file else ())
    return ZenohOptions(mode="router", listen=listen, connect=tuple(connect), config_file=config_file)


def serve(options: ZenohOptions, stop: threading.Event, parent: int | None = None) -> None:
    """Run the router until ``stop`` is set or the ``parent`` process is gone."""
    with open_session(options) as session:
        where = ", ".join(options.listen) or "(config file)"
        print(f"pft router {session.zid()}: listening on {where}; Ctrl-C stops", flush=True)
        while not stop.wait(PARENT_POLL_S):
            if parent is not None and os.getppid() != parent:
                print(f"pft router: supervisor {parent} is gone; stopping", file=sys.stderr, flush=True)
                return


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.router", description=__doc__.splitlines()[0])
    add_zenoh_args(parser, ("listen", "connect", "config"))
    parser.add_argument("--parent", type=int, default=None, metavar="PID", help="stop when this process is gone")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve(router_options(args.listen, args.connect, args.zenoh_config), stop, args.parent)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
