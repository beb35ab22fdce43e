"""Opening a python-can bus from command-line style settings.

``--interface socketcan --channel can0`` on a robot's host; in these
sandboxes ``virtual`` (one process) or ``udp_multicast`` (several processes
on this machine). For ``udp_multicast`` the hop limit defaults to 0, which
keeps every datagram on this host (the kernel loops it back and never sends
it on a network interface).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import can

DEFAULT_INTERFACE = "udp_multicast"
DEFAULT_CHANNEL = "239.74.163.2"  # python-can's IPv4 default group for udp_multicast
DEFAULT_PORT = 43113
BITRATE = 1_000_000  # the WAM bus runs at 1 Mbit/s


def open_bus(interface: str = DEFAULT_INTERFACE, channel: str = DEFAULT_CHANNEL, *, port: int = DEFAULT_PORT,
             **kwargs: Any) -> "can.BusABC":
    """A python-can bus; ``port`` and a hop limit of 0 apply to ``udp_multicast`` only."""
    import can  # here, not at module level: `pft --help` builds this module's flags without python-can

    options: dict[str, Any] = dict(kwargs)
    if interface == "udp_multicast":
        options.setdefault("hop_limit", 0)
        options["port"] = port
    elif interface in ("pcan", "kvaser", "ixxat", "vector"):  # socketcan takes its bitrate from `ip link`
        options.setdefault("bitrate", BITRATE)
    return can.Bus(interface=interface, channel=channel, **options)


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """``--interface --channel --port``."""
    g = parser.add_argument_group("CAN bus")
    g.add_argument("--interface", default=DEFAULT_INTERFACE,
                   help=f"python-can interface: socketcan on a robot, virtual, udp_multicast (default {DEFAULT_INTERFACE})")
    g.add_argument("--channel", default=DEFAULT_CHANNEL, help=f"channel, e.g. can0 (default {DEFAULT_CHANNEL})")
    g.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"UDP port for udp_multicast (default {DEFAULT_PORT})")


def bus_from_args(args: argparse.Namespace) -> "can.BusABC":
    return open_bus(args.interface, args.channel, port=args.port)
