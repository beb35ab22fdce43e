"""`pft bench lasa`: online recognition of the LASA handwriting shapes, leave one demonstration out.

Protocol. For fold ``k`` (0..6) every shape is learned from its other six
demonstrations and demonstration ``k`` of every shape is recognized online,
one sample at a time; each method predicts a label after every sample. All
methods see the same splits and the same resampled demonstrations (pen
positions in mm, ``--n-samples`` samples per demonstration).

Environments (``--env``): ``clean`` uses the data set as recorded (every
motion ends at the origin); ``random`` places each demonstration, train and
test alike, in its own random environment
(:func:`pft.datasets.lasa.random_environment`: rotated, scaled, translated,
with the ``goal`` landmark where the pen ends). pft gets the pen and the
landmark, and normalizes every motion from start to goal. The baselines get
the pen relative to the landmark: in ``clean`` (the landmark is the origin)
the pen itself; in ``random``, for a fair comparison, in the frame the initial
state fixes the same way (:func:`initial_frame`: start→goal turned onto +x
and scaled to :data:`FRAME_SPAN`), since no baseline can undo the rotation
and scale of an environment on its own.

Methods: ``pft`` (one activity per shape, ``TaskLibrary.learn_activity``, then
``Recognizer(lib, held_out.initial_state())`` updated per sample; ``pft_time`` with ``prior="time"``,
``pft_spread`` with ``position_spread`` :data:`SPREAD`, ``pft_time_spread`` with both, ``pft_nested`` with
the prior and spread of :data:`NESTED_GRID` that score best on each fold's training demos left out in
turn, :func:`select_scoring`), ``dtw``
(open-end DTW 1-NN), ``euclid`` (Euclidean 1-NN on index-aligned prefixes),
``hmm`` and ``hmm_vel`` (left-to-right Gaussian HMM per shape on positions,
and on positions + per-step differences); see :mod:`pft.baselines`.

Why the time prior helps here. Every demonstration is resampled to ``--n-samples`` samples, so every tube
has the same number of steps N, and the thesis' prior ``log((n* + 1)/N)`` rewards the tube the DTW has
matched furthest, whatever its demonstrations' timing: early in Angle the slower Trapezoid's n* runs ahead
of Angle's, and the prior's few tenths of a nat are the whole margin. ``prior="time"`` asks instead whether
the tube's demonstrations were at n* at this elapsed time (:mod:`pft.progress_prior`), which a slow tube
matched ahead of its timing is not. The position spread (:func:`pft.tube_stack.widened`) treats the other
kind of early miss, a start drawn a few millimetres nearer a rival's (CShape and Sharpc), and the two
combine. Neither is pft's default: on world2d's validation seeds the time prior lowers the share of
execution time correct of variable-env and static-env, and the spread delays static-env's decisions.

Figures: accuracy of the top label after 25/50/75/100 % of the samples, the
mean over runs of the fraction of samples (from 5 % on) whose top label is
right, the worst shapes with what they are taken for, and the median wall
time of one update (all shapes scored), seconds.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from typing import Callable, Iterator, Mapping, Sequence

import numpy as np

from benchmarks import earliness
from benchmarks.report import Report, Table
from pft.datasets.lasa import ENV_SCALE, ENV_TRANSLATION

METHODS = ("pft", "pft_free", "pft_time", "pft_spread", "pft_time_spread", "pft_nested", "dtw", "euclid", "hmm",
           "hmm_vel", "teaser")   # also "pft_novel": without velocity; "pft_open": the calibrated open-set rule
FRACTIONS = (0.25, 0.5, 0.75, 1.0)
FROM_FRACTION = 0.05       # mean_frac_correct counts samples from 5 % of the motion on
QUICK_SHAPES = ("Angle", "CShape", "Sine")
QUICK_FOLDS = 2
DECISION_FOLDS = 3   # folds over the six training demos that calibrate pft's decision (two held out each)
TEASER_POINTS = {False: 10, True: 5}   # TEASER's classification points (full, --quick): its fit is slow
# 5-NN Euclidean slaves: the forest's fit (six per point) on 26 shapes takes minutes per fold; the
# demos are equal-length positions, where Euclidean neighbours are the euclid baseline's strength
TEASER_ESTIMATOR = "knn"
# LASA has one static goal, and every environment selects all six training demos (n_similar ≥ 6), so
# each shape gets one tube whatever n_envs is; a handful of environments only keeps learning cheap.
N_ENVS = 6
# pft_spread's and pft_time_spread's position_spread (pft.recognize): the one pft_nested picks on most folds
SPREAD = 0.1
# pft_nested's candidates, simplest first (a tie keeps the earlier): progress prior × position spread
NESTED_GRID = tuple({"prior": prior, "position_spread": spread}
                    for prior in ("thesis", "time") for spread in (0.0, 0.05, 0.1, 0.15, 0.2))
N_WORST = 6
ENVS = ("clean", "random")
ENV_STREAM = 11            # random environments draw from their own stream of the seed
# mm: start→goal length of the baselines' frame in random environments, about a drawing's, so the HMM's
# covariance floor (absolute, in squared units) weighs as it does on the clean data
FRAME_SPAN = 50.0


@dataclass
class Run:
    """One held-out demonstration recognized by one method."""

    shape: str
    fold: int
    predicted: list[str]       # top label after each sample
    update_s: list[float]      # wall time of each update
    decided: list[str | None] | None = None   # decided label after each sample (methods with a decision output)


class PftMethod:
    """pft: learn every shape as an activity, recognize with :class:`pft.Recognizer` under the options
    ``scoring`` (``prior``, ``progress``, ``position_spread``); its decision rule is calibrated on :data:`DECISION_FOLDS` folds
    of the training demonstrations and stored in the library."""

    def __init__(self, *, n_envs: int, velocity: bool = True, **scoring: str | float) -> None:
        self.n_envs, self.velocity, self.scoring = n_envs, velocity, scoring
        self.rules: list[str] = []

    def _learn(self, train: Mapping[str, Sequence], rng: np.random.Generator, calibrate: bool = True):
        from pft import TaskLibrary
        lib = TaskLibrary()
        for shape, demos in train.items():
            lib.learn_activity(shape, list(demos), n_envs=self.n_envs, rng=rng, velocity=self.velocity,
                               calibrate=calibrate)
        return lib

    def fit(self, train: Mapping[str, Sequence], rng: np.random.Generator) -> None:
        from pft.decision import calibrate_library, rule_of
        self.lib = calibrate_library(self._learn(train, rng), train, lambda subset: self._learn(subset, rng),
                                     DECISION_FOLDS, **self.scoring)
        self.rule = rule_of(self.lib)
        self.rules.append(f"{self.rule.margin:.3g}")

    def run(self, traj) -> tuple[list[str], list[float], list[str | None]]:
        from pft import Recognizer
        rec = Recognizer(self.lib, traj.initial_state(), decision=self.rule, **self.scoring)
        labels, times, decided = [], [], []
        for state in list(traj.states()):
            t0 = time.perf_counter()
            res = rec.update(state)
            times.append(time.perf_counter() - t0)
            labels.append(res.best)
            decided.append(res.decision.label)
        return labels, times, decided


class NestedPftMethod(PftMethod):
    """pft with the scoring (prior, position spread) of :data:`NESTED_GRID` that scores best on the fold's
    training demonstrations alone, each left out in turn (:func:`select_scoring`); ``chosen`` keeps each
    fold's pick."""

    def __init__(self, *, n_envs: int, grid: Sequence[Mapping[str, str | float]] = NESTED_GRID) -> None:
        super().__init__(n_envs=n_envs)
        self.grid = grid
        self.chosen: list[dict] = []

    def fit(self, train: Mapping[str, Sequence], rng: np.random.Generator) -> None:
        # inner libraries skip the open-set calibration: the thesis' unknown rule, the default, does not read it
        self.scoring = select_scoring(train, lambda subset: self._learn(subset, rng, calibrate=False), self.grid)
        self.chosen.append(dict(self.scoring))
        super().fit(train, rng)


