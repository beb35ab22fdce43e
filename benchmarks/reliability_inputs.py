"""Probes of bounded inputs and integrity (issue 15) against real processes on loopback.

Each probe starts its own :class:`services.harness.LocalCluster` (router, services as subprocesses,
the recognizer with explicit episodes) in a temporary directory and returns the dict of its key in
``pft bench reliability``'s JSON:

fuzz
    ``n`` malformed payloads spread over every endpoint that takes one (state, episode, library
    change notice, task put, library write and read queries, learn and learn-plan queries): random
    bytes, truncated and deeply nested JSON, oversized payloads, wrong types, numbers out of range.
    ``rejected_counted`` is the rise of the services' rejection counters (``bad_*``, ``*_too_large``,
    ``*_too_deep``); ``accepted_invalid`` the queries answered ok plus states taken in; ``tracebacks``
    the tracebacks in the services' logs; a valid robot's cost around it (:func:`_valid_cost`).
bomb
    a task write whose entry npz unpacks to 1 GiB; the library's peak RSS (VmHWM) rise.
poison
    an episode with one sample at the coordinate limit and one beyond it; likelihood messages after
    them holding a null.
robot_flood
    valid states of 5,000 robot names nobody runs; robots tracked after, a valid robot's cost around it.
kill_library
    acknowledged writes while the library is killed with SIGKILL (and restarted by the supervisor);
    acknowledged tasks missing afterwards.
corruption
    a library file damaged three ways (random pages, truncated, one entry blob); whether the library
    served anything from it and whether it reported the damage (exit code and stderr line).

"Valid p99 unchanged" is judged on ``valid_cpu_us_before``/``after``: the CPU time of the recognizer's
states thread (its ``states_cpu_us`` counter) per state sample, the median of ``VALID_RUNS`` episodes.
That is what a probe could have made worse (state kept, caches grown, warnings logged), and it does not
depend on how much of the shared cores the other processes leave. The end-to-end p99
(``valid_p99_s_before``/``after``, reported beside it) does: on a machine shared with other work, two of
its runs with no probe in between differ by more than the 20 % it is meant to resolve.
``valid_cost_ratio`` is after over before, and ``valid_p99_ratio`` the same for the end-to-end p99 (each
p99 the median of ``VALID_RUNS`` episodes), both printed: the issue's figure is the second, the first
says whether a miss of it was the probe's doing.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import Iterator

import numpy as np

from benchmarks.services import learn_library, resample, stream

ENDPOINTS = ("state", "episode", "changed", "task_put", "library_write", "library_read", "learn", "learn_plan")
VALID_RATE_HZ = 200.0
VALID_DURATION_S = 4.0
VALID_RUNS = 5


def _cluster(tmp: Path, services=("library", "learner", "recognizer"), recognizer_args=("--no-auto",)):
    from services.harness import LocalCluster
    return LocalCluster(tmp, services, recognizer_args=recognizer_args)   # started by its ``with``


def _valid_traj():
    from pft.datasets import world2d
    return resample(world2d.generate("to_bin", 1, rng=5)[0], rate=VALID_RATE_HZ)


def _valid_cost(cluster, robot: str = "valid", *, warm_up: bool = False, runs: int = VALID_RUNS) -> dict:
    """A valid robot's state → likelihoods p99 (s) and the recognizer's CPU per state sample (µs, its states
    thread's), each the median over ``runs`` episodes; ``warm_up`` runs one short episode first (the robot's
    first declares its publishers)."""
    if warm_up:
        stream(cluster, [robot], _valid_traj(), duration=1.0, rate=VALID_RATE_HZ, idle_s=0.3)
    p99, cpu = [], []
    for _ in range(runs):
        before = cluster.stats("recognizer")
        p99.append(stream(cluster, [robot], _valid_traj(), duration=VALID_DURATION_S, rate=VALID_RATE_HZ,
                          idle_s=0.3)["p99_s"])
        after = cluster.stats("recognizer")
        cpu.append((after.get("states_cpu_us", 0) - before.get("states_cpu_us", 0))
                   / max(1, after.get("states", 0) - before.get("states", 0)))
    return {"p99_s": float(np.median(p99)), "cpu_us": round(float(np.median(cpu)), 1)}


def _cost_figures(before: dict, after: dict) -> dict:
    return {"valid_p99_s_before": before["p99_s"], "valid_p99_s_after": after["p99_s"],
            "valid_cpu_us_before": before["cpu_us"], "valid_cpu_us_after": after["cpu_us"],
            "valid_cost_ratio": round(after["cpu_us"] / before["cpu_us"], 3),
            "valid_p99_ratio": round(after["p99_s"] / before["p99_s"], 3)}


def _rejections(cluster) -> int:
    """Sum of every service's rejection counters."""
    total = 0
    for service in ("library", "learner", "recognizer"):
        for name, value in cluster.stats(service).items():
            if name.startswith("bad_") or name.endswith(("_too_large", "_too_deep")):
                total += value
    return total


