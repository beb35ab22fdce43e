"""Hybrid 3-D tasks (issue 11): online recognition in the tabletop world of :mod:`pft.datasets.world3d`.

``pft bench wam``
    Table 7.3's protocol: the five WAM motions, 10 demonstrations each in
    the one fixed environment, two 5/5 cross-validations (train on the first
    five and test the last five, then the other way round): 50 tests.
``pft bench world3d``
    Every motion of :data:`pft.datasets.world3d.MOTIONS` (WAM, PR2 and the
    one-difference pairs), every demonstration in its own random scene (random
    layout, placement and yaw about the vertical); 10 training and 20 test
    demonstrations per motion.

Methods, in the same run on the same data: ``pft`` (one activity per motion,
``TaskLibrary.learn_activity`` + ``Recognizer``), ``pft_free`` (the same with the thesis'
free n*, ``progress="free"``), ``pft_paced`` (the same with the furthest point of n* at a bounded
pace, ``progress="paced"``), ``pft_monotone`` (the band behind n*'s furthest point,
``progress="monotone"``; pft's band trails the DTW column's open end), ``hmm_vel`` (the HMM of
Martin et al., :class:`pft.baselines.hmm.HMMRecognizer`, 3 states × 6
mixtures, with velocity) and ``dtw`` (open-end DTW 1-NN,
:class:`pft.baselines.nearest.DTWNearest`); on request ``oracle`` (not a recognizer: the ceiling
estimate of :mod:`benchmarks.world3d_oracle`; in world3d with a table of the tests it gets right at 25 %
and pft does not; in wam its fresh demonstrations are drawn in the one fixed scene). Baseline features: the effector's
displacement from its start and its position relative to the initial
position of the objects the motions refer to (:data:`FRAMES`), world axes,
as :mod:`benchmarks.recognition` does in variable environments (absolute
position in the fixed one). Every method sees the gripper and the tool's
orientation, as pft does (:data:`SEES`): ``hmm_vel`` adds velocity, the
quaternion's components in the hemisphere of the execution's first sample
and the gripper (0/1) to the position features; ``dtw`` divides each
position feature by its spread over the training samples and also sees the
gripper (0/1) and the tool's axis (the third column of its rotation matrix,
which q and −q share).

Figures per method and motion (see :func:`benchmarks.recognition.summary`):
``correct``, ``n``, ``pct_time``, ``acc@25`` .. ``acc@100``, ``t_update_s``,
with a ``total`` row. ``--quick`` runs a smaller version for smoke tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Callable, Sequence

import numpy as np

from benchmarks.recognition import PFT_SCORING, Scorer, Tally, add_benches, build_report, evaluate, fit_pft, log
from benchmarks.report import Report, Table
from benchmarks import world3d_oracle

METHODS = ("pft", "pft_free", "pft_paced", "pft_monotone", "hmm_vel", "dtw", "oracle")
DEFAULT_METHODS = ("pft", "pft_free", "hmm_vel", "dtw")   # pft_paced, pft_monotone and oracle on request (--methods)
FRAMES = ("ball", "bin", "cup", "bowl", "spool", "post_left")   # objects the motions refer to
QUICK_MOTIONS = ("ball_to_bin", "reach", "grasp", "stir", "stir_cw")
TUNED = " (pft's progress and rest constants chosen on seeds 1-2 of both benches)"
GRIPPER_SCALE = 1.0   # the gripper's weight in dtw, in units of a standardized position feature
SEES = {"pft": "effector pose (position, velocity, quaternion) and gripper, normalized per scene by its motion "
               "variables",
        "pft_free": "as pft",
        "pft_paced": "as pft",
        "pft_monotone": "as pft",
        "hmm_vel": "effector position from its start and from the objects, velocity, quaternion, gripper",
        "dtw": "effector position from its start and from the objects (standardized), gripper, tool axis",
        "oracle": world3d_oracle.SEES}


def _spec(env: str, velocity: bool):
    from pft.baselines.hmm import FeatureSpec
    if env == "fixed":
        return FeatureSpec(velocity=velocity)
    return FeatureSpec(absolute=False, start=True, objects=FRAMES, velocity=velocity)


def _fit_hmm(train: dict, seed: int, quick: bool, env: str) -> Callable[[object], Scorer]:
    from pft.baselines.hmm import HMMRecognizer
    features = dataclasses.replace(_spec(env, True), orientation=True, discrete=("gripper",))
    model = HMMRecognizer(n_states=3, n_mix=6, features=features, n_iter=10 if quick else 30, rng=seed).fit(train)

    def factory(initial_state) -> Scorer:
        scorer = model.online(initial_state)
        return lambda state: scorer.best(scorer.update(state))
    return factory


def _hybrid(positions: np.ndarray, Q: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """dtw features (n, n_pos + 4): position features, the gripper, the tool axis (q and −q alike)."""
    from pft.geometry import quat_to_matrix
    axis = quat_to_matrix(Q)[..., 2]
    return np.hstack([positions, GRIPPER_SCALE * gripper[:, None], axis])


def _fit_dtw(train: dict, seed: int, quick: bool, env: str) -> Callable[[object], Scorer]:
    from pft.baselines.hmm import OnlineFeatures
    from pft.baselines.nearest import DTWNearest
    spec = _spec(env, False)
    feats = {m: [_hybrid(spec.of_trajectory(t), t.Q[:, 0], t.D["gripper"]) for t in trajs]
             for m, trajs in train.items()}
    stacked = np.vstack([X for Xs in feats.values() for X in Xs])
    scale = np.maximum(stacked.std(axis=0), 1e-9)
    n_pos = stacked.shape[1] - 4
    scale[n_pos:] = 1.0   # gripper and unit axis are already on a common scale
    model = DTWNearest().fit({m: [X / scale for X in Xs] for m, Xs in feats.items()})

    def factory(initial_state) -> Scorer:
        online = OnlineFeatures(spec, initial_state)
        model.start()

        def step(state) -> str:
            x = _hybrid(online(state)[None], state.Q[0][None], np.array([state.D["gripper"]]))[0]
            return model.labels_[int(np.argmax(model.update(x / scale)))]
        return step
    return factory


def _run_split(train: dict, tests: dict, methods: Sequence[str], seed: int, quick: bool, env: str,
               n_envs: int | None, tally: Tally) -> None:
    fits = {"pft": lambda: fit_pft(train, seed, quick, env, n_envs=n_envs),
            "pft_free": lambda: fit_pft(train, seed, quick, env, n_envs=n_envs, scoring=PFT_SCORING["pft_free"]),
            "pft_paced": lambda: fit_pft(train, seed, quick, env, n_envs=n_envs, scoring={"progress": "paced"}),
            "pft_monotone": lambda: fit_pft(train, seed, quick, env, n_envs=n_envs, scoring={"progress": "monotone"}),
            "hmm_vel": lambda: _fit_hmm(train, seed, quick, env),
            "dtw": lambda: _fit_dtw(train, seed, quick, env)}
    for method in methods:
        t0 = time.perf_counter()
        factory = fits[method]()
        t1 = time.perf_counter()
        evaluate(method, factory, tests, tally)
        log(f"  {method}: trained in {t1 - t0:.1f} s, tested in {time.perf_counter() - t1:.1f} s")


def _labels_at_25(name: str, methods: Sequence[str], motions: Sequence[str], tally: Tally) -> Table:
    """What each motion is taken for after 25 % of its samples (the ``acc@25`` column's misses), per method."""
    from benchmarks.recognition import _at
    table = Table(f"{name}: labels after 25 % of the motion (truth -> label: count)", ["method", "truth", "labels"])
    for method in methods:
        for motion in motions:
            counts: dict[str, int] = {}
            for o in tally.outcomes[method][motion]:
                label = o.labels[_at(0.25, len(o.labels))]
                counts[label] = counts.get(label, 0) + 1
            ranked = sorted(counts.items(), key=lambda kv: -kv[1])
            table.add(method, motion, ", ".join(f"{k}: {v}" for k, v in ranked))
    return table


def _sees(methods: Sequence[str]) -> str:
    """The note under the tables: what each method observes."""
    return "What each method sees: " + "; ".join(f"`{m}`: {SEES[m]}" for m in methods) + "."


def _methods(args: argparse.Namespace) -> list[str]:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not methods or set(methods) - set(METHODS):
        raise SystemExit(f"--methods: expected a comma-separated subset of {','.join(METHODS)}, got {args.methods!r}")
    return methods


def _generate(motions: Sequence[str], n: int, env: str, args: argparse.Namespace) -> dict:
    from pft.datasets.world3d import generate
    seeds = np.random.SeedSequence(args.seed).spawn(len(motions))
    return {m: generate(m, n, env=env, noise=args.noise, rng=np.random.default_rng(ss)) for m, ss in zip(motions, seeds)}


def oracle_fixed(tests: dict, seed: int, noise: float, tally: Tally, n: int = world3d_oracle.ORACLE_DEMOS) -> None:
    """The prefix oracle on ``tests`` (motion → trajectories) in the one fixed scene they were drawn in:
    ``n`` fresh demonstrations of every motion of ``tests`` there per test, into ``tally`` as ``"oracle"``."""
    from pft.datasets.world3d import fixed_environment
    t0 = time.perf_counter()
    scenes = {m: [fixed_environment()] * len(trajs) for m, trajs in tests.items()}
    world3d_oracle.evaluate(tests, scenes, seed, noise, tally, n)
    log(f"  oracle: tested in {time.perf_counter() - t0:.1f} s")


def run_wam(args: argparse.Namespace) -> Report:
    """Table 7.3: 5 motions × 10 demonstrations, one environment, two 5/5 cross-validations."""
    from pft.datasets.world3d import WAM_MOTIONS
    methods = _methods(args)
    data = _generate(WAM_MOTIONS, 10, "fixed", args)
    tally = Tally(notes=[_sees(methods)])
    folds = (0,) if args.quick else (0, 1)
    for fold in folds:
        first, second = {m: d[:5] for m, d in data.items()}, {m: d[5:] for m, d in data.items()}
        train, tests = (first, second) if fold == 0 else (second, first)
        log(f"wam fold {fold + 1}/{len(folds)}: 5 train / 5 test per motion, noise {args.noise:g}")
        _run_split(train, tests, [m for m in methods if m != "oracle"], args.seed + fold, args.quick, "fixed",
                   args.n_envs or 10, tally)
        if "oracle" in methods:
            oracle_fixed(tests, args.seed + fold, args.noise, tally)
    setup = "Table 7.3 protocol, fixed environment, two 5/5 cross-validations" + (" (quick: 1)" if args.quick else "")
    report = build_report("wam", f"wam: {setup}, noise x{args.noise:g}, seed {args.seed}{TUNED}", methods,
                          list(WAM_MOTIONS), tally)
    if "oracle" in methods:
        report.tables.append(world3d_oracle.table("wam", methods, list(WAM_MOTIONS), report.data["results"]))
    return report


def run_world3d(args: argparse.Namespace) -> Report:
    """Every motion, every demonstration in its own random scene; 10 train / 20 test per motion."""
    from pft.datasets.world3d import MOTIONS
    methods = _methods(args)
    motions = list(QUICK_MOTIONS if args.quick else MOTIONS)
    n_train, n_test = (5, 3) if args.quick else (10, 20)
    data = _generate(motions, n_train + n_test, "random", args)
    train = {m: d[:n_train] for m, d in data.items()}
    tests = {m: d[n_train:] for m, d in data.items()}
    log(f"world3d: {len(motions)} motions, {n_train} train / {n_test} test each, noise {args.noise:g}")
    tally = Tally(notes=[_sees(methods)])
    n_envs = args.n_envs or (10 if args.quick else None)
    _run_split(train, tests, [m for m in methods if m != "oracle"], args.seed, args.quick, "random", n_envs, tally)
    if "oracle" in methods:
        t0 = time.perf_counter()
        world3d_oracle.evaluate(tests, world3d_oracle.scenes_of(motions, n_train, tests, args.seed, args.noise),
                                args.seed, args.noise, tally)
        log(f"  oracle: tested in {time.perf_counter() - t0:.1f} s")
    setup = f"{n_train} training / {n_test} test demonstrations per motion, each in its own random scene"
    report = build_report("world3d", f"world3d: {setup}, noise x{args.noise:g}, seed {args.seed}{TUNED}", methods,
                          motions, tally)
    report.tables.append(_labels_at_25("world3d", methods, motions, tally))
    if "oracle" in methods:
        report.tables.append(world3d_oracle.table("world3d", methods, motions, report.data["results"]))
        if "pft" in methods:
            report.tables.append(world3d_oracle.pft_misses(train, tests, tally, args.seed, n_envs))
    return report


def register(sub: argparse._SubParsersAction) -> None:
    add_benches(sub, {
        "wam": ("Table 7.3: 5 WAM motions, one environment, 5/5 cross-validation, PFT vs HMM/DTW", run_wam),
        "world3d": ("hybrid 3-D motions, every demo in its own scene, PFT vs HMM/DTW", run_world3d)},
        DEFAULT_METHODS, choices=METHODS, n_envs=True)
