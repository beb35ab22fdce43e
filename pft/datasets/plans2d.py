"""The 2-D plan world of thesis sec. 7.2: multi-activity plans among a box, a bin and a ball.

Built on :mod:`pft.datasets.world2d` (same points :data:`~pft.datasets.world2d.NAMES`,
units, sample period, environments and human-like timing
:func:`~pft.datasets.world2d.move_along`). The effector starts empty
handed at a random place, reaches objects, carries them (a grasped object
moves rigidly with the effector, at a small random grasp offset), releases
them and, as in the thesis' user interface, ends each trial with a "done"
motion toward a save button in the upper right (:data:`DONE_POINT`, missed
by σ :data:`DONE_SPREAD`).

Activities (:data:`ACTIVITIES`) and the two plans (:data:`PLANS`):

``box_bin_ball_x``  "box to bin, ball to x" = reach_box, box_to_bin, reach_ball, ball_to_x, done_ball
``box_x_bin``       "box to x, then bin"   = reach_box, box_to_x, box_to_bin, done_box

Environments (:func:`plan_environment`) are those of world2d with the bin and
the ball also kept :data:`MIN_CARRY` units away from x.

Trials carry the discrete channel ``D["key"]`` (:mod:`pft.plan.keyframes`):
all zeros, except in the first ``n_keyed`` trials of :func:`generate_plan`,
where it marks the true activity boundaries. The true boundaries of every
trial are kept in :attr:`PlanTrial.truth` for scoring.

Between activities the hand pauses for 0–:data:`BOUNDARY_DWELL` samples
(grasping, releasing); the true boundary is the last sample of the pause,
where the next motion begins.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from ..plan.keyframes import KEY
from ..trajectory import Trajectory
from .world2d import SAMPLE_PERIOD, WORKSPACE, X_POINT, Environment, Variability, move_along, random_environment

PLANS: dict[str, tuple[str, ...]] = {
    "box_bin_ball_x": ("reach_box", "box_to_bin", "reach_ball", "ball_to_x", "done_ball"),
    "box_x_bin": ("reach_box", "box_to_x", "box_to_bin", "done_box"),
}
# activity -> (object carried or None, target)
ACTIVITIES: dict[str, tuple[str | None, str]] = {
    "reach_box": (None, "box"), "box_to_bin": ("box", "bin"), "box_to_x": ("box", "x"),
    "reach_ball": (None, "ball"), "ball_to_x": ("ball", "x"), "done_ball": (None, "done"),
    "done_box": (None, "done"),
}
DONE_POINT = np.array([9.3, 7.3])   # the "save" button, upper right of the 10 × 8 workspace
DONE_SPREAD = 0.25                  # σ of where the done motion ends, units
BOUNDARY_DWELL = 1                  # pause samples at each end of an activity, at most
_START_CLEARANCE = 2.0              # effector start to box, units
MIN_CARRY = 2.0                     # bin and ball to x, units


@dataclass(frozen=True, eq=False)
class PlanTrial:
    """One demonstration of a plan.

    Attributes
    ----------
    plan : str
    traj : Trajectory, points world2d.NAMES, 2-D, ``D["key"]`` (keyframes or zeros)
    truth : ndarray of shape (n_activities − 1,), the true keyframes
    keyed : bool, whether ``traj`` carries its keyframes
    env : Environment, the initial object positions
    """

    plan: str
    traj: Trajectory
    truth: np.ndarray
    keyed: bool
    env: Environment


def check_plan(plan: str) -> tuple[str, ...]:
    if plan not in PLANS:
        raise ValueError(f"plan: expected one of {sorted(PLANS)}, got {plan!r}")
    return PLANS[plan]


def plan_environment(rng: np.random.Generator | int | None = None) -> Environment:
    """A :func:`~pft.datasets.world2d.random_environment` whose bin and ball are also at least
    :data:`MIN_CARRY` units from x, so that every carry of the plans is a real move (a bin next to x
    makes "box to x" and "box to bin" the same motion, thesis sec. 7.1.1)."""
    rng = np.random.default_rng(rng)
    while True:
        env = random_environment(rng)
        if min(np.linalg.norm(env.bin - X_POINT), np.linalg.norm(env.ball - X_POINT)) >= MIN_CARRY:
            return env


def random_start(env: Environment, rng: np.random.Generator) -> np.ndarray:
    """An effector start in the workspace, at least 2 units from the box (rejection sampling)."""
    while True:
        p = rng.uniform([0.5, 0.5], WORKSPACE - 0.5)
        if np.linalg.norm(p - env.box) >= _START_CLEARANCE:
            return p


def _target(name: str, objects: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    if name == "done":
        return DONE_POINT + rng.normal(0.0, DONE_SPREAD, size=2)
    return objects[name].copy()


def perform(activities: Sequence[str], env: Environment, start: np.ndarray, *,
            variability: Variability = Variability(), rng: np.random.Generator | int | None = None
            ) -> tuple[Trajectory, np.ndarray]:
    """The effector performing ``activities`` one after the other from ``start`` in ``env``.

    Returns
    -------
    traj : Trajectory, points world2d.NAMES, no channels
    keyframes : ndarray of shape (len(activities) − 1,), the true boundaries
    """
    rng = np.random.default_rng(rng)
    for a in activities:
        if a not in ACTIVITIES:
            raise ValueError(f"activities: unknown activity {a!r}; expected one of {sorted(ACTIVITIES)}")
    objects = {k: np.asarray(v, float).copy() for k, v in env.objects().items()}
    names = ("effector",) + tuple(objects)
    pause = replace(variability, dwell=min(variability.dwell, BOUNDARY_DWELL))
    eff = np.asarray(start, float)
    frames: list[np.ndarray] = []   # (n_i, B, 2) per activity
    for a in activities:
        held, target = ACTIVITIES[a]
        goal = _target(target, objects, rng)
        if held is None:
            # reaching: the hand aims at the object at a small grasp offset (or at the done button)
            aim = rng.normal(0.0, variability.grasp, size=2) if target != "done" else np.zeros(2)
        else:
            # carrying: the object keeps the offset at which the hand actually closed on it
            aim = eff - objects[held]
        path = move_along(eff, [((goal + aim)[None], 0.0)], variability=pause, rng=rng)
        block = np.empty((len(path), len(names), 2))
        for b, name in enumerate(names[1:], start=1):
            block[:, b] = objects[name]
        block[:, 0] = path
        if held is not None:
            b = names.index(held)
            block[:, b] = path - aim
            objects[held] = block[-1, b].copy()
        eff = path[-1]
        frames.append(block if not frames else block[1:])   # the first sample repeats the last one
    lengths = np.array([len(f) for f in frames])
    keyframes = np.cumsum(lengths)[:-1] - 1
    P = np.concatenate(frames, axis=0)
    noise = rng.normal(0.0, variability.sensor, size=P.shape)
    moving = np.ptp(P, axis=0).max(axis=-1) > 0   # sensor noise on what moves; still points are exact
    P = P + noise * moving[None, :, None]
    t = np.arange(len(P)) * SAMPLE_PERIOD
    return Trajectory.from_arrays(t, P, names=names), keyframes


def demonstrate_plan(plan: str, env: Environment, *, keyed: bool = False,
                     variability: Variability = Variability(),
                     rng: np.random.Generator | int | None = None) -> PlanTrial:
    """One trial of ``plan`` in ``env`` from a random effector start."""
    activities = check_plan(plan)
    rng = np.random.default_rng(rng)
    traj, truth = perform(activities, env, random_start(env, rng), variability=variability, rng=rng)
    key = np.zeros(traj.n_steps, dtype=np.int64)
    if keyed:
        key[truth] = 1
    return PlanTrial(plan, traj.with_channels(D={KEY: key}), truth, keyed, env)


def generate_plan(plan: str, n: int = 50, *, n_keyed: int = 3, noise: float = 1.0,
                  rng: np.random.Generator | int | None = None) -> list[PlanTrial]:
    """``n`` trials of ``plan`` (sec. 7.2: 50, of which 3 keyframed), each in a new random environment.

    The first ``n_keyed`` trials carry their keyframes. Same seed → identical arrays.
    """
    check_plan(plan)
    if int(n) != n or n < 1:
        raise ValueError(f"n: expected a positive integer, got {n!r}")
    if int(n_keyed) != n_keyed or not 0 <= n_keyed <= n:
        raise ValueError(f"n_keyed: expected an integer in 0..{n}, got {n_keyed!r}")
    variability = Variability().scaled(noise)
    rng = np.random.default_rng(rng)
    return [demonstrate_plan(plan, plan_environment(rng), keyed=i < n_keyed, variability=variability, rng=rng)
            for i in range(int(n))]


def generate_activity(activity: str, n: int, *, noise: float = 1.0,
                      rng: np.random.Generator | int | None = None) -> list[Trajectory]:
    """``n`` stand-alone demonstrations of one activity (for a library that already knows it).

    Each starts in the state the activity starts in within its plans: a fresh
    random environment and effector start for ``reach_box``; otherwise the
    preceding activities of the first plan containing it are performed first
    and cut off, so objects are where that plan leaves them.
    """
    if activity not in ACTIVITIES:
        raise ValueError(f"activity: expected one of {sorted(ACTIVITIES)}, got {activity!r}")
    plan = next(p for p in PLANS.values() if activity in p)
    i = plan.index(activity)
    variability = Variability().scaled(noise)
    rng = np.random.default_rng(rng)
    out = []
    for _ in range(int(n)):
        env = plan_environment(rng)
        traj, k = perform(plan[:i + 1], env, random_start(env, rng), variability=variability, rng=rng)
        out.append(traj.slice(int(k[-1]) if i else 0, traj.n_steps))
    return out
