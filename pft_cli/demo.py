"""`pft demo`: the whole system on this machine, end to end.

Starts the library, learner and recognizer services (Zenoh on loopback,
multicast scouting off, the library in a SQLite file in a temporary
directory), teaches them the seven motions of the thesis' 2-D world through
the learner, then lets a simulated robot — the replay driver, publishing a
new demonstration sample by sample as ``pft/robots/demo1/state`` — perform
each motion while the recognizer's live likelihoods are printed as bars.
Everything is stopped at the end. ``--offline`` runs the same recognition
in-process with ``pft`` alone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import demo_wam

ROBOT = "demo1"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="learn the 2-D world's motions through the services and watch a "
                                           "simulated robot being recognized live")
    p.add_argument("--environment", choices=("static", "variable"), default="static")
    p.add_argument("--train", type=int, default=5, help="demonstrations per motion (default %(default)s)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--speed", type=float, default=2.0, help="replay speed of the simulated robot (default %(default)s)")
    p.add_argument("--offline", action="store_true", help="no services: recognize in-process with pft alone")
    demo_wam.add_args(p)
    p.set_defaults(func=run_demo)


def _bars(loglik: dict[str, float], width: int = 28, rows: int = 4) -> list[str]:
    """The leading labels as bars whose length is the posterior probability (:func:`pft.offer.posterior`)."""
    from pft.offer import posterior
    post = posterior(loglik)
    return [f"    {k:8s} {'#' * int(round(post[k] * width)):<{width}} {post[k]:5.2f}  ll={loglik[k]:9.2f}"
            for k in sorted(post, key=post.get, reverse=True)[:rows]]


def _trials(args: argparse.Namespace):
    """(motion, training demos, one test trial) for every motion of the 2-D world."""
    from pft.datasets import world2d
    for i, motion in enumerate(world2d.MOTIONS):
        demos = world2d.generate(motion, args.train + 1, environment=args.environment, rng=args.seed + i)
        yield motion, demos[:-1], demos[-1]


def run_demo(args: argparse.Namespace) -> int:
    if args.offline:
        return _offline(args)
    if args.wam:
        return demo_wam.run_wam(args)
    rc = _services(args)
    return demo_wam.run_wam(args) or rc


def _services(args: argparse.Namespace) -> int:
    from pft.recording import save_demo
    from services import client, schema
    from services.harness import Collector, LocalCluster

    with tempfile.TemporaryDirectory(prefix="pft-demo-") as tmp:
        print("starting library, learner and recognizer (zenoh on 127.0.0.1, SQLite in a temporary directory) ...",
              flush=True)
        with LocalCluster(tmp) as cluster:
            print(f"  services up; hub {cluster.hub}\n", flush=True)
            tests = {}
            for motion, demos, test in _trials(args):
                reply = client.learn_activity(cluster.session, schema.LearnRequest.of(motion, tuple(demos), n_envs=30,
                                                                                  seed=args.seed))
                tests[motion] = test
                print(f"learned {motion:7s} from {reply.n_demos} demos in {reply.elapsed_s:.2f} s; relevant: "
                      + ", ".join(r for r in reply.relevant if r.startswith("P")), flush=True)
            cluster.wait_counter("recognizer", "reloads", 1)
            collector = Collector(cluster.session, ROBOT)
            correct = 0
            for motion, trial in tests.items():
                path = save_demo(Path(tmp) / f"{motion}.jsonl", trial, label=motion, robot=ROBOT)
                correct += _replay(cluster, collector, motion, path, trial.n_steps, args.speed)
            collector.close()
    print(f"{correct}/{len(tests)} motions recognized correctly at the end; services stopped")
    return 0 if correct == len(tests) else 1


def _replay(cluster, collector, motion: str, path: Path, n_steps: int, speed: float) -> bool:
    """Run the simulated robot (the replay driver) through one trial and print the live likelihoods."""
    start = len(collector.messages)
    print(f"\nsimulated robot {ROBOT!r} performs {motion!r} ({n_steps} samples):", flush=True)
    err_path = path.with_suffix(".log")
    with open(err_path, "wb") as err:   # a file, not a pipe: a chatty driver must never block on it
        proc = subprocess.Popen([sys.executable, "-m", "pft_cli.main", "drive", "replay", str(path), "--robot", ROBOT,
                                 "--episodes", "--speed", str(speed), "--mode", "client", "--connect", cluster.hub],
                                stdout=subprocess.DEVNULL, stderr=err)
    shown = 0
    try:
        while proc.poll() is None:
            time.sleep(0.5)
            shown = _show(collector, start, shown)
        time.sleep(0.5)   # the last likelihoods are still on their way
        shown = _show(collector, start, shown)
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=10)
    msgs = collector.messages[start:]
    if proc.returncode != 0 or not msgs:
        err = err_path.read_text(errors="replace").strip().splitlines()[-3:]
        print(f"  -> no likelihoods received (replay exit code {proc.returncode}) {' '.join(err)}")
        return False
    best = msgs[-1].best
    print(f"  -> recognized as {best!r} after {len(msgs)} likelihood messages "
          f"({'right' if best == motion else 'WRONG'})", flush=True)
    return best == motion


def _show(collector, start: int, shown: int) -> int:
    msgs = collector.messages[start:]
    if len(msgs) > shown:
        last = msgs[-1]
        print(f"  sample {last.seq:3d}  t={last.t:4.1f}s  best={last.best}")
        print("\n".join(_bars(last.loglik)), flush=True)
    return len(msgs)


def _offline(args: argparse.Namespace) -> int:
    from pft import Recognizer, TaskLibrary

    lib, tests = TaskLibrary(), {}
    t0 = time.perf_counter()
    for motion, demos, test in _trials(args):
        entry = lib.learn_activity(motion, demos, n_envs=30, rng=args.seed)
        tests[motion] = test
        relevant = ", ".join(f"P.{v.mode}({v.name})" for v in entry.features.relevant() if v.kind == "P")
        print(f"learned {motion:7s} relevant: {relevant}")
    print(f"learned in {time.perf_counter() - t0:.1f} s")
    correct = 0
    for motion, trial in tests.items():
        print(f"\nexecuting {motion!r} ({trial.n_steps} samples):")
        res = None
        for res in Recognizer(lib, trial.initial_state()).run(trial):
            if res.step % 8 == 0 or res.step == trial.n_steps:
                print(f"  sample {res.step:3d}  t={res.t:4.1f}s  best={res.best}")
                print("\n".join(_bars(res.loglik)))
        correct += res.best == motion
        print(f"  -> recognized as {res.best!r} ({'right' if res.best == motion else 'WRONG'})")
    print(f"\n{correct}/{len(tests)} motions recognized correctly at the end")
    return 0 if correct == len(tests) else 1
