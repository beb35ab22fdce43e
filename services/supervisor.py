"""``pft up``: a Zenoh router, the library, learner and recognizer as separate processes, kept running.

Discovery without multicast: the first child is a Zenoh *router*
(:mod:`services.router`) on a known loopback endpoint (``tcp/127.0.0.1:7447``
by default); each service runs as ``python -m services.<name> --connect <that
endpoint>`` in peer mode (listening on a free loopback port), or with
``--tls DIR`` as a client with its role's certificate (every message then
passes the router's access rules, :mod:`services.access`). Gossip over the
router lets peers link to each other directly; drivers, viewers and the
``pft`` clients connect to the same endpoint. ``--connect`` endpoints given
to ``pft up`` are passed on to the router, which bridges this machine to
routers elsewhere.

Every child, the router included, that exits while the supervisor runs is
restarted: at once the first time (a lone recognizer's robots wait for it),
then after a backoff (0.5 s, doubling up to 30 s; back to an immediate restart
once it has run for 60 s); the services reconnect to a restarted router by
themselves. Each child's state, restarts and last error (its exit code and
the last line of its log) are answered on ``pft/supervisor/{id}``
(:class:`~services.schema.Supervision`, shown by ``pft status``) and logged.
A child marked ``standby`` (a recognizer running alone: no other one would
take its robots) has a spare process beside it, started with
:data:`STANDBY_ENV` set: it has done its imports and compiled-kernel loading
and waits in :func:`await_turn`, so the first restart is a line on its stdin,
not a Python start-up; a new spare is started :data:`SPARE_DELAY_S` later.
Children run in their own session (a terminal's Ctrl-C reaches only the
supervisor) and stop by themselves if the supervisor disappears.
SIGINT/SIGTERM stop every service (SIGTERM, then SIGKILL after ``grace_s``)
and then the router.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Sequence

from . import keys, schema
from .args import DEFAULT_DB
from .node import PARENT_ENV, reply
from .session import HUB, ZenohOptions, open_session

log = logging.getLogger(__name__)

BACKOFF_S = 0.5            # the delay of the second restart in a row (the first is immediate)
MAX_BACKOFF_S = 30.0
POLL_S = 0.02              # how often exited children are looked for: part of every restart's delay
STABLE_S = 60.0
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
ROUTER_START_S = 10.0       # the router must accept connections within this time at start-up
LAST_ERROR_CHARS = 300
STANDBY_ENV = "PFT_STANDBY"   # set for a spare: wait in await_turn() until the supervisor hands over
SPARE_DELAY_S = 3.0        # a new spare starts this long after a child (re)started, not to slow its start-up


@dataclass
class Child:
    """One supervised service process."""

    name: str
    argv: list[str]
    log_file: IO | None = None
    process: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    backoff: float = 0.0       # the delay before its next restart
    next_start: float = 0.0
    last_error: str = ""
    standby: bool = False      # keep a spare process ready to take over (the service calls await_turn())
    spare: subprocess.Popen | None = None

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def status(self, now: float) -> schema.ServiceState:
        """What ``pft status`` shows of this child at monotonic time ``now``."""
        running = self.process is not None and self.process.poll() is None
        return schema.ServiceState(self.name, "running" if running else "restarting", (self.pid or 0) if running else 0,
                                   self.restarts, self.last_error,
                                   0.0 if running else round(max(0.0, self.next_start - now), 3))


def exit_reason(child: Child, returncode: int) -> str:
    """``"killed by signal 9"`` or ``"exit code 1: <last line of its log>"``."""
    how = f"killed by signal {-returncode}" if returncode < 0 else f"exit code {returncode}"
    line = _last_line(Path(child.log_file.name)) if child.log_file is not None and hasattr(child.log_file, "name") else ""
    return (f"{how}: {line}" if line else how)[:LAST_ERROR_CHARS]


def _last_line(path: Path) -> str:
    """The last non-empty line of a log file (its tail only is read)."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            lines = [ln.strip() for ln in f.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


def service_argv(name: str, hub: str, extra: Sequence[str] = (), *, config: Path | None = None) -> list[str]:
    """The command line of one service child: a peer of ``hub``, or with ``config`` a client with that file's
    settings (its certificate)."""
    where = ["--mode", "client", "--config", str(config)] if config is not None else ["--connect", hub]
    return [sys.executable, "-m", f"services.{name}", *where, *extra]