def frac_correct(predicted: Sequence[str], shape: str) -> float:
    """The share of ``predicted`` (top labels, one per sample) from :data:`FROM_FRACTION` of the motion on
    that are ``shape``."""
    return float(np.mean([p == shape for p in predicted[_step(FROM_FRACTION, len(predicted)):]]))


def select_scoring(train: Mapping[str, Sequence], learn: Callable[[dict], object],
                   grid: Sequence[Mapping[str, str | float]]) -> dict:
    """The entry of ``grid`` (keyword arguments of :class:`pft.Recognizer`) with the highest mean
    :func:`frac_correct` when each demonstration number i of ``train`` (shape → demos, equally many) is
    recognized by the library ``learn`` makes of the others; the first of equals. No test demo is seen."""
    from pft import Recognizer
    n_demos = min(len(demos) for demos in train.values())
    if n_demos < 2 or not grid:
        raise ValueError(f"train, grid: need two demos per shape and a candidate, got {n_demos} and {len(grid)}")
    scores = np.zeros(len(grid))
    for i, inner_train, held_out in splits(train, range(n_demos)):
        lib = learn(inner_train)
        for c, scoring in enumerate(grid):
            for shape, traj in held_out.items():
                rec = Recognizer(lib, traj.initial_state(), **scoring)
                scores[c] += frac_correct([rec.update(state).best for state in traj.states()], shape)
    return dict(grid[int(np.argmax(scores))])


