"""The soak of `pft bench reliability`: many robots at a high rate for minutes into the recognizers of
:func:`benchmarks.reliability_cluster.probe_cluster`, published as in
:class:`benchmarks.reliability_cluster.Streams`.

``robots`` × ``rate`` Hz for ``minutes`` into ``recognizers`` sharing them; ``rss_growth_fraction``: the
largest growth of a recognizer's resident memory from once its bounded buffers are full
(:func:`_baseline_s`) to the end (``rss_mb_every_30_s``: their sum meanwhile); ``dropped``: samples sent
after a robot's first answer that got none, once the recognizers have answered what they had queued
(``late_over_1_s``: answers that came more than a second after their sample); ``missed_states``:
samples that never reached a recognizer's lifecycle (gaps in ``seq``: lost in transport or dropped by a
full queue of :data:`services.recognizer.QUEUE` samples, the recognizer having fallen behind).
``hops``: every sample of the run counted at each hop, so a loss is placed: ``sent`` by the robots,
``taken`` by the recognizers' states threads (their ``states``), ``answered`` (their ``likelihoods``),
``answers_received`` back here (:func:`hops`).
``cpu_us_per_sample``: the recognizers' CPU time (every thread) per state sample they took, and
``cores_needed`` that times the offered rate: above the cores the machine can spare (``load_average``,
its range during the soak), the recognizers fall behind and drop whatever the code does.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.reliability_cluster import Streams, probe_cluster, store_task, wait_pool


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"pid {pid}: no VmRSS")


def cpu_ns(pid: int) -> int:
    """CPU time of every thread of process ``pid`` so far, in ns (each thread's ``schedstat``)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except (FileNotFoundError, ProcessLookupError):   # a thread that ended meanwhile
            pass
    return total


def _baseline_s(duration: float, rate: float) -> float:
    """When the soak's first RSS is read: after a tenth of it, and after each episode's replay history (bounded
    at :data:`services.lifecycle.MAX_REPLAY` samples) is full, so that bounded growth is not counted."""
    from services.lifecycle import MAX_REPLAY
    return min(max(duration / 10, MAX_REPLAY / rate + 10.0), duration / 2)


def _recognizer_counts(cluster) -> dict:
    """Counters summed over every recognizer answering stats."""
    from services import client
    total: dict = {}
    for doc in client.stats(cluster.session, "recognizer", timeout=2.0):
        for name, value in doc["counters"].items():
            if isinstance(value, (int, float)):
                total[name] = total.get(name, 0) + value
    return total


def hops(streams: Streams, before: dict, after: dict) -> dict:
    """Samples of the whole run at each hop, from the robots to the recognizers and back; ``before`` and
    ``after`` are :func:`_recognizer_counts` from before the robots started and after their answers came."""
    def delta(name: str) -> int:
        return int(after.get(name, 0) - before.get(name, 0))
    sent, taken, answered = int(np.isfinite(streams.sent).sum()), delta("states"), delta("likelihoods")
    received = int(np.isfinite(streams.recv).sum()) + streams.duplicates
    return {"sent": sent, "taken": taken, "answered": answered, "answers_received": received,
            "lost_to_recognizers": sent - taken, "lost_from_recognizers": answered - received}


def soak(*, robots: int = 10, rate: float = 500.0, minutes: float = 10.0, recognizers: int = 2,
         tmp: str | Path | None = None) -> dict:
    """``robots`` × ``rate`` Hz for ``minutes`` into ``recognizers`` sharing them (``pft up``'s default of two):
    memory growth, drops, and the recognizers' CPU per sample (see the module docstring)."""
    from services.session import ZenohOptions, open_session
    duration = minutes * 60.0
    ids = [("--id", f"rec{i}") for i in range(recognizers)]
    with tempfile.TemporaryDirectory() as scratch, probe_cluster(Path(tmp or scratch), ids) as cluster, \
            open_session(ZenohOptions(mode="peer", connect=(cluster.hub,))) as drivers:
        store_task(cluster.session)
        cluster.wait_tasks(1)
        wait_pool(cluster.session, recognizers)
        pids = [c.pid for c in cluster.children if c.name == "recognizer"]
        counts_start = _recognizer_counts(cluster)
        # the robots publish from a peer session, as drivers do: gossip links it to the recognizers
        streams = Streams(drivers, [f"s{i}" for i in range(robots)], rate, duration + 5).start()
        streams.wait_answered()
        start = time.perf_counter()
        load = [os.getloadavg()[0]]
        time.sleep(_baseline_s(duration, rate))
        rss0, cpu0, counts0 = [_rss_mb(p) for p in pids], [cpu_ns(p) for p in pids], _recognizer_counts(cluster)
        series = []
        while (left := duration - (time.perf_counter() - start)) > 0:
            time.sleep(min(left, 30.0))
            series.append(round(sum(_rss_mb(p) for p in pids), 1))
            load.append(os.getloadavg()[0])
        rss1, cpu1, counts1 = [_rss_mb(p) for p in pids], [cpu_ns(p) for p in pids], _recognizer_counts(cluster)
        streams.stop(drain_s=60.0)
        counters = _recognizer_counts(cluster)
        states = counts1.get("states", 0) - counts0.get("states", 0)
        cpu_us = (sum(cpu1) - sum(cpu0)) / 1e3 / max(1, states)
        return {"robots": robots, "minutes": minutes, "rate_hz": rate, "recognizers": recognizers,
                "rss_mb": [round(sum(rss0), 1), round(sum(rss1), 1)], "rss_mb_every_30_s": series,
                "rss_growth_fraction": round(max((b - a) / a for a, b in zip(rss0, rss1)), 4),
                "dropped": streams.unanswered(start), "sent": int(np.isfinite(streams.sent).sum()),
                "hops": hops(streams, counts_start, counters),
                "missed_states": counters.get("missed_states", 0), "failed_state": counters.get("failed_state", 0),
                "duplicates": streams.duplicates, "late_over_1_s": int(np.sum(streams.recv - streams.sent > 1.0)),
                "cpu_us_per_sample": round(cpu_us, 1), "cores_needed": round(cpu_us * robots * rate / 1e6, 2),
                "load_average": [round(min(load), 1), round(max(load), 1)],
                "same_processes": [c.pid for c in cluster.children if c.name == "recognizer"] == pids}
