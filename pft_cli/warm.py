"""`pft warm`: compile pft's numba kernels into numba's on-disk cache, so no service compiles at its first start.

Every kernel is ``@njit(cache=True)``; numba writes the machine code beside the module (``__pycache__``),
or under ``NUMBA_CACHE_DIR`` when that is set. `make demo` and `make test` run this after installing. It
runs what a deployment's first minutes run: the recognizer's warm-up (one recognition per channel layout)
and a small world2d task learned and recognized. Plan recognition's kernels compile at a library's first
plan and are cached from then on.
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
    from services.recognizer import warm_up

    start = time.perf_counter()
    warm_up()
    library = TaskLibrary()
    library.learn_activity("left", world2d.generate("left", 4, rng=0), n_envs=2, rng=0)
    demo = world2d.generate("left", 1, rng=1)[0]
    recognizer = Recognizer(library, demo.state(0))
    for i in range(0, len(demo), max(1, len(demo) // 10)):
        recognizer.update(demo.state(i))
    return time.perf_counter() - start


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
