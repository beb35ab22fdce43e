"""`pft bench drivers`: the WAM adapter and the ATHLETE bridge against their simulators in other processes.

WAM: the simulator runs as ``pft drive wam-sim`` (a separate process on the
``udp_multicast`` CAN bus, kept on this host), the adapter polls at 500 Hz in
this process and publishes on Zenoh to a subscriber in a third process.
``published_fraction`` = cycles that published a state / cycles scheduled
(overruns count as unpublished); ``p99_latency_s`` = 99th percentile of the
time from sending the position poll to the return of the Zenoh put.

ATHLETE: ``pft drive athlete-sim`` streams MAVLink 2 over UDP loopback, the
bridge runs here; ``published_fraction`` = states published / joint messages
the simulator sent; ``p99_latency_s`` = from the sample's ``time_usec``
(stamped by the sender) to the return of the Zenoh put.

Both are wall-clock figures on a shared machine: the load average is
reported with them.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import time
from typing import Any

import numpy as np

from benchmarks.report import Report, Table
from services.harness import free_port

_SUBSCRIBER = r"""
import signal, sys, threading, zenoh, json
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("listen/endpoints", '[]')
conf.insert_json5("scouting/multicast/enabled", "false")
n = [0]
done = threading.Event()
signal.signal(signal.SIGTERM, lambda *a: done.set())
with zenoh.open(conf) as s:
    sub = s.declare_subscriber(sys.argv[2], lambda sample: n.__setitem__(0, n[0] + 1))
    print("ready", flush=True)
    done.wait()
    print(n[0], flush=True)
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("drivers", help="WAM adapter (500 Hz) and ATHLETE bridge against their simulators")
    p.add_argument("--seconds", type=float, default=None, help="run time per driver (default 10, quick 3)")
    p.add_argument("--athlete-rate", type=float, default=100.0, help="limb joint messages per second (default 100)")
    p.set_defaults(bench=run)


def _pft(*args: str) -> list[str]:
    return [sys.executable, "-m", "pft_cli.main", *args]


def _stop(proc: subprocess.Popen, timeout: float = 5.0) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT if "pft_cli.main" in proc.args else signal.SIGTERM)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


class _Subscriber:
    """A Zenoh subscriber in its own process counting samples on ``key``."""

    def __init__(self, endpoint: str, key: str):
        self.proc = subprocess.Popen([sys.executable, "-c", _SUBSCRIBER, endpoint, key], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"subscriber did not start: {line!r} {self.proc.stderr.read()}")

    def count(self) -> int:
        out, _ = _stop(self.proc)
        numbers = [int(x) for x in out.split() if x.isdigit()]
        return numbers[-1] if numbers else 0


def _session(listen: str):
    from services.session import ZenohOptions, open_session
    return open_session(ZenohOptions(listen=(listen,)))


