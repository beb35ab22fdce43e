"""`pft bench services`: state → likelihoods latency through the real services, and a learn request.

Set-up: a :class:`services.harness.LocalCluster` (Zenoh router on a free
loopback port, library + learner + recognizer as separate processes, the
recognizer with explicit episodes only) and, in this process, a peer
session connected to the router, as the drivers' sessions are, that
publishes simulated robots and subscribes their likelihoods (gossip links
it to the recognizer directly, so the samples need not pass through the
router).
The library holds ``--tasks`` (10) activities of the 2-D world, learned
through the learner service (the seven motions, then re-learned copies with
other seeds under new labels).

single
    one robot publishing state at ``--rate`` (500 Hz): at rest in its first
    pose for ``IDLE_S`` (0.5 s), as a driver streams from the moment it is
    up, then an explicit episode of ``--duration`` s (60; 10 with
    ``--quick``) over the samples of a world demonstration interpolated to
    the rate and looped. Latency is wall time from ``put`` of a state to
    arrival of its likelihoods (same clock, same process), p50 and p99 over
    the episode's samples; ``dropped`` = sent − received. The recognizer
    builds the episode's tubes while the robot rests.
multi
    ``--robots`` (10) such robots at once, one recognizer process; each
    500 Hz tick publishes one sample per robot; all start their episodes in
    the same tick.
cold start
    the ``--robots`` robots again, for ``--ramp-duration`` s, but with the
    episode starting at each robot's first sample, so that all the tubes
    are built at once while the streams run (reported, not a target).
max_robots_500hz
    the largest robot count of the ramp 1, 2, 4, 6, 8, 10, 12, 16, 20 (stopping
    at the first failure) that one recognizer sustains for ``--ramp-duration`` s
    with p99 ≤ 20 ms and nothing dropped.
callback µs/state
    the recognizer's own ``busy_us`` counter over its ``states`` counter for a run: wall time of
    its state callback (decode, validate, update, encode, put) per sample, CPU contention included.
recognizer CPU µs/state
    the recognizer process' CPU time (user + system, all its threads: Zenoh's, the callback's,
    the tube builds) over the run, per state sample it took: the figure to compare between runs
    on a shared machine, where waits for a core swell the wall time.
learn_request_s
    one ``pft/learn/activity`` request of 30 demonstrations × 100 samples
    (n_envs 100), answered after the library stored it.

On a 2-core machine the publisher, the router and the recognizer share the
cores, so the multi-robot figures are lower bounds of the recognizer alone.
"""

from __future__ import annotations

import argparse
import gc
import os
import tempfile
import time

import numpy as np

from benchmarks.report import Report, Table

RAMP = (1, 2, 4, 6, 8, 10, 12, 16, 20)
RATE_HZ = 500.0   # a driver's state rate
IDLE_S = 0.5   # each robot streams at rest this long before its episode starts
P99_LIMIT_S = 0.020


def resample(traj, n: int | None = None, rate: float | None = None):
    """``traj`` linearly interpolated to ``n`` samples or to a fixed ``rate`` (Hz)."""
    from pft import Trajectory
    t = np.asarray(traj.t)
    new_t = np.linspace(t[0], t[-1], n) if n else np.arange(t[0], t[-1], 1.0 / rate)
    P = np.stack([np.stack([np.interp(new_t, t, traj.P[:, b, d]) for d in range(traj.n_dims)], -1)
                  for b in range(traj.n_points)], 1)
    D = {k: np.round(np.interp(new_t, t, v)) for k, v in traj.D.items()}
    C = {k: np.interp(new_t, t, v) for k, v in traj.C.items()}
    return Trajectory.from_arrays(new_t, P, None, traj.names, C, D)


