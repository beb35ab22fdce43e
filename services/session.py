"""Zenoh session set-up shared by every process: the connection flags and the config they build.

The embedded default is peer mode listening on loopback with multicast
scouting off, so nothing leaves the machine unless ``--connect`` says so.

What a publisher does when a link's queue is full is its topic's policy (:data:`CONGESTION`, applied by
:func:`declare_publisher`; the README's "Congestion" section says why each): the recognizer's input
waits, what it publishes is dropped rather than hold it. Every session's queue holds
:data:`TX_QUEUE_BATCHES` batches per link, so a receiver's brief stall is absorbed before either happens.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from typing import Sequence

import zenoh

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
# a lost router (restarted by `pft up`) is found again within a fraction of a second, not zenoh's 1-4 s
RECONNECT = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
# batches (of up to 64 KiB, allocated when needed) queued per link at the data priority: a fleet's state
# fills zenoh's default of 2 within a brief stall of the receiver; 16 is the most zenoh's config allows
TX_QUEUE_BATCHES = 16
_TX_QUEUE = "transport/link/tx/queue/size/data"

BLOCK, DROP = zenoh.CongestionControl.BLOCK, zenoh.CongestionControl.DROP
# robot topic → its publishers' congestion control (BLOCK: wait while the link's queue is full, up to
# zenoh's block/wait_before_close, then the link is closed; DROP: lose the sample after wait_before_drop)
CONGESTION = {
    "state": BLOCK,        # every sample is owed an answer: a driver waits rather than lose one
    "episode": BLOCK,      # a lost start or stop changes what every later sample means
    "status": DROP,        # the next one says the same
    "likelihoods": DROP,   # a slow subscriber (a viewer on Wi-Fi) must not hold the recognizer of every robot
    "plan": DROP,          # as the likelihoods
    "tubes": DROP,         # a viewer that missed them asks for them (the recognizer answers gets on the key)
    "command": BLOCK,      # a lost setpoint is a step in the arm's path: the executor waits rather than skip one
    "offer": BLOCK,        # one message per offer and its withdrawal: nothing later repeats it
    "execution": BLOCK,    # an execution's started/done/stopped events, each said once
}


@dataclass(frozen=True)
class ZenohOptions:
    """Connection settings; ``mode`` is ``peer``, ``client`` or ``router`` (None: the config file's)."""

    mode: str | None = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    multicast: bool = False
    extra: dict = field(default_factory=dict)

    def to_config(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if self.mode is not None:
            conf.insert_json5("mode", json.dumps(self.mode))
        mode = json.loads(conf.get_json("mode")) or "peer"
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        elif mode != "client" and not (self.config_file and _file_sets(self.config_file, "listen/endpoints")):
            # zenoh's own default listens on every interface ([::]): loopback unless told otherwise
            conf.insert_json5("listen/endpoints", json.dumps([DEFAULT_LISTEN]))
        if not (self.config_file and _file_sets(self.config_file, "connect/retry")):
            conf.insert_json5("connect/retry", json.dumps(RECONNECT))
        if not (self.config_file and _file_sets(self.config_file, _TX_QUEUE)):
            conf.insert_json5(_TX_QUEUE, json.dumps(TX_QUEUE_BATCHES))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        for key, value in self.extra.items():
            conf.insert_json5(key, json.dumps(value))
        return conf


def _file_sets(path: str, key: str) -> bool:
    """Whether the config file sets ``key`` (its value differs from zenoh's default)."""
    def value(conf: zenoh.Config):
        return json.loads(conf.get_json(key))
    return value(zenoh.Config.from_file(path)) != value(zenoh.Config())


# flag name → (option strings, argparse keywords); the one declaration of the connection flags
_ZENOH_FLAGS = {
    "mode": (("--mode",), dict(choices=("peer", "client", "router"), default=None,
                               help="zenoh mode (default peer, or the --config file's)")),
    "connect": (("--connect", "-e"), dict(action="append", default=[], metavar="ENDPOINT",
                                          help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")),
    "listen": (("--listen", "-l"), dict(action="append", default=[], metavar="ENDPOINT",
                                        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN} in peer mode)")),
    "config": (("--config",), dict(dest="zenoh_config", default=None, metavar="FILE", help="zenoh JSON5 config file")),
    "multicast": (("--multicast",), dict(action="store_true", help="enable multicast scouting (off by default)")),
}


def add_zenoh_args(parser: argparse.ArgumentParser, flags: Sequence[str] = tuple(_ZENOH_FLAGS), *,
                   help: dict[str, str] | None = None) -> None:
    """The shared connection flags ``--mode --connect --listen --config --multicast``, or the subset ``flags``.

    ``help`` replaces the help text of some flags (a router listens and bridges where a peer connects).
    """
    unknown = set(flags) - set(_ZENOH_FLAGS)
    if unknown:
        raise ValueError(f"flags: unknown zenoh flags {sorted(unknown)}; expected some of {tuple(_ZENOH_FLAGS)}")
    g = parser.add_argument_group("zenoh")
    for name in flags:
        names, kwargs = _ZENOH_FLAGS[name]
        g.add_argument(*names, **(kwargs | ({"help": help[name]} if help and name in help else {})))


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    mode = args.mode or (None if args.zenoh_config else "peer")
    return ZenohOptions(mode=mode, connect=tuple(args.connect), listen=tuple(args.listen),
                        config_file=args.zenoh_config, multicast=args.multicast)


def open_session(options: ZenohOptions | None = None, *, connect: Sequence[str] = (),
                 listen: Sequence[str] = ()) -> zenoh.Session:
    """Open a session; ``connect``/``listen`` override ``options`` when given."""
    options = options or ZenohOptions()
    if connect or listen:
        options = ZenohOptions(options.mode, tuple(connect) or options.connect, tuple(listen) or options.listen,
                               options.config_file, options.multicast, options.extra)
    return zenoh.open(options.to_config())


def declare_publisher(session: zenoh.Session, key: str, **options) -> zenoh.Publisher:
    """A publisher on the robot topic ``key`` (``pft/robots/{robot}/{topic}``) with its topic's congestion
    control (:data:`CONGESTION`); ``options`` are the other keywords of ``Session.declare_publisher``."""
    topic = str(key).rpartition("/")[2]
    if topic not in CONGESTION:
        raise ValueError(f"key: {key!r} is not one of the robot topics {sorted(CONGESTION)}")
    return session.declare_publisher(key, congestion_control=CONGESTION[topic], **options)


# -- finding each other without multicast -------------------------------------------------
HUB = "tcp/127.0.0.1:7447"


def _port_free(endpoint: str) -> bool:
    """Whether the TCP port of ``tcp/host:port`` can be bound right now."""
    import socket
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        try:
            s.bind((host.strip("[]"), int(port)))
        except OSError:
            return False
    return True


def with_hub(options: ZenohOptions, hub: str = HUB, *, client: bool = False) -> ZenohOptions:
    """Options that find the other pft processes on this machine through ``hub``.

    With no ``--connect``/``--listen``/``--config`` given, a peer listens on
    ``hub`` itself when that port is free (it becomes the hub) and otherwise
    connects to it; a client connects to it. Gossip then links the peers
    directly. Explicit endpoints are left alone. ``pft up`` runs a router on
    ``hub`` so that every later process finds it.

    ``client=True`` is for short-lived tools (``pft status``, ``pft watch``):
    a peer without ``--listen`` becomes a client of the hub (or of its
    ``--connect`` endpoints), since a fresh peer may miss replies while its
    routes are still forming, whereas a client's first query is routed.
    """
    if client and options.mode == "peer" and not options.listen and not options.config_file:
        return ZenohOptions("client", options.connect or (hub,), (), None, options.multicast, options.extra)
    if options.connect or options.listen or options.config_file or options.mode == "router":
        return options
    if options.mode == "peer" and _port_free(hub):
        return ZenohOptions(options.mode, (), (hub,), None, options.multicast, options.extra)
    return ZenohOptions(options.mode, (hub,), (), None, options.multicast, options.extra)
