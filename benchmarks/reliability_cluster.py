"""The process-level probes of `pft bench reliability`: kill -9 of the recognizer and of the router, failover
between recognizers that share robots, the access rules under mTLS (the soak: :mod:`benchmarks.reliability_soak`).

Every probe runs real processes on loopback (:class:`services.harness.LocalCluster`, or ``pft up --tls`` for
the access probe) and robots published from this process, each a world2d demonstration looped at ``rate``
Hz with ``seq`` and ``t`` counting on. Recognizers run automatic episodes with a rest time no stream reaches,
so once a robot moves its episode runs to the end of the probe and every sample after that is owed an answer.

kill_recognizer / kill_router
    ``resume_s``: from the kill -9 to the first likelihoods of a sample sent after it (the supervisor
    restarts the process; the worst robot); ``resume_task_s``: to the first naming the task (a restarted
    recognizer answers "unknown" until its library is loaded). A lone recognizer is killed once its spare
    (:mod:`services.supervisor`) is up and idle, as it is in a deployment that has run a few seconds.
failover
    ``recognizers`` recognizers (``--id rec0`` …) share ``robots`` robots; the owner of the most robots is
    killed. ``moved_within_s``: kill → first answer of each of its robots (the worst);
    ``unanswered_samples_after_move``: samples of every robot, sent after its first answer following the
    kill, that got none.
soak
    see :mod:`benchmarks.reliability_soak`.
acl
    see :func:`acl`.
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from benchmarks.services import _templates, resample

REST = ("--rest", "1e9")   # automatic episodes that never end by stillness
TASK = "left"              # the one task of the probes' library
_TASK_FIELD = f'"{TASK}":'.encode()
SETTLE_S = 1.0             # answers still in flight when a probe stops publishing
DRAIN_S = 10.0             # at most this long for the answers a recognizer that fell behind still owes


def _trajectory(rate: float):
    from pft.datasets import world2d
    return resample(world2d.generate("left", 1, rng=7)[0], rate=rate)


def store_task(session) -> None:
    from pft import TaskLibrary
    from pft.datasets import world2d
    from services import client
    from services.library import task_message
    entry = TaskLibrary().learn_activity(TASK, world2d.generate(TASK, 4, rng=0), n_envs=3, rng=0)
    client.store_task(session, task_message(entry))


class Streams:
    """``robots`` publishing from a thread of this process at ``rate`` Hz; send and answer times per sample.

    ``sent[j, k]`` and ``recv[j, k]`` are ``time.perf_counter()`` of robot ``j``'s sample ``k`` (NaN: not
    yet); ``known[j, k]``: of an answer with the library's task in it (not the "unknown" alone of a recognizer
    whose library is not loaded yet); a second answer to a sample is counted in :attr:`duplicates`.
    """

    def __init__(self, session, robots: Sequence[str], rate: float, max_s: float) -> None:
        from services import keys
        from services.harness import wait_matching
        from services.session import declare_publisher
        self.robots, self.rate = list(robots), float(rate)
        self._templates = _templates(_trajectory(rate))
        n = int(max_s * rate) + 1
        self.sent = np.full((len(robots), n), np.nan)
        self.recv = np.full((len(robots), n), np.nan)
        self.known = np.full((len(robots), n), np.nan)
        self.duplicates = 0
        self.k = 0
        self._row = {r: j for j, r in enumerate(self.robots)}
        self._pubs = [declare_publisher(session, keys.state_key(r)) for r in self.robots]   # as drivers do
        for pub in self._pubs:
            wait_matching(pub)
        # Zenoh's thread only queues the answers (no GIL): a Python callback there, waiting for the GIL behind
        # the publishing thread, backs up the router's queue to this session until it drops answers
        import zenoh
        self._sub = session.declare_subscriber(keys.likelihoods_key(keys.ANY), zenoh.handlers.FifoChannel(1 << 20))
        self._answers = threading.Thread(target=self._drain, name="answers", daemon=True)
        self._answers.start()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="robots", daemon=True)

    def _drain(self) -> None:
        for sample in self._sub:
            self._on_answer(sample)

    def _on_answer(self, sample) -> None:
        now = time.perf_counter()
        data = sample.payload.to_bytes()
        j = self._row.get(str(sample.key_expr).split("/")[2])
        i = data.find(b'"seq":') + 6
        k = int(data[i:data.find(b",", i)])
        if j is None or k >= self.recv.shape[1]:
            return
        if np.isnan(self.recv[j, k]):
            self.recv[j, k] = now
        else:
            self.duplicates += 1
        if np.isnan(self.known[j, k]) and _TASK_FIELD in data:
            self.known[j, k] = now

    def _run(self) -> None:
        period, start = 1.0 / self.rate, time.perf_counter()
        for k in range(self.sent.shape[1]):
            delay = start + k * period - time.perf_counter()
            if delay > 0 and self._stop.wait(delay):
                break
            if self._stop.is_set():
                break
            body = self._templates[k % len(self._templates)]
            for j, (robot, pub) in enumerate(zip(self.robots, self._pubs)):
                self.sent[j, k] = time.perf_counter()
                pub.put((body % (robot, k, k * period)).encode())
            self.k = k

    def start(self) -> "Streams":
        self._thread.start()
        return self

    def stop(self, drain_s: float = 0.0) -> None:
        """Stop publishing; wait :data:`SETTLE_S` for answers in flight, or with ``drain_s`` until none came
        for :data:`SETTLE_S` (at most ``drain_s``: a recognizer that fell behind answers its queue late)."""
        self._stop.set()
        self._thread.join()
        deadline = time.perf_counter() + drain_s
        while True:
            time.sleep(SETTLE_S)
            last = np.nanmax(self.recv) if np.isfinite(self.recv).any() else 0.0
            if time.perf_counter() - last >= SETTLE_S or time.perf_counter() >= deadline:
                break
        self._sub.undeclare()   # ends _drain
        self._answers.join(timeout=5.0)
        for pub in self._pubs:
            pub.undeclare()

    def wait_answered(self, timeout: float = 30.0) -> None:
        """Block until every robot has had an answer (its episode runs)."""
        deadline = time.monotonic() + timeout
        while not np.isfinite(self.recv).any(axis=1).all():
            if time.monotonic() > deadline:
                missing = [r for r, ok in zip(self.robots, np.isfinite(self.recv).any(axis=1)) if not ok]
                raise TimeoutError(f"robots {missing} got no likelihoods within {timeout:g} s")
            time.sleep(0.05)

    def resume_s(self, after: float, rows: Sequence[int] | None = None, known: bool = False) -> float | None:
        """Seconds from ``after`` to the first answer (``known``: naming the task) of a sample sent after it (the
        worst of ``rows``, rounded to ms); None when a robot got none before the probe stopped."""
        rows = range(len(self.robots)) if rows is None else rows
        recv = self.known if known else self.recv
        worst = 0.0
        for j in rows:
            got = np.flatnonzero((self.sent[j] > after) & np.isfinite(recv[j]))
            if not got.size:
                return None
            worst = max(worst, float(recv[j, got[0]] - after))
        return round(worst, 3)

    def unanswered(self, after: float) -> int:
        """Samples sent after each robot's first answer following ``after`` that got no answer."""
        return sum(self.unanswered_by_robot(after).values())

    def unanswered_by_robot(self, after: float) -> dict[str, int]:
        """:meth:`unanswered` per robot, the robots with none left out (what a failed probe prints)."""
        counts = {}
        for j, robot in enumerate(self.robots):
            got = np.flatnonzero((self.sent[j] > after) & np.isfinite(self.recv[j]))
            if got.size:
                missing = int((np.isfinite(self.sent[j, got[0]:]) & np.isnan(self.recv[j, got[0]:])).sum())
                if missing:
                    counts[robot] = missing
        return counts


