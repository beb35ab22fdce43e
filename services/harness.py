"""A throw-away local deployment for tests and benchmarks: router + service subprocesses on free ports.

>>> with LocalCluster(tmp_dir) as cluster:          # doctest: +SKIP
...     client.learn_activity(cluster.session, request)
...     cluster.publish_states("r1", traj)

Everything runs for real: the :class:`~services.supervisor.Supervisor`
(router on a free loopback port, children restarted when they crash) and a
client-mode session for the caller. Logs go to ``{tmp}/logs/<service>.log``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import zenoh

from pft import Trajectory

from . import client, keys, schema
from .session import ZenohOptions, declare_publisher, open_session
from .supervisor import Child, Supervisor, service_argv

SERVICES = ("library", "learner", "recognizer")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A TCP (or, with ``kind=socket.SOCK_DGRAM``, UDP) port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_processes(procs: Sequence["subprocess.Popen"], grace_s: float = 5.0) -> None:
    """SIGTERM every process, then SIGKILL those still running after ``grace_s`` seconds."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def spawn_pft(log_dir: Path, name: str, *args: str, stdout: int | None = None) -> subprocess.Popen:
    """``pft -v *args`` as a child process, its output (or only stderr with ``stdout``) in ``log_dir/name.log``."""
    log = open(Path(log_dir) / f"{name}.log", "wb")
    return subprocess.Popen([sys.executable, "-m", "pft_cli.main", "-v", *args], stdout=stdout or log, stderr=log)


def wait_until(cond: Callable[[], object], timeout: float, what: str, poll_s: float = 0.02) -> None:
    """Poll ``cond`` until it is true; TimeoutError naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(poll_s)
    raise TimeoutError(f"timed out waiting for {what}")


def wait_matching(publisher: zenoh.Publisher, timeout: float = 5.0) -> bool:
    """Wait until ``publisher`` has a matching subscriber (routes are in place)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        # A MatchingStatus object itself is always truthy; its .matching field is the answer.
        if publisher.matching_status.matching:
            return True
        time.sleep(0.02)
    return False


class LocalCluster:
    """Router + services as subprocesses, plus a client session (:attr:`session`).

    Parameters
    ----------
    tmp : directory for the SQLite file and logs
    services : which services to start
    recognizer_args, library_args, executor_args : extra command-line flags of those services
    """

    def __init__(self, tmp: str | Path, services: Sequence[str] = SERVICES, *,
                 recognizer_args: Sequence[str] = ("--no-auto",), library_args: Sequence[str] = (),
                 executor_args: Sequence[str] = (),
                 grace_s: float = 3.0) -> None:
        self.tmp = Path(tmp)
        self.hub = f"tcp/127.0.0.1:{free_port()}"
        logs = self.tmp / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        extra = {"library": ["--db", str(self.tmp / "library.sqlite"), *library_args],
                 "recognizer": list(recognizer_args), "learner": [], "executor": list(executor_args)}
        self.children = [Child(name, service_argv(name, self.hub, extra[name]), open(logs / f"{name}.log", "ab"))
                         for name in services]
        self.supervisor = Supervisor(self.children, listen=(self.hub,), grace_s=grace_s)
        self.session: zenoh.Session | None = None
        self._thread: threading.Thread | None = None

    def start(self, timeout: float = 20.0) -> "LocalCluster":
        self.supervisor.start()
        self._thread = threading.Thread(target=self.supervisor.run, name="supervisor", daemon=True)
        self._thread.start()
        self.session = open_session(ZenohOptions(mode="client", connect=(self.hub,)))
        for child in self.children:
            client.wait_for(self.session, child.name, timeout=timeout)
        return self

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    def stats(self, service: str) -> dict:
        """Counters of the (single) running instance of ``service``; {} if it does not answer."""
        docs = client.stats(self.session, service, timeout=2.0)
        return docs[0]["counters"] if docs else {}

    def wait_counter(self, service: str, name: str, at_least: int, timeout: float = 10.0) -> int:
        """Poll a service counter until it reaches ``at_least``; returns its last value."""
        deadline = time.monotonic() + timeout
        value = 0
        while time.monotonic() < deadline:
            value = self.stats(service).get(name, 0)
            if value >= at_least:
                break
            time.sleep(0.05)
        return value

    def wait_tasks(self, n: int, timeout: float = 20.0) -> None:
        """Wait until the recognizer has loaded a library of ``n`` tasks and no reload is pending."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            before = self.stats("recognizer")
            if before.get("tasks") == n:
                time.sleep(0.3)
                if self.stats("recognizer").get("reloads") == before.get("reloads"):
                    return
            time.sleep(0.05)
        raise TimeoutError(f"the recognizer did not load {n} tasks within {timeout:g} s")

    def publisher(self, robot: str) -> zenoh.Publisher:
        """A state publisher of ``robot`` whose route to the recognizer is established."""
        pub = declare_publisher(self.session, keys.state_key(robot))
        wait_matching(pub)
        return pub

    def episode(self, robot: str, command: str) -> None:
        pub = declare_publisher(self.session, keys.episode_key(robot))
        wait_matching(pub)
        pub.put(schema.encode(schema.EpisodeMessage(robot=robot, command=command)))
        pub.undeclare()

    def publish_states(self, robot: str, traj: Trajectory, *, period_s: float = 0.0,
                       publisher: zenoh.Publisher | None = None, seq0: int = 0) -> int:
        """Publish every sample of ``traj`` as ``robot``'s state; returns the number sent."""
        pub = publisher or self.publisher(robot)
        for i in range(traj.n_steps):
            state = traj.state(i)
            msg = schema.StateMessage.from_state(robot, seq0 + i, state, orientation=traj.has_orientation)
            pub.put(schema.encode(msg))
            if period_s:
                time.sleep(period_s)
        if publisher is None:
            pub.undeclare()
        return traj.n_steps

    def stop(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None
        self.supervisor.shutdown()
        if self._thread is not None:
            self._thread.join(5.0)
        for child in self.children:
            if child.log_file is not None:
                child.log_file.close()

    def __enter__(self) -> "LocalCluster":
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc) -> None:
        self.stop()


class Collector:
    """Subscribes ``pft/robots/{robot}/likelihoods`` and keeps every decoded message."""

    def __init__(self, session: zenoh.Session, robot: str = "*") -> None:
        self.messages: list[schema.LikelihoodsMessage] = []
        self.errors: list[str] = []
        self._cond = threading.Condition()
        key = keys.likelihoods_key(keys.ANY) if robot == "*" else keys.likelihoods_key(robot)
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = schema.decode(sample.payload.to_bytes(), schema.LikelihoodsMessage)
        except schema.PayloadError as exc:
            self.errors.append(str(exc))
            return
        with self._cond:
            self.messages.append(msg)
            self._cond.notify_all()

    def wait(self, n: int, timeout: float = 10.0) -> list[schema.LikelihoodsMessage]:
        """Wait until ``n`` messages arrived (or ``timeout``); returns all so far."""
        with self._cond:
            self._cond.wait_for(lambda: len(self.messages) >= n, timeout)
            return list(self.messages)

    def close(self) -> None:
        self._sub.undeclare()