def router_child(listen: Sequence[str], connect: Sequence[str] = (), *, config: Path | None = None,
                 log_file: IO | None = None) -> Child:
    """The router process: ``listen``/``connect`` endpoints, or a config file (TLS, access rules)."""
    argv = [sys.executable, "-m", "services.router", "--parent", str(os.getpid())]
    argv += ["--config", str(config)] if config is not None else [a for e in listen for a in ("--listen", e)]
    argv += [a for e in connect for a in ("--connect", e)]
    return Child("router", argv, log_file)


@dataclass
class Supervisor:
    """Router and service children; :meth:`run` blocks until :attr:`stop` is set.

    Parameters
    ----------
    children : the service children (started after the router accepts connections)
    listen : endpoints of the router (the first is the hub the children connect to)
    connect : remote routers the router links to
    router : the router child (default :func:`router_child` on ``listen``/``connect``)
    status : session options of the supervisor's own ``pft/supervisor/{id}`` queryable (default: a client
        of the hub)
    grace_s : seconds a child gets between SIGTERM and SIGKILL
    """

    children: list[Child]
    listen: tuple[str, ...] = (HUB,)
    connect: tuple[str, ...] = ()
    router: Child | None = field(default=None)
    status: ZenohOptions | None = None
    grace_s: float = 5.0
    stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        if self.router is None:
            self.router = router_child(self.listen, self.connect)
        self._session = None
        self._queryable = None
        self._lock = threading.Lock()
        self.id = f"up-{os.getpid()}"

    @property
    def processes(self) -> list[Child]:
        """The router first, then the services."""
        return [self.router, *self.children]

    def start(self) -> None:
        """Start the router, wait until it accepts connections (RuntimeError naming its last error if not),
        then the services and the status queryable."""
        self._spawn(self.router)
        wait_listening(self.listen[0], ROUTER_START_S, self.router)
        log.info("router listening on %s", ", ".join(self.listen))
        for child in self.children:
            self._spawn(child)
        options = self.status or ZenohOptions(mode="client", connect=(self.listen[0],))
        self._session = open_session(options)
        self._queryable = self._session.declare_queryable(keys.supervisor_key(self.id), self._on_query)

    def supervision(self) -> schema.Supervision:
        now = time.monotonic()
        return schema.Supervision(self.id, os.getpid(), tuple(c.status(now) for c in self.processes))

    def _on_query(self, query) -> None:
        reply(query, keys.supervisor_key(self.id), schema.encode(self.supervision()))

    def _spawn(self, child: Child, spare: bool = False) -> None:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env[PARENT_ENV] = str(os.getpid())
        # small matrix work per message: BLAS thread pools would only spin on the cores the other processes need
        for var in BLAS_THREAD_VARS:
            env.setdefault(var, "1")
        if spare:
            env[STANDBY_ENV] = "1"
        out = child.log_file
        # A session of its own: Ctrl-C reaches only the supervisor, which stops the children in order.
        process = subprocess.Popen(child.argv, env=env, stdout=out, stderr=subprocess.STDOUT if out else None,
                                   stdin=subprocess.PIPE if spare else None, start_new_session=True)
        if spare:
            child.spare = process
            log.info("started a spare %s (pid %d)", child.name, process.pid)
            return
        child.process, child.started = process, time.monotonic()
        log.info("started %s (pid %d)", child.name, process.pid)

    def poll(self) -> None:
        """Restart children that exited (after their backoff); nothing once shutdown has begun."""
        with self._lock:
            if not self.stop.is_set():
                self._poll()

    def _poll(self) -> None:
        now = time.monotonic()
        for child in self.processes:
            proc = child.process
            if child.spare is not None and child.spare.poll() is not None:
                log.warning("spare %s (pid %d) exited with %d", child.name, child.spare.pid, child.spare.returncode)
                child.spare = None
            if proc is not None and proc.poll() is None:
                if now - child.started > STABLE_S:
                    child.backoff = 0.0
                if child.standby and child.spare is None and now - child.started > SPARE_DELAY_S:
                    self._spawn(child, spare=True)
                continue
            if proc is not None:
                child.last_error = exit_reason(child, proc.returncode)
                log.warning("%s (pid %d) %s; restarting in %.1f s", child.name, proc.pid, child.last_error,
                            child.backoff)
                child.process = None
                child.next_start = now + child.backoff
                child.backoff = min(max(child.backoff * 2, BACKOFF_S), MAX_BACKOFF_S)
            elif now >= child.next_start:
                child.restarts += 1
                if not _hand_over(child, now):
                    self._spawn(child)

    def run(self, period_s: float = POLL_S) -> None:
        while not self.stop.wait(period_s):
            self.poll()

    def shutdown(self) -> None:
        """Stop every service (SIGTERM, then SIGKILL after the grace period), then the router."""
        with self._lock:   # a poll in the run thread cannot spawn a child after this point
            self.stop.set()
        if self._session is not None:
            self._queryable.undeclare()
            self._session.close()
            self._session = None
        _terminate([p for c in self.children for p in (c.process, c.spare)], self.grace_s)
        _terminate([self.router.process], self.grace_s)
        log.info("all services stopped")


