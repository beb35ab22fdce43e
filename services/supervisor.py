"""``pft up``: the library, learner and recognizer as separate processes, kept running.

Discovery without multicast: the supervisor itself runs a Zenoh *router*
on a known loopback endpoint (``tcp/127.0.0.1:7447`` by default) and starts
each service as ``python -m services.<name> --connect <that endpoint>`` in
peer mode (listening on a free loopback port). Gossip over the router lets
the peers link to each other directly; drivers, viewers and the ``pft``
clients connect to the same endpoint. ``--connect`` endpoints given to
``pft up`` are passed on to the router, which bridges this machine to
routers elsewhere.

A child that exits while the supervisor runs is restarted after a backoff
(0.5 s, doubling up to 30 s, back to 0.5 s once it has run for 60 s).
Children run in their own session (a terminal's Ctrl-C reaches only the
supervisor) and stop by themselves if the supervisor disappears.
SIGINT/SIGTERM stop every child (SIGTERM, then SIGKILL after ``grace_s``)
and then the router.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Sequence

from .args import DEFAULT_DB
from .node import PARENT_ENV
from .session import HUB, ZenohOptions, open_session

log = logging.getLogger(__name__)

BACKOFF_S = 0.5
MAX_BACKOFF_S = 30.0
STABLE_S = 60.0
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass
class Child:
    """One supervised service process."""

    name: str
    argv: list[str]
    log_file: IO | None = None
    process: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    backoff: float = BACKOFF_S
    next_start: float = 0.0

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None


def service_argv(name: str, hub: str, extra: Sequence[str] = ()) -> list[str]:
    """The command line of one service child."""
    return [sys.executable, "-m", f"services.{name}", "--connect", hub, *extra]


@dataclass
class Supervisor:
    """Router plus children; :meth:`run` blocks until :attr:`stop` is set.

    Parameters
    ----------
    children : list of Child
    listen : endpoints of the embedded router (the first is the hub the children connect to)
    connect : remote routers the embedded router links to
    grace_s : seconds a child gets between SIGTERM and SIGKILL
    """

    children: list[Child]
    listen: tuple[str, ...] = (HUB,)
    connect: tuple[str, ...] = ()
    grace_s: float = 5.0
    stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self._router = None
        self._lock = threading.Lock()

    def start(self) -> None:
        self._router = open_session(ZenohOptions(mode="router", listen=self.listen, connect=self.connect))
        log.info("router listening on %s", ", ".join(self.listen))
        for child in self.children:
            self._spawn(child)

    def _spawn(self, child: Child) -> None:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env[PARENT_ENV] = str(os.getpid())
        # small matrix work per message: BLAS thread pools would only spin on the cores the other processes need
        for var in BLAS_THREAD_VARS:
            env.setdefault(var, "1")
        out = child.log_file
        # A session of its own: Ctrl-C reaches only the supervisor, which stops the children in order.
        child.process = subprocess.Popen(child.argv, env=env, stdout=out, stderr=subprocess.STDOUT if out else None,
                                         start_new_session=True)
        child.started = time.monotonic()
        log.info("started %s (pid %d)", child.name, child.process.pid)

    def poll(self) -> None:
        """Restart children that exited (after their backoff); nothing once shutdown has begun."""
        with self._lock:
            if not self.stop.is_set():
                self._poll()

    def _poll(self) -> None:
        now = time.monotonic()
        for child in self.children:
            proc = child.process
            if proc is not None and proc.poll() is None:
                if now - child.started > STABLE_S:
                    child.backoff = BACKOFF_S
                continue
            if proc is not None:
                log.warning("%s (pid %d) exited with code %s; restarting in %.1f s", child.name, proc.pid,
                            proc.returncode, child.backoff)
                child.process = None
                child.next_start = now + child.backoff
                child.backoff = min(child.backoff * 2, MAX_BACKOFF_S)
            elif now >= child.next_start:
                child.restarts += 1
                self._spawn(child)

    def run(self, period_s: float = 0.2) -> None:
        while not self.stop.wait(period_s):
            self.poll()

    def shutdown(self) -> None:
        """Stop every child (SIGTERM, then SIGKILL after the grace period), then the router."""
        with self._lock:   # a poll in the run thread cannot spawn a child after this point
            self.stop.set()
            live = [c.process for c in self.children if c.process is not None and c.process.poll() is None]
        for proc in live:
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for proc in live:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("pid %d ignored SIGTERM; killing it", proc.pid)
                proc.kill()
                proc.wait()
        if self._router is not None:
            self._router.close()
            self._router = None
        log.info("all services stopped")


def default_children(hub: str, data_dir: Path, *, library_args: Sequence[str] = (),
                     learner_args: Sequence[str] = (), recognizer_args: Sequence[str] = (),
                     executor_args: Sequence[str] = (), log_dir: Path | None = None) -> list[Child]:
    """library (SQLite under ``data_dir``), learner, recognizer and executor connected to ``hub``."""
    specs = [("library", ["--db", str(data_dir / DEFAULT_DB.name), *library_args]),
             ("learner", list(learner_args)), ("recognizer", list(recognizer_args)),
             ("executor", list(executor_args))]
    children = []
    for name, extra in specs:
        log_file = open(log_dir / f"{name}.log", "ab") if log_dir is not None else None
        children.append(Child(name, service_argv(name, hub, extra), log_file))
    return children
