"""`pft demo`: learn the seven motions of the thesis' 2-D world and recognize new executions live."""

from __future__ import annotations

import argparse
import sys
import time


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="learn the 2-D world's motions and watch live recognition")
    p.add_argument("--environment", choices=("static", "variable"), default="static")
    p.add_argument("--train", type=int, default=5, help="demonstrations per motion (default 5)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--every", type=int, default=6, help="print the likelihoods every N samples")
    p.set_defaults(func=run_core_demo)


def _bars(loglik: dict[str, float], width: int = 28) -> list[str]:
    """One line per label: a bar whose length is the posterior probability (softmax of log likelihoods)."""
    import numpy as np
    labels = list(loglik)
    ll = np.array([loglik[k] for k in labels])
    post = np.exp(ll - ll.max())
    post /= post.sum()
    order = np.argsort(-post)
    return [f"    {labels[i]:8s} {'#' * int(round(post[i] * width)):<{width}} {post[i]:5.2f}  ll={ll[i]:9.2f}"
            for i in order[:4]]


def run_core_demo(args: argparse.Namespace) -> int:
    from pft import Recognizer, TaskLibrary
    from pft.datasets import world2d

    print(f"Learning {len(world2d.MOTIONS)} motions from {args.train} demonstrations each "
          f"({args.environment} environment) ...", flush=True)
    lib = TaskLibrary()
    t0 = time.perf_counter()
    tests = {}
    for i, motion in enumerate(world2d.MOTIONS):
        demos = world2d.generate(motion, args.train + 1, environment=args.environment, rng=args.seed + i)
        entry = lib.learn_activity(motion, demos[:-1], n_envs=30, rng=args.seed)
        tests[motion] = demos[-1]
        relevant = ", ".join(f"{v.kind}.{v.mode}({v.name})" for v in entry.features.relevant() if v.kind == "P")
        print(f"  {motion:7s} relevant: {relevant}")
    print(f"learned in {time.perf_counter() - t0:.1f} s\n")
    correct = 0
    for motion, trial in tests.items():
        rec = Recognizer(lib, trial.initial_state())
        print(f"executing {motion!r} ({trial.n_steps} samples):")
        res = None
        for res in rec.run(trial):
            if res.step % args.every == 0 or res.step == trial.n_steps:
                print(f"  t={res.t:4.1f}s best={res.best}")
                print("\n".join(_bars(res.loglik)))
        correct += res.best == motion
        print(f"  -> recognized as {res.best!r} ({'right' if res.best == motion else 'WRONG'})\n")
    print(f"{correct}/{len(tests)} motions recognized correctly at the end")
    sys.stdout.flush()
    return 0 if correct == len(tests) else 1