def _tracebacks(cluster) -> int:
    return sum(p.read_text(errors="replace").count("Traceback") for p in (cluster.tmp / "logs").glob("*.log"))


# -- malformed payloads ------------------------------------------------------------------------
def _state_doc(rng: np.random.Generator) -> dict:
    return {"v": 1, "robot": "fuzz", "seq": int(rng.integers(0, 1000)), "t": float(rng.uniform(0, 10)),
            "effector": {"p": rng.uniform(-1, 1, 2).tolist()}, "objects": {"bin": {"p": [1.0, 2.0]}}}


def _spoil(doc: dict, rng: np.random.Generator) -> bytes:
    """``doc`` made invalid one of several ways (each certainly invalid for every pft payload)."""
    raw = json.dumps(doc).encode()
    kind = int(rng.integers(0, 8))
    if kind == 0:
        return b"\xff" + rng.bytes(int(rng.integers(0, 64)))            # not UTF-8, not JSON
    if kind == 1:
        return raw[: max(1, int(rng.integers(1, len(raw))))] + b"\x00"   # truncated
    if kind == 2:
        depth = int(rng.integers(33, 50_000))
        return b'{"v":1,"t":' + b"[" * depth + b"]" * depth + b"}"     # nested too deep
    if kind == 3:
        return b'{"v":1,"pad":"' + b"x" * (1 << 20) + b'"}'           # over every small payload's bound
    if kind == 4:
        return json.dumps({**doc, "v": int(rng.integers(2, 100))}).encode()   # unknown version
    if kind == 5:
        return json.dumps(dict(doc, v="one")).encode()                 # wrong type of the tag
    if kind == 6:
        return json.dumps([doc]).encode()                               # a list, not an object
    return b'{"v":1,"t":1e400,"seq":-1,"label":5,"robot":"a/b","command":7,"demos":"x"}'


