"""`pft bench open-set`: is a task the library does not hold labelled "unknown"?

Protocol. Every task of a data set is learned once from its training trials
(``TaskLibrary.learn_activity``, which also calibrates the task's open-set
test from leave-one-out runs over those training trials only). Then each task
``h`` is left out in turn: the library holds every other task, and the test
trials of all tasks are recognized online, one sample at a time, with the
calibrated rule (``pft``) and with the thesis' rule (``thesis``, τ = −1000)
by two recognizers over the same library. A task's calibration never sees
another task, so the held-out task is never used in any calibration. The
calibrated rule's constants (:mod:`pft.open_set`) were chosen on validation
data that holds none of these test trials (:mod:`benchmarks.open_set_validation`:
world2d with seeds 1 and 2, world3d with seed 1, LASA's ``Multi_Models`` shapes, and world3d
and world2d with seed 1 from six demonstrations a task).

Figures, pooled over the folds: ``unknown_at_end`` and ``unknown_at_50``,
the fraction of the held-out task's test trials whose top label is "unknown"
after the last sample and after half of the samples; ``known_acc_at_end``,
the fraction of the other tasks' test trials whose top label is right after
the last sample.

Data sets: ``world2d`` (Table 7.1's three motions in random environments and
Table 7.2's seven in the static one, each split a library of its own; 15
training and 10 test trials per motion), ``lasa`` (the 26 single LASA shapes,
demonstrations 0–4 to train, 5–6 to test; ``lasa_first``: 2–6 to train, 0–1
to test), ``world3d`` (:mod:`pft.datasets.world3d`'s 17 motions in random
scenes, one library; 15 training and 10 test trials per motion).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Callable

import numpy as np

from benchmarks.report import Report, Table

RULES = ("pft", "thesis")
DATASETS = ("world2d", "lasa", "lasa_first", "world3d")
FIGURES = ("unknown_at_end", "unknown_at_50", "known_acc_at_end")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


Split = tuple[dict, dict, dict]   # training trials by task, test trials by task, learn_activity options


def _world2d(quick: bool, seed: int) -> list[Split]:
    """Table 7.1 (to_bin, left, to_x in random environments) and Table 7.2 (seven motions, static)."""
    from pft.datasets.world2d import MOTIONS, generate
    n_train, n_test = (6, 2) if quick else (15, 10)
    splits = []
    for environment, motions, n_envs in (("variable", ("to_bin", "left", "to_x"), 10 if quick else 30),
                                         ("static", ("cw", "ccw", "xo") if quick else MOTIONS, 3)):
        seeds = np.random.SeedSequence([seed, len(splits)]).spawn(len(motions))
        trials = {m: generate(m, n_train + n_test, environment=environment, rng=np.random.default_rng(s))
                  for m, s in zip(motions, seeds)}
        splits.append(({m: t[:n_train] for m, t in trials.items()}, {m: t[n_train:] for m, t in trials.items()},
                       {"n_envs": n_envs}))
    return splits


def _lasa(quick: bool, seed: int, test_first: bool = False) -> list[Split]:
    from pft.datasets.lasa import SHAPES, load
    shapes = ("Angle", "CShape", "Sine") if quick else SHAPES
    demos = load(shapes)
    train, test = (slice(2, None), slice(0, 2)) if test_first else (slice(0, 5), slice(5, None))
    # one static goal: every environment selects the same demos, so a few environments suffice
    return [({s: d[train] for s, d in demos.items()}, {s: d[test] for s, d in demos.items()}, {"n_envs": 3})]


def _world3d(quick: bool, seed: int) -> list[Split]:
    from pft.datasets import world3d
    motions = tuple(world3d.MOTIONS)[:4] if quick else tuple(world3d.MOTIONS)
    n_train, n_test = (6, 2) if quick else (15, 10)
    seeds = np.random.SeedSequence(seed).spawn(len(motions))
    trials = {m: world3d.generate(m, n_train + n_test, rng=np.random.default_rng(s)) for m, s in zip(motions, seeds)}
    return [({m: t[:n_train] for m, t in trials.items()}, {m: t[n_train:] for m, t in trials.items()},
             {"n_envs": 10 if quick else 30})]


LOADERS: dict[str, Callable[[bool, int], list[Split]]] = {
    "world2d": _world2d, "lasa": _lasa, "lasa_first": lambda quick, seed: _lasa(quick, seed, test_first=True),
    "world3d": _world3d}


def _labels(library, traj) -> dict[str, tuple[str, str]]:
    """Per rule: the top label after half of ``traj``'s samples and after the last."""
    from pft import Recognizer
    out = {}
    half = (traj.n_steps + 1) // 2 - 1
    for rule in RULES:
        results = list(Recognizer(library, traj.initial_state(), rule=rule).run(traj))
        out[rule] = (results[half].best, results[-1].best)
    return out


