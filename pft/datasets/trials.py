"""Sets of simulated demonstrations: ``n`` trials of one motion, each in a scene of its own or all in one."""

from __future__ import annotations

from typing import Callable, Mapping, TypeVar

import numpy as np

from ..trajectory import Trajectory

Scene = TypeVar("Scene")


def trials(n: int, field: str, kind: str, scenes: Mapping[str, Callable[[np.random.Generator], Scene]],
           demonstrate: Callable[[Scene, np.random.Generator], Trajectory],
           rng: np.random.Generator | int | None) -> list[Trajectory]:
    """``n`` demonstrations ``demonstrate(scene, rng)``, each in a new ``scenes[kind](rng)``.

    ``field`` names the scene argument in errors; scenes and demonstrations draw from one generator in
    turn, so the same seed gives the same trials.
    """
    if kind not in scenes:
        raise ValueError(f"{field}: expected one of {tuple(scenes)}, got {kind!r}")
    if int(n) != n or n < 0:
        raise ValueError(f"n: expected a non-negative integer, got {n!r}")
    rng = np.random.default_rng(rng)
    scene = scenes[kind]
    return [demonstrate(scene(rng), rng) for _ in range(int(n))]