def malformed(n: int, seed: int = 0) -> Iterator[tuple[str, bytes]]:
    """``n`` (endpoint, payload) pairs, the endpoints in turn, every payload invalid there."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        endpoint = ENDPOINTS[i % len(ENDPOINTS)]
        doc = _state_doc(rng)
        if endpoint == "state" and i % 3 == 0:   # in-schema shapes with numbers out of range
            field = int(rng.integers(0, 4))
            if field == 0:
                doc["effector"]["p"] = [1e300, -1e300]
            elif field == 1:
                doc["t"] = -1e11
            elif field == 2:
                doc["seq"] = 10 ** 30
            else:
                doc["D"] = {"grip": 10 ** 20}
            yield endpoint, json.dumps(doc).encode()
            continue
        yield endpoint, _spoil(doc, rng)


def _send(session, endpoint: str, payload: bytes) -> bool | None:
    """Send one payload; for a query, whether it was answered ok (None: a put, no answer)."""
    from services import keys
    puts = {"state": keys.state_key("fuzz"), "episode": keys.episode_key("fuzz"),
            "changed": keys.LIBRARY_CHANGED, "task_put": keys.task_key("fuzz_task")}
    if endpoint in puts:
        session.put(puts[endpoint], payload)
        return None
    selector = {"library_write": keys.write_key("fuzz_task"), "library_read": keys.task_key("fuzz_task"),
                "learn": keys.LEARN_ACTIVITY, "learn_plan": keys.LEARN_PLAN}[endpoint]
    replies = list(session.get(selector, payload=payload, timeout=10.0))
    if not replies:
        raise RuntimeError(f"{endpoint}: a malformed query was not answered")
    return any(r.ok is not None for r in replies)


def fuzz(n: int = 10_000, *, seed: int = 0, tmp: str | Path | None = None) -> dict:
    """Send ``n`` malformed payloads over every endpoint of a running deployment (see the module docstring)."""
    with tempfile.TemporaryDirectory(dir=tmp) as d, _cluster(Path(d)) as cluster:
        learn_library(cluster.session, 2, n_demos=6, n_envs=10)
        cluster.wait_tasks(2)
        before = _valid_cost(cluster, warm_up=True)
        rejected0, states0 = _rejections(cluster), cluster.stats("recognizer").get("states", 0)
        sent = accepted = unanswered = 0
        for endpoint, payload in malformed(n, seed):
            try:
                ok = _send(cluster.session, endpoint, payload)
            except RuntimeError:
                unanswered += 1
                continue
            sent += 1
            accepted += bool(ok)
            if endpoint == "state" and sent % 500 == 0:
                time.sleep(0.05)   # let the states thread keep up: the probe counts, it does not flood
        deadline = time.monotonic() + 60.0
        while _rejections(cluster) - rejected0 < sent and time.monotonic() < deadline:
            time.sleep(0.2)
        rejected = _rejections(cluster) - rejected0
        accepted += cluster.stats("recognizer").get("states", 0) - states0
        alive = all(cluster.stats(s) for s in ("library", "learner", "recognizer")) and \
            all(c.restarts == 0 for c in cluster.children)
        return {"sent": sent + unanswered, "rejected_counted": rejected, "accepted_invalid": accepted,
                "unanswered": unanswered, "tracebacks": _tracebacks(cluster), "services_alive": alive,
                **_cost_figures(before, _valid_cost(cluster))}


# -- decompression bomb --------------------------------------------------------------------------
def bomb_bytes(unpacked: int = 1 << 30) -> bytes:
    """An npz with a pft header and one array of ``unpacked`` zero bytes (a few MB deflated)."""
    header = io.BytesIO()
    np.save(header, np.frombuffer(b'{"format": "pft-library", "version": 1, "entries": [{"label": "bomb"}]}',
                                  dtype=np.uint8))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("e0/env_keys.npy", "w", force_zip64=True) as fh:
            head = io.BytesIO()
            np.lib.format.write_array_header_1_0(head, {"descr": "|u1", "fortran_order": False, "shape": (unpacked,)})
            fh.write(head.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(unpacked >> 20):
                fh.write(chunk)
        zf.writestr("header.npy", header.getvalue())
    return out.getvalue()


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"pid {pid}: no VmHWM")


def bomb(*, unpacked: int = 1 << 30, tmp: str | Path | None = None) -> dict:
    """Write a task whose entry unpacks to ``unpacked`` bytes; whether it was refused, the library's peak RSS rise."""
    from services import client, keys
    data = bomb_bytes(unpacked)
    payload = json.dumps({"v": 1, "label": "bomb", "entry_npz_b64": base64.b64encode(data).decode()}).encode()
    with tempfile.TemporaryDirectory(dir=tmp) as d, _cluster(Path(d), ("library",)) as cluster:
        pid = cluster.child("library").pid
        before = _peak_rss_mb(pid)
        replies = list(cluster.session.get(keys.write_key("bomb"), payload=payload, timeout=60.0))
        refused = bool(replies) and all(r.ok is None for r in replies)
        peak = _peak_rss_mb(pid)
        stored = any(t.label == "bomb" for t in client.list_tasks(cluster.session))
        return {"compressed_mb": len(data) / 2 ** 20, "unpacked_mb": unpacked / 2 ** 20,
                "library_peak_rss_mb": peak - before, "rejected": refused and not stored}