def bench_wam(seconds: float, realtime: bool = False) -> dict[str, Any]:
    from drivers.bus import open_bus
    from drivers.publisher import ZenohSink
    from services import keys
    from drivers.wam.adapter import WamAdapter
    from drivers.wam.kinematics import wam7

    port = free_port(socket.SOCK_DGRAM)
    sim = subprocess.Popen(_pft("drive", "wam-sim", "--awake", "--port", str(port), "--duration", str(seconds + 30),
                                *(["--realtime"] if realtime else [])),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    policy = _enter_priority(realtime)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    try:
        with open_bus("udp_multicast", port=port) as bus, _session(endpoint) as session:
            subscriber = _Subscriber(endpoint, keys.state_key("wambench"))
            sink = ZenohSink(session, "wambench", "wam")
            sink.wait_for_subscribers(10.0)
            adapter = WamAdapter(bus, wam7(), sink, rate=500.0)
            deadline = time.monotonic() + 20.0
            while len(adapter.identify(timeout=0.1)) < 7 and time.monotonic() < deadline:
                time.sleep(0.2)  # the simulator process is still starting
            adapter.run(duration=1.0)  # warm-up, not measured
            adapter.latencies.clear()
            adapter.counters.clear()
            c0, p0 = adapter.cycle, adapter.published
            adapter.run(duration=seconds)
            cycles, published = adapter.cycle - c0, adapter.published - p0
            lat = np.array(adapter.latencies)
            sink.close()
            time.sleep(0.3)
            received = subscriber.count()
    finally:
        _leave_priority(policy)
        _stop(sim)
    return {"published_fraction": published / max(cycles, 1), "p99_latency_s": float(np.percentile(lat, 99)),
            "p50_latency_s": float(np.percentile(lat, 50)), "cycles": cycles, "published": published,
            "received_by_subscriber": received, "rate_hz": 500.0, "priority": policy[0],
            "counters": dict(adapter.counters)}


def _enter_priority(realtime: bool) -> tuple[str, Any]:
    """Raise this process's priority for a run (as ``pft drive wam --realtime`` does); returns how to undo it."""
    if not realtime:
        return "normal", None
    from drivers.realtime import raise_priority
    before = (os.sched_getscheduler(0), os.sched_getparam(0), os.getpriority(os.PRIO_PROCESS, 0))
    return raise_priority(), before


def _leave_priority(policy: tuple[str, Any]) -> None:
    if policy[1] is None:
        return
    sched, param, nice = policy[1]
    try:
        os.sched_setscheduler(0, sched, param)
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        pass


def bench_athlete(seconds: float, rate: float, realtime: bool = False) -> dict[str, Any]:
    from drivers.athlete import mavlink as mav
    from drivers.athlete.bridge import LimbBridge
    from drivers.athlete.kinematics import load_chain
    from drivers.publisher import ZenohSink
    from services import keys

    port = free_port(socket.SOCK_DGRAM)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    policy = _enter_priority(realtime)
    conn = mav.connect(f"udpin:127.0.0.1:{port}", system=mav.BRIDGE_SYSTEM)
    with _session(endpoint) as session:
        subscriber = _Subscriber(endpoint, keys.state_key("athletebench"))
        sink = ZenohSink(session, "athletebench", "athlete")
        sink.wait_for_subscribers(10.0)
        bridge = LimbBridge(conn, load_chain(), sink)
        sim = subprocess.Popen(_pft("-v", "drive", "athlete-sim", "--url", f"udpout:127.0.0.1:{port}",
                                    "--rate", str(rate), "--duration", str(seconds),
                                    *(["--realtime"] if realtime else [])),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            start = time.monotonic()
            while sim.poll() is None and time.monotonic() - start < seconds + 30:
                bridge.poll(0.05)
            for _ in range(5):
                bridge.poll(0.02)  # whatever is still in the socket
        finally:
            _, err = _stop(sim)
            _leave_priority(policy)
        sink.close()
        time.sleep(0.3)
        received = subscriber.count()
    conn.close()
    match = re.search(r"'joints': (\d+)", err)
    sent = int(match.group(1)) if match else 0
    lat = np.array(bridge.latencies) if bridge.latencies else np.full(1, np.nan)
    return {"published_fraction": bridge.published / max(sent, 1), "p99_latency_s": float(np.percentile(lat, 99)),
            "p50_latency_s": float(np.percentile(lat, 50)), "sent": sent, "published": bridge.published,
            "received_by_subscriber": received, "rate_hz": rate, "priority": policy[0],
            "counters": dict(bridge.counters)}


def run(args: argparse.Namespace) -> Report:
    seconds = args.seconds or (3.0 if args.quick else 10.0)
    load_before = os.getloadavg()[0]
    wam = bench_wam(seconds, realtime=True)
    wam_normal = bench_wam(seconds, realtime=False)
    athlete = bench_athlete(seconds, args.athlete_rate, realtime=True)
    table = Table(f"drivers against their simulators ({seconds:g} s each)",
                  ["driver", "priority", "rate Hz", "published fraction", "p50 latency ms", "p99 latency ms",
                   "received"])
    for name, r in (("wam (CAN, udp_multicast)", wam), ("wam (CAN, udp_multicast)", wam_normal),
                    ("athlete (MAVLink 2, UDP)", athlete)):
        table.add(name, r.get("priority", "normal"), r["rate_hz"], r["published_fraction"], 1e3 * r["p50_latency_s"],
                  1e3 * r["p99_latency_s"], r["received_by_subscriber"])
    notes = [f"load average (1 min) before: {load_before:.2f}, after: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus",
             f"wam counters: {wam['counters']}", f"athlete counters: {athlete['counters']}",
             "targets: wam published_fraction >= 0.999, p99_latency_s <= 0.001"]
    notes.append("wam, athlete: simulator and driver both with --realtime (SCHED_FIFO, as a control host runs "
                 "its loop); wam_normal_priority: the WAM at default priority")
    return Report("drivers", {"wam": wam, "wam_normal_priority": wam_normal, "athlete": athlete}, [table], notes)