def learn_library(session, n_tasks: int, *, n_demos: int = 8, n_envs: int = 20) -> list[str]:
    from pft.datasets import world2d
    from services import client, schema
    labels = []
    for i in range(n_tasks):
        motion = world2d.MOTIONS[i % len(world2d.MOTIONS)]
        label = motion if i < len(world2d.MOTIONS) else f"{motion}_{i // len(world2d.MOTIONS)}"
        demos = world2d.generate(motion, n_demos, rng=100 + i)
        client.learn_activity(session, schema.LearnRequest.of(label, tuple(demos), n_envs=n_envs, seed=i), timeout=120)
        labels.append(label)
    return labels


def _templates(traj) -> list[str]:
    """One state JSON per sample with ``%s`` (robot), ``%d`` (seq), ``%.6f`` (t) left open."""
    import msgspec

    from services import schema
    out = []
    for i in range(traj.n_steps):
        msg = schema.StateMessage.from_state("R", 0, traj.state(i), orientation=traj.has_orientation)
        doc = msgspec.to_builtins(msg)
        body = schema.encode({k: v for k, v in doc.items() if k not in ("v", "robot", "seq", "t")}).decode()
        out.append('{"v":1,"robot":"%s","seq":%d,"t":%.6f,' + body[1:].replace("%", "%%"))
    return out


class _Receiver:
    """Arrival time of every (robot, seq) likelihoods message, parsed without a full decode."""

    def __init__(self, session, robots: list[str], n: int) -> None:
        from services import keys
        self.index = {r: i for i, r in enumerate(robots)}
        self.recv = np.full((len(robots), n), np.nan)
        self._sub = session.declare_subscriber(keys.likelihoods_key(keys.ANY), self._on_sample)

    def _on_sample(self, sample) -> None:
        now = time.perf_counter()
        data = sample.payload.to_bytes()
        robot = str(sample.key_expr).split("/")[2]
        i = data.find(b'"seq":') + 6
        seq = int(data[i:data.find(b",", i)])
        row = self.index.get(robot)
        if row is not None and seq < self.recv.shape[1]:
            self.recv[row, seq] = now

    def close(self) -> None:
        self._sub.undeclare()


def stream(cluster, robots: list[str], traj, *, duration: float, rate: float, idle_s: float = IDLE_S,
           session=None) -> dict:
    """Publish ``robots`` at ``rate`` Hz, at rest for ``idle_s`` s and then through an episode of
    ``duration`` s; latency statistics of the episode's likelihoods (``idle_s`` 0: a cold start, the
    episode begins with the first sample). The robots publish from ``session`` (the cluster's
    client session by default)."""
    from services import keys, schema
    from services.session import declare_publisher
    from services.harness import wait_matching
    templates = _templates(traj)
    n_idle, n = int(idle_s * rate), int(duration * rate)
    # a full collection in this process would stall every sample in flight: the figure is the services' latency
    gc.collect()
    gc.freeze()
    session = session or cluster.session
    pubs = [declare_publisher(session, keys.state_key(r)) for r in robots]
    for pub in pubs:
        wait_matching(pub)
    receiver = _Receiver(session, robots, n_idle + n)
    before, cpu_before = cluster.stats("recognizer"), process_cpu_s(cluster)

    def start_episodes() -> None:
        for r in robots:
            session.put(keys.episode_key(r), schema.encode(schema.EpisodeMessage(robot=r, command="start")))

    if not n_idle:
        start_episodes()
        time.sleep(0.3)
    sent = np.full((len(robots), n_idle + n), np.nan)
    period = 1.0 / rate
    start = time.perf_counter()
    for k in range(n_idle + n):
        target = start + k * period
        delay = target - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        if n_idle and k == n_idle:
            start_episodes()   # the next sample of each robot is its episode's T(0)
        body = templates[max(k - n_idle, 0) % len(templates)]   # at rest in the first pose, then moving
        t = k * period
        for j, (robot, pub) in enumerate(zip(robots, pubs)):
            payload = (body % (robot, k, t)).encode()
            sent[j, k] = time.perf_counter()
            pub.put(payload)
    elapsed = time.perf_counter() - start
    for r in robots:
        session.put(keys.episode_key(r), schema.encode(schema.EpisodeMessage(robot=r, command="stop")))
    _drain(cluster)
    after, cpu_after = cluster.stats("recognizer"), process_cpu_s(cluster)
    receiver.close()
    for pub in pubs:
        pub.undeclare()
    lat = (receiver.recv - sent)[:, n_idle:].ravel()
    got = lat[np.isfinite(lat)]
    return {"sent": int(lat.size), "dropped": int(lat.size - got.size),
            "p50_s": float(np.percentile(got, 50)) if got.size else float("nan"),
            "p99_s": float(np.percentile(got, 99)) if got.size else float("nan"),
            "achieved_hz": float((n_idle + n) / elapsed), "callback_us": _per_state(before, after, "busy_us"),
            "cpu_us": _per_state({**before, "cpu": cpu_before * 1e6}, {**after, "cpu": cpu_after * 1e6}, "cpu")}