class TeaserMethod:
    """aeon's TEASER (:mod:`pft.baselines.teaser`) on the positions ``frame(traj)`` gives; it classifies
    at its points, so the time per sample is a test's total over its samples."""

    def __init__(self, frame: Callable[[object], np.ndarray], n_points: int) -> None:
        self.frame, self.n_points = frame, n_points

    def fit(self, train: Mapping[str, Sequence], rng: np.random.Generator) -> None:
        from pft.baselines.teaser import Teaser
        self.model = Teaser(n_points=self.n_points, estimator=TEASER_ESTIMATOR, rng=int(rng.integers(2 ** 31))).fit(
            {shape: [self.frame(d) for d in demos] for shape, demos in train.items()})

    def run(self, traj) -> tuple[list[str], list[float], list[str | None]]:
        t0 = time.perf_counter()
        [(labels, decided)] = self.model.run([self.frame(traj)])
        return labels, [(time.perf_counter() - t0) / len(labels)] * len(labels), decided


class BaselineMethod:
    """A :mod:`pft.baselines` classifier (``fit(dict)``, ``start()``, ``update(x)``) on the pen
    positions ``frame(traj)`` gives, ``(n_steps, 2)``: :func:`relative` or :func:`initial_frame`."""

    def __init__(self, make: Callable[[np.random.Generator], object],
                 frame: Callable[[object], np.ndarray]) -> None:
        self.make, self.frame = make, frame

    def fit(self, train: Mapping[str, Sequence], rng: np.random.Generator) -> None:
        self.model = self.make(rng)
        self.model.fit({shape: [self.frame(d) for d in demos] for shape, demos in train.items()})

    def run(self, traj) -> tuple[list[str], list[float]]:
        self.model.start()
        labels, times = [], []
        for x in self.frame(traj):
            t0 = time.perf_counter()
            scores = self.model.update(x)
            times.append(time.perf_counter() - t0)
            labels.append(self.model.labels_[int(np.argmax(scores))])
        return labels, times


def relative(traj) -> np.ndarray:
    """Pen positions relative to the goal landmark, ``(n_steps, 2)`` mm."""
    return np.asarray(traj.P[:, 0] - traj.P[:, traj.index("goal")])