# -- poisoned sample -------------------------------------------------------------------------------
def poison(*, tmp: str | Path | None = None) -> dict:
    """An episode with a sample at ±MAX_COORDINATE and one at ±1e300; null likelihoods after them."""
    from pft.sample import MAX_COORDINATE
    from services import keys, schema
    import msgspec
    traj = _valid_traj()
    with tempfile.TemporaryDirectory(dir=tmp) as d, _cluster(Path(d)) as cluster:
        learn_library(cluster.session, 2, n_demos=6, n_envs=10)
        cluster.wait_tasks(2)
        got: list[tuple[int, bytes]] = []
        sub = cluster.session.declare_subscriber(keys.likelihoods_key("poisoned"),
                                                 lambda s: got.append((0, s.payload.to_bytes())))
        pub = cluster.publisher("poisoned")
        cluster.episode("poisoned", "start")
        time.sleep(0.2)
        n, at = min(traj.n_steps, 400), 50
        for i in range(n):
            doc = msgspec.to_builtins(schema.StateMessage.from_state("poisoned", i, traj.state(i), orientation=False))
            if i == at:
                doc["effector"]["p"] = [MAX_COORDINATE, -MAX_COORDINATE]
            elif i == at + 1:
                doc["effector"]["p"] = [1e300, -1e300]   # refused: beyond the range
            pub.put(json.dumps(doc).encode())
            time.sleep(1.0 / VALID_RATE_HZ)
        deadline = time.monotonic() + 20.0
        while len(got) < n - 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        cluster.episode("poisoned", "stop")
        sub.undeclare()
        pub.undeclare()
        after = [json.loads(p) for _, p in got if json.loads(p)["seq"] >= at]
        nulls = sum(any(v is None for v in m["loglik"].values()) for m in after)
        return {"likelihoods_after": len(after), "likelihoods_null_after": nulls,
                "refused": cluster.stats("recognizer").get("bad_state", 0)}


# -- made-up robots --------------------------------------------------------------------------------
def robot_flood(n_robots: int = 5000, *, settle_s: float = 2.0, tmp: str | Path | None = None) -> dict:
    """Valid states of ``n_robots`` made-up robots; robots tracked after, a valid robot's cost before and after."""
    import msgspec

    from services import keys, schema
    traj = _valid_traj()
    with tempfile.TemporaryDirectory(dir=tmp) as d, _cluster(Path(d)) as cluster:
        learn_library(cluster.session, 2, n_demos=6, n_envs=10)
        cluster.wait_tasks(2)
        before = _valid_cost(cluster, warm_up=True)
        doc = msgspec.to_builtins(schema.StateMessage.from_state("x", 0, traj.state(0), orientation=False))
        for i in range(n_robots):
            robot = f"ghost{i}"
            cluster.session.put(keys.state_key(robot), json.dumps(dict(doc, robot=robot)).encode())
            if i % 200 == 199:
                time.sleep(0.02)
        time.sleep(settle_s)
        stats = cluster.stats("recognizer")
        return {"robots_sent": n_robots, "robots_tracked": stats.get("robots", 0),
                "robot_limit": stats.get("robot_limit", 0), **_cost_figures(before, _valid_cost(cluster))}


# -- kill -9 of the library --------------------------------------------------------------------------
def _kill_soon(cluster, delay_s: float, kills: list[int]) -> None:
    """SIGKILL the library ``delay_s`` from now (a timer thread), so that it dies in the middle of a write."""
    def kill() -> None:
        pid = cluster.child("library").pid
        if pid is not None:
            os.kill(pid, signal.SIGKILL)
            kills.append(pid)
    threading.Timer(delay_s, kill).start()


def kill_library(n_writes: int = 600, kill_every: int = 100, *, tmp: str | Path | None = None,
                 seed: int = 0) -> dict:
    """``n_writes`` writes, each retried until acknowledged; every ``kill_every`` writes the library is SIGKILLed
    a random 0–20 ms into a write (the supervisor restarts it). Acknowledged tasks missing afterwards."""
    from pft import TaskLibrary
    from pft.datasets import world2d
    from services import client
    from services.library import task_message
    entry = TaskLibrary().learn_activity("w", world2d.generate("to_bin", 5, rng=1), n_envs=5, rng=0)
    rng = np.random.default_rng(seed)
    acknowledged: dict[str, int] = {}
    kills: list[int] = []
    failed = 0
    with tempfile.TemporaryDirectory(dir=tmp) as d, _cluster(Path(d), ("library",)) as cluster:
        for i in range(n_writes):
            label, task = f"w{i}", task_message(dataclasses.replace(entry, label=f"w{i}"))
            if i and i % kill_every == 0:
                _kill_soon(cluster, float(rng.uniform(0.0, 0.02)), kills)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:   # a client retries until the restarted library acknowledges
                try:
                    acknowledged[label] = client.store_task(cluster.session, task, timeout=2.0).revision
                    break
                except client.ServiceError:
                    failed += 1    # not acknowledged: nothing promised
                    time.sleep(0.05)
        client.wait_for(cluster.session, "library", timeout=30.0)
        stored: set[str] = set()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            try:
                stored = {t.label for t in client.list_tasks(cluster.session)}
                break
            except client.ServiceError:
                time.sleep(0.5)
        return {"writes": n_writes, "acknowledged": len(acknowledged), "unacknowledged_attempts": failed,
                "missing": len(set(acknowledged) - stored), "kills": len(kills)}


