"""Small shared data for the core unit tests: hand-built demonstrations, no generator dependency.

``make_carry(n, seed)`` builds the thesis' "move box to bin" in a 2-D world
with four points (effector, box, bin, ball): the effector starts at the box
(up to a little noise), carries it to the bin along a curved minimum-jerk
reach and ends at the bin; box, bin and ball start at random places. So
relEffStart box and relEffEnd bin are relevant motion variables, and
relEffStart bin and everything involving the ball are not.

``running(target, *args)`` (imported as ``from conftest import running``) runs a simulator or driver loop
on a thread for the duration of a ``with`` block.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Callable, Iterator

import numpy as np
import pytest

from pft import Trajectory

CARRY_NAMES = ("effector", "box", "bin", "ball")


def _min_jerk(n: int) -> np.ndarray:
    """Minimum-jerk phase from 0 to 1 over ``n`` samples, shape (n,)."""
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _carry_demo(rng: np.random.Generator, noise: float) -> Trajectory:
    """One demonstration: P (n_steps, 4, 2) with n_steps in 25..35, D["grip"] = 1 throughout."""
    n = int(rng.integers(25, 36))
    box = rng.uniform([0.0, 0.0], [2.0, 2.0])
    bin_ = rng.uniform([4.0, 0.0], [6.0, 3.0])
    ball = rng.uniform([0.0, 4.0], [6.0, 6.0])
    s = _min_jerk(n)[:, None]
    span = bin_ - box
    normal = np.array([-span[1], span[0]]) / np.linalg.norm(span)
    bump = rng.uniform(0.2, 0.4) * np.sin(np.pi * s)
    eff = box + s * span + bump * normal + rng.normal(0.0, noise, (n, 2))
    P = np.empty((n, 4, 2))
    P[:, 0] = eff
    P[:, 1] = eff  # the box is carried
    P[:, 2] = bin_
    P[:, 3] = ball
    return Trajectory.from_arrays(np.arange(n) * 0.1, P, names=CARRY_NAMES, D={"grip": np.ones(n)})


@pytest.fixture(scope="session")
def make_carry() -> Callable[..., list[Trajectory]]:
    """``make_carry(n, seed=0, noise=0.01)``: ``n`` seeded "move box to bin" demonstrations."""
    def make(n: int, seed: int = 0, noise: float = 0.01) -> list[Trajectory]:
        rng = np.random.default_rng(seed)
        return [_carry_demo(rng, noise) for _ in range(n)]
    return make


@pytest.fixture(scope="session")
def carry(make_carry) -> list[Trajectory]:
    """Eight seeded "move box to bin" demonstrations (trajectories are read-only)."""
    return make_carry(8)


@contextlib.contextmanager
def running(target: Callable[..., object], *args: object, **kwargs: object) -> Iterator[threading.Event]:
    """``target(stop, *args, **kwargs)`` on a daemon thread during the block; then ``stop`` is set and joined."""
    stop = threading.Event()
    thread = threading.Thread(target=target, args=(stop, *args), kwargs=kwargs, daemon=True)
    thread.start()
    try:
        yield stop
    finally:
        stop.set()
        thread.join(2.0)
