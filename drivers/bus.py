"""Opening a python-can bus from command-line style settings.

``--interface socketcan --channel can0`` on a robot's host; in these
sandboxes ``virtual`` (one process) or ``udp_multicast`` (several processes
on this machine). ``udp_multicast`` here is :class:`LoopbackUdpMulticastBus`:
python-can's bus with its socket bound to the group address, the group
joined on the loopback interface only and multicast sent out of loopback
with a hop limit of 0, so no datagram or IGMP report leaves this host and
no other host can inject frames. (python-can's own bus binds every
interface and joins the group on the default one.)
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


def _loopback_bus_class():
    """python-can's UdpMulticastBus, kept on the loopback interface (IPv4 groups only)."""
    import socket
    import struct

    from can.interfaces.udp_multicast import bus as udp

    class _LoopbackSocket(udp.GeneralPurposeUdpMulticastBus):
        def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
            if address_family != socket.AF_INET:
                raise udp.can.CanInitializationError("udp_multicast here takes IPv4 groups only (loopback)")
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                loopback = socket.inet_aton("127.0.0.1")
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", self.hop_limit))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, loopback)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if hasattr(socket, "SO_REUSEPORT"):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                try:
                    sock.setsockopt(socket.SOL_SOCKET, udp.SO_TIMESTAMPNS, 1)
                    self.timestamp_nanosecond = True
                except OSError:
                    self.timestamp_nanosecond = False
                sock.bind((self.group, self.port))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                                socket.inet_aton(self.group) + loopback)
                return sock
            except BaseException:
                sock.close()
                raise

    class LoopbackUdpMulticastBus(udp.UdpMulticastBus):
        def __init__(self, channel: str = DEFAULT_CHANNEL, port: int = DEFAULT_PORT, hop_limit: int = 0,
                     fd: bool = True, **kwargs: Any) -> None:
            udp.is_msgpack_installed()
            udp.BusABC.__init__(self, channel, **kwargs)
            self._multicast = _LoopbackSocket(channel, port, hop_limit)
            self._can_protocol = udp.CanProtocol.CAN_FD if fd else udp.CanProtocol.CAN_20

    return LoopbackUdpMulticastBus


def open_bus(interface: str = DEFAULT_INTERFACE, channel: str = DEFAULT_CHANNEL, *, port: int = DEFAULT_PORT,
             **kwargs: Any) -> "can.BusABC":
    """A python-can bus; ``udp_multicast`` is kept on loopback (see the module docstring)."""
    import can  # here, not at module level: `pft --help` builds this module's flags without python-can

    options: dict[str, Any] = dict(kwargs)
    if interface == "udp_multicast":
        return _loopback_bus_class()(channel, port, options.pop("hop_limit", 0), **options)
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