def process_cpu_s(cluster) -> float:
    """CPU seconds (user + system) the cluster's recognizer process has used so far (Linux /proc)."""
    from services import client
    pid = client.stats(cluster.session, "recognizer", timeout=2.0)[0]["pid"]
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _per_state(before: dict, after: dict, counter: str) -> float:
    """Increase of a recognizer counter per state sample it took in between two stats snapshots."""
    states = after.get("states", 0) - before.get("states", 0)
    return (after.get(counter, 0) - before.get(counter, 0)) / states if states else float("nan")


def _drain(cluster, quiet_s: float = 0.5, timeout: float = 120.0) -> None:
    """Wait until the recognizer has stopped taking in samples (its backlog is worked off)."""
    deadline = time.monotonic() + timeout
    last = -1
    while time.monotonic() < deadline:
        time.sleep(quiet_s)
        states = cluster.stats("recognizer").get("states")
        if states is not None and states == last:
            return
        last = states


def learn_request(session, *, n_demos: int = 30, n_samples: int = 100, n_envs: int = 100) -> float:
    from pft.datasets import world2d
    from services import client, schema
    demos = [resample(d, n=n_samples) for d in world2d.generate("to_bin", n_demos, rng=7)]
    request = schema.LearnRequest.of("bench_learn", tuple(demos), n_envs=n_envs, seed=0)
    start = time.perf_counter()
    client.learn_activity(session, request, timeout=120)
    elapsed = time.perf_counter() - start
    client.delete_task(session, "bench_learn")
    return elapsed


