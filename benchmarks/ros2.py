"""`pft bench ros2`: the ROS 2 bridge's cost per message beside a native pft state stream, and bag reading.

bridge
    The bridge (:class:`drivers.ros2.bridge.Ros2Bridge`) alone on a listening peer session of this process.
    A second process, a client of that peer, runs a simulated rmw_zenoh node publishing
    ``geometry_msgs/msg/PoseStamped`` at ``--rate`` (500 Hz) for ``--duration`` s (10; 3 with ``--quick``),
    interleaved tick by tick with native pft state of another robot, and subscribes to both robots' state.
    ``bridge callback`` is the bridge's own time per message: the whole Zenoh callback of the ROS topic's
    subscription (key, payload and attachment read, CDR decode, mapping, state encode and put), from
    ``perf_counter_ns`` at its entry to its return, p50/p99, the bridge set up as ``pft drive ros2`` sets it
    up (``gc.freeze`` after start-up); ``CPU time`` is the same span in its thread's CPU time (the rest of
    the wall time the thread waited: for a core, the GIL, a lock). ``end-to-end`` is wall time from just
    before a stream's ``put`` to the arrival of its state in that process (one clock). Both streams pass the
    peer, the ROS one through the bridge; ``end-to-end overhead`` is, per tick, the ROS stream's latency minus
    the native one's of the same tick (the native state is put first), p50/p99: the bridge's cost on the way,
    with the hop into and out of Python and back onto the network, less what the machine's load does to both
    streams alike. The notes give the 1-minute load average around the runs.
bags
    ``--bags`` (100; 10 with ``--quick``) rosbag2 mcap files of ``--samples`` (1,000) samples each
    (effector and one object ``PoseStamped``, a gripper ``Bool``), read through a mapping with
    :func:`drivers.ros2.bags.load_demo_paths`, in wall time and in this process' CPU time; writing them is
    not timed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.report import Report, Table
from benchmarks.services import add_stream_args, stream_duration
from drivers.ros2.cdr import POSE_STAMPED

OVERHEAD_LIMIT_S = 0.3e-3
BAGS_LIMIT_S = 5.0


def _percentiles(x: list[float] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    return (float(np.percentile(a, 50)), float(np.percentile(a, 99))) if a.size else (float("nan"), float("nan"))


def _streams(endpoint: str, rate: float, n: int, out: str) -> None:
    """The other process: a simulated rmw_zenoh talker and a native pft driver tick by tick, and the
    subscriber of both robots' state; writes per stream ``{tick: latency s}`` to ``out`` as JSON, each
    latency from the wall time just before that stream's ``put`` to the state's arrival here."""
    import json

    from drivers.publisher import ZenohSink
    from drivers.ros2 import rmw
    from drivers.ros2.bags import pose_stamped
    from drivers.ros2.cdr import typestore
    from services import keys, schema
    from services.session import ZenohOptions, open_session

    sent: dict[str, dict[float, tuple[int, float]]] = {"ros2": {}, "native": {}}   # state t → (tick, put time)
    latency: dict[str, dict[int, float]] = {"ros2": {}, "native": {}}

    def on_state(robot: str):
        def cb(sample) -> None:
            now = time.time()
            tick, put = sent[robot].get(schema.decode(sample.payload.to_bytes(), schema.StateMessage).t, (-1, now))
            latency[robot][tick] = now - put
        return cb

    with open_session(ZenohOptions(mode="client", connect=(endpoint,))) as session:
        subs = [session.declare_subscriber(keys.state_key(r), on_state(r)) for r in latency]
        native = ZenohSink(session, "native", "bench")
        pub = rmw.RosNode(session, "talker").publisher("/ee_pose", POSE_STAMPED)
        time.sleep(1.0)
        P, Q = np.array([[0.4, 0.0, 0.3]]), np.array([[1.0, 0.0, 0.0, 0.0]])
        start = time.perf_counter()
        for i in range(n):
            while time.perf_counter() < start + i / rate:
                time.sleep(0.0002)
            P = P + 1e-4
            stamp = time.time_ns()
            raw = typestore().serialize_cdr(pose_stamped(P[0], Q[0], stamp, "world"), POSE_STAMPED)
            t_native = time.time()
            sent["native"][t_native] = (i, time.time())
            native.state(t_native, P, Q, ("effector",), {}, {})
            sent["ros2"][stamp * 1e-9] = (i, time.time())
            pub.put_raw(raw, stamp)
        time.sleep(0.5)
        for sub in subs:
            sub.undeclare()
        native.close()
    Path(out).write_text(json.dumps(latency))


def bridge_run(rate: float, duration: float) -> dict:
    """The bridge here, both streams from another process for ``duration`` s at ``rate`` Hz; seconds."""
    import gc
    import json
    import subprocess
    import sys

    from drivers.publisher import ZenohSink
    from drivers.ros2 import rmw
    from drivers.ros2.bridge import Ros2Bridge
    from drivers.ros2.mapping import mapping_from_dict
    from services.harness import free_port
    from services.session import ZenohOptions, open_session

    class TimedNode(rmw.RosNode):
        def handler(self, callback):
            inner = super().handler(callback)

            def timed(sample) -> None:
                t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
                inner(sample)
                busy.append(time.perf_counter_ns() - t0)
                cpu.append(time.thread_time_ns() - c0)
            return timed

    busy: list[int] = []
    cpu: list[int] = []
    endpoint, n = f"tcp/127.0.0.1:{free_port()}", int(rate * duration)
    mapping = mapping_from_dict({"robot": "ros2",
                                 "effector": {"topic": "/ee_pose", "type": POSE_STAMPED}})
    with tempfile.TemporaryDirectory() as tmp, open_session(ZenohOptions(listen=(endpoint,))) as session:
        sink = ZenohSink(session, "ros2", "ros2")
        bridge = Ros2Bridge(TimedNode(session, "pft_bridge"), mapping, sink)
        gc.collect()
        gc.freeze()
        out = Path(tmp) / "latencies.json"
        subprocess.run([sys.executable, "-m", "benchmarks.ros2", endpoint, str(rate), str(n), str(out)],
                       check=True, timeout=duration + 60.0)
        sink.close()
        latency = {name: {int(k): v for k, v in d.items()} for name, d in json.loads(out.read_text()).items()}
    gc.unfreeze()
    result = {"sent": n, "bridge_busy": _percentiles(np.asarray(busy) * 1e-9), "n_busy": len(busy),
              "bridge_cpu": _percentiles(np.asarray(cpu) * 1e-9),
              "counters": bridge.stats()}
    for name, lat in latency.items():
        p50, p99 = _percentiles(list(lat.values()))
        result[name] = {"received": len(lat), "p50_s": p50, "p99_s": p99}
    ros, native = latency["ros2"], latency["native"]
    paired = [ros[k] - native[k] for k in ros if k in native and k >= 0]
    p50, p99 = _percentiles(paired)
    result["overhead"] = {"pairs": len(paired), "p50_s": p50, "p99_s": p99}
    return result


def write_bags(directory: Path, n_bags: int, n_samples: int) -> list[Path]:
    """``n_bags`` mcap bags (effector, object, gripper) in ``directory``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from drivers.ros2.bags import pose_stamped
    from drivers.ros2.cdr import typestore

    ts, rng, paths = typestore(), np.random.default_rng(0), []
    Bool = ts.types["std_msgs/msg/Bool"]
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for b in range(n_bags):
        path = directory / f"demo{b:03d}"
        P = np.cumsum(rng.normal(0, 1e-3, (n_samples, 3)), axis=0)
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            eff, box, grip = (w.add_connection(t, typ, typestore=ts) for t, typ in
                              (("/ee_pose", POSE_STAMPED), ("/box", POSE_STAMPED),
                               ("/gripper", "std_msgs/msg/Bool")))
            for i in range(n_samples):
                ns = 10**9 + i * 10**7
                w.write(box, ns, ts.serialize_cdr(pose_stamped(np.ones(3), q, ns, "world"), POSE_STAMPED))
                w.write(grip, ns, ts.serialize_cdr(Bool(data=i > n_samples // 2), "std_msgs/msg/Bool"))
                w.write(eff, ns, ts.serialize_cdr(pose_stamped(P[i], q, ns, "world"), POSE_STAMPED))
        paths.append(path)
    return paths


def bags_run(n_bags: int, n_samples: int) -> dict:
    import json

    from drivers.ros2.bags import load_demo_paths

    with tempfile.TemporaryDirectory() as tmp:
        paths = write_bags(Path(tmp), n_bags, n_samples)
        mapping = Path(tmp) / "map.json"
        mapping.write_text(json.dumps({
            "effector": {"topic": "/ee_pose", "type": POSE_STAMPED},
            "objects": {"box": {"topic": "/box", "type": POSE_STAMPED}},
            "D": {"gripper": {"topic": "/gripper", "type": "std_msgs/msg/Bool"}}}))
        t0, c0 = time.perf_counter(), time.process_time()
        demos = load_demo_paths(paths, mapping)
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"bags": n_bags, "samples": n_samples, "read_s": elapsed, "read_cpu_s": cpu,
            "demos": len(demos), "steps": int(sum(d.n_steps for d, _ in demos))}


def run(args: argparse.Namespace) -> Report:
    duration = stream_duration(args)
    n_bags = args.bags if args.bags else (10 if args.quick else 100)
    load = [os.getloadavg()[0]]
    br = bridge_run(args.rate, duration)
    load.append(os.getloadavg()[0])
    bags = bags_run(n_bags, args.samples)
    load.append(os.getloadavg()[0])
    busy50, busy99 = br["bridge_busy"]
    cpu50, cpu99 = br["bridge_cpu"]
    data = {"bridge": {"rate_hz": args.rate, "duration_s": duration, "sent": br["sent"], "callback_p50_s": busy50,
                       "callback_p99_s": busy99, "callback_cpu_p50_s": cpu50, "callback_cpu_p99_s": cpu99,
                       "ros2": br["ros2"], "native": br["native"],
                       "overhead": br["overhead"],
                       "bridge_counters": br["counters"]},
            "bags": bags, "load_average_1min": load}
    t1 = Table(f"state at {args.rate:g} Hz: through the ROS 2 bridge vs native, same run",
               ["stream", "sent", "received", "p50 ms", "p99 ms"])
    for name in ("ros2", "native"):
        r = br[name]
        t1.add(name, br["sent"], r["received"], r["p50_s"] * 1e3, r["p99_s"] * 1e3)
    t2 = Table("summary", ["figure", "value", "target"])
    t2.add("bridge callback p50 ms", busy50 * 1e3, "")
    t2.add("bridge callback p99 ms", busy99 * 1e3, f"≤ {OVERHEAD_LIMIT_S * 1e3:g}")
    t2.add("bridge callback CPU time p50 ms (its thread's)", cpu50 * 1e3, "")
    t2.add("bridge callback CPU time p99 ms", cpu99 * 1e3, "")
    ov = br["overhead"]
    t2.add(f"end-to-end overhead p50 ms (ros2 − native, same tick, {ov['pairs']} pairs)", ov["p50_s"] * 1e3, "")
    t2.add("end-to-end overhead p99 ms (ros2 − native, same tick)", ov["p99_s"] * 1e3, "")
    t2.add(f"read {bags['bags']} mcap bags × {bags['samples']} samples, s", bags["read_s"],
           f"≤ {BAGS_LIMIT_S:g} (100 bags)")
    t2.add("  the same, CPU time of this process, s", bags["read_cpu_s"], "")
    notes = ["the publishing process, the bridge and the subscriber share the machine's cores",
             "1-minute load average before the bridge run, after it, after the bags: "
             + ", ".join(f"{x:.1f}" for x in load) + f" ({os.cpu_count()} cores)",
             f"bridge counters: {br['counters']}"]
    return Report("ros2", data, [t1, t2], notes)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ros2", help="ROS 2 bridge cost per message beside native state; reading mcap bags")
    add_stream_args(p, "messages per second", "of streaming", 10.0, 3.0)
    p.add_argument("--bags", type=int, default=0, help="bags to read (default 100, --quick 10)")
    p.add_argument("--samples", type=int, default=1000, help="samples per bag (default 1000)")
    p.set_defaults(bench=run)


if __name__ == "__main__":   # the streaming process of bridge_run
    import sys
    _streams(sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