def run_dataset(name: str, quick: bool, seed: int) -> dict[str, dict[str, float]]:
    """The three figures of each rule on data set ``name``, leaving one task of each split out in turn."""
    tally: dict[str, dict[str, list[bool]]] = {rule: {"end": [], "half": [], "known": []} for rule in RULES}
    for split in LOADERS[name](quick, seed):
        _tally_split(name, split, seed, tally)
    for key in sorted(k for k in tally["pft"] if k.startswith("held:")):
        _log(f"  {key[5:]} held out, labels at the end: pft {tally['pft'][key]}; thesis {tally['thesis'][key]}")
    return {rule: {"unknown_at_end": float(np.mean(t["end"])), "unknown_at_50": float(np.mean(t["half"])),
                   "known_acc_at_end": float(np.mean(t["known"]))} for rule, t in tally.items()}


def _tally_split(name: str, split: Split, seed: int, tally: dict[str, dict[str, list[bool]]]) -> None:
    from pft import TaskLibrary
    from pft.library import UNKNOWN
    train, tests, kwargs = split
    t0 = time.perf_counter()
    entries = {}
    for task, demos in train.items():
        entries[task] = TaskLibrary().learn_activity(task, demos, rng=seed, **kwargs)
    _log(f"open-set {name}: {len(entries)} tasks learned and calibrated in {time.perf_counter() - t0:.0f} s")
    for held in train:
        library = TaskLibrary([e for task, e in entries.items() if task != held])
        for task, trials in tests.items():
            for traj in trials:
                for rule, (at_half, at_end) in _labels(library, traj).items():
                    if task == held:
                        tally[rule]["end"].append(at_end == UNKNOWN)
                        tally[rule]["half"].append(at_half == UNKNOWN)
                        tally[rule].setdefault(f"held:{held}", []).append(at_end)
                    else:
                        tally[rule]["known"].append(at_end == task)
        _log(f"  held out {held}: done ({time.perf_counter() - t0:.0f} s)")


def _datasets(arg: str) -> list[str]:
    names = [d.strip() for d in arg.split(",") if d.strip()]
    bad = sorted(set(names) - set(DATASETS))
    if bad or not names:
        raise SystemExit(f"--datasets: expected a comma-separated subset of {','.join(DATASETS)}, got {arg!r}")
    return names


def run(args: argparse.Namespace) -> Report:
    names = _datasets(args.datasets)
    results: dict[str, dict[str, dict[str, float]]] = {rule: {} for rule in RULES}
    for name in names:
        for rule, figures in run_dataset(name, args.quick, args.seed).items():
            results[rule][name] = figures
    table = Table("Open set: each task left out of the library in turn (calibration from training trials only)",
                  ["rule", "dataset", *FIGURES])
    for rule in RULES:
        for name in names:
            table.add(rule, name, *(results[rule][name][f] for f in FIGURES))
    notes = ["unknown_at_*: held-out task's test trials labelled unknown after the last sample / half of them; "
             "known_acc_at_end: the other tasks' test trials labelled right after the last sample.",
             "world2d: 15 training / 10 test trials per motion; Table 7.1's three motions in random environments "
             "and Table 7.2's seven in the static one, each a library of its own; "
             "lasa: demonstrations 0-4 train, 5-6 test; lasa_first: 2-6 train, 0-1 test; "
             "world3d: 17 motions in random scenes, 15 training / 10 test trials each.",
             "The calibrated rule's constants were chosen on validation data apart from these test trials "
             "(benchmarks/open_set_validation.py: world2d seeds 1-2, world3d seed 1, LASA Multi_Models, "
             "and world3d and world2d seed 1 from six demonstrations a task)."]
    return Report("open-set", {"results": results, "datasets": names, "seed": args.seed}, [table], notes)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("open-set", help="held-out tasks labelled unknown, calibrated rule vs the thesis' rule")
    p.add_argument("--datasets", default=",".join(DATASETS), help=f"comma-separated subset of {','.join(DATASETS)}")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(bench=run)