def probe_cluster(tmp: Path, recognizers: Sequence[Sequence[str]] = ((),)):
    """Library + one recognizer per argument list (``--rest`` beyond any probe), under a supervisor; a lone
    recognizer has its spare, as under ``pft up --recognizers 1``."""
    from services.harness import LocalCluster
    from services.supervisor import Child, service_argv
    cluster = LocalCluster(tmp, services=("library",))
    for i, extra in enumerate(recognizers):
        log = open(cluster.tmp / "logs" / f"recognizer{i}.log", "ab")
        cluster.children.append(Child("recognizer", service_argv("recognizer", cluster.hub, [*REST, *extra]), log,
                                      standby=len(recognizers) == 1))
    return cluster


def _cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])   # utime + stime


def wait_spare(child, timeout: float = 60.0) -> None:
    """Block until ``child``'s spare is up and idle (its imports done, waiting for the hand-over)."""
    from services.harness import wait_until
    wait_until(lambda: child.spare is not None, timeout, f"{child.name}'s spare")
    deadline = time.monotonic() + timeout
    while True:
        ticks = _cpu_ticks(child.spare.pid)
        time.sleep(0.3)
        if _cpu_ticks(child.spare.pid) == ticks:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"{child.name}'s spare still busy after {timeout:g} s")


def _kill(child) -> float:
    """kill -9 ``child``'s process; returns the perf_counter() of the kill."""
    at = time.perf_counter()
    child.process.kill()
    return at