def initial_frame(traj) -> np.ndarray:
    """Pen positions ``(n_steps, 2)`` in the frame that ``traj``'s initial state fixes: relative to the
    goal landmark, turned so that start→goal points along +x and scaled so that it is
    :data:`FRAME_SPAN` mm long (the start lands on (−FRAME_SPAN, 0), the goal on the origin)."""
    x = relative(traj)
    span = -x[0]                                  # goal − start
    length = float(np.hypot(*span))
    if not length > 0:
        raise ValueError("traj: the pen starts on the goal landmark, so start→goal fixes no frame")
    c, s = span / length
    turn = np.array([[c, s], [-s, c]])            # rotation by minus the heading of start→goal
    return (FRAME_SPAN / length) * x @ turn.T


def make_method(name: str, *, n_envs: int = N_ENVS, env: str = "clean", quick: bool = False):
    """The method called ``name`` (one of :data:`METHODS`) for the environments ``env`` (:data:`ENVS`)."""
    from pft.baselines.lr_hmm import LeftRightHMM
    from pft.baselines.nearest import DTWNearest, EuclideanNearest
    if env not in ENVS:
        raise ValueError(f"env: unknown environments {env!r}; known: {list(ENVS)}")
    frame = relative if env == "clean" else initial_frame
    makers = {
        "pft": lambda: PftMethod(n_envs=n_envs),
        "pft_free": lambda: PftMethod(n_envs=n_envs, progress="free"),
        "pft_time": lambda: PftMethod(n_envs=n_envs, prior="time"),
        "pft_spread": lambda: PftMethod(n_envs=n_envs, position_spread=SPREAD),
        "pft_time_spread": lambda: PftMethod(n_envs=n_envs, prior="time", position_spread=SPREAD),
        "pft_nested": lambda: NestedPftMethod(n_envs=n_envs),
        "pft_novel": lambda: PftMethod(n_envs=n_envs, velocity=False),
        "pft_open": lambda: PftMethod(n_envs=n_envs, rule="pft"),
        "teaser": lambda: TeaserMethod(frame, TEASER_POINTS[quick]),
        "dtw": lambda: BaselineMethod(lambda rng: DTWNearest(), frame),
        "euclid": lambda: BaselineMethod(lambda rng: EuclideanNearest(), frame),
        "hmm": lambda: BaselineMethod(lambda rng: LeftRightHMM(n_states=10, velocity=False, rng=rng), frame),
        "hmm_vel": lambda: BaselineMethod(lambda rng: LeftRightHMM(n_states=10, velocity=True, rng=rng), frame),
    }
    if name not in makers:
        raise ValueError(f"method: unknown method {name!r}; known: {list(makers)}")
    return makers[name]()


def splits(data: Mapping[str, Sequence], folds: Sequence[int]) -> Iterator[tuple[int, dict, dict]]:
    """``(fold, train, test)``: train holds every demo but number ``fold`` of each shape, test that one."""
    for k in folds:
        train = {s: [d for i, d in enumerate(demos) if i != k] for s, demos in data.items()}
        test = {s: demos[k] for s, demos in data.items()}
        yield k, train, test


def evaluate(methods: Mapping[str, object], data: Mapping[str, Sequence], folds: Sequence[int], *,
             seed: int = 0, log: Callable[[str], None] | None = None) -> tuple[dict[str, list[Run]], dict[str, float]]:
    """Run every method on every split; returns the runs and the learning time (s) per method."""
    runs = {name: [] for name in methods}
    learn_s = {name: 0.0 for name in methods}
    for k, train, test in splits(data, folds):
        for name, method in methods.items():
            t0 = time.perf_counter()
            method.fit(train, np.random.default_rng([seed, k]))
            learn_s[name] += time.perf_counter() - t0
            for shape, traj in test.items():
                runs[name].append(Run(shape, k, *method.run(traj)))
        if log is not None:
            log(f"fold {k} done ({', '.join(f'{n} {learn_s[n]:.1f} s' for n in methods)} learning so far)")
    return runs, learn_s


def _step(fraction: float, n_steps: int) -> int:
    """Index of the sample at which ``fraction`` of the motion has been seen."""
    return max(1, math.ceil(fraction * n_steps - 1e-9)) - 1


def _correct(run: Run) -> np.ndarray:
    return np.array([p == run.shape for p in run.predicted])


