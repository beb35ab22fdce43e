"""Realistic tubes for the execution tests: world3d activities learned from 8 demonstrations, generalized
to a scene no demonstration used (``learned(motion)``, cached per motion)."""

from __future__ import annotations

import functools

from pft import FlowTube, TaskEntry, TaskLibrary
from pft.datasets import world3d
from pft.trajectory import State

SCENE_SEED = 1234   # the test scene; the demonstrations use seeds 0..


@functools.lru_cache(maxsize=None)
def learned(motion: str) -> TaskEntry:
    """``motion`` learned from 8 world3d demonstrations in random scenes (10 pre-learned environments)."""
    return TaskLibrary().learn_activity(motion, world3d.generate(motion, 8, rng=0), n_envs=10, rng=0,
                                        calibrate=False)


@functools.lru_cache(maxsize=None)
def scene(motion: str) -> State:
    """The initial state of a new demonstration of ``motion`` in a new random scene."""
    env = world3d.random_environment(SCENE_SEED)
    return world3d.demonstrate(motion, env, rng=SCENE_SEED).initial_state()


def tube(motion: str) -> FlowTube:
    """``motion``'s tube for :func:`scene`."""
    return learned(motion).tube_for(scene(motion))