def kill_probe(target: str, *, recognizers: int = 1, robots: int = 2, rate: float = 100.0, before_s: float = 2.0,
               after_s: float = 5.0, tmp: str | Path | None = None) -> dict:
    """kill -9 of ``target`` (``recognizer``: the first of ``recognizers``, or ``router``) under load."""
    ids = [("--id", f"rec{i}") for i in range(recognizers)]
    with tempfile.TemporaryDirectory() as scratch, probe_cluster(Path(tmp or scratch), ids) as cluster:
        store_task(cluster.session)
        cluster.wait_tasks(1)
        streams = Streams(cluster.session, [f"k{i}" for i in range(robots)], rate, before_s + after_s + 30).start()
        streams.wait_answered()
        time.sleep(before_s)
        victim = cluster.supervisor.router if target == "router" else cluster.child("recognizer")
        if victim.standby:
            wait_spare(victim)
        at = _kill(victim)
        time.sleep(after_s)
        streams.stop(drain_s=DRAIN_S)
        return {"resume_s": streams.resume_s(at), "resume_task_s": streams.resume_s(at, known=True),
                "recognizers": recognizers, "spare": victim.standby,
                "restarts": victim.restarts, "unanswered_after_resume": streams.unanswered(at),
                "unanswered_by_robot": streams.unanswered_by_robot(at)}


def kill_recognizer(**kw) -> dict:
    """The recognizer killed: restarted alone (``recognizers=1``), or its robots taken by the others."""
    return kill_probe("recognizer", **kw)


def kill_router(**kw) -> dict:
    return kill_probe("router", **kw)


def wait_pool(session, n: int, timeout: float = 30.0) -> list[str]:
    """Block until ``n`` recognizers have joined the pool; their ids."""
    from services import keys
    from services.pool import POOL
    deadline = time.monotonic() + timeout
    while True:
        ids = sorted(keys.pool_from_key(r.ok.key_expr) for r in
                     session.liveliness().get(keys.pool_key(POOL, keys.ANY), timeout=2.0) if r.ok is not None)
        if len(ids) >= n:
            return ids
        if time.monotonic() > deadline:
            raise TimeoutError(f"{len(ids)} of {n} recognizers joined the pool within {timeout:g} s")
        time.sleep(0.1)


def failover(*, recognizers: int = 3, robots: int = 10, rate: float = 100.0, before_s: float = 2.0,
             after_s: float = 5.0, explicit: bool = False, tmp: str | Path | None = None) -> dict:
    """``recognizers`` share ``robots``; the one serving the most is killed -9 (see the module docstring).
    ``explicit``: the recognizers run ``--no-auto`` and every robot's episode is started by a command."""
    from collections import Counter

    from services.assignment import assign
    names = [f"f{i}" for i in range(robots)]
    ids = [f"rec{i}" for i in range(recognizers)]
    with tempfile.TemporaryDirectory() as scratch, \
            probe_cluster(Path(tmp or scratch), [("--id", i, *(("--no-auto",) if explicit else ())) for i in ids]) \
            as cluster:
        store_task(cluster.session)
        cluster.wait_tasks(1)
        wait_pool(cluster.session, recognizers)
        owners = assign(names, ids)
        victim_id = Counter(owners.values()).most_common(1)[0][0]
        victim = cluster.children[1 + ids.index(victim_id)]
        streams = Streams(cluster.session, names, rate, before_s + after_s + 30).start()
        for robot in names if explicit else ():
            cluster.episode(robot, "start")
        streams.wait_answered()
        time.sleep(before_s)
        at = _kill(victim)
        time.sleep(after_s)
        streams.stop(drain_s=DRAIN_S)
        moved = [j for j, r in enumerate(names) if owners[r] == victim_id]
        return {"recognizers": recognizers, "robots": robots, "explicit_episodes": explicit, "moved": len(moved),
                "moved_within_s": streams.resume_s(at, moved),
                "unanswered_samples_after_move": streams.unanswered(at),
                "unanswered_by_robot": streams.unanswered_by_robot(at), "duplicates": streams.duplicates}


def _open(path: Path, timeout: float = 15.0):
    """A session from a client config file, retried while the router is still coming up."""
    import zenoh
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(zenoh.Config.from_file(str(path)))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _heard(session, key: str, act, wait_s: float = 1.0) -> list:
    """Payloads arriving on ``key`` (as seen by ``session``) while ``act()`` runs and ``wait_s`` after."""
    got: list = []
    sub = session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    time.sleep(0.5)
    act()
    time.sleep(wait_s)
    sub.undeclare()
    return got


def _refused(call) -> bool:
    from services import client
    try:
        call()
    except client.ServiceError:
        return True
    return False