def summarize(runs: Sequence[Run]) -> dict[str, float]:
    """The JSON figures of one method: ``acc@25 .. acc@100``, ``mean_frac_correct``, ``t_update_s``."""
    out = {}
    for f in FRACTIONS:
        out[f"acc@{round(100 * f)}"] = float(np.mean([_correct(r)[_step(f, len(r.predicted))] for r in runs]))
    out["mean_frac_correct"] = float(np.mean([frac_correct(r.predicted, r.shape) for r in runs]))
    out.update({k: None if v is None else v / 100 for k, v in earliness.summary(
        [r.shape for r in runs], [r.predicted for r in runs], [r.decided for r in runs]).items()})
    times = np.concatenate([r.update_s for r in runs])
    out["t_update_s"] = float(np.median(times))
    out["t_update_p99_s"] = float(np.percentile(times, 99))
    return out


def per_shape(runs: Sequence[Run]) -> dict[str, dict]:
    """Per shape: ``mean_frac_correct``, ``acc@25``, ``acc@100`` and the most frequent wrong labels."""
    out = {}
    for shape in dict.fromkeys(r.shape for r in runs):
        mine = [r for r in runs if r.shape == shape]
        wrong: dict[str, int] = {}
        n_counted = 0
        for r in mine:
            tail = r.predicted[_step(FROM_FRACTION, len(r.predicted)):]
            n_counted += len(tail)
            for p in tail:
                if p != shape:
                    wrong[p] = wrong.get(p, 0) + 1
        summary = summarize(mine)
        out[shape] = {
            "mean_frac_correct": summary["mean_frac_correct"],
            "acc@25": summary["acc@25"], "acc@100": summary["acc@100"],
            "confused_with": {p: c / n_counted for p, c in sorted(wrong.items(), key=lambda kv: -kv[1])},
        }
    return out


def _confusion_text(confused: Mapping[str, float], n: int = 2) -> str:
    return ", ".join(f"{p} {100 * v:.0f}%" for p, v in list(confused.items())[:n]) or "-"


def build_report(runs: Mapping[str, Sequence[Run]], learn_s: Mapping[str, float], config: dict) -> Report:
    """Tables and JSON document of one run of the benchmark."""
    results = {name: summarize(rs) for name, rs in runs.items()}
    shapes = {name: per_shape(rs) for name, rs in runs.items()}
    env = config.get("env", "clean")
    where = ("clean data set" if env == "clean" else
             f"each demo rotated, scaled and translated at random (±180°, ×{ENV_SCALE[0]:g}–{ENV_SCALE[1]:g}, "
             f"±{ENV_TRANSLATION:g} mm), goal landmark at its end; baselines on pen − landmark turned and scaled "
             f"by the initial state: start→goal along +x, {FRAME_SPAN:g} mm long")
    main = Table(f"LASA online recognition, leave one demo out ({config['n_shapes']} shapes × "
                 f"{len(config['folds'])} folds, {config['n_samples']} samples per demo; {where})",
                 ["method", "acc@25", "acc@50", "acc@75", "acc@100", "frac correct", "update µs", "learn s"])
    for name, r in results.items():
        main.add(name, 100 * r["acc@25"], 100 * r["acc@50"], 100 * r["acc@75"], 100 * r["acc@100"],
                 100 * r["mean_frac_correct"], 1e6 * r["t_update_s"], learn_s[name])
    from pft.baselines.teaser import N_NEIGHBORS
    from pft.decision import HOLD_PROGRESS, HOLD_S
    keys = ("settle", "decided", "dec_early", "dec_acc", "dec_err")
    early = earliness.table(
        f"LASA earliness over the held-out demos (%; pft: margin calibrated on {DECISION_FOLDS} folds of the training "
        f"demos, held {HOLD_S:g} s and {HOLD_PROGRESS:g} of the tube; teaser: aeon TEASER, {N_NEIGHBORS}-NN Euclidean "
        f"per point, {TEASER_POINTS[False]} points ({TEASER_POINTS[True]} with --quick), the baselines' positions)",
        {name: {k: None if r[k] is None else 100 * r[k] for k in keys} for name, r in results.items()})
    ref = "pft" if "pft" in shapes else next(iter(shapes))
    worst = sorted(shapes[ref], key=lambda s: shapes[ref][s]["mean_frac_correct"])[:N_WORST]
    table = Table(f"Worst shapes for {ref}: % of samples (from 5 %) with the right top label",
                  ["shape"] + list(shapes) + [f"{ref} takes it for"])
    for s in worst:
        table.add(s, *[100 * shapes[m][s]["mean_frac_correct"] for m in shapes],
                  _confusion_text(shapes[ref][s]["confused_with"]))
    notes = [f"accuracies and fractions in %; update = median wall time of one update scoring all "
             f"{config['n_shapes']} shapes (one BLAS thread); learn = total over folds; pft pre-learns "
             f"n_envs={config['n_envs']} environments per shape"]
    for name, picks in config.get("nested_scoring", {}).items():
        notes.append(f"{name} picked per fold: " + "; ".join(
            f"{p['prior']} prior, spread {p['position_spread']:g}" for p in picks))
    data = {"results": results, "per_shape": shapes, "learn_s": dict(learn_s), "config": config}
    return Report("lasa" if env == "clean" else f"lasa-{env}", data, [main, early, table], notes)


