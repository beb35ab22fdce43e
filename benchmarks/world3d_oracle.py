"""The prefix oracle of :mod:`benchmarks.prefix_oracle` in the 3-D tabletop world (issue 11): how much of
each world3d motion's beginning is ambiguous at all.

For every test motion of ``pft bench world3d`` (the same motions, seeds and scenes) the oracle draws
:data:`benchmarks.prefix_oracle.ORACLE_DEMOS` fresh demonstrations of *every* motion in the test's own
scene (the generator's true distribution there, which no recognizer is given) and labels each prefix by
k-NN open-end DTW (:func:`benchmarks.prefix_oracle.nearest_labels`). ``pft bench world3d --methods
pft,oracle`` runs it beside pft.

Features per sample (:func:`features`), each channel in a unit of the generator's own default spread
(:class:`pft.datasets.handpath.Variability`), so that one unit of any channel is about as unusual:

- the time since the test's first sample, s, over :data:`TIME_UNIT` (a recognizer knows it online);
- the effector's world position, m, over :data:`POSITION_UNIT` (the σ of a demonstration's start);
- its quaternion over :data:`ORIENTATION_UNIT`, the chord ``2 sin(θ/4)`` between two unit quaternions
  θ apart for θ twice the σ of the hand's yaw, compared sign-invariantly by the DTW kernel;
- the gripper (0 open / 1 closed) over :data:`GRIPPER_UNIT`.

The time channel and the factor 2 on the yaw were chosen on validation seeds 1-2 (4 tests per
motion) over no time channel, 0.5 s and 1 s, and factors 1 and 4: they raise the estimate.

An estimate, not a proof: a better classifier of the same prefixes could beat k-NN by a little; a
recognizer learned from ten demonstrations in other scenes does not see the test's scene's own
distribution.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from benchmarks.prefix_oracle import ORACLE_DEMOS, nearest_labels
from benchmarks.recognition import Outcome, Tally, _at
from benchmarks.report import Table
from pft.datasets.handpath import Variability

TIME_UNIT = 0.25                                           # s
POSITION_UNIT = Variability().start                        # m
ORIENTATION_UNIT = 2.0 * np.sin(2.0 * Variability().yaw / 4.0)   # quaternion chord
GRIPPER_UNIT = 0.25                                        # a gripper mismatch weighs 4 position units
QUATERNION = 4                                             # first quaternion channel of :func:`features`
SEES = ("time, effector position, quaternion (sign-invariant) and gripper in units of the generator's spread; "
        f"k-NN over {ORACLE_DEMOS} fresh demos per motion drawn in the test's own scene (an estimate of the "
        "ceiling, not a proof)")


def features(traj) -> np.ndarray:
    """``(n_steps, 9)``: time since the first sample / :data:`TIME_UNIT`, effector position /
    :data:`POSITION_UNIT`, quaternion / :data:`ORIENTATION_UNIT`, gripper / :data:`GRIPPER_UNIT` of a
    world3d trajectory."""
    return np.hstack([(traj.t - traj.t[0])[:, None] / TIME_UNIT, traj.P[:, 0] / POSITION_UNIT,
                      traj.Q[:, 0] / ORIENTATION_UNIT, traj.D["gripper"][:, None] / GRIPPER_UNIT])


def with_scenes(motion: str, n: int, noise: float, rng: np.random.Generator) -> tuple[list, list]:
    """``(trajectories, scenes)``: what :func:`pft.datasets.world3d.generate` draws for ``motion`` on
    ``rng`` in random scenes, and the scene of each (replayed through the same :func:`trials`)."""
    from pft.datasets import world3d
    from pft.datasets.trials import trials
    variability = world3d.Variability().scaled(noise)
    scenes: list = []

    def scene(r: np.random.Generator):
        scenes.append(world3d.random_environment(r))
        return scenes[-1]
    trajs = trials(n, "env", "random", {"random": scene},
                   lambda s, r: world3d.demonstrate(motion, s, variability=variability, rng=r), rng)
    return trajs, scenes


def scenes_of(motions: Sequence[str], n_train: int, tests: dict, seed: int, noise: float) -> dict[str, list]:
    """motion → the scene of each of ``tests[motion]`` (the last of ``n_train + len(tests)`` demonstrations
    seeded as ``pft bench world3d`` seeds them); ValueError if a replayed test differs from the bench's."""
    seeds = np.random.SeedSequence(seed).spawn(len(motions))
    out = {}
    for motion, ss in zip(motions, seeds):
        trajs, scenes = with_scenes(motion, n_train + len(tests[motion]), noise, np.random.default_rng(ss))
        for a, b in zip(trajs[n_train:], tests[motion]):
            if a.P.shape != b.P.shape or not np.array_equal(a.P, b.P):
                raise ValueError(f"tests[{motion!r}]: not the demonstrations seed {seed} generates")
        out[motion] = scenes[n_train:]
    return out