def run(args: argparse.Namespace) -> Report:
    from pft.datasets import world2d
    from services.harness import LocalCluster
    from services.session import ZenohOptions, open_session
    duration = stream_duration(args)
    ramp_duration = args.ramp_duration if args.ramp_duration else (3.0 if args.quick else 10.0)
    traj = resample(world2d.generate("to_bin", 1, rng=999)[0], rate=args.rate)
    with tempfile.TemporaryDirectory() as tmp, LocalCluster(tmp) as cluster:
        labels = learn_library(cluster.session, args.tasks)
        learn_s = learn_request(cluster.session)
        cluster.wait_tasks(len(labels))
        # the robots publish from a peer session, as the drivers do: gossip links it to the recognizer
        robots = open_session(ZenohOptions(mode="peer", connect=(cluster.hub,)))
        single = stream(cluster, ["bench0"], traj, duration=duration, rate=args.rate, session=robots)
        multi = stream(cluster, [f"multi{i}" for i in range(args.robots)], traj, duration=duration, rate=args.rate,
                       session=robots)
        cold = stream(cluster, [f"cold{i}" for i in range(args.robots)], traj, duration=ramp_duration,
                      rate=args.rate, idle_s=0.0, session=robots)
        ramp = []
        for n in RAMP:
            r = stream(cluster, [f"ramp{n}_{i}" for i in range(n)], traj, duration=ramp_duration, rate=args.rate,
                       session=robots)
            ok = r["p99_s"] <= P99_LIMIT_S and r["dropped"] == 0
            ramp.append((n, r, ok))
            if not ok:
                break
        robots.close()
    max_robots = max([n for n, _, ok in ramp if ok], default=0)
    data = {"single": {k: single[k] for k in ("p50_s", "p99_s", "dropped", "sent")},
            "multi": {"robots": args.robots, "p99_s": multi["p99_s"], "dropped": multi["dropped"]},
            "max_robots_500hz": max_robots, "learn_request_s": learn_s,
            "config": {"tasks": len(labels), "rate_hz": args.rate, "duration_s": duration,
                       "ramp_duration_s": ramp_duration, "multi_sent": multi["sent"], "multi_p50_s": multi["p50_s"],
                       "single_callback_us": single["callback_us"], "multi_callback_us": multi["callback_us"],
                       "single_cpu_us": single["cpu_us"], "multi_cpu_us": multi["cpu_us"],
                       "idle_s": IDLE_S, "cold_start_p99_s": cold["p99_s"], "cold_start_dropped": cold["dropped"]}}
    t1 = Table("state → likelihoods through the recognizer service",
               ["run", "robots", "sent", "dropped", "p50 ms", "p99 ms", "achieved Hz", "callback µs/state",
                "recognizer CPU µs/state"])
    rows = [("single", 1, single), ("multi", args.robots, multi), ("cold start", args.robots, cold)]
    rows += [(f"ramp{' ok' if ok else ' FAIL'}", n, r) for n, r, ok in ramp]
    for name, n, r in rows:
        t1.add(name, n, r["sent"], r["dropped"], r["p50_s"] * 1e3, r["p99_s"] * 1e3, r["achieved_hz"],
               r["callback_us"], r["cpu_us"])
    t2 = Table("summary", ["figure", "value", "target"])
    t2.add("single p50 ms", single["p50_s"] * 1e3, "≤ 2")
    t2.add("single p99 ms", single["p99_s"] * 1e3, "≤ 5")
    t2.add(f"multi ({args.robots} robots) p99 ms", multi["p99_s"] * 1e3, "≤ 20")
    t2.add("max robots at 500 Hz", max_robots, "≥ 10")
    t2.add("learn request s (30 demos × 100 samples)", learn_s, "≤ 10")
    notes = [f"library: {len(labels)} tasks ({', '.join(labels)}); rate {args.rate:g} Hz; "
             f"{duration:g} s per run, {ramp_duration:g} s per ramp step"]
    return Report("services", data, [t1, t2], notes)


def add_stream_args(p: argparse.ArgumentParser, rate: str, duration: str, full_s: float, quick_s: float) -> None:
    """``--rate`` (Hz) and ``--duration`` (s; 0 for ``full_s``, ``quick_s`` with ``--quick``: read it with
    :func:`stream_duration`) of a bench that streams state; ``rate``, ``duration`` say what they set."""
    p.add_argument("--rate", type=float, default=RATE_HZ, help=f"{rate}, Hz (default {RATE_HZ:g})")
    p.add_argument("--duration", type=float, default=0.0,
                   help=f"seconds {duration} (default {full_s:g}, --quick {quick_s:g})")
    p.set_defaults(stream_s=(full_s, quick_s))


def stream_duration(args: argparse.Namespace) -> float:
    """Seconds of streaming that ``args`` ask for (:func:`add_stream_args`)."""
    return args.duration if args.duration else args.stream_s[bool(args.quick)]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("services", help="latency and throughput of the Zenoh services (real processes)")
    add_stream_args(p, "state rate per robot", "per run", 60.0, 10.0)
    p.add_argument("--robots", type=int, default=10, help="robots of the multi run (default 10)")
    p.add_argument("--tasks", type=int, default=10, help="tasks in the library (default 10)")
    p.add_argument("--ramp-duration", type=float, default=0.0, help="seconds per ramp step (default 10, --quick 3)")
    p.set_defaults(bench=run)