class SecureDeployment:
    """``pft up --tls`` (certificates of :func:`services.certs.create` for robots wam1 and wam2) plus sessions
    of this process as ``operator``, ``viewer``, ``driver.wam1`` and ``mallory`` (signed by the same CA, a
    name the rules do not list)."""

    ROLES = ("operator", "viewer", "driver.wam1", "mallory")

    def __init__(self, tmp: Path) -> None:
        import shutil
        import subprocess
        import sys

        from services import access, certs
        from services.harness import free_port
        self.tmp, self.certs, rogue = tmp, tmp / "certs", tmp / "rogue"
        certs.create(self.certs, ["wam1", "wam2"])
        rogue.mkdir()
        for name in ("ca.pem", "ca.key"):
            shutil.copy(self.certs / name, rogue / name)
        certs.make_cert(rogue, "mallory")
        port = free_port()
        self.hub = f"tls/localhost:{port}"
        (rogue / "mallory.json5").write_text(json.dumps(access.client_config(rogue, "mallory", [self.hub])))
        self.process = subprocess.Popen(
            [sys.executable, "-m", "pft_cli.main", "up", "--tls", str(self.certs), "--hub", f"tcp/127.0.0.1:{port}",
             "--data", str(tmp), "--logs", str(tmp / "logs"), "--recognizers", "1", "--rest", "1e9"],
            stdout=open(tmp / "up.log", "wb"), stderr=subprocess.STDOUT)
        self.sessions = {}
        for role in self.ROLES:
            folder = rogue if role == "mallory" else self.certs
            self.sessions[role] = _open(folder / f"{role}.json5")

    def close(self) -> None:
        from services.harness import stop_processes
        for s in self.sessions.values():
            s.close()
        stop_processes([self.process], grace_s=10.0)

    def __enter__(self) -> "SecureDeployment":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _drive(session, robot: str, n: int = 50, rate: float = 100.0) -> None:
    """``n`` moving state samples of ``robot`` from ``session``."""
    from services import keys
    templates = _templates(_trajectory(rate))
    for k in range(n):
        session.put(keys.state_key(robot), (templates[k % len(templates)] % (robot, k, k / rate)).encode())
        time.sleep(1.0 / rate)


def _forged(robot: str) -> bytes:
    from services import schema
    return schema.encode(schema.LikelihoodsMessage(robot, 999, 0, 0.0, {"forged": 0.0}, "forged", {}, {}, 0.0))


def acl_probes(dep: SecureDeployment) -> dict:
    """Each refusal the access rules owe, and the legitimate flows beside them (see :func:`acl`)."""
    import msgspec

    from services import client, keys
    from services.library import task_message
    op, viewer, driver, mallory = (dep.sessions[r] for r in SecureDeployment.ROLES)
    for service in ("library", "learner", "recognizer"):
        client.wait_for(op, service, timeout=30)
    store_task(op)                                  # the operator may write the library
    rogue = msgspec.structs.replace(task_message(client.get_entries(op, timeout=5.0)[0]), label="mallory")
    mallory_refused = _refused(lambda: client.store_task(mallory, rogue, timeout=2.0))
    mallory.put(keys.task_key("mallory"), b'{"v": 1, "label": "mallory"}')
    viewer_write_refused = _refused(lambda: client.store_task(viewer, rogue, timeout=2.0))
    time.sleep(0.5)
    labels = [t.label for t in client.list_tasks(viewer)]  # the viewer may read it
    answers = _heard(op, keys.likelihoods_key("wam1"), lambda: _drive(driver, "wam1"))
    forged = _heard(op, keys.likelihoods_key("wam1"), lambda: viewer.put(keys.likelihoods_key("wam1"), _forged("wam1")))
    other = _heard(op, keys.robot_key("wam2", "**"), lambda: _drive(driver, "wam2", n=10))
    driver_forged = _heard(op, keys.likelihoods_key("wam1"),
                           lambda: driver.put(keys.likelihoods_key("wam1"), _forged("wam1")))
    stats = client.stats(op, "recognizer")
    return {"unlisted_cn_write_refused": mallory_refused and labels == ["left"],
            "viewer_forge_refused": not any(b'"forged"' in m for m in forged) and viewer_write_refused,
            "driver_other_robot_refused": not other and not any(b'"forged"' in m for m in driver_forged),
            "legitimate_flows": bool(answers) and labels == ["left"] and bool(stats),
            "wam1_likelihoods": len(answers), "library_labels": labels}


def acl(tmp: str | Path | None = None) -> dict:
    """``pft up --tls``: an unlisted CN's library write, a viewer's forged likelihoods (and library write), a
    driver's state of another robot (and its forged likelihoods) are all refused, while the operator's write,
    wam1's driver, the recognizer's answers and the viewer's reads work (``legitimate_flows``)."""
    with tempfile.TemporaryDirectory() as scratch, SecureDeployment(Path(tmp or scratch)) as dep:
        return acl_probes(dep)