# -- a damaged library file ----------------------------------------------------------------------------
def _damage(path: Path, how: str, rng: np.random.Generator) -> None:
    size = path.stat().st_size
    if how == "truncate":
        with open(path, "r+b") as fh:
            fh.truncate(size // 2)
    elif how == "pages":
        with open(path, "r+b") as fh:
            for page in rng.choice(np.arange(1, size // 4096), size=3, replace=False):
                fh.seek(int(page) * 4096)
                fh.write(rng.bytes(4096))
    else:
        db = sqlite3.connect(path)
        label, blob = db.execute("SELECT label, entry FROM tasks ORDER BY label LIMIT 1 OFFSET 3").fetchone()
        blob = bytearray(blob)
        blob[len(blob) // 2: len(blob) // 2 + 256] = rng.bytes(256)
        db.execute("UPDATE tasks SET entry = ? WHERE label = ?", (bytes(blob), label))
        db.commit()
        db.close()


def _start_on(path: Path, n_tasks: int, log: Path) -> dict:
    """Start the library on ``path``; if it serves, what it serves (every task whole, or not)."""
    from pft import TaskEntry
    from services import client
    from services.harness import free_port, stop_processes
    from services.library import EXIT_DAMAGED
    from services.session import ZenohOptions, open_session
    hub = f"tcp/127.0.0.1:{free_port()}"
    with open(log, "w+") as err:
        proc = subprocess.Popen([sys.executable, "-m", "services.library", "--db", str(path), "--listen", hub],
                                stdout=subprocess.DEVNULL, stderr=err)
        try:
            code = proc.wait(20.0)
        except subprocess.TimeoutExpired:
            code = None
        served = whole = 0
        if code is None:   # it serves: read everything back
            with open_session(ZenohOptions(mode="client", connect=(hub,))) as session:
                try:
                    summaries = client.list_tasks(session, timeout=10.0)
                    entries = client.get_entries(session, timeout=10.0, on_bad=lambda *_: None)
                except client.ServiceError:
                    summaries, entries = [], []
                served, whole = len(summaries), sum(isinstance(e, TaskEntry) for e in entries)
            stop_processes([proc])
        err.seek(0)
        last = (err.read().strip().splitlines() or [""])[-1]
    return {"exit_code": code, "reason": last, "reported": code == EXIT_DAMAGED and "damaged" in last,
            "served": served, "partial": code is None and whole < n_tasks}


def corruption(n_tasks: int = 31, *, tmp: str | Path | None = None, seed: int = 0) -> dict:
    """Damage a library file of ``n_tasks`` three ways; start the library on each (see the module docstring)."""
    from pft import TaskLibrary
    from pft.datasets import world2d
    from services.library import task_message
    from services.store import TaskStore
    entry = TaskLibrary().learn_activity("c", world2d.generate("to_bin", 5, rng=1), n_envs=5, rng=0)
    rng = np.random.default_rng(seed)
    trials = []
    with tempfile.TemporaryDirectory(dir=tmp) as d:
        for how in ("pages", "truncate", "blob"):
            path = Path(d) / f"{how}.sqlite"
            with TaskStore(path) as store:
                for i in range(n_tasks):
                    store.put(task_message(dataclasses.replace(entry, label=f"c{i}")))
            _damage(path, how, rng)
            trials.append({"damage": how, **_start_on(path, n_tasks, Path(d) / f"{how}.log")})
    return {"served_partial": any(t["partial"] for t in trials), "reported": all(t["reported"] for t in trials),
            "trials": trials}


PROBES = {"fuzz": fuzz, "bomb": bomb, "poison": poison, "robot_flood": robot_flood,
          "kill_library": kill_library, "corruption": corruption}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="issue 15's input and integrity probes against real processes")
    parser.add_argument("--probes", nargs="*", default=list(PROBES), choices=list(PROBES))
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    results = {}
    for name in args.probes:
        t0 = time.perf_counter()
        results[name] = PROBES[name]()
        print(f"{name} ({time.perf_counter() - t0:.0f} s): {json.dumps(results[name])}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
