"""`pft bench recognition-speed` and `pft bench learning-speed`: how long the hot paths take.

recognition-speed times one ``Recognizer.update`` against the number of
labels, the tube length and the elapsed execution length (20 vs 2000
observations into the episode), on synthetic 7-D pose tubes (3-D position +
quaternion), plus one case of 10 tasks × 300-step tubes with velocity and two
channels (3-D position + velocity + quaternion + 1 continuous + 1 discrete).
learning-speed times ``learn_activity`` (30 demos × 100
samples, 100 pre-learned environments) and ``tubes_from_here`` on a 10-task
library, each beside a baseline measured in the same run (one exact DTW of
two 100-sample sequences) so the ratio survives a noisy machine.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from benchmarks.report import Report, Table


def synthetic_tube(n_steps: int, rng: np.random.Generator, *, orientation: bool = True, channels: bool = False):
    """A smooth random 3-D tube of ``n_steps`` steps (7-D pose with orientation); with ``channels``
    also velocity, a continuous channel "force" and a discrete channel "grip" closing halfway."""
    from pft import FlowTube
    from pft.channels import DiscreteChannel
    from pft.geometry import axis_angle, qmul

    pos = np.cumsum(rng.normal(0, 0.01, (n_steps, 3)), axis=0)
    chans = [pos]
    if channels:
        chans.append(np.vstack([np.zeros(3), np.diff(pos, axis=0) / 0.01]))
    if orientation:
        turn = axis_angle(rng.normal(size=3), 0.002 * np.arange(n_steps))
        chans.append(qmul(turn, np.array([1.0, 0, 0, 0])))
    discrete = ()
    if channels:
        chans.append(np.linspace(0.0, 5.0, n_steps)[:, None])
        closed = np.arange(n_steps) >= n_steps // 2
        p = np.where(closed[:, None], [0.05, 0.9, 0.05], [0.9, 0.05, 0.05])
        discrete = (DiscreteChannel.checked("grip", [0, 1], np.log(p), n_steps),)
    mean = np.hstack(chans)
    d = mean.shape[1]
    A = rng.normal(0, 0.01, (n_steps, d, d))
    cov = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(d)
    t = np.arange(n_steps) * 0.01
    return FlowTube.from_moments(mean, cov, t, np.full(n_steps, 0.05), n_dims=3, has_orientation=orientation,
                                 has_velocity=channels, continuous=("force",) if channels else (), discrete=discrete)


def _observations(tube, n: int, rng: np.random.Generator):
    from pft import State
    idx = np.minimum((np.arange(n) * tube.n_steps) // max(n, 1), tube.n_steps - 1)
    q = tube.orientations[idx]
    C = tube.channels[idx, 0] if tube.continuous else None
    for i in range(n):
        p = tube.positions[idx[i]] + rng.normal(0, 0.005, 3)
        if C is None:
            yield State(i * 0.01, p[None], q[i][None], ("effector",))
        else:
            grip = int(idx[i] >= tube.n_steps // 2)
            yield State(i * 0.01, p[None], q[i][None], ("effector",), {"force": float(C[i])}, {"grip": grip})


def time_updates(n_labels: int, tube_len: int, elapsed: int, rng: np.random.Generator, n_timed: int,
                 channels: bool = False):
    """Median and p99 seconds of one update after ``elapsed`` observations."""
    tubes = {f"task{i}": synthetic_tube(tube_len, rng, channels=channels) for i in range(n_labels)}
    probe = next(iter(tubes.values()))
    out = _timed(tubes, list(_observations(probe, elapsed, rng)), list(_observations(probe, n_timed, rng)))
    return float(np.median(out)), float(np.percentile(out, 99))


def progress_ab(rng: np.random.Generator, n_timed: int, rounds: int) -> dict:
    """The 10 × 300-step channels case with the default progress (the band behind the DTW column's open
    end) against ``progress="monotone"``, alternating in one process: median seconds and their ratio."""
    tubes = {f"task{i}": synthetic_tube(300, rng, channels=True) for i in range(10)}
    probe = next(iter(tubes.values()))
    warm, timed = list(_observations(probe, 200, rng)), list(_observations(probe, n_timed, rng))
    got: dict[str, list[float]] = {"default": [], "monotone": []}
    for r in range(rounds):
        for name in (("default", "monotone") if r % 2 else ("monotone", "default")):
            options = {} if name == "default" else {"progress": "monotone"}
            got[name].append(float(np.median(_timed(tubes, warm, timed, **options))))
    ratios = np.array(got["default"]) / np.array(got["monotone"])
    return {"default_s": float(np.median(got["default"])), "monotone_s": float(np.median(got["monotone"])),
            "ratio": float(np.median(ratios)), "ratio_min": float(ratios.min()), "ratio_max": float(ratios.max()),
            "rounds": rounds}


def _timed(tubes: dict, warm: list, timed: list, **options) -> np.ndarray:
    """Seconds of each update over ``timed`` by a recognizer of ``tubes`` that has seen ``warm``."""
    from pft import Recognizer
    rec = Recognizer.from_tubes(tubes, **options)
    for s in warm:
        rec.update(s)
    out = np.empty(len(timed))
    clock = time.perf_counter
    for i, s in enumerate(timed):
        t0 = clock()
        rec.update(s)
        out[i] = clock() - t0
    return out


def run_recognition(args: argparse.Namespace) -> Report:
    rng = np.random.default_rng(args.seed)
    labels = (1, 3, 10) if args.quick else (1, 3, 10, 30)
    lengths = (50, 200) if args.quick else (50, 200, 1000)
    elapsed_list = (20, 200) if args.quick else (20, 2000)
    n_timed = 100 if args.quick else 300
    table = Table("Recognizer.update: seconds per observation (7-D pose tubes)",
                  ["labels", "tube_len", "elapsed", "median_s", "p99_s"])
    cases = []
    for n_labels in labels:
        for tube_len in lengths:
            for elapsed in elapsed_list:
                med, p99 = time_updates(n_labels, tube_len, elapsed, rng, n_timed)
                cases.append({"labels": n_labels, "tube_len": tube_len, "elapsed": elapsed, "dim": 7,
                              "median_s": med, "p99_s": p99})
                table.add(n_labels, tube_len, elapsed, med, p99)
                print(f"  labels={n_labels} tube_len={tube_len} elapsed={elapsed}: {med * 1e6:.0f} µs",
                      file=sys.stderr, flush=True)
    by = {(c["labels"], c["tube_len"], c["elapsed"]): c["median_s"] for c in cases}
    long_e = max(elapsed_list)
    ratio = Table(f"Growth with elapsed length: median at {long_e} / median at 20",
                  ["labels", "tube_len", "ratio"])
    for n_labels in labels:
        for tube_len in lengths:
            ratio.add(n_labels, tube_len, by[(n_labels, tube_len, long_e)] / by[(n_labels, tube_len, 20)])
    med, p99 = time_updates(10, 300, 200, rng, n_timed, channels=True)
    hybrid = {"labels": 10, "tube_len": 300, "elapsed": 200, "dim": 11, "discrete": 1, "median_s": med, "p99_s": p99}
    print(f"  labels=10 tube_len=300 with velocity, 1 continuous + 1 discrete channel: {med * 1e6:.0f} µs",
          file=sys.stderr, flush=True)
    chan = Table("Recognizer.update with velocity and channels (3-D position + velocity + quaternion + "
                 "1 continuous, 1 discrete)", ["labels", "tube_len", "elapsed", "median_s", "p99_s"])
    chan.add(10, 300, 200, med, p99)
    ab = progress_ab(rng, n_timed, 4 if args.quick else 12)
    band = Table(f"The channels case, n*'s default band (behind the DTW column's open end) vs progress=\"monotone\", "
                 f"{ab['rounds']} alternating rounds in this process", ["default median_s", "monotone median_s",
                                                                        "ratio (median)", "ratio min", "ratio max"])
    band.add(ab["default_s"], ab["monotone_s"], ab["ratio"], ab["ratio_min"], ab["ratio_max"])
    return Report("recognition-speed", {"cases": cases, "channels_case": hybrid, "progress_ab": ab},
                  [table, ratio, chan, band])


def _dtw_baseline(rng: np.random.Generator, repeats: int) -> float:
    from pft.dtw import dtw
    x, y = rng.normal(size=(100, 2)), rng.normal(size=(100, 2))
    dtw(x, y)  # compile or load the kernel before timing
    t0 = time.perf_counter()
    for _ in range(repeats):
        dtw(x, y)
    return (time.perf_counter() - t0) / repeats


def run_learning(args: argparse.Namespace) -> Report:
    from pft import TaskLibrary
    from pft.datasets import world2d

    rng = np.random.default_rng(args.seed)
    n_envs = 20 if args.quick else 100
    demos = world2d.generate("to_bin", 30, environment="variable", rng=args.seed)
    demos = [_resample_demo(d, 100) for d in demos]
    base = _dtw_baseline(rng, 20)
    lib = TaskLibrary()
    t0 = time.perf_counter()
    lib.learn_activity("to_bin", demos, n_envs=n_envs, rng=args.seed)
    learn_s = time.perf_counter() - t0
    motions = list(world2d.MOTIONS)
    for i in range(10 - len(lib)):
        m = motions[i % len(motions)]
        lib.learn_activity(f"{m}{i}", world2d.generate(m, 10, environment="variable", rng=i), n_envs=10, rng=i)
    env = world2d.generate("to_bin", 1, environment="variable", rng=args.seed + 1)[0].initial_state()
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        lib.tubes_from_here(env)
        times.append(time.perf_counter() - t0)
    here_s = float(np.median(times))
    table = Table("Learning and tube generation", ["what", "seconds", "ratio to one 100×100 DTW"])
    table.add(f"learn_activity: 30 demos × 100 samples, {n_envs} environments", learn_s, learn_s / base)
    table.add("tubes_from_here: 10-task library (median of 20)", here_s, here_s / base)
    table.add("baseline: one exact DTW 100×100", base, 1.0)
    data = {"learn_activity_s": learn_s, "n_envs": n_envs, "tubes_from_here_s": here_s, "dtw_100_s": base}
    return Report("learning-speed", data, [table])


def _resample_demo(traj, n: int):
    from pft import Trajectory
    src = np.linspace(0, 1, traj.n_steps)
    dst = np.linspace(0, 1, n)
    P = np.stack([[np.interp(dst, src, traj.P[:, b, k]) for k in range(traj.n_dims)] for b in range(traj.n_points)])
    D = {k: np.round(np.interp(dst, src, v)) for k, v in traj.D.items()}
    t = np.interp(dst, src, traj.t)
    return Trajectory.from_arrays(t, np.transpose(P, (2, 0, 1)), None, traj.names, None, D)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recognition-speed", help="time per Recognizer.update vs labels, tube length, elapsed length")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(bench=run_recognition)
    p = sub.add_parser("learning-speed", help="time of learn_activity and tubes_from_here")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(bench=run_learning)
