"""`pft warm`: compile pft's numba kernels into numba's on-disk cache, so no service compiles at its first start.

Every kernel is ``@njit(cache=True)``; numba writes the machine code beside the module (``__pycache__``),
or under ``NUMBA_CACHE_DIR`` when that is set. `make demo` and `make test` run this after installing. It
runs what a deployment's first minutes run: the recognizer's warm-up (one recognition per channel layout),
a small world2d task learned (and calibrated, as the learner does) and recognized, and a small plan learned
and recognized as the recognizer service does. Left out, the plan recognizer's kernels compiled at a fresh
install's first plan episode, and that robot's samples all waited for it (seconds; tens on a busy machine).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def cache_dir() -> Path:
    """Where numba caches pft's kernels: ``NUMBA_CACHE_DIR``, else the package's ``__pycache__``."""
    import pft
    override = os.environ.get("NUMBA_CACHE_DIR")
    return Path(override) if override else Path(pft.__file__).parent / "__pycache__"


def warm() -> float:
    """Compile (or load) the kernels; the seconds it took."""
    from pft import Recognizer, TaskLibrary
    from pft.datasets import world2d
    from pft.open_set import MIN_DEMOS
    from services.recognizer import warm_up

    start = time.perf_counter()
    warm_up()
    library = TaskLibrary()
    # MIN_DEMOS: enough for the calibration (pft.open_set), whose kernels the learner runs on every task
    library.learn_activity("left", world2d.generate("left", MIN_DEMOS, rng=0), n_envs=2, rng=0)
    demo = world2d.generate("left", 1, rng=1)[0]
    recognizer = Recognizer(library, demo.state(0))
    for i in range(0, len(demo), max(1, len(demo) // 10)):
        recognizer.update(demo.state(i))
    warm_plans()
    return time.perf_counter() - start


def warm_plans(plan: str = "box_x_bin") -> None:
    """Learn a small plan of :mod:`pft.datasets.plans2d` and recognize a few samples of it with the recognizer
    service's builder (activities and plans, :func:`services.recognizer.build_recognizer`)."""
    from pft import TaskLibrary
    from pft.datasets.plans2d import PLANS, generate_activity, generate_plan
    from pft.plan import learn_plan
    from pft.recognize import TAU
    from services.recognizer import build_recognizer

    library = TaskLibrary()
    for i, activity in enumerate(PLANS[plan]):
        library.learn_activity(activity, generate_activity(activity, 3, rng=i), n_envs=2, rng=0)
    trials = generate_plan(plan, 3, n_keyed=3, rng=0)   # all keyframed: no vote, no validation asked
    learn_plan(library, plan, [trial.traj for trial in trials], n_envs=2, rng=0)
    demo = generate_plan(plan, 1, n_keyed=0, rng=1)[0].traj
    recognizer = build_recognizer(library, demo.state(0), TAU)
    for i in range(3):
        recognizer.update(demo.state(i))


def _run(args: argparse.Namespace) -> int:
    where = cache_dir()
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"numba cache {where} is not writable ({exc}); set NUMBA_CACHE_DIR to a directory that is")
    if not os.access(where, os.W_OK):
        raise OSError(f"numba cache {where} is not writable; set NUMBA_CACHE_DIR to a directory that is")
    seconds = warm()
    kernels = len(list(where.rglob("*.nbi")))
    print(f"pft warm: {kernels} compiled kernels cached in {where} ({seconds:.1f} s)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("warm", help="compile the numba kernels into the on-disk cache (after install)")
    p.set_defaults(func=_run)
