"""Tables 7.1 and 7.2: online recognition in the 2-D world, PFT against the HMM and GMM baselines.

``pft bench variable-env``
    3 motions (to_bin, left, to_x), 30 training / 20 test trials each, every
    trial in a new random environment (box and bin placed at random).
``pft bench static-env``
    7 motions in one fixed environment, 25 trials each, 5-fold
    cross-validation with 5 training / 20 test trials per fold (100 tests per
    motion).

Per motion and method: ``correct`` (top label at the last sample is the
truth; PFT's "unknown" counts as wrong), ``pct_time`` (mean over tests of
the percentage of samples whose top label is the truth), ``acc@25`` ..
``acc@100`` (% of tests whose top label is right after 25 .. 100 % of the
samples), ``t_update_s`` (mean wall time of one online update, seconds). Methods: ``pft`` (TaskLibrary
+ Recognizer, its defaults), ``pft_free`` (the thesis' scoring: n* anywhere in the tube,
``progress="free"``), ``pft_time`` (``prior="time"``), ``oracle`` (not a recognizer: the bound of
:mod:`benchmarks.prefix_oracle`, k-NN over fresh demonstrations of every motion in the test's own
environment), ``hmm`` (Martin et al., thesis settings 3 states × 6
mixtures), ``hmm_cv`` (state count and covariance floor chosen by
cross-validation on the training trials), ``gmm`` (Mühlig et al., BIC).
Baseline features: see :mod:`pft.baselines.hmm` (absolute position +
velocity in the static world; displacement from the start, plain and in the
frames of the bin and of x, + velocity in variable environments; the GMM
drops velocity).

``--noise F`` scales every variability parameter of the generator
(:class:`pft.datasets.world2d.Variability`) by F.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping

import numpy as np

from benchmarks import earliness
from benchmarks.report import Report, Table

METHODS = ("pft", "pft_free", "pft_time", "hmm", "hmm_cv", "gmm", "teaser", "oracle")
# the Recognizer options of each pft method: pft's defaults, the thesis' free n*, the time prior
PFT_SCORING = {"pft": {}, "pft_free": {"progress": "free"}, "pft_time": {"prior": "time"}}
DECISION_FOLDS = 5   # folds over the training demonstrations that calibrate pft's decision rule
VARIABLE_MOTIONS = ("to_bin", "left", "to_x")
N_PHASES = 5  # execution split into quintiles for the where-does-it-fail table
FRACTIONS = (0.25, 0.5, 0.75, 1.0)  # shares of a trial after which accuracy is reported
TEASER_POINTS = {False: 10, True: 5}   # TEASER's classification points (full, --quick): its fit is slow


@dataclass
class Outcome:
    """What one method did on one test trial."""

    truth: str
    labels: list[str]
    times: list[float]
    decided: list[str | None] | None = None   # decided label after each sample (methods with a decision output)

    @property
    def correct(self) -> bool:
        return self.labels[-1] == self.truth

    @property
    def pct(self) -> float:
        return 100.0 * float(np.mean([l == self.truth for l in self.labels]))


@dataclass
class Tally:
    outcomes: dict[str, dict[str, list[Outcome]]] = field(default_factory=dict)  # method -> motion -> tests
    notes: list[str] = field(default_factory=list)
    rules: dict[str, list[str]] = field(default_factory=dict)   # method -> its calibrated decision rule per split

    def add(self, method: str, outcome: Outcome) -> None:
        self.outcomes.setdefault(method, {}).setdefault(outcome.truth, []).append(outcome)


def log(msg: str) -> None:
    """Progress to stderr (stdout holds the tables)."""
    print(msg, file=sys.stderr, flush=True)


# -- methods: each turns training demos into a factory of online scorers ------
# A scorer is a callable state -> top label (or (top label, decided label or None)), created per test
# trial from its initial state.

Scorer = Callable[[object], str | tuple[str, str | None]]


def fit_pft(train: dict, seed: int, quick: bool, env: str = "", n_envs: int | None = None,
            scoring: Mapping[str, str] | None = None, notes: list[str] | None = None) -> Callable[[object], Scorer]:
    """One activity per motion (``n_envs`` pre-learned environments: 30 when quick, else pft's default),
    recognized with the Recognizer options ``scoring`` (:data:`PFT_SCORING`), and the decision rule calibrated on :data:`DECISION_FOLDS` folds of ``train``,
    stored in the library and read back from it as the recognizer service does."""
    from pft import Recognizer, TaskLibrary
    from pft.decision import calibrate_library, rule_of

    if n_envs is None and quick:
        n_envs = 30
    kwargs = {} if n_envs is None else {"n_envs": n_envs}

    def learn(subset: dict) -> TaskLibrary:
        lib = TaskLibrary()
        for motion, demos in subset.items():
            lib.learn_activity(motion, demos, rng=seed, **kwargs)
        return lib

    scoring = dict(scoring or {})
    lib = calibrate_library(learn(train), train, learn, DECISION_FOLDS, **scoring)
    rule = rule_of(lib)
    if notes is not None:
        notes.append(f"margin {rule.margin:.3g}, hold {rule.hold:g} s, {rule.progress:g} of the tube")

    def factory(initial_state) -> Scorer:
        rec = Recognizer(lib, initial_state, decision=rule_of(lib), **scoring)

        def step(state) -> tuple[str, str | None]:
            result = rec.update(state)
            return result.best, result.decision.label
        return step
    return factory


def _features(env: str, velocity: bool):
    from pft.baselines.hmm import FeatureSpec
    if env == "static":
        return FeatureSpec(velocity=velocity)
    return FeatureSpec(absolute=False, start=True, frames=("bin", "x"), velocity=velocity)


def _online(model) -> Callable[[object], Scorer]:
    def factory(initial_state) -> Scorer:
        scorer = model.online(initial_state)
        return lambda state: scorer.best(scorer.update(state))
    return factory


def _fit_hmm(train: dict, seed: int, quick: bool, env: str) -> Callable[[object], Scorer]:
    from pft.baselines.hmm import HMMRecognizer
    n_iter = 10 if quick else 30
    return _online(HMMRecognizer(n_states=3, n_mix=6, features=_features(env, True), n_iter=n_iter,
                                 rng=seed).fit(train))


def _fit_hmm_cv(train: dict, seed: int, quick: bool, env: str, notes: list[str]) -> Callable[[object], Scorer]:
    from pft.baselines.hmm import fit_cv
    grid = dict(n_states_grid=(3,), min_covar_grid=(1e-2, 1e-1), folds=2, n_iter=10) if quick else {}
    model = fit_cv(train, features=_features(env, True), rng=seed, **grid)
    notes.append(f"{model.n_states} states, min_covar {model.min_covar:g}")
    return _online(model)


def _fit_gmm(train: dict, seed: int, quick: bool, env: str) -> Callable[[object], Scorer]:
    from pft.baselines.gmm import GMMRecognizer
    return _online(GMMRecognizer(features=_features(env, False), rng=seed).fit(train))


def _fit_teaser(train: dict, seed: int, quick: bool, env: str):
    from pft.baselines.teaser import Teaser
    spec = _features(env, True)
    model = Teaser(n_points=TEASER_POINTS[quick], rng=seed).fit(
        {m: [spec.of_trajectory(d) for d in demos] for m, demos in train.items()})
    return spec, model


def evaluate_teaser(fitted, tests: dict, tally: Tally) -> None:
    """TEASER on every whole test trial's features, a motion's trials together (it classifies at its
    points, not per sample); the time per sample is the motion's total over its samples."""
    spec, model = fitted
    for motion, trials in tests.items():
        t0 = time.perf_counter()
        runs = model.run([spec.of_trajectory(traj) for traj in trials])
        per = (time.perf_counter() - t0) / sum(len(labels) for labels, _ in runs)
        for labels, decided in runs:
            tally.add("teaser", Outcome(motion, labels, [per] * len(labels), decided))


def evaluate_oracle(tests: dict, env: str, seed: int, tally: Tally) -> None:
    """The prefix oracle (:mod:`benchmarks.prefix_oracle`, fresh demonstrations of every motion in each
    test's environment) on every whole test trial; the time per sample is the trial's over its samples."""
    from benchmarks.prefix_oracle import oracle_labels, references

    draw = references(list(tests), env, np.random.default_rng([seed, 1]))
    for motion, trials in tests.items():
        for traj in trials:
            refs = draw(traj)
            t0 = time.perf_counter()
            labels = oracle_labels(traj, refs)
            tally.add("oracle", Outcome(motion, labels, [(time.perf_counter() - t0) / len(labels)] * len(labels)))


def evaluate(method: str, factory: Callable[[object], Scorer], tests: dict, tally: Tally) -> None:
    """Run every test trial online through a fresh scorer of ``factory``; one :class:`Outcome` each."""
    for motion, trials in tests.items():
        for traj in trials:
            states = list(traj.states())
            step = factory(traj.initial_state())
            labels, times, decided = [], [], []
            for state in states:
                t0 = time.perf_counter()
                out = step(state)
                times.append(time.perf_counter() - t0)
                label, dec = out if isinstance(out, tuple) else (out, None)
                labels.append(label)
                decided.append(dec)
            has_decision = isinstance(out, tuple)
            tally.add(method, Outcome(motion, labels, times, decided if has_decision else None))


def _run_split(train: dict, tests: dict, methods: Iterable[str], seed: int, quick: bool, env: str,
               tally: Tally, cv_choices: list[str]) -> None:
    for method in methods:
        t0 = time.perf_counter()
        if method == "oracle":
            evaluate_oracle(tests, env, seed, tally)
            log(f"  {method}: tested in {time.perf_counter() - t0:.1f} s")
            continue
        if method == "teaser":
            fitted = _fit_teaser(train, seed, quick, env)
            t1 = time.perf_counter()
            evaluate_teaser(fitted, tests, tally)
            log(f"  {method}: trained in {t1 - t0:.1f} s, tested in {time.perf_counter() - t1:.1f} s")
            continue
        if method in PFT_SCORING:
            factory = fit_pft(train, seed, quick, env, scoring=PFT_SCORING[method], notes=tally.rules.setdefault(method, []))
        elif method == "hmm":
            factory = _fit_hmm(train, seed, quick, env)
        elif method == "hmm_cv":
            factory = _fit_hmm_cv(train, seed, quick, env, cv_choices)
        else:
            factory = _fit_gmm(train, seed, quick, env)
        t1 = time.perf_counter()
        evaluate(method, factory, tests, tally)
        log(f"  {method}: trained in {t1 - t0:.1f} s, tested in {time.perf_counter() - t1:.1f} s")


# -- the two benchmarks --------------------------------------------------------

def _methods(args: argparse.Namespace) -> list[str]:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        raise SystemExit(f"--methods: expected a comma-separated subset of {','.join(METHODS)}, got {args.methods!r}")
    return methods


def run_variable(args: argparse.Namespace) -> Report:
    from pft.datasets.world2d import generate

    methods = _methods(args)
    n_train, n_test = (8, 4) if args.quick else (30, 20)
    seeds = np.random.SeedSequence(args.seed).spawn(len(VARIABLE_MOTIONS))
    train, tests = {}, {}
    for motion, ss in zip(VARIABLE_MOTIONS, seeds):
        trials = generate(motion, n_train + n_test, environment="variable", noise=args.noise, rng=np.random.default_rng(ss))
        train[motion], tests[motion] = trials[:n_train], trials[n_train:]
    log(f"variable-env: {len(VARIABLE_MOTIONS)} motions, {n_train} train / {n_test} test each, noise {args.noise:g}")
    tally, cv_choices = Tally(), []
    _run_split(train, tests, methods, args.seed, args.quick, "variable", tally, cv_choices)
    if cv_choices:
        tally.notes.append("hmm_cv chose: " + "; ".join(cv_choices))
    setup = f"{n_train} training / {n_test} test trials per motion, random box and bin"
    return build_report("variable-env", f"variable-env: {setup}, noise x{args.noise:g}, seed {args.seed}",
                        methods, list(VARIABLE_MOTIONS), tally)


def run_static(args: argparse.Namespace) -> Report:
    from pft.datasets.world2d import MOTIONS, generate

    methods = _methods(args)
    n_per_fold, n_folds_used, n_test = (5, 1, 5) if args.quick else (5, 5, 20)
    n_trials = 5 * n_per_fold
    seeds = np.random.SeedSequence(args.seed).spawn(len(MOTIONS))
    trials = {m: generate(m, n_trials, environment="static", noise=args.noise, rng=np.random.default_rng(ss))
              for m, ss in zip(MOTIONS, seeds)}
    tally, cv_choices = Tally(), []
    for fold in range(n_folds_used):
        held = range(fold * n_per_fold, (fold + 1) * n_per_fold)
        train = {m: [ts[i] for i in held] for m, ts in trials.items()}
        tests = {m: [t for i, t in enumerate(ts) if i not in held][:n_test] for m, ts in trials.items()}
        log(f"static-env fold {fold + 1}/{n_folds_used}: {n_per_fold} train / {n_test} test per motion, "
             f"noise {args.noise:g}")
        _run_split(train, tests, methods, args.seed + fold, args.quick, "static", tally, cv_choices)
    if cv_choices:
        tally.notes.append("hmm_cv chose per fold: " + "; ".join(cv_choices))
    setup = (f"5-fold cross-validation, {n_per_fold} training / {n_test} test trials per fold"
             + (" (quick: 1 fold)" if args.quick else ""))
    return build_report("static-env", f"static-env: {setup}, noise x{args.noise:g}, seed {args.seed}",
                        methods, list(MOTIONS), tally)


# -- reporting -----------------------------------------------------------------

def _at(fraction: float, n_steps: int) -> int:
    """Index of the sample at which ``fraction`` of the trial has been seen."""
    return max(1, math.ceil(fraction * n_steps - 1e-9)) - 1


def summary(outcomes: list[Outcome]) -> dict:
    """``correct``, ``n``, ``pct_time`` and ``acc@25..100`` (%, top label right after that share of
    the samples; ``acc@100`` is ``correct / n``), ``t_update_s`` (mean wall time of one update)."""
    times = [t for o in outcomes for t in o.times]
    out = {"correct": int(sum(o.correct for o in outcomes)), "n": len(outcomes),
           "pct_time": float(np.mean([o.pct for o in outcomes]))}
    for f in FRACTIONS:
        out[f"acc@{round(100 * f)}"] = 100.0 * float(np.mean([o.labels[_at(f, len(o.labels))] == o.truth
                                                              for o in outcomes]))
    out["t_update_s"] = float(np.mean(times))
    out.update(earliness.summary([o.truth for o in outcomes], [o.labels for o in outcomes],
                                 [o.decided for o in outcomes]))
    return out


def _phases(outcomes: list[Outcome]) -> list[float]:
    """Percentage of samples correctly labelled in each quintile of execution, over all tests."""
    hits = np.zeros(N_PHASES)
    counts = np.zeros(N_PHASES)
    for o in outcomes:
        phase = np.minimum((np.arange(len(o.labels)) * N_PHASES) // len(o.labels), N_PHASES - 1)
        ok = np.array([l == o.truth for l in o.labels], float)
        np.add.at(hits, phase, ok)
        np.add.at(counts, phase, 1)
    return list(100.0 * hits / np.maximum(counts, 1))


def _confusion(name: str, methods: list[str], motions: list[str], tally: Tally) -> Table:
    confusion = Table(f"{name}: wrong labels at the end (truth -> predicted: count)", ["method", "truth", "errors"])
    for method in methods:
        for motion in motions:
            wrong: dict[str, int] = {}
            for o in tally.outcomes[method][motion]:
                if not o.correct:
                    wrong[o.labels[-1]] = wrong.get(o.labels[-1], 0) + 1
            if wrong:
                confusion.add(method, motion, ", ".join(f"{k}: {v}" for k, v in sorted(wrong.items())))
    return confusion


def build_report(name: str, title: str, methods: list[str], motions: list[str], tally: Tally) -> Report:
    """JSON ``{"results": {method: {motion | "total": summary}}}`` and the tables of one run."""
    results = {}
    for method in methods:
        per = tally.outcomes.get(method, {})
        results[method] = {m: summary(per[m]) for m in motions}
        results[method]["total"] = summary([o for m in motions for o in per[m]])
    table = Table(title, ["motion", "n"] + [f"N_{m}" for m in methods] + [f"%_{m}" for m in methods]
                  + [f"@25_{m}" for m in methods] + [f"t_{m} (s)" for m in methods])
    for motion in motions + ["total"]:
        r = {m: results[m][motion] for m in methods}
        table.add(motion, r[methods[0]]["n"], *[r[m]["correct"] for m in methods],
                  *[r[m]["pct_time"] for m in methods], *[r[m]["acc@25"] for m in methods],
                  *[r[m]["t_update_s"] for m in methods])
    confusion = _confusion(name, methods, motions, tally)
    phases = Table(f"{name}: % of samples correctly labelled per fifth of the execution",
                   ["method", "motion"] + [f"{20 * i}-{20 * (i + 1)}%" for i in range(N_PHASES)])
    for method in methods:
        for motion in motions:
            phases.add(method, motion, *_phases(tally.outcomes[method][motion]))
    early = earliness.table(f"{name}: earliness over all test motions (%; {earliness_setup()})",
                            {m: results[m]["total"] for m in methods})
    tables = [table, early] + ([confusion] if confusion.rows else []) + [phases]
    notes = tally.notes + [f"{m} decision rule per split: " + "; ".join(r) for m, r in tally.rules.items()]
    return Report(name, {"results": results}, tables, notes)


def earliness_setup() -> str:
    """The decision outputs' configuration, for the earliness table's title."""
    from pft.baselines.teaser import N_TREES
    from pft.decision import HOLD_PROGRESS, HOLD_S
    return (f"pft: margin calibrated on {DECISION_FOLDS} folds of the training demos, held {HOLD_S:g} s and "
            f"{HOLD_PROGRESS:g} of the tube; teaser: aeon TEASER, "
            f"{N_TREES}-tree time series forest per point, {TEASER_POINTS[False]} points ({TEASER_POINTS[True]} "
            f"with --quick), same demos and HMM features")


def add_benches(sub: argparse._SubParsersAction, benches: dict[str, tuple[str, Callable]],
                methods: Iterable[str], *, choices: Iterable[str] | None = None, n_envs: bool = False) -> None:
    """One sub-command per recognition bench (name → (help, run)), each with ``--noise``, ``--seed``, the
    subset of ``choices`` (default ``methods``) run and, with ``n_envs``, the environments pft pre-learns."""
    methods = ",".join(methods)
    choices = methods if choices is None else ",".join(choices)
    for name, (text, run) in benches.items():
        p = sub.add_parser(name, help=text)
        p.add_argument("--noise", type=float, default=1.0, help="variability factor of the generator (default 1)")
        p.add_argument("--seed", type=int, default=0, help="seed of data generation and training (default 0)")
        p.add_argument("--methods", default=methods, help=f"comma-separated subset of {choices} (default {methods})")
        if n_envs:
            p.add_argument("--n-envs", type=int, default=0,
                           help="environments pft pre-learns per motion (0: the bench's default)")
        p.set_defaults(bench=run)


def register(sub: argparse._SubParsersAction) -> None:
    add_benches(sub, {
        "variable-env": ("Table 7.1: 3 motions in random environments, PFT vs HMM/GMM", run_variable),
        "static-env": ("Table 7.2: 7 motions in one environment, 5-fold CV, PFT vs HMM/GMM", run_static)}, METHODS)