def references(motions: Sequence[str], scene, noise: float, rng: np.random.Generator,
               n: int = ORACLE_DEMOS) -> dict[str, list[np.ndarray]]:
    """motion → :func:`features` of ``n`` fresh demonstrations of it in ``scene``."""
    from pft.datasets import world3d
    variability = world3d.Variability().scaled(noise)
    return {m: [features(world3d.demonstrate(m, scene, variability=variability, rng=rng)) for _ in range(n)]
            for m in motions}


def oracle_labels(test, refs: dict[str, list[np.ndarray]]) -> list[str]:
    """The oracle's label after every sample of ``test`` against :func:`references` ``refs``."""
    return nearest_labels(features(test), refs, QUATERNION)


def evaluate(tests: dict, scenes: dict, seed: int, noise: float, tally: Tally, n: int = ORACLE_DEMOS,
             motions: Sequence[str] | None = None) -> None:
    """The oracle on every test (motion → trajectories, ``scenes`` motion → their scenes) into
    ``tally`` as method ``"oracle"``, against references of every motion of ``tests``; only the tests of
    ``motions`` (default all). Each test draws its references from its own seed (``seed``, its motion's
    index, its own), so a subset gives what the whole run gives on it. The time per sample is the
    test's (drawing included) over its samples."""
    every = list(tests)
    for motion in every if motions is None else motions:
        for i, (traj, scene) in enumerate(zip(tests[motion], scenes[motion])):
            rng = np.random.default_rng([seed, 1, every.index(motion), i])
            t0 = time.perf_counter()
            labels = oracle_labels(traj, references(every, scene, noise, rng, n))
            tally.add("oracle", Outcome(motion, labels, [(time.perf_counter() - t0) / len(labels)] * len(labels)))


def table(name: str, methods: Sequence[str], motions: Sequence[str], results: dict) -> Table:
    """Per motion and total: right at 25 % and 50 % of the motion and % of samples right, per method."""
    cols = [f"{k}_{m}" for k in ("@25", "@50", "%") for m in methods]
    out = Table(f"{name}: right at 25 % / 50 % of the motion and % of samples right (oracle: an estimate of "
                "the ceiling by k-NN over fresh demos from the true distribution in each test's scene, not a proof)",
                ["motion"] + cols)
    for motion in list(motions) + ["total"]:
        r = [results[m][motion] for m in methods]
        out.add(motion, *[x["acc@25"] for x in r], *[x["acc@50"] for x in r], *[x["pct_time"] for x in r])
    return out


def at_25(outcomes: list[Outcome]) -> list[bool]:
    """Whether each outcome's label is right after 25 % of its samples (the ``acc@25`` rule)."""
    return [o.labels[_at(0.25, len(o.labels))] == o.truth for o in outcomes]


def pft_misses(train: dict, tests: dict, tally: Tally, seed: int, n_envs: int | None) -> Table:
    """The tests the oracle (``tally``'s ``"oracle"`` outcomes) gets right after 25 % of their samples and
    pft does not: what pft (its defaults, learned from ``train`` as ``fit_pft`` learns it; its decision
    rule changes no label) takes them for there, its log-likelihood margin over the truth (nats) and the
    matched progress of both tubes."""
    from pft import Recognizer, TaskLibrary
    lib = TaskLibrary()
    for motion, demos in train.items():
        lib.learn_activity(motion, demos, rng=seed, **({} if n_envs is None else {"n_envs": n_envs}))
    out = Table("world3d: tests the oracle gets right at 25 % and pft does not (pft's label there, its margin "
                "over the truth in nats, matched progress of both tubes)",
                ["truth", "test", "pft label", "margin", "progress truth", "progress label"])
    for motion, trials in tests.items():
        for i, (traj, oracle_ok) in enumerate(zip(trials, at_25(tally.outcomes["oracle"][motion]))):
            if not oracle_ok:
                continue
            rec = Recognizer(lib, traj.initial_state())
            for state in list(traj.states())[:_at(0.25, traj.n_steps) + 1]:
                result = rec.update(state)
            if result.best == motion:
                continue
            ll, progress = result.loglik, result.progress
            out.add(motion, i, result.best, ll[result.best] - ll[motion], progress[motion],
                    progress.get(result.best, float("nan")))
    return out