def run(args: argparse.Namespace) -> Report:
    from pft.datasets import lasa
    shapes = list(QUICK_SHAPES if args.quick else lasa.SHAPES + (lasa.MULTI_SHAPES if args.all else ()))
    if args.shapes:
        shapes = args.shapes.split(",")
    folds = list(range(QUICK_FOLDS if args.quick else (args.folds or lasa.N_DEMOS)))
    names = args.methods.split(",")
    data = lasa.load(shapes, n_samples=args.n_samples)
    if args.env == "random":
        data = lasa.randomize(data, np.random.default_rng([args.seed, ENV_STREAM]))
    methods = {name: make_method(name, n_envs=args.n_envs, env=args.env, quick=args.quick) for name in names}
    from threadpoolctl import threadpool_limits  # a dependency of hmmlearn's scikit-learn
    # One BLAS thread: updates are timed single-threaded, and the HMM fits do not oversubscribe the cores.
    with threadpool_limits(limits=1):
        runs, learn_s = evaluate(methods, data, folds, seed=args.seed,
                                 log=lambda msg: print(f"lasa: {msg}", file=sys.stderr, flush=True))
    config = {"shapes": shapes, "n_shapes": len(shapes), "folds": folds, "n_samples": args.n_samples,
              "n_envs": args.n_envs, "seed": args.seed, "env": args.env}
    rules = {name: m.rules for name, m in methods.items() if isinstance(m, PftMethod)}
    chosen = {name: m.chosen for name, m in methods.items() if isinstance(m, NestedPftMethod)}
    return build_report(runs, learn_s, {**config, "decision_margins": rules, "nested_scoring": chosen})


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lasa", help="LASA handwriting: online recognition vs DTW, Euclidean and HMM baselines")
    p.add_argument("--all", action="store_true", help="add the four Multi_Models shapes to the 26 single patterns")
    p.add_argument("--shapes", default="", help="comma-separated shapes instead of the default set")
    p.add_argument("--methods", default=",".join(METHODS),
                   help=f"comma-separated subset of {','.join(METHODS)}, or pft_novel (pft without velocity), "
                        "pft_open (pft with the calibrated open-set rule)")
    p.add_argument("--n-samples", type=int, default=100, help="samples per demonstration after resampling")
    p.add_argument("--n-envs", type=int, default=N_ENVS, help="environments pft pre-learns per shape")
    p.add_argument("--env", choices=ENVS, default="clean",
                   help="clean: the data set as recorded; random: each demo rotated, scaled and translated at random")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--folds", type=int, default=0, help="the first N of the 7 leave-one-out folds (0: all)")
    p.set_defaults(bench=run)