def _hand_over(child: Child, now: float) -> bool:
    """Make ``child``'s spare the running process (False: it has none ready)."""
    spare, child.spare = child.spare, None
    if spare is None:
        return False
    try:
        spare.stdin.write(b"start\n")
        spare.stdin.close()
    except OSError:   # it died since the last poll
        spare.kill()
        return False
    child.process, child.started = spare, now
    log.info("started %s from its spare (pid %d)", child.name, spare.pid)
    return True


def await_turn() -> None:
    """In a spare (:data:`STANDBY_ENV` set), block until the supervisor hands over; exit if it is gone.

    Call it once the service's imports and warm-up are done and before it opens its session."""
    if not os.environ.get(STANDBY_ENV):
        return
    log.debug("spare: waiting for the supervisor to hand over")   # not a last line to report as an error
    if not sys.stdin.buffer.readline():
        raise SystemExit(0)   # the supervisor closed the pipe without handing over (it stopped)
    log.info("spare: taking over")


def _terminate(procs: Sequence[subprocess.Popen | None], grace_s: float) -> None:
    live = [p for p in procs if p is not None and p.poll() is None]
    for proc in live:
        proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for proc in live:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("pid %d ignored SIGTERM; killing it", proc.pid)
            proc.kill()
            proc.wait()


def wait_listening(endpoint: str, timeout: float, child: Child | None = None) -> None:
    """Block until ``tcp/host:port`` (or ``tls/...``) accepts TCP connections; RuntimeError after ``timeout``
    or when ``child`` exits first (with its exit reason)."""
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=0.2).close()
            return
        except OSError:
            pass
        if child is not None and child.process is not None and child.process.poll() is not None:
            raise RuntimeError(f"{child.name} exited: {exit_reason(child, child.process.returncode)}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"nothing accepts connections on {endpoint} after {timeout:g} s")
        time.sleep(0.02)


def default_children(hub: str, data_dir: Path, *, library_args: Sequence[str] = (),
                     learner_args: Sequence[str] = (), recognizer_args: Sequence[str] = (),
                     executor_args: Sequence[str] = (), log_dir: Path | None = None, tls: Path | None = None,
                     recognizers: int = 1) -> list[Child]:
    """library (SQLite under ``data_dir``), learner, ``recognizers`` recognizers (sharing the robots,
    :mod:`services.pool`; one alone has a spare) and the executor connected to ``hub``; with ``tls`` (a
    :mod:`services.certs` directory) each is a client with ``tls/{role}.json5``."""
    if recognizers < 1:
        raise ValueError(f"recognizers: expected at least 1, got {recognizers}")
    specs = [("library", "library", ["--db", str(data_dir / DEFAULT_DB.name), *library_args]),
             ("learner", "learner", list(learner_args))]
    specs += [("recognizer" + (f"-{i + 1}" if i else ""), "recognizer", list(recognizer_args))
              for i in range(recognizers)]
    specs.append(("executor", "executor", list(executor_args)))
    children = []
    for name, role, extra in specs:
        log_file = open(log_dir / f"{name}.log", "ab") if log_dir is not None else None
        config = tls / f"{role}.json5" if tls is not None else None
        # a lone recognizer keeps a spare: no other one would take its robots while it restarts
        children.append(Child(name, service_argv(role, hub, extra, config=config), log_file,
                              standby=role == "recognizer" and recognizers == 1))
    return children
